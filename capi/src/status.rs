//! Status codes, their static names, and the detailed failure a call writes into the caller's
//! message buffer.

use core::ffi::c_char;
use core::fmt::{self, Write as _};

use ctadepth_runtime::format::FormatError;
use ctadepth_runtime::kernels::path::PathError;
use ctadepth_runtime::model::Error;
use ctadepth_runtime::program::MAX_FRAMES;
use ctadepth_runtime::scrub::ScrubError;

/// The result of every fallible call: `CTADEPTH_OK` or one of the `CTADEPTH_ERR_*` codes.
pub type CtadepthStatus = i32;

/// Success.
pub const CTADEPTH_OK: CtadepthStatus = 0;
/// A required pointer argument is NULL.
pub const CTADEPTH_ERR_NULL_POINTER: CtadepthStatus = 1;
/// The blob's first byte is not at a multiple of `CTADEPTH_BLOB_ALIGN` (64).
pub const CTADEPTH_ERR_BLOB_MISALIGNED: CtadepthStatus = 2;
/// The blob is not a valid ctadepth blob (truncated, corrupted, inconsistent program).
pub const CTADEPTH_ERR_BAD_BLOB: CtadepthStatus = 3;
/// The blob's format version, rounding mode or flags are ones this runtime does not read.
pub const CTADEPTH_ERR_UNSUPPORTED_VERSION: CtadepthStatus = 4;
/// The `CtadepthModel` or `CtadepthStream` storage is not aligned to 16 bytes.
pub const CTADEPTH_ERR_STORAGE_MISALIGNED: CtadepthStatus = 5;
/// The `CtadepthModel` storage does not hold a model (never parsed, or the parse failed), or the
/// `CtadepthStream` storage no stream (never initialised, or the initialisation failed).
pub const CTADEPTH_ERR_NOT_PARSED: CtadepthStatus = 6;
/// A caller buffer of a query is too small (the needed count is still written).
pub const CTADEPTH_ERR_BUFFER_TOO_SMALL: CtadepthStatus = 7;
/// The arena is smaller than `ctadepth_model_arena` says. A larger one is accepted: the runtime
/// uses its first `ctadepth_model_arena` bytes and never touches the rest.
pub const CTADEPTH_ERR_ARENA_TOO_SMALL: CtadepthStatus = 8;
/// The arena's first byte is not aligned as `ctadepth_model_arena` says.
pub const CTADEPTH_ERR_ARENA_MISALIGNED: CtadepthStatus = 9;
/// The frames do not match the model's frame offsets (count, duplicates, unknown offsets).
pub const CTADEPTH_ERR_FRAMES: CtadepthStatus = 10;
/// A frame does not have `height · width · 3` bytes.
pub const CTADEPTH_ERR_FRAME_SIZE: CtadepthStatus = 11;
/// An output buffer does not have `height · width` floats.
pub const CTADEPTH_ERR_OUTPUT_SIZE: CtadepthStatus = 12;
/// An output float buffer is not aligned to 4 bytes.
pub const CTADEPTH_ERR_OUTPUT_MISALIGNED: CtadepthStatus = 13;
/// Two buffers that must be disjoint share bytes (arena, outputs, frames, blob, model storage).
/// Checked before any length: a frame whose `len` runs into the arena or an output is this, not
/// `CTADEPTH_ERR_FRAME_SIZE`.
pub const CTADEPTH_ERR_OVERLAP: CtadepthStatus = 14;
/// Intrinsics not finite or with a focal length that is not positive.
pub const CTADEPTH_ERR_BAD_INTRINSICS: CtadepthStatus = 15;
/// The workers descriptor is unusable (count 0, above the model's scratch slots or
/// `CTADEPTH_MAX_WORKERS`, no `run` function for several workers) or its `run` broke the contract
/// (a part skipped or run twice, a bad part or worker index, one worker index used twice at once).
pub const CTADEPTH_ERR_WORKERS: CtadepthStatus = 16;
/// The kernel choice is not one of the `CTADEPTH_KERNELS_*` values.
pub const CTADEPTH_ERR_KERNEL_CHOICE: CtadepthStatus = 17;
/// The kernel path asked for is not available on this CPU or in this build.
pub const CTADEPTH_ERR_KERNEL_UNAVAILABLE: CtadepthStatus = 18;
/// A kernel refused its arguments during the run (an inconsistency the blob validation missed).
pub const CTADEPTH_ERR_KERNEL: CtadepthStatus = 19;
/// A Rust panic was caught at the API boundary (a bug in the library: please report it).
pub const CTADEPTH_ERR_PANIC: CtadepthStatus = 20;
/// The blob has no stream plan (format 2, or an older converter): it runs only in full
/// (`ctadepth_run`); convert the model again to stream it.
pub const CTADEPTH_ERR_NO_STREAM_PLAN: CtadepthStatus = 21;
/// A camera frame the reference needs (the reference plus one of the model's frame offsets) is not
/// in the stream's cache: not encoded yet, already overwritten by a newer frame, or its encode
/// failed. Skip this reference; later ones are unaffected.
pub const CTADEPTH_ERR_NOT_CACHED: CtadepthStatus = 22;
/// The stream was initialised from another blob's model, or its frames are cached in another arena
/// (the one of its first encoded frame).
pub const CTADEPTH_ERR_STREAM_MISMATCH: CtadepthStatus = 23;

