//! Inputs the coverage-guided fuzzers (`fuzz/`, `scripts/fuzz.sh`) found, replayed exactly as
//! their fuzz target ran them: none may panic. Each file of `tests/fixtures/fuzz/` is one
//! minimized input, named after its target:
//! - `parse-*`: arbitrary bytes: `Model::parse` (copied 64-byte aligned) as given, then with the
//!   header CRC recomputed; every accessor of an accepted model is walked.
//! - `run-*`: a blob, CRC recomputed, parsed and run on the reference kernels and on the
//!   auto-selected path (one core), synthetic frames, arena <= 64 MiB.
//! - `run_patch-*`: byte patches `[o0, o1, o2, v]` to `fuzz/corpus/run/micro.ctd` (the byte at
//!   `u24 mod (64 + meta_len)` becomes `v`), then as `run-*`.
//!
//! The unmodified seed blob must also parse and run (so the harness itself is known to reach the
//! engine).

use std::path::{Path, PathBuf};

use ctadepth_runtime::engine::{Engine, Output, RunOptions};
use ctadepth_runtime::format::{blob_checksum, HEADER_LEN};
use ctadepth_runtime::kernels::path::{KernelChoice, Kernels};
use ctadepth_runtime::model::Model;
use ctadepth_runtime::workers::SingleCore;

const CRC_AT: usize = 56;
const MAX_ARENA: usize = 64 << 20;
const MAX_SIDE: usize = 256;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/fuzz")
}

fn seed() -> Vec<u8> {
    std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/corpus/run/micro.ctd")).unwrap()
}

/// Bytes copied to a 64-byte-aligned start (or `len` zero bytes).
struct Aligned {
    storage: Vec<u128>,
    start: usize,
    len: usize,
}

impl Aligned {
    fn zeroed(len: usize) -> Self {
        let storage = vec![0u128; len.div_ceil(16) + 4];
        let start = (64 - (storage.as_ptr() as usize % 64)) % 64;
        Self { storage, start, len }
    }
    fn new(bytes: &[u8]) -> Self {
        let mut a = Self::zeroed(bytes.len());
        a.bytes_mut().copy_from_slice(bytes);
        a
    }
    fn bytes(&self) -> &[u8] {
        // SAFETY: the storage holds `len` initialised bytes from byte `start` on.
        unsafe { std::slice::from_raw_parts(self.storage.as_ptr().cast::<u8>().add(self.start), self.len) }
    }
    fn bytes_mut(&mut self) -> &mut [u8] {
        // SAFETY: as `bytes`, exclusively borrowed.
        unsafe { std::slice::from_raw_parts_mut(self.storage.as_mut_ptr().cast::<u8>().add(self.start), self.len) }
    }
}

fn reseal(bytes: &mut [u8]) {
    if bytes.len() >= HEADER_LEN {
        let crc = blob_checksum(bytes);
        bytes[CRC_AT..CRC_AT + 4].copy_from_slice(&crc.to_le_bytes());
    }
}

fn touch(model: &Model<'_>) {
    let _ = (
        model.input_size(),
        model.arena_bytes(),
        model.arena_align(),
        model.header(),
    );
    for i in 0..model.tensor_count().saturating_add(1) {
        let _ = model.tensor(i);
    }
    for op in model.ops() {
        let _ = op;
    }
}

/// One bounded inference; `None` when the model is too big to run here, else the run's result.
fn run_once(model: &Model<'_>, options: &RunOptions<'_>) -> Option<Result<(), String>> {
    let (h, w) = model.input_size();
    if model.arena_bytes() > MAX_ARENA || h > MAX_SIDE || w > MAX_SIDE {
        return None;
    }
    let owned: Vec<(i32, Vec<u8>)> = model
        .header()
        .frames
        .iter()
        .map(|&(o, _)| {
            let px = (0..h * w * 3).map(|i| {
                let (y, x) = (i / (3 * w), (i / 3) % w);
                (((x as i64 + 2 * o as i64) * 37 + y as i64 * 11 + (i % 3) as i64 * 80).rem_euclid(251)) as u8
            });
            (o, px.collect())
        })
        .collect();
    let frames: Vec<(i32, &[u8])> = owned.iter().map(|(o, f)| (*o, f.as_slice())).collect();
    let k = [0.58 * w as f32, 1.92 * h as f32, 0.5 * w as f32, 0.5 * h as f32];
    let mut arena = Aligned::zeroed(model.arena_bytes());
    let (mut inv, mut depth) = (vec![0f32; h * w], vec![0f32; h * w]);
    let mut out = Output::new(&mut inv, &mut depth);
    Some(Engine::run_with(model, arena.bytes_mut(), &frames, k, &mut out, options).map_err(|e| format!("{e:?}")))
}

