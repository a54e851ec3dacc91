//! The simulator's integration tests but the ECU loop's (`ecu.rs`, which counts allocations with
//! its own global allocator and so needs a process of its own), one binary: one link, and one
//! process whose threads run the tests side by side. Each module is one concern, named as its
//! file (`cargo test -p ctadepth-sim --test suite render::`).

mod dataset;
mod determinism;
mod geometry;
mod render;
