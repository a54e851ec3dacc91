//! The cases of `tests/paths/attention.rs` (the `attention_matrix`, `attention_apply` and
//! `window_attention` part kernels): the case structs and their proptest strategies, the scratch
//! each path needs, the reference's full calls on a case and on the network-sized and error
//! inputs, and the checks of every path's row ranges against the reference's full output.

use core::ops::Range;

use ctadepth_runtime::kernels::path::Kernels;
use ctadepth_runtime::kernels::reference::attention::{
    attention_apply_s8, attention_apply_scratch_bytes, attention_matrix_s8, attention_matrix_scratch_bytes,
    window_attention_s8, window_attention_scratch_bytes, AttentionApplyParams, AttentionMatrixParams, AttentionShape,
    WindowAttentionParams, WindowAttentionShape,
};
use ctadepth_runtime::kernels::reference::softmax::{logit_multiplier, MASK_LOGIT};
use ctadepth_runtime::kernels::scratch::{
    attention_apply_packed_bytes, attention_matrix_packed_bytes, window_attention_packed_bytes,
};
use ctadepth_runtime::kernels::{KernelError, OutputRange};
use ctadepth_runtime::quant::Multiplier;
use proptest::prelude::*;

use super::paths::parts;
use super::rng::{any_multiplier, codes_strategy, cuts, out_range, zero_point, Codes, Rng};

// ---------------------------------------------------------------------------------------------
// Helpers

/// The scratch bytes a path's attention-matrix part needs: the reference's, or the packed (SIMD)
/// layout's.
pub fn matrix_need(k: Kernels, shape: &AttentionShape) -> usize {
    if k.is_reference() {
        attention_matrix_scratch_bytes(shape)
    } else {
        attention_matrix_packed_bytes(shape)
    }
}

/// The scratch bytes a path's attention-application part needs.
pub fn apply_need(k: Kernels, shape: &AttentionShape) -> usize {
    if k.is_reference() {
        attention_apply_scratch_bytes(shape)
    } else {
        attention_apply_packed_bytes(shape)
    }
}

/// The scratch bytes a path's window-attention part needs.
pub fn window_need(k: Kernels, shape: &WindowAttentionShape) -> usize {
    if k.is_reference() {
        window_attention_scratch_bytes(shape)
    } else {
        window_attention_packed_bytes(shape)
    }
}

/// A scratch buffer of `bytes` bytes starting `offset` bytes into a larger one, filled with
/// garbage (so a kernel that reads scratch it did not write shows).
pub fn scratch(bytes: usize, offset: usize) -> Vec<u8> {
    vec![0xA5u8; bytes + offset]
}

/// A multiplier of the size an output requantization of probabilities has (`s_v / (65535 s_out)`
/// for scale ratios 2^-4 .. 2^4), so the outputs are not all clamped.
pub fn output_multiplier() -> impl Strategy<Value = Multiplier> {
    prop_oneof![
        3 => (-4.0f64..4.0).prop_map(|e| Multiplier::from_real(2f64.powf(e) / 65535.0).unwrap()),
        1 => any_multiplier(),
    ]
}

/// A logit multiplier of realistic size (`s² · 2^10 / sqrt(d)` for `s` in 2^-7 .. 2^-2), or any.
pub fn logit_mult(d: usize) -> impl Strategy<Value = Multiplier> {
    prop_oneof![
        3 => (-7.0f64..-2.0).prop_map(move |e| {
            let s = 2f64.powf(e);
            logit_multiplier(1.0 / (d as f64).sqrt(), s, s).unwrap()
        }),
        1 => any_multiplier(),
    ]
}

// ---------------------------------------------------------------------------------------------
// Attention application

/// How the rows of `A` are drawn.
#[derive(Clone, Copy, Debug)]
pub enum Rows {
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

pub fn rows_strategy() -> impl Strategy<Value = Rows> {
    prop_oneof![
        2 => Just(Rows::Random),
        1 => Just(Rows::Sharp),
        1 => Just(Rows::Flat),
        2 => Just(Rows::Softmaxish),
        1 => Just(Rows::Full),
        2 => Just(Rows::Mixed),
    ]
}

pub fn matrix(rng: &mut Rng, n: usize, how: Rows) -> Vec<u16> {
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
pub struct ApplyCase {
    pub shape: AttentionShape,
    pub params: AttentionApplyParams,
    pub a: Vec<u16>,
    pub v: Vec<i8>,
    pub cuts: Vec<usize>,
    pub offset: usize,
}

pub fn apply_case(max_side: usize, max_c: usize) -> impl Strategy<Value = ApplyCase> {
    (
        (1..=max_side, 1..=max_side, 1..=max_c),
        (zero_point(), zero_point(), output_multiplier(), out_range()),
        (rows_strategy(), codes_strategy(&[]), any::<u64>()),
        (cuts(), 0usize..32),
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
                    v: rng.codes8(n * c, vcodes),
                    cuts,
                    offset,
                }
            },
        )
}

