//! NEON elementwise kernels, bit-identical to the reference part variants
//! [`add_s8_part`](crate::kernels::reference::add::add_s8_part),
//! [`requantize_s8_s8_part`](crate::kernels::reference::movement::requantize_s8_s8_part),
//! [`requantize_s16_s8_part`](crate::kernels::reference::movement::requantize_s16_s8_part),
//! [`lut_s8_part`](crate::kernels::reference::lut::lut_s8_part),
//! [`lut_s8_to_s16_part`](crate::kernels::reference::gru::lut_s8_to_s16_part),
//! [`mul_q15_part`](crate::kernels::reference::gru::mul_q15_part),
//! [`add_s16_part`](crate::kernels::reference::gru::add_s16_part) and
//! [`gru_update_q15_part`](crate::kernels::reference::gru::gru_update_q15_part): the same
//! arguments (plus the [`Neon`] token), the same checks in the same order (through the reference's
//! shared `check_*` helpers), no scratch (the reference's `scratch_bytes`, 0) and the same bytes.
//! Parts are element ranges of the output. Nothing allocates: the only buffers are small stack
//! arrays (the zero-padded copies of a part shorter than one vector block, the byte planes of the
//! int16 table).
//!
//! Blocks: every kernel handles a fixed block of `W` elements (16, 32 or 64) with whole-register
//! loads and stores; a part of `n ≥ W` elements runs the blocks at `0, W, 2W, …` and, when `W`
//! does not divide `n`, once more on the last `W` elements (recomputing up to `W − 1` of them:
//! the kernels are elementwise and the output never aliases an input); a part shorter than `W`
//! runs one block on zero-padded stack copies.
//!
//! # Exact `scale_rounded` in 32-bit lanes
//!
//! `scale_rounded(x, m) = (x·M + 2^(t−1)) >> t`, `t = 31 − shift`, is computed with the Q31
//! multiplies, whose rounding is the reference's (ties toward +inf, from the floor shifts):
//! - `shift = 0` (`t = 31`): `sqrdmulh(x, M) = (2xM + 2^31) >> 32 = (xM + 2^30) >> 31`.
//! - `shift > 0`: `sqrdmulh(x << shift, M) = (xM·2^shift + 2^30) >> 31`, the same rational number
//!   with numerator and denominator times `2^shift`. The shift is the saturating `sqshl`: if it
//!   saturates, `|x·2^shift| ≥ 2^31`, so the true result has `|y| ≥ M ≥ 2^30`, and the computed
//!   one has the same sign and `|y| ≥ 2^30 − 1`: both clamp to the same int8 code. Where the exact
//!   value is needed (`add_s16`, the `add_s8` inputs), the shift provably does not saturate.
//! - `shift < 0` (`t ≥ 32`): `sqdmulh(x, M) = ⌊xM / 2^31⌋`, then the rounding shift `srshl` by
//!   `shift`: `⌊(⌊P / 2^31⌋ + 2^(t−32)) / 2^(t−31)⌋ = ⌊(P + 2^(t−1)) / 2^t⌋` (nested floors of
//!   power-of-two divisions, and `2^(t−1)` is a multiple of `2^31`).
//!
//! `sqrdmulh`/`sqdmulh` saturate only for `(−2^31)²`, never here (`M ≥ 0`). The zero multiplier
//! (`M = 0`, `shift = 0`) gives 0 as in the reference. The kernels are monomorphized on the case
//! (`EXACT`, `LEFT`, `RIGHT`), so the loops have no branch.
//!
//! Requantization to int8, `clamp(y + z, lo, hi)`: `sqxtn` to int16 (saturating), `sqadd` of the
//! zero point in int16, `sqxtn` to int8, then a byte max/min with `[lo, hi]`. With
//! `z ∈ [−128, 127]` each saturation only happens where the exact value is outside `[−128, 127]`
//! on the same side, so the result is `clamp(y + z, −128, 127)`, then `[lo, hi] ⊆ [−128, 127]`.
//!
//! Per kernel:
//! - `add_s8`: `a' = scale_rounded((a − z_a)·2^L, m_a) = scale_rounded(a − z_a, M_a·2^(shift_a + L −
//!   31))` (`2^L` divides the rounding term, `t_a ≥ 31 > L`), on the widened `a − z_a` (`ssubl`):
//!   `|a − z_a| ≤ 255` and `shift_a + L ≤ 22`, so the `sqshl` never saturates and `a'` is exact;
//!   `a' + b'` fits i32 (reference module documentation) and is requantized as above.
//! - `requantize_s8_s8`: `x − z_in` with `ssubl`, widened, rescaled, requantized.
//! - `requantize_s16_s8`: the int16 input widened, rescaled, requantized.
//! - `add_s16`: when both shifts are at most 14, each `scale_rounded` is exact in i32 (`|x·2^shift|
//!   ≤ 2^29`: no saturation; `|y| ≤ 2^29`), their sum fits, and `sqxtn` is `sat16`. Otherwise
//!   in 64-bit lanes: `smull` by `M`, the rounding shift `srshl` by `−t` (exact:
//!   `(P + 2^(t−1)) >> t`, computed without overflow), the i64 sum, and `sqxtn` twice (i64 → i32 →
//!   i16, saturating: `sat16`).
//!
//! # Q15 and lookups
//!
//! - `mul_q15`: `sqrdmulh` on int16 lanes is `sat16((2ab + 2^15) >> 16) = sat16((ab + 2^14) >> 15)`,
//!   the reference exactly (it saturates `(−32768)²` to 32767 as the reference does).
//! - `gru_update_q15`: `z·q − z·h` with `smull` and `smlsl` (in assembly) in i32 lanes (modular, and the exact
//!   value `z·(q − h)` fits i32: reference module documentation), then `srsra` by 15 onto the
//!   widened `h` (`h + ((acc + 2^14) >> 15)`, the rounding add without overflow), and `sqxtn` is
//!   `sat16`.
//! - `lut_s8`: `u = x + 128` (as a byte) indexes 4 slices of 64 entries with `tbl`/`tbx` on
//!   4-register tables: slice `k` is looked up at `u − 64k` (`x ^ 0x80`, `x + 64`, `x`, `x − 64` as
//!   bytes), which is inside `0..64` for exactly one `k`; `tbl` gives 0 and `tbx` keeps the byte
//!   for the other indices, so the chain yields `table[u]`.
//! - `lut_s8_to_s16`: the table split into its two byte planes (`ld2`), each looked up as above,
//!   and the two result planes stored interleaved (`st2`): each output gets the two bytes of its
//!   table entry in memory order. The 32 table registers do not fit with the data, so a block of
//!   64 codes (in inline assembly, with fixed registers) loads the tables slice by slice (8
//!   registers: slice `k` of both planes) and runs that slice's step for both planes.

