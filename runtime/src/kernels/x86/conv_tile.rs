//! The AVX2 pieces the convolution family's direct and Winograd loops share: the `6x8`
//! `vpmaddwd` tile over an i16 panel and the requantizing epilogue of 8 output channels (register
//! use and the exactness argument: `conv2d.rs`).

use core::arch::x86_64::*;

use crate::kernels::packed::{PACK_KR, PANEL_MR};
use crate::kernels::reference::PackedConv2dParams;

/// Output channels of one micro-kernel tile.
pub(super) const NR: usize = 8;

/// The epilogue constants of 8 output channels (channels past `out_c` get multiplier 0).
pub(super) struct Epilogue {
    bias: __m256i,
    mantissa: __m256i,
    /// `t = 31 − shift` of the even channels (0, 2, 4, 6) in 64-bit lanes, and of the odd ones.
    t_even: __m256i,
    t_odd: __m256i,
    /// `2^(t−1)`.
    round_even: __m256i,
    round_odd: __m256i,
    /// `2^(63−t)`, the correction of the emulated arithmetic shift.
    corr_even: __m256i,
    corr_odd: __m256i,
}

impl Epilogue {
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn load(params: &PackedConv2dParams<'_>, first: usize, out_c: usize) -> Self {
        let mut bias = [0i32; NR];
        let mut mant = [0i32; NR];
        let mut t = [31i64; NR];
        for j in 0..NR.min(out_c - first) {
            let m = params.multipliers[first + j];
            bias[j] = params.bias[first + j];
            mant[j] = m.mantissa;
            t[j] = 31 - m.shift as i64; // in [1, 62]: `Multiplier::is_valid`, checked
        }
        let lanes = |par: usize, f: &dyn Fn(i64) -> i64| {
            _mm256_set_epi64x(f(t[6 + par]), f(t[4 + par]), f(t[2 + par]), f(t[par]))
        };
        // SAFETY (loads): the arrays are NR = 8 i32s, 32 bytes, read unaligned.
        unsafe {
            Self {
                bias: _mm256_loadu_si256(bias.as_ptr().cast()),
                mantissa: _mm256_loadu_si256(mant.as_ptr().cast()),
                t_even: lanes(0, &|t| t),
                t_odd: lanes(1, &|t| t),
                round_even: lanes(0, &|t| 1i64 << (t - 1)),
                round_odd: lanes(1, &|t| 1i64 << (t - 1)),
                corr_even: lanes(0, &|t| ((1u64 << 63) >> t) as i64),
                corr_odd: lanes(1, &|t| ((1u64 << 63) >> t) as i64),
            }
        }
    }

    /// Requantizes 8 channel sums (channel order) to 8 i32 codes in `[lo, hi]`.
    #[target_feature(enable = "avx2")]
    pub(super) fn apply(&self, acc: __m256i, z_out: __m256i, lo: __m256i, hi: __m256i) -> __m256i {
        let acc = _mm256_add_epi32(acc, self.bias);
        let sign = _mm256_set1_epi64x(i64::MIN);
        let shift = |prod: __m256i, round: __m256i, t: __m256i, corr: __m256i| {
            // |acc · M| < 2^62 and 2^(t−1) ≤ 2^61: the sum fits in i64.
            let x = _mm256_add_epi64(prod, round);
            let y = _mm256_sub_epi64(_mm256_srlv_epi64(_mm256_xor_si256(x, sign), t), corr);
            let y = _mm256_add_epi64(y, z_out);
            // clamp in 64 bits: y = max(lo, min(hi, y))
            let y = _mm256_blendv_epi8(y, hi, _mm256_cmpgt_epi64(y, hi));
            _mm256_blendv_epi8(y, lo, _mm256_cmpgt_epi64(lo, y))
        };
        let even = shift(
            _mm256_mul_epi32(acc, self.mantissa),
            self.round_even,
            self.t_even,
            self.corr_even,
        );
        let odd = shift(
            _mm256_mul_epi32(_mm256_srli_epi64(acc, 32), _mm256_srli_epi64(self.mantissa, 32)),
            self.round_odd,
            self.t_odd,
            self.corr_odd,
        );
        let low32 = _mm256_set1_epi64x(0xffff_ffff);
        _mm256_or_si256(_mm256_and_si256(even, low32), _mm256_slli_epi64(odd, 32))
    }
}

/// The codes of 8 i32 lanes in `[-128, 127]` as 8 bytes, lane 0 first.
#[target_feature(enable = "avx2")]
pub(super) fn narrow8(v: __m256i) -> u64 {
    let w = _mm256_packs_epi32(v, v); // per 128-bit half: c0..c3 c0..c3 | c4..c7 c4..c7
    let b = _mm256_packs_epi16(w, w);
    let lo = _mm_cvtsi128_si32(_mm256_castsi256_si128(b)) as u32 as u64;
    let hi = _mm_cvtsi128_si32(_mm256_extracti128_si256::<1>(b)) as u32 as u64;
    lo | (hi << 32)
}

/// The 6x8 tile: 6 panel rows (`a`, row stride `kp` i16) times 8 channels of weights over `kq`
/// groups of 4 taps; `weights(q)` gives group `q`'s two registers of 4 channels × 4 taps as i16
/// (channel-major, as the packed lines hold them). Returns the 6 pixels' 8 channel sums in
/// channel order. Shared by the direct kernel (i8 weights, sign-extended) and the Winograd one
/// (i16 transformed weights).
///
/// # Safety
/// AVX2; `a` valid for `6 · kp` i16 with `4 · kq ≤ kp`, and `weights(q)` valid for `q < kq`.
#[target_feature(enable = "avx2")]
#[inline]
pub(super) unsafe fn tile_6x8(
    a: *const i16,
    kp: usize,
    kq: usize,
    weights: impl Fn(usize) -> (__m256i, __m256i),
) -> [__m256i; PANEL_MR] {
    let mut lo = [_mm256_setzero_si256(); PANEL_MR];
    let mut hi = [_mm256_setzero_si256(); PANEL_MR];
    for q in 0..kq {
        let (w0, w1) = weights(q);
        for r in 0..PANEL_MR {
            // SAFETY: the row reads are `r · kp + 4q + 4 ≤ 6 · kp` i16.
            let x = _mm256_set1_epi64x(unsafe { core::ptr::read_unaligned(a.add(r * kp + q * PACK_KR).cast::<i64>()) });
            lo[r] = _mm256_add_epi32(lo[r], _mm256_madd_epi16(w0, x));
            hi[r] = _mm256_add_epi32(hi[r], _mm256_madd_epi16(w1, x));
        }
    }
    let mut out = [_mm256_setzero_si256(); PANEL_MR];
    for r in 0..PANEL_MR {
        // lo lanes: c0(k01) c0(k23) c1 c1 | c2 c2 c3 c3; hi the same for c4..c7.
        // hadd: c0 c1 c4 c5 | c2 c3 c6 c7; the qword permute (0, 2, 1, 3) restores c0..c7.
        out[r] = _mm256_permute4x64_epi64::<0xD8>(_mm256_hadd_epi32(lo[r], hi[r]));
    }
    out
}
