//! Scalar reference kernels against hand-computed cases, an independent i64 oracle, float
//! computations and their error paths (public API only).

mod support;

use ctadepth_runtime::kernels::reference::lut::lut_s16_interp_one;
use ctadepth_runtime::kernels::{
    add_s8, build_lut_s16_interp, build_lut_s8, conv2d_s8, lut_s16_interp, lut_s8, max_pool_s8, AddParams, Buffer,
    Conv2dParams, Conv2dShape, Dim, ElementwiseShape, KernelError, MaxPoolShape, Operand, OutputRange, Padding,
    LUT_S16_LEN,
};
use ctadepth_runtime::quant::{requantize, Multiplier, MultiplierError};
use support::quantize_f;
use support::rng::Rng;

// ---------------------------------------------------------------------------------------------
// Helpers

fn dims(shape: &Conv2dShape) -> (usize, usize) {
    let p = shape.padding;
    let eh = (shape.kernel_h - 1) * shape.dilation_h + 1;
    let ew = (shape.kernel_w - 1) * shape.dilation_w + 1;
    (
        (shape.in_h + p.top + p.bottom - eh) / shape.stride_h + 1,
        (shape.in_w + p.left + p.right - ew) / shape.stride_w + 1,
    )
}

/// Materialises the zero-padded input (padding holds the *code* `pad`), as i64.
fn padded(shape: &Conv2dShape, input: &[i8], pad: i64) -> (usize, usize, Vec<i64>) {
    let p = shape.padding;
    let (ph, pw, c) = (shape.in_h + p.top + p.bottom, shape.in_w + p.left + p.right, shape.in_c);
    let mut out = vec![pad; ph * pw * c];
    for y in 0..shape.in_h {
        for x in 0..shape.in_w {
            for ch in 0..c {
                out[((y + p.top) * pw + x + p.left) * c + ch] = input[(y * shape.in_w + x) * c + ch] as i64;
            }
        }
    }
    (ph, pw, out)
}

/// Independent oracle: pad with the code `z_in` (real 0), valid convolution in i64, then the spec-2
/// requantization.
fn conv_oracle(shape: &Conv2dShape, p: &Conv2dParams<'_>, input: &[i8]) -> Vec<i8> {
    let z = p.input_zero_point as i64;
    let (_, pw, xp) = padded(shape, input, z);
    let (oh, ow) = dims(shape);
    let (kh, kw, ci, co) = (shape.kernel_h, shape.kernel_w, shape.in_c, shape.out_c);
    let mut out = vec![0i8; oh * ow * co];
    for oy in 0..oh {
        for ox in 0..ow {
            for c in 0..co {
                let mut acc = p.bias[c] as i64;
                for ky in 0..kh {
                    for kx in 0..kw {
                        let y = oy * shape.stride_h + ky * shape.dilation_h;
                        let x = ox * shape.stride_w + kx * shape.dilation_w;
                        for i in 0..ci {
                            let w = p.weights[((c * kh + ky) * kw + kx) * ci + i] as i64;
                            acc += w * (xp[(y * pw + x) * ci + i] - z);
                        }
                    }
                }
                let acc = i32::try_from(acc).expect("oracle accumulator fits i32");
                out[(oy * ow + ox) * co + c] =
                    requantize(acc, p.multipliers[c], p.output_zero_point, p.range.lo, p.range.hi) as i8;
            }
        }
    }
    out
}

/// Float convolution on dequantized tensors (padding = real 0), result in real units.
fn conv_float(shape: &Conv2dShape, input: &[i8], s_in: f64, z_in: i32, w: &[i8], s_w: &[f64], b: &[f64]) -> Vec<f64> {
    let (_, pw, xp) = padded(shape, input, z_in as i64);
    let (oh, ow) = dims(shape);
    let (kh, kw, ci, co) = (shape.kernel_h, shape.kernel_w, shape.in_c, shape.out_c);
    let mut out = vec![0f64; oh * ow * co];
    for oy in 0..oh {
        for ox in 0..ow {
            for c in 0..co {
                let mut acc = b[c];
                for ky in 0..kh {
                    for kx in 0..kw {
                        let y = oy * shape.stride_h + ky * shape.dilation_h;
                        let x = ox * shape.stride_w + kx * shape.dilation_w;
                        for i in 0..ci {
                            let wr = s_w[c] * w[((c * kh + ky) * kw + kx) * ci + i] as f64;
                            let xr = s_in * (xp[(y * pw + x) * ci + i] - z_in as i64) as f64;
                            acc += wr * xr;
                        }
                    }
                }
                out[(oy * ow + ox) * co + c] = acc;
            }
        }
    }
    out
}

/// Random weights, bias and scales for `shape`; checks the kernel equals the oracle exactly and
/// is within ±1 of the float result quantized with the same scales. Returns (equal, total).
fn random_conv_case(rng: &mut Rng, shape: &Conv2dShape, relu: bool) -> (usize, usize) {
    let input = rng.codes_in(shape.input_len().unwrap(), -128, 127);
    let weights = rng.codes_in(shape.weights_len().unwrap(), -127, 127);
    let z_in = rng.int(-128, 127) as i32;
    let s_in = rng.real(0.005, 0.1);
    let s_w: Vec<f64> = (0..shape.out_c).map(|_| rng.real(0.0005, 0.02)).collect();
    let bias: Vec<i32> = (0..shape.out_c).map(|_| rng.int(-20000, 20000) as i32).collect();
    let b_real: Vec<f64> = bias.iter().zip(&s_w).map(|(&b, &s)| b as f64 * s_in * s).collect();
    let real = conv_float(shape, &input, s_in, z_in, &weights, &s_w, &b_real);
    let max_abs = real.iter().fold(1e-9f64, |m, v| m.max(v.abs()));
    // Most outputs in range, a few saturated.
    let s_out = max_abs / rng.real(90.0, 160.0);
    let z_out = rng.int(-30, 30) as i32;
    let multipliers: Vec<Multiplier> = s_w
        .iter()
        .map(|&s| Multiplier::from_real(s_in * s / s_out).unwrap())
        .collect();
    let range = if relu {
        OutputRange::relu(z_out)
    } else {
        OutputRange::FULL
    };
    let params = Conv2dParams {
        weights: &weights,
        bias: &bias,
        multipliers: &multipliers,
        input_zero_point: z_in,
        output_zero_point: z_out,
        range,
    };
    let mut out = vec![0i8; shape.output_len().unwrap()];
    conv2d_s8(shape, &params, &input, &mut out, &mut []).unwrap();
    assert_eq!(out, conv_oracle(shape, &params, &input), "{shape:?}");
    let mut equal = 0;
    for (i, (&q, &r)) in out.iter().zip(&real).enumerate() {
        let f = quantize_f(r / s_out + z_out as f64, range.lo, range.hi);
        assert!(
            (q as i32 - f).abs() <= 1,
            "{shape:?} output {i}: int {q}, float {f} ({r})"
        );
        equal += (q as i32 == f) as usize;
    }
    (equal, out.len())
}

