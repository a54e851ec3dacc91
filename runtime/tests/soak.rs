//! Soak: the bundled `tiny` network (`tests/fixtures/exact/`) run 10^4 times in a row on ONE
//! arena must give the same output bytes every time (and the committed ones), allocate nothing
//! and not grow the resident set.
//!
//! Ignored by default (minutes in release):
//!
//! ```text
//! cargo test --release -p ctadepth-runtime --features std --test soak -- --ignored
//! ```
//!
//! `CTADEPTH_SOAK_RUNS=N` sets the run count (default 10 000) for a quick check.
//!
//! Allocations are counted by a global allocator on the threads that run the engine: the test
//! thread and every pool thread that runs a part (marked by [`Marking`], which wraps the pool).
//! The test harness's own thread is left out: it may format a "running for over 60 seconds"
//! note while the loop runs, which is not the engine's.

mod support;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

use ctadepth_runtime::engine::{Engine, Output, RunOptions};
use ctadepth_runtime::kernels::path::{KernelChoice, Kernels};
use ctadepth_runtime::model::Model;
use ctadepth_runtime::workers::{ThreadPool, Workers};
use support::fixture::{as_bytes_mut, dir, fnv1a, Exact};

/// Runs of the full soak.
const DEFAULT_RUNS: usize = 10_000;

/// Resident-set growth allowed over the loop (page-table and allocator noise, not a leak: a leak
/// of even one page per run would be 40 MiB).
const RSS_SLACK_BYTES: u64 = 1 << 20;

thread_local! {
    /// Whether allocations on this thread count.
    static COUNTED: Cell<bool> = const { Cell::new(false) };
}

/// Allocations (alloc, alloc_zeroed, realloc) on counted threads since the start.
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

/// The system allocator, counting.
struct Counting;

impl Counting {
    fn note(&self) {
        if COUNTED.try_with(Cell::get).unwrap_or(false) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
    }
}

// SAFETY: every call is forwarded unchanged to `System`; counting touches only an atomic and a
// thread-local `Cell<bool>` with a const initializer (no allocation, no destructor).
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        self.note();
        // SAFETY: the caller's contract, forwarded.
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        self.note();
        // SAFETY: the caller's contract, forwarded.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        self.note();
        // SAFETY: the caller's contract, forwarded.
        unsafe { System.realloc(ptr, layout, new_size) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: the caller's contract, forwarded.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// The pool, marking every thread that runs a part as counted.
struct Marking<'a>(&'a ThreadPool);

impl Workers for Marking<'_> {
    fn count(&self) -> usize {
        self.0.count()
    }

    fn run(&self, parts: usize, task: &(dyn Fn(usize, usize) + Sync)) {
        self.0.run(parts, &|part, worker| {
            COUNTED.with(|c| c.set(true));
            task(part, worker)
        });
    }
}

/// Resident set size in bytes, from `/proc/self/statm` (pages of 4 KiB); `None` off Linux.
fn rss_bytes() -> Option<u64> {
    let statm = std::fs::read_to_string("/proc/self/statm").ok()?;
    let pages: u64 = statm.split_whitespace().nth(1)?.parse().ok()?;
    Some(pages * 4096)
}

/// The committed hash of `key` (`poses`, `inverse_depth`) in `tiny-hashes.txt`.
fn committed_hash(hashes: &str, key: &str) -> u64 {
    let line = hashes
        .lines()
        .find_map(|l| l.strip_prefix(key).and_then(|r| r.strip_prefix(' ')))
        .unwrap_or_else(|| panic!("tiny-hashes.txt has no `{key}` line"));
    u64::from_str_radix(line.trim(), 16).unwrap()
}

fn f32_bytes<'a>(v: impl IntoIterator<Item = &'a f32>) -> Vec<u8> {
    v.into_iter().flat_map(|x| x.to_bits().to_le_bytes()).collect()
}

