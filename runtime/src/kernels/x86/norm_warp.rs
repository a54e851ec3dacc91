//! AVX2 LayerNorm, feature warp, squared-difference cost, bilinear resize, pixel shuffle and convex
//! upsampling, bit-identical to the reference part kernels
//! [`layer_norm_s8_part`](crate::kernels::reference::norm::layer_norm_s8_part),
//! [`warp_s8_part`](crate::kernels::reference::warp::warp_s8_part),
//! [`squared_diff_mean_s8_part`](crate::kernels::reference::warp::squared_diff_mean_s8_part),
//! [`resize_bilinear_s8_part`](crate::kernels::reference::movement::resize_bilinear_s8_part),
//! [`pixel_shuffle_s8_part`](crate::kernels::reference::movement::pixel_shuffle_s8_part) and
//! [`convex_upsample_s16_part`](crate::kernels::reference::attention::convex_upsample_s16_part):
//! the same contract (the same checks in the same order through the shared `check_*` helpers),
//! the same scratch (none) and the same bytes. Nothing allocates; the few per-call tables live on
//! the stack (at most a few KiB).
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
//! # Warp
//!
//! The per-pixel geometry is the reference's own scalar f32 code (the same functions, called in
//! the same order for each pixel: `warp_to_grid`, `grid_to_pixel`, `pixel_to_q8`), so every pixel
//! samples at the same `(X, Y)`. The channel loop is vectorised, 32 channels at a time. With
//! `wx = (256 − fx, fx)`, `wy = (256 − fy, fy)` the reference's weights are the products
//! `wy_i · wx_j`, and a tap outside the map contributes `w · 0`; reading the code `z` for it
//! instead (a row of `z` bytes) gives `x' − z = 0` as well. So
//!
//! ```text
//! acc = Σ_ij wy_i wx_j (x'_ij − z) = acc' − 2^16 z,    acc' = Σ_i wy_i (wx_0 x'_i0 + wx_1 x'_i1)
//! out = z + ((acc + 2^15) >> 16) = (acc' + 2^15) >> 16           (2^16 z is a multiple of 2^16)
//! ```
//!
//! The inner sums `wx_0 x_0 + wx_1 x_1` (weights summing to 256, codes in `[-128, 127]`) lie in
//! `[-32768, 32512]`: `vpmaddubsw` (unsigned weights × signed codes, i16 saturation that cannot
//! act) computes them exactly, provided both weights fit a byte: for `fx = 0` (`wx_0 = 256`) the
//! pair is `(x_0, x_0)` with weights `(255, 1)`, the same `256 · x_0`. The outer sums are
//! `vpmaddwd` of i16 pairs (`wy ≤ 256`): exact i32. The reference's clamp never acts, and neither
//! does the saturating narrowing here (a convex combination of codes).
//!
//! # Squared-difference mean
//!
//! `Σ_k (r − w_k)²`: the differences as i16, interleaved two maps at a time, squared and summed
//! in pairs by `vpmaddwd` (exact, `< 2^19`). `requantize` for a non-negative accumulator and
//! mantissa: `acc · M` by `vpmuludq`, `+ 2^(t−1)`, a logical shift by `t` (the value is
//! non-negative, so it is the arithmetic one), `min(·, 127 − z_out) + z_out` (the lower clamp
//! `z_out` cannot act).
//!
//! # Bilinear resize
//!
//! `top = wx0·x[y0][x0] + wx1·x[y0][x1]` by `vpmaddwd` (i16 weights: a weight of `2^15`, whose
//! partner is then 0, is written as the pair `(x, x)` with weights `(32767, 1)`), the same for
//! `bottom`; `wy0·top + wy1·bottom + 2^29` in 64-bit lanes (`vpmuldq`). The result fits an i8, so
//! the low 32 bits of `>> 30` are those of a logical shift: `srl` for even lanes, `sll 2` to the
//! high half for odd ones. Column taps are computed once per chunk of 64 output columns.
//!
//! # Pixel shuffle
//!
//! For `f = 2`, 8 output channels of both output pixels of an input pixel by one `vpshufb` and
//! one `vpermd`; other factors run the reference's index map.
//!
//! # Convex upsampling
//!
//! Eight consecutive `b` (for `f ≥ 8`) at a time: the 9 mask codes by `vpmaxsb`, `m − c_k` as u8,
//! the table entries looked up (scalar loads: AVX2 gathers are microcoded, and LLVM splits them
//! anyway) in an f64 copy of the table (exact: entries are u32). `S = Σ e_k`,
//! `num = Σ e_k · tap_k`, `N = 2·num + S` and `D = 2S` are integers below `2^53`, so the f64 sums
//! and products are exact. The quotient is `⌊fl(N / D)⌋`, corrected by one where the remainder
//! `N − q·D` (exact in f64) is negative or at least `D`: the exact floor division. (The correction
//! cannot act: the quotient is at most `2^15` in magnitude, so half an ulp of it is at most `2^-38`,
//! less than `1/D > 2^-37`, and `fl` cannot round across an integer; it is kept as a guard.)
//! `vpackssdw` saturates like the reference's clamp to i16. Other `b` use the scalar reference
//! formula.

use core::arch::x86_64::*;
use core::ops::Range;

