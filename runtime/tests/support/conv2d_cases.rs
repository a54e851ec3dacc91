//! The convolution cases of `tests/paths/conv2d.rs` (the `conv2d` part kernels): the case
//! struct, its random generators and strategies, the packed weights, a path's run on output parts
//! split at arbitrary pixels, and the check of every path against the OHWI reference's full call.

use ctadepth_runtime::kernels::packed::{pack_weights, PackedLayout};
use ctadepth_runtime::kernels::path::Kernels;
use ctadepth_runtime::kernels::reference::winograd::{
    check_winograd_weights, conv2d_s8_winograd_scalar, transform_bias, transform_weights, WinogradConv2dParams,
    WinogradLayout,
};
use ctadepth_runtime::kernels::reference::{check_packed_weights, conv2d_s8, Conv2dParams, PackedConv2dParams};
use ctadepth_runtime::kernels::scratch::{conv2d_bytes, conv2d_winograd_bytes};
use ctadepth_runtime::kernels::{Conv2dShape, KernelError, OutputRange, Padding};
use ctadepth_runtime::quant::Multiplier;
use proptest::prelude::*;

use super::paths::check_parts;
use super::rng::Rng;

/// One random convolution problem.
#[derive(Debug, Clone)]
pub struct Case {
    pub shape: Conv2dShape,
    pub input: Vec<i8>,
    pub weights: Vec<i8>,
    pub bias: Vec<i32>,
    pub multipliers: Vec<Multiplier>,
    pub z_in: i32,
    pub z_out: i32,
    pub relu: bool,
    pub split: f64,
    /// The byte the scratch holds before the first part (and, stale, before the second).
    pub fill: u8,
}

pub fn code(kind: u8, r: u32) -> i8 {
    match kind {
        0 => -128,
        1 => 127,
        _ => (r % 256) as u8 as i8,
    }
}

/// The exact accumulators `bias[c] + Σ w · (x − z_in)` of every output pixel (the definition,
/// for choosing multipliers that keep the outputs inside the clamp); `max[c] = max |acc|`.
pub fn max_acc(shape: &Conv2dShape, input: &[i8], weights: &[i8], bias: &[i32], z_in: i32) -> Vec<i64> {
    let (oh, ow) = shape.output_dims().unwrap();
    let k = shape.kernel_h * shape.kernel_w * shape.in_c;
    let p = shape.padding;
    let mut max = vec![0i64; shape.out_c];
    for oy in 0..oh {
        for ox in 0..ow {
            for (c, m) in max.iter_mut().enumerate() {
                let mut acc = bias[c] as i64;
                for ky in 0..shape.kernel_h {
                    let py = oy * shape.stride_h + ky * shape.dilation_h;
                    if py < p.top || py - p.top >= shape.in_h {
                        continue;
                    }
                    for kx in 0..shape.kernel_w {
                        let px = ox * shape.stride_w + kx * shape.dilation_w;
                        if px < p.left || px - p.left >= shape.in_w {
                            continue;
                        }
                        let at = ((py - p.top) * shape.in_w + px - p.left) * shape.in_c;
                        let w0 = c * k + (ky * shape.kernel_w + kx) * shape.in_c;
                        for ic in 0..shape.in_c {
                            acc += weights[w0 + ic] as i64 * (input[at + ic] as i64 - z_in as i64);
                        }
                    }
                }
                *m = (*m).max(acc.abs());
            }
        }
    }
    max
}

/// Multiplier kinds: 0..=3 scaled to the channel's largest accumulator (`|acc · m|` up to about
/// 2^(5..9): outputs mostly inside the clamp, so the rounding is visible; small accumulators
/// give multipliers of 1/2 and more, the 64-bit epilogue), 4 `from_real` near `2^exp`, 5 a raw
/// valid multiplier with any shift in `[-31, 30]` (saturating outputs), 6 zero.
pub fn multiplier(kind: u8, exp: i32, max_acc: i64, rng: &mut Rng) -> Multiplier {
    let f = 0.5 + (rng.u32() % 1000) as f64 / 2000.0;
    match kind {
        5 => Multiplier {
            mantissa: (1 << 30) + (rng.u32() % (1 << 30)) as i32,
            shift: (rng.u32() % 62) as i32 - 31,
        },
        6 => Multiplier { mantissa: 0, shift: 0 },
        4 => Multiplier::from_real(f * 2f64.powi(exp - (rng.u32() % 3) as i32)).unwrap(),
        _ => {
            let target = 2f64.powi(5 + (rng.u32() % 5) as i32);
            let m = (f * target / max_acc.max(1) as f64).min(2f64.powi(29));
            Multiplier::from_real(m).unwrap()
        }
    }
}

