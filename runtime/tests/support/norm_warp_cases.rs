//! The arch-neutral half of `tests/x86_norm_warp.rs` and `tests/aarch64_norm_warp.rs`: the case
//! structs, generators and strategies of LayerNorm, warp, squared-difference mean, bilinear
//! resize, pixel shuffle and convex upsampling, and the checks that run the scalar reference (full
//! kernels against their part variants) and a fast path (AVX2, NEON) against it, byte for byte.
//! A test file implements [`NormWarpKernels`] for its CPU token and calls the check functions
//! with `Some(token)`, or with `None` where the CPU lacks the path (the reference-only checks
//! still run).
#![allow(dead_code)]

use core::ops::Range;

use ctadepth_runtime::kernels::reference::attention::{
    build_convex_exp_table, convex_upsample_s16, convex_upsample_s16_part, ConvexUpsampleParams, ConvexUpsampleShape,
    CONVEX_EXP_LEN,
};
use ctadepth_runtime::kernels::reference::movement::{
    pixel_shuffle_s8, pixel_shuffle_s8_part, resize_bilinear_s8, resize_bilinear_s8_part, PixelShuffleShape,
    ResampleShape,
};
use ctadepth_runtime::kernels::reference::norm::{
    inverse_std, layer_norm_s8, layer_norm_s8_part, mul_multipliers, LayerNormShape, NormChannel, NormParams,
    GAMMA_MAX_SHIFT,
};
use ctadepth_runtime::kernels::reference::warp::{
    squared_diff_mean_s8, squared_diff_mean_s8_part, warp_s8, warp_s8_part, SquaredDiffMeanParams, WarpParams,
    WarpShape, MAX_WARPED,
};
use ctadepth_runtime::kernels::{KernelError, OutputRange};
use ctadepth_runtime::quant::Multiplier;
use proptest::prelude::*;

// ---------------------------------------------------------------------------------------------
// The fast path under test

/// The part kernels of one fast path, called with its CPU token (`self`); the arguments are
/// those of the reference `*_part` kernels.
pub trait NormWarpKernels: Copy {
    /// The path's name in failure messages (`"avx2"`, `"neon"`).
    const NAME: &'static str;

    fn layer_norm(
        self,
        shape: &LayerNormShape,
        params: &NormParams<'_>,
        input: &[i8],
        tokens: Range<usize>,
        out_part: &mut [i8],
        scratch: &mut [u8],
    ) -> Result<(), KernelError>;

    #[allow(clippy::too_many_arguments)]
    fn warp(
        self,
        shape: &WarpShape,
        params: &WarpParams,
        feature: &[i8],
        inverse_depth: &[i16],
        pose: &[f32; 6],
        intrinsics: &[f32; 4],
        pixels: Range<usize>,
        out_part: &mut [i8],
        scratch: &mut [u8],
    ) -> Result<(), KernelError>;

    #[allow(clippy::too_many_arguments)]
    fn squared_diff_mean(
        self,
        shape: &WarpShape,
        params: &SquaredDiffMeanParams,
        reference: &[i8],
        warped: &[&[i8]],
        pixels: Range<usize>,
        out_part: &mut [i8],
        scratch: &mut [u8],
    ) -> Result<(), KernelError>;

    fn resize_bilinear(
        self,
        shape: &ResampleShape,
        input: &[i8],
        rows: Range<usize>,
        out_part: &mut [i8],
        scratch: &mut [u8],
    ) -> Result<(), KernelError>;

    fn pixel_shuffle(
        self,
        shape: &PixelShuffleShape,
        input: &[i8],
        rows: Range<usize>,
        out_part: &mut [i8],
        scratch: &mut [u8],
    ) -> Result<(), KernelError>;

    #[allow(clippy::too_many_arguments)]
    fn convex_upsample(
        self,
        shape: &ConvexUpsampleShape,
        params: &ConvexUpsampleParams<'_>,
        mask: &[i8],
        inv: &[i16],
        rows: Range<usize>,
        out_part: &mut [i16],
        scratch: &mut [u8],
    ) -> Result<(), KernelError>;
}

