//! Arm64 NEON exact Winograd `F(2×2, 3×3)` and, with the transforms of `winograd1d.rs`, `F(4, 5)`:
//! the inner loops of
//! [`Conv2dLoops::conv2d_winograd`](crate::kernels::conv2d::Conv2dLoops::conv2d_winograd) and
//! [`conv2d_winograd_1d`](crate::kernels::conv2d::Conv2dLoops::conv2d_winograd_1d) for the
//! [`Neon`](crate::kernels::aarch64::Neon) token, bit-identical to the direct kernel (the proofs
//! are in [`reference::winograd`](crate::kernels::reference::winograd) and
//! [`reference::winograd1d`](crate::kernels::reference::winograd1d); these loops compute their
//! left-hand sides in wrapping i32, in another summation order, which the proofs allow). The
//! loops below are written for `F(2×2, 3×3)`; a [`Transforms`] supplies the tile geometry, the
//! input transform and the output transform, so `F(4, 5)` runs them with 1 × 8 input taps and 8
//! positions instead of 4 × 4 and 16.
//!
//! # Loop structure
//!
//! The AVX2 loops' (`x86/winograd.rs`), on the same transformed weights (the `8x4` layout) and
//! the same scratch ([`winograd_loops_bytes`](crate::kernels::scratch::winograd_loops_bytes)):
//! a part's output tiles (2×2 pixels; the rows of tiles that hold its pixels, flattened) go in
//! blocks of `MR` = 6 tiles;
//! 1. **input transform**: `V = Bᵀ x̃ B` of each tile, 8 channels per step in i16 lanes (`sxtl`
//!    of the codes, then adds and subtracts only; `|V| ≤ 512`), into a panel of 16 positions × 6
//!    tiles × `k_padded` i16;
//! 2. for each block of 8 output channels, **16 × 2 GEMMs** of the `3x8` tile below (3 tiles × 8
//!    channels) against the position's transformed weights, into 16 × 6 sums of 8 channels;
//! 3. **output transform** `Aᵀ M A` (i32 adds, wrapping as the proof allows), `>> 2`, plus the
//!    Winograd bias `b̂`, and the direct kernels' requantizing epilogue
//!    ([`Requant`], two output pixels of 8 channels per call: lanes `j` and `j + 8` hold the same
//!    channel), storing the pixels of the tile that lie inside the part.
//!
//! A tile with no padded tap loads its 16 taps directly (`load_interior`); a tile at the border
//! puts the zero point in its padded taps. The epilogue constants of up to `CACHED_BLOCKS` blocks
//! are computed once per call. Only the geometry (the shape, the part, the tile's position)
//! decides a branch: never a code.
//!
//! # The `3x8` GEMM tile (32 vector registers)
//!
//! Products are i16 × i16 (`|Û| ≤ 1143`, `|V| ≤ 512`, `|Û · V| < 2^20`) widened to i32 by
//! `smlal`/`smlal2`, which add modulo 2^32 (the ring of the proof). A 64-byte line of the layout
//! is 8 channels × 4 input channels, channel-major: register `u` of the line holds channels `2u`
//! (lanes 0-3) and `2u + 1` (lanes 4-7), 4 input channels each. A tile's 4 input channels of `V`
//! are broadcast as one 64-bit pair (`ld1r {.2d}`), so `smlal` (low half) and `smlal2` (high half)
//! multiply one channel each against the same 4 `V` values, lane by lane.
//!
//! - v0-v23: 24 accumulators, tile `t` in `v(8t)..v(8t + 8)`, register `2u + h` the 4 lane sums of
//!   channel `2u + h` (one per input channel mod 4);
//! - v24-v27: the weight line of the group (one post-indexed `ld1` of 64 bytes);
//! - v28-v30: the 3 tiles' broadcasts (post-indexed `ld1r`).
//!
//! Per group of 4 input channels: 1 `ld1`, 3 `ld1r`, 24 `smlal`/`smlal2`, `subs`/`b.ne`: 96
//! products in 30 instructions, which stand for 216 products of the direct definition (16 instead
//! of 36 per tile and input channel): 7.2 direct MACs per instruction, against the direct `16x2`
//! tile's 4.6. The first group uses `smull`/`smull2` (no zeroing); after the last, 6 `addp` per
//! tile reduce the lane sums to 8 channel sums, stored with one `stp`.

