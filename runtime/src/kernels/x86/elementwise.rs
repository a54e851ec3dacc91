//! AVX2 elementwise and channel-movement kernels, bit-identical to the reference part variants
//! [`add_s8_part`](crate::kernels::reference::add::add_s8_part),
//! [`requantize_s8_s8_part`](crate::kernels::reference::movement::requantize_s8_s8_part),
//! [`requantize_s16_s8_part`](crate::kernels::reference::movement::requantize_s16_s8_part),
//! [`lut_s8_part`](crate::kernels::reference::lut::lut_s8_part),
//! [`lut_s8_to_s16_part`](crate::kernels::reference::gru::lut_s8_to_s16_part),
//! [`mul_q15_part`](crate::kernels::reference::gru::mul_q15_part),
//! [`add_s16_part`](crate::kernels::reference::gru::add_s16_part),
//! [`gru_update_q15_part`](crate::kernels::reference::gru::gru_update_q15_part),
//! [`concat_channels_s8_part`](crate::kernels::reference::movement::concat_channels_s8_part) and
//! [`slice_channels_s8_part`](crate::kernels::reference::movement::slice_channels_s8_part): the same
//! arguments (plus the [`Avx2`] token), the same checks in the same order (through the reference's
//! shared `check_*` helpers), the same parts, no scratch (the reference's `scratch_bytes`, 0) and
//! the same bytes. Elementwise parts are element ranges of the output; concat and slice parts are
//! pixel ranges. Nothing allocates: the only buffers are small stack arrays.
//!
//! # Exact `scale_rounded` in 8 lanes
//!
//! `scale_rounded(x, m) = (x · M + 2^(t−1)) >> t` (`t = 31 − shift ∈ [1, 62]`, arithmetic shift)
//! is computed with `vpmuldq` (signed 32 × 32 → 64) on the even and on the odd i32 lanes. Adding
//! `2^62` to the rounding term makes the 64-bit value `V = x·M + 2^(t−1) + 2^62` non-negative
//! (`|x · M| < 2^62`) and below `2^64`, so a *logical* shift is exact:
//! `V >> t = scale_rounded(x, m) + 2^(62−t)` (`2^62` is a multiple of `2^t`). The even lanes keep
//! the low 32 bits of `V >> t`; for the odd lanes the same bits `t .. t + 32` of `V` are moved to
//! the high half of the 64-bit lane with one shift (left by `32 − t` when `t < 32`, else right by
//! `t − 32`; the kernels are monomorphized on the direction), and a dword blend merges the two.
//! The constant `2^(62−t)` is then subtracted (folded with the zero point) in wrapping i32
//! arithmetic: exact whenever the true result fits an i32, which every use below guarantees. An
//! input zero point is folded into the rounding term (`(x − z) · M = x · M − z · M`).
//!
//! # Clamping the accumulator first
//!
//! `requantize(s, m, z, lo, hi)` can be far outside i32 before its clamp. `y(s) = scale_rounded(s, m)`
//! is non-decreasing in `s`, so with `s_lo` the largest `s` with `y(s) + z ≤ lo` and `s_hi` the
//! smallest with `y(s) + z ≥ hi` (exact integer formulas in `acc_bounds`, once per call), each
//! clamped into the accumulator's possible range `[A, B]` (`A ≤ 0 ≤ B`),
//! `s' = max(min(s, s_hi), s_lo)` gives `clamp(y(s') + z) = clamp(y(s) + z)` for every `s` in
//! `[A, B]`: above `s_hi` both sides are `hi`, below `s_lo` both are `lo`, in between `s' = s`. And
//! `y(s')` fits an i32 with room to spare: one step of `s` moves `y` by at most `⌈M / 2^t⌉ ≤ 2^30`, so
//! `y(s_lo) ≥ lo − z − 2^30`, `y(s_hi) ≤ hi − z + 2^30`, and where a bound was clamped to `A` or `B`,
//! `y` there lies between `y(0) = 0` and the bound's target. The final clamp is then the saturating
//! packs to i8 (`[-128, 127]`) and a byte min/max with `[lo, hi]`.
//!
//! Per kernel:
//! - `add_s8`: the input rescales `a' = scale_rounded((a − z_a) · 2^L, m_a)` are computed as
//!   `((a − z_a) · M_a + 2^(t_a − L − 1)) >> (t_a − L)`, the same rational number (`t_a ≥ 31 > L`:
//!   the input multipliers are below 1), and fit i32 (`|a'| ≤ 255 · 2^22`); the sum `a' + b'` fits
//!   i32 (reference module documentation), is clamped as above and requantized.
//! - `requantize_s8_s8` (also in concat and slice): the clamp is applied to the codes (`x − z_in`
//!   ranges over `[−128 − z_in, 127 − z_in] ∋ 0`), then `scale_rounded(x − z_in, m)`.
//! - `requantize_s16_s8`: the clamp on the int16 input, then the rescale.
//! - `add_s16`: each `scale_rounded` is kept in 64 bits (`|·| < 2^46`), the two are summed in 64
//!   bits and saturated to int16 with 64-bit compares: the reference's i64 sum and `sat16`.
//!
//! # Q15 and lookups
//!
//! - `mul_q15`: `vpmulhrsw` computes `((a·b >> 14) + 1) >> 1 = (a·b + 2^14) >> 15` exactly and
//!   wraps only for `(−32768)²`, whose result `32768` it returns as `−32768`; no other product
//!   rounds to `−32768` (the most negative is `−32768 · 32767 → −32767`), so every `−32768` lane is
//!   replaced by `32767`, the reference's saturation.
//! - `gru_update_q15`: in i32 lanes, `vpmulld` for `z · (q − h)` (fits i32, reference module
//!   documentation), `+ 2^14`, `vpsrad` by 15, `+ h`, and the saturating pack to int16 is `sat16`.
//! - `lut_s8` and `lut_s8_to_s16`: 256-entry tables read with `vpshufb` on 16-entry slices. With
//!   `u = x & 0x7F` and the lower half (`x < 0`, entries `0..128`) as slices `T_0..T_7`, step `i`
//!   looks up `u − 16i` in `T_i ⊕ T_{i−1}` (`T_{−1} = 0`): `vpshufb` gives entry `u & 15` when
//!   `u − 16i ≥ 0` (bit 7 clear) and 0 otherwise, so the XOR of the 8 steps telescopes to
//!   `T_{u >> 4}[u & 15]`, the table entry `x + 128`. The upper half (`x ≥ 0`) is the same with
//!   slices `T_8..T_15`, and a byte blend on the sign of `x` picks the half. The int16 table is two
//!   such byte tables (low and high bytes), interleaved at the end.
//!
//! # Concat and slice
//!
//! Pure copies move the same bytes, a pixel's channels at a time (overlapping fixed-size moves for
//! the small widths). Requantized inputs of a concat are requantized a block of pixels at a time
//! (contiguous in the input) into a stack buffer and copied out; a requantized slice is copied
//! into the output, then requantized there in place.

