//! Float kernels, one per graph op, with PyTorch's semantics (spec section 5).
//!
//! Tensors are batch-1 `[C, H, W]` in standard (row-major) layout. Convolutions and the CTA
//! products go through matrixmultiply's sgemm; the rest are direct loops (they are a small
//! fraction of the MACs).

use crate::graph::Act;
use ctadepth_runtime::geometry::{self, Intrinsics, RigidTransform};
use ndarray::{s, Array3, ArrayView3, Axis};

/// Logit gap below the row maximum under which a softmax entry is flushed to 0: `exp(−69)` is
/// 1e-30, so a flushed probability moves a consumer's output by at most `1e-30 · N` of its
/// largest input. Without it a sharp attention row (the trained CTA at 320x960: logit gaps of
/// hundreds) is mostly subnormal floats, and x86 takes a slow microcode path for every subnormal
/// operand and result (of `exp` and of the `A·V` product): the `paper` preset ran 4.5x slower.
pub const SOFTMAX_FLUSH: f32 = -69.0;

/// Softmax of one row in place: subtract the row maximum, exponentiate (0 for gaps beyond
/// [`SOFTMAX_FLUSH`]), divide by the sum (accumulated in f64).
pub fn softmax_in_place(row: &mut [f32]) {
    let max = row.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v));
    let mut sum = 0.0f64;
    row.iter_mut().for_each(|v| {
        let d = *v - max;
        *v = if d < SOFTMAX_FLUSH { 0.0 } else { d.exp() };
        sum += *v as f64;
    });
    let inv = (1.0 / sum) as f32;
    row.iter_mut().for_each(|v| *v *= inv);
}

/// Geometry of one convolution.
#[derive(Clone, Copy, Debug)]
pub struct ConvGeom {
    /// Kernel `(kh, kw)`.
    pub kernel: (usize, usize),
    /// Stride `(sh, sw)`.
    pub stride: (usize, usize),
    /// Padding `(ph, pw)`.
    pub pad: (usize, usize),
}

/// Applies an activation in place.
pub fn activate(x: &mut [f32], act: Act) {
    match act {
        Act::None => {}
        Act::Relu => x.iter_mut().for_each(|v| *v = v.max(0.0)),
        Act::Sigmoid => x.iter_mut().for_each(|v| *v = 1.0 / (1.0 + (-*v).exp())),
        Act::Tanh => x.iter_mut().for_each(|v| *v = v.tanh()),
    }
}

/// `c (m x n) = a (m x k) · b (k x n)` with explicit strides (row stride, column stride).
#[allow(clippy::too_many_arguments)]
fn sgemm(
    m: usize,
    k: usize,
    n: usize,
    a: &[f32],
    a_strides: (isize, isize),
    b: &[f32],
    b_strides: (isize, isize),
    c: &mut [f32],
) {
    assert!(c.len() >= m * n);
    // SAFETY: the callers size `a`, `b` and `c` for the given dimensions and strides (checked by
    // the asserts at each call site); matrixmultiply reads a and b and writes c only inside them.
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            1.0,
            a.as_ptr(),
            a_strides.0,
            a_strides.1,
            b.as_ptr(),
            b_strides.0,
            b_strides.1,
            0.0,
            c.as_mut_ptr(),
            n as isize,
            1,
        );
    }
}

/// im2col: column matrix `[cin·kh·kw, ho·wo]` of zero-padded input patches, tap order
/// `(ci, ky, kx)` to match PyTorch's `[O, I, kh, kw]` weights.
fn im2col(x: &ArrayView3<f32>, g: ConvGeom, ho: usize, wo: usize) -> Vec<f32> {
    let (cin, h, w) = x.dim();
    let (kh, kw) = g.kernel;
    let n = ho * wo;
    let mut cols = vec![0.0f32; cin * kh * kw * n];
    let xs = x.as_slice().expect("standard layout");
    for ci in 0..cin {
        let plane = &xs[ci * h * w..(ci + 1) * h * w];
        for ky in 0..kh {
            for kx in 0..kw {
                let row = ((ci * kh + ky) * kw + kx) * n;
                for oy in 0..ho {
                    let iy = (oy * g.stride.0 + ky) as isize - g.pad.0 as isize;
                    if iy < 0 || iy >= h as isize {
                        continue;
                    }
                    let src = &plane[iy as usize * w..(iy as usize + 1) * w];
                    let dst = &mut cols[row + oy * wo..row + (oy + 1) * wo];
                    for (ox, d) in dst.iter_mut().enumerate() {
                        let ix = (ox * g.stride.1 + kx) as isize - g.pad.1 as isize;
                        if ix >= 0 && ix < w as isize {
                            *d = src[ix as usize];
                        }
                    }
                }
            }
        }
    }
    cols
}

