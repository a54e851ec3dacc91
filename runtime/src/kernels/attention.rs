//! The attention family's driver, shared by every SIMD path: the CTA attention matrix
//! `A = softmax(Q Kᵀ)`, its application `A · V`, and the MAE (shifted) window attention.
//!
//! What is the same on every path lives here: the reference's checks (the same errors), the
//! scratch regions of [`crate::kernels::scratch`] carved with one [`Carver`], the column
//! constants of `A · V`, the reversed per-head bias tables and the whole window geometry of the
//! window attention (which tokens form a window after the cyclic shift, their regions for the
//! mask, which queries belong to the part). The path supplies, through [`AttentionLoops`], the
//! packing of the operands into its GEMM layout and the tiles: logits, softmax, products and the
//! requantizing epilogue. The driver bodies run inside [`AttentionLoops::enabled`], so they are
//! compiled with the path's instructions (the `memchr` crate's trampoline pattern).
//!
//! Why the packed sums are the reference's sums and why the vector epilogues are exact is
//! documented with each path's tiles (`x86/attention.rs`, `aarch64/attention.rs`).

use core::ops::Range;

use crate::kernels::reference::attention::{
    check_attention_apply, check_attention_matrix, check_window_attention, AttentionApplyParams, AttentionMatrixParams,
    AttentionShape, WindowAttentionParams, WindowAttentionShape,
};
use crate::kernels::scratch::{
    attention_apply_packed_bytes, attention_matrix_packed_bytes, window_attention_packed_bytes, ApplyLayout, Carver,
    MatrixLayout, WindowLayout, MR,
};
use crate::kernels::KernelError;

/// The scratch regions of one window-attention call (the regions of [`WindowLayout`]).
pub(crate) struct WindowScratch<'a> {
    /// Packed `k − z` of the window and head (the logits' right operand).
    pub(crate) kpack: &'a mut [i16],
    /// Packed `v − z` of the window and head (the `P · V` right operand).
    pub(crate) vpack: &'a mut [i16],
    /// Column constants `32768 · Σ_j (v_j − z)` of `P · V`.
    pub(crate) corr: &'a mut [i32],
    /// One tile of query rows `q − z`.
    pub(crate) xrows: &'a mut [i16],
    /// One tile of logit rows.
    pub(crate) logits: &'a mut [i32],
    /// One tile of probability rows (`p ^ 0x8000`).
    pub(crate) prows: &'a mut [u16],
    /// The bias of one query row (8 spare entries).
    pub(crate) bias_row: &'a mut [i32],
    /// The mask of one query row.
    pub(crate) mask_row: &'a mut [i32],
    /// The reversed per-head bias tables (8 spare entries).
    pub(crate) tables: &'a mut [i32],
    /// The pixel of each token of the window.
    pub(crate) pix: &'a mut [usize],
    /// The mask region of each token of the window.
    pub(crate) region: &'a mut [u8],
}

/// The loop-invariant values of one window-attention call; `C` the path's constants.
pub(crate) struct WindowCtx<'a, C> {
    /// The `[Hp·Wp][2E]` q|k map.
    pub(crate) qk: &'a [i8],
    /// Embedding channels `E`.
    pub(crate) e: usize,
    /// Head channels.
    pub(crate) hd: usize,
    /// Window size.
    pub(crate) w: usize,
    /// The regions' sizes.
    pub(crate) lay: &'a WindowLayout,
    /// The q|k zero point.
    pub(crate) zq: i32,
    /// The logit of a masked key.
    pub(crate) mask_logit: i32,
    /// The path's logit scale and output requantization.
    pub(crate) consts: C,
}

/// A query token of a window: its token row and column, and the offset of its pixel in the part.
#[derive(Clone, Copy)]
pub(crate) struct Query {
    /// Token row in the window.
    pub(crate) iy: usize,
    /// Token column in the window.
    pub(crate) ix: usize,
    /// Offset of the query's pixel in the part's output.
    pub(crate) out: usize,
}

