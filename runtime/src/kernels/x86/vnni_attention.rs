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
//!
//! # The softmax in 16 lanes
//!
//! `softmax_512` is `attention.rs`'s `softmax_avx2` (the exactness argument is there) with zmm
//! lanes: the same tables, read without gathers (the 89-entry high table as 3 and the 256-entry
//! low table as 8 two-register permutes of 32 entries, `vpermt2d`, then a select by the index's
//! upper bits: the same entries, no data-dependent address, ~3-4 % of a tiny run faster than two
//! `vpgatherdd` per 16 lanes; `exp16_is_exp_q31_on_its_whole_domain` checks every argument), the
//! same u64 arithmetic per even and odd lane, the per-lane
//! shift `31 + S[h]` with `vpsrlvq` (AVX-512 has the 64-bit arithmetic and logical shifts
//! natively, but every value here is non-negative, so logical is exact), the `e_j` summed in
//! u64 lanes; tails shorter than 16 take the reference's scalar `exp_q31` and formulas.

use core::arch::x86_64::*;

use super::attention::{logits_in_place, tile_shapes, PairTile, Scale, EXP_HI_M, EXP_LO_T, NR, SHIFT_ADD, SHIFT_MUL};
use super::Avx512Vnni;
use crate::kernels::reference::softmax::{exp_q31, EXP_LO_LEN, EXP_RANGE, PROB_ONE, RECIP_SHIFT};

