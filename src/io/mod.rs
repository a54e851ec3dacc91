//! File input and output for the `ctadepth` CLI.
//!
//! * [`load_frame`] turns an image (PNG/JPEG) or a float32 `.npy` into the
//!   network's input layout: float32 RGB in `[0, 1]`, CHW, at the network size.
//! * [`parse_intrinsics`] and [`parse_frame_arg`] parse command-line values.
//! * [`write_npy`] / [`read_npy`] move float32 arrays in and out of `.npy` files.
//! * [`write_depth_png`] renders a metric depth map as a colour-mapped PNG for
//!   people to look at.
//!
//! Every function reports bad input as an [`IoError`] whose message names the
//! file (or the argument) and what is wrong with it; none of them panics on bad
//! input.

use ctadepth_sim::colormap::{magma, FLOOR};
use std::path::{Path, PathBuf};

use image::imageops::FilterType;
use image::{DynamicImage, ImageBuffer, ImageReader, Pixel, Rgb, RgbImage};
use ndarray::{Array3, ArrayD, ArrayView, ArrayView2, Axis, Dimension, Ix3};
use ndarray_npy::{ReadNpyError, WriteNpyError, WriteNpyExt};

/// Everything that can go wrong in this module.
///
/// Each message names the file (or the command-line value) concerned and says
/// what is wrong with it, so it can be shown to the user as it is.
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    /// The file could not be opened or read.
    #[error("{}: cannot read file: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The underlying I/O error.
        source: std::io::Error,
    },

    /// The file (or its parent directory) could not be created or written.
    #[error("{}: cannot write file: {source}", path.display())]
    Write {
        /// The file or directory.
        path: PathBuf,
        /// The underlying I/O error.
        source: std::io::Error,
    },

    /// The `.npy` file holds another element type than float32.
    #[error(
        "{}: expected a float32 .npy array (dtype '<f4'), found dtype {found}",
        path.display()
    )]
    NpyDtype {
        /// The file.
        path: PathBuf,
        /// The file's type descriptor, as written in its header.
        found: String,
    },

    /// The `.npy` file is malformed (bad header, truncated data, ...).
    #[error("{}: not a valid .npy file: {source}", path.display())]
    NpyRead {
        /// The file.
        path: PathBuf,
        /// The underlying `ndarray-npy` error.
        source: ReadNpyError,
    },

    /// Writing the `.npy` file failed.
    #[error("{}: cannot write .npy file: {source}", path.display())]
    NpyWrite {
        /// The file.
        path: PathBuf,
        /// The underlying `ndarray-npy` error.
        source: WriteNpyError,
    },

    /// A `.npy` frame does not have the shape `(3, H, W)` / `(1, 3, H, W)` at
    /// the network size.
    #[error(
        "{}: frame array has shape {found:?}, expected {expected:?} (or [1, {}, {}, {}])",
        path.display(), expected[0], expected[1], expected[2]
    )]
    FrameShape {
        /// The file.
        path: PathBuf,
        /// The shape found in the file.
        found: Vec<usize>,
        /// The shape expected: `[3, net_h, net_w]`.
        expected: [usize; 3],
    },

    /// A `.npy` frame holds NaN or infinite values.
    #[error(
        "{}: frame array has {count} non-finite value(s); the first is {value} at [c, y, x] = {index:?}",
        path.display()
    )]
    NonFinite {
        /// The file.
        path: PathBuf,
        /// How many values are not finite.
        count: usize,
        /// The `[channel, row, column]` index of the first one.
        index: [usize; 3],
        /// The first non-finite value.
        value: f32,
    },

    /// The image could not be decoded (corrupt, or not a supported format).
    #[error(
        "{}: cannot decode image (supported: PNG, JPEG, or a float32 .npy): {source}",
        path.display()
    )]
    Decode {
        /// The file.
        path: PathBuf,
        /// The underlying `image` error.
        source: image::ImageError,
    },

    /// The PNG could not be encoded or written.
    #[error("{}: cannot write PNG: {source}", path.display())]
    Encode {
        /// The file.
        path: PathBuf,
        /// The underlying `image` error.
        source: image::ImageError,
    },

    /// The network size asked of [`load_frame`] is zero or too large.
    #[error(
        "{}: invalid network input size {width}x{height} (each side must be 1..={})",
        path.display(), u32::MAX
    )]
    NetSize {
        /// The file being loaded.
        path: PathBuf,
        /// The requested width.
        width: usize,
        /// The requested height.
        height: usize,
    },

    /// The depth map handed to [`write_depth_png`] is empty or too large.
    #[error(
        "{}: cannot write a depth PNG of {height}x{width} pixels (each side must be 1..={})",
        path.display(), u32::MAX
    )]
    DepthSize {
        /// The file to be written.
        path: PathBuf,
        /// Rows of the depth map.
        height: usize,
        /// Columns of the depth map.
        width: usize,
    },

    /// A camera-intrinsics argument is malformed.
    #[error("invalid intrinsics '{input}': {reason} (format: fx,fy,cx,cy, e.g. 518.8,519.5,325.6,253.7)")]
    Intrinsics {
        /// The argument as given.
        input: String,
        /// What is wrong with it.
        reason: String,
    },

    /// An output path given with a command-line flag cannot be written (checked before any work).
    #[error("{flag} {}: {reason}", path.display())]
    Output {
        /// The flag, e.g. `--out`.
        flag: &'static str,
        /// The path as given.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },

    /// A `--frame OFFSET=PATH` argument is malformed.
    #[error("invalid --frame argument '{input}': {reason} (format: OFFSET=PATH, e.g. -1=prev.png)")]
    FrameArg {
        /// The argument as given.
        input: String,
        /// What is wrong with it.
        reason: String,
    },
}

