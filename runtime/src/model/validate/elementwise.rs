//! The checks of the element-wise ops: lookup tables, requantization, int8 and int16 adds, the Q15
//! product and the GRU update.

use super::{same, OpCheck};
use crate::kernels::LUT_S8_LEN;
use crate::model::Error;
use crate::program::DType::{I16, I8};
use crate::program::Op;

/// Checks op `o` of this family (any other: [`Error::Param`]).
pub(super) fn check(c: &OpCheck<'_, '_>, o: &Op) -> Result<(), Error> {
    match o {
        Op::LutS8 { input, output, table } => {
            let (i, y) = (c.tensor(*input, I8)?, c.tensor(*output, I8)?);
            c.shape(same(&i, &y), *output)?;
            c.item(*table, LUT_S8_LEN)?;
        }
        Op::LutS8ToS16 { input, output, table } => {
            let (i, y) = (c.tensor(*input, I8)?, c.tensor(*output, I16)?);
            c.shape(same(&i, &y), *output)?;
            c.item(*table, 2 * LUT_S8_LEN)?;
        }
        Op::RequantS8 {
            input,
            output,
            multiplier,
        } => {
            let (i, y) = (c.tensor(*input, I8)?, c.tensor(*output, I8)?);
            c.shape(same(&i, &y), *output)?;
            c.mult(multiplier)?;
        }
        Op::RequantS16S8 {
            input,
            output,
            multiplier,
        } => {
            let (i, y) = (c.tensor(*input, I16)?, c.tensor(*output, I8)?);
            c.shape(same(&i, &y), *output)?;
            c.mult(multiplier)?;
        }
        Op::AddS8 {
            a,
            b,
            output,
            left_shift,
            multiplier_a,
            multiplier_b,
            multiplier_out,
            ..
        } => {
            let (x, z, y) = (c.tensor(*a, I8)?, c.tensor(*b, I8)?, c.tensor(*output, I8)?);
            c.shape(same(&x, &y) && same(&z, &y), *output)?;
            if !(0..=22).contains(left_shift) {
                return Err(c.param());
            }
            for m in [multiplier_a, multiplier_b, multiplier_out] {
                c.mult(m)?;
            }
        }
        Op::AddS16 {
            a,
            b,
            output,
            multiplier_a,
            multiplier_b,
        } => {
            let (x, z, y) = (c.tensor(*a, I16)?, c.tensor(*b, I16)?, c.tensor(*output, I16)?);
            c.shape(same(&x, &y) && same(&z, &y), *output)?;
            c.mult(multiplier_a)?;
            c.mult(multiplier_b)?;
        }
        Op::MulQ15 { a, b, output } => {
            let (x, z, y) = (c.tensor(*a, I16)?, c.tensor(*b, I16)?, c.tensor(*output, I16)?);
            c.shape(same(&x, &y) && same(&z, &y), *output)?;
        }
        Op::GruUpdate { h, z, q, output } => {
            let y = c.tensor(*output, I16)?;
            for v in [*h, *z, *q] {
                c.shape(same(&c.tensor(v, I16)?, &y), v)?;
            }
        }
        _ => return Err(c.param()),
    }
    Ok(())
}
