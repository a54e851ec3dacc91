//! The movement family's driver, shared by every SIMD path: channel concatenation and channel
//! slice (each optionally requantized), bilinear resize and pixel shuffle.
//!
//! A part kernel here checks its arguments with the reference's own `check_*` function (the same
//! checks in the same order, so the same errors), cuts out what the part reads and hands it to
//! the path's inner loop ([`MovementLoops`]), the only per-ISA code. No scratch on any path.

use core::ops::Range;

use crate::kernels::reference::movement::{
    check_concat_part, check_slice_part, scratch_bytes as movement_scratch_bytes, ConcatInput, ConcatShape,
    RequantS8Params, SliceShape,
};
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
