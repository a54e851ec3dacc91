//! Integer softmax, window attention, CTA attention and convex upsampling against f64
//! reimplementations of the float executor's semantics (`converter/src/float/kernels.rs`), hand
//! cases and error paths (public API only). Run with `--nocapture` to see the measured errors.

mod support;

use ctadepth_runtime::kernels::reference::attention::{
    attention_apply_s8, attention_apply_scratch_bytes, attention_matrix_s8, attention_matrix_scratch_bytes,
    build_convex_exp_table, convex_upsample_s16, convex_upsample_scratch_bytes, window_attention_s8,
    window_attention_scratch_bytes, AttentionApplyParams, AttentionMatrixParams, AttentionShape, ConvexUpsampleParams,
    ConvexUpsampleShape, WindowAttentionParams, WindowAttentionShape, CONVEX_EXP_LEN, CONVEX_EXP_ONE, MAX_DOT_LEN,
    MAX_WINDOW,
};
use ctadepth_runtime::kernels::reference::softmax::{
    exp_q31, logit_from_real, logit_multiplier, prob_output_multiplier, softmax_row, softmax_row_by, EXP_HI_LEN,
    EXP_HI_MANTISSA, EXP_HI_SHIFT, EXP_LO, EXP_LO_LEN, EXP_ONE, EXP_RANGE, LOGIT_ONE, L_FRAC, MASK_LOGIT, PROB_ONE,
};
use ctadepth_runtime::kernels::{Buffer, Dim, KernelError, Operand, OutputRange};
use ctadepth_runtime::quant::{scale_rounded, Multiplier, MultiplierError};
use support::quantize_f;
use support::rng::Rng;

// ---------------------------------------------------------------------------------------------
// Helpers

/// f64 softmax (subtract the max, exponentiate, divide by the sum).
fn softmax_f64(x: &[f64]) -> Vec<f64> {
    let m = x.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let e: Vec<f64> = x.iter().map(|v| (v - m).exp()).collect();
    let s: f64 = e.iter().sum();
    e.iter().map(|v| v / s).collect()
}

/// The stated worst-case error of a probability, in codes of 1/65535, for a row of `n` logits
/// (softmax module documentation; η = 0.952 rounded up to 0.96).
fn prob_bound(n: usize) -> f64 {
    0.5 + 65535.0 * 0.96 * (n as f64 + 1.0) / 2f64.powi(31) + 2f64.powi(-15)
}

/// Integer softmax of `logits` with the row-level checks of the softmax module documentation
/// (bound against the f64 softmax of the exact logits, row sum, ordering); returns the probabilities
/// and the largest error in codes.
fn checked_softmax(logits: &[i32]) -> (Vec<u16>, f64) {
    let n = logits.len();
    let mut p = vec![0u16; n];
    softmax_row(logits, &mut p).unwrap();
    let real: Vec<f64> = logits.iter().map(|&l| l as f64 / LOGIT_ONE as f64).collect();
    let pf = softmax_f64(&real);
    let mut max_err = 0.0f64;
    for (&pi, &fi) in p.iter().zip(&pf) {
        max_err = max_err.max((pi as f64 - 65535.0 * fi).abs());
    }
    assert!(max_err <= prob_bound(n), "n {n}: error {max_err} codes");
    let sum: i64 = p.iter().map(|&v| v as i64).sum();
    let half = (n / 2) as i64;
    assert!(sum <= 65535 + half && sum >= 65535 - half - 1, "n {n}: row sum {sum}");
    // Ordering: a larger logit never has a smaller probability.
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by_key(|&i| logits[i]);
    for w in order.windows(2) {
        assert!(
            p[w[0]] <= p[w[1]],
            "ordering broken at logits {} {}",
            logits[w[0]],
            logits[w[1]]
        );
        if logits[w[0]] == logits[w[1]] {
            assert_eq!(p[w[0]], p[w[1]]);
        }
    }
    (p, max_err)
}

// ---------------------------------------------------------------------------------------------
// Exp tables and softmax

#[test]
fn exp_tables_are_the_rounded_exponentials() {
    assert_eq!(L_FRAC, 10);
    assert_eq!(LOGIT_ONE, 1024);
    assert_eq!(MASK_LOGIT, -102_400);
    assert_eq!(EXP_RANGE as usize, EXP_HI_LEN * EXP_LO_LEN);
    for (l, &lo) in EXP_LO.iter().enumerate() {
        let exact = libm::round(2f64.powi(31) * libm::exp(-(l as f64) / 1024.0)) as u32;
        assert_eq!(lo, exact, "LO[{l}]");
    }
    for h in 0..EXP_HI_LEN {
        let s = EXP_HI_SHIFT[h] as i32;
        let v = 2f64.powi(31 + s) * libm::exp(-(h as f64) / 4.0);
        assert_eq!(EXP_HI_MANTISSA[h] as u64, libm::round(v) as u64, "M[{h}]");
        assert!(
            (1u64 << 31..1u64 << 32).contains(&(EXP_HI_MANTISSA[h] as u64)),
            "M[{h}] range"
        );
        assert!(h == 0 || v / 2.0 < 2f64.powi(31), "S[{h}] is not the smallest shift");
    }
    // The cut-off is the natural underflow: the first omitted high entry is below 1/2.
    assert!(2f64.powi(31) * libm::exp(-(EXP_HI_LEN as f64) / 4.0) < 0.5);
}

#[test]
fn exp_q31_is_monotone_and_accurate_everywhere() {
    assert_eq!(exp_q31(0), EXP_ONE);
    let mut prev = exp_q31(0);
    let mut eta = 0.0f64;
    let mut eta_at = 0;
    for d in 0..EXP_RANGE + 4096 {
        let e = exp_q31(d);
        assert!(e <= prev, "exp_q31 rises at d = {d}");
        prev = e;
        let err = (e as f64 - 2f64.powi(31) * (-(d as f64) / 1024.0).exp()).abs();
        if err > eta {
            eta = err;
            eta_at = d;
        }
    }
    for d in [EXP_RANGE, EXP_RANGE + 1, 1 << 20, u32::MAX - 1, u32::MAX] {
        assert_eq!(exp_q31(d), 0);
    }
    assert!(exp_q31(EXP_RANGE - 1) <= 1);
    println!("exp_q31: max error {eta:.4} units of 2^-31 at d = {eta_at}");
    assert!(eta <= 0.96, "eta {eta}");
}