/// Convolution: `weight` is `[cout, cin·kh·kw]` row-major (PyTorch's layout), `bias` `[cout]`.
pub fn conv2d(x: &ArrayView3<f32>, weight: &[f32], bias: &[f32], cout: usize, g: ConvGeom, act: Act) -> Array3<f32> {
    let (cin, h, w) = x.dim();
    let ho = (h + 2 * g.pad.0 - g.kernel.0) / g.stride.0 + 1;
    let wo = (w + 2 * g.pad.1 - g.kernel.1) / g.stride.1 + 1;
    let k = cin * g.kernel.0 * g.kernel.1;
    let n = ho * wo;
    assert_eq!(weight.len(), cout * k, "conv weight size");
    let mut out = vec![0.0f32; cout * n];
    let pointwise = g.kernel == (1, 1) && g.stride == (1, 1) && g.pad == (0, 0);
    if pointwise {
        let xs = x.as_slice().expect("standard layout");
        sgemm(cout, k, n, weight, (k as isize, 1), xs, (n as isize, 1), &mut out);
    } else {
        let cols = im2col(x, g, ho, wo);
        sgemm(cout, k, n, weight, (k as isize, 1), &cols, (n as isize, 1), &mut out);
    }
    for (c, plane) in out.chunks_mut(n).enumerate() {
        let b = bias[c];
        plane.iter_mut().for_each(|v| *v += b);
        activate(plane, act);
    }
    Array3::from_shape_vec((cout, ho, wo), out).expect("conv output shape")
}

/// Max pool; padded taps never win (PyTorch pads with -inf).
pub fn max_pool(x: &ArrayView3<f32>, kernel: usize, stride: usize, pad: usize) -> Array3<f32> {
    let (c, h, w) = x.dim();
    let ho = (h + 2 * pad - kernel) / stride + 1;
    let wo = (w + 2 * pad - kernel) / stride + 1;
    let mut out = Array3::<f32>::from_elem((c, ho, wo), f32::NEG_INFINITY);
    for ci in 0..c {
        for oy in 0..ho {
            for ox in 0..wo {
                let mut m = f32::NEG_INFINITY;
                for ky in 0..kernel {
                    let iy = (oy * stride + ky) as isize - pad as isize;
                    if iy < 0 || iy >= h as isize {
                        continue;
                    }
                    for kx in 0..kernel {
                        let ix = (ox * stride + kx) as isize - pad as isize;
                        if ix >= 0 && ix < w as isize {
                            m = m.max(x[[ci, iy as usize, ix as usize]]);
                        }
                    }
                }
                out[[ci, oy, ox]] = m;
            }
        }
    }
    out
}

/// PyTorch's adaptive pooling bin `[floor(i·n/s), ceil((i+1)·n/s))`.
pub fn adaptive_bin(i: usize, n: usize, s: usize) -> (usize, usize) {
    ((i * n) / s, ((i + 1) * n).div_ceil(s))
}

/// `AdaptiveAvgPool2d(size)`.
pub fn adaptive_avg_pool(x: &ArrayView3<f32>, size: usize) -> Array3<f32> {
    let (c, h, w) = x.dim();
    let mut out = Array3::<f32>::zeros((c, size, size));
    for ci in 0..c {
        for oy in 0..size {
            let (y0, y1) = adaptive_bin(oy, h, size);
            for ox in 0..size {
                let (x0, x1) = adaptive_bin(ox, w, size);
                let sum: f64 = x.slice(s![ci, y0..y1, x0..x1]).iter().map(|&v| v as f64).sum();
                out[[ci, oy, ox]] = (sum / ((y1 - y0) * (x1 - x0)) as f64) as f32;
            }
        }
    }
    out
}

/// Normalisation epsilon of every LayerNorm and GroupNorm.
pub const NORM_EPS: f64 = 1e-5;

