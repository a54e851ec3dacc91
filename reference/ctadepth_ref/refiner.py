"""Heads, LGE, CTA, SepConvGRU and the depth / pose update blocks (spec 1.B4-1.I)."""
from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from .config import ModelConfig, MASK_CHANNELS


def pose_from_map(out: torch.Tensor) -> torch.Tensor:
    """(B, 6, H, W) -> mean over H, W -> [t, 0.01 * r] (B, 6)."""
    m = out.mean(dim=(2, 3))
    return torch.cat([m[:, :3], 0.01 * m[:, 3:]], dim=1)


class DepthHead(nn.Module):
    """DRO DepthHead: conv3x3 -> ReLU -> conv3x3 -> 1 channel (activation applied by caller)."""

    def __init__(self, in_dim: int, hidden: int):
        super().__init__()
        self.conv1 = nn.Conv2d(in_dim, hidden, 3, 1, 1)
        self.conv2 = nn.Conv2d(hidden, 1, 3, 1, 1)

    def forward(self, x):
        return self.conv2(F.relu(self.conv1(x)))


class PoseHead(nn.Module):
    """DRO PoseHead: conv3x3 -> ReLU -> conv3x3 -> 6, mean over H, W, rotation x 0.01."""

    def __init__(self, in_dim: int, hidden: int):
        super().__init__()
        self.conv1_pose = nn.Conv2d(in_dim, hidden, 3, 1, 1)
        self.conv2_pose = nn.Conv2d(hidden, 6, 3, 1, 1)

    def forward(self, x):
        return pose_from_map(self.conv2_pose(F.relu(self.conv1_pose(x))))


