"""Run the model with warp statistics and summarise the refinement (used by export/fixtures)."""
from __future__ import annotations

import time
from collections import OrderedDict
from typing import Dict

import numpy as np
import torch

from .geometry import WarpStats
from .model import CTADepth


def run_with_stats(model: CTADepth, frames: Dict[int, torch.Tensor], intrinsics: torch.Tensor):
    """Returns (trace, seconds, summary lines)."""
    model.warp_stats = WarpStats()
    t0 = time.perf_counter()
    with torch.no_grad():
        trace = model(frames, intrinsics)
    dt = time.perf_counter() - t0
    stats = model.warp_stats
    model.warp_stats = None
    cfg = model.cfg
    lines = []
    v = trace["init/invdepth"]
    lines.append(f"init/invdepth   min {v.min().item():.5f} max {v.max().item():.5f}")
    for s in range(1, cfg.stages + 1):
        v = trace[f"stage{s}/invdepth"]
        lines.append(f"stage{s}/invdepth min {v.min().item():.5f} max {v.max().item():.5f}")
    for o in cfg.all_offsets():
        lines.append(f"init/pose{o}: " + " ".join(f"{x:+.5f}" for x in trace[f"init/pose{o}"][0]))
    for s in range(1, cfg.stages + 1):
        for o in cfg.refine_offsets:
            lines.append(f"stage{s}/pose{o}: " +
                         " ".join(f"{x:+.5f}" for x in trace[f"stage{s}/pose{o}"][0]))
    v = trace["final/invdepth"]
    d = trace["final/depth"]
    lines.append(f"final/invdepth min {v.min().item():.5f} max {v.max().item():.5f}; "
                 f"final/depth min {d.min().item():.4f} max {d.max().item():.4f}")
    groups: "OrderedDict[str, list]" = OrderedDict()
    for tag, inside, disp in stats.records:
        parts = tag.split("/")
        key = "lge" if parts[0] == "lge" else f"{parts[0]}/{parts[1].rstrip('0123456789')}"
        groups.setdefault(key, []).append((inside, disp))
    allv = np.array([(r[1], r[2]) for r in stats.records])
    lines.append(f"warps: {len(stats.records)}; fraction of sample points inside the image: "
                 f"min {allv[:, 0].min():.4f} mean {allv[:, 0].mean():.4f}")
    for k, rows in groups.items():
        a = np.array(rows)
        lines.append(f"  {k:10s} inside min {a[:, 0].min():.4f} mean {a[:, 0].mean():.4f}; "
                     f"mean displacement {a[:, 1].mean():.3f} px (max {a[:, 1].max():.3f}) "
                     f"on the 1/8 grid")
    return trace, dt, lines
