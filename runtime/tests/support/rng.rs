//! The random data of every test file under `runtime/tests`: one xorshift generator ([`Rng`]), the
//! ways a tensor's codes are drawn ([`Codes`]), and the proptest strategies that several op
//! families share (zero points, multipliers, output clamps, channel counts, cut points).

use ctadepth_runtime::kernels::OutputRange;
use ctadepth_runtime::quant::Multiplier;
use proptest::prelude::*;
use proptest::strategy::Union;

/// xorshift64: deterministic pseudo-random numbers, no dependency. `Rng(seed)` keeps a seed as
/// it is (it must not be zero); [`Rng::new`] takes any seed (a proptest `u64`).
pub struct Rng(pub u64);

impl Rng {
    /// A generator from any seed (zero included).
    pub fn new(seed: u64) -> Self {
        Self(seed | 1)
    }
    pub fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    /// The top 32 of the 53 high bits of [`Rng::next`].
    pub fn u32(&mut self) -> u32 {
        (self.next() >> 11) as u32
    }
    /// Uniform in `[lo, hi]`.
    pub fn int(&mut self, lo: i64, hi: i64) -> i64 {
        lo + (self.next() % (hi - lo + 1) as u64) as i64
    }
    /// Uniform in `[lo, hi]`.
    pub fn usize(&mut self, lo: usize, hi: usize) -> usize {
        self.int(lo as i64, hi as i64) as usize
    }
    /// Uniform in `[lo, hi)`.
    pub fn real(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * ((self.next() >> 11) as f64 / (1u64 << 53) as f64)
    }
    /// Log-uniform in `[lo, hi)`.
    pub fn log_real(&mut self, lo: f64, hi: f64) -> f64 {
        self.real(lo.ln(), hi.ln()).exp()
    }
    /// One of `xs`, uniformly.
    pub fn pick<T: Copy>(&mut self, xs: &[T]) -> T {
        xs[(self.next() % xs.len() as u64) as usize]
    }
    /// A zero point, often at the ends of the range.
    pub fn zero_point(&mut self) -> i32 {
        match self.int(0, 5) {
            0 => -128,
            1 => 127,
            _ => self.int(-128, 127) as i32,
        }
    }
    /// `n` int8 codes, uniform over the whole range.
    pub fn codes(&mut self, n: usize) -> Vec<i8> {
        self.codes_in(n, -128, 127)
    }
    /// `n` int8 codes, uniform in `[lo, hi]`.
    pub fn codes_in(&mut self, n: usize, lo: i64, hi: i64) -> Vec<i8> {
        (0..n).map(|_| self.int(lo, hi) as i8).collect()
    }
    /// `n` int8 codes drawn as `how` says.
    pub fn codes8(&mut self, n: usize, how: Codes) -> Vec<i8> {
        let base = how.base(self, -128, 127);
        (0..n).map(|_| how.draw(self, base, -128, 127, 4) as i8).collect()
    }
    /// `n` int16 values drawn as `how` says ([`Codes::Small`]: `[-300, 300]`).
    pub fn codes16(&mut self, n: usize, how: Codes) -> Vec<i16> {
        let base = how.base(self, -32768, 32767);
        (0..n)
            .map(|_| how.draw(self, base, -32768, 32767, 300) as i16)
            .collect()
    }
}

/// How the codes of a tensor are drawn.
#[derive(Clone, Copy, Debug)]
pub enum Codes {
    /// Uniform over the type's range.
    Random,
    /// Every code the minimum.
    AllMin,
    /// Every code the maximum.
    AllMax,
    /// Only the two extremes.
    Ends,
    /// Near zero (int8: `[-4, 4]`, int16: `[-300, 300]`).
    Small,
    /// A few distinct values (constant runs, e.g. constant LayerNorm tokens).
    Few,
    /// Near one value: small differences.
    Near,
}

impl Codes {
    /// The value [`Codes::Few`] and [`Codes::Near`] stay at or near (drawn only for those).
    fn base(self, rng: &mut Rng, min: i64, max: i64) -> i64 {
        match self {
            Self::Few | Self::Near => rng.int(min, max),
            _ => 0,
        }
    }

