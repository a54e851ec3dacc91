//! The engine: interprets a validated [`Model`]'s program inside one caller-provided arena.
//! Nothing allocates: every tensor lives at its planned arena offset, per-channel constants are
//! read in place from the blob (or copied into the arena's staging region where a kernel wants a
//! slice of structs), and the ops are decoded one at a time from the program bytes.

use crate::config::MAX_OFFSETS;
use crate::dispatch::{self, ScratchSlots};
use crate::format::ItemRef;
use crate::geometry::Intrinsics;
use crate::kernels::path::Kernels;
use crate::kernels::reference::attention::{
    AttentionApplyParams, AttentionMatrixParams, AttentionShape, ConvexUpsampleParams, ConvexUpsampleShape,
    WindowAttentionParams, WindowAttentionShape, CONVEX_EXP_LEN,
};
use crate::kernels::reference::gru::AddS16Params;
use crate::kernels::reference::pose::{
    add_pose, inverse_depth_to_output, pose_mean_s8, pose_to_map_s8, GridShape, InverseDepthParams, PoseMapParams,
};
use crate::kernels::reference::warp::{SquaredDiffMeanParams, WarpParams, WarpShape};
use crate::kernels::reference::winograd::WinogradConv2dParams;
use crate::kernels::reference::PackedConv2dParams;
use crate::kernels::reference::{
    adaptive_avg_pool_s8, crop_s8, group_norm_s8, pad_bottom_right_s8, AddParams, ConcatInput, ConcatShape, CropShape,
    GroupNormShape, LayerNormShape, MaxPoolShape, NormChannel, NormParams, PadShape, PixelShuffleShape,
    RequantS16S8Params, RequantS8Params, ResampleShape, SliceShape,
};
use crate::kernels::{ElementwiseShape, KernelError, OutputRange, Padding};
use crate::model::{Error, Model};
use crate::program::{DType, Op, TensorDesc, MAX_CONCAT_INPUTS};
use crate::quant::Multiplier;
use crate::workers::{SingleCore, Workers};

/// Where a run's results go: caller slices for the f32 inverse depth and depth (`H·W` each, the
/// network input size) and the refined poses.
pub struct Output<'o> {
    /// Inverse depth, `H·W`.
    pub inverse_depth: &'o mut [f32],
    /// Depth (`1 / max(inv, 1e-6)`, 0 where inv ≤ 0), `H·W`.
    pub depth: &'o mut [f32],
    /// Poses `[tx, ty, tz, rx, ry, rz]` of the neighbour frames, in the order of `pose_offsets`.
    pub poses: [[f32; 6]; MAX_OFFSETS],
    /// Offset of each pose.
    pub pose_offsets: [i32; MAX_OFFSETS],
    /// Number of valid poses.
    pub pose_count: usize,
}

impl<'o> Output<'o> {
    /// An output writing into these slices.
    pub fn new(inverse_depth: &'o mut [f32], depth: &'o mut [f32]) -> Self {
        Self {
            inverse_depth,
            depth,
            poses: [[0.0; 6]; MAX_OFFSETS],
            pose_offsets: [0; MAX_OFFSETS],
            pose_count: 0,
        }
    }
}

/// The interpreter (stateless: all state is in the arena).
pub struct Engine;

/// How a run executes: the kernel path (chosen once, [`Kernels::select`]) and the workers each
/// op is split over. Every choice gives the same output bytes.
#[derive(Clone, Copy)]
pub struct RunOptions<'w> {
    /// The kernel path.
    pub kernels: Kernels,
    /// The workers (at most the blob's scratch slots).
    pub workers: &'w dyn Workers,
}

impl RunOptions<'static> {
    /// The reference kernels on the caller's core.
    pub const REFERENCE: Self = Self {
        kernels: Kernels::REFERENCE,
        workers: &SingleCore,
    };
}

/// Element types the arena can be viewed as: every bit pattern is a valid value.
trait Pod: Copy {}
impl Pod for u8 {}
impl Pod for i8 {}
impl Pod for i16 {}
impl Pod for u16 {}
impl Pod for f32 {}

/// The arena as a raw pointer, handing out per-tensor slices.
pub(crate) struct Arena {
    ptr: *mut u8,
    len: usize,
}

impl Arena {
    /// The bytes `[offset, offset + len)` as `T`s.
    ///
    /// # Safety
    /// The range must lie inside the arena and be aligned for `T` (checked by the caller through
    /// `Model::parse`: every tensor and region inside `arena_bytes`, offsets multiples of the
    /// element size; and by `run`: the arena is at least `arena_bytes` long and its base aligned to
    /// at least 4). No `&mut` to overlapping bytes may be alive at the same time.
    unsafe fn slice<'x, T: Pod>(&self, offset: usize, len_bytes: usize) -> &'x [T] {
        debug_assert!(offset + len_bytes <= self.len);
        // SAFETY: see the function's contract.
        unsafe { core::slice::from_raw_parts(self.ptr.add(offset).cast::<T>(), len_bytes / core::mem::size_of::<T>()) }
    }

