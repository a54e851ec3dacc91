//! Attention kernels on the integer softmax of [`super::softmax`]: Swin / NeWCRFs window attention
//! (spec 1.B3, 5.8), the CTA attention matrix and its application (spec 0.7, 1.G) and DRO's convex
//! ×f upsampling of the inverse depth (spec 1.J, now in [`super::upsample`], re-exported here). Every kernel agrees with the float executor's
//! `window_attention`, `attention_matrix`, `attention_apply` and `convex_upsample`
//! (`converter/src/float/kernels.rs`) up to the roundings stated here.
//!
//! Formats: activations int8 NHWC with `real = s · (q − z)`; probabilities u16 with
//! `real = p / 65535`; logits i32 in steps of 2^−10 nat; inverse depth int16 with `real = s · q`.
//!
//! # Window attention ([`window_attention_s8`]): exact definition
//!
//! Inputs on the padded map `[Hp][Wp]` (both multiples of the window `w`): `qk` `[Hp][Wp][2E]`
//! (q = channels `[0, E)`, k = `[E, 2E)`, one `(s_qk, z_qk)`), `v` `[Hp][Wp][E]` (`(s_v, z_v)`), `heads`
//! heads of `hd = E / heads` channels each (head `h` owns channels `[h·hd, (h + 1)·hd)` of q, k, v
//! and the output), the shift `s` (0 for W-MSA, `w/2` for SW-MSA; any `s < w` is accepted).
//!
//! Token order (spec 5.8): the map is rolled by `(−s, −s)`, so rolled position `(ry, rx)` holds the
//! original `((ry + s) mod Hp, (rx + s) mod Wp)`; windows are row-major over the window grid and
//! token `t` of window `(wy, wx)` is at rolled `(wy·w + t / w, wx·w + t % w)`. Region of a rolled
//! coordinate `p` on an axis of size `P` (Swin's slices `[0:−w]`, `[−w:−s]`, `[−s:]`): 0 if
//! `p < P − w`, 1 if `p < P − s`, else 2; a token's region is `3·region(ry) + region(rx)`.
//!
//! Per window, head `h` and query token `i` (key tokens `j` of the same window):
//!
//! ```text
//! acc_ij = Σ_{c < hd} (q_i[h·hd + c] − z_qk) · (k_j[h·hd + c] − z_qk)                  (i32)
//! idx    = (Δy + w − 1) · (2w − 1) + (Δx + w − 1),   Δ = query − key (in window coordinates)
//! l_ij   = sat_i32( scale_rounded(acc_ij, m_logit) + bias[idx][h]
//!                   + (mask_logit if s > 0 and region_i ≠ region_j) )                 (i64 sum)
//! p_i·   = softmax_row(l_i·)                                                    (u16, p/65535)
//! out_i[h·hd + c] = requantize(Σ_j p_ij · (v_j[h·hd + c] − z_v), m_out, z_out, lo, hi)
//! ```
//!
//! written at token `i`'s **original** (un-rolled) position: roll, partition, attend, reverse,
//! roll back, exactly as the float kernel. Every position of the padded map is written (the crop
//! to the unpadded map happens elsewhere). `m_logit = scale · s_qk² · 2^10` with
//! `scale = hd^−1/2`, the bias table is the float table in the logit domain
//! ([`super::softmax::logit_from_real`]), `mask_logit` is −100 nats ([`super::softmax::MASK_LOGIT`])
//! and `m_out = s_v / (65535 · s_out)` ([`super::softmax::prob_output_multiplier`]).
//!
//! **Why folding the scale is the same computation.** PyTorch multiplies q by `scale` before
//! `q·kᵀ`. In real arithmetic `Σ_c (scale · q_c) · k_c = scale · Σ_c q_c · k_c` (a constant factor
//! of every term), and the dequantized q, k are `s_qk · (code − z_qk)`, so the real logit is
//! `scale · s_qk² · acc_ij` with `acc_ij` the exact integer dot product. The float path rounds
//! each `scale · q_c` to f32 and the sum in f32; the integer path rounds once, in `m_logit`
//! (31-bit mantissa) and in `scale_rounded` (to 1/1024 nat): the two differ by rounding only.
//! The bias is added after the scaled product and the mask after the bias, as in Swin; in the
//! integer path the three terms are summed exactly in i64, so the order cannot matter.
//!
//! # CTA attention matrix ([`attention_matrix_s8`]): exact definition
//!
//! `Q`, `K` int8 `[H][W][d]` with their own `(s_q, z_q)`, `(s_k, z_k)`; tokens `n = y·W + x`,
//! `N = H·W`. Row `i` of `A` (u16 `[N][N]`):
//!
//! ```text
//! l_ij = sat_i32( scale_rounded(Σ_c (Q_i[c] − z_q) · (K_j[c] − z_k), m_logit) )   m_logit = s_q · s_k · scale · 2^10
//! A_i· = softmax_row(l_i·)                                                     over all N keys
//! ```
//!
//! One row of logits (N i32) is kept in the caller's scratch, so the work per row is `N · d` MACs and
//! the memory one row; the softmax recomputes the `e_j` instead of storing them.
//!
//! # CTA application ([`attention_apply_s8`]): exact definition
//!
//! `A` u16 `[N][N]` (any values; rows of [`attention_matrix_s8`] in practice), `V` int8 `[H][W][C]`:
//!
//! ```text
//! out[n][c] = requantize(Σ_m A[n][m] · (V[m][c] − z_v), m_out, z_out, lo, hi)     m_out = s_v / (65535 · s_out)
//! ```
//!
//! **Accumulator bound.** `|V − z_v| ≤ v_max = max(z_v + 128, 127 − z_v) ≤ 255`, so
//! `|acc| ≤ v_max · Σ_m A[n][m]` for every partial sum in any order. A softmax row sums to at most
//! `65535 + N/2` ([`super::softmax`]): for N = 4800 that is 67 935 and `67 935 · 255 = 17 323 425 < 2^25`,
//! far inside i32. Because `A` is an input, the kernel does not rely on that: before writing
//! anything it checks `v_max · Σ_m A[n][m] ≤ i32::MAX` for every row and returns
//! [`KernelError::RowSumOverflow`] otherwise (a row of 4800 entries of 65535 would overflow).

