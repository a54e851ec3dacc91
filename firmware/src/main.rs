//! The first bare-metal firmware image of ctadepth, for qemu `virt` with two Cortex-A cores.
//!
//! Boots (see [`boot`]), starts core 1 with PSCI and streams the camera-stream fixture (the
//! bundled `tiny` blob, six camera frames of the test sequence and their intrinsics, all linked
//! into the image) through the runtime's [`Stream`]: each camera frame's encoder once into the
//! cache ring, then the per-reference part for every reference frame whose neighbours are cached;
//! once on one core and once on both. Over the PL011 UART it prints, per camera frame, the
//! virtual-counter ticks of the encoder and of the per-reference part, each core's busy ticks and
//! the FNV-1a 64 hashes of the inverse depth, depth and poses; compares the hashes with
//! `tests/fixtures/stream/hashes.txt` (full runs of the host engine on the same blob and frames)
//! and exits through semihosting: 0 if every hash matches, 1 if one differs, 2 on any other
//! failure, 101 on a panic, 102 on an exception.
#![no_std]
#![no_main]

mod boot;
mod cores;
mod semihosting;
#[macro_use]
mod uart;

use core::cell::UnsafeCell;
use core::panic::PanicInfo;

use ctadepth_runtime::engine::{Output, RunOptions};
use ctadepth_runtime::kernels::path::{KernelChoice, Kernels};
use ctadepth_runtime::model::Model;
use ctadepth_runtime::scrub::Scrubber;
use ctadepth_runtime::stream::Stream;
use ctadepth_runtime::workers::Workers;

use cores::BareCores;

/// Build-time facts of the fixture (written by build.rs): arena size, input size, intrinsics.
mod params {
    include!(concat!(env!("OUT_DIR"), "/params.rs"));
}

/// The exactness fixture's blob, 64-aligned in `.rodata`.
static MODEL_BLOB: &[u8] = ctadepth_runtime::aligned_blob!("../../tests/fixtures/exact/tiny.ctd");

/// The committed hashes of the stream's reference frames (full runs of the host engine).
static HASHES: &str = include_str!("../../tests/fixtures/stream/hashes.txt");

/// The camera frames, u8 RGB HWC at the network size, one after the other.
static CAMERA: &[u8] = include_bytes!("../../tests/fixtures/stream/frames.u8");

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

/// Expected hashes of one reference frame: inverse depth, depth, poses.
#[derive(Clone, Copy, PartialEq, Eq)]
struct Hashes {
    inverse_depth: u64,
    depth: u64,
    poses: u64,
}

/// The line `reference <r> inverse_depth <hex> depth <hex> poses <hex>` of `HASHES`.
fn expected(reference: u64) -> Option<Hashes> {
    HASHES.lines().find_map(|l| {
        let mut f = l.split_whitespace();
        if f.next()? != "reference" || f.next()?.parse::<u64>().ok()? != reference {
            return None;
        }
        let mut field = |name: &str| -> Option<u64> {
            (f.next()? == name).then_some(())?;
            u64::from_str_radix(f.next()?, 16).ok()
        };
        Some(Hashes {
            inverse_depth: field("inverse_depth")?,
            depth: field("depth")?,
            poses: field("poses")?,
        })
    })
}

/// Ticks each core was busy between two snapshots: with one worker the engine runs every op on
/// core 0 without publishing jobs, so core 0 was busy for the whole `elapsed`.
fn busy(workers: usize, before: &cores::Waits, after: &cores::Waits, elapsed: u64) -> [u64; 2] {
    if workers == 1 {
        [elapsed, 0]
    } else {
        [after.busy[0] - before.busy[0], after.busy[1] - before.busy[1]]
    }
}

