//! Data movement and resampling of int8 NHWC activations: requantization copies, channel concat
//! and slice, padding, crop, pixel shuffle, bilinear resize and adaptive average pool.
//!
//! # Requantization (exact definition)
//!
//! With `m = s_in / s_out` stored as a [`Multiplier`] and spec 2's one rounding mode
//! ([`requantize`], [`scale_rounded`], ties toward +inf):
//!
//! ```text
//! requantize_s8_s8:   out = requantize(x − z_in, m, z_out, −128, 127)          int8 → int8
//! requantize_s16_s8:  out = requantize(x, m, z_out, −128, 127)                 int16 (s·q or Q15) → int8
//! requantize_s8_s16:  out = sat16(scale_rounded(x − z_in, m))                  int8 → int16 symmetric
//! ```
//!
//! `|x − z_in| ≤ 255` and `|x| ≤ 32768` fit the i32 accumulator; [`scale_rounded`] is exact for
//! every i32 and valid multiplier, so nothing overflows. The same int8 → int8 rule is used by
//! [`concat_channels_s8`] and [`slice_channels_s8`] when an input has its own parameters.
//!
//! # Pure movement
//!
//! [`concat_channels_s8`] (without requantization), [`slice_channels_s8`] (without requantization),
//! [`pad_bottom_right_s8`], [`crop_s8`] and [`pixel_shuffle_s8`] copy codes: input and output share
//! scale and zero point. Padding writes the code `z` (real 0). Pixel shuffle is PyTorch's
//! `PixelShuffle(f)`, in CHW terms `out[c][f·h + i][f·w + j] = in[f²·c + f·i + j][h][w]`; in NHWC:
//!
//! ```text
//! out[((f·h + i)·(f·W) + f·w + j)·C_out + c] = in[(h·W + w)·C_in + f²·c + f·i + j],   C_in = f²·C_out
//! ```
//!
//! # Bilinear resize, align_corners = False (exact definition)
//!
//! Per axis, for output index `d`, input size `I` and output size `O` ([`resize_tap`]), the exact
//! rational form of PyTorch's `src = max((d + 0.5)·I/O − 0.5, 0)`:
//!
//! ```text
//! num = max((2d + 1)·I − O, 0);   i0 = num / (2O);   rem = num % (2O);   i1 = min(i0 + 1, I − 1)
//! w1 = (rem·2^15 + O) / (2O)      (the fraction rem / (2O) in Q15, rounded half up)
//! w0 = 2^15 − w1
//! ```
//!
//! and, per channel, with one final rounding (i64, arithmetic shift, ties toward +inf):
//!
//! ```text
//! acc = wy0·(wx0·x[y0][x0] + wx1·x[y0][x1]) + wy1·(wx0·x[y1][x0] + wx1·x[y1][x1])
//! out = (acc + 2^29) >> 30
//! ```
//!
//! Because `wy0 + wy1 = wx0 + wx1 = 2^15`, the four weights sum to exactly `2^30`, so this equals
//! `z + ((Σ w·(x − z)) + 2^29) >> 30` for every zero point `z`: interpolating the codes or the
//! zero-point-free values `x − z` gives the same bits, and the kernel needs no quantization
//! parameter (output scale and zero point are the input's). The result is a convex combination of
//! four codes rounded to an integer, so it lies between the smallest and largest of them and needs
//! no clamp. Terms are at most `2^30 · 128 < 2^38`. Indices and weights are recomputed per output
//! row and pixel: no tables, no scratch.
//!
//! # Adaptive average pool (exact definition)
//!
//! PyTorch's bins ([`adaptive_bin`]) along each axis, input size `n`, output size `s`:
//! `[floor(i·n/s), ceil((i + 1)·n/s))`, never empty. With `count` the window's taps and
//! `sum = Σ (x − z)`:
//!
//! ```text
//! out = z + floor((2·sum + count) / (2·count))        (Euclidean floor: round half up, also for sum < 0)
//! ```
//!
//! As for the resize, `z` cancels exactly (`z·count` is a multiple of `count`), so the kernel computes
//! `floor((2·Σx + count) / (2·count))` on the codes and needs no parameter. The mean of codes lies
//! between their min and max, so no clamp is needed. `|Σx| ≤ 128·count` and `count ≤ in_h·in_w`
//! fit an i64.
//!
//! # Limits
//!
//! Resize and adaptive pool dimensions are at most [`MAX_RESAMPLE_DIM`] (`2^24`), so every index
//! product above fits a u64 with room to spare.

use core::ops::Range;

use crate::kernels::check_part;
use crate::kernels::reference::lut::check_elementwise_part;
use crate::kernels::{
    check_len, check_scratch, check_zero_point, checked_len, nonzero, Buffer, Dim, ElementwiseShape, KernelError,
    Operand, I8_MAX, I8_MIN,
};
use crate::quant::{requantize, scale_rounded, Multiplier, MultiplierError};

/// Largest input or output height/width of [`resize_bilinear_s8`] and [`adaptive_avg_pool_s8`].
pub const MAX_RESAMPLE_DIM: usize = 1 << 24;

/// Q15 one: the sum `w0 + w1` of a resize tap's weights.
pub const RESIZE_ONE: i32 = 1 << 15;

/// Scratch bytes every kernel of this module needs, whatever its shape: 0.
pub fn scratch_bytes<S>(_shape: &S) -> usize {
    0
}

