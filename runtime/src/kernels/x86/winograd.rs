//! AVX2 exact Winograd: the inner loops of
//! [`Conv2dLoops::conv2d_winograd`](crate::kernels::conv2d::Conv2dLoops::conv2d_winograd)
//! (`F(2×2, 3×3)`, its transforms here) and
//! [`Conv2dLoops::conv2d_winograd_1d`](crate::kernels::conv2d::Conv2dLoops::conv2d_winograd_1d)
//! (`F(4, 5)` for 1×5 and 5×1, its transforms in `winograd1d.rs`), one loop structure for both,
//! bit-identical to the direct kernel (the proofs are in
//! [`reference::winograd`](crate::kernels::reference::winograd) and
//! [`reference::winograd1d`](crate::kernels::reference::winograd1d)).
//!
//! # Loop structure
//!
//! A part's output tiles (4 pixels: 2×2, 1×4 or 4×1; the rows of tiles that hold its pixels,
//! flattened) go in blocks of 6 tiles, the GEMM tile's rows:
//! 1. **input transform** of each tile, 16 channels per step in i16 lanes (`V = Bᵀ x̃ B`: adds and
//!    subtracts only, `|V| ≤ 512`; `F(4, 5)`: `V = B' x̃`, `|V| ≤ 12800`), into a panel of
//!    `points` positions × 6 tiles × `k_padded` i16;
//! 2. for each block of 8 output channels, **one GEMM per position** (16, or 8) of the `6x8`
//!    `vpmaddwd` tile ([`tile_6x8`], shared with the direct kernel) against the position's
//!    transformed weights, into `points` × 6 sums of 8 channels in the scratch;
//! 3. **output transform** (i32, wrapping as the proofs allow; `Aᵀ M A >> 2`, or
//!    `(Aᵀ diag(e) M) · 45⁻¹ >> 4`), the direct kernel's epilogue with the Winograd bias `b̂`, and
//!    the pixels of the tile that lie inside the part.
//!
//! Per 4 input channels and 6 tiles (24 output pixels) the GEMM step is the direct kernel's per
//! 4 taps and 6 pixels (2 weight loads, 6 broadcasts, 12 `vpmaddwd`), 16 times instead of the
//! direct kernel's 36 (9 taps × 4 pixel groups): 2.25x fewer multiplications; `F(4, 5)`: 8 times
//! instead of 20 (5 taps × 4 pixel groups), 2.5x.

use core::arch::x86_64::*;
use core::ops::Range;

use super::conv_tile::{narrow8, tile_6x8, Epilogue};
use crate::kernels::conv2d::{winograd_regions, WinogradTiles};
use crate::kernels::reference::winograd::{
    WinogradConv2dParams, WinogradLayout, WinogradVariant, WINOGRAD_KR, WINOGRAD_MAX_POINTS, WINOGRAD_NR,
    WINOGRAD_SHIFT,
};
use crate::kernels::reference::PackedConv2dParams;
use crate::kernels::scratch::WINOGRAD_BLOCK_TILES;
use crate::kernels::Conv2dShape;

/// Tiles per block.
const MR: usize = WINOGRAD_BLOCK_TILES;
/// Channels per input-transform step (i16 lanes of a ymm).
pub(super) const LANES: usize = 16;

/// `(a + b, a − b)` in i16 lanes.
#[target_feature(enable = "avx2")]
fn bt_row(d: [__m256i; 4]) -> [__m256i; 4] {
    [
        _mm256_sub_epi16(d[0], d[2]),
        _mm256_add_epi16(d[1], d[2]),
        _mm256_sub_epi16(d[2], d[1]),
        _mm256_sub_epi16(d[1], d[3]),
    ]
}

