//! A validated model: a blob whose program decodes and is consistent, ready for
//! [`crate::engine::Engine::run`]. [`Model::parse`] never panics and never allocates.

use crate::format::{BlobView, FormatError, ItemRef};
use crate::kernels::packed::PackedLayout;
use crate::kernels::reference::upsample::CONVEX_EXP_LEN;
use crate::kernels::reference::{check_packed_weights, PackedConv2dParams};
use crate::kernels::{Conv2dShape, KernelError, Padding, LUT_S16_LEN, LUT_S8_LEN};
use crate::program::{DType, Op, ProgramHeader, StreamPlan, TensorDesc, TENSOR_RECORD_LEN};
use crate::quant::Multiplier;
use crate::stream::StreamPlanError;
use core::fmt;

/// Most tensors a program may have (the validation bitset lives on the stack).
pub const MAX_TENSORS: usize = 16_384;

/// Bytes of staging memory one per-channel entry may need (multipliers, norm constants).
pub const STAGING_ENTRY_BYTES: usize = 32;

/// Why a model was refused or a run failed. `op` is the index of the op in the program.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Error {
    /// The blob container is invalid.
    Format(FormatError),
    /// A run asked for more workers than the blob planned scratch slots for (or for none).
    TooManyWorkers {
        /// Workers of the run.
        requested: usize,
        /// Scratch slots of the blob.
        slots: usize,
    },
    /// The program header does not decode.
    HeaderDecode,
    /// More tensors than [`MAX_TENSORS`].
    TooManyTensors(u32),
    /// The tensor table runs past the program bytes.
    TensorTableTruncated,
    /// A tensor record has an unknown dtype.
    TensorDtype(u32),
    /// A tensor's offset is not a multiple of its element size.
    TensorMisaligned(u32),
    /// A tensor ends past `arena_bytes`.
    TensorOutOfArena(u32),
    /// A tensor's bytes are neither `h·w·c·size` nor 0.
    TensorSize(u32),
    /// An op does not decode.
    OpDecode(u32),
    /// Bytes left after the last op.
    TrailingProgramBytes,
    /// An op names a tensor index past the table.
    TensorIndex {
        /// Op.
        op: u32,
        /// The index.
        tensor: u32,
    },
    /// An operand has the wrong dtype.
    Dtype {
        /// Op.
        op: u32,
        /// Tensor.
        tensor: u32,
        /// Expected dtype.
        expected: DType,
    },
    /// An operand's shape does not match the op's parameters.
    Shape {
        /// Op.
        op: u32,
        /// Tensor.
        tensor: u32,
    },
    /// An op reads a tensor that no earlier op (or input) wrote.
    ReadBeforeWrite {
        /// Op.
        op: u32,
        /// Tensor.
        tensor: u32,
    },
    /// An op's output shares arena bytes with one of its inputs.
    OutputOverlapsInput {
        /// Op.
        op: u32,
        /// The input.
        tensor: u32,
    },
    /// An op reads or writes a tensor without storage.
    NoStorage {
        /// Op.
        op: u32,
        /// Tensor.
        tensor: u32,
    },
    /// An op's data item is invalid.
    Item {
        /// Op.
        op: u32,
        /// Why.
        error: FormatError,
    },
    /// An op's data item has the wrong length.
    ItemLength {
        /// Op.
        op: u32,
        /// Expected bytes.
        expected: usize,
        /// Found bytes.
        found: usize,
    },
    /// An op has an invalid multiplier.
    Multiplier(u32),
    /// An op parameter is out of range (zero dimension, bad factor, non-finite scale, ...).
    Param(u32),
    /// The scratch or staging region leaves the arena or overlaps a tensor.
    Region,
    /// The staging region is too small for an op's per-channel constants.
    StagingTooSmall(u32),
    /// The header's inputs (frames, intrinsics, outputs) are inconsistent.
    Inputs,
    /// The arena is smaller than `arena_bytes`.
    ArenaTooSmall {
        /// Needed bytes.
        needed: usize,
        /// Given bytes.
        found: usize,
    },
    /// The arena's first byte is not aligned to `arena_align`.
    ArenaMisaligned,
    /// The frames given do not match the model's offsets.
    Frames,
    /// A frame has the wrong number of bytes (`H·W·3` u8 RGB).
    FrameSize {
        /// Offset.
        offset: i32,
        /// Expected bytes.
        expected: usize,
        /// Given bytes.
        found: usize,
    },
    /// Intrinsics not finite or with a focal length that is not positive.
    BadIntrinsics,
    /// An output slice has the wrong length (`H·W`).
    OutputSize {
        /// Expected.
        expected: usize,
        /// Given.
        found: usize,
    },
    /// The blob's stream plan is inconsistent with its program.
    StreamPlan(StreamPlanError),
    /// A streaming call on a blob without a stream plan (format 2, or converted without one).
    NoStreamPlan,
    /// A streaming reference run needs camera frame `frame` (the reference plus one of the
    /// model's offsets), which is not in the cache (not encoded yet, or already overwritten).
    NotCached {
        /// Sequence number of the missing frame (negative: before the stream's first frame).
        frame: i64,
    },
    /// A kernel refused its arguments.
    Kernel {
        /// Op.
        op: u32,
        /// Why.
        error: KernelError,
    },
}