/// `impl NormWarpKernels for $token` by forwarding each method to a fast part kernel that takes
/// the token first and then the reference part kernel's arguments, e.g.
/// `impl_norm_warp_kernels!(Avx2, "avx2", layer_norm_s8_part_avx2, warp_s8_part_avx2, ...)` in
/// the order of the trait (LayerNorm, warp, squared-difference mean, resize, pixel shuffle,
/// convex upsampling). Unused in the test binaries of other families.
#[allow(unused_macros)]
macro_rules! impl_norm_warp_kernels {
    (
        $token:ty,
        $name:literal,
        $layer_norm:path,
        $warp:path,
        $sdm:path,
        $resize:path,
        $shuffle:path,
        $convex:path $(,)?
    ) => {
        impl $crate::support::norm_warp_cases::NormWarpKernels for $token {
            const NAME: &'static str = $name;

            fn layer_norm(
                self,
                shape: &::ctadepth_runtime::kernels::reference::norm::LayerNormShape,
                params: &::ctadepth_runtime::kernels::reference::norm::NormParams<'_>,
                input: &[i8],
                tokens: ::core::ops::Range<usize>,
                out_part: &mut [i8],
                scratch: &mut [u8],
            ) -> Result<(), ::ctadepth_runtime::kernels::KernelError> {
                $layer_norm(self, shape, params, input, tokens, out_part, scratch)
            }

            fn warp(
                self,
                shape: &::ctadepth_runtime::kernels::reference::warp::WarpShape,
                params: &::ctadepth_runtime::kernels::reference::warp::WarpParams,
                feature: &[i8],
                inverse_depth: &[i16],
                pose: &[f32; 6],
                intrinsics: &[f32; 4],
                pixels: ::core::ops::Range<usize>,
                out_part: &mut [i8],
                scratch: &mut [u8],
            ) -> Result<(), ::ctadepth_runtime::kernels::KernelError> {
                $warp(
                    self,
                    shape,
                    params,
                    feature,
                    inverse_depth,
                    pose,
                    intrinsics,
                    pixels,
                    out_part,
                    scratch,
                )
            }

            fn squared_diff_mean(
                self,
                shape: &::ctadepth_runtime::kernels::reference::warp::WarpShape,
                params: &::ctadepth_runtime::kernels::reference::warp::SquaredDiffMeanParams,
                reference: &[i8],
                warped: &[&[i8]],
                pixels: ::core::ops::Range<usize>,
                out_part: &mut [i8],
                scratch: &mut [u8],
            ) -> Result<(), ::ctadepth_runtime::kernels::KernelError> {
                $sdm(self, shape, params, reference, warped, pixels, out_part, scratch)
            }

            fn resize_bilinear(
                self,
                shape: &::ctadepth_runtime::kernels::reference::movement::ResampleShape,
                input: &[i8],
                rows: ::core::ops::Range<usize>,
                out_part: &mut [i8],
                scratch: &mut [u8],
            ) -> Result<(), ::ctadepth_runtime::kernels::KernelError> {
                $resize(self, shape, input, rows, out_part, scratch)
            }

            fn pixel_shuffle(
                self,
                shape: &::ctadepth_runtime::kernels::reference::movement::PixelShuffleShape,
                input: &[i8],
                rows: ::core::ops::Range<usize>,
                out_part: &mut [i8],
                scratch: &mut [u8],
            ) -> Result<(), ::ctadepth_runtime::kernels::KernelError> {
                $shuffle(self, shape, input, rows, out_part, scratch)
            }

            fn convex_upsample(
                self,
                shape: &::ctadepth_runtime::kernels::reference::attention::ConvexUpsampleShape,
                params: &::ctadepth_runtime::kernels::reference::attention::ConvexUpsampleParams<'_>,
                mask: &[i8],
                inv: &[i16],
                rows: ::core::ops::Range<usize>,
                out_part: &mut [i16],
                scratch: &mut [u8],
            ) -> Result<(), ::ctadepth_runtime::kernels::KernelError> {
                $convex(self, shape, params, mask, inv, rows, out_part, scratch)
            }
        }
    };
}
#[allow(unused_imports)]
pub(crate) use impl_norm_warp_kernels;

// ---------------------------------------------------------------------------------------------
// Helpers

/// xorshift64 seeded by proptest: the bulk data of a case.
struct Rng(u64);

impl Rng {
    fn new(seed: u64) -> Self {
        Self(seed | 1)
    }
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    /// Uniform in `[lo, hi]`.
    fn int(&mut self, lo: i64, hi: i64) -> i64 {
        lo + (self.next() % (hi - lo + 1) as u64) as i64
    }
    /// Uniform in `[lo, hi)`.
    fn real(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * ((self.next() >> 11) as f64 / (1u64 << 53) as f64)
    }
    fn pick<T: Copy>(&mut self, xs: &[T]) -> T {
        xs[(self.next() % xs.len() as u64) as usize]
    }
}

/// How the int8 codes of a tensor are drawn.
#[derive(Clone, Copy, Debug)]
enum Codes {
    Random,
    AllMin,
    AllMax,
    /// Only -128 and 127.
    Ends,
    /// A few distinct values (constant runs, e.g. constant LayerNorm tokens).
    Few,
    /// Near a value: small differences.
    Near,
}

fn codes(rng: &mut Rng, len: usize, how: Codes) -> Vec<i8> {
    let base = rng.int(-128, 127);
    (0..len)
        .map(|_| match how {
            Codes::Random => rng.int(-128, 127) as i8,
            Codes::AllMin => -128,
            Codes::AllMax => 127,
            Codes::Ends => {
                if rng.next() & 1 == 0 {
                    -128
                } else {
                    127
                }
            }
            Codes::Few => {
                if rng.next().is_multiple_of(8) {
                    rng.int(-128, 127) as i8
                } else {
                    base as i8
                }
            }
            Codes::Near => (base + rng.int(-3, 3)).clamp(-128, 127) as i8,
        })
        .collect()
}

fn codes_strategy() -> impl Strategy<Value = Codes> {
    prop_oneof![
        5 => Just(Codes::Random),
        1 => Just(Codes::AllMin),
        1 => Just(Codes::AllMax),
        1 => Just(Codes::Ends),
        1 => Just(Codes::Few),
        1 => Just(Codes::Near),
    ]
}

/// A zero point, the ends of the range often.
fn zero_point() -> impl Strategy<Value = i32> {
    prop_oneof![1 => Just(-128), 1 => Just(127), 1 => Just(0), 3 => -128i32..=127]
}

/// A channel count: around the vector widths (8, 16, 32, 64, 128) often, anything up to 300.
fn channels() -> impl Strategy<Value = usize> {
    prop_oneof![
        3 => prop::sample::select(vec![
            1usize, 2, 3, 7, 8, 9, 15, 16, 17, 24, 31, 32, 33, 47, 63, 64, 65, 96, 127, 128, 129, 136, 255, 256, 257,
        ]),
        2 => 1usize..=300,
    ]
}

