//! The convex-upsampling part kernel (`convex_upsample_s16`) of every path this CPU runs
//! (`Kernels::available()`: AVX2, NEON, the dot product) against the scalar reference's full
//! call, byte for byte, over output rows split at arbitrary points (the whole range among them):
//! factors 1 to 17, real and arbitrary exp tables (the largest entries included), extreme masks
//! and inverse depths. Errors: every path's part refuses what the reference part refuses, with
//! the same error, and writes nothing. The random property also runs on the reference's part
//! variant alone, with fewer cases under emulation.
//!
//! Run: `cargo test -p ctadepth-runtime --features std --test paths upsample:: -- --nocapture`
//! (prints the paths tested).

use crate::support::paths::{all_paths, property};
use crate::support::upsample_cases::*;

#[test]
fn convex_upsample_matches_reference() {
    property((1000, 1000), convex_case(), check_convex);
}

/// The exact error of the reference part from every path, and the output untouched.
#[test]
fn convex_upsample_errors_match_reference() {
    check_convex_errors(&all_paths());
}
