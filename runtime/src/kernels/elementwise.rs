//! The elementwise family's driver, shared by every SIMD path: int8 add, requantization
//! (int8 → int8, int16 → int8), lookup tables (int8 → int8, int8 → int16), and the Q15 / int16
//! ops of the GRU (product, rescaled add, state update).
//!
//! A part kernel here checks its arguments with the reference's own `check_*` function (the same
//! checks in the same order, so the same errors), cuts the part's element range out of the inputs
//! and hands equal-length slices to the path's inner loop ([`ElementwiseLoops`]). The inner loops
//! are the only per-ISA code; they carry `#[target_feature]` and are proved runnable by the
//! token `self` (made only where the CPU has the instructions). No scratch on any path.

use core::ops::Range;

use crate::kernels::reference::add::{check_add_s8_part, scratch_bytes as add_scratch_bytes, AddParams};
use crate::kernels::reference::gru::{
    check_add_s16_part, check_gru_update_q15_part, check_lut_s8_to_s16_part, check_mul_q15_part,
    scratch_bytes as gru_scratch_bytes, AddS16Params,
};
use crate::kernels::reference::lut::{check_elementwise_part, scratch_bytes as lut_scratch_bytes, LUT_S8_LEN};
use crate::kernels::reference::movement::{
    check_requantize_s16_s8_part, check_requantize_s8_s8_part, scratch_bytes as movement_scratch_bytes,
    RequantS16S8Params, RequantS8Params,
};
use crate::kernels::{Buffer, ElementwiseShape, KernelError};

/// The inner loops of one ISA. Every method computes `out[i]` from element `i` of its inputs for
/// every `i < out.len()`, with the reference's arithmetic.
///
/// # Safety (of every method)
/// Every input slice has `out.len()` elements and the parameters passed the reference's check;
/// `self` proves the CPU runs the method's instructions.
pub(crate) trait ElementwiseLoops: Copy {
    /// int8 add with rescaling ([`add_s8_part`](crate::kernels::reference::add::add_s8_part)).
    unsafe fn add_s8(self, p: &AddParams, a: &[i8], b: &[i8], out: &mut [i8]);
    /// int8 → int8 requantization.
    unsafe fn requantize_s8_s8(self, p: &RequantS8Params, input: &[i8], out: &mut [i8]);
    /// int16 → int8 requantization.
    unsafe fn requantize_s16_s8(self, p: &RequantS16S8Params, input: &[i16], out: &mut [i8]);
    /// `table[x + 128]`.
    unsafe fn lut_s8(self, table: &[i8; LUT_S8_LEN], input: &[i8], out: &mut [i8]);
    /// `table[x + 128]` into int16.
    unsafe fn lut_s8_to_s16(self, table: &[i16; LUT_S8_LEN], input: &[i8], out: &mut [i16]);
    /// The Q15 product.
    unsafe fn mul_q15(self, a: &[i16], b: &[i16], out: &mut [i16]);
    /// The rescaled int16 add.
    unsafe fn add_s16(self, p: &AddS16Params, a: &[i16], b: &[i16], out: &mut [i16]);
    /// The GRU update `h + z · (q − h)` in Q15.
    unsafe fn gru_update_q15(self, h: &[i16], z: &[i16], q: &[i16], out: &mut [i16]);
}

/// [`add_s8_part`](crate::kernels::reference::add::add_s8_part) on `cpu`'s inner loop.
#[allow(clippy::too_many_arguments)]
pub(crate) fn add_s8_part<L: ElementwiseLoops>(
    cpu: L,
    shape: &ElementwiseShape,
    params: &AddParams,
    a: &[i8],
    b: &[i8],
    range: Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let scratch = (add_scratch_bytes(shape), scratch.len());
    check_add_s8_part(shape, params, a, b, &range, out_part.len(), scratch)?;
    // SAFETY: the checks proved `range` inside both inputs and the part's length, so the three
    // slices have one length; the parameters are valid.
    unsafe { cpu.add_s8(params, &a[range.clone()], &b[range], out_part) };
    Ok(())
}

/// [`requantize_s8_s8_part`](crate::kernels::reference::movement::requantize_s8_s8_part) on
/// `cpu`'s inner loop.
pub(crate) fn requantize_s8_s8_part<L: ElementwiseLoops>(
    cpu: L,
    shape: &ElementwiseShape,
    params: &RequantS8Params,
    input: &[i8],
    range: Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let scratch = (movement_scratch_bytes(shape), scratch.len());
    check_requantize_s8_s8_part(shape, params, input.len(), &range, out_part.len(), scratch)?;
    // SAFETY: the slices have one length (checked); the parameters are valid.
    unsafe { cpu.requantize_s8_s8(params, &input[range], out_part) };
    Ok(())
}