/// A frame as the network reads it: float32 RGB in `[0, 1]`, CHW, at the
/// network size.
#[derive(Debug, Clone)]
pub struct LoadedFrame {
    /// The pixels, shape `(3, net_h, net_w)`, channels in R, G, B order,
    /// standard (C) layout.
    pub chw: Array3<f32>,
    /// `(width, height)` of the frame as given, before any resizing: the
    /// decoded image size for images, `(net_w, net_h)` for `.npy` frames. The
    /// caller rescales camera intrinsics from this size to the network size.
    pub original_size: (u32, u32),
}

/// Loads a frame as the network reads it: float32 RGB in `[0, 1]`, CHW, at the
/// network size `net_w` x `net_h`.
///
/// * A path ending in `.npy` (any case) must hold a float32 array of shape
///   `(3, net_h, net_w)` or `(1, 3, net_h, net_w)` (C or Fortran order) with
///   only finite values; it is taken as it is, with no resizing or range check.
///   `original_size` is then `(net_w, net_h)`.
/// * Any other path is decoded with the `image` crate (PNG or JPEG, detected
///   from the contents, 8 or 16 bits per channel). Grey images are replicated
///   to three channels and an alpha channel is dropped (not composited), as
///   PIL's `convert("RGB")` does; JPEG EXIF orientation is not applied, as in
///   PIL. If the decoded size differs from the network size the image is
///   resized to `net_w` x `net_h` with [`FilterType::Lanczos3`] at its own bit
///   depth, which matches DRO's preprocessing (PIL `resize` with
///   `Image.ANTIALIAS`, i.e. Lanczos with the filter widened when
///   downscaling) up to rounding. Values are then divided by 255 (8-bit) or
///   65535 (16-bit). `original_size` is the decoded image size.
///
/// # Errors
///
/// [`IoError::NetSize`] for a zero network size, [`IoError::Read`] for a file
/// that cannot be read, [`IoError::Decode`] for an image that cannot be
/// decoded, and for `.npy` frames [`IoError::NpyDtype`], [`IoError::NpyRead`],
/// [`IoError::FrameShape`] or [`IoError::NonFinite`].
pub fn load_frame(path: &Path, net_w: usize, net_h: usize) -> Result<LoadedFrame, IoError> {
    let (w32, h32) = match (u32::try_from(net_w), u32::try_from(net_h)) {
        (Ok(w), Ok(h)) if w > 0 && h > 0 => (w, h),
        _ => {
            return Err(IoError::NetSize {
                path: path.to_path_buf(),
                width: net_w,
                height: net_h,
            })
        }
    };
    let is_npy = path.extension().is_some_and(|e| e.eq_ignore_ascii_case("npy"));
    if is_npy {
        load_npy_frame(path, net_w, net_h, (w32, h32))
    } else {
        load_image_frame(path, w32, h32)
    }
}

