//! The dot-product path's attention kernels on `sdot`: `Q Kᵀ` of the CTA matrix and of the window
//! tiles (the `AttentionLoops` of the [`Dotprod`] token, under the shared drivers of
//! [`crate::kernels::attention`]), and the CTA `A · V` (its own driver), bit-identical to
//! [`attention_matrix_s8_rows`](crate::kernels::reference::attention::attention_matrix_s8_rows),
//! [`window_attention_s8_rows`](crate::kernels::reference::attention::window_attention_s8_rows) and
//! [`attention_apply_s8_rows`](crate::kernels::reference::attention::attention_apply_s8_rows):
//! the same checks in the same order, the scratch the plan reserves on every target (carved in
//! this path's own regions inside the same bytes) and the same bytes. The softmax, the window
//! tiles' bias, mask and `P · V`, and the requantizing epilogues are the NEON ones
//! ([`super::attention`]).
//!
//! # `Q Kᵀ` (`Dotprod::pack_cols`, `matrix_rows`, `window_tile`)
//!
//! The raw int8 codes are multiplied (`sdot`, 4 int8 products summed into each i32 lane):
//! `Σ_c (q_c − z_q)(k_c − z_k) = Σ q_c k_c − z_k Σ q_c − z_q Σ k_c + d z_q z_k`, the three
//! correction terms folded into the accumulators' initial values (per key column
//! `d z_q z_k − z_q Σ_c k_c`, per query row `− z_k Σ_c q_c`; the window's q and k share one zero
//! point). All in wrapping i32: the result is the exact sum mod 2^32, and the exact sum lies in
//! the i32 range (`d · 255² ≤ i32::MAX`), so it is the exact sum. `K` is packed by `pack_cols`
//! into the shared drivers' i16 K region, read as words: the `N₈` key code sums, then the keys as
//! `[col block of 8][k / 4][8 cols][4]` int8 words (zero-padded `k`, which adds 0 to the raw
//! sums; 8 keys of a multiple of 8 codes by `trn1`/`trn2` of 32-bit lanes). It fits for `d ≥ 3`
//! (`⌈d/2⌉ N₈` words hold `(1 + ⌈d/4⌉) N₈`); fewer channels, or a region not starting on a word,
//! keep NEON's i16 layout and kernels, decided by `holds_key_words` alike at packing and use. The
//! query rows of a tile go to the X region as words. A tile is 6 rows × 8 columns: 12
//! accumulators, 6 `X` registers (16 `k` each) and 2 `Y` registers; per 4 `k`, 2 `Y` loads and
//! 12 `sdot` by element: 62 instructions per 768 MACs (12.4 MACs per instruction). The network's
//! window heads have 8 channels, so there the tile's set-up and stores weigh as much as its
//! products (docs/performance.md).
//!
//! # `A · V` ([`attention_apply_s8_rows_dotprod`])
//!
//! `A` holds probabilities `p ∈ [0, 65535]` (u16), which `sdot` cannot take whole: each is split
//! into its bytes, `p = 256 h + l`, and both are centred to int8, `h' = h − 128`, `l' = l − 128`
//! (one `eor` of 0x80 after the `ld2` that de-interleaves them), so
//! `p = 256 h' + l' + 32896`. `V` enters as its raw int8 codes `v`; with `S = Σ_m p_m` (the row's
//! sum),
//!
//! `Σ_m p_m (v_m − z_v) = 256 · Σ_m h'_m v_m + Σ_m l'_m v_m + 32896 · Σ_m v_m − z_v · S`.
//!
//! Per tile the first pass of `sdot`s gives `H = Σ h' v` from zero, the accumulators are shifted
//! left by 8 and get the column constant `32896 · Σ_m v_m` and the row term `− z_v S`, and the
//! second pass adds `L = Σ l' v`. Every step is a ring operation modulo 2^32 (`sdot` products are
//! exact and its additions wrap, a left shift by 8 is multiplication by 256), so the result is the
//! true sum modulo 2^32; the reference's row-sum check (made before any output) puts the true sum
//! in the i32 range, so it is the true sum. `V` is packed as `[col block of 8][m / 4][8 cols][4]`
//! int8 words (`st4` of 4 token rows; zero past `N` and past `C`, which adds 0), the two byte
//! planes of a tile of `A` rows as int8 words of 4 tokens. The tile is `dot_tile`'s 6 × 8 twice:
//! 2 × 62 instructions per 768 products of `p · v` (6.2 per instruction against the i16 loops'
//! 3.5).
//!
//! # Scratch
//!
//! The regions of the packed layouts ([`crate::kernels::scratch`]): `Q Kᵀ` uses the shared
//! drivers' regions as words (above); `A · V` carves `V` words (`⌈N/4⌉ · C₈`), the column constants (`C₈`) and the two planes of
//! one tile (`2 · MR · ⌈N/4⌉` words) from the bytes of the three AVX2 regions. They fit from
//! `N = 8` on: `4⌈N/4⌉ ≤ N + 3` and `2⌈N/2⌉ ≥ N`, so this layout needs at most
//! `(N + 3)(C₈ + 2 MR)` bytes where the AVX2 one reserves `N (C₈ + 2 MR)`, and `3 C₈ + 6 MR ≤ N C₈`
//! for `N ≥ 8` (`C₈ ≥ 8`, `MR = 6`); each region's alignment slack is reserved in both. Smaller
//! maps run the NEON kernel (same bytes). Nothing allocates.

