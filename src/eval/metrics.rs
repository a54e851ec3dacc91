//! The evaluation maths of spec section 6, as pure functions (no I/O).
//!
//! * [`CropBox`]: the Garg crop (or the whole image) at the ground truth's resolution.
//! * [`valid_mask`]: the pixels a protocol evaluates (`min < g < max`, inside the crop).
//! * [`median`], [`median_scale`], [`apply_protocol`]: DRO's median scaling and clamping, or
//!   AdaBins' clipping.
//! * [`metrics_of`]: the per-image metrics over a set of `(gt, pred)` pairs; [`Accumulator`]
//!   averages them over images.
//! * [`evaluate_image`]: one prediction of one image, for the whole image and its static and
//!   dynamic pixels.
//! * [`resize_bilinear_align_corners`] and [`depth_map`]: bring a prediction to the ground truth's
//!   resolution as DRO does.
//!
//! Choices that the protocols leave open (also stated in `ctadepth eval --help` and the JSON):
//! * DRO's median scale is computed **once per image**, over every valid pixel of the whole image,
//!   and the scaled prediction is then evaluated on the whole image and on its static and dynamic
//!   subsets. Scaling each subset on its own would hide a dynamic object's scale error, which is
//!   exactly what the dynamic metrics are for.
//! * The median is PyTorch's `torch.median` (DRO's code): for an even count it is the lower of
//!   the two middle values, not their mean.
//! * An image with no valid pixel in a region is left out of that region's average (DRO would
//!   count it as zero); the number of images that contributed is reported with every average.

use ndarray::{Array2, ArrayView2};
use serde::Serialize;
use std::ops::Range;

/// DRO clamps the resized prediction to at least this before median scaling.
pub const DRO_MIN_PREDICTION: f32 = 1e-6;

/// Which published evaluation protocol to follow (spec section 6).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Protocol {
    /// Table 1: DRO's `compute_depth_metrics` in "gt" mode, with median scaling.
    Dro,
    /// Table 2: AdaBins' metric evaluation, without median scaling.
    Adabins,
}

impl Protocol {
    /// The lower depth cap the protocol uses unless told otherwise: DRO's KITTI config has
    /// `min_depth = 0.2`, AdaBins evaluates from `1e-3`.
    pub fn default_min_depth(self) -> f32 {
        match self {
            Protocol::Dro => 0.2,
            Protocol::Adabins => 1e-3,
        }
    }

    /// Whether predictions are median-scaled to the ground truth.
    pub fn median_scaling(self) -> bool {
        matches!(self, Protocol::Dro)
    }
}

/// Which crop of the ground truth is evaluated.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Crop {
    /// Garg et al.'s crop (spec section 6), the KITTI Eigen standard.
    Garg,
    /// The whole image.
    None,
}

/// A rectangle of pixels: `rows` x `cols`, half-open ranges.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct CropBox {
    /// Rows `[start, end)`.
    pub rows: Range<usize>,
    /// Columns `[start, end)`.
    pub cols: Range<usize>,
}

impl CropBox {
    /// The crop `crop` of a `height` x `width` ground truth. Garg: rows
    /// `[⌊0.40810811·H⌋, ⌊0.99189189·H⌋)`, columns `[⌊0.03594771·W⌋, ⌊0.96405229·W⌋)`, with the
    /// products in f64 as Python computes them.
    pub fn new(crop: Crop, height: usize, width: usize) -> Self {
        match crop {
            Crop::None => Self {
                rows: 0..height,
                cols: 0..width,
            },
            Crop::Garg => {
                let f = |a: f64, n: usize| (a * n as f64).floor() as usize;
                Self {
                    rows: f(0.408_108_11, height)..f(0.991_891_89, height),
                    cols: f(0.035_947_71, width)..f(0.964_052_29, width),
                }
            }
        }
    }

    /// True when pixel `(y, x)` lies inside.
    pub fn contains(&self, y: usize, x: usize) -> bool {
        self.rows.contains(&y) && self.cols.contains(&x)
    }
}

