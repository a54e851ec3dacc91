//! The validation of a blob's stream plan (format 3) against its already validated program, run
//! by [`Model::parse`]; [`crate::stream::Stream`] relies on it.

use core::fmt;

use super::{overlaps, range, Bits};
use crate::model::{Model, MAX_TENSORS};
use crate::program::{DType, Op, StreamPlan, TensorDesc, MAX_CACHE_SLOTS};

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
pub(in crate::model) fn validate_plan(model: &Model<'_>, plan: &StreamPlan) -> Result<(), StreamPlanError> {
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
        // Every index was checked against the tensor table by `validate::program`.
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
    #[cfg_attr(miri, ignore = "parses the 8 MB tiny blob: minutes per test under Miri")]
    fn the_converted_plan_is_valid() {
        assert_eq!(check(|_, _| {}), Ok(()));
    }

    #[test]
    #[cfg_attr(miri, ignore = "parses the 8 MB tiny blob: minutes per test under Miri")]
    fn too_few_slots_for_the_offsets_are_refused() {
        assert_eq!(
            check(|p, _| p.slots -= 1),
            Err(StreamPlanError::Slots { slots: 3, span: 4 })
        );
        assert!(matches!(check(|p, _| p.slots = 99), Err(StreamPlanError::Slots { .. })));
    }

    #[test]
    #[cfg_attr(miri, ignore = "parses the 8 MB tiny blob: minutes per test under Miri")]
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
    #[cfg_attr(miri, ignore = "parses the 8 MB tiny blob: minutes per test under Miri")]
    fn features_unlike_the_encoder_frames_are_refused() {
        let mut offset = 0;
        let r = check(|p, m| {
            offset = p.frames[1].offset;
            p.frames[1].features = m.header().intrinsics;
        });
        assert_eq!(r, Err(StreamPlanError::Features { offset }));
    }

    #[test]
    #[cfg_attr(miri, ignore = "parses the 8 MB tiny blob: minutes per test under Miri")]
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
    #[cfg_attr(miri, ignore = "parses the 8 MB tiny blob: minutes per test under Miri")]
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
    #[cfg_attr(miri, ignore = "parses the 8 MB tiny blob: minutes per test under Miri")]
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
