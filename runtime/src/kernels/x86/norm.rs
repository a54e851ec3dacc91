//! AVX2 layer norm: the inner loops of the norm family's driver ([`crate::kernels::norm`]),
//! bit-identical to the reference part kernel [`layer_norm_s8_part`](crate::kernels::reference::norm::layer_norm_s8_part):
//! the same contract (the driver checks with the reference's `check_*` helpers), the same scratch
//! (none) and the same bytes. Nothing allocates; per-call tables live on the stack (a few KiB at most).
//!
//! # LayerNorm
//!
//! Per token, `S1 = Σ d` and `S2 = Σ d²` (`d = x − z_in` as i16) with `vpmaddwd` (`d · 1`, `d · d`)
//! in i32 lanes, reduced every 65536 channels (a lane then holds at most `4096 · 2 · 255² < 2^31`,
//! the block sums fit an i32 and a u32): the reference's i64 sums in another order. The inverse
//! standard deviation is computed per token by the scalar statements of
//! [`inverse_std`](crate::kernels::reference::norm::inverse_std), with one change: the exact floor
//! square root comes from an f64 estimate corrected by integer comparisons, the same integer as
//! the reference's digit-by-digit `isqrt_u64` (unit tests compare both functions). Per value,
//! everything else of the reference is evaluated in 64-bit lanes (even and odd channels of 8):
//!
//! - `a = N·d − S1` in i32 (`|N·d| < 2^30`, `|S1| < 2^30`: exact; the reference's clamp to
//!   `±2^30` never acts since `|a| ≤ 255·(N − 1)`), negated for `γ < 0` by `vpsignd`;
//! - the combined multiplier [`mul_multipliers`](crate::kernels::reference::norm::mul_multipliers)
//!   of `inv = (R, s_i)` and `G_c = (M_c, s_c)`: `P = R·M_c` by `vpmuludq` (`P < 2^62`; both
//!   mantissas are in `[2^30, 2^31)` or `M_c = 0`), `h = [P ≥ 2^61]`, `m = (P + 2^(29 + h)) >> (30 + h)`
//!   (both candidates computed, one selected), `m = 2^31` (possible only for `h = 0`) replaced by
//!   `2^30` with the shift plus one, shift `s = s_i + s_c − 1 + h + ov`. A zero `M_c` gives `P = 0`,
//!   so `m = 0`, and a constant token (`inv = None`) is run with `R = 0`: `m = 0` as well;
//! - `scale_rounded`: `t = 31 − s`, at least 2 (`s_i ≤ 19`, `s_c ≤ 10`, `h + ov ≤ 1`) and clamped to
//!   at most 62. Where the reference has the zero multiplier (`s < −31`), or `m = 0`, both give 0:
//!   `|a · m| < 2^61`, so `(a·m + 2^61) >> 62 = 0` with our `t = 62`, and `(0 + 2^(t−1)) >> t = 0`
//!   for every `t`. Then `a · m` by `vpmuldq`, `+ 2^(t−1)`, and the arithmetic shift as
//!   `srl(x ⊕ s, t) ⊕ s` with `s` the sign mask of `x` (`⌊x / 2^t⌋ = −⌊(−x − 1) / 2^t⌋ − 1`);
//! - `+ β_c + 2^11`, `sra(·, 12) = srl(· ⊕ 2^63, 12) − 2^51`, `+ z_out`, the clamp in 64 bits.
//!
//! The per-channel constants are rearranged (even/odd, i64) once per chunk of 128 channels and
//! block of 16 tokens, on the stack.
//!

use core::arch::x86_64::*;

#[allow(unused_imports)]
use super::lanes::*;
use super::Avx2;
use crate::kernels::norm::NormLoops;
use crate::kernels::reference::norm::{inverse_std_with, isqrt_correct};
use crate::kernels::reference::norm::{NormChannel, NormParams, AFFINE_FRAC_BITS};
use crate::quant::Multiplier;

