//! Movement, resampling, norm and Q15 GRU reference kernels: hand cases with exact codes, naive
//! CHW implementations, float (f64, PyTorch semantics) references within ±1 code, extremes and
//! error paths (public API only). Run with `--nocapture` to see the measured accuracy.

mod support;

use ctadepth_runtime::kernels::reference::gru::{
    add_s16, build_lut_s8_to_s16, gru_update_q15, gru_update_q15_one, lut_s8_to_s16, mul_q15, mul_q15_one,
    AddS16Params, Q15_SCALE,
};
use ctadepth_runtime::kernels::reference::movement::{
    adaptive_avg_pool_s8, adaptive_bin, concat_channels_s8, crop_s8, pad_bottom_right_s8, pixel_shuffle_s8,
    requantize_s16_s8, requantize_s8_s16, requantize_s8_s8, resize_bilinear_s8, resize_tap, slice_channels_s8,
    ConcatInput, ConcatShape, CropShape, PadShape, PixelShuffleShape, RequantS16S8Params, RequantS8Params,
    RequantS8S16Params, ResampleShape, SliceShape, MAX_RESAMPLE_DIM,
};
use ctadepth_runtime::kernels::reference::norm::{
    eps_to_fixed, group_norm_s8, inverse_std, isqrt_u64, layer_norm_s8, mul_multipliers, GroupNormShape,
    LayerNormShape, NormBuildError, NormChannel, NormParams, GAMMA_MAX_SHIFT, MAX_EPS_CODES, NORM_MAX_LEN,
};
use ctadepth_runtime::kernels::{Buffer, Dim, ElementwiseShape, KernelError, Operand, OutputRange};
use ctadepth_runtime::quant::{requantize, Multiplier, MultiplierError};
use support::paths::buffer_len;
use support::quantize_f;
use support::rng::Rng;

// ---------------------------------------------------------------------------------------------
// Helpers

/// Max |error| and the fraction exact of integer results against a reference.
#[derive(Default)]
struct Stats {
    n: u64,
    exact: u64,
    max: i64,
}

impl Stats {
    fn add(&mut self, got: i64, want: i64) {
        let e = (got - want).abs();
        self.n += 1;
        if e == 0 {
            self.exact += 1;
        }
        self.max = self.max.max(e);
    }
    fn report(&self, name: &str, tol: i64) {
        println!(
            "{name}: {} values, max |error| {} code(s), {:.4}% exact",
            self.n,
            self.max,
            100.0 * self.exact as f64 / self.n.max(1) as f64
        );
        assert!(self.n > 0, "{name}: nothing compared");
        assert!(self.max <= tol, "{name}: max error {} above {tol}", self.max);
    }
}

/// Runs `f` on an output filled with `sentinel` and checks that it fails with `expected` and
/// leaves the output untouched.
fn expect_err<T: Copy + PartialEq + std::fmt::Debug>(
    what: &str,
    expected: KernelError,
    sentinel: T,
    len: usize,
    f: impl FnOnce(&mut [T]) -> Result<(), KernelError>,
) {
    let mut out = vec![sentinel; len];
    assert_eq!(f(&mut out), Err(expected), "{what}");
    assert!(out.iter().all(|&v| v == sentinel), "{what}: output written");
}

fn nhwc_to_chw(x: &[i8], h: usize, w: usize, c: usize) -> Vec<i8> {
    let mut out = vec![0; x.len()];
    for y in 0..h {
        for xx in 0..w {
            for ch in 0..c {
                out[(ch * h + y) * w + xx] = x[(y * w + xx) * c + ch];
            }
        }
    }
    out
}

fn chw_to_nhwc(x: &[i8], c: usize, h: usize, w: usize) -> Vec<i8> {
    let mut out = vec![0; x.len()];
    for ch in 0..c {
        for y in 0..h {
            for xx in 0..w {
                out[(y * w + xx) * c + ch] = x[(ch * h + y) * w + xx];
            }
        }
    }
    out
}

const BAD_MULTIPLIER: Multiplier = Multiplier { mantissa: 5, shift: 0 };

// ---------------------------------------------------------------------------------------------
// Requantization copies

#[test]
fn requantize_hand_cases() {
    let mut s = [0u8; 0];
    // m = 2, z_in = 10, z_out = -5.
    let p = RequantS8Params::from_scales(0.5, 10, 0.25, -5).unwrap();
    let mut out = [0i8; 4];
    requantize_s8_s8(&ElementwiseShape::new(4), &p, &[20, 10, 127, -128], &mut out, &mut s).unwrap();
    assert_eq!(out, [15, -5, 127, -128]);
    // m = 1/2: ties toward +inf (1.5 -> 2, -1.5 -> -1).
    let p = RequantS8Params::from_scales(0.5, 0, 1.0, 0).unwrap();
    let mut out = [0i8; 4];
    requantize_s8_s8(&ElementwiseShape::new(4), &p, &[3, -3, 1, -1], &mut out, &mut s).unwrap();
    assert_eq!(out, [2, -1, 1, 0]);

    // Q15 -> int8 with s_out = 2^-7 (m = 2^-8): 128 -> 0.5 -> 1, -128 -> -0.5 -> 0.
    let p = RequantS16S8Params::from_scales(Q15_SCALE, 1.0 / 128.0, 3).unwrap();
    let mut out = [0i8; 5];
    requantize_s16_s8(
        &ElementwiseShape::new(5),
        &p,
        &[128, -128, 32767, -32768, 0],
        &mut out,
        &mut s,
    )
    .unwrap();
    assert_eq!(out, [4, 3, 127, -125, 3]);

    // int8 -> int16: (13 - 3) · 100 = 1000; saturation at both ends.
    let p = RequantS8S16Params::from_scales(0.1, 3, 0.001).unwrap();
    let mut out = [0i16; 2];
    requantize_s8_s16(&ElementwiseShape::new(2), &p, &[13, -7], &mut out, &mut s).unwrap();
    assert_eq!(out, [1000, -1000]);
    let p = RequantS8S16Params::from_scales(1.0, 0, Q15_SCALE).unwrap();
    let mut out = [0i16; 4];
    requantize_s8_s16(&ElementwiseShape::new(4), &p, &[127, -128, 1, -1], &mut out, &mut s).unwrap();
    assert_eq!(out, [32767, -32768, 32767, -32768]);
    let p = RequantS8S16Params::from_scales(1.0, -128, 1.0 / 128.0).unwrap();
    let mut out = [0i16; 2];
    requantize_s8_s16(&ElementwiseShape::new(2), &p, &[127, -128], &mut out, &mut s).unwrap();
    assert_eq!(out, [255 * 128, 0]);
}

#[test]
fn requantize_random_against_float() {
    let mut rng = Rng(0x1234_5678_9ABC_DEF1);
    let all: Vec<i8> = (-128..=127).collect();
    let shape = ElementwiseShape::new(256);
    let (mut st88, mut st168, mut st816) = (Stats::default(), Stats::default(), Stats::default());
    for _ in 0..400 {
        let (s_in, s_out) = (rng.log_real(1e-3, 1.0), rng.log_real(1e-3, 1.0));
        let (z_in, z_out) = (rng.zero_point(), rng.zero_point());
        let p = RequantS8Params::from_scales(s_in, z_in, s_out, z_out).unwrap();
        let mut out = vec![0i8; 256];
        requantize_s8_s8(&shape, &p, &all, &mut out, &mut []).unwrap();
        for (&x, &y) in all.iter().zip(&out) {
            let want = quantize_f(s_in * (x as i32 - z_in) as f64 / s_out + z_out as f64, -128, 127);
            st88.add(y as i64, want as i64);
        }

        let p = RequantS8S16Params::from_scales(s_in, z_in, s_out * 1e-3).unwrap();
        let mut out = vec![0i16; 256];
        requantize_s8_s16(&shape, &p, &all, &mut out, &mut []).unwrap();
        for (&x, &y) in all.iter().zip(&out) {
            let want = quantize_f(s_in * (x as i32 - z_in) as f64 / (s_out * 1e-3), -32768, 32767);
            st816.add(y as i64, want as i64);
        }

        let s16 = rng.log_real(1e-6, 1e-2);
        let p = RequantS16S8Params::from_scales(s16, s_out, z_out).unwrap();
        let xs: Vec<i16> = (0..256)
            .map(|i| match i {
                0 => i16::MIN,
                1 => i16::MAX,
                _ => rng.int(-32768, 32767) as i16,
            })
            .collect();
        let mut out = vec![0i8; 256];
        requantize_s16_s8(&shape, &p, &xs, &mut out, &mut []).unwrap();
        for (&x, &y) in xs.iter().zip(&out) {
            let want = quantize_f(s16 * x as f64 / s_out + z_out as f64, -128, 127);
            st168.add(y as i64, want as i64);
        }
    }
    st88.report("requantize_s8_s8 vs float", 1);
    st816.report("requantize_s8_s16 vs float", 1);
    st168.report("requantize_s16_s8 vs float", 1);
}

#[test]
fn requantize_error_paths() {
    let sh = ElementwiseShape::new(3);
    let p = RequantS8Params::from_scales(0.1, 0, 0.2, 0).unwrap();
    let x = [1i8, 2, 3];
    expect_err("zero length", KernelError::ZeroDimension(Dim::Length), 9i8, 0, |o| {
        requantize_s8_s8(&ElementwiseShape::new(0), &p, &[], o, &mut [])
    });
    expect_err("input length", buffer_len(Buffer::Input, 3, 2), 9i8, 3, |o| {
        requantize_s8_s8(&sh, &p, &x[..2], o, &mut [])
    });
    expect_err("output length", buffer_len(Buffer::Output, 3, 4), 9i8, 4, |o| {
        requantize_s8_s8(&sh, &p, &x, o, &mut [])
    });
    let bad = RequantS8Params {
        input_zero_point: 128,
        ..p
    };
    expect_err(
        "input zero point",
        KernelError::ZeroPointOutOfRange {
            operand: Operand::Input,
            value: 128,
        },
        9i8,
        3,
        |o| requantize_s8_s8(&sh, &bad, &x, o, &mut []),
    );
    let bad = RequantS8Params {
        output_zero_point: -129,
        ..p
    };
    expect_err(
        "output zero point",
        KernelError::ZeroPointOutOfRange {
            operand: Operand::Output,
            value: -129,
        },
        9i8,
        3,
        |o| requantize_s8_s8(&sh, &bad, &x, o, &mut []),
    );
    let bad = RequantS8Params {
        multiplier: BAD_MULTIPLIER,
        ..p
    };
    let inv = KernelError::InvalidMultiplier {
        operand: Operand::Output,
        index: 0,
    };
    expect_err("multiplier", inv, 9i8, 3, |o| {
        requantize_s8_s8(&sh, &bad, &x, o, &mut [])
    });

    let p16 = RequantS16S8Params::from_scales(1e-3, 0.1, 0).unwrap();
    let x16 = [1i16, 2, 3];
    expect_err("s16 input length", buffer_len(Buffer::Input, 3, 1), 9i8, 3, |o| {
        requantize_s16_s8(&sh, &p16, &x16[..1], o, &mut [])
    });
    let bad = RequantS16S8Params {
        multiplier: BAD_MULTIPLIER,
        ..p16
    };
    expect_err("s16 multiplier", inv, 9i8, 3, |o| {
        requantize_s16_s8(&sh, &bad, &x16, o, &mut [])
    });
    let bad = RequantS16S8Params {
        output_zero_point: 300,
        ..p16
    };
    expect_err(
        "s16 zero point",
        KernelError::ZeroPointOutOfRange {
            operand: Operand::Output,
            value: 300,
        },
        9i8,
        3,
        |o| requantize_s16_s8(&sh, &bad, &x16, o, &mut []),
    );
    let p816 = RequantS8S16Params::from_scales(0.1, 0, 1e-3).unwrap();
    expect_err(
        "s8->s16 output length",
        buffer_len(Buffer::Output, 3, 2),
        9i16,
        2,
        |o| requantize_s8_s16(&sh, &p816, &x, o, &mut []),
    );
    let bad = RequantS8S16Params {
        multiplier: BAD_MULTIPLIER,
        ..p816
    };
    expect_err("s8->s16 multiplier", inv, 9i16, 3, |o| {
        requantize_s8_s16(&sh, &bad, &x, o, &mut [])
    });

    // Offline constructors reject bad scales and unrepresentable multipliers.
    assert!(matches!(
        RequantS8Params::from_scales(0.0, 0, 1.0, 0),
        Err(MultiplierError::NotFiniteOrNegative(_))
    ));
    assert!(matches!(
        RequantS16S8Params::from_scales(1.0, f64::NAN, 0),
        Err(MultiplierError::NotFiniteOrNegative(_))
    ));
    assert!(matches!(
        RequantS8S16Params::from_scales(1.0, 0, 1e-10),
        Err(MultiplierError::TooLarge(_))
    ));
}

