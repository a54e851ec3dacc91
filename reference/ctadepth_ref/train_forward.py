"""Training forward of CTADepth: the same schedule as ``CTADepth.forward`` (spec 2), but

* batched, with per-sample intrinsics (B, 4) (a batch may mix calibrations and flipped samples);
* all frames go through MAE in one batched call, and the refined pairs through the pose
  context net in one call (identical numbers in eval mode, up to float summation order);
* returns the per-stage outputs that the DRO-style losses supervise:
  ``invd_full`` = [bilinear-upsampled invD0, convex-upsampled invD after stage 1..m] and
  ``poses`` = [{offset: initial pose}, {offset: pose after stage s} for s = 1..m].
  The up-mask of stage s comes from the depth hidden state at the end of stage s (DRO computes the
  mask every iteration; inference computes it only once at the end, from the same weights, so the
  last entry equals the inference output ``final/invdepth``).
* with ``every_iter=True`` also ``invd_iter_full`` = [bilinear-upsampled invD0, convex-upsampled
  invD after each of the m x iters depth iterations] for a RAFT-style sequence loss; the mask of
  each iteration comes from that iteration's depth hidden state (the stage-end entries equal
  ``invd_full``'s).

In training mode invD and the poses are detached at each stage start (as ``CTADepth.forward``
does); the hidden states are not. The inference forward in model.py is untouched.
"""
from __future__ import annotations

from typing import Dict, List

import torch
import torch.nn.functional as F

from .config import FEATURE_STRIDE
from .geometry import convex_upsample, inv2depth, pose_to_rt
from .model import CTADepth


def feature_intrinsics_batched(k: torch.Tensor, stride: int = FEATURE_STRIDE) -> torch.Tensor:
    """(B, 4) [fx, fy, cx, cy] at network size -> feature grid (half-pixel rule, spec 5.5)."""
    s = float(stride)
    fx, fy, cx, cy = k.to(torch.float32).unbind(1)
    return torch.stack([fx / s, fy / s, (cx + 0.5) / s - 0.5, (cy + 0.5) / s - 0.5], dim=1)


def warp_grid_batched(invd: torch.Tensor, pose: torch.Tensor, k8: torch.Tensor) -> torch.Tensor:
    """geometry.warp_grid with per-sample intrinsics k8 (B, 4)."""
    B, _, H, W = invd.shape
    dev, dt = invd.device, invd.dtype
    fx, fy, cx, cy = [v.to(dt).view(B, 1) for v in k8.unbind(1)]
    ys, xs = torch.meshgrid(torch.arange(H, dtype=dt, device=dev),
                            torch.arange(W, dtype=dt, device=dev), indexing="ij")
    xs = xs.reshape(1, -1)
    ys = ys.reshape(1, -1)
    rays = torch.stack([(xs - cx) / fx, (ys - cy) / fy, torch.ones_like(xs - cx)], dim=1)  # B,3,HW
    depth = inv2depth(invd).view(B, 1, H * W)
    X = rays * depth
    R, t = pose_to_rt(pose)
    Xi = R @ X + t.unsqueeze(-1)
    z = torch.clamp(Xi[:, 2], min=1e-5)  # K has [0, 0, 1] as last row: p_z = Xi_z
    px = fx * Xi[:, 0] + cx * Xi[:, 2]
    py = fy * Xi[:, 1] + cy * Xi[:, 2]
    gx = 2.0 * (px / z) / (W - 1) - 1.0
    gy = 2.0 * (py / z) / (H - 1) - 1.0
    return torch.stack([gx, gy], dim=-1).view(B, H, W, 2)


