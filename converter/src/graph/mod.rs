//! The network as a graph of ops over named tensors, built once from a [`ModelConfig`].
//!
//! This is the only place where the structure of CTA-Depth is written in Rust. The float
//! executor ([`crate::float`]) interprets it; the integer path (a later issue) quantizes and lowers
//! the same nodes into the blob's static program.
//!
//! Conventions:
//! - every tensor is batch 1 and `[C, H, W]` (a pose is `[6, 1, 1]`, the intrinsics `[4, 1, 1]`,
//!   a CTA attention matrix `[1, N, N]` with N = H·W tokens numbered `y·W + x`);
//! - nodes are in execution order (the refiner schedule is unrolled), each writes one new tensor;
//! - parameters are referenced by checkpoint key; BatchNorms are named on the conv that they
//!   follow and are folded when the weights are loaded.

mod build;

use crate::checkpoint::ParamDecl;
pub use build::build;

/// Index of a tensor in [`Graph::tensors`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct TensorId(pub usize);

/// `[C, H, W]`.
pub type Shape = [usize; 3];

/// A tensor of the graph.
#[derive(Clone, Debug)]
pub struct TensorInfo {
    /// Unique, hierarchical name (`frame-1/mae/crf2/block1/attn`).
    pub name: String,
    /// `[C, H, W]`.
    pub shape: Shape,
}

/// Activation fused into the op that produces a tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Act {
    /// Identity.
    None,
    /// max(x, 0).
    Relu,
    /// 1 / (1 + e^-x).
    Sigmoid,
    /// tanh(x).
    Tanh,
}

/// Parameters of a convolution (also 1x1 convs standing for per-token linears).
#[derive(Clone, Debug, PartialEq)]
pub struct ConvSpec {
    /// Checkpoint key prefix: `{key}.weight` `[O, I, kh, kw]`, `{key}.bias` `[O]`. For a
    /// per-token linear the weight is `[O, I]`.
    pub key: String,
    /// Whether `{key}.bias` exists.
    pub bias: bool,
    /// BatchNorm prefix to fold into this conv, if one follows it.
    pub bn: Option<String>,
    /// Whether the checkpoint stores the weight as a linear `[O, I]` (1x1 only).
    pub linear: bool,
    /// Input channels.
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// Kernel `(kh, kw)`.
    pub kernel: (usize, usize),
    /// Stride `(sh, sw)`.
    pub stride: (usize, usize),
    /// Zero padding `(ph, pw)` on both sides.
    pub pad: (usize, usize),
    /// Activation applied to the output.
    pub act: Act,
}

