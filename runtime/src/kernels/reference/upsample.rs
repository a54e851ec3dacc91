//! DRO's convex ×f upsampling of the inverse depth (spec 1.J), the reference of the upsampling
//! family; it agrees with the float executor's `convex_upsample`
//! (`converter/src/float/kernels.rs`) up to the roundings stated here.
//!
//! # Convex upsampling ([`convex_upsample_s16`]): exact definition
//!
//! `mask` int8 `[h][w][9·f²]` (channel `k·f² + a·f + b`, scale `s_m`; 576 channels for f = 8),
//! inverse depth int16 `[h][w]` (`real = s_inv · q`), output int16 `[f·h][f·w]` at the same scale
//! `s_inv`. For each `(y, x, a, b)`, with `c_k` the 9 mask codes and the table `E` built offline per
//! `s_m` ([`build_convex_exp_table`]: `E[d] = round(2^30 · exp(−d · s_m))`):
//!
//! ```text
//! m     = max_k c_k,    e_k = E[m − c_k]                 (m − c_k ∈ [0, 255]: the zero point cancels)
//! S     = Σ_k e_k                                        (≥ E[0] > 0)
//! tap_k = inv[y + k/3 − 1][x + k%3 − 1], 0 outside the map   (F.unfold order, zero padding)
//! num   = Σ_k e_k · tap_k                                (i64)
//! out[f·y + a][f·x + b] = ⌊(2·num + S) / (2·S)⌋             (num / S rounded, ties toward +inf)
//! ```
//!
//! The weights are normalised exactly: `num / S` is the exact convex combination of the taps with
//! weights `e_k / S`, and the one rounding is the final one. No ×f factor (inverse depth is not a
//! displacement). `|num| ≤ 9 · 2^32 · 2^15 < 2^52`; the quotient lies between the smallest and the
//! largest tap, so it always fits an int16. Against float (weights `softmax(s_m · (c − z))`) the only
//! error besides the final rounding is the table rounding, at most `2^−31` relative per weight:
//! `|out − float / s_inv| ≤ 1/2 + 9 · 32768 · 2^−30 < 0.501` steps.

use core::ops::Range;

use crate::kernels::check_part;
use crate::kernels::{check_len, check_scratch, checked_len, nonzero, Buffer, Dim, KernelError};
use crate::quant::MultiplierError;

/// Taps of convex upsampling (3 × 3).
pub const CONVEX_TAPS: usize = 9;

/// Entries of a convex-upsampling exp table: one per code difference `0 ..= 255`.
pub const CONVEX_EXP_LEN: usize = 256;

/// 1.0 in a convex-upsampling exp table (`E[0]` of [`build_convex_exp_table`]).
pub const CONVEX_EXP_ONE: u32 = 1 << 30;

// ---------------------------------------------------------------------------------------------
// Convex upsampling

/// Shape of convex upsampling: an `height × width` inverse-depth map upsampled by `factor`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvexUpsampleShape {
    /// Input height `h`.
    pub height: usize,
    /// Input width `w`.
    pub width: usize,
    /// Upsampling factor `f` (8 in the network).
    pub factor: usize,
}

impl ConvexUpsampleShape {
    /// An `height × width` map upsampled by `factor`.
    pub const fn new(height: usize, width: usize, factor: usize) -> Self {
        Self { height, width, factor }
    }

    fn check(&self) -> Result<(), KernelError> {
        nonzero(self.height, Dim::InputHeight)?;
        nonzero(self.width, Dim::InputWidth)?;
        nonzero(self.factor, Dim::Factor)
    }

    /// Mask channels `9 · f²` (576 for f = 8).
    pub fn mask_channels(&self) -> Result<usize, KernelError> {
        checked_len(Buffer::Input, &[CONVEX_TAPS, self.factor, self.factor])
    }

    /// Length of the mask, `h · w · 9f²`.
    pub fn mask_len(&self) -> Result<usize, KernelError> {
        checked_len(Buffer::Input, &[self.height, self.width, self.mask_channels()?])
    }

    /// Length of the output, `f·h · f·w`.
    pub fn output_len(&self) -> Result<usize, KernelError> {
        checked_len(Buffer::Output, &[self.height, self.width, self.factor, self.factor])
    }
}

/// Parameters of [`convex_upsample_s16`].
#[derive(Clone, Copy, Debug)]
pub struct ConvexUpsampleParams<'a> {
    /// `E[d] ≈ 2^30 · exp(−d · s_m)` for the mask scale `s_m` ([`build_convex_exp_table`]);
    /// `E[0]` must be positive.
    pub exp_table: &'a [u32; CONVEX_EXP_LEN],
}

/// Offline (converter side, f64): the exp table of a mask with scale `s_m`,
/// `E[d] = round(2^30 · exp(−d · s_m))` (half away from zero), so `E[0] = 2^30`. A scale that is
/// negative or not finite is refused.
pub fn build_convex_exp_table(s_m: f64) -> Result<[u32; CONVEX_EXP_LEN], MultiplierError> {
    if !(s_m.is_finite() && s_m >= 0.0) {
        return Err(MultiplierError::NotFiniteOrNegative(s_m));
    }
    let mut table = [0u32; CONVEX_EXP_LEN];
    for (d, t) in table.iter_mut().enumerate() {
        // In [0, 2^30]: exact in f64 and in u32.
        *t = libm::round(CONVEX_EXP_ONE as f64 * libm::exp(-(d as f64) * s_m)) as u32;
    }
    Ok(table)
}

