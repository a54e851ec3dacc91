//! Calibration: activation ranges of every graph tensor over calibration frames, the choice of a
//! quantization range per tensor (min/max, percentile or MSE-optimal clipping), and simulated
//! quantization of the float executor to measure what those choices cost before any integer
//! kernel runs.
//!
//! Ranges are collected in two passes: the first finds each tensor's min and max, the second fills
//! a fixed histogram over that span, from which percentiles and the MSE-optimal clip are read.

use crate::float::{FloatInputs, FloatModel, RunError};
use crate::graph::{Act, Graph, Op};
use ndarray::Array3;
use std::collections::BTreeMap;

/// Histogram bins per tensor.
pub const BINS: usize = 2048;

/// Range statistics of one tensor.
#[derive(Clone, Debug)]
pub struct TensorStats {
    /// Smallest value seen.
    pub min: f32,
    /// Largest value seen.
    pub max: f32,
    /// Counts over `BINS` equal bins spanning `[min, max]` (empty until the second pass).
    pub hist: Vec<u64>,
}

impl TensorStats {
    fn new() -> Self {
        Self {
            min: f32::INFINITY,
            max: f32::NEG_INFINITY,
            hist: Vec::new(),
        }
    }

    fn bin_width(&self) -> f64 {
        ((self.max - self.min) as f64 / BINS as f64).max(f64::MIN_POSITIVE)
    }

    fn bin_centre(&self, i: usize) -> f64 {
        self.min as f64 + (i as f64 + 0.5) * self.bin_width()
    }

    /// The value below which `p` percent of the samples lie (from the histogram), and the value
    /// above which `p` percent lie: a two-sided percentile clip.
    pub fn percentile_range(&self, p: f64) -> (f32, f32) {
        let total: u64 = self.hist.iter().sum();
        if total == 0 {
            return (self.min, self.max);
        }
        let tail = ((1.0 - p / 100.0) * total as f64).max(0.0);
        let mut acc = 0.0;
        let mut lo = self.min;
        for (i, &c) in self.hist.iter().enumerate() {
            acc += c as f64;
            if acc > tail {
                lo = (self.min as f64 + i as f64 * self.bin_width()) as f32;
                break;
            }
        }
        acc = 0.0;
        let mut hi = self.max;
        for (i, &c) in self.hist.iter().enumerate().rev() {
            acc += c as f64;
            if acc > tail {
                hi = (self.min as f64 + (i + 1) as f64 * self.bin_width()) as f32;
                break;
            }
        }
        (lo, hi)
    }

    /// Expected squared error (per sample) of quantizing this distribution to `levels` codes over
    /// `[lo, hi]`: clipping error of the samples outside plus `step²/12` for those inside.
    pub fn quantization_mse(&self, lo: f64, hi: f64, levels: u32) -> f64 {
        let step = ((hi - lo) / (levels - 1) as f64).max(f64::MIN_POSITIVE);
        let total: u64 = self.hist.iter().sum();
        let mut err = 0.0;
        for (i, &c) in self.hist.iter().enumerate() {
            if c == 0 {
                continue;
            }
            let x = self.bin_centre(i);
            let e = if x < lo {
                (lo - x).powi(2)
            } else if x > hi {
                (x - hi).powi(2)
            } else {
                step * step / 12.0
            };
            err += e * c as f64;
        }
        err / total.max(1) as f64
    }

    /// The clip `[lo, hi]` (shrunk from `[min, max]` over a grid of candidates) that minimises
    /// [`Self::quantization_mse`] for `levels` codes.
    pub fn mse_range(&self, levels: u32) -> (f32, f32) {
        let (min, max) = (self.min as f64, self.max as f64);
        let mut best = (self.quantization_mse(min, max, levels), min, max);
        const STEPS: usize = 24;
        for a in 0..STEPS {
            for b in 0..STEPS {
                // Candidates keep at least 1 % of the span and shrink each end independently,
                // geometrically, so both tight and loose clips are tried.
                let lo = if min < 0.0 { min * 0.85f64.powi(a as i32) } else { min };
                let hi = if max > 0.0 { max * 0.85f64.powi(b as i32) } else { max };
                if hi - lo < 0.01 * (max - min) {
                    continue;
                }
                let e = self.quantization_mse(lo, hi, levels);
                if e < best.0 {
                    best = (e, lo, hi);
                }
            }
        }
        (best.1 as f32, best.2 as f32)
    }
}

