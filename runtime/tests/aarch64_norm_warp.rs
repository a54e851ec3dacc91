//! NEON LayerNorm, warp, squared-difference mean, bilinear resize, pixel shuffle and convex
//! upsampling against the scalar reference, byte for byte (`assert_eq!`), over parts split at
//! arbitrary points (tails of every channel count, one-pixel maps, extreme codes and parameters,
//! poses that send samples outside the map); and the reference's part variants against its full kernels. Every NEON
//! comparison prints a message and is skipped when the CPU has no NEON (`Neon::detect()` is
//! `None`); the reference-only checks run everywhere. The cases and checks are shared with
//! `tests/x86_norm_warp.rs` in `tests/support/norm_warp_cases.rs`.
//!
//! Run: `cargo test -p ctadepth-runtime --features std --test aarch64_norm_warp`.
#![cfg(target_arch = "aarch64")]

mod support;

use ctadepth_runtime::kernels::aarch64::norm_warp::{
    convex_upsample_s16_part_neon, layer_norm_s8_part_neon, pixel_shuffle_s8_part_neon, resize_bilinear_s8_part_neon,
    squared_diff_mean_s8_part_neon, warp_s8_part_neon,
};
use ctadepth_runtime::kernels::aarch64::Neon;
use support::norm_warp_cases as cases;

/// The NEON token, or `None` after printing why the NEON comparisons are skipped.
fn cpu(test: &str) -> Option<Neon> {
    let t = Neon::detect();
    if t.is_none() {
        println!("{test}: NEON comparisons skipped, this CPU has no NEON (reference parts still checked)");
    }
    t
}

cases::impl_norm_warp_kernels!(
    Neon,
    "neon",
    layer_norm_s8_part_neon,
    warp_s8_part_neon,
    squared_diff_mean_s8_part_neon,
    resize_bilinear_s8_part_neon,
    pixel_shuffle_s8_part_neon,
    convex_upsample_s16_part_neon,
);

/// LayerNorm: 1500 random cases.
#[test]
fn layer_norm_neon_matches_reference() {
    cases::layer_norm_matches_reference(cpu("layer_norm_neon_matches_reference"));
}

/// Long tokens (several channel chunks of 128 and more than 16 tokens per part).
#[test]
fn layer_norm_neon_long_tokens() {
    cases::layer_norm_long_tokens(cpu("layer_norm_neon_long_tokens"));
}

/// The rare carry of the combined multiplier (see `cases::layer_norm_multiplier_carry`).
#[test]
fn layer_norm_neon_multiplier_carry() {
    cases::layer_norm_multiplier_carry(cpu("layer_norm_neon_multiplier_carry"));
}

/// Warp: 3000 random cases.
#[test]
fn warp_neon_matches_reference() {
    cases::warp_matches_reference(cpu("warp_neon_matches_reference"));
}

/// A network-sized map (tiny preset feature grid) with plausible and large motion.
#[test]
fn warp_neon_network_sized() {
    cases::warp_network_sized(cpu("warp_neon_network_sized"));
}

/// Squared-difference mean: 1500 random cases.
#[test]
fn squared_diff_mean_neon_matches_reference() {
    cases::squared_diff_mean_matches_reference(cpu("squared_diff_mean_neon_matches_reference"));
}

/// Bilinear resize: 1500 random cases.
#[test]
fn resize_neon_matches_reference() {
    cases::resize_matches_reference(cpu("resize_neon_matches_reference"));
}

/// Weights of exactly 2^15 on either tap, and the PPM's 1/2/3/6 → feature-size upsamplings.
#[test]
fn resize_neon_full_weights_and_network_shapes() {
    cases::resize_full_weights_and_network_shapes(cpu("resize_neon_full_weights_and_network_shapes"));
}

/// Pixel shuffle: 1500 random cases.
#[test]
fn pixel_shuffle_neon_matches_reference() {
    cases::pixel_shuffle_matches_reference(cpu("pixel_shuffle_neon_matches_reference"));
}

/// Convex upsampling: 1000 random cases.
#[test]
fn convex_upsample_neon_matches_reference() {
    cases::convex_upsample_matches_reference(cpu("convex_upsample_neon_matches_reference"));
}

/// The same error as the reference part, and the output untouched.
#[test]
fn errors_match_reference() {
    cases::errors_match_reference(cpu("errors_match_reference"));
}
