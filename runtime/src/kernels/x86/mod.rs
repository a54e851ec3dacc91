//! x86-64 kernels (AVX2), beside the scalar [`reference`](super::reference) kernels and with the
//! same arithmetic: every function here produces the bytes its reference twin produces, for every
//! input the reference accepts (the property tests in `runtime/tests/x86_*.rs` compare with `==`).
//!
//! A kernel here is a safe function that takes an [`Avx2`] token: the token can only be made
//! where the CPU has AVX2 (checked at run time with `std`, by `cfg(target_feature)` without), so
//! holding one is the proof that the `#[target_feature(enable = "avx2")]` code inside may run.

#[cfg(target_arch = "x86_64")]
pub mod attention;
pub mod attention_layout;
#[cfg(target_arch = "x86_64")]
pub mod conv;
#[cfg(target_arch = "x86_64")]
pub mod elementwise;
#[cfg(target_arch = "x86_64")]
pub mod norm_warp;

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