use core::arch::aarch64::*;
use core::arch::asm;
use core::mem::MaybeUninit;
use core::ops::Range;

use super::{copy_small, BlockConsts, Requant};
use crate::kernels::conv2d::{winograd_regions, WinogradTiles};
use crate::kernels::reference::winograd::{
    WinogradConv2dParams, WinogradLayout, WinogradVariant, WINOGRAD_KR, WINOGRAD_MAX_POINTS, WINOGRAD_NR,
    WINOGRAD_POINTS, WINOGRAD_SHIFT,
};
use crate::kernels::scratch::WINOGRAD_BLOCK_TILES;
use crate::kernels::Conv2dShape;

/// Tiles per block (the panel's rows per position).
pub(super) const MR: usize = WINOGRAD_BLOCK_TILES;
/// Tiles of one GEMM tile (its rows); two of them cover a block.
const TR: usize = 3;
/// Channels per input-transform step (i16 lanes of a q register).
pub(super) const LANES: usize = 8;
/// Blocks of 8 output channels whose epilogue constants stay on the stack for a whole call (128
/// channels, 3.3 KiB); a wider convolution computes them per block of tiles.
const CACHED_BLOCKS: usize = 16;
/// i16 entries of one line of the transformed weights (8 channels × 4 input channels).
const LINE: usize = WINOGRAD_NR * WINOGRAD_KR;

/// The 24 multiplies of one group: tile `t`'s broadcast `v(28 + t)` times the 4 weight
/// registers, low halves by `$lo` into the even accumulators, high halves by `$hi` into the odd.
macro_rules! group_macs {
    ($lo:literal, $hi:literal) => {
        concat!(
            group_macs!(@tile $lo, $hi, "v28", "v0", "v1", "v2", "v3", "v4", "v5", "v6", "v7"),
            group_macs!(@tile $lo, $hi, "v29", "v8", "v9", "v10", "v11", "v12", "v13", "v14", "v15"),
            group_macs!(@tile $lo, $hi, "v30", "v16", "v17", "v18", "v19", "v20", "v21", "v22", "v23"),
        )
    };
    (@tile $lo:literal, $hi:literal, $x:literal,
     $a0:literal, $a1:literal, $a2:literal, $a3:literal,
     $a4:literal, $a5:literal, $a6:literal, $a7:literal) => {
        concat!(
            $lo, " ", $a0, ".4s, v24.4h, ", $x, ".4h\n", $hi, " ", $a1, ".4s, v24.8h, ", $x, ".8h\n",
            $lo, " ", $a2, ".4s, v25.4h, ", $x, ".4h\n", $hi, " ", $a3, ".4s, v25.8h, ", $x, ".8h\n",
            $lo, " ", $a4, ".4s, v26.4h, ", $x, ".4h\n", $hi, " ", $a5, ".4s, v26.8h, ", $x, ".8h\n",
            $lo, " ", $a6, ".4s, v27.4h, ", $x, ".4h\n", $hi, " ", $a7, ".4s, v27.8h, ", $x, ".8h\n",
        )
    };
}

/// The loads of one group: the weight line and the 3 tiles' broadcasts.
macro_rules! group_loads {
    () => {
        concat!(
            "ld1 {{v24.8h, v25.8h, v26.8h, v27.8h}}, [{w}], #64\n",
            "ld1r {{v28.2d}}, [{a0}], #8\n",
            "ld1r {{v29.2d}}, [{a1}], #8\n",
            "ld1r {{v30.2d}}, [{a2}], #8\n",
        )
    };
}

