//! Lowering of the elementwise family (runtime `kernels::reference::lut`, `add` and `gru`):
//! activation tables, the int8 / int16 / pose adds and the Q15 products of the ConvGRU.

use super::context::{perr, Io, L};
use super::LowerError;
use crate::graph::Act;
use ctadepth_runtime::kernels::reference::{build_lut_s8, build_lut_s8_to_s16, AddParams, AddS16Params};
use ctadepth_runtime::program::{DType, Op};

/// Lowers an activation (`None`: the exact GELU) into a `lut_s8` table, or into a `lut_s8_to_s16`
/// table where a sigmoid / tanh has an int16 output.
pub(super) fn activation(l: &mut L<'_>, io: &Io, act: Option<Act>) -> Result<(), LowerError> {
    let (out, o32, ins, name) = (io.out, io.o32(), &io.ins, io.name.as_str());
    let x = l.src8(ins[0], None)?;
    let (xq, yq) = (l.q[x as usize], l.q[out]);
    match (act, yq.dtype) {
        (Some(a @ (Act::Tanh | Act::Sigmoid)), DType::I16) => {
            let f: fn(f64) -> f64 = if a == Act::Sigmoid {
                |x| 1.0 / (1.0 + (-x).exp())
            } else {
                f64::tanh
            };
            let table = build_lut_s8_to_s16(f, xq.scale as f64, xq.zp, yq.scale as f64);
            let table = l.item(table.iter().flat_map(|v| v.to_le_bytes()).collect())?;
            l.ops.push(Op::LutS8ToS16 {
                input: x,
                output: o32,
                table,
            });
        }
        (_, DType::I8) => {
            let f: fn(f64) -> f64 = match act {
                None => |x| 0.5 * x * (1.0 + libm::erf(x / std::f64::consts::SQRT_2)),
                Some(Act::Relu) => |x| x.max(0.0),
                Some(Act::None) => |x| x,
                Some(Act::Sigmoid) => |x| 1.0 / (1.0 + (-x).exp()),
                Some(Act::Tanh) => f64::tanh,
            };
            let table = build_lut_s8(f, xq.scale as f64, xq.zp, yq.scale as f64, yq.zp);
            let table = l.item(table.iter().map(|&v| v as u8).collect())?;
            l.ops.push(Op::LutS8 {
                input: x,
                output: o32,
                table,
            });
        }
        _ => return Err(perr(name, "unsupported activation format")),
    }
    Ok(())
}

/// Lowers an add by its output type: `add_pose` (F32), `add_s16` (the inverse-depth update) or
/// `add_s8` with a fused ReLU.
pub(super) fn add(l: &mut L<'_>, io: &Io, act: Act) -> Result<(), LowerError> {
    let (out, o32, ins, name) = (io.out, io.o32(), &io.ins, io.name.as_str());
    let yq = l.q[out];
    match yq.dtype {
        DType::F32 => l.ops.push(Op::AddPose {
            a: ins[0] as u32,
            b: ins[1] as u32,
            output: o32,
        }),
        DType::I16 => {
            let (a, b) = (l.q[ins[0]], l.q[ins[1]]);
            if a.dtype != DType::I16 || b.dtype != DType::I16 {
                return Err(perr(name, "int16 add of a non-int16 input"));
            }
            let p = AddS16Params::from_scales(a.scale as f64, b.scale as f64, yq.scale as f64)
                .map_err(|e| perr(name, e))?;
            l.ops.push(Op::AddS16 {
                a: ins[0] as u32,
                b: ins[1] as u32,
                output: o32,
                multiplier_a: p.multiplier_a,
                multiplier_b: p.multiplier_b,
            });
        }
        _ => {
            let a = l.src8(ins[0], None)?;
            let b = l.src8(ins[1], None)?;
            let (qa, qb) = (l.q[a as usize], l.q[b as usize]);
            let p = AddParams::from_scales(qa.scale as f64, qa.zp, qb.scale as f64, qb.zp, yq.scale as f64, yq.zp)
                .map_err(|e| perr(name, e))?;
            l.ops.push(Op::AddS8 {
                a,
                b,
                output: o32,
                left_shift: p.left_shift,
                multiplier_a: p.input_multiplier,
                multiplier_b: p.input_b_multiplier,
                multiplier_out: p.output_multiplier,
                relu: act == Act::Relu,
            });
        }
    }
    Ok(())
}

/// Lowers a product of two Q15 tensors into `mul_q15`.
pub(super) fn mul(l: &mut L<'_>, io: &Io) -> Result<(), LowerError> {
    l.ops.push(Op::MulQ15 {
        a: io.ins[0] as u32,
        b: io.ins[1] as u32,
        output: io.o32(),
    });
    Ok(())
}

/// Lowers the GRU state update `(1 − z)·h + z·q` into `gru_update_q15`.
pub(super) fn gru_update(l: &mut L<'_>, io: &Io) -> Result<(), LowerError> {
    l.ops.push(Op::GruUpdate {
        h: io.ins[0] as u32,
        z: io.ins[1] as u32,
        q: io.ins[2] as u32,
        output: io.o32(),
    });
    Ok(())
}