/// One `vpdpwssd` tile function per register width: `R` rows × the register's columns,
/// `acc[r] = init + Σ_{p < kp} dpwssd(broadcast(x_r[2p], x_r[2p+1]), y[p])`.
macro_rules! pair_tile {
    ($(#[$doc:meta])* $name:ident, $v:ty, $load:ident, $set1:ident, $dp:ident, $features:literal) => {
        $(#[$doc])*
        ///
        /// # Safety
        /// AVX-512F/VL/VNNI; `x + r · x_stride + 2p + 1` readable for `r < R`, `p < kp`, and a
        /// whole register at `y + p · y_stride` for `p < kp`.
        #[target_feature(enable = $features)]
        #[inline]
        unsafe fn $name<const R: usize>(
            x: *const i16,
            x_stride: usize,
            y: *const i16,
            y_stride: usize,
            kp: usize,
            init: $v,
        ) -> [$v; R] {
            let mut acc = [init; R];
            let (mut xp, mut yp) = (x, y);
            for _ in 0..kp {
                // SAFETY: `yp = y + p · y_stride`, one register (the contract); unaligned.
                let yv = unsafe { $load(yp.cast()) };
                for (r, a) in acc.iter_mut().enumerate() {
                    // SAFETY: `xp = x + 2p`, row r (the contract); unaligned 4 bytes.
                    let pair = unsafe { xp.wrapping_add(r * x_stride).cast::<i32>().read_unaligned() };
                    *a = $dp(*a, $set1(pair), yv);
                }
                xp = xp.wrapping_add(2);
                yp = yp.wrapping_add(y_stride);
            }
            acc
        }
    };
}

pair_tile!(
    /// 16 columns (a packed line of a full block) in zmm.
    tile16, __m512i, _mm512_loadu_si512, _mm512_set1_epi32, _mm512_dpwssd_epi32, "avx512f,avx512vl,avx512vnni"
);
pair_tile!(
    /// 8 columns (the last block, when 8 wide) in ymm.
    tile8, __m256i, _mm256_loadu_si256, _mm256_set1_epi32, _mm256_dpwssd_epi32, "avx512f,avx512vl,avx512vnni"
);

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
    macro_rules! run {
        ($r:literal, 1) => {
            run!($r, tile8, _mm256_loadu_si256, _mm256_storeu_si256, 8)
        };
        ($r:literal, 2) => {
            run!($r, tile16, _mm512_loadu_si512, _mm512_storeu_si512, 16)
        };
        ($r:literal, $tile:ident, $load:ident, $store:ident, $cols:literal) => {{
            // SAFETY: `init` holds 16 i32s; the tile's contract is the caller's.
            let acc = unsafe { $tile::<$r>(x, x_stride, y, y_stride, kp, $load(init.as_ptr().cast())) };
            for (r, a) in acc.iter().enumerate() {
                let o = &mut out[r * out_stride..][..$cols];
                // SAFETY: `o` holds one register of i32s.
                unsafe { $store(o.as_mut_ptr().cast(), *a) };
            }
        }};
    }
    tile_shapes!(rows, nb, run);
}

/// The high exp table padded to 96 entries (6 zmm), for the permutes of [`exp16`].
static EXP_HI_PADDED: [u32; 96] = {
    let mut t = [0u32; 96];
    let mut i = 0;
    while i < EXP_HI_M.len() {
        t[i] = EXP_HI_M[i];
        i += 1;
    }
    t
};

/// `exp_q31(d)` of 16 u32 lanes (each `< 2^32`), exactly as the scalar function: `attention.rs`'s
/// `exp8` in zmm, its table lookups as register permutes.
#[target_feature(enable = "avx512f")]
#[inline]
fn exp16(d: __m512i) -> __m512i {
    let dc = _mm512_min_epu32(d, _mm512_set1_epi32((EXP_RANGE - 1) as i32));
    // d < EXP_RANGE ⇔ min(d, EXP_RANGE − 1) == d.
    let valid = _mm512_cmpeq_epi32_mask(dc, d);
    // h ≤ (EXP_RANGE − 1) >> 8 = 88 and l ≤ 255.
    let h = _mm512_srli_epi32::<8>(dc);
    let l = _mm512_and_si512(dc, _mm512_set1_epi32(EXP_LO_LEN as i32 - 1));
    // Both tables from registers: 3 two-register permutes of 32 entries for the high one (picked
    // by h ≥ 32, h ≥ 64), 8 for the low one (picked by bits 5-7 of l).
    // SAFETY: 6 · 16 entries of `EXP_HI_PADDED` and 16 · 16 of `EXP_LO_T`, unaligned loads.
    let (m, lo) = unsafe {
        let t = |i: usize| _mm512_loadu_si512(EXP_HI_PADDED.as_ptr().add(16 * i).cast());
        let m0 = _mm512_permutex2var_epi32(t(0), h, t(1));
        let m1 = _mm512_permutex2var_epi32(t(2), h, t(3));
        let m2 = _mm512_permutex2var_epi32(t(4), h, t(5));
        let m = _mm512_mask_blend_epi32(_mm512_cmpge_epu32_mask(h, _mm512_set1_epi32(32)), m0, m1);
        let m = _mm512_mask_blend_epi32(_mm512_cmpge_epu32_mask(h, _mm512_set1_epi32(64)), m, m2);
        // The low table likewise: 8 permutes of 32 entries, a 3-level select by bits 5-7 of l.
        let u = |i: usize| _mm512_loadu_si512(EXP_LO_T.as_ptr().add(16 * i).cast());
        let r: [__m512i; 8] = core::array::from_fn(|i| _mm512_permutex2var_epi32(u(2 * i), l, u(2 * i + 1)));
        let k5 = _mm512_test_epi32_mask(l, _mm512_set1_epi32(32));
        let k6 = _mm512_test_epi32_mask(l, _mm512_set1_epi32(64));
        let k7 = _mm512_test_epi32_mask(l, _mm512_set1_epi32(128));
        let a: [__m512i; 4] = core::array::from_fn(|i| _mm512_mask_blend_epi32(k5, r[2 * i], r[2 * i + 1]));
        let b0 = _mm512_mask_blend_epi32(k6, a[0], a[1]);
        let b1 = _mm512_mask_blend_epi32(k6, a[2], a[3]);
        (m, _mm512_mask_blend_epi32(k7, b0, b1))
    };
    // t = 31 + S[h] = 31 + (SHIFT_MUL · h + SHIFT_ADD) >> 10 (checked in `attention.rs`).
    let sh = _mm512_mullo_epi32(h, _mm512_set1_epi32(SHIFT_MUL as i32));
    let sh = _mm512_srli_epi32::<10>(_mm512_add_epi32(sh, _mm512_set1_epi32(SHIFT_ADD as i32)));
    let t = _mm512_add_epi32(sh, _mm512_set1_epi32(31));
    let low32 = _mm512_set1_epi64(0xffff_ffff);
    let one = _mm512_set1_epi64(1);
    // (M · LO + 2^(t−1)) >> t in u64 lanes: M · LO < 2^63, 2^(t−1) ≤ 2^62, t ≤ 63.
    let e64 = |m: __m512i, lo: __m512i, t: __m512i| {
        let prod = _mm512_mul_epu32(m, lo);
        let round = _mm512_sllv_epi64(one, _mm512_sub_epi64(t, one));
        _mm512_srlv_epi64(_mm512_add_epi64(prod, round), t)
    };
    let even = e64(m, lo, _mm512_and_si512(t, low32));
    let odd = e64(
        _mm512_srli_epi64::<32>(m),
        _mm512_srli_epi64::<32>(lo),
        _mm512_srli_epi64::<32>(t),
    );
    // Each result is ≤ 2^31: it fits the low 32 bits of its lane.
    _mm512_maskz_mov_epi32(valid, _mm512_or_si512(even, _mm512_slli_epi64::<32>(odd)))
}

/// `softmax_avx2` (the softmax of `row[..len]` as `softmax_row_by`, written as `p ^ xor` to
/// `out[..len]`, `row` overwritten with the `e_j`) in 16 lanes. `1 ≤ len < 2^32`.
///
/// # Safety
/// AVX-512F/BW.
#[target_feature(enable = "avx512f,avx512bw")]
unsafe fn softmax_512(row: &mut [i32], len: usize, out: &mut [u16], xor: u16) {
    let row = &mut row[..len];
    let out = &mut out[..len];
    let full = len / 16 * 16;
    let load = |s: &[i32], at: usize| {
        // SAFETY: `at + 16 ≤ s.len()` (checked by the slice index).
        unsafe { _mm512_loadu_si512(s[at..at + 16].as_ptr().cast()) }
    };
    // 1. m = max_j l_j.
    let mut vmax = _mm512_set1_epi32(i32::MIN);
    for at in (0..full).step_by(16) {
        vmax = _mm512_max_epi32(vmax, load(row, at));
    }
    let m = row[full..].iter().fold(_mm512_reduce_max_epi32(vmax), |a, &b| a.max(b));
    // 2. e_j = exp_q31(m − l_j), S = Σ e_j (S ≤ len · 2^31 < 2^63).
    let vm = _mm512_set1_epi32(m);
    let low32 = _mm512_set1_epi64(0xffff_ffff);
    let mut vsum = _mm512_setzero_si512();
    for at in (0..full).step_by(16) {
        // m − l in [0, 2^32): the wrapping i32 difference is its u32 bits.
        let e = exp16(_mm512_sub_epi32(vm, load(row, at)));
        vsum = _mm512_add_epi64(vsum, _mm512_and_si512(e, low32));
        vsum = _mm512_add_epi64(vsum, _mm512_srli_epi64::<32>(e));
        // SAFETY: `at + 16 ≤ row.len()`.
        unsafe { _mm512_storeu_si512(row[at..at + 16].as_mut_ptr().cast(), e) };
    }
    let mut sum = _mm512_reduce_add_epi64(vsum) as u64;
    for l in &mut row[full..] {
        let e = exp_q31((m as i64 - *l as i64) as u32);
        sum += e as u64;
        *l = e as i32;
    }
    // 3. The reference's reciprocal: sum ≥ exp_q31(0) = 2^31 > 0.
    let r = ((PROB_ONE as u64) << RECIP_SHIFT) / sum;
    // 4. p_j = (e_j · R + 2^45) >> 46 (≤ 65535), then ^ xor.
    let vr = _mm512_set1_epi64(r as i64);
    let half = _mm512_set1_epi64(1i64 << (RECIP_SHIFT - 1));
    let vx = _mm256_set1_epi16(xor as i16);
    for at in (0..full).step_by(16) {
        let e = load(row, at);
        let pe = _mm512_srli_epi64::<46>(_mm512_add_epi64(_mm512_mul_epu32(e, vr), half));
        let po = _mm512_srli_epi64::<46>(_mm512_add_epi64(_mm512_mul_epu32(_mm512_srli_epi64::<32>(e), vr), half));
        // 16 × u32 ≤ 65535.
        let p = _mm512_or_si512(pe, _mm512_slli_epi64::<32>(po));
        // Truncating to 16 bits keeps every p (≤ 65535) in lane order.
        let w = _mm256_xor_si256(_mm512_cvtepi32_epi16(p), vx);
        // SAFETY: `at + 16 ≤ out.len()`.
        unsafe { _mm256_storeu_si256(out[at..at + 16].as_mut_ptr().cast(), w) };
    }
    for (o, &e) in out[full..].iter_mut().zip(&row[full..]) {
        let p = ((e as u32 as u64 * r + (1u64 << (RECIP_SHIFT - 1))) >> RECIP_SHIFT) as u16;
        *o = p ^ xor;
    }
}

/// [`logits_in_place`] (`buf[j] = sat_i32(scale_rounded(buf[j], m) + bias[j] + mask[j])`, the
/// sum in i64) 16 logits at a time: AVX-512 has the 64-bit arithmetic shift (`vpsraq`) and the
/// 64-bit min / max that AVX2 emulates, so `scale_rounded` is `vpmuldq`, `vpaddq` of `2^(t−1)`
/// and `vpsraq` by `t`, exactly the reference's `(x · M + 2^(t−1)) >> t` (`|x · M| < 2^62`, no
/// overflow). A last 8 entries (`buf.len()` is a multiple of 8) go through the AVX2 loop.
///
/// # Safety
/// AVX-512F; `bias` and `mask` at least as long as `buf`.
#[target_feature(enable = "avx512f")]
unsafe fn logits_512(buf: &mut [i32], scale: &Scale, bias: Option<&[i32]>, mask: Option<&[i32]>) {
    let mantissa = _mm512_broadcast_i64x4(scale.mantissa);
    let round = _mm512_broadcast_i64x4(scale.round);
    let (min, max) = (_mm512_set1_epi64(i32::MIN as i64), _mm512_set1_epi64(i32::MAX as i64));
    let load8 = |s: &[i32], at: usize| {
        // SAFETY: `at + 8 ≤ s.len()` (checked by the slice index).
        _mm512_cvtepi32_epi64(unsafe { _mm256_loadu_si256(s[at..at + 8].as_ptr().cast()) })
    };
    let full = buf.len() / 16 * 16;
    let mut at = 0;
    while at < full {
        let half = [at, at + 8].map(|o| {
            let prod = _mm512_add_epi64(_mm512_mul_epi32(load8(buf, o), mantissa), round);
            let mut y = _mm512_sra_epi64(prod, scale.t);
            if let Some(b) = bias {
                y = _mm512_add_epi64(y, load8(b, o));
            }
            if let Some(m) = mask {
                y = _mm512_add_epi64(y, load8(m, o));
            }
            _mm512_min_epi64(_mm512_max_epi64(y, min), max)
        });
        let v = _mm512_inserti64x4::<1>(
            _mm512_castsi256_si512(_mm512_cvtepi64_epi32(half[0])),
            _mm512_cvtepi64_epi32(half[1]),
        );
        // SAFETY: `at + 16 ≤ buf.len()`.
        unsafe { _mm512_storeu_si512(buf[at..at + 16].as_mut_ptr().cast(), v) };
        at += 16;
    }
    if at < buf.len() {
        // SAFETY: AVX-512F implies AVX2 (and `Avx512Vnni::detect` asks for both); the tails keep
        // the contract's lengths.
        unsafe { logits_in_place(&mut buf[at..], scale, bias.map(|b| &b[at..]), mask.map(|m| &m[at..])) };
    }
}

impl PairTile for Avx512Vnni {
    #[inline(always)]
    unsafe fn logits(self, buf: &mut [i32], scale: &Scale, bias: Option<&[i32]>, mask: Option<&[i32]>) {
        // SAFETY: `self` proves AVX-512F (and AVX2).
        unsafe { logits_512(buf, scale, bias, mask) }
    }

    #[inline(always)]
    unsafe fn softmax(self, row: &mut [i32], len: usize, out: &mut [u16], xor: u16) {
        // SAFETY: `self` proves AVX-512F/BW.
        unsafe { softmax_512(row, len, out, xor) }
    }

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

#[cfg(all(test, feature = "std"))]
mod tests {
    use super::*;

    /// `exp16` equals the scalar `exp_q31` on every argument below `EXP_RANGE` (every entry of
    /// both tables, every permute segment and select) and on arguments past it (0).
    #[test]
    fn exp16_is_exp_q31_on_its_whole_domain() {
        if Avx512Vnni::detect().is_none() {
            std::eprintln!("skipped: this CPU lacks AVX-512 VNNI");
            return;
        }
        let past = [EXP_RANGE, EXP_RANGE + 1, 1 << 20, u32::MAX >> 1, u32::MAX - 1, u32::MAX];
        let args: std::vec::Vec<u32> = (0..EXP_RANGE + 16).chain(past).collect();
        for chunk in args.chunks(16) {
            let mut d = [0u32; 16];
            d[..chunk.len()].copy_from_slice(chunk);
            let mut e = [0u32; 16];
            // SAFETY: AVX-512F (detected above); 16 u32s each way.
            unsafe {
                let v = exp16(_mm512_loadu_si512(d.as_ptr().cast()));
                _mm512_storeu_si512(e.as_mut_ptr().cast(), v);
            }
            for (&x, &y) in d.iter().zip(&e).take(chunk.len()) {
                assert_eq!(y, crate::kernels::reference::softmax::exp_q31(x), "d = {x}");
            }
        }
    }
}
