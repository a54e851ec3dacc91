//! Integer kernels of the engine (quantization spec 1–3, 6).
//!
//! [`reference`](mod@reference) holds the scalar reference kernels: they define every output bit
//! (spec 6), and every optimized kernel of a later issue must give identical bytes for every input
//! accepted here. The shape and parameter types (defined there and re-exported here) are the
//! kernels' common API, shared by the optimized variants.
//!
//! # How the paths are built
//!
//! | layer | where | what |
//! |---|---|---|
//! | reference kernels (the oracle) | [`reference`](mod@reference) | every op, scalar, per concept (`add`, `lut`, `gru` and the requantizations of `movement` make up the elementwise family) |
//! | one driver per op family | [`attention`], [`conv2d`], [`elementwise`], [`movement`], [`norm`], [`upsample`], [`warp`] | the reference's checks, the split of a part into tiles, scratch carving; generic over the family's `*Loops` trait |
//! | inner loops per ISA | `x86/<family>.rs`, `aarch64/<family>.rs` | the `*Loops` impls of a CPU token: `#[target_feature]` packing, micro-kernels, epilogues |
//! | one table per path | [`table`] ([`table::REFERENCE`], `Avx2::part_kernels`, `Neon::part_kernels`, `Dotprod::part_kernels`) | the part kernel of each op for that path, reached only through the CPU token |
//! | path choice | [`path`] | [`path::Kernels::select`] and [`path::Kernels::available`] |
//! | scratch sizes | [`scratch`] | every path's regions, and what the converter plans |
//!
//! A new op family adds a reference kernel, a driver with its trait, one impl per ISA and a
//! table field; a new ISA adds a directory of `*Loops` impls, a token and one table.
//!
//! Common rules of every kernel:
//! - shapes come in a small `Copy` struct; parameters (weights, zero points, multipliers, clamp)
//!   in a params struct; activations are NHWC at batch 1, i.e. `[H][W][C]` row-major;
//! - every slice length, dimension and parameter range is checked up front, before any output is
//!   written, and a violation is a [`KernelError`], never a panic;
//! - nothing allocates: outputs and scratch are caller-provided, and each kernel module has a
//!   `scratch_bytes(&shape)` function giving the scratch it needs (0 for every reference kernel,
//!   optimized variants may need more);
//! - integer arithmetic only on target. The offline helpers that build parameters from real
//!   scales ([`AddParams::from_scales`], [`build_lut_s8`], [`build_lut_s16_interp`]) use `f64`
//!   and belong to the converter side; no kernel calls them.

use core::fmt;

pub mod aarch64;
#[cfg_attr(not(any(target_arch = "x86_64", target_arch = "aarch64")), allow(dead_code))]
pub mod attention;
#[cfg_attr(not(any(target_arch = "x86_64", target_arch = "aarch64")), allow(dead_code))]
pub mod conv2d;
#[cfg_attr(not(any(target_arch = "x86_64", target_arch = "aarch64")), allow(dead_code))]
pub mod elementwise;
#[cfg_attr(not(any(target_arch = "x86_64", target_arch = "aarch64")), allow(dead_code))]
pub mod movement;
#[cfg_attr(not(any(target_arch = "x86_64", target_arch = "aarch64")), allow(dead_code))]
pub mod norm;
pub mod packed;
pub mod path;
pub mod reference;
pub mod scratch;
pub mod table;
#[cfg_attr(not(any(target_arch = "x86_64", target_arch = "aarch64")), allow(dead_code))]
pub mod upsample;
#[cfg_attr(not(any(target_arch = "x86_64", target_arch = "aarch64")), allow(dead_code))]
pub mod warp;
pub mod x86;

pub use reference::{
    add_s8, build_lut_s16_interp, build_lut_s8, conv2d_s8, lut_s16_interp, lut_s8, max_pool_s8, AddParams,
    Conv2dParams, Conv2dShape, MaxPoolShape, LUT_S16_LEN, LUT_S8_LEN,
};

/// The smallest int8 code.
pub const I8_MIN: i32 = i8::MIN as i32;
/// The largest int8 code.
pub const I8_MAX: i32 = i8::MAX as i32;

