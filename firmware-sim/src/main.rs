//! `ctadepth-sim`: command line of the camera/scene simulator.

use anyhow::{bail, Result};
use clap::{Parser, Subcommand};
use ctadepth_sim::dataset::{write_dataset, DatasetConfig};
use ctadepth_sim::render::RenderOptions;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;

/// Camera and scene simulator of ctadepth: renders KITTI-like street drives (RGB, metric depth,
/// dynamic-object masks, camera poses and intrinsics).
#[derive(Parser, Debug)]
#[command(name = "ctadepth-sim", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Render a data set in the layout of docs/dataset.md (dataset.json is written last).
    Dataset(DatasetArgs),
    /// Render one frame as a contact sheet PNG (RGB above, depth as grey inverse depth, then the
    /// dynamic mask over a darkened RGB), for a quick look.
    Preview(PreviewArgs),
}

#[derive(Parser, Debug)]
struct PreviewArgs {
    /// Output PNG.
    #[arg(long)]
    out: PathBuf,
    /// Seed of the data set.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Sequence index within the data set.
    #[arg(long, default_value_t = 0)]
    sequence: u64,
    /// Frame index.
    #[arg(long, default_value_t = 0)]
    frame: usize,
    /// Frames of the sequence (the scene is sized for the drive).
    #[arg(long, default_value_t = 60)]
    frames: usize,
    /// Image size as HEIGHTxWIDTH.
    #[arg(long, default_value = "96x288", value_parser = parse_size)]
    size: (usize, usize),
    /// Ego speed in metres per frame.
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// K x K colour samples per pixel.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(1..=8))]
    supersample: u32,
}

#[derive(Parser, Debug)]
struct DatasetArgs {
    /// Output directory (created if needed; an existing dataset.json there is removed first).
    #[arg(long)]
    out: PathBuf,
    /// Number of sequences (seq_0000, seq_0001, ...), each a different street.
    #[arg(long, default_value_t = 4)]
    sequences: usize,
    /// Frames per sequence (10 Hz).
    #[arg(long, default_value_t = 30)]
    frames: usize,
    /// Image size as HEIGHTxWIDTH, e.g. 96x288.
    #[arg(long, default_value = "96x288", value_parser = parse_size)]
    size: (usize, usize),
    /// Seed: the same seed gives the same bytes; each sequence derives its own random stream.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Ego speed in metres per frame (1.0 = 10 m/s at 10 Hz).
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// Anti-aliasing: K x K stratified colour samples per pixel (1 = none). Depth and mask always
    /// come from the pixel centre.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(1..=8))]
    supersample: u32,
    /// Rendering threads (default: all cores). The output does not depend on it.
    #[arg(long)]
    threads: Option<usize>,
    /// Validation sequences, taken from the end (default: 10 % of the sequences, at least 1 when
    /// there are 3 or more).
    #[arg(long)]
    val_sequences: Option<usize>,
    /// Test sequences, taken just before the validation ones (default as --val-sequences).
    #[arg(long)]
    test_sequences: Option<usize>,
    /// Also write SEQ/velocity/<frame>.npy: float32 (H, W, 3), the velocity in m/s (camera axes of
    /// that frame) of the surface at each pixel centre, zero where static (docs/dataset.md).
    #[arg(long)]
    velocity: bool,
}

fn parse_size(s: &str) -> Result<(usize, usize), String> {
    let (h, w) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("expected HEIGHTxWIDTH, got {s:?}"))?;
    let h: usize = h.trim().parse().map_err(|e| format!("bad height {h:?}: {e}"))?;
    let w: usize = w.trim().parse().map_err(|e| format!("bad width {w:?}: {e}"))?;
    if h < 8 || w < 8 || h > 4096 || w > 8192 {
        return Err(format!("size {h}x{w} out of range (8..4096 x 8..8192)"));
    }
    Ok((h, w))
}

fn dataset(args: DatasetArgs) -> Result<()> {
    if !(args.speed.is_finite() && args.speed >= 0.0 && args.speed <= 10.0) {
        bail!("--speed must be within 0..10 m per frame");
    }
    let mut render = RenderOptions {
        supersample: args.supersample,
        ..RenderOptions::default()
    };
    if let Some(t) = args.threads {
        render.threads = t.max(1);
    }
    let cfg = DatasetConfig {
        out: args.out,
        sequences: args.sequences,
        frames: args.frames,
        height: args.size.0,
        width: args.size.1,
        seed: args.seed,
        speed: args.speed,
        render,
        val: args.val_sequences,
        test: args.test_sequences,
        velocity: args.velocity,
    };
    let total = (cfg.sequences * cfg.frames) as u64;
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} frames  {per_sec}  eta {eta}").expect("valid template"),
    );
    let summary = write_dataset(&cfg, |done| bar.set_position(done as u64))?;
    bar.finish_and_clear();
    println!(
        "wrote {} sequences x {} frames ({}x{}, supersample {}) to {}",
        cfg.sequences,
        cfg.frames,
        cfg.height,
        cfg.width,
        cfg.render.supersample,
        cfg.out.display()
    );
    println!(
        "splits: train {} sequences / {} samples, val {} / {}, test {} / {}",
        summary.sequences[0],
        summary.samples[0],
        summary.sequences[1],
        summary.samples[1],
        summary.sequences[2],
        summary.samples[2]
    );
    println!(
        "{} frames in {:.1} s: {:.1} frames/s on {} threads, {:.1} MB",
        summary.frames,
        summary.seconds,
        summary.frames as f64 / summary.seconds.max(1e-9),
        cfg.render.threads,
        summary.bytes as f64 / 1e6
    );
    Ok(())
}

fn preview(args: PreviewArgs) -> Result<()> {
    let (h, w) = args.size;
    let seq = ctadepth_sim::Sequence::new(args.seed, args.sequence, args.frames.max(args.frame + 1), args.speed);
    let cam = ctadepth_sim::render::Camera::kitti_like(w, h);
    let opts = RenderOptions {
        supersample: args.supersample,
        ..RenderOptions::default()
    };
    let frame = seq.render(&cam, args.frame, &opts);
    let sheet = ctadepth_sim::dataset::contact_sheet(&frame);
    image::save_buffer(
        &args.out,
        &sheet,
        w as u32,
        3 * h as u32,
        image::ExtendedColorType::Rgb8,
    )?;
    let valid = frame.depth.iter().filter(|d| **d > 0.0).count();
    let dynamic = frame.mask.iter().filter(|m| **m > 0).count();
    println!(
        "wrote {}: {} moving cars in the scene, {:.1} % pixels with depth, {:.1} % dynamic",
        args.out.display(),
        seq.scene.moving_cars(),
        100.0 * valid as f64 / (w * h) as f64,
        100.0 * dynamic as f64 / (w * h) as f64
    );
    Ok(())
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Command::Dataset(args) => dataset(args),
        Command::Preview(args) => preview(args),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn sizes_and_flags() {
        assert_eq!(parse_size("96x288"), Ok((96, 288)));
        assert_eq!(parse_size("48X144"), Ok((48, 144)));
        assert!(parse_size("96").is_err());
        assert!(parse_size("4x4").is_err());
        Cli::command().debug_assert();
        let cli = Cli::try_parse_from([
            "ctadepth-sim",
            "dataset",
            "--out",
            "x",
            "--size",
            "48x144",
            "--val-sequences",
            "0",
        ])
        .unwrap();
        let Command::Dataset(a) = cli.command else {
            panic!("not dataset")
        };
        assert_eq!(
            (a.size, a.val_sequences, a.test_sequences, a.supersample),
            ((48, 144), Some(0), None, 2)
        );
    }
}
