//! Weight scrubbing from C: the runtime's `Scrubber` (the blob's CRC re-checked in bounded slices,
//! one per call, round robin) in caller storage. Call `ctadepth_scrub_step` once per frame: a bit
//! flip anywhere in the blob after boot is found within `slices` frames, at a cost of one CRC-32
//! of `slice_bytes` bytes per frame.

use core::ffi::c_char;
use core::mem::{align_of, size_of};

use ctadepth_runtime::scrub::Scrubber;

use crate::status::{Failure, Message};
use crate::{guard, model_ref, non_null, put, CtadepthModel, CtadepthStatus, Ranges};

/// Bytes of a `CtadepthScrubber`.
pub const CTADEPTH_SCRUB_STORAGE_BYTES: usize = 1152;

/// Caller storage for the scrubber of one model's blob. Declare one (static, stack or inside a
/// struct: it is 16-aligned by its type) and fill it with `ctadepth_scrub_init`. It holds no
/// resources and needs no release.
#[repr(C, align(16))]
pub struct CtadepthScrubber {
    _storage: [u8; CTADEPTH_SCRUB_STORAGE_BYTES],
}

/// The storage tag of an initialised scrubber ("CTADSCRB").
const TAG: u64 = u64::from_le_bytes(*b"CTADSCRB");

/// Where the `State` starts in the storage (after the tag, at its alignment).
const STATE_OFFSET: usize = 16;

/// What a `CtadepthScrubber` holds after the tag: the blob it scrubs (address and length, only
/// compared) and the runtime's scrubber (plain integers).
struct State {
    blob: usize,
    blob_len: usize,
    scrubber: Scrubber,
}

const _: () = {
    assert!(STATE_OFFSET + size_of::<State>() <= CTADEPTH_SCRUB_STORAGE_BYTES);
    assert!(align_of::<State>() <= align_of::<CtadepthScrubber>());
    assert!(STATE_OFFSET.is_multiple_of(align_of::<State>()));
};

/// `scrubber`, checked for NULL and alignment.
fn storage(scrubber: *const CtadepthScrubber) -> Result<*const CtadepthScrubber, Failure> {
    non_null(scrubber, "scrubber")?;
    if !(scrubber as usize).is_multiple_of(align_of::<CtadepthScrubber>()) {
        return Err(Failure::StorageMisaligned("CtadepthScrubber"));
    }
    Ok(scrubber)
}

/// Makes the scrubber of `model`'s blob in `scrubber`: `slices` slices (1 to 256), the CRC of each
/// taken now, in the pass that re-checks the whole blob against its header's CRC. On failure
/// `scrubber` holds no scrubber, except for storage that overlaps the blob or the model
/// (`CTADEPTH_ERR_OVERLAP`): nothing is written to it. `CTADEPTH_ERR_SCRUB_SLICES` for a slice count outside 1..=256,
/// `CTADEPTH_ERR_CORRUPTED` if the blob no longer has its CRC.
///
/// # Safety
/// `model` as for `ctadepth_run`; `scrubber` writable for a `CtadepthScrubber` or NULL;
/// `message` writable for `message_len` bytes or NULL.
#[no_mangle]
pub unsafe extern "C" fn ctadepth_scrub_init(
    model: *const CtadepthModel,
    slices: usize,
    scrubber: *mut CtadepthScrubber,
    message: *mut c_char,
    message_len: usize,
) -> CtadepthStatus {
    let body = || {
        let scrubber = storage(scrubber)?.cast_mut();
        // SAFETY: writable, aligned storage (contract); cleared so that a failed init leaves no
        // scrubber behind, but only after the storage is known to be disjoint from the blob and
        // the model (a write there would change the blob under the parsed model, or its tag).
        let clear = || unsafe { scrubber.cast::<u64>().write(0) };
        // SAFETY: the model per the contract.
        let m = match unsafe { model_ref(model) } {
            Ok(m) => m,
            Err(e) => {
                clear();
                return Err(e);
            }
        };
        let blob = m.view().bytes();
        let mut ranges = Ranges::new();
        ranges.push("blob", blob.as_ptr(), blob.len(), false)?;
        ranges.push("model", model.cast::<u8>(), size_of::<CtadepthModel>(), false)?;
        ranges.push("scrubber", scrubber.cast::<u8>(), size_of::<CtadepthScrubber>(), true)?;
        ranges.check()?;
        clear();
        let state = State {
            blob: blob.as_ptr() as usize,
            blob_len: blob.len(),
            scrubber: Scrubber::new(m, slices).map_err(Failure::Scrub)?,
        };
        // SAFETY: the storage is writable, aligned and holds a `State` at STATE_OFFSET (the
        // compile-time assertions); the old contents are plain data.
        unsafe {
            scrubber.cast::<u8>().add(STATE_OFFSET).cast::<State>().write(state);
            scrubber.cast::<u64>().write(TAG);
        }
        Ok(())
    };
    // SAFETY: the message buffer per the contract.
    unsafe { guard(Message::new(message, message_len), body) }
}