// ---------------------------------------------------------------------------------------------
// Concat and slice

#[test]
fn concat_hand_case() {
    // 1 x 2 pixels; A has 1 channel (copied), B has 2 channels requantized with m = 2.
    let a = [5i8, -6];
    let b = [1i8, 2, 3, 4];
    let rb = RequantS8Params::from_scales(0.2, 1, 0.1, 0).unwrap();
    let inputs = [
        ConcatInput {
            data: &a,
            channels: 1,
            requant: None,
        },
        ConcatInput {
            data: &b,
            channels: 2,
            requant: Some(rb),
        },
    ];
    let mut out = [0i8; 6];
    concat_channels_s8(&ConcatShape { h: 1, w: 2 }, &inputs, &mut out, &mut []).unwrap();
    assert_eq!(out, [5, 0, 2, -6, 4, 6]);
}

/// Naive CHW concat: requantize each input element, stack the CHW arrays.
fn concat_naive(h: usize, w: usize, inputs: &[ConcatInput<'_>]) -> Vec<i8> {
    let mut chw = Vec::new();
    let mut total = 0;
    for inp in inputs {
        let mut x = nhwc_to_chw(inp.data, h, w, inp.channels);
        if let Some(r) = inp.requant {
            for v in x.iter_mut() {
                *v = requantize(
                    *v as i32 - r.input_zero_point,
                    r.multiplier,
                    r.output_zero_point,
                    -128,
                    127,
                ) as i8;
            }
        }
        chw.extend(x);
        total += inp.channels;
    }
    chw_to_nhwc(&chw, total, h, w)
}

#[test]
fn concat_and_slice_random_against_naive() {
    let mut rng = Rng(0xC0FF_EE00_1234_5678);
    let mut float = Stats::default();
    for _ in 0..300 {
        let (h, w) = (rng.usize(1, 6), rng.usize(1, 6));
        let k = rng.usize(1, 5);
        let s_out = rng.log_real(0.01, 0.1);
        let z_out = rng.zero_point();
        let mut datas = Vec::new();
        let mut metas = Vec::new();
        for _ in 0..k {
            let c = rng.usize(1, 7);
            datas.push(rng.codes(h * w * c));
            let req = if rng.int(0, 1) == 0 {
                None
            } else {
                let (s_in, z_in) = (rng.log_real(0.01, 0.1), rng.zero_point());
                Some((
                    s_in,
                    z_in,
                    RequantS8Params::from_scales(s_in, z_in, s_out, z_out).unwrap(),
                ))
            };
            metas.push((c, req));
        }
        let inputs: Vec<ConcatInput<'_>> = datas
            .iter()
            .zip(&metas)
            .map(|(d, &(c, r))| ConcatInput {
                data: d,
                channels: c,
                requant: r.map(|t| t.2),
            })
            .collect();
        let total: usize = metas.iter().map(|m| m.0).sum();
        let mut out = vec![0i8; h * w * total];
        concat_channels_s8(&ConcatShape { h, w }, &inputs, &mut out, &mut []).unwrap();
        assert_eq!(out, concat_naive(h, w, &inputs));
        // Requantized channels against float.
        let mut off = 0;
        for (d, &(c, r)) in datas.iter().zip(&metas) {
            if let Some((s_in, z_in, _)) = r {
                for p in 0..h * w {
                    for ch in 0..c {
                        let x = d[p * c + ch] as i32;
                        let want = quantize_f(s_in * (x - z_in) as f64 / s_out + z_out as f64, -128, 127);
                        float.add(out[p * total + off + ch] as i64, want as i64);
                    }
                }
            }
            off += c;
        }

        // Slice the concatenated map back into its inputs (no requant) and an arbitrary range
        // with requantization.
        let mut off = 0;
        for (d, &(c, r)) in datas.iter().zip(&metas) {
            if r.is_none() {
                let shape = SliceShape {
                    in_h: h,
                    in_w: w,
                    channels: total,
                    start: off,
                    len: c,
                };
                let mut back = vec![0i8; h * w * c];
                slice_channels_s8(&shape, None, &out, &mut back, &mut []).unwrap();
                assert_eq!(&back, d);
            }
            off += c;
        }
        let start = rng.usize(0, total - 1);
        let len = rng.usize(1, total - start);
        let r = RequantS8Params::from_scales(s_out, z_out, rng.log_real(0.01, 0.1), rng.zero_point()).unwrap();
        let shape = SliceShape {
            in_h: h,
            in_w: w,
            channels: total,
            start,
            len,
        };
        let mut got = vec![0i8; h * w * len];
        slice_channels_s8(&shape, Some(&r), &out, &mut got, &mut []).unwrap();
        let chw = nhwc_to_chw(&out, h, w, total);
        let sliced: Vec<i8> = chw[start * h * w..(start + len) * h * w]
            .iter()
            .map(|&v| {
                requantize(
                    v as i32 - r.input_zero_point,
                    r.multiplier,
                    r.output_zero_point,
                    -128,
                    127,
                ) as i8
            })
            .collect();
        assert_eq!(got, chw_to_nhwc(&sliced, len, h, w));
    }
    float.report("concat requantized inputs vs float", 1);
}

#[test]
fn concat_and_slice_extremes() {
    // Single pixel, single channel inputs; codes at the ends; requant with zero points at the ends.
    let a = [-128i8];
    let b = [127i8];
    let r = RequantS8Params::from_scales(1.0, -128, 1.0, 127).unwrap();
    let inputs = [
        ConcatInput {
            data: &a,
            channels: 1,
            requant: Some(r),
        },
        ConcatInput {
            data: &b,
            channels: 1,
            requant: Some(r),
        },
        ConcatInput {
            data: &b,
            channels: 1,
            requant: None,
        },
    ];
    let mut out = [0i8; 3];
    concat_channels_s8(&ConcatShape { h: 1, w: 1 }, &inputs, &mut out, &mut []).unwrap();
    assert_eq!(out, [127, 127, 127]);
    let mut one = [0i8; 1];
    let shape = SliceShape {
        in_h: 1,
        in_w: 1,
        channels: 1,
        start: 0,
        len: 1,
    };
    slice_channels_s8(&shape, None, &[-128], &mut one, &mut []).unwrap();
    assert_eq!(one, [-128]);
    let r = RequantS8Params::from_scales(1.0, 127, 1.0, -128).unwrap();
    slice_channels_s8(&shape, Some(&r), &[-128], &mut one, &mut []).unwrap();
    assert_eq!(one, [-128]);
}

#[test]
fn concat_and_slice_error_paths() {
    let a = [1i8; 4];
    let sh = ConcatShape { h: 2, w: 1 };
    let inp = |data: &'static [i8], channels, requant| ConcatInput {
        data,
        channels,
        requant,
    };
    static A: [i8; 4] = [1; 4];
    expect_err(
        "no inputs",
        KernelError::ZeroDimension(Dim::OutputChannels),
        7i8,
        0,
        |o| concat_channels_s8(&sh, &[], o, &mut []),
    );
    expect_err("zero h", KernelError::ZeroDimension(Dim::InputHeight), 7i8, 4, |o| {
        concat_channels_s8(&ConcatShape { h: 0, w: 1 }, &[inp(&A, 2, None)], o, &mut [])
    });
    expect_err(
        "zero channels",
        KernelError::ZeroDimension(Dim::InputChannels),
        7i8,
        4,
        |o| concat_channels_s8(&sh, &[inp(&A, 2, None), inp(&A, 0, None)], o, &mut []),
    );
    expect_err("input length", buffer_len(Buffer::Input, 6, 4), 7i8, 10, |o| {
        concat_channels_s8(&sh, &[inp(&A, 2, None), inp(&A, 3, None)], o, &mut [])
    });
    expect_err("output length", buffer_len(Buffer::Output, 8, 7), 7i8, 7, |o| {
        concat_channels_s8(&sh, &[inp(&A, 2, None), inp(&A, 2, None)], o, &mut [])
    });
    let bad = RequantS8Params {
        input_zero_point: 0,
        output_zero_point: 0,
        multiplier: BAD_MULTIPLIER,
    };
    expect_err(
        "bad requant",
        KernelError::InvalidMultiplier {
            operand: Operand::Output,
            index: 0,
        },
        7i8,
        8,
        |o| concat_channels_s8(&sh, &[inp(&A, 2, None), inp(&A, 2, Some(bad))], o, &mut []),
    );
    // Output length overflow.
    let huge = ConcatShape { h: usize::MAX, w: 2 };
    expect_err("overflow", KernelError::LengthOverflow(Buffer::Output), 7i8, 1, |o| {
        concat_channels_s8(&huge, &[inp(&A, 2, None)], o, &mut [])
    });

    let ok = SliceShape {
        in_h: 2,
        in_w: 1,
        channels: 2,
        start: 1,
        len: 1,
    };
    expect_err(
        "slice len 0",
        KernelError::ZeroDimension(Dim::OutputChannels),
        7i8,
        2,
        |o| slice_channels_s8(&SliceShape { len: 0, ..ok }, None, &a, o, &mut []),
    );
    expect_err(
        "slice past the end",
        KernelError::DimensionTooLarge {
            dim: Dim::OutputChannels,
            max: 1,
        },
        7i8,
        4,
        |o| slice_channels_s8(&SliceShape { len: 2, ..ok }, None, &a, o, &mut []),
    );
    expect_err(
        "slice start past the end",
        KernelError::DimensionTooLarge {
            dim: Dim::OutputChannels,
            max: 0,
        },
        7i8,
        2,
        |o| slice_channels_s8(&SliceShape { start: 5, ..ok }, None, &a, o, &mut []),
    );
    expect_err("slice input length", buffer_len(Buffer::Input, 4, 3), 7i8, 2, |o| {
        slice_channels_s8(&ok, None, &a[..3], o, &mut [])
    });
    expect_err("slice output length", buffer_len(Buffer::Output, 2, 3), 7i8, 3, |o| {
        slice_channels_s8(&ok, None, &a, o, &mut [])
    });
    expect_err(
        "slice bad requant",
        KernelError::InvalidMultiplier {
            operand: Operand::Output,
            index: 0,
        },
        7i8,
        2,
        |o| slice_channels_s8(&ok, Some(&bad), &a, o, &mut []),
    );
}

// ---------------------------------------------------------------------------------------------
// Pad, crop, pixel shuffle

