//! The C API called from Rust (the rlib): exactness with workers written against the C
//! descriptor, the workers contract checks, and the storage rules.

mod support;

use std::ffi::{c_void, CStr};
use std::mem::MaybeUninit;

use ctadepth_capi::*;
use ctadepth_runtime::workers::SingleCore;
use support::Fixture;

/// A parsed model in fresh storage.
fn parse(f: &Fixture) -> Box<CtadepthModel> {
    // SAFETY: CtadepthModel is plain bytes; zero is a valid (unparsed) value.
    let mut m: Box<CtadepthModel> = Box::new(unsafe { MaybeUninit::zeroed().assume_init() });
    let blob = f.blob();
    // SAFETY: the blob outlives the model in every test; no message buffer.
    let s = unsafe { ctadepth_model_parse(blob.as_ptr(), blob.len(), &mut *m, std::ptr::null_mut(), 0) };
    assert_eq!(s, CTADEPTH_OK);
    m
}

/// Buffers of one run and what it wrote.
struct Run {
    arena: Vec<u128>,
    inv: Vec<f32>,
    depth: Vec<f32>,
    out: CtadepthOutput,
    message: [u8; 256],
}

impl Run {
    fn new(m: &CtadepthModel) -> Self {
        let (mut bytes, mut align, mut h, mut w) = (0, 0, 0, 0);
        // SAFETY: a parsed model and writable out-values.
        unsafe {
            assert_eq!(ctadepth_model_arena(m, &mut bytes, &mut align), CTADEPTH_OK);
            assert_eq!(ctadepth_model_input_size(m, &mut h, &mut w), CTADEPTH_OK);
        }
        assert!(align <= 16);
        let mut r = Self {
            arena: vec![0; bytes.div_ceil(16)],
            inv: vec![0.0; h * w],
            depth: vec![0.0; h * w],
            out: CtadepthOutput {
                inverse_depth: std::ptr::null_mut(),
                inverse_depth_len: h * w,
                depth: std::ptr::null_mut(),
                depth_len: h * w,
                poses: [[0.0; 6]; CTADEPTH_MAX_POSES],
                pose_offsets: [0; CTADEPTH_MAX_POSES],
                pose_count: 0,
            },
            message: [0; 256],
        };
        r.out.inverse_depth = r.inv.as_mut_ptr();
        r.out.depth = r.depth.as_mut_ptr();
        r
    }

    /// Runs on the auto path with `workers`.
    fn run(&mut self, m: &CtadepthModel, f: &Fixture, workers: Option<&CtadepthWorkers>) -> CtadepthStatus {
        let frames: Vec<CtadepthFrame> = f
            .frames
            .iter()
            .map(|(o, rgb)| CtadepthFrame {
                offset: *o,
                rgb: rgb.as_ptr(),
                len: rgb.len(),
            })
            .collect();
        // SAFETY: every buffer is live, sized as passed, and disjoint.
        unsafe {
            ctadepth_run(
                m,
                frames.as_ptr(),
                frames.len(),
                f.intrinsics.as_ptr(),
                self.arena.as_mut_ptr().cast(),
                self.arena.len() * 16,
                &mut self.out,
                CTADEPTH_KERNELS_AUTO,
                workers.map_or(std::ptr::null(), |w| w as *const _),
                self.message.as_mut_ptr().cast(),
                self.message.len(),
            )
        }
    }

    fn message(&self) -> &str {
        CStr::from_bytes_until_nul(&self.message).unwrap().to_str().unwrap()
    }

    fn result(&self) -> support::Result {
        let n = self.out.pose_count;
        let poses: Vec<f32> = self.out.poses[..n].iter().flatten().copied().collect();
        support::Result {
            inverse_depth: support::le_f32(&self.inv),
            depth: support::le_f32(&self.depth),
            poses: support::le_f32(&poses),
            pose_offsets: self.out.pose_offsets[..n]
                .iter()
                .flat_map(|o| o.to_le_bytes())
                .collect(),
        }
    }
}

/// `run` of a descriptor whose ctx is a `fn(parts, call)` policy: how to call the task.
type Policy = fn(usize, &(dyn Fn(usize, usize) + Sync));

/// The library's task context, shared with the test's threads.
#[derive(Clone, Copy)]
struct TaskCtx(*mut c_void);

