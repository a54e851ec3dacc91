//! Intra-op parallelism: the [`Workers`] trait runs the disjoint parts of one op and returns when
//! all of them are done.
//!
//! - [`SingleCore`] (no_std): one worker, the caller's thread, parts in order.
//! - `ThreadPool` (feature `std`): `n - 1` persistent threads plus the caller's thread as
//!   worker 0. A `run` spawns nothing and allocates nothing.
//!
//! The engine gives every worker index its own scratch slot, so the one promise a `Workers`
//! implementation must keep (besides calling every part exactly once) is that no two calls that
//! run at the same time share a worker index. Which worker runs which part is unspecified: the
//! engine's outputs depend only on the part.

use core::fmt;

#[cfg(feature = "std")]
pub use pool::ThreadPool;

/// The largest worker count a `ThreadPool` accepts (and the most scratch slots an engine needs).
pub const MAX_WORKERS: usize = 64;

/// Runs N disjoint parts of one op in parallel and returns when all are done.
pub trait Workers: Sync {
    /// Number of workers (>= 1); the engine gives each its own scratch slot 0..count().
    fn count(&self) -> usize;

    /// Calls `task(part, worker)` exactly once for every `part` in `0..parts`, where `worker` is
    /// in `0..self.count()` and no two calls running at the same time share a `worker` index.
    /// Returns only when every call has returned. `parts == 0` returns at once.
    fn run(&self, parts: usize, task: &(dyn Fn(usize, usize) + Sync));
}

/// One worker: runs the parts in order on the caller's thread, all as worker 0.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SingleCore;

impl Workers for SingleCore {
    fn count(&self) -> usize {
        1
    }

    fn run(&self, parts: usize, task: &(dyn Fn(usize, usize) + Sync)) {
        for part in 0..parts {
            task(part, 0);
        }
    }
}

/// Why a worker set could not be built.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum WorkersError {
    /// The worker count is 0 or above [`MAX_WORKERS`].
    BadCount {
        /// The count asked for.
        requested: usize,
    },
    /// The operating system refused to spawn a worker thread.
    #[cfg(feature = "std")]
    Spawn(std::io::ErrorKind),
}

impl fmt::Display for WorkersError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            WorkersError::BadCount { requested } => {
                write!(f, "bad worker count {requested} (must be 1..={MAX_WORKERS})")
            }
            #[cfg(feature = "std")]
            WorkersError::Spawn(kind) => write!(f, "failed to spawn a worker thread: {kind}"),
        }
    }
}

impl core::error::Error for WorkersError {}

#[cfg(feature = "std")]
mod pool {
    //! The persistent thread pool.
    //!
    //! # Protocol
    //!
    //! Shared state (all in one `Arc<Shared>`):
    //! - `generation`: bumped once per published job (and once at shutdown); idle helpers watch it.
    //! - `state`: `OPEN` bit plus the number of helpers currently inside the job. A helper joins
    //!   with `fetch_add(1)`; if `OPEN` was clear it leaves again without touching the job.
    //! - `job`: the erased task pointer and the part count, written by the caller only while the
    //!   job is closed and no helper is inside it.
    //! - `next`: the atomic part counter every participant claims from.
    //!
    //! A `run` writes `job`, resets `next`, sets `OPEN`, bumps `generation`, unparks parked
    //! helpers, claims parts itself as worker 0, then clears `OPEN` and waits until the helper
    //! count is 0. Helpers are optional: a helper that wakes late finds the job closed (or joins
    //! a later job, which is just as valid) and the caller never waits for a helper that did not
    //! join. A helper that joined is waited for, so the task outlives every use of it.
    //!
    //! # Waking
    //!
    //! Idle helpers spin on `generation` (with `core::hint::spin_loop`) for the pool's spin time,
    //! then set their bit in `sleeping` and `thread::park`. The caller, after bumping
    //! `generation`, unparks exactly the helpers whose bit is set (SeqCst on both sides, so a
    //! helper either sees the new generation or is seen sleeping). The caller waits for joined
    //! helpers the same way: spin, then a `Mutex` + `Condvar` that helpers notify when `waiting`
    //! is set.