#[test]
fn pad_and_crop_hand_cases() {
    let shape = PadShape {
        in_h: 2,
        in_w: 2,
        channels: 1,
        pad_bottom: 1,
        pad_right: 1,
    };
    let mut out = [0i8; 9];
    pad_bottom_right_s8(&shape, -7, &[1, 2, 3, 4], &mut out, &mut []).unwrap();
    assert_eq!(out, [1, 2, -7, 3, 4, -7, -7, -7, -7]);
    // No padding: a copy.
    let mut out = [0i8; 4];
    let none = PadShape {
        pad_bottom: 0,
        pad_right: 0,
        ..shape
    };
    pad_bottom_right_s8(&none, 0, &[1, 2, 3, 4], &mut out, &mut []).unwrap();
    assert_eq!(out, [1, 2, 3, 4]);

    // 3 x 3 x 2 input, crop the 2 x 1 window at (1, 2).
    let input: Vec<i8> = (0..18).collect();
    let crop = CropShape {
        in_h: 3,
        in_w: 3,
        channels: 2,
        top: 1,
        left: 2,
        out_h: 2,
        out_w: 1,
    };
    let mut out = [0i8; 4];
    crop_s8(&crop, &input, &mut out, &mut []).unwrap();
    assert_eq!(out, [10, 11, 16, 17]);
}

#[test]
fn pad_and_crop_random_against_naive() {
    let mut rng = Rng(0xDEAD_BEEF_0BAD_F00D);
    for _ in 0..300 {
        let (h, w, c) = (rng.usize(1, 7), rng.usize(1, 7), rng.usize(1, 5));
        let x = rng.codes(h * w * c);
        let (pb, pr) = (rng.usize(0, 4), rng.usize(0, 4));
        let z = rng.zero_point();
        let shape = PadShape {
            in_h: h,
            in_w: w,
            channels: c,
            pad_bottom: pb,
            pad_right: pr,
        };
        let (oh, ow) = (h + pb, w + pr);
        let mut out = vec![0i8; oh * ow * c];
        pad_bottom_right_s8(&shape, z, &x, &mut out, &mut []).unwrap();
        for y in 0..oh {
            for xx in 0..ow {
                for ch in 0..c {
                    let want = if y < h && xx < w {
                        x[(y * w + xx) * c + ch]
                    } else {
                        z as i8
                    };
                    assert_eq!(out[(y * ow + xx) * c + ch], want);
                }
            }
        }
        // Cropping the padded map at (0, 0) gives the input back.
        let crop = CropShape {
            in_h: oh,
            in_w: ow,
            channels: c,
            top: 0,
            left: 0,
            out_h: h,
            out_w: w,
        };
        let mut back = vec![0i8; h * w * c];
        crop_s8(&crop, &out, &mut back, &mut []).unwrap();
        assert_eq!(back, x);
        // A random crop.
        let (top, left) = (rng.usize(0, h - 1), rng.usize(0, w - 1));
        let (ch_, cw) = (rng.usize(1, h - top), rng.usize(1, w - left));
        let crop = CropShape {
            in_h: h,
            in_w: w,
            channels: c,
            top,
            left,
            out_h: ch_,
            out_w: cw,
        };
        let mut got = vec![0i8; ch_ * cw * c];
        crop_s8(&crop, &x, &mut got, &mut []).unwrap();
        for y in 0..ch_ {
            for xx in 0..cw {
                for k in 0..c {
                    assert_eq!(got[(y * cw + xx) * c + k], x[((top + y) * w + left + xx) * c + k]);
                }
            }
        }
    }
}

#[test]
fn pad_and_crop_error_paths() {
    let x = [1i8; 4];
    let shape = PadShape {
        in_h: 2,
        in_w: 2,
        channels: 1,
        pad_bottom: 1,
        pad_right: 0,
    };
    expect_err(
        "pad zero point",
        KernelError::ZeroPointOutOfRange {
            operand: Operand::Input,
            value: 128,
        },
        5i8,
        6,
        |o| pad_bottom_right_s8(&shape, 128, &x, o, &mut []),
    );
    expect_err("pad input length", buffer_len(Buffer::Input, 4, 3), 5i8, 6, |o| {
        pad_bottom_right_s8(&shape, 0, &x[..3], o, &mut [])
    });
    expect_err("pad output length", buffer_len(Buffer::Output, 6, 4), 5i8, 4, |o| {
        pad_bottom_right_s8(&shape, 0, &x, o, &mut [])
    });
    expect_err(
        "pad zero channels",
        KernelError::ZeroDimension(Dim::InputChannels),
        5i8,
        6,
        |o| pad_bottom_right_s8(&PadShape { channels: 0, ..shape }, 0, &x, o, &mut []),
    );
    expect_err(
        "pad overflow",
        KernelError::DimensionOverflow(Dim::InputWidth),
        5i8,
        6,
        |o| {
            pad_bottom_right_s8(
                &PadShape {
                    pad_right: usize::MAX,
                    ..shape
                },
                0,
                &x,
                o,
                &mut [],
            )
        },
    );

    let crop = CropShape {
        in_h: 2,
        in_w: 2,
        channels: 1,
        top: 1,
        left: 0,
        out_h: 1,
        out_w: 2,
    };
    expect_err(
        "crop too high",
        KernelError::DimensionTooLarge {
            dim: Dim::OutputHeight,
            max: 1,
        },
        5i8,
        4,
        |o| crop_s8(&CropShape { out_h: 2, ..crop }, &x, o, &mut []),
    );
    expect_err(
        "crop too wide",
        KernelError::DimensionTooLarge {
            dim: Dim::OutputWidth,
            max: 0,
        },
        5i8,
        2,
        |o| crop_s8(&CropShape { left: 3, ..crop }, &x, o, &mut []),
    );
    expect_err(
        "crop zero out",
        KernelError::ZeroDimension(Dim::OutputWidth),
        5i8,
        2,
        |o| crop_s8(&CropShape { out_w: 0, ..crop }, &x, o, &mut []),
    );
    expect_err("crop output length", buffer_len(Buffer::Output, 2, 3), 5i8, 3, |o| {
        crop_s8(&crop, &x, o, &mut [])
    });
    expect_err("crop input length", buffer_len(Buffer::Input, 4, 5), 5i8, 2, |o| {
        crop_s8(&crop, &[0; 5], o, &mut [])
    });
}

/// Naive CHW pixel shuffle: `out[c][f·h + i][f·w + j] = in[f²·c + f·i + j][h][w]`.
fn pixel_shuffle_naive(x_nhwc: &[i8], h: usize, w: usize, c_in: usize, f: usize) -> Vec<i8> {
    let x = nhwc_to_chw(x_nhwc, h, w, c_in);
    let c_out = c_in / (f * f);
    let (oh, ow) = (f * h, f * w);
    let mut out = vec![0i8; x.len()];
    for c in 0..c_out {
        for y in 0..h {
            for xx in 0..w {
                for i in 0..f {
                    for j in 0..f {
                        out[(c * oh + f * y + i) * ow + f * xx + j] = x[((f * f * c + f * i + j) * h + y) * w + xx];
                    }
                }
            }
        }
    }
    chw_to_nhwc(&out, c_out, oh, ow)
}

#[test]
fn pixel_shuffle_hand_and_random() {
    // 1 x 1 x 4, f = 2 -> 2 x 2 x 1: channel f·i + j goes to (i, j).
    let shape = PixelShuffleShape {
        in_h: 1,
        in_w: 1,
        in_c: 4,
        factor: 2,
    };
    let mut out = [0i8; 4];
    pixel_shuffle_s8(&shape, &[10, 11, 12, 13], &mut out, &mut []).unwrap();
    assert_eq!(out, [10, 11, 12, 13]);
    // 1 x 2 x 8 (2 output channels), f = 2: out[i][2w + j][c] = in[w][4c + 2i + j].
    let shape = PixelShuffleShape {
        in_h: 1,
        in_w: 2,
        in_c: 8,
        factor: 2,
    };
    let input: Vec<i8> = (0..16).collect();
    let mut out = [0i8; 16];
    pixel_shuffle_s8(&shape, &input, &mut out, &mut []).unwrap();
    assert_eq!(out, [0, 4, 1, 5, 8, 12, 9, 13, 2, 6, 3, 7, 10, 14, 11, 15]);

    let mut rng = Rng(0x5EED_5EED_5EED_5EED);
    for _ in 0..300 {
        let f = rng.usize(1, 4);
        let (h, w, co) = (rng.usize(1, 5), rng.usize(1, 5), rng.usize(1, 4));
        let c_in = co * f * f;
        let x = rng.codes(h * w * c_in);
        let shape = PixelShuffleShape {
            in_h: h,
            in_w: w,
            in_c: c_in,
            factor: f,
        };
        assert_eq!(shape.output_dims().unwrap(), (f * h, f * w, co));
        let mut out = vec![0i8; x.len()];
        pixel_shuffle_s8(&shape, &x, &mut out, &mut []).unwrap();
        assert_eq!(out, pixel_shuffle_naive(&x, h, w, c_in, f));
        if f == 1 {
            assert_eq!(out, x);
        }
    }

    let shape = PixelShuffleShape {
        in_h: 1,
        in_w: 1,
        in_c: 6,
        factor: 2,
    };
    expect_err(
        "not divisible",
        KernelError::NotDivisible {
            dim: Dim::InputChannels,
            divisor: 4,
        },
        3i8,
        6,
        |o| pixel_shuffle_s8(&shape, &[0; 6], o, &mut []),
    );
    expect_err("factor 0", KernelError::ZeroDimension(Dim::Factor), 3i8, 6, |o| {
        pixel_shuffle_s8(&PixelShuffleShape { factor: 0, ..shape }, &[0; 6], o, &mut [])
    });
    expect_err(
        "factor overflow",
        KernelError::DimensionOverflow(Dim::Factor),
        3i8,
        6,
        |o| {
            pixel_shuffle_s8(
                &PixelShuffleShape {
                    factor: usize::MAX,
                    ..shape
                },
                &[0; 6],
                o,
                &mut [],
            )
        },
    );
    let ok = PixelShuffleShape { in_c: 8, ..shape };
    expect_err("output length", buffer_len(Buffer::Output, 8, 7), 3i8, 7, |o| {
        pixel_shuffle_s8(&ok, &[0; 8], o, &mut [])
    });
    expect_err("input length", buffer_len(Buffer::Input, 8, 9), 3i8, 8, |o| {
        pixel_shuffle_s8(&ok, &[0; 9], o, &mut [])
    });
}

// ---------------------------------------------------------------------------------------------
// Bilinear resize

/// PyTorch's float source index (align_corners = False, size given): `(i0, i1, λ1)`.
fn torch_src(d: usize, input: usize, output: usize) -> (usize, usize, f64, f64) {
    let scale = input as f64 / output as f64;
    let src = ((d as f64 + 0.5) * scale - 0.5).max(0.0);
    let i0 = (src.floor() as usize).min(input - 1);
    let i1 = if i0 < input - 1 { i0 + 1 } else { i0 };
    (i0, i1, src - i0 as f64, src)
}

