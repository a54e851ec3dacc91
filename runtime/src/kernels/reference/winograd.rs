//! Exact integer Winograd convolution `F(2×2, 3×3)`: the transformed weights, the checks that make
//! it exact, and its reference part kernel (which computes the direct definition).
//!
//! A stride-1, dilation-1 3×3 convolution computes each 2×2 output tile from a 4×4 input tile.
//! Winograd's minimal filtering (Lavin & Gray 2016) does it with 16 products per input channel
//! instead of 36: `Y = Aᵀ [ Σ_ic (G g Gᵀ) ⊙ (Bᵀ d B) ] A`. In floating point that loses bits; here
//! it is made **exact in integers**, so every path that uses it produces the direct kernel's
//! bytes ([`conv2d_s8_packed_rows`]), and the reference part kernel of this module simply
//! computes the direct definition.
//!
//! # The transforms
//!
//! ```text
//!        | 1  0  0 |          | 1  0 -1  0 |          | 1  1  1  0 |
//!   G' = | 1  1  1 |    Bᵀ =  | 0  1  1  0 |    Aᵀ =  | 0  1 -1 -1 |
//!        | 1 -1  1 |          | 0 -1  1  0 |
//!        | 0  0  1 |          | 0  1  0 -1 |
//! ```
//!
//! Lavin's `G` is `diag(1, ½, ½, 1) · G'`. Write `s = (1, 2, 2, 1)`, so `G g Gᵀ = (G' g G'ᵀ) ⊘ (s sᵀ)`,
//! and let `e_ij = 4 / (s_i s_j) ∈ {1, 2, 4}` (an integer for every position). The blob carries,
//! per output channel `c`, input channel `ic` and position `(i, j)`, the integer
//!
//! ```text
//!   Û[c][ic] = e ⊙ (G' g[c][ic] G'ᵀ)          |Û| ≤ 9 · 127 = 1143  (fits i16)
//! ```
//!
//! # Why it is exact
//!
//! Let `x̃` be the raw input codes, with every padded tap set to the input zero point `z` (not
//! the real 0 of the direct definition), and `S[c] = Σ_{ic, taps} w · x̃` over the 9 taps of an
//! output pixel. Then the direct accumulator is `bias[c] + Σ_{taps inside} w · (x − z)
//! = (bias[c] − z · Σ w[c]) + S[c]`, because a padded tap adds `w · z − w · z = 0`. The blob
//! carries `b̂[c] = bias[c] − z · Σ w[c]` (mod 2^32) beside `Û`.
//!
//! With `V = Bᵀ x̃ B` (entries in `[-512, 512]`: each is a sum of four codes with signs, and
//! `|x̃| ≤ 128`), Lavin's identity multiplied by 4 reads
//!
//! ```text
//!   Aᵀ [ Σ_ic Û[c][ic] ⊙ V[ic] ] A = 4 · S[c]        for each of the tile's four pixels.
//! ```
//!
//! Every step on the left is a ring operation: i16 × i16 products (`|Û · V| ≤ 1143 · 512 < 2^20`),
//! i32 sums and the integer output transform. Computed in i32 with wrapping, the left side is
//! therefore `4 · S[c]` **mod 2^32**, in any summation order. Whenever `|4 · S[c]| < 2^31` the
//! wrapped value *is* `4 · S[c]`, and an arithmetic shift right by 2 recovers `S[c]` exactly.
//! Since `|S[c]| ≤ 128 · Σ|w[c]|`, that holds for every input when
//!
//! ```text
//!   Σ|w[c]| < 2^22        (checked per output channel: `check_winograd_bound`)
//! ```
//!
//! which any 3×3 convolution with fewer than 3670 input channels meets (`9 · 127 · 3669 < 2^22`).
//! Finally `b̂[c] + S[c]` (wrapping) is the direct accumulator mod 2^32, which fits i32 once the
//! weights passed [`check_packed_weights`](super::check_packed_weights); the requantization is
//! the direct kernel's. So the output codes are identical, bit for bit.
//!
//! A path that runs this algorithm needs [`conv2d_winograd_bytes`] of scratch; a path without
//! Winograd loops runs the direct kernel on [`WinogradConv2dParams::direct`] (the same bytes).
//!
//! # Transformed weight layout `8x4`
//!
//! For position `p = 4 i + j` (16 of them), blocks of [`WINOGRAD_NR`] = 8 output channels and
//! groups of [`WINOGRAD_KR`] = 4 input channels, one 64-byte line of i16 per (position, block,
//! group):
//!
//! ```text
//!   weights[((p · blocks + c / 8) · Kq + ic / 4) · 32 + (c % 8) · 4 + ic % 4] = Û[c][ic][p]
//!       blocks = ceil(out_c / 8), Kq = ceil(in_c / 4); entries past out_c or in_c are 0
//! ```
//!
//! which is what a `vpmaddwd` micro-kernel reads: 4 channels × 4 input channels per 32 bytes,
//! against a broadcast of 4 input channels of one tile's `V`.
//!
//! [`conv2d_winograd_bytes`]: crate::kernels::scratch::conv2d_winograd_bytes