pub use super::upsample::{
    build_convex_exp_table, convex_upsample_s16, convex_upsample_s16_part, convex_upsample_scratch_bytes,
    ConvexUpsampleParams, ConvexUpsampleShape, CONVEX_EXP_LEN, CONVEX_EXP_ONE, CONVEX_TAPS,
};
use crate::kernels::reference::softmax::softmax_row_by;
use crate::kernels::{
    check_len, check_part, check_scratch, check_zero_point, checked_len, nonzero, Buffer, Dim, KernelError, Operand,
    OutputRange,
};
use crate::quant::{requantize, scale_rounded, Multiplier};
use core::ops::Range;

/// Longest dot product (`hd` of window attention, `d` of the CTA matrix): `len · 255² ≤ i32::MAX`.
pub const MAX_DOT_LEN: usize = 33_025;

/// Largest attention window: `w² = 2^20` tokens, so a softmax row sums to at most
/// `65535 + 2^19` and `(65535 + 2^19) · 255 < 2^28` fits the int32 output accumulator.
pub const MAX_WINDOW: usize = 1024;

/// Largest `|code − z|` of an int8 code for zero point `z` (at most 255).
pub(crate) fn max_centered(z: i32) -> i64 {
    (z as i64 + 128).max(127 - z as i64)
}

/// `v` saturated to the i32 range.
pub(crate) fn sat_i32(v: i64) -> i32 {
    v.clamp(i32::MIN as i64, i32::MAX as i64) as i32
}

/// Reads logit `j` of a row stored little-endian in `buf`.
#[inline]
fn read_i32(buf: &[u8], j: usize) -> i32 {
    let b = &buf[4 * j..4 * j + 4];
    i32::from_le_bytes([b[0], b[1], b[2], b[3]])
}

/// Writes logit `j` of a row little-endian into `buf`.
#[inline]
fn write_i32(buf: &mut [u8], j: usize, v: i32) {
    buf[4 * j..4 * j + 4].copy_from_slice(&v.to_le_bytes());
}

