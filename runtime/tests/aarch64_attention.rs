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

use core::ops::Range;

use ctadepth_runtime::kernels::aarch64::attention::{
    attention_apply_s8_rows_neon, attention_matrix_s8_rows_dotprod, attention_matrix_s8_rows_neon,
    window_attention_s8_rows_neon,
};
use ctadepth_runtime::kernels::aarch64::{Dotprod, Neon};
use ctadepth_runtime::kernels::reference::attention::{
    attention_apply_s8, attention_apply_s8_rows, attention_matrix_s8, attention_matrix_s8_rows,
    attention_matrix_scratch_bytes, window_attention_s8, window_attention_s8_rows, window_attention_scratch_bytes,
    AttentionApplyParams, AttentionMatrixParams, AttentionShape, WindowAttentionParams, WindowAttentionShape,
};
use ctadepth_runtime::kernels::reference::softmax::{logit_multiplier, MASK_LOGIT};
use ctadepth_runtime::kernels::x86::attention_layout::{
    attention_apply_avx2_scratch_bytes, attention_matrix_avx2_scratch_bytes, window_attention_avx2_scratch_bytes,
};
use ctadepth_runtime::kernels::{KernelError, OutputRange};
use ctadepth_runtime::quant::Multiplier;
use proptest::prelude::*;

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
}

/// How the int8 codes of a tensor are drawn.
#[derive(Clone, Copy, Debug)]
enum Codes {
    Random,
    AllMin,
    AllMax,
    /// Only -128 and 127.
    Ends,
}

fn codes(rng: &mut Rng, len: usize, how: Codes) -> Vec<i8> {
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
        })
        .collect()
}

fn codes_strategy() -> impl Strategy<Value = Codes> {
    prop_oneof![
        4 => Just(Codes::Random),
        1 => Just(Codes::AllMin),
        1 => Just(Codes::AllMax),
        1 => Just(Codes::Ends),
    ]
}

/// A zero point, the ends of the range often.
fn zero_point() -> impl Strategy<Value = i32> {
    prop_oneof![1 => Just(-128), 1 => Just(127), 1 => Just(0), 3 => -128i32..=127]
}

/// A valid multiplier anywhere in the valid range (and the zero multiplier).
fn multiplier() -> impl Strategy<Value = Multiplier> {
    prop_oneof![
        1 => Just(Multiplier { mantissa: 0, shift: 0 }),
        1 => Just(Multiplier { mantissa: i32::MAX, shift: 30 }),
        1 => Just(Multiplier { mantissa: 1 << 30, shift: -31 }),
        8 => ((1i32 << 30)..=i32::MAX, -31i32..=30).prop_map(|(mantissa, shift)| Multiplier { mantissa, shift }),
    ]
}

/// A multiplier of the size an output requantization of probabilities has (`s_v / (65535 s_out)`
/// for scale ratios 2^-4 .. 2^4), so the outputs are not all clamped.
fn output_multiplier() -> impl Strategy<Value = Multiplier> {
    prop_oneof![
        3 => (-4.0f64..4.0).prop_map(|e| Multiplier::from_real(2f64.powf(e) / 65535.0).unwrap()),
        1 => multiplier(),
    ]
}

/// A logit multiplier of realistic size (`s² · 2^10 / sqrt(d)` for `s` in 2^-7 .. 2^-2), or any.
fn logit_mult(d: usize) -> impl Strategy<Value = Multiplier> {
    prop_oneof![
        3 => (-7.0f64..-2.0).prop_map(move |e| {
            let s = 2f64.powf(e);
            logit_multiplier(1.0 / (d as f64).sqrt(), s, s).unwrap()
        }),
        1 => multiplier(),
    ]
}

/// A valid output clamp (mostly the full range).
fn out_range() -> impl Strategy<Value = OutputRange> {
    prop_oneof![
        3 => Just(OutputRange::FULL),
        1 => (-128i32..=127, -128i32..=127).prop_map(|(a, b)| OutputRange { lo: a.min(b), hi: a.max(b) }),
    ]
}

/// `total` split into consecutive parts at the (sorted, deduplicated) cut points `cuts % (total+1)`;
/// empty parts are kept.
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

