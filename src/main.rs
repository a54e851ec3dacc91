//! `ctadepth`: the host command line of the ctadepth runtime.
//!
//! It wires the crates together and holds no maths of its own: `inspect` describes a checkpoint,
//! `run` runs the float executor of `ctadepth-converter` on frames.

mod bench;
mod compare;
mod convert;
mod eval;
mod exec;
mod frames;
mod io;
mod validate;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use ctadepth_converter::graph::{self, Graph};
use ctadepth_converter::{Checkpoint, FloatInputs, FloatModel};
use ctadepth_runtime::kernels::reference::winograd::WinogradVariant;
use ctadepth_runtime::kernels::Conv2dShape;
use ctadepth_runtime::program::Op;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Parser)]
#[command(
    name = "ctadepth",
    version,
    about = "CTA-Depth multi-frame monocular depth: convert a checkpoint into an integer blob, run \
             checkpoints in float and blobs on the integer engine, evaluate, benchmark"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print a checkpoint's configuration, parameter count and MACs per module, or an integer
    /// blob's size, arena bytes, largest live set and ops.
    Inspect {
        /// A checkpoint (safetensors with the ctadepth config in its metadata) or a blob (.ctd
        /// from `ctadepth convert`).
        weights: PathBuf,
        /// Blobs only: also write the blob's sizes as C `#define`s to FILE (`-`: stdout, instead
        /// of the report): PREFIX_ARENA_BYTES, _ARENA_ALIGN, _CACHE_BYTES, _HEIGHT, _WIDTH,
        /// _FRAME_BYTES, _OUTPUT_FLOATS, _FRAME_COUNT, _FRAME_OFFSETS, _POSE_COUNT, _MAX_WORKERS,
        /// _STREAM_LAG, _STREAM_FIRST_REFERENCE, _STREAM_START_FRAMES and _BLOB_BYTES, for a
        /// static arena in C firmware (capi/README.md).
        #[arg(long, value_name = "FILE")]
        c_header: Option<PathBuf>,
        /// The prefix of the names `--c-header` writes (a C identifier).
        #[arg(long, value_name = "PREFIX", default_value = ctadepth_capi::c_header::DEFAULT_PREFIX, requires = "c_header")]
        c_prefix: String,
    },
    /// Run the network on a reference frame and its neighbours: a checkpoint (`--weights`) in
    /// float, or an integer blob (`--model`) on the integer engine, as the ECU runs it.
    Run(RunArgs),
    /// Convert a checkpoint into an integer blob (calibration, lowering, memory plan).
    Convert(convert::ConvertArgs),
    /// Compare the int8 engine with the float executor tensor by tensor (SQNR, max error, cosine).
    Validate(validate::ValidateArgs),
    /// Time an int8 blob on the engine: latency (min / median / p90) and a per-op-kind profile.
    Bench(bench::BenchArgs),
    /// Evaluate the float network and/or an int8 blob on a dataset split (KITTI Eigen protocol, spec section 6).
    Eval(eval::EvalArgs),
}

#[derive(Parser)]
struct RunArgs {
    #[command(flatten)]
    exec: exec::ExecArgs,
    /// Checkpoint (safetensors) to run in float.
    #[arg(long, required_unless_present = "model")]
    weights: Option<PathBuf>,
    /// Integer blob (from `convert`) to run on the integer engine instead.
    #[arg(long, conflicts_with = "weights")]
    model: Option<PathBuf>,
    /// A frame as OFFSET=PATH (repeat: 0 is the reference, -1 the previous frame, ...). Exactly
    /// the offsets of the checkpoint's refine_offsets and lge_offsets plus 0 are required. PATH is
    /// a float32 .npy of shape (3, H, W) in [0, 1] at the network size, or an image (PNG/JPEG),
    /// resized to the network size with a Lanczos3 filter.
    #[arg(
        long = "frame",
        value_name = "OFFSET=PATH",
        required = true,
        allow_hyphen_values = true
    )]
    frames: Vec<String>,
    /// Camera intrinsics fx,fy,cx,cy in pixels of the frames as given; they are scaled by plain
    /// ratios to the network size.
    #[arg(long, value_name = "FX,FY,CX,CY", allow_hyphen_values = true)]
    intrinsics: String,
    /// Write the full-resolution depth (metres, 0 = invalid) as a float32 .npy of shape (H, W).
    #[arg(long, value_name = "PATH")]
    out: Option<PathBuf>,
    /// Write a colour-mapped depth image (PNG) to look at.
    #[arg(long, value_name = "PATH")]
    png: Option<PathBuf>,
    /// Write every named intermediate tensor as DIR/<name>.npy (float32, NCHW with batch 1;
    /// poses (1, 6)), e.g. frame-1/e1.npy, init/invdepth.npy, stage2/pose1.npy, final/depth.npy.
    #[arg(long, value_name = "DIR")]
    dump: Option<PathBuf>,
}

