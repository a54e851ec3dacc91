//! The checks of the convolutions ([`Op::Conv`], [`Op::ConvWinograd`], [`Op::ConvWinograd1d`]):
//! shape, packed weights, bias and multipliers, and for Winograd the exactness bound and the
//! transformed weights.

use super::OpCheck;
use crate::format::ItemRef;
use crate::kernels::packed::PackedLayout;
use crate::kernels::reference::winograd::{check_winograd_weights, WinogradConv2dParams, WinogradLayout};
use crate::kernels::reference::{check_packed_weights, PackedConv2dParams};
use crate::kernels::{Conv2dShape, OutputRange};
use crate::model::{conv_shape, Error};
use crate::program::DType::I8;
use crate::program::Op;
use crate::quant::Multiplier;

/// The convolutions whose `O(weights)` checks already passed in this parse, by the items and
/// parameters those checks read: the refiner runs each of its convolutions once per iteration
/// on the same items, so each distinct one is checked once (the first 128 direct and 64 Winograd
/// ones; any beyond are checked every time). About 4 KiB of stack during the parse.
pub(super) struct Seen {
    direct: heapless::Vec<DirectKey, 128>,
    winograd: heapless::Vec<[u32; 9], 64>,
}

/// What a direct convolution's `O(weights)` check reads: the weights item, the bias item (its
/// length: `out_c`), the input zero point, the kernel and the input channels.
type DirectKey = [u32; 6];

impl Seen {
    pub(super) fn new() -> Self {
        Self {
            direct: heapless::Vec::new(),
            winograd: heapless::Vec::new(),
        }
    }
}

/// Checks op `o` of this family (any other: [`Error::Param`]).
pub(super) fn check(c: &OpCheck<'_, '_>, o: &Op, seen: &mut Seen) -> Result<(), Error> {
    match o {
        Op::Conv {
            input,
            output,
            kernel,
            stride,
            pad,
            weights,
            bias,
            multipliers,
            ..
        } => {
            direct(
                c,
                (*input, *output),
                *kernel,
                *stride,
                *pad,
                (*weights, *bias, *multipliers),
                seen,
            )?;
        }
        Op::ConvWinograd {
            input,
            output,
            pad,
            weights,
            bias,
            multipliers,
            transformed_weights,
            transformed_bias,
            ..
        }
        | Op::ConvWinograd1d {
            input,
            output,
            pad,
            weights,
            bias,
            multipliers,
            transformed_weights,
            transformed_bias,
            ..
        } => {
            // ConvWinograd exists from format version 4 on, ConvWinograd1d from 5 on, with a
            // 1×5 or 5×1 kernel.
            let kernel = o.winograd_kernel().unwrap_or((3, 3));
            let (since, allowed): (u16, &[(u32, u32)]) = match o {
                Op::ConvWinograd1d { .. } => (5, &[(1, 5), (5, 1)]),
                _ => (4, &[(3, 3)]),
            };
            if c.model.view().header().version < since || !allowed.contains(&kernel) {
                return Err(c.param());
            }
            let (s, params, direct_key) = direct(
                c,
                (*input, *output),
                kernel,
                (1, 1),
                *pad,
                (*weights, *bias, *multipliers),
                seen,
            )?;
            let wl = WinogradLayout::of(&s).len().map_err(|_| c.param())?;
            c.item(*transformed_weights, 2 * wl)?;
            c.item(*transformed_bias, 4 * s.out_c)?;
            let params = WinogradConv2dParams {
                direct: params,
                weights: c.item_i16(*transformed_weights)?,
                bias: c.item_i32(*transformed_bias)?,
            };
            // The bound that makes Winograd exact, and the transformed items equal to the
            // transforms of the direct weights: every path then computes the same bytes. The
            // check reads only the four items (whole: their lengths were checked against the
            // shape) and the input zero point.
            // The check reads what the direct one does (its key: the same weights, bias, zero
            // point, kernel and channels) and the two transformed items.
            let mut key = [0u32; 9];
            key[..6].copy_from_slice(&direct_key);
            key[6..].copy_from_slice(&[
                transformed_weights.offset,
                transformed_weights.len,
                transformed_bias.offset,
            ]);
            if !seen.winograd.contains(&key) {
                check_winograd_weights(&s, &params).map_err(|error| Error::Kernel { op: c.op, error })?;
                let _ = seen.winograd.push(key);
            }
        }
        _ => return Err(c.param()),
    }
    Ok(())
}

/// The checks of a direct convolution; returns its shape, its parameters (no multipliers) and the
/// key of its `O(weights)` check.
fn direct<'a>(
    c: &OpCheck<'_, 'a>,
    (input, output): (u32, u32),
    kernel: (u32, u32),
    stride: (u32, u32),
    pad: (u32, u32),
    (weights, bias, multipliers): (ItemRef, ItemRef, ItemRef),
    seen: &mut Seen,
) -> Result<(Conv2dShape, PackedConv2dParams<'a>, DirectKey), Error> {
    let (i, y) = (c.tensor(input, I8)?, c.tensor(output, I8)?);
    let s = conv_shape(&i, &y, kernel, stride, pad);
    let dims = s.output_dims().map_err(|_| c.param())?;
    c.shape(dims == (y.h as usize, y.w as usize), output)?;
    let layout = PackedLayout::of(&s).map_err(|_| c.param())?;
    let wl = layout.len().map_err(|_| c.param())?;
    c.item(weights, wl)?;
    c.item(bias, 4 * y.c as usize)?;
    // The O(weights) checks, once here instead of in every run (the kernels rely on
    // them; see `check_packed_weights`).
    let params = PackedConv2dParams {
        weights: c.item_i8(weights)?,
        bias: c.item_i32(bias)?,
        multipliers: &[],
        input_zero_point: i.zero_point,
        output_zero_point: y.zero_point,
        range: OutputRange::FULL,
    };
    // The check reads the weights and bias items (whole: their lengths were checked against the
    // shape), the shape's kernel and channels and the input zero point.
    let key = [
        weights.offset,
        weights.len,
        bias.offset,
        bias.len,
        (i.zero_point as u8 as u32) | (kernel.0 << 8) | (kernel.1 << 20),
        s.in_c as u32,
    ];
    if !seen.direct.contains(&key) {
        check_packed_weights(&s, &params).map_err(|error| Error::Kernel { op: c.op, error })?;
        let _ = seen.direct.push(key);
    }
    c.item(multipliers, 8 * y.c as usize)?;
    let m = c.item_i32(multipliers)?;
    for p in m.chunks_exact(2) {
        c.mult(&Multiplier {
            mantissa: p[0],
            shift: p[1],
        })?;
    }
    c.staging(y.c as usize)?;
    Ok((s, params, key))
}
