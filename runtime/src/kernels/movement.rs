//! The movement family's driver, shared by every SIMD path: channel concatenation and channel
//! slice (each optionally requantized), bilinear resize, pixel shuffle and max pool.
//!
//! A part kernel here checks its arguments with the reference's own `check_*` function (the same
//! checks in the same order, so the same errors), cuts out what the part reads and hands it to
//! the path's inner loop ([`MovementLoops`]), the only per-ISA code. No scratch on any path.

use core::ops::Range;

use crate::kernels::reference::movement::{
    check_concat_part, check_pixel_shuffle, check_resize_bilinear, check_slice_part,
    scratch_bytes as movement_scratch_bytes, ConcatInput, ConcatShape, PixelShuffleShape, RequantS8Params,
    ResampleShape, SliceShape,
};
use crate::kernels::reference::pool::{check_max_pool, scratch_bytes as pool_scratch_bytes, MaxPoolShape};
use crate::kernels::KernelError;

/// The inner loops of one ISA, with the reference's bytes.
///
/// # Safety (of every method)
/// The arguments passed the reference's check as stated per method; `self` proves the CPU runs
/// the method's instructions.
pub(crate) trait MovementLoops: Copy {
    /// Pixels `pixels` of the concatenation of `inputs` into `out` (`pixels.len() · out_c`
    /// codes); the arguments passed `check_concat_part` with output channels `out_c`.
    unsafe fn concat(self, inputs: &[ConcatInput<'_>], pixels: Range<usize>, out_c: usize, out: &mut [i8]);
    /// Channels `start .. start + len` of the `n ≥ 1` pixels in `src` (`n · channels` codes) into
    /// `out` (`n · len` codes), requantized by `requant` if given; the arguments passed
    /// `check_slice_part`.
    unsafe fn slice(self, shape: &SliceShape, requant: Option<&RequantS8Params>, src: &[i8], n: usize, out: &mut [i8]);
    /// Output rows `rows` of the bilinear resize into `out`; the arguments passed
    /// `check_resize_bilinear`.
    unsafe fn resize_bilinear(self, shape: &ResampleShape, input: &[i8], rows: Range<usize>, out: &mut [i8]);
    /// Output rows `rows` of the pixel shuffle (output width `out_w`, channels `out_c`) into
    /// `out`; the arguments passed `check_pixel_shuffle`.
    unsafe fn pixel_shuffle(
        self,
        shape: &PixelShuffleShape,
        input: &[i8],
        rows: Range<usize>,
        out_w: usize,
        out_c: usize,
        out: &mut [i8],
    );
    /// Output rows `rows` of the max pool (output width `out_w`) into `out`; the arguments
    /// passed `check_max_pool`.
    unsafe fn max_pool(self, shape: &MaxPoolShape, input: &[i8], rows: Range<usize>, out_w: usize, out: &mut [i8]);
}

/// [`concat_channels_s8_part`](crate::kernels::reference::movement::concat_channels_s8_part) on
/// `cpu`'s inner loop.
pub(crate) fn concat_channels_s8_part<L: MovementLoops>(
    cpu: L,
    shape: &ConcatShape,
    inputs: &[ConcatInput<'_>],
    pixels: Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let scratch = (movement_scratch_bytes(shape), scratch.len());
    let out_c = check_concat_part(shape, inputs, &pixels, out_part.len(), scratch)?;
    // SAFETY: the checks proved every input's length (`h·w·channels`), the requantization
    // parameters, `pixels ⊆ 0..h·w` and `out_part.len() = pixels.len() · out_c`.
    unsafe { cpu.concat(inputs, pixels, out_c, out_part) };
    Ok(())
}

/// [`slice_channels_s8_part`](crate::kernels::reference::movement::slice_channels_s8_part) on
/// `cpu`'s inner loop.
pub(crate) fn slice_channels_s8_part<L: MovementLoops>(
    cpu: L,
    shape: &SliceShape,
    requant: Option<&RequantS8Params>,
    input: &[i8],
    pixels: Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let scratch = (movement_scratch_bytes(shape), scratch.len());
    check_slice_part(shape, requant, input.len(), &pixels, out_part.len(), scratch)?;
    let n = pixels.len();
    if n == 0 {
        return Ok(());
    }
    let src = &input[pixels.start * shape.channels..pixels.end * shape.channels];
    // SAFETY: `start + len ≤ channels` and `out_part.len() = n · len` (checked); `src` holds the
    // part's n pixels.
    unsafe { cpu.slice(shape, requant, src, n, out_part) };
    Ok(())
}

/// [`resize_bilinear_s8_part`](crate::kernels::reference::movement::resize_bilinear_s8_part) on
/// `cpu`'s inner loop.
pub(crate) fn resize_bilinear_s8_part<L: MovementLoops>(
    cpu: L,
    shape: &ResampleShape,
    input: &[i8],
    rows: Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let scratch = (movement_scratch_bytes(shape), scratch.len());
    check_resize_bilinear(shape, input.len(), &rows, out_part.len(), scratch)?;
    // SAFETY: every length was checked.
    unsafe { cpu.resize_bilinear(shape, input, rows, out_part) };
    Ok(())
}

/// [`pixel_shuffle_s8_part`](crate::kernels::reference::movement::pixel_shuffle_s8_part) on
/// `cpu`'s inner loop.
pub(crate) fn pixel_shuffle_s8_part<L: MovementLoops>(
    cpu: L,
    shape: &PixelShuffleShape,
    input: &[i8],
    rows: Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let scratch = (movement_scratch_bytes(shape), scratch.len());
    let (_, out_w, out_c) = check_pixel_shuffle(shape, input.len(), &rows, out_part.len(), scratch)?;
    // SAFETY: every length was checked.
    unsafe { cpu.pixel_shuffle(shape, input, rows, out_w, out_c, out_part) };
    Ok(())
}

/// [`max_pool_s8_part`](crate::kernels::reference::max_pool_s8_part) on `cpu`'s inner loop.
pub(crate) fn max_pool_s8_part<L: MovementLoops>(
    cpu: L,
    shape: &MaxPoolShape,
    input: &[i8],
    rows: Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let scratch = (pool_scratch_bytes(shape), scratch.len());
    let (_, out_w) = check_max_pool(shape, input.len(), &rows, out_part.len(), scratch)?;
    // SAFETY: every length was checked.
    unsafe { cpu.max_pool(shape, input, rows, out_w, out_part) };
    Ok(())
}
