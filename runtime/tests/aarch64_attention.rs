//! Arm64 attention kernels (NEON, and the attention matrix on the dot product) against the scalar
//! reference, byte for byte (`assert_eq!`): random shapes (token and channel counts that are not
//! multiples of the vector width, single tokens), extreme codes, zero points and multipliers, row
//! ranges split arbitrarily, misaligned scratch filled with garbage, and bad input giving the
//! reference's error with nothing written. The dot-product comparisons print a message and are
//! skipped when the CPU has no dot product (`Dotprod::detect()` is `None`).
//!
//! Run (under qemu, `.ci/arm64-env`): `cargo test --release --target aarch64-unknown-linux-gnu
//! -p ctadepth-runtime --features std --test aarch64_attention`.
#![cfg(target_arch = "aarch64")]

mod support;

use core::ops::Range;

use ctadepth_runtime::kernels::aarch64::attention::{
    attention_apply_s8_rows_neon, attention_matrix_s8_rows_dotprod, attention_matrix_s8_rows_neon,
    window_attention_s8_rows_neon,
};
use ctadepth_runtime::kernels::aarch64::{Dotprod, Neon};
use ctadepth_runtime::kernels::reference::attention::{
    attention_apply_s8_rows, attention_matrix_s8, attention_matrix_s8_rows, attention_matrix_scratch_bytes,
    window_attention_s8_rows, window_attention_scratch_bytes, AttentionApplyParams, AttentionMatrixParams,
    AttentionShape, WindowAttentionParams, WindowAttentionShape,
};
use ctadepth_runtime::kernels::scratch::{
    attention_apply_packed_bytes, attention_matrix_packed_bytes, window_attention_packed_bytes,
};
use ctadepth_runtime::kernels::{KernelError, OutputRange};
use ctadepth_runtime::quant::Multiplier;
use proptest::prelude::*;
use support::attention_cases::Rng;
use support::attention_cases::*;

// ---------------------------------------------------------------------------------------------
// Helpers

/// The NEON token (every Arm64 core has NEON).
fn neon() -> Neon {
    Neon::detect().expect("an Arm64 CPU without NEON")
}

/// The dot-product token, or `None` after printing that its comparisons are skipped.
fn dotprod(test: &str) -> Option<Dotprod> {
    let t = Dotprod::detect();
    if t.is_none() {
        println!("{test}: dot-product comparisons skipped, this CPU has no dot product (NEON still checked)");
    }
    t
}

// ---------------------------------------------------------------------------------------------
// Attention application

/// The reference's full output (or error), and the NEON kernel's concatenated parts (on
/// misaligned scratch full of garbage), which must equal it.
fn check_apply(case: &ApplyCase) {
    let (shape, p) = (&case.shape, &case.params);
    let n = shape.height * shape.width;
    let c = shape.channels;
    let (want, full) = apply_reference(case);
    for part in parts(n, &case.cuts) {
        let mut out = vec![0x55i8; part.len() * c];
        let mut s = scratch(attention_apply_packed_bytes(shape), case.offset);
        let got = attention_apply_s8_rows_neon(
            neon(),
            shape,
            p,
            &case.a,
            &case.v,
            part.clone(),
            &mut out,
            &mut s[case.offset..],
        );
        check_part(&want, &got, &full, &out, &part, c, "neon");
        if got.is_err() {
            assert!(
                out.iter().all(|&x| x == 0x55),
                "neon wrote before failing, part {part:?}"
            );
        }
    }
}

#[test]
fn apply_neon_matches_reference() {
    proptest!(ProptestConfig::with_cases(256), |(case in apply_case(10, 70))| {
        check_apply(&case);
    });
}

/// Longer rows: N up to 30 · 30 = 900 (more than a few tiles of keys).
#[test]
fn apply_neon_matches_reference_long_rows() {
    proptest!(ProptestConfig::with_cases(32), |(case in apply_case(30, 24))| {
        check_apply(&case);
    });
}

