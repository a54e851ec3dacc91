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
//!
//! # Bilinear resize
//!
//! `top = wx0·x[y0][x0] + wx1·x[y0][x1]` by `vpmaddwd` (i16 weights: a weight of `2^15`, whose
//! partner is then 0, is written as the pair `(x, x)` with weights `(32767, 1)`), the same for
//! `bottom`; `wy0·top + wy1·bottom + 2^29` in 64-bit lanes (`vpmuldq`). The result fits an i8, so
//! the low 32 bits of `>> 30` are those of a logical shift: `srl` for even lanes, `sll 2` to the
//! high half for odd ones. Column taps are computed once per chunk of 64 output columns.
//!
//!
//! # Pixel shuffle
//!
//! For `f = 2`, 8 output channels of both output pixels of an input pixel by one `vpshufb` and
//! one `vpermd`; other factors run the reference's index map.
//!

use core::arch::x86_64::*;
use core::ops::Range;

#[allow(unused_imports)]
use super::lanes::*;
use super::Avx2;
use crate::kernels::reference::movement::{resize_tap, PixelShuffleShape, ResampleShape, ResizeTap};
use crate::kernels::reference::pool::{each_window, MaxPoolShape};

use super::elementwise::RequantS8Vec;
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

// ---------------------------------------------------------------------------------------------
// Bilinear resize

/// Output columns whose taps are computed once per call and row part.
const RESIZE_COLS: usize = 64;

