//! The cases of `tests/paths/elementwise.rs` (the `add_s8`, `requantize_s8_s8`,
//! `requantize_s16_s8`, `lut_s8`, `lut_s8_to_s16`, `mul_q15`, `add_s16` and `gru_update_q15` part
//! kernels): the cases, their strategies, and the checks of every path's parts against the
//! reference's full call, byte for byte; the faults of a call (shared with
//! `tests/paths/movement.rs`).

use core::ops::Range;

use ctadepth_runtime::kernels::path::Kernels;
use ctadepth_runtime::kernels::reference::add::{add_s8, AddParams};
use ctadepth_runtime::kernels::reference::gru::{
    add_s16, gru_update_q15, lut_s8_to_s16, mul_q15, AddS16Params, Q15_SCALE,
};
use ctadepth_runtime::kernels::reference::lut::lut_s8;
use ctadepth_runtime::kernels::reference::movement::{
    requantize_s16_s8, requantize_s8_s8, RequantS16S8Params, RequantS8Params,
};
use ctadepth_runtime::kernels::table::PartResult;
use ctadepth_runtime::kernels::{ElementwiseShape, KernelError, OutputRange};
use ctadepth_runtime::quant::Multiplier;
use proptest::prelude::*;

use super::paths::{check_paths, same_faults};
use super::rng::{any_multiplier, codes_strategy, cuts, out_range, real_multiplier, zero_point, Codes, Rng};

// ---------------------------------------------------------------------------------------------
// Cases

/// An element count: tiny, around the vector widths, and a few longer ones.
pub fn length() -> impl Strategy<Value = usize> {
    prop_oneof![
        1 => Just(1usize),
        1 => prop::sample::select(vec![2usize, 7, 8, 15, 16, 17, 31, 32, 33, 63, 64, 65, 95, 96, 97]),
        4 => 1usize..200,
        1 => 200usize..2100,
    ]
}

/// A real scale, log-uniform over `[2^-14, 2^4)`.
pub fn scale() -> impl Strategy<Value = f64> {
    (-14.0f64..4.0).prop_map(|e| 2f64.powf(e))
}

/// One random elementwise problem: the inputs' seed and codes, the length and the cut points.
#[derive(Clone, Debug)]
pub struct Case {
    pub seed: u64,
    pub len: usize,
    pub cuts: Vec<usize>,
    pub codes: [Codes; 3],
}

pub fn case() -> impl Strategy<Value = Case> {
    let codes = || codes_strategy(&[Codes::Small]);
    (any::<u64>(), length(), cuts(), [codes(), codes(), codes()]).prop_map(|(seed, len, cuts, codes)| Case {
        seed,
        len,
        cuts,
        codes,
    })
}

impl Case {
    pub fn shape(&self) -> ElementwiseShape {
        ElementwiseShape::new(self.len)
    }
    pub fn inputs8(&self, n: usize) -> Vec<Vec<i8>> {
        let mut rng = Rng::new(self.seed);
        (0..n).map(|k| rng.codes8(self.len, self.codes[k])).collect()
    }
    pub fn inputs16(&self, n: usize) -> Vec<Vec<i16>> {
        let mut rng = Rng::new(self.seed);
        (0..n).map(|k| rng.codes16(self.len, self.codes[k])).collect()
    }
}

/// The reference's full call `full(out)` on `case`, then every path's part `part(path, range,
/// out)` over the case's parts and over the whole range, against it.
fn check<T: Copy + Default + PartialEq + core::fmt::Debug>(
    what: &str,
    case: &Case,
    paths: &[Kernels],
    full: impl FnOnce(&mut [T]) -> PartResult,
    part: impl Fn(Kernels, Range<usize>, &mut [T]) -> PartResult,
) {
    let mut want = vec![T::default(); case.len];
    full(&mut want).unwrap();
    check_paths(what, paths, (case.len, 1), &[&case.cuts, &[]], &want, part);
}

