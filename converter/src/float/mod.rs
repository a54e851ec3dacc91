//! The float executor: interprets the [`Graph`] on ndarray with a checkpoint's weights.
//!
//! It is the accuracy reference of the integer runtime and (later) its calibration engine, so it
//! follows PyTorch's semantics op by op. Weights are prepared once (BatchNorm folded, one copy per
//! checkpoint key even where the refiner reuses it); intermediate tensors are dropped after their
//! last reader, so the paper preset runs in bounded memory.

pub mod kernels;

use crate::checkpoint::{fold_batchnorm, Checkpoint, CheckpointError};
use crate::graph::{Graph, GraphInput, Node, Op, TensorId};
use ctadepth_runtime::geometry::{depth_from_inverse, Intrinsics};
use kernels::ConvGeom;
use ndarray::{s, Array3, ArrayView3, Axis};
use std::collections::{BTreeMap, HashMap};

/// A conv's weights after BatchNorm folding: `[cout, cin·kh·kw]` row-major plus bias.
#[derive(Clone, Debug)]
struct ConvWeights {
    weight: Vec<f32>,
    bias: Vec<f32>,
}

/// Why a float run could not start.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RunError {
    /// A frame the configuration needs was not given.
    #[error("frame {offset} is needed by the model (its refine_offsets/lge_offsets) but was not given")]
    MissingFrame {
        /// The offset.
        offset: i32,
    },
    /// A frame was given that the configuration does not use.
    #[error("frame {offset} was given but the model does not use it (it reads frames {expected:?})")]
    UnexpectedFrame {
        /// The offset.
        offset: i32,
        /// The offsets the model reads.
        expected: Vec<i32>,
    },
    /// A frame has the wrong shape.
    #[error("frame {offset} has shape {found:?}, the model expects [3, {}, {}]", expected[1], expected[2])]
    FrameShape {
        /// The offset.
        offset: i32,
        /// Expected `[3, H, W]`.
        expected: [usize; 3],
        /// Given shape.
        found: [usize; 3],
    },
    /// The intrinsics are not usable.
    #[error("intrinsics {0:?} must be finite with positive focal lengths")]
    BadIntrinsics([f32; 4]),
}

/// Inputs of one inference.
#[derive(Clone, Debug)]
pub struct FloatInputs {
    /// Frames by offset (0 = reference), RGB in [0, 1], `[3, H, W]` at the network size.
    pub frames: BTreeMap<i32, Array3<f32>>,
    /// `[fx, fy, cx, cy]` at the network input size.
    pub intrinsics: [f32; 4],
}

/// The network with its prepared weights.
pub struct FloatModel {
    graph: Graph,
    convs: HashMap<String, ConvWeights>,
    vectors: HashMap<String, Vec<f32>>,
}

impl FloatModel {
    /// Checks the checkpoint against the graph's parameters and prepares every weight.
    pub fn new(graph: Graph, ckpt: &Checkpoint) -> Result<Self, CheckpointError> {
        ckpt.check_params(&graph.params)?;
        let mut convs = HashMap::new();
        let mut vectors = HashMap::new();
        for node in &graph.nodes {
            match &node.op {
                Op::Conv(c) if !convs.contains_key(&c.key) => {
                    let w = ckpt.get(&format!("{}.weight", c.key))?;
                    let b = if c.bias {
                        Some(ckpt.get(&format!("{}.bias", c.key))?)
                    } else {
                        None
                    };
                    let (weight, bias) = match &c.bn {
                        Some(bn) => {
                            let (w, b) = fold_batchnorm(w, b, bn, ckpt)?;
                            (w.data, b.data)
                        }
                        None => (w.data.clone(), b.map_or_else(|| vec![0.0; c.cout], |b| b.data.clone())),
                    };
                    convs.insert(c.key.clone(), ConvWeights { weight, bias });
                }
                Op::GroupNorm { key, .. } | Op::LayerNorm { key } => {
                    for p in ["weight", "bias"] {
                        let k = format!("{key}.{p}");
                        vectors.insert(k.clone(), ckpt.get(&k)?.data.clone());
                    }
                }
                Op::WindowAttention { bias_key, .. } => {
                    vectors.insert(bias_key.clone(), ckpt.get(bias_key)?.data.clone());
                }
                _ => {}
            }
        }
        Ok(Self { graph, convs, vectors })
    }