/// A scratch buffer of `bytes` bytes starting `offset` bytes into a larger one, filled with
/// garbage (so a kernel that reads scratch it did not write shows).
fn scratch(bytes: usize, offset: usize) -> Vec<u8> {
    vec![0xA5u8; bytes + offset]
}

// ---------------------------------------------------------------------------------------------
// Attention application

/// How the rows of `A` are drawn.
#[derive(Clone, Copy, Debug)]
enum Rows {
    /// Uniform in `[0, 65535]` (may fail the row-sum check for long rows: both must agree).
    Random,
    /// One entry 65535, the others 0.
    Sharp,
    /// Every entry `round(65535 / N)`.
    Flat,
    /// Entries up to `65535 / N · 4`: sums near 1.0.
    Softmaxish,
    /// Every entry 65535.
    Full,
    /// A mix of the above per row.
    Mixed,
}

fn rows_strategy() -> impl Strategy<Value = Rows> {
    prop_oneof![
        2 => Just(Rows::Random),
        1 => Just(Rows::Sharp),
        1 => Just(Rows::Flat),
        2 => Just(Rows::Softmaxish),
        1 => Just(Rows::Full),
        2 => Just(Rows::Mixed),
    ]
}

fn matrix(rng: &mut Rng, n: usize, how: Rows) -> Vec<u16> {
    let mut a = vec![0u16; n * n];
    for (i, row) in a.chunks_exact_mut(n).enumerate() {
        let kind = match how {
            Rows::Mixed => [Rows::Random, Rows::Sharp, Rows::Flat, Rows::Softmaxish][(rng.next() % 4) as usize],
            k => k,
        };
        match kind {
            Rows::Random => row.iter_mut().for_each(|p| *p = rng.next() as u16),
            Rows::Sharp => row[(i * 7 + rng.next() as usize) % n] = 65535,
            Rows::Flat => row.fill(((65535 + n / 2) / n) as u16),
            Rows::Softmaxish => {
                let top = (4 * 65535 / n).min(65535) as i64;
                row.iter_mut().for_each(|p| *p = rng.int(0, top) as u16)
            }
            Rows::Full | Rows::Mixed => row.fill(65535),
        }
    }
    a
}

#[derive(Debug)]
struct ApplyCase {
    shape: AttentionShape,
    params: AttentionApplyParams,
    a: Vec<u16>,
    v: Vec<i8>,
    cuts: Vec<usize>,
    offset: usize,
}

fn apply_case(max_side: usize, max_c: usize) -> impl Strategy<Value = ApplyCase> {
    (
        (1..=max_side, 1..=max_side, 1..=max_c),
        (zero_point(), zero_point(), output_multiplier(), out_range()),
        (rows_strategy(), codes_strategy(), any::<u64>()),
        (prop::collection::vec(any::<usize>(), 0..4), 0usize..32),
    )
        .prop_map(
            |((h, w, c), (zv, zo, m, range), (rows, vcodes, seed), (cuts, offset))| {
                let mut rng = Rng::new(seed);
                let shape = AttentionShape::new(h, w, c);
                let n = h * w;
                ApplyCase {
                    shape,
                    params: AttentionApplyParams {
                        v_zero_point: zv,
                        output_zero_point: zo,
                        output_multiplier: m,
                        range,
                    },
                    a: matrix(&mut rng, n, rows),
                    v: codes(&mut rng, n * c, vcodes),
                    cuts,
                    offset,
                }
            },
        )
}