use core::arch::x86_64::*;

use super::Avx2;
use crate::kernels::elementwise::ElementwiseLoops;
use crate::kernels::reference::add::AddParams;
use crate::kernels::reference::gru::{gru_update_q15_one, mul_q15_one, AddS16Params};
use crate::kernels::reference::lut::LUT_S8_LEN;
use crate::kernels::reference::movement::{RequantS16S8Params, RequantS8Params};
use crate::kernels::{I8_MAX, I8_MIN};
use crate::quant::Multiplier;

// ---------------------------------------------------------------------------------------------
// Scalar set-up (once per call)

/// `t = 31 − shift` exactly as [`scale_rounded`] computes it (in `[1, 62]` for a valid multiplier).
fn shift_of(m: Multiplier) -> i32 {
    (31 - m.shift).clamp(1, 62)
}

/// `2^(62−t) mod 2^32` as an i32: the bias a [`Scale`] leaves in its lanes.
fn lane_bias(t: i32) -> i32 {
    (1u64 << (62 - t)) as u32 as i32
}

/// The accumulator clamp `[s_lo, s_hi]` of the module documentation for `requantize(·, m, z, lo,
/// hi)`, each bound clamped into `[a, b]` (`a ≤ 0 ≤ b`, the accumulator's possible range).
/// `m` must be valid (checked by the caller's `check_*`).
fn acc_bounds(m: Multiplier, z: i32, lo: i32, hi: i32, a: i64, b: i64) -> (i64, i64) {
    if m.mantissa <= 0 {
        // The zero multiplier: y ≡ 0, nothing to clamp.
        return (a, b);
    }
    let t = shift_of(m);
    let mant = m.mantissa as i128;
    // y(s) ≤ v  ⟺  s·M + 2^(t−1) < (v + 1)·2^t  ⟺  s ≤ ⌊((v + 1)·2^t − 2^(t−1) − 1) / M⌋.
    let last_at_most = |v: i64| -> i128 {
        let num = ((v as i128 + 1) << t) - (1i128 << (t - 1)) - 1;
        num.div_euclid(mant)
    };
    let s_lo = last_at_most((lo - z) as i64);
    let s_hi = last_at_most((hi - z) as i64 - 1) + 1;
    let clamp = |s: i128| s.clamp(a as i128, b as i128) as i64;
    (clamp(s_lo), clamp(s_hi))
}

// ---------------------------------------------------------------------------------------------
// Vector helpers

