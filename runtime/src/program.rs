//! The static integer program stored in a blob's program bytes (`docs/format.md`, "Program").
//!
//! Layout of the program bytes, decoded without allocation:
//!
//! ```text
//! [ProgramHeader, postcard]  [Option<StreamPlan>, postcard; format 3 only]
//! [TensorDesc × tensor_count, fixed TENSOR_RECORD_LEN-byte records]
//! [Op × op_count, postcard, one after the other]
//! ```
//!
//! The tensor table is a fixed-size little-endian record per tensor so the engine can read any
//! tensor in O(1); the header and the ops are postcard-encoded and decoded one at a time with
//! `postcard::take_from_bytes` (bounded: every list has a fixed capacity). Tensor `i` for
//! `i < graph tensors` is the graph's `TensorId(i)`; the converter appends its own temporaries
//! (int8 copies of int16 tensors, pre-activations of sigmoid / tanh convs) after them.
//!
//! Activations are NHWC; the `zero_point` of a [`TensorDesc`] is the one the kernels use, its
//! `scale` is for reports only (kernels get every real factor as a multiplier or an explicit f32
//! op parameter).

use crate::config::MAX_OFFSETS;
use crate::format::ItemRef;
use crate::quant::Multiplier;
use serde::{Deserialize, Serialize};

/// Bytes of one tensor record in the tensor table.
pub const TENSOR_RECORD_LEN: usize = 32;

/// Most inputs of one concat op.
pub const MAX_CONCAT_INPUTS: usize = 8;

/// Most frames of a program (the reference and its neighbours).
pub const MAX_FRAMES: usize = MAX_OFFSETS + 1;

/// Element type of a tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum DType {
    /// int8, `real = scale·(q − zero_point)`.
    I8,
    /// int16, symmetric (`zero_point` 0): Q15 or the inverse-depth scale.
    I16,
    /// uint16 probabilities, `real = p / 65535`.
    U16,
    /// f32 (poses, intrinsics, output depth).
    F32,
}

impl DType {
    /// Bytes per element (also the required alignment of a tensor's offset).
    pub const fn size(self) -> usize {
        match self {
            DType::I8 => 1,
            DType::I16 | DType::U16 => 2,
            DType::F32 => 4,
        }
    }

    fn code(self) -> u32 {
        match self {
            DType::I8 => 0,
            DType::I16 => 1,
            DType::U16 => 2,
            DType::F32 => 3,
        }
    }

    fn from_code(c: u32) -> Option<Self> {
        Some(match c {
            0 => DType::I8,
            1 => DType::I16,
            2 => DType::U16,
            3 => DType::F32,
            _ => return None,
        })
    }
}

/// One tensor of the program: where it lives in the arena and how its codes map to reals.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TensorDesc {
    /// Byte offset in the arena (a multiple of the element size).
    pub offset: u32,
    /// Bytes (`h·w·c·size`, or 0 for a tensor with no storage such as the f32 output depth,
    /// which the engine writes to the caller's slice).
    pub bytes: u32,
    /// Element type.
    pub dtype: DType,
    /// Height.
    pub h: u32,
    /// Width.
    pub w: u32,
    /// Channels (innermost, NHWC).
    pub c: u32,
    /// Zero point (0 for every type but I8).
    pub zero_point: i32,
    /// Real step of one code, for reports only.
    pub scale: f32,
}

impl TensorDesc {
    /// Elements `h·w·c` (saturating).
    pub fn elements(&self) -> usize {
        (self.h as usize)
            .saturating_mul(self.w as usize)
            .saturating_mul(self.c as usize)
    }

    /// The fixed little-endian record.
    pub fn encode(&self) -> [u8; TENSOR_RECORD_LEN] {
        let mut r = [0u8; TENSOR_RECORD_LEN];
        let words = [
            self.offset,
            self.bytes,
            self.dtype.code(),
            self.h,
            self.w,
            self.c,
            self.zero_point as u32,
            self.scale.to_bits(),
        ];
        for (chunk, w) in r.chunks_exact_mut(4).zip(words) {
            chunk.copy_from_slice(&w.to_le_bytes());
        }
        r
    }

