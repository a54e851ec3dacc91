//! Test support shared by several test files.
pub mod attention_cases;
pub mod conv_cases;
pub mod elementwise_cases;
pub mod fixture;
pub mod norm_warp_cases;