use core::arch::aarch64::*;
use core::arch::asm;
use core::ops::Range;

use super::attention::{matrix_softmax_rows, window_tile, window_tile_from_logits, Requant, Scale, NR};
use super::Dotprod;
use crate::kernels::attention::{AttentionLoops, Query, WindowCtx, WindowScratch};
use crate::kernels::reference::attention::{
    check_attention_apply, AttentionApplyParams, AttentionMatrixParams, AttentionShape, WindowAttentionParams,
};
use crate::kernels::scratch::{attention_apply_packed_bytes, ApplyLayout, Carver, MatrixLayout, MR};
use crate::kernels::KernelError;

// ---------------------------------------------------------------------------------------------
// The dot-product tile

/// `$run!(R)` for the tile height `R = $mr` (1 to 5; 6 for anything larger).
macro_rules! by_rows {
    ($mr:expr, $run:ident) => {
        match $mr {
            1 => $run!(1),
            2 => $run!(2),
            3 => $run!(3),
            4 => $run!(4),
            5 => $run!(5),
            _ => $run!(6),
        }
    };
}

/// Stores the 8 sums of each tile row `r` at `out[r · stride..][..8]`.
#[target_feature(enable = "neon")]
fn store_rows(acc: &[[int32x4_t; 2]], out: &mut [i32], stride: usize) {
    for (r, a) in acc.iter().enumerate() {
        let o = &mut out[r * stride..][..NR];
        // SAFETY: `o` holds 8 i32s.
        unsafe {
            vst1q_s32(o.as_mut_ptr(), a[0]);
            vst1q_s32(o.as_mut_ptr().add(4), a[1]);
        }
    }
}

/// `acc += Σ_{i<4} a[4·lane + i] · b[4·lane' + i]` per 32-bit lane (`sdot` by element `$l` of `b`).
macro_rules! sdot_lane {
    ($acc:expr, $a:expr, $b:expr, $l:literal) => {{
        let mut acc: int32x4_t = $acc;
        // SAFETY: `sdot` only reads and writes these registers; the enclosing function enables
        // `dotprod`, and holding a `Dotprod` token proves the CPU has it.
        unsafe {
            asm!(
                concat!("sdot {acc:v}.4s, {a:v}.16b, {b:v}.4b[", stringify!($l), "]"),
                acc = inout(vreg) acc,
                a = in(vreg) $a,
                b = in(vreg) $b,
                options(pure, nomem, nostack)
            )
        };
        acc
    }};
}

/// One dot-product tile: `acc[r] = init[r] + Σ_{g < groups} sdot(y[g][0..8], x_r[g])` for `r < R`
/// (`x`, `y` int8 words of 4 `k`; `y` packed `[g][8 cols]`).
///
/// # Safety
///
/// NEON and the dot product are available; `x + r · x_stride + g` (words) is readable for `r < R`,
/// `g < groups`, and `y + 8g + 7` for `g < groups`.
#[target_feature(enable = "neon,dotprod")]
#[inline]
unsafe fn dot_tile<const R: usize>(
    x: *const i32,
    x_stride: usize,
    y: *const i32,
    groups: usize,
    init: [[int32x4_t; 2]; R],
) -> [[int32x4_t; 2]; R] {
    let mut acc = init;
    let mut yp = y;
    let mut g = 0;
    while g + 4 <= groups {
        let mut xs = [vdupq_n_s32(0); R];
        for (r, xr) in xs.iter_mut().enumerate() {
            // SAFETY: x_r[g .. g + 4] is readable by the contract.
            *xr = unsafe { vld1q_s32(x.add(r * x_stride + g)) };
        }
        macro_rules! step {
            ($l:literal) => {{
                // SAFETY: y[g + $l][0..8] is readable by the contract.
                let (y0, y1) = unsafe { (vld1q_s32(yp.add(8 * $l)), vld1q_s32(yp.add(8 * $l + 4))) };
                for (a, &xr) in acc.iter_mut().zip(&xs) {
                    a[0] = sdot_lane!(a[0], y0, xr, $l);
                    a[1] = sdot_lane!(a[1], y1, xr, $l);
                }
            }};
        }
        step!(0);
        step!(1);
        step!(2);
        step!(3);
        yp = yp.wrapping_add(32);
        g += 4;
    }
    while g < groups {
        // SAFETY: y[g][0..8] and x_r[g] are readable by the contract.
        let (y0, y1) = unsafe { (vld1q_s32(yp), vld1q_s32(yp.add(4))) };
        for (r, a) in acc.iter_mut().enumerate() {
            // SAFETY: as above.
            let xr = vdupq_n_s32(unsafe { *x.add(r * x_stride + g) });
            a[0] = sdot_lane!(a[0], y0, xr, 0);
            a[1] = sdot_lane!(a[1], y1, xr, 0);
        }
        yp = yp.wrapping_add(8);
        g += 1;
    }
    acc
}

