//! Arm64 dot-product (`sdot`) int8 convolution: the implicit GEMM of the NEON kernel
//! ([`super`]) with the micro-kernel `16x4` (16 output channels × 4 output pixels,
//! the reduction in groups of 4 taps), bit-identical to
//! [`conv2d_s8_packed_rows`](crate::kernels::reference::conv2d_s8_packed_rows).
//!
//! # Why it is exact
//!
//! It shares the panel, the per-channel constants and the epilogue of the NEON kernel (see
//! there): the panel holds the raw codes `x_q`, `z_in` at padded taps and 0 past `K`; the
//! accumulators start at `off[c] = bias[c] − z_in · Σ_{k<K} w[c][k]`, so the wrapping i32 result
//! is `bias[c] + Σ_{valid taps} w · (x_q − z_in)` modulo 2^32, the reference's sum (exactly, and
//! in range once the weights passed `check_packed_weights`). `sdot` multiplies i8 by i8 exactly
//! and adds the four products of a lane to the 32-bit accumulator modulo 2^32 (Arm pseudocode of
//! `SDOT`), so the order of the sum does not matter. It needs no bound on the weights at all.
//!
//! # Register use of the micro-kernel (32 vector registers)
//!
//! 16 accumulators (4 pixels × 4 registers of 4 channels), 4 panel registers (16 bytes of each
//! pixel's row: 4 groups of 4 taps, one group per 32-bit lane) and 2 × 4 weight registers (one
//! 64-byte line: 16 channels × 4 taps, double-buffered). The main loop is one `asm!` block:
//! per 4 groups (16 taps), 4 post-indexed `ldr q` of the panel, 4 post-indexed `ld1` of 64 bytes
//! of weights, 64 by-element `sdot v.4s, w.16b, x.4b[lane]` (no broadcasts) and `subs`/`b.ne`:
//! 1024 MACs in 74 instructions, 13.8 MACs per instruction. The 1-3 groups left over go through
//! the same `sdot`s, one `asm!` each.

use core::arch::aarch64::*;
use core::arch::asm;
use core::ops::Range;

use super::{conv_panels, store_codes, BlockConsts, Requant, LINE, PANEL_STEP};
use crate::kernels::aarch64::Dotprod;
use crate::kernels::conv2d::Conv2dLoops;
use crate::kernels::reference::PackedConv2dParams;
use crate::kernels::Conv2dShape;

/// Pixels of one micro-kernel tile.
const MR: usize = PANEL_STEP;

/// `acc += w · x.4b[lane]` (by-element `sdot`).
macro_rules! sdot_lane {
    ($acc:expr, $w:expr, $x:expr, $lane:literal) => {
        // SAFETY: register-only arithmetic; the enclosing function enables `dotprod`.
        unsafe {
            asm!(
                concat!("sdot {acc:v}.4s, {w:v}.16b, {x:v}.4b[", $lane, "]"),
                acc = inout(vreg) $acc,
                w = in(vreg) $w,
                x = in(vreg) $x,
                options(pure, nomem, nostack)
            )
        }
    };
}

/// One group of 4 taps (lane `$lane` of the panel registers `$x`) times the line at `$w`.
macro_rules! group {
    ($acc:ident, $x:ident, $w:expr, $lane:literal) => {{
        // SAFETY: the caller's line is inside the block.
        let l = unsafe { vld1q_s8_x4($w) };
        let l = [l.0, l.1, l.2, l.3];
        for p in 0..MR {
            for j in 0..4 {
                sdot_lane!($acc[p][j], l[j], $x[p], $lane);
            }
        }
    }};
}