/// How a tensor is stored on the integer path (quantization spec 1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Precision {
    /// int8 with the camera's fixed grid: scale 1/255, zero point −128 (a u8 pixel minus 128).
    Camera,
    /// int8, asymmetric, per tensor, calibrated range.
    I8,
    /// int16, symmetric, calibrated range (inverse depth).
    I16,
    /// int16 with the fixed Q15 scale 2^-15 (GRU state, gates, tanh/sigmoid outputs in [-1, 1]).
    Q15,
    /// uint16 probabilities with the fixed scale 1/65535 (CTA attention matrices).
    ProbU16,
    /// f32: pose 6-vectors, intrinsics, the output depth.
    F32,
}

/// The storage precision the integer path will use for each tensor, by what produces it.
pub fn default_precision(graph: &Graph) -> Vec<Precision> {
    let mut p = vec![Precision::I8; graph.tensors.len()];
    for node in &graph.nodes {
        let shape = graph.tensors[node.output.0].shape;
        let name = graph.tensors[node.output.0].name.as_str();
        p[node.output.0] = match &node.op {
            Op::Input if shape[0] == 4 => Precision::F32,
            Op::Input => Precision::Camera,
            Op::PoseMean | Op::DepthFromInverse => Precision::F32,
            Op::Add(_) if shape == [6, 1, 1] => Precision::F32,
            Op::AttentionMatrix { .. } => Precision::ProbU16,
            // Inverse depth: the initial sigmoid (the only 1-channel sigmoid), every refined value
            // and the upsampled output share the carried int16 format.
            Op::Conv(c) if c.act == Act::Sigmoid && c.cout == 1 => Precision::I16,
            Op::Add(_) if shape[0] == 1 && name.ends_with("/invdepth") => Precision::I16,
            Op::ConvexUpsample { .. } => Precision::I16,
            // Values in [-1, 1]: GRU gates, candidates and state, tanh steps, the context h0.
            Op::Conv(c) if matches!(c.act, Act::Sigmoid | Act::Tanh) => Precision::Q15,
            Op::GruUpdate | Op::Mul | Op::Activation(Act::Tanh) => Precision::Q15,
            _ => Precision::I8,
        };
    }
    p
}

/// How an activation range is chosen from the statistics.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ClipMethod {
    /// The observed `[min, max]`.
    MinMax,
    /// Two-sided percentile, e.g. 99.99.
    Percentile(f64),
    /// The clip minimising the expected quantization MSE of the histogram.
    Mse,
}

/// A real interval mapped onto integer codes: `real = scale · (q − zero_point)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct QuantParams {
    /// Step between codes.
    pub scale: f32,
    /// Code of real 0.
    pub zero_point: i32,
    /// Smallest code.
    pub qmin: i32,
    /// Largest code.
    pub qmax: i32,
}

impl QuantParams {
    /// Asymmetric int8 over `[lo, hi]` widened to contain 0 (so zero padding is exact).
    pub fn asymmetric_i8(lo: f32, hi: f32) -> Self {
        let (lo, hi) = (lo.min(0.0), hi.max(0.0));
        let scale = ((hi - lo) / 255.0).max(f32::MIN_POSITIVE);
        let zero_point = (-128.0 - lo / scale).round().clamp(-128.0, 127.0) as i32;
        Self {
            scale,
            zero_point,
            qmin: -128,
            qmax: 127,
        }
    }

    /// The camera's 8-bit grid on [0, 1]: `real = (q + 128) / 255`.
    pub fn camera_u8() -> Self {
        Self {
            scale: 1.0 / 255.0,
            zero_point: -128,
            qmin: -128,
            qmax: 127,
        }
    }

