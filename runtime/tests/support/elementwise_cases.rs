//! The arch-neutral half of the elementwise and channel-movement kernel tests
//! (`tests/x86_elementwise.rs`, `tests/aarch64_elementwise.rs`): the cases, their generators and
//! strategies, the reference runs and the comparisons of a fast (ISA) kernel with the scalar
//! reference, byte for byte. The fast kernels come in as a [`Fast`] table, which each test file
//! fills with its ISA's kernels and CPU token (`Avx2`, `Neon`); `None` for the table skips the
//! fast half of a check (the reference checks still run).
#![allow(dead_code)]

use core::ops::Range;

use ctadepth_runtime::kernels::reference::add::{add_s8, add_s8_part, AddParams};
use ctadepth_runtime::kernels::reference::gru::{
    add_s16, add_s16_part, gru_update_q15, gru_update_q15_part, lut_s8_to_s16, lut_s8_to_s16_part, mul_q15,
    mul_q15_part, AddS16Params, Q15_SCALE,
};
use ctadepth_runtime::kernels::reference::lut::{lut_s8, lut_s8_part};
use ctadepth_runtime::kernels::reference::movement::{
    concat_channels_s8, concat_channels_s8_part, requantize_s16_s8, requantize_s16_s8_part, requantize_s8_s8,
    requantize_s8_s8_part, slice_channels_s8, slice_channels_s8_part, ConcatInput, ConcatShape, RequantS16S8Params,
    RequantS8Params, SliceShape,
};
use ctadepth_runtime::kernels::{ElementwiseShape, KernelError, OutputRange};
use ctadepth_runtime::quant::Multiplier;
use proptest::prelude::*;

/// What every kernel returns.
type Res = Result<(), KernelError>;

/// The fast part kernels of one ISA with the CPU token that lets them run: each field is the
/// ISA's `*_part_<isa>` kernel of the same name (the token its first argument).
#[derive(Clone, Copy)]
#[allow(clippy::type_complexity)]
pub struct Fast<K> {
    /// The ISA in assertion messages (`"AVX2"`, `"NEON"`).
    pub name: &'static str,
    pub cpu: K,
    pub add_s8: fn(K, &ElementwiseShape, &AddParams, &[i8], &[i8], Range<usize>, &mut [i8], &mut [u8]) -> Res,
    pub requantize_s8_s8: fn(K, &ElementwiseShape, &RequantS8Params, &[i8], Range<usize>, &mut [i8], &mut [u8]) -> Res,
    pub requantize_s16_s8:
        fn(K, &ElementwiseShape, &RequantS16S8Params, &[i16], Range<usize>, &mut [i8], &mut [u8]) -> Res,
    pub lut_s8: fn(K, &ElementwiseShape, &[i8; 256], &[i8], Range<usize>, &mut [i8], &mut [u8]) -> Res,
    pub lut_s8_to_s16: fn(K, &ElementwiseShape, &[i16; 256], &[i8], Range<usize>, &mut [i16], &mut [u8]) -> Res,
    pub mul_q15: fn(K, &ElementwiseShape, &[i16], &[i16], Range<usize>, &mut [i16], &mut [u8]) -> Res,
    pub gru_update_q15: fn(K, &ElementwiseShape, &[i16], &[i16], &[i16], Range<usize>, &mut [i16], &mut [u8]) -> Res,
    pub add_s16: fn(K, &ElementwiseShape, &AddS16Params, &[i16], &[i16], Range<usize>, &mut [i16], &mut [u8]) -> Res,
    pub concat_channels_s8: fn(K, &ConcatShape, &[ConcatInput<'_>], Range<usize>, &mut [i8], &mut [u8]) -> Res,
    pub slice_channels_s8:
        fn(K, &SliceShape, Option<&RequantS8Params>, &[i8], Range<usize>, &mut [i8], &mut [u8]) -> Res,
}

// ---------------------------------------------------------------------------------------------
// Helpers

/// xorshift64 seeded by proptest: the bulk data of a case.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed | 1)
    }
    pub fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    /// Uniform in `[lo, hi]`.
    pub fn int(&mut self, lo: i64, hi: i64) -> i64 {
        lo + (self.next() % (hi - lo + 1) as u64) as i64
    }
}

/// How the codes of a tensor are drawn.
#[derive(Clone, Copy, Debug)]
pub enum Codes {
    Random,
    AllMin,
    AllMax,
    /// Only the two extremes.
    Ends,
    /// Near zero (int16: `[-300, 300]`, int8: `[-4, 4]`).
    Small,
}

pub fn codes_strategy() -> impl Strategy<Value = Codes> {
    prop_oneof![
        4 => Just(Codes::Random),
        1 => Just(Codes::AllMin),
        1 => Just(Codes::AllMax),
        1 => Just(Codes::Ends),
        1 => Just(Codes::Small),
    ]
}

