//! The `ctadepth` package's integration tests (mostly the CLI as a user runs it), one binary: one
//! link, and one process whose threads run the long tests side by side. Each module is one
//! concern, named as its file (`cargo test --test suite trained_model::`).

mod cli;
mod cli_bad_input;
mod convert_validate;
mod eval;
mod stream_fixture;
mod trained_model;

/// A `--kernels` path this build's CPU never has (the other architecture's): the CLI must refuse
/// it with an error naming it.
pub const FOREIGN_PATH: &str = if cfg!(target_arch = "x86_64") { "neon" } else { "avx2" };
