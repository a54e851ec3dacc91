//! The AVX2 convolution against the reference, byte for byte: random shapes (1x1 to 7x7, 1x5,
//! 5x1, strides, dilations, padding on every side, 1x1 maps, channel counts that are not multiples
//! of 8 or 16), zero points at the ends, extreme codes and weights, multipliers over the whole
//! valid range, and output parts split at arbitrary pixels. Also: the packed reference equals the
//! OHWI reference, and the packed weight checks reject what the OHWI kernel rejects.
#![cfg(target_arch = "x86_64")]

mod support;

use ctadepth_runtime::kernels::packed::{pack_weights, PackedLayout};
use ctadepth_runtime::kernels::reference::{check_packed_weights, conv2d_s8_packed_rows, PackedConv2dParams};
use ctadepth_runtime::kernels::scratch::conv2d_bytes;
use ctadepth_runtime::kernels::x86::conv::conv2d_s8_packed_rows_avx2;
use ctadepth_runtime::kernels::x86::Avx2;
use ctadepth_runtime::kernels::{Conv2dShape, KernelError, OutputRange};
use ctadepth_runtime::quant::Multiplier;
use proptest::prelude::*;
use support::conv_cases::{packed, plain_case, reference, reference_ohwi, run_split, wide_reduction_cases};

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

    #[test]
    fn packed_reference_equals_ohwi_reference(c in plain_case()) {
        let want = match reference_ohwi(&c) {
            Ok(v) => v,
            Err(KernelError::AccumulatorOverflow { .. }) => return Ok(()),
            Err(e) => panic!("{e}"),
        };
        let w = packed(&c);
        prop_assert_eq!(reference(&c, &w), Some(want));
    }

    #[test]
    fn avx2_equals_reference(c in plain_case()) {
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
        let got = run_split(&c, &w, conv2d_bytes(&c.shape), &|p, r, o, s| {
            conv2d_s8_packed_rows_avx2(cpu, &c.shape, p, &c.input, r, o, s)
        });
        prop_assert_eq!(got, Some(want));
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
    for c in wide_reduction_cases(0x5a) {
        let want = reference_ohwi(&c).unwrap();
        let p = packed(&c);
        let got = run_split(&c, &p, conv2d_bytes(&c.shape), &|pp, r, o, s| {
            conv2d_s8_packed_rows_avx2(cpu, &c.shape, pp, &c.input, r, o, s)
        });
        assert_eq!(got, Some(want));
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
        let mut scratch = vec![0u8; conv2d_bytes(&shape)];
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
