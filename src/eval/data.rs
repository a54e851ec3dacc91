//! The two dataset layouts `ctadepth eval` reads (`docs/dataset.md`): the simulator's
//! KITTI-like layout and KITTI raw with the improved ground truth.
//!
//! [`open`] reads a split file and lists its [`Sample`]s with every file path they need, checking
//! that the files exist; [`read_intrinsics`], [`read_depth_png`] and [`read_mask_png`] load the
//! per-sample data (frames are loaded with [`crate::io::load_frame`]). Every error names the file
//! (and the split line) concerned.
//!
//! * Simulator: a missing file is an error (the generator guarantees every listed sample has its
//!   neighbours, ground truth and mask); a sample whose model offsets reach before the sequence
//!   start is skipped and reported (the generator's splits start at frame 2, for offsets down to
//!   -2; a causal model that reads frame -3 skips those first references).
//! * KITTI raw: a sample whose ground-truth PNG, an image it needs (the reference or a neighbour,
//!   e.g. at a sequence start) or its calibration is missing is skipped and reported, because the
//!   Eigen split lists 697 frames of which only 652 have the improved ground truth.

use ctadepth_runtime::Intrinsics;
use image::{DynamicImage, ImageReader};
use ndarray::Array2;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Everything that can go wrong reading a dataset; each message names the file.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// The file could not be opened or read.
    #[error("{}: cannot read file: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The underlying I/O error.
        source: std::io::Error,
    },
    /// A line of a text file (split, calibration) is malformed.
    #[error("{}:{line}: {reason}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// An image could not be decoded.
    #[error("{}: cannot decode image: {source}", path.display())]
    Decode {
        /// The file.
        path: PathBuf,
        /// The underlying `image` error.
        source: image::ImageError,
    },
    /// A file has the wrong contents (pixel format, missing entry, unusable values).
    #[error("{}: {reason}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A file a sample needs does not exist.
    #[error("{}: file not found ({reason})", path.display())]
    Missing {
        /// The file.
        path: PathBuf,
        /// Which sample needs it, for what.
        reason: String,
    },
    /// The dataset directory matches neither layout.
    #[error("{}: {reason}", root.display())]
    Layout {
        /// The dataset root.
        root: PathBuf,
        /// What was looked for.
        reason: String,
    },
}

/// Which layout the dataset directory has.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Layout {
    /// `ctadepth-sim dataset` output: `DIR/<sequence>/{calib.txt, image, depth, mask}`.
    Sim,
    /// KITTI raw: `ROOT/<date>/calib_cam_to_cam.txt`, `ROOT/<date>/<drive>/image_02/data`, improved
    /// ground truth in `ROOT/<date>/<drive>/proj_depth/groundtruth/image_02`.
    Kitti,
}

impl Layout {
    /// The name used in the report.
    pub fn name(self) -> &'static str {
        match self {
            Layout::Sim => "sim",
            Layout::Kitti => "kitti",
        }
    }
}

/// Where a sample's intrinsics come from.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub enum Calib {
    /// A simulator `calib.txt`: one line `fx fy cx cy`.
    Sim(PathBuf),
    /// A KITTI `calib_cam_to_cam.txt`, read at its `P_rect_<camera>` line.
    Kitti {
        /// The file.
        path: PathBuf,
        /// `"02"` (left colour camera) or `"03"` (right).
        camera: &'static str,
    },
}

impl Calib {
    /// The file.
    pub fn path(&self) -> &Path {
        match self {
            Calib::Sim(p) | Calib::Kitti { path: p, .. } => p,
        }
    }
}

/// One evaluable split line with every path it needs.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Sample {
    /// A readable identifier, e.g. `seq_0000/000012` or
    /// `2011_09_26/2011_09_26_drive_0002_sync/0000000069/l`.
    pub name: String,
    /// 1-based line of the split file.
    pub line: usize,
    /// The images by frame offset (0 = reference).
    pub frames: BTreeMap<i32, PathBuf>,
    /// The ground-truth depth PNG (16-bit, depth·256, 0 = invalid).
    pub depth: PathBuf,
    /// The dynamic mask PNG (8-bit, 255 = dynamic); `None` for KITTI.
    pub mask: Option<PathBuf>,
    /// The intrinsics' source.
    pub calib: Calib,
}