/// The reduction of tile `t`'s 8 lane-sum registers to its 8 channel sums, stored at `off`.
#[rustfmt::skip]
macro_rules! tile_sums {
    ($a0:literal, $a1:literal, $a2:literal, $a3:literal, $a4:literal, $a5:literal, $a6:literal,
     $a7:literal, $q0:literal, $q4:literal, $off:literal) => {
        concat!(
            "addp ", $a0, ".4s, ", $a0, ".4s, ", $a1, ".4s\n",
            "addp ", $a2, ".4s, ", $a2, ".4s, ", $a3, ".4s\n",
            "addp ", $a4, ".4s, ", $a4, ".4s, ", $a5, ".4s\n",
            "addp ", $a6, ".4s, ", $a6, ".4s, ", $a7, ".4s\n",
            "addp ", $a0, ".4s, ", $a0, ".4s, ", $a2, ".4s\n",
            "addp ", $a4, ".4s, ", $a4, ".4s, ", $a6, ".4s\n",
            "stp ", $q0, ", ", $q4, ", [{dst}, #", $off, "]\n",
        )
    };
}

/// The `3x8` tile (register use in the module docs): panel rows `a`, `a + kp`, `a + 2 kp` (i16)
/// times the `kq ≥ 1` lines at `w`; writes the 3 tiles' 8 channel sums (wrapping i32, channel
/// order) at `out`, `out + 8`, `out + 16`.
///
/// # Safety
/// NEON; `a` valid for `2 · kp + 4 · kq` i16 reads, `w` for `kq` lines, `out` for 24 i32 writes
/// (16-byte pairs at offsets 0, 32, 64; no alignment needed), `kq ≥ 1`.
#[target_feature(enable = "neon")]
unsafe fn gemm_3x8(a: *const i16, kp: usize, w: *const i16, kq: usize, out: *mut i32) {
    let (a1, a2) = (a.wrapping_add(kp), a.wrapping_add(2 * kp));
    // SAFETY: the loop reads 4 · kq i16 of each row and kq lines of `w` (the contract), writes
    // 96 bytes at `out`; n = kq ≥ 1 iterations (the first outside the loop).
    unsafe {
        asm!(
            group_loads!(),
            group_macs!("smull", "smull2"),
            "subs {n}, {n}, #1",
            "b.eq 3f",
            "2:",
            group_loads!(),
            group_macs!("smlal", "smlal2"),
            "subs {n}, {n}, #1",
            "b.ne 2b",
            "3:",
            tile_sums!("v0", "v1", "v2", "v3", "v4", "v5", "v6", "v7", "q0", "q4", "0"),
            tile_sums!("v8", "v9", "v10", "v11", "v12", "v13", "v14", "v15", "q8", "q12", "32"),
            tile_sums!("v16", "v17", "v18", "v19", "v20", "v21", "v22", "v23", "q16", "q20", "64"),
            a0 = inout(reg) a => _, a1 = inout(reg) a1 => _, a2 = inout(reg) a2 => _,
            w = inout(reg) w => _, n = inout(reg) kq => _, dst = in(reg) out,
            out("v0") _, out("v1") _, out("v2") _, out("v3") _, out("v4") _, out("v5") _,
            out("v6") _, out("v7") _, out("v8") _, out("v9") _, out("v10") _, out("v11") _,
            out("v12") _, out("v13") _, out("v14") _, out("v15") _, out("v16") _, out("v17") _,
            out("v18") _, out("v19") _, out("v20") _, out("v21") _, out("v22") _, out("v23") _,
            out("v24") _, out("v25") _, out("v26") _, out("v27") _, out("v28") _, out("v29") _,
            out("v30") _,
            options(nostack)
        )
    };
}

/// One algorithm's transforms in i16 / i32 lanes, for the shared loops of this module:
/// [`F2x2`] here, [`F4`](super::winograd1d::F4) (1×5 and 5×1) in `winograd1d.rs`. The loops see
/// an input tile as `ROWS × COLS` taps, row-major (`d[a · COLS + b]`), tap `(a, b)` at
/// `a · step_a + b · step_b` bytes from the first one ([`steps`](Self::steps)).
pub(super) trait Transforms: Copy {
    /// Tap rows of an input tile as the loops read it.
    const ROWS: usize;
    /// Tap columns of an input tile as the loops read it.
    const COLS: usize;
    /// Positions of the transform domain (the panel's and the weights').
    const POINTS: usize;

    /// The variant (its tile geometry places the tiles and their padding).
    fn variant(self) -> WinogradVariant;

    /// `(step_a, step_b)`: bytes between tap rows and tap columns of an interior tile.
    fn steps(self, shape: &Conv2dShape) -> (usize, usize);