/// A parameter set of `add_s8`: from real scales (the converter's path) or raw fields anywhere in
/// the valid ranges.
pub fn add_params() -> impl Strategy<Value = AddParams> {
    let from_scales = (
        (scale(), zero_point()),
        (scale(), zero_point()),
        (scale(), zero_point()),
        out_range(),
    )
        .prop_filter_map("output multiplier too large", |((sa, za), (sb, zb), (so, zo), r)| {
            AddParams::from_scales(sa, za, sb, zb, so, zo).ok().map(|p| {
                p.with_range(if r == OutputRange::FULL {
                    r
                } else {
                    OutputRange::relu(zo)
                })
            })
        });
    let input_multiplier = prop_oneof![
        1 => Just(Multiplier { mantissa: 0, shift: 0 }),
        1 => Just(Multiplier { mantissa: i32::MAX, shift: 0 }),
        4 => ((1i32 << 30)..=i32::MAX, -31i32..=0).prop_map(|(mantissa, shift)| Multiplier { mantissa, shift }),
    ];
    let raw = (
        (zero_point(), zero_point(), zero_point()),
        0i32..=22,
        input_multiplier.clone(),
        input_multiplier,
        any_multiplier(),
        out_range(),
    )
        .prop_map(|((za, zb, zo), left_shift, ma, mb, mo, range)| AddParams {
            input_zero_point: za,
            input_b_zero_point: zb,
            output_zero_point: zo,
            left_shift,
            input_multiplier: ma,
            input_b_multiplier: mb,
            output_multiplier: mo,
            range,
        });
    prop_oneof![3 => from_scales, 2 => raw]
}

pub fn check_add_s8(case: &Case, p: &AddParams, paths: &[Kernels]) {
    let (s, ins) = (case.shape(), case.inputs8(2));
    let (a, b) = (&ins[0], &ins[1]);
    check(
        "add_s8",
        case,
        paths,
        |o| add_s8(&s, p, a, b, o, &mut []),
        |k, r, o| (k.table().add_s8)(&s, p, a, b, r, o, &mut []),
    );
}

pub fn requant_s8_params() -> impl Strategy<Value = RequantS8Params> {
    (
        zero_point(),
        zero_point(),
        prop_oneof![2 => real_multiplier(-6.0, 6.0), 1 => any_multiplier()],
    )
        .prop_map(|(zi, zo, m)| RequantS8Params {
            input_zero_point: zi,
            output_zero_point: zo,
            multiplier: m,
        })
}

pub fn check_requant_s8(case: &Case, p: &RequantS8Params, paths: &[Kernels]) {
    let (s, x) = (case.shape(), &case.inputs8(1)[0]);
    check(
        "requantize_s8_s8",
        case,
        paths,
        |o| requantize_s8_s8(&s, p, x, o, &mut []),
        |k, r, o| (k.table().requantize_s8_s8)(&s, p, x, r, o, &mut []),
    );
}

pub fn requant_s16_params() -> impl Strategy<Value = RequantS16S8Params> {
    (
        zero_point(),
        prop_oneof![
            2 => (-14.0f64..4.0).prop_map(|e| RequantS16S8Params::from_scales(Q15_SCALE, 2f64.powf(e), 0).unwrap().multiplier),
            1 => any_multiplier(),
        ],
    )
        .prop_map(|(zo, m)| RequantS16S8Params {
            output_zero_point: zo,
            multiplier: m,
        })
}

pub fn check_requant_s16(case: &Case, p: &RequantS16S8Params, paths: &[Kernels]) {
    let (s, x) = (case.shape(), &case.inputs16(1)[0]);
    check(
        "requantize_s16_s8",
        case,
        paths,
        |o| requantize_s16_s8(&s, p, x, o, &mut []),
        |k, r, o| (k.table().requantize_s16_s8)(&s, p, x, r, o, &mut []),
    );
}

pub fn table8(seed: u64) -> [i8; 256] {
    let mut rng = Rng::new(seed ^ 0x5555);
    core::array::from_fn(|_| rng.int(-128, 127) as i8)
}

pub fn table16(seed: u64) -> [i16; 256] {
    let mut rng = Rng::new(seed ^ 0x7777);
    let how = [Codes::Random, Codes::Ends, Codes::Small][(seed % 3) as usize];
    let t = rng.codes16(256, how);
    core::array::from_fn(|i| t[i])
}

