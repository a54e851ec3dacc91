//! A host simulation of the ECU firmware that links the runtime: `ctadepth-sim ecu`.
//!
//! - [`boot`]: the blob (the bundled model, 64-aligned in `.rodata`, or a file read once), ONE
//!   arena of exactly `model.arena_bytes()`, the worker cores, the kernel path, the op-kind table
//!   and every buffer the loop uses, sized by the frame count;
//! - [`camera`]: the vehicle's camera thread and the bounded hand-off it delivers frames through;
//! - [`run`](mod@run): the ECU loop: each camera frame's encoder once into the stream's cache,
//!   then the per-reference part for the reference frame, skipped (dropped) when the frame is
//!   already past its deadline;
//! - [`alloc_guard`]: the counting global allocator that fails the run if an ECU thread allocates
//!   after boot; [`workers`]: the pinned, busy-timing worker set;
//! - [`frames`]: the drive (rendered with ground truth, or a sequence's image folder);
//! - [`report`]: latency statistics, the per-op-kind profile, the terminal table and JSON;
//!   [`images`]: the per-frame PNGs, the strip image and the `.npy` depth files.

#![deny(missing_docs)]

pub mod alloc_guard;
pub mod boot;
pub mod camera;
pub mod frames;
pub mod images;
pub mod report;
pub mod run;
pub mod workers;

pub use alloc_guard::{AllocationsAfterBoot, CountingAlloc, Guard};
pub use frames::{CameraFrame, FrameSet, FrameSource};
pub use report::Report;
pub use run::{run, run_with_sink, DepthSink, EcuRun, Outcome};

use ctadepth_runtime::kernels::path::{KernelChoice, PathError};
use ctadepth_runtime::workers::WorkersError;
use std::path::PathBuf;

/// What the ECU simulation runs.
#[derive(Clone, Debug)]
pub struct EcuConfig {
    /// The blob file (`None`: the bundled model, [`boot::BUNDLED_MODEL`]).
    pub model: Option<PathBuf>,
    /// Where the camera's frames come from.
    pub source: FrameSource,
    /// Camera frames to run (`None`: [`frames::DEFAULT_FRAMES`] rendered, or the whole folder).
    pub frames: Option<usize>,
    /// Camera rate in Hz; each frame's deadline is `1 / hz` after its capture. 0: each frame as
    /// soon as the previous one is done, no deadline, nothing dropped.
    pub hz: f64,
    /// Worker cores (1: the ECU thread only).
    pub workers: usize,
    /// Kernel path.
    pub kernels: KernelChoice,
    /// Run the whole network per reference frame (`Engine::run_with`) instead of streaming.
    pub full: bool,
    /// Keep every reference frame's depth (for PNGs and `.npy` files), in buffers allocated at
    /// boot.
    pub keep_depth: bool,
    /// Slices of the blob's weight scrubber (`runtime::scrub`): one slice's CRC is re-checked
    /// after every camera frame, so a full scrub takes this many frames; 0 turns scrubbing off.
    pub scrub_slices: usize,
}

/// The default [`EcuConfig::scrub_slices`]: 64 (a full scrub every 6.4 s at 10 Hz; 126 KiB of
/// CRC per frame for the bundled 8.1 MB blob).
pub const DEFAULT_SCRUB_SLICES: usize = 64;

impl Default for EcuConfig {
    fn default() -> Self {
        EcuConfig {
            model: None,
            source: FrameSource::Seed(0),
            frames: None,
            hz: 10.0,
            workers: 2,
            kernels: KernelChoice::Auto,
            full: false,
            keep_depth: false,
            scrub_slices: DEFAULT_SCRUB_SLICES,
        }
    }
}