// ---------------------------------------------------------------------------------------------
// conv2d_s8

#[test]
fn conv_hand_case_padded_taps_are_real_zero() {
    // 3×3 input, 1 channel, z_in = 5: real values s_in · [[0, 1, 2], [3, 4, 5], [6, 7, 8]].
    let input: [i8; 9] = [5, 6, 7, 8, 9, 10, 11, 12, 13];
    // Channel 0: box filter; channel 1: a Laplacian. OHWI with in_c = 1.
    let weights: [i8; 18] = [1, 1, 1, 1, 1, 1, 1, 1, 1, 0, 1, 0, 1, -2, 1, 0, 1, 0];
    let bias = [0, 10];
    let half = Multiplier::from_real(0.5).unwrap();
    let multipliers = [half, half];
    let shape = Conv2dShape::new(3, 3, 1, 2, 3, 3).with_padding(Padding::symmetric(1));
    let params = Conv2dParams {
        weights: &weights,
        bias: &bias,
        multipliers: &multipliers,
        input_zero_point: 5,
        output_zero_point: -3,
        range: OutputRange::FULL,
    };
    let mut out = [0i8; 18];
    conv2d_s8(&shape, &params, &input, &mut out, &mut []).unwrap();
    // Accumulators (x − z_in summed over in-bounds taps only):
    //   ch0 [[8, 15, 12], [21, 36, 27], [20, 33, 24]], ch1 [[14, 14, 12], [14, 18, 14], [8, 14, 6]];
    //   out = floor(acc / 2 + 1/2) − 3 (15 / 2 = 7.5 rounds up to 8).
    // With −z_in · Σw folded into the bias, the corner of ch0 would instead see its 5 padded taps
    // as code 0 (real −5 · s_in each): acc 8 − 25 = −17, output −11.
    let ch0 = [1, 5, 3, 8, 15, 11, 7, 14, 9];
    let ch1 = [4, 4, 3, 4, 6, 4, 1, 4, 0];
    let expected: Vec<i8> = ch0.iter().zip(&ch1).flat_map(|(&a, &b)| [a, b]).collect();
    assert_eq!(out.to_vec(), expected);

    // Fused ReLU: clamp below at z_out; with a −40 bias on channel 1 some outputs go negative.
    let bias = [0, -40];
    let params = Conv2dParams {
        bias: &bias,
        range: OutputRange::relu(-3),
        ..params
    };
    conv2d_s8(&shape, &params, &input, &mut out, &mut []).unwrap();
    // ch1 accs − 50: [[-36, -36, -38], [-36, -32, -36], [-42, -36, -44]] → /2 − 3 ≤ −3 → clamp −3.
    assert!(out.iter().skip(1).step_by(2).all(|&v| v == -3));
    assert_eq!(out.iter().step_by(2).copied().collect::<Vec<_>>(), ch0.to_vec());
}

#[test]
fn conv_random_against_float_and_oracle() {
    let mut rng = Rng(0x1234_5678_9ABC_DEF1);
    let (mut equal, mut total) = (0, 0);
    let mut cases = 0;
    while cases < 300 {
        let k = [1, 1, 2, 3, 3, 5, 7][rng.usize(0, 6)];
        let shape = Conv2dShape {
            in_h: rng.usize(1, 10),
            in_w: rng.usize(1, 10),
            in_c: rng.usize(1, 8),
            out_c: rng.usize(1, 6),
            kernel_h: if rng.usize(0, 3) == 0 { rng.usize(1, 5) } else { k },
            kernel_w: if rng.usize(0, 3) == 0 { rng.usize(1, 5) } else { k },
            stride_h: rng.usize(1, 3),
            stride_w: rng.usize(1, 3),
            dilation_h: rng.usize(1, 2),
            dilation_w: rng.usize(1, 2),
            padding: Padding {
                top: rng.usize(0, 3),
                bottom: rng.usize(0, 3),
                left: rng.usize(0, 3),
                right: rng.usize(0, 3),
            },
        };
        if shape.output_dims().is_err() {
            continue; // window larger than the padded input
        }
        let relu = rng.0 & 1 == 0;
        let (e, t) = random_conv_case(&mut rng, &shape, relu);
        equal += e;
        total += t;
        cases += 1;
    }
    let frac = equal as f64 / total as f64;
    println!("conv random: {equal}/{total} outputs equal to the float-rounded result ({frac:.5})");
    assert!(frac > 0.995, "{frac}");
}

