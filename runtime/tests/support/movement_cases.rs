//! The cases of `tests/paths/movement.rs` (the `concat_channels_s8`, `slice_channels_s8`,
//! `resize_bilinear_s8`, `pixel_shuffle_s8` and `max_pool_s8` part kernels): the cases, their strategies, and
//! the checks of every path's parts against the reference's full call, byte for byte, and of the
//! errors of bad calls.

use ctadepth_runtime::kernels::path::Kernels;
use ctadepth_runtime::kernels::reference::movement::{
    concat_channels_s8, pixel_shuffle_s8, resize_bilinear_s8, slice_channels_s8, ConcatInput, ConcatShape,
    PixelShuffleShape, RequantS8Params, ResampleShape, SliceShape,
};
use ctadepth_runtime::kernels::reference::{max_pool_s8, MaxPoolShape};
use ctadepth_runtime::kernels::{Buffer, Dim, KernelError, Padding};
use ctadepth_runtime::quant::Multiplier;
use proptest::prelude::*;

use super::elementwise_cases::{requant_s8_params, Faults};
use super::paths::{buffer_len, check_paths, part_range, refuses, same_faults};
use super::rng::{channels, codes_strategy, cuts, Codes, Rng};

// ---------------------------------------------------------------------------------------------
// Concat and slice

/// A channel count of every width class of the copies (1, 2, 3, 4, 5..7, 8, 9..15, 16, 17..31,
/// 32, 33..64, above 64), and arbitrary ones.
pub fn copy_channels() -> impl Strategy<Value = usize> {
    prop_oneof![
        2 => prop::sample::select(vec![
            1usize, 2, 3, 4, 5, 7, 8, 9, 15, 16, 17, 31, 32, 33, 48, 63, 64, 65, 96, 127, 128, 129, 192
        ]),
        1 => 1usize..200,
    ]
}

/// A map of `h × w` pixels: one pixel often, up to 6 × 8.
fn map() -> impl Strategy<Value = (usize, usize)> {
    prop_oneof![1 => Just((1usize, 1usize)), 4 => (1usize..7, 1usize..9)]
}

#[derive(Clone, Debug)]
pub struct ConcatCase {
    pub seed: u64,
    pub h: usize,
    pub w: usize,
    /// Channels of each input and its requantization (if any).
    pub inputs: Vec<(usize, Option<RequantS8Params>)>,
    pub cuts: Vec<usize>,
    pub codes: Codes,
}

/// Up to 10 inputs, each copied or requantized.
pub fn concat_case() -> impl Strategy<Value = ConcatCase> {
    (
        any::<u64>(),
        map(),
        prop::collection::vec((copy_channels(), prop::option::of(requant_s8_params())), 1..11),
        cuts(),
        codes_strategy(&[Codes::Small]),
    )
        .prop_map(|(seed, (h, w), inputs, cuts, codes)| ConcatCase {
            seed,
            h,
            w,
            inputs,
            cuts,
            codes,
        })
}

pub fn check_concat(case: &ConcatCase, paths: &[Kernels]) {
    let mut rng = Rng::new(case.seed);
    let pixels = case.h * case.w;
    let data: Vec<Vec<i8>> = case
        .inputs
        .iter()
        .map(|&(c, _)| rng.codes8(pixels * c, case.codes))
        .collect();
    let inputs: Vec<ConcatInput<'_>> = case
        .inputs
        .iter()
        .zip(&data)
        .map(|(&(channels, requant), d)| ConcatInput {
            data: d,
            channels,
            requant,
        })
        .collect();
    let shape = ConcatShape { h: case.h, w: case.w };
    let out_c: usize = case.inputs.iter().map(|x| x.0).sum();
    let mut full = vec![0i8; pixels * out_c];
    concat_channels_s8(&shape, &inputs, &mut full, &mut []).unwrap();
    check_paths(
        "concat",
        paths,
        (pixels, out_c),
        &[&case.cuts, &[]],
        &full,
        |k, r, o| (k.table().concat_channels_s8)(&shape, &inputs, r, o, &mut []),
    );
}

#[derive(Clone, Debug)]
pub struct SliceCase {
    pub seed: u64,
    pub shape: SliceShape,
    pub requant: Option<RequantS8Params>,
    pub cuts: Vec<usize>,
    pub codes: Codes,
}

