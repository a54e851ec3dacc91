//! Integer-only LayerNorm (per token over C) and GroupNorm (per group of channels over the whole
//! NHWC map), int8 in and out, with a per-channel affine part and a fused clamp.
//!
//! # Arithmetic (exact definition)
//!
//! A *group* is the set of `N` values normalised together: the `C` channels of one token for
//! [`layer_norm_s8`], the `H·W·C/g` values of one channel group for [`group_norm_s8`]. With
//! `d = x − z_in` (the input scale cancels in a normalisation), in i64:
//!
//! ```text
//! S1 = Σ d,   S2 = Σ d²,   V = N·S2 − S1²  (= N²·σ², σ² the biased variance in code units, V ≥ 0)
//! ```
//!
//! The float normalised value `(d − S1/N) / sqrt(σ² + e)`, with `e = eps / s_in²` the epsilon in
//! code² units, equals `a / sqrt(V + e·N²)` with `a = N·d − S1` (an exact integer). The converter
//! stores `e` as `eps = round(e · 2^48)` ([`NormParams::eps`], [`eps_to_fixed`]).
//!
//! **Per group**, the inverse standard deviation ([`inverse_std`]):
//!
//! ```text
//! if V = 0: every a is 0: inv = 0 (the output is the affine offset β', as in float for eps > 0)
//! T   = V·2^48 + eps·N²                                   (u128, exact, T < 2^109)
//! L   = bit length of T;   k = floor((L − 61) / 2)        (k in [−6, 24])
//! T'  = T >> 2k  (or T << −2k when k < 0)                 (T' in [2^60, 2^62), a u64)
//! q   = isqrt(T')                                         (exact floor square root, q in [2^30, 2^31))
//! R   = floor((2^62 + q) / (2q))                          (2^61 / q rounded half up, in [2^30, 2^31])
//! inv = Multiplier { mantissa: R, shift: 12 − k }         (R = 2^31 is stored as 2^30 with shift + 1)
//! ```
//!
//! so that `inv = R · 2^(−19 − k) ≈ 2^18 / sqrt(V + e·N²)`.
//!
//! **Per channel** `c`, the offline constants are `γ'_c = γ_c / s_out` as a sign and a magnitude
//! multiplier `G_c = |γ'_c| · 2^(12 − 18)` (so `|γ'_c| < 2^16`: `G_c.shift ≤ 10`), and
//! `B_c = round(β_c / s_out · 2^12)`. Per (group, channel) the two multipliers are combined with
//! one rounding ([`mul_multipliers`]):
//!
//! ```text
//! P = inv.mantissa · G_c.mantissa                          (u64, in [2^60, 2^62))
//! P ≥ 2^61:  M = (P + 2^30) >> 31,  shift = inv.shift + G_c.shift
//! P < 2^61:  M = (P + 2^29) >> 30,  shift = inv.shift + G_c.shift − 1
//! M = 2^31 is stored as 2^30 with shift + 1; shift < −31 (or a zero factor) gives M = 0, shift = 0
//! ```
//!
//! `M_c ≈ |γ'_c| · 2^12 / sqrt(V + e·N²)`, and **per value**:
//!
//! ```text
//! t   = scale_rounded(γ_c < 0 ? −a : a, M_c) + B_c        (Q12 output codes, i64)
//! out = clamp(z_out + ((t + 2^11) >> 12), lo, hi)         (ties toward +inf; ReLU: lo = z_out)
//! ```
//!
//! Every rounding is spec 2's (ties toward +inf); the sign of γ is folded into `a` before
//! rounding, so a negative γ rounds the same way as a positive one. The normalised value itself is
//! never rounded: only the combined multiplier (relative precision about 2^-29) and the Q12 result.
//!
//! # Accuracy
//!
//! Relative to the exact `|γ'| / sqrt(V + e·N²)`, `M_c` errs by at most about `2^-29` (the floor
//! square root of `T'` below `2^-30`, `R`, `G_c` and the product each rounding at `2^-31`, the
//! truncation of `T` below `2^-60`) plus the Q48 epsilon's share, at most `N·2^-49` (the rounded
//! `eps` moves `T` by `N²·2^-49`, and `V ≥ N − 1` when `V > 0`). In output codes the error before
//! the final rounding is at most `|γ'·n|·(2^-29 + N·2^-49) + 2^-13 + 2^-13` (the rounding of `t` and
//! of `B_c`). For outputs inside the int8 range (`|γ'·n| ≤ 2^8`) and `N ≤ 2^22` this is below
//! `2^-11`, so the output equals the float LayerNorm / GroupNorm quantized with the same parameters
//! (rounded half up) except within `2^-11` of a rounding tie, where it differs by one code.
//!
//! `eps = 0` is allowed: a constant group then gives `β'` (float gives NaN).
//!
//! # Limits and overflow
//!
//! `N ≤ NORM_MAX_LEN = 2^22` values per group (else [`KernelError::DimensionTooLarge`] on
//! [`Dim::Length`]): then `N·S2 ≤ 65025·2^44 < 2^60` and `S1² < 2^60` fit an i64, and
//! `|a| ≤ 255·(N − 1) < 2^30` fits the i32 accumulator of [`scale_rounded`], negated too.
//! `e ≤ 2^16` code² ([`MAX_EPS_CODES`], so that `eps` fits a u64), `|γ'| < 2^16` and `|β'| < 2^19`
//! codes (checked offline; the kernel checks `G_c.shift ≤ 10`). Then `inv.shift ≤ 19` and the
//! combined shift is at most 30, a valid multiplier.