/// A part agrees with the full call: the same bytes where the full call succeeded, and where it
/// failed on a row sum, the same error when the part holds that row (the part checks only its
/// rows, so a part before the failing row succeeds: then its bytes must match a call on the part
/// alone, which is what `full` cannot give; those parts are only required to succeed).
pub fn check_part<T: PartialEq + core::fmt::Debug + Copy>(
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

// ---------------------------------------------------------------------------------------------
// Attention matrix

#[derive(Debug)]
pub struct MatrixCase {
    pub shape: AttentionShape,
    pub params: AttentionMatrixParams,
    pub q: Vec<i8>,
    pub k: Vec<i8>,
    pub cuts: Vec<usize>,
    pub offset: usize,
}

pub fn matrix_case(max_side: usize, max_d: usize) -> impl Strategy<Value = MatrixCase> {
    ((1..=max_side, 1..=max_side, 1..=max_d), any::<u64>())
        .prop_flat_map(|((h, w, d), seed)| {
            (
                Just((h, w, d, seed)),
                (zero_point(), zero_point(), logit_mult(d)),
                (codes_strategy(&[]), codes_strategy(&[])),
                (cuts(), 0usize..32),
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
                q: rng.codes8(n * d, cq),
                k: rng.codes8(n * d, ck),
                cuts,
                offset,
            }
        })
}
// ---------------------------------------------------------------------------------------------
// Window attention

#[derive(Debug)]
pub struct WindowCase {
    pub shape: WindowAttentionShape,
    pub bias: Vec<i32>,
    pub zq: i32,
    pub zv: i32,
    pub zo: i32,
    pub m_logit: Multiplier,
    pub m_out: Multiplier,
    pub mask: i32,
    pub range: OutputRange,
    pub qk: Vec<i8>,
    pub v: Vec<i8>,
    pub cuts: Vec<usize>,
    pub offset: usize,
}

impl WindowCase {
    pub fn params(&self) -> WindowAttentionParams<'_> {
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

pub fn window_case() -> impl Strategy<Value = WindowCase> {
    window_case_w(prop_oneof![Just(1usize), Just(2), Just(3), Just(7)])
}

/// A window case with the window size drawn from `ws`.
pub fn window_case_w(ws: impl Strategy<Value = usize>) -> impl Strategy<Value = WindowCase> {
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
                (codes_strategy(&[]), codes_strategy(&[])),
                (cuts(), 0usize..32),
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
                    qk: rng.codes8(pixels * 2 * shape.channels, cq),
                    v: rng.codes8(pixels * shape.channels, cv),
                    cuts,
                    offset,
                }
            },
        )
}

// ---------------------------------------------------------------------------------------------
// Reference runs of the random cases

/// The reference's full output of an application case, and its result (a long row may fail the
/// row-sum check).
pub fn apply_reference(case: &ApplyCase) -> (Result<(), KernelError>, Vec<i8>) {
    let (shape, p) = (&case.shape, &case.params);
    let mut full = vec![0i8; shape.height * shape.width * shape.channels];
    let want = attention_apply_s8(shape, p, &case.a, &case.v, &mut full, &mut scratch(0, 0));
    (want, full)
}

/// The reference's full matrix of a case.
pub fn matrix_reference(case: &MatrixCase) -> Vec<u16> {
    let (shape, p) = (&case.shape, &case.params);
    let n = shape.height * shape.width;
    let mut full = vec![0u16; n * n];
    let mut s = scratch(attention_matrix_scratch_bytes(shape), 0);
    attention_matrix_s8(shape, p, &case.q, &case.k, &mut full, &mut s).unwrap();
    full
}

