//! The cases of `tests/paths/warp.rs` (the `warp_s8` and `squared_diff_mean_s8` part kernels):
//! the case structs, their generators and strategies, and the checks of every path's parts
//! against the reference's full call, byte for byte, and of the errors of bad calls.

use core::ops::Range;

use ctadepth_runtime::kernels::path::Kernels;
use ctadepth_runtime::kernels::reference::warp::{
    squared_diff_mean_s8, warp_s8, SquaredDiffMeanParams, WarpParams, WarpShape, MAX_WARPED,
};
use ctadepth_runtime::kernels::{Buffer, Dim, KernelError, Operand};
use ctadepth_runtime::quant::Multiplier;
use proptest::prelude::*;

use super::paths::{buffer_len, check_paths, part_range, refuses};
use super::rng::{channels, codes_strategy, cuts, zero_point, Codes, Rng};

// ---------------------------------------------------------------------------------------------
// Warp

#[derive(Debug)]
pub struct WarpCase {
    pub shape: WarpShape,
    pub params: WarpParams,
    pub feature: Vec<i8>,
    pub inverse_depth: Vec<i16>,
    pub pose: [f32; 6],
    pub intrinsics: [f32; 4],
    pub cuts: Vec<usize>,
}

/// How the pose and depth are drawn.
#[derive(Clone, Copy, Debug)]
pub enum Geometry {
    /// Small motion, plausible depths: most samples inside, some across the border.
    Plausible,
    /// Large motion: many samples outside or on the border.
    Large,
    /// The identity pose: samples near the pixel itself (fractions near 0).
    Identity,
    /// Anything: random i16 depths (negative, zero, extreme), large poses, NaN or infinite values.
    Wild,
}

pub fn geometry() -> impl Strategy<Value = Geometry> {
    prop_oneof![
        4 => Just(Geometry::Plausible),
        2 => Just(Geometry::Large),
        1 => Just(Geometry::Identity),
        2 => Just(Geometry::Wild),
    ]
}

pub fn warp_case() -> impl Strategy<Value = WarpCase> {
    (
        (1usize..=12, 1usize..=12, channels()),
        (
            zero_point(),
            codes_strategy(&[Codes::Few, Codes::Near]),
            geometry(),
            any::<u64>(),
        ),
        cuts(),
    )
        .prop_map(|((h, w, c), (z, how, geo, seed), cuts)| {
            let mut rng = Rng::new(seed);
            let stride = rng.pick(&[1u32, 2, 4, 8]);
            let s = stride as f32;
            let (wi, hi) = (w as f32 * s, h as f32 * s);
            let mut intrinsics = [
                wi * rng.real(0.5, 2.0) as f32,
                hi * rng.real(0.5, 2.0) as f32,
                wi * rng.real(0.3, 0.7) as f32,
                hi * rng.real(0.3, 0.7) as f32,
            ];
            let scale = 2f32.powf(rng.real(-14.0, -6.0) as f32);
            let mut pose = [0f32; 6];
            let (t, r) = match geo {
                Geometry::Plausible => (0.2, 0.05),
                Geometry::Large => (3.0, 0.8),
                Geometry::Identity => (0.0, 0.0),
                Geometry::Wild => (50.0, 4.0),
            };
            for (i, p) in pose.iter_mut().enumerate() {
                let a = if i < 3 { t } else { r };
                *p = rng.real(-a, a.max(1e-9)) as f32;
            }
            let inverse_depth: Vec<i16> = (0..h * w)
                .map(|_| match geo {
                    Geometry::Wild => rng.next() as i16,
                    _ => {
                        // real inverse depth in [0.02, 2]
                        let inv = rng.real(0.02, 2.0) as f32;
                        (inv / scale).min(32767.0) as i16
                    }
                })
                .collect();
            if let Geometry::Wild = geo {
                match rng.int(0, 6) {
                    0 => pose[rng.int(0, 5) as usize] = f32::NAN,
                    1 => pose[rng.int(0, 5) as usize] = f32::INFINITY,
                    2 => intrinsics[rng.int(0, 1) as usize] = 0.0,
                    3 => intrinsics[rng.int(0, 3) as usize] = f32::NAN,
                    _ => {}
                }
            }
            WarpCase {
                shape: WarpShape::new(h, w, c),
                params: WarpParams::new(z, scale, stride),
                feature: rng.codes8(h * w * c, how),
                inverse_depth,
                pose,
                intrinsics,
                cuts,
            }
        })
}

