//! The channel-movement part kernels (`concat_channels_s8`, `slice_channels_s8`,
//! `resize_bilinear_s8`, `pixel_shuffle_s8`, `max_pool_s8`) of every path this CPU runs (`Kernels::available()`:
//! AVX2, NEON, the dot product) against the scalar reference's full call, byte for byte, over
//! parts split at arbitrary points (and, for concat and slice, over the whole range): pixel parts
//! of maps down to 1 pixel, channel counts of every copy width class, inputs copied and
//! requantized, runs above the kernels' stack buffers; resize weights of exactly 2^15 and the
//! network's shapes. Errors: every path's part refuses what the reference part refuses, with the
//! same error, and writes nothing. Each property also runs on the reference's part variants
//! alone, with fewer cases under emulation.
//!
//! Run: `cargo test -p ctadepth-runtime --features std --test paths movement:: -- --nocapture`
//! (prints the paths tested).

use crate::support::elementwise_cases::faults;
use crate::support::movement_cases::*;
use crate::support::paths::{all_paths, property};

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

#[test]
fn resize_matches_reference() {
    property((1500, 1500), resize_case(), check_resize);
}

/// Weights of exactly 2^15 on either tap, and the PPM's 1/2/3/6 → feature-size upsamplings.
#[test]
fn resize_full_weights_and_network_shapes() {
    check_resize_full_weights_and_network_shapes(&all_paths());
}

#[test]
fn pixel_shuffle_matches_reference() {
    property((1500, 1500), shuffle_case(), check_shuffle);
}

/// Resize and pixel shuffle: the exact error, and the output untouched.
#[test]
fn resize_and_shuffle_errors_match_reference() {
    check_resize_and_shuffle_errors(&all_paths());
}

#[test]
fn max_pool_matches_reference() {
    property((1500, 1500), pool_case(), check_pool);
}

/// Max pool: the exact error of a bad call, and the output untouched.
#[test]
fn max_pool_errors_match_reference() {
    check_pool_errors(&all_paths());
}
