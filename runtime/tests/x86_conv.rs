//! The AVX2 convolution against the reference, byte for byte: random shapes (1x1 to 7x7, 1x5,
//! 5x1, strides, dilations, padding on every side, 1x1 maps, channel counts that are not multiples
//! of 8 or 16), zero points at the ends, extreme codes and weights, multipliers over the whole
//! valid range, and output parts split at arbitrary pixels. Also: the packed reference equals the
//! OHWI reference, and the packed weight checks reject what the OHWI kernel rejects.
#![cfg(target_arch = "x86_64")]

use ctadepth_runtime::kernels::packed::{conv_scratch_bytes, pack_weights, PackedLayout};
use ctadepth_runtime::kernels::reference::{
    check_packed_weights, conv2d_s8, conv2d_s8_packed_rows, Conv2dParams, PackedConv2dParams,
};
use ctadepth_runtime::kernels::x86::Avx2;
use ctadepth_runtime::kernels::{Conv2dShape, KernelError, OutputRange, Padding};
use ctadepth_runtime::quant::Multiplier;
use proptest::prelude::*;

#[cfg(target_arch = "x86_64")]
use ctadepth_runtime::kernels::x86::conv::conv2d_s8_packed_rows_avx2;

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
}

fn code(kind: u8, r: u32) -> i8 {
    match kind {
        0 => -128,
        1 => 127,
        _ => (r % 256) as u8 as i8,
    }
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
        .prop_filter_map(
            "output empty",
            |(
                (kh, kw),
                (in_h, in_w, in_c, out_c),
                (sh, sw, dh, dw),
                (pt, pb, pl, pr),
                (xk, wk, seed),
                (z_in, z_out, relu),
                (exp, split),
            )| {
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
                let mut s = seed | 1;
                let mut next = move || {
                    s ^= s << 13;
                    s ^= s >> 7;
                    s ^= s << 17;
                    (s >> 11) as u32
                };
                let input: Vec<i8> = (0..in_h * in_w * in_c)
                    .map(|_| {
                        let r = next();
                        code(if xk < 2 { xk } else { (r % 7) as u8 }, r >> 3)
                    })
                    .collect();
                let k = kh * kw * in_c;
                let weights: Vec<i8> = (0..out_c * k)
                    .map(|_| {
                        let r = next();
                        match if wk < 2 { wk } else { (r % 9) as u8 } {
                            0 => -127,
                            1 => 127,
                            _ => (((r >> 4) % 255) as i32 - 127) as i8,
                        }
                    })
                    .map(|w| if w == i8::MIN { -127 } else { w })
                    .collect();
                let bias: Vec<i32> = (0..out_c).map(|_| (next() % 200_001) as i32 - 100_000).collect();
                // Multipliers between 2^(exp-1) and 2^exp (exp ≤ 1), some per-channel spread.
                let multipliers: Vec<Multiplier> = (0..out_c)
                    .map(|_| {
                        let f = 0.5 + (next() % 1000) as f64 / 2000.0;
                        let e = exp - (next() % 3) as i32;
                        Multiplier::from_real(f * 2f64.powi(e)).unwrap()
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
                })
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

fn reference_ohwi(c: &Case) -> Result<Vec<i8>, KernelError> {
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

/// A conv kernel on one part: params, pixel range, output part, scratch.
type PartKernel<'k> =
    &'k dyn Fn(&PackedConv2dParams<'_>, std::ops::Range<usize>, &mut [i8], &mut [u8]) -> Result<(), KernelError>;

/// Runs `kernel` on two parts split at `c.split` and concatenates them.
fn run_split(c: &Case, packed: &[i8], scratch_len: usize, kernel: PartKernel<'_>) -> Vec<i8> {
    let (oh, ow) = c.shape.output_dims().unwrap();
    let pixels = oh * ow;
    let cut = ((pixels as f64) * c.split) as usize;
    let p = PackedConv2dParams {
        weights: packed,
        bias: &c.bias,
        multipliers: &c.multipliers,
        input_zero_point: c.z_in,
        output_zero_point: c.z_out,
        range: range(c),
    };
    check_packed_weights(&c.shape, &p).unwrap();
    let mut out = vec![0i8; pixels * c.shape.out_c];
    let (a, b) = out.split_at_mut(cut * c.shape.out_c);
    let mut scratch = vec![0x5au8; scratch_len];
    kernel(&p, 0..cut, a, &mut scratch).unwrap();
    kernel(&p, cut..pixels, b, &mut scratch).unwrap();
    out
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

    #[test]
    fn packed_reference_equals_ohwi_reference(c in case()) {
        let want = match reference_ohwi(&c) {
            Ok(v) => v,
            Err(KernelError::AccumulatorOverflow { .. }) => return Ok(()),
            Err(e) => panic!("{e}"),
        };
        let w = packed(&c);
        let got = run_split(&c, &w, 0, &|p, r, o, s| conv2d_s8_packed_rows(&c.shape, p, &c.input, r, o, s));
        prop_assert_eq!(got, want);
    }

    #[test]
    fn avx2_equals_reference(c in case()) {
        let Some(cpu) = Avx2::detect() else {
            eprintln!("skipped: this CPU has no AVX2");
            return Ok(());
        };
        let want = match reference_ohwi(&c) {
            Ok(v) => v,
            Err(KernelError::AccumulatorOverflow { .. }) => return Ok(()),
            Err(e) => panic!("{e}"),
        };
        let w = packed(&c);
        let got = run_split(&c, &w, conv_scratch_bytes(&c.shape), &|p, r, o, s| {
            conv2d_s8_packed_rows_avx2(cpu, &c.shape, p, &c.input, r, o, s)
        });
        prop_assert_eq!(got, want);
    }
}

/// The network's biggest reduction (the PPM bottleneck, 3x3 over 1536 channels) with all-extreme
/// codes: the accumulator bound holds and AVX2 still equals the reference.
#[test]
fn avx2_wide_reduction_extremes() {
    let Some(cpu) = Avx2::detect() else {
        eprintln!("skipped: this CPU has no AVX2");
        return;
    };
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
        };
        let want = reference_ohwi(&c).unwrap();
        let p = packed(&c);
        let got = run_split(&c, &p, conv_scratch_bytes(&shape), &|pp, r, o, s| {
            conv2d_s8_packed_rows_avx2(cpu, &shape, pp, &c.input, r, o, s)
        });
        assert_eq!(got, want);
    }
}

/// Weights of −128 and sums that could overflow are refused by the packed check as by the OHWI
/// kernel, and a part outside the output is a typed error.
#[test]
fn packed_checks_refuse_bad_calls() {
    let shape = Conv2dShape::new(2, 2, 3, 2, 1, 1);
    let mut weights = vec![1i8; 6];
    weights[4] = i8::MIN;
    let layout = PackedLayout::of(&shape).unwrap();
    let mut p = vec![0i8; layout.len().unwrap()];
    pack_weights(&layout, &weights, &mut p).unwrap();
    let p = p;
    let m = [Multiplier::from_real(0.5).unwrap(); 2];
    let params = PackedConv2dParams {
        weights: &p,
        bias: &[0, 0],
        multipliers: &m,
        input_zero_point: 0,
        output_zero_point: 0,
        range: OutputRange::FULL,
    };
    assert_eq!(
        check_packed_weights(&shape, &params),
        Err(KernelError::WeightOutOfRange { index: 4 })
    );
    let ones = vec![1i8; p.len()];
    let big = PackedConv2dParams {
        weights: &ones,
        bias: &[i32::MAX - 10, 0],
        ..params
    };
    assert_eq!(
        check_packed_weights(&shape, &big),
        Err(KernelError::AccumulatorOverflow { channel: 0 })
    );
    let mut out = vec![0i8; 2 * 5];
    assert!(matches!(
        conv2d_s8_packed_rows(&shape, &params, &[0; 12], 0..5, &mut out, &mut []),
        Err(KernelError::PartRange { .. })
    ));
    if let Some(cpu) = Avx2::detect() {
        let mut scratch = vec![0u8; conv_scratch_bytes(&shape)];
        assert!(matches!(
            conv2d_s8_packed_rows_avx2(cpu, &shape, &params, &[0; 12], 0..5, &mut out, &mut scratch),
            Err(KernelError::PartRange { .. })
        ));
        let mut small = vec![0u8; 3];
        let mut out4 = vec![0i8; 8];
        assert!(matches!(
            conv2d_s8_packed_rows_avx2(cpu, &shape, &params, &[0; 12], 0..4, &mut out4, &mut small),
            Err(KernelError::ScratchTooSmall { .. })
        ));
    }
}