/// Four int8 codes (zero past the end of `s`) as one little-endian word.
fn word(s: &[i8], g: usize) -> i32 {
    let b = |i: usize| s.get(4 * g + i).map_or(0, |&x| x as u8);
    i32::from_le_bytes([b(0), b(1), b(2), b(3)])
}

// ---------------------------------------------------------------------------------------------
// `Q Kᵀ` on `sdot`: the CTA matrix and the window tiles

/// Whether the shared drivers' i16 K region (`kpack`: `2 · ⌈kdim/2⌉ · cols8` i16, starting at
/// `start`, `len` i16) holds the int8-word layout of the `Q Kᵀ` right operand: `cols8` key sums,
/// then `⌈kdim/4⌉ · cols8` packed words. Not for fewer than 3 channels (they do not fit) or a
/// region that does not start on a word. [`Dotprod::pack_cols`] and its consumers ask this of the
/// same slice, so they agree on the layout; `false` means the NEON i16 layout and kernels.
fn holds_key_words(start: usize, len: usize, kdim: usize, cols8: usize) -> bool {
    kdim >= 3
        && start & 3 == 0
        && cols8
            .checked_mul(1 + kdim.div_ceil(4))
            .is_some_and(|need| need <= len / 2)
}

/// The key sums and packed words of a K region packed by [`Dotprod::pack_cols`], where
/// [`holds_key_words`].
fn key_words(kpack: &[i16], kdim: usize, cols8: usize) -> Option<(&[i32], &[i32])> {
    if !holds_key_words(kpack.as_ptr().addr(), kpack.len(), kdim, cols8) {
        return None;
    }
    // SAFETY: the region starts on a word and holds `cols8 · (1 + ⌈kdim/4⌉)` words (checked);
    // every bit pattern is a valid i32.
    let all = unsafe { core::slice::from_raw_parts(kpack.as_ptr().cast::<i32>(), kpack.len() / 2) };
    let (sums, words) = all.split_at(cols8);
    Some((sums, &words[..kdim.div_ceil(4) * cols8]))
}

/// [`key_words`] for packing.
fn key_words_mut(kpack: &mut [i16], kdim: usize, cols8: usize) -> Option<(&mut [i32], &mut [i32])> {
    if !holds_key_words(kpack.as_ptr().addr(), kpack.len(), kdim, cols8) {
        return None;
    }
    // SAFETY: as in `key_words`; `kpack` is borrowed mutably for the result.
    let all = unsafe { core::slice::from_raw_parts_mut(kpack.as_mut_ptr().cast::<i32>(), kpack.len() / 2) };
    let (sums, words) = all.split_at_mut(cols8);
    Some((sums, &mut words[..kdim.div_ceil(4) * cols8]))
}

/// The query rows of one tile as int8 words (`dw` per row, zero past the channels) at the start
/// of `xrows` (`2 · ⌈d/2⌉ · MR` i16 ≥ `MR · dw` words plus one i16 of misalignment for `d ≥ 3`),
/// returning the words and each row's code sum `Σ_c q_r[c]`.
fn query_words<'x, 's>(
    xrows: &'x mut [i16],
    dw: usize,
    rows: impl Iterator<Item = &'s [i8]>,
) -> (&'x [i32], [i32; MR]) {
    // SAFETY: every bit pattern is a valid i32 and an i16 pair.
    let (_, xw, _) = unsafe { xrows.align_to_mut::<i32>() };
    let xw = &mut xw[..MR * dw];
    let mut sums = [0i32; MR];
    for ((src, sum), dst) in rows.zip(&mut sums).zip(xw.chunks_exact_mut(dw)) {
        *sum = code_sum(src);
        words_into(src, dst, 1);
    }
    (xw, sums)
}