/// Depth caps and protocol of one evaluation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EvalParams {
    /// The protocol.
    pub protocol: Protocol,
    /// Lower cap in metres: ground truth must be above it, predictions are clamped to it.
    pub min_depth: f32,
    /// Upper cap in metres: ground truth must be below it, predictions are clamped to it.
    pub max_depth: f32,
}

/// The pixels that are evaluated: finite ground truth with `min < g < max`, inside `crop`.
pub fn valid_mask(gt: &ArrayView2<f32>, crop: &CropBox, params: &EvalParams) -> Array2<bool> {
    Array2::from_shape_fn(gt.dim(), |(y, x)| {
        let g = gt[[y, x]];
        g.is_finite() && g > params.min_depth && g < params.max_depth && crop.contains(y, x)
    })
}

/// The median as `torch.median` defines it: the lower of the two middle values for an even
/// count (element `(n - 1) / 2` of the sorted values). `None` for no values. Reorders `values`.
pub fn median(values: &mut [f32]) -> Option<f32> {
    if values.is_empty() {
        return None;
    }
    let k = (values.len() - 1) / 2;
    let (_, m, _) = values.select_nth_unstable_by(k, f32::total_cmp);
    Some(*m)
}

/// DRO's median-scaling factor `median(g / p)` over the valid pixels, with `p` clamped to at
/// least [`DRO_MIN_PREDICTION`] (and NaN taken as that minimum). `None` when no pixel is valid.
pub fn median_scale(gt: &ArrayView2<f32>, pred: &ArrayView2<f32>, valid: &Array2<bool>) -> Option<f32> {
    let mut ratios: Vec<f32> = gt
        .iter()
        .zip(pred.iter())
        .zip(valid.iter())
        .filter(|(_, v)| **v)
        .map(|((g, p), _)| g / p.max(DRO_MIN_PREDICTION))
        .collect();
    median(&mut ratios)
}

/// `v` clamped to `[lo, hi]`, with NaN mapped to `lo` (AdaBins' rule; +inf goes to `hi`).
pub fn clamp_depth(v: f32, lo: f32, hi: f32) -> f32 {
    if v.is_nan() {
        lo
    } else {
        v.clamp(lo, hi)
    }
}

/// A prediction after the protocol's scaling and clamping.
#[derive(Clone, Debug)]
pub struct Prepared {
    /// The whole map, scaled (DRO) and clamped to `[min_depth, max_depth]`.
    pub depth: Array2<f32>,
    /// DRO's median-scaling factor; `None` for AdaBins, or when the image has no valid pixel
    /// (the prediction is then only clamped).
    pub scale: Option<f32>,
}

/// Applies the protocol to a prediction already at the ground truth's resolution.
///
/// * DRO: `p ← max(p, 1e-6)`, `s = median(g / p)` over `valid`, `p ← clamp(s·p, min, max)`.
/// * AdaBins: `p ← clamp(p, min, max)` (inf → max, NaN → min); no scaling.
pub fn apply_protocol(
    pred: &ArrayView2<f32>,
    gt: &ArrayView2<f32>,
    valid: &Array2<bool>,
    params: &EvalParams,
) -> Prepared {
    let (lo, hi) = (params.min_depth, params.max_depth);
    match params.protocol {
        Protocol::Dro => {
            let scale = median_scale(gt, pred, valid);
            let s = scale.unwrap_or(1.0);
            let depth = pred.mapv(|p| clamp_depth(p.max(DRO_MIN_PREDICTION) * s, lo, hi));
            Prepared { depth, scale }
        }
        Protocol::Adabins => Prepared {
            depth: pred.mapv(|p| clamp_depth(p, lo, hi)),
            scale: None,
        },
    }
}

/// The per-image metrics of spec section 6 (plus AdaBins' log10 and SILog).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Metrics {
    /// mean(|g − p| / g)
    pub abs_rel: f64,
    /// mean((g − p)² / g)
    pub sq_rel: f64,
    /// √mean((g − p)²)
    pub rmse: f64,
    /// √mean((ln g − ln p)²)
    pub rmse_log: f64,
    /// mean(max(g/p, p/g) < 1.25)
    pub a1: f64,
    /// mean(max(g/p, p/g) < 1.25²)
    pub a2: f64,
    /// mean(max(g/p, p/g) < 1.25³)
    pub a3: f64,
    /// mean|log₁₀ g − log₁₀ p| (AdaBins)
    pub log10: f64,
    /// 100·√(mean e² − (mean e)²), e = ln p − ln g (AdaBins)
    pub silog: f64,
}