/// Reads probability `j` of a row stored little-endian in `buf`.
#[inline]
fn read_u16(buf: &[u8], j: usize) -> u16 {
    u16::from_le_bytes([buf[2 * j], buf[2 * j + 1]])
}

fn check_multiplier(m: Multiplier, operand: Operand) -> Result<(), KernelError> {
    if m.is_valid() {
        Ok(())
    } else {
        Err(KernelError::InvalidMultiplier { operand, index: 0 })
    }
}

// ---------------------------------------------------------------------------------------------
// Window attention

/// Shape of a window attention on a padded map (batch 1, NHWC).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WindowAttentionShape {
    /// Padded map height `Hp`, a multiple of `window`.
    pub height: usize,
    /// Padded map width `Wp`, a multiple of `window`.
    pub width: usize,
    /// Embedding channels `E` (of q, k, v and the output), a multiple of `heads`.
    pub channels: usize,
    /// Attention heads.
    pub heads: usize,
    /// Window size `w` (7 in the network), at most [`MAX_WINDOW`].
    pub window: usize,
    /// Cyclic shift `s < w` (0 for W-MSA, `w / 2` for SW-MSA).
    pub shift: usize,
}

impl WindowAttentionShape {
    /// W-MSA (no shift) on an `height × width` padded map of `channels` channels.
    pub const fn new(height: usize, width: usize, channels: usize, heads: usize, window: usize) -> Self {
        Self {
            height,
            width,
            channels,
            heads,
            window,
            shift: 0,
        }
    }

    /// The same shape with shift `shift` (SW-MSA).
    pub const fn with_shift(mut self, shift: usize) -> Self {
        self.shift = shift;
        self
    }

    /// Checks the shape: nothing zero, `E % heads == 0`, `Hp % w == Wp % w == 0`, `shift < w`,
    /// `w ≤ MAX_WINDOW`, `E / heads ≤ MAX_DOT_LEN`.
    pub fn check(&self) -> Result<(), KernelError> {
        nonzero(self.height, Dim::InputHeight)?;
        nonzero(self.width, Dim::InputWidth)?;
        nonzero(self.channels, Dim::InputChannels)?;
        nonzero(self.heads, Dim::Heads)?;
        nonzero(self.window, Dim::Window)?;
        if self.window > MAX_WINDOW {
            return Err(KernelError::DimensionTooLarge {
                dim: Dim::Window,
                max: MAX_WINDOW,
            });
        }
        if !self.channels.is_multiple_of(self.heads) {
            return Err(KernelError::NotDivisible {
                dim: Dim::InputChannels,
                divisor: self.heads,
            });
        }
        if self.channels / self.heads > MAX_DOT_LEN {
            return Err(KernelError::DimensionTooLarge {
                dim: Dim::HeadDim,
                max: MAX_DOT_LEN,
            });
        }
        for (size, dim) in [(self.height, Dim::InputHeight), (self.width, Dim::InputWidth)] {
            if !size.is_multiple_of(self.window) {
                return Err(KernelError::NotDivisible {
                    dim,
                    divisor: self.window,
                });
            }
        }
        if self.shift >= self.window {
            return Err(KernelError::InvalidShift {
                shift: self.shift,
                window: self.window,
            });
        }
        Ok(())
    }

    /// Channels per head, `E / heads` (0 when `heads` is 0).
    pub fn head_dim(&self) -> usize {
        self.channels.checked_div(self.heads).unwrap_or(0)
    }

    /// Tokens per window, `w²` (saturating).
    pub fn tokens(&self) -> usize {
        self.window.saturating_mul(self.window)
    }

    /// Length of `qk`: `Hp · Wp · 2E`.
    pub fn qk_len(&self) -> Result<usize, KernelError> {
        checked_len(Buffer::Input, &[self.height, self.width, self.channels, 2])
    }

    /// Length of `v` and of the output: `Hp · Wp · E`.
    pub fn v_len(&self) -> Result<usize, KernelError> {
        checked_len(Buffer::InputB, &[self.height, self.width, self.channels])
    }

