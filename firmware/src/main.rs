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

use core::sync::atomic::{AtomicU32, Ordering};

use ctadepth_runtime::engine::{Engine, Output, RunOptions};
use ctadepth_runtime::kernels::path::{KernelChoice, Kernels};
use ctadepth_runtime::model::Model;
use ctadepth_runtime::program::MAX_FRAMES;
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

/// The engine's arena, between two unmapped guard pages (link.ld).
#[link_section = ".bss.ctadepth_arena"]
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
    static __stack0_top: u8;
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
        fail!(
            "blob input {h}x{w}, image built for {}x{}",
            params::HEIGHT,
            params::WIDTH
        );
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
        fail!(
            "the blob wants a {}-aligned arena, the image's is 64-aligned",
            model.arena_align()
        );
    }
    if arena.len() < model.arena_bytes() {
        fail!(
            "arena too small: the blob needs {} bytes, the image has {}",
            model.arena_bytes(),
            arena.len()
        );
    }

    // SAFETY: core 1 is not running yet and its stack is used by no one.
    unsafe { paint(sym!(__stack1_bottom), sym!(__stack1_top)) };
    let sp: usize;
    // SAFETY: reading sp.
    unsafe { core::arch::asm!("mov {}, sp", out(reg) sp, options(nomem, nostack)) };
    let marks = StackMarks {
        core0_top: (sp - 256) & !7,
    };

    match cores::start_core1() {
        Ok(t) => println!("core 1: PSCI CPU_ON ok, in its worker loop after {t} ticks"),
        Err(cores::StartError::Psci(status)) => fail!("core 1: PSCI CPU_ON returned {status}"),
        Err(cores::StartError::Timeout(t)) => fail!("core 1: not in its worker loop after {t} ticks"),
    }
    let Some(two) = BareCores::two() else {
        fail!("core 1 is not ready")
    };
    // SAFETY: the stack is readable memory.
    let idle = unsafe { used(sym!(__stack1_bottom), sym!(__stack1_top)) };
    if idle >= CORE1_IDLE_RESERVE {
        fail!("core 1 uses {idle} bytes of stack in its idle loop, more than the {CORE1_IDLE_RESERVE} bytes repainting leaves it");
    }

    let kernels = match Kernels::select(KernelChoice::Auto) {
        Ok(k) => k,
        Err(e) => fail!("kernels: {e}"),
    };
    println!("kernels: {}", kernels.name());

    let references = HASHES.lines().filter(|l| l.starts_with("reference ")).count();
    println!(
        "stream: {} camera frames, {} reference frames expected, cache {} bytes",
        params::CAMERA_FRAMES,
        references,
        model.stream_plan().map_or(0, |p| p.cache_bytes())
    );
    // Weight scrubbing: one slice of the blob's CRC re-checked after every camera frame.
    let mut scrub = match Scrubber::new(&model, SCRUB_SLICES) {
        Ok(s) => ScrubState {
            scrubber: s,
            total: 0,
            largest: 0,
            steps: 0,
        },
        Err(e) => fail!("scrub: {e}"),
    };
    let one = BareCores::one();
    let sets: [&dyn Workers; 2] = [&one, &two];
    let mut all_ok = true;
    // Per worker set: ticks per streamed frame.
    let mut per_frame = [0u64; 2];
    // The stack high-water marks of every mode: (workers, mode, core 0, core 1).
    let mut stacks = [(0usize, "", 0usize, 0usize); 4];
    for (set, workers) in sets.into_iter().enumerate() {
        let n = workers.count();
        let options = RunOptions { kernels, workers };
        marks.repaint();
        let (ok, ticks) = stream_mode(
            &model,
            &mut arena[..],
            &mut inv[..],
            &mut depth[..],
            &options,
            references,
            &mut scrub,
        );
        all_ok &= ok;
        per_frame[set] = ticks;
        stacks[2 * set] = (n, "stream", marks.core0(), marks.core1());
        marks.repaint();
        all_ok &= full_mode(&model, &mut arena[..], &mut inv[..], &mut depth[..], &options);
        stacks[2 * set + 1] = (n, "full run", marks.core0(), marks.core1());
    }
    let (a, b) = (per_frame[0], per_frame[1]);
    println!(
        "ticks per streamed frame 1 worker / 2 workers: {a} / {b} ({}.{:02}x)",
        a / b.max(1),
        (a % b.max(1)) * 100 / b.max(1)
    );
    println!(
        "scrub: the blob's CRC in {} slices of {} bytes, one per camera frame (a full scrub every {} frames): {} steps, {} ticks per step on average, {} at most",
        scrub.scrubber.slices(),
        scrub.scrubber.slice_bytes(),
        scrub.scrubber.slices(),
        scrub.steps,
        scrub.total / scrub.steps.max(1),
        scrub.largest
    );
    let mut stacks_ok = true;
    for (n, mode, s0, s1) in stacks {
        let ok = s0 <= STACK_LIMIT[0] && s1 <= STACK_LIMIT[1];
        stacks_ok &= ok;
        println!(
            "stack high water, {n} worker(s) {mode}: core 0 {s0} bytes (below main's frame), core 1 {s1} bytes: {}",
            if ok { "within the limits" } else { "OVER THE LIMITS" }
        );
    }
    println!(
        "stack limits (docs/firmware.md): core 0 {} bytes below firmware_main's frame ({} bytes from the top), core 1 {} bytes, of {} linked per core: {}",
        STACK_LIMIT[0],
        sym!(__stack0_top) - marks.core0_top,
        STACK_LIMIT[1],
        sym!(__stack1_top) - sym!(__stack1_bottom),
        if stacks_ok { "PASS" } else { "FAIL" }
    );
    let guards_ok = check_guard_pages();
    #[cfg(feature = "fault-injection")]
    fault_campaign(&model, &mut arena[..], RunOptions { kernels, workers: &two });
    println!(
        "every reference frame's hashes equal tests/fixtures/stream/hashes.txt: {}",
        if all_ok { "PASS" } else { "FAIL" }
    );
    let code = if all_ok && stacks_ok && guards_ok { 0 } else { 1 };
    overrun_core1_stack(&two, code)
}