/// Scratch bytes [`convex_upsample_s16`] needs: 0.
pub fn convex_upsample_scratch_bytes(_shape: &ConvexUpsampleShape) -> usize {
    0
}

/// Convex ×f upsampling of an int16 inverse depth: see the [module documentation](self). `mask` is
/// `[h][w][9f²]`, `inv` is `[h][w]`, `output` is `[f·h][f·w]` (same scale as `inv`). All arguments
/// are checked before any output is written.
///
/// The same as [`convex_upsample_s16_part`] on all `f · h` output rows.
pub fn convex_upsample_s16(
    shape: &ConvexUpsampleShape,
    params: &ConvexUpsampleParams<'_>,
    mask: &[i8],
    inv: &[i16],
    output: &mut [i16],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    let rows = shape.factor.saturating_mul(shape.height);
    convex_upsample_s16_part(shape, params, mask, inv, 0..rows, output, scratch)
}

/// Checks every argument of a convex upsampling writing the output rows `rows` into a part of
/// `out_len` values, with `scratch = (required, passed)` bytes: the checks of
/// [`convex_upsample_s16_part`], in its order, shared by every implementation.
pub(crate) fn check_convex_upsample(
    shape: &ConvexUpsampleShape,
    params: &ConvexUpsampleParams<'_>,
    mask_len: usize,
    inv_len: usize,
    rows: &Range<usize>,
    out_len: usize,
    scratch: (usize, usize),
) -> Result<(), KernelError> {
    shape.check()?;
    check_len(Buffer::Input, shape.mask_len()?, mask_len)?;
    check_len(
        Buffer::InputB,
        checked_len(Buffer::InputB, &[shape.height, shape.width])?,
        inv_len,
    )?;
    shape.output_len()?;
    // f·h and f·w divide the output length (which fits), so they and the part's length fit.
    check_part(rows, shape.factor * shape.height)?;
    check_len(Buffer::Output, rows.len() * shape.factor * shape.width, out_len)?;
    check_scratch(scratch.0, scratch.1)?;
    if params.exp_table[0] == 0 {
        return Err(KernelError::InvalidExpTable);
    }
    Ok(())
}

/// Output rows `rows` (`rows.end ≤ f · h`) of [`convex_upsample_s16`]: the values it writes to
/// `output[rows.start · f·w .. rows.end · f·w]`, written to `out_part` (exactly `rows.len() · f·w`
/// values), with the same arithmetic per value. `mask` and `inv` are the whole inputs. All
/// arguments are checked before `out_part` is written; an empty part is accepted; a part outside
/// `0..f · h` is [`KernelError::PartRange`].
pub fn convex_upsample_s16_part(
    shape: &ConvexUpsampleShape,
    params: &ConvexUpsampleParams<'_>,
    mask: &[i8],
    inv: &[i16],
    rows: Range<usize>,
    out_part: &mut [i16],
    scratch: &mut [u8],
) -> Result<(), KernelError> {
    check_convex_upsample(
        shape,
        params,
        mask.len(),
        inv.len(),
        &rows,
        out_part.len(),
        (convex_upsample_scratch_bytes(shape), scratch.len()),
    )?;

    let ConvexUpsampleShape {
        height,
        width,
        factor: f,
    } = *shape;
    let mc = CONVEX_TAPS * f * f;
    let table = params.exp_table;
    let out_w = f * width;
    for (oy, out_row) in rows.zip(out_part.chunks_exact_mut(out_w)) {
        let (y, a) = (oy / f, oy % f);
        for x in 0..width {
            let mut taps = [0i64; CONVEX_TAPS];
            for (k, t) in taps.iter_mut().enumerate() {
                let (ty, tx) = ((y + k / 3) as isize - 1, (x + k % 3) as isize - 1);
                if ty >= 0 && tx >= 0 && (ty as usize) < height && (tx as usize) < width {
                    *t = inv[ty as usize * width + tx as usize] as i64;
                }
            }
            let m = &mask[(y * width + x) * mc..][..mc];
            for b in 0..f {
                let code = |k: usize| m[k * f * f + a * f + b] as i32;
                let max = (0..CONVEX_TAPS).map(code).fold(i32::MIN, i32::max);
                let (mut num, mut den) = (0i64, 0i64);
                for (k, &t) in taps.iter().enumerate() {
                    let e = table[(max - code(k)) as usize] as i64;
                    num += e * t;
                    den += e;
                }
                // den ≥ E[0] > 0; the quotient lies between the smallest and largest tap.
                let val = (2 * num + den).div_euclid(2 * den);
                out_row[f * x + b] = val.clamp(i16::MIN as i64, i16::MAX as i64) as i16;
            }
        }
    }
    Ok(())
}