/// Both lookup tables (int8 → int8 and int8 → int16, from the case's seed) on the case's first
/// input.
pub fn check_luts(case: &Case, paths: &[Kernels]) {
    check_luts_on(case, &case.inputs8(1)[0], paths);
}

/// Both lookup tables of `case` on the input `x` (of `case.len` codes).
fn check_luts_on(case: &Case, x: &[i8], paths: &[Kernels]) {
    let s = case.shape();
    let (t8, t16) = (table8(case.seed), table16(case.seed));
    check(
        "lut_s8",
        case,
        paths,
        |o| lut_s8(&s, &t8, x, o, &mut []),
        |k, r, o| (k.table().lut_s8)(&s, &t8, x, r, o, &mut []),
    );
    check(
        "lut_s8_to_s16",
        case,
        paths,
        |o| lut_s8_to_s16(&s, &t16, x, o, &mut []),
        |k, r, o| (k.table().lut_s8_to_s16)(&s, &t16, x, r, o, &mut []),
    );
}

pub fn add_s16_params() -> impl Strategy<Value = AddS16Params> {
    let m = || prop_oneof![2 => real_multiplier(-5.0, 5.0), 1 => any_multiplier()];
    (m(), m()).prop_map(|(multiplier_a, multiplier_b)| AddS16Params {
        multiplier_a,
        multiplier_b,
    })
}

/// The Q15 kernels (product, GRU update, int16 add) on the case's int16 inputs.
pub fn check_q15(case: &Case, p: &AddS16Params, paths: &[Kernels]) {
    let (s, ins) = (case.shape(), case.inputs16(3));
    let (a, b, c) = (&ins[0], &ins[1], &ins[2]);
    check(
        "mul_q15",
        case,
        paths,
        |o| mul_q15(&s, a, b, o, &mut []),
        |k, r, o| (k.table().mul_q15)(&s, a, b, r, o, &mut []),
    );
    check(
        "gru_update_q15",
        case,
        paths,
        |o| gru_update_q15(&s, a, b, c, o, &mut []),
        |k, r, o| (k.table().gru_update_q15)(&s, a, b, c, r, o, &mut []),
    );
    check(
        "add_s16",
        case,
        paths,
        |o| add_s16(&s, p, a, b, o, &mut []),
        |k, r, o| (k.table().add_s16)(&s, p, a, b, r, o, &mut []),
    );
}

// ---------------------------------------------------------------------------------------------
// Exhaustive inputs

/// Every int8 code (and every pair of an input code with a fixed other) through the tables and the
/// int8 kernels, in a long run, against the reference.
pub fn check_every_code(paths: &[Kernels]) {
    let x: Vec<i8> = (0..256 * 4 + 13).map(|k| (k % 256) as u8 as i8).collect();
    let y: Vec<i8> = (0..x.len()).map(|k| ((k * 37 + 11) % 256) as u8 as i8).collect();
    let (x, y) = (&x, &y);
    let case = Case {
        seed: 0,
        len: x.len(),
        cuts: vec![100, 333, 777],
        codes: [Codes::Random; 3],
    };
    let s = case.shape();
    for seed in 0..8u64 {
        let t8 = table8(seed);
        let mut full = vec![0i8; x.len()];
        lut_s8(&s, &t8, x, &mut full, &mut []).unwrap();
        assert!(x.iter().zip(&full).all(|(&c, &o)| o == t8[(c as i32 + 128) as usize]));
        check_luts_on(&Case { seed, ..case.clone() }, x, paths);
    }
    let mut rng = Rng::new(99);
    for _ in 0..200 {
        let zi = rng.int(-128, 127) as i32;
        let zo = rng.int(-128, 127) as i32;
        let p = RequantS8Params {
            input_zero_point: zi,
            output_zero_point: zo,
            multiplier: Multiplier::from_real(2f64.powf(rng.int(-4000, 4000) as f64 / 500.0)).unwrap(),
        };
        check(
            &format!("requantize_s8_s8 {p:?}"),
            &case,
            paths,
            |o| requantize_s8_s8(&s, &p, x, o, &mut []),
            |k, r, o| (k.table().requantize_s8_s8)(&s, &p, x, r, o, &mut []),
        );
        let mut scale = || 2f64.powf(rng.int(-12, 2) as f64 * 0.5);
        let (sa, sb, so) = (scale(), scale(), scale());
        let ap = AddParams::from_scales(sa, zi, sb, zo, so, rng.int(-128, 127) as i32).unwrap();
        check(
            &format!("add_s8 {ap:?}"),
            &case,
            paths,
            |o| add_s8(&s, &ap, x, y, o, &mut []),
            |k, r, o| (k.table().add_s8)(&s, &ap, x, y, r, o, &mut []),
        );
    }
}