use core::arch::aarch64::*;

use super::Neon;
use crate::kernels::elementwise::ElementwiseLoops;
use crate::kernels::reference::add::AddParams;
use crate::kernels::reference::gru::AddS16Params;
use crate::kernels::reference::lut::LUT_S8_LEN;
use crate::kernels::reference::movement::{RequantS16S8Params, RequantS8Params};
use crate::quant::Multiplier;

// ---------------------------------------------------------------------------------------------
// Block driver

/// Runs `block` over the `n = out.len()` elements of `ins` and `out` in blocks of `W` (module
/// documentation): every call gets the `K` input pointers and the output pointer of one block.
///
/// # Safety
/// Every input holds at least `n` elements; `block(p, q)` must be sound whenever each `p[k]` is
/// readable and `q` writable for `W` elements (and may write all `W` outputs).
#[inline(always)]
unsafe fn run<T: Copy + Default, U: Copy + Default, const K: usize, const W: usize>(
    ins: [&[T]; K],
    out: &mut [U],
    mut block: impl FnMut([*const T; K], *mut U),
) {
    let n = out.len();
    if n >= W {
        let at = |i: usize| -> [*const T; K] {
            // SAFETY: i + W ≤ n ≤ every input's length (the callers below).
            core::array::from_fn(|k| unsafe { ins[k].as_ptr().add(i) })
        };
        let dst = out.as_mut_ptr();
        let mut i = 0;
        while i + W <= n {
            // SAFETY: i + W ≤ n: W elements of every input and of the output from i.
            block(at(i), unsafe { dst.add(i) });
            i += W;
        }
        if i < n {
            // SAFETY: n − W ≥ 0, and the last W elements are inside every slice.
            block(at(n - W), unsafe { dst.add(n - W) });
        }
    } else if n > 0 {
        let mut tin = [[T::default(); W]; K];
        for (t, s) in tin.iter_mut().zip(ins) {
            t[..n].copy_from_slice(&s[..n]);
        }
        let mut tout = [U::default(); W];
        block(core::array::from_fn(|k| tin[k].as_ptr()), tout.as_mut_ptr());
        out.copy_from_slice(&tout[..n]);
    }
}

// ---------------------------------------------------------------------------------------------
// Q31 rescale

/// `shift = 0`: `sqrdmulh`.
const EXACT: u8 = 0;
/// `shift > 0`: `sqshl`, then `sqrdmulh`.
const LEFT: u8 = 1;
/// `shift < 0`: `sqdmulh`, then `srshl` by `shift`.
const RIGHT: u8 = 2;

/// Calls `$e` with the const `$M` bound to the mode `$m` (one monomorphization per mode).
macro_rules! with_mode {
    ($m:expr, |$M:ident| $e:expr) => {
        match $m {
            EXACT => {
                const $M: u8 = EXACT;
                $e
            }
            LEFT => {
                const $M: u8 = LEFT;
                $e
            }
            _ => {
                const $M: u8 = RIGHT;
                $e
            }
        }
    };
}

/// `x ↦ scale_rounded(x, m)` on 4 i32 lanes (module documentation).
#[derive(Clone, Copy)]
struct Scale {
    mantissa: int32x4_t,
    shift: int32x4_t,
    /// [`EXACT`], [`LEFT`] or [`RIGHT`].
    mode: u8,
}