    /// As [`Arena::slice`], mutable.
    ///
    /// # Safety
    /// As [`Arena::slice`], and no other slice overlapping these bytes may be alive.
    #[allow(clippy::mut_from_ref)]
    unsafe fn slice_mut<'x, T: Pod>(&self, offset: usize, len_bytes: usize) -> &'x mut [T] {
        debug_assert!(offset + len_bytes <= self.len);
        // SAFETY: see the function's contract.
        unsafe {
            core::slice::from_raw_parts_mut(self.ptr.add(offset).cast::<T>(), len_bytes / core::mem::size_of::<T>())
        }
    }
}

impl Arena {
    /// Writes camera frame `src` (u8 RGB, already checked to be `H·W·3` bytes) into input
    /// tensor `tensor` as i8 codes.
    pub(crate) fn write_frame(&self, model: &Model<'_>, tensor: u32, src: &[u8]) -> Result<(), Error> {
        let d = model.tensor(tensor)?;
        // SAFETY: a validated input tensor inside the arena (parse), no other slice alive.
        let dst: &mut [u8] = unsafe { self.slice_mut(d.offset as usize, d.bytes as usize) };
        for (q, &p) in dst.iter_mut().zip(src) {
            *q = p ^ 0x80; // u8 − 128 as an i8 code
        }
        Ok(())
    }

    /// Writes the intrinsics (already checked) into their tensor.
    pub(crate) fn write_intrinsics(&self, model: &Model<'_>, intrinsics: [f32; 4]) -> Result<(), Error> {
        let d = model.tensor(model.header().intrinsics)?;
        // SAFETY: validated F32 tensor of 4 elements, offset a multiple of 4, base aligned.
        let k: &mut [f32] = unsafe { self.slice_mut(d.offset as usize, d.bytes as usize) };
        k.copy_from_slice(&intrinsics);
        Ok(())
    }

    /// Copies `len` bytes from arena offset `from` to arena offset `to`.
    ///
    /// # Safety
    /// Both ranges lie inside the arena and do not overlap (the stream plan's validation: cache
    /// slots are disjoint from every tensor), and no slice of either is alive.
    pub(crate) unsafe fn copy_within(&self, from: usize, to: usize, len: usize) {
        debug_assert!(from + len <= self.len && to + len <= self.len);
        // SAFETY: see the function's contract.
        unsafe { core::ptr::copy_nonoverlapping(self.ptr.add(from), self.ptr.add(to), len) }
    }

    /// Runs ops `ops` of the program (the whole program, or one part of a stream plan), calling
    /// `observe` after each.
    pub(crate) fn run_ops(
        &self,
        model: &Model<'_>,
        ops: core::ops::Range<u32>,
        options: &RunOptions<'_>,
        out: &mut Output<'_>,
        observe: &mut impl FnMut(u32, &TensorDesc, &[u8]),
    ) -> Result<(), Error> {
        self.run_ops_between(model, ops, options, out, observe, &mut |_, _| {})
    }

    /// As [`Arena::run_ops`], also handing `between(op index, whole arena)` the arena after each
    /// op (no slice of it is alive then): the fault-injection hook.
    pub(crate) fn run_ops_between(
        &self,
        model: &Model<'_>,
        ops: core::ops::Range<u32>,
        options: &RunOptions<'_>,
        out: &mut Output<'_>,
        observe: &mut impl FnMut(u32, &TensorDesc, &[u8]),
        between: &mut impl FnMut(u32, &mut [u8]),
    ) -> Result<(), Error> {
        let header = model.header();
        // SAFETY: the scratch and staging regions are inside the arena and disjoint from every
        // tensor and from each other (parse), so these are the only slices of their bytes.
        let slots = unsafe {
            ScratchSlots::new(
                self.ptr.add(header.scratch_offset as usize),
                header.scratch_bytes as usize,
                header.scratch_slots as usize,
            )
        };
        let staging: &mut [u8] =
            unsafe { self.slice_mut(header.staging_offset as usize, header.staging_bytes as usize) };
        for (index, op) in model.ops().enumerate().take(ops.end as usize).skip(ops.start as usize) {
            let op = op?;
            let index = index as u32;
            Engine::exec(model, self, index, &op, options, &slots, staging, out)?;
            if let Some(o) = op.output() {
                let d = model.tensor(o)?;
                // SAFETY: validated tensor; the op's mutable output slice is dead by now.
                let bytes: &[u8] = unsafe { self.slice(d.offset as usize, d.bytes as usize) };
                observe(index, &d, bytes);
            }
            // SAFETY: the whole arena (`len` bytes from `ptr`, the caller's `&mut [u8]`); every
            // slice the op and `observe` had is dead.
            between(index, unsafe { self.slice_mut::<u8>(0, self.len) });
        }
        Ok(())
    }