// SAFETY: the library builds its task context to be called from several threads at once.
unsafe impl Sync for TaskCtx {}
// SAFETY: as above.
unsafe impl Send for TaskCtx {}

impl TaskCtx {
    // A method, so that closures capture the whole (Sync) struct, not its raw field.
    fn get(self) -> *mut c_void {
        self.0
    }
}

unsafe extern "C" fn run_policy(ctx: *mut c_void, parts: usize, task: CtadepthTask, task_ctx: *mut c_void) {
    // SAFETY: ctx is the `Policy` the test put there.
    let policy = unsafe { *ctx.cast::<Policy>() };
    let task_ctx = TaskCtx(task_ctx);
    // SAFETY: the task and context the library passed, called during its `run`.
    policy(parts, &move |part, worker| unsafe {
        task(task_ctx.get(), part, worker)
    });
}

fn workers(count: usize, policy: &Policy) -> CtadepthWorkers {
    CtadepthWorkers {
        count,
        ctx: (policy as *const Policy).cast_mut().cast(),
        run: Some(run_policy),
    }
}

/// Worker w runs parts w, w + 2, ... on its own scoped thread (worker 0 on the caller's).
fn two_threads(parts: usize, call: &(dyn Fn(usize, usize) + Sync)) {
    std::thread::scope(|s| {
        s.spawn(|| (1..parts).step_by(2).for_each(|p| call(p, 1)));
        (0..parts).step_by(2).for_each(|p| call(p, 0));
    });
}

#[test]
#[cfg_attr(miri, ignore = "the 8 MB tiny blob: parsing it takes minutes under Miri")]
fn runs_with_caller_threads_equal_the_rust_api() {
    let f = Fixture::load();
    let m = parse(&f);
    let expected = support::rust_run(&f, &SingleCore);
    let mut r = Run::new(&m);
    assert_eq!(r.run(&m, &f, None), CTADEPTH_OK, "{}", r.message());
    assert_eq!(r.message(), "", "a successful run clears the message");
    assert!(r.result() == expected, "single core differs from the Rust API");
    let policy: Policy = two_threads;
    let mut r = Run::new(&m);
    assert_eq!(
        r.run(&m, &f, Some(&workers(2, &policy))),
        CTADEPTH_OK,
        "{}",
        r.message()
    );
    assert!(r.result() == expected, "two caller threads differ from the Rust API");
}

#[test]
#[cfg_attr(miri, ignore = "the 8 MB tiny blob: parsing it takes minutes under Miri")]
fn workers_that_break_the_contract_fail_the_run() {
    let f = Fixture::load();
    let m = parse(&f);
    let cases: [(&str, Policy); 4] = [
        ("skips the last part", |parts, call| {
            (0..parts - 1).for_each(|p| call(p, 0))
        }),
        ("runs part 0 twice", |parts, call| {
            call(0, 0);
            (0..parts).for_each(|p| call(p, 0))
        }),
        ("a part index past parts", |parts, call| {
            (0..=parts).for_each(|p| call(p, 0))
        }),
        ("a worker index past count", |parts, call| {
            (0..parts).for_each(|p| call(p, 2))
        }),
    ];
    for (what, policy) in cases {
        let mut r = Run::new(&m);
        let s = r.run(&m, &f, Some(&workers(2, &policy)));
        assert_eq!(s, CTADEPTH_ERR_WORKERS, "workers that {what}: {}", r.message());
        assert!(r.message().contains("contract"), "{what}: {}", r.message());
        assert_eq!(r.out.pose_count, 0, "{what}: a failed run returns no poses");
    }
}

#[test]
#[cfg_attr(miri, ignore = "the 8 MB tiny blob: parsing it takes minutes under Miri")]
fn a_failed_parse_leaves_no_model_and_misaligned_storage_is_refused() {
    let f = Fixture::load();
    let mut m = parse(&f);
    let blob = f.blob();
    let mut message = [0u8; 128];
    // SAFETY: live buffers; the truncated length is inside the blob.
    let s = unsafe {
        ctadepth_model_parse(
            blob.as_ptr(),
            blob.len() - 64,
            &mut *m,
            message.as_mut_ptr().cast(),
            message.len(),
        )
    };
    assert_eq!(s, CTADEPTH_ERR_BAD_BLOB);
    let (mut bytes, mut align) = (0, 0);
    // SAFETY: storage that held a model; writable out-values.
    assert_eq!(
        unsafe { ctadepth_model_arena(&*m, &mut bytes, &mut align) },
        CTADEPTH_ERR_NOT_PARSED
    );

    // Storage one byte off its alignment (inside a larger, aligned allocation).
    let mut raw = vec![0u128; std::mem::size_of::<CtadepthModel>() / 16 + 1];
    let off = raw.as_mut_ptr().cast::<u8>().wrapping_add(1).cast::<CtadepthModel>();
    // SAFETY: `off` points into `raw` with a CtadepthModel's bytes after it.
    let s = unsafe { ctadepth_model_parse(blob.as_ptr(), blob.len(), off, std::ptr::null_mut(), 0) };
    assert_eq!(s, CTADEPTH_ERR_STORAGE_MISALIGNED);
}

