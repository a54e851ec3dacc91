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

mod support;

use ctadepth_runtime::kernels::aarch64::conv::conv2d_s8_packed_rows_neon;
use ctadepth_runtime::kernels::aarch64::conv_dotprod::conv2d_s8_packed_rows_dotprod;
use ctadepth_runtime::kernels::aarch64::{Dotprod, Neon};
use ctadepth_runtime::kernels::packed::{pack_weights, PackedLayout};
use ctadepth_runtime::kernels::reference::{conv2d_s8_packed_rows, PackedConv2dParams};
use ctadepth_runtime::kernels::scratch::conv2d_bytes;
use ctadepth_runtime::kernels::{Conv2dShape, KernelError, OutputRange, Padding};
use ctadepth_runtime::quant::Multiplier;
use proptest::prelude::*;
use support::conv_cases::{case, packed, reference, rng, run_split, wide_case, wide_reduction_cases, Case};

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
    let need = conv2d_bytes(&c.shape);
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
    for c in wide_reduction_cases(0x80) {
        check_case(&c).unwrap();
    }
}

/// Every bad call gets the reference's error (the reference needs no scratch, so the kernels
/// get the scratch they need); a scratch below `conv2d_bytes` is `ScratchTooSmall`; and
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
    let need = conv2d_bytes(&shape);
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
        let mut scratch = vec![0u8; conv2d_bytes(&sh)];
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
        let need = conv2d_bytes(&shape);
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