impl Scale {
    /// For a valid multiplier (`shift` is then used as is; the clamp mirrors `scale_rounded`'s).
    #[target_feature(enable = "neon")]
    fn new(m: Multiplier) -> Self {
        let shift = 31 - (31 - m.shift).clamp(1, 62);
        let mode = match shift {
            0 => EXACT,
            s if s > 0 => LEFT,
            _ => RIGHT,
        };
        Self {
            mantissa: vdupq_n_s32(m.mantissa),
            shift: vdupq_n_s32(shift),
            mode,
        }
    }

    /// `scale_rounded(x, m)` (saturated as the module documentation says in `LEFT` mode). `MODE`
    /// must be `self.mode`.
    #[target_feature(enable = "neon")]
    #[inline]
    fn apply<const MODE: u8>(&self, x: int32x4_t) -> int32x4_t {
        match MODE {
            EXACT => vqrdmulhq_s32(x, self.mantissa),
            LEFT => vqrdmulhq_s32(vqshlq_s32(x, self.shift), self.mantissa),
            _ => vrshlq_s32(vqdmulhq_s32(x, self.mantissa), self.shift),
        }
    }
}

/// `clamp(v + z, −128, 127)` of 16 i32 lanes (element order), `z` the zero point in int16 lanes.
#[target_feature(enable = "neon")]
#[inline]
fn narrow_s8(v: [int32x4_t; 4], z: int16x8_t) -> int8x16_t {
    let lo = vqaddq_s16(vqmovn_high_s32(vqmovn_s32(v[0]), v[1]), z);
    let hi = vqaddq_s16(vqmovn_high_s32(vqmovn_s32(v[2]), v[3]), z);
    vqmovn_high_s16(vqmovn_s16(lo), hi)
}

/// The 4 i32 vectors of 16 i16 lanes, element order.
#[target_feature(enable = "neon")]
#[inline]
fn widen16(lo: int16x8_t, hi: int16x8_t) -> [int32x4_t; 4] {
    [
        vmovl_s16(vget_low_s16(lo)),
        vmovl_high_s16(lo),
        vmovl_s16(vget_low_s16(hi)),
        vmovl_high_s16(hi),
    ]
}

/// `x − z` of 16 codes as 4 i32 vectors (element order), `z` in every byte of `z8`.
#[target_feature(enable = "neon")]
#[inline]
fn widen_sub8(x: int8x16_t, z8: int8x16_t) -> [int32x4_t; 4] {
    widen16(vsubl_s8(vget_low_s8(x), vget_low_s8(z8)), vsubl_high_s8(x, z8))
}

// ---------------------------------------------------------------------------------------------
// add_s8

/// The per-call constants of the NEON add.
struct AddVec {
    a: Scale,
    b: Scale,
    out: Scale,
    za: int8x16_t,
    zb: int8x16_t,
    z: int16x8_t,
    lo: int8x16_t,
    hi: int8x16_t,
}

/// The input scale `m·2^L` of `add_s8` (module documentation), in `LEFT` or `RIGHT` mode only
/// (`EXACT` is `LEFT` with a zero shift).
#[target_feature(enable = "neon")]
fn input_scale(m: Multiplier, left_shift: i32) -> Scale {
    let mut s = Scale::new(Multiplier {
        mantissa: m.mantissa,
        shift: m.shift + left_shift,
    });
    if s.mode == EXACT {
        s.mode = LEFT;
    }
    s
}

/// # Safety
/// NEON; `a`, `b` and `out` have one length; `p` passed [`AddParams::check`].
#[target_feature(enable = "neon")]
unsafe fn add_s8_neon(p: &AddParams, a: &[i8], b: &[i8], out: &mut [i8]) {
    let v = AddVec {
        a: input_scale(p.input_multiplier, p.left_shift),
        b: input_scale(p.input_b_multiplier, p.left_shift),
        out: Scale::new(p.output_multiplier),
        za: vdupq_n_s8(p.input_zero_point as i8),
        zb: vdupq_n_s8(p.input_b_zero_point as i8),
        z: vdupq_n_s16(p.output_zero_point as i16),
        lo: vdupq_n_s8(p.range.lo as i8),
        hi: vdupq_n_s8(p.range.hi as i8),
    };
    // The input modes are LEFT or RIGHT (`input_scale`).
    let (ma, mb) = (v.a.mode == LEFT, v.b.mode == LEFT);
    // SAFETY: the caller's contract; the modes are the scales'.
    unsafe {
        with_mode!(v.out.mode, |O| match (ma, mb) {
            (true, true) => add_s8_loop::<LEFT, LEFT, O>(&v, a, b, out),
            (true, false) => add_s8_loop::<LEFT, RIGHT, O>(&v, a, b, out),
            (false, true) => add_s8_loop::<RIGHT, LEFT, O>(&v, a, b, out),
            (false, false) => add_s8_loop::<RIGHT, RIGHT, O>(&v, a, b, out),
        })
    }
}

