//! Feature warp (DRO `grid_sample`, bilinear, zeros, align_corners True) and the squared-difference
//! cost of the warped features (spec 1.D, 5.4, 5.5; quantization spec 4).
//!
//! # Warp: exact definition
//!
//! Inputs: the neighbour's int8 feature map `x[h][w][C]` (`real = s·(x − z)`), the reference's int16
//! inverse depth `q[h][w]` (`real = s_inv·q`), the pose `[t_x, t_y, t_z, r_x, r_y, r_z]` (f32) and
//! the intrinsics `[fx, fy, cx, cy]` at the network input size (f32). The output has the input's
//! `(s, z)`. Once per call:
//!
//! ```text
//! K' = Intrinsics::from_array(intrinsics).feature_grid(stride)     (half-pixel rule, spec 5.5)
//! T  = RigidTransform::from_pose(pose)                             (R = Rx·Ry·Rz, libm sin/cos)
//! ```
//!
//! Per output pixel `(u, v)` (the geometry is f32 and is the float executor's own code, so both
//! paths sample at the same bits of `(px, py)`):
//!
//! ```text
//! inv      = (q[v][u] as f32) · s_inv                               (the only f32 op outside geometry)
//! g        = warp_to_grid(K', T, u, v, inv, w, h)                   (depth_from_inverse inside)
//! px, py   = grid_to_pixel(g_x, w), grid_to_pixel(g_y, h)
//! X, Y     = floor(px·256), floor(py·256) as i32                    ([`pixel_to_q8`]; None → all taps out)
//! x0, fx   = X >> 8, X & 255            y0, fy = Y >> 8, Y & 255
//! taps     = (x0, y0): (256 − fx)(256 − fy)    (x0 + 1, y0): fx(256 − fy)
//!            (x0, y0 + 1): (256 − fx)fy        (x0 + 1, y0 + 1): fx·fy
//! acc[c]   = Σ_{taps inside the map} weight · (x[ty][tx][c] − z)           (i32)
//! out[c]   = z + ((acc[c] + 2^15) >> 16)                            (ties toward +inf, arithmetic shift)
//! ```
//!
//! A coordinate that is NaN, infinite, below −2 or above `size + 1` gives `None`: the whole output
//! pixel is `z` (real 0). This cut changes no result, it only bounds the integers: for `p < −1`
//! or `p ≥ size` every tap is outside the map anyway, and at `p = −1` the one tap inside (pixel 0)
//! has weight 0.
//!
//! ## The one rounding: why floor, why 8 fractional bits
//!
//! - `px · 256` is exact in f32 (a power of two, no overflow inside the accepted range), so
//!   `floor` is the single rounding from the f32 coordinate to fixed point.
//! - `floor(floor(256·px) / 256) = floor(px)` for every real `px`, so `x0 = X >> 8` is exactly
//!   the float reference's `floor(px)`: the integer path reads the same four taps, and only the
//!   fraction is truncated, by less than 1/256 px. Round-to-nearest would need `px·256 + 0.5`, a
//!   second f32 rounding, and could move `x0` to the next pixel.
//! - 1/256 of a feature pixel (1/32 of an input pixel at stride 8) is far below the feature
//!   resolution. Truncating the fraction by `δ < 1/256` moves the interpolated value by less than
//!   `δ · |Δ|` along each axis, where `Δ` is the code difference of the neighbouring taps: under
//!   255/256 of a code per axis in the worst case, under half a code where neighbours differ by
//!   less than 128 codes.
//! - With 8 bits the four weights sum to exactly `(256 − fx + fx)(256 − fy + fy) = 65536 = 2^16`,
//!   so a map of constant code `v` interpolates to exactly `v`, and the final shift by 16 is the
//!   only rounding of the interpolation.
//!
//! ## Why nothing overflows
//!
//! `|x − z| ≤ 255` and the weights of inside taps sum to at most `2^16`, so
//! `|acc| ≤ 255 · 2^16 < 2^24`. `acc / 2^16` is a convex combination of the codes `x − z` and of
//! 0 (taps outside), so `z + round(acc / 2^16)` lies between two int8 codes: the final clamp to
//! `[-128, 127]` never acts. Dimensions are at most [`MAX_WARP_DIM`]: pixel indices are exact in
//! f32 (below 2^24) and `|X| ≤ 256 · (MAX_WARP_DIM + 1) < 2^25`.
//!
//! ## Determinism of the f32 part
//!
//! The geometry (see [`crate::geometry`]) is written with a fixed order of operations; Rust never
//! contracts `a * b + c` into a fused multiply-add (it would have to be written as `mul_add`), f32
//! division is correctly rounded IEEE 754, and sine and cosine come from `libm`, not from the
//! platform. The same inputs therefore give the same `(px, py)` bits on x86-64 (SSE2), AArch64 and
//! Cortex-M4F/M7 (single-precision FPU), provided the FPU runs in its default mode:
//! round-to-nearest-even and no flush-to-zero (the reset default of FPSCR and FPCR). x87 (32-bit x86
//! without SSE2) is not a supported target: its extended precision changes the bits.
//!
//! # Squared-difference mean: exact definition
//!
//! The reference features `r` and the `K` warped features `w_k` are outputs of the same layer, so
//! they share `(s, z)` (the converter guarantees it), and `s(r − z) − s(w_k − z) = s(r − w_k)`:
//! the zero point cancels. For each element:
//!
//! ```text
//! acc = Σ_k (r − w_k)²                                             (i32)
//! out = requantize(acc, m, z_out, z_out, 127)       m = s² / (K · s_out)   (spec 2, ties toward +inf)
//! ```
//!
//! The cost is non-negative, so the lower clamp at `z_out` never acts: it is the fused-ReLU clamp of
//! spec 2. `acc ≤ K · 255² ≤ 8 · 65025 < 2^19` fits an i32; `K` is at most [`MAX_WARPED`], the
//! configuration's `MAX_OFFSETS`.

