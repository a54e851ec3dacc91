//! Arm64 attention kernels (NEON; the dot-product path's `Q Kᵀ` and `A · V` are in
//! [`super::attention_dotprod`]), bit-identical to the
//! row-range reference kernels
//! [`window_attention_s8_rows`](crate::kernels::reference::attention::window_attention_s8_rows),
//! [`attention_matrix_s8_rows`](crate::kernels::reference::attention::attention_matrix_s8_rows) and
//! [`attention_apply_s8_rows`](crate::kernels::reference::attention::attention_apply_s8_rows), and
//! to their AVX2 twins ([`x86::attention`](crate::kernels::x86)): the same checks in the same order
//! (the shared `check_*` helpers), the same parts, the scratch the plan reserves on every target
//! (the `*_avx2_scratch_bytes` functions, carved the same way) and the same bytes.
//!
//! # One NEON micro-kernel: i16 × i16 → i32 by element (`smlal` / `smlal2`)
//!
//! Every product is `C[r][col] = Σ_k X[r][k] · Y[k][col]` with i16 operands (`Q Kᵀ`, `P V`,
//! `A V`). `Y` is packed once per call (or per window and head) as `[col block of 8][k][8]` i16,
//! zero in the column padding. A tile is up to [`MR`] = 6 rows × 8 columns: 12 accumulators
//! (`int32x4`), 6 registers holding 8 consecutive `k` of each `X` row and 1 `Y` register
//! (19 of 32 vector registers). Per `k`: one `Y` load, then per row `smlal` (columns 0–3) and
//! `smlal2` (columns 4–7) by the lane `k % 8` of the row's `X` register: 12 instructions for 48
//! MACs; with the `X` loads (6 per 8 `k`) 110 instructions per 384 MACs, 3.5 MACs per instruction.
//! Products of i16 widened to i32 are exact.
//!
//! # Why the sums are the reference's sums
//!
//! - `Q Kᵀ` (matrix and window logits): `X = q − z`, `Y = k − z`, in `[-255, 255]`; the
//!   reference's i32 dot product in another order, no partial sum overflowing
//!   (`len · 255² ≤ i32::MAX`, `len ≤ MAX_DOT_LEN` checked).
//! - `P V` and `A V`: `smlal` is signed, so `X` holds `p' = p − 32768` (`p ^ 0x8000` read as i16)
//!   and every accumulator starts at `K[col] = 32768 · Σ_m v'_m mod 2^32`: in wrapping i32 the
//!   final value is `≡ Σ_m p_m v'_m (mod 2^32)`, and that true sum lies in the i32 range (`A V`:
//!   the reference's row-sum check, made before any output; windows: a softmax row sums to at
//!   most `65535 + n/2`, so `|T| < 2^28`), so it is the true sum.
//!
//! # Exact vector epilogues
//!
//! - `scale_rounded`: `smull`/`smull2` (`acc · M` in i64, `|·| < 2^62`) and `srshl` by `−t`, the
//!   rounding arithmetic shift `(x + 2^(t−1)) >> t` computed without intermediate overflow: the
//!   reference's formula. Logits add the bias and the mask sign-extended in i64 (`saddw`) and
//!   saturate with `sqxtn` (`sat_i32`), or, where `t ≥ 32` and the bias and mask terms are
//!   small (`Scale::with_extra`), stay in i32: `sqdmulh` + `srshl` by `−(t − 31)` is
//!   `scale_rounded` there and the sum cannot overflow (`logits_max`). Outputs saturate to i32 (`sqxtn`), add the zero point with
//!   `sqadd` and clamp to `[lo, hi] ⊂ [-128, 127]`: a saturation only happens where the reference's
//!   i64 value lies outside `[lo, hi]` too, so both clamp to the same end.
//! - Softmax: the exact softmax of [`super::softmax`] (`softmax_neon`).
//!
//! # Scratch
//!
//! The regions of the packed layouts ([`crate::kernels::scratch`]), carved the same
//! way; each packed operand here needs at most the bytes of its AVX2 region. Nothing allocates.

use core::arch::aarch64::*;
use core::ops::Range;

