//! Lowering of the normalisation family (runtime `kernels::reference::norm`): GroupNorm and
//! LayerNorm with their per-channel affine constants staged from the data section.

use super::context::{perr, Io, L};
use super::LowerError;
use crate::graph::Act;
use ctadepth_runtime::format::ItemRef;
use ctadepth_runtime::kernels::reference::{NormChannel, NormParams};
use ctadepth_runtime::program::Op;
use ctadepth_runtime::quant::Multiplier;

/// Lowers a GroupNorm (with a ReLU or no activation) into `group_norm_s8`.
pub(super) fn group_norm(l: &mut L<'_>, io: &Io, key: &str, groups: usize, act: Act) -> Result<(), LowerError> {
    let relu = act == Act::Relu;
    if !matches!(act, Act::None | Act::Relu) {
        return Err(perr(&io.name, "group norm activation other than ReLU"));
    }
    let (x, eps, channels) = affine(l, io, key)?;
    l.ops.push(Op::GroupNorm {
        input: x,
        output: io.o32(),
        groups: groups as u32,
        eps,
        channels,
        relu,
    });
    Ok(())
}

/// Lowers a LayerNorm over the channels of each position into `layer_norm_s8`.
pub(super) fn layer_norm(l: &mut L<'_>, io: &Io, key: &str) -> Result<(), LowerError> {
    let (x, eps, channels) = affine(l, io, key)?;
    l.ops.push(Op::LayerNorm {
        input: x,
        output: io.o32(),
        eps,
        channels,
    });
    Ok(())
}

/// The int8 input, the Q48 epsilon and the per-channel constants item of a norm with affine
/// parameters `{key}.weight`, `{key}.bias`.
fn affine(l: &mut L<'_>, io: &Io, key: &str) -> Result<(u32, u64, ItemRef), LowerError> {
    let (out, ins, name) = (io.out, &io.ins, io.name.as_str());
    let x = l.src8(ins[0], None)?;
    let (xq, yq) = (l.q[x as usize], l.q[out]);
    let gamma = l.ckpt.get(&format!("{key}.weight"))?.data.clone();
    let beta = l.ckpt.get(&format!("{key}.bias"))?.data.clone();
    let mut storage = vec![
        NormChannel {
            gamma: Multiplier { mantissa: 0, shift: 0 },
            gamma_negative: false,
            beta: 0
        };
        gamma.len()
    ];
    let p = NormParams::from_float(
        &gamma,
        &beta,
        (xq.scale as f64, xq.zp),
        (yq.scale as f64, yq.zp),
        1e-5,
        &mut storage,
    )
    .map_err(|e| perr(name, format!("{e:?}")))?;
    let eps = p.eps;
    let v: Vec<i32> = storage
        .iter()
        .flat_map(|c| [c.gamma.mantissa, c.gamma.shift, c.gamma_negative as i32, c.beta])
        .collect();
    let channels = l.item_i32(&v)?;
    l.staging_channels = l.staging_channels.max(gamma.len());
    Ok((x, eps, channels))
}
