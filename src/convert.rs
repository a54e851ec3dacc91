//! `ctadepth convert` and `ctadepth run --model`: the integer path from the command line.

use crate::io;
use anyhow::{bail, Context, Result};
use clap::Parser;
use ctadepth_converter::blob::AlignedBytes;
use ctadepth_converter::calibrate::{Calibration, ClipMethod};
use ctadepth_converter::graph;
use ctadepth_converter::lower::lower;
use ctadepth_converter::{Checkpoint, FloatInputs, FloatModel};
use ctadepth_runtime::engine::{Engine, Output};
use ctadepth_runtime::model::Model;
use ctadepth_runtime::Intrinsics;
use ndarray::Array3;
use std::collections::BTreeMap;
use std::path::PathBuf;

/// Frames by offset (float CHW) and intrinsics at the network size.
type Frames = (BTreeMap<i32, Array3<f32>>, [f32; 4]);

/// Depth `[H, W]` and poses by offset.
type IntResult = (ndarray::Array2<f32>, Vec<(i32, [f32; 6])>);

/// Arguments of `convert`.
#[derive(Parser)]
pub struct ConvertArgs {
    /// Checkpoint (safetensors).
    #[arg(long)]
    weights: PathBuf,
    /// Calibration: this many photometric variants (gain and offset) of the `--frame` frames.
    #[arg(long, value_name = "N")]
    calib_synthetic: usize,
    /// Frames as OFFSET=PATH (as for `run`), the source of the calibration variants.
    #[arg(
        long = "frame",
        value_name = "OFFSET=PATH",
        required = true,
        allow_hyphen_values = true
    )]
    frames: Vec<String>,
    /// Intrinsics fx,fy,cx,cy of the frames as given.
    #[arg(long, value_name = "FX,FY,CX,CY", allow_hyphen_values = true)]
    intrinsics: String,
    /// Output blob.
    #[arg(long)]
    out: PathBuf,
    /// Clip method: minmax, percentile (99.99) or mse.
    #[arg(long, default_value = "minmax")]
    clip: String,
    /// Write the size report as JSON.
    #[arg(long)]
    report: Option<PathBuf>,
}

/// Frames at the network size (float CHW in [0, 1]) and the intrinsics at the network size.
pub fn load_frames(args: &[String], intrinsics: &str, net_w: usize, net_h: usize) -> Result<Frames> {
    let mut frames = BTreeMap::new();
    let mut original = None;
    for arg in args {
        let (offset, path) = io::parse_frame_arg(arg)?;
        let frame = io::load_frame(&path, net_w, net_h)?;
        if frames.insert(offset, frame.chw).is_some() {
            bail!("frame {offset} is given twice");
        }
        original.get_or_insert(frame.original_size);
    }
    let given = Intrinsics::from_array(io::parse_intrinsics(intrinsics)?);
    let size = original.context("no frame given")?;
    Ok((frames, given.resized(size, (net_w as u32, net_h as u32)).to_array()))
}

/// `ctadepth convert`.
pub fn convert(args: &ConvertArgs) -> Result<()> {
    let ckpt = Checkpoint::from_path(&args.weights)?;
    let cfg = ckpt.config.clone();
    let model = FloatModel::new(graph::build(&cfg), &ckpt)?;
    let (frames, intrinsics) = load_frames(&args.frames, &args.intrinsics, cfg.width as usize, cfg.height as usize)?;
    let method = match args.clip.as_str() {
        "minmax" => ClipMethod::MinMax,
        "percentile" => ClipMethod::Percentile(99.99),
        "mse" => ClipMethod::Mse,
        other => bail!("unknown clip method {other} (minmax, percentile, mse)"),
    };
    let n = args.calib_synthetic.max(1);
    let bar = indicatif::ProgressBar::new(n as u64);
    let samples: Vec<FloatInputs> = (0..n)
        .map(|i| {
            bar.inc(1);
            let t = i as f32 / n as f32;
            let (gain, offset) = (0.8 + 0.4 * t, 0.1 - 0.2 * t);
            FloatInputs {
                frames: frames
                    .iter()
                    .map(|(o, f)| (*o, f.mapv(|v| (v * gain + offset).clamp(0.0, 1.0))))
                    .collect(),
                intrinsics,
            }
        })
        .collect();
    bar.set_message("calibrating");
    let cal = Calibration::collect(&model, &samples)?;
    bar.finish_and_clear();
    let lowered = lower(model.graph(), &ckpt, &cal, method)?;
    std::fs::write(&args.out, &lowered.blob).with_context(|| format!("writing {}", args.out.display()))?;
    let r = &lowered.report;
    println!("wrote {} ({} bytes)", args.out.display(), r.model_bytes);
    println!(
        "arena {} bytes (largest live set {}, scratch {}, staging {}), {} tensors, {} ops",
        r.arena_bytes, r.peak_live_bytes, r.scratch_bytes, r.staging_bytes, r.tensors, r.ops
    );
    if let Some(path) = &args.report {
        std::fs::write(path, serde_json::to_string_pretty(r)?)?;
    }
    Ok(())
}

/// `ctadepth run --model`: the integer engine; returns the depth `[H, W]` and the poses.
pub fn run_int(model_path: &PathBuf, frames: &[String], intrinsics: &str) -> Result<IntResult> {
    let bytes = std::fs::read(model_path).with_context(|| format!("reading {}", model_path.display()))?;
    let blob = AlignedBytes::copy_from(&bytes);
    let model = Model::parse(blob.as_slice()).map_err(|e| anyhow::anyhow!("{}: {e}", model_path.display()))?;
    let (h, w) = model.input_size();
    let (frames, k) = load_frames(frames, intrinsics, w, h)?;
    let u8_frames: Vec<(i32, Vec<u8>)> = frames
        .iter()
        .map(|(o, f)| {
            let mut v = Vec::with_capacity(3 * h * w);
            for y in 0..h {
                for x in 0..w {
                    for c in 0..3 {
                        v.push((255.0 * f[[c, y, x]]).round().clamp(0.0, 255.0) as u8);
                    }
                }
            }
            (*o, v)
        })
        .collect();
    let refs: Vec<(i32, &[u8])> = u8_frames.iter().map(|(o, v)| (*o, v.as_slice())).collect();
    let mut arena = vec![0u128; model.arena_bytes().div_ceil(16)];
    // SAFETY: u128 storage viewed as bytes (16-aligned, fully initialised, exclusively borrowed).
    let arena: &mut [u8] = unsafe { std::slice::from_raw_parts_mut(arena.as_mut_ptr().cast::<u8>(), arena.len() * 16) };
    let (mut inv, mut depth) = (vec![0f32; h * w], vec![0f32; h * w]);
    let mut out = Output::new(&mut inv, &mut depth);
    Engine::run(&model, arena, &refs, k, &mut out).map_err(|e| anyhow::anyhow!("engine: {e}"))?;
    let poses = (0..out.pose_count)
        .map(|i| (out.pose_offsets[i], out.poses[i]))
        .collect();
    let _ = out;
    Ok((ndarray::Array2::from_shape_vec((h, w), depth)?, poses))
}
