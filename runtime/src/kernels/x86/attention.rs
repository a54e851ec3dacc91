//! AVX2 attention kernels, bit-identical to the row-range reference kernels
//! [`window_attention_s8_rows`](crate::kernels::reference::attention::window_attention_s8_rows),
//! [`attention_matrix_s8_rows`](crate::kernels::reference::attention::attention_matrix_s8_rows) and
//! [`attention_apply_s8_rows`](crate::kernels::reference::attention::attention_apply_s8_rows): the
//! same contract (the same checks in the same order through the shared `check_*` helpers, the
//! same parts), more scratch (stated by the `*_avx2_scratch_bytes` functions) and the same bytes.
//!
//! # One micro-kernel: i16 pairs × interleaved i16 pairs (`vpmaddwd`)
//!
//! Every product of the three kernels is `C[r][col] = Σ_k X[r][k] · Y[k][col]` with i16 operands
//! (`Q K^T`, `P V`, `A V`). `X` rows are i16 with the `k` axis padded to even length; `Y` is packed
//! once per call (or per window and head) as `[col block of 16][k / 2][16 cols][2]` i16 (the last
//! block 8 wide), zero in the padding. For a pair of `k`, one broadcast of `X[r][k], X[r][k+1]` and
//! one `vpmaddwd` with 8 columns of the packed pair give
//! `X[r][k]·Y[k][col] + X[r][k+1]·Y[k+1][col]` in 8 i32 lanes; `vpaddd` accumulates. A tile is up
//! to [`MR`] = 6 rows × 16 columns: 12 accumulators, 2 `Y` loads and 1 broadcast (15 ymm).
//! `vpmaddwd` is exact unless both products of a pair are `(−32768)²`; every `Y` here is a
//! centred int8 code in `[-255, 255]`, so it is always exact.
//!
//! # Why the sums are the reference's sums
//!
//! - `Q K^T` (matrix and window logits): `X = q − z`, `Y = k − z`, all in `[-255, 255]`; the
//!   reference's i32 dot product in another order. No partial sum overflows: every partial sum is
//!   bounded by `len · 255² ≤ i32::MAX` (`len ≤ MAX_DOT_LEN`, checked).
//! - `P V` and `A V`: a probability `p ∈ [0, 65535]` does not fit `vpmaddwd`'s signed i16, so `X`
//!   holds `p' = p − 32768` (`p ^ 0x8000` read as i16) and every accumulator starts at the
//!   column constant `K[col] = 32768 · Σ_m (v[m][col] − z_v) mod 2^32`. In wrapping i32 arithmetic
//!   the final accumulator is
//!   `K + Σ_m p'_m · v'_m ≡ 32768 · Σ v'_m + Σ (p_m − 32768) · v'_m = Σ_m p_m · v'_m (mod 2^32)`,
//!   each `vpmaddwd` lane being exact (`|p' · v'| ≤ 32768 · 255`). The true sum `T = Σ p_m v'_m`
//!   lies in `[-i32::MAX, i32::MAX]` (`A V`: the reference's row-sum check, made before any output;
//!   window attention: a softmax row sums to at most `65535 + n/2`, so `|T| < 2^28`), and an i32
//!   congruent to `T` mod 2^32 in that range is `T` itself. The padding key of an odd `N` has
//!   `v' = 0` and contributes 0 whatever its `p'`.
//!
//! # Exact vector epilogues
//!
//! - `scale_rounded` (logits) and `requantize` (outputs): `acc · M` with `vpmuldq` (signed
//!   32 × 32 → 64), `+ 2^(t−1)` (`|acc · M| < 2^62`, so no overflow), and the arithmetic shift
//!   right emulated with a logical one: `sra(x, t) = srl(x ⊕ 2^63, t) − 2^(63−t)`, exact because
//!   `x ⊕ 2^63 = x + 2^63 ∈ [0, 2^64)` and `⌊(x + 2^63) / 2^t⌋ = ⌊x / 2^t⌋ + 2^(63−t)` for `t ≤ 63`.
//!   Window logits then add the bias and the mask in i64 (sign-extended) and saturate to i32 with
//!   64-bit compares, exactly the reference's i64 sum and `sat_i32`; outputs add the zero point
//!   and clamp in 64 bits.
//! - The softmax ([`softmax_row_by`](crate::kernels::reference::softmax::softmax_row_by)):
//!   `vpmaxsd` for the maximum; `d = m − l` in wrapping i32 is the u32 difference (`d < 2^32`);
//!   `exp_q31(d)` is evaluated lane-wise with the same tables (gathered with `vpgatherdd`) and the
//!   same u64 arithmetic (`vpmuludq` for `M[h] · LO[l]`, `vpsllvq` / `vpsrlvq` for the per-lane
//!   rounding and shift `31 + S[h]`), 0 where `d ≥ EXP_RANGE`; the `e_j` are stored over the
//!   logits (the reference recomputes them: the same values) and summed in 4 u64 lanes. The
//!   reference's sum saturates, but cannot: `S ≤ N · 2^31 < 2^63` because `N < 2^32` (`N²` fits a
//!   `usize` for the matrix, `N = w² ≤ 2^20` for windows). `R = ⌊65535 · 2^46 / S⌋` is the same
//!   scalar division, and `p = (e · R + 2^45) >> 46` is `vpmuludq` (`e ≤ 2^31`, `R < 2^31`).
//!   Tails shorter than 8 use the reference's scalar `exp_q31` and formulas.
//!
//! # Scratch
//!
//! Each kernel carves its caller-provided scratch into 32-byte-aligned regions (packed operands,
//! column constants, a row tile of `X`, of logits, ...); the `*_avx2_scratch_bytes` functions give
//! the total including the alignment slack. Nothing allocates.

