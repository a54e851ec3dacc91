//! The first bare-metal firmware image of ctadepth, for qemu `virt` with two Cortex-A cores.
//!
//! Boots (see [`boot`]), starts core 1 with PSCI, runs the bundled `tiny` exactness fixture
//! (blob, four frames, intrinsics; all linked into the image) once on one core and once on both,
//! prints the FNV-1a 64 hashes of the inverse depth and of the poses, the arena size and the
//! virtual-counter ticks of each run over the PL011 UART, compares the hashes with
//! `tests/fixtures/exact/tiny-hashes.txt` and exits through semihosting: 0 if every hash
//! matches, 1 if one differs, 2 on any other failure, 101 on a panic, 102 on an exception.
#![no_std]
#![no_main]

mod boot;
mod cores;
mod semihosting;
#[macro_use]
mod uart;

use core::cell::UnsafeCell;
use core::panic::PanicInfo;

use ctadepth_runtime::engine::{Engine, Output, RunOptions};
use ctadepth_runtime::kernels::path::{KernelChoice, Kernels};
use ctadepth_runtime::model::Model;
use ctadepth_runtime::workers::Workers;

use cores::BareCores;

/// Build-time facts of the fixture (written by build.rs): arena size, input size, intrinsics.
mod params {
    include!(concat!(env!("OUT_DIR"), "/params.rs"));
}

/// The exactness fixture's blob, 64-aligned in `.rodata`.
static MODEL_BLOB: &[u8] = ctadepth_runtime::aligned_blob!("../../tests/fixtures/exact/tiny.ctd");

/// The committed hashes of the fixture (made on x86-64 by the reference kernels).
static HASHES: &str = include_str!("../../tests/fixtures/exact/tiny-hashes.txt");

/// The fixture frames as u8 HWC (converted by build.rs), by offset.
static FRAMES: [(i32, &[u8]); 4] = [
    (-2, include_bytes!(concat!(env!("OUT_DIR"), "/frame-2.u8"))),
    (-1, include_bytes!(concat!(env!("OUT_DIR"), "/frame-1.u8"))),
    (0, include_bytes!(concat!(env!("OUT_DIR"), "/frame0.u8"))),
    (1, include_bytes!(concat!(env!("OUT_DIR"), "/frame1.u8"))),
];

/// Pixels of the network input.
const PIXELS: usize = params::HEIGHT * params::WIDTH;

/// A static that `firmware_main` borrows mutably exactly once.
struct Once<T>(UnsafeCell<T>);

// SAFETY: only `firmware_main` (core 0, called once) takes a reference to the contents; core 1
// reaches the buffers only through the engine's tasks, whose accesses the engine keeps disjoint.
unsafe impl<T> Sync for Once<T> {}

/// The arena: exactly `Model::arena_bytes` of the fixture, 64-aligned, in `.bss`.
#[repr(C, align(64))]
struct ArenaBuf([u8; params::ARENA_BYTES]);

/// The engine's arena.
static ARENA: Once<ArenaBuf> = Once(UnsafeCell::new(ArenaBuf([0; params::ARENA_BYTES])));
/// Inverse-depth output (`H·W` f32).
static INV: Once<[f32; PIXELS]> = Once(UnsafeCell::new([0.0; PIXELS]));
/// Depth output (`H·W` f32).
static DEPTH: Once<[f32; PIXELS]> = Once(UnsafeCell::new([0.0; PIXELS]));

/// FNV-1a, 64 bits (as `runtime/tests/support/fixture.rs`).
fn fnv1a(h: u64, bytes: &[u8]) -> u64 {
    bytes
        .iter()
        .fold(h, |h, &b| (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3))
}

/// FNV-1a 64 of the little-endian bytes of the f32 bits of `values`.
fn hash_f32s<'a>(values: impl Iterator<Item = &'a f32>) -> u64 {
    values.fold(0xcbf2_9ce4_8422_2325, |h, v| fnv1a(h, &v.to_bits().to_le_bytes()))
}

/// The hash on the line `name <hex>` of `HASHES` (the last such line).
fn expected(name: &str) -> Option<u64> {
    HASHES.lines().rev().find_map(|l| {
        let (key, hex) = l.trim().split_once(' ')?;
        (key == name).then(|| u64::from_str_radix(hex.trim(), 16).ok())?
    })
}

/// Prints `error: …` and exits with code 2.
macro_rules! fail {
    ($($arg:tt)*) => {{
        println!("error: {}", format_args!($($arg)*));
        semihosting::exit(2)
    }};
}

