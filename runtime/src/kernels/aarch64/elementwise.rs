//! Arm64 elementwise kernels (in progress).
