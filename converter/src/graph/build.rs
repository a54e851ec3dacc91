//! Builds the CTA-Depth graph from a configuration, module by module, following
//! `shared/spec/architecture.md` (section 0 binding) and the key names of `docs/checkpoint.md`.

use super::{Act, ConvSpec, Graph, GraphInput, Node, Op, Shape, TensorId, TensorInfo};
use crate::checkpoint::ParamDecl;
use ctadepth_runtime::config::{ModelConfig, FEATURE_STRIDE, MASK_CHANNELS, PPM_POOL_SIZES};
use std::collections::HashMap;

/// Builds the whole network for `cfg` (assumed valid: see [`ModelConfig::validate`]).
pub fn build(cfg: &ModelConfig) -> Graph {
    let mut b = Builder::new(cfg);
    b.network();
    b.finish()
}

/// Signed offset as it appears in names: `-1`, `1`.
fn off(o: i32) -> String {
    format!("{o}")
}

struct Builder<'c> {
    cfg: &'c ModelConfig,
    g: Graph,
    param_shapes: HashMap<String, Vec<usize>>,
    module: &'static str,
}

/// A conv to add: everything but the input and the names.
struct Conv {
    cout: usize,
    k: (usize, usize),
    stride: usize,
    pad: (usize, usize),
    bias: bool,
    act: Act,
}

impl Conv {
    /// `k`x`k`, stride 1, "same" padding, with bias.
    fn same(cout: usize, k: usize, act: Act) -> Self {
        Self {
            cout,
            k: (k, k),
            stride: 1,
            pad: (k / 2, k / 2),
            bias: true,
            act,
        }
    }
}

impl<'c> Builder<'c> {
    fn new(cfg: &'c ModelConfig) -> Self {
        Self {
            cfg,
            g: Graph {
                tensors: Vec::new(),
                nodes: Vec::new(),
                inputs: Vec::new(),
                outputs: Vec::new(),
                params: Vec::new(),
            },
            param_shapes: HashMap::new(),
            module: "input",
        }
    }

    fn finish(self) -> Graph {
        self.g
    }

    fn shape(&self, t: TensorId) -> Shape {
        self.g.tensors[t.0].shape
    }

    fn param(&mut self, key: String, shape: Vec<usize>) {
        match self.param_shapes.get(&key) {
            Some(s) => assert_eq!(s, &shape, "graph declares {key} twice with different shapes"),
            None => {
                self.param_shapes.insert(key.clone(), shape.clone());
                self.g.params.push(ParamDecl { key, shape });
            }
        }
    }

    fn node(&mut self, name: String, op: Op, inputs: &[TensorId], shape: Shape) -> TensorId {
        let output = TensorId(self.g.tensors.len());
        debug_assert!(
            !self.g.tensors.iter().any(|t| t.name == name),
            "duplicate tensor {name}"
        );
        self.g.tensors.push(TensorInfo { name, shape });
        self.g.nodes.push(Node {
            op,
            inputs: inputs.to_vec(),
            output,
            module: self.module,
        });
        output
    }

    fn dump(&mut self, name: String, t: TensorId) {
        self.g.outputs.push((name, t));
    }

    // ---- primitive ops -------------------------------------------------------------------

    fn conv_impl(
        &mut self,
        name: String,
        x: TensorId,
        key: &str,
        c: Conv,
        bn: Option<String>,
        linear: bool,
    ) -> TensorId {
        let [cin, h, w] = self.shape(x);
        let ho = (h + 2 * c.pad.0 - c.k.0) / c.stride + 1;
        let wo = (w + 2 * c.pad.1 - c.k.1) / c.stride + 1;
        if linear {
            self.param(format!("{key}.weight"), vec![c.cout, cin]);
        } else {
            self.param(format!("{key}.weight"), vec![c.cout, cin, c.k.0, c.k.1]);
        }
        if c.bias {
            self.param(format!("{key}.bias"), vec![c.cout]);
        }
        if let Some(bn) = &bn {
            for p in ["weight", "bias", "running_mean", "running_var"] {
                self.param(format!("{bn}.{p}"), vec![c.cout]);
            }
        }
        let spec = ConvSpec {
            key: key.to_string(),
            bias: c.bias,
            bn,
            linear,
            cin,
            cout: c.cout,
            kernel: c.k,
            stride: (c.stride, c.stride),
            pad: c.pad,
            act: c.act,
        };
        self.node(name, Op::Conv(spec), &[x], [c.cout, ho, wo])
    }