    /// Length of the relative-position bias table: `(2w − 1)² · heads`.
    pub fn bias_len(&self) -> Result<usize, KernelError> {
        let span = self.window.saturating_mul(2).saturating_sub(1);
        checked_len(Buffer::Bias, &[span, span, self.heads])
    }
}

/// Quantized parameters of [`window_attention_s8`].
#[derive(Clone, Copy, Debug)]
pub struct WindowAttentionParams<'a> {
    /// Relative-position bias in the logit domain, `[(2w − 1)²][heads]` row-major (index
    /// `(Δy + w − 1)·(2w − 1) + (Δx + w − 1)`, Δ = query − key), from
    /// [`super::softmax::logit_from_real`] of the float table.
    pub bias: &'a [i32],
    /// Zero point of `qk` (q and k share it), in `[-128, 127]`.
    pub qk_zero_point: i32,
    /// Zero point of `v`, in `[-128, 127]`.
    pub v_zero_point: i32,
    /// Output zero point, in `[-128, 127]`.
    pub output_zero_point: i32,
    /// `scale · s_qk² · 2^10` with `scale = (E / heads)^−1/2` ([`super::softmax::logit_multiplier`]).
    pub logit_multiplier: Multiplier,
    /// `s_v / (65535 · s_out)` ([`super::softmax::prob_output_multiplier`]).
    pub output_multiplier: Multiplier,
    /// Added to the logit where the query's and the key's regions differ (shift > 0 only);
    /// [`super::softmax::MASK_LOGIT`] (−100 nats) in the network.
    pub mask_logit: i32,
    /// Output clamp ([`OutputRange::FULL`] in the network).
    pub range: OutputRange,
}

/// Scratch bytes [`window_attention_s8`] needs: one row of logits (i32) and one row of
/// probabilities (u16), `6 · w²` (saturating; 294 for w = 7).
pub fn window_attention_scratch_bytes(shape: &WindowAttentionShape) -> usize {
    shape.tokens().saturating_mul(6)
}

/// Window attention (W-MSA / SW-MSA): see the [module documentation](self) for the exact
/// arithmetic. `qk` is `[Hp][Wp][2E]`, `v` and `output` are `[Hp][Wp][E]`, `scratch` holds at
/// least [`window_attention_scratch_bytes`] bytes. All arguments are checked before any output is
/// written.
///
/// The same as [`window_attention_s8_rows`] on all `Hp` rows.
pub fn window_attention_s8(
    shape: &WindowAttentionShape,
    params: &WindowAttentionParams<'_>,
    qk: &[i8],
    v: &[i8],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    window_attention_s8_rows(shape, params, qk, v, 0..shape.height, output, scratch)
}

/// Checks every argument of a window attention writing the output rows `rows` into a part of
/// `out_len` codes, with `scratch = (required, passed)` bytes: the checks of
/// [`window_attention_s8_rows`], in its order, shared by every implementation so that all reject
/// the same calls with the same error.
pub(crate) fn check_window_attention(
    shape: &WindowAttentionShape,
    params: &WindowAttentionParams<'_>,
    qk: &[i8],
    v: &[i8],
    rows: &Range<usize>,
    out_len: usize,
    scratch: (usize, usize),
) -> Result<(), KernelError> {
    shape.check()?;
    check_len(Buffer::Input, shape.qk_len()?, qk.len())?;
    check_len(Buffer::InputB, shape.v_len()?, v.len())?;
    check_len(Buffer::Bias, shape.bias_len()?, params.bias.len())?;
    check_part(rows, shape.height)?;
    // rows.len() ≤ Hp, so this product is at most `v_len`, which fits.
    check_len(Buffer::Output, rows.len() * shape.width * shape.channels, out_len)?;
    check_scratch(scratch.0, scratch.1)?;
    check_zero_point(Operand::Input, params.qk_zero_point)?;
    check_zero_point(Operand::InputB, params.v_zero_point)?;
    check_zero_point(Operand::Output, params.output_zero_point)?;
    check_multiplier(params.logit_multiplier, Operand::Input)?;
    check_multiplier(params.output_multiplier, Operand::Output)?;
    params.range.check()
}

