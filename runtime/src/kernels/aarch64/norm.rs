//! NEON layer norm: the inner loops of the norm family's driver ([`crate::kernels::norm`]),
//! bit-identical to the reference part kernel [`layer_norm_s8_part`](crate::kernels::reference::norm::layer_norm_s8_part):
//! the same contract (the driver checks with the reference's `check_*` helpers), the same scratch
//! (none) and the same bytes. Nothing allocates; per-call tables live on the stack (a few KiB at most).
//!
//! # LayerNorm
//!
//! Per token, `Σ x` by `sadalp` (i16 lanes, emptied into i32 lanes every 64 vectors) and
//! `Σ d² = Σ |x − z|²` by `sabd`, `umull`, `uadalp` (u32 lanes, reduced every 64 vectors): the
//! reference's sums in another order (`S1 = Σ x − N·z`). The inverse standard deviation is the
//! reference's `inverse_std` with the exact floor square root taken from an f64 estimate (`fsqrt`)
//! corrected by integer comparisons. Per value, in the channels' natural order:
//!
//! - `a = N·d − S1` in i32 (`|a| ≤ 255·(N − 1) < 2^30`: the reference's clamp never acts);
//! - the combined multiplier of `inv = (R, s_i)` and `G_c = (M_c, s_c)`: `P = R·M_c` by `umull`
//!   (`P < 2^62`), `m_lo = (P + 2^29) >> 30` and `m_hi = (P + 2^30) >> 31` by `rshrn`. Where
//!   `m_lo ≥ 2^31` (`P ≥ 2^61 − 2^29`: the reference's `P ≥ 2^61` case, or its carry to `2^31`,
//!   whose `2^30` is then `m_hi`), the reference uses `m_hi` with the shift plus one: here `m_hi`
//!   with `a` doubled (`2|a| < 2^31`), the same product over the same power of two. So the shift
//!   is always `t = 32 − s_i − s_c`, and a zero `M_c` or a constant token (`R = 0`) gives `m = 0`;
//! - the sign of `γ` is folded into `m` (`m < 2^31`), `X = a·m` by `smull` (`|X| < 2^62`), and
//!   `srshl` by `−t` is `⌊(X + 2^(t−1)) / 2^t⌋` in infinite precision, for every `t` up to 84: where
//!   the reference has the zero multiplier (`t > 62`, `|X| < 2^63`) it gives 0 as well;
//! - `+ β_c + 2^12·z_out` (i64), `sqrshrn #12` (the `+ 2^11` and the arithmetic shift), then the
//!   saturating narrowings and `smax`/`smin`: saturation is monotone and the identity on the int8
//!   range, so it does not change the clamp.
//!
//! The per-channel constants are laid out once per chunk of 128 channels (once per call for
//! `C ≤ 128`), for blocks of 16 tokens.
//!

use core::arch::aarch64::*;

use super::Neon;
use crate::kernels::norm::NormLoops;
use crate::kernels::reference::norm::{inverse_std_with, isqrt_correct};
use crate::kernels::reference::norm::{NormChannel, NormParams, AFFINE_FRAC_BITS};
use crate::quant::Multiplier;

// ---------------------------------------------------------------------------------------------
// LayerNorm

/// Tokens whose statistics are computed before the affine pass over a channel chunk.
const LN_TOKENS: usize = 16;
/// Channels per chunk of per-channel constants (a multiple of 16).
const LN_CHUNK: usize = 128;

/// The per-channel constants of one chunk, in channel order (padded entries are harmless).
#[repr(C, align(16))]
struct LnChunk {
    /// `G_c.mantissa`.
    gm: [u32; LN_CHUNK],
    /// `−1` for `γ_c < 0`, else 1.
    sign: [i32; LN_CHUNK],
    /// `G_c.shift − 32`.
    sc: [i64; LN_CHUNK],
    /// `β_c + 2^12 · z_out`.
    beta: [i64; LN_CHUNK],
}

impl LnChunk {
    const fn new() -> Self {
        Self {
            gm: [0; LN_CHUNK],
            sign: [1; LN_CHUNK],
            sc: [-32; LN_CHUNK],
            beta: [0; LN_CHUNK],
        }
    }

