//! Writes simulated sequences in the layout of `docs/dataset.md`.

use crate::render::{Camera, Frame, RenderOptions};
use crate::trajectory::Pose;
use crate::{Sequence, FRAME_RATE};
use anyhow::{ensure, Context, Result};
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ExtendedColorType, ImageEncoder};
use ndarray_npy::WriteNpyExt;
use std::fmt::Write as _;
use std::fs;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Everything `ctadepth-sim dataset` needs.
#[derive(Clone, Debug)]
pub struct DatasetConfig {
    /// Output directory.
    pub out: PathBuf,
    /// Number of sequences.
    pub sequences: usize,
    /// Frames per sequence.
    pub frames: usize,
    /// Image height and width.
    pub height: usize,
    /// See `height`.
    pub width: usize,
    /// Seed.
    pub seed: u64,
    /// Ego speed, metres per frame.
    pub speed: f64,
    /// Rendering options.
    pub render: RenderOptions,
    /// Validation and test sequence counts (`None`: the defaults of [`split_counts`]).
    pub val: Option<usize>,
    /// See `val`.
    pub test: Option<usize>,
    /// Also write `velocity/<frame>.npy` per frame (see [`write_velocity`]).
    pub velocity: bool,
}

/// What was written.
#[derive(Clone, Debug)]
pub struct Summary {
    /// Frames rendered.
    pub frames: usize,
    /// Wall time (s).
    pub seconds: f64,
    /// Evaluable samples per split (train, val, test).
    pub samples: [usize; 3],
    /// Sequences per split (train, val, test).
    pub sequences: [usize; 3],
    /// Bytes written.
    pub bytes: u64,
}

/// Default numbers of validation and test sequences for `n` sequences: 10 % each (rounded), at
/// least one each when `n >= 3`, none below.
pub fn split_counts(n: usize, val: Option<usize>, test: Option<usize>) -> (usize, usize) {
    let default = if n >= 3 {
        ((n as f64 * 0.1).round() as usize).max(1)
    } else {
        0
    };
    (val.unwrap_or(default), test.unwrap_or(default))
}

/// Name of sequence `i`.
pub fn sequence_name(i: usize) -> String {
    format!("seq_{i:04}")
}

/// Depth in metres to the 16-bit PNG value: `round(depth * 256)`, 0 for no depth (sky, invalid,
/// or too far to fit in 16 bits).
pub fn depth_to_u16(d: f32) -> u16 {
    if !(d.is_finite() && d > 0.0) {
        return 0;
    }
    let v = (d as f64 * 256.0).round();
    if v > 65535.0 {
        0
    } else {
        v as u16
    }
}