#[test]
fn softmax_rows_against_f64() {
    let mut rng = Rng(0x1234_5678_9abc_def1);
    let one = LOGIT_ONE as i64;
    for n in [1usize, 2, 9, 49, 4800] {
        let mut worst = 0.0f64;
        let mut worst_sum = 0i64;
        let patterns: Vec<(&str, Vec<i32>)> = vec![
            ("tiny ±0.01 nat", (0..n).map(|_| rng.int(-10, 10) as i32).collect()),
            ("±5 nats", (0..n).map(|_| rng.int(-5 * one, 5 * one) as i32).collect()),
            (
                "±100 nats",
                (0..n).map(|_| rng.int(-100 * one, 100 * one) as i32).collect(),
            ),
            (
                "±30 nats around 2^30",
                (0..n)
                    .map(|_| (rng.int(-30 * one, 30 * one) + (1 << 30)) as i32)
                    .collect(),
            ),
            ("all equal", vec![12345; n]),
            ("all i32::MIN", vec![i32::MIN; n]),
            ("all i32::MAX", vec![i32::MAX; n]),
            ("one dominant", {
                let mut v: Vec<i32> = (0..n).map(|_| rng.int(-2 * one, 2 * one) as i32).collect();
                v[n / 3] = 30 * one as i32;
                v
            }),
            (
                "half at 0, half 8 nats down",
                (0..n).map(|i| if i % 2 == 0 { 0 } else { -8 * one as i32 }).collect(),
            ),
            (
                "i32 extremes",
                (0..n)
                    .map(|_| match rng.int(0, 3) {
                        0 => i32::MIN,
                        1 => i32::MAX,
                        2 => i32::MAX - rng.int(0, 20 * one) as i32,
                        _ => rng.int(i32::MIN as i64, i32::MAX as i64) as i32,
                    })
                    .collect(),
            ),
        ];
        for (name, logits) in patterns {
            let (p, err) = checked_softmax(&logits);
            let sum: i64 = p.iter().map(|&v| v as i64).sum();
            worst = worst.max(err);
            worst_sum = worst_sum.max((sum - 65535).abs());
            if n == 1 {
                assert_eq!(p, vec![PROB_ONE], "{name}");
            }
            if name == "one dominant" && n > 1 {
                // 30 nats above ±2 nats: the rest have e ≤ 2^31 · e^-28, the dominant one is 1.0.
                assert!(p[n / 3] >= 65535 - 1, "{name} n {n}: {}", p[n / 3]);
            }
            if name.starts_with("all") {
                let expect = (65535.0 / n as f64 + 0.5).floor() as u16;
                assert!(p.iter().all(|&v| v == expect), "{name} n {n}");
            }
        }
        println!(
            "softmax n = {n:4}: max |p − 65535·π| = {worst:.4} codes (bound {:.4}), max |Σp − 65535| = {worst_sum}",
            prob_bound(n)
        );
    }
}

#[test]
fn softmax_flat_rows_sum_as_documented() {
    for (n, sum) in [(4800usize, 67_200i64), (432, 65_664), (49, 65_513)] {
        let mut p = vec![0u16; n];
        softmax_row(&vec![-5000; n], &mut p).unwrap();
        assert_eq!(p.iter().map(|&v| v as i64).sum::<i64>(), sum, "n {n}");
    }
}

#[test]
fn softmax_is_monotone_in_each_logit() {
    let mut rng = Rng(77);
    for n in [2usize, 9, 49] {
        let base: Vec<i32> = (0..n).map(|_| rng.int(-8 * 1024, 8 * 1024) as i32).collect();
        let mut prev = 0u16;
        let mut l0 = -200_000i32;
        while l0 <= 200_000 {
            let mut row = base.clone();
            row[0] = l0;
            let mut p = vec![0u16; n];
            softmax_row(&row, &mut p).unwrap();
            assert!(p[0] >= prev, "n {n}: p0 fell from {prev} to {} at logit {l0}", p[0]);
            prev = p[0];
            l0 += 97;
        }
        assert_eq!(prev, PROB_ONE);
    }
}

#[test]
fn softmax_row_by_matches_the_slice_form_and_errors() {
    let logits = [5i32, -3000, 70000, 0, 70000];
    let mut a = [0u16; 5];
    softmax_row(&logits, &mut a).unwrap();
    let mut b = [0u16; 5];
    softmax_row_by(5, |j| logits[j], |j, p| b[j] = p);
    assert_eq!(a, b);
    assert_eq!(a[2], a[4]);
    softmax_row_by(0, |_| unreachable!(), |_, _| unreachable!());

    let mut out = [7u16; 4];
    assert_eq!(
        softmax_row(&[], &mut out[..0]),
        Err(KernelError::ZeroDimension(Dim::Length))
    );
    assert_eq!(
        softmax_row(&logits, &mut out),
        Err(KernelError::BufferLength {
            buffer: Buffer::Output,
            expected: 5,
            actual: 4
        })
    );
    assert_eq!(out, [7; 4]);
}

#[test]
fn offline_helpers() {
    assert_eq!(logit_from_real(1.0), 1024);
    assert_eq!(logit_from_real(-100.0), MASK_LOGIT);
    assert_eq!(logit_from_real(1.5 / 1024.0), 2);
    assert_eq!(logit_from_real(-1.5 / 1024.0), -2);
    assert_eq!(logit_from_real(f64::NAN), 0);
    assert_eq!(logit_from_real(f64::INFINITY), i32::MAX);
    assert_eq!(logit_from_real(-1e300), i32::MIN);
    let m = logit_multiplier(0.25, 0.5, 0.125).unwrap();
    assert!((m.to_real() - 0.25 * 0.5 * 0.125 * 1024.0).abs() < 1e-9);
    let m = prob_output_multiplier(0.05, 0.04).unwrap();
    assert!((m.to_real() / (0.05 / (65535.0 * 0.04)) - 1.0).abs() < 1e-9);
    assert!(matches!(
        prob_output_multiplier(0.05, 0.0),
        Err(MultiplierError::NotFiniteOrNegative(_))
    ));
    let t = build_convex_exp_table(0.05).unwrap();
    assert_eq!(t[0], CONVEX_EXP_ONE);
    assert_eq!(t[20], libm::round(2f64.powi(30) * (-1.0f64).exp()) as u32);
    assert_eq!(build_convex_exp_table(0.0).unwrap(), [CONVEX_EXP_ONE; CONVEX_EXP_LEN]);
    for bad in [-0.1, f64::NAN, f64::INFINITY] {
        assert!(matches!(
            build_convex_exp_table(bad),
            Err(MultiplierError::NotFiniteOrNegative(_))
        ));
    }
}

// ---------------------------------------------------------------------------------------------
// Window attention

/// f64 reimplementation of the float executor's `window_attention` on NHWC arrays
/// (`qk` `[Hp][Wp][2E]`, `v` `[Hp][Wp][E]`, table `[(2w−1)²][heads]`).
#[allow(clippy::too_many_arguments)]
fn window_attention_f64(
    qk: &[f64],
    v: &[f64],
    table: &[f64],
    hp: usize,
    wp: usize,
    e: usize,
    heads: usize,
    win: usize,
    shift: usize,
) -> Vec<f64> {
    let hd = e / heads;
    let scale = (hd as f64).powf(-0.5);
    let n = win * win;
    let span = 2 * win - 1;
    let region = |p: usize, size: usize| -> usize {
        if p < size - win {
            0
        } else if p < size - shift {
            1
        } else {
            2
        }
    };
    let mut out = vec![0.0; hp * wp * e];
    for wy in 0..hp / win {
        for wx in 0..wp / win {
            let pos: Vec<usize> = (0..n)
                .map(|t| ((wy * win + t / win + shift) % hp) * wp + (wx * win + t % win + shift) % wp)
                .collect();
            let reg: Vec<usize> = (0..n)
                .map(|t| region(wy * win + t / win, hp) * 3 + region(wx * win + t % win, wp))
                .collect();
            for h in 0..heads {
                for i in 0..n {
                    let logits: Vec<f64> = (0..n)
                        .map(|j| {
                            let dot: f64 = (0..hd)
                                .map(|d| {
                                    (qk[pos[i] * 2 * e + h * hd + d] * scale) * qk[pos[j] * 2 * e + e + h * hd + d]
                                })
                                .sum();
                            let idx = (i / win + win - 1 - j / win) * span + (i % win + win - 1 - j % win);
                            let mut val = dot + table[idx * heads + h];
                            if shift > 0 && reg[i] != reg[j] {
                                val += -100.0;
                            }
                            val
                        })
                        .collect();
                    let p = softmax_f64(&logits);
                    for c in 0..hd {
                        out[pos[i] * e + h * hd + c] = (0..n).map(|j| p[j] * v[pos[j] * e + h * hd + c]).sum();
                    }
                }
            }
        }
    }
    out
}