    /// Lays out `channels` (at most `LN_CHUNK`) from entry 0.
    fn fill(&mut self, channels: &[NormChannel], z_out: i32) {
        for (j, ch) in channels.iter().enumerate() {
            self.gm[j] = ch.gamma.mantissa as u32;
            self.sign[j] = if ch.gamma_negative { -1 } else { 1 };
            self.sc[j] = ch.gamma.shift as i64 - 32;
            self.beta[j] = ch.beta as i64 + ((z_out as i64) << AFFINE_FRAC_BITS);
        }
    }
}

/// Per-token constants: the inverse standard deviation (`R = 0` for a constant token) and `S1`.
#[derive(Clone, Copy, Default)]
struct LnToken {
    /// `inv.mantissa`, or 0.
    r: u32,
    /// `inv.shift`, or 0.
    si: i64,
    /// `S1` (`|S1| ≤ 255 · 2^22 < 2^30`).
    s1: i32,
}

/// `⌊√x⌋`, exactly [`isqrt_u64`](crate::kernels::reference::norm::isqrt_u64)'s result: the f64
/// square root is within `2^-20` of `√x` (both roundings are relative `2^-53`, and `√x < 2^32`),
/// so the estimate is the floor or one off it, and the integer correction makes it exact.
#[target_feature(enable = "neon")]
fn isqrt_fast(x: u64) -> u64 {
    // The correctly rounded square root (`fsqrt`); saturating cast.
    let root = vget_lane_f64::<0>(vsqrt_f64(vdup_n_f64(x as f64)));
    isqrt_correct(x, root as u64)
}

/// [`inverse_std`](crate::kernels::reference::norm::inverse_std) with [`isqrt_fast`] for the
/// floor square root (the reference's statements otherwise, hence the same result for every
/// argument; checked against it by this module's tests).
#[target_feature(enable = "neon")]
fn inverse_std_fast(n: usize, s1: i64, s2: i64, eps: u64) -> Option<Multiplier> {
    #[allow(clippy::redundant_closure)] // a `#[target_feature]` fn item is not an `Fn`
    inverse_std_with(n, s1, s2, eps, |x| isqrt_fast(x))
}

/// `(Σ d, Σ d²)` over a token, `d = x − z` (module documentation).
#[target_feature(enable = "neon")]
fn ln_sums(x: &[i8], z: i32) -> (i64, i64) {
    let zv = vdupq_n_s8(z as i8);
    let full = x.len() / 16 * 16;
    let mut sx = vdupq_n_s32(0);
    let mut s2 = 0u64;
    // 64 vectors per block: an i16 lane then holds at most 64 · 2 · 128 = 2^14, a u32 lane at
    // most 64 · 4 · 65025 < 2^25.
    for block in x[..full].chunks(16 * 64) {
        let mut a1 = vdupq_n_s16(0);
        let mut a2 = vdupq_n_u32(0);
        for v in block.chunks_exact(16) {
            // SAFETY: `v` holds 16 bytes; unaligned load.
            let xv = unsafe { vld1q_s8(v.as_ptr()) };
            a1 = vpadalq_s8(a1, xv);
            let d = vreinterpretq_u8_s8(vabdq_s8(xv, zv)); // |x − z| ≤ 255: exact
            a2 = vpadalq_u16(a2, vmull_u8(vget_low_u8(d), vget_low_u8(d)));
            a2 = vpadalq_u16(a2, vmull_high_u8(d, d));
        }
        sx = vpadalq_s16(sx, a1);
        s2 += vaddlvq_u32(a2);
    }
    // |Σ x| ≤ 128 · 2^22 < 2^31: the wrapping lane sum is exact.
    let mut s1 = vaddvq_s32(sx) as i64 - full as i64 * z as i64;
    let mut s2 = s2 as i64;
    for &v in &x[full..] {
        let d = (v as i32 - z) as i64;
        s1 += d;
        s2 += d * d;
    }
    (s1, s2)
}

/// Per-call constants of the LayerNorm affine pass.
#[derive(Clone, Copy)]
struct LnConsts {
    n: i32,
    z_in: int8x16_t,
    lo: int8x16_t,
    hi: int8x16_t,
}