use core::fmt;

use core::ops::Range;

use crate::kernels::check_part;
use crate::kernels::{
    check_len, check_scratch, check_zero_point, checked_len, nonzero, Buffer, Dim, KernelError, Operand, OutputRange,
};
use crate::quant::{scale_rounded, Multiplier, MultiplierError};

/// Largest number of values normalised together (a token's channels, a group's `H·W·C/g`).
pub const NORM_MAX_LEN: usize = 1 << 22;

/// [`inverse_std`] is `2^INV_STD_BITS / sqrt(V + e·N²)`.
pub const INV_STD_BITS: i32 = 18;

/// Fraction bits of the affine result `t` before the final rounding.
pub const AFFINE_FRAC_BITS: i32 = 12;

/// Largest [`NormChannel::gamma`] shift: `|γ'| < 2^16`, so a combined multiplier stays valid.
pub const GAMMA_MAX_SHIFT: i32 = 10;

/// Fraction bits of [`NormParams::eps`] (code² units).
pub const EPS_FRAC_BITS: u32 = 48;

/// Largest epsilon in code² units (`eps / s_in²`) [`eps_to_fixed`] accepts: `2^16`, so that the
/// Q48 value fits a u64.
pub const MAX_EPS_CODES: f64 = (1u64 << 16) as f64;

/// Scratch bytes [`layer_norm_s8`] and [`group_norm_s8`] need, whatever the shape: 0.
pub fn scratch_bytes<S>(_shape: &S) -> usize {
    0
}

/// Why the offline builders could not represent a norm's parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum NormBuildError {
    /// `gamma`, `beta` and the storage for the per-channel constants differ in length.
    LengthMismatch {
        /// `gamma.len()`.
        gamma: usize,
        /// `beta.len()`.
        beta: usize,
        /// `storage.len()`.
        storage: usize,
    },
    /// A scale that is not finite and positive.
    InvalidScale(f64),
    /// An epsilon that is negative, not finite, or above [`MAX_EPS_CODES`] in code² units.
    InvalidEps(f64),
    /// `|γ_c| / s_out` is not finite or not below `2^16` (see [`GAMMA_MAX_SHIFT`]).
    Gamma {
        /// The channel.
        channel: usize,
        /// Why.
        error: MultiplierError,
    },
    /// `β_c / s_out · 2^12` is not finite or outside the i32 range.
    Beta {
        /// The channel.
        channel: usize,
        /// `β_c`.
        value: f64,
    },
}