use core::arch::x86_64::*;
use core::ops::Range;

use crate::kernels::scratch::*;
/// Columns of one micro-kernel tile (two registers of 8 i32 lanes).
pub(super) const NR: usize = 16;
use super::Avx2;
use crate::kernels::attention::{query_bias_and_mask, AttentionLoops, Query, WindowCtx, WindowScratch};
use crate::kernels::reference::attention::{
    AttentionApplyParams, AttentionMatrixParams, AttentionShape, WindowAttentionParams,
};
use crate::kernels::reference::softmax::{
    exp_q31, EXP_HI_LEN, EXP_HI_MANTISSA, EXP_HI_SHIFT, EXP_LO, EXP_LO_LEN, EXP_RANGE, PROB_ONE, RECIP_SHIFT,
};
use crate::quant::Multiplier;

// ---------------------------------------------------------------------------------------------
// Packed operands and the micro-kernel

// Packed layout of `Y[k][col]` (`kdim × cols`): `[col block of 16][k pair][block width][2]` i16,
// `cols` padded to `cols8` (a multiple of 8: the last block is 8 wide when `cols8 % 16 == 8`) and
// `kdim` to even, zeros in the padding; `cols8 · 2 ⌈kdim/2⌉` entries. Entry `(k, col)` of block
// `c0 = col − col % 16` (width `bw`) is at `c0 · 2kp + (k / 2) · 2bw + (col − c0) · 2 + k % 2`.

/// Packs `Y[k][col] = row(k)[col] − z` (each `row(k)` holds at least `cols` codes): the layout
/// above, 8 columns of a pair at a time (sign-extend, subtract, interleave the two rows).
///
/// # Safety
///
/// AVX2 is available.
#[target_feature(enable = "avx2")]
unsafe fn pack_k_rows<'s>(
    dst: &mut [i16],
    kdim: usize,
    cols: usize,
    cols8: usize,
    z: i32,
    row: impl Fn(usize) -> &'s [i8],
) {
    let kp = kdim.div_ceil(2);
    let vz = _mm_set1_epi16(z as i16);
    let load8 = |r: &[i8], c: usize| {
        // SAFETY: the slice index checks that 8 codes are there; an unaligned 8-byte load.
        let x = unsafe { _mm_loadl_epi64(r[c..c + 8].as_ptr().cast()) };
        // codes − z in [-255, 255]: exact in i16.
        _mm_sub_epi16(_mm_cvtepi8_epi16(x), vz)
    };
    for p in 0..kp {
        let r0 = &row(2 * p)[..cols];
        let r1 = if 2 * p + 1 < kdim {
            Some(&row(2 * p + 1)[..cols])
        } else {
            None
        };
        for c in (0..cols8).step_by(8) {
            let c0 = c - c % NR;
            let bw = NR.min(cols8 - c0);
            let at = c0 * 2 * kp + p * 2 * bw + (c - c0) * 2;
            let out = &mut dst[at..at + 16];
            if c + 8 <= cols {
                let a = load8(r0, c);
                let b = r1.map_or(_mm_setzero_si128(), |r| load8(r, c));
                // SAFETY: `out` holds 16 i16s (32 bytes).
                unsafe {
                    _mm_storeu_si128(out.as_mut_ptr().cast(), _mm_unpacklo_epi16(a, b));
                    _mm_storeu_si128(out.as_mut_ptr().add(8).cast(), _mm_unpackhi_epi16(a, b));
                }
            } else {
                for (cc, pair) in out.chunks_exact_mut(2).enumerate() {
                    let col = c + cc;
                    if col < cols {
                        pair[0] = (r0[col] as i32 - z) as i16;
                        pair[1] = r1.map_or(0, |r| (r[col] as i32 - z) as i16);
                    } else {
                        pair.fill(0);
                    }
                }
            }
        }
    }
}

/// Packs `Y[k][col] = col(col)[k] − z` (each `col(col)` holds at least `kdim` codes): the layout
/// above, one pair at a time.
fn pack_k_cols<'s>(dst: &mut [i16], kdim: usize, cols: usize, cols8: usize, z: i32, col: impl Fn(usize) -> &'s [i8]) {
    let kp = kdim.div_ceil(2);
    for j in 0..cols8 {
        let c0 = j - j % NR;
        let bw = NR.min(cols8 - c0);
        let block = &mut dst[c0 * 2 * kp..][..2 * bw * kp];
        // Pair p of column j: block[p · 2bw + (j − c0) · 2 ..][..2].
        let lines = block[(j - c0) * 2..].chunks_mut(2 * bw);
        if j < cols {
            for (line, pair) in lines.zip(col(j)[..kdim].chunks(2)) {
                line[0] = (pair[0] as i32 - z) as i16;
                line[1] = pair.get(1).map_or(0, |&x| (x as i32 - z) as i16);
            }
        } else {
            for line in lines {
                line[..2].fill(0);
            }
        }
    }
}

