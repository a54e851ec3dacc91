//! AVX2 attention kernels against the scalar reference, byte for byte (`assert_eq!`), and the
//! reference's row-range variants against its full kernels. Every test prints a message and
//! passes when the CPU has no AVX2 (`Avx2::detect()` is `None`); the reference-only tests run
//! everywhere.
//!
//! Run: `cargo test -p ctadepth-runtime --features std --test x86_attention`.
#![cfg(target_arch = "x86_64")]

mod support;

use ctadepth_runtime::kernels::reference::attention::{
    attention_apply_s8, attention_apply_s8_rows, attention_apply_scratch_bytes, attention_matrix_s8_rows,
    attention_matrix_scratch_bytes, window_attention_s8_rows, window_attention_scratch_bytes, AttentionApplyParams,
    AttentionMatrixParams, AttentionShape,
};
#[cfg(target_arch = "x86_64")]
use ctadepth_runtime::kernels::x86::attention::{
    attention_apply_packed_bytes, attention_apply_s8_rows_avx2, attention_matrix_packed_bytes,
    attention_matrix_s8_rows_avx2, window_attention_packed_bytes, window_attention_s8_rows_avx2,
};
use ctadepth_runtime::kernels::x86::Avx2;
use ctadepth_runtime::kernels::{KernelError, OutputRange};
use ctadepth_runtime::quant::Multiplier;
use proptest::prelude::*;
use support::attention_cases::Rng;
use support::attention_cases::*;

// ---------------------------------------------------------------------------------------------
// Helpers

/// The AVX2 token, or `None` after printing why the test is skipped.
fn cpu(test: &str) -> Option<Avx2> {
    let t = Avx2::detect();
    if t.is_none() {
        println!("{test}: AVX2 comparisons skipped, this CPU has no AVX2 (reference row variants still checked)");
    }
    t
}

// ---------------------------------------------------------------------------------------------
// Attention application

