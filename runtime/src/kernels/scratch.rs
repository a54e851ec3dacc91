//! Scratch sizes and layouts of every kernel path, in one arch-neutral module: the converter plans
//! the scratch of every path into the blob, whichever machine it runs on, so no size may depend on
//! the host's architecture, and every path carves its regions with the same [`Carver`].
//!
//! The planning functions ([`conv2d_bytes`], [`attention_matrix_bytes`], [`attention_apply_bytes`],
//! [`window_attention_bytes`]) give the bytes one worker's slot must hold so that the op runs on
//! *any* path (the largest of the reference's and the packed paths' needs). Every other op family
//! needs no scratch on any path. The `*Layout` types are the regions of the packed (SIMD) paths:
//! the x86 and Arm kernels carve the same regions, each packed operand fitting its region.

use crate::kernels::packed::{panel_pixels, PackedLayout, PANEL_MR};
use crate::kernels::reference::attention::{
    attention_apply_scratch_bytes, attention_matrix_scratch_bytes, window_attention_scratch_bytes, AttentionShape,
    WindowAttentionShape,
};
use crate::kernels::reference::winograd::{WinogradLayout, WINOGRAD_NR};
use crate::kernels::Conv2dShape;

/// Rows of one micro-kernel tile.
pub const MR: usize = 6;

/// Alignment of every scratch region.
pub(crate) const ALIGN: usize = 32;

// ---------------------------------------------------------------------------------------------
// Scratch carving

/// Element types a scratch region may hold: plain integers (every bit pattern is a value) with an
/// alignment that divides [`ALIGN`].
pub(crate) trait Plain: Copy {}
impl Plain for u8 {}
impl Plain for i16 {}
impl Plain for u16 {}
impl Plain for i32 {}
impl Plain for usize {}

/// Scratch bytes of a region of `count` `T`s, alignment slack included (saturating).
pub(crate) fn region_bytes<T: Plain>(count: usize) -> usize {
    count
        .saturating_mul(core::mem::size_of::<T>())
        .saturating_add(ALIGN - 1)
}

/// Cuts typed, aligned regions off the front of a byte slice.
pub(crate) struct Carver<'a> {
    rest: &'a mut [u8],
}

impl<'a> Carver<'a> {
    pub(crate) fn new(buf: &'a mut [u8]) -> Self {
        Self { rest: buf }
    }

    /// The next region of `count` `T`s, aligned to [`ALIGN`]; `None` when the slice is too short
    /// (never after the scratch check: the layouts below take at most their `region_bytes`).
    pub(crate) fn take<T: Plain>(&mut self, count: usize) -> Option<&'a mut [T]> {
        let rest = core::mem::take(&mut self.rest);
        let pad = rest.as_ptr().addr().wrapping_neg() & (ALIGN - 1);
        let bytes = count.checked_mul(core::mem::size_of::<T>())?;
        let (_, tail) = rest.split_at_mut_checked(pad)?;
        let (region, rest) = tail.split_at_mut_checked(bytes)?;
        self.rest = rest;
        // SAFETY: `region` is `count · size_of::<T>()` bytes borrowed mutably for 'a (split off
        // `rest`, so disjoint from every other region); its start is aligned to ALIGN, a multiple
        // of `align_of::<T>()` (`T: Plain`), and every bit pattern is a valid `T`.
        Some(unsafe { core::slice::from_raw_parts_mut(region.as_mut_ptr().cast::<T>(), count) })
    }
}

/// `x` rounded up to a multiple of `m` (saturating).
pub(crate) fn round_up(x: usize, m: usize) -> usize {
    x.div_ceil(m).saturating_mul(m)
}

/// The scratch regions of the packed attention application.
pub(crate) struct ApplyLayout {
    /// Key pairs `⌈N/2⌉`.
    pub(crate) kp: usize,
    /// Channels rounded up to 8.
    pub(crate) c8: usize,
}

impl ApplyLayout {
    pub(crate) fn of(shape: &AttentionShape) -> Self {
        let n = shape.height.saturating_mul(shape.width);
        Self {
            kp: n.div_ceil(2),
            c8: round_up(shape.channels, 8),
        }
    }

    pub(crate) fn bytes(&self) -> usize {
        region_bytes::<i16>(self.kp.saturating_mul(2).saturating_mul(self.c8))
            .saturating_add(region_bytes::<i32>(self.c8))
            .saturating_add(region_bytes::<i16>(self.kp.saturating_mul(2 * MR)))
    }
}