/// The blob changed since it was parsed: a scrub found a slice whose CRC differs from the one
/// taken at `ctadepth_scrub_init` (or the whole blob no longer has its header's CRC there), the
/// scrubber was handed another blob's model, or a run found the program bytes changed (checked
/// before the first op of every run; nothing ran). Treat the model as unusable (reload the blob).
pub const CTADEPTH_ERR_CORRUPTED: CtadepthStatus = 24;
/// A scrubber's slice count outside `1..=256`.
pub const CTADEPTH_ERR_SCRUB_SLICES: CtadepthStatus = 25;

/// The highest status code.
const LAST: CtadepthStatus = CTADEPTH_ERR_SCRUB_SLICES;

/// Every status's name, in code order (`NAMES[code]` is the name of `code`): byte strings with
/// their NUL, as cbindgen 0.24 cannot parse `c"..."` literals.
const NAMES: [&[u8]; LAST as usize + 1] = [
    b"CTADEPTH_OK\0",
    b"CTADEPTH_ERR_NULL_POINTER\0",
    b"CTADEPTH_ERR_BLOB_MISALIGNED\0",
    b"CTADEPTH_ERR_BAD_BLOB\0",
    b"CTADEPTH_ERR_UNSUPPORTED_VERSION\0",
    b"CTADEPTH_ERR_STORAGE_MISALIGNED\0",
    b"CTADEPTH_ERR_NOT_PARSED\0",
    b"CTADEPTH_ERR_BUFFER_TOO_SMALL\0",
    b"CTADEPTH_ERR_ARENA_TOO_SMALL\0",
    b"CTADEPTH_ERR_ARENA_MISALIGNED\0",
    b"CTADEPTH_ERR_FRAMES\0",
    b"CTADEPTH_ERR_FRAME_SIZE\0",
    b"CTADEPTH_ERR_OUTPUT_SIZE\0",
    b"CTADEPTH_ERR_OUTPUT_MISALIGNED\0",
    b"CTADEPTH_ERR_OVERLAP\0",
    b"CTADEPTH_ERR_BAD_INTRINSICS\0",
    b"CTADEPTH_ERR_WORKERS\0",
    b"CTADEPTH_ERR_KERNEL_CHOICE\0",
    b"CTADEPTH_ERR_KERNEL_UNAVAILABLE\0",
    b"CTADEPTH_ERR_KERNEL\0",
    b"CTADEPTH_ERR_PANIC\0",
    b"CTADEPTH_ERR_NO_STREAM_PLAN\0",
    b"CTADEPTH_ERR_NOT_CACHED\0",
    b"CTADEPTH_ERR_STREAM_MISMATCH\0",
    b"CTADEPTH_ERR_CORRUPTED\0",
    b"CTADEPTH_ERR_SCRUB_SLICES\0",
];