struct WinCase {
    h: usize,
    w: usize,
    hp: usize,
    wp: usize,
    shift: usize,
}

#[test]
fn window_attention_against_float() {
    let (e, heads, win) = (16usize, 2usize, 7usize);
    let cases = [
        WinCase {
            h: 9,
            w: 10,
            hp: 14,
            wp: 14,
            shift: 0,
        },
        WinCase {
            h: 9,
            w: 10,
            hp: 14,
            wp: 14,
            shift: 3,
        },
        WinCase {
            h: 3,
            w: 9,
            hp: 7,
            wp: 14,
            shift: 0,
        },
        WinCase {
            h: 3,
            w: 9,
            hp: 7,
            wp: 14,
            shift: 3,
        },
        WinCase {
            h: 14,
            w: 21,
            hp: 14,
            wp: 21,
            shift: 3,
        },
    ];
    let mut rng = Rng(0xfeed_beef_0042);
    let (mut total, mut exact, mut max_diff) = (0usize, 0usize, 0i32);
    for (ci, c) in cases.iter().enumerate() {
        let (s_qk, z_qk) = (0.018 + 0.004 * ci as f64, rng.int(-20, 20) as i32);
        let (s_v, z_v) = (0.05, rng.int(-10, 10) as i32);
        let (s_out, z_out) = (0.04, rng.int(-5, 5) as i32);
        // Real region random, padding = real 0 (the zero point), as after LN + zero padding.
        let mut qk = vec![z_qk as i8; c.hp * c.wp * 2 * e];
        let mut v = vec![z_v as i8; c.hp * c.wp * e];
        for y in 0..c.h {
            for x in 0..c.w {
                let p = y * c.wp + x;
                for ch in 0..2 * e {
                    qk[p * 2 * e + ch] = rng.int(-128, 127) as i8;
                }
                for ch in 0..e {
                    v[p * e + ch] = rng.int(-128, 127) as i8;
                }
            }
        }
        let span = 2 * win - 1;
        let table_f: Vec<f64> = (0..span * span * heads).map(|_| rng.real(-2.0, 2.0)).collect();
        let bias: Vec<i32> = table_f.iter().map(|&b| logit_from_real(b)).collect();
        let hd = e / heads;
        let scale = (hd as f64).powf(-0.5);
        let shape = WindowAttentionShape::new(c.hp, c.wp, e, heads, win).with_shift(c.shift);
        let params = WindowAttentionParams {
            bias: &bias,
            qk_zero_point: z_qk,
            v_zero_point: z_v,
            output_zero_point: z_out,
            logit_multiplier: logit_multiplier(scale, s_qk, s_qk).unwrap(),
            output_multiplier: prob_output_multiplier(s_v, s_out).unwrap(),
            mask_logit: MASK_LOGIT,
            range: OutputRange::FULL,
        };
        let mut out = vec![0i8; c.hp * c.wp * e];
        let mut scratch = vec![0u8; window_attention_scratch_bytes(&shape)];
        assert_eq!(scratch.len(), 6 * 49);
        window_attention_s8(&shape, &params, &qk, &v, &mut out, &mut scratch).unwrap();

        let qk_f: Vec<f64> = qk.iter().map(|&q| s_qk * (q as i32 - z_qk) as f64).collect();
        let v_f: Vec<f64> = v.iter().map(|&q| s_v * (q as i32 - z_v) as f64).collect();
        let reference = window_attention_f64(&qk_f, &v_f, &table_f, c.hp, c.wp, e, heads, win, c.shift);
        let (mut case_exact, mut case_max) = (0usize, 0i32);
        for (&o, &r) in out.iter().zip(&reference) {
            let expect = quantize_f(r / s_out + z_out as f64, -128, 127);
            let diff = (o as i32 - expect).abs();
            case_max = case_max.max(diff);
            case_exact += (diff == 0) as usize;
        }
        println!(
            "window attention {}x{} → {}x{}, shift {}: max diff {case_max} codes, {:.2}% exact",
            c.h,
            c.w,
            c.hp,
            c.wp,
            c.shift,
            100.0 * case_exact as f64 / out.len() as f64
        );
        assert!(case_max <= 1, "case {ci}: max diff {case_max}");
        total += out.len();
        exact += case_exact;
        max_diff = max_diff.max(case_max);
    }
    println!(
        "window attention overall: max diff {max_diff}, {:.2}% exact of {total}",
        100.0 * exact as f64 / total as f64
    );
}

/// Identity multipliers for hand cases: q·k in nats = acc / 1024 · 1024 · m with `m_logit` = 1.
fn hand_params(bias: &[i32], mask: i32) -> WindowAttentionParams<'_> {
    WindowAttentionParams {
        bias,
        qk_zero_point: 0,
        v_zero_point: 0,
        output_zero_point: 0,
        logit_multiplier: Multiplier::from_real(1.0).unwrap(),
        output_multiplier: prob_output_multiplier(1.0, 1.0).unwrap(),
        mask_logit: mask,
        range: OutputRange::FULL,
    }
}

#[test]
fn window_attention_mask_decides() {
    // One 7×7 window, shift 3: rolled rows/cols [0, 4) are region 1 and [4, 7) region 2, i.e.
    // original [3, 7) and [0, 3). q = k = 0 and no bias: every logit is 0 except −100 nats across
    // regions, which underflows to a probability of exactly 0. Each token averages the v of its
    // own region only; v is constant per region, so the output reproduces it exactly.
    let (e, heads, win) = (2usize, 1usize, 7usize);
    let shape = WindowAttentionShape::new(7, 7, e, heads, win).with_shift(3);
    let bias = vec![0i32; 13 * 13];
    let qk = vec![0i8; 49 * 2 * e];
    let region_code = |y: usize, x: usize| -> i8 { 10 * (1 + (y < 3) as i8 + 2 * (x < 3) as i8) };
    let mut v = vec![0i8; 49 * e];
    for y in 0..7 {
        for x in 0..7 {
            v[(y * 7 + x) * e] = region_code(y, x);
            v[(y * 7 + x) * e + 1] = -region_code(y, x);
        }
    }
    let mut out = vec![0i8; 49 * e];
    let mut scratch = vec![0u8; window_attention_scratch_bytes(&shape)];
    window_attention_s8(&shape, &hand_params(&bias, MASK_LOGIT), &qk, &v, &mut out, &mut scratch).unwrap();
    for y in 0..7 {
        for x in 0..7 {
            assert_eq!(out[(y * 7 + x) * e], region_code(y, x), "({y}, {x})");
            assert_eq!(out[(y * 7 + x) * e + 1], -region_code(y, x), "({y}, {x})");
        }
    }
    // Without the mask (mask 0, or shift 0) every token gets the mean of the whole window.
    let mean = |sign: f64| {
        let s: f64 = (0..49).map(|t| region_code(t / 7, t % 7) as f64).sum();
        quantize_f(sign * s / 49.0, -128, 127) as i8
    };
    for (shift, mask) in [(3, 0), (0, MASK_LOGIT)] {
        let shape = WindowAttentionShape::new(7, 7, e, heads, win).with_shift(shift);
        window_attention_s8(&shape, &hand_params(&bias, mask), &qk, &v, &mut out, &mut scratch).unwrap();
        for t in 0..49 {
            assert!((out[t * e] as i32 - mean(1.0) as i32).abs() <= 1);
            assert!((out[t * e + 1] as i32 - mean(-1.0) as i32).abs() <= 1);
        }
    }
}