#[test]
fn resize_taps_against_float_formula() {
    let mut pairs: Vec<(usize, usize)> = vec![(10, 30), (1, 30), (30, 10), (5, 7), (7, 5), (480, 60), (60, 480)];
    for i in 1..=40 {
        for o in 1..=40 {
            pairs.push((i, o));
        }
    }
    pairs.push((MAX_RESAMPLE_DIM, 3));
    pairs.push((3, 1000));
    let (mut taps, mut same_index, mut max_w_err) = (0u64, 0u64, 0f64);
    for &(i, o) in &pairs {
        let ds: Vec<usize> = if o <= 1000 {
            (0..o).collect()
        } else {
            vec![0, 1, o / 2, o - 1]
        };
        for d in ds {
            let t = resize_tap(d, i, o);
            assert_eq!(t.w0 + t.w1, 1 << 15);
            assert!(t.w0 >= 0 && t.w1 >= 0 && t.i0 <= t.i1 && t.i1 < i && t.i1 <= t.i0 + 1);
            let (f0, f1, l1, src) = torch_src(d, i, o);
            // Effective weight per input index, integer vs float.
            let mut wi = std::collections::BTreeMap::new();
            *wi.entry(t.i0).or_insert(0.0) += t.w0 as f64 / 32768.0;
            *wi.entry(t.i1).or_insert(0.0) += t.w1 as f64 / 32768.0;
            let mut wf = std::collections::BTreeMap::new();
            *wf.entry(f0).or_insert(0.0) += 1.0 - l1;
            *wf.entry(f1).or_insert(0.0) += l1;
            for k in wi.keys().chain(wf.keys()) {
                let e = (wi.get(k).copied().unwrap_or(0.0) - wf.get(k).copied().unwrap_or(0.0)).abs();
                max_w_err = max_w_err.max(e);
                assert!(e <= 0.5 / 32768.0 + 1e-9, "I={i} O={o} d={d}: {wi:?} vs {wf:?}");
            }
            // Away from integer source positions the indices agree exactly.
            let frac = src - src.floor();
            if frac > 1e-9 && frac < 1.0 - 1e-9 {
                assert_eq!((t.i0, t.i1), (f0, f1), "I={i} O={o} d={d}");
            }
            if (t.i0, t.i1) == (f0, f1) {
                same_index += 1;
            }
            taps += 1;
        }
    }
    println!(
        "resize taps: {taps} taps over {} (I, O) pairs, {:.3}% identical indices, max weight error {:.3e} (Q15 half-step {:.3e})",
        pairs.len(),
        100.0 * same_index as f64 / taps as f64,
        max_w_err,
        0.5 / 32768.0
    );
    // Hand values: 10 -> 30 (d = 0 clamps to 0; d = 2 is exactly index 0 + 1/6...).
    assert_eq!(resize_tap(0, 10, 30), ResizeTapExpect { i0: 0, i1: 1, w1: 0 }.tap());
    // (2·4 + 1)·10 − 30 = 60 = 1·60 + 0: exactly input index 1.
    assert_eq!(resize_tap(4, 10, 30), ResizeTapExpect { i0: 1, i1: 2, w1: 0 }.tap());
    // 1 -> 30: everything from index 0.
    for d in 0..30 {
        let t = resize_tap(d, 1, 30);
        assert_eq!((t.i0, t.i1), (0, 0));
    }
    // 30 -> 10: src = 3d + 1, exact.
    for d in 0..10 {
        assert_eq!(
            resize_tap(d, 30, 10),
            ResizeTapExpect {
                i0: 3 * d + 1,
                i1: 3 * d + 2,
                w1: 0
            }
            .tap()
        );
    }
    // 5 -> 7, d = 3: num = 7·5 − 7 = 28, 2O = 14: i0 = 2, rem 0.
    // d = 1: num = 15 − 7 = 8: i0 = 0, rem 8, w1 = (8·32768 + 7) / 14 = 18725.
    assert_eq!(
        resize_tap(1, 5, 7),
        ResizeTapExpect {
            i0: 0,
            i1: 1,
            w1: 18725
        }
        .tap()
    );
}

struct ResizeTapExpect {
    i0: usize,
    i1: usize,
    w1: i32,
}

impl ResizeTapExpect {
    fn tap(&self) -> ctadepth_runtime::kernels::reference::movement::ResizeTap {
        ctadepth_runtime::kernels::reference::movement::ResizeTap {
            i0: self.i0,
            i1: self.i1,
            w0: 32768 - self.w1,
            w1: self.w1,
        }
    }
}

#[test]
fn resize_hand_cases() {
    // 1 x 2 -> 1 x 4: weights 0, 1/4, 3/4, (clamped) 1.
    let shape = ResampleShape {
        in_h: 1,
        in_w: 2,
        channels: 1,
        out_h: 1,
        out_w: 4,
    };
    let mut out = [0i8; 4];
    resize_bilinear_s8(&shape, &[0, 100], &mut out, &mut []).unwrap();
    assert_eq!(out, [0, 25, 75, 100]);
    // Ties toward +inf: 0.5 -> 1, -0.5 -> 0, 2.5 -> 3, -2.5 -> -2.
    resize_bilinear_s8(&shape, &[0, 2], &mut out, &mut []).unwrap();
    assert_eq!(out, [0, 1, 2, 2]);
    resize_bilinear_s8(&shape, &[0, -2], &mut out, &mut []).unwrap();
    assert_eq!(out, [0, 0, -1, -2]);
    resize_bilinear_s8(&shape, &[0, 10], &mut out, &mut []).unwrap();
    assert_eq!(out, [0, 3, 8, 10]);
    resize_bilinear_s8(&shape, &[0, -10], &mut out, &mut []).unwrap();
    assert_eq!(out, [0, -2, -7, -10]);
    // 2 x 2 -> 4 x 4, two channels: the centre 2 x 2 mixes all four inputs (9/16, 3/16, 3/16, 1/16).
    let shape = ResampleShape {
        in_h: 2,
        in_w: 2,
        channels: 2,
        out_h: 4,
        out_w: 4,
    };
    let input = [0i8, 16, 32, 16, 64, 16, 96, 16];
    let mut out = [0i8; 32];
    resize_bilinear_s8(&shape, &input, &mut out, &mut []).unwrap();
    let ch0: Vec<i8> = out.iter().step_by(2).copied().collect();
    // (1,1): 9/16·0 + 3/16·32 + 3/16·64 + 1/16·96 = 24.
    assert_eq!(ch0, [0, 8, 24, 32, 16, 24, 40, 48, 48, 56, 72, 80, 64, 72, 88, 96]);
    assert!(out.iter().skip(1).step_by(2).all(|&v| v == 16));
}

/// PyTorch bilinear (align_corners = False) in f64 on the dequantized input, then quantized with
/// the same parameters (real values in code units relative to `z`).
fn resize_float(shape: &ResampleShape, x: &[i8], z: i32) -> Vec<f64> {
    let c = shape.channels;
    let mut out = vec![0f64; shape.out_h * shape.out_w * c];
    for oy in 0..shape.out_h {
        let (y0, y1, ly, _) = torch_src(oy, shape.in_h, shape.out_h);
        for ox in 0..shape.out_w {
            let (x0, x1, lx, _) = torch_src(ox, shape.in_w, shape.out_w);
            for ch in 0..c {
                let v = |y: usize, xx: usize| (x[(y * shape.in_w + xx) * c + ch] as i32 - z) as f64;
                let top = (1.0 - lx) * v(y0, x0) + lx * v(y0, x1);
                let bottom = (1.0 - lx) * v(y1, x0) + lx * v(y1, x1);
                out[(oy * shape.out_w + ox) * c + ch] = (1.0 - ly) * top + ly * bottom;
            }
        }
    }
    out
}

#[test]
fn resize_random_against_float_and_zero_point_form() {
    let mut rng = Rng(0xABCD_EF01_2345_6789);
    let mut stats = Stats::default();
    let fixed = [(10, 30), (1, 30), (30, 10), (5, 7), (7, 5), (3, 3), (1, 1)];
    for case in 0..400 {
        let (ih, oh) = if case < fixed.len() {
            fixed[case]
        } else {
            (rng.usize(1, 20), rng.usize(1, 40))
        };
        let (iw, ow) = if case < fixed.len() {
            fixed[(case + 3) % fixed.len()]
        } else {
            (rng.usize(1, 20), rng.usize(1, 40))
        };
        let c = rng.usize(1, 4);
        let shape = ResampleShape {
            in_h: ih,
            in_w: iw,
            channels: c,
            out_h: oh,
            out_w: ow,
        };
        let x = match case % 4 {
            0 => (0..ih * iw * c)
                .map(|_| if rng.int(0, 1) == 0 { -128 } else { 127 })
                .collect(),
            _ => rng.codes(ih * iw * c),
        };
        let z = rng.zero_point();
        let mut out = vec![0i8; oh * ow * c];
        resize_bilinear_s8(&shape, &x, &mut out, &mut []).unwrap();
        let want = resize_float(&shape, &x, z);
        for (&g, &w) in out.iter().zip(&want) {
            stats.add(g as i64, quantize_f(w + z as f64, -128, 127) as i64);
        }
        // The brief's form: z + ((Σ wy·wx·(x − z)) + 2^29) >> 30, for this random z.
        for oy in 0..oh {
            let ty = resize_tap(oy, ih, oh);
            for ox in 0..ow {
                let tx = resize_tap(ox, iw, ow);
                for ch in 0..c {
                    let v = |y: usize, xx: usize| x[(y * iw + xx) * c + ch] as i64 - z as i64;
                    let acc = ty.w0 as i64 * (tx.w0 as i64 * v(ty.i0, tx.i0) + tx.w1 as i64 * v(ty.i0, tx.i1))
                        + ty.w1 as i64 * (tx.w0 as i64 * v(ty.i1, tx.i0) + tx.w1 as i64 * v(ty.i1, tx.i1));
                    let y = z as i64 + ((acc + (1 << 29)) >> 30);
                    assert_eq!(out[(oy * ow + ox) * c + ch] as i64, y);
                }
            }
        }
    }
    stats.report("resize_bilinear_s8 vs float", 1);

    // Extremes: constant maps stay constant, a 1 x 1 input is broadcast.
    for v in [-128i8, 127, 0] {
        let shape = ResampleShape {
            in_h: 3,
            in_w: 5,
            channels: 2,
            out_h: 7,
            out_w: 2,
        };
        let mut out = vec![0i8; 28];
        resize_bilinear_s8(&shape, &[v; 30], &mut out, &mut []).unwrap();
        assert!(out.iter().all(|&o| o == v));
        let one = ResampleShape {
            in_h: 1,
            in_w: 1,
            channels: 1,
            out_h: 5,
            out_w: 3,
        };
        let mut out = vec![0i8; 15];
        resize_bilinear_s8(&one, &[v], &mut out, &mut []).unwrap();
        assert!(out.iter().all(|&o| o == v));
    }
}

#[test]
fn resize_error_paths() {
    let shape = ResampleShape {
        in_h: 2,
        in_w: 2,
        channels: 1,
        out_h: 3,
        out_w: 3,
    };
    let x = [0i8; 4];
    expect_err(
        "zero out_h",
        KernelError::ZeroDimension(Dim::OutputHeight),
        1i8,
        9,
        |o| resize_bilinear_s8(&ResampleShape { out_h: 0, ..shape }, &x, o, &mut []),
    );
    expect_err(
        "zero channels",
        KernelError::ZeroDimension(Dim::InputChannels),
        1i8,
        9,
        |o| resize_bilinear_s8(&ResampleShape { channels: 0, ..shape }, &x, o, &mut []),
    );
    expect_err(
        "too large",
        KernelError::DimensionTooLarge {
            dim: Dim::OutputWidth,
            max: MAX_RESAMPLE_DIM,
        },
        1i8,
        9,
        |o| {
            resize_bilinear_s8(
                &ResampleShape {
                    out_w: MAX_RESAMPLE_DIM + 1,
                    ..shape
                },
                &x,
                o,
                &mut [],
            )
        },
    );
    expect_err("input length", buffer_len(Buffer::Input, 4, 3), 1i8, 9, |o| {
        resize_bilinear_s8(&shape, &x[..3], o, &mut [])
    });
    expect_err("output length", buffer_len(Buffer::Output, 9, 8), 1i8, 8, |o| {
        resize_bilinear_s8(&shape, &x, o, &mut [])
    });
}