/// A case from the strategies' values (`None` if the output is empty). One case in four (by the
/// seed) has small data unless `plain`; the scratch fill comes from the seed.
#[allow(clippy::type_complexity, clippy::too_many_arguments)]
fn build_with(
    plain: bool,
    (kh, kw): (usize, usize),
    (in_h, in_w, in_c, out_c): (usize, usize, usize, usize),
    (sh, sw, dh, dw): (usize, usize, usize, usize),
    (pt, pb, pl, pr): (usize, usize, usize, usize),
    (xk, wk, mk, seed): (u8, u8, u8, u64),
    (z_in, z_out, relu): (i32, i32, bool),
    (exp, split, big_bias): (i32, f64, bool),
) -> Option<Case> {
    let shape = Conv2dShape::new(in_h, in_w, in_c, out_c, kh, kw)
        .with_stride(sh, sw)
        .with_dilation(dh, dw)
        .with_padding(Padding {
            top: pt,
            bottom: pb,
            left: pl,
            right: pr,
        });
    shape.output_dims().ok()?;
    let mut rng = Rng::new(seed);
    // One case in four has small data (codes near z_in, weights in [-3, 3], small bias): small
    // accumulators, so multipliers reach 1/2 and above with informative outputs.
    let small = !plain && (seed >> 40) % 4 == 0;
    let input: Vec<i8> = (0..in_h * in_w * in_c)
        .map(|_| {
            let r = rng.u32();
            if small {
                return (z_in + (r % 9) as i32 - 4).clamp(-128, 127) as i8;
            }
            code(if xk < 2 { xk } else { (r % 7) as u8 }, r >> 3)
        })
        .collect();
    let k = kh * kw * in_c;
    let weights: Vec<i8> = (0..out_c * k)
        .map(|_| {
            let r = rng.u32();
            if small {
                return ((r % 7) as i32 - 3) as i8;
            }
            match if wk < 2 { wk } else { (r % 9) as u8 } {
                0 => -127,
                1 => 127,
                _ => (((r >> 4) % 255) as i32 - 127) as i8,
            }
        })
        .map(|w| if w == i8::MIN { -127 } else { w })
        .collect();
    let bias: Vec<i32> = (0..out_c)
        .map(|_| {
            if small {
                (rng.u32() % 101) as i32 - 50
            } else if big_bias {
                (rng.u32() as i32) >> 1 // up to ±2^30: near the accumulator bound
            } else {
                (rng.u32() % 200_001) as i32 - 100_000
            }
        })
        .collect();
    let max = max_acc(&shape, &input, &weights, &bias, z_in);
    let multipliers: Vec<Multiplier> = max
        .iter()
        .map(|&a| {
            let kind = if mk < 7 { mk } else { (rng.u32() % 7) as u8 };
            multiplier(kind, exp, a, &mut rng)
        })
        .collect();
    Some(Case {
        shape,
        input,
        weights,
        bias,
        multipliers,
        z_in,
        z_out,
        relu,
        split,
        fill: (seed >> 56) as u8,
    })
}

/// A case from the strategies' values (`None` if the output is empty), one in four (by the seed)
/// with small data.
#[allow(clippy::type_complexity)]
pub fn build(
    kernel: (usize, usize),
    dims: (usize, usize, usize, usize),
    stride_dilation: (usize, usize, usize, usize),
    padding: (usize, usize, usize, usize),
    kinds_seed: (u8, u8, u8, u64),
    zero_points_relu: (i32, i32, bool),
    exp_split_big_bias: (i32, f64, bool),
) -> Option<Case> {
    build_with(
        false,
        kernel,
        dims,
        stride_dilation,
        padding,
        kinds_seed,
        zero_points_relu,
        exp_split_big_bias,
    )
}

