//! Exact integer 1-D Winograd `F(4, 5)` for the SepConvGRU's 1×5 and 5×1 stride-1 convolutions:
//! the transforms, the bound and the proof. The checks, the layout, the parameters and the
//! reference part kernel (the **direct** definition) are [`super::winograd`]'s, shared with
//! `F(2×2, 3×3)`: a 1×5 or 5×1 shape is a [`WinogradVariant::Row`] or [`WinogradVariant::Col`].
//!
//! # The algorithm
//!
//! A 1×5 convolution computes a row of 4 output pixels `y_t = Σ_k g_k x̃_{t+k}` (`t < 4`) from 8
//! consecutive input taps; a 5×1 one does the same down a column. Toom-Cook with the points
//! `0, 1, −1, 2, −2, 3, −3, ∞` does it with 8 products per input channel instead of 20 (2.5x):
//!
//! ```text
//!   Û_i = G'_i · g          G'_i = (1, p, p², p³, p⁴) for the 7 finite points p,  G'_∞ = (0, 0, 0, 0, 1)
//!   V_i = B'_i · x̃          (the 8 rows of `B'` below)
//!   y_t = Σ_i Aᵀ_ti · e_i · Σ_ic Û_i[ic] · V_i[ic]  =  720 · S_t
//!
//!          | 36   0 -49   0  14   0  -1   0 |    e = (20, 15, 15, 6, 6, 1, 1, 720)
//!          |  0  36  36 -13 -13   1   1   0 |
//!          |  0 -36  36  13 -13  -1   1   0 |          | 1  1  1  1  1  1  1  0 |
//!   B'  =  |  0 -18  -9  20  10  -2  -1   0 |    Aᵀ =  | 0  1 -1  2 -2  3 -3  0 |
//!          |  0  18  -9 -20  10   2  -1   0 |          | 0  1  1  4  4  9  9  0 |
//!          |  0  12   4 -15  -5   3   1   0 |          | 0  1 -1  8 -8 27 -27 1 |
//!          |  0 -12   4  15  -5  -3   1   0 |
//!          |  0 -36   0  49   0 -14   0   1 |
//! ```
//!
//! Derivation: the textbook (Lavin's `wincnn`) matrices are `G_i = G'_i / f_i` with
//! `f_p = Π_{q ≠ p} (p − q)` over the finite points (`−36, 48, 48, −120, −120, 720, 720`;
//! `f_∞ = 1`), the Vandermonde `Aᵀ` and an integer `Bᵀ` whose row `i` is `h_i · B'_i` with
//! `h = (−1, 1, 1, −1, −1, 1, 1, 1)`. Each point's product `G_i g · Bᵀ_i x̃` is
//! `(h_i / f_i) · Û_i V_i`, and `T = lcm(f) = 720` makes every `e_i = T · h_i / f_i` an integer:
//! exactly the `e` above (the tests of this module check the identity against the direct sums).
//! Unlike `F(2×2, 3×3)`, whose equalising factors sit on the weights, `e` is applied **after the
//! channel sum**, in i32 (folded into `Aᵀ`: [`F4_OUTPUT_ROWS`]), so the i16
//! operands stay small and `e_∞ = 720` costs no i16 range.
//!
//! # Why it is exact
//!
//! With padded taps at the input zero point `z` and the bias `b̂[c] = bias[c] − z · Σ w[c]` (the
//! same folding as [`super::winograd`]), the direct accumulator is `b̂[c] + S[c]`. The operands
//! fit i16: `|Û| ≤ 127 · (1 + 3 + 9 + 27 + 81) = 15367` (points ±3), `|V| ≤ 128 · 100 = 12800`
//! (rows 0, 1, 2, 7). Every other step is a ring operation in i32 (the `vpmaddwd` pair sums, the
//! channel sum, `e`, `Aᵀ`), so the computed value is `720 · S[c]` **mod 2^32**. `720 = 16 · 45`:
//! multiplying by `45⁻¹ mod 2^32` ([`F4_ODD_INVERSE`]) gives `16 · S[c]` mod 2^32, which *is*
//! `16 · S[c]` whenever `|16 · S[c]| < 2^31`, and an arithmetic shift right by 4 recovers `S[c]`.
//! Since `|S[c]| ≤ 128 · Σ|w[c]|`, that holds for every input when
//!
//! ```text
//!   Σ|w[c]| < 2^20        ([`F4_SUM_ABS_LIMIT`], checked per output channel)
//! ```
//!
//! which any 1×5 / 5×1 convolution with at most 1651 input channels meets
//! (`5 · 127 · 1651 = 1 048 385 < 2^20 = 1 048 576`; 1652 channels of ±127 would not).
//!
//! # Why F(4, 5) and not F(2, 5)
//!
//! `F(2, 5)` (points `0, ±1, ±2, ∞`) needs 6 products per 2 outputs (1.67x), `|Û| ≤ 127 · 31 =
//! 3937`, `|V| ≤ 1280`, `T = 24 = 8 · 3` and is exact for `Σ|w| < 2^21` (3302 input channels).
//! `F(4, 5)` saves more (2.5x), its operands still fit i16 with room (and `2 · 15367 · 12800 <
//! 2^31`, so even a `vpmaddwd` pair does not wrap), and its bound (1651 input channels) is far above
//! the network's GRU convolutions (288 input channels for the paper model, 72 for tiny). So the
//! converter uses `F(4, 5)` wherever the bound holds, and the direct method elsewhere.