/// One tile: `acc[r][j] = init[j] + Σ_{p < kp} madd(broadcast(x_r[2p], x_r[2p+1]), y[p][8j..8j+8])`
/// for `r < R`, `j < NB`.
///
/// # Safety
///
/// AVX2 is available; `x + r · x_stride + 2p + 1` (i16) is readable for `r < R`, `p < kp`, and
/// `y + p · y_stride + 16j + 15` for `p < kp`, `j < NB`.
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn tile<const R: usize, const NB: usize>(
    x: *const i16,
    x_stride: usize,
    y: *const i16,
    y_stride: usize,
    kp: usize,
    init: [__m256i; NB],
) -> [[__m256i; NB]; R] {
    let mut acc = [init; R];
    let mut xp = x;
    let mut yp = y;
    for _ in 0..kp {
        // SAFETY: `yp = y + p · y_stride`: in bounds by the contract (p < kp, j < NB); unaligned.
        let yv: [__m256i; NB] = core::array::from_fn(|j| unsafe { _mm256_loadu_si256(yp.wrapping_add(16 * j).cast()) });
        for (r, acc_r) in acc.iter_mut().enumerate() {
            // SAFETY: `xp = x + 2p`: in bounds by the contract (r < R, p < kp); unaligned 4 bytes.
            let pair = unsafe { xp.wrapping_add(r * x_stride).cast::<i32>().read_unaligned() };
            let b = _mm256_set1_epi32(pair);
            for (a, &yj) in acc_r.iter_mut().zip(&yv) {
                *a = _mm256_add_epi32(*a, _mm256_madd_epi16(b, yj));
            }
        }
        xp = xp.wrapping_add(2);
        yp = yp.wrapping_add(y_stride);
    }
    acc
}

/// A tile of `1 ≤ rows ≤ MR` rows and `nb ∈ {1, 2}` registers of columns, row `r` stored to
/// `out[r · out_stride..][..8·nb]` (other `rows` compute nothing; no caller passes them).
///
/// # Safety
///
/// As [`tile`] with `R = rows`, `NB = nb`.
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
unsafe fn tile_dyn(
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
        ($r:literal, $nb:literal) => {{
            // SAFETY: `init` holds 16 i32s; the tile's contract is the caller's.
            let init: [__m256i; $nb] =
                core::array::from_fn(|j| unsafe { _mm256_loadu_si256(init.as_ptr().add(8 * j).cast()) });
            // SAFETY: the caller's contract with R = rows, NB = nb.
            let acc = unsafe { tile::<$r, $nb>(x, x_stride, y, y_stride, kp, init) };
            for (r, a) in acc.iter().enumerate() {
                for (j, v) in a.iter().enumerate() {
                    let o = &mut out[r * out_stride + 8 * j..][..8];
                    // SAFETY: `o` holds 8 i32s.
                    unsafe { _mm256_storeu_si256(o.as_mut_ptr().cast(), *v) };
                }
            }
        }};
    }
    tile_shapes!(rows, nb, run);
}

/// Calls `$run!(R, NB)` with the literals of a tile of `$rows ∈ 1..=MR` rows and `$nb` registers
/// of 8 columns (1, or 2 for any other value); other row counts run nothing (no caller passes
/// them). The const generics of the tiles need literals: every [`PairTile::tile_dyn`] dispatches
/// through this one table.
macro_rules! tile_shapes {
    ($rows:expr, $nb:expr, $run:ident) => {
        match ($rows, $nb) {
            (1, 1) => $run!(1, 1),
            (2, 1) => $run!(2, 1),
            (3, 1) => $run!(3, 1),
            (4, 1) => $run!(4, 1),
            (5, 1) => $run!(5, 1),
            (6, 1) => $run!(6, 1),
            (1, _) => $run!(1, 2),
            (2, _) => $run!(2, 2),
            (3, _) => $run!(3, 2),
            (4, _) => $run!(4, 2),
            (5, _) => $run!(5, 2),
            (6, _) => $run!(6, 2),
            _ => {}
        }
    };
}
pub(super) use tile_shapes;

/// The micro-kernel of a path's three products, as [`tile_dyn`] states it: AVX2 `vpmaddwd` +
/// `vpaddd` ([`Avx2`]), or AVX-512 VNNI `vpdpwssd` (`vnni_attention.rs`), which adds the same
/// pair products modulo 2^32 in one instruction. The loops around it (`apply_avx2`,
/// `matrix_avx2`, `window_tile`) are the AVX2 ones on both paths.
///
/// A token of this trait proves AVX2 too: the [`AttentionLoops`] of every `PairTile` are the AVX2
/// loops around its micro-kernel.
pub(super) trait PairTile: Copy {
    /// [`tile_dyn`]'s contract and result.
    ///
    /// # Safety
    /// As [`tile_dyn`]; `self` proves the CPU runs the method's instructions.
    #[allow(clippy::too_many_arguments)]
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
    );

    /// [`logits_in_place`]'s contract and bytes (a logit row scaled, biased, masked and
    /// saturated). Provided: the AVX2 one.
    ///
    /// # Safety
    /// As [`logits_in_place`]; `self` proves the CPU runs the method's instructions.
    #[inline(always)]
    unsafe fn logits(self, buf: &mut [i32], scale: &Scale, bias: Option<&[i32]>, mask: Option<&[i32]>) {
        // SAFETY: every PairTile token proves AVX2.
        unsafe { logits_in_place(buf, scale, bias, mask) }
    }

    /// [`softmax_avx2`]'s contract and bytes (the softmax of a logit row). Provided: the AVX2
    /// one.
    ///
    /// # Safety
    /// As [`softmax_avx2`]; `self` proves the CPU runs the method's instructions.
    #[inline(always)]
    unsafe fn softmax(self, row: &mut [i32], len: usize, out: &mut [u16], xor: u16) {
        // SAFETY: every PairTile token proves AVX2.
        unsafe { softmax_avx2(row, len, out, xor) }
    }
}

impl PairTile for Avx2 {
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
        // SAFETY: the contract; `self` proves AVX2.
        unsafe { tile_dyn(rows, nb, x, x_stride, y, y_stride, kp, init, out, out_stride) }
    }
}