    use super::Workers;
    use super::{WorkersError, MAX_WORKERS};
    use core::cell::{Cell, UnsafeCell};
    use core::fmt;
    use core::hint::spin_loop;
    use core::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
    use std::any::Any;
    use std::boxed::Box;
    use std::format;
    use std::panic::{self, AssertUnwindSafe};
    use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
    use std::thread::{self, JoinHandle};
    use std::time::{Duration, Instant};
    use std::vec::Vec;

    /// The `OPEN` bit of `Shared::state`; the low bits count the helpers inside the job.
    const OPEN: usize = 1 << (usize::BITS - 1);
    /// Spin-loop iterations between two clock reads while spinning.
    const SPIN_BATCH: u32 = 64;

    /// The task type with its lifetime erased.
    type ErasedTask = *const (dyn Fn(usize, usize) + Sync + 'static);

    /// Keeps a hot atomic on its own cache line(s).
    #[repr(align(128))]
    struct Padded<T>(T);

    /// The job being run: written by the caller only while it is closed and empty.
    struct Job {
        /// The task, `None` between runs.
        task: Option<ErasedTask>,
        /// Number of parts.
        parts: usize,
    }

    /// State shared by the pool handle and its helper threads.
    struct Shared {
        /// Bumped once per published job and once at shutdown; helpers wait for it to change.
        generation: Padded<AtomicUsize>,
        /// `OPEN` plus the number of helpers inside the current job.
        state: Padded<AtomicUsize>,
        /// Next part to claim.
        next: Padded<AtomicUsize>,
        /// Bit `w` is set while helper `w` is (about to be) parked.
        sleeping: AtomicU64,
        /// Set while the caller blocks on `done` waiting for helpers.
        waiting: AtomicBool,
        /// Set when the helpers must exit.
        shutdown: AtomicBool,
        /// Set when `panic` holds a payload.
        panicked: AtomicBool,
        /// The current job; see [`Job`].
        job: UnsafeCell<Job>,
        /// The first panic payload of the current run.
        panic: Mutex<Option<Box<dyn Any + Send + 'static>>>,
        /// Mutex of the caller's blocking wait.
        done_lock: Mutex<()>,
        /// Condvar of the caller's blocking wait.
        done: Condvar,
        /// How long to spin before blocking.
        spin: Duration,
    }

    // SAFETY: every field but `job` is Sync on its own. `job` is only written by the single
    // caller that holds the pool's run lock, and only while the job is closed and no helper is
    // inside it (`state == 0` observed with Acquire after the previous run, `OPEN` not yet set);
    // helpers read it only after joining an open job (an Acquire RMW on `state` that reads the
    // caller's Release `fetch_or(OPEN)` or a later RMW), and leave (Release) before the caller can
    // observe the count 0 again. So writes and reads of `job` never race. The erased task it
    // holds is `Sync`, so calling it from several threads at once is allowed.
    unsafe impl Sync for Shared {}
    // SAFETY: the raw task pointer is the only non-Send field; it points to a `Sync` closure that
    // is only used while the run that published it is in progress (see `Sync` above), so moving
    // the `Shared` (in its `Arc`) to the helper threads is sound.
    unsafe impl Send for Shared {}

    std::thread_local! {
        /// Address of the `Shared` whose tasks this thread is running (0 if none), to refuse a
        /// re-entrant `run` that would otherwise deadlock.
        static SERVING: Cell<usize> = const { Cell::new(0) };
    }

    /// Restores `SERVING` when a `run` ends, also when it unwinds.
    struct ServingGuard(usize);

    impl Drop for ServingGuard {
        fn drop(&mut self) {
            SERVING.with(|s| s.set(self.0));
        }
    }

    impl Shared {
        /// Records a task's panic payload (the first one of a run wins).
        fn record_panic(&self, payload: Box<dyn Any + Send + 'static>) {
            let mut slot = self.panic.lock().unwrap_or_else(PoisonError::into_inner);
            if slot.is_none() {
                *slot = Some(payload);
            }
            self.panicked.store(true, Ordering::Relaxed);
        }

        /// Claims and runs parts of `task` as `worker` until none is left. Panics are caught and
        /// recorded, so every part is still called exactly once.
        fn claim_parts(&self, task: &(dyn Fn(usize, usize) + Sync), parts: usize, worker: usize) {
            loop {
                let part = self.next.0.fetch_add(1, Ordering::Relaxed);
                if part >= parts {
                    return;
                }
                if let Err(payload) = panic::catch_unwind(AssertUnwindSafe(|| task(part, worker))) {
                    self.record_panic(payload);
                }
            }
        }

        /// A helper leaves the job (or the closed job it did not enter) and wakes a blocked
        /// caller.
        fn leave(&self) {
            self.state.0.fetch_sub(1, Ordering::SeqCst);
            if self.waiting.load(Ordering::SeqCst) {
                let _guard = self.done_lock.lock().unwrap_or_else(PoisonError::into_inner);
                self.done.notify_all();
            }
        }

        /// Helper `worker` enters the open job, if any, and works on it.
        fn help(&self, worker: usize) {
            let state = self.state.0.fetch_add(1, Ordering::Acquire);
            if state & OPEN != 0 {
                // SAFETY: the job is open and we are counted in `state`, so the caller neither
                // writes `job` nor returns from `run` until we `leave` (see `unsafe impl Sync`).
                let (task, parts) = unsafe {
                    let job = &*self.job.get();
                    (job.task, job.parts)
                };
                if let Some(task) = task {
                    // SAFETY: the pointer was made from the `&dyn Fn` passed to the `run` that is
                    // in progress; that `run` does not return before we `leave`, so the closure
                    // it points to is alive for the whole call.
                    let task = unsafe { &*task };
                    self.claim_parts(task, parts, worker);
                }
            }
            self.leave();
        }

        /// Spins, then parks, until `generation` differs from `seen`; returns the new value.
        fn wait_generation(&self, seen: usize, bit: u64) -> usize {
            if let Some(generation) = spin_until(self.spin, || {
                let g = self.generation.0.load(Ordering::Acquire);
                (g != seen).then_some(g)
            }) {
                return generation;
            }
            self.sleeping.fetch_or(bit, Ordering::SeqCst);
            let generation = loop {
                let g = self.generation.0.load(Ordering::SeqCst);
                if g != seen {
                    break g;
                }
                // A stale unpark token or a spurious wake-up only costs one more check.
                thread::park();
            };
            self.sleeping.fetch_and(!bit, Ordering::SeqCst);
            generation
        }

        /// The caller waits until no helper is inside the (closed) job.
        fn wait_helpers(&self) {
            let empty = || (self.state.0.load(Ordering::Acquire) == 0).then_some(());
            if spin_until(self.spin, empty).is_some() {
                return;
            }
            let mut guard = self.done_lock.lock().unwrap_or_else(PoisonError::into_inner);
            self.waiting.store(true, Ordering::SeqCst);
            while self.state.0.load(Ordering::SeqCst) != 0 {
                guard = self.done.wait(guard).unwrap_or_else(PoisonError::into_inner);
            }
            // The SeqCst load that saw 0 is also an Acquire load: the helpers' accesses to the
            // job happen before our next write of it.
            self.waiting.store(false, Ordering::SeqCst);
            drop(guard);
        }
    }

    /// Polls `ready` with `spin_loop` between polls until it returns `Some` or `spin` has passed.
    fn spin_until<T>(spin: Duration, mut ready: impl FnMut() -> Option<T>) -> Option<T> {
        let start = Instant::now();
        loop {
            for _ in 0..SPIN_BATCH {
                if let Some(value) = ready() {
                    return Some(value);
                }
                spin_loop();
            }
            if start.elapsed() >= spin {
                return ready();
            }
        }
    }

    /// Body of helper thread `worker` (1..n).
    fn helper_main(shared: &Shared, worker: usize) {
        SERVING.with(|s| s.set(shared as *const Shared as usize));
        let bit = 1u64 << worker;
        // The pool starts at generation 0; a job or shutdown published before this thread got
        // here is seen as a change at once.
        let mut seen = 0;
        loop {
            seen = shared.wait_generation(seen, bit);
            if shared.shutdown.load(Ordering::Acquire) {
                return;
            }
            shared.help(worker);
        }
    }

    /// A pool of `n` workers: `n - 1` persistent threads plus the thread calling
    /// [`run`](Workers::run), which works as worker 0.
    ///
    /// - A `run` spawns no thread and allocates nothing; parts are claimed from an atomic counter
    ///   (dynamic load balance), so which worker runs which part is unspecified.
    /// - Idle helpers spin for the pool's spin time (default [`ThreadPool::DEFAULT_SPIN`]) after
    ///   each run, then park, so an idle pool does not burn cores.
    /// - The caller never waits for a helper that has not joined the run yet: when it has claimed
    ///   the last part it closes the run and waits only for the helpers still inside.
    /// - Calls from several threads are serialized (a second caller blocks until the first is
    ///   done). A `run` from inside one of this pool's own tasks panics (it could only deadlock).
    /// - Panics: if tasks panic (on any worker), every other part is still run exactly once, and
    ///   then `run` resumes the first panic in the caller (`std::panic::resume_unwind` with the
    ///   original payload). The pool stays usable afterwards.
    /// - `Drop` signals shutdown, wakes the helpers and joins them.
    pub struct ThreadPool {
        /// The state shared with the helpers.
        shared: Arc<Shared>,
        /// One handle per helper, worker `i + 1` at index `i`.
        helpers: Vec<JoinHandle<()>>,
        /// Serializes callers of `run`.
        run_lock: Mutex<()>,
        /// Worker count.
        count: usize,
    }

    impl ThreadPool {
        /// How long idle helpers (and a caller waiting for helpers) spin before blocking.
        pub const DEFAULT_SPIN: Duration = Duration::from_micros(100);

        /// A pool of `n` workers (1..=[`MAX_WORKERS`]): spawns `n - 1` threads (none for
        /// `n == 1`) that spin for [`ThreadPool::DEFAULT_SPIN`] before parking.
        pub fn new(n: usize) -> Result<ThreadPool, WorkersError> {
            ThreadPool::with_spin(n, ThreadPool::DEFAULT_SPIN)
        }

        /// Like [`ThreadPool::new`] with the time idle helpers (and a caller waiting for
        /// helpers) spin before blocking; `Duration::ZERO` blocks almost at once.
        pub fn with_spin(n: usize, spin: Duration) -> Result<ThreadPool, WorkersError> {
            if n == 0 || n > MAX_WORKERS {
                return Err(WorkersError::BadCount { requested: n });
            }
            let shared = Arc::new(Shared {
                generation: Padded(AtomicUsize::new(0)),
                state: Padded(AtomicUsize::new(0)),
                next: Padded(AtomicUsize::new(0)),
                sleeping: AtomicU64::new(0),
                waiting: AtomicBool::new(false),
                shutdown: AtomicBool::new(false),
                panicked: AtomicBool::new(false),
                job: UnsafeCell::new(Job { task: None, parts: 0 }),
                panic: Mutex::new(None),
                done_lock: Mutex::new(()),
                done: Condvar::new(),
                spin,
            });
            let mut pool = ThreadPool {
                shared,
                helpers: Vec::with_capacity(n - 1),
                run_lock: Mutex::new(()),
                count: n,
            };
            for worker in 1..n {
                let shared = Arc::clone(&pool.shared);
                // On failure `pool` is dropped here, which joins the helpers spawned so far.
                let handle = thread::Builder::new()
                    .name(format!("ctadepth-worker-{worker}"))
                    .spawn(move || helper_main(&shared, worker))
                    .map_err(|e| WorkersError::Spawn(e.kind()))?;
                pool.helpers.push(handle);
            }
            Ok(pool)
        }

        /// Locks out other callers; a panic that poisoned the lock left no broken state.
        fn lock(&self) -> MutexGuard<'_, ()> {
            self.run_lock.lock().unwrap_or_else(PoisonError::into_inner)
        }
    }