/// Checks the next slice of the blob against its CRC and writes its index to `*slice`; the next
/// call checks the one after (round robin). `CTADEPTH_ERR_CORRUPTED` when the slice changed since
/// `ctadepth_scrub_init` (the message names its bytes; the scrubber stays on it), or when `model`
/// is not the one the scrubber was made from.
///
/// # Safety
/// `model` as for `ctadepth_run`; `scrubber` an initialised `CtadepthScrubber` (any other
/// contents: reported) or NULL; `slice` writable or NULL; `message` writable for `message_len`
/// bytes or NULL.
#[no_mangle]
pub unsafe extern "C" fn ctadepth_scrub_step(
    model: *const CtadepthModel,
    scrubber: *mut CtadepthScrubber,
    slice: *mut usize,
    message: *mut c_char,
    message_len: usize,
) -> CtadepthStatus {
    let body = || {
        let scrubber = storage(scrubber)?.cast_mut();
        // SAFETY: readable, aligned storage (contract).
        if unsafe { scrubber.cast::<u64>().read() } != TAG {
            return Err(Failure::NoScrubber);
        }
        // SAFETY: a tagged storage holds the `State` init wrote.
        let state = unsafe { &mut *scrubber.cast::<u8>().add(STATE_OFFSET).cast::<State>() };
        // SAFETY: the model per the contract.
        let m = unsafe { model_ref(model)? };
        let blob = m.view().bytes();
        if (blob.as_ptr() as usize, blob.len()) != (state.blob, state.blob_len) {
            return Err(Failure::ScrubMismatch);
        }
        // SAFETY: `slice` per the contract.
        unsafe { put(slice, "slice", state.scrubber.next_slice())? };
        state.scrubber.step(blob).map_err(Failure::Scrub)?;
        Ok(())
    };
    // SAFETY: the message buffer per the contract.
    unsafe { guard(Message::new(message, message_len), body) }
}

/// Writes the scrubber's slice count (the frames of a full scrub at one step per frame) and the
/// bytes of one slice (the work of a step).
///
/// # Safety
/// `scrubber` as for `ctadepth_scrub_step`; `slices` and `slice_bytes` writable or NULL.
#[no_mangle]
pub unsafe extern "C" fn ctadepth_scrub_size(
    scrubber: *const CtadepthScrubber,
    slices: *mut usize,
    slice_bytes: *mut usize,
) -> CtadepthStatus {
    let body = || {
        let scrubber = storage(scrubber)?;
        // SAFETY: readable, aligned storage (contract).
        if unsafe { scrubber.cast::<u64>().read() } != TAG {
            return Err(Failure::NoScrubber);
        }
        // SAFETY: a tagged storage holds the `State` init wrote.
        let state = unsafe { &*scrubber.cast::<u8>().add(STATE_OFFSET).cast::<State>() };
        // SAFETY: the out pointers per the contract.
        unsafe {
            put(slices, "slices", state.scrubber.slices())?;
            put(slice_bytes, "slice_bytes", state.scrubber.slice_bytes())
        }
    };
    // SAFETY: no message buffer.
    unsafe { guard(Message::new(core::ptr::null_mut(), 0), body) }
}
