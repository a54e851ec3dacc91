//! `ctadepth bench`: whole-network latency of an int8 blob (min / median / p90 over runs) and a
//! per-op-kind profile (time, share, MACs, GMAC/s, share of this machine's int8 peak).
//!
//! The timed runs call `Engine::run_with` and nothing else; the profile comes from one extra run
//! through `Engine::run_observed`, timing the gaps between consecutive op callbacks. A blob with a
//! stream plan is also timed as a camera stream (`Stream::encode_frame` then
//! `Stream::run_reference` per frame, in steady state), with the same runs alternating between
//! the two so both see the same machine load.

use anyhow::{anyhow, Context, Result};
use clap::Args;
use ctadepth_converter::host::HostArena;
use ctadepth_runtime::engine::{Engine, Output};
use ctadepth_runtime::model::Model;
use ctadepth_runtime::program::{Op, TensorDesc};
use ctadepth_runtime::stream::Stream;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `ctadepth bench`.
#[derive(Args)]
pub struct BenchArgs {
    /// Integer blob (from `convert`) to time.
    #[arg(long, value_name = "M.ctd")]
    model: PathBuf,
    #[command(flatten)]
    exec: crate::exec::ExecArgs,
    /// Timed runs (after one warm-up run).
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..), allow_negative_numbers = true)]
    runs: u32,
    /// Write the latencies and the profile as JSON to this file.
    #[arg(long, value_name = "F")]
    json: Option<PathBuf>,
    /// Int8 peak of ONE core in GMAC/s that the profile's "% peak" column divides by (times the
    /// thread count). Default: the AVX2 `vpmaddwd` + `vpaddd` ceiling (the exact int8 route the
    /// AVX2 kernels take) measured on this machine's AMD EPYC (Zen 3) by `cargo bench --bench
    /// peak`; give the figure of your CPU for others.
    #[arg(long, default_value_t = 82.0, value_parser = positive_f64, allow_negative_numbers = true)]
    peak_gmacs: f64,
    /// Camera frame rate (Hz) for the streaming report's capture-to-depth latency: the time from
    /// a frame's arrival to its own depth is the stream's lag (the blob's largest positive frame
    /// offset) times the frame period plus the compute of the frame that completes it.
    #[arg(long, default_value_t = 10.0, value_parser = positive_f64, allow_negative_numbers = true)]
    camera_hz: f64,
}

/// A finite number above zero.
fn positive_f64(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        Ok(v) => Err(format!("{v} is not a positive finite number")),
        Err(e) => Err(e.to_string()),
    }
}

/// One row of the profile.
#[derive(Serialize)]
struct KindRow {
    kind: &'static str,
    ops: usize,
    ms: f64,
    share: f64,
    macs: u64,
    gmacs: f64,
    peak_share: f64,
}

/// Time per network module (the blob's module spans), summed over its spans.
#[derive(Serialize)]
struct ModuleRow {
    module: String,
    ops: usize,
    ms: f64,
    share: f64,
    macs: u64,
}

/// What `--json` writes.
#[derive(Serialize)]
struct Report {
    model: String,
    kernels: &'static str,
    threads: usize,
    runs_ms: Vec<f64>,
    min_ms: f64,
    median_ms: f64,
    p90_ms: f64,
    macs: u64,
    profile: Vec<KindRow>,
    modules: Vec<ModuleRow>,
    stream: Option<StreamReport>,
}

/// Streaming latency per camera frame (steady state: one encoder, one per-reference part).
#[derive(Serialize)]
struct StreamReport {
    frame_ms: Vec<f64>,
    encode_ms: Vec<f64>,
    reference_ms: Vec<f64>,
    median_frame_ms: f64,
    median_encode_ms: f64,
    median_reference_ms: f64,
    /// Median full run over median streaming frame, from the alternating runs.
    speedup: f64,
    cache_bytes: usize,
    /// Frames the reference lags the newest camera frame (0 for a causal model).
    lag_frames: u64,
    /// The frame rate `--camera-hz` assumed for the capture-to-depth figures.
    camera_hz: f64,
    /// Per streamed frame: lag x frame period + the frame's compute.
    capture_to_depth_ms: Vec<f64>,
    median_capture_to_depth_ms: f64,
    p99_capture_to_depth_ms: f64,
}