    /// The transformed input of one tile's taps (`d[..ROWS · COLS]`, 8 channels in i16 lanes),
    /// positions `0..POINTS` (exact in i16: the proofs' bounds on `|V|`).
    ///
    /// # Safety
    /// NEON.
    unsafe fn input(self, d: &[int16x8_t; TAPS]) -> [int16x8_t; WINOGRAD_MAX_POINTS];

    /// One tile's 4 direct accumulators (`S` plus the bias `offs`; row-major in the tile, each as
    /// 2 registers of 4 channels) from its `POINTS` sums (8 channels each, at
    /// `m + p · MR · 8` for position p), in wrapping i32 as the proofs allow.
    ///
    /// # Safety
    /// NEON; `m` valid for the reads above.
    unsafe fn output(self, m: *const i32, offs: [int32x4_t; 2]) -> [[int32x4_t; 2]; 4];
}

/// Most taps of an input tile (4×4 for `F(2×2, 3×3)`).
pub(super) const TAPS: usize = 16;

/// `F(2×2, 3×3)` (the transforms of [`reference::winograd`](crate::kernels::reference::winograd)).
#[derive(Clone, Copy)]
pub(super) struct F2x2;

/// `Bᵀ` applied to 4 rows (or columns) of i16 lanes: `[d0 − d2, d1 + d2, d2 − d1, d1 − d3]`.
#[target_feature(enable = "neon")]
#[inline]
fn bt(d: [int16x8_t; 4]) -> [int16x8_t; 4] {
    [
        vsubq_s16(d[0], d[2]),
        vaddq_s16(d[1], d[2]),
        vsubq_s16(d[2], d[1]),
        vsubq_s16(d[1], d[3]),
    ]
}

impl Transforms for F2x2 {
    const ROWS: usize = 4;
    const COLS: usize = 4;
    const POINTS: usize = WINOGRAD_POINTS;

    fn variant(self) -> WinogradVariant {
        WinogradVariant::F2x2K3x3
    }

    fn steps(self, shape: &Conv2dShape) -> (usize, usize) {
        (shape.in_w * shape.in_c, shape.in_c)
    }

    /// `V = Bᵀ x̃ B`: adds and subtracts only (`|V| ≤ 512`), positions in row-major order.
    #[target_feature(enable = "neon")]
    #[inline]
    unsafe fn input(self, d: &[int16x8_t; TAPS]) -> [int16x8_t; WINOGRAD_MAX_POINTS] {
        // Columns first (Bᵀ d, per column b), then rows ((Bᵀ d) B).
        let mut rows = [[vdupq_n_s16(0); 4]; 4];
        for b in 0..4 {
            let col = bt([d[b], d[4 + b], d[8 + b], d[12 + b]]);
            for i in 0..4 {
                rows[i][b] = col[i];
            }
        }
        let mut v = [vdupq_n_s16(0); WINOGRAD_MAX_POINTS];
        for (i, row) in rows.into_iter().enumerate() {
            v[4 * i..4 * i + 4].copy_from_slice(&bt(row));
        }
        v
    }

    /// `Aᵀ M A`, shifted right by 2, plus `offs`: `[y00, y01, y10, y11]`.
    #[target_feature(enable = "neon")]
    #[inline]
    unsafe fn output(self, m: *const i32, offs: [int32x4_t; 2]) -> [[int32x4_t; 2]; 4] {
        // SAFETY: positions 0..16 at stride MR · 8 i32, 8 i32 each.
        let at = |p: usize, h: usize| unsafe { vld1q_s32(m.add(p * MR * WINOGRAD_NR + 4 * h)) };
        let mut y = [[vdupq_n_s32(0); 2]; 4];
        for h in 0..2 {
            let (mut q0, mut q1) = ([vdupq_n_s32(0); 4], [vdupq_n_s32(0); 4]);
            for j in 0..4 {
                let (m0, m1, m2, m3) = (at(j, h), at(4 + j, h), at(8 + j, h), at(12 + j, h));
                q0[j] = vaddq_s32(vaddq_s32(m0, m1), m2);
                q1[j] = vsubq_s32(vsubq_s32(m1, m2), m3);
            }
            for (k, q) in [q0, q1].into_iter().enumerate() {
                let e = vaddq_s32(vaddq_s32(q[0], q[1]), q[2]);
                let o = vsubq_s32(vsubq_s32(q[1], q[2]), q[3]);
                y[2 * k][h] = vaddq_s32(vshrq_n_s32::<{ WINOGRAD_SHIFT as i32 }>(e), offs[h]);
                y[2 * k + 1][h] = vaddq_s32(vshrq_n_s32::<{ WINOGRAD_SHIFT as i32 }>(o), offs[h]);
            }
        }
        y
    }
}

