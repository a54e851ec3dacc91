//! The whole bundled `tiny` network gives the same bytes on every kernel path, worker count and
//! architecture: the output bytes of every op the program runs, the final inverse depth and the
//! poses are hashed and compared with hashes committed in `tests/fixtures/exact/` (made on
//! x86-64 by the reference kernels on one core). The same test runs on x86-64 (`cargo test`) and
//! on Arm64 under `qemu-aarch64` (`.ci/arm64`, on a NEON-only and on a dot-product core), so
//! passing on both proves x86 and Arm bytes identical, op by op. A path this CPU lacks is skipped
//! and says so.
//!
//! Regenerate the fixture (after a change of the blob format or of the bundled model) with
//! `scripts/exact_fixture.sh`: it converts the blob and runs this test with
//! `CTADEPTH_BLESS=1`, which writes the hashes from the reference path instead of comparing.

mod support;

use std::fmt::Write as _;

use ctadepth_runtime::engine::{Engine, Output, RunOptions};
use ctadepth_runtime::kernels::path::{KernelChoice, Kernels, PathError};
use ctadepth_runtime::model::Model;
use ctadepth_runtime::program::TensorDesc;
use ctadepth_runtime::workers::{SingleCore, ThreadPool, Workers};
use support::fixture::{as_bytes_mut, dir, fnv1a, Exact};

/// The hash lines of one run: `op <index> <hash>` per op, then the inverse depth and poses.
fn run(model: &Model<'_>, frames: &[(i32, &[u8])], k: [f32; 4], options: &RunOptions<'_>) -> String {
    let (h, w) = model.input_size();
    let mut arena = vec![0u128; model.arena_bytes().div_ceil(16).max(1)];
    let (mut inv, mut depth) = (vec![0f32; h * w], vec![0f32; h * w]);
    let mut out = Output::new(&mut inv, &mut depth);
    let mut lines = String::new();
    Engine::run_observed(
        model,
        as_bytes_mut(&mut arena),
        frames,
        k,
        &mut out,
        options,
        |op, _: &TensorDesc, bytes: &[u8]| writeln!(lines, "op {op} {:016x}", fnv1a(bytes)).unwrap(),
    )
    .unwrap();
    let poses: Vec<u8> = out.poses[..out.pose_count]
        .iter()
        .flatten()
        .flat_map(|v| v.to_bits().to_le_bytes())
        .collect();
    let inv_bytes: Vec<u8> = inv.iter().flat_map(|v| v.to_bits().to_le_bytes()).collect();
    writeln!(lines, "poses {:016x}", fnv1a(&poses)).unwrap();
    writeln!(lines, "inverse_depth {:016x}", fnv1a(&inv_bytes)).unwrap();
    lines
}

#[test]
fn every_path_and_worker_count_matches_the_committed_hashes() {
    let exact = Exact::load();
    let model = Model::parse(exact.blob()).unwrap();
    let frames = exact.frame_refs();
    let k = exact.intrinsics;
    let hashes_path = dir().join("tiny-hashes.txt");

    if std::env::var_os("CTADEPTH_BLESS").is_some() {
        let lines = run(&model, &frames, k, &RunOptions::REFERENCE);
        std::fs::write(&hashes_path, lines).unwrap();
        println!("wrote {}", hashes_path.display());
        return;
    }
    let expected = std::fs::read_to_string(&hashes_path).unwrap();
    let ops = model.header().op_count;

    // `CTADEPTH_SKIP_REFERENCE=1` leaves the reference path out, for an emulated run (.ci/arm64):
    // the reference kernels are portable code without a CPU-dependent instruction, which the
    // native run checks against the same hashes, and they are the slowest under emulation.
    let skip_reference = std::env::var_os("CTADEPTH_SKIP_REFERENCE").is_some();
    let pool = ThreadPool::new(2).unwrap();
    let mut ran = Vec::new();
    for choice in KernelChoice::ALL {
        if skip_reference && choice == KernelChoice::Reference {
            println!("skipped reference: CTADEPTH_SKIP_REFERENCE (portable code, checked by the native run)");
            continue;
        }
        let kernels = match Kernels::select(choice) {
            Ok(k) => k,
            Err(e @ PathError::CpuLacks(_)) => {
                println!("skipped {}: {e}", choice.name());
                continue;
            }
        };
        // Auto is one of the others; the reference on two workers is covered by the engine tests
        // and costs the most (emulated), so the reference runs on one core only.
        if choice == KernelChoice::Auto {
            continue;
        }
        let worker_sets: &[&dyn Workers] = if choice == KernelChoice::Reference {
            &[&SingleCore]
        } else {
            &[&SingleCore, &pool]
        };
        for &workers in worker_sets {
            let got = run(&model, &frames, k, &RunOptions { kernels, workers });
            assert_eq!(
                got.lines().count(),
                expected.lines().count(),
                "hash fixture is not of this blob"
            );
            let first_diff = expected.lines().zip(got.lines()).find(|(e, g)| e != g);
            assert!(
                first_diff.is_none(),
                "{} with {} worker(s): first differing line: expected `{}`, got `{}`",
                kernels.name(),
                workers.count(),
                first_diff.unwrap().0,
                first_diff.unwrap().1
            );
            ran.push(format!("{}x{}", kernels.name(), workers.count()));
        }
    }
    println!("identical bytes, {ops} ops: {}", ran.join(", "));
}
