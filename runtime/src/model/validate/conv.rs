//! The checks of the convolution ([`Op::Conv`]): shape, packed weights, bias and multipliers.

use super::OpCheck;
use crate::kernels::packed::PackedLayout;
use crate::kernels::reference::{check_packed_weights, PackedConv2dParams};
use crate::kernels::OutputRange;
use crate::model::{conv_shape, Error};
use crate::program::DType::I8;
use crate::program::Op;
use crate::quant::Multiplier;

/// Checks op `o` of this family (any other: [`Error::Param`]).
pub(super) fn check(c: &OpCheck<'_, '_>, o: &Op) -> Result<(), Error> {
    match o {
        Op::Conv {
            input,
            output,
            kernel,
            stride,
            pad,
            weights,
            bias,
            multipliers,
            ..
        } => {
            let (i, y) = (c.tensor(*input, I8)?, c.tensor(*output, I8)?);
            let s = conv_shape(&i, &y, *kernel, *stride, *pad);
            let dims = s.output_dims().map_err(|_| c.param())?;
            c.shape(dims == (y.h as usize, y.w as usize), *output)?;
            let layout = PackedLayout::of(&s).map_err(|_| c.param())?;
            let wl = layout.len().map_err(|_| c.param())?;
            c.item(*weights, wl)?;
            c.item(*bias, 4 * y.c as usize)?;
            // The O(weights) checks, once here instead of in every run (the kernels rely on
            // them; see `check_packed_weights`).
            let params = PackedConv2dParams {
                weights: c.item_i8(*weights)?,
                bias: c.item_i32(*bias)?,
                multipliers: &[],
                input_zero_point: i.zero_point,
                output_zero_point: y.zero_point,
                range: OutputRange::FULL,
            };
            check_packed_weights(&s, &params).map_err(|error| Error::Kernel { op: c.op, error })?;
            c.item(*multipliers, 8 * y.c as usize)?;
            let m = c.item_i32(*multipliers)?;
            for p in m.chunks_exact(2) {
                c.mult(&Multiplier {
                    mantissa: p[0],
                    shift: p[1],
                })?;
            }
            c.staging(y.c as usize)?;
        }
        _ => return Err(c.param()),
    }
    Ok(())
}