extern "C" {
    static __stack0_bottom: u8;
    static __stack1_bottom: u8;
    static __stack1_top: u8;
    static __image_start: u8;
    static __image_end: u8;
}

/// Pattern painted over unused stack to measure its high-water mark.
const PAINT: u64 = 0x5354_4143_4b21_5354;

/// Paints `[from, to)` (8-aligned addresses) with [`PAINT`].
///
/// # Safety
/// The range must be stack memory that nothing uses now.
unsafe fn paint(from: usize, to: usize) {
    let mut p = from;
    while p < to {
        // SAFETY: the caller guarantees the range is unused, writable memory.
        unsafe { core::ptr::write_volatile(p as *mut u64, PAINT) };
        p += 8;
    }
}

/// Bytes of `[bottom, top)` that were written since [`paint`] (the stack's high-water mark).
///
/// # Safety
/// The range must be readable memory.
unsafe fn used(bottom: usize, top: usize) -> usize {
    let mut p = bottom;
    // SAFETY: the caller guarantees the range is readable.
    while p < top && unsafe { core::ptr::read_volatile(p as *const u64) } == PAINT {
        p += 8;
    }
    top - p
}

/// Address of a linker symbol.
macro_rules! sym {
    ($s:ident) => {
        core::ptr::addr_of!($s) as usize
    };
}

/// Rust entry of core 0 (from `_start`, with FP/SIMD on, vectors in, `.bss` clear, MMU on).
#[no_mangle]
extern "C" fn firmware_main() -> ! {
    let midr: u64;
    // SAFETY: reading MIDR_EL1 has no side effect.
    unsafe { core::arch::asm!("mrs {}, midr_el1", out(reg) midr, options(nomem, nostack)) };
    println!(
        "ctadepth firmware: core 0 at EL1, MIDR {:#010x}, CNTFRQ {} Hz, image {:#x}..{:#x}",
        midr,
        cores::tick_hz(),
        sym!(__image_start),
        sym!(__image_end)
    );

    let model = match Model::parse(MODEL_BLOB) {
        Ok(m) => m,
        Err(e) => fail!("blob: {e}"),
    };
    let header = model.header();
    let (h, w) = model.input_size();
    println!(
        "blob: {} bytes at {:#x}, {} ops, input {}x{}, scratch slots {}",
        MODEL_BLOB.len(),
        MODEL_BLOB.as_ptr() as usize,
        header.op_count,
        h,
        w,
        header.scratch_slots
    );
    if (h, w) != (params::HEIGHT, params::WIDTH) {
        fail!("blob input {h}x{w}, image built for {}x{}", params::HEIGHT, params::WIDTH);
    }
    // SAFETY: the only reference ever taken to the arena and output statics (called once).
    let (arena, inv, depth) = unsafe { (&mut (*ARENA.0.get()).0, &mut *INV.0.get(), &mut *DEPTH.0.get()) };
    println!(
        "arena: needs {} bytes (align {}), static {} bytes at {:#x}",
        model.arena_bytes(),
        model.arena_align(),
        arena.len(),
        arena.as_ptr() as usize
    );
    if model.arena_align() > 64 || model.arena_align() != params::ARENA_ALIGN {
        fail!("the blob wants a {}-aligned arena, the image's is 64-aligned", model.arena_align());
    }
    if arena.len() < model.arena_bytes() {
        fail!("arena too small: the blob needs {} bytes, the image has {}", model.arena_bytes(), arena.len());
    }

    // SAFETY: core 1 is not running yet and its stack is used by no one.
    unsafe { paint(sym!(__stack1_bottom), sym!(__stack1_top)) };
    let sp: usize;
    // SAFETY: reading sp.
    unsafe { core::arch::asm!("mov {}, sp", out(reg) sp, options(nomem, nostack)) };
    // SAFETY: below our stack pointer (less a red zone-free margin) core 0's stack is unused.
    unsafe { paint(sym!(__stack0_bottom), (sp - 256) & !7) };

    match cores::start_core1() {
        Ok(t) => println!("core 1: PSCI CPU_ON ok, in its worker loop after {t} ticks"),
        Err(cores::StartError::Psci(status)) => fail!("core 1: PSCI CPU_ON returned {status}"),
        Err(cores::StartError::Timeout(t)) => fail!("core 1: not in its worker loop after {t} ticks"),
    }
    let Some(two) = BareCores::two() else { fail!("core 1 is not ready") };

    let kernels = match Kernels::select(KernelChoice::Auto) {
        Ok(k) => k,
        Err(e) => fail!("kernels: {e}"),
    };
    println!("kernels: {}", kernels.name());

    let (want_inv, want_poses) = match (expected("inverse_depth"), expected("poses")) {
        (Some(i), Some(p)) => (i, p),
        _ => fail!("tiny-hashes.txt has no inverse_depth/poses lines"),
    };

    let one = BareCores::one();
    let sets: [&dyn Workers; 2] = [&one, &two];
    let mut all_ok = true;
    let mut ticks = [0u64; 2];
    for (i, workers) in sets.into_iter().enumerate() {
        let mut out = Output::new(&mut inv[..], &mut depth[..]);
        let options = RunOptions { kernels, workers };
        let waits0 = cores::waits();
        let t0 = cores::ticks();
        let r = Engine::run_with(&model, &mut arena[..], &FRAMES, params::INTRINSICS, &mut out, &options);
        let t = cores::ticks() - t0;
        let waits = cores::waits();
        if let Err(e) = r {
            fail!("run with {} worker(s): {e}", workers.count());
        }
        ticks[i] = t;
        let poses = hash_f32s(out.poses[..out.pose_count].iter().flatten());
        let inv_hash = hash_f32s(out.inverse_depth.iter());
        let ok = inv_hash == want_inv && poses == want_poses;
        all_ok &= ok;
        println!(
            "run {} worker(s) {}: {} ticks ({} us), {} jobs, wfe wake-ups core 0 {} core 1 {}, inverse_depth {:016x} {}, poses {:016x} {}",
            workers.count(),
            kernels.name(),
            t,
            t * 1_000_000 / cores::tick_hz().max(1),
            waits.jobs - waits0.jobs,
            waits.core0 - waits0.core0,
            waits.core1 - waits0.core1,
            inv_hash,
            if inv_hash == want_inv { "ok" } else { "MISMATCH" },
            poses,
            if poses == want_poses { "ok" } else { "MISMATCH" },
        );
    }
    println!(
        "ticks 1 worker / 2 workers: {} / {} ({}.{:02}x)",
        ticks[0],
        ticks[1],
        ticks[0] / ticks[1].max(1),
        (ticks[0] % ticks[1].max(1)) * 100 / ticks[1].max(1)
    );
    // SAFETY: the stacks are readable memory.
    let (s0, s1) = unsafe {
        (
            used(sym!(__stack0_bottom), sp),
            used(sym!(__stack1_bottom), sym!(__stack1_top)),
        )
    };
    println!("stack high water: core 0 {s0} bytes (below main's frame), core 1 {s1} bytes");
    println!(
        "expected inverse_depth {want_inv:016x}, poses {want_poses:016x}: {}",
        if all_ok { "PASS" } else { "FAIL" }
    );
    semihosting::exit(if all_ok { 0 } else { 1 })
}

