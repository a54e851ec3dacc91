//! NEON LayerNorm, feature warp, squared-difference cost, bilinear resize, pixel shuffle and convex
//! upsampling, bit-identical to the reference part kernels
//! [`layer_norm_s8_part`](crate::kernels::reference::norm::layer_norm_s8_part),
//! [`warp_s8_part`](crate::kernels::reference::warp::warp_s8_part),
//! [`squared_diff_mean_s8_part`](crate::kernels::reference::warp::squared_diff_mean_s8_part),
//! [`resize_bilinear_s8_part`](crate::kernels::reference::movement::resize_bilinear_s8_part),
//! [`pixel_shuffle_s8_part`](crate::kernels::reference::movement::pixel_shuffle_s8_part) and
//! [`convex_upsample_s16_part`](crate::kernels::reference::attention::convex_upsample_s16_part):
//! the same contract (the same checks in the same order through the shared `check_*` helpers),
//! the same scratch (none) and the same bytes. Nothing allocates; the per-call tables live on the
//! stack (a few KiB at most). Channel tails that are not a whole vector are handled by one more
//! vector step that overlaps the previous one (the same bytes are written twice), or, below one
//! vector, by the scalar formula or a padded stack copy.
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
//! # Warp
//!
//! The per-pixel geometry is the reference's scalar f32 code (`warp_to_grid`, `grid_to_pixel`,
//! `pixel_to_q8`, in the same order), so every pixel samples at the same `(X, Y)`. The channel
//! loop is vectorised, 16 channels at a time, on codes made unsigned (`x ⊕ 0x80 = x + 128`). A tap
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
//! # LayerNorm
//!
//! Per token, `Σ x` by `sadalp` (i16 lanes, emptied into i32 lanes every 64 vectors) and
//! `Σ d² = Σ |x − z|²` by `sabd`, `umull`, `uadalp` (u32 lanes, reduced every 64 vectors): the
//! reference's sums in another order (`S1 = Σ x − N·z`). The inverse standard deviation is the
//! reference's `inverse_std` with the exact floor square root taken from an f64 estimate (`fsqrt`)
//! corrected by integer comparisons. Per value, in the channels' natural order:
//!
//! - `a = N·d − S1` in i32 (`|a| ≤ 255·(N − 1) < 2^30`: the reference's clamp never acts);
//! - the combined multiplier of `inv = (R, s_i)` and `G_c = (M_c, s_c)`: `P = R·M_c` by `umull`
//!   (`P < 2^62`), `m_lo = (P + 2^29) >> 30` and `m_hi = (P + 2^30) >> 31` by `rshrn`. Where
//!   `m_lo ≥ 2^31` (`P ≥ 2^61 − 2^29`: the reference's `P ≥ 2^61` case, or its carry to `2^31`,
//!   whose `2^30` is then `m_hi`), the reference uses `m_hi` with the shift plus one: here `m_hi`
//!   with `a` doubled (`2|a| < 2^31`), the same product over the same power of two. So the shift
//!   is always `t = 32 − s_i − s_c`, and a zero `M_c` or a constant token (`R = 0`) gives `m = 0`;
//! - the sign of `γ` is folded into `m` (`m < 2^31`), `X = a·m` by `smull` (`|X| < 2^62`), and
//!   `srshl` by `−t` is `⌊(X + 2^(t−1)) / 2^t⌋` in infinite precision, for every `t` up to 84: where
//!   the reference has the zero multiplier (`t > 62`, `|X| < 2^63`) it gives 0 as well;
//! - `+ β_c + 2^12·z_out` (i64), `sqrshrn #12` (the `+ 2^11` and the arithmetic shift), then the
//!   saturating narrowings and `smax`/`smin`: saturation is monotone and the identity on the int8
//!   range, so it does not change the clamp.
//!
//! The per-channel constants are laid out once per chunk of 128 channels (once per call for
//! `C ≤ 128`), for blocks of 16 tokens.
//!
//! # Bilinear resize
//!
//! `top = wx0·x[y0][x0] + wx1·x[y0][x1]` by `smull`/`smlal` of i16 (a weight of `2^15`, whose
//! partner is then 0, is written as the pair `(x, x)` with weights `(32767, 1)`), the same for
//! `bottom` (`|·| ≤ 2^22`); `wy0·top + wy1·bottom` by `smull`/`smlal` into i64 and `rshrn #30`,
//! the reference's `(acc + 2^29) >> 30`. Column taps are computed once per 64 output columns.
//!
//! # Pixel shuffle
//!
//! For `f = 2`, output channel `c` of column `j` in row `i` is input byte `4c + 2i + j`: one
//! `ld4` of 64 bytes gives 16 channels of both output pixels. Other factors run the reference
//! index map.
//!
//! # Convex upsampling
//!
//! Eight consecutive `b` (for `f ≥ 8`) at a time: the maximum of the 9 mask codes by `smax`, the
//! differences `m − c_k` as u8 by one `sub` each; then per value the reference's i64 sums and
//! floor division on those differences (the table lookups are scalar: NEON has no gather).

use core::arch::aarch64::*;
use core::ops::Range;

