//! One test per PyTorch convention of spec section 5, each against values PyTorch computed
//! (`tests/fixtures/conventions/`, written by `reference/fixtures.py`; its README lists the files).

use ctadepth_converter::checkpoint::{fold_batchnorm, Checkpoint, DType, Tensor};
use ctadepth_converter::float::kernels::{self, ConvGeom};
use ctadepth_converter::graph::Act;
use ctadepth_runtime::geometry::{self, Intrinsics, RigidTransform};
use ctadepth_runtime::ModelConfig;
use ndarray::{Array3, ArrayD, ArrayView3, Axis, Ix3};
use ndarray_npy::ReadNpyExt;
use std::path::Path;

fn npy(case: &str, name: &str) -> ArrayD<f32> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/fixtures/conventions")
        .join(case)
        .join(format!("{name}.npy"));
    let f = std::fs::File::open(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    ArrayD::<f32>::read_npy(f).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// A batch-1 NCHW array as `[C, H, W]`.
fn chw(a: ArrayD<f32>) -> Array3<f32> {
    a.index_axis_move(Axis(0), 0).into_dimensionality::<Ix3>().unwrap()
}

fn vec(a: ArrayD<f32>) -> Vec<f32> {
    a.iter().copied().collect()
}

#[track_caller]
fn assert_close(got: &[f32], want: &[f32], tol: f32, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() <= tol * (1.0 + w.abs()),
            "{what}[{i}]: got {g}, PyTorch {w}"
        );
    }
}

fn conv_case(prefix: &str, stride: usize, pad: (usize, usize), bias: bool) {
    let x = chw(npy("conv2d", &format!("{prefix}_x")));
    let w = npy("conv2d", &format!("{prefix}_weight"));
    let (cout, kh, kw) = (w.shape()[0], w.shape()[2], w.shape()[3]);
    let b = if bias {
        vec(npy("conv2d", &format!("{prefix}_bias")))
    } else {
        vec![0.0; cout]
    };
    let g = ConvGeom {
        kernel: (kh, kw),
        stride: (stride, stride),
        pad,
    };
    let out = kernels::conv2d(&x.view(), &vec(w), &b, cout, g, Act::None);
    let want = npy("conv2d", &format!("{prefix}_out"));
    assert_eq!(
        out.shape(),
        &want.shape()[1..],
        "{prefix}: output size floor((H + 2p - k)/s) + 1"
    );
    assert_close(out.as_slice().unwrap(), &vec(want), 1e-5, prefix);
}

#[test]
fn conv2d_is_cross_correlation_with_zero_padding() {
    conv_case("s2", 2, (1, 1), true);
    conv_case("k1x5", 1, (0, 2), true);
    conv_case("k5x1", 1, (2, 0), true);
    conv_case("k7s2", 2, (3, 3), false);
}

#[test]
fn batchnorm_folds_into_the_conv() {
    let t = |name: &str| {
        let a = npy("bn_fold", name);
        Tensor {
            shape: a.shape().to_vec(),
            data: vec(a),
        }
    };
    let tensors: Vec<(String, Tensor)> = ["weight", "bias", "running_mean", "running_var"]
        .iter()
        .map(|p| (format!("bn.{p}"), t(&format!("bn_{p}"))))
        .collect();
    let bytes = Checkpoint::write(&ModelConfig::tiny(), &tensors, DType::F32).unwrap();
    let ckpt = Checkpoint::from_bytes(&bytes).unwrap();
    let (w, b) = fold_batchnorm(&t("conv_weight"), None, "bn", &ckpt).unwrap();
    assert_close(&w.data, &vec(npy("bn_fold", "folded_weight")), 1e-6, "folded weight");
    assert_close(&b.data, &vec(npy("bn_fold", "folded_bias")), 1e-6, "folded bias");
    let x = chw(npy("bn_fold", "x"));
    let g = ConvGeom {
        kernel: (3, 3),
        stride: (1, 1),
        pad: (1, 1),
    };
    let out = kernels::conv2d(&x.view(), &w.data, &b.data, w.shape[0], g, Act::None);
    assert_close(
        out.as_slice().unwrap(),
        &vec(npy("bn_fold", "out")),
        1e-5,
        "BN(conv(x))",
    );
}