/// Often the whole map (start 0, or every channel: the contiguous paths), copied or requantized.
pub fn slice_case() -> impl Strategy<Value = SliceCase> {
    (
        any::<u64>(),
        (
            map(),
            copy_channels(),
            any::<usize>(),
            prop_oneof![3 => any::<usize>(), 1 => Just(usize::MAX)],
        ),
        prop::option::of(requant_s8_params()),
        cuts(),
        codes_strategy(&[Codes::Small]),
    )
        .prop_map(|(seed, ((in_h, in_w), channels, s, l), requant, cuts, codes)| {
            let start = if s % 4 == 0 { 0 } else { s % channels };
            let len = if l == usize::MAX {
                channels - start
            } else {
                1 + l % (channels - start)
            };
            SliceCase {
                seed,
                shape: SliceShape {
                    in_h,
                    in_w,
                    channels,
                    start,
                    len,
                },
                requant,
                cuts,
                codes,
            }
        })
}

pub fn check_slice(case: &SliceCase, paths: &[Kernels]) {
    let s = case.shape;
    let pixels = s.in_h * s.in_w;
    let input = Rng::new(case.seed).codes8(pixels * s.channels, case.codes);
    let rq = case.requant.as_ref();
    let mut full = vec![0i8; pixels * s.len];
    slice_channels_s8(&s, rq, &input, &mut full, &mut []).unwrap();
    check_paths("slice", paths, (pixels, s.len), &[&case.cuts, &[]], &full, |k, r, o| {
        (k.table().slice_channels_s8)(&s, rq, &input, r, o, &mut [])
    });
}

/// Wide inputs: blocks of one pixel, requantization straight into the output (a pixel's channels
/// above the SIMD kernels' stack buffers), single inputs (contiguous), many pixels per block;
/// copied or requantized, against the reference (parts and whole).
pub fn check_concat_and_slice_wide_and_long(paths: &[Kernels]) {
    // (h, w, [(channels, requantized)])
    type ConcatSpec = (usize, usize, &'static [(usize, bool)]);
    let concat_cases: [ConcatSpec; 8] = [
        (2, 3, &[(5000, true), (3, false), (40, true)]),
        (1, 2, &[(4097, false), (4096, true)]),
        (1, 2, &[(2049, false), (2048, true)]),
        (30, 40, &[(3, true), (1, false), (2, true), (16, false)]),
        (9, 11, &[(1, true); 12]),
        (20, 30, &[(7, true)]),
        (20, 30, &[(64, false)]),
        (3, 5, &[(3000, true)]),
    ];
    // (in_h, in_w, channels, start, len, requantized)
    let slice_cases = [
        (2, 2, 9000, 17, 5000, true),
        (1, 3, 5000, 0, 5000, false),
        (2, 3, 3000, 0, 3000, true),
        (40, 50, 8, 3, 2, true),
        (40, 50, 64, 0, 64, true),
        (40, 50, 96, 16, 48, false),
        (1, 2, 4096, 1, 2048, true),
    ];
    let rq = RequantS8Params {
        input_zero_point: -3,
        output_zero_point: 5,
        multiplier: Multiplier::from_real(0.7).unwrap(),
    };
    for (k, &(h, w, ins)) in concat_cases.iter().enumerate() {
        let case = ConcatCase {
            seed: k as u64 + 1,
            h,
            w,
            inputs: ins.iter().map(|&(c, r)| (c, r.then_some(rq))).collect(),
            cuts: vec![1, 7, 500],
            codes: Codes::Random,
        };
        check_concat(&case, paths);
    }
    for (k, &(in_h, in_w, channels, start, len, r)) in slice_cases.iter().enumerate() {
        let case = SliceCase {
            seed: k as u64 + 10,
            shape: SliceShape {
                in_h,
                in_w,
                channels,
                start,
                len,
            },
            requant: r.then_some(rq),
            cuts: vec![1, 9, 1000],
            codes: Codes::Random,
        };
        check_slice(&case, paths);
    }
}

/// Concat and slice on the faults `f`: pixels `5 · 8` (0 when the length fault is on); a concat
/// of two inputs of 3 and 5 channels, and channels `7..7+4` of 12 (start past the end, or len 0,
/// as faults).
pub fn check_concat_and_slice_errors(f: &Faults, paths: &[Kernels]) {
    let (h, w) = (5, f.len(8));
    let px = h * w;
    let rq8 = f.requant_s8(Multiplier::from_real(0.3).unwrap());
    let d0 = vec![1i8; f.input_len(f.input, px * 3)];
    let d1 = vec![2i8; f.input_len(f.input_b, px * 5)];
    let inputs = [
        ConcatInput {
            data: &d0,
            channels: 3,
            requant: None,
        },
        ConcatInput {
            data: &d1,
            channels: if f.input_c { 0 } else { 5 },
            requant: (f.params > 0).then_some(rq8),
        },
    ];
    let cshape = ConcatShape { h, w };
    same_faults(
        "concat",
        paths,
        111i8,
        f.lengths(px, 8),
        |o| concat_channels_s8(&cshape, &inputs, o, &mut []),
        |k, r, o| (k.table().concat_channels_s8)(&cshape, &inputs, r, o, &mut []),
    );
    let sshape = SliceShape {
        in_h: h,
        in_w: w,
        channels: 12,
        start: if f.input_c { 10 } else { 7 },
        len: if f.input_b { 0 } else { 4 },
    };
    let input = vec![4i8; f.input_len(f.input, px * 12)];
    let srq = (f.params > 0).then_some(rq8);
    same_faults(
        "slice",
        paths,
        111i8,
        f.lengths(px, 4),
        |o| slice_channels_s8(&sshape, srq.as_ref(), &input, o, &mut []),
        |k, r, o| (k.table().slice_channels_s8)(&sshape, srq.as_ref(), &input, r, o, &mut []),
    );
}

// ---------------------------------------------------------------------------------------------
// Bilinear resize

#[derive(Debug)]
pub struct ResizeCase {
    pub shape: ResampleShape,
    pub input: Vec<i8>,
    pub cuts: Vec<usize>,
}

pub fn resize_case() -> impl Strategy<Value = ResizeCase> {
    (
        (1usize..=9, 1usize..=9, prop_oneof![2 => 1usize..=40, 1 => channels()]),
        (1usize..=20, 1usize..=80),
        (codes_strategy(&[Codes::Few, Codes::Near]), any::<u64>()),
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
                input: rng.codes8(in_h * in_w * c, how),
                cuts,
            }
        })
}

