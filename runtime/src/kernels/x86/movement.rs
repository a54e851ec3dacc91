//! AVX2 channel concatenation and channel slice: the inner loops of the movement family's driver
//! ([`crate::kernels::movement`]), bit-identical to the reference's
//! [`concat_channels_s8_part`](crate::kernels::reference::movement::concat_channels_s8_part) and
//! [`slice_channels_s8_part`](crate::kernels::reference::movement::slice_channels_s8_part).
//!
//! Pure copies move the same bytes, a pixel's channels at a time (overlapping fixed-size moves for
//! the small widths). Requantized inputs of a concat are requantized a block of pixels at a time
//! (contiguous in the input) into a stack buffer and copied out; a requantized slice is copied
//! into the output, then requantized there in place (the requantization is
//! [`super::elementwise`]'s, exact in 8 lanes).

use core::arch::x86_64::*;
use core::ops::Range;

use super::elementwise::RequantS8Vec;
use super::Avx2;
use crate::kernels::movement::MovementLoops;
use crate::kernels::reference::movement::{ConcatInput, RequantS8Params, SliceShape};

/// Copies `n` runs of `w` bytes, run `k` from `src + k·ss` to `dst + k·ds`.
///
/// # Safety
/// AVX2; every run readable at `src`, writable at `dst`; source and destination runs do not
/// overlap.
#[target_feature(enable = "avx2")]
unsafe fn copy_runs(src: *const i8, ss: usize, dst: *mut i8, ds: usize, w: usize, n: usize) {
    if ss == w && ds == w {
        // SAFETY: the runs are one contiguous range of n·w bytes on each side.
        unsafe { core::ptr::copy_nonoverlapping(src, dst, n * w) };
        return;
    }
    // Each width class moves a run with two (possibly overlapping) fixed-size moves inside it.
    macro_rules! runs {
        ($t:ty) => {{
            let size = core::mem::size_of::<$t>();
            for k in 0..n {
                // SAFETY: run k holds w ≥ size bytes on both sides: [0, size) and [w − size, w).
                unsafe {
                    let (s, d) = (src.add(k * ss), dst.add(k * ds));
                    let x0 = s.cast::<$t>().read_unaligned();
                    let x1 = s.add(w - size).cast::<$t>().read_unaligned();
                    d.cast::<$t>().write_unaligned(x0);
                    d.add(w - size).cast::<$t>().write_unaligned(x1);
                }
            }
        }};
    }
    match w {
        0 => {}
        1 => {
            for k in 0..n {
                // SAFETY: run k holds 1 byte on both sides.
                unsafe { *dst.add(k * ds) = *src.add(k * ss) };
            }
        }
        2..=3 => runs!(u16),
        4..=7 => runs!(u32),
        8..=15 => runs!(u64),
        16..=31 => runs!(u128),
        _ => {
            for k in 0..n {
                // SAFETY: run k holds w ≥ 32 bytes on both sides; every 32-byte move starts at
                // j ≤ w − 32.
                unsafe {
                    let (s, d) = (src.add(k * ss), dst.add(k * ds));
                    let mut j = 0;
                    while j + 32 < w {
                        _mm256_storeu_si256(d.add(j).cast(), _mm256_loadu_si256(s.add(j).cast()));
                        j += 32;
                    }
                    let last = _mm256_loadu_si256(s.add(w - 32).cast());
                    _mm256_storeu_si256(d.add(w - 32).cast(), last);
                }
            }
        }
    }
}

/// Bytes of the stack buffer of concat and slice: a block of pixels is at most this many output
/// bytes.
const BLOCK_BYTES: usize = 4096;

/// Inputs of a concat whose requantization constants are prepared together.
const INPUT_GROUP: usize = 8;

