//! The `conv2d` part kernel of every path this CPU runs (`Kernels::available()`: AVX2, NEON, the
//! dot product) against the OHWI reference's full call, byte for byte: random shapes (1x1 to 7x7,
//! 1x5, 5x1, strides, dilations, padding on every side, 1x1 maps, channel counts that are not
//! multiples of 4, 8 or 16, tiny and large `in_c`), zero points at the ends, extreme codes
//! (−128/127) and weights (±127), multipliers over the whole valid range (the fast and the 64-bit
//! epilogue, zero multipliers, saturating ones), output parts split at arbitrary pixels on stale
//! scratch, many output channels on a tiny reduction (the scratch without the constants table),
//! the network's widest reduction, nonzero layout padding, and bad calls giving the reference's
//! errors with nothing written. Each property also runs on the reference's packed part variant
//! alone (the packed reference equals the OHWI one), with fewer cases under emulation.
//!
//! The Winograd part kernels (`conv2d_winograd`) are held to the same direct reference, with the
//! scalar Winograd algorithm beside them, at the exactness bound and on bad calls.
//!
//! Run: `cargo test -p ctadepth-runtime --features std --test paths conv2d:: -- --nocapture`
//! (prints the paths tested).

use crate::support::conv2d_cases::{
    bound_case, case, check_case, check_winograd_case, check_winograd_parts, plain_case, random_case, reference_ohwi,
    run_path, scratch_need, wide_case, wide_reduction_cases, winograd_case, winograd_items, Case,
};
use crate::support::paths::{all_paths, property};
use crate::support::rng::Rng;
use ctadepth_runtime::kernels::packed::{pack_weights, PackedLayout};
use ctadepth_runtime::kernels::path::{KernelChoice, Kernels};
use ctadepth_runtime::kernels::reference::winograd::{
    check_winograd_bound, check_winograd_weights, WinogradConv2dParams, WinogradLayout,
};
use ctadepth_runtime::kernels::reference::{check_packed_weights, PackedConv2dParams};
use ctadepth_runtime::kernels::scratch::conv2d_winograd_bytes;
use ctadepth_runtime::kernels::{Buffer, Conv2dShape, KernelError, OutputRange, Padding};
use ctadepth_runtime::quant::Multiplier;
use proptest::prelude::*;

/// The plain cases: full-range data, `in_c` up to 37, multipliers `from_real` near `2^exp`.
#[test]
fn conv2d_plain_cases_match_reference() {
    property((300, 300), plain_case(), |c, paths| {
        check_case(c, paths);
    });
}

/// The full cases: `in_c` up to 140, every multiplier kind, bias near the accumulator bound,
/// small data, any scratch fill.
#[test]
fn conv2d_full_cases_match_reference() {
    property((256, 256), case(), |c, paths| {
        check_case(c, paths);
    });
}

/// Tiny reductions to many output channels (the constants table does not fit the scratch).
#[test]
fn conv2d_many_channels_tiny_reduction() {
    property((256, 256), wide_case(), |c, paths| {
        check_case(c, paths);
    });
}

/// The network's biggest reduction (the PPM bottleneck, 3x3 over 1536 channels) with all-extreme
/// codes: the accumulator bound holds and every path still equals the reference.
#[test]
fn conv2d_wide_reduction_extremes() {
    let paths = all_paths();
    for fill in [0x5a, 0x80] {
        for c in wide_reduction_cases(fill) {
            assert!(check_case(&c, &paths), "the accumulator bound refused {:?}", c.shape);
        }
    }
}

/// Weights of −128 and sums that could overflow are refused by the packed check as by the OHWI
/// kernel.
#[test]
fn packed_checks_refuse_bad_weights() {
    let shape = Conv2dShape::new(2, 2, 3, 2, 1, 1);
    let mut weights = vec![1i8; 6];
    weights[4] = i8::MIN;
    let layout = PackedLayout::of(&shape).unwrap();
    let mut p = vec![0i8; layout.len().unwrap()];
    pack_weights(&layout, &weights, &mut p).unwrap();
    let m = [Multiplier::from_real(0.5).unwrap(); 2];
    let params = PackedConv2dParams {
        weights: &p,
        bias: &[0, 0],
        multipliers: &m,
        input_zero_point: 0,
        output_zero_point: 0,
        range: OutputRange::FULL,
    };
    assert_eq!(
        check_packed_weights(&shape, &params),
        Err(KernelError::WeightOutOfRange { index: 4 })
    );
    let ones = vec![1i8; p.len()];
    let big = PackedConv2dParams {
        weights: &ones,
        bias: &[i32::MAX - 10, 0],
        ..params
    };
    assert_eq!(
        check_packed_weights(&shape, &big),
        Err(KernelError::AccumulatorOverflow { channel: 0 })
    );
}

