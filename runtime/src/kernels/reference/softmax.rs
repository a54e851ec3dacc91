//! Exact integer softmax of one row (quantization spec 3), shared by window attention, the CTA
//! attention matrix and convex upsampling's normalisation rules.
//!
//! # Formats
//!
//! - **Logits**: i32 in steps of `2^−L_FRAC` nat, [`L_FRAC`] = 10 (1/1024 nat). Range ±2^21 nats,
//!   far beyond any logit of the network; the Swin shift mask −100 is [`MASK_LOGIT`] = −102 400.
//!   A kernel's scale (`s_q · s_k · scale`) is folded into the multiplier that brings its int32
//!   dot products into this domain, so the exp tables below are one set of `const` tables,
//!   independent of every scale.
//! - **Probabilities**: u16 with `real = p / 65535` ([`PROB_ONE`] = 65535 is exactly 1.0). Chosen
//!   over Q16 (65536 = 1.0 saturated to 65535) because 1.0 is representable, so a row dominated by
//!   one key gives exactly 1.0 (and attention reproduces that key's value exactly); and because
//!   `p ≤ 65535` holds by construction (below), so no clamp is needed. The step 1/65535 costs
//!   nothing: it folds into the consumer's requantization multiplier `s_v / (65535 · s_out)`.
//!   16 bits, not 8: a 4800-key row has most probabilities far below 1/256.
//! - **Exponentials**: u32 in Q31 (`2^31` = 1.0); the row sum is a u64.
//!
//! # Exact definition
//!
//! For a row of `N ≥ 1` logits `l_i`:
//!
//! ```text
//! m   = max_i l_i
//! d_i = m − l_i                                   in [0, 2^32) (u32)
//! e_i = exp_q31(d_i)                              ≈ 2^31 · exp(−d_i / 1024), see below
//! S   = Σ_i e_i                                   (u64, saturating; S ≥ e(0) = 2^31)
//! R   = ⌊65535 · 2^46 / S⌋                        (one integer division per row)
//! p_i = (e_i · R + 2^45) >> 46                    (u64; round to nearest, ties toward +inf)
//! ```
//!
//! `exp_q31(d)` ([`exp_q31`]) is an integer-only product of two table entries,
//! `exp(−d/1024) = exp(−h/4) · exp(−l/1024)` with `h = d >> 8`, `l = d & 255`:
//!
//! ```text
//! d ≥ 22 784 (= 89 · 256, 22.25 nats):  e = 0
//! otherwise:  e = (M[h] · LO[l] + 2^(30 + S[h])) >> (31 + S[h])          (u64, one rounding)
//!   LO[l] = round(2^31 · exp(−l/1024))                    [`EXP_LO`], 256 entries in (2^30, 2^31]
//!   M[h]  = round(2^(31 + S[h]) · exp(−h/4)) ∈ [2^31, 2^32)   [`EXP_HI_MANTISSA`], 89 entries
//!   S[h]  = the shift ≥ 0 that puts M[h] in that range       [`EXP_HI_SHIFT`], 0 ..= 32
//! ```
//!
//! `M · LO < 2^63` and the rounding term is at most `2^62`, so the u64 cannot overflow; the shift
//! is at most 63. `e(0) = 2^31` exactly. The high factor is stored as a 32-bit mantissa with its
//! own shift (a small float) so that the product keeps 31 significant bits in the tail too: with a
//! plain Q31 high table the tail entries are a few units and `e(d)` stops being non-increasing
//! (it rises at d = 18 944, 20 224, 20 992). The cut-off is the natural underflow:
//! `2^31 · exp(−22.25) = 0.466 < 1/2`, so every `e` beyond rounds to 0 anyway.
//!
//! The tables are `const` here (they depend on no scale). They were generated with 80-digit
//! decimal arithmetic; every entry is at least 8.6·10⁻⁴ away from a rounding tie, so the test
//! suite re-derives each one exactly with f64 `libm::exp`.
//!
//! # Properties (proved here, checked by `tests/kernels_attention.rs`)
//!
//! - **No overflow, no saturation needed**: `S ≥ 2^31` (the maximum contributes `e(0)`), so
//!   `R ≤ 65535 · 2^15` and `e_i · R ≤ 65535 · 2^46`; with the rounding term below `2^63`.
//!   `e_i · R / 2^46 ≤ 65535 · e_i / S ≤ 65535`, so `p_i ≤ 65535` fits the u16. `S` cannot
//!   saturate for `N < 2^33`.
//! - **Exp error**: `η = max_d |e(d) − 2^31 · exp(−d/1024)| = 0.952` units of `2^−31` (at
//!   d = 578), measured over every `d` (the tail below 22 784 and the cut-off included).
//! - **Probability error**: with `π_i` the exact softmax of the real logits `l_i / 1024`,
//!   `|p_i − 65535 · π_i| ≤ 1/2 + 65535 · 2^−31 · η · (N + 1) + 2^−15` codes: `1/2` is the final
//!   rounding, the middle term the exp errors (in `e_i` and in `S`, using `S / 2^31 ≥ 1`), the
//!   last the floor in `R`. That is at most 0.502 codes for N = 49 and 0.64 codes for N = 4800
//!   (measured: see the tests).
//! - **Row sum**: `65535 − N/2 − N/2^15 ≤ Σ_i p_i ≤ 65535 + N/2`; the upper bound is what the
//!   attention kernels' int32 accumulators rely on (`(65535 + N/2) · 255 < 2^31` for
//!   `N ≤ 16 711 938`). A row of one logit gives exactly 65535.
//! - **Limitation of per-element rounding (u16, 1/65535 steps)**: a flat row rounds every entry the
//!   same way, so its sum is `N · round(65535 / N)`: 67 200 (+2.5 %) for N = 4800, 65 664 (+0.2 %) for
//!   N = 432, 65 513 (−0.03 %) for N = 49. A consumer that needs the exact mass on long, flat rows
//!   must renormalise by the row sum (or the format must widen); the kernels here use the row as is.
//! - **Monotone**: `e(d)` is non-increasing in `d` (checked for every `d`) and `p` is
//!   non-decreasing in `e`, so within a row `l_i ≥ l_j ⇒ p_i ≥ p_j`, and equal logits give equal
//!   probabilities.
//! - Every i32 input (`i32::MIN` next to `i32::MAX` included) is valid: there is no NaN, no
//!   division by zero and no panic.

