//! Elementwise add of two int8 tensors with different scales and zero points (TFLite ADD scheme,
//! quantization spec 2), with the one rounding mode of spec 2 at every rescale.
//!
//! # Arithmetic (exact definition)
//!
//! For each element, with `L = left_shift`:
//!
//! ```text
//! a' = scale_rounded((a − z_a) · 2^L, m_a)          m_a ≈ s_a / (2·max(s_a, s_b))   (≤ 1/2)
//! b' = scale_rounded((b − z_b) · 2^L, m_b)          m_b ≈ s_b / (2·max(s_a, s_b))   (≤ 1/2)
//! out = requantize(a' + b', m_out, z_out, lo, hi)   m_out ≈ 2·max(s_a, s_b) / (2^L · s_out)
//! ```
//!
//! `scale_rounded` and `requantize` are [`crate::quant`]'s (single rounding, ties toward +inf).
//! The common scale of `a'` and `b'` is `2·max(s_a, s_b) / 2^L`; TFLite uses `L = 20` for int8,
//! which keeps about 20 bits of the smaller input's fraction.
//!
//! # Why nothing overflows
//!
//! `|a − z_a| ≤ 255` and `L ≤ 22`, so `|(a − z_a) · 2^L| ≤ 255 · 2^22 < 2^30`. The input multipliers
//! are checked to be below 1 (a valid multiplier with `shift ≤ 0`), so rounding cannot increase the
//! magnitude: `|a'| ≤ 255 · 2^22`, and `|a' + b'| ≤ 255 · 2^23 < 2^31` fits an i32.

use core::ops::Range;

use crate::kernels::reference::lut::check_elementwise_part;
use crate::kernels::{check_zero_point, Buffer, ElementwiseShape, KernelError, Operand, OutputRange};
use crate::quant::{requantize, scale_rounded, Multiplier, MultiplierError};

/// Largest accepted [`AddParams::left_shift`].
pub const MAX_LEFT_SHIFT: i32 = 22;

/// TFLite's left shift for int8 ADD.
pub const DEFAULT_LEFT_SHIFT: i32 = 20;

/// Quantized parameters of [`add_s8`], computed by the converter ([`AddParams::from_scales`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AddParams {
    /// Zero point of input `a`, in `[-128, 127]`.
    pub input_zero_point: i32,
    /// Zero point of input `b`, in `[-128, 127]`.
    pub input_b_zero_point: i32,
    /// Output zero point, in `[-128, 127]`.
    pub output_zero_point: i32,
    /// Left shift `L` applied to both inputs before rescaling, in `[0, 22]` (20 in TFLite).
    pub left_shift: i32,
    /// Multiplier of input `a` to the common scale; must be below 1 (`shift ≤ 0`).
    pub input_multiplier: Multiplier,
    /// Multiplier of input `b` to the common scale; must be below 1 (`shift ≤ 0`).
    pub input_b_multiplier: Multiplier,
    /// Multiplier from the common scale to the output scale.
    pub output_multiplier: Multiplier,
    /// Output clamp (fused activation).
    pub range: OutputRange,
}

impl AddParams {
    /// Offline (converter side, f64): the TFLite ADD parameters for `real = s·(q − z)` inputs
    /// `(s_a, z_a)`, `(s_b, z_b)` and output `(s_out, z_out)`, with `L = 20` and no activation
    /// (set [`AddParams::range`] for a fused ReLU).
    ///
    /// A scale that is not finite and positive is reported as
    /// [`MultiplierError::NotFiniteOrNegative`]; an output multiplier that is too large as
    /// [`MultiplierError::TooLarge`]. Zero points are checked by the kernel.
    pub fn from_scales(
        s_a: f64,
        z_a: i32,
        s_b: f64,
        z_b: i32,
        s_out: f64,
        z_out: i32,
    ) -> Result<Self, MultiplierError> {
        for s in [s_a, s_b, s_out] {
            if !(s.is_finite() && s > 0.0) {
                return Err(MultiplierError::NotFiniteOrNegative(s));
            }
        }
        let twice_max = 2.0 * if s_a > s_b { s_a } else { s_b };
        let left_shift = DEFAULT_LEFT_SHIFT;
        let input_multiplier = Multiplier::from_real(s_a / twice_max)?;
        let input_b_multiplier = Multiplier::from_real(s_b / twice_max)?;
        let output_multiplier = Multiplier::from_real(twice_max / ((1u64 << left_shift) as f64 * s_out))?;
        Ok(Self {
            input_zero_point: z_a,
            input_b_zero_point: z_b,
            output_zero_point: z_out,
            left_shift,
            input_multiplier,
            input_b_multiplier,
            output_multiplier,
            range: OutputRange::FULL,
        })
    }