/// One operation. Inputs are listed in [`Node::inputs`], in the order given per variant.
#[derive(Clone, Debug, PartialEq)]
pub enum Op {
    /// A graph input (a frame `[3, H, W]` or the intrinsics `[4, 1, 1]`); no inputs.
    Input,
    /// Zeros of the output shape (an empty sum); no inputs.
    Zeros,
    /// Convolution (cross-correlation) with bias and fused activation; input x.
    Conv(ConvSpec),
    /// Max pool, zero-free padding (padded taps are ignored); input x.
    MaxPool {
        /// Kernel side.
        kernel: usize,
        /// Stride.
        stride: usize,
        /// Padding on each side.
        pad: usize,
    },
    /// PyTorch `AdaptiveAvgPool2d(size)` with its bins `[floor(i·H/s), ceil((i+1)·H/s))`; input x.
    AdaptiveAvgPool {
        /// Output side.
        size: usize,
    },
    /// GroupNorm (eps 1e-5) with affine `{key}.weight`, `{key}.bias`, then an activation; input x.
    GroupNorm {
        /// Parameter key prefix.
        key: String,
        /// Number of groups.
        groups: usize,
        /// Activation after the affine part.
        act: Act,
    },
    /// Bilinear resize to the output size, `align_corners = False`; input x.
    ResizeBilinear,
    /// PixelShuffle: `out[c, f·h+i, f·w+j] = in[f²·c + f·i + j, h, w]`; input x.
    PixelShuffle {
        /// Upscale factor.
        factor: usize,
    },
    /// LayerNorm over channels per position (eps 1e-5), affine `{key}.weight`/`.bias`; input x.
    LayerNorm {
        /// Parameter key prefix.
        key: String,
    },
    /// Exact (erf) GELU; input x.
    Gelu,
    /// Elementwise activation; input x.
    Activation(Act),
    /// Multiply by a constant; input x.
    Scale(f32),
    /// Zero padding at the bottom and right up to the output size; input x.
    PadBottomRight,
    /// Keeps the top-left output-size corner; input x.
    Crop,
    /// Channel slice `[start, start + C_out)`; input x.
    SliceChannels {
        /// First channel kept.
        start: usize,
    },
    /// Channel concatenation of all inputs, in order.
    Concat,
    /// Elementwise sum of two inputs; activation after.
    Add(Act),
    /// Elementwise product of two inputs.
    Mul,
    /// GRU state update `(1 − z)·h + z·q`; inputs h, z, q.
    GruUpdate,
    /// Swin / NeWCRFs window attention on padded maps: roll by `−shift`, partition into windows,
    /// per head softmax((scale·q)kᵀ + relative-position bias + shift mask)·v, reverse, roll back.
    /// Inputs qk `[2E, Hp, Wp]` (q then k), v `[E, Hp, Wp]`; output `[E, Hp, Wp]`.
    WindowAttention {
        /// Relative-position bias table key, `[(2w−1)², heads]`.
        bias_key: String,
        /// Heads.
        heads: usize,
        /// Window side.
        window: usize,
        /// Cyclic shift (0 for W-MSA).
        shift: usize,
    },
    /// Pose from a 6-channel map: mean over H, W, then the rotation part (last 3) × 0.01;
    /// input x `[6, H, W]`, output `[6, 1, 1]`.
    PoseMean,
    /// Broadcast a `[C, 1, 1]` tensor to `[C, H, W]`; input x.
    Broadcast,
    /// Warp a neighbour feature map into the reference view (spec 5.5, `grid_sample` bilinear,
    /// zeros, align_corners True); inputs feature `[C, h, w]`, inverse depth `[1, h, w]`,
    /// pose `[6, 1, 1]`, intrinsics `[4, 1, 1]` at the network input size.
    Warp {
        /// Network input pixels per feature pixel.
        stride: usize,
    },
    /// Mean over the inputs after the first of `(first − input)²`: the per-channel squared cost.
    SquaredDiffMean,
    /// CTA attention matrix `softmax_rows((scale·Q)Kᵀ)`; inputs Q, K `[d, H, W]`; output
    /// `[1, N, N]`.
    AttentionMatrix {
        /// Query scale (1/sqrt(d)).
        scale: f32,
    },
    /// `out[:, n] = Σ_m A[n, m] V[:, m]`; inputs A `[1, N, N]`, V `[C, H, W]`.
    AttentionApply,
    /// Convex upsampling: softmax over the 9 taps of the mask, weighted sum of the 3x3
    /// neighbourhood (zero padded) per sub-pixel; inputs inverse depth `[1, h, w]`, mask
    /// `[9·f², h, w]`; output `[1, f·h, f·w]`.
    ConvexUpsample {
        /// Upsampling factor.
        factor: usize,
    },
    /// Depth = 1 / max(invD, 1e-6), 0 where invD ≤ 0; input x.
    DepthFromInverse,
}