/// [`requantize_s16_s8_part`](crate::kernels::reference::movement::requantize_s16_s8_part) on
/// `cpu`'s inner loop.
pub(crate) fn requantize_s16_s8_part<L: ElementwiseLoops>(
    cpu: L,
    shape: &ElementwiseShape,
    params: &RequantS16S8Params,
    input: &[i16],
    range: Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let scratch = (movement_scratch_bytes(shape), scratch.len());
    check_requantize_s16_s8_part(shape, params, input.len(), &range, out_part.len(), scratch)?;
    // SAFETY: the slices have one length (checked); the parameters are valid.
    unsafe { cpu.requantize_s16_s8(params, &input[range], out_part) };
    Ok(())
}

/// [`lut_s8_part`](crate::kernels::reference::lut::lut_s8_part) on `cpu`'s inner loop.
pub(crate) fn lut_s8_part<L: ElementwiseLoops>(
    cpu: L,
    shape: &ElementwiseShape,
    table: &[i8; LUT_S8_LEN],
    input: &[i8],
    range: Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let scratch = (lut_scratch_bytes(shape), scratch.len());
    check_elementwise_part(shape, &[(Buffer::Input, input.len())], &range, out_part.len(), scratch)?;
    // SAFETY: the slices have one length (checked).
    unsafe { cpu.lut_s8(table, &input[range], out_part) };
    Ok(())
}

/// [`lut_s8_to_s16_part`](crate::kernels::reference::gru::lut_s8_to_s16_part) on `cpu`'s inner
/// loop.
pub(crate) fn lut_s8_to_s16_part<L: ElementwiseLoops>(
    cpu: L,
    shape: &ElementwiseShape,
    table: &[i16; LUT_S8_LEN],
    input: &[i8],
    range: Range<usize>,
    out_part: &mut [i16],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let scratch = (gru_scratch_bytes(shape), scratch.len());
    check_lut_s8_to_s16_part(shape, input, &range, out_part.len(), scratch)?;
    // SAFETY: the slices have one length (checked).
    unsafe { cpu.lut_s8_to_s16(table, &input[range], out_part) };
    Ok(())
}

/// [`mul_q15_part`](crate::kernels::reference::gru::mul_q15_part) on `cpu`'s inner loop.
pub(crate) fn mul_q15_part<L: ElementwiseLoops>(
    cpu: L,
    shape: &ElementwiseShape,
    a: &[i16],
    b: &[i16],
    range: Range<usize>,
    out_part: &mut [i16],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let scratch = (gru_scratch_bytes(shape), scratch.len());
    check_mul_q15_part(shape, a, b, &range, out_part.len(), scratch)?;
    // SAFETY: the three slices have one length (checked).
    unsafe { cpu.mul_q15(&a[range.clone()], &b[range], out_part) };
    Ok(())
}

/// [`add_s16_part`](crate::kernels::reference::gru::add_s16_part) on `cpu`'s inner loop.
#[allow(clippy::too_many_arguments)]
pub(crate) fn add_s16_part<L: ElementwiseLoops>(
    cpu: L,
    shape: &ElementwiseShape,
    params: &AddS16Params,
    a: &[i16],
    b: &[i16],
    range: Range<usize>,
    out_part: &mut [i16],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let scratch = (gru_scratch_bytes(shape), scratch.len());
    check_add_s16_part(shape, params, a, b, &range, out_part.len(), scratch)?;
    // SAFETY: the three slices have one length (checked); the multipliers are valid.
    unsafe { cpu.add_s16(params, &a[range.clone()], &b[range], out_part) };
    Ok(())
}

/// [`gru_update_q15_part`](crate::kernels::reference::gru::gru_update_q15_part) on `cpu`'s inner
/// loop.
#[allow(clippy::too_many_arguments)]
pub(crate) fn gru_update_q15_part<L: ElementwiseLoops>(
    cpu: L,
    shape: &ElementwiseShape,
    h: &[i16],
    z: &[i16],
    q: &[i16],
    range: Range<usize>,
    out_part: &mut [i16],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let scratch = (gru_scratch_bytes(shape), scratch.len());
    check_gru_update_q15_part(shape, (h, z, q), &range, out_part.len(), scratch)?;
    let (h, z, q) = (&h[range.clone()], &z[range.clone()], &q[range]);
    // SAFETY: the four slices have one length (checked).
    unsafe { cpu.gru_update_q15(h, z, q, out_part) };
    Ok(())
}