    /// Symmetric int16 covering `[-m, m]` with `m = max(|lo|, |hi|)`.
    pub fn symmetric_i16(lo: f32, hi: f32) -> Self {
        let m = lo.abs().max(hi.abs()).max(f32::MIN_POSITIVE);
        Self {
            scale: m / 32767.0,
            zero_point: 0,
            qmin: -32767,
            qmax: 32767,
        }
    }

    /// The fixed Q15 format.
    pub fn q15() -> Self {
        Self {
            scale: 1.0 / 32768.0,
            zero_point: 0,
            qmin: -32768,
            qmax: 32767,
        }
    }

    /// uint16 probabilities in [0, 1].
    pub fn prob_u16() -> Self {
        Self {
            scale: 1.0 / 65535.0,
            zero_point: 0,
            qmin: 0,
            qmax: 65535,
        }
    }

    /// Rounds a real value to its code and back.
    pub fn fake_quantize(&self, x: f32) -> f32 {
        let q = (x / self.scale).round() as i64 + self.zero_point as i64;
        (q.clamp(self.qmin as i64, self.qmax as i64) - self.zero_point as i64) as f32 * self.scale
    }
}

/// Statistics of every tensor of a graph over a calibration set.
pub struct Calibration {
    /// Per tensor, indexed by [`TensorId`].
    pub stats: Vec<TensorStats>,
    /// Number of calibration samples seen.
    pub samples: usize,
}

impl Calibration {
    /// Runs the model twice over every sample: ranges first, then histograms.
    pub fn collect(model: &FloatModel, samples: &[FloatInputs]) -> Result<Self, RunError> {
        let n = model.graph().tensors.len();
        let mut stats: Vec<TensorStats> = (0..n).map(|_| TensorStats::new()).collect();
        for s in samples {
            model.run_hooked(s, |node, t| {
                let st = &mut stats[node.output.0];
                for &v in t.iter().filter(|v| v.is_finite()) {
                    st.min = st.min.min(v);
                    st.max = st.max.max(v);
                }
            })?;
        }
        for st in &mut stats {
            st.hist = vec![0; BINS];
        }
        for s in samples {
            model.run_hooked(s, |node, t| {
                let st = &mut stats[node.output.0];
                let (lo, w) = (st.min as f64, st.bin_width());
                for &v in t.iter().filter(|v| v.is_finite()) {
                    let b = (((v as f64 - lo) / w) as usize).min(BINS - 1);
                    st.hist[b] += 1;
                }
            })?;
        }
        Ok(Self {
            stats,
            samples: samples.len(),
        })
    }

    /// Quantization parameters of every tensor for a precision assignment and a clip method
    /// (`None` where the tensor stays f32).
    pub fn params(&self, precision: &[Precision], method: ClipMethod) -> Vec<Option<QuantParams>> {
        self.stats
            .iter()
            .zip(precision)
            .map(|(st, p)| {
                if !(st.min.is_finite() && st.max.is_finite()) {
                    return None;
                }
                let levels = if *p == Precision::I8 { 256 } else { 65535 };
                let (lo, hi) = match method {
                    ClipMethod::MinMax => (st.min, st.max),
                    ClipMethod::Percentile(q) => st.percentile_range(q),
                    ClipMethod::Mse => st.mse_range(levels),
                };
                match p {
                    Precision::Camera => Some(QuantParams::camera_u8()),
                    Precision::I8 => Some(QuantParams::asymmetric_i8(lo, hi)),
                    Precision::I16 => Some(QuantParams::symmetric_i16(lo, hi)),
                    Precision::Q15 => Some(QuantParams::q15()),
                    Precision::ProbU16 => Some(QuantParams::prob_u16()),
                    Precision::F32 => None,
                }
            })
            .collect()
    }
}

