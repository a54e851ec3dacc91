//! The validation of a blob's program, run once by [`Model::parse`]: the tensor table, the
//! scratch and staging regions, the inputs and outputs, every op (the checks of each op family in
//! a module of its own) and the stream plan ([`validate_plan`]). The engine and the streams rely
//! on what is checked here and check nothing of it again.

mod attention;
mod conv;
mod elementwise;
mod movement;
mod norm_warp;
mod pose;
mod stream_plan;

pub(super) use stream_plan::validate_plan;
pub use stream_plan::StreamPlanError;

use super::{Error, Model, MAX_TENSORS, STAGING_ENTRY_BYTES};
use crate::format::ItemRef;
use crate::program::{DType, Op, TensorDesc};
use crate::quant::Multiplier;

/// Fixed bitset over tensor indices.
struct Bits([u64; MAX_TENSORS / 64]);

impl Bits {
    fn get(&self, i: u32) -> bool {
        let i = i as usize;
        self.0[i / 64] >> (i % 64) & 1 == 1
    }
    fn set(&mut self, i: u32) {
        let i = i as usize;
        self.0[i / 64] |= 1 << (i % 64);
    }
}

/// The arena bytes of tensor `t`.
fn range(t: &TensorDesc) -> (usize, usize) {
    (t.offset as usize, t.offset as usize + t.bytes as usize)
}

/// Whether two non-empty byte ranges share a byte.
fn overlaps(a: (usize, usize), b: (usize, usize)) -> bool {
    a.0 < a.1 && b.0 < b.1 && a.0 < b.1 && b.0 < a.1
}

/// Checks the tensor table, the regions, the inputs and every op of `model`'s program.
pub(super) fn program(model: &Model<'_>) -> Result<(), Error> {
    let arena = model.arena_bytes();
    let h = model.header();
    // Tensors.
    for i in 0..h.tensor_count {
        let t = model.tensor(i)?;
        let size = t.dtype.size();
        if !(t.offset as usize).is_multiple_of(size) {
            return Err(Error::TensorMisaligned(i));
        }
        if (t.offset as usize).saturating_add(t.bytes as usize) > arena {
            return Err(Error::TensorOutOfArena(i));
        }
        if t.bytes != 0 && t.elements().checked_mul(size) != Some(t.bytes as usize) {
            return Err(Error::TensorSize(i));
        }
    }
    // Regions: inside the arena, disjoint from every tensor and from each other.
    if h.scratch_slots == 0 {
        return Err(Error::Region);
    }
    if h.modules.windows(2).any(|w| w[0].first_op > w[1].first_op) || h.modules.iter().any(|m| m.first_op > h.op_count)
    {
        return Err(Error::HeaderDecode);
    }
    let scratch = (
        h.scratch_offset as usize,
        (h.scratch_offset as usize).saturating_add((h.scratch_bytes as usize).saturating_mul(h.scratch_slots as usize)),
    );
    let staging = (
        h.staging_offset as usize,
        h.staging_offset as usize + h.staging_bytes as usize,
    );
    if scratch.1 > arena || staging.1 > arena || overlaps(scratch, staging) {
        return Err(Error::Region);
    }
    for i in 0..h.tensor_count {
        let r = range(&model.tensor(i)?);
        if overlaps(r, scratch) || overlaps(r, staging) {
            return Err(Error::Region);
        }
    }
    // Inputs.
    let mut defined = Bits([0; MAX_TENSORS / 64]);
    let (net_h, net_w) = model.input_size();
    let offsets = model.view().config().frame_offsets();
    if h.frames.len() != offsets.len() {
        return Err(Error::Inputs);
    }
    for &(o, t) in &h.frames {
        let d = model.tensor(t).map_err(|_| Error::Inputs)?;
        let ok = offsets.contains(&o)
            && d.dtype == DType::I8
            && d.zero_point == -128
            && (d.h as usize, d.w as usize, d.c) == (net_h, net_w, 3)
            && d.bytes > 0;
        if !ok || h.frames.iter().filter(|f| f.0 == o).count() != 1 {
            return Err(Error::Inputs);
        }
        defined.set(t);
    }
    let k = model.tensor(h.intrinsics).map_err(|_| Error::Inputs)?;
    if k.dtype != DType::F32 || k.elements() != 4 || k.bytes == 0 {
        return Err(Error::Inputs);
    }
    defined.set(h.intrinsics);
    let inv = model.tensor(h.inverse_depth.0).map_err(|_| Error::Inputs)?;
    if inv.dtype != DType::I16 || (inv.h as usize, inv.w as usize, inv.c) != (net_h, net_w, 1) {
        return Err(Error::Inputs);
    }
    for &(_, p) in &h.poses {
        let d = model.tensor(p).map_err(|_| Error::Inputs)?;
        if d.dtype != DType::F32 || d.elements() != 6 || d.bytes == 0 {
            return Err(Error::Inputs);
        }
    }
    // Ops.
    let mut ops = model.ops();
    let mut seen = conv::Seen::new();
    for (index, op) in (&mut ops).enumerate() {
        let op = op?;
        check_op(model, index as u32, &op, &defined, &mut seen)?;
        if let Some(o) = op.output() {
            defined.set(o);
        }
    }
    if !ops.rest.is_empty() {
        return Err(Error::TrailingProgramBytes);
    }
    if !defined.get(h.inverse_depth.0) || h.poses.iter().any(|p| !defined.get(p.1)) {
        return Err(Error::Inputs);
    }
    Ok(())
}