impl fmt::Display for NormBuildError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::LengthMismatch { gamma, beta, storage } => write!(
                f,
                "norm gamma ({gamma}), beta ({beta}) and channel storage ({storage}) differ in length"
            ),
            Self::InvalidScale(s) => write!(f, "norm scale {s} is not finite and positive"),
            Self::InvalidEps(e) => write!(f, "norm epsilon {e} is negative, not finite or too large"),
            Self::Gamma { channel, error } => write!(f, "norm gamma of channel {channel}: {error}"),
            Self::Beta { channel, value } => write!(f, "norm beta {value} of channel {channel} is out of range"),
        }
    }
}

/// The per-channel affine constants of a norm: `γ' = γ / s_out` as sign and magnitude, and
/// `β' = β / s_out` in Q12.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NormChannel {
    /// `|γ_c| / s_out · 2^(12 − 18)`, shift at most [`GAMMA_MAX_SHIFT`]: combined with
    /// [`inverse_std`] it rescales `a` to Q12 output codes.
    pub gamma: Multiplier,
    /// True when `γ_c < 0`: `a` is negated before rescaling.
    pub gamma_negative: bool,
    /// `round(β_c / s_out · 2^12)` (half away from zero): the offset in Q12 output codes.
    pub beta: i32,
}

impl NormChannel {
    /// Offline (converter side, f64): the constants of one channel with weight `gamma`, bias
    /// `beta` and output scale `s_out`. `channel` only names the channel in errors.
    pub fn from_float(gamma: f64, beta: f64, s_out: f64, channel: usize) -> Result<Self, NormBuildError> {
        if !(s_out.is_finite() && s_out > 0.0) {
            return Err(NormBuildError::InvalidScale(s_out));
        }
        if !gamma.is_finite() {
            return Err(NormBuildError::Gamma {
                channel,
                error: MultiplierError::NotFiniteOrNegative(gamma),
            });
        }
        let scale = libm::pow(2.0, (AFFINE_FRAC_BITS - INV_STD_BITS) as f64);
        let magnitude = libm::fabs(gamma) / s_out * scale;
        let m = Multiplier::from_real(magnitude).map_err(|error| NormBuildError::Gamma { channel, error })?;
        if m.shift > GAMMA_MAX_SHIFT {
            return Err(NormBuildError::Gamma {
                channel,
                error: MultiplierError::TooLarge(gamma / s_out),
            });
        }
        let b = libm::round(beta / s_out * (1u32 << AFFINE_FRAC_BITS) as f64);
        if !(b.is_finite() && b >= i32::MIN as f64 && b <= i32::MAX as f64) {
            return Err(NormBuildError::Beta { channel, value: beta });
        }
        Ok(Self {
            gamma: m,
            gamma_negative: gamma < 0.0 && m.mantissa != 0,
            beta: b as i32,
        })
    }
}

/// Offline (converter side, f64): `round(eps / s_in² · 2^48)`, the epsilon of [`NormParams::eps`].
pub fn eps_to_fixed(eps: f64, s_in: f64) -> Result<u64, NormBuildError> {
    if !(s_in.is_finite() && s_in > 0.0) {
        return Err(NormBuildError::InvalidScale(s_in));
    }
    let e = eps / (s_in * s_in);
    if !(e.is_finite() && (0.0..=MAX_EPS_CODES).contains(&e)) {
        return Err(NormBuildError::InvalidEps(eps));
    }
    let q = libm::round(e * libm::pow(2.0, EPS_FRAC_BITS as f64));
    // e ≤ 2^16 gives q ≤ 2^64, and 2^64 itself saturates (a relative change of 2^-64).
    Ok(if q >= u64::MAX as f64 { u64::MAX } else { q as u64 })
}

/// Quantized parameters of [`layer_norm_s8`] and [`group_norm_s8`]. The per-channel constants are
/// borrowed: the converter (or a test) owns them.
#[derive(Clone, Copy, Debug)]
pub struct NormParams<'a> {
    /// Input zero point `z_in`, in `[-128, 127]`.
    pub input_zero_point: i32,
    /// Output zero point `z_out`, in `[-128, 127]`.
    pub output_zero_point: i32,
    /// `round(eps / s_in² · 2^48)`: the epsilon in Q48 code² units ([`eps_to_fixed`]).
    pub eps: u64,
    /// One entry per channel.
    pub channels: &'a [NormChannel],
    /// Output clamp (fused ReLU: [`OutputRange::relu`]).
    pub range: OutputRange,
}

