//! NEON channel concat and slice, bit-identical to the reference part variants
//! [`concat_channels_s8_part`](crate::kernels::reference::movement::concat_channels_s8_part) and
//! [`slice_channels_s8_part`](crate::kernels::reference::movement::slice_channels_s8_part): the same
//! arguments (plus the [`Neon`] token), the same checks in the same order (through the reference's
//! shared `check_*` helpers), the same pixel parts, no scratch (the reference's `scratch_bytes`, 0)
//! and the same bytes.
//!
//! # Why the bytes are the reference's
//!
//! Both ops move runs of bytes: the `c` channels of a pixel of a concat input go to channels
//! `offset .. offset + c` of the output pixel; the `len` channels `start ..` of a slice input pixel
//! become an output pixel. A copied run is moved unchanged (the codes are the reference's
//! `copy_from_slice`). A requantized run gets, code by code, the NEON `requantize_s8_s8` (the
//! [`elementwise`](super::elementwise) kernel, equal to `RequantS8Params::apply` for every code):
//! - concat: the input's codes of a block of pixels are contiguous, so they are requantized in one
//!   call into a stack buffer, whose runs are then copied into the output;
//! - slice: the runs of a block of pixels are copied into the stack buffer (contiguous), which is
//!   then requantized in one call straight into the output (contiguous too);
//! - a run longer than the buffer is requantized straight from the input run to the output run,
//!   and a run that is a whole contiguous range on both sides (a single concat input, a slice of
//!   every channel) is requantized in one call without the buffer.
//!
//! # Cost of the copies
//!
//! A run of `w` bytes is moved with at most two (possibly overlapping) fixed-size moves of the
//! largest size that fits it: 1, 2, 4, 8 bytes (general registers), 16 bytes (one `q` register), 32
//! bytes (`ld1`/`st1` of two `q` registers), and runs above 64 bytes in 64-byte moves (four `q`
//! registers) with an overlapping last move. Widths that are a move size (1, 2, 4, 8, 16, 32, 64)
//! take one move. The width class is chosen once per run sequence (per input and block of pixels),
//! so the per-pixel loop has no branch but its own; runs that are contiguous on both sides (a slice
//! of every channel, a concat of one input) are one long run. The stack buffer is only declared
//! (and zeroed) when a requantization needs it.
//!
//! # Bilinear resize
//!
//! `top = wx0·x[y0][x0] + wx1·x[y0][x1]` by `smull`/`smlal` of i16 (a weight of `2^15`, whose
//! partner is then 0, is written as the pair `(x, x)` with weights `(32767, 1)`), the same for
//! `bottom` (`|·| ≤ 2^22`); `wy0·top + wy1·bottom` by `smull`/`smlal` into i64 and `rshrn #30`,
//! the reference's `(acc + 2^29) >> 30`. Column taps are computed once per 64 output columns.
//!
//!
//! # Pixel shuffle
//!
//! For `f = 2`, output channel `c` of column `j` in row `i` is input byte `4c + 2i + j`: one
//! `ld4` of 64 bytes gives 16 channels of both output pixels. Other factors run the reference
//! index map.
//!

use core::arch::aarch64::*;
use core::ops::Range;

use super::Neon;
use crate::kernels::reference::movement::{resize_tap, PixelShuffleShape, ResampleShape, ResizeTap};
use crate::kernels::reference::pool::{each_window, MaxPoolShape};

use super::elementwise::requantize_s8_s8_neon;
use crate::kernels::movement::MovementLoops;
use crate::kernels::reference::movement::{ConcatInput, RequantS8Params, SliceShape};

/// Bytes of the stack buffer of a requantized concat input or slice, and of a block of output
/// pixels of a concat (at most this many output bytes, at least one pixel).
const BLOCK_BYTES: usize = 2048;