#[test]
fn maxpool_ignores_padding() {
    let out = kernels::max_pool(&chw(npy("maxpool", "x")).view(), 3, 2, 1);
    assert_close(out.as_slice().unwrap(), &vec(npy("maxpool", "out")), 0.0, "maxpool");
}

#[test]
fn adaptive_avg_pool_uses_overlapping_bins() {
    let x = chw(npy("adaptive_avg_pool", "x"));
    for s in [1, 2, 3, 6] {
        let out = kernels::adaptive_avg_pool(&x.view(), s);
        assert_close(
            out.as_slice().unwrap(),
            &vec(npy("adaptive_avg_pool", &format!("out_s{s}"))),
            1e-6,
            "pool",
        );
    }
    // The spec's worked bins on 10 rows.
    assert_eq!(
        (0..3).map(|i| kernels::adaptive_bin(i, 10, 3)).collect::<Vec<_>>(),
        [(0, 4), (3, 7), (6, 10)]
    );
}

#[test]
fn group_norm_biased_variance() {
    let x = chw(npy("group_norm", "x"));
    let out = kernels::group_norm(
        &x.view(),
        2,
        &vec(npy("group_norm", "weight")),
        &vec(npy("group_norm", "bias")),
        Act::None,
    );
    assert_close(
        out.as_slice().unwrap(),
        &vec(npy("group_norm", "out")),
        1e-5,
        "group norm",
    );
}

#[test]
fn layer_norm_over_channels_per_token() {
    // Tokens (1, 5, 8) -> our layout: 8 channels at 5 positions.
    let x = npy("layer_norm", "x").index_axis_move(Axis(0), 0);
    let x = Array3::from_shape_vec((8, 1, 5), x.t().iter().copied().collect()).unwrap();
    let out = kernels::layer_norm(
        &x.view(),
        &vec(npy("layer_norm", "weight")),
        &vec(npy("layer_norm", "bias")),
    );
    let got: Vec<f32> = out.into_shape_with_order((8, 5)).unwrap().t().iter().copied().collect();
    assert_close(&got, &vec(npy("layer_norm", "out")), 1e-5, "layer norm");
}

#[test]
fn gelu_is_the_erf_form() {
    let got: Vec<f32> = npy("gelu", "x").iter().map(|&v| kernels::gelu(v)).collect();
    assert_close(&got, &vec(npy("gelu", "out")), 1e-6, "gelu");
}

#[test]
fn bilinear_resize_align_corners_false() {
    for case in ["a", "b", "c"] {
        let want = npy("interpolate_bilinear", &format!("{case}_out"));
        let (ho, wo) = (want.shape()[2], want.shape()[3]);
        let out = kernels::resize_bilinear(&chw(npy("interpolate_bilinear", &format!("{case}_x"))).view(), ho, wo);
        assert_close(out.as_slice().unwrap(), &vec(want), 1e-6, case);
    }
}

#[test]
fn pixel_shuffle_channel_order() {
    let out = kernels::pixel_shuffle(&chw(npy("pixel_shuffle", "x")).view(), 2);
    assert_close(
        out.as_slice().unwrap(),
        &vec(npy("pixel_shuffle", "out")),
        0.0,
        "pixel shuffle",
    );
}

