//! Where `ctadepth eval` gets its predictions: the float executor (`--weights`: the initial
//! prediction, every stage and the final one) and/or the integer engine (`--model`: its final
//! inverse depth, the only depth the engine hands to its caller).
//!
//! With `--ablations` the float executor also gives what each part of the refiner contributes:
//! the inverse depth after `k` iterations (`k = 0`: the initial prediction; every stage ends after
//! `iters` more) through the final convex upsampler (`iter<k>+mask`: the upsampler without the
//! later iterations), and the final prediction of the network run with CTA off (every CTA output
//! replaced by its un-attended temporal feature: `A·σ(F) + F` becomes `F`) and with LGE off (the
//! geometry embeddings zeroed, so `G = 0` in every attention).

use anyhow::{bail, Context, Result};
use ctadepth_converter::blob::AlignedBytes;
use ctadepth_converter::float::kernels;
use ctadepth_converter::host::{HostArena, HostExec};
use ctadepth_converter::{graph, Checkpoint, FloatInputs, FloatModel};
use ctadepth_runtime::config::FEATURE_STRIDE;
use ctadepth_runtime::model::Model;
use ctadepth_runtime::ModelConfig;
use ndarray::{Array2, Array3};
use std::collections::BTreeMap;
use std::path::Path;

/// Label of the integer engine's final prediction in the report.
pub const INT8_FINAL: &str = "final-int8";

/// One scored prediction: its report label and where it comes from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Source {
    /// A named output of the float executor (`init/invdepth`, `stage<s>/invdepth`, ...).
    Float(String),
    /// A 1/8-grid inverse depth of the float executor (`init/invdepth`, `stage<s>/invdepth`)
    /// through the convex upsampler with the final mask (`final/mask`).
    Upsampled(String),
    /// The float executor's final inverse depth with one part of the refiner switched off.
    Ablated(Ablation),
    /// The integer engine's final inverse depth.
    Int8Final,
}

/// A part of the refiner switched off for an ablation row.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Ablation {
    /// The attention's output replaced by the un-attended temporal features (the `A·σ(F)`
    /// term of every CTA zeroed).
    CtaOff,
    /// The long-range geometry embeddings zeroed (`G = 0`).
    LgeOff,
}

impl Ablation {
    /// Whether the float executor's node writing tensor `name` is switched off (its output
    /// zeroed): the `A·σ(F)` products of CTA (`<...>/cta.av`), or the LGE outputs `lge/phi<o>`.
    fn zeroes(self, name: &str) -> bool {
        match self {
            Ablation::CtaOff => name.ends_with("/cta.av"),
            Ablation::LgeOff => name.strip_prefix("lge/phi").is_some_and(|o| o.parse::<i32>().is_ok()),
        }
    }
}

/// The float network of a checkpoint.
pub struct FloatPredictor {
    /// Its configuration.
    pub config: ModelConfig,
    model: FloatModel,
}

impl FloatPredictor {
    /// Reads a checkpoint and builds its graph.
    pub fn open(path: &Path) -> Result<Self> {
        let ckpt = Checkpoint::from_path(path).with_context(|| format!("reading checkpoint {}", path.display()))?;
        let config = ckpt.config.clone();
        let model = FloatModel::new(graph::build(&config), &ckpt)
            .with_context(|| format!("{}: weights do not fit the graph", path.display()))?;
        Ok(Self { config, model })
    }
}

/// A validated integer blob, borrowed from the bytes the caller read with
/// [`crate::exec::read_blob`] (parsed once, run on every sample).
pub struct Int8Blob<'a> {
    model: Model<'a>,
    arena: HostArena,
    exec: HostExec,
}

impl<'a> Int8Blob<'a> {
    /// Parses and validates `blob` (read from `path`, which errors name).
    pub fn parse(path: &Path, blob: &'a AlignedBytes, exec: HostExec) -> Result<Self> {
        let model = crate::exec::parse_blob(path, blob)?;
        let arena = HostArena::new(model.arena_bytes());
        Ok(Self { model, arena, exec })
    }

    /// Network input size `(height, width)`.
    pub fn size(&self) -> (usize, usize) {
        self.model.input_size()
    }

    /// The frame offsets the program reads, in program order.
    pub fn offsets(&self) -> Vec<i32> {
        self.model.header().frames.iter().map(|(o, _)| *o).collect()
    }
}

/// Both predictors (at least one present).
pub struct Predictors<'a> {
    /// The float network, from `--weights`.
    pub float: Option<FloatPredictor>,
    /// The integer blob, from `--model`.
    pub int8: Option<Int8Blob<'a>>,
    /// Also the ablation rows of the float network (`--ablations`).
    pub ablations: bool,
}