/// Offline check of a real scale: finite and positive.
fn check_scale(s: f64) -> Result<(), MultiplierError> {
    if s.is_finite() && s > 0.0 {
        Ok(())
    } else {
        Err(MultiplierError::NotFiniteOrNegative(s))
    }
}

fn check_multiplier(operand: Operand, m: Multiplier) -> Result<(), KernelError> {
    if m.is_valid() {
        Ok(())
    } else {
        Err(KernelError::InvalidMultiplier { operand, index: 0 })
    }
}

/// Saturates an i64 to the int16 range.
#[inline]
fn sat16(v: i64) -> i16 {
    v.clamp(i16::MIN as i64, i16::MAX as i64) as i16
}

// ---------------------------------------------------------------------------------------------
// Requantization copies

/// Parameters of an int8 → int8 requantization: `out = requantize(x − z_in, m, z_out, −128, 127)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RequantS8Params {
    /// Input zero point `z_in`, in `[-128, 127]`.
    pub input_zero_point: i32,
    /// Output zero point `z_out`, in `[-128, 127]`.
    pub output_zero_point: i32,
    /// `m = s_in / s_out`.
    pub multiplier: Multiplier,
}

impl RequantS8Params {
    /// Offline (converter side, f64): parameters for input `real = s_in·(q − z_in)` and output
    /// `real = s_out·(q − z_out)`. Scales must be finite and positive; zero points are checked by
    /// the kernel.
    pub fn from_scales(s_in: f64, z_in: i32, s_out: f64, z_out: i32) -> Result<Self, MultiplierError> {
        check_scale(s_in)?;
        check_scale(s_out)?;
        Ok(Self {
            input_zero_point: z_in,
            output_zero_point: z_out,
            multiplier: Multiplier::from_real(s_in / s_out)?,
        })
    }

    /// Checks zero points and the multiplier.
    pub fn check(&self) -> Result<(), KernelError> {
        check_zero_point(Operand::Input, self.input_zero_point)?;
        check_zero_point(Operand::Output, self.output_zero_point)?;
        check_multiplier(Operand::Output, self.multiplier)
    }

    /// One element (parameters must have passed [`RequantS8Params::check`]).
    #[inline]
    pub fn apply(&self, x: i8) -> i8 {
        requantize(
            x as i32 - self.input_zero_point,
            self.multiplier,
            self.output_zero_point,
            I8_MIN,
            I8_MAX,
        ) as i8
    }
}

/// Parameters of an int16 → int8 requantization: `out = requantize(x, m, z_out, −128, 127)` for an
/// int16 input with `real = s_in·q` (symmetric int16, or Q15 with `s_in = 2^-15`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RequantS16S8Params {
    /// Output zero point `z_out`, in `[-128, 127]`.
    pub output_zero_point: i32,
    /// `m = s_in / s_out`.
    pub multiplier: Multiplier,
}

impl RequantS16S8Params {
    /// Offline (converter side, f64): parameters for input `real = s_in·q` (pass `2^-15` for Q15)
    /// and output `real = s_out·(q − z_out)`. Scales must be finite and positive.
    pub fn from_scales(s_in: f64, s_out: f64, z_out: i32) -> Result<Self, MultiplierError> {
        check_scale(s_in)?;
        check_scale(s_out)?;
        Ok(Self {
            output_zero_point: z_out,
            multiplier: Multiplier::from_real(s_in / s_out)?,
        })
    }

    /// Checks the zero point and the multiplier.
    pub fn check(&self) -> Result<(), KernelError> {
        check_zero_point(Operand::Output, self.output_zero_point)?;
        check_multiplier(Operand::Output, self.multiplier)
    }
}

/// Parameters of an int8 → int16 requantization: `out = sat16(scale_rounded(x − z_in, m))` for an
/// int16 output with `real = s_out·q` (symmetric).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RequantS8S16Params {
    /// Input zero point `z_in`, in `[-128, 127]`.
    pub input_zero_point: i32,
    /// `m = s_in / s_out`.
    pub multiplier: Multiplier,
}

impl RequantS8S16Params {
    /// Offline (converter side, f64): parameters for input `real = s_in·(q − z_in)` and output
    /// `real = s_out·q` (pass `2^-15` for Q15). Scales must be finite and positive.
    pub fn from_scales(s_in: f64, z_in: i32, s_out: f64) -> Result<Self, MultiplierError> {
        check_scale(s_in)?;
        check_scale(s_out)?;
        Ok(Self {
            input_zero_point: z_in,
            multiplier: Multiplier::from_real(s_in / s_out)?,
        })
    }

    /// Checks the zero point and the multiplier.
    pub fn check(&self) -> Result<(), KernelError> {
        check_zero_point(Operand::Input, self.input_zero_point)?;
        check_multiplier(Operand::Output, self.multiplier)
    }
}

/// int8 → int8 with another scale and zero point (see the [module documentation](self)).
/// `input` and `output` hold `shape.len` elements each.
///
/// The same as [`requantize_s8_s8_part`] on all elements (the part `0..shape.len`).
pub fn requantize_s8_s8(
    shape: &ElementwiseShape,
    params: &RequantS8Params,
    input: &[i8],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    requantize_s8_s8_part(shape, params, input, 0..shape.len, output, scratch)
}

