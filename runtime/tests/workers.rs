//! The `Workers` implementations: every part exactly once, worker indices in range and never
//! shared by two concurrent calls, long reuse, no allocation per `run`, panic propagation,
//! serialized concurrent callers, re-entrancy refusal and shutdown.
//!
//! The pool tests need feature `std`:
//! `cargo test -p ctadepth-runtime --features std --test workers`.

use ctadepth_runtime::workers::{SingleCore, Workers, WorkersError, MAX_WORKERS};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// Part counts every implementation is checked with.
const PART_COUNTS: [usize; 7] = [0, 1, 2, 3, 7, 100, 1000];

/// Runs `parts` parts on `workers` and checks that every part ran exactly once, that every
/// worker index is in range, and that no worker index was used by two calls at the same time.
/// Returns how many parts each worker ran.
fn check_exactly_once(workers: &dyn Workers, parts: usize) -> Vec<usize> {
    let count = workers.count();
    assert!(count >= 1);
    let hits: Vec<AtomicUsize> = (0..parts).map(|_| AtomicUsize::new(0)).collect();
    let busy: Vec<AtomicBool> = (0..count).map(|_| AtomicBool::new(false)).collect();
    let per_worker: Vec<AtomicUsize> = (0..count).map(|_| AtomicUsize::new(0)).collect();
    workers.run(parts, &|part, worker| {
        assert!(worker < count, "worker {worker} out of 0..{count}");
        assert!(
            !busy[worker].swap(true, Ordering::SeqCst),
            "worker {worker} used by two calls at once"
        );
        hits[part].fetch_add(1, Ordering::Relaxed);
        per_worker[worker].fetch_add(1, Ordering::Relaxed);
        // A little work so that parts overlap in time.
        let mut x = part as u64;
        for _ in 0..200 {
            x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
        }
        std::hint::black_box(x);
        busy[worker].store(false, Ordering::SeqCst);
    });
    for (part, hit) in hits.iter().enumerate() {
        assert_eq!(
            hit.load(Ordering::Relaxed),
            1,
            "part {part} of {parts} ran a wrong number of times"
        );
    }
    assert!(busy.iter().all(|b| !b.load(Ordering::SeqCst)));
    let per_worker: Vec<usize> = per_worker.iter().map(|c| c.load(Ordering::Relaxed)).collect();
    assert_eq!(per_worker.iter().sum::<usize>(), parts);
    per_worker
}

#[test]
fn single_core_runs_every_part_once_in_order_on_worker_0() {
    assert_eq!(SingleCore.count(), 1);
    for parts in PART_COUNTS {
        let order = std::sync::Mutex::new(Vec::new());
        SingleCore.run(parts, &|part, worker| {
            assert_eq!(worker, 0);
            order.lock().unwrap().push(part);
        });
        assert_eq!(order.into_inner().unwrap(), (0..parts).collect::<Vec<_>>());
        check_exactly_once(&SingleCore, parts);
    }
}

#[test]
fn error_display() {
    let e = WorkersError::BadCount { requested: 0 };
    assert_eq!(e.to_string(), format!("bad worker count 0 (must be 1..={MAX_WORKERS})"));
}

#[cfg(feature = "std")]
mod pool {
    use super::*;
    use ctadepth_runtime::workers::ThreadPool;
    use std::alloc::{GlobalAlloc, Layout, System};
    use std::cell::Cell;
    use std::panic::{self, AssertUnwindSafe};
    use std::sync::{Arc, Barrier};
    use std::time::{Duration, Instant};

    // ------------------------------------------------------------ counting allocator

    /// Counts allocations made by threads that set `COUNT_HERE` while `COUNTING` is on. Only
    /// marked threads count, so the harness and the other tests of this binary do not disturb
    /// the count.
    struct CountingAlloc;

    static COUNTING: AtomicBool = AtomicBool::new(false);
    static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

    thread_local! {
        static COUNT_HERE: Cell<bool> = const { Cell::new(false) };
    }

