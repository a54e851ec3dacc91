//! Exact integer Winograd convolutions: the transformed weights, the checks that make them exact,
//! and their reference part kernel (which computes the direct definition). Two algorithms
//! ([`WinogradVariant`]): `F(2×2, 3×3)` for 3×3 kernels (this page) and the 1-D `F(4, 5)` for the
//! SepConvGRU's 1×5 and 5×1 kernels (its transforms and proof: [`super::winograd1d`]); the layout,
//! the bias folding, the checks and the part kernels below serve both.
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
//! For position `p = 4 i + j` (16 of them; `F(4, 5)`: its 8 points), blocks of [`WINOGRAD_NR`] = 8 output channels and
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

use super::winograd1d;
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

/// The most transform-domain positions of any variant.
pub const WINOGRAD_MAX_POINTS: usize = WINOGRAD_POINTS;

/// The exact Winograd algorithm of a convolution shape (stride 1, dilation 1).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WinogradVariant {
    /// `F(2×2, 3×3)` for 3×3 kernels: 2×2 output tiles, 16 positions.
    F2x2K3x3,
    /// `F(4, 5)` along the rows for 1×5 kernels: 1×4 output tiles, 8 positions.
    Row,
    /// `F(4, 5)` down the columns for 5×1 kernels: 4×1 output tiles, 8 positions.
    Col,
}

impl WinogradVariant {
    /// The variant of `shape`, `None` where no Winograd algorithm computes it.
    pub const fn of(shape: &Conv2dShape) -> Option<Self> {
        if shape.stride_h != 1 || shape.stride_w != 1 || shape.dilation_h != 1 || shape.dilation_w != 1 {
            return None;
        }
        match (shape.kernel_h, shape.kernel_w) {
            (3, 3) => Some(Self::F2x2K3x3),
            (1, 5) => Some(Self::Row),
            (5, 1) => Some(Self::Col),
            _ => None,
        }
    }

    /// Positions of the transform domain.
    pub const fn points(self) -> usize {
        match self {
            Self::F2x2K3x3 => WINOGRAD_POINTS,
            Self::Row | Self::Col => winograd1d::F4_POINTS,
        }
    }

    /// `(rows, columns)` of an output tile (4 pixels for every variant).
    pub const fn tile(self) -> (usize, usize) {
        match self {
            Self::F2x2K3x3 => (WINOGRAD_TILE, WINOGRAD_TILE),
            Self::Row => (1, winograd1d::F4_TILE),
            Self::Col => (winograd1d::F4_TILE, 1),
        }
    }

    /// `(rows, columns)` of an input tile (the output tile plus the kernel, less 1).
    pub const fn input_tile(self) -> (usize, usize) {
        match self {
            Self::F2x2K3x3 => (WINOGRAD_INPUT_TILE, WINOGRAD_INPUT_TILE),
            Self::Row => (1, winograd1d::F4_INPUT_TILE),
            Self::Col => (winograd1d::F4_INPUT_TILE, 1),
        }
    }

    /// The exactness bound: a channel is exact for every input when `Σ|w[c]|` is below this.
    pub const fn sum_abs_limit(self) -> u64 {
        match self {
            Self::F2x2K3x3 => WINOGRAD_SUM_ABS_LIMIT,
            Self::Row | Self::Col => winograd1d::F4_SUM_ABS_LIMIT,
        }
    }

