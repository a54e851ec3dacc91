//! 2-D convolution, int8 NHWC activations, int8 OHWI weights, groups = 1.
//!
//! # Arithmetic (exact definition)
//!
//! For output pixel `(oy, ox)` and output channel `c`:
//!
//! ```text
//! acc = bias[c] + Σ_{ky, kx, ic} w[c][ky][kx][ic] · (x_q[iy][ix][ic] − z_in)
//!       iy = oy·stride_h + ky·dilation_h − pad_top,  ix = ox·stride_w + kx·dilation_w − pad_left
//! out = requantize(acc, multipliers[c], z_out, lo, hi)            (spec 2, ties toward +inf)
//! ```
//!
//! Taps with `(iy, ix)` outside the input (zero padding) contribute 0: a padded tap holds the
//! *real* value 0, which is the code `z_in`, and `w · (z_in − z_in) = 0`.
//!
//! # Zero points and the bias
//!
//! The input zero point is subtracted here, per tap, and **not** folded into the bias. Folding
//! `−z_in · Σ w` into the bias (the usual TFLite trick) is exact only where every tap of the window
//! is inside the input; at the borders of a zero-padded convolution the padded taps would then
//! count as code 0 (real `−s_in · z_in`) instead of real 0. With the formulation above the
//! converter folds nothing into the bias: `bias[c] = round(b_real[c] / (s_in · s_w[c]))`, and the
//! result is exact at the borders too. Weights are symmetric (zero point 0, spec 1), so there is
//! no weight zero-point term. (An optimized kernel may fold `−z_in · Σ w` for interior pixels and
//! correct the border pixels, as long as it produces the same bits.)
//!
//! # Why an i32 accumulator cannot overflow
//!
//! Weights are in `[-127, 127]` (−128 is rejected) and `x_q − z_in` is in `[-128 − z_in, 127 − z_in]`,
//! so `|x_q − z_in| ≤ 255` and each tap's product is at most `127 · 255 = 32385 < 2^15`. With a zero
//! bias, `⌊(2^31 − 1) / 32385⌋ = 66311` taps (`k_h · k_w · c_in`) always fit. The network's largest
//! reduction is the PPM bottleneck, a 3×3 conv over 1536 channels: 13824 taps, at most
//! `13824 · 32385 = 447 690 240 < 2^29`, so there is ample room for the bias.
//!
//! The kernel does not rely on that argument: before computing anything it checks, per output
//! channel, that `bias[c] ± max|x_q − z_in| · Σ|w[c]|` lies in the i32 range (computed in i64), and
//! returns [`KernelError::AccumulatorOverflow`] otherwise. The bound holds for every partial sum in any
//! summation order, so optimized kernels may reorder the reduction freely.

use crate::kernels::packed::{PackedLayout, PACK_KR, PACK_NR};
use crate::kernels::{
    check_len, check_scratch, check_zero_point, checked_len, nonzero, window_output, Buffer, Dim, KernelError, Operand,
    OutputRange, Padding,
};
use crate::quant::{requantize, Multiplier};

/// Shape of a convolution (batch 1, NHWC input, OHWI weights, NHWC output).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv2dShape {
    /// Input height.
    pub in_h: usize,
    /// Input width.
    pub in_w: usize,
    /// Input channels.
    pub in_c: usize,
    /// Output channels.
    pub out_c: usize,
    /// Kernel height.
    pub kernel_h: usize,
    /// Kernel width.
    pub kernel_w: usize,
    /// Vertical stride (≥ 1).
    pub stride_h: usize,
    /// Horizontal stride (≥ 1).
    pub stride_w: usize,
    /// Vertical dilation (≥ 1).
    pub dilation_h: usize,
    /// Horizontal dilation (≥ 1).
    pub dilation_w: usize,
    /// Zero padding.
    pub padding: Padding,
}

impl Conv2dShape {
    /// A `kernel_h × kernel_w` convolution from `in_c` to `out_c` channels on an `in_h × in_w`
    /// input, with stride 1, dilation 1 and no padding.
    pub const fn new(in_h: usize, in_w: usize, in_c: usize, out_c: usize, kernel_h: usize, kernel_w: usize) -> Self {
        Self {
            in_h,
            in_w,
            in_c,
            out_c,
            kernel_h,
            kernel_w,
            stride_h: 1,
            stride_w: 1,
            dilation_h: 1,
            dilation_w: 1,
            padding: Padding::NONE,
        }
    }

