//! The frames of a command line (`--frame OFFSET=PATH`, `--intrinsics`), loaded at the network
//! size and checked against the offsets a model or blob reads.

use crate::io;
use anyhow::{bail, Context, Result};
use ctadepth_runtime::Intrinsics;
use ndarray::Array3;
use std::collections::BTreeMap;

/// Frames by offset (float CHW) and intrinsics at the network size.
pub type Frames = (BTreeMap<i32, Array3<f32>>, [f32; 4]);

/// Frames at the network size (float CHW in [0, 1]) and the intrinsics at the network size.
///
/// Every frame must have the size of the first (one camera); the intrinsics must describe a camera
/// ([`io::parse_camera_intrinsics`]).
pub fn load_frames(args: &[String], intrinsics: &str, net_w: usize, net_h: usize) -> Result<Frames> {
    let given = Intrinsics::from_array(io::parse_camera_intrinsics(intrinsics)?);
    let mut frames = BTreeMap::new();
    let mut original = None;
    for arg in args {
        let (offset, path) = io::parse_frame_arg(arg)?;
        if frames.contains_key(&offset) {
            bail!("frame {offset} is given twice");
        }
        let frame = io::load_frame(&path, net_w, net_h)?;
        match original {
            None => original = Some(frame.original_size),
            Some(size) if size != frame.original_size => bail!(
                "frame {offset} ({}) is {}x{}, the other frames are {}x{}: all frames must come from one camera at one size",
                path.display(),
                frame.original_size.0,
                frame.original_size.1,
                size.0,
                size.1
            ),
            Some(_) => {}
        }
        frames.insert(offset, frame.chw);
    }
    let size = original.context("no frame given")?;
    Ok((frames, given.resized(size, (net_w as u32, net_h as u32)).to_array()))
}

/// Checks that `frames` holds exactly the offsets `needed` (what `reader` reads), so that a
/// missing or extra frame is named before anything runs.
pub fn check_offsets<T>(frames: &BTreeMap<i32, T>, needed: &[i32], reader: &str) -> Result<()> {
    if let Some(o) = needed.iter().find(|o| !frames.contains_key(o)) {
        bail!("frame {o} is needed by {reader} but was not given (it reads frames {needed:?})");
    }
    if let Some(o) = frames.keys().find(|o| !needed.contains(o)) {
        bail!("frame {o} was given but {reader} does not use it (it reads frames {needed:?})");
    }
    Ok(())
}