impl From<FormatError> for Error {
    fn from(e: FormatError) -> Self {
        Error::Format(e)
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Format(e) => write!(f, "blob: {e}"),
            Error::TooManyWorkers { requested, slots } => write!(
                f,
                "the run has {requested} workers, the blob plans scratch for 1 to {slots}: use fewer \
                 threads (or convert for more)"
            ),
            Error::Kernel { op, error } => write!(f, "op {op}: kernel refused: {error}"),
            Error::StreamPlan(e) => write!(f, "blob: stream plan: {e}"),
            Error::NoStreamPlan => write!(
                f,
                "the blob has no stream plan (format 2 or older converter): convert the model again to stream"
            ),
            Error::NotCached { frame } => write!(
                f,
                "camera frame {frame} of this reference is not in the stream's cache (not encoded yet, or \
                 overwritten by a newer frame)"
            ),
            Error::HeaderDecode => write!(f, "blob: the program header does not decode"),
            Error::TooManyTensors(n) => write!(f, "blob: {n} tensors, more than the {MAX_TENSORS} the runtime takes"),
            Error::TensorTableTruncated => write!(f, "blob: the tensor table runs past the program bytes"),
            Error::TensorDtype(t) => write!(f, "blob: tensor {t} has an unknown element type"),
            Error::TensorMisaligned(t) => write!(f, "blob: tensor {t}'s offset is not a multiple of its element size"),
            Error::TensorOutOfArena(t) => write!(f, "blob: tensor {t} ends past the arena"),
            Error::TensorSize(t) => write!(f, "blob: tensor {t}'s byte length does not match its shape"),
            Error::OpDecode(op) => write!(f, "blob: op {op} does not decode"),
            Error::TrailingProgramBytes => write!(f, "blob: bytes left after the last op"),
            Error::TensorIndex { op, tensor } => write!(f, "blob: op {op} names tensor {tensor}, past the table"),
            Error::Dtype { op, tensor, expected } => {
                write!(f, "blob: op {op}: tensor {tensor} is not of element type {expected:?}")
            }
            Error::Shape { op, tensor } => {
                write!(
                    f,
                    "blob: op {op}: tensor {tensor}'s shape does not match the op's parameters"
                )
            }
            Error::ReadBeforeWrite { op, tensor } => {
                write!(
                    f,
                    "blob: op {op} reads tensor {tensor} before any op or input writes it"
                )
            }
            Error::OutputOverlapsInput { op, tensor } => {
                write!(
                    f,
                    "blob: op {op}'s output shares arena bytes with its input tensor {tensor}"
                )
            }
            Error::NoStorage { op, tensor } => write!(f, "blob: op {op} uses tensor {tensor}, which has no storage"),
            Error::Item { op, error } => write!(f, "blob: op {op}: invalid data item: {error}"),
            Error::ItemLength { op, expected, found } => {
                write!(f, "blob: op {op}: data item of {found} bytes, expected {expected}")
            }
            Error::Multiplier(op) => write!(f, "blob: op {op} has an invalid requantization multiplier"),
            Error::Param(op) => write!(f, "blob: op {op} has a parameter out of range"),
            Error::Region => write!(
                f,
                "blob: the scratch or staging region leaves the arena or overlaps a tensor"
            ),
            Error::StagingTooSmall(op) => write!(f, "blob: the staging region is too small for op {op}"),
            Error::Inputs => write!(
                f,
                "blob: the header's inputs (frames, intrinsics, outputs) are inconsistent"
            ),
            Error::ArenaTooSmall { needed, found } => {
                write!(f, "the arena has {found} bytes, the blob needs {needed}")
            }
            Error::ArenaMisaligned => write!(f, "the arena's first byte is not aligned as the blob requires"),
            Error::Frames => write!(f, "the frames given do not match the model's frame offsets"),
            Error::FrameSize {
                offset,
                expected,
                found,
            } => write!(
                f,
                "frame {offset} has {found} bytes, the model takes {expected} (H x W x 3 u8 RGB)"
            ),
            Error::BadIntrinsics => write!(f, "intrinsics not finite or with a focal length that is not positive"),
            Error::OutputSize { expected, found } => {
                write!(
                    f,
                    "an output buffer has {found} values, the model writes {expected} (H x W)"
                )
            }
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for Error {}

/// A validated model borrowing the blob bytes.
#[derive(Clone, Debug)]
pub struct Model<'a> {
    view: BlobView<'a>,
    header: ProgramHeader,
    stream: Option<StreamPlan>,
    tensors: &'a [u8],
    ops: &'a [u8],
}

/// Iterator over the program's ops, decoding one at a time.
pub struct Ops<'a> {
    rest: &'a [u8],
    left: u32,
    index: u32,
}