/// A buffer passed to a kernel, named in [`KernelError`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Buffer {
    /// The (first) input activation.
    Input,
    /// The second input of a binary kernel.
    InputB,
    /// The third input of a ternary kernel.
    InputC,
    /// Weights (OHWI for convolutions).
    Weights,
    /// Per-output-channel int32 bias.
    Bias,
    /// Per-output-channel requantization multipliers.
    Multipliers,
    /// The output activation.
    Output,
    /// Caller-provided scratch memory.
    Scratch,
    /// The second output of a kernel with two outputs.
    OutputB,
    /// The Winograd-transformed weights of a convolution.
    TransformedWeights,
    /// The Winograd bias of a convolution (the input zero point folded in).
    TransformedBias,
}

impl Buffer {
    fn name(self) -> &'static str {
        match self {
            Self::Input => "input",
            Self::InputB => "second input",
            Self::InputC => "third input",
            Self::Weights => "weights",
            Self::Bias => "bias",
            Self::Multipliers => "multipliers",
            Self::Output => "output",
            Self::Scratch => "scratch",
            Self::OutputB => "second output",
            Self::TransformedWeights => "Winograd weights",
            Self::TransformedBias => "Winograd bias",
        }
    }
}

/// A shape dimension, named in [`KernelError`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dim {
    /// Input height.
    InputHeight,
    /// Input width.
    InputWidth,
    /// Channels (input channels of a convolution, the channels of a pool).
    InputChannels,
    /// Output channels of a convolution.
    OutputChannels,
    /// Kernel (window) height.
    KernelHeight,
    /// Kernel (window) width.
    KernelWidth,
    /// Vertical stride.
    StrideHeight,
    /// Horizontal stride.
    StrideWidth,
    /// Vertical dilation.
    DilationHeight,
    /// Horizontal dilation.
    DilationWidth,
    /// Element count of an elementwise kernel.
    Length,
    /// Output height (resize, crop, adaptive pool).
    OutputHeight,
    /// Output width (resize, crop, adaptive pool).
    OutputWidth,
    /// Number of groups of a group norm.
    Groups,
    /// Upscale factor of a pixel shuffle.
    Factor,
    /// Tokens (rows) of a layer norm.
    Tokens,
    /// Attention heads.
    Heads,
    /// Channels per attention head.
    HeadDim,
    /// Attention window size.
    Window,
}

impl Dim {
    fn name(self) -> &'static str {
        match self {
            Self::InputHeight => "input height",
            Self::InputWidth => "input width",
            Self::InputChannels => "input channels",
            Self::OutputChannels => "output channels",
            Self::KernelHeight => "kernel height",
            Self::KernelWidth => "kernel width",
            Self::StrideHeight => "stride height",
            Self::StrideWidth => "stride width",
            Self::DilationHeight => "dilation height",
            Self::DilationWidth => "dilation width",
            Self::Length => "length",
            Self::OutputHeight => "output height",
            Self::OutputWidth => "output width",
            Self::Groups => "groups",
            Self::Factor => "factor",
            Self::Tokens => "tokens",
            Self::Heads => "attention heads",
            Self::HeadDim => "head dimension",
            Self::Window => "attention window",
        }
    }
}

/// The tensor a quantization parameter belongs to, named in [`KernelError`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Operand {
    /// The (first) input.
    Input,
    /// The second input of a binary kernel.
    InputB,
    /// The output.
    Output,
}

impl Operand {
    fn name(self) -> &'static str {
        match self {
            Self::Input => "input",
            Self::InputB => "second input",
            Self::Output => "output",
        }
    }
}