/// A valid output clamp (mostly the full range).
fn out_range() -> impl Strategy<Value = OutputRange> {
    prop_oneof![
        3 => Just(OutputRange::FULL),
        1 => (-128i32..=127, -128i32..=127).prop_map(|(a, b)| OutputRange { lo: a.min(b), hi: a.max(b) }),
    ]
}

/// `total` split into consecutive parts at the (sorted) cut points `cuts % (total + 1)`; empty
/// parts are kept.
fn parts(total: usize, cuts: &[usize]) -> Vec<Range<usize>> {
    let mut c: Vec<usize> = cuts.iter().map(|&x| x % (total + 1)).collect();
    c.sort_unstable();
    let mut out = Vec::new();
    let mut start = 0;
    for &x in &c {
        out.push(start..x);
        start = x;
    }
    out.push(start..total);
    out
}

fn cuts() -> impl Strategy<Value = Vec<usize>> {
    prop::collection::vec(any::<usize>(), 0..4)
}

/// Runs `run(part, out_part)` on every part of `0..total` (rows of `width` values) and checks
/// that it succeeds with the bytes of `full`, the full reference output.
fn check_parts<T: Copy + PartialEq + core::fmt::Debug + Default>(
    what: &str,
    total: usize,
    width: usize,
    cuts: &[usize],
    full: &[T],
    mut run: impl FnMut(Range<usize>, &mut [T]) -> Result<(), KernelError>,
) {
    let mut joined = Vec::with_capacity(full.len());
    for part in parts(total, cuts) {
        let mut out = vec![T::default(); part.len() * width];
        assert_eq!(run(part.clone(), &mut out), Ok(()), "{what}: part {part:?}");
        joined.extend_from_slice(&out);
    }
    assert_eq!(joined.len(), full.len(), "{what}");
    if joined != full {
        let i = joined.iter().zip(full).position(|(a, b)| a != b).unwrap_or(0);
        panic!(
            "{what}: first difference at {i} (row {}, column {}): got {:?}, want {:?}",
            i / width.max(1),
            i % width.max(1),
            joined[i],
            full[i]
        );
    }
}

// ---------------------------------------------------------------------------------------------
// LayerNorm

#[derive(Debug)]
struct LnCase {
    shape: LayerNormShape,
    z_in: i32,
    z_out: i32,
    eps: u64,
    range: OutputRange,
    channels: Vec<NormChannel>,
    input: Vec<i8>,
    cuts: Vec<usize>,
}

/// Per-channel constants: from float LayerNorm weights (realistic), or any valid multiplier
/// (`shift ≤ 10`, zero mantissas, signs, any β).
fn ln_channels(rng: &mut Rng, c: usize, realistic: bool) -> Vec<NormChannel> {
    (0..c)
        .map(|i| {
            if realistic {
                let s_out = 2f64.powf(rng.real(-6.0, -1.0));
                let g = rng.real(-2.0, 2.0);
                let b = rng.real(-1.0, 1.0);
                NormChannel::from_float(g, b, s_out, i).unwrap()
            } else {
                let gamma = match rng.int(0, 9) {
                    0 => Multiplier { mantissa: 0, shift: 0 },
                    1 => Multiplier {
                        mantissa: i32::MAX,
                        shift: GAMMA_MAX_SHIFT,
                    },
                    2 => Multiplier {
                        mantissa: 1 << 30,
                        shift: -31,
                    },
                    _ => Multiplier {
                        mantissa: rng.int(1 << 30, i32::MAX as i64) as i32,
                        shift: rng.int(-31, GAMMA_MAX_SHIFT as i64) as i32,
                    },
                };
                let beta = match rng.int(0, 5) {
                    0 => i32::MIN,
                    1 => i32::MAX,
                    2 => rng.int(-(1 << 19), 1 << 19) as i32,
                    _ => rng.next() as i32,
                };
                NormChannel {
                    gamma,
                    gamma_negative: rng.next() & 1 == 1,
                    beta,
                }
            }
        })
        .collect()
}

fn ln_case(max_tokens: usize) -> impl Strategy<Value = LnCase> {
    (
        (1..=max_tokens, channels()),
        (zero_point(), zero_point(), out_range()),
        (codes_strategy(), any::<u64>(), any::<bool>(), 0u8..4),
        cuts(),
    )
        .prop_map(
            |((tokens, c), (z_in, z_out, range), (how, seed, realistic, eps_kind), cuts)| {
                let mut rng = Rng::new(seed);
                let eps = match eps_kind {
                    0 => 0,
                    1 => u64::MAX,
                    2 => rng.next() >> rng.int(0, 63),
                    _ => rng.int(0, 1 << 40) as u64,
                };
                LnCase {
                    shape: LayerNormShape { tokens, channels: c },
                    z_in,
                    z_out,
                    eps,
                    range,
                    channels: ln_channels(&mut rng, c, realistic),
                    input: codes(&mut rng, tokens * c, how),
                    cuts,
                }
            },
        )
}

fn check_ln<K: NormWarpKernels>(case: &LnCase, cpu: Option<K>) {
    let params = NormParams {
        input_zero_point: case.z_in,
        output_zero_point: case.z_out,
        eps: case.eps,
        channels: &case.channels,
        range: case.range,
    };
    let (t, c) = (case.shape.tokens, case.shape.channels);
    let mut full = vec![0i8; t * c];
    layer_norm_s8(&case.shape, &params, &case.input, &mut full, &mut []).unwrap();
    check_parts("layer_norm reference part", t, c, &case.cuts, &full, |r, o| {
        layer_norm_s8_part(&case.shape, &params, &case.input, r, o, &mut [])
    });
    if let Some(cpu) = cpu {
        check_parts(&format!("layer_norm {}", K::NAME), t, c, &case.cuts, &full, |r, o| {
            cpu.layer_norm(&case.shape, &params, &case.input, r, o, &mut [])
        });
    }
}

