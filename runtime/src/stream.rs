//! Streaming: a camera stream runs each frame's encoder once.
//!
//! In a camera stream every frame is a neighbour of the next few reference frames, so a full run
//! per reference ([`Engine::run_with`]) encodes each camera frame once per offset of the model
//! (four times for the bundled model). A blob of format 3 carries a [`StreamPlan`] that splits the
//! program in two:
//! - the **per-frame part**: the MAE encoder of one frame (`encoder_ops`), run once per camera
//!   frame by [`Stream::encode_frame`], which stores the frame's input codes and features in a
//!   ring of cache slots (planned arena memory, after the scratch and staging regions);
//! - the **per-reference part**: everything after the encoders (heads, LGE, CTA, refiner,
//!   upsampling), run by [`Stream::run_reference`] after copying each needed slot into the input
//!   and features tensors of the frame at that offset.
//!
//! The reference frame lags the newest camera frame by the model's largest positive offset
//! ([`Stream::lag`]). The converter ties the quantization of every frame's encoder to one set of
//! parameters, so every frame's encoder is the same integer program and a stream gives the same
//! output bytes as a full run on the same frames (`runtime/tests/stream.rs`).
//!
//! [`Stream`] is a few hundred bytes of bookkeeping (which camera frame each slot holds); all
//! data lives in the caller's arena, which must be the same arena on every call of one stream.

use core::fmt;

use crate::engine::{check_frame_size, check_intrinsics, check_outputs, Arena, Engine, Output, RunOptions};
use crate::model::{overlaps, range, Bits, Error, Model, MAX_TENSORS};
use crate::program::{DType, Op, StreamFrame, StreamPlan, TensorDesc, MAX_CACHE_SLOTS};

/// Why a blob's [`StreamPlan`] was refused by [`Model::parse`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum StreamPlanError {
    /// The slot count is below the span of the frame offsets or above [`MAX_CACHE_SLOTS`].
    Slots {
        /// Slots of the plan.
        slots: u32,
        /// The span `max − min + 1` of the model's frame offsets.
        span: u32,
    },
    /// The plan's frames are not exactly the program's frame inputs, one per offset.
    Frames,
    /// A frame's features tensor is not int8 with storage, or differs in shape, bytes or
    /// quantization from the encoder frame's.
    Features {
        /// The frame offset.
        offset: i32,
    },
    /// The slot layout does not hold the input codes and the features, or the ring leaves the
    /// arena or overlaps a tensor, the scratch or the staging region.
    Region,
    /// The op ranges are out of order or past the program.
    OpRange,
    /// An op of one part reads a tensor that the part neither writes earlier nor gets from the
    /// cache or the inputs.
    ReadBeforeWrite {
        /// Op.
        op: u32,
        /// Tensor.
        tensor: u32,
    },
    /// The per-frame part does not write the encoder frame's features, or it writes the output
    /// depth, or the per-reference part does not write the inverse depth and every pose.
    Outputs,
}

impl fmt::Display for StreamPlanError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Slots { slots, span } => write!(
                f,
                "{slots} cache slots for frame offsets spanning {span} frames (need {span} to {MAX_CACHE_SLOTS})"
            ),
            Self::Frames => write!(f, "its frames are not the program's frame inputs, one per offset"),
            Self::Features { offset } => write!(
                f,
                "the features tensor of frame {offset} is not int8 like the encoder frame's (shape, bytes, \
                 zero point, scale)"
            ),
            Self::Region => write!(
                f,
                "the cache slots do not hold a frame's input and features, or leave the arena, or overlap \
                 a tensor, the scratch or the staging region"
            ),
            Self::OpRange => write!(f, "its op ranges are out of order or past the program"),
            Self::ReadBeforeWrite { op, tensor } => write!(
                f,
                "op {op} reads tensor {tensor}, which its part neither writes before it nor gets from the cache"
            ),
            Self::Outputs => write!(
                f,
                "the per-frame part does not end in the features, or the per-reference part does not write \
                 the inverse depth and poses"
            ),
        }
    }
}

impl core::error::Error for StreamPlanError {}

/// Every frame offset's span `max − min + 1` (offset 0 included).
fn offset_span(plan: &StreamPlan) -> u32 {
    let min = plan.frames.iter().map(|f| f.offset).chain([0]).min().unwrap_or(0);
    let max = plan.frames.iter().map(|f| f.offset).chain([0]).max().unwrap_or(0);
    (i64::from(max) - i64::from(min) + 1) as u32
}