// ---------------------------------------------------------------------------------------------
// Exact vector epilogues

/// The constants of `sra(acc · M + 2^(t−1), t)` for one multiplier.
#[derive(Clone, Copy)]
pub(crate) struct Scale {
    pub(super) mantissa: __m256i,
    pub(super) round: __m256i,
    /// `t` as a shift count.
    pub(super) t: __m128i,
    /// `2^(63−t)`.
    corr: __m256i,
}

impl Scale {
    #[target_feature(enable = "avx2")]
    fn new(m: Multiplier) -> Self {
        // The reference's t (in [1, 62] for a valid multiplier, checked).
        let t = (31 - m.shift).clamp(1, 62);
        Self {
            mantissa: _mm256_set1_epi64x(m.mantissa as i64),
            round: _mm256_set1_epi64x(1i64 << (t - 1)),
            t: _mm_set_epi64x(0, t as i64),
            corr: _mm256_set1_epi64x(((1u64 << 63) >> t) as i64),
        }
    }

    /// `scale_rounded` of the sign-extended i32 in the low half of each 64-bit lane.
    #[target_feature(enable = "avx2")]
    fn apply64(&self, x: __m256i) -> __m256i {
        // |x · M| < 2^62 and 2^(t−1) ≤ 2^61: no overflow. Then the emulated arithmetic shift.
        let prod = _mm256_add_epi64(_mm256_mul_epi32(x, self.mantissa), self.round);
        let flipped = _mm256_xor_si256(prod, _mm256_set1_epi64x(i64::MIN));
        _mm256_sub_epi64(_mm256_srl_epi64(flipped, self.t), self.corr)
    }
}

/// `max(lo, min(hi, y))` on signed 64-bit lanes.
#[target_feature(enable = "avx2")]
fn clamp64(y: __m256i, lo: __m256i, hi: __m256i) -> __m256i {
    let y = _mm256_blendv_epi8(y, hi, _mm256_cmpgt_epi64(y, hi));
    _mm256_blendv_epi8(y, lo, _mm256_cmpgt_epi64(lo, y))
}

/// The low 32 bits of the 64-bit lanes of `lo` (lanes 0–3) and `hi` (lanes 4–7), in order.
#[target_feature(enable = "avx2")]
fn narrow64(lo: __m256i, hi: __m256i) -> __m256i {
    let s = _mm256_shuffle_ps::<0b10_00_10_00>(_mm256_castsi256_ps(lo), _mm256_castsi256_ps(hi));
    // s = lo0 lo1 hi0 hi1 | lo2 lo3 hi2 hi3 (32-bit): reorder the 64-bit quarters.
    _mm256_permute4x64_epi64::<0b11_01_10_00>(_mm256_castps_si256(s))
}

/// `requantize` of 8 i32 accumulators with the multiplier of `scale`: 8 i32 codes in `[lo, hi]`.
#[target_feature(enable = "avx2")]
fn requantize8(acc: __m256i, scale: &Scale, z_out: __m256i, lo: __m256i, hi: __m256i) -> __m256i {
    let lane = |x: __m256i| clamp64(_mm256_add_epi64(scale.apply64(x), z_out), lo, hi);
    let a = lane(_mm256_cvtepi32_epi64(_mm256_castsi256_si128(acc)));
    let b = lane(_mm256_cvtepi32_epi64(_mm256_extracti128_si256::<1>(acc)));
    narrow64(a, b)
}

/// 8 i32 lanes in `[-128, 127]` as 8 bytes, lane 0 first.
#[target_feature(enable = "avx2")]
fn narrow8(v: __m256i) -> [u8; 8] {
    let w = _mm256_packs_epi32(v, v); // per half: c0..c3 c0..c3 | c4..c7 c4..c7 (i16)
    let b = _mm256_packs_epi16(w, w); // per half: c0..c3 ×4 | c4..c7 ×4 (i8)
    let lo = _mm256_cvtsi256_si32(b) as u32;
    let hi = _mm256_extract_epi32::<4>(b) as u32;
    (lo as u64 | (hi as u64) << 32).to_le_bytes()
}

/// The output epilogue of a uniform multiplier.
#[derive(Clone, Copy)]
pub(crate) struct Requant {
    scale: Scale,
    z_out: __m256i,
    lo: __m256i,
    hi: __m256i,
}

impl Requant {
    #[target_feature(enable = "avx2")]
    fn new(m: Multiplier, z_out: i32, lo: i32, hi: i32) -> Self {
        Self {
            scale: Scale::new(m),
            z_out: _mm256_set1_epi64x(z_out as i64),
            lo: _mm256_set1_epi64x(lo as i64),
            hi: _mm256_set1_epi64x(hi as i64),
        }
    }

    /// Requantizes `acc[..out.len()]` (`out.len() ≤ 16 = acc.len()`) into `out`.
    #[target_feature(enable = "avx2")]
    fn store(&self, acc: &[i32], out: &mut [i8]) {
        for (j, chunk) in out.chunks_mut(8).enumerate() {
            let a = &acc[8 * j..][..8];
            // SAFETY: `a` holds 8 i32s.
            let v = unsafe { _mm256_loadu_si256(a.as_ptr().cast()) };
            let codes = narrow8(requantize8(v, &self.scale, self.z_out, self.lo, self.hi));
            for (o, &c) in chunk.iter_mut().zip(&codes) {
                *o = c as i8;
            }
        }
    }
}

