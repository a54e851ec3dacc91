//! Which kernel path runs: chosen once per engine run, from what the caller asks for and what
//! the CPU has (ruy's `Path` idea: every path compiled in, one selected, the caller may restrict).
//!
//! With `std` the CPU is asked at run time; without it the compile-time target features decide
//! (firmware builds with `-C target-feature=+avx2` get the AVX2 path). Forcing a path the CPU
//! lacks is a [`PathError`], never an illegal instruction.

use core::fmt;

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
}

impl KernelChoice {
    /// Parses `auto`, `reference`, `avx2`, `avx512`.
    pub fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "auto" => Self::Auto,
            "reference" => Self::Reference,
            "avx2" => Self::Avx2,
            "avx512" => Self::Avx512,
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
                 `auto`, `avx2` or `reference`",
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
            KernelChoice::Auto => Isa::Reference,
            #[cfg(not(target_arch = "x86_64"))]
            KernelChoice::Avx2 => return Err(PathError::CpuLacks(choice)),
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

    /// The path's name (`reference`, `avx2`).
    pub fn name(&self) -> &'static str {
        match self.isa {
            Isa::Reference => "reference",
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2(_) => "avx2",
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
