//! The convolution family's driver, shared by every SIMD path: int8 convolution with packed
//! weights (an implicit GEMM over an im2col panel in the per-worker scratch).
//!
//! The part kernel checks its arguments with the reference's `check_packed` (the same checks in
//! the same order, so the same errors), hands the path exactly
//! [`conv2d_bytes`](crate::kernels::scratch::conv2d_bytes) of scratch and calls its inner loop
//! ([`Conv2dLoops`]): panel filling, the micro-kernel and the epilogue are the only per-ISA code.
//!
//! The Winograd convolutions (`reference::winograd`) have their own driver here with the same
//! shape: the reference's `check_winograd`, exactly
//! [`conv2d_winograd_bytes`](crate::kernels::scratch::conv2d_winograd_bytes) of scratch, and the
//! path's [`Conv2dLoops::conv2d_winograd`] (`F(2×2, 3×3)`) or [`Conv2dLoops::conv2d_winograd_1d`]
//! (`F(4, 5)`, 1×5 and 5×1) by the shape's variant; a path without Winograd loops inherits the
//! provided methods, which run its direct loops on the same op (the same bytes).

use core::ops::Range;

use crate::kernels::reference::conv2d::check_packed;
use crate::kernels::reference::winograd::{check_winograd, WinogradConv2dParams, WinogradVariant};
use crate::kernels::reference::PackedConv2dParams;
use crate::kernels::scratch::{conv2d_bytes, conv2d_winograd_bytes, WINOGRAD_BLOCK_TILES};
use crate::kernels::{Conv2dShape, KernelError};

/// The inner loops of one ISA, with the reference's bytes.
///
/// # Safety
/// The arguments passed `check_packed` (`out_w` its output width), `output` holds
/// `pixels.len() · out_c` codes and `scratch` is exactly `conv2d_bytes(shape)` long; `self`
/// proves the CPU runs the method's instructions.
pub(crate) trait Conv2dLoops: Copy {
    /// Output pixels `pixels` (flat `oy · out_w + ox`) into `output`.
    #[allow(clippy::too_many_arguments)]
    unsafe fn conv2d(
        self,
        shape: &Conv2dShape,
        params: &PackedConv2dParams<'_>,
        input: &[i8],
        out_w: usize,
        pixels: Range<usize>,
        output: &mut [i8],
        scratch: &mut [u8],
    );

    /// Output pixels `pixels` of a 3×3 Winograd convolution (`check_winograd` passed, `scratch`
    /// is exactly `conv2d_winograd_bytes(shape)` long). Provided: the direct loops on
    /// `params.direct`, for paths without Winograd loops.
    #[allow(clippy::too_many_arguments)]
    unsafe fn conv2d_winograd(
        self,
        shape: &Conv2dShape,
        params: &WinogradConv2dParams<'_>,
        input: &[i8],
        out_w: usize,
        pixels: Range<usize>,
        output: &mut [i8],
        scratch: &mut [u8],
    ) {
        // SAFETY: this method's contract.
        unsafe { direct_on_winograd(self, shape, params, input, out_w, pixels, output, scratch) }
    }

    /// Output pixels `pixels` of a 1×5 or 5×1 Winograd convolution (`F(4, 5)`; the contract of
    /// [`conv2d_winograd`](Self::conv2d_winograd)). Provided: the direct loops on
    /// `params.direct`, for paths without 1-D Winograd loops.
    #[allow(clippy::too_many_arguments)]
    unsafe fn conv2d_winograd_1d(
        self,
        shape: &Conv2dShape,
        params: &WinogradConv2dParams<'_>,
        input: &[i8],
        out_w: usize,
        pixels: Range<usize>,
        output: &mut [i8],
        scratch: &mut [u8],
    ) {
        // SAFETY: this method's contract.
        unsafe { direct_on_winograd(self, shape, params, input, out_w, pixels, output, scratch) }
    }
}

/// The direct loops of `cpu` on a Winograd op's `params.direct`.
///
/// # Safety
/// The contract of [`Conv2dLoops::conv2d_winograd`].
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn direct_on_winograd<L: Conv2dLoops>(
    cpu: L,
    shape: &Conv2dShape,
    params: &WinogradConv2dParams<'_>,
    input: &[i8],
    out_w: usize,
    pixels: Range<usize>,
    output: &mut [i8],
    scratch: &mut [u8],
) {
    // SAFETY: `check_winograd` ran `check_packed` on `params.direct`; `conv2d_bytes` ≤
    // `conv2d_winograd_bytes` = the scratch's length.
    unsafe {
        cpu.conv2d(
            shape,
            &params.direct,
            input,
            out_w,
            pixels,
            output,
            &mut scratch[..conv2d_bytes(shape)],
        )
    }
}

/// [`conv2d_s8_packed_rows`](crate::kernels::reference::conv2d_s8_packed_rows) on `cpu`'s inner
/// loops: output pixels `pixels` into `output` (`pixels.len() · out_c` codes), with at least
/// [`conv2d_bytes`] bytes of `scratch`.
pub(crate) fn conv2d_s8_packed_rows<L: Conv2dLoops>(
    cpu: L,
    shape: &Conv2dShape,
    params: &PackedConv2dParams<'_>,
    input: &[i8],
    pixels: Range<usize>,
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let need = conv2d_bytes(shape);
    let (_, out_w) = check_packed(shape, params, input, &pixels, output, (need, scratch.len()))?;
    // SAFETY: `check_packed` proved every length the kernel indexes by (input, packed weights,
    // bias, multipliers, the output part, `need` bytes of scratch).
    unsafe { cpu.conv2d(shape, params, input, out_w, pixels, output, &mut scratch[..need]) };
    Ok(())
}

