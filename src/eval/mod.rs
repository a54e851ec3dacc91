//! `ctadepth eval`: the KITTI Eigen evaluation protocol (spec section 6) of the float network
//! and/or the int8 blob on a dataset split.
//!
//! For every sample of the split the reference frame and the neighbours the network reads
//! (`ModelConfig::frame_offsets`, or the blob's frame inputs) are loaded at the network size, the
//! float executor and/or the integer engine run once ([`predict`]), and these predictions are
//! scored against the ground-truth depth at its native resolution: from the float network the
//! initial prediction (`init/invdepth`, 1/8 grid), every stage (`stage<s>/invdepth`, 1/8 grid)
//! and the final one (`final/invdepth`, convex-upsampled to the network size); from the engine
//! its final inverse depth (`final-int8`). Each is turned into depth at its own resolution with
//! the output rule
//! (`1 / max(inv, 1e-6)`, 0 where `inv <= 0`) and resized to the ground truth bilinearly with
//! `align_corners = True`, as DRO's `compute_depth_metrics` does.
//!
//! Choices (also in the `--help` text and the JSON):
//! * DRO protocol: the median scale is computed once per image and prediction, over every valid
//!   pixel of the whole image, and applied to the whole image and to its static and dynamic
//!   subsets (see [`metrics`]). The median is `torch.median`'s (the lower middle value).
//! * AdaBins protocol: one forward pass, so no flip post-processing (AdaBins averages the
//!   prediction with that of the flipped image); no median scaling.
//! * Crop default: Garg for KITTI raw, none for the simulator (whose frames have no car bonnet and
//!   no LiDAR-free top rows); `--crop` overrides.
//! * An image with no valid pixel in a region is left out of that region's average; the table and
//!   the JSON give the number of images behind every average.

pub mod data;
pub mod metrics;
pub mod predict;

use anyhow::{bail, Context, Result};
use ctadepth_runtime::Intrinsics;
use data::{Calib, Dataset, Layout, Sample};
use indicatif::{ProgressBar, ProgressStyle};
use metrics::{Accumulator, Crop, CropBox, EvalParams, Metrics, Protocol, Region};
use ndarray::{s, Array2};
use predict::{FloatPredictor, Int8Blob, Predictors, Source, INT8_FINAL};
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Arguments of `ctadepth eval`.
#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    #[command(flatten)]
    exec: crate::exec::ExecArgs,
    /// Checkpoint (safetensors): scores the float network's initial prediction, every stage and
    /// the final one.
    #[arg(long, required_unless_present = "model")]
    weights: Option<PathBuf>,
    /// Integer blob (`ctadepth convert`): scores the int8 engine's final prediction
    /// (`final-int8`). With --weights as well, both run on every sample and are reported side by
    /// side (the blob must read the same frames at the same size).
    #[arg(long, value_name = "M.ctd")]
    model: Option<PathBuf>,
    /// Dataset root: a `ctadepth-sim dataset` directory or the KITTI raw root (docs/dataset.md).
    #[arg(long)]
    data: PathBuf,
    /// `train`, `val` or `test` (the simulator's DATA/splits/<name>.txt), or the path of a split
    /// file, e.g. an Eigen split with lines `2011_09_26/2011_09_26_drive_0002_sync 0000000069 l`.
    #[arg(long)]
    split: String,
    /// dro: median scaling p·median(g/p) computed once per image over all its valid pixels, then
    /// clamped to [min, max]; adabins: no scaling, clipped to [min, max] (one pass, no flip
    /// post-processing).
    #[arg(long, value_enum, default_value_t = Protocol::Dro)]
    protocol: Protocol,
    /// Crop of the ground truth (default: garg for KITTI raw, none for simulator data).
    #[arg(long, value_enum)]
    crop: Option<Crop>,
    /// Lower depth cap in metres (ground truth above it is valid; predictions are clamped to it).
    /// Default: 0.2 (dro), 0.001 (adabins).
    #[arg(long, allow_negative_numbers = true)]
    min_depth: Option<f32>,
    /// Upper depth cap in metres.
    #[arg(long, default_value_t = 80.0, allow_negative_numbers = true)]
    max_depth: f32,
    /// Write every number of the report as JSON.
    #[arg(long, value_name = "PATH")]
    json: Option<PathBuf>,
    /// Write, per image, DIR/<sample>.png: the reference camera frame (top), the final depth as
    /// evaluated (scaled and clamped, middle) and the ground truth (bottom), the two depths
    /// colour-mapped together on one scale (black = no depth).
    #[arg(long, value_name = "DIR")]
    png_dir: Option<PathBuf>,
    /// Evaluate only the first N samples of the split (after any skipped split lines: KITTI
    /// samples without their files, simulator samples whose offsets reach before the sequence
    /// start).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..), allow_negative_numbers = true)]
    limit: Option<u64>,
    /// Also score the float network's ablation rows (needs --weights): the inverse depth after
    /// k = 0, iters, 2·iters, ... iterations through the final convex upsampler (`iter<k>+mask`;
    /// `iter0+mask` is the upsampler without any iteration), and the final prediction with CTA
    /// off (`final-cta-off`: each attention output replaced by its un-attended temporal feature)
    /// and with LGE off (`final-lge-off`: the geometry embeddings G zeroed). Two more float runs
    /// per sample.
    #[arg(long, requires = "weights")]
    ablations: bool,
}