/// Eight keys of `8 m` codes each as the words of one column block (`block[8 g + jj]` = word `g`
/// of key `jj`, [`key_words`]) and their code sums: per 8 codes (2 words) of the keys, four
/// `trn1`/`trn2` pairs of 32-bit lanes give the two 8-word lines; one `saddlv` per key and 8 codes.
///
/// # Safety
/// NEON is available; every key holds the same multiple of 8 codes, `block` `2 · len` words.
#[target_feature(enable = "neon")]
unsafe fn key_block_words(keys: [&[i8]; NR], sums: &mut [i32], block: &mut [i32]) {
    let kdim = keys[0].len();
    // SAFETY (loads): 8 codes at 8c of each key (kdim is a multiple of 8).
    let load = |jj: usize, c: usize| unsafe { vld1_s8(keys[jj][8 * c..][..8].as_ptr()) };
    let sums = &mut sums[..NR];
    sums.fill(0);
    for c in 0..kdim / 8 {
        let codes: [int8x8_t; NR] = core::array::from_fn(|jj| load(jj, c));
        for (sum, &x) in sums.iter_mut().zip(&codes) {
            *sum += vaddlv_s8(x) as i32;
        }
        let v = codes.map(|x| vreinterpret_s32_s8(x));
        // [word 2c of keys 2p, 2p + 1] and [word 2c + 1 of them].
        let lo: [int32x2_t; 4] = core::array::from_fn(|p| vtrn1_s32(v[2 * p], v[2 * p + 1]));
        let hi: [int32x2_t; 4] = core::array::from_fn(|p| vtrn2_s32(v[2 * p], v[2 * p + 1]));
        for (g, parts) in [(2 * c, lo), (2 * c + 1, hi)] {
            let at = &mut block[NR * g..][..NR];
            // SAFETY: `at` holds 8 i32s.
            unsafe {
                vst1q_s32(at.as_mut_ptr(), vcombine_s32(parts[0], parts[1]));
                vst1q_s32(at.as_mut_ptr().add(4), vcombine_s32(parts[2], parts[3]));
            }
        }
    }
}

/// `Σ_i src[i]`.
#[inline]
fn code_sum(src: &[i8]) -> i32 {
    src.iter().map(|&x| x as i32).sum()
}

/// The codes of `src` as `⌈len/4⌉` int8 words (zero past the end) at `dst[0]`, `dst[stride]`, ...
#[inline]
fn words_into(src: &[i8], dst: &mut [i32], stride: usize) {
    let mut slots = dst.iter_mut().step_by(stride);
    let full = src.chunks_exact(4);
    let tail = full.remainder();
    // `full` first: a zip pulls from its first iterator before the second, so no slot is skipped
    // when the chunks run out.
    for (c, o) in full.zip(&mut slots) {
        *o = i32::from_le_bytes([c[0] as u8, c[1] as u8, c[2] as u8, c[3] as u8]);
    }
    if !tail.is_empty() {
        if let Some(o) = slots.next() {
            *o = word(tail, 0);
        }
    }
}

/// The raw logits `Σ_c (q_c − z_q)(k_c − z_k)` of the first `mr` rows of `xw` (query words and
/// their sums `qsum`) against the `n8` key columns (`ksum`, `kw`: [`key_words`]) into `logits`
/// (row stride `n8`): `sdot` of the raw codes from the corrections `d z_q z_k − z_q Σ k_j −
/// z_k Σ q_r` (module documentation).
///
/// # Safety
///
/// NEON and the dot product are available; `xw` holds `mr · dw` words, `kw` `dw · n8`, `ksum` and
/// the rows of `logits` `n8` entries; `1 ≤ mr ≤ MR`.
#[target_feature(enable = "neon,dotprod")]
#[inline]
unsafe fn logits_dotprod(
    (xw, qsum, mr): (&[i32], &[i32; MR], usize),
    (ksum, kw): (&[i32], &[i32]),
    (d, dw, n8): (usize, usize, usize),
    (zq, zk): (i32, i32),
    logits: &mut [i32],
) {
    let base = vdupq_n_s32((d as i32).wrapping_mul(zq).wrapping_mul(zk));
    let rowc = qsum.map(|s| zk.wrapping_mul(s));
    let (xw, kw, ksum) = (&xw[..mr * dw], &kw[..dw * n8], &ksum[..n8]);
    let logits = &mut logits[..mr * n8];
    for b in 0..n8 / NR {
        // SAFETY: columns 8b .. 8b + 8 of `ksum` (n8 entries).
        let ks = unsafe {
            [
                vld1q_s32(ksum.as_ptr().add(NR * b)),
                vld1q_s32(ksum.as_ptr().add(NR * b + 4)),
            ]
        };
        // d·zq·zk − zq·Σ_c K[j][c], wrapping.
        let cc = ks.map(|k| vsubq_s32(base, vmulq_n_s32(k, zq)));
        // SAFETY: rows r < mr of `xw` have dw words at r · dw; block b of `kw` is dw × 8 words;
        // rows r < mr of `logits` have n8 entries from column 8b + 8 ≤ n8.
        unsafe {
            logits_tile(
                mr,
                xw.as_ptr(),
                dw,
                kw.as_ptr().add(b * NR * dw),
                (cc, &rowc),
                logits.as_mut_ptr().add(NR * b),
                n8,
            )
        };
    }
}

