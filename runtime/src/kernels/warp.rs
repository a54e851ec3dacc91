//! The warp family's driver, shared by every SIMD path: the feature warp by inverse depth and
//! pose, and the cost map (mean squared difference against the warped neighbours).
//!
//! A part kernel checks its arguments with the reference's own `check_*` function (the same
//! checks in the same order, so the same errors) and hands them to the path's inner loop
//! ([`WarpLoops`]), the only per-ISA code. No scratch on any path.

use core::ops::Range;

use crate::kernels::reference::warp::{
    check_squared_diff_mean, check_warp, scratch_bytes as warp_scratch_bytes, SquaredDiffMeanParams, WarpParams,
    WarpShape,
};
use crate::kernels::KernelError;

/// The inner loops of one ISA, with the reference's bytes.
///
/// # Safety (of every method)
/// The arguments passed the reference's check as stated; `self` proves the CPU runs the
/// method's instructions.
pub(crate) trait WarpLoops: Copy {
    /// Pixels `pixels` of the warped feature into `out`; the arguments passed `check_warp`.
    #[allow(clippy::too_many_arguments)]
    unsafe fn warp(
        self,
        shape: &WarpShape,
        params: &WarpParams,
        feature: &[i8],
        inverse_depth: &[i16],
        pose: &[f32; 6],
        intrinsics: &[f32; 4],
        pixels: Range<usize>,
        out: &mut [i8],
    );
    /// The cost map of codes `first .. first + out.len()` of the maps (`reference` and every
    /// `warped[k]` whole) into `out`; the arguments passed `check_squared_diff_mean`.
    unsafe fn squared_diff_mean(
        self,
        params: &SquaredDiffMeanParams,
        reference: &[i8],
        warped: &[&[i8]],
        first: usize,
        out: &mut [i8],
    );
}

/// [`warp_s8_part`](crate::kernels::reference::warp::warp_s8_part) on `cpu`'s inner loop.
#[allow(clippy::too_many_arguments)]
pub(crate) fn warp_s8_part<L: WarpLoops>(
    cpu: L,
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
    let scratch = (warp_scratch_bytes(shape), scratch.len());
    check_warp(
        shape,
        params,
        feature.len(),
        inverse_depth.len(),
        &pixels,
        out_part.len(),
        scratch,
    )?;
    // SAFETY: every length was checked.
    unsafe {
        cpu.warp(
            shape,
            params,
            feature,
            inverse_depth,
            pose,
            intrinsics,
            pixels,
            out_part,
        )
    };
    Ok(())
}

/// [`squared_diff_mean_s8_part`](crate::kernels::reference::warp::squared_diff_mean_s8_part) on
/// `cpu`'s inner loop.
#[allow(clippy::too_many_arguments)]
pub(crate) fn squared_diff_mean_s8_part<L: WarpLoops>(
    cpu: L,
    shape: &WarpShape,
    params: &SquaredDiffMeanParams,
    reference: &[i8],
    warped: &[&[i8]],
    pixels: Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let scratch = (warp_scratch_bytes(shape), scratch.len());
    check_squared_diff_mean(shape, params, reference, warped, &pixels, out_part.len(), scratch)?;
    let first = pixels.start * shape.channels;
    // SAFETY: `reference` and every `warped[k]` hold the whole map, of which
    // `first .. first + out_part.len()` is the part; 1 to MAX_WARPED maps (checked).
    unsafe { cpu.squared_diff_mean(params, reference, warped, first, out_part) };
    Ok(())
}