/// The stack bound each core needs on every path and worker count, with a margin over the
/// largest high-water mark measured (docs/firmware.md has the figures): the image fails when a
/// run exceeds it. Core 0 counts below `firmware_main`'s frame.
const STACK_LIMIT: [usize; 2] = [16 * 1024, 12 * 1024];

/// Bytes at the top of core 1's stack that repainting leaves alone: its idle loop's frames
/// (checked at boot).
const CORE1_IDLE_RESERVE: usize = 1024;

/// Where the stacks are painted for a high-water mark.
struct StackMarks {
    /// Core 0 paints below this address (under `firmware_main`'s frame).
    core0_top: usize,
}

impl StackMarks {
    /// Paints both stacks for a new measurement. Call from core 0 while core 1 is idle (no job
    /// in flight: only its idle loop's frames, at the top of its stack, are live).
    fn repaint(&self) {
        // SAFETY: below `core0_top` core 0's stack is unused (we run in `firmware_main`); core
        // 1 is idle and uses only the top CORE1_IDLE_RESERVE bytes (checked at boot).
        unsafe {
            paint(sym!(__stack0_bottom), self.core0_top);
            paint(sym!(__stack1_bottom), sym!(__stack1_top) - CORE1_IDLE_RESERVE);
        }
    }

    /// Core 0's high-water mark since the last repaint.
    fn core0(&self) -> usize {
        // SAFETY: the stack is readable memory.
        unsafe { used(sym!(__stack0_bottom), self.core0_top) }
    }

    /// Core 1's high-water mark since the last repaint (its idle frames included).
    fn core1(&self) -> usize {
        // SAFETY: the stack is readable memory.
        unsafe { used(sym!(__stack1_bottom), sym!(__stack1_top)) }
    }
}

/// The weight scrubber and its step times.
struct ScrubState {
    scrubber: Scrubber,
    total: u64,
    largest: u64,
    steps: u64,
}

