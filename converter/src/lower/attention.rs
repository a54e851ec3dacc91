//! Lowering of the attention family (runtime `kernels::reference::attention` on the integer
//! softmax of `softmax`): window attention, the CTA attention matrix and its application, and
//! convex upsampling; each op's scratch need is taken into the plan's slot size.

use super::context::{perr, Io, L};
use super::LowerError;
use ctadepth_runtime::kernels::reference::attention::{build_convex_exp_table, AttentionShape, WindowAttentionShape};
use ctadepth_runtime::kernels::reference::softmax::{
    logit_from_real, logit_multiplier, prob_output_multiplier, MASK_LOGIT,
};
use ctadepth_runtime::kernels::scratch::{attention_apply_bytes, attention_matrix_bytes, window_attention_bytes};
use ctadepth_runtime::program::Op;

/// Lowers a (shifted) window attention into `window_attention_s8` with its relative-position
/// bias table as logits.
pub(super) fn window_attention(
    l: &mut L<'_>,
    io: &Io,
    bias_key: &str,
    heads: usize,
    window: usize,
    shift: usize,
) -> Result<(), LowerError> {
    let (out, o32, ins, name) = (io.out, io.o32(), &io.ins, io.name.as_str());
    let (qk, v) = (l.src8(ins[0], None)?, l.src8(ins[1], None)?);
    let (qq, vq, yq) = (l.q[qk as usize], l.q[v as usize], l.q[out]);
    let table: Vec<i32> = l
        .ckpt
        .get(bias_key)?
        .data
        .iter()
        .map(|&x| logit_from_real(x as f64))
        .collect();
    let bias = l.item_i32(&table)?;
    let hd = yq.shape[0] / heads;
    let scale = (hd as f32).powf(-0.5) as f64;
    let lm = logit_multiplier(scale, qq.scale as f64, qq.scale as f64).map_err(|e| perr(name, e))?;
    let om = prob_output_multiplier(vq.scale as f64, yq.scale as f64).map_err(|e| perr(name, e))?;
    let shape = WindowAttentionShape {
        height: yq.shape[1],
        width: yq.shape[2],
        channels: yq.shape[0],
        heads,
        window,
        shift,
    };
    l.scratch = l.scratch.max(window_attention_bytes(&shape));
    l.ops.push(Op::WindowAttention {
        qk,
        v,
        output: o32,
        heads: heads as u32,
        window: window as u32,
        shift: shift as u32,
        bias,
        logit_multiplier: lm,
        output_multiplier: om,
        mask_logit: MASK_LOGIT,
    });
    Ok(())
}

/// Lowers the CTA attention matrix `softmax_rows((scale·Q)Kᵀ)` into `attention_matrix_s8`.
pub(super) fn attention_matrix(l: &mut L<'_>, io: &Io, scale: f32) -> Result<(), LowerError> {
    let (o32, ins, name) = (io.o32(), &io.ins, io.name.as_str());
    let (a, b) = (l.src8(ins[0], None)?, l.src8(ins[1], None)?);
    let (qa, qb) = (l.q[a as usize], l.q[b as usize]);
    let m = logit_multiplier(scale as f64, qa.scale as f64, qb.scale as f64).map_err(|e| perr(name, e))?;
    let shape = AttentionShape::new(qa.shape[1], qa.shape[2], qa.shape[0]);
    l.scratch = l.scratch.max(attention_matrix_bytes(&shape));
    l.ops.push(Op::AttentionMatrix {
        q: a,
        k: b,
        output: o32,
        logit_multiplier: m,
    });
    Ok(())
}

/// Lowers the CTA attention application `A · V` into `attention_apply_s8`.
pub(super) fn attention_apply(l: &mut L<'_>, io: &Io) -> Result<(), LowerError> {
    let (out, o32, ins, name) = (io.out, io.o32(), &io.ins, io.name.as_str());
    let v = l.src8(ins[1], None)?;
    let m = prob_output_multiplier(l.q[v as usize].scale as f64, l.q[out].scale as f64).map_err(|e| perr(name, e))?;
    let vs = l.q[v as usize].shape;
    let shape = AttentionShape::new(vs[1], vs[2], vs[0]);
    l.scratch = l.scratch.max(attention_apply_bytes(&shape));
    l.ops.push(Op::AttentionApply {
        a: ins[0] as u32,
        v,
        output: o32,
        output_multiplier: m,
    });
    Ok(())
}

/// Lowers convex ×`factor` upsampling of the inverse depth into `convex_upsample_s16` with its
/// exp table.
pub(super) fn convex_upsample(l: &mut L<'_>, io: &Io, factor: usize) -> Result<(), LowerError> {
    let (out, o32, ins, name) = (io.out, io.o32(), &io.ins, io.name.as_str());
    let mask = l.src8(ins[1], None)?;
    let t = build_convex_exp_table(l.q[mask as usize].scale as f64).map_err(|e| perr(name, e))?;
    let v: Vec<i32> = t.iter().map(|&x| x as i32).collect();
    let exp_table = l.item_i32(&v)?;
    if l.q[ins[0]].scale != l.q[out].scale {
        return Err(perr(name, "convex upsampling changes the inverse-depth scale"));
    }
    l.ops.push(Op::ConvexUpsample {
        inverse_depth: ins[0] as u32,
        mask,
        output: o32,
        factor: factor as u32,
        exp_table,
    });
    Ok(())
}