    /// Copies the refined poses out of the arena.
    pub(crate) fn read_poses(&self, model: &Model<'_>, out: &mut Output<'_>) -> Result<(), Error> {
        let header = model.header();
        out.pose_count = header.poses.len();
        for (i, &(o, t)) in header.poses.iter().enumerate() {
            let d = model.tensor(t)?;
            // SAFETY: validated F32 tensor of 6 elements.
            let p: &[f32] = unsafe { self.slice(d.offset as usize, d.bytes as usize) };
            out.poses[i].copy_from_slice(&p[..6]);
            out.pose_offsets[i] = o;
        }
        Ok(())
    }
}

/// The output slices must be `H·W` long.
pub(crate) fn check_outputs(pixels: usize, out: &Output<'_>) -> Result<(), Error> {
    for s in [out.inverse_depth.len(), out.depth.len()] {
        if s != pixels {
            return Err(Error::OutputSize {
                expected: pixels,
                found: s,
            });
        }
    }
    Ok(())
}

/// The intrinsics must be finite with positive focal lengths.
pub(crate) fn check_intrinsics(intrinsics: [f32; 4]) -> Result<(), Error> {
    if Intrinsics::from_array(intrinsics).is_usable() {
        Ok(())
    } else {
        Err(Error::BadIntrinsics)
    }
}

/// A camera frame must be `H·W·3` bytes.
pub(crate) fn check_frame_size(model: &Model<'_>, offset: i32, frame: &[u8]) -> Result<(), Error> {
    let (h, w) = model.input_size();
    if frame.len() != h * w * 3 {
        return Err(Error::FrameSize {
            offset,
            expected: h * w * 3,
            found: frame.len(),
        });
    }
    Ok(())
}

/// Copies `n` values into the staging region, aligned for `T`, and borrows them.
fn stage<T: Copy>(region: &mut [u8], n: usize, f: impl Fn(usize) -> T) -> Option<&[T]> {
    let off = region.as_ptr().align_offset(core::mem::align_of::<T>());
    let need = off.checked_add(n.checked_mul(core::mem::size_of::<T>())?)?;
    if need > region.len() {
        return None;
    }
    // SAFETY: `off + n·size_of::<T>() ≤ region.len()` (checked above), the pointer is aligned for
    // T (align_offset), and `region` is borrowed mutably for the lifetime of the result, so the n
    // Ts written here are initialised, in bounds and not aliased.
    unsafe {
        let p = region.as_mut_ptr().add(off).cast::<T>();
        for i in 0..n {
            p.add(i).write(f(i));
        }
        Some(core::slice::from_raw_parts(p, n))
    }
}

fn range_of(relu: bool, z: i32) -> OutputRange {
    if relu {
        OutputRange::relu(z)
    } else {
        OutputRange::FULL
    }
}

/// The parameters of a direct convolution from its items (the multipliers staged as
/// [`Multiplier`]s in `staging`).
fn conv_params<'a>(
    view: &crate::format::BlobView<'a>,
    staging: &'a mut [u8],
    op: u32,
    (i, y): (&TensorDesc, &TensorDesc),
    (weights, bias, multipliers): (ItemRef, ItemRef, ItemRef),
    relu: bool,
) -> Result<PackedConv2dParams<'a>, Error> {
    let item = |error| Error::Item { op, error };
    let m = view.item_i32(multipliers).map_err(item)?;
    let mults = stage(staging, m.len() / 2, |c| Multiplier {
        mantissa: m[2 * c],
        shift: m[2 * c + 1],
    })
    .ok_or(Error::StagingTooSmall(op))?;
    Ok(PackedConv2dParams {
        weights: view.item_i8(weights).map_err(item)?,
        bias: view.item_i32(bias).map_err(item)?,
        multipliers: mults,
        input_zero_point: i.zero_point,
        output_zero_point: y.zero_point,
        range: range_of(relu, y.zero_point),
    })
}

impl Engine {
    /// Runs the model on `frames` (offset, u8 RGB `H·W·3` HWC at the network size) and the
    /// intrinsics `[fx, fy, cx, cy]` at the network size.
    pub fn run(
        model: &Model<'_>,
        arena: &mut [u8],
        frames: &[(i32, &[u8])],
        intrinsics: [f32; 4],
        out: &mut Output<'_>,
    ) -> Result<(), Error> {
        Self::run_observed(
            model,
            arena,
            frames,
            intrinsics,
            out,
            &RunOptions::REFERENCE,
            |_, _, _| {},
        )
    }

    /// As [`Engine::run`], on the kernel path and workers of `options`.
    pub fn run_with(
        model: &Model<'_>,
        arena: &mut [u8],
        frames: &[(i32, &[u8])],
        intrinsics: [f32; 4],
        out: &mut Output<'_>,
        options: &RunOptions<'_>,
    ) -> Result<(), Error> {
        Self::run_observed(model, arena, frames, intrinsics, out, options, |_, _, _| {})
    }

