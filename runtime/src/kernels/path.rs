//! Which kernel path runs: chosen once per engine run, from what the caller asks for and what
//! the CPU has (ruy's `Path` idea: every path compiled in, one selected, the caller may restrict).
//!
//! With `std` the CPU is asked at run time; without it the compile-time target features decide
//! (firmware builds with `-C target-feature=+avx2` get the AVX2 path, Arm firmware built with
//! `+neon,+dotprod` the dot-product path). Forcing a path the CPU lacks is a [`PathError`], never
//! an illegal instruction.

use core::fmt;

#[cfg(target_arch = "aarch64")]
use super::aarch64::{Dotprod, Neon};
#[cfg(target_arch = "x86_64")]
use super::x86::Avx2;

/// The path a caller asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KernelChoice {
    /// The fastest path this CPU has.
    Auto,
    /// The scalar reference kernels (the oracle; every target).
    Reference,
    /// x86-64 AVX2.
    Avx2,
    /// x86-64 AVX-512 (VNNI). Not built yet: asking for it is an error that says so.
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
    /// This build has no kernels for the path.
    NotBuilt(KernelChoice),
}

impl fmt::Display for PathError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::CpuLacks(c) => write!(
                f,
                "kernel path {} needs instructions this CPU lacks; use `auto` or `reference`",
                c.name()
            ),
            Self::NotBuilt(c) => write!(
                f,
                "kernel path {} is not built into this runtime (its kernels do not exist yet); use \
                 `auto` or `reference`",
                c.name()
            ),
        }
    }
}

/// The instruction set the selected kernels use (with the proof that the CPU has it).
#[derive(Clone, Copy, Debug)]
pub enum Isa {
    /// Scalar reference kernels.
    Reference,
    /// AVX2 kernels.
    #[cfg(target_arch = "x86_64")]
    Avx2(Avx2),
    /// NEON kernels.
    #[cfg(target_arch = "aarch64")]
    Neon(Neon),
    /// NEON kernels with the conv GEMM and attention QKᵀ on the dot product.
    #[cfg(target_arch = "aarch64")]
    Dotprod(Dotprod),
}

/// The selected kernel path of one engine.
#[derive(Clone, Copy, Debug)]
pub struct Kernels {
    isa: Isa,
}

impl Kernels {
    /// The reference kernels.
    pub const REFERENCE: Self = Self { isa: Isa::Reference };

    /// Selects the path for `choice`.
    pub fn select(choice: KernelChoice) -> Result<Self, PathError> {
        let isa = match choice {
            KernelChoice::Reference => Isa::Reference,
            #[cfg(target_arch = "x86_64")]
            KernelChoice::Auto => Avx2::detect().map_or(Isa::Reference, Isa::Avx2),
            #[cfg(target_arch = "x86_64")]
            KernelChoice::Avx2 => Isa::Avx2(Avx2::detect().ok_or(PathError::CpuLacks(choice))?),
            #[cfg(not(target_arch = "x86_64"))]
            KernelChoice::Avx2 => return Err(PathError::CpuLacks(choice)),
            #[cfg(target_arch = "aarch64")]
            KernelChoice::Auto => match (Dotprod::detect(), Neon::detect()) {
                (Some(d), _) => Isa::Dotprod(d),
                (None, Some(n)) => Isa::Neon(n),
                (None, None) => Isa::Reference,
            },
            #[cfg(target_arch = "aarch64")]
            KernelChoice::Neon => Isa::Neon(Neon::detect().ok_or(PathError::CpuLacks(choice))?),
            #[cfg(target_arch = "aarch64")]
            KernelChoice::Dotprod => Isa::Dotprod(Dotprod::detect().ok_or(PathError::CpuLacks(choice))?),
            #[cfg(not(target_arch = "aarch64"))]
            KernelChoice::Neon | KernelChoice::Dotprod => return Err(PathError::CpuLacks(choice)),
            #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
            KernelChoice::Auto => Isa::Reference,
            KernelChoice::Avx512 => {
                if !avx512_detected() {
                    return Err(PathError::CpuLacks(choice));
                }
                return Err(PathError::NotBuilt(choice));
            }
        };
        Ok(Self { isa })
    }

    /// The instruction set.
    pub fn isa(&self) -> Isa {
        self.isa
    }

    /// The path's name (`reference`, `avx2`, `neon`, `dotprod`).
    pub fn name(&self) -> &'static str {
        match self.isa {
            Isa::Reference => "reference",
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2(_) => "avx2",
            #[cfg(target_arch = "aarch64")]
            Isa::Neon(_) => "neon",
            #[cfg(target_arch = "aarch64")]
            Isa::Dotprod(_) => "dotprod",
        }
    }
}

fn avx512_detected() -> bool {
    #[cfg(all(target_arch = "x86_64", feature = "std"))]
    {
        std::is_x86_feature_detected!("avx512bw") && std::is_x86_feature_detected!("avx512vnni")
    }
    #[cfg(not(all(target_arch = "x86_64", feature = "std")))]
    {
        cfg!(all(target_feature = "avx512bw", target_feature = "avx512vnni"))
    }
}