impl Sample {
    /// [`Sample::name`] as a file stem: `/` and spaces become `_`.
    pub fn file_stem(&self) -> String {
        self.name
            .chars()
            .map(|c| {
                if c == '/' || c == '\\' || c.is_whitespace() {
                    '_'
                } else {
                    c
                }
            })
            .collect()
    }
}

/// A split line that was left out, and why.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Skipped {
    /// 1-based line of the split file.
    pub line: usize,
    /// The sample's name.
    pub sample: String,
    /// Why it was skipped.
    pub reason: String,
}

/// A split of a dataset, ready to evaluate.
#[derive(Clone, Debug)]
pub struct Dataset {
    /// The dataset root.
    pub root: PathBuf,
    /// Its layout.
    pub layout: Layout,
    /// The split file read.
    pub split_file: PathBuf,
    /// The samples, in split order.
    pub samples: Vec<Sample>,
    /// Lines left out: KITTI samples without all their files, simulator samples whose offsets
    /// reach before their sequence's start.
    pub skipped: Vec<Skipped>,
}

/// The split file `split` names: `train`, `val` or `test` are the simulator's
/// `root/splits/<name>.txt`; anything else is a path (e.g. an Eigen split file).
pub fn split_path(root: &Path, split: &str) -> PathBuf {
    match split {
        "train" | "val" | "test" => root.join("splits").join(format!("{split}.txt")),
        path => PathBuf::from(path),
    }
}

fn read_text(path: &Path) -> Result<String, DataError> {
    std::fs::read_to_string(path).map_err(|source| DataError::Read {
        path: path.to_path_buf(),
        source,
    })
}

/// The non-empty, non-comment (`#`) lines of a text, with their 1-based numbers.
fn content_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'))
}

/// Tells the layout of `root` from its contents and the first split line: a `dataset.json`, or a
/// `<sequence>/calib.txt` for the line's first field, means the simulator layout; a
/// `<date>/calib_cam_to_cam.txt` for the line's first path component means KITTI raw.
pub fn detect_layout(root: &Path, first_line: &str) -> Result<Layout, DataError> {
    if root.join("dataset.json").is_file() {
        return Ok(Layout::Sim);
    }
    let first = first_line.split_whitespace().next().unwrap_or("");
    let date = first.split('/').next().unwrap_or("");
    if !date.is_empty() && root.join(date).join("calib_cam_to_cam.txt").is_file() {
        return Ok(Layout::Kitti);
    }
    if !first.is_empty() && root.join(first).join("calib.txt").is_file() {
        return Ok(Layout::Sim);
    }
    if !root.is_dir() {
        return Err(DataError::Layout {
            root: root.to_path_buf(),
            reason: "the dataset directory does not exist".into(),
        });
    }
    Err(DataError::Layout {
        root: root.to_path_buf(),
        reason: format!(
            "cannot tell the dataset layout: no dataset.json or {first}/calib.txt (simulator layout), \
             and no {date}/calib_cam_to_cam.txt (KITTI raw) for the first split line '{first_line}'"
        ),
    })
}