    fn conv(&mut self, name: String, x: TensorId, key: &str, c: Conv) -> TensorId {
        self.conv_impl(name, x, key, c, None, false)
    }

    /// A bias-free conv followed by a BatchNorm (folded at load time).
    fn conv_bn(&mut self, name: String, x: TensorId, key: &str, bn: &str, c: Conv) -> TensorId {
        let c = Conv { bias: false, ..c };
        self.conv_impl(name, x, key, c, Some(bn.to_string()), false)
    }

    /// A per-token `nn.Linear` (weight `[out, in]`), run as a 1x1 conv.
    fn linear(&mut self, name: String, x: TensorId, key: &str, cout: usize, act: Act) -> TensorId {
        let c = Conv {
            cout,
            k: (1, 1),
            stride: 1,
            pad: (0, 0),
            bias: true,
            act,
        };
        self.conv_impl(name, x, key, c, None, true)
    }

    fn unary(&mut self, name: String, op: Op, x: TensorId) -> TensorId {
        let s = self.shape(x);
        self.node(name, op, &[x], s)
    }

    fn add(&mut self, name: String, a: TensorId, b: TensorId, act: Act) -> TensorId {
        let s = self.shape(a);
        debug_assert_eq!(s, self.shape(b));
        self.node(name, Op::Add(act), &[a, b], s)
    }

    fn concat(&mut self, name: String, xs: &[TensorId]) -> TensorId {
        let [_, h, w] = self.shape(xs[0]);
        let c = xs.iter().map(|&x| self.shape(x)[0]).sum();
        self.node(name, Op::Concat, xs, [c, h, w])
    }

    fn slice(&mut self, name: String, x: TensorId, start: usize, len: usize) -> TensorId {
        let [_, h, w] = self.shape(x);
        self.node(name, Op::SliceChannels { start }, &[x], [len, h, w])
    }

    fn layer_norm(&mut self, name: String, x: TensorId, key: &str) -> TensorId {
        let c = self.shape(x)[0];
        self.param(format!("{key}.weight"), vec![c]);
        self.param(format!("{key}.bias"), vec![c]);
        self.unary(name, Op::LayerNorm { key: key.to_string() }, x)
    }

    fn sum(&mut self, name: &str, xs: &[TensorId], shape: Shape) -> TensorId {
        match xs.split_first() {
            None => self.node(name.to_string(), Op::Zeros, &[], shape),
            Some((&first, rest)) => {
                let mut acc = first;
                for (i, &x) in rest.iter().enumerate() {
                    acc = self.add(format!("{name}.{i}"), acc, x, Act::None);
                }
                acc
            }
        }
    }

    // ---- network pieces ------------------------------------------------------------------

