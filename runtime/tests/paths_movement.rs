//! The channel-movement part kernels `concat_channels_s8` and `slice_channels_s8` of every path
//! this CPU runs (`Kernels::available()`: AVX2, NEON, the dot product) against the scalar
//! reference's full call, byte for byte, over parts split at arbitrary points and over the whole
//! range: pixel parts of maps down to 1 pixel, channel counts of every copy width class, inputs
//! copied and requantized, runs above the kernels' stack buffers. Errors: every path's part
//! refuses what the reference part refuses, with the same error, and writes nothing. Each
//! property also runs on the reference's part variants alone, with fewer cases under emulation.
//!
//! Run: `cargo test -p ctadepth-runtime --features std --test paths_movement -- --nocapture`
//! (prints the paths tested).

mod support;

use support::elementwise_cases::faults;
use support::movement_cases::*;
use support::paths::{all_paths, property};

#[test]
fn concat_matches_reference() {
    property((600, 400), concat_case(), check_concat);
}

#[test]
fn slice_matches_reference() {
    property((600, 400), slice_case(), check_slice);
}

/// Wide inputs: blocks of one pixel, requantization straight into the output (a pixel's channels
/// above the SIMD kernels' stack buffers), single inputs (contiguous), many pixels per block.
#[test]
fn concat_and_slice_wide_and_long() {
    check_concat_and_slice_wide_and_long(&all_paths());
}

/// Concat and slice: the same error from the reference part and every path's part (and nothing
/// written), and from the reference full call and its part `0..len`.
#[test]
fn concat_and_slice_errors_match_reference() {
    property((800, 1000), faults(), check_concat_and_slice_errors);
}