/// The reference's full output (or error), and the NEON kernel's concatenated parts (on
/// misaligned scratch full of garbage), which must equal it.
fn check_apply(case: &ApplyCase) {
    let (shape, p) = (&case.shape, &case.params);
    let n = shape.height * shape.width;
    let c = shape.channels;
    let mut full = vec![0i8; n * c];
    let want = attention_apply_s8(shape, p, &case.a, &case.v, &mut full, &mut scratch(0, 0));
    for part in parts(n, &case.cuts) {
        let mut out = vec![0x55i8; part.len() * c];
        let mut s = scratch(attention_apply_avx2_scratch_bytes(shape), case.offset);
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

/// A part agrees with the full call: the same bytes where the full call succeeded, and where it
/// failed on a row sum, the same error when the part holds that row (the part checks only its
/// rows, so a part before the failing row succeeds: then its bytes must match a call on the part
/// alone, which is what `full` cannot give; those parts are only required to succeed).
fn check_part<T: PartialEq + core::fmt::Debug + Copy>(
    want: &Result<(), KernelError>,
    got: &Result<(), KernelError>,
    full: &[T],
    out: &[T],
    part: &Range<usize>,
    width: usize,
    what: &str,
) {
    match want {
        Ok(()) => {
            assert_eq!(got, &Ok(()), "{what}: part {part:?}");
            assert_eq!(
                out,
                &full[part.start * width..part.end * width],
                "{what}: part {part:?}"
            );
        }
        Err(KernelError::RowSumOverflow { row }) => {
            if part.contains(row) {
                // The first failing row in the part is at or before `row`, and `row` is the first
                // failing row of all.
                assert_eq!(got, want, "{what}: part {part:?}");
            } else if let Err(e) = got {
                assert!(
                    matches!(e, KernelError::RowSumOverflow { row: r } if part.contains(r) && r > row),
                    "{what}: part {part:?}: {e:?}"
                );
            }
        }
        Err(e) => assert_eq!(got, &Err(*e), "{what}: part {part:?}"),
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
    let mut s = scratch(attention_apply_avx2_scratch_bytes(&shape), 0);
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

#[derive(Debug)]
struct MatrixCase {
    shape: AttentionShape,
    params: AttentionMatrixParams,
    q: Vec<i8>,
    k: Vec<i8>,
    cuts: Vec<usize>,
    offset: usize,
}

fn matrix_case(max_side: usize, max_d: usize) -> impl Strategy<Value = MatrixCase> {
    ((1..=max_side, 1..=max_side, 1..=max_d), any::<u64>())
        .prop_flat_map(|((h, w, d), seed)| {
            (
                Just((h, w, d, seed)),
                (zero_point(), zero_point(), logit_mult(d)),
                (codes_strategy(), codes_strategy()),
                (prop::collection::vec(any::<usize>(), 0..4), 0usize..32),
            )
        })
        .prop_map(|((h, w, d, seed), (zq, zk, m), (cq, ck), (cuts, offset))| {
            let mut rng = Rng::new(seed);
            let n = h * w;
            MatrixCase {
                shape: AttentionShape::new(h, w, d),
                params: AttentionMatrixParams {
                    q_zero_point: zq,
                    k_zero_point: zk,
                    logit_multiplier: m,
                },
                q: codes(&mut rng, n * d, cq),
                k: codes(&mut rng, n * d, ck),
                cuts,
                offset,
            }
        })
}

/// The reference's full matrix, and the NEON (and, with the dot product, the dot-product) kernel's
/// concatenated parts, which must equal it.
fn check_matrix(case: &MatrixCase, dot: Option<Dotprod>) {
    let shape = &case.shape;
    let p = &case.params;
    let n = shape.height * shape.width;
    let mut full = vec![0u16; n * n];
    let mut s = scratch(attention_matrix_scratch_bytes(shape), 0);
    attention_matrix_s8(shape, p, &case.q, &case.k, &mut full, &mut s).unwrap();
    for part in parts(n, &case.cuts) {
        let want = &full[part.start * n..part.end * n];
        let mut s = scratch(attention_matrix_avx2_scratch_bytes(shape), case.offset);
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
            let mut s = scratch(attention_matrix_avx2_scratch_bytes(shape), case.offset);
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
            let mut s = scratch(attention_matrix_avx2_scratch_bytes(&shape), 0);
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

#[derive(Debug)]
struct WindowCase {
    shape: WindowAttentionShape,
    bias: Vec<i32>,
    zq: i32,
    zv: i32,
    zo: i32,
    m_logit: Multiplier,
    m_out: Multiplier,
    mask: i32,
    range: OutputRange,
    qk: Vec<i8>,
    v: Vec<i8>,
    cuts: Vec<usize>,
    offset: usize,
}

impl WindowCase {
    fn params(&self) -> WindowAttentionParams<'_> {
        WindowAttentionParams {
            bias: &self.bias,
            qk_zero_point: self.zq,
            v_zero_point: self.zv,
            output_zero_point: self.zo,
            logit_multiplier: self.m_logit,
            output_multiplier: self.m_out,
            mask_logit: self.mask,
            range: self.range,
        }
    }
}

fn window_case() -> impl Strategy<Value = WindowCase> {
    window_case_w(prop_oneof![Just(1usize), Just(2), Just(3), Just(7)])
}

/// A window case with the window size drawn from `ws`.
fn window_case_w(ws: impl Strategy<Value = usize>) -> impl Strategy<Value = WindowCase> {
    (
        ws,
        (1usize..=3, 1usize..=3),
        (1usize..=4, 1usize..=12),
        0u8..3,
        any::<u64>(),
    )
        .prop_flat_map(|(w, (gh, gw), (heads, hd), shift_kind, seed)| {
            let shift = match shift_kind {
                0 => 0,
                1 => w / 2,
                _ => (seed as usize >> 7) % w,
            };
            (
                Just((WindowAttentionShape::new(gh * w, gw * w, heads * hd, heads, w).with_shift(shift), seed)),
                (zero_point(), zero_point(), zero_point(), out_range()),
                (logit_mult(hd), output_multiplier()),
                (
                    prop_oneof![3 => Just(MASK_LOGIT), 1 => Just(0), 1 => Just(i32::MIN), 1 => Just(i32::MAX), 1 => any::<i32>()],
                    0u8..4,
                ),
                (codes_strategy(), codes_strategy()),
                (prop::collection::vec(any::<usize>(), 0..4), 0usize..32),
            )
        })
        .prop_map(
            |((shape, seed), (zq, zv, zo, range), (m_logit, m_out), (mask, bias_kind), (cq, cv), (cuts, offset))| {
                let mut rng = Rng::new(seed);
                let pixels = shape.height * shape.width;
                let bias = (0..shape.bias_len().unwrap())
                    .map(|_| match bias_kind {
                        0 => 0,
                        1 => rng.int(-3000, 3000) as i32,
                        2 => rng.next() as i32,
                        _ => [i32::MIN, i32::MAX, 0, -5000][(rng.next() % 4) as usize],
                    })
                    .collect();
                WindowCase {
                    shape,
                    bias,
                    zq,
                    zv,
                    zo,
                    m_logit,
                    m_out,
                    mask,
                    range,
                    qk: codes(&mut rng, pixels * 2 * shape.channels, cq),
                    v: codes(&mut rng, pixels * shape.channels, cv),
                    cuts,
                    offset,
                }
            },
        )
}

/// The reference's full output, and the NEON kernel's concatenated parts, which must equal it.
fn check_window(case: &WindowCase) {
    let shape = &case.shape;
    let p = case.params();
    let row = shape.width * shape.channels;
    let mut full = vec![0i8; shape.height * row];
    let mut s = scratch(window_attention_scratch_bytes(shape), 0);
    window_attention_s8(shape, &p, &case.qk, &case.v, &mut full, &mut s).unwrap();
    for part in parts(shape.height, &case.cuts) {
        let mut out = vec![0x55i8; part.len() * row];
        let mut s = scratch(window_attention_avx2_scratch_bytes(shape), case.offset);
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
    let mut rng = Rng::new(0x1234_5678);
    let (h, w) = (12, 36);
    let n = h * w;
    let (d, c) = (32, 128);
    let q = codes(&mut rng, n * d, Codes::Random);
    let k = codes(&mut rng, n * d, Codes::Random);
    let v = codes(&mut rng, n * c, Codes::Random);
    let mshape = AttentionShape::new(h, w, d);
    let mp = AttentionMatrixParams {
        q_zero_point: 3,
        k_zero_point: -7,
        logit_multiplier: logit_multiplier(1.0 / (d as f64).sqrt(), 0.05, 0.05).unwrap(),
    };
    let mut a = vec![0u16; n * n];
    let mut s = scratch(attention_matrix_scratch_bytes(&mshape), 0);
    attention_matrix_s8(&mshape, &mp, &q, &k, &mut a, &mut s).unwrap();
    let ashape = AttentionShape::new(h, w, c);
    let ap = AttentionApplyParams {
        v_zero_point: -2,
        output_zero_point: 5,
        output_multiplier: Multiplier::from_real(1.3 / 65535.0).unwrap(),
        range: OutputRange::FULL,
    };
    let mut out = vec![0i8; n * c];
    attention_apply_s8(&ashape, &ap, &a, &v, &mut out, &mut []).unwrap();

    let mut s = scratch(attention_matrix_avx2_scratch_bytes(&mshape), 0);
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
    let mut s = scratch(attention_apply_avx2_scratch_bytes(&ashape), 0);
    attention_apply_s8_rows_neon(neon(), &ashape, &ap, &a, &v, 0..217, top, &mut s).unwrap();
    attention_apply_s8_rows_neon(neon(), &ashape, &ap, &a, &v, 217..n, bottom, &mut s).unwrap();
    assert_eq!(out, out2);
}

/// Window attention of the network (w = 7, shift 3, hd = 32, 4 heads) on a 28 × 42 map, in two
/// parts split inside a window row.
#[test]
fn network_sized_window() {
    let mut rng = Rng::new(0x9abc_def0);
    let (w, heads, hd) = (7, 4, 32);
    let e = heads * hd;
    for shift in [0, 3] {
        let shape = WindowAttentionShape::new(28, 42, e, heads, w).with_shift(shift);
        let pixels = 28 * 42;
        let qk = codes(&mut rng, pixels * 2 * e, Codes::Random);
        let v = codes(&mut rng, pixels * e, Codes::Random);
        let bias: Vec<i32> = (0..shape.bias_len().unwrap())
            .map(|_| rng.int(-2000, 2000) as i32)
            .collect();
        let p = WindowAttentionParams {
            bias: &bias,
            qk_zero_point: -1,
            v_zero_point: 4,
            output_zero_point: -3,
            logit_multiplier: logit_multiplier(1.0 / (hd as f64).sqrt(), 0.04, 0.04).unwrap(),
            output_multiplier: Multiplier::from_real(0.8 / 65535.0).unwrap(),
            mask_logit: MASK_LOGIT,
            range: OutputRange::FULL,
        };
        let mut out = vec![0i8; pixels * e];
        let mut s = scratch(window_attention_scratch_bytes(&shape), 0);
        window_attention_s8(&shape, &p, &qk, &v, &mut out, &mut s).unwrap();
        let mut out2 = vec![0i8; pixels * e];
        let (top, bottom) = out2.split_at_mut(10 * 42 * e);
        let mut s = scratch(window_attention_avx2_scratch_bytes(&shape), 0);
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
    let shape = AttentionShape::new(3, 5, 4);
    let n = 15;
    let a = vec![100u16; n * n];
    let v = vec![1i8; n * 4];
    let ap = AttentionApplyParams {
        v_zero_point: 0,
        output_zero_point: 0,
        output_multiplier: Multiplier::from_real(1.0 / 65535.0).unwrap(),
        range: OutputRange::FULL,
    };
    let mp = AttentionMatrixParams {
        q_zero_point: 0,
        k_zero_point: 0,
        logit_multiplier: Multiplier::from_real(0.01).unwrap(),
    };
    let part_err = |start, end, total| Err(KernelError::PartRange { start, end, total });
    let mut out = vec![9i8; 4 * 4];
    let mut am = vec![9u16; 2 * n];

    // Application.
    let mut s = scratch(attention_apply_avx2_scratch_bytes(&shape), 0);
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
    let need = attention_apply_avx2_scratch_bytes(&shape);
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
            let need = attention_matrix_avx2_scratch_bytes(&sh);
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
    let wshape = WindowAttentionShape::new(4, 4, 4, 2, 2).with_shift(1);
    let bias = vec![0i32; wshape.bias_len().unwrap()];
    let wp = WindowAttentionParams {
        bias: &bias,
        qk_zero_point: 0,
        v_zero_point: 0,
        output_zero_point: 0,
        logit_multiplier: Multiplier::from_real(0.01).unwrap(),
        output_multiplier: Multiplier::from_real(1.0 / 65535.0).unwrap(),
        mask_logit: MASK_LOGIT,
        range: OutputRange::FULL,
    };
    let wqk = vec![1i8; 16 * 8];
    let wv = vec![1i8; 16 * 4];
    let mut wout = vec![9i8; 16 * 2];
    let need = window_attention_avx2_scratch_bytes(&wshape);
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