pub fn layer_norm_matches_reference<K: NormWarpKernels>(cpu: Option<K>) {
    proptest!(ProptestConfig::with_cases(1500), |(case in ln_case(40))| {
        check_ln(&case, cpu);
    });
}

/// Long tokens (several channel chunks of 128 and more than 16 tokens per part).
pub fn layer_norm_long_tokens<K: NormWarpKernels>(cpu: Option<K>) {
    let mut rng = Rng::new(7);
    for (tokens, c) in [(37, 384), (20, 1000), (3, 4099), (70, 64), (1, 70_000)] {
        for realistic in [true, false] {
            let how = rng.pick(&[Codes::Random, Codes::Few, Codes::Near, Codes::Ends]);
            let case = LnCase {
                shape: LayerNormShape { tokens, channels: c },
                z_in: rng.int(-128, 127) as i32,
                z_out: rng.int(-128, 127) as i32,
                eps: rng.int(0, 1 << 50) as u64,
                range: OutputRange::FULL,
                channels: ln_channels(&mut rng, c, realistic),
                input: codes(&mut rng, tokens * c, how),
                cuts: vec![rng.next() as usize, rng.next() as usize],
            };
            check_ln(&case, cpu);
        }
    }
}

/// The rare carry of the combined multiplier: `R · M_c` just below `2^61`, where
/// `(P + 2^29) >> 30 = 2^31` is renormalised to `2^30` with the shift plus one. Every token is a
/// permutation of one base token (the same `R`), and half the channels get the `M_c` that carries.
pub fn layer_norm_multiplier_carry<K: NormWarpKernels>(cpu: Option<K>) {
    let mut rng = Rng::new(99);
    let mut carried = 0;
    for _ in 0..200 {
        let c = rng.pick(&[5usize, 8, 24, 40, 130]);
        let z_in = rng.int(-128, 127) as i32;
        let eps = rng.int(0, 1 << 44) as u64;
        let base = codes(&mut rng, c, Codes::Random);
        let s1: i64 = base.iter().map(|&v| (v as i32 - z_in) as i64).sum();
        let s2: i64 = base.iter().map(|&v| ((v as i32 - z_in) as i64).pow(2)).sum();
        let Some(inv) = inverse_std(c, s1, s2, eps) else {
            continue;
        };
        let r = inv.mantissa as u64;
        let g = ((1u64 << 61) - (1 << 29)).div_ceil(r);
        let mut channels = ln_channels(&mut rng, c, false);
        for ch in channels.iter_mut().step_by(2) {
            ch.gamma = Multiplier {
                mantissa: g as i32,
                shift: rng.int(-8, GAMMA_MAX_SHIFT as i64) as i32,
            };
            // The product carries: M = 2^30 with shift + 1 (the mutation-prone path).
            let m = mul_multipliers(inv, ch.gamma);
            if m.mantissa == 1 << 30 && r * g < 1 << 61 {
                carried += 1;
            }
            ch.beta = rng.int(-(1 << 16), 1 << 16) as i32;
        }
        let tokens = 1 + rng.int(0, 20) as usize;
        let mut input = Vec::with_capacity(tokens * c);
        for _ in 0..tokens {
            let mut t = base.clone();
            for i in (1..c).rev() {
                t.swap(i, rng.int(0, i as i64) as usize);
            }
            input.extend_from_slice(&t);
        }
        let case = LnCase {
            shape: LayerNormShape { tokens, channels: c },
            z_in,
            z_out: rng.int(-128, 127) as i32,
            eps,
            range: OutputRange::FULL,
            channels,
            input,
            cuts: vec![rng.next() as usize],
        };
        check_ln(&case, cpu);
    }
    assert!(carried > 100, "only {carried} carrying channels");
}

// ---------------------------------------------------------------------------------------------
// Warp

#[derive(Debug)]
struct WarpCase {
    shape: WarpShape,
    params: WarpParams,
    feature: Vec<i8>,
    inverse_depth: Vec<i16>,
    pose: [f32; 6],
    intrinsics: [f32; 4],
    cuts: Vec<usize>,
}

/// How the pose and depth are drawn.
#[derive(Clone, Copy, Debug)]
enum Geometry {
    /// Small motion, plausible depths: most samples inside, some across the border.
    Plausible,
    /// Large motion: many samples outside or on the border.
    Large,
    /// The identity pose: samples near the pixel itself (fractions near 0).
    Identity,
    /// Anything: random i16 depths (negative, zero, extreme), large poses, NaN or infinite values.
    Wild,
}

fn geometry() -> impl Strategy<Value = Geometry> {
    prop_oneof![
        4 => Just(Geometry::Plausible),
        2 => Just(Geometry::Large),
        1 => Just(Geometry::Identity),
        2 => Just(Geometry::Wild),
    ]
}

fn warp_case() -> impl Strategy<Value = WarpCase> {
    (
        (1usize..=12, 1usize..=12, channels()),
        (zero_point(), codes_strategy(), geometry(), any::<u64>()),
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
                feature: codes(&mut rng, h * w * c, how),
                inverse_depth,
                pose,
                intrinsics,
                cuts,
            }
        })
}

