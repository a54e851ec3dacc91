//! The Arm64 convolutions (NEON `conv2d_s8_packed_rows_neon` and dot-product
//! `conv2d_s8_packed_rows_dotprod`) against the reference, byte for byte: random shapes (1x1 to
//! 7x7, 1x5, 5x1, strides, dilations, padding on every side, 1x1 maps, channel counts that are
//! not multiples of 4 or 16, tiny and large `in_c`), zero points at the ends, extreme codes
//! (−128/127) and weights (±127), multipliers over the whole valid range (the fast and the
//! 64-bit epilogue, zero multipliers, saturating ones), output parts split at arbitrary pixels,
//! many output channels on a tiny reduction (the scratch without the constants table), and bad
//! calls giving the reference's errors. The dot-product tests skip (and say so) on a CPU
//! without the dot product.
#![cfg(target_arch = "aarch64")]

use ctadepth_runtime::kernels::aarch64::conv::conv2d_s8_packed_rows_neon;
use ctadepth_runtime::kernels::aarch64::conv_dotprod::conv2d_s8_packed_rows_dotprod;
use ctadepth_runtime::kernels::aarch64::{Dotprod, Neon};
use ctadepth_runtime::kernels::packed::{conv_scratch_bytes, pack_weights, PackedLayout};
use ctadepth_runtime::kernels::reference::{check_packed_weights, conv2d_s8_packed_rows, PackedConv2dParams};
use ctadepth_runtime::kernels::{Conv2dShape, KernelError, OutputRange, Padding};
use ctadepth_runtime::quant::Multiplier;
use proptest::prelude::*;

/// One random convolution problem.
#[derive(Debug, Clone)]
struct Case {
    shape: Conv2dShape,
    input: Vec<i8>,
    weights: Vec<i8>,
    bias: Vec<i32>,
    multipliers: Vec<Multiplier>,
    z_in: i32,
    z_out: i32,
    relu: bool,
    split: f64,
    fill: u8,
}

fn code(kind: u8, r: u32) -> i8 {
    match kind {
        0 => -128,
        1 => 127,
        _ => (r % 256) as u8 as i8,
    }
}

/// A small xorshift generator (the data of a case from one seed).
fn rng(seed: u64) -> impl FnMut() -> u32 {
    let mut s = seed | 1;
    move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as u32
    }
}

