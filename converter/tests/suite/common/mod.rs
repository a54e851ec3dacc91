//! Shared by the integer-runtime tests: the `tiny` fixture (or `tiny-sharp`, the same network with
//! sharp CTA attention, on `tiny`'s frames) converted to a blob.
#![allow(dead_code)]

use ctadepth_converter::calibrate::{Calibration, ClipMethod};
use ctadepth_converter::graph;
use ctadepth_converter::host::frame_to_u8;
use ctadepth_converter::lower::{lower, Lowered};
use ctadepth_converter::{Checkpoint, FloatInputs, FloatModel};
use ndarray::{Array3, ArrayD};
use ndarray_npy::ReadNpyExt;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

pub fn dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/tiny")
}

pub fn frames(transform: impl Fn(f32) -> f32) -> BTreeMap<i32, Array3<f32>> {
    [-2, -1, 0, 1]
        .into_iter()
        .map(|o| {
            let f = std::fs::File::open(dir().join(format!("frame{o}.npy"))).unwrap();
            let a: Array3<f32> = ArrayD::<f32>::read_npy(f).unwrap().into_dimensionality().unwrap();
            (o, a.mapv(&transform))
        })
        .collect()
}

pub fn intrinsics() -> [f32; 4] {
    let k: Vec<f32> = std::fs::read_to_string(dir().join("intrinsics.txt"))
        .unwrap()
        .trim()
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    [k[0], k[1], k[2], k[3]]
}

/// The fixture frames on the camera grid: float `[3, H, W]` (u8 / 255) and u8 HWC.
pub fn camera_frames() -> (BTreeMap<i32, Array3<f32>>, BTreeMap<i32, Vec<u8>>) {
    let f = frames(|v| (v * 255.0).round().clamp(0.0, 255.0) / 255.0);
    let u = f.iter().map(|(o, a)| (*o, frame_to_u8(a))).collect();
    (f, u)
}

pub struct Fixture {
    pub model: FloatModel,
    pub lowered: Lowered,
}

/// The `tiny` fixture converted (once per test process).
pub fn convert() -> &'static Fixture {
    convert_set("tiny")
}

/// Fixture set `set` (`tiny` or `tiny-sharp`) converted, once per test process: the conversion
/// (float calibration on four inputs, lowering) is the same for every test that reads it.
pub fn convert_set(set: &str) -> &'static Fixture {
    static TINY: OnceLock<Fixture> = OnceLock::new();
    static SHARP: OnceLock<Fixture> = OnceLock::new();
    let cell = match set {
        "tiny" => &TINY,
        "tiny-sharp" => &SHARP,
        _ => panic!("no fixture set {set} in the tests"),
    };
    cell.get_or_init(|| convert_uncached(set))
}

/// Fixture set `set` of `tests/fixtures/` (its weights; the frames and intrinsics are `tiny`'s).
fn convert_uncached(set: &str) -> Fixture {
    let ckpt = Checkpoint::from_path(&dir().join("..").join(set).join("weights.safetensors")).unwrap();
    let model = FloatModel::new(graph::build(&ckpt.config), &ckpt).unwrap();
    let k = intrinsics();
    let calib: Vec<FloatInputs> = [(0.9f32, 0.05f32), (1.1, -0.05), (1.0, 0.0), (0.8, 0.1)]
        .iter()
        .map(|&(g, b)| FloatInputs {
            frames: frames(|v| (v * g + b).clamp(0.0, 1.0)),
            intrinsics: k,
        })
        .collect();
    let cal = Calibration::collect(&model, &calib).unwrap();
    let lowered = lower(model.graph(), &ckpt, &cal, ClipMethod::MinMax).unwrap();
    Fixture { model, lowered }
}