// ---------------------------------------------------------------------------------------------
// Adaptive average pool

#[test]
fn adaptive_bins_against_float_formula() {
    for n in 1..=60usize {
        for s in 1..=60usize {
            for i in 0..s {
                let (a, b) = adaptive_bin(i, n, s);
                let fa = ((i * n) as f64 / s as f64).floor() as usize;
                let fb = (((i + 1) * n) as f64 / s as f64).ceil() as usize;
                assert_eq!((a, b), (fa, fb), "n={n} s={s} i={i}");
                assert!(a < b && b <= n);
            }
        }
    }
}

#[test]
fn adaptive_pool_hand_and_random() {
    // 1 x 3 -> 1 x 2: bins {0, 1} and {1, 2}.
    let shape = ResampleShape {
        in_h: 1,
        in_w: 3,
        channels: 1,
        out_h: 1,
        out_w: 2,
    };
    let mut out = [0i8; 2];
    adaptive_avg_pool_s8(&shape, &[1, 2, 4], &mut out, &mut []).unwrap();
    assert_eq!(out, [2, 3]); // 1.5 -> 2, 3
    adaptive_avg_pool_s8(&shape, &[-1, -2, -4], &mut out, &mut []).unwrap();
    assert_eq!(out, [-1, -3]); // -1.5 -> -1, -3
    adaptive_avg_pool_s8(&shape, &[-128, -128, 127], &mut out, &mut []).unwrap();
    assert_eq!(out, [-128, 0]); // -0.5 -> 0
                                // Global pool of 2 x 2 x 2.
    let g = ResampleShape {
        in_h: 2,
        in_w: 2,
        channels: 2,
        out_h: 1,
        out_w: 1,
    };
    let mut out = [0i8; 2];
    adaptive_avg_pool_s8(&g, &[1, -1, 2, -2, 3, -3, 5, -5], &mut out, &mut []).unwrap();
    assert_eq!(out, [3, -3]); // 2.75 -> 3, -2.75 -> -3

    let mut rng = Rng(0x0F0F_F0F0_1357_9BDF);
    let mut stats = Stats::default();
    let mut ties = 0;
    for case in 0..400 {
        let (ih, iw, c) = (rng.usize(1, 17), rng.usize(1, 17), rng.usize(1, 3));
        let (oh, ow) = (rng.usize(1, 9), rng.usize(1, 9));
        let shape = ResampleShape {
            in_h: ih,
            in_w: iw,
            channels: c,
            out_h: oh,
            out_w: ow,
        };
        let x: Vec<i8> = match case % 3 {
            0 => (0..ih * iw * c)
                .map(|_| if rng.int(0, 1) == 0 { -128 } else { 127 })
                .collect(),
            _ => rng.codes(ih * iw * c),
        };
        let (s, z) = (rng.log_real(0.01, 1.0), rng.zero_point());
        let mut out = vec![0i8; oh * ow * c];
        adaptive_avg_pool_s8(&shape, &x, &mut out, &mut []).unwrap();
        for oy in 0..oh {
            let (y0, y1) = adaptive_bin(oy, ih, oh);
            for ox in 0..ow {
                let (x0, x1) = adaptive_bin(ox, iw, ow);
                for ch in 0..c {
                    let (mut real, mut sum, mut count) = (0f64, 0i64, 0i64);
                    for y in y0..y1 {
                        for xx in x0..x1 {
                            let q = x[(y * iw + xx) * c + ch] as i32;
                            real += s * (q - z) as f64;
                            sum += (q - z) as i64;
                            count += 1;
                        }
                    }
                    let got = out[(oy * ow + ox) * c + ch] as i64;
                    let want = quantize_f(real / count as f64 / s + z as f64, -128, 127) as i64;
                    stats.add(got, want);
                    if got != want {
                        // Only at exact ties of the mean, which the dequantized float sum lands on
                        // either side of.
                        assert_eq!((2 * sum).rem_euclid(2 * count), count, "not a tie");
                        ties += 1;
                    }
                    // The brief's form with this zero point, exactly.
                    assert_eq!(got, z as i64 + (2 * sum + count).div_euclid(2 * count));
                }
            }
        }
    }
    stats.report("adaptive_avg_pool_s8 vs float", 1);
    println!("adaptive_avg_pool_s8: all {ties} differences from float are exact ties of the mean");

    expect_err(
        "zero out_w",
        KernelError::ZeroDimension(Dim::OutputWidth),
        1i8,
        2,
        |o| adaptive_avg_pool_s8(&ResampleShape { out_w: 0, ..shape }, &[0; 3], o, &mut []),
    );
    expect_err("input length", buffer_len(Buffer::Input, 3, 4), 1i8, 2, |o| {
        adaptive_avg_pool_s8(&shape, &[0; 4], o, &mut [])
    });
    expect_err("output length", buffer_len(Buffer::Output, 2, 3), 1i8, 3, |o| {
        adaptive_avg_pool_s8(&shape, &[0; 3], o, &mut [])
    });
    expect_err(
        "too large",
        KernelError::DimensionTooLarge {
            dim: Dim::InputHeight,
            max: MAX_RESAMPLE_DIM,
        },
        1i8,
        2,
        |o| {
            adaptive_avg_pool_s8(
                &ResampleShape {
                    in_h: usize::MAX,
                    ..shape
                },
                &[0; 3],
                o,
                &mut [],
            )
        },
    );
}

// ---------------------------------------------------------------------------------------------
// Norms

#[test]
fn isqrt_and_inverse_std() {
    for x in 0..100_000u64 {
        let r = isqrt_u64(x);
        assert!(r * r <= x && (r + 1) * (r + 1) > x, "{x}");
    }
    let mut rng = Rng(0x1111_2222_3333_4444);
    for _ in 0..100_000 {
        let x = rng.next() >> rng.int(0, 63);
        let r = isqrt_u64(x) as u128;
        assert!(r * r <= x as u128 && (r + 1) * (r + 1) > x as u128, "{x}");
    }
    for x in [u64::MAX, u64::MAX - 1, 1 << 62, (1 << 62) - 1, 1 << 60] {
        let r = isqrt_u64(x) as u128;
        assert!(r * r <= x as u128 && (r + 1) * (r + 1) > x as u128, "{x}");
    }

    // inverse_std against 2^18 / sqrt(V + e·N²), with e the stored Q48 epsilon.
    let mut worst = 0f64;
    let mut check = |n: usize, s1: i64, s2: i64, eps: u64| {
        let v = n as i128 * s2 as i128 - s1 as i128 * s1 as i128;
        let got = inverse_std(n, s1, s2, eps);
        if v == 0 {
            assert!(got.is_none());
            return;
        }
        let m = got.unwrap();
        assert!(m.is_valid(), "{m:?}");
        let exact = 2f64.powi(18) / (v as f64 + eps as f64 / 2f64.powi(48) * (n as f64) * (n as f64)).sqrt();
        let rel = (m.to_real() / exact - 1.0).abs();
        worst = worst.max(rel);
        assert!(rel < 2f64.powi(-28), "n={n} s1={s1} s2={s2} eps={eps}: {rel:e}");
    };
    for _ in 0..20_000 {
        let n = rng.usize(1, 300);
        let (mut s1, mut s2) = (0i64, 0i64);
        let spread = rng.int(0, 255);
        for _ in 0..n {
            let d = rng.int(-spread, spread);
            s1 += d;
            s2 += d * d;
        }
        let eps = match rng.int(0, 3) {
            0 => 0,
            1 => rng.next() >> rng.int(0, 63),
            2 => u64::MAX,
            _ => eps_to_fixed(1e-5, rng.log_real(1e-4, 1.0)).unwrap(),
        };
        check(n, s1, s2, eps);
    }
    // Largest groups: half +255, half −255; one outlier; all equal.
    let n = NORM_MAX_LEN;
    check(n, 0, 65025 * n as i64, 0);
    check(n, 0, 65025 * n as i64, u64::MAX);
    check(n, 1, 1, 1 << 48);
    check(n, 255, 65025, 0);
    check(n, -255 * n as i64, 65025 * n as i64, u64::MAX);
    check(1, 7, 49, 5);
    println!(
        "inverse_std: worst relative error {worst:.3e} (2^-28 = {:.3e})",
        2f64.powi(-28)
    );

    // mul_multipliers: one rounding of the exact product.
    let mut worst = 0f64;
    for _ in 0..200_000 {
        let x = Multiplier {
            mantissa: ((rng.next() as u32 >> 1) | (1 << 30)) as i32,
            shift: rng.int(-31, 19) as i32,
        };
        let y = Multiplier {
            mantissa: ((rng.next() as u32 >> 1) | (1 << 30)) as i32,
            shift: rng.int(-31, 10) as i32,
        };
        let m = mul_multipliers(x, y);
        assert!(m.is_valid(), "{x:?} {y:?} -> {m:?}");
        let exact = x.to_real() * y.to_real();
        if m.mantissa == 0 {
            assert!(exact < 2f64.powi(-32), "{x:?} {y:?}");
        } else {
            let rel = (m.to_real() / exact - 1.0).abs();
            worst = worst.max(rel);
            assert!(rel <= 2f64.powi(-31), "{x:?} {y:?}: {rel:e}");
        }
    }
    let one = Multiplier::from_real(1.0).unwrap();
    let zero = Multiplier { mantissa: 0, shift: 0 };
    assert_eq!(mul_multipliers(one, one), one);
    assert_eq!(mul_multipliers(zero, one), zero);
    assert_eq!(mul_multipliers(one, zero), zero);
    let half = Multiplier::from_real(0.5).unwrap();
    assert_eq!(mul_multipliers(half, half), Multiplier::from_real(0.25).unwrap());
    println!(
        "mul_multipliers: worst relative error {worst:.3e} (2^-31 = {:.3e})",
        2f64.powi(-31)
    );
}

/// Float LayerNorm / GroupNorm value (PyTorch semantics, biased variance) of `x[i]` for the
/// group `idx`, in real units.
fn norm_float_group(x: &[f64], eps: f64) -> Vec<f64> {
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    let var = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n;
    let inv = 1.0 / (var + eps).sqrt();
    x.iter().map(|v| (v - mean) * inv).collect()
}

/// Token / group generators: uniform, constant, near-constant (a few ±1), extremes, narrow.
fn norm_data(rng: &mut Rng, n: usize, kind: i64) -> Vec<i8> {
    match kind {
        0 => rng.codes(n),
        1 => vec![rng.int(-128, 127) as i8; n],
        2 => {
            let base = rng.int(-127, 126);
            let mut v = vec![base as i8; n];
            for _ in 0..rng.usize(1, 3) {
                let i = rng.usize(0, n - 1);
                v[i] = (base + if rng.int(0, 1) == 0 { -1 } else { 1 }) as i8;
            }
            v
        }
        3 => (0..n).map(|_| if rng.int(0, 1) == 0 { -128 } else { 127 }).collect(),
        _ => {
            let base = rng.int(-120, 120);
            (0..n).map(|_| (base + rng.int(-3, 3)) as i8).collect()
        }
    }
}

struct NormCase {
    gamma: Vec<f32>,
    beta: Vec<f32>,
    s_in: f64,
    z_in: i32,
    eps: f64,
}

impl NormCase {
    fn random(rng: &mut Rng, channels: usize) -> Self {
        let gamma = (0..channels)
            .map(|_| match rng.int(0, 9) {
                0 => 0.0,
                1 => -1.0,
                _ => rng.real(-2.0, 2.0) as f32,
            })
            .collect();
        let beta = (0..channels).map(|_| rng.real(-1.0, 1.0) as f32).collect();
        let eps = [1e-5, 1e-6, 1e-3][rng.usize(0, 2)];
        // e = eps / s_in² up to about MAX_EPS_CODES: eps dominates near-constant tokens.
        let s_in = rng.log_real((eps / MAX_EPS_CODES).sqrt() * 1.01, 1.0);
        Self {
            gamma,
            beta,
            s_in,
            z_in: rng.zero_point(),
            eps,
        }
    }