/// The reference's full output of a window case.
pub fn window_reference(case: &WindowCase) -> Vec<i8> {
    let shape = &case.shape;
    let mut full = vec![0i8; shape.height * shape.width * shape.channels];
    let mut s = scratch(window_attention_scratch_bytes(shape), 0);
    window_attention_s8(shape, &case.params(), &case.qk, &case.v, &mut full, &mut s).unwrap();
    full
}

// ---------------------------------------------------------------------------------------------
// Every path against the reference

/// Every path's application parts (on misaligned scratch full of garbage) against the
/// reference's full output or error; a failing part writes nothing.
pub fn check_apply(case: &ApplyCase, paths: &[Kernels]) {
    let (shape, p) = (&case.shape, &case.params);
    let c = shape.channels;
    let (want, full) = apply_reference(case);
    for part in parts(shape.height * shape.width, &case.cuts) {
        for &k in paths {
            let mut out = vec![0x55i8; part.len() * c];
            let mut s = scratch(apply_need(k, shape), case.offset);
            let apply = k.table().attention_apply;
            let got = apply(
                shape,
                p,
                &case.a,
                &case.v,
                part.clone(),
                &mut out,
                &mut s[case.offset..],
            );
            check_part(&want, &got, &full, &out, &part, c, k.name());
            if got.is_err() {
                assert!(
                    out.iter().all(|&x| x == 0x55),
                    "{} wrote before failing, part {part:?}",
                    k.name()
                );
            }
        }
    }
}

/// Every path's matrix parts (on misaligned scratch full of garbage) against the reference's full
/// matrix.
pub fn check_matrix(case: &MatrixCase, paths: &[Kernels]) {
    let (shape, p) = (&case.shape, &case.params);
    let n = shape.height * shape.width;
    let full = matrix_reference(case);
    for part in parts(n, &case.cuts) {
        for &k in paths {
            let mut out = vec![0x5555u16; part.len() * n];
            let mut s = scratch(matrix_need(k, shape), case.offset);
            let matrix = k.table().attention_matrix;
            matrix(
                shape,
                p,
                &case.q,
                &case.k,
                part.clone(),
                &mut out,
                &mut s[case.offset..],
            )
            .unwrap();
            assert_eq!(out, &full[part.start * n..part.end * n], "{}, part {part:?}", k.name());
        }
    }
}