    /// As [`Engine::run_with`], calling `observe(op index, tensor, bytes)` after every op with
    /// the tensor it has just written (for host-side validation of intermediate tensors and for
    /// per-op profiles).
    pub fn run_observed(
        model: &Model<'_>,
        arena: &mut [u8],
        frames: &[(i32, &[u8])],
        intrinsics: [f32; 4],
        out: &mut Output<'_>,
        options: &RunOptions<'_>,
        mut observe: impl FnMut(u32, &TensorDesc, &[u8]),
    ) -> Result<(), Error> {
        let arena = Self::begin(model, arena, options)?;
        Self::write_inputs(model, &arena, frames, intrinsics, out)?;
        arena.run_ops(model, 0..model.header().op_count, options, out, &mut observe)?;
        arena.read_poses(model, out)
    }

    /// Checks a full run's frames, intrinsics and outputs and writes the inputs into the arena.
    fn write_inputs(
        model: &Model<'_>,
        arena: &Arena,
        frames: &[(i32, &[u8])],
        intrinsics: [f32; 4],
        out: &Output<'_>,
    ) -> Result<(), Error> {
        let (h, w) = model.input_size();
        check_outputs(h * w, out)?;
        check_intrinsics(intrinsics)?;
        let header = model.header();
        if frames.len() != header.frames.len() {
            return Err(Error::Frames);
        }
        for (i, f) in frames.iter().enumerate() {
            if frames[..i].iter().any(|g| g.0 == f.0) || !header.frames.iter().any(|g| g.0 == f.0) {
                return Err(Error::Frames);
            }
            check_frame_size(model, f.0, f.1)?;
        }
        for &(o, t) in &header.frames {
            let src = frames.iter().find(|f| f.0 == o).map(|f| f.1).ok_or(Error::Frames)?;
            arena.write_frame(model, t, src)?;
        }
        arena.write_intrinsics(model, intrinsics)
    }

    /// As [`Engine::run_with`], calling `between(op index, arena)` after every op with the
    /// whole arena, mutable: a fault-injection campaign flips bits there to see what a RAM fault
    /// during a run does. The run must still return (an error or outputs), never panic, never
    /// touch memory outside the arena and `out`.
    #[cfg(feature = "fault-injection")]
    pub fn run_with_faults(
        model: &Model<'_>,
        arena: &mut [u8],
        frames: &[(i32, &[u8])],
        intrinsics: [f32; 4],
        out: &mut Output<'_>,
        options: &RunOptions<'_>,
        mut between: impl FnMut(u32, &mut [u8]),
    ) -> Result<(), Error> {
        let arena = Self::begin(model, arena, options)?;
        Self::write_inputs(model, &arena, frames, intrinsics, out)?;
        let ops = 0..model.header().op_count;
        arena.run_ops_between(model, ops, options, out, &mut |_, _, _| {}, &mut between)?;
        arena.read_poses(model, out)
    }

    /// The checks every run shares (program bytes unchanged since parse, arena length and
    /// alignment, worker count), then the arena.
    pub(crate) fn begin(model: &Model<'_>, arena: &mut [u8], options: &RunOptions<'_>) -> Result<Arena, Error> {
        model.check_program()?;
        let needed = model.arena_bytes();
        if arena.len() < needed {
            return Err(Error::ArenaTooSmall {
                needed,
                found: arena.len(),
            });
        }
        if !(arena.as_ptr() as usize).is_multiple_of(model.arena_align().max(4)) {
            return Err(Error::ArenaMisaligned);
        }
        let header = model.header();
        let workers = options.workers.count();
        if workers == 0 || workers > header.scratch_slots as usize {
            return Err(Error::TooManyWorkers {
                requested: workers,
                slots: header.scratch_slots as usize,
            });
        }
        Ok(Arena {
            ptr: arena.as_mut_ptr(),
            len: arena.len(),
        })
    }