    /// `NormParams::from_float` of the case for the input scale `s_in`, the output `(s_out, z_out)`
    /// and `eps`, its channels in `storage`.
    fn params<'a>(&self, s_in: f64, out: (f64, i32), eps: f64, storage: &'a mut Vec<NormChannel>) -> NormParams<'a> {
        *storage = vec![NormChannel::from_float(1.0, 0.0, 1.0, 0).unwrap(); self.gamma.len()];
        NormParams::from_float(&self.gamma, &self.beta, (s_in, self.z_in), out, eps, storage).unwrap()
    }
}

/// Compares the kernel outputs `got` with the float reference for one group: `idx` are the flat
/// indices of the group in `x`, channel of index `i` is `i % channels`.
#[allow(clippy::too_many_arguments)]
fn compare_group(
    stats: &mut Stats,
    case: &NormCase,
    x: &[i8],
    got: &[i8],
    idx: &[usize],
    channels: usize,
    s_out: f64,
    z_out: i32,
    range: OutputRange,
) {
    let real: Vec<f64> = idx
        .iter()
        .map(|&i| case.s_in * (x[i] as i32 - case.z_in) as f64)
        .collect();
    let n = norm_float_group(&real, case.eps);
    for (k, &i) in idx.iter().enumerate() {
        let c = i % channels;
        let y = n[k] * case.gamma[c] as f64 + case.beta[c] as f64;
        let want = quantize_f(y / s_out + z_out as f64, range.lo, range.hi);
        stats.add(got[i] as i64, want as i64);
    }
}

#[test]
fn layer_norm_hand_cases() {
    // C = 4, d = [0, 0, 0, 4]: mean 1, var 3, n = [−1/√3 ×3, √3]; s_out = 1/32, eps = 0.
    let shape = LayerNormShape { tokens: 1, channels: 4 };
    let mut storage = [NormChannel::from_float(1.0, 0.0, 1.0, 0).unwrap(); 4];
    let p = NormParams::from_float(&[1.0; 4], &[0.0; 4], (1.0, 0), (1.0 / 32.0, 0), 0.0, &mut storage).unwrap();
    let mut out = [0i8; 4];
    layer_norm_s8(&shape, &p, &[0, 0, 0, 4], &mut out, &mut []).unwrap();
    assert_eq!(out, [-18, -18, -18, 55]); // −18.475, 55.426
                                          // γ = −1, β = 0.5 (+16 codes), z_in = 10 (same d), z_out = 3.
    let p = NormParams::from_float(&[-1.0; 4], &[0.5; 4], (0.7, 10), (1.0 / 32.0, 3), 0.0, &mut storage).unwrap();
    layer_norm_s8(&shape, &p, &[10, 10, 10, 14], &mut out, &mut []).unwrap();
    assert_eq!(out, [37, 37, 37, -36]); // 3 + 16 + 18.475 = 37.475, 3 + 16 − 55.426 = −36.426
                                        // Fused ReLU clamps at z_out.
    let p = p.with_range(OutputRange::relu(3));
    layer_norm_s8(&shape, &p, &[10, 10, 10, 14], &mut out, &mut []).unwrap();
    assert_eq!(out, [37, 37, 37, 3]);
    // A constant token gives β' exactly: β / s_out = 2.5 -> 3 (ties up).
    let p = NormParams::from_float(&[1.0; 4], &[0.25; 4], (0.1, 0), (0.1, 0), 1e-5, &mut storage).unwrap();
    layer_norm_s8(&shape, &p, &[-128; 4], &mut out, &mut []).unwrap();
    assert_eq!(out, [3; 4]);
    // C = 2, d = [−1, 1] and eps = 3 (code units): n = ±1/2; γ = 1, s_out = 1/64 → ±32.
    let mut storage2 = [NormChannel::from_float(1.0, 0.0, 1.0, 0).unwrap(); 2];
    let p = NormParams::from_float(&[1.0; 2], &[0.0; 2], (1.0, 0), (1.0 / 64.0, 0), 3.0, &mut storage2).unwrap();
    let mut out2 = [0i8; 2];
    layer_norm_s8(
        &LayerNormShape { tokens: 1, channels: 2 },
        &p,
        &[-1, 1],
        &mut out2,
        &mut [],
    )
    .unwrap();
    assert_eq!(out2, [-32, 32]);
    // One channel: always β'.
    let mut storage1 = [NormChannel::from_float(1.0, 0.0, 1.0, 0).unwrap(); 1];
    let p = NormParams::from_float(&[3.0], &[-0.5], (1.0, 0), (0.25, -100), 1e-5, &mut storage1).unwrap();
    let mut out1 = [0i8; 3];
    layer_norm_s8(
        &LayerNormShape { tokens: 3, channels: 1 },
        &p,
        &[-128, 0, 127],
        &mut out1,
        &mut [],
    )
    .unwrap();
    assert_eq!(out1, [-102; 3]);
}

#[test]
fn layer_norm_random_against_float() {
    let mut rng = Rng(0x7777_8888_9999_AAAA);
    let mut stats = Stats::default();
    let mut near_const = Stats::default();
    for case_i in 0..600 {
        let channels = [1, 2, 3, 8, 16, 64, 96, 256, 768][case_i % 9];
        let tokens = rng.usize(1, 6);
        let case = NormCase::random(&mut rng, channels);
        let kinds: Vec<i64> = (0..tokens).map(|_| rng.int(0, 4)).collect();
        let x: Vec<i8> = kinds.iter().flat_map(|&k| norm_data(&mut rng, channels, k)).collect();
        // Output scale from the float range (factor < 1 exercises the clamp).
        let mut maxabs = 1e-3f64;
        for t in 0..tokens {
            let real: Vec<f64> = x[t * channels..][..channels]
                .iter()
                .map(|&q| case.s_in * (q as i32 - case.z_in) as f64)
                .collect();
            for (c, v) in norm_float_group(&real, case.eps).iter().enumerate() {
                maxabs = maxabs.max((v * case.gamma[c] as f64 + case.beta[c] as f64).abs());
            }
        }
        let s_out = maxabs / 127.0 * rng.real(0.7, 1.3);
        let z_out = if rng.int(0, 3) == 0 {
            rng.zero_point()
        } else {
            rng.int(-10, 10) as i32
        };
        let range = if rng.int(0, 4) == 0 {
            OutputRange::relu(z_out)
        } else {
            OutputRange::FULL
        };
        let mut storage = Vec::new();
        let p = case
            .params(case.s_in, (s_out, z_out), case.eps, &mut storage)
            .with_range(range);
        let mut out = vec![0i8; tokens * channels];
        layer_norm_s8(&LayerNormShape { tokens, channels }, &p, &x, &mut out, &mut []).unwrap();
        for (t, &kind) in kinds.iter().enumerate() {
            let idx: Vec<usize> = (t * channels..(t + 1) * channels).collect();
            let st = if kind == 1 || kind == 2 {
                &mut near_const
            } else {
                &mut stats
            };
            compare_group(st, &case, &x, &out, &idx, channels, s_out, z_out, range);
        }
    }
    stats.report("layer_norm_s8 vs float (uniform, extreme, narrow tokens)", 1);
    near_const.report("layer_norm_s8 vs float (constant and near-constant tokens)", 1);
}

#[test]
fn group_norm_random_against_float() {
    let mut rng = Rng(0x4242_4242_1234_9876);
    let mut stats = Stats::default();
    for case_i in 0..300 {
        let groups = [1, 2, 4, 8][case_i % 4];
        let channels = groups * rng.usize(1, 4);
        let (h, w) = (rng.usize(1, 9), rng.usize(1, 9));
        let case = NormCase::random(&mut rng, channels);
        let kind = rng.int(0, 4);
        let x = norm_data(&mut rng, h * w * channels, kind);
        let per = channels / groups;
        let group_idx: Vec<Vec<usize>> = (0..groups)
            .map(|g| {
                (0..h * w)
                    .flat_map(|p| (g * per..(g + 1) * per).map(move |c| p * channels + c))
                    .collect()
            })
            .collect();
        let mut maxabs = 1e-3f64;
        for idx in &group_idx {
            let real: Vec<f64> = idx
                .iter()
                .map(|&i| case.s_in * (x[i] as i32 - case.z_in) as f64)
                .collect();
            for (k, v) in norm_float_group(&real, case.eps).iter().enumerate() {
                let c = idx[k] % channels;
                maxabs = maxabs.max((v * case.gamma[c] as f64 + case.beta[c] as f64).abs());
            }
        }
        let s_out = maxabs / 127.0 * rng.real(0.7, 1.3);
        let z_out = rng.zero_point();
        let range = if rng.int(0, 3) == 0 {
            OutputRange::relu(z_out)
        } else {
            OutputRange::FULL
        };
        let mut storage = Vec::new();
        let p = case
            .params(case.s_in, (s_out, z_out), case.eps, &mut storage)
            .with_range(range);
        let shape = GroupNormShape {
            in_h: h,
            in_w: w,
            channels,
            groups,
        };
        let mut out = vec![0i8; x.len()];
        group_norm_s8(&shape, &p, &x, &mut out, &mut []).unwrap();
        for idx in &group_idx {
            compare_group(&mut stats, &case, &x, &out, idx, channels, s_out, z_out, range);
        }
        // groups = channels with h = w = 1 is a constant group per channel: β'.
    }
    stats.report("group_norm_s8 vs float", 1);

    // GroupNorm with groups = 1 on a 1 x 1 map equals LayerNorm over the channels.
    let case = NormCase::random(&mut rng, 32);
    let x = rng.codes(32);
    let mut storage = Vec::new();
    let p = case.params(case.s_in, (0.02, 5), 1e-5, &mut storage);
    let (mut a, mut b) = (vec![0i8; 32], vec![0i8; 32]);
    layer_norm_s8(
        &LayerNormShape {
            tokens: 1,
            channels: 32,
        },
        &p,
        &x,
        &mut a,
        &mut [],
    )
    .unwrap();
    let gs = GroupNormShape {
        in_h: 1,
        in_w: 1,
        channels: 32,
        groups: 1,
    };
    group_norm_s8(&gs, &p, &x, &mut b, &mut []).unwrap();
    assert_eq!(a, b);
}

#[test]
fn group_norm_largest_group() {
    // N = 2^22 values in one group (1024 x 1024 x 4), extreme codes with a few in between.
    let (h, w, c) = (1024, 1024, 4);
    let mut rng = Rng(0x9999_0000_1111_2222);
    let x: Vec<i8> = (0..h * w * c)
        .map(|_| match rng.int(0, 9) {
            0 => rng.int(-128, 127) as i8,
            k if k < 5 => -128,
            _ => 127,
        })
        .collect();
    let case = NormCase {
        gamma: vec![1.5, -0.5, 1.0, 0.25],
        beta: vec![0.1, -0.2, 0.0, 0.3],
        s_in: 0.05,
        z_in: -128,
        eps: 1e-5,
    };
    let s_out = 2.0 / 127.0;
    let mut storage = Vec::new();
    let p = case.params(case.s_in, (s_out, 0), case.eps, &mut storage);
    let shape = GroupNormShape {
        in_h: h,
        in_w: w,
        channels: c,
        groups: 1,
    };
    assert_eq!(shape.group_len().unwrap(), NORM_MAX_LEN);
    let mut out = vec![0i8; x.len()];
    group_norm_s8(&shape, &p, &x, &mut out, &mut []).unwrap();
    let mut stats = Stats::default();
    let idx: Vec<usize> = (0..x.len()).collect();
    compare_group(&mut stats, &case, &x, &out, &idx, c, s_out, 0, OutputRange::FULL);
    stats.report("group_norm_s8 vs float, N = 2^22", 1);
    // One more value per group is refused.
    let too_big = GroupNormShape {
        in_h: h,
        in_w: w + 1,
        channels: c,
        groups: 1,
    };
    assert_eq!(
        too_big.group_len(),
        Err(KernelError::DimensionTooLarge {
            dim: Dim::Length,
            max: NORM_MAX_LEN
        })
    );
}