/// Where the taps of the border tile of `variant` at `(ty, tx)` are (its
/// [`input_tile`](WinogradVariant::input_tile) `(rows, cols)`, row-major): the input index of
/// each tap's channel 0, `None` where the tap is padding. Computed once per tile, so the channel
/// steps only load.
fn border_taps(shape: &Conv2dShape, variant: WinogradVariant, (ty, tx): (usize, usize)) -> [Option<usize>; TAPS] {
    let (in_h, in_w, in_c, padding) = (shape.in_h, shape.in_w, shape.in_c, shape.padding);
    let ((th, tw), (rows, cols)) = (variant.tile(), variant.input_tile());
    core::array::from_fn(|k| {
        let (py, px) = (th * ty + k / cols, tw * tx + k % cols);
        let inside = k < rows * cols
            && py >= padding.top
            && py - padding.top < in_h
            && px >= padding.left
            && px - padding.left < in_w;
        inside.then(|| ((py - padding.top) * in_w + px - padding.left) * in_c)
    })
}

/// Channels `c0..c0 + n` (`n ≤ 8`, the rest of the lanes 0) of a border tile's taps (`taps`, of
/// [`border_taps`]) in i16 lanes: the raw codes, and `pad` (the zero point in lanes below `n`,
/// 0 above) where the tap is padding.
///
/// # Safety
/// NEON; `taps` are of the checked input `input`, `c0 + n ≤ in_c`.
#[target_feature(enable = "neon")]
#[inline]
unsafe fn load_border<T: Transforms>(
    taps: &[Option<usize>; TAPS],
    pad: int16x8_t,
    input: &[i8],
    c0: usize,
    n: usize,
) -> [int16x8_t; TAPS] {
    let mut d = [pad; TAPS];
    for (v, &at) in d.iter_mut().zip(taps).take(T::ROWS * T::COLS) {
        let Some(at) = at else {
            continue;
        };
        // SAFETY: a pixel of the input: `at + c0 + n ≤ at + in_c ≤ input.len()`.
        let src = unsafe { input.as_ptr().add(at + c0) };
        *v = if n == LANES {
            // SAFETY: 8 bytes at `src`.
            vmovl_s8(unsafe { vld1_s8(src) })
        } else {
            let mut buf = [0i8; LANES];
            // SAFETY: n < 8 bytes from `src` into `buf`, then 8 bytes of `buf`.
            unsafe {
                copy_small(src, buf.as_mut_ptr(), n);
                vmovl_s8(vld1_s8(buf.as_ptr()))
            }
        };
    }
    d
}

/// 8 channels of the `T::ROWS × T::COLS` taps of an interior tile in i16 lanes: tap `(a, b)` at
/// `src + a · step_a + b · step_b`.
///
/// # Safety
/// NEON; the taps' 8 bytes are inside one allocation.
#[target_feature(enable = "neon")]
#[inline]
unsafe fn load_interior<T: Transforms>(src: *const i8, (step_a, step_b): (usize, usize)) -> [int16x8_t; TAPS] {
    let mut d = [vdupq_n_s16(0); TAPS];
    for (k, v) in d.iter_mut().enumerate().take(T::ROWS * T::COLS) {
        // SAFETY: the contract.
        *v = unsafe { vmovl_s8(vld1_s8(src.add(k / T::COLS * step_a + k % T::COLS * step_b))) };
    }
    d
}