/// One logits tile of `rows` query rows × 8 key columns: `out[r · out_stride..][..8] = cc −
/// rowc[r] + Σ_g sdot(y[g], x_r[g])` over `dw` groups.
///
/// # Safety
///
/// NEON and the dot product are available; `1 ≤ rows ≤ MR`; `x + r · dw` holds `dw` words and
/// `out + r · out_stride` 8 i32s for `r < rows`; `y` holds `dw · 8` words.
#[target_feature(enable = "neon,dotprod")]
unsafe fn logits_tile(
    rows: usize,
    x: *const i32,
    dw: usize,
    y: *const i32,
    (cc, rowc): ([int32x4_t; 2], &[i32; MR]),
    out: *mut i32,
    out_stride: usize,
) {
    macro_rules! run {
        ($r:literal) => {{
            let init: [[int32x4_t; 2]; $r] = core::array::from_fn(|r| {
                let rc = vdupq_n_s32(rowc[r]);
                [vsubq_s32(cc[0], rc), vsubq_s32(cc[1], rc)]
            });
            // SAFETY: the contract.
            let acc = unsafe { dot_tile::<$r>(x, dw, y, dw, init) };
            for (r, a) in acc.iter().enumerate() {
                // SAFETY: row r < rows of `out` holds 8 i32s.
                unsafe {
                    vst1q_s32(out.add(r * out_stride), a[0]);
                    vst1q_s32(out.add(r * out_stride + 4), a[1]);
                }
            }
        }};
    }
    by_rows!(rows, run);
}

/// [`AttentionLoops::matrix_rows`] with `Q Kᵀ` on `sdot` (`kpack` packed by [`Dotprod::pack_cols`]
/// in words: [`key_words`]).
///
/// # Safety
///
/// NEON and the dot product are available; the arguments passed `check_attention_matrix`; the
/// regions have the sizes of `lay`, `key_words` holds.
#[target_feature(enable = "neon,dotprod")]
#[allow(clippy::too_many_arguments)]
unsafe fn matrix_dotprod(
    shape: &AttentionShape,
    params: &AttentionMatrixParams,
    q: &[i8],
    n: usize,
    rows: Range<usize>,
    a_rows: &mut [u16],
    (ksum, kw): (&[i32], &[i32]),
    xrows: &mut [i16],
    logits: &mut [i32],
    lay: &MatrixLayout,
) {
    let (d, n8) = (shape.channels, lay.n8);
    let dw = d.div_ceil(4);
    let scale = Scale::new(params.logit_multiplier);
    let mut r0 = rows.start;
    while r0 < rows.end {
        let mr = MR.min(rows.end - r0);
        let (xw, qsum) = query_words(xrows, dw, (r0..r0 + mr).map(|r| &q[r * d..][..d]));
        let zp = (params.q_zero_point, params.k_zero_point);
        // SAFETY: the regions' sizes (the caller's contract and `query_words`).
        unsafe { logits_dotprod((xw, &qsum, mr), (ksum, kw), (d, dw, n8), zp, logits) };
        let at = (r0 - rows.start) * n;
        matrix_softmax_rows(logits, n8, n, &scale, &mut a_rows[at..at + mr * n]);
        r0 += mr;
    }
}

/// [`AttentionLoops::window_tile`] with the logits on `sdot` (`s.kpack` packed by
/// [`Dotprod::pack_cols`] in words), the rest as NEON's.
///
/// # Safety
///
/// As NEON's window tile, and `key_words` holds for `s.kpack`.
#[target_feature(enable = "neon,dotprod")]
unsafe fn window_tile_dotprod(
    ctx: &WindowCtx<'_, (Scale, Requant)>,
    s: &mut WindowScratch<'_>,
    h: usize,
    queries: &[Query],
    masked: bool,
    out_rows: &mut [i8],
) {
    let (e, hd, w, n8) = (ctx.e, ctx.hd, ctx.w, ctx.lay.n8);
    let dw = hd.div_ceil(4);
    let Some(keys) = key_words(s.kpack, hd, n8) else {
        // SAFETY: the caller's contract; `pack_cols` packed the NEON layout (the same test).
        return unsafe { window_tile(ctx, s, h, queries, masked, out_rows) };
    };
    let (qk, pix) = (ctx.qk, &*s.pix);
    let rows = queries
        .iter()
        .map(|q| &qk[pix[q.iy * w + q.ix] * 2 * e + h * hd..][..hd]);
    let (xw, qsum) = query_words(s.xrows, dw, rows);
    // SAFETY: the regions' sizes (the caller's contract and `query_words`); 1 ≤ mr ≤ MR.
    unsafe {
        logits_dotprod(
            (xw, &qsum, queries.len()),
            keys,
            (hd, dw, n8),
            (ctx.zq, ctx.zq),
            s.logits,
        )
    };
    // SAFETY: the caller's contract; the tile's logits are in `s.logits`.
    unsafe { window_tile_from_logits(ctx, s, h, queries, masked, out_rows) };
}

