//! AVX2 transforms of the exact 1-D Winograd `F(4, 5)` (1×5 and 5×1 convolutions), for the loops
//! of `winograd.rs`; the matrices and the proof are in
//! [`reference::winograd1d`](crate::kernels::reference::winograd1d).

use core::arch::x86_64::*;

use crate::kernels::reference::winograd::WINOGRAD_MAX_POINTS;
use crate::kernels::reference::winograd1d::{F4_ODD_INVERSE, F4_SHIFT};

/// `Σ c_j · d_j` in i16 lanes (wrapping; every use below stays inside i16).
#[target_feature(enable = "avx2")]
fn lin<const N: usize>(terms: [(i16, __m256i); N]) -> __m256i {
    terms.iter().fold(_mm256_setzero_si256(), |s, &(c, d)| {
        _mm256_add_epi16(s, _mm256_mullo_epi16(d, _mm256_set1_epi16(c)))
    })
}

/// `V = B' x̃` of one tile's 8 taps (`d[0..8]`, 16 channels in i16 lanes), the rows of
/// `F4_INPUT_ROWS` with their shared even and odd halves: rows `(1, 2)`, `(3, 4)` and `(5, 6)`
/// are `E ± O` of `E` over taps 2, 4, 6 and `O` over taps 1, 3, 5. Every partial sum is at most
/// `128 · 100` in magnitude, so the i16 arithmetic is exact.
#[target_feature(enable = "avx2")]
pub(super) fn transform_input(d: &[__m256i; 16]) -> [__m256i; WINOGRAD_MAX_POINTS] {
    let e1 = lin([(36, d[2]), (-13, d[4]), (1, d[6])]);
    let o1 = lin([(36, d[1]), (-13, d[3]), (1, d[5])]);
    let e3 = lin([(-9, d[2]), (10, d[4]), (-1, d[6])]);
    let o3 = lin([(-18, d[1]), (20, d[3]), (-2, d[5])]);
    let e5 = lin([(4, d[2]), (-5, d[4]), (1, d[6])]);
    let o5 = lin([(12, d[1]), (-15, d[3]), (3, d[5])]);
    let mut v = [_mm256_setzero_si256(); WINOGRAD_MAX_POINTS];
    v[0] = lin([(36, d[0]), (-49, d[2]), (14, d[4]), (-1, d[6])]);
    v[1] = _mm256_add_epi16(e1, o1);
    v[2] = _mm256_sub_epi16(e1, o1);
    v[3] = _mm256_add_epi16(e3, o3);
    v[4] = _mm256_sub_epi16(e3, o3);
    v[5] = _mm256_add_epi16(e5, o5);
    v[6] = _mm256_sub_epi16(e5, o5);
    v[7] = lin([(-36, d[1]), (49, d[3]), (-14, d[5]), (1, d[7])]);
    v
}

/// `c · v` in i32 lanes (wrapping).
#[target_feature(enable = "avx2")]
fn times(c: i32, v: __m256i) -> __m256i {
    _mm256_mullo_epi32(v, _mm256_set1_epi32(c))
}

/// `(Aᵀ diag(e) M) · 45⁻¹ >> 4` of one tile's 8 sums (8 channels each, position `p` at
/// `m[p · stride]`): the tile's 4 direct sums along its axis, without the bias. i32 wrapping
/// throughout, exact under the bound (the rows of `F4_OUTPUT_ROWS`, paired as `m1 ± m2`,
/// `m3 ± m4`, `m5 ± m6`).
///
/// # Safety
/// AVX2; `m` valid for `7 · stride + 1` registers, 32-aligned.
#[target_feature(enable = "avx2")]
pub(super) unsafe fn output(m: *const __m256i, stride: usize) -> [__m256i; 4] {
    // SAFETY: positions 0..8 at `stride`.
    let at = |p: usize| unsafe { _mm256_load_si256(m.add(p * stride)) };
    let (s1, d1) = (_mm256_add_epi32(at(1), at(2)), _mm256_sub_epi32(at(1), at(2)));
    let (s3, d3) = (_mm256_add_epi32(at(3), at(4)), _mm256_sub_epi32(at(3), at(4)));
    let (s5, d5) = (_mm256_add_epi32(at(5), at(6)), _mm256_sub_epi32(at(5), at(6)));
    let sum = |a: [__m256i; 4]| _mm256_add_epi32(_mm256_add_epi32(a[0], a[1]), _mm256_add_epi32(a[2], a[3]));
    let y = [
        sum([times(20, at(0)), times(15, s1), times(6, s3), s5]),
        sum([times(15, d1), times(12, d3), times(3, d5), _mm256_setzero_si256()]),
        sum([times(15, s1), times(24, s3), times(9, s5), _mm256_setzero_si256()]),
        sum([times(15, d1), times(48, d3), times(27, d5), times(720, at(7))]),
    ];
    let inv = _mm256_set1_epi32(F4_ODD_INVERSE);
    y.map(|v| _mm256_srai_epi32::<{ F4_SHIFT as i32 }>(_mm256_mullo_epi32(v, inv)))
}