#[test]
fn layer_norm_large_gamma_and_dominant_eps() {
    // Near-constant tokens with eps far above the variance: tiny normalised values, so a
    // calibrated output scale is small and γ' = γ / s_out is large (up to about 2^15).
    let mut rng = Rng(0x0DDB_A110_CAFE_0001);
    let mut stats = Stats::default();
    let mut max_gamma_out = 0f64;
    for _ in 0..300 {
        let channels = [4, 16, 64, 256][rng.usize(0, 3)];
        let eps = 1e-5;
        let s_in = (eps / rng.log_real(10.0, MAX_EPS_CODES)).sqrt();
        let gamma: Vec<f32> = (0..channels).map(|_| rng.real(-2.0, 2.0) as f32).collect();
        let beta = vec![0f32; channels];
        let case = NormCase {
            gamma,
            beta,
            s_in,
            z_in: rng.zero_point(),
            eps,
        };
        let kind = 2 + 2 * rng.int(0, 1);
        let x = norm_data(&mut rng, channels, kind);
        let real: Vec<f64> = x.iter().map(|&q| s_in * (q as i32 - case.z_in) as f64).collect();
        let maxabs = norm_float_group(&real, eps)
            .iter()
            .zip(&case.gamma)
            .map(|(v, &g)| (v * g as f64).abs())
            .fold(1e-12, f64::max);
        let s_out = (maxabs / 127.0).max(2.0 / 60000.0);
        max_gamma_out = max_gamma_out.max(2.0 / s_out);
        let mut storage = Vec::new();
        let p = case.params(s_in, (s_out, 0), eps, &mut storage);
        let mut out = vec![0i8; channels];
        layer_norm_s8(&LayerNormShape { tokens: 1, channels }, &p, &x, &mut out, &mut []).unwrap();
        let idx: Vec<usize> = (0..channels).collect();
        compare_group(&mut stats, &case, &x, &out, &idx, channels, s_out, 0, OutputRange::FULL);
    }
    println!("largest |γ'| in the eps-dominated test: {max_gamma_out:.0}");
    stats.report("layer_norm_s8 vs float, eps-dominated tokens with large γ'", 1);
}

#[test]
fn norm_eps_zero_and_builders() {
    // eps = 0 with a non-constant token matches float; a constant token gives β'.
    let mut rng = Rng(0x3141_5926_5358_9793);
    let mut stats = Stats::default();
    for _ in 0..200 {
        let channels = rng.usize(2, 64);
        let mut case = NormCase::random(&mut rng, channels);
        case.eps = 0.0;
        let mut x = rng.codes(channels);
        x[0] = x[1].wrapping_add(1);
        let s_out = 4.0 / 127.0;
        let mut storage = Vec::new();
        let p = case.params(case.s_in, (s_out, 0), 0.0, &mut storage);
        assert_eq!(p.eps, 0);
        let mut out = vec![0i8; channels];
        layer_norm_s8(&LayerNormShape { tokens: 1, channels }, &p, &x, &mut out, &mut []).unwrap();
        let idx: Vec<usize> = (0..channels).collect();
        compare_group(&mut stats, &case, &x, &out, &idx, channels, s_out, 0, OutputRange::FULL);
        layer_norm_s8(
            &LayerNormShape { tokens: 1, channels },
            &p,
            &vec![x[0]; channels],
            &mut out,
            &mut [],
        )
        .unwrap();
        for (c, &o) in out.iter().enumerate() {
            // Exactly the offset B_c rounded once; within 1 of the float β / s_out.
            let b = p.channels[c].beta as i64;
            assert_eq!(o as i64, ((b + 2048) >> 12).clamp(-128, 127));
            assert!((o as i32 - quantize_f(case.beta[c] as f64 / s_out, -128, 127)).abs() <= 1);
        }
    }
    stats.report("layer_norm_s8 vs float, eps = 0", 1);

    // Builders.
    let mut st = [NormChannel::from_float(1.0, 0.0, 1.0, 0).unwrap(); 2];
    assert_eq!(
        NormParams::from_float(&[1.0; 2], &[0.0; 3], (1.0, 0), (1.0, 0), 1e-5, &mut st).err(),
        Some(NormBuildError::LengthMismatch {
            gamma: 2,
            beta: 3,
            storage: 2
        })
    );
    assert_eq!(
        NormParams::from_float(&[1.0; 2], &[0.0; 2], (0.0, 0), (1.0, 0), 1e-5, &mut st).err(),
        Some(NormBuildError::InvalidScale(0.0))
    );
    assert_eq!(
        NormParams::from_float(&[1.0; 2], &[0.0; 2], (1.0, 0), (-1.0, 0), 1e-5, &mut st).err(),
        Some(NormBuildError::InvalidScale(-1.0))
    );
    assert_eq!(
        NormParams::from_float(&[1.0; 2], &[0.0; 2], (1.0, 0), (1.0, 0), -1e-5, &mut st).err(),
        Some(NormBuildError::InvalidEps(-1e-5))
    );
    assert_eq!(eps_to_fixed(1.0, 1e-4).err(), Some(NormBuildError::InvalidEps(1.0)));
    assert_eq!(
        eps_to_fixed(1e-5, 1.0).unwrap(),
        (1e-5f64 * 2f64.powi(48)).round() as u64
    );
    assert_eq!(eps_to_fixed(MAX_EPS_CODES, 1.0).unwrap(), u64::MAX);
    assert_eq!(
        eps_to_fixed(f64::NAN, 1.0)
            .err()
            .map(|e| matches!(e, NormBuildError::InvalidEps(_))),
        Some(true)
    );
    // |γ'| must stay below 2^16.
    assert!(NormChannel::from_float(65535.0, 0.0, 1.0, 0).is_ok());
    assert!(matches!(
        NormChannel::from_float(-65536.0, 0.0, 1.0, 3),
        Err(NormBuildError::Gamma {
            channel: 3,
            error: MultiplierError::TooLarge(_)
        })
    ));
    assert!(matches!(
        NormParams::from_float(&[1.0, f32::NAN], &[0.0; 2], (1.0, 0), (1.0, 0), 1e-5, &mut st).err(),
        Some(NormBuildError::Gamma { channel: 1, .. })
    ));
    assert!(matches!(
        NormParams::from_float(&[1e20, 1.0], &[0.0; 2], (1.0, 0), (1e-10, 0), 1e-5, &mut st).err(),
        Some(NormBuildError::Gamma { channel: 0, .. })
    ));
    assert_eq!(
        NormParams::from_float(&[1.0; 2], &[0.0, 1e10], (1.0, 0), (1.0, 0), 1e-5, &mut st).err(),
        Some(NormBuildError::Beta {
            channel: 1,
            value: 1e10
        })
    );
    // γ = 0 is a zero multiplier, never negative.
    let ch = NormChannel::from_float(-0.0, 0.5, 0.5, 0).unwrap();
    assert_eq!(ch.gamma, Multiplier { mantissa: 0, shift: 0 });
    assert!(!ch.gamma_negative);
    assert_eq!(ch.beta, 4096);
}

#[test]
fn norm_error_paths() {
    let mut storage = [NormChannel::from_float(1.0, 0.0, 0.1, 0).unwrap(); 4];
    let p = NormParams::from_float(&[1.0; 4], &[0.0; 4], (0.1, 0), (0.1, 0), 1e-5, &mut storage).unwrap();
    let x = [1i8, 2, 3, 4, 5, 6, 7, 8];
    let ln = LayerNormShape { tokens: 2, channels: 4 };
    expect_err("tokens 0", KernelError::ZeroDimension(Dim::Tokens), 9i8, 8, |o| {
        layer_norm_s8(&LayerNormShape { tokens: 0, ..ln }, &p, &x, o, &mut [])
    });
    expect_err(
        "channels 0",
        KernelError::ZeroDimension(Dim::InputChannels),
        9i8,
        8,
        |o| layer_norm_s8(&LayerNormShape { channels: 0, ..ln }, &p, &x, o, &mut []),
    );
    expect_err(
        "channels too many",
        KernelError::DimensionTooLarge {
            dim: Dim::Length,
            max: NORM_MAX_LEN,
        },
        9i8,
        8,
        |o| {
            layer_norm_s8(
                &LayerNormShape {
                    channels: NORM_MAX_LEN + 1,
                    ..ln
                },
                &p,
                &x,
                o,
                &mut [],
            )
        },
    );
    expect_err("input length", buffer_len(Buffer::Input, 8, 7), 9i8, 8, |o| {
        layer_norm_s8(&ln, &p, &x[..7], o, &mut [])
    });
    expect_err("output length", buffer_len(Buffer::Output, 8, 9), 9i8, 9, |o| {
        layer_norm_s8(&ln, &p, &x, o, &mut [])
    });
    expect_err("affine length", buffer_len(Buffer::Weights, 2, 4), 9i8, 8, |o| {
        layer_norm_s8(&LayerNormShape { tokens: 4, channels: 2 }, &p, &x, o, &mut [])
    });
    let bad_z = NormParams {
        output_zero_point: 128,
        ..p
    };
    expect_err(
        "output zero point",
        KernelError::ZeroPointOutOfRange {
            operand: Operand::Output,
            value: 128,
        },
        9i8,
        8,
        |o| layer_norm_s8(&ln, &bad_z, &x, o, &mut []),
    );
    let bad_z = NormParams {
        input_zero_point: -200,
        ..p
    };
    expect_err(
        "input zero point",
        KernelError::ZeroPointOutOfRange {
            operand: Operand::Input,
            value: -200,
        },
        9i8,
        8,
        |o| layer_norm_s8(&ln, &bad_z, &x, o, &mut []),
    );
    let bad_range = p.with_range(OutputRange { lo: 5, hi: 4 });
    expect_err("range", KernelError::InvalidOutputRange { lo: 5, hi: 4 }, 9i8, 8, |o| {
        layer_norm_s8(&ln, &bad_range, &x, o, &mut [])
    });
    let mut bad_channels = p.channels.to_vec();
    bad_channels[2].gamma = BAD_MULTIPLIER;
    let bad_m = NormParams {
        channels: &bad_channels,
        ..p
    };
    expect_err(
        "gamma multiplier",
        KernelError::InvalidMultiplier {
            operand: Operand::Output,
            index: 2,
        },
        9i8,
        8,
        |o| layer_norm_s8(&ln, &bad_m, &x, o, &mut []),
    );
    let mut big = p.channels.to_vec();
    big[1].gamma = Multiplier {
        mantissa: 1 << 30,
        shift: GAMMA_MAX_SHIFT + 1,
    };
    let big_m = NormParams { channels: &big, ..p };
    expect_err(
        "gamma too large",
        KernelError::InvalidMultiplier {
            operand: Operand::Output,
            index: 1,
        },
        9i8,
        8,
        |o| layer_norm_s8(&ln, &big_m, &x, o, &mut []),
    );

    let gn = GroupNormShape {
        in_h: 1,
        in_w: 2,
        channels: 4,
        groups: 2,
    };
    expect_err(
        "groups not dividing",
        KernelError::NotDivisible {
            dim: Dim::InputChannels,
            divisor: 3,
        },
        9i8,
        8,
        |o| group_norm_s8(&GroupNormShape { groups: 3, ..gn }, &p, &x, o, &mut []),
    );
    expect_err("groups 0", KernelError::ZeroDimension(Dim::Groups), 9i8, 8, |o| {
        group_norm_s8(&GroupNormShape { groups: 0, ..gn }, &p, &x, o, &mut [])
    });
    expect_err(
        "group overflow",
        KernelError::DimensionTooLarge {
            dim: Dim::Length,
            max: NORM_MAX_LEN,
        },
        9i8,
        8,
        |o| group_norm_s8(&GroupNormShape { in_h: usize::MAX, ..gn }, &p, &x, o, &mut []),
    );
    expect_err("gn input length", buffer_len(Buffer::Input, 8, 6), 9i8, 8, |o| {
        group_norm_s8(&gn, &p, &x[..6], o, &mut [])
    });
    expect_err("gn output length", buffer_len(Buffer::Output, 8, 4), 9i8, 4, |o| {
        group_norm_s8(&gn, &p, &x, o, &mut [])
    });
    expect_err("gn affine length", buffer_len(Buffer::Weights, 2, 4), 9i8, 4, |o| {
        group_norm_s8(&GroupNormShape { channels: 2, ..gn }, &p, &x[..4], o, &mut [])
    });
}

