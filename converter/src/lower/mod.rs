//! Lowering: the float [`Graph`] with its checkpoint and calibration into a blob holding the
//! static integer program of `ctadepth_runtime::program` (see `docs/format.md`, "Program").
//!
//! Per tensor the storage format of [`default_precision`] is used, with these constraints forced
//! on the calibrated parameters:
//! - every inverse-depth tensor (I16) shares one symmetric scale, the largest calibrated
//!   magnitude × [`INV_DEPTH_HEADROOM`] (the value is carried through every update);
//! - every feature map that is warped or is the reference of a cost (the MAE outputs of all
//!   frames) shares one int8 range (the union), as the squared-difference kernel requires;
//! - shape-only ops (max pool, resize, adaptive pool, pixel shuffle, pad, crop, warp) give their
//!   output the input's parameters (the kernels do not requantize);
//! - a sigmoid / tanh conv is a conv into an int8 pre-activation temporary, whose range is the
//!   inverse activation of the calibrated output range (logit / atanh of min and max, clamped
//!   at 1e-4 from saturation), then a 256-entry int8 → int16 table into Q15 (or the inverse-depth
//!   scale for the initial depth);
//! - an int16 tensor read by an int8 kernel (conv, concat, add) goes through an int8 temporary
//!   (`requantize_s16_s8`) with the tensor's own calibrated int8 range, or the concat's output
//!   parameters when it feeds a concat.
//!
//! [`lower`] lowers the graph node by node; each op's lowering lives in the child module of its
//! op family, after the runtime's reference kernels: `conv` (conv, max pool), `movement` (fills,
//! resampling, requantization, slice, concat), `norm`, `elementwise` (activation tables, adds,
//! Q15 ops), `attention` (window attention, CTA, convex upsampling), `warp` (warp, cost) and
//! `pose` (the f32 boundary). `context` holds the state they share, `stream` the stream plan.

mod attention;
mod context;
mod conv;
mod elementwise;
mod movement;
mod norm;
mod pose;
mod stream;
mod warp;

use context::{perr, real_range, sanitize, Io, L, Q};

use crate::blob::{BlobError, BlobWriter};
use crate::calibrate::{default_precision, Calibration, ClipMethod, Precision, QuantParams};
use crate::checkpoint::{Checkpoint, CheckpointError};
use crate::graph::{Graph, GraphInput, Op as GOp};
use crate::plan::{self, Buffer};
use ctadepth_runtime::kernels::reference::winograd::{check_winograd_bound, WinogradVariant};
use ctadepth_runtime::kernels::Conv2dShape;
use ctadepth_runtime::model::STAGING_ENTRY_BYTES;
use ctadepth_runtime::program::{DType, ModuleSpan, ProgramHeader, TensorDesc, MAX_MODULE_SPANS, TENSOR_RECORD_LEN};
use std::collections::HashMap;

/// Headroom of the shared inverse-depth scale over the calibrated magnitude.
pub const INV_DEPTH_HEADROOM: f32 = 1.5;

/// Arena alignment and tensor alignment of the lowered program.
pub const ARENA_ALIGN: usize = 16;

