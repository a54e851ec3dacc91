//! The Rust float executor against the PyTorch reference on the `tiny` fixture
//! (`reference/fixtures.py`, seed 0): every named tensor within 1e-4 relative L2, the final depth
//! within 1e-3 relative at every pixel.

use ctadepth_converter::checkpoint::DType;
use ctadepth_converter::graph;
use ctadepth_converter::{Checkpoint, FloatInputs, FloatModel};
use ndarray::{Array3, ArrayD};
use ndarray_npy::ReadNpyExt;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

fn fixture_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/tiny")
}

fn read(path: &Path) -> ArrayD<f32> {
    let f = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    ArrayD::<f32>::read_npy(f).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn intrinsics(dir: &Path) -> [f32; 4] {
    let text = std::fs::read_to_string(dir.join("intrinsics.txt")).unwrap();
    let v: Vec<f32> = text.trim().split(',').map(|s| s.trim().parse().unwrap()).collect();
    [v[0], v[1], v[2], v[3]]
}

fn run_fixture() -> BTreeMap<String, Array3<f32>> {
    let ckpt = Checkpoint::from_path(&fixture_dir().join("weights.safetensors")).unwrap();
    run_checkpoint(&ckpt)
}

fn run_checkpoint(ckpt: &Checkpoint) -> BTreeMap<String, Array3<f32>> {
    let dir = fixture_dir();
    let model = FloatModel::new(graph::build(&ckpt.config), ckpt).unwrap();
    let mut frames = BTreeMap::new();
    for o in ckpt.config.frame_offsets().iter() {
        let a = read(&dir.join(format!("frame{o}.npy")));
        frames.insert(*o, a.into_dimensionality().unwrap());
    }
    model
        .run(&FloatInputs {
            frames,
            intrinsics: intrinsics(&dir),
        })
        .unwrap()
}

fn rel_l2(a: &[f32], b: &[f32]) -> f64 {
    let num: f64 = a.iter().zip(b).map(|(x, y)| (*x as f64 - *y as f64).powi(2)).sum();
    let den: f64 = b.iter().map(|y| (*y as f64).powi(2)).sum();
    (num / den.max(1e-30)).sqrt()
}

#[test]
fn every_named_tensor_matches_pytorch() {
    let outputs = run_fixture();
    let expected_dir = fixture_dir().join("expected");
    let mut worst = (0.0f64, String::new());
    let mut checked = 0;
    for (name, got) in &outputs {
        let path = expected_dir.join(format!("{name}.npy"));
        assert!(path.exists(), "the reference wrote no {name}");
        let want = read(&path);
        let want: Vec<f32> = want.iter().copied().collect();
        let got: Vec<f32> = got.iter().copied().collect();
        assert_eq!(got.len(), want.len(), "{name}: element count");
        let e = rel_l2(&got, &want);
        eprintln!("{name:<24} rel L2 {e:.2e}");
        assert!(e <= 1e-4, "{name}: relative L2 error {e:.3e} > 1e-4");
        if e > worst.0 {
            worst = (e, name.clone());
        }
        checked += 1;
    }
    eprintln!("{checked} tensors, worst {:.2e} ({})", worst.0, worst.1);
    assert!(checked >= 40, "only {checked} tensors compared");
}

#[test]
fn final_depth_matches_pytorch_at_every_pixel() {
    let outputs = run_fixture();
    let got = &outputs["final/depth"];
    let want = read(&fixture_dir().join("expected/final/depth.npy"));
    assert_eq!(got.len(), want.len());
    let mut worst = 0.0f64;
    for (g, w) in got.iter().zip(want.iter()) {
        let (g, w) = (*g as f64, *w as f64);
        assert!(w > 0.0, "the fixture's random network must keep depth positive");
        worst = worst.max((g - w).abs() / w.abs());
    }
    eprintln!("final depth worst relative error {worst:.2e}");
    assert!(worst <= 1e-3, "final depth relative error {worst:.3e} > 1e-3");
}

#[test]
fn the_fixture_exercises_the_refiner() {
    // A fixture whose refiner changes nothing would test nothing after the first warp.
    let outputs = run_fixture();
    let change = |a: &str, b: &str| {
        let (a, b) = (&outputs[a], &outputs[b]);
        let num: f32 = a.iter().zip(b.iter()).map(|(x, y)| (x - y).abs()).sum();
        num / b.iter().map(|y| y.abs()).sum::<f32>()
    };
    for s in 1..=3 {
        let prev = if s == 1 {
            "init".to_string()
        } else {
            format!("stage{}", s - 1)
        };
        let d = change(&format!("stage{s}/invdepth"), &format!("{prev}/invdepth"));
        assert!(d > 1e-2, "stage {s} moved inverse depth by only {d:.2e} (relative L1)");
        for o in [-1, 1] {
            let p = change(&format!("stage{s}/pose{o}"), &format!("{prev}/pose{o}"));
            assert!(p > 1e-3, "stage {s} moved pose {o} by only {p:.2e}");
        }
    }
    let inv = &outputs["stage3/invdepth"];
    assert!(
        inv.iter().all(|v| *v > 0.0),
        "inverse depth must stay positive for the warps to mean something"
    );
}

#[test]
fn an_f16_checkpoint_runs_the_same_network() {
    let ckpt = Checkpoint::from_path(&fixture_dir().join("weights.safetensors")).unwrap();
    let tensors: Vec<_> = ckpt
        .keys()
        .map(|k| (k.to_string(), ckpt.get(k).unwrap().clone()))
        .collect();
    let half = Checkpoint::from_bytes(&Checkpoint::write(&ckpt.config, &tensors, DType::F16).unwrap()).unwrap();
    assert_eq!(half.dtype, DType::F16);
    let (a, b) = (run_checkpoint(&ckpt), run_checkpoint(&half));
    // Weights rounded to 11 significant bits: the depth moves by about 2e-4 relative.
    let (x, y) = (&a["final/depth"], &b["final/depth"]);
    let worst = x
        .iter()
        .zip(y.iter())
        .map(|(p, q)| ((p - q) / p).abs())
        .fold(0.0f32, f32::max);
    eprintln!("f16 vs f32 final depth: worst relative difference {worst:.2e}");
    assert!(
        worst > 0.0,
        "f16 rounding must be visible (otherwise the test proves nothing)"
    );
    assert!(worst < 2e-3, "{worst}");
}
