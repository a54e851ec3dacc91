//! AVX-512 VNNI int8 convolution: the implicit GEMM of the AVX2 kernel (`conv2d.rs`) over a u8
//! im2col panel, micro-kernel `6x64` (6 output pixels × up to 4 blocks of 16 output channels,
//! the reduction in groups of 4 taps, one `vpdpbusd` per pixel, block and group), bit-identical
//! to [`conv2d_s8_packed_rows`](crate::kernels::reference::conv2d_s8_packed_rows). The other op
//! families of the path are the AVX2 loops (`AVX512` in `x86/mod.rs`), and its Winograd ops run
//! these direct loops (the provided [`Conv2dLoops`] methods): `vpdpbusd` multiplies 64 int8
//! pairs per instruction, where the Winograd loops' `vpmaddwd` multiplies 16 i16 pairs, so the
//! direct method does more work in fewer instructions than `F(2×2, 3×3)` saves.
//!
//! # Why it is exact
//!
//! `vpdpbusd` multiplies unsigned bytes by signed bytes, adds each lane's 4 products (at most
//! `4 · 255 · 128` in magnitude) to the 32-bit accumulator modulo 2^32 (Intel SDM: "without
//! saturation"), so the order of the sum does not matter. The panel holds `x_q + 128` (the code
//! with its sign bit flipped: a u8 in `[0, 255]`) for every tap, `z_in + 128` at padded taps and
//! 0 past `K`. The accumulators start at `off[c] = bias[c] − (z_in + 128) · Σ_{k<K} w[c][k]`, so
//! the wrapping result is `bias[c] + Σ_{valid taps} w · (x_q − z_in)` modulo 2^32 (padded taps:
//! `(z_in + 128) − (z_in + 128) = 0`), the reference's accumulator, which is an i32 once the
//! weights passed `check_packed_weights`: the same i32. `Σ w` comes from the same instruction
//! against a panel of ones (0 in the taps past `K` of the last group), exact in i32
//! (`K · 127 < 2^31`). Padded output channels (past `out_c`) are computed and never stored.
//!
//! The epilogue is the reference's `requantize` in 64-bit lanes: `acc · M` (`vpmuldq` on even
//! and odd lanes), plus `2^(t−1)`, `vpsravq` by `t`, plus the zero point, clamped with
//! `vpmaxsq`/`vpminsq`, and narrowed with `vpmovsdb` (no saturation left to apply: the codes are
//! inside `[lo, hi] ⊆ [-128, 127]`).
//!
//! # Register use of the micro-kernel (32 zmm)
//!
//! 24 accumulators (6 pixels × 4 blocks of 16 channels), 4 weight registers (one 64-byte packed
//! line per block: 16 channels × 4 taps, which is exactly `vpdpbusd`'s operand layout) and 1
//! broadcast of a pixel's 4 panel bytes (`vpbroadcastd` from memory). Per group of 4 taps: 4
//! line loads, 6 broadcasts, 24 `vpdpbusd` (1536 MACs). Narrower convolutions (1-3 blocks left)
//! run the same tile with fewer blocks.

use core::arch::x86_64::*;
use core::ops::Range;

use super::conv2d::fill_panel_by;
use super::Avx512Vnni;
use crate::kernels::conv2d::Conv2dLoops;
use crate::kernels::packed::{panel_pixels, PackedLayout, PACK_KR, PACK_NR, PANEL_MR};
use crate::kernels::reference::PackedConv2dParams;
use crate::kernels::Conv2dShape;

/// Bytes of one packed line: 16 channels × 4 taps.
const LINE: usize = PACK_NR * PACK_KR;
/// Most blocks of 16 channels one tile computes.
const NB_MAX: usize = 4;
/// Blocks whose offsets stay on the stack for a whole call (512 channels, 2 KiB); a wider
/// convolution computes them per panel.
const CACHED_BLOCKS: usize = 32;

