//! NEON convex upsampling: the inner loops of the upsample family's driver ([`crate::kernels::upsample`]),
//! bit-identical to the reference part kernel [`convex_upsample_s16_part`](crate::kernels::reference::upsample::convex_upsample_s16_part):
//! the same contract (the driver checks with the reference's `check_*` helpers), the same scratch
//! (none) and the same bytes. Nothing allocates; per-call tables live on the stack (a few KiB at most).
//!
//! # Convex upsampling
//!
//! Eight consecutive `b` (for `f ≥ 8`) at a time: the maximum of the 9 mask codes by `smax`, the
//! differences `m − c_k` as u8 by one `sub` each; then per value the reference's i64 sums and
//! floor division on those differences (the table lookups are scalar: NEON has no gather).

use core::arch::aarch64::*;
use core::ops::Range;

use super::Neon;
use crate::kernels::reference::upsample::{ConvexUpsampleShape, CONVEX_EXP_LEN, CONVEX_TAPS};
use crate::kernels::upsample::{convex_value, UpsampleLoops};

// ---------------------------------------------------------------------------------------------
// Convex upsampling

/// 8 output values `b .. b + 8` (mask codes at `m + k·f² + off`).
///
/// # Safety
/// NEON; `m + k·f² + off .. + 8` is readable for every `k < 9`.
#[target_feature(enable = "neon")]
#[inline]
unsafe fn convex8(
    m: *const i8,
    off: usize,
    f2: usize,
    taps: &[i64; CONVEX_TAPS],
    table: &[u32; CONVEX_EXP_LEN],
    out: &mut [i16],
) {
    // SAFETY: the caller's contract.
    let codes: [int8x8_t; CONVEX_TAPS] = core::array::from_fn(|k| unsafe { vld1_s8(m.add(k * f2 + off)) });
    let mx = codes.iter().fold(codes[0], |a, &c| vmax_s8(a, c));
    // m − c_k in [0, 255] as u8.
    let mut d = [[0u8; 8]; CONVEX_TAPS];
    for (dk, &c) in d.iter_mut().zip(&codes) {
        // SAFETY: `dk` holds 8 bytes.
        unsafe { vst1_u8(dk.as_mut_ptr(), vreinterpret_u8_s8(vsub_s8(mx, c))) };
    }
    for (l, o) in out.iter_mut().enumerate().take(8) {
        *o = convex_value(d.map(|dk| dk[l]), taps, table);
    }
}

/// # Safety
/// NEON; the arguments passed `check_convex_upsample`.
#[target_feature(enable = "neon")]
unsafe fn convex_neon(
    shape: &ConvexUpsampleShape,
    table: &[u32; CONVEX_EXP_LEN],
    mask: &[i8],
    inv: &[i16],
    rows: Range<usize>,
    out: &mut [i16],
) {
    let ConvexUpsampleShape {
        height,
        width,
        factor: f,
    } = *shape;
    let f2 = f * f;
    let mc = CONVEX_TAPS * f2;
    let out_w = f * width;
    for (oy, out_row) in rows.zip(out.chunks_exact_mut(out_w)) {
        let (y, a) = (oy / f, oy % f);
        for x in 0..width {
            let mut taps = [0i64; CONVEX_TAPS];
            for (k, t) in taps.iter_mut().enumerate() {
                let (ty, tx) = ((y + k / 3) as isize - 1, (x + k % 3) as isize - 1);
                if ty >= 0 && tx >= 0 && (ty as usize) < height && (tx as usize) < width {
                    *t = inv[ty as usize * width + tx as usize] as i64;
                }
            }
            let m = &mask[(y * width + x) * mc..][..mc];
            let o = &mut out_row[f * x..][..f];
            if f >= 8 {
                let mut b = 0;
                while b + 8 <= f {
                    // SAFETY: k·f² + a·f + b + 8 ≤ k·f² + f² ≤ mc for k < 9.
                    unsafe { convex8(m.as_ptr(), a * f + b, f2, &taps, table, &mut o[b..]) };
                    b += 8;
                }
                if b < f {
                    // The last 8 values again (the same values where they overlap).
                    // SAFETY: as above with b = f − 8.
                    unsafe { convex8(m.as_ptr(), a * f + f - 8, f2, &taps, table, &mut o[f - 8..]) };
                }
            } else {
                for (bb, ob) in o.iter_mut().enumerate() {
                    let code = |k: usize| m[k * f2 + a * f + bb];
                    let mx = (0..CONVEX_TAPS).map(code).fold(i8::MIN, i8::max);
                    let d = core::array::from_fn(|k| (mx as i32 - code(k) as i32) as u8);
                    *ob = convex_value(d, &taps, table);
                }
            }
        }
    }
}

// SAFETY (every method): the trait's contract (the reference's checks passed); `self` proves
// NEON for the `#[target_feature]` loops called.
impl UpsampleLoops for Neon {
    #[inline(always)]
    unsafe fn convex_upsample(
        self,
        shape: &ConvexUpsampleShape,
        exp_table: &[u32; CONVEX_EXP_LEN],
        mask: &[i8],
        inv: &[i16],
        rows: Range<usize>,
        out: &mut [i16],
    ) {
        unsafe { convex_neon(shape, exp_table, mask, inv, rows, out) }
    }
}