use crate::kernels::packed::PackedLayout;
use crate::kernels::reference::{check_packed, conv2d_s8_packed_rows, PackedConv2dParams};
use crate::kernels::{check_len, checked_len, Buffer, Conv2dShape, KernelError};
use crate::quant::requantize;

/// Side of an output tile.
pub const WINOGRAD_TILE: usize = 2;
/// Side of an input tile (`WINOGRAD_TILE + 3 − 1`).
pub const WINOGRAD_INPUT_TILE: usize = 4;
/// Positions of the transform domain (`4 × 4`).
pub const WINOGRAD_POINTS: usize = 16;
/// Output channels per block of the transformed weight layout.
pub const WINOGRAD_NR: usize = 8;
/// Input channels per group of the transformed weight layout.
pub const WINOGRAD_KR: usize = 4;
/// `Aᵀ M A = 2^WINOGRAD_SHIFT · S`: the shift that undoes the transforms' common scale.
pub const WINOGRAD_SHIFT: u32 = 2;
/// A channel is exact for every input when `Σ|w[c]|` is below this (see the module docs).
pub const WINOGRAD_SUM_ABS_LIMIT: u64 = 1 << 22;

/// `e_ij = 4 / (s_i s_j)`, `s = (1, 2, 2, 1)`: the per-position integer that equalises the rows'
/// scales of `G'`.
const EQUALISE: [i32; WINOGRAD_POINTS] = [4, 2, 2, 4, 2, 1, 1, 2, 2, 1, 1, 2, 4, 2, 2, 4];

/// Whether `shape` is a convolution this module computes: 3×3, stride 1, dilation 1.
pub const fn is_winograd_shape(shape: &Conv2dShape) -> bool {
    shape.kernel_h == 3
        && shape.kernel_w == 3
        && shape.stride_h == 1
        && shape.stride_w == 1
        && shape.dilation_h == 1
        && shape.dilation_w == 1
}

/// The transformed weight layout of one convolution (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WinogradLayout {
    /// Output channels.
    pub out_c: usize,
    /// Input channels.
    pub in_c: usize,
}

impl WinogradLayout {
    /// The layout of `shape`'s transformed weights.
    pub const fn of(shape: &Conv2dShape) -> Self {
        Self {
            out_c: shape.out_c,
            in_c: shape.in_c,
        }
    }

    /// Blocks of 8 output channels.
    pub const fn blocks(&self) -> usize {
        self.out_c.div_ceil(WINOGRAD_NR)
    }

    /// Groups of 4 input channels.
    pub const fn k_groups(&self) -> usize {
        self.in_c.div_ceil(WINOGRAD_KR)
    }

    /// `in_c` rounded up to a multiple of 4 (the row length of a path's transformed-input panel).
    pub const fn k_padded(&self) -> usize {
        self.k_groups() * WINOGRAD_KR
    }

    /// i16 entries of the transformed weights (checked).
    pub fn len(&self) -> Result<usize, KernelError> {
        checked_len(
            Buffer::TransformedWeights,
            &[WINOGRAD_POINTS, self.blocks(), WINOGRAD_NR, self.k_padded()],
        )
    }

    /// Whether the layout holds no weights (never for a valid convolution).
    pub const fn is_empty(&self) -> bool {
        self.out_c == 0 || self.in_c == 0
    }

    /// Index of `Û[c][ic]` at position `point`.
    #[inline(always)]
    pub const fn index(&self, point: usize, c: usize, ic: usize) -> usize {
        ((point * self.blocks() + c / WINOGRAD_NR) * self.k_groups() + ic / WINOGRAD_KR) * (WINOGRAD_NR * WINOGRAD_KR)
            + (c % WINOGRAD_NR) * WINOGRAD_KR
            + ic % WINOGRAD_KR
    }
}