/// Streams every camera frame through `Stream` (the encoder once per frame, the per-reference
/// part for every reference whose neighbours are cached), checks each reference's hashes, scrubs
/// one slice per frame; returns (every hash as committed, ticks per streamed frame).
fn stream_mode(
    model: &Model<'_>,
    arena: &mut [u8],
    inv: &mut [f32],
    depth: &mut [f32],
    options: &RunOptions<'_>,
    references: usize,
    scrub: &mut ScrubState,
) -> (bool, u64) {
    let n = options.workers.count();
    let frame_bytes = PIXELS * 3;
    let mut stream = match Stream::new(model) {
        Ok(s) => s,
        Err(e) => fail!("stream: {e}"),
    };
    let (mut enc, mut refs, mut checked, mut all_ok) = (0u64, 0u64, 0usize, true);
    for i in 0..params::CAMERA_FRAMES {
        let frame = &CAMERA[i * frame_bytes..(i + 1) * frame_bytes];
        let w0 = cores::waits();
        let t0 = cores::ticks();
        if let Err(e) = stream.encode_frame(model, arena, frame, options) {
            fail!("{n} worker(s): encoder of frame {i}: {e}");
        }
        let t_enc = cores::ticks() - t0;
        enc += t_enc;
        let Some(r) = stream.ready_reference() else {
            let w1 = cores::waits();
            let busy = busy(n, &w0, &w1, t_enc);
            println!(
                "{n} worker(s) frame {i}: encoder {t_enc} ticks (busy core 0 {} core 1 {}); no reference yet",
                busy[0], busy[1]
            );
            scrub_step(scrub);
            continue;
        };
        let mut out = Output::new(inv, depth);
        let t1 = cores::ticks();
        if let Err(e) = stream.run_reference(model, arena, r, params::INTRINSICS, &mut out, options) {
            fail!("{n} worker(s): reference {r}: {e}");
        }
        let t_ref = cores::ticks() - t1;
        let w1 = cores::waits();
        refs += t_ref;
        checked += 1;
        let busy = busy(n, &w0, &w1, t_enc + t_ref);
        print!(
            "{n} worker(s) frame {i}: encoder {t_enc} ticks, reference {r} {t_ref} ticks (busy core 0 {} core 1 {}, {} jobs, wfe wake-ups {}/{}), ",
            busy[0],
            busy[1],
            w1.jobs - w0.jobs,
            w1.core0 - w0.core0,
            w1.core1 - w0.core1,
        );
        all_ok &= check_hashes(r, &out);
        scrub_step(scrub);
    }
    if checked != references {
        all_ok = false;
        println!("{n} worker(s): {checked} references ran, hashes.txt has {references}: MISMATCH");
    }
    let frames = params::CAMERA_FRAMES as u64;
    let per_frame = enc / frames + refs / checked.max(1) as u64;
    println!(
        "{n} worker(s) {}: {} frames, encoder {} ticks per frame, per-reference part {} ticks per reference, streaming {per_frame} ticks per frame",
        options.kernels.name(),
        frames,
        enc / frames,
        refs / checked.max(1) as u64,
    );
    (all_ok, per_frame)
}

/// One full run (`Engine::run_with`: every frame's encoder and the per-reference part) of the
/// first committed reference frame; returns whether its hashes are the committed ones.
fn full_mode(
    model: &Model<'_>,
    arena: &mut [u8],
    inv: &mut [f32],
    depth: &mut [f32],
    options: &RunOptions<'_>,
) -> bool {
    let n = options.workers.count();
    let frame_bytes = PIXELS * 3;
    let Some(r) = HASHES.lines().find_map(|l| {
        l.strip_prefix("reference ")?
            .split_whitespace()
            .next()?
            .parse::<usize>()
            .ok()
    }) else {
        fail!("hashes.txt has no reference line")
    };
    let offsets = &model.header().frames;
    let mut frames: [(i32, &[u8]); MAX_FRAMES] = [(0, &[]); MAX_FRAMES];
    for (f, &(o, _)) in frames.iter_mut().zip(offsets.iter()) {
        let Some(i) = r.checked_add_signed(o as isize).filter(|&i| i < params::CAMERA_FRAMES) else {
            fail!(
                "reference {r} at offset {o} lies outside the {} camera frames",
                params::CAMERA_FRAMES
            )
        };
        *f = (o, &CAMERA[i * frame_bytes..(i + 1) * frame_bytes]);
    }
    let mut out = Output::new(inv, depth);
    let t0 = cores::ticks();
    if let Err(e) = Engine::run_with(
        model,
        arena,
        &frames[..offsets.len()],
        params::INTRINSICS,
        &mut out,
        options,
    ) {
        fail!("{n} worker(s): full run of reference {r}: {e}");
    }
    print!(
        "{n} worker(s) full run of reference {r}: {} ticks, ",
        cores::ticks() - t0
    );
    check_hashes(r as u64, &out)
}

