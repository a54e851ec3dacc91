"""Synthetic, smooth-ish and mutually related test frames (shifted crops of one random image)."""
from __future__ import annotations

from typing import Dict, Iterable

import numpy as np
import torch
import torch.nn.functional as F


def make_frames(height: int, width: int, offsets: Iterable[int], seed: int,
                shift_px=(1, 4), fine_noise: float = 0.02, gain_per_offset: float = 0.08,
                bias_per_offset: float = 0.02) -> Dict[int, np.ndarray]:
    """Return {offset: float32 (3, H, W) in [0, 1]}.

    A larger random image is built from three octaves of low-resolution noise upsampled
    bilinearly, plus a little fine noise; frame o is the crop shifted by o * shift_px
    (dy, dx) pixels, with a photometric change (gain 1 + o * gain_per_offset, offset
    o * bias_per_offset, like an exposure change, so that frames differ in their statistics)
    plus its own small fine noise."""
    offsets = sorted(set(offsets) | {0})
    g = torch.Generator().manual_seed(seed)
    max_o = max(abs(o) for o in offsets)
    my, mx = max_o * shift_px[0] + 2, max_o * shift_px[1] + 2
    bh, bw = height + 2 * my, width + 2 * mx
    img = torch.zeros(1, 3, bh, bw)
    for div, amp in ((24, 1.0), (8, 0.5), (3, 0.25)):
        low = torch.randn(1, 3, max(2, bh // div), max(2, bw // div), generator=g)
        img += amp * F.interpolate(low, size=(bh, bw), mode="bilinear", align_corners=False)
    img = (img - img.mean()) / (img.std() * 4.0) + 0.5  # most values well inside [0, 1]
    img += fine_noise * torch.randn(img.shape, generator=g)
    out = {}
    for o in offsets:
        y0, x0 = my + o * shift_px[0], mx + o * shift_px[1]
        crop = img[0, :, y0:y0 + height, x0:x0 + width].clone()
        crop = (crop - 0.5) * (1.0 + o * gain_per_offset) + 0.5 + o * bias_per_offset
        crop += 0.5 * fine_noise * torch.randn(crop.shape, generator=g)
        out[o] = crop.clamp(0.0, 1.0).numpy().astype(np.float32)
    return out


def kitti_like_intrinsics(height: int, width: int):
    """fx = 0.58 W, fy = 1.92 H, cx = 0.5 W, cy = 0.5 H (KITTI's normalised intrinsics)."""
    return [0.58 * width, 1.92 * height, 0.5 * width, 0.5 * height]
