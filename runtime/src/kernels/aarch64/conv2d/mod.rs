//! Arm64 NEON int8 convolution: an implicit GEMM over an i8 im2col panel, micro-kernel `16x2`
//! (16 output channels × 2 output pixels, the reduction in pairs of 4-tap groups), bit-identical
//! to [`conv2d_s8_packed_rows`](crate::kernels::reference::conv2d_s8_packed_rows). This module
//! also holds what the dot-product kernel ([`dotprod`]) shares with
//! it: the scratch plan, the panel, the per-channel constants and the requantizing epilogue
//! ([`epilogue`], which the NEON Winograd loops, [`winograd`], share too).
//!
//! # Why it is exact
//!
//! The panel holds the raw codes `x_q` (i8) of every tap of every pixel, the code `z_in` for a
//! padded tap (a padded tap is real 0, which is the code `z_in`), and 0 for the taps `K..` of
//! the row padding. The kernel computes, per output channel `c`, the wrapping i32 sum
//! `off[c] + Σ_{k<Kp} w[c][k] · panel[k]` with `off[c] = bias[c] − z_in · Σ_{k<K} w[c][k]`
//! (computed here from the packed weights, the taps `≥ K` masked off). Since the panel is
//! `z_in` at padded taps and 0 past `K`, this is `bias[c] + Σ_{valid taps} w · (x_q − z_in)`,
//! the reference's sum, modulo 2^32. The reference's sum is that same integer modulo 2^32 (its
//! i32 products are exact, its additions wrap), so the two agree bit for bit whatever the order;
//! and where the weights passed `check_packed_weights` both are the true, in-range value.
//!
//! The NEON products: `smull` multiplies 8 weight bytes by 8 panel bytes into i16
//! (`|w · x| ≤ 127 · 128 = 16256`, weights are never −128), `smlal` adds the product of the next
//! 4-tap group into the same i16 lane (two products: `|s| ≤ 32512 < 2^15`, no wrap), and
//! `sadalp` adds the i16 pairs into the i32 accumulators. So every product enters the i32 sum
//! exactly. (Weight bytes of the layout padding — taps `≥ K`, channels `≥ out_c` — meet panel
//! zeros or land in lanes that are never stored.)
//!
//! # The epilogue
//!
//! The reference `requantize` is `y = (acc · M + 2^(t−1)) >> t` (`t = 31 − shift ∈ [1, 62]`), plus
//! `z_out`, clamped. Two exact vector forms:
//! - **every channel of the block with `t ≥ 32`** (a multiplier below 1/2, or `M = 0`):
//!   `sqdmulh(acc, M) = ⌊acc · M / 2^31⌋` (no saturation: `M ≥ 0`), then `srshl` by `−(t − 31)`,
//!   which adds `2^(t−32)` and shifts right by `t − 31` (the Arm pseudocode computes the rounding
//!   add in unbounded integers). As `⌊(⌊X / 2^31⌋ + 2^(t−32)) / 2^(t−31)⌋ = ⌊(X + 2^(t−1)) / 2^t⌋`
//!   (nested floor divisions compose, and `2^(t−32) · 2^31` is an integer), this is `y` exactly.
//!   With `M = 0` both give 0.
//! - **otherwise**: `smull`/`smull2` give `acc · M` in i64 lanes, `srshl` by `−t` is exactly
//!   `(acc · M + 2^(t−1)) >> t` (unbounded rounding add, and the result fits), and `sqxtn`
//!   saturates to i32.
//!
//! Then `sqxtn` to i16 (saturating), `sqadd` of `z_out` in i16, `sqxtn` to i8 and `smax`/`smin`
//! with `lo`/`hi`. Every saturation there happens only where the exact `y + z_out` is already
//! outside `[-128, 127] ⊇ [lo, hi]` on the same side (`|z_out| ≤ 128 ≪ 2^15`), so the clamp gives
//! the reference's code.
//!
//! # Register use of the NEON micro-kernel (32 vector registers)
//!
//! 16 accumulators (2 pixels × 8 registers; a register holds 2 channels × 2 tap halves), 8 weight
//! registers (two 64-byte lines: 2 groups of 4 taps × 16 channels), 4 broadcasts (`ld1r` of a
//! pixel's 4 taps, for 2 pixels × 2 groups) and 4 product temporaries. The main loop is one
//! `asm!` block: per pair of groups, 2 post-indexed `ld1` of 64 bytes, 4 post-indexed `ld1r`, 16
//! `smull`/`smull2`, 16 `smlal`/`smlal2`, 16 `sadalp` and `subs`/`b.ne`: 256 MACs in 56
//! instructions, 4.6 MACs per instruction (the products-and-pair-sums pattern caps at 5.3).