/// Why a graph could not be lowered.
#[derive(Debug, thiserror::Error)]
pub enum LowerError {
    /// A weight is missing or malformed.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// The blob could not be written.
    #[error(transparent)]
    Blob(#[from] BlobError),
    /// A parameter (multiplier, norm constant, table) is not representable.
    #[error("{node}: {why}")]
    Param {
        /// Node (tensor) name.
        node: String,
        /// What failed.
        why: String,
    },
    /// A tensor was never calibrated.
    #[error("tensor {0} has no calibration range")]
    Uncalibrated(String),
}

/// Sizes of a lowered model.
#[derive(Clone, Debug, serde::Serialize)]
pub struct LowerReport {
    /// Blob bytes.
    pub model_bytes: usize,
    /// Arena bytes.
    pub arena_bytes: usize,
    /// Largest sum of live tensor bytes (lower bound of the tensor part of the arena).
    pub peak_live_bytes: usize,
    /// Kernel scratch bytes.
    pub scratch_bytes: usize,
    /// Staging bytes.
    pub staging_bytes: usize,
    /// Bytes of the stream plan's cache ring (one slot per frame of the offsets' span).
    pub cache_bytes: usize,
    /// Program tensors (graph tensors plus temporaries).
    pub tensors: usize,
    /// Program ops.
    pub ops: usize,
}

/// A lowered model.
pub struct Lowered {
    /// The blob.
    pub blob: Vec<u8>,
    /// Sizes.
    pub report: LowerReport,
    /// Name of every program tensor (graph names, then temporaries).
    pub names: Vec<String>,
    /// Description of every program tensor.
    pub tensors: Vec<TensorDesc>,
}

/// Scratch slots the plan reserves: one per worker an op may be split over (the target ECU has
/// two cores; the engine refuses more workers than slots).
pub const SCRATCH_SLOTS: usize = 2;

/// How the converter computes convolutions.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ConvMethod {
    /// Exact integer Winograd for every convolution whose shape has a variant and whose weights
    /// meet its bound: `F(2×2, 3×3)` for 3×3 stride 1 (`Op::ConvWinograd`), `F(4, 5)` for 1×5 and
    /// 5×1 stride 1 (`Op::ConvWinograd1d`); the direct method for the others.
    #[default]
    Auto,
    /// The direct method for every convolution (`Op::Conv`): a smaller blob, the same bytes.
    Direct,
}

impl ConvMethod {
    /// The Winograd algorithm a convolution of `shape` with the packed int8 weights `packed` is
    /// lowered to: with [`ConvMethod::Auto`], its shape's variant (one per shape: `F(2×2, 3×3)`
    /// saves 2.25x, `F(4, 5)` 2.5x; `F(2, 5)`, with a looser bound but a smaller saving, is not
    /// implemented) when every output channel meets that variant's exactness bound; `None` (the
    /// direct method) otherwise, and always with [`ConvMethod::Direct`].
    pub fn winograd(self, shape: &Conv2dShape, packed: &[i8]) -> Option<WinogradVariant> {
        WinogradVariant::of(shape).filter(|_| self == Self::Auto && check_winograd_bound(shape, packed).is_ok())
    }
}

/// The lowering's choices (everything but the quantization).
#[derive(Clone, Copy, Debug, Default)]
pub struct LowerOptions {
    /// Convolution method.
    pub conv: ConvMethod,
}

/// Lowers `graph` with the weights of `ckpt` and the ranges of `cal` (clipped by `method`), with
/// the default [`LowerOptions`].
pub fn lower(graph: &Graph, ckpt: &Checkpoint, cal: &Calibration, method: ClipMethod) -> Result<Lowered, LowerError> {
    lower_with(graph, ckpt, cal, method, LowerOptions::default())
}

