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

use std::fmt::Write as _;
use std::path::PathBuf;

use ctadepth_runtime::engine::{Engine, Output, RunOptions};
use ctadepth_runtime::kernels::path::{KernelChoice, Kernels, PathError};
use ctadepth_runtime::model::Model;
use ctadepth_runtime::program::TensorDesc;
use ctadepth_runtime::workers::{SingleCore, ThreadPool, Workers};

fn fixture_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/exact")
}

/// FNV-1a, 64 bits: enough to tell any changed byte (this is a regression check, not security).
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// Storage for a copy of `bytes` that starts at a multiple of 64 (as a blob in flash does), and
/// the byte offset of that start.
fn aligned(bytes: &[u8]) -> (Vec<u128>, usize) {
    let mut v = vec![0u128; bytes.len().div_ceil(16) + 4];
    let start = (64 - (v.as_ptr() as usize % 64)) % 64;
    as_bytes_mut(&mut v)[start..start + bytes.len()].copy_from_slice(bytes);
    (v, start)
}

fn as_bytes_mut(v: &mut [u128]) -> &mut [u8] {
    // SAFETY: u128 storage viewed as bytes: initialised, exclusively borrowed, same length in bytes.
    unsafe { std::slice::from_raw_parts_mut(v.as_mut_ptr().cast::<u8>(), v.len() * 16) }
}

/// A float32 `(3, H, W)` .npy frame in [0, 1] as u8 HWC (`round(255 · v)`, clamped).
fn frame_u8(name: &str, h: usize, w: usize) -> Vec<u8> {
    let raw = std::fs::read(fixture_dir().join("../tiny").join(name)).unwrap();
    assert_eq!(&raw[..6], b"\x93NUMPY", "{name} is not a .npy file");
    let header_len = u16::from_le_bytes([raw[8], raw[9]]) as usize;
    let header = std::str::from_utf8(&raw[10..10 + header_len]).unwrap();
    assert!(header.contains("'<f4'") && header.contains(&format!("({}, {h}, {w})", 3)), "{header}");
    let data: Vec<f32> = raw[10 + header_len..]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    let mut out = Vec::with_capacity(3 * h * w);
    for p in 0..h * w {
        for c in 0..3 {
            out.push((255.0 * data[c * h * w + p]).round().clamp(0.0, 255.0) as u8);
        }
    }
    out
}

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
    let blob = std::fs::read(fixture_dir().join("tiny.ctd")).unwrap();
    let (mut storage, start) = aligned(&blob);
    let bytes = &as_bytes_mut(&mut storage)[start..start + blob.len()];
    let model = Model::parse(bytes).unwrap();
    let (h, w) = model.input_size();
    let frames: Vec<(i32, Vec<u8>)> = [-2, -1, 0, 1]
        .into_iter()
        .map(|o| (o, frame_u8(&format!("frame{o}.npy"), h, w)))
        .collect();
    let frames: Vec<(i32, &[u8])> = frames.iter().map(|(o, f)| (*o, f.as_slice())).collect();
    let k: Vec<f32> = std::fs::read_to_string(fixture_dir().join("../tiny/intrinsics.txt"))
        .unwrap()
        .trim()
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    let k = [k[0], k[1], k[2], k[3]];
    let hashes_path = fixture_dir().join("tiny-hashes.txt");

    if std::env::var_os("CTADEPTH_BLESS").is_some() {
        let lines = run(&model, &frames, k, &RunOptions::REFERENCE);
        std::fs::write(&hashes_path, lines).unwrap();
        println!("wrote {}", hashes_path.display());
        return;
    }
    let expected = std::fs::read_to_string(&hashes_path).unwrap();
    let ops = model.header().op_count;

    let pool = ThreadPool::new(2).unwrap();
    let mut ran = Vec::new();
    for choice in KernelChoice::ALL {
        let kernels = match Kernels::select(choice) {
            Ok(k) => k,
            Err(e @ (PathError::CpuLacks(_) | PathError::NotBuilt(_))) => {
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
            assert_eq!(got.lines().count(), expected.lines().count(), "hash fixture is not of this blob");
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