use super::softmax::softmax_neon;
use super::Neon;
use crate::kernels::attention::{query_bias_and_mask, AttentionLoops, Query, WindowCtx, WindowScratch};
use crate::kernels::reference::attention::{
    sat_i32, AttentionApplyParams, AttentionMatrixParams, AttentionShape, WindowAttentionParams,
};
use crate::kernels::scratch::{ApplyLayout, MatrixLayout, MR};
use crate::quant::{scale_rounded, Multiplier};

/// Columns of one tile (two `int32x4` accumulators per row).
pub(super) const NR: usize = 8;

// ---------------------------------------------------------------------------------------------
// Packing and the i16 micro-kernel

// Packed layout of `Y[k][col]` (`kdim × cols`): `[col block of 8][k][8]` i16, `cols` padded to
// `cols8` (a multiple of 8) with zeros; entry `(k, col)` at `(col / 8) · 8 · kdim + 8k + col % 8`,
// `cols8 · kdim` entries (at most the `2 ⌈kdim/2⌉ · cols8` of the AVX2 region).

/// Packs `Y[k][col] = row(k)[col] − z` (each `row(k)` holds at least `cols` codes).
#[target_feature(enable = "neon")]
fn pack_rows8<'s>(dst: &mut [i16], kdim: usize, cols: usize, cols8: usize, z: i32, row: impl Fn(usize) -> &'s [i8]) {
    let vz = vdupq_n_s16(z as i16);
    for k in 0..kdim {
        let r = &row(k)[..cols];
        for b in 0..cols8 / NR {
            let out = &mut dst[b * NR * kdim + NR * k..][..NR];
            if NR * b + NR <= cols {
                // SAFETY: the slice index checks that 8 codes are there, and `out` holds 8 i16s.
                unsafe {
                    let x = vld1_s8(r[NR * b..NR * b + NR].as_ptr());
                    // codes − z in [-255, 255]: exact in i16.
                    vst1q_s16(out.as_mut_ptr(), vsubq_s16(vmovl_s8(x), vz));
                }
            } else {
                for (cc, o) in out.iter_mut().enumerate() {
                    *o = r.get(NR * b + cc).map_or(0, |&x| (x as i32 - z) as i16);
                }
            }
        }
    }
}

/// Packs `Y[k][col] = col(col)[k] − z` (each `col(col)` holds at least `kdim` codes). Blocks of 8
/// real columns go 8 `k` at a time through an 8 × 8 byte transpose (`trn1`/`trn2` at 8, 16 and
/// 32 bits), then `sxtl` and the subtraction (exact in i16: codes − z in [-255, 255]); the rest
/// (the last `kdim % 8` taps, a partial last block, the padding columns) one entry at a time.
#[target_feature(enable = "neon")]
fn pack_cols8<'s>(dst: &mut [i16], kdim: usize, cols: usize, cols8: usize, z: i32, col: impl Fn(usize) -> &'s [i8]) {
    let vz = vdupq_n_s16(z as i16);
    let k8 = kdim / 8 * 8;
    for b in 0..cols / NR {
        let block = &mut dst[b * NR * kdim..][..NR * kdim];
        let src: [&[i8]; NR] = core::array::from_fn(|jj| &col(NR * b + jj)[..kdim]);
        for k0 in (0..k8).step_by(8) {
            // SAFETY: each column holds kdim ≥ k0 + 8 codes (the slice index).
            let r: [int8x8_t; NR] = core::array::from_fn(|jj| unsafe { vld1_s8(src[jj][k0..k0 + 8].as_ptr()) });
            // r[jj][kk] → t[kk][jj]: pairs of bytes, then of halves, then of words.
            let t8 = [0, 2, 4, 6].map(|i| vtrn_s8(r[i], r[i + 1]));
            let h = |v: int8x8_t| vreinterpret_s16_s8(v);
            let t16 = [
                vtrn_s16(h(t8[0].0), h(t8[1].0)),
                vtrn_s16(h(t8[0].1), h(t8[1].1)),
                vtrn_s16(h(t8[2].0), h(t8[3].0)),
                vtrn_s16(h(t8[2].1), h(t8[3].1)),
            ];
            let w = |v: int16x4_t| vreinterpret_s32_s16(v);
            let t32 = [
                vtrn_s32(w(t16[0].0), w(t16[2].0)),
                vtrn_s32(w(t16[1].0), w(t16[3].0)),
                vtrn_s32(w(t16[0].1), w(t16[2].1)),
                vtrn_s32(w(t16[1].1), w(t16[3].1)),
            ];
            let rows = [
                t32[0].0, t32[1].0, t32[2].0, t32[3].0, t32[0].1, t32[1].1, t32[2].1, t32[3].1,
            ];
            for (kk, &v) in rows.iter().enumerate() {
                let o = &mut block[NR * (k0 + kk)..][..NR];
                // SAFETY: `o` holds 8 i16s.
                unsafe { vst1q_s16(o.as_mut_ptr(), vsubq_s16(vmovl_s8(vreinterpret_s8_s32(v)), vz)) };
            }
        }
        for k in k8..kdim {
            for (jj, s) in src.iter().enumerate() {
                block[NR * k + jj] = (s[k] as i32 - z) as i16;
            }
        }
    }
    for j in cols / NR * NR..cols8 {
        let block = &mut dst[(j / NR) * NR * kdim..][..NR * kdim];
        let lines = block[j % NR..].iter_mut().step_by(NR);
        if j < cols {
            for (o, &x) in lines.zip(&col(j)[..kdim]) {
                *o = (x as i32 - z) as i16;
            }
        } else {
            lines.for_each(|o| *o = 0);
        }
    }
}

