//! The elementwise part kernels (`add_s8`, `requantize_s8_s8`, `requantize_s16_s8`, `lut_s8`,
//! `lut_s8_to_s16`, `mul_q15`, `add_s16`, `gru_update_q15`) of every path this CPU runs
//! (`Kernels::available()`: AVX2, NEON, the dot product) against the scalar reference's full call,
//! byte for byte (`assert_eq!`): every part kernel over parts split at arbitrary points (empty
//! parts included, lengths 1, around and between the block widths 8/16/32/64, and long) and over
//! the whole range must give the reference's full output; extreme codes, every int8 code and
//! every int16 input, every multiplier shift (all three rescale modes, the saturating ones) and
//! zero points at the ends of their range. Errors: every path's part refuses what the reference
//! part refuses, with the same error, and writes nothing; the reference full call and its part
//! `0..len` fail alike. Each property also runs on the reference's part variants alone, with
//! fewer cases under emulation.
//!
//! Run: `cargo test -p ctadepth-runtime --features std --test paths elementwise:: -- --nocapture`
//! (prints the paths tested).

use crate::support::elementwise_cases::*;
use crate::support::paths::{all_paths, property};

#[test]
fn add_s8_matches_reference() {
    property((1500, 2000), (case(), add_params()), |(c, p), paths| {
        check_add_s8(c, p, paths)
    });
}

#[test]
fn requantize_s8_s8_matches_reference() {
    property((1000, 1500), (case(), requant_s8_params()), |(c, p), paths| {
        check_requant_s8(c, p, paths)
    });
}

#[test]
fn requantize_s16_s8_matches_reference() {
    property((1000, 1500), (case(), requant_s16_params()), |(c, p), paths| {
        check_requant_s16(c, p, paths)
    });
}

#[test]
fn luts_match_reference() {
    property((600, 1000), case(), check_luts);
}

/// The product, the GRU update and the int16 add.
#[test]
fn q15_matches_reference() {
    property((800, 1200), (case(), add_s16_params()), |(c, p), paths| {
        check_q15(c, p, paths)
    });
}

/// Every int8 code (and every pair of an input code with a fixed other) through the tables and the
/// int8 kernels, in a long run, against the reference.
#[test]
fn every_code() {
    check_every_code(&all_paths());
}

/// Every int16 input with multipliers near the clamp boundaries: the accumulator clamp of the
/// SIMD kernels must not move an output.
#[test]
fn every_int16_input() {
    check_every_int16_input(&all_paths());
}

/// Every triple of int16 extremes and a grid through the Q15 kernels.
#[test]
fn q15_extremes() {
    check_q15_extremes(&all_paths());
}

/// The same error from the reference part and every path's part (and nothing written), and from
/// the reference full call and its part `0..len`.
#[test]
fn errors_match_reference() {
    property((800, 1000), faults(), check_errors);
    check_exact_part_errors();
}
