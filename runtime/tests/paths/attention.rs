//! The attention part kernels (`attention_matrix`, `attention_apply`, `window_attention`) of every
//! path this CPU runs (`Kernels::available()`: AVX2, NEON, the dot product) against the scalar
//! reference's full calls, byte for byte: random shapes (token and channel counts that are not
//! multiples of the vector width, single tokens), extreme codes, zero points and multipliers,
//! saturated logits, row ranges split arbitrarily, misaligned scratch filled with garbage, the
//! network's sizes, and bad input giving the reference's error with nothing written. Each
//! property also runs on the reference's row variants alone, with fewer cases under emulation.
//!
//! Run: `cargo test -p ctadepth-runtime --features std --test paths attention:: -- --nocapture`
//! (prints the paths tested).

use crate::support::attention_cases::*;
use crate::support::paths::{all_paths, part_range, property, refuses, same_as_reference};
use crate::support::rng::{Codes, Rng};
use ctadepth_runtime::kernels::path::Kernels;
use ctadepth_runtime::kernels::reference::attention::{
    attention_apply_s8, attention_matrix_s8, AttentionApplyParams, AttentionMatrixParams, AttentionShape,
    WindowAttentionParams, WindowAttentionShape,
};
use ctadepth_runtime::kernels::scratch::{attention_apply_bytes, attention_matrix_bytes, window_attention_bytes};
use ctadepth_runtime::kernels::table::PartResult;
use ctadepth_runtime::kernels::{Buffer, KernelError, OutputRange};
use ctadepth_runtime::quant::Multiplier;
use proptest::prelude::*;

// ---------------------------------------------------------------------------------------------
// Attention application

#[test]
fn attention_apply_matches_reference() {
    property((160, 256), apply_case(10, 70), check_apply);
}

/// Longer rows: N up to 30 · 30 = 900 (more than a few tiles of keys).
#[test]
fn attention_apply_long_rows() {
    property((24, 32), apply_case(30, 24), check_apply);
}

/// A row-sum overflow in a part: every path reports the same row as the reference's full call
/// and writes nothing; a part without that row succeeds with the reference's bytes.
#[test]
fn attention_apply_row_sum_overflow_in_part() {
    let paths = all_paths();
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
    let err = KernelError::RowSumOverflow { row: 700 };
    let mut out = vec![7i8; n * 3];
    assert_eq!(attention_apply_s8(&shape, &p, &a, &v, &mut out, &mut []), Err(err));
    let apply = |k: Kernels, rows, o: &mut [i8]| {
        let mut s = scratch(apply_need(k, &shape), 0);
        (k.table().attention_apply)(&shape, &p, &a, &v, rows, o, &mut s)
    };
    refuses("part 650..750", &paths, err, (100 * 3, 7i8), |k, o| {
        apply(k, 650..750, o)
    });
    let ok = same_as_reference("part 0..100", &paths, (100 * 3, 7i8), |k, o| apply(k, 0..100, o));
    assert_eq!(ok, Ok(()));
}

// ---------------------------------------------------------------------------------------------
// Attention matrix

#[test]
fn attention_matrix_matches_reference() {
    property((160, 256), matrix_case(10, 70), check_matrix);
}

/// Longer rows: N up to 900 (many 8-key chunks in the softmax, long exp tails).
#[test]
fn attention_matrix_long_rows() {
    property((24, 32), matrix_case(30, 20), check_matrix);
}