#[test]
fn conv_network_shapes() {
    let mut rng = Rng(0xC0FF_EE00_1234_5679);
    let shapes = [
        // ResNet stem 7×7/2 p3.
        Conv2dShape::new(16, 20, 3, 8, 7, 7)
            .with_stride(2, 2)
            .with_padding(Padding::symmetric(3)),
        // 3×3 p1, and 3×3/2 p1.
        Conv2dShape::new(9, 11, 12, 6, 3, 3).with_padding(Padding::symmetric(1)),
        Conv2dShape::new(10, 12, 8, 8, 3, 3)
            .with_stride(2, 2)
            .with_padding(Padding::symmetric(1)),
        // 1×1, and 1×1/2 (downsample).
        Conv2dShape::new(7, 9, 16, 12, 1, 1),
        Conv2dShape::new(8, 8, 16, 12, 1, 1).with_stride(2, 2),
        // SepConvGRU: 1×5 p(0, 2) and 5×1 p(2, 0).
        Conv2dShape::new(6, 10, 18, 8, 1, 5).with_padding(Padding::hw(0, 2)),
        Conv2dShape::new(10, 6, 18, 8, 5, 1).with_padding(Padding::hw(2, 0)),
        // TF-style SAME for stride 2 on an even input: asymmetric (0, 1, 0, 1).
        Conv2dShape::new(8, 8, 4, 5, 3, 3)
            .with_stride(2, 2)
            .with_padding(Padding {
                top: 0,
                bottom: 1,
                left: 0,
                right: 1,
            }),
        // Dilation 2 with padding 2.
        Conv2dShape::new(9, 9, 5, 4, 3, 3)
            .with_dilation(2, 2)
            .with_padding(Padding::symmetric(2)),
        // Padding larger than the window on one side: whole windows in the padding give bias only.
        Conv2dShape::new(3, 3, 2, 3, 2, 2).with_padding(Padding {
            top: 3,
            bottom: 0,
            left: 0,
            right: 4,
        }),
    ];
    for shape in &shapes {
        for relu in [false, true] {
            let (e, t) = random_conv_case(&mut rng, shape, relu);
            assert!(e * 100 >= t * 98, "{shape:?}: {e}/{t}");
        }
    }
    let s = shapes[0];
    assert_eq!(s.output_dims(), Ok((8, 10)));
    assert_eq!(shapes[5].output_dims(), Ok((6, 10)));
    assert_eq!(shapes[7].output_dims(), Ok((4, 4)));
    assert_eq!(shapes[8].output_dims(), Ok((9, 9)));
}

#[test]
fn conv_extremes() {
    // The network's largest reduction (PPM bottleneck, 3×3 over 1536 channels): 13 824 taps.
    let shape = Conv2dShape::new(3, 3, 1536, 2, 3, 3).with_padding(Padding::symmetric(1));
    let n_in = shape.input_len().unwrap();
    let n_w = shape.weights_len().unwrap();
    let mut out = vec![0i8; shape.output_len().unwrap()];
    let mut checked = 0;
    for x in [-128i8, 127] {
        for z_in in [-128, 127, 0] {
            for w_pattern in 0..3 {
                // Channel 0: all +127 / all −127 / alternating; channel 1: the negation.
                let w0: Vec<i8> = (0..n_w / 2)
                    .map(|i| match w_pattern {
                        0 => 127,
                        1 => -127,
                        _ => [127, -127][i % 2],
                    })
                    .collect();
                let weights: Vec<i8> = w0.iter().copied().chain(w0.iter().map(|&w| -w)).collect();
                for z_out in [-128, 127] {
                    for m in [1e-9, 3e-7, 1.0] {
                        for bias in [[0, 0], [1 << 20, -(1 << 20)]] {
                            let mult = Multiplier::from_real(m).unwrap();
                            let params = Conv2dParams {
                                weights: &weights,
                                bias: &bias,
                                multipliers: &[mult, mult],
                                input_zero_point: z_in,
                                output_zero_point: z_out,
                                range: OutputRange::FULL,
                            };
                            let input = vec![x; n_in];
                            conv2d_s8(&shape, &params, &input, &mut out, &mut []).unwrap();
                            assert_eq!(out, conv_oracle(&shape, &params, &input));
                            checked += 1;
                        }
                    }
                }
            }
        }
    }
    assert_eq!(checked, 2 * 3 * 3 * 2 * 3 * 2);

    // The centre pixel of the all-(+127)-weights case with x = 127, z_in = −128: 13 824 · 127 · 255.
    let weights = vec![127i8; n_w];
    let m = Multiplier::from_real(1.0 / 447_690_240.0 * 100.0).unwrap();
    let params = Conv2dParams {
        weights: &weights,
        bias: &[0, 0],
        multipliers: &[m, m],
        input_zero_point: -128,
        output_zero_point: 0,
        range: OutputRange::FULL,
    };
    conv2d_s8(&shape, &params, &vec![127; n_in], &mut out, &mut []).unwrap();
    assert_eq!(out[(3 + 1) * 2], 100);

    // Bias at the ends of i32 with no taps' worth of room, and weights −128: refused.
    let small = Conv2dShape::new(2, 2, 1, 1, 1, 1);
    let base = Conv2dParams {
        weights: &[1],
        bias: &[i32::MAX],
        multipliers: &[Multiplier::from_real(1.0).unwrap()],
        input_zero_point: 0,
        output_zero_point: 0,
        range: OutputRange::FULL,
    };
    let mut o = [0i8; 4];
    assert_eq!(
        conv2d_s8(&small, &base, &[0; 4], &mut o, &mut []),
        Err(KernelError::AccumulatorOverflow { channel: 0 })
    );
    let p = Conv2dParams {
        bias: &[i32::MIN],
        ..base
    };
    assert_eq!(
        conv2d_s8(&small, &p, &[0; 4], &mut o, &mut []),
        Err(KernelError::AccumulatorOverflow { channel: 0 })
    );
    // Room for exactly one tap of 1 · 128 (z_in = 127 allows |x − z| = 255, z_in = 0 only 128).
    let p = Conv2dParams {
        bias: &[i32::MAX - 128],
        ..base
    };
    conv2d_s8(&small, &p, &[127, -128, 0, 1], &mut o, &mut []).unwrap();
    assert_eq!(o, [127, 127, 127, 127]);
    let p = Conv2dParams {
        input_zero_point: 127,
        ..p
    };
    assert_eq!(
        conv2d_s8(&small, &p, &[0; 4], &mut o, &mut []),
        Err(KernelError::AccumulatorOverflow { channel: 0 })
    );
    let p = Conv2dParams {
        weights: &[-128],
        bias: &[0],
        ..base
    };
    assert_eq!(
        conv2d_s8(&small, &p, &[0; 4], &mut o, &mut []),
        Err(KernelError::WeightOutOfRange { index: 0 })
    );
    // Largest multiplier with the largest accumulator saturates.
    let p = Conv2dParams {
        weights: &[127],
        bias: &[0],
        multipliers: &[Multiplier {
            mantissa: i32::MAX,
            shift: 30,
        }],
        ..base
    };
    conv2d_s8(&small, &p, &[127, -128, 0, 1], &mut o, &mut []).unwrap();
    assert_eq!(o, [127, -128, 0, 127]);
}

