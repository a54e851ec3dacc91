//! The 1-D Winograd `F(4, 5)` (1×5 and 5×1 convolutions, `conv2d_winograd` on their shapes) on
//! every path, and the scalar Winograd algorithm, against the direct OHWI reference byte for
//! byte: random shapes, at the exactness bound, and on bad calls.

use crate::support::conv2d_cases::{bound_case, check_winograd_case, random_case, winograd_1d_case, winograd_items};
use crate::support::paths::{all_paths, property};
use ctadepth_runtime::kernels::packed::{pack_weights, PackedLayout};
use ctadepth_runtime::kernels::reference::winograd::{
    check_winograd_bound, check_winograd_weights, WinogradConv2dParams, WinogradLayout, WinogradVariant,
};
use ctadepth_runtime::kernels::scratch::conv2d_winograd_bytes;
use ctadepth_runtime::kernels::{Buffer, Conv2dShape, KernelError, Padding};

/// Random 1×5 / 5×1 stride-1 shapes (maps smaller than a tile and of sides not a multiple of
/// 4, padding 0..=4 on each side, extreme codes, zero points and weights).
#[test]
fn conv2d_winograd_1d_cases_match_reference() {
    property((256, 256), winograd_1d_case(), |c, paths| {
        assert!(WinogradVariant::of(&c.shape).is_some_and(|v| v.points() == 8));
        check_winograd_case(c, paths);
    });
}

/// The shapes of the 1-D cases: `(1, 5)` or `(5, 1)` kernels over `in_c` channels on a `h × w` map
/// with the GRU's padding (2 on the long axis) and one extra row and column of padding.
fn gru_shape(row: bool, (h, w): (usize, usize), in_c: usize, out_c: usize) -> Conv2dShape {
    let (kh, kw) = if row { (1, 5) } else { (5, 1) };
    let (ph, pw) = if row { (1, 2) } else { (2, 1) };
    Conv2dShape::new(h, w, in_c, out_c, kh, kw).with_padding(Padding::hw(ph, pw))
}

/// At the channel count the bound allows for any weights (1651 input channels of ±127: Σ|w| =
/// 1 048 385 < 2^20), with the Winograd sum at its largest (every weight +127, every code and
/// the padding −128: |16 · S| = 2 147 092 480 < 2^31) and with extreme codes against the widest
/// zero point, every path still equals the direct reference; 1652 channels fail the bound.
#[test]
fn conv2d_winograd_1d_at_its_bound() {
    let paths = all_paths();
    let n = 1651;
    for row in [true, false] {
        for (x, w, z_in, alternate) in [
            (-128i8, 127i8, -128, false),
            (127, 127, 127, false),
            (-128, 127, 127, true),
            (127, -127, -128, true),
        ] {
            let shape = gru_shape(row, (3, 6), n, 2);
            let k = 5 * n;
            let weights = (0..2 * k)
                .map(|i| if alternate && i % 5 == 0 { -w } else { w })
                .collect();
            let c = bound_case(shape, x, weights, z_in, -7);
            assert!(
                check_winograd_case(&c, &paths),
                "the accumulator bound refused {shape:?}"
            );
        }
        let shape = gru_shape(row, (4, 4), n + 1, 1);
        let layout = PackedLayout::of(&shape).unwrap();
        let mut w = vec![0i8; layout.len().unwrap()];
        pack_weights(&layout, &vec![127i8; 5 * (n + 1)], &mut w).unwrap();
        assert_eq!(
            check_winograd_bound(&shape, &w),
            Err(KernelError::WinogradBound { channel: 0 })
        );
        // Σ|w| = 2^20 − 1, just below the limit, passes; 2^20 does not.
        for (sum, ok) in [((1usize << 20) - 1, true), (1 << 20, false)] {
            let mut w2 = vec![127i8; 5 * (n + 1)];
            let mut left = 5 * (n + 1) * 127 - sum;
            for v in w2.iter_mut() {
                let cut = left.min(127);
                *v = (127 - cut) as i8;
                left -= cut;
            }
            pack_weights(&layout, &w2, &mut w).unwrap();
            assert_eq!(check_winograd_bound(&shape, &w).is_ok(), ok, "{sum}");
        }
    }
}

/// A tampered transformed weight (any of the 8 positions, or a padding entry of the layout) or
/// bias is refused by the blob check, and a short transformed-weight slice by every path.
#[test]
fn conv2d_winograd_1d_refuses_bad_items() {
    let paths = all_paths();
    for row in [true, false] {
        let shape = gru_shape(row, (5, 7), 6, 9);
        let c = random_case(shape, 23);
        assert!(check_winograd_case(&c, &paths));
        let packed = crate::support::conv2d_cases::packed(&c);
        let (tw, tb) = winograd_items(&c, &packed);
        let wl = WinogradLayout::of(&shape);
        assert_eq!(tw.len(), 8 * 2 * 8 * 8);
        let good = WinogradConv2dParams {
            direct: crate::support::conv2d_cases::params(&c, &packed),
            weights: &tw,
            bias: &tb,
        };
        assert_eq!(check_winograd_weights(&shape, &good), Ok(()));
        // Every position of one filter, and a padding entry (input channel 6 of 8).
        for at in (0..8).map(|p| wl.index(p, 3, 2)).chain([wl.index(7, 8, 6)]) {
            let mut tw2 = tw.clone();
            tw2[at] = tw2[at].wrapping_add(1);
            let p = WinogradConv2dParams { weights: &tw2, ..good };
            assert_eq!(
                check_winograd_weights(&shape, &p),
                Err(KernelError::WinogradMismatch {
                    buffer: Buffer::TransformedWeights,
                    index: at
                })
            );
        }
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
        for &k in &paths {
            let mut out = vec![0x11i8; 2 * 9];
            let p = WinogradConv2dParams {
                weights: &tw[1..],
                ..good
            };
            let mut scratch = vec![0u8; conv2d_winograd_bytes(&shape)];
            assert!(matches!(
                (k.table().conv2d_winograd)(&shape, &p, &c.input, 0..2, &mut out, &mut scratch),
                Err(KernelError::BufferLength { .. })
            ));
            assert!(out.iter().all(|&b| b == 0x11), "{}", k.name());
        }
    }
}
