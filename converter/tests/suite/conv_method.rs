//! The converter's choice of the convolution method (`ConvMethod::winograd`, what `lower` asks per
//! convolution): exact Winograd only where the shape has a variant and the weights meet its
//! bound. The tiny network's GRU convolutions (72 input channels) cannot fail the 1-D bound
//! (per-channel quantization: `Σ|w| ≤ 72 · 5 · 127 = 45 720 < 2^20`), so the refusal is shown
//! on crafted packed weights at the bound; the converted tiny program shows the choice made.

use crate::common;

use ctadepth_converter::lower::ConvMethod;
use ctadepth_runtime::kernels::packed::{pack_weights, PackedLayout};
use ctadepth_runtime::kernels::reference::winograd::WinogradVariant;
use ctadepth_runtime::kernels::{Conv2dShape, Padding};
use ctadepth_runtime::model::Model;
use ctadepth_runtime::program::Op;

/// `shape`'s weights packed: every weight `w`.
fn packed(shape: &Conv2dShape, w: i8) -> Vec<i8> {
    let layout = PackedLayout::of(shape).unwrap();
    let mut out = vec![0i8; layout.len().unwrap()];
    pack_weights(
        &layout,
        &vec![w; shape.out_c * shape.kernel_h * shape.kernel_w * shape.in_c],
        &mut out,
    )
    .unwrap();
    out
}

/// 1651 input channels of ±127 meet the `F(4, 5)` bound (Σ|w| = 1 048 385 < 2^20), 1652 do not:
/// the converter then keeps the layer direct; `--conv direct` never picks Winograd.
#[test]
fn the_converter_refuses_winograd_past_the_bound() {
    for (kernel, pad, variant, limit) in [
        ((1, 5), (0, 2), WinogradVariant::Row, 1651),
        ((5, 1), (2, 0), WinogradVariant::Col, 1651),
        ((3, 3), (1, 1), WinogradVariant::F2x2K3x3, 3669),
    ] {
        for (in_c, w, want) in [
            (limit, 127, Some(variant)),
            (limit, -127, Some(variant)),
            (limit + 1, 127, None),
            (limit + 1, -127, None),
            (limit + 1, 1, Some(variant)),
        ] {
            let shape = Conv2dShape::new(6, 6, in_c, 3, kernel.0, kernel.1).with_padding(Padding::hw(pad.0, pad.1));
            let p = packed(&shape, w);
            assert_eq!(ConvMethod::Auto.winograd(&shape, &p), want, "{kernel:?} {in_c} x {w}");
            assert_eq!(ConvMethod::Direct.winograd(&shape, &p), None);
        }
        // Strided or dilated: no variant, whatever the weights.
        let shape = Conv2dShape::new(6, 6, 4, 3, kernel.0, kernel.1).with_padding(Padding::hw(pad.0, pad.1));
        for s in [
            shape.with_stride(2, 1),
            shape.with_stride(1, 2),
            shape.with_dilation(2, 1),
        ] {
            assert_eq!(ConvMethod::Auto.winograd(&s, &packed(&s, 1)), None);
        }
    }
}

/// In the converted tiny program every GRU convolution (1x5 and 5x1, stride 1) is a
/// `ConvWinograd1d` with its kernel, every 3x3 stride-1 one a `ConvWinograd`, and no `Conv` has
/// a Winograd shape (all their bounds hold).
#[test]
fn the_tiny_program_uses_winograd_wherever_the_shape_allows() {
    let fixture = common::convert();
    let blob = ctadepth_converter::blob::AlignedBytes::copy_from(&fixture.lowered.blob);
    let model = Model::parse(blob.as_slice()).unwrap();
    let (mut one_d, mut two_d) = ([0usize; 2], 0);
    for op in model.ops() {
        match op.unwrap() {
            Op::Conv { kernel, stride, .. } => {
                assert!(
                    stride != (1, 1) || !matches!(kernel, (3, 3) | (1, 5) | (5, 1)),
                    "{kernel:?}"
                );
            }
            Op::ConvWinograd1d { kernel, .. } => match kernel {
                (1, 5) => one_d[0] += 1,
                (5, 1) => one_d[1] += 1,
                other => panic!("{other:?}"),
            },
            Op::ConvWinograd { .. } => two_d += 1,
            _ => {}
        }
    }
    // 36 SepConvGRU steps (12 depth, 24 pose updates), 3 convs per pass.
    assert_eq!(one_d, [108, 108]);
    assert!(two_d > 0);
}
