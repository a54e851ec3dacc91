//! Which kernel path runs: chosen once per engine run, from what the caller asks for and what
//! the CPU has (ruy's `Path` idea: every path compiled in, one selected, the caller may restrict).
//!
//! With `std` the CPU is asked at run time; without it the compile-time target features decide
//! (firmware builds with `-C target-feature=+avx2` get the AVX2 path, Arm firmware built with
//! `+neon,+dotprod` the dot-product path). Forcing a path the CPU lacks is a [`PathError`], never
//! an illegal instruction.

use core::fmt;

use super::table::{PartKernels, REFERENCE};

#[cfg(target_arch = "aarch64")]
use super::aarch64::{Dotprod, Neon};
#[cfg(target_arch = "x86_64")]
use super::x86::{Avx2, Avx512Vnni};

/// The path a caller asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KernelChoice {
    /// The fastest path this CPU has.
    Auto,
    /// The scalar reference kernels (the oracle; every target).
    Reference,
    /// x86-64 AVX2.
    Avx2,
    /// x86-64 AVX-512 VNNI (`vpdpbusd` convolutions, the AVX2 loops elsewhere; Intel Ice Lake and
    /// later, AMD Zen 4 and later).
    Avx512,
    /// Arm64 Advanced SIMD (every Cortex-A with Arm64).
    Neon,
    /// Arm64 NEON plus the ARMv8.2 dot product (`sdot`; Cortex-A55/A76/A78 class).
    Dotprod,
}

impl KernelChoice {
    /// Every choice, in the order `--help` lists them.
    pub const ALL: [Self; 6] = [
        Self::Auto,
        Self::Reference,
        Self::Avx2,
        Self::Avx512,
        Self::Neon,
        Self::Dotprod,
    ];

    /// Parses `auto`, `reference`, `avx2`, `avx512`, `neon`, `dotprod`.
    pub fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "auto" => Self::Auto,
            "reference" => Self::Reference,
            "avx2" => Self::Avx2,
            "avx512" => Self::Avx512,
            "neon" => Self::Neon,
            "dotprod" => Self::Dotprod,
            _ => return None,
        })
    }

    /// The name [`KernelChoice::parse`] reads.
    pub fn name(self) -> &'static str {
        match self {
            Self::Auto => "auto",
            Self::Reference => "reference",
            Self::Avx2 => "avx2",
            Self::Avx512 => "avx512",
            Self::Neon => "neon",
            Self::Dotprod => "dotprod",
        }
    }
}

/// Why a path cannot be used.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PathError {
    /// The CPU (or, without `std`, the compile-time target) lacks the instructions of this path.
    CpuLacks(KernelChoice),
}

impl fmt::Display for PathError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::CpuLacks(c) => write!(
                f,
                "kernel path {} needs instructions this CPU lacks; use `auto` or `reference`",
                c.name()
            ),
        }
    }
}

/// The selected kernel path of one engine: its table of part kernels.
#[derive(Clone, Copy, Debug)]
pub struct Kernels {
    table: &'static PartKernels,
}

impl Kernels {
    /// The reference kernels.
    pub const REFERENCE: Self = Self { table: &REFERENCE };

    /// Selects the path for `choice`.
    pub fn select(choice: KernelChoice) -> Result<Self, PathError> {
        let table = match choice {
            KernelChoice::Reference => &REFERENCE,
            KernelChoice::Auto => return Ok(Self::available().last().unwrap_or(Self::REFERENCE)),
            #[cfg(target_arch = "x86_64")]
            KernelChoice::Avx2 => Avx2::detect().ok_or(PathError::CpuLacks(choice))?.part_kernels(),
            #[cfg(target_arch = "aarch64")]
            KernelChoice::Neon => Neon::detect().ok_or(PathError::CpuLacks(choice))?.part_kernels(),
            #[cfg(target_arch = "aarch64")]
            KernelChoice::Dotprod => Dotprod::detect().ok_or(PathError::CpuLacks(choice))?.part_kernels(),
            #[cfg(target_arch = "x86_64")]
            KernelChoice::Avx512 => Avx512Vnni::detect().ok_or(PathError::CpuLacks(choice))?.part_kernels(),
            #[allow(unreachable_patterns)]
            _ => return Err(PathError::CpuLacks(choice)),
        };
        Ok(Self { table })
    }

    /// Every path this CPU runs, slowest first: the reference, then each SIMD path whose
    /// instructions the CPU has (what `auto` picks is the last). Tests run over all of them.
    pub fn available() -> impl Iterator<Item = Self> {
        let simd: [Option<&'static PartKernels>; 4] = [
            #[cfg(target_arch = "x86_64")]
            Avx2::detect().map(Avx2::part_kernels),
            #[cfg(not(target_arch = "x86_64"))]
            None,
            #[cfg(target_arch = "x86_64")]
            Avx512Vnni::detect().map(Avx512Vnni::part_kernels),
            #[cfg(not(target_arch = "x86_64"))]
            None,
            #[cfg(target_arch = "aarch64")]
            Neon::detect().map(Neon::part_kernels),
            #[cfg(not(target_arch = "aarch64"))]
            None,
            #[cfg(target_arch = "aarch64")]
            Dotprod::detect().map(Dotprod::part_kernels),
            #[cfg(not(target_arch = "aarch64"))]
            None,
        ];
        core::iter::once(Self::REFERENCE).chain(simd.into_iter().flatten().map(|table| Self { table }))
    }

    /// The path's part kernels.
    pub fn table(&self) -> &'static PartKernels {
        self.table
    }

    /// The path's name (`reference`, `avx2`, `neon`, `dotprod`).
    pub fn name(&self) -> &'static str {
        self.table.name
    }

    /// Whether this is the scalar reference path.
    pub fn is_reference(&self) -> bool {
        core::ptr::eq(self.table, &REFERENCE)
    }
}
