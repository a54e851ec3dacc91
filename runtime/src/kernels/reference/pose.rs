//! Kernels at the f32 boundary of the integer path: the pose head's mean (spec 0.1b, 1.I), the
//! pose broadcast, the pose update, and the conversion of the int16 inverse depth to the caller's
//! f32 inverse depth and depth.
//!
//! The pose is six numbers, and quantization spec 1 allows f32 for it: these kernels use f32 with a
//! fixed order of operations and no fused multiply-add (Rust never contracts `a * b + c`), so the
//! bits are the same on every target (see the determinism note of [`super::warp`]). Every count
//! and sum is an exact integer first; each f32 step below is one IEEE 754 operation, rounded to
//! nearest even.
//!
//! # Pose mean: exact definition
//!
//! For a 6-channel int8 map `x[h][w][6]` (`real = s·(x − z)`), `n = h·w`, channel `c`:
//!
//! ```text
//! d_c    = Σ_pixels x[·][·][c] − z·n                      (i64, exact)
//! mean_c = ((d_c as f32) / (n as f32)) · s                  (two f32 roundings, in this order)
//! out_c  = mean_c for c < 3;   mean_c · 0.01f32 for c ≥ 3   (the rotation part, DRO PoseHead)
//! ```
//!
//! `|d_c| ≤ 255·n`, so `d_c` and `n` convert to f32 exactly while `n ≤ 65793` (`255·n < 2^24`;
//! the network's pose maps have `n = 4800`); larger maps round the conversion, still
//! deterministically.
//!
//! # Pose to map: exact definition
//!
//! For output params `(s, z)`, one code per channel, filled into every pixel:
//!
//! ```text
//! code_c = clamp(roundf(pose[c] / s) + z, -128, 127)
//! ```
//!
//! with `roundf` rounding half away from zero (exact: rounding to an integer has no error), the
//! f32 division correctly rounded, and the cast to an integer saturating (NaN → 0, i.e. code `z`).
//! This is the rounding the converter uses to quantize f32 values (`QuantParams::fake_quantize`),
//! so the simulated and the integer broadcast agree code for code. (Spec 2's ties-toward-+inf rule
//! is for requantizing integer accumulators; this is a float quantization.)
//!
//! # Inverse depth output
//!
//! `inv = (q as f32) · s_inv`, `depth = depth_from_inverse(inv)` (`1 / max(inv, 1e-6)`, 0 where
//! `inv ≤ 0`), the rule of every warp and of the output (spec 0.1b).

use crate::geometry::depth_from_inverse;
use crate::kernels::{
    check_len, check_scratch, check_zero_point, checked_len, nonzero, Buffer, Dim, KernelError, Operand, I8_MAX, I8_MIN,
};

/// Channels of a pose map: `[t_x, t_y, t_z, r_x, r_y, r_z]`.
pub const POSE_CHANNELS: usize = 6;

/// First rotation channel: channels `3..6` of a pose head's mean are scaled by
/// [`POSE_ROTATION_SCALE`].
pub const POSE_ROTATION_START: usize = 3;

/// Factor of the rotation part of a pose head (DRO PoseHead: `× 0.01`).
pub const POSE_ROTATION_SCALE: f32 = 0.01;

/// A `[height][width]` grid: a pose map is `[height][width][6]`, an inverse depth
/// `[height][width]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GridShape {
    /// Height, at least 1.
    pub height: usize,
    /// Width, at least 1.
    pub width: usize,
}

impl GridShape {
    /// A `[height][width]` grid.
    pub const fn new(height: usize, width: usize) -> Self {
        Self { height, width }
    }

    fn check(&self) -> Result<(), KernelError> {
        nonzero(self.height, Dim::InputHeight)?;
        nonzero(self.width, Dim::InputWidth)
    }

    /// Pixels: `height · width` (the length of an inverse depth).
    pub fn grid_len(&self) -> Result<usize, KernelError> {
        checked_len(Buffer::Input, &[self.height, self.width])
    }

    /// Length of a pose map: `height · width · 6`.
    pub fn pose_map_len(&self) -> Result<usize, KernelError> {
        checked_len(Buffer::Input, &[self.height, self.width, POSE_CHANNELS])
    }
}

/// Quantization `(s, z)` of a pose map: the input of [`pose_mean_s8`], the output of
/// [`pose_to_map_s8`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseMapParams {
    /// Scale `s` (`real = s · (q − z)`), finite and positive.
    pub scale: f32,
    /// Zero point `z`, in `[-128, 127]`.
    pub zero_point: i32,
}

impl PoseMapParams {
    /// The map's `(s, z)`.
    pub const fn new(scale: f32, zero_point: i32) -> Self {
        Self { scale, zero_point }
    }

