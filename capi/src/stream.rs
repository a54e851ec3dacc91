//! Streaming from C: the runtime's `Stream` (each camera frame's encoder run once into the cache
//! ring of the arena, the per-reference part run from the cache) in caller storage.
//!
//! A `CtadepthStream` holds a tag, the identity of the blob it was initialised from and of the
//! arena its frames are cached in, and the runtime's `Stream` (plain integers). The identities turn
//! the two ways C can silently get wrong bytes out of a stream (another model's stream, another
//! arena than the one holding the cache) into `CTADEPTH_ERR_STREAM_MISMATCH`.
//!
//! A caller's workers callback that breaks its contract during an encode leaves that frame's cache
//! slot with unusable features, yet the runtime's `Stream` already counted the frame: the storage
//! remembers the frame per slot, and every reference that needs it is refused with
//! `CTADEPTH_ERR_NOT_CACHED` until a later frame takes the slot over.

use core::ffi::c_char;
use core::mem::{align_of, size_of};

use ctadepth_runtime::engine::{Output, RunOptions};
use ctadepth_runtime::model::{Error, Model};
use ctadepth_runtime::program::MAX_CACHE_SLOTS;
use ctadepth_runtime::stream::Stream;
use ctadepth_runtime::workers::{SingleCore, Workers};

use crate::status::{Failure, Message, WorkersFault};
use crate::workers::CallerWorkers;
use crate::{
    caller_workers, clear_poses, explain, guard, model_ref, non_null, output_ranges, output_slices, put, query,
    read_intrinsics, select_kernels, write_poses, CtadepthKernels, CtadepthModel, CtadepthOutput, CtadepthStatus,
    CtadepthWorkers, Ranges,
};

/// Bytes of a `CtadepthStream`.
pub const CTADEPTH_STREAM_STORAGE_BYTES: usize = 1024;

/// Caller storage for a camera stream of one model over one arena. Declare one (static, stack or
/// inside a struct: it is 16-aligned by its type) and fill it with `ctadepth_stream_init`. It holds
/// no resources and needs no release; the frames it has encoded live in the arena's cache ring, so
/// pass the same arena to every call of one stream. A copy is a snapshot of the bookkeeping over
/// that same cache: keep using one copy only.
#[repr(C, align(16))]
pub struct CtadepthStream {
    _storage: [u8; CTADEPTH_STREAM_STORAGE_BYTES],
}

/// The storage tag of an initialised stream ("CTADSTRM"); any other value means no stream.
const TAG: u64 = u64::from_le_bytes(*b"CTADSTRM");

/// Where the `State` starts in the storage (after the tag, at its alignment).
const STATE_OFFSET: usize = 16;

/// Marks a slot whose last encode kept the workers contract.
const NONE: u64 = u64::MAX;

/// What a `CtadepthStream` holds after the tag. Every field is a plain integer (the addresses are
/// only compared, never dereferenced), so any bytes under a valid tag are a valid `State`.
struct State {
    /// Address and length of the blob of the model the stream was initialised from.
    blob: usize,
    blob_len: usize,
    /// Address of the arena of the first encoded frame (0 before it).
    arena: usize,
    /// Per cache slot: the frame whose encode broke the workers contract, or `NONE`.
    broken: [u64; MAX_CACHE_SLOTS],
    stream: Stream,
}

const _: () = {
    assert!(STATE_OFFSET >= size_of::<u64>());
    assert!(STATE_OFFSET + size_of::<State>() <= CTADEPTH_STREAM_STORAGE_BYTES);
    assert!(align_of::<State>() <= align_of::<CtadepthStream>());
    assert!(STATE_OFFSET.is_multiple_of(align_of::<State>()));
};

impl State {
    /// Fails unless `model` is the one this stream was initialised from (its blob, wherever the
    /// caller has copied the `CtadepthModel`) and `arena` the one holding the cache, if any.
    fn check(&self, model: &Model<'_>, arena: *const u8) -> Result<(), Failure> {
        let blob = model.view().bytes();
        if (blob.as_ptr() as usize, blob.len()) != (self.blob, self.blob_len) {
            return Err(Failure::StreamMismatch("model"));
        }
        if self.arena != 0 && self.arena != arena as usize {
            return Err(Failure::StreamMismatch("arena"));
        }
        Ok(())
    }
}

/// The storage of `stream`, checked for NULL and alignment.
fn storage(stream: *const CtadepthStream) -> Result<*const CtadepthStream, Failure> {
    non_null(stream, "stream")?;
    if !(stream as usize).is_multiple_of(align_of::<CtadepthStream>()) {
        return Err(Failure::StorageMisaligned("CtadepthStream"));
    }
    Ok(stream)
}