/// The parameters of [`layer_norm_s8`].
pub type LayerNormParams<'a> = NormParams<'a>;

/// The parameters of [`group_norm_s8`].
pub type GroupNormParams<'a> = NormParams<'a>;

impl<'a> NormParams<'a> {
    /// Offline (converter side, f64): parameters of a LayerNorm / GroupNorm with weight `gamma`,
    /// bias `beta` and epsilon `eps`, for input `(s_in, z_in)` and output `(s_out, z_out)`
    /// (`real = s·(q − z)`), no clamp (see [`NormParams::with_range`]). The per-channel constants
    /// are written to `storage` (one entry per channel), which the result borrows. Zero points are
    /// checked by the kernel.
    pub fn from_float(
        gamma: &[f32],
        beta: &[f32],
        input: (f64, i32),
        output: (f64, i32),
        eps: f64,
        storage: &'a mut [NormChannel],
    ) -> Result<Self, NormBuildError> {
        if gamma.len() != beta.len() || gamma.len() != storage.len() {
            return Err(NormBuildError::LengthMismatch {
                gamma: gamma.len(),
                beta: beta.len(),
                storage: storage.len(),
            });
        }
        let eps = eps_to_fixed(eps, input.0)?;
        for (channel, ((slot, &g), &b)) in storage.iter_mut().zip(gamma).zip(beta).enumerate() {
            *slot = NormChannel::from_float(g as f64, b as f64, output.0, channel)?;
        }
        Ok(Self {
            input_zero_point: input.1,
            output_zero_point: output.1,
            eps,
            channels: storage,
            range: OutputRange::FULL,
        })
    }

    /// The same parameters with the output clamp `range`.
    pub const fn with_range(mut self, range: OutputRange) -> Self {
        self.range = range;
        self
    }

    /// Checks zero points, the clamp, one channel entry per channel and their multipliers (valid,
    /// shift at most [`GAMMA_MAX_SHIFT`]).
    pub fn check(&self, channels: usize) -> Result<(), KernelError> {
        check_zero_point(Operand::Input, self.input_zero_point)?;
        check_zero_point(Operand::Output, self.output_zero_point)?;
        self.range.check()?;
        check_len(Buffer::Weights, channels, self.channels.len())?;
        for (index, ch) in self.channels.iter().enumerate() {
            if !ch.gamma.is_valid() || ch.gamma.shift > GAMMA_MAX_SHIFT {
                return Err(KernelError::InvalidMultiplier {
                    operand: Operand::Output,
                    index,
                });
            }
        }
        Ok(())
    }
}

/// Exact floor square root of a u64 (digit by digit, integer only).
///
/// Always 32 digit steps with selects, not branches: the time does not depend on `x`
/// (docs/timing.md). Starting at `bit = 2^62` whatever `x` is gives the same root as starting at
/// the highest power of 4 not above `x`: while `bit > x ≥ rem`, `root` is 0 and a step only shifts
/// it (0 stays 0) and `bit`.
pub fn isqrt_u64(x: u64) -> u64 {
    let mut rem = x;
    let mut root = 0u64;
    for step in 0..32 {
        let bit = 1u64 << (62 - 2 * step);
        // The textbook loop's sum: it does not overflow for any u64 x.
        let trial = root + bit;
        let take = rem >= trial;
        rem = core::hint::select_unpredictable(take, rem - trial.min(rem), rem);
        root = core::hint::select_unpredictable(take, (root >> 1) + bit, root >> 1);
    }
    root
}

/// The multiplier `inv ≈ 2^18 / sqrt(V + e·N²)` of a group of `n` values with `Σd = s1`,
/// `Σd² = s2` and Q48 epsilon `eps` (see the [module documentation](self)); `None` when
/// `V = n·s2 − s1² ≤ 0` (all values equal). Exact as documented for `1 ≤ n ≤ NORM_MAX_LEN` and `|d| ≤ 255`; other arguments give an
/// unspecified (valid, panic-free) result.
pub fn inverse_std(n: usize, s1: i64, s2: i64, eps: u64) -> Option<Multiplier> {
    inverse_std_with(n, s1, s2, eps, isqrt_u64)
}