#[test]
fn conv_error_paths_never_panic() {
    let shape = Conv2dShape::new(4, 4, 2, 3, 3, 3).with_padding(Padding::symmetric(1));
    let input = [1i8; 32];
    let weights = [1i8; 54];
    let bias = [0i32; 3];
    let m = Multiplier::from_real(0.1).unwrap();
    let mults = [m; 3];
    let params = Conv2dParams {
        weights: &weights,
        bias: &bias,
        multipliers: &mults,
        input_zero_point: 0,
        output_zero_point: 0,
        range: OutputRange::FULL,
    };
    let mut out = [7i8; 48];
    assert_eq!(conv2d_s8(&shape, &params, &input, &mut out, &mut []), Ok(()));

    let run = |shape: &Conv2dShape, p: &Conv2dParams<'_>, input: &[i8], out_len: usize| {
        let mut out = vec![7i8; out_len];
        let r = conv2d_s8(shape, p, input, &mut out, &mut []);
        assert!(out.iter().all(|&v| v == 7), "output written on error");
        r
    };
    let len_err = |buffer, expected, actual| KernelError::BufferLength {
        buffer,
        expected,
        actual,
    };
    assert_eq!(
        run(&shape, &params, &input[..31], 48),
        Err(len_err(Buffer::Input, 32, 31))
    );
    assert_eq!(run(&shape, &params, &[0; 33], 48), Err(len_err(Buffer::Input, 32, 33)));
    assert_eq!(run(&shape, &params, &input, 47), Err(len_err(Buffer::Output, 48, 47)));
    assert_eq!(run(&shape, &params, &input, 0), Err(len_err(Buffer::Output, 48, 0)));
    let p = Conv2dParams {
        weights: &weights[..53],
        ..params
    };
    assert_eq!(run(&shape, &p, &input, 48), Err(len_err(Buffer::Weights, 54, 53)));
    let p = Conv2dParams {
        bias: &bias[..2],
        ..params
    };
    assert_eq!(run(&shape, &p, &input, 48), Err(len_err(Buffer::Bias, 3, 2)));
    let p = Conv2dParams {
        multipliers: &[m; 4],
        ..params
    };
    assert_eq!(run(&shape, &p, &input, 48), Err(len_err(Buffer::Multipliers, 3, 4)));
    let p = Conv2dParams {
        multipliers: &[m, m, Multiplier { mantissa: 5, shift: 0 }],
        ..params
    };
    assert_eq!(
        run(&shape, &p, &input, 48),
        Err(KernelError::InvalidMultiplier {
            operand: Operand::Output,
            index: 2
        })
    );
    let p = Conv2dParams {
        input_zero_point: 128,
        ..params
    };
    assert_eq!(
        run(&shape, &p, &input, 48),
        Err(KernelError::ZeroPointOutOfRange {
            operand: Operand::Input,
            value: 128
        })
    );
    let p = Conv2dParams {
        output_zero_point: -129,
        ..params
    };
    assert_eq!(
        run(&shape, &p, &input, 48),
        Err(KernelError::ZeroPointOutOfRange {
            operand: Operand::Output,
            value: -129
        })
    );
    for (lo, hi) in [(5, 4), (-129, 0), (0, 128)] {
        let p = Conv2dParams {
            range: OutputRange { lo, hi },
            ..params
        };
        assert_eq!(
            run(&shape, &p, &input, 48),
            Err(KernelError::InvalidOutputRange { lo, hi })
        );
    }

    // Zero dimensions, strides and dilations.
    type Zero = fn(&mut Conv2dShape);
    let zeroed: [(Zero, Dim); 10] = [
        (|s| s.in_h = 0, Dim::InputHeight),
        (|s| s.in_w = 0, Dim::InputWidth),
        (|s| s.in_c = 0, Dim::InputChannels),
        (|s| s.out_c = 0, Dim::OutputChannels),
        (|s| s.kernel_h = 0, Dim::KernelHeight),
        (|s| s.kernel_w = 0, Dim::KernelWidth),
        (|s| s.stride_h = 0, Dim::StrideHeight),
        (|s| s.stride_w = 0, Dim::StrideWidth),
        (|s| s.dilation_h = 0, Dim::DilationHeight),
        (|s| s.dilation_w = 0, Dim::DilationWidth),
    ];
    for (set, dim) in zeroed {
        let mut s = shape;
        set(&mut s);
        assert_eq!(run(&s, &params, &input, 48), Err(KernelError::ZeroDimension(dim)));
        assert_eq!(run(&s, &params, &[], 0), Err(KernelError::ZeroDimension(dim)));
    }
    // Window larger than the padded input.
    let s = Conv2dShape::new(2, 4, 2, 3, 3, 3);
    assert_eq!(
        run(&s, &params, &[0; 16], 0),
        Err(KernelError::WindowLargerThanInput(Dim::InputHeight))
    );
    let s = Conv2dShape::new(4, 4, 2, 3, 3, 3).with_dilation(1, 2);
    assert_eq!(
        run(&s, &params, &input, 0),
        Err(KernelError::WindowLargerThanInput(Dim::InputWidth))
    );
    // Sizes that overflow usize.
    let s = Conv2dShape::new(usize::MAX, 4, 2, 3, 3, 3).with_padding(Padding::symmetric(1));
    assert_eq!(
        run(&s, &params, &input, 48),
        Err(KernelError::DimensionOverflow(Dim::InputHeight))
    );
    let s = Conv2dShape::new(4, 4, 2, 3, 3, usize::MAX).with_dilation(1, 2);
    assert_eq!(
        run(&s, &params, &input, 48),
        Err(KernelError::DimensionOverflow(Dim::InputWidth))
    );
    let s = Conv2dShape::new(usize::MAX / 2, 4, 2, 3, 1, 1);
    assert_eq!(
        run(&s, &params, &input, 48),
        Err(KernelError::LengthOverflow(Buffer::Input))
    );
    let s = Conv2dShape::new(4, 4, 2, usize::MAX, 1, 1);
    assert_eq!(
        run(&s, &params, &input, 48),
        Err(KernelError::LengthOverflow(Buffer::Weights))
    );
    // Every error has a message.
    let e = run(&shape, &params, &input[..31], 48).unwrap_err();
    assert_eq!(e.to_string(), "input has length 31, the shape needs 32");
}