/// The name of a value that is no status (a byte string, as `NAMES`).
const UNKNOWN: &[u8] = b"CTADEPTH_ERR_UNKNOWN\0";

const _: () = {
    assert!(UNKNOWN[UNKNOWN.len() - 1] == 0);
    let mut i = 0;
    while i < NAMES.len() {
        // Each name is handed to C as a NUL-terminated string.
        assert!(NAMES[i][NAMES[i].len() - 1] == 0);
        i += 1;
    }
};

/// The static name of `code` (`"CTADEPTH_ERR_ARENA_TOO_SMALL"`), or `"CTADEPTH_ERR_UNKNOWN"` for a
/// value that is not a status. Never NULL; the string lives as long as the program.
#[no_mangle]
pub extern "C" fn ctadepth_error_name(code: CtadepthStatus) -> *const c_char {
    usize::try_from(code)
        .ok()
        .and_then(|i| NAMES.get(i))
        .map_or(UNKNOWN.as_ptr(), |n| n.as_ptr())
        .cast::<c_char>()
}

/// Why a contract of the caller's workers was broken (see `CtadepthWorkers`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum WorkersFault {
    /// `count` is 0 or above what this library or the model takes.
    BadCount {
        /// The descriptor's count.
        count: usize,
        /// The most this run takes.
        max: usize,
    },
    /// `run` is NULL but `count` is above 1.
    NoRun {
        /// The descriptor's count.
        count: usize,
    },
    /// `run` returned without every part having been run exactly once, or called the task with
    /// a bad index or one worker index twice at the same time.
    Contract,
}

/// A model's frame offsets, for messages (`-2, -1, 0, 1`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Offsets {
    values: [i32; MAX_FRAMES],
    len: usize,
}

impl Offsets {
    /// The offsets of `values` (the first `MAX_FRAMES`; a model has no more), in ascending order.
    pub(crate) fn new(values: impl IntoIterator<Item = i32>) -> Self {
        let mut o = Self {
            values: [0; MAX_FRAMES],
            len: 0,
        };
        for (slot, v) in o.values.iter_mut().zip(values) {
            *slot = v;
            o.len += 1;
        }
        o.values[..o.len].sort_unstable();
        o
    }

    /// The offsets.
    pub(crate) fn as_slice(&self) -> &[i32] {
        &self.values[..self.len]
    }
}

impl fmt::Display for Offsets {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, o) in self.as_slice().iter().enumerate() {
            if i > 0 {
                f.write_str(", ")?;
            }
            write!(f, "{o}")?;
        }
        Ok(())
    }
}

/// How the frames of a full run miss the model's frame offsets: the first problem in the order
/// the runtime checks them (the count, then each frame in array order).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum FramesFault {
    /// `given` frames, the model takes one per offset.
    Count { given: usize, offsets: Offsets },
    /// `frames[first]` and `frames[second]` have the same offset.
    Duplicate {
        offset: i32,
        first: usize,
        second: usize,
        offsets: Offsets,
    },
    /// `frames[index]` has an offset the model does not take.
    Unknown {
        index: usize,
        offset: i32,
        offsets: Offsets,
    },
}