/// A row-sum overflow in a part: the NEON kernel reports the same row as the reference and writes
/// nothing; a part without that row succeeds with the reference's bytes.
#[test]
fn apply_row_sum_overflow_in_part() {
    let shape = AttentionShape::new(4, 300, 3); // N = 1200
    let n = 1200;
    let mut a = vec![10u16; n * n];
    a[700 * n..701 * n].fill(65535); // 1200 · 65535 · 255 > i32::MAX
    let v = vec![1i8; n * 3];
    let p = AttentionApplyParams {
        v_zero_point: 127,
        output_zero_point: 0,
        output_multiplier: Multiplier::from_real(1.0 / 65535.0).unwrap(),
        range: OutputRange::FULL,
    };
    let err = Err(KernelError::RowSumOverflow { row: 700 });
    let mut part = vec![7i8; 100 * 3];
    assert_eq!(
        attention_apply_s8_rows(&shape, &p, &a, &v, 0..100, &mut part, &mut []),
        Ok(())
    );
    let mut s = scratch(attention_apply_packed_bytes(&shape), 0);
    let mut part2 = vec![7i8; 100 * 3];
    assert_eq!(
        attention_apply_s8_rows_neon(neon(), &shape, &p, &a, &v, 650..750, &mut part2, &mut s),
        err
    );
    assert!(part2.iter().all(|&x| x == 7));
    assert_eq!(
        attention_apply_s8_rows_neon(neon(), &shape, &p, &a, &v, 0..100, &mut part2, &mut s),
        Ok(())
    );
    assert_eq!(part, part2);
}

// ---------------------------------------------------------------------------------------------
// Attention matrix

/// The reference's full matrix, and the NEON (and, with the dot product, the dot-product) kernel's
/// concatenated parts, which must equal it.
fn check_matrix(case: &MatrixCase, dot: Option<Dotprod>) {
    let shape = &case.shape;
    let p = &case.params;
    let n = shape.height * shape.width;
    let (full, _) = matrix_reference(case);
    for part in parts(n, &case.cuts) {
        let want = &full[part.start * n..part.end * n];
        let mut s = scratch(attention_matrix_packed_bytes(shape), case.offset);
        let mut out = vec![0x5555u16; part.len() * n];
        attention_matrix_s8_rows_neon(
            neon(),
            shape,
            p,
            &case.q,
            &case.k,
            part.clone(),
            &mut out,
            &mut s[case.offset..],
        )
        .unwrap();
        assert_eq!(out, want, "neon, part {part:?}");
        if let Some(dot) = dot {
            let mut s = scratch(attention_matrix_packed_bytes(shape), case.offset);
            let mut out = vec![0x5555u16; part.len() * n];
            attention_matrix_s8_rows_dotprod(
                dot,
                shape,
                p,
                &case.q,
                &case.k,
                part.clone(),
                &mut out,
                &mut s[case.offset..],
            )
            .unwrap();
            assert_eq!(out, want, "dotprod, part {part:?}");
        }
    }
}

#[test]
fn matrix_neon_and_dotprod_match_reference() {
    let dot = dotprod("matrix_neon_and_dotprod_match_reference");
    proptest!(ProptestConfig::with_cases(256), |(case in matrix_case(10, 70))| {
        check_matrix(&case, dot);
    });
}

/// Longer rows: N up to 900 (many 8-key chunks in the softmax, long exp tails).
#[test]
fn matrix_neon_and_dotprod_match_reference_long_rows() {
    let dot = dotprod("matrix_neon_and_dotprod_match_reference_long_rows");
    proptest!(ProptestConfig::with_cases(32), |(case in matrix_case(30, 20))| {
        check_matrix(&case, dot);
    });
}