/// Runs `f` with NEON and the dot product enabled (`f` is inlined into this function).
///
/// # Safety
/// NEON and the dot product are available.
#[target_feature(enable = "neon,dotprod")]
unsafe fn dotprod_scope<R>(f: impl FnOnce() -> R) -> R {
    f()
}

// SAFETY (every method): the trait's contract; `self` proves NEON and the dot product for the
// `#[target_feature]` functions called. `pack_cols` and its consumers (`matrix_rows`,
// `window_tile`) choose the word layout by the same test (`holds_key_words`), NEON's otherwise.
impl AttentionLoops for Dotprod {
    type WindowConsts = (Scale, Requant);

    #[inline(always)]
    unsafe fn enabled<R>(self, f: impl FnOnce() -> R) -> R {
        unsafe { dotprod_scope(f) }
    }

    #[inline(always)]
    unsafe fn pack_rows<'s>(
        self,
        dst: &mut [i16],
        kdim: usize,
        cols: usize,
        cols8: usize,
        z: i32,
        row: impl Fn(usize) -> &'s [i8],
    ) {
        unsafe { self.neon().pack_rows(dst, kdim, cols, cols8, z, row) }
    }

    /// The keys' raw codes as int8 words `[col block of 8][kdim / 4][8 cols][4]` (zero past
    /// `kdim` and `cols`) after their code sums (`z` enters at the consumer, which also knows the
    /// query zero point); NEON's i16 layout where [`holds_key_words`] says no.
    #[inline(always)]
    unsafe fn pack_cols<'s>(
        self,
        dst: &mut [i16],
        kdim: usize,
        cols: usize,
        cols8: usize,
        z: i32,
        col: impl Fn(usize) -> &'s [i8],
    ) {
        let Some((sums, words)) = key_words_mut(dst, kdim, cols8) else {
            return unsafe { self.neon().pack_cols(dst, kdim, cols, cols8, z, col) };
        };
        let dw = kdim.div_ceil(4);
        // Word g of key j at words[(j / 8) · 8 dw + 8 g + j % 8]; padding columns are zero.
        words[(cols / NR) * NR * dw..].fill(0);
        sums[cols..].fill(0);
        let mut start = 0;
        if kdim & 7 == 0 {
            for b in 0..cols / NR {
                let keys: [&[i8]; NR] = core::array::from_fn(|jj| &col(NR * b + jj)[..kdim]);
                // SAFETY: `self` proves NEON.
                unsafe {
                    key_block_words(
                        keys,
                        &mut sums[NR * b..NR * b + NR],
                        &mut words[b * NR * dw..][..NR * dw],
                    )
                };
            }
            start = cols / NR * NR;
        }
        for (j, sum) in sums[..cols].iter_mut().enumerate().skip(start) {
            let kj = &col(j)[..kdim];
            *sum = code_sum(kj);
            words_into(kj, &mut words[(j / NR) * NR * dw + j % NR..], NR);
        }
    }

    #[inline(always)]
    unsafe fn apply_rows(
        self,
        shape: &AttentionShape,
        params: &AttentionApplyParams,
        a: &[u16],
        n: usize,
        rows: Range<usize>,
        out_rows: &mut [i8],
        vpack: &[i16],
        corr: &[i32],
        xrows: &mut [i16],
        lay: &ApplyLayout,
    ) {
        unsafe {
            self.neon()
                .apply_rows(shape, params, a, n, rows, out_rows, vpack, corr, xrows, lay)
        }
    }

    #[inline(always)]
    unsafe fn matrix_rows(
        self,
        shape: &AttentionShape,
        params: &AttentionMatrixParams,
        q: &[i8],
        n: usize,
        rows: Range<usize>,
        a_rows: &mut [u16],
        kpack: &[i16],
        xrows: &mut [i16],
        logits: &mut [i32],
        lay: &MatrixLayout,
    ) {
        match key_words(kpack, shape.channels, lay.n8) {
            Some(keys) => unsafe { matrix_dotprod(shape, params, q, n, rows, a_rows, keys, xrows, logits, lay) },
            None => unsafe {
                self.neon()
                    .matrix_rows(shape, params, q, n, rows, a_rows, kpack, xrows, logits, lay)
            },
        }
    }

    #[inline(always)]
    unsafe fn window_consts(self, params: &WindowAttentionParams<'_>) -> (Scale, Requant) {
        unsafe { self.neon().window_consts(params) }
    }

    #[inline(always)]
    unsafe fn window_tile(
        self,
        ctx: &WindowCtx<'_, (Scale, Requant)>,
        s: &mut WindowScratch<'_>,
        h: usize,
        queries: &[Query],
        masked: bool,
        out_rows: &mut [i8],
    ) {
        unsafe { window_tile_dotprod(ctx, s, h, queries, masked, out_rows) }
    }
}