fn same_layout(a: &TensorDesc, b: &TensorDesc) -> bool {
    (a.dtype, a.h, a.w, a.c, a.bytes, a.zero_point, a.scale.to_bits())
        == (b.dtype, b.h, b.w, b.c, b.bytes, b.zero_point, b.scale.to_bits())
}

/// Checks `plan` against `model`'s (already validated) program: called by [`Model::parse`].
pub(crate) fn validate_plan(model: &Model<'_>, plan: &StreamPlan) -> Result<(), StreamPlanError> {
    let header = model.header();
    // Frames: exactly the program's inputs, each with an int8 features tensor laid out as the
    // encoder frame's (the slot bytes are copied verbatim between frames).
    if plan.frames.len() != header.frames.len() {
        return Err(StreamPlanError::Frames);
    }
    for (i, f) in plan.frames.iter().enumerate() {
        let input_ok = header.frames.iter().any(|&(o, t)| o == f.offset && t == f.input);
        if !input_ok || plan.frames[..i].iter().any(|g| g.offset == f.offset) {
            return Err(StreamPlanError::Frames);
        }
    }
    let span = offset_span(plan);
    if plan.slots < span || plan.slots as usize > MAX_CACHE_SLOTS {
        return Err(StreamPlanError::Slots {
            slots: plan.slots,
            span,
        });
    }
    let desc = |t: u32| model.tensor(t).map_err(|_| StreamPlanError::Frames);
    let enc = plan
        .frames
        .iter()
        .find(|f| f.offset == plan.encoder_frame)
        .ok_or(StreamPlanError::Frames)?;
    let enc_input = desc(enc.input)?;
    let enc_features = desc(enc.features)?;
    for f in &plan.frames {
        let d = desc(f.features)?;
        if d.dtype != DType::I8 || d.bytes == 0 || !same_layout(&d, &enc_features) {
            return Err(StreamPlanError::Features { offset: f.offset });
        }
        if !same_layout(&desc(f.input)?, &enc_input) {
            return Err(StreamPlanError::Frames);
        }
    }
    // The ring: each slot holds the input codes then the features; inside the arena and disjoint
    // from every tensor and region.
    let slot_bytes = plan.slot_bytes as usize;
    let features_end = (plan.features_at as usize).checked_add(enc_features.bytes as usize);
    if (plan.features_at as usize) < enc_input.bytes as usize || features_end.is_none_or(|e| e > slot_bytes) {
        return Err(StreamPlanError::Region);
    }
    let ring_start = plan.cache_offset as usize;
    let ring = ring_start
        .checked_add(slot_bytes.saturating_mul(plan.slots as usize))
        .filter(|&end| end <= model.arena_bytes())
        .map(|end| (ring_start, end))
        .ok_or(StreamPlanError::Region)?;
    let scratch = (
        header.scratch_offset as usize,
        (header.scratch_offset as usize)
            .saturating_add((header.scratch_bytes as usize).saturating_mul(header.scratch_slots as usize)),
    );
    let staging = (
        header.staging_offset as usize,
        (header.staging_offset as usize).saturating_add(header.staging_bytes as usize),
    );
    if overlaps(ring, scratch) || overlaps(ring, staging) {
        return Err(StreamPlanError::Region);
    }
    for t in 0..header.tensor_count {
        let d = model.tensor(t).map_err(|_| StreamPlanError::Region)?;
        if overlaps(range(&d), ring) {
            return Err(StreamPlanError::Region);
        }
    }
    // Op ranges and the data flow of each part on its own.
    let (e0, e1, r0) = (plan.encoder_ops.0, plan.encoder_ops.1, plan.reference_first_op);
    if !(e0 < e1 && e1 <= r0 && r0 < header.op_count) {
        return Err(StreamPlanError::OpRange);
    }
    let mut encoder = Bits([0; MAX_TENSORS / 64]);
    encoder.set(enc.input);
    let mut reference = Bits([0; MAX_TENSORS / 64]);
    reference.set(header.intrinsics);
    for f in &plan.frames {
        reference.set(f.input);
        reference.set(f.features);
    }
    for (index, op) in model.ops().enumerate() {
        let index = index as u32;
        let op = op.map_err(|_| StreamPlanError::OpRange)?;
        let defined = if (e0..e1).contains(&index) {
            if matches!(op, Op::DepthOutput { .. }) {
                return Err(StreamPlanError::Outputs);
            }
            &mut encoder
        } else if index >= r0 {
            &mut reference
        } else {
            continue;
        };
        let mut missing = None;
        // Every index was checked against the tensor table by `Model::validate`.
        op.for_each_input(|t| {
            if missing.is_none() && !defined.get(t) {
                missing = Some(t);
            }
        });
        if let Some(tensor) = missing {
            return Err(StreamPlanError::ReadBeforeWrite { op: index, tensor });
        }
        if let Some(o) = op.output() {
            defined.set(o);
        }
    }
    if !encoder.get(enc.features)
        || !reference.get(header.inverse_depth.0)
        || header.poses.iter().any(|p| !reference.get(p.1))
    {
        return Err(StreamPlanError::Outputs);
    }
    Ok(())
}

