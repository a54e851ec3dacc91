//! The two bare cores as a [`Workers`] set: core 0 (the caller) is worker 0, core 1 (started with
//! PSCI `CPU_ON`) is worker 1. No OS, no heap, no locks: one job slot and two counters.
//!
//! # Protocol
//!
//! Shared state (statics):
//! - `JOB`: the erased task pointer and the part count of the job in flight; written by core 0
//!   only, and only while no job is in flight.
//! - `POSTED`: the generation of the last job core 0 published (written by core 0 only).
//! - `DONE`: the generation of the last job core 1 finished (written by core 1 only).
//! - `READY`: set once by core 1 when it enters its loop.
//!
//! A [`BareCores::run`] with two workers writes `JOB`, stores `POSTED = g` with **Release**,
//! signals an event (`sev`), runs its parts, then waits (`wfe`) until it loads `DONE == g` with
//! **Acquire**. Core 1 waits (`wfe`) until it loads `POSTED != seen` with **Acquire**, reads
//! `JOB`, runs its parts, stores `DONE = g` with **Release** and signals an event.
//!
//! # Memory ordering
//!
//! - Core 0's writes of `JOB` (and of every input tensor written before the op) happen before
//!   its Release store of `POSTED = g`; core 1's Acquire load that reads `g` synchronizes with
//!   it, so core 1 sees the job and the inputs.
//! - Core 1's reads of `JOB` and its writes of its parts' outputs happen before its Release store
//!   of `DONE = g`; core 0's Acquire load that reads `g` synchronizes with it, so when `run`
//!   returns core 0 sees every output, and core 1 no longer touches `JOB` or the task (so the
//!   task may die and `JOB` may be rewritten).
//! - Only one job is in flight (core 0 publishes `g + 1` only after reading `DONE == g`), so
//!   core 1 never misses a generation and the counters only need loads and stores (`ldar` /
//!   `stlr`): no read-modify-write, no exclusives, which also holds on memory without a
//!   coherent exclusive monitor.
//! - `wfe`/`sev` are only a hint: every wait re-checks its counter, and an event sent between a
//!   check and the `wfe` is latched in the event register, so no wake-up is lost (and under
//!   qemu's round-robin `-icount` mode `wfe` hands the emulated CPU to the other core).
//!
//! # Determinism
//!
//! Parts are not claimed dynamically: worker `w` of `n` runs parts `w, w + n, w + 2n, …` in
//! order. The engine's output bytes depend only on the part, never on the worker, so the bytes
//! are the same as on the host (and as with one worker); fixing the assignment also makes the
//! emulated tick counts repeatable.

use core::arch::asm;
use core::cell::UnsafeCell;
use core::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};

use ctadepth_runtime::workers::Workers;