use core::ops::Range;

use crate::geometry::{grid_to_pixel, warp_to_grid, Intrinsics, RigidTransform};
use crate::kernels::check_part;
use crate::kernels::{
    check_len, check_scratch, check_zero_point, checked_len, nonzero, Buffer, Dim, KernelError, Operand, OutputRange,
    I8_MAX, I8_MIN,
};
use crate::quant::{requantize, Multiplier, MultiplierError};

/// Largest height and width [`warp_s8`] accepts: pixel indices stay exact in f32 and the Q8
/// coordinates far inside i32.
pub const MAX_WARP_DIM: usize = 1 << 16;

/// Fractional bits of the fixed-point sampling coordinate.
pub const COORD_FRAC_BITS: u32 = 8;

/// `2^COORD_FRAC_BITS`: one pixel in Q8.
pub const COORD_ONE: i32 = 1 << COORD_FRAC_BITS;

/// Most warped inputs [`squared_diff_mean_s8`] takes (`MAX_OFFSETS` of the configuration).
pub const MAX_WARPED: usize = crate::config::MAX_OFFSETS;

/// Shape of a warp and of its cost: an `[height][width][channels]` map (batch 1, NHWC). The
/// inverse depth of a warp is `[height][width]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WarpShape {
    /// Height of the feature grid (the same for the output), 1 to [`MAX_WARP_DIM`].
    pub height: usize,
    /// Width of the feature grid (the same for the output), 1 to [`MAX_WARP_DIM`].
    pub width: usize,
    /// Channels, at least 1.
    pub channels: usize,
}

impl WarpShape {
    /// An `[height][width][channels]` map.
    pub const fn new(height: usize, width: usize, channels: usize) -> Self {
        Self {
            height,
            width,
            channels,
        }
    }