    /// The algorithm's name (as `inspect` prints it).
    pub const fn name(self) -> &'static str {
        match self {
            Self::F2x2K3x3 => "F(2x2, 3x3)",
            Self::Row => "F(4, 5) 1x5",
            Self::Col => "F(4, 5) 5x1",
        }
    }

    /// The transformed filter of one kernel's taps (`taps[ky · kernel_w + kx]`), the first
    /// [`points`](Self::points) entries.
    pub fn transform_filter(self, taps: &[i32; 9]) -> [i32; WINOGRAD_MAX_POINTS] {
        let mut u = [0i32; WINOGRAD_MAX_POINTS];
        match self {
            Self::F2x2K3x3 => {
                let g = [
                    [taps[0], taps[1], taps[2]],
                    [taps[3], taps[4], taps[5]],
                    [taps[6], taps[7], taps[8]],
                ];
                u = transform_filter(&g);
            }
            Self::Row | Self::Col => {
                let g = [taps[0], taps[1], taps[2], taps[3], taps[4]];
                u[..winograd1d::F4_POINTS].copy_from_slice(&winograd1d::transform_filter(&g));
            }
        }
        u
    }

    /// The transformed input of one input tile (`d[row · cols + col]` of the
    /// [`input_tile`](Self::input_tile)), the first [`points`](Self::points) entries.
    pub fn transform_input(self, d: &[i32; 16]) -> [i32; WINOGRAD_MAX_POINTS] {
        let mut v = [0i32; WINOGRAD_MAX_POINTS];
        match self {
            Self::F2x2K3x3 => {
                let t = core::array::from_fn(|a| core::array::from_fn(|b| d[4 * a + b]));
                v = transform_input(&t);
            }
            Self::Row | Self::Col => {
                let t = core::array::from_fn(|k| d[k]);
                v[..winograd1d::F4_POINTS].copy_from_slice(&winograd1d::transform_input(&t));
            }
        }
        v
    }

    /// The tile's 4 direct sums `S` (without the bias; row-major in the tile) from its
    /// transform-domain sums `m` (wrapping, exact under the bound).
    pub fn output(self, m: &[i32; WINOGRAD_MAX_POINTS]) -> [i32; 4] {
        match self {
            Self::F2x2K3x3 => transform_output(m).map(|y| y >> WINOGRAD_SHIFT),
            Self::Row | Self::Col => {
                let t = core::array::from_fn(|i| m[i]);
                winograd1d::transform_output(&t).map(winograd1d::finish)
            }
        }
    }
}

/// Whether `shape` is a convolution this module computes (it has a [`WinogradVariant`]): 3×3,
/// 1×5 or 5×1, stride 1, dilation 1.
pub const fn is_winograd_shape(shape: &Conv2dShape) -> bool {
    WinogradVariant::of(shape).is_some()
}

/// The transformed weight layout of one convolution (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WinogradLayout {
    /// Output channels.
    pub out_c: usize,
    /// Input channels.
    pub in_c: usize,
    /// Positions of the transform domain (16 for a shape without a variant).
    pub points: usize,
}