/// [`inverse_std`] with `isqrt` for the floor square root: the SIMD paths pass their exact fast
/// square roots (an f64 estimate corrected by [`isqrt_correct`]), so every statement but the root
/// is this one and the results are equal for every argument.
#[inline(always)]
pub(crate) fn inverse_std_with(n: usize, s1: i64, s2: i64, eps: u64, isqrt: impl Fn(u64) -> u64) -> Option<Multiplier> {
    // No data-dependent branch (docs/timing.md): a constant group (`V ≤ 0`) runs the statements
    // below on `V = 1` and the result is dropped at the end, and the normalising shift and the
    // carry are selects, so every group costs the same instructions.
    let v = (n as i64).saturating_mul(s2).saturating_sub(s1.saturating_mul(s1));
    let varies = v > 0;
    let v = v.max(1);
    let n = n as u128;
    let t = ((v as u128) << EPS_FRAC_BITS).saturating_add((eps as u128).saturating_mul(n.saturating_mul(n)));
    // v ≥ 1, so t ≥ 2^48: bit length in [49, 128], k in [−6, 33], shift in [−21, 19].
    let bits = 128 - t.leading_zeros() as i32;
    let k = (bits - 61).div_euclid(2);
    // t >> 2k for k ≥ 0, t << −2k for k < 0: one of the two shifts is by 0.
    let t_norm = ((t >> (2 * k).max(0)) << (-2 * k).max(0)) as u64;
    let q = isqrt(t_norm).max(1);
    let r = ((1u64 << 62) + q) / (2 * q);
    let shift = INV_STD_BITS + EPS_FRAC_BITS as i32 / 2 - 30 - k;
    let carry = r >= 1 << 31;
    let m = Multiplier {
        mantissa: core::hint::select_unpredictable(carry, 1 << 30, r as i32),
        shift: shift + carry as i32,
    };
    // A select, not `then_some`: the compiler would branch around the division for `V ≤ 0`.
    core::hint::select_unpredictable(varies, Some(m), None)
}

/// `⌊√x⌋` from an estimate `root` within one of it (the f64 square root of `x`, saturated to an
/// integer): the integer correction that makes the SIMD paths' fast square roots exact.
///
/// One conditional step down and one up, as selects (no data-dependent branch, docs/timing.md):
/// enough because the estimate is within one. `x` rounds to f64 with relative error at most
/// 2^−53 and `fsqrt` is correctly rounded, so `|√(f64 x) rounded − √x| ≤ 2^−52 · √x < 2^−20`
/// (`√x < 2^32`), and its truncation lies in `⌊√x⌋ − 1 ..= ⌊√x⌋ + 1` (checked against
/// [`isqrt_u64`] by the SIMD paths' tests, `check_isqrt`).
#[inline(always)]
#[cfg_attr(not(any(target_arch = "x86_64", target_arch = "aarch64")), allow(dead_code))]
pub(crate) fn isqrt_correct(x: u64, root: u64) -> u64 {
    let sq = |q: u64| q as u128 * q as u128;
    let q = root; // q ≤ 2^32
    let q = q - (sq(q) > x as u128) as u64;
    q + (sq(q + 1) <= x as u128) as u64
}

/// The product of two multipliers with one rounding (module documentation): `M` with
/// `M·2^(shift − 31) ≈ x · y`. A zero factor, or a product below `2^-32`, gives `(0, 0)`, exact for
/// every accumulator below `2^30` in magnitude. Valid for valid factors whose shifts sum to at most
/// 30 (the kernels' case); other factors give an unspecified but panic-free result.
pub fn mul_multipliers(x: Multiplier, y: Multiplier) -> Multiplier {
    const ZERO: Multiplier = Multiplier { mantissa: 0, shift: 0 };
    if x.mantissa <= 0 || y.mantissa <= 0 {
        return ZERO;
    }
    let p = x.mantissa as u64 * y.mantissa as u64;
    let (mut m, mut shift) = if p >= 1 << 61 {
        ((p + (1 << 30)) >> 31, x.shift + y.shift)
    } else {
        ((p + (1 << 29)) >> 30, x.shift + y.shift - 1)
    };
    if m >= 1 << 31 {
        m = 1 << 30;
        shift += 1;
    }
    if shift < crate::quant::MIN_SHIFT {
        return ZERO;
    }
    Multiplier {
        mantissa: m.min(i32::MAX as u64) as i32,
        shift,
    }
}