mod dotprod;
mod epilogue;
mod winograd;
mod winograd1d;

use core::arch::aarch64::*;
use core::ops::Range;

use super::Neon;
use crate::kernels::conv2d::{direct_on_winograd, Conv2dLoops, PanelWindows};
use crate::kernels::packed::{PackedLayout, PACK_KR, PACK_NR};
use crate::kernels::reference::winograd::{WinogradConv2dParams, WinogradVariant};
use crate::kernels::reference::PackedConv2dParams;
use crate::kernels::{Conv2dShape, Padding};

pub(crate) use epilogue::{block_consts, store_codes, BlockConsts, Requant};

/// Bytes of one packed weight line (16 channels × 4 taps).
pub(crate) const LINE: usize = PACK_NR * PACK_KR;

/// The panel holds a multiple of this many pixel rows (the dot-product tile height; the NEON
/// tile of 2 divides it).
pub(crate) const PANEL_STEP: usize = 4;

/// Where the scratch puts the constants table and the panel.
pub(crate) struct Plan {
    /// `K`, and the groups of 4 taps `ceil(K / 4)`.
    pub(crate) k: usize,
    pub(crate) kq: usize,
    /// Bytes of one panel row: `4 · kq` rounded up to 16 (the tail of the row is 0).
    pub(crate) rs: usize,
    /// Pixel rows of the panel (a multiple of [`PANEL_STEP`], at least one step).
    pub(crate) rows: usize,
    /// The constants of every block (`blocks` entries) when they fit, else null (then they are
    /// computed per panel and block).
    pub(crate) table: *mut BlockConsts,
    /// The panel, 16-byte aligned.
    pub(crate) panel: *mut i8,
}

/// Lays out `scratch` (exactly `conv2d_bytes(shape)` bytes, so `panel_pixels(Kp) · Kp · 2
/// + 32`): a 16-byte aligned table of [`BlockConsts`] if it leaves room for a 4-row panel, then
/// the panel with as many rows as fit. `None` only if not even 4 rows fit, which the size of
/// `conv2d_bytes` rules out (see the body).
///
/// # Safety
/// The shape valid (checked: `K` does not overflow).
pub(crate) unsafe fn plan(shape: &Conv2dShape, scratch: &mut [u8]) -> Option<Plan> {
    let k = shape.kernel_h * shape.kernel_w * shape.in_c; // no overflow: checked
    let kq = k.div_ceil(PACK_KR);
    let rs = (kq * PACK_KR).div_ceil(16) * 16;
    let blocks = shape.out_c.div_ceil(PACK_NR);
    let base = scratch.as_mut_ptr();
    let align = base.align_offset(16).min(16);
    let avail = scratch.len().saturating_sub(align);
    let table_bytes = blocks.saturating_mul(core::mem::size_of::<BlockConsts>());
    // panel_pixels ≥ 6 rows of Kp i16 = 12·Kp bytes, and 4 · rs ≤ 4 · Kp + 48 ≤ 12 · Kp + 16
    // (Kp ≥ 4): a 4-row panel always fits without the table.
    let with_table = avail.saturating_sub(table_bytes) / rs;
    let (table, panel_off, rows) = if table_bytes <= avail && with_table >= PANEL_STEP {
        // SAFETY: align ≤ 16 < scratch.len().
        (
            unsafe { base.add(align).cast::<BlockConsts>() },
            align + table_bytes,
            with_table,
        )
    } else {
        (core::ptr::null_mut(), align, avail / rs)
    };
    let rows = rows / PANEL_STEP * PANEL_STEP;
    if rows == 0 {
        return None;
    }
    Some(Plan {
        k,
        kq,
        rs,
        rows,
        table,
        // SAFETY: panel_off + rows · rs ≤ scratch.len() by the choice above.
        panel: unsafe { base.add(panel_off).cast::<i8>() },
    })
}

