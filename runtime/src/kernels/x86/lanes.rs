//! Small AVX2 lane helpers shared by several op families.

use core::arch::x86_64::*;

// ---------------------------------------------------------------------------------------------
// Shared helpers

/// 8 i32 lanes with values in `[-128, 127]` as 8 bytes (lane 0 first) in the low half of an xmm.
#[target_feature(enable = "avx2")]
#[inline]
pub(super) fn narrow8(v: __m256i) -> __m128i {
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
pub(super) unsafe fn load8(p: *const i8) -> __m128i {
    // SAFETY: the caller's contract; an unaligned 8-byte load.
    unsafe { _mm_loadl_epi64(p.cast()) }
}

/// Stores the low 8 bytes of `v` to `p`.
///
/// # Safety
/// `p` is valid for writing 8 bytes.
#[target_feature(enable = "avx2")]
#[inline]
pub(super) unsafe fn store8(p: *mut i8, v: __m128i) {
    // SAFETY: the caller's contract; an unaligned 8-byte store.
    unsafe { _mm_storel_epi64(p.cast(), v) }
}

/// The sum of 8 i32 lanes in wrapping 32-bit arithmetic: the exact sum whenever it fits an i32
/// (or, read as u32, a u32).
#[target_feature(enable = "avx2")]
#[inline]
pub(super) fn hsum_i32(v: __m256i) -> i32 {
    let x = _mm_add_epi32(_mm256_castsi256_si128(v), _mm256_extracti128_si256::<1>(v));
    let x = _mm_add_epi32(x, _mm_shuffle_epi32::<0b01_00_11_10>(x));
    let x = _mm_add_epi32(x, _mm_shuffle_epi32::<0b10_11_00_01>(x));
    _mm_cvtsi128_si32(x)
}

/// Combines 64-bit lanes holding the even channels' and the odd channels' i32 results into 8 i32
/// lanes in channel order.
#[target_feature(enable = "avx2")]
#[inline]
pub(super) fn interleave_even_odd(even: __m256i, odd: __m256i) -> __m256i {
    _mm256_blend_epi32::<0b1010_1010>(even, _mm256_slli_epi64::<32>(odd))
}