    /// The graph this model runs.
    pub fn graph(&self) -> &Graph {
        &self.graph
    }

    fn check_inputs(&self, inputs: &FloatInputs) -> Result<(), RunError> {
        let expected: Vec<i32> = self
            .graph
            .inputs
            .iter()
            .filter_map(|(i, _)| match i {
                GraphInput::Frame(o) => Some(*o),
                GraphInput::Intrinsics => None,
            })
            .collect();
        for (gi, t) in &self.graph.inputs {
            if let GraphInput::Frame(o) = gi {
                let frame = inputs.frames.get(o).ok_or(RunError::MissingFrame { offset: *o })?;
                let (c, h, w) = frame.dim();
                let shape = self.graph.tensors[t.0].shape;
                if [c, h, w] != shape {
                    return Err(RunError::FrameShape {
                        offset: *o,
                        expected: shape,
                        found: [c, h, w],
                    });
                }
            }
        }
        if let Some(o) = inputs.frames.keys().find(|o| !expected.contains(o)) {
            return Err(RunError::UnexpectedFrame { offset: *o, expected });
        }
        if !Intrinsics::from_array(inputs.intrinsics).is_usable() {
            return Err(RunError::BadIntrinsics(inputs.intrinsics));
        }
        Ok(())
    }

    /// Runs the network; returns every named output of the graph (the `--dump` set).
    pub fn run(&self, inputs: &FloatInputs) -> Result<BTreeMap<String, Array3<f32>>, RunError> {
        self.run_hooked(inputs, |_, _| {})
    }

    /// Runs the network, calling `hook` with every node and the tensor it has just produced,
    /// before any later node reads it: calibration reads the ranges there, simulated quantization
    /// rounds the values in place.
    pub fn run_hooked(
        &self,
        inputs: &FloatInputs,
        mut hook: impl FnMut(&Node, &mut Array3<f32>),
    ) -> Result<BTreeMap<String, Array3<f32>>, RunError> {
        self.check_inputs(inputs)?;
        let g = &self.graph;
        let last = g.last_uses();
        let keep: std::collections::HashSet<TensorId> = g.outputs.iter().map(|(_, t)| *t).collect();
        let mut values: Vec<Option<Array3<f32>>> = vec![None; g.tensors.len()];
        for (i, node) in g.nodes.iter().enumerate() {
            let mut out = if let Op::Input = node.op {
                let gi = g
                    .inputs
                    .iter()
                    .find(|(_, t)| *t == node.output)
                    .expect("input registered")
                    .0;
                match gi {
                    GraphInput::Frame(o) => inputs.frames[&o].clone(),
                    GraphInput::Intrinsics => Array3::from_shape_vec((4, 1, 1), inputs.intrinsics.to_vec()).expect("4"),
                }
            } else {
                let ins: Vec<ArrayView3<f32>> = node
                    .inputs
                    .iter()
                    .map(|t| {
                        values[t.0]
                            .as_ref()
                            .expect("graph order: input computed before use")
                            .view()
                    })
                    .collect();
                self.eval(node, &ins)
            };
            debug_assert_eq!(
                [out.dim().0, out.dim().1, out.dim().2],
                g.tensors[node.output.0].shape,
                "shape of {}",
                g.tensors[node.output.0].name
            );
            hook(node, &mut out);
            values[node.output.0] = Some(out);
            for t in &node.inputs {
                if last[t.0] == Some(i) && !keep.contains(t) {
                    values[t.0] = None;
                }
            }
        }
        Ok(g.outputs
            .iter()
            .map(|(name, t)| (name.clone(), values[t.0].clone().expect("output computed")))
            .collect())
    }