/// GroupNorm with affine parameters, then an activation.
pub fn group_norm(x: &ArrayView3<f32>, groups: usize, gamma: &[f32], beta: &[f32], act: Act) -> Array3<f32> {
    let (c, h, w) = x.dim();
    let per = c / groups;
    let mut out = x.to_owned();
    for g in 0..groups {
        let block = x.slice(s![g * per..(g + 1) * per, .., ..]);
        let n = (per * h * w) as f64;
        let mean = block.iter().map(|&v| v as f64).sum::<f64>() / n;
        let var = block.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
        let inv = 1.0 / (var + NORM_EPS).sqrt();
        for ci in g * per..(g + 1) * per {
            let (ga, be) = (gamma[ci] as f64, beta[ci] as f64);
            out.slice_mut(s![ci, .., ..])
                .mapv_inplace(|v| (((v as f64 - mean) * inv) * ga + be) as f32);
        }
    }
    activate(out.as_slice_mut().expect("owned"), act);
    out
}

/// LayerNorm over channels at every position.
pub fn layer_norm(x: &ArrayView3<f32>, gamma: &[f32], beta: &[f32]) -> Array3<f32> {
    let (c, h, w) = x.dim();
    let hw = h * w;
    let xs = x.as_slice().expect("standard layout");
    let mut out = vec![0.0f32; c * hw];
    for p in 0..hw {
        let mean = (0..c).map(|ci| xs[ci * hw + p] as f64).sum::<f64>() / c as f64;
        let var = (0..c).map(|ci| (xs[ci * hw + p] as f64 - mean).powi(2)).sum::<f64>() / c as f64;
        let inv = 1.0 / (var + NORM_EPS).sqrt();
        for ci in 0..c {
            out[ci * hw + p] = (((xs[ci * hw + p] as f64 - mean) * inv) * gamma[ci] as f64 + beta[ci] as f64) as f32;
        }
    }
    Array3::from_shape_vec((c, h, w), out).expect("layer norm shape")
}

/// Exact GELU `0.5·x·(1 + erf(x/√2))`.
pub fn gelu(v: f32) -> f32 {
    let x = v as f64;
    (0.5 * x * (1.0 + libm::erf(x / std::f64::consts::SQRT_2))) as f32
}

/// One output coordinate of `F.interpolate(bilinear, align_corners=False)`: lower tap, upper
/// tap and the weight of the upper tap.
pub fn resize_taps(dst: usize, in_size: usize, out_size: usize) -> (usize, usize, f32) {
    let scale = in_size as f32 / out_size as f32;
    let src = ((dst as f32 + 0.5) * scale - 0.5).max(0.0);
    let i0 = (src.floor() as usize).min(in_size - 1);
    let i1 = (i0 + 1).min(in_size - 1);
    (i0, i1, src - i0 as f32)
}

/// Bilinear resize with `align_corners = False` to `(ho, wo)`.
pub fn resize_bilinear(x: &ArrayView3<f32>, ho: usize, wo: usize) -> Array3<f32> {
    let (c, h, w) = x.dim();
    let ys: Vec<_> = (0..ho).map(|y| resize_taps(y, h, ho)).collect();
    let xs: Vec<_> = (0..wo).map(|x| resize_taps(x, w, wo)).collect();
    let mut out = Array3::<f32>::zeros((c, ho, wo));
    for ci in 0..c {
        for (oy, &(y0, y1, ly)) in ys.iter().enumerate() {
            for (ox, &(x0, x1, lx)) in xs.iter().enumerate() {
                let top = (1.0 - lx) * x[[ci, y0, x0]] + lx * x[[ci, y0, x1]];
                let bot = (1.0 - lx) * x[[ci, y1, x0]] + lx * x[[ci, y1, x1]];
                out[[ci, oy, ox]] = (1.0 - ly) * top + ly * bot;
            }
        }
    }
    out
}

/// PixelShuffle by `f`.
pub fn pixel_shuffle(x: &ArrayView3<f32>, f: usize) -> Array3<f32> {
    let (c, h, w) = x.dim();
    let co = c / (f * f);
    Array3::from_shape_fn((co, h * f, w * f), |(oc, y, xx)| {
        let (i, j) = (y % f, xx % f);
        x[[oc * f * f + i * f + j, y / f, xx / f]]
    })
}