/// Window attention of the output pixel rows `rows` (rows of the padded map in the **original**,
/// un-rolled frame, `rows.end ≤ Hp`): the bytes [`window_attention_s8`] writes to
/// `output[rows.start · Wp · E .. rows.end · Wp · E]`, written to `out_rows` (exactly
/// `rows.len() · Wp · E` codes). `qk` and `v` are the whole `[Hp][Wp][2E]` and `[Hp][Wp][E]`
/// maps, `scratch` holds at least [`window_attention_scratch_bytes`] bytes. All arguments are
/// checked before any output is written; an empty part is accepted and writes nothing; a part
/// outside `0..Hp` is [`KernelError::PartRange`].
///
/// **Why the split is by original rows.** With a shift, one window's tokens come from original rows
/// `(wy·w + s .. wy·w + s + w) mod Hp`, which wraps around the map for the last window row, so the
/// outputs of a band of windows are not one contiguous slice. Every query token's output depends
/// only on the inputs (its window's keys and values), not on other outputs, so a part may
/// compute any subset of the queries of a window: a part here computes the queries whose original
/// position lies in `rows`, whatever window they belong to, with the per-query arithmetic of the
/// module documentation. The parts of a split of `0..Hp` into consecutive ranges thus own
/// consecutive, disjoint subslices of the output (`split_at_mut`), and their concatenation is the
/// full output.
pub fn window_attention_s8_rows(
    shape: &WindowAttentionShape,
    params: &WindowAttentionParams<'_>,
    qk: &[i8],
    v: &[i8],
    rows: Range<usize>,
    out_rows: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    check_window_attention(
        shape,
        params,
        qk,
        v,
        &rows,
        out_rows.len(),
        (window_attention_scratch_bytes(shape), scratch.len()),
    )?;

    let &WindowAttentionShape {
        height,
        width,
        channels: e,
        heads,
        window: w,
        shift,
    } = shape;
    let hd = e / heads;
    let n = w * w;
    let span = 2 * w - 1;
    let (logit_buf, prob_buf) = scratch[..6 * n].split_at_mut(4 * n);
    let (zq, zv) = (params.qk_zero_point, params.v_zero_point);
    let (z_out, lo, hi) = (params.output_zero_point, params.range.lo, params.range.hi);
    let region = |p: usize, size: usize| -> usize {
        if p < size - w {
            0
        } else if p < size - shift {
            1
        } else {
            2
        }
    };
    for (y, out_row) in rows.zip(out_rows.chunks_exact_mut(width * e)) {
        // Rolled row of original row y (shift < w ≤ Hp): its window row and token row.
        let ry = (y + height - shift) % height;
        let wy = ry / w;
        for (x, out_px) in out_row.chunks_exact_mut(e).enumerate() {
            let rx = (x + width - shift) % width;
            let wx = rx / w;
            let i = (ry % w) * w + rx % w;
            // Token t of window (wy, wx): (original pixel index, region id).
            let token = |t: usize| -> (usize, usize) {
                let (ry, rx) = (wy * w + t / w, wx * w + t % w);
                let (y, x) = ((ry + shift) % height, (rx + shift) % width);
                (y * width + x, region(ry, height) * 3 + region(rx, width))
            };
            let (pi, ri) = token(i);
            for h in 0..heads {
                let qi = &qk[pi * 2 * e + h * hd..][..hd];
                for j in 0..n {
                    let (pj, rj) = token(j);
                    let kj = &qk[pj * 2 * e + e + h * hd..][..hd];
                    // |acc| ≤ hd · 255² ≤ i32::MAX (hd ≤ MAX_DOT_LEN, checked).
                    let acc: i32 = qi
                        .iter()
                        .zip(kj)
                        .map(|(&a, &b)| (a as i32 - zq) * (b as i32 - zq))
                        .sum();
                    let idx = (i / w + w - 1 - j / w) * span + (i % w + w - 1 - j % w);
                    let mut l = scale_rounded(acc, params.logit_multiplier) + params.bias[idx * heads + h] as i64;
                    if shift > 0 && ri != rj {
                        l += params.mask_logit as i64;
                    }
                    write_i32(logit_buf, j, sat_i32(l));
                }
                softmax_row_by(
                    n,
                    |j| read_i32(logit_buf, j),
                    |j, p| prob_buf[2 * j..2 * j + 2].copy_from_slice(&p.to_le_bytes()),
                );
                let out = &mut out_px[h * hd..][..hd];
                for (c, o) in out.iter_mut().enumerate() {
                    // |acc| ≤ (65535 + n/2) · 255 < 2^28 (n ≤ MAX_WINDOW², softmax row sum).
                    let mut acc = 0i32;
                    for j in 0..n {
                        let (pj, _) = token(j);
                        acc += read_u16(prob_buf, j) as i32 * (v[pj * e + h * hd + c] as i32 - zv);
                    }
                    *o = requantize(acc, params.output_multiplier, z_out, lo, hi) as i8;
                }
            }
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// CTA attention

/// Shape of the CTA attention kernels: an `height × width` token grid (`N = height · width`,
/// token `n = y·width + x`) with `channels` channels (`d` of Q and K for the matrix, `C` of V for
/// the application).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AttentionShape {
    /// Grid height `H`.
    pub height: usize,
    /// Grid width `W`.
    pub width: usize,
    /// Channels per token.
    pub channels: usize,
}

impl AttentionShape {
    /// An `height × width` grid of `channels`-channel tokens.
    pub const fn new(height: usize, width: usize, channels: usize) -> Self {
        Self {
            height,
            width,
            channels,
        }
    }

    fn check(&self) -> Result<(), KernelError> {
        nonzero(self.height, Dim::InputHeight)?;
        nonzero(self.width, Dim::InputWidth)?;
        nonzero(self.channels, Dim::InputChannels)
    }

    /// Tokens `N = H · W`.
    pub fn tokens(&self) -> Result<usize, KernelError> {
        checked_len(Buffer::Input, &[self.height, self.width])
    }

    /// Length of a `[H][W][channels]` tensor.
    pub fn tensor_len(&self) -> Result<usize, KernelError> {
        checked_len(Buffer::Input, &[self.height, self.width, self.channels])
    }

    /// Length of the attention matrix, `N²`.
    pub fn matrix_len(&self) -> Result<usize, KernelError> {
        let n = self.tokens()?;
        checked_len(Buffer::Output, &[n, n])
    }
}

/// Quantized parameters of [`attention_matrix_s8`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AttentionMatrixParams {
    /// Zero point of Q, in `[-128, 127]`.
    pub q_zero_point: i32,
    /// Zero point of K, in `[-128, 127]`.
    pub k_zero_point: i32,
    /// `s_q · s_k · scale · 2^10` ([`super::softmax::logit_multiplier`]; `scale = d^−1/2`).
    pub logit_multiplier: Multiplier,
}

/// Scratch bytes [`attention_matrix_s8`] needs: one row of logits, `4 · N` (saturating; 19 200
/// for N = 4800).
pub fn attention_matrix_scratch_bytes(shape: &AttentionShape) -> usize {
    shape.height.saturating_mul(shape.width).saturating_mul(4)
}

/// `A = softmax_rows((Q · s) Kᵀ)`: see the [module documentation](self). `q` and `k` are
/// `[H][W][d]`, `a` is `[N][N]` (row = query), `scratch` holds at least
/// [`attention_matrix_scratch_bytes`] bytes. All arguments are checked before `a` is written.
///
/// The same as [`attention_matrix_s8_rows`] on all `N` rows.
pub fn attention_matrix_s8(
    shape: &AttentionShape,
    params: &AttentionMatrixParams,
    q: &[i8],
    k: &[i8],
    a: &mut [u16],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let n = shape.height.saturating_mul(shape.width);
    attention_matrix_s8_rows(shape, params, q, k, 0..n, a, scratch)
}

/// Checks every argument of an attention matrix writing the rows `rows` into a part of `a_len`
/// probabilities, with `scratch = (required, passed)` bytes: the checks of
/// [`attention_matrix_s8_rows`], in its order, shared by every implementation. Returns `N`.
pub(crate) fn check_attention_matrix(
    shape: &AttentionShape,
    params: &AttentionMatrixParams,
    q: &[i8],
    k: &[i8],
    rows: &Range<usize>,
    a_len: usize,
    scratch: (usize, usize),
) -> Result<usize, KernelError> {
    shape.check()?;
    if shape.channels > MAX_DOT_LEN {
        return Err(KernelError::DimensionTooLarge {
            dim: Dim::InputChannels,
            max: MAX_DOT_LEN,
        });
    }
    let len = shape.tensor_len()?;
    check_len(Buffer::Input, len, q.len())?;
    check_len(Buffer::InputB, len, k.len())?;
    // N² must fit a usize even for a part (the whole matrix is what the rows belong to).
    shape.matrix_len()?;
    let n = shape.tokens()?;
    check_part(rows, n)?;
    // rows.len() ≤ N, so this product is at most N², which fits.
    check_len(Buffer::Output, rows.len() * n, a_len)?;
    check_scratch(scratch.0, scratch.1)?;
    check_zero_point(Operand::Input, params.q_zero_point)?;
    check_zero_point(Operand::InputB, params.k_zero_point)?;
    check_multiplier(params.logit_multiplier, Operand::Input)?;
    Ok(n)
}

/// Rows `rows` (query tokens, `rows.end ≤ N`) of `A = softmax_rows((Q · s) Kᵀ)`: the
/// probabilities [`attention_matrix_s8`] writes to `a[rows.start · N .. rows.end · N]`, written
/// to `a_rows` (exactly `rows.len() · N` entries). `q` and `k` are the whole `[H][W][d]` tensors,
/// `scratch` holds at least [`attention_matrix_scratch_bytes`] bytes. All arguments are checked
/// before `a_rows` is written (`N²` must fit a `usize`, as for the whole matrix); an empty part is
/// accepted; a part outside `0..N` is [`KernelError::PartRange`].
pub fn attention_matrix_s8_rows(
    shape: &AttentionShape,
    params: &AttentionMatrixParams,
    q: &[i8],
    k: &[i8],
    rows: Range<usize>,
    a_rows: &mut [u16],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let n = check_attention_matrix(
        shape,
        params,
        q,
        k,
        &rows,
        a_rows.len(),
        (attention_matrix_scratch_bytes(shape), scratch.len()),
    )?;

    let d = shape.channels;
    let logit_buf = &mut scratch[..4 * n];
    let (zq, zk) = (params.q_zero_point, params.k_zero_point);
    for (i, row) in rows.zip(a_rows.chunks_exact_mut(n)) {
        let qi = &q[i * d..][..d];
        for (j, kj) in k.chunks_exact(d).enumerate() {
            // |acc| ≤ d · 255² ≤ i32::MAX (d ≤ MAX_DOT_LEN, checked).
            let acc: i32 = qi
                .iter()
                .zip(kj)
                .map(|(&x, &y)| (x as i32 - zq) * (y as i32 - zk))
                .sum();
            write_i32(logit_buf, j, sat_i32(scale_rounded(acc, params.logit_multiplier)));
        }
        softmax_row_by(n, |j| read_i32(logit_buf, j), |j, p| row[j] = p);
    }
    Ok(())
}

/// Quantized parameters of [`attention_apply_s8`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AttentionApplyParams {
    /// Zero point of V, in `[-128, 127]`.
    pub v_zero_point: i32,
    /// Output zero point, in `[-128, 127]`.
    pub output_zero_point: i32,
    /// `s_v / (65535 · s_out)` ([`super::softmax::prob_output_multiplier`]).
    pub output_multiplier: Multiplier,
    /// Output clamp.
    pub range: OutputRange,
}