// ---------------------------------------------------------------------------------------------
// GRU (Q15)

#[test]
fn q15_mul_and_update_hand_cases() {
    assert_eq!(mul_q15_one(16384, 16384), 8192);
    assert_eq!(mul_q15_one(-32768, -32768), 32767); // +1 saturates
    assert_eq!(mul_q15_one(-32768, 32767), -32767);
    assert_eq!(mul_q15_one(32767, 32767), 32766);
    assert_eq!(mul_q15_one(1, 16384), 1); // 0.5 -> 1
    assert_eq!(mul_q15_one(-1, 16384), 0); // -0.5 -> 0
    assert_eq!(mul_q15_one(-3, 16384), -1); // -1.5 -> -1
    assert_eq!(mul_q15_one(0, -32768), 0);

    assert_eq!(gru_update_q15_one(1000, 16384, 3000), 2000);
    assert_eq!(gru_update_q15_one(1000, 0, 3000), 1000);
    assert_eq!(gru_update_q15_one(-32768, 32767, 32767), 32765);
    assert_eq!(gru_update_q15_one(32767, 32767, -32768), -32766);
    assert_eq!(gru_update_q15_one(0, 16384, 1), 1); // 0.5 -> 1
    assert_eq!(gru_update_q15_one(0, 16384, -1), 0); // -0.5 -> 0
                                                     // Out-of-domain gates (z < 0) cannot overflow; the result saturates.
    assert_eq!(gru_update_q15_one(32767, -32768, -32768), 32767);
    assert_eq!(gru_update_q15_one(-32768, -32768, 32767), -32768);

    let sh = ElementwiseShape::new(3);
    let mut out = [0i16; 3];
    mul_q15(&sh, &[16384, -32768, 1], &[16384, -32768, 16384], &mut out, &mut []).unwrap();
    assert_eq!(out, [8192, 32767, 1]);
    gru_update_q15(
        &sh,
        &[1000, 0, -32768],
        &[16384, 16384, 32767],
        &[3000, 1, 32767],
        &mut out,
        &mut [],
    )
    .unwrap();
    assert_eq!(out, [2000, 1, 32765]);
}

#[test]
fn q15_mul_and_update_against_float_and_extremes() {
    let mut rng = Rng(0x2468_ACE0_1357_9BDF);
    let (mut sm, mut su) = (Stats::default(), Stats::default());
    let special = [-32768i64, -32767, -16384, -1, 0, 1, 16383, 16384, 32766, 32767];
    let mut vals: Vec<(i64, i64, i64)> = Vec::new();
    for &a in &special {
        for &b in &special {
            for &c in &special {
                vals.push((a, b, c));
            }
        }
    }
    for _ in 0..300_000 {
        vals.push((rng.int(-32768, 32767), rng.int(0, 32767), rng.int(-32768, 32767)));
    }
    for &(h, z, q) in &vals {
        let (h16, z16, q16) = (h as i16, z as i16, q as i16);
        // Q15 product: round half up of h·z / 2^15 (exact in f64), saturated.
        let want = quantize_f(h as f64 * z as f64 / 32768.0, -32768, 32767);
        sm.add(mul_q15_one(h16, z16) as i64, want as i64);
        // Update: (1 − z)·h + z·q = h + z·(q − h), rounded half up, saturated.
        let want = quantize_f(h as f64 + z as f64 * (q - h) as f64 / 32768.0, -32768, 32767);
        su.add(gru_update_q15_one(h16, z16, q16) as i64, want as i64);
    }
    sm.report("mul_q15 vs float", 0);
    su.report("gru_update_q15 vs float", 0);
}

#[test]
fn lut_s8_to_s16_tanh() {
    let mut rng = Rng(0xFACE_B00C_0000_0001);
    for _ in 0..50 {
        let (s_in, z_in) = (rng.log_real(1e-3, 0.2), rng.zero_point());
        let table = build_lut_s8_to_s16(f64::tanh, s_in, z_in, Q15_SCALE);
        let all: Vec<i8> = (-128..=127).collect();
        let mut out = vec![0i16; 256];
        lut_s8_to_s16(&ElementwiseShape::new(256), &table, &all, &mut out, &mut []).unwrap();
        for (&x, &y) in all.iter().zip(&out) {
            let t = (s_in * (x as i32 - z_in) as f64).tanh() * 32768.0;
            let want = t.round().clamp(-32768.0, 32767.0) as i16;
            assert_eq!(y, want, "x={x}");
        }
    }
    // Hand: s_in = 0.05, z_in = 0: 0 -> 0, 127 -> tanh(6.35)·2^15 ≈ 32767.9 -> 32767,
    // -128 -> -32767.9 -> -32768, 10 -> tanh(0.5)·2^15 = 15142.66 -> 15143.
    let table = build_lut_s8_to_s16(f64::tanh, 0.05, 0, Q15_SCALE);
    let mut out = [0i16; 4];
    lut_s8_to_s16(
        &ElementwiseShape::new(4),
        &table,
        &[0, 127, -128, 10],
        &mut out,
        &mut [],
    )
    .unwrap();
    assert_eq!(out, [0, 32767, -32768, 15143]);
    // NaN maps to 0.
    let table = build_lut_s8_to_s16(|_| f64::NAN, 1.0, 0, 1.0);
    assert!(table.iter().all(|&v| v == 0));
    expect_err("lut input length", buffer_len(Buffer::Input, 4, 3), 5i16, 4, |o| {
        lut_s8_to_s16(&ElementwiseShape::new(4), &table, &[0; 3], o, &mut [])
    });
    expect_err(
        "lut zero length",
        KernelError::ZeroDimension(Dim::Length),
        5i16,
        0,
        |o| lut_s8_to_s16(&ElementwiseShape::new(0), &table, &[], o, &mut []),
    );
}

#[test]
fn add_s16_hand_random_and_errors() {
    let same = AddS16Params::from_scales(1e-3, 1e-3, 1e-3).unwrap();
    let sh = ElementwiseShape::new(4);
    let mut out = [0i16; 4];
    add_s16(
        &sh,
        &same,
        &[1, 30000, -30000, -32768],
        &[2, 30000, -30000, 32767],
        &mut out,
        &mut [],
    )
    .unwrap();
    assert_eq!(out, [3, 32767, -32768, -1]);
    // Inverse depth (s = 1/1024) += a step at scale 1/4096: m_a = 1, m_b = 1/4, with ties
    // 2 · 0.25 = 0.5 -> 1 and -2 · 0.25 = -0.5 -> 0.
    let p = AddS16Params::from_scales(1.0 / 1024.0, 1.0 / 4096.0, 1.0 / 1024.0).unwrap();
    add_s16(&sh, &p, &[100, 100, 0, 0], &[4, -4, 2, -2], &mut out, &mut []).unwrap();
    assert_eq!(out, [101, 99, 1, 0]);

    let mut rng = Rng(0xBEEF_CAFE_F00D_D00D);
    let mut stats = Stats::default();
    for _ in 0..2000 {
        let (sa, sb, so) = (
            rng.log_real(1e-5, 1e-2),
            rng.log_real(1e-5, 1e-2),
            rng.log_real(1e-5, 1e-2),
        );
        let p = AddS16Params::from_scales(sa, sb, so).unwrap();
        for _ in 0..50 {
            let (a, b) = (rng.int(-32768, 32767) as i16, rng.int(-32768, 32767) as i16);
            let want = quantize_f((sa * a as f64 + sb * b as f64) / so, -32768, 32767);
            stats.add(p.apply(a, b) as i64, want as i64);
        }
    }
    stats.report("add_s16 vs float", 1);

    let bad = AddS16Params {
        multiplier_b: BAD_MULTIPLIER,
        ..same
    };
    expect_err(
        "add multiplier",
        KernelError::InvalidMultiplier {
            operand: Operand::InputB,
            index: 0,
        },
        5i16,
        4,
        |o| add_s16(&sh, &bad, &[0; 4], &[0; 4], o, &mut []),
    );
    expect_err("add b length", buffer_len(Buffer::InputB, 4, 3), 5i16, 4, |o| {
        add_s16(&sh, &same, &[0; 4], &[0; 3], o, &mut [])
    });
    expect_err("add output length", buffer_len(Buffer::Output, 4, 5), 5i16, 5, |o| {
        add_s16(&sh, &same, &[0; 4], &[0; 4], o, &mut [])
    });
    expect_err("mul a length", buffer_len(Buffer::Input, 4, 2), 5i16, 4, |o| {
        mul_q15(&sh, &[0; 2], &[0; 4], o, &mut [])
    });
    expect_err("mul zero", KernelError::ZeroDimension(Dim::Length), 5i16, 0, |o| {
        mul_q15(&ElementwiseShape::new(0), &[], &[], o, &mut [])
    });
    expect_err("update q length", buffer_len(Buffer::InputC, 4, 3), 5i16, 4, |o| {
        gru_update_q15(&sh, &[0; 4], &[0; 4], &[0; 3], o, &mut [])
    });
    expect_err("update z length", buffer_len(Buffer::InputB, 4, 5), 5i16, 4, |o| {
        gru_update_q15(&sh, &[0; 4], &[0; 5], &[0; 4], o, &mut [])
    });
    expect_err("update output length", buffer_len(Buffer::Output, 4, 3), 5i16, 3, |o| {
        gru_update_q15(&sh, &[0; 4], &[0; 4], &[0; 4], o, &mut [])
    });
    assert!(matches!(
        AddS16Params::from_scales(1.0, 0.0, 1.0),
        Err(MultiplierError::NotFiniteOrNegative(_))
    ));
    assert!(matches!(
        AddS16Params::from_scales(1.0, 1.0, 1e-10),
        Err(MultiplierError::TooLarge(_))
    ));
}

#[test]
fn scratch_is_zero() {
    use ctadepth_runtime::kernels::reference::{gru, movement, norm};
    assert_eq!(movement::scratch_bytes(&ConcatShape { h: 3, w: 3 }), 0);
    assert_eq!(
        movement::scratch_bytes(&ResampleShape {
            in_h: 1,
            in_w: 1,
            channels: 1,
            out_h: 1,
            out_w: 1
        }),
        0
    );
    assert_eq!(norm::scratch_bytes(&LayerNormShape { tokens: 1, channels: 1 }), 0);
    assert_eq!(gru::scratch_bytes(&ElementwiseShape::new(5)), 0);
}
