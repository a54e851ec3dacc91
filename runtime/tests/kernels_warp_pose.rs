//! Warp, cost, pose and output kernels against hand-computed cases, f64 versions of the float
//! semantics (at the same f32 geometry), and their error paths (public API only).
//!
//! Run with `--nocapture` to see the measured accuracy.

mod support;

use ctadepth_runtime::geometry::{depth_from_inverse, grid_to_pixel, warp_to_grid, Intrinsics, RigidTransform};
use ctadepth_runtime::kernels::reference::pose::{
    add_pose, inverse_depth_to_output, pose_mean_s8, pose_to_map_s8, GridShape, InverseDepthParams, PoseMapParams,
    POSE_CHANNELS, POSE_ROTATION_SCALE,
};
use ctadepth_runtime::kernels::reference::warp::{
    bilinear_taps_q8, pixel_to_q8, squared_diff_mean_s8, warp_s8, SquaredDiffMeanParams, WarpParams, WarpShape,
    MAX_WARPED, MAX_WARP_DIM,
};
use ctadepth_runtime::kernels::{Buffer, Dim, KernelError, Operand};
use ctadepth_runtime::quant::{Multiplier, MultiplierError};
use support::quantize_f;
use support::rng::Rng;

// ---------------------------------------------------------------------------------------------
// Helpers

/// Max |a − b| and the count of equal codes.
fn compare(a: &[i8], b: &[i8]) -> (i32, usize) {
    assert_eq!(a.len(), b.len());
    let max = a
        .iter()
        .zip(b)
        .map(|(&x, &y)| (x as i32 - y as i32).abs())
        .max()
        .unwrap_or(0);
    let exact = a.iter().zip(b).filter(|(x, y)| x == y).count();
    (max, exact)
}

/// The count of codes more than one step apart.
fn beyond_one(a: &[i8], b: &[i8]) -> usize {
    a.iter()
        .zip(b)
        .filter(|(&x, &y)| (x as i32 - y as i32).abs() > 1)
        .count()
}