/// In place, for `j < len` (8 at a time, `buf` holding `⌈len/8⌉ · 8` entries; the entries past `len`
/// are computed too, harmlessly): `buf[j] = sat_i32(scale_rounded(buf[j], m) + bias[j] + mask[j])`
/// with the sum in i64, `bias` and `mask` added only when given (same length as `buf`).
///
/// # Safety
///
/// AVX2 is available.
#[target_feature(enable = "avx2")]
pub(super) unsafe fn logits_in_place(buf: &mut [i32], scale: &Scale, bias: Option<&[i32]>, mask: Option<&[i32]>) {
    let (min, max) = (_mm256_set1_epi64x(i32::MIN as i64), _mm256_set1_epi64x(i32::MAX as i64));
    let load4 = |s: &[i32], at: usize| {
        // SAFETY: `at + 4 ≤ s.len()` (checked by the slice index).
        _mm256_cvtepi32_epi64(unsafe { _mm_loadu_si128(s[at..at + 4].as_ptr().cast()) })
    };
    let len = buf.len() / 8 * 8;
    let mut at = 0;
    while at < len {
        let mut half = [_mm256_setzero_si256(); 2];
        for (hh, h) in half.iter_mut().enumerate() {
            let o = at + 4 * hh;
            let mut y = scale.apply64(load4(buf, o));
            if let Some(b) = bias {
                y = _mm256_add_epi64(y, load4(b, o));
            }
            if let Some(m) = mask {
                y = _mm256_add_epi64(y, load4(m, o));
            }
            *h = clamp64(y, min, max);
        }
        let v = narrow64(half[0], half[1]);
        // SAFETY: `at + 8 ≤ buf.len()`.
        unsafe { _mm256_storeu_si256(buf[at..at + 8].as_mut_ptr().cast(), v) };
        at += 8;
    }
}

/// The mantissas of the softmax's high exp table, as a gather base.
pub(super) static EXP_HI_M: [u32; EXP_HI_LEN] = EXP_HI_MANTISSA;
/// The low exp table, as a gather base.
pub(super) static EXP_LO_T: [u32; EXP_LO_LEN] = EXP_LO;
/// `S[h] = (SHIFT_MUL · h + SHIFT_ADD) >> 10` for every `h < EXP_HI_LEN` (`S[h] = ⌈h · log2(e) / 4⌉`
/// with an integer rounding), checked against the table at compile time below: the shift is
/// computed in the lanes instead of gathered.
pub(super) const SHIFT_MUL: u32 = 370;
/// See [`SHIFT_MUL`].
pub(super) const SHIFT_ADD: u32 = 990;
const _: () = {
    let mut h = 0;
    while h < EXP_HI_LEN {
        assert!((SHIFT_MUL * h as u32 + SHIFT_ADD) >> 10 == EXP_HI_SHIFT[h] as u32);
        // The product fits 16 bits, so a 16-bit multiply of the (zero-high) lanes is exact.
        assert!(SHIFT_MUL * (h as u32) < 1 << 16);
        h += 1;
    }
};

/// `exp_q31(d)` of 8 u32 lanes, exactly as the scalar function (8 u32 lanes, each ≤ 2^31).
#[target_feature(enable = "avx2")]
#[inline]
fn exp8(d: __m256i) -> __m256i {
    let lim = _mm256_set1_epi32((EXP_RANGE - 1) as i32);
    let dc = _mm256_min_epu32(d, lim);
    // d < EXP_RANGE ⇔ min(d, EXP_RANGE − 1) == d.
    let valid = _mm256_cmpeq_epi32(dc, d);
    // h ≤ (EXP_RANGE − 1) >> 8 = 88 and l ≤ 255.
    let h = _mm256_srli_epi32::<8>(dc);
    let l = _mm256_and_si256(dc, _mm256_set1_epi32(EXP_LO_LEN as i32 - 1));
    // SAFETY: every index is in bounds of its table (h < EXP_HI_LEN = 89, l < 256), scale 4 bytes.
    let (m, lo) = unsafe {
        (
            _mm256_i32gather_epi32::<4>(EXP_HI_M.as_ptr().cast(), h),
            _mm256_i32gather_epi32::<4>(EXP_LO_T.as_ptr().cast(), l),
        )
    };
    // t = 31 + S[h] (see SHIFT_MUL): h < 2^16 sits in the low 16 bits of its lane and the product
    // SHIFT_MUL · h < 2^16, so `vpmullw` gives the exact 32-bit product.
    let sh = _mm256_mullo_epi16(h, _mm256_set1_epi32(SHIFT_MUL as i32));
    let sh = _mm256_srli_epi32::<10>(_mm256_add_epi32(sh, _mm256_set1_epi32(SHIFT_ADD as i32)));
    let t = _mm256_add_epi32(sh, _mm256_set1_epi32(31));
    let low32 = _mm256_set1_epi64x(0xffff_ffff);
    let one = _mm256_set1_epi64x(1);
    // (M · LO + 2^(t−1)) >> t in u64 lanes: M · LO < 2^63, 2^(t−1) ≤ 2^62, t ≤ 63.
    let e64 = |m: __m256i, lo: __m256i, t: __m256i| {
        let prod = _mm256_mul_epu32(m, lo);
        let round = _mm256_sllv_epi64(one, _mm256_sub_epi64(t, one));
        _mm256_srlv_epi64(_mm256_add_epi64(prod, round), t)
    };
    let even = e64(m, lo, _mm256_and_si256(t, low32));
    let odd = e64(
        _mm256_srli_epi64::<32>(m),
        _mm256_srli_epi64::<32>(lo),
        _mm256_srli_epi64::<32>(t),
    );
    // Each result is ≤ 2^31: it fits the low 32 bits of its lane.
    _mm256_and_si256(_mm256_or_si256(even, _mm256_slli_epi64::<32>(odd)), valid)
}