/// Moves `n` runs of `w` bytes: run `k` from `src + k·ss` to `dst + k·ds` (module documentation).
///
/// # Safety
/// NEON; for every `k < n`, `w` bytes readable at `src + k·ss` and writable at `dst + k·ds`, the
/// written bytes overlapping no read byte.
#[target_feature(enable = "neon")]
unsafe fn copy_runs(src: *const i8, ss: usize, dst: *mut i8, ds: usize, w: usize, n: usize) {
    if n > 1 && ss == w && ds == w {
        // SAFETY: the runs are one contiguous range of n·w bytes on each side (n·w is inside both
        // buffers, so it does not overflow).
        unsafe { copy_runs(src, 0, dst, 0, n * w, 1) };
        return;
    }
    /// Runs `$body` with `s`, `d` the run's pointers, for every run.
    macro_rules! each_run {
        (|$s:ident, $d:ident| $body:expr) => {
            for k in 0..n {
                // SAFETY: run k is inside both buffers (the caller's contract); the body stays
                // inside its `w` bytes on each side.
                unsafe {
                    let ($s, $d) = (src.add(k * ss), dst.add(k * ds));
                    $body
                }
            }
        };
    }
    /// A move of `$t` at byte `$at` of the run.
    macro_rules! mv {
        ($t:ty, $s:ident, $d:ident, $at:expr) => {
            $d.add($at)
                .cast::<$t>()
                .write_unaligned($s.add($at).cast::<$t>().read_unaligned())
        };
    }
    /// Two moves of `$t` covering the run: `[0, size)` and `[w − size, w)` (`size ≤ w`).
    macro_rules! two {
        ($t:ty) => {{
            let last = w - core::mem::size_of::<$t>();
            each_run!(|s, d| {
                let x0 = s.cast::<$t>().read_unaligned();
                let x1 = s.add(last).cast::<$t>().read_unaligned();
                d.cast::<$t>().write_unaligned(x0);
                d.add(last).cast::<$t>().write_unaligned(x1);
            })
        }};
    }
    match w {
        0 => {}
        1 => each_run!(|s, d| *d = *s),
        2 => each_run!(|s, d| mv!(u16, s, d, 0)),
        3 => two!(u16),
        4 => each_run!(|s, d| mv!(u32, s, d, 0)),
        5..=7 => two!(u32),
        8 => each_run!(|s, d| mv!(u64, s, d, 0)),
        9..=15 => two!(u64),
        16 => each_run!(|s, d| vst1q_s8(d, vld1q_s8(s))),
        17..=31 => {
            let last = w - 16;
            each_run!(|s, d| {
                let (x0, x1) = (vld1q_s8(s), vld1q_s8(s.add(last)));
                vst1q_s8(d, x0);
                vst1q_s8(d.add(last), x1);
            })
        }
        32 => each_run!(|s, d| vst1q_s8_x2(d, vld1q_s8_x2(s))),
        33..=64 => {
            let last = w - 32;
            each_run!(|s, d| {
                let (x0, x1) = (vld1q_s8_x2(s), vld1q_s8_x2(s.add(last)));
                vst1q_s8_x2(d, x0);
                vst1q_s8_x2(d.add(last), x1);
            })
        }
        _ => {
            // 64-byte moves at 0, 64, … while a whole one fits before the last, then the last 64
            // bytes `[w − 64, w)` (w > 64).
            let last = w - 64;
            each_run!(|s, d| {
                let mut j = 0;
                while j < last {
                    vst1q_s8_x4(d.add(j), vld1q_s8_x4(s.add(j)));
                    j += 64;
                }
                vst1q_s8_x4(d.add(last), vld1q_s8_x4(s.add(last)));
            })
        }
    }
}