#[test]
fn window_attention_bias_index_is_query_minus_key() {
    // Bias +30 nats at Δ = query − key = (+1, 0): a query attends to the key one row above it in
    // its window (probability 1.0 exactly); queries in a window's first row see only zero bias.
    let (e, heads, win) = (3usize, 1usize, 7usize);
    let span = 2 * win - 1;
    let mut bias = vec![0i32; span * span];
    bias[(1 + win - 1) * span + (win - 1)] = 30 * LOGIT_ONE;
    let mut rng = Rng(99);
    let (hp, wp) = (7usize, 14usize);
    let qk = vec![0i8; hp * wp * 2 * e];
    let v = rng.codes(hp * wp * e);
    let mut out = vec![0i8; hp * wp * e];
    for shift in [0usize, 3] {
        let shape = WindowAttentionShape::new(hp, wp, e, heads, win).with_shift(shift);
        let mut scratch = vec![0u8; window_attention_scratch_bytes(&shape)];
        window_attention_s8(&shape, &hand_params(&bias, 0), &qk, &v, &mut out, &mut scratch).unwrap();
        for ry in 1..hp {
            for rx in 0..wp {
                // Rolled (ry, rx) is original ((ry + s) % hp, (rx + s) % wp); the key above is rolled
                // (ry − 1, rx), in the same window because ry % 7 ≥ 1.
                if ry % win == 0 {
                    continue;
                }
                let q = ((ry + shift) % hp) * wp + (rx + shift) % wp;
                let k = ((ry - 1 + shift) % hp) * wp + (rx + shift) % wp;
                assert_eq!(
                    &out[q * e..q * e + e],
                    &v[k * e..k * e + e],
                    "shift {shift} ({ry}, {rx})"
                );
            }
        }
    }
}

#[test]
fn window_attention_errors_leave_output_untouched() {
    let (hp, wp, e, heads, win) = (7usize, 14usize, 4usize, 2usize, 7usize);
    let good = WindowAttentionShape::new(hp, wp, e, heads, win).with_shift(3);
    let bias = vec![0i32; 13 * 13 * heads];
    let qk = vec![0i8; hp * wp * 2 * e];
    let v = vec![0i8; hp * wp * e];
    let params = hand_params(&bias, MASK_LOGIT);
    let run = |shape: &WindowAttentionShape,
               params: &WindowAttentionParams<'_>,
               qk: &[i8],
               v: &[i8],
               out_len: usize,
               scratch_len: usize| {
        let mut out = vec![55i8; out_len];
        let mut scratch = vec![0u8; scratch_len];
        let r = window_attention_s8(shape, params, qk, v, &mut out, &mut scratch);
        assert!(out.iter().all(|&o| o == 55), "output written on {r:?}");
        r
    };
    let n = hp * wp * e;
    let sb = window_attention_scratch_bytes(&good);
    let mut out = vec![0i8; n];
    let mut scratch = vec![0u8; sb];
    window_attention_s8(&good, &params, &qk, &v, &mut out, &mut scratch).unwrap();

    let bad_shapes = [
        (
            WindowAttentionShape::new(hp, wp, e, 0, win),
            KernelError::ZeroDimension(Dim::Heads),
        ),
        (
            WindowAttentionShape::new(hp, wp, e, 3, win),
            KernelError::NotDivisible {
                dim: Dim::InputChannels,
                divisor: 3,
            },
        ),
        (
            WindowAttentionShape::new(hp, 10, e, heads, win),
            KernelError::NotDivisible {
                dim: Dim::InputWidth,
                divisor: 7,
            },
        ),
        (
            WindowAttentionShape::new(8, wp, e, heads, win),
            KernelError::NotDivisible {
                dim: Dim::InputHeight,
                divisor: 7,
            },
        ),
        (
            WindowAttentionShape::new(hp, wp, e, heads, win).with_shift(7),
            KernelError::InvalidShift { shift: 7, window: 7 },
        ),
        (
            WindowAttentionShape::new(hp, wp, e, heads, 0),
            KernelError::ZeroDimension(Dim::Window),
        ),
        (
            WindowAttentionShape::new(hp, wp, e, heads, MAX_WINDOW + 1),
            KernelError::DimensionTooLarge {
                dim: Dim::Window,
                max: MAX_WINDOW,
            },
        ),
        (
            WindowAttentionShape::new(0, wp, e, heads, win),
            KernelError::ZeroDimension(Dim::InputHeight),
        ),
        (
            WindowAttentionShape::new(hp, wp, 0, heads, win),
            KernelError::ZeroDimension(Dim::InputChannels),
        ),
        (
            WindowAttentionShape::new(hp, wp, 2 * (MAX_DOT_LEN + 1), 2, win),
            KernelError::DimensionTooLarge {
                dim: Dim::HeadDim,
                max: MAX_DOT_LEN,
            },
        ),
        (
            WindowAttentionShape::new(usize::MAX / 7 * 7, 7, 2, 1, 7),
            KernelError::LengthOverflow(Buffer::Input),
        ),
    ];
    for (shape, err) in bad_shapes {
        assert_eq!(run(&shape, &params, &qk, &v, n, sb), Err(err), "{shape:?}");
    }
    let len_err = |buffer, expected, actual| KernelError::BufferLength {
        buffer,
        expected,
        actual,
    };
    assert_eq!(
        run(&good, &params, &qk[1..], &v, n, sb),
        Err(len_err(Buffer::Input, qk.len(), qk.len() - 1))
    );
    assert_eq!(
        run(&good, &params, &qk, &v[1..], n, sb),
        Err(len_err(Buffer::InputB, n, n - 1))
    );
    assert_eq!(
        run(&good, &params, &qk, &v, n + 1, sb),
        Err(len_err(Buffer::Output, n, n + 1))
    );
    assert_eq!(
        run(&good, &params, &qk, &v, n, sb - 1),
        Err(KernelError::ScratchTooSmall {
            required: sb,
            actual: sb - 1
        })
    );
    let short_bias = &bias[1..];
    let p = WindowAttentionParams {
        bias: short_bias,
        ..params
    };
    assert_eq!(
        run(&good, &p, &qk, &v, n, sb),
        Err(len_err(Buffer::Bias, bias.len(), bias.len() - 1))
    );
    let bad_mult = Multiplier { mantissa: 5, shift: 0 };
    let cases = [
        (
            WindowAttentionParams {
                qk_zero_point: 128,
                ..params
            },
            KernelError::ZeroPointOutOfRange {
                operand: Operand::Input,
                value: 128,
            },
        ),
        (
            WindowAttentionParams {
                v_zero_point: -129,
                ..params
            },
            KernelError::ZeroPointOutOfRange {
                operand: Operand::InputB,
                value: -129,
            },
        ),
        (
            WindowAttentionParams {
                output_zero_point: 300,
                ..params
            },
            KernelError::ZeroPointOutOfRange {
                operand: Operand::Output,
                value: 300,
            },
        ),
        (
            WindowAttentionParams {
                logit_multiplier: bad_mult,
                ..params
            },
            KernelError::InvalidMultiplier {
                operand: Operand::Input,
                index: 0,
            },
        ),
        (
            WindowAttentionParams {
                output_multiplier: bad_mult,
                ..params
            },
            KernelError::InvalidMultiplier {
                operand: Operand::Output,
                index: 0,
            },
        ),
        (
            WindowAttentionParams {
                range: OutputRange { lo: 5, hi: 4 },
                ..params
            },
            KernelError::InvalidOutputRange { lo: 5, hi: 4 },
        ),
    ];
    for (p, err) in cases {
        assert_eq!(run(&good, &p, &qk, &v, n, sb), Err(err));
    }
}

