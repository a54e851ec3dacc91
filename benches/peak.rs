//! The ceiling the AVX2 int8 kernels are measured against: the exact int8 route on AVX2 is
//! `vpmaddwd` (i16 × i16 pairs into i32) plus `vpaddd`, because `vpmaddubsw` saturates
//! (shared/spec/kernels.md). This bench runs that pair of instructions alone, register to
//! register, with 12 independent accumulators (the conv micro-kernel's tile), and reports MACs
//! per second (criterion's "elem/s" = MAC/s, 16 MACs per `vpmaddwd`). `ctadepth bench
//! --peak-gmacs` takes the per-core figure it measures.
//!
//! `cargo bench --bench peak`

use criterion::{criterion_group, criterion_main, Criterion, Throughput};

/// Iterations of the 12-accumulator block per call.
const ITERS: u64 = 1 << 16;

/// `ITERS` blocks of 12 `vpmaddwd` + 12 `vpaddd` into ymm4..ymm15 (written in `asm!` so the
/// compiler cannot fold the loop-invariant multiplies). Returns nothing useful: the work is the
/// point.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn madd_loop(iters: u64) {
    // SAFETY: AVX2 (the caller checked); the asm touches only the registers it declares.
    unsafe {
        core::arch::asm!(
            "vpxor ymm4, ymm4, ymm4",
            "vpcmpeqd ymm0, ymm0, ymm0",
            "vpsrlw ymm0, ymm0, 9",
            "vmovdqa ymm1, ymm0",
            "2:",
            "vpmaddwd ymm2, ymm0, ymm1", "vpaddd ymm4, ymm4, ymm2",
            "vpmaddwd ymm3, ymm0, ymm1", "vpaddd ymm5, ymm5, ymm3",
            "vpmaddwd ymm2, ymm0, ymm1", "vpaddd ymm6, ymm6, ymm2",
            "vpmaddwd ymm3, ymm0, ymm1", "vpaddd ymm7, ymm7, ymm3",
            "vpmaddwd ymm2, ymm0, ymm1", "vpaddd ymm8, ymm8, ymm2",
            "vpmaddwd ymm3, ymm0, ymm1", "vpaddd ymm9, ymm9, ymm3",
            "vpmaddwd ymm2, ymm0, ymm1", "vpaddd ymm10, ymm10, ymm2",
            "vpmaddwd ymm3, ymm0, ymm1", "vpaddd ymm11, ymm11, ymm3",
            "vpmaddwd ymm2, ymm0, ymm1", "vpaddd ymm12, ymm12, ymm2",
            "vpmaddwd ymm3, ymm0, ymm1", "vpaddd ymm13, ymm13, ymm3",
            "vpmaddwd ymm2, ymm0, ymm1", "vpaddd ymm14, ymm14, ymm2",
            "vpmaddwd ymm3, ymm0, ymm1", "vpaddd ymm15, ymm15, ymm3",
            "dec {n}",
            "jnz 2b",
            n = inout(reg) iters => _,
            out("ymm0") _, out("ymm1") _, out("ymm2") _, out("ymm3") _,
            out("ymm4") _, out("ymm5") _, out("ymm6") _, out("ymm7") _,
            out("ymm8") _, out("ymm9") _, out("ymm10") _, out("ymm11") _,
            out("ymm12") _, out("ymm13") _, out("ymm14") _, out("ymm15") _,
            options(nostack, nomem),
        );
    }
}

fn peak(c: &mut Criterion) {
    #[cfg(target_arch = "x86_64")]
    {
        if !std::is_x86_feature_detected!("avx2") {
            eprintln!("peak: this CPU has no AVX2, nothing to measure");
            return;
        }
        let mut g = c.benchmark_group("peak");
        g.throughput(Throughput::Elements(ITERS * 12 * 16));
        // SAFETY: AVX2 detected above.
        g.bench_function("vpmaddwd_vpaddd_ymm_1core", |b| {
            b.iter(|| unsafe { madd_loop(core::hint::black_box(ITERS)) })
        });
        g.finish();
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = c;
}

criterion_group!(benches, peak);
criterion_main!(benches);