/// One tile: `acc[r] = init + Σ_{k < kdim} x_r[k] · y[k][0..8]` for `r < R` (two `int32x4` each).
///
/// # Safety
///
/// NEON is available; `x + r · x_stride + k` (i16) is readable for `r < R`, `k < kdim`, and
/// `y + 8k + 7` for `k < kdim`.
#[target_feature(enable = "neon")]
#[inline]
unsafe fn tile<const R: usize>(
    x: *const i16,
    x_stride: usize,
    y: *const i16,
    kdim: usize,
    init: [int32x4_t; 2],
) -> [[int32x4_t; 2]; R] {
    let mut acc = [init; R];
    let mut yp = y;
    let mut k = 0;
    while k + 8 <= kdim {
        let mut xs = [vdupq_n_s16(0); R];
        for (r, xr) in xs.iter_mut().enumerate() {
            // SAFETY: x_r[k .. k + 8] is readable by the contract (k + 8 ≤ kdim).
            *xr = unsafe { vld1q_s16(x.add(r * x_stride + k)) };
        }
        macro_rules! step {
            ($l:literal) => {{
                // SAFETY: y[k + $l][0..8] is readable by the contract.
                let yv = unsafe { vld1q_s16(yp.add(8 * $l)) };
                let yl = vget_low_s16(yv);
                for (a, &xr) in acc.iter_mut().zip(&xs) {
                    a[0] = vmlal_laneq_s16::<$l>(a[0], yl, xr);
                    a[1] = vmlal_high_laneq_s16::<$l>(a[1], yv, xr);
                }
            }};
        }
        step!(0);
        step!(1);
        step!(2);
        step!(3);
        step!(4);
        step!(5);
        step!(6);
        step!(7);
        yp = yp.wrapping_add(64);
        k += 8;
    }
    while k < kdim {
        // SAFETY: y[k][0..8] and x_r[k] are readable by the contract (k < kdim).
        let yv = unsafe { vld1q_s16(yp) };
        for (r, a) in acc.iter_mut().enumerate() {
            // SAFETY: as above.
            let xv = unsafe { *x.add(r * x_stride + k) };
            a[0] = vmlal_n_s16(a[0], vget_low_s16(yv), xv);
            a[1] = vmlal_high_n_s16(a[1], yv, xv);
        }
        yp = yp.wrapping_add(8);
        k += 1;
    }
    acc
}

