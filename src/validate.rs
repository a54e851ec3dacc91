//! `ctadepth validate`: the float executor and the int8 engine on the same frames, compared
//! tensor by tensor (every named graph output the int8 program exposes, by its `--dump` name).

use crate::compare::{compare, print_table};
use crate::exec::{blob_offsets, parse_blob, read_blob};
use crate::frames::{check_offsets, load_frames};
use anyhow::{Context, Result};
use clap::Parser;
use ctadepth_converter::{graph, Checkpoint, FloatModel};
use std::path::PathBuf;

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
    check_offsets(&frames, &needed, "the model (its refine_offsets/lge_offsets)")?;
    check_offsets(&frames, &blob_offsets(&model), "the blob")?;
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