/// `x ↦ scale_rounded(x − z, M·2^(shift−31)) + 2^(62−t)` (mod 2^32) on 8 i32 lanes, for a
/// mantissa `M`, a shift count `t ∈ [1, 62]` and a folded zero point `z`, valid while
/// `|(x − z) · M| < 2^62` (module documentation).
#[derive(Clone, Copy)]
struct Scale {
    mantissa: __m256i,
    /// `2^62 + 2^(t−1) − z·M` in each 64-bit lane.
    round: __m256i,
    t: __m128i,
    /// The odd lanes' results go to the high halves of the 64-bit lanes directly: `V << (32 − t)`
    /// when `t < 32` (`odd_left`), else `V >> (t − 32)` (bits `t..t + 32` of `V` either way).
    odd_left: bool,
    t_odd: __m128i,
}

impl Scale {
    #[target_feature(enable = "avx2")]
    fn new(mantissa: i32, t: i32, z: i32) -> Self {
        // |z · M| < 2^39: the constant is inside (0, 2^63).
        let round = (1i64 << 62) + (1i64 << (t - 1)) - z as i64 * mantissa as i64;
        let odd_left = t < 32;
        Self {
            mantissa: _mm256_set1_epi64x(mantissa as i64),
            round: _mm256_set1_epi64x(round),
            t: _mm_set_epi64x(0, t as i64),
            odd_left,
            t_odd: _mm_set_epi64x(0, if odd_left { 32 - t } else { t - 32 } as i64),
        }
    }

    /// `V = (x − z)·M + 2^(t−1) + 2^62 ∈ [0, 2^64)` of the even lanes (`lanes = x`) or, after
    /// moving the odd lanes down, of the odd ones (wrapping 64-bit adds give V's bits exactly).
    #[target_feature(enable = "avx2")]
    #[inline]
    fn value(&self, lanes: __m256i) -> __m256i {
        _mm256_add_epi64(_mm256_mul_epi32(lanes, self.mantissa), self.round)
    }

    /// `V >> t`: the biased 64-bit results.
    #[target_feature(enable = "avx2")]
    #[inline]
    fn wide(&self, lanes: __m256i) -> __m256i {
        _mm256_srl_epi64(self.value(lanes), self.t)
    }

    /// The 8 biased results, lane order. `LEFT` must be `self.odd_left` (the kernels are
    /// monomorphized on it, so the loops have no branch).
    #[target_feature(enable = "avx2")]
    #[inline]
    fn biased<const LEFT: bool>(&self, x: __m256i) -> __m256i {
        let even = self.wide(x);
        let v = self.value(_mm256_shuffle_epi32::<0xF5>(x));
        let odd = if LEFT {
            _mm256_sll_epi64(v, self.t_odd)
        } else {
            _mm256_srl_epi64(v, self.t_odd)
        };
        _mm256_blend_epi32::<0xAA>(even, odd)
    }
}

/// Calls `$f::<L>($args)` with the const `L = $flag` (one monomorphization per value).
macro_rules! with_flag {
    ($flag:expr, $f:ident $(:: <$($pre:tt),*>)? ($($args:expr),* $(,)?)) => {
        if $flag {
            $f::<$($($pre,)*)? true>($($args),*)
        } else {
            $f::<$($($pre,)*)? false>($($args),*)
        }
    };
}

/// 4 vectors of 8 i32 lanes (element order) saturated to 32 i8, element order.
#[target_feature(enable = "avx2")]
#[inline]
fn pack_s8(v: [__m256i; 4]) -> __m256i {
    // packs per 128-bit half: dwords [v0 0..4, v1 0..4, v2 0..4, v3 0..4 | v0 4..8, ...].
    let c = _mm256_packs_epi16(_mm256_packs_epi32(v[0], v[1]), _mm256_packs_epi32(v[2], v[3]));
    _mm256_permutevar8x32_epi32(c, _mm256_setr_epi32(0, 4, 1, 5, 2, 6, 3, 7))
}

/// 2 vectors of 8 i32 lanes (element order) saturated to 16 i16, element order.
#[target_feature(enable = "avx2")]
#[inline]
fn pack_s16(lo: __m256i, hi: __m256i) -> __m256i {
    // packs per 128-bit half: qwords [lo 0..4, hi 0..4 | lo 4..8, hi 4..8].
    _mm256_permute4x64_epi64::<0xD8>(_mm256_packs_epi32(lo, hi))
}

/// 8 sign-extended i8 at `p`.
///
/// # Safety
/// AVX2; `p` readable for 8 bytes.
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn load8_epi32(p: *const i8) -> __m256i {
    // SAFETY: the caller's contract; an unaligned 8-byte load.
    _mm256_cvtepi8_epi32(unsafe { _mm_loadl_epi64(p.cast()) })
}

/// 8 sign-extended i16 at `p`.
///
/// # Safety
/// AVX2; `p` readable for 8 i16.
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn load8_epi16_epi32(p: *const i16) -> __m256i {
    // SAFETY: the caller's contract; an unaligned 16-byte load.
    _mm256_cvtepi16_epi32(unsafe { _mm_loadu_si128(p.cast()) })
}

// ---------------------------------------------------------------------------------------------
// add_s8

