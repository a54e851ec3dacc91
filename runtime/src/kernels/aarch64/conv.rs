//! Arm64 conv kernels (in progress).
