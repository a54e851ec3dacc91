//! Corrupted blobs: truncated, bit-flipped programs (CRC recomputed so the program decoder and
//! the validation see the garbage) and random programs never make `Model::parse` or
//! `Engine::run` panic.

use crate::common;

use ctadepth_converter::blob::{AlignedBytes, BlobWriter};
use ctadepth_converter::host::HostArena;
use ctadepth_runtime::engine::{Engine, Output, RunOptions};
use ctadepth_runtime::format::{body_checksum, Header, HEADER_LEN};
use ctadepth_runtime::kernels::path::{KernelChoice, Kernels};
use ctadepth_runtime::model::{Error, Model};
use ctadepth_runtime::workers::SingleCore;

fn recrc(bytes: &mut [u8]) {
    let mut h = Header::decode(bytes[..HEADER_LEN].try_into().unwrap());
    h.crc32 = body_checksum(h.version, &bytes[HEADER_LEN..]);
    bytes[..HEADER_LEN].copy_from_slice(&h.encode());
}

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
}

/// The converted fixture, shared by the tests (libtest runs them in parallel).
fn fixture() -> &'static common::Fixture {
    common::convert()
}

/// Runs whole inferences of parsed models on the fixture's frames.
struct Runner {
    frames: Vec<(i32, Vec<u8>)>,
    k: [f32; 4],
    storage: HostArena,
    inv: Vec<f32>,
    depth: Vec<f32>,
}

impl Runner {
    fn new() -> Self {
        let fx = fixture();
        let (_, u8_frames) = common::camera_frames();
        let (h, w) = (
            fx.model.graph().tensors[0].shape[1],
            fx.model.graph().tensors[0].shape[2],
        );
        Self {
            frames: u8_frames.into_iter().collect(),
            k: common::intrinsics(),
            storage: HostArena::new(fx.lowered.report.arena_bytes * 2),
            inv: vec![0f32; h * w],
            depth: vec![0f32; h * w],
        }
    }

    /// `Engine::run` (the reference kernels) on the whole arena, or on `arena_range` of it.
    fn run(
        &mut self,
        model: &Model<'_>,
        arena_range: Option<std::ops::Range<usize>>,
        frames: std::ops::Range<usize>,
        k: [f32; 4],
    ) -> Result<(), Error> {
        self.run_on(model, arena_range, frames, k, Kernels::REFERENCE)
    }

    /// [`Runner::run`] on kernel path `kernels`.
    fn run_on(
        &mut self,
        model: &Model<'_>,
        arena_range: Option<std::ops::Range<usize>>,
        frames: std::ops::Range<usize>,
        k: [f32; 4],
        kernels: Kernels,
    ) -> Result<(), Error> {
        let frames: Vec<(i32, &[u8])> = self.frames[frames].iter().map(|(o, v)| (*o, v.as_slice())).collect();
        let arena = self.storage.bytes_mut();
        let arena = match arena_range {
            Some(r) => &mut arena[r],
            None => arena,
        };
        let mut out = Output::new(&mut self.inv, &mut self.depth);
        let options = RunOptions {
            kernels,
            workers: &SingleCore,
        };
        Engine::run_with(model, arena, &frames, k, &mut out, &options).map(|_| ())
    }
}

#[test]
fn truncated_blobs_are_refused() {
    let good = &fixture().lowered.blob;
    // 1000 cut points spread over the blob, plus the edges.
    let cuts = (0..1000)
        .map(|i| i * good.len() / 1000)
        .chain([1, 63, 64, 65, good.len() - 1]);
    for cut in cuts {
        assert!(
            Model::parse(AlignedBytes::copy_from(&good[..cut]).as_slice()).is_err(),
            "blob cut at {cut} bytes accepted"
        );
    }
}