pub fn check_resize(case: &ResizeCase, paths: &[Kernels]) {
    let s = &case.shape;
    let row = s.out_w * s.channels;
    let mut full = vec![0i8; s.out_h * row];
    resize_bilinear_s8(s, &case.input, &mut full, &mut []).unwrap();
    check_paths("resize", paths, (s.out_h, row), &[&case.cuts], &full, |k, r, o| {
        (k.table().resize_bilinear_s8)(s, &case.input, r, o, &mut [])
    });
}

/// Weights of exactly 2^15 on either tap (`2 → 65536` columns has a column with `w1 = 2^15`), and
/// the PPM's 1/2/3/6 → feature-size upsamplings.
pub fn check_resize_full_weights_and_network_shapes(paths: &[Kernels]) {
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
            input: rng.codes(in_h * in_w * c),
            cuts: vec![rng.next() as usize],
        };
        check_resize(&case, paths);
    }
}

// ---------------------------------------------------------------------------------------------
// Pixel shuffle

#[derive(Debug)]
pub struct ShuffleCase {
    pub shape: PixelShuffleShape,
    pub input: Vec<i8>,
    pub cuts: Vec<usize>,
}

pub fn shuffle_case() -> impl Strategy<Value = ShuffleCase> {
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
                input: rng.codes(in_h * in_w * in_c),
                cuts,
            }
        })
}

pub fn check_shuffle(case: &ShuffleCase, paths: &[Kernels]) {
    let s = &case.shape;
    let (out_h, out_w, out_c) = s.output_dims().unwrap();
    let row = out_w * out_c;
    let mut full = vec![0i8; out_h * row];
    pixel_shuffle_s8(s, &case.input, &mut full, &mut []).unwrap();
    check_paths("pixel_shuffle", paths, (out_h, row), &[&case.cuts], &full, |k, r, o| {
        (k.table().pixel_shuffle_s8)(s, &case.input, r, o, &mut [])
    });
}

// ---------------------------------------------------------------------------------------------
// Errors of resize and pixel shuffle

