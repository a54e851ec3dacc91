//! The upsampling family's driver, shared by every SIMD path: the convex upsampling of the
//! inverse depth (RAFT's learned 3×3 softmax mask per output pixel).
//!
//! The part kernel checks its arguments with the reference's `check_convex_upsample` (the same
//! checks in the same order, so the same errors) and hands them to the path's inner loop
//! ([`UpsampleLoops`]), the only per-ISA code. No scratch on any path.

use core::ops::Range;

use crate::kernels::reference::upsample::{
    check_convex_upsample, convex_upsample_scratch_bytes, ConvexUpsampleParams, ConvexUpsampleShape, CONVEX_EXP_LEN,
    CONVEX_TAPS,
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

/// [`convex_upsample_s16_part`](crate::kernels::reference::upsample::convex_upsample_s16_part)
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

/// The reference formula for one output value from the differences `m − c_k` (`d[k]`): the
/// scalar tail of every path.
#[inline(always)]
pub(crate) fn convex_value(d: [u8; CONVEX_TAPS], taps: &[i64; CONVEX_TAPS], table: &[u32; CONVEX_EXP_LEN]) -> i16 {
    let (mut num, mut den) = (0i64, 0i64);
    for (&dk, &t) in d.iter().zip(taps) {
        let e = table[dk as usize] as i64;
        num += e * t;
        den += e;
    }
    // den ≥ E[0] > 0; |num| < 2^52.
    let val = (2 * num + den).div_euclid(2 * den);
    val.clamp(i16::MIN as i64, i16::MAX as i64) as i16
}