fn kernel_sizes() -> impl Strategy<Value = (usize, usize)> {
    prop_oneof![
        Just((1usize, 1usize)),
        Just((3, 3)),
        Just((7, 7)),
        Just((1, 5)),
        Just((5, 1)),
        Just((2, 3)),
    ]
}

/// The plain cases: full-range data (extreme codes and weights by kind), `in_c` up to 37, any
/// stride and dilation, multipliers `from_real` between `2^(exp-3)` and `2^exp` (exp ≤ 1, some
/// per-channel spread), moderate bias, and a scratch filled with `0x5a`.
pub fn plain_case() -> impl Strategy<Value = Case> {
    (
        kernel_sizes(),
        (1usize..=10, 1usize..=11, 1usize..=37, 1usize..=41),
        (1usize..=3, 1usize..=3, 1usize..=2, 1usize..=2),
        (0usize..=3, 0usize..=3, 0usize..=3, 0usize..=3),
        (0u8..6, 0u8..6, any::<u64>()),
        (
            prop_oneof![Just(-128), Just(127), -128i32..=127],
            -128i32..=127,
            any::<bool>(),
        ),
        (-30i32..=1, 0.0f64..1.0),
    )
        .prop_filter_map("output empty", |(a, b, c, d, (xk, wk, seed), f, (exp, split))| {
            let case = build_with(true, a, b, c, d, (xk, wk, 4, seed), f, (exp, split, false))?;
            Some(Case { fill: 0x5a, ..case })
        })
}

/// The full cases: [`plain_case`]'s shapes plus `in_c` of 60..=140, stride and padding of 1 and
/// 0 more often, both zero points at the ends, every multiplier kind of [`multiplier`], bias near
/// the accumulator bound, small data, and a scratch fill from the seed.
pub fn case() -> impl Strategy<Value = Case> {
    (
        kernel_sizes(),
        (
            1usize..=10,
            1usize..=11,
            prop_oneof![1usize..=37, 60usize..=140],
            1usize..=41,
        ),
        prop_oneof![
            Just((1usize, 1usize, 1usize, 1usize)),
            (1usize..=3, 1usize..=3, 1usize..=2, 1usize..=2)
        ],
        prop_oneof![
            Just((0usize, 0usize, 0usize, 0usize)),
            (0usize..=3, 0usize..=3, 0usize..=3, 0usize..=3)
        ],
        (0u8..6, 0u8..6, 0u8..=9, any::<u64>()),
        (
            prop_oneof![Just(-128), Just(127), -128i32..=127],
            prop_oneof![Just(-128), Just(127), -128i32..=127],
            any::<bool>(),
        ),
        (-30i32..=1, 0.0f64..1.0, prop::bool::weighted(0.15)),
    )
        .prop_filter_map("output empty", |(a, b, c, d, e, f, g)| build(a, b, c, d, e, f, g))
}

/// Tiny reductions (1x1 over 1..=8 channels, or 1x2 over 1..=2) to many output channels: the
/// constants table does not fit the scratch, so they are computed per panel.
pub fn wide_case() -> impl Strategy<Value = Case> {
    (
        prop_oneof![Just((1usize, 1usize)), Just((1, 2))],
        (1usize..=9, 1usize..=13, 1usize..=8, 40usize..=100),
        (prop_oneof![Just(1usize), 1usize..=2], 1usize..=2),
        (0usize..=2, 0usize..=1),
        (0u8..6, 0u8..6, 0u8..=9, any::<u64>()),
        (-128i32..=127, -128i32..=127, any::<bool>()),
        (-20i32..=1, 0.0f64..1.0),
    )
        .prop_filter_map(
            "output empty",
            |((kh, kw), (h, w, in_c, out_c), (sh, sw), (pt, pl), e, f, (exp, split))| {
                let in_c = if kw == 2 { in_c.min(2) } else { in_c };
                // pt == 2: no padding (with stride 1, the pointwise panel path).
                let pad = if pt == 2 {
                    (0, 0, 0, 0)
                } else {
                    (pt, 1 - pt, pl, 1 - pl)
                };
                build(
                    (kh, kw),
                    (h, w, in_c, out_c),
                    (sh, sw, 1, 1),
                    pad,
                    e,
                    f,
                    (exp, split, false),
                )
            },
        )
}