/// Writes the transformed input of the tile at `tile` into row `r` of the `T::POINTS` position
/// panels (`panel[(p · MR + r) · kp ..][..kp]`), 8 input channels per step.
///
/// # Safety
/// NEON; `panel` valid for `T::POINTS · MR · kp` i16, `r < MR`, `kp` = `in_c` rounded up to 4;
/// `input` the checked input of `shape`, which has `t`'s variant.
#[target_feature(enable = "neon")]
#[allow(clippy::too_many_arguments)]
unsafe fn transform_tile<T: Transforms>(
    t: T,
    shape: &Conv2dShape,
    z: i16,
    input: &[i8],
    tile: (usize, usize),
    panel: *mut i16,
    r: usize,
    kp: usize,
) {
    let &Conv2dShape {
        in_h,
        in_w,
        in_c,
        padding,
        ..
    } = shape;
    let variant = t.variant();
    let ((th, tw), (rows, cols)) = (variant.tile(), variant.input_tile());
    let (y, x) = (th * tile.0, tw * tile.1);
    // A tile with no padded tap (most of them): the index of its first tap, read directly.
    let interior =
        (y >= padding.top && y + rows <= padding.top + in_h && x >= padding.left && x + cols <= padding.left + in_w)
            .then(|| ((y - padding.top) * in_w + x - padding.left) * in_c);
    let steps = t.steps(shape);
    // The taps for `load_border`: a border tile's, or an interior tile's last channels (fewer
    // than 8).
    let taps = if interior.is_none() || in_c % LANES != 0 {
        border_taps(shape, variant, tile)
    } else {
        [None; TAPS]
    };
    let mut c0 = 0;
    while c0 < kp {
        // c0 < kp ≤ in_c + 3 and c0 is a multiple of 8 (kp of 4): c0 < in_c.
        let n = (in_c - c0).min(LANES);
        let pad = if n == LANES {
            vdupq_n_s16(z)
        } else {
            let mut lanes = [0i16; LANES];
            lanes[..n].fill(z);
            // SAFETY: 8 i16 of `lanes`.
            unsafe { vld1q_s16(lanes.as_ptr()) }
        };
        let d = match interior {
            // SAFETY: the tile's taps are inside the input, 8 channels from c0 at each.
            Some(at) if n == LANES => unsafe { load_interior::<T>(input.as_ptr().add(at + c0), steps) },
            // SAFETY: the taps of the checked input; c0 + n ≤ in_c.
            _ => unsafe { load_border::<T>(&taps, pad, input, c0, n) },
        };
        // SAFETY: NEON.
        let v = unsafe { t.input(&d) };
        let full = kp - c0 >= LANES; // else 4 channels are left (kp and c0 multiples of 4)
                                     // Position p at `dst + p · MR · kp`: one pointer bumped by the positions' stride.
        let stride = MR * kp;
        let mut dst = panel.wrapping_add(r * kp + c0);
        for &v in v.iter().take(T::POINTS) {
            // SAFETY: position p, row r: `(p · MR + r) · kp + c0 + (8 or 4) ≤ POINTS · MR · kp`.
            unsafe {
                if full {
                    vst1q_s16(dst, v);
                } else {
                    vst1_s16(dst, vget_low_s16(v));
                }
            }
            dst = dst.wrapping_add(stride);
        }
        c0 += LANES;
    }
}

/// Stores the first `width` (1..=8) codes of `v` at `dst`.
///
/// # Safety
/// NEON; `dst` valid for `width` bytes.
#[target_feature(enable = "neon")]
#[inline]
unsafe fn store8(v: int8x8_t, dst: *mut i8, width: usize) {
    if width >= LANES {
        // SAFETY: 8 bytes.
        unsafe { vst1_s8(dst, v) };
        return;
    }
    let mut tmp = [0i8; LANES];
    // SAFETY: tmp is 8 bytes; width < 8 bytes at dst, read from tmp.
    unsafe {
        vst1_s8(tmp.as_mut_ptr(), v);
        copy_small(tmp.as_ptr(), dst, width);
    }
}