/// `Û = e ⊙ (G' g G'ᵀ)` of one 3×3 filter `g[ky][kx]`, positions in row-major order.
pub fn transform_filter(g: &[[i32; 3]; 3]) -> [i32; WINOGRAD_POINTS] {
    // t = G' g (4×3), then u = t G'ᵀ (4×4).
    let rows = |v: [i32; 3]| [v[0], v[0] + v[1] + v[2], v[0] - v[1] + v[2], v[2]];
    let mut t = [[0i32; 3]; 4];
    for kx in 0..3 {
        let col = rows([g[0][kx], g[1][kx], g[2][kx]]);
        for i in 0..4 {
            t[i][kx] = col[i];
        }
    }
    let mut u = [0i32; WINOGRAD_POINTS];
    for i in 0..4 {
        let r = rows(t[i]);
        for j in 0..4 {
            u[4 * i + j] = EQUALISE[4 * i + j] * r[j];
        }
    }
    u
}

/// `V = Bᵀ d B` of one 4×4 input tile `d[row][col]`, positions in row-major order.
pub fn transform_input(d: &[[i32; 4]; 4]) -> [i32; WINOGRAD_POINTS] {
    let bt = |v: [i32; 4]| [v[0] - v[2], v[1] + v[2], v[2] - v[1], v[1] - v[3]];
    let mut r = [[0i32; 4]; 4];
    for col in 0..4 {
        let c = bt([d[0][col], d[1][col], d[2][col], d[3][col]]);
        for i in 0..4 {
            r[i][col] = c[i];
        }
    }
    let mut v = [0i32; WINOGRAD_POINTS];
    for i in 0..4 {
        v[4 * i..4 * i + 4].copy_from_slice(&bt(r[i]));
    }
    v
}

/// `Aᵀ m A` (wrapping, the ring mod 2^32) of one tile's transform-domain sums: the tile's 4
/// outputs `[y00, y01, y10, y11]`.
pub fn transform_output(m: &[i32; WINOGRAD_POINTS]) -> [i32; 4] {
    let at = |v: [i32; 4]| {
        [
            v[0].wrapping_add(v[1]).wrapping_add(v[2]),
            v[1].wrapping_sub(v[2]).wrapping_sub(v[3]),
        ]
    };
    let mut q = [[0i32; 4]; 2];
    for j in 0..4 {
        let c = at([m[j], m[4 + j], m[8 + j], m[12 + j]]);
        q[0][j] = c[0];
        q[1][j] = c[1];
    }
    let (a, b) = (at(q[0]), at(q[1]));
    [a[0], a[1], b[0], b[1]]
}

/// The 3×3 filter `W[c][·][·][ic]` read from the direct packed weights.
fn filter(layout: &PackedLayout, direct: &[i8], in_c: usize, c: usize, ic: usize) -> [[i32; 3]; 3] {
    let mut g = [[0i32; 3]; 3];
    for (ky, row) in g.iter_mut().enumerate() {
        for (kx, v) in row.iter_mut().enumerate() {
            *v = direct[layout.index(c, (ky * 3 + kx) * in_c + ic)] as i32;
        }
    }
    g
}

/// Checks that `shape` is a Winograd shape and that `direct` has the packed layout's length.
fn check_shape(shape: &Conv2dShape, direct: &[i8]) -> Result<PackedLayout, KernelError> {
    if !is_winograd_shape(shape) {
        return Err(KernelError::NotWinograd);
    }
    let layout = PackedLayout::of(shape)?;
    check_len(Buffer::Weights, layout.len()?, direct.len())?;
    Ok(layout)
}

/// Writes the transformed weights `Û` of the direct packed weights `direct` into `out` (length
/// [`WinogradLayout::len`]; the padding entries 0). Used by the converter and the tests.
pub fn transform_weights(shape: &Conv2dShape, direct: &[i8], out: &mut [i16]) -> Result<(), KernelError> {
    let layout = check_shape(shape, direct)?;
    let wl = WinogradLayout::of(shape);
    check_len(Buffer::TransformedWeights, wl.len()?, out.len())?;
    out.fill(0);
    for c in 0..shape.out_c {
        for ic in 0..shape.in_c {
            let u = transform_filter(&filter(&layout, direct, shape.in_c, c, ic));
            for (p, &v) in u.iter().enumerate() {
                // |v| ≤ 9 · 127 once no weight is −128; a −128 weight is refused by
                // `check_packed_weights` before any kernel runs.
                out[wl.index(p, c, ic)] = v as i16;
            }
        }
    }
    Ok(())
}

