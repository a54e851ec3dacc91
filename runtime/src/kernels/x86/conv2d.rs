//! AVX2 int8 convolution: an implicit GEMM over an i16 im2col panel, micro-kernel `6x8c4`
//! (6 output pixels × 8 output channels, the reduction in groups of 4 taps), bit-identical to
//! [`conv2d_s8_packed_rows`](crate::kernels::reference::conv2d_s8_packed_rows).
//!
//! # Why it is exact
//!
//! The panel holds `x_q − z_in` as i16 (in `[-255, 255]`) for every tap of every pixel, and 0 for
//! padded taps and the padding of `K` to a multiple of 4: exactly the reference's terms, padded
//! taps contributing 0 as there. Weights are sign-extended to i16. `vpmaddwd` multiplies i16
//! pairs into i32 and adds the two products without saturation (`|w · x| ≤ 127 · 255`), and
//! `vpaddd` adds in i32: the same integers as the reference's sum in another order, and no
//! partial sum of any order overflows once the weights passed `check_packed_weights` (the
//! reference module documentation). AVX2 has no `vpmaddubsw`-free u8×s8 route that is exact (its
//! i16 pair sums saturate), hence i16 on both sides.
//!
//! The epilogue is the reference's `requantize` in vector form: `acc · M` in 64 bits
//! (`vpmuldq` on even and odd lanes), plus `2^(t−1)`, an arithmetic shift right by `t`
//! emulated with a logical one (`sra(x, t) = srl(x ⊕ 2^63, t) − 2^(63−t)`, exact for every x and
//! `t ∈ [1, 62]`), plus the zero point and the clamp in 64 bits, then narrowed to i8.
//!
//! # Register use of the micro-kernel (16 ymm)
//!
//! 12 accumulators (6 pixels × 2 registers of 4 channels × 2 tap pairs), 2 weight registers
//! (8 channels × 4 taps, sign-extended from one 32-byte half of a packed 64-byte line) and 1
//! broadcast of a pixel's 4 taps (one 64-bit load). Per group of 4 taps: 2 weight loads, 6
//! broadcasts, 12 `vpmaddwd` (192 MACs), 12 `vpaddd`.

use core::arch::x86_64::*;
use core::ops::Range;

use super::conv_tile::{narrow8, tile_6x8, Epilogue, NR};
use super::Avx2;
use crate::kernels::conv2d::{Conv2dLoops, PanelWindows};
use crate::kernels::packed::{panel_pixels, PackedLayout, PACK_KR, PACK_NR, PANEL_MR};
use crate::kernels::reference::winograd::WinogradConv2dParams;
use crate::kernels::reference::PackedConv2dParams;
use crate::kernels::Conv2dShape;

/// `dst[i] = src[i] − z` as i16.
///
/// # Safety
/// AVX2; `src` and `dst` valid for `n` elements.
#[target_feature(enable = "avx2")]
unsafe fn widen_centered(src: *const i8, z: i32, dst: *mut i16, n: usize) {
    let zv = _mm256_set1_epi16(z as i16);
    let mut i = 0;
    while i + 16 <= n {
        // SAFETY: i + 16 ≤ n, both valid for n elements.
        unsafe {
            let x = _mm256_cvtepi8_epi16(_mm_loadu_si128(src.add(i).cast()));
            _mm256_storeu_si256(dst.add(i).cast(), _mm256_sub_epi16(x, zv));
        }
        i += 16;
    }
    if i + 8 <= n {
        // SAFETY: i + 8 ≤ n, both valid for n elements.
        unsafe {
            let x = _mm_cvtepi8_epi16(_mm_loadl_epi64(src.add(i).cast()));
            _mm_storeu_si128(dst.add(i).cast(), _mm_sub_epi16(x, _mm256_castsi256_si128(zv)));
        }
        i += 8;
    }
    while i < n {
        // SAFETY: i < n.
        unsafe { *dst.add(i) = (*src.add(i) as i32 - z) as i16 };
        i += 1;
    }
}