    /// Decodes a record; `None` for an unknown dtype.
    pub fn decode(r: &[u8; TENSOR_RECORD_LEN]) -> Option<Self> {
        let word = |i: usize| u32::from_le_bytes([r[4 * i], r[4 * i + 1], r[4 * i + 2], r[4 * i + 3]]);
        Some(Self {
            offset: word(0),
            bytes: word(1),
            dtype: DType::from_code(word(2))?,
            h: word(3),
            w: word(4),
            c: word(5),
            zero_point: word(6) as i32,
            scale: f32::from_bits(word(7)),
        })
    }
}

/// What the program needs besides its tensors and ops.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ProgramHeader {
    /// Tensors in the table.
    pub tensor_count: u32,
    /// Ops after the table.
    pub op_count: u32,
    /// Arena offset of the kernels' scratch region.
    pub scratch_offset: u32,
    /// Bytes of one worker's scratch slot (the largest scratch need of any op on any kernel
    /// path); the region holds `scratch_slots` slots one after the other.
    pub scratch_bytes: u32,
    /// Scratch slots, i.e. the most workers one op may be split over (the engine refuses more).
    pub scratch_slots: u32,
    /// Arena offset of the staging region (per-channel multipliers and norm constants copied out
    /// of the data section into the kernels' struct types).
    pub staging_offset: u32,
    /// Its bytes.
    pub staging_bytes: u32,
    /// Frame inputs: offset and tensor (I8 `[H, W, 3]`, the camera grid: u8 − 128).
    pub frames: heapless::Vec<(i32, u32), MAX_FRAMES>,
    /// The intrinsics tensor (F32 `[1, 1, 4]`).
    pub intrinsics: u32,
    /// The final inverse depth (I16 `[H, W, 1]`) and its real scale.
    pub inverse_depth: (u32, f32),
    /// The refined poses returned by the engine: offset and tensor (F32 `[1, 1, 6]`).
    pub poses: heapless::Vec<(i32, u32), MAX_OFFSETS>,
    /// Which network module each op belongs to, as spans in op order (for profiles only; the
    /// engine ignores it): span `i` covers ops `first_op[i]..first_op[i + 1]`.
    pub modules: heapless::Vec<ModuleSpan, MAX_MODULE_SPANS>,
}

/// Most cache slots of a [`StreamPlan`] (a ring over the model's frame-offset span).
pub const MAX_CACHE_SLOTS: usize = 32;

/// How the program runs on a camera stream (blob format 3; `docs/format.md`, "Stream plan"): the
/// per-frame part (the MAE encoder) once per camera frame into a ring of cache slots, the
/// per-reference part (heads, LGE, CTA, refiner, upsampling) from the cache.
///
/// Slot `k` is the arena bytes `cache_offset + k·slot_bytes ..` and holds one camera frame: its
/// input codes (the bytes of the encoder frame's input tensor) followed by its features (the bytes
/// of the encoder frame's features tensor, at `features_at`). Before the per-reference part, the
/// engine copies each slot into the input and features tensors of the frame at that offset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StreamPlan {
    /// The frame offset whose encoder ops are the per-frame program.
    pub encoder_frame: i32,
    /// The per-frame program: ops `encoder_ops.0 .. encoder_ops.1`.
    pub encoder_ops: (u32, u32),
    /// The per-reference program: ops `reference_first_op .. op_count`.
    pub reference_first_op: u32,
    /// Arena offset of slot 0.
    pub cache_offset: u32,
    /// Bytes of one slot (a multiple of the arena alignment).
    pub slot_bytes: u32,
    /// Slots in the ring (at least the span `max − min + 1` of the frame offsets).
    pub slots: u32,
    /// Byte offset of the features inside a slot (after the input codes).
    pub features_at: u32,
    /// Per frame offset: its input tensor and its features tensor in the program.
    pub frames: heapless::Vec<StreamFrame, MAX_FRAMES>,
}

impl StreamPlan {
    /// Arena bytes of the whole ring.
    pub fn cache_bytes(&self) -> usize {
        (self.slot_bytes as usize).saturating_mul(self.slots as usize)
    }
}

/// One frame offset of a [`StreamPlan`]: the tensors a cache slot is copied into.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct StreamFrame {
    /// Frame offset.
    pub offset: i32,
    /// Its input tensor (one of [`ProgramHeader::frames`]).
    pub input: u32,
    /// Its features tensor (the last output of its encoder).
    pub features: u32,
}

/// Most module spans of a program.
pub const MAX_MODULE_SPANS: usize = 32;

