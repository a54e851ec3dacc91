//! Simulated quantization of the `tiny` fixture network: every tensor rounded to the precision
//! the integer path will store it in (`calibrate::default_precision`), for each clipping method.
//! This measures the storage-precision part of the int8 error and guards the calibration code.

use ctadepth_converter::calibrate::{self, Calibration, ClipMethod};
use ctadepth_converter::graph;
use ctadepth_converter::{Checkpoint, FloatInputs, FloatModel};
use ndarray::{Array3, ArrayD};
use ndarray_npy::ReadNpyExt;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

fn dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/tiny")
}

fn frames(transform: impl Fn(f32, usize) -> f32) -> BTreeMap<i32, Array3<f32>> {
    [-2, -1, 0, 1]
        .into_iter()
        .map(|o| {
            let f = std::fs::File::open(dir().join(format!("frame{o}.npy"))).unwrap();
            let a: Array3<f32> = ArrayD::<f32>::read_npy(f).unwrap().into_dimensionality().unwrap();
            let mut i = 0;
            (
                o,
                a.mapv(|v| {
                    i += 1;
                    transform(v, i)
                }),
            )
        })
        .collect()
}

fn mean_rel(a: &Array3<f32>, b: &Array3<f32>) -> f64 {
    a.iter()
        .zip(b.iter())
        .map(|(x, y)| ((x - y) / y).abs() as f64)
        .sum::<f64>()
        / a.len() as f64
}

#[test]
fn simulated_int8_keeps_the_final_inverse_depth() {
    let ckpt = Checkpoint::from_path(&dir().join("weights.safetensors")).unwrap();
    let model = FloatModel::new(graph::build(&ckpt.config), &ckpt).unwrap();
    let k: Vec<f32> = std::fs::read_to_string(dir().join("intrinsics.txt"))
        .unwrap()
        .trim()
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    let intrinsics = [k[0], k[1], k[2], k[3]];
    // Calibration: photometric variants of the fixture frames; evaluation: the frames themselves.
    let calib: Vec<FloatInputs> = [(0.9f32, 0.05f32), (1.1, -0.05), (1.0, 0.0), (0.8, 0.1)]
        .iter()
        .map(|&(g, b)| FloatInputs {
            frames: frames(|v, _| (v * g + b).clamp(0.0, 1.0)),
            intrinsics,
        })
        .collect();
    let test = FloatInputs {
        frames: frames(|v, i| (v + 0.01 * ((i % 7) as f32 - 3.0) / 3.0).clamp(0.0, 1.0)),
        intrinsics,
    };
    let reference = model.run(&test).unwrap();
    let cal = Calibration::collect(&model, &calib).unwrap();
    let precision = calibrate::default_precision(model.graph());
    let mut errors = Vec::new();
    for method in [ClipMethod::MinMax, ClipMethod::Percentile(99.99), ClipMethod::Mse] {
        let params = cal.params(&precision, method);
        let out = calibrate::simulate(&model, &test, &params).unwrap();
        let e = mean_rel(&out["final/invdepth"], &reference["final/invdepth"]);
        let worst = reference
            .iter()
            .map(|(n, r)| (calibrate::sqnr_db(r, &out[n]), n.clone()))
            .fold((f64::INFINITY, String::new()), |a, b| if b.0 < a.0 { b } else { a });
        eprintln!(
            "{method:?}: final inverse depth mean relative error {:.3} %, worst named tensor {} at {:.1} dB",
            100.0 * e,
            worst.1,
            worst.0
        );
        errors.push(e);
    }
    // Measured about 0.05 % for every method on this fixture: storage precision alone costs a
    // small part of the 2 % the integer path is allowed overall.
    assert!(errors.iter().all(|e| *e < 0.002), "{errors:?}");
}
