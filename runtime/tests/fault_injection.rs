//! Fault injection: bit flips in the blob after it was parsed (flash faults: the header, the
//! program the engine decodes again at run time, the data items) and in the arena between ops
//! (RAM faults during a run), on the bundled `tiny` network (`tests/fixtures/exact/`).
//!
//! What must hold for every flip (asserted):
//! - the run returns (an error or outputs) and never panics;
//! - nothing outside the arena and the two output buffers is written: the arena, the outputs and
//!   the blob lie in `mmap`ed memory between inaccessible guard pages (an access past them is a
//!   segmentation fault, which ends the test binary), the bytes between a buffer and its guard
//!   page are a pattern checked after every run, and the blob is read-only during the run;
//! - every blob flip is found by the weight scrub ([`Scrubber`], 64 slices), and every flip of
//!   the program bytes is refused before the first op ([`Error::ProgramChanged`]).
//!
//! What is counted (the integrator's input for a plausibility check): runs whose outputs equal
//! the clean run's, runs whose outputs changed, and by how much (the largest relative change of a
//! depth pixel, the share of pixels that moved by more than 1 %).
//!
//! [`small_campaign`] runs a deterministic slice in CI. The campaign itself is ignored by
//! default; `scripts/fault_injection.sh` runs it:
//!
//! ```text
//! CTADEPTH_FAULT_RUNS=2000 cargo test --release -p ctadepth-runtime --features std \
//!     --test fault_injection -- --ignored --nocapture
//! ```
//!
//! `CTADEPTH_FAULT_RUNS` (default 2000) sets the runs of each kind, `CTADEPTH_FAULT_SEED` the
//! seed, `CTADEPTH_FAULT_PATH` the kernel path (default `auto`).

mod support;

use std::panic::{catch_unwind, AssertUnwindSafe};

use ctadepth_runtime::engine::{Engine, Output, RunOptions};
use ctadepth_runtime::kernels::path::{KernelChoice, Kernels};
use ctadepth_runtime::model::{Error, Model};
use ctadepth_runtime::scrub::Scrubber;
use ctadepth_runtime::workers::SingleCore;
use support::fixture::Exact;
use support::rng::Rng;

const PAGE: usize = 4096;
/// What fills the bytes between a buffer and its guard pages.
const PATTERN: u8 = 0xA5;
/// Slices of the scrub that must find every blob flip.
const SCRUB_SLICES: usize = 64;

/// `len` bytes, 64-aligned, in an anonymous mapping between two inaccessible pages; the buffer
/// ends within 63 bytes of the upper guard page, and every byte between it and a guard page
/// holds [`PATTERN`].
struct Guarded {
    map: *mut u8,
    map_len: usize,
    start: usize,
    len: usize,
}

impl Guarded {
    fn new(len: usize) -> Self {
        let pages = len.div_ceil(PAGE);
        let map_len = (pages + 2) * PAGE;
        // SAFETY: an anonymous private mapping; the result is checked.
        let map = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                map_len,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_PRIVATE | libc::MAP_ANONYMOUS,
                -1,
                0,
            )
        };
        assert_ne!(map, libc::MAP_FAILED, "mmap of {map_len} bytes");
        let map = map.cast::<u8>();
        // SAFETY: the first and the last page of the mapping.
        unsafe {
            assert_eq!(libc::mprotect(map.cast(), PAGE, libc::PROT_NONE), 0);
            assert_eq!(libc::mprotect(map.add(map_len - PAGE).cast(), PAGE, libc::PROT_NONE), 0);
        }
        let start = (PAGE + pages * PAGE - len) & !63;
        let g = Self {
            map,
            map_len,
            start,
            len,
        };
        // SAFETY: the accessible pages.
        unsafe { std::slice::from_raw_parts_mut(map.add(PAGE), pages * PAGE) }.fill(PATTERN);
        g
    }

    fn bytes(&mut self) -> &mut [u8] {
        // SAFETY: `start..start + len` lies in the accessible pages (new), borrowed through
        // `&mut self`.
        unsafe { std::slice::from_raw_parts_mut(self.map.add(self.start), self.len) }
    }

    fn f32s(&mut self) -> &mut [f32] {
        let n = self.len / 4;
        // SAFETY: as `bytes`, 64-aligned, any bits are an f32.
        unsafe { std::slice::from_raw_parts_mut(self.map.add(self.start).cast::<f32>(), n) }
    }

    /// Whether every byte between the buffer and the guard pages still holds the pattern.
    fn margins_intact(&self) -> bool {
        // SAFETY: the accessible pages, read while no slice of them is alive.
        let all = unsafe { std::slice::from_raw_parts(self.map.add(PAGE), self.map_len - 2 * PAGE) };
        let (lo, hi) = (self.start - PAGE, self.start - PAGE + self.len);
        all[..lo].iter().chain(&all[hi..]).all(|&b| b == PATTERN)
    }

    /// Makes the buffer's pages read-only (`true`) or writable again.
    fn read_only(&self, yes: bool) {
        let prot = if yes {
            libc::PROT_READ
        } else {
            libc::PROT_READ | libc::PROT_WRITE
        };
        // SAFETY: the accessible pages of the mapping.
        assert_eq!(
            unsafe { libc::mprotect(self.map.add(PAGE).cast(), self.map_len - 2 * PAGE, prot) },
            0
        );
    }
}