/// A tile of `1 ≤ rows ≤ MR` rows (other counts compute nothing; no caller passes them), row `r`
/// stored to `out[r · out_stride..][..8]`.
///
/// # Safety
///
/// As [`tile`] with `R = rows`.
#[target_feature(enable = "neon")]
#[allow(clippy::too_many_arguments)]
unsafe fn tile_dyn(
    rows: usize,
    x: *const i16,
    x_stride: usize,
    y: *const i16,
    kdim: usize,
    init: [int32x4_t; 2],
    out: &mut [i32],
    out_stride: usize,
) {
    macro_rules! run {
        ($r:literal) => {{
            // SAFETY: the caller's contract with R = rows.
            let acc = unsafe { tile::<$r>(x, x_stride, y, kdim, init) };
            for (r, a) in acc.iter().enumerate() {
                let o = &mut out[r * out_stride..][..NR];
                // SAFETY: `o` holds 8 i32s.
                unsafe {
                    vst1q_s32(o.as_mut_ptr(), a[0]);
                    vst1q_s32(o.as_mut_ptr().add(4), a[1]);
                }
            }
        }};
    }
    match rows {
        1 => run!(1),
        2 => run!(2),
        3 => run!(3),
        4 => run!(4),
        5 => run!(5),
        6 => run!(6),
        _ => {}
    }
}

// ---------------------------------------------------------------------------------------------
// Exact vector epilogues

/// `scale_rounded(·, m)` on i32 lanes: the mantissa and the rounding shift `−t`.
#[derive(Clone, Copy)]
pub(crate) struct Scale {
    m: Multiplier,
    mantissa: int32x4_t,
    neg_t: int64x2_t,
    /// `−(t − 31)` for the i32 form of the logits (meaningful when `logits_i32`).
    neg_t31: int32x4_t,
    /// Whether [`logits_max`] may take the i32 form: `t ≥ 32`, and every bias and mask term the
    /// logits add is below `2^30 − 1` in magnitude together (see there).
    logits_i32: bool,
}

impl Scale {
    #[target_feature(enable = "neon")]
    pub(super) fn new(m: Multiplier) -> Self {
        // The reference's t (in [1, 62] for a valid multiplier, checked).
        let t = (31 - m.shift).clamp(1, 62);
        Self {
            m,
            mantissa: vdupq_n_s32(m.mantissa),
            neg_t: vdupq_n_s64(-(t as i64)),
            neg_t31: vdupq_n_s32(31 - t),
            logits_i32: t >= 32,
        }
    }

    /// This scale for logits that add terms of magnitude at most `extra` in total (a bias table
    /// entry and a mask logit): the i32 form stays allowed only while `extra < 2^30 − 1`.
    pub(super) fn with_extra(mut self, extra: u64) -> Self {
        self.logits_i32 &= extra < (1 << 30) - 1;
        self
    }

    /// `scale_rounded` of 4 i32 lanes, as two i64 pairs (lanes 0–1, 2–3).
    #[target_feature(enable = "neon")]
    #[inline]
    fn apply(&self, x: int32x4_t) -> (int64x2_t, int64x2_t) {
        // |x · M| < 2^62; srshl by −t is (x·M + 2^(t−1)) >> t without intermediate overflow.
        let lo = vmull_s32(vget_low_s32(x), vget_low_s32(self.mantissa));
        let hi = vmull_high_s32(x, self.mantissa);
        (vrshlq_s64(lo, self.neg_t), vrshlq_s64(hi, self.neg_t))
    }
}

/// The output epilogue: `requantize(·, m, z_out, lo, hi)`.
#[derive(Clone, Copy)]
pub(crate) struct Requant {
    scale: Scale,
    z_out: int32x4_t,
    lo: int32x4_t,
    hi: int32x4_t,
}

impl Requant {
    #[target_feature(enable = "neon")]
    pub(super) fn new(m: Multiplier, z_out: i32, lo: i32, hi: i32) -> Self {
        Self {
            scale: Scale::new(m),
            z_out: vdupq_n_s32(z_out),
            lo: vdupq_n_s32(lo),
            hi: vdupq_n_s32(hi),
        }
    }

    /// 4 codes (i32 lanes in `[lo, hi]`).
    #[target_feature(enable = "neon")]
    #[inline]
    fn codes4(&self, acc: int32x4_t) -> int32x4_t {
        let (a, b) = self.scale.apply(acc);
        // Saturated to i32, + z (saturating), clamped: the same end of [lo, hi] ⊂ [-128, 127]
        // as the exact i64 value whenever a saturation happens.
        let y = vqaddq_s32(vqmovn_high_s64(vqmovn_s64(a), b), self.z_out);
        vminq_s32(vmaxq_s32(y, self.lo), self.hi)
    }