/// The softmax of `row[..len]` exactly as `softmax_row_by`, written as `p ^ xor` (u16 bits) to
/// `out[..len]`. `row` is overwritten with the `e_j` (u32 bits) on the way. `len ≥ 1`,
/// `len < 2^32`.
///
/// # Safety
///
/// AVX2 is available.
#[target_feature(enable = "avx2")]
unsafe fn softmax_avx2(row: &mut [i32], len: usize, out: &mut [u16], xor: u16) {
    let row = &mut row[..len];
    let out = &mut out[..len];
    let full = len / 8 * 8;
    let load = |s: &[i32], at: usize| {
        // SAFETY: `at + 8 ≤ s.len()` (checked by the slice index).
        unsafe { _mm256_loadu_si256(s[at..at + 8].as_ptr().cast()) }
    };
    // 1. m = max_j l_j.
    let mut vmax = _mm256_set1_epi32(i32::MIN);
    for at in (0..full).step_by(8) {
        vmax = _mm256_max_epi32(vmax, load(row, at));
    }
    let mut lanes = [0i32; 8];
    // SAFETY: `lanes` holds 8 i32s.
    unsafe { _mm256_storeu_si256(lanes.as_mut_ptr().cast(), vmax) };
    let m = lanes.iter().chain(&row[full..]).fold(i32::MIN, |a, &b| a.max(b));
    // 2. e_j = exp_q31(m − l_j) over l_j, S = Σ e_j (no saturation: S ≤ len · 2^31 < 2^63).
    let vm = _mm256_set1_epi32(m);
    let low32 = _mm256_set1_epi64x(0xffff_ffff);
    let mut vsum = _mm256_setzero_si256();
    for at in (0..full).step_by(8) {
        // m − l in [0, 2^32): the wrapping i32 difference is its u32 bits.
        let e = exp8(_mm256_sub_epi32(vm, load(row, at)));
        vsum = _mm256_add_epi64(vsum, _mm256_and_si256(e, low32));
        vsum = _mm256_add_epi64(vsum, _mm256_srli_epi64::<32>(e));
        // SAFETY: `at + 8 ≤ row.len()`.
        unsafe { _mm256_storeu_si256(row[at..at + 8].as_mut_ptr().cast(), e) };
    }
    let mut sums = [0u64; 4];
    // SAFETY: `sums` holds 4 u64s.
    unsafe { _mm256_storeu_si256(sums.as_mut_ptr().cast(), vsum) };
    let mut sum: u64 = sums.iter().sum();
    for l in &mut row[full..] {
        let e = exp_q31((m as i64 - *l as i64) as u32);
        sum += e as u64;
        *l = e as i32;
    }
    // 3. The reference's reciprocal: sum ≥ exp_q31(0) = 2^31 > 0.
    let r = ((PROB_ONE as u64) << RECIP_SHIFT) / sum;
    // 4. p_j = (e_j · R + 2^45) >> 46 (≤ 65535), then ^ xor.
    let vr = _mm256_set1_epi64x(r as i64);
    let half = _mm256_set1_epi64x(1i64 << (RECIP_SHIFT - 1));
    let vx = _mm_set1_epi16(xor as i16);
    for at in (0..full).step_by(8) {
        let e = load(row, at);
        let pe = _mm256_srli_epi64::<46>(_mm256_add_epi64(_mm256_mul_epu32(e, vr), half));
        let po = _mm256_srli_epi64::<46>(_mm256_add_epi64(_mm256_mul_epu32(_mm256_srli_epi64::<32>(e), vr), half));
        let p = _mm256_or_si256(pe, _mm256_slli_epi64::<32>(po)); // 8 × u32 ≤ 65535
        let w = _mm256_packus_epi32(p, p); // per half: p0..p3 p0..p3 | p4..p7 p4..p7
        let w = _mm256_permute4x64_epi64::<0b00_00_10_00>(w);
        let w = _mm_xor_si128(_mm256_castsi256_si128(w), vx);
        // SAFETY: `at + 8 ≤ out.len()`.
        unsafe { _mm_storeu_si128(out[at..at + 8].as_mut_ptr().cast(), w) };
    }
    for (o, &e) in out[full..].iter_mut().zip(&row[full..]) {
        let p = ((e as u32 as u64 * r + (1u64 << (RECIP_SHIFT - 1))) >> RECIP_SHIFT) as u16;
        *o = p ^ xor;
    }
}

// ---------------------------------------------------------------------------------------------
// CTA attention application

