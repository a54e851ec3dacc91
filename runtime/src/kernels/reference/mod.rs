//! Scalar reference kernels: the definition of every output bit of the integer path (spec 6).
//!
//! They are written for clarity, not speed: plain loops, i32 (or i64 where stated) arithmetic,
//! and the one rounding mode of spec 2 through [`crate::quant::scale_rounded`] and
//! [`crate::quant::requantize`]. Each module documents its exact arithmetic and why it cannot
//! overflow.
//!
//! | kernel | module |
//! |---|---|
//! | [`conv2d_s8`]: any kernel size, stride, dilation, asymmetric padding, groups = 1 | [`conv2d`] |
//! | [`add_s8`]: elementwise add with different scales (TFLite ADD scheme) | [`add`] |
//! | [`lut_s8`]: int8 → int8 through a 256-entry table | [`lut`] |
//! | [`lut_s16_interp`]: int16 → int16 through a 513-entry table with interpolation | [`lut`] |
//! | [`max_pool_s8`]: max pool, padded taps ignored | [`pool`] |

pub mod add;
pub mod conv2d;
pub mod lut;
pub mod pool;

pub use add::{add_s8, AddParams};
pub use conv2d::{conv2d_s8, Conv2dParams, Conv2dShape};
pub use lut::{build_lut_s16_interp, build_lut_s8, lut_s16_interp, lut_s8, LUT_S16_LEN, LUT_S8_LEN};
pub use pool::{max_pool_s8, MaxPoolShape};