/// Reads the split `split` of the dataset at `root` and lists its samples, each with the images
/// of `offsets` (which must include 0, the reference).
///
/// # Errors
///
/// [`DataError::Read`] for an unreadable split file, [`DataError::Format`] for an empty one,
/// [`DataError::Layout`] when the layout cannot be told, [`DataError::Parse`] for a malformed
/// line, [`DataError::Missing`] for a missing simulator file, and [`DataError::Format`] when no
/// KITTI sample has all its files.
pub fn open(root: &Path, split: &str, offsets: &[i32]) -> Result<Dataset, DataError> {
    let split_file = split_path(root, split);
    let text = read_text(&split_file)?;
    let lines: Vec<(usize, &str)> = content_lines(&text).collect();
    let Some(&(_, first)) = lines.first() else {
        return Err(DataError::Format {
            path: split_file,
            reason: "the split file lists no samples".into(),
        });
    };
    let layout = detect_layout(root, first)?;
    let mut samples = Vec::with_capacity(lines.len());
    let mut skipped = Vec::new();
    for &(line, text) in &lines {
        match layout {
            Layout::Sim => match sim_sample(root, &split_file, line, text, offsets)? {
                Ok(s) => samples.push(s),
                Err(s) => skipped.push(s),
            },
            Layout::Kitti => match kitti_sample(root, &split_file, line, text, offsets)? {
                Ok(s) => samples.push(s),
                Err(s) => skipped.push(s),
            },
        }
    }
    if samples.is_empty() {
        let first = skipped
            .first()
            .map_or_else(String::new, |s| format!(" (line {}: {})", s.line, s.reason));
        return Err(DataError::Format {
            path: split_file,
            reason: format!("none of the {} samples has all its files{first}", lines.len()),
        });
    }
    Ok(Dataset {
        root: root.to_path_buf(),
        layout,
        split_file,
        samples,
        skipped,
    })
}

fn require(path: PathBuf, what: impl FnOnce() -> String) -> Result<PathBuf, DataError> {
    if path.is_file() {
        Ok(path)
    } else {
        Err(DataError::Missing { path, reason: what() })
    }
}

/// A frame index plus an offset, or `None` before the sequence start.
fn shifted(index: u64, offset: i32) -> Option<u64> {
    index.checked_add_signed(i64::from(offset))
}

/// One simulator split line. The outer error is a malformed line or a missing file; the inner
/// `Err` a sample skipped because an offset reaches before the sequence start.
fn sim_sample(
    root: &Path,
    split: &Path,
    line: usize,
    text: &str,
    offsets: &[i32],
) -> Result<Result<Sample, Skipped>, DataError> {
    let parse_err = |reason: String| DataError::Parse {
        path: split.to_path_buf(),
        line,
        reason,
    };
    let fields: Vec<&str> = text.split_whitespace().collect();
    let [seq, index] = fields.as_slice() else {
        return Err(parse_err(format!(
            "expected '<sequence> <frame index>', found '{text}'"
        )));
    };
    let index: u64 = index
        .parse()
        .map_err(|_| parse_err(format!("frame index '{index}' is not a non-negative integer")))?;
    let name = format!("{seq}/{index:06}");
    let dir = root.join(seq);
    let mut frames = BTreeMap::new();
    for &o in offsets {
        let Some(i) = shifted(index, o) else {
            return Ok(Err(Skipped {
                line,
                sample: name,
                reason: format!("frame {o:+} is before the sequence start"),
            }));
        };
        let path = require(dir.join("image").join(format!("{i:06}.png")), || {
            format!("image of frame {o:+} of sample {name}, split line {line}")
        })?;
        frames.insert(o, path);
    }
    let depth = require(dir.join("depth").join(format!("{index:06}.png")), || {
        format!("ground-truth depth of sample {name}, split line {line}")
    })?;
    let mask = require(dir.join("mask").join(format!("{index:06}.png")), || {
        format!("dynamic mask of sample {name}, split line {line}")
    })?;
    let calib = require(dir.join("calib.txt"), || {
        format!("intrinsics of sequence {seq}, split line {line}")
    })?;
    Ok(Ok(Sample {
        name,
        line,
        frames,
        depth,
        mask: Some(mask),
        calib: Calib::Sim(calib),
    }))
}

/// A KITTI image path, `.png` or (as some preprocessed copies store them) `.jpg`.
fn kitti_image(dir: &Path, stem: &str) -> Option<PathBuf> {
    ["png", "jpg"]
        .iter()
        .map(|ext| dir.join(format!("{stem}.{ext}")))
        .find(|p| p.is_file())
}