/// The `.npy` branch of [`load_frame`].
fn load_npy_frame(path: &Path, net_w: usize, net_h: usize, original_size: (u32, u32)) -> Result<LoadedFrame, IoError> {
    let arr = read_npy(path)?;
    let expected = [3, net_h, net_w];
    let shape = arr.shape().to_vec();
    let shape_ok = match shape.as_slice() {
        [3, h, w] => [*h, *w] == [net_h, net_w],
        [1, 3, h, w] => [*h, *w] == [net_h, net_w],
        _ => false,
    };
    if !shape_ok {
        return Err(IoError::FrameShape {
            path: path.to_path_buf(),
            found: shape,
            expected,
        });
    }
    let arr = if arr.ndim() == 4 {
        arr.index_axis_move(Axis(0), 0)
    } else {
        arr
    };
    let chw = arr.into_dimensionality::<Ix3>().expect("shape checked to be 3-D above");
    let chw = if chw.is_standard_layout() {
        chw
    } else {
        chw.as_standard_layout().into_owned()
    };

    let mut bad = chw.indexed_iter().filter(|(_, v)| !v.is_finite());
    if let Some(((c, y, x), &value)) = bad.next() {
        let count = 1 + bad.count();
        return Err(IoError::NonFinite {
            path: path.to_path_buf(),
            count,
            index: [c, y, x],
            value,
        });
    }
    Ok(LoadedFrame { chw, original_size })
}

/// The image branch of [`load_frame`].
fn load_image_frame(path: &Path, net_w: u32, net_h: u32) -> Result<LoadedFrame, IoError> {
    let read_err = |source| IoError::Read {
        path: path.to_path_buf(),
        source,
    };
    let img = ImageReader::open(path)
        .map_err(read_err)?
        .with_guessed_format()
        .map_err(read_err)?
        .decode()
        .map_err(|source| IoError::Decode {
            path: path.to_path_buf(),
            source,
        })?;
    let original_size = (img.width(), img.height());
    let chw = match img {
        DynamicImage::ImageLuma8(_)
        | DynamicImage::ImageLumaA8(_)
        | DynamicImage::ImageRgb8(_)
        | DynamicImage::ImageRgba8(_) => {
            let rgb = fit(img.to_rgb8(), net_w, net_h);
            rgb_to_chw(&rgb, |v: u8| f32::from(v) / 255.0)
        }
        DynamicImage::ImageLuma16(_)
        | DynamicImage::ImageLumaA16(_)
        | DynamicImage::ImageRgb16(_)
        | DynamicImage::ImageRgba16(_) => {
            let rgb = fit(img.to_rgb16(), net_w, net_h);
            rgb_to_chw(&rgb, |v: u16| f32::from(v) / 65535.0)
        }
        // Float images (not produced by the PNG/JPEG decoders enabled here) are
        // already in [0, 1]; clamp the resampling overshoot.
        _ => {
            let rgb = fit(img.to_rgb32f(), net_w, net_h);
            rgb_to_chw(&rgb, |v: f32| v.clamp(0.0, 1.0))
        }
    };
    Ok(LoadedFrame { chw, original_size })
}

/// Resizes `img` to `w` x `h` with Lanczos3 unless it already has that size.
fn fit<P>(img: ImageBuffer<P, Vec<P::Subpixel>>, w: u32, h: u32) -> ImageBuffer<P, Vec<P::Subpixel>>
where
    P: Pixel + 'static,
    P::Subpixel: 'static,
{
    if img.dimensions() == (w, h) {
        img
    } else {
        image::imageops::resize(&img, w, h, FilterType::Lanczos3)
    }
}