/// Which way [`copy_slot`] copies.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Direction {
    /// The frame's input and features tensors into the slot (after its encoder).
    IntoSlot,
    /// The slot into the frame's input and features tensors (before the per-reference part).
    OutOfSlot,
}

/// Copies cache slot `slot` to or from the input and features tensors of `frame`.
fn copy_slot(
    model: &Model<'_>,
    arena: &Arena,
    plan: &StreamPlan,
    slot: usize,
    frame: &StreamFrame,
    direction: Direction,
) -> Result<(), Error> {
    let base = plan.cache_offset as usize + slot * plan.slot_bytes as usize;
    let (input, features) = (model.tensor(frame.input)?, model.tensor(frame.features)?);
    let pairs = [
        (input.offset as usize, base, input.bytes as usize),
        (
            features.offset as usize,
            base + plan.features_at as usize,
            features.bytes as usize,
        ),
    ];
    for (tensor, cached, len) in pairs {
        let (from, to) = match direction {
            Direction::IntoSlot => (tensor, cached),
            Direction::OutOfSlot => (cached, tensor),
        };
        // SAFETY: parse validated the ring inside the arena and disjoint from every tensor, each
        // slot large enough for the input codes and the features, and every frame's tensors of
        // the encoder frame's byte lengths; `begin` checked the arena's length; `slot < slots`
        // (taken modulo the plan's slot count). No slice of the arena is alive between ops.
        unsafe { arena.copy_within(from, to, len) };
    }
    Ok(())
}

/// Marks a cache slot that holds no frame.
const EMPTY: u64 = u64::MAX;

/// The bookkeeping of one camera stream over one arena: which camera frame (sequence number,
/// 0 for the first frame encoded) each cache slot holds. See the module documentation.
#[derive(Clone, Debug)]
pub struct Stream {
    next: u64,
    slot_frame: [u64; MAX_CACHE_SLOTS],
    min_offset: i32,
    max_offset: i32,
}

impl Stream {
    /// A new stream (no frame cached) over `model`'s stream plan; [`Error::NoStreamPlan`] when
    /// the blob has none.
    pub fn new(model: &Model<'_>) -> Result<Self, Error> {
        let plan = model.stream_plan().ok_or(Error::NoStreamPlan)?;
        let offsets = plan.frames.iter().map(|f| f.offset);
        Ok(Self {
            next: 0,
            slot_frame: [EMPTY; MAX_CACHE_SLOTS],
            min_offset: offsets.clone().chain([0]).min().unwrap_or(0),
            max_offset: offsets.chain([0]).max().unwrap_or(0),
        })
    }

    /// Frames the reference lags the newest camera frame: the largest positive offset.
    pub fn lag(&self) -> u64 {
        self.max_offset as u64
    }

    /// Sequence number the next encoded frame gets.
    pub fn next_frame(&self) -> u64 {
        self.next
    }

    /// Runs the per-frame part on camera frame `frame` (u8 RGB `H·W·3`, HWC, at the network
    /// size) and stores it in the cache as the stream's next frame; returns its sequence number.
    pub fn encode_frame(
        &mut self,
        model: &Model<'_>,
        arena: &mut [u8],
        frame: &[u8],
        options: &RunOptions<'_>,
    ) -> Result<u64, Error> {
        self.encode_frame_observed(model, arena, frame, options, |_, _, _| {})
    }