impl WinogradLayout {
    /// The layout of `shape`'s transformed weights.
    pub const fn of(shape: &Conv2dShape) -> Self {
        Self {
            out_c: shape.out_c,
            in_c: shape.in_c,
            points: match WinogradVariant::of(shape) {
                Some(v) => v.points(),
                None => WINOGRAD_POINTS,
            },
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
            &[self.points, self.blocks(), WINOGRAD_NR, self.k_padded()],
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

/// The transformed filter `Û[c][ic]` of the direct packed weights (the kernel's taps of
/// `W[c][·][·][ic]`, at most 9 of them).
fn transformed(
    v: WinogradVariant,
    layout: &PackedLayout,
    direct: &[i8],
    shape: &Conv2dShape,
    (c, ic): (usize, usize),
) -> [i32; WINOGRAD_MAX_POINTS] {
    let mut taps = [0i32; 9];
    for (t, tap) in taps.iter_mut().enumerate().take(shape.kernel_h * shape.kernel_w) {
        *tap = direct[layout.index(c, t * shape.in_c + ic)] as i32;
    }
    v.transform_filter(&taps)
}

/// Checks that `shape` is a Winograd shape and that `direct` has the packed layout's length.
fn check_shape(shape: &Conv2dShape, direct: &[i8]) -> Result<(PackedLayout, WinogradVariant), KernelError> {
    let v = WinogradVariant::of(shape).ok_or(KernelError::NotWinograd)?;
    let layout = PackedLayout::of(shape)?;
    check_len(Buffer::Weights, layout.len()?, direct.len())?;
    Ok((layout, v))
}

/// Writes the transformed weights `Û` of the direct packed weights `direct` into `out` (length
/// [`WinogradLayout::len`]; the padding entries 0). Used by the converter and the tests.
pub fn transform_weights(shape: &Conv2dShape, direct: &[i8], out: &mut [i16]) -> Result<(), KernelError> {
    let (layout, variant) = check_shape(shape, direct)?;
    let wl = WinogradLayout::of(shape);
    check_len(Buffer::TransformedWeights, wl.len()?, out.len())?;
    out.fill(0);
    for c in 0..shape.out_c {
        for ic in 0..shape.in_c {
            let u = transformed(variant, &layout, direct, shape, (c, ic));
            for (p, &v) in u.iter().enumerate().take(wl.points) {
                // |v| ≤ 9 · 127 (F(4, 5): 121 · 127) once no weight is −128; a −128 weight is
                // refused by `check_packed_weights` before any kernel runs.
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
    let (layout, _) = check_shape(shape, direct)?;
    check_len(Buffer::Bias, shape.out_c, bias.len())?;
    check_len(Buffer::TransformedBias, shape.out_c, out.len())?;
    for (c, o) in out.iter_mut().enumerate() {
        let sum = (0..layout.k).fold(0i32, |s, k| s.wrapping_add(direct[layout.index(c, k)] as i32));
        *o = bias[c].wrapping_sub(input_zero_point.wrapping_mul(sum));
    }
    Ok(())
}

/// Checks that every output channel meets its variant's exactness bound
/// ([`WinogradVariant::sum_abs_limit`]: `Σ|w[c]| < 2^22` for `F(2×2, 3×3)`, `< 2^20` for
/// `F(4, 5)`).
pub fn check_winograd_bound(shape: &Conv2dShape, direct: &[i8]) -> Result<(), KernelError> {
    let (layout, variant) = check_shape(shape, direct)?;
    for c in 0..shape.out_c {
        let sum: u64 = (0..layout.k)
            .map(|k| direct[layout.index(c, k)].unsigned_abs() as u64)
            .sum();
        if sum >= variant.sum_abs_limit() {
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
    WinogradVariant::of(shape).ok_or(KernelError::NotWinograd)?;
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
    let (layout, variant) = check_shape(shape, params.direct.weights)?;
    check_winograd_bound(shape, params.direct.weights)?;
    let wl = WinogradLayout::of(shape);
    check_len(Buffer::TransformedWeights, wl.len()?, params.weights.len())?;
    check_len(Buffer::Bias, shape.out_c, params.direct.bias.len())?;
    check_len(Buffer::TransformedBias, shape.out_c, params.bias.len())?;
    // Position p of (c, ic) is `p · stride` past position 0 (the layout is position-major).
    let stride = wl.index(1, 0, 0);
    for c in 0..shape.out_c {
        for ic in 0..shape.in_c {
            let u = transformed(variant, &layout, params.direct.weights, shape, (c, ic));
            let base = wl.index(0, c, ic);
            for (p, &v) in u.iter().enumerate().take(wl.points) {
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
        for p in 0..wl.points {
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
    let variant = WinogradVariant::of(shape).ok_or(KernelError::NotWinograd)?;
    let ((th, tw), (ih, iw)) = (variant.tile(), variant.input_tile());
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
        let (ty, tx) = (oy / th, ox / tw);
        let which = (oy % th) * tw + ox % tw;
        for (c, out) in out_pixel.iter_mut().enumerate() {
            let mut m = [0i32; WINOGRAD_MAX_POINTS];
            for ic in 0..in_c {
                let mut tile = [0i32; 16];
                for (k, v) in tile.iter_mut().enumerate().take(ih * iw) {
                    *v = code(th * ty + k / iw, tw * tx + k % iw, ic);
                }
                let v = variant.transform_input(&tile);
                for (p, (mp, &vp)) in m.iter_mut().zip(&v).enumerate().take(wl.points) {
                    let u = params.weights[wl.index(p, c, ic)] as i32;
                    *mp = mp.wrapping_add(u.wrapping_mul(vp));
                }
            }
            let s = variant.output(&m)[which];
            let acc = params.bias[c].wrapping_add(s);
            *out = requantize(acc, d.multipliers[c], d.output_zero_point, d.range.lo, d.range.hi) as i8;
        }
    }
    Ok(())
}
