//! Arm64 attention kernels (in progress).