/// The combined multiplier of one (group, channel): `inv ⊗ G_c`, or 0 for a constant group.
#[inline]
fn channel_multiplier(inv: Option<Multiplier>, ch: &NormChannel) -> Multiplier {
    match inv {
        None => Multiplier { mantissa: 0, shift: 0 },
        Some(inv) => mul_multipliers(inv, ch.gamma),
    }
}

/// The affine part and the final rounding of one value with `a = N·d − S1` (module
/// documentation).
#[inline]
fn affine(a: i64, m: Multiplier, ch: &NormChannel, z_out: i32, range: OutputRange) -> i8 {
    // |a| < 2^30 for valid groups (module documentation); the clamp only keeps the cast exact.
    let a = a.clamp(-(1 << 30), 1 << 30) as i32;
    let signed = if ch.gamma_negative { -a } else { a };
    let t = scale_rounded(signed, m) + ch.beta as i64;
    let y = z_out as i64 + ((t + (1 << (AFFINE_FRAC_BITS - 1))) >> AFFINE_FRAC_BITS);
    y.clamp(range.lo as i64, range.hi as i64) as i8
}

/// Shape of [`layer_norm_s8`]: `tokens` rows of `channels` values (`[tokens][channels]`, e.g. the
/// pixels of an NHWC map), each row normalised over its channels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LayerNormShape {
    /// Rows (tokens, pixels).
    pub tokens: usize,
    /// Channels per token, at most [`NORM_MAX_LEN`].
    pub channels: usize,
}

/// LayerNorm over the channels of each token (exact arithmetic in the
/// [module documentation](self)). `input` and `output` are `[tokens][channels]`; `params.channels`
/// has one entry per channel.
///
/// The same as [`layer_norm_s8_part`] on all `tokens` rows.
pub fn layer_norm_s8(
    shape: &LayerNormShape,
    params: &NormParams<'_>,
    input: &[i8],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    layer_norm_s8_part(shape, params, input, 0..shape.tokens, output, scratch)
}

/// Checks every argument of a layer norm writing the tokens `tokens` into a part of `out_len`
/// codes, with `scratch = (required, passed)` bytes: the checks of [`layer_norm_s8_part`], in its
/// order, shared by every implementation.
pub(crate) fn check_layer_norm(
    shape: &LayerNormShape,
    params: &NormParams<'_>,
    input_len: usize,
    tokens: &Range<usize>,
    out_len: usize,
    scratch: (usize, usize),
) -> Result<(), KernelError> {
    let &LayerNormShape {
        tokens: total,
        channels,
    } = shape;
    nonzero(total, Dim::Tokens)?;
    nonzero(channels, Dim::InputChannels)?;
    if channels > NORM_MAX_LEN {
        return Err(KernelError::DimensionTooLarge {
            dim: Dim::Length,
            max: NORM_MAX_LEN,
        });
    }
    let len = checked_len(Buffer::Input, &[total, channels])?;
    check_len(Buffer::Input, len, input_len)?;
    check_part(tokens, total)?;
    // tokens.len() ≤ total, so the product is at most `len`.
    check_len(Buffer::Output, tokens.len() * channels, out_len)?;
    check_scratch(scratch.0, scratch.1)?;
    params.check(channels)
}