/// The network's biggest reduction (the PPM bottleneck, 3x3 over 1536 channels to 20) with
/// all-extreme codes, each with the scratch filled with `fill`.
pub fn wide_reduction_cases(fill: u8) -> impl Iterator<Item = Case> {
    let shape = Conv2dShape::new(3, 4, 1536, 20, 3, 3).with_padding(Padding::hw(1, 1));
    [(-128i8, 127i8, 127), (127, -127, -128), (127, 127, -128)]
        .into_iter()
        .map(move |(x, w, z_in)| {
            let k = 9 * 1536;
            Case {
                shape,
                input: vec![x; 12 * 1536],
                weights: (0..20 * k)
                    .map(|i| if (i + i / k) % 3 == 0 { w } else { -w / 2 })
                    .collect(),
                bias: vec![0; 20],
                multipliers: vec![Multiplier::from_real(3e-7).unwrap(); 20],
                z_in,
                z_out: 0,
                relu: false,
                split: 0.5,
                fill,
            }
        })
}

/// The OHWI weights of `c` in the packed layout.
pub fn packed(c: &Case) -> Vec<i8> {
    let layout = PackedLayout::of(&c.shape).unwrap();
    let mut p = vec![0i8; layout.len().unwrap()];
    pack_weights(&layout, &c.weights, &mut p).unwrap();
    p
}

pub fn range(c: &Case) -> OutputRange {
    if c.relu {
        OutputRange::relu(c.z_out)
    } else {
        OutputRange::FULL
    }
}

pub fn params<'a>(c: &'a Case, packed: &'a [i8]) -> PackedConv2dParams<'a> {
    PackedConv2dParams {
        weights: packed,
        bias: &c.bias,
        multipliers: &c.multipliers,
        input_zero_point: c.z_in,
        output_zero_point: c.z_out,
        range: range(c),
    }
}

/// The OHWI reference on the whole output.
pub fn reference_ohwi(c: &Case) -> Result<Vec<i8>, KernelError> {
    let mut out = vec![0i8; c.shape.output_len().unwrap()];
    let p = Conv2dParams {
        weights: &c.weights,
        bias: &c.bias,
        multipliers: &c.multipliers,
        input_zero_point: c.z_in,
        output_zero_point: c.z_out,
        range: range(c),
    };
    conv2d_s8(&c.shape, &p, &c.input, &mut out, &mut [])?;
    Ok(out)
}

/// The scratch bytes a path's conv2d part needs: none on the reference, [`conv2d_bytes`] (what the
/// plan reserves for every path) on the others.
pub fn scratch_need(k: Kernels, shape: &Conv2dShape) -> usize {
    if k.is_reference() {
        0
    } else {
        conv2d_bytes(shape)
    }
}

/// Runs path `k`'s conv2d part on two parts split at `c.split` (with the scratch it needs, filled
/// with `c.fill` and stale between the parts) and concatenates them; `None` if the weights fail
/// `check_packed_weights` (the accumulator bound).
pub fn run_path(c: &Case, packed: &[i8], k: Kernels) -> Option<Vec<i8>> {
    let (oh, ow) = c.shape.output_dims().unwrap();
    let pixels = oh * ow;
    let cut = ((pixels as f64) * c.split) as usize;
    let p = params(c, packed);
    match check_packed_weights(&c.shape, &p) {
        Ok(()) => {}
        Err(KernelError::AccumulatorOverflow { .. }) => return None,
        Err(e) => panic!("{e}"),
    }
    let mut out = vec![0x33i8; pixels * c.shape.out_c];
    let (a, b) = out.split_at_mut(cut * c.shape.out_c);
    let mut scratch = vec![c.fill; scratch_need(k, &c.shape)];
    let conv = k.table().conv2d;
    conv(&c.shape, &p, &c.input, 0..cut, a, &mut scratch).unwrap();
    conv(&c.shape, &p, &c.input, cut..pixels, b, &mut scratch).unwrap();
    Some(out)
}