/// Converts an interleaved RGB buffer to a CHW float array with `scale`.
fn rgb_to_chw<T>(img: &ImageBuffer<Rgb<T>, Vec<T>>, scale: impl Fn(T) -> f32) -> Array3<f32>
where
    Rgb<T>: Pixel<Subpixel = T>,
    T: Copy,
{
    let (w, h) = (img.width() as usize, img.height() as usize);
    let mut chw = Array3::<f32>::zeros((3, h, w));
    for (x, y, px) in img.enumerate_pixels() {
        for c in 0..3 {
            chw[[c, y as usize, x as usize]] = scale(px.0[c]);
        }
    }
    chw
}

/// Parses `fx,fy,cx,cy` (four comma-separated finite floats, spaces allowed),
/// in pixels of the original image.
///
/// # Errors
///
/// [`IoError::Intrinsics`] when there are not exactly four values, or a value
/// is not a number or is NaN or infinite.
pub fn parse_intrinsics(s: &str) -> Result<[f32; 4], IoError> {
    const NAMES: [&str; 4] = ["fx", "fy", "cx", "cy"];
    let err = |reason: String| IoError::Intrinsics {
        input: s.to_string(),
        reason,
    };
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != 4 {
        return Err(err(format!("expected 4 comma-separated values, found {}", parts.len())));
    }
    let mut out = [0.0f32; 4];
    for (i, part) in parts.iter().enumerate() {
        let v: f32 = part
            .parse()
            .map_err(|_| err(format!("{} = '{part}' is not a number", NAMES[i])))?;
        if !v.is_finite() {
            return Err(err(format!("{} = '{part}' is not finite", NAMES[i])));
        }
        out[i] = v;
    }
    Ok(out)
}

/// Parses camera intrinsics as [`parse_intrinsics`] does and checks that they describe a camera:
/// both focal lengths positive, the principal point not negative (all in pixels of the frames as
/// given).
///
/// # Errors
///
/// [`IoError::Intrinsics`] for a malformed value (see [`parse_intrinsics`]), a zero or negative
/// focal length or a negative principal point.
pub fn parse_camera_intrinsics(s: &str) -> Result<[f32; 4], IoError> {
    const NAMES: [&str; 4] = ["fx", "fy", "cx", "cy"];
    let k = parse_intrinsics(s)?;
    for (i, &v) in k.iter().enumerate() {
        let bad = if i < 2 { v <= 0.0 } else { v < 0.0 };
        if bad {
            let what = if i < 2 {
                "focal length, must be positive"
            } else {
                "principal point, must not be negative"
            };
            return Err(IoError::Intrinsics {
                input: s.to_string(),
                reason: format!("{} = {v} ({what})", NAMES[i]),
            });
        }
    }
    Ok(k)
}

/// Parses a `--frame` argument `OFFSET=PATH`: OFFSET is a signed integer such
/// as `-1`, `0`, `+1` or `1` (surrounding spaces allowed), PATH is everything
/// after the first `=` and must not be empty.
///
/// # Errors
///
/// [`IoError::FrameArg`] when there is no `=`, the offset is empty or not an
/// integer, or the path is empty.
pub fn parse_frame_arg(s: &str) -> Result<(i32, PathBuf), IoError> {
    let err = |reason: &str| IoError::FrameArg {
        input: s.to_string(),
        reason: reason.to_string(),
    };
    let (offset, path) = s.split_once('=').ok_or_else(|| err("missing '='"))?;
    let offset = offset.trim();
    if offset.is_empty() {
        return Err(err("missing OFFSET before '='"));
    }
    let offset: i32 = offset
        .parse()
        .map_err(|_| err(&format!("OFFSET '{offset}' is not an integer")))?;
    if path.is_empty() {
        return Err(err("missing PATH after '='"));
    }
    Ok((offset, PathBuf::from(path)))
}