/// [`lower`] with explicit `options`.
pub fn lower_with(
    graph: &Graph,
    ckpt: &Checkpoint,
    cal: &Calibration,
    method: ClipMethod,
    options: LowerOptions,
) -> Result<Lowered, LowerError> {
    let n = graph.tensors.len();
    let precision = default_precision(graph);
    let base = cal.params(&precision, method);
    let mut i8_params = cal.params(&vec![Precision::I8; n], method);
    let graph_names: Vec<String> = graph.tensors.iter().map(|t| t.name.clone()).collect();
    stream::tie_frame_params(&graph_names, &mut i8_params);
    // Shared inverse-depth scale.
    let mut inv_max = 0.0f32;
    for (t, p) in precision.iter().enumerate() {
        if *p == Precision::I16 {
            let st = &cal.stats[t];
            if st.min.is_finite() && st.max.is_finite() {
                inv_max = inv_max.max(st.min.abs()).max(st.max.abs());
            }
        }
    }
    let inv_q = QuantParams::symmetric_i16(-inv_max * INV_DEPTH_HEADROOM, inv_max * INV_DEPTH_HEADROOM);
    let mut q: Vec<Q> = Vec::with_capacity(n);
    for (t, info) in graph.tensors.iter().enumerate() {
        let (dtype, scale, zp) = match precision[t] {
            Precision::Camera => (DType::I8, 1.0 / 255.0, -128),
            Precision::I8 => {
                let p = sanitize(base[t].ok_or_else(|| LowerError::Uncalibrated(info.name.clone()))?);
                (DType::I8, p.scale, p.zero_point)
            }
            Precision::I16 => (DType::I16, inv_q.scale, 0),
            Precision::Q15 => (DType::I16, 1.0 / 32768.0, 0),
            Precision::ProbU16 => (DType::U16, 1.0 / 65535.0, 0),
            Precision::F32 => (DType::F32, 1.0, 0),
        };
        q.push(Q {
            dtype,
            scale,
            zp,
            shape: info.shape,
        });
    }
    // One quantization for every frame's encoder (the stream plan needs them alike).
    stream::tie_frame_quantization(&graph_names, &mut q);
    // Shared feature range for warps and costs.
    let mut shared: Vec<usize> = Vec::new();
    for node in &graph.nodes {
        if matches!(node.op, GOp::Warp { .. } | GOp::SquaredDiffMean) && !shared.contains(&node.inputs[0].0) {
            shared.push(node.inputs[0].0);
        }
    }
    if !shared.is_empty() {
        let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
        for &t in &shared {
            let (a, b) = real_range(&q[t]);
            lo = lo.min(a);
            hi = hi.max(b);
        }
        let p = QuantParams::asymmetric_i8(lo, hi);
        for &t in &shared {
            q[t].scale = p.scale;
            q[t].zp = p.zero_point;
        }
    }
    // Shape-only ops keep their input's parameters.
    for node in &graph.nodes {
        if matches!(
            node.op,
            GOp::MaxPool { .. }
                | GOp::ResizeBilinear
                | GOp::AdaptiveAvgPool { .. }
                | GOp::PixelShuffle { .. }
                | GOp::PadBottomRight
                | GOp::Crop
                | GOp::Warp { .. }
        ) {
            let src = q[node.inputs[0].0];
            let o = &mut q[node.output.0];
            o.scale = src.scale;
            o.zp = src.zp;
        }
    }

    let mut l = L {
        g: graph,
        ckpt,
        q,
        names: graph.tensors.iter().map(|t| t.name.clone()).collect(),
        ops: Vec::new(),
        items: Vec::new(),
        probe: BlobWriter::new(ckpt.config.clone(), 0, ARENA_ALIGN as u32),
        i8_of: HashMap::new(),
        dedup: HashMap::new(),
        i8_params,
        scratch: 0,
        staging_channels: 0,
        options,
    };
    let mut modules: heapless::Vec<ModuleSpan, MAX_MODULE_SPANS> = heapless::Vec::new();
    let mut encoder_nodes = Vec::new();
    for node in &graph.nodes {
        let first_op = l.ops.len() as u32;
        lower_node(&mut l, node, cal)?;
        if node.module == "mae" {
            if let Some((o, _)) = stream::frame_of(&l.names[node.output.0]) {
                encoder_nodes.push((o, first_op, l.ops.len() as u32));
            }
        }
        // The MAE's ResNet18 trunk (tensors `frame<o>/e/...`) gets a span of its own, so
        // profiles can show the encoder that the peers' figures are for.
        let module = match l.names[node.output.0].split('/').nth(1) {
            Some("e") if node.module == "mae" => "mae.resnet18",
            _ => node.module,
        };
        if l.ops.len() as u32 > first_op && modules.last().is_none_or(|m| m.name.as_str() != module) {
            let mut name = heapless::String::new();
            let _ = name.push_str(&module[..module.len().min(24)]);
            // Beyond the capacity the last span absorbs the rest (profiles only).
            let _ = modules.push(ModuleSpan { name, first_op });
        }
    }
    let encoders = stream::encoder_ranges(&encoder_nodes);
    finish(l, graph, ckpt, modules, &encoders)
}

