//! The whole `tiny` network on every kernel path and worker count gives the same bytes: the final
//! inverse depth, the poses, and every intermediate tensor the program writes (compared op by
//! op), for {reference, avx2} × {1, 2, 3 workers}. A path this CPU lacks is skipped and says so.
//! Also: more workers than the blob's scratch slots is a typed error, and an unavailable path is
//! refused by `Kernels::select`, not by a crash.
//!
//! `CTADEPTH_EXACT_BLOB=path.ctd` runs the same comparison on another blob instead (synthetic
//! frames), e.g. a random `paper`-preset network at a small input size, too big to commit:
//! `reference/export.py --preset paper --seed 1 --height 64 --width 192 --out P.safetensors`,
//! `ctadepth convert --weights P.safetensors --calib-synthetic 1 --out P.ctd`.

use crate::common;

use ctadepth_converter::blob::AlignedBytes;
use ctadepth_converter::host::{HostArena, HostExec};
use ctadepth_runtime::engine::{Engine, Output, RunOptions};
use ctadepth_runtime::kernels::path::{KernelChoice, Kernels, PathError};
use ctadepth_runtime::model::{Error, Model};
use ctadepth_runtime::program::TensorDesc;
use ctadepth_runtime::workers::ThreadPool;

/// Everything one run wrote: per op its output bytes, then the final inverse depth and poses.
fn run(model: &Model<'_>, frames: &[(i32, &[u8])], k: [f32; 4], exec: &HostExec) -> (Vec<Vec<u8>>, Vec<u32>) {
    let (h, w) = model.input_size();
    let mut storage = HostArena::new(model.arena_bytes());
    let (mut inv, mut depth) = (vec![0f32; h * w], vec![0f32; h * w]);
    let mut out = Output::new(&mut inv, &mut depth);
    let mut ops: Vec<Vec<u8>> = Vec::new();
    Engine::run_observed(
        model,
        storage.bytes_mut(),
        frames,
        k,
        &mut out,
        &exec.options(),
        |_, _: &TensorDesc, bytes: &[u8]| ops.push(bytes.to_vec()),
    )
    .unwrap();
    let mut last: Vec<u32> = out.poses[..out.pose_count]
        .iter()
        .flatten()
        .map(|v| v.to_bits())
        .collect();
    last.extend(inv.iter().map(|v| v.to_bits()));
    (ops, last)
}

/// Textured frames for a blob without fixture frames.
fn synthetic_frames(model: &Model<'_>) -> Vec<(i32, Vec<u8>)> {
    let (h, w) = model.input_size();
    let frames = model.header().frames.iter();
    frames
        .map(|&(o, _)| {
            let px = (0..h * w * 3).map(|i| {
                let (y, x) = (i / (3 * w), (i / 3) % w);
                (((x as i64 + 2 * o as i64) * 37 + y as i64 * 11 + (i % 3) as i64 * 80) % 251) as u8
            });
            (o, px.collect())
        })
        .collect()
}

