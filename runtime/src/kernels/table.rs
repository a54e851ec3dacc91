//! One table of part kernels per path: the only place where a path's kernels are named.
//!
//! A *part kernel* computes a contiguous range of an op's output rows (pixels, tokens, elements)
//! into that range's output slice, with one worker's scratch slot; every path's part kernels have
//! the reference's signature, checks, errors and bytes. [`dispatch`](crate::dispatch) splits an
//! op over the workers and calls the selected table's entry, so it never names an ISA, and a new
//! path is one directory (its inner loops and the family traits they implement) plus one table
//! (XNNPACK's per-ISA configuration filled after CPU detection; ruy's `Path`).
//!
//! Tables of SIMD paths are reachable only through their CPU token (`Avx2::part_kernels`,
//! `Neon::part_kernels`, `Dotprod::part_kernels`), so holding a table is the proof that its
//! `#[target_feature]` code may run, and every entry is a safe function.

use core::ops::Range;

use crate::kernels::reference::attention::{
    AttentionApplyParams, AttentionMatrixParams, AttentionShape, WindowAttentionParams, WindowAttentionShape,
};
use crate::kernels::reference::gru::AddS16Params;
use crate::kernels::reference::upsample::{ConvexUpsampleParams, ConvexUpsampleShape};
use crate::kernels::reference::warp::{SquaredDiffMeanParams, WarpParams, WarpShape};
use crate::kernels::reference::winograd::WinogradConv2dParams;
use crate::kernels::reference::{
    AddParams, ConcatInput, ConcatShape, LayerNormShape, MaxPoolShape, NormParams, PackedConv2dParams,
    PixelShuffleShape, RequantS16S8Params, RequantS8Params, ResampleShape, SliceShape,
};
use crate::kernels::{Conv2dShape, ElementwiseShape, KernelError, LUT_S8_LEN};

/// The result of every part kernel.
pub type PartResult = Result<(), KernelError>;

