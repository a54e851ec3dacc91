//! Fixed-point requantization, the one rounding mode of quantization spec section 2.
//!
//! A real multiplier `m = s_in · s_w / s_out` is stored as `(M, shift)` with `m ≈ M · 2^(shift − 31)`
//! and `M` in `[2^30, 2^31)`. On target an int32 accumulator is rescaled with a single rounding,
//! ties toward +infinity:
//!
//! ```text
//! t = 31 − shift;   y = (acc · M + 2^(t − 1)) >> t      (64-bit, arithmetic shift)
//! ```
//!
//! then offset by the output zero point and clamped. Every SIMD kernel of a later issue must give
//! exactly these bits; [`requantize`] is the oracle.

use core::fmt;

/// Smallest stored shift: below it `|acc · m| < 1/2` for every int32 `acc`, so `(0, 0)` is exact.
pub const MIN_SHIFT: i32 = -31;

/// Largest representable shift (`t = 1`).
pub const MAX_SHIFT: i32 = 30;

/// A requantization multiplier `M · 2^(shift − 31)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Multiplier {
    /// Q31 mantissa in `[2^30, 2^31)`, or 0 for a multiplier that rounds every int32 to 0.
    pub mantissa: i32,
    /// Power of two, in `[MIN_SHIFT, MAX_SHIFT]`.
    pub shift: i32,
}

/// Why a real multiplier cannot be represented.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MultiplierError {
    /// Negative, NaN or infinite.
    NotFiniteOrNegative(f64),
    /// `m ≥ 2^30`: the shift would exceed [`MAX_SHIFT`].
    TooLarge(f64),
}

impl fmt::Display for MultiplierError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NotFiniteOrNegative(m) => write!(f, "requantization multiplier {m} is negative or not finite"),
            Self::TooLarge(m) => write!(
                f,
                "requantization multiplier {m} is too large (shift above {MAX_SHIFT})"
            ),
        }
    }
}

impl Multiplier {
    /// The offline decomposition of spec 2 (converter side): `m = q · 2^e` with `q` in
    /// `[0.5, 1)` (frexp), `M = round(q · 2^31)`, renormalised when the rounding reaches `2^31`.
    pub fn from_real(m: f64) -> Result<Self, MultiplierError> {
        if !m.is_finite() || m < 0.0 {
            return Err(MultiplierError::NotFiniteOrNegative(m));
        }
        if m == 0.0 {
            return Ok(Self { mantissa: 0, shift: 0 });
        }
        let (q, mut e) = libm::frexp(m);
        let mut mantissa = libm::round(q * (1u64 << 31) as f64) as i64;
        if mantissa == 1i64 << 31 {
            mantissa = 1 << 30;
            e += 1;
        }
        if e < MIN_SHIFT {
            return Ok(Self { mantissa: 0, shift: 0 });
        }
        if e > MAX_SHIFT {
            return Err(MultiplierError::TooLarge(m));
        }
        Ok(Self {
            mantissa: mantissa as i32,
            shift: e,
        })
    }

    /// True when the fields are in the ranges a converter can produce (checked on blob load).
    pub fn is_valid(&self) -> bool {
        let zero = self.mantissa == 0 && self.shift == 0;
        let normal = self.mantissa >= 1 << 30 && (MIN_SHIFT..=MAX_SHIFT).contains(&self.shift);
        zero || normal
    }

    /// The real value this multiplier stands for (for reports).
    pub fn to_real(self) -> f64 {
        self.mantissa as f64 * libm::pow(2.0, (self.shift - 31) as f64)
    }
}

/// `round(acc · m)` with ties toward +infinity, as a 64-bit value (no clamping).
///
/// Exact for every `acc` and every valid multiplier ([`Multiplier::is_valid`]): `|acc · M| < 2^62` and the rounding term is at
/// most `2^61`, so nothing overflows an i64.
#[inline]
pub fn scale_rounded(acc: i32, m: Multiplier) -> i64 {
    // Valid multipliers give t in [1, 62]; the clamp only keeps an unchecked one from panicking.
    let t = (31 - m.shift).clamp(1, 62);
    let prod = acc as i64 * m.mantissa as i64;
    (prod + (1i64 << (t - 1))) >> t
}

