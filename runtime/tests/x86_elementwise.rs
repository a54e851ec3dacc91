//! AVX2 elementwise and channel-movement kernels against the scalar reference, byte for byte
//! (`assert_eq!`): every `*_part_avx2` over parts split at arbitrary points must concatenate to the
//! reference's full call, and the reference `*_part` variants must too. Errors: the AVX2 parts
//! refuse what the reference parts refuse, with the same error, and write nothing; the reference
//! full call and its part `0..len` fail alike. Every AVX2 comparison prints a message and is
//! skipped when the CPU has no AVX2 (`Avx2::detect()` is `None`); the reference checks still run.
//!
//! Run: `cargo test -p ctadepth-runtime --features std --test x86_elementwise`.
#![cfg(target_arch = "x86_64")]

mod support;

use ctadepth_runtime::kernels::reference::movement::SliceShape;
use ctadepth_runtime::kernels::x86::elementwise::{
    add_s16_part_avx2, add_s8_part_avx2, concat_channels_s8_part_avx2, gru_update_q15_part_avx2, lut_s8_part_avx2,
    lut_s8_to_s16_part_avx2, mul_q15_part_avx2, requantize_s16_s8_part_avx2, requantize_s8_s8_part_avx2,
    slice_channels_s8_part_avx2,
};
use ctadepth_runtime::kernels::x86::Avx2;
use proptest::prelude::*;
use support::elementwise_cases::*;

// ---------------------------------------------------------------------------------------------
// Helpers

/// The AVX2 kernels, or `None` after printing why the AVX2 half of the test is skipped.
fn cpu(test: &str) -> Option<Fast<Avx2>> {
    let t = Avx2::detect();
    if t.is_none() {
        println!("{test}: AVX2 comparisons skipped, this CPU has no AVX2 (reference part variants still checked)");
    }
    t.map(|cpu| Fast {
        name: "AVX2",
        cpu,
        add_s8: add_s8_part_avx2,
        requantize_s8_s8: requantize_s8_s8_part_avx2,
        requantize_s16_s8: requantize_s16_s8_part_avx2,
        lut_s8: lut_s8_part_avx2,
        lut_s8_to_s16: lut_s8_to_s16_part_avx2,
        mul_q15: mul_q15_part_avx2,
        gru_update_q15: gru_update_q15_part_avx2,
        add_s16: add_s16_part_avx2,
        concat_channels_s8: concat_channels_s8_part_avx2,
        slice_channels_s8: slice_channels_s8_part_avx2,
    })
}

// ---------------------------------------------------------------------------------------------
// Elementwise

#[test]
fn add_s8_avx2_matches_reference() {
    let cpu = cpu("add_s8_avx2_matches_reference");
    proptest!(ProptestConfig::with_cases(1500), |(case in case(), p in add_params())| {
        check_add_s8(&case, &p, cpu);
    });
}

#[test]
fn requantize_s8_s8_avx2_matches_reference() {
    let cpu = cpu("requantize_s8_s8_avx2_matches_reference");
    proptest!(ProptestConfig::with_cases(1000), |(case in case(), p in requant_s8_params())| {
        check_requant_s8(&case, &p, cpu);
    });
}

#[test]
fn requantize_s16_s8_avx2_matches_reference() {
    let cpu = cpu("requantize_s16_s8_avx2_matches_reference");
    proptest!(ProptestConfig::with_cases(1000), |(case in case(), p in requant_s16_params())| {
        check_requant_s16(&case, &p, cpu);
    });
}

#[test]
fn luts_avx2_match_reference() {
    let cpu = cpu("luts_avx2_match_reference");
    proptest!(ProptestConfig::with_cases(600), |(case in case())| {
        check_lut_s8(&case, cpu);
        check_lut_s8_to_s16(&case, cpu);
    });
}

#[test]
fn q15_avx2_matches_reference() {
    let cpu = cpu("q15_avx2_matches_reference");
    proptest!(ProptestConfig::with_cases(800), |(case in case(), p in add_s16_params())| {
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
/// AVX2 kernels must not move an output.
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
// Concat and slice

/// A channel count of every width class of the copies.
fn channels() -> impl Strategy<Value = usize> {
    prop_oneof![
        2 => prop::sample::select(vec![1usize, 2, 3, 4, 5, 7, 8, 9, 15, 16, 17, 31, 32, 33, 63, 64, 65, 96, 128]),
        1 => 1usize..200,
    ]
}

fn concat_case() -> impl Strategy<Value = ConcatCase> {
    (
        any::<u64>(),
        1usize..7,
        1usize..9,
        prop::collection::vec((channels(), prop::option::of(requant_s8_params())), 1..11),
        cuts(),
        codes_strategy(),
    )
        .prop_map(|(seed, h, w, inputs, cuts, codes)| ConcatCase {
            seed,
            h,
            w,
            inputs,
            cuts,
            codes,
        })
}

#[test]
fn concat_avx2_matches_reference() {
    let cpu = cpu("concat_avx2_matches_reference");
    proptest!(ProptestConfig::with_cases(600), |(case in concat_case())| {
        check_concat(&case, cpu);
    });
}

fn slice_case() -> impl Strategy<Value = SliceCase> {
    (
        any::<u64>(),
        (1usize..7, 1usize..9, channels(), any::<usize>(), any::<usize>()),
        prop::option::of(requant_s8_params()),
        cuts(),
        codes_strategy(),
    )
        .prop_map(|(seed, (in_h, in_w, channels, s, l), requant, cuts, codes)| {
            let start = s % channels;
            let len = 1 + l % (channels - start);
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
fn slice_avx2_matches_reference() {
    let cpu = cpu("slice_avx2_matches_reference");
    proptest!(ProptestConfig::with_cases(600), |(case in slice_case())| {
        check_slice(&case, cpu);
    });
}

/// Wide inputs: blocks of one pixel, requantization straight into the output (a pixel's channels
/// above the AVX2 kernel's stack buffer), many pixels per block.
#[test]
fn concat_and_slice_wide_and_long() {
    let concat_cases: [ConcatSpec; 4] = [
        (2, 3, &[(5000, true), (3, false), (40, true)]),
        (1, 2, &[(4097, false), (4096, true)]),
        (30, 40, &[(3, true), (1, false), (2, true), (16, false)]),
        (9, 11, &[(1, true); 12]),
    ];
    let slice_cases: [SliceSpec; 4] = [
        (2, 2, 9000, 17, 5000, true),
        (1, 3, 5000, 0, 5000, false),
        (40, 50, 8, 3, 2, true),
        (40, 50, 64, 0, 64, true),
    ];
    check_concat_and_slice_wide_and_long(cpu("concat_and_slice_wide_and_long"), &concat_cases, &slice_cases);
}

// ---------------------------------------------------------------------------------------------
// Errors: the same error from the reference part and the AVX2 part (and nothing written), and
// from the reference full call and its part `0..len`.

#[test]
fn errors_match_reference() {
    let cpu = cpu("errors_match_reference");
    proptest!(ProptestConfig::with_cases(800), |(f in faults())| {
        check_errors(&f, cpu);
    });
    check_exact_part_errors();
}