impl Iterator for Ops<'_> {
    type Item = Result<Op, Error>;
    fn next(&mut self) -> Option<Self::Item> {
        if self.left == 0 {
            return None;
        }
        self.left -= 1;
        let i = self.index;
        self.index += 1;
        match postcard::take_from_bytes::<Op>(self.rest) {
            Ok((op, rest)) => {
                self.rest = rest;
                Some(Ok(op))
            }
            Err(_) => {
                self.left = 0;
                Some(Err(Error::OpDecode(i)))
            }
        }
    }
}

/// Fixed bitset over tensor indices.
pub(crate) struct Bits(pub(crate) [u64; MAX_TENSORS / 64]);

impl Bits {
    pub(crate) fn get(&self, i: u32) -> bool {
        let i = i as usize;
        self.0[i / 64] >> (i % 64) & 1 == 1
    }
    pub(crate) fn set(&mut self, i: u32) {
        let i = i as usize;
        self.0[i / 64] |= 1 << (i % 64);
    }
}

pub(crate) fn range(t: &TensorDesc) -> (usize, usize) {
    (t.offset as usize, t.offset as usize + t.bytes as usize)
}

pub(crate) fn overlaps(a: (usize, usize), b: (usize, usize)) -> bool {
    a.0 < a.1 && b.0 < b.1 && a.0 < b.1 && b.0 < a.1
}

impl<'a> Model<'a> {
    /// Validates the blob and its whole program (see the module documentation of
    /// [`crate::program`] and `docs/format.md`).
    pub fn parse(bytes: &'a [u8]) -> Result<Self, Error> {
        let view = BlobView::parse(bytes)?;
        let program = view.program();
        let (header, rest) = postcard::take_from_bytes::<ProgramHeader>(program).map_err(|_| Error::HeaderDecode)?;
        let (stream, rest) = if view.header().version >= 3 {
            postcard::take_from_bytes::<Option<StreamPlan>>(rest).map_err(|_| Error::HeaderDecode)?
        } else {
            (None, rest)
        };
        if header.tensor_count as usize > MAX_TENSORS {
            return Err(Error::TooManyTensors(header.tensor_count));
        }
        let table = (header.tensor_count as usize) * TENSOR_RECORD_LEN;
        if rest.len() < table {
            return Err(Error::TensorTableTruncated);
        }
        let (tensors, ops) = rest.split_at(table);
        let model = Self {
            view,
            header,
            stream,
            tensors,
            ops,
        };
        model.validate()?;
        if let Some(plan) = &model.stream {
            crate::stream::validate_plan(&model, plan).map_err(Error::StreamPlan)?;
        }
        Ok(model)
    }