// ---------------------------------------------------------------------------------------------
// add_s8

fn add_float(a: i8, b: i8, s: (f64, i32, f64, i32, f64, i32), range: OutputRange) -> i32 {
    let (s_a, z_a, s_b, z_b, s_out, z_out) = s;
    let real = s_a * (a as i32 - z_a) as f64 + s_b * (b as i32 - z_b) as f64;
    quantize_f(real / s_out + z_out as f64, range.lo, range.hi)
}

#[test]
fn add_hand_case() {
    // s_a = 0.5, z_a = 0; s_b = 0.25, z_b = 10; s_out = 0.5, z_out = −5: every multiplier is a
    // power of two (0.5, 0.25, 2^−19), so the results are exact.
    let params = AddParams::from_scales(0.5, 0, 0.25, 10, 0.5, -5).unwrap();
    assert_eq!(params.left_shift, 20);
    assert_eq!(params.input_multiplier, Multiplier::from_real(0.5).unwrap());
    assert_eq!(params.input_b_multiplier, Multiplier::from_real(0.25).unwrap());
    assert_eq!(params.output_multiplier, Multiplier::from_real(2f64.powi(-19)).unwrap());
    let a = [4i8, 1, -1, 127, -128, 0];
    let b = [18i8, 11, 9, 127, -128, 10];
    // Reals: 2 + 2 = 4 → 8; 0.5 + 0.25 → 1.5 → 2 (tie up); −0.5 − 0.25 → −1.5 → −1 (tie up);
    // 63.5 + 29.25 → 185.5 → saturates; −64 − 34.5 → −197 → saturates; 0 → z_out.
    let expected = [3i8, -3, -6, 127, -128, -5];
    let mut out = [0i8; 6];
    let shape = ElementwiseShape::new(6);
    add_s8(&shape, &params, &a, &b, &mut out, &mut []).unwrap();
    assert_eq!(out, expected);
    let relu = params.with_range(OutputRange::relu(-5));
    add_s8(&shape, &relu, &a, &b, &mut out, &mut []).unwrap();
    assert_eq!(out, [3, -3, -5, 127, -5, -5]);
}

#[test]
fn add_random_against_float() {
    let mut rng = Rng(0xADD0_ADD0_1357_9BDF);
    let (mut equal, mut total) = (0usize, 0usize);
    for case in 0..2000 {
        let s_a = rng.real(0.001, 0.2);
        let s_b = s_a * rng.real(0.05, 20.0);
        let s_out = (s_a + s_b) * rng.real(0.5, 2.5);
        let (z_a, z_b, z_out) = (
            rng.int(-128, 127) as i32,
            rng.int(-128, 127) as i32,
            rng.int(-128, 127) as i32,
        );
        let s = (s_a, z_a, s_b, z_b, s_out, z_out);
        let mut params = AddParams::from_scales(s_a, z_a, s_b, z_b, s_out, z_out).unwrap();
        if case % 3 == 0 {
            params.range = OutputRange::relu(z_out);
        }
        let n = 64;
        let a = rng.codes_in(n, -128, 127);
        let b = rng.codes_in(n, -128, 127);
        let mut out = vec![0i8; n];
        add_s8(&ElementwiseShape::new(n), &params, &a, &b, &mut out, &mut []).unwrap();
        for i in 0..n {
            let f = add_float(a[i], b[i], s, params.range);
            assert!(
                (out[i] as i32 - f).abs() <= 1,
                "{s:?}: {} + {}: {} vs {f}",
                a[i],
                b[i],
                out[i]
            );
            equal += (out[i] as i32 == f) as usize;
            total += 1;
        }
    }
    let frac = equal as f64 / total as f64;
    println!("add random: {equal}/{total} equal to the float-rounded result ({frac:.5})");
    assert!(frac > 0.99, "{frac}");
}

