//! Arm64 kernels (NEON, and the ARMv8.2 dot product), beside the scalar
//! [`reference`](super::reference) kernels and with the same arithmetic: every function here
//! produces the bytes its reference twin produces, for every input the reference accepts (the
//! property tests in `runtime/tests/aarch64_*.rs` compare with `==`, under `qemu-aarch64` on a
//! NEON-only core and on a dot-product core: `.ci/arm64`).
//!
//! As on x86 ([`x86`](super::x86)), a kernel is a safe function that takes a CPU token: [`Neon`]
//! or [`Dotprod`]. A token can only be made where the CPU has the instructions (asked at run time
//! with `std`, from the compile-time target features without it), so holding one is the proof
//! that the `#[target_feature]` code inside may run. The dot-product path is the NEON path with
//! the convolution GEMM (and the attention QKᵀ) on `sdot`; every other op family runs its NEON
//! kernel on both.
//!
//! `sdot` is reached through stable inline assembly inside `#[target_feature(enable =
//! "dotprod")]` functions (`vdotq_s32` is not stable yet).

#[cfg(target_arch = "aarch64")]
pub mod attention;
#[cfg(target_arch = "aarch64")]
pub mod conv;
#[cfg(target_arch = "aarch64")]
pub mod conv_dotprod;
#[cfg(target_arch = "aarch64")]
pub mod elementwise;
#[cfg(target_arch = "aarch64")]
pub mod movement;
#[cfg(target_arch = "aarch64")]
pub mod norm_warp;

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
