"""Model configuration (docs/checkpoint.md, "Configuration").

The checkpoint stores this as JSON under the metadata key ``ctadepth.config``.
Every field of the contract is here, nothing else.
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import List

FEATURE_STRIDE = 8  # the refiner grid is 1/8 of the input (spec 0.3, 1.B3)
MASK_CHANNELS = 9 * FEATURE_STRIDE * FEATURE_STRIDE  # 576


@dataclass
class ModelConfig:
    preset: str
    height: int
    width: int
    resnet_widths: List[int]
    ppm_channels: int
    mae_dims: List[int]
    mae_heads: List[int]
    window_size: int
    mlp_ratio: int
    feature_dim: int
    depth_head_dim: int
    pose_head_dim: int
    cnet_up_dim: int
    hidden_dim: int
    context_dim: int
    motion_dim: int
    dfm_dim: int
    dqk: int
    mask_dim: int
    refine_offsets: List[int] = field(default_factory=lambda: [-1, 1])
    lge_offsets: List[int] = field(default_factory=lambda: [-2, -1, 1])
    stages: int = 3
    iters: int = 4

    # ----- presets (spec 0.1) -----
    @staticmethod
    def paper() -> "ModelConfig":
        return ModelConfig(
            preset="paper", height=320, width=960,
            resnet_widths=[64, 128, 256, 512], ppm_channels=256,
            mae_dims=[64, 128, 256, 512], mae_heads=[2, 4, 8, 16],
            window_size=7, mlp_ratio=4, feature_dim=128,
            depth_head_dim=128, pose_head_dim=128, cnet_up_dim=128,
            hidden_dim=128, context_dim=32, motion_dim=128, dfm_dim=64,
            dqk=128, mask_dim=256,
            refine_offsets=[-1, 1], lge_offsets=[-2, -1, 1], stages=3, iters=4,
        )

    @staticmethod
    def tiny() -> "ModelConfig":
        return ModelConfig(
            preset="tiny", height=96, width=288,
            resnet_widths=[16, 32, 64, 128], ppm_channels=64,
            mae_dims=[16, 32, 64, 128], mae_heads=[2, 4, 8, 16],
            window_size=7, mlp_ratio=4, feature_dim=32,
            depth_head_dim=32, pose_head_dim=32, cnet_up_dim=32,
            hidden_dim=32, context_dim=8, motion_dim=32, dfm_dim=16,
            dqk=32, mask_dim=64,
            refine_offsets=[-1, 1], lge_offsets=[-2, -1, 1], stages=3, iters=4,
        )

    @staticmethod
    def preset_by_name(name: str) -> "ModelConfig":
        if name == "paper":
            return ModelConfig.paper()
        if name == "tiny":
            return ModelConfig.tiny()
        raise ValueError(f"unknown preset {name!r} (expected 'paper' or 'tiny')")

    # ----- derived sizes (docs/checkpoint.md "Derived, not stored") -----
    @property
    def convd_out(self) -> int:
        return self.hidden_dim - 1

    @property
    def convp_out(self) -> int:
        return self.hidden_dim - 6

    @property
    def cnet_out(self) -> int:
        return self.hidden_dim + self.context_dim

    @property
    def gru_input(self) -> int:
        return self.context_dim + self.hidden_dim

    @property
    def mask_out(self) -> int:
        return MASK_CHANNELS

    def head_dim(self, level: int) -> int:
        return self.mae_dims[level] // self.mae_heads[level]

    def all_offsets(self) -> List[int]:
        """Non-zero offsets that go through MAE and the initial pose head, sorted."""
        return sorted(set(self.refine_offsets) | set(self.lge_offsets))

    # ----- JSON -----
    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), separators=(",", ":"))

    @staticmethod
    def from_dict(d: dict) -> "ModelConfig":
        names = [f.name for f in dataclasses.fields(ModelConfig)]
        unknown = sorted(set(d) - set(names))
        missing = [n for n in names if n not in d]
        if unknown:
            raise ValueError(f"unknown config field(s): {unknown}")
        if missing:
            raise ValueError(f"missing config field(s): {missing}")
        cfg = ModelConfig(**{n: d[n] for n in names})
        cfg.validate()
        return cfg

    @staticmethod
    def from_json(s: str) -> "ModelConfig":
        return ModelConfig.from_dict(json.loads(s))

    # ----- consistency rules (docs/checkpoint.md) -----
    def validate(self) -> "ModelConfig":
        def is_int(v):
            return isinstance(v, int) and not isinstance(v, bool)

        errors = []
        if not isinstance(self.preset, str):
            errors.append("preset must be a string")
        for name in ("height", "width"):
            v = getattr(self, name)
            if not is_int(v) or v <= 0 or v % 32 != 0:
                errors.append(f"{name} must be a positive multiple of 32, got {v!r}")
        for name in ("resnet_widths", "mae_dims", "mae_heads"):
            v = getattr(self, name)
            if not isinstance(v, list) or len(v) != 4 or not all(is_int(x) and x > 0 for x in v):
                errors.append(f"{name} must be a list of 4 positive ints, got {v!r}")
        for name in ("ppm_channels", "window_size", "mlp_ratio", "feature_dim", "depth_head_dim",
                     "pose_head_dim", "cnet_up_dim", "hidden_dim", "context_dim", "motion_dim",
                     "dfm_dim", "dqk", "mask_dim", "stages", "iters"):
            v = getattr(self, name)
            if not is_int(v) or v <= 0:
                errors.append(f"{name} must be a positive int, got {v!r}")
        if not errors:
            for l in range(4):
                if self.mae_dims[l] % self.mae_heads[l] != 0:
                    errors.append(f"mae_dims[{l}]={self.mae_dims[l]} not divisible by "
                                  f"mae_heads[{l}]={self.mae_heads[l]}")
            # PixelShuffle(2) between attention layers needs the width divisible by 4
            # (not listed in the contract, but implied by the network).
            for l in (1, 2, 3):
                if self.mae_dims[l] % 4 != 0:
                    errors.append(f"mae_dims[{l}]={self.mae_dims[l]} must be divisible by 4 "
                                  "(PixelShuffle(2))")
            if self.ppm_channels % 2 != 0:
                errors.append("ppm_channels must be even (GroupNorm groups = ppm_channels/2)")
            if self.hidden_dim <= 6:
                errors.append("hidden_dim must be > 6")
        for name in ("refine_offsets", "lge_offsets"):
            v = getattr(self, name)
            if not isinstance(v, list) or not all(is_int(x) for x in v):
                errors.append(f"{name} must be a list of ints, got {v!r}")
                continue
            if any(x == 0 for x in v):
                errors.append(f"{name} must not contain 0")
            if len(set(v)) != len(v):
                errors.append(f"{name} has duplicates: {v}")
        if isinstance(self.refine_offsets, list) and len(self.refine_offsets) == 0:
            errors.append("refine_offsets must not be empty")
        if errors:
            raise ValueError("invalid ModelConfig: " + "; ".join(errors))
        return self