/// Every bad call gets the reference's error (the reference needs no scratch, so the SIMD paths
/// get the scratch they need); a scratch below `conv2d_bytes` is `ScratchTooSmall`; and nothing is
/// written before the checks.
#[test]
fn conv2d_refuses_bad_calls() {
    let paths = all_paths();
    let shape = Conv2dShape::new(3, 3, 5, 18, 3, 3).with_padding(Padding::hw(1, 1));
    let layout = PackedLayout::of(&shape).unwrap();
    let ohwi = vec![3i8; 18 * 45];
    let mut w = vec![0i8; layout.len().unwrap()];
    pack_weights(&layout, &ohwi, &mut w).unwrap();
    let bias = vec![7i32; 18];
    let m = vec![Multiplier::from_real(0.01).unwrap(); 18];
    let good = PackedConv2dParams {
        weights: &w,
        bias: &bias,
        multipliers: &m,
        input_zero_point: 3,
        output_zero_point: -2,
        range: OutputRange::FULL,
    };
    let input = vec![1i8; 45];
    let mut bad_m = m.clone();
    bad_m[5] = Multiplier { mantissa: 5, shift: 0 };
    let bad_params = [
        PackedConv2dParams {
            weights: &w[1..],
            ..good
        },
        PackedConv2dParams {
            bias: &bias[1..],
            ..good
        },
        PackedConv2dParams {
            multipliers: &m[1..],
            ..good
        },
        PackedConv2dParams {
            multipliers: &bad_m,
            ..good
        },
        PackedConv2dParams {
            input_zero_point: 128,
            ..good
        },
        PackedConv2dParams {
            output_zero_point: -129,
            ..good
        },
        PackedConv2dParams {
            range: OutputRange { lo: 5, hi: 4 },
            ..good
        },
        PackedConv2dParams {
            range: OutputRange { lo: -129, hi: 4 },
            ..good
        },
    ];
    type Call<'a> = (
        &'a PackedConv2dParams<'a>,
        &'a [i8],
        std::ops::Range<usize>,
        usize,
        Conv2dShape,
    );
    let mut calls: Vec<Call<'_>> = bad_params
        .iter()
        .map(|p| (p, &input[..], 0..9, 9 * 18, shape))
        .collect();
    calls.push((&good, &input[1..], 0..9, 9 * 18, shape)); // short input
    calls.push((&good, &input[..], 0..9, 9 * 18 - 1, shape)); // short output
    calls.push((&good, &input[..], 3..10, 7 * 18, shape)); // part past the end
    #[allow(clippy::reversed_empty_ranges)]
    let reversed = 5..4;
    calls.push((&good, &input[..], reversed, 0, shape));
    calls.push((&good, &input[..], 0..9, 9 * 18, Conv2dShape { in_c: 0, ..shape }));
    calls.push((&good, &input[..], 0..9, 9 * 18, Conv2dShape { stride_w: 0, ..shape }));
    calls.push((&good, &input[..], 0..9, 9 * 18, Conv2dShape { kernel_h: 9, ..shape }));
    for (p, x, r, out_len, sh) in calls {
        let want = crate::support::paths::same_as_reference("conv2d bad call", &paths, (out_len, 0x11i8), |k, o| {
            let mut scratch = vec![0u8; scratch_need(k, &sh)];
            (k.table().conv2d)(&sh, p, x, r.clone(), o, &mut scratch)
        });
        assert!(want.is_err(), "{sh:?} {r:?}: the reference accepts the call");
    }
    for &k in &paths {
        let need = scratch_need(k, &shape);
        // Scratch one byte short.
        let mut out = vec![0x11i8; 4 * 18];
        if need > 0 {
            let mut small = vec![0u8; need - 1];
            assert_eq!(
                (k.table().conv2d)(&shape, &good, &input, 2..6, &mut out, &mut small),
                Err(KernelError::ScratchTooSmall {
                    required: need,
                    actual: need - 1,
                }),
                "{}",
                k.name()
            );
            assert!(out.iter().all(|&b| b == 0x11), "{}", k.name());
        }
        // An empty part and a longer scratch are fine, and the good call equals the reference.
        let mut want = vec![0i8; 4 * 18];
        (Kernels::REFERENCE.table().conv2d)(&shape, &good, &input, 2..6, &mut want, &mut []).unwrap();
        let mut big = vec![0x7fu8; need + 100];
        (k.table().conv2d)(&shape, &good, &input, 4..4, &mut [], &mut big).unwrap();
        (k.table().conv2d)(&shape, &good, &input, 2..6, &mut out, &mut big).unwrap();
        assert_eq!(out, want, "{}", k.name());
    }
}