/// Checks op `op`, `o`, given the tensors `defined` by the inputs and the ops before it: the
/// operand checks common to every op, then its family's.
fn check_op(model: &Model<'_>, op: u32, o: &Op, defined: &Bits, seen: &mut conv::Seen) -> Result<(), Error> {
    // Operand checks common to every op.
    let mut first_err = Ok(());
    o.for_each_input(|t| {
        if first_err.is_err() {
            return;
        }
        first_err = (|| {
            let d = model.tensor(t).map_err(|_| Error::TensorIndex { op, tensor: t })?;
            if !defined.get(t) {
                return Err(Error::ReadBeforeWrite { op, tensor: t });
            }
            if d.bytes == 0 {
                return Err(Error::NoStorage { op, tensor: t });
            }
            Ok(())
        })();
    });
    first_err?;
    if let Some(out) = o.output() {
        let od = model.tensor(out).map_err(|_| Error::TensorIndex { op, tensor: out })?;
        if od.bytes == 0 {
            return Err(Error::NoStorage { op, tensor: out });
        }
        let mut res = Ok(());
        o.for_each_input(|t| {
            if res.is_ok() {
                if let Ok(d) = model.tensor(t) {
                    if overlaps(range(&d), range(&od)) {
                        res = Err(Error::OutputOverlapsInput { op, tensor: t });
                    }
                }
            }
        });
        res?;
    }
    let c = OpCheck { model, op };
    match o {
        Op::Zeros { .. } => Ok(()),
        Op::Conv { .. } | Op::ConvWinograd { .. } | Op::ConvWinograd1d { .. } => conv::check(&c, o, seen),
        Op::MaxPool { .. }
        | Op::AdaptiveAvgPool { .. }
        | Op::ResizeBilinear { .. }
        | Op::PixelShuffle { .. }
        | Op::Pad { .. }
        | Op::Crop { .. }
        | Op::Slice { .. }
        | Op::Concat { .. } => movement::check(&c, o),
        Op::LutS8 { .. }
        | Op::LutS8ToS16 { .. }
        | Op::RequantS8 { .. }
        | Op::RequantS16S8 { .. }
        | Op::AddS8 { .. }
        | Op::AddS16 { .. }
        | Op::MulQ15 { .. }
        | Op::GruUpdate { .. } => elementwise::check(&c, o),
        Op::GroupNorm { .. } | Op::LayerNorm { .. } | Op::Warp { .. } | Op::SquaredDiffMean { .. } => {
            norm_warp::check(&c, o)
        }
        Op::WindowAttention { .. }
        | Op::AttentionMatrix { .. }
        | Op::AttentionApply { .. }
        | Op::ConvexUpsample { .. } => attention::check(&c, o),
        Op::AddPose { .. } | Op::PoseMean { .. } | Op::PoseToMap { .. } | Op::DepthOutput { .. } => pose::check(&c, o),
    }
}

