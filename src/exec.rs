//! The int8 engine from the command line: the `--threads` / `--kernels` flags shared by every
//! command that runs it, reading and parsing a blob file, and running a blob on frames.

use crate::frames::{check_offsets, load_frames};
use anyhow::{anyhow, Context, Result};
use clap::Args;
use ctadepth_converter::blob::AlignedBytes;
use ctadepth_converter::host::{frame_to_u8, HostArena, HostExec};
use ctadepth_runtime::engine::{Engine, Output};
use ctadepth_runtime::kernels::path::KernelChoice;
use ctadepth_runtime::model::Model;
use ndarray::Array3;
use std::collections::BTreeMap;
use std::path::Path;

/// How the int8 engine runs.
#[derive(Args, Clone, Debug)]
pub struct ExecArgs {
    /// Worker threads each op of the int8 engine is split over (1 = the calling thread only; at
    /// most the blob's scratch slots, 2 for blobs from `convert`). Every count gives the same
    /// output bytes.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u16).range(1..=64))]
    pub threads: u16,
    /// Kernel path of the int8 engine: auto (the fastest this CPU has), reference (the scalar
    /// oracle), avx2 (x86-64), avx512 (x86-64 with AVX-512 VNNI: `vpdpbusd` convolutions), neon
    /// or dotprod (Arm64: NEON, or NEON with the ARMv8.2 dot product). A path this CPU lacks is
    /// refused. Every path gives the same output bytes.
    #[arg(long, default_value = "auto", value_parser = ["auto", "reference", "avx2", "avx512", "neon", "dotprod"])]
    pub kernels: String,
}

impl ExecArgs {
    /// The pool and path these flags ask for.
    pub fn exec(&self) -> Result<HostExec> {
        let choice =
            KernelChoice::parse(&self.kernels).ok_or_else(|| anyhow!("unknown kernel path {}", self.kernels))?;
        HostExec::new(choice, self.threads as usize)
            .map_err(|e| anyhow!("--kernels {} --threads {}: {e}", self.kernels, self.threads))
    }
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

/// Depth `[H, W]` and poses by offset.
type IntResult = (ndarray::Array2<f32>, Vec<(i32, [f32; 6])>);

/// `ctadepth run --model`: the integer engine; returns the depth `[H, W]` and the poses, with
/// what `before_run` returned (called once every input is read and checked, before the engine
/// runs: the place to reserve output files).
pub fn run_int<T>(
    model_path: &Path,
    frames: &[String],
    intrinsics: &str,
    exec: &HostExec,
    before_run: impl FnOnce() -> Result<T>,
) -> Result<(IntResult, T)> {
    let blob = read_blob(model_path)?;
    let model = parse_blob(model_path, &blob)?;
    let (h, w) = model.input_size();
    let (frames, k) = load_frames(frames, intrinsics, w, h)?;
    check_offsets(&frames, &blob_offsets(&model), "the blob")?;
    let reserved = before_run()?;
    let mut arena = HostArena::new(model.arena_bytes());
    let run = run_engine(&model, &mut arena, &frames, k, exec)?;
    Ok((
        (ndarray::Array2::from_shape_vec((h, w), run.depth)?, run.poses),
        reserved,
    ))
}