use crate::kernels::{check_len, Dim, KernelError};
use crate::quant::{Multiplier, MultiplierError};

/// Fractional bits of the logit domain: a logit `l` stands for `l / 2^L_FRAC` nats.
pub const L_FRAC: u32 = 10;

/// One nat in the logit domain (`2^L_FRAC`).
pub const LOGIT_ONE: i32 = 1 << L_FRAC;

/// The Swin shift-window mask, −100 nats, in the logit domain.
pub const MASK_LOGIT: i32 = -100 * LOGIT_ONE;

/// Probability 1.0: probabilities are u16 with `real = p / PROB_ONE`.
pub const PROB_ONE: u16 = u16::MAX;

/// 1.0 in the Q31 format of [`exp_q31`].
pub const EXP_ONE: u32 = 1 << 31;

/// Entries of the high table (`exp(−h/4)` for `h < EXP_HI_LEN`).
pub const EXP_HI_LEN: usize = 89;

/// Low bits of `d` resolved by the low table.
pub const EXP_LO_BITS: u32 = 8;

/// Entries of the low table (`exp(−l/1024)` for `l < 256`).
pub const EXP_LO_LEN: usize = 1 << EXP_LO_BITS;

/// `exp_q31(d) = 0` for every `d ≥ EXP_RANGE` (22.25 nats).
pub const EXP_RANGE: u32 = (EXP_HI_LEN << EXP_LO_BITS) as u32;

/// Shift of the per-row reciprocal: `R = ⌊65535 · 2^RECIP_SHIFT / S⌋`.
pub const RECIP_SHIFT: u32 = 46;