/// The state in `stream`.
///
/// # Safety
/// `stream` must be NULL or point to a readable `CtadepthStream`, which, if it holds the tag, was
/// filled by `ctadepth_stream_init`.
unsafe fn state_ptr(stream: *const CtadepthStream) -> Result<*mut State, Failure> {
    let stream = storage(stream)?;
    // SAFETY: a readable, aligned CtadepthStream (contract) starts with 8 tag bytes.
    if unsafe { stream.cast::<u64>().read() } != TAG {
        return Err(Failure::NoStream);
    }
    // SAFETY: inside the storage (compile-time assertions); init wrote a `State` there before the
    // tag.
    Ok(unsafe { stream.cast::<u8>().add(STATE_OFFSET) }
        .cast::<State>()
        .cast_mut())
}

/// Writes the bytes of the stream cache ring inside the arena (`ctadepth_model_arena` includes
/// them): 0 for a blob without a stream plan, which runs only in full.
///
/// # Safety
/// `model` as for `ctadepth_run`; `bytes` writable or NULL.
#[no_mangle]
pub unsafe extern "C" fn ctadepth_model_cache_bytes(model: *const CtadepthModel, bytes: *mut usize) -> CtadepthStatus {
    // SAFETY: the pointers per the contract.
    unsafe {
        query(model, |m| {
            put(bytes, "bytes", m.stream_plan().map_or(0, |p| p.cache_bytes()))
        })
    }
}

/// Starts a camera stream of `model` in `stream` (no frame encoded; the next frame gets sequence
/// number 0). Calling it again on the same storage starts over. On failure `stream` holds no
/// stream afterwards, except for storage that overlaps the blob or the model
/// (`CTADEPTH_ERR_OVERLAP`): nothing is written to it. `CTADEPTH_ERR_NO_STREAM_PLAN` for a blob without a stream plan.
///
/// # Safety
/// `model` as for `ctadepth_run`; `stream` writable for a `CtadepthStream` or NULL.
#[no_mangle]
pub unsafe extern "C" fn ctadepth_stream_init(
    model: *const CtadepthModel,
    stream: *mut CtadepthStream,
) -> CtadepthStatus {
    let body = || {
        let stream = storage(stream)?.cast_mut();
        // SAFETY: writable, aligned storage (contract); cleared so that a failed init leaves no
        // stream behind, but only after the storage is known to be disjoint from the blob and the
        // model (a write there would change the blob under the parsed model, or its tag).
        let clear = || unsafe { stream.cast::<u64>().write(0) };
        // SAFETY: the model per the contract.
        let m = match unsafe { model_ref(model) } {
            Ok(m) => m,
            Err(e) => {
                clear();
                return Err(e);
            }
        };
        let mut ranges = Ranges::new();
        let blob = m.view().bytes();
        ranges.push("blob", blob.as_ptr(), blob.len(), false)?;
        ranges.push("model", model.cast::<u8>(), size_of::<CtadepthModel>(), false)?;
        ranges.push("stream", stream.cast::<u8>(), size_of::<CtadepthStream>(), true)?;
        ranges.check()?;
        clear();
        let state = State {
            blob: blob.as_ptr() as usize,
            blob_len: blob.len(),
            arena: 0,
            broken: [NONE; MAX_CACHE_SLOTS],
            stream: Stream::new(m)?,
        };
        // SAFETY: the storage is writable, aligned and holds a `State` at STATE_OFFSET (the
        // compile-time assertions); the old contents are plain data (nothing to drop).
        unsafe {
            stream.cast::<u8>().add(STATE_OFFSET).cast::<State>().write(state);
            stream.cast::<u64>().write(TAG);
        }
        Ok(())
    };
    // SAFETY: no message buffer.
    unsafe { guard(Message::new(core::ptr::null_mut(), 0), body) }
}