/// Every path's parts against the reference's full warp of `case`.
pub fn check_warp(case: &WarpCase, paths: &[Kernels]) {
    let WarpShape {
        height: h,
        width: w,
        channels: c,
    } = case.shape;
    let mut full = vec![0i8; h * w * c];
    let (s, p) = (&case.shape, &case.params);
    let (f, d, pose, k) = (&case.feature, &case.inverse_depth, &case.pose, &case.intrinsics);
    warp_s8(s, p, f, d, pose, k, &mut full, &mut []).unwrap();
    check_paths("warp", paths, (h * w, c), &[&case.cuts], &full, |path, r, o| {
        (path.table().warp_s8)(s, p, f, d, pose, k, r, o, &mut [])
    });
}

/// A network-sized map (tiny preset feature grid) with plausible and large motion.
pub fn check_warp_network_sized(paths: &[Kernels]) {
    let mut rng = Rng::new(11);
    for (h, w, c, t) in [(12, 36, 32, 0.1f64), (12, 36, 128, 1.0), (40, 120, 64, 0.3)] {
        let feature = rng.codes8(h * w * c, Codes::Random);
        let scale = 2f32.powi(-10);
        let inverse_depth = (0..h * w)
            .map(|_| (rng.real(0.05, 1.0) as f32 / scale) as i16)
            .collect();
        let pose = core::array::from_fn(|i| rng.real(-t, t) as f32 * if i < 3 { 1.0 } else { 0.2 });
        let case = WarpCase {
            shape: WarpShape::new(h, w, c),
            params: WarpParams::new(rng.int(-128, 127) as i32, scale, 8),
            feature,
            inverse_depth,
            pose,
            intrinsics: [
                (w * 8) as f32 * 0.9,
                (h * 8) as f32 * 1.1,
                (w * 4) as f32,
                (h * 4) as f32,
            ],
            cuts: vec![rng.next() as usize],
        };
        check_warp(&case, paths);
    }
}

// ---------------------------------------------------------------------------------------------
// Squared-difference mean

#[derive(Debug)]
pub struct SdmCase {
    pub shape: WarpShape,
    pub params: SquaredDiffMeanParams,
    pub reference: Vec<i8>,
    pub warped: Vec<Vec<i8>>,
    pub cuts: Vec<usize>,
}

/// A valid multiplier: realistic (`s² / (K s_out)`), or anywhere in the valid range.
pub fn sdm_multiplier() -> impl Strategy<Value = Multiplier> {
    prop_oneof![
        1 => Just(Multiplier { mantissa: 0, shift: 0 }),
        1 => Just(Multiplier { mantissa: i32::MAX, shift: 30 }),
        1 => Just(Multiplier { mantissa: 1 << 30, shift: -31 }),
        3 => (-14.0f64..-2.0).prop_map(|e| Multiplier::from_real(2f64.powf(e)).unwrap()),
        4 => ((1i32 << 30)..=i32::MAX, -31i32..=30).prop_map(|(mantissa, shift)| Multiplier { mantissa, shift }),
    ]
}

pub fn sdm_case() -> impl Strategy<Value = SdmCase> {
    (
        (1usize..=9, 1usize..=9, channels()),
        (1usize..=MAX_WARPED, sdm_multiplier(), zero_point()),
        (
            codes_strategy(&[Codes::Few, Codes::Near]),
            codes_strategy(&[Codes::Few, Codes::Near]),
            any::<u64>(),
        ),
        cuts(),
    )
        .prop_map(|((h, w, c), (k, multiplier, z_out), (hr, hw, seed), cuts)| {
            let mut rng = Rng::new(seed);
            let n = h * w * c;
            SdmCase {
                shape: WarpShape::new(h, w, c),
                params: SquaredDiffMeanParams {
                    multiplier,
                    output_zero_point: z_out,
                },
                reference: rng.codes8(n, hr),
                warped: (0..k).map(|_| rng.codes8(n, hw)).collect(),
                cuts,
            }
        })
}

/// Every path's parts against the reference's full squared-difference mean of `case`.
pub fn check_sdm(case: &SdmCase, paths: &[Kernels]) {
    let WarpShape {
        height: h,
        width: w,
        channels: c,
    } = case.shape;
    let warped: Vec<&[i8]> = case.warped.iter().map(|v| v.as_slice()).collect();
    let (s, p, r) = (&case.shape, &case.params, &case.reference);
    let mut full = vec![0i8; h * w * c];
    squared_diff_mean_s8(s, p, r, &warped, &mut full, &mut []).unwrap();
    check_paths(
        "squared_diff_mean",
        paths,
        (h * w, c),
        &[&case.cuts],
        &full,
        |k, rg, o| (k.table().squared_diff_mean_s8)(s, p, r, &warped, rg, o, &mut []),
    );
}