/// # Safety
/// NEON, and the arguments passed `check_concat_part` with output channels `out_c`.
#[target_feature(enable = "neon")]
unsafe fn concat_neon(inputs: &[ConcatInput<'_>], pixels: Range<usize>, out_c: usize, out: &mut [i8], buf: &mut [i8]) {
    let block = (BLOCK_BYTES / out_c).max(1);
    let mut p0 = pixels.start;
    while p0 < pixels.end {
        let n = block.min(pixels.end - p0);
        // The n pixels of the part from p0: n·out_c bytes.
        let dst = &mut out[(p0 - pixels.start) * out_c..][..n * out_c];
        let mut offset = 0;
        for input in inputs {
            let c = input.channels;
            let src = &input.data[p0 * c..(p0 + n) * c];
            // Runs of c bytes from channel `offset` at stride out_c (offset + c ≤ out_c): the
            // last ends at (n − 1)·out_c + offset + c ≤ n·out_c, inside `dst`.
            let d = dst[offset..].as_mut_ptr();
            match &input.requant {
                // SAFETY: n runs of c bytes at stride c in `src` and at stride out_c in `dst`.
                None => unsafe { copy_runs(src.as_ptr(), c, d, out_c, c, n) },
                // SAFETY: `src` and `dst` have one length (c = out_c); valid parameters.
                Some(r) if c == out_c => unsafe { requantize_s8_s8_neon(r, src, dst) },
                Some(r) if n * c <= buf.len() => {
                    let b = &mut buf[..n * c];
                    // SAFETY: `b` and `src` have one length; valid parameters; then n runs of c
                    // bytes at stride c in `b` and at stride out_c in `dst`.
                    unsafe {
                        requantize_s8_s8_neon(r, src, b);
                        copy_runs(b.as_ptr(), c, d, out_c, c, n);
                    }
                }
                Some(r) => requant_runs(r, src, c, &mut dst[offset..], out_c, c, n),
            }
            offset += c;
        }
        p0 += n;
    }
}

/// Requantizes `n` runs of `w` codes, run `k` from `src[k·ss..]` to `dst[k·ds..]`, one call per run.
#[target_feature(enable = "neon")]
fn requant_runs(r: &RequantS8Params, src: &[i8], ss: usize, dst: &mut [i8], ds: usize, w: usize, n: usize) {
    for k in 0..n {
        let (s, d) = (&src[k * ss..][..w], &mut dst[k * ds..][..w]);
        // SAFETY: NEON is enabled; one length; the parameters passed their check (the callers).
        unsafe { requantize_s8_s8_neon(r, s, d) };
    }
}

/// The requantized slice through the stack buffer: `out.len() / len` pixels of `channels` codes in
/// `src`, channels `start .. start + len` (`len ≤ BLOCK_BYTES`).
///
/// # Safety
/// NEON; `start + len ≤ channels`; `src.len() = n·channels` and `out.len() = n·len`; `r` passed its
/// check.
#[target_feature(enable = "neon")]
unsafe fn slice_requant_neon(
    r: &RequantS8Params,
    src: &[i8],
    channels: usize,
    start: usize,
    len: usize,
    out: &mut [i8],
) {
    let mut buf = [0i8; BLOCK_BYTES];
    let block = BLOCK_BYTES / len;
    let mut p = 0;
    for dst in out.chunks_mut(block * len) {
        let m = dst.len() / len;
        let b = &mut buf[..dst.len()];
        // SAFETY: m runs of len bytes at stride `channels` from pixel p, channel `start`, inside
        // `src`; contiguous in `b` (m·len); then `b` and `dst` have one length, valid parameters.
        unsafe {
            copy_runs(
                src.as_ptr().add(p * channels + start),
                channels,
                b.as_mut_ptr(),
                len,
                len,
                m,
            );
            requantize_s8_s8_neon(r, b, dst);
        }
        p += m;
    }
}

/// The slice of `n` pixels of `src` into `out` (the trait's contract).
///
/// # Safety
/// NEON, and [`MovementLoops::slice`]'s contract.
#[target_feature(enable = "neon")]
unsafe fn slice_neon(shape: &SliceShape, requant: Option<&RequantS8Params>, src: &[i8], n: usize, out: &mut [i8]) {
    let &SliceShape {
        channels, start, len, ..
    } = shape;
    match requant {
        // SAFETY: n runs of len bytes at stride `channels` from channel `start` (start + len ≤
        // channels, checked) inside `src`, contiguous in `out` (n·len, checked).
        None => unsafe { copy_runs(src.as_ptr().add(start), channels, out.as_mut_ptr(), len, len, n) },
        // SAFETY: every channel (start = 0): one length; valid parameters.
        Some(r) if len == channels => unsafe { requantize_s8_s8_neon(r, src, out) },
        // SAFETY: the caller's contract.
        Some(r) if len <= BLOCK_BYTES => unsafe { slice_requant_neon(r, src, channels, start, len, out) },
        Some(r) => requant_runs(r, &src[start..], channels, out, len, len, n),
    }
}

// ---------------------------------------------------------------------------------------------
// Bilinear resize

/// Output columns whose taps are computed once per row part.
const RESIZE_COLS: usize = 64;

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

/// Output rows `rows` of the max pool: per output pixel, the channels in 16- and 8-lane `smax`
/// steps over the window's taps (scalar for the last < 8), starting from −128 (the reference's
/// `i8::MIN`; padded taps are skipped, as there).
///
/// # Safety
/// NEON; the arguments passed `check_max_pool`, which returned `(_, out_w)`.
#[target_feature(enable = "neon")]
unsafe fn max_pool_neon(shape: &MaxPoolShape, input: &[i8], rows: Range<usize>, out_w: usize, out: &mut [i8]) {
    let c = shape.channels;
    each_window(shape, rows, out_w, out, |o, w| {
        let mut at = 0;
        while at + 16 <= c {
            let mut m = vdupq_n_s8(i8::MIN);
            // SAFETY: `at + 16 ≤ c` codes of every tap and of `o`.
            w.taps(input, &mut |x: &[i8]| {
                m = vmaxq_s8(m, unsafe { vld1q_s8(x[at..].as_ptr()) })
            });
            unsafe { vst1q_s8(o[at..at + 16].as_mut_ptr(), m) };
            at += 16;
        }
        if at + 8 <= c {
            let mut m = vdup_n_s8(i8::MIN);
            // SAFETY: `at + 8 ≤ c`, as above.
            w.taps(input, &mut |x: &[i8]| {
                m = vmax_s8(m, unsafe { vld1_s8(x[at..].as_ptr()) })
            });
            unsafe { vst1_s8(o[at..at + 8].as_mut_ptr(), m) };
            at += 8;
        }
        w.max_tail(input, o, at);
    });
}

// SAFETY (every method): the trait's contract; `self` proves NEON.
impl MovementLoops for Neon {
    #[inline(always)]
    unsafe fn concat(self, inputs: &[ConcatInput<'_>], pixels: Range<usize>, out_c: usize, out: &mut [i8]) {
        unsafe {
            if inputs.iter().any(|i| i.requant.is_some()) {
                concat_neon(inputs, pixels, out_c, out, &mut [0; BLOCK_BYTES]);
            } else {
                concat_neon(inputs, pixels, out_c, out, &mut []);
            }
        }
    }
    #[inline(always)]
    unsafe fn slice(self, shape: &SliceShape, requant: Option<&RequantS8Params>, src: &[i8], n: usize, out: &mut [i8]) {
        unsafe { slice_neon(shape, requant, src, n, out) }
    }
    #[inline(always)]
    unsafe fn resize_bilinear(self, shape: &ResampleShape, input: &[i8], rows: Range<usize>, out: &mut [i8]) {
        unsafe { resize_neon(shape, input, rows, out) }
    }
    #[inline(always)]
    unsafe fn pixel_shuffle(
        self,
        shape: &PixelShuffleShape,
        input: &[i8],
        rows: Range<usize>,
        out_w: usize,
        out_c: usize,
        out: &mut [i8],
    ) {
        unsafe { pixel_shuffle_neon(shape, input, rows, out_w, out_c, out) }
    }
    #[inline(always)]
    unsafe fn max_pool(self, shape: &MaxPoolShape, input: &[i8], rows: Range<usize>, out_w: usize, out: &mut [i8]) {
        unsafe { max_pool_neon(shape, input, rows, out_w, out) }
    }
}