/// Scratch bytes the packed (SIMD) attention application needs: `V − z_v` packed in i16 pairs
/// (`2 · ⌈N/2⌉ · C₈ · 2` bytes, `C₈ = C` rounded up to 8), the column constants (`4 · C₈`), one
/// tile of [`MR`] rows of `A − 32768` in i16 (`MR · 2 · ⌈N/2⌉ · 2`) and 32 bytes of alignment
/// slack per region (saturating): 1 287 005 bytes for N = 4800, C = 128; 116 381 for N = 432. The
/// same for every part (`V` is packed whole by each call).
pub fn attention_apply_packed_bytes(shape: &AttentionShape) -> usize {
    ApplyLayout::of(shape).bytes()
}

/// The scratch regions of the packed attention matrix.
pub(crate) struct MatrixLayout {
    /// Channel pairs `⌈d/2⌉`.
    pub(crate) dp: usize,
    /// Tokens rounded up to 8.
    pub(crate) n8: usize,
}

impl MatrixLayout {
    pub(crate) fn of(shape: &AttentionShape) -> Self {
        let n = shape.height.saturating_mul(shape.width);
        Self {
            dp: shape.channels.div_ceil(2),
            n8: round_up(n, 8),
        }
    }

    pub(crate) fn bytes(&self) -> usize {
        region_bytes::<i16>(self.dp.saturating_mul(2).saturating_mul(self.n8))
            .saturating_add(region_bytes::<i16>(self.dp.saturating_mul(2 * MR)))
            .saturating_add(region_bytes::<i32>(self.n8.saturating_mul(MR)))
    }
}

/// Scratch bytes the packed (SIMD) attention matrix needs: `K − z_k` packed in i16 pairs
/// (`2 · ⌈d/2⌉ · N₈ · 2` bytes, `N₈ = N` rounded up to 8), one tile of [`MR`] rows of `Q − z_q`
/// (`MR · 2 · ⌈d/2⌉ · 2`), [`MR`] rows of logits (`MR · N₈ · 4`) and 32 bytes of alignment slack
/// per region (saturating): 1 345 629 bytes for N = 4800, d = 128; 38 493 for N = 432, d = 32. The
/// same for every part (`K` is packed whole by each call).
pub fn attention_matrix_packed_bytes(shape: &AttentionShape) -> usize {
    MatrixLayout::of(shape).bytes()
}

/// The scratch regions of the packed window attention.
pub(crate) struct WindowLayout {
    /// Tokens per window `n = w²`.
    pub(crate) n: usize,
    /// `n` rounded up to 8.
    pub(crate) n8: usize,
    /// Key pairs `⌈n/2⌉`.
    pub(crate) np: usize,
    /// Head-channel pairs `⌈hd/2⌉`.
    pub(crate) hp: usize,
    /// Head channels rounded up to 8.
    pub(crate) hd8: usize,
    /// Entries of the bias table, `(2w − 1)² · heads`.
    pub(crate) bias: usize,
}

impl WindowLayout {
    pub(crate) fn of(shape: &WindowAttentionShape) -> Self {
        let n = shape.tokens();
        let span = shape.window.saturating_mul(2).saturating_sub(1);
        Self {
            n,
            n8: round_up(n, 8),
            np: n.div_ceil(2),
            hp: shape.head_dim().div_ceil(2),
            hd8: round_up(shape.head_dim(), 8),
            bias: span.saturating_mul(span).saturating_mul(shape.heads),
        }
    }

    pub(crate) fn bytes(&self) -> usize {
        [
            region_bytes::<i16>(self.hp.saturating_mul(2).saturating_mul(self.n8)), // kpack
            region_bytes::<i16>(self.np.saturating_mul(2).saturating_mul(self.hd8)), // vpack
            region_bytes::<i32>(self.hd8),                                          // corr
            region_bytes::<i16>(self.hp.saturating_mul(2 * MR)),                    // xrows (q)
            region_bytes::<i32>(self.n8.saturating_mul(MR)),                        // logits
            region_bytes::<u16>(self.np.saturating_mul(2 * MR)),                    // prows
            region_bytes::<i32>(self.n8.saturating_add(8)),                         // bias row
            region_bytes::<i32>(self.n8),                                           // mask row
            region_bytes::<i32>(self.bias.saturating_add(8)),                       // bias tables
            region_bytes::<usize>(self.n),                                          // token pixels
            region_bytes::<u8>(self.n),                                             // token regions
        ]
        .iter()
        .fold(0usize, |s, &b| s.saturating_add(b))
    }
}