    /// Requantizes `acc[..out.len()]` (`out.len() ≤ 8 = acc.len()`) into `out`.
    #[target_feature(enable = "neon")]
    pub(super) fn store(&self, acc: &[i32], out: &mut [i8]) {
        let acc = &acc[..NR];
        // SAFETY: `acc` holds 8 i32s.
        let (a, b) = unsafe { (vld1q_s32(acc.as_ptr()), vld1q_s32(acc.as_ptr().add(4))) };
        let w = vcombine_s16(vmovn_s32(self.codes4(a)), vmovn_s32(self.codes4(b)));
        let codes = vmovn_s16(w);
        if out.len() == NR {
            // SAFETY: `out` holds 8 bytes.
            unsafe { vst1_s8(out.as_mut_ptr(), codes) };
        } else {
            let mut tmp = [0i8; NR];
            // SAFETY: `tmp` holds 8 bytes.
            unsafe { vst1_s8(tmp.as_mut_ptr(), codes) };
            let len = out.len().min(NR);
            out[..len].copy_from_slice(&tmp[..len]);
        }
    }
}

/// `row[at..at + 4] = f(row[at..at + 4], extras[..][at..at + 4])` for every whole chunk of 4 in
/// `row`; returns the lane-wise maximum of the results. `N` (0 to 2 extra rows) is a constant, so
/// the loop has no per-chunk branch and, with every length checked once here, no bounds check.
#[target_feature(enable = "neon")]
#[inline]
fn map_chunks_max<const N: usize>(
    row: &mut [i32],
    extras: [&[i32]; N],
    f: impl Fn(int32x4_t, [int32x4_t; N]) -> int32x4_t,
) -> int32x4_t {
    let full = row.len() / 4 * 4;
    let extras = extras.map(|e| &e[..full]);
    let mut vmax = vdupq_n_s32(i32::MIN);
    for at in (0..full).step_by(4) {
        // SAFETY: `at + 4 ≤ full`, and `row` and every extra hold `full` entries.
        unsafe {
            let v = f(
                vld1q_s32(row.as_ptr().add(at)),
                extras.map(|e| vld1q_s32(e.as_ptr().add(at))),
            );
            vmax = vmaxq_s32(vmax, v);
            vst1q_s32(row.as_mut_ptr().add(at), v);
        }
    }
    vmax
}

/// In place, for every `j < len`: `row[j] = sat_i32(scale_rounded(row[j], m) + bias[j] + mask[j])`
/// with the sum in i64 (the reference's logit), `bias` and `mask` added only when given (at least
/// `len` entries); returns the maximum of the `len` logits (`len ≥ 1`).
#[target_feature(enable = "neon")]
#[inline]
pub(super) fn logits_max(
    row: &mut [i32],
    len: usize,
    scale: &Scale,
    bias: Option<&[i32]>,
    mask: Option<&[i32]>,
) -> i32 {
    let row = &mut row[..len];
    let full = len / 4 * 4;
    let (mantissa, neg_t31) = (scale.mantissa, scale.neg_t31);
    // `t ≥ 32`: `sqdmulh` (⌊x · M / 2^31⌋, never saturating: M ≥ 0) and the rounding shift
    // `srshl` by −(t − 31) are `scale_rounded` exactly (nested floors compose, the epilogue
    // proof of `conv2d`), and |y| ≤ 2^62 / 2^32 + 1 = 2^30 + 1; with the bias and mask terms
    // below 2^30 − 1 together (`Scale::with_extra`) the i32 sum is the exact one, which is
    // then its own saturation.
    let in_i32 = |x: int32x4_t, extras: &[int32x4_t]| {
        let v = vrshlq_s32(vqdmulhq_s32(x, mantissa), neg_t31);
        extras.iter().fold(v, |v, &e| vaddq_s32(v, e))
    };
    // The i64 form: `smull` and the rounding shift, the terms added in i64, `sqxtn`.
    let in_i64 = |x: int32x4_t, extras: &[int32x4_t]| {
        let (lo, hi) = scale.apply(x);
        let (lo, hi) = extras.iter().fold((lo, hi), |(lo, hi), &e| {
            (vaddw_s32(lo, vget_low_s32(e)), vaddw_high_s32(hi, e))
        });
        vqmovn_high_s64(vqmovn_s64(lo), hi)
    };
    let body = &mut row[..full];
    macro_rules! pass {
        ($extras:expr) => {
            if scale.logits_i32 {
                map_chunks_max(body, $extras, |x, e| in_i32(x, &e))
            } else {
                map_chunks_max(body, $extras, |x, e| in_i64(x, &e))
            }
        };
    }
    let vmax = match (bias, mask) {
        (Some(b), Some(m)) => pass!([b, m]),
        (Some(e), None) | (None, Some(e)) => pass!([e]),
        (None, None) => pass!([]),
    };
    let mut m = vmaxvq_s32(vmax);
    for (j, l) in row.iter_mut().enumerate().skip(full) {
        let mut y = scale_rounded(*l, scale.m);
        for extra in [bias, mask].into_iter().flatten() {
            y += extra[j] as i64;
        }
        *l = sat_i32(y);
        m = m.max(*l);
    }
    m
}