impl Drop for Guarded {
    fn drop(&mut self) {
        // SAFETY: the mapping made in `new`, no slice of it alive.
        unsafe { libc::munmap(self.map.cast(), self.map_len) };
    }
}

/// The blob's regions a flip can land in.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Region {
    /// The 64-byte header and the meta record (decoded once by parse, kept in the `Model`).
    HeaderMeta,
    /// The program bytes: program header, stream plan, tensor table, ops (decoded at run time).
    Program,
    /// The data items: weights, biases, multipliers, norm constants, tables.
    Data,
}

/// The outcome counts of one kind of flip.
#[derive(Default, Debug)]
struct Tally {
    runs: usize,
    refused: usize,
    program_changed: usize,
    identical: usize,
    changed: usize,
    panics: usize,
    guard_breaches: usize,
    scrub_found: usize,
    /// Largest relative change of a depth pixel over the changed runs.
    max_rel: f64,
    /// Sum over the changed runs of the share of pixels changed by more than 1 %.
    share_sum: f64,
    /// Changed runs where more than 1 % of the pixels moved by more than 1 %.
    visible: usize,
}

impl Tally {
    fn line(&self, name: &str) -> String {
        let mean_share = if self.changed > 0 {
            100.0 * self.share_sum / self.changed as f64
        } else {
            0.0
        };
        format!(
            "{name}: {} runs, panics {}, guard breaches {}, refused {} (ProgramChanged {}), outputs identical {}, \
             changed {} (more than 1 % of pixels by more than 1 %: {}; mean share of pixels moved > 1 %: {mean_share:.3} %; \
             largest relative depth change {:.3e}){}",
            self.runs,
            self.panics,
            self.guard_breaches,
            self.refused,
            self.program_changed,
            self.identical,
            self.changed,
            self.visible,
            self.max_rel,
            if self.scrub_found > 0 { format!(", found by the scrub {}", self.scrub_found) } else { String::new() }
        )
    }
}

/// The clean run and the guarded buffers the campaign reuses.
struct Bench<'e> {
    exact: &'e Exact,
    kernels: Kernels,
    arena: Guarded,
    inv: Guarded,
    depth: Guarded,
    blob: Guarded,
    clean_depth: Vec<f32>,
    clean_inv: Vec<f32>,
    arena_bytes: usize,
    program: std::ops::Range<usize>,
    data: std::ops::Range<usize>,
}

impl<'e> Bench<'e> {
    fn new(exact: &'e Exact, model: &Model<'_>, kernels: Kernels) -> Self {
        let (h, w) = model.input_size();
        let arena_bytes = model.arena_bytes();
        let base = exact.blob().as_ptr() as usize;
        let program = model.view().program();
        let program = program.as_ptr() as usize - base..program.as_ptr() as usize - base + program.len();
        let data = model.view().data();
        let data = data.as_ptr() as usize - base..data.as_ptr() as usize - base + data.len();
        let mut blob = Guarded::new(exact.blob().len());
        // The blob must start 64-aligned: its guarded buffer starts at `start & !63`.
        blob.bytes().copy_from_slice(exact.blob());
        let mut b = Self {
            kernels,
            arena: Guarded::new(arena_bytes.next_multiple_of(64)),
            inv: Guarded::new(h * w * 4),
            depth: Guarded::new(h * w * 4),
            blob,
            clean_depth: Vec::new(),
            clean_inv: Vec::new(),
            arena_bytes,
            program,
            data,
            exact,
        };
        let r = b.run(model, None);
        assert!(matches!(r, Ok(Ok(()))), "the clean run: {r:?}");
        b.clean_depth = b.depth.f32s().to_vec();
        b.clean_inv = b.inv.f32s().to_vec();
        b
    }