/// Swin / NeWCRFs window attention over padded maps (see `Op::WindowAttention`).
/// `table` is the relative-position bias `[(2w−1)², heads]` row-major.
pub fn window_attention(
    qk: &ArrayView3<f32>,
    v: &ArrayView3<f32>,
    table: &[f32],
    heads: usize,
    win: usize,
    shift: usize,
) -> Array3<f32> {
    let (e, hp, wp) = v.dim();
    let hd = e / heads;
    let scale = (hd as f32).powf(-0.5);
    let n = win * win;
    let span = 2 * win - 1;
    let mut out = Array3::<f32>::zeros((e, hp, wp));
    // Region id of a position of the rolled map (Swin's img_mask slices), only used when shifted.
    let region = |p: usize, size: usize| -> usize {
        if p < size - win {
            0
        } else if p < size - shift {
            1
        } else {
            2
        }
    };
    let mut q = vec![0.0f32; n * hd];
    let mut k = vec![0.0f32; n * hd];
    let mut vv = vec![0.0f32; n * hd];
    let mut logits = vec![0.0f32; n];
    for wy in 0..hp / win {
        for wx in 0..wp / win {
            // Token t of this window sits at rolled (wy·w + t/w, wx·w + t%w), i.e. at original
            // ((· + shift) mod Hp, (· + shift) mod Wp).
            let pos: Vec<(usize, usize)> = (0..n)
                .map(|t| ((wy * win + t / win + shift) % hp, (wx * win + t % win + shift) % wp))
                .collect();
            let reg: Vec<usize> = (0..n)
                .map(|t| region(wy * win + t / win, hp) * 3 + region(wx * win + t % win, wp))
                .collect();
            for h in 0..heads {
                for (t, &(y, x)) in pos.iter().enumerate() {
                    for d in 0..hd {
                        q[t * hd + d] = qk[[h * hd + d, y, x]] * scale;
                        k[t * hd + d] = qk[[e + h * hd + d, y, x]];
                        vv[t * hd + d] = v[[h * hd + d, y, x]];
                    }
                }
                for i in 0..n {
                    let (yi, xi) = (i / win, i % win);
                    let qi = &q[i * hd..(i + 1) * hd];
                    for (j, l) in logits.iter_mut().enumerate() {
                        let (yj, xj) = (j / win, j % win);
                        let kj = &k[j * hd..(j + 1) * hd];
                        let dot: f32 = qi.iter().zip(kj).map(|(a, b)| a * b).sum();
                        let idx = (yi + win - 1 - yj) * span + (xi + win - 1 - xj);
                        let mut val = dot + table[idx * heads + h];
                        if shift > 0 && reg[i] != reg[j] {
                            val += -100.0;
                        }
                        *l = val;
                    }
                    softmax_in_place(&mut logits);
                    let (y, x) = pos[i];
                    for d in 0..hd {
                        let acc: f32 = logits.iter().enumerate().map(|(j, p)| p * vv[j * hd + d]).sum();
                        out[[h * hd + d, y, x]] = acc;
                    }
                }
            }
        }
    }
    out
}

/// Mean over H, W of a 6-channel map, rotation part × 0.01 (DRO PoseHead).
pub fn pose_mean(x: &ArrayView3<f32>) -> Array3<f32> {
    let mut out = Array3::<f32>::zeros((6, 1, 1));
    for c in 0..6 {
        let m = x.index_axis(Axis(0), c).iter().map(|&v| v as f64).sum::<f64>() / (x.dim().1 * x.dim().2) as f64;
        out[[c, 0, 0]] = if c >= 3 { (m * 0.01) as f32 } else { m as f32 };
    }
    out
}

/// Bilinear sample of every channel at pixel coordinates `(px, py)` with `grid_sample`'s zero
/// padding: each of the four taps that falls outside the map contributes 0 on its own.
pub fn sample_bilinear_zeros(feat: &ArrayView3<f32>, px: f32, py: f32) -> Vec<f32> {
    let (c, h, w) = feat.dim();
    let mut out = vec![0.0f32; c];
    if !(px.is_finite() && py.is_finite()) {
        return out;
    }
    let (x0, y0) = (px.floor(), py.floor());
    let (fx, fy) = (px - x0, py - y0);
    let taps = [
        (x0, y0, (1.0 - fx) * (1.0 - fy)),
        (x0 + 1.0, y0, fx * (1.0 - fy)),
        (x0, y0 + 1.0, (1.0 - fx) * fy),
        (x0 + 1.0, y0 + 1.0, fx * fy),
    ];
    for (tx, ty, wt) in taps {
        if tx < 0.0 || ty < 0.0 || tx > (w - 1) as f32 || ty > (h - 1) as f32 {
            continue;
        }
        let (tx, ty) = (tx as usize, ty as usize);
        for (ci, o) in out.iter_mut().enumerate() {
            *o += wt * feat[[ci, ty, tx]];
        }
    }
    out
}

