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

use crate::kernels::reference::lut::LUT_S8_LEN;
use crate::kernels::{check_len, check_scratch, Buffer, ElementwiseShape, KernelError, Operand};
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
pub fn mul_q15(
    shape: &ElementwiseShape,
    a: &[i16],
    b: &[i16],
    output: &mut [i16],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    shape.check()?;
    check_len(Buffer::Input, shape.len, a.len())?;
    check_len(Buffer::InputB, shape.len, b.len())?;
    check_len(Buffer::Output, shape.len, output.len())?;
    check_scratch(scratch_bytes(shape), scratch.len())?;
    for ((o, &x), &y) in output.iter_mut().zip(a).zip(b) {
        *o = mul_q15_one(x, y);
    }
    Ok(())
}

/// Elementwise GRU update `output[i] = gru_update_q15_one(h[i], z[i], q[i])`: state `h` (input),
/// update gate `z` (second input), candidate `q` (third input), all Q15.
pub fn gru_update_q15(
    shape: &ElementwiseShape,
    h: &[i16],
    z: &[i16],
    q: &[i16],
    output: &mut [i16],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    shape.check()?;
    check_len(Buffer::Input, shape.len, h.len())?;
    check_len(Buffer::InputB, shape.len, z.len())?;
    check_len(Buffer::InputC, shape.len, q.len())?;
    check_len(Buffer::Output, shape.len, output.len())?;
    check_scratch(scratch_bytes(shape), scratch.len())?;
    for (((o, &hv), &zv), &qv) in output.iter_mut().zip(h).zip(z).zip(q) {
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
pub fn lut_s8_to_s16(
    shape: &ElementwiseShape,
    table: &[i16; LUT_S8_LEN],
    input: &[i8],
    output: &mut [i16],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    shape.check()?;
    check_len(Buffer::Input, shape.len, input.len())?;
    check_len(Buffer::Output, shape.len, output.len())?;
    check_scratch(scratch_bytes(shape), scratch.len())?;
    for (o, &x) in output.iter_mut().zip(input) {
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
pub fn add_s16(
    shape: &ElementwiseShape,
    params: &AddS16Params,
    a: &[i16],
    b: &[i16],
    output: &mut [i16],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    shape.check()?;
    check_len(Buffer::Input, shape.len, a.len())?;
    check_len(Buffer::InputB, shape.len, b.len())?;
    check_len(Buffer::Output, shape.len, output.len())?;
    check_scratch(scratch_bytes(shape), scratch.len())?;
    params.check()?;
    for ((o, &x), &y) in output.iter_mut().zip(a).zip(b) {
        *o = params.apply(x, y);
    }
    Ok(())
}