impl Op {
    /// Short name of the op kind, for reports.
    pub fn kind(&self) -> &'static str {
        match self {
            Op::Input => "input",
            Op::Zeros => "zeros",
            Op::Conv(_) => "conv",
            Op::MaxPool { .. } => "maxpool",
            Op::AdaptiveAvgPool { .. } => "adaptive_avg_pool",
            Op::GroupNorm { .. } => "group_norm",
            Op::ResizeBilinear => "resize_bilinear",
            Op::PixelShuffle { .. } => "pixel_shuffle",
            Op::LayerNorm { .. } => "layer_norm",
            Op::Gelu => "gelu",
            Op::Activation(_) => "activation",
            Op::Scale(_) => "scale",
            Op::PadBottomRight => "pad",
            Op::Crop => "crop",
            Op::SliceChannels { .. } => "slice",
            Op::Concat => "concat",
            Op::Add(_) => "add",
            Op::Mul => "mul",
            Op::GruUpdate => "gru_update",
            Op::WindowAttention { .. } => "window_attention",
            Op::PoseMean => "pose_mean",
            Op::Broadcast => "broadcast",
            Op::Warp { .. } => "warp",
            Op::SquaredDiffMean => "squared_diff_mean",
            Op::AttentionMatrix { .. } => "attention_matrix",
            Op::AttentionApply => "attention_apply",
            Op::ConvexUpsample { .. } => "convex_upsample",
            Op::DepthFromInverse => "depth_from_inverse",
        }
    }
}

/// One op applied to earlier tensors, producing `output`.
#[derive(Clone, Debug)]
pub struct Node {
    /// The operation.
    pub op: Op,
    /// Input tensors, in the order the op defines.
    pub inputs: Vec<TensorId>,
    /// The tensor written.
    pub output: TensorId,
    /// Top-level module the node belongs to (`mae`, `refine.depth`, ...), for reports.
    pub module: &'static str,
}

/// What a graph input is fed with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GraphInput {
    /// The frame at this offset from the reference, RGB in [0, 1], `[3, H, W]`.
    Frame(i32),
    /// `[fx, fy, cx, cy]` at the network input size.
    Intrinsics,
}

/// The whole network.
#[derive(Clone, Debug)]
pub struct Graph {
    /// Every tensor.
    pub tensors: Vec<TensorInfo>,
    /// Nodes in execution order.
    pub nodes: Vec<Node>,
    /// Graph inputs.
    pub inputs: Vec<(GraphInput, TensorId)>,
    /// Named results (the `--dump` names, e.g. `stage2/pose-1`).
    pub outputs: Vec<(String, TensorId)>,
    /// Every checkpoint key the graph reads, with its shape (shared weights appear once).
    pub params: Vec<ParamDecl>,
}

impl Graph {
    /// The tensor with this dump name.
    pub fn output(&self, name: &str) -> Option<TensorId> {
        self.outputs.iter().find(|(n, _)| n == name).map(|(_, t)| *t)
    }

    /// Multiply-accumulates of one node (convolutions, linears, attention products); elementwise
    /// ops and norms count 0, as in the spec's tables.
    pub fn macs(&self, node: &Node) -> u64 {
        let out = self.tensors[node.output.0].shape;
        let positions = (out[1] * out[2]) as u64;
        match &node.op {
            Op::Conv(c) => positions * (c.cout * c.cin * c.kernel.0 * c.kernel.1) as u64,
            Op::WindowAttention { window, .. } => {
                // QKᵀ and A·V per token: 2 · window² · E.
                positions * 2 * (window * window * out[0]) as u64
            }
            Op::AttentionMatrix { .. } => {
                let d = self.tensors[node.inputs[0].0].shape[0] as u64;
                (out[1] as u64) * (out[2] as u64) * d
            }
            Op::AttentionApply => {
                let v = self.tensors[node.inputs[1].0].shape;
                let n = (v[1] * v[2]) as u64;
                n * n * v[0] as u64
            }
            _ => 0,
        }
    }

    /// MACs per top-level module, in first-seen order.
    pub fn macs_by_module(&self) -> Vec<(&'static str, u64)> {
        let mut rows: Vec<(&'static str, u64)> = Vec::new();
        for node in &self.nodes {
            let m = self.macs(node);
            match rows.iter_mut().find(|(name, _)| *name == node.module) {
                Some(row) => row.1 += m,
                None => rows.push((node.module, m)),
            }
        }
        rows
    }

    /// For every tensor, the index of the last node that reads it (`None` if never read).
    pub fn last_uses(&self) -> Vec<Option<usize>> {
        let mut last = vec![None; self.tensors.len()];
        for (i, node) in self.nodes.iter().enumerate() {
            for t in &node.inputs {
                last[t.0] = Some(i);
            }
        }
        last
    }
}
