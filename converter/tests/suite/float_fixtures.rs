//! The Rust float executor against the PyTorch reference on the `tiny` fixtures
//! (`reference/fixtures.py`, seed 0): every named tensor within 1e-4 relative L2, the final depth
//! within 1e-3 relative at every pixel; on `tiny` (the default init, near-uniform CTA rows) and on
//! `tiny-sharp` (sharp CTA rows: `export.py --sharp-cta`, f16 weights, `tiny`'s frames), on which
//! a broken attention fails these checks (`tests/cta_broken_variants.rs`).

use crate::float_check;

use ctadepth_converter::checkpoint::DType;
use ctadepth_converter::Checkpoint;
use float_check::{fixture_dir, read, run_checkpoint, run_fixture, worst_named_error};

#[test]
fn every_named_tensor_matches_pytorch() {
    check_every_named_tensor("tiny");
}

#[test]
fn every_named_tensor_matches_pytorch_with_sharp_attention() {
    check_every_named_tensor("tiny-sharp");
}

fn check_every_named_tensor(set: &str) {
    let outputs = run_fixture(set);
    let (worst, name, checked) = worst_named_error(set, &outputs);
    eprintln!("{set}: {checked} tensors, worst {worst:.2e} ({name})");
    assert!(worst <= 1e-4, "{set}: {name}: relative L2 error {worst:.3e} > 1e-4");
    assert!(checked >= 40, "only {checked} tensors compared");
}

#[test]
fn final_depth_matches_pytorch_at_every_pixel() {
    check_final_depth("tiny");
}

#[test]
fn final_depth_matches_pytorch_at_every_pixel_with_sharp_attention() {
    check_final_depth("tiny-sharp");
}

fn check_final_depth(set: &str) {
    let outputs = run_fixture(set);
    let got = &outputs["final/depth"];
    let want = read(&fixture_dir(set).join("expected/final/depth.npy"));
    assert_eq!(got.len(), want.len());
    let mut worst = 0.0f64;
    for (g, w) in got.iter().zip(want.iter()) {
        let (g, w) = (*g as f64, *w as f64);
        assert!(w > 0.0, "the fixture's random network must keep depth positive");
        worst = worst.max((g - w).abs() / w.abs());
    }
    eprintln!("{set}: final depth worst relative error {worst:.2e}");
    assert!(worst <= 1e-3, "{set}: final depth relative error {worst:.3e} > 1e-3");
}

#[test]
fn the_fixture_exercises_the_refiner() {
    // A fixture whose refiner changes nothing would test nothing after the first warp.
    let outputs = run_fixture("tiny");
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
    let ckpt = Checkpoint::from_path(&fixture_dir("tiny").join("weights.safetensors")).unwrap();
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