/// Tokens `tokens` (rows, `tokens.end ≤ shape.tokens`) of [`layer_norm_s8`]: the codes it writes to
/// `output[tokens.start · C .. tokens.end · C]`, written to `out_part` (exactly `tokens.len() · C`
/// codes). `input` is the whole `[tokens][channels]` tensor. All arguments are checked before
/// `out_part` is written; an empty part is accepted; a part outside `0..shape.tokens` is
/// [`KernelError::PartRange`].
pub fn layer_norm_s8_part(
    shape: &LayerNormShape,
    params: &NormParams<'_>,
    input: &[i8],
    tokens: Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    check_layer_norm(
        shape,
        params,
        input.len(),
        &tokens,
        out_part.len(),
        (scratch_bytes(shape), scratch.len()),
    )?;
    let channels = shape.channels;
    let (z_in, z_out) = (params.input_zero_point, params.output_zero_point);
    let n = channels as i64;
    let rows = &input[tokens.start * channels..tokens.end * channels];
    for (x, out) in rows.chunks_exact(channels).zip(out_part.chunks_exact_mut(channels)) {
        let (mut s1, mut s2) = (0i64, 0i64);
        for &v in x {
            let d = (v as i32 - z_in) as i64;
            s1 += d;
            s2 += d * d;
        }
        let inv = inverse_std(channels, s1, s2, params.eps);
        for ((o, &v), ch) in out.iter_mut().zip(x).zip(params.channels) {
            let a = n * (v as i32 - z_in) as i64 - s1;
            *o = affine(a, channel_multiplier(inv, ch), ch, z_out, params.range);
        }
    }
    Ok(())
}

/// Shape of [`group_norm_s8`]: an `[in_h][in_w][channels]` map whose channels form `groups`
/// consecutive groups of `channels / groups`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GroupNormShape {
    /// Height.
    pub in_h: usize,
    /// Width.
    pub in_w: usize,
    /// Channels, a multiple of `groups`.
    pub channels: usize,
    /// Groups (≥ 1).
    pub groups: usize,
}

impl GroupNormShape {
    /// Values per group, `in_h · in_w · channels / groups`, checked to be at most
    /// [`NORM_MAX_LEN`].
    pub fn group_len(&self) -> Result<usize, KernelError> {
        nonzero(self.in_h, Dim::InputHeight)?;
        nonzero(self.in_w, Dim::InputWidth)?;
        nonzero(self.channels, Dim::InputChannels)?;
        nonzero(self.groups, Dim::Groups)?;
        if !self.channels.is_multiple_of(self.groups) {
            return Err(KernelError::NotDivisible {
                dim: Dim::InputChannels,
                divisor: self.groups,
            });
        }
        let too_large = KernelError::DimensionTooLarge {
            dim: Dim::Length,
            max: NORM_MAX_LEN,
        };
        let n =
            checked_len(Buffer::Input, &[self.in_h, self.in_w, self.channels / self.groups]).map_err(|_| too_large)?;
        if n > NORM_MAX_LEN {
            return Err(too_large);
        }
        Ok(n)
    }
}

/// GroupNorm (exact arithmetic in the [module documentation](self)): group `g` holds channels
/// `g·C/groups .. (g + 1)·C/groups` of every pixel; the affine part is per channel.
/// `input` and `output` are `[in_h][in_w][channels]`.
pub fn group_norm_s8(
    shape: &GroupNormShape,
    params: &NormParams<'_>,
    input: &[i8],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let group_len = shape.group_len()?;
    let &GroupNormShape { channels, groups, .. } = shape;
    let len = checked_len(Buffer::Input, &[shape.in_h, shape.in_w, channels])?;
    check_len(Buffer::Input, len, input.len())?;
    check_len(Buffer::Output, len, output.len())?;
    check_scratch(scratch_bytes(shape), scratch.len())?;
    params.check(channels)?;
    let (z_in, z_out) = (params.input_zero_point, params.output_zero_point);
    let per_group = channels / groups;
    let n = group_len as i64;
    for g in 0..groups {
        let first = g * per_group;
        let (mut s1, mut s2) = (0i64, 0i64);
        for x in input.chunks_exact(channels) {
            for &v in &x[first..][..per_group] {
                let d = (v as i32 - z_in) as i64;
                s1 += d;
                s2 += d * d;
            }
        }
        let inv = inverse_std(group_len, s1, s2, params.eps);
        let affine_g = &params.channels[first..][..per_group];
        for (x, out) in input.chunks_exact(channels).zip(output.chunks_exact_mut(channels)) {
            let out = &mut out[first..][..per_group];
            for ((o, &v), ch) in out.iter_mut().zip(&x[first..][..per_group]).zip(affine_g) {
                let a = n * (v as i32 - z_in) as i64 - s1;
                // The combined multiplier depends on (group, channel) only; an optimized kernel
                // computes it once per group and channel.
                *o = affine(a, channel_multiplier(inv, ch), ch, z_out, params.range);
            }
        }
    }
    Ok(())
}