#[test]
#[cfg_attr(miri, ignore = "the 8 MB tiny blob: parsing it takes minutes under Miri")]
fn an_arena_over_the_blob_or_the_model_is_refused() {
    let f = Fixture::load();
    let m = parse(&f);
    let mut r = Run::new(&m);
    let frames: Vec<CtadepthFrame> = f
        .frames
        .iter()
        .map(|(o, rgb)| CtadepthFrame {
            offset: *o,
            rgb: rgb.as_ptr(),
            len: rgb.len(),
        })
        .collect();
    let blob = f.blob();
    let model_bytes = (&*m as *const CtadepthModel).cast::<u8>();
    for (what, arena, len) in [
        ("blob", blob.as_ptr().cast_mut(), blob.len()),
        ("model", model_bytes.cast_mut(), std::mem::size_of::<CtadepthModel>()),
    ] {
        // SAFETY: the library refuses the overlap before writing anything to the arena.
        let s = unsafe {
            ctadepth_run(
                &*m,
                frames.as_ptr(),
                frames.len(),
                f.intrinsics.as_ptr(),
                arena,
                len,
                &mut r.out,
                CTADEPTH_KERNELS_REFERENCE,
                std::ptr::null(),
                r.message.as_mut_ptr().cast(),
                r.message.len(),
            )
        };
        assert_eq!(s, CTADEPTH_ERR_OVERLAP, "arena over the {what}: {}", r.message());
        assert!(r.message().contains(what), "{}", r.message());
    }
}

#[test]
#[cfg_attr(miri, ignore = "the 8 MB tiny blob: parsing it takes minutes under Miri")]
fn an_arena_larger_than_needed_runs_the_same_bytes_and_its_tail_is_untouched() {
    let f = Fixture::load();
    let m = parse(&f);
    let mut r = Run::new(&m);
    let (mut bytes, mut align) = (0, 0);
    // SAFETY: a parsed model and writable out-values.
    assert_eq!(
        unsafe { ctadepth_model_arena(&*m, &mut bytes, &mut align) },
        CTADEPTH_OK
    );
    // At least `bytes`: 4 KiB more than it says, the extra bytes a pattern.
    let used = bytes.div_ceil(16);
    let pattern = u128::from_le_bytes([0xa5; 16]);
    r.arena.truncate(used);
    r.arena.resize(used + 256, pattern);
    assert!(r.arena.len() * 16 >= bytes + 4096);
    assert_eq!(r.run(&m, &f, None), CTADEPTH_OK, "{}", r.message());
    assert!(
        r.result() == support::rust_run(&f, &SingleCore),
        "a larger arena changed the bytes"
    );
    assert!(
        r.arena[used..].iter().all(|&v| v == pattern),
        "the run wrote past ctadepth_model_arena's bytes"
    );
}