/// # Safety
/// NEON, and every length checked by `check_winograd` with the scratch of
/// `conv2d_winograd_bytes` (the shape has `t`'s variant).
#[target_feature(enable = "neon")]
#[inline]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn conv_winograd_neon<T: Transforms>(
    t: T,
    shape: &Conv2dShape,
    params: &WinogradConv2dParams<'_>,
    input: &[i8],
    out_w: usize,
    pixels: Range<usize>,
    output: &mut [i8],
    scratch: &mut [u8],
) {
    if pixels.is_empty() {
        return;
    }
    let layout = WinogradLayout::of(shape);
    let (kp, kq, blocks, out_c) = (layout.k_padded(), layout.k_groups(), layout.blocks(), shape.out_c);
    // SAFETY: the scratch of `conv2d_winograd_bytes` ≥ `winograd_loops_bytes`, kp and the
    // variant's points checked by the driver.
    let (panel, sums) = unsafe { winograd_regions(scratch, kp, T::POINTS) };
    let z = params.direct.input_zero_point as i16;
    let tiles = WinogradTiles::of(shape, out_w, &pixels);
    let obase = output.as_mut_ptr();
    // The epilogue constants of block g: lanes j and j + 8 requantize channel 8g + j (two pixels
    // per epilogue call), with the Winograd bias. Kept for the whole call where they fit.
    let consts = |g: usize| {
        BlockConsts::of_lanes(&params.direct, |j| {
            let ch = g * WINOGRAD_NR + j % WINOGRAD_NR;
            (ch < out_c).then(|| (ch, params.bias[ch]))
        })
    };
    let mut cache = [const { MaybeUninit::<BlockConsts>::uninit() }; CACHED_BLOCKS];
    let cached = blocks <= CACHED_BLOCKS;
    if cached {
        for (g, e) in cache.iter_mut().take(blocks).enumerate() {
            e.write(consts(g));
        }
    }
    let mut t0 = 0;
    while t0 < tiles.count {
        let n = MR.min(tiles.count - t0);
        // GEMM tiles of TR rows that hold the block's n tiles; the panel rows n.. of the last
        // one keep stale i16 of the scratch, whose sums are never read.
        let halves = n.div_ceil(TR);
        let tile_of = |r: usize| tiles.tile(t0 + r);
        for r in 0..n {
            // SAFETY: r < MR rows of the panel; the checked input.
            unsafe { transform_tile(t, shape, z, input, tile_of(r), panel, r, kp) };
        }
        // `g` indexes the weights, the output channels and the cache alike.
        #[allow(clippy::needless_range_loop)]
        for g in 0..blocks {
            let first = g * WINOGRAD_NR;
            let width = WINOGRAD_NR.min(out_c - first);
            for p in 0..T::POINTS {
                // SAFETY: position p, block g: kq lines of 32 i16 inside the checked weights.
                let w = unsafe { params.weights.as_ptr().add((p * blocks + g) * kq * LINE) };
                for h in 0..halves {
                    // SAFETY: panel rows p · MR + TR h .. + TR (TR h + TR ≤ MR), the block's
                    // lines, and sums[(p · MR + TR h) · 8 ..][..24] inside the scratch; kq ≥ 1.
                    unsafe {
                        gemm_3x8(
                            panel.add((p * MR + TR * h) * kp),
                            kp,
                            w,
                            kq,
                            sums.add((p * MR + TR * h) * WINOGRAD_NR),
                        )
                    };
                }
            }
            let local;
            let c = if cached {
                // SAFETY: entries 0..blocks were written above.
                unsafe { cache[g].assume_init_ref() }
            } else {
                local = consts(g);
                &local
            };
            let rq = Requant::load(c, &params.direct);
            // SAFETY: 8 i32 of `c.offs`.
            let offs = unsafe { [vld1q_s32(c.offs.as_ptr()), vld1q_s32(c.offs.as_ptr().add(4))] };
            for r in 0..n {
                let tile = tile_of(r);
                // SAFETY: the `T::POINTS` sums of tile r.
                let y = unsafe { t.output(sums.add(r * WINOGRAD_NR), offs) };
                for (half, pair) in y.chunks_exact(2).enumerate() {
                    let codes = rq.apply([pair[0][0], pair[0][1], pair[1][0], pair[1][1]]);
                    for (k, v) in [vget_low_s8(codes), vget_high_s8(codes)].into_iter().enumerate() {
                        if let Some(row) = tiles.row(tile, 2 * half + k) {
                            // SAFETY: a row of the part: `width` codes inside `output`.
                            unsafe { store8(v, obase.add(row * out_c + first), width) };
                        }
                    }
                }
            }
        }
        t0 += n;
    }
}