/// # Safety
///
/// AVX2 is available; the arguments passed `check_attention_apply`; `vpack` holds
/// `2 · kp · c8` i16s packed by [`pack_k_rows`], `corr` `c8` i32s, `xrows` `2 · kp · MR` i16s.
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
unsafe fn apply_avx2<T: PairTile>(
    t: T,
    shape: &AttentionShape,
    params: &AttentionApplyParams,
    a: &[u16],
    n: usize,
    rows: Range<usize>,
    out_rows: &mut [i8],
    vpack: &[i16],
    corr: &[i32],
    xrows: &mut [i16],
    lay: &ApplyLayout,
) {
    let (kp, c8) = (lay.kp, lay.c8);
    let c = shape.channels;
    let rq = Requant::new(
        params.output_multiplier,
        params.output_zero_point,
        params.range.lo,
        params.range.hi,
    );
    let x_stride = 2 * kp;
    let mut tmp = [0i32; NR * MR];
    let mut init = [0i32; NR];
    let mut r0 = rows.start;
    while r0 < rows.end {
        let mr = MR.min(rows.end - r0);
        // X rows: p ^ 0x8000 = p − 32768 as i16; the pad key (odd N) gets 0 (its v' is 0).
        for r in 0..mr {
            let src = &a[(r0 + r) * n..][..n];
            let dst = &mut xrows[r * x_stride..][..x_stride];
            for (d, &p) in dst.iter_mut().zip(src) {
                *d = (p ^ 0x8000) as i16;
            }
            dst[n..].fill(0);
        }
        let mut c0 = 0;
        while c0 < c8 {
            let bw = NR.min(c8 - c0);
            init[..bw].copy_from_slice(&corr[c0..c0 + bw]);
            // SAFETY: rows r < mr ≤ MR of `xrows` have x_stride = 2·kp entries; the packed block
            // at c0·2kp holds kp pairs of bw = 8·nb columns (the packed layout), inside `vpack`.
            unsafe {
                t.tile_dyn(
                    mr,
                    bw / 8,
                    xrows.as_ptr(),
                    x_stride,
                    vpack.as_ptr().add(c0 * 2 * kp),
                    2 * bw,
                    kp,
                    &init,
                    &mut tmp,
                    NR,
                )
            };
            let cw = bw.min(c - c0.min(c));
            for (r, t) in tmp.chunks_exact(NR).enumerate().take(mr) {
                let at = (r0 - rows.start + r) * c + c0;
                rq.store(t, &mut out_rows[at..at + cw]);
            }
            c0 += bw;
        }
        r0 += mr;
    }
}

// ---------------------------------------------------------------------------------------------
// CTA attention matrix

/// # Safety
///
/// AVX2 is available; the arguments passed `check_attention_matrix`; `kpack` holds `2 · dp · n8`
/// i16s packed by [`pack_k_cols`], `xrows` `2 · dp · MR` i16s, `logits` `n8 · MR` i32s.
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
unsafe fn matrix_avx2<T: PairTile>(
    t: T,
    shape: &AttentionShape,
    params: &AttentionMatrixParams,
    q: &[i8],
    n: usize,
    rows: Range<usize>,
    a_rows: &mut [u16],
    kpack: &[i16],
    xrows: &mut [i16],
    logits: &mut [i32],
    lay: &MatrixLayout,
) {
    let (dp, n8) = (lay.dp, lay.n8);
    let d = shape.channels;
    let zq = params.q_zero_point;
    let scale = Scale::new(params.logit_multiplier);
    let x_stride = 2 * dp;
    let zero = [0i32; NR];
    let mut r0 = rows.start;
    while r0 < rows.end {
        let mr = MR.min(rows.end - r0);
        for r in 0..mr {
            let src = &q[(r0 + r) * d..][..d];
            let dst = &mut xrows[r * x_stride..][..x_stride];
            for (x, &s) in dst.iter_mut().zip(src) {
                *x = (s as i32 - zq) as i16;
            }
            dst[d..].fill(0);
        }
        let mut c0 = 0;
        while c0 < n8 {
            let bw = NR.min(n8 - c0);
            // SAFETY: rows r < mr of `xrows` have 2·dp entries; the packed block at c0·2dp holds dp
            // pairs of bw = 8·nb key columns (the packed layout), inside `kpack`.
            unsafe {
                t.tile_dyn(
                    mr,
                    bw / 8,
                    xrows.as_ptr(),
                    x_stride,
                    kpack.as_ptr().add(c0 * 2 * dp),
                    2 * bw,
                    dp,
                    &zero,
                    &mut logits[c0..],
                    n8,
                )
            };
            c0 += bw;
        }
        for r in 0..mr {
            let row = &mut logits[r * n8..][..n8];
            // SAFETY: AVX2 is available.
            unsafe {
                t.logits(row, &scale, None, None);
                let at = (r0 - rows.start + r) * n;
                t.softmax(row, n, &mut a_rows[at..at + n], 0);
            }
        }
        r0 += mr;
    }
}

// ---------------------------------------------------------------------------------------------
// Window attention