    fn network(&mut self) {
        let cfg = self.cfg;
        let (h, w) = (cfg.height as usize, cfg.width as usize);
        let offsets: Vec<i32> = cfg.frame_offsets().iter().copied().collect();
        let frames: HashMap<i32, TensorId> = offsets
            .iter()
            .map(|&o| {
                let t = self.node(format!("frame{}", off(o)), Op::Input, &[], [3, h, w]);
                self.g.inputs.push((GraphInput::Frame(o), t));
                (o, t)
            })
            .collect();
        let intrinsics = self.node("intrinsics".into(), Op::Input, &[], [4, 1, 1]);
        self.g.inputs.push((GraphInput::Intrinsics, intrinsics));

        self.module = "mae";
        let feats: HashMap<i32, TensorId> = offsets
            .iter()
            .map(|&o| (o, self.mae(&format!("frame{}", off(o)), frames[&o])))
            .collect();
        let f_ref = feats[&0];

        self.module = "depth_head";
        let c1 = Conv::same(cfg.depth_head_dim as usize, 3, Act::Relu);
        let x = self.conv("init/depth_head.conv1".into(), f_ref, "depth_head.conv1", c1);
        let c2 = Conv::same(1, 3, Act::Sigmoid);
        let inv0 = self.conv("init/invdepth".into(), x, "depth_head.conv2", c2);
        self.dump("init/invdepth".into(), inv0);

        self.module = "pose_head";
        let mut pose0 = HashMap::new();
        for &o in offsets.iter().filter(|&&o| o != 0) {
            let name = format!("init/pose{}", off(o));
            let cat = self.concat(format!("{name}.cat"), &[f_ref, feats[&o]]);
            let p = self.pose_head(&name, cat, "pose_head", cfg.pose_head_dim as usize);
            self.dump(name, p);
            pose0.insert(o, p);
        }

        self.module = "context";
        let (h_d, c_d) = self.context_net("context/depth", frames[&0], "cnet_depth");
        let mut h_p = HashMap::new();
        let mut c_p = HashMap::new();
        for &o in cfg.refine_offsets.iter() {
            let name = format!("context/pose{}", off(o));
            let cat = self.concat(format!("{name}.input"), &[frames[&0], frames[&o]]);
            let (hh, cc) = self.context_net(&name, cat, "cnet_pose");
            h_p.insert(o, hh);
            c_p.insert(o, cc);
        }

        self.module = "lge";
        let mut phi = Vec::new();
        for &o in cfg.lge_offsets.iter() {
            let p = self.lge(o, f_ref, feats[&o], inv0, pose0[&o], intrinsics);
            phi.push((o, p));
        }
        let gshape = [cfg.dqk as usize, cfg.feat_height() as usize, cfg.feat_width() as usize];
        let all: Vec<TensorId> = phi.iter().map(|p| p.1).collect();
        let g_d = self.sum("lge/g_depth", &all, gshape);

        self.module = "cta_precompute";
        let a_d = self.attention_matrix("cta_depth", c_d, g_d, "update_block_depth.cta");
        let mut a_p = HashMap::new();
        for &i in cfg.refine_offsets.iter() {
            let others: Vec<TensorId> = if cfg.lge_offsets.contains(&i) {
                phi.iter().filter(|p| p.0 != i).map(|p| p.1).collect()
            } else {
                all.clone()
            };
            let g = self.sum(&format!("lge/g_pose{}", off(i)), &others, gshape);
            let name = format!("cta_pose{}", off(i));
            a_p.insert(i, self.attention_matrix(&name, c_p[&i], g, "update_block_pose.cta"));
        }

        // The refiner schedule (spec 2), unrolled.
        let mut state = RefineState {
            inv: inv0,
            h_d,
            poses: pose0,
            h_p,
        };
        let ctx = RefineContext {
            f_ref,
            feats: &feats,
            intrinsics,
            c_d,
            c_p: &c_p,
            a_d,
            a_p: &a_p,
        };
        for s in 1..=cfg.stages as usize {
            let stage_start_inv = state.inv;
            self.module = "refine_depth";
            for k in 0..cfg.iters as usize {
                self.depth_iteration(&format!("stage{s}/depth{k}"), &ctx, &mut state);
            }
            self.dump(format!("stage{s}/invdepth"), state.inv);
            self.module = "refine_pose";
            for &i in cfg.refine_offsets.iter() {
                for k in 0..cfg.iters as usize {
                    let name = format!("stage{s}/pose{}_{k}", off(i));
                    self.pose_iteration(&name, i, stage_start_inv, &ctx, &mut state);
                }
                self.dump(format!("stage{s}/pose{}", off(i)), state.poses[&i]);
            }
        }

        self.module = "upsample";
        let m = Conv::same(cfg.mask_dim as usize, 3, Act::Relu);
        let m = self.conv("final/mask.0".into(), state.h_d, "update_block_depth.mask.0", m);
        let m2 = Conv::same(MASK_CHANNELS as usize, 1, Act::None);
        let m = self.conv("final/mask.2".into(), m, "update_block_depth.mask.2", m2);
        let mask = self.unary("final/mask".into(), Op::Scale(0.25), m);
        self.dump("final/mask".into(), mask);
        let f = FEATURE_STRIDE as usize;
        let up = self.node(
            "final/invdepth".into(),
            Op::ConvexUpsample { factor: f },
            &[state.inv, mask],
            [1, h, w],
        );
        self.dump("final/invdepth".into(), up);
        let depth = self.unary("final/depth".into(), Op::DepthFromInverse, up);
        self.dump("final/depth".into(), depth);
    }

