//! Kernel micro-benchmarks on the network's real shapes: the `paper` preset's 1/8 grid (40×120,
//! 320×960 input) and the `tiny` preset's 12×36 grid (96×288 input), reference against the
//! fastest SIMD path this CPU has (`avx2`, `dotprod` or `neon`, through its part-kernel table;
//! skipped on CPUs without one).
//!
//! Throughput: convolutions and attention products report `Throughput::Elements(MACs)`, so the
//! `Melem/s` / `Gelem/s` criterion prints are millions / billions of multiply-accumulates per
//! second. Elementwise kernels and the warp report elements (output values) per second.
//!
//! Data is random but valid: weights in `[-127, 127]`, multipliers log-uniform in `[1e-3, 0.5]`,
//! biases small enough that no accumulator can overflow (every conv passes
//! `check_packed_weights`, as a blob's do).
//!
//! Run: `cargo bench --bench kernels` (all), `cargo bench --bench kernels -- conv/paper` (a
//! filter), and for a quick smoke run `-- --warm-up-time 0.2 --measurement-time 0.5 <filter>`.

use std::hint::black_box;
use std::time::Duration;

use criterion::measurement::WallTime;
use criterion::{criterion_group, criterion_main, BenchmarkGroup, Criterion, Throughput};

use ctadepth_runtime::kernels::packed::{pack_weights, PackedLayout};
use ctadepth_runtime::kernels::reference::attention::{
    attention_apply_s8_rows, attention_matrix_s8_rows, attention_matrix_scratch_bytes, window_attention_s8_rows,
    window_attention_scratch_bytes, AttentionApplyParams, AttentionMatrixParams, AttentionShape, WindowAttentionParams,
    WindowAttentionShape,
};
use ctadepth_runtime::kernels::reference::softmax::{logit_multiplier, prob_output_multiplier, MASK_LOGIT};
use ctadepth_runtime::kernels::reference::warp::{
    squared_diff_mean_s8, warp_s8, SquaredDiffMeanParams, WarpParams, WarpShape,
};
use ctadepth_runtime::kernels::reference::{
    add_s8, check_packed_weights, conv2d_s8_packed_rows, gru_update_q15, mul_q15, AddParams, PackedConv2dParams,
};
use ctadepth_runtime::kernels::scratch::conv2d_bytes;
use ctadepth_runtime::kernels::{Conv2dShape, ElementwiseShape, OutputRange, Padding};
use ctadepth_runtime::quant::Multiplier;

use ctadepth_runtime::kernels::path::Kernels;
use ctadepth_runtime::kernels::scratch::{
    attention_apply_packed_bytes, attention_matrix_packed_bytes, window_attention_packed_bytes,
};
use ctadepth_runtime::kernels::table::PartKernels;

/// The fastest SIMD path's part kernels (`avx2` on x86-64, `dotprod` or `neon` on Arm64), or
/// `None` (no SIMD benches) on CPUs without one. Its benchmark ids carry the path's name.
fn simd() -> Option<&'static PartKernels> {
    Kernels::available()
        .filter(|k| !k.is_reference())
        .last()
        .map(|k| k.table())
}

