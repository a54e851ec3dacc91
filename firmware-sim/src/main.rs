//! `ctadepth-sim`: command line of the camera/scene simulator.

use anyhow::{anyhow, bail, Context, Result};
use clap::{Parser, Subcommand};
use ctadepth_runtime::kernels::path::KernelChoice;
use ctadepth_sim::dataset::{write_dataset, DatasetConfig};
use ctadepth_sim::ecu::{self, CountingAlloc, EcuConfig, FrameSource};
use ctadepth_sim::render::RenderOptions;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;

/// Counts allocations on the ECU threads after boot, so that `ecu` fails if its loop allocates.
#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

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
    /// Simulate the ECU firmware on the host: boot the runtime on a blob (one arena, two pinned
    /// worker cores, no allocation after boot), feed it the camera frames of a drive at a fixed
    /// rate, stream each frame's encoder once into a feature cache and run the per-reference part
    /// per frame; print latency (min / p50 / p99 / max), deadline misses, dropped frames, per-core
    /// busy share, memory and a per-op-kind profile.
    Ecu(EcuArgs),
}

#[derive(Parser, Debug)]
struct EcuArgs {
    /// Integer blob (.ctd from `ctadepth convert`; streaming needs format 3, with a stream plan).
    /// Default: the bundled tiny model (tests/fixtures/exact/tiny.ctd, built into the binary).
    #[arg(long, value_name = "M.ctd")]
    model: Option<PathBuf>,
    /// Render the drive with the simulator: sequence 0 of the data set with this seed, at the
    /// model's input size, with KITTI-like intrinsics and ground-truth depth (the default, with
    /// seed 0, when --images is not given).
    #[arg(long, value_name = "S", conflicts_with = "images")]
    seed: Option<u64>,
    /// Replay a sequence's image folder instead: its PNGs in name order, which must be at the
    /// model's input size (e.g. models/test-sequence/seq_0000/image); intrinsics from the
    /// sequence's calib.txt beside the folder, ground truth from its depth/ folder where present.
    #[arg(long, value_name = "DIR")]
    images: Option<PathBuf>,
    /// Camera frames to run (default: 30 rendered frames, or every image of --images).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..=100_000))]
    frames: Option<u32>,
    /// Camera rate in frames per second; each frame's deadline is 1/hz after its capture, and a
    /// frame already past it skips its per-reference part (dropped; its encoder still runs). 0:
    /// each frame as soon as the previous one is done, no deadline, nothing dropped.
    #[arg(long, value_name = "HZ", default_value_t = 10.0)]
    hz: f64,
    /// Worker cores each op is split over (1 = the ECU thread alone; at most the blob's scratch
    /// slots, 2 for blobs from `convert`), each pinned to its own CPU where the OS allows it.
    #[arg(long, value_name = "W", default_value_t = 2, value_parser = clap::value_parser!(u16).range(1..=64))]
    workers: u16,
    /// Kernel path: auto (the fastest this CPU has), reference (the scalar oracle), avx2, avx512
    /// (AVX-512 VNNI), neon or dotprod. A path this CPU lacks is refused. Every path gives the
    /// same depth bytes.
    #[arg(long, default_value = "auto", value_parser = ["auto", "reference", "avx2", "avx512", "neon", "dotprod"])]
    kernels: String,
    /// Run the whole network per reference frame (`Engine::run_with`, every neighbour's encoder
    /// again) instead of streaming, to compare the two latencies; the depth bytes are the same.
    /// Works with blobs that have no stream plan.
    #[arg(long)]
    full: bool,
    /// Weight scrubbing: the blob is cut into this many slices and one slice's CRC is re-checked
    /// after every camera frame (a bit flipped in the blob after boot stops the run within this
    /// many frames); 0 turns it off. 1 to 256.
    #[arg(long, value_name = "N", default_value_t = ctadepth_sim::ecu::DEFAULT_SCRUB_SLICES as u16, value_parser = clap::value_parser!(u16).range(0..=256))]
    scrub_slices: u16,
    /// Write the report (everything the table shows, the profile and every frame's timing) as
    /// JSON to this file.
    #[arg(long, value_name = "R.json")]
    report: Option<PathBuf>,
    /// Write a PNG per frame (camera image above, depth as inverse depth on magma, ground truth
    /// below where known; black: no reference, dark red: dropped) and strip.png, one column of
    /// thumbnails per frame with a latency bar against the deadline, into this folder.
    #[arg(long, value_name = "D")]
    png_dir: Option<PathBuf>,
    /// Write each computed reference frame's depth as <frame name>.npy (float32 H x W, metres, 0
    /// = invalid) into this folder: the bytes `ctadepth run --model M --out` writes for that
    /// frame and its neighbours.
    #[arg(long, value_name = "O")]
    out_dir: Option<PathBuf>,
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

fn ecu(args: EcuArgs) -> Result<()> {
    let kernels =
        KernelChoice::parse(&args.kernels).ok_or_else(|| anyhow!("--kernels {}: unknown kernel path", args.kernels))?;
    let cfg = EcuConfig {
        model: args.model,
        source: match (args.images, args.seed) {
            (Some(dir), _) => FrameSource::Images(dir),
            (None, seed) => FrameSource::Seed(seed.unwrap_or(0)),
        },
        frames: args.frames.map(|n| n as usize),
        hz: args.hz,
        workers: args.workers as usize,
        kernels,
        full: args.full,
        keep_depth: args.png_dir.is_some() || args.out_dir.is_some(),
        scrub_slices: args.scrub_slices as usize,
    };
    // Outputs are made before the run, so that a bad path stops it before boot.
    for dir in args.png_dir.iter().chain(&args.out_dir) {
        ecu::images::create_dir(dir)?;
    }
    let report_file = args
        .report
        .as_ref()
        .map(|p| std::fs::File::create(p).with_context(|| format!("--report {}: cannot create", p.display())))
        .transpose()?;
    let run = ecu::run(&cfg)?;
    print!("{}", run.report.table());
    if let (Some(mut file), Some(path)) = (report_file, &args.report) {
        std::io::Write::write_all(&mut file, run.report.json().as_bytes())
            .with_context(|| format!("--report {}: cannot write", path.display()))?;
        println!("wrote {}", path.display());
    }
    if let Some(dir) = &args.png_dir {
        let files = ecu::images::write_pngs(&run, dir)?;
        println!(
            "wrote {} PNGs into {} (strip.png: the whole run)",
            files.len(),
            dir.display()
        );
    }
    if let Some(dir) = &args.out_dir {
        let files = ecu::images::write_npys(&run, dir)?;
        println!("wrote {} depth .npy files into {}", files.len(), dir.display());
    }
    Ok(())
}

fn main() -> std::process::ExitCode {
    restore_default_sigpipe();
    let result = match Cli::parse().command {
        Command::Dataset(args) => dataset(args),
        Command::Preview(args) => preview(args),
        Command::Ecu(args) => ecu(args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            // The message and its causes, never a backtrace: these are input errors, not bugs.
            let mut text = format!("Error: {e}");
            for cause in e.chain().skip(1) {
                let c = cause.to_string();
                if !text.contains(&c) {
                    text.push_str("\n  caused by: ");
                    text.push_str(&c);
                }
            }
            eprintln!("{text}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// Rust ignores SIGPIPE, so `println!` panics when stdout is a closed pipe (`... | head`); the
/// default action ends the process quietly, as for any command-line tool.
fn restore_default_sigpipe() {
    #[cfg(unix)]
    // SAFETY: called first thing in main, before any other thread exists; SIG_DFL is a valid
    // disposition for SIGPIPE.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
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