/// Writes whether a reference frame is ready (`*ready` 1 or 0) and, if so, the newest one whose
/// frames at every offset have been encoded (the newest frame minus the lag; 0 when not ready):
/// the reference to pass to `ctadepth_stream_run_reference` after each encode.
///
/// With frame offsets `min..=max` (`min <= 0 <= max`) and `n` frames encoded, the newest frame is
/// `n - 1` and the reference `r = n - 1 - max`, ready when `r + min >= 0`, that is from
/// `n = max - min + 1` frames on. The first reference is frame `-min`, ready once frame `max - min`
/// is encoded; after that each encode readies the next reference. Offsets `-3..=0` (the bundled
/// model, lag 0): nothing after frames 0, 1 and 2, reference 3 after frame 3, reference 4 after
/// frame 4, ...; offsets `-2..=1` (lag 1): reference 2 after frame 3, reference 3 after frame 4.
///
/// # Safety
/// `stream` a `CtadepthStream` (initialised, or with any other contents: reported) or NULL;
/// `ready` and `reference` writable or NULL.
#[no_mangle]
pub unsafe extern "C" fn ctadepth_stream_ready_reference(
    stream: *const CtadepthStream,
    ready: *mut u8,
    reference: *mut u64,
) -> CtadepthStatus {
    // SAFETY: the pointers per the contract.
    unsafe {
        stream_query(stream, |s| {
            let r = s.ready_reference();
            put(ready, "ready", u8::from(r.is_some()))?;
            put(reference, "reference", r.unwrap_or(0))
        })
    }
}

/// Writes the frames the reference lags the newest encoded frame (the model's largest positive
/// frame offset): the depth of frame `t - lag` is ready once frame `t` is encoded.
///
/// # Safety
/// As `ctadepth_stream_ready_reference`; `lag` writable or NULL.
#[no_mangle]
pub unsafe extern "C" fn ctadepth_stream_lag(stream: *const CtadepthStream, lag: *mut u64) -> CtadepthStatus {
    // SAFETY: the pointers per the contract.
    unsafe { stream_query(stream, |s| put(lag, "lag", s.lag())) }
}

/// Writes the sequence number the next encoded frame gets (the number of frames encoded so far).
///
/// # Safety
/// As `ctadepth_stream_ready_reference`; `frame` writable or NULL.
#[no_mangle]
pub unsafe extern "C" fn ctadepth_stream_next_frame(stream: *const CtadepthStream, frame: *mut u64) -> CtadepthStatus {
    // SAFETY: the pointers per the contract.
    unsafe { stream_query(stream, |s| put(frame, "frame", s.next_frame())) }
}

/// Runs a stream query without a message buffer.
///
/// # Safety
/// `stream` as for `ctadepth_stream_ready_reference`.
unsafe fn stream_query(
    stream: *const CtadepthStream,
    body: impl FnOnce(&Stream) -> Result<(), Failure>,
) -> CtadepthStatus {
    let run = || {
        // SAFETY: the stream per the contract; only read.
        let state = unsafe { &*state_ptr(stream)? };
        body(&state.stream)
    };
    // SAFETY: no message buffer.
    unsafe { guard(Message::new(core::ptr::null_mut(), 0), run) }
}

/// Runs the per-frame part (the encoder) on the next camera frame, `rgb_len` bytes of u8 RGB
/// `height · width · 3` (HWC) at the network size, and stores it in the arena's cache ring as the
/// stream's next frame; writes its sequence number into `sequence` (may be NULL). Call it for
/// every camera frame, also for those whose reference you skip. The arena is `ctadepth_model_arena`
/// bytes, aligned as it says, and the same on every call of the stream (its first encoded frame
/// fixes it; another is `CTADEPTH_ERR_STREAM_MISMATCH`). `kernels`, `workers` and `message` as for
/// `ctadepth_run`. The encoder copies `rgb` into the arena first: the buffer may be reused (the
/// camera's next frame written into it) once the call returns.
///
/// A frame refused before the encoder runs (sizes, pointers, alignment) is not counted. On
/// `CTADEPTH_ERR_WORKERS` from a `run` that broke the contract the frame is counted (its number is
/// still written) but not cached: references that need it return `CTADEPTH_ERR_NOT_CACHED`.
///
/// # Safety
/// `model` as for `ctadepth_run`; `stream` a `CtadepthStream` readable and writable (initialised,
/// or with any other contents: reported); `arena` writable for `arena_len` bytes; `rgb` readable
/// for `rgb_len` bytes; `workers` as for `ctadepth_run`; `sequence` writable or NULL; `message`
/// writable for `message_len` bytes or NULL. NULL pointers, wrong lengths, misalignment and
/// overlapping buffers are error codes, never undefined behaviour.
#[no_mangle]
#[allow(clippy::too_many_arguments)]
pub unsafe extern "C" fn ctadepth_stream_encode(
    model: *const CtadepthModel,
    stream: *mut CtadepthStream,
    arena: *mut u8,
    arena_len: usize,
    rgb: *const u8,
    rgb_len: usize,
    kernels: CtadepthKernels,
    workers: *const CtadepthWorkers,
    sequence: *mut u64,
    message: *mut c_char,
    message_len: usize,
) -> CtadepthStatus {
    let args = EncodeArgs {
        model,
        stream,
        arena,
        arena_len,
        rgb,
        rgb_len,
        kernels,
        workers,
        sequence,
    };
    // SAFETY: every pointer per the contract of this function.
    unsafe { guard(Message::new(message, message_len), || encode(args)) }
}