/// Scratch bytes [`attention_apply_s8`] needs: 0.
pub fn attention_apply_scratch_bytes(_shape: &AttentionShape) -> usize {
    0
}

/// `out = A · V`: see the [module documentation](self). `a` is `[N][N]`, `v` and `output` are
/// `[H][W][C]`. Every row sum of `a` is checked against the int32 accumulator before `output` is
/// written ([`KernelError::RowSumOverflow`]).
///
/// The same as [`attention_apply_s8_rows`] on all `N` rows (so every row of `a` is checked).
pub fn attention_apply_s8(
    shape: &AttentionShape,
    params: &AttentionApplyParams,
    a: &[u16],
    v: &[i8],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let n = shape.height.saturating_mul(shape.width);
    attention_apply_s8_rows(shape, params, a, v, 0..n, output, scratch)
}

/// Checks every argument of an attention application writing the rows `rows` into a part of
/// `out_len` codes, with `scratch = (required, passed)` bytes: the checks of
/// [`attention_apply_s8_rows`], in its order (the row sums of the rows in `rows` last), shared by
/// every implementation. Returns `N`.
pub(crate) fn check_attention_apply(
    shape: &AttentionShape,
    params: &AttentionApplyParams,
    a: &[u16],
    v: &[i8],
    rows: &Range<usize>,
    out_len: usize,
    scratch: (usize, usize),
) -> Result<usize, KernelError> {
    shape.check()?;
    check_len(Buffer::Input, shape.matrix_len()?, a.len())?;
    let len = shape.tensor_len()?;
    check_len(Buffer::InputB, len, v.len())?;
    let n = shape.tokens()?;
    check_part(rows, n)?;
    // rows.len() ≤ N, so this product is at most N · C, which fits.
    check_len(Buffer::Output, rows.len() * shape.channels, out_len)?;
    check_scratch(scratch.0, scratch.1)?;
    check_zero_point(Operand::InputB, params.v_zero_point)?;
    check_zero_point(Operand::Output, params.output_zero_point)?;
    check_multiplier(params.output_multiplier, Operand::Output)?;
    params.range.check()?;
    let v_max = max_centered(params.v_zero_point) as u64;
    for row in rows.clone() {
        // In u32 per 2^16 entries (≤ 2^16 · 65535 < 2^32), which vectorises (u16 lanes widened
        // to u32, not u64): every run reads every row of every matrix.
        let sum: u64 = a[row * n..][..n]
            .chunks(1 << 16)
            .map(|c| c.iter().map(|&p| p as u32).sum::<u32>() as u64)
            .sum();
        if sum.saturating_mul(v_max) > i32::MAX as u64 {
            return Err(KernelError::RowSumOverflow { row });
        }
    }
    Ok(n)
}