/// The inner loops of one ISA, with the reference's bytes.
///
/// # Safety (of every method)
/// The arguments passed the reference's check; every region has (at least) the size of its
/// layout; `self` proves the CPU runs the method's instructions.
pub(crate) trait AttentionLoops: Copy {
    /// The path's per-call constants of the window attention (logit scale, requantization).
    type WindowConsts;

    /// Runs `f` compiled with the path's instructions enabled (a `#[target_feature]`
    /// trampoline that `f` is inlined into).
    unsafe fn enabled<R>(self, f: impl FnOnce() -> R) -> R;

    /// Packs `Y[k][col] = row(k)[col] − z` (`kdim × cols`, `cols` padded to `cols8`) into the
    /// layout of the path's `P · V` / `A · V` tiles (each `row(k)` holds at least `cols` codes).
    unsafe fn pack_rows<'s>(
        self,
        dst: &mut [i16],
        kdim: usize,
        cols: usize,
        cols8: usize,
        z: i32,
        row: impl Fn(usize) -> &'s [i8],
    );

    /// Packs `Y[k][col] = col(col)[k] − z` (`kdim × cols`, `cols` padded to `cols8`) into the
    /// layout of the path's logit tiles (each `col(col)` holds at least `kdim` codes).
    unsafe fn pack_cols<'s>(
        self,
        dst: &mut [i16],
        kdim: usize,
        cols: usize,
        cols8: usize,
        z: i32,
        col: impl Fn(usize) -> &'s [i8],
    );

    /// Rows `rows` of `A · V` into `out_rows`, from `vpack` (packed by [`Self::pack_rows`]) and
    /// the column constants `corr`, with `xrows` for one tile of `A` rows.
    #[allow(clippy::too_many_arguments)]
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
    );

    /// Rows `rows` of `A` into `a_rows`, from `kpack` (packed by [`Self::pack_cols`]), with
    /// `xrows` and `logits` for one tile of query rows.
    #[allow(clippy::too_many_arguments)]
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
    );

    /// The path's constants of one window-attention call.
    unsafe fn window_consts(self, params: &WindowAttentionParams<'_>) -> Self::WindowConsts;

    /// One tile of `queries.len() ≤ MR` query tokens of the current window and head `h`: logits,
    /// bias (and mask when `masked`), softmax, `P · V` and requantization, written to the
    /// queries' pixels in `out_rows`; `s` holds the packed operands of this window and head.
    unsafe fn window_tile(
        self,
        ctx: &WindowCtx<'_, Self::WindowConsts>,
        s: &mut WindowScratch<'_>,
        h: usize,
        queries: &[Query],
        masked: bool,
        out_rows: &mut [i8],
    );
}

/// `K[ch] = 32768 · Σ_m (v[m][ch] − z) mod 2^32` over the rows of `v` (`c` channels each): the
/// column constants that turn `(p − 32768) · v'` products back into `p · v'` sums.
#[inline(always)]
fn column_constants<'s>(corr: &mut [i32], z: i32, rows: impl Iterator<Item = &'s [i8]>) {
    corr.fill(0);
    for vm in rows {
        for (k, &x) in corr.iter_mut().zip(vm) {
            // Each term |·| ≤ 255 · 2^15 < 2^23.
            *k = k.wrapping_add((x as i32 - z) << 15);
        }
    }
}

/// [`attention_apply_s8_rows`](crate::kernels::reference::attention::attention_apply_s8_rows) on
/// `cpu`'s loops: output rows `rows` of `out = A · V` into `out_rows` (`rows.len() · C` codes),
/// `a` the whole `[N][N]` matrix, with at least [`attention_apply_packed_bytes`] bytes of scratch.
#[allow(clippy::too_many_arguments)]
pub(crate) fn attention_apply_s8_rows<L: AttentionLoops>(
    cpu: L,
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
    if rows.is_empty() {
        return Ok(());
    }
    let lay = ApplyLayout::of(shape);
    let mut carver = Carver::new(scratch);
    let too_small = KernelError::ScratchTooSmall { required: need, actual };
    let vpack = carver.take::<i16>(2 * lay.kp * lay.c8).ok_or(too_small)?;
    let corr = carver.take::<i32>(lay.c8).ok_or(too_small)?;
    let xrows = carver.take::<i16>(2 * lay.kp * MR).ok_or(too_small)?;
    let (c, zv) = (shape.channels, params.v_zero_point);
    // SAFETY: the regions have the sizes of `lay`; `check_attention_apply` proved the lengths of
    // `a`, `v`, `out_rows` and the row sums.
    unsafe {
        cpu.enabled(|| {
            // V − z_v in [-255, 255].
            cpu.pack_rows(vpack, n, c, lay.c8, zv, |m| &v[m * c..][..c]);
            column_constants(corr, zv, v.chunks_exact(c));
            cpu.apply_rows(shape, params, a, n, rows, out_rows, vpack, corr, xrows, &lay);
        })
    };
    Ok(())
}

