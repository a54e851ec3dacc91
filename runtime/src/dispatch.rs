//! Binds each op family to its kernel for the selected path and splits it over the workers.
//!
//! One function per op family, calling the selected path's part kernel from its table
//! ([`crate::kernels::table`]): no function here names an ISA, a new path adds nothing here, and
//! the engine stays an interpreter of the plan. Splitting follows one rule: a part is a
//! contiguous range of output rows (pixels, tokens, window bands), every output byte belongs to
//! exactly one part and is computed with the same arithmetic whichever worker runs it, so any
//! worker count gives the same bytes.

use core::cell::UnsafeCell;
use core::ops::Range;
use core::sync::atomic::{AtomicU8, Ordering};

use crate::kernels::packed::PANEL_MR;
use crate::kernels::path::Kernels;
use crate::kernels::reference::attention::{
    AttentionApplyParams, AttentionMatrixParams, AttentionShape, WindowAttentionParams, WindowAttentionShape,
};
use crate::kernels::reference::winograd::{check_winograd, WinogradConv2dParams, WinogradVariant};
use crate::kernels::reference::{check_packed, PackedConv2dParams};
use crate::kernels::{Buffer, Conv2dShape, KernelError};
use crate::workers::Workers;

/// Below this many MACs an op runs as one part: waking a second core costs more than it saves.
const MIN_SPLIT_MACS: usize = 200_000;

/// The scratch region: one slot of `slot_bytes` per worker.
pub(crate) struct ScratchSlots {
    ptr: *mut u8,
    slot_bytes: usize,
    slots: usize,
}

// SAFETY: slots are disjoint byte ranges and a slot is only handed to the worker of its index,
// which `Workers::run` guarantees is never running two parts at once.
unsafe impl Sync for ScratchSlots {}

impl ScratchSlots {
    /// The region `[ptr, ptr + slot_bytes · slots)`.
    ///
    /// # Safety
    /// The region must be valid, writable and not otherwise borrowed for as long as this lives.
    pub(crate) unsafe fn new(ptr: *mut u8, slot_bytes: usize, slots: usize) -> Self {
        Self { ptr, slot_bytes, slots }
    }

    /// Slot `worker` (slot 0 for single-part ops).
    ///
    /// # Safety
    /// No other borrow of slot `worker` may be alive while the result is.
    #[allow(clippy::mut_from_ref)]
    pub(crate) unsafe fn slot(&self, worker: usize) -> &mut [u8] {
        let w = worker.min(self.slots.saturating_sub(1));
        // SAFETY: w < slots, so the slot lies in the region (constructor contract); exclusivity
        // is the caller's contract.
        unsafe { core::slice::from_raw_parts_mut(self.ptr.add(w * self.slot_bytes), self.slot_bytes) }
    }
}

/// An output slice that parts write disjoint sub-ranges of.
struct SharedOut<T> {
    ptr: *mut T,
    len: usize,
}

// SAFETY: parts only ever take disjoint ranges (`part` below), so no element is aliased.
unsafe impl<T: Send> Sync for SharedOut<T> {}

impl<T> SharedOut<T> {
    fn new(s: &mut [T]) -> Self {
        Self {
            ptr: s.as_mut_ptr(),
            len: s.len(),
        }
    }

    /// Elements `range`.
    ///
    /// # Safety
    /// `range` inside the slice, and disjoint from every other range alive at the same time.
    #[allow(clippy::mut_from_ref)]
    unsafe fn part(&self, range: Range<usize>) -> &mut [T] {
        debug_assert!(range.start <= range.end && range.end <= self.len);
        // SAFETY: the caller's contract.
        unsafe { core::slice::from_raw_parts_mut(self.ptr.add(range.start), range.end - range.start) }
    }
}

/// The first error any part reported (no heap, no lock: first writer wins).
struct FirstError {
    state: AtomicU8,
    error: UnsafeCell<Option<KernelError>>,
}

// SAFETY: `error` is written only by the one thread that moved `state` from 0 to 1, and read
// only after `Workers::run` returned (every part done).
unsafe impl Sync for FirstError {}