#[test]
fn grid_sample_zeros_align_corners_true() {
    // The warp kernel's sampler, fed with PyTorch's grid: identity geometry is bypassed by
    // sampling each grid point directly through the same pixel mapping.
    let x = chw(npy("grid_sample", "x"));
    let grid = npy("grid_sample", "grid");
    let want = chw(npy("grid_sample", "out"));
    let (c, h, w) = x.dim();
    let (gh, gw) = (grid.shape()[1], grid.shape()[2]);
    for i in 0..gh {
        for j in 0..gw {
            let px = geometry::grid_to_pixel(grid[[0, i, j, 0]], w as u32);
            let py = geometry::grid_to_pixel(grid[[0, i, j, 1]], h as u32);
            let got = kernels::sample_bilinear_zeros(&x.view(), px, py);
            for ci in 0..c {
                let wv = want[[ci, i, j]];
                assert!((got[ci] - wv).abs() <= 1e-5, "({i},{j}) ch {ci}: {} vs {wv}", got[ci]);
            }
        }
    }
}

#[test]
fn pose_to_rotation_is_rx_ry_rz() {
    let poses = npy("pose_to_rotation", "poses");
    let r = npy("pose_to_rotation", "R");
    let t = npy("pose_to_rotation", "t");
    for p in 0..poses.shape()[0] {
        let v: [f32; 6] = std::array::from_fn(|i| poses[[p, i]]);
        let tr = RigidTransform::from_pose(&v);
        for i in 0..3 {
            assert!((tr.t[i] - t[[p, i]]).abs() == 0.0);
            for j in 0..3 {
                assert!((tr.r[i][j] - r[[p, i, j]]).abs() <= 1e-6, "pose {p} R[{i}][{j}]");
            }
        }
    }
}

#[test]
fn warp_back_projects_transforms_and_samples() {
    let k: [f32; 4] = std::array::from_fn(|i| npy("warp", "intrinsics")[i]);
    let kf = Intrinsics::from_array(k).feature_grid(8);
    let want_kf = vec(npy("warp", "intrinsics_feature"));
    assert_close(&kf.to_array(), &want_kf, 1e-6, "feature intrinsics (half-pixel rule)");
    let inv = chw(npy("warp", "invdepth"));
    let depth: Vec<f32> = inv.iter().map(|&v| geometry::depth_from_inverse(v)).collect();
    assert_close(&depth, &vec(npy("warp", "depth")), 1e-6, "depth from inverse depth");
    let pose: [f32; 6] = std::array::from_fn(|i| npy("warp", "pose")[[0, i]]);
    let grid = npy("warp", "grid");
    let (_, h, w) = inv.dim();
    let tr = RigidTransform::from_pose(&pose);
    for v in 0..h {
        for u in 0..w {
            let g = geometry::warp_to_grid(&kf, &tr, u as u32, v as u32, inv[[0, v, u]], w as u32, h as u32);
            for a in 0..2 {
                let want = grid[[0, v, u, a]];
                assert!(
                    (g[a] - want).abs() <= 1e-4 * (1.0 + want.abs()),
                    "grid ({v},{u})[{a}]: {} vs {want}",
                    g[a]
                );
            }
        }
    }
    let fi = chw(npy("warp", "feat_i"));
    let fr = chw(npy("warp", "feat_r"));
    let warped = kernels::warp(&fi.view(), &inv.view(), pose, Intrinsics::from_array(k), 8);
    assert_close(warped.as_slice().unwrap(), &vec(npy("warp", "warped")), 1e-4, "warped");
    let cost: Vec<f32> = fr.iter().zip(warped.iter()).map(|(r, x)| (r - x) * (r - x)).collect();
    assert_close(&cost, &vec(npy("warp", "cost")), 1e-4, "cost");
}