/// Output pixels of one tile (along the convolution's long axis).
pub const F4_TILE: usize = 4;
/// Input taps of one tile (`F4_TILE + 5 − 1`).
pub const F4_INPUT_TILE: usize = 8;
/// Points of the transform domain.
pub const F4_POINTS: usize = 8;
/// `T = lcm(f) = 720 = 2^F4_SHIFT · F4_ODD`.
pub const F4_SCALE: i32 = 720;
/// The odd part of [`F4_SCALE`].
pub const F4_ODD: i32 = 45;
/// `45⁻¹ mod 2^32` as an i32 (`45 · 0xa4fa4fa5 ≡ 1`).
pub const F4_ODD_INVERSE: i32 = 0xa4fa_4fa5_u32 as i32;
/// The power of two of [`F4_SCALE`].
pub const F4_SHIFT: u32 = 4;
/// A channel is exact for every input when `Σ|w[c]|` is below this (see the module docs).
pub const F4_SUM_ABS_LIMIT: u64 = 1 << 20;

// 1651 input channels of ±127 are the most under the limit (the module docs).
const _: () = assert!(5 * 127 * 1651 < F4_SUM_ABS_LIMIT && 5 * 127 * 1652 >= F4_SUM_ABS_LIMIT);

/// The equalising multipliers `e_i`, applied to the channel sums.
pub const F4_EQUALISE: [i32; F4_POINTS] = [20, 15, 15, 6, 6, 1, 1, 720];

/// The input transform `B'` (rows: points `0, 1, −1, 2, −2, 3, −3, ∞`).
pub const F4_INPUT_ROWS: [[i32; F4_INPUT_TILE]; F4_POINTS] = [
    [36, 0, -49, 0, 14, 0, -1, 0],
    [0, 36, 36, -13, -13, 1, 1, 0],
    [0, -36, 36, 13, -13, -1, 1, 0],
    [0, -18, -9, 20, 10, -2, -1, 0],
    [0, 18, -9, -20, 10, 2, -1, 0],
    [0, 12, 4, -15, -5, 3, 1, 0],
    [0, -12, 4, 15, -5, -3, 1, 0],
    [0, -36, 0, 49, 0, -14, 0, 1],
];

/// `Aᵀ · diag(e)`: the output transform with the equalising multipliers folded in.
pub const F4_OUTPUT_ROWS: [[i32; F4_POINTS]; F4_TILE] = [
    [20, 15, 15, 6, 6, 1, 1, 0],
    [0, 15, -15, 12, -12, 3, -3, 0],
    [0, 15, 15, 24, 24, 9, 9, 0],
    [0, 15, -15, 48, -48, 27, -27, 720],
];

/// The finite points (the last position is `∞`).
const POINTS: [i32; F4_POINTS - 1] = [0, 1, -1, 2, -2, 3, -3];

