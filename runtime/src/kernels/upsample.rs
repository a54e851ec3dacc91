//! The upsampling family's driver, shared by every SIMD path: the convex upsampling of the
//! inverse depth (RAFT's learned 3×3 softmax mask per output pixel).
//!
//! The part kernel checks its arguments with the reference's `check_convex_upsample` (the same
//! checks in the same order, so the same errors) and hands them to the path's inner loop
//! ([`UpsampleLoops`]), the only per-ISA code. No scratch on any path.

use core::ops::Range;

use crate::kernels::reference::attention::{
    check_convex_upsample, convex_upsample_scratch_bytes, ConvexUpsampleParams, ConvexUpsampleShape, CONVEX_EXP_LEN,
};
use crate::kernels::KernelError;

/// The inner loops of one ISA, with the reference's bytes.
///
/// # Safety (of every method)
/// The arguments passed the reference's check; `self` proves the CPU runs the method's
/// instructions.
pub(crate) trait UpsampleLoops: Copy {
    /// Output rows `rows` of the convex upsampling into `out`; the arguments passed
    /// `check_convex_upsample`.
    unsafe fn convex_upsample(
        self,
        shape: &ConvexUpsampleShape,
        exp_table: &[u32; CONVEX_EXP_LEN],
        mask: &[i8],
        inv: &[i16],
        rows: Range<usize>,
        out: &mut [i16],
    );
}

/// [`convex_upsample_s16_part`](crate::kernels::reference::attention::convex_upsample_s16_part)
/// on `cpu`'s inner loop.
#[allow(clippy::too_many_arguments)]
pub(crate) fn convex_upsample_s16_part<L: UpsampleLoops>(
    cpu: L,
    shape: &ConvexUpsampleShape,
    params: &ConvexUpsampleParams<'_>,
    mask: &[i8],
    inv: &[i16],
    rows: Range<usize>,
    out_part: &mut [i16],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let scratch = (convex_upsample_scratch_bytes(shape), scratch.len());
    check_convex_upsample(shape, params, mask.len(), inv.len(), &rows, out_part.len(), scratch)?;
    // SAFETY: every length was checked.
    unsafe { cpu.convex_upsample(shape, params.exp_table, mask, inv, rows, out_part) };
    Ok(())
}