/// The per-call constants of the AVX2 add.
struct AddVec {
    a: Scale,
    b: Scale,
    out: Scale,
    /// The two input biases, summed.
    bias_ab: __m256i,
    /// The output bias minus the output zero point.
    bias_out: __m256i,
    s_lo: __m256i,
    s_hi: __m256i,
    lo: __m256i,
    hi: __m256i,
}

impl AddVec {
    #[target_feature(enable = "avx2")]
    fn new(p: &AddParams) -> Self {
        // t − L ∈ [9, 62]: input multipliers have shift ≤ 0 (t ≥ 31) and L ≤ 22 (checked).
        let ta = shift_of(p.input_multiplier) - p.left_shift;
        let tb = shift_of(p.input_b_multiplier) - p.left_shift;
        let to = shift_of(p.output_multiplier);
        let (z, lo, hi) = (p.output_zero_point, p.range.lo, p.range.hi);
        let (s_lo, s_hi) = acc_bounds(p.output_multiplier, z, lo, hi, i32::MIN as i64, i32::MAX as i64);
        Self {
            a: Scale::new(p.input_multiplier.mantissa, ta, p.input_zero_point),
            b: Scale::new(p.input_b_multiplier.mantissa, tb, p.input_b_zero_point),
            out: Scale::new(p.output_multiplier.mantissa, to, 0),
            bias_ab: _mm256_set1_epi32(lane_bias(ta).wrapping_add(lane_bias(tb))),
            bias_out: _mm256_set1_epi32(lane_bias(to).wrapping_sub(z)),
            s_lo: _mm256_set1_epi32(s_lo as i32),
            s_hi: _mm256_set1_epi32(s_hi as i32),
            lo: _mm256_set1_epi8(lo as i8),
            hi: _mm256_set1_epi8(hi as i8),
        }
    }

    /// 8 outputs (i32, before the final clamp) from 8 codes of `a` and of `b`.
    #[target_feature(enable = "avx2")]
    #[inline]
    fn group<const A: bool, const B: bool, const O: bool>(&self, xa: __m256i, xb: __m256i) -> __m256i {
        // a' + b' fits i32, so the wrapping i32 sum minus both biases is exact.
        let s = _mm256_add_epi32(self.a.biased::<A>(xa), self.b.biased::<B>(xb));
        let s = _mm256_sub_epi32(s, self.bias_ab);
        let s = _mm256_max_epi32(_mm256_min_epi32(s, self.s_hi), self.s_lo);
        _mm256_sub_epi32(self.out.biased::<O>(s), self.bias_out)
    }

    /// 32 outputs from 32 codes of `a` and of `b`.
    ///
    /// # Safety
    /// AVX2; `a`, `b` readable for 32 bytes.
    #[target_feature(enable = "avx2")]
    #[inline]
    unsafe fn block<const A: bool, const B: bool, const O: bool>(&self, a: *const i8, b: *const i8) -> __m256i {
        // SAFETY: 8g + 8 ≤ 32 bytes of each input for g < 4.
        let r = unsafe {
            [
                self.group::<A, B, O>(load8_epi32(a), load8_epi32(b)),
                self.group::<A, B, O>(load8_epi32(a.add(8)), load8_epi32(b.add(8))),
                self.group::<A, B, O>(load8_epi32(a.add(16)), load8_epi32(b.add(16))),
                self.group::<A, B, O>(load8_epi32(a.add(24)), load8_epi32(b.add(24))),
            ]
        };
        _mm256_min_epi8(_mm256_max_epi8(pack_s8(r), self.lo), self.hi)
    }
}

/// # Safety
/// AVX2; `a`, `b` and `out` have one length; `p` passed [`AddParams::check`].
#[target_feature(enable = "avx2")]
unsafe fn add_s8_avx2(p: &AddParams, a: &[i8], b: &[i8], out: &mut [i8]) {
    let v = AddVec::new(p);
    let (fa, fb, fo) = (v.a.odd_left, v.b.odd_left, v.out.odd_left);
    // SAFETY: the caller's contract; the flags are the scales' `odd_left`.
    unsafe {
        match (fa, fb) {
            (false, false) => with_flag!(fo, add_s8_loop::<false, false>(&v, a, b, out)),
            (false, true) => with_flag!(fo, add_s8_loop::<false, true>(&v, a, b, out)),
            (true, false) => with_flag!(fo, add_s8_loop::<true, false>(&v, a, b, out)),
            (true, true) => with_flag!(fo, add_s8_loop::<true, true>(&v, a, b, out)),
        }
    }
}