    /// As [`Stream::encode_frame`], calling `observe(op index, tensor, bytes)` after every op.
    pub fn encode_frame_observed(
        &mut self,
        model: &Model<'_>,
        arena: &mut [u8],
        frame: &[u8],
        options: &RunOptions<'_>,
        mut observe: impl FnMut(u32, &TensorDesc, &[u8]),
    ) -> Result<u64, Error> {
        let plan = model.stream_plan().ok_or(Error::NoStreamPlan)?;
        let arena = Engine::begin(model, arena, options)?;
        check_frame_size(model, plan.encoder_frame, frame)?;
        let enc = plan
            .frames
            .iter()
            .find(|f| f.offset == plan.encoder_frame)
            .ok_or(Error::NoStreamPlan)?;
        let seq = self.next;
        let slot = (seq % u64::from(plan.slots)) as usize;
        // The slot is overwritten from here on: forget what it held until the frame is stored.
        self.slot_frame[slot] = EMPTY;
        arena.write_frame(model, enc.input, frame)?;
        let mut none = Output::new(&mut [], &mut []);
        arena.run_ops(
            model,
            plan.encoder_ops.0..plan.encoder_ops.1,
            options,
            &mut none,
            &mut observe,
        )?;
        copy_slot(model, &arena, plan, slot, enc, Direction::IntoSlot)?;
        self.slot_frame[slot] = seq;
        self.next = seq + 1;
        Ok(seq)
    }

    /// The newest reference frame whose frames at every offset are cached (the newest frame
    /// minus [`Stream::lag`]), or `None` before enough frames were encoded.
    pub fn ready_reference(&self) -> Option<u64> {
        let newest = self.next.checked_sub(1)?;
        let reference = newest.checked_sub(self.lag())?;
        let oldest = i64::try_from(reference).ok()? + i64::from(self.min_offset);
        (oldest >= 0).then_some(reference)
    }

    /// Runs the per-reference part for camera frame `reference` from the cache: the same
    /// outputs as [`Engine::run_with`] on the camera frames `reference + offset`.
    pub fn run_reference(
        &self,
        model: &Model<'_>,
        arena: &mut [u8],
        reference: u64,
        intrinsics: [f32; 4],
        out: &mut Output<'_>,
        options: &RunOptions<'_>,
    ) -> Result<(), Error> {
        self.run_reference_observed(model, arena, reference, intrinsics, out, options, |_, _, _| {})
    }

    /// As [`Stream::run_reference`], calling `observe(op index, tensor, bytes)` after every op.
    #[allow(clippy::too_many_arguments)]
    pub fn run_reference_observed(
        &self,
        model: &Model<'_>,
        arena: &mut [u8],
        reference: u64,
        intrinsics: [f32; 4],
        out: &mut Output<'_>,
        options: &RunOptions<'_>,
        mut observe: impl FnMut(u32, &TensorDesc, &[u8]),
    ) -> Result<(), Error> {
        let plan = model.stream_plan().ok_or(Error::NoStreamPlan)?;
        let arena = Engine::begin(model, arena, options)?;
        let (h, w) = model.input_size();
        check_outputs(h * w, out)?;
        check_intrinsics(intrinsics)?;
        let reference = i64::try_from(reference).map_err(|_| Error::NotCached { frame: i64::MAX })?;
        let mut slots = [0usize; MAX_CACHE_SLOTS];
        for (i, f) in plan.frames.iter().enumerate() {
            let frame = reference.saturating_add(i64::from(f.offset));
            let slot = frame.rem_euclid(i64::from(plan.slots)) as usize;
            if frame < 0 || self.slot_frame[slot] != frame as u64 {
                return Err(Error::NotCached { frame });
            }
            slots[i] = slot;
        }
        for (f, &slot) in plan.frames.iter().zip(&slots) {
            copy_slot(model, &arena, plan, slot, f, Direction::OutOfSlot)?;
        }
        arena.write_intrinsics(model, intrinsics)?;
        arena.run_ops(
            model,
            plan.reference_first_op..model.header().op_count,
            options,
            out,
            &mut observe,
        )?;
        arena.read_poses(model, out)
    }
}