    impl Workers for ThreadPool {
        fn count(&self) -> usize {
            self.count
        }

        fn run(&self, parts: usize, task: &(dyn Fn(usize, usize) + Sync)) {
            if parts == 0 {
                return;
            }
            let shared: &Shared = &self.shared;
            let me = shared as *const Shared as usize;
            let previous = SERVING.with(|s| s.replace(me));
            if previous == me {
                panic!("ThreadPool::run called from inside a task of the same pool");
            }
            let _serving = ServingGuard(previous);
            let lock = self.lock();

            // One part, no helpers, or a part count so close to `usize::MAX` that the claim
            // counter could wrap (it overshoots `parts` by at most one per worker): run inline.
            if parts == 1 || self.helpers.is_empty() || parts > usize::MAX - MAX_WORKERS {
                for part in 0..parts {
                    task(part, 0);
                }
                return;
            }

            // SAFETY: only the lifetime bound of the trait object changes (same layout). The
            // pointer is published to the helpers below and every use of it ends before this
            // function returns or unwinds: helpers only dereference it while counted inside the
            // open job, we close the job and wait until the count is 0 before returning, and
            // nothing between publishing and that wait can unwind (task panics are caught).
            let erased: ErasedTask = unsafe {
                core::mem::transmute::<*const (dyn Fn(usize, usize) + Sync + '_), ErasedTask>(
                    task as *const (dyn Fn(usize, usize) + Sync + '_),
                )
            };
            // SAFETY: we hold the run lock, the previous run left the job closed with no helper
            // inside (it waited for `state == 0` with Acquire), so no one else accesses `job`.
            unsafe {
                *shared.job.get() = Job {
                    task: Some(erased),
                    parts,
                };
            }
            shared.next.0.store(0, Ordering::Relaxed);
            shared.state.0.fetch_or(OPEN, Ordering::Release);
            shared.generation.0.fetch_add(1, Ordering::SeqCst);
            let mut sleeping = shared.sleeping.load(Ordering::SeqCst);
            while sleeping != 0 {
                let worker = sleeping.trailing_zeros() as usize;
                sleeping &= sleeping - 1;
                self.helpers[worker - 1].thread().unpark();
            }

            shared.claim_parts(task, parts, 0);

            if shared.state.0.fetch_and(!OPEN, Ordering::AcqRel) != OPEN {
                shared.wait_helpers();
            }
            // SAFETY: the job is closed and no helper is inside it (see above); clearing the
            // task drops the last copy of the erased pointer before `task` goes out of scope.
            unsafe {
                (*shared.job.get()).task = None;
            }

            if shared.panicked.swap(false, Ordering::Relaxed) {
                let payload = shared.panic.lock().unwrap_or_else(PoisonError::into_inner).take();
                drop(lock);
                if let Some(payload) = payload {
                    panic::resume_unwind(payload);
                }
            }
        }
    }

    impl Drop for ThreadPool {
        fn drop(&mut self) {
            self.shared.shutdown.store(true, Ordering::SeqCst);
            self.shared.generation.0.fetch_add(1, Ordering::SeqCst);
            for helper in &self.helpers {
                helper.thread().unpark();
            }
            for helper in self.helpers.drain(..) {
                // A helper catches every task panic, so it cannot have panicked itself.
                let _ = helper.join();
            }
        }
    }

    impl fmt::Debug for ThreadPool {
        fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            f.debug_struct("ThreadPool")
                .field("count", &self.count)
                .field("spin", &self.shared.spin)
                .finish()
        }
    }
}