/// # Safety
/// As [`add_s8_avx2`], with `A`, `B`, `O` the `odd_left` of `v`'s scales.
#[target_feature(enable = "avx2")]
unsafe fn add_s8_loop<const A: bool, const B: bool, const O: bool>(v: &AddVec, a: &[i8], b: &[i8], out: &mut [i8]) {
    let n = out.len();
    let mut i = 0;
    while i + 32 <= n {
        // SAFETY: i + 32 ≤ n, the length of all three slices.
        unsafe {
            let y = v.block::<A, B, O>(a.as_ptr().add(i), b.as_ptr().add(i));
            _mm256_storeu_si256(out.as_mut_ptr().add(i).cast(), y);
        }
        i += 32;
    }
    if i < n {
        // The tail through the same vector code, on zero-padded copies.
        let (mut ta, mut tb, mut to) = ([0i8; 32], [0i8; 32], [0i8; 32]);
        ta[..n - i].copy_from_slice(&a[i..]);
        tb[..n - i].copy_from_slice(&b[i..]);
        // SAFETY: the three arrays hold 32 bytes.
        unsafe { _mm256_storeu_si256(to.as_mut_ptr().cast(), v.block::<A, B, O>(ta.as_ptr(), tb.as_ptr())) };
        out[i..].copy_from_slice(&to[..n - i]);
    }
}

// ---------------------------------------------------------------------------------------------
// int8 → int8 requantization (also concat and slice)

/// The per-call constants of `RequantS8Params::apply` in vector form.
pub(super) struct RequantS8Vec {
    scale: Scale,
    /// Lane bias minus the output zero point.
    bias: __m256i,
    /// The accumulator clamp on the codes: `[s_lo + z_in, s_hi + z_in]` (inside `[-128, 127]`).
    x_lo: __m256i,
    x_hi: __m256i,
}

impl RequantS8Vec {
    #[target_feature(enable = "avx2")]
    pub(super) fn new(p: &RequantS8Params) -> Self {
        let t = shift_of(p.multiplier);
        let zi = p.input_zero_point;
        let (z, zi64) = (p.output_zero_point, zi as i64);
        let (d_lo, d_hi) = acc_bounds(
            p.multiplier,
            z,
            I8_MIN,
            I8_MAX,
            I8_MIN as i64 - zi64,
            I8_MAX as i64 - zi64,
        );
        Self {
            scale: Scale::new(p.multiplier.mantissa, t, zi),
            bias: _mm256_set1_epi32(lane_bias(t).wrapping_sub(z)),
            x_lo: _mm256_set1_epi32((d_lo + zi64) as i32),
            x_hi: _mm256_set1_epi32((d_hi + zi64) as i32),
        }
    }

    /// 8 codes, as i32 in `[-128, 127]`.
    #[target_feature(enable = "avx2")]
    #[inline]
    fn eight<const L: bool>(&self, x: __m256i) -> __m256i {
        let x = _mm256_max_epi32(_mm256_min_epi32(x, self.x_hi), self.x_lo);
        _mm256_sub_epi32(self.scale.biased::<L>(x), self.bias)
    }

    /// 32 outputs from 32 codes at `src`.
    ///
    /// # Safety
    /// AVX2; `src` readable for 32 bytes.
    #[target_feature(enable = "avx2")]
    #[inline]
    unsafe fn block<const L: bool>(&self, src: *const i8) -> __m256i {
        // SAFETY: 8g + 8 ≤ 32 bytes.
        let r: [__m256i; 4] = core::array::from_fn(|g| self.eight::<L>(unsafe { load8_epi32(src.add(8 * g)) }));
        pack_s8(r)
    }

    /// `dst[j] = apply(src[j])` for `j < n`; `src == dst` is allowed (each block is read before it
    /// is written).
    ///
    /// # Safety
    /// AVX2; `src` readable and `dst` writable for `n` bytes, equal or not overlapping.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn run(&self, src: *const i8, dst: *mut i8, n: usize) {
        // SAFETY: the caller's contract; the flag is the scale's `odd_left`.
        unsafe { with_flag!(self.scale.odd_left, requant_s8_loop(self, src, dst, n)) }
    }
}