    fn check(&self) -> Result<(), KernelError> {
        nonzero(self.height, Dim::InputHeight)?;
        nonzero(self.width, Dim::InputWidth)?;
        nonzero(self.channels, Dim::InputChannels)?;
        for (value, dim) in [(self.height, Dim::InputHeight), (self.width, Dim::InputWidth)] {
            if value > MAX_WARP_DIM {
                return Err(KernelError::DimensionTooLarge { dim, max: MAX_WARP_DIM });
            }
        }
        Ok(())
    }

    /// Length of a feature map, a warped map or a cost map: `height · width · channels`.
    pub fn map_len(&self) -> Result<usize, KernelError> {
        checked_len(Buffer::Input, &[self.height, self.width, self.channels])
    }

    /// Length of the inverse depth: `height · width`.
    pub fn grid_len(&self) -> Result<usize, KernelError> {
        checked_len(Buffer::InputB, &[self.height, self.width])
    }
}

/// Parameters of [`warp_s8`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WarpParams {
    /// Zero point `z` of the feature map, shared by the output, in `[-128, 127]`.
    pub zero_point: i32,
    /// Scale `s_inv` of the int16 inverse depth (`real = s_inv · q`), finite and positive.
    pub inverse_depth_scale: f32,
    /// Ratio of the network input to the feature grid (8), at least 1. The intrinsics passed to
    /// [`warp_s8`] are at the network input size and are rescaled by it.
    pub stride: u32,
}

impl WarpParams {
    /// Parameters for a feature zero point, an inverse-depth scale and a stride.
    pub const fn new(zero_point: i32, inverse_depth_scale: f32, stride: u32) -> Self {
        Self {
            zero_point,
            inverse_depth_scale,
            stride,
        }
    }

    /// Checks every parameter range [`warp_s8`] relies on. A zero stride is reported as
    /// [`Dim::StrideHeight`] (the warp has one stride for both axes).
    pub fn check(&self) -> Result<(), KernelError> {
        check_zero_point(Operand::Input, self.zero_point)?;
        if !(self.inverse_depth_scale.is_finite() && self.inverse_depth_scale > 0.0) {
            return Err(KernelError::InvalidScale(Operand::InputB));
        }
        nonzero(self.stride as usize, Dim::StrideHeight)
    }
}

/// Scratch bytes [`warp_s8`] and [`squared_diff_mean_s8`] need: 0.
pub fn scratch_bytes(_shape: &WarpShape) -> usize {
    0
}

/// The one rounding of a sampling coordinate (see the [module documentation](self)):
/// `floor(p · 256)` as a Q8 integer, or `None` when `p` is NaN, infinite, or outside
/// `[-2, size + 1]`, where every bilinear tap is outside a map of `size` pixels.
///
/// `size` must be at most [`MAX_WARP_DIM`] for the result to be exact (the kernel checks it).
#[inline]
pub fn pixel_to_q8(p: f32, size: usize) -> Option<i32> {
    let inside = pixel_in_range(p, size);
    // Exact product (power of two); the floor is the only rounding; |value| < 2^25.
    inside.then(|| floor_to_i32(p * COORD_ONE as f32))
}

/// `p ∈ [-2, size + 1]` (false for NaN), both comparisons evaluated (no short-circuit branch).
#[inline(always)]
fn pixel_in_range(p: f32, size: usize) -> bool {
    // size ≤ 2^16 is exact in f32, and so is size + 1. NaN fails both comparisons.
    (p >= -2.0) & (p <= size as f32 + 1.0)
}

/// `⌊x⌋` as an i32 for `|x| < 2^25`, without a data-dependent branch: the truncation toward zero
/// minus 1 where it lies above `x` (a negative non-integer). Exact: for `|t| < 2^24` the integer
/// `t` converts back exactly, and `|x| ≥ 2^24` is already an integer (`t = x`). Equal to
/// `libm::floorf(x) as i32` there, which branches on the exponent of `x`.
#[inline(always)]
pub fn floor_to_i32(x: f32) -> i32 {
    let t = x as i32;
    t - ((t as f32 > x) as i32)
}