/// Prints the hashes of reference `r`'s outputs against the committed ones (ending the line);
/// returns whether all three match.
fn check_hashes(r: u64, out: &Output<'_>) -> bool {
    let got = Hashes {
        inverse_depth: hash_f32s(out.inverse_depth.iter()),
        depth: hash_f32s(out.depth.iter()),
        poses: hash_f32s(out.poses[..out.pose_count].iter().flatten()),
    };
    let want = expected(r);
    let field_ok = |f: fn(&Hashes) -> u64| verdict(want.as_ref().is_some_and(|w| f(w) == f(&got)));
    println!(
        "inverse_depth {:016x} {}, depth {:016x} {}, poses {:016x} {}",
        got.inverse_depth,
        field_ok(|h| h.inverse_depth),
        got.depth,
        field_ok(|h| h.depth),
        got.poses,
        field_ok(|h| h.poses),
    );
    want == Some(got)
}

extern "C" {
    /// The guard pages boot.rs unmapped (their addresses, link.ld's order).
    static __guard_pages: [usize; 6];
}

/// Names of `__guard_pages`' entries.
const GUARD_NAMES: [&str; 6] = [
    "below core 1's exception stack",
    "below core 1's stack",
    "below core 0's exception stack",
    "below core 0's stack",
    "below the arena",
    "above the arena",
];

/// Whether stage-1 translation of a write to `addr` at EL1 faults (`AT S1E1W`, `PAR_EL1.F`).
fn write_faults(addr: usize) -> bool {
    let par: u64;
    // SAFETY: an address translation only writes PAR_EL1; no memory is accessed.
    unsafe {
        core::arch::asm!("at s1e1w, {a}", "isb", "mrs {p}, par_el1", a = in(reg) addr, p = out(reg) par, options(nostack));
    }
    par & 1 == 1
}

/// Checks through the MMU that every guard page is unmapped and the pages beside it are
/// mapped; prints one line per guard page; returns whether all hold.
fn check_guard_pages() -> bool {
    let mut all = true;
    // SAFETY: a static array of addresses written by the assembler.
    let pages = unsafe { &*core::ptr::addr_of!(__guard_pages) };
    for (page, name) in pages.iter().zip(GUARD_NAMES) {
        let ok =
            write_faults(*page) && write_faults(page + 4095) && !write_faults(page - 8) && !write_faults(page + 4096);
        all &= ok;
        println!(
            "guard page {name} at {page:#x}: {}",
            if ok {
                "unmapped, its neighbours mapped"
            } else {
                "NOT AS LINKED"
            }
        );
    }
    all
}

/// Encoder runs of the fault-injection campaign (`FIRMWARE_FAULT_RUNS` at build time).
#[cfg(feature = "fault-injection")]
const FAULT_RUNS: u32 = match option_env!("FIRMWARE_FAULT_RUNS") {
    Some(v) => match u32::from_str_radix(v, 10) {
        Ok(n) => n,
        Err(_) => panic!("FIRMWARE_FAULT_RUNS is not a number"),
    },
    None => 1000,
};

