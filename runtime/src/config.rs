//! The model configuration: every width, the input size, the frame offsets and the schedule.
//!
//! A checkpoint carries it as JSON in its safetensors metadata (`ctadepth.config`, see
//! `docs/checkpoint.md`) and every tool reads it from there; nothing downstream hard-codes a
//! preset. The field names here are the JSON names.

use core::fmt;
use serde::{Deserialize, Serialize};

/// Most frame offsets a configuration may list (per list).
pub const MAX_OFFSETS: usize = 8;

/// A list of signed frame offsets relative to the reference frame (never 0).
pub type Offsets = heapless::Vec<i32, MAX_OFFSETS>;

/// Feature stride of the refiner grid: the ResNet stem, layer2's stride and the MAE output conv
/// put the features at 1/8 of the input. Structural, not configurable.
pub const FEATURE_STRIDE: u32 = 8;

/// Largest downsampling in the network (ResNet layer4): input sizes must be multiples of it.
pub const INPUT_MULTIPLE: u32 = 32;

/// Channels of the convex-upsampling mask: 9 taps x 8 x 8 sub-pixels.
pub const MASK_CHANNELS: u32 = 9 * FEATURE_STRIDE * FEATURE_STRIDE;

/// Pool sizes of the PPM branches, in branch order.
pub const PPM_POOL_SIZES: [u32; 4] = [1, 2, 3, 6];

/// The full configuration of one CTA-Depth network (spec 0.1).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Preset name (informational: every width below is authoritative).
    pub preset: heapless::String<32>,
    /// Network input height in pixels (multiple of 32).
    pub height: u32,
    /// Network input width in pixels (multiple of 32).
    pub width: u32,
    /// ResNet18 layer1..layer4 widths (MAE encoder; the context nets use the first three).
    pub resnet_widths: [u32; 4],
    /// PPM width C_p.
    pub ppm_channels: u32,
    /// Attention-layer width E at 1/4, 1/8, 1/16, 1/32.
    pub mae_dims: [u32; 4],
    /// Attention heads at 1/4, 1/8, 1/16, 1/32.
    pub mae_heads: [u32; 4],
    /// Attention window side.
    pub window_size: u32,
    /// MLP hidden width = `mlp_ratio` * E.
    pub mlp_ratio: u32,
    /// Channels of the 1/8 feature F.
    pub feature_dim: u32,
    /// Hidden width of the initial depth head.
    pub depth_head_dim: u32,
    /// Hidden width of the initial pose head.
    pub pose_head_dim: u32,
    /// Width of the context nets' `upconv1` and `upconv1_fusion`.
    pub cnet_up_dim: u32,
    /// GRU hidden width (also the update heads' hidden width).
    pub hidden_dim: u32,
    /// Context channels F^c.
    pub context_dim: u32,
    /// Temporal-extractor width (`convc1`, `convc2`, `convd1`, `convp1`, LGE extractor).
    pub motion_dim: u32,
    /// Output width of `convd2` / `convp2`.
    pub dfm_dim: u32,
    /// CTA query/key width (= LGE phi width).
    pub dqk: u32,
    /// Hidden width of the up-mask head.
    pub mask_dim: u32,
    /// Neighbour frames that are refined.
    pub refine_offsets: Offsets,
    /// Frames that feed the long-range geometry embedding.
    pub lge_offsets: Offsets,
    /// Refinement stages m.
    pub stages: u32,
    /// Iterations per stage n.
    pub iters: u32,
}

/// A configuration field that is inconsistent, with the reason.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConfigError {
    /// The JSON name of the offending field.
    pub field: &'static str,
    /// What is wrong with it.
    pub reason: &'static str,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "config field `{}`: {}", self.field, self.reason)
    }
}

#[cfg(feature = "std")]
impl std::error::Error for ConfigError {}

fn check(ok: bool, field: &'static str, reason: &'static str) -> Result<(), ConfigError> {
    if ok {
        Ok(())
    } else {
        Err(ConfigError { field, reason })
    }
}

fn check_offsets(list: &Offsets, field: &'static str) -> Result<(), ConfigError> {
    for (i, o) in list.iter().enumerate() {
        check(*o != 0, field, "offset 0 is the reference frame and cannot be listed")?;
        check(!list[..i].contains(o), field, "duplicate offset")?;
    }
    Ok(())
}

