//! Whole-network benchmark: one inference of the `tiny` fixture (96×288 input, 4 frames) through
//! the integer engine, on the reference and AVX2 kernel paths with 1 and 2 worker threads.
//!
//! The blob is made in memory the way `converter/tests/suite/common/mod.rs` does (load the fixture
//! checkpoint, calibrate the float model on the fixture frames, lower); nothing is read but the
//! fixture files. Throughput is `Elements(1)`: criterion's `elem/s` is inferences per second.
//! The reference path takes about 2 s per inference, so the defaults are 10 samples; override
//! with `--sample-size` / `--measurement-time`.
//!
//! Run: `cargo bench --bench network` or, one path only, `cargo bench --bench network -- avx2`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use ndarray::{Array3, ArrayD};
use ndarray_npy::ReadNpyExt;

use ctadepth_converter::blob::AlignedBytes;
use ctadepth_converter::calibrate::{Calibration, ClipMethod};
use ctadepth_converter::graph;
use ctadepth_converter::host::{frame_to_u8, HostArena, HostExec};
use ctadepth_converter::lower::lower;
use ctadepth_converter::{Checkpoint, FloatInputs, FloatModel};
use ctadepth_runtime::engine::{Engine, Output};
use ctadepth_runtime::kernels::path::KernelChoice;
use ctadepth_runtime::model::Model;

fn fixture_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tiny")
}

/// The fixture frames (offsets −2 … 1), float `[3, H, W]` in [0, 1], through `transform`.
fn frames(transform: impl Fn(f32) -> f32) -> BTreeMap<i32, Array3<f32>> {
    [-2, -1, 0, 1]
        .into_iter()
        .map(|o| {
            let f = std::fs::File::open(fixture_dir().join(format!("frame{o}.npy"))).expect("fixture frame");
            let a: Array3<f32> = ArrayD::<f32>::read_npy(f)
                .expect("npy frame")
                .into_dimensionality()
                .expect("3-D frame");
            (o, a.mapv(&transform))
        })
        .collect()
}

fn intrinsics() -> [f32; 4] {
    let k: Vec<f32> = std::fs::read_to_string(fixture_dir().join("intrinsics.txt"))
        .expect("fixture intrinsics")
        .trim()
        .split(',')
        .map(|v| v.parse().expect("intrinsic"))
        .collect();
    [k[0], k[1], k[2], k[3]]
}

/// The `tiny` fixture as a blob (as `converter/tests/suite/common/mod.rs::convert`).
fn tiny_blob() -> AlignedBytes {
    let ckpt = Checkpoint::from_path(&fixture_dir().join("weights.safetensors")).expect("checkpoint");
    let model = FloatModel::new(graph::build(&ckpt.config), &ckpt).expect("float model");
    let k = intrinsics();
    let calib: Vec<FloatInputs> = [(0.9f32, 0.05f32), (1.1, -0.05), (1.0, 0.0), (0.8, 0.1)]
        .iter()
        .map(|&(g, b)| FloatInputs {
            frames: frames(|v| (v * g + b).clamp(0.0, 1.0)),
            intrinsics: k,
        })
        .collect();
    let cal = Calibration::collect(&model, &calib).expect("calibration");
    let lowered = lower(model.graph(), &ckpt, &cal, ClipMethod::MinMax).expect("lowering");
    AlignedBytes::copy_from(&lowered.blob)
}

fn bench_network(c: &mut Criterion) {
    let blob = tiny_blob();
    let model = Model::parse(blob.as_slice()).expect("blob parses");
    let (h, w) = model.input_size();
    // Frames on the engine's u8 camera grid, in offset order.
    let u8_frames: Vec<(i32, Vec<u8>)> = frames(|v| v).iter().map(|(o, f)| (*o, frame_to_u8(f))).collect();
    let refs: Vec<(i32, &[u8])> = u8_frames.iter().map(|(o, v)| (*o, v.as_slice())).collect();
    let k = intrinsics();
    let mut arena = HostArena::new(model.arena_bytes());
    let (mut inv, mut depth) = (vec![0f32; h * w], vec![0f32; h * w]);

    let mut group = c.benchmark_group(format!("network/tiny_{h}x{w}"));
    group.throughput(Throughput::Elements(1)); // elements = inferences
    for (choice, threads) in [
        (KernelChoice::Reference, 1),
        (KernelChoice::Reference, 2),
        (KernelChoice::Avx2, 1),
        (KernelChoice::Avx2, 2),
    ] {
        let exec = match HostExec::new(choice, threads) {
            Ok(e) => e,
            Err(e) => {
                eprintln!("skipping {} with {threads} threads: {e}", choice.name());
                continue;
            }
        };
        let options = exec.options();
        group.bench_function(format!("{}/{threads}t", choice.name()), |b| {
            b.iter(|| {
                let mut out = Output::new(&mut inv, &mut depth);
                Engine::run_with(&model, arena.bytes_mut(), &refs, k, &mut out, &options).expect("engine run");
                std::hint::black_box(out.pose_count);
            })
        });
    }
    group.finish();
}

fn config() -> Criterion {
    Criterion::default()
        .sample_size(10)
        .warm_up_time(Duration::from_secs(2))
        .measurement_time(Duration::from_secs(5))
}

criterion_group! {
    name = benches;
    config = config();
    targets = bench_network
}
criterion_main!(benches);
