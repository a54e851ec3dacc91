//! NEON elementwise kernels (`kernels::aarch64::elementwise`) and the NEON channel concat and
//! slice (`kernels::aarch64::movement`) against the scalar reference, byte for byte
//! (`assert_eq!`): every `*_part_neon` over parts split at arbitrary points (empty parts
//! included, lengths 1, around and between the block widths 8/16/32/64, and long; for concat and
//! slice, pixel parts of maps down to 1 pixel, channel counts of every copy width class, inputs
//! copied and requantized, runs above the kernels' stack buffer) must concatenate to the
//! reference's full call, and the reference `*_part` variants must too; extreme codes, every int8
//! code and every int16 input, every multiplier shift (all three rescale modes, the saturating
//! ones) and zero points at the ends of their range. Errors: the NEON parts refuse what the
//! reference parts refuse, with the same error, and write nothing; the reference full call and
//! its part `0..len` fail alike. Every NEON comparison prints a message and is skipped when the
//! CPU has no NEON (`Neon::detect()` is `None`); the reference checks still run.
//!
//! Run (emulated): `source .ci/arm64-env cortex-a53` (or `cortex-a76`), then
//! `/usr/bin/cargo test --release --target aarch64-unknown-linux-gnu -p ctadepth-runtime --features
//! std --test aarch64_elementwise`.
#![cfg(target_arch = "aarch64")]

mod support;

use ctadepth_runtime::kernels::aarch64::elementwise::{
    add_s16_part_neon, add_s8_part_neon, gru_update_q15_part_neon, lut_s8_part_neon, lut_s8_to_s16_part_neon,
    mul_q15_part_neon, requantize_s16_s8_part_neon, requantize_s8_s8_part_neon,
};
use ctadepth_runtime::kernels::aarch64::movement::{concat_channels_s8_part_neon, slice_channels_s8_part_neon};
use ctadepth_runtime::kernels::aarch64::Neon;
use ctadepth_runtime::kernels::reference::movement::SliceShape;
use proptest::prelude::*;
use support::elementwise_cases::*;

// ---------------------------------------------------------------------------------------------
// Helpers

/// The NEON kernels, or `None` after printing why the NEON half of the test is skipped.
fn cpu(test: &str) -> Option<Fast<Neon>> {
    let t = Neon::detect();
    if t.is_none() {
        println!("{test}: NEON comparisons skipped, this CPU has no NEON (reference part variants still checked)");
    }
    t.map(|cpu| Fast {
        name: "NEON",
        cpu,
        add_s8: add_s8_part_neon,
        requantize_s8_s8: requantize_s8_s8_part_neon,
        requantize_s16_s8: requantize_s16_s8_part_neon,
        lut_s8: lut_s8_part_neon,
        lut_s8_to_s16: lut_s8_to_s16_part_neon,
        mul_q15: mul_q15_part_neon,
        gru_update_q15: gru_update_q15_part_neon,
        add_s16: add_s16_part_neon,
        concat_channels_s8: concat_channels_s8_part_neon,
        slice_channels_s8: slice_channels_s8_part_neon,
    })
}

// ---------------------------------------------------------------------------------------------
// Elementwise

#[test]
fn add_s8_neon_matches_reference() {
    let cpu = cpu("add_s8_neon_matches_reference");
    proptest!(ProptestConfig::with_cases(2000), |(case in case(), p in add_params())| {
        check_add_s8(&case, &p, cpu);
    });
}

#[test]
fn requantize_s8_s8_neon_matches_reference() {
    let cpu = cpu("requantize_s8_s8_neon_matches_reference");
    proptest!(ProptestConfig::with_cases(1500), |(case in case(), p in requant_s8_params())| {
        check_requant_s8(&case, &p, cpu);
    });
}

#[test]
fn requantize_s16_s8_neon_matches_reference() {
    let cpu = cpu("requantize_s16_s8_neon_matches_reference");
    proptest!(ProptestConfig::with_cases(1500), |(case in case(), p in requant_s16_params())| {
        check_requant_s16(&case, &p, cpu);
    });
}

#[test]
fn luts_neon_match_reference() {
    let cpu = cpu("luts_neon_match_reference");
    proptest!(ProptestConfig::with_cases(1000), |(case in case())| {
        check_lut_s8(&case, cpu);
        check_lut_s8_to_s16(&case, cpu);
    });
}

#[test]
fn q15_neon_matches_reference() {
    let cpu = cpu("q15_neon_matches_reference");
    proptest!(ProptestConfig::with_cases(1200), |(case in case(), p in add_s16_params())| {
        check_mul_q15(&case, cpu);
        check_gru_update(&case, cpu);
        check_add_s16(&case, &p, cpu);
    });
}

/// Every int8 code (and every pair of an input code with a fixed other) through the tables and the
/// int8 kernels, in a long run, against the reference.
#[test]
fn every_code() {
    check_every_code(cpu("every_code"));
}