/// Names of the 16 exception vector entries.
const VECTOR_NAMES: [&str; 16] = [
    "sync, current EL, SP_EL0",
    "IRQ, current EL, SP_EL0",
    "FIQ, current EL, SP_EL0",
    "SError, current EL, SP_EL0",
    "sync, current EL, SP_ELx",
    "IRQ, current EL, SP_ELx",
    "FIQ, current EL, SP_ELx",
    "SError, current EL, SP_ELx",
    "sync, lower EL, AArch64",
    "IRQ, lower EL, AArch64",
    "FIQ, lower EL, AArch64",
    "SError, lower EL, AArch64",
    "sync, lower EL, AArch32",
    "IRQ, lower EL, AArch32",
    "FIQ, lower EL, AArch32",
    "SError, lower EL, AArch32",
];

/// Every exception vector entry lands here (boot.rs): prints the syndrome and exits with 102.
#[no_mangle]
extern "C" fn firmware_exception(kind: u64, esr: u64, elr: u64, far: u64) -> ! {
    println!(
        "\nexception on core {}: {} (ESR_EL1 {:#x}, class {:#x}), ELR_EL1 {:#x}, FAR_EL1 {:#x}",
        cores::core_id(),
        VECTOR_NAMES.get(kind as usize).copied().unwrap_or("?"),
        esr,
        esr >> 26,
        elr,
        far
    );
    semihosting::exit(102)
}

#[panic_handler]
fn panic(info: &PanicInfo<'_>) -> ! {
    println!("\npanic on core {}: {}", cores::core_id(), info);
    semihosting::exit(101)
}