/// The exact accumulators `bias[c] + Σ w · (x − z_in)` of every output pixel (the definition,
/// for choosing multipliers that keep the outputs inside the clamp); `max[c] = max |acc|`.
fn max_acc(shape: &Conv2dShape, input: &[i8], weights: &[i8], bias: &[i32], z_in: i32) -> Vec<i64> {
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
fn multiplier(kind: u8, exp: i32, max_acc: i64, next: &mut impl FnMut() -> u32) -> Multiplier {
    let f = 0.5 + (next() % 1000) as f64 / 2000.0;
    match kind {
        5 => Multiplier {
            mantissa: (1 << 30) + (next() % (1 << 30)) as i32,
            shift: (next() % 62) as i32 - 31,
        },
        6 => Multiplier { mantissa: 0, shift: 0 },
        4 => Multiplier::from_real(f * 2f64.powi(exp - (next() % 3) as i32)).unwrap(),
        _ => {
            let target = 2f64.powi(5 + (next() % 5) as i32);
            let m = (f * target / max_acc.max(1) as f64).min(2f64.powi(29));
            Multiplier::from_real(m).unwrap()
        }
    }
}

#[allow(clippy::type_complexity)]
fn build(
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
    let mut next = rng(seed);
    // One case in four has small data (codes near z_in, weights in [-3, 3], small bias): small
    // accumulators, so multipliers reach 1/2 and above with informative outputs.
    let small = (seed >> 40) % 4 == 0;
    let input: Vec<i8> = (0..in_h * in_w * in_c)
        .map(|_| {
            let r = next();
            if small {
                return (z_in + (r % 9) as i32 - 4).clamp(-128, 127) as i8;
            }
            code(if xk < 2 { xk } else { (r % 7) as u8 }, r >> 3)
        })
        .collect();
    let k = kh * kw * in_c;
    let weights: Vec<i8> = (0..out_c * k)
        .map(|_| {
            let r = next();
            if small {
                return ((r % 7) as i32 - 3) as i8;
            }
            match if wk < 2 { wk } else { (r % 9) as u8 } {
                0 => -127,
                1 => 127,
                _ => (((r >> 4) % 255) as i32 - 127) as i8,
            }
        })
        .collect();
    let bias: Vec<i32> = (0..out_c)
        .map(|_| {
            if small {
                (next() % 101) as i32 - 50
            } else if big_bias {
                (next() as i32) >> 1 // up to ±2^30: near the accumulator bound
            } else {
                (next() % 200_001) as i32 - 100_000
            }
        })
        .collect();
    let max = max_acc(&shape, &input, &weights, &bias, z_in);
    let multipliers: Vec<Multiplier> = max
        .iter()
        .map(|&a| {
            let kind = if mk < 7 { mk } else { (next() % 7) as u8 };
            multiplier(kind, exp, a, &mut next)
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

fn case() -> impl Strategy<Value = Case> {
    let kernels = prop_oneof![
        Just((1usize, 1usize)),
        Just((3, 3)),
        Just((7, 7)),
        Just((1, 5)),
        Just((5, 1)),
        Just((2, 3)),
    ];
    (
        kernels,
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
fn wide_case() -> impl Strategy<Value = Case> {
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

fn packed(c: &Case) -> Vec<i8> {
    let layout = PackedLayout::of(&c.shape).unwrap();
    let mut p = vec![0i8; layout.len().unwrap()];
    pack_weights(&layout, &c.weights, &mut p).unwrap();
    p
}

fn range(c: &Case) -> OutputRange {
    if c.relu {
        OutputRange::relu(c.z_out)
    } else {
        OutputRange::FULL
    }
}

fn params<'a>(c: &'a Case, packed: &'a [i8]) -> PackedConv2dParams<'a> {
    PackedConv2dParams {
        weights: packed,
        bias: &c.bias,
        multipliers: &c.multipliers,
        input_zero_point: c.z_in,
        output_zero_point: c.z_out,
        range: range(c),
    }
}

/// A conv kernel on one part: params, pixel range, output part, scratch.
type PartKernel<'k> =
    &'k dyn Fn(&PackedConv2dParams<'_>, std::ops::Range<usize>, &mut [i8], &mut [u8]) -> Result<(), KernelError>;

/// Runs `kernel` on two parts split at `c.split` (with stale scratch between them) and
/// concatenates them; `None` if the weights fail `check_packed_weights` (the accumulator bound).
fn run_split(c: &Case, packed: &[i8], scratch_len: usize, kernel: PartKernel<'_>) -> Option<Vec<i8>> {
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
    let mut scratch = vec![c.fill; scratch_len];
    kernel(&p, 0..cut, a, &mut scratch).unwrap();
    kernel(&p, cut..pixels, b, &mut scratch).unwrap();
    Some(out)
}

fn reference(c: &Case, w: &[i8]) -> Option<Vec<i8>> {
    run_split(c, w, 0, &|p, r, o, s| {
        conv2d_s8_packed_rows(&c.shape, p, &c.input, r, o, s)
    })
}

fn neon() -> Neon {
    Neon::detect().expect("every Arm64 CPU has NEON")
}

fn dotprod() -> Option<Dotprod> {
    let d = Dotprod::detect();
    if d.is_none() {
        eprintln!("skipped: this CPU has no dot product (FEAT_DotProd)");
    }
    d
}

/// [`dotprod`], saying that it skips only once per test binary.
fn dotprod_once() -> Option<Dotprod> {
    static NOTE: std::sync::Once = std::sync::Once::new();
    let d = Dotprod::detect();
    if d.is_none() {
        NOTE.call_once(|| eprintln!("skipped (dot-product kernel): this CPU has no dot product (FEAT_DotProd)"));
    }
    d
}

/// Both Arm64 kernels equal the reference on `c` (the dot-product one where the CPU has it).
fn check_case(c: &Case) -> Result<(), TestCaseError> {
    let w = packed(c);
    let Some(want) = reference(c, &w) else {
        return Ok(());
    };
    let need = conv_scratch_bytes(&c.shape);
    let cpu = neon();
    let got = run_split(c, &w, need, &|p, r, o, s| {
        conv2d_s8_packed_rows_neon(cpu, &c.shape, p, &c.input, r, o, s)
    });
    prop_assert_eq!(got.as_ref(), Some(&want), "neon");
    if let Some(cpu) = dotprod_once() {
        let got = run_split(c, &w, need, &|p, r, o, s| {
            conv2d_s8_packed_rows_dotprod(cpu, &c.shape, p, &c.input, r, o, s)
        });
        prop_assert_eq!(got.as_ref(), Some(&want), "dotprod");
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn arm64_conv_equals_reference(c in case()) {
        check_case(&c)?;
    }

    #[test]
    fn arm64_conv_many_channels_tiny_reduction(c in wide_case()) {
        check_case(&c)?;
    }
}

/// The dot-product kernel is only reachable with a token; without the CPU feature the tests of
/// it say that they skip instead of crashing.
#[test]
fn dotprod_detection_or_skip() {
    match dotprod() {
        None => assert!(Neon::detect().is_some()),
        Some(d) => {
            let _ = d.neon();
            eprintln!("this CPU has the dot product: the dot-product conv kernel is tested");
        }
    }
}

/// The network's biggest reduction (the PPM bottleneck, 3x3 over 1536 channels) with all-extreme
/// codes: the accumulator bound holds and both kernels still equal the reference.
#[test]
fn arm64_wide_reduction_extremes() {
    let shape = Conv2dShape::new(3, 4, 1536, 20, 3, 3).with_padding(Padding::hw(1, 1));
    for (x, w, z_in) in [(-128i8, 127i8, 127), (127, -127, -128), (127, 127, -128)] {
        let k = 9 * 1536;
        let c = Case {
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
            fill: 0x80,
        };
        check_case(&c).unwrap();
    }
}

/// Every bad call gets the reference's error (the reference needs no scratch, so the kernels
/// get the scratch they need); a scratch below `conv_scratch_bytes` is `ScratchTooSmall`; and
/// nothing is written before the checks.
#[test]
fn arm64_conv_refuses_bad_calls() {
    let shape = Conv2dShape::new(3, 3, 5, 18, 3, 3).with_padding(Padding::hw(1, 1));
    let layout = PackedLayout::of(&shape).unwrap();
    let ohwi = vec![3i8; 18 * 45];
    let mut w = vec![0i8; layout.len().unwrap()];
    pack_weights(&layout, &ohwi, &mut w).unwrap();
    let bias = vec![7i32; 18];
    let m = vec![Multiplier::from_real(0.01).unwrap(); 18];
    let good = PackedConv2dParams {
        weights: &w,
        bias: &bias,
        multipliers: &m,
        input_zero_point: 3,
        output_zero_point: -2,
        range: OutputRange::FULL,
    };
    let input = vec![1i8; 45];
    let short_w = &w[1..];
    let short_b = &bias[1..];
    let short_m = &m[1..];
    let mut bad_m = m.clone();
    bad_m[5] = Multiplier { mantissa: 5, shift: 0 };
    let bad_params = [
        PackedConv2dParams {
            weights: short_w,
            ..good
        },
        PackedConv2dParams { bias: short_b, ..good },
        PackedConv2dParams {
            multipliers: short_m,
            ..good
        },
        PackedConv2dParams {
            multipliers: &bad_m,
            ..good
        },
        PackedConv2dParams {
            input_zero_point: 128,
            ..good
        },
        PackedConv2dParams {
            output_zero_point: -129,
            ..good
        },
        PackedConv2dParams {
            range: OutputRange { lo: 5, hi: 4 },
            ..good
        },
        PackedConv2dParams {
            range: OutputRange { lo: -129, hi: 4 },
            ..good
        },
    ];
    let need = conv_scratch_bytes(&shape);
    let cpu = neon();
    let dp = dotprod();
    type Call<'a> = (
        &'a PackedConv2dParams<'a>,
        &'a [i8],
        std::ops::Range<usize>,
        usize,
        Conv2dShape,
    );
    let mut calls: Vec<Call<'_>> = bad_params
        .iter()
        .map(|p| (p, &input[..], 0..9, 9 * 18, shape))
        .collect();
    calls.push((&good, &input[1..], 0..9, 9 * 18, shape)); // short input
    calls.push((&good, &input[..], 0..9, 9 * 18 - 1, shape)); // short output
    calls.push((&good, &input[..], 3..10, 7 * 18, shape)); // part past the end
    calls.push((&good, &input[..], 5..4, 0, shape)); // reversed part
    calls.push((&good, &input[..], 0..9, 9 * 18, Conv2dShape { in_c: 0, ..shape }));
    calls.push((&good, &input[..], 0..9, 9 * 18, Conv2dShape { stride_w: 0, ..shape }));
    calls.push((&good, &input[..], 0..9, 9 * 18, Conv2dShape { kernel_h: 9, ..shape }));
    for (p, x, r, out_len, sh) in calls {
        let mut out = vec![0x11i8; out_len];
        let want = conv2d_s8_packed_rows(&sh, p, x, r.clone(), &mut out, &mut []).unwrap_err();
        let mut scratch = vec![0u8; conv_scratch_bytes(&sh)];
        let got = conv2d_s8_packed_rows_neon(cpu, &sh, p, x, r.clone(), &mut out, &mut scratch);
        assert_eq!(got, Err(want), "neon {sh:?} {r:?}");
        if let Some(d) = dp {
            let got = conv2d_s8_packed_rows_dotprod(d, &sh, p, x, r.clone(), &mut out, &mut scratch);
            assert_eq!(got, Err(want), "dotprod {sh:?} {r:?}");
        }
        assert!(out.iter().all(|&b| b == 0x11), "written before the checks");
    }
    // Scratch one byte short.
    let mut out = vec![0x11i8; 4 * 18];
    let mut small = vec![0u8; need - 1];
    let want = Err(KernelError::ScratchTooSmall {
        required: need,
        actual: need - 1,
    });
    assert_eq!(
        conv2d_s8_packed_rows_neon(cpu, &shape, &good, &input, 2..6, &mut out, &mut small),
        want
    );
    if let Some(d) = dp {
        assert_eq!(
            conv2d_s8_packed_rows_dotprod(d, &shape, &good, &input, 2..6, &mut out, &mut small),
            want
        );
    }
    assert!(out.iter().all(|&b| b == 0x11));
    // An empty part and a longer scratch are fine, and the good call equals the reference.
    let mut want = vec![0i8; 4 * 18];
    conv2d_s8_packed_rows(&shape, &good, &input, 2..6, &mut want, &mut []).unwrap();
    let mut big = vec![0x7fu8; need + 100];
    conv2d_s8_packed_rows_neon(cpu, &shape, &good, &input, 4..4, &mut [], &mut big).unwrap();
    conv2d_s8_packed_rows_neon(cpu, &shape, &good, &input, 2..6, &mut out, &mut big).unwrap();
    assert_eq!(out, want);
    if let Some(d) = dp {
        out.fill(0);
        conv2d_s8_packed_rows_dotprod(d, &shape, &good, &input, 4..4, &mut [], &mut big).unwrap();
        conv2d_s8_packed_rows_dotprod(d, &shape, &good, &input, 2..6, &mut out, &mut big).unwrap();
        assert_eq!(out, want);
    }
}

/// Nonzero bytes in the layout padding (taps past `K`, channels past `out_c`) change nothing:
/// the reference never reads them, and neither do the kernels' results.
#[test]
fn arm64_conv_ignores_layout_padding() {
    for (shape, seed) in [
        (Conv2dShape::new(4, 5, 3, 5, 3, 3).with_padding(Padding::hw(1, 1)), 3u64),
        (Conv2dShape::new(3, 3, 7, 21, 1, 1), 5),
        (Conv2dShape::new(5, 4, 2, 17, 1, 5).with_padding(Padding::hw(0, 2)), 9),
    ] {
        let mut next = rng(seed);
        let layout = PackedLayout::of(&shape).unwrap();
        let k = layout.k;
        let ohwi: Vec<i8> = (0..shape.out_c * k)
            .map(|_| ((next() % 255) as i32 - 127) as i8)
            .collect();
        let mut w = vec![0i8; layout.len().unwrap()];
        pack_weights(&layout, &ohwi, &mut w).unwrap();
        // Garbage (but never −128) into every padding byte.
        let mut real = vec![false; w.len()];
        for c in 0..shape.out_c {
            for kk in 0..k {
                real[layout.index(c, kk)] = true;
            }
        }
        for (b, r) in w.iter_mut().zip(&real) {
            if !r {
                *b = ((next() % 255) as i32 - 127) as i8;
            }
        }
        let input: Vec<i8> = (0..shape.input_len().unwrap()).map(|_| next() as i8).collect();
        let c = Case {
            shape,
            input,
            weights: ohwi,
            bias: (0..shape.out_c).map(|_| (next() % 2001) as i32 - 1000).collect(),
            multipliers: vec![Multiplier::from_real(0.003).unwrap(); shape.out_c],
            z_in: -7,
            z_out: 4,
            relu: false,
            split: 0.3,
            fill: 0,
        };
        let want = reference(&c, &w).unwrap();
        let need = conv_scratch_bytes(&shape);
        let cpu = neon();
        let got = run_split(&c, &w, need, &|p, r, o, s| {
            conv2d_s8_packed_rows_neon(cpu, &c.shape, p, &c.input, r, o, s)
        });
        assert_eq!(got.as_ref(), Some(&want));
        if let Some(d) = dotprod_once() {
            let got = run_split(&c, &w, need, &|p, r, o, s| {
                conv2d_s8_packed_rows_dotprod(d, &c.shape, p, &c.input, r, o, s)
            });
            assert_eq!(got.as_ref(), Some(&want));
        }
    }
}
