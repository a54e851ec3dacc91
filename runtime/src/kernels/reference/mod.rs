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
//! | [`requantize_s8_s8`], [`requantize_s16_s8`], [`requantize_s8_s16`]: requantization copies | [`movement`] |
//! | [`concat_channels_s8`], [`slice_channels_s8`], [`pad_bottom_right_s8`], [`crop_s8`], [`pixel_shuffle_s8`] | [`movement`] |
//! | [`resize_bilinear_s8`] (align_corners = False), [`adaptive_avg_pool_s8`] | [`movement`] |
//! | [`layer_norm_s8`], [`group_norm_s8`]: integer-only norms with per-channel affine and clamp | [`norm`] |
//! | [`mul_q15`], [`gru_update_q15`], [`lut_s8_to_s16`], [`add_s16`]: Q15 / int16 GRU kernels | [`gru`] |
//! | [`winograd::conv2d_s8_winograd_rows`]: exact integer Winograd F(2×2, 3×3) and the 1-D F(4, 5) (transforms, checks and proofs) | [`winograd`], [`winograd1d`] |
//! | [`upsample::convex_upsample_s16`]: convex ×f upsampling of the inverse depth | [`upsample`] |

pub mod add;
pub mod attention;
pub mod conv2d;
pub mod gru;
pub mod lut;
pub mod movement;
pub mod norm;
pub mod pool;
pub mod pose;
pub mod softmax;
pub mod upsample;
pub mod warp;
pub mod winograd;
pub mod winograd1d;

pub use add::{add_s8, AddParams};
pub use conv2d::{
    check_packed, check_packed_weights, conv2d_s8, conv2d_s8_packed_rows, Conv2dParams, Conv2dShape, PackedConv2dParams,
};
pub use gru::{add_s16, build_lut_s8_to_s16, gru_update_q15, lut_s8_to_s16, mul_q15, AddS16Params};
pub use lut::{build_lut_s16_interp, build_lut_s8, lut_s16_interp, lut_s8, LUT_S16_LEN, LUT_S8_LEN};
pub use movement::{
    adaptive_avg_pool_s8, concat_channels_s8, crop_s8, pad_bottom_right_s8, pixel_shuffle_s8, requantize_s16_s8,
    requantize_s8_s16, requantize_s8_s8, resize_bilinear_s8, slice_channels_s8, ConcatInput, ConcatShape, CropShape,
    PadShape, PixelShuffleShape, RequantS16S8Params, RequantS8Params, RequantS8S16Params, ResampleShape, SliceShape,
};
pub use norm::{
    group_norm_s8, layer_norm_s8, GroupNormParams, GroupNormShape, LayerNormParams, LayerNormShape, NormBuildError,
    NormChannel, NormParams,
};
pub use pool::{max_pool_s8, max_pool_s8_part, MaxPoolShape};