/// The 16x4 tile: panel rows `a + r · rs` (r < 4) times the block's lines `w` over `kq` groups,
/// the accumulators starting at the block's offsets; requantizes and stores the first `valid`
/// pixels' `width` codes at `out[r]`.
///
/// # Safety
/// NEON and dotprod; `a` valid for `3 · rs + rs` bytes with `rs` a multiple of 16 and
/// `≥ 4 · kq`; `w` valid for `kq` lines; `out[r]` for `width` bytes for `r < valid`.
#[target_feature(enable = "neon,dotprod")]
#[allow(clippy::too_many_arguments)]
unsafe fn tile_16x4(
    a: *const i8,
    rs: usize,
    w: *const i8,
    kq: usize,
    c: &BlockConsts,
    rq: &Requant,
    out: [*mut i8; MR],
    valid: usize,
    width: usize,
) {
    let rows = [a, a.wrapping_add(rs), a.wrapping_add(2 * rs), a.wrapping_add(3 * rs)];
    let q = kq / 4 * 4;
    let mut acc = if q > 0 {
        // The main loop, 4 groups (16 taps) per iteration: accumulators v0-v15 (pixel p,
        // channels 4j..4j + 4 in v(4p + j)), starting at the offsets; panel v16-v19 (pixel p in
        // v(16 + p)); weight lines alternating in v20-v23 / v24-v27.
        let [mut a0, mut a1, mut a2, mut a3] = rows;
        let (mut wp, mut n) = (w, kq / 4);
        let (c0, c1, c2, c3, c4, c5, c6, c7, c8, c9, c10, c11, c12, c13, c14, c15);
        // SAFETY: NEON and dotprod (this function's features); the block reads the 64 bytes of
        // offsets, 16 · (kq / 4) ≤ 4 · kq ≤ rs bytes of each row and kq / 4 · 4 ≤ kq lines of
        // `w`, and writes no memory; n ≥ 1.
        unsafe {
            asm!(
                "ld1 {{v0.4s, v1.4s, v2.4s, v3.4s}}, [{c}]",
                "mov v4.16b, v0.16b", "mov v5.16b, v1.16b", "mov v6.16b, v2.16b", "mov v7.16b, v3.16b",
                "mov v8.16b, v0.16b", "mov v9.16b, v1.16b", "mov v10.16b, v2.16b", "mov v11.16b, v3.16b",
                "mov v12.16b, v0.16b", "mov v13.16b, v1.16b", "mov v14.16b, v2.16b", "mov v15.16b, v3.16b",
                "2:",
                "ldr q16, [{a0}], #16", "ldr q17, [{a1}], #16", "ldr q18, [{a2}], #16", "ldr q19, [{a3}], #16",
                "ld1 {{v20.16b, v21.16b, v22.16b, v23.16b}}, [{w}], #64",
                "sdot v0.4s, v20.16b, v16.4b[0]", "sdot v1.4s, v21.16b, v16.4b[0]", "sdot v2.4s, v22.16b, v16.4b[0]", "sdot v3.4s, v23.16b, v16.4b[0]",
                "sdot v4.4s, v20.16b, v17.4b[0]", "sdot v5.4s, v21.16b, v17.4b[0]", "sdot v6.4s, v22.16b, v17.4b[0]", "sdot v7.4s, v23.16b, v17.4b[0]",
                "sdot v8.4s, v20.16b, v18.4b[0]", "sdot v9.4s, v21.16b, v18.4b[0]", "sdot v10.4s, v22.16b, v18.4b[0]", "sdot v11.4s, v23.16b, v18.4b[0]",
                "sdot v12.4s, v20.16b, v19.4b[0]", "sdot v13.4s, v21.16b, v19.4b[0]", "sdot v14.4s, v22.16b, v19.4b[0]", "sdot v15.4s, v23.16b, v19.4b[0]",
                "ld1 {{v24.16b, v25.16b, v26.16b, v27.16b}}, [{w}], #64",
                "sdot v0.4s, v24.16b, v16.4b[1]", "sdot v1.4s, v25.16b, v16.4b[1]", "sdot v2.4s, v26.16b, v16.4b[1]", "sdot v3.4s, v27.16b, v16.4b[1]",
                "sdot v4.4s, v24.16b, v17.4b[1]", "sdot v5.4s, v25.16b, v17.4b[1]", "sdot v6.4s, v26.16b, v17.4b[1]", "sdot v7.4s, v27.16b, v17.4b[1]",
                "sdot v8.4s, v24.16b, v18.4b[1]", "sdot v9.4s, v25.16b, v18.4b[1]", "sdot v10.4s, v26.16b, v18.4b[1]", "sdot v11.4s, v27.16b, v18.4b[1]",
                "sdot v12.4s, v24.16b, v19.4b[1]", "sdot v13.4s, v25.16b, v19.4b[1]", "sdot v14.4s, v26.16b, v19.4b[1]", "sdot v15.4s, v27.16b, v19.4b[1]",
                "ld1 {{v20.16b, v21.16b, v22.16b, v23.16b}}, [{w}], #64",
                "sdot v0.4s, v20.16b, v16.4b[2]", "sdot v1.4s, v21.16b, v16.4b[2]", "sdot v2.4s, v22.16b, v16.4b[2]", "sdot v3.4s, v23.16b, v16.4b[2]",
                "sdot v4.4s, v20.16b, v17.4b[2]", "sdot v5.4s, v21.16b, v17.4b[2]", "sdot v6.4s, v22.16b, v17.4b[2]", "sdot v7.4s, v23.16b, v17.4b[2]",
                "sdot v8.4s, v20.16b, v18.4b[2]", "sdot v9.4s, v21.16b, v18.4b[2]", "sdot v10.4s, v22.16b, v18.4b[2]", "sdot v11.4s, v23.16b, v18.4b[2]",
                "sdot v12.4s, v20.16b, v19.4b[2]", "sdot v13.4s, v21.16b, v19.4b[2]", "sdot v14.4s, v22.16b, v19.4b[2]", "sdot v15.4s, v23.16b, v19.4b[2]",
                "ld1 {{v24.16b, v25.16b, v26.16b, v27.16b}}, [{w}], #64",
                "sdot v0.4s, v24.16b, v16.4b[3]", "sdot v1.4s, v25.16b, v16.4b[3]", "sdot v2.4s, v26.16b, v16.4b[3]", "sdot v3.4s, v27.16b, v16.4b[3]",
                "sdot v4.4s, v24.16b, v17.4b[3]", "sdot v5.4s, v25.16b, v17.4b[3]", "sdot v6.4s, v26.16b, v17.4b[3]", "sdot v7.4s, v27.16b, v17.4b[3]",
                "sdot v8.4s, v24.16b, v18.4b[3]", "sdot v9.4s, v25.16b, v18.4b[3]", "sdot v10.4s, v26.16b, v18.4b[3]", "sdot v11.4s, v27.16b, v18.4b[3]",
                "sdot v12.4s, v24.16b, v19.4b[3]", "sdot v13.4s, v25.16b, v19.4b[3]", "sdot v14.4s, v26.16b, v19.4b[3]", "sdot v15.4s, v27.16b, v19.4b[3]",
                "subs {n}, {n}, #1",
                "b.ne 2b",
                a0 = inout(reg) a0, a1 = inout(reg) a1, a2 = inout(reg) a2, a3 = inout(reg) a3,
                w = inout(reg) wp, n = inout(reg) n, c = in(reg) c.offs.as_ptr(),
                out("v0") c0, out("v1") c1, out("v2") c2, out("v3") c3,
                out("v4") c4, out("v5") c5, out("v6") c6, out("v7") c7,
                out("v8") c8, out("v9") c9, out("v10") c10, out("v11") c11,
                out("v12") c12, out("v13") c13, out("v14") c14, out("v15") c15,
                out("v16") _, out("v17") _, out("v18") _, out("v19") _, out("v20") _, out("v21") _,
                out("v22") _, out("v23") _, out("v24") _, out("v25") _, out("v26") _, out("v27") _,
                options(nostack, readonly)
            )
        };
        let _ = (a0, a1, a2, a3, wp, n);
        [
            [c0, c1, c2, c3],
            [c4, c5, c6, c7],
            [c8, c9, c10, c11],
            [c12, c13, c14, c15],
        ]
    } else {
        // SAFETY: 16 i32 offsets.
        let offs = unsafe {
            [
                vld1q_s32(c.offs.as_ptr()),
                vld1q_s32(c.offs.as_ptr().add(4)),
                vld1q_s32(c.offs.as_ptr().add(8)),
                vld1q_s32(c.offs.as_ptr().add(12)),
            ]
        };
        [offs; MR]
    };
    let rem = kq - q;
    if rem > 0 {
        // SAFETY: 4q + 16 ≤ rs (q is a multiple of 4 below kq and rs = 4 · kq rounded up to 16):
        // the loads stay in each row; lanes ≥ rem are not used.
        let x = rows.map(|r| unsafe { vld1q_s8(r.add(4 * q)) });
        let wq = w.wrapping_add(q * LINE);
        group!(acc, x, wq, "0");
        if rem > 1 {
            group!(acc, x, wq.wrapping_add(LINE), "1");
        }
        if rem > 2 {
            group!(acc, x, wq.wrapping_add(2 * LINE), "2");
        }
    }
    // Destructured (not indexed by a run-time row) so that the accumulators stay in registers.
    let [a0, a1, a2, a3] = acc;
    // SAFETY (stores): out[p] valid for width bytes for p < valid (valid ≥ 1).
    unsafe {
        store_codes(rq.apply(a0), out[0], width);
        if valid > 1 {
            store_codes(rq.apply(a1), out[1], width);
        }
        if valid > 2 {
            store_codes(rq.apply(a2), out[2], width);
        }
        if valid > 3 {
            store_codes(rq.apply(a3), out[3], width);
        }
    }
}

/// # Safety
/// NEON and dotprod, and every length checked by `check_packed`; `scratch` is
/// `conv2d_bytes` long.
#[target_feature(enable = "neon,dotprod")]
unsafe fn conv_dotprod(
    shape: &Conv2dShape,
    params: &PackedConv2dParams<'_>,
    input: &[i8],
    out_w: usize,
    pixels: Range<usize>,
    output: &mut [i8],
    scratch: &mut [u8],
) {
    // SAFETY: the caller's contract; `tile_16x4` is sound for 4 panel rows, the block's lines and
    // `valid` outputs (its own contract, which the panel loop meets).
    unsafe {
        conv_panels::<MR>(
            shape,
            params,
            input,
            out_w,
            pixels,
            output,
            scratch,
            |a, rs, w, kq, c, rq, out, valid, width| tile_16x4(a, rs, w, kq, c, rq, out, valid, width),
        )
    }
}

// SAFETY: the trait's contract; `self` proves NEON and the dot product.
impl Conv2dLoops for Dotprod {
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
        unsafe { conv_dotprod(shape, params, input, out_w, pixels, output, scratch) }
    }
}