// ---------------------------------------------------------------------------------------------
// CTA attention application

/// # Safety
///
/// NEON is available; the arguments passed `check_attention_apply`; `vpack` holds `c8 · n` i16s
/// packed by [`pack_rows8`], `corr` `c8` i32s, `xrows` `x_stride · MR` i16s with `x_stride ≥ n`.
#[target_feature(enable = "neon")]
#[allow(clippy::too_many_arguments)]
unsafe fn apply_neon(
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
    let (x_stride, c8) = (2 * lay.kp, lay.c8);
    let c = shape.channels;
    let rq = Requant::new(
        params.output_multiplier,
        params.output_zero_point,
        params.range.lo,
        params.range.hi,
    );
    let vpack = &vpack[..c8 * n];
    let mut tmp = [0i32; NR * MR];
    let flip = vdupq_n_u16(0x8000);
    let mut r0 = rows.start;
    while r0 < rows.end {
        let mr = MR.min(rows.end - r0);
        // X rows: p ^ 0x8000 = p − 32768 as i16.
        for r in 0..mr {
            let src = &a[(r0 + r) * n..][..n];
            let dst = &mut xrows[r * x_stride..][..n];
            let full = n / 8 * 8;
            for at in (0..full).step_by(8) {
                // SAFETY: both slices hold 8 entries at `at` (checked by the slice index).
                unsafe {
                    let p = vld1q_u16(src[at..at + 8].as_ptr());
                    vst1q_u16(dst[at..at + 8].as_mut_ptr().cast(), veorq_u16(p, flip));
                }
            }
            for (d, &p) in dst[full..].iter_mut().zip(&src[full..]) {
                *d = (p ^ 0x8000) as i16;
            }
        }
        for b in 0..c8 / NR {
            let init = &corr[NR * b..NR * b + NR];
            // SAFETY: `init` holds 8 i32s.
            let init = unsafe { [vld1q_s32(init.as_ptr()), vld1q_s32(init.as_ptr().add(4))] };
            let y = &vpack[b * NR * n..][..NR * n];
            // SAFETY: rows r < mr ≤ MR of `xrows` have n readable entries at r · x_stride; `y`
            // holds the n × 8 block.
            unsafe { tile_dyn(mr, xrows.as_ptr(), x_stride, y.as_ptr(), n, init, &mut tmp, NR) };
            let cw = NR.min(c - NR * b);
            for (r, t) in tmp.chunks_exact(NR).enumerate().take(mr) {
                let at = (r0 - rows.start + r) * c + NR * b;
                rq.store(t, &mut out_rows[at..at + cw]);
            }
        }
        r0 += mr;
    }
}

// ---------------------------------------------------------------------------------------------
// CTA attention matrix