/// `Û = G' g` of one 5-tap filter `g[k]` (`|Û| ≤ 121 · max|g|`).
pub fn transform_filter(g: &[i32; 5]) -> [i32; F4_POINTS] {
    let mut u = [0i32; F4_POINTS];
    for (o, &p) in u.iter_mut().zip(&POINTS) {
        // Horner: g0 + p (g1 + p (g2 + p (g3 + p g4))).
        *o = g.iter().rev().fold(0, |acc, &v| acc * p + v);
    }
    u[F4_POINTS - 1] = g[4];
    u
}

/// `V = B' x̃` of one tile's 8 input taps.
pub fn transform_input(d: &[i32; F4_INPUT_TILE]) -> [i32; F4_POINTS] {
    F4_INPUT_ROWS.map(|row| row.iter().zip(d).map(|(&b, &x)| b * x).sum())
}

/// `Aᵀ diag(e) m` (wrapping, the ring mod 2^32) of one tile's transform-domain sums:
/// `720 · S_t` mod 2^32 for the tile's 4 outputs.
pub fn transform_output(m: &[i32; F4_POINTS]) -> [i32; F4_TILE] {
    F4_OUTPUT_ROWS.map(|row| {
        row.iter()
            .zip(m)
            .fold(0i32, |s, (&a, &v)| s.wrapping_add(a.wrapping_mul(v)))
    })
}

/// `S` from `720 · S` mod 2^32 (exact when `|16 · S| < 2^31`: see the module docs).
pub const fn finish(y: i32) -> i32 {
    y.wrapping_mul(F4_ODD_INVERSE) >> F4_SHIFT
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small xorshift for the identity checks.
    fn next(s: &mut u64) -> u64 {
        *s ^= *s << 13;
        *s ^= *s >> 7;
        *s ^= *s << 17;
        *s
    }

    #[test]
    fn the_transforms_give_720_times_the_direct_sums() {
        let mut s = 0x9e37_79b9_7f4a_7c15u64;
        for case in 0..4000 {
            let g: [i32; 5] = core::array::from_fn(|_| (next(&mut s) % 255) as i32 - 127);
            let d: [i32; 8] = core::array::from_fn(|k| match case % 3 {
                0 => (next(&mut s) % 256) as i32 - 128,
                1 => [-128, 127][(k + case) % 2],
                _ => -128,
            });
            let (u, v) = (transform_filter(&g), transform_input(&d));
            let m: [i32; F4_POINTS] = core::array::from_fn(|i| u[i] * v[i]);
            let y = transform_output(&m);
            for (t, &yt) in y.iter().enumerate() {
                let direct: i32 = (0..5).map(|k| g[k] * d[t + k]).sum();
                assert_eq!(yt, F4_SCALE * direct);
                assert_eq!(finish(yt), direct);
            }
        }
    }

    #[test]
    fn the_operands_fit_i16_and_the_constants_agree() {
        let u_max = transform_filter(&[127; 5]).iter().map(|v| v.abs()).max().unwrap();
        let u_alt = transform_filter(&[127, -127, 127, -127, 127])
            .iter()
            .map(|v| v.abs())
            .max();
        assert_eq!(u_max.max(u_alt.unwrap()), 15367);
        let v_max = F4_INPUT_ROWS
            .iter()
            .map(|r| 128 * r.iter().map(|b| b.abs()).sum::<i32>())
            .max();
        assert_eq!(v_max, Some(12800));
        assert_eq!(F4_ODD.wrapping_mul(F4_ODD_INVERSE), 1);
        assert_eq!(F4_ODD << F4_SHIFT, F4_SCALE);
        for (t, row) in F4_OUTPUT_ROWS.iter().enumerate() {
            for (i, &a) in row.iter().enumerate() {
                let at = if i < F4_POINTS - 1 {
                    POINTS[i].pow(t as u32)
                } else {
                    (t == F4_TILE - 1) as i32
                };
                assert_eq!(a, at * F4_EQUALISE[i]);
            }
        }
    }

    #[test]
    fn finish_is_exact_at_the_bound_and_wraps_past_it() {
        let limit = (1i64 << 27) - 1; // |16 S| < 2^31
        for s in [0, 1, -1, limit, -limit, -(1 << 27)] {
            let y = (s * F4_SCALE as i64) as i32; // wrapped mod 2^32
            assert_eq!(finish(y) as i64, s);
        }
        let y = ((1i64 << 27) * F4_SCALE as i64) as i32;
        assert_ne!(finish(y) as i64, 1 << 27);
    }
}