/// `ok` or `MISMATCH`.
fn verdict(ok: bool) -> &'static str {
    if ok {
        "ok"
    } else {
        "MISMATCH"
    }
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

    let references = HASHES.lines().filter(|l| l.starts_with("reference ")).count();
    let frame_bytes = PIXELS * 3;
    println!(
        "stream: {} camera frames, {} reference frames expected, cache {} bytes",
        params::CAMERA_FRAMES,
        references,
        model.stream_plan().map_or(0, |p| p.cache_bytes())
    );
    // Weight scrubbing: one slice of the blob's CRC re-checked after every camera frame.
    let mut scrubber = match Scrubber::new(&model, SCRUB_SLICES) {
        Ok(s) => s,
        Err(e) => fail!("scrub: {e}"),
    };
    let mut scrub_ticks = (0u64, 0u64, 0u64); // total, largest, steps
    let one = BareCores::one();
    let sets: [&dyn Workers; 2] = [&one, &two];
    let mut all_ok = true;
    // Per worker set: total encoder ticks, total per-reference ticks, references checked.
    let mut totals = [(0u64, 0u64, 0usize); 2];
    for (set, workers) in sets.into_iter().enumerate() {
        let n = workers.count();
        let options = RunOptions { kernels, workers };
        let mut stream = match Stream::new(&model) {
            Ok(s) => s,
            Err(e) => fail!("stream: {e}"),
        };
        for i in 0..params::CAMERA_FRAMES {
            let frame = &CAMERA[i * frame_bytes..(i + 1) * frame_bytes];
            let w0 = cores::waits();
            let t0 = cores::ticks();
            if let Err(e) = stream.encode_frame(&model, &mut arena[..], frame, &options) {
                fail!("{n} worker(s): encoder of frame {i}: {e}");
            }
            let t_enc = cores::ticks() - t0;
            totals[set].0 += t_enc;
            let Some(r) = stream.ready_reference() else {
                let w1 = cores::waits();
                let busy = busy(n, &w0, &w1, t_enc);
                println!(
                    "{n} worker(s) frame {i}: encoder {t_enc} ticks (busy core 0 {} core 1 {}); no reference yet",
                    busy[0], busy[1]
                );
                scrub_step(&mut scrubber, &mut scrub_ticks);
                continue;
            };
            let mut out = Output::new(&mut inv[..], &mut depth[..]);
            let t1 = cores::ticks();
            if let Err(e) = stream.run_reference(&model, &mut arena[..], r, params::INTRINSICS, &mut out, &options) {
                fail!("{n} worker(s): reference {r}: {e}");
            }
            let t_ref = cores::ticks() - t1;
            let w1 = cores::waits();
            totals[set].1 += t_ref;
            totals[set].2 += 1;
            let got = Hashes {
                inverse_depth: hash_f32s(out.inverse_depth.iter()),
                depth: hash_f32s(out.depth.iter()),
                poses: hash_f32s(out.poses[..out.pose_count].iter().flatten()),
            };
            let want = expected(r);
            let ok = want == Some(got);
            all_ok &= ok;
            let field_ok = |f: fn(&Hashes) -> u64| verdict(want.as_ref().is_some_and(|w| f(w) == f(&got)));
            let busy = busy(n, &w0, &w1, t_enc + t_ref);
            println!(
                "{n} worker(s) frame {i}: encoder {t_enc} ticks, reference {r} {t_ref} ticks (busy core 0 {} core 1 {}, {} jobs, wfe wake-ups {}/{}), inverse_depth {:016x} {}, depth {:016x} {}, poses {:016x} {}",
                busy[0],
                busy[1],
                w1.jobs - w0.jobs,
                w1.core0 - w0.core0,
                w1.core1 - w0.core1,
                got.inverse_depth,
                field_ok(|h| h.inverse_depth),
                got.depth,
                field_ok(|h| h.depth),
                got.poses,
                field_ok(|h| h.poses),
            );
            scrub_step(&mut scrubber, &mut scrub_ticks);
        }
        let (enc, refs, checked) = totals[set];
        if checked != references {
            all_ok = false;
            println!("{n} worker(s): {checked} references ran, hashes.txt has {references}: MISMATCH");
        }
        println!(
            "{n} worker(s) {}: {} frames, encoder {} ticks per frame, per-reference part {} ticks per reference, streaming {} ticks per frame",
            kernels.name(),
            params::CAMERA_FRAMES,
            enc / params::CAMERA_FRAMES as u64,
            refs / checked.max(1) as u64,
            enc / params::CAMERA_FRAMES as u64 + refs / checked.max(1) as u64
        );
    }
    let per_frame = |t: &(u64, u64, usize)| t.0 / params::CAMERA_FRAMES as u64 + t.1 / t.2.max(1) as u64;
    let (a, b) = (per_frame(&totals[0]), per_frame(&totals[1]));
    println!(
        "ticks per streamed frame 1 worker / 2 workers: {a} / {b} ({}.{:02}x)",
        a / b.max(1),
        (a % b.max(1)) * 100 / b.max(1)
    );
    // SAFETY: the stacks are readable memory.
    let (s0, s1) = unsafe {
        (
            used(sym!(__stack0_bottom), sp),
            used(sym!(__stack1_bottom), sym!(__stack1_top)),
        )
    };
    println!(
        "scrub: the blob's CRC in {} slices of {} bytes, one per camera frame (a full scrub every {} frames): {} steps, {} ticks per step on average, {} at most",
        scrubber.slices(),
        scrubber.slice_bytes(),
        scrubber.slices(),
        scrub_ticks.2,
        scrub_ticks.0 / scrub_ticks.2.max(1),
        scrub_ticks.1
    );
    println!("stack high water: core 0 {s0} bytes (below main's frame), core 1 {s1} bytes");
    println!(
        "every reference frame's hashes equal tests/fixtures/stream/hashes.txt: {}",
        if all_ok { "PASS" } else { "FAIL" }
    );
    semihosting::exit(if all_ok { 0 } else { 1 })
}

/// Slices of the weight scrub (one re-checked per camera frame).
const SCRUB_SLICES: usize = 64;

/// One weight-scrub step on the blob as it lies in memory, timed into `ticks` (total, largest,
/// steps); a changed slice stops the image.
fn scrub_step(scrubber: &mut Scrubber, ticks: &mut (u64, u64, u64)) {
    let t0 = cores::ticks();
    if let Err(e) = scrubber.step(MODEL_BLOB) {
        fail!("scrub: {e}");
    }
    let t = cores::ticks() - t0;
    *ticks = (ticks.0 + t, ticks.1.max(t), ticks.2 + 1);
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