/// Averages of one prediction over one region.
#[derive(Serialize)]
struct RegionReport {
    /// Images that had at least one valid pixel in the region.
    images: usize,
    /// The mean metrics; `null` when no image contributed.
    metrics: Option<Metrics>,
}

/// The three regions of one prediction.
#[derive(Serialize)]
struct PredictionReport {
    all: RegionReport,
    #[serde(rename = "static")]
    static_: RegionReport,
    dynamic: RegionReport,
}

/// DRO's median-scale factors of one prediction over the images.
#[derive(Serialize)]
struct ScaleReport {
    images: usize,
    mean: f64,
    std: f64,
}

/// One image's line in the JSON.
#[derive(Serialize)]
struct ImageReport {
    sample: String,
    line: usize,
    /// DRO median-scale factor of the final prediction (the float one when both are evaluated).
    final_scale: Option<f32>,
    /// Final prediction's metrics per region (`null`: no valid pixel there; the float one when
    /// both are evaluated).
    #[serde(rename = "final")]
    final_: BTreeMap<&'static str, Option<Metrics>>,
}

/// The whole JSON report.
#[derive(Serialize)]
struct Report {
    checkpoint: Option<String>,
    model: Option<String>,
    /// The checkpoint's preset (`null` when only a blob is evaluated: blobs do not store it).
    preset: Option<String>,
    network_size: [u32; 2],
    frame_offsets: Vec<i32>,
    data: String,
    layout: Layout,
    split: String,
    split_file: String,
    protocol: Protocol,
    median_scaling: bool,
    median_scale_scope: &'static str,
    crop: Crop,
    min_depth: f32,
    max_depth: f32,
    images: usize,
    skipped: Vec<data::Skipped>,
    predictions: Vec<String>,
    results: BTreeMap<String, PredictionReport>,
    scales: BTreeMap<String, ScaleReport>,
    per_image: Vec<ImageReport>,
    seconds: f64,
}

/// Running sums of one prediction.
#[derive(Default)]
struct PredictionStats {
    regions: [Accumulator; 3],
    scales: Vec<f64>,
}