/// Every int16 input with multipliers near the clamp boundaries: the accumulator clamp of the
/// NEON kernels must not move an output.
#[test]
fn every_int16_input() {
    check_every_int16_input(cpu("every_int16_input"));
}

/// Every pair of int16 extremes and a grid through the Q15 kernels.
#[test]
fn q15_extremes() {
    check_q15_extremes(cpu("q15_extremes"));
}

// ---------------------------------------------------------------------------------------------
// Concat and slice (`kernels::aarch64::movement`)

/// A channel count of every width class of the copies (1, 2, 3, 4, 5..7, 8, 9..15, 16, 17..31,
/// 32, 33..64, above 64), and arbitrary ones.
fn channels() -> impl Strategy<Value = usize> {
    prop_oneof![
        2 => prop::sample::select(vec![
            1usize, 2, 3, 4, 5, 7, 8, 9, 15, 16, 17, 31, 32, 33, 48, 63, 64, 65, 96, 127, 128, 129, 192
        ]),
        1 => 1usize..200,
    ]
}

fn concat_case() -> impl Strategy<Value = ConcatCase> {
    (
        any::<u64>(),
        prop_oneof![1 => Just((1usize, 1usize)), 4 => (1usize..7, 1usize..9)],
        prop::collection::vec((channels(), prop::option::of(requant_s8_params())), 1..8),
        cuts(),
        codes_strategy(),
    )
        .prop_map(|(seed, (h, w), inputs, cuts, codes)| ConcatCase {
            seed,
            h,
            w,
            inputs,
            cuts,
            codes,
        })
}

#[test]
fn concat_neon_matches_reference() {
    let cpu = cpu("concat_neon_matches_reference");
    proptest!(ProptestConfig::with_cases(400), |(case in concat_case())| {
        check_concat(&case, cpu);
    });
}

fn slice_case() -> impl Strategy<Value = SliceCase> {
    (
        any::<u64>(),
        (
            prop_oneof![1 => Just((1usize, 1usize)), 4 => (1usize..7, 1usize..9)],
            channels(),
            any::<usize>(),
            prop_oneof![3 => any::<usize>(), 1 => Just(usize::MAX)],
        ),
        prop::option::of(requant_s8_params()),
        cuts(),
        codes_strategy(),
    )
        .prop_map(|(seed, ((in_h, in_w), channels, s, l), requant, cuts, codes)| {
            // Often the whole map (start 0, every channel: the contiguous paths).
            let start = if s % 4 == 0 { 0 } else { s % channels };
            let len = if l == usize::MAX {
                channels - start
            } else {
                1 + l % (channels - start)
            };
            SliceCase {
                seed,
                shape: SliceShape {
                    in_h,
                    in_w,
                    channels,
                    start,
                    len,
                },
                requant,
                cuts,
                codes,
            }
        })
}

#[test]
fn slice_neon_matches_reference() {
    let cpu = cpu("slice_neon_matches_reference");
    proptest!(ProptestConfig::with_cases(400), |(case in slice_case())| {
        check_slice(&case, cpu);
    });
}

/// Wide inputs: blocks of one pixel, requantization straight into the output (a pixel's channels
/// above the NEON kernels' stack buffer), single inputs (contiguous), many pixels per block.
#[test]
fn concat_and_slice_wide_and_long() {
    let concat_cases: [ConcatSpec; 7] = [
        (2, 3, &[(5000, true), (3, false), (40, true)]),
        (1, 2, &[(2049, false), (2048, true)]),
        (30, 40, &[(3, true), (1, false), (2, true), (16, false)]),
        (9, 11, &[(1, true); 12]),
        (20, 30, &[(7, true)]),
        (20, 30, &[(64, false)]),
        (3, 5, &[(3000, true)]),
    ];
    let slice_cases: [SliceSpec; 7] = [
        (2, 2, 9000, 17, 5000, true),
        (1, 3, 5000, 0, 5000, false),
        (2, 3, 3000, 0, 3000, true),
        (40, 50, 8, 3, 2, true),
        (40, 50, 64, 0, 64, true),
        (40, 50, 96, 16, 48, false),
        (1, 2, 4096, 1, 2048, true),
    ];
    check_concat_and_slice_wide_and_long(cpu("concat_and_slice_wide_and_long"), &concat_cases, &slice_cases);
}

// ---------------------------------------------------------------------------------------------
// Errors: the same error from the reference part and the NEON part (and nothing written), and
// from the reference full call and its part `0..len`.

#[test]
fn errors_match_reference() {
    let cpu = cpu("errors_match_reference");
    proptest!(ProptestConfig::with_cases(1000), |(f in faults())| {
        check_errors(&f, cpu);
    });
    check_exact_part_errors();
}