use super::Neon;
use crate::geometry::{grid_to_pixel, warp_to_grid, Intrinsics, RigidTransform};
use crate::kernels::reference::attention::{
    check_convex_upsample, convex_upsample_scratch_bytes, ConvexUpsampleParams, ConvexUpsampleShape, CONVEX_EXP_LEN,
    CONVEX_TAPS,
};
use crate::kernels::reference::movement::{
    check_pixel_shuffle, check_resize_bilinear, resize_tap, scratch_bytes as movement_scratch_bytes, PixelShuffleShape,
    ResampleShape, ResizeTap,
};
use crate::kernels::reference::norm::{
    check_layer_norm, scratch_bytes as norm_scratch_bytes, LayerNormShape, NormChannel, NormParams, AFFINE_FRAC_BITS,
    EPS_FRAC_BITS, INV_STD_BITS,
};
#[cfg(test)]
use crate::kernels::reference::norm::{inverse_std, isqrt_u64};
use crate::kernels::reference::warp::{
    check_squared_diff_mean, check_warp, pixel_to_q8, scratch_bytes as warp_scratch_bytes, SquaredDiffMeanParams,
    WarpParams, WarpShape, COORD_FRAC_BITS, COORD_ONE, MAX_WARPED,
};
use crate::kernels::{KernelError, OutputRange};
use crate::quant::{requantize, Multiplier};

// ---------------------------------------------------------------------------------------------
// Squared-difference mean

/// NEON squared-difference mean of the pixels `pixels` into `out_part` (`pixels.len() · C`
/// codes): the same contract, checks and bytes as the reference
/// [`squared_diff_mean_s8_part`](crate::kernels::reference::warp::squared_diff_mean_s8_part); no
/// scratch.
#[allow(clippy::too_many_arguments)]
pub fn squared_diff_mean_s8_part_neon(
    _cpu: Neon,
    shape: &WarpShape,
    params: &SquaredDiffMeanParams,
    reference: &[i8],
    warped: &[&[i8]],
    pixels: Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    check_squared_diff_mean(
        shape,
        params,
        reference,
        warped,
        &pixels,
        out_part.len(),
        (warp_scratch_bytes(shape), scratch.len()),
    )?;
    let first = pixels.start * shape.channels;
    // SAFETY: `_cpu` proves NEON; `reference` and every `warped[k]` hold the whole map, of which
    // `first .. first + out_part.len()` is the part (checked); 1 to MAX_WARPED maps (checked).
    unsafe {
        if (31 - params.multiplier.shift).clamp(1, 62) < 32 {
            sdm_neon::<true>(params, reference, warped, first, out_part)
        } else {
            sdm_neon::<false>(params, reference, warped, first, out_part)
        }
    };
    Ok(())
}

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