#[test]
fn window_attention_extreme_codes() {
    // Extreme codes, zero points at the ends, the largest multiplier and an i32::MAX bias with an
    // i32::MIN mask: the logits saturate to the i32 range (|acc| = hd · 255² times 2^29 is far
    // beyond it) and nothing overflows or panics.
    let (hp, wp, e, heads, win) = (7usize, 7usize, 64usize, 1usize, 7usize);
    let shape = WindowAttentionShape::new(hp, wp, e, heads, win).with_shift(3);
    let bias = vec![i32::MAX; 13 * 13];
    let mut rng = Rng(5);
    let qk: Vec<i8> = (0..hp * wp * 2 * e)
        .map(|_| if rng.int(0, 1) == 0 { -128 } else { 127 })
        .collect();
    let v: Vec<i8> = (0..hp * wp * e)
        .map(|_| if rng.int(0, 1) == 0 { -128 } else { 127 })
        .collect();
    let params = WindowAttentionParams {
        bias: &bias,
        qk_zero_point: 127,
        v_zero_point: -128,
        output_zero_point: 127,
        logit_multiplier: Multiplier::from_real(2f64.powi(29)).unwrap(),
        output_multiplier: prob_output_multiplier(1.0, 1.0).unwrap(),
        mask_logit: i32::MIN,
        range: OutputRange::FULL,
    };
    let mut out = vec![0i8; hp * wp * e];
    let mut scratch = vec![0u8; window_attention_scratch_bytes(&shape)];
    window_attention_s8(&shape, &params, &qk, &v, &mut out, &mut scratch).unwrap();
}

// ---------------------------------------------------------------------------------------------
// CTA attention

struct Cta {
    shape: AttentionShape,
    s_q: f64,
    z_q: i32,
    s_k: f64,
    z_k: i32,
    scale: f64,
    q: Vec<i8>,
    k: Vec<i8>,
}

impl Cta {
    fn new(h: usize, w: usize, d: usize, seed: u64) -> Self {
        let mut rng = Rng(seed);
        Self {
            shape: AttentionShape::new(h, w, d),
            s_q: 0.03,
            z_q: 4,
            s_k: 0.025,
            z_k: -7,
            scale: (d as f64).powf(-0.5),
            q: rng.codes(h * w * d),
            k: rng.codes(h * w * d),
        }
    }
    fn params(&self) -> AttentionMatrixParams {
        AttentionMatrixParams {
            q_zero_point: self.z_q,
            k_zero_point: self.z_k,
            logit_multiplier: logit_multiplier(self.scale, self.s_q, self.s_k).unwrap(),
        }
    }
    fn matrix(&self) -> Vec<u16> {
        let n = self.shape.height * self.shape.width;
        let mut a = vec![0u16; n * n];
        let mut scratch = vec![0u8; attention_matrix_scratch_bytes(&self.shape)];
        attention_matrix_s8(&self.shape, &self.params(), &self.q, &self.k, &mut a, &mut scratch).unwrap();
        a
    }
    fn dot(&self, i: usize, j: usize) -> i32 {
        let d = self.shape.channels;
        (0..d)
            .map(|c| (self.q[i * d + c] as i32 - self.z_q) * (self.k[j * d + c] as i32 - self.z_k))
            .sum()
    }
    /// Float logits `(scale · Q) Kᵀ` of row `i` in nats (dequantized inputs).
    fn real_logits(&self, i: usize) -> Vec<f64> {
        let n = self.shape.height * self.shape.width;
        (0..n)
            .map(|j| self.scale * self.s_q * self.s_k * self.dot(i, j) as f64)
            .collect()
    }
}

#[test]
fn attention_matrix_against_float() {
    for (h, w, d, seed) in [(4usize, 5usize, 32usize, 1u64), (12, 36, 32, 2), (12, 36, 8, 3)] {
        let cta = Cta::new(h, w, d, seed);
        let n = h * w;
        let a = cta.matrix();
        let m = cta.params().logit_multiplier;
        let (mut own_err, mut float_err, mut max_sum_dev) = (0.0f64, 0.0f64, 0i64);
        let mut max_sum = 0i64;
        let mut spread = 0.0f64;
        for i in 0..n {
            let row = &a[i * n..(i + 1) * n];
            // (a) The kernel's own logits, recomputed independently: the softmax bound holds.
            let logits: Vec<i32> = (0..n).map(|j| scale_rounded(cta.dot(i, j), m) as i32).collect();
            let (p, e) = checked_softmax(&logits);
            assert_eq!(p, row, "row {i} differs from softmax_row of its logits");
            own_err = own_err.max(e);
            // (b) End to end: the float softmax of the real logits.
            let real = cta.real_logits(i);
            spread = spread
                .max(real.iter().cloned().fold(f64::MIN, f64::max) - real.iter().cloned().fold(f64::MAX, f64::min));
            for (&pi, fi) in row.iter().zip(softmax_f64(&real)) {
                float_err = float_err.max((pi as f64 - 65535.0 * fi).abs());
            }
            let sum: i64 = row.iter().map(|&v| v as i64).sum();
            max_sum = max_sum.max(sum);
            max_sum_dev = max_sum_dev.max((sum - 65535).abs());
        }
        println!(
            "attention matrix N = {n} d = {d} (logit spread {spread:.1} nats): vs own logits {own_err:.4} codes, \
             vs float {float_err:.3} codes ({:.2e}), max |Σ − 65535| = {max_sum_dev}",
            float_err / 65535.0
        );
        // Logit rounding ≤ 2^−11 nat moves a probability by at most 2 · 2^−11 · π(1 − π) ≤ 2^−12.
        assert!(float_err <= prob_bound(n) + 65535.0 / 4096.0, "{float_err}");
        assert!(max_sum <= 65535 + (n / 2) as i64);
    }
}