#[test]
fn add_extremes() {
    let codes = [-128i8, -127, -1, 0, 1, 126, 127];
    for &(s_a, s_b, s_out) in &[(1.0, 1.0, 1.0), (0.01, 1.0, 0.5), (1.0, 1e-3, 2.0), (0.1, 0.1, 1e-3)] {
        for z_a in [-128, 127] {
            for z_b in [-128, 0, 127] {
                for z_out in [-128, 127] {
                    let s = (s_a, z_a, s_b, z_b, s_out, z_out);
                    let params = AddParams::from_scales(s_a, z_a, s_b, z_b, s_out, z_out).unwrap();
                    let a: Vec<i8> = codes.iter().flat_map(|&x| codes.iter().map(move |_| x)).collect();
                    let b: Vec<i8> = codes.iter().flat_map(|_| codes.iter().copied()).collect();
                    let mut out = vec![0i8; a.len()];
                    add_s8(&ElementwiseShape::new(a.len()), &params, &a, &b, &mut out, &mut []).unwrap();
                    for i in 0..a.len() {
                        let f = add_float(a[i], b[i], s, OutputRange::FULL);
                        assert!((out[i] as i32 - f).abs() <= 1, "{s:?} {} {}", a[i], b[i]);
                    }
                }
            }
        }
    }
    // Largest left shift with the largest input multipliers (just below 1) and largest inputs.
    let big = Multiplier {
        mantissa: i32::MAX,
        shift: 0,
    };
    let params = AddParams {
        input_zero_point: 127,
        input_b_zero_point: 127,
        output_zero_point: 0,
        left_shift: 22,
        input_multiplier: big,
        input_b_multiplier: big,
        output_multiplier: Multiplier::from_real(2f64.powi(-22)).unwrap(),
        range: OutputRange::FULL,
    };
    let mut out = [0i8; 2];
    add_s8(
        &ElementwiseShape::new(2),
        &params,
        &[-128, 127],
        &[-128, 127],
        &mut out,
        &mut [],
    )
    .unwrap();
    assert_eq!(out, [-128, 0]);
}

#[test]
fn add_error_paths() {
    let good = AddParams::from_scales(0.1, 0, 0.2, 0, 0.3, 0).unwrap();
    let shape = ElementwiseShape::new(4);
    let mut out = [9i8; 4];
    let len_err = |buffer, expected, actual| {
        Err(KernelError::BufferLength {
            buffer,
            expected,
            actual,
        })
    };
    assert_eq!(
        add_s8(&shape, &good, &[0; 3], &[0; 4], &mut out, &mut []),
        len_err(Buffer::Input, 4, 3)
    );
    assert_eq!(
        add_s8(&shape, &good, &[0; 4], &[0; 5], &mut out, &mut []),
        len_err(Buffer::InputB, 4, 5)
    );
    assert_eq!(
        add_s8(&shape, &good, &[0; 4], &[0; 4], &mut out[..3], &mut []),
        len_err(Buffer::Output, 4, 3)
    );
    assert_eq!(
        add_s8(&ElementwiseShape::new(0), &good, &[], &[], &mut [], &mut []),
        Err(KernelError::ZeroDimension(Dim::Length))
    );
    let bad = [
        (AddParams { left_shift: 23, ..good }, KernelError::InvalidLeftShift(23)),
        (AddParams { left_shift: -1, ..good }, KernelError::InvalidLeftShift(-1)),
        (
            AddParams {
                input_multiplier: Multiplier::from_real(1.0).unwrap(),
                ..good
            },
            KernelError::InvalidMultiplier {
                operand: Operand::Input,
                index: 0,
            },
        ),
        (
            AddParams {
                input_b_multiplier: Multiplier { mantissa: -1, shift: 0 },
                ..good
            },
            KernelError::InvalidMultiplier {
                operand: Operand::InputB,
                index: 0,
            },
        ),
        (
            AddParams {
                output_multiplier: Multiplier {
                    mantissa: 1 << 30,
                    shift: 31,
                },
                ..good
            },
            KernelError::InvalidMultiplier {
                operand: Operand::Output,
                index: 0,
            },
        ),
        (
            AddParams {
                input_b_zero_point: 200,
                ..good
            },
            KernelError::ZeroPointOutOfRange {
                operand: Operand::InputB,
                value: 200,
            },
        ),
        (
            good.with_range(OutputRange { lo: 10, hi: 9 }),
            KernelError::InvalidOutputRange { lo: 10, hi: 9 },
        ),
    ];
    for (p, e) in bad {
        assert_eq!(add_s8(&shape, &p, &[0; 4], &[0; 4], &mut out, &mut []), Err(e));
    }
    assert_eq!(out, [9; 4], "output written on error");
    assert!(matches!(
        AddParams::from_scales(0.0, 0, 1.0, 0, 1.0, 0),
        Err(MultiplierError::NotFiniteOrNegative(_))
    ));
    assert!(matches!(
        AddParams::from_scales(1.0, 0, f64::NAN, 0, 1.0, 0),
        Err(MultiplierError::NotFiniteOrNegative(_))
    ));
    assert!(matches!(
        AddParams::from_scales(1.0, 0, 1.0, 0, 1e-30, 0),
        Err(MultiplierError::TooLarge(_))
    ));
}

// ---------------------------------------------------------------------------------------------
// Lookup tables

fn gelu(x: f64) -> f64 {
    0.5 * x * (1.0 + libm::erf(x / std::f64::consts::SQRT_2))
}

fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

