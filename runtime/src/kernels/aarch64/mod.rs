//! The Arm64 paths, NEON and the ARMv8.2 dot product: inner loops only. Each family file
//! (`attention`, `conv2d`, `elementwise`, `movement`, `norm`, `upsample`, `warp`, the same names as
//! the arch-neutral drivers in [`crate::kernels`]) implements that family's `*Loops` trait for the
//! [`Neon`] token (and `conv2d` also for [`Dotprod`]) with `#[target_feature]` loops; the drivers
//! do the checks, the tiling over a part and the scratch carving, and the paths' [`PartKernels`]
//! tables below instantiate them. Every entry gives the bytes of its reference twin for every
//! input the reference accepts (the every-path tests in `runtime/tests/` compare with `==`, under
//! `qemu-aarch64` on a NEON-only core and on a dot-product core: `.ci/arm64`).
//!
//! A token can only be made where the CPU has the instructions (asked at run time with `std`,
//! from the compile-time target features without it), and a table is only reachable through its
//! token, so holding the table is the proof that its code may run. The dot-product table is the
//! NEON table with the convolution GEMM (`conv2d/dotprod.rs`) and the CTA attention's `Q Kᵀ` and
//! `A · V` on `sdot` (`attention_dotprod.rs`).
//!
//! `sdot` is reached through stable inline assembly inside `#[target_feature(enable =
//! "dotprod")]` functions (`vdotq_s32` is not stable yet).

use crate::kernels::table::PartKernels;

#[cfg(target_arch = "aarch64")]
mod attention;
#[cfg(target_arch = "aarch64")]
mod attention_dotprod;
#[cfg(target_arch = "aarch64")]
mod conv2d;
#[cfg(target_arch = "aarch64")]
mod elementwise;
#[cfg(target_arch = "aarch64")]
mod movement;
#[cfg(target_arch = "aarch64")]
mod norm;
#[cfg(target_arch = "aarch64")]
mod softmax;
#[cfg(target_arch = "aarch64")]
mod upsample;
#[cfg(target_arch = "aarch64")]
mod warp;

/// Proof that this CPU executes Advanced SIMD (NEON), which every Cortex-A with Arm64 has.
#[derive(Clone, Copy, Debug)]
pub struct Neon(());

impl Neon {
    /// The token, if this CPU has NEON: detected at run time with `std`, from the compile-time
    /// target features without it (`aarch64-unknown-none` has `neon`; `-softfloat` does not).
    pub fn detect() -> Option<Self> {
        #[cfg(all(target_arch = "aarch64", feature = "std"))]
        {
            if std::arch::is_aarch64_feature_detected!("neon") {
                return Some(Self(()));
            }
            None
        }
        #[cfg(all(target_arch = "aarch64", not(feature = "std")))]
        {
            if cfg!(target_feature = "neon") {
                return Some(Self(()));
            }
            None
        }
        #[cfg(not(target_arch = "aarch64"))]
        {
            None
        }
    }
}

/// Proof that this CPU executes NEON and the dot-product instructions `sdot`/`udot`
/// (FEAT_DotProd: Cortex-A55/A76/A78 and later; not A53/A72).
#[derive(Clone, Copy, Debug)]
pub struct Dotprod(Neon);

impl Dotprod {
    /// The token, if this CPU has NEON and the dot product (run-time detection with `std`,
    /// `cfg(target_feature = "dotprod")` without).
    pub fn detect() -> Option<Self> {
        let neon = Neon::detect()?;
        #[cfg(all(target_arch = "aarch64", feature = "std"))]
        {
            if std::arch::is_aarch64_feature_detected!("dotprod") {
                return Some(Self(neon));
            }
            None
        }
        #[cfg(all(target_arch = "aarch64", not(feature = "std")))]
        {
            if cfg!(target_feature = "dotprod") {
                return Some(Self(neon));
            }
            None
        }
        #[cfg(not(target_arch = "aarch64"))]
        {
            let _ = neon;
            None
        }
    }

    /// The NEON token this one implies.
    pub fn neon(self) -> Neon {
        self.0
    }
}

impl Neon {
    /// The NEON path's part kernels (the token proves the CPU runs them).
    pub fn part_kernels(self) -> &'static PartKernels {
        #[cfg(target_arch = "aarch64")]
        {
            &table::NEON
        }
        #[cfg(not(target_arch = "aarch64"))]
        {
            &crate::kernels::table::REFERENCE // unreachable: no token exists off Arm64
        }
    }
}

impl Dotprod {
    /// The dot-product path's part kernels: NEON's, with the convolution GEMM and the CTA
    /// attention's `Q Kᵀ` and `A · V` on `sdot`.
    pub fn part_kernels(self) -> &'static PartKernels {
        #[cfg(target_arch = "aarch64")]
        {
            &table::DOTPROD
        }
        #[cfg(not(target_arch = "aarch64"))]
        {
            &crate::kernels::table::REFERENCE // unreachable: no token exists off Arm64
        }
    }
}

#[cfg(target_arch = "aarch64")]
mod table {
    use super::{attention_dotprod, Dotprod, Neon};
    use crate::kernels::table::{driven_table, PartKernels};
    use crate::kernels::{attention, conv2d};

    /// The tokens inside the tables: each table is only handed out by its token's
    /// `part_kernels`.
    const CPU: Neon = Neon(());
    const DOT: Dotprod = Dotprod(CPU);

    pub(super) static NEON: PartKernels = driven_table!("neon", CPU);

    pub(super) static DOTPROD: PartKernels = PartKernels {
        name: "dotprod",
        conv2d: |s, p, i, r, o, x| conv2d::conv2d_s8_packed_rows(DOT, s, p, i, r, o, x),
        // Direct `sdot` (4 products per lane and instruction) also for the Winograd ops: the NEON
        // Winograd loops (i16 `smlal`) execute more instructions here (docs/performance.md).
        conv2d_winograd: |s, p, i, r, o, x| conv2d::conv2d_s8_winograd_rows(DOT, s, p, i, r, o, x),
        winograd_in_tiles: false,
        // `Q Kᵀ` on `sdot` in the shared drivers (`Dotprod`'s `AttentionLoops`), `A · V` in its own.
        attention_matrix: |s, p, q, k, r, o, x| attention::attention_matrix_s8_rows(DOT, s, p, q, k, r, o, x),
        attention_apply: |s, p, a, v, r, o, x| {
            attention_dotprod::attention_apply_s8_rows_dotprod(DOT, s, p, a, v, r, o, x)
        },
        window_attention: |s, p, qk, v, r, o, x| attention::window_attention_s8_rows(DOT, s, p, qk, v, r, o, x),
        ..driven_table!("dotprod", CPU)
    };
}