/// [`RequantS8Vec::run`] with `L` its scale's `odd_left`.
///
/// # Safety
/// As [`RequantS8Vec::run`].
#[target_feature(enable = "avx2")]
unsafe fn requant_s8_loop<const L: bool>(v: &RequantS8Vec, src: *const i8, dst: *mut i8, n: usize) {
    {
        let mut i = 0;
        while i + 32 <= n {
            // SAFETY: i + 32 ≤ n.
            unsafe { _mm256_storeu_si256(dst.add(i).cast(), v.block::<L>(src.add(i))) };
            i += 32;
        }
        if i < n {
            let (mut t, mut o) = ([0i8; 32], [0i8; 32]);
            // SAFETY: n − i < 32 bytes from i, inside both ranges; the arrays hold 32.
            unsafe {
                core::ptr::copy_nonoverlapping(src.add(i), t.as_mut_ptr(), n - i);
                _mm256_storeu_si256(o.as_mut_ptr().cast(), v.block::<L>(t.as_ptr()));
                core::ptr::copy_nonoverlapping(o.as_ptr(), dst.add(i), n - i);
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// int16 → int8 requantization

/// # Safety
/// AVX2; `input` and `out` have one length; `p` passed its check.
#[target_feature(enable = "avx2")]
unsafe fn requantize_s16_s8_avx2(p: &RequantS16S8Params, input: &[i16], out: &mut [i8]) {
    // SAFETY: the caller's contract; the flag is the scale's `odd_left` (`t < 32`).
    unsafe { with_flag!(shift_of(p.multiplier) < 32, requantize_s16_s8_loop(p, input, out)) }
}

/// # Safety
/// As [`requantize_s16_s8_avx2`], with `L = (t < 32)`.
#[target_feature(enable = "avx2")]
unsafe fn requantize_s16_s8_loop<const L: bool>(p: &RequantS16S8Params, input: &[i16], out: &mut [i8]) {
    let t = shift_of(p.multiplier);
    let z = p.output_zero_point;
    let (s_lo, s_hi) = acc_bounds(p.multiplier, z, I8_MIN, I8_MAX, i16::MIN as i64, i16::MAX as i64);
    let scale = Scale::new(p.multiplier.mantissa, t, 0);
    let bias = _mm256_set1_epi32(lane_bias(t).wrapping_sub(z));
    let (vlo, vhi) = (_mm256_set1_epi32(s_lo as i32), _mm256_set1_epi32(s_hi as i32));
    let block = |src: *const i16| {
        let r: [__m256i; 4] = core::array::from_fn(|g| {
            // SAFETY: the callers below pass 32 readable i16; 8g + 8 ≤ 32.
            let x = unsafe { load8_epi16_epi32(src.add(8 * g)) };
            let x = _mm256_max_epi32(_mm256_min_epi32(x, vhi), vlo);
            _mm256_sub_epi32(scale.biased::<L>(x), bias)
        });
        pack_s8(r)
    };
    let n = out.len();
    let mut i = 0;
    while i + 32 <= n {
        // SAFETY: i + 32 ≤ n for both slices.
        unsafe { _mm256_storeu_si256(out.as_mut_ptr().add(i).cast(), block(input.as_ptr().add(i))) };
        i += 32;
    }
    if i < n {
        let (mut t, mut o) = ([0i16; 32], [0i8; 32]);
        t[..n - i].copy_from_slice(&input[i..]);
        // SAFETY: the arrays hold 32 elements.
        unsafe { _mm256_storeu_si256(o.as_mut_ptr().cast(), block(t.as_ptr())) };
        out[i..].copy_from_slice(&o[..n - i]);
    }
}

// ---------------------------------------------------------------------------------------------
// Lookup tables

/// The 16 telescoped `vpshufb` slices of a 256-byte table (module documentation): `[0..8]` for
/// the entries `0..128` (codes `x < 0`), `[8..16]` for `128..256`.
#[target_feature(enable = "avx2")]
fn byte_slices(table: &[u8; LUT_S8_LEN]) -> [__m256i; 16] {
    let slice = |k: usize| {
        let s: &[u8; 16] = table[16 * k..][..16].try_into().unwrap_or(&[0; 16]);
        // SAFETY: `s` is 16 bytes.
        _mm256_broadcastsi128_si256(unsafe { _mm_loadu_si128(s.as_ptr().cast()) })
    };
    core::array::from_fn(|k| {
        if k % 8 == 0 {
            slice(k)
        } else {
            _mm256_xor_si256(slice(k), slice(k - 1))
        }
    })
}

/// `T[x + 128]` for the 32 codes of `x`, from the slices of one or two byte tables sharing the
/// index computation.
#[target_feature(enable = "avx2")]
#[inline]
fn lookup<const TABLES: usize>(slices: &[[__m256i; 16]; TABLES], x: __m256i) -> [__m256i; TABLES] {
    let mut idx = _mm256_and_si256(x, _mm256_set1_epi8(0x7F));
    let mut lo = [_mm256_setzero_si256(); TABLES];
    let mut hi = [_mm256_setzero_si256(); TABLES];
    let sixteen = _mm256_set1_epi8(16);
    for i in 0..8 {
        for k in 0..TABLES {
            lo[k] = _mm256_xor_si256(lo[k], _mm256_shuffle_epi8(slices[k][i], idx));
            hi[k] = _mm256_xor_si256(hi[k], _mm256_shuffle_epi8(slices[k][8 + i], idx));
        }
        // u − 16i ≥ −112: no wrap.
        idx = _mm256_sub_epi8(idx, sixteen);
    }
    // Codes with bit 7 set (x < 0) take the lower half.
    core::array::from_fn(|k| _mm256_blendv_epi8(hi[k], lo[k], x))
}

/// # Safety
/// AVX2; `input` and `out` have one length.
#[target_feature(enable = "avx2")]
unsafe fn lut_s8_avx2(table: &[i8; LUT_S8_LEN], input: &[i8], out: &mut [i8]) {
    let bytes: [u8; LUT_S8_LEN] = core::array::from_fn(|k| table[k] as u8);
    let slices = [byte_slices(&bytes)];
    let n = out.len();
    let mut i = 0;
    while i + 32 <= n {
        // SAFETY: i + 32 ≤ n for both slices.
        unsafe {
            let x = _mm256_loadu_si256(input.as_ptr().add(i).cast());
            let [y] = lookup(&slices, x);
            _mm256_storeu_si256(out.as_mut_ptr().add(i).cast(), y);
        }
        i += 32;
    }
    for (o, &x) in out[i..].iter_mut().zip(&input[i..]) {
        *o = table[(x as u8 ^ 0x80) as usize];
    }
}

/// # Safety
/// AVX2; `input` and `out` have one length.
#[target_feature(enable = "avx2")]
unsafe fn lut_s8_to_s16_avx2(table: &[i16; LUT_S8_LEN], input: &[i8], out: &mut [i16]) {
    let low: [u8; LUT_S8_LEN] = core::array::from_fn(|k| table[k] as u16 as u8);
    let high: [u8; LUT_S8_LEN] = core::array::from_fn(|k| (table[k] as u16 >> 8) as u8);
    let slices = [byte_slices(&low), byte_slices(&high)];
    let n = out.len();
    let mut i = 0;
    while i + 32 <= n {
        // SAFETY: i + 32 ≤ n for both slices (32 codes in, 32 i16 out).
        unsafe {
            let x = _mm256_loadu_si256(input.as_ptr().add(i).cast());
            let [l, h] = lookup(&slices, x);
            // unpack per 128-bit half: elements [0..8 | 16..24] and [8..16 | 24..32].
            let (a, b) = (_mm256_unpacklo_epi8(l, h), _mm256_unpackhi_epi8(l, h));
            let dst = out.as_mut_ptr().add(i);
            _mm256_storeu_si256(dst.cast(), _mm256_permute2x128_si256::<0x20>(a, b));
            _mm256_storeu_si256(dst.add(16).cast(), _mm256_permute2x128_si256::<0x31>(a, b));
        }
        i += 32;
    }
    for (o, &x) in out[i..].iter_mut().zip(&input[i..]) {
        *o = table[(x as u8 ^ 0x80) as usize];
    }
}

// ---------------------------------------------------------------------------------------------
// Q15 and int16 kernels

/// # Safety
/// AVX2; the three slices have one length.
#[target_feature(enable = "avx2")]
unsafe fn mul_q15_avx2(a: &[i16], b: &[i16], out: &mut [i16]) {
    let min = _mm256_set1_epi16(i16::MIN);
    let n = out.len();
    let mut i = 0;
    while i + 16 <= n {
        // SAFETY: i + 16 ≤ n for the three slices.
        unsafe {
            let x = _mm256_loadu_si256(a.as_ptr().add(i).cast());
            let y = _mm256_loadu_si256(b.as_ptr().add(i).cast());
            let r = _mm256_mulhrs_epi16(x, y);
            // −32768 only from (−32768)² (module documentation): 0x8000 ^ 0xFFFF = 32767.
            let r = _mm256_xor_si256(r, _mm256_cmpeq_epi16(r, min));
            _mm256_storeu_si256(out.as_mut_ptr().add(i).cast(), r);
        }
        i += 16;
    }
    for ((o, &x), &y) in out[i..].iter_mut().zip(&a[i..]).zip(&b[i..]) {
        *o = mul_q15_one(x, y);
    }
}

/// # Safety
/// AVX2; the four slices have one length.
#[target_feature(enable = "avx2")]
unsafe fn gru_update_q15_avx2(h: &[i16], z: &[i16], q: &[i16], out: &mut [i16]) {
    let half = _mm256_set1_epi32(1 << 14);
    let eight = |at: usize| {
        // SAFETY: the loop below passes at + 8 ≤ n for the three slices.
        let (hv, zv, qv) = unsafe {
            (
                load8_epi16_epi32(h.as_ptr().add(at)),
                load8_epi16_epi32(z.as_ptr().add(at)),
                load8_epi16_epi32(q.as_ptr().add(at)),
            )
        };
        // |z · (q − h)| + 2^14 < 2^31 (reference module documentation).
        let step = _mm256_mullo_epi32(zv, _mm256_sub_epi32(qv, hv));
        _mm256_add_epi32(hv, _mm256_srai_epi32::<15>(_mm256_add_epi32(step, half)))
    };
    let n = out.len();
    let mut i = 0;
    while i + 16 <= n {
        let r = pack_s16(eight(i), eight(i + 8));
        // SAFETY: i + 16 ≤ n.
        unsafe { _mm256_storeu_si256(out.as_mut_ptr().add(i).cast(), r) };
        i += 16;
    }
    for (((o, &hv), &zv), &qv) in out[i..].iter_mut().zip(&h[i..]).zip(&z[i..]).zip(&q[i..]) {
        *o = gru_update_q15_one(hv, zv, qv);
    }
}

/// `max(lo, min(hi, y))` on signed 64-bit lanes.
#[target_feature(enable = "avx2")]
#[inline]
fn clamp64(y: __m256i, lo: __m256i, hi: __m256i) -> __m256i {
    let y = _mm256_blendv_epi8(y, hi, _mm256_cmpgt_epi64(y, hi));
    _mm256_blendv_epi8(y, lo, _mm256_cmpgt_epi64(lo, y))
}

/// # Safety
/// AVX2; the three slices have one length; `p` passed its check.
#[target_feature(enable = "avx2")]
unsafe fn add_s16_avx2(p: &AddS16Params, a: &[i16], b: &[i16], out: &mut [i16]) {
    let (ta, tb) = (shift_of(p.multiplier_a), shift_of(p.multiplier_b));
    let sa = Scale::new(p.multiplier_a.mantissa, ta, 0);
    let sb = Scale::new(p.multiplier_b.mantissa, tb, 0);
    // The two biases 2^(62−t) in 64 bits (their sum is at most 2^62).
    let bias = _mm256_set1_epi64x(((1u64 << (62 - ta)) + (1u64 << (62 - tb))) as i64);
    let (lo, hi) = (_mm256_set1_epi64x(i16::MIN as i64), _mm256_set1_epi64x(i16::MAX as i64));
    let eight = |at: usize| {
        // SAFETY: the loop below passes at + 8 ≤ n for both inputs.
        let (x, y) = unsafe {
            (
                load8_epi16_epi32(a.as_ptr().add(at)),
                load8_epi16_epi32(b.as_ptr().add(at)),
            )
        };
        // scale_rounded(a) + scale_rounded(b) in 64 bits (each below 2^46), then sat16.
        let sum = |xl: __m256i, yl: __m256i| {
            clamp64(
                _mm256_sub_epi64(_mm256_add_epi64(sa.wide(xl), sb.wide(yl)), bias),
                lo,
                hi,
            )
        };
        let even = sum(x, y);
        let odd = sum(_mm256_shuffle_epi32::<0xF5>(x), _mm256_shuffle_epi32::<0xF5>(y));
        _mm256_blend_epi32::<0xAA>(even, _mm256_slli_epi64::<32>(odd))
    };
    let n = out.len();
    let mut i = 0;
    while i + 16 <= n {
        let r = pack_s16(eight(i), eight(i + 8));
        // SAFETY: i + 16 ≤ n.
        unsafe { _mm256_storeu_si256(out.as_mut_ptr().add(i).cast(), r) };
        i += 16;
    }
    for ((o, &x), &y) in out[i..].iter_mut().zip(&a[i..]).zip(&b[i..]) {
        *o = p.apply(x, y);
    }
}

// ---------------------------------------------------------------------------------------------
// The family's inner loops

// SAFETY (every method): the trait's contract (equal lengths, checked parameters); `self` proves
// AVX2 for the `#[target_feature]` loops called.
impl ElementwiseLoops for Avx2 {
    #[inline(always)]
    unsafe fn add_s8(self, p: &AddParams, a: &[i8], b: &[i8], out: &mut [i8]) {
        unsafe { add_s8_avx2(p, a, b, out) }
    }
    #[inline(always)]
    unsafe fn requantize_s8_s8(self, p: &RequantS8Params, input: &[i8], out: &mut [i8]) {
        unsafe { RequantS8Vec::new(p).run(input.as_ptr(), out.as_mut_ptr(), input.len()) }
    }
    #[inline(always)]
    unsafe fn requantize_s16_s8(self, p: &RequantS16S8Params, input: &[i16], out: &mut [i8]) {
        unsafe { requantize_s16_s8_avx2(p, input, out) }
    }
    #[inline(always)]
    unsafe fn lut_s8(self, table: &[i8; LUT_S8_LEN], input: &[i8], out: &mut [i8]) {
        unsafe { lut_s8_avx2(table, input, out) }
    }
    #[inline(always)]
    unsafe fn lut_s8_to_s16(self, table: &[i16; LUT_S8_LEN], input: &[i8], out: &mut [i16]) {
        unsafe { lut_s8_to_s16_avx2(table, input, out) }
    }
    #[inline(always)]
    unsafe fn mul_q15(self, a: &[i16], b: &[i16], out: &mut [i16]) {
        unsafe { mul_q15_avx2(a, b, out) }
    }
    #[inline(always)]
    unsafe fn add_s16(self, p: &AddS16Params, a: &[i16], b: &[i16], out: &mut [i16]) {
        unsafe { add_s16_avx2(p, a, b, out) }
    }
    #[inline(always)]
    unsafe fn gru_update_q15(self, h: &[i16], z: &[i16], q: &[i16], out: &mut [i16]) {
        unsafe { gru_update_q15_avx2(h, z, q, out) }
    }
}