/// Every int16 input with multipliers near the clamp boundaries: the accumulator clamp of the
/// SIMD kernels must not move an output.
pub fn check_every_int16_input(paths: &[Kernels]) {
    let x: Vec<i16> = (i16::MIN..=i16::MAX).collect();
    let y: Vec<i16> = x.iter().rev().copied().collect();
    let (x, y) = (&x, &y);
    let case = Case {
        seed: 0,
        len: x.len(),
        cuts: vec![],
        codes: [Codes::Random; 3],
    };
    let s = case.shape();
    let mut rng = Rng::new(7);
    let mut ms = vec![
        Multiplier { mantissa: 0, shift: 0 },
        Multiplier {
            mantissa: i32::MAX,
            shift: 30,
        },
        Multiplier {
            mantissa: 1 << 30,
            shift: -31,
        },
    ];
    for _ in 0..40 {
        // 128 / 32768 · 2^e for e in [-3, 3]: the outputs reach the clamp near the input's ends.
        ms.push(Multiplier::from_real(2f64.powf(rng.int(-3000, 3000) as f64 / 1000.0) / 256.0).unwrap());
    }
    for m in ms {
        let p = RequantS16S8Params {
            output_zero_point: rng.int(-128, 127) as i32,
            multiplier: m,
        };
        check(
            &format!("requantize_s16_s8 {p:?}"),
            &case,
            paths,
            |o| requantize_s16_s8(&s, &p, x, o, &mut []),
            |k, r, o| (k.table().requantize_s16_s8)(&s, &p, x, r, o, &mut []),
        );
        // add_s16 with the input against itself reversed.
        let ap = AddS16Params {
            multiplier_a: m,
            multiplier_b: Multiplier::from_real(2f64.powf(rng.int(-6000, 3000) as f64 / 1000.0)).unwrap(),
        };
        check(
            &format!("add_s16 {ap:?}"),
            &case,
            paths,
            |o| add_s16(&s, &ap, x, y, o, &mut []),
            |k, r, o| (k.table().add_s16)(&s, &ap, x, y, r, o, &mut []),
        );
    }
}

/// Every triple of int16 extremes and a grid through the Q15 kernels (product and GRU update).
pub fn check_q15_extremes(paths: &[Kernels]) {
    let vals: Vec<i16> = vec![
        i16::MIN,
        i16::MIN + 1,
        -16385,
        -16384,
        -1,
        0,
        1,
        16384,
        i16::MAX - 1,
        i16::MAX,
    ];
    let (mut a, mut b, mut c) = (Vec::new(), Vec::new(), Vec::new());
    for &x in &vals {
        for &y in &vals {
            for &z in &vals {
                a.push(x);
                b.push(y);
                c.push(z);
            }
        }
    }
    let case = Case {
        seed: 0,
        len: a.len(),
        cuts: vec![],
        codes: [Codes::Random; 3],
    };
    let s = case.shape();
    check(
        "mul_q15",
        &case,
        paths,
        |o| mul_q15(&s, &a, &b, o, &mut []),
        |k, r, o| (k.table().mul_q15)(&s, &a, &b, r, o, &mut []),
    );
    check(
        "gru_update_q15",
        &case,
        paths,
        |o| gru_update_q15(&s, &a, &b, &c, o, &mut []),
        |k, r, o| (k.table().gru_update_q15)(&s, &a, &b, &c, r, o, &mut []),
    );
}

// ---------------------------------------------------------------------------------------------
// Errors: the same error from the reference part and every path's part (and nothing written),
// and from the reference full call and its part `0..len`.