#[test]
#[ignore = "soak: 10^4 runs of the tiny network, minutes in release; run with -- --ignored"]
fn ten_thousand_runs_on_one_arena_give_identical_bytes_and_allocate_nothing() {
    let runs = match std::env::var("CTADEPTH_SOAK_RUNS") {
        Ok(s) => s
            .trim()
            .parse::<usize>()
            .unwrap_or_else(|_| panic!("CTADEPTH_SOAK_RUNS={s:?} is not a run count")),
        Err(_) => DEFAULT_RUNS,
    };
    assert!(runs >= 1, "CTADEPTH_SOAK_RUNS must be at least 1");

    let exact = Exact::load();
    let model = Model::parse(exact.blob()).unwrap();
    let frames = exact.frame_refs();
    let k = exact.intrinsics;
    let kernels = Kernels::select(KernelChoice::Auto).unwrap();
    let pool = ThreadPool::new(2).unwrap();
    let workers = Marking(&pool);
    let options = RunOptions {
        kernels,
        workers: &workers,
    };
    let (h, w) = model.input_size();
    let mut arena = vec![0u128; model.arena_bytes().div_ceil(16).max(1)];
    let arena = as_bytes_mut(&mut arena);
    let (mut inv, mut depth) = (vec![0f32; h * w], vec![0f32; h * w]);

    // The first run gives the bytes every later run must repeat; they are the committed ones.
    let mut out = Output::new(&mut inv, &mut depth);
    Engine::run_with(&model, arena, &frames, k, &mut out, &options).unwrap();
    let (pose_count, pose_offsets, poses) = (out.pose_count, out.pose_offsets, out.poses);
    let hashes = std::fs::read_to_string(dir().join("tiny-hashes.txt")).unwrap();
    let pose_bytes = f32_bytes(poses[..pose_count].iter().flatten());
    assert_eq!(
        fnv1a(&f32_bytes(&inv)),
        committed_hash(&hashes, "inverse_depth"),
        "the first run's inverse depth is not the committed one"
    );
    assert_eq!(
        fnv1a(&pose_bytes),
        committed_hash(&hashes, "poses"),
        "the first run's poses are not the committed ones"
    );
    let (want_inv, want_depth) = (inv.clone(), depth.clone());

    COUNTED.with(|c| c.set(true));
    let rss_before = rss_bytes();
    let allocations_before = ALLOCATIONS.load(Ordering::SeqCst);
    let (mut differing, mut first_differing, mut errors) = (0usize, None, 0usize);
    for i in 0..runs {
        let mut out = Output::new(&mut inv, &mut depth);
        let ok = Engine::run_with(&model, arena, &frames, k, &mut out, &options).is_ok();
        let same = ok
            && out.pose_count == pose_count
            && out.pose_offsets == pose_offsets
            && out.poses[..pose_count]
                .iter()
                .flatten()
                .zip(poses[..pose_count].iter().flatten())
                .all(|(a, b)| a.to_bits() == b.to_bits())
            && out
                .inverse_depth
                .iter()
                .zip(&want_inv)
                .all(|(a, b)| a.to_bits() == b.to_bits())
            && out
                .depth
                .iter()
                .zip(&want_depth)
                .all(|(a, b)| a.to_bits() == b.to_bits());
        errors += usize::from(!ok);
        if !same {
            differing += 1;
            first_differing.get_or_insert(i);
        }
    }
    let allocations = ALLOCATIONS.load(Ordering::SeqCst) - allocations_before;
    let rss_after = rss_bytes();
    COUNTED.with(|c| c.set(false));

    println!(
        "{runs} runs on one arena ({} bytes), kernels {}, {} workers: {differing} differing, \
         {allocations} allocations, RSS {rss_before:?} -> {rss_after:?} bytes",
        model.arena_bytes(),
        kernels.name(),
        workers.count()
    );
    assert_eq!(errors, 0, "{errors} of {runs} runs failed");
    assert_eq!(
        differing, 0,
        "{differing} of {runs} runs gave other bytes than the first (first: run {first_differing:?})"
    );
    assert_eq!(allocations, 0, "{allocations} allocations during {runs} runs");
    if let (Some(before), Some(after)) = (rss_before, rss_after) {
        assert!(
            after <= before + RSS_SLACK_BYTES,
            "resident set grew from {before} to {after} bytes over {runs} runs"
        );
    }
}