/// # Safety
///
/// NEON is available; the arguments passed `check_attention_matrix`; `kpack` holds `n8 · d` i16s
/// packed by [`pack_cols8`], `xrows` `x_stride · MR` i16s with `x_stride ≥ d`, `logits` `n8 · MR`.
#[target_feature(enable = "neon")]
#[allow(clippy::too_many_arguments)]
unsafe fn matrix_neon(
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
    let (x_stride, n8) = (2 * lay.dp, lay.n8);
    let d = shape.channels;
    let zq = params.q_zero_point;
    let scale = Scale::new(params.logit_multiplier);
    let kpack = &kpack[..n8 * d];
    let zero = [vdupq_n_s32(0); 2];
    let mut r0 = rows.start;
    while r0 < rows.end {
        let mr = MR.min(rows.end - r0);
        for r in 0..mr {
            let src = &q[(r0 + r) * d..][..d];
            for (x, &s) in xrows[r * x_stride..][..d].iter_mut().zip(src) {
                *x = (s as i32 - zq) as i16;
            }
        }
        for b in 0..n8 / NR {
            let y = &kpack[b * NR * d..][..NR * d];
            // SAFETY: rows r < mr of `xrows` have d entries at r · x_stride; `y` holds the d × 8
            // block.
            unsafe {
                tile_dyn(
                    mr,
                    xrows.as_ptr(),
                    x_stride,
                    y.as_ptr(),
                    d,
                    zero,
                    &mut logits[NR * b..],
                    n8,
                )
            };
        }
        let at = (r0 - rows.start) * n;
        matrix_softmax_rows(logits, n8, n, &scale, &mut a_rows[at..at + mr * n]);
        r0 += mr;
    }
}

/// The CTA matrix's epilogue for one tile: logit row `r` of `logits` (stride `n8`, `n` logits)
/// scaled ([`logits_max`]) and its softmax written to `a_tile[r · n..][..n]`, for the
/// `a_tile.len() / n` rows of the tile (the NEON and the dot-product `Q Kᵀ` share it).
#[target_feature(enable = "neon")]
#[inline]
pub(super) fn matrix_softmax_rows(logits: &mut [i32], n8: usize, n: usize, scale: &Scale, a_tile: &mut [u16]) {
    for (r, a) in a_tile.chunks_exact_mut(n).enumerate() {
        let row = &mut logits[r * n8..][..n8];
        let m = logits_max(row, n, scale, None, None);
        softmax_neon(row, n, m, a, 0);
    }
}

// ---------------------------------------------------------------------------------------------
// Window attention

/// One tile of `queries.len() ≤ MR` query tokens of the current window and head `h`: logits,
/// softmax, `P · V`, requantization, written to the queries' pixels in `out_rows`.
///
/// # Safety
///
/// NEON is available; `s` holds the packed operands of this window and head and has the sizes
/// of `ctx.lay`.
#[target_feature(enable = "neon")]
pub(super) unsafe fn window_tile(
    ctx: &WindowCtx<'_, (Scale, Requant)>,
    s: &mut WindowScratch<'_>,
    h: usize,
    queries: &[Query],
    masked: bool,
    out_rows: &mut [i8],
) {
    let (e, hd, w) = (ctx.e, ctx.hd, ctx.w);
    let lay = ctx.lay;
    let (n8, hp) = (lay.n8, lay.hp);
    let mr = queries.len();
    // X rows: q_i − z.
    for (r, q) in queries.iter().enumerate() {
        let qi = &ctx.qk[s.pix[q.iy * w + q.ix] * 2 * e + h * hd..][..hd];
        for (x, &c) in s.xrows[r * 2 * hp..][..hd].iter_mut().zip(qi) {
            *x = (c as i32 - ctx.zq) as i16;
        }
    }
    // Logits: mr × n8 key columns.
    let zero = [vdupq_n_s32(0); 2];
    for b in 0..n8 / NR {
        let y = &s.kpack[b * NR * hd..][..NR * hd];
        // SAFETY: rows r < mr of `xrows` have hd entries at r · 2hp; `y` holds the hd × 8 block.
        unsafe {
            tile_dyn(
                mr,
                s.xrows.as_ptr(),
                2 * hp,
                y.as_ptr(),
                hd,
                zero,
                &mut s.logits[NR * b..],
                n8,
            )
        };
    }
    // SAFETY: the caller's contract; the logits of the tile are in `s.logits`.
    unsafe { window_tile_from_logits(ctx, s, h, queries, masked, out_rows) };
}