impl ModelConfig {
    /// Checks every consistency rule of `docs/checkpoint.md`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check(
            self.height > 0 && self.height.is_multiple_of(INPUT_MULTIPLE),
            "height",
            "must be a positive multiple of 32",
        )?;
        check(
            self.width > 0 && self.width.is_multiple_of(INPUT_MULTIPLE),
            "width",
            "must be a positive multiple of 32",
        )?;
        check(
            self.resnet_widths.iter().all(|&w| w > 0),
            "resnet_widths",
            "every width must be > 0",
        )?;
        check(
            self.ppm_channels > 0 && self.ppm_channels.is_multiple_of(2),
            "ppm_channels",
            "must be positive and even (GroupNorm uses ppm_channels / 2 groups)",
        )?;
        check(
            self.mae_dims.iter().all(|&w| w > 0),
            "mae_dims",
            "every width must be > 0",
        )?;
        check(
            self.mae_heads.iter().all(|&h| h > 0),
            "mae_heads",
            "every head count must be > 0",
        )?;
        check(
            self.mae_dims
                .iter()
                .zip(self.mae_heads.iter())
                .all(|(d, h)| d.is_multiple_of(*h)),
            "mae_heads",
            "each attention width must be divisible by its head count",
        )?;
        check(
            self.mae_dims[1..].iter().all(|d| d.is_multiple_of(4)),
            "mae_dims",
            "the widths at 1/8, 1/16 and 1/32 must be divisible by 4 (PixelShuffle(2) feeds the next level)",
        )?;
        check(
            self.window_size >= 2,
            "window_size",
            "must be at least 2 (the second block shifts by window_size / 2)",
        )?;
        check(self.mlp_ratio > 0, "mlp_ratio", "must be > 0")?;
        let widths: [(u32, &'static str); 11] = [
            (self.feature_dim, "feature_dim"),
            (self.depth_head_dim, "depth_head_dim"),
            (self.pose_head_dim, "pose_head_dim"),
            (self.cnet_up_dim, "cnet_up_dim"),
            (self.hidden_dim, "hidden_dim"),
            (self.context_dim, "context_dim"),
            (self.motion_dim, "motion_dim"),
            (self.dfm_dim, "dfm_dim"),
            (self.dqk, "dqk"),
            (self.mask_dim, "mask_dim"),
            (self.stages, "stages"),
        ];
        for (w, name) in widths {
            check(w > 0, name, "must be > 0")?;
        }
        check(self.iters > 0, "iters", "must be > 0")?;
        check(
            self.hidden_dim > 6,
            "hidden_dim",
            "must exceed 6 (the pose encoder appends the 6-vector to hidden_dim - 6 channels)",
        )?;
        check_offsets(&self.refine_offsets, "refine_offsets")?;
        check_offsets(&self.lge_offsets, "lge_offsets")?;
        check(
            !self.refine_offsets.is_empty(),
            "refine_offsets",
            "must list at least one frame",
        )?;
        let extra = self
            .lge_offsets
            .iter()
            .filter(|o| !self.refine_offsets.contains(o))
            .count();
        check(
            self.refine_offsets.len() + extra <= MAX_OFFSETS,
            "lge_offsets",
            "refine_offsets and lge_offsets together may name at most 8 distinct frames",
        )?;
        Ok(())
    }

    /// Every non-reference frame offset that the network reads (refined first, in config order,
    /// then the LGE-only ones), without duplicates.
    pub fn neighbour_offsets(&self) -> Offsets {
        let mut all = Offsets::new();
        for o in self.refine_offsets.iter().chain(self.lge_offsets.iter()) {
            if !all.contains(o) {
                // validate() bounds the union by MAX_OFFSETS.
                let _ = all.push(*o);
            }
        }
        all
    }

    /// Every frame offset the network reads, the reference (0) first.
    pub fn frame_offsets(&self) -> heapless::Vec<i32, { MAX_OFFSETS + 1 }> {
        let mut all = heapless::Vec::new();
        let _ = all.push(0);
        for o in self.neighbour_offsets().iter() {
            let _ = all.push(*o);
        }
        all
    }

    /// Height of the 1/8 refiner grid.
    pub fn feat_height(&self) -> u32 {
        self.height / FEATURE_STRIDE
    }

    /// Width of the 1/8 refiner grid.
    pub fn feat_width(&self) -> u32 {
        self.width / FEATURE_STRIDE
    }

    /// Output channels of the depth encoder's `convd` (the inverse depth makes `hidden_dim`).
    pub fn convd_out(&self) -> u32 {
        self.hidden_dim - 1
    }

    /// Output channels of the pose encoder's `convp` (the 6-vector makes `hidden_dim`).
    pub fn convp_out(&self) -> u32 {
        self.hidden_dim - 6
    }

    /// GRU input width: context then encoder output.
    pub fn gru_input_dim(&self) -> u32 {
        self.context_dim + self.hidden_dim
    }

    /// Head width of attention level `level` (0 = 1/4).
    pub fn head_dim(&self, level: usize) -> u32 {
        self.mae_dims[level] / self.mae_heads[level]
    }

    /// The `paper` preset (spec 0.1): section 1's widths at 320x960.
    pub fn paper() -> Self {
        Self::preset("paper", 1)
    }

    /// The `tiny` preset (spec 0.1): internal widths / 4 at 96x288.
    pub fn tiny() -> Self {
        let mut c = Self::preset("tiny", 4);
        c.height = 96;
        c.width = 288;
        c
    }

    fn preset(name: &str, div: u32) -> Self {
        let mut preset = heapless::String::new();
        let _ = preset.push_str(name);
        let mut refine_offsets = Offsets::new();
        refine_offsets.extend_from_slice(&[-1, 1]).ok();
        let mut lge_offsets = Offsets::new();
        lge_offsets.extend_from_slice(&[-2, -1, 1]).ok();
        Self {
            preset,
            height: 320,
            width: 960,
            resnet_widths: [64 / div, 128 / div, 256 / div, 512 / div],
            ppm_channels: 256 / div,
            mae_dims: [64 / div, 128 / div, 256 / div, 512 / div],
            mae_heads: [2, 4, 8, 16],
            window_size: 7,
            mlp_ratio: 4,
            feature_dim: 128 / div,
            depth_head_dim: 128 / div,
            pose_head_dim: 128 / div,
            cnet_up_dim: 128 / div,
            hidden_dim: 128 / div,
            context_dim: 32 / div,
            motion_dim: 128 / div,
            dfm_dim: 64 / div,
            dqk: 128 / div,
            mask_dim: 256 / div,
            refine_offsets,
            lge_offsets,
            stages: 3,
            iters: 4,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_validate() {
        ModelConfig::paper().validate().unwrap();
        ModelConfig::tiny().validate().unwrap();
    }

    #[test]
    fn tiny_matches_spec_widths() {
        let c = ModelConfig::tiny();
        assert_eq!(c.resnet_widths, [16, 32, 64, 128]);
        assert_eq!(c.ppm_channels, 64);
        assert_eq!(c.head_dim(0), 8);
        assert_eq!(c.convd_out(), 31);
        assert_eq!(c.convp_out(), 26);
        assert_eq!(c.mask_dim, 64);
        assert_eq!((c.feat_height(), c.feat_width()), (12, 36));
    }

    #[test]
    fn bad_fields_are_named() {
        let mut c = ModelConfig::tiny();
        c.height = 100;
        assert_eq!(c.validate().unwrap_err().field, "height");
        let mut c = ModelConfig::tiny();
        c.mae_heads[2] = 5;
        assert_eq!(c.validate().unwrap_err().field, "mae_heads");
        let mut c = ModelConfig::tiny();
        c.refine_offsets.push(0).unwrap();
        assert_eq!(c.validate().unwrap_err().field, "refine_offsets");
        let mut c = ModelConfig::tiny();
        c.lge_offsets.push(-1).unwrap();
        assert_eq!(c.validate().unwrap_err().field, "lge_offsets");
        let mut c = ModelConfig::tiny();
        c.ppm_channels = 7;
        assert_eq!(c.validate().unwrap_err().field, "ppm_channels");
    }

    #[test]
    fn offsets_union_keeps_order() {
        let c = ModelConfig::paper();
        assert_eq!(c.neighbour_offsets().as_slice(), &[-1, 1, -2]);
        assert_eq!(c.frame_offsets().as_slice(), &[0, -1, 1, -2]);
    }
}