/// Copies `n` bytes (any `n`; non-overlapping buffers) with 16/8/4/2/1-byte moves, the last move
/// overlapping the previous one instead of a byte loop.
///
/// # Safety
/// NEON; `src` valid for `n` reads, `dst` for `n` writes.
#[target_feature(enable = "neon")]
#[inline]
pub(crate) unsafe fn copy_small(src: *const i8, dst: *mut i8, n: usize) {
    use core::ptr::{read_unaligned as rd, write_unaligned as wr};
    // SAFETY (all moves): each covers `[0, w)` or `[n − w, n)` with `w ≤ n`.
    unsafe {
        if n >= 32 {
            // 64 bytes per step (one 4-register `ld1`/`st1` pair), then at most two 32-byte
            // moves: `[i, i + 32)` if more than 32 are left, and the last 32 bytes `[n − 32, n)`
            // (which reach back over bytes already copied when fewer are left).
            let mut i = 0;
            while i + 64 <= n {
                vst1q_s8_x4(dst.add(i), vld1q_s8_x4(src.add(i)));
                i += 64;
            }
            if n - i > 32 {
                vst1q_s8_x2(dst.add(i), vld1q_s8_x2(src.add(i)));
            }
            if i < n {
                vst1q_s8_x2(dst.add(n - 32), vld1q_s8_x2(src.add(n - 32)));
            }
        } else if n >= 16 {
            vst1q_s8(dst, vld1q_s8(src));
            vst1q_s8(dst.add(n - 16), vld1q_s8(src.add(n - 16)));
        } else if n >= 8 {
            wr(dst.cast::<u64>(), rd(src.cast::<u64>()));
            wr(dst.add(n - 8).cast::<u64>(), rd(src.add(n - 8).cast::<u64>()));
        } else if n >= 4 {
            wr(dst.cast::<u32>(), rd(src.cast::<u32>()));
            wr(dst.add(n - 4).cast::<u32>(), rd(src.add(n - 4).cast::<u32>()));
        } else if n >= 2 {
            wr(dst.cast::<u16>(), rd(src.cast::<u16>()));
            wr(dst.add(n - 2).cast::<u16>(), rd(src.add(n - 2).cast::<u16>()));
        } else if n == 1 {
            *dst = *src;
        }
    }
}

/// Writes `n` bytes of `v` (every byte of `v` equal) at `dst`.
///
/// # Safety
/// NEON; `dst` valid for `n` writes.
#[target_feature(enable = "neon")]
#[inline]
unsafe fn fill_small(dst: *mut i8, v: i8, n: usize) {
    use core::ptr::write_unaligned as wr;
    let b = v as u8 as u64 * 0x0101_0101_0101_0101;
    // SAFETY (all stores): each covers `[0, w)` or `[n − w, n)` with `w ≤ n`.
    unsafe {
        if n >= 16 {
            let vv = vdupq_n_s8(v);
            let mut i = 0;
            while i + 16 <= n {
                vst1q_s8(dst.add(i), vv);
                i += 16;
            }
            if i < n {
                vst1q_s8(dst.add(n - 16), vv);
            }
        } else if n >= 8 {
            wr(dst.cast::<u64>(), b);
            wr(dst.add(n - 8).cast::<u64>(), b);
        } else if n >= 4 {
            wr(dst.cast::<u32>(), b as u32);
            wr(dst.add(n - 4).cast::<u32>(), b as u32);
        } else if n >= 2 {
            wr(dst.cast::<u16>(), b as u16);
            wr(dst.add(n - 2).cast::<u16>(), b as u16);
        } else if n == 1 {
            *dst = v;
        }
    }
}