/// # Safety
/// As [`add_s8_neon`], with `A`, `B`, `O` the modes of `v`'s scales.
#[target_feature(enable = "neon")]
unsafe fn add_s8_loop<const A: u8, const B: u8, const O: u8>(v: &AddVec, a: &[i8], b: &[i8], out: &mut [i8]) {
    // SAFETY: `run` passes 16 readable codes of each input and 16 writable outputs.
    let block = |[pa, pb]: [*const i8; 2], po: *mut i8| unsafe {
        let xa = widen_sub8(vld1q_s8(pa), v.za);
        let xb = widen_sub8(vld1q_s8(pb), v.zb);
        // a' + b' fits i32 (module documentation).
        let s: [int32x4_t; 4] = core::array::from_fn(|g| {
            v.out
                .apply::<O>(vaddq_s32(v.a.apply::<A>(xa[g]), v.b.apply::<B>(xb[g])))
        });
        vst1q_s8(po, vminq_s8(vmaxq_s8(narrow_s8(s, v.z), v.lo), v.hi));
    };
    // SAFETY: the three slices have one length.
    unsafe { run::<i8, i8, 2, 16>([a, b], out, block) };
}

// ---------------------------------------------------------------------------------------------
// Requantization to int8

/// `out[i] = p.apply(input[i])` for every `i` (also the requantization of the channel concat and
/// slice, `aarch64::movement`).
///
/// # Safety
/// NEON; `input` and `out` have one length; `p` passed its check.
#[target_feature(enable = "neon")]
pub(super) unsafe fn requantize_s8_s8_neon(p: &RequantS8Params, input: &[i8], out: &mut [i8]) {
    let scale = Scale::new(p.multiplier);
    // SAFETY: the caller's contract; the mode is the scale's.
    unsafe { with_mode!(scale.mode, |M| requantize_s8_s8_loop::<M>(p, scale, input, out)) }
}

/// # Safety
/// As [`requantize_s8_s8_neon`], with `M` the mode of `scale`.
#[target_feature(enable = "neon")]
unsafe fn requantize_s8_s8_loop<const M: u8>(p: &RequantS8Params, scale: Scale, input: &[i8], out: &mut [i8]) {
    let zi = vdupq_n_s8(p.input_zero_point as i8);
    let z = vdupq_n_s16(p.output_zero_point as i16);
    // SAFETY: `run` passes 16 readable codes and 16 writable outputs.
    let block = |[src]: [*const i8; 1], dst: *mut i8| unsafe {
        let x = widen_sub8(vld1q_s8(src), zi);
        vst1q_s8(dst, narrow_s8(x.map(|l| scale.apply::<M>(l)), z));
    };
    // SAFETY: the slices have one length.
    unsafe { run::<i8, i8, 1, 16>([input], out, block) };
}

/// # Safety
/// NEON; `input` and `out` have one length; `p` passed its check.
#[target_feature(enable = "neon")]
unsafe fn requantize_s16_s8_neon(p: &RequantS16S8Params, input: &[i16], out: &mut [i8]) {
    let scale = Scale::new(p.multiplier);
    // SAFETY: the caller's contract; the mode is the scale's.
    unsafe { with_mode!(scale.mode, |M| requantize_s16_s8_loop::<M>(p, scale, input, out)) }
}

/// # Safety
/// As [`requantize_s16_s8_neon`], with `M` the mode of `scale`.
#[target_feature(enable = "neon")]
unsafe fn requantize_s16_s8_loop<const M: u8>(p: &RequantS16S8Params, scale: Scale, input: &[i16], out: &mut [i8]) {
    let z = vdupq_n_s16(p.output_zero_point as i16);
    // SAFETY: `run` passes 16 readable values and 16 writable outputs.
    let block = |[src]: [*const i16; 1], dst: *mut i8| unsafe {
        let x = vld1q_s16_x2(src);
        vst1q_s8(dst, narrow_s8(widen16(x.0, x.1).map(|l| scale.apply::<M>(l)), z));
    };
    // SAFETY: the slices have one length.
    unsafe { run::<i16, i8, 1, 16>([input], out, block) };
}

// ---------------------------------------------------------------------------------------------
// Lookup tables

/// `table[x + 128]` for the 16 codes of `x`, `t` the table's 4 slices of 64 bytes (module
/// documentation).
#[target_feature(enable = "neon")]
#[inline]
fn lookup(t: &[uint8x16x4_t; 4], x: uint8x16_t) -> uint8x16_t {
    let r = vqtbl4q_u8(t[0], veorq_u8(x, vdupq_n_u8(0x80)));
    let r = vqtbx4q_u8(r, t[1], vaddq_u8(x, vdupq_n_u8(0x40)));
    let r = vqtbx4q_u8(r, t[2], x);
    vqtbx4q_u8(r, t[3], vsubq_u8(x, vdupq_n_u8(0x40)))
}

