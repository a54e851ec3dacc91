//! The part kernels of every path this CPU runs (`Kernels::available()`) against the reference,
//! byte for byte: one module per op family, named as the families of `runtime/src/kernels/`.
//! One test binary for all of them (one build and link instead of seven; libtest runs the
//! families' tests in parallel).
//!
//! Run: `cargo test -p ctadepth-runtime --features std --test paths -- --nocapture` (prints the
//! paths tested), or one family: `... --test paths conv2d:: -- --nocapture`.

#[path = "../support/mod.rs"]
mod support;

mod attention;
mod conv2d;
mod elementwise;
mod movement;
mod norm;
mod upsample;
mod warp;
mod winograd1d;
