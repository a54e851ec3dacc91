//! The `--threads` / `--kernels` flags shared by every command that runs the int8 engine.

use anyhow::{anyhow, Result};
use clap::Args;
use ctadepth_converter::host::HostExec;
use ctadepth_runtime::kernels::path::KernelChoice;

/// How the int8 engine runs.
#[derive(Args, Clone, Debug)]
pub struct ExecArgs {
    /// Worker threads each op of the int8 engine is split over (1 = the calling thread only; at
    /// most the blob's scratch slots, 2 for blobs from `convert`). Every count gives the same
    /// output bytes.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u16).range(1..=64))]
    pub threads: u16,
    /// Kernel path of the int8 engine: auto (the fastest this CPU has), reference (the scalar
    /// oracle), avx2 (x86-64), avx512 (not built yet: refused), neon or dotprod (Arm64: NEON, or
    /// NEON with the ARMv8.2 dot product). A path this CPU lacks is refused. Every path gives the
    /// same output bytes.
    #[arg(long, default_value = "auto", value_parser = ["auto", "reference", "avx2", "avx512", "neon", "dotprod"])]
    pub kernels: String,
}

impl ExecArgs {
    /// The pool and path these flags ask for.
    pub fn exec(&self) -> Result<HostExec> {
        let choice =
            KernelChoice::parse(&self.kernels).ok_or_else(|| anyhow!("unknown kernel path {}", self.kernels))?;
        HostExec::new(choice, self.threads as usize)
            .map_err(|e| anyhow!("--kernels {} --threads {}: {e}", self.kernels, self.threads))
    }
}