/// Fills panel rows `0..n` with pixels `p0..p0 + n`: raw codes, `z_in` at padded taps, 0 from `K`
/// to the row end `rs`. (Rows `n..` of the last tile keep stale bytes: their sums are never
/// stored.)
///
/// # Safety
/// NEON; `panel` valid for `n · rs` bytes with `rs ≥ K`; the shape checked against `input`.
#[target_feature(enable = "neon")]
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn fill_panel(
    shape: &Conv2dShape,
    out_w: usize,
    z_in: i32,
    input: &[i8],
    p0: usize,
    n: usize,
    rs: usize,
    panel: *mut i8,
) {
    let (in_c, kernel_h, kernel_w) = (shape.in_c, shape.kernel_h, shape.kernel_w);
    let (stride_h, stride_w, padding) = (shape.stride_h, shape.stride_w, shape.padding);
    let z = z_in as i8;
    let run = kernel_w * in_c;
    let k = kernel_h * run;
    if kernel_h == 1 && kernel_w == 1 && stride_h == 1 && stride_w == 1 && padding == Padding::NONE {
        // Pointwise: output pixel p is input pixel p, and the rows are consecutive input bytes.
        let src = &input[p0 * in_c..][..n * in_c];
        if rs == in_c {
            // SAFETY: n · rs bytes of the panel, all of `src`.
            unsafe { copy_small(src.as_ptr(), panel, src.len()) };
        } else {
            for r in 0..n {
                // SAFETY: row r < n: in_c bytes of `src` and rs ≥ in_c bytes of the panel.
                unsafe {
                    copy_small(src.as_ptr().add(r * in_c), panel.add(r * rs), in_c);
                    fill_small(panel.add(r * rs + in_c), 0, rs - in_c);
                }
            }
        }
        return;
    }
    let windows = PanelWindows::of(shape, out_w);
    let (row_step, src_step) = (windows.row_step, windows.src_step);
    // The row past K is zero.
    let tail = |r: usize| {
        if rs > k {
            // SAFETY: K..rs lie inside row r < n.
            unsafe { fill_small(panel.add(r * rs + k), 0, rs - k) };
        }
    };
    windows.walk(
        input,
        out_w,
        (p0, n),
        |r, m, src| {
            // Every tap inside (most pixels): each kernel row is `run` consecutive input bytes.
            // SAFETY: window i < m starts at i · src_step of `src` and spans `window` bytes; its
            // panel row r + i < n.
            unsafe {
                copy_windows(
                    src.as_ptr(),
                    src_step,
                    panel.add(r * rs),
                    rs,
                    m,
                    kernel_h,
                    row_step,
                    run,
                )
            };
            (r..r + m).for_each(tail);
        },
        |r, oy, ox| {
            // SAFETY: the caller's contract (a border pixel: some taps padded), row r < n.
            unsafe { fill_border_row(shape, z, input, ox * stride_w, oy * stride_h, panel.add(r * rs)) };
            tail(r);
        },
    );
}

/// Copies the `kernel_h` tap rows (`run` bytes each, `row_step` apart) of `m` windows
/// (`src_step` apart) into panel rows `0..m` (`rs` apart) at `dst`.
///
/// # Safety
/// NEON; `src` valid for `(m − 1) · src_step + (kernel_h − 1) · row_step + run` reads, `dst`
/// for `m` rows of `rs ≥ kernel_h · run` bytes.
#[target_feature(enable = "neon")]
#[allow(clippy::too_many_arguments)]
unsafe fn copy_windows(
    src: *const i8,
    src_step: usize,
    dst: *mut i8,
    rs: usize,
    m: usize,
    kernel_h: usize,
    row_step: usize,
    run: usize,
) {
    for i in 0..m {
        // SAFETY: window i and panel row i, as the contract says.
        let (s, d) = unsafe { (src.add(i * src_step), dst.add(i * rs)) };
        for ky in 0..kernel_h {
            // SAFETY: tap row ky of window i.
            unsafe { copy_small(s.add(ky * row_step), d.add(ky * run), run) };
        }
    }
}

