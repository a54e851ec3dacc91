//! The LayerNorm part kernel (`layer_norm_s8`) of every path this CPU runs
//! (`Kernels::available()`: AVX2, NEON, the dot product) against the scalar reference's full
//! call, byte for byte, over parts split at arbitrary points (the whole range among them): tails
//! of every channel count, long tokens, constant tokens, extreme codes, parameters and epsilons,
//! the rare carry of the combined multiplier. Errors: every path's part refuses what the reference
//! part refuses, with the same error, and writes nothing. The random property also runs on the
//! reference's part variant alone, with fewer cases under emulation.
//!
//! Run: `cargo test -p ctadepth-runtime --features std --test paths norm:: -- --nocapture` (prints
//! the paths tested).

use crate::support::norm_cases::*;
use crate::support::paths::{all_paths, property};

#[test]
fn layer_norm_matches_reference() {
    property((1500, 1500), ln_case(40), check_ln);
}

/// Long tokens (several channel chunks of 128 and more than 16 tokens per part).
#[test]
fn layer_norm_long_tokens() {
    check_layer_norm_long_tokens(&all_paths());
}

/// The rare carry of the combined multiplier (see `check_layer_norm_multiplier_carry`).
#[test]
fn layer_norm_multiplier_carry() {
    check_layer_norm_multiplier_carry(&all_paths());
}

/// The exact error of the reference part from every path, and the output untouched.
#[test]
fn layer_norm_errors_match_reference() {
    check_layer_norm_errors(&all_paths());
}
