//! The AVX-512 VNNI attention micro-kernel: the AVX2 loops of `attention.rs` (packing, softmax,
//! epilogues, the tiling over a part; its `AttentionLoops` serve every `PairTile` token) with
//! their micro-kernel in `vpdpwssd`.
//!
//! # Why it is exact
//!
//! `vpdpwssd` multiplies the i16 pairs of each 32-bit lane and adds both products to the lane's
//! accumulator modulo 2^32 (Intel SDM: "without saturation"): the value AVX2's `vpmaddwd` then
//! `vpaddd` give, since `vpmaddwd` is exact for every operand here (`|Y| ≤ 255`, so never two
//! `(−32768)²` products; `attention.rs`). So every sum, and every byte, is the AVX2 path's.
//!
//! # Register use
//!
//! A packed line of 16 columns (`[16 cols][2]` i16, 64 bytes) is one zmm: per pair of `k`, 1 line
//! load, `rows` (≤ 6) pair broadcasts and `rows` `vpdpwssd` into `rows` zmm accumulators (16
//! columns each). A block 8 columns wide (the last, when `cols8 % 16 == 8`) uses the ymm form.
//! 32 products per instruction against AVX2's 16 in two (`vpmaddwd` + `vpaddd`).

use core::arch::x86_64::*;

use super::attention::{PairTile, NR};
use super::Avx512Vnni;

/// `R` rows × 16 columns: `acc[r] = init + Σ_{p < kp} dpwssd(broadcast(x_r[2p], x_r[2p+1]), y[p])`.
///
/// # Safety
/// AVX-512 VNNI; `x + r · x_stride + 2p + 1` readable for `r < R`, `p < kp`, and
/// `y + p · y_stride + 31` for `p < kp`.
#[target_feature(enable = "avx512f,avx512vnni")]
#[inline]
unsafe fn tile16<const R: usize>(
    x: *const i16,
    x_stride: usize,
    y: *const i16,
    y_stride: usize,
    kp: usize,
    init: __m512i,
) -> [__m512i; R] {
    let mut acc = [init; R];
    let (mut xp, mut yp) = (x, y);
    for _ in 0..kp {
        // SAFETY: `yp = y + p · y_stride`, 32 i16 (the contract); unaligned.
        let yv = unsafe { _mm512_loadu_si512(yp.cast()) };
        for (r, a) in acc.iter_mut().enumerate() {
            // SAFETY: `xp = x + 2p`, row r (the contract); unaligned 4 bytes.
            let pair = unsafe { xp.wrapping_add(r * x_stride).cast::<i32>().read_unaligned() };
            *a = _mm512_dpwssd_epi32(*a, _mm512_set1_epi32(pair), yv);
        }
        xp = xp.wrapping_add(2);
        yp = yp.wrapping_add(y_stride);
    }
    acc
}

/// `R` rows × 8 columns (a block 8 wide): [`tile16`] in ymm.
///
/// # Safety
/// As [`tile16`] with `y + p · y_stride + 15` readable; AVX-512VL too.
#[target_feature(enable = "avx512f,avx512vl,avx512vnni")]
#[inline]
unsafe fn tile8<const R: usize>(
    x: *const i16,
    x_stride: usize,
    y: *const i16,
    y_stride: usize,
    kp: usize,
    init: __m256i,
) -> [__m256i; R] {
    let mut acc = [init; R];
    let (mut xp, mut yp) = (x, y);
    for _ in 0..kp {
        // SAFETY: `yp = y + p · y_stride`, 16 i16 (the contract); unaligned.
        let yv = unsafe { _mm256_loadu_si256(yp.cast()) };
        for (r, a) in acc.iter_mut().enumerate() {
            // SAFETY: `xp = x + 2p`, row r (the contract); unaligned 4 bytes.
            let pair = unsafe { xp.wrapping_add(r * x_stride).cast::<i32>().read_unaligned() };
            *a = _mm256_dpwssd_epi32(*a, _mm256_set1_epi32(pair), yv);
        }
        xp = xp.wrapping_add(2);
        yp = yp.wrapping_add(y_stride);
    }
    acc
}

/// [`PairTile::tile_dyn`] in `vpdpwssd`: rows `r < rows` of the tile stored to
/// `out[r · out_stride..][..8 · nb]`.
///
/// # Safety
/// The contract of `attention.rs`'s `tile_dyn`; AVX-512F/VL/VNNI.
#[target_feature(enable = "avx512f,avx512vl,avx512vnni")]
#[allow(clippy::too_many_arguments)]
unsafe fn tile_dyn_vnni(
    rows: usize,
    nb: usize,
    x: *const i16,
    x_stride: usize,
    y: *const i16,
    y_stride: usize,
    kp: usize,
    init: &[i32; NR],
    out: &mut [i32],
    out_stride: usize,
) {
    macro_rules! run16 {
        ($r:literal) => {{
            // SAFETY: `init` holds 16 i32s; the tile's contract is the caller's.
            let acc = unsafe { tile16::<$r>(x, x_stride, y, y_stride, kp, _mm512_loadu_si512(init.as_ptr().cast())) };
            for (r, a) in acc.iter().enumerate() {
                let o = &mut out[r * out_stride..][..16];
                // SAFETY: `o` holds 16 i32s.
                unsafe { _mm512_storeu_si512(o.as_mut_ptr().cast(), *a) };
            }
        }};
    }
    macro_rules! run8 {
        ($r:literal) => {{
            // SAFETY: `init` holds 8 i32s and more; the tile's contract is the caller's.
            let acc = unsafe { tile8::<$r>(x, x_stride, y, y_stride, kp, _mm256_loadu_si256(init.as_ptr().cast())) };
            for (r, a) in acc.iter().enumerate() {
                let o = &mut out[r * out_stride..][..8];
                // SAFETY: `o` holds 8 i32s.
                unsafe { _mm256_storeu_si256(o.as_mut_ptr().cast(), *a) };
            }
        }};
    }
    match (rows, nb) {
        (1, 1) => run8!(1),
        (2, 1) => run8!(2),
        (3, 1) => run8!(3),
        (4, 1) => run8!(4),
        (5, 1) => run8!(5),
        (6, 1) => run8!(6),
        (1, _) => run16!(1),
        (2, _) => run16!(2),
        (3, _) => run16!(3),
        (4, _) => run16!(4),
        (5, _) => run16!(5),
        (6, _) => run16!(6),
        _ => {}
    }
}

impl PairTile for Avx512Vnni {
    #[inline(always)]
    unsafe fn tile_dyn(
        self,
        rows: usize,
        nb: usize,
        x: *const i16,
        x_stride: usize,
        y: *const i16,
        y_stride: usize,
        kp: usize,
        init: &[i32; NR],
        out: &mut [i32],
        out_stride: usize,
    ) {
        // SAFETY: the contract; `self` proves AVX-512F/VL/VNNI (`Avx512Vnni::detect`).
        unsafe { tile_dyn_vnni(rows, nb, x, x_stride, y, y_stride, kp, init, out, out_stride) }
    }
}