/// The `K` taps of one panel row for the pixel whose first tap is at `(by, bx)` of the padded
/// frame, some taps in the padding: raw codes inside, `z` (the code of real 0) outside.
///
/// # Safety
/// NEON; `dst` valid for `K` writes; the shape checked against `input`.
#[target_feature(enable = "neon")]
unsafe fn fill_border_row(shape: &Conv2dShape, z: i8, input: &[i8], bx: usize, by: usize, dst: *mut i8) {
    let (in_h, in_w, in_c, padding) = (shape.in_h, shape.in_w, shape.in_c, shape.padding);
    let (kernel_h, kernel_w) = (shape.kernel_h, shape.kernel_w);
    let (dilation_h, dilation_w) = (shape.dilation_h, shape.dilation_w);
    let run = kernel_w * in_c;
    let end = padding.left + in_w;
    let span = (kernel_w - 1) * dilation_w;
    let (kx0, kx1) = if bx >= padding.left && bx + span < end {
        (0, kernel_w) // every column inside (no division)
    } else {
        let kx0 = if bx >= padding.left {
            0
        } else {
            (padding.left - bx).div_ceil(dilation_w).min(kernel_w)
        };
        let kx1 = if bx >= end {
            0
        } else {
            ((end - 1 - bx) / dilation_w + 1).min(kernel_w)
        };
        (kx0, kx1.max(kx0))
    };
    for ky in 0..kernel_h {
        // SAFETY: the tap row ky lies in `[0, K)` of the row.
        let d = unsafe { dst.add(ky * run) };
        let py = by + ky * dilation_h;
        if py < padding.top || py - padding.top >= in_h || kx0 == kx1 {
            // SAFETY: run bytes of the row.
            unsafe { fill_small(d, z, run) };
            continue;
        }
        let iy = py - padding.top;
        // SAFETY (fills): taps 0..kx0 and kx1..kernel_w of this tap row.
        unsafe {
            if kx0 > 0 {
                fill_small(d, z, kx0 * in_c);
            }
            if kx1 < kernel_w {
                fill_small(d.add(kx1 * in_c), z, (kernel_w - kx1) * in_c);
            }
        }
        let x0 = bx + kx0 * dilation_w - padding.left;
        if dilation_w == 1 {
            let src = &input[(iy * in_w + x0) * in_c..][..(kx1 - kx0) * in_c];
            // SAFETY: `src` is inside the input; taps kx0..kx1 are inside the tap row.
            unsafe { copy_small(src.as_ptr(), d.add(kx0 * in_c), src.len()) };
        } else {
            for (i, kx) in (kx0..kx1).enumerate() {
                let src = &input[(iy * in_w + x0 + i * dilation_w) * in_c..][..in_c];
                // SAFETY: as above, for tap kx.
                unsafe { copy_small(src.as_ptr(), d.add(kx * in_c), in_c) };
            }
        }
    }
}

/// The address of channel `first` of pixel row `row` (relative to the part) in the output part
/// at `base`, computed without a bounds promise (`wrapping_add`): callers pass rows below the
/// part's length and `first < out_c`, which keeps it inside the output.
#[inline(always)]
pub(crate) fn out_at(base: *mut i8, row: usize, out_c: usize, first: usize) -> *mut i8 {
    base.wrapping_add(row * out_c + first)
}

