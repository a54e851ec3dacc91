//! NEON transforms of the exact 1-D Winograd `F(4, 5)` (1×5 and 5×1 stride-1 convolutions) for
//! the shared loops of `winograd.rs` (the same panel, `3x8` `smlal` GEMM tile and epilogue as
//! `F(2×2, 3×3)`, with 8 positions instead of 16); the matrices and the proof are in
//! [`reference::winograd1d`](crate::kernels::reference::winograd1d).
//!
//! Per tile and 8 input channels the input transform is 32 i16 `mul`/`mla`/`add`/`sub` (the rows
//! of `B'` share their even and odd halves); per tile and 4 output channels the output transform
//! is 20 i32 `mul`/`mla`/`add`/`sub` and 4 `ssra` (the division by `720` folded into the
//! constants, below).

use core::arch::aarch64::*;

use super::winograd::{Transforms, MR, TAPS};
use crate::kernels::reference::winograd::{WinogradVariant, WINOGRAD_MAX_POINTS, WINOGRAD_NR};
use crate::kernels::reference::winograd1d::{
    F4_INPUT_TILE, F4_ODD_INVERSE, F4_OUTPUT_ROWS, F4_POINTS, F4_SHIFT, F4_TILE,
};
use crate::kernels::Conv2dShape;

/// `F(4, 5)` along the rows ([`WinogradVariant::Row`], 1×5) or down the columns
/// ([`WinogradVariant::Col`], 5×1): the loops read an input tile as 1 × 8 taps either way, the
/// taps `in_c` (row) or `in_w · in_c` (column) bytes apart.
#[derive(Clone, Copy)]
pub(super) struct F4(pub(super) WinogradVariant);

/// `F4_OUTPUT_ROWS · 45⁻¹` (mod 2^32): `Aᵀ diag(e)` and the odd part of the division by
/// `720 = 16 · 45` in one set of constants. Every step of the output transform is a ring
/// operation mod 2^32, so `Σ_i (a_ti · 45⁻¹) m_i ≡ (Σ_i a_ti m_i) · 45⁻¹`, which is `16 · S_t`
/// exactly under the bound (`reference::winograd1d`); `>> 4` leaves `S_t`.
const OUT: [[i32; F4_POINTS]; F4_TILE] = {
    let mut out = [[0i32; F4_POINTS]; F4_TILE];
    let mut t = 0;
    while t < F4_TILE {
        let mut i = 0;
        while i < F4_POINTS {
            out[t][i] = F4_OUTPUT_ROWS[t][i].wrapping_mul(F4_ODD_INVERSE);
            i += 1;
        }
        t += 1;
    }
    out
};

// The pairing of `output`: the points ±1, ±2, ±3 share a coefficient (even rows) or have
// opposite ones (odd rows), and rows 0-2 do not use `∞`.
const _: () = {
    let mut t = 0;
    while t < F4_TILE {
        let mut i = 1;
        while i < F4_POINTS - 1 {
            let sign = if t % 2 == 0 { 1 } else { -1 };
            assert!(F4_OUTPUT_ROWS[t][i + 1] == sign * F4_OUTPUT_ROWS[t][i]);
            i += 2;
        }
        assert!(t == F4_TILE - 1 || F4_OUTPUT_ROWS[t][F4_POINTS - 1] == 0);
        assert!(t == 0 || F4_OUTPUT_ROWS[t][0] == 0);
        t += 1;
    }
    assert!(F4_INPUT_TILE <= TAPS && F4_POINTS <= WINOGRAD_MAX_POINTS);
};

/// `Σ c_j · d_j` in i16 lanes (`mul`, then `mla`; a coefficient ±1 folds to `add`/`sub`).
/// Wrapping, and every use below stays inside i16.
#[target_feature(enable = "neon")]
#[inline]
fn lin<const N: usize>(terms: [(i16, int16x8_t); N]) -> int16x8_t {
    let (c0, d0) = terms[0];
    terms[1..]
        .iter()
        .fold(vmulq_n_s16(d0, c0), |s, &(c, d)| vmlaq_n_s16(s, d, c))
}

impl Transforms for F4 {
    const ROWS: usize = 1;
    const COLS: usize = F4_INPUT_TILE;
    const POINTS: usize = F4_POINTS;

    fn variant(self) -> WinogradVariant {
        self.0
    }

