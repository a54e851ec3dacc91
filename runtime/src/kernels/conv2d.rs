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
use crate::kernels::scratch::{conv2d_bytes, conv2d_winograd_bytes};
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
unsafe fn direct_on_winograd<L: Conv2dLoops>(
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