/// 16 output codes of one token (codes at `x`) for the channels `j .. j + 16` of `chunk`.
///
/// # Safety
/// NEON; `x` readable and `o` writable for 16 bytes; `j + 16 ≤ LN_CHUNK`.
#[target_feature(enable = "neon")]
#[inline]
unsafe fn ln16(x: *const i8, o: *mut i8, chunk: &LnChunk, j: usize, tok: &LnToken, k: &LnConsts) {
    // SAFETY: the caller's contract; the chunk arrays hold j + 16 entries (unaligned loads).
    unsafe {
        let xv = vld1q_s8(x);
        let d16 = [
            vsubl_s8(vget_low_s8(xv), vget_low_s8(k.z_in)),
            vsubl_high_s8(xv, k.z_in),
        ];
        let negs1 = vdupq_n_s32(-tok.s1);
        let si = vdupq_n_s64(tok.si);
        let mut res = [vdupq_n_s32(0); 4];
        for (q, r) in res.iter_mut().enumerate() {
            let c = j + 4 * q;
            let dh = d16[q / 2];
            let d = if q % 2 == 0 {
                vmovl_s16(vget_low_s16(dh))
            } else {
                vmovl_high_s16(dh)
            };
            // N·d − S1: |N·d| < 2^30 and |S1| < 2^30, exact in i32.
            let a = vmlaq_n_s32(negs1, d, k.n);
            // The combined multiplier (module documentation).
            let gm = vld1q_u32(chunk.gm.as_ptr().add(c));
            let p0 = vmull_n_u32(vget_low_u32(gm), tok.r);
            let p1 = vmull_high_n_u32(gm, tok.r);
            let m_lo = vrshrn_high_n_u64::<30>(vrshrn_n_u64::<30>(p0), p1);
            let m_hi = vrshrn_high_n_u64::<31>(vrshrn_n_u64::<31>(p0), p1);
            let g = vcltzq_s32(vreinterpretq_s32_u32(m_lo));
            let m = vreinterpretq_s32_u32(vbslq_u32(g, m_hi, m_lo)); // < 2^31
            let m = vmulq_s32(m, vld1q_s32(chunk.sign.as_ptr().add(c)));
            let a = vaddq_s32(a, vandq_s32(a, vreinterpretq_s32_u32(g))); // doubled where g
            let x0 = vmull_s32(vget_low_s32(a), vget_low_s32(m));
            let x1 = vmull_high_s32(a, m);
            let nt0 = vaddq_s64(vld1q_s64(chunk.sc.as_ptr().add(c)), si);
            let nt1 = vaddq_s64(vld1q_s64(chunk.sc.as_ptr().add(c + 2)), si);
            let q0 = vaddq_s64(vrshlq_s64(x0, nt0), vld1q_s64(chunk.beta.as_ptr().add(c)));
            let q1 = vaddq_s64(vrshlq_s64(x1, nt1), vld1q_s64(chunk.beta.as_ptr().add(c + 2)));
            *r = vqrshrn_high_n_s64::<12>(vqrshrn_n_s64::<12>(q0), q1);
        }
        let h0 = vqmovn_high_s32(vqmovn_s32(res[0]), res[1]);
        let h1 = vqmovn_high_s32(vqmovn_s32(res[2]), res[3]);
        let b = vqmovn_high_s16(vqmovn_s16(h0), h1);
        vst1q_s8(o, vminq_s8(vmaxq_s8(b, k.lo), k.hi));
    }
}

/// The affine pass of one token over the chunk's `len` channels (`x`, `o` hold `len` codes).
#[target_feature(enable = "neon")]
fn ln_chunk_token(x: &[i8], o: &mut [i8], chunk: &LnChunk, tok: &LnToken, k: &LnConsts) {
    let len = x.len();
    if len >= 16 {
        let mut j = 0;
        while j + 16 <= len {
            // SAFETY: j + 16 ≤ len ≤ LN_CHUNK codes and entries.
            unsafe { ln16(x.as_ptr().add(j), o.as_mut_ptr().add(j), chunk, j, tok, k) };
            j += 16;
        }
        if j < len {
            // The last 16 channels again (same bytes where they overlap).
            // SAFETY: len − 16 + 16 = len.
            unsafe {
                ln16(
                    x.as_ptr().add(len - 16),
                    o.as_mut_ptr().add(len - 16),
                    chunk,
                    len - 16,
                    tok,
                    k,
                )
            };
        }
    } else {
        let mut xb = [0i8; 16];
        xb[..len].copy_from_slice(x);
        let mut ob = [0i8; 16];
        // SAFETY: both buffers hold 16 bytes; the chunk holds 16 ≤ LN_CHUNK entries.
        unsafe { ln16(xb.as_ptr(), ob.as_mut_ptr(), chunk, 0, tok, k) };
        o.copy_from_slice(&ob[..len]);
    }
}