def cost_map_batched(feat_r, feat_i, invd, pose, k8):
    grid = warp_grid_batched(invd, pose, k8)
    warped = F.grid_sample(feat_i, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    return (feat_r - warped) ** 2


def forward_train(model: CTADepth, frames: Dict[int, torch.Tensor], intrinsics: torch.Tensor,
                  every_iter: bool = False) -> Dict[str, List]:
    """frames {offset: (B, 3, H, W)}, intrinsics (B, 4) at network size.

    Returns {"invd_full": [B,1,H,W] x (m+1), "invd": [B,1,H/8,W/8] x (m+1),
             "poses": [dict offset -> (B, 6)] x (m+1)}; entry 0 is the initial prediction
    (poses of every offset in refine ∪ lge), entries 1..m the stages (refined offsets)."""
    cfg = model.cfg
    offsets = cfg.all_offsets()
    order = [0] + offsets
    B, _, H, W = frames[0].shape
    if intrinsics.dim() == 1:
        intrinsics = intrinsics.view(1, 4).expand(B, 4)
    k8 = feature_intrinsics_batched(intrinsics)

    # MAE on every frame, one batched call
    feat_all = model.mae(torch.cat([frames[o] for o in order], dim=0))["feat"]
    feats = {o: feat_all[i * B:(i + 1) * B] for i, o in enumerate(order)}
    f_r = feats[0]

    invd0 = torch.sigmoid(model.depth_head(f_r))
    pose_in = torch.cat([torch.cat([f_r, feats[o]], dim=1) for o in offsets], dim=0)
    pose_all = model.pose_head(pose_in)
    poses0 = {o: pose_all[i * B:(i + 1) * B] for i, o in enumerate(offsets)}

    h_d, c_d = model._split_context(model.cnet_depth(frames[0]))
    cp_in = torch.cat([torch.cat([frames[0], frames[o]], dim=1) for o in cfg.refine_offsets], 0)
    hp_all, cp_all = model._split_context(model.cnet_pose(cp_in))
    h_p = {o: hp_all[i * B:(i + 1) * B] for i, o in enumerate(cfg.refine_offsets)}
    c_p = {o: cp_all[i * B:(i + 1) * B] for i, o in enumerate(cfg.refine_offsets)}

    phis = {}
    for j in cfg.lge_offsets:
        phis[j] = model.lge(cost_map_batched(f_r, feats[j], invd0, poses0[j], k8))
    Hf, Wf = f_r.shape[-2:]
    zeros_g = f_r.new_zeros(B, cfg.dqk, Hf, Wf)

    def gsum(js):
        g = zeros_g
        for j in js:
            g = g + phis[j]
        return g

    g_d = gsum(cfg.lge_offsets)
    a_d = model.update_block_depth.cta.attention(c_d, g_d)
    a_p = {i: model.update_block_pose.cta.attention(c_p[i], gsum([j for j in cfg.lge_offsets
                                                                   if j != i]))
           for i in cfg.refine_offsets}

    invd_full = [F.interpolate(invd0, size=(H, W), mode="bilinear", align_corners=False)]
    invd_iter_full = [invd_full[0]]
    invd_list = [invd0]
    pose_list = [dict(poses0)]
    invd = invd0
    poses = {i: poses0[i] for i in cfg.refine_offsets}
    n_ref = float(len(cfg.refine_offsets))
    for s in range(1, cfg.stages + 1):
        if model.training:
            invd = invd.detach()
            poses = {i: p.detach() for i, p in poses.items()}
        d_s = invd
        for _ in range(cfg.iters):
            cost = None
            for i in cfg.refine_offsets:
                c = cost_map_batched(f_r, feats[i], invd, poses[i], k8)
                cost = c if cost is None else cost + c
            cost = cost / n_ref
            invd, h_d = model.update_block_depth.step(h_d, c_d, a_d, cost, invd)
            if every_iter:
                mask = model.update_block_depth.up_mask(h_d)
                invd_iter_full.append(convex_upsample(invd, mask, FEATURE_STRIDE))
        for i in cfg.refine_offsets:
            for _ in range(cfg.iters):
                c = cost_map_batched(f_r, feats[i], d_s, poses[i], k8)
                poses[i], h_p[i] = model.update_block_pose.step(h_p[i], c_p[i], a_p[i], c,
                                                                poses[i])
        if every_iter:
            invd_full.append(invd_iter_full[-1])
        else:
            mask = model.update_block_depth.up_mask(h_d)
            invd_full.append(convex_upsample(invd, mask, FEATURE_STRIDE))
        invd_list.append(invd)
        pose_list.append(dict(poses))
    out = {"invd_full": invd_full, "invd": invd_list, "poses": pose_list}
    if every_iter:
        out["invd_iter_full"] = invd_iter_full
    return out


__all__ = ["forward_train", "warp_grid_batched", "feature_intrinsics_batched", "pose_to_rt"]