/// The files one command writes, so that a command that fails leaves no partial output behind.
///
/// [`Outputs::file`] checks an output path before any work is done and reserves a temporary file
/// beside it (same folder, so the final rename stays on one file system); the command writes into
/// that temporary file, and [`Outputs::commit`] renames every temporary file into place once all
/// of them are written. Dropping an `Outputs` that was not committed (an error on the way) removes
/// the temporary files and every folder it created. A destination that exists and is not a
/// regular file or folder (`/dev/null`, a FIFO) is written directly.
#[derive(Debug, Default)]
pub struct Outputs {
    /// `(temporary, destination)`; equal paths for direct writes.
    staged: Vec<(PathBuf, PathBuf)>,
    /// The folders created, outermost first.
    created: Vec<PathBuf>,
}

impl Outputs {
    /// No outputs yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Checks that `path`, given with `flag`, can be written and reserves it: `path` must not be a
    /// folder, and its folder must exist (or, with `create_dirs`, is created, with any missing
    /// parents). Returns the temporary file to write instead of `path` (created empty, which
    /// proves the folder writable).
    ///
    /// # Errors
    ///
    /// [`IoError::Output`] naming the flag, the path and what is wrong.
    pub fn file(&mut self, flag: &'static str, path: &Path, create_dirs: bool) -> Result<PathBuf, IoError> {
        let err = |reason: String| IoError::Output {
            flag,
            path: path.to_path_buf(),
            reason,
        };
        let Some(name) = path.file_name() else {
            return Err(err("not a file name".into()));
        };
        if self.staged.iter().any(|(_, dest)| dest == path) {
            return Err(err("is given for two outputs".into()));
        }
        match std::fs::metadata(path) {
            Ok(m) if m.is_dir() => return Err(err("is a folder, not a file".into())),
            Ok(m) if !m.is_file() => {
                // A device or FIFO: written directly, never renamed over or removed.
                self.staged.push((path.to_path_buf(), path.to_path_buf()));
                return Ok(path.to_path_buf());
            }
            _ => {}
        }
        let parent = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d,
            _ => Path::new("."),
        };
        if create_dirs {
            self.create_dir_all(flag, path, parent)?;
        } else {
            let missing = missing_dirs(parent).map_err(err)?;
            if !missing.is_empty() {
                return Err(err(format!("the folder {} does not exist", parent.display())));
            }
        }
        let mut tmp_name = std::ffi::OsString::from(".");
        tmp_name.push(name);
        tmp_name.push(format!(".{}.tmp", std::process::id()));
        let tmp = parent.join(tmp_name);
        std::fs::File::create(&tmp).map_err(|e| err(format!("cannot create a file in {}: {e}", parent.display())))?;
        self.staged.push((tmp.clone(), path.to_path_buf()));
        Ok(tmp)
    }

    /// Checks that the folder `dir`, given with `flag`, exists or can be created, and creates it.
    ///
    /// # Errors
    ///
    /// [`IoError::Output`] naming the flag, the path and what is wrong.
    pub fn dir(&mut self, flag: &'static str, dir: &Path) -> Result<(), IoError> {
        self.create_dir_all(flag, dir, dir)
    }

    /// Creates `dir` and its missing parents, remembering each folder created.
    fn create_dir_all(&mut self, flag: &'static str, given: &Path, dir: &Path) -> Result<(), IoError> {
        let err = |reason: String| IoError::Output {
            flag,
            path: given.to_path_buf(),
            reason,
        };
        for d in missing_dirs(dir).map_err(err)?.into_iter().rev() {
            std::fs::create_dir(&d).map_err(|e| err(format!("cannot create the folder {}: {e}", d.display())))?;
            self.created.push(d);
        }
        Ok(())
    }

    /// Renames every temporary file into place. On an error the files already renamed are
    /// removed again, as the rest are when `self` drops.
    ///
    /// # Errors
    ///
    /// [`IoError::Write`] naming the destination that could not be written.
    pub fn commit(mut self) -> Result<(), IoError> {
        let staged = std::mem::take(&mut self.staged);
        for (i, (tmp, dest)) in staged.iter().enumerate() {
            if tmp == dest {
                continue;
            }
            if let Err(source) = std::fs::rename(tmp, dest) {
                for (t, d) in &staged[..i] {
                    if t != d {
                        let _ = std::fs::remove_file(d);
                    }
                }
                self.staged = staged[i..].to_vec();
                return Err(IoError::Write {
                    path: dest.clone(),
                    source,
                });
            }
        }
        self.created.clear();
        Ok(())
    }
}