fn check_warp<K: NormWarpKernels>(case: &WarpCase, cpu: Option<K>) {
    let WarpShape {
        height: h,
        width: w,
        channels: c,
    } = case.shape;
    let mut full = vec![0i8; h * w * c];
    let (s, p) = (&case.shape, &case.params);
    let (f, d, pose, k) = (&case.feature, &case.inverse_depth, &case.pose, &case.intrinsics);
    warp_s8(s, p, f, d, pose, k, &mut full, &mut []).unwrap();
    check_parts("warp reference part", h * w, c, &case.cuts, &full, |r, o| {
        warp_s8_part(s, p, f, d, pose, k, r, o, &mut [])
    });
    if let Some(cpu) = cpu {
        check_parts(&format!("warp {}", K::NAME), h * w, c, &case.cuts, &full, |r, o| {
            cpu.warp(s, p, f, d, pose, k, r, o, &mut [])
        });
    }
}

pub fn warp_matches_reference<K: NormWarpKernels>(cpu: Option<K>) {
    proptest!(ProptestConfig::with_cases(3000), |(case in warp_case())| {
        check_warp(&case, cpu);
    });
}

/// A network-sized map (tiny preset feature grid) with plausible and large motion.
pub fn warp_network_sized<K: NormWarpKernels>(cpu: Option<K>) {
    let mut rng = Rng::new(11);
    for (h, w, c, t) in [(12, 36, 32, 0.1f64), (12, 36, 128, 1.0), (40, 120, 64, 0.3)] {
        let feature = codes(&mut rng, h * w * c, Codes::Random);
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
        check_warp(&case, cpu);
    }
}

// ---------------------------------------------------------------------------------------------
// Squared-difference mean

#[derive(Debug)]
struct SdmCase {
    shape: WarpShape,
    params: SquaredDiffMeanParams,
    reference: Vec<i8>,
    warped: Vec<Vec<i8>>,
    cuts: Vec<usize>,
}

/// A valid multiplier: realistic (`s² / (K s_out)`), or anywhere in the valid range.
fn sdm_multiplier() -> impl Strategy<Value = Multiplier> {
    prop_oneof![
        1 => Just(Multiplier { mantissa: 0, shift: 0 }),
        1 => Just(Multiplier { mantissa: i32::MAX, shift: 30 }),
        1 => Just(Multiplier { mantissa: 1 << 30, shift: -31 }),
        3 => (-14.0f64..-2.0).prop_map(|e| Multiplier::from_real(2f64.powf(e)).unwrap()),
        4 => ((1i32 << 30)..=i32::MAX, -31i32..=30).prop_map(|(mantissa, shift)| Multiplier { mantissa, shift }),
    ]
}

fn sdm_case() -> impl Strategy<Value = SdmCase> {
    (
        (1usize..=9, 1usize..=9, channels()),
        (1usize..=MAX_WARPED, sdm_multiplier(), zero_point()),
        (codes_strategy(), codes_strategy(), any::<u64>()),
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
                reference: codes(&mut rng, n, hr),
                warped: (0..k).map(|_| codes(&mut rng, n, hw)).collect(),
                cuts,
            }
        })
}

fn check_sdm<K: NormWarpKernels>(case: &SdmCase, cpu: Option<K>) {
    let WarpShape {
        height: h,
        width: w,
        channels: c,
    } = case.shape;
    let warped: Vec<&[i8]> = case.warped.iter().map(|v| v.as_slice()).collect();
    let (s, p, r) = (&case.shape, &case.params, &case.reference);
    let mut full = vec![0i8; h * w * c];
    squared_diff_mean_s8(s, p, r, &warped, &mut full, &mut []).unwrap();
    check_parts(
        "squared_diff_mean reference part",
        h * w,
        c,
        &case.cuts,
        &full,
        |rg, o| squared_diff_mean_s8_part(s, p, r, &warped, rg, o, &mut []),
    );
    if let Some(cpu) = cpu {
        check_parts(
            &format!("squared_diff_mean {}", K::NAME),
            h * w,
            c,
            &case.cuts,
            &full,
            |rg, o| cpu.squared_diff_mean(s, p, r, &warped, rg, o, &mut []),
        );
    }
}

pub fn squared_diff_mean_matches_reference<K: NormWarpKernels>(cpu: Option<K>) {
    proptest!(ProptestConfig::with_cases(1500), |(case in sdm_case())| {
        check_sdm(&case, cpu);
    });
}

// ---------------------------------------------------------------------------------------------
// Bilinear resize

#[derive(Debug)]
struct ResizeCase {
    shape: ResampleShape,
    input: Vec<i8>,
    cuts: Vec<usize>,
}

fn resize_case() -> impl Strategy<Value = ResizeCase> {
    (
        (1usize..=9, 1usize..=9, prop_oneof![2 => 1usize..=40, 1 => channels()]),
        (1usize..=20, 1usize..=80),
        (codes_strategy(), any::<u64>()),
        cuts(),
    )
        .prop_map(|((in_h, in_w, c), (out_h, out_w), (how, seed), cuts)| {
            let mut rng = Rng::new(seed);
            ResizeCase {
                shape: ResampleShape {
                    in_h,
                    in_w,
                    channels: c,
                    out_h,
                    out_w,
                },
                input: codes(&mut rng, in_h * in_w * c, how),
                cuts,
            }
        })
}

fn check_resize<K: NormWarpKernels>(case: &ResizeCase, cpu: Option<K>) {
    let s = &case.shape;
    let row = s.out_w * s.channels;
    let mut full = vec![0i8; s.out_h * row];
    resize_bilinear_s8(s, &case.input, &mut full, &mut []).unwrap();
    check_parts("resize reference part", s.out_h, row, &case.cuts, &full, |r, o| {
        resize_bilinear_s8_part(s, &case.input, r, o, &mut [])
    });
    if let Some(cpu) = cpu {
        check_parts(
            &format!("resize {}", K::NAME),
            s.out_h,
            row,
            &case.cuts,
            &full,
            |r, o| cpu.resize_bilinear(s, &case.input, r, o, &mut []),
        );
    }
}