/// `M[h]` of the exact definition: `round(2^(31 + S[h]) · exp(−h/4))`, in `[2^31, 2^32)`.
pub const EXP_HI_MANTISSA: [u32; EXP_HI_LEN] = [
    2147483648, 3344923893, 2605029347, 4057597791, 3160060337, 2461057465, 3833346962, 2985413616, 2325042462,
    3621489780, 2820419077, 2196544585, 3421341286, 2664543273, 4150296775, 3232254378, 2517282241, 3920922761,
    3053617717, 2378159869, 3704225536, 2884853748, 2246726358, 3499504494, 2725416841, 4245113539, 3306097749,
    2574791516, 4010499297, 3123379993, 2432490784, 3788851456, 2950760481, 2298054573, 3579453402, 2787681112,
    2171048233, 3381628128, 2633614634, 4102122279, 3194736043, 2488062932, 3875410720, 3018172903, 2350555420,
    3661228804, 2851367860, 2220647522, 3458884058, 2693781613, 4195838459, 3267722278, 2544904669, 3963947498,
    3087125415, 2404255691, 3744872430, 2916509581, 2271379945, 3537904960, 2755323153, 4291695659, 3342375940,
    2603044999, 4054506967, 3157653201, 2459182786, 3830426959, 2983139515, 2323271390, 3618731156, 2818270658,
    2194871395, 3418735123, 2662513591, 4147135339, 3229792249, 2515364733, 3917936048, 3051291662, 2376348336,
    3701403889, 2882656247, 2245014943, 3496838791, 2723340789, 4241879878, 3303579370, 2572830201,
];
/// `S[h]` of the exact definition: the `s ≥ 0` that puts `2^(31 + s) · exp(−h/4)` in `[2^31, 2^32)`.
pub const EXP_HI_SHIFT: [u8; EXP_HI_LEN] = [
    0, 1, 1, 2, 2, 2, 3, 3, 3, 4, 4, 4, 5, 5, 6, 6, 6, 7, 7, 7, 8, 8, 8, 9, 9, 10, 10, 10, 11, 11, 11, 12, 12, 12, 13,
    13, 13, 14, 14, 15, 15, 15, 16, 16, 16, 17, 17, 17, 18, 18, 19, 19, 19, 20, 20, 20, 21, 21, 21, 22, 22, 23, 23, 23,
    24, 24, 24, 25, 25, 25, 26, 26, 26, 27, 27, 28, 28, 28, 29, 29, 29, 30, 30, 30, 31, 31, 32, 32, 32,
];
/// `LO[l]` of the exact definition: `round(2^31 · exp(−l/1024))`, in `(2^30, 2^31]`.
pub const EXP_LO: [u32; EXP_LO_LEN] = [
    2147483648, 2145387520, 2143293437, 2141201399, 2139111403, 2137023446, 2134937528, 2132853646, 2130771798,
    2128691982, 2126614195, 2124538438, 2122464706, 2120392998, 2118323312, 2116255647, 2114190000, 2112126369,
    2110064753, 2108005148, 2105947554, 2103891969, 2101838390, 2099786815, 2097737243, 2095689671, 2093644098,
    2091600522, 2089558940, 2087519352, 2085481754, 2083446144, 2081412522, 2079380885, 2077351231, 2075323558,
    2073297864, 2071274147, 2069252406, 2067232638, 2065214841, 2063199014, 2061185155, 2059173262, 2057163332,
    2055155364, 2053149356, 2051145306, 2049143212, 2047143072, 2045144885, 2043148648, 2041154360, 2039162018,
    2037171621, 2035183166, 2033196653, 2031212079, 2029229441, 2027248739, 2025269970, 2023293133, 2021318225,
    2019345245, 2017374191, 2015405061, 2013437852, 2011472564, 2009509194, 2007547741, 2005588202, 2003630576,
    2001674861, 1999721054, 1997769155, 1995819161, 1993871070, 1991924881, 1989980591, 1988038199, 1986097703,
    1984159101, 1982222392, 1980287573, 1978354642, 1976423598, 1974494439, 1972567163, 1970641768, 1968718253,
    1966796615, 1964876853, 1962958964, 1961042948, 1959128802, 1957216524, 1955306112, 1953397566, 1951490882,
    1949586060, 1947683096, 1945781990, 1943882740, 1941985344, 1940089800, 1938196105, 1936304260, 1934414261,
    1932526106, 1930639795, 1928755325, 1926872694, 1924991901, 1923112944, 1921235820, 1919360529, 1917487069,
    1915615437, 1913745632, 1911877652, 1910011495, 1908147160, 1906284645, 1904423947, 1902565066, 1900707999,
    1898852745, 1896999302, 1895147668, 1893297841, 1891449820, 1889603602, 1887759187, 1885916572, 1884075756,
    1882236736, 1880399512, 1878564080, 1876730441, 1874898591, 1873068529, 1871240253, 1869413762, 1867589054,
    1865766126, 1863944979, 1862125608, 1860308014, 1858492194, 1856678146, 1854865869, 1853055360, 1851246619,
    1849439644, 1847634432, 1845830982, 1844029293, 1842229362, 1840431188, 1838634769, 1836840104, 1835047190,
    1833256027, 1831466611, 1829678943, 1827893019, 1826108839, 1824326400, 1822545701, 1820766740, 1818989515,
    1817214025, 1815440268, 1813668243, 1811897947, 1810129379, 1808362538, 1806597420, 1804834026, 1803072353,
    1801312400, 1799554165, 1797797645, 1796042841, 1794289749, 1792538368, 1790788697, 1789040733, 1787294476,
    1785549923, 1783807073, 1782065924, 1780326475, 1778588724, 1776852668, 1775118308, 1773385640, 1771654663,
    1769925376, 1768197777, 1766471864, 1764747636, 1763025091, 1761304227, 1759585043, 1757867537, 1756151708,
    1754437553, 1752725071, 1751014261, 1749305121, 1747597649, 1745891844, 1744187704, 1742485227, 1740784412,
    1739085257, 1737387760, 1735691921, 1733997736, 1732305206, 1730614327, 1728925099, 1727237520, 1725551588,
    1723867301, 1722184659, 1720503659, 1718824300, 1717146580, 1715470497, 1713796051, 1712123239, 1710452060,
    1708782512, 1707114593, 1705448303, 1703783639, 1702120600, 1700459184, 1698799390, 1697141216, 1695484661,
    1693829722, 1692176399, 1690524690, 1688874592, 1687226106, 1685579228, 1683933958, 1682290294, 1680648235,
    1679007778, 1677368922, 1675731666, 1674096008,
];