/// The arguments of `ctadepth_stream_encode`.
struct EncodeArgs {
    model: *const CtadepthModel,
    stream: *mut CtadepthStream,
    arena: *mut u8,
    arena_len: usize,
    rgb: *const u8,
    rgb_len: usize,
    kernels: CtadepthKernels,
    workers: *const CtadepthWorkers,
    sequence: *mut u64,
}

/// The body of `ctadepth_stream_encode`.
///
/// # Safety
/// The contract of `ctadepth_stream_encode`.
unsafe fn encode(a: EncodeArgs) -> Result<(), Failure> {
    // SAFETY: the model and the stream per the contract.
    let (model, state) = unsafe { (model_ref(a.model)?, state_ptr(a.stream)?) };
    let kernels = select_kernels(a.kernels)?;
    // SAFETY: the descriptor per the contract.
    let caller = unsafe { caller_workers(a.workers, model)? };
    let workers: &dyn Workers = match &caller {
        Some(c) => c,
        None => &SingleCore,
    };
    non_null(a.arena, "arena")?;
    non_null(a.rgb, "rgb")?;
    let mut ranges = Ranges::new();
    let blob = model.view().bytes();
    ranges.push("blob", blob.as_ptr(), blob.len(), false)?;
    ranges.push("model", a.model.cast::<u8>(), size_of::<CtadepthModel>(), false)?;
    ranges.push("stream", a.stream.cast::<u8>(), size_of::<CtadepthStream>(), true)?;
    ranges.push("arena", a.arena, a.arena_len, true)?;
    ranges.push("rgb", a.rgb, a.rgb_len, false)?;
    if !a.sequence.is_null() {
        ranges.push("sequence", a.sequence.cast::<u8>(), size_of::<u64>(), true)?;
    }
    ranges.check()?;
    // SAFETY: an initialised stream (`state_ptr`) in writable storage (contract) that no other
    // buffer of the call overlaps (`ranges`).
    let state = unsafe { &mut *state };
    state.check(model, a.arena)?;
    let plan = model.stream_plan().ok_or(Failure::Model(Error::NoStreamPlan))?;
    // SAFETY (both): readable / writable for their lengths (contract), non-NULL, fitting the
    // address space and disjoint from every other buffer of the call (`ranges`).
    let arena = unsafe { core::slice::from_raw_parts_mut(a.arena, a.arena_len) };
    let rgb = unsafe { core::slice::from_raw_parts(a.rgb, a.rgb_len) };
    let options = RunOptions { kernels, workers };
    let result = state.stream.encode_frame(model, arena, rgb, &options);
    let broken = caller.as_ref().is_some_and(CallerWorkers::broken);
    let seq = match result {
        Ok(seq) => seq,
        Err(_) if broken => return Err(Failure::Workers(WorkersFault::Contract)),
        Err(Error::FrameSize { found, .. }) => {
            let (height, width) = model.input_size();
            return Err(Failure::CameraFrameSize { found, height, width });
        }
        Err(e) => return Err(explain(e, model, a.arena, &[])),
    };
    // The runtime's slot index for `seq` (`Stream` keeps the ring as `seq % slots`).
    state.broken[(seq % u64::from(plan.slots)) as usize] = if broken { seq } else { NONE };
    if state.arena == 0 {
        state.arena = a.arena as usize;
    }
    if !a.sequence.is_null() {
        // SAFETY: writable (contract), disjoint from the buffers of the call (`ranges`).
        unsafe { a.sequence.write_unaligned(seq) };
    }
    if broken {
        return Err(Failure::Workers(WorkersFault::Contract));
    }
    Ok(())
}

