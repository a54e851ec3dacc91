//! The dot-product path's CTA attention kernels: `Q Kᵀ` and `A · V` on `sdot`, bit-identical to
//! [`attention_matrix_s8_rows`](crate::kernels::reference::attention::attention_matrix_s8_rows) and
//! [`attention_apply_s8_rows`](crate::kernels::reference::attention::attention_apply_s8_rows):
//! the same checks in the same order, the scratch the plan reserves on every target (carved in
//! this path's own regions inside the same bytes) and the same bytes. The softmax and the
//! requantizing epilogues are the NEON ones ([`super::attention`]).
//!
//! # `Q Kᵀ` ([`attention_matrix_s8_rows_dotprod`])
//!
//! The raw int8 codes are multiplied (`sdot`, 4 int8 products summed into each i32 lane):
//! `Σ_c (q_c − z_q)(k_c − z_k) = Σ q_c k_c − z_k Σ q_c − z_q Σ k_c + d z_q z_k`, the three
//! correction terms folded into the accumulators' initial values (per key column
//! `d z_q z_k − z_q Σ_c k_c`, per query row `− z_k Σ_c q_c`). All in wrapping i32: the result is the
//! exact sum mod 2^32, and the exact sum lies in the i32 range (`d · 255² ≤ i32::MAX`), so it is
//! the exact sum. `K` is packed as `[col block of 8][k / 4][8 cols][4]` int8 words (zero-padded
//! `k`, which adds 0 to the raw sums); a tile is 6 rows × 8 columns: 12 accumulators, 6 `X`
//! registers (16 `k` each) and 2 `Y` registers; per 4 `k`, 2 `Y` loads and 12 `sdot` by element:
//! 62 instructions per 768 MACs (12.4 MACs per instruction).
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
//! The regions of the packed layouts ([`crate::kernels::scratch`]): `Q Kᵀ` uses the AVX2 regions
//! as words; `A · V` carves `V` words (`⌈N/4⌉ · C₈`), the column constants (`C₈`) and the two planes of
//! one tile (`2 · MR · ⌈N/4⌉` words) from the bytes of the three AVX2 regions. They fit from
//! `N = 8` on: `4⌈N/4⌉ ≤ N + 3` and `2⌈N/2⌉ ≥ N`, so this layout needs at most
//! `(N + 3)(C₈ + 2 MR)` bytes where the AVX2 one reserves `N (C₈ + 2 MR)`, and `3 C₈ + 6 MR ≤ N C₈`
//! for `N ≥ 8` (`C₈ ≥ 8`, `MR = 6`); each region's alignment slack is reserved in both. Smaller
//! maps run the NEON kernel (same bytes). Nothing allocates.

use core::arch::aarch64::*;
use core::arch::asm;
use core::ops::Range;

use super::attention::{matrix_softmax_rows, Requant, Scale, NR};
use super::Dotprod;
use crate::kernels::reference::attention::{
    check_attention_apply, check_attention_matrix, AttentionApplyParams, AttentionMatrixParams, AttentionShape,
};
use crate::kernels::scratch::{
    attention_apply_packed_bytes, attention_matrix_packed_bytes, ApplyLayout, Carver, MatrixLayout, MR,
};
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