    #[allow(clippy::too_many_arguments)]
    fn exec(
        model: &Model<'_>,
        arena: &Arena,
        op: u32,
        o: &Op,
        options: &RunOptions<'_>,
        slots: &ScratchSlots,
        staging: &mut [u8],
        out: &mut Output<'_>,
    ) -> Result<(), Error> {
        // SAFETY: slot 0 is borrowed only here and by the dispatch functions below, which take
        // `slots` themselves and run after this borrow's last use in their arm.
        let scratch = unsafe { slots.slot(0) };
        let mem = dispatch::Memory {
            kernels: &options.kernels,
            workers: options.workers,
            scratch: slots,
        };
        let view = model.view();
        let desc = |t: u32| model.tensor(t);
        // SAFETY (for `inp` and `outp` below): `Model::parse` checked that every operand is inside
        // the arena with an offset aligned to its dtype, that the dtype matches the op (so `T`
        // below is the tensor's element type or u8), and that the op's output does not overlap
        // any of its inputs; `run` checked the arena's length and alignment. Inputs may overlap
        // each other (shared borrows); the one mutable slice is the output.
        let inp = |d: &TensorDesc| -> &[i8] { unsafe { arena.slice(d.offset as usize, d.bytes as usize) } };
        let inp16 = |d: &TensorDesc| -> &[i16] { unsafe { arena.slice(d.offset as usize, d.bytes as usize) } };
        let out8 = |d: &TensorDesc| -> &mut [i8] { unsafe { arena.slice_mut(d.offset as usize, d.bytes as usize) } };
        let out16 = |d: &TensorDesc| -> &mut [i16] { unsafe { arena.slice_mut(d.offset as usize, d.bytes as usize) } };
        let kerr = |error: KernelError| Error::Kernel { op, error };
        let item = |e| Error::Item { op, error: e };
        let ew = |d: &TensorDesc| ElementwiseShape::new(d.elements());
        let hh = |d: &TensorDesc| (d.h as usize, d.w as usize, d.c as usize);
        match o {
            Op::Zeros { output } => {
                let d = desc(*output)?;
                match d.dtype {
                    DType::I8 => out8(&d).fill(d.zero_point as i8),
                    // SAFETY: as above.
                    _ => unsafe { arena.slice_mut::<u8>(d.offset as usize, d.bytes as usize) }.fill(0),
                }
            }
            Op::Conv {
                input,
                output,
                kernel,
                stride,
                pad,
                weights,
                bias,
                multipliers,
                relu,
            } => {
                let (i, y) = (desc(*input)?, desc(*output)?);
                let shape = crate::model::conv_shape(&i, &y, *kernel, *stride, *pad);
                let params = conv_params(view, staging, op, (&i, &y), (*weights, *bias, *multipliers), *relu)?;
                dispatch::conv(
                    &options.kernels,
                    options.workers,
                    slots,
                    &shape,
                    &params,
                    inp(&i),
                    out8(&y),
                )
                .map_err(kerr)?;
            }
            Op::ConvWinograd {
                input,
                output,
                pad,
                weights,
                bias,
                multipliers,
                relu,
                transformed_weights,
                transformed_bias,
            }
            | Op::ConvWinograd1d {
                input,
                output,
                pad,
                weights,
                bias,
                multipliers,
                relu,
                transformed_weights,
                transformed_bias,
                ..
            } => {
                let (i, y) = (desc(*input)?, desc(*output)?);
                let kernel = o.winograd_kernel().unwrap_or((3, 3));
                let shape = crate::model::conv_shape(&i, &y, kernel, (1, 1), *pad);
                let params = WinogradConv2dParams {
                    direct: conv_params(view, staging, op, (&i, &y), (*weights, *bias, *multipliers), *relu)?,
                    weights: view.item_i16(*transformed_weights).map_err(item)?,
                    bias: view.item_i32(*transformed_bias).map_err(item)?,
                };
                dispatch::conv_winograd(
                    &options.kernels,
                    options.workers,
                    slots,
                    &shape,
                    &params,
                    inp(&i),
                    out8(&y),
                )
                .map_err(kerr)?;
            }
            Op::MaxPool {
                input,
                output,
                kernel,
                stride,
                pad,
            } => {
                let (i, y) = (desc(*input)?, desc(*output)?);
                let (ih, iw, ic) = hh(&i);
                let shape = MaxPoolShape {
                    in_h: ih,
                    in_w: iw,
                    channels: ic,
                    kernel_h: *kernel as usize,
                    kernel_w: *kernel as usize,
                    stride_h: *stride as usize,
                    stride_w: *stride as usize,
                    padding: Padding::symmetric(*pad as usize),
                };
                mem.max_pool(&shape, inp(&i), out8(&y)).map_err(kerr)?;
            }
            Op::AdaptiveAvgPool { input, output } | Op::ResizeBilinear { input, output } => {
                let (i, y) = (desc(*input)?, desc(*output)?);
                let shape = ResampleShape {
                    in_h: i.h as usize,
                    in_w: i.w as usize,
                    channels: i.c as usize,
                    out_h: y.h as usize,
                    out_w: y.w as usize,
                };
                if matches!(o, Op::ResizeBilinear { .. }) {
                    mem.resize_bilinear(&shape, inp(&i), out8(&y)).map_err(kerr)?;
                } else {
                    adaptive_avg_pool_s8(&shape, inp(&i), out8(&y), scratch).map_err(kerr)?;
                }
            }
            Op::PixelShuffle { input, output, factor } => {
                let (i, y) = (desc(*input)?, desc(*output)?);
                let shape = PixelShuffleShape {
                    in_h: i.h as usize,
                    in_w: i.w as usize,
                    in_c: i.c as usize,
                    factor: *factor as usize,
                };
                mem.pixel_shuffle(&shape, inp(&i), out8(&y)).map_err(kerr)?;
            }
            Op::GroupNorm { .. } | Op::LayerNorm { .. } => {
                let (input, output, eps, channels, relu) = match o {
                    Op::GroupNorm {
                        input,
                        output,
                        eps,
                        channels,
                        relu,
                        ..
                    } => (*input, *output, *eps, *channels, *relu),
                    Op::LayerNorm {
                        input,
                        output,
                        eps,
                        channels,
                    } => (*input, *output, *eps, *channels, false),
                    _ => unreachable!("matched above"),
                };
                let (i, y) = (desc(input)?, desc(output)?);
                let v = view.item_i32(channels).map_err(item)?;
                let ch = stage(staging, v.len() / 4, |c| NormChannel {
                    gamma: Multiplier {
                        mantissa: v[4 * c],
                        shift: v[4 * c + 1],
                    },
                    gamma_negative: v[4 * c + 2] != 0,
                    beta: v[4 * c + 3],
                })
                .ok_or(Error::StagingTooSmall(op))?;
                let params = NormParams {
                    input_zero_point: i.zero_point,
                    output_zero_point: y.zero_point,
                    eps,
                    channels: ch,
                    range: range_of(relu, y.zero_point),
                };
                if let Op::GroupNorm { groups, .. } = o {
                    let shape = GroupNormShape {
                        in_h: i.h as usize,
                        in_w: i.w as usize,
                        channels: i.c as usize,
                        groups: *groups as usize,
                    };
                    group_norm_s8(&shape, &params, inp(&i), out8(&y), scratch).map_err(kerr)?;
                } else {
                    let shape = LayerNormShape {
                        tokens: i.h as usize * i.w as usize,
                        channels: i.c as usize,
                    };
                    mem.layer_norm(&shape, &params, inp(&i), out8(&y)).map_err(kerr)?;
                }
            }
            Op::LutS8 { input, output, table } => {
                let (i, y) = (desc(*input)?, desc(*output)?);
                let t = view
                    .item_i8(*table)
                    .map_err(item)?
                    .try_into()
                    .map_err(|_| Error::Param(op))?;
                mem.lut_s8(&ew(&i), t, inp(&i), out8(&y)).map_err(kerr)?;
            }
            Op::LutS8ToS16 { input, output, table } => {
                let (i, y) = (desc(*input)?, desc(*output)?);
                let t = view
                    .item_i16(*table)
                    .map_err(item)?
                    .try_into()
                    .map_err(|_| Error::Param(op))?;
                mem.lut_s8_to_s16(&ew(&i), t, inp(&i), out16(&y)).map_err(kerr)?;
            }
            Op::RequantS8 {
                input,
                output,
                multiplier,
            } => {
                let (i, y) = (desc(*input)?, desc(*output)?);
                let p = RequantS8Params {
                    input_zero_point: i.zero_point,
                    output_zero_point: y.zero_point,
                    multiplier: *multiplier,
                };
                mem.requant_s8(&ew(&i), &p, inp(&i), out8(&y)).map_err(kerr)?;
            }
            Op::RequantS16S8 {
                input,
                output,
                multiplier,
            } => {
                let (i, y) = (desc(*input)?, desc(*output)?);
                let p = RequantS16S8Params {
                    output_zero_point: y.zero_point,
                    multiplier: *multiplier,
                };
                mem.requant_s16_s8(&ew(&i), &p, inp16(&i), out8(&y)).map_err(kerr)?;
            }
            Op::Pad { input, output } => {
                let (i, y) = (desc(*input)?, desc(*output)?);
                let shape = PadShape {
                    in_h: i.h as usize,
                    in_w: i.w as usize,
                    channels: i.c as usize,
                    pad_bottom: y.h.saturating_sub(i.h) as usize,
                    pad_right: y.w.saturating_sub(i.w) as usize,
                };
                pad_bottom_right_s8(&shape, i.zero_point, inp(&i), out8(&y), scratch).map_err(kerr)?;
            }
            Op::Crop { input, output } => {
                let (i, y) = (desc(*input)?, desc(*output)?);
                let shape = CropShape {
                    in_h: i.h as usize,
                    in_w: i.w as usize,
                    channels: i.c as usize,
                    top: 0,
                    left: 0,
                    out_h: y.h as usize,
                    out_w: y.w as usize,
                };
                crop_s8(&shape, inp(&i), out8(&y), scratch).map_err(kerr)?;
            }
            Op::Slice {
                input,
                output,
                start,
                requant,
            } => {
                let (i, y) = (desc(*input)?, desc(*output)?);
                let shape = SliceShape {
                    in_h: i.h as usize,
                    in_w: i.w as usize,
                    channels: i.c as usize,
                    start: *start as usize,
                    len: y.c as usize,
                };
                let rq = requant.map(|m| RequantS8Params {
                    input_zero_point: i.zero_point,
                    output_zero_point: y.zero_point,
                    multiplier: m,
                });
                mem.slice(&shape, rq.as_ref(), inp(&i), out8(&y)).map_err(kerr)?;
            }
            Op::Concat { output, inputs } => {
                let y = desc(*output)?;
                let mut ins = [ConcatInput {
                    data: &[],
                    channels: 0,
                    requant: None,
                }; MAX_CONCAT_INPUTS];
                for (slot, ci) in ins.iter_mut().zip(inputs) {
                    let d = desc(ci.tensor)?;
                    *slot = ConcatInput {
                        data: inp(&d),
                        channels: d.c as usize,
                        requant: ci.requant.map(|m| RequantS8Params {
                            input_zero_point: d.zero_point,
                            output_zero_point: y.zero_point,
                            multiplier: m,
                        }),
                    };
                }
                let shape = ConcatShape {
                    h: y.h as usize,
                    w: y.w as usize,
                };
                mem.concat(&shape, &ins[..inputs.len()], y.c as usize, out8(&y))
                    .map_err(kerr)?;
            }
            Op::AddS8 {
                a,
                b,
                output,
                left_shift,
                multiplier_a,
                multiplier_b,
                multiplier_out,
                relu,
            } => {
                let (x, z, y) = (desc(*a)?, desc(*b)?, desc(*output)?);
                let p = AddParams {
                    input_zero_point: x.zero_point,
                    input_b_zero_point: z.zero_point,
                    output_zero_point: y.zero_point,
                    left_shift: *left_shift,
                    input_multiplier: *multiplier_a,
                    input_b_multiplier: *multiplier_b,
                    output_multiplier: *multiplier_out,
                    range: range_of(*relu, y.zero_point),
                };
                mem.add_s8(&ew(&y), &p, inp(&x), inp(&z), out8(&y)).map_err(kerr)?;
            }
            Op::AddS16 {
                a,
                b,
                output,
                multiplier_a,
                multiplier_b,
            } => {
                let (x, z, y) = (desc(*a)?, desc(*b)?, desc(*output)?);
                let p = AddS16Params {
                    multiplier_a: *multiplier_a,
                    multiplier_b: *multiplier_b,
                };
                mem.add_s16(&ew(&y), &p, inp16(&x), inp16(&z), out16(&y))
                    .map_err(kerr)?;
            }
            Op::AddPose { a, b, output } => {
                let (x, z, y) = (desc(*a)?, desc(*b)?, desc(*output)?);
                let pose = |d: &TensorDesc| -> Result<[f32; 6], Error> {
                    // SAFETY: as above (validated F32 tensor of 6 elements).
                    let s: &[f32] = unsafe { arena.slice(d.offset as usize, d.bytes as usize) };
                    s.try_into().map_err(|_| Error::Param(op))
                };
                let r = add_pose(&pose(&x)?, &pose(&z)?);
                // SAFETY: as above.
                let dst: &mut [f32] = unsafe { arena.slice_mut(y.offset as usize, y.bytes as usize) };
                dst.copy_from_slice(&r);
            }
            Op::MulQ15 { a, b, output } => {
                let (x, z, y) = (desc(*a)?, desc(*b)?, desc(*output)?);
                mem.mul_q15(&ew(&y), inp16(&x), inp16(&z), out16(&y)).map_err(kerr)?;
            }
            Op::GruUpdate { h, z, q, output } => {
                let (a, b, c, y) = (desc(*h)?, desc(*z)?, desc(*q)?, desc(*output)?);
                mem.gru_update(&ew(&y), inp16(&a), inp16(&b), inp16(&c), out16(&y))
                    .map_err(kerr)?;
            }
            Op::WindowAttention {
                qk,
                v,
                output,
                heads,
                window,
                shift,
                bias,
                logit_multiplier,
                output_multiplier,
                mask_logit,
            } => {
                let (q, vv, y) = (desc(*qk)?, desc(*v)?, desc(*output)?);
                let shape = WindowAttentionShape {
                    height: y.h as usize,
                    width: y.w as usize,
                    channels: y.c as usize,
                    heads: *heads as usize,
                    window: *window as usize,
                    shift: *shift as usize,
                };
                let p = WindowAttentionParams {
                    bias: view.item_i32(*bias).map_err(item)?,
                    qk_zero_point: q.zero_point,
                    v_zero_point: vv.zero_point,
                    output_zero_point: y.zero_point,
                    logit_multiplier: *logit_multiplier,
                    output_multiplier: *output_multiplier,
                    mask_logit: *mask_logit,
                    range: OutputRange::FULL,
                };
                dispatch::window_attention(
                    &options.kernels,
                    options.workers,
                    slots,
                    &shape,
                    &p,
                    inp(&q),
                    inp(&vv),
                    out8(&y),
                )
                .map_err(kerr)?;
            }
            Op::PoseMean { input, output, scale } => {
                let (i, y) = (desc(*input)?, desc(*output)?);
                let shape = GridShape::new(i.h as usize, i.w as usize);
                let p = PoseMapParams::new(*scale, i.zero_point);
                // SAFETY: as above (validated F32 tensor of 6 elements).
                let dst: &mut [f32] = unsafe { arena.slice_mut(y.offset as usize, y.bytes as usize) };
                let dst: &mut [f32; 6] = dst.try_into().map_err(|_| Error::Param(op))?;
                pose_mean_s8(&shape, &p, inp(&i), dst, scratch).map_err(kerr)?;
            }
            Op::PoseToMap { input, output, scale } => {
                let (i, y) = (desc(*input)?, desc(*output)?);
                let shape = GridShape::new(y.h as usize, y.w as usize);
                let p = PoseMapParams::new(*scale, y.zero_point);
                // SAFETY: as above.
                let src: &[f32] = unsafe { arena.slice(i.offset as usize, i.bytes as usize) };
                let src: &[f32; 6] = src.try_into().map_err(|_| Error::Param(op))?;
                pose_to_map_s8(&shape, &p, src, out8(&y), scratch).map_err(kerr)?;
            }
            Op::Warp {
                feature,
                inverse_depth,
                pose,
                intrinsics,
                output,
                inverse_depth_scale,
                stride,
            } => {
                let (f, d, p, k, y) = (
                    desc(*feature)?,
                    desc(*inverse_depth)?,
                    desc(*pose)?,
                    desc(*intrinsics)?,
                    desc(*output)?,
                );
                // SAFETY: as above.
                let ps: &[f32] = unsafe { arena.slice(p.offset as usize, p.bytes as usize) };
                let ks: &[f32] = unsafe { arena.slice(k.offset as usize, k.bytes as usize) };
                let ps: &[f32; 6] = ps.try_into().map_err(|_| Error::Param(op))?;
                let ks: &[f32; 4] = ks.try_into().map_err(|_| Error::Param(op))?;
                let shape = WarpShape::new(f.h as usize, f.w as usize, f.c as usize);
                let params = WarpParams::new(f.zero_point, *inverse_depth_scale, *stride);
                mem.warp(&shape, &params, inp(&f), inp16(&d), ps, ks, out8(&y))
                    .map_err(kerr)?;
            }
            Op::SquaredDiffMean {
                reference,
                warped,
                output,
                multiplier,
            } => {
                let (r, y) = (desc(*reference)?, desc(*output)?);
                let mut ws: [&[i8]; MAX_OFFSETS] = [&[]; MAX_OFFSETS];
                for (slot, t) in ws.iter_mut().zip(warped) {
                    *slot = inp(&desc(*t)?);
                }
                let shape = WarpShape::new(r.h as usize, r.w as usize, r.c as usize);
                let p = SquaredDiffMeanParams {
                    multiplier: *multiplier,
                    output_zero_point: y.zero_point,
                };
                mem.squared_diff_mean(&shape, &p, inp(&r), &ws[..warped.len()], y.c as usize, out8(&y))
                    .map_err(kerr)?;
            }
            Op::AttentionMatrix {
                q,
                k,
                output,
                logit_multiplier,
            } => {
                let (a, b, y) = (desc(*q)?, desc(*k)?, desc(*output)?);
                let shape = AttentionShape::new(a.h as usize, a.w as usize, a.c as usize);
                let p = AttentionMatrixParams {
                    q_zero_point: a.zero_point,
                    k_zero_point: b.zero_point,
                    logit_multiplier: *logit_multiplier,
                };
                // SAFETY: as above (validated U16 output).
                let dst: &mut [u16] = unsafe { arena.slice_mut(y.offset as usize, y.bytes as usize) };
                dispatch::attention_matrix(
                    &options.kernels,
                    options.workers,
                    slots,
                    &shape,
                    &p,
                    inp(&a),
                    inp(&b),
                    dst,
                )
                .map_err(kerr)?;
            }
            Op::AttentionApply {
                a,
                v,
                output,
                output_multiplier,
            } => {
                let (m, vv, y) = (desc(*a)?, desc(*v)?, desc(*output)?);
                let shape = AttentionShape::new(vv.h as usize, vv.w as usize, vv.c as usize);
                let p = AttentionApplyParams {
                    v_zero_point: vv.zero_point,
                    output_zero_point: y.zero_point,
                    output_multiplier: *output_multiplier,
                    range: OutputRange::FULL,
                };
                // SAFETY: as above (validated U16 input).
                let am: &[u16] = unsafe { arena.slice(m.offset as usize, m.bytes as usize) };
                dispatch::attention_apply(
                    &options.kernels,
                    options.workers,
                    slots,
                    &shape,
                    &p,
                    am,
                    inp(&vv),
                    out8(&y),
                )
                .map_err(kerr)?;
            }
            Op::ConvexUpsample {
                inverse_depth,
                mask,
                output,
                factor,
                exp_table,
            } => {
                let (d, m, y) = (desc(*inverse_depth)?, desc(*mask)?, desc(*output)?);
                let t = view.item_i32(*exp_table).map_err(item)?;
                // SAFETY: i32 and u32 have the same size and alignment and every bit pattern is a
                // valid u32; the slice borrows the blob for as long as `t` does.
                let t: &[u32] = unsafe { core::slice::from_raw_parts(t.as_ptr().cast::<u32>(), t.len()) };
                let exp_table: &[u32; CONVEX_EXP_LEN] = t.try_into().map_err(|_| Error::Param(op))?;
                let shape = ConvexUpsampleShape::new(d.h as usize, d.w as usize, *factor as usize);
                let p = ConvexUpsampleParams { exp_table };
                mem.convex_upsample(&shape, &p, inp(&m), inp16(&d), out16(&y))
                    .map_err(kerr)?;
            }
            Op::DepthOutput { input, scale } => {
                let d = desc(*input)?;
                let shape = GridShape::new(d.h as usize, d.w as usize);
                inverse_depth_to_output(
                    &shape,
                    &InverseDepthParams::new(*scale),
                    inp16(&d),
                    out.inverse_depth,
                    out.depth,
                    scratch,
                )
                .map_err(kerr)?;
            }
        }
        Ok(())
    }
}