/// Nonzero bytes in the layout padding (taps past `K`, channels past `out_c`) change nothing:
/// the reference never reads them, and neither do the other paths' results.
#[test]
fn conv2d_ignores_layout_padding() {
    let paths = all_paths();
    for (shape, seed) in [
        (Conv2dShape::new(4, 5, 3, 5, 3, 3).with_padding(Padding::hw(1, 1)), 3u64),
        (Conv2dShape::new(3, 3, 7, 21, 1, 1), 5),
        (Conv2dShape::new(5, 4, 2, 17, 1, 5).with_padding(Padding::hw(0, 2)), 9),
    ] {
        let mut rng = Rng::new(seed);
        let mut weight = || ((rng.u32() % 255) as i32 - 127) as i8;
        let layout = PackedLayout::of(&shape).unwrap();
        let k = layout.k;
        let ohwi: Vec<i8> = (0..shape.out_c * k).map(|_| weight()).collect();
        let mut w = vec![0i8; layout.len().unwrap()];
        pack_weights(&layout, &ohwi, &mut w).unwrap();
        // Garbage (but never −128) into every padding byte.
        let mut real = vec![false; w.len()];
        for c in 0..shape.out_c {
            for kk in 0..k {
                real[layout.index(c, kk)] = true;
            }
        }
        for (b, r) in w.iter_mut().zip(&real) {
            if !r {
                *b = weight();
            }
        }
        let input: Vec<i8> = (0..shape.input_len().unwrap()).map(|_| rng.u32() as i8).collect();
        let c = Case {
            shape,
            input,
            weights: ohwi,
            bias: (0..shape.out_c).map(|_| (rng.u32() % 2001) as i32 - 1000).collect(),
            multipliers: vec![Multiplier::from_real(0.003).unwrap(); shape.out_c],
            z_in: -7,
            z_out: 4,
            relu: false,
            split: 0.3,
            fill: 0,
        };
        let want = reference_ohwi(&c).unwrap();
        for &k in &paths {
            assert_eq!(run_path(&c, &w, k).as_ref(), Some(&want), "{}", k.name());
        }
    }
}

/// The paths this CPU runs: the reference first, each once, each selectable by its name; on Arm64
/// NEON always (every Arm64 CPU has it), and the dot product reported when the CPU lacks it (its
/// kernels then go untested).
#[test]
fn paths_this_cpu_runs() {
    let paths: Vec<Kernels> = Kernels::available().collect();
    assert!(paths[0].is_reference());
    for (i, k) in paths.iter().enumerate() {
        assert_eq!(k.is_reference(), i == 0, "{}", k.name());
        assert!(paths[..i].iter().all(|p| p.name() != k.name()), "{} twice", k.name());
        let choice = KernelChoice::parse(k.name()).unwrap();
        assert_eq!(Kernels::select(choice).unwrap().name(), k.name());
    }
    let names: Vec<&str> = paths.iter().map(Kernels::name).collect();
    println!("paths this CPU runs: {}", names.join(", "));
    #[cfg(target_arch = "aarch64")]
    {
        assert!(names.contains(&"neon"), "an Arm64 CPU without NEON");
        if let Err(e) = Kernels::select(KernelChoice::Dotprod) {
            println!("dotprod path unavailable ({e}): its kernels are not tested on this CPU");
        }
    }
}

/// Winograd `F(2×2, 3×3)` (`conv2d_winograd`) on every path, and the scalar Winograd algorithm,
/// against the direct OHWI reference: random 3x3 stride-1 shapes, maps smaller than a tile and of
/// odd sides, padding 0..=2 on each side, extreme codes, zero points and weights.
#[test]
fn conv2d_winograd_cases_match_reference() {
    property((256, 256), winograd_case(), |c, paths| {
        check_winograd_case(c, paths);
    });
}

/// Winograd on every path with the output split into 1 to 7 parts at arbitrary pixels (inside a
/// tile, inside a row of tiles, parts of one pixel, empty parts) on stale scratch: the parts
/// together give the direct reference's bytes.
#[test]
fn conv2d_winograd_parts_match_reference() {
    let cuts = prop::collection::vec(any::<usize>(), 0..=6);
    property((96, 96), (winograd_case(), cuts), |(c, cuts), paths| {
        check_winograd_parts(c, cuts, paths);
    });
}