impl FramesFault {
    /// The first way `given` (the frames' offsets in array order) misses `offsets`, if any.
    pub(crate) fn find(given: &[i32], offsets: Offsets) -> Option<Self> {
        if given.len() != offsets.len {
            return Some(Self::Count {
                given: given.len(),
                offsets,
            });
        }
        for (i, &offset) in given.iter().enumerate() {
            if let Some(first) = given[..i].iter().position(|&g| g == offset) {
                return Some(Self::Duplicate {
                    offset,
                    first,
                    second: i,
                    offsets,
                });
            }
            if !offsets.as_slice().contains(&offset) {
                return Some(Self::Unknown {
                    index: i,
                    offset,
                    offsets,
                });
            }
        }
        None
    }
}

impl fmt::Display for FramesFault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Count { given, offsets } => write!(
                f,
                "{given} frames given, the model takes {}: one per frame offset (the model's frame offsets: {offsets})",
                offsets.len
            ),
            Self::Duplicate {
                offset,
                first,
                second,
                offsets,
            } => write!(
                f,
                "frames[{first}] and frames[{second}] both have offset {offset}; the model takes one frame per \
                 offset (the model's frame offsets: {offsets})"
            ),
            Self::Unknown { index, offset, offsets } => write!(
                f,
                "frames[{index}] has offset {offset}, which is not one of the model's frame offsets ({offsets})"
            ),
        }
    }
}