/// Every path's window-attention parts (on misaligned scratch full of garbage) against the
/// reference's full output.
pub fn check_window(case: &WindowCase, paths: &[Kernels]) {
    let shape = &case.shape;
    let p = case.params();
    let row = shape.width * shape.channels;
    let full = window_reference(case);
    for part in parts(shape.height, &case.cuts) {
        for &k in paths {
            let mut out = vec![0x55i8; part.len() * row];
            let mut s = scratch(window_need(k, shape), case.offset);
            let window = k.table().window_attention;
            window(
                shape,
                &p,
                &case.qk,
                &case.v,
                part.clone(),
                &mut out,
                &mut s[case.offset..],
            )
            .unwrap();
            assert_eq!(
                out,
                &full[part.start * row..part.end * row],
                "{}, part {part:?}",
                k.name()
            );
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Network-sized inputs (deterministic)

/// The CTA shapes of the tiny preset's 1/8 level (N = 12 · 36 = 432, C = 128, d = 32): the
/// inputs, and the reference's attention matrix `a` and application output `out`.
pub struct NetworkCta {
    pub n: usize,
    pub c: usize,
    pub q: Vec<i8>,
    pub k: Vec<i8>,
    pub v: Vec<i8>,
    pub mshape: AttentionShape,
    pub mp: AttentionMatrixParams,
    pub ashape: AttentionShape,
    pub ap: AttentionApplyParams,
    pub a: Vec<u16>,
    pub out: Vec<i8>,
}

pub fn network_cta() -> NetworkCta {
    let mut rng = Rng::new(0x1234_5678);
    let (h, w) = (12, 36);
    let n = h * w;
    let (d, c) = (32, 128);
    let q = rng.codes8(n * d, Codes::Random);
    let k = rng.codes8(n * d, Codes::Random);
    let v = rng.codes8(n * c, Codes::Random);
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
    NetworkCta {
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
    }
}

/// The seed of the network-sized window inputs (one `Rng` draws the inputs of every shift).
pub const NETWORK_WINDOW_SEED: u64 = 0x9abc_def0;
/// The network's window attention: window, heads, head dimension; the map is 28 × 42.
pub const NETWORK_WINDOW: (usize, usize, usize) = (7, 4, 32);

/// One shift of the network-sized window attention: the inputs (drawn from `rng`) and the
/// reference's output `out`.
pub struct NetworkWindow {
    pub shape: WindowAttentionShape,
    pub pixels: usize,
    pub qk: Vec<i8>,
    pub v: Vec<i8>,
    pub bias: Vec<i32>,
    pub out: Vec<i8>,
}

/// The parameters of the network-sized window attention (`hd` the head dimension).
pub fn network_window_params(bias: &[i32], hd: usize) -> WindowAttentionParams<'_> {
    WindowAttentionParams {
        bias,
        qk_zero_point: -1,
        v_zero_point: 4,
        output_zero_point: -3,
        logit_multiplier: logit_multiplier(1.0 / (hd as f64).sqrt(), 0.04, 0.04).unwrap(),
        output_multiplier: Multiplier::from_real(0.8 / 65535.0).unwrap(),
        mask_logit: MASK_LOGIT,
        range: OutputRange::FULL,
    }
}

pub fn network_window(rng: &mut Rng, shift: usize) -> NetworkWindow {
    let (w, heads, hd) = NETWORK_WINDOW;
    let e = heads * hd;
    let shape = WindowAttentionShape::new(28, 42, e, heads, w).with_shift(shift);
    let pixels = 28 * 42;
    let qk = rng.codes8(pixels * 2 * e, Codes::Random);
    let v = rng.codes8(pixels * e, Codes::Random);
    let bias: Vec<i32> = (0..shape.bias_len().unwrap())
        .map(|_| rng.int(-2000, 2000) as i32)
        .collect();
    let p = network_window_params(&bias, hd);
    let mut out = vec![0i8; pixels * e];
    let mut s = scratch(window_attention_scratch_bytes(&shape), 0);
    window_attention_s8(&shape, &p, &qk, &v, &mut out, &mut s).unwrap();
    NetworkWindow {
        shape,
        pixels,
        qk,
        v,
        bias,
        out,
    }
}

// ---------------------------------------------------------------------------------------------
// Error inputs

/// The valid inputs the error tests spoil: an application and a matrix on a 3 × 5 × 4 shape, and
/// a shifted window attention on a 4 × 4 map (window 2, 2 heads of 2 channels).
pub struct ErrorInputs {
    pub shape: AttentionShape,
    pub n: usize,
    pub a: Vec<u16>,
    pub v: Vec<i8>,
    pub ap: AttentionApplyParams,
    pub mp: AttentionMatrixParams,
    pub wshape: WindowAttentionShape,
    pub bias: Vec<i32>,
    pub wqk: Vec<i8>,
    pub wv: Vec<i8>,
}

pub fn error_inputs() -> ErrorInputs {
    let shape = AttentionShape::new(3, 5, 4);
    let n = 15;
    let wshape = WindowAttentionShape::new(4, 4, 4, 2, 2).with_shift(1);
    ErrorInputs {
        shape,
        n,
        a: vec![100u16; n * n],
        v: vec![1i8; n * 4],
        ap: AttentionApplyParams {
            v_zero_point: 0,
            output_zero_point: 0,
            output_multiplier: Multiplier::from_real(1.0 / 65535.0).unwrap(),
            range: OutputRange::FULL,
        },
        mp: AttentionMatrixParams {
            q_zero_point: 0,
            k_zero_point: 0,
            logit_multiplier: Multiplier::from_real(0.01).unwrap(),
        },
        wshape,
        bias: vec![0i32; wshape.bias_len().unwrap()],
        wqk: vec![1i8; 16 * 8],
        wv: vec![1i8; 16 * 4],
    }
}

/// The valid window parameters of the error inputs.
pub fn error_window_params(bias: &[i32]) -> WindowAttentionParams<'_> {
    WindowAttentionParams {
        bias,
        qk_zero_point: 0,
        v_zero_point: 0,
        output_zero_point: 0,
        logit_multiplier: Multiplier::from_real(0.01).unwrap(),
        output_multiplier: Multiplier::from_real(1.0 / 65535.0).unwrap(),
        mask_logit: MASK_LOGIT,
        range: OutputRange::FULL,
    }
}