/// The checks of [`requantize_s8_s8_part`] (and of every implementation of it), in its order:
/// those of every elementwise part, then the parameters.
pub(crate) fn check_requantize_s8_s8_part(
    shape: &ElementwiseShape,
    params: &RequantS8Params,
    input_len: usize,
    range: &Range<usize>,
    out_len: usize,
    scratch: (usize, usize),
) -> Result<(), KernelError> {
    check_elementwise_part(shape, &[(Buffer::Input, input_len)], range, out_len, scratch)?;
    params.check()
}

/// Elements `range` of [`requantize_s8_s8`]'s output into `out_part` (`range.len()` elements),
/// `input` the whole input: the bytes `requantize_s8_s8` writes to `output[range]`. All arguments
/// are checked first ([`KernelError::PartRange`] for a part outside `0..shape.len`; an empty part
/// writes nothing).
pub fn requantize_s8_s8_part(
    shape: &ElementwiseShape,
    params: &RequantS8Params,
    input: &[i8],
    range: Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    check_requantize_s8_s8_part(
        shape,
        params,
        input.len(),
        &range,
        out_part.len(),
        (scratch_bytes(shape), scratch.len()),
    )?;
    for (o, &x) in out_part.iter_mut().zip(&input[range]) {
        *o = params.apply(x);
    }
    Ok(())
}

/// int16 (symmetric or Q15) → int8 (see the [module documentation](self)). `input` and `output`
/// hold `shape.len` elements each.
///
/// The same as [`requantize_s16_s8_part`] on all elements (the part `0..shape.len`).
pub fn requantize_s16_s8(
    shape: &ElementwiseShape,
    params: &RequantS16S8Params,
    input: &[i16],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    requantize_s16_s8_part(shape, params, input, 0..shape.len, output, scratch)
}

/// The checks of [`requantize_s16_s8_part`] (and of every implementation of it), in its order:
/// those of every elementwise part, then the parameters.
pub(crate) fn check_requantize_s16_s8_part(
    shape: &ElementwiseShape,
    params: &RequantS16S8Params,
    input_len: usize,
    range: &Range<usize>,
    out_len: usize,
    scratch: (usize, usize),
) -> Result<(), KernelError> {
    check_elementwise_part(shape, &[(Buffer::Input, input_len)], range, out_len, scratch)?;
    params.check()
}

/// Elements `range` of [`requantize_s16_s8`]'s output into `out_part` (`range.len()` elements),
/// `input` the whole input: the bytes `requantize_s16_s8` writes to `output[range]`. All arguments
/// are checked first ([`KernelError::PartRange`] for a part outside `0..shape.len`; an empty part
/// writes nothing).
pub fn requantize_s16_s8_part(
    shape: &ElementwiseShape,
    params: &RequantS16S8Params,
    input: &[i16],
    range: Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    check_requantize_s16_s8_part(
        shape,
        params,
        input.len(),
        &range,
        out_part.len(),
        (scratch_bytes(shape), scratch.len()),
    )?;
    for (o, &x) in out_part.iter_mut().zip(&input[range]) {
        *o = requantize(x as i32, params.multiplier, params.output_zero_point, I8_MIN, I8_MAX) as i8;
    }
    Ok(())
}

/// int8 → int16 symmetric (see the [module documentation](self)). `input` and `output` hold
/// `shape.len` elements each.
pub fn requantize_s8_s16(
    shape: &ElementwiseShape,
    params: &RequantS8S16Params,
    input: &[i8],
    output: &mut [i16],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    shape.check()?;
    check_len(Buffer::Input, shape.len, input.len())?;
    check_len(Buffer::Output, shape.len, output.len())?;
    check_scratch(scratch_bytes(shape), scratch.len())?;
    params.check()?;
    for (o, &x) in output.iter_mut().zip(input) {
        *o = sat16(scale_rounded(x as i32 - params.input_zero_point, params.multiplier));
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Channel concat and slice

/// The spatial shape shared by every input and the output of [`concat_channels_s8`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConcatShape {
    /// Height of every input and of the output.
    pub h: usize,
    /// Width of every input and of the output.
    pub w: usize,
}

/// One input of [`concat_channels_s8`].
#[derive(Clone, Copy, Debug)]
pub struct ConcatInput<'a> {
    /// `[h][w][channels]` codes.
    pub data: &'a [i8],
    /// Channels of this input (at least 1).
    pub channels: usize,
    /// `None`: the input has the output's scale and zero point (the codes are copied); `Some`:
    /// each code is requantized to the output's parameters ([`RequantS8Params::apply`]).
    pub requant: Option<RequantS8Params>,
}

