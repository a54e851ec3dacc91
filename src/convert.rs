//! `ctadepth convert`: a checkpoint calibrated and lowered to an int8 blob from the command line
//! (`ctadepth run --model` runs one: [`crate::exec::run_int`]).

use crate::compare;
use crate::eval::data;
use crate::frames::{check_offsets, load_frames};
use crate::io;
use anyhow::{bail, Context, Result};
use clap::Parser;
use ctadepth_converter::blob::AlignedBytes;
use ctadepth_converter::calibrate::{Calibration, ClipMethod};
use ctadepth_converter::graph;
use ctadepth_converter::host::HostExec;
use ctadepth_converter::lower::{lower_with, ConvMethod, LowerOptions};
use ctadepth_converter::{Checkpoint, FloatInputs, FloatModel};
use ctadepth_runtime::config::ModelConfig;
use ctadepth_runtime::kernels::path::KernelChoice;
use ctadepth_runtime::model::Model;
use ctadepth_sim::render::{Camera, RenderOptions};
use ctadepth_sim::Sequence;
use ndarray::Array3;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Arguments of `convert`.
///
/// Calibration source, in this order: `--calib DIR` (a dataset split), else `--frame` (photometric
/// variants of the given frames), else `--calib-synthetic N` frame sets rendered by the simulator.
#[derive(Parser)]
pub struct ConvertArgs {
    /// Checkpoint (safetensors).
    #[arg(long)]
    weights: PathBuf,
    /// Calibration: with `--frame`, this many photometric variants (gain and offset) of the given
    /// frames (default 8); without `--frame` or `--calib`, this many frame sets rendered by the
    /// ctadepth-sim street simulator at the network size (sequence i, frames around a centre).
    #[arg(long, value_name = "N", value_parser = at_least_one, allow_negative_numbers = true)]
    calib_synthetic: Option<usize>,
    /// Calibration from a dataset directory in the layout of docs/dataset.md (the first
    /// `--calib-count` samples of split `--calib-split`).
    #[arg(long, value_name = "DIR", conflicts_with = "frames")]
    calib: Option<PathBuf>,
    /// Split of the `--calib` dataset to read.
    #[arg(long, value_name = "SPLIT", default_value = "train")]
    calib_split: String,
    /// Number of samples taken from the `--calib` split.
    #[arg(long, value_name = "N", default_value_t = 8, value_parser = at_least_one, allow_negative_numbers = true)]
    calib_count: usize,
    /// Frames as OFFSET=PATH (as for `run`), the source of the calibration variants.
    #[arg(
        long = "frame",
        value_name = "OFFSET=PATH",
        allow_hyphen_values = true,
        requires = "intrinsics"
    )]
    frames: Vec<String>,
    /// Intrinsics fx,fy,cx,cy of the `--frame` frames as given.
    #[arg(long, value_name = "FX,FY,CX,CY", allow_hyphen_values = true)]
    intrinsics: Option<String>,
    /// Output blob.
    #[arg(long)]
    out: PathBuf,
    /// Clip method for activation ranges: minmax, percentile (two-sided 99.99 %) or mse. The
    /// default is the best measured: final inverse-depth error against float on a held-out frame
    /// set with models/tiny-sim-spec-loss.safetensors was 0.548 % (percentile), 0.552 % (minmax), 0.659 % (mse).
    #[arg(long, default_value = "percentile")]
    clip: String,
    /// Convolution method: `auto` computes every convolution whose shape has an exact integer
    /// Winograd variant and whose weights meet its exactness bound with it on the paths that have
    /// it (AVX2, NEON): F(2x2, 3x3) for 3x3 stride 1, F(4, 5) for the GRU's 1x5 and 5x1, carrying the
    /// transformed weights beside the direct ones (a larger blob: 2.9 MB -> 8.5 MB for tiny-sim);
    /// `direct` keeps every convolution direct (the smaller blob). Both give the same output bytes
    /// on every path.
    #[arg(long, value_name = "METHOD", default_value = "auto", value_parser = ["auto", "direct"])]
    conv: String,
    /// Write the size report as JSON.
    #[arg(long)]
    report: Option<PathBuf>,
}