#[test]
fn attention_apply_against_float() {
    for (h, w, d, c, seed) in [(4usize, 5usize, 32usize, 16usize, 11u64), (12, 36, 32, 32, 12)] {
        let cta = Cta::new(h, w, d, seed);
        let n = h * w;
        let a = cta.matrix();
        let mut rng = Rng(seed + 100);
        let (s_v, z_v, s_out, z_out) = (0.05, -3, 0.04, 1);
        let v = rng.codes(n * c);
        let shape = AttentionShape::new(h, w, c);
        let params = AttentionApplyParams {
            v_zero_point: z_v,
            output_zero_point: z_out,
            output_multiplier: prob_output_multiplier(s_v, s_out).unwrap(),
            range: OutputRange::FULL,
        };
        let mut out = vec![0i8; n * c];
        let mut scratch = vec![0u8; attention_apply_scratch_bytes(&shape)];
        attention_apply_s8(&shape, &params, &a, &v, &mut out, &mut scratch).unwrap();
        let (mut same_a, mut e2e, mut exact, mut clamped) = (0i32, 0i32, 0usize, 0usize);
        for i in 0..n {
            let pf = softmax_f64(&cta.real_logits(i));
            for ch in 0..c {
                let vf = |m: usize| s_v * (v[m * c + ch] as i32 - z_v) as f64;
                let given: f64 = (0..n).map(|m| a[i * n + m] as f64 / 65535.0 * vf(m)).sum();
                let float: f64 = (0..n).map(|m| pf[m] * vf(m)).sum();
                let o = out[i * c + ch] as i32;
                let g = quantize_f(given / s_out + z_out as f64, -128, 127);
                let f = quantize_f(float / s_out + z_out as f64, -128, 127);
                same_a = same_a.max((o - g).abs());
                e2e = e2e.max((o - f).abs());
                exact += (o == f) as usize;
                clamped += (f == -128 || f == 127) as usize;
            }
        }
        println!(
            "attention apply N = {n} C = {c}: vs float with the same A {same_a} codes, end to end {e2e} codes, \
             {:.2}% exact ({clamped} clamped)",
            100.0 * exact as f64 / (n * c) as f64
        );
        assert!(same_a <= 1 && e2e <= 1, "{same_a} {e2e}");
    }
}

#[test]
fn attention_apply_accumulator_bound() {
    let (h, w, c) = (12usize, 36usize, 4usize);
    let n = h * w;
    let shape = AttentionShape::new(h, w, c);
    // V at the extremes: |V − z| = 255 on every element.
    for (code, z_v) in [(-128i8, 127i32), (127, -128)] {
        let v = vec![code; n * c];
        let centered = code as i32 - z_v;
        // s_out = 2 s_v: out = ±255 / 2 = ±127.5 → −127 or 128 (clamped to 127), ties toward +inf.
        let params = AttentionApplyParams {
            v_zero_point: z_v,
            output_zero_point: 0,
            output_multiplier: prob_output_multiplier(1.0, 2.0).unwrap(),
            range: OutputRange::FULL,
        };
        // A concentrated on one key per row.
        let mut a = vec![0u16; n * n];
        for i in 0..n {
            a[i * n + (i * 7) % n] = PROB_ONE;
        }
        let mut out = vec![0i8; n * c];
        attention_apply_s8(&shape, &params, &a, &v, &mut out, &mut []).unwrap();
        let expect = if centered < 0 { -127 } else { 127 };
        assert!(out.iter().all(|&o| o as i32 == expect), "{code} {z_v}");
        // Rows of all-equal logits: the largest softmax row sum, 432 · round(65535/432).
        let logits = vec![0i32; n];
        let mut row = vec![0u16; n];
        softmax_row(&logits, &mut row).unwrap();
        let row_sum: i64 = row.iter().map(|&p| p as i64).sum();
        assert!(row_sum <= 65535 + (n / 2) as i64);
        let a: Vec<u16> = (0..n).flat_map(|_| row.iter().copied()).collect();
        attention_apply_s8(&shape, &params, &a, &v, &mut out, &mut []).unwrap();
        let real = row_sum as f64 / 65535.0 * centered as f64 / 2.0;
        assert!(out.iter().all(|&o| (o as i32 - quantize_f(real, -128, 127)).abs() <= 1));
        // A flat 4800-key softmax row (the paper-size CTA): its sum is within 65535 + 2400 and
        // times 255 below 2^25.
        let mut big = vec![0u16; 4800];
        softmax_row(&[7; 4800], &mut big).unwrap();
        let big_sum: i64 = big.iter().map(|&p| p as i64).sum();
        assert!(big_sum <= 65535 + 2400 && big_sum * 255 < 1 << 25, "{big_sum}");
    }
    // A row whose sum could overflow the accumulator is refused before anything is written.
    let v = vec![-128i8; n * c];
    let params = AttentionApplyParams {
        v_zero_point: 127,
        output_zero_point: 0,
        output_multiplier: prob_output_multiplier(1.0, 1.0).unwrap(),
        range: OutputRange::FULL,
    };
    let mut a = vec![1u16; n * n];
    // Row 5: 65535 · 129 · 255 > 2^31 − 1 (on 129 keys).
    a[5 * n..5 * n + 129].iter_mut().for_each(|p| *p = PROB_ONE);
    let mut out = vec![9i8; n * c];
    assert_eq!(
        attention_apply_s8(&shape, &params, &a, &v, &mut out, &mut []),
        Err(KernelError::RowSumOverflow { row: 5 })
    );
    assert!(out.iter().all(|&o| o == 9));
    // 128 such keys (plus the ones elsewhere in the row) still fit: 65535 · 128 · 255 + 304 · 255 < 2^31.
    a[5 * n + 128] = 1;
    attention_apply_s8(&shape, &params, &a, &v, &mut out, &mut []).unwrap();
    assert_eq!(out[5 * c], -128);
}