/// The checks of one op, `op` of `model`, that every op family uses. A family's `check` takes
/// only its own ops ([`check_op`] sends no other) and refuses any other with [`Error::Param`].
struct OpCheck<'m, 'a> {
    model: &'m Model<'a>,
    op: u32,
}

impl<'a> OpCheck<'_, 'a> {
    /// Tensor `i`, which must be of element type `dtype`.
    fn tensor(&self, i: u32, dtype: DType) -> Result<TensorDesc, Error> {
        let op = self.op;
        let d = self.model.tensor(i).map_err(|_| Error::TensorIndex { op, tensor: i })?;
        if d.dtype != dtype {
            return Err(Error::Dtype {
                op,
                tensor: i,
                expected: dtype,
            });
        }
        Ok(d)
    }

    /// A shape error on `tensor` unless `cond` holds.
    fn shape(&self, cond: bool, tensor: u32) -> Result<(), Error> {
        if cond {
            Ok(())
        } else {
            Err(Error::Shape { op: self.op, tensor })
        }
    }

    /// Refuses an invalid requantization multiplier.
    fn mult(&self, m: &Multiplier) -> Result<(), Error> {
        if m.is_valid() {
            Ok(())
        } else {
            Err(Error::Multiplier(self.op))
        }
    }

    /// Refuses a staging region too small for `channels` per-channel entries.
    fn staging(&self, channels: usize) -> Result<(), Error> {
        if channels
            .saturating_mul(STAGING_ENTRY_BYTES)
            .saturating_add(STAGING_ENTRY_BYTES)
            > self.model.header().staging_bytes as usize
        {
            Err(Error::StagingTooSmall(self.op))
        } else {
            Ok(())
        }
    }

    /// Refuses data item `r` unless it is valid and `expected` bytes long.
    fn item(&self, r: ItemRef, expected: usize) -> Result<(), Error> {
        let bytes = self.item_bytes(r)?;
        if bytes.len() != expected {
            return Err(Error::ItemLength {
                op: self.op,
                expected,
                found: bytes.len(),
            });
        }
        Ok(())
    }

    /// Data item `r` as bytes.
    fn item_bytes(&self, r: ItemRef) -> Result<&'a [u8], Error> {
        let op = self.op;
        self.model.view().item(r).map_err(|error| Error::Item { op, error })
    }

    /// Data item `r` as int8 values.
    fn item_i8(&self, r: ItemRef) -> Result<&'a [i8], Error> {
        let op = self.op;
        self.model.view().item_i8(r).map_err(|error| Error::Item { op, error })
    }

    /// Data item `r` as int16 values.
    fn item_i16(&self, r: ItemRef) -> Result<&'a [i16], Error> {
        let op = self.op;
        self.model.view().item_i16(r).map_err(|error| Error::Item { op, error })
    }

    /// Data item `r` as int32 values.
    fn item_i32(&self, r: ItemRef) -> Result<&'a [i32], Error> {
        let op = self.op;
        self.model.view().item_i32(r).map_err(|error| Error::Item { op, error })
    }

    /// The error of a parameter out of range.
    fn param(&self) -> Error {
        Error::Param(self.op)
    }
}

/// Height and width of `d`.
fn hw(d: &TensorDesc) -> (u32, u32) {
    (d.h, d.w)
}

/// Whether `a` and `b` have the same height, width and channels.
fn same(a: &TensorDesc, b: &TensorDesc) -> bool {
    (a.h, a.w, a.c) == (b.h, b.w, b.c)
}
