//! NEON feature warp and squared-difference cost map: the inner loops of the warp family's driver ([`crate::kernels::warp`]),
//! bit-identical to the reference part kernels [`warp_s8_part`](crate::kernels::reference::warp::warp_s8_part) and [`squared_diff_mean_s8_part`](crate::kernels::reference::warp::squared_diff_mean_s8_part):
//! the same contract (the driver checks with the reference's `check_*` helpers), the same scratch
//! (none) and the same bytes. Nothing allocates; per-call tables live on the stack (a few KiB at most).
//!
//! # Warp
//!
//! The per-pixel geometry is the reference's scalar f32 code (`warp_to_grid`, `grid_to_pixel`,
//! `pixel_to_q8`, the latter as `sample_point_q8`, in the same order), so every pixel samples at
//! the same `(X, Y)`. The channel loop is vectorised, 16 channels at a time, on codes made
//! unsigned (`x ⊕ 0x80 = x + 128`). A tap
//! outside the map reads a row of `z` codes: its `x − z = 0` contributes nothing, as in the
//! reference. With `wx = (256 − fx, fx)` and `wy = (256 − fy, fy)`, whose products sum to `2^16`:
//!
//! ```text
//! Σ_ij wy_i wx_j (x_ij + 128) = acc + 2^16·z + 2^23            (acc: the reference's sum)
//! out = z + ((acc + 2^15) >> 16) = ((Σ + 2^15) >> 16) − 128
//! ```
//!
//! The row sums `wx_0 u_0 + wx_1 u_1 ≤ 65280` are `umull`/`umlal` of u8 (for `fx = 0` the weight
//! 256 does not fit a byte: the pair is `(x_0, x_0)` with weights `(255, 1)`, the same sum), the
//! column sums `umull`/`umlal` of u16 by `wy ≤ 256` (u32, below `2^24`), and `rshrn #16` is the
//! rounding shift. The result is a convex combination of codes: the narrowing is exact.
//!
//! Every output pixel runs the same instructions (timing independent of the data, docs/timing.md):
//! a point outside the map is not skipped but moved to one whose four taps are all outside
//! ([`sample_point_q8`]), so it reads the row of `z` codes four times and writes `z`, the
//! reference's result; taps are chosen by selects, not branches.
//!
//!
//! # Squared-difference mean
//!
//! `|r − w_k|` by `sabd` (at most 255: exact as a u8), squared by `umull` (u16, at most 65025),
//! summed into u32 lanes by `uaddw` (`acc < 8 · 65025 < 2^19`). `requantize` of a non-negative
//! accumulator with `t = 31 − shift ∈ [1, 62]`: for `t ≥ 32`, `acc·M` by `umull` (u64) and
//! `urshl` by `−t`, the exact `⌊(acc·M + 2^(t−1)) / 2^t⌋` (below `2^19`: `uzp1` keeps it); for
//! `t < 32`, `acc` is first multiplied by `2^(32 − t)` with `uqshl` (a saturated value is at least
//! `2^32 − 1`, whose result, like the true one, is at least `M − 1 ≥ 2^30 − 1`: both clamp to
//! `127`), then `umull` and `rshrn #32`, the same quotient scaled by `2^(32 − t)`. The saturating
//! narrowings (`uqxtn`) and `umin(·, 127 − z_out)` are the clamp; `+ z_out` wraps to the i8 code.
//!

use core::arch::aarch64::*;
use core::hint::select_unpredictable;
use core::ops::Range;

use super::Neon;
use crate::geometry::{grid_to_pixel, warp_to_grid, Intrinsics, RigidTransform};
use crate::kernels::reference::warp::{
    sample_point_q8, tap_inside, SquaredDiffMeanParams, WarpParams, WarpShape, COORD_FRAC_BITS, COORD_ONE, MAX_WARPED,
};
use crate::kernels::warp::WarpLoops;
use crate::kernels::OutputRange;
use crate::quant::requantize;

// ---------------------------------------------------------------------------------------------
// Warp

/// The weights of one output pixel: `wx` bytes and `wy` halfwords.
#[derive(Clone, Copy)]
struct WarpWeights {
    wx0: u8,
    wx1: u8,
    wy0: u16,
    wy1: u16,
}

