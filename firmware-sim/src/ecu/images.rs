//! What a run leaves for people and tools: a PNG per frame (camera image, depth, ground truth), one
//! strip image of the whole run, and the depth of each reference frame as `.npy`.
//!
//! Depth is shown as inverse depth on matplotlib's `magma` (near bright, far dark, no depth black),
//! as the `ctadepth` CLI's depth PNGs, but with ONE range for the whole run, prediction and ground
//! truth alike, so that frames and the two rows compare by eye: the 2nd to 98th percentile of the
//! valid inverse depths of the ground truth (of the predictions where there is none).

use super::run::{EcuRun, FrameTiming, Outcome};
use super::EcuError;
use crate::colormap::{magma, FLOOR};
use image::{imageops, ImageBuffer, Rgb, RgbImage};
use ndarray_npy::WriteNpyExt;
use std::path::{Path, PathBuf};

/// Inverse depth of a valid depth value.
fn inverse(d: f32) -> Option<f64> {
    (d.is_finite() && d > 0.0).then(|| 1.0 / f64::from(d))
}

/// The inverse-depth range of the colour map (see the module docs).
fn inverse_range(run: &EcuRun) -> (f64, f64) {
    let frames = 0..run.drive.frames.len();
    let truth: Vec<&[f32]> = run
        .drive
        .frames
        .iter()
        .filter_map(|f| f.ground_truth.as_deref())
        .collect();
    let maps = if truth.is_empty() {
        frames.filter_map(|f| run.depth(f)).collect()
    } else {
        truth
    };
    let mut v: Vec<f64> = maps.iter().flat_map(|m| m.iter().filter_map(|&d| inverse(d))).collect();
    if v.is_empty() {
        return (0.0, 1.0);
    }
    v.sort_unstable_by(f64::total_cmp);
    let q = |p: f64| v[((p * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)];
    (q(0.02), q(0.98))
}

/// A depth map on the colour map over inverse depths `range`.
fn colour_depth(depth: &[f32], width: usize, height: usize, range: (f64, f64)) -> RgbImage {
    let span = range.1 - range.0;
    ImageBuffer::from_fn(width as u32, height as u32, |x, y| {
        match inverse(depth[y as usize * width + x as usize]) {
            Some(v) => {
                let t = if span > 0.0 {
                    ((v - range.0) / span).clamp(0.0, 1.0)
                } else {
                    0.5
                };
                Rgb(magma(FLOOR + (1.0 - FLOOR) * t))
            }
            None => Rgb([0, 0, 0]),
        }
    })
}

/// A panel for a frame without depth: black for "no reference", dark red for "dropped".
fn empty_panel(width: usize, height: usize, outcome: Outcome) -> RgbImage {
    let c = if outcome == Outcome::Dropped {
        [90, 0, 0]
    } else {
        [0, 0, 0]
    };
    ImageBuffer::from_pixel(width as u32, height as u32, Rgb(c))
}

/// Panels of frame `f`: camera, depth (or an empty panel), ground truth where known.
fn panels(run: &EcuRun, f: usize, range: (f64, f64)) -> Vec<RgbImage> {
    let (w, h) = (run.drive.width, run.drive.height);
    let frame = &run.drive.frames[f];
    let camera = ImageBuffer::from_raw(w as u32, h as u32, frame.rgb.clone()).unwrap_or_else(|| RgbImage::new(1, 1));
    let depth = run.depth(f).map_or_else(
        || empty_panel(w, h, run.timings[f].outcome),
        |d| colour_depth(d, w, h, range),
    );
    let mut v = vec![camera, depth];
    if let Some(gt) = &frame.ground_truth {
        v.push(colour_depth(gt, w, h, range));
    }
    v
}

/// Stacks images vertically.
fn stack(images: &[RgbImage]) -> RgbImage {
    let w = images.iter().map(|i| i.width()).max().unwrap_or(1);
    let h = images.iter().map(|i| i.height()).sum::<u32>().max(1);
    let mut out = RgbImage::new(w, h);
    let mut y = 0;
    for i in images {
        imageops::replace(&mut out, i, 0, i64::from(y));
        y += i.height();
    }
    out
}

fn save(image: &RgbImage, path: &Path) -> Result<(), EcuError> {
    image.save(path).map_err(|e| EcuError::Write {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

/// Creates `dir` (an output folder), before the run so that a bad path stops it early.
pub fn create_dir(dir: &Path) -> Result<(), EcuError> {
    std::fs::create_dir_all(dir).map_err(|e| EcuError::Write {
        path: dir.to_path_buf(),
        reason: e.to_string(),
    })
}

/// Writes `<dir>/<name>.png` for every frame (camera, depth, ground truth stacked) and
/// `<dir>/strip.png`; returns the files written.
pub fn write_pngs(run: &EcuRun, dir: &Path) -> Result<Vec<PathBuf>, EcuError> {
    create_dir(dir)?;
    let mut written = Vec::new();
    let mut columns = Vec::new();
    let range = inverse_range(run);
    for f in 0..run.drive.frames.len() {
        let panels = panels(run, f, range);
        let path = dir.join(format!("{}.png", run.drive.frames[f].name));
        save(&stack(&panels), &path)?;
        written.push(path);
        columns.push(panels);
    }
    let path = dir.join("strip.png");
    save(&strip(run, &columns), &path)?;
    written.push(path);
    Ok(written)
}

/// Height of the latency bar under each column of the strip.
const BAR: u32 = 24;

/// The whole run in one image: one column per frame (half-size camera, depth and ground truth
/// thumbnails), and under it a bar of the latency against the deadline (green within, red late,
/// grey dropped; at `--hz 0` against the run's largest latency).
fn strip(run: &EcuRun, columns: &[Vec<RgbImage>]) -> RgbImage {
    let (w, h) = (
        (run.drive.width as u32 / 2).max(1),
        (run.drive.height as u32 / 2).max(1),
    );
    let rows = columns.iter().map(Vec::len).max().unwrap_or(1) as u32;
    let gap = 2;
    let width = columns.len() as u32 * (w + gap);
    let mut out = RgbImage::from_pixel(width.max(1), rows * h + BAR, Rgb([255, 255, 255]));
    let scale = run
        .report
        .deadline_ms
        .unwrap_or_else(|| run.timings.iter().map(latency_ms).fold(0.0, f64::max))
        .max(1e-9);
    for (c, (panels, t)) in columns.iter().zip(&run.timings).enumerate() {
        let x = c as u32 * (w + gap);
        for (r, p) in panels.iter().enumerate() {
            let thumb = imageops::resize(p, w, h, imageops::FilterType::Triangle);
            imageops::replace(&mut out, &thumb, i64::from(x), i64::from(r as u32 * h));
        }
        let (fill, colour) = match t.outcome {
            Outcome::NoReference => (0.0, [0, 0, 0]),
            Outcome::Dropped => (1.0, [150, 150, 150]),
            Outcome::Ran { deadline_missed } => (
                latency_ms(t) / scale,
                if deadline_missed { [210, 40, 40] } else { [40, 170, 70] },
            ),
        };
        let bar = ((fill.clamp(0.0, 1.0) * f64::from(BAR)).round() as u32).min(BAR);
        for y in 0..bar {
            for dx in 0..w {
                out.put_pixel(x + dx, rows * h + BAR - 1 - y, Rgb(colour));
            }
        }
    }
    out
}

fn latency_ms(t: &FrameTiming) -> f64 {
    t.latency_ns as f64 / 1e6
}

/// Writes `<dir>/<name>.npy` for every reference frame that ran: float32 `(H, W)` depth in
/// metres, byte for byte what `ctadepth run --model M --out` writes for that frame and its
/// neighbours (the same `ndarray-npy` writer on the same C-order array).
pub fn write_npys(run: &EcuRun, dir: &Path) -> Result<Vec<PathBuf>, EcuError> {
    create_dir(dir)?;
    let (h, w) = (run.drive.height, run.drive.width);
    let mut written = Vec::new();
    for (f, frame) in run.drive.frames.iter().enumerate() {
        let Some(depth) = run.depth(f) else { continue };
        let path = dir.join(format!("{}.npy", frame.name));
        let fail = |reason: String| EcuError::Write {
            path: path.clone(),
            reason,
        };
        let a = ndarray::ArrayView2::from_shape((h, w), depth).map_err(|e| fail(e.to_string()))?;
        let file = std::fs::File::create(&path).map_err(|e| fail(e.to_string()))?;
        let mut writer = std::io::BufWriter::new(file);
        a.write_npy(&mut writer).map_err(|e| fail(e.to_string()))?;
        std::io::Write::flush(&mut writer).map_err(|e| fail(e.to_string()))?;
        written.push(path);
    }
    Ok(written)
}
