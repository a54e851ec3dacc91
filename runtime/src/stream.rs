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
//!
//! [`Model::parse`] validated the plan (a refused plan is a [`StreamPlanError`]); this module only
//! runs it.

use crate::engine::{check_frame_size, check_intrinsics, check_outputs, Arena, Engine, Output, RunOptions};
pub use crate::model::StreamPlanError;
use crate::model::{Error, Model};
use crate::program::{StreamFrame, StreamPlan, TensorDesc, MAX_CACHE_SLOTS};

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
        self.encode(model, arena, frame, options, &mut observe, &mut |_, _| {})
    }

    /// As [`Stream::encode_frame`], calling `between(op index, arena)` after every op with the
    /// whole arena, mutable (the fault-injection hook of [`Engine::run_with_faults`]).
    #[cfg(feature = "fault-injection")]
    pub fn encode_frame_with_faults(
        &mut self,
        model: &Model<'_>,
        arena: &mut [u8],
        frame: &[u8],
        options: &RunOptions<'_>,
        mut between: impl FnMut(u32, &mut [u8]),
    ) -> Result<u64, Error> {
        self.encode(model, arena, frame, options, &mut |_, _, _| {}, &mut between)
    }

    fn encode(
        &mut self,
        model: &Model<'_>,
        arena: &mut [u8],
        frame: &[u8],
        options: &RunOptions<'_>,
        observe: &mut impl FnMut(u32, &TensorDesc, &[u8]),
        between: &mut impl FnMut(u32, &mut [u8]),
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
        arena.run_ops_between(
            model,
            plan.encoder_ops.0..plan.encoder_ops.1,
            options,
            &mut none,
            observe,
            between,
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