/// Requantizes an accumulator to an output code: rescale, add the zero point, clamp to
/// `[lo, hi]` (a fused ReLU is a clamp with `lo = zero_point`).
#[inline]
pub fn requantize(acc: i32, m: Multiplier, zero_point: i32, lo: i32, hi: i32) -> i32 {
    let y = scale_rounded(acc, m) + zero_point as i64;
    y.clamp(lo as i64, hi as i64) as i32
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `floor(acc · M / 2^t + 1/2)` in exact 128-bit arithmetic.
    fn exact(acc: i32, m: Multiplier) -> i128 {
        let t = 31 - m.shift;
        let num = acc as i128 * m.mantissa as i128;
        let den = 1i128 << t;
        (2 * num + den).div_euclid(2 * den)
    }

    #[test]
    fn decomposition_matches_frexp_rule() {
        let m = Multiplier::from_real(0.75).unwrap();
        assert_eq!(
            m,
            Multiplier {
                mantissa: 3 << 29,
                shift: 0
            }
        );
        let m = Multiplier::from_real(1.0).unwrap();
        assert_eq!(
            m,
            Multiplier {
                mantissa: 1 << 30,
                shift: 1
            }
        );
        // q just below 1 rounds to 2^31: renormalised.
        let m = Multiplier::from_real(1.0 - 1e-12).unwrap();
        assert_eq!(
            m,
            Multiplier {
                mantissa: 1 << 30,
                shift: 1
            }
        );
        assert_eq!(
            Multiplier::from_real(0.0).unwrap(),
            Multiplier { mantissa: 0, shift: 0 }
        );
        // Below 2^-32 every product rounds to 0: stored as (0, 0).
        assert_eq!(
            Multiplier::from_real(1e-12).unwrap(),
            Multiplier { mantissa: 0, shift: 0 }
        );
        assert!(matches!(
            Multiplier::from_real(2f64.powi(30)),
            Err(MultiplierError::TooLarge(_))
        ));
        assert!(Multiplier::from_real(2f64.powi(29)).is_ok());
        assert!(matches!(
            Multiplier::from_real(-1.0),
            Err(MultiplierError::NotFiniteOrNegative(_))
        ));
        assert!(matches!(
            Multiplier::from_real(f64::NAN),
            Err(MultiplierError::NotFiniteOrNegative(_))
        ));
        for x in [1e-9, 3.7e-4, 0.01, 0.5, 0.999, 1.5, 1234.5] {
            let m = Multiplier::from_real(x).unwrap();
            assert!(m.is_valid());
            assert!((m.to_real() - x).abs() <= x * 1e-9, "{x}: {}", m.to_real());
        }
    }

    #[test]
    fn ties_round_toward_plus_infinity() {
        let half = Multiplier::from_real(0.5).unwrap();
        assert_eq!(scale_rounded(5, half), 3); // 2.5 -> 3
        assert_eq!(scale_rounded(-5, half), -2); // -2.5 -> -2
        assert_eq!(scale_rounded(3, half), 2); // 1.5 -> 2
        assert_eq!(scale_rounded(-3, half), -1); // -1.5 -> -1
        assert_eq!(scale_rounded(-4, half), -2);
    }

    #[test]
    fn extremes_do_not_overflow() {
        let accs = [i32::MIN, i32::MIN + 1, -1, 0, 1, i32::MAX - 1, i32::MAX];
        let mantissas = [1 << 30, (1 << 30) + 1, i32::MAX];
        for shift in [MIN_SHIFT, MIN_SHIFT + 1, -1, 0, 1, MAX_SHIFT - 1, MAX_SHIFT] {
            for mantissa in mantissas {
                let m = Multiplier { mantissa, shift };
                for acc in accs {
                    assert_eq!(
                        scale_rounded(acc, m) as i128,
                        exact(acc, m),
                        "acc {acc} M {mantissa} shift {shift}"
                    );
                }
            }
        }
        let zero = Multiplier { mantissa: 0, shift: 0 };
        for acc in accs {
            assert_eq!(scale_rounded(acc, zero), 0);
        }
        // Largest multiplier on the largest accumulator saturates instead of wrapping.
        let big = Multiplier {
            mantissa: i32::MAX,
            shift: MAX_SHIFT,
        };
        assert_eq!(requantize(i32::MAX, big, 0, -128, 127), 127);
        assert_eq!(requantize(i32::MIN, big, 0, -128, 127), -128);
    }

    #[test]
    fn pseudo_random_agreement_with_exact_rounding() {
        let mut s = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s
        };
        // 1/100 of the values under Miri (scripts/miri.sh): pure arithmetic, hours interpreted.
        for _ in 0..if cfg!(miri) { 2_000 } else { 200_000 } {
            let acc = next() as i32;
            let mantissa = ((next() as u32) >> 1 | (1 << 30)) as i32;
            let shift = (next() % 62) as i32 - 31;
            let m = Multiplier { mantissa, shift };
            assert_eq!(scale_rounded(acc, m) as i128, exact(acc, m));
        }
    }

    #[test]
    fn clamp_and_zero_point() {
        let m = Multiplier::from_real(0.25).unwrap();
        assert_eq!(requantize(400, m, -10, -128, 127), 90);
        assert_eq!(requantize(4000, m, -10, -128, 127), 127);
        assert_eq!(requantize(-4000, m, -10, -128, 127), -128);
        // Fused ReLU: clamp below at the zero point.
        assert_eq!(requantize(-40, m, -10, -10, 127), -10);
        assert!(!Multiplier { mantissa: 5, shift: 0 }.is_valid());
        assert!(!Multiplier {
            mantissa: 1 << 30,
            shift: 31
        }
        .is_valid());
    }
}