/// The 16x2 tile: panel rows `a` and `a + rs` times the block's lines `w` over `kq` groups;
/// requantizes and stores the first `valid` (1 or 2) pixels' `width` codes at `out[0]`, `out[1]`.
///
/// # Safety
/// NEON; `a` valid for `rs + 4 · kq` bytes (4-aligned), `w` for `kq` lines, `out[r]` for `width`
/// bytes for `r < valid`.
#[target_feature(enable = "neon")]
#[allow(clippy::too_many_arguments)]
unsafe fn tile_16x2(
    a: *const i8,
    rs: usize,
    w: *const i8,
    kq: usize,
    c: &BlockConsts,
    rq: &Requant,
    out: [*mut i8; 2],
    valid: usize,
    width: usize,
) {
    let q = kq / 2 * 2;
    let mut acc = if q > 0 {
        // The main loop, 2 groups per iteration: accumulators v0-v15 from 0 (pixel p in
        // v(8p)..v(8p + 8), register 2u + h: channels 4u + 2h, 4u + 2h + 1, two tap halves
        // each), weight lines v16-v19 and v20-v23, broadcasts v24-v27 (pixel p, group g in
        // v(24 + 2p + g)), products v28-v31.
        let (mut a0, mut a1, mut wp, mut n) = (a, a.wrapping_add(rs), w, kq / 2);
        let (c0, c1, c2, c3, c4, c5, c6, c7, c8, c9, c10, c11, c12, c13, c14, c15);
        // SAFETY: NEON (this function's feature); the loop reads 8 · (kq / 2) ≤ 4 · kq bytes of
        // each row, 4-aligned, and kq / 2 · 2 ≤ kq lines of `w`, and writes no memory; n ≥ 1.
        unsafe {
            core::arch::asm!(
                "movi v0.4s, #0", "movi v1.4s, #0", "movi v2.4s, #0", "movi v3.4s, #0",
                "movi v4.4s, #0", "movi v5.4s, #0", "movi v6.4s, #0", "movi v7.4s, #0",
                "movi v8.4s, #0", "movi v9.4s, #0", "movi v10.4s, #0", "movi v11.4s, #0",
                "movi v12.4s, #0", "movi v13.4s, #0", "movi v14.4s, #0", "movi v15.4s, #0",
                "2:",
                "ld1 {{v16.16b, v17.16b, v18.16b, v19.16b}}, [{w}], #64",
                "ld1 {{v20.16b, v21.16b, v22.16b, v23.16b}}, [{w}], #64",
                "ld1r {{v24.4s}}, [{a0}], #4", "ld1r {{v25.4s}}, [{a0}], #4",
                "ld1r {{v26.4s}}, [{a1}], #4", "ld1r {{v27.4s}}, [{a1}], #4",
                "smull v28.8h, v16.8b, v24.8b", "smull2 v29.8h, v16.16b, v24.16b",
                "smlal v28.8h, v20.8b, v25.8b", "smlal2 v29.8h, v20.16b, v25.16b",
                "sadalp v0.4s, v28.8h", "sadalp v1.4s, v29.8h",
                "smull v30.8h, v17.8b, v24.8b", "smull2 v31.8h, v17.16b, v24.16b",
                "smlal v30.8h, v21.8b, v25.8b", "smlal2 v31.8h, v21.16b, v25.16b",
                "sadalp v2.4s, v30.8h", "sadalp v3.4s, v31.8h",
                "smull v28.8h, v18.8b, v24.8b", "smull2 v29.8h, v18.16b, v24.16b",
                "smlal v28.8h, v22.8b, v25.8b", "smlal2 v29.8h, v22.16b, v25.16b",
                "sadalp v4.4s, v28.8h", "sadalp v5.4s, v29.8h",
                "smull v30.8h, v19.8b, v24.8b", "smull2 v31.8h, v19.16b, v24.16b",
                "smlal v30.8h, v23.8b, v25.8b", "smlal2 v31.8h, v23.16b, v25.16b",
                "sadalp v6.4s, v30.8h", "sadalp v7.4s, v31.8h",
                "smull v28.8h, v16.8b, v26.8b", "smull2 v29.8h, v16.16b, v26.16b",
                "smlal v28.8h, v20.8b, v27.8b", "smlal2 v29.8h, v20.16b, v27.16b",
                "sadalp v8.4s, v28.8h", "sadalp v9.4s, v29.8h",
                "smull v30.8h, v17.8b, v26.8b", "smull2 v31.8h, v17.16b, v26.16b",
                "smlal v30.8h, v21.8b, v27.8b", "smlal2 v31.8h, v21.16b, v27.16b",
                "sadalp v10.4s, v30.8h", "sadalp v11.4s, v31.8h",
                "smull v28.8h, v18.8b, v26.8b", "smull2 v29.8h, v18.16b, v26.16b",
                "smlal v28.8h, v22.8b, v27.8b", "smlal2 v29.8h, v22.16b, v27.16b",
                "sadalp v12.4s, v28.8h", "sadalp v13.4s, v29.8h",
                "smull v30.8h, v19.8b, v26.8b", "smull2 v31.8h, v19.16b, v26.16b",
                "smlal v30.8h, v23.8b, v27.8b", "smlal2 v31.8h, v23.16b, v27.16b",
                "sadalp v14.4s, v30.8h", "sadalp v15.4s, v31.8h",
                "subs {n}, {n}, #1",
                "b.ne 2b",
                a0 = inout(reg) a0, a1 = inout(reg) a1, w = inout(reg) wp, n = inout(reg) n,
                out("v0") c0, out("v1") c1, out("v2") c2, out("v3") c3,
                out("v4") c4, out("v5") c5, out("v6") c6, out("v7") c7,
                out("v8") c8, out("v9") c9, out("v10") c10, out("v11") c11,
                out("v12") c12, out("v13") c13, out("v14") c14, out("v15") c15,
                out("v16") _, out("v17") _, out("v18") _, out("v19") _, out("v20") _, out("v21") _,
                out("v22") _, out("v23") _, out("v24") _, out("v25") _, out("v26") _, out("v27") _,
                out("v28") _, out("v29") _, out("v30") _, out("v31") _,
                options(nostack, readonly)
            )
        };
        let _ = (a0, a1, wp, n);
        [[c0, c1, c2, c3, c4, c5, c6, c7], [c8, c9, c10, c11, c12, c13, c14, c15]]
    } else {
        [[vdupq_n_s32(0); 8]; 2]
    };
    let rows = [a, a.wrapping_add(rs)];
    if q < kq {
        // SAFETY: line q < kq; taps 4q..4q + 4 of each row.
        unsafe {
            let wa = vld1q_s8_x4(w.add(q * LINE));
            let wa = [wa.0, wa.1, wa.2, wa.3];
            for (p, row) in rows.iter().enumerate() {
                let xa = vreinterpretq_s8_s32(vld1q_dup_s32(row.add(4 * q).cast::<i32>()));
                for u in 0..4 {
                    acc[p][2 * u] = vpadalq_s16(acc[p][2 * u], vmull_s8(vget_low_s8(wa[u]), vget_low_s8(xa)));
                    acc[p][2 * u + 1] = vpadalq_s16(acc[p][2 * u + 1], vmull_high_s8(wa[u], xa));
                }
            }
        }
    }
    // SAFETY: 16 i32 offsets.
    let offs = unsafe {
        [
            vld1q_s32(c.offs.as_ptr()),
            vld1q_s32(c.offs.as_ptr().add(4)),
            vld1q_s32(c.offs.as_ptr().add(8)),
            vld1q_s32(c.offs.as_ptr().add(12)),
        ]
    };
    // Register 2u: (c 4u taps 0-1, c 4u taps 2-3, c 4u+1 ..); 2u + 1 the same for 4u+2, 4u+3.
    let sums = |a: [int32x4_t; 8]| {
        [
            vaddq_s32(vpaddq_s32(a[0], a[1]), offs[0]),
            vaddq_s32(vpaddq_s32(a[2], a[3]), offs[1]),
            vaddq_s32(vpaddq_s32(a[4], a[5]), offs[2]),
            vaddq_s32(vpaddq_s32(a[6], a[7]), offs[3]),
        ]
    };
    // Destructured (not indexed by a run-time row) so that the accumulators stay in registers.
    let [a0, a1] = acc;
    // SAFETY (stores): out[p] valid for width bytes for p < valid (valid ≥ 1).
    unsafe {
        store_codes(rq.apply(sums(a0)), out[0], width);
        if valid > 1 {
            store_codes(rq.apply(sums(a1)), out[1], width);
        }
    }
}