/// Multiply-accumulates of one op (0 for ops that are not products).
fn macs(model: &Model<'_>, op: &Op) -> u64 {
    let d = |t: u32| model.tensor(t).ok();
    let n = |d: &TensorDesc| d.h as u64 * d.w as u64;
    match *op {
        Op::Conv {
            input, output, kernel, ..
        } => match (d(input), d(output)) {
            (Some(i), Some(y)) => n(&y) * y.c as u64 * kernel.0 as u64 * kernel.1 as u64 * i.c as u64,
            _ => 0,
        },
        Op::AttentionMatrix { q, .. } => d(q).map_or(0, |q| n(&q) * n(&q) * q.c as u64),
        Op::AttentionApply { v, .. } => d(v).map_or(0, |v| n(&v) * n(&v) * v.c as u64),
        Op::WindowAttention { output, window, .. } => {
            d(output).map_or(0, |y| 2 * n(&y) * (window as u64 * window as u64) * y.c as u64)
        }
        _ => 0,
    }
}

/// Deterministic frames with texture (the engine's time does not depend on content but for the
/// warp's in-bounds share).
fn synthetic_frames(model: &Model<'_>) -> Vec<(i32, Vec<u8>)> {
    let (h, w) = model.input_size();
    model
        .header()
        .frames
        .iter()
        .map(|&(o, _)| {
            let mut v = Vec::with_capacity(h * w * 3);
            for y in 0..h {
                for x in 0..w {
                    for c in 0..3 {
                        let t = (x as i64 * 7 + y as i64 * 3 + o as i64 * 5 + c * 50) as u64;
                        v.push((t.wrapping_mul(2654435761) >> 7) as u8 / 2 + (x * 128 / w) as u8);
                    }
                }
            }
            (o, v)
        })
        .collect()
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i]
}