/// One Eigen split line. The outer error is a malformed line; the inner `Err` a sample skipped
/// for a missing file.
fn kitti_sample(
    root: &Path,
    split: &Path,
    line: usize,
    text: &str,
    offsets: &[i32],
) -> Result<Result<Sample, Skipped>, DataError> {
    let parse_err = |reason: String| DataError::Parse {
        path: split.to_path_buf(),
        line,
        reason,
    };
    let fields: Vec<&str> = text.split_whitespace().collect();
    let (drive, frame, side) = match fields.as_slice() {
        [d, f] => (*d, *f, "l"),
        [d, f, s] => (*d, *f, *s),
        _ => {
            return Err(parse_err(format!(
                "expected '<date>/<drive> <frame> [l|r]', found '{text}'"
            )))
        }
    };
    let camera = match side {
        "l" => "02",
        "r" => "03",
        other => return Err(parse_err(format!("side '{other}' is neither 'l' nor 'r'"))),
    };
    let Some((date, _)) = drive.split_once('/') else {
        return Err(parse_err(format!("'{drive}' is not '<date>/<drive>'")));
    };
    let index: u64 = frame
        .parse()
        .map_err(|_| parse_err(format!("frame '{frame}' is not a non-negative integer")))?;
    let width = frame.len();
    let name = format!("{drive}/{frame}/{side}");
    let skip = |reason: String| {
        Ok(Err(Skipped {
            line,
            sample: name.clone(),
            reason,
        }))
    };
    let drive_dir = root.join(drive);
    let image_dir = drive_dir.join(format!("image_{camera}")).join("data");
    let depth = drive_dir
        .join("proj_depth/groundtruth")
        .join(format!("image_{camera}"))
        .join(format!("{frame}.png"));
    if !depth.is_file() {
        return skip(format!("no improved ground truth {}", depth.display()));
    }
    let calib = root.join(date).join("calib_cam_to_cam.txt");
    if !calib.is_file() {
        return skip(format!("no calibration {}", calib.display()));
    }
    let mut frames = BTreeMap::new();
    for &o in offsets {
        let Some(i) = shifted(index, o) else {
            return skip(format!("frame {o:+} is before the sequence start"));
        };
        let stem = format!("{i:0width$}");
        match kitti_image(&image_dir, &stem) {
            Some(p) => {
                frames.insert(o, p);
            }
            None => {
                return skip(format!(
                    "no image for frame {o:+}: {}",
                    image_dir.join(format!("{stem}.png")).display()
                ))
            }
        }
    }
    Ok(Ok(Sample {
        name,
        line,
        frames,
        depth,
        mask: None,
        calib: Calib::Kitti { path: calib, camera },
    }))
}

fn parse_numbers(path: &Path, line: usize, s: &str) -> Result<Vec<f32>, DataError> {
    s.split(|c: char| c.is_whitespace() || c == ',')
        .filter(|t| !t.is_empty())
        .map(|t| {
            t.parse::<f32>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| DataError::Parse {
                    path: path.to_path_buf(),
                    line,
                    reason: format!("'{t}' is not a finite number"),
                })
        })
        .collect()
}

