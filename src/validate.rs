//! `ctadepth validate`: the float executor and the int8 engine on the same frames, compared
//! tensor by tensor (every named graph output the int8 program exposes, by its `--dump` name).

use crate::convert::load_frames;
use anyhow::{anyhow, Context, Result};
use clap::Parser;
use ctadepth_converter::blob::AlignedBytes;
use ctadepth_converter::calibrate::sqnr_db;
use ctadepth_converter::host::{dequantize, frame_to_u8, HostArena, HostExec};
use ctadepth_converter::{graph, Checkpoint, FloatInputs, FloatModel};
use ctadepth_runtime::engine::{Engine, Output};
use ctadepth_runtime::model::Model;
use ctadepth_runtime::program::TensorDesc;
use ndarray::Array3;
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// Arguments of `validate`.
#[derive(Parser)]
pub struct ValidateArgs {
    #[command(flatten)]
    exec: crate::exec::ExecArgs,
    /// Checkpoint (safetensors) the blob was converted from; runs the float reference.
    #[arg(long)]
    weights: PathBuf,
    /// Integer blob (from `convert`) to run on the integer engine.
    #[arg(long)]
    model: PathBuf,
    /// A frame as OFFSET=PATH (repeat), as for `run`.
    #[arg(
        long = "frame",
        value_name = "OFFSET=PATH",
        required = true,
        allow_hyphen_values = true
    )]
    frames: Vec<String>,
    /// Camera intrinsics fx,fy,cx,cy in pixels of the frames as given.
    #[arg(long, value_name = "FX,FY,CX,CY", allow_hyphen_values = true)]
    intrinsics: String,
    /// Also write the table as JSON.
    #[arg(long, value_name = "PATH")]
    json: Option<PathBuf>,
}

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

/// Reads a blob file into aligned memory (the engine's [`Model`] borrows it from there).
pub fn read_blob(path: &Path) -> Result<AlignedBytes> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    Ok(AlignedBytes::copy_from(&bytes))
}

/// Parses and validates a blob from [`read_blob`]; errors name the file.
pub fn parse_blob<'a>(path: &Path, blob: &'a AlignedBytes) -> Result<Model<'a>> {
    Model::parse(blob.as_slice()).map_err(|e| anyhow!("{}: {e}", path.display()))
}

/// The frame offsets a blob reads, in program order.
pub fn blob_offsets(model: &Model) -> Vec<i32> {
    model.header().frames.iter().map(|(o, _)| *o).collect()
}

/// What [`run_engine`] returns: inverse depth and depth (`H·W`) and the poses by offset.
pub struct EngineRun {
    /// Final inverse depth.
    pub inverse_depth: Vec<f32>,
    /// Final depth (the output rule).
    pub depth: Vec<f32>,
    /// Refined pose of each neighbour.
    pub poses: Vec<(i32, [f32; 6])>,
}

/// Runs the engine once on float CHW frames in [0, 1] at the network size (intrinsics at that
/// size) inside `arena`.
pub fn run_engine(
    model: &Model,
    arena: &mut HostArena,
    frames: &BTreeMap<i32, Array3<f32>>,
    intrinsics: [f32; 4],
    exec: &HostExec,
) -> Result<EngineRun> {
    let (h, w) = model.input_size();
    let u8_frames: Vec<(i32, Vec<u8>)> = frames.iter().map(|(o, f)| (*o, frame_to_u8(f))).collect();
    let refs: Vec<(i32, &[u8])> = u8_frames.iter().map(|(o, v)| (*o, v.as_slice())).collect();
    let (mut inverse_depth, mut depth) = (vec![0f32; h * w], vec![0f32; h * w]);
    let mut out = Output::new(&mut inverse_depth, &mut depth);
    Engine::run_with(model, arena.bytes_mut(), &refs, intrinsics, &mut out, &exec.options())
        .map_err(|e| anyhow!("int8 engine: {e}"))?;
    let poses = (0..out.pose_count)
        .map(|i| (out.pose_offsets[i], out.poses[i]))
        .collect();
    Ok(EngineRun {
        inverse_depth,
        depth,
        poses,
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

/// `ctadepth validate`.
pub fn validate(args: &ValidateArgs) -> Result<()> {
    let blob = read_blob(&args.model)?;
    let model = parse_blob(&args.model, &blob)?;
    let ckpt = Checkpoint::from_path(&args.weights)
        .with_context(|| format!("reading checkpoint {}", args.weights.display()))?;
    let cfg = ckpt.config.clone();
    let float = FloatModel::new(graph::build(&cfg), &ckpt)
        .with_context(|| format!("{}: weights do not fit the graph", args.weights.display()))?;
    let (h, w) = model.input_size();
    if (h, w) != (cfg.height as usize, cfg.width as usize) {
        anyhow::bail!(
            "{} is {}x{} but {} is {}x{}: not the checkpoint the blob was converted from",
            args.model.display(),
            h,
            w,
            args.weights.display(),
            cfg.height,
            cfg.width
        );
    }
    let (frames, k) = load_frames(&args.frames, &args.intrinsics, w, h)?;
    let needed: Vec<i32> = cfg.frame_offsets().iter().copied().collect();
    crate::convert::check_offsets(&frames, &needed, "the model (its refine_offsets/lge_offsets)")?;
    crate::convert::check_offsets(&frames, &blob_offsets(&model), "the blob")?;
    let exec = args.exec.exec()?;
    let mut outputs = crate::io::Outputs::new();
    let json = args
        .json
        .as_ref()
        .map(|p| outputs.file("--json", p, false))
        .transpose()?;
    let c = compare(&float, &model, &frames, k, &exec)?;
    print_table(&c.rows);
    println!(
        "final inverse depth mean relative error {:.3} %",
        100.0 * c.invdepth_mean_rel_error
    );
    if let (Some(tmp), Some(path)) = (&json, &args.json) {
        std::fs::write(tmp, serde_json::to_string_pretty(&c)?)
            .with_context(|| format!("writing {}", path.display()))?;
        outputs.commit()?;
        println!("wrote {}", path.display());
    }
    Ok(())
}
