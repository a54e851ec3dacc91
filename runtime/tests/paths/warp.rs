//! The warp part kernels (`warp_s8`, `squared_diff_mean_s8`) of every path this CPU runs
//! (`Kernels::available()`: AVX2, NEON, the dot product) against the scalar reference's full
//! call, byte for byte, over parts split at arbitrary points (the whole range among them): tails
//! of every channel count, one-pixel maps, extreme codes and parameters, poses that send samples
//! outside the map (and NaN or infinite poses and intrinsics), up to `MAX_WARPED` neighbours.
//! Errors: every path's part refuses what the reference part refuses, with the same error, and
//! writes nothing. Each random property also runs on the reference's part variants alone, with
//! fewer cases under emulation.
//!
//! Run: `cargo test -p ctadepth-runtime --features std --test paths warp:: -- --nocapture` (prints
//! the paths tested).

use crate::support::paths::{all_paths, property};
use crate::support::warp_cases::*;

#[test]
fn warp_matches_reference() {
    property((3000, 3000), warp_case(), check_warp);
}

/// A network-sized map (tiny preset feature grid) with plausible and large motion.
#[test]
fn warp_network_sized() {
    check_warp_network_sized(&all_paths());
}

#[test]
fn squared_diff_mean_matches_reference() {
    property((1500, 1500), sdm_case(), check_sdm);
}

/// The exact error of the reference part from every path, and the output untouched.
#[test]
fn warp_errors_match_reference() {
    check_warp_and_sdm_errors(&all_paths());
}