/// `dst[i] = src[i] + 128` as u8 (the sign bit flipped), 64 bytes per step and the rest under a
/// byte mask (a tap is often fewer than 64 channels: no scalar tail).
///
/// # Safety
/// AVX-512BW; `src` and `dst` valid for `n` bytes.
#[target_feature(enable = "avx512f,avx512bw")]
#[inline]
unsafe fn flip_sign(src: *const i8, dst: *mut u8, n: usize) {
    let flip = _mm512_set1_epi8(i8::MIN);
    let mut i = 0;
    while i + 64 <= n {
        // SAFETY: i + 64 ≤ n, both valid for n bytes.
        unsafe {
            let x = _mm512_loadu_si512(src.add(i).cast());
            _mm512_storeu_si512(dst.add(i).cast(), _mm512_xor_si512(x, flip));
        }
        i += 64;
    }
    if i < n {
        let m: __mmask64 = u64::MAX >> (64 - (n - i));
        // SAFETY: the masked bytes are the n − i < 64 left (masked-off bytes are not accessed).
        unsafe {
            let x = _mm512_maskz_loadu_epi8(m, src.add(i));
            _mm512_mask_storeu_epi8(dst.add(i).cast(), m, _mm512_xor_si512(x, flip));
        }
    }
}

/// The starting accumulators of block `b` (16 channels): `bias[c] − (z_in + 128) · Σ_{k<K} w[c][k]`
/// (0 past `out_c`), wrapping.
///
/// # Safety
/// AVX-512 VNNI; block `b` exists in the checked packed weights of `layout`.
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
unsafe fn block_offsets(params: &PackedConv2dParams<'_>, layout: &PackedLayout, b: usize) -> __m512i {
    let kq = layout.k_groups();
    let ones = _mm512_set1_epi8(1);
    // The last group's taps past K weigh 0: `K − 4 (kq − 1)` ∈ 1..=4 ones per lane.
    let left = layout.k - (kq - 1) * PACK_KR;
    let last = _mm512_set1_epi32(((u32::MAX >> (32 - 8 * left)) & 0x0101_0101) as i32);
    // SAFETY: block b's kq lines are inside the checked weights.
    let w = unsafe { params.weights.as_ptr().add(b * kq * LINE) };
    let mut sum = _mm512_setzero_si512();
    for q in 0..kq {
        let x = if q + 1 == kq { last } else { ones };
        // SAFETY: line q of the block.
        sum = _mm512_dpbusd_epi32(sum, x, unsafe { _mm512_loadu_si512(w.add(q * LINE).cast()) });
    }
    let mut bias = [0i32; PACK_NR];
    for (j, v) in bias.iter_mut().enumerate() {
        if let Some(&x) = params.bias.get(b * PACK_NR + j) {
            *v = x;
        }
    }
    // SAFETY: 16 i32s.
    let bias = unsafe { _mm512_loadu_si512(bias.as_ptr().cast()) };
    let shift = _mm512_set1_epi32(params.input_zero_point + 128);
    _mm512_sub_epi32(bias, _mm512_mullo_epi32(shift, sum))
}

/// The requantization constants of 16 output channels (past `out_c`: multiplier 0).
struct Epilogue16 {
    mantissa: __m512i,
    /// `t = 31 − shift` of the even channels in 64-bit lanes, and of the odd ones.
    t_even: __m512i,
    t_odd: __m512i,
    /// `2^(t−1)`.
    round_even: __m512i,
    round_odd: __m512i,
}

impl Epilogue16 {
    /// # Safety
    /// AVX-512F; `first < out_c`, the multipliers checked.
    #[target_feature(enable = "avx512f")]
    unsafe fn load(params: &PackedConv2dParams<'_>, first: usize, out_c: usize) -> Self {
        let mut mant = [0i32; PACK_NR];
        let mut t = [31i64; PACK_NR];
        for j in 0..PACK_NR.min(out_c - first) {
            let m = params.multipliers[first + j];
            mant[j] = m.mantissa;
            t[j] = 31 - m.shift as i64; // in [1, 62]: `Multiplier::is_valid`, checked
        }
        let lanes = |par: usize, f: &dyn Fn(i64) -> i64| {
            let v: [i64; 8] = core::array::from_fn(|i| f(t[2 * i + par]));
            // SAFETY: 8 i64s.
            unsafe { _mm512_loadu_si512(v.as_ptr().cast()) }
        };
        Self {
            // SAFETY: 16 i32s.
            mantissa: unsafe { _mm512_loadu_si512(mant.as_ptr().cast()) },
            t_even: lanes(0, &|t| t),
            t_odd: lanes(1, &|t| t),
            round_even: lanes(0, &|t| 1i64 << (t - 1)),
            round_odd: lanes(1, &|t| 1i64 << (t - 1)),
        }
    }

