//! The norm family's driver, shared by every SIMD path: layer norm over tokens.
//!
//! The part kernel checks its arguments with the reference's `check_layer_norm` (the same checks
//! in the same order, so the same errors), cuts the part's tokens out of the input and hands them
//! to the path's inner loop ([`NormLoops`]), the only per-ISA code. No scratch on any path.

use core::ops::Range;

use crate::kernels::reference::norm::{
    check_layer_norm, scratch_bytes as norm_scratch_bytes, LayerNormShape, NormParams,
};
use crate::kernels::KernelError;

/// The inner loops of one ISA, with the reference's bytes.
///
/// # Safety (of every method)
/// The arguments passed the reference's check as stated; `self` proves the CPU runs the
/// method's instructions.
pub(crate) trait NormLoops: Copy {
    /// Layer norm of the tokens in `rows` (`rows.len() / c` tokens of `c` channels) into `out`
    /// (`rows.len()` codes); `params` passed `check_layer_norm` for `c` channels.
    unsafe fn layer_norm(self, params: &NormParams<'_>, c: usize, rows: &[i8], out: &mut [i8]);
}

/// [`layer_norm_s8_part`](crate::kernels::reference::norm::layer_norm_s8_part) on `cpu`'s inner
/// loop.
pub(crate) fn layer_norm_s8_part<L: NormLoops>(
    cpu: L,
    shape: &LayerNormShape,
    params: &NormParams<'_>,
    input: &[i8],
    tokens: Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let scratch = (norm_scratch_bytes(shape), scratch.len());
    check_layer_norm(shape, params, input.len(), &tokens, out_part.len(), scratch)?;
    let c = shape.channels;
    let rows = &input[tokens.start * c..tokens.end * c];
    // SAFETY: the lengths were checked (`out_part` holds `rows.len()` codes).
    unsafe { cpu.layer_norm(params, c, rows, out_part) };
    Ok(())
}
