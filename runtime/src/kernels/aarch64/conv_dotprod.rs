//! Arm64 dot-product conv kernel (in progress).