    /// Requantizes 16 channel sums (channel order) to 16 i32 codes in `[lo, hi]`.
    #[target_feature(enable = "avx512f")]
    fn apply(&self, acc: __m512i, z_out: __m512i, lo: __m512i, hi: __m512i) -> __m512i {
        let shift = |prod: __m512i, round: __m512i, t: __m512i| {
            // |acc · M| < 2^62 and 2^(t−1) ≤ 2^61: the sum fits in i64.
            let y = _mm512_add_epi64(_mm512_srav_epi64(_mm512_add_epi64(prod, round), t), z_out);
            _mm512_max_epi64(lo, _mm512_min_epi64(hi, y))
        };
        let even = shift(_mm512_mul_epi32(acc, self.mantissa), self.round_even, self.t_even);
        let odd = shift(
            _mm512_mul_epi32(_mm512_srli_epi64::<32>(acc), _mm512_srli_epi64::<32>(self.mantissa)),
            self.round_odd,
            self.t_odd,
        );
        _mm512_or_si512(
            _mm512_and_si512(even, _mm512_set1_epi64(0xffff_ffff)),
            _mm512_slli_epi64::<32>(odd),
        )
    }
}

/// The `6xNB` tile: 6 panel rows (`a`, row stride `kp` bytes) times `NB` blocks of 16 channels
/// (`w`, block `b` at `w + b · bstride`) over `kq` groups of 4 taps, the accumulators starting at
/// `off`. Returns the sums, pixel-major.
///
/// # Safety
/// AVX-512 VNNI; `a` valid for `6 · kp` bytes with `4 · kq ≤ kp`; `w + b · bstride` valid for
/// `kq` lines for `b < NB`.
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
#[inline]
unsafe fn tile<const NB: usize>(
    a: *const u8,
    kp: usize,
    kq: usize,
    w: *const i8,
    bstride: usize,
    off: &[__m512i; NB],
) -> [[__m512i; NB]; PANEL_MR] {
    let mut acc = [*off; PANEL_MR];
    for q in 0..kq {
        // SAFETY: line q of each of the NB blocks.
        let wv: [__m512i; NB] =
            core::array::from_fn(|b| unsafe { _mm512_loadu_si512(w.add(b * bstride + q * LINE).cast()) });
        for (r, row) in acc.iter_mut().enumerate() {
            // SAFETY: `r · kp + 4q + 4 ≤ 6 · kp` bytes.
            let x = _mm512_set1_epi32(unsafe { core::ptr::read_unaligned(a.add(r * kp + q * PACK_KR).cast::<i32>()) });
            for (s, &wb) in row.iter_mut().zip(&wv) {
                *s = _mm512_dpbusd_epi32(*s, x, wb);
            }
        }
    }
    acc
}

/// Requantizes and stores the `NB` blocks from block `b0` of `n` (≤ 6) pixels' sums at
/// `out + r · out_c`.
///
/// # Safety
/// AVX-512 VNNI; `out + r · out_c` valid for the channels `16 · b0 ..` up to `out_c` for `r < n`.
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
#[allow(clippy::too_many_arguments)]
#[inline]
unsafe fn store_tile<const NB: usize>(
    acc: &[[__m512i; NB]; PANEL_MR],
    n: usize,
    epi: &[Epilogue16; NB],
    b0: usize,
    out_c: usize,
    (z_out, lo, hi): (__m512i, __m512i, __m512i),
    out: *mut i8,
) {
    for (r, sums) in acc.iter().enumerate().take(n) {
        for (b, (&s, e)) in sums.iter().zip(epi).enumerate() {
            let first = (b0 + b) * PACK_NR;
            let width = PACK_NR.min(out_c - first);
            let codes = e.apply(s, z_out, lo, hi);
            let mask = u16::MAX >> (PACK_NR - width);
            // SAFETY: `width` bytes at channel `first` of pixel r (the contract).
            unsafe { _mm512_mask_cvtsepi32_storeu_epi8(out.add(r * out_c + first).cast(), mask, codes) };
        }
    }
}