pub fn draw(rng: &mut Rng, how: Codes, min: i64, max: i64, small: i64) -> i64 {
    match how {
        Codes::Random => rng.int(min, max),
        Codes::AllMin => min,
        Codes::AllMax => max,
        Codes::Ends => {
            if rng.next() & 1 == 0 {
                min
            } else {
                max
            }
        }
        Codes::Small => rng.int(-small, small),
    }
}

pub fn codes8(rng: &mut Rng, len: usize, how: Codes) -> Vec<i8> {
    (0..len).map(|_| draw(rng, how, -128, 127, 4) as i8).collect()
}

pub fn codes16(rng: &mut Rng, len: usize, how: Codes) -> Vec<i16> {
    (0..len).map(|_| draw(rng, how, -32768, 32767, 300) as i16).collect()
}

/// An element count: tiny, around the vector widths, and a few longer ones.
pub fn length() -> impl Strategy<Value = usize> {
    prop_oneof![
        1 => Just(1usize),
        1 => prop::sample::select(vec![2usize, 7, 8, 15, 16, 17, 31, 32, 33, 63, 64, 65, 95, 96, 97]),
        4 => 1usize..200,
        1 => 200usize..2100,
    ]
}

/// Cut points of a split into parts (reduced modulo `len + 1` by [`parts`]).
pub fn cuts() -> impl Strategy<Value = Vec<usize>> {
    prop::collection::vec(any::<usize>(), 0..5)
}