    /// ResNet18 BasicBlock (torchvision): conv-bn-relu, conv-bn, + identity/downsample, relu.
    fn basic_block(&mut self, name: &str, x: TensorId, key: &str, cout: usize, stride: usize) -> TensorId {
        let cin = self.shape(x)[0];
        let c1 = Conv {
            cout,
            k: (3, 3),
            stride,
            pad: (1, 1),
            bias: false,
            act: Act::Relu,
        };
        let y = self.conv_bn(
            format!("{name}.conv1"),
            x,
            &format!("{key}.conv1"),
            &format!("{key}.bn1"),
            c1,
        );
        let c2 = Conv {
            cout,
            k: (3, 3),
            stride: 1,
            pad: (1, 1),
            bias: false,
            act: Act::None,
        };
        let y = self.conv_bn(
            format!("{name}.conv2"),
            y,
            &format!("{key}.conv2"),
            &format!("{key}.bn2"),
            c2,
        );
        let identity = if stride != 1 || cin != cout {
            let cd = Conv {
                cout,
                k: (1, 1),
                stride,
                pad: (0, 0),
                bias: false,
                act: Act::None,
            };
            let (k, bn) = (format!("{key}.downsample.0"), format!("{key}.downsample.1"));
            self.conv_bn(format!("{name}.downsample"), x, &k, &bn, cd)
        } else {
            x
        };
        self.add(format!("{name}.out"), y, identity, Act::Relu)
    }

    /// ResNet18 stem and layers 1..=`layers`; returns every layer's output.
    fn resnet(&mut self, name: &str, x: TensorId, key: &str, layers: usize) -> Vec<TensorId> {
        let widths = self.cfg.resnet_widths;
        let stem = Conv {
            cout: widths[0] as usize,
            k: (7, 7),
            stride: 2,
            pad: (3, 3),
            bias: false,
            act: Act::Relu,
        };
        let x = self.conv_bn(
            format!("{name}/conv1"),
            x,
            &format!("{key}conv1"),
            &format!("{key}bn1"),
            stem,
        );
        let [c, h, w] = self.shape(x);
        let pool = Op::MaxPool {
            kernel: 3,
            stride: 2,
            pad: 1,
        };
        let mut x = self.node(
            format!("{name}/maxpool"),
            pool,
            &[x],
            [c, (h - 1) / 2 + 1, (w - 1) / 2 + 1],
        );
        let mut levels = Vec::new();
        for (l, &width) in widths.iter().take(layers).enumerate() {
            let stride = if l == 0 { 1 } else { 2 };
            for blk in 0..2 {
                let k = format!("{key}layer{}.{blk}", l + 1);
                let s = if blk == 0 { stride } else { 1 };
                x = self.basic_block(&format!("{name}/layer{}.{blk}", l + 1), x, &k, width as usize, s);
            }
            levels.push(x);
        }
        levels
    }

    /// MAE for one frame: ResNet18 levels, PPM, four attention layers, the 1/8 feature F.
    fn mae(&mut self, frame: &str, x: TensorId) -> TensorId {
        let e = self.resnet(&format!("{frame}/e"), x, "mae.encoder.", 4);
        for (l, &t) in e.iter().enumerate() {
            self.dump(format!("{frame}/e{}", l + 1), t);
        }
        let p = self.ppm(frame, e[3]);
        self.dump(format!("{frame}/ppm"), p);
        let mut v = p;
        for l in (0..4).rev() {
            let out = self.crf_layer(&format!("{frame}/crf{l}"), l, e[l], v);
            self.dump(format!("{frame}/crf{l}"), out);
            v = if l > 0 {
                let [c, h, w] = self.shape(out);
                self.node(
                    format!("{frame}/crf{l}.shuffle"),
                    Op::PixelShuffle { factor: 2 },
                    &[out],
                    [c / 4, 2 * h, 2 * w],
                )
            } else {
                out
            };
        }
        let c = Conv {
            cout: self.cfg.feature_dim as usize,
            k: (3, 3),
            stride: 2,
            pad: (1, 1),
            bias: true,
            act: Act::None,
        };
        let f = self.conv(format!("{frame}/feat"), v, "mae.out_conv", c);
        self.dump(format!("{frame}/feat"), f);
        f
    }