    /// The same parameters with the output clamp `range`.
    pub const fn with_range(mut self, range: OutputRange) -> Self {
        self.range = range;
        self
    }

    /// Checks every parameter range [`add_s8`] relies on.
    pub fn check(&self) -> Result<(), KernelError> {
        check_zero_point(Operand::Input, self.input_zero_point)?;
        check_zero_point(Operand::InputB, self.input_b_zero_point)?;
        check_zero_point(Operand::Output, self.output_zero_point)?;
        if !(0..=MAX_LEFT_SHIFT).contains(&self.left_shift) {
            return Err(KernelError::InvalidLeftShift(self.left_shift));
        }
        for (operand, m) in [
            (Operand::Input, self.input_multiplier),
            (Operand::InputB, self.input_b_multiplier),
        ] {
            if !m.is_valid() || m.shift > 0 {
                return Err(KernelError::InvalidMultiplier { operand, index: 0 });
            }
        }
        if !self.output_multiplier.is_valid() {
            return Err(KernelError::InvalidMultiplier {
                operand: Operand::Output,
                index: 0,
            });
        }
        self.range.check()
    }
}

/// Scratch bytes [`add_s8`] needs: 0.
pub fn scratch_bytes(_shape: &ElementwiseShape) -> usize {
    0
}

/// Elementwise `out = a + b` in real terms: see the [module documentation](self) for the exact
/// arithmetic. `a`, `b` and `output` hold `shape.len` elements each.
///
/// The same as [`add_s8_part`] on all elements (the part `0..shape.len`).
pub fn add_s8(
    shape: &ElementwiseShape,
    params: &AddParams,
    a: &[i8],
    b: &[i8],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    add_s8_part(shape, params, a, b, 0..shape.len, output, scratch)
}

/// The checks of [`add_s8_part`] (and of every implementation of it), in its order: those of
/// every elementwise part, then the parameters ([`AddParams::check`]).
pub(crate) fn check_add_s8_part(
    shape: &ElementwiseShape,
    params: &AddParams,
    a: &[i8],
    b: &[i8],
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

/// Elements `range` of [`add_s8`]'s output into `out_part` (`range.len()` elements), `a` and `b`
/// the whole inputs: the bytes `add_s8` writes to `output[range]`. All arguments are checked
/// first ([`KernelError::PartRange`] for a part outside `0..shape.len`; an empty part writes
/// nothing).
pub fn add_s8_part(
    shape: &ElementwiseShape,
    params: &AddParams,
    a: &[i8],
    b: &[i8],
    range: Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    check_add_s8_part(
        shape,
        params,
        a,
        b,
        &range,
        out_part.len(),
        (scratch_bytes(shape), scratch.len()),
    )?;
    let p = params;
    for ((out, &x), &y) in out_part.iter_mut().zip(&a[range.clone()]).zip(&b[range]) {
        let xa = (x as i32 - p.input_zero_point) << p.left_shift;
        let yb = (y as i32 - p.input_b_zero_point) << p.left_shift;
        // Both fit i32 (module documentation): the casts are exact.
        let sum = scale_rounded(xa, p.input_multiplier) as i32 + scale_rounded(yb, p.input_b_multiplier) as i32;
        *out = requantize(sum, p.output_multiplier, p.output_zero_point, p.range.lo, p.range.hi) as i8;
    }
    Ok(())
}