/// The 4 slices of a 256-byte table at `p`.
///
/// # Safety
/// NEON; `p` readable for 256 bytes.
#[target_feature(enable = "neon")]
#[inline]
unsafe fn load_table(p: *const u8) -> [uint8x16x4_t; 4] {
    // SAFETY: 64k + 64 ≤ 256.
    core::array::from_fn(|k| unsafe { vld1q_u8_x4(p.add(64 * k)) })
}

/// # Safety
/// NEON; `input` and `out` have one length.
#[target_feature(enable = "neon")]
unsafe fn lut_s8_neon(table: &[i8; LUT_S8_LEN], input: &[i8], out: &mut [i8]) {
    // SAFETY: the table holds 256 bytes.
    let t = unsafe { load_table(table.as_ptr().cast()) };
    // SAFETY: `run` passes 64 readable codes and 64 writable outputs.
    let block = |[src]: [*const i8; 1], dst: *mut i8| unsafe {
        let x = vld1q_u8_x4(src.cast());
        let y = uint8x16x4_t(lookup(&t, x.0), lookup(&t, x.1), lookup(&t, x.2), lookup(&t, x.3));
        vst1q_u8_x4(dst.cast(), y);
    };
    // SAFETY: the slices have one length.
    unsafe { run::<i8, i8, 1, 64>([input], out, block) };
}