/// The panel loop of the NEON-family kernels (NEON and dot product): panels of `plan.rows`
/// pixels, blocks of 16 output channels, `tile` on `R` pixel rows at a time (`R` divides
/// [`PANEL_STEP`]). Inlined into each kernel's `#[target_feature]` function.
///
/// # Safety
/// NEON, and every length checked by `check_packed`; `scratch` is `conv2d_bytes` long; `tile`
/// must be sound for `R` panel rows from `a` (stride `rs`), the block's `kq` weight lines at `w`,
/// and `out[r]` writable for `width` bytes for `r < valid`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn conv_panels<const R: usize>(
    shape: &Conv2dShape,
    params: &PackedConv2dParams<'_>,
    input: &[i8],
    out_w: usize,
    pixels: Range<usize>,
    output: &mut [i8],
    scratch: &mut [u8],
    tile: impl Fn(*const i8, usize, *const i8, usize, &BlockConsts, &Requant, [*mut i8; R], usize, usize),
) {
    if pixels.is_empty() || PackedLayout::of(shape).is_err() {
        return; // nothing to do (the layout is valid: checked)
    }
    // SAFETY: the shape is valid (checked).
    let Some(plan) = (unsafe { plan(shape, scratch) }) else {
        return; // unreachable: conv2d_bytes always leaves room for 4 rows
    };
    let (kq, rs, out_c) = (plan.kq, plan.rs, shape.out_c);
    let blocks = out_c.div_ceil(PACK_NR);
    if !plan.table.is_null() {
        for b in 0..blocks {
            // SAFETY: NEON; entry b < blocks of the table inside the scratch.
            unsafe { plan.table.add(b).write(block_consts(params, out_c, plan.k, kq, b)) };
        }
    }
    let obase = output.as_mut_ptr();
    let mut p0 = pixels.start;
    while p0 < pixels.end {
        let n = plan.rows.min(pixels.end - p0);
        // SAFETY: n ≤ plan.rows rows of rs bytes inside the scratch.
        unsafe { fill_panel(shape, out_w, params.input_zero_point, input, p0, n, rs, plan.panel) };
        for b in 0..blocks {
            let first = b * PACK_NR;
            let width = PACK_NR.min(out_c - first);
            let local;
            let c: &BlockConsts = if plan.table.is_null() {
                // SAFETY: NEON; b < blocks.
                local = unsafe { block_consts(params, out_c, plan.k, kq, b) };
                &local
            } else {
                // SAFETY: entry b was written above.
                unsafe { &*plan.table.add(b) }
            };
            let rq = Requant::load(c, params);
            // SAFETY: block b < blocks: its kq lines are inside the packed weights (checked).
            let w = unsafe { params.weights.as_ptr().add(b * kq * LINE) };
            let mut r = 0;
            while r < n {
                let valid = R.min(n - r);
                let row0 = p0 - pixels.start + r;
                let out = core::array::from_fn(|i| out_at(obase, row0 + i.min(valid - 1), out_c, first));
                // Rows r..r + R ≤ plan.rows (a multiple of R) of the panel; the output rows are
                // < pixels.len(): the tile's contract.
                tile(plan.panel.add(r * rs), rs, w, kq, c, &rq, out, valid, width);
                r += R;
            }
        }
        p0 += n;
    }
}