    fn eval(&self, node: &Node, ins: &[ArrayView3<f32>]) -> Array3<f32> {
        let shape = self.graph.tensors[node.output.0].shape;
        let (c, h, w) = (shape[0], shape[1], shape[2]);
        let vec = |k: &str| self.vectors[k].as_slice();
        match &node.op {
            Op::Input => unreachable!("inputs are fed by run_hooked"),
            Op::Zeros => Array3::zeros((c, h, w)),
            Op::Conv(spec) => {
                let wts = &self.convs[&spec.key];
                let geom = ConvGeom {
                    kernel: spec.kernel,
                    stride: spec.stride,
                    pad: spec.pad,
                };
                kernels::conv2d(&ins[0], &wts.weight, &wts.bias, spec.cout, geom, spec.act)
            }
            Op::MaxPool { kernel, stride, pad } => kernels::max_pool(&ins[0], *kernel, *stride, *pad),
            Op::AdaptiveAvgPool { size } => kernels::adaptive_avg_pool(&ins[0], *size),
            Op::GroupNorm { key, groups, act } => kernels::group_norm(
                &ins[0],
                *groups,
                vec(&format!("{key}.weight")),
                vec(&format!("{key}.bias")),
                *act,
            ),
            Op::ResizeBilinear => kernels::resize_bilinear(&ins[0], h, w),
            Op::PixelShuffle { factor } => kernels::pixel_shuffle(&ins[0], *factor),
            Op::LayerNorm { key } => {
                kernels::layer_norm(&ins[0], vec(&format!("{key}.weight")), vec(&format!("{key}.bias")))
            }
            Op::Gelu => ins[0].mapv(kernels::gelu),
            Op::Activation(act) => {
                let mut out = ins[0].to_owned();
                kernels::activate(out.as_slice_mut().expect("owned"), *act);
                out
            }
            Op::Scale(f) => ins[0].mapv(|v| v * f),
            Op::PadBottomRight => {
                let (ci, hi, wi) = ins[0].dim();
                let mut out = Array3::zeros((c, h, w));
                out.slice_mut(s![..ci, ..hi, ..wi]).assign(&ins[0]);
                out
            }
            Op::Crop => ins[0].slice(s![..c, ..h, ..w]).to_owned(),
            Op::SliceChannels { start } => ins[0].slice(s![*start..*start + c, .., ..]).to_owned(),
            Op::Concat => ndarray::concatenate(Axis(0), ins).expect("concat shapes checked by the builder"),
            Op::Add(act) => {
                let mut out = &ins[0] + &ins[1];
                kernels::activate(out.as_slice_mut().expect("owned"), *act);
                out
            }
            Op::Mul => &ins[0] * &ins[1],
            Op::GruUpdate => {
                let (hh, z, q) = (&ins[0], &ins[1], &ins[2]);
                let mut out = Array3::zeros((c, h, w));
                ndarray::Zip::from(&mut out)
                    .and(hh)
                    .and(z)
                    .and(q)
                    .for_each(|o, &h, &z, &q| *o = (1.0 - z) * h + z * q);
                out
            }
            Op::WindowAttention {
                bias_key,
                heads,
                window,
                shift,
            } => kernels::window_attention(&ins[0], &ins[1], vec(bias_key), *heads, *window, *shift),
            Op::PoseMean => kernels::pose_mean(&ins[0]),
            Op::Broadcast => {
                let src = &ins[0];
                Array3::from_shape_fn((c, h, w), |(ci, _, _)| src[[ci, 0, 0]])
            }
            Op::Warp { stride } => {
                let pose: [f32; 6] = std::array::from_fn(|i| ins[2][[i, 0, 0]]);
                let k: [f32; 4] = std::array::from_fn(|i| ins[3][[i, 0, 0]]);
                kernels::warp(&ins[0], &ins[1], pose, Intrinsics::from_array(k), *stride)
            }
            Op::SquaredDiffMean => {
                let n = (ins.len() - 1) as f32;
                let mut out = Array3::zeros((c, h, w));
                for warped in &ins[1..] {
                    ndarray::Zip::from(&mut out)
                        .and(&ins[0])
                        .and(warped)
                        .for_each(|o, &r, &x| *o += (r - x) * (r - x));
                }
                out.mapv_inplace(|v| v / n);
                out
            }
            Op::AttentionMatrix { scale } => kernels::attention_matrix(&ins[0], &ins[1], *scale),
            Op::AttentionApply => kernels::attention_apply(&ins[0], &ins[1]),
            Op::ConvexUpsample { factor } => kernels::convex_upsample(&ins[0], &ins[1], *factor),
            Op::DepthFromInverse => ins[0].mapv(depth_from_inverse),
        }
    }
}
