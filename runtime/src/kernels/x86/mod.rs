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
//! The AVX-512 VNNI path ([`Avx512Vnni`]) is the AVX2 table with its own convolution loops
//! (`vnni.rs`, `vpdpbusd`): a CPU with AVX-512 VNNI has AVX2, so the other families keep the AVX2
//! loops.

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
mod vnni;
#[cfg(target_arch = "x86_64")]
mod vnni_attention;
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

/// Proof that this CPU executes AVX-512F, AVX-512BW, AVX-512VL and AVX-512 VNNI, and AVX2.
#[derive(Clone, Copy, Debug)]
pub struct Avx512Vnni(());

impl Avx512Vnni {
    /// The token, if this CPU has AVX-512 VNNI (with AVX-512F/BW and AVX2): detected at run time
    /// with `std`, from the compile-time target features without it.
    pub fn detect() -> Option<Self> {
        #[cfg(all(target_arch = "x86_64", feature = "std"))]
        {
            if std::is_x86_feature_detected!("avx2")
                && std::is_x86_feature_detected!("avx512f")
                && std::is_x86_feature_detected!("avx512bw")
                && std::is_x86_feature_detected!("avx512vl")
                && std::is_x86_feature_detected!("avx512vnni")
            {
                return Some(Self(()));
            }
            None
        }
        #[cfg(all(target_arch = "x86_64", not(feature = "std")))]
        {
            if cfg!(all(
                target_feature = "avx2",
                target_feature = "avx512f",
                target_feature = "avx512bw",
                target_feature = "avx512vl",
                target_feature = "avx512vnni"
            )) {
                return Some(Self(()));
            }
            None
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            None
        }
    }

    /// The AVX-512 VNNI path's part kernels (the token proves the CPU runs them).
    pub fn part_kernels(self) -> &'static PartKernels {
        #[cfg(target_arch = "x86_64")]
        {
            &table::AVX512
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            &crate::kernels::table::REFERENCE // unreachable: no token exists off x86-64
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod table {
    use super::{Avx2, Avx512Vnni};
    use crate::kernels::table::{driven_table, PartKernels};

    /// The token inside the table: the table is only handed out by [`Avx2::part_kernels`].
    const CPU: Avx2 = Avx2(());
    /// The token inside the AVX-512 table (handed out by [`Avx512Vnni::part_kernels`]).
    const VNNI: Avx512Vnni = Avx512Vnni(());

    /// The AVX2 table, as a value the AVX-512 table copies.
    const AVX2_TABLE: PartKernels = driven_table!("avx2", CPU);

    pub(super) static AVX2: PartKernels = AVX2_TABLE;

    /// The AVX2 loops but for the convolutions (direct and Winograd ops alike: `vnni.rs`) and the
    /// attention products (`vnni_attention.rs`).
    pub(super) static AVX512: PartKernels = PartKernels {
        name: "avx512",
        conv2d: |s, p, i, r, o, x| crate::kernels::conv2d::conv2d_s8_packed_rows(VNNI, s, p, i, r, o, x),
        conv2d_winograd: |s, p, i, r, o, x| crate::kernels::conv2d::conv2d_s8_winograd_rows(VNNI, s, p, i, r, o, x),
        // The Winograd ops run direct `vpdpbusd` here (x86/vnni.rs): cut by pixels.
        winograd_in_tiles: false,
        attention_matrix: |s, p, q, k, r, o, x| {
            crate::kernels::attention::attention_matrix_s8_rows(VNNI, s, p, q, k, r, o, x)
        },
        attention_apply: |s, p, a, v, r, o, x| {
            crate::kernels::attention::attention_apply_s8_rows(VNNI, s, p, a, v, r, o, x)
        },
        window_attention: |s, p, qk, v, r, o, x| {
            crate::kernels::attention::window_attention_s8_rows(VNNI, s, p, qk, v, r, o, x)
        },
        ..AVX2_TABLE
    };
}
