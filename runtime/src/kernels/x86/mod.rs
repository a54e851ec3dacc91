//! The x86-64 AVX2 path: inner loops only. Each family file (`attention`, `conv2d`, `elementwise`,
//! `movement`, `norm`, `upsample`, `warp`, the same names as the arch-neutral drivers in
//! [`crate::kernels`]) implements that family's `*Loops` trait for the [`Avx2`] token with
//! `#[target_feature(enable = "avx2")]` loops; the drivers do the checks, the tiling over a part
//! and the scratch carving, and the path's [`PartKernels`] table below instantiates them. Every
//! entry gives the bytes of its reference twin for every input the reference accepts (the
//! every-path tests in `runtime/tests/` compare with `==`).
//!
//! The token can only be made where the CPU has AVX2 (checked at run time with `std`, by
//! `cfg(target_feature)` without), and the table is only reachable through it
//! ([`Avx2::part_kernels`]), so holding the table is the proof that its code may run.
//!
//! A new x86 path (AVX-512 VNNI, say) is a sibling directory like this one: a token, the family
//! traits implemented with its instructions, and one table.

use crate::kernels::table::PartKernels;

#[cfg(target_arch = "x86_64")]
mod attention;
#[cfg(target_arch = "x86_64")]
mod conv2d;
#[cfg(target_arch = "x86_64")]
mod conv_tile;
#[cfg(target_arch = "x86_64")]
mod elementwise;
#[cfg(target_arch = "x86_64")]
mod lanes;
#[cfg(target_arch = "x86_64")]
mod movement;
#[cfg(target_arch = "x86_64")]
mod norm;
#[cfg(target_arch = "x86_64")]
mod upsample;
#[cfg(target_arch = "x86_64")]
mod warp;
#[cfg(target_arch = "x86_64")]
mod winograd;
#[cfg(target_arch = "x86_64")]
mod winograd1d;

/// Proof that this CPU executes AVX2 (and FMA-free integer AVX2 is all the kernels use).
#[derive(Clone, Copy, Debug)]
pub struct Avx2(());

impl Avx2 {
    /// The token, if this CPU has AVX2: detected at run time with `std`, from the compile-time
    /// target features without it.
    pub fn detect() -> Option<Self> {
        #[cfg(all(target_arch = "x86_64", feature = "std"))]
        {
            if std::is_x86_feature_detected!("avx2") {
                return Some(Self(()));
            }
            None
        }
        #[cfg(all(target_arch = "x86_64", not(feature = "std")))]
        {
            if cfg!(target_feature = "avx2") {
                return Some(Self(()));
            }
            None
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            None
        }
    }
}

impl Avx2 {
    /// The AVX2 path's part kernels (the token proves the CPU runs them).
    pub fn part_kernels(self) -> &'static PartKernels {
        #[cfg(target_arch = "x86_64")]
        {
            &table::AVX2
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            &crate::kernels::table::REFERENCE // unreachable: no token exists off x86-64
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod table {
    use super::Avx2;
    use crate::kernels::table::{driven_table, PartKernels};

    /// The token inside the table: the table is only handed out by [`Avx2::part_kernels`].
    const CPU: Avx2 = Avx2(());

    pub(super) static AVX2: PartKernels = driven_table!("avx2", CPU);
}