use super::Avx2;
use crate::geometry::{grid_to_pixel, warp_to_grid, Intrinsics, RigidTransform};
use crate::kernels::reference::attention::{
    check_convex_upsample, convex_upsample_scratch_bytes, ConvexUpsampleParams, ConvexUpsampleShape, CONVEX_EXP_LEN,
    CONVEX_TAPS,
};
use crate::kernels::reference::movement::{
    check_pixel_shuffle, check_resize_bilinear, resize_tap, scratch_bytes as movement_scratch_bytes, PixelShuffleShape,
    ResampleShape, ResizeTap,
};
use crate::kernels::reference::norm::{
    check_layer_norm, scratch_bytes as norm_scratch_bytes, LayerNormShape, NormChannel, NormParams, AFFINE_FRAC_BITS,
    EPS_FRAC_BITS, INV_STD_BITS,
};
#[cfg(test)]
use crate::kernels::reference::norm::{inverse_std, isqrt_u64};
use crate::kernels::reference::warp::{
    check_squared_diff_mean, check_warp, pixel_to_q8, scratch_bytes as warp_scratch_bytes, SquaredDiffMeanParams,
    WarpParams, WarpShape, COORD_FRAC_BITS, COORD_ONE, MAX_WARPED,
};
use crate::kernels::{KernelError, OutputRange};
use crate::quant::{requantize, Multiplier};

// ---------------------------------------------------------------------------------------------
// Shared helpers

/// 8 i32 lanes with values in `[-128, 127]` as 8 bytes (lane 0 first) in the low half of an xmm.
#[target_feature(enable = "avx2")]
#[inline]
fn narrow8(v: __m256i) -> __m128i {
    let w = _mm256_packs_epi32(v, v); // per 128-bit half: c0..c3 c0..c3 | c4..c7 c4..c7
    let b = _mm256_packs_epi16(w, w); // bytes: c0..c3 (x4) | c4..c7 (x4)
    let p = _mm256_permutevar8x32_epi32(b, _mm256_setr_epi32(0, 4, 0, 4, 0, 4, 0, 4));
    _mm256_castsi256_si128(p)
}

/// Loads 8 bytes from `p` into the low half of an xmm.
///
/// # Safety
/// `p` is valid for reading 8 bytes.
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn load8(p: *const i8) -> __m128i {
    // SAFETY: the caller's contract; an unaligned 8-byte load.
    unsafe { _mm_loadl_epi64(p.cast()) }
}

/// Stores the low 8 bytes of `v` to `p`.
///
/// # Safety
/// `p` is valid for writing 8 bytes.
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn store8(p: *mut i8, v: __m128i) {
    // SAFETY: the caller's contract; an unaligned 8-byte store.
    unsafe { _mm_storel_epi64(p.cast(), v) }
}

/// The sum of 8 i32 lanes in wrapping 32-bit arithmetic: the exact sum whenever it fits an i32
/// (or, read as u32, a u32).
#[target_feature(enable = "avx2")]
#[inline]
fn hsum_i32(v: __m256i) -> i32 {
    let x = _mm_add_epi32(_mm256_castsi256_si128(v), _mm256_extracti128_si256::<1>(v));
    let x = _mm_add_epi32(x, _mm_shuffle_epi32::<0b01_00_11_10>(x));
    let x = _mm_add_epi32(x, _mm_shuffle_epi32::<0b10_11_00_01>(x));
    _mm_cvtsi128_si32(x)
}

/// Combines 64-bit lanes holding the even channels' and the odd channels' i32 results into 8 i32
/// lanes in channel order.
#[target_feature(enable = "avx2")]
#[inline]
fn interleave_even_odd(even: __m256i, odd: __m256i) -> __m256i {
    _mm256_blend_epi32::<0b1010_1010>(even, _mm256_slli_epi64::<32>(odd))
}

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
    let mut q = root as u64; // q ≤ 2^32
    while (q as u128) * (q as u128) > x as u128 {
        q -= 1;
    }
    while ((q + 1) as u128) * ((q + 1) as u128) <= x as u128 {
        q += 1;
    }
    q
}