/// Fills `rows` panel rows of `kp` elements for pixels `p0..p0 + n` (rows `n..rows` are zero):
/// `copy(src, dst, len)` writes `len` consecutive codes (a valid tap's `in_c`, or a kernel row's
/// taps when they are consecutive in the input), a padded tap is `pad`, and the row
/// past `K` is zero. Shared by the AVX2 panel (`x − z_in` as i16, padded taps 0) and the VNNI one
/// (`x + 128` as u8, padded taps `z_in + 128`).
///
/// # Safety
/// `panel` valid for `rows · kp` elements, `kp ≥ K`; the shape's input valid (checked lengths);
/// `copy` writes only its `len` elements.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn fill_panel_by<T: Copy + Default>(
    shape: &Conv2dShape,
    out_w: usize,
    input: &[i8],
    (p0, n, rows, kp): (usize, usize, usize, usize),
    panel: *mut T,
    pad: T,
    copy: impl Fn(*const i8, *mut T, usize),
) {
    let &Conv2dShape {
        in_h,
        in_w,
        in_c,
        kernel_h,
        kernel_w,
        stride_h,
        stride_w,
        dilation_h,
        dilation_w,
        padding,
        ..
    } = shape;
    let run = kernel_w * in_c;
    let k = kernel_h * run;
    // SAFETY: `d` valid for `len` elements (each call below).
    let fill = |d: *mut T, len: usize, v: T| unsafe { core::slice::from_raw_parts_mut(d, len).fill(v) };
    let windows = PanelWindows::of(shape, out_w);
    let (row_step, src_step) = (windows.row_step, windows.src_step);
    // The row past K is zero.
    let tail = |r: usize| {
        if kp > k {
            // SAFETY: k..kp lie inside row r < n.
            fill(unsafe { panel.add(r * kp + k) }, kp - k, T::default());
        }
    };
    windows.walk(
        input,
        out_w,
        (p0, n),
        |r, m, src| {
            // Every tap inside (most pixels): a kernel row is `run` consecutive codes, in the
            // panel as in the input (a 7x7 stem on 3 channels copies 21 codes at once).
            for i in 0..m {
                for ky in 0..kernel_h {
                    // SAFETY: kernel row ky of window i lies inside `src`; panel row r + i < n,
                    // its kernel row ky inside `[0, K)`.
                    unsafe {
                        copy(
                            src.as_ptr().add(i * src_step + ky * row_step),
                            panel.add((r + i) * kp + ky * run),
                            run,
                        )
                    };
                }
                tail(r + i);
            }
        },
        |r, oy, ox| {
            // A border pixel: each tap on its own, `pad` where it falls in the padding.
            // SAFETY: row r < n ≤ rows of kp elements.
            let dst = unsafe { panel.add(r * kp) };
            let (x0, y0) = (ox * stride_w, oy * stride_h); // the first tap in the padded frame
            let whole = dilation_w == 1 && x0 >= padding.left && x0 + kernel_w <= padding.left + in_w;
            for ky in 0..kernel_h {
                let py = y0 + ky * dilation_h;
                let row_in = py >= padding.top && py - padding.top < in_h;
                if row_in && whole {
                    let (iy, ix) = (py - padding.top, x0 - padding.left);
                    let src = &input[(iy * in_w + ix) * in_c..][..run];
                    // SAFETY: the row's run entries are inside row r (k ≤ kp).
                    copy(src.as_ptr(), unsafe { dst.add(ky * run) }, run);
                    continue;
                }
                for kx in 0..kernel_w {
                    let px = x0 + kx * dilation_w;
                    // SAFETY: the tap's in_c entries are inside row r (k ≤ kp).
                    let d = unsafe { dst.add((ky * kernel_w + kx) * in_c) };
                    if row_in && px >= padding.left && px - padding.left < in_w {
                        let (iy, ix) = (py - padding.top, px - padding.left);
                        let src = &input[(iy * in_w + ix) * in_c..][..in_c];
                        copy(src.as_ptr(), d, in_c);
                    } else {
                        fill(d, in_c, pad);
                    }
                }
            }
            tail(r);
        },
    );
    for r in n..rows {
        // SAFETY: row r < rows of kp elements.
        fill(unsafe { panel.add(r * kp) }, kp, T::default());
    }
}