    /// NeWCRFs PPM on E4: pooled branches, concat with E4, 3x3 bottleneck.
    fn ppm(&mut self, frame: &str, e4: TensorId) -> TensorId {
        let cp = self.cfg.ppm_channels as usize;
        let [cin, h, w] = self.shape(e4);
        let mut cat = vec![e4];
        for (i, &s) in PPM_POOL_SIZES.iter().enumerate() {
            let s = s as usize;
            let name = format!("{frame}/ppm.b{i}");
            let pooled = self.node(
                format!("{name}.pool"),
                Op::AdaptiveAvgPool { size: s },
                &[e4],
                [cin, s, s],
            );
            let key = format!("mae.ppm.branches.{i}");
            let c = Conv {
                cout: cp,
                k: (1, 1),
                stride: 1,
                pad: (0, 0),
                bias: false,
                act: Act::Relu,
            };
            let y = if i == 0 {
                // GroupNorm cannot be folded: plain conv, then GN + ReLU.
                let c = Conv { act: Act::None, ..c };
                let y = self.conv(format!("{name}.conv"), pooled, &format!("{key}.conv"), c);
                let nk = format!("{key}.norm");
                self.param(format!("{nk}.weight"), vec![cp]);
                self.param(format!("{nk}.bias"), vec![cp]);
                let gn = Op::GroupNorm {
                    key: nk,
                    groups: cp / 2,
                    act: Act::Relu,
                };
                self.unary(format!("{name}.norm"), gn, y)
            } else {
                self.conv_bn(
                    format!("{name}.conv"),
                    pooled,
                    &format!("{key}.conv"),
                    &format!("{key}.norm"),
                    c,
                )
            };
            cat.push(self.node(format!("{name}.up"), Op::ResizeBilinear, &[y], [cp, h, w]));
        }
        let cat = self.concat(format!("{frame}/ppm.cat"), &cat);
        let c = Conv {
            cout: cp,
            k: (3, 3),
            stride: 1,
            pad: (1, 1),
            bias: false,
            act: Act::Relu,
        };
        self.conv_bn(
            format!("{frame}/ppm"),
            cat,
            "mae.ppm.bottleneck.conv",
            "mae.ppm.bottleneck.norm",
            c,
        )
    }

    /// One NeWCRFs attention layer: optional projections, W-MSA + SW-MSA blocks, final LayerNorm.
    fn crf_layer(&mut self, name: &str, level: usize, x: TensorId, v: TensorId) -> TensorId {
        let cfg = self.cfg;
        let e = cfg.mae_dims[level] as usize;
        let heads = cfg.mae_heads[level] as usize;
        let win = cfg.window_size as usize;
        let key = format!("mae.crf{level}");
        let mut x = x;
        if self.shape(x)[0] != e {
            x = self.conv(
                format!("{name}.proj_x"),
                x,
                &format!("{key}.proj_x"),
                Conv::same(e, 3, Act::None),
            );
        }
        let mut v = v;
        if self.shape(v)[0] != e {
            v = self.conv(
                format!("{name}.proj_v"),
                v,
                &format!("{key}.proj_v"),
                Conv::same(e, 3, Act::None),
            );
        }
        let [_, h, w] = self.shape(x);
        let (hp, wp) = (h.div_ceil(win) * win, w.div_ceil(win) * win);
        let vp = self.node(format!("{name}.v_pad"), Op::PadBottomRight, &[v], [e, hp, wp]);
        for blk in 0..2 {
            let bn = format!("{name}.block{blk}");
            let bk = format!("{key}.blocks.{blk}");
            let xn = self.layer_norm(format!("{bn}.norm1"), x, &format!("{bk}.norm1"));
            let xp = self.node(format!("{bn}.pad"), Op::PadBottomRight, &[xn], [e, hp, wp]);
            let qk = self.linear(format!("{bn}.qk"), xp, &format!("{bk}.attn.qk"), 2 * e, Act::None);
            let table = format!("{bk}.attn.relative_position_bias_table");
            self.param(table.clone(), vec![(2 * win - 1) * (2 * win - 1), heads]);
            let shift = if blk == 1 { win / 2 } else { 0 };
            let op = Op::WindowAttention {
                bias_key: table,
                heads,
                window: win,
                shift,
            };
            let a = self.node(format!("{bn}.attn"), op, &[qk, vp], [e, hp, wp]);
            let a = self.node(format!("{bn}.crop"), Op::Crop, &[a], [e, h, w]);
            let a = self.linear(format!("{bn}.proj"), a, &format!("{bk}.attn.proj"), e, Act::None);
            x = self.add(format!("{bn}.res1"), x, a, Act::None);
            let y = self.layer_norm(format!("{bn}.norm2"), x, &format!("{bk}.norm2"));
            let hidden = e * cfg.mlp_ratio as usize;
            let y = self.linear(format!("{bn}.fc1"), y, &format!("{bk}.mlp.fc1"), hidden, Act::None);
            let y = self.unary(format!("{bn}.gelu"), Op::Gelu, y);
            let y = self.linear(format!("{bn}.fc2"), y, &format!("{bk}.mlp.fc2"), e, Act::None);
            x = self.add(format!("{bn}.res2"), x, y, Act::None);
        }
        self.layer_norm(format!("{name}.norm"), x, &format!("{key}.norm"))
    }