impl<'a> Predictors<'a> {
    /// Checks that at least one is given and that both read the same frames at the same size.
    pub fn new(float: Option<FloatPredictor>, int8: Option<Int8Blob<'a>>) -> Result<Self> {
        match (&float, &int8) {
            (None, None) => bail!("give --weights (float network), --model (int8 blob) or both"),
            (Some(f), Some(i)) => {
                let fsize = (f.config.height as usize, f.config.width as usize);
                if fsize != i.size() {
                    bail!(
                        "the blob's input is {}x{} but the checkpoint's is {}x{}: not the checkpoint it was converted from",
                        i.size().0,
                        i.size().1,
                        fsize.0,
                        fsize.1
                    );
                }
                let mut a: Vec<i32> = f.config.frame_offsets().iter().copied().collect();
                let mut b = i.offsets();
                a.sort_unstable();
                b.sort_unstable();
                if a != b {
                    bail!("the blob reads frames {b:?} but the checkpoint reads {a:?}");
                }
            }
            _ => {}
        }
        Ok(Self {
            float,
            int8,
            ablations: false,
        })
    }

    /// Network input size `(height, width)`.
    pub fn size(&self) -> (usize, usize) {
        match (&self.float, &self.int8) {
            (Some(f), _) => (f.config.height as usize, f.config.width as usize),
            (None, Some(i)) => i.size(),
            (None, None) => (0, 0),
        }
    }

    /// The frame offsets every sample must provide.
    pub fn offsets(&self) -> Vec<i32> {
        match (&self.float, &self.int8) {
            (Some(f), _) => f.config.frame_offsets().iter().copied().collect(),
            (None, Some(i)) => i.offsets(),
            (None, None) => Vec::new(),
        }
    }

    /// `(label, source)` of every prediction, in report order: the float ones, then the engine's.
    pub fn predictions(&self) -> Vec<(String, Source)> {
        let mut v = Vec::new();
        if let Some(f) = &self.float {
            v.push(("init".to_string(), Source::Float("init/invdepth".into())));
            for s in 1..=f.config.stages {
                v.push((format!("stage{s}"), Source::Float(format!("stage{s}/invdepth"))));
            }
            v.push(("final".to_string(), Source::Float("final/invdepth".into())));
            if self.ablations {
                v.push(("iter0+mask".to_string(), Source::Upsampled("init/invdepth".into())));
                for s in 1..f.config.stages {
                    let k = s * f.config.iters;
                    v.push((format!("iter{k}+mask"), Source::Upsampled(format!("stage{s}/invdepth"))));
                }
                v.push(("final-cta-off".to_string(), Source::Ablated(Ablation::CtaOff)));
                v.push(("final-lge-off".to_string(), Source::Ablated(Ablation::LgeOff)));
            }
        }
        if self.int8.is_some() {
            v.push((INT8_FINAL.to_string(), Source::Int8Final));
        }
        v
    }

    /// Runs what is present on one sample (float CHW frames in [0, 1] at the network size, with
    /// intrinsics at that size) and returns every prediction's inverse depth `[H, W]`, by source.
    pub fn predict(
        &mut self,
        frames: BTreeMap<i32, Array3<f32>>,
        intrinsics: [f32; 4],
    ) -> Result<Vec<(Source, Array2<f32>)>> {
        let mut out = Vec::new();
        if let Some(i) = &mut self.int8 {
            let run = crate::exec::run_engine(&i.model, &mut i.arena, &frames, intrinsics, &i.exec)?;
            out.push((Source::Int8Final, Array2::from_shape_vec(i.size(), run.inverse_depth)?));
        }
        if let Some(f) = &self.float {
            let inputs = FloatInputs { frames, intrinsics };
            let outputs = f.model.run(&inputs)?;
            let output = |key: &str| {
                outputs
                    .get(key)
                    .with_context(|| format!("the float graph has no output {key}"))
            };
            for (_, source) in self.predictions() {
                let inv = match &source {
                    Source::Float(key) => output(key)?.clone(),
                    Source::Upsampled(key) => kernels::convex_upsample(
                        &output(key)?.view(),
                        &output("final/mask")?.view(),
                        FEATURE_STRIDE as usize,
                    ),
                    Source::Ablated(ablation) => {
                        let names = &f.model.graph().tensors;
                        let mut ablated = f.model.run_hooked(&inputs, |node, out| {
                            if ablation.zeroes(&names[node.output.0].name) {
                                out.fill(0.0);
                            }
                        })?;
                        ablated
                            .remove("final/invdepth")
                            .context("the float graph has no output final/invdepth")?
                    }
                    Source::Int8Final => continue,
                };
                let (c, h, w) = inv.dim();
                if c != 1 {
                    bail!(
                        "the model output for {source:?} has shape {:?}, expected one channel",
                        inv.dim()
                    );
                }
                out.push((source, inv.into_shape_with_order((h, w))?));
            }
        }
        Ok(out)
    }
}