/// `NB` blocks from block `b0` over the panel's tiles.
///
/// # Safety
/// The contract of [`conv_vnni`] for the panel's `n` pixels at `out`; blocks `b0..b0 + NB` exist.
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
#[allow(clippy::too_many_arguments)]
unsafe fn blocks<const NB: usize>(
    params: &PackedConv2dParams<'_>,
    layout: &PackedLayout,
    panel: *const u8,
    n: usize,
    b0: usize,
    cached: &[__m512i],
    zlh: (__m512i, __m512i, __m512i),
    out: *mut i8,
) {
    let (kp, kq, out_c) = (layout.k_padded(), layout.k_groups(), layout.out_c);
    // SAFETY: blocks b0.. exist (the contract).
    let off: [__m512i; NB] = core::array::from_fn(|b| match cached.get(b0 + b) {
        Some(&o) => o,
        None => unsafe { block_offsets(params, layout, b0 + b) },
    });
    // SAFETY: b0 + b < blocks, so its first channel < out_c.
    let epi: [Epilogue16; NB] =
        core::array::from_fn(|b| unsafe { Epilogue16::load(params, (b0 + b) * PACK_NR, out_c) });
    // SAFETY: block b0's lines are inside the checked weights.
    let w = unsafe { params.weights.as_ptr().add(b0 * kq * LINE) };
    for t in 0..n.div_ceil(PANEL_MR) {
        // SAFETY: rows t·6..t·6 + 6 of the panel; NB blocks of kq lines from w.
        let acc = unsafe { tile::<NB>(panel.add(t * PANEL_MR * kp), kp, kq, w, kq * LINE, &off) };
        let rows = (n - t * PANEL_MR).min(PANEL_MR);
        // SAFETY: pixels t·6 .. t·6 + rows of the panel's output.
        unsafe { store_tile::<NB>(&acc, rows, &epi, b0, out_c, zlh, out.add(t * PANEL_MR * out_c)) };
    }
}

/// # Safety
/// AVX-512 VNNI, and every length checked by `check_packed` with the scratch of `conv2d_bytes`.
#[target_feature(enable = "avx512f,avx512bw,avx512vnni,avx2")]
unsafe fn conv_vnni(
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
    let (kp, nblocks) = (layout.k_padded(), layout.blocks());
    let panel_px = panel_pixels(kp);
    // conv2d_bytes = panel_px · kp · 2 + 32 ≥ panel_px · kp: the u8 panel fits (read by 4-byte
    // broadcasts, so unaligned).
    let panel = scratch.as_mut_ptr();
    // A padded tap holds z_in + 128, which the offsets cancel.
    let pad = (params.input_zero_point as u8) ^ 0x80;
    let zlh = (
        _mm512_set1_epi64(params.output_zero_point as i64),
        _mm512_set1_epi64(params.range.lo as i64),
        _mm512_set1_epi64(params.range.hi as i64),
    );
    let mut cache = [_mm512_setzero_si512(); CACHED_BLOCKS];
    let cached = nblocks.min(CACHED_BLOCKS);
    for (b, o) in cache.iter_mut().enumerate().take(cached) {
        // SAFETY: b < blocks.
        *o = unsafe { block_offsets(params, &layout, b) };
    }
    let mut p0 = pixels.start;
    while p0 < pixels.end {
        let n = panel_px.min(pixels.end - p0);
        let rows = n.div_ceil(PANEL_MR) * PANEL_MR;
        // SAFETY: rows ≤ panel_px rows of kp bytes inside the scratch.
        unsafe {
            fill_panel_by(
                shape,
                out_w,
                input,
                (p0, n, rows, kp),
                panel,
                pad,
                // SAFETY: AVX-512BW (this function's), `in_c` codes at `src` and `dst`.
                |src, dst, len| flip_sign(src, dst, len),
            )
        };
        // SAFETY: pixel p0 of the part: `n · out_c` codes from here (checked output length).
        let out = unsafe { output.as_mut_ptr().add((p0 - pixels.start) * shape.out_c) };
        let mut b0 = 0;
        while b0 < nblocks {
            let nb = (nblocks - b0).min(NB_MAX);
            // SAFETY: blocks b0..b0 + nb exist; the panel holds n pixels.
            unsafe {
                match nb {
                    4 => blocks::<4>(params, &layout, panel, n, b0, &cache[..cached], zlh, out),
                    3 => blocks::<3>(params, &layout, panel, n, b0, &cache[..cached], zlh, out),
                    2 => blocks::<2>(params, &layout, panel, n, b0, &cache[..cached], zlh, out),
                    _ => blocks::<1>(params, &layout, panel, n, b0, &cache[..cached], zlh, out),
                }
            }
            b0 += nb;
        }
        p0 += n;
    }
}

// SAFETY: the trait's contract; `self` proves AVX-512 VNNI (and AVX2).
impl Conv2dLoops for Avx512Vnni {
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
        unsafe { conv_vnni(shape, params, input, out_w, pixels, output, scratch) }
    }
}