/// Every path of `paths` on the parts of [`run_path`] gives the bytes of the OHWI reference's full
/// call (and accepts the packed weights where that call does). `false` (nothing compared) where
/// the OHWI reference refuses the case (the accumulator bound).
pub fn check_case(c: &Case, paths: &[Kernels]) -> bool {
    let want = match reference_ohwi(c) {
        Ok(v) => v,
        Err(KernelError::AccumulatorOverflow { .. }) => return false,
        Err(e) => panic!("{e}"),
    };
    let w = packed(c);
    for &k in paths {
        assert_eq!(run_path(c, &w, k).as_ref(), Some(&want), "{}", k.name());
    }
    true
}

/// Winograd cases: 3x3, stride 1, dilation 1 (the shape `F(2×2, 3×3)` computes), maps from 1x1
/// (smaller than a tile) to 14x15 (odd and even sides), padding 0..=2 on every side separately,
/// `in_c` from 1 (not a multiple of 4 or 16) to 140, every data, weight and multiplier kind of
/// [`case`] (extreme codes and zero points, weights at ±127, bias near the bound).
pub fn winograd_case() -> impl Strategy<Value = Case> {
    winograd_cases(Just((3, 3)), 2)
}

/// Stride-1 cases of the kernels `kernel` with padding `0..=max_pad` on every side (the ranges
/// of [`winograd_case`]).
fn winograd_cases(kernel: impl Strategy<Value = (usize, usize)>, max_pad: usize) -> impl Strategy<Value = Case> {
    (
        kernel,
        (
            1usize..=14,
            1usize..=15,
            prop_oneof![1usize..=37, 60usize..=140],
            1usize..=41,
        ),
        (0..=max_pad, 0..=max_pad, 0..=max_pad, 0..=max_pad),
        (0u8..6, 0u8..6, 0u8..=9, any::<u64>()),
        (
            prop_oneof![Just(-128), Just(127), -128i32..=127],
            prop_oneof![Just(-128), Just(127), -128i32..=127],
            any::<bool>(),
        ),
        (-30i32..=1, 0.0f64..1.0, prop::bool::weighted(0.15)),
    )
        .prop_filter_map("output empty", |(kernel, dims, pad, e, f, g)| {
            build(kernel, dims, (1, 1, 1, 1), pad, e, f, g)
        })
}

/// 1-D Winograd cases (`F(4, 5)`): 1×5 or 5×1, stride 1, dilation 1, maps from 1x1 (smaller
/// than a tile) to 14x15 (sides that are not a multiple of the 4-pixel tile), padding 0..=4 on
/// every side separately, `in_c` from 1 to 140, and every data, weight and multiplier kind of
/// [`case`] (extreme codes and zero points, weights at ±127, bias near the bound).
pub fn winograd_1d_case() -> impl Strategy<Value = Case> {
    winograd_cases(prop_oneof![Just((1, 5)), Just((5, 1))], 4)
}

/// A case of `shape` at the extremes of a Winograd bound: every code `x`, the weights `weights`
/// (all `out_c` filters), the input zero point `z_in`, bias `bias`, a multiplier of 2e-9 (the
/// large sums still give informative codes), split at 0.5, the scratch filled with 0xa5.
pub fn bound_case(shape: Conv2dShape, x: i8, weights: Vec<i8>, z_in: i32, bias: i32) -> Case {
    Case {
        shape,
        input: vec![x; shape.input_len().unwrap()],
        weights,
        bias: vec![bias; shape.out_c],
        multipliers: vec![Multiplier::from_real(2e-9).unwrap(); shape.out_c],
        z_in,
        z_out: 0,
        relu: false,
        split: 0.5,
        fill: 0xa5,
    }
}

/// A case of `shape` with random codes and weights in `[-127, 127]` (seed `seed`), bias 5,
/// multiplier 0.002, zero points 3 and −1, ReLU, split at 0.4: the bad-call tests' case.
pub fn random_case(shape: Conv2dShape, seed: u64) -> Case {
    let mut rng = Rng::new(seed);
    let k = shape.kernel_h * shape.kernel_w * shape.in_c;
    Case {
        shape,
        input: (0..shape.input_len().unwrap()).map(|_| rng.u32() as i8).collect(),
        weights: (0..k * shape.out_c)
            .map(|_| ((rng.u32() % 255) as i32 - 127) as i8)
            .collect(),
        bias: vec![5; shape.out_c],
        multipliers: vec![Multiplier::from_real(0.002).unwrap(); shape.out_c],
        z_in: 3,
        z_out: -1,
        relu: true,
        split: 0.4,
        fill: 0,
    }
}