/// Everything a call can fail with, displayed into the caller's message buffer.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Failure {
    /// A NULL argument, by name.
    Null(&'static str),
    /// The storage of a `CtadepthModel` or `CtadepthStream` (by type name) is not 16-aligned.
    StorageMisaligned(&'static str),
    /// The model storage holds no parsed model.
    NotParsed,
    /// The stream storage holds no stream.
    NoStream,
    /// The stream belongs to another blob (`"model"`) or caches its frames in another arena
    /// (`"arena"`).
    StreamMismatch(&'static str),
    /// Camera frame `frame` took its sequence number, but its encode broke the workers contract,
    /// so its cache slot holds no usable features.
    BrokenFrame { frame: u64 },
    /// The frames of a full run do not match the model's frame offsets.
    Frames(FramesFault),
    /// The arena's first byte, at `address`, is not a multiple of `align`.
    ArenaMisaligned { address: usize, align: usize },
    /// A camera frame of a stream has `found` bytes, the model takes `height · width · 3`.
    CameraFrameSize { found: usize, height: usize, width: usize },
    /// A query buffer holds `capacity` values, `needed` are needed.
    BufferTooSmall { needed: usize, capacity: usize },
    /// More frames than any model takes.
    TooManyFrames { given: usize, max: usize },
    /// A float output is not 4-aligned, by name.
    OutputMisaligned(&'static str),
    /// An output length whose byte size overflows the address space, by name.
    OutputTooLong(&'static str),
    /// Two buffers share bytes, by name.
    Overlap(&'static str, &'static str),
    /// A buffer runs past the end of the address space, by name.
    Wraps(&'static str),
    /// An unknown kernel choice value.
    KernelChoice(u32),
    /// A kernel path the CPU or build lacks.
    Path(PathError),
    /// The workers descriptor or callback.
    Workers(WorkersFault),
    /// The runtime refused the blob or the run.
    Model(Error),
    /// The scrubber storage holds no scrubber.
    NoScrubber,
    /// The scrubber was made from another blob's model.
    ScrubMismatch,
    /// A scrub found the blob changed, or the slice count is out of range.
    Scrub(ScrubError),
}

impl From<Error> for Failure {
    fn from(e: Error) -> Self {
        Failure::Model(e)
    }
}

impl Failure {
    /// The status code of this failure.
    pub(crate) fn code(&self) -> CtadepthStatus {
        match self {
            Failure::Null(_) => CTADEPTH_ERR_NULL_POINTER,
            Failure::StorageMisaligned(_) => CTADEPTH_ERR_STORAGE_MISALIGNED,
            Failure::NotParsed | Failure::NoStream => CTADEPTH_ERR_NOT_PARSED,
            Failure::StreamMismatch(_) => CTADEPTH_ERR_STREAM_MISMATCH,
            Failure::BrokenFrame { .. } => CTADEPTH_ERR_NOT_CACHED,
            Failure::BufferTooSmall { .. } => CTADEPTH_ERR_BUFFER_TOO_SMALL,
            Failure::TooManyFrames { .. } | Failure::Frames(_) => CTADEPTH_ERR_FRAMES,
            Failure::ArenaMisaligned { .. } => CTADEPTH_ERR_ARENA_MISALIGNED,
            Failure::CameraFrameSize { .. } => CTADEPTH_ERR_FRAME_SIZE,
            Failure::OutputMisaligned(_) => CTADEPTH_ERR_OUTPUT_MISALIGNED,
            Failure::OutputTooLong(_) => CTADEPTH_ERR_OUTPUT_SIZE,
            Failure::Overlap(..) | Failure::Wraps(_) => CTADEPTH_ERR_OVERLAP,
            Failure::KernelChoice(_) => CTADEPTH_ERR_KERNEL_CHOICE,
            Failure::Path(_) => CTADEPTH_ERR_KERNEL_UNAVAILABLE,
            Failure::Workers(_) => CTADEPTH_ERR_WORKERS,
            Failure::Model(e) => model_code(e),
            Failure::NoScrubber => CTADEPTH_ERR_NOT_PARSED,
            Failure::ScrubMismatch => CTADEPTH_ERR_CORRUPTED,
            Failure::Scrub(ScrubError::SliceCount { .. }) => CTADEPTH_ERR_SCRUB_SLICES,
            Failure::Scrub(_) => CTADEPTH_ERR_CORRUPTED,
        }
    }
}

/// The status of a runtime error.
fn model_code(e: &Error) -> CtadepthStatus {
    match e {
        Error::Format(FormatError::Misaligned { .. }) => CTADEPTH_ERR_BLOB_MISALIGNED,
        Error::Format(
            FormatError::UnsupportedVersion { .. }
            | FormatError::UnsupportedRounding { .. }
            | FormatError::UnsupportedFlags { .. },
        ) => CTADEPTH_ERR_UNSUPPORTED_VERSION,
        Error::TooManyWorkers { .. } => CTADEPTH_ERR_WORKERS,
        Error::ArenaTooSmall { .. } => CTADEPTH_ERR_ARENA_TOO_SMALL,
        Error::ArenaMisaligned => CTADEPTH_ERR_ARENA_MISALIGNED,
        Error::Frames => CTADEPTH_ERR_FRAMES,
        Error::FrameSize { .. } => CTADEPTH_ERR_FRAME_SIZE,
        Error::BadIntrinsics => CTADEPTH_ERR_BAD_INTRINSICS,
        Error::OutputSize { .. } => CTADEPTH_ERR_OUTPUT_SIZE,
        Error::Kernel { .. } => CTADEPTH_ERR_KERNEL,
        Error::NoStreamPlan => CTADEPTH_ERR_NO_STREAM_PLAN,
        Error::NotCached { .. } => CTADEPTH_ERR_NOT_CACHED,
        Error::ProgramChanged { .. } => CTADEPTH_ERR_CORRUPTED,
        // Every other variant is the runtime refusing the blob itself (container or program
        // validation, or an item the program names), which the caller fixes by converting again.
        // A catch-all rather than a list, so that validation errors the runtime gains later map
        // here without an ABI change.
        _ => CTADEPTH_ERR_BAD_BLOB,
    }
}

impl fmt::Display for Failure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Failure::Null(arg) => write!(f, "`{arg}` is NULL"),
            Failure::StorageMisaligned(ty) => {
                write!(f, "the {ty} storage is not aligned to 16 bytes (declare it as a {ty})")
            }
            Failure::NotParsed => f.write_str(
                "the CtadepthModel storage holds no model: call ctadepth_model_parse first and check its status",
            ),
            Failure::NoScrubber => f.write_str(
                "the CtadepthScrubber storage holds no scrubber: call ctadepth_scrub_init first and check its status",
            ),
            Failure::ScrubMismatch => f.write_str(
                "the scrubber was made from another blob's model: pass that model, or call ctadepth_scrub_init for \
                 this one",
            ),
            Failure::Scrub(e) => write!(f, "{e}"),
            Failure::NoStream => f.write_str(
                "the CtadepthStream storage holds no stream: call ctadepth_stream_init first and check its status",
            ),
            Failure::StreamMismatch("model") => f.write_str(
                "the stream was initialised from another blob's model: pass that model, or call \
                 ctadepth_stream_init for this one",
            ),
            Failure::StreamMismatch(_) => f.write_str(
                "the stream's frames are cached in another arena (the one of its first encoded frame): pass \
                 that arena on every call, or call ctadepth_stream_init to start over",
            ),
            Failure::BrokenFrame { frame } => write!(
                f,
                "camera frame {frame} of this reference is not in the stream's cache: its encode failed (the \
                 workers broke their contract); later references that do not need it still run"
            ),
            Failure::BufferTooSmall { needed, capacity } => {
                write!(f, "the buffer holds {capacity} values, {needed} are needed")
            }
            Failure::TooManyFrames { given, max } => {
                write!(f, "{given} frames given, no model takes more than {max}")
            }
            Failure::Frames(fault) => write!(f, "{fault}"),
            Failure::ArenaMisaligned { address, align } => write!(
                f,
                "the arena's first byte is at {address:#x}, which is not a multiple of {align} (the alignment \
                 ctadepth_model_arena gives)"
            ),
            Failure::CameraFrameSize { found, height, width } => write!(
                f,
                "the camera frame has {found} bytes, the model takes {} (H x W x 3 = {height} x {width} x 3 u8 RGB at \
                 the network size)",
                height * width * 3
            ),
            Failure::OutputMisaligned(arg) => write!(f, "`{arg}` is not aligned to 4 bytes (it must point to floats)"),
            Failure::OutputTooLong(arg) => write!(f, "`{arg}`'s length overflows the address space"),
            Failure::Overlap(a, b) => write!(f, "`{a}` and `{b}` share bytes; they must be disjoint"),
            Failure::Wraps(arg) => write!(f, "`{arg}` runs past the end of the address space"),
            Failure::KernelChoice(v) => write!(
                f,
                "kernel choice {v} is not a CTADEPTH_KERNELS_* value (auto 0, reference 1, avx2 2, neon 3, dotprod 4)"
            ),
            Failure::Path(e) => write!(f, "{e}"),
            Failure::Workers(WorkersFault::BadCount { count, max }) => {
                write!(f, "the workers descriptor has count {count}; this run takes 1 to {max}")
            }
            Failure::Workers(WorkersFault::NoRun { count }) => {
                write!(f, "the workers descriptor has count {count} but no run function")
            }
            Failure::Workers(WorkersFault::Contract) => f.write_str(
                "the workers' run function broke its contract (every part exactly once, part < parts, worker < \
                 count, one worker index never used twice at the same time); the outputs are undefined",
            ),
            Failure::Model(e) => write!(f, "{e}"),
        }
    }
}

/// The caller's optional message buffer: NUL-terminated text, cut (at a character boundary) to
/// fit.
#[derive(Clone, Copy)]
pub(crate) struct Message {
    ptr: *mut u8,
    cap: usize,
}

impl Message {
    /// The buffer `[ptr, ptr + len)`; NULL or `len == 0` means none.
    pub(crate) fn new(ptr: *mut c_char, len: usize) -> Self {
        Self {
            ptr: ptr.cast::<u8>(),
            cap: if ptr.is_null() { 0 } else { len },
        }
    }

    /// Writes `text` (cut to the buffer) and a NUL.
    ///
    /// # Safety
    /// The buffer given to `Message::new` must be writable for its length and not borrowed.
    pub(crate) unsafe fn write(&self, text: impl fmt::Display) {
        if self.cap == 0 {
            return;
        }
        // SAFETY: the caller's buffer of `cap >= 1` writable bytes (function contract).
        let buf = unsafe { core::slice::from_raw_parts_mut(self.ptr, self.cap) };
        let mut w = Cut { buf, len: 0 };
        let _ = write!(w, "{text}");
        let end = w.len;
        w.buf[end] = 0;
    }
}

/// A `fmt::Write` that keeps what fits in `buf` minus one byte for the NUL, whole characters only.
struct Cut<'b> {
    buf: &'b mut [u8],
    len: usize,
}

impl fmt::Write for Cut<'_> {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        let room = self.buf.len() - 1 - self.len;
        let mut take = s.len().min(room);
        while !s.is_char_boundary(take) {
            take -= 1;
        }
        self.buf[self.len..self.len + take].copy_from_slice(&s.as_bytes()[..take]);
        self.len += take;
        if take < s.len() {
            // Stops formatting: nothing more fits.
            return Err(fmt::Error);
        }
        Ok(())
    }
}

