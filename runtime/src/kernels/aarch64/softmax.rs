//! The exact softmax of one row on NEON (quantization spec 3, the definition and its proofs in
//! [`reference::softmax`](crate::kernels::reference::softmax)), for the window tiles and the CTA
//! matrix of the NEON and dot-product paths ([`super::attention`]), bit-identical to
//! `softmax_row_by`.
//!
//! `smaxv` gives the maximum (the callers' `logits_max`); `d = m − l` in wrapping i32 is the u32
//! difference; `exp_q31` lane-wise: `min(d, EXP_RANGE)` (the high table has one extra entry 0, so
//! `d ≥ EXP_RANGE` gives 0), one 64-bit entry per lane for the high factor and its shift and one
//! 32-bit entry for the low factor (NEON has no gather), `M · LO` with `umull`, and `urshl` by
//! `−(31 + S[h])`, which is the reference's `(prod + 2^(t−1)) >> t`. The `e_j` overwrite the
//! logits and are summed in u64 (`uadalp`; no saturation possible, `S ≤ N · 2^31 < 2^63`). `R`
//! is the same scalar division, and `p = (e · R + 2^45) >> 46` is `umull`, the high words (`uzp2`:
//! `⌊e R / 2^32⌋`) and a rounding narrowing shift by 14 (`rshrn`), equal because
//! `⌊(⌊y⌋ + a) / b⌋ = ⌊(y + a) / b⌋` for integers `a`, `b > 0`. Tails use the reference's scalar
//! formulas. 36 instructions per 4 exps.

use core::arch::aarch64::*;

use crate::kernels::reference::softmax::{
    exp_q31, EXP_HI_LEN, EXP_HI_MANTISSA, EXP_HI_SHIFT, EXP_LO, EXP_LO_LEN, EXP_RANGE, PROB_ONE, RECIP_SHIFT,
};

/// The high factor and its shift in one 64-bit entry per `h`: `M[h]` in the upper 32 bits and
/// `−t = −(31 + S[h])` in the lower ones, so that one load per lane gives both, `uzp2` gathers the
/// four `M`, and the entries themselves are `urshl`'s shift operands (it reads the signed low byte
/// of each 64-bit lane: `−t ≥ −63`). One more entry, 0, for `h = EXP_RANGE >> 8` (every
/// `d ≥ EXP_RANGE`): `M = 0`, so the product and the result are 0 (shifted by 0).
static EXP_HI_PAIRS: [u64; EXP_HI_LEN + 1] = {
    let mut t = [0u64; EXP_HI_LEN + 1];
    let mut h = 0;
    while h < EXP_HI_LEN {
        let neg_t = -(31 + EXP_HI_SHIFT[h] as i32);
        t[h] = ((EXP_HI_MANTISSA[h] as u64) << 32) | neg_t as u32 as u64;
        h += 1;
    }
    t
};
/// The low exp table.
static EXP_LO_T: [u32; EXP_LO_LEN] = EXP_LO;
const _: () = {
    // The shifts fit `urshl`'s signed byte; h = 89 is the extra entry.
    let mut h = 0;
    while h < EXP_HI_LEN {
        assert!(31 + EXP_HI_SHIFT[h] as u32 <= 63);
        h += 1;
    }
    assert!(EXP_RANGE >> 8 == EXP_HI_LEN as u32 && EXP_LO_LEN == 256);
    // p = (e · R + 2^45) >> 46 is taken as (⌊e · R / 2^32⌋ + 2^13) >> 14.
    assert!(RECIP_SHIFT == 46);
};