/// Logits at the ends of the i32 range and beyond the exp range: the largest multiplier on the
/// extreme codes saturates the logits, so the softmax sees i32::MIN next to i32::MAX.
#[test]
fn attention_matrix_saturated_logits() {
    let paths = all_paths();
    let mut rng = Rng::new(77);
    let m_max = Multiplier {
        mantissa: i32::MAX,
        shift: 30,
    };
    for (h, w, d) in [(1, 1, 1), (1, 3, 5), (3, 7, 33), (5, 5, 64)] {
        let shape = AttentionShape::new(h, w, d);
        let n = h * w;
        let q = rng.codes8(n * d, Codes::Ends);
        let k = rng.codes8(n * d, Codes::Ends);
        for (zq, zk, m) in [
            (0, 0, m_max),
            (-128, 127, m_max),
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
            let mut s = scratch(matrix_need(Kernels::REFERENCE, &shape), 0);
            attention_matrix_s8(&shape, &p, &q, &k, &mut want, &mut s).unwrap();
            for &path in &paths {
                let mut s = scratch(matrix_need(path, &shape), 0);
                let mut out = vec![0u16; n * n];
                (path.table().attention_matrix)(&shape, &p, &q, &k, 0..n, &mut out, &mut s).unwrap();
                assert_eq!(out, want, "{} {h}x{w}x{d} {p:?}", path.name());
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Window attention

#[test]
fn window_attention_matches_reference() {
    property((200, 256), window_case(), check_window);
}

/// Windows larger than 8 (the bias rows are copied entry by entry, keys span several tiles).
#[test]
fn window_attention_large_windows() {
    property(
        (16, 16),
        window_case_w(prop_oneof![Just(9usize), Just(12)]),
        check_window,
    );
}

// ---------------------------------------------------------------------------------------------
// Network-sized cases (deterministic)

/// The CTA shapes of the tiny preset's 1/8 level (N = 12 · 36 = 432, C = 128, d = 32) end to end:
/// matrix then application, every path against the reference's full calls, split in two parts
/// (the matrix at row 200 + the path's index: 200 on AVX2 and NEON, 201 on the dot product).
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
    for (i, path) in all_paths().into_iter().enumerate() {
        let t = path.table();
        let cut = 200 + i.saturating_sub(1);
        let mut a2 = vec![0u16; n * n];
        let (top, bottom) = a2.split_at_mut(cut * n);
        let mut s = scratch(matrix_need(path, &mshape), 0);
        (t.attention_matrix)(&mshape, &mp, &q, &k, 0..cut, top, &mut s).unwrap();
        (t.attention_matrix)(&mshape, &mp, &q, &k, cut..n, bottom, &mut s).unwrap();
        assert!(a == a2, "{}: attention matrix differs", path.name());
        let mut out2 = vec![0i8; n * c];
        let (top, bottom) = out2.split_at_mut(217 * c);
        let mut s = scratch(apply_need(path, &ashape), 0);
        (t.attention_apply)(&ashape, &ap, &a, &v, 0..217, top, &mut s).unwrap();
        (t.attention_apply)(&ashape, &ap, &a, &v, 217..n, bottom, &mut s).unwrap();
        assert!(out == out2, "{}: attention application differs", path.name());
    }
}

/// Window attention of the network (w = 7, shift 3, hd = 32, 4 heads) on a 28 × 42 map, in two
/// parts split inside a window row.
#[test]
fn network_sized_window() {
    let paths = all_paths();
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
        for &path in &paths {
            let window = path.table().window_attention;
            let mut out2 = vec![0i8; pixels * e];
            let (top, bottom) = out2.split_at_mut(10 * 42 * e);
            let mut s = scratch(window_need(path, &shape), 0);
            window(&shape, &p, &qk, &v, 0..10, top, &mut s).unwrap();
            window(&shape, &p, &qk, &v, 10..28, bottom, &mut s).unwrap();
            assert!(out == out2, "{} shift {shift}: window attention differs", path.name());
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Errors: every path refuses what the reference refuses, with the same error, and writes nothing;
// a scratch one byte short of what the path needs is `ScratchTooSmall`.

/// `ScratchTooSmall` from `call(path, scratch)` on a scratch one byte short of `need` (where the
/// path needs any), and the output untouched.
fn refuses_short_scratch<T: Copy + PartialEq + core::fmt::Debug>(
    what: &str,
    paths: &[Kernels],
    need: impl Fn(Kernels) -> usize,
    out: (usize, T),
    call: impl Fn(Kernels, &mut [T], &mut [u8]) -> PartResult,
) {
    for &k in paths {
        let need = need(k);
        if need > 0 {
            let want = KernelError::ScratchTooSmall {
                required: need,
                actual: need - 1,
            };
            refuses(what, &[k], want, out, |k, o| call(k, o, &mut scratch(need - 1, 0)));
        }
    }
}

#[test]
fn attention_apply_errors_match_reference() {
    let paths = all_paths();
    let ErrorInputs { shape, a, v, ap, .. } = error_inputs();
    assert!(paths
        .iter()
        .all(|&k| attention_apply_bytes(&shape) >= apply_need(k, &shape)));
    let apply = |k: Kernels, sh: &AttentionShape, p: &AttentionApplyParams, a: &[u16], v: &[i8], rows, o: &mut [i8]| {
        (k.table().attention_apply)(sh, p, a, v, rows, o, &mut scratch(apply_need(k, sh), 0))
    };
    let out = (4 * 4, 9i8);
    let part = |start, end| part_range(start, end, 15);
    refuses("part past the end", &paths, part(12, 16), out, |k, o| {
        apply(k, &shape, &ap, &a, &v, 12..16, o)
    });
    #[allow(clippy::reversed_empty_ranges)]
    let reversed = 5..4;
    refuses("reversed part", &paths, part(5, 4), (0, 9), |k, o| {
        apply(k, &shape, &ap, &a, &v, reversed.clone(), o)
    });
    let want = same_as_reference("output length", &paths, out, |k, o| {
        apply(k, &shape, &ap, &a, &v, 0..3, o)
    });
    assert!(
        matches!(
            want,
            Err(KernelError::BufferLength {
                buffer: Buffer::Output,
                expected: 12,
                actual: 16
            })
        ),
        "{want:?}"
    );
    refuses_short_scratch(
        "apply scratch",
        &paths,
        |k| apply_need(k, &shape),
        out,
        |k, o, s| (k.table().attention_apply)(&shape, &ap, &a, &v, 0..4, o, s),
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
        let want = same_as_reference("bad params", &paths, out, |k, o| {
            apply(k, &shape, &bad, &a, &v, 0..4, o)
        });
        assert!(want.is_err(), "{bad:?}");
    }
    for (bad_a, bad_v) in [(&a[1..], &v[..]), (&a[..], &v[1..])] {
        let want = same_as_reference("short input", &paths, out, |k, o| {
            apply(k, &shape, &ap, bad_a, bad_v, 0..4, o)
        });
        assert!(want.is_err());
    }
    let zero_shape = AttentionShape::new(3, 0, 4);
    let zero = same_as_reference("zero width", &paths, (0, 9), |k, o| {
        apply(k, &zero_shape, &ap, &a, &v, 0..0, o)
    });
    println!("zero width: {zero:?}");
    let empty = same_as_reference("empty part", &paths, (0, 9), |k, o| {
        apply(k, &shape, &ap, &a, &v, 15..15, o)
    });
    assert_eq!(empty, Ok(()));
}

/// The matrix on the error inputs' shape and on `d = 2` (below the dot product's pairs: its
/// fallback).
#[test]
fn attention_matrix_errors_match_reference() {
    let paths = all_paths();
    let ErrorInputs { shape, n, mp, .. } = error_inputs();
    let matrix =
        |k: Kernels, sh: &AttentionShape, p: &AttentionMatrixParams, q: &[i8], kk: &[i8], rows, o: &mut [u16]| {
            (k.table().attention_matrix)(sh, p, q, kk, rows, o, &mut scratch(matrix_need(k, sh), 0))
        };
    let out = (2 * n, 9u16);
    for sh in [shape, AttentionShape::new(3, 5, 2)] {
        assert!(paths
            .iter()
            .all(|&k| attention_matrix_bytes(&sh) >= matrix_need(k, &sh)));
        let qk = vec![1i8; n * sh.channels];
        refuses("part past the end", &paths, part_range(14, 16, 15), out, |k, o| {
            matrix(k, &sh, &mp, &qk, &qk, 14..16, o)
        });
        let want = same_as_reference("output length", &paths, out, |k, o| {
            matrix(k, &sh, &mp, &qk, &qk, 0..3, o)
        });
        assert!(
            matches!(
                want,
                Err(KernelError::BufferLength {
                    buffer: Buffer::Output,
                    expected: 45,
                    actual: 30
                })
            ),
            "{want:?}"
        );
        refuses_short_scratch(
            "matrix scratch",
            &paths,
            |k| matrix_need(k, &sh),
            out,
            |k, o, s| (k.table().attention_matrix)(&sh, &mp, &qk, &qk, 0..2, o, s),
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
            let want = same_as_reference("bad params", &paths, out, |k, o| {
                matrix(k, &sh, &bad, &qk, &qk, 0..2, o)
            });
            assert!(want.is_err(), "{bad:?}");
        }
        let want = same_as_reference("short q", &paths, out, |k, o| {
            matrix(k, &sh, &mp, &qk[1..], &qk, 0..2, o)
        });
        assert!(want.is_err());
        let wide = AttentionShape::new(1, 1, 33_026);
        let long = vec![0i8; 33_026];
        let want = same_as_reference("dot too long", &paths, (1, 9), |k, o| {
            matrix(k, &wide, &mp, &long, &long, 0..1, o)
        });
        assert!(want.is_err());
        let empty = same_as_reference("empty part", &paths, (0, 9), |k, o| {
            matrix(k, &sh, &mp, &qk, &qk, 0..0, o)
        });
        assert_eq!(empty, Ok(()));
    }
}

#[test]
fn window_attention_errors_match_reference() {
    let paths = all_paths();
    let ErrorInputs {
        wshape, bias, wqk, wv, ..
    } = error_inputs();
    assert!(paths
        .iter()
        .all(|&k| window_attention_bytes(&wshape) >= window_need(k, &wshape)));
    let wp = error_window_params(&bias);
    let window =
        |k: Kernels, sh: &WindowAttentionShape, p: &WindowAttentionParams, qk: &[i8], v: &[i8], rows, o: &mut [i8]| {
            (k.table().window_attention)(sh, p, qk, v, rows, o, &mut scratch(window_need(k, sh), 0))
        };
    let out = (16 * 2, 9i8);
    refuses("part past the end", &paths, part_range(3, 5, 4), out, |k, o| {
        window(k, &wshape, &wp, &wqk, &wv, 3..5, o)
    });
    let want = same_as_reference("output length", &paths, out, |k, o| {
        window(k, &wshape, &wp, &wqk, &wv, 0..1, o)
    });
    assert!(
        matches!(
            want,
            Err(KernelError::BufferLength {
                buffer: Buffer::Output,
                expected: 16,
                actual: 32
            })
        ),
        "{want:?}"
    );
    refuses_short_scratch(
        "window scratch",
        &paths,
        |k| window_need(k, &wshape),
        out,
        |k, o, s| (k.table().window_attention)(&wshape, &wp, &wqk, &wv, 0..2, o, s),
    );
    let shift = KernelError::InvalidShift { shift: 2, window: 2 };
    refuses("shift = window", &paths, shift, out, |k, o| {
        window(k, &wshape.with_shift(2), &wp, &wqk, &wv, 0..2, o)
    });
    for bad_shape in [
        WindowAttentionShape::new(4, 4, 4, 3, 2),
        WindowAttentionShape::new(4, 5, 4, 2, 2),
        WindowAttentionShape::new(4, 4, 4, 2, 0),
        WindowAttentionShape::new(4, 4, 4, 0, 2),
    ] {
        let want = same_as_reference("bad shape", &paths, out, |k, o| {
            window(k, &bad_shape, &wp, &wqk, &wv, 0..2, o)
        });
        assert!(want.is_err(), "{bad_shape:?}");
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
        let want = same_as_reference("bad params", &paths, out, |k, o| {
            window(k, &wshape, &bad, &wqk, &wv, 0..2, o)
        });
        assert!(want.is_err(), "{bad:?}");
    }
    let want = same_as_reference("short qk", &paths, out, |k, o| {
        window(k, &wshape, &wp, &wqk[1..], &wv, 0..2, o)
    });
    assert!(want.is_err());
    let empty = same_as_reference("empty part", &paths, (0, 9), |k, o| {
        window(k, &wshape, &wp, &wqk, &wv, 2..2, o)
    });
    assert_eq!(empty, Ok(()));
}