    /// The same shape with strides `(stride_h, stride_w)`.
    pub const fn with_stride(mut self, stride_h: usize, stride_w: usize) -> Self {
        self.stride_h = stride_h;
        self.stride_w = stride_w;
        self
    }

    /// The same shape with dilations `(dilation_h, dilation_w)`.
    pub const fn with_dilation(mut self, dilation_h: usize, dilation_w: usize) -> Self {
        self.dilation_h = dilation_h;
        self.dilation_w = dilation_w;
        self
    }

    /// The same shape with `padding`.
    pub const fn with_padding(mut self, padding: Padding) -> Self {
        self.padding = padding;
        self
    }

    /// `(out_h, out_w)`: `(in + pad_before + pad_after − ((k − 1) · dilation + 1)) / stride + 1`
    /// along each axis. Fails on a zero dimension or an empty output.
    pub fn output_dims(&self) -> Result<(usize, usize), KernelError> {
        nonzero(self.in_h, Dim::InputHeight)?;
        nonzero(self.in_w, Dim::InputWidth)?;
        nonzero(self.in_c, Dim::InputChannels)?;
        nonzero(self.out_c, Dim::OutputChannels)?;
        nonzero(self.kernel_h, Dim::KernelHeight)?;
        nonzero(self.kernel_w, Dim::KernelWidth)?;
        nonzero(self.stride_h, Dim::StrideHeight)?;
        nonzero(self.stride_w, Dim::StrideWidth)?;
        nonzero(self.dilation_h, Dim::DilationHeight)?;
        nonzero(self.dilation_w, Dim::DilationWidth)?;
        let p = self.padding;
        let out_h = window_output(
            self.in_h,
            p.top,
            p.bottom,
            self.kernel_h,
            self.stride_h,
            self.dilation_h,
            Dim::InputHeight,
        )?;
        let out_w = window_output(
            self.in_w,
            p.left,
            p.right,
            self.kernel_w,
            self.stride_w,
            self.dilation_w,
            Dim::InputWidth,
        )?;
        Ok((out_h, out_w))
    }

    /// Input length `in_h · in_w · in_c`.
    pub fn input_len(&self) -> Result<usize, KernelError> {
        checked_len(Buffer::Input, &[self.in_h, self.in_w, self.in_c])
    }

    /// Weights length `out_c · kernel_h · kernel_w · in_c`.
    pub fn weights_len(&self) -> Result<usize, KernelError> {
        checked_len(Buffer::Weights, &[self.out_c, self.kernel_h, self.kernel_w, self.in_c])
    }

    /// Output length `out_h · out_w · out_c`.
    pub fn output_len(&self) -> Result<usize, KernelError> {
        let (out_h, out_w) = self.output_dims()?;
        checked_len(Buffer::Output, &[out_h, out_w, self.out_c])
    }
}

/// Quantized parameters of a convolution.
#[derive(Clone, Copy, Debug)]
pub struct Conv2dParams<'a> {
    /// OHWI weights `[out_c][kernel_h][kernel_w][in_c]`, each in `[-127, 127]`.
    pub weights: &'a [i8],
    /// Per-output-channel bias at scale `s_in · s_w[c]`, with no zero-point term folded in.
    pub bias: &'a [i32],
    /// Per-output-channel multipliers `s_in · s_w[c] / s_out`.
    pub multipliers: &'a [Multiplier],
    /// Input zero point `z_in` in `[-128, 127]`.
    pub input_zero_point: i32,
    /// Output zero point `z_out` in `[-128, 127]`.
    pub output_zero_point: i32,
    /// Output clamp (fused activation).
    pub range: OutputRange,
}

/// Scratch bytes [`conv2d_s8`] needs: 0.
pub fn scratch_bytes(_shape: &Conv2dShape) -> usize {
    0
}