/// The reference's full output (or error), and the reference's and (with AVX2) the AVX2 kernel's
/// concatenated parts, which must equal it.
fn check_apply(case: &ApplyCase, cpu: Option<Avx2>) {
    let (shape, p) = (&case.shape, &case.params);
    let n = shape.height * shape.width;
    let c = shape.channels;
    let (want, full) = apply_reference(case);
    for part in parts(n, &case.cuts) {
        let mut out = vec![0x55i8; part.len() * c];
        let mut s = scratch(attention_apply_scratch_bytes(shape), 0);
        let got = attention_apply_s8_rows(shape, p, &case.a, &case.v, part.clone(), &mut out, &mut s);
        check_part(&want, &got, &full, &out, &part, c, "reference rows");
        #[cfg(target_arch = "x86_64")]
        if let Some(cpu) = cpu {
            let mut out = vec![0x55i8; part.len() * c];
            let mut s = scratch(attention_apply_packed_bytes(shape), case.offset);
            let got = attention_apply_s8_rows_avx2(
                cpu,
                shape,
                p,
                &case.a,
                &case.v,
                part.clone(),
                &mut out,
                &mut s[case.offset..],
            );
            check_part(&want, &got, &full, &out, &part, c, "avx2");
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = cpu;
}
#[test]
fn apply_avx2_matches_reference() {
    let cpu = cpu("apply_avx2_matches_reference");
    proptest!(ProptestConfig::with_cases(160), |(case in apply_case(10, 70))| {
        check_apply(&case, cpu);
    });
}

/// Longer rows: N up to 30 · 30 = 900 (more than a few tiles of keys).
#[test]
fn apply_avx2_matches_reference_long_rows() {
    let cpu = cpu("apply_avx2_matches_reference_long_rows");
    proptest!(ProptestConfig::with_cases(24), |(case in apply_case(30, 24))| {
        check_apply(&case, cpu);
    });
}

/// A row-sum overflow in a part: the AVX2 kernel reports the same row as the reference and writes
/// nothing; a part without that row succeeds.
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
    let mut out = vec![7i8; n * 3];
    let err = Err(KernelError::RowSumOverflow { row: 700 });
    assert_eq!(attention_apply_s8(&shape, &p, &a, &v, &mut out, &mut []), err);
    let mut part = vec![7i8; 100 * 3];
    assert_eq!(
        attention_apply_s8_rows(&shape, &p, &a, &v, 650..750, &mut part, &mut []),
        err
    );
    assert!(part.iter().all(|&x| x == 7));
    assert_eq!(
        attention_apply_s8_rows(&shape, &p, &a, &v, 0..100, &mut part, &mut []),
        Ok(())
    );
    #[cfg(target_arch = "x86_64")]
    if let Some(cpu) = cpu("apply_row_sum_overflow_in_part") {
        let mut s = scratch(attention_apply_packed_bytes(&shape), 0);
        let mut part2 = vec![7i8; 100 * 3];
        assert_eq!(
            attention_apply_s8_rows_avx2(cpu, &shape, &p, &a, &v, 650..750, &mut part2, &mut s),
            err
        );
        assert!(part2.iter().all(|&x| x == 7));
        assert_eq!(
            attention_apply_s8_rows_avx2(cpu, &shape, &p, &a, &v, 0..100, &mut part2, &mut s),
            Ok(())
        );
        assert_eq!(part, part2);
    }
}

// ---------------------------------------------------------------------------------------------
// Attention matrix

fn check_matrix(case: &MatrixCase, cpu: Option<Avx2>) {
    let shape = &case.shape;
    let p = &case.params;
    let n = shape.height * shape.width;
    let (full, mut s) = matrix_reference(case);
    for part in parts(n, &case.cuts) {
        let mut out = vec![0x5555u16; part.len() * n];
        attention_matrix_s8_rows(shape, p, &case.q, &case.k, part.clone(), &mut out, &mut s).unwrap();
        assert_eq!(
            out,
            &full[part.start * n..part.end * n],
            "reference rows, part {part:?}"
        );
        #[cfg(target_arch = "x86_64")]
        if let Some(cpu) = cpu {
            let mut out = vec![0x5555u16; part.len() * n];
            let mut s = scratch(attention_matrix_packed_bytes(shape), case.offset);
            attention_matrix_s8_rows_avx2(
                cpu,
                shape,
                p,
                &case.q,
                &case.k,
                part.clone(),
                &mut out,
                &mut s[case.offset..],
            )
            .unwrap();
            assert_eq!(out, &full[part.start * n..part.end * n], "avx2, part {part:?}");
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = cpu;
}

#[test]
fn matrix_avx2_matches_reference() {
    let cpu = cpu("matrix_avx2_matches_reference");
    proptest!(ProptestConfig::with_cases(160), |(case in matrix_case(10, 70))| {
        check_matrix(&case, cpu);
    });
}

/// Longer rows: N up to 900 (many 8-key chunks in the softmax, long exp tails).
#[test]
fn matrix_avx2_matches_reference_long_rows() {
    let cpu = cpu("matrix_avx2_matches_reference_long_rows");
    proptest!(ProptestConfig::with_cases(24), |(case in matrix_case(30, 20))| {
        check_matrix(&case, cpu);
    });
}

// ---------------------------------------------------------------------------------------------
// Window attention

fn check_window(case: &WindowCase, cpu: Option<Avx2>) {
    let shape = &case.shape;
    let p = case.params();
    let row = shape.width * shape.channels;
    let (full, mut s) = window_reference(case);
    for part in parts(shape.height, &case.cuts) {
        let mut out = vec![0x55i8; part.len() * row];
        window_attention_s8_rows(shape, &p, &case.qk, &case.v, part.clone(), &mut out, &mut s).unwrap();
        assert_eq!(
            out,
            &full[part.start * row..part.end * row],
            "reference rows, part {part:?}"
        );
        #[cfg(target_arch = "x86_64")]
        if let Some(cpu) = cpu {
            let mut out = vec![0x55i8; part.len() * row];
            let mut s = scratch(window_attention_packed_bytes(shape), case.offset);
            window_attention_s8_rows_avx2(
                cpu,
                shape,
                &p,
                &case.qk,
                &case.v,
                part.clone(),
                &mut out,
                &mut s[case.offset..],
            )
            .unwrap();
            assert_eq!(out, &full[part.start * row..part.end * row], "avx2, part {part:?}");
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = cpu;
}

#[test]
fn window_avx2_matches_reference() {
    let cpu = cpu("window_avx2_matches_reference");
    proptest!(ProptestConfig::with_cases(200), |(case in window_case())| {
        check_window(&case, cpu);
    });
}

// ---------------------------------------------------------------------------------------------
// Network-sized cases (deterministic)

/// The CTA shapes of the tiny preset's 1/8 level (N = 12 · 36 = 432, C = 128, d = 32) end to end:
/// matrix then application, AVX2 against reference, split in two parts.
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
    #[cfg(target_arch = "x86_64")]
    if let Some(cpu) = cpu("network_sized_cta") {
        let mut a2 = vec![0u16; n * n];
        let (top, bottom) = a2.split_at_mut(200 * n);
        let mut s = scratch(attention_matrix_packed_bytes(&mshape), 0);
        attention_matrix_s8_rows_avx2(cpu, &mshape, &mp, &q, &k, 0..200, top, &mut s).unwrap();
        attention_matrix_s8_rows_avx2(cpu, &mshape, &mp, &q, &k, 200..n, bottom, &mut s).unwrap();
        assert!(a == a2, "attention matrix differs");
        let mut out2 = vec![0i8; n * c];
        let (top, bottom) = out2.split_at_mut(217 * c);
        let mut s = scratch(attention_apply_packed_bytes(&ashape), 0);
        attention_apply_s8_rows_avx2(cpu, &ashape, &ap, &a, &v, 0..217, top, &mut s).unwrap();
        attention_apply_s8_rows_avx2(cpu, &ashape, &ap, &a, &v, 217..n, bottom, &mut s).unwrap();
        assert_eq!(out, out2);
    }
}

/// Window attention of the network (w = 7, shift 3, hd = 32, 4 heads) on a 28 × 42 map, in two
/// parts split inside a window row.
#[test]
fn network_sized_window() {
    let mut rng = Rng::new(NETWORK_WINDOW_SEED);
    let (_, heads, hd) = NETWORK_WINDOW;
    let e = heads * hd;
    let cpu = cpu("network_sized_window");
    #[cfg(not(target_arch = "x86_64"))]
    let _ = cpu;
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
        #[cfg(target_arch = "x86_64")]
        if let Some(cpu) = cpu {
            let mut out2 = vec![0i8; pixels * e];
            let (top, bottom) = out2.split_at_mut(10 * 42 * e);
            let mut s = scratch(window_attention_packed_bytes(&shape), 0);
            window_attention_s8_rows_avx2(cpu, &shape, &p, &qk, &v, 0..10, top, &mut s).unwrap();
            window_attention_s8_rows_avx2(cpu, &shape, &p, &qk, &v, 10..28, bottom, &mut s).unwrap();
            assert!(out == out2, "shift {shift}: window attention differs");
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Errors: the AVX2 kernels refuse what the reference refuses, with the same error, and write
// nothing.

#[test]
fn errors_match_reference() {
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
    let qk = vec![1i8; n * 4];
    // Reference row variants: parts outside the output, wrong part lengths.
    let mut out = vec![9i8; 4 * 4];
    assert_eq!(
        attention_apply_s8_rows(&shape, &ap, &a, &v, 12..16, &mut out, &mut []),
        part_err(12, 16, 15)
    );
    #[allow(clippy::reversed_empty_ranges)]
    let reversed = 5..4;
    assert_eq!(
        attention_apply_s8_rows(&shape, &ap, &a, &v, reversed.clone(), &mut [], &mut []),
        part_err(5, 4, 15)
    );
    assert!(matches!(
        attention_apply_s8_rows(&shape, &ap, &a, &v, 0..3, &mut out, &mut []),
        Err(KernelError::BufferLength {
            expected: 12,
            actual: 16,
            ..
        })
    ));
    let mut am = vec![9u16; 2 * n];
    let mut s = scratch(attention_matrix_scratch_bytes(&shape), 0);
    assert_eq!(
        attention_matrix_s8_rows(&shape, &mp, &qk, &qk, 14..16, &mut am, &mut s),
        part_err(14, 16, 15)
    );
    assert!(matches!(
        attention_matrix_s8_rows(&shape, &mp, &qk, &qk, 0..3, &mut am, &mut s),
        Err(KernelError::BufferLength {
            expected: 45,
            actual: 30,
            ..
        })
    ));
    assert!(out.iter().all(|&x| x == 9) && am.iter().all(|&x| x == 9));
    // Empty parts are accepted.
    assert_eq!(
        attention_apply_s8_rows(&shape, &ap, &a, &v, 15..15, &mut [], &mut []),
        Ok(())
    );
    assert_eq!(
        attention_matrix_s8_rows(&shape, &mp, &qk, &qk, 0..0, &mut [], &mut s),
        Ok(())
    );

    let wp = error_window_params(&bias);
    let mut wout = vec![9i8; 16 * 2];
    let mut ws = scratch(window_attention_scratch_bytes(&wshape), 0);
    assert_eq!(
        window_attention_s8_rows(&wshape, &wp, &wqk, &wv, 3..5, &mut wout, &mut ws),
        part_err(3, 5, 4)
    );
    assert!(matches!(
        window_attention_s8_rows(&wshape, &wp, &wqk, &wv, 0..1, &mut wout, &mut ws),
        Err(KernelError::BufferLength {
            expected: 16,
            actual: 32,
            ..
        })
    ));
    assert!(wout.iter().all(|&x| x == 9));

    #[cfg(target_arch = "x86_64")]
    if let Some(cpu) = cpu("errors_match_reference") {
        let mut s = scratch(attention_apply_packed_bytes(&shape), 0);
        assert_eq!(
            attention_apply_s8_rows_avx2(cpu, &shape, &ap, &a, &v, 12..16, &mut out, &mut s),
            part_err(12, 16, 15)
        );
        assert_eq!(
            attention_apply_s8_rows_avx2(cpu, &shape, &ap, &a, &v, reversed, &mut [], &mut s),
            part_err(5, 4, 15)
        );
        let need = attention_apply_packed_bytes(&shape);
        assert_eq!(
            attention_apply_s8_rows_avx2(cpu, &shape, &ap, &a, &v, 0..4, &mut out, &mut s[..need - 1]),
            Err(KernelError::ScratchTooSmall {
                required: need,
                actual: need - 1
            })
        );
        let bad = AttentionApplyParams {
            v_zero_point: 128,
            ..ap
        };
        assert_eq!(
            attention_apply_s8_rows_avx2(cpu, &shape, &bad, &a, &v, 0..4, &mut out, &mut s),
            attention_apply_s8_rows(&shape, &bad, &a, &v, 0..4, &mut out, &mut [])
        );
        let mut s = scratch(attention_matrix_packed_bytes(&shape), 0);
        assert_eq!(
            attention_matrix_s8_rows_avx2(cpu, &shape, &mp, &qk, &qk, 14..16, &mut am, &mut s),
            part_err(14, 16, 15)
        );
        let need = attention_matrix_packed_bytes(&shape);
        assert_eq!(
            attention_matrix_s8_rows_avx2(cpu, &shape, &mp, &qk, &qk, 0..2, &mut am, &mut s[..need - 1]),
            Err(KernelError::ScratchTooSmall {
                required: need,
                actual: need - 1
            })
        );
        let bad = AttentionMatrixParams {
            logit_multiplier: Multiplier { mantissa: 5, shift: 0 },
            ..mp
        };
        assert_eq!(
            attention_matrix_s8_rows_avx2(cpu, &shape, &bad, &qk, &qk, 0..2, &mut am, &mut s),
            attention_matrix_s8_rows(&shape, &bad, &qk, &qk, 0..2, &mut am, &mut s)
        );
        let mut s = scratch(window_attention_packed_bytes(&wshape), 0);
        assert_eq!(
            window_attention_s8_rows_avx2(cpu, &wshape, &wp, &wqk, &wv, 3..5, &mut wout, &mut s),
            part_err(3, 5, 4)
        );
        let need = window_attention_packed_bytes(&wshape);
        assert_eq!(
            window_attention_s8_rows_avx2(cpu, &wshape, &wp, &wqk, &wv, 0..2, &mut wout, &mut s[..need - 1]),
            Err(KernelError::ScratchTooSmall {
                required: need,
                actual: need - 1
            })
        );
        let bad_shape = wshape.with_shift(2);
        assert_eq!(
            window_attention_s8_rows_avx2(cpu, &bad_shape, &wp, &wqk, &wv, 0..2, &mut wout, &mut s),
            Err(KernelError::InvalidShift { shift: 2, window: 2 })
        );
        assert!(out.iter().all(|&x| x == 9) && am.iter().all(|&x| x == 9) && wout.iter().all(|&x| x == 9));
        // Empty parts are accepted.
        assert_eq!(
            window_attention_s8_rows_avx2(cpu, &wshape, &wp, &wqk, &wv, 2..2, &mut [], &mut s),
            Ok(())
        );
    }
}