/// # Safety
/// NEON; `input` and `out` have one length.
#[target_feature(enable = "neon")]
unsafe fn lut_s8_to_s16_neon(table: &[i16; LUT_S8_LEN], input: &[i8], out: &mut [i16]) {
    // The two byte planes (memory order within each entry): plane j, entry k = byte 2k + j.
    let mut planes = [[0u8; LUT_S8_LEN]; 2];
    let bytes: *const u8 = table.as_ptr().cast();
    for k in 0..LUT_S8_LEN / 16 {
        // SAFETY: 32k + 32 ≤ 512 table bytes; 16k + 16 ≤ 256 bytes of each plane.
        unsafe {
            let v = vld2q_u8(bytes.add(32 * k));
            vst1q_u8(planes[0].as_mut_ptr().add(16 * k), v.0);
            vst1q_u8(planes[1].as_mut_ptr().add(16 * k), v.1);
        }
    }
    let c80 = vdupq_n_u8(0x80);
    let c40 = vdupq_n_u8(0x40);
    let base: *const u8 = planes.as_ptr().cast();
    // Slice by slice (module documentation): slice c of both planes in 8 registers (v16–v23 or
    // v24–v31), the index u − 64c of the 4 code vectors (v0–v3) computed once for both planes
    // (v14), the 4 result pairs in v6–v13 (plane 0, plane 1 adjacent for `st2`). In assembly:
    // the 32 table registers do not fit beside the data, and LLVM spills when it schedules the
    // slices itself.
    // SAFETY: `run` passes 64 readable codes at `src` and 64 writable outputs (128 bytes) at
    // `dst`; the planes are 2 · 256 contiguous bytes read through `p0` (plane 0) and `p1`
    // (plane 1) in 4 steps of 64; only the listed registers are written.
    let block = |[src]: [*const i8; 1], dst: *mut i16| unsafe {
        core::arch::asm!(
            "ld1 {{v0.16b, v1.16b, v2.16b, v3.16b}}, [{src}]",
            "ld1 {{v16.16b, v17.16b, v18.16b, v19.16b}}, [{p0}], #64",
            "ld1 {{v20.16b, v21.16b, v22.16b, v23.16b}}, [{p1}], #64",
            "ld1 {{v24.16b, v25.16b, v26.16b, v27.16b}}, [{p0}], #64",
            "ld1 {{v28.16b, v29.16b, v30.16b, v31.16b}}, [{p1}], #64",
            // Slice 0: u = x ^ 0x80.
            "eor v14.16b, v0.16b, v4.16b",
            "tbl v6.16b, {{v16.16b, v17.16b, v18.16b, v19.16b}}, v14.16b",
            "tbl v7.16b, {{v20.16b, v21.16b, v22.16b, v23.16b}}, v14.16b",
            "eor v14.16b, v1.16b, v4.16b",
            "tbl v8.16b, {{v16.16b, v17.16b, v18.16b, v19.16b}}, v14.16b",
            "tbl v9.16b, {{v20.16b, v21.16b, v22.16b, v23.16b}}, v14.16b",
            "eor v14.16b, v2.16b, v4.16b",
            "tbl v10.16b, {{v16.16b, v17.16b, v18.16b, v19.16b}}, v14.16b",
            "tbl v11.16b, {{v20.16b, v21.16b, v22.16b, v23.16b}}, v14.16b",
            "eor v14.16b, v3.16b, v4.16b",
            "tbl v12.16b, {{v16.16b, v17.16b, v18.16b, v19.16b}}, v14.16b",
            "tbl v13.16b, {{v20.16b, v21.16b, v22.16b, v23.16b}}, v14.16b",
            "ld1 {{v16.16b, v17.16b, v18.16b, v19.16b}}, [{p0}], #64",
            "ld1 {{v20.16b, v21.16b, v22.16b, v23.16b}}, [{p1}], #64",
            // Slice 1: u − 64 = x + 64.
            "add v14.16b, v0.16b, v5.16b",
            "tbx v6.16b, {{v24.16b, v25.16b, v26.16b, v27.16b}}, v14.16b",
            "tbx v7.16b, {{v28.16b, v29.16b, v30.16b, v31.16b}}, v14.16b",
            "add v14.16b, v1.16b, v5.16b",
            "tbx v8.16b, {{v24.16b, v25.16b, v26.16b, v27.16b}}, v14.16b",
            "tbx v9.16b, {{v28.16b, v29.16b, v30.16b, v31.16b}}, v14.16b",
            "add v14.16b, v2.16b, v5.16b",
            "tbx v10.16b, {{v24.16b, v25.16b, v26.16b, v27.16b}}, v14.16b",
            "tbx v11.16b, {{v28.16b, v29.16b, v30.16b, v31.16b}}, v14.16b",
            "add v14.16b, v3.16b, v5.16b",
            "tbx v12.16b, {{v24.16b, v25.16b, v26.16b, v27.16b}}, v14.16b",
            "tbx v13.16b, {{v28.16b, v29.16b, v30.16b, v31.16b}}, v14.16b",
            "ld1 {{v24.16b, v25.16b, v26.16b, v27.16b}}, [{p0}]",
            "ld1 {{v28.16b, v29.16b, v30.16b, v31.16b}}, [{p1}]",
            // Slice 2: u − 128 = x.
            "tbx v6.16b, {{v16.16b, v17.16b, v18.16b, v19.16b}}, v0.16b",
            "tbx v7.16b, {{v20.16b, v21.16b, v22.16b, v23.16b}}, v0.16b",
            "tbx v8.16b, {{v16.16b, v17.16b, v18.16b, v19.16b}}, v1.16b",
            "tbx v9.16b, {{v20.16b, v21.16b, v22.16b, v23.16b}}, v1.16b",
            "tbx v10.16b, {{v16.16b, v17.16b, v18.16b, v19.16b}}, v2.16b",
            "tbx v11.16b, {{v20.16b, v21.16b, v22.16b, v23.16b}}, v2.16b",
            "tbx v12.16b, {{v16.16b, v17.16b, v18.16b, v19.16b}}, v3.16b",
            "tbx v13.16b, {{v20.16b, v21.16b, v22.16b, v23.16b}}, v3.16b",
            // Slice 3: u − 192 = x − 64.
            "sub v14.16b, v0.16b, v5.16b",
            "tbx v6.16b, {{v24.16b, v25.16b, v26.16b, v27.16b}}, v14.16b",
            "tbx v7.16b, {{v28.16b, v29.16b, v30.16b, v31.16b}}, v14.16b",
            "sub v14.16b, v1.16b, v5.16b",
            "tbx v8.16b, {{v24.16b, v25.16b, v26.16b, v27.16b}}, v14.16b",
            "tbx v9.16b, {{v28.16b, v29.16b, v30.16b, v31.16b}}, v14.16b",
            "sub v14.16b, v2.16b, v5.16b",
            "tbx v10.16b, {{v24.16b, v25.16b, v26.16b, v27.16b}}, v14.16b",
            "tbx v11.16b, {{v28.16b, v29.16b, v30.16b, v31.16b}}, v14.16b",
            "sub v14.16b, v3.16b, v5.16b",
            "tbx v12.16b, {{v24.16b, v25.16b, v26.16b, v27.16b}}, v14.16b",
            "tbx v13.16b, {{v28.16b, v29.16b, v30.16b, v31.16b}}, v14.16b",
            "st2 {{v6.16b, v7.16b}}, [{dst}], #32",
            "st2 {{v8.16b, v9.16b}}, [{dst}], #32",
            "st2 {{v10.16b, v11.16b}}, [{dst}], #32",
            "st2 {{v12.16b, v13.16b}}, [{dst}]",
            src = in(reg) src,
            p0 = inout(reg) base => _,
            p1 = inout(reg) base.add(LUT_S8_LEN) => _,
            dst = inout(reg) dst => _,
            in("v4") c80,
            in("v5") c40,
            out("v0") _, out("v1") _, out("v2") _, out("v3") _,
            out("v6") _, out("v7") _, out("v8") _, out("v9") _,
            out("v10") _, out("v11") _, out("v12") _, out("v13") _, out("v14") _,
            out("v16") _, out("v17") _, out("v18") _, out("v19") _,
            out("v20") _, out("v21") _, out("v22") _, out("v23") _,
            out("v24") _, out("v25") _, out("v26") _, out("v27") _,
            out("v28") _, out("v29") _, out("v30") _, out("v31") _,
            options(nostack, preserves_flags),
        );
    };
    // SAFETY: the slices have one length.
    unsafe { run::<i8, i16, 1, 64>([input], out, block) };
}

// ---------------------------------------------------------------------------------------------
// Q15 and int16 kernels