/// Scratch bytes the packed (SIMD) window attention needs (saturating): per window and head the
/// packed `k − z` and `v − z` (`2 · ⌈hd/2⌉ · n₈ · 2` and `2 · ⌈n/2⌉ · hd₈ · 2` bytes, `n = w²`,
/// `n₈`, `hd₈` rounded up to 8), the column constants (`4 · hd₈`), one tile of [`MR`] query rows
/// of `q − z` (`MR · 2 · ⌈hd/2⌉ · 2`), of logits (`MR · n₈ · 4`) and of probabilities
/// (`MR · 2 · ⌈n/2⌉ · 2`), a bias and a mask row (`4 · (2n₈ + 8)`), the bias tables per head,
/// reversed (`4 · ((2w − 1)² · heads + 8)`), the window's token pixels and regions (`9 · n`), and 32 bytes
/// of alignment slack per region: 21 350 bytes for w = 7, E = 512, 16 heads; 6 414 for w = 7,
/// E = 16, 2 heads.
pub fn window_attention_packed_bytes(shape: &WindowAttentionShape) -> usize {
    WindowLayout::of(shape).bytes()
}

/// Scratch bytes of one GEMM-path convolution call (per worker): the i16 im2col panel,
/// `panel_pixels · k_padded · 2`, plus 32 bytes to align it. The reference path needs none; the
/// plan reserves this for every path so one blob runs on all of them.
pub fn conv2d_bytes(shape: &Conv2dShape) -> usize {
    match PackedLayout::of(shape) {
        Ok(l) => panel_pixels(l.k_padded())
            .saturating_mul(l.k_padded())
            .saturating_mul(2)
            .saturating_add(32),
        Err(_) => 0,
    }
}

/// Winograd tiles per micro-kernel block of the paths' Winograd loops (the GEMM tile's rows).
pub const WINOGRAD_BLOCK_TILES: usize = PANEL_MR;

/// Bytes of the Winograd loops' two regions, each aligned to 32 bytes: the transformed-input
/// panel, `points · WINOGRAD_BLOCK_TILES · k_padded` i16 (`k_padded = in_c` rounded up to 4;
/// `points` 16 for `F(2×2, 3×3)`, 8 for `F(4, 5)`), and the transform-domain sums of one block of
/// 8 channels, `points · WINOGRAD_BLOCK_TILES · 8` i32.
pub fn winograd_loops_bytes(shape: &Conv2dShape) -> usize {
    let layout = WinogradLayout::of(shape);
    let kp = layout.k_padded();
    (layout.points * WINOGRAD_BLOCK_TILES)
        .saturating_mul(kp)
        .saturating_mul(2)
        .saturating_add(layout.points * WINOGRAD_BLOCK_TILES * WINOGRAD_NR * 4)
        .saturating_add(64)
}

/// Scratch bytes of one Winograd convolution call on any path: the Winograd loops' or, on a path
/// that runs the direct method on the same op, [`conv2d_bytes`].
pub fn conv2d_winograd_bytes(shape: &Conv2dShape) -> usize {
    conv2d_bytes(shape).max(winograd_loops_bytes(shape))
}

/// Scratch bytes of one attention-matrix call on any path.
pub fn attention_matrix_bytes(shape: &AttentionShape) -> usize {
    attention_matrix_scratch_bytes(shape).max(attention_matrix_packed_bytes(shape))
}

/// Scratch bytes of one attention-application call on any path.
pub fn attention_apply_bytes(shape: &AttentionShape) -> usize {
    attention_apply_scratch_bytes(shape).max(attention_apply_packed_bytes(shape))
}

/// Scratch bytes of one window-attention call on any path.
pub fn window_attention_bytes(shape: &WindowAttentionShape) -> usize {
    window_attention_scratch_bytes(shape).max(window_attention_packed_bytes(shape))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cta(h: usize, w: usize, c: usize) -> AttentionShape {
        AttentionShape {
            height: h,
            width: w,
            channels: c,
        }
    }

    fn window(e: usize, heads: usize) -> WindowAttentionShape {
        WindowAttentionShape {
            height: 14,
            width: 14,
            channels: e,
            heads,
            window: 7,
            shift: 0,
        }
    }

    /// The sizes the documentation states (and blobs were planned with) stay what they were.
    #[test]
    fn documented_scratch_sizes_are_pinned() {
        assert_eq!(attention_apply_packed_bytes(&cta(40, 120, 128)), 1_287_005);
        assert_eq!(attention_apply_packed_bytes(&cta(12, 36, 128)), 116_381);
        assert_eq!(attention_matrix_packed_bytes(&cta(40, 120, 128)), 1_345_629);
        assert_eq!(attention_matrix_packed_bytes(&cta(12, 36, 32)), 38_493);
        assert_eq!(window_attention_packed_bytes(&window(512, 16)), 21_350);
        assert_eq!(window_attention_packed_bytes(&window(16, 2)), 6_414);
        let mut conv = Conv2dShape::new(12, 36, 64, 64, 3, 3);
        conv.padding = crate::kernels::Padding::symmetric(1);
        // k = 576 → panel of 84 pixels (96 KiB of i16 rounded down to tiles of 6).
        assert_eq!(conv2d_bytes(&conv), 84 * 576 * 2 + 32);
    }
}