pub fn resize_matches_reference<K: NormWarpKernels>(cpu: Option<K>) {
    proptest!(ProptestConfig::with_cases(1500), |(case in resize_case())| {
        check_resize(&case, cpu);
    });
}

/// Weights of exactly 2^15 on either tap (`2 → 65536` columns has a column with `w1 = 2^15`), and
/// the PPM's 1/2/3/6 → feature-size upsamplings.
pub fn resize_full_weights_and_network_shapes<K: NormWarpKernels>(cpu: Option<K>) {
    let mut rng = Rng::new(5);
    for (in_h, in_w, c, out_h, out_w) in [
        (2, 2, 9, 3, 65_536),
        (1, 2, 16, 1, 65_536),
        (1, 1, 64, 12, 36),
        (2, 2, 64, 12, 36),
        (3, 3, 64, 12, 36),
        (6, 6, 64, 12, 36),
        (24, 72, 32, 48, 144),
    ] {
        let case = ResizeCase {
            shape: ResampleShape {
                in_h,
                in_w,
                channels: c,
                out_h,
                out_w,
            },
            input: codes(&mut rng, in_h * in_w * c, Codes::Random),
            cuts: vec![rng.next() as usize],
        };
        check_resize(&case, cpu);
    }
}

// ---------------------------------------------------------------------------------------------
// Pixel shuffle

#[derive(Debug)]
struct ShuffleCase {
    shape: PixelShuffleShape,
    input: Vec<i8>,
    cuts: Vec<usize>,
}

fn shuffle_case() -> impl Strategy<Value = ShuffleCase> {
    (
        (1usize..=7, 1usize..=7, prop_oneof![3 => Just(2usize), 1 => 1usize..=4]),
        (prop_oneof![1 => 1usize..=20, 1 => channels()], any::<u64>()),
        cuts(),
    )
        .prop_map(|((in_h, in_w, f), (out_c, seed), cuts)| {
            let mut rng = Rng::new(seed);
            let in_c = out_c * f * f;
            ShuffleCase {
                shape: PixelShuffleShape {
                    in_h,
                    in_w,
                    in_c,
                    factor: f,
                },
                input: codes(&mut rng, in_h * in_w * in_c, Codes::Random),
                cuts,
            }
        })
}

pub fn pixel_shuffle_matches_reference<K: NormWarpKernels>(cpu: Option<K>) {
    proptest!(ProptestConfig::with_cases(1500), |(case in shuffle_case())| {
        let s = &case.shape;
        let (out_h, out_w, out_c) = s.output_dims().unwrap();
        let row = out_w * out_c;
        let mut full = vec![0i8; out_h * row];
        pixel_shuffle_s8(s, &case.input, &mut full, &mut []).unwrap();
        check_parts("pixel_shuffle reference part", out_h, row, &case.cuts, &full, |r, o| {
            pixel_shuffle_s8_part(s, &case.input, r, o, &mut [])
        });
        if let Some(cpu) = cpu {
            check_parts(&format!("pixel_shuffle {}", K::NAME), out_h, row, &case.cuts, &full, |r, o| {
                cpu.pixel_shuffle(s, &case.input, r, o, &mut [])
            });
        }
    });
}

// ---------------------------------------------------------------------------------------------
// Convex upsampling

#[derive(Debug)]
struct ConvexCase {
    shape: ConvexUpsampleShape,
    table: [u32; CONVEX_EXP_LEN],
    mask: Vec<i8>,
    inv: Vec<i16>,
    cuts: Vec<usize>,
}

fn convex_case() -> impl Strategy<Value = ConvexCase> {
    (
        (
            1usize..=6,
            1usize..=6,
            prop_oneof![3 => Just(8usize), 2 => 1usize..=17, 1 => Just(16usize)],
        ),
        (codes_strategy(), 0u8..4, any::<u64>()),
        cuts(),
    )
        .prop_map(|((h, w, f), (how, kind, seed), cuts)| {
            let mut rng = Rng::new(seed);
            let table = match kind {
                // A real table for a mask scale.
                0 | 1 => build_convex_exp_table(2f64.powf(rng.real(-8.0, 0.0))).unwrap(),
                // Any u32 entries (E[0] > 0), the largest ones included.
                2 => core::array::from_fn(|d| {
                    if d == 0 {
                        rng.int(1, u32::MAX as i64) as u32
                    } else {
                        let any = rng.next() as u32;
                        rng.pick(&[0u32, 1, u32::MAX, any])
                    }
                }),
                _ => [u32::MAX; CONVEX_EXP_LEN],
            };
            let inv = (0..h * w)
                .map(|_| match rng.int(0, 4) {
                    0 => i16::MIN,
                    1 => i16::MAX,
                    _ => rng.next() as i16,
                })
                .collect();
            ConvexCase {
                shape: ConvexUpsampleShape::new(h, w, f),
                table,
                mask: codes(&mut rng, h * w * 9 * f * f, how),
                inv,
                cuts,
            }
        })
}