    /// DRO PoseHead: conv-relu-conv, mean over H, W, rotation × 0.01.
    fn pose_head(&mut self, name: &str, x: TensorId, key: &str, hidden: usize) -> TensorId {
        let y = self.conv(
            format!("{name}.conv1"),
            x,
            &format!("{key}.conv1_pose"),
            Conv::same(hidden, 3, Act::Relu),
        );
        let y = self.conv(
            format!("{name}.conv2"),
            y,
            &format!("{key}.conv2_pose"),
            Conv::same(6, 3, Act::None),
        );
        self.node(format!("{name}.mean"), Op::PoseMean, &[y], [6, 1, 1])
    }

    /// DRO context net (ResNetEncoder, stride 8): returns (h0 = tanh, F^c = relu).
    fn context_net(&mut self, name: &str, x: TensorId, key: &str) -> (TensorId, TensorId) {
        let cfg = self.cfg;
        let l = self.resnet(name, x, &format!("{key}."), 3);
        let [_, h2, w2] = self.shape(l[1]);
        let c3 = self.shape(l[2])[0];
        let up = self.node(format!("{name}/up"), Op::ResizeBilinear, &[l[2]], [c3, h2, w2]);
        let u = cfg.cnet_up_dim as usize;
        let y = self.conv(
            format!("{name}/upconv1"),
            up,
            &format!("{key}.upconv1.0"),
            Conv::same(u, 3, Act::Relu),
        );
        let cat = self.concat(format!("{name}/fusion_in"), &[y, l[1]]);
        let fk = format!("{key}.upconv1_fusion.0");
        let y = self.conv(format!("{name}/fusion"), cat, &fk, Conv::same(u, 3, Act::Relu));
        let (hd, cd) = (cfg.hidden_dim as usize, cfg.context_dim as usize);
        let out = self.conv(
            format!("{name}/out"),
            y,
            &format!("{key}.out_conv"),
            Conv::same(hd + cd, 3, Act::None),
        );
        let hs = self.slice(format!("{name}/h0.pre"), out, 0, hd);
        let h0 = self.unary(format!("{name}_h0"), Op::Activation(Act::Tanh), hs);
        let cs = self.slice(format!("{name}/inp.pre"), out, hd, cd);
        let inp = self.unary(format!("{name}_inp"), Op::Activation(Act::Relu), cs);
        self.dump(format!("{name}_h0"), h0);
        self.dump(format!("{name}_inp"), inp);
        (h0, inp)
    }

    /// `(F_r − warp(F_i))²` averaged over the given neighbour frames.
    fn cost(
        &mut self,
        name: &str,
        f_ref: TensorId,
        warps: &[(TensorId, TensorId, TensorId)],
        intr: TensorId,
    ) -> TensorId {
        let mut ins = vec![f_ref];
        for (i, &(feat, inv, pose)) in warps.iter().enumerate() {
            let s = self.shape(feat);
            let op = Op::Warp {
                stride: FEATURE_STRIDE as usize,
            };
            ins.push(self.node(format!("{name}.warp{i}"), op, &[feat, inv, pose, intr], s));
        }
        let s = self.shape(f_ref);
        self.node(name.to_string(), Op::SquaredDiffMean, &ins, s)
    }

    /// DRO temporal extractor: 1x1 conv + ReLU, 3x3 conv + ReLU.
    fn temporal(&mut self, name: &str, x: TensorId, key: &str) -> TensorId {
        let m = self.cfg.motion_dim as usize;
        let y = self.conv(
            format!("{name}.c1"),
            x,
            &format!("{key}.convc1"),
            Conv::same(m, 1, Act::Relu),
        );
        self.conv(
            format!("{name}.c2"),
            y,
            &format!("{key}.convc2"),
            Conv::same(m, 3, Act::Relu),
        )
    }