// ---------------------------------------------------------------------------------------------
// LayerNorm

/// Tokens whose statistics are computed before the affine pass over a channel chunk.
const LN_TOKENS: usize = 16;
/// Channels per chunk of rearranged per-channel constants (a multiple of 8).
const LN_CHUNK: usize = 128;
/// Groups of 8 channels per chunk.
const LN_GROUPS: usize = LN_CHUNK / 8;

/// The per-channel constants of one chunk: for group `g` of 8 channels, `[g][0]` holds the even
/// channels (0, 2, 4, 6) and `[g][1]` the odd ones in 64-bit lanes.
#[repr(C, align(32))]
struct LnChunk {
    /// `G_c.mantissa`.
    gm: [[[i64; 4]; 2]; LN_GROUPS],
    /// `−G_c.shift`.
    ngs: [[[i64; 4]; 2]; LN_GROUPS],
    /// `β_c + 2^11`.
    beta: [[[i64; 4]; 2]; LN_GROUPS],
    /// `−1` for `γ_c < 0`, else 1 (channel order).
    sign: [[i32; 8]; LN_GROUPS],
}

impl LnChunk {
    const fn new() -> Self {
        Self {
            gm: [[[0; 4]; 2]; LN_GROUPS],
            ngs: [[[0; 4]; 2]; LN_GROUPS],
            beta: [[[0; 4]; 2]; LN_GROUPS],
            sign: [[1; 8]; LN_GROUPS],
        }
    }

    /// Rearranges `channels` (at most `LN_CHUNK`); the lanes past them up to a multiple of 8 get
    /// harmless constants (their results are discarded).
    fn fill(&mut self, channels: &[NormChannel]) {
        for j in 0..channels.len().next_multiple_of(8) {
            let (g, l) = (j / 8, j % 8);
            let (par, lane) = (l % 2, l / 2);
            let (gm, ngs, beta, sign) = match channels.get(j) {
                Some(ch) => (
                    ch.gamma.mantissa as i64,
                    -(ch.gamma.shift as i64),
                    ch.beta as i64 + (1 << (AFFINE_FRAC_BITS - 1)),
                    if ch.gamma_negative { -1 } else { 1 },
                ),
                None => (0, 0, 0, 1),
            };
            self.gm[g][par][lane] = gm;
            self.ngs[g][par][lane] = ngs;
            self.beta[g][par][lane] = beta;
            self.sign[g][l] = sign;
        }
    }
}

/// Per-token constants: the inverse standard deviation (`R = 0` for a constant token) and `S1`.
#[derive(Clone, Copy, Default)]
struct LnToken {
    /// `inv.mantissa`, or 0.
    r: i64,
    /// `31 − inv.shift` (31 for a constant token).
    tb: i64,
    /// `S1` (`|S1| ≤ 255 · 2^22 < 2^30`).
    s1: i32,
}

/// Per-call vector constants of the LayerNorm affine pass.
struct LnConsts {
    z_in: __m256i,
    n: __m256i,
    sign: __m256i,
    c2p29: __m256i,
    c2p30: __m256i,
    c2p61m1: __m256i,
    c2p31m1: __m256i,
    c3p30: __m256i,
    c61: __m256i,
    one: __m256i,
    /// `z_out − 2^51`: the correction of the emulated `sra(·, 12)` plus the zero point.
    zoff: __m256i,
    lo: __m256i,
    hi: __m256i,
}