/// Lowers one graph node into program ops through the function of its op family's module.
fn lower_node(l: &mut L<'_>, node: &crate::graph::Node, cal: &Calibration) -> Result<(), LowerError> {
    let io = Io::of(l, node);
    match &node.op {
        GOp::Input => Ok(()),
        GOp::Zeros => movement::zeros(l, &io),
        GOp::Conv(spec) => conv::conv(l, &io, spec, &cal.stats[io.out]),
        GOp::MaxPool { kernel, stride, pad } => conv::max_pool(l, &io, *kernel, *stride, *pad),
        GOp::AdaptiveAvgPool { .. } => movement::adaptive_avg_pool(l, &io),
        GOp::ResizeBilinear => movement::resize_bilinear(l, &io),
        GOp::PixelShuffle { factor } => movement::pixel_shuffle(l, &io, *factor),
        GOp::PadBottomRight => movement::pad(l, &io),
        GOp::Crop => movement::crop(l, &io),
        GOp::GroupNorm { key, groups, act } => norm::group_norm(l, &io, key, *groups, *act),
        GOp::LayerNorm { key } => norm::layer_norm(l, &io, key),
        GOp::Gelu => elementwise::activation(l, &io, None),
        GOp::Activation(a) => elementwise::activation(l, &io, Some(*a)),
        GOp::Scale(f) => movement::scale(l, &io, *f),
        GOp::SliceChannels { start } => movement::slice_channels(l, &io, *start),
        GOp::Concat => movement::concat(l, &io),
        GOp::Add(act) => elementwise::add(l, &io, *act),
        GOp::Mul => elementwise::mul(l, &io),
        GOp::GruUpdate => elementwise::gru_update(l, &io),
        GOp::WindowAttention {
            bias_key,
            heads,
            window,
            shift,
        } => attention::window_attention(l, &io, bias_key, *heads, *window, *shift),
        GOp::PoseMean => pose::pose_mean(l, &io),
        GOp::Broadcast => pose::broadcast(l, &io),
        GOp::Warp { stride } => warp::warp(l, &io, *stride),
        GOp::SquaredDiffMean => warp::squared_diff_mean(l, &io),
        GOp::AttentionMatrix { scale } => attention::attention_matrix(l, &io, *scale),
        GOp::AttentionApply => attention::attention_apply(l, &io),
        GOp::ConvexUpsample { factor } => attention::convex_upsample(l, &io, *factor),
        GOp::DepthFromInverse => pose::depth_from_inverse(l, &io),
    }
}

