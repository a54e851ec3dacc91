//! Writes the small valid seed blob of the `run` fuzz target (and a seed of `parse`): a random
//! network of a micro configuration (every width 4 to 8, 32x32 input, one stage of one
//! iteration) converted by the real converter, so the seed exercises every op kind the program
//! format has while one whole inference stays cheap.
//!
//! `cargo run --release --example make_seed -- OUT.ctd` (from `fuzz/`, stable cargo).

use std::collections::BTreeMap;

use ctadepth_converter::calibrate::{Calibration, ClipMethod};
use ctadepth_converter::checkpoint::{DType, Tensor};
use ctadepth_converter::graph;
use ctadepth_converter::lower::lower;
use ctadepth_converter::{Checkpoint, FloatInputs, FloatModel};
use ctadepth_runtime::config::{ModelConfig, Offsets};
use ndarray::Array3;

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    /// Uniform in [-1, 1).
    fn unit(&mut self) -> f32 {
        (self.next() >> 40) as f32 / (1u64 << 23) as f32 - 1.0
    }
}

pub fn micro_config() -> ModelConfig {
    let mut preset = heapless::String::new();
    preset.push_str("micro").unwrap();
    let mut refine_offsets = Offsets::new();
    refine_offsets.extend_from_slice(&[-1]).unwrap();
    let mut lge_offsets = Offsets::new();
    lge_offsets.extend_from_slice(&[-1]).unwrap();
    ModelConfig {
        preset,
        height: 32,
        width: 32,
        resnet_widths: [4, 4, 8, 8],
        ppm_channels: 4,
        mae_dims: [4, 4, 8, 8],
        mae_heads: [1, 1, 2, 2],
        window_size: 2,
        mlp_ratio: 1,
        feature_dim: 4,
        depth_head_dim: 4,
        pose_head_dim: 4,
        cnet_up_dim: 4,
        hidden_dim: 8,
        context_dim: 4,
        motion_dim: 4,
        dfm_dim: 4,
        dqk: 4,
        mask_dim: 4,
        refine_offsets,
        lge_offsets,
        stages: 1,
        iters: 1,
    }
}

fn main() {
    let out = std::env::args().nth(1).expect("usage: make_seed OUT.ctd");
    let config = micro_config();
    config.validate().unwrap();
    let g = graph::build(&config);
    let mut rng = Rng(0x2545_f491_4f6c_dd1d);
    let tensors: Vec<(String, Tensor)> = g
        .params
        .iter()
        .map(|p| {
            let n: usize = p.shape.iter().product();
            let fan_in: usize = p.shape.iter().skip(1).product::<usize>().max(1);
            let scale = 1.0 / (fan_in as f32).sqrt();
            let data: Vec<f32> = (0..n)
                .map(|_| {
                    let u = rng.unit();
                    if p.key.ends_with("running_var") {
                        1.0 + 0.5 * u.abs()
                    } else if p.key.ends_with("running_mean") {
                        0.1 * u
                    } else if p.shape.len() == 1 && p.key.ends_with(".weight") {
                        1.0 + 0.2 * u
                    } else if p.shape.len() == 1 {
                        0.1 * u
                    } else {
                        scale * u
                    }
                })
                .collect();
            (p.key.clone(), Tensor { shape: p.shape.clone(), data })
        })
        .collect();
    let bytes = Checkpoint::write(&config, &tensors, DType::F32).unwrap();
    let ckpt = Checkpoint::from_bytes(&bytes).unwrap();
    let model = FloatModel::new(graph::build(&ckpt.config), &ckpt).unwrap();
    let (h, w) = (config.height as usize, config.width as usize);
    let k = [0.58 * w as f32, 1.92 * h as f32, 0.5 * w as f32, 0.5 * h as f32];
    let calib: Vec<FloatInputs> = (0..2)
        .map(|s| {
            let frames: BTreeMap<i32, Array3<f32>> = config
                .frame_offsets()
                .iter()
                .map(|&o| {
                    let a = Array3::from_shape_fn((3, h, w), |(c, y, x)| {
                        ((((x as i64 + 2 * o as i64 + s) * 37 + y as i64 * 11 + c as i64 * 80) % 251) as f32) / 255.0
                    });
                    (o, a)
                })
                .collect();
            FloatInputs { frames, intrinsics: k }
        })
        .collect();
    let cal = Calibration::collect(&model, &calib).unwrap();
    let lowered = lower(model.graph(), &ckpt, &cal, ClipMethod::MinMax).unwrap();
    std::fs::write(&out, &lowered.blob).unwrap();
    eprintln!(
        "wrote {out}: {} bytes, arena {} bytes",
        lowered.blob.len(),
        lowered.report.arena_bytes
    );
}
