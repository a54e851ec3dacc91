//! The caller's workers: a C callback that runs the parts of one op on the caller's threads,
//! wrapped as the runtime's `Workers`.
//!
//! The runtime's safety rests on the `Workers` contract (every part exactly once, no worker index
//! running two parts at the same time, since each index owns a scratch slot). A C callback cannot
//! be trusted to keep it, so every call of the task goes through `trampoline`, which claims the
//! part in a bitset (a part is never run twice), marks the worker index busy (two calls with one
//! index never overlap) and counts the finished parts. A run that broke the contract is reported
//! as `CTADEPTH_ERR_WORKERS`, and the rest of that engine run executes on the calling thread
//! without calling back into the caller's `run` again.

use core::ffi::c_void;
use core::hint::spin_loop;
use core::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};

use ctadepth_runtime::workers::{Workers, MAX_WORKERS};

/// The task the library hands to `CtadepthWorkers::run`: call it as `task(task_ctx, part, worker)`
/// once for every `part` in `0..parts`, with `worker` in `0..count`.
pub type CtadepthTask = unsafe extern "C" fn(task_ctx: *mut c_void, part: usize, worker: usize);

/// The caller's parallel-for, as `CtadepthWorkers::run` (spelled out there rather than through
/// this alias, which cbindgen 0.24 cannot see through inside an `Option`).
pub(crate) type CtadepthRunFn =
    unsafe extern "C" fn(ctx: *mut c_void, parts: usize, task: CtadepthTask, task_ctx: *mut c_void);

/// The caller's workers (intra-op parallelism). A NULL `CtadepthWorkers *` runs on the calling
/// thread alone.
///
/// `run(ctx, parts, task, task_ctx)` must call `task(task_ctx, part, worker)` exactly once for
/// every `part` in `0..parts`, with `worker` in `0..count`, never with one `worker` value in two
/// calls that run at the same time, and return only after every call has returned (a thread join,
/// barrier or semaphore, so that the calls' memory writes are visible to the caller of `run`).
/// Which worker runs which part is free: the outputs depend only on the part. `run` is called only
/// from the thread that called `ctadepth_run`, never from inside a task, and one `ctadepth_run`
/// never has two `run` calls in flight. The library detects a skipped, repeated or out-of-range
/// part or worker index, and a worker index used twice at once, and then fails the run with
/// `CTADEPTH_ERR_WORKERS`; it cannot detect a task called after `run` has returned (undefined
/// behaviour).
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct CtadepthWorkers {
    /// Number of workers, 1 to `CTADEPTH_MAX_WORKERS` and at most `ctadepth_model_max_workers`.
    pub count: usize,
    /// Passed to `run` unchanged.
    pub ctx: *mut c_void,
    /// The parallel-for: runs `task(task_ctx, part, worker)` for every `part` in `0..parts` and
    /// returns when every call has returned. May be NULL only when `count` is 1.
    pub run: Option<unsafe extern "C" fn(ctx: *mut c_void, parts: usize, task: CtadepthTask, task_ctx: *mut c_void)>,
}

/// Most parts one op may be cut into for the caller's workers; an op with more runs on the
/// calling thread (the engine cuts an op into at most `count` parts, so this never happens today).
const MAX_TRACKED_PARTS: usize = 256;

/// A descriptor with `count >= 2` and a `run` function, as the runtime's `Workers`.
pub(crate) struct CallerWorkers {
    count: usize,
    ctx: *mut c_void,
    run: CtadepthRunFn,
    /// Set once a `run` broke the contract; the rest of the engine run stays on the caller's thread.
    broken: AtomicBool,
}

// SAFETY: `ctx` and `run` are only used by `Workers::run`, which the engine calls from the thread
// that called `ctadepth_run` (never from inside a task); the documented contract of
// `CtadepthWorkers` makes `run` responsible for its own synchronisation. `broken` is atomic.
unsafe impl Sync for CallerWorkers {}

impl CallerWorkers {
    /// Wraps a descriptor with `2 <= count <= MAX_WORKERS` and a `run` function.
    pub(crate) fn new(count: usize, ctx: *mut c_void, run: CtadepthRunFn) -> Self {
        debug_assert!((2..=MAX_WORKERS).contains(&count));
        Self {
            count,
            ctx,
            run,
            broken: AtomicBool::new(false),
        }
    }

    /// Whether any `run` of this engine run broke the contract.
    pub(crate) fn broken(&self) -> bool {
        self.broken.load(Ordering::Acquire)
    }
}