// ---------------------------------------------------------------------------------------------
// Errors

/// Every path's warp and squared-difference-mean parts give the exact error of a bad call and
/// leave the output untouched.
pub fn check_warp_and_sdm_errors(paths: &[Kernels]) {
    let ws = WarpShape::new(3, 4, 5);
    let wp = WarpParams::new(0, 0.01, 8);
    let f = vec![0i8; 60];
    let d = vec![0i16; 12];
    let (pose, intr) = ([0f32; 6], [8f32, 8.0, 16.0, 12.0]);
    type WarpArgs<'a> = (
        WarpShape,
        WarpParams,
        &'a [i8],
        &'a [i16],
        Range<usize>,
        usize,
        KernelError,
    );
    let warp_cases: Vec<WarpArgs> = vec![
        (
            WarpShape::new(3, 0, 5),
            wp,
            &f,
            &d,
            0..0,
            0,
            KernelError::ZeroDimension(Dim::InputWidth),
        ),
        (ws, wp, &f[..59], &d, 0..12, 60, buffer_len(Buffer::Input, 60, 59)),
        (ws, wp, &f, &d[..11], 0..12, 60, buffer_len(Buffer::InputB, 12, 11)),
        (ws, wp, &f, &d, 5..13, 40, part_range(5, 13, 12)),
        (ws, wp, &f, &d, Range { start: 5, end: 3 }, 0, part_range(5, 3, 12)),
        (ws, wp, &f, &d, 5..7, 11, buffer_len(Buffer::Output, 10, 11)),
        (
            ws,
            WarpParams::new(0, -1.0, 8),
            &f,
            &d,
            5..7,
            10,
            KernelError::InvalidScale(Operand::InputB),
        ),
        (
            ws,
            WarpParams::new(0, 1.0, 0),
            &f,
            &d,
            5..7,
            10,
            KernelError::ZeroDimension(Dim::StrideHeight),
        ),
    ];
    for (s, p, f, d, r, n, want) in warp_cases {
        refuses("warp", paths, want, (n, 0x33i8), |k, o| {
            (k.table().warp_s8)(&s, &p, f, d, &pose, &intr, r.clone(), o, &mut [])
        });
    }

    let sp = SquaredDiffMeanParams {
        multiplier: Multiplier {
            mantissa: 1 << 30,
            shift: -3,
        },
        output_zero_point: 0,
    };
    let r = vec![0i8; 60];
    let w1: Vec<&[i8]> = vec![&r, &r];
    let w_short: Vec<&[i8]> = vec![&r, &r[..59]];
    let w_none: Vec<&[i8]> = vec![];
    type SdmArgs<'a> = (
        SquaredDiffMeanParams,
        &'a [i8],
        &'a [&'a [i8]],
        Range<usize>,
        usize,
        KernelError,
    );
    let sdm_cases: Vec<SdmArgs> = vec![
        (
            sp,
            &r,
            &w_none,
            0..12,
            60,
            KernelError::InputCount {
                count: 0,
                max: MAX_WARPED,
            },
        ),
        (sp, &r[..59], &w1, 0..12, 60, buffer_len(Buffer::Input, 60, 59)),
        (sp, &r, &w_short, 0..12, 60, buffer_len(Buffer::InputB, 60, 59)),
        (sp, &r, &w1, 0..13, 65, part_range(0, 13, 12)),
        (sp, &r, &w1, 2..4, 9, buffer_len(Buffer::Output, 10, 9)),
        (
            SquaredDiffMeanParams {
                multiplier: Multiplier { mantissa: 5, shift: 0 },
                ..sp
            },
            &r,
            &w1,
            2..4,
            10,
            KernelError::InvalidMultiplier {
                operand: Operand::Output,
                index: 0,
            },
        ),
    ];
    for (p, rf, wk, rg, n, want) in sdm_cases {
        refuses("squared_diff_mean", paths, want, (n, 0x33i8), |k, o| {
            (k.table().squared_diff_mean_s8)(&ws, &p, rf, wk, rg.clone(), o, &mut [])
        });
    }
}