pub fn convex_upsample_matches_reference<K: NormWarpKernels>(cpu: Option<K>) {
    proptest!(ProptestConfig::with_cases(1000), |(case in convex_case())| {
        let s = &case.shape;
        let p = ConvexUpsampleParams { exp_table: &case.table };
        let (rows, row) = (s.factor * s.height, s.factor * s.width);
        let mut full = vec![0i16; rows * row];
        convex_upsample_s16(s, &p, &case.mask, &case.inv, &mut full, &mut []).unwrap();
        check_parts("convex reference part", rows, row, &case.cuts, &full, |r, o| {
            convex_upsample_s16_part(s, &p, &case.mask, &case.inv, r, o, &mut [])
        });
        if let Some(cpu) = cpu {
            check_parts(&format!("convex {}", K::NAME), rows, row, &case.cuts, &full, |r, o| {
                cpu.convex_upsample(s, &p, &case.mask, &case.inv, r, o, &mut [])
            });
        }
    });
}

// ---------------------------------------------------------------------------------------------
// Errors: the same error as the reference part, and the output untouched

/// Checks that `a` and `b` (reference part, fast part) give the error `want` and leave their
/// outputs as they were.
fn same_error<K: NormWarpKernels, T: Copy + PartialEq + core::fmt::Debug>(
    what: &str,
    want: KernelError,
    len: usize,
    fill: T,
    mut a: impl FnMut(&mut [T]) -> Result<(), KernelError>,
    mut b: impl FnMut(&mut [T]) -> Result<(), KernelError>,
) {
    let mut out = vec![fill; len];
    assert_eq!(a(&mut out), Err(want), "{what}: reference");
    assert!(out.iter().all(|&x| x == fill), "{what}: reference wrote output");
    let mut out = vec![fill; len];
    assert_eq!(b(&mut out), Err(want), "{what}: {}", K::NAME);
    assert!(out.iter().all(|&x| x == fill), "{what}: {} wrote output", K::NAME);
}

