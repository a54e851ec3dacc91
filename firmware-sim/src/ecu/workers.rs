//! The ECU's worker cores: the runtime's `ThreadPool` (or `SingleCore` for one worker) behind a
//! [`Workers`] wrapper that pins each worker thread to its own CPU, makes it an ECU thread of the
//! allocation guard, and adds up the time each worker spends inside tasks.

use super::alloc_guard::Guard;
use ctadepth_runtime::workers::{SingleCore, ThreadPool, Workers, WorkersError, MAX_WORKERS};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// How long idle helpers spin before parking: long enough to stay awake across the gaps between
/// the ops of one frame (see `HOST_SPIN` in the converter's host module), short against a frame.
const SPIN: Duration = Duration::from_millis(5);

/// How long boot waits for every helper to take its first task.
const BOOT_WAIT: Duration = Duration::from_secs(2);

/// Source of [`EcuWorkers`] ids (0 is "none").
static NEXT_ID: AtomicUsize = AtomicUsize::new(1);

std::thread_local! {
    /// Id of the [`EcuWorkers`] whose worker this thread has become (0: none yet).
    static ENTERED: Cell<usize> = const { Cell::new(0) };
}

/// Where the worker threads landed.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Pinning {
    /// Worker `i` runs on CPU `cpus[i]`.
    Pinned {
        /// CPU of each worker.
        cpus: Vec<usize>,
    },
    /// The threads float (the reason: no `sched_setaffinity`, or the call failed).
    Floating(String),
}

/// The worker set of the ECU.
pub struct EcuWorkers {
    id: usize,
    pool: Option<ThreadPool>,
    count: usize,
    guard: &'static Guard,
    allowed: Option<Vec<usize>>,
    cpus: Option<Vec<usize>>,
    pin_failed: AtomicBool,
    entered: AtomicUsize,
    busy_ns: [AtomicU64; MAX_WORKERS],
}

impl EcuWorkers {
    /// `count` workers (1: the calling thread only), ECU threads of `guard`. The calling thread is
    /// worker 0; it is pinned and entered here, the helpers on their first task (see
    /// [`EcuWorkers::wait_ready`]).
    pub fn new(count: usize, guard: &'static Guard) -> Result<Self, WorkersError> {
        let pool = if count > 1 {
            Some(ThreadPool::with_spin(count, SPIN)?)
        } else if count == 1 {
            None
        } else {
            return Err(WorkersError::BadCount { requested: count });
        };
        let allowed = allowed_cpus();
        let cpus = allowed
            .as_ref()
            .map(|all| (0..count).map(|w| all[w % all.len()]).collect());
        let workers = EcuWorkers {
            id: NEXT_ID.fetch_add(1, Ordering::Relaxed),
            allowed,
            pool,
            count,
            guard,
            cpus,
            pin_failed: AtomicBool::new(false),
            entered: AtomicUsize::new(0),
            busy_ns: [const { AtomicU64::new(0) }; MAX_WORKERS],
        };
        Ok(workers)
    }

    /// Makes the calling thread worker `worker` once: pins it and enters the guard.
    fn enter(&self, worker: usize) {
        if ENTERED.with(Cell::get) == self.id {
            return;
        }
        ENTERED.with(|e| e.set(self.id));
        if let Some(cpus) = &self.cpus {
            if !pin_current_thread(cpus[worker]) {
                self.pin_failed.store(true, Ordering::Relaxed);
            }
        }
        self.guard.enter();
        self.entered.fetch_add(1, Ordering::SeqCst);
    }

    /// Boot: enters the calling thread as worker 0, then runs one task per worker that waits until
    /// every worker has entered, so the helpers are pinned and guarded before the loop. Returns
    /// how many workers entered (all of them unless a helper did not wake within two seconds).
    pub fn wait_ready(&self) -> usize {
        self.enter(0);
        let start = Instant::now();
        let task = |_part: usize, worker: usize| {
            self.enter(worker);
            while self.entered.load(Ordering::SeqCst) < self.count && start.elapsed() < BOOT_WAIT {
                std::hint::spin_loop();
            }
        };
        match &self.pool {
            Some(pool) => pool.run(self.count, &task),
            None => SingleCore.run(1, &task),
        }
        self.entered.load(Ordering::SeqCst)
    }

    /// Where the workers run.
    pub fn pinning(&self) -> Pinning {
        match &self.cpus {
            Some(_) if self.pin_failed.load(Ordering::Relaxed) => Pinning::Floating("sched_setaffinity refused".into()),
            Some(cpus) => Pinning::Pinned { cpus: cpus.clone() },
            None => Pinning::Floating("no CPU affinity on this platform".into()),
        }
    }

    /// Nanoseconds each worker spent inside tasks so far.
    pub fn busy_ns(&self) -> Vec<u64> {
        self.busy_ns[..self.count]
            .iter()
            .map(|b| b.load(Ordering::Relaxed))
            .collect()
    }

    /// Gives the calling thread (worker 0) its original CPU set back, once the loop is over.
    pub fn unpin_caller(&self) {
        if let Some(all) = &self.allowed {
            set_affinity(all);
        }
    }

    /// Zeroes the busy counters (the boot wait is not work).
    pub fn reset_busy(&self) {
        for b in &self.busy_ns {
            b.store(0, Ordering::Relaxed);
        }
    }
}

impl Workers for EcuWorkers {
    fn count(&self) -> usize {
        self.count
    }

    fn run(&self, parts: usize, task: &(dyn Fn(usize, usize) + Sync)) {
        let timed = |part: usize, worker: usize| {
            self.enter(worker);
            let t = Instant::now();
            task(part, worker);
            self.busy_ns[worker].fetch_add(t.elapsed().as_nanos() as u64, Ordering::Relaxed);
        };
        match &self.pool {
            Some(pool) => pool.run(parts, &timed),
            None => SingleCore.run(parts, &timed),
        }
    }
}

/// The CPUs this process may run on, in order.
#[cfg(target_os = "linux")]
fn allowed_cpus() -> Option<Vec<usize>> {
    // SAFETY: `set` is a plain bitmask the kernel fills; zeroed is a valid empty set.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    // SAFETY: pid 0 is the calling thread; the size is the set's.
    let rc = unsafe { libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) };
    if rc != 0 {
        return None;
    }
    let max = 8 * std::mem::size_of::<libc::cpu_set_t>();
    // SAFETY: `i` is below the set's capacity.
    let cpus: Vec<usize> = (0..max).filter(|&i| unsafe { libc::CPU_ISSET(i, &set) }).collect();
    (!cpus.is_empty()).then_some(cpus)
}

#[cfg(not(target_os = "linux"))]
fn allowed_cpus() -> Option<Vec<usize>> {
    None
}

/// Pins the calling thread to `cpu`; false when the kernel refuses.
fn pin_current_thread(cpu: usize) -> bool {
    set_affinity(&[cpu])
}

/// Lets the calling thread run on `cpus` only; false when the kernel refuses.
#[cfg(target_os = "linux")]
fn set_affinity(cpus: &[usize]) -> bool {
    // SAFETY: as in `allowed_cpus`; the CPUs came from that set, so they are below its capacity.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for &cpu in cpus {
            libc::CPU_SET(cpu, &mut set);
        }
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0
    }
}

#[cfg(not(target_os = "linux"))]
fn set_affinity(_cpus: &[usize]) -> bool {
    false
}