/// Q8 coordinate of a point whose four bilinear taps lie outside every map (`x0 = -2`, `fx = 0`:
/// taps at -2 and -1).
pub const OUTSIDE_Q8: i32 = -2 * COORD_ONE;

/// The Q8 sampling point of pixel coordinates `(px, py)` over a `width × height` map, with no
/// data-dependent branch (the SIMD warps): `(pixel_to_q8(px, width), pixel_to_q8(py, height))`
/// where both are `Some`, otherwise `(OUTSIDE_Q8, OUTSIDE_Q8)`, whose taps are all outside the
/// map. A kernel that reads the code `z` for an outside tap (`x − z = 0`) then writes exactly `z`
/// for that pixel, the reference's result for `None`, by the same arithmetic as every other
/// pixel: the per-pixel instruction count does not depend on where the point lands.
#[inline(always)]
pub fn sample_point_q8(px: f32, py: f32, width: usize, height: usize) -> (i32, i32) {
    let inside = pixel_in_range(px, width) & pixel_in_range(py, height);
    let px = core::hint::select_unpredictable(inside, px, -2.0);
    let py = core::hint::select_unpredictable(inside, py, -2.0);
    (floor_to_i32(px * COORD_ONE as f32), floor_to_i32(py * COORD_ONE as f32))
}

/// The flat pixel index `ty · width + tx` of a tap and whether it is inside a `width × height`
/// map, with no data-dependent branch; the index is 0 outside. `tx, ty ≥ -2` (a sampling point
/// of [`sample_point_q8`] and its `+ 1` neighbours).
#[inline(always)]
pub fn tap_inside(tx: i32, ty: i32, width: usize, height: usize) -> (usize, bool) {
    // A negative coordinate sign-extends to a huge usize: one unsigned comparison per axis.
    let (tx, ty) = (tx as isize as usize, ty as isize as usize);
    let inside = (tx < width) & (ty < height);
    let index = ty.wrapping_mul(width).wrapping_add(tx);
    (core::hint::select_unpredictable(inside, index, 0), inside)
}

/// The four bilinear taps of a Q8 point over a `width × height` map: for each, the flat pixel
/// index `ty · width + tx` if the tap is inside the map (`None` outside: it contributes real 0),
/// and its weight; the weights sum to `2^16`.
pub fn bilinear_taps_q8(x: i32, y: i32, width: usize, height: usize) -> [(Option<usize>, i32); 4] {
    let (x0, fx) = (x >> COORD_FRAC_BITS, x & (COORD_ONE - 1));
    let (y0, fy) = (y >> COORD_FRAC_BITS, y & (COORD_ONE - 1));
    let inside = |tx: i32, ty: i32| {
        if tx >= 0 && ty >= 0 && (tx as usize) < width && (ty as usize) < height {
            Some(ty as usize * width + tx as usize)
        } else {
            None
        }
    };
    [
        (inside(x0, y0), (COORD_ONE - fx) * (COORD_ONE - fy)),
        (inside(x0 + 1, y0), fx * (COORD_ONE - fy)),
        (inside(x0, y0 + 1), (COORD_ONE - fx) * fy),
        (inside(x0 + 1, y0 + 1), fx * fy),
    ]
}

/// Warps the neighbour's feature map into the reference grid: see the
/// [module documentation](self) for the exact arithmetic.
///
/// `feature` and `output` are `[height][width][channels]` int8 with the same `(s, z)`;
/// `inverse_depth` is the reference's `[height][width]` int16 inverse depth; `pose` maps
/// reference-camera points into the neighbour camera (spec 5.5); `intrinsics` are
/// `[fx, fy, cx, cy]` at the network input size.
///
/// Every pose, intrinsics and inverse depth gives a defined output: an inverse depth ≤ 0 is depth
/// 0 (the point projects through the translation alone, with z clamped to 1e-5), and a NaN or
/// infinite coordinate (NaN pose, zero or NaN focal length, ...) gives `z` for that pixel.
///
/// The same as [`warp_s8_part`] on all `height · width` output pixels.
#[allow(clippy::too_many_arguments)]
pub fn warp_s8(
    shape: &WarpShape,
    params: &WarpParams,
    feature: &[i8],
    inverse_depth: &[i16],
    pose: &[f32; 6],
    intrinsics: &[f32; 4],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let pixels = shape.height.saturating_mul(shape.width);
    warp_s8_part(
        shape,
        params,
        feature,
        inverse_depth,
        pose,
        intrinsics,
        0..pixels,
        output,
        scratch,
    )
}