/// At the channel count the bound allows for any weights (3669 input channels of ±127, extreme
/// codes at the widest zero point), every path still equals the direct reference; one more input
/// channel fails the bound, and the converter's check refuses it.
#[test]
fn conv2d_winograd_at_its_bound() {
    let paths = all_paths();
    for (x, w, z_in) in [(-128i8, 127i8, 127), (127, -127, -128), (-128, -127, 127)] {
        let shape = Conv2dShape::new(3, 2, 3669, 2, 3, 3).with_padding(Padding::hw(1, 1));
        let k = 9 * 3669;
        let weights = (0..2 * k).map(|i| if i % 5 == 0 { -w } else { w }).collect();
        let c = bound_case(shape, x, weights, z_in, 0);
        assert!(
            check_winograd_case(&c, &paths),
            "the accumulator bound refused {shape:?}"
        );
    }
    let shape = Conv2dShape::new(2, 2, 3670, 1, 3, 3).with_padding(Padding::hw(1, 1));
    let layout = PackedLayout::of(&shape).unwrap();
    let mut w = vec![0i8; layout.len().unwrap()];
    pack_weights(&layout, &vec![127i8; 9 * 3670], &mut w).unwrap();
    assert_eq!(
        check_winograd_bound(&shape, &w),
        Err(KernelError::WinogradBound { channel: 0 })
    );
    // One weight less at 127 (Σ|w| = 2^22 − 1 ... below the limit) passes.
    let mut w2 = vec![127i8; 9 * 3670];
    let excess = (9 * 3670 * 127 - ((1usize << 22) - 1)) as i32;
    let mut left = excess;
    for v in w2.iter_mut() {
        let cut = left.min(127);
        *v = (127 - cut) as i8;
        left -= cut;
        if left == 0 {
            break;
        }
    }
    pack_weights(&layout, &w2, &mut w).unwrap();
    assert_eq!(check_winograd_bound(&shape, &w), Ok(()));
}

/// A Winograd call on a shape that is not 3x3 stride 1 is refused on every path, and transformed
/// weights or a bias that are not the transforms of the direct ones are refused by the blob check.
#[test]
fn conv2d_winograd_refuses_bad_calls() {
    let paths = all_paths();
    let shape = Conv2dShape::new(4, 5, 6, 9, 3, 3).with_padding(Padding::hw(1, 1));
    let c = random_case(shape, 11);
    assert!(check_winograd_case(&c, &paths));
    let packed = crate::support::conv2d_cases::packed(&c);
    let (tw, tb) = winograd_items(&c, &packed);
    let good = WinogradConv2dParams {
        direct: crate::support::conv2d_cases::params(&c, &packed),
        weights: &tw,
        bias: &tb,
    };
    for bad in [shape.with_stride(2, 1), shape.with_dilation(1, 2)] {
        for &k in &paths {
            let mut out = vec![0x11i8; 9];
            let mut scratch = vec![0u8; conv2d_winograd_bytes(&shape)];
            assert_eq!(
                (k.table().conv2d_winograd)(&bad, &good, &c.input, 0..1, &mut out, &mut scratch),
                Err(KernelError::NotWinograd),
                "{}",
                k.name()
            );
            assert!(out.iter().all(|&b| b == 0x11));
        }
    }
    for &k in &paths {
        let need = if k.is_reference() {
            0
        } else {
            conv2d_winograd_bytes(&shape)
        };
        let mut out = vec![0x11i8; 2 * 9];
        let short = PackedConv2dParams { ..good.direct };
        let p = WinogradConv2dParams {
            weights: &tw[1..],
            direct: short,
            ..good
        };
        let mut scratch = vec![0u8; need];
        assert!(matches!(
            (k.table().conv2d_winograd)(&shape, &p, &c.input, 0..2, &mut out, &mut scratch),
            Err(KernelError::BufferLength { .. })
        ));
        if need > 0 {
            let mut small = vec![0u8; need - 1];
            assert_eq!(
                (k.table().conv2d_winograd)(&shape, &good, &c.input, 0..2, &mut out, &mut small),
                Err(KernelError::ScratchTooSmall {
                    required: need,
                    actual: need - 1
                })
            );
        }
        assert!(out.iter().all(|&b| b == 0x11), "{}", k.name());
    }
    let mut tw2 = tw.clone();
    tw2[WinogradLayout::of(&shape).index(5, 3, 2)] += 1;
    let p = WinogradConv2dParams { weights: &tw2, ..good };
    assert!(matches!(
        check_winograd_weights(&shape, &p),
        Err(KernelError::WinogradMismatch { .. })
    ));
    let mut tb2 = tb.clone();
    tb2[4] ^= 1;
    let p = WinogradConv2dParams { bias: &tb2, ..good };
    assert_eq!(
        check_winograd_weights(&shape, &p),
        Err(KernelError::WinogradMismatch {
            buffer: Buffer::TransformedBias,
            index: 4
        })
    );
}
