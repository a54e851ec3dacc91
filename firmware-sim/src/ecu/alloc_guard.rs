//! The allocation guard: a counting global allocator that notices any heap allocation made on an
//! ECU thread after boot.
//!
//! Firmware has no heap once it runs, so the simulation must not lean on one either. The binary
//! installs [`CountingAlloc`] as its `#[global_allocator]`; a thread becomes an "ECU thread" by
//! [`Guard::enter`], and from [`Guard::arm`] on every allocation such a thread makes is counted in
//! that guard. [`Guard::check`] turns a non-zero count into [`AllocationsAfterBoot`].
//!
//! The counters live in a leaked `'static` guard and each thread points at its own guard, so
//! several simulations in one process (the test harness) never count each other's allocations,
//! and a pool thread that outlives its simulation never points at freed memory.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// A `System` allocator that counts allocations made on guarded threads (see the module docs).
pub struct CountingAlloc;

std::thread_local! {
    /// The guard of this thread, null when the thread is not an ECU thread. Const-initialised
    /// and without a destructor, so reading it from the allocator never allocates.
    static GUARD: Cell<*const Guard> = const { Cell::new(core::ptr::null()) };
}

/// Records one allocation of `size` bytes against this thread's guard, if it has an armed one.
fn record(size: usize) {
    // `try_with`: during thread teardown the slot may be gone; such allocations are not the ECU's.
    let guard = GUARD.try_with(Cell::get).unwrap_or(core::ptr::null());
    if guard.is_null() {
        return;
    }
    // SAFETY: guards are leaked (`Guard::new` returns `&'static`), so the pointer stays valid for
    // the rest of the process.
    let guard = unsafe { &*guard };
    if guard.armed.load(Ordering::Relaxed) {
        guard.allocations.fetch_add(1, Ordering::Relaxed);
        guard.bytes.fetch_add(size as u64, Ordering::Relaxed);
    }
}

// SAFETY: every method forwards to `System` unchanged; the bookkeeping in `record` neither
// allocates nor touches the returned memory.
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        record(layout.size());
        // SAFETY: forwarded with the caller's contract.
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        record(layout.size());
        // SAFETY: forwarded with the caller's contract.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        record(new_size);
        // SAFETY: forwarded with the caller's contract.
        unsafe { System.realloc(ptr, layout, new_size) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded with the caller's contract.
        unsafe { System.dealloc(ptr, layout) }
    }
}

/// The allocation counters of one simulation.
#[derive(Debug, Default)]
pub struct Guard {
    armed: AtomicBool,
    allocations: AtomicU64,
    bytes: AtomicU64,
}

/// Allocations an ECU thread made after boot (the run fails with this).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AllocationsAfterBoot {
    /// Number of allocations (including reallocations).
    pub allocations: u64,
    /// Bytes they asked for.
    pub bytes: u64,
}

impl std::fmt::Display for AllocationsAfterBoot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} heap allocation(s) ({} bytes) on ECU threads after boot: the ECU loop must only use what \
             boot allocated",
            self.allocations, self.bytes
        )
    }
}

impl std::error::Error for AllocationsAfterBoot {}

impl Guard {
    /// A new, disarmed guard, leaked so that threads may point at it for the rest of the process.
    pub fn new() -> &'static Guard {
        Box::leak(Box::default())
    }

    /// Makes the calling thread an ECU thread of this guard (until [`Guard::leave`]).
    pub fn enter(&'static self) {
        GUARD.with(|g| g.set(self));
    }

    /// The calling thread is no ECU thread any more (of any guard).
    pub fn leave() {
        GUARD.with(|g| g.set(core::ptr::null()));
    }

    /// Counting starts: boot is over.
    pub fn arm(&self) {
        self.armed.store(true, Ordering::SeqCst);
    }

    /// Counting stops (the loop is over; what follows is report writing).
    pub fn disarm(&self) {
        self.armed.store(false, Ordering::SeqCst);
    }

    /// What was counted so far.
    pub fn counted(&self) -> AllocationsAfterBoot {
        AllocationsAfterBoot {
            allocations: self.allocations.load(Ordering::SeqCst),
            bytes: self.bytes.load(Ordering::SeqCst),
        }
    }

    /// `Err` when anything was counted.
    pub fn check(&self) -> Result<(), AllocationsAfterBoot> {
        let c = self.counted();
        if c.allocations == 0 {
            Ok(())
        } else {
            Err(c)
        }
    }

    /// Whether [`CountingAlloc`] is this process's global allocator: one probe allocation on the
    /// calling thread against a throw-away guard (the thread's own guard is restored).
    pub fn installed() -> bool {
        let probe = Guard::new();
        probe.arm();
        let previous = GUARD.with(|g| g.replace(probe));
        drop(std::hint::black_box(Box::new(std::hint::black_box(0u64))));
        GUARD.with(|g| g.set(previous));
        probe.counted().allocations > 0
    }
}