/// Logits at the ends of the i32 range and beyond the exp range: the largest multiplier on the
/// extreme codes saturates the logits, so the softmax sees i32::MIN next to i32::MAX.
#[test]
fn matrix_saturated_logits() {
    let dot = dotprod("matrix_saturated_logits");
    let mut rng = Rng::new(77);
    for (h, w, d) in [(1, 1, 1), (1, 3, 5), (3, 7, 33), (5, 5, 64)] {
        let shape = AttentionShape::new(h, w, d);
        let n = h * w;
        let q = codes(&mut rng, n * d, Codes::Ends);
        let k = codes(&mut rng, n * d, Codes::Ends);
        for (zq, zk, m) in [
            (
                0,
                0,
                Multiplier {
                    mantissa: i32::MAX,
                    shift: 30,
                },
            ),
            (
                -128,
                127,
                Multiplier {
                    mantissa: i32::MAX,
                    shift: 30,
                },
            ),
            (
                127,
                -128,
                Multiplier {
                    mantissa: 1 << 30,
                    shift: 10,
                },
            ),
            (5, -3, Multiplier { mantissa: 0, shift: 0 }),
        ] {
            let p = AttentionMatrixParams {
                q_zero_point: zq,
                k_zero_point: zk,
                logit_multiplier: m,
            };
            let mut want = vec![0u16; n * n];
            let mut s = scratch(attention_matrix_scratch_bytes(&shape), 0);
            attention_matrix_s8(&shape, &p, &q, &k, &mut want, &mut s).unwrap();
            let mut s = scratch(attention_matrix_packed_bytes(&shape), 0);
            let mut out = vec![0u16; n * n];
            attention_matrix_s8_rows_neon(neon(), &shape, &p, &q, &k, 0..n, &mut out, &mut s).unwrap();
            assert_eq!(out, want, "neon {h}x{w}x{d} {p:?}");
            if let Some(dot) = dot {
                let mut out = vec![0u16; n * n];
                attention_matrix_s8_rows_dotprod(dot, &shape, &p, &q, &k, 0..n, &mut out, &mut s).unwrap();
                assert_eq!(out, want, "dotprod {h}x{w}x{d} {p:?}");
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Window attention

/// The reference's full output, and the NEON kernel's concatenated parts, which must equal it.
fn check_window(case: &WindowCase) {
    let shape = &case.shape;
    let p = case.params();
    let row = shape.width * shape.channels;
    let (full, _) = window_reference(case);
    for part in parts(shape.height, &case.cuts) {
        let mut out = vec![0x55i8; part.len() * row];
        let mut s = scratch(window_attention_packed_bytes(shape), case.offset);
        window_attention_s8_rows_neon(
            neon(),
            shape,
            &p,
            &case.qk,
            &case.v,
            part.clone(),
            &mut out,
            &mut s[case.offset..],
        )
        .unwrap();
        assert_eq!(out, &full[part.start * row..part.end * row], "neon, part {part:?}");
    }
}

#[test]
fn window_neon_matches_reference() {
    proptest!(ProptestConfig::with_cases(256), |(case in window_case())| {
        check_window(&case);
    });
}

/// Windows larger than 8 (the bias rows are copied entry by entry, keys span several tiles).
#[test]
fn window_neon_matches_reference_large_windows() {
    proptest!(ProptestConfig::with_cases(16), |(case in window_case_w(prop_oneof![Just(9usize), Just(12)]))| {
        check_window(&case);
    });
}

// ---------------------------------------------------------------------------------------------
// Network-sized cases (deterministic)

/// The CTA shapes of the tiny preset's 1/8 level (N = 12 · 36 = 432, C = 128, d = 32) end to end:
/// matrix then application, NEON (and dot product) against reference, split in two parts.
#[test]
fn network_sized_cta() {
    let NetworkCta {
        n,
        c,
        q,
        k,
        v,
        mshape,
        mp,
        ashape,
        ap,
        a,
        out,
    } = network_cta();

    let mut s = scratch(attention_matrix_packed_bytes(&mshape), 0);
    let mut a2 = vec![0u16; n * n];
    let (top, bottom) = a2.split_at_mut(200 * n);
    attention_matrix_s8_rows_neon(neon(), &mshape, &mp, &q, &k, 0..200, top, &mut s).unwrap();
    attention_matrix_s8_rows_neon(neon(), &mshape, &mp, &q, &k, 200..n, bottom, &mut s).unwrap();
    assert!(a == a2, "neon attention matrix differs");
    if let Some(dot) = dotprod("network_sized_cta") {
        let mut a3 = vec![0u16; n * n];
        let (top, bottom) = a3.split_at_mut(201 * n);
        attention_matrix_s8_rows_dotprod(dot, &mshape, &mp, &q, &k, 0..201, top, &mut s).unwrap();
        attention_matrix_s8_rows_dotprod(dot, &mshape, &mp, &q, &k, 201..n, bottom, &mut s).unwrap();
        assert!(a == a3, "dotprod attention matrix differs");
    }
    let mut out2 = vec![0i8; n * c];
    let (top, bottom) = out2.split_at_mut(217 * c);
    let mut s = scratch(attention_apply_packed_bytes(&ashape), 0);
    attention_apply_s8_rows_neon(neon(), &ashape, &ap, &a, &v, 0..217, top, &mut s).unwrap();
    attention_apply_s8_rows_neon(neon(), &ashape, &ap, &a, &v, 217..n, bottom, &mut s).unwrap();
    assert_eq!(out, out2);
}

/// Window attention of the network (w = 7, shift 3, hd = 32, 4 heads) on a 28 × 42 map, in two
/// parts split inside a window row.
#[test]
fn network_sized_window() {
    let mut rng = Rng::new(NETWORK_WINDOW_SEED);
    let (_, heads, hd) = NETWORK_WINDOW;
    let e = heads * hd;
    for shift in [0, 3] {
        let NetworkWindow {
            shape,
            pixels,
            qk,
            v,
            bias,
            out,
        } = network_window(&mut rng, shift);
        let p = network_window_params(&bias, hd);
        let mut out2 = vec![0i8; pixels * e];
        let (top, bottom) = out2.split_at_mut(10 * 42 * e);
        let mut s = scratch(window_attention_packed_bytes(&shape), 0);
        window_attention_s8_rows_neon(neon(), &shape, &p, &qk, &v, 0..10, top, &mut s).unwrap();
        window_attention_s8_rows_neon(neon(), &shape, &p, &qk, &v, 10..28, bottom, &mut s).unwrap();
        assert!(out == out2, "shift {shift}: window attention differs");
    }
}

// ---------------------------------------------------------------------------------------------
// Errors: the NEON kernels refuse what the reference refuses, with the same error, and write
// nothing.

#[test]
fn errors_match_reference() {
    let cpu = neon();
    let dot = dotprod("errors_match_reference");
    let ErrorInputs {
        shape,
        n,
        a,
        v,
        ap,
        mp,
        wshape,
        bias,
        wqk,
        wv,
    } = error_inputs();
    let mut out = vec![9i8; 4 * 4];
    let mut am = vec![9u16; 2 * n];

    // Application.
    let mut s = scratch(attention_apply_packed_bytes(&shape), 0);
    assert_eq!(
        attention_apply_s8_rows_neon(cpu, &shape, &ap, &a, &v, 12..16, &mut out, &mut s),
        part_err(12, 16, 15)
    );
    #[allow(clippy::reversed_empty_ranges)]
    let reversed = 5..4;
    assert_eq!(
        attention_apply_s8_rows_neon(cpu, &shape, &ap, &a, &v, reversed.clone(), &mut [], &mut s),
        part_err(5, 4, 15)
    );
    assert_eq!(
        attention_apply_s8_rows_neon(cpu, &shape, &ap, &a, &v, 0..3, &mut out, &mut s),
        attention_apply_s8_rows(&shape, &ap, &a, &v, 0..3, &mut out, &mut [])
    );
    let need = attention_apply_packed_bytes(&shape);
    assert_eq!(
        attention_apply_s8_rows_neon(cpu, &shape, &ap, &a, &v, 0..4, &mut out, &mut s[..need - 1]),
        Err(KernelError::ScratchTooSmall {
            required: need,
            actual: need - 1
        })
    );
    for bad in [
        AttentionApplyParams {
            v_zero_point: 128,
            ..ap
        },
        AttentionApplyParams {
            output_zero_point: -129,
            ..ap
        },
        AttentionApplyParams {
            output_multiplier: Multiplier { mantissa: 5, shift: 0 },
            ..ap
        },
        AttentionApplyParams {
            range: OutputRange { lo: 3, hi: 2 },
            ..ap
        },
    ] {
        let want = attention_apply_s8_rows(&shape, &bad, &a, &v, 0..4, &mut out, &mut []);
        assert!(want.is_err());
        assert_eq!(
            attention_apply_s8_rows_neon(cpu, &shape, &bad, &a, &v, 0..4, &mut out, &mut s),
            want
        );
    }
    for (bad_a, bad_v) in [(&a[1..], &v[..]), (&a[..], &v[1..])] {
        assert_eq!(
            attention_apply_s8_rows_neon(cpu, &shape, &ap, bad_a, bad_v, 0..4, &mut out, &mut s),
            attention_apply_s8_rows(&shape, &ap, bad_a, bad_v, 0..4, &mut out, &mut [])
        );
    }
    let zero_shape = AttentionShape::new(3, 0, 4);
    assert_eq!(
        attention_apply_s8_rows_neon(cpu, &zero_shape, &ap, &a, &v, 0..0, &mut [], &mut s),
        attention_apply_s8_rows(&zero_shape, &ap, &a, &v, 0..0, &mut [], &mut [])
    );
    assert_eq!(
        attention_apply_s8_rows_neon(cpu, &shape, &ap, &a, &v, 15..15, &mut [], &mut s),
        Ok(())
    );

    // Matrix (NEON and dot product, the d < 3 fallback included).
    type MatrixFn = dyn Fn(
        &AttentionShape,
        &AttentionMatrixParams,
        &[i8],
        &[i8],
        Range<usize>,
        &mut [u16],
        &mut [u8],
    ) -> Result<(), KernelError>;
    let neon_fn =
        move |sh: &AttentionShape, p: &AttentionMatrixParams, q: &[i8], k: &[i8], r, o: &mut [u16], s: &mut [u8]| {
            attention_matrix_s8_rows_neon(cpu, sh, p, q, k, r, o, s)
        };
    let mut kernels: Vec<(&str, Box<MatrixFn>)> = vec![("neon", Box::new(neon_fn))];
    if let Some(dot) = dot {
        kernels.push((
            "dotprod",
            Box::new(move |sh, p, q, k, r, o, s| attention_matrix_s8_rows_dotprod(dot, sh, p, q, k, r, o, s)),
        ));
    }
    for (name, f) in &kernels {
        for sh in [shape, AttentionShape::new(3, 5, 2)] {
            let qk = vec![1i8; n * sh.channels];
            let need = attention_matrix_packed_bytes(&sh);
            let mut s = scratch(need, 0);
            assert_eq!(
                f(&sh, &mp, &qk, &qk, 14..16, &mut am, &mut s),
                part_err(14, 16, 15),
                "{name}"
            );
            assert_eq!(
                f(&sh, &mp, &qk, &qk, 0..3, &mut am, &mut s),
                attention_matrix_s8_rows(&sh, &mp, &qk, &qk, 0..3, &mut am, &mut s),
                "{name}"
            );
            assert_eq!(
                f(&sh, &mp, &qk, &qk, 0..2, &mut am, &mut s[..need - 1]),
                Err(KernelError::ScratchTooSmall {
                    required: need,
                    actual: need - 1
                }),
                "{name}"
            );
            for bad in [
                AttentionMatrixParams {
                    logit_multiplier: Multiplier { mantissa: 5, shift: 0 },
                    ..mp
                },
                AttentionMatrixParams {
                    q_zero_point: 200,
                    ..mp
                },
                AttentionMatrixParams {
                    k_zero_point: -129,
                    ..mp
                },
            ] {
                let want = attention_matrix_s8_rows(&sh, &bad, &qk, &qk, 0..2, &mut am, &mut s);
                assert!(want.is_err());
                assert_eq!(f(&sh, &bad, &qk, &qk, 0..2, &mut am, &mut s), want, "{name}");
            }
            assert_eq!(
                f(&sh, &mp, &qk[1..], &qk, 0..2, &mut am, &mut s),
                attention_matrix_s8_rows(&sh, &mp, &qk[1..], &qk, 0..2, &mut am, &mut s),
                "{name}"
            );
            let wide = AttentionShape::new(1, 1, 33_026);
            let long = vec![0i8; 33_026];
            let mut one = [9u16; 1];
            assert_eq!(
                f(&wide, &mp, &long, &long, 0..1, &mut one, &mut s),
                attention_matrix_s8_rows(&wide, &mp, &long, &long, 0..1, &mut one, &mut s),
                "{name}"
            );
            assert_eq!(one, [9]);
            assert_eq!(f(&sh, &mp, &qk, &qk, 0..0, &mut [], &mut s), Ok(()), "{name}");
        }
    }
    assert!(out.iter().all(|&x| x == 9) && am.iter().all(|&x| x == 9));

    // Window attention.
    let wp = error_window_params(&bias);
    let mut wout = vec![9i8; 16 * 2];
    let need = window_attention_packed_bytes(&wshape);
    let mut s = scratch(need, 0);
    let mut ws = scratch(window_attention_scratch_bytes(&wshape), 0);
    assert_eq!(
        window_attention_s8_rows_neon(cpu, &wshape, &wp, &wqk, &wv, 3..5, &mut wout, &mut s),
        part_err(3, 5, 4)
    );
    assert_eq!(
        window_attention_s8_rows_neon(cpu, &wshape, &wp, &wqk, &wv, 0..1, &mut wout, &mut s),
        window_attention_s8_rows(&wshape, &wp, &wqk, &wv, 0..1, &mut wout, &mut ws)
    );
    assert_eq!(
        window_attention_s8_rows_neon(cpu, &wshape, &wp, &wqk, &wv, 0..2, &mut wout, &mut s[..need - 1]),
        Err(KernelError::ScratchTooSmall {
            required: need,
            actual: need - 1
        })
    );
    for bad_shape in [
        wshape.with_shift(2),
        WindowAttentionShape::new(4, 4, 4, 3, 2),
        WindowAttentionShape::new(4, 5, 4, 2, 2),
        WindowAttentionShape::new(4, 4, 4, 2, 0),
        WindowAttentionShape::new(4, 4, 4, 0, 2),
    ] {
        let want = window_attention_s8_rows(&bad_shape, &wp, &wqk, &wv, 0..2, &mut wout, &mut ws);
        assert!(want.is_err());
        assert_eq!(
            window_attention_s8_rows_neon(cpu, &bad_shape, &wp, &wqk, &wv, 0..2, &mut wout, &mut s),
            want
        );
    }
    let short_bias = &bias[1..];
    for bad in [
        WindowAttentionParams {
            qk_zero_point: 128,
            ..wp
        },
        WindowAttentionParams {
            v_zero_point: -129,
            ..wp
        },
        WindowAttentionParams {
            output_zero_point: 300,
            ..wp
        },
        WindowAttentionParams {
            logit_multiplier: Multiplier { mantissa: 7, shift: 0 },
            ..wp
        },
        WindowAttentionParams {
            output_multiplier: Multiplier {
                mantissa: 1 << 30,
                shift: 99,
            },
            ..wp
        },
        WindowAttentionParams {
            range: OutputRange { lo: 0, hi: -1 },
            ..wp
        },
        WindowAttentionParams { bias: short_bias, ..wp },
    ] {
        let want = window_attention_s8_rows(&wshape, &bad, &wqk, &wv, 0..2, &mut wout, &mut ws);
        assert!(want.is_err());
        assert_eq!(
            window_attention_s8_rows_neon(cpu, &wshape, &bad, &wqk, &wv, 0..2, &mut wout, &mut s),
            want
        );
    }
    assert_eq!(
        window_attention_s8_rows_neon(cpu, &wshape, &wp, &wqk[1..], &wv, 0..2, &mut wout, &mut s),
        window_attention_s8_rows(&wshape, &wp, &wqk[1..], &wv, 0..2, &mut wout, &mut ws)
    );
    assert!(wout.iter().all(|&x| x == 9));
    assert_eq!(
        window_attention_s8_rows_neon(cpu, &wshape, &wp, &wqk, &wv, 2..2, &mut [], &mut s),
        Ok(())
    );
}