    /// Checks the scale and the zero point; `operand` names the map in errors.
    pub fn check(&self, operand: Operand) -> Result<(), KernelError> {
        check_zero_point(operand, self.zero_point)?;
        check_scale(operand, self.scale)
    }

    /// The code of the real value `p`: `clamp(roundf(p / s) + z)` (module documentation).
    pub fn quantize(&self, p: f32) -> i8 {
        // Saturating cast, NaN → 0; i64 so that adding z cannot overflow.
        let r = libm::roundf(p / self.scale) as i32 as i64;
        (r + self.zero_point as i64).clamp(I8_MIN as i64, I8_MAX as i64) as i8
    }
}

/// Parameters of [`inverse_depth_to_output`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InverseDepthParams {
    /// Scale `s_inv` of the int16 inverse depth (`real = s_inv · q`), finite and positive.
    pub scale: f32,
}

impl InverseDepthParams {
    /// The inverse depth's scale.
    pub const fn new(scale: f32) -> Self {
        Self { scale }
    }

    /// Checks the scale.
    pub fn check(&self) -> Result<(), KernelError> {
        check_scale(Operand::Input, self.scale)
    }
}

fn check_scale(operand: Operand, scale: f32) -> Result<(), KernelError> {
    if scale.is_finite() && scale > 0.0 {
        Ok(())
    } else {
        Err(KernelError::InvalidScale(operand))
    }
}

/// Scratch bytes of every kernel here: 0.
pub fn scratch_bytes(_shape: &GridShape) -> usize {
    0
}

/// The pose head's output: the mean over `H, W` of each channel of an int8 `[h][w][6]` map, in
/// real terms, with the rotation channels × 0.01 (see the [module documentation](self)).
pub fn pose_mean_s8(
    shape: &GridShape,
    params: &PoseMapParams,
    input: &[i8],
    output: &mut [f32; POSE_CHANNELS],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    shape.check()?;
    check_len(Buffer::Input, shape.pose_map_len()?, input.len())?;
    check_scratch(scratch_bytes(shape), scratch.len())?;
    params.check(Operand::Input)?;
    let n = shape.grid_len()?;
    let mut sums = [0i64; POSE_CHANNELS];
    for px in input.chunks_exact(POSE_CHANNELS) {
        for (s, &q) in sums.iter_mut().zip(px) {
            *s += q as i64;
        }
    }
    // n ≤ isize::MAX / 6 (a slice of 6n bytes exists), so z · n fits an i64.
    let zn = params.zero_point as i64 * n as i64;
    for (c, (o, &sum)) in output.iter_mut().zip(&sums).enumerate() {
        let mean = (((sum - zn) as f32) / (n as f32)) * params.scale;
        *o = if c >= POSE_ROTATION_START {
            mean * POSE_ROTATION_SCALE
        } else {
            mean
        };
    }
    Ok(())
}

/// Broadcasts a pose to an int8 `[h][w][6]` map with the output's `(s, z)` (see the
/// [module documentation](self)). Any pose gives a defined map (NaN → code `z`, ±∞ → the clamp).
pub fn pose_to_map_s8(
    shape: &GridShape,
    params: &PoseMapParams,
    pose: &[f32; POSE_CHANNELS],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    shape.check()?;
    check_len(Buffer::Output, shape.pose_map_len()?, output.len())?;
    check_scratch(scratch_bytes(shape), scratch.len())?;
    params.check(Operand::Output)?;
    let codes = pose.map(|p| params.quantize(p));
    for px in output.chunks_exact_mut(POSE_CHANNELS) {
        px.copy_from_slice(&codes);
    }
    Ok(())
}

/// The additive pose update `P + ΔP` (spec 1.I), one f32 addition per component.
pub fn add_pose(pose: &[f32; POSE_CHANNELS], delta: &[f32; POSE_CHANNELS]) -> [f32; POSE_CHANNELS] {
    core::array::from_fn(|i| pose[i] + delta[i])
}

/// The caller's output format: the int16 inverse depth `[h][w]` as f32 inverse depth and f32 depth
/// (see the [module documentation](self)). `input`, `inverse_depth` and `depth` hold `h·w` values.
pub fn inverse_depth_to_output(
    shape: &GridShape,
    params: &InverseDepthParams,
    input: &[i16],
    inverse_depth: &mut [f32],
    depth: &mut [f32],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    shape.check()?;
    let n = shape.grid_len()?;
    check_len(Buffer::Input, n, input.len())?;
    check_len(Buffer::Output, n, inverse_depth.len())?;
    check_len(Buffer::OutputB, n, depth.len())?;
    check_scratch(scratch_bytes(shape), scratch.len())?;
    params.check()?;
    for ((&q, inv), d) in input.iter().zip(inverse_depth.iter_mut()).zip(depth.iter_mut()) {
        *inv = q as f32 * params.scale;
        *d = depth_from_inverse(*inv);
    }
    Ok(())
}