// ---------------------------------------------------------------------------------------------
// CTA attention application

/// The `A · V` column constant `32896 · Σ_m v_m` per channel (wrapping; zero past `C`), and `V`
/// packed as int8 words `[col block of 8][m / 4][8 cols][4]` (raw codes, zero past `N` and `C`).
///
/// # Safety
///
/// NEON is available; `v` holds `n · c` codes, `vw` `n4 · c8` words, `colc` `c8` entries.
#[target_feature(enable = "neon")]
unsafe fn pack_v_words(vw: &mut [i32], colc: &mut [i32], v: &[i8], n: usize, c: usize, n4: usize, c8: usize) {
    colc.fill(0);
    for vm in v[..n * c].chunks_exact(c) {
        for (k, &x) in colc.iter_mut().zip(vm) {
            *k = k.wrapping_add(32896i32.wrapping_mul(x as i32));
        }
    }
    let vw = &mut vw[..n4 * c8];
    for b in 0..c8 / NR {
        let full = NR * b + NR <= c;
        let row = |m: usize| -> int8x8_t {
            if m < n && full {
                let s = &v[m * c + NR * b..][..NR];
                // SAFETY: `s` holds 8 codes.
                unsafe { vld1_s8(s.as_ptr()) }
            } else {
                let mut t = [0i8; NR];
                if m < n {
                    let w = c.saturating_sub(NR * b).min(NR);
                    t[..w].copy_from_slice(&v[m * c + NR * b..][..w]);
                }
                // SAFETY: `t` holds 8 codes.
                unsafe { vld1_s8(t.as_ptr()) }
            }
        };
        for g in 0..n4 {
            let words = &mut vw[(b * n4 + g) * NR..][..NR];
            let m = 4 * g;
            // SAFETY: `words` is 32 bytes: word jj gets the codes of tokens m..m + 4 at column
            // 8b + jj (the interleaving store).
            unsafe {
                vst4_s8(
                    words.as_mut_ptr().cast(),
                    int8x8x4_t(row(m), row(m + 1), row(m + 2), row(m + 3)),
                )
            };
        }
    }
}

/// [`attention_apply_s8_rows`](crate::kernels::reference::attention::attention_apply_s8_rows)
/// with `A · V` on `sdot` (the byte planes of `A` times the raw codes of `V`, see the [module
/// documentation](self)): the same checks, errors, scratch and bytes. Maps of fewer than 8 tokens
/// run the NEON kernel.
#[allow(clippy::too_many_arguments)]
pub fn attention_apply_s8_rows_dotprod(
    cpu: Dotprod,
    shape: &AttentionShape,
    params: &AttentionApplyParams,
    a: &[u16],
    v: &[i8],
    rows: Range<usize>,
    out_rows: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let need = attention_apply_packed_bytes(shape);
    let actual = scratch.len();
    let n = check_attention_apply(shape, params, a, v, &rows, out_rows.len(), (need, actual))?;
    if n < 8 {
        return crate::kernels::attention::attention_apply_s8_rows(
            cpu.neon(),
            shape,
            params,
            a,
            v,
            rows,
            out_rows,
            scratch,
        );
    }
    if rows.is_empty() {
        return Ok(());
    }
    let (c, c8, n4) = (shape.channels, ApplyLayout::of(shape).c8, n.div_ceil(4));
    let mut carver = Carver::new(scratch);
    // Never short for N ≥ 8 (module documentation, "Scratch").
    let too_small = KernelError::ScratchTooSmall { required: need, actual };
    let vw = carver.take::<i32>(n4 * c8).ok_or(too_small)?;
    let colc = carver.take::<i32>(c8).ok_or(too_small)?;
    let xw = carver.take::<i32>(2 * MR * n4).ok_or(too_small)?;
    // SAFETY: `cpu` proves NEON and the dot product; the regions have the sizes the kernels index
    // by; `check_attention_apply` proved the lengths of `a`, `v`, `out_rows` and the row sums.
    unsafe {
        pack_v_words(vw, colc, v, n, c, n4, c8);
        apply_dotprod(shape, params, a, n, rows, out_rows, vw, colc, xw, n4, c8);
    }
    Ok(())
}

