//! Test support shared by the test files: one random generator and the strategies built on it
//! (`rng`), running checks over every kernel path this CPU runs (`paths`), the cases and checks of
//! each op family as `kernels::table::PartKernels` groups them (`*_cases`), and the exactness
//! fixture (`fixture`).
#![allow(dead_code)]

pub mod attention_cases;
pub mod conv2d_cases;
pub mod elementwise_cases;
pub mod fixture;
pub mod movement_cases;
pub mod norm_cases;
pub mod paths;
pub mod rng;
pub mod upsample_cases;
pub mod warp_cases;

/// The proptest case count of a reference-only property: `n`, or `max(n / 8, 4)` where the
/// environment variable `CTADEPTH_EMULATED` is set (CI's qemu runs, where the native x86-64 run
/// has already covered the reference; the comparisons of SIMD paths keep their counts).
/// Under Miri (`scripts/miri.sh`) `clamp(n / 256, 2, 8)`: the interpreter checks the memory
/// accesses of each case, not more values, and a native run has covered the count.
pub fn cases(n: u32) -> u32 {
    if cfg!(miri) {
        (n / 256).clamp(2, 8)
    } else if std::env::var_os("CTADEPTH_EMULATED").is_some() {
        (n / 8).max(4)
    } else {
        n
    }
}

/// Round half up (spec 2's tie rule), then clamp: the quantization of the float
/// reimplementations the reference kernels are measured against.
pub fn quantize_f(v: f64, lo: i32, hi: i32) -> i32 {
    ((v + 0.5).floor() as i64).clamp(lo as i64, hi as i64) as i32
}
