//! The checks of the pose and output ops: pose add, pose mean, pose to map and the depth output.

use super::OpCheck;
use crate::model::Error;
use crate::program::DType::{F32, I16, I8};
use crate::program::Op;

/// Checks op `o` of this family (any other: [`Error::Param`]).
pub(super) fn check(c: &OpCheck<'_, '_>, o: &Op) -> Result<(), Error> {
    match o {
        Op::AddPose { a, b, output } => {
            for v in [*a, *b, *output] {
                c.shape(c.tensor(v, F32)?.elements() == 6, v)?;
            }
        }
        Op::PoseMean { input, output, scale } => {
            let (i, y) = (c.tensor(*input, I8)?, c.tensor(*output, F32)?);
            c.shape(i.c == 6 && y.elements() == 6, *output)?;
            if !(scale.is_finite() && *scale > 0.0) {
                return Err(c.param());
            }
        }
        Op::PoseToMap { input, output, scale } => {
            let (i, y) = (c.tensor(*input, F32)?, c.tensor(*output, I8)?);
            c.shape(i.elements() == 6 && y.c == 6, *output)?;
            if !(scale.is_finite() && *scale > 0.0) {
                return Err(c.param());
            }
        }
        Op::DepthOutput { input, scale } => {
            let d = c.tensor(*input, I16)?;
            let (net_h, net_w) = c.model.input_size();
            c.shape((d.h as usize, d.w as usize, d.c) == (net_h, net_w, 1), *input)?;
            if !(scale.is_finite() && *scale > 0.0) {
                return Err(c.param());
            }
        }
        _ => return Err(c.param()),
    }
    Ok(())
}