/// FNV-1a over bytes.
fn fnv1a(bytes: impl IntoIterator<Item = u8>) -> u64 {
    bytes.into_iter().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

/// One warp problem.
struct WarpCase {
    shape: WarpShape,
    params: WarpParams,
    scale: f64,
    feature: Vec<i8>,
    inv: Vec<i16>,
    pose: [f32; 6],
    intrinsics: [f32; 4],
}

impl WarpCase {
    fn run(&self) -> Vec<i8> {
        let mut out = vec![0i8; self.feature.len()];
        warp_s8(
            &self.shape,
            &self.params,
            &self.feature,
            &self.inv,
            &self.pose,
            &self.intrinsics,
            &mut out,
            &mut [],
        )
        .unwrap();
        out
    }

    /// The float semantics (`grid_sample` bilinear, zeros, align_corners True) in f64, on the
    /// dequantized feature, at the f32 `(px, py)` of the shared geometry; quantized with the
    /// feature's `(s, z)`. Also returns how many pixels had every tap outside the map.
    fn oracle(&self) -> (Vec<i8>, usize) {
        let WarpShape {
            height: h,
            width: w,
            channels: c,
        } = self.shape;
        let (s, z) = (self.scale, self.params.zero_point);
        let k = Intrinsics::from_array(self.intrinsics).feature_grid(self.params.stride);
        let t = RigidTransform::from_pose(&self.pose);
        let mut out = vec![z as i8; h * w * c];
        let mut outside = 0;
        for v in 0..h {
            for u in 0..w {
                let inv = self.inv[v * w + u] as f32 * self.params.inverse_depth_scale;
                let g = warp_to_grid(&k, &t, u as u32, v as u32, inv, w as u32, h as u32);
                let px = grid_to_pixel(g[0], w as u32) as f64;
                let py = grid_to_pixel(g[1], h as u32) as f64;
                let mut any = false;
                if px.is_finite() && py.is_finite() {
                    let (x0, y0) = (px.floor(), py.floor());
                    let (fx, fy) = (px - x0, py - y0);
                    let taps = [
                        (x0, y0, (1.0 - fx) * (1.0 - fy)),
                        (x0 + 1.0, y0, fx * (1.0 - fy)),
                        (x0, y0 + 1.0, (1.0 - fx) * fy),
                        (x0 + 1.0, y0 + 1.0, fx * fy),
                    ];
                    for ch in 0..c {
                        let mut real = 0.0f64;
                        for &(tx, ty, wt) in &taps {
                            if tx < 0.0 || ty < 0.0 || tx > (w - 1) as f64 || ty > (h - 1) as f64 {
                                continue;
                            }
                            any = true;
                            let q = self.feature[((ty as usize) * w + tx as usize) * c + ch] as i32;
                            real += wt * s * (q - z) as f64;
                        }
                        out[(v * w + u) * c + ch] = (z + quantize_f(real / s, -128 - z, 127 - z)) as i8;
                    }
                }
                if !any {
                    outside += 1;
                }
            }
        }
        (out, outside)
    }
}

/// Intrinsics for which the identity warp is exact in f32: at stride 8 the feature grid has
/// `fx' = fy' = 8`, `cx' = cy' = 0.5`, and with width − 1 and height − 1 powers of two every
/// geometry step is exact for power-of-two depths.
const EXACT_K: [f32; 4] = [64.0, 64.0, 7.5, 7.5];
/// `s_inv = 2^-10`: code 512 is inverse depth 0.5, depth 2.
const EXACT_S_INV: f32 = 1.0 / 1024.0;

fn kitti_intrinsics() -> [f32; 4] {
    Intrinsics::from_array([721.5377, 721.5377, 609.5593, 172.854])
        .resized((1242, 375), (960, 320))
        .to_array()
}

/// A smooth feature map (neighbouring codes differ by at most ~40), like real conv features.
fn smooth_feature(rng: &mut Rng, h: usize, w: usize, c: usize, z: i32) -> Vec<i8> {
    let mut out = vec![0i8; h * w * c];
    for ch in 0..c {
        let (a, fx, fy, phx, phy) = (
            rng.real(40.0, 120.0),
            rng.real(0.05, 0.35),
            rng.real(0.05, 0.35),
            rng.real(0.0, 6.3),
            rng.real(0.0, 6.3),
        );
        for y in 0..h {
            for x in 0..w {
                let v = a * (fx * x as f64 + phx).sin() * (fy * y as f64 + phy).cos() + z as f64;
                out[(y * w + x) * c + ch] = quantize_f(v, -128, 127) as i8;
            }
        }
    }
    out
}

fn random_pose(rng: &mut Rng) -> [f32; 6] {
    [
        rng.real(-0.4, 0.4) as f32,
        rng.real(-0.1, 0.1) as f32,
        rng.real(-1.5, 1.5) as f32,
        rng.real(-0.03, 0.03) as f32,
        rng.real(-0.05, 0.05) as f32,
        rng.real(-0.03, 0.03) as f32,
    ]
}

/// Inverse depths of 2 m to 80 m, a few ≤ 0, int16 with `s_inv = max / 32767`.
fn random_inverse_depth(rng: &mut Rng, n: usize) -> (Vec<i16>, f32) {
    let s_inv = (0.5 / 32767.0) as f32;
    let inv = (0..n)
        .map(|_| {
            if rng.int(0, 99) == 0 {
                rng.int(-32768, 0) as i16
            } else {
                let d = rng.real(2.0, 80.0);
                ((1.0 / d) / s_inv as f64).round() as i16
            }
        })
        .collect();
    (inv, s_inv)
}

// ---------------------------------------------------------------------------------------------
// Warp

#[test]
fn warp_fixed_point_coordinate() {
    assert_eq!(pixel_to_q8(3.0, 10), Some(768));
    assert_eq!(pixel_to_q8(3.999, 10), Some(1023));
    assert_eq!(pixel_to_q8(-0.5, 10), Some(-128));
    assert_eq!(pixel_to_q8(-2.0, 10), Some(-512));
    assert_eq!(pixel_to_q8(11.0, 10), Some(11 * 256));
    for p in [-2.0001, 11.0001, f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 1e30] {
        assert_eq!(pixel_to_q8(p, 10), None, "{p}");
    }
    // The tap set is the float reference's floor(px); weights sum to 2^16.
    let taps = bilinear_taps_q8(-128, 3 * 256 + 64, 10, 5);
    assert_eq!(taps[0], (None, 128 * 192));
    assert_eq!(taps[1], (Some(3 * 10), 128 * 192));
    assert_eq!(taps[2], (None, 128 * 64));
    assert_eq!(taps[3], (Some(4 * 10), 128 * 64));
    for (x, y) in [(0, 0), (255, 255), (1000, 77), (-300, 2000)] {
        assert_eq!(bilinear_taps_q8(x, y, 10, 5).iter().map(|t| t.1).sum::<i32>(), 65536);
    }
}

#[test]
fn warp_identity_pose_is_exact() {
    let mut rng = Rng(0x1d);
    for (h, w, c) in [(9usize, 17usize, 3usize), (5, 33, 8), (3, 5, 1)] {
        let z = rng.int(-128, 127) as i32;
        let feature = rng.codes_in(h * w * c, -128, 127);
        // Depths 0.5, 1, 2, 4: every geometry step is exact.
        let inv: Vec<i16> = (0..h * w).map(|_| [256i16, 512, 1024, 2048][rng.usize(0, 3)]).collect();
        let case = WarpCase {
            shape: WarpShape::new(h, w, c),
            params: WarpParams::new(z, EXACT_S_INV, 8),
            scale: 0.1,
            feature,
            inv,
            pose: [0.0; 6],
            intrinsics: EXACT_K,
        };
        assert_eq!(case.run(), case.feature, "{h}x{w}x{c}");
    }

    // General intrinsics and depths: (px, py) is within an ulp of (u, v), and below an integer
    // the fraction becomes 255/256, so the output is within one code of the input.
    let (h, w, c) = (40, 120, 8);
    let (inv, s_inv) = random_inverse_depth(&mut rng, h * w);
    let inv: Vec<i16> = inv.into_iter().map(|q| q.max(1)).collect();
    let case = WarpCase {
        shape: WarpShape::new(h, w, c),
        params: WarpParams::new(-7, s_inv, 8),
        scale: 0.1,
        feature: smooth_feature(&mut rng, h, w, c, -7),
        inv,
        pose: [0.0; 6],
        intrinsics: kitti_intrinsics(),
    };
    let (max, exact) = compare(&case.run(), &case.feature);
    println!(
        "identity warp, KITTI intrinsics, 120x40x8 smooth features: max |diff| {max}, exact {:.4}",
        exact as f64 / case.feature.len() as f64
    );
    assert!(max <= 1);
}

#[test]
fn warp_translation_by_whole_pixels_shifts_the_map() {
    let (h, w, c) = (9usize, 17usize, 2usize);
    let mut rng = Rng(0x5e);
    let z = 11;
    let feature = rng.codes_in(h * w * c, -128, 127);
    let inv = vec![512i16; h * w]; // depth 2: a shift of fx' · t_x / 2 = 4 t_x pixels
    for (tx, shift) in [(0.5f32, 2i64), (-0.5, -2), (1.0, 4), (-0.25, -1)] {
        let case = WarpCase {
            shape: WarpShape::new(h, w, c),
            params: WarpParams::new(z, EXACT_S_INV, 8),
            scale: 0.05,
            feature: feature.clone(),
            inv: inv.clone(),
            pose: [tx, 0.0, 0.0, 0.0, 0.0, 0.0],
            intrinsics: EXACT_K,
        };
        let out = case.run();
        for v in 0..h {
            for u in 0..w {
                let src = u as i64 + shift;
                for ch in 0..c {
                    let expect = if (0..w as i64).contains(&src) {
                        feature[(v * w + src as usize) * c + ch]
                    } else {
                        z as i8 // zeros come in from the border
                    };
                    assert_eq!(out[(v * w + u) * c + ch], expect, "t_x {tx}, ({u}, {v}, {ch})");
                }
            }
        }
    }
}

#[test]
fn warp_half_pixel_hand_case() {
    // 3 x 5, one channel, z = -3; every row holds x − z = [3, 4, −3, −4, 5].
    let z = -3;
    let row = [0i8, 1, -6, -7, 2];
    let feature: Vec<i8> = row.iter().copied().cycle().take(15).collect();
    let case = WarpCase {
        shape: WarpShape::new(3, 5, 1),
        params: WarpParams::new(z, EXACT_S_INV, 8),
        // A power of two, so that the f64 oracle sees the ties exactly.
        scale: 0.5,
        feature,
        inv: vec![512; 15],
        // t_x = 1/8 at depth 2: px = u + 0.5 exactly.
        pose: [0.125, 0.0, 0.0, 0.0, 0.0, 0.0],
        intrinsics: EXACT_K,
    };
    // (3 + 4)/2 = 3.5 → 4; (4 − 3)/2 = 0.5 → 1; (−3 − 4)/2 = −3.5 → −3 (ties toward +inf);
    // (−4 + 5)/2 → 1; last column: tap 5 is outside (real 0), 5/2 = 2.5 → 3.
    let expect_row = [z + 4, z + 1, z - 3, z + 1, z + 3].map(|v| v as i8);
    let out = case.run();
    for v in 0..3 {
        assert_eq!(out[v * 5..][..5], expect_row, "row {v}");
    }
    assert_eq!(out, case.oracle().0);
}

#[test]
fn warp_random_against_float() {
    let mut rng = Rng(0xa11ce);
    let k = kitti_intrinsics();
    // (max, exact, total, values in all-outside pixels, |diff| > 1)
    let mut stats = [(0i32, 0usize, 0usize, 0usize, 0usize); 2];
    for case_i in 0..24 {
        let (h, w, c) = if case_i % 4 < 2 {
            (40, 120, 16)
        } else {
            (rng.usize(1, 24), rng.usize(1, 40), rng.usize(1, 9))
        };
        // Small maps use the intrinsics of a proportionally small input.
        let intrinsics = if (h, w) == (40, 120) {
            k
        } else {
            Intrinsics::from_array(k)
                .resized((960, 320), (8 * w as u32, 8 * h as u32))
                .to_array()
        };
        let z = rng.int(-128, 127) as i32;
        let smooth = case_i % 2 == 0;
        let feature = if smooth {
            smooth_feature(&mut rng, h, w, c, z)
        } else {
            rng.codes_in(h * w * c, -128, 127)
        };
        let (inv, s_inv) = random_inverse_depth(&mut rng, h * w);
        let case = WarpCase {
            shape: WarpShape::new(h, w, c),
            params: WarpParams::new(z, s_inv, 8),
            scale: rng.real(0.01, 0.2),
            feature,
            inv,
            pose: random_pose(&mut rng),
            intrinsics,
        };
        let out = case.run();
        let (expect, outside) = case.oracle();
        let (max, exact) = compare(&out, &expect);
        let st = &mut stats[smooth as usize];
        st.0 = st.0.max(max);
        st.1 += exact;
        st.2 += out.len();
        st.3 += outside * c;
        st.4 += beyond_one(&out, &expect);
        // Proven bound (module documentation): < 255/256 per axis of truncated fraction.
        assert!(max <= 2, "case {case_i}: max {max}");
        if smooth {
            assert!(max <= 1, "case {case_i}: max {max}");
        }
        // Deterministic: the same call gives the same bytes.
        assert_eq!(case.run(), out);
    }
    for (name, st) in [("uniform random codes", stats[0]), ("smooth features", stats[1])] {
        println!(
            "warp vs f64 grid_sample, {name}: {} values ({} in all-outside pixels), max |diff| {}, exact {:.5}, \
             |diff| > 1: {}",
            st.2,
            st.3,
            st.0,
            st.1 as f64 / st.2 as f64,
            st.4
        );
    }
}

#[test]
fn warp_degenerate_inputs_are_defined() {
    let (h, w, c) = (6usize, 10usize, 3usize);
    let mut rng = Rng(0xdead);
    let z = -20;
    let feature = rng.codes_in(h * w * c, -128, 127);
    let base = WarpCase {
        shape: WarpShape::new(h, w, c),
        params: WarpParams::new(z, 1e-3, 8),
        scale: 0.1,
        feature: feature.clone(),
        inv: (0..h * w).map(|_| rng.int(-32768, 32767) as i16).collect(),
        pose: [0.1, -0.05, 0.2, 0.01, -0.02, 0.015],
        intrinsics: Intrinsics::from_array([557.7, 615.7, 471.2, 147.5])
            .resized((960, 320), (80, 48))
            .to_array(),
    };

    // Inverse depth ≤ 0 is depth 0: with the identity pose the point is the camera centre,
    // projected (z clamped to 1e-5) to pixel (0, 0): every output pixel is the input's (0, 0).
    for q in [0i16, -1, -32768] {
        let case = WarpCase {
            inv: vec![q; h * w],
            pose: [0.0; 6],
            ..base.clone_case()
        };
        let out = case.run();
        for px in out.chunks(c) {
            assert_eq!(px, &feature[..c], "q = {q}");
        }
    }

    // NaN anywhere in the geometry: every pixel is z (real 0).
    let all_z = vec![z as i8; h * w * c];
    for (pose, intrinsics) in [
        ([0.0; 6], [f32::NAN, 10.0, 5.0, 3.0]),
        ([0.0; 6], [10.0, 10.0, f32::NAN, 3.0]),
        ([f32::NAN, 0.0, 0.0, 0.0, 0.0, 0.0], base.intrinsics),
        ([0.0, 0.0, 0.0, f32::NAN, 0.0, 0.0], base.intrinsics),
    ] {
        let case = WarpCase {
            pose,
            intrinsics,
            ..base.clone_case()
        };
        assert_eq!(case.run(), all_z, "{pose:?} {intrinsics:?}");
    }

    // Zero, huge, infinite and tiny intrinsics, huge poses and inverse-depth scales: no panic, and
    // the same result as the float semantics at the same coordinates.
    for (pose, intrinsics, s_inv) in [
        ([0.0; 6], [0.0, 0.0, 5.0, 3.0], 1e-3f32),
        ([0.1, 0.0, 0.0, 0.0, 0.0, 0.0], [1e38, 1e38, 1e38, 1e38], 1e-3),
        ([0.1, 0.0, 0.0, 0.0, 0.0, 0.0], [f32::INFINITY, 10.0, 5.0, 3.0], 1e-3),
        ([0.0; 6], [1e-38, 1e-38, 0.0, 0.0], 1e-3),
        ([1e30, -1e30, 1e30, 1e3, -1e3, 1e3], base.intrinsics, 1e-3),
        ([0.0, 0.0, -5.0, 0.0, 0.0, 0.0], base.intrinsics, 1e-3),
        (base.pose, base.intrinsics, f32::MAX),
        (base.pose, base.intrinsics, f32::MIN_POSITIVE),
    ] {
        let case = WarpCase {
            pose,
            intrinsics,
            params: WarpParams::new(z, s_inv, 8),
            ..base.clone_case()
        };
        let (max, _) = compare(&case.run(), &case.oracle().0);
        assert!(max <= 2, "{pose:?} {intrinsics:?} {s_inv}: {max}");
    }
}

impl WarpCase {
    fn clone_case(&self) -> Self {
        Self {
            shape: self.shape,
            params: self.params,
            scale: self.scale,
            feature: self.feature.clone(),
            inv: self.inv.clone(),
            pose: self.pose,
            intrinsics: self.intrinsics,
        }
    }
}

/// The f32 geometry has a fixed order of operations, no FMA and libm trigonometry, so these bytes
/// are the same on every target: this checksum, taken on x86-64, must hold on AArch64 and
/// Cortex-M too. (If the geometry itself changes on purpose, print and update it.)
#[test]
fn warp_golden_bytes() {
    let mut rng = Rng(0x901d);
    let (h, w, c) = (40, 120, 4);
    let (inv, s_inv) = random_inverse_depth(&mut rng, h * w);
    let case = WarpCase {
        shape: WarpShape::new(h, w, c),
        params: WarpParams::new(3, s_inv, 8),
        scale: 0.1,
        feature: rng.codes_in(h * w * c, -128, 127),
        inv,
        pose: [0.12, -0.03, 0.9, 0.011, -0.024, 0.007],
        intrinsics: kitti_intrinsics(),
    };
    let out = case.run();
    let hash = fnv1a(out.iter().map(|&v| v as u8));
    println!("warp golden checksum: {hash:#018x}");
    assert_eq!(hash, GOLDEN_WARP);
}

const GOLDEN_WARP: u64 = 0x793e_8f7d_c260_d54f;

// ---------------------------------------------------------------------------------------------
// Squared-difference mean

fn sdm_float(r: i8, warped: &[i8], s: f64, s_out: f64, z_out: i32, z_in: i32) -> i32 {
    let rr = s * (r as i32 - z_in) as f64;
    let mean = warped
        .iter()
        .map(|&w| {
            let d = rr - s * (w as i32 - z_in) as f64;
            d * d
        })
        .sum::<f64>()
        / warped.len() as f64;
    quantize_f(mean / s_out + z_out as f64, z_out, 127)
}

fn run_sdm(params: &SquaredDiffMeanParams, r: &[i8], warped: &[Vec<i8>]) -> Vec<i8> {
    let refs: Vec<&[i8]> = warped.iter().map(|v| v.as_slice()).collect();
    let mut out = vec![0i8; r.len()];
    squared_diff_mean_s8(&WarpShape::new(1, r.len(), 1), params, r, &refs, &mut out, &mut []).unwrap();
    out
}

#[test]
fn squared_diff_mean_hand_case() {
    // s = 0.5, K = 2, s_out = 0.5: m = 0.25 / (2 · 0.5) = 0.25 exactly.
    let p = SquaredDiffMeanParams::from_scales(0.5, 2, 0.5, -128).unwrap();
    assert_eq!(p.multiplier, Multiplier::from_real(0.25).unwrap());
    let r = [10i8, 10, -5, 0];
    let w1 = vec![7i8, 10, -5, 1];
    let w2 = vec![13i8, 11, -5, -1];
    // Σ (r − w)² = 18, 1, 0, 2 → · 0.25 = 4.5 → 5 (ties toward +inf), 0.25 → 0, 0, 0.5 → 1.
    assert_eq!(run_sdm(&p, &r, &[w1, w2]), [-123, -128, -128, -127]);
}

#[test]
fn squared_diff_mean_random_against_float() {
    let mut rng = Rng(0xc057);
    let (mut max, mut exact, mut total) = (0, 0usize, 0usize);
    for _ in 0..300 {
        let k = rng.usize(1, MAX_WARPED);
        let n = rng.usize(1, 64);
        let s = rng.real(0.005, 0.2);
        let z_in = rng.int(-128, 127) as i32;
        // Output range between a tenth and the whole of the largest possible cost.
        let s_out = s * s * 65025.0 / 255.0 * rng.real(0.02, 1.0);
        let z_out = rng.int(-128, -100) as i32;
        let p = SquaredDiffMeanParams::from_scales(s, k, s_out, z_out).unwrap();
        // Warped maps near the reference, as in a converged cost, and some far.
        let r = rng.codes_in(n, -128, 127);
        let warped: Vec<Vec<i8>> = (0..k)
            .map(|_| {
                let spread = [8i64, 40, 255][rng.usize(0, 2)];
                r.iter()
                    .map(|&v| (v as i64 + rng.int(-spread, spread)).clamp(-128, 127) as i8)
                    .collect()
            })
            .collect();
        let out = run_sdm(&p, &r, &warped);
        for i in 0..n {
            let col: Vec<i8> = warped.iter().map(|w| w[i]).collect();
            let e = sdm_float(r[i], &col, s, s_out, z_out, z_in);
            let d = (out[i] as i32 - e).abs();
            max = max.max(d);
            exact += (d == 0) as usize;
            total += 1;
        }
    }
    println!(
        "squared diff mean vs f64: {total} values, max |diff| {max}, exact {:.5}",
        exact as f64 / total as f64
    );
    assert!(max <= 1);
}

#[test]
fn squared_diff_mean_extremes() {
    for k in 1..=MAX_WARPED {
        let r = vec![127i8, -128, 0, 127];
        let warped: Vec<Vec<i8>> = (0..k).map(|_| vec![-128i8, 127, 0, 127]).collect();
        // Exactly representable: s = 1, s_out = 65025 / 254, so 255² maps to 254 codes above z_out.
        let s_out = 65025.0 / 254.0;
        let p = SquaredDiffMeanParams::from_scales(1.0, k, s_out, -128).unwrap();
        let out = run_sdm(&p, &r, &warped);
        assert_eq!(out, [126, 126, -128, -128], "K = {k}");
        // A scale too small for the largest cost saturates at 127.
        let p = SquaredDiffMeanParams::from_scales(1.0, k, 1.0, 0).unwrap();
        assert_eq!(run_sdm(&p, &r, &warped), [127, 127, 0, 0], "K = {k}");
        // Against the float semantics at both ends of the int8 range.
        for z_out in [-128, 0, 127] {
            let p = SquaredDiffMeanParams::from_scales(0.1, k, 0.1 * 0.1 * 255.0, z_out).unwrap();
            let out = run_sdm(&p, &r, &warped);
            for i in 0..4 {
                let col: Vec<i8> = warped.iter().map(|w| w[i]).collect();
                let e = sdm_float(r[i], &col, 0.1, 0.1 * 0.1 * 255.0, z_out, 0);
                assert!(
                    (out[i] as i32 - e).abs() <= 1,
                    "K {k}, z_out {z_out}, {i}: {} vs {e}",
                    out[i]
                );
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Pose mean, pose map, pose update

#[test]
fn pose_mean_hand_case() {
    // 2 x 2 map, s = 0.5, z = 10.
    let shape = GridShape::new(2, 2);
    let p = PoseMapParams::new(0.5, 10);
    #[rustfmt::skip]
    let map: [i8; 24] = [
        10, 10, 13, 0, 10, 127,
        12, 10, 13, 0, 10, 127,
        14, 10, 14, 0, 10, -128,
        16, 10, 14, 0, 11, -128,
    ];
    let mut out = [9.0f32; 6];
    pose_mean_s8(&shape, &p, &map, &mut out, &mut []).unwrap();
    // Channel 0: (52 − 40) / 4 = 3 codes = 1.5. Channel 2: 54 − 40 → 3.5 codes = 1.75.
    // Channel 3: −10 codes = −5, ×0.01. Channel 4: 0.25 codes = 0.125, ×0.01.
    // Channel 5: (−2 − 40) / 4 = −10.5 codes = −5.25, ×0.01.
    let rot = |v: f32| v * POSE_ROTATION_SCALE;
    assert_eq!(out, [1.5, 0.0, 1.75, rot(-5.0), rot(0.125), rot(-5.25)]);
}

#[test]
fn pose_to_map_hand_case() {
    let shape = GridShape::new(2, 3);
    let p = PoseMapParams::new(0.5, 5);
    // 1.25 / 0.5 = 2.5 → 3 and −2.5 → −3: half away from zero (as the converter quantizes).
    let pose = [1.25, -1.25, 0.0, 1000.0, f32::NAN, f32::NEG_INFINITY];
    let mut out = vec![0i8; 36];
    pose_to_map_s8(&shape, &p, &pose, &mut out, &mut []).unwrap();
    for px in out.chunks(POSE_CHANNELS) {
        assert_eq!(px, [8, 2, 5, 127, 5, -128]);
    }
    assert_eq!(p.quantize(f32::INFINITY), 127);
    assert_eq!(p.quantize(-0.2), 5);
}

#[test]
fn pose_round_trip_and_float() {
    let mut rng = Rng(0x9053);
    let (mut max_t, mut max_r, mut max_rel) = (0.0f64, 0.0f64, 0.0f64);
    for _ in 0..500 {
        let shape = GridShape::new(rng.usize(1, 40), rng.usize(1, 120));
        let s = rng.real(1e-3, 0.02) as f32;
        let z = rng.int(-20, 20) as i32;
        let p = PoseMapParams::new(s, z);
        let pose: [f32; 6] = core::array::from_fn(|_| rng.real(-0.9, 0.9) as f32 * s * 100.0);
        let mut map = vec![0i8; shape.pose_map_len().unwrap()];
        pose_to_map_s8(&shape, &p, &pose, &mut map, &mut []).unwrap();
        let mut mean = [0.0f32; 6];
        pose_mean_s8(&shape, &p, &map, &mut mean, &mut []).unwrap();
        for c in 0..6 {
            // Within half a step of the pose (plus f32 rounding); rotation ×0.01.
            let (got, want, step) = if c < 3 {
                (mean[c] as f64, pose[c] as f64, s as f64)
            } else {
                (mean[c] as f64 / 0.01, pose[c] as f64, s as f64)
            };
            let err = (got - want).abs() / step;
            if c < 3 {
                max_t = max_t.max(err);
            } else {
                max_r = max_r.max(err);
            }
            assert!(err <= 0.5 + 1e-4, "channel {c}: {got} vs {want}, step {step}");
        }

        // A random map against the float semantics (f64 mean of dequantized values).
        let map = rng.codes_in(shape.pose_map_len().unwrap(), -128, 127);
        pose_mean_s8(&shape, &p, &map, &mut mean, &mut []).unwrap();
        let n = (shape.height * shape.width) as f64;
        for (c, &got) in mean.iter().enumerate() {
            let m: f64 = map
                .iter()
                .skip(c)
                .step_by(6)
                .map(|&q| s as f64 * (q as i32 - z) as f64)
                .sum::<f64>()
                / n;
            let m = if c >= 3 { m * 0.01 } else { m };
            let rel = (got as f64 - m).abs() / (m.abs() + s as f64 * 1e-3);
            max_rel = max_rel.max(rel);
            assert!(rel < 1e-6, "channel {c}: {got} vs {m}");
        }
    }
    println!(
        "pose round trip: max error {max_t:.4} step (translation), {max_r:.4} step (rotation); \
         pose mean vs f64: max relative error {max_rel:.2e}"
    );
}

#[test]
fn pose_update_adds() {
    let a = [1.0f32, -2.0, 0.5, 0.01, 0.0, -0.03];
    let d = [0.25f32, 2.0, -0.5, 0.001, 1e-8, 0.03];
    assert_eq!(add_pose(&a, &d), [1.25, 0.0, 0.0, 0.01 + 0.001, 1e-8, 0.0]);
}

// ---------------------------------------------------------------------------------------------
// Output conversion

#[test]
fn inverse_depth_output_rule() {
    let s = 1.0 / 4096.0;
    let input = [4096i16, 0, -5, 1, 32767, -32768, 2048];
    let (mut inv, mut depth) = ([7.0f32; 7], [7.0f32; 7]);
    inverse_depth_to_output(
        &GridShape::new(1, 7),
        &InverseDepthParams::new(s),
        &input,
        &mut inv,
        &mut depth,
        &mut [],
    )
    .unwrap();
    assert_eq!(inv, [1.0, 0.0, -5.0 * s, s, 32767.0 * s, -8.0, 0.5]);
    assert_eq!(depth, [1.0, 0.0, 0.0, 4096.0, 1.0 / (32767.0 * s), 0.0, 2.0]);
    // Below 1e-6 the depth is clamped at 1e6.
    let (mut inv, mut depth) = ([0.0f32; 2], [0.0f32; 2]);
    inverse_depth_to_output(
        &GridShape::new(2, 1),
        &InverseDepthParams::new(1e-9),
        &[1, 1000],
        &mut inv,
        &mut depth,
        &mut [],
    )
    .unwrap();
    assert_eq!(depth, [1e6, 1e6]);
    assert_eq!(depth[1], depth_from_inverse(inv[1]));
}

// ---------------------------------------------------------------------------------------------
// Error paths: Err, never a panic, output untouched

#[test]
fn warp_error_paths() {
    let shape = WarpShape::new(3, 4, 2);
    let params = WarpParams::new(0, 1e-3, 8);
    let feature = vec![1i8; 24];
    let inv = vec![100i16; 12];
    let pose = [0.0f32; 6];
    let k = [10.0f32, 10.0, 5.0, 3.0];
    let call = |shape: WarpShape, params: WarpParams, feature: &[i8], inv: &[i16], out_len: usize| {
        let mut out = vec![42i8; out_len];
        let r = warp_s8(&shape, &params, feature, inv, &pose, &k, &mut out, &mut []);
        assert!(r.is_ok() || out.iter().all(|&v| v == 42), "output written on error");
        r
    };
    assert!(call(shape, params, &feature, &inv, 24).is_ok());
    assert_eq!(
        call(shape, params, &feature[..23], &inv, 24),
        Err(KernelError::BufferLength {
            buffer: Buffer::Input,
            expected: 24,
            actual: 23
        })
    );
    assert_eq!(
        call(shape, params, &feature, &inv[..11], 24),
        Err(KernelError::BufferLength {
            buffer: Buffer::InputB,
            expected: 12,
            actual: 11
        })
    );
    assert_eq!(
        call(shape, params, &feature, &inv, 25),
        Err(KernelError::BufferLength {
            buffer: Buffer::Output,
            expected: 24,
            actual: 25
        })
    );
    for (s, dim) in [
        (WarpShape::new(0, 4, 2), Dim::InputHeight),
        (WarpShape::new(3, 0, 2), Dim::InputWidth),
        (WarpShape::new(3, 4, 0), Dim::InputChannels),
    ] {
        assert_eq!(call(s, params, &[], &[], 0), Err(KernelError::ZeroDimension(dim)));
    }
    let big = WarpShape::new(MAX_WARP_DIM + 1, 1, 1);
    let n = MAX_WARP_DIM + 1;
    assert_eq!(
        call(big, params, &vec![0; n], &vec![0; n], n),
        Err(KernelError::DimensionTooLarge {
            dim: Dim::InputHeight,
            max: MAX_WARP_DIM
        })
    );
    assert_eq!(
        call(WarpShape::new(1, usize::MAX, 2), params, &[], &[], 0),
        Err(KernelError::DimensionTooLarge {
            dim: Dim::InputWidth,
            max: MAX_WARP_DIM
        })
    );
    assert_eq!(
        call(shape, WarpParams::new(128, 1e-3, 8), &feature, &inv, 24),
        Err(KernelError::ZeroPointOutOfRange {
            operand: Operand::Input,
            value: 128
        })
    );
    for s in [0.0, -1.0, f32::NAN, f32::INFINITY] {
        assert_eq!(
            call(shape, WarpParams::new(0, s, 8), &feature, &inv, 24),
            Err(KernelError::InvalidScale(Operand::InputB))
        );
    }
    assert_eq!(
        call(shape, WarpParams::new(0, 1e-3, 0), &feature, &inv, 24),
        Err(KernelError::ZeroDimension(Dim::StrideHeight))
    );
}

#[test]
fn squared_diff_mean_error_paths() {
    let shape = WarpShape::new(2, 2, 1);
    let p = SquaredDiffMeanParams::from_scales(0.1, 2, 0.01, -128).unwrap();
    let r = [0i8; 4];
    let w = [0i8; 4];
    let call = |shape: WarpShape, p: SquaredDiffMeanParams, r: &[i8], warped: &[&[i8]], out_len: usize| {
        let mut out = vec![42i8; out_len];
        let res = squared_diff_mean_s8(&shape, &p, r, warped, &mut out, &mut []);
        assert!(res.is_ok() || out.iter().all(|&v| v == 42), "output written on error");
        res
    };
    assert!(call(shape, p, &r, &[&w, &w], 4).is_ok());
    assert_eq!(
        call(shape, p, &r, &[], 4),
        Err(KernelError::InputCount {
            count: 0,
            max: MAX_WARPED
        })
    );
    let nine: Vec<&[i8]> = vec![&w; MAX_WARPED + 1];
    assert_eq!(
        call(shape, p, &r, &nine, 4),
        Err(KernelError::InputCount {
            count: MAX_WARPED + 1,
            max: MAX_WARPED
        })
    );
    assert_eq!(
        call(shape, p, &r, &[&w, &w[..3]], 4),
        Err(KernelError::BufferLength {
            buffer: Buffer::InputB,
            expected: 4,
            actual: 3
        })
    );
    assert_eq!(
        call(shape, p, &r[..3], &[&w], 4),
        Err(KernelError::BufferLength {
            buffer: Buffer::Input,
            expected: 4,
            actual: 3
        })
    );
    assert_eq!(
        call(shape, p, &r, &[&w], 3),
        Err(KernelError::BufferLength {
            buffer: Buffer::Output,
            expected: 4,
            actual: 3
        })
    );
    assert_eq!(
        call(WarpShape::new(2, 2, 0), p, &r, &[&w], 4),
        Err(KernelError::ZeroDimension(Dim::InputChannels))
    );
    let bad = SquaredDiffMeanParams {
        output_zero_point: -129,
        ..p
    };
    assert_eq!(
        call(shape, bad, &r, &[&w], 4),
        Err(KernelError::ZeroPointOutOfRange {
            operand: Operand::Output,
            value: -129
        })
    );
    let bad = SquaredDiffMeanParams {
        multiplier: Multiplier { mantissa: 7, shift: 0 },
        ..p
    };
    assert_eq!(
        call(shape, bad, &r, &[&w], 4),
        Err(KernelError::InvalidMultiplier {
            operand: Operand::Output,
            index: 0
        })
    );
    // Offline builder.
    assert!(matches!(
        SquaredDiffMeanParams::from_scales(0.1, 0, 0.01, 0),
        Err(MultiplierError::NotFiniteOrNegative(_))
    ));
    assert!(matches!(
        SquaredDiffMeanParams::from_scales(f64::NAN, 1, 0.01, 0),
        Err(MultiplierError::NotFiniteOrNegative(_))
    ));
    assert!(matches!(
        SquaredDiffMeanParams::from_scales(1e6, 1, 1e-6, 0),
        Err(MultiplierError::TooLarge(_))
    ));
}

#[test]
fn pose_and_output_error_paths() {
    let shape = GridShape::new(2, 3);
    let p = PoseMapParams::new(0.01, 0);
    let map = [0i8; 36];

    let mut mean = [7.0f32; 6];
    assert_eq!(
        pose_mean_s8(&shape, &p, &map[..35], &mut mean, &mut []),
        Err(KernelError::BufferLength {
            buffer: Buffer::Input,
            expected: 36,
            actual: 35
        })
    );
    assert_eq!(
        pose_mean_s8(&GridShape::new(0, 3), &p, &[], &mut mean, &mut []),
        Err(KernelError::ZeroDimension(Dim::InputHeight))
    );
    assert_eq!(
        pose_mean_s8(&shape, &PoseMapParams::new(f32::NAN, 0), &map, &mut mean, &mut []),
        Err(KernelError::InvalidScale(Operand::Input))
    );
    assert_eq!(
        pose_mean_s8(&shape, &PoseMapParams::new(0.01, 200), &map, &mut mean, &mut []),
        Err(KernelError::ZeroPointOutOfRange {
            operand: Operand::Input,
            value: 200
        })
    );
    assert_eq!(mean, [7.0; 6], "output written on error");

    let mut out = [42i8; 37];
    assert_eq!(
        pose_to_map_s8(&shape, &p, &[0.0; 6], &mut out, &mut []),
        Err(KernelError::BufferLength {
            buffer: Buffer::Output,
            expected: 36,
            actual: 37
        })
    );
    assert_eq!(
        pose_to_map_s8(
            &shape,
            &PoseMapParams::new(-0.01, 0),
            &[0.0; 6],
            &mut out[..36],
            &mut []
        ),
        Err(KernelError::InvalidScale(Operand::Output))
    );
    assert_eq!(
        pose_to_map_s8(&GridShape::new(2, 0), &p, &[0.0; 6], &mut out[..0], &mut []),
        Err(KernelError::ZeroDimension(Dim::InputWidth))
    );
    assert!(out.iter().all(|&v| v == 42), "output written on error");

    let (mut inv, mut depth) = ([7.0f32; 6], [7.0f32; 6]);
    let ip = InverseDepthParams::new(1e-3);
    let q = [1i16; 6];
    assert_eq!(
        inverse_depth_to_output(&shape, &ip, &q[..5], &mut inv, &mut depth, &mut []),
        Err(KernelError::BufferLength {
            buffer: Buffer::Input,
            expected: 6,
            actual: 5
        })
    );
    assert_eq!(
        inverse_depth_to_output(&shape, &ip, &q, &mut inv[..5], &mut depth, &mut []),
        Err(KernelError::BufferLength {
            buffer: Buffer::Output,
            expected: 6,
            actual: 5
        })
    );
    assert_eq!(
        inverse_depth_to_output(&shape, &ip, &q, &mut inv, &mut depth[..5], &mut []),
        Err(KernelError::BufferLength {
            buffer: Buffer::OutputB,
            expected: 6,
            actual: 5
        })
    );
    assert_eq!(
        inverse_depth_to_output(&shape, &InverseDepthParams::new(0.0), &q, &mut inv, &mut depth, &mut []),
        Err(KernelError::InvalidScale(Operand::Input))
    );
    assert_eq!((inv, depth), ([7.0; 6], [7.0; 6]), "output written on error");
}

#[test]
fn errors_display() {
    for e in [
        KernelError::InvalidScale(Operand::InputB),
        KernelError::InputCount { count: 9, max: 8 },
        KernelError::DimensionTooLarge {
            dim: Dim::InputWidth,
            max: MAX_WARP_DIM,
        },
        KernelError::BufferLength {
            buffer: Buffer::OutputB,
            expected: 1,
            actual: 2,
        },
    ] {
        assert!(!e.to_string().is_empty());
        println!("{e}");
    }
}