/// Warps `feat` (neighbour) into the reference grid with inverse depth `inv`, the pose and the
/// network-input intrinsics (spec 5.5; `grid_sample` bilinear, zeros, align_corners True).
pub fn warp(
    feat: &ArrayView3<f32>,
    inv: &ArrayView3<f32>,
    pose: [f32; 6],
    intrinsics: Intrinsics,
    stride: usize,
) -> Array3<f32> {
    let (c, h, w) = feat.dim();
    let k = intrinsics.feature_grid(stride as u32);
    let t = RigidTransform::from_pose(&pose);
    let mut out = Array3::<f32>::zeros((c, h, w));
    for v in 0..h {
        for u in 0..w {
            let g = geometry::warp_to_grid(&k, &t, u as u32, v as u32, inv[[0, v, u]], w as u32, h as u32);
            let px = geometry::grid_to_pixel(g[0], w as u32);
            let py = geometry::grid_to_pixel(g[1], h as u32);
            let sample = sample_bilinear_zeros(feat, px, py);
            for (ci, value) in sample.into_iter().enumerate() {
                out[[ci, v, u]] = value;
            }
        }
    }
    out
}

/// `softmax_rows((scale·Q)ᵀ K)` for `Q`, `K` of shape `[d, H, W]`: `[1, N, N]`.
pub fn attention_matrix(q: &ArrayView3<f32>, k: &ArrayView3<f32>, scale: f32) -> Array3<f32> {
    let (d, h, w) = q.dim();
    let n = h * w;
    let qs: Vec<f32> = q.iter().map(|v| v * scale).collect();
    let ks = k.as_slice().expect("standard layout");
    let mut a = vec![0.0f32; n * n];
    // logits[i, j] = Σ_c Q[c, i] K[c, j]: A = Qᵀ (n x d, strides (1, n)) · K (d x n).
    sgemm(n, d, n, &qs, (1, n as isize), ks, (n as isize, 1), &mut a);
    a.chunks_mut(n).for_each(softmax_in_place);
    Array3::from_shape_vec((1, n, n), a).expect("attention shape")
}

/// `out[:, i] = Σ_j A[i, j] V[:, j]`: `V (C x N) · Aᵀ`.
pub fn attention_apply(a: &ArrayView3<f32>, v: &ArrayView3<f32>) -> Array3<f32> {
    let (c, h, w) = v.dim();
    let n = h * w;
    let as_ = a.as_slice().expect("standard layout");
    let vs = v.as_slice().expect("standard layout");
    assert_eq!(as_.len(), n * n);
    let mut out = vec![0.0f32; c * n];
    sgemm(c, n, n, vs, (n as isize, 1), as_, (1, n as isize), &mut out);
    Array3::from_shape_vec((c, h, w), out).expect("attention output shape")
}

/// Convex upsampling by `f` (DRO `upsample_depth`, no ×f factor on the values).
pub fn convex_upsample(inv: &ArrayView3<f32>, mask: &ArrayView3<f32>, f: usize) -> Array3<f32> {
    let (_, h, w) = inv.dim();
    let mut out = Array3::<f32>::zeros((1, h * f, w * f));
    let tap = |y: isize, x: isize| -> f32 {
        if y < 0 || x < 0 || y >= h as isize || x >= w as isize {
            0.0
        } else {
            inv[[0, y as usize, x as usize]]
        }
    };
    for y in 0..h {
        for x in 0..w {
            let nb: Vec<f32> = (0..9)
                .map(|k| tap(y as isize + k / 3 - 1, x as isize + k % 3 - 1))
                .collect();
            for a in 0..f {
                for b in 0..f {
                    let mut w: [f32; 9] = std::array::from_fn(|k| mask[[k * f * f + a * f + b, y, x]]);
                    softmax_in_place(&mut w);
                    let val: f32 = w.iter().zip(&nb).map(|(p, d)| p * d).sum();
                    out[[0, y * f + a, x * f + b]] = val;
                }
            }
        }
    }
    out
}