    fn steps(self, shape: &Conv2dShape) -> (usize, usize) {
        match self.0 {
            WinogradVariant::Col => (0, shape.in_w * shape.in_c),
            _ => (0, shape.in_c),
        }
    }

    /// `V = B' x̃` of one tile's 8 taps, the rows of `F4_INPUT_ROWS` with their shared even and
    /// odd halves: rows `(1, 2)`, `(3, 4)` and `(5, 6)` are `E ± O` of `E` over taps 2, 4, 6 and
    /// `O` over taps 1, 3, 5. Every partial sum is at most `128 · 100` in magnitude, so the i16
    /// arithmetic is exact.
    #[target_feature(enable = "neon")]
    #[inline]
    unsafe fn input(self, d: &[int16x8_t; TAPS]) -> [int16x8_t; WINOGRAD_MAX_POINTS] {
        let e1 = lin([(36, d[2]), (-13, d[4]), (1, d[6])]);
        let o1 = lin([(36, d[1]), (-13, d[3]), (1, d[5])]);
        let e3 = lin([(-9, d[2]), (10, d[4]), (-1, d[6])]);
        let o3 = lin([(-18, d[1]), (20, d[3]), (-2, d[5])]);
        let e5 = lin([(4, d[2]), (-5, d[4]), (1, d[6])]);
        let o5 = lin([(12, d[1]), (-15, d[3]), (3, d[5])]);
        let mut v = [vdupq_n_s16(0); WINOGRAD_MAX_POINTS];
        v[0] = lin([(36, d[0]), (-49, d[2]), (14, d[4]), (-1, d[6])]);
        v[1] = vaddq_s16(e1, o1);
        v[2] = vsubq_s16(e1, o1);
        v[3] = vaddq_s16(e3, o3);
        v[4] = vsubq_s16(e3, o3);
        v[5] = vaddq_s16(e5, o5);
        v[6] = vsubq_s16(e5, o5);
        v[7] = lin([(-36, d[1]), (49, d[3]), (-14, d[5]), (1, d[7])]);
        v
    }

    /// `(Aᵀ diag(e) M) · 45⁻¹ >> 4` plus `offs` (wrapping i32, [`OUT`]): the tile's 4 outputs
    /// along its axis, the sums paired as `m1 ± m2`, `m3 ± m4`, `m5 ± m6`.
    #[target_feature(enable = "neon")]
    #[inline]
    unsafe fn output(self, m: *const i32, offs: [int32x4_t; 2]) -> [[int32x4_t; 2]; 4] {
        // SAFETY: positions 0..8 at stride MR · 8 i32, 8 i32 each.
        let at = |p: usize, h: usize| unsafe { vld1q_s32(m.add(p * MR * WINOGRAD_NR + 4 * h)) };
        let mut y = [[vdupq_n_s32(0); 2]; 4];
        for h in 0..2 {
            let (s1, d1) = (vaddq_s32(at(1, h), at(2, h)), vsubq_s32(at(1, h), at(2, h)));
            let (s3, d3) = (vaddq_s32(at(3, h), at(4, h)), vsubq_s32(at(3, h), at(4, h)));
            let (s5, d5) = (vaddq_s32(at(5, h), at(6, h)), vsubq_s32(at(5, h), at(6, h)));
            let row = |c: &[i32; F4_POINTS], first: int32x4_t, ends: Option<int32x4_t>, o: [int32x4_t; 3]| {
                let s = vmlaq_n_s32(vmlaq_n_s32(vmlaq_n_s32(first, o[0], c[1]), o[1], c[3]), o[2], c[5]);
                ends.map_or(s, |e| vmlaq_n_s32(s, e, c[F4_POINTS - 1]))
            };
            let x = [
                row(&OUT[0], vmulq_n_s32(at(0, h), OUT[0][0]), None, [s1, s3, s5]),
                row(&OUT[1], vdupq_n_s32(0), None, [d1, d3, d5]),
                row(&OUT[2], vdupq_n_s32(0), None, [s1, s3, s5]),
                row(&OUT[3], vdupq_n_s32(0), Some(at(7, h)), [d1, d3, d5]),
            ];
            for (yt, xt) in y.iter_mut().zip(x) {
                yt[h] = vsraq_n_s32::<{ F4_SHIFT as i32 }>(offs[h], xt);
            }
        }
        y
    }
}
