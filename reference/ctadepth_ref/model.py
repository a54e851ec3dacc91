"""The whole CTA-Depth network (spec 0, 1, 2) with a named trace of intermediates."""
from __future__ import annotations

from typing import Dict, Optional

import torch
import torch.nn as nn

from .config import ModelConfig, FEATURE_STRIDE
from .geometry import (WarpStats, convex_upsample, cost_map, feature_intrinsics, inv2depth)
from .mae import MAE
from .refiner import LGE, DepthHead, PoseHead, UpdateBlockDepth, UpdateBlockPose
from .resnet import ContextNet


def trace_names(cfg: ModelConfig):
    """Every trace entry name, in the order forward() writes them."""
    names = []
    for o in [0] + cfg.all_offsets():
        for n in ("e1", "e2", "e3", "e4", "ppm", "crf3", "crf2", "crf1", "crf0", "feat"):
            names.append(f"frame{o}/{n}")
    names.append("init/invdepth")
    for o in cfg.all_offsets():
        names.append(f"init/pose{o}")
    names += ["context/depth_h0", "context/depth_inp"]
    for o in cfg.refine_offsets:
        names += [f"context/pose{o}_h0", f"context/pose{o}_inp"]
    for o in cfg.lge_offsets:
        names.append(f"lge/phi{o}")
    for s in range(1, cfg.stages + 1):
        names.append(f"stage{s}/invdepth")
        for o in cfg.refine_offsets:
            names.append(f"stage{s}/pose{o}")
    names += ["final/mask", "final/invdepth", "final/depth"]
    return names


class CTADepth(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        rw = cfg.resnet_widths
        self.mae = MAE(cfg)
        self.depth_head = DepthHead(cfg.feature_dim, cfg.depth_head_dim)
        self.pose_head = PoseHead(2 * cfg.feature_dim, cfg.pose_head_dim)
        self.cnet_depth = ContextNet(3, rw[:3], cfg.cnet_up_dim, cfg.cnet_out)
        self.cnet_pose = ContextNet(6, rw[:3], cfg.cnet_up_dim, cfg.cnet_out)
        self.lge = LGE(cfg)
        self.update_block_depth = UpdateBlockDepth(cfg)
        self.update_block_pose = UpdateBlockPose(cfg)
        self.warp_stats: Optional[WarpStats] = None  # set to a WarpStats() to collect statistics

    def _split_context(self, out: torch.Tensor):
        hd = self.cfg.hidden_dim
        return torch.tanh(out[:, :hd]), torch.relu(out[:, hd:])

    def forward(self, frames: Dict[int, torch.Tensor], intrinsics: torch.Tensor
                ) -> Dict[str, torch.Tensor]:
        """frames: {offset: (1, 3, H, W) in [0, 1]}, offset 0 = reference; intrinsics (4,)
        [fx, fy, cx, cy] at network input size. Returns the trace dict (see trace_names)."""
        cfg = self.cfg
        offsets = cfg.all_offsets()
        for o in [0] + offsets:
            if o not in frames:
                raise ValueError(f"frame offset {o} missing (need {[0] + offsets})")
        H, W = frames[0].shape[-2:]
        if H % 32 or W % 32:
            raise ValueError(f"input size {H}x{W} is not a multiple of 32")
        for o in offsets:
            if frames[o].shape != frames[0].shape:
                raise ValueError(f"frame {o} has shape {tuple(frames[o].shape)}, "
                                 f"reference {tuple(frames[0].shape)}")
        stats = self.warp_stats
        trace: Dict[str, torch.Tensor] = {}

        # ---- MAE on every frame (shared weights)
        feats = {}
        for o in [0] + offsets:
            out = self.mae(frames[o])
            for k, v in out.items():
                trace[f"frame{o}/{k}"] = v
            feats[o] = out["feat"]
        f_r = feats[0]

        # ---- initial depth and poses
        invd0 = torch.sigmoid(self.depth_head(f_r))
        trace["init/invdepth"] = invd0
        poses0 = {}
        for o in offsets:
            poses0[o] = self.pose_head(torch.cat([f_r, feats[o]], dim=1))
            trace[f"init/pose{o}"] = poses0[o]

        k8 = feature_intrinsics(intrinsics, FEATURE_STRIDE)

        # ---- context nets
        h_d, c_d = self._split_context(self.cnet_depth(frames[0]))
        trace["context/depth_h0"] = h_d
        trace["context/depth_inp"] = c_d
        h_p, c_p = {}, {}
        for o in cfg.refine_offsets:
            h_p[o], c_p[o] = self._split_context(
                self.cnet_pose(torch.cat([frames[0], frames[o]], dim=1)))
            trace[f"context/pose{o}_h0"] = h_p[o]
            trace[f"context/pose{o}_inp"] = c_p[o]

        # ---- LGE (initial depth and initial poses, fixed for the inference)
        phis = {}
        for j in cfg.lge_offsets:
            c = cost_map(f_r, feats[j], invd0, poses0[j], k8, stats, f"lge/{j}")
            phis[j] = self.lge(c)
            trace[f"lge/phi{j}"] = phis[j]
        B, _, Hf, Wf = f_r.shape
        zeros_g = f_r.new_zeros(B, cfg.dqk, Hf, Wf)

        def gsum(js):
            g = zeros_g
            for j in js:
                g = g + phis[j]
            return g

        g_d = gsum(cfg.lge_offsets)
        g_p = {}
        for i in cfg.refine_offsets:
            g_p[i] = gsum([j for j in cfg.lge_offsets if j != i])

        # ---- CTA attention matrices, once per inference
        a_d = self.update_block_depth.cta.attention(c_d, g_d)
        a_p = {i: self.update_block_pose.cta.attention(c_p[i], g_p[i]) for i in cfg.refine_offsets}

        # ---- refinement schedule (spec 2)
        invd = invd0
        poses = {i: poses0[i] for i in cfg.refine_offsets}
        n_ref = float(len(cfg.refine_offsets))
        for s in range(1, cfg.stages + 1):
            if self.training:
                invd = invd.detach()
                poses = {i: p.detach() for i, p in poses.items()}
            d_s = invd
            for it in range(cfg.iters):
                cost = None
                for i in cfg.refine_offsets:
                    c = cost_map(f_r, feats[i], invd, poses[i], k8, stats, f"s{s}/depth{it}/{i}")
                    cost = c if cost is None else cost + c
                cost = cost / n_ref
                invd, h_d = self.update_block_depth.step(h_d, c_d, a_d, cost, invd)
            for i in cfg.refine_offsets:
                for it in range(cfg.iters):
                    c = cost_map(f_r, feats[i], d_s, poses[i], k8, stats, f"s{s}/pose{it}/{i}")
                    poses[i], h_p[i] = self.update_block_pose.step(h_p[i], c_p[i], a_p[i], c,
                                                                   poses[i])
            trace[f"stage{s}/invdepth"] = invd
            for i in cfg.refine_offsets:
                trace[f"stage{s}/pose{i}"] = poses[i]

        # ---- final up-mask and convex x8 upsampling
        mask = self.update_block_depth.up_mask(h_d)
        trace["final/mask"] = mask
        invd_up = convex_upsample(invd, mask, FEATURE_STRIDE)
        trace["final/invdepth"] = invd_up
        trace["final/depth"] = inv2depth(invd_up)
        return trace