/// A count of one or more.
fn at_least_one(s: &str) -> Result<usize, String> {
    match s.trim().parse::<usize>() {
        Ok(0) => Err("must be at least 1".into()),
        Ok(n) => Ok(n),
        Err(_) => Err("must be a whole number of at least 1".into()),
    }
}

/// Photometric variants (gain and offset) of one frame set.
fn variants(frames: &BTreeMap<i32, Array3<f32>>, intrinsics: [f32; 4], n: usize) -> Vec<FloatInputs> {
    (0..n)
        .map(|i| {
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
        .collect()
}

/// The first `count` samples of a dataset split.
fn dataset_samples(dir: &Path, split: &str, count: usize, cfg: &ModelConfig) -> Result<Vec<FloatInputs>> {
    let offsets: Vec<i32> = cfg.frame_offsets().iter().copied().collect();
    let dataset = data::open(dir, split, &offsets).with_context(|| format!("calibration data {}", dir.display()))?;
    let (net_w, net_h) = (cfg.width as usize, cfg.height as usize);
    let mut out = Vec::new();
    for sample in dataset.samples.iter().take(count.max(1)) {
        let mut frames = BTreeMap::new();
        let mut size = None;
        for (&offset, path) in &sample.frames {
            let frame = io::load_frame(path, net_w, net_h)?;
            size.get_or_insert(frame.original_size);
            frames.insert(offset, frame.chw);
        }
        let size = size.with_context(|| format!("sample {} has no frame", sample.name))?;
        let k = data::read_intrinsics(&sample.calib)?;
        out.push(FloatInputs {
            frames,
            intrinsics: k.resized(size, (cfg.width, cfg.height)).to_array(),
        });
    }
    if out.is_empty() {
        bail!("{}: split {split} has no sample", dir.display());
    }
    Ok(out)
}

/// `n` frame sets rendered by the simulator at the network size: sequence `i`, the frames at the
/// model's offsets around a centre frame.
fn sim_samples(n: usize, cfg: &ModelConfig, bar: &indicatif::ProgressBar) -> Vec<FloatInputs> {
    let offsets: Vec<i32> = cfg.frame_offsets().iter().copied().collect();
    let lo = offsets.iter().copied().min().unwrap_or(0).min(0);
    let hi = offsets.iter().copied().max().unwrap_or(0).max(0);
    let (w, h) = (cfg.width as usize, cfg.height as usize);
    let cam = Camera::kitti_like(w, h);
    let opts = RenderOptions::default();
    let centre = (-lo) as usize + 2;
    let frames_needed = centre + hi as usize + 1;
    (0..n)
        .map(|i| {
            let seq = Sequence::new(0x00c7_ade9, i as u64, frames_needed, 1.0);
            let frames = offsets
                .iter()
                .map(|&o| {
                    let f = seq.render(&cam, (centre as i32 + o) as usize, &opts);
                    let chw = Array3::from_shape_fn((3, h, w), |(c, y, x)| f.rgb[(y * w + x) * 3 + c] as f32 / 255.0);
                    (o, chw)
                })
                .collect();
            bar.inc(1);
            FloatInputs {
                frames,
                intrinsics: [cam.fx as f32, cam.fy as f32, cam.cx as f32, cam.cy as f32],
            }
        })
        .collect()
}

/// `ctadepth convert`.
pub fn convert(args: &ConvertArgs) -> Result<()> {
    let ckpt = Checkpoint::from_path(&args.weights)
        .with_context(|| format!("reading checkpoint {}", args.weights.display()))?;
    let cfg = ckpt.config.clone();
    let model = FloatModel::new(graph::build(&cfg), &ckpt)
        .with_context(|| format!("{}: weights do not fit the graph", args.weights.display()))?;
    let method = match args.clip.as_str() {
        "minmax" => ClipMethod::MinMax,
        "percentile" => ClipMethod::Percentile(99.99),
        "mse" => ClipMethod::Mse,
        other => bail!("unknown clip method {other} (minmax, percentile, mse)"),
    };
    let (w, h) = (cfg.width as usize, cfg.height as usize);
    // Every input is read before the outputs are reserved, and they are reserved before the
    // (long) calibration, so that a bad input or output path fails at once and leaves no file.
    let mut samples: Vec<FloatInputs> = if let Some(dir) = &args.calib {
        dataset_samples(dir, &args.calib_split, args.calib_count, &cfg)?
    } else if !args.frames.is_empty() {
        let k = args
            .intrinsics
            .as_deref()
            .context("--intrinsics is required with --frame")?;
        let (frames, intrinsics) = load_frames(&args.frames, k, w, h)?;
        let needed: Vec<i32> = cfg.frame_offsets().iter().copied().collect();
        check_offsets(&frames, &needed, "the model (its refine_offsets/lge_offsets)")?;
        variants(&frames, intrinsics, args.calib_synthetic.unwrap_or(8).max(1))
    } else {
        // Rendered below, once the outputs are reserved.
        args.calib_synthetic
            .context("give a calibration source: --calib DIR, --frame ... or --calib-synthetic N")?;
        Vec::new()
    };
    let mut outputs = io::Outputs::new();
    let out_tmp = outputs.file("--out", &args.out, false)?;
    let report_tmp = args
        .report
        .as_ref()
        .map(|p| outputs.file("--report", p, false))
        .transpose()?;
    if samples.is_empty() {
        let n = args.calib_synthetic.unwrap_or(1).max(1);
        let bar = indicatif::ProgressBar::new(n as u64);
        bar.set_message("rendering");
        samples = sim_samples(n, &cfg, &bar);
        bar.finish_and_clear();
    }
    let cal = Calibration::collect(&model, &samples)?;
    let conv = match args.conv.as_str() {
        "direct" => ConvMethod::Direct,
        _ => ConvMethod::Auto,
    };
    let lowered = lower_with(model.graph(), &ckpt, &cal, method, LowerOptions { conv })?;
    std::fs::write(&out_tmp, &lowered.blob).with_context(|| format!("writing {}", args.out.display()))?;
    let r = &lowered.report;
    let ckpt_bytes = std::fs::metadata(&args.weights).map(|m| m.len()).unwrap_or(0);
    println!(
        "wrote {} ({} bytes, {:.1} % of the float checkpoint's {} bytes)",
        args.out.display(),
        lowered.blob.len(),
        100.0 * lowered.blob.len() as f64 / ckpt_bytes.max(1) as f64,
        ckpt_bytes
    );
    println!(
        "arena {} bytes (largest live set {}, scratch {}, staging {}), {} tensors, {} ops",
        r.arena_bytes, r.peak_live_bytes, r.scratch_bytes, r.staging_bytes, r.tensors, r.ops
    );
    let blob = AlignedBytes::copy_from(&lowered.blob);
    let int = Model::parse(blob.as_slice()).map_err(|e| anyhow::anyhow!("the written blob: {e}"))?;
    let first = &samples[0];
    let mut c = compare::compare(
        &model,
        &int,
        &first.frames,
        first.intrinsics,
        &HostExec::new(KernelChoice::Auto, 1)?,
    )?;
    c.rows.sort_by(|a, b| a.sqnr_db.total_cmp(&b.sqnr_db));
    c.rows.truncate(10);
    println!("worst SQNR (int8 vs float, first calibration sample):");
    compare::print_table(&c.rows);
    println!(
        "final inverse depth mean relative error {:.3} %",
        100.0 * c.invdepth_mean_rel_error
    );
    if let (Some(tmp), Some(path)) = (&report_tmp, &args.report) {
        std::fs::write(tmp, serde_json::to_string_pretty(r)?).with_context(|| format!("writing {}", path.display()))?;
    }
    outputs.commit()?;
    Ok(())
}
