//! AVX2 LayerNorm, warp, squared-difference mean, bilinear resize, pixel shuffle and convex
//! upsampling against the scalar reference, byte for byte (`assert_eq!`), over parts split at
//! arbitrary points; and the reference's part variants against its full kernels. Every AVX2
//! comparison prints a message and is skipped when the CPU has no AVX2 (`Avx2::detect()` is
//! `None`); the reference-only checks run everywhere. The cases and checks are shared with
//! `tests/aarch64_norm_warp.rs` in `tests/support/norm_warp_cases.rs`.
//!
//! Run: `cargo test -p ctadepth-runtime --features std --test x86_norm_warp`.
#![cfg(target_arch = "x86_64")]

mod support;

use ctadepth_runtime::kernels::x86::norm_warp::{
    convex_upsample_s16_part_avx2, layer_norm_s8_part_avx2, pixel_shuffle_s8_part_avx2, resize_bilinear_s8_part_avx2,
    squared_diff_mean_s8_part_avx2, warp_s8_part_avx2,
};
use ctadepth_runtime::kernels::x86::Avx2;
use support::norm_warp_cases as cases;

/// The AVX2 token, or `None` after printing why the AVX2 comparisons are skipped.
fn cpu(test: &str) -> Option<Avx2> {
    let t = Avx2::detect();
    if t.is_none() {
        println!("{test}: AVX2 comparisons skipped, this CPU has no AVX2 (reference parts still checked)");
    }
    t
}

cases::impl_norm_warp_kernels!(
    Avx2,
    "avx2",
    layer_norm_s8_part_avx2,
    warp_s8_part_avx2,
    squared_diff_mean_s8_part_avx2,
    resize_bilinear_s8_part_avx2,
    pixel_shuffle_s8_part_avx2,
    convex_upsample_s16_part_avx2,
);

/// LayerNorm: 1500 random cases.
#[test]
fn layer_norm_avx2_matches_reference() {
    cases::layer_norm_matches_reference(cpu("layer_norm_avx2_matches_reference"));
}

/// Long tokens (several channel chunks of 128 and more than 16 tokens per part).
#[test]
fn layer_norm_avx2_long_tokens() {
    cases::layer_norm_long_tokens(cpu("layer_norm_avx2_long_tokens"));
}

/// The rare carry of the combined multiplier (see `cases::layer_norm_multiplier_carry`).
#[test]
fn layer_norm_avx2_multiplier_carry() {
    cases::layer_norm_multiplier_carry(cpu("layer_norm_avx2_multiplier_carry"));
}

/// Warp: 3000 random cases.
#[test]
fn warp_avx2_matches_reference() {
    cases::warp_matches_reference(cpu("warp_avx2_matches_reference"));
}

/// A network-sized map (tiny preset feature grid) with plausible and large motion.
#[test]
fn warp_avx2_network_sized() {
    cases::warp_network_sized(cpu("warp_avx2_network_sized"));
}

/// Squared-difference mean: 1500 random cases.
#[test]
fn squared_diff_mean_avx2_matches_reference() {
    cases::squared_diff_mean_matches_reference(cpu("squared_diff_mean_avx2_matches_reference"));
}

/// Bilinear resize: 1500 random cases.
#[test]
fn resize_avx2_matches_reference() {
    cases::resize_matches_reference(cpu("resize_avx2_matches_reference"));
}

/// Weights of exactly 2^15 on either tap, and the PPM's 1/2/3/6 → feature-size upsamplings.
#[test]
fn resize_avx2_full_weights_and_network_shapes() {
    cases::resize_full_weights_and_network_shapes(cpu("resize_avx2_full_weights_and_network_shapes"));
}

/// Pixel shuffle: 1500 random cases.
#[test]
fn pixel_shuffle_avx2_matches_reference() {
    cases::pixel_shuffle_matches_reference(cpu("pixel_shuffle_avx2_matches_reference"));
}

/// Convex upsampling: 1000 random cases.
#[test]
fn convex_upsample_avx2_matches_reference() {
    cases::convex_upsample_matches_reference(cpu("convex_upsample_avx2_matches_reference"));
}

/// The same error as the reference part, and the output untouched.
#[test]
fn errors_match_reference() {
    cases::errors_match_reference(cpu("errors_match_reference"));
}