/// [`attention_matrix_s8_rows_neon`] with `Q Kᵀ` on `sdot` (raw int8 products plus zero-point
/// corrections, see the [module documentation](self)): the same checks, errors, scratch and bytes.
/// Channel counts below 3 run the NEON kernel.
#[allow(clippy::too_many_arguments)]
pub fn attention_matrix_s8_rows_dotprod(
    cpu: Dotprod,
    shape: &AttentionShape,
    params: &AttentionMatrixParams,
    q: &[i8],
    k: &[i8],
    rows: Range<usize>,
    a_rows: &mut [u16],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let d = shape.channels;
    if d < 3 {
        return crate::kernels::attention::attention_matrix_s8_rows(
            cpu.neon(),
            shape,
            params,
            q,
            k,
            rows,
            a_rows,
            scratch,
        );
    }
    let need = attention_matrix_packed_bytes(shape);
    let actual = scratch.len();
    let n = check_attention_matrix(shape, params, q, k, &rows, a_rows.len(), (need, actual))?;
    if rows.is_empty() {
        return Ok(());
    }
    let lay = MatrixLayout::of(shape);
    let n8 = lay.n8;
    let mut carver = Carver::new(scratch);
    let too_small = KernelError::ScratchTooSmall { required: need, actual };
    // The AVX2 regions, in words: the K region (dp · n8 words) holds the column corrections (n8)
    // and the packed K (dw · n8 ≤ (dp − 1) · n8 words for d ≥ 3); the X region (dp · MR words)
    // MR rows of dw ≤ dp words.
    let kregion = carver.take::<i32>(lay.dp * n8).ok_or(too_small)?;
    let xw = carver.take::<i32>(lay.dp * MR).ok_or(too_small)?;
    let logits = carver.take::<i32>(n8 * MR).ok_or(too_small)?;
    let dw = d.div_ceil(4);
    let (colc, kw) = kregion.split_at_mut(n8);
    let kw = kw.get_mut(..dw * n8).ok_or(too_small)?;
    let (zq, zk) = (params.q_zero_point, params.k_zero_point);
    // colc[j] = d·zq·zk − zq·Σ_c K[j][c] (wrapping); K words `[j block][g][8]`.
    let base = (d as i32).wrapping_mul(zq).wrapping_mul(zk);
    for j in 0..n8 {
        let block = &mut kw[(j / NR) * NR * dw..][..NR * dw];
        let lines = block[j % NR..].iter_mut().step_by(NR);
        if j < n {
            let kj = &k[j * d..][..d];
            let s: i32 = kj.iter().map(|&x| x as i32).sum();
            colc[j] = base.wrapping_sub(zq.wrapping_mul(s));
            for (g, o) in lines.enumerate() {
                *o = word(kj, g);
            }
        } else {
            colc[j] = 0;
            lines.for_each(|o| *o = 0);
        }
    }
    // SAFETY: `cpu` proves NEON and the dot product; the regions have the sizes the kernel
    // indexes by; `check_attention_matrix` proved the lengths of `q` and `a_rows` and `N < 2^32`.
    unsafe { matrix_dotprod(shape, params, q, n, rows, a_rows, kw, colc, xw, logits, dw, n8) };
    Ok(())
}

/// # Safety
///
/// NEON and the dot product are available; the arguments passed `check_attention_matrix`; `kw`
/// holds `dw · n8` packed words, `colc` `n8` column corrections, `xw` `dw · MR` words, `logits`
/// `n8 · MR` i32s.
#[target_feature(enable = "neon,dotprod")]
#[allow(clippy::too_many_arguments)]
unsafe fn matrix_dotprod(
    shape: &AttentionShape,
    params: &AttentionMatrixParams,
    q: &[i8],
    n: usize,
    rows: Range<usize>,
    a_rows: &mut [u16],
    kw: &[i32],
    colc: &[i32],
    xw: &mut [i32],
    logits: &mut [i32],
    dw: usize,
    n8: usize,
) {
    let d = shape.channels;
    let zk = params.k_zero_point;
    let scale = Scale::new(params.logit_multiplier);
    let kw = &kw[..dw * n8];
    let mut rowc = [0i32; MR];
    let mut r0 = rows.start;
    while r0 < rows.end {
        let mr = MR.min(rows.end - r0);
        for r in 0..mr {
            let src = &q[(r0 + r) * d..][..d];
            let s: i32 = src.iter().map(|&x| x as i32).sum();
            rowc[r] = zk.wrapping_mul(s);
            for (g, o) in xw[r * dw..][..dw].iter_mut().enumerate() {
                *o = word(src, g);
            }
        }
        for b in 0..n8 / NR {
            let cc = &colc[NR * b..NR * b + NR];
            // SAFETY: `cc` holds 8 i32s.
            let cc = unsafe { [vld1q_s32(cc.as_ptr()), vld1q_s32(cc.as_ptr().add(4))] };
            let y = &kw[b * NR * dw..][..NR * dw];
            macro_rules! run {
                ($r:literal) => {{
                    let init: [[int32x4_t; 2]; $r] = core::array::from_fn(|r| {
                        let rc = vdupq_n_s32(rowc[r]);
                        [vsubq_s32(cc[0], rc), vsubq_s32(cc[1], rc)]
                    });
                    // SAFETY: rows r < mr of `xw` have dw words at r · dw; `y` the dw × 8 block.
                    let acc = unsafe { dot_tile::<$r>(xw.as_ptr(), dw, y.as_ptr(), dw, init) };
                    store_rows(&acc, &mut logits[NR * b..], n8);
                }};
            }
            by_rows!(mr, run);
        }
        let at = (r0 - rows.start) * n;
        matrix_softmax_rows(logits, n8, n, &scale, &mut a_rows[at..at + mr * n]);
        r0 += mr;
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