impl Metrics {
    /// The values in field order.
    pub fn to_array(self) -> [f64; 9] {
        [
            self.abs_rel,
            self.sq_rel,
            self.rmse,
            self.rmse_log,
            self.a1,
            self.a2,
            self.a3,
            self.log10,
            self.silog,
        ]
    }

    /// Metrics from values in field order.
    pub fn from_array(v: [f64; 9]) -> Self {
        Self {
            abs_rel: v[0],
            sq_rel: v[1],
            rmse: v[2],
            rmse_log: v[3],
            a1: v[4],
            a2: v[5],
            a3: v[6],
            log10: v[7],
            silog: v[8],
        }
    }
}

/// The metrics over `(g, p)` pairs (ground truth, prediction; both positive), in f64. `None`
/// when there is no pair.
pub fn metrics_of(pairs: impl IntoIterator<Item = (f32, f32)>) -> Option<Metrics> {
    let mut n = 0usize;
    let mut s = [0.0f64; 9];
    let mut sum_e = 0.0f64;
    for (g, p) in pairs {
        let (g, p) = (f64::from(g), f64::from(p));
        let d = g - p;
        let e = p.ln() - g.ln();
        let thresh = (g / p).max(p / g);
        s[0] += d.abs() / g;
        s[1] += d * d / g;
        s[2] += d * d;
        s[3] += e * e;
        s[4] += f64::from(u8::from(thresh < 1.25));
        s[5] += f64::from(u8::from(thresh < 1.25 * 1.25));
        s[6] += f64::from(u8::from(thresh < 1.25 * 1.25 * 1.25));
        s[7] += (g.log10() - p.log10()).abs();
        sum_e += e;
        n += 1;
    }
    if n == 0 {
        return None;
    }
    let nf = n as f64;
    let mean_e = sum_e / nf;
    let mean_e2 = s[3] / nf;
    Some(Metrics {
        abs_rel: s[0] / nf,
        sq_rel: s[1] / nf,
        rmse: (s[2] / nf).sqrt(),
        rmse_log: mean_e2.sqrt(),
        a1: s[4] / nf,
        a2: s[5] / nf,
        a3: s[6] / nf,
        log10: s[7] / nf,
        silog: 100.0 * (mean_e2 - mean_e * mean_e).max(0.0).sqrt(),
    })
}

/// The pixel sets metrics are reported for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Region {
    /// Every valid pixel.
    All,
    /// Valid pixels whose dynamic mask is 0.
    Static,
    /// Valid pixels whose dynamic mask is 255.
    Dynamic,
}

impl Region {
    /// All regions, in report order (the index of [`ImageEval::regions`]).
    pub const ALL: [Region; 3] = [Region::All, Region::Static, Region::Dynamic];

    /// The name used in the table and the JSON.
    pub fn name(self) -> &'static str {
        match self {
            Region::All => "all",
            Region::Static => "static",
            Region::Dynamic => "dynamic",
        }
    }

    /// Whether a pixel with mask value `mask` (`None`: no mask) belongs to the region. Without a
    /// mask only [`Region::All`] has pixels; mask values other than 0 and 255 belong to neither
    /// subset.
    pub fn contains(self, mask: Option<u8>) -> bool {
        match self {
            Region::All => true,
            Region::Static => mask == Some(0),
            Region::Dynamic => mask == Some(255),
        }
    }
}

/// The evaluation of one prediction of one image.
#[derive(Clone, Debug)]
pub struct ImageEval {
    /// Metrics per [`Region::ALL`] entry; `None` where the region has no valid pixel.
    pub regions: [Option<Metrics>; 3],
    /// The prediction as evaluated (whole map): scaled and clamped.
    pub prepared: Prepared,
}

