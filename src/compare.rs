//! The float executor and the int8 engine on the same frames, compared tensor by tensor (every
//! named graph output the int8 program exposes, by its `--dump` name): `validate`, and `convert`
//! after writing a blob.

use anyhow::{anyhow, Context, Result};
use ctadepth_converter::calibrate::sqnr_db;
use ctadepth_converter::host::{dequantize, frame_to_u8, HostArena, HostExec};
use ctadepth_converter::{FloatInputs, FloatModel};
use ctadepth_runtime::engine::{Engine, Output};
use ctadepth_runtime::model::Model;
use ctadepth_runtime::program::TensorDesc;
use ndarray::Array3;
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};

/// One compared tensor.
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    /// The `--dump` name, e.g. `init/invdepth`.
    pub name: String,
    /// Signal-to-quantization-noise ratio, dB (float as the signal).
    pub sqnr_db: f64,
    /// Largest absolute difference.
    pub max_abs: f64,
    /// Cosine similarity of the two tensors as vectors.
    pub cosine: f64,
}

/// The comparison of one frame set.
#[derive(Clone, Debug, Serialize)]
pub struct Comparison {
    /// The tensors, in graph order.
    pub rows: Vec<Row>,
    /// Mean relative error of the engine's final inverse depth against the float one.
    pub invdepth_mean_rel_error: f64,
}

/// SQNR, max abs error and cosine of `t` against `r`.
fn row(name: &str, r: &Array3<f32>, t: &Array3<f32>) -> Row {
    let (mut dot, mut nr, mut nt, mut max_abs) = (0f64, 0f64, 0f64, 0f64);
    for (a, b) in r.iter().zip(t) {
        let (a, b) = (*a as f64, *b as f64);
        dot += a * b;
        nr += a * a;
        nt += b * b;
        max_abs = max_abs.max((a - b).abs());
    }
    let cosine = if nr > 0.0 && nt > 0.0 {
        dot / (nr.sqrt() * nt.sqrt())
    } else if nr == nt {
        1.0
    } else {
        0.0
    };
    Row {
        name: name.to_string(),
        sqnr_db: sqnr_db(r, t),
        max_abs,
        cosine,
    }
}

/// Runs `float` and the engine on the same frames (float CHW at the network size) and compares
/// every named graph output the program exposes.
pub fn compare(
    float: &FloatModel,
    model: &Model,
    frames: &BTreeMap<i32, Array3<f32>>,
    intrinsics: [f32; 4],
    exec: &HostExec,
) -> Result<Comparison> {
    let reference = float.run(&FloatInputs {
        frames: frames.clone(),
        intrinsics,
    })?;
    let g = float.graph();
    let named: HashMap<u32, String> = g.outputs.iter().map(|(n, t)| (t.0 as u32, n.clone())).collect();
    let op_out: Vec<Option<u32>> = model
        .ops()
        .map(|o| o.map(|o| o.output()))
        .collect::<Result<_, _>>()
        .map_err(|e| anyhow!("engine: {e}"))?;
    let u8_frames: Vec<(i32, Vec<u8>)> = frames.iter().map(|(o, f)| (*o, frame_to_u8(f))).collect();
    let refs: Vec<(i32, &[u8])> = u8_frames.iter().map(|(o, v)| (*o, v.as_slice())).collect();
    let (h, w) = model.input_size();
    let mut storage = HostArena::new(model.arena_bytes());
    let arena = storage.bytes_mut();
    let (mut inv, mut depth) = (vec![0f32; h * w], vec![0f32; h * w]);
    let mut got: Vec<(u32, String, Array3<f32>)> = Vec::new();
    {
        let mut out = Output::new(&mut inv, &mut depth);
        let mut hook = |op: u32, d: &TensorDesc, bytes: &[u8]| {
            if let Some((t, name)) = op_out
                .get(op as usize)
                .copied()
                .flatten()
                .and_then(|t| named.get(&t).map(|n| (t, n)))
            {
                got.push((t, name.clone(), dequantize(d, bytes)));
            }
        };
        Engine::run_observed(model, arena, &refs, intrinsics, &mut out, &exec.options(), &mut hook)
            .map_err(|e| anyhow!("engine: {e}"))?;
    }
    got.sort_by_key(|(t, _, _)| *t);
    let mut rows = Vec::new();
    for (_, name, t) in &got {
        let Some(r) = reference.get(name) else { continue };
        if r.dim() != t.dim() {
            continue;
        }
        rows.push(row(name, r, t));
    }
    // `final/depth` is written into the caller's slice, not the arena.
    if let Some(r) = reference.get("final/depth") {
        if r.len() == depth.len() && !rows.iter().any(|r| r.name == "final/depth") {
            let t = Array3::from_shape_vec(r.dim(), depth.clone())?;
            rows.push(row("final/depth", r, &t));
        }
    }
    let fref = reference
        .get("final/invdepth")
        .context("the float graph has no final/invdepth")?;
    let e = fref
        .iter()
        .zip(&inv)
        .map(|(r, x)| ((x - r) / r).abs() as f64)
        .sum::<f64>()
        / inv.len().max(1) as f64;
    Ok(Comparison {
        rows,
        invdepth_mean_rel_error: e,
    })
}

/// Prints the table of `c`.
pub fn print_table(rows: &[Row]) {
    println!(
        "{:<40} {:>9} {:>12} {:>9}",
        "tensor", "SQNR dB", "max abs err", "cosine"
    );
    for r in rows {
        println!(
            "{:<40} {:>9.2} {:>12.5} {:>9.6}",
            r.name, r.sqnr_db, r.max_abs, r.cosine
        );
    }
}
