//! Max pool over int8 NHWC activations. Input and output share scale and zero point, so the max
//! of codes is the max of real values and no requantization is needed.
//!
//! # Arithmetic (exact definition)
//!
//! ```text
//! out[oy][ox][c] = max { x[iy][ix][c] : iy = oy·stride_h + ky − pad_top, ix = ox·stride_w + kx − pad_left,
//!                        0 ≤ ky < kernel_h, 0 ≤ kx < kernel_w, (iy, ix) inside the input }
//! ```
//!
//! Padded taps are ignored (PyTorch's `MaxPool2d` pads with −∞), so a border window of negative
//! values gives the largest of them, not 0. Every window holds at least one input tap because
//! the padding on each side is checked to be smaller than the window.

use crate::kernels::{
    check_len, check_scratch, checked_len, nonzero, window_output, Buffer, Dim, KernelError, Padding,
};

/// Shape of a max pool (batch 1, NHWC).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MaxPoolShape {
    /// Input height.
    pub in_h: usize,
    /// Input width.
    pub in_w: usize,
    /// Channels (the same in the output).
    pub channels: usize,
    /// Window height.
    pub kernel_h: usize,
    /// Window width.
    pub kernel_w: usize,
    /// Vertical stride (≥ 1).
    pub stride_h: usize,
    /// Horizontal stride (≥ 1).
    pub stride_w: usize,
    /// Padding; each side must be smaller than the window along its axis.
    pub padding: Padding,
}

impl MaxPoolShape {
    /// A `k × k` pool with stride `stride` and padding `pad` on every side (ResNet's stem pool is
    /// `new(h, w, c, 3, 2, 1)`).
    pub const fn new(in_h: usize, in_w: usize, channels: usize, k: usize, stride: usize, pad: usize) -> Self {
        Self {
            in_h,
            in_w,
            channels,
            kernel_h: k,
            kernel_w: k,
            stride_h: stride,
            stride_w: stride,
            padding: Padding::symmetric(pad),
        }
    }

    /// `(out_h, out_w)`: `(in + pad_before + pad_after − k) / stride + 1` along each axis.
    pub fn output_dims(&self) -> Result<(usize, usize), KernelError> {
        nonzero(self.in_h, Dim::InputHeight)?;
        nonzero(self.in_w, Dim::InputWidth)?;
        nonzero(self.channels, Dim::InputChannels)?;
        nonzero(self.kernel_h, Dim::KernelHeight)?;
        nonzero(self.kernel_w, Dim::KernelWidth)?;
        nonzero(self.stride_h, Dim::StrideHeight)?;
        nonzero(self.stride_w, Dim::StrideWidth)?;
        let p = self.padding;
        if p.top >= self.kernel_h || p.bottom >= self.kernel_h {
            return Err(KernelError::PaddingNotSmallerThanWindow(Dim::KernelHeight));
        }
        if p.left >= self.kernel_w || p.right >= self.kernel_w {
            return Err(KernelError::PaddingNotSmallerThanWindow(Dim::KernelWidth));
        }
        let out_h = window_output(
            self.in_h,
            p.top,
            p.bottom,
            self.kernel_h,
            self.stride_h,
            1,
            Dim::InputHeight,
        )?;
        let out_w = window_output(
            self.in_w,
            p.left,
            p.right,
            self.kernel_w,
            self.stride_w,
            1,
            Dim::InputWidth,
        )?;
        Ok((out_h, out_w))
    }

    /// Input length `in_h · in_w · channels`.
    pub fn input_len(&self) -> Result<usize, KernelError> {
        checked_len(Buffer::Input, &[self.in_h, self.in_w, self.channels])
    }

    /// Output length `out_h · out_w · channels`.
    pub fn output_len(&self) -> Result<usize, KernelError> {
        let (out_h, out_w) = self.output_dims()?;
        checked_len(Buffer::Output, &[out_h, out_w, self.channels])
    }
}

/// Scratch bytes [`max_pool_s8`] needs: 0.
pub fn scratch_bytes(_shape: &MaxPoolShape) -> usize {
    0
}

/// Max pool: see the [module documentation](self). `input` is `[in_h][in_w][channels]`, `output`
/// is `[out_h][out_w][channels]` with the dimensions of [`MaxPoolShape::output_dims`].
pub fn max_pool_s8(
    shape: &MaxPoolShape,
    input: &[i8],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let (out_h, out_w) = shape.output_dims()?;
    check_len(Buffer::Input, shape.input_len()?, input.len())?;
    check_len(Buffer::Output, shape.output_len()?, output.len())?;
    check_scratch(scratch_bytes(shape), scratch.len())?;
    let &MaxPoolShape {
        in_h,
        in_w,
        channels,
        kernel_h,
        kernel_w,
        stride_h,
        stride_w,
        padding,
    } = shape;
    for oy in 0..out_h {
        // Window rows in the input, clipped: never empty (padding < kernel).
        let py = oy * stride_h;
        let y0 = py.saturating_sub(padding.top);
        let y1 = (py + kernel_h - padding.top).min(in_h);
        for ox in 0..out_w {
            let px = ox * stride_w;
            let x0 = px.saturating_sub(padding.left);
            let x1 = (px + kernel_w - padding.left).min(in_w);
            let out = &mut output[(oy * out_w + ox) * channels..][..channels];
            out.fill(i8::MIN);
            for iy in y0..y1 {
                for ix in x0..x1 {
                    let x = &input[(iy * in_w + ix) * channels..][..channels];
                    for (o, &v) in out.iter_mut().zip(x) {
                        *o = (*o).max(v);
                    }
                }
            }
        }
    }
    Ok(())
}