/// `count` programs with 1-3 random bit flips each (CRC recomputed, so the program decoder and
/// the validation see the garbage): parsing never panics, and every corrupted program that still
/// validates is also run (a whole inference each), up to 10 of them, to bound the test's time:
/// the first on the reference kernels (about 6 s), the others on the fastest path of this CPU
/// (its `unsafe` SIMD code on garbage that passed validation).
fn bit_flipped_programs_never_panic(seed: u64, count: usize) {
    let good = &fixture().lowered.blob;
    let (prog_start, prog_len) = {
        let aligned = AlignedBytes::copy_from(good);
        let view = ctadepth_runtime::format::BlobView::parse(aligned.as_slice()).unwrap();
        (
            view.program().as_ptr() as usize - view.bytes().as_ptr() as usize,
            view.program().len(),
        )
    };
    const MAX_RUNS: usize = 10;
    let mut runner = Runner::new();
    let k = runner.k;
    let all = 0..runner.frames.len();
    let auto = Kernels::select(KernelChoice::Auto).unwrap();
    let mut rng = Rng(seed);
    let mut parsed = 0;
    let mut bytes = good.clone();
    for _ in 0..count {
        bytes.copy_from_slice(good);
        for _ in 0..1 + rng.next() % 3 {
            let at = prog_start + (rng.next() as usize) % prog_len;
            bytes[at] ^= 1 << (rng.next() % 8);
        }
        recrc(&mut bytes);
        let b = AlignedBytes::copy_from(&bytes);
        if let Ok(model) = Model::parse(b.as_slice()) {
            parsed += 1;
            if parsed <= MAX_RUNS {
                let kernels = if parsed == 1 { Kernels::REFERENCE } else { auto };
                let _ = runner.run_on(&model, None, all.clone(), k, kernels);
            }
        }
    }
    eprintln!(
        "{parsed} of {count} bit-flipped programs still validated (the first {MAX_RUNS} ran without panicking: 1 on the reference, the others on {})",
        auto.name()
    );
}

// The 1000 corrupted programs in two halves, so that libtest runs them on two threads.
#[test]
fn bit_flipped_programs_never_panic_first_half() {
    bit_flipped_programs_never_panic(0x9e37_79b9_7f4a_7c15, 500);
}

#[test]
fn bit_flipped_programs_never_panic_second_half() {
    bit_flipped_programs_never_panic(0x2545_f491_4f6c_dd1d, 500);
}

#[test]
fn random_programs_are_refused() {
    let config = ctadepth_converter::Checkpoint::from_path(&common::dir().join("weights.safetensors"))
        .unwrap()
        .config;
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let lens = [0usize, 1, 7, 64, 500, 4096]
        .into_iter()
        .chain((0..500).map(|i| 1 + (i * 37) % 5000));
    for len in lens {
        let program: Vec<u8> = (0..len).map(|_| rng.next() as u8).collect();
        let blob = BlobWriter::new(config.clone(), 1024, 16).finish(&program).unwrap();
        let aligned = AlignedBytes::copy_from(&blob);
        assert!(
            Model::parse(aligned.as_slice()).is_err(),
            "random program of {len} bytes accepted"
        );
    }
}

#[test]
fn run_time_errors_are_typed() {
    let b = AlignedBytes::copy_from(&fixture().lowered.blob);
    let model = Model::parse(b.as_slice()).unwrap();
    let mut runner = Runner::new();
    let (k, n) = (runner.k, runner.frames.len());
    assert!(matches!(
        runner.run(&model, Some(0..10), 0..n, k),
        Err(Error::ArenaTooSmall { .. })
    ));
    assert!(matches!(runner.run(&model, None, 1..n, k), Err(Error::Frames)));
    assert!(matches!(
        runner.run(&model, None, 0..n, [f32::NAN, 1.0, 1.0, 1.0]),
        Err(Error::BadIntrinsics)
    ));
    let len = runner.storage.bytes_mut().len();
    assert!(matches!(
        runner.run(&model, Some(1..len), 0..n, k),
        Err(Error::ArenaMisaligned) | Err(Error::ArenaTooSmall { .. })
    ));
}