/// The scrubber from C: a full scrub of the fixture blob passes slice by slice, round robin, with
/// the sizes `ctadepth_scrub_size` gives; slice counts outside 1..=256, an uninitialised scrubber
/// and another blob's model are refused with their codes and words. (A changed slice is found by
/// the runtime's `Scrubber`, `runtime/tests/scrub.rs`, on which these calls sit.)
#[test]
#[cfg_attr(miri, ignore = "the 8 MB tiny blob: parsing it takes minutes under Miri")]
fn the_scrubber_checks_the_blob_slice_by_slice() {
    let f = Fixture::load();
    let m = parse(&f);
    // SAFETY: CtadepthScrubber is plain bytes; zero is a valid (uninitialised) value.
    let mut s: Box<CtadepthScrubber> = Box::new(unsafe { MaybeUninit::zeroed().assume_init() });
    let mut msg = [0u8; 256];
    let text = |m: &[u8]| CStr::from_bytes_until_nul(m).unwrap().to_str().unwrap().to_owned();
    let (mut slices, mut bytes, mut slice) = (0usize, 0usize, usize::MAX);
    // SAFETY (every call below): live storage, a parsed model, writable out-values and buffer.
    unsafe {
        assert_eq!(
            ctadepth_scrub_step(&*m, &mut *s, &mut slice, msg.as_mut_ptr().cast(), msg.len()),
            CTADEPTH_ERR_NOT_PARSED
        );
        assert!(text(&msg).contains("ctadepth_scrub_init"));
        for bad in [0, 257] {
            assert_eq!(
                ctadepth_scrub_init(&*m, bad, &mut *s, msg.as_mut_ptr().cast(), msg.len()),
                CTADEPTH_ERR_SCRUB_SLICES
            );
            assert!(text(&msg).contains("1 to 256"), "{}", text(&msg));
        }
        assert_eq!(
            ctadepth_scrub_init(&*m, 64, &mut *s, msg.as_mut_ptr().cast(), msg.len()),
            CTADEPTH_OK
        );
        assert_eq!(ctadepth_scrub_size(&*s, &mut slices, &mut bytes), CTADEPTH_OK);
        assert_eq!(slices, 64);
        assert!(slices * bytes >= f.blob().len());
        for i in 0..2 * slices {
            assert_eq!(
                ctadepth_scrub_step(&*m, &mut *s, &mut slice, msg.as_mut_ptr().cast(), msg.len()),
                CTADEPTH_OK
            );
            assert_eq!(slice, i % slices);
        }
        // Another copy of the blob is another model: refused.
        let g = Fixture::load();
        let other = parse(&g);
        assert_eq!(
            ctadepth_scrub_step(&*other, &mut *s, &mut slice, msg.as_mut_ptr().cast(), msg.len()),
            CTADEPTH_ERR_CORRUPTED
        );
        assert!(text(&msg).contains("another blob"));
    }
}

/// The fuzz seed blob (`fuzz/corpus/run/micro.ctd`: 163 KB, 32×32 input, format 2) at a
/// 64-aligned address: small enough for the argument checks below to run under Miri
/// (`scripts/miri.sh`), where the tiny fixture's 8 MB blob cannot.
struct Micro {
    storage: Vec<u128>,
    /// The storage's first byte: the blob is viewed, and storage inside it is made, from this
    /// one pointer (writable provenance, as a C caller's buffer has).
    base: *mut u8,
    start: usize,
    len: usize,
}

impl Micro {
    fn load() -> Self {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../fuzz/corpus/run/micro.ctd");
        let raw = std::fs::read(path).unwrap();
        let mut storage = vec![0u128; raw.len().div_ceil(16) + 4];
        let start = (64 - (storage.as_ptr() as usize % 64)) % 64;
        // SAFETY: u128 storage viewed as bytes: initialised, exclusively borrowed, same length.
        let bytes = unsafe { std::slice::from_raw_parts_mut(storage.as_mut_ptr().cast::<u8>(), storage.len() * 16) };
        bytes[start..start + raw.len()].copy_from_slice(&raw);
        let base = storage.as_mut_ptr().cast::<u8>();
        Self {
            storage,
            base,
            start,
            len: raw.len(),
        }
    }

    fn blob(&self) -> &[u8] {
        // SAFETY: the storage holds `len` initialised bytes from byte `start` on.
        unsafe { std::slice::from_raw_parts(self.base.add(self.start), self.len) }
    }

    /// A writable pointer to blob byte `at` (for storage that overlaps the blob).
    fn blob_mut_ptr(&self, at: usize) -> *mut u8 {
        assert!(at < self.len && self.storage.len() * 16 >= self.start + self.len);
        // SAFETY: inside the storage (asserted).
        unsafe { self.base.add(self.start + at) }
    }
}