/// The ops from `first_op` up to the next span's belong to module `name` (`mae`, `refine_depth`,
/// ...: the converter graph's top-level modules).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ModuleSpan {
    /// Module name.
    pub name: heapless::String<24>,
    /// Its first op.
    pub first_op: u32,
}

/// One input of a [`Op::Concat`], requantized to the output's scale when `requant` is set.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ConcatIn {
    /// Input tensor (I8).
    pub tensor: u32,
    /// `s_in / s_out`, when the input's parameters differ from the output's.
    pub requant: Option<Multiplier>,
}

/// One op of the program. Tensor operands are indices into the tensor table; zero points come
/// from the tensors' descriptions; arrays are [`ItemRef`]s into the data section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Op {
    /// Fill with the zero point (I8) or 0.
    Zeros {
        /// Output.
        output: u32,
    },
    /// `conv2d_s8`: weights OHWI i8, bias i32 per output channel, multipliers as (mantissa,
    /// shift) i32 pairs.
    Conv {
        /// Input (I8).
        input: u32,
        /// Output (I8).
        output: u32,
        /// `(kh, kw)`.
        kernel: (u32, u32),
        /// `(sh, sw)`.
        stride: (u32, u32),
        /// `(ph, pw)` on both sides.
        pad: (u32, u32),
        /// OHWI int8 weights.
        weights: ItemRef,
        /// int32 bias.
        bias: ItemRef,
        /// int32 pairs `(mantissa, shift)`.
        multipliers: ItemRef,
        /// Fused ReLU (clamp at the output zero point).
        relu: bool,
    },
    /// `max_pool_s8`.
    MaxPool {
        /// Input.
        input: u32,
        /// Output.
        output: u32,
        /// Window side.
        kernel: u32,
        /// Stride.
        stride: u32,
        /// Padding on each side.
        pad: u32,
    },
    /// `adaptive_avg_pool_s8` to the output size.
    AdaptiveAvgPool {
        /// Input.
        input: u32,
        /// Output.
        output: u32,
    },
    /// `resize_bilinear_s8` to the output size.
    ResizeBilinear {
        /// Input.
        input: u32,
        /// Output.
        output: u32,
    },
    /// `pixel_shuffle_s8`.
    PixelShuffle {
        /// Input.
        input: u32,
        /// Output.
        output: u32,
        /// Upscale factor.
        factor: u32,
    },
    /// `group_norm_s8`; channels are 4 i32 each: gamma mantissa, gamma shift, gamma negative,
    /// beta.
    GroupNorm {
        /// Input.
        input: u32,
        /// Output.
        output: u32,
        /// Groups.
        groups: u32,
        /// Q48 epsilon.
        eps: u64,
        /// Per-channel constants.
        channels: ItemRef,
        /// Fused ReLU.
        relu: bool,
    },
    /// `layer_norm_s8` over the channels of each position (constants as for GroupNorm).
    LayerNorm {
        /// Input.
        input: u32,
        /// Output.
        output: u32,
        /// Q48 epsilon.
        eps: u64,
        /// Per-channel constants.
        channels: ItemRef,
    },
    /// `lut_s8` (256 i8 entries).
    LutS8 {
        /// Input.
        input: u32,
        /// Output.
        output: u32,
        /// Table.
        table: ItemRef,
    },
    /// `lut_s8_to_s16` (256 i16 entries): sigmoid / tanh into Q15 or the inverse-depth scale.
    LutS8ToS16 {
        /// Input (I8).
        input: u32,
        /// Output (I16).
        output: u32,
        /// Table.
        table: ItemRef,
    },
    /// `requantize_s8_s8`.
    RequantS8 {
        /// Input.
        input: u32,
        /// Output.
        output: u32,
        /// `s_in / s_out` (folds a constant factor too).
        multiplier: Multiplier,
    },
    /// `requantize_s16_s8`.
    RequantS16S8 {
        /// Input (I16).
        input: u32,
        /// Output (I8).
        output: u32,
        /// `s_in / s_out`.
        multiplier: Multiplier,
    },
    /// `pad_bottom_right_s8` to the output size (pads with the zero point).
    Pad {
        /// Input.
        input: u32,
        /// Output.
        output: u32,
    },
    /// `crop_s8`: the top-left output-size corner.
    Crop {
        /// Input.
        input: u32,
        /// Output.
        output: u32,
    },
    /// `slice_channels_s8` from channel `start`.
    Slice {
        /// Input.
        input: u32,
        /// Output.
        output: u32,
        /// First channel.
        start: u32,
        /// Requantization when the parameters differ.
        requant: Option<Multiplier>,
    },
    /// `concat_channels_s8`.
    Concat {
        /// Output.
        output: u32,
        /// Inputs in channel order.
        inputs: heapless::Vec<ConcatIn, MAX_CONCAT_INPUTS>,
    },
    /// `add_s8` (TFLite ADD).
    AddS8 {
        /// First input.
        a: u32,
        /// Second input.
        b: u32,
        /// Output.
        output: u32,
        /// Left shift.
        left_shift: i32,
        /// First input's multiplier.
        multiplier_a: Multiplier,
        /// Second input's multiplier.
        multiplier_b: Multiplier,
        /// Output multiplier.
        multiplier_out: Multiplier,
        /// Fused ReLU.
        relu: bool,
    },
    /// `add_s16` (inverse depth += a Q15 step).
    AddS16 {
        /// First input.
        a: u32,
        /// Second input.
        b: u32,
        /// Output.
        output: u32,
        /// `s_a / s_out`.
        multiplier_a: Multiplier,
        /// `s_b / s_out`.
        multiplier_b: Multiplier,
    },
    /// `add_pose` (F32 6-vectors).
    AddPose {
        /// Pose.
        a: u32,
        /// Delta.
        b: u32,
        /// Output.
        output: u32,
    },
    /// `mul_q15`.
    MulQ15 {
        /// First input.
        a: u32,
        /// Second input.
        b: u32,
        /// Output.
        output: u32,
    },
    /// `gru_update_q15`.
    GruUpdate {
        /// State.
        h: u32,
        /// Gate.
        z: u32,
        /// Candidate.
        q: u32,
        /// Output.
        output: u32,
    },
    /// `window_attention_s8`.
    WindowAttention {
        /// q then k channels (I8, one zero point).
        qk: u32,
        /// v (I8).
        v: u32,
        /// Output (I8).
        output: u32,
        /// Heads.
        heads: u32,
        /// Window side.
        window: u32,
        /// Cyclic shift.
        shift: u32,
        /// Relative-position bias in the logit domain, i32 `[(2w−1)²][heads]`.
        bias: ItemRef,
        /// Logit multiplier.
        logit_multiplier: Multiplier,
        /// Output multiplier.
        output_multiplier: Multiplier,
        /// Shift-mask logit.
        mask_logit: i32,
    },
    /// `pose_mean_s8`: I8 `[h, w, 6]` to F32 `[1, 1, 6]`.
    PoseMean {
        /// Input.
        input: u32,
        /// Output.
        output: u32,
        /// The input's real scale.
        scale: f32,
    },
    /// `pose_to_map_s8`: F32 pose broadcast to an I8 map.
    PoseToMap {
        /// Input pose.
        input: u32,
        /// Output map.
        output: u32,
        /// The output's real scale.
        scale: f32,
    },
    /// `warp_s8`.
    Warp {
        /// Feature (I8).
        feature: u32,
        /// Inverse depth (I16).
        inverse_depth: u32,
        /// Pose (F32).
        pose: u32,
        /// Intrinsics (F32).
        intrinsics: u32,
        /// Output (I8, the feature's parameters).
        output: u32,
        /// Real scale of the inverse depth.
        inverse_depth_scale: f32,
        /// Network input pixels per feature pixel.
        stride: u32,
    },
    /// `squared_diff_mean_s8`.
    SquaredDiffMean {
        /// Reference feature.
        reference: u32,
        /// Warped features.
        warped: heapless::Vec<u32, MAX_OFFSETS>,
        /// Output.
        output: u32,
        /// `s² / (K · s_out)`.
        multiplier: Multiplier,
    },
    /// `attention_matrix_s8`.
    AttentionMatrix {
        /// Q.
        q: u32,
        /// K.
        k: u32,
        /// Output (U16 `[N, N]`, stored as h = N, w = N, c = 1).
        output: u32,
        /// Logit multiplier.
        logit_multiplier: Multiplier,
    },
    /// `attention_apply_s8`.
    AttentionApply {
        /// A (U16).
        a: u32,
        /// V (I8).
        v: u32,
        /// Output.
        output: u32,
        /// Output multiplier.
        output_multiplier: Multiplier,
    },
    /// `convex_upsample_s16`.
    ConvexUpsample {
        /// Inverse depth (I16).
        inverse_depth: u32,
        /// Mask (I8).
        mask: u32,
        /// Output (I16, the input's scale).
        output: u32,
        /// Factor.
        factor: u32,
        /// 256 u32 exp entries (stored as i32).
        exp_table: ItemRef,
    },
    /// `inverse_depth_to_output`: the final I16 inverse depth into the caller's f32 slices.
    DepthOutput {
        /// Input (I16).
        input: u32,
        /// Its real scale.
        scale: f32,
    },
    /// A 3×3, stride-1 [`Op::Conv`] that the paths with Winograd loops compute with the exact
    /// integer Winograd `F(2×2, 3×3)` (`kernels::reference::winograd`), the others by the direct
    /// method on the same weights, with the same bytes. Format version 4.
    ConvWinograd {
        /// Input (I8).
        input: u32,
        /// Output (I8).
        output: u32,
        /// `(ph, pw)` on both sides.
        pad: (u32, u32),
        /// Packed int8 weights, as [`Op::Conv`]'s.
        weights: ItemRef,
        /// int32 bias, as [`Op::Conv`]'s.
        bias: ItemRef,
        /// int32 pairs `(mantissa, shift)`.
        multipliers: ItemRef,
        /// Fused ReLU (clamp at the output zero point).
        relu: bool,
        /// The transformed weights `Û`, i16 in the `8x4` Winograd layout.
        transformed_weights: ItemRef,
        /// `b̂ = bias − z_in · Σ w` per output channel, i32.
        transformed_bias: ItemRef,
    },
    /// A 1×5 or 5×1, stride-1 [`Op::Conv`] (the SepConvGRU's) that the paths with 1-D Winograd
    /// loops compute with the exact integer Winograd `F(4, 5)` along the kernel's long axis
    /// (`kernels::reference::winograd1d`), the others by the direct method on the same weights,
    /// with the same bytes. Format version 5.
    ConvWinograd1d {
        /// Input (I8).
        input: u32,
        /// Output (I8).
        output: u32,
        /// `(kh, kw)`: `(1, 5)` or `(5, 1)`.
        kernel: (u32, u32),
        /// `(ph, pw)` on both sides.
        pad: (u32, u32),
        /// Packed int8 weights, as [`Op::Conv`]'s.
        weights: ItemRef,
        /// int32 bias, as [`Op::Conv`]'s.
        bias: ItemRef,
        /// int32 pairs `(mantissa, shift)`.
        multipliers: ItemRef,
        /// Fused ReLU (clamp at the output zero point).
        relu: bool,
        /// The transformed weights `Û`, i16 in the `8x4` Winograd layout with 8 positions.
        transformed_weights: ItemRef,
        /// `b̂ = bias − z_in · Σ w` per output channel, i32.
        transformed_bias: ItemRef,
    },
}