/// Convolution with packed weights: output pixels `range` (`oy · out_w + ox`).
pub type Conv2dPart =
    fn(&Conv2dShape, &PackedConv2dParams<'_>, &[i8], Range<usize>, &mut [i8], &mut [u8]) -> PartResult;
/// Winograd convolution (exact `F(2×2, 3×3)`, or the direct method on the same op): output
/// pixels `range`.
pub type Conv2dWinogradPart =
    fn(&Conv2dShape, &WinogradConv2dParams<'_>, &[i8], Range<usize>, &mut [i8], &mut [u8]) -> PartResult;
/// CTA attention matrix `A = softmax(Q Kᵀ)`: query rows `range`.
pub type AttentionMatrixPart =
    fn(&AttentionShape, &AttentionMatrixParams, &[i8], &[i8], Range<usize>, &mut [u16], &mut [u8]) -> PartResult;
/// CTA attention application `A · V`: query rows `range`.
pub type AttentionApplyPart =
    fn(&AttentionShape, &AttentionApplyParams, &[u16], &[i8], Range<usize>, &mut [i8], &mut [u8]) -> PartResult;
/// MAE window attention: pixel rows `range` of the padded map.
pub type WindowAttentionPart = fn(
    &WindowAttentionShape,
    &WindowAttentionParams<'_>,
    &[i8],
    &[i8],
    Range<usize>,
    &mut [i8],
    &mut [u8],
) -> PartResult;
/// int8 add with rescaling: elements `range`.
pub type AddS8Part = fn(&ElementwiseShape, &AddParams, &[i8], &[i8], Range<usize>, &mut [i8], &mut [u8]) -> PartResult;
/// int8 → int8 requantization: elements `range`.
pub type RequantS8Part =
    fn(&ElementwiseShape, &RequantS8Params, &[i8], Range<usize>, &mut [i8], &mut [u8]) -> PartResult;
/// int16 → int8 requantization: elements `range`.
pub type RequantS16S8Part =
    fn(&ElementwiseShape, &RequantS16S8Params, &[i16], Range<usize>, &mut [i8], &mut [u8]) -> PartResult;
/// int8 → int8 table lookup: elements `range`.
pub type LutS8Part = fn(&ElementwiseShape, &[i8; LUT_S8_LEN], &[i8], Range<usize>, &mut [i8], &mut [u8]) -> PartResult;
/// int8 → int16 table lookup: elements `range`.
pub type LutS8ToS16Part =
    fn(&ElementwiseShape, &[i16; LUT_S8_LEN], &[i8], Range<usize>, &mut [i16], &mut [u8]) -> PartResult;
/// Q15 product: elements `range`.
pub type MulQ15Part = fn(&ElementwiseShape, &[i16], &[i16], Range<usize>, &mut [i16], &mut [u8]) -> PartResult;
/// int16 add with rescaling: elements `range`.
pub type AddS16Part =
    fn(&ElementwiseShape, &AddS16Params, &[i16], &[i16], Range<usize>, &mut [i16], &mut [u8]) -> PartResult;
/// GRU state update `h + z · (q − h)` in Q15: elements `range`.
pub type GruUpdatePart =
    fn(&ElementwiseShape, &[i16], &[i16], &[i16], Range<usize>, &mut [i16], &mut [u8]) -> PartResult;
/// Channel concatenation: pixels `range`.
pub type ConcatPart = fn(&ConcatShape, &[ConcatInput<'_>], Range<usize>, &mut [i8], &mut [u8]) -> PartResult;
/// Channel slice (optionally requantized): pixels `range`.
pub type SlicePart = fn(&SliceShape, Option<&RequantS8Params>, &[i8], Range<usize>, &mut [i8], &mut [u8]) -> PartResult;
/// Layer norm: tokens `range`.
pub type LayerNormPart = fn(&LayerNormShape, &NormParams<'_>, &[i8], Range<usize>, &mut [i8], &mut [u8]) -> PartResult;
/// Feature warp by depth and pose: pixels `range`.
#[allow(clippy::type_complexity)]
pub type WarpPart =
    fn(&WarpShape, &WarpParams, &[i8], &[i16], &[f32; 6], &[f32; 4], Range<usize>, &mut [i8], &mut [u8]) -> PartResult;
/// Mean squared difference against the warped neighbours (the cost map): pixels `range`.
pub type SquaredDiffMeanPart =
    fn(&WarpShape, &SquaredDiffMeanParams, &[i8], &[&[i8]], Range<usize>, &mut [i8], &mut [u8]) -> PartResult;
/// Bilinear resize: output rows `range`.
pub type ResizeBilinearPart = fn(&ResampleShape, &[i8], Range<usize>, &mut [i8], &mut [u8]) -> PartResult;
/// Pixel shuffle: output rows `range`.
pub type PixelShufflePart = fn(&PixelShuffleShape, &[i8], Range<usize>, &mut [i8], &mut [u8]) -> PartResult;
/// Max pool: output rows `range`.
pub type MaxPoolPart = fn(&MaxPoolShape, &[i8], Range<usize>, &mut [i8], &mut [u8]) -> PartResult;
/// Convex upsampling of the inverse depth: output rows `range`.
pub type ConvexUpsamplePart = fn(
    &ConvexUpsampleShape,
    &ConvexUpsampleParams<'_>,
    &[i8],
    &[i16],
    Range<usize>,
    &mut [i16],
    &mut [u8],
) -> PartResult;

/// The part kernels of one path, one entry per op family that the engine splits over workers.
#[derive(Clone, Copy)]
pub struct PartKernels {
    /// The path's name (`reference`, `avx2`, `neon`, `dotprod`), as `--kernels` spells it.
    pub name: &'static str,
    /// Convolution (packed weights).
    pub conv2d: Conv2dPart,
    /// Winograd convolution.
    pub conv2d_winograd: Conv2dWinogradPart,
    /// Whether `conv2d_winograd` computes whole Winograd output tiles (AVX2, NEON): the dispatch
    /// then cuts a Winograd op into whole rows of tiles, so that no tile is computed by two
    /// parts. Paths that run those ops by the direct method (the reference, AVX-512, the dot
    /// product) are cut like a direct convolution, into micro-tiles of pixels. Any cut gives the
    /// same bytes (the parts tests cut inside tiles); this only balances the work.
    pub winograd_in_tiles: bool,
    /// CTA attention matrix.
    pub attention_matrix: AttentionMatrixPart,
    /// CTA attention application.
    pub attention_apply: AttentionApplyPart,
    /// MAE window attention.
    pub window_attention: WindowAttentionPart,
    /// int8 add.
    pub add_s8: AddS8Part,
    /// int8 → int8 requantization.
    pub requantize_s8_s8: RequantS8Part,
    /// int16 → int8 requantization.
    pub requantize_s16_s8: RequantS16S8Part,
    /// int8 lookup table.
    pub lut_s8: LutS8Part,
    /// int8 → int16 lookup table.
    pub lut_s8_to_s16: LutS8ToS16Part,
    /// Q15 product.
    pub mul_q15: MulQ15Part,
    /// int16 add.
    pub add_s16: AddS16Part,
    /// GRU update.
    pub gru_update_q15: GruUpdatePart,
    /// Channel concatenation.
    pub concat_channels_s8: ConcatPart,
    /// Channel slice.
    pub slice_channels_s8: SlicePart,
    /// Layer norm.
    pub layer_norm_s8: LayerNormPart,
    /// Feature warp.
    pub warp_s8: WarpPart,
    /// Cost map.
    pub squared_diff_mean_s8: SquaredDiffMeanPart,
    /// Bilinear resize.
    pub resize_bilinear_s8: ResizeBilinearPart,
    /// Pixel shuffle.
    pub pixel_shuffle_s8: PixelShufflePart,
    /// Max pool.
    pub max_pool_s8: MaxPoolPart,
    /// Convex upsampling.
    pub convex_upsample_s16: ConvexUpsamplePart,
}

impl core::fmt::Debug for PartKernels {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("PartKernels")
            .field("name", &self.name)
            .finish_non_exhaustive()
    }
}

/// The scalar reference kernels (the oracle; every target).
pub static REFERENCE: PartKernels = {
    use crate::kernels::reference::{add, attention, conv2d, gru, lut, movement, norm, pool, upsample, warp, winograd};
    PartKernels {
        name: "reference",
        conv2d: conv2d::conv2d_s8_packed_rows,
        conv2d_winograd: winograd::conv2d_s8_winograd_rows,
        winograd_in_tiles: false,
        attention_matrix: attention::attention_matrix_s8_rows,
        attention_apply: attention::attention_apply_s8_rows,
        window_attention: attention::window_attention_s8_rows,
        add_s8: add::add_s8_part,
        requantize_s8_s8: movement::requantize_s8_s8_part,
        requantize_s16_s8: movement::requantize_s16_s8_part,
        lut_s8: lut::lut_s8_part,
        lut_s8_to_s16: gru::lut_s8_to_s16_part,
        mul_q15: gru::mul_q15_part,
        add_s16: gru::add_s16_part,
        gru_update_q15: gru::gru_update_q15_part,
        concat_channels_s8: movement::concat_channels_s8_part,
        slice_channels_s8: movement::slice_channels_s8_part,
        layer_norm_s8: norm::layer_norm_s8_part,
        warp_s8: warp::warp_s8_part,
        squared_diff_mean_s8: warp::squared_diff_mean_s8_part,
        resize_bilinear_s8: movement::resize_bilinear_s8_part,
        pixel_shuffle_s8: movement::pixel_shuffle_s8_part,
        max_pool_s8: pool::max_pool_s8_part,
        convex_upsample_s16: upsample::convex_upsample_s16_part,
    }
};

/// The table of a SIMD path whose CPU token `$cpu` implements every family's `*Loops` trait:
/// each entry is the family's driver instantiated with the token. A path that replaces a driver
/// for some op (the dot-product QKᵀ) overrides that field with struct-update syntax.
#[cfg_attr(not(any(target_arch = "x86_64", target_arch = "aarch64")), allow(unused_macros))]
macro_rules! driven_table {
    ($name:expr, $cpu:expr) => {
        $crate::kernels::table::PartKernels {
            name: $name,
            conv2d: |s, p, i, r, o, x| $crate::kernels::conv2d::conv2d_s8_packed_rows($cpu, s, p, i, r, o, x),
            conv2d_winograd: |s, p, i, r, o, x| {
                $crate::kernels::conv2d::conv2d_s8_winograd_rows($cpu, s, p, i, r, o, x)
            },
            winograd_in_tiles: true,
            attention_matrix: |s, p, q, k, r, o, x| {
                $crate::kernels::attention::attention_matrix_s8_rows($cpu, s, p, q, k, r, o, x)
            },
            attention_apply: |s, p, a, v, r, o, x| {
                $crate::kernels::attention::attention_apply_s8_rows($cpu, s, p, a, v, r, o, x)
            },
            window_attention: |s, p, qk, v, r, o, x| {
                $crate::kernels::attention::window_attention_s8_rows($cpu, s, p, qk, v, r, o, x)
            },
            add_s8: |s, p, a, b, r, o, x| $crate::kernels::elementwise::add_s8_part($cpu, s, p, a, b, r, o, x),
            requantize_s8_s8: |s, p, i, r, o, x| {
                $crate::kernels::elementwise::requantize_s8_s8_part($cpu, s, p, i, r, o, x)
            },
            requantize_s16_s8: |s, p, i, r, o, x| {
                $crate::kernels::elementwise::requantize_s16_s8_part($cpu, s, p, i, r, o, x)
            },
            lut_s8: |s, t, i, r, o, x| $crate::kernels::elementwise::lut_s8_part($cpu, s, t, i, r, o, x),
            lut_s8_to_s16: |s, t, i, r, o, x| $crate::kernels::elementwise::lut_s8_to_s16_part($cpu, s, t, i, r, o, x),
            mul_q15: |s, a, b, r, o, x| $crate::kernels::elementwise::mul_q15_part($cpu, s, a, b, r, o, x),
            add_s16: |s, p, a, b, r, o, x| $crate::kernels::elementwise::add_s16_part($cpu, s, p, a, b, r, o, x),
            gru_update_q15: |s, h, z, q, r, o, x| {
                $crate::kernels::elementwise::gru_update_q15_part($cpu, s, h, z, q, r, o, x)
            },
            concat_channels_s8: |s, i, r, o, x| $crate::kernels::movement::concat_channels_s8_part($cpu, s, i, r, o, x),
            slice_channels_s8: |s, p, i, r, o, x| {
                $crate::kernels::movement::slice_channels_s8_part($cpu, s, p, i, r, o, x)
            },
            layer_norm_s8: |s, p, i, r, o, x| $crate::kernels::norm::layer_norm_s8_part($cpu, s, p, i, r, o, x),
            warp_s8: |s, p, f, d, t, k, r, o, x| $crate::kernels::warp::warp_s8_part($cpu, s, p, f, d, t, k, r, o, x),
            squared_diff_mean_s8: |s, p, f, w, r, o, x| {
                $crate::kernels::warp::squared_diff_mean_s8_part($cpu, s, p, f, w, r, o, x)
            },
            resize_bilinear_s8: |s, i, r, o, x| $crate::kernels::movement::resize_bilinear_s8_part($cpu, s, i, r, o, x),
            pixel_shuffle_s8: |s, i, r, o, x| $crate::kernels::movement::pixel_shuffle_s8_part($cpu, s, i, r, o, x),
            max_pool_s8: |s, i, r, o, x| $crate::kernels::movement::max_pool_s8_part($cpu, s, i, r, o, x),
            convex_upsample_s16: |s, p, m, d, r, o, x| {
                $crate::kernels::upsample::convex_upsample_s16_part($cpu, s, p, m, d, r, o, x)
            },
        }
    };
}
#[cfg_attr(not(any(target_arch = "x86_64", target_arch = "aarch64")), allow(unused_imports))]
pub(crate) use driven_table;