    /// The blob.
    pub fn view(&self) -> &BlobView<'a> {
        &self.view
    }

    /// The program header.
    pub fn header(&self) -> &ProgramHeader {
        &self.header
    }

    /// How the program runs on a camera stream, when the blob has a plan (format 3).
    pub fn stream_plan(&self) -> Option<&StreamPlan> {
        self.stream.as_ref()
    }

    /// Arena bytes the program needs.
    pub fn arena_bytes(&self) -> usize {
        self.view.meta().arena_bytes as usize
    }

    /// Alignment the arena's first byte needs.
    pub fn arena_align(&self) -> usize {
        self.view.meta().arena_align as usize
    }

    /// Number of tensors.
    pub fn tensor_count(&self) -> u32 {
        self.header.tensor_count
    }

    /// Tensor `i`.
    pub fn tensor(&self, i: u32) -> Result<TensorDesc, Error> {
        if i >= self.header.tensor_count {
            return Err(Error::TensorIndex {
                op: u32::MAX,
                tensor: i,
            });
        }
        let start = i as usize * TENSOR_RECORD_LEN;
        let rec: &[u8; TENSOR_RECORD_LEN] = self.tensors[start..start + TENSOR_RECORD_LEN]
            .try_into()
            .map_err(|_| Error::TensorTableTruncated)?;
        TensorDesc::decode(rec).ok_or(Error::TensorDtype(i))
    }

    /// The ops, decoded one at a time.
    pub fn ops(&self) -> Ops<'a> {
        Ops {
            rest: self.ops,
            left: self.header.op_count,
            index: 0,
        }
    }

    /// Network input height and width (of the reference frame).
    pub fn input_size(&self) -> (usize, usize) {
        let c = self.view.config();
        (c.height as usize, c.width as usize)
    }

    fn validate(&self) -> Result<(), Error> {
        let arena = self.arena_bytes();
        let h = &self.header;
        // Tensors.
        for i in 0..h.tensor_count {
            let t = self.tensor(i)?;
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
        if h.modules.windows(2).any(|w| w[0].first_op > w[1].first_op)
            || h.modules.iter().any(|m| m.first_op > h.op_count)
        {
            return Err(Error::HeaderDecode);
        }
        let scratch = (
            h.scratch_offset as usize,
            (h.scratch_offset as usize)
                .saturating_add((h.scratch_bytes as usize).saturating_mul(h.scratch_slots as usize)),
        );
        let staging = (
            h.staging_offset as usize,
            h.staging_offset as usize + h.staging_bytes as usize,
        );
        if scratch.1 > arena || staging.1 > arena || overlaps(scratch, staging) {
            return Err(Error::Region);
        }
        for i in 0..h.tensor_count {
            let r = range(&self.tensor(i)?);
            if overlaps(r, scratch) || overlaps(r, staging) {
                return Err(Error::Region);
            }
        }
        // Inputs.
        let mut defined = Bits([0; MAX_TENSORS / 64]);
        let (net_h, net_w) = self.input_size();
        let offsets = self.view.config().frame_offsets();
        if h.frames.len() != offsets.len() {
            return Err(Error::Inputs);
        }
        for &(o, t) in &h.frames {
            let d = self.tensor(t).map_err(|_| Error::Inputs)?;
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
        let k = self.tensor(h.intrinsics).map_err(|_| Error::Inputs)?;
        if k.dtype != DType::F32 || k.elements() != 4 || k.bytes == 0 {
            return Err(Error::Inputs);
        }
        defined.set(h.intrinsics);
        let inv = self.tensor(h.inverse_depth.0).map_err(|_| Error::Inputs)?;
        if inv.dtype != DType::I16 || (inv.h as usize, inv.w as usize, inv.c) != (net_h, net_w, 1) {
            return Err(Error::Inputs);
        }
        for &(_, p) in &h.poses {
            let d = self.tensor(p).map_err(|_| Error::Inputs)?;
            if d.dtype != DType::F32 || d.elements() != 6 || d.bytes == 0 {
                return Err(Error::Inputs);
            }
        }
        // Ops.
        let mut ops = self.ops();
        for (index, op) in (&mut ops).enumerate() {
            let op = op?;
            self.check_op(index as u32, &op, &defined)?;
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

    fn item(&self, op: u32, r: ItemRef, expected: usize) -> Result<(), Error> {
        let bytes = self.view.item(r).map_err(|error| Error::Item { op, error })?;
        if bytes.len() != expected {
            return Err(Error::ItemLength {
                op,
                expected,
                found: bytes.len(),
            });
        }
        Ok(())
    }

    fn check_op(&self, op: u32, o: &Op, defined: &Bits) -> Result<(), Error> {
        // Operand checks common to every op.
        let mut first_err = Ok(());
        o.for_each_input(|t| {
            if first_err.is_err() {
                return;
            }
            first_err = (|| {
                let d = self.tensor(t).map_err(|_| Error::TensorIndex { op, tensor: t })?;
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
            let od = self.tensor(out).map_err(|_| Error::TensorIndex { op, tensor: out })?;
            if od.bytes == 0 {
                return Err(Error::NoStorage { op, tensor: out });
            }
            let mut res = Ok(());
            o.for_each_input(|t| {
                if res.is_ok() {
                    if let Ok(d) = self.tensor(t) {
                        if overlaps(range(&d), range(&od)) {
                            res = Err(Error::OutputOverlapsInput { op, tensor: t });
                        }
                    }
                }
            });
            res?;
        }
        let t = |i: u32, dt: DType| -> Result<TensorDesc, Error> {
            let d = self.tensor(i).map_err(|_| Error::TensorIndex { op, tensor: i })?;
            if d.dtype != dt {
                return Err(Error::Dtype {
                    op,
                    tensor: i,
                    expected: dt,
                });
            }
            Ok(d)
        };
        let shape = |cond: bool, tensor: u32| if cond { Ok(()) } else { Err(Error::Shape { op, tensor }) };
        let hw = |d: &TensorDesc| (d.h, d.w);
        let same = |a: &TensorDesc, b: &TensorDesc| (a.h, a.w, a.c) == (b.h, b.w, b.c);
        let mult = |m: &Multiplier| {
            if m.is_valid() {
                Ok(())
            } else {
                Err(Error::Multiplier(op))
            }
        };
        let staging = |channels: usize| {
            if channels
                .saturating_mul(STAGING_ENTRY_BYTES)
                .saturating_add(STAGING_ENTRY_BYTES)
                > self.header.staging_bytes as usize
            {
                Err(Error::StagingTooSmall(op))
            } else {
                Ok(())
            }
        };
        use DType::*;
        match o {
            Op::Zeros { .. } => {}
            Op::Conv {
                input,
                output,
                kernel,
                stride,
                pad,
                weights,
                bias,
                multipliers,
                ..
            } => {
                let (i, y) = (t(*input, I8)?, t(*output, I8)?);
                let s = conv_shape(&i, &y, *kernel, *stride, *pad);
                let dims = s.output_dims().map_err(|_| Error::Param(op))?;
                shape(dims == (y.h as usize, y.w as usize), *output)?;
                let layout = PackedLayout::of(&s).map_err(|_| Error::Param(op))?;
                let wl = layout.len().map_err(|_| Error::Param(op))?;
                self.item(op, *weights, wl)?;
                self.item(op, *bias, 4 * y.c as usize)?;
                // The O(weights) checks, once here instead of in every run (the kernels rely on
                // them; see `check_packed_weights`).
                let params = PackedConv2dParams {
                    weights: self.view.item_i8(*weights).map_err(|error| Error::Item { op, error })?,
                    bias: self.view.item_i32(*bias).map_err(|error| Error::Item { op, error })?,
                    multipliers: &[],
                    input_zero_point: i.zero_point,
                    output_zero_point: y.zero_point,
                    range: crate::kernels::OutputRange::FULL,
                };
                check_packed_weights(&s, &params).map_err(|error| Error::Kernel { op, error })?;
                self.item(op, *multipliers, 8 * y.c as usize)?;
                let m = self
                    .view
                    .item_i32(*multipliers)
                    .map_err(|error| Error::Item { op, error })?;
                for p in m.chunks_exact(2) {
                    mult(&Multiplier {
                        mantissa: p[0],
                        shift: p[1],
                    })?;
                }
                staging(y.c as usize)?;
            }
            Op::MaxPool {
                input,
                output,
                kernel,
                stride,
                pad,
            } => {
                let (i, y) = (t(*input, I8)?, t(*output, I8)?);
                if *kernel == 0 || *stride == 0 || pad >= kernel {
                    return Err(Error::Param(op));
                }
                let dim = |n: u32| {
                    (n as u64 + 2 * *pad as u64)
                        .checked_sub(*kernel as u64)
                        .map(|v| v / *stride as u64 + 1)
                };
                shape(
                    i.c == y.c && dim(i.h) == Some(y.h as u64) && dim(i.w) == Some(y.w as u64),
                    *output,
                )?;
            }
            Op::AdaptiveAvgPool { input, output } | Op::ResizeBilinear { input, output } => {
                let (i, y) = (t(*input, I8)?, t(*output, I8)?);
                shape(i.c == y.c && i.zero_point == y.zero_point, *output)?;
            }
            Op::PixelShuffle { input, output, factor } => {
                let (i, y) = (t(*input, I8)?, t(*output, I8)?);
                let f = *factor as u64;
                shape(
                    // `y.c · f²` can exceed u64 for a hostile factor (found by fuzzing); the
                    // side products cannot (u32 · u32).
                    f > 0
                        && (y.c as u64).checked_mul(f * f) == Some(i.c as u64)
                        && y.h as u64 == i.h as u64 * f
                        && y.w as u64 == i.w as u64 * f,
                    *output,
                )?;
            }
            Op::GroupNorm {
                input,
                output,
                channels,
                groups,
                ..
            } => {
                let (i, y) = (t(*input, I8)?, t(*output, I8)?);
                shape(same(&i, &y) && *groups > 0 && i.c.is_multiple_of(*groups), *output)?;
                self.item(op, *channels, 16 * y.c as usize)?;
                self.check_norm_channels(op, *channels)?;
                staging(y.c as usize)?;
            }
            Op::LayerNorm {
                input,
                output,
                channels,
                ..
            } => {
                let (i, y) = (t(*input, I8)?, t(*output, I8)?);
                shape(same(&i, &y), *output)?;
                self.item(op, *channels, 16 * y.c as usize)?;
                self.check_norm_channels(op, *channels)?;
                staging(y.c as usize)?;
            }
            Op::LutS8 { input, output, table } => {
                let (i, y) = (t(*input, I8)?, t(*output, I8)?);
                shape(same(&i, &y), *output)?;
                self.item(op, *table, LUT_S8_LEN)?;
            }
            Op::LutS8ToS16 { input, output, table } => {
                let (i, y) = (t(*input, I8)?, t(*output, I16)?);
                shape(same(&i, &y), *output)?;
                self.item(op, *table, 2 * LUT_S8_LEN)?;
                let _ = LUT_S16_LEN;
            }
            Op::RequantS8 {
                input,
                output,
                multiplier,
            } => {
                let (i, y) = (t(*input, I8)?, t(*output, I8)?);
                shape(same(&i, &y), *output)?;
                mult(multiplier)?;
            }
            Op::RequantS16S8 {
                input,
                output,
                multiplier,
            } => {
                let (i, y) = (t(*input, I16)?, t(*output, I8)?);
                shape(same(&i, &y), *output)?;
                mult(multiplier)?;
            }
            Op::Pad { input, output } | Op::Crop { input, output } => {
                let (i, y) = (t(*input, I8)?, t(*output, I8)?);
                let grows = y.h >= i.h && y.w >= i.w;
                let shrinks = y.h <= i.h && y.w <= i.w;
                let ok = if matches!(o, Op::Pad { .. }) { grows } else { shrinks };
                shape(ok && i.c == y.c && i.zero_point == y.zero_point, *output)?;
            }
            Op::Slice {
                input,
                output,
                start,
                requant,
            } => {
                let (i, y) = (t(*input, I8)?, t(*output, I8)?);
                shape(
                    hw(&i) == hw(&y) && start.checked_add(y.c).is_some_and(|e| e <= i.c),
                    *output,
                )?;
                if let Some(m) = requant {
                    mult(m)?;
                }
            }
            Op::Concat { output, inputs } => {
                let y = t(*output, I8)?;
                let mut c = 0u64;
                for ci in inputs {
                    let d = t(ci.tensor, I8)?;
                    shape(hw(&d) == hw(&y), ci.tensor)?;
                    c += d.c as u64;
                    if let Some(m) = &ci.requant {
                        mult(m)?;
                    }
                }
                shape(!inputs.is_empty() && c == y.c as u64, *output)?;
            }
            Op::AddS8 {
                a,
                b,
                output,
                left_shift,
                multiplier_a,
                multiplier_b,
                multiplier_out,
                ..
            } => {
                let (x, z, y) = (t(*a, I8)?, t(*b, I8)?, t(*output, I8)?);
                shape(same(&x, &y) && same(&z, &y), *output)?;
                if !(0..=22).contains(left_shift) {
                    return Err(Error::Param(op));
                }
                for m in [multiplier_a, multiplier_b, multiplier_out] {
                    mult(m)?;
                }
            }
            Op::AddS16 {
                a,
                b,
                output,
                multiplier_a,
                multiplier_b,
            } => {
                let (x, z, y) = (t(*a, I16)?, t(*b, I16)?, t(*output, I16)?);
                shape(same(&x, &y) && same(&z, &y), *output)?;
                mult(multiplier_a)?;
                mult(multiplier_b)?;
            }
            Op::AddPose { a, b, output } => {
                for v in [*a, *b, *output] {
                    shape(t(v, F32)?.elements() == 6, v)?;
                }
            }
            Op::MulQ15 { a, b, output } => {
                let (x, z, y) = (t(*a, I16)?, t(*b, I16)?, t(*output, I16)?);
                shape(same(&x, &y) && same(&z, &y), *output)?;
            }
            Op::GruUpdate { h, z, q, output } => {
                let y = t(*output, I16)?;
                for v in [*h, *z, *q] {
                    shape(same(&t(v, I16)?, &y), v)?;
                }
            }
            Op::WindowAttention {
                qk,
                v,
                output,
                heads,
                window,
                bias,
                logit_multiplier,
                output_multiplier,
                ..
            } => {
                let (q, vv, y) = (t(*qk, I8)?, t(*v, I8)?, t(*output, I8)?);
                shape(
                    same(&vv, &y) && hw(&q) == hw(&y) && q.c as u64 == 2 * y.c as u64,
                    *output,
                )?;
                let w = *window as usize;
                let taps = (2 * w).saturating_sub(1);
                self.item(
                    op,
                    *bias,
                    taps.saturating_mul(taps)
                        .saturating_mul(*heads as usize)
                        .saturating_mul(4),
                )?;
                mult(logit_multiplier)?;
                mult(output_multiplier)?;
            }
            Op::PoseMean { input, output, scale } => {
                let (i, y) = (t(*input, I8)?, t(*output, F32)?);
                shape(i.c == 6 && y.elements() == 6, *output)?;
                if !(scale.is_finite() && *scale > 0.0) {
                    return Err(Error::Param(op));
                }
            }
            Op::PoseToMap { input, output, scale } => {
                let (i, y) = (t(*input, F32)?, t(*output, I8)?);
                shape(i.elements() == 6 && y.c == 6, *output)?;
                if !(scale.is_finite() && *scale > 0.0) {
                    return Err(Error::Param(op));
                }
            }
            Op::Warp {
                feature,
                inverse_depth,
                pose,
                intrinsics,
                output,
                inverse_depth_scale,
                stride,
            } => {
                let (f, d, y) = (t(*feature, I8)?, t(*inverse_depth, I16)?, t(*output, I8)?);
                shape(
                    same(&f, &y) && hw(&d) == hw(&y) && d.c == 1 && f.zero_point == y.zero_point,
                    *output,
                )?;
                shape(t(*pose, F32)?.elements() == 6, *pose)?;
                shape(t(*intrinsics, F32)?.elements() == 4, *intrinsics)?;
                if !(inverse_depth_scale.is_finite() && *inverse_depth_scale > 0.0) || *stride == 0 {
                    return Err(Error::Param(op));
                }
            }
            Op::SquaredDiffMean {
                reference,
                warped,
                output,
                multiplier,
            } => {
                let (r, y) = (t(*reference, I8)?, t(*output, I8)?);
                shape(same(&r, &y) && !warped.is_empty(), *output)?;
                for w in warped {
                    shape(same(&t(*w, I8)?, &r), *w)?;
                }
                mult(multiplier)?;
            }
            Op::AttentionMatrix {
                q,
                k,
                output,
                logit_multiplier,
            } => {
                let (a, b, y) = (t(*q, I8)?, t(*k, I8)?, t(*output, U16)?);
                let n = a.h as u64 * a.w as u64;
                shape(same(&a, &b) && y.h as u64 == n && y.w as u64 == n && y.c == 1, *output)?;
                mult(logit_multiplier)?;
            }
            Op::AttentionApply {
                a,
                v,
                output,
                output_multiplier,
            } => {
                let (m, vv, y) = (t(*a, U16)?, t(*v, I8)?, t(*output, I8)?);
                let n = vv.h as u64 * vv.w as u64;
                shape(same(&vv, &y) && m.h as u64 == n && m.w as u64 == n && m.c == 1, *output)?;
                mult(output_multiplier)?;
            }
            Op::ConvexUpsample {
                inverse_depth,
                mask,
                output,
                factor,
                exp_table,
            } => {
                let (d, m, y) = (t(*inverse_depth, I16)?, t(*mask, I8)?, t(*output, I16)?);
                let f = *factor as u64;
                shape(
                    d.c == 1
                        && hw(&d) == hw(&m)
                        && m.c as u64 == 9 * f * f
                        && y.h as u64 == d.h as u64 * f
                        && y.w as u64 == d.w as u64 * f
                        && y.c == 1,
                    *output,
                )?;
                self.item(op, *exp_table, 4 * CONVEX_EXP_LEN)?;
            }
            Op::DepthOutput { input, scale } => {
                let d = t(*input, I16)?;
                let (net_h, net_w) = self.input_size();
                shape((d.h as usize, d.w as usize, d.c) == (net_h, net_w, 1), *input)?;
                if !(scale.is_finite() && *scale > 0.0) {
                    return Err(Error::Param(op));
                }
            }
        }
        Ok(())
    }

    fn check_norm_channels(&self, op: u32, r: ItemRef) -> Result<(), Error> {
        let v = self.view.item_i32(r).map_err(|error| Error::Item { op, error })?;
        for c in v.chunks_exact(4) {
            let m = Multiplier {
                mantissa: c[0],
                shift: c[1],
            };
            if !m.is_valid() || !(0..=1).contains(&c[2]) {
                return Err(Error::Multiplier(op));
            }
        }
        Ok(())
    }
}

/// The kernel shape of an [`Op::Conv`] from its tensors and parameters (the validator checks it,
/// the engine runs it).
pub(crate) fn conv_shape(
    input: &TensorDesc,
    output: &TensorDesc,
    kernel: (u32, u32),
    stride: (u32, u32),
    pad: (u32, u32),
) -> Conv2dShape {
    Conv2dShape::new(
        input.h as usize,
        input.w as usize,
        input.c as usize,
        output.c as usize,
        kernel.0 as usize,
        kernel.1 as usize,
    )
    .with_stride(stride.0 as usize, stride.1 as usize)
    .with_padding(Padding::hw(pad.0 as usize, pad.1 as usize))
}

#[cfg(all(test, feature = "std"))]
mod tests {
    use super::*;
    use std::format;

    /// Every variant says what is wrong in words (not its `Debug` name) and keeps its numbers.
    #[test]
    fn errors_display_in_words_with_their_numbers() {
        let cases = [
            (Error::Frames, "frame offsets"),
            (Error::BadIntrinsics, "focal length"),
            (Error::Inputs, "inconsistent"),
            (Error::Region, "scratch or staging"),
            (Error::ArenaMisaligned, "aligned"),
            (Error::HeaderDecode, "header"),
            (Error::TrailingProgramBytes, "after the last op"),
            (
                Error::ArenaTooSmall {
                    needed: 4096,
                    found: 100,
                },
                "100 bytes, the blob needs 4096",
            ),
            (
                Error::FrameSize {
                    offset: -1,
                    expected: 300,
                    found: 299,
                },
                "frame -1 has 299 bytes, the model takes 300",
            ),
            (
                Error::OutputSize {
                    expected: 12,
                    found: 11,
                },
                "11 values",
            ),
            (Error::TensorIndex { op: 7, tensor: 99 }, "op 7 names tensor 99"),
            (Error::OpDecode(5), "op 5"),
            (Error::Param(3), "op 3"),
        ];
        for (e, words) in cases {
            let shown = format!("{e}");
            assert!(shown.contains(words), "{shown:?} should contain {words:?}");
            assert_ne!(shown, format!("{e:?}"), "{shown:?} is the Debug form");
        }
    }
}