/// One NeWCRFs attention layer from the kernels, in the order the graph builder uses.
fn crf_layer(x: Array3<f32>, v: Array3<f32>) -> (Array3<f32>, Array3<f32>) {
    let p = |name: &str| vec(npy("window_attention", &format!("params/{name}")));
    let (e, h, w) = x.dim();
    let (hp, wp) = (h.div_ceil(7) * 7, w.div_ceil(7) * 7);
    let pad = |a: &ArrayView3<f32>| {
        let mut out = Array3::zeros((a.dim().0, hp, wp));
        out.slice_mut(ndarray::s![.., ..h, ..w]).assign(a);
        out
    };
    let linear = |a: &ArrayView3<f32>, key: &str, cout: usize, act| {
        let g = ConvGeom {
            kernel: (1, 1),
            stride: (1, 1),
            pad: (0, 0),
        };
        kernels::conv2d(
            a,
            &p(&format!("{key}.weight")),
            &p(&format!("{key}.bias")),
            cout,
            g,
            act,
        )
    };
    let vp = pad(&v.view());
    let mut x = x;
    let mut after_block0 = None;
    for blk in 0..2 {
        let b = format!("blocks.{blk}");
        let xn = kernels::layer_norm(
            &x.view(),
            &p(&format!("{b}.norm1.weight")),
            &p(&format!("{b}.norm1.bias")),
        );
        let qk = linear(&pad(&xn.view()).view(), &format!("{b}.attn.qk"), 2 * e, Act::None);
        let table = p(&format!("{b}.attn.relative_position_bias_table"));
        let a = kernels::window_attention(&qk.view(), &vp.view(), &table, 2, 7, if blk == 1 { 3 } else { 0 });
        let a = a.slice(ndarray::s![.., ..h, ..w]).to_owned();
        x = &x + &linear(&a.view(), &format!("{b}.attn.proj"), e, Act::None);
        let y = kernels::layer_norm(
            &x.view(),
            &p(&format!("{b}.norm2.weight")),
            &p(&format!("{b}.norm2.bias")),
        );
        let y = linear(&y.view(), &format!("{b}.mlp.fc1"), 4 * e, Act::None).mapv(kernels::gelu);
        x = &x + &linear(&y.view(), &format!("{b}.mlp.fc2"), e, Act::None);
        if blk == 0 {
            after_block0 = Some(x.clone());
        }
    }
    (
        kernels::layer_norm(&x.view(), &p("norm.weight"), &p("norm.bias")),
        after_block0.unwrap(),
    )
}

#[test]
fn window_attention_partition_bias_and_shift_mask() {
    for prefix in ["", "small_"] {
        let x = chw(npy("window_attention", &format!("{prefix}x")));
        let v = chw(npy("window_attention", &format!("{prefix}v")));
        let (e, h, w) = x.dim();
        let (out, block0) = crf_layer(x, v);
        // block0_out is tokens (1, H·W, E).
        let b0 = npy("window_attention", &format!("{prefix}block0_out"));
        let got: Vec<f32> = block0
            .into_shape_with_order((e, h * w))
            .unwrap()
            .t()
            .iter()
            .copied()
            .collect();
        assert_close(&got, &vec(b0), 1e-4, &format!("{prefix}W-MSA block"));
        assert_close(
            out.as_slice().unwrap(),
            &vec(npy("window_attention", &format!("{prefix}out"))),
            1e-4,
            &format!("{prefix}layer"),
        );
    }
}

#[test]
fn sepconvgru_gate_order_and_passes() {
    let p = |n: &str| vec(npy("sepconvgru", n));
    let h0 = chw(npy("sepconvgru", "h"));
    let x = chw(npy("sepconvgru", "x"));
    let mut h = h0;
    for (pass, k, pad) in [(1, (1, 5), (0, 2)), (2, (5, 1), (2, 0))] {
        let g = ConvGeom {
            kernel: k,
            stride: (1, 1),
            pad,
        };
        let conv = |inp: &Array3<f32>, name: &str, act| {
            kernels::conv2d(
                &inp.view(),
                &p(&format!("{name}{pass}.weight")),
                &p(&format!("{name}{pass}.bias")),
                4,
                g,
                act,
            )
        };
        let hx = ndarray::concatenate(Axis(0), &[h.view(), x.view()]).unwrap();
        let z = conv(&hx, "convz", Act::Sigmoid);
        let r = conv(&hx, "convr", Act::Sigmoid);
        let rhx = ndarray::concatenate(Axis(0), &[(&r * &h).view(), x.view()]).unwrap();
        let q = conv(&rhx, "convq", Act::Tanh);
        h = (1.0 - &z) * &h + &z * &q;
        if pass == 1 {
            assert_close(
                h.as_slice().unwrap(),
                &vec(npy("sepconvgru", "h_after_horizontal")),
                1e-5,
                "horizontal pass",
            );
        }
    }
    assert_close(h.as_slice().unwrap(), &vec(npy("sepconvgru", "out")), 1e-5, "h'");
}