/// Storage for a model, scrubber or stream that overlaps the blob or the model is refused with
/// `CTADEPTH_ERR_OVERLAP` before anything is written: the blob keeps every byte (a refused call
/// that cleared its storage first would zero blob bytes under the parsed model, undefined
/// behaviour for the Rust side's view of the blob and a CRC failure on the next scrub) and the
/// model stays parsed.
#[test]
fn storage_over_the_blob_or_the_model_is_refused_without_writing_to_it() {
    let micro = Micro::load();
    let blob = micro.blob();
    let before = blob.to_vec();
    let null = std::ptr::null_mut();
    // SAFETY: CtadepthModel is plain bytes; zero is a valid (unparsed) value.
    let mut m: Box<CtadepthModel> = Box::new(unsafe { MaybeUninit::zeroed().assume_init() });
    // Blob offset 128: 64-aligned, so aligned for every storage type (16).
    let inside = micro.blob_mut_ptr(128);
    let model_ptr: *mut CtadepthModel = &mut *m;
    // SAFETY (every call): live buffers of the sizes passed; the storage that overlaps is
    // writable memory, which the library must refuse before writing.
    unsafe {
        assert_eq!(
            ctadepth_model_parse(blob.as_ptr(), blob.len(), model_ptr, null, 0),
            CTADEPTH_OK
        );
        assert_eq!(
            ctadepth_model_parse(blob.as_ptr(), blob.len(), inside.cast(), null, 0),
            CTADEPTH_ERR_OVERLAP,
            "model storage inside the blob"
        );
        assert_eq!(
            ctadepth_scrub_init(model_ptr, 4, inside.cast(), null, 0),
            CTADEPTH_ERR_OVERLAP,
            "scrubber storage inside the blob"
        );
        assert_eq!(
            ctadepth_stream_init(model_ptr, inside.cast()),
            CTADEPTH_ERR_OVERLAP,
            "stream storage inside the blob"
        );
        assert_eq!(
            ctadepth_scrub_init(model_ptr, 4, model_ptr.cast(), null, 0),
            CTADEPTH_ERR_OVERLAP,
            "scrubber storage over the model"
        );
        assert_eq!(
            ctadepth_stream_init(model_ptr, model_ptr.cast()),
            CTADEPTH_ERR_OVERLAP,
            "stream storage over the model"
        );
    }
    assert!(micro.blob() == &before[..], "a refused call wrote into the blob");
    let (mut bytes, mut align) = (0, 0);
    // SAFETY: the model storage; writable out-values.
    assert_eq!(
        unsafe { ctadepth_model_arena(model_ptr, &mut bytes, &mut align) },
        CTADEPTH_OK,
        "the model is still parsed"
    );
    // And a scrubber of its own still finds the blob intact.
    // SAFETY: CtadepthScrubber is plain bytes; zero is a valid (uninitialised) value.
    let mut s: Box<CtadepthScrubber> = Box::new(unsafe { MaybeUninit::zeroed().assume_init() });
    let mut slice = 0;
    // SAFETY: live storage, the parsed model, a writable out-value.
    unsafe {
        assert_eq!(ctadepth_scrub_init(model_ptr, 4, &mut *s, null, 0), CTADEPTH_OK);
        for _ in 0..4 {
            assert_eq!(
                ctadepth_scrub_step(model_ptr, &mut *s, &mut slice, null, 0),
                CTADEPTH_OK
            );
        }
    }
}

