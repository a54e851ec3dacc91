//! AVX2 attention kernels (filled in by the attention work).