/// The folders of `dir` and its ancestors that do not exist, innermost first; an error (what is
/// wrong) when the nearest one that exists is not a folder or cannot be looked at.
fn missing_dirs(dir: &Path) -> Result<Vec<PathBuf>, String> {
    let mut missing = Vec::new();
    let mut at = dir;
    loop {
        match std::fs::metadata(at) {
            Ok(m) if m.is_dir() => return Ok(missing),
            Ok(_) => return Err(format!("{} is not a folder", at.display())),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::NotFound | std::io::ErrorKind::NotADirectory
                ) =>
            {
                missing.push(at.to_path_buf())
            }
            Err(e) => return Err(format!("cannot use the folder {}: {e}", at.display())),
        }
        match at.parent() {
            Some(p) if !p.as_os_str().is_empty() => at = p,
            // A relative path whose first component is missing: the working folder exists.
            _ => return Ok(missing),
        }
    }
}

impl Drop for Outputs {
    fn drop(&mut self) {
        for (tmp, dest) in &self.staged {
            if tmp != dest {
                let _ = std::fs::remove_file(tmp);
            }
        }
        // Innermost first; a folder that is not empty (something else wrote there) stays.
        for d in self.created.iter().rev() {
            let _ = std::fs::remove_dir(d);
        }
    }
}

/// Creates the parent directory of `path` if it has one that does not exist.
fn create_parent(path: &Path) -> Result<(), IoError> {
    match path.parent() {
        Some(dir) if !dir.as_os_str().is_empty() => std::fs::create_dir_all(dir).map_err(|source| IoError::Write {
            path: dir.to_path_buf(),
            source,
        }),
        _ => Ok(()),
    }
}

/// Writes an array as `.npy` (float32 little-endian `<f4`, C order whatever the
/// view's memory layout), creating parent directories. An existing file is
/// overwritten.
///
/// # Errors
///
/// [`IoError::Write`] when the directory or file cannot be created, and
/// [`IoError::NpyWrite`] when writing fails.
pub fn write_npy<D: Dimension>(path: &Path, a: &ArrayView<f32, D>) -> Result<(), IoError> {
    create_parent(path)?;
    let file = std::fs::File::create(path).map_err(|source| IoError::Write {
        path: path.to_path_buf(),
        source,
    })?;
    let mut writer = std::io::BufWriter::new(file);
    // `as_standard_layout` borrows when the view is already C-contiguous, so
    // the header always says `fortran_order: False`.
    a.as_standard_layout()
        .write_npy(&mut writer)
        .and_then(|()| std::io::Write::flush(&mut writer).map_err(WriteNpyError::from))
        .map_err(|source| match source {
            WriteNpyError::Io(source) => IoError::Write {
                path: path.to_path_buf(),
                source,
            },
            source => IoError::NpyWrite {
                path: path.to_path_buf(),
                source,
            },
        })
}

/// Reads a float32 `.npy` of any dimension (either byte order, C or Fortran
/// order).
///
/// # Errors
///
/// [`IoError::Read`] when the file cannot be read, [`IoError::NpyDtype`] when
/// it holds another element type (float64, integers, ...), and
/// [`IoError::NpyRead`] when it is not a valid `.npy` file.
pub fn read_npy(path: &Path) -> Result<ArrayD<f32>, IoError> {
    ndarray_npy::read_npy::<_, ArrayD<f32>>(path).map_err(|e| match e {
        ReadNpyError::Io(source) => IoError::Read {
            path: path.to_path_buf(),
            source,
        },
        ReadNpyError::WrongDescriptor(desc) => IoError::NpyDtype {
            path: path.to_path_buf(),
            found: desc.to_string(),
        },
        source => IoError::NpyRead {
            path: path.to_path_buf(),
            source,
        },
    })
}