/// Writes `b̂[c] = bias[c] − z_in · Σ w[c]` (wrapping) into `out` (length `out_c`).
pub fn transform_bias(
    shape: &Conv2dShape,
    direct: &[i8],
    bias: &[i32],
    input_zero_point: i32,
    out: &mut [i32],
) -> Result<(), KernelError> {
    let layout = check_shape(shape, direct)?;
    check_len(Buffer::Bias, shape.out_c, bias.len())?;
    check_len(Buffer::TransformedBias, shape.out_c, out.len())?;
    for (c, o) in out.iter_mut().enumerate() {
        let sum = (0..layout.k).fold(0i32, |s, k| s.wrapping_add(direct[layout.index(c, k)] as i32));
        *o = bias[c].wrapping_sub(input_zero_point.wrapping_mul(sum));
    }
    Ok(())
}

/// Checks that every output channel meets the exactness bound `Σ|w[c]| < 2^22`.
pub fn check_winograd_bound(shape: &Conv2dShape, direct: &[i8]) -> Result<(), KernelError> {
    let layout = check_shape(shape, direct)?;
    for c in 0..shape.out_c {
        let sum: u64 = (0..layout.k)
            .map(|k| direct[layout.index(c, k)].unsigned_abs() as u64)
            .sum();
        if sum >= WINOGRAD_SUM_ABS_LIMIT {
            return Err(KernelError::WinogradBound { channel: c });
        }
    }
    Ok(())
}

/// Parameters of a Winograd convolution: the direct ones (what the reference and any path
/// without Winograd loops compute with) and the transformed weights and bias.
#[derive(Clone, Copy, Debug)]
pub struct WinogradConv2dParams<'a> {
    /// The direct convolution's parameters (packed weights, bias, multipliers, zero points).
    pub direct: PackedConv2dParams<'a>,
    /// `Û` in the `8x4` layout, length [`WinogradLayout::len`].
    pub weights: &'a [i16],
    /// `b̂[c] = bias[c] − z_in · Σ w[c]`, one per output channel.
    pub bias: &'a [i32],
}

/// The per-call checks of a Winograd part kernel: [`check_packed`]'s (with `scratch` the
/// required and passed bytes), the shape and the transformed lengths. Returns `(out_h, out_w)`.
pub fn check_winograd(
    shape: &Conv2dShape,
    params: &WinogradConv2dParams<'_>,
    input: &[i8],
    pixels: &core::ops::Range<usize>,
    output: &[i8],
    scratch: (usize, usize),
) -> Result<(usize, usize), KernelError> {
    if !is_winograd_shape(shape) {
        return Err(KernelError::NotWinograd);
    }
    let dims = check_packed(shape, &params.direct, input, pixels, output, scratch)?;
    check_len(
        Buffer::TransformedWeights,
        WinogradLayout::of(shape).len()?,
        params.weights.len(),
    )?;
    check_len(Buffer::TransformedBias, shape.out_c, params.bias.len())?;
    Ok(dims)
}

/// The `O(weights)` checks of a Winograd convolution, beside
/// [`check_packed_weights`](super::check_packed_weights): the exactness bound of every channel,
/// and that the transformed weights and bias are exactly the transforms of the direct ones (so a
/// blob cannot make the Winograd paths disagree with the reference). [`crate::model::Model::parse`]
/// runs them once per convolution.
pub fn check_winograd_weights(shape: &Conv2dShape, params: &WinogradConv2dParams<'_>) -> Result<(), KernelError> {
    let layout = check_shape(shape, params.direct.weights)?;
    check_winograd_bound(shape, params.direct.weights)?;
    let wl = WinogradLayout::of(shape);
    check_len(Buffer::TransformedWeights, wl.len()?, params.weights.len())?;
    check_len(Buffer::Bias, shape.out_c, params.direct.bias.len())?;
    check_len(Buffer::TransformedBias, shape.out_c, params.bias.len())?;
    // Position p of (c, ic) is `p · stride` past position 0 (the layout is position-major).
    let stride = wl.index(1, 0, 0);
    for c in 0..shape.out_c {
        for ic in 0..shape.in_c {
            let u = transform_filter(&filter(&layout, params.direct.weights, shape.in_c, c, ic));
            let base = wl.index(0, c, ic);
            for (p, &v) in u.iter().enumerate() {
                let at = base + p * stride;
                if params.weights[at] as i32 != v {
                    return Err(KernelError::WinogradMismatch {
                        buffer: Buffer::TransformedWeights,
                        index: at,
                    });
                }
            }
        }
    }
    // The padding entries of the layout (channels past out_c, input channels past in_c) are 0.
    let padding = (shape.out_c..wl.blocks() * WINOGRAD_NR)
        .flat_map(|c| (0..wl.k_padded()).map(move |ic| (c, ic)))
        .chain((0..shape.out_c).flat_map(|c| (shape.in_c..wl.k_padded()).map(move |ic| (c, ic))));
    for (c, ic) in padding {
        let base = wl.index(0, c, ic);
        for p in 0..WINOGRAD_POINTS {
            let at = base + p * stride;
            if params.weights[at] != 0 {
                return Err(KernelError::WinogradMismatch {
                    buffer: Buffer::TransformedWeights,
                    index: at,
                });
            }
        }
    }
    for c in 0..shape.out_c {
        let sum = (0..layout.k).fold(0i32, |s, k| {
            s.wrapping_add(params.direct.weights[layout.index(c, k)] as i32)
        });
        let b = params.direct.bias[c].wrapping_sub(params.direct.input_zero_point.wrapping_mul(sum));
        if params.bias[c] != b {
            return Err(KernelError::WinogradMismatch {
                buffer: Buffer::TransformedBias,
                index: c,
            });
        }
    }
    Ok(())
}