/// Which arguments of a call are broken (several at once test the order of the checks).
#[derive(Clone, Copy, Debug)]
pub struct Faults {
    pub zero_len: bool,
    pub input: bool,
    pub input_b: bool,
    pub input_c: bool,
    pub range: u8,
    pub output: bool,
    pub params: u8,
}

pub fn faults() -> impl Strategy<Value = Faults> {
    (
        prop::bool::weighted(0.1),
        prop::bool::weighted(0.2),
        prop::bool::weighted(0.2),
        prop::bool::weighted(0.2),
        0u8..6,
        prop::bool::weighted(0.2),
        0u8..12,
    )
        .prop_map(|(zero_len, input, input_b, input_c, range, output, params)| Faults {
            zero_len,
            input,
            input_b,
            input_c,
            range,
            output,
            params,
        })
}

impl Faults {
    pub fn len(&self, n: usize) -> usize {
        if self.zero_len {
            0
        } else {
            n
        }
    }
    /// The length of an input buffer for a shape of `n` elements.
    pub fn input_len(&self, bad: bool, n: usize) -> usize {
        if bad {
            n + 1
        } else {
            n
        }
    }
    /// The part of `0..n` (3, 4, 5: outside it).
    #[allow(clippy::reversed_empty_ranges)]
    pub fn part(&self, n: usize) -> Range<usize> {
        match self.range {
            0 | 1 => 0..n,
            2 => n / 3..n / 2,
            3 => n / 2 + 1..n / 2,
            4 => 0..n + 1,
            _ => n + 2..n + 3,
        }
    }
    /// `(len, part, part output length, full output length)` of a call over `units` units of
    /// `width` values.
    pub fn lengths(&self, units: usize, width: usize) -> (usize, Range<usize>, usize, usize) {
        let part = self.part(units);
        let out_len = part.len() * width + usize::from(self.output);
        (units, part, out_len, units * width + usize::from(self.output))
    }
    /// The requantization of int8 data, broken as `params` says.
    pub fn requant_s8(&self, m: Multiplier) -> RequantS8Params {
        let mut rq8 = RequantS8Params {
            input_zero_point: -5,
            output_zero_point: 9,
            multiplier: m,
        };
        match self.params {
            1 => rq8.input_zero_point = 128,
            2 => rq8.output_zero_point = -200,
            3..=5 => rq8.multiplier = broken(m, self.params - 2),
            _ => {}
        }
        rq8
    }
}

/// A multiplier broken in one of the ways `is_valid` refuses, or `m`.
pub fn broken(m: Multiplier, how: u8) -> Multiplier {
    match how {
        1 => Multiplier { mantissa: 5, shift: 0 },
        2 => Multiplier {
            mantissa: 1 << 30,
            shift: 31,
        },
        3 => Multiplier { mantissa: 0, shift: 3 },
        _ => m,
    }
}