    /// LGE φ_j from the initial depth and pose of frame `o`.
    fn lge(
        &mut self,
        o: i32,
        f_ref: TensorId,
        feat: TensorId,
        inv0: TensorId,
        pose0: TensorId,
        intr: TensorId,
    ) -> TensorId {
        let name = format!("lge/phi{}", off(o));
        let c = self.cost(&format!("{name}.cost"), f_ref, &[(feat, inv0, pose0)], intr);
        let t = self.temporal(&format!("{name}.te"), c, "lge");
        let d = self.cfg.dqk as usize;
        let y = self.conv(format!("{name}.phi1"), t, "lge.phi1", Conv::same(d, 1, Act::Relu));
        let p = self.conv(name.clone(), y, "lge.phi2", Conv::same(d, 3, Act::None));
        self.dump(name, p);
        p
    }

    /// CTA's fixed attention `softmax((θ(F^c)+G)·(φ(F^c)+G)ᵀ / sqrt(dqk))`.
    fn attention_matrix(&mut self, name: &str, ctx: TensorId, g: TensorId, key: &str) -> TensorId {
        let d = self.cfg.dqk as usize;
        let q = self.conv(
            format!("{name}/theta"),
            ctx,
            &format!("{key}.theta"),
            Conv::same(d, 1, Act::None),
        );
        let q = self.add(format!("{name}/q"), q, g, Act::None);
        let k = self.conv(
            format!("{name}/phi"),
            ctx,
            &format!("{key}.phi"),
            Conv::same(d, 1, Act::None),
        );
        let k = self.add(format!("{name}/k"), k, g, Act::None);
        let [_, h, w] = self.shape(q);
        let scale = 1.0 / (d as f32).sqrt();
        self.node(
            format!("{name}/attn"),
            Op::AttentionMatrix { scale },
            &[q, k],
            [1, h * w, h * w],
        )
    }

    /// CTA applied to a temporal feature: `A·σ(F^t) + F^t`.
    fn cta_apply(&mut self, name: &str, a: TensorId, ft: TensorId, key: &str) -> TensorId {
        let m = self.shape(ft)[0];
        let v = self.conv(
            format!("{name}.sigma"),
            ft,
            &format!("{key}.sigma"),
            Conv::same(m, 1, Act::None),
        );
        let s = self.shape(v);
        let av = self.node(format!("{name}.av"), Op::AttentionApply, &[a, v], s);
        self.add(format!("{name}.out"), av, ft, Act::None)
    }

    /// SepConvGRU: a horizontal (1x5) then a vertical (5x1) gated update.
    fn sep_conv_gru(&mut self, name: &str, h: TensorId, x: TensorId, key: &str) -> TensorId {
        let hd = self.shape(h)[0];
        let mut h = h;
        for (pass, k, pad) in [(1, (1, 5), (0, 2)), (2, (5, 1), (2, 0))] {
            let n = format!("{name}.gru{pass}");
            let gate = |act| Conv {
                cout: hd,
                k,
                stride: 1,
                pad,
                bias: true,
                act,
            };
            let hx = self.concat(format!("{n}.hx"), &[h, x]);
            let z = self.conv(format!("{n}.z"), hx, &format!("{key}.convz{pass}"), gate(Act::Sigmoid));
            let r = self.conv(format!("{n}.r"), hx, &format!("{key}.convr{pass}"), gate(Act::Sigmoid));
            let rh = self.node(format!("{n}.rh"), Op::Mul, &[r, h], self.shape(h));
            let rhx = self.concat(format!("{n}.rhx"), &[rh, x]);
            let q = self.conv(format!("{n}.q"), rhx, &format!("{key}.convq{pass}"), gate(Act::Tanh));
            h = self.node(format!("{n}.h"), Op::GruUpdate, &[h, z, q], self.shape(h));
        }
        h
    }