/// `ctadepth bench`.
pub fn bench(args: &BenchArgs) -> Result<()> {
    let blob = crate::exec::read_blob(&args.model)?;
    let model = crate::exec::parse_blob(&args.model, &blob)?;
    let exec = args.exec.exec()?;
    let mut outputs = crate::io::Outputs::new();
    let json = args
        .json
        .as_ref()
        .map(|p| outputs.file("--json", p, false))
        .transpose()?;
    let options = exec.options();
    let (h, w) = model.input_size();
    let frames = synthetic_frames(&model);
    let refs: Vec<(i32, &[u8])> = frames.iter().map(|(o, v)| (*o, v.as_slice())).collect();
    let k = [0.58 * w as f32, 1.92 * h as f32, 0.5 * w as f32, 0.5 * h as f32];
    let mut arena = HostArena::new(model.arena_bytes());
    let (mut inv, mut depth) = (vec![0f32; h * w], vec![0f32; h * w]);
    let mut run = |observe: Option<&mut dyn FnMut(u32)>| -> Result<f64> {
        let mut out = Output::new(&mut inv, &mut depth);
        let t = Instant::now();
        match observe {
            None => Engine::run_with(&model, arena.bytes_mut(), &refs, k, &mut out, &options),
            Some(f) => Engine::run_observed(&model, arena.bytes_mut(), &refs, k, &mut out, &options, |i, _, _| f(i)),
        }
        .map_err(|e| anyhow!("int8 engine: {e}"))?;
        Ok(t.elapsed().as_secs_f64() * 1e3)
    };
    run(None)?; // warm-up: page in the blob and the arena, wake the pool
    let mut stream = model
        .stream_plan()
        .map(|_| Stream::new(&model))
        .transpose()
        .map_err(|e| anyhow!("stream: {e}"))?;
    let mut stream_arena = HostArena::new(if stream.is_some() { model.arena_bytes() } else { 0 });
    let (mut stream_inv, mut stream_depth) = (vec![0f32; h * w], vec![0f32; h * w]);
    let mut stream_frame = |s: &mut Stream| -> Result<(f64, f64)> {
        // Camera frames cycle through the synthetic ones; the time does not depend on content.
        let frame = &frames[(s.next_frame() % frames.len() as u64) as usize].1;
        let t = Instant::now();
        s.encode_frame(&model, stream_arena.bytes_mut(), frame, &options)
            .map_err(|e| anyhow!("stream encoder: {e}"))?;
        let encode = t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        if let Some(r) = s.ready_reference() {
            let mut out = Output::new(&mut stream_inv, &mut stream_depth);
            s.run_reference(&model, stream_arena.bytes_mut(), r, k, &mut out, &options)
                .map_err(|e| anyhow!("stream reference: {e}"))?;
        }
        Ok((encode, t.elapsed().as_secs_f64() * 1e3))
    };
    let mut stream_times = Vec::new();
    if let Some(s) = stream.as_mut() {
        // Warm-up: fill the ring until a reference is ready.
        while s.ready_reference().is_none() {
            stream_frame(s)?;
        }
    }
    let mut times = Vec::new();
    for _ in 0..args.runs {
        times.push(run(None)?);
        if let Some(s) = stream.as_mut() {
            stream_times.push(stream_frame(s)?);
        }
    }
    let runs_ms = times.clone();
    times.sort_by(f64::total_cmp);

    // Profile: one observed run; an op's time is the gap since the previous callback.
    let ops: Vec<Op> = model
        .ops()
        .collect::<Result<_, _>>()
        .map_err(|e| anyhow!("program: {e}"))?;
    let mut per_op = vec![0f64; ops.len()];
    let mut last = Instant::now();
    let mut hook = |i: u32| {
        let now = Instant::now();
        per_op[i as usize] += (now - last).as_secs_f64() * 1e3;
        last = now;
    };
    run(Some(&mut hook))?;
    let total: f64 = per_op.iter().sum();
    let mut kinds: BTreeMap<&'static str, (usize, f64, u64)> = BTreeMap::new();
    for (op, t) in ops.iter().zip(&per_op) {
        let e = kinds.entry(op.kind()).or_default();
        e.0 += 1;
        e.1 += t;
        e.2 += macs(&model, op);
    }
    let peak = args.peak_gmacs * exec.threads() as f64;
    let mut profile: Vec<KindRow> = kinds
        .into_iter()
        .map(|(kind, (n, ms, m))| {
            let gmacs = if ms > 0.0 { m as f64 / (ms * 1e6) } else { 0.0 };
            KindRow {
                kind,
                ops: n,
                ms,
                share: ms / total.max(1e-12),
                macs: m,
                gmacs,
                peak_share: gmacs / peak,
            }
        })
        .collect();
    profile.sort_by(|a, b| b.ms.total_cmp(&a.ms));
    let all_macs: u64 = profile.iter().map(|r| r.macs).sum();
    // Per module: op i belongs to the last span starting at or before it.
    let spans = &model.header().modules;
    let mut modules: Vec<ModuleRow> = Vec::new();
    for (i, (op, t)) in ops.iter().zip(&per_op).enumerate() {
        let name = spans
            .iter()
            .rev()
            .find(|m| m.first_op as usize <= i)
            .map_or("(none)", |m| m.name.as_str());
        let row = match modules.iter_mut().find(|r| r.module == name) {
            Some(r) => r,
            None => {
                modules.push(ModuleRow {
                    module: name.to_string(),
                    ops: 0,
                    ms: 0.0,
                    share: 0.0,
                    macs: 0,
                });
                modules.last_mut().unwrap()
            }
        };
        row.ops += 1;
        row.ms += t;
        row.macs += macs(&model, op);
    }
    for r in &mut modules {
        r.share = r.ms / total.max(1e-12);
    }

    println!(
        "{}: {}x{}, kernels {}, {} threads, {} runs",
        args.model.display(),
        h,
        w,
        exec.kernels().name(),
        exec.threads(),
        args.runs
    );
    let (min, med, p90) = (times[0], percentile(&times, 0.5), percentile(&times, 0.9));
    println!("latency ms: min {min:.2}  median {med:.2}  p90 {p90:.2}");
    println!(
        "{:.3} GMAC per inference, {:.1} GMAC/s at the median",
        all_macs as f64 / 1e9,
        all_macs as f64 / (med * 1e6)
    );
    let sorted = |v: Vec<f64>| {
        let mut v = v;
        v.sort_by(f64::total_cmp);
        v
    };
    let stream_report = model.stream_plan().filter(|_| !stream_times.is_empty()).map(|plan| {
        let encode_ms: Vec<f64> = stream_times.iter().map(|t| t.0).collect();
        let reference_ms: Vec<f64> = stream_times.iter().map(|t| t.1).collect();
        let frame_ms: Vec<f64> = stream_times.iter().map(|t| t.0 + t.1).collect();
        let median = |v: &[f64]| percentile(&sorted(v.to_vec()), 0.5);
        let median_frame_ms = median(&frame_ms);
        let lag_frames = plan.frames.iter().map(|f| f.offset).max().unwrap_or(0).max(0) as u64;
        let period_ms = 1000.0 / args.camera_hz;
        let capture_to_depth_ms: Vec<f64> = frame_ms.iter().map(|f| lag_frames as f64 * period_ms + f).collect();
        let c2d = sorted(capture_to_depth_ms.clone());
        StreamReport {
            lag_frames,
            camera_hz: args.camera_hz,
            median_capture_to_depth_ms: percentile(&c2d, 0.5),
            p99_capture_to_depth_ms: percentile(&c2d, 0.99),
            capture_to_depth_ms,
            median_encode_ms: median(&encode_ms),
            median_reference_ms: median(&reference_ms),
            median_frame_ms,
            speedup: med / median_frame_ms,
            frame_ms,
            encode_ms,
            reference_ms,
            cache_bytes: plan.cache_bytes(),
        }
    });
    if let Some(r) = &stream_report {
        println!(
            "streaming ms per camera frame: median {:.2} (encoder {:.2} + per-reference part {:.2}); \
             full run / streaming {:.2}x; cache {} bytes",
            r.median_frame_ms, r.median_encode_ms, r.median_reference_ms, r.speedup, r.cache_bytes
        );
        println!(
            "capture-to-depth ms at {} Hz (lag {} frame(s) x {:.1} ms + the frame's compute): p50 {:.2}  p99 {:.2}",
            r.camera_hz,
            r.lag_frames,
            1000.0 / r.camera_hz,
            r.median_capture_to_depth_ms,
            r.p99_capture_to_depth_ms
        );
    }
    println!(
        "\nprofile (one observed run, {total:.2} ms; % peak of {peak:.1} GMAC/s = {} x {} GMAC/s)",
        exec.threads(),
        args.peak_gmacs
    );
    println!(
        "{:<20} {:>5} {:>10} {:>7} {:>10} {:>8} {:>7}",
        "op kind", "ops", "ms", "share", "GMAC", "GMAC/s", "% peak"
    );
    for r in &profile {
        let (g, gs, pk) = if r.macs > 0 {
            (
                format!("{:.3}", r.macs as f64 / 1e9),
                format!("{:.1}", r.gmacs),
                format!("{:.1}", 100.0 * r.peak_share),
            )
        } else {
            ("-".into(), "-".into(), "-".into())
        };
        println!(
            "{:<20} {:>5} {:>10.3} {:>6.1}% {:>10} {:>8} {:>7}",
            r.kind,
            r.ops,
            r.ms,
            100.0 * r.share,
            g,
            gs,
            pk
        );
    }
    println!(
        "\nper module (same run; `mae.resnet18` and `mae` (its attention, PPM, ...) run once per frame, {} frames)",
        model.header().frames.len()
    );
    println!(
        "{:<20} {:>5} {:>10} {:>7} {:>10}",
        "module", "ops", "ms", "share", "GMAC"
    );
    for r in &modules {
        println!(
            "{:<20} {:>5} {:>10.3} {:>6.1}% {:>10.3}",
            r.module,
            r.ops,
            r.ms,
            100.0 * r.share,
            r.macs as f64 / 1e9
        );
    }
    if let (Some(tmp), Some(path)) = (&json, &args.json) {
        let report = Report {
            model: args.model.display().to_string(),
            kernels: exec.kernels().name(),
            threads: exec.threads(),
            runs_ms,
            min_ms: min,
            median_ms: med,
            p90_ms: p90,
            macs: all_macs,
            profile,
            modules,
            stream: stream_report,
        };
        let text = serde_json::to_string_pretty(&report)? + "\n";
        std::fs::write(tmp, text).with_context(|| format!("{}: cannot write file", path.display()))?;
        outputs.commit()?;
        println!("wrote {}", path.display());
    }
    Ok(())
}