/// [`conv2d_s8_winograd_rows`](crate::kernels::reference::winograd::conv2d_s8_winograd_rows) on
/// `cpu`'s inner loops: output pixels `pixels` into `output` (`pixels.len() · out_c` codes), with
/// at least [`conv2d_winograd_bytes`] bytes of `scratch`.
pub(crate) fn conv2d_s8_winograd_rows<L: Conv2dLoops>(
    cpu: L,
    shape: &Conv2dShape,
    params: &WinogradConv2dParams<'_>,
    input: &[i8],
    pixels: Range<usize>,
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let need = conv2d_winograd_bytes(shape);
    let (_, out_w) = check_winograd(shape, params, input, &pixels, output, (need, scratch.len()))?;
    let scratch = &mut scratch[..need];
    // SAFETY: `check_winograd` proved every length the loops index by (`check_packed`'s, the
    // transformed weights and bias, `need` bytes of scratch) and the shape's variant (stride 1,
    // dilation 1, the kernel of the method called).
    unsafe {
        match WinogradVariant::of(shape) {
            Some(WinogradVariant::F2x2K3x3) => {
                cpu.conv2d_winograd(shape, params, input, out_w, pixels, output, scratch)
            }
            _ => cpu.conv2d_winograd_1d(shape, params, input, out_w, pixels, output, scratch),
        }
    }
    Ok(())
}

/// The output tiles of one part of a Winograd convolution, as the paths' Winograd loops walk
/// them: the rows of the variant's `th × tw` tiles that hold the part's pixels, flattened (tile
/// `t` is `(ty0 + t / tiles_w, t % tiles_w)`), and which of a tile's pixels the part holds.
pub(crate) struct WinogradTiles {
    out_h: usize,
    out_w: usize,
    tile: (usize, usize),
    tiles_w: usize,
    ty0: usize,
    /// Tiles of the part's rows of tiles.
    pub(crate) count: usize,
    pixels: Range<usize>,
}

impl WinogradTiles {
    /// The tiles of output pixels `pixels` (not empty) of a Winograd `shape` (`check_winograd`
    /// passed: stride 1, one of the variants' kernels) with output width `out_w`.
    pub(crate) fn of(shape: &Conv2dShape, out_w: usize, pixels: &Range<usize>) -> Self {
        let (th, tw) = WinogradVariant::of(shape).map_or((1, 1), WinogradVariant::tile);
        let tiles_w = out_w.div_ceil(tw);
        let ty0 = pixels.start / out_w / th;
        let ty1 = (pixels.end - 1) / out_w / th + 1;
        Self {
            out_h: shape.in_h + shape.padding.top + shape.padding.bottom + 1 - shape.kernel_h,
            out_w,
            tile: (th, tw),
            tiles_w,
            ty0,
            count: (ty1 - ty0) * tiles_w,
            pixels: pixels.clone(),
        }
    }

    /// `(ty, tx)` of tile `t`.
    pub(crate) fn tile(&self, t: usize) -> (usize, usize) {
        (self.ty0 + t / self.tiles_w, t % self.tiles_w)
    }

    /// The output row (from the part's first pixel) of pixel `k` (row-major in the tile: `[y00,
    /// y01, y10, y11]` for 2×2) of tile `(ty, tx)`; `None` where it lies outside the map or the
    /// part.
    pub(crate) fn row(&self, (ty, tx): (usize, usize), k: usize) -> Option<usize> {
        let (th, tw) = self.tile;
        let (oy, ox) = (th * ty + k / tw, tw * tx + k % tw);
        let pixel = oy * self.out_w + ox;
        (oy < self.out_h && ox < self.out_w && self.pixels.contains(&pixel)).then(|| pixel - self.pixels.start)
    }
}

/// The Winograd loops' two scratch regions, both 32-aligned: the transformed-input panel
/// (`points · WINOGRAD_BLOCK_TILES · kp` i16) and the transform-domain sums of one block of 8
/// channels (`points · WINOGRAD_BLOCK_TILES · 8` i32), `points` the variant's.
///
/// # Safety
/// `scratch` holds at least `winograd_loops_bytes(shape)` bytes, `kp` is the shape's `k_padded`
/// and `points` its variant's (checked by the driver).
pub(crate) unsafe fn winograd_regions(scratch: &mut [u8], kp: usize, points: usize) -> (*mut i16, *mut i32) {
    let align = scratch.as_ptr().align_offset(32).min(32);
    // SAFETY: `winograd_loops_bytes` = points · MR · kp · 2 + points · MR · 32 + 64 covers both
    // regions after `align ≤ 32` bytes; the panel's bytes are a multiple of 32 (kp a multiple of
    // 4).
    unsafe {
        let panel = scratch.as_mut_ptr().add(align).cast::<i16>();
        (panel, panel.add(points * WINOGRAD_BLOCK_TILES * kp).cast::<i32>())
    }
}