fn finish(
    l: L<'_>,
    graph: &Graph,
    ckpt: &Checkpoint,
    modules: heapless::Vec<ModuleSpan, MAX_MODULE_SPANS>,
    encoders: &std::collections::BTreeMap<i32, (u32, u32)>,
) -> Result<Lowered, LowerError> {
    let nt = l.q.len();
    // Which tensors have storage: everything written by an op or fed as an input.
    let mut written = vec![false; nt];
    let mut first = vec![0usize; nt];
    let mut last = vec![0usize; nt];
    let end = l.ops.len().saturating_sub(1);
    for (_, t) in &graph.inputs {
        written[t.0] = true;
    }
    for (i, op) in l.ops.iter().enumerate() {
        op.for_each_input(|t| last[t as usize] = last[t as usize].max(i));
        if let Some(o) = op.output() {
            written[o as usize] = true;
            first[o as usize] = i;
            last[o as usize] = last[o as usize].max(i);
        }
    }
    let cfg = &ckpt.config;
    let mut poses = heapless::Vec::new();
    for o in cfg.frame_offsets().iter().copied().filter(|&o| o != 0) {
        let t = graph
            .output(&format!("stage{}/pose{o}", cfg.stages))
            .or_else(|| graph.output(&format!("init/pose{o}")))
            .ok_or_else(|| perr("poses", format!("no pose output for frame {o}")))?;
        last[t.0] = end;
        let _ = poses.push((o, t.0 as u32));
    }
    let inv = graph
        .output("final/invdepth")
        .ok_or_else(|| perr("final/invdepth", "missing"))?;
    last[inv.0] = last[inv.0].max(end);
    let bytes: Vec<usize> = (0..nt)
        .map(|t| {
            if written[t] {
                let s = l.q[t].shape;
                s[0] * s[1] * s[2] * l.q[t].dtype.size()
            } else {
                0
            }
        })
        .collect();
    let buffers: Vec<Buffer> = (0..nt)
        .map(|t| Buffer {
            size: bytes[t],
            first: first[t],
            last: last[t].max(first[t]),
            align: ARENA_ALIGN,
        })
        .collect();
    let arena_plan = plan::plan(&buffers);
    plan::verify(&buffers, &arena_plan).map_err(|e| perr("plan", e))?;
    let up = |x: usize| x.div_ceil(ARENA_ALIGN) * ARENA_ALIGN;
    let scratch_offset = up(arena_plan.arena_bytes);
    let scratch_bytes = up(l.scratch);
    let staging_offset = scratch_offset + scratch_bytes * SCRATCH_SLOTS;
    let staging_bytes = up((l.staging_channels + 1) * STAGING_ENTRY_BYTES);
    let cache_offset = staging_offset + staging_bytes;
    let stream_plan = stream::plan(
        &stream::Program {
            graph,
            names: &l.names,
            q: &l.q,
            ops: &l.ops,
            encoders,
            bytes: &bytes,
        },
        cache_offset,
        ARENA_ALIGN,
    )?;
    let cache_bytes = stream_plan.cache_bytes();
    let arena_bytes = cache_offset + cache_bytes;

    let tensors: Vec<TensorDesc> = (0..nt)
        .map(|t| {
            let q = &l.q[t];
            TensorDesc {
                offset: if bytes[t] > 0 { arena_plan.offsets[t] as u32 } else { 0 },
                bytes: bytes[t] as u32,
                dtype: q.dtype,
                h: q.shape[1] as u32,
                w: q.shape[2] as u32,
                c: q.shape[0] as u32,
                zero_point: q.zp,
                scale: q.scale,
            }
        })
        .collect();
    let mut frames = heapless::Vec::new();
    let mut intrinsics = 0;
    for (gi, t) in &graph.inputs {
        match gi {
            GraphInput::Frame(o) => {
                let _ = frames.push((*o, t.0 as u32));
            }
            GraphInput::Intrinsics => intrinsics = t.0 as u32,
        }
    }
    let header = ProgramHeader {
        tensor_count: nt as u32,
        op_count: l.ops.len() as u32,
        scratch_offset: scratch_offset as u32,
        scratch_bytes: scratch_bytes as u32,
        scratch_slots: SCRATCH_SLOTS as u32,
        staging_offset: staging_offset as u32,
        staging_bytes: staging_bytes as u32,
        frames,
        intrinsics,
        inverse_depth: (inv.0 as u32, l.q[inv.0].scale),
        poses,
        modules,
    };
    let postcard_err = |e: postcard::Error| perr("program", e);
    let mut program = postcard::to_allocvec(&header).map_err(postcard_err)?;
    program.extend_from_slice(&postcard::to_allocvec(&Some(stream_plan)).map_err(postcard_err)?);
    program.reserve(nt * TENSOR_RECORD_LEN);
    for t in &tensors {
        program.extend_from_slice(&t.encode());
    }
    for op in &l.ops {
        program.extend_from_slice(&postcard::to_allocvec(op).map_err(postcard_err)?);
    }
    let mut writer = BlobWriter::new(cfg.clone(), arena_bytes as u64, ARENA_ALIGN as u32);
    for (bytes, align) in &l.items {
        writer.add_item(bytes, *align)?;
    }
    let blob = writer.finish(&program)?;
    let report = LowerReport {
        model_bytes: blob.len(),
        arena_bytes,
        peak_live_bytes: arena_plan.peak_live_bytes,
        scratch_bytes,
        staging_bytes,
        cache_bytes,
        tensors: nt,
        ops: l.ops.len(),
    };
    let _ = l.g;
    Ok(Lowered {
        blob,
        report,
        names: l.names,
        tensors,
    })
}