impl LnConsts {
    #[target_feature(enable = "avx2")]
    fn new(params: &NormParams<'_>, channels: usize) -> Self {
        Self {
            z_in: _mm256_set1_epi32(params.input_zero_point),
            n: _mm256_set1_epi32(channels as i32),
            sign: _mm256_set1_epi64x(i64::MIN),
            c2p29: _mm256_set1_epi64x(1 << 29),
            c2p30: _mm256_set1_epi64x(1 << 30),
            c2p61m1: _mm256_set1_epi64x((1 << 61) - 1),
            c2p31m1: _mm256_set1_epi64x((1 << 31) - 1),
            c3p30: _mm256_set1_epi64x(3 << 30),
            c61: _mm256_set1_epi64x(61),
            one: _mm256_set1_epi64x(1),
            zoff: _mm256_set1_epi64x(params.output_zero_point as i64 - (1i64 << (63 - AFFINE_FRAC_BITS))),
            lo: _mm256_set1_epi64x(params.range.lo as i64),
            hi: _mm256_set1_epi64x(params.range.hi as i64),
        }
    }
}

/// `⌊√x⌋`, exactly [`isqrt_u64`](crate::kernels::reference::norm::isqrt_u64)'s result: the f64
/// square root is within `2^-20` of `√x` (both roundings are relative `2^-53`, and `√x < 2^32`),
/// so the estimate is the floor or one off it, and the integer correction makes it exact.
#[inline]
fn isqrt_fast(x: u64) -> u64 {
    // The correctly rounded square root (`sqrtpd`; `f64::sqrt` needs std); saturating cast.
    // SAFETY: SSE2 is part of every x86-64 target (this module is x86-64 only).
    let root = unsafe { _mm_cvtsd_f64(_mm_sqrt_pd(_mm_set1_pd(x as f64))) };
    isqrt_correct(x, root as u64)
}

/// [`inverse_std`](crate::kernels::reference::norm::inverse_std) with [`isqrt_fast`] for the
/// floor square root (the reference's statements otherwise, hence the same result for every
/// argument; checked against it by this module's tests).
fn inverse_std_fast(n: usize, s1: i64, s2: i64, eps: u64) -> Option<Multiplier> {
    inverse_std_with(n, s1, s2, eps, isqrt_fast)
}

/// `(Σ d, Σ d²)` over a token, `d = x − z` (module documentation).
#[target_feature(enable = "avx2")]
fn ln_sums(x: &[i8], z: i32) -> (i64, i64) {
    let zv = _mm256_set1_epi16(z as i16);
    let ones = _mm256_set1_epi16(1);
    let (mut s1, mut s2) = (0i64, 0i64);
    let full = x.len() / 16 * 16;
    // 4096 vectors per block: an i32 lane then holds at most 4096 · 2 · 255² < 2^31.
    for block in x[..full].chunks(16 * 4096) {
        let (mut a1, mut a2) = (_mm256_setzero_si256(), _mm256_setzero_si256());
        for v in block.chunks_exact(16) {
            // SAFETY: `v` holds 16 bytes; unaligned load.
            let x16 = _mm256_cvtepi8_epi16(unsafe { _mm_loadu_si128(v.as_ptr().cast()) });
            let d = _mm256_sub_epi16(x16, zv); // in [-255, 255]
            a1 = _mm256_add_epi32(a1, _mm256_madd_epi16(d, ones));
            a2 = _mm256_add_epi32(a2, _mm256_madd_epi16(d, d));
        }
        // |Σ d| ≤ 255 · 65536 < 2^31 and 0 ≤ Σ d² ≤ 65025 · 65536 < 2^32 per block.
        s1 += hsum_i32(a1) as i64;
        s2 += hsum_i32(a2) as u32 as i64;
    }
    for &v in &x[full..] {
        let d = (v as i32 - z) as i64;
        s1 += d;
        s2 += d * d;
    }
    (s1, s2)
}