#[test]
fn attention_errors_leave_output_untouched() {
    let cta = Cta::new(3, 4, 8, 21);
    let n = 12;
    let shape = cta.shape;
    let sb = attention_matrix_scratch_bytes(&shape);
    assert_eq!(sb, 48);
    let mut a = vec![3u16; n * n];
    let mut scratch = vec![0u8; sb];
    let p = cta.params();
    let bad_mult = Multiplier { mantissa: 5, shift: 0 };
    let len_err = |buffer, expected, actual| KernelError::BufferLength {
        buffer,
        expected,
        actual,
    };
    let m = |shape: &AttentionShape, p: &AttentionMatrixParams, q: &[i8], k: &[i8], a: &mut [u16], s: &mut [u8]| {
        let r = attention_matrix_s8(shape, p, q, k, a, s);
        assert!(a.iter().all(|&v| v == 3), "matrix written on {r:?}");
        r
    };
    let (q, k) = (&cta.q[..], &cta.k[..]);
    assert_eq!(
        m(&AttentionShape::new(0, 4, 8), &p, q, k, &mut a, &mut scratch),
        Err(KernelError::ZeroDimension(Dim::InputHeight))
    );
    assert_eq!(
        m(&AttentionShape::new(3, 4, 0), &p, q, k, &mut a, &mut scratch),
        Err(KernelError::ZeroDimension(Dim::InputChannels))
    );
    assert_eq!(
        m(
            &AttentionShape::new(1, 1, MAX_DOT_LEN + 1),
            &p,
            q,
            k,
            &mut a,
            &mut scratch
        ),
        Err(KernelError::DimensionTooLarge {
            dim: Dim::InputChannels,
            max: MAX_DOT_LEN
        })
    );
    assert_eq!(
        m(&shape, &p, &q[1..], k, &mut a, &mut scratch),
        Err(len_err(Buffer::Input, 96, 95))
    );
    assert_eq!(
        m(&shape, &p, q, &k[1..], &mut a, &mut scratch),
        Err(len_err(Buffer::InputB, 96, 95))
    );
    assert_eq!(
        m(&shape, &p, q, k, &mut a[1..], &mut scratch),
        Err(len_err(Buffer::Output, 144, 143))
    );
    assert_eq!(
        m(&shape, &p, q, k, &mut a, &mut scratch[1..]),
        Err(KernelError::ScratchTooSmall {
            required: 48,
            actual: 47
        })
    );
    let bad = AttentionMatrixParams { k_zero_point: 128, ..p };
    assert_eq!(
        m(&shape, &bad, q, k, &mut a, &mut scratch),
        Err(KernelError::ZeroPointOutOfRange {
            operand: Operand::InputB,
            value: 128
        })
    );
    let bad = AttentionMatrixParams {
        logit_multiplier: bad_mult,
        ..p
    };
    assert_eq!(
        m(&shape, &bad, q, k, &mut a, &mut scratch),
        Err(KernelError::InvalidMultiplier {
            operand: Operand::Input,
            index: 0
        })
    );
    assert_eq!(
        m(&AttentionShape::new(usize::MAX, 2, 1), &p, q, k, &mut a, &mut scratch),
        Err(KernelError::LengthOverflow(Buffer::Input))
    );

    let c = 5;
    let vshape = AttentionShape::new(3, 4, c);
    let v = vec![0i8; n * c];
    let ap = AttentionApplyParams {
        v_zero_point: 0,
        output_zero_point: 0,
        output_multiplier: prob_output_multiplier(1.0, 1.0).unwrap(),
        range: OutputRange::FULL,
    };
    let a = vec![0u16; n * n];
    let mut out = vec![4i8; n * c];
    let ap_run = |shape: &AttentionShape, p: &AttentionApplyParams, a: &[u16], v: &[i8], out: &mut [i8]| {
        let r = attention_apply_s8(shape, p, a, v, out, &mut []);
        assert!(out.iter().all(|&o| o == 4), "output written on {r:?}");
        r
    };
    assert_eq!(
        ap_run(&vshape, &ap, &a[1..], &v, &mut out),
        Err(len_err(Buffer::Input, 144, 143))
    );
    assert_eq!(
        ap_run(&vshape, &ap, &a, &v[1..], &mut out),
        Err(len_err(Buffer::InputB, 60, 59))
    );
    assert_eq!(
        ap_run(&vshape, &ap, &a, &v, &mut out[1..]),
        Err(len_err(Buffer::Output, 60, 59))
    );
    let bad = AttentionApplyParams {
        output_zero_point: -200,
        ..ap
    };
    assert_eq!(
        ap_run(&vshape, &bad, &a, &v, &mut out),
        Err(KernelError::ZeroPointOutOfRange {
            operand: Operand::Output,
            value: -200
        })
    );
    let bad = AttentionApplyParams {
        output_multiplier: bad_mult,
        ..ap
    };
    assert_eq!(
        ap_run(&vshape, &bad, &a, &v, &mut out),
        Err(KernelError::InvalidMultiplier {
            operand: Operand::Output,
            index: 0
        })
    );
    let bad = AttentionApplyParams {
        range: OutputRange { lo: -129, hi: 0 },
        ..ap
    };
    assert_eq!(
        ap_run(&vshape, &bad, &a, &v, &mut out),
        Err(KernelError::InvalidOutputRange { lo: -129, hi: 0 })
    );
    assert_eq!(
        ap_run(&AttentionShape::new(3, 0, c), &ap, &a, &v, &mut out),
        Err(KernelError::ZeroDimension(Dim::InputWidth))
    );
}

// ---------------------------------------------------------------------------------------------
// Convex upsampling

/// f64 reimplementation of the float executor's `convex_upsample` (mask `[h][w][9f²]` real values,
/// taps in real units).
fn convex_f64(inv: &[f64], mask: &[f64], h: usize, w: usize, f: usize) -> Vec<f64> {
    let mc = 9 * f * f;
    let mut out = vec![0.0; h * f * w * f];
    let tap = |y: isize, x: isize| -> f64 {
        if y < 0 || x < 0 || y >= h as isize || x >= w as isize {
            0.0
        } else {
            inv[y as usize * w + x as usize]
        }
    };
    for y in 0..h {
        for x in 0..w {
            let nb: Vec<f64> = (0..9)
                .map(|k| tap(y as isize + k / 3 - 1, x as isize + k % 3 - 1))
                .collect();
            for a in 0..f {
                for b in 0..f {
                    let logits: Vec<f64> = (0..9).map(|k| mask[(y * w + x) * mc + k * f * f + a * f + b]).collect();
                    let wk = softmax_f64(&logits);
                    out[(y * f + a) * w * f + x * f + b] = wk.iter().zip(&nb).map(|(p, d)| p * d).sum();
                }
            }
        }
    }
    out
}

fn run_convex(shape: &ConvexUpsampleShape, table: &[u32; CONVEX_EXP_LEN], mask: &[i8], inv: &[i16]) -> Vec<i16> {
    let mut out = vec![0i16; shape.output_len().unwrap()];
    let mut scratch = vec![0u8; convex_upsample_scratch_bytes(shape)];
    convex_upsample_s16(
        shape,
        &ConvexUpsampleParams { exp_table: table },
        mask,
        inv,
        &mut out,
        &mut scratch,
    )
    .unwrap();
    out
}

#[test]
fn convex_upsample_against_float() {
    let mut rng = Rng(0xc0ffee);
    for (h, w, f, s_m, full_range) in [
        (5usize, 7usize, 8usize, 0.05f64, false),
        (4, 6, 8, 0.01, true),
        (3, 3, 2, 0.3, true),
        (6, 5, 4, 0.002, false),
    ] {
        let z_m = rng.int(-30, 30) as i32;
        let shape = ConvexUpsampleShape::new(h, w, f);
        assert_eq!(shape.mask_channels().unwrap(), 9 * f * f);
        let mask = rng.codes(h * w * 9 * f * f);
        let inv: Vec<i16> = (0..h * w)
            .map(|_| {
                if full_range {
                    rng.int(-32768, 32767) as i16
                } else {
                    rng.int(0, 20000) as i16
                }
            })
            .collect();
        let table = build_convex_exp_table(s_m).unwrap();
        let out = run_convex(&shape, &table, &mask, &inv);
        let mask_f: Vec<f64> = mask.iter().map(|&c| s_m * (c as i32 - z_m) as f64).collect();
        let inv_f: Vec<f64> = inv.iter().map(|&q| q as f64).collect(); // in steps of s_inv
        let reference = convex_f64(&inv_f, &mask_f, h, w, f);
        let (mut max_diff, mut exact) = (0i32, 0usize);
        for (&o, &r) in out.iter().zip(&reference) {
            let diff = (o as i32 - quantize_f(r, -32768, 32767)).abs();
            max_diff = max_diff.max(diff);
            exact += (diff == 0) as usize;
        }
        println!(
            "convex upsample {h}x{w} ×{f}, s_m {s_m}: max diff {max_diff} int16 steps, {:.3}% exact",
            100.0 * exact as f64 / out.len() as f64
        );
        assert!(max_diff <= 1);
    }
}