/// The statistics of one token.
#[target_feature(enable = "neon")]
fn ln_token(x: &[i8], params: &NormParams<'_>) -> LnToken {
    let (s1, s2) = ln_sums(x, params.input_zero_point);
    match inverse_std_fast(x.len(), s1, s2, params.eps) {
        Some(inv) => LnToken {
            r: inv.mantissa as u32,
            si: inv.shift as i64,
            s1: s1 as i32,
        },
        None => LnToken {
            r: 0,
            si: 0,
            s1: s1 as i32,
        },
    }
}

/// # Safety
/// NEON; `rows` and `out` hold the same whole number of tokens of `c` channels, and
/// `params.channels` has `c` entries with checked multipliers.
#[target_feature(enable = "neon")]
unsafe fn layer_norm_neon(params: &NormParams<'_>, c: usize, rows: &[i8], out: &mut [i8]) {
    let k = LnConsts {
        n: c as i32,
        z_in: vdupq_n_s8(params.input_zero_point as i8),
        lo: vdupq_n_s8(params.range.lo as i8),
        hi: vdupq_n_s8(params.range.hi as i8),
    };
    let z_out = params.output_zero_point;
    let mut chunk = LnChunk::new();
    if c <= LN_CHUNK {
        chunk.fill(params.channels, z_out);
        for (x, o) in rows.chunks_exact(c).zip(out.chunks_exact_mut(c)) {
            let tok = ln_token(x, params);
            ln_chunk_token(x, o, &chunk, &tok, &k);
        }
        return;
    }
    for (blk_in, blk_out) in rows.chunks(LN_TOKENS * c).zip(out.chunks_mut(LN_TOKENS * c)) {
        let mut toks = [LnToken::default(); LN_TOKENS];
        for (tok, x) in toks.iter_mut().zip(blk_in.chunks_exact(c)) {
            *tok = ln_token(x, params);
        }
        for c0 in (0..c).step_by(LN_CHUNK) {
            // A last chunk under 16 channels starts 16 before the end (c > LN_CHUNK ≥ 16).
            let start = if c - c0 < 16 { c - 16 } else { c0 };
            let end = (c0 + LN_CHUNK).min(c);
            chunk.fill(&params.channels[start..end], z_out);
            for (tok, (x, o)) in toks.iter().zip(blk_in.chunks_exact(c).zip(blk_out.chunks_exact_mut(c))) {
                ln_chunk_token(&x[start..end], &mut o[start..end], &chunk, tok, &k);
            }
        }
    }
}

// SAFETY (every method): the trait's contract (the reference's checks passed); `self` proves
// NEON for the `#[target_feature]` loops called.
impl NormLoops for Neon {
    #[inline(always)]
    unsafe fn layer_norm(self, params: &NormParams<'_>, c: usize, rows: &[i8], out: &mut [i8]) {
        unsafe { layer_norm_neon(params, c, rows, out) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::reference::norm::{check_inverse_std, check_isqrt};

    #[test]
    fn neon_isqrt_fast_is_the_floor_square_root() {
        if Neon::detect().is_none() {
            return;
        }
        // SAFETY: NEON detected.
        check_isqrt(|x| unsafe { isqrt_fast(x) });
    }

    #[test]
    fn neon_inverse_std_fast_matches_reference() {
        if Neon::detect().is_none() {
            return;
        }
        // SAFETY: NEON detected.
        check_inverse_std(|n, s1, s2, eps| unsafe { inverse_std_fast(n, s1, s2, eps) });
    }
}