/// Every argument `ctadepth_run` checks, each broken alone on an otherwise valid call: the call
/// returns that argument's code, leaves `pose_count` at 0 and writes nothing to the arena (a
/// pattern survives) or to the outputs. NULL and misaligned pointers at parse and at the model
/// queries are refused as well. Nothing here runs the network, so it runs under Miri.
#[test]
fn each_bad_argument_is_refused_with_its_code_before_anything_is_written() {
    let micro = Micro::load();
    let blob = micro.blob();
    let null = std::ptr::null_mut();
    // SAFETY: CtadepthModel is plain bytes; zero is a valid (unparsed) value.
    let mut m: Box<CtadepthModel> = Box::new(unsafe { MaybeUninit::zeroed().assume_init() });
    // SAFETY (every call below): live buffers of the lengths passed, or NULL.
    unsafe {
        assert_eq!(
            ctadepth_model_parse(std::ptr::null(), blob.len(), &mut *m, null, 0),
            CTADEPTH_ERR_NULL_POINTER
        );
        assert_eq!(
            ctadepth_model_parse(blob.as_ptr(), blob.len(), null.cast(), null, 0),
            CTADEPTH_ERR_NULL_POINTER
        );
        assert_eq!(
            ctadepth_model_parse(blob.as_ptr().add(1), blob.len() - 1, &mut *m, null, 0),
            CTADEPTH_ERR_BLOB_MISALIGNED
        );
        assert_eq!(
            ctadepth_model_parse(blob.as_ptr(), blob.len(), &mut *m, null, 0),
            CTADEPTH_OK
        );
    }
    let (mut bytes, mut align, mut h, mut w, mut count) = (0usize, 0usize, 0usize, 0usize, 0usize);
    let mut offsets = [0i32; CTADEPTH_MAX_FRAMES];
    // SAFETY: a parsed model; writable out-values or NULL.
    unsafe {
        assert_eq!(
            ctadepth_model_arena(&*m, null.cast(), &mut align),
            CTADEPTH_ERR_NULL_POINTER
        );
        assert_eq!(
            ctadepth_model_arena(std::ptr::null(), &mut bytes, &mut align),
            CTADEPTH_ERR_NULL_POINTER
        );
        assert_eq!(ctadepth_model_arena(&*m, &mut bytes, &mut align), CTADEPTH_OK);
        assert_eq!(ctadepth_model_input_size(&*m, &mut h, &mut w), CTADEPTH_OK);
        assert_eq!(
            ctadepth_model_frame_offsets(&*m, offsets.as_mut_ptr(), 1, &mut count),
            CTADEPTH_ERR_BUFFER_TOO_SMALL
        );
        assert_eq!(
            ctadepth_model_frame_offsets(&*m, offsets.as_mut_ptr(), offsets.len(), &mut count),
            CTADEPTH_OK
        );
    }
    assert_eq!((h, w), (32, 32));
    assert!(align <= 16 && count >= 2);
    let rgb: Vec<Vec<u8>> = (0..count).map(|i| vec![(40 * i) as u8; h * w * 3]).collect();
    let good_frames: Vec<CtadepthFrame> = (0..count)
        .map(|i| CtadepthFrame {
            offset: offsets[i],
            rgb: rgb[i].as_ptr(),
            len: rgb[i].len(),
        })
        .collect();
    let good_k = [0.58 * w as f32, 1.92 * h as f32, 0.5 * w as f32, 0.5 * h as f32];
    let pattern = u128::from_le_bytes([0xa5; 16]);
    // Two spare u128s, so that the arena at byte 16 and the misaligned one at byte 17 both have
    // `bytes` bytes inside the allocation (the C contract: writable for `arena_len` bytes).
    let mut arena = vec![pattern; bytes.div_ceil(16) + 2];
    let mut inv = vec![-3.0f32; h * w + 1];
    let mut depth = vec![-3.0f32; h * w];

    #[derive(Clone, Copy)]
    enum Bad {
        Output,
        Model,
        Kernels,
        WorkerCount,
        Frames,
        FrameCount,
        FrameRgb,
        FrameSize,
        FrameOffset,
        Intrinsics,
        IntrinsicsValue,
        Arena,
        ArenaShort,
        ArenaMisaligned,
        ArenaOverBlob,
        OutputMisaligned,
        OutputSize,
        OutputOverArena,
    }
    let cases = [
        (Bad::Output, CTADEPTH_ERR_NULL_POINTER),
        (Bad::Model, CTADEPTH_ERR_NULL_POINTER),
        (Bad::Kernels, CTADEPTH_ERR_KERNEL_CHOICE),
        (Bad::WorkerCount, CTADEPTH_ERR_WORKERS),
        (Bad::Frames, CTADEPTH_ERR_NULL_POINTER),
        (Bad::FrameCount, CTADEPTH_ERR_FRAMES),
        (Bad::FrameRgb, CTADEPTH_ERR_NULL_POINTER),
        (Bad::FrameSize, CTADEPTH_ERR_FRAME_SIZE),
        (Bad::FrameOffset, CTADEPTH_ERR_FRAMES),
        (Bad::Intrinsics, CTADEPTH_ERR_NULL_POINTER),
        (Bad::IntrinsicsValue, CTADEPTH_ERR_BAD_INTRINSICS),
        (Bad::Arena, CTADEPTH_ERR_NULL_POINTER),
        (Bad::ArenaShort, CTADEPTH_ERR_ARENA_TOO_SMALL),
        (Bad::ArenaMisaligned, CTADEPTH_ERR_ARENA_MISALIGNED),
        (Bad::ArenaOverBlob, CTADEPTH_ERR_OVERLAP),
        (Bad::OutputMisaligned, CTADEPTH_ERR_OUTPUT_MISALIGNED),
        (Bad::OutputSize, CTADEPTH_ERR_OUTPUT_SIZE),
        (Bad::OutputOverArena, CTADEPTH_ERR_OVERLAP),
    ];
    let no_policy: Policy = |_, _| {};
    for (i, (bad, want)) in cases.into_iter().enumerate() {
        let mut frames = good_frames.clone();
        let mut frame_count = frames.len();
        let mut k = good_k;
        let mut model: *const CtadepthModel = &*m;
        let mut kernels = CTADEPTH_KERNELS_REFERENCE;
        let mut descriptor = None;
        let arena_base = arena.as_mut_ptr().cast::<u8>();
        // SAFETY: the two spare u128s keep `bytes` bytes after the +16 and +17 bases.
        let (mut arena_ptr, mut arena_len) = (unsafe { arena_base.add(16) }, bytes);
        let mut out = CtadepthOutput {
            inverse_depth: inv.as_mut_ptr(),
            inverse_depth_len: h * w,
            depth: depth.as_mut_ptr(),
            depth_len: h * w,
            poses: [[0.0; 6]; CTADEPTH_MAX_POSES],
            pose_offsets: [0; CTADEPTH_MAX_POSES],
            pose_count: 7,
        };
        let mut frames_ptr = frames.as_ptr();
        let mut k_ptr = k.as_ptr();
        match bad {
            Bad::Output => {}
            Bad::Model => model = std::ptr::null(),
            Bad::Kernels => kernels = 99,
            Bad::WorkerCount => descriptor = Some(workers(0, &no_policy)),
            Bad::Frames => frames_ptr = std::ptr::null(),
            Bad::FrameCount => frame_count -= 1,
            Bad::FrameRgb => frames[0].rgb = std::ptr::null(),
            Bad::FrameSize => frames[0].len -= 3,
            Bad::FrameOffset => frames[0].offset = 1000,
            Bad::Intrinsics => k_ptr = std::ptr::null(),
            Bad::IntrinsicsValue => k[0] = f32::NAN,
            Bad::Arena => arena_ptr = null.cast(),
            Bad::ArenaShort => arena_len -= 1,
            // SAFETY: as above.
            Bad::ArenaMisaligned => arena_ptr = unsafe { arena_base.add(17) },
            Bad::ArenaOverBlob => (arena_ptr, arena_len) = (blob.as_ptr().cast_mut(), blob.len()),
            // SAFETY: `inv` has one float more than the output takes.
            Bad::OutputMisaligned => out.inverse_depth = unsafe { inv.as_mut_ptr().cast::<u8>().add(2).cast() },
            Bad::OutputSize => out.depth_len -= 1,
            Bad::OutputOverArena => out.depth = arena_ptr.cast(),
        }
        // Taken after every change to `out`, so that no direct write to it invalidates this pointer.
        let out_ptr: *mut CtadepthOutput = if matches!(bad, Bad::Output) {
            null.cast()
        } else {
            &mut out
        };
        if matches!(bad, Bad::FrameRgb | Bad::FrameSize | Bad::FrameOffset) {
            frames_ptr = frames.as_ptr();
        }
        if matches!(bad, Bad::IntrinsicsValue) {
            k_ptr = k.as_ptr();
        }
        let mut message = [0u8; 256];
        // SAFETY: every pointer is live for the length passed, or NULL, or the bad one under
        // test, which the library refuses before reading or writing through it.
        let s = unsafe {
            ctadepth_run(
                model,
                frames_ptr,
                frame_count,
                k_ptr,
                arena_ptr,
                arena_len,
                out_ptr,
                kernels,
                descriptor.as_ref().map_or(std::ptr::null(), |d| d as *const _),
                message.as_mut_ptr().cast(),
                message.len(),
            )
        };
        let text = CStr::from_bytes_until_nul(&message)
            .unwrap()
            .to_str()
            .unwrap()
            .to_owned();
        assert_eq!(s, want, "case {i}: {text}");
        assert!(!text.is_empty(), "case {i}: a refused run says why");
        if !matches!(bad, Bad::Output) {
            assert_eq!(out.pose_count, 0, "case {i}: a failed run returns no poses");
        }
        assert!(arena.iter().all(|&v| v == pattern), "case {i}: the arena was written");
        assert!(
            inv.iter().chain(&depth).all(|&v| v == -3.0),
            "case {i}: the outputs were written"
        );
    }
}
