//! Lowering of the convolution and pooling family (runtime `kernels::reference::conv2d` and
//! `pool`): weights quantized per output channel and packed, the fused activations, and the
//! choice of the convolution method (with [`ConvMethod::Auto`](super::ConvMethod::Auto), exact Winograd for every layer
//! whose shape has a variant and whose weights meet its bound: `F(2×2, 3×3)` for 3×3 stride-1,
//! `F(4, 5)` for the GRU's 1×5 and 5×1; the direct method otherwise).

use super::context::{perr, sanitize, Io, L, Q};
use super::LowerError;
use crate::calibrate::{QuantParams, TensorStats};
use crate::checkpoint::fold_batchnorm;
use crate::graph::{Act, ConvSpec};
use ctadepth_runtime::kernels::packed::{pack_weights, PackedLayout};
use ctadepth_runtime::kernels::reference::build_lut_s8_to_s16;
use ctadepth_runtime::kernels::reference::winograd::{
    transform_bias, transform_weights, WinogradLayout, WinogradVariant,
};
use ctadepth_runtime::kernels::scratch::{conv2d_bytes, conv2d_winograd_bytes};
use ctadepth_runtime::kernels::{Conv2dShape, Padding};
use ctadepth_runtime::program::{DType, Op};

/// Lowers a convolution into `conv2d_s8` (BatchNorm folded, ReLU fused), a sigmoid / tanh one
/// into a conv to an int8 pre-activation and a `lut_s8_to_s16` table.
pub(super) fn conv(l: &mut L<'_>, io: &Io, spec: &ConvSpec, stats: &TensorStats) -> Result<(), LowerError> {
    let (out, o32, ins, name) = (io.out, io.o32(), &io.ins, io.name.as_str());
    let x = l.src8(ins[0], None)?;
    let xq = l.q[x as usize];
    let w = l.ckpt.get(&format!("{}.weight", spec.key))?;
    let b = if spec.bias {
        Some(l.ckpt.get(&format!("{}.bias", spec.key))?)
    } else {
        None
    };
    let (wd, bd) = match &spec.bn {
        Some(bn) => {
            let (w, b) = fold_batchnorm(w, b, bn, l.ckpt)?;
            (w.data, b.data)
        }
        None => (
            w.data.clone(),
            b.map_or_else(|| vec![0.0; spec.cout], |b| b.data.clone()),
        ),
    };
    let (kh, kw) = spec.kernel;
    let (co, ci) = (spec.cout, spec.cin);
    let per = ci * kh * kw;
    // Output of the conv itself: the tensor, or an int8 pre-activation.
    let (conv_out, relu) = match spec.act {
        Act::None | Act::Relu => (o32, spec.act == Act::Relu),
        Act::Sigmoid | Act::Tanh => {
            let p = preact(stats, spec.act);
            let tq = Q {
                dtype: DType::I8,
                scale: p.scale,
                zp: p.zero_point,
                shape: l.q[out].shape,
            };
            (l.temp(format!("{name}.pre"), tq), false)
        }
    };
    let yq = l.q[conv_out as usize];
    let mut wq = vec![0i8; co * per];
    let mut bias = vec![0i32; co];
    let mut mults = Vec::with_capacity(2 * co);
    for c in 0..co {
        let wc = &wd[c * per..(c + 1) * per];
        let m = wc.iter().fold(0.0f32, |a, v| a.max(v.abs()));
        let sw = if m > 0.0 { m as f64 / 127.0 } else { 1.0 };
        for i in 0..ci {
            for ky in 0..kh {
                for kx in 0..kw {
                    let v = wc[(i * kh + ky) * kw + kx] as f64 / sw;
                    wq[((c * kh + ky) * kw + kx) * ci + i] = v.round().clamp(-127.0, 127.0) as i8;
                }
            }
        }
        let sacc = xq.scale as f64 * sw;
        bias[c] = (bd[c] as f64 / sacc).round().clamp(-1073741824.0, 1073741824.0) as i32;
        let mm = l.mult(out, sacc / yq.scale as f64)?;
        mults.push(mm.mantissa);
        mults.push(mm.shift);
    }
    // The blob carries the weights in the kernels' packed layout (runtime kernels::packed).
    let xs = l.q[x as usize].shape;
    let kshape = Conv2dShape::new(xs[1], xs[2], ci, co, kh, kw)
        .with_stride(spec.stride.0, spec.stride.1)
        .with_padding(Padding::hw(spec.pad.0, spec.pad.1));
    let layout = PackedLayout::of(&kshape).map_err(|e| perr(name, e))?;
    let mut packed = vec![0i8; layout.len().map_err(|e| perr(name, e))?];
    pack_weights(&layout, &wq, &mut packed).map_err(|e| perr(name, e))?;
    let winograd = l.options.conv.winograd(&kshape, &packed);
    let weights = l.item(packed.iter().map(|&v| v as u8).collect())?;
    let bias_item = l.item_i32(&bias)?;
    let multipliers = l.item_i32(&mults)?;
    l.staging_channels = l.staging_channels.max(co);
    let (pad, input) = ((spec.pad.0 as u32, spec.pad.1 as u32), x);
    if let Some(variant) = winograd {
        // Exact Winograd: the transformed weights and the bias with the input zero point folded
        // in, beside the direct weights (runtime kernels::reference::winograd, winograd1d).
        let mut transformed = vec![0i16; WinogradLayout::of(&kshape).len().map_err(|e| perr(name, e))?];
        transform_weights(&kshape, &packed, &mut transformed).map_err(|e| perr(name, e))?;
        let mut tbias = vec![0i32; co];
        transform_bias(&kshape, &packed, &bias, xq.zp, &mut tbias).map_err(|e| perr(name, e))?;
        l.scratch = l.scratch.max(conv2d_winograd_bytes(&kshape));
        let transformed_weights = l.item(transformed.iter().flat_map(|v| v.to_le_bytes()).collect())?;
        let transformed_bias = l.item_i32(&tbias)?;
        l.ops.push(match variant {
            WinogradVariant::F2x2K3x3 => Op::ConvWinograd {
                input,
                output: conv_out,
                pad,
                weights,
                bias: bias_item,
                multipliers,
                relu,
                transformed_weights,
                transformed_bias,
            },
            WinogradVariant::Row | WinogradVariant::Col => Op::ConvWinograd1d {
                input,
                output: conv_out,
                kernel: (kh as u32, kw as u32),
                pad,
                weights,
                bias: bias_item,
                multipliers,
                relu,
                transformed_weights,
                transformed_bias,
            },
        });
    } else {
        l.scratch = l.scratch.max(conv2d_bytes(&kshape));
        l.ops.push(Op::Conv {
            input,
            output: conv_out,
            kernel: (kh as u32, kw as u32),
            stride: (spec.stride.0 as u32, spec.stride.1 as u32),
            pad,
            weights,
            bias: bias_item,
            multipliers,
            relu,
        });
    }
    if conv_out != o32 {
        let f: fn(f64) -> f64 = if spec.act == Act::Sigmoid {
            |x| 1.0 / (1.0 + (-x).exp())
        } else {
            f64::tanh
        };
        let table = build_lut_s8_to_s16(f, yq.scale as f64, yq.zp, l.q[out].scale as f64);
        let table = l.item(table.iter().flat_map(|v| v.to_le_bytes()).collect())?;
        l.ops.push(Op::LutS8ToS16 {
            input: conv_out,
            output: o32,
            table,
        });
    }
    Ok(())
}

/// Lowers a max pool into `max_pool_s8` (the output keeps the input's parameters).
pub(super) fn max_pool(l: &mut L<'_>, io: &Io, kernel: usize, stride: usize, pad: usize) -> Result<(), LowerError> {
    l.ops.push(Op::MaxPool {
        input: io.ins[0] as u32,
        output: io.o32(),
        kernel: kernel as u32,
        stride: stride as u32,
        pad: pad as u32,
    });
    Ok(())
}

/// The int8 parameters of the pre-activation of a sigmoid / tanh conv whose output has the
/// calibrated range `st`.
fn preact(st: &TensorStats, act: Act) -> QuantParams {
    let inv = |y: f32| -> f32 {
        let y = y as f64;
        let x = match act {
            Act::Sigmoid => {
                let y = y.clamp(1e-4, 1.0 - 1e-4);
                (y / (1.0 - y)).ln()
            }
            _ => y.clamp(-1.0 + 2e-4, 1.0 - 2e-4).atanh(),
        };
        x as f32
    };
    if !(st.min.is_finite() && st.max.is_finite()) {
        return QuantParams::asymmetric_i8(-8.0, 8.0);
    }
    sanitize(QuantParams::asymmetric_i8(inv(st.min), inv(st.max)))
}