impl FirstError {
    const fn new() -> Self {
        Self {
            state: AtomicU8::new(0),
            error: UnsafeCell::new(None),
        }
    }

    fn record(&self, r: Result<(), KernelError>) {
        if let Err(e) = r {
            if self
                .state
                .compare_exchange(0, 1, Ordering::AcqRel, Ordering::Acquire)
                .is_ok()
            {
                // SAFETY: only this thread won the exchange; readers wait for `run` to return.
                unsafe { *self.error.get() = Some(e) };
                self.state.store(2, Ordering::Release);
            }
        }
    }

    fn into_result(self) -> Result<(), KernelError> {
        match self.error.into_inner() {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }
}

/// `n` items split into `parts` contiguous ranges, each a multiple of `unit` but the last.
fn part_range(n: usize, parts: usize, unit: usize, part: usize) -> Range<usize> {
    let units = n.div_ceil(unit);
    let per = units.div_ceil(parts);
    let start = (part * per * unit).min(n);
    let end = ((part + 1) * per * unit).min(n);
    start..end
}

/// How many parts an op of `macs` MACs over `rows` output rows is split into.
fn parts_for(workers: &dyn Workers, macs: usize, rows: usize) -> usize {
    if macs < MIN_SPLIT_MACS {
        1
    } else {
        workers.count().min(rows).max(1)
    }
}

/// One part of an op: its output rows, their output slice and the worker's scratch slot.
type PartTask<'a, T> = &'a (dyn Fn(Range<usize>, &mut [T], &mut [u8]) -> Result<(), KernelError> + Sync);

/// How an op's output is cut: `rows` rows of `row_len` elements into `parts` contiguous ranges,
/// each a multiple of `unit` rows but the last.
struct Cut {
    rows: usize,
    row_len: usize,
    parts: usize,
    unit: usize,
}

/// Runs `task(range, out_part, scratch)` over the parts of `cut` and returns the first error.
fn split<T: Send>(
    workers: &dyn Workers,
    scratch: &ScratchSlots,
    cut: Cut,
    output: &mut [T],
    task: PartTask<'_, T>,
) -> Result<(), KernelError> {
    let Cut {
        rows,
        row_len,
        parts,
        unit,
    } = cut;
    let total = rows
        .checked_mul(row_len)
        .ok_or(KernelError::LengthOverflow(Buffer::Output))?;
    if output.len() != total {
        return Err(KernelError::BufferLength {
            buffer: Buffer::Output,
            expected: total,
            actual: output.len(),
        });
    }
    if parts <= 1 {
        // SAFETY: slot 0, no other borrow alive (single part on the caller's thread).
        return task(0..rows, output, unsafe { scratch.slot(0) });
    }
    let out = SharedOut::new(output);
    let first = FirstError::new();
    workers.run(parts, &|part, worker| {
        let r = part_range(rows, parts, unit, part);
        // SAFETY: part ranges are disjoint and inside `rows · row_len` = `output.len()` (checked
        // above); slot `worker` is this worker's.
        let (o, s) = unsafe { (out.part(r.start * row_len..r.end * row_len), scratch.slot(worker)) };
        first.record(task(r, o, s));
    });
    first.into_result()
}

/// Work (in MAC equivalents) of one output element of a memory-bound op, for [`parts_for`]:
/// such ops are only worth splitting from about 25 000 elements.
const ELEMENT_WORK: usize = 8;

/// The cut of an op with `rows` output rows of `row_len` elements and `work` MAC equivalents.
fn cut(workers: &dyn Workers, rows: usize, row_len: usize, work: usize) -> Cut {
    Cut {
        rows,
        row_len,
        parts: parts_for(workers, work, rows),
        unit: 1,
    }
}

/// The cut of a convolution's `pixels` output pixels (rows of `out_c` codes) into parts of whole
/// `unit`s of pixels, by its direct MACs.
fn conv_cut(workers: &dyn Workers, shape: &Conv2dShape, pixels: usize, unit: usize) -> Cut {
    let k = shape.kernel_h * shape.kernel_w * shape.in_c;
    let macs = pixels.saturating_mul(shape.out_c).saturating_mul(k);
    Cut {
        rows: pixels,
        row_len: shape.out_c,
        parts: parts_for(workers, macs, pixels.div_ceil(unit)),
        unit,
    }
}

/// A convolution with packed weights on the selected path.
#[allow(clippy::too_many_arguments)]
pub(crate) fn conv(
    kernels: &Kernels,
    workers: &dyn Workers,
    scratch: &ScratchSlots,
    shape: &Conv2dShape,
    params: &PackedConv2dParams<'_>,
    input: &[i8],
    output: &mut [i8],
) -> Result<(), KernelError> {
    let (oh, ow) = shape.output_dims()?;
    let pixels = oh * ow;
    // Everything but the scratch is checked once here, so the parts below cannot fail on their
    // own and `split` may hand out sub-slices of `output`.
    check_packed(shape, params, input, &(0..pixels), output, (0, 0))?;
    // Parts are whole micro-tiles (6 pixels), so the split is even also on small maps (a part
    // fills its own panels).
    let cut = conv_cut(workers, shape, pixels, PANEL_MR);
    let part = kernels.table().conv2d;
    split(workers, scratch, cut, output, &|r, o, s| {
        part(shape, params, input, r, o, s)
    })
}

/// A Winograd convolution on the selected path, split into whole rows of output tiles (pairs of
/// output rows for `F(2×2, 3×3)`, single rows for 1×5, four rows for 5×1: a tile never straddles
/// two parts) where the path computes it by tiles, else like a direct convolution.
#[allow(clippy::too_many_arguments)]
pub(crate) fn conv_winograd(
    kernels: &Kernels,
    workers: &dyn Workers,
    scratch: &ScratchSlots,
    shape: &Conv2dShape,
    params: &WinogradConv2dParams<'_>,
    input: &[i8],
    output: &mut [i8],
) -> Result<(), KernelError> {
    let (oh, ow) = shape.output_dims()?;
    let pixels = oh * ow;
    check_winograd(shape, params, input, &(0..pixels), output, (0, 0))?;
    let table = kernels.table();
    let unit = if table.winograd_in_tiles {
        WinogradVariant::of(shape).map_or(1, |v| v.tile().0) * ow
    } else {
        PANEL_MR
    };
    let cut = conv_cut(workers, shape, pixels, unit);
    let part = table.conv2d_winograd;
    split(workers, scratch, cut, output, &|r, o, s| {
        part(shape, params, input, r, o, s)
    })
}

/// `A = softmax(Q Kᵀ)` (CTA), split by query rows.
#[allow(clippy::too_many_arguments)]
pub(crate) fn attention_matrix(
    kernels: &Kernels,
    workers: &dyn Workers,
    scratch: &ScratchSlots,
    shape: &AttentionShape,
    params: &AttentionMatrixParams,
    q: &[i8],
    k: &[i8],
    a: &mut [u16],
) -> Result<(), KernelError> {
    let n = shape.tokens()?;
    let macs = n.saturating_mul(n).saturating_mul(shape.channels);
    let cut = Cut {
        rows: n,
        row_len: n,
        parts: parts_for(workers, macs, n),
        unit: 1,
    };
    let part = kernels.table().attention_matrix;
    split(workers, scratch, cut, a, &|r, o, s| part(shape, params, q, k, r, o, s))
}

/// `out = A · V` (CTA), split by query rows.
#[allow(clippy::too_many_arguments)]
pub(crate) fn attention_apply(
    kernels: &Kernels,
    workers: &dyn Workers,
    scratch: &ScratchSlots,
    shape: &AttentionShape,
    params: &AttentionApplyParams,
    a: &[u16],
    v: &[i8],
    output: &mut [i8],
) -> Result<(), KernelError> {
    let n = shape.tokens()?;
    let macs = n.saturating_mul(n).saturating_mul(shape.channels);
    let cut = Cut {
        rows: n,
        row_len: shape.channels,
        parts: parts_for(workers, macs, n),
        unit: 1,
    };
    let part = kernels.table().attention_apply;
    split(workers, scratch, cut, output, &|r, o, s| {
        part(shape, params, a, v, r, o, s)
    })
}

/// Window attention (MAE), split by pixel rows of the padded map.
#[allow(clippy::too_many_arguments)]
pub(crate) fn window_attention(
    kernels: &Kernels,
    workers: &dyn Workers,
    scratch: &ScratchSlots,
    shape: &WindowAttentionShape,
    params: &WindowAttentionParams<'_>,
    qk: &[i8],
    v: &[i8],
    output: &mut [i8],
) -> Result<(), KernelError> {
    let window = shape.window.saturating_mul(shape.window);
    let macs = shape
        .height
        .saturating_mul(shape.width)
        .saturating_mul(window)
        .saturating_mul(shape.channels)
        .saturating_mul(2);
    let cut = Cut {
        rows: shape.height,
        row_len: shape.width.saturating_mul(shape.channels),
        parts: parts_for(workers, macs, shape.height),
        unit: 1,
    };
    let part = kernels.table().window_attention;
    split(workers, scratch, cut, output, &|r, o, s| {
        part(shape, params, qk, v, r, o, s)
    })
}

// ---------------------------------------------------------------------------------------------
// Memory-bound families: elementwise ops split by element ranges, the others by pixels or rows.

use crate::kernels::reference::gru::AddS16Params;
use crate::kernels::reference::upsample::{ConvexUpsampleParams, ConvexUpsampleShape};
use crate::kernels::reference::warp::{SquaredDiffMeanParams, WarpParams, WarpShape};
use crate::kernels::reference::{
    AddParams, ConcatInput, ConcatShape, LayerNormShape, MaxPoolShape, NormParams, PixelShuffleShape,
    RequantS16S8Params, RequantS8Params, ResampleShape, SliceShape,
};
use crate::kernels::{ElementwiseShape, LUT_S8_LEN};

/// The cut of an elementwise op over `shape`.
fn elementwise_cut(workers: &dyn Workers, shape: &ElementwiseShape) -> Cut {
    cut(workers, shape.len, 1, shape.len.saturating_mul(ELEMENT_WORK))
}

/// The memory-bound op families, one function each (see the module documentation).
pub(crate) struct Memory<'a> {
    /// The selected path.
    pub kernels: &'a Kernels,
    /// The workers.
    pub workers: &'a dyn Workers,
    /// Their scratch.
    pub scratch: &'a ScratchSlots,
}

