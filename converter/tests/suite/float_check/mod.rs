//! The float fixture check shared by `float_fixtures.rs` and `cta_broken_variants.rs`: run the
//! float executor on a fixture set of `tests/fixtures/` and compare every named tensor with the
//! PyTorch reference's (`expected/`).
#![allow(dead_code)]

use ctadepth_converter::graph::{self, Node};
use ctadepth_converter::{Checkpoint, FloatInputs, FloatModel};
use ndarray::{Array3, ArrayD};
use ndarray_npy::ReadNpyExt;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// `tests/fixtures/<set>/`.
pub fn fixture_dir(set: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/fixtures")
        .join(set)
}

pub fn read(path: &Path) -> ArrayD<f32> {
    let f = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    ArrayD::<f32>::read_npy(f).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The inputs every set shares: `tiny`'s frames and intrinsics.
pub fn inputs(ckpt: &Checkpoint) -> FloatInputs {
    let dir = fixture_dir("tiny");
    let mut frames = BTreeMap::new();
    for o in ckpt.config.frame_offsets().iter() {
        let a = read(&dir.join(format!("frame{o}.npy")));
        frames.insert(*o, a.into_dimensionality().unwrap());
    }
    let text = std::fs::read_to_string(dir.join("intrinsics.txt")).unwrap();
    let v: Vec<f32> = text.trim().split(',').map(|s| s.trim().parse().unwrap()).collect();
    FloatInputs {
        frames,
        intrinsics: [v[0], v[1], v[2], v[3]],
    }
}

pub fn checkpoint(set: &str) -> Checkpoint {
    Checkpoint::from_path(&fixture_dir(set).join("weights.safetensors")).unwrap()
}

pub fn run_fixture(set: &str) -> BTreeMap<String, Array3<f32>> {
    run_checkpoint(&checkpoint(set))
}

pub fn run_checkpoint(ckpt: &Checkpoint) -> BTreeMap<String, Array3<f32>> {
    run_hooked(ckpt, |_, _| {})
}

/// As [`run_checkpoint`], with the float executor's per-node hook.
pub fn run_hooked(ckpt: &Checkpoint, hook: impl FnMut(&Node, &mut Array3<f32>)) -> BTreeMap<String, Array3<f32>> {
    let model = FloatModel::new(graph::build(&ckpt.config), ckpt).unwrap();
    model.run_hooked(&inputs(ckpt), hook).unwrap()
}

pub fn rel_l2(a: &[f32], b: &[f32]) -> f64 {
    let num: f64 = a.iter().zip(b).map(|(x, y)| (*x as f64 - *y as f64).powi(2)).sum();
    let den: f64 = b.iter().map(|y| (*y as f64).powi(2)).sum();
    (num / den.max(1e-30)).sqrt()
}

/// The largest relative L2 error of any named output against set `set`'s PyTorch tensors, its
/// name, and how many tensors were compared.
pub fn worst_named_error(set: &str, outputs: &BTreeMap<String, Array3<f32>>) -> (f64, String, usize) {
    let expected_dir = fixture_dir(set).join("expected");
    let mut worst = (0.0f64, String::new());
    let mut checked = 0;
    for (name, got) in outputs {
        let path = expected_dir.join(format!("{name}.npy"));
        assert!(path.exists(), "the reference wrote no {name}");
        let want: Vec<f32> = read(&path).iter().copied().collect();
        let got: Vec<f32> = got.iter().copied().collect();
        assert_eq!(got.len(), want.len(), "{name}: element count");
        let e = rel_l2(&got, &want);
        if e > worst.0 || checked == 0 {
            worst = (e, name.clone());
        }
        checked += 1;
    }
    (worst.0, worst.1, checked)
}

/// The float model of a checkpoint (for hooks that need the graph's tensor names).
pub fn model(ckpt: &Checkpoint) -> FloatModel {
    FloatModel::new(graph::build(&ckpt.config), ckpt).unwrap()
}
