//! AVX2 convex upsampling: the inner loops of the upsample family's driver ([`crate::kernels::upsample`]),
//! bit-identical to the reference part kernel [`convex_upsample_s16_part`](crate::kernels::reference::upsample::convex_upsample_s16_part):
//! the same contract (the driver checks with the reference's `check_*` helpers), the same scratch
//! (none) and the same bytes. Nothing allocates; per-call tables live on the stack (a few KiB at most).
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

#[allow(unused_imports)]
use super::lanes::*;
use super::Avx2;
use crate::kernels::reference::upsample::{ConvexUpsampleShape, CONVEX_EXP_LEN, CONVEX_TAPS};
use crate::kernels::upsample::{convex_value, UpsampleLoops};

// ---------------------------------------------------------------------------------------------
// Convex upsampling

/// The reference formula for one output value: mask codes `m[k·f² + off]`, taps `taps`.
fn convex_one(m: &[i8], off: usize, f2: usize, taps: &[i64; CONVEX_TAPS], table: &[u32; CONVEX_EXP_LEN]) -> i16 {
    let code = |k: usize| m[k * f2 + off] as i32;
    let max = (0..CONVEX_TAPS).map(code).fold(i32::MIN, i32::max);
    convex_value(core::array::from_fn(|k| (max - code(k)) as u8), taps, table)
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

// SAFETY (every method): the trait's contract (the reference's checks passed); `self` proves
// AVX2 for the `#[target_feature]` loops called.
impl UpsampleLoops for Avx2 {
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
        unsafe { convex_avx2(shape, exp_table, mask, inv, rows, out) }
    }
}