#[cfg(test)]
mod tests {
    extern crate std;

    use super::*;
    use std::vec::Vec;

    /// The exactness fixture's blob in 64-aligned storage.
    fn blob() -> (Vec<u128>, usize, usize) {
        let raw = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/fixtures/exact/tiny.ctd")).unwrap();
        let mut storage = std::vec![0u128; raw.len().div_ceil(16) + 4];
        let start = (64 - (storage.as_ptr() as usize % 64)) % 64;
        // SAFETY: u128 storage viewed as bytes, exclusively borrowed.
        let bytes = unsafe { core::slice::from_raw_parts_mut(storage.as_mut_ptr().cast::<u8>(), storage.len() * 16) };
        bytes[start..start + raw.len()].copy_from_slice(&raw);
        (storage, start, raw.len())
    }

    /// `validate_plan` on the fixture's plan changed by `edit`.
    fn check(edit: impl FnOnce(&mut StreamPlan, &Model<'_>)) -> Result<(), StreamPlanError> {
        let (storage, start, len) = blob();
        // SAFETY: the storage holds `len` initialised bytes from byte `start` on.
        let bytes = unsafe { core::slice::from_raw_parts(storage.as_ptr().cast::<u8>().add(start), len) };
        let model = Model::parse(bytes).unwrap();
        let mut plan = model.stream_plan().unwrap().clone();
        edit(&mut plan, &model);
        validate_plan(&model, &plan)
    }

    #[test]
    fn the_converted_plan_is_valid() {
        assert_eq!(check(|_, _| {}), Ok(()));
    }

    #[test]
    fn too_few_slots_for_the_offsets_are_refused() {
        assert_eq!(
            check(|p, _| p.slots -= 1),
            Err(StreamPlanError::Slots { slots: 3, span: 4 })
        );
        assert!(matches!(check(|p, _| p.slots = 99), Err(StreamPlanError::Slots { .. })));
    }

    #[test]
    fn frames_that_are_not_the_programs_inputs_are_refused() {
        assert_eq!(
            check(|p, _| {
                p.frames.pop();
            }),
            Err(StreamPlanError::Frames)
        );
        assert_eq!(check(|p, _| p.frames[1].offset = 5), Err(StreamPlanError::Frames));
        assert_eq!(
            check(|p, _| p.frames[1].input = p.frames[0].input),
            Err(StreamPlanError::Frames)
        );
    }

    #[test]
    fn features_unlike_the_encoder_frames_are_refused() {
        let r = check(|p, m| p.frames[1].features = m.header().intrinsics);
        assert_eq!(r, Err(StreamPlanError::Features { offset: -1 }));
    }

    #[test]
    fn a_ring_overlapping_other_memory_is_refused() {
        assert_eq!(check(|p, _| p.cache_offset = 0), Err(StreamPlanError::Region));
        assert_eq!(check(|p, _| p.features_at = 0), Err(StreamPlanError::Region));
        assert_eq!(
            check(|p, m| p.cache_offset = m.header().staging_offset),
            Err(StreamPlanError::Region)
        );
        assert_eq!(check(|p, _| p.slots += 1), Err(StreamPlanError::Region));
    }

    #[test]
    fn op_ranges_out_of_order_are_refused() {
        assert_eq!(
            check(|p, _| p.encoder_ops = (p.encoder_ops.1, p.encoder_ops.0)),
            Err(StreamPlanError::OpRange)
        );
        assert_eq!(
            check(|p, m| p.reference_first_op = m.header().op_count),
            Err(StreamPlanError::OpRange)
        );
    }

    #[test]
    fn parts_that_read_what_they_do_not_write_are_refused() {
        // Skipping the first per-reference op: a later op reads its output.
        let r = check(|p, _| p.reference_first_op += 1);
        assert!(matches!(r, Err(StreamPlanError::ReadBeforeWrite { .. })), "{r:?}");
        // Starting the encoder one op late: its second op reads the skipped op's output.
        let r = check(|p, _| p.encoder_ops.0 += 1);
        assert!(matches!(r, Err(StreamPlanError::ReadBeforeWrite { .. })), "{r:?}");
        // Ending the encoder one op early: the features are never written.
        assert_eq!(check(|p, _| p.encoder_ops.1 -= 1), Err(StreamPlanError::Outputs));
    }
}