/// Why a kernel refused its arguments. Kernels check everything before writing any output.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KernelError {
    /// A slice does not have the length the shape implies.
    BufferLength {
        /// Which slice.
        buffer: Buffer,
        /// The length the shape implies.
        expected: usize,
        /// The length passed.
        actual: usize,
    },
    /// A part of an op (rows or pixels `start..end`) is empty-reversed or runs past the `total`
    /// rows or pixels of the output.
    PartRange {
        /// First row or pixel of the part.
        start: usize,
        /// One past its last.
        end: usize,
        /// Rows or pixels of the whole output.
        total: usize,
    },
    /// The scratch slice is shorter than `scratch_bytes(&shape)`.
    ScratchTooSmall {
        /// `scratch_bytes(&shape)`.
        required: usize,
        /// The length passed.
        actual: usize,
    },
    /// A dimension, stride or dilation is zero.
    ZeroDimension(Dim),
    /// The length a buffer would need does not fit a `usize`.
    LengthOverflow(Buffer),
    /// A padded extent (`input + padding`, or the dilated window) does not fit a `usize`.
    DimensionOverflow(Dim),
    /// The (dilated) window is larger than the padded input along this input dimension, so the
    /// output would be empty.
    WindowLargerThanInput(Dim),
    /// A pool's padding on one side is not smaller than the window along this kernel dimension,
    /// so some window would hold no input tap.
    PaddingNotSmallerThanWindow(Dim),
    /// A zero point outside the int8 range `[-128, 127]`.
    ZeroPointOutOfRange {
        /// Whose zero point.
        operand: Operand,
        /// The value passed.
        value: i32,
    },
    /// An output clamp `[lo, hi]` that is empty or not inside `[-128, 127]`.
    InvalidOutputRange {
        /// Lower bound passed.
        lo: i32,
        /// Upper bound passed.
        hi: i32,
    },
    /// A multiplier that fails [`crate::quant::Multiplier::is_valid`] (or, for an add input, is not
    /// below 1).
    InvalidMultiplier {
        /// The tensor the multiplier rescales (`Output` for per-channel conv multipliers).
        operand: Operand,
        /// The channel (0 for per-tensor multipliers).
        index: usize,
    },
    /// The add's left shift is outside `[0, 22]`.
    InvalidLeftShift(i32),
    /// A dimension that must be a multiple of `divisor` is not (group norm channels, pixel shuffle
    /// input channels).
    NotDivisible {
        /// Which dimension.
        dim: Dim,
        /// The divisor it must be a multiple of.
        divisor: usize,
    },
    /// A real scale (f32 on target) that is not finite and positive.
    InvalidScale(Operand),
    /// A kernel taking a list of inputs got `count` of them; it takes 1 to `max`.
    InputCount {
        /// The number passed.
        count: usize,
        /// The largest number accepted.
        max: usize,
    },
    /// A dimension above the largest the kernel supports.
    DimensionTooLarge {
        /// Which dimension.
        dim: Dim,
        /// The largest accepted value.
        max: usize,
    },
    /// A weight equal to -128 (weights are in `[-127, 127]`, spec 1).
    WeightOutOfRange {
        /// Flat index into the weights slice.
        index: usize,
    },
    /// `bias ± max|x − z_in| · Σ|w|` leaves the i32 range for this output channel, so the int32
    /// accumulator could overflow.
    AccumulatorOverflow {
        /// The output channel.
        channel: usize,
    },
    /// A window-attention shift that is not smaller than the window.
    InvalidShift {
        /// The shift passed.
        shift: usize,
        /// The window size.
        window: usize,
    },
    /// `Σ_m A[row][m] · max|v − z_v|` leaves the i32 range: the int32 accumulator of this row of
    /// an attention application could overflow.
    RowSumOverflow {
        /// The row (query token).
        row: usize,
    },
    /// A convex-upsampling exp table whose entry for code difference 0 is 0 (a weight sum could be 0).
    InvalidExpTable,
    /// A Winograd convolution whose shape is not 3×3, 1×5 or 5×1 with stride 1 and dilation 1.
    NotWinograd,
    /// `Σ|w[c]|` at or above the variant's limit for this output channel (`2^22` for
    /// `F(2×2, 3×3)`, `2^20` for `F(4, 5)`): the Winograd sums could wrap (see
    /// `reference::winograd`), so the convolution must run the direct method.
    WinogradBound {
        /// The output channel.
        channel: usize,
    },
    /// An entry of the Winograd weights or bias that is not the transform of the direct ones.
    WinogradMismatch {
        /// Which slice.
        buffer: Buffer,
        /// Flat index into it.
        index: usize,
    },
}