class LGE(nn.Module):
    """Long-range geometry embedding: TE (1x1 + ReLU, 3x3 + ReLU) then phi (1x1 + ReLU, 3x3)."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.convc1 = nn.Conv2d(cfg.feature_dim, cfg.motion_dim, 1, 1, 0)
        self.convc2 = nn.Conv2d(cfg.motion_dim, cfg.motion_dim, 3, 1, 1)
        self.phi1 = nn.Conv2d(cfg.motion_dim, cfg.dqk, 1, 1, 0)
        self.phi2 = nn.Conv2d(cfg.dqk, cfg.dqk, 3, 1, 1)

    def forward(self, cost: torch.Tensor) -> torch.Tensor:
        t = F.relu(self.convc2(F.relu(self.convc1(cost))))
        return self.phi2(F.relu(self.phi1(t)))


class CTA(nn.Module):
    """Context-aware temporal attention, single head (spec 1.G, 0.1b)."""

    def __init__(self, context_dim: int, dqk: int, motion_dim: int):
        super().__init__()
        self.dqk = dqk
        self.theta = nn.Conv2d(context_dim, dqk, 1, 1, 0)
        self.phi = nn.Conv2d(context_dim, dqk, 1, 1, 0)
        self.sigma = nn.Conv2d(motion_dim, motion_dim, 1, 1, 0)

    def attention(self, context: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        """A = softmax((Q * dqk^-0.5) K^T), (B, HW, HW), tokens n = y*W + x."""
        q = (self.theta(context) + g).flatten(2).transpose(1, 2)  # B, HW, dqk
        k = (self.phi(context) + g).flatten(2).transpose(1, 2)
        q = q * (self.dqk ** -0.5)
        return torch.softmax(q @ k.transpose(1, 2), dim=-1)

    def forward(self, attn: torch.Tensor, temporal: torch.Tensor) -> torch.Tensor:
        B, C, H, W = temporal.shape
        v = self.sigma(temporal).flatten(2).transpose(1, 2)  # B, HW, C
        out = (attn @ v).transpose(1, 2).reshape(B, C, H, W)
        return out + temporal


class SepConvGRU(nn.Module):
    def __init__(self, hidden: int, input_dim: int):
        super().__init__()
        c = hidden + input_dim
        self.convz1 = nn.Conv2d(c, hidden, (1, 5), padding=(0, 2))
        self.convr1 = nn.Conv2d(c, hidden, (1, 5), padding=(0, 2))
        self.convq1 = nn.Conv2d(c, hidden, (1, 5), padding=(0, 2))
        self.convz2 = nn.Conv2d(c, hidden, (5, 1), padding=(2, 0))
        self.convr2 = nn.Conv2d(c, hidden, (5, 1), padding=(2, 0))
        self.convq2 = nn.Conv2d(c, hidden, (5, 1), padding=(2, 0))

    def forward(self, h: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        hx = torch.cat([h, x], dim=1)
        z = torch.sigmoid(self.convz1(hx))
        r = torch.sigmoid(self.convr1(hx))
        q = torch.tanh(self.convq1(torch.cat([r * h, x], dim=1)))
        h = (1 - z) * h + z * q
        hx = torch.cat([h, x], dim=1)
        z = torch.sigmoid(self.convz2(hx))
        r = torch.sigmoid(self.convr2(hx))
        q = torch.tanh(self.convq2(torch.cat([r * h, x], dim=1)))
        h = (1 - z) * h + z * q
        return h


class ProjectionInputDepth(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        m = cfg.motion_dim
        self.convc1 = nn.Conv2d(cfg.feature_dim, m, 1, 1, 0)
        self.convc2 = nn.Conv2d(m, m, 3, 1, 1)
        self.convd1 = nn.Conv2d(1, m, 7, 1, 3)
        self.convd2 = nn.Conv2d(m, cfg.dfm_dim, 3, 1, 1)
        self.convd = nn.Conv2d(m + cfg.dfm_dim, cfg.convd_out, 3, 1, 1)

    def temporal(self, cost):
        return F.relu(self.convc2(F.relu(self.convc1(cost))))

    def encode(self, fd, invd):
        dfm = F.relu(self.convd2(F.relu(self.convd1(invd))))
        x = F.relu(self.convd(torch.cat([fd, dfm], dim=1)))
        return torch.cat([x, invd], dim=1)


class ProjectionInputPose(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        m = cfg.motion_dim
        self.convc1 = nn.Conv2d(cfg.feature_dim, m, 1, 1, 0)
        self.convc2 = nn.Conv2d(m, m, 3, 1, 1)
        self.convp1 = nn.Conv2d(6, m, 7, 1, 3)
        self.convp2 = nn.Conv2d(m, cfg.dfm_dim, 3, 1, 1)
        self.convp = nn.Conv2d(m + cfg.dfm_dim, cfg.convp_out, 3, 1, 1)

    def temporal(self, cost):
        return F.relu(self.convc2(F.relu(self.convc1(cost))))

    def encode(self, fp, pose):
        B, _, H, W = fp.shape
        pmap = pose.view(B, 6, 1, 1).expand(B, 6, H, W).contiguous()
        pfm = F.relu(self.convp2(F.relu(self.convp1(pmap))))
        x = F.relu(self.convp(torch.cat([fp, pfm], dim=1)))
        return torch.cat([x, pmap], dim=1)


class UpdateBlockDepth(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.encoder = ProjectionInputDepth(cfg)
        self.cta = CTA(cfg.context_dim, cfg.dqk, cfg.motion_dim)
        self.depth_gru = SepConvGRU(cfg.hidden_dim, cfg.gru_input)
        self.depth_head = DepthHead(cfg.hidden_dim, cfg.hidden_dim)
        self.mask = nn.Sequential(
            nn.Conv2d(cfg.hidden_dim, cfg.mask_dim, 3, 1, 1),
            nn.ReLU(inplace=False),
            nn.Conv2d(cfg.mask_dim, MASK_CHANNELS, 1, 1, 0),
        )

    def step(self, h, context, attn, cost, invd):
        """One depth iteration given the (already averaged) cost map. Returns (invD', h')."""
        ft = self.encoder.temporal(cost)
        fd = self.cta(attn, ft)
        enc = self.encoder.encode(fd, invd)
        h = self.depth_gru(h, torch.cat([context, enc], dim=1))
        invd = invd + torch.tanh(self.depth_head(h))
        return invd, h

    def up_mask(self, h):
        return 0.25 * self.mask(h)


class UpdateBlockPose(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.encoder = ProjectionInputPose(cfg)
        self.cta = CTA(cfg.context_dim, cfg.dqk, cfg.motion_dim)
        self.pose_gru = SepConvGRU(cfg.hidden_dim, cfg.gru_input)
        self.pose_head = PoseHead(cfg.hidden_dim, cfg.hidden_dim)

    def step(self, h, context, attn, cost, pose):
        ft = self.encoder.temporal(cost)
        fp = self.cta(attn, ft)
        enc = self.encoder.encode(fp, pose)
        h = self.pose_gru(h, torch.cat([context, enc], dim=1))
        pose = pose + self.pose_head(h)
        return pose, h