/// Checks every argument of a warp writing the output pixels `pixels` into a part of `out_len`
/// codes, with `scratch = (required, passed)` bytes: the checks of [`warp_s8_part`], in its order,
/// shared by every implementation.
pub(crate) fn check_warp(
    shape: &WarpShape,
    params: &WarpParams,
    feature_len: usize,
    inverse_depth_len: usize,
    pixels: &Range<usize>,
    out_len: usize,
    scratch: (usize, usize),
) -> Result<(), KernelError> {
    shape.check()?;
    let map_len = shape.map_len()?;
    check_len(Buffer::Input, map_len, feature_len)?;
    let grid_len = shape.grid_len()?;
    check_len(Buffer::InputB, grid_len, inverse_depth_len)?;
    check_part(pixels, grid_len)?;
    // pixels.len() ≤ height · width, so the product is at most `map_len`.
    check_len(Buffer::Output, pixels.len() * shape.channels, out_len)?;
    check_scratch(scratch.0, scratch.1)?;
    params.check()
}

/// Output pixels `pixels` (flat `v · width + u`, `pixels.end ≤ height · width`) of [`warp_s8`]:
/// the codes it writes to `output[pixels.start · C .. pixels.end · C]`, written to `out_part`
/// (exactly `pixels.len() · C` codes). `feature` and `inverse_depth` are the whole maps. The
/// geometry of each pixel is the same f32 computation as in the whole call, so a part gives the
/// same bits. All arguments are checked before `out_part` is written; an empty part is accepted;
/// a part outside `0..height · width` is [`KernelError::PartRange`].
#[allow(clippy::too_many_arguments)]
pub fn warp_s8_part(
    shape: &WarpShape,
    params: &WarpParams,
    feature: &[i8],
    inverse_depth: &[i16],
    pose: &[f32; 6],
    intrinsics: &[f32; 4],
    pixels: Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    check_warp(
        shape,
        params,
        feature.len(),
        inverse_depth.len(),
        &pixels,
        out_part.len(),
        (scratch_bytes(shape), scratch.len()),
    )?;

    let WarpShape {
        height: h,
        width: w,
        channels: c,
    } = *shape;
    let z = params.zero_point;
    // Both fit u32 (≤ MAX_WARP_DIM).
    let (w32, h32) = (w as u32, h as u32);
    let k = Intrinsics::from_array(*intrinsics).feature_grid(params.stride);
    let t = RigidTransform::from_pose(pose);
    for (pixel, out) in pixels.zip(out_part.chunks_exact_mut(c)) {
        let (v, u) = (pixel / w, pixel % w);
        let inv = inverse_depth[pixel] as f32 * params.inverse_depth_scale;
        let g = warp_to_grid(&k, &t, u as u32, v as u32, inv, w32, h32);
        let px = grid_to_pixel(g[0], w32);
        let py = grid_to_pixel(g[1], h32);
        let (Some(x), Some(y)) = (pixel_to_q8(px, w), pixel_to_q8(py, h)) else {
            out.fill(z as i8);
            continue;
        };
        let taps = bilinear_taps_q8(x, y, w, h);
        for (ch, o) in out.iter_mut().enumerate() {
            let mut acc = 0i32;
            for &(index, weight) in &taps {
                if let Some(index) = index {
                    acc += weight * (feature[index * c + ch] as i32 - z);
                }
            }
            // |acc| < 2^24: no overflow; the clamp never acts (module documentation).
            *o = (z + ((acc + (1 << 15)) >> 16)).clamp(I8_MIN, I8_MAX) as i8;
        }
    }
    Ok(())
}