/// # Safety
///
/// NEON and the dot product are available; the arguments passed `check_attention_apply`; `vw`
/// holds `n4 · c8` words packed by [`pack_v_words`], `colc` `c8` column constants, `xw`
/// `2 · MR · n4` words.
#[target_feature(enable = "neon,dotprod")]
#[allow(clippy::too_many_arguments)]
unsafe fn apply_dotprod(
    shape: &AttentionShape,
    params: &AttentionApplyParams,
    a: &[u16],
    n: usize,
    rows: Range<usize>,
    out_rows: &mut [i8],
    vw: &[i32],
    colc: &[i32],
    xw: &mut [i32],
    n4: usize,
    c8: usize,
) {
    let c = shape.channels;
    let zv = params.v_zero_point;
    let rq = Requant::new(
        params.output_multiplier,
        params.output_zero_point,
        params.range.lo,
        params.range.hi,
    );
    let vw = &vw[..n4 * c8];
    let xw = &mut xw[..2 * MR * n4];
    let flip = vdupq_n_u8(0x80);
    let mut rowc = [0i32; MR];
    let mut tmp = [0i32; NR * MR];
    let mut r0 = rows.start;
    while r0 < rows.end {
        let mr = MR.min(rows.end - r0);
        // The planes of row r: high bytes h' at words r · n4, low bytes l' at (MR + r) · n4.
        let planes = xw.as_mut_ptr().cast::<u8>();
        for (r, rc) in rowc.iter_mut().enumerate().take(mr) {
            let src = &a[(r0 + r) * n..][..n];
            // S < 2^31 / 128 by the row-sum check: no wrap.
            let s: u32 = src.iter().map(|&p| p as u32).sum();
            *rc = zv.wrapping_mul(s as i32);
            // SAFETY: rows r < MR of both planes are 4 · n4 ≥ n bytes inside `xw`.
            let (hi, lo) = unsafe { (planes.add(4 * r * n4), planes.add(4 * (MR + r) * n4)) };
            let full = n / 16 * 16;
            for at in (0..full).step_by(16) {
                // SAFETY: 16 probabilities at `at < full ≤ n` of `src`; 16 bytes of each plane.
                unsafe {
                    let p = vld2q_u8(src[at..at + 16].as_ptr().cast::<u8>());
                    vst1q_u8(lo.add(at), veorq_u8(p.0, flip));
                    vst1q_u8(hi.add(at), veorq_u8(p.1, flip));
                }
            }
            for (i, &p) in src.iter().enumerate().skip(full) {
                // SAFETY: i < n ≤ 4 · n4.
                unsafe {
                    *lo.add(i) = p as u8 ^ 0x80;
                    *hi.add(i) = (p >> 8) as u8 ^ 0x80;
                }
            }
            for i in n..4 * n4 {
                // SAFETY: the word padding of both rows (V is zero there).
                unsafe {
                    *lo.add(i) = 0;
                    *hi.add(i) = 0;
                }
            }
        }
        let (xh, xl) = (xw.as_ptr(), xw.as_ptr().wrapping_add(MR * n4));
        for b in 0..c8 / NR {
            let cc = &colc[NR * b..NR * b + NR];
            // SAFETY: `cc` holds 8 i32s.
            let cc = unsafe { [vld1q_s32(cc.as_ptr()), vld1q_s32(cc.as_ptr().add(4))] };
            let y = &vw[b * NR * n4..][..NR * n4];
            macro_rules! run {
                ($r:literal) => {{
                    let zero = [[vdupq_n_s32(0); 2]; $r];
                    // SAFETY: rows r < mr of both planes hold n4 words at r · n4; `y` the n4 × 8
                    // block.
                    let hsum = unsafe { dot_tile::<$r>(xh, n4, y.as_ptr(), n4, zero) };
                    let init: [[int32x4_t; 2]; $r] = core::array::from_fn(|r| {
                        let rc = vdupq_n_s32(rowc[r]);
                        [
                            vaddq_s32(vshlq_n_s32::<8>(hsum[r][0]), vsubq_s32(cc[0], rc)),
                            vaddq_s32(vshlq_n_s32::<8>(hsum[r][1]), vsubq_s32(cc[1], rc)),
                        ]
                    });
                    // SAFETY: as above.
                    let acc = unsafe { dot_tile::<$r>(xl, n4, y.as_ptr(), n4, init) };
                    store_rows(&acc, &mut tmp, NR);
                }};
            }
            by_rows!(mr, run);
            let cw = NR.min(c - NR * b);
            for (r, t) in tmp.chunks_exact(NR).enumerate().take(mr) {
                let at = (r0 - rows.start + r) * c + NR * b;
                rq.store(t, &mut out_rows[at..at + cw]);
            }
        }
        r0 += mr;
    }
}
