//! AVX2 int8 convolution as a tiled GEMM.
