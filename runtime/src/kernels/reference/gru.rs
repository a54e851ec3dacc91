//! Q15 kernels of the ConvGRU update and the inverse-depth accumulation: gate products, the state
//! update, an int8 → Q15 table (the context net's `tanh` for the initial state) and an int16 add
//! with rescaling.
//!
//! Q15: `real = q / 2^15`, `q` in `[-32768, 32767]` (GRU state, gates, tanh outputs in `[−1, 1]`;
//! `+1` saturates to 32767). Symmetric int16: `real = s·q`.
//!
//! # Arithmetic (exact definition, i32 unless stated)
//!
//! ```text
//! mul_q15(a, b)           = sat16((a·b + 2^14) >> 15)
//! gru_update_q15(h, z, q) = sat16(h + ((z·(q − h) + 2^14) >> 15))      (= (1 − z)·h + z·q)
//! lut_s8_to_s16(x)        = table[x + 128]
//! add_s16(a, b)           = sat16(scale_rounded(a, m_a) + scale_rounded(b, m_b))   (i64 sum)
//! ```
//!
//! Shifts are arithmetic, so every rounding is to nearest with ties toward +inf, spec 2's rule.
//!
//! # Why nothing overflows
//!
//! `|a·b| ≤ 2^30`, so `a·b + 2^14` fits an i32; only `(−32768)·(−32768)` rounds to `32768` and
//! saturates. In the update `|q − h| ≤ 65535` and `|z| ≤ 32768`, so
//! `|z·(q − h)| + 2^14 ≤ 32768·65535 + 16384 = 2 147 467 264 < 2^31 − 1`. [`scale_rounded`] is exact
//! for every int16 input and valid multiplier (`|a·m| < 2^46`), and the i64 sum cannot overflow.

use core::ops::Range;

use crate::kernels::reference::lut::{check_elementwise_part, LUT_S8_LEN};
use crate::kernels::{Buffer, ElementwiseShape, KernelError, Operand};
use crate::quant::{scale_rounded, Multiplier, MultiplierError};

/// The Q15 code of `real = 1.0` (one past `i16::MAX`).
pub const Q15_ONE: i32 = 1 << 15;

/// The scale of a Q15 tensor, `2^-15`, for the offline builders.
pub const Q15_SCALE: f64 = 1.0 / (1u32 << 15) as f64;

/// Scratch bytes every kernel of this module needs: 0.
pub fn scratch_bytes(_shape: &ElementwiseShape) -> usize {
    0
}

#[inline]
fn sat16(v: i64) -> i16 {
    v.clamp(i16::MIN as i64, i16::MAX as i64) as i16
}

/// `sat16((a·b + 2^14) >> 15)`: the Q15 product.
#[inline]
pub fn mul_q15_one(a: i16, b: i16) -> i16 {
    sat16(((a as i32 * b as i32 + (1 << 14)) >> 15) as i64)
}

/// `sat16(h + ((z·(q − h) + 2^14) >> 15))`: the GRU state update `(1 − z)·h + z·q` in Q15.
#[inline]
pub fn gru_update_q15_one(h: i16, z: i16, q: i16) -> i16 {
    let h = h as i32;
    let step = (z as i32 * (q as i32 - h) + (1 << 14)) >> 15;
    sat16((h + step) as i64)
}

/// Elementwise Q15 product `output[i] = mul_q15_one(a[i], b[i])` (e.g. the reset gate `r·h`).
///
/// The same as [`mul_q15_part`] on all elements (the part `0..shape.len`).
pub fn mul_q15(
    shape: &ElementwiseShape,
    a: &[i16],
    b: &[i16],
    output: &mut [i16],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    mul_q15_part(shape, a, b, 0..shape.len, output, scratch)
}

/// The checks of [`mul_q15_part`] (and of every implementation of it), in its order.
pub(crate) fn check_mul_q15_part(
    shape: &ElementwiseShape,
    a: &[i16],
    b: &[i16],
    range: &Range<usize>,
    out_len: usize,
    scratch: (usize, usize),
) -> Result<(), KernelError> {
    check_elementwise_part(
        shape,
        &[(Buffer::Input, a.len()), (Buffer::InputB, b.len())],
        range,
        out_len,
        scratch,
    )
}

