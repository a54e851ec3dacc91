//! The checks of the ops that pool, resample and move data: max and adaptive average pooling,
//! bilinear resize, pixel shuffle, pad, crop, channel slice and concatenation.

use super::{hw, OpCheck};
use crate::model::Error;
use crate::program::DType::I8;
use crate::program::Op;

/// Checks op `o` of this family (any other: [`Error::Param`]).
pub(super) fn check(c: &OpCheck<'_, '_>, o: &Op) -> Result<(), Error> {
    match o {
        Op::MaxPool {
            input,
            output,
            kernel,
            stride,
            pad,
        } => {
            let (i, y) = (c.tensor(*input, I8)?, c.tensor(*output, I8)?);
            if *kernel == 0 || *stride == 0 || pad >= kernel {
                return Err(c.param());
            }
            let dim = |n: u32| {
                (n as u64 + 2 * *pad as u64)
                    .checked_sub(*kernel as u64)
                    .map(|v| v / *stride as u64 + 1)
            };
            c.shape(
                i.c == y.c && dim(i.h) == Some(y.h as u64) && dim(i.w) == Some(y.w as u64),
                *output,
            )?;
        }
        Op::AdaptiveAvgPool { input, output } | Op::ResizeBilinear { input, output } => {
            let (i, y) = (c.tensor(*input, I8)?, c.tensor(*output, I8)?);
            c.shape(i.c == y.c && i.zero_point == y.zero_point, *output)?;
        }
        Op::PixelShuffle { input, output, factor } => {
            let (i, y) = (c.tensor(*input, I8)?, c.tensor(*output, I8)?);
            let f = *factor as u64;
            c.shape(
                // `y.c · f²` can exceed u64 for a hostile factor (found by fuzzing); the
                // side products cannot (u32 · u32).
                f > 0
                    && (y.c as u64).checked_mul(f * f) == Some(i.c as u64)
                    && y.h as u64 == i.h as u64 * f
                    && y.w as u64 == i.w as u64 * f,
                *output,
            )?;
        }
        Op::Pad { input, output } | Op::Crop { input, output } => {
            let (i, y) = (c.tensor(*input, I8)?, c.tensor(*output, I8)?);
            let grows = y.h >= i.h && y.w >= i.w;
            let shrinks = y.h <= i.h && y.w <= i.w;
            let ok = if matches!(o, Op::Pad { .. }) { grows } else { shrinks };
            c.shape(ok && i.c == y.c && i.zero_point == y.zero_point, *output)?;
        }
        Op::Slice {
            input,
            output,
            start,
            requant,
        } => {
            let (i, y) = (c.tensor(*input, I8)?, c.tensor(*output, I8)?);
            c.shape(
                hw(&i) == hw(&y) && start.checked_add(y.c).is_some_and(|e| e <= i.c),
                *output,
            )?;
            if let Some(m) = requant {
                c.mult(m)?;
            }
        }
        Op::Concat { output, inputs } => {
            let y = c.tensor(*output, I8)?;
            let mut channels = 0u64;
            for ci in inputs {
                let d = c.tensor(ci.tensor, I8)?;
                c.shape(hw(&d) == hw(&y), ci.tensor)?;
                channels += d.c as u64;
                if let Some(m) = &ci.requant {
                    c.mult(m)?;
                }
            }
            c.shape(!inputs.is_empty() && channels == y.c as u64, *output)?;
        }
        _ => return Err(c.param()),
    }
    Ok(())
}
