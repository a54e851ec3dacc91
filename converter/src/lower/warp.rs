//! Lowering of the warp family (runtime `kernels::reference::warp`): the feature warp into the
//! reference view and the squared-difference cost of the warped features (both on the one
//! shared int8 feature range).

use super::context::{perr, Io, L};
use super::LowerError;
use ctadepth_runtime::kernels::reference::warp::SquaredDiffMeanParams;
use ctadepth_runtime::program::Op;

/// Lowers a feature warp (bilinear `grid_sample` by inverse depth, pose and intrinsics) into
/// `warp_s8`.
pub(super) fn warp(l: &mut L<'_>, io: &Io, stride: usize) -> Result<(), LowerError> {
    let ins = &io.ins;
    l.ops.push(Op::Warp {
        feature: ins[0] as u32,
        inverse_depth: ins[1] as u32,
        pose: ins[2] as u32,
        intrinsics: ins[3] as u32,
        output: io.o32(),
        inverse_depth_scale: l.q[ins[1]].scale,
        stride: stride as u32,
    });
    Ok(())
}

/// Lowers the mean squared difference of the warped features to the reference into
/// `squared_diff_mean_s8`.
pub(super) fn squared_diff_mean(l: &mut L<'_>, io: &Io) -> Result<(), LowerError> {
    let (out, o32, ins, name) = (io.out, io.o32(), &io.ins, io.name.as_str());
    let r = l.q[ins[0]];
    for &w in &ins[1..] {
        if (l.q[w].scale, l.q[w].zp) != (r.scale, r.zp) {
            return Err(perr(name, "warped and reference features have different parameters"));
        }
    }
    let yq = l.q[out];
    let p = SquaredDiffMeanParams::from_scales(r.scale as f64, ins.len() - 1, yq.scale as f64, yq.zp)
        .map_err(|e| perr(name, e))?;
    let mut warped = heapless::Vec::new();
    for &w in &ins[1..] {
        warped
            .push(w as u32)
            .map_err(|_| perr(name, "too many warped inputs"))?;
    }
    l.ops.push(Op::SquaredDiffMean {
        reference: ins[0] as u32,
        warped,
        output: o32,
        multiplier: p.multiplier,
    });
    Ok(())
}
