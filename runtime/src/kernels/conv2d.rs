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

/// Where the im2col panel of a convolution can copy whole windows: the pixels whose taps all lie
/// inside the input (most of them), for which a kernel row is `kernel_w · in_c` consecutive input
/// codes,
/// the kernel rows `row_step` apart and the next output column's window `src_step` on. Shared
/// by every path's panel fill (the border pixels keep their per-tap loops).
pub(crate) struct PanelWindows {
    /// Input codes from one kernel row to the next.
    pub(crate) row_step: usize,
    /// Input codes from one output column's window to the next.
    pub(crate) src_step: usize,
    /// Input codes from a window's first tap to its last, plus one.
    pub(crate) window: usize,
    /// Output columns `ox_lo..ox_hi` have every tap column inside the input (none with a
    /// dilated width).
    ox_lo: usize,
    ox_hi: usize,
    /// y of the last kernel row relative to the first (padded frame).
    span_h: usize,
    in_h: usize,
    in_w: usize,
    in_c: usize,
    stride_h: usize,
    stride_w: usize,
    top: usize,
    left: usize,
}

impl PanelWindows {
    /// The windows of `shape` (checked) with `out_w` output columns.
    pub(crate) fn of(shape: &Conv2dShape, out_w: usize) -> Self {
        let span = (shape.kernel_w - 1) * shape.dilation_w;
        let (left, in_w, in_c) = (shape.padding.left, shape.in_w, shape.in_c);
        let span_h = (shape.kernel_h - 1) * shape.dilation_h;
        let run = shape.kernel_w * in_c;
        // ox · stride_w ≥ left and ox · stride_w + span < left + in_w.
        let ox_hi = if shape.dilation_w == 1 && left + in_w > span {
            ((left + in_w - 1 - span) / shape.stride_w + 1).min(out_w)
        } else {
            0
        };
        Self {
            row_step: shape.dilation_h * in_w * in_c,
            src_step: shape.stride_w * in_c,
            window: span_h * in_w * in_c + run,
            ox_lo: left.div_ceil(shape.stride_w),
            ox_hi,
            span_h,
            in_h: shape.in_h,
            in_w,
            in_c,
            stride_h: shape.stride_h,
            stride_w: shape.stride_w,
            top: shape.padding.top,
            left,
        }
    }

    /// Walks output pixels `p0..p0 + n` (panel rows `0..n`): each run of `m ≥ 1` pixels of one
    /// output row whose taps are all inside goes to `inside(r, m, src)` (`r` its first panel row,
    /// `src` the input codes of its `m` windows: window `i` from `i · src_step`, kernel row `ky` of
    /// it from `ky · row_step`), each other pixel to `border(r, oy, ox)`.
    #[inline(always)]
    pub(crate) fn walk(
        &self,
        input: &[i8],
        out_w: usize,
        (p0, n): (usize, usize),
        mut inside: impl FnMut(usize, usize, &[i8]),
        mut border: impl FnMut(usize, usize, usize),
    ) {
        if n == 0 || out_w == 0 {
            return;
        }
        let (mut oy, mut ox) = (p0 / out_w, p0 % out_w);
        let mut r = 0;
        while r < n {
            let done = match self.inside(oy, ox, n - r) {
                Some((m, first)) => {
                    inside(r, m, &input[first..][..(m - 1) * self.src_step + self.window]);
                    m
                }
                None => {
                    border(r, oy, ox);
                    1
                }
            };
            r += done;
            ox += done;
            if ox == out_w {
                ox = 0;
                oy += 1;
            }
        }
    }

    /// How many pixels from output pixel `(oy, ox)` on (at most `left_over ≥ 1`, all in output
    /// row `oy`) have every tap inside, and the input offset of the first one's first tap; `None`
    /// when `(oy, ox)` itself has a padded tap.
    #[inline(always)]
    fn inside(&self, oy: usize, ox: usize, left_over: usize) -> Option<(usize, usize)> {
        let y0 = oy * self.stride_h;
        if y0 < self.top || y0 + self.span_h >= self.top + self.in_h || ox < self.ox_lo || ox >= self.ox_hi {
            return None;
        }
        let m = (self.ox_hi - ox).min(left_over);
        let first = ((y0 - self.top) * self.in_w + ox * self.stride_w - self.left) * self.in_c;
        Some((m, first))
    }
}