#[cfg(all(test, feature = "std"))]
mod tests {
    use super::*;
    use core::ffi::CStr;

    fn name(code: CtadepthStatus) -> &'static str {
        // SAFETY: `ctadepth_error_name` returns a static NUL-terminated string.
        unsafe { CStr::from_ptr(ctadepth_error_name(code)) }.to_str().unwrap()
    }

    #[test]
    fn every_code_has_its_own_name_and_unknown_codes_do_not_alias() {
        let codes = [
            (CTADEPTH_OK, "CTADEPTH_OK"),
            (CTADEPTH_ERR_NULL_POINTER, "CTADEPTH_ERR_NULL_POINTER"),
            (CTADEPTH_ERR_ARENA_TOO_SMALL, "CTADEPTH_ERR_ARENA_TOO_SMALL"),
            (CTADEPTH_ERR_PANIC, "CTADEPTH_ERR_PANIC"),
            (CTADEPTH_ERR_NO_STREAM_PLAN, "CTADEPTH_ERR_NO_STREAM_PLAN"),
            (CTADEPTH_ERR_NOT_CACHED, "CTADEPTH_ERR_NOT_CACHED"),
            (CTADEPTH_ERR_STREAM_MISMATCH, "CTADEPTH_ERR_STREAM_MISMATCH"),
            (CTADEPTH_ERR_CORRUPTED, "CTADEPTH_ERR_CORRUPTED"),
            (CTADEPTH_ERR_SCRUB_SLICES, "CTADEPTH_ERR_SCRUB_SLICES"),
        ];
        for (c, n) in codes {
            assert_eq!(name(c), n);
        }
        let mut seen = std::collections::HashSet::new();
        for c in 0..=LAST {
            assert!(seen.insert(name(c)), "code {c} shares its name");
        }
        for c in [-1, LAST + 1, i32::MIN, i32::MAX] {
            assert_eq!(name(c), "CTADEPTH_ERR_UNKNOWN");
        }
    }

    #[test]
    fn messages_are_cut_at_a_character_boundary_and_nul_terminated() {
        let mut buf = [0x55u8; 8];
        let m = Message::new(buf.as_mut_ptr().cast(), buf.len());
        // SAFETY: `buf` is a live, exclusively borrowed 8-byte buffer.
        unsafe { m.write("ab\u{e9}\u{e9}\u{e9}xyz") };
        // 7 bytes of room: "ab" and two 2-byte characters; the third would be split, so it stops
        // there, and the byte after the NUL is untouched.
        assert_eq!(buf, *b"ab\xc3\xa9\xc3\xa9\0\x55");
        let mut one = [0x55u8; 1];
        let m = Message::new(one.as_mut_ptr().cast(), 1);
        // SAFETY: as above.
        unsafe { m.write("anything") };
        assert_eq!(one, [0]);
        // A NULL buffer is never touched.
        // SAFETY: NULL means no buffer.
        unsafe { Message::new(core::ptr::null_mut(), 100).write("x") };
    }

    #[test]
    fn frames_faults_name_the_first_frame_that_misses_the_offsets_in_the_runtime_s_order() {
        let offsets = Offsets::new([0, -1, 1, -2]);
        assert_eq!(offsets.as_slice(), [-2, -1, 0, 1]);
        assert_eq!(FramesFault::find(&[1, 0, -2, -1], offsets), None);
        assert_eq!(
            FramesFault::find(&[0, -1, 1], offsets),
            Some(FramesFault::Count { given: 3, offsets })
        );
        // A duplicate before an unknown offset, and the other way round: the first in array order.
        let dup = FramesFault::find(&[0, 0, 7, 1], offsets);
        assert_eq!(
            dup,
            Some(FramesFault::Duplicate {
                offset: 0,
                first: 0,
                second: 1,
                offsets
            })
        );
        let unknown = FramesFault::find(&[0, 7, 0, 1], offsets);
        assert_eq!(
            unknown,
            Some(FramesFault::Unknown {
                index: 1,
                offset: 7,
                offsets
            })
        );
        let text = |f: FramesFault| std::format!("{}", Failure::Frames(f));
        assert_eq!(
            text(FramesFault::Count { given: 3, offsets }),
            "3 frames given, the model takes 4: one per frame offset (the model's frame offsets: -2, -1, 0, 1)"
        );
        assert_eq!(
            text(dup.unwrap()),
            "frames[0] and frames[1] both have offset 0; the model takes one frame per offset (the model's frame \
             offsets: -2, -1, 0, 1)"
        );
        assert_eq!(
            text(unknown.unwrap()),
            "frames[1] has offset 7, which is not one of the model's frame offsets (-2, -1, 0, 1)"
        );
        assert_eq!(Failure::Frames(unknown.unwrap()).code(), CTADEPTH_ERR_FRAMES);
        let misaligned = Failure::ArenaMisaligned {
            address: 0x1001,
            align: 16,
        };
        assert_eq!(misaligned.code(), CTADEPTH_ERR_ARENA_MISALIGNED);
        assert_eq!(
            std::format!("{misaligned}"),
            "the arena's first byte is at 0x1001, which is not a multiple of 16 (the alignment ctadepth_model_arena \
             gives)"
        );
    }

    #[test]
    fn runtime_errors_map_to_their_class() {
        let cases = [
            (Error::Format(FormatError::TooShort { len: 3 }), CTADEPTH_ERR_BAD_BLOB),
            (
                Error::Format(FormatError::Misaligned { address: 1 }),
                CTADEPTH_ERR_BLOB_MISALIGNED,
            ),
            (
                Error::Format(FormatError::UnsupportedVersion { found: 99 }),
                CTADEPTH_ERR_UNSUPPORTED_VERSION,
            ),
            (Error::HeaderDecode, CTADEPTH_ERR_BAD_BLOB),
            (Error::ArenaMisaligned, CTADEPTH_ERR_ARENA_MISALIGNED),
            (Error::TooManyWorkers { requested: 3, slots: 2 }, CTADEPTH_ERR_WORKERS),
            (Error::BadIntrinsics, CTADEPTH_ERR_BAD_INTRINSICS),
            (Error::NoStreamPlan, CTADEPTH_ERR_NO_STREAM_PLAN),
            (Error::NotCached { frame: -1 }, CTADEPTH_ERR_NOT_CACHED),
            (Error::ProgramChanged { parsed: 1, now: 2 }, CTADEPTH_ERR_CORRUPTED),
        ];
        for (e, code) in cases {
            assert_eq!(Failure::from(e).code(), code, "{e:?}");
        }
    }
}