/// Everything that stops the simulation, each naming the file, flag or frame concerned.
#[derive(Debug, thiserror::Error)]
pub enum EcuError {
    /// A file or folder could not be read.
    #[error("{}: cannot read: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// An image could not be decoded.
    #[error("{}: cannot decode image: {source}", path.display())]
    Decode {
        /// The file.
        path: PathBuf,
        /// The decoder's error.
        source: image::ImageError,
    },
    /// A camera frame (or its ground truth) is not at the model's input size.
    #[error(
        "{}: frame is {}x{} (width x height), the model takes {}x{}: the ECU does not resize",
        path.display(), found.0, found.1, expected.0, expected.1
    )]
    FrameSize {
        /// The file.
        path: PathBuf,
        /// Its `(width, height)`.
        found: (usize, usize),
        /// The model's `(width, height)`.
        expected: (usize, usize),
    },
    /// The sequence's calibration is missing or malformed.
    #[error("{}: {reason}", path.display())]
    Calib {
        /// The calib file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The image folder holds fewer PNGs than asked for.
    #[error("{}: holds {found} PNG image(s), {wanted} wanted", dir.display())]
    TooFewImages {
        /// The folder.
        dir: PathBuf,
        /// PNGs found.
        found: usize,
        /// Frames asked for.
        wanted: usize,
    },
    /// The weight scrubber's slice count is out of range, or a scrub step found the blob changed
    /// (at boot, or after camera frame `frame`).
    #[error("weight scrub{}: {source}", frame.map_or(String::new(), |f| format!(" after frame {f}")))]
    Scrub {
        /// The camera frame after which the step failed (`None`: at boot).
        frame: Option<usize>,
        /// What the scrubber found.
        source: ctadepth_runtime::scrub::ScrubError,
    },
    /// The blob does not parse or validate.
    #[error("model {name}: {source}")]
    Model {
        /// The blob's file (or "bundled").
        name: String,
        /// The runtime's error.
        source: ctadepth_runtime::model::Error,
    },
    /// Streaming needs a stream plan the blob lacks.
    #[error("model {name} has no stream plan (blob format 3): convert it again, or run the whole network per frame with --full")]
    NoStreamPlan {
        /// The blob's file (or "bundled").
        name: String,
    },
    /// Too few frames for a single reference frame.
    #[error("{frames} frame(s) give no reference frame: the model reads frame offsets {min:+} to {max:+}, so it needs at least {need}")]
    TooFewFrames {
        /// Frames asked for.
        frames: usize,
        /// Smallest offset.
        min: i32,
        /// Largest offset.
        max: i32,
        /// Frames needed.
        need: usize,
    },
    /// More workers than the blob plans scratch for.
    #[error("--workers {requested}: the model plans scratch for 1 to {slots} workers")]
    TooManyWorkers {
        /// Workers asked for.
        requested: usize,
        /// The blob's scratch slots.
        slots: usize,
    },
    /// The worker threads could not be made.
    #[error("--workers: {0}")]
    Workers(WorkersError),
    /// The kernel path is not available.
    #[error("--kernels: {0}")]
    Kernels(PathError),
    /// A camera rate that is not a finite number >= 0.
    #[error("--hz {0}: the camera rate must be a finite number of frames per second >= 0")]
    Hz(f64),
    /// The engine refused a frame.
    #[error("camera frame {frame}: {part}: {source}")]
    Engine {
        /// Camera frame index.
        frame: usize,
        /// `encoder` or `reference`.
        part: &'static str,
        /// The runtime's error.
        source: ctadepth_runtime::model::Error,
    },
    /// An ECU thread allocated after boot.
    #[error(transparent)]
    Allocations(#[from] AllocationsAfterBoot),
    /// A thread could not be started or died.
    #[error("{0}")]
    Thread(String),
    /// The arena could not be allocated.
    #[error("cannot allocate the {bytes}-byte arena aligned to {align}")]
    Arena {
        /// Bytes.
        bytes: usize,
        /// Alignment.
        align: usize,
    },
    /// An output could not be written.
    #[error("{}: cannot write: {reason}", path.display())]
    Write {
        /// The file or folder.
        path: PathBuf,
        /// What failed.
        reason: String,
    },
}