/// 16 output codes from the taps at `p[k] + off` (`k`: rows `y0` then `y1`, columns `a`, `b`).
///
/// # Safety
/// NEON; each `p[k] + off` is readable for 16 bytes; `o` is writable for 16 bytes.
#[target_feature(enable = "neon")]
#[inline]
unsafe fn warp16(p: &[*const i8; 4], off: [usize; 4], w: WarpWeights, o: *mut i8) {
    let sign = vdupq_n_u8(0x80);
    // SAFETY: the caller's contract (unaligned loads and store).
    unsafe {
        let ld = |k: usize| veorq_u8(vld1q_u8(p[k].add(off[k]).cast()), sign);
        let (t00, t01, t10, t11) = (ld(0), ld(1), ld(2), ld(3));
        let (a0, a1) = (vdup_n_u8(w.wx0), vdup_n_u8(w.wx1));
        let (aq0, aq1) = (vdupq_n_u8(w.wx0), vdupq_n_u8(w.wx1));
        let r0l = vmlal_u8(vmull_u8(vget_low_u8(t00), a0), vget_low_u8(t01), a1);
        let r0h = vmlal_high_u8(vmull_high_u8(t00, aq0), t01, aq1);
        let r1l = vmlal_u8(vmull_u8(vget_low_u8(t10), a0), vget_low_u8(t11), a1);
        let r1h = vmlal_high_u8(vmull_high_u8(t10, aq0), t11, aq1);
        let col = |r0: uint16x8_t, r1: uint16x8_t| {
            let lo = vmlal_n_u16(vmull_n_u16(vget_low_u16(r0), w.wy0), vget_low_u16(r1), w.wy1);
            let hi = vmlal_high_n_u16(vmull_high_n_u16(r0, w.wy0), r1, w.wy1);
            vrshrn_high_n_u32::<16>(vrshrn_n_u32::<16>(lo), hi)
        };
        let b = vmovn_high_u16(vmovn_u16(col(r0l, r1l)), col(r0h, r1h));
        vst1q_u8(o.cast(), veorq_u8(b, sign));
    }
}

/// 8 output codes, as [`warp16`].
///
/// # Safety
/// NEON; each `p[k] + off` is readable for 8 bytes; `o` is writable for 8 bytes.
#[target_feature(enable = "neon")]
#[inline]
unsafe fn warp8(p: &[*const i8; 4], off: [usize; 4], w: WarpWeights, o: *mut i8) {
    let sign = vdup_n_u8(0x80);
    // SAFETY: the caller's contract (unaligned loads and store).
    unsafe {
        let ld = |k: usize| veor_u8(vld1_u8(p[k].add(off[k]).cast()), sign);
        let (a0, a1) = (vdup_n_u8(w.wx0), vdup_n_u8(w.wx1));
        let r0 = vmlal_u8(vmull_u8(ld(0), a0), ld(1), a1);
        let r1 = vmlal_u8(vmull_u8(ld(2), a0), ld(3), a1);
        let lo = vmlal_n_u16(vmull_n_u16(vget_low_u16(r0), w.wy0), vget_low_u16(r1), w.wy1);
        let hi = vmlal_high_n_u16(vmull_high_n_u16(r0, w.wy0), r1, w.wy1);
        let n = vrshrn_high_n_u32::<16>(vrshrn_n_u32::<16>(lo), hi);
        vst1_u8(o.cast(), veor_u8(vmovn_u16(n), sign));
    }
}

