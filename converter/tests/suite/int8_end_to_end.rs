//! The `tiny` fixtures converted to int8 blobs and run by the engine, against the float executor
//! on the same (camera-grid) frames: `tiny` (near-uniform CTA attention) and `tiny-sharp` (sharp
//! CTA rows, as after training).

use crate::common;

use ctadepth_converter::blob::AlignedBytes;
use ctadepth_converter::calibrate::sqnr_db;
use ctadepth_converter::host::{dequantize, HostArena};
use ctadepth_converter::FloatInputs;
use ctadepth_runtime::engine::{Engine, Output, RunOptions};
use ctadepth_runtime::model::Model;
use ctadepth_runtime::program::TensorDesc;
use ndarray::Array3;
use std::collections::HashMap;

#[test]
fn int8_engine_matches_float_on_tiny() {
    // Measured 0.236 % (min/max clipping); the budget is 2 %.
    let e = mean_relative_error("tiny");
    assert!(e <= 0.005, "mean relative error {e}");
}

#[test]
fn int8_engine_matches_float_on_tiny_sharp() {
    // Sharp CTA rows put the integer softmax and A·V on peaked rows, not near-uniform ones.
    let e = mean_relative_error("tiny-sharp");
    assert!(e <= SHARP_BOUND, "mean relative error {e}");
}

/// Bound of the sharp fixture's final inverse-depth mean relative error (measured 0.126 %, tiny's
/// 0.231 %: the integer CTA path loses no accuracy on peaked rows).
const SHARP_BOUND: f64 = 0.005;

/// The int8 engine against the float executor on fixture set `set`: the final inverse depth's
/// mean relative error (with every named tensor's SQNR printed), after checking that a second
/// run gives identical bytes.
fn mean_relative_error(set: &str) -> f64 {
    let fx = common::convert_set(set);
    let r = &fx.lowered.report;
    eprintln!(
        "model {} bytes, arena {} bytes (largest live set {}), {} tensors, {} ops",
        r.model_bytes, r.arena_bytes, r.peak_live_bytes, r.tensors, r.ops
    );
    let blob = AlignedBytes::copy_from(&fx.lowered.blob);
    let model = Model::parse(blob.as_slice()).unwrap();
    let (float_frames, u8_frames) = common::camera_frames();
    let k = common::intrinsics();
    let reference = fx
        .model
        .run(&FloatInputs {
            frames: float_frames,
            intrinsics: k,
        })
        .unwrap();
    let g = fx.model.graph();
    let named: HashMap<u32, String> = g.outputs.iter().map(|(n, t)| (t.0 as u32, n.clone())).collect();
    let frames: Vec<(i32, &[u8])> = u8_frames.iter().map(|(o, v)| (*o, v.as_slice())).collect();
    let (h, w) = model.input_size();
    let op_out: Vec<Option<u32>> = model.ops().map(|o| o.unwrap().output()).collect();
    let run = |observe: bool| {
        let mut storage = HostArena::new(model.arena_bytes());
        let arena = storage.bytes_mut();
        let (mut inv, mut depth) = (vec![0f32; h * w], vec![0f32; h * w]);
        let mut out = Output::new(&mut inv, &mut depth);
        let mut got: Vec<(String, Array3<f32>)> = Vec::new();
        let mut hook = |op: u32, d: &TensorDesc, bytes: &[u8]| {
            if !observe {
                return;
            }
            if let Some(name) = op_out[op as usize].and_then(|t| named.get(&t)) {
                got.push((name.clone(), dequantize(d, bytes)));
            }
        };
        Engine::run_observed(&model, arena, &frames, k, &mut out, &RunOptions::REFERENCE, &mut hook).unwrap();
        let poses = out.poses;
        let n = out.pose_count;
        (inv, depth, poses, n, got, arena.to_vec())
    };
    let (inv, _depth, poses, n, got, arena1) = run(true);
    let mut rows: Vec<(f64, String)> = Vec::new();
    for (name, t) in &got {
        if let Some(r) = reference.get(name) {
            rows.push((sqnr_db(r, t), name.clone()));
        }
    }
    rows.sort_by(|a, b| a.0.partial_cmp(&b.0).unwrap());
    for (s, name) in &rows {
        eprintln!("{name:<40} {s:7.1} dB");
    }
    let fref = &reference["final/invdepth"];
    let e: f64 = fref
        .iter()
        .zip(&inv)
        .map(|(r, x)| ((x - r) / r).abs() as f64)
        .sum::<f64>()
        / inv.len() as f64;
    eprintln!("final inverse depth mean relative error {:.3} %", 100.0 * e);
    for (i, p) in poses.iter().take(n).enumerate() {
        eprintln!("pose {i}: {p:?}");
    }
    // Deterministic: a second run gives identical bytes.
    let (inv2, _, poses2, _, _, arena2) = run(false);
    assert_eq!(inv, inv2);
    assert_eq!(poses, poses2);
    assert_eq!(arena1, arena2);
    e
}