impl fmt::Display for KernelError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::BufferLength {
                buffer,
                expected,
                actual,
            } => write!(f, "{} has length {actual}, the shape needs {expected}", buffer.name()),
            Self::PartRange { start, end, total } => {
                write!(
                    f,
                    "part {start}..{end} is not inside the output's {total} rows or pixels"
                )
            }
            Self::ScratchTooSmall { required, actual } => {
                write!(f, "scratch has {actual} bytes, the kernel needs {required}")
            }
            Self::ZeroDimension(d) => write!(f, "{} is zero", d.name()),
            Self::LengthOverflow(b) => write!(f, "the length of {} overflows usize", b.name()),
            Self::DimensionOverflow(d) => write!(f, "the padded {} overflows usize", d.name()),
            Self::WindowLargerThanInput(d) => {
                write!(f, "the window is larger than the padded {}: empty output", d.name())
            }
            Self::PaddingNotSmallerThanWindow(d) => {
                write!(f, "pool padding is not smaller than the {}", d.name())
            }
            Self::ZeroPointOutOfRange { operand, value } => {
                write!(f, "{} zero point {value} is outside [-128, 127]", operand.name())
            }
            Self::InvalidOutputRange { lo, hi } => {
                write!(f, "output clamp [{lo}, {hi}] is empty or outside [-128, 127]")
            }
            Self::InvalidMultiplier { operand, index } => {
                write!(f, "{} multiplier {index} is invalid", operand.name())
            }
            Self::InvalidLeftShift(s) => write!(f, "add left shift {s} is outside [0, 22]"),
            Self::NotDivisible { dim, divisor } => write!(f, "{} is not a multiple of {divisor}", dim.name()),
            Self::InvalidScale(operand) => write!(f, "{} scale is not finite and positive", operand.name()),
            Self::InputCount { count, max } => write!(f, "{count} inputs passed, the kernel takes 1 to {max}"),
            Self::DimensionTooLarge { dim, max } => write!(f, "{} is above {max}", dim.name()),
            Self::WeightOutOfRange { index } => write!(f, "weight {index} is -128 (weights are in [-127, 127])"),
            Self::AccumulatorOverflow { channel } => {
                write!(f, "the int32 accumulator of output channel {channel} could overflow")
            }
            Self::InvalidShift { shift, window } => {
                write!(f, "attention shift {shift} is not smaller than the window {window}")
            }
            Self::RowSumOverflow { row } => {
                write!(f, "the int32 accumulator of attention row {row} could overflow")
            }
            Self::InvalidExpTable => write!(f, "convex-upsampling exp table has entry 0 equal to 0"),
            Self::NotWinograd => write!(
                f,
                "a Winograd convolution must be 3x3, 1x5 or 5x1 with stride 1 and dilation 1"
            ),
            Self::WinogradBound { channel } => write!(
                f,
                "output channel {channel} has a weight magnitude sum at the Winograd limit or above: Winograd would not be exact"
            ),
            Self::WinogradMismatch { buffer, index } => write!(
                f,
                "{} entry {index} is not the transform of the direct weights",
                buffer.name()
            ),
        }
    }
}

/// Zero padding of a 2-D window, in pixels on each side.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Padding {
    /// Rows above the input.
    pub top: usize,
    /// Rows below the input.
    pub bottom: usize,
    /// Columns left of the input.
    pub left: usize,
    /// Columns right of the input.
    pub right: usize,
}

impl Padding {
    /// No padding.
    pub const NONE: Self = Self {
        top: 0,
        bottom: 0,
        left: 0,
        right: 0,
    };

    /// The same padding `p` on all four sides.
    pub const fn symmetric(p: usize) -> Self {
        Self {
            top: p,
            bottom: p,
            left: p,
            right: p,
        }
    }

    /// `ph` rows above and below, `pw` columns left and right (PyTorch's `padding = (ph, pw)`).
    pub const fn hw(ph: usize, pw: usize) -> Self {
        Self {
            top: ph,
            bottom: ph,
            left: pw,
            right: pw,
        }
    }
}

/// The output clamp `[lo, hi]` of a kernel: the full int8 range, or a fused ReLU.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct OutputRange {
    /// Smallest output code.
    pub lo: i32,
    /// Largest output code.
    pub hi: i32,
}

impl OutputRange {
    /// `[-128, 127]`: no activation.
    pub const FULL: Self = Self { lo: I8_MIN, hi: I8_MAX };

