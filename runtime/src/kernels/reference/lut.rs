//! Table lookups for unary nonlinearities (quantization spec 3): int8 → int8 through a 256-entry
//! table, int16 → int16 through a 513-entry table with linear interpolation.
//!
//! # int8 (exact definition)
//!
//! `out = table[x + 128]`. The table ([`build_lut_s8`]) holds, for every input code `q`,
//! `clamp(round_half_away(f(s_in · (q − z_in)) / s_out) + z_out, -128, 127)`.
//!
//! # int16 with interpolation (exact definition, TFLite's int16 LUT scheme)
//!
//! The table has 513 nodes over the full int16 range, node `j` standing for the input
//! `−32768 + 128·j` (node 512 stands for 32768, one past `i16::MAX`, and closes the last segment).
//! For an input `x`, in i32:
//!
//! ```text
//! u     = x + 32768                  in [0, 65535]
//! i     = u >> 7                     in [0, 511]      (= 256 + (x >> 7))
//! frac  = u & 127                    in [0, 127]      (= x & 127)
//! d     = t[i + 1] − t[i]            in [-65535, 65535]
//! y     = t[i] + ((d · frac + 64) >> 7)               (arithmetic shift)
//! ```
//!
//! `(d · frac + 64) >> 7 = ⌊d · frac / 128 + 1/2⌋`: the interpolated offset rounded to nearest,
//! ties toward +infinity, the same tie rule as spec 2. `|d · frac| ≤ 65535 · 127 < 2^23`, so nothing
//! overflows, and the rounded offset lies between 0 and `d` (inclusive), so `y` lies between
//! `t[i]` and `t[i + 1]` and always fits an i16: no clamp is needed. At a node (`frac = 0`) the
//! output is exactly `t[i]`. (TFLite computes `d` in int16, which can wrap for steep tables;
//! here `d` is an i32.)
//!
//! The builder ([`build_lut_s16_interp`]) samples the function at the nodes only (no mid-point
//! correction), so the output at every node input is the correctly rounded value. Away from the
//! nodes, the error against `f(real) / s_out + z_out`, in output steps, is at most
//! `1/2 (node rounding) + 1/2 (interpolation rounding) + h² · max|f''| / (8 · s_out)` with
//! `h = 128 · s_in` the node spacing in real units, plus the clamp where `f` leaves the int16 range.

use core::ops::Range;

use crate::kernels::check_part;
use crate::kernels::{check_len, check_scratch, Buffer, ElementwiseShape, KernelError};

/// Entries of an int8 table: one per input code.
pub const LUT_S8_LEN: usize = 256;

/// Entries of an int16 interpolation table: 512 segments of 128 codes, plus the closing node.
pub const LUT_S16_LEN: usize = 513;

/// Scratch bytes [`lut_s8`] and [`lut_s16_interp`] need: 0.
pub fn scratch_bytes(_shape: &ElementwiseShape) -> usize {
    0
}

/// `output[i] = table[input[i] + 128]`. `input` and `output` hold `shape.len` elements each.
///
/// The same as [`lut_s8_part`] on all elements (the part `0..shape.len`).
pub fn lut_s8(
    shape: &ElementwiseShape,
    table: &[i8; LUT_S8_LEN],
    input: &[i8],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    lut_s8_part(shape, table, input, 0..shape.len, output, scratch)
}

/// The checks of every elementwise kernel computing the elements `range` of its output into a
/// part of `out_len` elements, with `scratch = (required, passed)` bytes, in this order: the shape,
/// the length of each input (`inputs`, in order), the part (inside `0..shape.len`, an empty part is
/// accepted), the part's length and the scratch. A call of the full kernel is the part
/// `0..shape.len`, for which these are the full kernel's checks in its order.
pub(crate) fn check_elementwise_part(
    shape: &ElementwiseShape,
    inputs: &[(Buffer, usize)],
    range: &Range<usize>,
    out_len: usize,
    scratch: (usize, usize),
) -> Result<(), KernelError> {
    shape.check()?;
    for &(buffer, len) in inputs {
        check_len(buffer, shape.len, len)?;
    }
    check_part(range, shape.len)?;
    check_len(Buffer::Output, range.len(), out_len)?;
    check_scratch(scratch.0, scratch.1)
}