/// [`inverse_std`](crate::kernels::reference::norm::inverse_std) with [`isqrt_fast`] for the
/// floor square root: the same statements otherwise, hence the same result for every argument
/// (checked against it by this module's tests).
fn inverse_std_fast(n: usize, s1: i64, s2: i64, eps: u64) -> Option<Multiplier> {
    let v = (n as i64).saturating_mul(s2).saturating_sub(s1.saturating_mul(s1));
    if v <= 0 {
        return None;
    }
    let n = n as u128;
    let t = ((v as u128) << EPS_FRAC_BITS).saturating_add((eps as u128).saturating_mul(n.saturating_mul(n)));
    let bits = 128 - t.leading_zeros() as i32;
    let k = (bits - 61).div_euclid(2);
    let t_norm = if k >= 0 { t >> (2 * k) } else { t << (-2 * k) } as u64;
    let q = isqrt_fast(t_norm).max(1);
    let mut r = ((1u64 << 62) + q) / (2 * q);
    let mut shift = INV_STD_BITS + EPS_FRAC_BITS as i32 / 2 - 30 - k;
    if r >= 1 << 31 {
        r = 1 << 30;
        shift += 1;
    }
    Some(Multiplier {
        mantissa: r as i32,
        shift,
    })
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

/// AVX2 LayerNorm of the tokens `tokens` into `out_part` (`tokens.len() · C` codes): the same
/// contract, checks and bytes as the reference
/// [`layer_norm_s8_part`](crate::kernels::reference::norm::layer_norm_s8_part); no scratch.
pub fn layer_norm_s8_part_avx2(
    _cpu: Avx2,
    shape: &LayerNormShape,
    params: &NormParams<'_>,
    input: &[i8],
    tokens: Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    check_layer_norm(
        shape,
        params,
        input.len(),
        &tokens,
        out_part.len(),
        (norm_scratch_bytes(shape), scratch.len()),
    )?;
    let c = shape.channels;
    let rows = &input[tokens.start * c..tokens.end * c];
    // SAFETY: `_cpu` proves AVX2; the lengths were checked (`out_part` holds `rows.len()` codes).
    unsafe { layer_norm_avx2(params, c, rows, out_part) };
    Ok(())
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

// ---------------------------------------------------------------------------------------------
// Warp

/// Channels per vector step of the warp.
const WARP_STEP: usize = 32;

/// 32 output codes from the 32 codes of the four taps (rows `y0`: `t00`, `t01`; `y1`: `t10`,
/// `t11`), weights `wx` (bytes `wx0, wx1` repeated) and `wy` (i16 `wy0, wy1` repeated).
#[target_feature(enable = "avx2")]
#[inline]
fn warp32(t00: __m256i, t01: __m256i, t10: __m256i, t11: __m256i, wx: __m256i, wy: __m256i) -> __m256i {
    // i16 [c0..c7 | c16..c23] and [c8..c15 | c24..c31]: wx0·x0 + wx1·x1, exact (module doc).
    let r0lo = _mm256_maddubs_epi16(wx, _mm256_unpacklo_epi8(t00, t01));
    let r0hi = _mm256_maddubs_epi16(wx, _mm256_unpackhi_epi8(t00, t01));
    let r1lo = _mm256_maddubs_epi16(wx, _mm256_unpacklo_epi8(t10, t11));
    let r1hi = _mm256_maddubs_epi16(wx, _mm256_unpackhi_epi8(t10, t11));
    let round = _mm256_set1_epi32(1 << 15);
    let out = |p: __m256i| _mm256_srai_epi32::<16>(_mm256_add_epi32(_mm256_madd_epi16(p, wy), round));
    let a0 = out(_mm256_unpacklo_epi16(r0lo, r1lo)); // c0..c3 | c16..c19
    let a1 = out(_mm256_unpackhi_epi16(r0lo, r1lo)); // c4..c7 | c20..c23
    let a2 = out(_mm256_unpacklo_epi16(r0hi, r1hi)); // c8..c11 | c24..c27
    let a3 = out(_mm256_unpackhi_epi16(r0hi, r1hi)); // c12..c15 | c28..c31
                                                     // [c0..c7 | c16..c23], [c8..c15 | c24..c31], then c0..c31 in order.
    _mm256_packs_epi16(_mm256_packs_epi32(a0, a1), _mm256_packs_epi32(a2, a3))
}

/// AVX2 warp of the output pixels `pixels` into `out_part` (`pixels.len() · C` codes): the same
/// contract, checks and bytes as the reference
/// [`warp_s8_part`](crate::kernels::reference::warp::warp_s8_part); no scratch. The geometry of
/// each pixel is the reference's scalar f32 code.
#[allow(clippy::too_many_arguments)]
pub fn warp_s8_part_avx2(
    _cpu: Avx2,
    shape: &WarpShape,
    params: &WarpParams,
    feature: &[i8],
    inverse_depth: &[i16],
    pose: &[f32; 6],
    intrinsics: &[f32; 4],
    pixels: Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    check_warp(
        shape,
        params,
        feature.len(),
        inverse_depth.len(),
        &pixels,
        out_part.len(),
        (warp_scratch_bytes(shape), scratch.len()),
    )?;
    // SAFETY: `_cpu` proves AVX2; every length was checked.
    unsafe {
        warp_avx2(
            shape,
            params,
            feature,
            inverse_depth,
            pose,
            intrinsics,
            pixels,
            out_part,
        )
    };
    Ok(())
}

/// # Safety
/// AVX2; the arguments passed `check_warp` (whole maps, `out` of `pixels.len() · C` codes).
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
unsafe fn warp_avx2(
    shape: &WarpShape,
    params: &WarpParams,
    feature: &[i8],
    inverse_depth: &[i16],
    pose: &[f32; 6],
    intrinsics: &[f32; 4],
    pixels: Range<usize>,
    out: &mut [i8],
) {
    let WarpShape {
        height: h,
        width: w,
        channels: c,
    } = *shape;
    let z = params.zero_point;
    // Both fit u32 (≤ MAX_WARP_DIM).
    let (w32, h32) = (w as u32, h as u32);
    // The reference's per-call geometry, then its per-pixel geometry, unchanged.
    let k = Intrinsics::from_array(*intrinsics).feature_grid(params.stride);
    let t = RigidTransform::from_pose(pose);
    let zrow = [z as i8; WARP_STEP];
    let (mut v, mut u) = (pixels.start / w, pixels.start % w);
    for (pixel, o) in pixels.zip(out.chunks_exact_mut(c)) {
        if u == w {
            (v, u) = (v + 1, 0);
        }
        let inv = inverse_depth[pixel] as f32 * params.inverse_depth_scale;
        let g = warp_to_grid(&k, &t, u as u32, v as u32, inv, w32, h32);
        u += 1;
        let px = grid_to_pixel(g[0], w32);
        let py = grid_to_pixel(g[1], h32);
        let (Some(x), Some(y)) = (pixel_to_q8(px, w), pixel_to_q8(py, h)) else {
            o.fill(z as i8);
            continue;
        };
        let (x0, fx) = (x >> COORD_FRAC_BITS, x & (COORD_ONE - 1));
        let (y0, fy) = (y >> COORD_FRAC_BITS, y & (COORD_ONE - 1));
        // fx = 0: wx0 = 256 does not fit a byte; (x0, x0) with (255, 1) is the same 256·x0.
        let (xa, xb, wx0, wx1) = if fx == 0 {
            (x0, x0, COORD_ONE - 1, 1)
        } else {
            (x0, x0 + 1, COORD_ONE - fx, fx)
        };
        // Each tap: the start of its pixel's codes and step 1 inside the map; outside, the row of
        // `z` codes and step 0 (x' − z = 0). x0 ≥ −2 and y0 ≥ −2 (`pixel_to_q8`).
        let col = |tx: i32| (tx >= 0 && (tx as usize) < w).then_some(tx as usize);
        let (ca, cb) = (col(xa), col(xb));
        let mut src = [(zrow.as_ptr(), 0usize); 4];
        for (r, ty) in [y0, y0 + 1].into_iter().enumerate() {
            if ty >= 0 && (ty as usize) < h {
                let row = ty as usize * w;
                for (j, cx) in [ca, cb].into_iter().enumerate() {
                    if let Some(cx) = cx {
                        src[2 * r + j] = (feature[(row + cx) * c..][..c].as_ptr(), 1);
                    }
                }
            }
        }
        let wx = _mm256_set1_epi16((wx0 | (wx1 << 8)) as i16);
        let wy = _mm256_set1_epi32((COORD_ONE - fy) | (fy << 16));
        let mut ch = 0;
        while ch + WARP_STEP <= c {
            // SAFETY: an inside tap's row holds c ≥ ch + 32 codes from its start; an outside tap
            // reads the 32 bytes of `zrow` (step 0); `o` holds c codes.
            unsafe {
                let ld = |s: (*const i8, usize)| _mm256_loadu_si256(s.0.add(ch * s.1).cast());
                let r = warp32(ld(src[0]), ld(src[1]), ld(src[2]), ld(src[3]), wx, wy);
                _mm256_storeu_si256(o.as_mut_ptr().add(ch).cast(), r);
            }
            ch += WARP_STEP;
        }
        let rem = c - ch;
        if rem > 0 {
            let mut buf = [[0i8; WARP_STEP]; 4];
            for (b, s) in buf.iter_mut().zip(src) {
                // SAFETY: an inside tap's row has rem codes left after ch; `zrow` holds 32 ≥ rem.
                let tail = unsafe { core::slice::from_raw_parts(s.0.add(ch * s.1), rem) };
                b[..rem].copy_from_slice(tail);
            }
            let mut ob = [0i8; WARP_STEP];
            // SAFETY: every buffer holds 32 bytes.
            unsafe {
                let ld = |b: &[i8; WARP_STEP]| _mm256_loadu_si256(b.as_ptr().cast());
                let r = warp32(ld(&buf[0]), ld(&buf[1]), ld(&buf[2]), ld(&buf[3]), wx, wy);
                _mm256_storeu_si256(ob.as_mut_ptr().cast(), r);
            }
            o[ch..].copy_from_slice(&ob[..rem]);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Squared-difference mean

/// AVX2 squared-difference mean of the pixels `pixels` into `out_part` (`pixels.len() · C`
/// codes): the same contract, checks and bytes as the reference
/// [`squared_diff_mean_s8_part`](crate::kernels::reference::warp::squared_diff_mean_s8_part); no
/// scratch.
#[allow(clippy::too_many_arguments)]
pub fn squared_diff_mean_s8_part_avx2(
    _cpu: Avx2,
    shape: &WarpShape,
    params: &SquaredDiffMeanParams,
    reference: &[i8],
    warped: &[&[i8]],
    pixels: Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    check_squared_diff_mean(
        shape,
        params,
        reference,
        warped,
        &pixels,
        out_part.len(),
        (warp_scratch_bytes(shape), scratch.len()),
    )?;
    let first = pixels.start * shape.channels;
    // SAFETY: `_cpu` proves AVX2; `reference` and every `warped[k]` hold the whole map, of which
    // `first .. first + out_part.len()` is the part (checked).
    unsafe { sdm_avx2(params, reference, warped, first, out_part) };
    Ok(())
}

/// Elements per vector step of the squared-difference mean.
const SDM_STEP: usize = 32;

/// `min(requantize(acc), 127) − z_out` as i32 for 8 non-negative accumulators.
#[target_feature(enable = "avx2")]
#[inline]
fn sdm_requant(acc: __m256i, mant: __m256i, round: __m256i, t: __m128i, lim: __m256i) -> __m256i {
    let q = |a: __m256i| {
        // a < 2^19, M < 2^31: a·M + 2^(t−1) < 2^62, non-negative.
        let y = _mm256_srl_epi64(_mm256_add_epi64(_mm256_mul_epu32(a, mant), round), t);
        _mm256_blendv_epi8(y, lim, _mm256_cmpgt_epi64(y, lim))
    };
    interleave_even_odd(q(acc), q(_mm256_srli_epi64::<32>(acc)))
}

/// # Safety
/// AVX2; `reference` and every `warped[k]` hold at least `first + out.len()` codes; `warped` holds
/// 1 to `MAX_WARPED` maps; the parameters passed their check.
#[target_feature(enable = "avx2")]
unsafe fn sdm_avx2(params: &SquaredDiffMeanParams, reference: &[i8], warped: &[&[i8]], first: usize, out: &mut [i8]) {
    let n = out.len();
    let m = params.multiplier;
    let z_out = params.output_zero_point;
    let shift = (31 - m.shift).clamp(1, 62);
    let mant = _mm256_set1_epi32(m.mantissa);
    let round = _mm256_set1_epi64x(1i64 << (shift - 1));
    let t = _mm_cvtsi32_si128(shift);
    let lim = _mm256_set1_epi64x((127 - z_out) as i64);
    let zo = _mm256_set1_epi32(z_out);
    let r = &reference[first..first + n];
    let ws: [&[i8]; MAX_WARPED] = core::array::from_fn(|k| warped.get(k).map_or(&[][..], |wk| &wk[first..first + n]));
    let ws = &ws[..warped.len()];
    // SAFETY (loads): every slice here holds n codes and the loads read `i .. i + 32 ≤ n`.
    let ld = |s: &[i8], i: usize| unsafe { _mm256_loadu_si256(s[i..i + SDM_STEP].as_ptr().cast()) };
    let lo16 = |v: __m256i| _mm256_cvtepi8_epi16(_mm256_castsi256_si128(v));
    let hi16 = |v: __m256i| _mm256_cvtepi8_epi16(_mm256_extracti128_si256::<1>(v));
    let mut i = 0;
    while i + SDM_STEP <= n {
        let rv = ld(r, i);
        let (r_lo, r_hi) = (lo16(rv), hi16(rv));
        // acc[0]: e0..3 | e8..11, acc[1]: e4..7 | e12..15, acc[2], acc[3]: the same for e16..31.
        let mut acc = [_mm256_setzero_si256(); 4];
        for pair in ws.chunks(2) {
            let w0 = ld(pair[0], i);
            let (d0lo, d0hi) = (_mm256_sub_epi16(r_lo, lo16(w0)), _mm256_sub_epi16(r_hi, hi16(w0)));
            let (d1lo, d1hi) = match pair.get(1) {
                Some(w1) => {
                    let w1 = ld(w1, i);
                    (_mm256_sub_epi16(r_lo, lo16(w1)), _mm256_sub_epi16(r_hi, hi16(w1)))
                }
                None => (_mm256_setzero_si256(), _mm256_setzero_si256()),
            };
            let sq = |a: __m256i, b: __m256i| {
                let (l, h) = (_mm256_unpacklo_epi16(a, b), _mm256_unpackhi_epi16(a, b));
                (_mm256_madd_epi16(l, l), _mm256_madd_epi16(h, h))
            };
            let (s0, s1) = sq(d0lo, d1lo);
            let (s2, s3) = sq(d0hi, d1hi);
            acc[0] = _mm256_add_epi32(acc[0], s0);
            acc[1] = _mm256_add_epi32(acc[1], s1);
            acc[2] = _mm256_add_epi32(acc[2], s2);
            acc[3] = _mm256_add_epi32(acc[3], s3);
        }
        let y = acc.map(|a| _mm256_add_epi32(sdm_requant(a, mant, round, t, lim), zo));
        let lo = _mm256_packs_epi32(y[0], y[1]); // e0..7 | e8..15
        let hi = _mm256_packs_epi32(y[2], y[3]); // e16..23 | e24..31
        let b = _mm256_permute4x64_epi64::<0xD8>(_mm256_packs_epi16(lo, hi));
        // SAFETY: i + 32 ≤ n = out.len().
        unsafe { _mm256_storeu_si256(out[i..i + SDM_STEP].as_mut_ptr().cast(), b) };
        i += SDM_STEP;
    }
    let range = OutputRange::relu(z_out);
    for j in i..n {
        let acc: i32 = ws
            .iter()
            .map(|wk| {
                let d = r[j] as i32 - wk[j] as i32;
                d * d
            })
            .sum();
        out[j] = requantize(acc, m, z_out, range.lo, range.hi) as i8;
    }
}

// ---------------------------------------------------------------------------------------------
// Bilinear resize

/// Output columns whose taps are computed once per call and row part.
const RESIZE_COLS: usize = 64;

/// AVX2 bilinear resize of the output rows `rows` into `out_part` (`rows.len() · out_w · C`
/// codes): the same contract, checks and bytes as the reference
/// [`resize_bilinear_s8_part`](crate::kernels::reference::movement::resize_bilinear_s8_part); no
/// scratch.
pub fn resize_bilinear_s8_part_avx2(
    _cpu: Avx2,
    shape: &ResampleShape,
    input: &[i8],
    rows: Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    check_resize_bilinear(
        shape,
        input.len(),
        &rows,
        out_part.len(),
        (movement_scratch_bytes(shape), scratch.len()),
    )?;
    // SAFETY: `_cpu` proves AVX2; every length was checked.
    unsafe { resize_avx2(shape, input, rows, out_part) };
    Ok(())
}

/// # Safety
/// AVX2; the arguments passed `check_resize_bilinear`.
#[target_feature(enable = "avx2")]
unsafe fn resize_avx2(shape: &ResampleShape, input: &[i8], rows: Range<usize>, out: &mut [i8]) {
    let &ResampleShape {
        in_h,
        in_w,
        channels: c,
        out_h,
        out_w,
    } = shape;
    let row_len = out_w * c;
    let in_row = in_w * c;
    let mut taps = [ResizeTap {
        i0: 0,
        i1: 0,
        w0: 0,
        w1: 0,
    }; RESIZE_COLS];
    let round = _mm256_set1_epi64x(1 << 29);
    let full = c / 8 * 8;
    for x0 in (0..out_w).step_by(RESIZE_COLS) {
        let nx = RESIZE_COLS.min(out_w - x0);
        for (j, tap) in taps[..nx].iter_mut().enumerate() {
            *tap = resize_tap(x0 + j, in_w, out_w);
        }
        for (oy, out_row) in rows.clone().zip(out.chunks_exact_mut(row_len)) {
            let ty = resize_tap(oy, in_h, out_h);
            let row0 = &input[ty.i0 * in_row..][..in_row];
            let row1 = &input[ty.i1 * in_row..][..in_row];
            let (wy0, wy1) = (_mm256_set1_epi64x(ty.w0 as i64), _mm256_set1_epi64x(ty.w1 as i64));
            for (j, tx) in taps[..nx].iter().enumerate() {
                let o = &mut out_row[(x0 + j) * c..][..c];
                // Weights as i16 pairs: 2^15 (its partner 0) becomes (32767, 1) on one tap twice.
                let (a0, a1, w0, w1) = if tx.w0 > i16::MAX as i32 {
                    (tx.i0, tx.i0, i16::MAX as i32, 1)
                } else if tx.w1 > i16::MAX as i32 {
                    (tx.i1, tx.i1, i16::MAX as i32, 1)
                } else {
                    (tx.i0, tx.i1, tx.w0, tx.w1)
                };
                let wx = _mm_set1_epi32(w0 | (w1 << 16));
                let (p00, p01) = (row0[a0 * c..][..c].as_ptr(), row0[a1 * c..][..c].as_ptr());
                let (p10, p11) = (row1[a0 * c..][..c].as_ptr(), row1[a1 * c..][..c].as_ptr());
                let mut ch = 0;
                while ch < full {
                    // SAFETY: each pointer starts a pixel of c ≥ ch + 8 codes; `o` holds c codes.
                    unsafe {
                        let line = |p: *const i8, q: *const i8| {
                            let pair = _mm_unpacklo_epi8(load8(p.add(ch)), load8(q.add(ch)));
                            _mm256_madd_epi16(_mm256_cvtepi8_epi16(pair), _mm256_broadcastsi128_si256(wx))
                        };
                        let top = line(p00, p01); // |top| ≤ 2^22
                        let bot = line(p10, p11);
                        let acc = |t: __m256i, b: __m256i| {
                            _mm256_add_epi64(
                                _mm256_add_epi64(_mm256_mul_epi32(t, wy0), _mm256_mul_epi32(b, wy1)),
                                round,
                            )
                        };
                        let even = _mm256_srli_epi64::<30>(acc(top, bot));
                        let odd =
                            _mm256_slli_epi64::<2>(acc(_mm256_srli_epi64::<32>(top), _mm256_srli_epi64::<32>(bot)));
                        let r = _mm256_blend_epi32::<0b1010_1010>(even, odd);
                        store8(o.as_mut_ptr().add(ch), narrow8(r));
                    }
                    ch += 8;
                }
                let (b0, b1) = (tx.i0 * c, tx.i1 * c);
                for (cc, oc) in o.iter_mut().enumerate().skip(full) {
                    let (wx0, wx1) = (tx.w0 as i64, tx.w1 as i64);
                    let top = wx0 * row0[b0 + cc] as i64 + wx1 * row0[b1 + cc] as i64;
                    let bottom = wx0 * row1[b0 + cc] as i64 + wx1 * row1[b1 + cc] as i64;
                    let acc = ty.w0 as i64 * top + ty.w1 as i64 * bottom;
                    *oc = ((acc + (1 << 29)) >> 30) as i8;
                }
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Pixel shuffle

/// AVX2 pixel shuffle of the output rows `rows` into `out_part` (`rows.len() · f·in_w · C_out`
/// codes): the same contract, checks and bytes as the reference
/// [`pixel_shuffle_s8_part`](crate::kernels::reference::movement::pixel_shuffle_s8_part); no
/// scratch. Vectorised for `f = 2`; other factors run the reference index map.
pub fn pixel_shuffle_s8_part_avx2(
    _cpu: Avx2,
    shape: &PixelShuffleShape,
    input: &[i8],
    rows: Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let (_, out_w, out_c) = check_pixel_shuffle(
        shape,
        input.len(),
        &rows,
        out_part.len(),
        (movement_scratch_bytes(shape), scratch.len()),
    )?;
    // SAFETY: `_cpu` proves AVX2; every length was checked.
    unsafe { pixel_shuffle_avx2(shape, input, rows, out_w, out_c, out_part) };
    Ok(())
}

/// # Safety
/// AVX2; the arguments passed `check_pixel_shuffle`, which returned `(_, out_w, out_c)`.
#[target_feature(enable = "avx2")]
unsafe fn pixel_shuffle_avx2(
    shape: &PixelShuffleShape,
    input: &[i8],
    rows: Range<usize>,
    out_w: usize,
    out_c: usize,
    out: &mut [i8],
) {
    let &PixelShuffleShape {
        in_w, in_c, factor: f, ..
    } = shape;
    for (oy, out_row) in rows.zip(out.chunks_exact_mut(out_w * out_c)) {
        let (h, i) = (oy / f, oy % f);
        if f != 2 {
            for (ox, out_pixel) in out_row.chunks_exact_mut(out_c).enumerate() {
                let (w, j) = (ox / f, ox % f);
                let in_pixel = &input[(h * in_w + w) * in_c..][..in_c];
                for (c, o) in out_pixel.iter_mut().enumerate() {
                    *o = in_pixel[(c * f + i) * f + j];
                }
            }
            continue;
        }
        // In 16 input bytes (4 output channels × (i, j)), output channel c of column j is byte
        // 4c + 2i + j: bytes 0..4 of the shuffle take j = 0, bytes 4..8 take j = 1.
        let b = 2 * i as i8;
        let lane = _mm_setr_epi8(
            b,
            b + 4,
            b + 8,
            b + 12,
            b + 1,
            b + 5,
            b + 9,
            b + 13,
            -1,
            -1,
            -1,
            -1,
            -1,
            -1,
            -1,
            -1,
        );
        let mask = _mm256_broadcastsi128_si256(lane);
        let perm = _mm256_setr_epi32(0, 4, 1, 5, 2, 6, 3, 7);
        let full = out_c / 8 * 8;
        for (w, pair) in out_row.chunks_exact_mut(2 * out_c).enumerate() {
            let in_pixel = &input[(h * in_w + w) * in_c..][..in_c];
            let (o0, o1) = pair.split_at_mut(out_c);
            let mut c = 0;
            while c < full {
                // SAFETY: 4c + 32 ≤ 4·out_c = in_c input codes; c + 8 ≤ out_c codes of o0, o1.
                unsafe {
                    let v = _mm256_loadu_si256(in_pixel.as_ptr().add(4 * c).cast());
                    let s = _mm256_castsi256_si128(_mm256_permutevar8x32_epi32(_mm256_shuffle_epi8(v, mask), perm));
                    store8(o0.as_mut_ptr().add(c), s);
                    store8(o1.as_mut_ptr().add(c), _mm_unpackhi_epi64(s, s));
                }
                c += 8;
            }
            for c in full..out_c {
                o0[c] = in_pixel[4 * c + 2 * i];
                o1[c] = in_pixel[4 * c + 2 * i + 1];
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Convex upsampling

/// AVX2 convex upsampling of the output rows `rows` into `out_part` (`rows.len() · f·w` values):
/// the same contract, checks and bytes as the reference
/// [`convex_upsample_s16_part`](crate::kernels::reference::attention::convex_upsample_s16_part);
/// no scratch.
#[allow(clippy::too_many_arguments)]
pub fn convex_upsample_s16_part_avx2(
    _cpu: Avx2,
    shape: &ConvexUpsampleShape,
    params: &ConvexUpsampleParams<'_>,
    mask: &[i8],
    inv: &[i16],
    rows: Range<usize>,
    out_part: &mut [i16],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    check_convex_upsample(
        shape,
        params,
        mask.len(),
        inv.len(),
        &rows,
        out_part.len(),
        (convex_upsample_scratch_bytes(shape), scratch.len()),
    )?;
    // SAFETY: `_cpu` proves AVX2; every length was checked.
    unsafe { convex_avx2(shape, params.exp_table, mask, inv, rows, out_part) };
    Ok(())
}

/// The reference formula for one output value: mask codes `m[k·f² + off]`, taps `taps`.
fn convex_one(m: &[i8], off: usize, f2: usize, taps: &[i64; CONVEX_TAPS], table: &[u32; CONVEX_EXP_LEN]) -> i16 {
    let code = |k: usize| m[k * f2 + off] as i32;
    let max = (0..CONVEX_TAPS).map(code).fold(i32::MIN, i32::max);
    let (mut num, mut den) = (0i64, 0i64);
    for (k, &t) in taps.iter().enumerate() {
        let e = table[(max - code(k)) as usize] as i64;
        num += e * t;
        den += e;
    }
    let val = (2 * num + den).div_euclid(2 * den);
    val.clamp(i16::MIN as i64, i16::MAX as i64) as i16
}

/// 8 output values `b .. b + 8` (mask codes at `m + k·f² + off`), exact (module documentation).
///
/// # Safety
/// AVX2; `m + k·f² + off .. + 8` is readable for every `k < 9`; `out` valid for 8 i16 writes.
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn convex8(m: *const i8, off: usize, f2: usize, taps: &[f64; CONVEX_TAPS], ef: &[f64; 256], out: *mut i16) {
    // SAFETY: the caller's contract.
    let codes: [__m128i; CONVEX_TAPS] = core::array::from_fn(|k| unsafe { load8(m.add(k * f2 + off)) });
    let mx = codes.iter().fold(codes[0], |a, &c| _mm_max_epi8(a, c));
    // m − c_k in [0, 255] as u8, then the table entries (scalar lookups: AVX2 gathers are slow).
    let mut d = [[0u8; 8]; CONVEX_TAPS];
    for (dk, &c) in d.iter_mut().zip(&codes) {
        // SAFETY: `dk` holds 8 bytes.
        unsafe { store8(dk.as_mut_ptr().cast(), _mm_sub_epi8(mx, c)) };
    }
    let zero = _mm256_setzero_pd();
    let (mut num0, mut num1, mut den0, mut den1) = (zero, zero, zero, zero);
    for (dk, &tap) in d.iter().zip(taps) {
        let e = dk.map(|i| ef[i as usize]);
        let (e0, e1) = (
            _mm256_setr_pd(e[0], e[1], e[2], e[3]),
            _mm256_setr_pd(e[4], e[5], e[6], e[7]),
        );
        let t = _mm256_set1_pd(tap);
        // Exact: integers below 2^53 (module documentation).
        num0 = _mm256_add_pd(num0, _mm256_mul_pd(e0, t));
        num1 = _mm256_add_pd(num1, _mm256_mul_pd(e1, t));
        den0 = _mm256_add_pd(den0, e0);
        den1 = _mm256_add_pd(den1, e1);
    }
    let one = _mm256_set1_pd(1.0);
    let div = |num: __m256d, den: __m256d| {
        let n = _mm256_add_pd(_mm256_add_pd(num, num), den);
        let d = _mm256_add_pd(den, den);
        let q = _mm256_floor_pd(_mm256_div_pd(n, d));
        let r = _mm256_sub_pd(n, _mm256_mul_pd(q, d));
        let q = _mm256_sub_pd(q, _mm256_and_pd(_mm256_cmp_pd::<_CMP_LT_OQ>(r, zero), one));
        let q = _mm256_add_pd(q, _mm256_and_pd(_mm256_cmp_pd::<_CMP_GE_OQ>(r, d), one));
        _mm256_cvtpd_epi32(q) // an integer of magnitude ≤ 2^15: exact
    };
    let v = _mm_packs_epi32(div(num0, den0), div(num1, den1));
    // SAFETY: the caller's contract.
    unsafe { _mm_storeu_si128(out.cast(), v) };
}

/// # Safety
/// AVX2; the arguments passed `check_convex_upsample`.
#[target_feature(enable = "avx2")]
unsafe fn convex_avx2(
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
    let mut ef = [0f64; CONVEX_EXP_LEN];
    for (e, &t) in ef.iter_mut().zip(table) {
        *e = t as f64; // exact
    }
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
            let tapf = taps.map(|t| t as f64);
            let m = &mask[(y * width + x) * mc..][..mc];
            let o = &mut out_row[f * x..][..f];
            let mut b = 0;
            while b + 8 <= f {
                // SAFETY: k·f² + a·f + b + 8 ≤ k·f² + f² ≤ mc for k < 9; `o` holds f ≥ b + 8 values.
                unsafe { convex8(m.as_ptr(), a * f + b, f2, &tapf, &ef, o.as_mut_ptr().add(b)) };
                b += 8;
            }
            for (bb, ob) in o.iter_mut().enumerate().skip(b) {
                *ob = convex_one(m, a * f + bb, f2, &taps, table);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// xorshift64.
    struct Rng(u64);

    impl Rng {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            self.0
        }
    }

    #[test]
    fn isqrt_fast_is_the_floor_square_root() {
        let mut rng = Rng(0x1234_5678_9abc_def1);
        let check = |x: u64| assert_eq!(isqrt_fast(x), isqrt_u64(x), "{x}");
        for x in 0..10_000 {
            check(x);
        }
        for q in [
            1u64 << 30,
            (1 << 30) + 1,
            (1 << 31) - 1,
            1 << 31,
            (1 << 32) - 1,
            3_037_000_499,
            123_456_789,
        ] {
            let sq = q * q;
            for x in [sq - 1, sq, sq + 1, sq + 2 * q, sq.saturating_add(2 * q + 1)] {
                check(x);
            }
        }
        check(u64::MAX);
        for _ in 0..200_000 {
            let x = rng.next();
            check(x >> (rng.next() % 64));
            // The kernel's range [2^60, 2^62), squares and neighbours of squares in it.
            let t = (1u64 << 60) + (rng.next() >> 3) % (3u64 << 60);
            check(t);
            let q = isqrt_u64(t);
            check(q * q);
            check(q * q - 1);
        }
    }

    #[test]
    fn inverse_std_fast_matches_reference() {
        let mut rng = Rng(0x0bad_cafe_dead_beef);
        for _ in 0..200_000 {
            let n = match rng.next() % 4 {
                0 => 1 + (rng.next() % 8) as usize,
                1 => 1 + (rng.next() % 1024) as usize,
                _ => 1 + (rng.next() % (1 << 22)) as usize,
            };
            // Sums of n values d in [-255, 255]: |S1| ≤ 255 n, S1² / n ≤ S2 ≤ 255² n.
            let s1 = (rng.next() % (511 * n as u64 + 1)) as i64 - 255 * n as i64;
            let lo = (s1 * s1) / n as i64;
            let s2 = lo + (rng.next() % ((65025 * n as i64 - lo + 1) as u64)) as i64;
            let eps = match rng.next() % 4 {
                0 => 0,
                1 => u64::MAX,
                _ => rng.next() >> (rng.next() % 64),
            };
            assert_eq!(
                inverse_std_fast(n, s1, s2, eps),
                inverse_std(n, s1, s2, eps),
                "{n} {s1} {s2} {eps}"
            );
        }
        // Arbitrary (out of range) arguments as well.
        for _ in 0..50_000 {
            let (n, s1, s2, eps) = (
                rng.next() as usize % (1 << 23),
                rng.next() as i64,
                rng.next() as i64,
                rng.next(),
            );
            assert_eq!(inverse_std_fast(n, s1, s2, eps), inverse_std(n, s1, s2, eps));
        }
    }
}