impl Memory<'_> {
    pub(crate) fn add_s8(
        &self,
        shape: &ElementwiseShape,
        p: &AddParams,
        a: &[i8],
        b: &[i8],
        out: &mut [i8],
    ) -> Result<(), KernelError> {
        let c = elementwise_cut(self.workers, shape);
        let part = self.kernels.table().add_s8;
        split(self.workers, self.scratch, c, out, &|r, o, s| {
            part(shape, p, a, b, r, o, s)
        })
    }

    pub(crate) fn requant_s8(
        &self,
        shape: &ElementwiseShape,
        p: &RequantS8Params,
        x: &[i8],
        out: &mut [i8],
    ) -> Result<(), KernelError> {
        let c = elementwise_cut(self.workers, shape);
        let part = self.kernels.table().requantize_s8_s8;
        split(self.workers, self.scratch, c, out, &|r, o, s| {
            part(shape, p, x, r, o, s)
        })
    }

    pub(crate) fn requant_s16_s8(
        &self,
        shape: &ElementwiseShape,
        p: &RequantS16S8Params,
        x: &[i16],
        out: &mut [i8],
    ) -> Result<(), KernelError> {
        let c = elementwise_cut(self.workers, shape);
        let part = self.kernels.table().requantize_s16_s8;
        split(self.workers, self.scratch, c, out, &|r, o, s| {
            part(shape, p, x, r, o, s)
        })
    }

    pub(crate) fn lut_s8(
        &self,
        shape: &ElementwiseShape,
        t: &[i8; LUT_S8_LEN],
        x: &[i8],
        out: &mut [i8],
    ) -> Result<(), KernelError> {
        let c = elementwise_cut(self.workers, shape);
        let part = self.kernels.table().lut_s8;
        split(self.workers, self.scratch, c, out, &|r, o, s| {
            part(shape, t, x, r, o, s)
        })
    }

    pub(crate) fn lut_s8_to_s16(
        &self,
        shape: &ElementwiseShape,
        t: &[i16; LUT_S8_LEN],
        x: &[i8],
        out: &mut [i16],
    ) -> Result<(), KernelError> {
        let c = elementwise_cut(self.workers, shape);
        let part = self.kernels.table().lut_s8_to_s16;
        split(self.workers, self.scratch, c, out, &|r, o, s| {
            part(shape, t, x, r, o, s)
        })
    }

    pub(crate) fn mul_q15(
        &self,
        shape: &ElementwiseShape,
        a: &[i16],
        b: &[i16],
        out: &mut [i16],
    ) -> Result<(), KernelError> {
        let c = elementwise_cut(self.workers, shape);
        let part = self.kernels.table().mul_q15;
        split(self.workers, self.scratch, c, out, &|r, o, s| {
            part(shape, a, b, r, o, s)
        })
    }

    pub(crate) fn add_s16(
        &self,
        shape: &ElementwiseShape,
        p: &AddS16Params,
        a: &[i16],
        b: &[i16],
        out: &mut [i16],
    ) -> Result<(), KernelError> {
        let c = elementwise_cut(self.workers, shape);
        let part = self.kernels.table().add_s16;
        split(self.workers, self.scratch, c, out, &|r, o, s| {
            part(shape, p, a, b, r, o, s)
        })
    }

    pub(crate) fn gru_update(
        &self,
        shape: &ElementwiseShape,
        h: &[i16],
        z: &[i16],
        q: &[i16],
        out: &mut [i16],
    ) -> Result<(), KernelError> {
        let c = elementwise_cut(self.workers, shape);
        let part = self.kernels.table().gru_update_q15;
        split(self.workers, self.scratch, c, out, &|r, o, s| {
            part(shape, h, z, q, r, o, s)
        })
    }

    pub(crate) fn concat(
        &self,
        shape: &ConcatShape,
        ins: &[ConcatInput<'_>],
        out_c: usize,
        out: &mut [i8],
    ) -> Result<(), KernelError> {
        let pixels = shape.h.saturating_mul(shape.w);
        let c = cut(
            self.workers,
            pixels,
            out_c,
            pixels.saturating_mul(out_c).saturating_mul(ELEMENT_WORK),
        );
        let part = self.kernels.table().concat_channels_s8;
        split(self.workers, self.scratch, c, out, &|r, o, s| part(shape, ins, r, o, s))
    }

    pub(crate) fn slice(
        &self,
        shape: &SliceShape,
        rq: Option<&RequantS8Params>,
        x: &[i8],
        out: &mut [i8],
    ) -> Result<(), KernelError> {
        let pixels = shape.in_h.saturating_mul(shape.in_w);
        let c = cut(
            self.workers,
            pixels,
            shape.len,
            pixels.saturating_mul(shape.len).saturating_mul(ELEMENT_WORK),
        );
        let part = self.kernels.table().slice_channels_s8;
        split(self.workers, self.scratch, c, out, &|r, o, s| {
            part(shape, rq, x, r, o, s)
        })
    }

    pub(crate) fn layer_norm(
        &self,
        shape: &LayerNormShape,
        p: &NormParams<'_>,
        x: &[i8],
        out: &mut [i8],
    ) -> Result<(), KernelError> {
        let c = cut(
            self.workers,
            shape.tokens,
            shape.channels,
            shape
                .tokens
                .saturating_mul(shape.channels)
                .saturating_mul(3 * ELEMENT_WORK),
        );
        let part = self.kernels.table().layer_norm_s8;
        split(self.workers, self.scratch, c, out, &|r, o, s| {
            part(shape, p, x, r, o, s)
        })
    }

    #[allow(clippy::too_many_arguments)]
    pub(crate) fn warp(
        &self,
        shape: &WarpShape,
        p: &WarpParams,
        f: &[i8],
        d: &[i16],
        pose: &[f32; 6],
        k: &[f32; 4],
        out: &mut [i8],
    ) -> Result<(), KernelError> {
        let pixels = shape.height.saturating_mul(shape.width);
        let c = cut(
            self.workers,
            pixels,
            shape.channels,
            pixels.saturating_mul(shape.channels).saturating_mul(4 * ELEMENT_WORK),
        );
        let part = self.kernels.table().warp_s8;
        split(self.workers, self.scratch, c, out, &|r, o, s| {
            part(shape, p, f, d, pose, k, r, o, s)
        })
    }

    pub(crate) fn squared_diff_mean(
        &self,
        shape: &WarpShape,
        p: &SquaredDiffMeanParams,
        reference: &[i8],
        warped: &[&[i8]],
        out_c: usize,
        out: &mut [i8],
    ) -> Result<(), KernelError> {
        let pixels = shape.height.saturating_mul(shape.width);
        let work = pixels
            .saturating_mul(shape.channels)
            .saturating_mul(warped.len())
            .saturating_mul(ELEMENT_WORK);
        let c = cut(self.workers, pixels, out_c, work);
        let part = self.kernels.table().squared_diff_mean_s8;
        split(self.workers, self.scratch, c, out, &|r, o, s| {
            part(shape, p, reference, warped, r, o, s)
        })
    }

    pub(crate) fn resize_bilinear(&self, shape: &ResampleShape, x: &[i8], out: &mut [i8]) -> Result<(), KernelError> {
        let row = shape.out_w.saturating_mul(shape.channels);
        let c = cut(
            self.workers,
            shape.out_h,
            row,
            shape.out_h.saturating_mul(row).saturating_mul(4 * ELEMENT_WORK),
        );
        let part = self.kernels.table().resize_bilinear_s8;
        split(self.workers, self.scratch, c, out, &|r, o, s| part(shape, x, r, o, s))
    }

    pub(crate) fn pixel_shuffle(&self, shape: &PixelShuffleShape, x: &[i8], out: &mut [i8]) -> Result<(), KernelError> {
        let f = shape.factor;
        let rows = shape.in_h.saturating_mul(f);
        let row = shape.in_w.saturating_mul(f).saturating_mul(shape.in_c / (f * f).max(1));
        let c = cut(
            self.workers,
            rows,
            row,
            rows.saturating_mul(row).saturating_mul(ELEMENT_WORK),
        );
        let part = self.kernels.table().pixel_shuffle_s8;
        split(self.workers, self.scratch, c, out, &|r, o, s| part(shape, x, r, o, s))
    }

    /// A max pool, split by output rows (its work: one max per window tap and output code).
    pub(crate) fn max_pool(&self, shape: &MaxPoolShape, x: &[i8], out: &mut [i8]) -> Result<(), KernelError> {
        let (out_h, out_w) = shape.output_dims()?;
        let row = out_w.saturating_mul(shape.channels);
        let taps = shape.kernel_h.saturating_mul(shape.kernel_w);
        let c = cut(
            self.workers,
            out_h,
            row,
            out_h
                .saturating_mul(row)
                .saturating_mul(taps)
                .saturating_mul(ELEMENT_WORK),
        );
        let part = self.kernels.table().max_pool_s8;
        split(self.workers, self.scratch, c, out, &|r, o, s| part(shape, x, r, o, s))
    }

    pub(crate) fn convex_upsample(
        &self,
        shape: &ConvexUpsampleShape,
        p: &ConvexUpsampleParams<'_>,
        mask: &[i8],
        inv: &[i16],
        out: &mut [i16],
    ) -> Result<(), KernelError> {
        let rows = shape.height.saturating_mul(shape.factor);
        let row = shape.width.saturating_mul(shape.factor);
        let c = cut(
            self.workers,
            rows,
            row,
            rows.saturating_mul(row).saturating_mul(9 * ELEMENT_WORK),
        );
        let part = self.kernels.table().convex_upsample_s16;
        split(self.workers, self.scratch, c, out, &|r, o, s| {
            part(shape, p, mask, inv, r, o, s)
        })
    }
}