/// `exp_q31(d)` of 4 u32 lanes, exactly as the scalar function (each result ≤ 2^31).
#[target_feature(enable = "neon")]
#[inline]
fn exp4(d: uint32x4_t) -> uint32x4_t {
    let dc = vminq_u32(d, vdupq_n_u32(EXP_RANGE));
    // h ≤ 89 (89 only for d ≥ EXP_RANGE), l ≤ 255.
    let h = vshrq_n_u32::<8>(dc);
    let l = vandq_u32(dc, vdupq_n_u32(EXP_LO_LEN as u32 - 1));
    let (mut hs, mut ls) = ([0u32; 4], [0u32; 4]);
    // SAFETY: both arrays hold 4 u32s.
    unsafe {
        vst1q_u32(hs.as_mut_ptr(), h);
        vst1q_u32(ls.as_mut_ptr(), l);
    }
    // SAFETY: every hs[i] ≤ 89 < EXP_HI_PAIRS.len() and every ls[i] ≤ 255 < EXP_LO_T.len() (above).
    let (pairs, lo) = unsafe {
        (
            [0, 1, 2, 3].map(|i| *EXP_HI_PAIRS.get_unchecked(hs[i] as usize)),
            [0, 1, 2, 3].map(|i| *EXP_LO_T.get_unchecked(ls[i] as usize)),
        )
    };
    // SAFETY: `pairs` holds 4 u64s, `lo` 4 u32s.
    let (p01, p23, lo) = unsafe {
        (
            vld1q_u64(pairs.as_ptr()),
            vld1q_u64(pairs.as_ptr().add(2)),
            vld1q_u32(lo.as_ptr()),
        )
    };
    let m = vuzp2q_u32(vreinterpretq_u32_u64(p01), vreinterpretq_u32_u64(p23));
    // (M · LO + 2^(t−1)) >> t: M · LO < 2^63, urshl by the entries' low bytes (−t) rounds
    // without overflow.
    let e_lo = vrshlq_u64(vmull_u32(vget_low_u32(m), vget_low_u32(lo)), vreinterpretq_s64_u64(p01));
    let e_hi = vrshlq_u64(vmull_high_u32(m, lo), vreinterpretq_s64_u64(p23));
    vuzp1q_u32(vreinterpretq_u32_u64(e_lo), vreinterpretq_u32_u64(e_hi))
}

/// The softmax of `row[..len]` exactly as `softmax_row_by`, given its maximum `m`, written as
/// `p ^ xor` (u16 bits) to `out[..len]`. `row` is overwritten with the `e_j` (u32 bits).
/// `1 ≤ len < 2^32`.
#[target_feature(enable = "neon")]
pub(super) fn softmax_neon(row: &mut [i32], len: usize, m: i32, out: &mut [u16], xor: u16) {
    let row = &mut row[..len];
    let out = &mut out[..len];
    let full = len / 4 * 4;
    // e_j = exp_q31(m − l_j) over l_j, S = Σ e_j (no saturation: S ≤ len · 2^31 < 2^63).
    let vm = vdupq_n_s32(m);
    let mut vsum = vdupq_n_u64(0);
    for c in row[..full].chunks_exact_mut(4) {
        // SAFETY: `c` holds 4 i32s.
        let l = unsafe { vld1q_s32(c.as_ptr()) };
        // m − l in [0, 2^32): the wrapping i32 difference is its u32 bits.
        let e = exp4(vreinterpretq_u32_s32(vsubq_s32(vm, l)));
        vsum = vpadalq_u32(vsum, e);
        // SAFETY: as above.
        unsafe { vst1q_s32(c.as_mut_ptr(), vreinterpretq_s32_u32(e)) };
    }
    let mut sum = vaddvq_u64(vsum);
    for l in &mut row[full..] {
        let e = exp_q31((m as i64 - *l as i64) as u32);
        sum += e as u64;
        *l = e as i32;
    }
    // The reference's reciprocal: sum ≥ exp_q31(0) = 2^31 > 0, so r < 2^31.
    let r = ((PROB_ONE as u64) << RECIP_SHIFT) / sum;
    // p_j = (e_j · R + 2^45) >> 46 (≤ 65535) = (⌊e_j · R / 2^32⌋ + 2^13) >> 14, then ^ xor.
    let vr = vdupq_n_u32(r as u32);
    let vx = vdupq_n_u16(xor);
    let full8 = len / 8 * 8;
    let high = |e: uint32x4_t| {
        let lo = vreinterpretq_u32_u64(vmull_u32(vget_low_u32(e), vget_low_u32(vr)));
        let hi = vreinterpretq_u32_u64(vmull_high_u32(e, vr));
        vuzp2q_u32(lo, hi)
    };
    for (src, dst) in row[..full8].chunks_exact(8).zip(out[..full8].chunks_exact_mut(8)) {
        // SAFETY: `src` holds 8 i32s, `dst` 8 u16s.
        unsafe {
            let (e0, e1) = (vld1q_u32(src.as_ptr().cast()), vld1q_u32(src.as_ptr().add(4).cast()));
            let p = vrshrn_high_n_u32::<14>(vrshrn_n_u32::<14>(high(e0)), high(e1));
            vst1q_u16(dst.as_mut_ptr(), veorq_u16(p, vx));
        }
    }
    for (o, &e) in out[full8..].iter_mut().zip(&row[full8..]) {
        let p = ((e as u32 as u64 * r + (1u64 << (RECIP_SHIFT - 1))) >> RECIP_SHIFT) as u16;
        *o = p ^ xor;
    }
}