/// Rows `rows` (query tokens, `rows.end ≤ N`) of `out = A · V`: the codes [`attention_apply_s8`]
/// writes to `output[rows.start · C .. rows.end · C]`, written to `out_rows` (exactly
/// `rows.len() · C` codes). `a` is still the whole `[N][N]` matrix and `v` the whole `[H][W][C]`
/// tensor. The row-sum check ([`KernelError::RowSumOverflow`], absolute row index) covers the rows
/// of the part only: the rows this call computes. The full-range call
/// ([`attention_apply_s8`]) checks every row, as before. All arguments are checked before
/// `out_rows` is written; an empty part is accepted; a part outside `0..N` is
/// [`KernelError::PartRange`]. `scratch` holds at least [`attention_apply_scratch_bytes`] (0) bytes.
pub fn attention_apply_s8_rows(
    shape: &AttentionShape,
    params: &AttentionApplyParams,
    a: &[u16],
    v: &[i8],
    rows: Range<usize>,
    out_rows: &mut [i8],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let n = check_attention_apply(
        shape,
        params,
        a,
        v,
        &rows,
        out_rows.len(),
        (attention_apply_scratch_bytes(shape), scratch.len()),
    )?;

    let c = shape.channels;
    let zv = params.v_zero_point;
    let (z_out, lo, hi) = (params.output_zero_point, params.range.lo, params.range.hi);
    for (r, out) in a[rows.start * n..rows.end * n]
        .chunks_exact(n)
        .zip(out_rows.chunks_exact_mut(c))
    {
        for (ch, o) in out.iter_mut().enumerate() {
            // |acc| ≤ v_max · Σ_m A[n][m] ≤ i32::MAX (checked above) for every partial sum.
            let mut acc = 0i32;
            for (m, &p) in r.iter().enumerate() {
                acc += p as i32 * (v[m * c + ch] as i32 - zv);
            }
            *o = requantize(acc, params.output_multiplier, z_out, lo, hi) as i8;
        }
    }
    Ok(())
}