/// [`attention_matrix_s8_rows`](crate::kernels::reference::attention::attention_matrix_s8_rows)
/// on `cpu`'s loops: rows `rows` of `A` into `a_rows` (`rows.len() · N` probabilities), with at
/// least [`attention_matrix_packed_bytes`] bytes of scratch.
#[allow(clippy::too_many_arguments)]
pub(crate) fn attention_matrix_s8_rows<L: AttentionLoops>(
    cpu: L,
    shape: &AttentionShape,
    params: &AttentionMatrixParams,
    q: &[i8],
    k: &[i8],
    rows: Range<usize>,
    a_rows: &mut [u16],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let need = attention_matrix_packed_bytes(shape);
    let actual = scratch.len();
    let n = check_attention_matrix(shape, params, q, k, &rows, a_rows.len(), (need, actual))?;
    if rows.is_empty() {
        return Ok(());
    }
    let lay = MatrixLayout::of(shape);
    let mut carver = Carver::new(scratch);
    let too_small = KernelError::ScratchTooSmall { required: need, actual };
    let kpack = carver.take::<i16>(2 * lay.dp * lay.n8).ok_or(too_small)?;
    let xrows = carver.take::<i16>(2 * lay.dp * MR).ok_or(too_small)?;
    let logits = carver.take::<i32>(lay.n8 * MR).ok_or(too_small)?;
    let d = shape.channels;
    // SAFETY: the regions have the sizes of `lay`; `check_attention_matrix` proved the lengths of
    // `q` and `a_rows` and `N < 2^32`.
    unsafe {
        cpu.enabled(|| {
            // Y[c][j] = K[j][c] − z_k in [-255, 255].
            cpu.pack_cols(kpack, d, n, lay.n8, params.k_zero_point, |j| &k[j * d..][..d]);
            cpu.matrix_rows(shape, params, q, n, rows, a_rows, kpack, xrows, logits, &lay);
        })
    };
    Ok(())
}