    /// One run of `model` with the guarded arena and outputs; `flip` = (after op, arena bit).
    /// The outer `Err` is a panic.
    fn run(&mut self, model: &Model<'_>, flip: Option<(u32, usize)>) -> std::thread::Result<Result<(), Error>> {
        let frames = self.exact.frame_refs();
        let options = RunOptions {
            kernels: self.kernels,
            workers: &SingleCore,
        };
        let arena_bytes = self.arena_bytes;
        let (arena, inv, depth) = (&mut self.arena, &mut self.inv, &mut self.depth);
        let (inv, depth) = (inv.f32s(), depth.f32s());
        inv.fill(f32::NAN);
        depth.fill(f32::NAN);
        let arena = arena.bytes();
        catch_unwind(AssertUnwindSafe(|| {
            let mut out = Output::new(inv, depth);
            Engine::run_with_faults(
                model,
                arena,
                &frames,
                self.exact.intrinsics,
                &mut out,
                &options,
                |op, a| {
                    if let Some((at, bit)) = flip {
                        if op == at {
                            a[..arena_bytes][bit / 8] ^= 1 << (bit % 8);
                        }
                    }
                },
            )
        }))
    }

    /// Compares the outputs with the clean run's, into `t`.
    fn compare(&mut self, t: &mut Tally) {
        let (inv, depth) = (self.inv.f32s().to_vec(), self.depth.f32s().to_vec());
        let same = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits());
        if same(&inv, &self.clean_inv) && same(&depth, &self.clean_depth) {
            t.identical += 1;
            return;
        }
        t.changed += 1;
        let mut moved = 0usize;
        for (d, c) in depth.iter().zip(&self.clean_depth) {
            let rel = if d.is_finite() {
                ((d - c).abs() / c.abs().max(1e-6)) as f64
            } else {
                f64::INFINITY
            };
            t.max_rel = t.max_rel.max(rel);
            moved += usize::from(rel > 0.01);
        }
        let share = moved as f64 / depth.len() as f64;
        t.share_sum += share;
        t.visible += usize::from(share > 0.01);
    }

    fn guards_intact(&self) -> bool {
        self.arena.margins_intact()
            && self.inv.margins_intact()
            && self.depth.margins_intact()
            && self.blob.margins_intact()
    }

    /// `runs` single-bit flips of the blob after parse, region by region in turn.
    fn blob_campaign(&mut self, clean: &Model<'_>, runs: usize, rng: &mut Rng) -> [(Region, Tally); 3] {
        let scrubber = Scrubber::new(clean, SCRUB_SLICES).unwrap();
        let len = self.exact.blob().len();
        let mut tallies = [Region::HeaderMeta, Region::Program, Region::Data].map(|r| (r, Tally::default()));
        for i in 0..runs {
            let k = i % 3;
            let region = tallies[k].0;
            let byte = match region {
                Region::HeaderMeta => {
                    let n = self.program.start;
                    rng.usize(0, n - 1)
                }
                Region::Program => rng.usize(self.program.start, self.program.end - 1),
                Region::Data => rng.usize(self.data.start, len - 1),
            };
            let bit = rng.usize(0, 7);
            self.blob.bytes()[byte] ^= 1 << bit;
            self.blob.read_only(true);
            // The flipped blob, as it lies in memory after parse validated the clean one.
            let flipped: &[u8] = {
                let b = self.blob.bytes();
                // SAFETY: the blob buffer is not written while this shared view is used (it is
                // read-only until `read_only(false)` below, after the last use).
                unsafe { std::slice::from_raw_parts(b.as_ptr(), b.len()) }
            };
            let model = clean
                .with_blob_changed_after_parse(flipped)
                .expect("a same-length aligned copy");
            let result = self.run(&model, None);
            let found = (0..scrubber.slices()).any(|s| scrubber.check(flipped, s).is_err());
            self.blob.read_only(false);
            self.blob.bytes()[byte] ^= 1 << bit;
            let guards = self.guards_intact();
            let t = &mut tallies[k].1;
            t.runs += 1;
            t.scrub_found += usize::from(found);
            t.guard_breaches += usize::from(!guards);
            match result {
                Err(_) => t.panics += 1,
                Ok(Err(e)) => {
                    t.refused += 1;
                    t.program_changed += usize::from(matches!(e, Error::ProgramChanged { .. }));
                }
                Ok(Ok(())) => self.compare(&mut tallies[k].1),
            }
        }
        tallies
    }

    /// `runs` single-bit flips of the arena, each after a random op of the run.
    fn arena_campaign(&mut self, model: &Model<'_>, runs: usize, rng: &mut Rng) -> Tally {
        let ops = model.header().op_count;
        let mut t = Tally::default();
        for _ in 0..runs {
            let op = rng.usize(0, ops as usize - 1) as u32;
            let bit = rng.usize(0, self.arena_bytes * 8 - 1);
            let result = self.run(model, Some((op, bit)));
            t.runs += 1;
            t.guard_breaches += usize::from(!self.guards_intact());
            match result {
                Err(_) => t.panics += 1,
                Ok(Err(_)) => t.refused += 1,
                Ok(Ok(())) => self.compare(&mut t),
            }
        }
        t
    }
}