    fn note_allocation() {
        if COUNTING.load(Ordering::SeqCst) && COUNT_HERE.try_with(Cell::get).unwrap_or(false) {
            ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        }
    }

    // SAFETY: every method forwards to `System` with the caller's arguments; the counting
    // touches only atomics and a const-initialized thread local without destructor.
    unsafe impl GlobalAlloc for CountingAlloc {
        unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
            note_allocation();
            // SAFETY: forwarded contract of `GlobalAlloc::alloc`.
            unsafe { System.alloc(layout) }
        }
        unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
            note_allocation();
            // SAFETY: forwarded contract of `GlobalAlloc::alloc_zeroed`.
            unsafe { System.alloc_zeroed(layout) }
        }
        unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
            note_allocation();
            // SAFETY: forwarded contract of `GlobalAlloc::realloc`.
            unsafe { System.realloc(ptr, layout, new_size) }
        }
        unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
            // SAFETY: forwarded contract of `GlobalAlloc::dealloc`.
            unsafe { System.dealloc(ptr, layout) }
        }
    }

    #[global_allocator]
    static GLOBAL: CountingAlloc = CountingAlloc;

    // ------------------------------------------------------------ tests

    #[test]
    fn bad_counts_are_refused() {
        assert!(matches!(
            ThreadPool::new(0),
            Err(WorkersError::BadCount { requested: 0 })
        ));
        let too_many = MAX_WORKERS + 1;
        assert!(
            matches!(ThreadPool::new(too_many), Err(WorkersError::BadCount { requested }) if requested == too_many)
        );
    }

    #[test]
    fn pool_runs_every_part_exactly_once() {
        for n in [1, 2, 3] {
            let pool = ThreadPool::new(n).unwrap();
            assert_eq!(pool.count(), n);
            for parts in PART_COUNTS {
                // Twice: once with freshly started (or parked) helpers, once with spinning ones.
                check_exactly_once(&pool, parts);
                check_exactly_once(&pool, parts);
            }
        }
    }

    #[test]
    fn helpers_do_take_parts() {
        // With parts slow enough, a 2-worker pool must use worker 1 at some point.
        let pool = ThreadPool::new(2).unwrap();
        let deadline = Instant::now() + Duration::from_secs(5);
        let mut helper_parts = 0;
        while helper_parts == 0 && Instant::now() < deadline {
            let ran = AtomicUsize::new(0);
            pool.run(20, &|_, worker| {
                if worker == 1 {
                    ran.fetch_add(1, Ordering::Relaxed);
                }
                std::thread::sleep(Duration::from_micros(200));
            });
            helper_parts = ran.into_inner();
        }
        assert!(helper_parts > 0, "worker 1 never ran a part");
    }

    #[test]
    fn max_workers_pool() {
        let pool = ThreadPool::new(MAX_WORKERS).unwrap();
        assert_eq!(pool.count(), MAX_WORKERS);
        check_exactly_once(&pool, 1000);
        check_exactly_once(&pool, 3);
    }

    /// Runs of the long-reuse test: 10 000 natively, 100 under Miri (`scripts/miri.sh`), where
    /// each run's thread hand-off is interpreted and checked for data races.
    const LONG_RUNS: usize = if cfg!(miri) { 100 } else { 10_000 };

    #[test]
    fn ten_thousand_runs_on_one_pool() {
        for n in [2, 3] {
            let pool = ThreadPool::new(n).unwrap();
            let total = AtomicUsize::new(0);
            for run in 0..LONG_RUNS {
                let parts = 1 + run % 4;
                let hits = [const { AtomicUsize::new(0) }; 4];
                pool.run(parts, &|part, worker| {
                    assert!(worker < n);
                    hits[part].fetch_add(1, Ordering::Relaxed);
                    total.fetch_add(1, Ordering::Relaxed);
                });
                for (part, hit) in hits.iter().enumerate() {
                    assert_eq!(
                        hit.load(Ordering::Relaxed),
                        usize::from(part < parts),
                        "run {run} part {part}"
                    );
                }
            }
            assert_eq!(total.into_inner(), (0..LONG_RUNS).map(|r| 1 + r % 4).sum::<usize>());
        }
    }

    #[test]
    fn runs_after_helpers_parked() {
        // A zero spin makes the helpers park right after each run, exercising the unpark path.
        let pool = ThreadPool::with_spin(3, Duration::ZERO).unwrap();
        for i in 0..200 {
            check_exactly_once(&pool, 7);
            if i % 50 == 0 {
                std::thread::sleep(Duration::from_millis(2));
            }
        }
        // And a default pool after its helpers went to sleep.
        let pool = ThreadPool::new(2).unwrap();
        check_exactly_once(&pool, 100);
        std::thread::sleep(Duration::from_millis(20));
        check_exactly_once(&pool, 100);
    }

    #[test]
    fn run_does_not_allocate_after_warm_up() {
        let pool = ThreadPool::new(2).unwrap();
        let per_worker = [const { AtomicUsize::new(0) }; 2];
        let sink = AtomicUsize::new(0);
        let task = |part: usize, worker: usize| {
            // Mark every thread that runs a part, so its allocations count from now on.
            COUNT_HERE.with(|c| c.set(true));
            per_worker[worker].fetch_add(1, Ordering::Relaxed);
            let mut x = part;
            for _ in 0..500 {
                x = std::hint::black_box(x.wrapping_mul(31).wrapping_add(7));
            }
            sink.fetch_add(x, Ordering::Relaxed);
        };
        COUNT_HERE.with(|c| c.set(true));
        // Warm-up until the helper has run a part (and so is marked).
        let deadline = Instant::now() + Duration::from_secs(5);
        while per_worker[1].load(Ordering::Relaxed) == 0 && Instant::now() < deadline {
            pool.run(64, &task);
        }
        assert!(per_worker[1].load(Ordering::Relaxed) > 0, "the helper never ran a part");
        let before = per_worker[1].load(Ordering::Relaxed);

        ALLOCATIONS.store(0, Ordering::SeqCst);
        COUNTING.store(true, Ordering::SeqCst);
        for i in 0..LONG_RUNS.min(1000) {
            pool.run(2 + i % 16, &task);
        }
        COUNTING.store(false, Ordering::SeqCst);
        COUNT_HERE.with(|c| c.set(false));
        assert_eq!(ALLOCATIONS.load(Ordering::SeqCst), 0, "run allocated");
        // Not required for the property, but shows the helper took part in the counted runs.
        eprintln!(
            "helper ran {} parts in the counted runs",
            per_worker[1].load(Ordering::Relaxed) - before
        );
    }

    #[test]
    fn panic_on_a_helper_reaches_the_caller_and_the_pool_stays_usable() {
        let pool = ThreadPool::new(2).unwrap();
        let parts = 8;
        let hits: Vec<AtomicUsize> = (0..parts).map(|_| AtomicUsize::new(0)).collect();
        let helper_ran = AtomicBool::new(false);
        let result = panic::catch_unwind(AssertUnwindSafe(|| {
            pool.run(parts, &|part, worker| {
                hits[part].fetch_add(1, Ordering::SeqCst);
                if worker == 1 {
                    helper_ran.store(true, Ordering::SeqCst);
                    panic!("boom on the helper");
                }
                // Worker 0 holds on to its first part until the helper has run one, so the
                // panic does happen on the helper thread.
                let deadline = Instant::now() + Duration::from_secs(5);
                while !helper_ran.load(Ordering::SeqCst) && Instant::now() < deadline {
                    std::thread::yield_now();
                }
            });
        }));
        assert!(helper_ran.load(Ordering::SeqCst), "the helper never ran a part");
        let payload = result.expect_err("the helper's panic did not reach the caller");
        assert_eq!(payload.downcast_ref::<&str>(), Some(&"boom on the helper"));
        // Every part was still called exactly once.
        assert!(hits.iter().all(|h| h.load(Ordering::SeqCst) == 1));
        // The pool still works.
        for parts in [1, 3, 100] {
            check_exactly_once(&pool, parts);
        }
    }

    #[test]
    fn panic_on_the_caller_is_propagated_after_all_parts() {
        let pool = ThreadPool::new(3).unwrap();
        let hits: Vec<AtomicUsize> = (0..50).map(|_| AtomicUsize::new(0)).collect();
        let result = panic::catch_unwind(AssertUnwindSafe(|| {
            pool.run(50, &|part, _| {
                hits[part].fetch_add(1, Ordering::SeqCst);
                if part % 10 == 3 {
                    panic!("part {part}");
                }
            });
        }));
        let payload = result.expect_err("no panic reached the caller");
        let message = payload.downcast_ref::<String>().expect("a formatted panic message");
        assert!(message.starts_with("part "), "{message}");
        assert!(hits.iter().all(|h| h.load(Ordering::SeqCst) == 1));
        check_exactly_once(&pool, 100);
        // The single-part (inline) path propagates as well and leaves the pool usable.
        assert!(panic::catch_unwind(AssertUnwindSafe(|| pool.run(1, &|_, _| panic!("inline")))).is_err());
        check_exactly_once(&pool, 100);
    }

    #[test]
    fn reentrant_run_panics_instead_of_deadlocking() {
        let pool = ThreadPool::new(2).unwrap();
        let result = panic::catch_unwind(AssertUnwindSafe(|| {
            pool.run(4, &|_, _| pool.run(2, &|_, _| {}));
        }));
        assert!(result.is_err());
        check_exactly_once(&pool, 10);
        // A task may still use a different pool.
        let inner = ThreadPool::new(2).unwrap();
        let count = AtomicUsize::new(0);
        pool.run(4, &|_, _| {
            inner.run(3, &|_, _| {
                count.fetch_add(1, Ordering::Relaxed);
            })
        });
        assert_eq!(count.into_inner(), 12);
    }

    #[test]
    fn concurrent_callers_are_serialized() {
        let pool = Arc::new(ThreadPool::new(2).unwrap());
        let busy = Arc::new([const { AtomicBool::new(false) }; 2]);
        let barrier = Arc::new(Barrier::new(2));
        let callers: Vec<_> = (0..2)
            .map(|_| {
                let (pool, busy, barrier) = (Arc::clone(&pool), Arc::clone(&busy), Arc::clone(&barrier));
                std::thread::spawn(move || {
                    barrier.wait();
                    for _ in 0..200 {
                        let hits = [const { AtomicUsize::new(0) }; 5];
                        pool.run(5, &|part, worker| {
                            assert!(!busy[worker].swap(true, Ordering::SeqCst), "worker {worker} shared");
                            hits[part].fetch_add(1, Ordering::Relaxed);
                            std::hint::spin_loop();
                            busy[worker].store(false, Ordering::SeqCst);
                        });
                        assert!(hits.iter().all(|h| h.load(Ordering::Relaxed) == 1));
                    }
                })
            })
            .collect();
        for caller in callers {
            caller.join().unwrap();
        }
    }

    #[test]
    fn drop_joins_the_helpers() {
        // Right after creation (helpers may not have started yet).
        drop(ThreadPool::new(3).unwrap());
        // Right after a run (helpers spinning).
        let pool = ThreadPool::new(3).unwrap();
        check_exactly_once(&pool, 10);
        drop(pool);
        // With parked helpers.
        let pool = ThreadPool::with_spin(3, Duration::ZERO).unwrap();
        check_exactly_once(&pool, 10);
        std::thread::sleep(Duration::from_millis(5));
        drop(pool);
        // Pools of one worker spawn nothing and drop at once.
        drop(ThreadPool::new(1).unwrap());
    }
}