/// [`window_attention_s8_rows`](crate::kernels::reference::attention::window_attention_s8_rows)
/// on `cpu`'s loops: the output pixel rows `rows` (original, un-rolled rows of the padded map)
/// into `out_rows` (`rows.len() · Wp · E` codes), with at least
/// [`window_attention_packed_bytes`] bytes of scratch. The same split as the reference: a part
/// computes the queries whose original position lies in `rows`, so consecutive row ranges own
/// consecutive, disjoint subslices of the output.
#[allow(clippy::too_many_arguments)]
pub(crate) fn window_attention_s8_rows<L: AttentionLoops>(
    cpu: L,
    shape: &WindowAttentionShape,
    params: &WindowAttentionParams<'_>,
    qk: &[i8],
    v: &[i8],
    rows: Range<usize>,
    out_rows: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let need = window_attention_packed_bytes(shape);
    let actual = scratch.len();
    check_window_attention(shape, params, qk, v, &rows, out_rows.len(), (need, actual))?;
    if rows.is_empty() {
        return Ok(());
    }
    let lay = WindowLayout::of(shape);
    let mut carver = Carver::new(scratch);
    let too_small = KernelError::ScratchTooSmall { required: need, actual };
    let s = WindowScratch {
        kpack: carver.take::<i16>(2 * lay.hp * lay.n8).ok_or(too_small)?,
        vpack: carver.take::<i16>(2 * lay.np * lay.hd8).ok_or(too_small)?,
        corr: carver.take::<i32>(lay.hd8).ok_or(too_small)?,
        xrows: carver.take::<i16>(2 * lay.hp * MR).ok_or(too_small)?,
        logits: carver.take::<i32>(lay.n8 * MR).ok_or(too_small)?,
        prows: carver.take::<u16>(2 * lay.np * MR).ok_or(too_small)?,
        bias_row: carver.take::<i32>(lay.n8 + 8).ok_or(too_small)?,
        mask_row: carver.take::<i32>(lay.n8).ok_or(too_small)?,
        tables: carver.take::<i32>(lay.bias + 8).ok_or(too_small)?,
        pix: carver.take::<usize>(lay.n).ok_or(too_small)?,
        region: carver.take::<u8>(lay.n).ok_or(too_small)?,
    };
    // Reversed per-head bias tables: tables[h·L + (L − 1 − idx)] = bias[idx·heads + h], so the w
    // keys of one key row (idx decreasing by 1 per key column) are w consecutive entries.
    let heads = shape.heads;
    let l = lay.bias / heads;
    s.tables[lay.bias..].fill(0);
    for (idx, b) in params.bias.chunks_exact(heads).enumerate() {
        for (h, &x) in b.iter().enumerate() {
            s.tables[h * l + (l - 1 - idx)] = x;
        }
    }
    // SAFETY: the regions have the sizes of `lay`, `s.tables` holds the reversed bias tables, and
    // `check_window_attention` proved every other length the loops index by.
    unsafe { cpu.enabled(|| windows(cpu, shape, params, qk, v, rows, out_rows, s, &lay)) };
    Ok(())
}

/// The window loop of [`window_attention_s8_rows`]: per window that holds a query of the part
/// and per head, pack the window's keys and values, then run the part's queries `MR` at a time.
///
/// # Safety
/// As [`window_attention_s8_rows`] after its checks.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn windows<L: AttentionLoops>(
    cpu: L,
    shape: &WindowAttentionShape,
    params: &WindowAttentionParams<'_>,
    qk: &[i8],
    v: &[i8],
    rows: Range<usize>,
    out_rows: &mut [i8],
    mut s: WindowScratch<'_>,
    lay: &WindowLayout,
) {
    let &WindowAttentionShape {
        height,
        width,
        channels: e,
        heads,
        window: w,
        shift,
    } = shape;
    let hd = e / heads;
    let (n, n8, hd8) = (lay.n, lay.n8, lay.hd8);
    let (zq, zv) = (params.qk_zero_point, params.v_zero_point);
    let ctx = WindowCtx {
        qk,
        e,
        hd,
        w,
        lay,
        zq,
        mask_logit: params.mask_logit,
        // SAFETY: the caller's contract.
        consts: unsafe { cpu.window_consts(params) },
    };
    let region = |p: usize, size: usize| -> u8 {
        if p < size - w {
            0
        } else if p < size - shift {
            1
        } else {
            2
        }
    };
    let in_rows = |y: usize| rows.start <= y && y < rows.end;
    // The pads of these rows may be read (times a zero operand, or computed and ignored): make
    // them defined once; only the entries below n, hd are rewritten.
    s.bias_row.fill(0);
    s.mask_row.fill(0);
    s.xrows.fill(0);
    s.prows.fill(0);
    let (wrows, wcols) = (height / w, width / w);
    for wy in 0..wrows {
        // Original row of token row ti of this window row (rolled row wy·w + ti).
        let orig_row = |ti: usize| (wy * w + ti + shift) % height;
        if !(0..w).any(|ti| in_rows(orig_row(ti))) {
            continue;
        }
        for wx in 0..wcols {
            // Token t = ty·w + tx at rolled (wy·w + ty, wx·w + tx), original ((ry + s) mod Hp, ...):
            // ry + s < Hp + w ≤ 2·Hp, so one conditional subtraction is the modulo.
            let wrap = |p: usize, size: usize| if p >= size { p - size } else { p };
            let tokens = s.pix.chunks_exact_mut(w).zip(s.region.chunks_exact_mut(w));
            for (ty, (pix_row, reg_row)) in tokens.enumerate() {
                let ry = wy * w + ty;
                let y = wrap(ry + shift, height);
                let reg_y = region(ry, height) * 3;
                for (tx, (p, r)) in pix_row.iter_mut().zip(reg_row.iter_mut()).enumerate() {
                    let rx = wx * w + tx;
                    *p = y * width + wrap(rx + shift, width);
                    *r = reg_y + region(rx, width);
                }
            }
            // Regions differ only in the last window row or column (elsewhere all are 0).
            let masked = shift > 0 && (wy + 1 == wrows || wx + 1 == wcols);
            for h in 0..heads {
                let pix = &*s.pix;
                // Y[c][j] = k_j[h·hd + c] − z for the logits, Y'[j][c] = v_j[h·hd + c] − z for P·V.
                // SAFETY (both): the caller's contract; the regions have the sizes of `lay`.
                unsafe {
                    cpu.pack_cols(s.kpack, hd, n, n8, zq, |j| &qk[pix[j] * 2 * e + e + h * hd..][..hd]);
                    cpu.pack_rows(s.vpack, n, hd, hd8, zv, |j| &v[pix[j] * e + h * hd..][..hd]);
                }
                column_constants(s.corr, zv, pix.iter().map(|&pj| &v[pj * e + h * hd..][..hd]));
                // The queries of this window whose original row is in the part, MR at a time, with
                // the offset of their pixel in the part.
                let mut queries = (0..w).filter(|&ti| in_rows(orig_row(ti))).flat_map(|ti| {
                    let y = orig_row(ti);
                    (0..w).map(move |tx| Query {
                        iy: ti,
                        ix: tx,
                        out: ((y - rows.start) * width + wrap(wx * w + tx + shift, width)) * e,
                    })
                });
                let mut tile_q = [Query { iy: 0, ix: 0, out: 0 }; MR];
                loop {
                    let mut count = 0;
                    for (slot, i) in tile_q.iter_mut().zip(&mut queries) {
                        *slot = i;
                        count += 1;
                    }
                    if count == 0 {
                        break;
                    }
                    // SAFETY: the regions have the sizes of `lay` and hold this window's and
                    // head's operands; `out_rows` is the part.
                    unsafe { cpu.window_tile(&ctx, &mut s, h, &tile_q[..count], masked, out_rows) };
                    if count < MR {
                        break;
                    }
                }
            }
        }
    }
}