/// Runs the per-reference part for camera frame `reference` (a sequence number; usually the one
/// `ctadepth_stream_ready_reference` gives) from the cache: exactly the outputs `ctadepth_run`
/// writes for the camera frames `reference + offset`. `CTADEPTH_ERR_NOT_CACHED` when one of those
/// frames is not cached (not encoded yet, overwritten by a newer frame, or its encode failed):
/// skip the reference. The arena must be the stream's (see `ctadepth_stream_encode`); its cache
/// ring is only read, so a failed run leaves the stream as it was. Intrinsics, outputs, kernels,
/// workers and message as for `ctadepth_run`; on failure the outputs are undefined and
/// `pose_count` is 0.
///
/// # Safety
/// `model` as for `ctadepth_run`; `stream` a readable `CtadepthStream` (initialised, or with any
/// other contents: reported); `arena` writable for `arena_len` bytes; `intrinsics`, `output`,
/// `workers` and `message` as for `ctadepth_run`. NULL pointers, wrong lengths, misalignment and
/// overlapping buffers are error codes, never undefined behaviour.
#[no_mangle]
#[allow(clippy::too_many_arguments)]
pub unsafe extern "C" fn ctadepth_stream_run_reference(
    model: *const CtadepthModel,
    stream: *const CtadepthStream,
    arena: *mut u8,
    arena_len: usize,
    reference: u64,
    intrinsics: *const f32,
    output: *mut CtadepthOutput,
    kernels: CtadepthKernels,
    workers: *const CtadepthWorkers,
    message: *mut c_char,
    message_len: usize,
) -> CtadepthStatus {
    let args = ReferenceArgs {
        model,
        stream,
        arena,
        arena_len,
        reference,
        intrinsics,
        output,
        kernels,
        workers,
    };
    // SAFETY: every pointer per the contract of this function.
    unsafe { guard(Message::new(message, message_len), || run_reference(args)) }
}

/// The arguments of `ctadepth_stream_run_reference`.
struct ReferenceArgs {
    model: *const CtadepthModel,
    stream: *const CtadepthStream,
    arena: *mut u8,
    arena_len: usize,
    reference: u64,
    intrinsics: *const f32,
    output: *mut CtadepthOutput,
    kernels: CtadepthKernels,
    workers: *const CtadepthWorkers,
}

/// The body of `ctadepth_stream_run_reference`.
///
/// # Safety
/// The contract of `ctadepth_stream_run_reference`.
unsafe fn run_reference(a: ReferenceArgs) -> Result<(), Failure> {
    // SAFETY: the output, model and stream per the contract.
    let (output, model, state) = unsafe { (clear_poses(a.output)?, model_ref(a.model)?, state_ptr(a.stream)?) };
    let kernels = select_kernels(a.kernels)?;
    // SAFETY: the descriptor per the contract.
    let caller = unsafe { caller_workers(a.workers, model)? };
    let workers: &dyn Workers = match &caller {
        Some(c) => c,
        None => &SingleCore,
    };
    let intrinsics = non_null(a.intrinsics, "intrinsics")?;
    non_null(a.arena, "arena")?;
    let mut ranges = Ranges::new();
    let blob = model.view().bytes();
    ranges.push("blob", blob.as_ptr(), blob.len(), false)?;
    ranges.push("model", a.model.cast::<u8>(), size_of::<CtadepthModel>(), false)?;
    ranges.push("stream", a.stream.cast::<u8>(), size_of::<CtadepthStream>(), false)?;
    ranges.push("arena", a.arena, a.arena_len, true)?;
    // SAFETY: a readable CtadepthOutput (contract).
    let o = unsafe { output_ranges(output, &mut ranges)? };
    ranges.check()?;
    // SAFETY: an initialised stream (`state_ptr`), only read, that no written buffer overlaps.
    let state = unsafe { &*state };
    state.check(model, a.arena)?;
    let plan = model.stream_plan().ok_or(Failure::Model(Error::NoStreamPlan))?;
    for f in &plan.frames {
        let frame = i128::from(a.reference) + i128::from(f.offset);
        if let Ok(frame) = u64::try_from(frame) {
            if state.broken[(frame % u64::from(plan.slots)) as usize] == frame {
                return Err(Failure::BrokenFrame { frame });
            }
        }
    }
    // SAFETY: readable for 4 floats (contract).
    let k = unsafe { read_intrinsics(intrinsics) };
    // SAFETY (both): writable for their lengths (contract), non-NULL, fitting the address space
    // and disjoint from every other buffer of the call (`ranges`).
    let arena = unsafe { core::slice::from_raw_parts_mut(a.arena, a.arena_len) };
    let (inverse_depth, depth) = unsafe { output_slices(&o) };
    let mut out = Output::new(inverse_depth, depth);
    let options = RunOptions { kernels, workers };
    let result = state
        .stream
        .run_reference(model, arena, a.reference, k, &mut out, &options);
    if caller.as_ref().is_some_and(CallerWorkers::broken) {
        return Err(Failure::Workers(WorkersFault::Contract));
    }
    result.map_err(|e| explain(e, model, a.arena, &[]))?;
    // SAFETY: the contract; the slices of `out` are not used again.
    unsafe { write_poses(output, &out) };
    Ok(())
}