fn encode_png(path: &Path, data: &[u8], width: usize, height: usize, color: ExtendedColorType) -> Result<()> {
    let file = fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let enc = PngEncoder::new_with_quality(
        std::io::BufWriter::new(file),
        CompressionType::Best,
        FilterType::Adaptive,
    );
    enc.write_image(data, width as u32, height as u32, color)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// Writes one frame's three PNGs under the sequence directory `dir` as frame `f`.
pub fn write_frame(dir: &Path, f: usize, frame: &Frame) -> Result<()> {
    let name = format!("{f:06}.png");
    let (w, h) = (frame.width, frame.height);
    encode_png(
        &dir.join("image").join(&name),
        &frame.rgb,
        w,
        h,
        ExtendedColorType::Rgb8,
    )?;
    // `image`'s encoder takes 16-bit samples in NATIVE byte order and writes PNG's big-endian
    // itself: big-endian bytes here end up byte-swapped in the file (seen with PIL: 23 m read as
    // 0.09 m). Readers of the file (PIL, `image`) get the plain values.
    let depth: Vec<u8> = frame
        .depth
        .iter()
        .flat_map(|d| depth_to_u16(*d).to_ne_bytes())
        .collect();
    encode_png(&dir.join("depth").join(&name), &depth, w, h, ExtendedColorType::L16)?;
    encode_png(&dir.join("mask").join(&name), &frame.mask, w, h, ExtendedColorType::L8)?;
    Ok(())
}

/// Writes `velocity/<frame>.npy` under the sequence directory `dir`: float32 `(H, W, 3)`, the
/// velocity (m/s, camera axes of that frame) of the surface at each pixel centre, zero where it is
/// static. With the poses it gives every pixel's true motion between frames (an analysis aid:
/// `reference/ctadepth_ref/motion_analysis.py`; training and evaluation do not read it).
pub fn write_velocity(dir: &Path, f: usize, frame: &Frame) -> Result<()> {
    let path = dir.join("velocity").join(format!("{f:06}.npy"));
    let flat: Vec<f32> = frame.velocity.iter().flatten().copied().collect();
    let a = ndarray::Array3::from_shape_vec((frame.height, frame.width, 3), flat)
        .context("velocity buffer does not match the frame size")?;
    let file = fs::File::create(&path).with_context(|| format!("creating {}", path.display()))?;
    a.write_npy(std::io::BufWriter::new(file))
        .with_context(|| format!("writing {}", path.display()))
}

/// One `poses.txt` line: the row-major 3x4 `T_wc`.
pub fn pose_line(p: &Pose) -> String {
    let m = p.to_3x4();
    let mut s = String::new();
    for (i, v) in m.iter().enumerate() {
        let v = if *v == 0.0 { 0.0 } else { *v }; // no "-0"
        let _ = write!(s, "{}{v:.12e}", if i > 0 { " " } else { "" });
    }
    s
}

/// The `calib.txt` line: `fx fy cx cy`.
pub fn calib_line(cam: &Camera) -> String {
    format!("{} {} {} {}", cam.fx, cam.fy, cam.cx, cam.cy)
}

/// Frame indices listed in a split for a sequence of `frames` frames: those with every
/// neighbour at offsets -2..+2 inside the sequence.
pub fn evaluable_frames(frames: usize) -> std::ops::Range<usize> {
    if frames < 5 {
        0..0
    } else {
        2..frames - 2
    }
}

fn dir_size(dir: &Path) -> u64 {
    let Ok(entries) = fs::read_dir(dir) else { return 0 };
    entries
        .flatten()
        .map(|e| match e.metadata() {
            Ok(m) if m.is_dir() => dir_size(&e.path()),
            Ok(m) => m.len(),
            Err(_) => 0,
        })
        .sum()
}

/// Writes the whole data set; `progress` is called after each frame. `dataset.json` is written
/// last (atomically), so its presence means the data set is complete.
pub fn write_dataset(cfg: &DatasetConfig, mut progress: impl FnMut(usize)) -> Result<Summary> {
    ensure!(
        cfg.sequences > 0 && cfg.frames > 0,
        "need at least one sequence and one frame"
    );
    ensure!(
        cfg.width >= 8 && cfg.height >= 8,
        "image too small: {}x{}",
        cfg.height,
        cfg.width
    );
    let (n_val, n_test) = split_counts(cfg.sequences, cfg.val, cfg.test);
    ensure!(
        n_val + n_test <= cfg.sequences,
        "{n_val} validation + {n_test} test sequences exceed the {} sequences",
        cfg.sequences
    );
    let n_train = cfg.sequences - n_val - n_test;
    fs::create_dir_all(&cfg.out).with_context(|| format!("creating {}", cfg.out.display()))?;
    let marker = cfg.out.join("dataset.json");
    if marker.exists() {
        fs::remove_file(&marker).with_context(|| format!("removing the old {}", marker.display()))?;
    }
    let start = Instant::now();
    let cam = Camera::kitti_like(cfg.width, cfg.height);
    let mut done = 0;
    let mut names = Vec::new();
    for i in 0..cfg.sequences {
        let name = sequence_name(i);
        let dir = cfg.out.join(&name);
        let subs: &[&str] = if cfg.velocity {
            &["image", "depth", "mask", "velocity"]
        } else {
            &["image", "depth", "mask"]
        };
        for sub in subs {
            fs::create_dir_all(dir.join(sub)).with_context(|| format!("creating {}", dir.join(sub).display()))?;
        }
        let seq = Sequence::new(cfg.seed, i as u64, cfg.frames, cfg.speed);
        fs::write(dir.join("calib.txt"), calib_line(&cam) + "\n")?;
        let mut poses = String::new();
        for f in 0..cfg.frames {
            poses.push_str(&pose_line(&seq.t_wc(f)));
            poses.push('\n');
            let frame = seq.render(&cam, f, &cfg.render);
            write_frame(&dir, f, &frame)?;
            if cfg.velocity {
                write_velocity(&dir, f, &frame)?;
            }
            done += 1;
            progress(done);
        }
        fs::write(dir.join("poses.txt"), poses)?;
        names.push(name);
    }
    let splits_dir = cfg.out.join("splits");
    fs::create_dir_all(&splits_dir)?;
    let ranges = [
        (0, n_train),
        (cfg.sequences - n_val, cfg.sequences),
        (n_train, n_train + n_test),
    ];
    let mut samples = [0; 3];
    for (k, split) in ["train", "val", "test"].iter().enumerate() {
        let mut text = String::new();
        for name in &names[ranges[k].0..ranges[k].1] {
            for f in evaluable_frames(cfg.frames) {
                let _ = writeln!(text, "{name} {f}");
                samples[k] += 1;
            }
        }
        fs::write(splits_dir.join(format!("{split}.txt")), text)?;
    }
    let seconds = start.elapsed().as_secs_f64();
    let split_names = |k: usize| names[ranges[k].0..ranges[k].1].to_vec();
    let json = serde_json::json!({
        "generator": format!("ctadepth-sim {}", env!("CARGO_PKG_VERSION")),
        "seed": cfg.seed,
        "height": cfg.height,
        "width": cfg.width,
        "frame_rate_hz": FRAME_RATE,
        "num_sequences": cfg.sequences,
        "frames_per_sequence": cfg.frames,
        "speed_m_per_frame": cfg.speed,
        "supersample": cfg.render.supersample,
        "intrinsics": [cam.fx, cam.fy, cam.cx, cam.cy],
        "camera_height_m": crate::scene::GROUND_Y,
        "depth_scale": 256,
        "sequences": names,
        "splits": {
            "train": { "sequences": split_names(0), "samples": samples[0] },
            "val": { "sequences": split_names(1), "samples": samples[1] },
            "test": { "sequences": split_names(2), "samples": samples[2] },
        },
    });
    let tmp = cfg.out.join("dataset.json.tmp");
    fs::write(&tmp, serde_json::to_string_pretty(&json)? + "\n")?;
    fs::rename(&tmp, &marker)?;
    Ok(Summary {
        frames: done,
        seconds,
        samples,
        sequences: [n_train, n_val, n_test],
        bytes: dir_size(&cfg.out),
    })
}

/// A picture of a frame for people: RGB on top, depth as grey inverse depth (near = white,
/// sky = black), then the dynamic mask in red over the darkened RGB; `width x 3 height` RGB.
pub fn contact_sheet(frame: &Frame) -> Vec<u8> {
    let n = frame.width * frame.height;
    let mut out = Vec::with_capacity(n * 9);
    out.extend_from_slice(&frame.rgb);
    for d in &frame.depth {
        let g = if *d > 0.0 {
            (255.0 * (2.0 / d.max(2.0))).round() as u8
        } else {
            0
        };
        out.extend_from_slice(&[g, g, g]);
    }
    for i in 0..n {
        let c = &frame.rgb[i * 3..i * 3 + 3];
        if frame.mask[i] > 0 {
            out.extend_from_slice(&[255, c[1] / 3, c[2] / 3]);
        } else {
            out.extend_from_slice(&[c[0] / 2, c[1] / 2, c[2] / 2]);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_encoding() {
        assert_eq!(depth_to_u16(0.0), 0);
        assert_eq!(depth_to_u16(-1.0), 0);
        assert_eq!(depth_to_u16(f32::NAN), 0);
        assert_eq!(depth_to_u16(1.0), 256);
        assert_eq!(depth_to_u16(10.001), 2560);
        assert_eq!(depth_to_u16(255.99), 65533);
        assert_eq!(depth_to_u16(300.0), 0);
    }

    #[test]
    fn default_splits() {
        assert_eq!(split_counts(1, None, None), (0, 0));
        assert_eq!(split_counts(2, None, None), (0, 0));
        assert_eq!(split_counts(3, None, None), (1, 1));
        assert_eq!(split_counts(48, None, None), (5, 5));
        assert_eq!(split_counts(100, None, Some(0)), (10, 0));
        assert_eq!(evaluable_frames(60), 2..58);
        assert_eq!(evaluable_frames(5), 2..3);
        assert!(evaluable_frames(4).is_empty());
    }

    #[test]
    fn pose_text_round_trip() {
        let p = Pose {
            r: crate::trajectory::rot_y(0.3) * crate::trajectory::rot_x(-0.05),
            t: glam::DVec3::new(0.1, -0.02, 7.5),
        };
        let line = pose_line(&p);
        let v: Vec<f64> = line.split(' ').map(|t| t.parse().unwrap()).collect();
        assert_eq!(v.len(), 12);
        let q = Pose::from_3x4(&v.try_into().unwrap());
        assert!((q.r - p.r).abs().to_cols_array().iter().all(|e| *e < 1e-12));
        assert!((q.t - p.t).length() < 1e-12);
        assert!(!pose_line(&Pose::IDENTITY).contains('-'));
    }
}
