"""Helpers of reference/train.py: model init for training, DDP wrapper, resumable sampler,
RNG state, state hashing, CSV logs, configuration overrides."""
from __future__ import annotations

import csv
import hashlib
import json
import os
import random
from typing import Dict, Iterator, List, Optional

import numpy as np
import torch
import torch.nn as nn
from torch.utils.data import Sampler

from .config import ModelConfig
from .model import CTADepth
from .train_forward import forward_train

# Training init: PyTorch's default conv/linear init (BatchNorm/LayerNorm weight 1, bias 0),
# the last layers of the two update heads scaled so that the first refinement steps are small.
TRAIN_INIT_SCALES = {
    "update_block_depth.depth_head.conv2": 0.1,
    "update_block_pose.pose_head.conv2_pose": 0.1,
}


def build_config(preset: str, config_json: Optional[str]) -> ModelConfig:
    """Preset, then the fields of --config-json (a path or a JSON string) on top of it."""
    d = ModelConfig.preset_by_name(preset).to_dict()
    if config_json:
        if os.path.exists(config_json):
            with open(config_json) as f:
                over = json.load(f)
        else:
            over = json.loads(config_json)
        unknown = sorted(set(over) - set(d))
        if unknown:
            raise ValueError(f"--config-json: unknown field(s) {unknown}")
        d.update(over)
    return ModelConfig.from_dict(d)


def train_init(cfg: ModelConfig, seed: int) -> CTADepth:
    torch.manual_seed(seed)
    model = CTADepth(cfg)
    mods = dict(model.named_modules())
    with torch.no_grad():
        for name, s in TRAIN_INIT_SCALES.items():
            mods[name].weight.mul_(s)
            mods[name].bias.mul_(s)
    return model


class TrainWrapper(nn.Module):
    """So that DistributedDataParallel sees a forward() (forward_train uses the submodules)."""

    def __init__(self, model: CTADepth, every_iter: bool = False):
        super().__init__()
        self.model = model
        self.every_iter = every_iter

    def forward(self, frames: Dict[int, torch.Tensor], intrinsics: torch.Tensor):
        return forward_train(self.model, frames, intrinsics, every_iter=self.every_iter)


class SkipSampler(Sampler):
    """Yields the base sampler's indices from position ``skip`` on (resume inside an epoch)."""

    def __init__(self, base: Sampler, skip: int = 0):
        self.base = base
        self.skip = int(skip)

    def __iter__(self) -> Iterator[int]:
        return iter(list(self.base)[self.skip:])

    def __len__(self):
        return max(0, len(self.base) - self.skip)


def rng_state() -> dict:
    return {"torch": torch.get_rng_state(), "numpy": np.random.get_state(),
            "python": random.getstate()}


def set_rng_state(s: dict):
    torch.set_rng_state(s["torch"])
    np.random.set_state(s["numpy"])
    random.setstate(s["python"])


def state_hash(model: nn.Module) -> str:
    """sha256 over every state_dict tensor (name, dtype, shape, bytes), in key order."""
    h = hashlib.sha256()
    for k, v in model.state_dict().items():
        t = v.detach().cpu().contiguous()
        h.update(k.encode())
        h.update(str(t.dtype).encode())
        h.update(str(tuple(t.shape)).encode())
        h.update(t.numpy().tobytes() if t.dtype != torch.bfloat16 else t.float().numpy().tobytes())
    return h.hexdigest()


def state_sum(model: nn.Module) -> float:
    return float(sum(v.detach().double().sum() for v in model.state_dict().values()
                     if v.is_floating_point()))


class CsvLog:
    """Append-only CSV with a fixed header; on resume rows with step > keep_step are dropped."""

    def __init__(self, path: str, fields: List[str], keep_step: Optional[int] = None):
        self.path, self.fields = path, fields
        if keep_step is not None and os.path.exists(path):
            with open(path) as f:
                rows = [r for r in csv.DictReader(f) if int(r["step"]) <= keep_step]
            with open(path, "w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=fields)
                w.writeheader()
                for r in rows:
                    w.writerow({k: r.get(k, "") for k in fields})
        elif not os.path.exists(path) or keep_step is None:
            with open(path, "w", newline="") as f:
                csv.DictWriter(f, fieldnames=fields).writeheader()

    def write(self, row: dict):
        with open(self.path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=self.fields)
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