/// `total` split into consecutive parts at the (sorted) cut points `cuts % (total + 1)`; empty
/// parts are kept.
pub fn parts(total: usize, cuts: &[usize]) -> Vec<Range<usize>> {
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

/// The output of `part(range, out_part)` over the parts of `total` units of `width` elements,
/// concatenated (every part must succeed).
pub fn by_parts<T: Copy + Default>(
    total: usize,
    width: usize,
    cuts: &[usize],
    mut part: impl FnMut(Range<usize>, &mut [T]) -> Result<(), KernelError>,
) -> Vec<T> {
    let mut out = Vec::new();
    for r in parts(total, cuts) {
        let mut o = vec![T::default(); r.len() * width];
        part(r.clone(), &mut o).unwrap_or_else(|e| panic!("part {r:?}: {e}"));
        out.extend_from_slice(&o);
    }
    out
}

/// A zero point, the ends of the range often.
pub fn zero_point() -> impl Strategy<Value = i32> {
    prop_oneof![1 => Just(-128), 1 => Just(127), 1 => Just(0), 3 => -128i32..=127]
}

/// A valid multiplier anywhere in the valid range (and the zero multiplier and the extremes).
pub fn any_multiplier() -> impl Strategy<Value = Multiplier> {
    prop_oneof![
        1 => Just(Multiplier { mantissa: 0, shift: 0 }),
        1 => Just(Multiplier { mantissa: i32::MAX, shift: 30 }),
        1 => Just(Multiplier { mantissa: 1 << 30, shift: -31 }),
        1 => Just(Multiplier { mantissa: 1 << 30, shift: 30 }),
        1 => Just(Multiplier { mantissa: i32::MAX, shift: -31 }),
        8 => ((1i32 << 30)..=i32::MAX, -31i32..=30).prop_map(|(mantissa, shift)| Multiplier { mantissa, shift }),
        4 => (-45.0f64..29.9).prop_map(|e| Multiplier::from_real(2f64.powf(e)).unwrap()),
        // Few mantissa bits: exact ties of the rounding are frequent.
        3 => (0i32..8, -31i32..=30).prop_map(|(r, shift)| Multiplier { mantissa: (1 << 30) | (r << 27), shift }),
    ]
}

/// `Multiplier::from_real(2^e)` for `e` in `[lo, hi)`: a realistic ratio of scales.
pub fn real_multiplier(lo: f64, hi: f64) -> impl Strategy<Value = Multiplier> {
    prop_oneof![
        3 => (lo..hi).prop_map(|e| Multiplier::from_real(2f64.powf(e)).unwrap()),
        // Small dyadic ratios (1/4, 3/8, 5/2, ...): ties.
        1 => (1u32..16, (lo as i32)..(hi as i32 + 1))
            .prop_map(|(k, e)| Multiplier::from_real(k as f64 * 2f64.powi(e - 3)).unwrap()),
    ]
}

/// A valid output clamp: mostly the full range, some fused ReLUs, some arbitrary.
pub fn out_range() -> impl Strategy<Value = OutputRange> {
    prop_oneof![
        3 => Just(OutputRange::FULL),
        1 => zero_point().prop_map(OutputRange::relu),
        1 => (-128i32..=127, -128i32..=127).prop_map(|(a, b)| OutputRange { lo: a.min(b), hi: a.max(b) }),
    ]
}

/// A real scale, log-uniform over `[2^-14, 2^4)`.
pub fn scale() -> impl Strategy<Value = f64> {
    (-14.0f64..4.0).prop_map(|e| 2f64.powf(e))
}

// ---------------------------------------------------------------------------------------------
// Elementwise cases

#[derive(Clone, Debug)]
pub struct Case {
    pub seed: u64,
    pub len: usize,
    pub cuts: Vec<usize>,
    pub codes: [Codes; 3],
}

pub fn case() -> impl Strategy<Value = Case> {
    (
        any::<u64>(),
        length(),
        cuts(),
        [codes_strategy(), codes_strategy(), codes_strategy()],
    )
        .prop_map(|(seed, len, cuts, codes)| Case { seed, len, cuts, codes })
}

impl Case {
    pub fn shape(&self) -> ElementwiseShape {
        ElementwiseShape::new(self.len)
    }
    pub fn inputs8(&self, n: usize) -> Vec<Vec<i8>> {
        let mut rng = Rng::new(self.seed);
        (0..n).map(|k| codes8(&mut rng, self.len, self.codes[k])).collect()
    }
    pub fn inputs16(&self, n: usize) -> Vec<Vec<i16>> {
        let mut rng = Rng::new(self.seed);
        (0..n).map(|k| codes16(&mut rng, self.len, self.codes[k])).collect()
    }
}

/// Checks an elementwise kernel: the reference part over the parts, the fast part (with the name
/// of its ISA) over the parts and over the whole range, each against `full`.
pub fn check_elementwise<T: Copy + Default + PartialEq + core::fmt::Debug>(
    case: &Case,
    full: &[T],
    mut reference: impl FnMut(Range<usize>, &mut [T]) -> Result<(), KernelError>,
    fast: Option<(&str, impl FnMut(Range<usize>, &mut [T]) -> Result<(), KernelError>)>,
) {
    let n = case.len;
    assert_eq!(by_parts(n, 1, &case.cuts, &mut reference), full, "reference parts");
    if let Some((name, mut fast)) = fast {
        assert_eq!(by_parts(n, 1, &case.cuts, &mut fast), full, "{name} parts");
        assert_eq!(by_parts(n, 1, &[], &mut fast), full, "{name} whole");
    }
}

/// A parameter set of `add_s8`: from real scales (the converter's path) or raw fields anywhere in
/// the valid ranges.
pub fn add_params() -> impl Strategy<Value = AddParams> {
    let from_scales = (
        scale(),
        zero_point(),
        scale(),
        zero_point(),
        scale(),
        zero_point(),
        out_range(),
    )
        .prop_filter_map("output multiplier too large", |(sa, za, sb, zb, so, zo, r)| {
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

pub fn check_add_s8<K: Copy>(case: &Case, p: &AddParams, cpu: Option<Fast<K>>) {
    let shape = case.shape();
    let ins = case.inputs8(2);
    let (a, b) = (&ins[0], &ins[1]);
    let mut full = vec![0i8; case.len];
    add_s8(&shape, p, a, b, &mut full, &mut []).unwrap();
    let fast = cpu.map(|cpu| {
        (cpu.name, move |r: Range<usize>, o: &mut [i8]| {
            (cpu.add_s8)(cpu.cpu, &shape, p, a, b, r, o, &mut [])
        })
    });
    check_elementwise(case, &full, |r, o| add_s8_part(&shape, p, a, b, r, o, &mut []), fast);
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

pub fn check_requant_s8<K: Copy>(case: &Case, p: &RequantS8Params, cpu: Option<Fast<K>>) {
    let shape = case.shape();
    let x = &case.inputs8(1)[0];
    let mut full = vec![0i8; case.len];
    requantize_s8_s8(&shape, p, x, &mut full, &mut []).unwrap();
    let fast = cpu.map(|cpu| {
        (cpu.name, move |r: Range<usize>, o: &mut [i8]| {
            (cpu.requantize_s8_s8)(cpu.cpu, &shape, p, x, r, o, &mut [])
        })
    });
    check_elementwise(
        case,
        &full,
        |r, o| requantize_s8_s8_part(&shape, p, x, r, o, &mut []),
        fast,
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

pub fn check_requant_s16<K: Copy>(case: &Case, p: &RequantS16S8Params, cpu: Option<Fast<K>>) {
    let shape = case.shape();
    let x = &case.inputs16(1)[0];
    let mut full = vec![0i8; case.len];
    requantize_s16_s8(&shape, p, x, &mut full, &mut []).unwrap();
    let fast = cpu.map(|cpu| {
        (cpu.name, move |r: Range<usize>, o: &mut [i8]| {
            (cpu.requantize_s16_s8)(cpu.cpu, &shape, p, x, r, o, &mut [])
        })
    });
    check_elementwise(
        case,
        &full,
        |r, o| requantize_s16_s8_part(&shape, p, x, r, o, &mut []),
        fast,
    );
}

pub fn table8(seed: u64) -> [i8; 256] {
    let mut rng = Rng::new(seed ^ 0x5555);
    core::array::from_fn(|_| rng.int(-128, 127) as i8)
}

pub fn table16(seed: u64) -> [i16; 256] {
    let mut rng = Rng::new(seed ^ 0x7777);
    let how = [Codes::Random, Codes::Ends, Codes::Small][(seed % 3) as usize];
    core::array::from_fn(|_| draw(&mut rng, how, -32768, 32767, 300) as i16)
}

pub fn check_lut_s8<K: Copy>(case: &Case, cpu: Option<Fast<K>>) {
    let shape = case.shape();
    let x = &case.inputs8(1)[0];
    let t = table8(case.seed);
    let mut full = vec![0i8; case.len];
    lut_s8(&shape, &t, x, &mut full, &mut []).unwrap();
    let fast = cpu.map(|cpu| {
        (cpu.name, move |r: Range<usize>, o: &mut [i8]| {
            (cpu.lut_s8)(cpu.cpu, &shape, &t, x, r, o, &mut [])
        })
    });
    check_elementwise(case, &full, |r, o| lut_s8_part(&shape, &t, x, r, o, &mut []), fast);
}

pub fn check_lut_s8_to_s16<K: Copy>(case: &Case, cpu: Option<Fast<K>>) {
    let shape = case.shape();
    let x = &case.inputs8(1)[0];
    let t = table16(case.seed);
    let mut full = vec![0i16; case.len];
    lut_s8_to_s16(&shape, &t, x, &mut full, &mut []).unwrap();
    let fast = cpu.map(|cpu| {
        (cpu.name, move |r: Range<usize>, o: &mut [i16]| {
            (cpu.lut_s8_to_s16)(cpu.cpu, &shape, &t, x, r, o, &mut [])
        })
    });
    check_elementwise(
        case,
        &full,
        |r, o| lut_s8_to_s16_part(&shape, &t, x, r, o, &mut []),
        fast,
    );
}

pub fn check_mul_q15<K: Copy>(case: &Case, cpu: Option<Fast<K>>) {
    let shape = case.shape();
    let ins = case.inputs16(2);
    let (a, b) = (&ins[0], &ins[1]);
    let mut full = vec![0i16; case.len];
    mul_q15(&shape, a, b, &mut full, &mut []).unwrap();
    let fast = cpu.map(|cpu| {
        (cpu.name, move |r: Range<usize>, o: &mut [i16]| {
            (cpu.mul_q15)(cpu.cpu, &shape, a, b, r, o, &mut [])
        })
    });
    check_elementwise(case, &full, |r, o| mul_q15_part(&shape, a, b, r, o, &mut []), fast);
}

pub fn check_gru_update<K: Copy>(case: &Case, cpu: Option<Fast<K>>) {
    let shape = case.shape();
    let ins = case.inputs16(3);
    let (h, z, q) = (&ins[0], &ins[1], &ins[2]);
    let mut full = vec![0i16; case.len];
    gru_update_q15(&shape, h, z, q, &mut full, &mut []).unwrap();
    let fast = cpu.map(|cpu| {
        (cpu.name, move |r: Range<usize>, o: &mut [i16]| {
            (cpu.gru_update_q15)(cpu.cpu, &shape, h, z, q, r, o, &mut [])
        })
    });
    check_elementwise(
        case,
        &full,
        |r, o| gru_update_q15_part(&shape, h, z, q, r, o, &mut []),
        fast,
    );
}

pub fn add_s16_params() -> impl Strategy<Value = AddS16Params> {
    let m = || prop_oneof![2 => real_multiplier(-5.0, 5.0), 1 => any_multiplier()];
    (m(), m()).prop_map(|(multiplier_a, multiplier_b)| AddS16Params {
        multiplier_a,
        multiplier_b,
    })
}

pub fn check_add_s16<K: Copy>(case: &Case, p: &AddS16Params, cpu: Option<Fast<K>>) {
    let shape = case.shape();
    let ins = case.inputs16(2);
    let (a, b) = (&ins[0], &ins[1]);
    let mut full = vec![0i16; case.len];
    add_s16(&shape, p, a, b, &mut full, &mut []).unwrap();
    let fast = cpu.map(|cpu| {
        (cpu.name, move |r: Range<usize>, o: &mut [i16]| {
            (cpu.add_s16)(cpu.cpu, &shape, p, a, b, r, o, &mut [])
        })
    });
    check_elementwise(case, &full, |r, o| add_s16_part(&shape, p, a, b, r, o, &mut []), fast);
}

/// Every int8 code (and every pair of an input code with a fixed other) through the tables and the
/// int8 kernels, in a long run, against the reference.
pub fn check_every_code<K: Copy>(cpu: Option<Fast<K>>) {
    let x: Vec<i8> = (0..256 * 4 + 13).map(|k| (k % 256) as u8 as i8).collect();
    let y: Vec<i8> = (0..x.len()).map(|k| ((k * 37 + 11) % 256) as u8 as i8).collect();
    let n = x.len();
    let shape = ElementwiseShape::new(n);
    let case = Case {
        seed: 0,
        len: n,
        cuts: vec![100, 333, 777],
        codes: [Codes::Random; 3],
    };
    for seed in 0..8u64 {
        let t8 = table8(seed);
        let t16 = table16(seed);
        let mut full8 = vec![0i8; n];
        let mut full16 = vec![0i16; n];
        lut_s8(&shape, &t8, &x, &mut full8, &mut []).unwrap();
        lut_s8_to_s16(&shape, &t16, &x, &mut full16, &mut []).unwrap();
        assert!(x.iter().zip(&full8).all(|(&c, &o)| o == t8[(c as i32 + 128) as usize]));
        if let Some(cpu) = cpu {
            assert_eq!(
                by_parts(n, 1, &case.cuts, |r, o| (cpu.lut_s8)(
                    cpu.cpu,
                    &shape,
                    &t8,
                    &x,
                    r,
                    o,
                    &mut []
                )),
                full8
            );
            assert_eq!(
                by_parts(n, 1, &case.cuts, |r, o| (cpu.lut_s8_to_s16)(
                    cpu.cpu,
                    &shape,
                    &t16,
                    &x,
                    r,
                    o,
                    &mut []
                )),
                full16
            );
        }
    }
    let mut rng = Rng::new(99);
    for _ in 0..200 {
        let zi = rng.int(-128, 127) as i32;
        let zo = rng.int(-128, 127) as i32;
        let m = Multiplier::from_real(2f64.powf(rng.int(-4000, 4000) as f64 / 500.0)).unwrap();
        let p = RequantS8Params {
            input_zero_point: zi,
            output_zero_point: zo,
            multiplier: m,
        };
        check_requant_s8_codes(&case, &p, &x, cpu);
        let ap = AddParams::from_scales(
            2f64.powf(rng.int(-12, 2) as f64 * 0.5),
            zi,
            2f64.powf(rng.int(-12, 2) as f64 * 0.5),
            zo,
            2f64.powf(rng.int(-12, 2) as f64 * 0.5),
            rng.int(-128, 127) as i32,
        )
        .unwrap();
        let mut full = vec![0i8; n];
        add_s8(&shape, &ap, &x, &y, &mut full, &mut []).unwrap();
        if let Some(cpu) = cpu {
            assert_eq!(
                by_parts(n, 1, &case.cuts, |r, o| (cpu.add_s8)(
                    cpu.cpu,
                    &shape,
                    &ap,
                    &x,
                    &y,
                    r,
                    o,
                    &mut []
                )),
                full,
                "{ap:?}"
            );
        }
    }
}

pub fn check_requant_s8_codes<K: Copy>(case: &Case, p: &RequantS8Params, x: &[i8], cpu: Option<Fast<K>>) {
    let shape = ElementwiseShape::new(x.len());
    let mut full = vec![0i8; x.len()];
    requantize_s8_s8(&shape, p, x, &mut full, &mut []).unwrap();
    assert_eq!(
        by_parts(x.len(), 1, &case.cuts, |r, o| requantize_s8_s8_part(
            &shape,
            p,
            x,
            r,
            o,
            &mut []
        )),
        full
    );
    if let Some(cpu) = cpu {
        assert_eq!(
            by_parts(x.len(), 1, &case.cuts, |r, o| (cpu.requantize_s8_s8)(
                cpu.cpu,
                &shape,
                p,
                x,
                r,
                o,
                &mut []
            )),
            full,
            "{p:?}"
        );
    }
}

/// Every int16 input with multipliers near the clamp boundaries: the accumulator clamp of the
/// fast kernels must not move an output.
pub fn check_every_int16_input<K: Copy>(cpu: Option<Fast<K>>) {
    let x: Vec<i16> = (i16::MIN..=i16::MAX).collect();
    let n = x.len();
    let shape = ElementwiseShape::new(n);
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
        let mut full = vec![0i8; n];
        requantize_s16_s8(&shape, &p, &x, &mut full, &mut []).unwrap();
        if let Some(cpu) = cpu {
            let mut got = vec![0i8; n];
            (cpu.requantize_s16_s8)(cpu.cpu, &shape, &p, &x, 0..n, &mut got, &mut []).unwrap();
            assert!(got == full, "{p:?}");
        }
        // add_s16 with the input against itself reversed.
        let y: Vec<i16> = x.iter().rev().copied().collect();
        let ap = AddS16Params {
            multiplier_a: m,
            multiplier_b: Multiplier::from_real(2f64.powf(rng.int(-6000, 3000) as f64 / 1000.0)).unwrap(),
        };
        let mut full16 = vec![0i16; n];
        add_s16(&shape, &ap, &x, &y, &mut full16, &mut []).unwrap();
        if let Some(cpu) = cpu {
            let mut got = vec![0i16; n];
            (cpu.add_s16)(cpu.cpu, &shape, &ap, &x, &y, 0..n, &mut got, &mut []).unwrap();
            assert!(got == full16, "{ap:?}");
        }
    }
}

/// Every pair of int16 extremes and a grid through the Q15 kernels.
pub fn check_q15_extremes<K: Copy>(cpu: Option<Fast<K>>) {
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
    let mut a = Vec::new();
    let mut b = Vec::new();
    let mut c = Vec::new();
    for &x in &vals {
        for &y in &vals {
            for &z in &vals {
                a.push(x);
                b.push(y);
                c.push(z);
            }
        }
    }
    let n = a.len();
    let shape = ElementwiseShape::new(n);
    let mut m = vec![0i16; n];
    let mut g = vec![0i16; n];
    mul_q15(&shape, &a, &b, &mut m, &mut []).unwrap();
    gru_update_q15(&shape, &a, &b, &c, &mut g, &mut []).unwrap();
    if let Some(cpu) = cpu {
        let mut got = vec![0i16; n];
        (cpu.mul_q15)(cpu.cpu, &shape, &a, &b, 0..n, &mut got, &mut []).unwrap();
        assert_eq!(got, m);
        (cpu.gru_update_q15)(cpu.cpu, &shape, &a, &b, &c, 0..n, &mut got, &mut []).unwrap();
        assert_eq!(got, g);
    }
}

// ---------------------------------------------------------------------------------------------
// Concat and slice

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

pub fn check_concat<K: Copy>(case: &ConcatCase, cpu: Option<Fast<K>>) {
    let mut rng = Rng::new(case.seed);
    let pixels = case.h * case.w;
    let data: Vec<Vec<i8>> = case
        .inputs
        .iter()
        .map(|&(c, _)| codes8(&mut rng, pixels * c, case.codes))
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
    assert_eq!(
        by_parts(pixels, out_c, &case.cuts, |r, o| concat_channels_s8_part(
            &shape,
            &inputs,
            r,
            o,
            &mut []
        )),
        full
    );
    if let Some(cpu) = cpu {
        let fast = |r, o: &mut [i8]| (cpu.concat_channels_s8)(cpu.cpu, &shape, &inputs, r, o, &mut []);
        assert_eq!(by_parts(pixels, out_c, &case.cuts, fast), full, "{} parts", cpu.name);
        assert_eq!(by_parts(pixels, out_c, &[], fast), full, "{} whole", cpu.name);
    }
}

#[derive(Clone, Debug)]
pub struct SliceCase {
    pub seed: u64,
    pub shape: SliceShape,
    pub requant: Option<RequantS8Params>,
    pub cuts: Vec<usize>,
    pub codes: Codes,
}

pub fn check_slice<K: Copy>(case: &SliceCase, cpu: Option<Fast<K>>) {
    let s = case.shape;
    let pixels = s.in_h * s.in_w;
    let input = codes8(&mut Rng::new(case.seed), pixels * s.channels, case.codes);
    let rq = case.requant.as_ref();
    let mut full = vec![0i8; pixels * s.len];
    slice_channels_s8(&s, rq, &input, &mut full, &mut []).unwrap();
    assert_eq!(
        by_parts(pixels, s.len, &case.cuts, |r, o| slice_channels_s8_part(
            &s,
            rq,
            &input,
            r,
            o,
            &mut []
        )),
        full
    );
    if let Some(cpu) = cpu {
        let fast = |r, o: &mut [i8]| (cpu.slice_channels_s8)(cpu.cpu, &s, rq, &input, r, o, &mut []);
        assert_eq!(by_parts(pixels, s.len, &case.cuts, fast), full, "{} parts", cpu.name);
        assert_eq!(by_parts(pixels, s.len, &[], fast), full, "{} whole", cpu.name);
    }
}

/// `(h, w, [(channels, requantized)])` of a concat.
pub type ConcatSpec = (usize, usize, &'static [(usize, bool)]);

/// `(in_h, in_w, channels, start, len, requantized)` of a slice.
pub type SliceSpec = (usize, usize, usize, usize, usize, bool);

/// The concats and slices of `concat_cases` and `slice_cases` (an ISA's wide and long maps),
/// copied or requantized, against the reference (parts and whole).
pub fn check_concat_and_slice_wide_and_long<K: Copy>(
    cpu: Option<Fast<K>>,
    concat_cases: &[ConcatSpec],
    slice_cases: &[SliceSpec],
) {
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
        check_concat(&case, cpu);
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
        check_slice(&case, cpu);
    }
}

// ---------------------------------------------------------------------------------------------
// Errors: the same error from the reference part and the fast part (and nothing written), and
// from the reference full call and its part `0..len`.

/// Which arguments of a call are broken (several at once test the order of the checks).
#[derive(Clone, Copy, Debug)]
pub struct Faults {
    zero_len: bool,
    input: bool,
    input_b: bool,
    input_c: bool,
    range: u8,
    output: bool,
    params: u8,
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
    pub fn out_len(&self, part: &Range<usize>, width: usize) -> usize {
        part.len() * width + usize::from(self.output)
    }
}

/// `r` unchanged and the two results equal.
pub fn same_error<T: PartialEq + core::fmt::Debug>(
    what: &str,
    want: Result<(), KernelError>,
    got: Result<(), KernelError>,
    out: &[T],
    sentinel: T,
) {
    assert_eq!(got, want, "{what}");
    if want.is_err() {
        assert!(out.iter().all(|x| *x == sentinel), "{what}: output written on error");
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

pub fn check_errors<K: Copy>(f: &Faults, cpu: Option<Fast<K>>) {
    let n = 40;
    let len = f.len(n);
    let shape = ElementwiseShape::new(len);
    let part = f.part(len);
    let a8 = vec![3i8; f.input_len(f.input, len)];
    let b8 = vec![-3i8; f.input_len(f.input_b, len)];
    let a16 = vec![300i16; f.input_len(f.input, len)];
    let b16 = vec![-300i16; f.input_len(f.input_b, len)];
    let c16 = vec![77i16; f.input_len(f.input_c, len)];
    let out_len = f.out_len(&part, 1);
    let full_len = len + usize::from(f.output);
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
    let mut rq8 = RequantS8Params {
        input_zero_point: -5,
        output_zero_point: 9,
        multiplier: m,
    };
    match f.params {
        1 => rq8.input_zero_point = 128,
        2 => rq8.output_zero_point = -200,
        3..=5 => rq8.multiplier = broken(m, f.params - 2),
        _ => {}
    }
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

    macro_rules! compare {
        ($name:literal, $T:ty, $sentinel:expr, ($len:expr, $part:expr, $out_len:expr, $full_len:expr),
         |$r:ident, $o:ident| $reference:expr, |$cpu:ident, $r2:ident, $o2:ident| $fast:expr, |$of:ident| $full:expr) => {{
            let sentinel: $T = $sentinel;
            let (len, part, out_len, full_len): (usize, Range<usize>, usize, usize) =
                ($len, $part, $out_len, $full_len);
            // Reference full call against its part 0..len (the part fault does not apply).
            let mut o1 = vec![sentinel; full_len];
            let want_full = {
                let $of = &mut o1[..];
                $full
            };
            let mut o2 = vec![sentinel; full_len];
            let got_full = {
                let ($r, $o) = (0..len, &mut o2[..]);
                $reference
            };
            same_error(
                concat!($name, " full vs part 0..len"),
                want_full,
                got_full,
                &o2,
                sentinel,
            );
            let mut o3 = vec![sentinel; out_len];
            let want = {
                let ($r, $o) = (part.clone(), &mut o3[..]);
                $reference
            };
            same_error(concat!($name, " reference part"), want, want, &o3, sentinel);
            if let Some($cpu) = cpu {
                let mut o4 = vec![sentinel; out_len];
                let got = {
                    let ($r2, $o2) = (part.clone(), &mut o4[..]);
                    $fast
                };
                same_error(&format!("{} {} part", $name, $cpu.name), want, got, &o4, sentinel);
                if want.is_ok() {
                    assert_eq!(o3, o4, concat!($name, " output"));
                }
            }
        }};
    }

    compare!(
        "add_s8",
        i8,
        111,
        (len, part.clone(), out_len, full_len),
        |r, o| add_s8_part(&shape, &ap, &a8, &b8, r, o, &mut []),
        |cpu, r, o| (cpu.add_s8)(cpu.cpu, &shape, &ap, &a8, &b8, r, o, &mut []),
        |o| add_s8(&shape, &ap, &a8, &b8, o, &mut [])
    );
    compare!(
        "requantize_s8_s8",
        i8,
        111,
        (len, part.clone(), out_len, full_len),
        |r, o| requantize_s8_s8_part(&shape, &rq8, &a8, r, o, &mut []),
        |cpu, r, o| (cpu.requantize_s8_s8)(cpu.cpu, &shape, &rq8, &a8, r, o, &mut []),
        |o| requantize_s8_s8(&shape, &rq8, &a8, o, &mut [])
    );
    compare!(
        "requantize_s16_s8",
        i8,
        111,
        (len, part.clone(), out_len, full_len),
        |r, o| requantize_s16_s8_part(&shape, &rq16, &a16, r, o, &mut []),
        |cpu, r, o| (cpu.requantize_s16_s8)(cpu.cpu, &shape, &rq16, &a16, r, o, &mut []),
        |o| requantize_s16_s8(&shape, &rq16, &a16, o, &mut [])
    );
    compare!(
        "lut_s8",
        i8,
        111,
        (len, part.clone(), out_len, full_len),
        |r, o| lut_s8_part(&shape, &t8, &a8, r, o, &mut []),
        |cpu, r, o| (cpu.lut_s8)(cpu.cpu, &shape, &t8, &a8, r, o, &mut []),
        |o| lut_s8(&shape, &t8, &a8, o, &mut [])
    );
    compare!(
        "lut_s8_to_s16",
        i16,
        12345,
        (len, part.clone(), out_len, full_len),
        |r, o| lut_s8_to_s16_part(&shape, &t16, &a8, r, o, &mut []),
        |cpu, r, o| (cpu.lut_s8_to_s16)(cpu.cpu, &shape, &t16, &a8, r, o, &mut []),
        |o| lut_s8_to_s16(&shape, &t16, &a8, o, &mut [])
    );
    compare!(
        "mul_q15",
        i16,
        12345,
        (len, part.clone(), out_len, full_len),
        |r, o| mul_q15_part(&shape, &a16, &b16, r, o, &mut []),
        |cpu, r, o| (cpu.mul_q15)(cpu.cpu, &shape, &a16, &b16, r, o, &mut []),
        |o| mul_q15(&shape, &a16, &b16, o, &mut [])
    );
    compare!(
        "gru_update_q15",
        i16,
        12345,
        (len, part.clone(), out_len, full_len),
        |r, o| gru_update_q15_part(&shape, &a16, &b16, &c16, r, o, &mut []),
        |cpu, r, o| (cpu.gru_update_q15)(cpu.cpu, &shape, &a16, &b16, &c16, r, o, &mut []),
        |o| gru_update_q15(&shape, &a16, &b16, &c16, o, &mut [])
    );
    compare!(
        "add_s16",
        i16,
        12345,
        (len, part.clone(), out_len, full_len),
        |r, o| add_s16_part(&shape, &p16, &a16, &b16, r, o, &mut []),
        |cpu, r, o| (cpu.add_s16)(cpu.cpu, &shape, &p16, &a16, &b16, r, o, &mut []),
        |o| add_s16(&shape, &p16, &a16, &b16, o, &mut [])
    );

    // Concat: pixels h·w (0 when the length fault is on), two inputs of 3 and 5 channels.
    let (h, w) = (5, if f.zero_len { 0 } else { 8 });
    let px = h * w;
    let d0 = vec![1i8; f.input_len(f.input, px * 3)];
    let d1 = vec![2i8; f.input_len(f.input_b, px * 5)];
    let bad_channels = f.input_c;
    let inputs = [
        ConcatInput {
            data: &d0,
            channels: 3,
            requant: None,
        },
        ConcatInput {
            data: &d1,
            channels: if bad_channels { 0 } else { 5 },
            requant: (f.params > 0).then_some(rq8),
        },
    ];
    let cshape = ConcatShape { h, w };
    let cpart = f.part(px);
    let (out_len, full_len) = (f.out_len(&cpart, 8), px * 8 + usize::from(f.output));
    let part = cpart;
    compare!(
        "concat",
        i8,
        111,
        (px, part.clone(), out_len, full_len),
        |r, o| concat_channels_s8_part(&cshape, &inputs, r, o, &mut []),
        |cpu, r, o| (cpu.concat_channels_s8)(cpu.cpu, &cshape, &inputs, r, o, &mut []),
        |o| concat_channels_s8(&cshape, &inputs, o, &mut [])
    );

    // Slice: channels 7..7+4 of 12 (start past the end, or len 0, as faults).
    let sshape = SliceShape {
        in_h: h,
        in_w: w,
        channels: 12,
        start: if f.input_c { 10 } else { 7 },
        len: if f.input_b { 0 } else { 4 },
    };
    let input = vec![4i8; f.input_len(f.input, px * 12)];
    let srq = (f.params > 0).then_some(rq8);
    let (out_len, full_len) = (f.out_len(&part, 4), px * 4 + usize::from(f.output));
    compare!(
        "slice",
        i8,
        111,
        (px, part.clone(), out_len, full_len),
        |r, o| slice_channels_s8_part(&sshape, srq.as_ref(), &input, r, o, &mut []),
        |cpu, r, o| (cpu.slice_channels_s8)(cpu.cpu, &sshape, srq.as_ref(), &input, r, o, &mut []),
        |o| slice_channels_s8(&sshape, srq.as_ref(), &input, o, &mut [])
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
    let mut out = [0i8; 4];
    assert_eq!(
        requantize_s8_s8_part(&shape, &rq, &x, 8..12, &mut out, &mut []),
        Err(KernelError::PartRange {
            start: 8,
            end: 12,
            total: 10
        })
    );
    assert_eq!(
        requantize_s8_s8_part(&shape, &rq, &x, 0..3, &mut out, &mut []),
        Err(KernelError::BufferLength {
            buffer: ctadepth_runtime::kernels::Buffer::Output,
            expected: 3,
            actual: 4
        })
    );
    assert_eq!(requantize_s8_s8_part(&shape, &rq, &x, 10..10, &mut [], &mut []), Ok(()));
}
