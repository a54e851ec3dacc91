"""Geometry at feature resolution (spec 5.5), cost maps, convex upsampling (spec 1.J)."""
from __future__ import annotations

from typing import List, Optional

import torch
import torch.nn.functional as F

from .config import FEATURE_STRIDE


def inv2depth(invd: torch.Tensor) -> torch.Tensor:
    """D = 1 / max(invD, 1e-6), and 0 where invD <= 0 (spec 0.1b)."""
    d = 1.0 / torch.clamp(invd, min=1e-6)
    return torch.where(invd <= 0, torch.zeros_like(d), d)


def feature_intrinsics(intrinsics: torch.Tensor, stride: int = FEATURE_STRIDE) -> torch.Tensor:
    """[fx, fy, cx, cy] at network input size -> at the 1/stride grid (half-pixel rule)."""
    fx, fy, cx, cy = intrinsics.to(torch.float32).unbind(0)
    s = float(stride)
    return torch.stack([fx / s, fy / s, (cx + 0.5) / s - 0.5, (cy + 0.5) / s - 0.5])


def pose_to_rt(pose: torch.Tensor):
    """pose (B, 6) = [tx, ty, tz, rx, ry, rz] -> R (B, 3, 3) = Rx @ Ry @ Rz, t (B, 3)."""
    t = pose[:, 0:3]
    rx, ry, rz = pose[:, 3], pose[:, 4], pose[:, 5]
    one = torch.ones_like(rx)
    zero = torch.zeros_like(rx)
    cx_, sx = torch.cos(rx), torch.sin(rx)
    cy_, sy = torch.cos(ry), torch.sin(ry)
    cz, sz = torch.cos(rz), torch.sin(rz)
    Rx = torch.stack([one, zero, zero, zero, cx_, -sx, zero, sx, cx_], dim=1).view(-1, 3, 3)
    Ry = torch.stack([cy_, zero, sy, zero, one, zero, -sy, zero, cy_], dim=1).view(-1, 3, 3)
    Rz = torch.stack([cz, -sz, zero, sz, cz, zero, zero, zero, one], dim=1).view(-1, 3, 3)
    return Rx @ Ry @ Rz, t


def warp_grid(invd: torch.Tensor, pose: torch.Tensor, k8: torch.Tensor) -> torch.Tensor:
    """Sampling grid (B, H', W', 2) in grid_sample's normalised coordinates (align_corners=True).

    invd (B, 1, H', W'), pose (B, 6), k8 = feature-grid [fx, fy, cx, cy]."""
    B, _, H, W = invd.shape
    dev, dt = invd.device, invd.dtype
    fx, fy, cx, cy = k8.to(dt).unbind(0)
    zero = torch.zeros((), dtype=dt, device=dev)
    one = torch.ones((), dtype=dt, device=dev)
    K = torch.stack([fx, zero, cx, zero, fy, cy, zero, zero, one]).view(3, 3)
    Kinv = torch.stack([1.0 / fx, zero, -cx / fx, zero, 1.0 / fy, -cy / fy, zero, zero, one]).view(3, 3)
    ys, xs = torch.meshgrid(torch.arange(H, dtype=dt, device=dev),
                            torch.arange(W, dtype=dt, device=dev), indexing="ij")
    pix = torch.stack([xs.reshape(-1), ys.reshape(-1), torch.ones(H * W, dtype=dt, device=dev)])
    rays = Kinv @ pix  # 3, HW
    depth = inv2depth(invd).view(B, 1, H * W)
    X = rays.unsqueeze(0) * depth  # B, 3, HW
    R, t = pose_to_rt(pose)
    Xi = R @ X + t.unsqueeze(-1)
    p = K.unsqueeze(0) @ Xi
    z = torch.clamp(p[:, 2], min=1e-5)
    gx = 2.0 * (p[:, 0] / z) / (W - 1) - 1.0
    gy = 2.0 * (p[:, 1] / z) / (H - 1) - 1.0
    return torch.stack([gx, gy], dim=-1).view(B, H, W, 2)


class WarpStats:
    """Optional collector of the fraction of warp sample points inside the image."""

    def __init__(self):
        self.records: List[tuple] = []  # (tag, fraction inside, mean |displacement| px)

    def add(self, tag: str, grid: torch.Tensor):
        B, H, W, _ = grid.shape
        inside = ((grid[..., 0] >= -1) & (grid[..., 0] <= 1) &
                  (grid[..., 1] >= -1) & (grid[..., 1] <= 1)).float().mean().item()
        ys, xs = torch.meshgrid(torch.arange(H, dtype=grid.dtype), torch.arange(W, dtype=grid.dtype),
                                indexing="ij")
        u = (grid[..., 0] + 1) / 2 * (W - 1)
        v = (grid[..., 1] + 1) / 2 * (H - 1)
        disp = torch.sqrt((u - xs) ** 2 + (v - ys) ** 2).mean().item()
        self.records.append((tag, inside, disp))


def warp(feat: torch.Tensor, invd: torch.Tensor, pose: torch.Tensor, k8: torch.Tensor,
         stats: Optional[WarpStats] = None, tag: str = "") -> torch.Tensor:
    grid = warp_grid(invd, pose, k8)
    if stats is not None:
        stats.add(tag, grid)
    return F.grid_sample(feat, grid, mode="bilinear", padding_mode="zeros", align_corners=True)


def cost_map(feat_r, feat_i, invd, pose, k8, stats=None, tag=""):
    """Per-channel squared difference (F_r - warp(F_i))**2 (spec 1.D)."""
    return (feat_r - warp(feat_i, invd, pose, k8, stats, tag)) ** 2


def convex_upsample(invd: torch.Tensor, mask: torch.Tensor, ratio: int = FEATURE_STRIDE):
    """DRO upsample_depth without the x8 factor: (B,1,H,W), (B,9*r*r,H,W) -> (B,1,rH,rW)."""
    N, _, H, W = invd.shape
    m = mask.view(N, 1, 9, ratio, ratio, H, W)
    m = torch.softmax(m, dim=2)
    taps = F.unfold(invd, [3, 3], padding=1).view(N, 1, 9, 1, 1, H, W)
    up = torch.sum(m * taps, dim=2)  # N, 1, r, r, H, W
    up = up.permute(0, 1, 4, 2, 5, 3)  # N, 1, H, r, W, r
    return up.reshape(N, 1, ratio * H, ratio * W)