    /// One depth update (DRO BasicUpdateBlockDepth with CTA).
    fn depth_iteration(&mut self, name: &str, ctx: &RefineContext, st: &mut RefineState) {
        let cfg = self.cfg;
        let key = "update_block_depth";
        let warps: Vec<_> = cfg
            .refine_offsets
            .iter()
            .map(|o| (ctx.feats[o], st.inv, st.poses[o]))
            .collect();
        let cost = self.cost(&format!("{name}/cost"), ctx.f_ref, &warps, ctx.intrinsics);
        let ft = self.temporal(&format!("{name}/te"), cost, &format!("{key}.encoder"));
        let fd = self.cta_apply(&format!("{name}/cta"), ctx.a_d, ft, &format!("{key}.cta"));
        let ek = format!("{key}.encoder");
        let d1 = Conv::same(cfg.motion_dim as usize, 7, Act::Relu);
        let dfm = self.conv(format!("{name}/convd1"), st.inv, &format!("{ek}.convd1"), d1);
        let d2 = Conv::same(cfg.dfm_dim as usize, 3, Act::Relu);
        let dfm = self.conv(format!("{name}/convd2"), dfm, &format!("{ek}.convd2"), d2);
        let cat = self.concat(format!("{name}/cor_dfm"), &[fd, dfm]);
        let cd = Conv::same(cfg.convd_out() as usize, 3, Act::Relu);
        let xe = self.conv(format!("{name}/convd"), cat, &format!("{ek}.convd"), cd);
        let enc = self.concat(format!("{name}/enc"), &[xe, st.inv]);
        let gin = self.concat(format!("{name}/gru_in"), &[ctx.c_d, enc]);
        st.h_d = self.sep_conv_gru(&format!("{name}/gru"), st.h_d, gin, &format!("{key}.depth_gru"));
        let hk = format!("{key}.depth_head");
        let hd = cfg.hidden_dim as usize;
        let y = self.conv(
            format!("{name}/head1"),
            st.h_d,
            &format!("{hk}.conv1"),
            Conv::same(hd, 3, Act::Relu),
        );
        let delta = self.conv(
            format!("{name}/delta"),
            y,
            &format!("{hk}.conv2"),
            Conv::same(1, 3, Act::Tanh),
        );
        st.inv = self.add(format!("{name}/invdepth"), st.inv, delta, Act::None);
    }

    /// One pose update of refined frame `i` (DRO BasicUpdateBlockPose with CTA), using the
    /// stage-start inverse depth.
    fn pose_iteration(&mut self, name: &str, i: i32, stage_inv: TensorId, ctx: &RefineContext, st: &mut RefineState) {
        let cfg = self.cfg;
        let key = "update_block_pose";
        let pose = st.poses[&i];
        let cost = self.cost(
            &format!("{name}/cost"),
            ctx.f_ref,
            &[(ctx.feats[&i], stage_inv, pose)],
            ctx.intrinsics,
        );
        let ft = self.temporal(&format!("{name}/te"), cost, &format!("{key}.encoder"));
        let fp = self.cta_apply(&format!("{name}/cta"), ctx.a_p[&i], ft, &format!("{key}.cta"));
        let [_, h, w] = self.shape(ft);
        let pm = self.node(format!("{name}/pose_map"), Op::Broadcast, &[pose], [6, h, w]);
        let ek = format!("{key}.encoder");
        let p1 = Conv::same(cfg.motion_dim as usize, 7, Act::Relu);
        let pfm = self.conv(format!("{name}/convp1"), pm, &format!("{ek}.convp1"), p1);
        let p2 = Conv::same(cfg.dfm_dim as usize, 3, Act::Relu);
        let pfm = self.conv(format!("{name}/convp2"), pfm, &format!("{ek}.convp2"), p2);
        let cat = self.concat(format!("{name}/cor_pfm"), &[fp, pfm]);
        let cp = Conv::same(cfg.convp_out() as usize, 3, Act::Relu);
        let xe = self.conv(format!("{name}/convp"), cat, &format!("{ek}.convp"), cp);
        let enc = self.concat(format!("{name}/enc"), &[xe, pm]);
        let gin = self.concat(format!("{name}/gru_in"), &[ctx.c_p[&i], enc]);
        let hp = self.sep_conv_gru(&format!("{name}/gru"), st.h_p[&i], gin, &format!("{key}.pose_gru"));
        st.h_p.insert(i, hp);
        let delta = self.pose_head(
            &format!("{name}/delta"),
            hp,
            &format!("{key}.pose_head"),
            cfg.hidden_dim as usize,
        );
        let p = self.add(format!("{name}/pose"), pose, delta, Act::None);
        st.poses.insert(i, p);
    }
}

/// What the refiner reads but never changes.
struct RefineContext<'a> {
    f_ref: TensorId,
    feats: &'a HashMap<i32, TensorId>,
    intrinsics: TensorId,
    c_d: TensorId,
    c_p: &'a HashMap<i32, TensorId>,
    a_d: TensorId,
    a_p: &'a HashMap<i32, TensorId>,
}

/// The refiner's carried state.
struct RefineState {
    inv: TensorId,
    h_d: TensorId,
    poses: HashMap<i32, TensorId>,
    h_p: HashMap<i32, TensorId>,
}
