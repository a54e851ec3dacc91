//! How sharp a checkpoint's CTA attention is: the distribution of the row maxima of every CTA
//! attention matrix (`cta_depth`, `cta_pose<o>`) over the reference frames of one sequence, run
//! through the float executor.
//!
//! ```text
//! cargo run --release --example attention_sharpness -- WEIGHTS SEQUENCE_DIR [MAX_REFERENCES]
//! cargo run --release --example attention_sharpness -- models/tiny-sim.safetensors \
//!     models/test-sequence/seq_0000 8
//! ```
//!
//! `SEQUENCE_DIR` is a sequence of `docs/dataset.md` (`image/*.png` at the network size,
//! `calib.txt`). A uniform row over `n` keys has maximum `1/n`; a row attending to one key has 1.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};
use ctadepth_converter::graph::{self, Op};
use ctadepth_converter::{Checkpoint, FloatInputs, FloatModel};
use ndarray::Array3;

fn frame(path: &Path, h: usize, w: usize) -> Result<Array3<f32>> {
    let img = image::open(path).with_context(|| path.display().to_string())?.to_rgb8();
    if (img.height() as usize, img.width() as usize) != (h, w) {
        bail!(
            "{}: {}x{}, the network takes {h}x{w}",
            path.display(),
            img.height(),
            img.width()
        );
    }
    Ok(Array3::from_shape_fn((3, h, w), |(c, y, x)| {
        img.get_pixel(x as u32, y as u32)[c] as f32 / 255.0
    }))
}

fn percentile(sorted: &[f32], p: f64) -> f32 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (weights, seq) = match args.as_slice() {
        [w, s, ..] => (PathBuf::from(w), PathBuf::from(s)),
        _ => bail!("usage: attention_sharpness WEIGHTS SEQUENCE_DIR [MAX_REFERENCES]"),
    };
    let max_refs: usize = args.get(2).map_or(Ok(8), |s| s.parse())?;
    let ckpt = Checkpoint::from_path(&weights).map_err(|e| anyhow!("{}: {e}", weights.display()))?;
    let cfg = ckpt.config.clone();
    let (h, w) = (cfg.height as usize, cfg.width as usize);
    let model = FloatModel::new(graph::build(&cfg), &ckpt).map_err(|e| anyhow!("{e}"))?;
    let k: Vec<f32> = std::fs::read_to_string(seq.join("calib.txt"))?
        .split_whitespace()
        .map(|v| v.parse())
        .collect::<Result<_, _>>()?;
    let intrinsics = [k[0], k[1], k[2], k[3]];
    let mut images: Vec<PathBuf> = std::fs::read_dir(seq.join("image"))?
        .map(|e| e.map(|e| e.path()))
        .collect::<Result<_, _>>()?;
    images.sort();
    let offsets: Vec<i32> = cfg.frame_offsets().iter().copied().collect();
    let (min, max) = (*offsets.iter().min().unwrap(), *offsets.iter().max().unwrap());
    let mut row_max: BTreeMap<String, Vec<f32>> = BTreeMap::new();
    let mut n_keys = 0;
    let refs: Vec<usize> = ((-min) as usize..images.len().saturating_sub(max as usize))
        .take(max_refs)
        .collect();
    for &r in &refs {
        let mut frames = BTreeMap::new();
        for &o in &offsets {
            frames.insert(o, frame(&images[(r as i64 + o as i64) as usize], h, w)?);
        }
        let inputs = FloatInputs { frames, intrinsics };
        let graph = model.graph();
        model
            .run_hooked(&inputs, |node, out| {
                if matches!(node.op, Op::AttentionMatrix { .. }) {
                    let name = graph.tensors[node.output.0].name.clone();
                    let (_, n, m) = out.dim();
                    n_keys = m;
                    let e = row_max.entry(name).or_default();
                    for i in 0..n {
                        e.push((0..m).map(|j| out[[0, i, j]]).fold(0.0, f32::max));
                    }
                }
            })
            .map_err(|e| anyhow!("{e}"))?;
    }
    println!(
        "{}: {} reference frames of {}, {} keys per row (uniform row max {:.2e})",
        weights.display(),
        refs.len(),
        seq.display(),
        n_keys,
        1.0 / n_keys.max(1) as f64
    );
    println!(
        "{:<20} {:>9} {:>9} {:>9} {:>9} {:>9}",
        "attention", "mean", "p10", "median", "p90", "max"
    );
    for (name, mut v) in row_max {
        v.sort_by(f32::total_cmp);
        let mean = v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64;
        println!(
            "{:<20} {:>9.4} {:>9.4} {:>9.4} {:>9.4} {:>9.4}",
            name,
            mean,
            percentile(&v, 0.1),
            percentile(&v, 0.5),
            percentile(&v, 0.9),
            v[v.len() - 1]
        );
    }
    Ok(())
}