/// The affine part of 4 values in 64-bit lanes (module documentation): `a` in the low dwords,
/// the channel constants `gm`, `ngs`, `beta`, the token's `r`, `tb`. Returns the clamped codes.
#[target_feature(enable = "avx2")]
#[inline]
#[allow(clippy::too_many_arguments)]
fn ln_half(a: __m256i, gm: __m256i, ngs: __m256i, beta: __m256i, r: __m256i, tb: __m256i, k: &LnConsts) -> __m256i {
    // mul_multipliers(inv, G_c): P < 2^62, so the signed compare tests P ≥ 2^61.
    let p = _mm256_mul_epu32(r, gm);
    let h = _mm256_cmpgt_epi64(p, k.c2p61m1); // −1 where P ≥ 2^61
    let m_hi = _mm256_srli_epi64::<31>(_mm256_add_epi64(p, k.c2p30));
    let m_lo = _mm256_srli_epi64::<30>(_mm256_add_epi64(p, k.c2p29));
    let m = _mm256_blendv_epi8(m_lo, m_hi, h);
    // m = 2^31 (only m_lo can reach it) is 2^30 with the shift plus one.
    let ov = _mm256_cmpgt_epi64(m, k.c2p31m1);
    let m = _mm256_xor_si256(m, _mm256_and_si256(ov, k.c3p30));
    // t − 1 = 31 − s = (31 − s_i) − s_c − h − ov (the masks are −1): a small integer ≥ 1
    // (s ≤ 29). Above 61 (s < −31, the zero multiplier) it is clamped to 61: then
    // |a · m| < 2^61 and the rounded result is 0, as for the zero multiplier (module doc).
    let t1 = _mm256_add_epi64(_mm256_add_epi64(_mm256_add_epi64(tb, ngs), h), ov);
    let t1 = _mm256_min_epi32(t1, k.c61); // dword min: exact on small non-negative 64-bit values
    let t = _mm256_add_epi64(t1, k.one);
    // scale_rounded(a, m): |a · m| < 2^61, plus 2^(t−1) ≤ 2^61 fits; sra(x, t) as
    // srl(x ⊕ s, t) ⊕ s with s the sign mask of x.
    let x = _mm256_add_epi64(_mm256_mul_epi32(a, m), _mm256_sllv_epi64(k.one, t1));
    let s = _mm256_cmpgt_epi64(_mm256_setzero_si256(), x);
    let q = _mm256_xor_si256(_mm256_srlv_epi64(_mm256_xor_si256(x, s), t), s);
    // z_out + ((q + β + 2^11) >> 12), the shift as srl(y ⊕ 2^63, 12) − 2^51; clamped.
    let y = _mm256_add_epi64(q, beta);
    let y = _mm256_add_epi64(
        _mm256_srli_epi64::<AFFINE_FRAC_BITS>(_mm256_xor_si256(y, k.sign)),
        k.zoff,
    );
    let y = _mm256_blendv_epi8(y, k.hi, _mm256_cmpgt_epi64(y, k.hi));
    _mm256_blendv_epi8(y, k.lo, _mm256_cmpgt_epi64(k.lo, y))
}

/// 8 output codes of one token (codes `x8` in the low 8 bytes) for channel group `g` of `chunk`.
#[target_feature(enable = "avx2")]
#[inline]
fn ln_group(x8: __m128i, chunk: &LnChunk, g: usize, tok: &LnToken, k: &LnConsts) -> __m128i {
    // R in every dword: `vpmuludq` reads the low one (a 64-bit broadcast with a zero high dword
    // lets LLVM widen the product to a full 64-bit multiply).
    let r = _mm256_set1_epi32(tok.r as i32);
    let tb = _mm256_set1_epi64x(tok.tb);
    let s1 = _mm256_set1_epi32(tok.s1);
    // SAFETY (loads): each array row is 32 bytes inside `chunk`; unaligned loads.
    let ld = |p: &[i64; 4]| unsafe { _mm256_loadu_si256(p.as_ptr().cast()) };
    // SAFETY: as above, 8 i32s.
    let sign = unsafe { _mm256_loadu_si256(chunk.sign[g].as_ptr().cast()) };
    let d = _mm256_sub_epi32(_mm256_cvtepi8_epi32(x8), k.z_in);
    // N·d − S1: |N·d| < 2^30 and |S1| < 2^30, exact in i32; negated for γ < 0.
    let a = _mm256_sign_epi32(_mm256_sub_epi32(_mm256_mullo_epi32(d, k.n), s1), sign);
    let even = ln_half(
        a,
        ld(&chunk.gm[g][0]),
        ld(&chunk.ngs[g][0]),
        ld(&chunk.beta[g][0]),
        r,
        tb,
        k,
    );
    let odd = ln_half(
        _mm256_srli_epi64::<32>(a),
        ld(&chunk.gm[g][1]),
        ld(&chunk.ngs[g][1]),
        ld(&chunk.beta[g][1]),
        r,
        tb,
        k,
    );
    narrow8(interleave_even_odd(even, odd))
}

