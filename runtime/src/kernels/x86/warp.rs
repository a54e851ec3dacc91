//! AVX2 feature warp and squared-difference cost map: the inner loops of the warp family's driver ([`crate::kernels::warp`]),
//! bit-identical to the reference part kernels [`warp_s8_part`](crate::kernels::reference::warp::warp_s8_part) and [`squared_diff_mean_s8_part`](crate::kernels::reference::warp::squared_diff_mean_s8_part):
//! the same contract (the driver checks with the reference's `check_*` helpers), the same scratch
//! (none) and the same bytes. Nothing allocates; per-call tables live on the stack (a few KiB at most).
//!
//! # Warp
//!
//! The per-pixel geometry is the reference's own scalar f32 code (the same functions, called in
//! the same order for each pixel: `warp_to_grid`, `grid_to_pixel`, `pixel_to_q8` as
//! `sample_point_q8`), so every pixel samples at the same `(X, Y)`. The channel loop is
//! vectorised, 32 channels at a time. With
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
//! Every output pixel runs the same instructions (timing independent of the data, docs/timing.md):
//! a point outside the map is not skipped but moved to one whose four taps are all outside
//! ([`sample_point_q8`]), so it reads the row of `z` codes four times and writes `z`, the
//! reference's result; taps are chosen by selects, not branches.
//!
//!
//! # Squared-difference mean
//!
//! `Σ_k (r − w_k)²`: the differences as i16, interleaved two maps at a time, squared and summed
//! in pairs by `vpmaddwd` (exact, `< 2^19`). `requantize` for a non-negative accumulator and
//! mantissa: `acc · M` by `vpmuludq`, `+ 2^(t−1)`, a logical shift by `t` (the value is
//! non-negative, so it is the arithmetic one), `min(·, 127 − z_out) + z_out` (the lower clamp
//! `z_out` cannot act).
//!

use core::arch::x86_64::*;
use core::hint::select_unpredictable;
use core::ops::Range;

#[allow(unused_imports)]
use super::lanes::*;
use super::Avx2;
use crate::geometry::{grid_to_pixel, warp_to_grid, Intrinsics, RigidTransform};
use crate::kernels::reference::warp::{
    sample_point_q8, tap_inside, SquaredDiffMeanParams, WarpParams, WarpShape, COORD_FRAC_BITS, COORD_ONE, MAX_WARPED,
};
use crate::kernels::warp::WarpLoops;
use crate::kernels::OutputRange;
use crate::quant::requantize;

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
        // No data-dependent branch from here on: a point outside the map is moved to one whose
        // taps are all outside (`sample_point_q8`), which reads `zrow` four times and writes `z`,
        // the reference's result, by the same instructions as any other point.
        let (x, y) = sample_point_q8(px, py, w, h);
        let (x0, fx) = (x >> COORD_FRAC_BITS, x & (COORD_ONE - 1));
        let (y0, fy) = (y >> COORD_FRAC_BITS, y & (COORD_ONE - 1));
        // fx = 0: wx0 = 256 does not fit a byte; (x0, x0) with (255, 1) is the same 256·x0.
        let f0 = (fx == 0) as i32;
        let (xa, xb, wx0, wx1) = (x0, x0 + 1 - f0, COORD_ONE - fx - f0, fx + f0);
        // Each tap: the start of its pixel's codes and step 1 inside the map; outside, the row of
        // `z` codes and step 0 (x' − z = 0). x0 ≥ −2 and y0 ≥ −2 (`sample_point_q8`).
        let mut src = [(zrow.as_ptr(), 0usize); 4];
        for (k, (tx, ty)) in [(xa, y0), (xb, y0), (xa, y0 + 1), (xb, y0 + 1)].into_iter().enumerate() {
            let (index, inside) = tap_inside(tx, ty, w, h);
            // An inside index is below h·w: its c codes lie inside `feature` (checked length).
            let p = select_unpredictable(inside, feature.as_ptr().wrapping_add(index * c), zrow.as_ptr());
            src[k] = (p, inside as usize);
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

// SAFETY (every method): the trait's contract (the reference's checks passed); `self` proves
// AVX2 for the `#[target_feature]` loops called.
impl WarpLoops for Avx2 {
    #[inline(always)]
    unsafe fn warp(
        self,
        shape: &WarpShape,
        params: &WarpParams,
        feature: &[i8],
        inverse_depth: &[i16],
        pose: &[f32; 6],
        intrinsics: &[f32; 4],
        pixels: Range<usize>,
        out: &mut [i8],
    ) {
        unsafe { warp_avx2(shape, params, feature, inverse_depth, pose, intrinsics, pixels, out) }
    }
    #[inline(always)]
    unsafe fn squared_diff_mean(
        self,
        params: &SquaredDiffMeanParams,
        reference: &[i8],
        warped: &[&[i8]],
        first: usize,
        out: &mut [i8],
    ) {
        unsafe { sdm_avx2(params, reference, warped, first, out) }
    }
}