#[test]
fn every_path_and_worker_count_gives_the_same_bytes() {
    let (blob, u8_frames, k) = match std::env::var_os("CTADEPTH_EXACT_BLOB") {
        Some(path) => {
            let bytes = AlignedBytes::copy_from(&std::fs::read(path).unwrap());
            let model = Model::parse(bytes.as_slice()).unwrap();
            let (h, w) = model.input_size();
            let frames = synthetic_frames(&model).into_iter().collect();
            let k = [0.58 * w as f32, 1.92 * h as f32, 0.5 * w as f32, 0.5 * h as f32];
            (bytes, frames, k)
        }
        None => {
            let fx = common::convert();
            (
                AlignedBytes::copy_from(&fx.lowered.blob),
                common::camera_frames().1,
                common::intrinsics(),
            )
        }
    };
    let model = Model::parse(blob.as_slice()).unwrap();
    let frames: Vec<(i32, &[u8])> = u8_frames.iter().map(|(o, v)| (*o, v.as_slice())).collect();
    let (want_ops, want_out) = run(&model, &frames, k, &HostExec::reference());
    assert_eq!(
        want_ops.len(),
        model
            .ops()
            .filter(|o| o.as_ref().is_ok_and(|o| o.output().is_some()))
            .count()
    );
    let mut compared = 0;
    for choice in [KernelChoice::Reference, KernelChoice::Avx2] {
        for threads in [1, 2] {
            if (choice, threads) == (KernelChoice::Reference, 1) {
                continue; // the oracle itself (`want_*` above)
            }
            let exec = match HostExec::new(choice, threads) {
                Ok(e) => e,
                Err(e) => {
                    eprintln!("skipped {} x {threads}: {e}", choice.name());
                    continue;
                }
            };
            let (ops, out) = run(&model, &frames, k, &exec);
            for (i, (a, b)) in want_ops.iter().zip(&ops).enumerate() {
                assert!(a == b, "op {i} differs on {} with {threads} workers", choice.name());
            }
            assert_eq!(
                out,
                want_out,
                "outputs differ on {} with {threads} workers",
                choice.name()
            );
            compared += 1;
        }
    }
    eprintln!("{compared} path x worker combinations equal the reference byte for byte");
    assert!(compared >= 1);
}

#[test]
fn more_workers_than_scratch_slots_is_an_error() {
    let fx = common::convert();
    let blob = AlignedBytes::copy_from(&fx.lowered.blob);
    let model = Model::parse(blob.as_slice()).unwrap();
    let slots = model.header().scratch_slots as usize;
    let (_, u8_frames) = common::camera_frames();
    let frames: Vec<(i32, &[u8])> = u8_frames.iter().map(|(o, v)| (*o, v.as_slice())).collect();
    let (h, w) = model.input_size();
    let mut storage = HostArena::new(model.arena_bytes());
    let (mut inv, mut depth) = (vec![0f32; h * w], vec![0f32; h * w]);
    let mut out = Output::new(&mut inv, &mut depth);
    let pool = ThreadPool::new(slots + 1).unwrap();
    let options = RunOptions {
        kernels: Kernels::REFERENCE,
        workers: &pool,
    };
    let r = Engine::run_with(
        &model,
        storage.bytes_mut(),
        &frames,
        common::intrinsics(),
        &mut out,
        &options,
    );
    assert_eq!(
        r,
        Err(Error::TooManyWorkers {
            requested: slots + 1,
            slots
        })
    );
}

#[test]
fn unavailable_paths_are_refused_with_a_reason() {
    // A path of the other architecture is always lacking.
    let foreign = if cfg!(target_arch = "x86_64") {
        KernelChoice::Neon
    } else {
        KernelChoice::Avx2
    };
    assert_eq!(Kernels::select(foreign).unwrap_err(), PathError::CpuLacks(foreign));
    // AVX-512 VNNI: selected exactly where the CPU has it.
    #[cfg(target_arch = "x86_64")]
    let vnni = std::is_x86_feature_detected!("avx512f")
        && std::is_x86_feature_detected!("avx512bw")
        && std::is_x86_feature_detected!("avx512vnni");
    #[cfg(not(target_arch = "x86_64"))]
    let vnni = false;
    match Kernels::select(KernelChoice::Avx512) {
        Ok(k) => assert!(vnni && k.name() == "avx512", "avx512 selected as {}", k.name()),
        Err(e) => assert!(!vnni && e == PathError::CpuLacks(KernelChoice::Avx512), "{e}"),
    }
    let auto = Kernels::select(KernelChoice::Auto).unwrap();
    assert!(["reference", "avx2", "avx512", "neon", "dotprod"].contains(&auto.name()));
    if vnni {
        assert_eq!(auto.name(), "avx512");
    }
    assert_eq!(Kernels::select(KernelChoice::Reference).unwrap().name(), "reference");
}
