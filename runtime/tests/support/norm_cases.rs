//! The cases of `tests/paths/norm.rs` (the `layer_norm_s8` part kernel): the case struct, its
//! generators and strategy, and the checks of every path's parts against the reference's full
//! call, byte for byte, and of the errors of bad calls.

use core::ops::Range;

use ctadepth_runtime::kernels::path::Kernels;
use ctadepth_runtime::kernels::reference::norm::{
    inverse_std, layer_norm_s8, mul_multipliers, LayerNormShape, NormChannel, NormParams, GAMMA_MAX_SHIFT,
};
use ctadepth_runtime::kernels::{Buffer, Dim, KernelError, Operand, OutputRange};
use ctadepth_runtime::quant::Multiplier;
use proptest::prelude::*;

use super::paths::{buffer_len, check_paths, part_range, refuses};
use super::rng::{channels, codes_strategy, cuts, out_range, zero_point, Codes, Rng};

// ---------------------------------------------------------------------------------------------
// LayerNorm

#[derive(Debug)]
pub struct LnCase {
    pub shape: LayerNormShape,
    pub z_in: i32,
    pub z_out: i32,
    pub eps: u64,
    pub range: OutputRange,
    pub channels: Vec<NormChannel>,
    pub input: Vec<i8>,
    pub cuts: Vec<usize>,
}

/// Per-channel constants: from float LayerNorm weights (realistic), or any valid multiplier
/// (`shift ≤ 10`, zero mantissas, signs, any β).
pub fn ln_channels(rng: &mut Rng, c: usize, realistic: bool) -> Vec<NormChannel> {
    (0..c)
        .map(|i| {
            if realistic {
                let s_out = 2f64.powf(rng.real(-6.0, -1.0));
                let g = rng.real(-2.0, 2.0);
                let b = rng.real(-1.0, 1.0);
                NormChannel::from_float(g, b, s_out, i).unwrap()
            } else {
                let gamma = match rng.int(0, 9) {
                    0 => Multiplier { mantissa: 0, shift: 0 },
                    1 => Multiplier {
                        mantissa: i32::MAX,
                        shift: GAMMA_MAX_SHIFT,
                    },
                    2 => Multiplier {
                        mantissa: 1 << 30,
                        shift: -31,
                    },
                    _ => Multiplier {
                        mantissa: rng.int(1 << 30, i32::MAX as i64) as i32,
                        shift: rng.int(-31, GAMMA_MAX_SHIFT as i64) as i32,
                    },
                };
                let beta = match rng.int(0, 5) {
                    0 => i32::MIN,
                    1 => i32::MAX,
                    2 => rng.int(-(1 << 19), 1 << 19) as i32,
                    _ => rng.next() as i32,
                };
                NormChannel {
                    gamma,
                    gamma_negative: rng.next() & 1 == 1,
                    beta,
                }
            }
        })
        .collect()
}

pub fn ln_case(max_tokens: usize) -> impl Strategy<Value = LnCase> {
    (
        (1..=max_tokens, channels()),
        (zero_point(), zero_point(), out_range()),
        (
            codes_strategy(&[Codes::Few, Codes::Near]),
            any::<u64>(),
            any::<bool>(),
            0u8..4,
        ),
        cuts(),
    )
        .prop_map(
            |((tokens, c), (z_in, z_out, range), (how, seed, realistic, eps_kind), cuts)| {
                let mut rng = Rng::new(seed);
                let eps = match eps_kind {
                    0 => 0,
                    1 => u64::MAX,
                    2 => rng.next() >> rng.int(0, 63),
                    _ => rng.int(0, 1 << 40) as u64,
                };
                LnCase {
                    shape: LayerNormShape { tokens, channels: c },
                    z_in,
                    z_out,
                    eps,
                    range,
                    channels: ln_channels(&mut rng, c, realistic),
                    input: rng.codes8(tokens * c, how),
                    cuts,
                }
            },
        )
}

/// Every path's parts against the reference's full LayerNorm of `case`.
pub fn check_ln(case: &LnCase, paths: &[Kernels]) {
    let params = NormParams {
        input_zero_point: case.z_in,
        output_zero_point: case.z_out,
        eps: case.eps,
        channels: &case.channels,
        range: case.range,
    };
    let (t, c) = (case.shape.tokens, case.shape.channels);
    let mut full = vec![0i8; t * c];
    layer_norm_s8(&case.shape, &params, &case.input, &mut full, &mut []).unwrap();
    check_paths("layer_norm", paths, (t, c), &[&case.cuts], &full, |k, r, o| {
        (k.table().layer_norm_s8)(&case.shape, &params, &case.input, r, o, &mut [])
    });
}

/// Long tokens (several channel chunks of 128 and more than 16 tokens per part).
pub fn check_layer_norm_long_tokens(paths: &[Kernels]) {
    let mut rng = Rng::new(7);
    for (tokens, c) in [(37, 384), (20, 1000), (3, 4099), (70, 64), (1, 70_000)] {
        for realistic in [true, false] {
            let how = rng.pick(&[Codes::Random, Codes::Few, Codes::Near, Codes::Ends]);
            let case = LnCase {
                shape: LayerNormShape { tokens, channels: c },
                z_in: rng.int(-128, 127) as i32,
                z_out: rng.int(-128, 127) as i32,
                eps: rng.int(0, 1 << 50) as u64,
                range: OutputRange::FULL,
                channels: ln_channels(&mut rng, c, realistic),
                input: rng.codes8(tokens * c, how),
                cuts: vec![rng.next() as usize, rng.next() as usize],
            };
            check_ln(&case, paths);
        }
    }
}

