//! The packed convolution weight layout the blob carries (`docs/format.md`, "Packed conv
//! weights"), and the conv scratch panel every GEMM path sizes the same way.
//!
//! # Layout `16x4`
//!
//! A convolution's weights are a matrix `W[c][k]` of `out_c` rows and `K = kernel_h · kernel_w ·
//! in_c` columns, `k = (ky · kernel_w + kx) · in_c + ic` (the OHWI order, which is also the order
//! of an im2col row). The blob stores it in blocks of [`PACK_NR`] = 16 output channels, and inside
//! a block in groups of [`PACK_KR`] = 4 consecutive `k`:
//!
//! ```text
//! packed[((cb · Kq + kq) · 16 + cl) · 4 + kr] = W[cb·16 + cl][kq·4 + kr]
//!     Kq = ceil(K / 4),  cb < ceil(out_c / 16);  entries past out_c or K are 0
//! ```
//!
//! So one 64-byte line holds 16 channels × 4 taps. That is what each ISA's micro-kernel reads
//! without reshuffling: an AVX-512 VNNI `vpdpbusd` or an Arm `sdot` takes 4 consecutive `k` of one
//! channel per 32-bit lane; the AVX2 kernel sign-extends 16 bytes (4 channels × 4 taps) to i16 and
//! multiplies them with `vpmaddwd` against a broadcast of 4 input taps. The zero padding of the
//! last block and group adds nothing to any sum.

use crate::kernels::{checked_len, Buffer, Conv2dShape, KernelError};

/// Output channels per packed block.
pub const PACK_NR: usize = 16;
/// Consecutive reduction elements per group.
pub const PACK_KR: usize = 4;

/// Pixel rows of one micro-kernel tile of the GEMM paths (the panel is a multiple of it).
pub const PANEL_MR: usize = 6;

/// Target bytes of one im2col panel (half of a 512 KiB L2, so the weights streaming through stay
/// cached too).
const PANEL_TARGET_BYTES: usize = 96 * 1024;
/// Most pixels in one panel.
const PANEL_MAX_PIXELS: usize = 16 * PANEL_MR;

/// The packed layout of one convolution's weights.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PackedLayout {
    /// Output channels.
    pub out_c: usize,
    /// Reduction length `K = kernel_h · kernel_w · in_c`.
    pub k: usize,
}

impl PackedLayout {
    /// The layout of `shape`'s weights.
    pub fn of(shape: &Conv2dShape) -> Result<Self, KernelError> {
        let k = checked_len(Buffer::Weights, &[shape.kernel_h, shape.kernel_w, shape.in_c])?;
        Ok(Self { out_c: shape.out_c, k })
    }

    /// Groups of 4 along `K`: `ceil(K / 4)`.
    pub const fn k_groups(&self) -> usize {
        self.k.div_ceil(PACK_KR)
    }

    /// `K` rounded up to a multiple of 4 (the im2col row length of the GEMM paths).
    pub const fn k_padded(&self) -> usize {
        self.k_groups() * PACK_KR
    }

    /// Blocks of 16 output channels: `ceil(out_c / 16)`.
    pub const fn blocks(&self) -> usize {
        self.out_c.div_ceil(PACK_NR)
    }

    /// Bytes of the packed weights, `blocks · 16 · k_padded` (checked).
    pub fn len(&self) -> Result<usize, KernelError> {
        checked_len(Buffer::Weights, &[self.blocks(), PACK_NR, self.k_padded()])
    }

    /// Whether the layout holds no weights (never for a valid convolution).
    pub fn is_empty(&self) -> bool {
        self.out_c == 0 || self.k == 0
    }

    /// Index of `W[c][k]` in the packed array (`c < out_c`, `k < K`).
    #[inline(always)]
    pub const fn index(&self, c: usize, k: usize) -> usize {
        (((c / PACK_NR) * self.k_groups() + k / PACK_KR) * PACK_NR + c % PACK_NR) * PACK_KR + k % PACK_KR
    }
}

/// Packs OHWI weights `ohwi[c · K + k]` into `packed` (length [`PackedLayout::len`]); every entry
/// of the padding is 0. Used by the converter and by the tests.
pub fn pack_weights(layout: &PackedLayout, ohwi: &[i8], packed: &mut [i8]) -> Result<(), KernelError> {
    let need = layout.len()?;
    crate::kernels::check_len(Buffer::Weights, layout.out_c * layout.k, ohwi.len())?;
    crate::kernels::check_len(Buffer::Output, need, packed.len())?;
    packed.fill(0);
    for c in 0..layout.out_c {
        for k in 0..layout.k {
            packed[layout.index(c, k)] = ohwi[c * layout.k + k];
        }
    }
    Ok(())
}

/// Pixels in one im2col panel of a convolution with reduction length `k_padded`: about
/// [`PANEL_TARGET_BYTES`] of i16, a multiple of [`PANEL_MR`], between one and sixteen tiles.
pub const fn panel_pixels(k_padded: usize) -> usize {
    let fit = PANEL_TARGET_BYTES / (2 * if k_padded == 0 { 1 } else { k_padded });
    let tiles = fit / PANEL_MR;
    let tiles = if tiles == 0 { 1 } else { tiles };
    let p = tiles * PANEL_MR;
    if p > PANEL_MAX_PIXELS {
        PANEL_MAX_PIXELS
    } else {
        p
    }
}
