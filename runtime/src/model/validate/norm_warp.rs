//! The checks of the normalizations (group and layer norm, with their per-channel constants) and
//! of the warp and its photometric cost (squared difference mean).

use super::{hw, same, OpCheck};
use crate::format::ItemRef;
use crate::model::Error;
use crate::program::DType::{F32, I16, I8};
use crate::program::Op;
use crate::quant::Multiplier;

/// Checks op `o` of this family (any other: [`Error::Param`]).
pub(super) fn check(c: &OpCheck<'_, '_>, o: &Op) -> Result<(), Error> {
    match o {
        Op::GroupNorm {
            input,
            output,
            channels,
            groups,
            ..
        } => {
            let (i, y) = (c.tensor(*input, I8)?, c.tensor(*output, I8)?);
            c.shape(same(&i, &y) && *groups > 0 && i.c.is_multiple_of(*groups), *output)?;
            c.item(*channels, 16 * y.c as usize)?;
            norm_channels(c, *channels)?;
            c.staging(y.c as usize)?;
        }
        Op::LayerNorm {
            input,
            output,
            channels,
            ..
        } => {
            let (i, y) = (c.tensor(*input, I8)?, c.tensor(*output, I8)?);
            c.shape(same(&i, &y), *output)?;
            c.item(*channels, 16 * y.c as usize)?;
            norm_channels(c, *channels)?;
            c.staging(y.c as usize)?;
        }
        Op::Warp {
            feature,
            inverse_depth,
            pose,
            intrinsics,
            output,
            inverse_depth_scale,
            stride,
        } => {
            let (f, d, y) = (
                c.tensor(*feature, I8)?,
                c.tensor(*inverse_depth, I16)?,
                c.tensor(*output, I8)?,
            );
            c.shape(
                same(&f, &y) && hw(&d) == hw(&y) && d.c == 1 && f.zero_point == y.zero_point,
                *output,
            )?;
            c.shape(c.tensor(*pose, F32)?.elements() == 6, *pose)?;
            c.shape(c.tensor(*intrinsics, F32)?.elements() == 4, *intrinsics)?;
            if !(inverse_depth_scale.is_finite() && *inverse_depth_scale > 0.0) || *stride == 0 {
                return Err(c.param());
            }
        }
        Op::SquaredDiffMean {
            reference,
            warped,
            output,
            multiplier,
        } => {
            let (r, y) = (c.tensor(*reference, I8)?, c.tensor(*output, I8)?);
            c.shape(same(&r, &y) && !warped.is_empty(), *output)?;
            for w in warped {
                c.shape(same(&c.tensor(*w, I8)?, &r), *w)?;
            }
            c.mult(multiplier)?;
        }
        _ => return Err(c.param()),
    }
    Ok(())
}

/// Checks a norm's per-channel constants `r` (4 i32 per channel: gamma mantissa, gamma shift,
/// gamma negative, beta).
fn norm_channels(c: &OpCheck<'_, '_>, r: ItemRef) -> Result<(), Error> {
    let v = c.item_i32(r)?;
    for e in v.chunks_exact(4) {
        let m = Multiplier {
            mantissa: e[0],
            shift: e[1],
        };
        if !m.is_valid() || !(0..=1).contains(&e[2]) {
            return Err(Error::Multiplier(c.op));
        }
    }
    Ok(())
}