/// The rest of a window tile once its `queries.len() × n8` raw logits are in `s.logits` (the
/// NEON and the dot-product tiles compute those differently): bias (and mask), scale and
/// saturation, softmax, `P · V` from the column constants, requantization into `out_rows`.
///
/// # Safety
///
/// As [`window_tile`].
#[target_feature(enable = "neon")]
#[inline]
pub(super) unsafe fn window_tile_from_logits(
    ctx: &WindowCtx<'_, (Scale, Requant)>,
    s: &mut WindowScratch<'_>,
    h: usize,
    queries: &[Query],
    masked: bool,
    out_rows: &mut [i8],
) {
    let hd = ctx.hd;
    let lay = ctx.lay;
    let (n, n8, np, hd8) = (lay.n, lay.n8, lay.np, lay.hd8);
    let mr = queries.len();
    let mut tmp = [0i32; NR * MR];
    // Per query: bias (+ mask), scale, saturate, softmax into P' = p ^ 0x8000.
    for (r, q) in queries.iter().enumerate() {
        query_bias_and_mask(ctx, s, h, q, masked);
        let row = &mut s.logits[r * n8..][..n8];
        let mask = if masked { Some(&*s.mask_row) } else { None };
        let m = logits_max(row, n, &ctx.consts.0, Some(&*s.bias_row), mask);
        // The bits of p ^ 0x8000, read by the tile as the i16 p − 32768.
        softmax_neon(row, n, m, &mut s.prows[r * 2 * np..][..n], 0x8000);
    }
    // P · V: mr × hd8 channel columns, starting from the column constants.
    for b in 0..hd8 / NR {
        let init = &s.corr[NR * b..NR * b + NR];
        // SAFETY: `init` holds 8 i32s.
        let init = unsafe { [vld1q_s32(init.as_ptr()), vld1q_s32(init.as_ptr().add(4))] };
        let y = &s.vpack[b * NR * n..][..NR * n];
        // SAFETY: rows r < mr of `prows` have n entries at r · 2np; `y` holds the n × 8 block.
        unsafe {
            tile_dyn(
                mr,
                s.prows.as_ptr().cast::<i16>(),
                2 * np,
                y.as_ptr(),
                n,
                init,
                &mut tmp,
                NR,
            )
        };
        let cw = NR.min(hd - NR * b);
        for (t, q) in tmp.chunks_exact(NR).zip(queries) {
            let at = q.out + h * hd + NR * b;
            ctx.consts.1.store(t, &mut out_rows[at..at + cw]);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The family's inner loops

/// Runs `f` with NEON enabled (`f` is inlined into this function).
///
/// # Safety
/// NEON is available.
#[target_feature(enable = "neon")]
unsafe fn neon_scope<R>(f: impl FnOnce() -> R) -> R {
    f()
}

// SAFETY (every method): the trait's contract; `self` proves NEON for the `#[target_feature]`
// functions called.
impl AttentionLoops for Neon {
    type WindowConsts = (Scale, Requant);

    #[inline(always)]
    unsafe fn enabled<R>(self, f: impl FnOnce() -> R) -> R {
        unsafe { neon_scope(f) }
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
        unsafe { pack_rows8(dst, kdim, cols, cols8, z, row) }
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
        pack_cols8(dst, kdim, cols, cols8, z, col)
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
        unsafe { apply_neon(shape, params, a, n, rows, out_rows, vpack, corr, xrows, lay) }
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
        unsafe { matrix_neon(shape, params, q, n, rows, a_rows, kpack, xrows, logits, lay) }
    }

    #[inline(always)]
    unsafe fn window_consts(self, params: &WindowAttentionParams<'_>) -> (Scale, Requant) {
        let rq = Requant::new(
            params.output_multiplier,
            params.output_zero_point,
            params.range.lo,
            params.range.hi,
        );
        // The largest bias entry and the mask logit bound what the logits add (the i32 form).
        let extra = params.bias.iter().map(|b| b.unsigned_abs() as u64).max().unwrap_or(0)
            + params.mask_logit.unsigned_abs() as u64;
        (Scale::new(params.logit_multiplier).with_extra(extra), rq)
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
        unsafe { window_tile(ctx, s, h, queries, masked, out_rows) }
    }
}