impl Op {
    /// The kernel `(kh, kw)` of a Winograd convolution ([`Op::ConvWinograd`]: 3×3,
    /// [`Op::ConvWinograd1d`]: its `kernel`); `None` for every other op.
    pub fn winograd_kernel(&self) -> Option<(u32, u32)> {
        match self {
            Op::ConvWinograd { .. } => Some((3, 3)),
            Op::ConvWinograd1d { kernel, .. } => Some(*kernel),
            _ => None,
        }
    }

    /// The tensor the op writes (`None` for [`Op::DepthOutput`], which writes the caller's
    /// slices).
    pub fn output(&self) -> Option<u32> {
        use Op::*;
        match self {
            Zeros { output }
            | Conv { output, .. }
            | ConvWinograd { output, .. }
            | ConvWinograd1d { output, .. }
            | MaxPool { output, .. }
            | AdaptiveAvgPool { output, .. }
            | ResizeBilinear { output, .. }
            | PixelShuffle { output, .. }
            | GroupNorm { output, .. }
            | LayerNorm { output, .. }
            | LutS8 { output, .. }
            | LutS8ToS16 { output, .. }
            | RequantS8 { output, .. }
            | RequantS16S8 { output, .. }
            | Pad { output, .. }
            | Crop { output, .. }
            | Slice { output, .. }
            | Concat { output, .. }
            | AddS8 { output, .. }
            | AddS16 { output, .. }
            | AddPose { output, .. }
            | MulQ15 { output, .. }
            | GruUpdate { output, .. }
            | WindowAttention { output, .. }
            | PoseMean { output, .. }
            | PoseToMap { output, .. }
            | Warp { output, .. }
            | SquaredDiffMean { output, .. }
            | AttentionMatrix { output, .. }
            | AttentionApply { output, .. }
            | ConvexUpsample { output, .. } => Some(*output),
            DepthOutput { .. } => None,
        }
    }