/// Test support for the SIMD paths' fast roots: xorshift64.
#[cfg(test)]
struct TestRng(u64);

/// `n` test iterations natively, `n / 100` under Miri (pure integer arithmetic: what Miri checks
/// here is the same on every iteration, and 200 000 of them take hours interpreted).
#[cfg(test)]
const fn iterations(n: u32) -> u32 {
    if cfg!(miri) {
        n / 100
    } else {
        n
    }
}

#[cfg(test)]
impl TestRng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
}

/// Asserts `isqrt_fast(x) = ⌊√x⌋` on small values, squares and their neighbours, and random values
/// (the SIMD paths' unit tests call it with their fast root).
#[cfg(test)]
pub(crate) fn check_isqrt(isqrt_fast: impl Fn(u64) -> u64) {
    let mut rng = TestRng(0x1234_5678_9abc_def1);
    let check = |x: u64| assert_eq!(isqrt_fast(x), isqrt_u64(x), "{x}");
    for x in 0..u64::from(iterations(10_000)) {
        check(x);
    }
    for q in [
        1u64 << 30,
        (1 << 30) + 1,
        (1 << 31) - 1,
        1 << 31,
        (1 << 32) - 1,
        3_037_000_499,
        123_456_789,
    ] {
        let sq = q * q;
        for x in [sq - 1, sq, sq + 1, sq + 2 * q, sq.saturating_add(2 * q + 1)] {
            check(x);
        }
    }
    check(u64::MAX);
    for _ in 0..iterations(200_000) {
        let x = rng.next();
        check(x >> (rng.next() % 64));
        // The kernel's range [2^60, 2^62), squares and neighbours of squares in it.
        let t = (1u64 << 60) + (rng.next() >> 3) % (3u64 << 60);
        check(t);
        let q = isqrt_u64(t);
        check(q * q);
        check(q * q - 1);
    }
}

/// Asserts `inverse_std_fast = inverse_std` on in-range and arbitrary arguments.
#[cfg(test)]
pub(crate) fn check_inverse_std(inverse_std_fast: impl Fn(usize, i64, i64, u64) -> Option<Multiplier>) {
    let mut rng = TestRng(0x0bad_cafe_dead_beef);
    for _ in 0..iterations(200_000) {
        let n = match rng.next() % 4 {
            0 => 1 + (rng.next() % 8) as usize,
            1 => 1 + (rng.next() % 1024) as usize,
            _ => 1 + (rng.next() % (1 << 22)) as usize,
        };
        // Sums of n values d in [-255, 255]: |S1| ≤ 255 n, S1² / n ≤ S2 ≤ 255² n.
        let s1 = (rng.next() % (511 * n as u64 + 1)) as i64 - 255 * n as i64;
        let lo = (s1 * s1) / n as i64;
        let s2 = lo + (rng.next() % ((65025 * n as i64 - lo + 1) as u64)) as i64;
        let eps = match rng.next() % 4 {
            0 => 0,
            1 => u64::MAX,
            _ => rng.next() >> (rng.next() % 64),
        };
        assert_eq!(
            inverse_std_fast(n, s1, s2, eps),
            inverse_std(n, s1, s2, eps),
            "{n} {s1} {s2} {eps}"
        );
    }
    // Arbitrary (out of range) arguments as well.
    for _ in 0..50_000 {
        let (n, s1, s2, eps) = (
            rng.next() as usize % (1 << 23),
            rng.next() as i64,
            rng.next() as i64,
            rng.next(),
        );
        assert_eq!(inverse_std_fast(n, s1, s2, eps), inverse_std(n, s1, s2, eps));
    }
}