/// Maps of different sizes were given to [`evaluate_image`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{what} is {found:?} (rows, cols), the ground truth is {expected:?}")]
pub struct ShapeMismatch {
    /// Which map.
    pub what: &'static str,
    /// Its shape.
    pub found: (usize, usize),
    /// The ground truth's shape.
    pub expected: (usize, usize),
}

/// Evaluates a prediction `pred` (metres, already at the ground truth's resolution) against `gt`
/// (metres, 0 = invalid) with an optional dynamic `mask` (0 static, 255 dynamic): the valid
/// pixels are chosen, the protocol applied once over the whole image
/// ([`apply_protocol`]), then the metrics computed for each region.
///
/// # Errors
///
/// [`ShapeMismatch`] when `pred`, `mask` or `crop` do not fit `gt`.
pub fn evaluate_image(
    pred: &ArrayView2<f32>,
    gt: &ArrayView2<f32>,
    mask: Option<&ArrayView2<u8>>,
    crop: &CropBox,
    params: &EvalParams,
) -> Result<ImageEval, ShapeMismatch> {
    let shape = gt.dim();
    if pred.dim() != shape {
        return Err(ShapeMismatch {
            what: "the prediction",
            found: pred.dim(),
            expected: shape,
        });
    }
    if let Some(m) = mask {
        if m.dim() != shape {
            return Err(ShapeMismatch {
                what: "the dynamic mask",
                found: m.dim(),
                expected: shape,
            });
        }
    }
    if crop.rows.end > shape.0 || crop.cols.end > shape.1 {
        return Err(ShapeMismatch {
            what: "the crop",
            found: (crop.rows.end, crop.cols.end),
            expected: shape,
        });
    }
    let valid = valid_mask(gt, crop, params);
    let prepared = apply_protocol(pred, gt, &valid, params);
    let mut regions = [None; 3];
    for (slot, region) in regions.iter_mut().zip(Region::ALL) {
        let pairs = valid.indexed_iter().filter_map(|((y, x), &v)| {
            let m = mask.map(|m| m[[y, x]]);
            (v && region.contains(m)).then(|| (gt[[y, x]], prepared.depth[[y, x]]))
        });
        *slot = metrics_of(pairs);
    }
    Ok(ImageEval { regions, prepared })
}

/// Averages per-image metrics over the images that have them.
#[derive(Clone, Debug, Default)]
pub struct Accumulator {
    sum: [f64; 9],
    count: usize,
}

impl Accumulator {
    /// Adds one image's metrics (`None`: the image has no valid pixel here and is skipped).
    pub fn add(&mut self, m: Option<&Metrics>) {
        if let Some(m) = m {
            for (s, v) in self.sum.iter_mut().zip(m.to_array()) {
                *s += v;
            }
            self.count += 1;
        }
    }

    /// How many images contributed.
    pub fn count(&self) -> usize {
        self.count
    }

    /// The mean over the contributing images; `None` when there is none.
    pub fn mean(&self) -> Option<Metrics> {
        (self.count > 0).then(|| Metrics::from_array(self.sum.map(|s| s / self.count as f64)))
    }
}

/// Bilinear resize of a map to `height` x `width` with `align_corners = True` (PyTorch's
/// `F.interpolate(mode="bilinear", align_corners=True)`): output pixel `i` samples input
/// coordinate `i·(in − 1)/(out − 1)` (0 for a one-pixel output), so corners map to corners.
/// An empty input gives zeros.
pub fn resize_bilinear_align_corners(src: &ArrayView2<f32>, height: usize, width: usize) -> Array2<f32> {
    let (h, w) = src.dim();
    if h == 0 || w == 0 {
        return Array2::zeros((height, width));
    }
    let taps = |n_in: usize, n_out: usize| -> Vec<(usize, usize, f32)> {
        let scale = if n_out > 1 {
            (n_in - 1) as f32 / (n_out - 1) as f32
        } else {
            0.0
        };
        (0..n_out)
            .map(|i| {
                let s = scale * i as f32;
                let i0 = (s.floor() as usize).min(n_in - 1);
                let i1 = (i0 + 1).min(n_in - 1);
                (i0, i1, s - i0 as f32)
            })
            .collect()
    };
    let ys = taps(h, height);
    let xs = taps(w, width);
    Array2::from_shape_fn((height, width), |(oy, ox)| {
        let (y0, y1, ly) = ys[oy];
        let (x0, x1, lx) = xs[ox];
        let top = (1.0 - lx) * src[[y0, x0]] + lx * src[[y0, x1]];
        let bot = (1.0 - lx) * src[[y1, x0]] + lx * src[[y1, x1]];
        (1.0 - ly) * top + ly * bot
    })
}