/// Reference Winograd part kernel: output pixels `pixels` of the convolution, computed by the
/// **direct** definition on `params.direct` ([`conv2d_s8_packed_rows`]), which the Winograd
/// paths reproduce bit for bit. Needs no scratch.
pub fn conv2d_s8_winograd_rows(
    shape: &Conv2dShape,
    params: &WinogradConv2dParams<'_>,
    input: &[i8],
    pixels: core::ops::Range<usize>,
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    check_winograd(shape, params, input, &pixels, output, (0, scratch.len()))?;
    conv2d_s8_packed_rows(shape, &params.direct, input, pixels, output, scratch)
}

/// The Winograd algorithm itself in scalar code, one output pixel at a time (slow: it recomputes
/// the tile's transforms per pixel): the executable form of the module's proof, which the tests
/// compare with the direct definition. Arguments checked as by [`conv2d_s8_winograd_rows`].
pub fn conv2d_s8_winograd_scalar(
    shape: &Conv2dShape,
    params: &WinogradConv2dParams<'_>,
    input: &[i8],
    pixels: core::ops::Range<usize>,
    output: &mut [i8],
) -> Result<(), KernelError> {
    let (_, out_w) = check_winograd(shape, params, input, &pixels, output, (0, 0))?;
    let wl = WinogradLayout::of(shape);
    let d = &params.direct;
    let z = d.input_zero_point;
    let Conv2dShape {
        in_h,
        in_w,
        in_c,
        out_c,
        padding,
        ..
    } = *shape;
    // A raw code of the padded frame: the zero point outside the input.
    let code = |py: usize, px: usize, ic: usize| -> i32 {
        if py < padding.top || py - padding.top >= in_h || px < padding.left || px - padding.left >= in_w {
            z
        } else {
            input[((py - padding.top) * in_w + px - padding.left) * in_c + ic] as i32
        }
    };
    for (pixel, out_pixel) in pixels.zip(output.chunks_exact_mut(out_c)) {
        let (oy, ox) = (pixel / out_w, pixel % out_w);
        let (ty, tx) = (oy / WINOGRAD_TILE, ox / WINOGRAD_TILE);
        let which = (oy % WINOGRAD_TILE) * WINOGRAD_TILE + ox % WINOGRAD_TILE;
        for (c, out) in out_pixel.iter_mut().enumerate() {
            let mut m = [0i32; WINOGRAD_POINTS];
            for ic in 0..in_c {
                let mut tile = [[0i32; 4]; 4];
                for (a, row) in tile.iter_mut().enumerate() {
                    for (b, v) in row.iter_mut().enumerate() {
                        *v = code(2 * ty + a, 2 * tx + b, ic);
                    }
                }
                let v = transform_input(&tile);
                for p in 0..WINOGRAD_POINTS {
                    let u = params.weights[wl.index(p, c, ic)] as i32;
                    m[p] = m[p].wrapping_add(u.wrapping_mul(v[p]));
                }
            }
            let s = transform_output(&m)[which] >> WINOGRAD_SHIFT;
            let acc = params.bias[c].wrapping_add(s);
            *out = requantize(acc, d.multipliers[c], d.output_zero_point, d.range.lo, d.range.hi) as i8;
        }
    }
    Ok(())
}