/// Runs `ctadepth eval`.
pub fn run(args: &EvalArgs) -> Result<()> {
    let params = EvalParams {
        protocol: args.protocol,
        min_depth: args.min_depth.unwrap_or(args.protocol.default_min_depth()),
        max_depth: args.max_depth,
    };
    if !(params.min_depth.is_finite() && params.max_depth.is_finite()) || params.min_depth <= 0.0 {
        bail!(
            "--min-depth {} / --max-depth {}: both must be finite and the minimum positive",
            params.min_depth,
            params.max_depth
        );
    }
    if params.min_depth >= params.max_depth {
        bail!(
            "--min-depth {} must be below --max-depth {}",
            params.min_depth,
            params.max_depth
        );
    }
    let float = args.weights.as_deref().map(FloatPredictor::open).transpose()?;
    let blob = args.model.as_deref().map(crate::exec::read_blob).transpose()?;
    let int8 = match (args.model.as_deref(), &blob) {
        (Some(path), Some(bytes)) => Some(Int8Blob::parse(path, bytes, args.exec.exec()?)?),
        _ => None,
    };
    let mut predictors = Predictors::new(float, int8)?;
    predictors.ablations = args.ablations;
    let offsets = predictors.offsets();
    let net_size = predictors.size();

    let dataset = data::open(&args.data, &args.split, &offsets)?;
    let crop = args.crop.unwrap_or(match dataset.layout {
        Layout::Kitti => Crop::Garg,
        Layout::Sim => Crop::None,
    });
    let limit = args
        .limit
        .map_or(usize::MAX, |n| usize::try_from(n).unwrap_or(usize::MAX));
    let samples: Vec<&Sample> = dataset.samples.iter().take(limit).collect();
    let predictions = predictors.predictions();
    // Reserved before the first sample runs; nothing is left behind if a sample fails.
    let mut outputs = crate::io::Outputs::new();
    let json_tmp = args
        .json
        .as_ref()
        .map(|p| outputs.file("--json", p, true))
        .transpose()?;
    if let Some(dir) = &args.png_dir {
        outputs.dir("--png-dir", dir)?;
    }

    println!(
        "evaluating {} of {} samples of {} ({} layout, split {})",
        samples.len(),
        dataset.samples.len(),
        dataset.root.display(),
        dataset.layout.name(),
        dataset.split_file.display()
    );
    for s in &dataset.skipped {
        eprintln!("warning: skipped split line {} ({}): {}", s.line, s.sample, s.reason);
    }

    let bar = ProgressBar::new(samples.len() as u64);
    if let Ok(style) = ProgressStyle::with_template("{bar:40} {pos}/{len} [{elapsed_precise} < {eta_precise}] {msg}") {
        bar.set_style(style);
    }
    let start = Instant::now();
    let mut stats: Vec<PredictionStats> = predictions.iter().map(|_| PredictionStats::default()).collect();
    let mut per_image = Vec::with_capacity(samples.len());
    let mut intrinsics_cache: HashMap<Calib, Intrinsics> = HashMap::new();
    for sample in &samples {
        bar.set_message(sample.name.clone());
        let image = evaluate_sample(
            sample,
            &mut predictors,
            net_size,
            &predictions,
            &mut intrinsics_cache,
            crop,
            &params,
            args.png_dir.as_deref().map(|d| (d, &mut outputs)),
            &mut stats,
        )
        .with_context(|| format!("evaluating sample {} (split line {})", sample.name, sample.line))?;
        per_image.push(image);
        bar.inc(1);
    }
    bar.finish_and_clear();
    let seconds = start.elapsed().as_secs_f64();

    let report = Report {
        checkpoint: args.weights.as_ref().map(|p| p.display().to_string()),
        model: args.model.as_ref().map(|p| p.display().to_string()),
        preset: predictors.float.as_ref().map(|f| f.config.preset.to_string()),
        network_size: [net_size.0 as u32, net_size.1 as u32],
        frame_offsets: offsets,
        data: dataset.root.display().to_string(),
        layout: dataset.layout,
        split: args.split.clone(),
        split_file: dataset.split_file.display().to_string(),
        protocol: params.protocol,
        median_scaling: params.protocol.median_scaling(),
        median_scale_scope: if params.protocol.median_scaling() {
            "per image, over all valid pixels; applied to every region"
        } else {
            "none"
        },
        crop,
        min_depth: params.min_depth,
        max_depth: params.max_depth,
        images: samples.len(),
        skipped: dataset.skipped.clone(),
        predictions: predictions.iter().map(|(label, _)| label.clone()).collect(),
        results: predictions
            .iter()
            .zip(&stats)
            .map(|((label, _), st)| {
                let r = |i: usize| RegionReport {
                    images: st.regions[i].count(),
                    metrics: st.regions[i].mean(),
                };
                (
                    label.clone(),
                    PredictionReport {
                        all: r(0),
                        static_: r(1),
                        dynamic: r(2),
                    },
                )
            })
            .collect(),
        scales: predictions
            .iter()
            .zip(&stats)
            .filter(|(_, st)| !st.scales.is_empty())
            .map(|((label, _), st)| (label.clone(), scale_report(&st.scales)))
            .collect(),
        per_image,
        seconds,
    };
    print_table(&report, &dataset);
    if let (Some(tmp), Some(path)) = (&json_tmp, &args.json) {
        write_json(tmp, path, &report)?;
    }
    outputs.commit()?;
    if let Some(path) = &args.json {
        println!("wrote {}", path.display());
    }
    if let Some(dir) = &args.png_dir {
        println!("wrote {} depth PNGs into {}", samples.len(), dir.display());
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn evaluate_sample(
    sample: &Sample,
    predictors: &mut Predictors,
    (net_h, net_w): (usize, usize),
    predictions: &[(String, Source)],
    intrinsics_cache: &mut HashMap<Calib, Intrinsics>,
    crop: Crop,
    params: &EvalParams,
    png_dir: Option<(&Path, &mut crate::io::Outputs)>,
    stats: &mut [PredictionStats],
) -> Result<ImageReport> {
    let mut png_dir = png_dir;
    let mut frames = BTreeMap::new();
    let mut size: Option<(u32, u32, &Path)> = None;
    for (&offset, path) in &sample.frames {
        let frame = crate::io::load_frame(path, net_w, net_h)?;
        let (w, h) = frame.original_size;
        match size {
            None => size = Some((w, h, path)),
            Some((w0, h0, p0)) if (w0, h0) != (w, h) => bail!(
                "{} is {w}x{h} but {} is {w0}x{h0}: all frames of a sample must have one size",
                path.display(),
                p0.display()
            ),
            Some(_) => {}
        }
        frames.insert(offset, frame.chw);
    }
    let Some((img_w, img_h, _)) = size else {
        bail!("the sample has no frame");
    };
    let k = match intrinsics_cache.get(&sample.calib) {
        Some(k) => *k,
        None => {
            let k = data::read_intrinsics(&sample.calib)?;
            intrinsics_cache.insert(sample.calib.clone(), k);
            k
        }
    };
    let intrinsics = k.resized((img_w, img_h), (net_w as u32, net_h as u32)).to_array();
    let outputs = predictors.predict(frames, intrinsics)?;

    let gt = data::read_depth_png(&sample.depth)?;
    let mask = sample.mask.as_deref().map(data::read_mask_png).transpose()?;
    let (gt_h, gt_w) = gt.dim();
    if let (Some(m), Some(p)) = (&mask, &sample.mask) {
        if m.dim() != gt.dim() {
            bail!(
                "{} is {}x{} but the ground truth {} is {gt_w}x{gt_h}",
                p.display(),
                m.dim().1,
                m.dim().0,
                sample.depth.display()
            );
        }
    }
    let crop_box = CropBox::new(crop, gt_h, gt_w);
    let mut report = ImageReport {
        sample: sample.name.clone(),
        line: sample.line,
        final_scale: None,
        final_: BTreeMap::new(),
    };
    // The per-image line, the PNG and the summary scale follow the float final prediction, or
    // the engine's when only a blob is evaluated.
    let headline = if predictors.float.is_some() {
        "final"
    } else {
        INT8_FINAL
    };
    for ((label, source), st) in predictions.iter().zip(stats.iter_mut()) {
        let inv = outputs
            .iter()
            .find(|(s, _)| s == source)
            .map(|(_, inv)| inv)
            .with_context(|| format!("no prediction {label}"))?;
        let depth = metrics::depth_map(&inv.view(), gt_h, gt_w);
        let eval = metrics::evaluate_image(
            &depth.view(),
            &gt.view(),
            mask.as_ref().map(|m| m.view()).as_ref(),
            &crop_box,
            params,
        )?;
        for (acc, m) in st.regions.iter_mut().zip(&eval.regions) {
            acc.add(m.as_ref());
        }
        if let Some(s) = eval.prepared.scale {
            st.scales.push(f64::from(s));
        }
        if label == headline {
            report.final_scale = eval.prepared.scale;
            for (region, m) in Region::ALL.iter().zip(eval.regions) {
                report.final_.insert(region.name(), m);
            }
            if let Some((dir, outputs)) = png_dir.as_mut() {
                let path = outputs.file("--png-dir", &dir.join(format!("{}.png", sample.file_stem())), true)?;
                // The reference camera frame on top (it was read for the run; a read error here
                // only leaves it out of the picture).
                let camera = sample
                    .frames
                    .get(&0)
                    .and_then(|p| image::open(p).ok())
                    .map(|i| i.to_rgb8());
                crate::io::write_depth_png_below(
                    &path,
                    camera.as_ref(),
                    &side_by_side(&eval.prepared.depth, &gt).view(),
                )?;
            }
        }
    }
    Ok(report)
}

/// Rows between the two halves of a `--png-dir` picture.
const PNG_GAP: usize = 4;

/// The prediction above the ground truth with a black gap (the camera frame goes on top of
/// both: [`crate::io::write_depth_png_below`]), one depth map, so that
/// [`crate::io::write_depth_png`] colours both on one scale.
fn side_by_side(pred: &Array2<f32>, gt: &Array2<f32>) -> Array2<f32> {
    let (h, w) = gt.dim();
    let mut out = Array2::zeros((2 * h + PNG_GAP, w));
    out.slice_mut(s![..h, ..]).assign(pred);
    out.slice_mut(s![h + PNG_GAP.., ..]).assign(gt);
    out
}

fn scale_report(scales: &[f64]) -> ScaleReport {
    let n = scales.len() as f64;
    let mean = scales.iter().sum::<f64>() / n;
    let var = scales.iter().map(|s| (s - mean) * (s - mean)).sum::<f64>() / n;
    ScaleReport {
        images: scales.len(),
        mean,
        std: var.sqrt(),
    }
}

/// Writes the report into `tmp`, the file reserved for `path`.
fn write_json(tmp: &Path, path: &Path, report: &Report) -> Result<()> {
    let text = serde_json::to_string_pretty(report).context("serialising the report")?;
    std::fs::write(tmp, text + "\n").with_context(|| format!("{}: cannot write file", path.display()))
}

fn print_table(report: &Report, dataset: &Dataset) {
    let adabins = report.protocol == Protocol::Adabins;
    println!();
    let mut what = Vec::new();
    if let (Some(c), Some(p)) = (&report.checkpoint, &report.preset) {
        what.push(format!("checkpoint {c} (preset {p})"));
    }
    if let Some(m) = &report.model {
        what.push(format!("int8 blob {m}"));
    }
    println!(
        "{}, {} x {}, {} images of {}",
        what.join(" and "),
        report.network_size[0],
        report.network_size[1],
        report.images,
        report.split
    );
    println!(
        "protocol {}{}, crop {}, valid ground truth {} < g < {} m{}",
        match report.protocol {
            Protocol::Dro => "dro",
            Protocol::Adabins => "adabins",
        },
        if report.median_scaling {
            " (median scaling per image)"
        } else {
            " (no scaling, one pass)"
        },
        match report.crop {
            Crop::Garg => "garg",
            Crop::None => "none",
        },
        report.min_depth,
        report.max_depth,
        if dataset.skipped.is_empty() {
            String::new()
        } else {
            format!(", {} split lines skipped", dataset.skipped.len())
        }
    );
    let width = report.predictions.iter().map(|l| l.len()).max().unwrap_or(0).max(10);
    let mut header = format!(
        "{:<width$} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8}",
        "", "AbsRel", "SqRel", "RMSE", "RMSElog", "d<1.25", "d<1.25^2", "d<1.25^3"
    );
    if adabins {
        header.push_str(&format!(" {:>8} {:>8}", "log10", "SILog"));
    }
    header.push_str(&format!(" {:>7}", "images"));
    for region in Region::ALL {
        println!();
        let note = match (region, dataset.layout) {
            (Region::All, _) => "every valid pixel",
            (_, Layout::Kitti) => "no dynamic mask in KITTI raw",
            (Region::Static, _) => "mask 0",
            (Region::Dynamic, _) => "mask 255",
        };
        println!("region {} ({note})", region.name());
        println!("{header}");
        for label in &report.predictions {
            let Some(p) = report.results.get(label) else { continue };
            let r = match region {
                Region::All => &p.all,
                Region::Static => &p.static_,
                Region::Dynamic => &p.dynamic,
            };
            let mut row = format!("{label:<width$}");
            match &r.metrics {
                Some(m) => {
                    for v in &m.to_array()[..7] {
                        row.push_str(&format!(" {v:>8.4}"));
                    }
                    if adabins {
                        row.push_str(&format!(" {:>8.4} {:>8.4}", m.log10, m.silog));
                    }
                }
                None => {
                    let n = if adabins { 9 } else { 7 };
                    for _ in 0..n {
                        row.push_str(&format!(" {:>8}", "-"));
                    }
                }
            }
            row.push_str(&format!(" {:>7}", r.images));
            println!("{row}");
        }
    }
    println!();
    for label in ["final", INT8_FINAL] {
        if let Some(s) = report.scales.get(label) {
            println!(
                "median-scale factor of {label}: mean {:.4}, std {:.4} over {} images",
                s.mean, s.std, s.images
            );
        }
    }
    println!(
        "{:.1} s ({:.2} s per image)",
        report.seconds,
        report.seconds / report.images.max(1) as f64
    );
}