/// The bias row of query `q` for head `h` (`bias_row[jy · w + jx]`, the relative-position bias of
/// key `(jy, jx)` read from the reversed tables) and, when `masked`, its mask row
/// (`mask_logit` for keys of another region, else 0). Called by the paths' window tiles.
#[inline(always)]
pub(crate) fn query_bias_and_mask<C>(
    ctx: &WindowCtx<'_, C>,
    s: &mut WindowScratch<'_>,
    h: usize,
    q: &Query,
    masked: bool,
) {
    let (w, n) = (ctx.w, ctx.lay.n);
    let span = 2 * w - 1;
    let l_tab = span * span;
    let (iy, ix) = (q.iy, q.ix);
    for jy in 0..w {
        // idx = (iy − jy + w − 1)·span + (ix − jx + w − 1): reversed-table entry L − 1 − idx.
        let base = (iy + w - 1 - jy) * span + (ix + w - 1);
        let at = h * l_tab + l_tab - 1 - base;
        if w <= 8 {
            // One 8-entry copy per key row (one vector move), in increasing jy: the entries past w
            // are rewritten by the next key row or land in the pad of the row (8 spare entries in
            // both regions), and pad logits are never read by the softmax.
            s.bias_row[jy * w..jy * w + 8].copy_from_slice(&s.tables[at..at + 8]);
        } else {
            s.bias_row[jy * w..jy * w + w].copy_from_slice(&s.tables[at..at + w]);
        }
    }
    if masked {
        let ri = s.region[iy * w + ix];
        for (m, &rj) in s.mask_row[..n].iter_mut().zip(&s.region[..n]) {
            *m = if rj != ri { ctx.mask_logit } else { 0 };
        }
    }
}