/// The arena fault-injection campaign: `FAULT_RUNS` encoder runs of camera frame 0, each with
/// one bit of the arena flipped after a random encoder op; counts the runs whose cached
/// features equal the clean run's, differ, or were refused. An access outside the arena hits
/// its guard pages (an exception: exit 102), a panic exits 101: the image only gets to the
/// summary line if every run returned.
#[cfg(feature = "fault-injection")]
fn fault_campaign(model: &Model<'_>, arena: &mut [u8], options: RunOptions<'_>) {
    let Some(plan) = model.stream_plan() else { fail!("fault injection: no stream plan") };
    let frame = &CAMERA[..PIXELS * 3];
    let slot = plan.cache_offset as usize..plan.cache_offset as usize + plan.slot_bytes as usize;
    let hash = |a: &[u8]| fnv1a(0xcbf2_9ce4_8422_2325, &a[slot.clone()]);
    let mut stream = match Stream::new(model) {
        Ok(s) => s,
        Err(e) => fail!("stream: {e}"),
    };
    if let Err(e) = stream.encode_frame(model, arena, frame, &options) {
        fail!("fault injection: clean encoder run: {e}");
    }
    let clean = hash(arena);
    let (ops, bits) = (plan.encoder_ops, model.arena_bytes() as u64 * 8);
    let mut rng = 0x5eed_f11b_u64;
    let mut next = move || {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        rng
    };
    let (mut identical, mut changed, mut refused) = (0u32, 0u32, 0u32);
    let t0 = cores::ticks();
    for _ in 0..FAULT_RUNS {
        let at = ops.0 + (next() % u64::from(ops.1 - ops.0)) as u32;
        let bit = next() % bits;
        let mut stream = match Stream::new(model) {
            Ok(s) => s,
            Err(e) => fail!("stream: {e}"),
        };
        let result = stream.encode_frame_with_faults(model, arena, frame, &options, |op, a| {
            if op == at {
                a[(bit / 8) as usize] ^= 1 << (bit % 8);
            }
        });
        match result {
            Err(_) => refused += 1,
            Ok(_) if hash(arena) == clean => identical += 1,
            Ok(_) => changed += 1,
        }
    }
    println!(
        "fault injection: {FAULT_RUNS} encoder runs on {} worker(s), one arena bit flipped after a random encoder op each: every run returned, no access outside the arena; cached features identical {identical}, changed {changed}, refused {refused}; {} ticks per run",
        options.workers.count(),
        (cores::ticks() - t0) / u64::from(FAULT_RUNS.max(1))
    );
}

/// Exit code the exception handler uses when core 1 overruns its stack on purpose (0: no
/// overrun expected).
static OVERRUN_EXIT: AtomicU32 = AtomicU32::new(0);

/// The last step: core 1 recurses until its stack overruns into the guard page below it. The
/// exception handler (on core 1's exception stack) recognises the fault and exits with `code`;
/// anything else ends the image with 102 (an exception) or 1 (no fault).
fn overrun_core1_stack(two: &BareCores, code: u32) -> ! {
    println!("core 1 now recurses until it overruns its stack; its guard page must stop it");
    OVERRUN_EXIT.store(code + 1, Ordering::SeqCst);
    two.run(2, &|part, _| {
        if part == 1 {
            recurse(0);
        }
    });
    println!("core 1 returned from its overrun: FAIL");
    semihosting::exit(1)
}

/// Recursion with 512 bytes of stack per level that the compiler cannot fold.
#[inline(never)]
fn recurse(depth: u64) -> u64 {
    let frame = core::hint::black_box([depth; 64]);
    if core::hint::black_box(depth) == u64::MAX {
        return frame[0];
    }
    recurse(depth + 1).wrapping_add(frame[(depth % 64) as usize])
}

/// Slices of the weight scrub (one re-checked per camera frame).
const SCRUB_SLICES: usize = 64;

/// One weight-scrub step on the blob as it lies in memory, timed; a changed slice stops the
/// image.
fn scrub_step(scrub: &mut ScrubState) {
    let t0 = cores::ticks();
    if let Err(e) = scrub.scrubber.step(MODEL_BLOB) {
        fail!("scrub: {e}");
    }
    let t = cores::ticks() - t0;
    scrub.total += t;
    scrub.largest = scrub.largest.max(t);
    scrub.steps += 1;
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
    let expected = OVERRUN_EXIT.load(Ordering::SeqCst);
    // SAFETY: a static array of addresses written by the assembler.
    let guard = unsafe { (*core::ptr::addr_of!(__guard_pages))[1] };
    if expected != 0 && cores::core_id() == 1 && esr >> 26 == 0x25 && (guard..guard + 4096).contains(&(far as usize)) {
        println!(
            "core 1 overran its stack: a data abort at FAR {far:#x} in the guard page below it, reported from its exception stack: PASS"
        );
        semihosting::exit(expected - 1)
    }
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