/// `≈ 2^31 · exp(−d / 2^L_FRAC)` in Q31, exactly as in the [module documentation](self):
/// `(M[h] · LO[l] + 2^(30 + S[h])) >> (31 + S[h])` with `h = d >> 8`, `l = d & 255`, and 0 for
/// `d ≥ EXP_RANGE`. Non-increasing in `d`; `exp_q31(0) = 2^31`.
#[inline]
pub fn exp_q31(d: u32) -> u32 {
    if d >= EXP_RANGE {
        return 0;
    }
    let h = (d >> EXP_LO_BITS) as usize;
    let l = (d & (EXP_LO_LEN as u32 - 1)) as usize;
    let t = 31 + EXP_HI_SHIFT[h] as u32;
    let prod = EXP_HI_MANTISSA[h] as u64 * EXP_LO[l] as u64;
    // prod < 2^63, the rounding term ≤ 2^62 and t ≤ 63: no overflow; the result is ≤ 2^31.
    ((prod + (1u64 << (t - 1))) >> t) as u32
}

/// `m − l` for `l ≤ m`: in `[0, 2^32)`.
#[inline]
fn diff(m: i32, l: i32) -> u32 {
    (m as i64 - l as i64) as u32
}

/// The softmax of a row of `len` logits, given by `logit(j)` for `j < len` (called three times
/// per index: max, sum, output; it must return the same value each time), handed out as
/// `emit(j, p_j)` in increasing `j`. Exactly the definition of the [module documentation](self).
/// A row of length 0 emits nothing.
///
/// This is the row function of every attention kernel: it needs no scratch (the `e_i` are
/// recomputed in the output pass, two table reads and a multiply each).
pub fn softmax_row_by(len: usize, logit: impl Fn(usize) -> i32, mut emit: impl FnMut(usize, u16)) {
    if len == 0 {
        return;
    }
    let m = (0..len).map(&logit).fold(i32::MIN, i32::max);
    let sum = (0..len).fold(0u64, |s, j| s.saturating_add(exp_q31(diff(m, logit(j))) as u64));
    // sum ≥ exp_q31(0) = 2^31 > 0 (the maximum is in the row).
    let r = ((PROB_ONE as u64) << RECIP_SHIFT) / sum;
    for j in 0..len {
        let e = exp_q31(diff(m, logit(j))) as u64;
        // e · r ≤ 65535 · 2^46 and the quotient is ≤ 65535 (module documentation).
        emit(j, ((e * r + (1u64 << (RECIP_SHIFT - 1))) >> RECIP_SHIFT) as u16);
    }
}

/// `out = softmax(logits)` in the formats of the [module documentation](self). `logits` and
/// `out` must have the same length, at least 1; `out` is untouched on error.
pub fn softmax_row(logits: &[i32], out: &mut [u16]) -> Result<(), KernelError> {
    if logits.is_empty() {
        return Err(KernelError::ZeroDimension(Dim::Length));
    }
    check_len(crate::kernels::Buffer::Output, logits.len(), out.len())?;
    softmax_row_by(logits.len(), |j| logits[j], |j, p| out[j] = p);
    Ok(())
}

/// Offline (converter side, f64): a real logit `x` (nats) in the logit domain,
/// `round(x · 2^L_FRAC)` half away from zero, saturated to the i32 range; NaN gives 0. Used for
/// the relative-position bias tables.
pub fn logit_from_real(x: f64) -> i32 {
    let v = libm::round(x * LOGIT_ONE as f64);
    if v.is_nan() {
        0
    } else if v <= i32::MIN as f64 {
        i32::MIN
    } else if v >= i32::MAX as f64 {
        i32::MAX
    } else {
        v as i32
    }
}

/// Offline (converter side, f64): the multiplier that brings an int32 dot product of codes with
/// scales `s_a`, `s_b` and a real factor `scale` into the logit domain:
/// `scale · s_a · s_b · 2^L_FRAC`.
pub fn logit_multiplier(scale: f64, s_a: f64, s_b: f64) -> Result<Multiplier, MultiplierError> {
    Multiplier::from_real(scale * s_a * s_b * LOGIT_ONE as f64)
}

/// Offline (converter side, f64): the multiplier of `Σ_j p_j · (v_j − z_v)` to an output of scale
/// `s_out`: `s_v / (65535 · s_out)` (the probability step folded in).
pub fn prob_output_multiplier(s_v: f64, s_out: f64) -> Result<Multiplier, MultiplierError> {
    Multiplier::from_real(s_v / (PROB_ONE as f64 * s_out))
}
