//! Lowering of the data movement family (runtime `kernels::reference::movement`): fills, the
//! shape-only resampling ops (which keep their input's parameters), requantization copies,
//! channel slice and concat.

use super::context::{perr, Io, L};
use super::LowerError;
use crate::calibrate::QuantParams;
use ctadepth_runtime::program::{ConcatIn, DType, Op};

/// Lowers zeros (an empty sum) into a fill with the zero point (I8) or 0.
pub(super) fn zeros(l: &mut L<'_>, io: &Io) -> Result<(), LowerError> {
    l.ops.push(Op::Zeros { output: io.o32() });
    Ok(())
}

/// Lowers an adaptive average pool into `adaptive_avg_pool_s8` to the output size.
pub(super) fn adaptive_avg_pool(l: &mut L<'_>, io: &Io) -> Result<(), LowerError> {
    l.ops.push(Op::AdaptiveAvgPool {
        input: io.ins[0] as u32,
        output: io.o32(),
    });
    Ok(())
}

/// Lowers a bilinear resize into `resize_bilinear_s8` to the output size.
pub(super) fn resize_bilinear(l: &mut L<'_>, io: &Io) -> Result<(), LowerError> {
    l.ops.push(Op::ResizeBilinear {
        input: io.ins[0] as u32,
        output: io.o32(),
    });
    Ok(())
}

/// Lowers a pixel shuffle into `pixel_shuffle_s8`.
pub(super) fn pixel_shuffle(l: &mut L<'_>, io: &Io, factor: usize) -> Result<(), LowerError> {
    l.ops.push(Op::PixelShuffle {
        input: io.ins[0] as u32,
        output: io.o32(),
        factor: factor as u32,
    });
    Ok(())
}

/// Lowers a bottom-right zero padding into `pad_bottom_right_s8`.
pub(super) fn pad(l: &mut L<'_>, io: &Io) -> Result<(), LowerError> {
    l.ops.push(Op::Pad {
        input: io.ins[0] as u32,
        output: io.o32(),
    });
    Ok(())
}

/// Lowers a top-left crop into `crop_s8`.
pub(super) fn crop(l: &mut L<'_>, io: &Io) -> Result<(), LowerError> {
    l.ops.push(Op::Crop {
        input: io.ins[0] as u32,
        output: io.o32(),
    });
    Ok(())
}

/// Lowers a multiplication by the constant `f` into `requantize_s8_s8`.
pub(super) fn scale(l: &mut L<'_>, io: &Io, f: f32) -> Result<(), LowerError> {
    let (out, o32, ins) = (io.out, io.o32(), &io.ins);
    let x = l.src8(ins[0], None)?;
    let m = l.mult(out, f as f64 * l.q[x as usize].scale as f64 / l.q[out].scale as f64)?;
    l.ops.push(Op::RequantS8 {
        input: x,
        output: o32,
        multiplier: m,
    });
    Ok(())
}

/// Lowers a channel slice from channel `start` into `slice_channels_s8`.
pub(super) fn slice_channels(l: &mut L<'_>, io: &Io, start: usize) -> Result<(), LowerError> {
    let (out, o32, ins) = (io.out, io.o32(), &io.ins);
    let x = l.src8(ins[0], None)?;
    let requant = l.requant(x as usize, out)?;
    l.ops.push(Op::Slice {
        input: x,
        output: o32,
        start: start as u32,
        requant,
    });
    Ok(())
}

/// Lowers a channel concat into `concat_channels_s8` (int16 inputs through int8 temporaries in the
/// output's parameters).
pub(super) fn concat(l: &mut L<'_>, io: &Io) -> Result<(), LowerError> {
    let (out, o32, ins, name) = (io.out, io.o32(), &io.ins, io.name.as_str());
    let yq = l.q[out];
    let target = QuantParams {
        scale: yq.scale,
        zero_point: yq.zp,
        qmin: -128,
        qmax: 127,
    };
    let mut inputs = heapless::Vec::new();
    for &t in ins {
        let x = if l.q[t].dtype == DType::I8 {
            t as u32
        } else {
            l.src8(t, Some(target))?
        };
        let requant = l.requant(x as usize, out)?;
        inputs
            .push(ConcatIn { tensor: x, requant })
            .map_err(|_| perr(name, "too many concat inputs"))?;
    }
    l.ops.push(Op::Concat { output: o32, inputs });
    Ok(())
}
