//! The drive the vehicle's camera replays: frames rendered by the simulator (with their ground
//! truth) or read from a sequence's image folder, all loaded before the ECU boots so that a bad or
//! wrongly sized frame stops the run before its loop starts.

use super::EcuError;
use crate::render::{Camera, RenderOptions};
use crate::Sequence;
use ctadepth_runtime::Intrinsics;
use image::{DynamicImage, ImageReader};
use std::path::{Path, PathBuf};

/// Where the camera's frames come from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum FrameSource {
    /// Sequence 0 of the simulator's data set with this seed, rendered at the model's input size
    /// with `Camera::kitti_like` intrinsics (ego speed 1 m per frame).
    Seed(u64),
    /// A sequence's image folder (`<seq>/image`): its PNGs in name order, intrinsics from
    /// `<seq>/calib.txt`, ground truth from `<seq>/depth/<name>.png` where it exists.
    Images(PathBuf),
}

/// One camera frame.
#[derive(Clone, Debug)]
pub struct CameraFrame {
    /// Its name: the file stem, or the 6-digit frame index of a rendered frame.
    pub name: String,
    /// u8 RGB, `H·W·3`, row-major (the engine's input layout).
    pub rgb: Vec<u8>,
    /// Metric depth (`H·W`, 0 = none) where it is known.
    pub ground_truth: Option<Vec<f32>>,
}

/// The whole drive, at the model's input size.
#[derive(Clone, Debug)]
pub struct FrameSet {
    /// Image height (the model's).
    pub height: usize,
    /// Image width (the model's).
    pub width: usize,
    /// `[fx, fy, cx, cy]` at that size.
    pub intrinsics: [f32; 4],
    /// What the frames are, for the report.
    pub description: String,
    /// The frames in camera order.
    pub frames: Vec<CameraFrame>,
}

/// How many frames a `--seed` run renders when not told.
pub const DEFAULT_FRAMES: usize = 30;

impl FrameSet {
    /// Loads `count` frames (`None`: [`DEFAULT_FRAMES`] rendered, or every image of the folder) at
    /// `height x width`.
    pub fn load(source: &FrameSource, count: Option<usize>, height: usize, width: usize) -> Result<Self, EcuError> {
        match source {
            FrameSource::Seed(seed) => Ok(render(*seed, count.unwrap_or(DEFAULT_FRAMES), height, width)),
            FrameSource::Images(dir) => read_folder(dir, count, height, width),
        }
    }
}

/// Renders `count` frames of sequence 0 of data set `seed`.
fn render(seed: u64, count: usize, height: usize, width: usize) -> FrameSet {
    let sequence = Sequence::new(seed, 0, count, 1.0);
    let camera = Camera::kitti_like(width, height);
    let options = RenderOptions::default();
    let frames = (0..count)
        .map(|f| {
            let frame = sequence.render(&camera, f, &options);
            CameraFrame {
                name: format!("{f:06}"),
                rgb: frame.rgb,
                ground_truth: Some(frame.depth),
            }
        })
        .collect();
    FrameSet {
        height,
        width,
        intrinsics: [camera.fx as f32, camera.fy as f32, camera.cx as f32, camera.cy as f32],
        description: format!("rendered: seed {seed}, sequence 0, {count} frames"),
        frames,
    }
}