/// SplitMix64: deterministic data without a `rand` dependency.
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[lo, hi]`.
    fn int(&mut self, lo: i64, hi: i64) -> i64 {
        lo + (self.next_u64() % (hi - lo + 1) as u64) as i64
    }

    /// Uniform in `[0, 1)`.
    fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    fn i8s(&mut self, n: usize, lo: i8, hi: i8) -> Vec<i8> {
        (0..n).map(|_| self.int(lo as i64, hi as i64) as i8).collect()
    }

    fn i16s(&mut self, n: usize, lo: i16, hi: i16) -> Vec<i16> {
        (0..n).map(|_| self.int(lo as i64, hi as i64) as i16).collect()
    }

    /// A requantization multiplier, log-uniform in `[1e-3, 0.5]`.
    fn multiplier(&mut self) -> Multiplier {
        let (lo, hi) = (1e-3f64.ln(), 0.5f64.ln());
        Multiplier::from_real((lo + self.unit() * (hi - lo)).exp()).expect("valid multiplier")
    }
}

// ---------------------------------------------------------------------------------------------
// Convolutions

struct ConvCase {
    name: &'static str,
    shape: Conv2dShape,
}

const fn conv(name: &'static str, shape: Conv2dShape) -> ConvCase {
    ConvCase { name, shape }
}

/// Network convolutions (`shared/spec/architecture.md`): the refinement at the 1/8 grid, the
/// ResNet stem and the PPM bottleneck, in the `paper` widths and the `tiny` ones (÷ 4).
fn conv_cases() -> Vec<ConvCase> {
    let p1 = Padding::symmetric(1);
    vec![
        // paper, 1/8 grid 40×120
        conv(
            "paper_3x3_128to128_40x120",
            Conv2dShape::new(40, 120, 128, 128, 3, 3).with_padding(p1),
        ),
        conv(
            "paper_3x3_256to128_40x120",
            Conv2dShape::new(40, 120, 256, 128, 3, 3).with_padding(p1),
        ),
        conv(
            "paper_1x5_288to128_40x120",
            Conv2dShape::new(40, 120, 288, 128, 1, 5).with_padding(Padding::hw(0, 2)),
        ),
        conv(
            "paper_5x1_288to128_40x120",
            Conv2dShape::new(40, 120, 288, 128, 5, 1).with_padding(Padding::hw(2, 0)),
        ),
        conv("paper_1x1_128to128_40x120", Conv2dShape::new(40, 120, 128, 128, 1, 1)),
        conv("paper_1x1_256to576_40x120", Conv2dShape::new(40, 120, 256, 576, 1, 1)),
        conv(
            "paper_stem_7x7s2_3to64_320x960",
            Conv2dShape::new(320, 960, 3, 64, 7, 7)
                .with_stride(2, 2)
                .with_padding(Padding::symmetric(3)),
        ),
        conv(
            "paper_ppm_3x3_1536to256_10x30",
            Conv2dShape::new(10, 30, 1536, 256, 3, 3).with_padding(p1),
        ),
        // tiny, 1/8 grid 12×36
        conv(
            "tiny_3x3_32to32_12x36",
            Conv2dShape::new(12, 36, 32, 32, 3, 3).with_padding(p1),
        ),
        conv(
            "tiny_3x3_64to32_12x36",
            Conv2dShape::new(12, 36, 64, 32, 3, 3).with_padding(p1),
        ),
        conv(
            "tiny_1x5_72to32_12x36",
            Conv2dShape::new(12, 36, 72, 32, 1, 5).with_padding(Padding::hw(0, 2)),
        ),
        conv(
            "tiny_5x1_72to32_12x36",
            Conv2dShape::new(12, 36, 72, 32, 5, 1).with_padding(Padding::hw(2, 0)),
        ),
        conv("tiny_1x1_32to32_12x36", Conv2dShape::new(12, 36, 32, 32, 1, 1)),
        conv(
            "tiny_stem_7x7s2_3to16_96x288",
            Conv2dShape::new(96, 288, 3, 16, 7, 7)
                .with_stride(2, 2)
                .with_padding(Padding::symmetric(3)),
        ),
        conv(
            "tiny_ppm_3x3_384to64_3x9",
            Conv2dShape::new(3, 9, 384, 64, 3, 3).with_padding(p1),
        ),
    ]
}

fn bench_conv(c: &mut Criterion) {
    let mut rng = Rng(0xC0FF_EE00);
    for case in conv_cases() {
        let shape = case.shape;
        let layout = PackedLayout::of(&shape).expect("layout");
        let (out_h, out_w) = shape.output_dims().expect("output dims");
        let pixels = out_h * out_w;
        let input = rng.i8s(shape.input_len().expect("input len"), i8::MIN, i8::MAX);
        let ohwi = rng.i8s(shape.out_c * layout.k, -127, 127);
        let mut packed = vec![0i8; layout.len().expect("packed len")];
        pack_weights(&layout, &ohwi, &mut packed).expect("pack");
        let bias: Vec<i32> = (0..shape.out_c).map(|_| rng.int(-4096, 4096) as i32).collect();
        let multipliers: Vec<Multiplier> = (0..shape.out_c).map(|_| rng.multiplier()).collect();
        let z_out = rng.int(-16, 16) as i32;
        let params = PackedConv2dParams {
            weights: &packed,
            bias: &bias,
            multipliers: &multipliers,
            input_zero_point: rng.int(-16, 16) as i32,
            output_zero_point: z_out,
            range: OutputRange::relu(z_out),
        };
        check_packed_weights(&shape, &params).expect("weights a blob could hold");
        let mut output = vec![0i8; pixels * shape.out_c];
        let mut scratch = vec![0u8; conv2d_bytes(&shape)];
        let macs = (pixels * shape.out_c * layout.k) as u64;

        let mut group = c.benchmark_group(format!("conv/{}", case.name));
        group.throughput(Throughput::Elements(macs)); // elements = MACs
        group.bench_function("reference", |b| {
            b.iter(|| {
                conv2d_s8_packed_rows(&shape, &params, black_box(&input), 0..pixels, &mut output, &mut scratch)
                    .expect("conv");
                black_box(&output);
            })
        });
        if let Some(cpu) = simd() {
            group.bench_function(cpu.name, |b| {
                b.iter(|| {
                    (cpu.conv2d)(&shape, &params, black_box(&input), 0..pixels, &mut output, &mut scratch)
                        .expect("conv");
                    black_box(&output);
                })
            });
        }
        group.finish();
    }
}

// ---------------------------------------------------------------------------------------------
// CTA attention (matrix and application) and window attention

/// A valid attention matrix for the rows `rows` of an `N × N` matrix: entries uniform in
/// `[0, 2 · 65535 / N]`, so each row sums to about 65535 like a softmax row (the cost of the
/// application does not depend on the values). Rows outside `rows` stay 0.
fn attention_matrix_for(rng: &mut Rng, n: usize, rows: core::ops::Range<usize>) -> Vec<u16> {
    let hi = (2 * 65535 / n as i64).max(1);
    let mut a = vec![0u16; n * n];
    for p in &mut a[rows.start * n..rows.end * n] {
        *p = rng.int(0, hi) as u16;
    }
    a
}

/// `(name, grid h, grid w, channels, rows computed)`: the tiny grid whole, the paper grid on a
/// part of its rows (two grid rows, 240 of the 4800 queries: every query row costs the same, and
/// a whole 4800 × 4800 reference call takes seconds).
const ATTENTION_CASES: [(&str, usize, usize, usize, usize); 3] = [
    ("tiny_N432_c32", 12, 36, 32, 432),
    ("N432_c128", 12, 36, 128, 432),
    ("paper_N4800_c128_rows240", 40, 120, 128, 240),
];

fn bench_attention_matrix(c: &mut Criterion) {
    let mut rng = Rng(0xA77E_0001);
    for (name, h, w, d, rows) in ATTENTION_CASES {
        let shape = AttentionShape::new(h, w, d);
        let n = h * w;
        let q = rng.i8s(n * d, i8::MIN, i8::MAX);
        let k = rng.i8s(n * d, i8::MIN, i8::MAX);
        let params = AttentionMatrixParams {
            q_zero_point: 3,
            k_zero_point: -5,
            logit_multiplier: logit_multiplier(1.0 / (d as f64).sqrt(), 0.05, 0.05).expect("multiplier"),
        };
        let mut a = vec![0u16; rows * n];
        let mut group = c.benchmark_group(format!("attention_matrix/{name}"));
        group.throughput(Throughput::Elements((rows * n * d) as u64)); // elements = MACs of Q·Kᵀ
        let mut scratch = vec![0u8; attention_matrix_scratch_bytes(&shape)];
        group.bench_function("reference", |b| {
            b.iter(|| {
                attention_matrix_s8_rows(&shape, &params, black_box(&q), &k, 0..rows, &mut a, &mut scratch)
                    .expect("attention matrix");
                black_box(&a);
            })
        });
        if let Some(cpu) = simd() {
            let mut scratch = vec![0u8; attention_matrix_packed_bytes(&shape)];
            group.bench_function(cpu.name, |b| {
                b.iter(|| {
                    (cpu.attention_matrix)(&shape, &params, black_box(&q), &k, 0..rows, &mut a, &mut scratch)
                        .expect("attention matrix");
                    black_box(&a);
                })
            });
        }
        group.finish();
    }
}

fn bench_attention_apply(c: &mut Criterion) {
    let mut rng = Rng(0xA77E_0002);
    for (name, h, w, ch, rows) in ATTENTION_CASES {
        let shape = AttentionShape::new(h, w, ch);
        let n = h * w;
        let a = attention_matrix_for(&mut rng, n, 0..rows);
        let v = rng.i8s(n * ch, i8::MIN, i8::MAX);
        let params = AttentionApplyParams {
            v_zero_point: 2,
            output_zero_point: -1,
            output_multiplier: prob_output_multiplier(0.05, 0.04).expect("multiplier"),
            range: OutputRange::FULL,
        };
        let mut out = vec![0i8; rows * ch];
        let mut group = c.benchmark_group(format!("attention_apply/{name}"));
        group.throughput(Throughput::Elements((rows * n * ch) as u64)); // elements = MACs of A·V
        group.bench_function("reference", |b| {
            b.iter(|| {
                attention_apply_s8_rows(&shape, &params, black_box(&a), &v, 0..rows, &mut out, &mut [])
                    .expect("attention apply");
                black_box(&out);
            })
        });
        if let Some(cpu) = simd() {
            let mut scratch = vec![0u8; attention_apply_packed_bytes(&shape)];
            group.bench_function(cpu.name, |b| {
                b.iter(|| {
                    (cpu.attention_apply)(&shape, &params, black_box(&a), &v, 0..rows, &mut out, &mut scratch)
                        .expect("attention apply");
                    black_box(&out);
                })
            });
        }
        group.finish();
    }
}

/// MAE level L2 (the 1/8 level) window attention, 7×7 windows, W-MSA and SW-MSA (shift 3):
/// paper E = 128, 4 heads on the 40×120 map padded to 42×126; tiny E = 32, 4 heads on 12×36
/// padded to 14×42.
fn bench_window_attention(c: &mut Criterion) {
    let mut rng = Rng(0xA77E_0003);
    let cases: [(&str, usize, usize, usize, usize); 2] = [
        ("paper_L2_42x126_e128_h4", 42, 126, 128, 4),
        ("tiny_L2_14x42_e32_h4", 14, 42, 32, 4),
    ];
    for (name, hp, wp, e, heads) in cases {
        for shift in [0usize, 3] {
            let shape = WindowAttentionShape::new(hp, wp, e, heads, 7).with_shift(shift);
            let hd = e / heads;
            let qk = rng.i8s(hp * wp * 2 * e, i8::MIN, i8::MAX);
            let v = rng.i8s(hp * wp * e, i8::MIN, i8::MAX);
            let bias: Vec<i32> = (0..shape.bias_len().expect("bias len"))
                .map(|_| rng.int(-2048, 2048) as i32)
                .collect();
            let params = WindowAttentionParams {
                bias: &bias,
                qk_zero_point: 1,
                v_zero_point: -2,
                output_zero_point: 3,
                logit_multiplier: logit_multiplier(1.0 / (hd as f64).sqrt(), 0.04, 0.04).expect("multiplier"),
                output_multiplier: prob_output_multiplier(0.05, 0.04).expect("multiplier"),
                mask_logit: MASK_LOGIT,
                range: OutputRange::FULL,
            };
            let mut out = vec![0i8; hp * wp * e];
            // Per token and head: 49 keys × hd for q·k plus 49 × hd for p·v.
            let macs = (hp * wp * heads * 2 * 49 * hd) as u64;
            let mut group = c.benchmark_group(format!("window_attention/{name}_shift{shift}"));
            group.throughput(Throughput::Elements(macs)); // elements = MACs (q·k and p·v)
            let mut scratch = vec![0u8; window_attention_scratch_bytes(&shape)];
            group.bench_function("reference", |b| {
                b.iter(|| {
                    window_attention_s8_rows(&shape, &params, black_box(&qk), &v, 0..hp, &mut out, &mut scratch)
                        .expect("window attention");
                    black_box(&out);
                })
            });
            if let Some(cpu) = simd() {
                let mut scratch = vec![0u8; window_attention_packed_bytes(&shape)];
                group.bench_function(cpu.name, |b| {
                    b.iter(|| {
                        (cpu.window_attention)(&shape, &params, black_box(&qk), &v, 0..hp, &mut out, &mut scratch)
                            .expect("window attention");
                        black_box(&out);
                    })
                });
            }
            group.finish();
        }
    }
}

// ---------------------------------------------------------------------------------------------
// GRU / elementwise and the warp (reference only: no optimized variants yet)

/// The paper's 1/8-grid state, 40 × 120 × 128.
const PAPER_GRID: (usize, usize, usize) = (40, 120, 128);

fn elementwise_group<'c>(c: &'c mut Criterion, name: &str, len: usize) -> BenchmarkGroup<'c, WallTime> {
    let mut group = c.benchmark_group(name.to_string());
    group.throughput(Throughput::Elements(len as u64)); // elements = output values
    group
}

fn bench_elementwise(c: &mut Criterion) {
    let mut rng = Rng(0xE1E7_0001);
    let (h, w, ch) = PAPER_GRID;
    let len = h * w * ch;
    let shape = ElementwiseShape::new(len);
    // Q15 hidden state and candidate in [-1, 1), update gate in [0, 1].
    let hidden = rng.i16s(len, i16::MIN, i16::MAX);
    let gate = rng.i16s(len, 0, i16::MAX);
    let cand = rng.i16s(len, i16::MIN, i16::MAX);
    let mut out16 = vec![0i16; len];

    let mut group = elementwise_group(c, "gru_update_q15/paper_40x120x128", len);
    group.bench_function("reference", |b| {
        b.iter(|| {
            gru_update_q15(&shape, black_box(&hidden), &gate, &cand, &mut out16, &mut []).expect("gru update");
            black_box(&out16);
        })
    });
    group.finish();

    let mut group = elementwise_group(c, "mul_q15/paper_40x120x128", len);
    group.bench_function("reference", |b| {
        b.iter(|| {
            mul_q15(&shape, black_box(&gate), &hidden, &mut out16, &mut []).expect("mul q15");
            black_box(&out16);
        })
    });
    group.finish();

    let a = rng.i8s(len, i8::MIN, i8::MAX);
    let bb = rng.i8s(len, i8::MIN, i8::MAX);
    let params = AddParams::from_scales(0.05, 3, 0.04, -5, 0.06, 1).expect("add params");
    let mut out8 = vec![0i8; len];
    let mut group = elementwise_group(c, "add_s8/paper_40x120x128", len);
    group.bench_function("reference", |b| {
        b.iter(|| {
            add_s8(&shape, &params, black_box(&a), &bb, &mut out8, &mut []).expect("add");
            black_box(&out8);
        })
    });
    group.finish();
}

fn bench_warp(c: &mut Criterion) {
    let mut rng = Rng(0x3A7F_0001);
    let (h, w, ch) = PAPER_GRID;
    let len = h * w * ch;
    let shape = WarpShape::new(h, w, ch);
    let feature = rng.i8s(len, i8::MIN, i8::MAX);
    // Inverse depth in about [0.1, 0.9] (codes at scale 2^-15), a small camera motion, the
    // intrinsics of the 320×960 input (the kernel maps them to the stride-8 grid).
    let inverse_depth = rng.i16s(h * w, 3000, 30000);
    let params = WarpParams::new(-3, 1.0 / 32768.0, 8);
    let pose = [0.05f32, -0.01, 0.1, 0.002, -0.01, 0.003];
    let intrinsics = [560.0f32, 560.0, 480.0, 160.0];
    let mut warped = vec![0i8; len];

    let mut group = elementwise_group(c, "warp_s8/paper_40x120x128", len);
    group.bench_function("reference", |b| {
        b.iter(|| {
            warp_s8(
                &shape,
                &params,
                black_box(&feature),
                &inverse_depth,
                &pose,
                &intrinsics,
                &mut warped,
                &mut [],
            )
            .expect("warp");
            black_box(&warped);
        })
    });
    group.finish();

    // The cost map of two neighbours: mean of the squared differences.
    let w1 = rng.i8s(len, i8::MIN, i8::MAX);
    let w2 = rng.i8s(len, i8::MIN, i8::MAX);
    let params = SquaredDiffMeanParams::from_scales(0.05, 2, 0.02, -128).expect("params");
    let mut cost = vec![0i8; len];
    let mut group = elementwise_group(c, "squared_diff_mean_s8/paper_40x120x128_2frames", len);
    group.bench_function("reference", |b| {
        b.iter(|| {
            squared_diff_mean_s8(&shape, &params, black_box(&feature), &[&w1, &w2], &mut cost, &mut [])
                .expect("squared diff mean");
            black_box(&cost);
        })
    });
    group.finish();
}

fn config() -> Criterion {
    // Few samples: the paper-size reference kernels take up to a second per call, and criterion
    // switches to flat sampling by itself for those. All of these can be overridden on the
    // command line (`--sample-size`, `--warm-up-time`, `--measurement-time`).
    Criterion::default()
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3))
}

criterion_group! {
    name = benches;
    config = config();
    targets = bench_conv, bench_attention_matrix, bench_attention_apply, bench_window_attention, bench_elementwise,
        bench_warp
}
criterion_main!(benches);
