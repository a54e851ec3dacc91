//! `ctadepth-converter`: the offline, `std` side of ctadepth.
//!
//! - [`blob`]: the blob writer (the runtime's `format` module is the reader and the schema);
//! - [`checkpoint`]: reads a safetensors checkpoint and its configuration, checks every key,
//!   folds BatchNorms (the contract of `docs/checkpoint.md`);
//! - [`host`]: running the engine from `std` code (arena, u8 frames, dequantized observations);
//! - [`graph`]: the network as a graph of ops over named tensors, built once from the config;
//! - [`float`]: the float executor that interprets the graph (accuracy reference, calibration);
//! - [`lower`]: the float graph, its weights and calibration into a blob's integer program;
//! - [`plan`]: the static memory planner (an offset per tensor in one arena, from live intervals).
#![deny(missing_docs)]

pub mod blob;
pub mod calibrate;
pub mod checkpoint;
pub mod float;
pub mod graph;
pub mod host;
pub mod lower;
pub mod plan;

pub use checkpoint::Checkpoint;
pub use float::{FloatInputs, FloatModel};