    /// Fused ReLU for an output zero point `z_out`: `[max(z_out, -128), 127]` (real 0 is code
    /// `z_out`).
    pub fn relu(z_out: i32) -> Self {
        Self {
            lo: z_out.clamp(I8_MIN, I8_MAX),
            hi: I8_MAX,
        }
    }

    /// Checks `-128 ≤ lo ≤ hi ≤ 127`.
    pub fn check(self) -> Result<(), KernelError> {
        if I8_MIN <= self.lo && self.lo <= self.hi && self.hi <= I8_MAX {
            Ok(())
        } else {
            Err(KernelError::InvalidOutputRange {
                lo: self.lo,
                hi: self.hi,
            })
        }
    }
}

/// The shape of an elementwise kernel: a flat tensor of `len` elements (any layout, the same for
/// every operand).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ElementwiseShape {
    /// Element count, at least 1.
    pub len: usize,
}

impl ElementwiseShape {
    /// A flat tensor of `len` elements.
    pub const fn new(len: usize) -> Self {
        Self { len }
    }

    pub(crate) fn check(&self) -> Result<(), KernelError> {
        if self.len == 0 {
            Err(KernelError::ZeroDimension(Dim::Length))
        } else {
            Ok(())
        }
    }
}

/// Checks `dim != 0`.
pub(crate) fn nonzero(value: usize, dim: Dim) -> Result<(), KernelError> {
    if value == 0 {
        Err(KernelError::ZeroDimension(dim))
    } else {
        Ok(())
    }
}

/// Checks that the part `rows` lies inside `0..total` (an empty part is accepted).
pub(crate) fn check_part(rows: &core::ops::Range<usize>, total: usize) -> Result<(), KernelError> {
    if rows.start > rows.end || rows.end > total {
        Err(KernelError::PartRange {
            start: rows.start,
            end: rows.end,
            total,
        })
    } else {
        Ok(())
    }
}

/// Checks that a slice has exactly the length a shape implies.
pub(crate) fn check_len(buffer: Buffer, expected: usize, actual: usize) -> Result<(), KernelError> {
    if expected == actual {
        Ok(())
    } else {
        Err(KernelError::BufferLength {
            buffer,
            expected,
            actual,
        })
    }
}

/// Checks that the scratch slice holds at least `required` bytes.
pub(crate) fn check_scratch(required: usize, actual: usize) -> Result<(), KernelError> {
    if actual >= required {
        Ok(())
    } else {
        Err(KernelError::ScratchTooSmall { required, actual })
    }
}

/// Checks an int8 zero point.
pub(crate) fn check_zero_point(operand: Operand, value: i32) -> Result<(), KernelError> {
    if (I8_MIN..=I8_MAX).contains(&value) {
        Ok(())
    } else {
        Err(KernelError::ZeroPointOutOfRange { operand, value })
    }
}

/// The product of `factors`, or [`KernelError::LengthOverflow`].
pub(crate) fn checked_len(buffer: Buffer, factors: &[usize]) -> Result<usize, KernelError> {
    factors
        .iter()
        .try_fold(1usize, |acc, &f| acc.checked_mul(f))
        .ok_or(KernelError::LengthOverflow(buffer))
}

/// Output extent of a sliding window along one axis:
/// `(input + pad_before + pad_after − ((kernel − 1) · dilation + 1)) / stride + 1`.
///
/// All arguments except the paddings must be non-zero (checked by the caller). `dim` names the
/// input dimension in errors.
pub(crate) fn window_output(
    input: usize,
    pad_before: usize,
    pad_after: usize,
    kernel: usize,
    stride: usize,
    dilation: usize,
    dim: Dim,
) -> Result<usize, KernelError> {
    let padded = input
        .checked_add(pad_before)
        .and_then(|v| v.checked_add(pad_after))
        .ok_or(KernelError::DimensionOverflow(dim))?;
    let window = (kernel - 1)
        .checked_mul(dilation)
        .and_then(|v| v.checked_add(1))
        .ok_or(KernelError::DimensionOverflow(dim))?;
    if window > padded {
        return Err(KernelError::WindowLargerThanInput(dim));
    }
    Ok((padded - window) / stride + 1)
}
