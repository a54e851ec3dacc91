//! The checks of the attention ops: MAE window attention, the CTA attention matrix and its
//! application, and the convex upsampling (a softmax over the mask).

use super::{hw, same, OpCheck};
use crate::kernels::reference::upsample::CONVEX_EXP_LEN;
use crate::model::Error;
use crate::program::DType::{I16, I8, U16};
use crate::program::Op;

/// Checks op `o` of this family (any other: [`Error::Param`]).
pub(super) fn check(c: &OpCheck<'_, '_>, o: &Op) -> Result<(), Error> {
    match o {
        Op::WindowAttention {
            qk,
            v,
            output,
            heads,
            window,
            bias,
            logit_multiplier,
            output_multiplier,
            ..
        } => {
            let (q, vv, y) = (c.tensor(*qk, I8)?, c.tensor(*v, I8)?, c.tensor(*output, I8)?);
            c.shape(
                same(&vv, &y) && hw(&q) == hw(&y) && q.c as u64 == 2 * y.c as u64,
                *output,
            )?;
            let w = *window as usize;
            let taps = (2 * w).saturating_sub(1);
            c.item(
                *bias,
                taps.saturating_mul(taps)
                    .saturating_mul(*heads as usize)
                    .saturating_mul(4),
            )?;
            c.mult(logit_multiplier)?;
            c.mult(output_multiplier)?;
        }
        Op::AttentionMatrix {
            q,
            k,
            output,
            logit_multiplier,
        } => {
            let (a, b, y) = (c.tensor(*q, I8)?, c.tensor(*k, I8)?, c.tensor(*output, U16)?);
            let n = a.h as u64 * a.w as u64;
            c.shape(same(&a, &b) && y.h as u64 == n && y.w as u64 == n && y.c == 1, *output)?;
            c.mult(logit_multiplier)?;
        }
        Op::AttentionApply {
            a,
            v,
            output,
            output_multiplier,
        } => {
            let (m, vv, y) = (c.tensor(*a, U16)?, c.tensor(*v, I8)?, c.tensor(*output, I8)?);
            let n = vv.h as u64 * vv.w as u64;
            c.shape(same(&vv, &y) && m.h as u64 == n && m.w as u64 == n && m.c == 1, *output)?;
            c.mult(output_multiplier)?;
        }
        Op::ConvexUpsample {
            inverse_depth,
            mask,
            output,
            factor,
            exp_table,
        } => {
            let (d, m, y) = (
                c.tensor(*inverse_depth, I16)?,
                c.tensor(*mask, I8)?,
                c.tensor(*output, I16)?,
            );
            let f = *factor as u64;
            c.shape(
                d.c == 1
                    && hw(&d) == hw(&m)
                    && m.c as u64 == 9 * f * f
                    && y.h as u64 == d.h as u64 * f
                    && y.w as u64 == d.w as u64 * f
                    && y.c == 1,
                *output,
            )?;
            c.item(*exp_table, 4 * CONVEX_EXP_LEN)?;
        }
        _ => return Err(c.param()),
    }
    Ok(())
}