/// The `p`-th quantile (`p` in `[0, 1]`) of sorted, non-empty `v`, with linear
/// interpolation between neighbours (NumPy's default method).
fn quantile_sorted(v: &[f64], p: f64) -> f64 {
    let pos = p * (v.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = (lo + 1).min(v.len() - 1);
    let f = pos - lo as f64;
    v[lo] + (v[hi] - v[lo]) * f
}

/// Writes a depth map (`H x W`, metres, `0` = invalid) as a colour-mapped RGB
/// PNG of `W x H` pixels for a person to look at, creating parent directories.
///
/// Pixels are coloured by inverse depth with the perceptual `magma` colormap:
/// near pixels are bright and warm (pale yellow), far ones dark (deep purple).
/// The colour range runs from the 2nd to the 98th percentile of the valid
/// pixels' inverse depths, so a few outliers do not wash out the picture;
/// values beyond it are clamped. The farthest colour is one step above magma's
/// black start so far pixels stay distinguishable from invalid ones. Pixels
/// that are not finite and positive (0, negative, NaN, infinite) are invalid
/// and drawn black. A map with no valid pixels comes out all black, and one
/// whose valid pixels all have the same depth comes out in magma's middle
/// colour.
///
/// # Errors
///
/// [`IoError::DepthSize`] for an empty map, [`IoError::Write`] when the
/// directory cannot be created, and [`IoError::Encode`] when the PNG cannot be
/// written.
pub fn write_depth_png(path: &Path, depth: &ArrayView2<f32>) -> Result<(), IoError> {
    write_depth_png_below(path, None, depth)
}

/// Rows of black between the camera image and the depth in [`write_depth_png_below`].
const CAMERA_GAP: u32 = 4;

/// As [`write_depth_png`], with `camera` (if given) on top, resized to the depth map's width
/// (its aspect kept) with a black gap below it: what the frame looked like beside its depth.
pub fn write_depth_png_below(path: &Path, camera: Option<&RgbImage>, depth: &ArrayView2<f32>) -> Result<(), IoError> {
    let (h, w) = depth.dim();
    let (w32, h32) = match (u32::try_from(w), u32::try_from(h)) {
        (Ok(w), Ok(h)) if w > 0 && h > 0 => (w, h),
        _ => {
            return Err(IoError::DepthSize {
                path: path.to_path_buf(),
                height: h,
                width: w,
            })
        }
    };

    // Inverse depth in f64: 1/d overflows f32 for denormal depths.
    let inv = |d: f32| (d.is_finite() && d > 0.0).then(|| 1.0 / f64::from(d));
    let mut valid: Vec<f64> = depth.iter().filter_map(|&d| inv(d)).collect();
    valid.sort_unstable_by(f64::total_cmp);
    let range = if valid.is_empty() {
        None
    } else {
        Some((quantile_sorted(&valid, 0.02), quantile_sorted(&valid, 0.98)))
    };

    let mut img = RgbImage::new(w32, h32);
    if let Some((lo, hi)) = range {
        let span = hi - lo;
        for ((y, x), &d) in depth.indexed_iter() {
            if let Some(v) = inv(d) {
                let t = if span > 0.0 && span.is_finite() {
                    ((v - lo) / span).clamp(0.0, 1.0)
                } else {
                    0.5
                };
                let rgb = magma(FLOOR + (1.0 - FLOOR) * t);
                img.put_pixel(x as u32, y as u32, Rgb(rgb));
            }
        }
    }

    if let Some(cam) = camera.filter(|c| c.width() > 0 && c.height() > 0) {
        let ch = (u64::from(cam.height()) * u64::from(w32) / u64::from(cam.width())).max(1) as u32;
        let top = image::imageops::resize(cam, w32, ch, FilterType::Triangle);
        let mut both = RgbImage::new(w32, ch + CAMERA_GAP + h32);
        image::imageops::replace(&mut both, &top, 0, 0);
        image::imageops::replace(&mut both, &img, 0, i64::from(ch + CAMERA_GAP));
        img = both;
    }
    create_parent(path)?;
    img.save_with_format(path, image::ImageFormat::Png)
        .map_err(|source| IoError::Encode {
            path: path.to_path_buf(),
            source,
        })
}

#[cfg(test)]
mod tests;
