//! Arm64 norm_warp kernels (in progress).