/// A network inverse-depth map turned into depth at its own resolution with the output rule
/// ([`ctadepth_runtime::geometry::depth_from_inverse`]), then resized to the ground truth's
/// `height` x `width` (bilinear, `align_corners = True`). Depth, not inverse depth, is resized,
/// as DRO's `compute_depth_metrics` does with the `inv2depth` of the network output.
pub fn depth_map(invdepth: &ArrayView2<f32>, height: usize, width: usize) -> Array2<f32> {
    let depth = invdepth.mapv(ctadepth_runtime::geometry::depth_from_inverse);
    if depth.dim() == (height, width) {
        depth
    } else {
        resize_bilinear_align_corners(&depth.view(), height, width)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-9 * (1.0 + b.abs())
    }

    fn assert_metrics(m: &Metrics, expected: [f64; 7]) {
        let got = m.to_array();
        for (i, (g, e)) in got.iter().zip(expected).enumerate() {
            assert!(close(*g, e), "metric {i}: got {g}, expected {e} (all: {m:?})");
        }
    }

    fn dro(min: f32, max: f32) -> EvalParams {
        EvalParams {
            protocol: Protocol::Dro,
            min_depth: min,
            max_depth: max,
        }
    }

    fn adabins(min: f32, max: f32) -> EvalParams {
        EvalParams {
            protocol: Protocol::Adabins,
            min_depth: min,
            max_depth: max,
        }
    }

    #[test]
    fn metrics_of_a_2x2_example() {
        // g = [1, 2, 4, 8], p = [1, 1, 5, 8]:
        // |g-p|/g = 0, 1/2, 1/4, 0 → AbsRel = 0.75/4 = 0.1875
        // (g-p)²/g = 0, 1/2, 1/4, 0 → SqRel = 0.1875
        // (g-p)² = 0, 1, 1, 0 → RMSE = √(2/4) = √0.5
        // ln g - ln p = 0, ln 2, ln 0.8, 0 → RMSElog = √((ln²2 + ln²0.8)/4)
        // max(g/p, p/g) = 1, 2, 1.25, 1 → δ1 (< 1.25) = 2/4, δ2 (< 1.5625) = 3/4, δ3 (< 1.953125) = 3/4
        let g = [1.0f32, 2.0, 4.0, 8.0];
        let p = [1.0f32, 1.0, 5.0, 8.0];
        let m = metrics_of(g.iter().copied().zip(p.iter().copied())).unwrap();
        let l2 = 2f64.ln();
        let l08 = 0.8f64.ln();
        assert_metrics(
            &m,
            [
                0.1875,
                0.1875,
                0.5f64.sqrt(),
                ((l2 * l2 + l08 * l08) / 4.0).sqrt(),
                0.5,
                0.75,
                0.75,
            ],
        );
        // log10: |log10 2| + |log10 0.8| over 4.
        assert!(close(m.log10, (2f64.log10() + 0.8f64.log10().abs()) / 4.0));
        // SILog: e = ln p - ln g = 0, -ln 2, -ln 0.8, 0.
        let mean_e = -(l2 + l08) / 4.0;
        let mean_e2 = (l2 * l2 + l08 * l08) / 4.0;
        assert!(close(m.silog, 100.0 * (mean_e2 - mean_e * mean_e).sqrt()));
    }

    #[test]
    fn metrics_of_a_3x3_example_through_evaluate_image() {
        // A 3x3 ground truth with one invalid pixel (0) and one beyond the cap (100).
        let gt = array![[2.0f32, 4.0, 0.0], [10.0, 5.0, 100.0], [1.0, 1.0, 3.0]];
        let pred = array![[2.0f32, 3.0, 7.0], [12.0, 5.0, 1.0], [2.0, 1.0, 3.0]];
        let params = adabins(1e-3, 80.0);
        let crop = CropBox::new(Crop::None, 3, 3);
        let e = evaluate_image(&pred.view(), &gt.view(), None, &crop, &params).unwrap();
        // Valid pairs (g, p): (2,2) (4,3) (10,12) (5,5) (1,2) (1,1) (3,3).
        // |d|/g = 0, .25, .2, 0, 1, 0, 0 → 1.45/7
        // d²/g = 0, .25, .4, 0, 1, 0, 0 → 1.65/7
        // d² = 0, 1, 4, 0, 1, 0, 0 → √(6/7)
        // thresh = 1, 4/3, 1.2, 1, 2, 1, 1 → δ1 = 5/7, δ2 (< 1.5625) = 6/7, δ3 (< 1.953125) = 6/7
        let l43 = (4.0f64 / 3.0).ln();
        let l12 = 1.2f64.ln();
        let l2 = 2f64.ln();
        let rmse_log = ((l43 * l43 + l12 * l12 + l2 * l2) / 7.0).sqrt();
        let all = e.regions[0].unwrap();
        assert_metrics(
            &all,
            [
                1.45 / 7.0,
                1.65 / 7.0,
                (6.0f64 / 7.0).sqrt(),
                rmse_log,
                5.0 / 7.0,
                6.0 / 7.0,
                6.0 / 7.0,
            ],
        );
        // No mask: the static and dynamic subsets are empty.
        assert!(e.regions[1].is_none() && e.regions[2].is_none());
        assert_eq!(e.prepared.scale, None);
    }

    #[test]
    fn median_is_torch_median() {
        assert_eq!(median(&mut []), None);
        assert_eq!(median(&mut [3.0]), Some(3.0));
        assert_eq!(median(&mut [5.0, 1.0, 3.0]), Some(3.0));
        // Even count: the lower of the two middle values (torch.median), not 2.5.
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), Some(2.0));
    }

    #[test]
    fn median_scaling_exact_value() {
        // g/p = 2, 3, 4 (the 0 g is invalid, its ratio must not count) → scale 3.
        let gt = array![[2.0f32, 6.0], [8.0, 0.0]];
        let pred = array![[1.0f32, 2.0], [2.0, 1.0]];
        let params = dro(0.2, 80.0);
        let crop = CropBox::new(Crop::None, 2, 2);
        let valid = valid_mask(&gt.view(), &crop, &params);
        assert_eq!(median_scale(&gt.view(), &pred.view(), &valid), Some(3.0));
        let e = evaluate_image(&pred.view(), &gt.view(), None, &crop, &params).unwrap();
        assert_eq!(e.prepared.scale, Some(3.0));
        assert_eq!(e.prepared.depth, array![[3.0f32, 6.0], [6.0, 3.0]]);
        // Pairs (2,3) (6,6) (8,6): AbsRel = (0.5 + 0 + 0.25)/3.
        let m = e.regions[0].unwrap();
        assert!(close(m.abs_rel, 0.75 / 3.0));
        assert!(close(m.rmse, (5.0f64 / 3.0).sqrt()));
        // A constant-ratio prediction becomes exact.
        let pred2 = gt.mapv(|g| g / 7.0);
        let e2 = evaluate_image(&pred2.view(), &gt.view(), None, &crop, &params).unwrap();
        let m2 = e2.regions[0].unwrap();
        assert!(m2.abs_rel < 1e-7 && m2.a1 == 1.0);
    }

    #[test]
    fn dro_clamps_before_and_after_scaling() {
        // p = 0 is clamped to 1e-6 before the ratio: g/p = 1e6·4 would be the median of one.
        let gt = array![[4.0f32]];
        let pred = array![[0.0f32]];
        let crop = CropBox::new(Crop::None, 1, 1);
        let params = dro(0.2, 80.0);
        let valid = valid_mask(&gt.view(), &crop, &params);
        let s = median_scale(&gt.view(), &pred.view(), &valid).unwrap();
        assert!((s - 4.0e6).abs() <= 1.0);
        // After scaling the prediction is clamped to [min, max].
        let gt = array![[1.0f32, 1.0, 1.0]];
        let pred = array![[1.0f32, 0.01, 1000.0]];
        let crop = CropBox::new(Crop::None, 1, 3);
        let e = evaluate_image(&pred.view(), &gt.view(), None, &crop, &dro(0.2, 80.0)).unwrap();
        assert_eq!(e.prepared.scale, Some(1.0));
        assert_eq!(e.prepared.depth, array![[1.0f32, 0.2, 80.0]]);
    }

    #[test]
    fn adabins_clips_without_scaling() {
        let gt = array![[1.0f32, 1.0, 1.0, 1.0]];
        let pred = array![[0.0f32, f32::INFINITY, f32::NAN, 2.0]];
        let crop = CropBox::new(Crop::None, 1, 4);
        let e = evaluate_image(&pred.view(), &gt.view(), None, &crop, &adabins(1e-3, 80.0)).unwrap();
        assert_eq!(e.prepared.scale, None);
        assert_eq!(e.prepared.depth, array![[1e-3f32, 80.0, 1e-3, 2.0]]);
        for m in e.prepared.depth.iter() {
            assert!(m.is_finite());
        }
        // Valid ground truth is (1e-3, max): 1e-3 itself and the cap are excluded.
        let gt = array![[1e-3f32, 80.0, 0.5]];
        let crop = CropBox::new(Crop::None, 1, 3);
        let v = valid_mask(&gt.view(), &crop, &adabins(1e-3, 80.0));
        assert_eq!(v, array![[false, false, true]]);
    }

    #[test]
    fn static_and_dynamic_subsets_share_the_image_scale() {
        // g/p: 1, 1, 1 on static pixels, 2 on the dynamic one → median scale 1 over the whole
        // image; the dynamic pixel keeps its error, the static ones are exact.
        let gt = array![[2.0f32, 2.0], [2.0, 4.0]];
        let pred = array![[2.0f32, 2.0], [2.0, 2.0]];
        let mask = array![[0u8, 0], [0, 255]];
        let crop = CropBox::new(Crop::None, 2, 2);
        let e = evaluate_image(&pred.view(), &gt.view(), Some(&mask.view()), &crop, &dro(0.2, 80.0)).unwrap();
        assert_eq!(e.prepared.scale, Some(1.0));
        let [all, stat, dynm] = e.regions;
        let (all, stat, dynm) = (all.unwrap(), stat.unwrap(), dynm.unwrap());
        assert!(close(all.abs_rel, 0.5 / 4.0));
        assert_eq!(stat.abs_rel, 0.0);
        assert_eq!(stat.a1, 1.0);
        assert!(close(dynm.abs_rel, 0.5));
        assert!(close(dynm.rmse, 2.0));
        assert_eq!(dynm.a1, 0.0);
        // Mask values other than 0/255 are in neither subset; an all-dynamic image has no static.
        let mask = array![[255u8, 255], [128, 255]];
        let e = evaluate_image(&pred.view(), &gt.view(), Some(&mask.view()), &crop, &dro(0.2, 80.0)).unwrap();
        assert!(e.regions[0].is_some());
        assert!(e.regions[1].is_none());
        assert!(e.regions[2].is_some());
    }

    #[test]
    fn garg_crop_on_kitti_size() {
        // 0.40810811·375 = 153.04, 0.99189189·375 = 371.96, 0.03594771·1242 = 44.65,
        // 0.96405229·1242 = 1197.35.
        let c = CropBox::new(Crop::Garg, 375, 1242);
        assert_eq!(c.rows, 153..371);
        assert_eq!(c.cols, 44..1197);
        assert!(c.contains(153, 44) && c.contains(370, 1196));
        assert!(!c.contains(152, 44) && !c.contains(371, 44) && !c.contains(153, 43) && !c.contains(153, 1197));
        let n = CropBox::new(Crop::None, 375, 1242);
        assert_eq!((n.rows, n.cols), (0..375, 0..1242));
        // The crop restricts the valid pixels.
        let gt = Array2::from_elem((375, 1242), 10.0f32);
        let v = valid_mask(&gt.view(), &c, &dro(0.2, 80.0));
        assert_eq!(v.iter().filter(|b| **b).count(), (371 - 153) * (1197 - 44));
    }

    #[test]
    fn all_invalid_image_is_skipped() {
        let gt = array![[0.0f32, 0.1], [90.0, 0.0]];
        let pred = array![[1.0f32, 1.0], [1.0, 1.0]];
        let crop = CropBox::new(Crop::None, 2, 2);
        let e = evaluate_image(&pred.view(), &gt.view(), None, &crop, &dro(0.2, 80.0)).unwrap();
        assert!(e.regions.iter().all(Option::is_none));
        assert_eq!(e.prepared.scale, None);
        let mut acc = Accumulator::default();
        acc.add(e.regions[0].as_ref());
        assert_eq!(acc.count(), 0);
        assert!(acc.mean().is_none());
    }

    #[test]
    fn accumulator_averages_over_contributing_images() {
        let mut acc = Accumulator::default();
        let a = Metrics {
            abs_rel: 0.1,
            a1: 1.0,
            ..Metrics::default()
        };
        let b = Metrics {
            abs_rel: 0.3,
            a1: 0.5,
            ..Metrics::default()
        };
        acc.add(Some(&a));
        acc.add(None);
        acc.add(Some(&b));
        assert_eq!(acc.count(), 2);
        let m = acc.mean().unwrap();
        assert!(close(m.abs_rel, 0.2));
        assert!(close(m.a1, 0.75));
    }

    #[test]
    fn shape_mismatches_are_errors() {
        let gt = Array2::<f32>::ones((2, 3));
        let pred = Array2::<f32>::ones((3, 2));
        let crop = CropBox::new(Crop::None, 2, 3);
        assert!(evaluate_image(&pred.view(), &gt.view(), None, &crop, &dro(0.2, 80.0)).is_err());
        let mask = Array2::<u8>::zeros((1, 3));
        let e = evaluate_image(&gt.view(), &gt.view(), Some(&mask.view()), &crop, &dro(0.2, 80.0));
        assert!(e.is_err());
        let big = CropBox::new(Crop::None, 4, 4);
        assert!(evaluate_image(&gt.view(), &gt.view(), None, &big, &dro(0.2, 80.0)).is_err());
    }

    #[test]
    fn resize_align_corners() {
        // 2x2 → 3x3: corners kept, the centre is the mean, edges the midpoints.
        let src = array![[0.0f32, 2.0], [4.0, 6.0]];
        let out = resize_bilinear_align_corners(&src.view(), 3, 3);
        assert_eq!(out, array![[0.0f32, 1.0, 2.0], [2.0, 3.0, 4.0], [4.0, 5.0, 6.0]]);
        // 1x3 → 2x5: x steps of (3-1)/(5-1) = 0.5 input pixels; the one input row is repeated.
        let src = array![[0.0f32, 4.0, 8.0]];
        let out = resize_bilinear_align_corners(&src.view(), 2, 5);
        assert_eq!(out, array![[0.0f32, 2.0, 4.0, 6.0, 8.0], [0.0, 2.0, 4.0, 6.0, 8.0]]);
        // Same size is the identity; one output pixel samples the first input.
        let src = array![[1.0f32, 2.0], [3.0, 4.0]];
        assert_eq!(resize_bilinear_align_corners(&src.view(), 2, 2), src);
        assert_eq!(resize_bilinear_align_corners(&src.view(), 1, 1), array![[1.0f32]]);
    }

    #[test]
    fn depth_map_converts_then_resizes() {
        // inv 0.5 → 2 m, inv ≤ 0 → 0; then bilinear on depth (not on inverse depth).
        let inv = array![[0.5f32, 0.25]];
        let d = depth_map(&inv.view(), 1, 3);
        assert_eq!(d, array![[2.0f32, 3.0, 4.0]]);
        let inv = array![[0.5f32, -1.0]];
        assert_eq!(depth_map(&inv.view(), 1, 2), array![[2.0f32, 0.0]]);
    }
}