/// Parameters of [`squared_diff_mean_s8`], computed by the converter
/// ([`SquaredDiffMeanParams::from_scales`]). The input zero point is not needed: it cancels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SquaredDiffMeanParams {
    /// `m = s² / (K · s_out)`.
    pub multiplier: Multiplier,
    /// Output zero point `z_out`, in `[-128, 127]`; the output clamp is `[z_out, 127]`.
    pub output_zero_point: i32,
}

impl SquaredDiffMeanParams {
    /// Offline (converter side, f64): the parameters for `count` (K) warped inputs sharing the
    /// reference's scale `s`, and the output `(s_out, z_out)`.
    ///
    /// A scale that is not finite and positive, or `count = 0`, is reported as
    /// [`MultiplierError::NotFiniteOrNegative`]; a multiplier that is too large as
    /// [`MultiplierError::TooLarge`]. The zero point and the count limit are checked by the
    /// kernel.
    pub fn from_scales(s: f64, count: usize, s_out: f64, z_out: i32) -> Result<Self, MultiplierError> {
        for v in [s, s_out] {
            if !(v.is_finite() && v > 0.0) {
                return Err(MultiplierError::NotFiniteOrNegative(v));
            }
        }
        let m = s * s / (count as f64 * s_out);
        Ok(Self {
            multiplier: Multiplier::from_real(m)?,
            output_zero_point: z_out,
        })
    }

    /// Checks every parameter range [`squared_diff_mean_s8`] relies on.
    pub fn check(&self) -> Result<(), KernelError> {
        check_zero_point(Operand::Output, self.output_zero_point)?;
        if !self.multiplier.is_valid() {
            return Err(KernelError::InvalidMultiplier {
                operand: Operand::Output,
                index: 0,
            });
        }
        Ok(())
    }
}

/// The cost `mean_k (r − w_k)²` in real terms, elementwise: see the [module documentation](self).
///
/// `reference`, every `warped[k]` and `output` are `[height][width][channels]` int8; the number of
/// warped maps is K, 1 to [`MAX_WARPED`], and must be the count the multiplier was built for.
///
/// The same as [`squared_diff_mean_s8_part`] on all `height · width` pixels.
pub fn squared_diff_mean_s8(
    shape: &WarpShape,
    params: &SquaredDiffMeanParams,
    reference: &[i8],
    warped: &[&[i8]],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let pixels = shape.height.saturating_mul(shape.width);
    squared_diff_mean_s8_part(shape, params, reference, warped, 0..pixels, output, scratch)
}

/// Checks every argument of a squared-difference mean writing the pixels `pixels` into a part of
/// `out_len` codes, with `scratch = (required, passed)` bytes: the checks of
/// [`squared_diff_mean_s8_part`], in its order, shared by every implementation.
pub(crate) fn check_squared_diff_mean(
    shape: &WarpShape,
    params: &SquaredDiffMeanParams,
    reference: &[i8],
    warped: &[&[i8]],
    pixels: &Range<usize>,
    out_len: usize,
    scratch: (usize, usize),
) -> Result<(), KernelError> {
    shape.check()?;
    let len = shape.map_len()?;
    if warped.is_empty() || warped.len() > MAX_WARPED {
        return Err(KernelError::InputCount {
            count: warped.len(),
            max: MAX_WARPED,
        });
    }
    check_len(Buffer::Input, len, reference.len())?;
    for wk in warped {
        check_len(Buffer::InputB, len, wk.len())?;
    }
    // height · width ≤ len fits (`map_len` passed).
    check_part(pixels, shape.height * shape.width)?;
    check_len(Buffer::Output, pixels.len() * shape.channels, out_len)?;
    check_scratch(scratch.0, scratch.1)?;
    params.check()
}