pub fn errors_match_reference<K: NormWarpKernels>(cpu: Option<K>) {
    let part = |start: usize, end: usize, total: usize| KernelError::PartRange { start, end, total };
    let len = |buffer, expected, actual| KernelError::BufferLength {
        buffer,
        expected,
        actual,
    };
    use ctadepth_runtime::kernels::{Buffer, Dim, Operand};

    // LayerNorm
    let ch = vec![
        NormChannel {
            gamma: Multiplier {
                mantissa: 1 << 30,
                shift: 0
            },
            gamma_negative: false,
            beta: 0
        };
        5
    ];
    let bad_ch = vec![
        NormChannel {
            gamma: Multiplier {
                mantissa: 1 << 30,
                shift: GAMMA_MAX_SHIFT + 1
            },
            gamma_negative: false,
            beta: 0
        };
        5
    ];
    let good = NormParams {
        input_zero_point: 0,
        output_zero_point: 0,
        eps: 1,
        channels: &ch,
        range: OutputRange::FULL,
    };
    let shape = LayerNormShape { tokens: 4, channels: 5 };
    let input = vec![1i8; 20];
    type LnArgs<'a> = (
        LayerNormShape,
        NormParams<'a>,
        &'a [i8],
        Range<usize>,
        usize,
        KernelError,
    );
    let ln_cases: Vec<LnArgs> = vec![
        (
            LayerNormShape { tokens: 0, channels: 5 },
            good,
            &input,
            0..0,
            0,
            KernelError::ZeroDimension(Dim::Tokens),
        ),
        (shape, good, &input[..19], 0..4, 20, len(Buffer::Input, 20, 19)),
        (shape, good, &input, 3..5, 10, part(3, 5, 4)),
        (shape, good, &input, 1..3, 11, len(Buffer::Output, 10, 11)),
        (
            shape,
            NormParams {
                input_zero_point: 128,
                ..good
            },
            &input,
            1..3,
            10,
            KernelError::ZeroPointOutOfRange {
                operand: Operand::Input,
                value: 128,
            },
        ),
        (
            shape,
            NormParams {
                channels: &bad_ch,
                ..good
            },
            &input,
            1..3,
            10,
            KernelError::InvalidMultiplier {
                operand: Operand::Output,
                index: 0,
            },
        ),
    ];
    for (s, p, x, r, n, want) in ln_cases {
        let mut b = |o: &mut [i8]| -> Result<(), KernelError> {
            if let Some(cpu) = cpu {
                return cpu.layer_norm(&s, &p, x, r.clone(), o, &mut []);
            }
            Err(want)
        };
        same_error::<K, _>(
            "layer_norm",
            want,
            n,
            0x33i8,
            |o| layer_norm_s8_part(&s, &p, x, r.clone(), o, &mut []),
            &mut b,
        );
    }

    // Warp
    let ws = WarpShape::new(3, 4, 5);
    let wp = WarpParams::new(0, 0.01, 8);
    let f = vec![0i8; 60];
    let d = vec![0i16; 12];
    let (pose, k) = ([0f32; 6], [8f32, 8.0, 16.0, 12.0]);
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
        (ws, wp, &f[..59], &d, 0..12, 60, len(Buffer::Input, 60, 59)),
        (ws, wp, &f, &d[..11], 0..12, 60, len(Buffer::InputB, 12, 11)),
        (ws, wp, &f, &d, 5..13, 40, part(5, 13, 12)),
        (ws, wp, &f, &d, Range { start: 5, end: 3 }, 0, part(5, 3, 12)),
        (ws, wp, &f, &d, 5..7, 11, len(Buffer::Output, 10, 11)),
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
        let mut b = |o: &mut [i8]| -> Result<(), KernelError> {
            if let Some(cpu) = cpu {
                return cpu.warp(&s, &p, f, d, &pose, &k, r.clone(), o, &mut []);
            }
            Err(want)
        };
        same_error::<K, _>(
            "warp",
            want,
            n,
            0x33i8,
            |o| warp_s8_part(&s, &p, f, d, &pose, &k, r.clone(), o, &mut []),
            &mut b,
        );
    }

    // Squared-difference mean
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
        (sp, &r[..59], &w1, 0..12, 60, len(Buffer::Input, 60, 59)),
        (sp, &r, &w_short, 0..12, 60, len(Buffer::InputB, 60, 59)),
        (sp, &r, &w1, 0..13, 65, part(0, 13, 12)),
        (sp, &r, &w1, 2..4, 9, len(Buffer::Output, 10, 9)),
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
        let mut b = |o: &mut [i8]| -> Result<(), KernelError> {
            if let Some(cpu) = cpu {
                return cpu.squared_diff_mean(&ws, &p, rf, wk, rg.clone(), o, &mut []);
            }
            Err(want)
        };
        same_error::<K, _>(
            "squared_diff_mean",
            want,
            n,
            0x33i8,
            |o| squared_diff_mean_s8_part(&ws, &p, rf, wk, rg.clone(), o, &mut []),
            &mut b,
        );
    }

    // Resize
    let rs = ResampleShape {
        in_h: 2,
        in_w: 3,
        channels: 4,
        out_h: 5,
        out_w: 6,
    };
    let ri = vec![0i8; 24];
    type ResizeArgs<'a> = (ResampleShape, &'a [i8], Range<usize>, usize, KernelError);
    let resize_cases: Vec<ResizeArgs> = vec![
        (
            ResampleShape { out_w: 0, ..rs },
            &ri,
            0..0,
            0,
            KernelError::ZeroDimension(Dim::OutputWidth),
        ),
        (rs, &ri[..23], 0..5, 120, len(Buffer::Input, 24, 23)),
        (rs, &ri, 4..6, 48, part(4, 6, 5)),
        (rs, &ri, 4..5, 23, len(Buffer::Output, 24, 23)),
    ];
    for (s, x, r, n, want) in resize_cases {
        let mut b = |o: &mut [i8]| -> Result<(), KernelError> {
            if let Some(cpu) = cpu {
                return cpu.resize_bilinear(&s, x, r.clone(), o, &mut []);
            }
            Err(want)
        };
        same_error::<K, _>(
            "resize",
            want,
            n,
            0x33i8,
            |o| resize_bilinear_s8_part(&s, x, r.clone(), o, &mut []),
            &mut b,
        );
    }

    // Pixel shuffle
    let ps = PixelShuffleShape {
        in_h: 2,
        in_w: 3,
        in_c: 8,
        factor: 2,
    };
    let pi = vec![0i8; 48];
    type ShuffleArgs<'a> = (PixelShuffleShape, &'a [i8], Range<usize>, usize, KernelError);
    let shuffle_cases: Vec<ShuffleArgs> = vec![
        (
            PixelShuffleShape { in_c: 6, ..ps },
            &pi[..36],
            0..4,
            0,
            KernelError::NotDivisible {
                dim: Dim::InputChannels,
                divisor: 4,
            },
        ),
        (ps, &pi[..47], 0..4, 48, len(Buffer::Input, 48, 47)),
        (ps, &pi, 2..5, 36, part(2, 5, 4)),
        (ps, &pi, 1..2, 11, len(Buffer::Output, 12, 11)),
    ];
    for (s, x, r, n, want) in shuffle_cases {
        let mut b = |o: &mut [i8]| -> Result<(), KernelError> {
            if let Some(cpu) = cpu {
                return cpu.pixel_shuffle(&s, x, r.clone(), o, &mut []);
            }
            Err(want)
        };
        same_error::<K, _>(
            "pixel_shuffle",
            want,
            n,
            0x33i8,
            |o| pixel_shuffle_s8_part(&s, x, r.clone(), o, &mut []),
            &mut b,
        );
    }

    // Convex upsampling
    let cs = ConvexUpsampleShape::new(2, 3, 2);
    let table = build_convex_exp_table(0.1).unwrap();
    let mut zero_table = table;
    zero_table[0] = 0;
    let mask = vec![0i8; 2 * 3 * 36];
    let inv = vec![0i16; 6];
    type ConvexArgs<'a> = (
        ConvexUpsampleShape,
        &'a [u32; CONVEX_EXP_LEN],
        &'a [i8],
        &'a [i16],
        Range<usize>,
        usize,
        KernelError,
    );
    let convex_cases: Vec<ConvexArgs> = vec![
        (
            ConvexUpsampleShape::new(2, 3, 0),
            &table,
            &mask,
            &inv,
            0..0,
            0,
            KernelError::ZeroDimension(Dim::Factor),
        ),
        (cs, &table, &mask[..215], &inv, 0..4, 24, len(Buffer::Input, 216, 215)),
        (cs, &table, &mask, &inv[..5], 0..4, 24, len(Buffer::InputB, 6, 5)),
        (cs, &table, &mask, &inv, 3..5, 12, part(3, 5, 4)),
        (cs, &table, &mask, &inv, 3..4, 5, len(Buffer::Output, 6, 5)),
        (cs, &zero_table, &mask, &inv, 3..4, 6, KernelError::InvalidExpTable),
    ];
    for (s, t, m, d, r, n, want) in convex_cases {
        let p = ConvexUpsampleParams { exp_table: t };
        let mut b = |o: &mut [i16]| -> Result<(), KernelError> {
            if let Some(cpu) = cpu {
                return cpu.convex_upsample(&s, &p, m, d, r.clone(), o, &mut []);
            }
            Err(want)
        };
        same_error::<K, _>(
            "convex",
            want,
            n,
            0x3333i16,
            |o| convex_upsample_s16_part(&s, &p, m, d, r.clone(), o, &mut []),
            &mut b,
        );
    }
}