/// The rare carry of the combined multiplier: `R · M_c` just below `2^61`, where
/// `(P + 2^29) >> 30 = 2^31` is renormalised to `2^30` with the shift plus one. Every token is a
/// permutation of one base token (the same `R`), and half the channels get the `M_c` that carries.
pub fn check_layer_norm_multiplier_carry(paths: &[Kernels]) {
    let mut rng = Rng::new(99);
    let mut carried = 0;
    for _ in 0..200 {
        let c = rng.pick(&[5usize, 8, 24, 40, 130]);
        let z_in = rng.int(-128, 127) as i32;
        let eps = rng.int(0, 1 << 44) as u64;
        let base = rng.codes8(c, Codes::Random);
        let s1: i64 = base.iter().map(|&v| (v as i32 - z_in) as i64).sum();
        let s2: i64 = base.iter().map(|&v| ((v as i32 - z_in) as i64).pow(2)).sum();
        let Some(inv) = inverse_std(c, s1, s2, eps) else {
            continue;
        };
        let r = inv.mantissa as u64;
        let g = ((1u64 << 61) - (1 << 29)).div_ceil(r);
        let mut channels = ln_channels(&mut rng, c, false);
        for ch in channels.iter_mut().step_by(2) {
            ch.gamma = Multiplier {
                mantissa: g as i32,
                shift: rng.int(-8, GAMMA_MAX_SHIFT as i64) as i32,
            };
            // The product carries: M = 2^30 with shift + 1 (the mutation-prone path).
            let m = mul_multipliers(inv, ch.gamma);
            if m.mantissa == 1 << 30 && r * g < 1 << 61 {
                carried += 1;
            }
            ch.beta = rng.int(-(1 << 16), 1 << 16) as i32;
        }
        let tokens = 1 + rng.int(0, 20) as usize;
        let mut input = Vec::with_capacity(tokens * c);
        for _ in 0..tokens {
            let mut t = base.clone();
            for i in (1..c).rev() {
                t.swap(i, rng.int(0, i as i64) as usize);
            }
            input.extend_from_slice(&t);
        }
        let case = LnCase {
            shape: LayerNormShape { tokens, channels: c },
            z_in,
            z_out: rng.int(-128, 127) as i32,
            eps,
            range: OutputRange::FULL,
            channels,
            input,
            cuts: vec![rng.next() as usize],
        };
        check_ln(&case, paths);
    }
    assert!(carried > 100, "only {carried} carrying channels");
}

// ---------------------------------------------------------------------------------------------
// Errors

/// Every path's LayerNorm part gives the exact error of a bad call and leaves the output
/// untouched.
pub fn check_layer_norm_errors(paths: &[Kernels]) {
    let ch = vec![
        NormChannel {
            gamma: Multiplier {
                mantissa: 1 << 30,
                shift: 0
            },
            gamma_negative: false,
            beta: 0
        };
        5
    ];
    let bad_ch = vec![
        NormChannel {
            gamma: Multiplier {
                mantissa: 1 << 30,
                shift: GAMMA_MAX_SHIFT + 1
            },
            gamma_negative: false,
            beta: 0
        };
        5
    ];
    let good = NormParams {
        input_zero_point: 0,
        output_zero_point: 0,
        eps: 1,
        channels: &ch,
        range: OutputRange::FULL,
    };
    let shape = LayerNormShape { tokens: 4, channels: 5 };
    let input = vec![1i8; 20];
    type LnArgs<'a> = (
        LayerNormShape,
        NormParams<'a>,
        &'a [i8],
        Range<usize>,
        usize,
        KernelError,
    );
    let ln_cases: Vec<LnArgs> = vec![
        (
            LayerNormShape { tokens: 0, channels: 5 },
            good,
            &input,
            0..0,
            0,
            KernelError::ZeroDimension(Dim::Tokens),
        ),
        (shape, good, &input[..19], 0..4, 20, buffer_len(Buffer::Input, 20, 19)),
        (shape, good, &input, 3..5, 10, part_range(3, 5, 4)),
        (shape, good, &input, 1..3, 11, buffer_len(Buffer::Output, 10, 11)),
        (
            shape,
            NormParams {
                input_zero_point: 128,
                ..good
            },
            &input,
            1..3,
            10,
            KernelError::ZeroPointOutOfRange {
                operand: Operand::Input,
                value: 128,
            },
        ),
        (
            shape,
            NormParams {
                channels: &bad_ch,
                ..good
            },
            &input,
            1..3,
            10,
            KernelError::InvalidMultiplier {
                operand: Operand::Output,
                index: 0,
            },
        ),
    ];
    for (s, p, x, r, n, want) in ln_cases {
        refuses("layer_norm", paths, want, (n, 0x33i8), |k, o| {
            (k.table().layer_norm_s8)(&s, &p, x, r.clone(), o, &mut [])
        });
    }
}