/// Elements `range` of [`mul_q15`]'s output into `out_part` (`range.len()` elements), `a` and `b`
/// the whole inputs: the values `mul_q15` writes to `output[range]`. All arguments are checked
/// first ([`KernelError::PartRange`] for a part outside `0..shape.len`; an empty part writes
/// nothing).
pub fn mul_q15_part(
    shape: &ElementwiseShape,
    a: &[i16],
    b: &[i16],
    range: Range<usize>,
    out_part: &mut [i16],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    check_mul_q15_part(
        shape,
        a,
        b,
        &range,
        out_part.len(),
        (scratch_bytes(shape), scratch.len()),
    )?;
    for ((o, &x), &y) in out_part.iter_mut().zip(&a[range.clone()]).zip(&b[range]) {
        *o = mul_q15_one(x, y);
    }
    Ok(())
}

/// Elementwise GRU update `output[i] = gru_update_q15_one(h[i], z[i], q[i])`: state `h` (input),
/// update gate `z` (second input), candidate `q` (third input), all Q15.
///
/// The same as [`gru_update_q15_part`] on all elements (the part `0..shape.len`).
pub fn gru_update_q15(
    shape: &ElementwiseShape,
    h: &[i16],
    z: &[i16],
    q: &[i16],
    output: &mut [i16],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    gru_update_q15_part(shape, h, z, q, 0..shape.len, output, scratch)
}

/// The checks of [`gru_update_q15_part`] (and of every implementation of it), in its order.
pub(crate) fn check_gru_update_q15_part(
    shape: &ElementwiseShape,
    (h, z, q): (&[i16], &[i16], &[i16]),
    range: &Range<usize>,
    out_len: usize,
    scratch: (usize, usize),
) -> Result<(), KernelError> {
    check_elementwise_part(
        shape,
        &[
            (Buffer::Input, h.len()),
            (Buffer::InputB, z.len()),
            (Buffer::InputC, q.len()),
        ],
        range,
        out_len,
        scratch,
    )
}

/// Elements `range` of [`gru_update_q15`]'s output into `out_part` (`range.len()` elements), `h`,
/// `z` and `q` the whole inputs: the values `gru_update_q15` writes to `output[range]`. All
/// arguments are checked first ([`KernelError::PartRange`] for a part outside `0..shape.len`; an
/// empty part writes nothing).
pub fn gru_update_q15_part(
    shape: &ElementwiseShape,
    h: &[i16],
    z: &[i16],
    q: &[i16],
    range: Range<usize>,
    out_part: &mut [i16],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    check_gru_update_q15_part(
        shape,
        (h, z, q),
        &range,
        out_part.len(),
        (scratch_bytes(shape), scratch.len()),
    )?;
    let (h, z, q) = (&h[range.clone()], &z[range.clone()], &q[range]);
    for (((o, &hv), &zv), &qv) in out_part.iter_mut().zip(h).zip(z).zip(q) {
        *o = gru_update_q15_one(hv, zv, qv);
    }
    Ok(())
}

/// Offline (converter side, f64): the int8 → int16 table of `f` for input `real = s_in·(q − z_in)`
/// and output `real = s_out·q` (pass [`Q15_SCALE`] for Q15). Entry `q + 128` is
/// `clamp(round(f(s_in·(q − z_in)) / s_out), -32768, 32767)`, rounding half away from zero; a NaN
/// result maps to 0. `s_out` should be finite and positive.
pub fn build_lut_s8_to_s16(f: impl Fn(f64) -> f64, s_in: f64, z_in: i32, s_out: f64) -> [i16; LUT_S8_LEN] {
    let mut table = [0i16; LUT_S8_LEN];
    for (k, t) in table.iter_mut().enumerate() {
        let q = k as i32 - 128;
        let v = libm::round(f(s_in * (q as f64 - z_in as f64)) / s_out);
        *t = if v.is_nan() {
            0
        } else if v <= i16::MIN as f64 {
            i16::MIN
        } else if v >= i16::MAX as f64 {
            i16::MAX
        } else {
            v as i16
        };
    }
    table
}

/// `output[i] = table[input[i] + 128]`: int8 → Q15 (or symmetric int16) through a 256-entry table
/// ([`build_lut_s8_to_s16`]).
///
/// The same as [`lut_s8_to_s16_part`] on all elements (the part `0..shape.len`).
pub fn lut_s8_to_s16(
    shape: &ElementwiseShape,
    table: &[i16; LUT_S8_LEN],
    input: &[i8],
    output: &mut [i16],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    lut_s8_to_s16_part(shape, table, input, 0..shape.len, output, scratch)
}

/// The checks of [`lut_s8_to_s16_part`] (and of every implementation of it), in its order.
pub(crate) fn check_lut_s8_to_s16_part(
    shape: &ElementwiseShape,
    input: &[i8],
    range: &Range<usize>,
    out_len: usize,
    scratch: (usize, usize),
) -> Result<(), KernelError> {
    check_elementwise_part(shape, &[(Buffer::Input, input.len())], range, out_len, scratch)
}

