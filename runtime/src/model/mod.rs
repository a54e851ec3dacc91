//! A validated model: a blob whose program decodes and is consistent, ready for
//! [`crate::engine::Engine::run`]. [`Model::parse`] never panics and never allocates.
//!
//! The model layer validates everything in a blob: the program (tensor table, regions, inputs,
//! every op, checked by op family) and the stream plan ([`StreamPlanError`]), in the private
//! `validate` module; the engine and [`crate::stream`] only run what passed.

mod validate;

pub use validate::StreamPlanError;

use crate::format::{BlobView, FormatError};
use crate::kernels::{Conv2dShape, KernelError, Padding};
use crate::program::{DType, Op, ProgramHeader, StreamPlan, TensorDesc, TENSOR_RECORD_LEN};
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
    /// The program bytes (tensor table, ops, stream plan) differ from those [`Model::parse`]
    /// validated: the blob changed in memory after parse (a flash or RAM fault). Checked at the
    /// start of every run, before any op; nothing was written.
    ProgramChanged {
        /// CRC-32 of the program bytes at parse.
        parsed: u32,
        /// CRC-32 of the program bytes now.
        now: u32,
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
            Error::ProgramChanged { parsed, now } => write!(
                f,
                "blob: the program bytes changed since they were validated (CRC-32 {parsed:#010x} at parse, \
                 {now:#010x} now): the blob is corrupted in memory; nothing ran"
            ),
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
                "the frame at offset {offset} has {found} bytes, the model takes {expected} (H x W x 3 u8 RGB)"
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
    /// CRC-32 of the program bytes as validated ([`Model::check_program`]).
    program_crc: u32,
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
            program_crc: crc32fast::hash(program),
            view,
            header,
            stream,
            tensors,
            ops,
        };
        validate::program(&model)?;
        if let Some(plan) = &model.stream {
            validate::validate_plan(&model, plan).map_err(Error::StreamPlan)?;
        }
        Ok(model)
    }

    /// Checks that the program bytes (tensor table, ops, stream plan: everything the engine
    /// decodes again at run time and would otherwise trust as validated) are still those
    /// [`Model::parse`] validated, by their CRC-32 (127 KB for the bundled tiny blob).
    /// [`Error::ProgramChanged`] otherwise. Every run calls it before its first op; the data
    /// items (weights, multipliers, tables) are values the kernels take at any bit pattern and
    /// are left to [`crate::scrub::Scrubber`].
    pub fn check_program(&self) -> Result<(), Error> {
        let now = crc32fast::hash(self.view.program());
        if now == self.program_crc {
            Ok(())
        } else {
            Err(Error::ProgramChanged {
                parsed: self.program_crc,
                now,
            })
        }
    }

    /// This model as if its blob had changed after [`Model::parse`] into `bytes` (a copy of the
    /// blob, same length, 64-aligned, with faults injected): the validated header, stream plan
    /// and program CRC are this model's, every byte read at run time comes from `bytes`. For
    /// fault-injection campaigns; `None` when `bytes` is not a same-length 64-aligned buffer.
    #[cfg(feature = "fault-injection")]
    pub fn with_blob_changed_after_parse<'b>(&self, bytes: &'b [u8]) -> Option<Model<'b>> {
        let view = self.view.rebind(bytes)?;
        let base = self.view.bytes().as_ptr() as usize;
        let at = |s: &[u8]| s.as_ptr() as usize - base;
        let tensors = bytes.get(at(self.tensors)..at(self.tensors) + self.tensors.len())?;
        let ops = bytes.get(at(self.ops)..at(self.ops) + self.ops.len())?;
        Some(Model {
            view,
            header: self.header.clone(),
            stream: self.stream.clone(),
            tensors,
            ops,
            program_crc: self.program_crc,
        })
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
                "the frame at offset -1 has 299 bytes, the model takes 300",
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
            (
                Error::ProgramChanged {
                    parsed: 0x1234,
                    now: 0x5678,
                },
                "changed since they were validated",
            ),
        ];
        for (e, words) in cases {
            let shown = format!("{e}");
            assert!(shown.contains(words), "{shown:?} should contain {words:?}");
            assert_ne!(shown, format!("{e:?}"), "{shown:?} is the Debug form");
        }
    }
}