/// 16 channels (`c0..c0 + 16`, lanes past `in_c` zero) of the input tile of `variant` at tile
/// `(ty, tx)`, row-major (`d[row · cols + col]`, the variant's
/// [`input_tile`](WinogradVariant::input_tile) `(rows, cols)`): raw codes, the zero point `z`
/// where the tap is padding.
///
/// # Safety
/// AVX2; `input` is the checked input of `shape`.
#[target_feature(enable = "avx2")]
unsafe fn load_tile(
    shape: &Conv2dShape,
    variant: WinogradVariant,
    z: __m256i,
    input: &[i8],
    (ty, tx): (usize, usize),
    c0: usize,
) -> [__m256i; 16] {
    let &Conv2dShape {
        in_h,
        in_w,
        in_c,
        padding,
        ..
    } = shape;
    let ((th, tw), (rows, cols)) = (variant.tile(), variant.input_tile());
    let n = (in_c - c0).min(LANES);
    let iota = _mm256_setr_epi16(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
    let live = _mm256_cmpgt_epi16(_mm256_set1_epi16(n as i16), iota);
    let pad = _mm256_and_si256(z, live);
    let mut d = [pad; 16];
    for (k, v) in d.iter_mut().enumerate().take(rows * cols) {
        let (py, px) = (th * ty + k / cols, tw * tx + k % cols);
        if py < padding.top || py - padding.top >= in_h || px < padding.left || px - padding.left >= in_w {
            continue;
        }
        let at = ((py - padding.top) * in_w + px - padding.left) * in_c + c0;
        *v = if n == LANES {
            // SAFETY: `at + 16 ≤ (pixel + 1) · in_c` inside the checked input.
            _mm256_cvtepi8_epi16(unsafe { _mm_loadu_si128(input.as_ptr().add(at).cast()) })
        } else {
            let mut buf = [0i8; LANES];
            buf[..n].copy_from_slice(&input[at..at + n]);
            // SAFETY: 16 bytes of `buf`.
            _mm256_cvtepi8_epi16(unsafe { _mm_loadu_si128(buf.as_ptr().cast()) })
        };
    }
    d
}

/// `V = Bᵀ x̃ B` of one 4×4 input tile (`d[4 a + b]`), positions in row-major order.
#[target_feature(enable = "avx2")]
fn transform_2x2(d: &[__m256i; 16]) -> [__m256i; WINOGRAD_MAX_POINTS] {
    // Rows: Bᵀ d (per column b), then columns: (Bᵀ d) B.
    let mut rows = [[_mm256_setzero_si256(); 4]; 4];
    for b in 0..4 {
        let col = bt_row([d[b], d[4 + b], d[8 + b], d[12 + b]]);
        for i in 0..4 {
            rows[i][b] = col[i];
        }
    }
    let mut v = [_mm256_setzero_si256(); WINOGRAD_MAX_POINTS];
    for (i, row) in rows.iter().enumerate() {
        v[4 * i..4 * i + 4].copy_from_slice(&bt_row(*row));
    }
    v
}

/// Writes the transformed input of `variant`'s tile at `tile` into row `r` of the position
/// panels (`panel[(p · MR + r) · kp ..][..kp]`).
///
/// # Safety
/// AVX2; `panel` valid for `points · MR · kp` i16, `r < MR`, `kp` = `in_c` rounded up to 4.
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
unsafe fn transform_tile(
    shape: &Conv2dShape,
    variant: WinogradVariant,
    z: __m256i,
    input: &[i8],
    tile: (usize, usize),
    panel: *mut i16,
    r: usize,
    kp: usize,
) {
    let mut c0 = 0;
    while c0 < kp {
        // SAFETY: c0 < kp ≤ in_c + 3 and c0 is a multiple of 16, so c0 < in_c.
        let d = unsafe { load_tile(shape, variant, z, input, tile, c0) };
        let v = match variant {
            WinogradVariant::F2x2K3x3 => transform_2x2(&d),
            WinogradVariant::Row | WinogradVariant::Col => super::winograd1d::transform_input(&d),
        };
        let width = (kp - c0).min(LANES);
        for (p, &v) in v.iter().enumerate().take(variant.points()) {
            // SAFETY: position p, row r: `(p · MR + r) · kp + c0 + width ≤ points · MR · kp`.
            let dst = unsafe { panel.add((p * MR + r) * kp + c0) };
            if width == LANES {
                // SAFETY: as above.
                unsafe { _mm256_storeu_si256(dst.cast(), v) };
            } else {
                let mut buf = [0i16; LANES];
                // SAFETY: 32 bytes of `buf`; `width` i16 of `dst` (as above).
                unsafe {
                    _mm256_storeu_si256(buf.as_mut_ptr().cast(), v);
                    core::ptr::copy_nonoverlapping(buf.as_ptr(), dst, width);
                }
            }
        }
        c0 += LANES;
    }
}

/// `Aᵀ M A` of one tile's 16 sums (8 channels each, `m[p · MR]` for position p), shifted right
/// by 2: the tile's 4 direct sums `[y00, y01, y10, y11]` without the bias.
///
/// # Safety
/// AVX2; `m` valid for `16 · MR` registers.
#[target_feature(enable = "avx2")]
unsafe fn output_2x2(m: *const __m256i) -> [__m256i; 4] {
    // SAFETY: positions 0..16 at stride MR.
    let at = |p: usize| unsafe { _mm256_load_si256(m.add(p * MR)) };
    let (mut q0, mut q1) = ([_mm256_setzero_si256(); 4], [_mm256_setzero_si256(); 4]);
    for (j, (a, b)) in q0.iter_mut().zip(q1.iter_mut()).enumerate() {
        let (m0, m1, m2, m3) = (at(j), at(4 + j), at(8 + j), at(12 + j));
        *a = _mm256_add_epi32(_mm256_add_epi32(m0, m1), m2);
        *b = _mm256_sub_epi32(_mm256_sub_epi32(m1, m2), m3);
    }
    let row = |v: [__m256i; 4]| {
        [
            _mm256_srai_epi32::<{ WINOGRAD_SHIFT as i32 }>(_mm256_add_epi32(_mm256_add_epi32(v[0], v[1]), v[2])),
            _mm256_srai_epi32::<{ WINOGRAD_SHIFT as i32 }>(_mm256_sub_epi32(_mm256_sub_epi32(v[1], v[2]), v[3])),
        ]
    };
    let (a, b) = (row(q0), row(q1));
    [a[0], a[1], b[0], b[1]]
}

/// # Safety
/// AVX2, and every length checked by `check_winograd` with the scratch of
/// `conv2d_winograd_bytes` (the shape has a [`WinogradVariant`]).
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn conv_winograd_avx2(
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
    let Some(variant) = WinogradVariant::of(shape) else {
        return;
    };
    let layout = WinogradLayout::of(shape);
    let (kp, kq, blocks, out_c) = (layout.k_padded(), layout.k_groups(), layout.blocks(), shape.out_c);
    let points = layout.points;
    // SAFETY: the scratch of `conv2d_winograd_bytes` ≥ `winograd_loops_bytes`, kp and the
    // variant's points checked by the driver.
    let (panel, sums) = unsafe { winograd_regions(scratch, kp, points) };
    let sums = sums.cast::<__m256i>();
    let epi_params = PackedConv2dParams {
        bias: params.bias,
        ..params.direct
    };
    let z = _mm256_set1_epi16(params.direct.input_zero_point as i16);
    let z_out = _mm256_set1_epi64x(params.direct.output_zero_point as i64);
    let lo = _mm256_set1_epi64x(params.direct.range.lo as i64);
    let hi = _mm256_set1_epi64x(params.direct.range.hi as i64);
    let tiles = WinogradTiles::of(shape, out_w, &pixels);
    let line = WINOGRAD_NR * WINOGRAD_KR;
    let mut t0 = 0;
    while t0 < tiles.count {
        let n = MR.min(tiles.count - t0);
        let tile_of = |r: usize| tiles.tile(t0 + r);
        for r in 0..MR {
            if r < n {
                // SAFETY: r < MR rows of the panel.
                unsafe { transform_tile(shape, variant, z, input, tile_of(r), panel, r, kp) };
            } else {
                for p in 0..points {
                    // SAFETY: row r of position p.
                    unsafe { core::ptr::write_bytes(panel.add((p * MR + r) * kp), 0, kp) };
                }
            }
        }
        for g in 0..blocks {
            let first = g * WINOGRAD_NR;
            let width = WINOGRAD_NR.min(out_c - first);
            for p in 0..points {
                // SAFETY: position p, block g: kq lines of 32 i16 inside the checked weights.
                let w = unsafe { params.weights.as_ptr().add((p * blocks + g) * kq * line) };
                let weights = |q: usize| {
                    // SAFETY: q < kq lines of 64 bytes.
                    unsafe {
                        let wq = w.add(q * line);
                        (_mm256_loadu_si256(wq.cast()), _mm256_loadu_si256(wq.add(16).cast()))
                    }
                };
                // SAFETY: rows p · MR .. p · MR + 6 of the panel.
                let acc = unsafe { tile_6x8(panel.add(p * MR * kp), kp, kq, weights) };
                for (r, a) in acc.into_iter().enumerate() {
                    // SAFETY: sums[p · MR + r] inside the region.
                    unsafe { _mm256_store_si256(sums.add(p * MR + r), a) };
                }
            }
            // SAFETY: AVX2; first < out_c.
            let epi = unsafe { Epilogue::load(&epi_params, first, out_c) };
            for r in 0..n {
                let tile = tile_of(r);
                // SAFETY: the `points` sums of tile r.
                let y = unsafe {
                    match variant {
                        WinogradVariant::F2x2K3x3 => output_2x2(sums.add(r)),
                        WinogradVariant::Row | WinogradVariant::Col => super::winograd1d::output(sums.add(r), MR),
                    }
                };
                for (k, &s) in y.iter().enumerate() {
                    let Some(row) = tiles.row(tile, k) else {
                        continue;
                    };
                    let codes = narrow8(epi.apply(s, z_out, lo, hi)).to_le_bytes();
                    let at = row * out_c + first;
                    for (o, &c) in output[at..at + width].iter_mut().zip(&codes) {
                        *o = c as i8;
                    }
                }
            }
        }
        t0 += n;
    }
}
