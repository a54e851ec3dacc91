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
    check_len, check_part, check_scratch, checked_len, nonzero, window_output, Buffer, Dim, KernelError, Padding,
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

/// Checks every argument of a max pool writing the output rows `rows` into a part of
/// `out_len` codes (exactly `rows.len() · out_w · channels`), with `scratch` = (needed,
/// actual) bytes; returns `(out_h, out_w)`. The full-range call checks the whole output.
pub fn check_max_pool(
    shape: &MaxPoolShape,
    input_len: usize,
    rows: &core::ops::Range<usize>,
    out_len: usize,
    scratch: (usize, usize),
) -> Result<(usize, usize), KernelError> {
    let (out_h, out_w) = shape.output_dims()?;
    check_len(Buffer::Input, shape.input_len()?, input_len)?;
    shape.output_len()?;
    check_part(rows, out_h)?;
    // rows.len() · out_w · channels ≤ the output length, which fits (checked above).
    check_len(Buffer::Output, rows.len() * out_w * shape.channels, out_len)?;
    check_scratch(scratch.0, scratch.1)?;
    Ok((out_h, out_w))
}

/// Max pool: see the [module documentation](self). `input` is `[in_h][in_w][channels]`, `output`
/// is `[out_h][out_w][channels]` with the dimensions of [`MaxPoolShape::output_dims`].
pub fn max_pool_s8(
    shape: &MaxPoolShape,
    input: &[i8],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let out_h = shape.output_dims()?.0;
    max_pool_s8_part(shape, input, 0..out_h, output, scratch)
}

/// Output rows `rows` (`rows.end ≤ out_h`) of [`max_pool_s8`] into `out_part` (exactly
/// `rows.len() · out_w · channels` codes): the same codes as the whole call writes there. All
/// arguments are checked ([`check_max_pool`]) before `out_part` is written; an empty part is
/// accepted; a part outside `0..out_h` is [`KernelError::PartRange`].
pub fn max_pool_s8_part(
    shape: &MaxPoolShape,
    input: &[i8],
    rows: core::ops::Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let (_, out_w) = check_max_pool(
        shape,
        input.len(),
        &rows,
        out_part.len(),
        (scratch_bytes(shape), scratch.len()),
    )?;
    let channels = shape.channels;
    for (oy, out_row) in rows.zip(out_part.chunks_exact_mut(out_w * channels)) {
        let (y0, y1) = window_rows(shape, oy);
        for (ox, out) in out_row.chunks_exact_mut(channels).enumerate() {
            let (x0, x1) = window_cols(shape, ox);
            out.fill(i8::MIN);
            for iy in y0..y1 {
                for ix in x0..x1 {
                    let x = &input[(iy * shape.in_w + ix) * channels..][..channels];
                    for (o, &v) in out.iter_mut().zip(x) {
                        *o = (*o).max(v);
                    }
                }
            }
        }
    }
    Ok(())
}

/// The input rows `y0..y1` of output row `oy`'s window, clipped to the input: never empty
/// (padding < kernel, checked).
pub(crate) fn window_rows(shape: &MaxPoolShape, oy: usize) -> (usize, usize) {
    let py = oy * shape.stride_h;
    let y0 = py.saturating_sub(shape.padding.top);
    (y0, (py + shape.kernel_h - shape.padding.top).min(shape.in_h))
}

/// The input columns `x0..x1` of output column `ox`'s window, clipped to the input.
pub(crate) fn window_cols(shape: &MaxPoolShape, ox: usize) -> (usize, usize) {
    let px = ox * shape.stride_w;
    let x0 = px.saturating_sub(shape.padding.left);
    (x0, (px + shape.kernel_w - shape.padding.left).min(shape.in_w))
}

/// The input window of one output pixel, clipped to the input (the SIMD paths' max pool).
pub(crate) struct Window {
    y: (usize, usize),
    x: (usize, usize),
    in_w: usize,
    c: usize,
}

impl Window {
    /// Calls `f` with the `c` codes of every input pixel of the window, row by row.
    #[inline(always)]
    pub(crate) fn taps(&self, input: &[i8], f: &mut impl FnMut(&[i8])) {
        for iy in self.y.0..self.y.1 {
            for ix in self.x.0..self.x.1 {
                f(&input[(iy * self.in_w + ix) * self.c..][..self.c]);
            }
        }
    }

    /// The reference's max into `o[at..]` (the channels past the SIMD steps).
    #[inline(always)]
    pub(crate) fn max_tail(&self, input: &[i8], o: &mut [i8], at: usize) {
        if at < o.len() {
            o[at..].fill(i8::MIN);
            self.taps(input, &mut |x| {
                for (d, &v) in o[at..].iter_mut().zip(&x[at..]) {
                    *d = (*d).max(v);
                }
            });
        }
    }
}

/// Calls `body(o, window)` for every output pixel of the output rows `rows` (`out_w` pixels
/// each, `out` their codes): `o` the pixel's `channels` codes.
#[inline(always)]
pub(crate) fn each_window(
    shape: &MaxPoolShape,
    rows: core::ops::Range<usize>,
    out_w: usize,
    out: &mut [i8],
    mut body: impl FnMut(&mut [i8], &Window),
) {
    let c = shape.channels;
    for (oy, out_row) in rows.zip(out.chunks_exact_mut(out_w * c)) {
        let y = window_rows(shape, oy);
        for (ox, o) in out_row.chunks_exact_mut(c).enumerate() {
            let window = Window {
                y,
                x: window_cols(shape, ox),
                in_w: shape.in_w,
                c,
            };
            body(o, &window);
        }
    }
}