/// # Safety
/// NEON, and every length checked by `check_packed`; `scratch` is `conv2d_bytes` long.
#[target_feature(enable = "neon")]
unsafe fn conv_neon(
    shape: &Conv2dShape,
    params: &PackedConv2dParams<'_>,
    input: &[i8],
    out_w: usize,
    pixels: Range<usize>,
    output: &mut [i8],
    scratch: &mut [u8],
) {
    // SAFETY: the caller's contract; `tile_16x2` is sound for 2 panel rows, the block's lines and
    // `valid` outputs (its own contract, which the panel loop meets).
    unsafe {
        conv_panels::<2>(
            shape,
            params,
            input,
            out_w,
            pixels,
            output,
            scratch,
            |a, rs, w, kq, c, rq, out, valid, width| tile_16x2(a, rs, w, kq, c, rq, out, valid, width),
        )
    }
}

// SAFETY: the trait's contract; `self` proves NEON.
impl Conv2dLoops for Neon {
    #[inline(always)]
    unsafe fn conv2d(
        self,
        shape: &Conv2dShape,
        params: &PackedConv2dParams<'_>,
        input: &[i8],
        out_w: usize,
        pixels: Range<usize>,
        output: &mut [i8],
        scratch: &mut [u8],
    ) {
        unsafe { conv_neon(shape, params, input, out_w, pixels, output, scratch) }
    }

    #[inline(always)]
    unsafe fn conv2d_winograd(
        self,
        shape: &Conv2dShape,
        params: &WinogradConv2dParams<'_>,
        input: &[i8],
        out_w: usize,
        pixels: Range<usize>,
        output: &mut [i8],
        scratch: &mut [u8],
    ) {
        unsafe { winograd::conv_winograd_neon(winograd::F2x2, shape, params, input, out_w, pixels, output, scratch) }
    }

    #[inline(always)]
    unsafe fn conv2d_winograd_1d(
        self,
        shape: &Conv2dShape,
        params: &WinogradConv2dParams<'_>,
        input: &[i8],
        out_w: usize,
        pixels: Range<usize>,
        output: &mut [i8],
        scratch: &mut [u8],
    ) {
        // The driver calls this for the 1×5 and 5×1 shapes only (`check_winograd` proved the
        // variant); any other shape would still get the direct loops' bytes.
        match WinogradVariant::of(shape) {
            Some(v @ (WinogradVariant::Row | WinogradVariant::Col)) => unsafe {
                winograd::conv_winograd_neon(winograd1d::F4(v), shape, params, input, out_w, pixels, output, scratch)
            },
            _ => unsafe { direct_on_winograd(self, shape, params, input, out_w, pixels, output, scratch) },
        }
    }
}