/// The bookkeeping of one `Workers::run` (lives on the caller's stack for the call).
struct Job<'t> {
    task: &'t (dyn Fn(usize, usize) + Sync),
    parts: usize,
    workers: usize,
    /// Bit `p` is set once part `p` was claimed.
    claimed: [AtomicU64; MAX_TRACKED_PARTS / 64],
    /// `busy[w]` while a part runs as worker `w`.
    busy: [AtomicBool; MAX_WORKERS],
    /// Parts that ran to the end.
    done: AtomicUsize,
    /// Calls of the trampoline in progress.
    inside: AtomicUsize,
    /// A call had a bad index, a repeated part or a worker index already busy.
    bad: AtomicBool,
    /// A task panicked (std only: without it panics abort).
    panicked: AtomicBool,
}

impl Job<'_> {
    fn call(&self, part: usize, worker: usize) {
        if part >= self.parts || worker >= self.workers {
            self.bad.store(true, Ordering::Release);
            return;
        }
        let bit = 1u64 << (part % 64);
        if self.claimed[part / 64].fetch_or(bit, Ordering::AcqRel) & bit != 0 {
            self.bad.store(true, Ordering::Release);
            return;
        }
        if self.busy[worker].swap(true, Ordering::Acquire) {
            // The part stays claimed but not done, so the count check reports it as well.
            self.bad.store(true, Ordering::Release);
            return;
        }
        if !run_task(self.task, part, worker) {
            self.panicked.store(true, Ordering::Release);
        }
        self.busy[worker].store(false, Ordering::Release);
        self.done.fetch_add(1, Ordering::AcqRel);
    }
}

/// Runs one part; false if it panicked. A panic must not unwind into the caller's C frames
/// (Rust would abort there), so it is caught here and re-raised on the engine's thread.
#[cfg(feature = "std")]
fn run_task(task: &(dyn Fn(usize, usize) + Sync), part: usize, worker: usize) -> bool {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| task(part, worker))).is_ok()
}

/// Runs one part (without std a panic aborts, so there is nothing to catch).
#[cfg(not(feature = "std"))]
fn run_task(task: &(dyn Fn(usize, usize) + Sync), part: usize, worker: usize) -> bool {
    task(part, worker);
    true
}

/// The `CtadepthTask` handed to the caller's `run`.
///
/// # Safety
/// `task_ctx` must be the pointer the library passed to `run` with this task, during that `run`.
unsafe extern "C" fn trampoline(task_ctx: *mut c_void, part: usize, worker: usize) {
    if task_ctx.is_null() {
        // Nothing to record into; the part stays undone and the run is reported.
        return;
    }
    // SAFETY: `task_ctx` is the `Job` of the `run` in progress (function contract), which lives
    // until `run` has returned and no call is inside (`CallerWorkers::run` waits for `inside`).
    let job = unsafe { &*task_ctx.cast::<Job<'_>>() };
    job.inside.fetch_add(1, Ordering::AcqRel);
    job.call(part, worker);
    job.inside.fetch_sub(1, Ordering::AcqRel);
}

impl Workers for CallerWorkers {
    fn count(&self) -> usize {
        self.count
    }

    fn run(&self, parts: usize, task: &(dyn Fn(usize, usize) + Sync)) {
        if parts <= 1 || parts > MAX_TRACKED_PARTS || self.broken.load(Ordering::Acquire) {
            for part in 0..parts {
                task(part, 0);
            }
            return;
        }
        let job = Job {
            task,
            parts,
            workers: self.count,
            claimed: [const { AtomicU64::new(0) }; MAX_TRACKED_PARTS / 64],
            busy: [const { AtomicBool::new(false) }; MAX_WORKERS],
            done: AtomicUsize::new(0),
            inside: AtomicUsize::new(0),
            bad: AtomicBool::new(false),
            panicked: AtomicBool::new(false),
        };
        let task_ctx = (&job as *const Job<'_>).cast_mut().cast::<c_void>();
        // SAFETY: the caller's `run` with the `ctx` it gave; the trampoline and its context obey
        // the contract documented on `CtadepthWorkers`, and `job` outlives the call.
        unsafe { (self.run)(self.ctx, parts, trampoline, task_ctx) };
        // A `run` that returned with calls still in progress broke the contract; waiting for them
        // keeps `job` alive for every call that has started.
        while job.inside.load(Ordering::Acquire) != 0 {
            spin_loop();
        }
        if job.bad.load(Ordering::Acquire) || job.done.load(Ordering::Acquire) != parts {
            self.broken.store(true, Ordering::Release);
        }
        if job.panicked.load(Ordering::Acquire) {
            // Re-raised on the engine's thread, where the API boundary catches it.
            panic!("a kernel task panicked on one of the caller's workers");
        }
    }
}