    /// One code in `[min, max]`.
    fn draw(self, rng: &mut Rng, base: i64, min: i64, max: i64, small: i64) -> i64 {
        match self {
            Self::Random => rng.int(min, max),
            Self::AllMin => min,
            Self::AllMax => max,
            Self::Ends => {
                if rng.next() & 1 == 0 {
                    min
                } else {
                    max
                }
            }
            Self::Small => rng.int(-small, small),
            Self::Few => {
                if rng.next().is_multiple_of(8) {
                    rng.int(min, max)
                } else {
                    base
                }
            }
            Self::Near => (base + rng.int(-3, 3)).clamp(min, max),
        }
    }
}

/// [`Codes::Random`] half the time or more, each extreme kind one part in eight, and each of
/// `extra` (other kinds of a family's tests) one part.
pub fn codes_strategy(extra: &'static [Codes]) -> impl Strategy<Value = Codes> {
    let mut kinds = vec![
        (4 + extra.len() as u32 / 2, Just(Codes::Random).boxed()),
        (1, Just(Codes::AllMin).boxed()),
        (1, Just(Codes::AllMax).boxed()),
        (1, Just(Codes::Ends).boxed()),
    ];
    kinds.extend(extra.iter().map(|&c| (1, Just(c).boxed())));
    Union::new_weighted(kinds)
}

/// A zero point, the ends of the range often.
pub fn zero_point() -> impl Strategy<Value = i32> {
    prop_oneof![1 => Just(-128), 1 => Just(127), 1 => Just(0), 3 => -128i32..=127]
}

/// A valid multiplier anywhere in the valid range: zero, the extremes, raw fields, powers of two
/// from `from_real`, and few mantissa bits (exact ties of the rounding are frequent).
pub fn any_multiplier() -> impl Strategy<Value = Multiplier> {
    prop_oneof![
        1 => Just(Multiplier { mantissa: 0, shift: 0 }),
        1 => Just(Multiplier { mantissa: i32::MAX, shift: 30 }),
        1 => Just(Multiplier { mantissa: 1 << 30, shift: -31 }),
        1 => Just(Multiplier { mantissa: 1 << 30, shift: 30 }),
        1 => Just(Multiplier { mantissa: i32::MAX, shift: -31 }),
        8 => ((1i32 << 30)..=i32::MAX, -31i32..=30).prop_map(|(mantissa, shift)| Multiplier { mantissa, shift }),
        4 => (-45.0f64..29.9).prop_map(|e| Multiplier::from_real(2f64.powf(e)).unwrap()),
        3 => (0i32..8, -31i32..=30).prop_map(|(r, shift)| Multiplier { mantissa: (1 << 30) | (r << 27), shift }),
    ]
}

/// `Multiplier::from_real(2^e)` for `e` in `[lo, hi)` (a realistic ratio of scales), and small
/// dyadic ratios (1/4, 3/8, 5/2, ...: ties).
pub fn real_multiplier(lo: f64, hi: f64) -> impl Strategy<Value = Multiplier> {
    prop_oneof![
        3 => (lo..hi).prop_map(|e| Multiplier::from_real(2f64.powf(e)).unwrap()),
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

/// A channel count: around the vector widths (8, 16, 32, 64, 128) often, anything up to 300.
pub fn channels() -> impl Strategy<Value = usize> {
    prop_oneof![
        3 => prop::sample::select(vec![
            1usize, 2, 3, 7, 8, 9, 15, 16, 17, 24, 31, 32, 33, 47, 63, 64, 65, 96, 127, 128, 129, 136, 255, 256, 257,
        ]),
        2 => 1usize..=300,
    ]
}

/// Cut points of a split into parts (reduced modulo `total + 1` by
/// [`parts`](super::paths::parts)).
pub fn cuts() -> impl Strategy<Value = Vec<usize>> {
    prop::collection::vec(any::<usize>(), 0..5)
}