/// Checks everything [`conv2d_s8`] relies on except the weight values (see
/// [`check_weight_bound`]); `weights` is the weight slice and its expected length, `output` the
/// expected and passed output lengths, `scratch` the required and passed scratch bytes. Returns
/// `(out_h, out_w)`.
#[allow(clippy::too_many_arguments)]
fn check_conv_args(
    shape: &Conv2dShape,
    weights: (&[i8], usize),
    bias: &[i32],
    multipliers: &[Multiplier],
    zero_points: (i32, i32),
    range: OutputRange,
    input: &[i8],
    output: (usize, usize),
    scratch: (usize, usize),
) -> Result<(usize, usize), KernelError> {
    let (out_h, out_w) = shape.output_dims()?;
    check_len(Buffer::Input, shape.input_len()?, input.len())?;
    check_len(Buffer::Weights, weights.1, weights.0.len())?;
    check_len(Buffer::Bias, shape.out_c, bias.len())?;
    check_len(Buffer::Multipliers, shape.out_c, multipliers.len())?;
    check_len(Buffer::Output, output.0, output.1)?;
    check_scratch(scratch.0, scratch.1)?;
    check_zero_point(Operand::Input, zero_points.0)?;
    check_zero_point(Operand::Output, zero_points.1)?;
    range.check()?;
    for (index, m) in multipliers.iter().enumerate() {
        if !m.is_valid() {
            return Err(KernelError::InvalidMultiplier {
                operand: Operand::Output,
                index,
            });
        }
    }
    Ok((out_h, out_w))
}

/// The weight checks, `O(weights)`: no weight is −128, and per output channel
/// `bias[c] ± max|x_q − z_in| · Σ|w[c]|` lies in the i32 range, so no partial sum of any
/// summation order overflows. `weight(c, k)` reads `W[c][k]` for `k < K`.
pub(crate) fn check_weight_bound(
    shape: &Conv2dShape,
    weight: impl Fn(usize, usize) -> i8,
    bias: &[i32],
    input_zero_point: i32,
) -> Result<(), KernelError> {
    check_zero_point(Operand::Input, input_zero_point)?;
    check_len(Buffer::Bias, shape.out_c, bias.len())?;
    // Largest |x_q − z_in| over int8 codes x_q.
    let z = input_zero_point as i64;
    let x_max = (z + 128).max(127 - z);
    let per_channel = checked_len(Buffer::Weights, &[shape.kernel_h, shape.kernel_w, shape.in_c])?;
    for (channel, &b) in bias.iter().enumerate() {
        let mut sum_abs: i64 = 0;
        for k in 0..per_channel {
            let wi = weight(channel, k);
            if wi == i8::MIN {
                return Err(KernelError::WeightOutOfRange {
                    index: channel * per_channel + k,
                });
            }
            sum_abs = sum_abs.saturating_add(wi.unsigned_abs() as i64);
        }
        let reach = sum_abs.saturating_mul(x_max);
        let b = b as i64;
        if b.saturating_add(reach) > i32::MAX as i64 || b.saturating_sub(reach) < i32::MIN as i64 {
            return Err(KernelError::AccumulatorOverflow { channel });
        }
    }
    Ok(())
}

/// Checks everything [`conv2d_s8`] relies on; returns `(out_h, out_w)`.
fn check(
    shape: &Conv2dShape,
    params: &Conv2dParams<'_>,
    input: &[i8],
    output: &[i8],
    scratch: &[u8],
) -> Result<(usize, usize), KernelError> {
    // The order of the original checks: dims, input, weights, ..., output.
    shape.output_dims()?;
    shape.input_len()?;
    let weights_len = shape.weights_len()?;
    check_len(Buffer::Input, shape.input_len()?, input.len())?;
    check_len(Buffer::Weights, weights_len, params.weights.len())?;
    check_len(Buffer::Bias, shape.out_c, params.bias.len())?;
    check_len(Buffer::Multipliers, shape.out_c, params.multipliers.len())?;
    let dims = check_conv_args(
        shape,
        (params.weights, weights_len),
        params.bias,
        params.multipliers,
        (params.input_zero_point, params.output_zero_point),
        params.range,
        input,
        (shape.output_len()?, output.len()),
        (scratch_bytes(shape), scratch.len()),
    )?;
    let per = shape.weights_len()? / shape.out_c;
    check_weight_bound(
        shape,
        |c, k| params.weights[c * per + k],
        params.bias,
        params.input_zero_point,
    )?;
    Ok(dims)
}