#[test]
fn convex_upsample_tap_and_mask_order() {
    let inv = chw(npy("convex_upsample", "invdepth"));
    let mask = chw(npy("convex_upsample", "mask"));
    let out = kernels::convex_upsample(&inv.view(), &mask.view(), 8);
    assert_close(
        out.as_slice().unwrap(),
        &vec(npy("convex_upsample", "out")),
        1e-5,
        "convex upsample",
    );
}

#[test]
fn softmax_subtracts_the_row_max() {
    let x = npy("softmax", "x");
    let want = npy("softmax", "out");
    for (row, wrow) in x.outer_iter().zip(want.outer_iter()) {
        let mut r: Vec<f32> = row.iter().copied().collect();
        kernels::softmax_in_place(&mut r);
        assert!(r.iter().all(|v| v.is_finite()));
        assert_close(&r, &wrow.iter().copied().collect::<Vec<_>>(), 1e-6, "softmax");
    }
}

#[test]
fn softmax_never_leaves_subnormal_probabilities() {
    // Gaps below the row maximum from 0 to -200 nats: exp of -87.3 .. -103.9 is subnormal in f32
    // (slow on many CPUs); entries beyond SOFTMAX_FLUSH (-69) become exactly 0, the rest keep
    // their exact value.
    let gaps: Vec<f32> = (0..=400).map(|i| -0.5 * i as f32).collect();
    let mut r: Vec<f32> = gaps.iter().map(|g| 3.0 + g).collect();
    kernels::softmax_in_place(&mut r);
    let sum: f64 = gaps
        .iter()
        .filter(|&&g| g >= kernels::SOFTMAX_FLUSH)
        .map(|&g| (g as f64).exp())
        .sum();
    for (&g, &p) in gaps.iter().zip(&r) {
        assert!(!p.is_subnormal(), "gap {g}: subnormal {p:e}");
        if g < kernels::SOFTMAX_FLUSH {
            assert_eq!(p, 0.0, "gap {g}");
        } else {
            let want = ((g as f64).exp() / sum) as f32;
            assert!((p - want).abs() <= 1e-6 * want, "gap {g}: {p:e} vs {want:e}");
        }
    }
    let total: f64 = r.iter().map(|&p| p as f64).sum();
    assert!((total - 1.0).abs() < 1e-6, "row sum {total}");
}

#[test]
fn cta_attention_is_scaled_single_head_with_residual() {
    let p = |n: &str| vec(npy("cta", n));
    let one = ConvGeom {
        kernel: (1, 1),
        stride: (1, 1),
        pad: (0, 0),
    };
    let ctx = chw(npy("cta", "context"));
    let g = chw(npy("cta", "g"));
    let ft = chw(npy("cta", "temporal"));
    let q = kernels::conv2d(&ctx.view(), &p("theta.weight"), &p("theta.bias"), 6, one, Act::None) + &g;
    let k = kernels::conv2d(&ctx.view(), &p("phi.weight"), &p("phi.bias"), 6, one, Act::None) + &g;
    let a = kernels::attention_matrix(&q.view(), &k.view(), 1.0 / 6f32.sqrt());
    assert_close(a.as_slice().unwrap(), &vec(npy("cta", "attention")), 1e-5, "A");
    let v = kernels::conv2d(&ft.view(), &p("sigma.weight"), &p("sigma.bias"), 5, one, Act::None);
    let out = kernels::attention_apply(&a.view(), &v.view()) + &ft;
    assert_close(out.as_slice().unwrap(), &vec(npy("cta", "out")), 1e-5, "A·V + F^t");
}