/// The task type with its lifetime erased.
type ErasedTask = *const (dyn Fn(usize, usize) + Sync + 'static);

/// The job in flight.
struct Job {
    /// The task of the job in flight, `None` between jobs.
    task: Option<ErasedTask>,
    /// Its number of parts.
    parts: usize,
}

/// `JOB` in a cell shared by the two cores.
struct JobCell(UnsafeCell<Job>);

// SAFETY: `JOB` is written only by core 0 while no job is in flight (core 1 idle: `DONE ==
// POSTED`, read with Acquire) and read only by core 1 between its Acquire load of a new
// `POSTED` and its Release store of `DONE` (see the module documentation), so accesses never
// race. The task it points to is `Sync`, so calling it from both cores at once is allowed.
unsafe impl Sync for JobCell {}

/// The job slot.
static JOB: JobCell = JobCell(UnsafeCell::new(Job { task: None, parts: 0 }));
/// Generation of the last published job (core 0 writes).
static POSTED: AtomicU32 = AtomicU32::new(0);
/// Generation of the last finished job (core 1 writes).
static DONE: AtomicU32 = AtomicU32::new(0);
/// Core 1 is in its worker loop.
static READY: AtomicBool = AtomicBool::new(false);
/// `wfe` wake-ups of core 0 waiting for core 1 (written by core 0 only).
static WAITS0: AtomicU64 = AtomicU64::new(0);
/// `wfe` wake-ups of core 1 waiting for a job (written by core 1 only).
static WAITS1: AtomicU64 = AtomicU64::new(0);

/// Virtual-counter ticks core 0 spent running parts of jobs (written by core 0 only).
static BUSY0: AtomicU64 = AtomicU64::new(0);
/// Virtual-counter ticks core 1 spent running parts of jobs (written by core 1 only).
static BUSY1: AtomicU64 = AtomicU64::new(0);

/// Adds the ticks since `t0` to a counter only this core writes.
#[inline(always)]
fn add_since(counter: &AtomicU64, t0: u64) {
    let t = ticks().wrapping_sub(t0);
    counter.store(counter.load(Ordering::Relaxed).wrapping_add(t), Ordering::Relaxed);
}

/// Counts of the cores' waits and work so far (for the report: how the time was shared).
#[derive(Debug, Clone, Copy)]
pub struct Waits {
    /// Jobs published to core 1.
    pub jobs: u64,
    /// Times core 0 woke from `wfe` waiting for core 1.
    pub core0: u64,
    /// Times core 1 woke from `wfe` waiting for a job.
    pub core1: u64,
    /// Ticks each core spent inside the engine's tasks (parts of ops).
    pub busy: [u64; 2],
}

/// The wait counters now (core 1's may be a little behind: Relaxed).
pub fn waits() -> Waits {
    Waits {
        jobs: POSTED.load(Ordering::Relaxed) as u64,
        core0: WAITS0.load(Ordering::Relaxed),
        core1: WAITS1.load(Ordering::Relaxed),
        busy: [BUSY0.load(Ordering::Relaxed), BUSY1.load(Ordering::Relaxed)],
    }
}

/// Adds one to a counter only this core writes (a load and a store: no read-modify-write).
#[inline(always)]
fn bump(counter: &AtomicU64) {
    counter.store(counter.load(Ordering::Relaxed).wrapping_add(1), Ordering::Relaxed);
}

/// Sends an event to the other core (wakes its `wfe`).
#[inline(always)]
fn sev() {
    // SAFETY: `sev` only sets the event register of every core; no memory, no stack.
    unsafe { asm!("sev", options(nomem, nostack, preserves_flags)) };
}

/// Waits for an event (or returns at once if one is latched).
#[inline(always)]
fn wfe() {
    // SAFETY: `wfe` only waits; no memory, no stack.
    unsafe { asm!("wfe", options(nomem, nostack, preserves_flags)) };
}

/// `MPIDR_EL1.Aff0`: the core number on `virt`.
pub fn core_id() -> u64 {
    let mpidr: u64;
    // SAFETY: reading MPIDR_EL1 at EL1 has no side effect.
    unsafe { asm!("mrs {}, mpidr_el1", out(reg) mpidr, options(nomem, nostack, preserves_flags)) };
    mpidr & 0xff
}

/// The virtual counter `CNTVCT_EL0` (after an `isb`, so it is not read early).
pub fn ticks() -> u64 {
    let t: u64;
    // SAFETY: reading the virtual counter at EL1 has no side effect.
    unsafe { asm!("isb", "mrs {}, cntvct_el0", out(reg) t, options(nomem, nostack, preserves_flags)) };
    t
}

/// The counter frequency `CNTFRQ_EL0` in Hz.
pub fn tick_hz() -> u64 {
    let f: u64;
    // SAFETY: reading CNTFRQ_EL0 has no side effect.
    unsafe { asm!("mrs {}, cntfrq_el0", out(reg) f, options(nomem, nostack, preserves_flags)) };
    f
}

/// PSCI `CPU_ON` over `hvc` (SMCCC): starts core `mpidr` at `entry` (EL1, MMU off) with
/// `x0 = context`. Returns the PSCI status (0 = success).
///
/// # Safety
/// `entry` must be code that can run as the first instructions of a core with `x0 = context`
/// (here `_secondary_start`, with `context` the top of a stack no one else uses).
unsafe fn psci_cpu_on(mpidr: u64, entry: u64, context: u64) -> i64 {
    let ret: i64;
    // SAFETY: the caller guarantees entry/context; the SMCCC call returns in x0 and may clobber
    // x1-x17 (SMCCC 1.0), all declared.
    unsafe {
        asm!(
            "hvc #0",
            inout("x0") 0xC400_0003u64 => ret,
            inout("x1") mpidr => _,
            inout("x2") entry => _,
            inout("x3") context => _,
            out("x4") _, out("x5") _, out("x6") _, out("x7") _,
            out("x8") _, out("x9") _, out("x10") _, out("x11") _,
            out("x12") _, out("x13") _, out("x14") _, out("x15") _,
            out("x16") _, out("x17") _,
            options(nostack)
        );
    }
    ret
}

extern "C" {
    /// Core 1's entry (boot.rs).
    fn _secondary_start();
    /// Top of core 1's stack (link.ld).
    static __stack1_top: u8;
}

/// Why core 1 did not come up.
#[derive(Debug, Clone, Copy)]
pub enum StartError {
    /// PSCI `CPU_ON` returned this status.
    Psci(i64),
    /// `CPU_ON` succeeded but core 1 did not reach its loop within this many ticks.
    Timeout(u64),
}

/// Starts core 1 and waits until it is in its worker loop; returns the ticks it took.
/// Call once, from core 0.
pub fn start_core1() -> Result<u64, StartError> {
    let t0 = ticks();
    let entry = _secondary_start as *const () as usize as u64;
    let stack = core::ptr::addr_of!(__stack1_top) as usize as u64;
    // SAFETY: `_secondary_start` is written to be a core's first code with x0 = its stack top,
    // and core 1's stack (link.ld) is used by no one else.
    let status = unsafe { psci_cpu_on(1, entry, stack) };
    if status != 0 {
        return Err(StartError::Psci(status));
    }
    let limit = tick_hz(); // one (virtual) second
    while !READY.load(Ordering::Acquire) {
        if ticks() - t0 > limit {
            return Err(StartError::Timeout(limit));
        }
        wfe();
    }
    Ok(ticks() - t0)
}

/// Rust entry of core 1 (from `_secondary_start`): the worker loop, never returns.
#[no_mangle]
extern "C" fn firmware_secondary_main() -> ! {
    let mut seen = POSTED.load(Ordering::Acquire);
    READY.store(true, Ordering::Release);
    sev();
    loop {
        let g = POSTED.load(Ordering::Acquire);
        if g == seen {
            wfe();
            bump(&WAITS1);
            continue;
        }
        // SAFETY: the Acquire load of a new `POSTED` synchronizes with core 0's Release store
        // after it wrote `JOB`; core 0 does not write `JOB` again before our `DONE = g` (module
        // documentation), so this read does not race.
        let (task, parts) = unsafe {
            let job = &*JOB.0.get();
            (job.task, job.parts)
        };
        if let Some(task) = task {
            // SAFETY: the pointer was made from the `&dyn Fn` of the `run` in progress on core 0,
            // which does not return before it reads our `DONE = g`, so the closure is alive.
            let task = unsafe { &*task };
            let t0 = ticks();
            let mut part = 1;
            while part < parts {
                task(part, 1);
                part += 2;
            }
            add_since(&BUSY1, t0);
        }
        seen = g;
        DONE.store(g, Ordering::Release);
        sev();
    }
}

/// One or both bare cores as workers; see the module documentation.
#[derive(Debug)]
pub struct BareCores {
    /// 1 (core 0 alone) or 2 (core 0 and core 1).
    count: usize,
}

impl BareCores {
    /// Core 0 alone.
    pub const fn one() -> Self {
        Self { count: 1 }
    }

    /// Core 0 and core 1; `None` unless [`start_core1`] succeeded.
    pub fn two() -> Option<Self> {
        READY.load(Ordering::Acquire).then_some(Self { count: 2 })
    }
}

impl Workers for BareCores {
    fn count(&self) -> usize {
        self.count
    }

    fn run(&self, parts: usize, task: &(dyn Fn(usize, usize) + Sync)) {
        if self.count == 1 || parts <= 1 {
            let t0 = ticks();
            for part in 0..parts {
                task(part, 0);
            }
            add_since(&BUSY0, t0);
            return;
        }
        // Only core 0 publishes jobs (a `BareCores` run from core 1, i.e. from inside a task,
        // would wait for itself).
        assert!(core_id() == 0, "BareCores::run called on core {}", core_id());

        // SAFETY: only the lifetime bound of the trait object changes (same layout). Core 1
        // uses the pointer only until it stores `DONE = g`, and we wait for that before
        // returning; nothing in between can unwind (panic = abort).
        let erased: ErasedTask = unsafe {
            core::mem::transmute::<*const (dyn Fn(usize, usize) + Sync + '_), ErasedTask>(
                task as *const (dyn Fn(usize, usize) + Sync + '_),
            )
        };
        let g = POSTED.load(Ordering::Relaxed).wrapping_add(1);
        // SAFETY: no job is in flight (the previous `run` read `DONE == POSTED` with Acquire
        // before returning), so core 1 does not read `JOB` now.
        unsafe {
            *JOB.0.get() = Job {
                task: Some(erased),
                parts,
            };
        }
        POSTED.store(g, Ordering::Release);
        sev();

        let t0 = ticks();
        let mut part = 0;
        while part < parts {
            task(part, 0);
            part += 2;
        }
        add_since(&BUSY0, t0);

        while DONE.load(Ordering::Acquire) != g {
            wfe();
            bump(&WAITS0);
        }
        // SAFETY: core 1 finished job `g` (Acquire above) and reads `JOB` only after a new
        // `POSTED`; dropping the pointer here ends every use of `task` before we return.
        unsafe {
            (*JOB.0.get()).task = None;
        }
    }
}