    /// Calls `f` with every input tensor of the op, in order.
    pub fn for_each_input(&self, mut f: impl FnMut(u32)) {
        use Op::*;
        match self {
            Zeros { .. } => {}
            Conv { input, .. }
            | ConvWinograd { input, .. }
            | ConvWinograd1d { input, .. }
            | MaxPool { input, .. }
            | AdaptiveAvgPool { input, .. }
            | ResizeBilinear { input, .. }
            | PixelShuffle { input, .. }
            | GroupNorm { input, .. }
            | LayerNorm { input, .. }
            | LutS8 { input, .. }
            | LutS8ToS16 { input, .. }
            | RequantS8 { input, .. }
            | RequantS16S8 { input, .. }
            | Pad { input, .. }
            | Crop { input, .. }
            | Slice { input, .. }
            | PoseMean { input, .. }
            | PoseToMap { input, .. }
            | DepthOutput { input, .. } => f(*input),
            Concat { inputs, .. } => inputs.iter().for_each(|i| f(i.tensor)),
            AddS8 { a, b, .. } | AddS16 { a, b, .. } | AddPose { a, b, .. } | MulQ15 { a, b, .. } => {
                f(*a);
                f(*b)
            }
            GruUpdate { h, z, q, .. } => {
                f(*h);
                f(*z);
                f(*q)
            }
            WindowAttention { qk, v, .. } => {
                f(*qk);
                f(*v)
            }
            Warp {
                feature,
                inverse_depth,
                pose,
                intrinsics,
                ..
            } => {
                f(*feature);
                f(*inverse_depth);
                f(*pose);
                f(*intrinsics)
            }
            SquaredDiffMean { reference, warped, .. } => {
                f(*reference);
                warped.iter().for_each(|w| f(*w))
            }
            AttentionMatrix { q, k, .. } => {
                f(*q);
                f(*k)
            }
            AttentionApply { a, v, .. } => {
                f(*a);
                f(*v)
            }
            ConvexUpsample {
                inverse_depth, mask, ..
            } => {
                f(*inverse_depth);
                f(*mask)
            }
        }
    }