/// The intrinsics in pixels of the stored images: `fx fy cx cy` from a simulator `calib.txt`, or
/// from `P_rect_02`/`P_rect_03` of a KITTI `calib_cam_to_cam.txt` (`P = [fx 0 cx tx; 0 fy cy ty;
/// 0 0 1 tz]`).
///
/// # Errors
///
/// [`DataError::Read`], [`DataError::Parse`] for malformed numbers, and [`DataError::Format`]
/// for a missing line, a wrong count or unusable values (a focal length that is not positive).
pub fn read_intrinsics(calib: &Calib) -> Result<Intrinsics, DataError> {
    let path = calib.path();
    let text = read_text(path)?;
    let format_err = |reason: String| DataError::Format {
        path: path.to_path_buf(),
        reason,
    };
    let k = match calib {
        Calib::Sim(_) => {
            let Some((line, l)) = content_lines(&text).next() else {
                return Err(format_err("empty calibration, expected one line 'fx fy cx cy'".into()));
            };
            let v = parse_numbers(path, line, l)?;
            let [fx, fy, cx, cy] = v.as_slice() else {
                return Err(DataError::Parse {
                    path: path.to_path_buf(),
                    line,
                    reason: format!("expected 4 numbers 'fx fy cx cy', found {}", v.len()),
                });
            };
            Intrinsics::from_array([*fx, *fy, *cx, *cy])
        }
        Calib::Kitti { camera, .. } => {
            let key = format!("P_rect_{camera}:");
            let Some((line, rest)) = content_lines(&text).find_map(|(n, l)| l.strip_prefix(&key).map(|r| (n, r)))
            else {
                return Err(format_err(format!("no '{key}' line")));
            };
            let v = parse_numbers(path, line, rest)?;
            if v.len() != 12 {
                return Err(DataError::Parse {
                    path: path.to_path_buf(),
                    line,
                    reason: format!("{key} has {} numbers, expected 12 (a 3x4 matrix)", v.len()),
                });
            }
            Intrinsics::from_array([v[0], v[5], v[2], v[6]])
        }
    };
    if !k.is_usable() {
        return Err(format_err(format!(
            "intrinsics {:?} are unusable (focal lengths must be non-zero)",
            k.to_array()
        )));
    }
    Ok(k)
}

fn decode(path: &Path) -> Result<DynamicImage, DataError> {
    let read_err = |source| DataError::Read {
        path: path.to_path_buf(),
        source,
    };
    ImageReader::open(path)
        .map_err(read_err)?
        .with_guessed_format()
        .map_err(read_err)?
        .decode()
        .map_err(|source| DataError::Decode {
            path: path.to_path_buf(),
            source,
        })
}

/// A ground-truth depth PNG as metres (`H x W`): 16-bit grey, value / 256, 0 = invalid (KITTI
/// convention).
///
/// # Errors
///
/// [`DataError::Read`], [`DataError::Decode`], and [`DataError::Format`] for another pixel
/// format than 16-bit grey.
pub fn read_depth_png(path: &Path) -> Result<Array2<f32>, DataError> {
    match decode(path)? {
        DynamicImage::ImageLuma16(img) => {
            let (w, h) = img.dimensions();
            Ok(Array2::from_shape_fn((h as usize, w as usize), |(y, x)| {
                f32::from(img.get_pixel(x as u32, y as u32).0[0]) / 256.0
            }))
        }
        other => Err(DataError::Format {
            path: path.to_path_buf(),
            reason: format!(
                "a depth PNG must be 16-bit grey (metres x 256), found {:?}",
                other.color()
            ),
        }),
    }
}

