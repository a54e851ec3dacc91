//! The streaming calls of the C API from Rust (the rlib), on the camera-stream fixture: a stream
//! equals the Rust `Stream` byte for byte (through a copied `CtadepthModel` and on two caller
//! threads), an encode whose workers break the contract is refused as not cached while later
//! references still equal the Rust stream, and a stream is tied to its blob and starts over on
//! a second init.

mod support;

use std::ffi::{c_void, CStr};
use std::mem::MaybeUninit;

use ctadepth_capi::*;
use ctadepth_runtime::workers::SingleCore;
use support::{Camera, Fixture};

/// Zeroed (never parsed / initialised) storage of a plain-bytes C type.
fn zeroed<T>() -> Box<T> {
    // SAFETY: only used for CtadepthModel and CtadepthStream, byte arrays for which zero is valid.
    Box::new(unsafe { MaybeUninit::zeroed().assume_init() })
}

fn parse(blob: &[u8]) -> Box<CtadepthModel> {
    let mut m: Box<CtadepthModel> = zeroed();
    // SAFETY: the blob outlives the model in every test; no message buffer.
    let s = unsafe { ctadepth_model_parse(blob.as_ptr(), blob.len(), &mut *m, std::ptr::null_mut(), 0) };
    assert_eq!(s, CTADEPTH_OK);
    m
}

/// A stream of `model` with its arena, output buffers and message buffer.
struct Cam {
    stream: Box<CtadepthStream>,
    arena: Vec<u128>,
    inv: Vec<f32>,
    depth: Vec<f32>,
    message: [u8; 256],
}

impl Cam {
    fn new(model: &CtadepthModel) -> Self {
        let mut stream: Box<CtadepthStream> = zeroed();
        let (mut bytes, mut align, mut h, mut w) = (0, 0, 0, 0);
        // SAFETY: a parsed model, live storage and out-values.
        unsafe {
            assert_eq!(ctadepth_stream_init(model, &mut *stream), CTADEPTH_OK);
            assert_eq!(ctadepth_model_arena(model, &mut bytes, &mut align), CTADEPTH_OK);
            assert_eq!(ctadepth_model_input_size(model, &mut h, &mut w), CTADEPTH_OK);
        }
        assert!(align <= 16);
        Self {
            stream,
            arena: vec![0; bytes.div_ceil(16)],
            inv: vec![0.0; h * w],
            depth: vec![0.0; h * w],
            message: [0; 256],
        }
    }

    fn message(&self) -> &str {
        CStr::from_bytes_until_nul(&self.message).unwrap().to_str().unwrap()
    }

    /// Encodes `rgb`; the status and the sequence number written (u64::MAX if none).
    fn encode(&mut self, m: &CtadepthModel, rgb: &[u8], workers: Option<&CtadepthWorkers>) -> (CtadepthStatus, u64) {
        let mut seq = u64::MAX;
        // SAFETY: every buffer is live, sized as passed, and disjoint.
        let s = unsafe {
            ctadepth_stream_encode(
                m,
                &mut *self.stream,
                self.arena.as_mut_ptr().cast(),
                self.arena.len() * 16,
                rgb.as_ptr(),
                rgb.len(),
                CTADEPTH_KERNELS_AUTO,
                workers.map_or(std::ptr::null(), |w| w as *const _),
                &mut seq,
                self.message.as_mut_ptr().cast(),
                self.message.len(),
            )
        };
        (s, seq)
    }

    fn ready(&self) -> Option<u64> {
        let (mut ready, mut reference) = (9u8, 9u64);
        // SAFETY: an initialised stream and live out-values.
        let s = unsafe { ctadepth_stream_ready_reference(&*self.stream, &mut ready, &mut reference) };
        assert_eq!(s, CTADEPTH_OK);
        (ready == 1).then_some(reference)
    }