/// # Safety
/// AVX2, and the arguments passed `check_concat_part` with output channels `out_c`.
#[target_feature(enable = "avx2")]
unsafe fn concat_avx2(inputs: &[ConcatInput<'_>], pixels: Range<usize>, out_c: usize, out: &mut [i8]) {
    let block = (BLOCK_BYTES / out_c).max(1);
    let mut buf = [0i8; BLOCK_BYTES];
    let mut first_channel = 0;
    for group in inputs.chunks(INPUT_GROUP) {
        let rq: [Option<RequantS8Vec>; INPUT_GROUP] = core::array::from_fn(|k| {
            group
                .get(k)
                .and_then(|g| g.requant.as_ref())
                .map(|r| RequantS8Vec::new(r))
        });
        let mut p0 = pixels.start;
        while p0 < pixels.end {
            let n = block.min(pixels.end - p0);
            let mut offset = first_channel;
            for (input, rq) in group.iter().zip(&rq) {
                let c = input.channels;
                let src = &input.data[p0 * c..(p0 + n) * c];
                // Pixel p0 of the part, channel `offset`: inside `out` (n pixels of out_c from p0).
                let dst = &mut out[(p0 - pixels.start) * out_c + offset..];
                // SAFETY (all three): n runs of c bytes, source stride c inside `src`, destination
                // stride out_c inside `dst` (offset + c ≤ out_c); `buf` holds n·c when used.
                match rq {
                    None => unsafe { copy_runs(src.as_ptr(), c, dst.as_mut_ptr(), out_c, c, n) },
                    Some(r) if n * c <= BLOCK_BYTES => unsafe {
                        r.run(src.as_ptr(), buf.as_mut_ptr(), n * c);
                        copy_runs(buf.as_ptr(), c, dst.as_mut_ptr(), out_c, c, n);
                    },
                    Some(r) => {
                        for k in 0..n {
                            // SAFETY: pixel k's c codes in `src`, its c channels in `dst`.
                            unsafe { r.run(src.as_ptr().add(k * c), dst.as_mut_ptr().add(k * out_c), c) };
                        }
                    }
                }
                offset += c;
            }
            p0 += n;
        }
        first_channel += group.iter().map(|g| g.channels).sum::<usize>();
    }
}

/// The slice of `n` pixels of `src` into `out` (the trait's contract).
///
/// # Safety
/// AVX2, and [`MovementLoops::slice`]'s contract.
#[target_feature(enable = "avx2")]
unsafe fn slice_avx2(shape: &SliceShape, requant: Option<&RequantS8Params>, src: &[i8], n: usize, out: &mut [i8]) {
    let &SliceShape {
        channels, start, len, ..
    } = shape;
    #[allow(clippy::redundant_closure)] // a `#[target_feature]` fn item is not an `FnOnce`
    let rq = requant.map(|r| RequantS8Vec::new(r));
    let block = (BLOCK_BYTES / len).max(1);
    let mut p = 0;
    while p < n {
        let m = block.min(n - p);
        let dst = &mut out[p * len..(p + m) * len];
        // SAFETY: AVX2; m runs of len bytes at stride `channels` from channel
        // `start` (start + len ≤ channels, checked) inside `src`, contiguous in `dst`.
        unsafe {
            copy_runs(
                src.as_ptr().add(p * channels + start),
                channels,
                dst.as_mut_ptr(),
                len,
                len,
                m,
            )
        };
        if let Some(r) = &rq {
            // SAFETY: AVX2; in place over `dst`.
            unsafe { r.run(dst.as_ptr(), dst.as_mut_ptr(), dst.len()) };
        }
        p += m;
    }
}

// SAFETY (every method): the trait's contract; `self` proves AVX2.
impl MovementLoops for Avx2 {
    #[inline(always)]
    unsafe fn concat(self, inputs: &[ConcatInput<'_>], pixels: Range<usize>, out_c: usize, out: &mut [i8]) {
        unsafe { concat_avx2(inputs, pixels, out_c, out) }
    }
    #[inline(always)]
    unsafe fn slice(self, shape: &SliceShape, requant: Option<&RequantS8Params>, src: &[i8], n: usize, out: &mut [i8]) {
        unsafe { slice_avx2(shape, requant, src, n, out) }
    }
}