/// Runs the float model with every tensor rounded to its quantization grid as soon as it is
/// produced (simulated quantization): what the integer path loses to storage precision alone,
/// before any integer-kernel effect.
pub fn simulate(
    model: &FloatModel,
    inputs: &FloatInputs,
    params: &[Option<QuantParams>],
) -> Result<BTreeMap<String, Array3<f32>>, RunError> {
    model.run_hooked(inputs, |node, t| {
        if let Some(q) = &params[node.output.0] {
            t.mapv_inplace(|v| q.fake_quantize(v));
        }
    })
}

/// Signal-to-quantization-noise ratio in dB of `test` against `reference`.
pub fn sqnr_db(reference: &Array3<f32>, test: &Array3<f32>) -> f64 {
    let signal: f64 = reference.iter().map(|v| (*v as f64).powi(2)).sum();
    let noise: f64 = reference
        .iter()
        .zip(test.iter())
        .map(|(a, b)| (*a as f64 - *b as f64).powi(2))
        .sum();
    10.0 * (signal.max(1e-30) / noise.max(1e-30)).log10()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stats_of(values: &[f32]) -> TensorStats {
        let mut st = TensorStats::new();
        for &v in values {
            st.min = st.min.min(v);
            st.max = st.max.max(v);
        }
        st.hist = vec![0; BINS];
        let w = st.bin_width();
        for &v in values {
            st.hist[(((v - st.min) as f64 / w) as usize).min(BINS - 1)] += 1;
        }
        st
    }

    #[test]
    fn asymmetric_params_keep_zero_exact() {
        let q = QuantParams::asymmetric_i8(0.5, 2.0);
        assert_eq!(q.fake_quantize(0.0), 0.0);
        let q = QuantParams::asymmetric_i8(-1.0, 3.0);
        assert_eq!(q.fake_quantize(0.0), 0.0);
        assert!((q.fake_quantize(3.0) - 3.0).abs() <= q.scale);
        assert!((q.fake_quantize(-1.0) + 1.0).abs() <= q.scale);
        assert_eq!(q.fake_quantize(100.0), q.fake_quantize(3.0 + q.scale));
    }

    #[test]
    fn camera_grid_is_exact_for_u8_pixels() {
        let q = QuantParams::camera_u8();
        for p in 0..=255u8 {
            let x = p as f32 / 255.0;
            assert!((q.fake_quantize(x) - x).abs() < 1e-6, "{p}");
        }
    }

    #[test]
    fn percentile_clips_outliers() {
        let mut v: Vec<f32> = (0..10_000).map(|i| (i % 100) as f32 / 100.0).collect();
        v.push(50.0);
        let st = stats_of(&v);
        let (lo, hi) = st.percentile_range(99.9);
        assert!(lo <= 0.01 && hi < 2.0, "{lo} {hi}");
    }

    #[test]
    fn mse_clip_beats_min_max_on_a_heavy_tail() {
        // A Laplace distribution: its rare large values waste most of a min/max grid.
        let n = 40_000;
        let v: Vec<f32> = (0..n)
            .map(|i| {
                let u = (i / 2) as f64 / (n / 2) as f64 + 0.5 / n as f64;
                let x = -0.1 * u.ln();
                (if i % 2 == 0 { x } else { -x }) as f32
            })
            .collect();
        let st = stats_of(&v);
        let (lo, hi) = st.mse_range(256);
        let e_mse = st.quantization_mse(lo as f64, hi as f64, 256);
        let e_minmax = st.quantization_mse(st.min as f64, st.max as f64, 256);
        assert!(e_mse < 0.97 * e_minmax, "{e_mse} vs {e_minmax}");
        assert!(
            hi < st.max && lo > st.min,
            "[{lo}, {hi}] inside [{}, {}]",
            st.min,
            st.max
        );
    }

    #[test]
    fn sqnr_of_identical_tensors_is_large() {
        let a = Array3::from_shape_fn((2, 3, 4), |(c, y, x)| (c + y * x) as f32);
        assert!(sqnr_db(&a, &a) > 200.0);
        let b = a.mapv(|v| v * 1.01);
        let s = sqnr_db(&a, &b);
        assert!((s - 40.0).abs() < 0.1, "{s}");
    }
}