/// The transformed weights and bias of `c` (its packed weights `packed`).
pub fn winograd_items(c: &Case, packed: &[i8]) -> (Vec<i16>, Vec<i32>) {
    let mut w = vec![0i16; WinogradLayout::of(&c.shape).len().unwrap()];
    transform_weights(&c.shape, packed, &mut w).unwrap();
    let mut b = vec![0i32; c.shape.out_c];
    transform_bias(&c.shape, packed, &c.bias, c.z_in, &mut b).unwrap();
    (w, b)
}

/// Runs `check(want, params)` on Winograd case `c`: `want` the OHWI reference's full call,
/// `params` the case's checked Winograd parameters; `false` (nothing run) where the reference
/// refuses the case (the accumulator bound).
fn with_winograd(c: &Case, check: impl FnOnce(&[i8], &WinogradConv2dParams<'_>)) -> bool {
    let want = match reference_ohwi(c) {
        Ok(v) => v,
        Err(KernelError::AccumulatorOverflow { .. }) => return false,
        Err(e) => panic!("{e}"),
    };
    let packed = packed(c);
    let (tw, tb) = winograd_items(c, &packed);
    let p = WinogradConv2dParams {
        direct: params(c, &packed),
        weights: &tw,
        bias: &tb,
    };
    check_winograd_weights(&c.shape, &p).unwrap();
    check(&want, &p);
    true
}

/// The scratch of path `k` for a Winograd call on `shape`, filled with `fill`.
fn winograd_scratch(k: Kernels, shape: &Conv2dShape, fill: u8) -> Vec<u8> {
    vec![
        fill;
        if k.is_reference() {
            0
        } else {
            conv2d_winograd_bytes(shape)
        }
    ]
}

/// Every path of `paths` on Winograd case `c` (parts split at `c.split`, the scratch of
/// `conv2d_winograd_bytes` filled with `c.fill` and stale between the parts), and the scalar
/// Winograd algorithm, give the bytes of the OHWI reference's full call; `false` where the
/// reference refuses the case (the accumulator bound).
pub fn check_winograd_case(c: &Case, paths: &[Kernels]) -> bool {
    with_winograd(c, |want, p| {
        let (oh, ow) = c.shape.output_dims().unwrap();
        let pixels = oh * ow;
        let mut scalar = vec![0x33i8; want.len()];
        conv2d_s8_winograd_scalar(&c.shape, p, &c.input, 0..pixels, &mut scalar).unwrap();
        assert_eq!(scalar, want, "the scalar Winograd algorithm");
        let cut = ((pixels as f64) * c.split) as usize;
        for &k in paths {
            let mut out = vec![0x33i8; want.len()];
            let (a, b) = out.split_at_mut(cut * c.shape.out_c);
            let mut scratch = winograd_scratch(k, &c.shape, c.fill);
            let conv = k.table().conv2d_winograd;
            conv(&c.shape, p, &c.input, 0..cut, a, &mut scratch).unwrap();
            conv(&c.shape, p, &c.input, cut..pixels, b, &mut scratch).unwrap();
            assert_eq!(out, want, "{}", k.name());
        }
    })
}

/// Every path of `paths` on Winograd case `c` split into the parts of `cuts` (any number, empty
/// ones kept: parts that start and end inside a tile or a tile row, parts smaller than a tile),
/// one scratch per path filled with `c.fill` and stale between the parts, gives the bytes of the
/// OHWI reference's full call; `false` where the reference refuses the case.
pub fn check_winograd_parts(c: &Case, cuts: &[usize], paths: &[Kernels]) -> bool {
    with_winograd(c, |want, p| {
        let (oh, ow) = c.shape.output_dims().unwrap();
        for &k in paths {
            let mut scratch = winograd_scratch(k, &c.shape, c.fill);
            let conv = k.table().conv2d_winograd;
            check_parts(k.name(), oh * ow, c.shape.out_c, cuts, want, |part, out| {
                conv(&c.shape, p, &c.input, part, out, &mut scratch)
            });
        }
    })
}