/// Every elementwise kernel on the faults `f`.
pub fn check_errors(f: &Faults, paths: &[Kernels]) {
    let len = f.len(40);
    let shape = ElementwiseShape::new(len);
    let s = &shape;
    let a8 = vec![3i8; f.input_len(f.input, len)];
    let b8 = vec![-3i8; f.input_len(f.input_b, len)];
    let a16 = vec![300i16; f.input_len(f.input, len)];
    let b16 = vec![-300i16; f.input_len(f.input_b, len)];
    let c16 = vec![77i16; f.input_len(f.input_c, len)];
    let lengths = f.lengths(len, 1);
    let m = Multiplier::from_real(0.3).unwrap();

    let mut ap = AddParams::from_scales(0.1, 2, 0.05, -7, 0.2, 1).unwrap();
    match f.params {
        1 => ap.input_zero_point = 128,
        2 => ap.input_b_zero_point = -129,
        3 => ap.output_zero_point = 300,
        4 => ap.left_shift = 23,
        5 => ap.left_shift = -1,
        6 => ap.input_multiplier = Multiplier::from_real(1.5).unwrap(),
        7 => ap.input_b_multiplier = broken(m, 1),
        8 => ap.output_multiplier = broken(m, 2),
        9 => ap.range = OutputRange { lo: 5, hi: 4 },
        10 => ap.range = OutputRange { lo: -129, hi: 4 },
        _ => {}
    }
    let rq8 = f.requant_s8(m);
    let mut rq16 = RequantS16S8Params {
        output_zero_point: 9,
        multiplier: m,
    };
    match f.params {
        1 => rq16.output_zero_point = 128,
        2..=4 => rq16.multiplier = broken(m, f.params - 1),
        _ => {}
    }
    let mut p16 = AddS16Params {
        multiplier_a: m,
        multiplier_b: m,
    };
    match f.params {
        1..=3 => p16.multiplier_a = broken(m, f.params),
        4..=6 => p16.multiplier_b = broken(m, f.params - 3),
        _ => {}
    }
    let t8 = table8(1);
    let t16 = table16(1);
    let l = || lengths.clone();

    same_faults(
        "add_s8",
        paths,
        111i8,
        l(),
        |o| add_s8(s, &ap, &a8, &b8, o, &mut []),
        |k, r, o| (k.table().add_s8)(s, &ap, &a8, &b8, r, o, &mut []),
    );
    same_faults(
        "requantize_s8_s8",
        paths,
        111i8,
        l(),
        |o| requantize_s8_s8(s, &rq8, &a8, o, &mut []),
        |k, r, o| (k.table().requantize_s8_s8)(s, &rq8, &a8, r, o, &mut []),
    );
    same_faults(
        "requantize_s16_s8",
        paths,
        111i8,
        l(),
        |o| requantize_s16_s8(s, &rq16, &a16, o, &mut []),
        |k, r, o| (k.table().requantize_s16_s8)(s, &rq16, &a16, r, o, &mut []),
    );
    same_faults(
        "lut_s8",
        paths,
        111i8,
        l(),
        |o| lut_s8(s, &t8, &a8, o, &mut []),
        |k, r, o| (k.table().lut_s8)(s, &t8, &a8, r, o, &mut []),
    );
    same_faults(
        "lut_s8_to_s16",
        paths,
        12345i16,
        l(),
        |o| lut_s8_to_s16(s, &t16, &a8, o, &mut []),
        |k, r, o| (k.table().lut_s8_to_s16)(s, &t16, &a8, r, o, &mut []),
    );
    same_faults(
        "mul_q15",
        paths,
        12345i16,
        l(),
        |o| mul_q15(s, &a16, &b16, o, &mut []),
        |k, r, o| (k.table().mul_q15)(s, &a16, &b16, r, o, &mut []),
    );
    same_faults(
        "gru_update_q15",
        paths,
        12345i16,
        l(),
        |o| gru_update_q15(s, &a16, &b16, &c16, o, &mut []),
        |k, r, o| (k.table().gru_update_q15)(s, &a16, &b16, &c16, r, o, &mut []),
    );
    same_faults(
        "add_s16",
        paths,
        12345i16,
        l(),
        |o| add_s16(s, &p16, &a16, &b16, o, &mut []),
        |k, r, o| (k.table().add_s16)(s, &p16, &a16, &b16, r, o, &mut []),
    );
}

/// A few exact errors of the reference part variants.
pub fn check_exact_part_errors() {
    let shape = ElementwiseShape::new(10);
    let x = [0i8; 10];
    let rq = RequantS8Params {
        input_zero_point: 0,
        output_zero_point: 0,
        multiplier: Multiplier::from_real(0.5).unwrap(),
    };
    let part = Kernels::REFERENCE.table().requantize_s8_s8;
    let mut out = [0i8; 4];
    assert_eq!(
        part(&shape, &rq, &x, 8..12, &mut out, &mut []),
        Err(KernelError::PartRange {
            start: 8,
            end: 12,
            total: 10
        })
    );
    assert_eq!(
        part(&shape, &rq, &x, 0..3, &mut out, &mut []),
        Err(KernelError::BufferLength {
            buffer: ctadepth_runtime::kernels::Buffer::Output,
            expected: 3,
            actual: 4
        })
    );
    assert_eq!(part(&shape, &rq, &x, 10..10, &mut [], &mut []), Ok(()));
}