fn auto() -> Kernels {
    Kernels::select(KernelChoice::Auto).unwrap_or(Kernels::REFERENCE)
}

/// As the `run` target: returns whether the blob parsed and the two runs' results.
fn run_blob(data: &[u8]) -> Option<[Option<Result<(), String>>; 2]> {
    let mut a = Aligned::new(data);
    reseal(a.bytes_mut());
    let model = Model::parse(a.bytes()).ok()?;
    touch(&model);
    let reference = run_once(&model, &RunOptions::REFERENCE);
    let fast = run_once(
        &model,
        &RunOptions {
            kernels: auto(),
            workers: &SingleCore,
        },
    );
    Some([reference, fast])
}

fn parse_bytes(data: &[u8]) {
    let mut a = Aligned::new(data);
    if let Ok(model) = Model::parse(a.bytes()) {
        touch(&model);
    }
    reseal(a.bytes_mut());
    if let Ok(model) = Model::parse(a.bytes()) {
        touch(&model);
    }
}

fn patched(patches: &[u8]) -> Vec<u8> {
    let mut blob = seed();
    let meta_len = u64::from_le_bytes(blob[32..40].try_into().unwrap()) as usize;
    let span = (HEADER_LEN + meta_len).min(blob.len());
    for p in patches.chunks_exact(4).take(64) {
        let at = (p[0] as usize | (p[1] as usize) << 8 | (p[2] as usize) << 16) % span;
        blob[at] = p[3];
    }
    blob
}

#[test]
#[cfg_attr(
    miri,
    ignore = "two whole runs of the micro network: over 8 minutes under Miri (scripts/miri.sh)"
)]
fn the_seed_blob_parses_and_runs_on_both_paths() {
    let runs = run_blob(&seed()).expect("the seed blob parses");
    for r in runs {
        assert_eq!(r, Some(Ok(())));
    }
}

/// Replays one fixture as its target did (panics on a regression).
fn replay(path: &Path) {
    let name = path.file_name().unwrap().to_string_lossy().to_string();
    let data = std::fs::read(path).unwrap();
    if name.starts_with("parse-") {
        parse_bytes(&data);
    } else if name.starts_with("run_patch-") {
        let _ = run_blob(&patched(&data));
    } else if name.starts_with("run-") {
        let _ = run_blob(&data);
    } else {
        panic!("{name}: not a parse-, run- or run_patch- fixture");
    }
}

/// cargo-fuzz `run_patch`, 2026-12-18 (artifact crash-4fa88070425dadd6b3c610ca348f4425a690ca5a,
/// minimized to one patch): byte 19986 of the seed (in the op stream) 0x0f -> 0x00 makes an op
/// decode as a `PixelShuffle` with a huge `factor`, and `Model::parse`'s check
/// `y.c as u64 * f * f == i.c as u64` (runtime/src/model/validate/movement.rs) overflowed u64:
/// "attempt to multiply with overflow" under overflow checks (wraps silently in release).
#[test]
fn pixel_shuffle_factor_overflow() {
    let patch = [0x7e, 0x2d, 0x21, 0x00];
    assert_eq!(
        std::fs::read(fixtures().join("run_patch-pixel_shuffle_factor_overflow.bin")).unwrap(),
        patch
    );
    let _ = run_blob(&patched(&patch));
}

#[test]
fn every_fuzz_finding_is_handled_without_panicking() {
    let Ok(dir) = std::fs::read_dir(fixtures()) else {
        return;
    };
    let mut paths: Vec<PathBuf> = dir.map(|e| e.unwrap().path()).filter(|p| p.is_file()).collect();
    paths.sort();
    let mut failed = Vec::new();
    for path in &paths {
        let name = path.file_name().unwrap().to_string_lossy().to_string();
        if name.ends_with(".md") {
            continue;
        }
        if let Err(e) = std::panic::catch_unwind(|| replay(path)) {
            let msg = e
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            failed.push(format!("{name}: {msg}"));
        }
    }
    assert!(
        failed.is_empty(),
        "fuzz findings that still panic:\n{}",
        failed.join("\n")
    );
}
