//! `Model::parse` and `Engine::run` allocate nothing: a counting global allocator around them,
//! on the reference path on one core and on the fastest path with a 2-worker pool (made, and
//! warmed up by one run, before counting: a firmware boot does the same).
//! (In the converter's tests because building the blob needs the converter, and the runtime
//! cannot dev-depend on it without two copies of its types.)

#[path = "suite/common/mod.rs"]
mod common;

use ctadepth_converter::blob::AlignedBytes;
use ctadepth_converter::host::{HostArena, HostExec};
use ctadepth_runtime::engine::{Engine, Output};
use ctadepth_runtime::kernels::path::KernelChoice;
use ctadepth_runtime::model::Model;
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

struct Counting;
static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.load(Ordering::SeqCst) {
            ALLOCS.fetch_add(1, Ordering::SeqCst);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new: usize) -> *mut u8 {
        if COUNTING.load(Ordering::SeqCst) {
            ALLOCS.fetch_add(1, Ordering::SeqCst);
        }
        unsafe { System.realloc(ptr, layout, new) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn parse_and_run_do_not_allocate() {
    let fx = common::convert();
    let blob = AlignedBytes::copy_from(&fx.lowered.blob);
    let (_, u8_frames) = common::camera_frames();
    let frames: Vec<(i32, &[u8])> = u8_frames.iter().map(|(o, v)| (*o, v.as_slice())).collect();
    let k = common::intrinsics();
    let mut storage = HostArena::new(fx.lowered.report.arena_bytes);
    let arena = storage.bytes_mut();
    let (h, w) = (
        fx.model.graph().tensors[0].shape[1],
        fx.model.graph().tensors[0].shape[2],
    );
    let (mut inv, mut depth) = (vec![0f32; h * w], vec![0f32; h * w]);

    COUNTING.store(true, Ordering::SeqCst);
    let model = Model::parse(blob.as_slice());
    let parsed = model.is_ok();
    let result = model.map(|model| {
        let mut out = Output::new(&mut inv, &mut depth);
        Engine::run(&model, arena, &frames, k, &mut out)
    });
    COUNTING.store(false, Ordering::SeqCst);
    assert!(parsed);
    result.unwrap().unwrap();
    assert_eq!(
        ALLOCS.load(Ordering::SeqCst),
        0,
        "allocations inside Model::parse / Engine::run"
    );
    assert!(inv.iter().all(|v| v.is_finite() && *v > 0.0));

    // The fastest path on two workers: the pool exists and has run once before counting starts.
    let model = Model::parse(blob.as_slice()).unwrap();
    let exec = HostExec::new(KernelChoice::Auto, 2).unwrap();
    let (mut inv2, mut depth2) = (vec![0f32; h * w], vec![0f32; h * w]);
    let mut out = Output::new(&mut inv2, &mut depth2);
    Engine::run_with(&model, arena, &frames, k, &mut out, &exec.options()).unwrap();
    let before = ALLOCS.load(Ordering::SeqCst);
    COUNTING.store(true, Ordering::SeqCst);
    let r = Engine::run_with(&model, arena, &frames, k, &mut out, &exec.options());
    COUNTING.store(false, Ordering::SeqCst);
    r.unwrap();
    assert_eq!(
        ALLOCS.load(Ordering::SeqCst) - before,
        0,
        "allocations inside Engine::run_with on {} with 2 workers",
        exec.kernels().name()
    );
    assert_eq!(inv2, inv, "the two runs differ");
}