/// 2-D convolution: see the [module documentation](self) for the exact arithmetic.
///
/// `input` is `[in_h][in_w][in_c]`, `output` is `[out_h][out_w][out_c]` with the dimensions of
/// [`Conv2dShape::output_dims`], and `scratch` holds at least [`scratch_bytes`] bytes. All
/// arguments are checked before any output is written.
pub fn conv2d_s8(
    shape: &Conv2dShape,
    params: &Conv2dParams<'_>,
    input: &[i8],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let (_, out_w) = check(shape, params, input, output, scratch)?;
    let per = shape.weights_len()? / shape.out_c;
    let pixels = output.len() / shape.out_c;
    let weight = |c: usize, k: usize| params.weights[c * per + k];
    let p = ConvArithmetic {
        bias: params.bias,
        multipliers: params.multipliers,
        input_zero_point: params.input_zero_point,
        output_zero_point: params.output_zero_point,
        range: params.range,
    };
    conv_pixels(shape, out_w, &p, weight, input, 0..pixels, output);
    Ok(())
}

/// The per-channel constants of a convolution, shared by the OHWI and packed entry points.
struct ConvArithmetic<'a> {
    bias: &'a [i32],
    multipliers: &'a [Multiplier],
    input_zero_point: i32,
    output_zero_point: i32,
    range: OutputRange,
}

/// The definition: output pixels `pixels` (flat `oy · out_w + ox`) into `output` (their
/// `pixels.len() · out_c` codes), reading `W[c][k]` through `weight`. Arguments checked by the
/// caller.
fn conv_pixels(
    shape: &Conv2dShape,
    out_w: usize,
    p: &ConvArithmetic<'_>,
    weight: impl Fn(usize, usize) -> i8,
    input: &[i8],
    pixels: core::ops::Range<usize>,
    output: &mut [i8],
) {
    let &Conv2dShape {
        in_h,
        in_w,
        in_c,
        out_c,
        kernel_h,
        kernel_w,
        stride_h,
        stride_w,
        dilation_h,
        dilation_w,
        padding,
    } = shape;
    let z_in = p.input_zero_point;
    let (z_out, lo, hi) = (p.output_zero_point, p.range.lo, p.range.hi);
    // Coordinates are computed in the padded frame, where they are at most
    // `in + pad_before + pad_after − 1` (checked not to overflow by `output_dims`).
    for (pixel, out_pixel) in pixels.zip(output.chunks_exact_mut(out_c)) {
        let (oy, ox) = (pixel / out_w, pixel % out_w);
        for (c, out) in out_pixel.iter_mut().enumerate() {
            let mut acc = p.bias[c];
            for ky in 0..kernel_h {
                let py = oy * stride_h + ky * dilation_h;
                if py < padding.top || py - padding.top >= in_h {
                    continue; // padded row: real 0, contributes 0
                }
                let iy = py - padding.top;
                for kx in 0..kernel_w {
                    let px = ox * stride_w + kx * dilation_w;
                    if px < padding.left || px - padding.left >= in_w {
                        continue; // padded column: real 0, contributes 0
                    }
                    let ix = px - padding.left;
                    let x = &input[(iy * in_w + ix) * in_c..][..in_c];
                    let k0 = (ky * kernel_w + kx) * in_c;
                    for (ic, &xi) in x.iter().enumerate() {
                        // Cannot overflow once the weights passed `check_weight_bound`; wrapping
                        // keeps a call that skipped it free of panics.
                        acc = acc.wrapping_add(weight(c, k0 + ic) as i32 * (xi as i32 - z_in));
                    }
                }
            }
            *out = requantize(acc, p.multipliers[c], z_out, lo, hi) as i8;
        }
    }
}

/// Quantized parameters of a convolution whose weights are in the blob's packed layout
/// ([`crate::kernels::packed`]); otherwise as [`Conv2dParams`].
#[derive(Clone, Copy, Debug)]
pub struct PackedConv2dParams<'a> {
    /// Weights in the `16x4` packed layout, length [`PackedLayout::len`], each in `[-127, 127]`.
    pub weights: &'a [i8],
    /// Per-output-channel bias at scale `s_in · s_w[c]`, with no zero-point term folded in.
    pub bias: &'a [i32],
    /// Per-output-channel multipliers `s_in · s_w[c] / s_out`.
    pub multipliers: &'a [Multiplier],
    /// Input zero point `z_in` in `[-128, 127]`.
    pub input_zero_point: i32,
    /// Output zero point `z_out` in `[-128, 127]`.
    pub output_zero_point: i32,
    /// Output clamp (fused activation).
    pub range: OutputRange,
}

