//! The scratch layouts of the AVX2 attention kernels ([`super::attention`]), compiled on every
//! target: the converter plans the scratch of every path into the blob, whichever machine it runs
//! on, so these sizes cannot depend on the host's architecture.

use crate::kernels::reference::attention::{AttentionShape, WindowAttentionShape};

/// Rows of one micro-kernel tile.
pub const MR: usize = 6;

/// Columns of one micro-kernel tile (two registers of 8 i32 lanes).
#[cfg(target_arch = "x86_64")]
pub(crate) const NR: usize = 16;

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
#[cfg(any(target_arch = "x86_64", target_arch = "aarch64"))]
pub(crate) struct Carver<'a> {
    rest: &'a mut [u8],
}

#[cfg(any(target_arch = "x86_64", target_arch = "aarch64"))]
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

/// The scratch regions of the AVX2 application.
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

/// Scratch bytes [`attention_apply_s8_rows_avx2`] needs: `V − z_v` packed in i16 pairs
/// (`2 · ⌈N/2⌉ · C₈ · 2` bytes, `C₈ = C` rounded up to 8), the column constants (`4 · C₈`), one
/// tile of [`MR`] rows of `A − 32768` in i16 (`MR · 2 · ⌈N/2⌉ · 2`) and 32 bytes of alignment
/// slack per region (saturating): 1 287 005 bytes for N = 4800, C = 128; 116 381 for N = 432. The
/// same for every part (`V` is packed whole by each call).
pub fn attention_apply_avx2_scratch_bytes(shape: &AttentionShape) -> usize {
    ApplyLayout::of(shape).bytes()
}

/// The scratch regions of the AVX2 attention matrix.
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

/// Scratch bytes [`attention_matrix_s8_rows_avx2`] needs: `K − z_k` packed in i16 pairs
/// (`2 · ⌈d/2⌉ · N₈ · 2` bytes, `N₈ = N` rounded up to 8), one tile of [`MR`] rows of `Q − z_q`
/// (`MR · 2 · ⌈d/2⌉ · 2`), [`MR`] rows of logits (`MR · N₈ · 4`) and 32 bytes of alignment slack
/// per region (saturating): 1 345 629 bytes for N = 4800, d = 128; 38 493 for N = 432, d = 32. The
/// same for every part (`K` is packed whole by each call).
pub fn attention_matrix_avx2_scratch_bytes(shape: &AttentionShape) -> usize {
    MatrixLayout::of(shape).bytes()
}

/// The scratch regions of the AVX2 window attention.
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

/// Scratch bytes [`window_attention_s8_rows_avx2`] needs (saturating): per window and head the
/// packed `k − z` and `v − z` (`2 · ⌈hd/2⌉ · n₈ · 2` and `2 · ⌈n/2⌉ · hd₈ · 2` bytes, `n = w²`,
/// `n₈`, `hd₈` rounded up to 8), the column constants (`4 · hd₈`), one tile of [`MR`] query rows
/// of `q − z` (`MR · 2 · ⌈hd/2⌉ · 2`), of logits (`MR · n₈ · 4`) and of probabilities
/// (`MR · 2 · ⌈n/2⌉ · 2`), a bias and a mask row (`4 · (2n₈ + 8)`), the bias tables per head,
/// reversed (`4 · ((2w − 1)² · heads + 8)`), the window's token pixels and regions (`9 · n`), and 32 bytes
/// of alignment slack per region: 21 350 bytes for w = 7, E = 512, 16 heads; 6 414 for w = 7,
/// E = 16, 2 heads.
pub fn window_attention_avx2_scratch_bytes(shape: &WindowAttentionShape) -> usize {
    WindowLayout::of(shape).bytes()
}
