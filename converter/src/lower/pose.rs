//! Lowering of the family at the f32 boundary (runtime `kernels::reference::pose`): the pose
//! head's mean, the pose broadcast and the final inverse depth into the caller's depth (the pose
//! update `add_pose` is an add, lowered in [`super::elementwise`]).

use super::context::{Io, L};
use super::LowerError;
use ctadepth_runtime::program::Op;

/// Lowers the pose head's mean of a 6-channel map into `pose_mean_s8` (F32 pose).
pub(super) fn pose_mean(l: &mut L<'_>, io: &Io) -> Result<(), LowerError> {
    let x = l.src8(io.ins[0], None)?;
    l.ops.push(Op::PoseMean {
        input: x,
        output: io.o32(),
        scale: l.q[x as usize].scale,
    });
    Ok(())
}

/// Lowers the broadcast of an F32 pose to a map into `pose_to_map_s8`.
pub(super) fn broadcast(l: &mut L<'_>, io: &Io) -> Result<(), LowerError> {
    l.ops.push(Op::PoseToMap {
        input: io.ins[0] as u32,
        output: io.o32(),
        scale: l.q[io.out].scale,
    });
    Ok(())
}

/// Lowers depth from the inverse depth into `inverse_depth_to_output` (the caller's f32 slices).
pub(super) fn depth_from_inverse(l: &mut L<'_>, io: &Io) -> Result<(), LowerError> {
    l.ops.push(Op::DepthOutput {
        input: io.ins[0] as u32,
        scale: l.q[io.ins[0]].scale,
    });
    Ok(())
}