/// One tile of `queries.len() ≤ MR` query tokens of the current window and head `h`: logits,
/// softmax, `P · V`, requantization, written to the queries' pixels in `out_rows`.
///
/// # Safety
///
/// AVX2 is available; `s` holds the packed operands of this window and head and has the sizes of
/// `ctx.lay`.
#[target_feature(enable = "avx2")]
unsafe fn window_tile<T: PairTile>(
    t: T,
    ctx: &WindowCtx<'_, (Scale, Requant)>,
    s: &mut WindowScratch<'_>,
    h: usize,
    queries: &[Query],
    masked: bool,
    out_rows: &mut [i8],
) {
    let (e, hd, w) = (ctx.e, ctx.hd, ctx.w);
    let lay = ctx.lay;
    let (n, n8, np, hp, hd8) = (lay.n, lay.n8, lay.np, lay.hp, lay.hd8);
    let mr = queries.len();
    let mut tmp = [0i32; NR * MR];
    // X rows: q_i − z (the pad channel of an odd hd stays 0).
    for (r, q) in queries.iter().enumerate() {
        let qi = &ctx.qk[s.pix[q.iy * w + q.ix] * 2 * e + h * hd..][..hd];
        for (x, &c) in s.xrows[r * 2 * hp..][..hd].iter_mut().zip(qi) {
            *x = (c as i32 - ctx.zq) as i16;
        }
    }
    // Logits: MR × n8 key columns.
    let zero = [0i32; NR];
    let mut c0 = 0;
    while c0 < n8 {
        let bw = NR.min(n8 - c0);
        // SAFETY: rows r < mr of `xrows` have 2·hp entries; the packed block at c0·2hp holds hp
        // pairs of bw = 8·nb key columns (the packed layout), inside `kpack`.
        unsafe {
            t.tile_dyn(
                mr,
                bw / 8,
                s.xrows.as_ptr(),
                2 * hp,
                s.kpack.as_ptr().add(c0 * 2 * hp),
                2 * bw,
                hp,
                &zero,
                &mut s.logits[c0..],
                n8,
            )
        };
        c0 += bw;
    }
    // Per query: bias (+ mask), scale, saturate, softmax into P' = p ^ 0x8000.
    for (r, q) in queries.iter().enumerate() {
        query_bias_and_mask(ctx, s, h, q, masked);
        let row = &mut s.logits[r * n8..][..n8];
        let mask = if masked { Some(&*s.mask_row) } else { None };
        // SAFETY: AVX2 is available.
        unsafe {
            t.logits(row, &ctx.consts.0, Some(&*s.bias_row), mask);
            // The bits of p ^ 0x8000, read by the tile as the i16 p − 32768.
            t.softmax(row, n, &mut s.prows[r * 2 * np..][..n], 0x8000);
        }
    }
    // P · V: MR × hd8 channel columns, starting from the column constants.
    let mut init = [0i32; NR];
    let mut c0 = 0;
    while c0 < hd8 {
        let bw = NR.min(hd8 - c0);
        init[..bw].copy_from_slice(&s.corr[c0..c0 + bw]);
        // SAFETY: rows r < mr of `prows` have 2·np entries; the packed block at c0·2np holds np
        // pairs of bw = 8·nb channel columns (the packed layout), inside `vpack`.
        unsafe {
            t.tile_dyn(
                mr,
                bw / 8,
                s.prows.as_ptr().cast::<i16>(),
                2 * np,
                s.vpack.as_ptr().add(c0 * 2 * np),
                2 * bw,
                np,
                &init,
                &mut tmp,
                NR,
            )
        };
        let cw = bw.min(hd - c0.min(hd));
        for (t, q) in tmp.chunks_exact(NR).zip(queries) {
            let at = q.out + h * hd + c0;
            ctx.consts.1.store(t, &mut out_rows[at..at + cw]);
        }
        c0 += bw;
    }
}

// ---------------------------------------------------------------------------------------------
// The family's inner loops

/// Runs `f` with AVX2 enabled (`f` is inlined into this function).
///
/// # Safety
/// AVX2 is available.
#[target_feature(enable = "avx2")]
unsafe fn avx2_scope<R>(f: impl FnOnce() -> R) -> R {
    f()
}

// SAFETY (every method): the trait's contract; `self` proves AVX2 (every `PairTile` token does)
// for the `#[target_feature]` functions called, and its micro-kernel's instructions.
impl<T: PairTile> AttentionLoops for T {
    type WindowConsts = (Scale, Requant);

    #[inline(always)]
    unsafe fn enabled<R>(self, f: impl FnOnce() -> R) -> R {
        unsafe { avx2_scope(f) }
    }

    #[inline(always)]
    unsafe fn pack_rows<'s>(
        self,
        dst: &mut [i16],
        kdim: usize,
        cols: usize,
        cols8: usize,
        z: i32,
        row: impl Fn(usize) -> &'s [i8],
    ) {
        unsafe { pack_k_rows(dst, kdim, cols, cols8, z, row) }
    }

    #[inline(always)]
    unsafe fn pack_cols<'s>(
        self,
        dst: &mut [i16],
        kdim: usize,
        cols: usize,
        cols8: usize,
        z: i32,
        col: impl Fn(usize) -> &'s [i8],
    ) {
        pack_k_cols(dst, kdim, cols, cols8, z, col)
    }

    #[inline(always)]
    unsafe fn apply_rows(
        self,
        shape: &AttentionShape,
        params: &AttentionApplyParams,
        a: &[u16],
        n: usize,
        rows: Range<usize>,
        out_rows: &mut [i8],
        vpack: &[i16],
        corr: &[i32],
        xrows: &mut [i16],
        lay: &ApplyLayout,
    ) {
        unsafe { apply_avx2(self, shape, params, a, n, rows, out_rows, vpack, corr, xrows, lay) }
    }

    #[inline(always)]
    unsafe fn matrix_rows(
        self,
        shape: &AttentionShape,
        params: &AttentionMatrixParams,
        q: &[i8],
        n: usize,
        rows: Range<usize>,
        a_rows: &mut [u16],
        kpack: &[i16],
        xrows: &mut [i16],
        logits: &mut [i32],
        lay: &MatrixLayout,
    ) {
        unsafe { matrix_avx2(self, shape, params, q, n, rows, a_rows, kpack, xrows, logits, lay) }
    }

    #[inline(always)]
    unsafe fn window_consts(self, params: &WindowAttentionParams<'_>) -> (Scale, Requant) {
        unsafe { window_consts_avx2(params) }
    }

    #[inline(always)]
    unsafe fn window_tile(
        self,
        ctx: &WindowCtx<'_, (Scale, Requant)>,
        s: &mut WindowScratch<'_>,
        h: usize,
        queries: &[Query],
        masked: bool,
        out_rows: &mut [i8],
    ) {
        unsafe { window_tile(self, ctx, s, h, queries, masked, out_rows) }
    }
}

/// The logit scale and output requantization of one window-attention call.
#[target_feature(enable = "avx2")]
fn window_consts_avx2(params: &WindowAttentionParams<'_>) -> (Scale, Requant) {
    let rq = Requant::new(
        params.output_multiplier,
        params.output_zero_point,
        params.range.lo,
        params.range.hi,
    );
    (Scale::new(params.logit_multiplier), rq)
}