/// Checks the `O(1)` and `O(out_c)` arguments of a packed convolution computing output pixels
/// `pixels` into `output`, with `scratch = (required, passed)` bytes. Shared by every path, so
/// all reject the same calls with the same error. The weight values are not read here: see
/// [`check_packed_weights`]. Returns `(out_h, out_w)`.
pub fn check_packed(
    shape: &Conv2dShape,
    params: &PackedConv2dParams<'_>,
    input: &[i8],
    pixels: &core::ops::Range<usize>,
    output: &[i8],
    scratch: (usize, usize),
) -> Result<(usize, usize), KernelError> {
    let layout = PackedLayout::of(shape)?;
    let (out_h, out_w) = shape.output_dims()?;
    if pixels.start > pixels.end || pixels.end > out_h * out_w {
        return Err(KernelError::PartRange {
            start: pixels.start,
            end: pixels.end,
            total: out_h * out_w,
        });
    }
    let expected_out = (pixels.end - pixels.start) * shape.out_c;
    check_conv_args(
        shape,
        (params.weights, layout.len()?),
        params.bias,
        params.multipliers,
        (params.input_zero_point, params.output_zero_point),
        params.range,
        input,
        (expected_out, output.len()),
        scratch,
    )
}

/// The `O(weights)` checks of a packed convolution (no weight −128, no accumulator overflow in
/// any summation order; see the module documentation). [`crate::model::Model::parse`] runs them
/// once for every convolution of a blob, so the per-call kernels below need not.
pub fn check_packed_weights(shape: &Conv2dShape, params: &PackedConv2dParams<'_>) -> Result<(), KernelError> {
    let layout = PackedLayout::of(shape)?;
    check_len(Buffer::Weights, layout.len()?, params.weights.len())?;
    check_zero_point(Operand::Input, params.input_zero_point)?;
    check_len(Buffer::Bias, shape.out_c, params.bias.len())?;
    // Largest |x_q − z_in| over int8 codes x_q.
    let z = params.input_zero_point as i64;
    let x_max = (z + 128).max(127 - z);
    // One pass in storage order: Σ|w| of the 16 channels of a block at a time.
    let line = PACK_NR * PACK_KR;
    for (block, lines) in params.weights.chunks_exact(layout.k_groups() * line).enumerate() {
        let mut sum_abs = [0i64; PACK_NR];
        for (kq, l) in lines.chunks_exact(line).enumerate() {
            for (cl, taps) in l.chunks_exact(PACK_KR).enumerate() {
                for (kr, &w) in taps.iter().enumerate() {
                    let (c, k) = (block * PACK_NR + cl, kq * PACK_KR + kr);
                    if w == i8::MIN && c < shape.out_c && k < layout.k {
                        return Err(KernelError::WeightOutOfRange {
                            index: c * layout.k + k,
                        });
                    }
                    sum_abs[cl] += w.unsigned_abs() as i64;
                }
            }
        }
        for (cl, &sa) in sum_abs.iter().enumerate() {
            let channel = block * PACK_NR + cl;
            let Some(&b) = params.bias.get(channel) else {
                break; // the padding channels of the last block are never stored
            };
            let reach = sa.saturating_mul(x_max);
            let b = b as i64;
            if b.saturating_add(reach) > i32::MAX as i64 || b.saturating_sub(reach) < i32::MIN as i64 {
                return Err(KernelError::AccumulatorOverflow { channel });
            }
        }
    }
    Ok(())
}

/// Reference convolution with packed weights, computing output pixels `pixels` (flat
/// `oy · out_w + ox`) into `output` (`pixels.len() · out_c` codes): the same bits as
/// [`conv2d_s8`] on the unpacked weights. Needs no scratch. Every argument but the weight values
/// is checked before any output is written; the weight values must have passed
/// [`check_packed_weights`] (the engine's blobs have: `Model::parse` runs it). Without that the
/// sums wrap: wrong codes, but no panic and no access out of bounds.
pub fn conv2d_s8_packed_rows(
    shape: &Conv2dShape,
    params: &PackedConv2dParams<'_>,
    input: &[i8],
    pixels: core::ops::Range<usize>,
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let (_, out_w) = check_packed(shape, params, input, &pixels, output, (0, scratch.len()))?;
    let layout = PackedLayout::of(shape)?;
    let p = ConvArithmetic {
        bias: params.bias,
        multipliers: params.multipliers,
        input_zero_point: params.input_zero_point,
        output_zero_point: params.output_zero_point,
        range: params.range,
    };
    conv_pixels(
        shape,
        out_w,
        &p,
        |c, k| params.weights[layout.index(c, k)],
        input,
        pixels,
        output,
    );
    Ok(())
}