    /// Short name, for reports and errors.
    pub fn kind(&self) -> &'static str {
        use Op::*;
        match self {
            Zeros { .. } => "zeros",
            Conv { .. } => "conv",
            ConvWinograd { .. } => "conv_winograd",
            ConvWinograd1d { .. } => "conv_winograd_1d",
            MaxPool { .. } => "max_pool",
            AdaptiveAvgPool { .. } => "adaptive_avg_pool",
            ResizeBilinear { .. } => "resize_bilinear",
            PixelShuffle { .. } => "pixel_shuffle",
            GroupNorm { .. } => "group_norm",
            LayerNorm { .. } => "layer_norm",
            LutS8 { .. } => "lut_s8",
            LutS8ToS16 { .. } => "lut_s8_to_s16",
            RequantS8 { .. } => "requant_s8",
            RequantS16S8 { .. } => "requant_s16_s8",
            Pad { .. } => "pad",
            Crop { .. } => "crop",
            Slice { .. } => "slice",
            Concat { .. } => "concat",
            AddS8 { .. } => "add_s8",
            AddS16 { .. } => "add_s16",
            AddPose { .. } => "add_pose",
            MulQ15 { .. } => "mul_q15",
            GruUpdate { .. } => "gru_update",
            WindowAttention { .. } => "window_attention",
            PoseMean { .. } => "pose_mean",
            PoseToMap { .. } => "pose_to_map",
            Warp { .. } => "warp",
            SquaredDiffMean { .. } => "squared_diff_mean",
            AttentionMatrix { .. } => "attention_matrix",
            AttentionApply { .. } => "attention_apply",
            ConvexUpsample { .. } => "convex_upsample",
            DepthOutput { .. } => "depth_output",
        }
    }
}