fn main() -> std::process::ExitCode {
    restore_default_sigpipe();
    let result = match Cli::parse().command {
        Command::Inspect {
            weights,
            c_header,
            c_prefix,
        } => inspect(&weights, c_header.as_deref(), &c_prefix),
        Command::Run(args) => run(&args),
        Command::Convert(args) => convert::convert(&args),
        Command::Validate(args) => validate::validate(&args),
        Command::Eval(args) => eval::run(&args),
        Command::Bench(args) => bench::bench(&args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{}", error_report(&e));
            std::process::ExitCode::FAILURE
        }
    }
}

/// An error as the user sees it: `Error: <message>`, then one `caused by:` line per cause that
/// the lines before do not already say (many errors repeat their source in their message). Never
/// a backtrace, whatever `RUST_BACKTRACE` says: these are input errors, not bugs.
fn error_report(e: &anyhow::Error) -> String {
    let mut text = format!("Error: {e}");
    for cause in e.chain().skip(1) {
        let c = cause.to_string();
        if !text.contains(&c) {
            text.push_str("\n  caused by: ");
            text.push_str(&c);
        }
    }
    text
}

/// Rust ignores SIGPIPE, so `println!` panics when stdout is a closed pipe (`ctadepth ... | head`);
/// the default action ends the process quietly, as for any command-line tool.
fn restore_default_sigpipe() {
    #[cfg(unix)]
    // SAFETY: called first thing in main, before any other thread exists; SIG_DFL is a valid
    // disposition for SIGPIPE.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

fn load(weights: &Path) -> Result<(Checkpoint, Graph)> {
    let ckpt = Checkpoint::from_path(weights).with_context(|| format!("reading checkpoint {}", weights.display()))?;
    let graph = graph::build(&ckpt.config);
    Ok((ckpt, graph))
}

/// An integer blob: what the firmware needs to know before linking it.
fn inspect_blob(path: &Path, bytes: &[u8], c_out: Option<(&Path, &str)>) -> Result<()> {
    let aligned = ctadepth_converter::blob::AlignedBytes::copy_from(bytes);
    let model = ctadepth_runtime::model::Model::parse(aligned.as_slice())
        .map_err(|e| anyhow::anyhow!("{}: not a valid ctadepth blob: {e}", path.display()))?;
    if let Some((out, prefix)) = c_out {
        let name = path
            .file_name()
            .map_or_else(|| path.display().to_string(), |n| n.to_string_lossy().into_owned());
        let text = ctadepth_capi::c_header::render(&model, bytes.len(), &name, prefix);
        if out == Path::new("-") {
            print!("{text}");
            return Ok(());
        }
        std::fs::write(out, text).with_context(|| format!("writing {}", out.display()))?;
        eprintln!("wrote {}", out.display());
    }
    let c = model.view().config();
    let n = model.tensor_count() as usize;
    // Lifetimes from the op order: a tensor lives from its first write (or op 0 for a graph
    // input) to its last read.
    let (mut first, mut last) = (vec![usize::MAX; n], vec![0usize; n]);
    let mut kinds: BTreeMap<&'static str, usize> = BTreeMap::new();
    let mut ops = 0;
    // Distinct weight items (the refiner's iterations share theirs): direct and Winograd bytes.
    let (mut direct_items, mut winograd_items) = (BTreeMap::new(), BTreeMap::new());
    // Conv multiplications of one run: the direct method's, and with the Winograd ops'.
    let (mut direct_mults, mut winograd_mults) = (0u64, 0u64);
    for (i, op) in model.ops().enumerate() {
        let op = op.map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        *kinds.entry(op.kind()).or_default() += 1;
        let conv = match &op {
            Op::Conv {
                input,
                output,
                kernel,
                weights,
                ..
            } => {
                direct_items.insert(weights.offset, weights.len);
                Some((*input, *output, *kernel, false))
            }
            Op::ConvWinograd {
                input,
                output,
                weights,
                transformed_weights,
                ..
            }
            | Op::ConvWinograd1d {
                input,
                output,
                weights,
                transformed_weights,
                ..
            } => {
                direct_items.insert(weights.offset, weights.len);
                winograd_items.insert(transformed_weights.offset, transformed_weights.len);
                Some((*input, *output, op.winograd_kernel().unwrap_or((3, 3)), true))
            }
            _ => None,
        };
        if let Some((input, output, (kh, kw), winograd)) = conv {
            let desc = |t| model.tensor(t).map_err(|e| anyhow::anyhow!("{e}"));
            let (x, y) = (desc(input)?, desc(output)?);
            let pairs = y.c as u64 * x.c as u64;
            let direct = y.h as u64 * y.w as u64 * kh as u64 * kw as u64 * pairs;
            direct_mults += direct;
            let shape = Conv2dShape::new(
                x.h as usize,
                x.w as usize,
                x.c as usize,
                y.c as usize,
                kh as usize,
                kw as usize,
            );
            winograd_mults += match WinogradVariant::of(&shape).filter(|_| winograd) {
                // One product per position, channel pair and tile of 4 output pixels.
                Some(v) => {
                    let (th, tw) = v.tile();
                    (y.h as u64).div_ceil(th as u64) * (y.w as u64).div_ceil(tw as u64) * v.points() as u64 * pairs
                }
                None => direct,
            };
        }
        op.for_each_input(|t| {
            let t = t as usize;
            first[t] = first[t].min(i);
            last[t] = last[t].max(i);
        });
        if let Some(o) = op.output() {
            let o = o as usize;
            first[o] = first[o].min(i);
            last[o] = last[o].max(i);
        }
        ops = i + 1;
    }
    let mut delta = vec![0i64; ops + 1];
    for t in 0..n {
        if first[t] == usize::MAX {
            continue;
        }
        let bytes = model.tensor(t as u32).map_err(|e| anyhow::anyhow!("{e}"))?.bytes as i64;
        delta[first[t]] += bytes;
        delta[last[t] + 1] -= bytes;
    }
    let (mut live, mut peak, mut peak_op) = (0i64, 0i64, 0usize);
    for (i, d) in delta.iter().take(ops).enumerate() {
        live += d;
        if live > peak {
            (peak, peak_op) = (live, i);
        }
    }
    let mib = |b: f64| b / (1024.0 * 1024.0);
    println!("blob         {} ({} bytes)", path.display(), bytes.len());
    println!("preset       {}, input {} x {}", c.preset, c.height, c.width);
    println!(
        "frames       refine {:?}, lge {:?}",
        c.refine_offsets.as_slice(),
        c.lge_offsets.as_slice()
    );
    println!(
        "arena        {} bytes ({:.2} MiB); largest live set {:.2} MiB at op {peak_op}",
        model.arena_bytes(),
        mib(model.arena_bytes() as f64),
        mib(peak as f64)
    );
    let h = model.header();
    println!(
        "scratch      {} slots x {} bytes (one per worker; the largest op scratch of any kernel path, e.g. the conv im2col panel)",
        h.scratch_slots, h.scratch_bytes
    );
    let sum = |m: &BTreeMap<u32, u32>| m.values().fold(0.0, |s, &l| s + l as f64);
    println!(
        "weights      conv weights packed 16x4, {:.2} MiB (blob format {}; docs/format.md)",
        mib(sum(&direct_items)),
        model.view().header().version
    );
    let kind = |k: &str| kinds.get(k).copied().unwrap_or(0);
    let convs = kind("conv") + kind("conv_winograd") + kind("conv_winograd_1d");
    println!(
        "winograd     {} of {convs} convs exact Winograd on avx2 and neon (avx512, dotprod, reference: direct): {} F(2x2, 3x3) (3x3), {} F(4, 5) (1x5, 5x1); transformed weights {:.2} MiB (`convert --conv direct` leaves them out)",
        kind("conv_winograd") + kind("conv_winograd_1d"),
        kind("conv_winograd"),
        kind("conv_winograd_1d"),
        mib(sum(&winograd_items))
    );
    println!(
        "conv mults   {:.3} G per run direct, {:.3} G with the Winograd ops ({:.2}x fewer)",
        direct_mults as f64 / 1e9,
        winograd_mults as f64 / 1e9,
        direct_mults as f64 / winograd_mults.max(1) as f64
    );
    match model.stream_plan() {
        Some(p) => println!(
            "stream       encoder ops {}..{} once per camera frame, per-reference ops {}..{}; cache {} slots x {} bytes = {} bytes (in the arena)",
            p.encoder_ops.0,
            p.encoder_ops.1,
            p.reference_first_op,
            h.op_count,
            p.slots,
            p.slot_bytes,
            p.cache_bytes()
        ),
        None => println!("stream       no stream plan (format 2): full runs only"),
    }
    println!("program      {n} tensors, {ops} ops");
    for (kind, count) in kinds {
        println!("  {kind:<24} {count:>5}");
    }
    Ok(())
}

fn inspect(weights: &Path, c_out: Option<&Path>, c_prefix: &str) -> Result<()> {
    let bytes = std::fs::read(weights).with_context(|| format!("reading {}", weights.display()))?;
    let is_blob_name = weights.extension().is_some_and(|e| e.eq_ignore_ascii_case("ctd"));
    if bytes.starts_with(b"CTADEPTH") || is_blob_name {
        if c_out.is_some() {
            ctadepth_capi::c_header::check_prefix(c_prefix).map_err(anyhow::Error::msg)?;
        }
        return inspect_blob(weights, &bytes, c_out.map(|o| (o, c_prefix)));
    }
    if c_out.is_some() {
        bail!(
            "{}: --c-header describes a blob (.ctd from `ctadepth convert`), not a checkpoint",
            weights.display()
        );
    }
    drop(bytes);
    let (ckpt, graph) = load(weights)?;
    ckpt.check_params(&graph.params)
        .with_context(|| format!("{}: weights do not fit the graph", weights.display()))?;
    let c = &ckpt.config;
    println!("checkpoint   {}", weights.display());
    println!("preset       {}  (stored as {:?})", c.preset, ckpt.dtype);
    println!(
        "input        {} x {} (feature grid {} x {})",
        c.height,
        c.width,
        c.feat_height(),
        c.feat_width()
    );
    println!(
        "frames       refine {:?}, lge {:?}",
        c.refine_offsets.as_slice(),
        c.lge_offsets.as_slice()
    );
    println!("schedule     {} stages x {} iterations", c.stages, c.iters);
    println!(
        "widths       resnet {:?}, ppm {}, mae {:?} (heads {:?}), feature {}, hidden {}, context {}, motion {}, dqk {}",
        c.resnet_widths,
        c.ppm_channels,
        c.mae_dims,
        c.mae_heads,
        c.feature_dim,
        c.hidden_dim,
        c.context_dim,
        c.motion_dim,
        c.dqk
    );
    println!(
        "parameters   {} ({} tensors)",
        ckpt.parameter_count(),
        ckpt.keys().count()
    );
    println!(
        "graph        {} ops, {} tensors",
        graph.nodes.len(),
        graph.tensors.len()
    );
    println!("MACs per inference at {} x {}:", c.height, c.width);
    let rows = graph.macs_by_module();
    let total: u64 = rows.iter().map(|r| r.1).sum();
    for (module, macs) in rows.iter().filter(|r| r.1 > 0) {
        println!(
            "  {module:<16} {:>10.3} GMAC  {:5.1} %",
            *macs as f64 / 1e9,
            100.0 * *macs as f64 / total as f64
        );
    }
    println!("  {:<16} {:>10.3} GMAC", "total", total as f64 / 1e9);
    let (_, arena) = ctadepth_converter::plan::estimate_int8_arena(&graph);
    let mib = |b: usize| b as f64 / (1u64 << 20) as f64;
    println!(
        "int8 arena (estimate)  {:.1} MiB (largest live set {:.1} MiB at op {} {})",
        mib(arena.arena_bytes),
        mib(arena.peak_live_bytes),
        arena.peak_op,
        graph.tensors[graph.nodes[arena.peak_op].output.0].name
    );
    Ok(())
}

/// Reserves the files `run` writes (`--out`, `--png`, `--dump`), before the network runs.
struct RunOutputs {
    outputs: io::Outputs,
    out: Option<PathBuf>,
    png: Option<PathBuf>,
}

impl RunOutputs {
    fn new(args: &RunArgs) -> Result<Self> {
        let mut outputs = io::Outputs::new();
        let out = args.out.as_ref().map(|p| outputs.file("--out", p, true)).transpose()?;
        let png = args.png.as_ref().map(|p| outputs.file("--png", p, true)).transpose()?;
        if let Some(dir) = &args.dump {
            outputs.dir("--dump", dir)?;
        }
        Ok(Self { outputs, out, png })
    }

    /// Writes the depth as `--out` and `--png` ask.
    fn write_depth(&self, depth: &ndarray::ArrayView2<f32>) -> Result<()> {
        if let Some(tmp) = &self.out {
            io::write_npy(tmp, depth)?;
        }
        if let Some(tmp) = &self.png {
            io::write_depth_png(tmp, depth)?;
        }
        Ok(())
    }

    /// Renames everything into place and says what was written.
    fn commit(self, args: &RunArgs) -> Result<()> {
        self.outputs.commit()?;
        for path in args.out.iter().chain(&args.png) {
            println!("wrote {}", path.display());
        }
        Ok(())
    }
}

fn run_model(model: &Path, args: &RunArgs) -> Result<()> {
    let start = Instant::now();
    let exec = args.exec.exec()?;
    if args.dump.is_some() {
        bail!("--dump is only for the float network (--weights); the int8 engine hands out only the final depth");
    }
    let ((depth, poses), files) =
        exec::run_int(model, &args.frames, &args.intrinsics, &exec, || RunOutputs::new(args))?;
    println!(
        "integer inference: {:.3} s (load and run; kernels {}, {} threads)",
        start.elapsed().as_secs_f64(),
        exec.kernels().name(),
        exec.threads()
    );
    let valid = depth.iter().filter(|d| **d > 0.0).count();
    println!("depth: {valid} of {} pixels valid", depth.len());
    for (o, p) in poses {
        let v: Vec<String> = p.iter().map(|x| format!("{x:+.5}")).collect();
        println!("pose {o:+}: [{}]", v.join(", "));
    }
    files.write_depth(&depth.view())?;
    files.commit(args)
}

fn run(args: &RunArgs) -> Result<()> {
    if let Some(model) = &args.model {
        return run_model(model, args);
    }
    let weights = args.weights.as_ref().context("--weights or --model is required")?;
    let (ckpt, graph) = load(weights)?;
    let cfg = ckpt.config.clone();
    let model = FloatModel::new(graph, &ckpt)
        .with_context(|| format!("{}: weights do not fit the graph", weights.display()))?;
    let (net_w, net_h) = (cfg.width as usize, cfg.height as usize);
    let (frames, intrinsics) = frames::load_frames(&args.frames, &args.intrinsics, net_w, net_h)?;
    let needed: Vec<i32> = cfg.frame_offsets().iter().copied().collect();
    frames::check_offsets(&frames, &needed, "the model (its refine_offsets/lge_offsets)")?;
    let mut files = RunOutputs::new(args)?;
    let start = Instant::now();
    let outputs = model.run(&FloatInputs { frames, intrinsics })?;
    let elapsed = start.elapsed();
    let depth = outputs["final/depth"].index_axis(ndarray::Axis(0), 0).to_owned();
    let valid: Vec<f32> = depth.iter().copied().filter(|d| *d > 0.0).collect();
    let (lo, hi) = valid
        .iter()
        .fold((f32::INFINITY, 0.0f32), |(lo, hi), &d| (lo.min(d), hi.max(d)));
    println!(
        "float inference: {:.3} s ({} x {}, preset {})",
        elapsed.as_secs_f64(),
        net_h,
        net_w,
        cfg.preset
    );
    println!(
        "depth: {} of {} pixels valid, range {lo:.3} .. {hi:.3}",
        valid.len(),
        depth.len()
    );
    for o in cfg.refine_offsets.iter() {
        let p = &outputs[&format!("stage{}/pose{o}", cfg.stages)];
        let v: Vec<String> = p.iter().map(|x| format!("{x:+.5}")).collect();
        println!("pose {o:+}: [{}]", v.join(", "));
    }
    files.write_depth(&depth.view())?;
    if let Some(dir) = &args.dump {
        for (name, t) in &outputs {
            let path = files.outputs.file("--dump", &dir.join(format!("{name}.npy")), true)?;
            if name.contains("/pose") && t.dim() == (6, 1, 1) {
                let v = t.view().into_shape_with_order((1, 6))?;
                io::write_npy(&path, &v)?;
            } else {
                let v = t.view().insert_axis(ndarray::Axis(0));
                io::write_npy(&path, &v)?;
            }
        }
    }
    files.commit(args)?;
    if let Some(dir) = &args.dump {
        println!("dumped {} tensors into {}", outputs.len(), dir.display());
    }
    Ok(())
}