/// # Safety
/// NEON; the three slices have one length.
#[target_feature(enable = "neon")]
unsafe fn mul_q15_neon(a: &[i16], b: &[i16], out: &mut [i16]) {
    // SAFETY: `run` passes 32 readable values of each input and 32 writable outputs.
    let block = |[pa, pb]: [*const i16; 2], po: *mut i16| unsafe {
        let (x, y) = (vld1q_s16_x4(pa), vld1q_s16_x4(pb));
        let r = int16x8x4_t(
            vqrdmulhq_s16(x.0, y.0),
            vqrdmulhq_s16(x.1, y.1),
            vqrdmulhq_s16(x.2, y.2),
            vqrdmulhq_s16(x.3, y.3),
        );
        vst1q_s16_x4(po, r);
    };
    // SAFETY: the three slices have one length.
    unsafe { run::<i16, i16, 2, 32>([a, b], out, block) };
}

/// `acc − a·b` on the low (`HIGH = false`) or high halves of `a`, `b` (`smlsl`/`smlsl2`), in
/// assembly: LLVM would otherwise rewrite `z·q − z·h` as `z·(q − h)` in widened lanes, two more
/// instructions per 4 lanes.
#[target_feature(enable = "neon")]
#[inline]
fn smlsl<const HIGH: bool>(acc: int32x4_t, a: int16x8_t, b: int16x8_t) -> int32x4_t {
    let mut acc = acc;
    // SAFETY: register-only arithmetic, no memory, no flags (NEON is enabled).
    unsafe {
        if HIGH {
            core::arch::asm!("smlsl2 {acc:v}.4s, {a:v}.8h, {b:v}.8h", acc = inout(vreg) acc, a = in(vreg) a, b = in(vreg) b, options(pure, nomem, nostack, preserves_flags));
        } else {
            core::arch::asm!("smlsl {acc:v}.4s, {a:v}.4h, {b:v}.4h", acc = inout(vreg) acc, a = in(vreg) a, b = in(vreg) b, options(pure, nomem, nostack, preserves_flags));
        }
    }
    acc
}

/// 8 GRU updates.
#[target_feature(enable = "neon")]
#[inline]
fn gru_eight(h: int16x8_t, z: int16x8_t, q: int16x8_t) -> int16x8_t {
    // z·q − z·h = z·(q − h), exact modulo 2^32 and fitting i32 (module documentation).
    let lo = smlsl::<false>(vmull_s16(vget_low_s16(z), vget_low_s16(q)), z, h);
    let hi = smlsl::<true>(vmull_high_s16(z, q), z, h);
    let lo = vrsraq_n_s32::<15>(vmovl_s16(vget_low_s16(h)), lo);
    let hi = vrsraq_n_s32::<15>(vmovl_high_s16(h), hi);
    vqmovn_high_s32(vqmovn_s32(lo), hi)
}

/// # Safety
/// NEON; the four slices have one length.
#[target_feature(enable = "neon")]
unsafe fn gru_update_q15_neon(h: &[i16], z: &[i16], q: &[i16], out: &mut [i16]) {
    // SAFETY: `run` passes 32 readable values of each input and 32 writable outputs.
    let block = |[ph, pz, pq]: [*const i16; 3], po: *mut i16| unsafe {
        let (hv, zv, qv) = (vld1q_s16_x4(ph), vld1q_s16_x4(pz), vld1q_s16_x4(pq));
        let r = int16x8x4_t(
            gru_eight(hv.0, zv.0, qv.0),
            gru_eight(hv.1, zv.1, qv.1),
            gru_eight(hv.2, zv.2, qv.2),
            gru_eight(hv.3, zv.3, qv.3),
        );
        vst1q_s16_x4(po, r);
    };
    // SAFETY: the four slices have one length.
    unsafe { run::<i16, i16, 3, 32>([h, z, q], out, block) };
}

/// Largest multiplier shift of the 32-bit `add_s16` path (module documentation).
const ADD_S16_MAX_SHIFT_32: i32 = 14;

/// # Safety
/// NEON; the three slices have one length; `p` passed its check.
#[target_feature(enable = "neon")]
unsafe fn add_s16_neon(p: &AddS16Params, a: &[i16], b: &[i16], out: &mut [i16]) {
    if p.multiplier_a.shift <= ADD_S16_MAX_SHIFT_32 && p.multiplier_b.shift <= ADD_S16_MAX_SHIFT_32 {
        let (sa, sb) = (Scale::new(p.multiplier_a), Scale::new(p.multiplier_b));
        // SAFETY: the caller's contract; the modes are the scales'; both shifts are at most 14.
        unsafe {
            with_mode!(sa.mode, |A| with_mode!(sb.mode, |B| add_s16_loop32::<A, B>(
                sa, sb, a, b, out
            )))
        }
    } else {
        // SAFETY: the caller's contract.
        unsafe { add_s16_loop64(p, a, b, out) }
    }
}