/// Elements `range` of [`lut_s8_to_s16`]'s output into `out_part` (`range.len()` elements),
/// `input` the whole input: the values `lut_s8_to_s16` writes to `output[range]`. All arguments
/// are checked first ([`KernelError::PartRange`] for a part outside `0..shape.len`; an empty part
/// writes nothing).
pub fn lut_s8_to_s16_part(
    shape: &ElementwiseShape,
    table: &[i16; LUT_S8_LEN],
    input: &[i8],
    range: Range<usize>,
    out_part: &mut [i16],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    check_lut_s8_to_s16_part(
        shape,
        input,
        &range,
        out_part.len(),
        (scratch_bytes(shape), scratch.len()),
    )?;
    for (o, &x) in out_part.iter_mut().zip(&input[range]) {
        *o = table[(x as i32 + 128) as usize];
    }
    Ok(())
}

/// Parameters of [`add_s16`]: each input's multiplier to the output scale.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AddS16Params {
    /// `m_a = s_a / s_out`.
    pub multiplier_a: Multiplier,
    /// `m_b = s_b / s_out`.
    pub multiplier_b: Multiplier,
}

impl AddS16Params {
    /// Offline (converter side, f64): parameters for inputs `real = s_a·a`, `real = s_b·b` and
    /// output `real = s_out·y` (symmetric int16; [`Q15_SCALE`] for Q15). Scales must be finite and
    /// positive.
    pub fn from_scales(s_a: f64, s_b: f64, s_out: f64) -> Result<Self, MultiplierError> {
        for s in [s_a, s_b, s_out] {
            if !(s.is_finite() && s > 0.0) {
                return Err(MultiplierError::NotFiniteOrNegative(s));
            }
        }
        Ok(Self {
            multiplier_a: Multiplier::from_real(s_a / s_out)?,
            multiplier_b: Multiplier::from_real(s_b / s_out)?,
        })
    }

    /// Checks both multipliers.
    pub fn check(&self) -> Result<(), KernelError> {
        for (operand, m) in [
            (Operand::Input, self.multiplier_a),
            (Operand::InputB, self.multiplier_b),
        ] {
            if !m.is_valid() {
                return Err(KernelError::InvalidMultiplier { operand, index: 0 });
            }
        }
        Ok(())
    }

    /// One element: `sat16(scale_rounded(a, m_a) + scale_rounded(b, m_b))`.
    #[inline]
    pub fn apply(&self, a: i16, b: i16) -> i16 {
        sat16(scale_rounded(a as i32, self.multiplier_a) + scale_rounded(b as i32, self.multiplier_b))
    }
}

/// Elementwise int16 add with rescaling, `output[i] = params.apply(a[i], b[i])` (e.g. inverse
/// depth += a tanh step).
///
/// The same as [`add_s16_part`] on all elements (the part `0..shape.len`).
pub fn add_s16(
    shape: &ElementwiseShape,
    params: &AddS16Params,
    a: &[i16],
    b: &[i16],
    output: &mut [i16],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    add_s16_part(shape, params, a, b, 0..shape.len, output, scratch)
}

/// The checks of [`add_s16_part`] (and of every implementation of it), in its order: those of
/// every elementwise part, then the parameters.
pub(crate) fn check_add_s16_part(
    shape: &ElementwiseShape,
    params: &AddS16Params,
    a: &[i16],
    b: &[i16],
    range: &Range<usize>,
    out_len: usize,
    scratch: (usize, usize),
) -> Result<(), KernelError> {
    check_elementwise_part(
        shape,
        &[(Buffer::Input, a.len()), (Buffer::InputB, b.len())],
        range,
        out_len,
        scratch,
    )?;
    params.check()
}

/// Elements `range` of [`add_s16`]'s output into `out_part` (`range.len()` elements), `a` and `b`
/// the whole inputs: the values `add_s16` writes to `output[range]`. All arguments are checked
/// first ([`KernelError::PartRange`] for a part outside `0..shape.len`; an empty part writes
/// nothing).
pub fn add_s16_part(
    shape: &ElementwiseShape,
    params: &AddS16Params,
    a: &[i16],
    b: &[i16],
    range: Range<usize>,
    out_part: &mut [i16],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    check_add_s16_part(
        shape,
        params,
        a,
        b,
        &range,
        out_part.len(),
        (scratch_bytes(shape), scratch.len()),
    )?;
    for ((o, &x), &y) in out_part.iter_mut().zip(&a[range.clone()]).zip(&b[range]) {
        *o = params.apply(x, y);
    }
    Ok(())
}