/// Elements `range` of [`lut_s8`]'s output into `out_part` (`range.len()` elements), `input` the
/// whole input: the bytes `lut_s8` writes to `output[range]`. All arguments are checked first
/// ([`KernelError::PartRange`] for a part outside `0..shape.len`; an empty part writes nothing).
pub fn lut_s8_part(
    shape: &ElementwiseShape,
    table: &[i8; LUT_S8_LEN],
    input: &[i8],
    range: Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    check_elementwise_part(
        shape,
        &[(Buffer::Input, input.len())],
        &range,
        out_part.len(),
        (scratch_bytes(shape), scratch.len()),
    )?;
    for (out, &x) in out_part.iter_mut().zip(&input[range]) {
        *out = table[(x as i32 + 128) as usize];
    }
    Ok(())
}

/// One int16 lookup with interpolation, exactly as in the [module documentation](self).
#[inline]
pub fn lut_s16_interp_one(table: &[i16; LUT_S16_LEN], x: i16) -> i16 {
    let u = x as i32 + 32768;
    let i = (u >> 7) as usize;
    let frac = u & 127;
    let base = table[i] as i32;
    let d = table[i + 1] as i32 - base;
    // Between t[i] and t[i + 1]: fits an i16 (module documentation).
    (base + ((d * frac + 64) >> 7)) as i16
}

/// `output[i] = lut_s16_interp_one(table, input[i])`. `input` and `output` hold `shape.len`
/// elements each.
pub fn lut_s16_interp(
    shape: &ElementwiseShape,
    table: &[i16; LUT_S16_LEN],
    input: &[i16],
    output: &mut [i16],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    shape.check()?;
    check_len(Buffer::Input, shape.len, input.len())?;
    check_len(Buffer::Output, shape.len, output.len())?;
    check_scratch(scratch_bytes(shape), scratch.len())?;
    for (out, &x) in output.iter_mut().zip(input) {
        *out = lut_s16_interp_one(table, x);
    }
    Ok(())
}

/// Offline: `clamp(round_half_away(real / s_out) + z_out, lo, hi)`; NaN gives `clamp(z_out, lo, hi)`.
fn quantize_sample(real: f64, s_out: f64, z_out: i32, lo: i32, hi: i32) -> i32 {
    let v = libm::round(real / s_out) + z_out as f64;
    if v.is_nan() {
        return z_out.clamp(lo, hi);
    }
    // Clamp in f64 first: infinities and huge values saturate.
    let v = if v < lo as f64 {
        lo as f64
    } else if v > hi as f64 {
        hi as f64
    } else {
        v
    };
    v as i32
}

/// Offline (converter side, f64): the int8 table of `f` for input `real = s_in · (q − z_in)` and
/// output `real = s_out · (q − z_out)`. Entry `q + 128` is
/// `clamp(round(f(s_in · (q − z_in)) / s_out) + z_out, -128, 127)`, rounding half away from zero; a
/// NaN result maps to `z_out` (clamped). `s_out` should be finite and positive.
pub fn build_lut_s8(f: impl Fn(f64) -> f64, s_in: f64, z_in: i32, s_out: f64, z_out: i32) -> [i8; LUT_S8_LEN] {
    let mut table = [0i8; LUT_S8_LEN];
    for (k, t) in table.iter_mut().enumerate() {
        let q = k as i32 - 128;
        let real = f(s_in * (q as f64 - z_in as f64));
        *t = quantize_sample(real, s_out, z_out, i8::MIN as i32, i8::MAX as i32) as i8;
    }
    table
}

/// Offline (converter side, f64): the int16 interpolation table of `f` for input
/// `real = s_in · (q − z_in)` and output `real = s_out · (q − z_out)` (int16 tensors are
/// symmetric, spec 1: pass zero points 0). Node `j` is
/// `clamp(round(f(s_in · (−32768 + 128·j − z_in)) / s_out) + z_out, -32768, 32767)`, rounding half
/// away from zero; a NaN result maps to `z_out` (clamped). `s_out` should be finite and positive.
pub fn build_lut_s16_interp(
    f: impl Fn(f64) -> f64,
    s_in: f64,
    z_in: i32,
    s_out: f64,
    z_out: i32,
) -> [i16; LUT_S16_LEN] {
    let mut table = [0i16; LUT_S16_LEN];
    for (j, t) in table.iter_mut().enumerate() {
        let q = -32768 + 128 * j as i32;
        let real = f(s_in * (q as f64 - z_in as f64));
        *t = quantize_sample(real, s_out, z_out, i16::MIN as i32, i16::MAX as i32) as i16;
    }
    table
}