/// # Safety
/// AVX2; `rows` and `out` hold the same whole number of tokens of `c` channels, and
/// `params.channels` has `c` entries with checked multipliers.
#[target_feature(enable = "avx2")]
unsafe fn layer_norm_avx2(params: &NormParams<'_>, c: usize, rows: &[i8], out: &mut [i8]) {
    let k = LnConsts::new(params, c);
    let mut chunk = LnChunk::new();
    let z_in = params.input_zero_point;
    for (blk_in, blk_out) in rows.chunks(LN_TOKENS * c).zip(out.chunks_mut(LN_TOKENS * c)) {
        let mut toks = [LnToken::default(); LN_TOKENS];
        for (tok, x) in toks.iter_mut().zip(blk_in.chunks_exact(c)) {
            let (s1, s2) = ln_sums(x, z_in);
            *tok = match inverse_std_fast(c, s1, s2, params.eps) {
                Some(inv) => LnToken {
                    r: inv.mantissa as i64,
                    tb: 31 - inv.shift as i64,
                    s1: s1 as i32,
                },
                None => LnToken {
                    r: 0,
                    tb: 31,
                    s1: s1 as i32,
                },
            };
        }
        for c0 in (0..c).step_by(LN_CHUNK) {
            let len = LN_CHUNK.min(c - c0);
            chunk.fill(&params.channels[c0..c0 + len]);
            let full = len / 8;
            for (tok, (x, o)) in toks.iter().zip(blk_in.chunks_exact(c).zip(blk_out.chunks_exact_mut(c))) {
                let (x, o) = (&x[c0..c0 + len], &mut o[c0..c0 + len]);
                for g in 0..full {
                    // SAFETY: 8g + 8 ≤ len codes of `x` and `o`.
                    unsafe {
                        let v = ln_group(load8(x.as_ptr().add(8 * g)), &chunk, g, tok, &k);
                        store8(o.as_mut_ptr().add(8 * g), v);
                    }
                }
                let rem = len - 8 * full;
                if rem > 0 {
                    let mut xb = [0i8; 8];
                    xb[..rem].copy_from_slice(&x[8 * full..]);
                    let mut ob = [0i8; 8];
                    // SAFETY: both buffers hold 8 bytes.
                    unsafe { store8(ob.as_mut_ptr(), ln_group(load8(xb.as_ptr()), &chunk, full, tok, &k)) };
                    o[8 * full..].copy_from_slice(&ob[..rem]);
                }
            }
        }
    }
}

// SAFETY (every method): the trait's contract (the reference's checks passed); `self` proves
// AVX2 for the `#[target_feature]` loops called.
impl NormLoops for Avx2 {
    #[inline(always)]
    unsafe fn layer_norm(self, params: &NormParams<'_>, c: usize, rows: &[i8], out: &mut [i8]) {
        unsafe { layer_norm_avx2(params, c, rows, out) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::reference::norm::{check_inverse_std, check_isqrt};

    #[test]
    fn isqrt_fast_is_the_floor_square_root() {
        check_isqrt(isqrt_fast);
    }

    #[test]
    fn inverse_std_fast_matches_reference() {
        check_inverse_std(inverse_std_fast);
    }
}
