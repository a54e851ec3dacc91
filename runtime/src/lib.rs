//! `ctadepth-runtime`: the `#![no_std]` half of ctadepth.
//!
//! Everything that the float executor (in `ctadepth-converter`) and the integer engine must share
//! bit for bit lives here, so both paths use one definition:
//! - [`config`]: the model configuration carried by every checkpoint and blob;
//! - [`format`]: the blob container (header, meta record, data items) and its validation;
//! - [`geometry`]: the camera geometry of spec 5.5 (pose to rotation, back-projection,
//!   projection, sampling coordinates);
//! - [`quant`]: the fixed-point requantization of quantization spec 2 (the integer path's one
//!   rounding mode);
//! - [`kernels`]: the integer kernels, starting with the scalar reference kernels that define
//!   every output bit (conv2d, add, lookup tables, max pool);
//! - [`program`], [`model`], [`engine`]: the static integer program of a blob, its validation
//!   and the arena interpreter that runs it without allocating;
//! - [`scrub`]: weight scrubbing, the blob's CRC re-checked in bounded slices while the ECU runs;
//! - [`stream`]: camera streams, each frame's encoder run once into a ring of cached features;
//! - [`workers`]: intra-op parallelism, the `Workers` trait with `SingleCore` and (feature
//!   `std`) the persistent, allocation-free `ThreadPool`.
//!
//! The crate needs neither `std` nor `alloc` (features `alloc` and `std` are off by default).
#![no_std]
#![deny(missing_docs)]

#[cfg(feature = "std")]
extern crate std;

pub mod config;
mod dispatch;
pub mod engine;
pub mod format;
pub mod geometry;
pub mod kernels;
pub mod model;
pub mod program;
pub mod quant;
pub mod scrub;
pub mod stream;
pub mod workers;

pub use config::{ConfigError, ModelConfig, Offsets, MAX_OFFSETS};
pub use geometry::{Intrinsics, RigidTransform};