/// # Safety
/// NEON; the arguments passed `check_warp` (whole maps, `out` of `pixels.len() · C` codes).
#[target_feature(enable = "neon")]
#[allow(clippy::too_many_arguments)]
unsafe fn warp_neon(
    shape: &WarpShape,
    params: &WarpParams,
    feature: &[i8],
    inverse_depth: &[i16],
    pose: &[f32; 6],
    intrinsics: &[f32; 4],
    pixels: Range<usize>,
    out: &mut [i8],
) {
    let WarpShape {
        height: h,
        width: w,
        channels: c,
    } = *shape;
    let z = params.zero_point;
    // Both fit u32 (≤ MAX_WARP_DIM).
    let (w32, h32) = (w as u32, h as u32);
    // The reference's per-call geometry, then its per-pixel geometry, unchanged.
    let k = Intrinsics::from_array(*intrinsics).feature_grid(params.stride);
    let t = RigidTransform::from_pose(pose);
    let zrow = [z as i8; 16];
    let (mut v, mut u) = (pixels.start / w, pixels.start % w);
    for (pixel, o) in pixels.zip(out.chunks_exact_mut(c)) {
        if u == w {
            (v, u) = (v + 1, 0);
        }
        let inv = inverse_depth[pixel] as f32 * params.inverse_depth_scale;
        let g = warp_to_grid(&k, &t, u as u32, v as u32, inv, w32, h32);
        u += 1;
        let px = grid_to_pixel(g[0], w32);
        let py = grid_to_pixel(g[1], h32);
        // No data-dependent branch from here on: a point outside the map is moved to one whose
        // taps are all outside (`sample_point_q8`), which reads `zrow` four times and writes `z`,
        // the reference's result, by the same instructions as any other point.
        let (x, y) = sample_point_q8(px, py, w, h);
        let (x0, fx) = (x >> COORD_FRAC_BITS, x & (COORD_ONE - 1));
        let (y0, fy) = (y >> COORD_FRAC_BITS, y & (COORD_ONE - 1));
        // fx = 0: wx0 = 256 does not fit a byte; (x0, x0) with (255, 1) is the same 256·x0.
        let f0 = (fx == 0) as i32;
        let (xa, xb, wx0, wx1) = (x0, x0 + 1 - f0, COORD_ONE - fx - f0, fx + f0);
        let wt = WarpWeights {
            wx0: wx0 as u8,
            wx1: wx1 as u8,
            wy0: (COORD_ONE - fy) as u16,
            wy1: fy as u16,
        };
        // Each tap: the start of its pixel's codes and step 1 inside the map; outside, the row of
        // `z` codes and step 0 (x' − z = 0). x0 ≥ −2 and y0 ≥ −2 (`sample_point_q8`).
        let mut src = [zrow.as_ptr(); 4];
        let mut step = [0usize; 4];
        for (k, (tx, ty)) in [(xa, y0), (xb, y0), (xa, y0 + 1), (xb, y0 + 1)].into_iter().enumerate() {
            let (index, inside) = tap_inside(tx, ty, w, h);
            // An inside index is below h·w: its c codes lie inside `feature` (checked length).
            src[k] = select_unpredictable(inside, feature.as_ptr().wrapping_add(index * c), zrow.as_ptr());
            step[k] = inside as usize;
        }
        let offs = |ch: usize| step.map(|s| s * ch);
        if c >= 16 {
            let mut ch = 0;
            while ch + 16 <= c {
                // SAFETY: an inside tap's row holds c ≥ ch + 16 codes from its start; an outside
                // tap reads the 16 bytes of `zrow` (step 0); `o` holds c codes.
                unsafe { warp16(&src, offs(ch), wt, o.as_mut_ptr().add(ch)) };
                ch += 16;
            }
            if ch < c {
                // The last 16 channels again (same bytes where they overlap).
                // SAFETY: as above, with c − 16 + 16 = c.
                unsafe { warp16(&src, offs(c - 16), wt, o.as_mut_ptr().add(c - 16)) };
            }
        } else if c >= 8 {
            // SAFETY: rows hold c ≥ 8 codes; `zrow` holds 16; `o` holds c codes.
            unsafe {
                warp8(&src, offs(0), wt, o.as_mut_ptr());
                warp8(&src, offs(c - 8), wt, o.as_mut_ptr().add(c - 8));
            }
        } else {
            let mut buf = [[0i8; 8]; 4];
            for ((b, &s), &st) in buf.iter_mut().zip(&src).zip(&step) {
                for (j, bj) in b[..c].iter_mut().enumerate() {
                    // SAFETY: an inside tap's row holds c codes; `zrow` holds 16 > c (step 0).
                    *bj = unsafe { *s.add(j * st) };
                }
            }
            let mut ob = [0i8; 8];
            let bp = buf.each_ref().map(|b| b.as_ptr());
            // SAFETY: every buffer holds 8 bytes.
            unsafe { warp8(&bp, [0; 4], wt, ob.as_mut_ptr()) };
            o.copy_from_slice(&ob[..c]);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Squared-difference mean

/// # Safety
/// NEON; `reference` and every `warped[k]` hold at least `first + out.len()` codes; `warped` holds
/// 1 to `MAX_WARPED` maps; the parameters passed their check. `PRE` is `t < 32` for the
/// multiplier's `t = 31 − shift` (module documentation).
#[target_feature(enable = "neon")]
unsafe fn sdm_neon<const PRE: bool>(
    params: &SquaredDiffMeanParams,
    reference: &[i8],
    warped: &[&[i8]],
    first: usize,
    out: &mut [i8],
) {
    let n = out.len();
    let m = params.multiplier;
    let z_out = params.output_zero_point;
    let t = (31 - m.shift).clamp(1, 62);
    let pre = vdupq_n_s32(32 - t.min(32)); // PRE: 32 − t, in [1, 31]
    let neg_t = vdupq_n_s64(-(t as i64)); // not PRE: −t, in [−62, −32]
    let mant = m.mantissa as u32;
    let lim = vdupq_n_u8((127 - z_out) as u8); // in [0, 255]
    let zo = vdupq_n_u8(z_out as u8);
    let r = &reference[first..first + n];
    let ws: [&[i8]; MAX_WARPED] = core::array::from_fn(|k| warped.get(k).map_or(&[][..], |wk| &wk[first..first + n]));
    let ws = &ws[..warped.len()];
    let mut i = 0;
    while i + 16 <= n {
        // SAFETY: every slice here holds n ≥ i + 16 codes; unaligned 16-byte loads and store.
        unsafe {
            let rv = vld1q_s8(r.as_ptr().add(i));
            let mut acc = [vdupq_n_u32(0); 4];
            for wk in ws {
                let d = vreinterpretq_u8_s8(vabdq_s8(rv, vld1q_s8(wk.as_ptr().add(i))));
                let lo = vmull_u8(vget_low_u8(d), vget_low_u8(d));
                let hi = vmull_high_u8(d, d);
                acc[0] = vaddw_u16(acc[0], vget_low_u16(lo));
                acc[1] = vaddw_high_u16(acc[1], lo);
                acc[2] = vaddw_u16(acc[2], vget_low_u16(hi));
                acc[3] = vaddw_high_u16(acc[3], hi);
            }
            let q = acc.map(|a| {
                if PRE {
                    // ⌊(a·2^(32−t)·M + 2^31) / 2^32⌋ (a·2^(32−t) saturated: module documentation).
                    let a = vqshlq_u32(a, pre);
                    let x0 = vmull_n_u32(vget_low_u32(a), mant);
                    let x1 = vmull_high_n_u32(a, mant);
                    vrshrn_high_n_u64::<32>(vrshrn_n_u64::<32>(x0), x1)
                } else {
                    // ⌊(a·M + 2^(t−1)) / 2^t⌋ < 2^19 (t ≥ 32): the low halves are the values.
                    let x0 = vrshlq_u64(vmull_n_u32(vget_low_u32(a), mant), neg_t);
                    let x1 = vrshlq_u64(vmull_high_n_u32(a, mant), neg_t);
                    vuzp1q_u32(vreinterpretq_u32_u64(x0), vreinterpretq_u32_u64(x1))
                }
            });
            let h0 = vqmovn_high_u32(vqmovn_u32(q[0]), q[1]);
            let h1 = vqmovn_high_u32(vqmovn_u32(q[2]), q[3]);
            let b = vminq_u8(vqmovn_high_u16(vqmovn_u16(h0), h1), lim);
            vst1q_u8(out.as_mut_ptr().add(i).cast(), vaddq_u8(b, zo));
        }
        i += 16;
    }
    let range = OutputRange::relu(z_out);
    for j in i..n {
        let acc: i32 = ws
            .iter()
            .map(|wk| {
                let d = r[j] as i32 - wk[j] as i32;
                d * d
            })
            .sum();
        out[j] = requantize(acc, m, z_out, range.lo, range.hi) as i8;
    }
}

// SAFETY (every method): the trait's contract (the reference's checks passed); `self` proves
// NEON for the `#[target_feature]` loops called.
impl WarpLoops for Neon {
    #[inline(always)]
    unsafe fn warp(
        self,
        shape: &WarpShape,
        params: &WarpParams,
        feature: &[i8],
        inverse_depth: &[i16],
        pose: &[f32; 6],
        intrinsics: &[f32; 4],
        pixels: Range<usize>,
        out: &mut [i8],
    ) {
        unsafe { warp_neon(shape, params, feature, inverse_depth, pose, intrinsics, pixels, out) }
    }
    #[inline(always)]
    unsafe fn squared_diff_mean(
        self,
        params: &SquaredDiffMeanParams,
        reference: &[i8],
        warped: &[&[i8]],
        first: usize,
        out: &mut [i8],
    ) {
        unsafe {
            if (31 - params.multiplier.shift).clamp(1, 62) < 32 {
                sdm_neon::<true>(params, reference, warped, first, out)
            } else {
                sdm_neon::<false>(params, reference, warped, first, out)
            }
        }
    }
}