/// # Safety
/// AVX2, and every length checked by `check_packed` with the scratch of `conv2d_bytes`.
#[target_feature(enable = "avx2")]
unsafe fn conv_avx2(
    shape: &Conv2dShape,
    params: &PackedConv2dParams<'_>,
    input: &[i8],
    out_w: usize,
    pixels: Range<usize>,
    output: &mut [i8],
    scratch: &mut [u8],
) {
    let Ok(layout) = PackedLayout::of(shape) else {
        return; // unreachable: checked
    };
    let (kp, kq, out_c) = (layout.k_padded(), layout.k_groups(), shape.out_c);
    let panel_px = panel_pixels(kp);
    let align = scratch.as_ptr().align_offset(32).min(32);
    // SAFETY: conv2d_bytes = panel_px · kp · 2 + 32 bytes, so the 32-aligned panel fits.
    let panel = unsafe { scratch.as_mut_ptr().add(align).cast::<i16>() };
    let z_out = _mm256_set1_epi64x(params.output_zero_point as i64);
    let lo = _mm256_set1_epi64x(params.range.lo as i64);
    let hi = _mm256_set1_epi64x(params.range.hi as i64);
    let groups = out_c.div_ceil(NR);
    let mut p0 = pixels.start;
    while p0 < pixels.end {
        let n = panel_px.min(pixels.end - p0);
        let tiles = n.div_ceil(PANEL_MR);
        // SAFETY: tiles · MR ≤ panel_px rows of kp i16 inside the scratch.
        unsafe {
            fill_panel_by(
                shape,
                out_w,
                input,
                (p0, n, tiles * PANEL_MR, kp),
                panel,
                0i16,
                // SAFETY: AVX2 (this function's), `in_c` codes at `src` and `dst`. A padded tap
                // is real 0: x − z_in = 0.
                |src, dst, len| widen_centered(src, params.input_zero_point, dst, len),
            )
        };
        for g in 0..groups {
            let first = g * NR;
            let width = NR.min(out_c - first);
            // SAFETY: AVX2; first < out_c.
            let epi = unsafe { Epilogue::load(params, first, out_c) };
            // Half `g % 2` of block `g / 2`: lines of 64 bytes, 32 bytes per half.
            // SAFETY: block g / 2 < blocks, its kq lines are inside the packed weights (checked).
            let w = unsafe {
                params
                    .weights
                    .as_ptr()
                    .add((g / 2) * kq * PACK_NR * PACK_KR + (g % 2) * NR * PACK_KR)
            };
            for t in 0..tiles {
                // Group q: the half line of the channel group, sign-extended (2 × 16 bytes).
                let weights = |q: usize| {
                    // SAFETY: q < kq lines of 64 bytes; 32 bytes of each read.
                    unsafe {
                        let wq = w.add(q * PACK_NR * PACK_KR);
                        (
                            _mm256_cvtepi8_epi16(_mm_loadu_si128(wq.cast())),
                            _mm256_cvtepi8_epi16(_mm_loadu_si128(wq.add(16).cast())),
                        )
                    }
                };
                // SAFETY: rows t·MR..t·MR + 6 of the panel, kq lines of weights.
                let acc = unsafe { tile_6x8(panel.add(t * PANEL_MR * kp), kp, kq, weights) };
                for (r, &a) in acc.iter().enumerate().take(n - t * PANEL_MR) {
                    let codes = narrow8(epi.apply(a, z_out, lo, hi)).to_le_bytes();
                    let at = (p0 - pixels.start + t * PANEL_MR + r) * out_c + first;
                    for (o, &c) in output[at..at + width].iter_mut().zip(&codes) {
                        *o = c as i8;
                    }
                }
            }
        }
        p0 += n;
    }
}

// SAFETY: the trait's contract; `self` proves AVX2.
impl Conv2dLoops for Avx2 {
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
        unsafe { conv_avx2(shape, params, input, out_w, pixels, output, scratch) }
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
        unsafe { super::winograd::conv_winograd_avx2(shape, params, input, out_w, pixels, output, scratch) }
    }

    // The same loops: they take the transforms of the shape's variant.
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
        unsafe { super::winograd::conv_winograd_avx2(shape, params, input, out_w, pixels, output, scratch) }
    }
}
