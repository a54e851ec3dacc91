"""MAE: ResNet18 encoder, PPM, four NeWCRFs-style window-attention layers, out_conv (spec 1.B)."""
from __future__ import annotations

from typing import Dict, Optional

import torch
import torch.nn as nn
import torch.nn.functional as F

from .config import ModelConfig
from .resnet import ResNetTrunk

PPM_SCALES = (1, 2, 3, 6)


# --------------------------------------------------------------------------- PPM
class PPMBranch(nn.Module):
    def __init__(self, in_ch: int, out_ch: int, scale: int):
        super().__init__()
        self.scale = scale
        self.conv = nn.Conv2d(in_ch, out_ch, 1, 1, 0, bias=False)
        if scale == 1:
            self.norm = nn.GroupNorm(out_ch // 2, out_ch, eps=1e-5)
        else:
            self.norm = nn.BatchNorm2d(out_ch)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.adaptive_avg_pool2d(x, self.scale)
        y = F.relu(self.norm(self.conv(y)))
        return F.interpolate(y, size=x.shape[-2:], mode="bilinear", align_corners=False)


class ConvNorm(nn.Module):
    def __init__(self, in_ch: int, out_ch: int):
        super().__init__()
        self.conv = nn.Conv2d(in_ch, out_ch, 3, 1, 1, bias=False)
        self.norm = nn.BatchNorm2d(out_ch)

    def forward(self, x):
        return F.relu(self.norm(self.conv(x)))


class PPM(nn.Module):
    def __init__(self, in_ch: int, channels: int):
        super().__init__()
        self.branches = nn.ModuleList([PPMBranch(in_ch, channels, s) for s in PPM_SCALES])
        self.bottleneck = ConvNorm(in_ch + len(PPM_SCALES) * channels, channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        outs = [x] + [b(x) for b in self.branches]
        return self.bottleneck(torch.cat(outs, dim=1))


# --------------------------------------------------------------------------- window attention
def window_partition(x: torch.Tensor, ws: int) -> torch.Tensor:
    """(B, H, W, C) -> (B * H/ws * W/ws, ws, ws, C); windows row-major, tokens row-major."""
    B, H, W, C = x.shape
    x = x.view(B, H // ws, ws, W // ws, ws, C)
    return x.permute(0, 1, 3, 2, 4, 5).contiguous().view(-1, ws, ws, C)


def window_reverse(windows: torch.Tensor, ws: int, H: int, W: int) -> torch.Tensor:
    B = windows.shape[0] // ((H // ws) * (W // ws))
    x = windows.view(B, H // ws, W // ws, ws, ws, -1)
    return x.permute(0, 1, 3, 2, 4, 5).contiguous().view(B, H, W, -1)


def relative_position_index(ws: int) -> torch.Tensor:
    """(ws*ws, ws*ws) int64: (dy + ws-1) * (2ws-1) + (dx + ws-1), d = query - key."""
    coords = torch.stack(torch.meshgrid(torch.arange(ws), torch.arange(ws), indexing="ij"))
    flat = coords.flatten(1)  # 2, N
    rel = flat[:, :, None] - flat[:, None, :]  # 2, N(query), N(key)
    rel = rel.permute(1, 2, 0).contiguous()
    rel[:, :, 0] += ws - 1
    rel[:, :, 1] += ws - 1
    rel[:, :, 0] *= 2 * ws - 1
    return rel.sum(-1)


def shift_attention_mask(Hp: int, Wp: int, ws: int, shift: int) -> torch.Tensor:
    """Swin SW-MSA mask on the padded map: (nW, ws*ws, ws*ws) with 0 / -100."""
    img_mask = torch.zeros((1, Hp, Wp, 1))
    slices = (slice(0, -ws), slice(-ws, -shift), slice(-shift, None))
    cnt = 0
    for h in slices:
        for w in slices:
            img_mask[:, h, w, :] = cnt
            cnt += 1
    mw = window_partition(img_mask, ws).view(-1, ws * ws)
    m = mw.unsqueeze(1) - mw.unsqueeze(2)
    return m.masked_fill(m != 0, float(-100.0)).masked_fill(m == 0, float(0.0))


class WindowAttention(nn.Module):
    def __init__(self, dim: int, heads: int, ws: int):
        super().__init__()
        self.dim, self.heads, self.ws = dim, heads, ws
        self.scale = (dim // heads) ** -0.5
        self.relative_position_bias_table = nn.Parameter(torch.zeros((2 * ws - 1) ** 2, heads))
        self.register_buffer("relative_position_index", relative_position_index(ws),
                             persistent=False)
        self.qk = nn.Linear(dim, 2 * dim, bias=True)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor, v: torch.Tensor, mask: Optional[torch.Tensor]):
        B_, N, C = x.shape
        hd = C // self.heads
        qk = self.qk(x).reshape(B_, N, 2, self.heads, hd).permute(2, 0, 3, 1, 4)
        q, k = qk[0], qk[1]  # B_, heads, N, hd
        v = v.reshape(B_, N, self.heads, hd).permute(0, 2, 1, 3)
        q = q * self.scale
        attn = q @ k.transpose(-2, -1)
        bias = self.relative_position_bias_table[self.relative_position_index.view(-1)]
        bias = bias.view(N, N, self.heads).permute(2, 0, 1).contiguous()
        attn = attn + bias.unsqueeze(0)
        if mask is not None:
            nW = mask.shape[0]
            attn = attn.view(B_ // nW, nW, self.heads, N, N) + mask.unsqueeze(1).unsqueeze(0)
            attn = attn.view(-1, self.heads, N, N)
        attn = torch.softmax(attn, dim=-1)
        out = (attn @ v).transpose(1, 2).reshape(B_, N, C)
        return self.proj(out)


class Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU()  # exact erf form
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x):
        return self.fc2(self.act(self.fc1(x)))


class CRFBlock(nn.Module):
    def __init__(self, dim: int, heads: int, ws: int, shift: int, mlp_ratio: int):
        super().__init__()
        self.ws, self.shift = ws, shift
        self.norm1 = nn.LayerNorm(dim, eps=1e-5)
        self.attn = WindowAttention(dim, heads, ws)
        self.norm2 = nn.LayerNorm(dim, eps=1e-5)
        self.mlp = Mlp(dim, dim * mlp_ratio)

    def forward(self, x: torch.Tensor, v: torch.Tensor, H: int, W: int,
                mask: Optional[torch.Tensor]) -> torch.Tensor:
        """x: (B, H*W, C) tokens (residual stream); v: (B, H, W, C) projected v (not normed)."""
        B, L, C = x.shape
        ws = self.ws
        shortcut = x
        x = self.norm1(x).view(B, H, W, C)
        pad_r = (ws - W % ws) % ws
        pad_b = (ws - H % ws) % ws
        x = F.pad(x, (0, 0, 0, pad_r, 0, pad_b))
        v = F.pad(v, (0, 0, 0, pad_r, 0, pad_b))
        Hp, Wp = x.shape[1], x.shape[2]
        if self.shift > 0:
            x = torch.roll(x, shifts=(-self.shift, -self.shift), dims=(1, 2))
            v = torch.roll(v, shifts=(-self.shift, -self.shift), dims=(1, 2))
            attn_mask = mask
        else:
            attn_mask = None
        xw = window_partition(x, ws).view(-1, ws * ws, C)
        vw = window_partition(v, ws).view(-1, ws * ws, C)
        aw = self.attn(xw, vw, attn_mask).view(-1, ws, ws, C)
        x = window_reverse(aw, ws, Hp, Wp)
        if self.shift > 0:
            x = torch.roll(x, shifts=(self.shift, self.shift), dims=(1, 2))
        x = x[:, :H, :W, :].contiguous().view(B, H * W, C)
        x = shortcut + x
        x = x + self.mlp(self.norm2(x))
        return x


class CRFLayer(nn.Module):
    """One NeWCRFs attention layer: optional proj_x / proj_v, W-MSA block, SW-MSA block, LN."""

    def __init__(self, x_dim: int, v_dim: int, dim: int, heads: int, ws: int, mlp_ratio: int):
        super().__init__()
        self.dim, self.ws = dim, ws
        self.proj_x = nn.Conv2d(x_dim, dim, 3, 1, 1) if x_dim != dim else None
        self.proj_v = nn.Conv2d(v_dim, dim, 3, 1, 1) if v_dim != dim else None
        self.blocks = nn.ModuleList([
            CRFBlock(dim, heads, ws, 0, mlp_ratio),
            CRFBlock(dim, heads, ws, ws // 2, mlp_ratio),
        ])
        self.norm = nn.LayerNorm(dim, eps=1e-5)

    def forward(self, x: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        if self.proj_x is not None:
            x = self.proj_x(x)
        if self.proj_v is not None:
            v = self.proj_v(v)
        B, C, H, W = x.shape
        ws = self.ws
        Hp = -(-H // ws) * ws
        Wp = -(-W // ws) * ws
        mask = shift_attention_mask(Hp, Wp, ws, ws // 2).to(x.dtype)
        tokens = x.flatten(2).transpose(1, 2)  # B, HW, C; token n = y*W + x
        vv = v.permute(0, 2, 3, 1)  # B, H, W, C
        for blk in self.blocks:
            tokens = blk(tokens, vv, H, W, mask)
        tokens = self.norm(tokens)
        return tokens.view(B, H, W, C).permute(0, 3, 1, 2).contiguous()


# --------------------------------------------------------------------------- MAE
class MAE(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        rw, E, nh = cfg.resnet_widths, cfg.mae_dims, cfg.mae_heads
        ws, r = cfg.window_size, cfg.mlp_ratio
        self.encoder = ResNetTrunk(3, rw)
        self.ppm = PPM(rw[3], cfg.ppm_channels)
        self.crf3 = CRFLayer(rw[3], cfg.ppm_channels, E[3], nh[3], ws, r)
        self.crf2 = CRFLayer(rw[2], E[3] // 4, E[2], nh[2], ws, r)
        self.crf1 = CRFLayer(rw[1], E[2] // 4, E[1], nh[1], ws, r)
        self.crf0 = CRFLayer(rw[0], E[1] // 4, E[0], nh[0], ws, r)
        self.out_conv = nn.Conv2d(E[0], cfg.feature_dim, 3, 2, 1)

    def forward(self, img: torch.Tensor) -> Dict[str, torch.Tensor]:
        e1, e2, e3, e4 = self.encoder.forward_levels(img)
        p = self.ppm(e4)
        c3 = self.crf3(e4, p)
        c2 = self.crf2(e3, F.pixel_shuffle(c3, 2))
        c1 = self.crf1(e2, F.pixel_shuffle(c2, 2))
        c0 = self.crf0(e1, F.pixel_shuffle(c1, 2))
        feat = self.out_conv(c0)
        return {"e1": e1, "e2": e2, "e3": e3, "e4": e4, "ppm": p,
                "crf3": c3, "crf2": c2, "crf1": c1, "crf0": c0, "feat": feat}