#[test]
fn lut_s8_against_float() {
    type Case = (&'static str, fn(f64) -> f64, f64, i32, f64, i32);
    let cases: [Case; 5] = [
        ("gelu", gelu, 8.0 / 128.0, 0, 8.5 / 255.0, -113),
        ("gelu asym", gelu, 0.05, -40, 0.03, -120),
        ("sigmoid", sigmoid, 8.0 / 128.0, 0, 1.0 / 256.0, -128),
        ("tanh", f64::tanh, 4.0 / 128.0, 10, 1.0 / 128.0, 0),
        ("tanh narrow", f64::tanh, 0.1, 0, 0.5 / 128.0, 0),
    ];
    for (name, f, s_in, z_in, s_out, z_out) in cases {
        let table = build_lut_s8(f, s_in, z_in, s_out, z_out);
        let mut clamped = 0;
        for q in -128i32..=127 {
            let t = table[(q + 128) as usize] as i32;
            let v = f(s_in * (q - z_in) as f64) / s_out + z_out as f64;
            if v < -128.5 {
                assert_eq!(t, -128, "{name} {q}");
                clamped += 1;
            } else if v > 127.5 {
                assert_eq!(t, 127, "{name} {q}");
                clamped += 1;
            } else {
                assert!((t as f64 - v).abs() <= 0.5 + 1e-9, "{name} {q}: {t} vs {v}");
            }
        }
        assert!(clamped < 256, "{name}");
        // The kernel applies the table to every code.
        let input: Vec<i8> = (-128..=127).map(|q| q as i8).collect();
        let mut out = vec![0i8; 256];
        lut_s8(&ElementwiseShape::new(256), &table, &input, &mut out, &mut []).unwrap();
        assert_eq!(out, table.to_vec(), "{name}");
    }
    // Half away from zero: 0.5 → 1, −0.5 → −1, and NaN → z_out.
    let t = build_lut_s8(|x| x, 0.5, 0, 1.0, 0);
    assert_eq!((t[128 + 1], t[128 - 1], t[128 + 3], t[128 - 3]), (1, -1, 2, -2));
    let t = build_lut_s8(|_| f64::NAN, 1.0, 0, 1.0, 7);
    assert!(t.iter().all(|&v| v == 7));
    let t = build_lut_s8(|x| 1.0 / x, 1.0, 0, 1.0, 0);
    assert_eq!((t[128], t[127], t[129]), (127, -1, 1)); // 1/0 = +inf saturates

    let mut out = [0i8; 3];
    assert_eq!(
        lut_s8(&ElementwiseShape::new(3), &t, &[0; 2], &mut out, &mut []),
        Err(KernelError::BufferLength {
            buffer: Buffer::Input,
            expected: 3,
            actual: 2
        })
    );
    assert_eq!(
        lut_s8(&ElementwiseShape::new(2), &t, &[0; 2], &mut out, &mut []),
        Err(KernelError::BufferLength {
            buffer: Buffer::Output,
            expected: 2,
            actual: 3
        })
    );
    assert_eq!(
        lut_s8(&ElementwiseShape::new(0), &t, &[], &mut [], &mut []),
        Err(KernelError::ZeroDimension(Dim::Length))
    );
}

/// The int16 scheme written independently: `t[i] + round(d · frac / 128)`, ties toward +inf, via
/// exact floor division in i64.
fn lut_s16_definition(t: &[i16; LUT_S16_LEN], x: i16) -> i16 {
    let u = x as i64 + 32768;
    let (i, frac) = ((u / 128) as usize, u % 128);
    let d = t[i + 1] as i64 - t[i] as i64;
    let y = t[i] as i64 + (2 * d * frac + 128).div_euclid(256);
    i16::try_from(y).unwrap()
}

fn check_s16(name: &str, f: fn(f64) -> f64, s_in: f64, s_out: f64, max_f2: f64) -> f64 {
    let table = build_lut_s16_interp(f, s_in, 0, s_out, 0);
    let input: Vec<i16> = (i16::MIN..=i16::MAX).collect();
    let mut out = vec![0i16; input.len()];
    lut_s16_interp(&ElementwiseShape::new(input.len()), &table, &input, &mut out, &mut []).unwrap();
    // Bound in output steps: 1/2 (node rounding) + 1/2 (interpolation rounding) + h²·max|f''|/8,
    // with h = 128·s_in; the int16 clamp can add at most 1 where |f| reaches the range's end.
    let h = 128.0 * s_in;
    let bound = 1.0 + h * h * max_f2 / (8.0 * s_out);
    let mut max_err = 0f64;
    for (&x, &y) in input.iter().zip(&out) {
        assert_eq!(y, lut_s16_definition(&table, x), "{name} {x}");
        assert_eq!(y, lut_s16_interp_one(&table, x));
        let v = (f(s_in * x as f64) / s_out).clamp(-32768.0, 32767.0);
        max_err = max_err.max((y as f64 - v).abs());
        if (x as i32 + 32768) % 128 == 0 {
            // Exact at the nodes: the correctly rounded (half away from zero), clamped value.
            let j = (x as i32 + 32768) as usize / 128;
            let r = libm::round(f(s_in * x as f64) / s_out).clamp(-32768.0, 32767.0) as i16;
            assert_eq!((y, table[j]), (r, r), "{name} node {j}");
        }
    }
    println!("lut_s16 {name}: max error {max_err:.3} output steps, bound {bound:.3}");
    assert!(max_err <= bound, "{name}: {max_err} > {bound}");
    max_err
}

#[test]
fn lut_s16_interp_all_inputs() {
    // Sigmoid on [-8, 8), output in Q15: max|σ''| = 1/(6√3).
    let e = check_s16(
        "sigmoid",
        sigmoid,
        2f64.powi(-12),
        2f64.powi(-15),
        1.0 / (6.0 * 3f64.sqrt()),
    );
    assert!(e < 1.4);
    // tanh on [-8, 8), output Q15 (saturates at +1): max|tanh''| = 4/(3√3).
    check_s16(
        "tanh",
        f64::tanh,
        2f64.powi(-12),
        2f64.powi(-15),
        4.0 / (3.0 * 3f64.sqrt()),
    );
    // tanh on [-4, 4): finer nodes, tighter bound.
    check_s16(
        "tanh fine",
        f64::tanh,
        2f64.powi(-13),
        2f64.powi(-15),
        4.0 / (3.0 * 3f64.sqrt()),
    );

    // Steepest possible tables (neighbours at the ends of int16): no overflow, output between the
    // neighbours, and equal to the definition.
    let mut table = [0i16; LUT_S16_LEN];
    for (j, t) in table.iter_mut().enumerate() {
        *t = if j % 2 == 0 { i16::MIN } else { i16::MAX };
    }
    for x in i16::MIN..=i16::MAX {
        let y = lut_s16_interp_one(&table, x);
        assert_eq!(y, lut_s16_definition(&table, x));
    }
    // Errors.
    let mut out = [0i16; 2];
    assert_eq!(
        lut_s16_interp(&ElementwiseShape::new(2), &table, &[0; 1], &mut out, &mut []),
        Err(KernelError::BufferLength {
            buffer: Buffer::Input,
            expected: 2,
            actual: 1
        })
    );
    assert_eq!(
        lut_s16_interp(&ElementwiseShape::new(0), &table, &[], &mut [], &mut []),
        Err(KernelError::ZeroDimension(Dim::Length))
    );
}

// ---------------------------------------------------------------------------------------------
// max_pool_s8

#[test]
fn max_pool_hand_case() {
    // 4×4×2, 3×3 stride 2 pad 1 → 2×2×2. Channel 0 is all negative: padded taps must not count
    // as 0. Channel 1 is mixed.
    let c0 = [
        -10, -20, -30, -40, -50, -60, -70, -80, -90, -100, -110, -120, -128, -127, -126, -125,
    ];
    let c1 = [3, -1, 4, -1, 5, -9, 2, -6, -5, 3, -5, 8, 9, -7, 9, -3];
    let input: Vec<i8> = c0.iter().zip(&c1).flat_map(|(&a, &b)| [a as i8, b as i8]).collect();
    let shape = MaxPoolShape::new(4, 4, 2, 3, 2, 1);
    assert_eq!(shape.output_dims(), Ok((2, 2)));
    let mut out = [0i8; 8];
    max_pool_s8(&shape, &input, &mut out, &mut []).unwrap();
    assert_eq!(out, [-10, 5, -20, 4, -50, 9, -60, 9]);

    // A window of −128 only.
    let shape = MaxPoolShape::new(2, 2, 1, 2, 2, 1);
    let mut out = [0i8; 4];
    max_pool_s8(&shape, &[-128, -128, -128, 127], &mut out, &mut []).unwrap();
    assert_eq!(out, [-128, -128, -128, 127]);

    // Asymmetric padding and rectangular window: 2×3 window, stride (1, 2), pad bottom 1 right 2.
    let shape = MaxPoolShape {
        in_h: 2,
        in_w: 3,
        channels: 1,
        kernel_h: 2,
        kernel_w: 3,
        stride_h: 1,
        stride_w: 2,
        padding: Padding {
            top: 0,
            bottom: 1,
            left: 0,
            right: 2,
        },
    };
    assert_eq!(shape.output_dims(), Ok((2, 2)));
    let mut out = [0i8; 4];
    max_pool_s8(&shape, &[-5, -3, -7, -2, -9, -8], &mut out, &mut []).unwrap();
    assert_eq!(out, [-2, -7, -2, -8]);
}

#[test]
fn max_pool_error_paths() {
    let mut out = [0i8; 4];
    let shape = MaxPoolShape::new(4, 4, 1, 3, 2, 1);
    assert_eq!(
        max_pool_s8(&shape, &[0; 15], &mut out, &mut []),
        Err(KernelError::BufferLength {
            buffer: Buffer::Input,
            expected: 16,
            actual: 15
        })
    );
    assert_eq!(
        max_pool_s8(&shape, &[0; 16], &mut out[..3], &mut []),
        Err(KernelError::BufferLength {
            buffer: Buffer::Output,
            expected: 4,
            actual: 3
        })
    );
    assert_eq!(
        max_pool_s8(&MaxPoolShape::new(4, 4, 1, 3, 2, 3), &[0; 16], &mut out, &mut []),
        Err(KernelError::PaddingNotSmallerThanWindow(Dim::KernelHeight))
    );
    assert_eq!(
        max_pool_s8(&MaxPoolShape::new(4, 4, 1, 3, 0, 1), &[0; 16], &mut out, &mut []),
        Err(KernelError::ZeroDimension(Dim::StrideHeight))
    );
    assert_eq!(
        max_pool_s8(&MaxPoolShape::new(4, 4, 0, 3, 2, 1), &[], &mut [], &mut []),
        Err(KernelError::ZeroDimension(Dim::InputChannels))
    );
    assert_eq!(
        max_pool_s8(&MaxPoolShape::new(1, 4, 1, 3, 1, 0), &[0; 4], &mut out, &mut []),
        Err(KernelError::WindowLargerThanInput(Dim::InputHeight))
    );
    assert_eq!(
        max_pool_s8(
            &MaxPoolShape::new(usize::MAX, 4, 1, 3, 1, 1),
            &[0; 4],
            &mut out,
            &mut []
        ),
        Err(KernelError::DimensionOverflow(Dim::InputHeight))
    );
    assert_eq!(out, [0; 4]);
}

#[test]
fn scratch_is_zero_for_reference_kernels() {
    use ctadepth_runtime::kernels::reference::{add, conv2d, lut, pool};
    assert_eq!(conv2d::scratch_bytes(&Conv2dShape::new(4, 4, 2, 3, 3, 3)), 0);
    assert_eq!(add::scratch_bytes(&ElementwiseShape::new(4)), 0);
    assert_eq!(lut::scratch_bytes(&ElementwiseShape::new(4)), 0);
    assert_eq!(pool::scratch_bytes(&MaxPoolShape::new(4, 4, 1, 3, 2, 1)), 0);
    // Larger scratch than needed is accepted.
    let mut scratch = [0u8; 16];
    let mut out = [0i8; 4];
    max_pool_s8(&MaxPoolShape::new(4, 4, 1, 3, 2, 1), &[0; 16], &mut out, &mut scratch).unwrap();
}