/// # Safety
/// AVX2; the arguments passed `check_resize_bilinear`.
#[target_feature(enable = "avx2")]
unsafe fn resize_avx2(shape: &ResampleShape, input: &[i8], rows: Range<usize>, out: &mut [i8]) {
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
    let round = _mm256_set1_epi64x(1 << 29);
    let full = c / 8 * 8;
    for x0 in (0..out_w).step_by(RESIZE_COLS) {
        let nx = RESIZE_COLS.min(out_w - x0);
        for (j, tap) in taps[..nx].iter_mut().enumerate() {
            *tap = resize_tap(x0 + j, in_w, out_w);
        }
        for (oy, out_row) in rows.clone().zip(out.chunks_exact_mut(row_len)) {
            let ty = resize_tap(oy, in_h, out_h);
            let row0 = &input[ty.i0 * in_row..][..in_row];
            let row1 = &input[ty.i1 * in_row..][..in_row];
            let (wy0, wy1) = (_mm256_set1_epi64x(ty.w0 as i64), _mm256_set1_epi64x(ty.w1 as i64));
            for (j, tx) in taps[..nx].iter().enumerate() {
                let o = &mut out_row[(x0 + j) * c..][..c];
                // Weights as i16 pairs: 2^15 (its partner 0) becomes (32767, 1) on one tap twice.
                let (a0, a1, w0, w1) = if tx.w0 > i16::MAX as i32 {
                    (tx.i0, tx.i0, i16::MAX as i32, 1)
                } else if tx.w1 > i16::MAX as i32 {
                    (tx.i1, tx.i1, i16::MAX as i32, 1)
                } else {
                    (tx.i0, tx.i1, tx.w0, tx.w1)
                };
                let wx = _mm_set1_epi32(w0 | (w1 << 16));
                let (p00, p01) = (row0[a0 * c..][..c].as_ptr(), row0[a1 * c..][..c].as_ptr());
                let (p10, p11) = (row1[a0 * c..][..c].as_ptr(), row1[a1 * c..][..c].as_ptr());
                let mut ch = 0;
                while ch < full {
                    // SAFETY: each pointer starts a pixel of c ≥ ch + 8 codes; `o` holds c codes.
                    unsafe {
                        let line = |p: *const i8, q: *const i8| {
                            let pair = _mm_unpacklo_epi8(load8(p.add(ch)), load8(q.add(ch)));
                            _mm256_madd_epi16(_mm256_cvtepi8_epi16(pair), _mm256_broadcastsi128_si256(wx))
                        };
                        let top = line(p00, p01); // |top| ≤ 2^22
                        let bot = line(p10, p11);
                        let acc = |t: __m256i, b: __m256i| {
                            _mm256_add_epi64(
                                _mm256_add_epi64(_mm256_mul_epi32(t, wy0), _mm256_mul_epi32(b, wy1)),
                                round,
                            )
                        };
                        let even = _mm256_srli_epi64::<30>(acc(top, bot));
                        let odd =
                            _mm256_slli_epi64::<2>(acc(_mm256_srli_epi64::<32>(top), _mm256_srli_epi64::<32>(bot)));
                        let r = _mm256_blend_epi32::<0b1010_1010>(even, odd);
                        store8(o.as_mut_ptr().add(ch), narrow8(r));
                    }
                    ch += 8;
                }
                let (b0, b1) = (tx.i0 * c, tx.i1 * c);
                for (cc, oc) in o.iter_mut().enumerate().skip(full) {
                    let (wx0, wx1) = (tx.w0 as i64, tx.w1 as i64);
                    let top = wx0 * row0[b0 + cc] as i64 + wx1 * row0[b1 + cc] as i64;
                    let bottom = wx0 * row1[b0 + cc] as i64 + wx1 * row1[b1 + cc] as i64;
                    let acc = ty.w0 as i64 * top + ty.w1 as i64 * bottom;
                    *oc = ((acc + (1 << 29)) >> 30) as i8;
                }
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Pixel shuffle

/// # Safety
/// AVX2; the arguments passed `check_pixel_shuffle`, which returned `(_, out_w, out_c)`.
#[target_feature(enable = "avx2")]
unsafe fn pixel_shuffle_avx2(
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
        // In 16 input bytes (4 output channels × (i, j)), output channel c of column j is byte
        // 4c + 2i + j: bytes 0..4 of the shuffle take j = 0, bytes 4..8 take j = 1.
        let b = 2 * i as i8;
        let lane = _mm_setr_epi8(
            b,
            b + 4,
            b + 8,
            b + 12,
            b + 1,
            b + 5,
            b + 9,
            b + 13,
            -1,
            -1,
            -1,
            -1,
            -1,
            -1,
            -1,
            -1,
        );
        let mask = _mm256_broadcastsi128_si256(lane);
        let perm = _mm256_setr_epi32(0, 4, 1, 5, 2, 6, 3, 7);
        let full = out_c / 8 * 8;
        for (w, pair) in out_row.chunks_exact_mut(2 * out_c).enumerate() {
            let in_pixel = &input[(h * in_w + w) * in_c..][..in_c];
            let (o0, o1) = pair.split_at_mut(out_c);
            let mut c = 0;
            while c < full {
                // SAFETY: 4c + 32 ≤ 4·out_c = in_c input codes; c + 8 ≤ out_c codes of o0, o1.
                unsafe {
                    let v = _mm256_loadu_si256(in_pixel.as_ptr().add(4 * c).cast());
                    let s = _mm256_castsi256_si128(_mm256_permutevar8x32_epi32(_mm256_shuffle_epi8(v, mask), perm));
                    store8(o0.as_mut_ptr().add(c), s);
                    store8(o1.as_mut_ptr().add(c), _mm_unpackhi_epi64(s, s));
                }
                c += 8;
            }
            for c in full..out_c {
                o0[c] = in_pixel[4 * c + 2 * i];
                o1[c] = in_pixel[4 * c + 2 * i + 1];
            }
        }
    }
}

/// Output rows `rows` of the max pool: per output pixel, the channels in 32-, 16- and 8-lane
/// `vpmaxsb` steps over the window's taps (scalar for the last < 8), starting from −128 (the
/// reference's `i8::MIN`; padded taps are skipped, as there).
///
/// # Safety
/// AVX2; the arguments passed `check_max_pool`, which returned `(_, out_w)`.
#[target_feature(enable = "avx2")]
unsafe fn max_pool_avx2(shape: &MaxPoolShape, input: &[i8], rows: Range<usize>, out_w: usize, out: &mut [i8]) {
    let c = shape.channels;
    each_window(shape, rows, out_w, out, |o, w| {
        let mut at = 0;
        while at + 32 <= c {
            let mut m = _mm256_set1_epi8(i8::MIN);
            // SAFETY: `at + 32 ≤ c` codes of every tap and of `o`.
            w.taps(input, &mut |x: &[i8]| {
                m = _mm256_max_epi8(m, unsafe { _mm256_loadu_si256(x[at..].as_ptr().cast()) })
            });
            unsafe { _mm256_storeu_si256(o[at..at + 32].as_mut_ptr().cast(), m) };
            at += 32;
        }
        if at + 16 <= c {
            let mut m = _mm_set1_epi8(i8::MIN);
            // SAFETY: `at + 16 ≤ c`, as above.
            w.taps(input, &mut |x: &[i8]| {
                m = _mm_max_epi8(m, unsafe { _mm_loadu_si128(x[at..].as_ptr().cast()) })
            });
            unsafe { _mm_storeu_si128(o[at..at + 16].as_mut_ptr().cast(), m) };
            at += 16;
        }
        if at + 8 <= c {
            let mut m = _mm_set1_epi8(i8::MIN);
            // SAFETY: `at + 8 ≤ c`, as above (8-byte loads and store).
            w.taps(input, &mut |x: &[i8]| {
                m = _mm_max_epi8(m, unsafe { _mm_loadl_epi64(x[at..].as_ptr().cast()) })
            });
            unsafe { _mm_storel_epi64(o[at..at + 8].as_mut_ptr().cast(), m) };
            at += 8;
        }
        w.max_tail(input, o, at);
    });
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
    #[inline(always)]
    unsafe fn resize_bilinear(self, shape: &ResampleShape, input: &[i8], rows: Range<usize>, out: &mut [i8]) {
        unsafe { resize_avx2(shape, input, rows, out) }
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
        unsafe { pixel_shuffle_avx2(shape, input, rows, out_w, out_c, out) }
    }
    #[inline(always)]
    unsafe fn max_pool(self, shape: &MaxPoolShape, input: &[i8], rows: Range<usize>, out_w: usize, out: &mut [i8]) {
        unsafe { max_pool_avx2(shape, input, rows, out_w, out) }
    }
}