/// Every path's resize and pixel-shuffle parts give the exact error of a bad call and leave the
/// output untouched.
pub fn check_resize_and_shuffle_errors(paths: &[Kernels]) {
    let rs = ResampleShape {
        in_h: 2,
        in_w: 3,
        channels: 4,
        out_h: 5,
        out_w: 6,
    };
    let ri = vec![0i8; 24];
    let resize_cases = [
        (
            ResampleShape { out_w: 0, ..rs },
            &ri[..],
            0..0,
            0,
            KernelError::ZeroDimension(Dim::OutputWidth),
        ),
        (rs, &ri[..23], 0..5, 120, buffer_len(Buffer::Input, 24, 23)),
        (rs, &ri, 4..6, 48, part_range(4, 6, 5)),
        (rs, &ri, 4..5, 23, buffer_len(Buffer::Output, 24, 23)),
    ];
    for (s, x, r, n, want) in resize_cases {
        refuses("resize", paths, want, (n, 0x33i8), |k, o| {
            (k.table().resize_bilinear_s8)(&s, x, r.clone(), o, &mut [])
        });
    }
    let ps = PixelShuffleShape {
        in_h: 2,
        in_w: 3,
        in_c: 8,
        factor: 2,
    };
    let pi = vec![0i8; 48];
    let shuffle_cases = [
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
        (ps, &pi[..47], 0..4, 48, buffer_len(Buffer::Input, 48, 47)),
        (ps, &pi, 2..5, 36, part_range(2, 5, 4)),
        (ps, &pi, 1..2, 11, buffer_len(Buffer::Output, 12, 11)),
    ];
    for (s, x, r, n, want) in shuffle_cases {
        refuses("pixel_shuffle", paths, want, (n, 0x33i8), |k, o| {
            (k.table().pixel_shuffle_s8)(&s, x, r.clone(), o, &mut [])
        });
    }
}

// ---------------------------------------------------------------------------------------------
// Max pool

#[derive(Clone, Debug)]
pub struct PoolCase {
    pub shape: MaxPoolShape,
    pub input: Vec<i8>,
    pub cuts: Vec<usize>,
}

/// Windows 1..=4 on each axis, strides 1..=3, padding on each side below the window (so border
/// windows are clipped and never empty), maps down to 1 pixel, channels of every SIMD width
/// class; codes uniform or mostly negative (a border window of negative codes must give their
/// largest, not 0).
pub fn pool_case() -> impl Strategy<Value = PoolCase> {
    (
        (1usize..=9, 1usize..=9, 1usize..=4, 1usize..=4, 1usize..=3, 1usize..=3),
        (
            (0usize..4, 0usize..4, 0usize..4, 0usize..4),
            channels(),
            any::<u64>(),
            any::<bool>(),
        ),
        cuts(),
    )
        .prop_map(
            |((in_h, in_w, kh, kw, sh, sw), ((t, b, l, r), c, seed, negative), cuts)| {
                let mut rng = Rng::new(seed);
                let shape = MaxPoolShape {
                    in_h,
                    in_w,
                    channels: c,
                    kernel_h: kh,
                    kernel_w: kw,
                    stride_h: sh,
                    stride_w: sw,
                    padding: Padding {
                        top: t % kh,
                        bottom: b % kh,
                        left: l % kw,
                        right: r % kw,
                    },
                };
                let n = in_h * in_w * c;
                let input = if negative {
                    rng.codes_in(n, -128, -100)
                } else {
                    rng.codes(n)
                };
                PoolCase { shape, input, cuts }
            },
        )
}

pub fn check_pool(case: &PoolCase, paths: &[Kernels]) {
    let s = &case.shape;
    let Ok((out_h, out_w)) = s.output_dims() else {
        return; // a window larger than the padded input: refused alike (see the errors test)
    };
    let row = out_w * s.channels;
    let mut full = vec![0i8; out_h * row];
    max_pool_s8(s, &case.input, &mut full, &mut []).unwrap();
    check_paths("max_pool", paths, (out_h, row), &[&case.cuts], &full, |k, r, o| {
        (k.table().max_pool_s8)(s, &case.input, r, o, &mut [])
    });
}

/// Every path's max-pool part gives the reference's error for a bad call and writes nothing.
pub fn check_pool_errors(paths: &[Kernels]) {
    let s = MaxPoolShape::new(4, 6, 3, 3, 2, 1); // out 2 x 3
    let x = [0i8; 72];
    let cases = [
        (
            MaxPoolShape {
                padding: Padding::symmetric(3),
                ..s
            },
            &x[..],
            0..1,
            9,
            KernelError::PaddingNotSmallerThanWindow(Dim::KernelHeight),
        ),
        (s, &x[..71], 0..2, 18, buffer_len(Buffer::Input, 72, 71)),
        (s, &x[..], 1..3, 9, part_range(1, 3, 2)),
        (s, &x[..], 1..2, 8, buffer_len(Buffer::Output, 9, 8)),
    ];
    for (sh, x, r, n, want) in cases {
        refuses("max_pool", paths, want, (n, 0x33i8), |k, o| {
            (k.table().max_pool_s8)(&sh, x, r.clone(), o, &mut [])
        });
    }
}