/// Asserts what must hold for every flip; returns the report lines.
fn campaign(kernels: Kernels, runs: usize, seed: u64) -> Vec<String> {
    let exact = Exact::load();
    let model = Model::parse(exact.blob()).unwrap();
    let mut bench = Bench::new(&exact, &model, kernels);
    let mut rng = Rng::new(seed);
    let blob = bench.blob_campaign(&model, runs, &mut rng);
    let arena = bench.arena_campaign(&model, runs, &mut rng);
    let mut lines = vec![format!("path {}, seed {seed:#x}", kernels.name())];
    for (region, t) in &blob {
        lines.push(t.line(&format!("blob flip, {region:?}")));
        assert_eq!(t.panics, 0, "{region:?}: panics");
        assert_eq!(t.guard_breaches, 0, "{region:?}: writes outside the buffers");
        assert_eq!(t.scrub_found, t.runs, "{region:?}: flips the scrub missed");
        if *region == Region::Program {
            assert_eq!(t.program_changed, t.runs, "program flips that ran");
        }
    }
    lines.push(arena.line("arena flip"));
    assert_eq!(arena.panics, 0, "arena flips: panics");
    assert_eq!(arena.guard_breaches, 0, "arena flips: writes outside the buffers");
    lines
}

fn kernels_from_env() -> Kernels {
    let name = std::env::var("CTADEPTH_FAULT_PATH").unwrap_or_else(|_| "auto".into());
    let choice = KernelChoice::parse(&name).unwrap_or_else(|| panic!("CTADEPTH_FAULT_PATH={name}: unknown path"));
    Kernels::select(choice).unwrap()
}

/// The deterministic slice CI runs: 12 flips of each kind on the fastest path (3 under qemu,
/// `CTADEPTH_EMULATED`, where a run takes about a second: the flips land in different places on
/// the Arm paths, and the campaign itself is `campaign_on_one_path`).
#[test]
fn small_campaign() {
    let kernels = Kernels::select(KernelChoice::Auto).unwrap();
    let runs = if std::env::var_os("CTADEPTH_EMULATED").is_some() {
        3
    } else {
        12
    };
    for line in campaign(kernels, runs, 0x5eed_f11b) {
        println!("{line}");
    }
}

/// The campaign: `CTADEPTH_FAULT_RUNS` flips of each kind (default 2000).
#[test]
#[ignore = "minutes: scripts/fault_injection.sh"]
fn campaign_on_one_path() {
    let runs = std::env::var("CTADEPTH_FAULT_RUNS").map_or(2000, |v| v.parse().expect("a run count"));
    let seed = std::env::var("CTADEPTH_FAULT_SEED").map_or(0xfa17_0001, |v| v.parse().expect("a seed"));
    for line in campaign(kernels_from_env(), runs, seed) {
        println!("{line}");
    }
}
