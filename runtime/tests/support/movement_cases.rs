//! The cases of `tests/paths_movement.rs` (the `concat_channels_s8` and `slice_channels_s8` part
//! kernels): the cases, their strategies, and the checks of every path's parts against the
//! reference's full call, byte for byte, and of the errors of bad calls.

use ctadepth_runtime::kernels::path::Kernels;
use ctadepth_runtime::kernels::reference::movement::{
    concat_channels_s8, slice_channels_s8, ConcatInput, ConcatShape, RequantS8Params, SliceShape,
};
use ctadepth_runtime::quant::Multiplier;
use proptest::prelude::*;

use super::elementwise_cases::{requant_s8_params, Faults};
use super::paths::{check_paths, same_faults};
use super::rng::{codes_strategy, cuts, Codes, Rng};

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