/// Concatenation along C of NHWC inputs: `output` is `[h][w][Σ channels]`, input `k` filling the
/// channels after those of inputs `0..k`. Each input is copied or requantized (see
/// [`ConcatInput::requant`]).
///
/// The same as [`concat_channels_s8_part`] on all pixels (the part `0..h·w`).
pub fn concat_channels_s8(
    shape: &ConcatShape,
    inputs: &[ConcatInput<'_>],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    // `h · w` is checked again (with the same error) by the part; here it only names the part.
    let pixels = shape.h.checked_mul(shape.w).unwrap_or(0);
    concat_channels_s8_part(shape, inputs, 0..pixels, output, scratch)
}

/// The checks of [`concat_channels_s8_part`] (and of every implementation of it), in its order:
/// those of [`concat_channels_s8`], the part (pixels inside `0..h·w`) checked just before the
/// output length, which is `pixels.len() · Σ channels`. Returns the output channels `Σ channels`.
pub(crate) fn check_concat_part(
    shape: &ConcatShape,
    inputs: &[ConcatInput<'_>],
    pixels_part: &Range<usize>,
    out_len: usize,
    scratch: (usize, usize),
) -> Result<usize, KernelError> {
    nonzero(shape.h, Dim::InputHeight)?;
    nonzero(shape.w, Dim::InputWidth)?;
    let pixels = checked_len(Buffer::Output, &[shape.h, shape.w])?;
    let mut out_c = 0usize;
    for input in inputs {
        nonzero(input.channels, Dim::InputChannels)?;
        check_len(
            Buffer::Input,
            checked_len(Buffer::Input, &[pixels, input.channels])?,
            input.data.len(),
        )?;
        if let Some(r) = &input.requant {
            r.check()?;
        }
        out_c = out_c
            .checked_add(input.channels)
            .ok_or(KernelError::LengthOverflow(Buffer::Output))?;
    }
    nonzero(out_c, Dim::OutputChannels)?;
    checked_len(Buffer::Output, &[pixels, out_c])?;
    check_part(pixels_part, pixels)?;
    // At most `pixels · out_c`, which fits (checked above).
    check_len(Buffer::Output, pixels_part.len() * out_c, out_len)?;
    check_scratch(scratch.0, scratch.1)?;
    Ok(out_c)
}

/// Pixels `pixels` (flat `y · w + x`) of [`concat_channels_s8`]'s output into `out_part`
/// (`pixels.len() · Σ channels` codes), the inputs whole: the bytes `concat_channels_s8` writes to
/// `output[pixels.start · Σ channels .. pixels.end · Σ channels]`. All arguments are checked first
/// ([`KernelError::PartRange`] for a part outside `0..h·w`; an empty part writes nothing).
pub fn concat_channels_s8_part(
    shape: &ConcatShape,
    inputs: &[ConcatInput<'_>],
    pixels: Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let out_c = check_concat_part(
        shape,
        inputs,
        &pixels,
        out_part.len(),
        (scratch_bytes(shape), scratch.len()),
    )?;
    for (p, out_pixel) in pixels.zip(out_part.chunks_exact_mut(out_c)) {
        let mut offset = 0;
        for input in inputs {
            let c = input.channels;
            let src = &input.data[p * c..][..c];
            let dst = &mut out_pixel[offset..][..c];
            match &input.requant {
                None => dst.copy_from_slice(src),
                Some(r) => {
                    for (o, &x) in dst.iter_mut().zip(src) {
                        *o = r.apply(x);
                    }
                }
            }
            offset += c;
        }
    }
    Ok(())
}

/// Shape of [`slice_channels_s8`]: channels `start .. start + len` of an `[in_h][in_w][channels]`
/// map.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SliceShape {
    /// Height.
    pub in_h: usize,
    /// Width.
    pub in_w: usize,
    /// Input channels.
    pub channels: usize,
    /// First channel taken.
    pub start: usize,
    /// Channels taken (the output's channels), at least 1, with `start + len ≤ channels`.
    pub len: usize,
}

/// Channel slice: `output[p][c] = input[p][start + c]` for `c < len`, copied (`requant = None`) or
/// requantized ([`RequantS8Params::apply`]). `output` is `[in_h][in_w][len]`.
///
/// The same as [`slice_channels_s8_part`] on all pixels (the part `0..in_h·in_w`).
pub fn slice_channels_s8(
    shape: &SliceShape,
    requant: Option<&RequantS8Params>,
    input: &[i8],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    // `in_h · in_w` is checked (with the same errors) by the part; here it only names the part.
    let pixels = shape.in_h.checked_mul(shape.in_w).unwrap_or(0);
    slice_channels_s8_part(shape, requant, input, 0..pixels, output, scratch)
}

/// The checks of [`slice_channels_s8_part`] (and of every implementation of it), in its order:
/// those of [`slice_channels_s8`], the part (pixels inside `0..in_h·in_w`) checked just before the
/// output length, which is `pixels.len() · len`.
pub(crate) fn check_slice_part(
    shape: &SliceShape,
    requant: Option<&RequantS8Params>,
    input_len: usize,
    pixels_part: &Range<usize>,
    out_len: usize,
    scratch: (usize, usize),
) -> Result<(), KernelError> {
    let &SliceShape {
        in_h,
        in_w,
        channels,
        start,
        len,
    } = shape;
    nonzero(in_h, Dim::InputHeight)?;
    nonzero(in_w, Dim::InputWidth)?;
    nonzero(channels, Dim::InputChannels)?;
    nonzero(len, Dim::OutputChannels)?;
    let max = channels.saturating_sub(start);
    if len > max {
        return Err(KernelError::DimensionTooLarge {
            dim: Dim::OutputChannels,
            max,
        });
    }
    check_len(
        Buffer::Input,
        checked_len(Buffer::Input, &[in_h, in_w, channels])?,
        input_len,
    )?;
    checked_len(Buffer::Output, &[in_h, in_w, len])?;
    // `in_h · in_w · len` fits (checked above), so do `in_h · in_w` and `pixels_part.len() · len`.
    check_part(pixels_part, in_h * in_w)?;
    check_len(Buffer::Output, pixels_part.len() * len, out_len)?;
    check_scratch(scratch.0, scratch.1)?;
    if let Some(r) = requant {
        r.check()?;
    }
    Ok(())
}

/// Pixels `pixels` (flat `y · in_w + x`) of [`slice_channels_s8`]'s output into `out_part`
/// (`pixels.len() · len` codes), `input` whole: the bytes `slice_channels_s8` writes to
/// `output[pixels.start · len .. pixels.end · len]`. All arguments are checked first
/// ([`KernelError::PartRange`] for a part outside `0..in_h·in_w`; an empty part writes nothing).
pub fn slice_channels_s8_part(
    shape: &SliceShape,
    requant: Option<&RequantS8Params>,
    input: &[i8],
    pixels: Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    check_slice_part(
        shape,
        requant,
        input.len(),
        &pixels,
        out_part.len(),
        (scratch_bytes(shape), scratch.len()),
    )?;
    let &SliceShape {
        channels, start, len, ..
    } = shape;
    let in_pixels = &input[pixels.start * channels..pixels.end * channels];
    for (out_pixel, in_pixel) in out_part.chunks_exact_mut(len).zip(in_pixels.chunks_exact(channels)) {
        let src = &in_pixel[start..][..len];
        match requant {
            None => out_pixel.copy_from_slice(src),
            Some(r) => {
                for (o, &x) in out_pixel.iter_mut().zip(src) {
                    *o = r.apply(x);
                }
            }
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Pad, crop, pixel shuffle

/// Shape of [`pad_bottom_right_s8`]: an `[in_h][in_w][channels]` map padded to
/// `[in_h + pad_bottom][in_w + pad_right][channels]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PadShape {
    /// Input height.
    pub in_h: usize,
    /// Input width.
    pub in_w: usize,
    /// Channels.
    pub channels: usize,
    /// Rows added below.
    pub pad_bottom: usize,
    /// Columns added on the right.
    pub pad_right: usize,
}

impl PadShape {
    /// `(out_h, out_w) = (in_h + pad_bottom, in_w + pad_right)`.
    pub fn output_dims(&self) -> Result<(usize, usize), KernelError> {
        nonzero(self.in_h, Dim::InputHeight)?;
        nonzero(self.in_w, Dim::InputWidth)?;
        nonzero(self.channels, Dim::InputChannels)?;
        let out_h = self
            .in_h
            .checked_add(self.pad_bottom)
            .ok_or(KernelError::DimensionOverflow(Dim::InputHeight))?;
        let out_w = self
            .in_w
            .checked_add(self.pad_right)
            .ok_or(KernelError::DimensionOverflow(Dim::InputWidth))?;
        Ok((out_h, out_w))
    }
}

/// Pads below and on the right with the code `zero_point` (real 0): `output[y][x] = input[y][x]`
/// inside the input, `zero_point` elsewhere. Same scale and zero point in and out.
pub fn pad_bottom_right_s8(
    shape: &PadShape,
    zero_point: i32,
    input: &[i8],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let (out_h, out_w) = shape.output_dims()?;
    let &PadShape {
        in_h, in_w, channels, ..
    } = shape;
    check_len(
        Buffer::Input,
        checked_len(Buffer::Input, &[in_h, in_w, channels])?,
        input.len(),
    )?;
    check_len(
        Buffer::Output,
        checked_len(Buffer::Output, &[out_h, out_w, channels])?,
        output.len(),
    )?;
    check_scratch(scratch_bytes(shape), scratch.len())?;
    check_zero_point(Operand::Input, zero_point)?;
    let row_in = in_w * channels;
    for (y, out_row) in output.chunks_exact_mut(out_w * channels).enumerate() {
        if y < in_h {
            out_row[..row_in].copy_from_slice(&input[y * row_in..][..row_in]);
            out_row[row_in..].fill(zero_point as i8);
        } else {
            out_row.fill(zero_point as i8);
        }
    }
    Ok(())
}

/// Shape of [`crop_s8`]: the `[out_h][out_w]` window at `(top, left)` of an `[in_h][in_w][channels]`
/// map.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CropShape {
    /// Input height.
    pub in_h: usize,
    /// Input width.
    pub in_w: usize,
    /// Channels.
    pub channels: usize,
    /// First input row kept.
    pub top: usize,
    /// First input column kept.
    pub left: usize,
    /// Rows kept, at least 1, with `top + out_h ≤ in_h`.
    pub out_h: usize,
    /// Columns kept, at least 1, with `left + out_w ≤ in_w`.
    pub out_w: usize,
}

/// Crop: `output[y][x] = input[top + y][left + x]`. Same scale and zero point in and out.
pub fn crop_s8(shape: &CropShape, input: &[i8], output: &mut [i8], scratch: &mut [u8]) -> Result<(), KernelError> {
    let &CropShape {
        in_h,
        in_w,
        channels,
        top,
        left,
        out_h,
        out_w,
    } = shape;
    nonzero(in_h, Dim::InputHeight)?;
    nonzero(in_w, Dim::InputWidth)?;
    nonzero(channels, Dim::InputChannels)?;
    nonzero(out_h, Dim::OutputHeight)?;
    nonzero(out_w, Dim::OutputWidth)?;
    for (dim, size, offset, out) in [
        (Dim::OutputHeight, in_h, top, out_h),
        (Dim::OutputWidth, in_w, left, out_w),
    ] {
        let max = size.saturating_sub(offset);
        if out > max {
            return Err(KernelError::DimensionTooLarge { dim, max });
        }
    }
    check_len(
        Buffer::Input,
        checked_len(Buffer::Input, &[in_h, in_w, channels])?,
        input.len(),
    )?;
    check_len(
        Buffer::Output,
        checked_len(Buffer::Output, &[out_h, out_w, channels])?,
        output.len(),
    )?;
    check_scratch(scratch_bytes(shape), scratch.len())?;
    let row = out_w * channels;
    for (y, out_row) in output.chunks_exact_mut(row).enumerate() {
        out_row.copy_from_slice(&input[((top + y) * in_w + left) * channels..][..row]);
    }
    Ok(())
}

/// Shape of [`pixel_shuffle_s8`]: `[in_h][in_w][in_c]` to `[f·in_h][f·in_w][in_c / f²]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PixelShuffleShape {
    /// Input height.
    pub in_h: usize,
    /// Input width.
    pub in_w: usize,
    /// Input channels, a multiple of `factor²`.
    pub in_c: usize,
    /// Upscale factor `f` (≥ 1).
    pub factor: usize,
}

impl PixelShuffleShape {
    /// `(out_h, out_w, out_c) = (f·in_h, f·in_w, in_c / f²)`.
    pub fn output_dims(&self) -> Result<(usize, usize, usize), KernelError> {
        nonzero(self.in_h, Dim::InputHeight)?;
        nonzero(self.in_w, Dim::InputWidth)?;
        nonzero(self.in_c, Dim::InputChannels)?;
        nonzero(self.factor, Dim::Factor)?;
        let f2 = self
            .factor
            .checked_mul(self.factor)
            .ok_or(KernelError::DimensionOverflow(Dim::Factor))?;
        if !self.in_c.is_multiple_of(f2) {
            return Err(KernelError::NotDivisible {
                dim: Dim::InputChannels,
                divisor: f2,
            });
        }
        let out_h = self
            .in_h
            .checked_mul(self.factor)
            .ok_or(KernelError::DimensionOverflow(Dim::InputHeight))?;
        let out_w = self
            .in_w
            .checked_mul(self.factor)
            .ok_or(KernelError::DimensionOverflow(Dim::InputWidth))?;
        Ok((out_h, out_w, self.in_c / f2))
    }
}

/// PyTorch `PixelShuffle(f)` in NHWC (index map in the [module documentation](self)). Same scale
/// and zero point in and out.
pub fn pixel_shuffle_s8(
    shape: &PixelShuffleShape,
    input: &[i8],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let (out_h, out_w, out_c) = shape.output_dims()?;
    let &PixelShuffleShape {
        in_h,
        in_w,
        in_c,
        factor: f,
    } = shape;
    check_len(
        Buffer::Input,
        checked_len(Buffer::Input, &[in_h, in_w, in_c])?,
        input.len(),
    )?;
    check_len(
        Buffer::Output,
        checked_len(Buffer::Output, &[out_h, out_w, out_c])?,
        output.len(),
    )?;
    check_scratch(scratch_bytes(shape), scratch.len())?;
    for (oy, out_row) in output.chunks_exact_mut(out_w * out_c).enumerate() {
        let (h, i) = (oy / f, oy % f);
        for (ox, out_pixel) in out_row.chunks_exact_mut(out_c).enumerate() {
            let (w, j) = (ox / f, ox % f);
            let in_pixel = &input[(h * in_w + w) * in_c..][..in_c];
            for (c, o) in out_pixel.iter_mut().enumerate() {
                *o = in_pixel[(c * f + i) * f + j];
            }
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Bilinear resize

/// The two input taps of one output index of a bilinear resize, weights in Q15
/// (`w0 + w1 = 2^15`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ResizeTap {
    /// Lower input index.
    pub i0: usize,
    /// Upper input index, `min(i0 + 1, I − 1)`.
    pub i1: usize,
    /// Weight of `i0`.
    pub w0: i32,
    /// Weight of `i1`.
    pub w1: i32,
}

/// The tap of output index `d` for input size `input` and output size `output` (align_corners =
/// False, exact integer form in the [module documentation](self)). Requires
/// `1 ≤ input, output ≤ MAX_RESAMPLE_DIM` and `d < output` (checked by the kernel; out of range
/// arguments give an unspecified but panic-free tap).
pub fn resize_tap(d: usize, input: usize, output: usize) -> ResizeTap {
    let o = output.clamp(1, MAX_RESAMPLE_DIM) as u64;
    let i = input.clamp(1, MAX_RESAMPLE_DIM) as u64;
    let d = (d as u64).min(o - 1);
    let num = ((2 * d + 1) * i).saturating_sub(o);
    let i0 = (num / (2 * o)).min(i - 1);
    let rem = num % (2 * o);
    let i1 = (i0 + 1).min(i - 1);
    let w1 = ((rem << 15) + o) / (2 * o);
    ResizeTap {
        i0: i0 as usize,
        i1: i1 as usize,
        w0: RESIZE_ONE - w1 as i32,
        w1: w1 as i32,
    }
}

/// Shape of a resampling kernel ([`resize_bilinear_s8`], [`adaptive_avg_pool_s8`]):
/// `[in_h][in_w][channels]` to `[out_h][out_w][channels]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ResampleShape {
    /// Input height.
    pub in_h: usize,
    /// Input width.
    pub in_w: usize,
    /// Channels.
    pub channels: usize,
    /// Output height.
    pub out_h: usize,
    /// Output width.
    pub out_w: usize,
}

impl ResampleShape {
    /// Checks dimensions (non-zero, at most [`MAX_RESAMPLE_DIM`]) and returns
    /// `(input_len, output_len)`.
    pub fn lengths(&self) -> Result<(usize, usize), KernelError> {
        for (dim, v) in [
            (Dim::InputHeight, self.in_h),
            (Dim::InputWidth, self.in_w),
            (Dim::InputChannels, self.channels),
            (Dim::OutputHeight, self.out_h),
            (Dim::OutputWidth, self.out_w),
        ] {
            nonzero(v, dim)?;
        }
        for (dim, v) in [
            (Dim::InputHeight, self.in_h),
            (Dim::InputWidth, self.in_w),
            (Dim::OutputHeight, self.out_h),
            (Dim::OutputWidth, self.out_w),
        ] {
            if v > MAX_RESAMPLE_DIM {
                return Err(KernelError::DimensionTooLarge {
                    dim,
                    max: MAX_RESAMPLE_DIM,
                });
            }
        }
        Ok((
            checked_len(Buffer::Input, &[self.in_h, self.in_w, self.channels])?,
            checked_len(Buffer::Output, &[self.out_h, self.out_w, self.channels])?,
        ))
    }
}

/// Bilinear resize, align_corners = False (exact arithmetic in the [module documentation](self)).
/// Same scale and zero point in and out.
pub fn resize_bilinear_s8(
    shape: &ResampleShape,
    input: &[i8],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let (in_len, out_len) = shape.lengths()?;
    check_len(Buffer::Input, in_len, input.len())?;
    check_len(Buffer::Output, out_len, output.len())?;
    check_scratch(scratch_bytes(shape), scratch.len())?;
    let &ResampleShape {
        in_h,
        in_w,
        channels,
        out_h,
        out_w,
    } = shape;
    for (oy, out_row) in output.chunks_exact_mut(out_w * channels).enumerate() {
        let ty = resize_tap(oy, in_h, out_h);
        let row0 = &input[ty.i0 * in_w * channels..][..in_w * channels];
        let row1 = &input[ty.i1 * in_w * channels..][..in_w * channels];
        for (ox, out_pixel) in out_row.chunks_exact_mut(channels).enumerate() {
            let tx = resize_tap(ox, in_w, out_w);
            let (a0, a1) = (tx.i0 * channels, tx.i1 * channels);
            for (c, o) in out_pixel.iter_mut().enumerate() {
                let (wx0, wx1) = (tx.w0 as i64, tx.w1 as i64);
                let top = wx0 * row0[a0 + c] as i64 + wx1 * row0[a1 + c] as i64;
                let bottom = wx0 * row1[a0 + c] as i64 + wx1 * row1[a1 + c] as i64;
                let acc = ty.w0 as i64 * top + ty.w1 as i64 * bottom;
                // A convex combination of codes: inside [-128, 127] (module documentation).
                *o = ((acc + (1 << 29)) >> 30) as i8;
            }
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Adaptive average pool

/// PyTorch's adaptive pooling bin `[floor(i·n/s), ceil((i + 1)·n/s))` of output index `i` for input
/// size `n` and output size `s`. Requires `1 ≤ n, s ≤ MAX_RESAMPLE_DIM` and `i < s` (checked by the
/// kernel; out of range arguments give an unspecified but panic-free bin).
pub fn adaptive_bin(i: usize, n: usize, s: usize) -> (usize, usize) {
    let s = s.clamp(1, MAX_RESAMPLE_DIM) as u64;
    let n = n.min(MAX_RESAMPLE_DIM) as u64;
    let i = (i as u64).min(s - 1);
    let start = (i * n) / s;
    let end = ((i + 1) * n).div_ceil(s);
    (start as usize, end as usize)
}

/// Adaptive average pool (exact arithmetic in the [module documentation](self)). Same scale and
/// zero point in and out.
pub fn adaptive_avg_pool_s8(
    shape: &ResampleShape,
    input: &[i8],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let (in_len, out_len) = shape.lengths()?;
    check_len(Buffer::Input, in_len, input.len())?;
    check_len(Buffer::Output, out_len, output.len())?;
    check_scratch(scratch_bytes(shape), scratch.len())?;
    let &ResampleShape {
        in_h,
        in_w,
        channels,
        out_h,
        out_w,
    } = shape;
    for (oy, out_row) in output.chunks_exact_mut(out_w * channels).enumerate() {
        let (y0, y1) = adaptive_bin(oy, in_h, out_h);
        for (ox, out_pixel) in out_row.chunks_exact_mut(channels).enumerate() {
            let (x0, x1) = adaptive_bin(ox, in_w, out_w);
            let count = ((y1 - y0) * (x1 - x0)) as i64;
            for (c, o) in out_pixel.iter_mut().enumerate() {
                let mut sum = 0i64;
                for y in y0..y1 {
                    for x in x0..x1 {
                        sum += input[(y * in_w + x) * channels + c] as i64;
                    }
                }
                // Between the smallest and largest code of the window (module documentation).
                *o = (2 * sum + count).div_euclid(2 * count) as i8;
            }
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Row parts of the pixel shuffle and the bilinear resize

/// Checks every argument of a pixel shuffle writing the output rows `rows` into a part of
/// `out_len` codes, with `scratch = (required, passed)` bytes: the checks of
/// [`pixel_shuffle_s8_part`], in its order, shared by every implementation. Returns
/// `(out_h, out_w, out_c)`.
pub(crate) fn check_pixel_shuffle(
    shape: &PixelShuffleShape,
    input_len: usize,
    rows: &core::ops::Range<usize>,
    out_len: usize,
    scratch: (usize, usize),
) -> Result<(usize, usize, usize), KernelError> {
    let (out_h, out_w, out_c) = shape.output_dims()?;
    check_len(
        Buffer::Input,
        checked_len(Buffer::Input, &[shape.in_h, shape.in_w, shape.in_c])?,
        input_len,
    )?;
    // The whole output must fit a usize, as for the whole call.
    checked_len(Buffer::Output, &[out_h, out_w, out_c])?;
    crate::kernels::check_part(rows, out_h)?;
    // rows.len() ≤ out_h, so the product fits.
    check_len(Buffer::Output, rows.len() * out_w * out_c, out_len)?;
    check_scratch(scratch.0, scratch.1)?;
    Ok((out_h, out_w, out_c))
}

/// Output rows `rows` (`rows.end ≤ f · in_h`) of [`pixel_shuffle_s8`]: the codes it writes to
/// `output[rows.start · f·in_w · C_out .. rows.end · f·in_w · C_out]`, written to `out_part`
/// (exactly `rows.len() · f·in_w · C_out` codes). `input` is the whole input. All arguments are
/// checked before `out_part` is written; an empty part is accepted; a part outside `0..f · in_h`
/// is [`KernelError::PartRange`].
pub fn pixel_shuffle_s8_part(
    shape: &PixelShuffleShape,
    input: &[i8],
    rows: core::ops::Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let (_, out_w, out_c) = check_pixel_shuffle(
        shape,
        input.len(),
        &rows,
        out_part.len(),
        (scratch_bytes(shape), scratch.len()),
    )?;
    let &PixelShuffleShape {
        in_w, in_c, factor: f, ..
    } = shape;
    for (oy, out_row) in rows.zip(out_part.chunks_exact_mut(out_w * out_c)) {
        let (h, i) = (oy / f, oy % f);
        for (ox, out_pixel) in out_row.chunks_exact_mut(out_c).enumerate() {
            let (w, j) = (ox / f, ox % f);
            let in_pixel = &input[(h * in_w + w) * in_c..][..in_c];
            for (c, o) in out_pixel.iter_mut().enumerate() {
                *o = in_pixel[(c * f + i) * f + j];
            }
        }
    }
    Ok(())
}

/// Checks every argument of a bilinear resize writing the output rows `rows` into a part of
/// `out_len` codes, with `scratch = (required, passed)` bytes: the checks of
/// [`resize_bilinear_s8_part`], in its order, shared by every implementation.
pub(crate) fn check_resize_bilinear(
    shape: &ResampleShape,
    input_len: usize,
    rows: &core::ops::Range<usize>,
    out_len: usize,
    scratch: (usize, usize),
) -> Result<(), KernelError> {
    let (in_len, _) = shape.lengths()?;
    check_len(Buffer::Input, in_len, input_len)?;
    crate::kernels::check_part(rows, shape.out_h)?;
    // rows.len() ≤ out_h, so the product is at most the output length (which fits).
    check_len(Buffer::Output, rows.len() * shape.out_w * shape.channels, out_len)?;
    check_scratch(scratch.0, scratch.1)
}

/// Output rows `rows` (`rows.end ≤ out_h`) of [`resize_bilinear_s8`]: the codes it writes to
/// `output[rows.start · out_w · C .. rows.end · out_w · C]`, written to `out_part` (exactly
/// `rows.len() · out_w · C` codes), with the same arithmetic. `input` is the whole input. All
/// arguments are checked before `out_part` is written; an empty part is accepted; a part outside
/// `0..out_h` is [`KernelError::PartRange`].
pub fn resize_bilinear_s8_part(
    shape: &ResampleShape,
    input: &[i8],
    rows: core::ops::Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    check_resize_bilinear(
        shape,
        input.len(),
        &rows,
        out_part.len(),
        (scratch_bytes(shape), scratch.len()),
    )?;
    let &ResampleShape {
        in_h,
        in_w,
        channels,
        out_h,
        out_w,
    } = shape;
    for (oy, out_row) in rows.zip(out_part.chunks_exact_mut(out_w * channels)) {
        let ty = resize_tap(oy, in_h, out_h);
        let row0 = &input[ty.i0 * in_w * channels..][..in_w * channels];
        let row1 = &input[ty.i1 * in_w * channels..][..in_w * channels];
        for (ox, out_pixel) in out_row.chunks_exact_mut(channels).enumerate() {
            let tx = resize_tap(ox, in_w, out_w);
            let (a0, a1) = (tx.i0 * channels, tx.i1 * channels);
            for (c, o) in out_pixel.iter_mut().enumerate() {
                let (wx0, wx1) = (tx.w0 as i64, tx.w1 as i64);
                let top = wx0 * row0[a0 + c] as i64 + wx1 * row0[a1 + c] as i64;
                let bottom = wx0 * row1[a0 + c] as i64 + wx1 * row1[a1 + c] as i64;
                let acc = ty.w0 as i64 * top + ty.w1 as i64 * bottom;
                // A convex combination of codes: inside [-128, 127] (module documentation).
                *o = ((acc + (1 << 29)) >> 30) as i8;
            }
        }
    }
    Ok(())
}