/// Reads the first `count` PNGs of `dir` (all when `None`).
fn read_folder(dir: &Path, count: Option<usize>, height: usize, width: usize) -> Result<FrameSet, EcuError> {
    let entries = std::fs::read_dir(dir).map_err(|source| EcuError::Read {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut paths: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && p.extension().is_some_and(|e| e.eq_ignore_ascii_case("png")))
        .collect();
    paths.sort();
    let count = count.unwrap_or(paths.len());
    if paths.len() < count || paths.is_empty() {
        return Err(EcuError::TooFewImages {
            dir: dir.to_path_buf(),
            found: paths.len(),
            wanted: count.max(1),
        });
    }
    paths.truncate(count);
    let sequence = dir.parent().unwrap_or(Path::new("."));
    let calib = sequence.join("calib.txt");
    let given = read_calib(&calib)?;
    let mut frames = Vec::with_capacity(count);
    for path in &paths {
        let rgb = read_rgb(path, height, width)?;
        let name = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let gt = sequence.join("depth").join(format!("{name}.png"));
        let ground_truth = if gt.is_file() {
            Some(read_depth_png(&gt, height, width)?)
        } else {
            None
        };
        frames.push(CameraFrame {
            name,
            rgb,
            ground_truth,
        });
    }
    // The frames are at the network size (checked above), so this is the identity; it is the
    // rescaling `ctadepth run` applies, kept so both read the same numbers.
    let size = (width as u32, height as u32);
    let intrinsics = Intrinsics::from_array(given).resized(size, size).to_array();
    Ok(FrameSet {
        height,
        width,
        intrinsics,
        description: format!("images: {} ({count} frames)", dir.display()),
        frames,
    })
}

/// Decodes an image file.
fn decode(path: &Path) -> Result<DynamicImage, EcuError> {
    let read = |source| EcuError::Read {
        path: path.to_path_buf(),
        source,
    };
    ImageReader::open(path)
        .map_err(read)?
        .with_guessed_format()
        .map_err(read)?
        .decode()
        .map_err(|source| EcuError::Decode {
            path: path.to_path_buf(),
            source,
        })
}

/// A camera image as the engine's u8 RGB, refusing any size but the model's.
fn read_rgb(path: &Path, height: usize, width: usize) -> Result<Vec<u8>, EcuError> {
    let img = decode(path)?;
    if (img.width() as usize, img.height() as usize) != (width, height) {
        return Err(EcuError::FrameSize {
            path: path.to_path_buf(),
            found: (img.width() as usize, img.height() as usize),
            expected: (width, height),
        });
    }
    Ok(match img {
        // 16-bit images take `ctadepth run`'s route (value / 65535, then round(255 v)), which
        // rounds a few values differently from `image`'s own 16-to-8-bit conversion.
        DynamicImage::ImageLuma16(_)
        | DynamicImage::ImageLumaA16(_)
        | DynamicImage::ImageRgb16(_)
        | DynamicImage::ImageRgba16(_) => img
            .to_rgb16()
            .into_raw()
            .into_iter()
            .map(|v| (255.0 * (f32::from(v) / 65535.0)).round().clamp(0.0, 255.0) as u8)
            .collect(),
        _ => img.to_rgb8().into_raw(),
    })
}

/// A KITTI-convention depth PNG (16-bit, metres · 256, 0 = none) as metres.
fn read_depth_png(path: &Path, height: usize, width: usize) -> Result<Vec<f32>, EcuError> {
    let img = decode(path)?;
    if (img.width() as usize, img.height() as usize) != (width, height) {
        return Err(EcuError::FrameSize {
            path: path.to_path_buf(),
            found: (img.width() as usize, img.height() as usize),
            expected: (width, height),
        });
    }
    Ok(img
        .to_luma16()
        .into_raw()
        .into_iter()
        .map(|v| f32::from(v) / 256.0)
        .collect())
}

/// `fx fy cx cy` from the first line of a simulator `calib.txt` that is neither empty nor a
/// `#` comment (the reader of `ctadepth eval`).
pub fn read_calib(path: &Path) -> Result<[f32; 4], EcuError> {
    let bad = |reason: String| EcuError::Calib {
        path: path.to_path_buf(),
        reason,
    };
    let text = std::fs::read_to_string(path).map_err(|e| {
        bad(format!(
            "cannot read it ({e}); --images wants a sequence's image folder with calib.txt beside it, e.g. \
             models/test-sequence/seq_0000/image"
        ))
    })?;
    let line = text
        .lines()
        .map(str::trim)
        .find(|l| !l.is_empty() && !l.starts_with('#'))
        .ok_or_else(|| bad("empty, expected one line 'fx fy cx cy'".into()))?;
    let values: Vec<f32> = line
        .split(|c: char| c.is_whitespace() || c == ',')
        .filter(|t| !t.is_empty())
        .map(|t| t.parse::<f32>().ok().filter(|v| v.is_finite()))
        .collect::<Option<_>>()
        .ok_or_else(|| bad(format!("'{line}' is not four finite numbers 'fx fy cx cy'")))?;
    let k: [f32; 4] = values
        .try_into()
        .map_err(|v: Vec<f32>| bad(format!("expected 4 numbers 'fx fy cx cy', found {}", v.len())))?;
    if !Intrinsics::from_array(k).is_usable() {
        return Err(bad(format!(
            "intrinsics {k:?} are unusable (not finite, or a focal length that is not positive)"
        )));
    }
    Ok(k)
}
