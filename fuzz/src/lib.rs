//! Shared by the fuzz targets (and by `runtime/tests/fuzz_regressions.rs`, which repeats the same
//! steps): a 64-byte-aligned copy of the input, CRC resealing, and one bounded inference.

use ctadepth_runtime::engine::{Engine, Output, RunOptions};
use ctadepth_runtime::format::{blob_checksum, HEADER_LEN};

/// Byte offset of the header CRC.
const CRC_AT: usize = 56;
use ctadepth_runtime::kernels::path::{KernelChoice, Kernels};
use ctadepth_runtime::model::Model;
use ctadepth_runtime::workers::SingleCore;

/// Largest arena a fuzzed blob may ask for (bigger ones are skipped, to keep execs fast).
pub const MAX_ARENA: usize = 64 << 20;
/// Largest input height or width run (bigger ones are skipped: frames are built per input).
pub const MAX_SIDE: usize = 256;

/// Bytes copied to a 64-byte-aligned start, as a blob in flash is.
pub struct Aligned {
    storage: Vec<u128>,
    start: usize,
    len: usize,
}

impl Aligned {
    pub fn new(bytes: &[u8]) -> Self {
        let mut storage = vec![0u128; bytes.len().div_ceil(16) + 4];
        let start = (64 - (storage.as_ptr() as usize % 64)) % 64;
        // SAFETY: u128 storage viewed as bytes: initialised, exclusively borrowed, same length in bytes.
        let b = unsafe { std::slice::from_raw_parts_mut(storage.as_mut_ptr().cast::<u8>(), storage.len() * 16) };
        b[start..start + bytes.len()].copy_from_slice(bytes);
        Self {
            storage,
            start,
            len: bytes.len(),
        }
    }

    /// `len` zero bytes (calloc: untouched pages cost nothing), 64-byte aligned.
    pub fn zeroed(len: usize) -> Self {
        let storage = vec![0u128; len.div_ceil(16) + 4];
        let start = (64 - (storage.as_ptr() as usize % 64)) % 64;
        Self { storage, start, len }
    }

    pub fn bytes(&self) -> &[u8] {
        // SAFETY: the storage holds `len` initialised bytes from byte `start` on.
        unsafe { std::slice::from_raw_parts(self.storage.as_ptr().cast::<u8>().add(self.start), self.len) }
    }

    pub fn bytes_mut(&mut self) -> &mut [u8] {
        // SAFETY: as `bytes`, exclusively borrowed.
        unsafe { std::slice::from_raw_parts_mut(self.storage.as_mut_ptr().cast::<u8>().add(self.start), self.len) }
    }
}

/// Recomputes the header CRC over every byte after the header (no-op on inputs shorter than a
/// header), so that mutations reach the meta and program decoders instead of the CRC check.
pub fn reseal(bytes: &mut [u8]) {
    if bytes.len() < HEADER_LEN {
        return;
    }
    // Only the CRC field (docs/format.md: u32 LE at byte 56); every other header byte stays as
    // the fuzzer made it.
    let crc = blob_checksum(bytes);
    bytes[CRC_AT..CRC_AT + 4].copy_from_slice(&crc.to_le_bytes());
}

/// Walks everything a parsed model hands out (tensors, ops, sizes).
pub fn touch(model: &Model<'_>) {
    let _ = model.input_size();
    let _ = (model.arena_bytes(), model.arena_align(), model.header());
    for i in 0..model.tensor_count().saturating_add(1) {
        let _ = model.tensor(i);
    }
    for op in model.ops() {
        let _ = op;
    }
}

/// The AVX2 (or NEON) path when the CPU has it, else the reference path.
pub fn auto_kernels() -> Kernels {
    static K: std::sync::OnceLock<Kernels> = std::sync::OnceLock::new();
    *K.get_or_init(|| Kernels::select(KernelChoice::Auto).unwrap_or(Kernels::REFERENCE))
}

/// Deterministic textured u8 HWC frames, one per frame input of the program.
pub fn frames(model: &Model<'_>) -> Vec<(i32, Vec<u8>)> {
    let (h, w) = model.input_size();
    model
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
        .collect()
}

/// Runs one inference with `options` if the model is small enough; errors are fine, panics are
/// findings. Returns whether it ran.
pub fn run_once(model: &Model<'_>, options: &RunOptions<'_>) -> bool {
    let (h, w) = model.input_size();
    if model.arena_bytes() > MAX_ARENA || h > MAX_SIDE || w > MAX_SIDE {
        return false;
    }
    let owned = frames(model);
    let frames: Vec<(i32, &[u8])> = owned.iter().map(|(o, f)| (*o, f.as_slice())).collect();
    let k = [0.58 * w as f32, 1.92 * h as f32, 0.5 * w as f32, 0.5 * h as f32];
    // A fresh zeroed arena each run, so a run never sees the previous one's bytes.
    let mut arena = Aligned::zeroed(model.arena_bytes());
    let (mut inv, mut depth) = (vec![0f32; h * w], vec![0f32; h * w]);
    let mut out = Output::new(&mut inv, &mut depth);
    let _ = Engine::run_with(model, arena.bytes_mut(), &frames, k, &mut out, options);
    true
}

/// The `run` target's body: reseal, parse, run on the reference path and on the auto path.
pub fn run_target(data: &[u8]) {
    let mut a = Aligned::new(data);
    reseal(a.bytes_mut());
    if let Ok(model) = Model::parse(a.bytes()) {
        touch(&model);
        if run_once(&model, &RunOptions::REFERENCE) {
            let auto = RunOptions {
                kernels: auto_kernels(),
                workers: &SingleCore,
            };
            run_once(&model, &auto);
        }
    }
}

/// The `parse` target's body: parse the bytes as given, then with the CRC resealed.
pub fn parse_target(data: &[u8]) {
    let mut a = Aligned::new(data);
    if let Ok(model) = Model::parse(a.bytes()) {
        touch(&model);
    }
    reseal(a.bytes_mut());
    if let Ok(model) = Model::parse(a.bytes()) {
        touch(&model);
    }
}

/// The small valid blob the `run` target's corpus starts from (`examples/make_seed.rs`).
pub const SEED: &[u8] = include_bytes!("../corpus/run/micro.ctd");

/// The `run_patch` target's body: the input is a list of 4-byte patches `[o0, o1, o2, v]` (the
/// byte at offset `u24(o0, o1, o2) mod (64 + meta_len)`, i.e. in the header, meta record or
/// program, becomes `v`, at most 64 patches) applied to [`SEED`]; then as [`run_target`]. Small
/// inputs that all land in the program make libFuzzer much faster than mutating the 160 KiB blob.
pub fn patch_target(data: &[u8]) {
    let meta_len = u64::from_le_bytes(SEED[32..40].try_into().unwrap()) as usize;
    let span = (HEADER_LEN + meta_len).min(SEED.len());
    let mut blob = SEED.to_vec();
    for p in data.chunks_exact(4).take(64) {
        let at = (p[0] as usize | (p[1] as usize) << 8 | (p[2] as usize) << 16) % span;
        blob[at] = p[3];
    }
    run_target(&blob);
}