    fn next_frame(&self) -> u64 {
        let mut next = u64::MAX;
        // SAFETY: an initialised stream and a live out-value.
        assert_eq!(
            unsafe { ctadepth_stream_next_frame(&*self.stream, &mut next) },
            CTADEPTH_OK
        );
        next
    }

    /// Runs `reference`; the status and, on success, what it wrote.
    fn run(
        &mut self,
        m: &CtadepthModel,
        reference: u64,
        k: [f32; 4],
        workers: Option<&CtadepthWorkers>,
    ) -> (CtadepthStatus, Option<support::Result>) {
        let mut out = CtadepthOutput {
            inverse_depth: self.inv.as_mut_ptr(),
            inverse_depth_len: self.inv.len(),
            depth: self.depth.as_mut_ptr(),
            depth_len: self.depth.len(),
            poses: [[0.0; 6]; CTADEPTH_MAX_POSES],
            pose_offsets: [0; CTADEPTH_MAX_POSES],
            pose_count: 0,
        };
        // SAFETY: every buffer is live, sized as passed, and disjoint.
        let s = unsafe {
            ctadepth_stream_run_reference(
                m,
                &*self.stream,
                self.arena.as_mut_ptr().cast(),
                self.arena.len() * 16,
                reference,
                k.as_ptr(),
                &mut out,
                CTADEPTH_KERNELS_AUTO,
                workers.map_or(std::ptr::null(), |w| w as *const _),
                self.message.as_mut_ptr().cast(),
                self.message.len(),
            )
        };
        if s != CTADEPTH_OK {
            assert_eq!(out.pose_count, 0, "a failed run returns no poses");
            return (s, None);
        }
        let n = out.pose_count;
        let poses: Vec<f32> = out.poses[..n].iter().flatten().copied().collect();
        let result = support::Result {
            inverse_depth: support::le_f32(&self.inv),
            depth: support::le_f32(&self.depth),
            poses: support::le_f32(&poses),
            pose_offsets: out.pose_offsets[..n].iter().flat_map(|o| o.to_le_bytes()).collect(),
        };
        (s, Some(result))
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

fn workers(policy: &Policy) -> CtadepthWorkers {
    CtadepthWorkers {
        count: 2,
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

/// Skips the last part of every op.
fn skip_last(parts: usize, call: &(dyn Fn(usize, usize) + Sync)) {
    (0..parts - 1).for_each(|p| call(p, 0));
}

#[test]
fn a_stream_through_a_copied_model_on_two_caller_threads_equals_the_rust_stream() {
    let f = Fixture::load();
    let cam = Camera::load(f.size);
    let expected = support::rust_stream(&f, &cam, &SingleCore);
    let m = parse(f.blob());
    // A CtadepthModel holds no resources: a byte copy is the same model.
    let mut copy: Box<CtadepthModel> = zeroed();
    // SAFETY: two live, disjoint CtadepthModel allocations.
    unsafe { std::ptr::copy_nonoverlapping(&*m, &mut *copy, 1) };
    let policy: Policy = two_threads;
    let w = workers(&policy);
    let mut c = Cam::new(&m);
    let mut got = Vec::new();
    for (i, frame) in cam.frames.iter().enumerate() {
        let model = if i % 2 == 0 { &*m } else { &*copy };
        assert_eq!(
            c.encode(model, frame, Some(&w)),
            (CTADEPTH_OK, i as u64),
            "{}",
            c.message()
        );
        if let Some(r) = c.ready() {
            let (s, result) = c.run(model, r, cam.intrinsics, Some(&w));
            assert_eq!(s, CTADEPTH_OK, "{}", c.message());
            got.push((r, result.unwrap()));
        }
    }
    assert_eq!(got.len(), expected.len());
    for ((r, c), (er, e)) in got.iter().zip(&expected) {
        assert_eq!(r, er);
        assert!(c == e, "reference {r} differs from the Rust stream");
    }
}

#[test]
fn an_encode_that_broke_the_workers_contract_is_not_cached_and_later_references_are_exact() {
    let f = Fixture::load();
    let cam = Camera::load(f.size);
    let expected = support::rust_stream(&f, &cam, &SingleCore);
    let m = parse(f.blob());
    let policy: Policy = skip_last;
    let broken = workers(&policy);
    let (first, _) = first_and_lag(&f);
    let mut c = Cam::new(&m);
    // Frame 0's encode skips parts: it takes sequence number 0 but its features are unusable.
    assert_eq!(c.encode(&m, &cam.frames[0], Some(&broken)), (CTADEPTH_ERR_WORKERS, 0));
    let mut exact = 0;
    for (i, frame) in cam.frames.iter().enumerate().skip(1) {
        assert_eq!(c.encode(&m, frame, None), (CTADEPTH_OK, i as u64), "{}", c.message());
        let Some(r) = c.ready() else { continue };
        let (s, got) = c.run(&m, r, cam.intrinsics, None);
        if r == first {
            // The first reference needs frame 0 (the blob spans four frames: 0 to 3).
            assert_eq!(s, CTADEPTH_ERR_NOT_CACHED);
            let m = c.message();
            assert!(m.contains("camera frame 0 ") && m.contains("its encode failed"), "{m}");
            continue;
        }
        assert_eq!(s, CTADEPTH_OK, "reference {r}: {}", c.message());
        let (_, e) = expected.iter().find(|(er, _)| *er == r).unwrap();
        assert!(got.as_ref() == Some(e), "reference {r} differs from the Rust stream");
        exact += 1;
    }
    assert_eq!(exact, 2, "the two references after the first ran");
}

#[test]
fn a_stream_is_tied_to_its_blob_and_a_second_init_starts_over() {
    let f = Fixture::load();
    let cam = Camera::load(f.size);
    let m = parse(f.blob());
    let (first, lag_of_blob) = first_and_lag(&f);
    let mut c = Cam::new(&m);
    for frame in &cam.frames[..4] {
        assert_eq!(c.encode(&m, frame, None).0, CTADEPTH_OK, "{}", c.message());
    }
    assert_eq!(c.ready(), Some(first), "four frames ready the first reference");
    // The same bytes at another address are another blob: its model is refused.
    let other = Fixture::load();
    let m2 = parse(other.blob());
    assert_eq!(c.encode(&m2, &cam.frames[4], None).0, CTADEPTH_ERR_STREAM_MISMATCH);
    assert_eq!(
        c.run(&m2, first, cam.intrinsics, None).0,
        CTADEPTH_ERR_STREAM_MISMATCH,
        "{}",
        c.message()
    );
    assert_eq!(c.next_frame(), 4, "a refused frame is not counted");
    assert_eq!(c.run(&m, first, cam.intrinsics, None).0, CTADEPTH_OK, "{}", c.message());

    // SAFETY: a parsed model and live storage.
    assert_eq!(unsafe { ctadepth_stream_init(&*m, &mut *c.stream) }, CTADEPTH_OK);
    assert_eq!((c.next_frame(), c.ready()), (0, None));
    assert_eq!(c.run(&m, first, cam.intrinsics, None).0, CTADEPTH_ERR_NOT_CACHED);
    let mut lag = 0;
    // SAFETY: an initialised stream and a live out-value.
    assert_eq!(unsafe { ctadepth_stream_lag(&*c.stream, &mut lag) }, CTADEPTH_OK);
    assert_eq!(lag, lag_of_blob, "the blob's largest offset");
}

/// The fixture blob's first reference (`-min` of its offsets) and lag (`max`): 3 and 0 for the
/// bundled -3..=0.
fn first_and_lag(f: &Fixture) -> (u64, u64) {
    let model = ctadepth_runtime::model::Model::parse(f.blob()).unwrap();
    let offsets: Vec<i32> = model.header().frames.iter().map(|f| f.0).collect();
    let (min, max) = (*offsets.iter().min().unwrap(), *offsets.iter().max().unwrap());
    ((-min) as u64, max as u64)
}