#[test]
fn convex_upsample_hand_cases() {
    let (h, w, f) = (3usize, 4usize, 2usize);
    let shape = ConvexUpsampleShape::new(h, w, f);
    let mc = 9 * f * f;
    let inv: Vec<i16> = (0..h * w).map(|i| (i as i16 + 1) * 1000 - 16384).collect();
    let at = |y: isize, x: isize| -> i16 {
        if y < 0 || x < 0 || y >= h as isize || x >= w as isize {
            0
        } else {
            inv[y as usize * w + x as usize]
        }
    };
    // One tap dominant (127 against −128, 51 nats at s_m = 0.2: the others' weights are exactly 0):
    // the output is that tap, 0 where it falls outside the map (zero padding at the borders).
    let table = build_convex_exp_table(0.2).unwrap();
    assert_eq!(table[255], 0);
    for k in 0..9 {
        let mut mask = vec![-128i8; h * w * mc];
        for p in 0..h * w {
            for s in 0..f * f {
                mask[p * mc + k * f * f + s] = 127;
            }
        }
        let out = run_convex(&shape, &table, &mask, &inv);
        for y in 0..h {
            for x in 0..w {
                let expect = at(y as isize + k as isize / 3 - 1, x as isize + k as isize % 3 - 1);
                for a in 0..f {
                    for b in 0..f {
                        assert_eq!(out[(f * y + a) * f * w + f * x + b], expect, "k {k} ({y}, {x})");
                    }
                }
            }
        }
    }
    // Equal codes: the plain 3×3 mean with zero padding, rounded half up: ⌊(2Σ + 9) / 18⌋.
    let mask = vec![17i8; h * w * mc];
    let out = run_convex(&shape, &build_convex_exp_table(0.05).unwrap(), &mask, &inv);
    for y in 0..h as isize {
        for x in 0..w as isize {
            let s: i64 = (0..9).map(|k| at(y + k / 3 - 1, x + k % 3 - 1) as i64).sum();
            let expect = (2 * s + 9).div_euclid(18) as i16;
            for a in 0..f {
                for b in 0..f {
                    assert_eq!(out[(f * y as usize + a) * f * w + f * x as usize + b], expect);
                }
            }
        }
    }
    // Two taps with equal weight and an odd sum: the tie rounds toward +inf (−3 and +4 → 0.5 → 1;
    // −4 and +3 → −0.5 → 0).
    let one = ConvexUpsampleShape::new(1, 2, 1);
    let table = build_convex_exp_table(1.0).unwrap();
    // Pixel 0 (left): taps 4 (itself) and 5 (right neighbour) dominant; pixel 1: taps 3 and 4.
    let mut mask = vec![-128i8; 2 * 9];
    mask[4] = 127;
    mask[5] = 127;
    mask[9 + 3] = 127;
    mask[9 + 4] = 127;
    assert_eq!(run_convex(&one, &table, &mask, &[-3, 4]), vec![1, 1]);
    assert_eq!(run_convex(&one, &table, &mask, &[-4, 3]), vec![0, 0]);
    // Extreme values: every tap at the int16 ends, random masks: results stay in range and match
    // the float within 1 step.
    let mut rng = Rng(31);
    let shape = ConvexUpsampleShape::new(4, 4, 8);
    let inv: Vec<i16> = (0..16)
        .map(|_| if rng.int(0, 1) == 0 { i16::MIN } else { i16::MAX })
        .collect();
    let mask = rng.codes(16 * 576);
    let table = build_convex_exp_table(0.03).unwrap();
    let out = run_convex(&shape, &table, &mask, &inv);
    let mask_f: Vec<f64> = mask.iter().map(|&c| 0.03 * c as f64).collect();
    let inv_f: Vec<f64> = inv.iter().map(|&q| q as f64).collect();
    for (&o, r) in out.iter().zip(convex_f64(&inv_f, &mask_f, 4, 4, 8)) {
        assert!((o as i32 - quantize_f(r, -32768, 32767)).abs() <= 1);
    }
}

#[test]
fn convex_upsample_errors_leave_output_untouched() {
    let shape = ConvexUpsampleShape::new(2, 3, 8);
    let mask = vec![0i8; 6 * 576];
    let inv = vec![0i16; 6];
    let table = build_convex_exp_table(0.1).unwrap();
    let run = |shape: &ConvexUpsampleShape, table: &[u32; CONVEX_EXP_LEN], mask: &[i8], inv: &[i16], len: usize| {
        let mut out = vec![-7i16; len];
        let r = convex_upsample_s16(
            shape,
            &ConvexUpsampleParams { exp_table: table },
            mask,
            inv,
            &mut out,
            &mut [],
        );
        assert!(out.iter().all(|&o| o == -7), "output written on {r:?}");
        r
    };
    let len_err = |buffer, expected, actual| KernelError::BufferLength {
        buffer,
        expected,
        actual,
    };
    assert_eq!(
        run(&ConvexUpsampleShape::new(2, 3, 0), &table, &mask, &inv, 384),
        Err(KernelError::ZeroDimension(Dim::Factor))
    );
    assert_eq!(
        run(&ConvexUpsampleShape::new(0, 3, 8), &table, &mask, &inv, 384),
        Err(KernelError::ZeroDimension(Dim::InputHeight))
    );
    assert_eq!(
        run(&shape, &table, &mask[1..], &inv, 384),
        Err(len_err(Buffer::Input, 3456, 3455))
    );
    assert_eq!(
        run(&shape, &table, &mask, &inv[1..], 384),
        Err(len_err(Buffer::InputB, 6, 5))
    );
    assert_eq!(
        run(&shape, &table, &mask, &inv, 383),
        Err(len_err(Buffer::Output, 384, 383))
    );
    let mut zero = table;
    zero[0] = 0;
    assert_eq!(run(&shape, &zero, &mask, &inv, 384), Err(KernelError::InvalidExpTable));
    assert_eq!(
        run(
            &ConvexUpsampleShape::new(1, 1, usize::MAX / 2),
            &table,
            &mask,
            &inv,
            384
        ),
        Err(KernelError::LengthOverflow(Buffer::Input))
    );
    // A table with only E[0] set still works (one-hot on the maximum code).
    let mut onehot = [0u32; CONVEX_EXP_LEN];
    onehot[0] = 1;
    let mut out = vec![0i16; 384];
    convex_upsample_s16(
        &shape,
        &ConvexUpsampleParams { exp_table: &onehot },
        &mask,
        &inv,
        &mut out,
        &mut [],
    )
    .unwrap();
}