/// Pixels `pixels` (flat `v · width + u`, `pixels.end ≤ height · width`) of
/// [`squared_diff_mean_s8`]: the codes it writes to `output[pixels.start · C .. pixels.end · C]`,
/// written to `out_part` (exactly `pixels.len() · C` codes). `reference` and every `warped[k]`
/// are the whole maps. All arguments are checked before `out_part` is written; an empty part is
/// accepted; a part outside `0..height · width` is [`KernelError::PartRange`].
pub fn squared_diff_mean_s8_part(
    shape: &WarpShape,
    params: &SquaredDiffMeanParams,
    reference: &[i8],
    warped: &[&[i8]],
    pixels: Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    check_squared_diff_mean(
        shape,
        params,
        reference,
        warped,
        &pixels,
        out_part.len(),
        (scratch_bytes(shape), scratch.len()),
    )?;
    let range = OutputRange::relu(params.output_zero_point);
    let first = pixels.start * shape.channels;
    for (i, (o, &r)) in out_part
        .iter_mut()
        .zip(&reference[first..])
        .enumerate()
        .map(|(j, x)| (first + j, x))
    {
        let mut acc = 0i32;
        for wk in warped {
            let d = r as i32 - wk[i] as i32;
            // ≤ MAX_WARPED · 255² < 2^19.
            acc += d * d;
        }
        *o = requantize(acc, params.multiplier, params.output_zero_point, range.lo, range.hi) as i8;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `floor_to_i32` is `libm::floorf(x) as i32` over the range the warp uses (|x| < 2^25):
    /// every f32 at a stride of bit patterns, and every value within a few ulps of an integer.
    #[test]
    fn branchless_floor_matches_libm() {
        let check = |x: f32| assert_eq!(floor_to_i32(x), libm::floorf(x) as i32, "{x:e}");
        for sign in [0u32, 1 << 31] {
            // Positive f32 below 2^25 have bit patterns below 0x4c00_0000.
            for bits in (0..0x4c00_0000u32).step_by(251) {
                check(f32::from_bits(bits | sign));
            }
        }
        for i in (-600..600)
            .chain((1 << 24) - 4..(1 << 24) + 4)
            .chain((1 << 25) - 8..(1 << 25))
        {
            let x = i as f32;
            let (mut lo, mut hi) = (x, x);
            for _ in 0..4 {
                check(lo);
                check(hi);
                hi = libm::nextafterf(hi, f32::INFINITY);
                lo = libm::nextafterf(lo, f32::NEG_INFINITY);
            }
        }
    }

    /// `sample_point_q8` is `pixel_to_q8` of both coordinates where both are inside, and a point
    /// with every tap outside the map otherwise.
    #[test]
    fn branchless_sample_point_matches_pixel_to_q8() {
        let (w, h) = (12usize, 5usize);
        let specials = [
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            -2.0001,
            -2.0,
            -1.0,
            -0.0,
            13.0,
            13.001,
            6.0,
        ];
        let coords = || (-40..=70).map(|i| i as f32 * 0.2371).chain(specials);
        for px in coords() {
            for py in coords() {
                let (x, y) = sample_point_q8(px, py, w, h);
                match (pixel_to_q8(px, w), pixel_to_q8(py, h)) {
                    (Some(ex), Some(ey)) => assert_eq!((x, y), (ex, ey), "{px} {py}"),
                    _ => {
                        assert_eq!((x, y), (OUTSIDE_Q8, OUTSIDE_Q8), "{px} {py}");
                        let taps = bilinear_taps_q8(x, y, w, h);
                        assert!(taps.iter().all(|t| t.0.is_none()), "{px} {py}");
                    }
                }
                for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                    let (tx, ty) = ((x >> COORD_FRAC_BITS) + dx, (y >> COORD_FRAC_BITS) + dy);
                    let (index, inside) = tap_inside(tx, ty, w, h);
                    let expect = (tx >= 0 && ty >= 0 && (tx as usize) < w && (ty as usize) < h)
                        .then(|| ty as usize * w + tx as usize);
                    assert_eq!(inside.then_some(index), expect, "{tx} {ty}");
                    assert!(inside || index == 0);
                }
            }
        }
    }
}