/// # Safety
/// As [`add_s16_neon`], with `A`, `B` the modes of `sa`, `sb`, and both shifts at most 14.
#[target_feature(enable = "neon")]
unsafe fn add_s16_loop32<const A: u8, const B: u8>(sa: Scale, sb: Scale, a: &[i16], b: &[i16], out: &mut [i16]) {
    // SAFETY: `run` passes 16 readable values of each input and 16 writable outputs.
    let block = |[pa, pb]: [*const i16; 2], po: *mut i16| unsafe {
        let (x, y) = (vld1q_s16_x2(pa), vld1q_s16_x2(pb));
        let (x, y) = (widen16(x.0, x.1), widen16(y.0, y.1));
        // Each term exact and below 2^29 in magnitude: the sum fits.
        let s: [int32x4_t; 4] = core::array::from_fn(|g| vaddq_s32(sa.apply::<A>(x[g]), sb.apply::<B>(y[g])));
        let r = int16x8x2_t(
            vqmovn_high_s32(vqmovn_s32(s[0]), s[1]),
            vqmovn_high_s32(vqmovn_s32(s[2]), s[3]),
        );
        vst1q_s16_x2(po, r);
    };
    // SAFETY: the three slices have one length.
    unsafe { run::<i16, i16, 2, 16>([a, b], out, block) };
}

/// # Safety
/// As [`add_s16_neon`].
#[target_feature(enable = "neon")]
unsafe fn add_s16_loop64(p: &AddS16Params, a: &[i16], b: &[i16], out: &mut [i16]) {
    let t = |m: Multiplier| -(31 - m.shift).clamp(1, 62) as i64;
    let (ma, mb) = (
        vdupq_n_s32(p.multiplier_a.mantissa),
        vdupq_n_s32(p.multiplier_b.mantissa),
    );
    let (ta, tb) = (vdupq_n_s64(t(p.multiplier_a)), vdupq_n_s64(t(p.multiplier_b)));
    // scale_rounded(x, m) + scale_rounded(y, m_b) of 4 lanes, saturated to i32.
    let four = |x: int32x4_t, y: int32x4_t| {
        let lo = vaddq_s64(
            vrshlq_s64(vmull_s32(vget_low_s32(x), vget_low_s32(ma)), ta),
            vrshlq_s64(vmull_s32(vget_low_s32(y), vget_low_s32(mb)), tb),
        );
        let hi = vaddq_s64(
            vrshlq_s64(vmull_high_s32(x, ma), ta),
            vrshlq_s64(vmull_high_s32(y, mb), tb),
        );
        vqmovn_high_s64(vqmovn_s64(lo), hi)
    };
    // SAFETY: `run` passes 8 readable values of each input and 8 writable outputs.
    let block = |[pa, pb]: [*const i16; 2], po: *mut i16| unsafe {
        let (x, y) = (vld1q_s16(pa), vld1q_s16(pb));
        let lo = four(vmovl_s16(vget_low_s16(x)), vmovl_s16(vget_low_s16(y)));
        let hi = four(vmovl_high_s16(x), vmovl_high_s16(y));
        vst1q_s16(po, vqmovn_high_s32(vqmovn_s32(lo), hi));
    };
    // SAFETY: the three slices have one length.
    unsafe { run::<i16, i16, 2, 8>([a, b], out, block) };
}

// ---------------------------------------------------------------------------------------------
// The family's inner loops

// SAFETY (every method): the trait's contract (equal lengths, checked parameters); `self` proves
// NEON for the `#[target_feature]` loops called.
impl ElementwiseLoops for Neon {
    #[inline(always)]
    unsafe fn add_s8(self, p: &AddParams, a: &[i8], b: &[i8], out: &mut [i8]) {
        unsafe { add_s8_neon(p, a, b, out) }
    }
    #[inline(always)]
    unsafe fn requantize_s8_s8(self, p: &RequantS8Params, input: &[i8], out: &mut [i8]) {
        unsafe { requantize_s8_s8_neon(p, input, out) }
    }
    #[inline(always)]
    unsafe fn requantize_s16_s8(self, p: &RequantS16S8Params, input: &[i16], out: &mut [i8]) {
        unsafe { requantize_s16_s8_neon(p, input, out) }
    }
    #[inline(always)]
    unsafe fn lut_s8(self, table: &[i8; LUT_S8_LEN], input: &[i8], out: &mut [i8]) {
        unsafe { lut_s8_neon(table, input, out) }
    }
    #[inline(always)]
    unsafe fn lut_s8_to_s16(self, table: &[i16; LUT_S8_LEN], input: &[i8], out: &mut [i16]) {
        unsafe { lut_s8_to_s16_neon(table, input, out) }
    }
    #[inline(always)]
    unsafe fn mul_q15(self, a: &[i16], b: &[i16], out: &mut [i16]) {
        unsafe { mul_q15_neon(a, b, out) }
    }
    #[inline(always)]
    unsafe fn add_s16(self, p: &AddS16Params, a: &[i16], b: &[i16], out: &mut [i16]) {
        unsafe { add_s16_neon(p, a, b, out) }
    }
    #[inline(always)]
    unsafe fn gru_update_q15(self, h: &[i16], z: &[i16], q: &[i16], out: &mut [i16]) {
        unsafe { gru_update_q15_neon(h, z, q, out) }
    }
}