/// A dynamic-mask PNG (`H x W`): 8-bit grey, 255 = dynamic, 0 = static.
///
/// # Errors
///
/// [`DataError::Read`], [`DataError::Decode`], and [`DataError::Format`] for another pixel
/// format than 8-bit grey.
pub fn read_mask_png(path: &Path) -> Result<Array2<u8>, DataError> {
    match decode(path)? {
        DynamicImage::ImageLuma8(img) => {
            let (w, h) = img.dimensions();
            Ok(Array2::from_shape_fn((h as usize, w as usize), |(y, x)| {
                img.get_pixel(x as u32, y as u32).0[0]
            }))
        }
        other => Err(DataError::Format {
            path: path.to_path_buf(),
            reason: format!(
                "a dynamic mask PNG must be 8-bit grey (255 = dynamic), found {:?}",
                other.color()
            ),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{GrayImage, ImageBuffer, Luma, RgbImage};
    use std::fs;

    const OFFSETS: [i32; 4] = [0, -1, 1, -2];

    fn write_rgb(path: &Path, w: u32, h: u32) {
        fs::create_dir_all(path.parent().unwrap()).unwrap();
        RgbImage::from_fn(w, h, |x, y| image::Rgb([x as u8, y as u8, 7]))
            .save(path)
            .unwrap();
    }

    fn write_depth(path: &Path, w: u32, h: u32, f: impl Fn(u32, u32) -> u16) {
        fs::create_dir_all(path.parent().unwrap()).unwrap();
        ImageBuffer::<Luma<u16>, Vec<u16>>::from_fn(w, h, |x, y| Luma([f(x, y)]))
            .save(path)
            .unwrap();
    }

    fn write_mask(path: &Path, w: u32, h: u32) {
        fs::create_dir_all(path.parent().unwrap()).unwrap();
        GrayImage::from_fn(w, h, |x, _| Luma([if x >= w / 2 { 255 } else { 0 }]))
            .save(path)
            .unwrap();
    }

    /// A simulator dataset: one sequence of 6 frames, 8x4 pixels, test split frames 2 and 3.
    fn sim_dataset(root: &Path) {
        fs::create_dir_all(root.join("splits")).unwrap();
        fs::write(root.join("dataset.json"), r#"{"generator": "test", "sequences": 1}"#).unwrap();
        fs::write(root.join("splits/test.txt"), "seq_0000 2\n\n# comment\nseq_0000 3\n").unwrap();
        fs::write(root.join("splits/train.txt"), "seq_0000 1\n").unwrap();
        let seq = root.join("seq_0000");
        fs::create_dir_all(&seq).unwrap();
        fs::write(seq.join("calib.txt"), "10.5 11 4 2\n").unwrap();
        let pose = "1 0 0 0 0 1 0 0 0 0 1 0\n".repeat(6);
        fs::write(seq.join("poses.txt"), pose).unwrap();
        for i in 0..6 {
            write_rgb(&seq.join(format!("image/{i:06}.png")), 8, 4);
            write_depth(&seq.join(format!("depth/{i:06}.png")), 8, 4, |x, y| {
                (256 * (x + y)) as u16
            });
            write_mask(&seq.join(format!("mask/{i:06}.png")), 8, 4);
        }
    }

    const P_RECT: &str = "P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 \
                          7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 \
                          2.745884e-03";

    /// A KITTI raw tree: one drive with frames 0..=5 (8x4), improved GT for frames 1, 2 and 4.
    fn kitti_dataset(root: &Path) -> PathBuf {
        let date = root.join("2011_09_26");
        fs::create_dir_all(&date).unwrap();
        fs::write(
            date.join("calib_cam_to_cam.txt"),
            format!("calib_time: 09-Jan-2012 13:57:47\nS_rect_02: 1.242000e+03 3.750000e+02\n{P_RECT}\n"),
        )
        .unwrap();
        let drive = date.join("2011_09_26_drive_0002_sync");
        for i in 0..6 {
            write_rgb(&drive.join(format!("image_02/data/{i:010}.png")), 8, 4);
        }
        for i in [1, 2, 4] {
            write_depth(
                &drive.join(format!("proj_depth/groundtruth/image_02/{i:010}.png")),
                8,
                4,
                |x, _| if x == 0 { 0 } else { 2560 },
            );
        }
        let split = root.join("eigen_test_files.txt");
        fs::write(
            &split,
            "2011_09_26/2011_09_26_drive_0002_sync 0000000002 l\n\
             2011_09_26/2011_09_26_drive_0002_sync 0000000003 l\n\
             2011_09_26/2011_09_26_drive_0002_sync 0000000001 l\n\
             2011_09_26/2011_09_26_drive_0002_sync 0000000004 l\n",
        )
        .unwrap();
        split
    }

    #[test]
    fn sim_layout_lists_samples_and_reads_them() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path();
        sim_dataset(root);
        let ds = open(root, "test", &OFFSETS).unwrap();
        assert_eq!(ds.layout, Layout::Sim);
        assert_eq!(ds.split_file, root.join("splits/test.txt"));
        assert!(ds.skipped.is_empty());
        assert_eq!(ds.samples.len(), 2);
        let s = &ds.samples[0];
        assert_eq!(s.name, "seq_0000/000002");
        assert_eq!(s.file_stem(), "seq_0000_000002");
        assert_eq!(s.line, 1);
        assert_eq!(ds.samples[1].line, 4);
        assert_eq!(s.frames.keys().copied().collect::<Vec<_>>(), vec![-2, -1, 0, 1]);
        assert_eq!(s.frames[&-2], root.join("seq_0000/image/000000.png"));
        assert_eq!(s.frames[&1], root.join("seq_0000/image/000003.png"));
        assert_eq!(s.depth, root.join("seq_0000/depth/000002.png"));
        assert_eq!(s.mask.as_deref(), Some(root.join("seq_0000/mask/000002.png").as_path()));

        let k = read_intrinsics(&s.calib).unwrap();
        assert_eq!(k.to_array(), [10.5, 11.0, 4.0, 2.0]);
        let d = read_depth_png(&s.depth).unwrap();
        assert_eq!(d.dim(), (4, 8));
        assert_eq!(d[[0, 0]], 0.0);
        assert_eq!(d[[3, 7]], 10.0);
        let m = read_mask_png(s.mask.as_ref().unwrap()).unwrap();
        assert_eq!(m.dim(), (4, 8));
        assert_eq!((m[[0, 3]], m[[0, 4]]), (0, 255));
        let frame = crate::io::load_frame(&s.frames[&0], 8, 4).unwrap();
        assert_eq!(frame.original_size, (8, 4));
    }

    #[test]
    fn sim_layout_errors_name_the_file() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path();
        sim_dataset(root);
        // Frame 1 needs offset -2, before the sequence start: skipped, and with nothing else in
        // the split, an error that says why.
        let e = open(root, "train", &OFFSETS).unwrap_err().to_string();
        assert!(
            e.contains("train.txt") && e.contains("line 1") && e.contains("-2"),
            "{e}"
        );
        // Beside samples that have their frames, it is skipped and reported.
        fs::write(
            root.join("splits/mixed.txt"),
            "seq_0000 1
seq_0000 2
",
        )
        .unwrap();
        let mixed = root.join("splits/mixed.txt");
        let ds = open(root, mixed.to_str().unwrap(), &OFFSETS).unwrap();
        assert_eq!(ds.samples.len(), 1);
        assert_eq!(ds.skipped.len(), 1);
        assert_eq!(
            (ds.skipped[0].line, ds.skipped[0].sample.as_str()),
            (1, "seq_0000/000001")
        );
        assert!(ds.skipped[0].reason.contains("-2"), "{:?}", ds.skipped);
        // A missing split file.
        let e = open(root, "val", &OFFSETS).unwrap_err().to_string();
        assert!(e.contains("val.txt") && e.contains("cannot read"), "{e}");
        // A missing neighbour image.
        fs::remove_file(root.join("seq_0000/image/000004.png")).unwrap();
        let e = open(root, "test", &[0, 1]).unwrap_err().to_string();
        assert!(
            e.contains("000004.png") && e.contains("not found") && e.contains("line 4"),
            "{e}"
        );
        // A malformed line.
        fs::write(root.join("splits/bad.txt"), "seq_0000 two\n").unwrap();
        let bad = root.join("splits/bad.txt");
        let e = open(root, bad.to_str().unwrap(), &OFFSETS).unwrap_err().to_string();
        assert!(e.contains("bad.txt:1") && e.contains("'two'"), "{e}");
        // Bad calibration and pixel formats.
        let calib = root.join("seq_0000/calib.txt");
        fs::write(&calib, "1 2 3\n").unwrap();
        let e = read_intrinsics(&Calib::Sim(calib.clone())).unwrap_err().to_string();
        assert!(e.contains("calib.txt:1") && e.contains("4 numbers"), "{e}");
        fs::write(&calib, "0 2 3 4\n").unwrap();
        assert!(read_intrinsics(&Calib::Sim(calib)).is_err());
        let rgb = root.join("seq_0000/image/000000.png");
        let e = read_depth_png(&rgb).unwrap_err().to_string();
        assert!(e.contains("000000.png") && e.contains("16-bit"), "{e}");
        let e = read_mask_png(&rgb).unwrap_err().to_string();
        assert!(e.contains("8-bit"), "{e}");
        let junk = root.join("junk.png");
        fs::write(&junk, b"not a png").unwrap();
        assert!(read_depth_png(&junk).unwrap_err().to_string().contains("junk.png"));
        // An empty split.
        fs::write(root.join("splits/empty.txt"), "\n# nothing\n").unwrap();
        let e = open(root, root.join("splits/empty.txt").to_str().unwrap(), &OFFSETS)
            .unwrap_err()
            .to_string();
        assert!(e.contains("no samples"), "{e}");
    }

    #[test]
    fn kitti_layout_lists_samples_and_skips_incomplete_ones() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path();
        let split = kitti_dataset(root);
        let ds = open(root, split.to_str().unwrap(), &OFFSETS).unwrap();
        assert_eq!(ds.layout, Layout::Kitti);
        // Frame 2 is complete; 3 has no GT; 1 has no frame -2; 4 is complete.
        let names: Vec<&str> = ds.samples.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "2011_09_26/2011_09_26_drive_0002_sync/0000000002/l",
                "2011_09_26/2011_09_26_drive_0002_sync/0000000004/l"
            ]
        );
        assert_eq!(ds.skipped.len(), 2);
        assert_eq!(ds.skipped[0].line, 2);
        assert!(ds.skipped[0].reason.contains("ground truth"), "{:?}", ds.skipped);
        assert_eq!(ds.skipped[1].line, 3);
        assert!(ds.skipped[1].reason.contains("-2"), "{:?}", ds.skipped);

        let s = &ds.samples[0];
        let drive = root.join("2011_09_26/2011_09_26_drive_0002_sync");
        assert_eq!(s.frames[&0], drive.join("image_02/data/0000000002.png"));
        assert_eq!(s.frames[&-2], drive.join("image_02/data/0000000000.png"));
        assert_eq!(s.depth, drive.join("proj_depth/groundtruth/image_02/0000000002.png"));
        assert_eq!(s.mask, None);
        let k = read_intrinsics(&s.calib).unwrap();
        assert_eq!(k.to_array(), [721.5377, 721.5377, 609.5593, 172.854]);
        let d = read_depth_png(&s.depth).unwrap();
        assert_eq!((d[[0, 0]], d[[1, 1]]), (0.0, 10.0));
    }

    #[test]
    fn kitti_layout_errors() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path();
        let split = kitti_dataset(root);
        // The right camera: no P_rect_03 line.
        let calib = Calib::Kitti {
            path: root.join("2011_09_26/calib_cam_to_cam.txt"),
            camera: "03",
        };
        let e = read_intrinsics(&calib).unwrap_err().to_string();
        assert!(e.contains("calib_cam_to_cam.txt") && e.contains("P_rect_03"), "{e}");
        // A bad side.
        fs::write(&split, "2011_09_26/2011_09_26_drive_0002_sync 0000000002 x\n").unwrap();
        let e = open(root, split.to_str().unwrap(), &OFFSETS).unwrap_err().to_string();
        assert!(e.contains("eigen_test_files.txt:1") && e.contains("'x'"), "{e}");
        // Nothing evaluable.
        fs::write(&split, "2011_09_26/2011_09_26_drive_0002_sync 0000000003 l\n").unwrap();
        let e = open(root, split.to_str().unwrap(), &OFFSETS).unwrap_err().to_string();
        assert!(e.contains("none of the 1 samples"), "{e}");
        // A root of neither layout.
        let other = tempfile::tempdir().unwrap();
        let e = open(other.path(), split.to_str().unwrap(), &OFFSETS)
            .unwrap_err()
            .to_string();
        assert!(e.contains("cannot tell the dataset layout"), "{e}");
    }
}