/// NEON warp of the output pixels `pixels` into `out_part` (`pixels.len() · C` codes): the same
/// contract, checks and bytes as the reference
/// [`warp_s8_part`](crate::kernels::reference::warp::warp_s8_part); no scratch. The geometry of
/// each pixel is the reference's scalar f32 code.
#[allow(clippy::too_many_arguments)]
pub fn warp_s8_part_neon(
    _cpu: Neon,
    shape: &WarpShape,
    params: &WarpParams,
    feature: &[i8],
    inverse_depth: &[i16],
    pose: &[f32; 6],
    intrinsics: &[f32; 4],
    pixels: Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    check_warp(
        shape,
        params,
        feature.len(),
        inverse_depth.len(),
        &pixels,
        out_part.len(),
        (warp_scratch_bytes(shape), scratch.len()),
    )?;
    // SAFETY: `_cpu` proves NEON; every length was checked.
    unsafe {
        warp_neon(
            shape,
            params,
            feature,
            inverse_depth,
            pose,
            intrinsics,
            pixels,
            out_part,
        )
    };
    Ok(())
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
        let (Some(x), Some(y)) = (pixel_to_q8(px, w), pixel_to_q8(py, h)) else {
            o.fill(z as i8);
            continue;
        };
        let (x0, fx) = (x >> COORD_FRAC_BITS, x & (COORD_ONE - 1));
        let (y0, fy) = (y >> COORD_FRAC_BITS, y & (COORD_ONE - 1));
        // fx = 0: wx0 = 256 does not fit a byte; (x0, x0) with (255, 1) is the same 256·x0.
        let (xa, xb, wx0, wx1) = if fx == 0 {
            (x0, x0, COORD_ONE - 1, 1)
        } else {
            (x0, x0 + 1, COORD_ONE - fx, fx)
        };
        let wt = WarpWeights {
            wx0: wx0 as u8,
            wx1: wx1 as u8,
            wy0: (COORD_ONE - fy) as u16,
            wy1: fy as u16,
        };
        // Each tap: the start of its pixel's codes and step 1 inside the map; outside, the row of
        // `z` codes and step 0 (x' − z = 0). x0 ≥ −2 and y0 ≥ −2 (`pixel_to_q8`).
        let col = |tx: i32| (tx >= 0 && (tx as usize) < w).then_some(tx as usize);
        let (ca, cb) = (col(xa), col(xb));
        let mut src = [zrow.as_ptr(); 4];
        let mut step = [0usize; 4];
        for (r, ty) in [y0, y0 + 1].into_iter().enumerate() {
            if ty >= 0 && (ty as usize) < h {
                let row = ty as usize * w;
                for (j, cx) in [ca, cb].into_iter().enumerate() {
                    if let Some(cx) = cx {
                        src[2 * r + j] = feature[(row + cx) * c..][..c].as_ptr();
                        step[2 * r + j] = 1;
                    }
                }
            }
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
// LayerNorm

/// Tokens whose statistics are computed before the affine pass over a channel chunk.
const LN_TOKENS: usize = 16;
/// Channels per chunk of per-channel constants (a multiple of 16).
const LN_CHUNK: usize = 128;

/// The per-channel constants of one chunk, in channel order (padded entries are harmless).
#[repr(C, align(16))]
struct LnChunk {
    /// `G_c.mantissa`.
    gm: [u32; LN_CHUNK],
    /// `−1` for `γ_c < 0`, else 1.
    sign: [i32; LN_CHUNK],
    /// `G_c.shift − 32`.
    sc: [i64; LN_CHUNK],
    /// `β_c + 2^12 · z_out`.
    beta: [i64; LN_CHUNK],
}

impl LnChunk {
    const fn new() -> Self {
        Self {
            gm: [0; LN_CHUNK],
            sign: [1; LN_CHUNK],
            sc: [-32; LN_CHUNK],
            beta: [0; LN_CHUNK],
        }
    }

    /// Lays out `channels` (at most `LN_CHUNK`) from entry 0.
    fn fill(&mut self, channels: &[NormChannel], z_out: i32) {
        for (j, ch) in channels.iter().enumerate() {
            self.gm[j] = ch.gamma.mantissa as u32;
            self.sign[j] = if ch.gamma_negative { -1 } else { 1 };
            self.sc[j] = ch.gamma.shift as i64 - 32;
            self.beta[j] = ch.beta as i64 + ((z_out as i64) << AFFINE_FRAC_BITS);
        }
    }
}

/// Per-token constants: the inverse standard deviation (`R = 0` for a constant token) and `S1`.
#[derive(Clone, Copy, Default)]
struct LnToken {
    /// `inv.mantissa`, or 0.
    r: u32,
    /// `inv.shift`, or 0.
    si: i64,
    /// `S1` (`|S1| ≤ 255 · 2^22 < 2^30`).
    s1: i32,
}

/// `⌊√x⌋`, exactly [`isqrt_u64`](crate::kernels::reference::norm::isqrt_u64)'s result: the f64
/// square root is within `2^-20` of `√x` (both roundings are relative `2^-53`, and `√x < 2^32`),
/// so the estimate is the floor or one off it, and the integer correction makes it exact.
#[target_feature(enable = "neon")]
fn isqrt_fast(x: u64) -> u64 {
    // The correctly rounded square root (`fsqrt`); saturating cast.
    let root = vget_lane_f64::<0>(vsqrt_f64(vdup_n_f64(x as f64)));
    let mut q = root as u64; // q ≤ 2^32
    while (q as u128) * (q as u128) > x as u128 {
        q -= 1;
    }
    while ((q + 1) as u128) * ((q + 1) as u128) <= x as u128 {
        q += 1;
    }
    q
}

/// [`inverse_std`](crate::kernels::reference::norm::inverse_std) with [`isqrt_fast`] for the
/// floor square root: the same statements otherwise, hence the same result for every argument
/// (checked against it by this module's tests).
#[target_feature(enable = "neon")]
fn inverse_std_fast(n: usize, s1: i64, s2: i64, eps: u64) -> Option<Multiplier> {
    let v = (n as i64).saturating_mul(s2).saturating_sub(s1.saturating_mul(s1));
    if v <= 0 {
        return None;
    }
    let n = n as u128;
    let t = ((v as u128) << EPS_FRAC_BITS).saturating_add((eps as u128).saturating_mul(n.saturating_mul(n)));
    let bits = 128 - t.leading_zeros() as i32;
    let k = (bits - 61).div_euclid(2);
    let t_norm = if k >= 0 { t >> (2 * k) } else { t << (-2 * k) } as u64;
    let q = isqrt_fast(t_norm).max(1);
    let mut r = ((1u64 << 62) + q) / (2 * q);
    let mut shift = INV_STD_BITS + EPS_FRAC_BITS as i32 / 2 - 30 - k;
    if r >= 1 << 31 {
        r = 1 << 30;
        shift += 1;
    }
    Some(Multiplier {
        mantissa: r as i32,
        shift,
    })
}

/// `(Σ d, Σ d²)` over a token, `d = x − z` (module documentation).
#[target_feature(enable = "neon")]
fn ln_sums(x: &[i8], z: i32) -> (i64, i64) {
    let zv = vdupq_n_s8(z as i8);
    let full = x.len() / 16 * 16;
    let mut sx = vdupq_n_s32(0);
    let mut s2 = 0u64;
    // 64 vectors per block: an i16 lane then holds at most 64 · 2 · 128 = 2^14, a u32 lane at
    // most 64 · 4 · 65025 < 2^25.
    for block in x[..full].chunks(16 * 64) {
        let mut a1 = vdupq_n_s16(0);
        let mut a2 = vdupq_n_u32(0);
        for v in block.chunks_exact(16) {
            // SAFETY: `v` holds 16 bytes; unaligned load.
            let xv = unsafe { vld1q_s8(v.as_ptr()) };
            a1 = vpadalq_s8(a1, xv);
            let d = vreinterpretq_u8_s8(vabdq_s8(xv, zv)); // |x − z| ≤ 255: exact
            a2 = vpadalq_u16(a2, vmull_u8(vget_low_u8(d), vget_low_u8(d)));
            a2 = vpadalq_u16(a2, vmull_high_u8(d, d));
        }
        sx = vpadalq_s16(sx, a1);
        s2 += vaddlvq_u32(a2);
    }
    // |Σ x| ≤ 128 · 2^22 < 2^31: the wrapping lane sum is exact.
    let mut s1 = vaddvq_s32(sx) as i64 - full as i64 * z as i64;
    let mut s2 = s2 as i64;
    for &v in &x[full..] {
        let d = (v as i32 - z) as i64;
        s1 += d;
        s2 += d * d;
    }
    (s1, s2)
}

/// Per-call constants of the LayerNorm affine pass.
#[derive(Clone, Copy)]
struct LnConsts {
    n: i32,
    z_in: int8x16_t,
    lo: int8x16_t,
    hi: int8x16_t,
}

/// 16 output codes of one token (codes at `x`) for the channels `j .. j + 16` of `chunk`.
///
/// # Safety
/// NEON; `x` readable and `o` writable for 16 bytes; `j + 16 ≤ LN_CHUNK`.
#[target_feature(enable = "neon")]
#[inline]
unsafe fn ln16(x: *const i8, o: *mut i8, chunk: &LnChunk, j: usize, tok: &LnToken, k: &LnConsts) {
    // SAFETY: the caller's contract; the chunk arrays hold j + 16 entries (unaligned loads).
    unsafe {
        let xv = vld1q_s8(x);
        let d16 = [
            vsubl_s8(vget_low_s8(xv), vget_low_s8(k.z_in)),
            vsubl_high_s8(xv, k.z_in),
        ];
        let negs1 = vdupq_n_s32(-tok.s1);
        let si = vdupq_n_s64(tok.si);
        let mut res = [vdupq_n_s32(0); 4];
        for (q, r) in res.iter_mut().enumerate() {
            let c = j + 4 * q;
            let dh = d16[q / 2];
            let d = if q % 2 == 0 {
                vmovl_s16(vget_low_s16(dh))
            } else {
                vmovl_high_s16(dh)
            };
            // N·d − S1: |N·d| < 2^30 and |S1| < 2^30, exact in i32.
            let a = vmlaq_n_s32(negs1, d, k.n);
            // The combined multiplier (module documentation).
            let gm = vld1q_u32(chunk.gm.as_ptr().add(c));
            let p0 = vmull_n_u32(vget_low_u32(gm), tok.r);
            let p1 = vmull_high_n_u32(gm, tok.r);
            let m_lo = vrshrn_high_n_u64::<30>(vrshrn_n_u64::<30>(p0), p1);
            let m_hi = vrshrn_high_n_u64::<31>(vrshrn_n_u64::<31>(p0), p1);
            let g = vcltzq_s32(vreinterpretq_s32_u32(m_lo));
            let m = vreinterpretq_s32_u32(vbslq_u32(g, m_hi, m_lo)); // < 2^31
            let m = vmulq_s32(m, vld1q_s32(chunk.sign.as_ptr().add(c)));
            let a = vaddq_s32(a, vandq_s32(a, vreinterpretq_s32_u32(g))); // doubled where g
            let x0 = vmull_s32(vget_low_s32(a), vget_low_s32(m));
            let x1 = vmull_high_s32(a, m);
            let nt0 = vaddq_s64(vld1q_s64(chunk.sc.as_ptr().add(c)), si);
            let nt1 = vaddq_s64(vld1q_s64(chunk.sc.as_ptr().add(c + 2)), si);
            let q0 = vaddq_s64(vrshlq_s64(x0, nt0), vld1q_s64(chunk.beta.as_ptr().add(c)));
            let q1 = vaddq_s64(vrshlq_s64(x1, nt1), vld1q_s64(chunk.beta.as_ptr().add(c + 2)));
            *r = vqrshrn_high_n_s64::<12>(vqrshrn_n_s64::<12>(q0), q1);
        }
        let h0 = vqmovn_high_s32(vqmovn_s32(res[0]), res[1]);
        let h1 = vqmovn_high_s32(vqmovn_s32(res[2]), res[3]);
        let b = vqmovn_high_s16(vqmovn_s16(h0), h1);
        vst1q_s8(o, vminq_s8(vmaxq_s8(b, k.lo), k.hi));
    }
}

/// The affine pass of one token over the chunk's `len` channels (`x`, `o` hold `len` codes).
#[target_feature(enable = "neon")]
fn ln_chunk_token(x: &[i8], o: &mut [i8], chunk: &LnChunk, tok: &LnToken, k: &LnConsts) {
    let len = x.len();
    if len >= 16 {
        let mut j = 0;
        while j + 16 <= len {
            // SAFETY: j + 16 ≤ len ≤ LN_CHUNK codes and entries.
            unsafe { ln16(x.as_ptr().add(j), o.as_mut_ptr().add(j), chunk, j, tok, k) };
            j += 16;
        }
        if j < len {
            // The last 16 channels again (same bytes where they overlap).
            // SAFETY: len − 16 + 16 = len.
            unsafe {
                ln16(
                    x.as_ptr().add(len - 16),
                    o.as_mut_ptr().add(len - 16),
                    chunk,
                    len - 16,
                    tok,
                    k,
                )
            };
        }
    } else {
        let mut xb = [0i8; 16];
        xb[..len].copy_from_slice(x);
        let mut ob = [0i8; 16];
        // SAFETY: both buffers hold 16 bytes; the chunk holds 16 ≤ LN_CHUNK entries.
        unsafe { ln16(xb.as_ptr(), ob.as_mut_ptr(), chunk, 0, tok, k) };
        o.copy_from_slice(&ob[..len]);
    }
}

/// NEON LayerNorm of the tokens `tokens` into `out_part` (`tokens.len() · C` codes): the same
/// contract, checks and bytes as the reference
/// [`layer_norm_s8_part`](crate::kernels::reference::norm::layer_norm_s8_part); no scratch.
pub fn layer_norm_s8_part_neon(
    _cpu: Neon,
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
        (norm_scratch_bytes(shape), scratch.len()),
    )?;
    let c = shape.channels;
    let rows = &input[tokens.start * c..tokens.end * c];
    // SAFETY: `_cpu` proves NEON; the lengths were checked (`out_part` holds `rows.len()` codes).
    unsafe { layer_norm_neon(params, c, rows, out_part) };
    Ok(())
}

/// The statistics of one token.
#[target_feature(enable = "neon")]
fn ln_token(x: &[i8], params: &NormParams<'_>) -> LnToken {
    let (s1, s2) = ln_sums(x, params.input_zero_point);
    match inverse_std_fast(x.len(), s1, s2, params.eps) {
        Some(inv) => LnToken {
            r: inv.mantissa as u32,
            si: inv.shift as i64,
            s1: s1 as i32,
        },
        None => LnToken {
            r: 0,
            si: 0,
            s1: s1 as i32,
        },
    }
}

/// # Safety
/// NEON; `rows` and `out` hold the same whole number of tokens of `c` channels, and
/// `params.channels` has `c` entries with checked multipliers.
#[target_feature(enable = "neon")]
unsafe fn layer_norm_neon(params: &NormParams<'_>, c: usize, rows: &[i8], out: &mut [i8]) {
    let k = LnConsts {
        n: c as i32,
        z_in: vdupq_n_s8(params.input_zero_point as i8),
        lo: vdupq_n_s8(params.range.lo as i8),
        hi: vdupq_n_s8(params.range.hi as i8),
    };
    let z_out = params.output_zero_point;
    let mut chunk = LnChunk::new();
    if c <= LN_CHUNK {
        chunk.fill(params.channels, z_out);
        for (x, o) in rows.chunks_exact(c).zip(out.chunks_exact_mut(c)) {
            let tok = ln_token(x, params);
            ln_chunk_token(x, o, &chunk, &tok, &k);
        }
        return;
    }
    for (blk_in, blk_out) in rows.chunks(LN_TOKENS * c).zip(out.chunks_mut(LN_TOKENS * c)) {
        let mut toks = [LnToken::default(); LN_TOKENS];
        for (tok, x) in toks.iter_mut().zip(blk_in.chunks_exact(c)) {
            *tok = ln_token(x, params);
        }
        for c0 in (0..c).step_by(LN_CHUNK) {
            // A last chunk under 16 channels starts 16 before the end (c > LN_CHUNK ≥ 16).
            let start = if c - c0 < 16 { c - 16 } else { c0 };
            let end = (c0 + LN_CHUNK).min(c);
            chunk.fill(&params.channels[start..end], z_out);
            for (tok, (x, o)) in toks.iter().zip(blk_in.chunks_exact(c).zip(blk_out.chunks_exact_mut(c))) {
                ln_chunk_token(&x[start..end], &mut o[start..end], &chunk, tok, &k);
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Bilinear resize

/// Output columns whose taps are computed once per row part.
const RESIZE_COLS: usize = 64;

/// NEON bilinear resize of the output rows `rows` into `out_part` (`rows.len() · out_w · C`
/// codes): the same contract, checks and bytes as the reference
/// [`resize_bilinear_s8_part`](crate::kernels::reference::movement::resize_bilinear_s8_part); no
/// scratch.
pub fn resize_bilinear_s8_part_neon(
    _cpu: Neon,
    shape: &ResampleShape,
    input: &[i8],
    rows: Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    check_resize_bilinear(
        shape,
        input.len(),
        &rows,
        out_part.len(),
        (movement_scratch_bytes(shape), scratch.len()),
    )?;
    // SAFETY: `_cpu` proves NEON; every length was checked.
    unsafe { resize_neon(shape, input, rows, out_part) };
    Ok(())
}

/// 8 output codes from the taps `p00, p01` (row y0) and `p10, p11` (row y1).
///
/// # Safety
/// NEON; the four pointers readable for 8 bytes, `o` writable for 8 bytes.
#[target_feature(enable = "neon")]
#[inline]
unsafe fn resize8(p: [*const i8; 4], w0: i16, w1: i16, wy0: i32, wy1: i32, o: *mut i8) {
    // SAFETY: the caller's contract (unaligned loads and store).
    unsafe {
        let ld = |k: usize| vmovl_s8(vld1_s8(p[k]));
        let (x00, x01, x10, x11) = (ld(0), ld(1), ld(2), ld(3));
        // |top|, |bottom| ≤ 128 · 2^15.
        let line = |a: int16x8_t, b: int16x8_t| {
            (
                vmlal_n_s16(vmull_n_s16(vget_low_s16(a), w0), vget_low_s16(b), w1),
                vmlal_high_n_s16(vmull_high_n_s16(a, w0), b, w1),
            )
        };
        let (t0, t1) = line(x00, x01);
        let (b0, b1) = line(x10, x11);
        let acc = |t: int32x4_t, b: int32x4_t| {
            let lo = vmlal_n_s32(vmull_n_s32(vget_low_s32(t), wy0), vget_low_s32(b), wy1);
            let hi = vmlal_high_n_s32(vmull_high_n_s32(t, wy0), b, wy1);
            vrshrn_high_n_s64::<30>(vrshrn_n_s64::<30>(lo), hi)
        };
        let r = vmovn_high_s32(vmovn_s32(acc(t0, b0)), acc(t1, b1));
        vst1_s8(o, vmovn_s16(r));
    }
}

/// # Safety
/// NEON; the arguments passed `check_resize_bilinear`.
#[target_feature(enable = "neon")]
unsafe fn resize_neon(shape: &ResampleShape, input: &[i8], rows: Range<usize>, out: &mut [i8]) {
    let &ResampleShape {
        in_h,
        in_w,
        channels: c,
        out_h,
        out_w,
    } = shape;
    let row_len = out_w * c;
    let in_row = in_w * c;
    let mut taps = [ResizeTap {
        i0: 0,
        i1: 0,
        w0: 0,
        w1: 0,
    }; RESIZE_COLS];
    for x0 in (0..out_w).step_by(RESIZE_COLS) {
        let nx = RESIZE_COLS.min(out_w - x0);
        for (j, tap) in taps[..nx].iter_mut().enumerate() {
            *tap = resize_tap(x0 + j, in_w, out_w);
        }
        for (oy, out_row) in rows.clone().zip(out.chunks_exact_mut(row_len)) {
            let ty = resize_tap(oy, in_h, out_h);
            let row0 = &input[ty.i0 * in_row..][..in_row];
            let row1 = &input[ty.i1 * in_row..][..in_row];
            for (j, tx) in taps[..nx].iter().enumerate() {
                let o = &mut out_row[(x0 + j) * c..][..c];
                if c < 8 {
                    let (b0, b1) = (tx.i0 * c, tx.i1 * c);
                    for (cc, oc) in o.iter_mut().enumerate() {
                        let (wx0, wx1) = (tx.w0 as i64, tx.w1 as i64);
                        let top = wx0 * row0[b0 + cc] as i64 + wx1 * row0[b1 + cc] as i64;
                        let bottom = wx0 * row1[b0 + cc] as i64 + wx1 * row1[b1 + cc] as i64;
                        let acc = ty.w0 as i64 * top + ty.w1 as i64 * bottom;
                        *oc = ((acc + (1 << 29)) >> 30) as i8;
                    }
                    continue;
                }
                // Weights as i16: 2^15 (its partner 0) becomes (32767, 1) on one tap twice.
                let (a0, a1, w0, w1) = if tx.w0 > i16::MAX as i32 {
                    (tx.i0, tx.i0, i16::MAX, 1)
                } else if tx.w1 > i16::MAX as i32 {
                    (tx.i1, tx.i1, i16::MAX, 1)
                } else {
                    (tx.i0, tx.i1, tx.w0 as i16, tx.w1 as i16)
                };
                let p = [
                    row0[a0 * c..][..c].as_ptr(),
                    row0[a1 * c..][..c].as_ptr(),
                    row1[a0 * c..][..c].as_ptr(),
                    row1[a1 * c..][..c].as_ptr(),
                ];
                let at = |ch: usize| p.map(|q| q.wrapping_add(ch));
                let mut ch = 0;
                while ch + 8 <= c {
                    // SAFETY: each pointer starts a pixel of c ≥ ch + 8 codes; `o` holds c codes.
                    unsafe { resize8(at(ch), w0, w1, ty.w0, ty.w1, o.as_mut_ptr().add(ch)) };
                    ch += 8;
                }
                if ch < c {
                    // The last 8 channels again (same bytes where they overlap).
                    // SAFETY: c ≥ 8, so c − 8 + 8 = c codes from each pixel start.
                    unsafe { resize8(at(c - 8), w0, w1, ty.w0, ty.w1, o.as_mut_ptr().add(c - 8)) };
                }
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Pixel shuffle

/// NEON pixel shuffle of the output rows `rows` into `out_part` (`rows.len() · f·in_w · C_out`
/// codes): the same contract, checks and bytes as the reference
/// [`pixel_shuffle_s8_part`](crate::kernels::reference::movement::pixel_shuffle_s8_part); no
/// scratch. Vectorised for `f = 2`; other factors run the reference index map.
pub fn pixel_shuffle_s8_part_neon(
    _cpu: Neon,
    shape: &PixelShuffleShape,
    input: &[i8],
    rows: Range<usize>,
    out_part: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let (_, out_w, out_c) = check_pixel_shuffle(
        shape,
        input.len(),
        &rows,
        out_part.len(),
        (movement_scratch_bytes(shape), scratch.len()),
    )?;
    // SAFETY: `_cpu` proves NEON; every length was checked.
    unsafe { pixel_shuffle_neon(shape, input, rows, out_w, out_c, out_part) };
    Ok(())
}

/// # Safety
/// NEON; the arguments passed `check_pixel_shuffle`, which returned `(_, out_w, out_c)`.
#[target_feature(enable = "neon")]
unsafe fn pixel_shuffle_neon(
    shape: &PixelShuffleShape,
    input: &[i8],
    rows: Range<usize>,
    out_w: usize,
    out_c: usize,
    out: &mut [i8],
) {
    let &PixelShuffleShape {
        in_w, in_c, factor: f, ..
    } = shape;
    for (oy, out_row) in rows.zip(out.chunks_exact_mut(out_w * out_c)) {
        let (h, i) = (oy / f, oy % f);
        if f == 1 {
            out_row.copy_from_slice(&input[h * in_w * in_c..][..in_w * in_c]);
            continue;
        }
        if f != 2 {
            for (ox, out_pixel) in out_row.chunks_exact_mut(out_c).enumerate() {
                let (w, j) = (ox / f, ox % f);
                let in_pixel = &input[(h * in_w + w) * in_c..][..in_c];
                for (c, o) in out_pixel.iter_mut().enumerate() {
                    *o = in_pixel[(c * f + i) * f + j];
                }
            }
            continue;
        }
        for (w, pair) in out_row.chunks_exact_mut(2 * out_c).enumerate() {
            let in_pixel = &input[(h * in_w + w) * in_c..][..in_c];
            let (o0, o1) = pair.split_at_mut(out_c);
            let step = |c: usize, o0: &mut [i8], o1: &mut [i8]| {
                // SAFETY: 4c + 64 ≤ 4·out_c = in_c input codes; c + 16 ≤ out_c codes of o0, o1.
                unsafe {
                    let v = vld4q_s8(in_pixel.as_ptr().add(4 * c));
                    let (a, b) = if i == 0 { (v.0, v.1) } else { (v.2, v.3) };
                    vst1q_s8(o0.as_mut_ptr().add(c), a);
                    vst1q_s8(o1.as_mut_ptr().add(c), b);
                }
            };
            if out_c >= 16 {
                let mut c = 0;
                while c + 16 <= out_c {
                    step(c, o0, o1);
                    c += 16;
                }
                if c < out_c {
                    // The last 16 channels again (same bytes where they overlap).
                    step(out_c - 16, o0, o1);
                }
            } else {
                for c in 0..out_c {
                    o0[c] = in_pixel[4 * c + 2 * i];
                    o1[c] = in_pixel[4 * c + 2 * i + 1];
                }
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Convex upsampling

/// NEON convex upsampling of the output rows `rows` into `out_part` (`rows.len() · f·w` values):
/// the same contract, checks and bytes as the reference
/// [`convex_upsample_s16_part`](crate::kernels::reference::attention::convex_upsample_s16_part);
/// no scratch.
#[allow(clippy::too_many_arguments)]
pub fn convex_upsample_s16_part_neon(
    _cpu: Neon,
    shape: &ConvexUpsampleShape,
    params: &ConvexUpsampleParams<'_>,
    mask: &[i8],
    inv: &[i16],
    rows: Range<usize>,
    out_part: &mut [i16],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    check_convex_upsample(
        shape,
        params,
        mask.len(),
        inv.len(),
        &rows,
        out_part.len(),
        (convex_upsample_scratch_bytes(shape), scratch.len()),
    )?;
    // SAFETY: `_cpu` proves NEON; every length was checked.
    unsafe { convex_neon(shape, params.exp_table, mask, inv, rows, out_part) };
    Ok(())
}

/// The reference formula for one output value from the differences `m − c_k` (`d[k]`).
#[inline]
fn convex_value(d: [u8; CONVEX_TAPS], taps: &[i64; CONVEX_TAPS], table: &[u32; CONVEX_EXP_LEN]) -> i16 {
    let (mut num, mut den) = (0i64, 0i64);
    for (&dk, &t) in d.iter().zip(taps) {
        let e = table[dk as usize] as i64;
        num += e * t;
        den += e;
    }
    // den ≥ E[0] > 0; |num| < 2^52.
    let val = (2 * num + den).div_euclid(2 * den);
    val.clamp(i16::MIN as i64, i16::MAX as i64) as i16
}

/// 8 output values `b .. b + 8` (mask codes at `m + k·f² + off`).
///
/// # Safety
/// NEON; `m + k·f² + off .. + 8` is readable for every `k < 9`.
#[target_feature(enable = "neon")]
#[inline]
unsafe fn convex8(
    m: *const i8,
    off: usize,
    f2: usize,
    taps: &[i64; CONVEX_TAPS],
    table: &[u32; CONVEX_EXP_LEN],
    out: &mut [i16],
) {
    // SAFETY: the caller's contract.
    let codes: [int8x8_t; CONVEX_TAPS] = core::array::from_fn(|k| unsafe { vld1_s8(m.add(k * f2 + off)) });
    let mx = codes.iter().fold(codes[0], |a, &c| vmax_s8(a, c));
    // m − c_k in [0, 255] as u8.
    let mut d = [[0u8; 8]; CONVEX_TAPS];
    for (dk, &c) in d.iter_mut().zip(&codes) {
        // SAFETY: `dk` holds 8 bytes.
        unsafe { vst1_u8(dk.as_mut_ptr(), vreinterpret_u8_s8(vsub_s8(mx, c))) };
    }
    for (l, o) in out.iter_mut().enumerate().take(8) {
        *o = convex_value(d.map(|dk| dk[l]), taps, table);
    }
}

/// # Safety
/// NEON; the arguments passed `check_convex_upsample`.
#[target_feature(enable = "neon")]
unsafe fn convex_neon(
    shape: &ConvexUpsampleShape,
    table: &[u32; CONVEX_EXP_LEN],
    mask: &[i8],
    inv: &[i16],
    rows: Range<usize>,
    out: &mut [i16],
) {
    let ConvexUpsampleShape {
        height,
        width,
        factor: f,
    } = *shape;
    let f2 = f * f;
    let mc = CONVEX_TAPS * f2;
    let out_w = f * width;
    for (oy, out_row) in rows.zip(out.chunks_exact_mut(out_w)) {
        let (y, a) = (oy / f, oy % f);
        for x in 0..width {
            let mut taps = [0i64; CONVEX_TAPS];
            for (k, t) in taps.iter_mut().enumerate() {
                let (ty, tx) = ((y + k / 3) as isize - 1, (x + k % 3) as isize - 1);
                if ty >= 0 && tx >= 0 && (ty as usize) < height && (tx as usize) < width {
                    *t = inv[ty as usize * width + tx as usize] as i64;
                }
            }
            let m = &mask[(y * width + x) * mc..][..mc];
            let o = &mut out_row[f * x..][..f];
            if f >= 8 {
                let mut b = 0;
                while b + 8 <= f {
                    // SAFETY: k·f² + a·f + b + 8 ≤ k·f² + f² ≤ mc for k < 9.
                    unsafe { convex8(m.as_ptr(), a * f + b, f2, &taps, table, &mut o[b..]) };
                    b += 8;
                }
                if b < f {
                    // The last 8 values again (the same values where they overlap).
                    // SAFETY: as above with b = f − 8.
                    unsafe { convex8(m.as_ptr(), a * f + f - 8, f2, &taps, table, &mut o[f - 8..]) };
                }
            } else {
                for (bb, ob) in o.iter_mut().enumerate() {
                    let code = |k: usize| m[k * f2 + a * f + bb];
                    let mx = (0..CONVEX_TAPS).map(code).fold(i8::MIN, i8::max);
                    let d = core::array::from_fn(|k| (mx as i32 - code(k) as i32) as u8);
                    *ob = convex_value(d, &taps, table);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// xorshift64.
    struct Rng(u64);

    impl Rng {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            self.0
        }
    }

    #[test]
    fn neon_isqrt_fast_is_the_floor_square_root() {
        if Neon::detect().is_none() {
            return;
        }
        let mut rng = Rng(0x1234_5678_9abc_def1);
        // SAFETY: NEON detected.
        let check = |x: u64| assert_eq!(unsafe { isqrt_fast(x) }, isqrt_u64(x), "{x}");
        for x in 0..10_000 {
            check(x);
        }
        for q in [1u64 << 30, (1 << 31) - 1, 1 << 31, (1 << 32) - 1, 3_037_000_499] {
            let sq = q * q;
            for x in [sq - 1, sq, sq + 1, sq.saturating_add(2 * q + 1)] {
                check(x);
            }
        }
        check(u64::MAX);
        for _ in 0..20_000 {
            let t = (1u64 << 60) + (rng.next() >> 3) % (3u64 << 60);
            check(t);
            let q = isqrt_u64(t);
            check(q * q);
            check(q * q - 1);
        }
    }

    #[test]
    fn neon_inverse_std_fast_matches_reference() {
        if Neon::detect().is_none() {
            return;
        }
        let mut rng = Rng(0x0bad_cafe_dead_beef);
        for _ in 0..20_000 {
            let n = 1 + (rng.next() % (1 << 22)) as usize;
            let s1 = (rng.next() % (511 * n as u64 + 1)) as i64 - 255 * n as i64;
            let lo = (s1 * s1) / n as i64;
            let s2 = lo + (rng.next() % ((65025 * n as i64 - lo + 1) as u64)) as i64;
            let eps = rng.next() >> (rng.next() % 64);
            // SAFETY: NEON detected.
            let fast = unsafe { inverse_std_fast(n, s1, s2, eps) };
            assert_eq!(fast, inverse_std(n, s1, s2, eps), "{n} {s1} {s2} {eps}");
        }
    }
}
