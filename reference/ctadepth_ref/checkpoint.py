"""Checkpoint contract (docs/checkpoint.md): key enumeration, random init, save, load."""
from __future__ import annotations

from collections import OrderedDict
from typing import Dict, Tuple

import torch
import torch.nn as nn
from safetensors import safe_open
from safetensors.torch import save_file

from .config import ModelConfig, MASK_CHANNELS
from .mae import WindowAttention
from .model import CTADepth

FORMAT_VERSION = "1"
META_VERSION = "ctadepth.format_version"
META_CONFIG = "ctadepth.config"

# Last layers scaled down at random init, so that a random network keeps inverse depth
# positive and the warps mostly inside the image through all iterations (see export.py).
DEFAULT_LAST_LAYER_SCALES = {
    "depth_head.conv2": 1.0,
    "pose_head.conv2_pose": 1.0,
    "update_block_depth.depth_head.conv2": 0.2,
    "update_block_pose.pose_head.conv2_pose": 0.2,
    "update_block_depth.mask.2": 30.0,
}

# `--sharp-cta` (export.py) and the `tiny-sharp` fixture: the CTA query/key projections of both
# update blocks x60 and the LGE's last conv x80 (so the G term weighs in the logits). With the
# default init the CTA rows are uniform to 1e-4 (row max 1/n), so a broken attention (uniform,
# transposed, softmax over the wrong axis, no 1/sqrt(dqk), no G) moves the outputs by 1e-6 to
# 1e-4, under the fixture tolerance. With these scales the tiny preset's row maxima have mean
# 0.37, median 0.31, p90 0.72 (the trained `models/tiny-sim.safetensors`: mean 0.005 to 0.019,
# max 0.50; `examples/attention_sharpness.rs`), and each of those mistakes moves the final inverse
# depth by >= 1e-3 relative L2 (measured on the fixture frames).
SHARP_CTA_SCALES = {
    "update_block_depth.cta.theta": 60.0,
    "update_block_depth.cta.phi": 60.0,
    "update_block_pose.cta.theta": 60.0,
    "update_block_pose.cta.phi": 60.0,
    "lge.phi2": 80.0,
}


# --------------------------------------------------------------------------- contract keys
def contract_shapes(cfg: ModelConfig) -> "OrderedDict[str, Tuple[int, ...]]":
    """Every state_dict key of docs/checkpoint.md with its shape, written from the contract
    (independently of the nn.Module tree, to cross-check it). num_batches_tracked excluded."""
    s: "OrderedDict[str, Tuple[int, ...]]" = OrderedDict()

    def conv(p, cin, cout, kh, kw=None, bias=True):
        kw = kh if kw is None else kw
        s[p + ".weight"] = (cout, cin, kh, kw)
        if bias:
            s[p + ".bias"] = (cout,)

    def bn(p, c):
        for n in ("weight", "bias", "running_mean", "running_var"):
            s[f"{p}.{n}"] = (c,)

    def affine(p, c):
        s[p + ".weight"] = (c,)
        s[p + ".bias"] = (c,)

    def linear(p, cin, cout):
        s[p + ".weight"] = (cout, cin)
        s[p + ".bias"] = (cout,)

    def resnet(prefix, cin, widths):
        conv(prefix + "conv1", cin, widths[0], 7, bias=False)
        bn(prefix + "bn1", widths[0])
        inp = widths[0]
        for l, w in enumerate(widths, start=1):
            for b in (0, 1):
                p = f"{prefix}layer{l}.{b}."
                conv(p + "conv1", inp if b == 0 else w, w, 3, bias=False)
                bn(p + "bn1", w)
                conv(p + "conv2", w, w, 3, bias=False)
                bn(p + "bn2", w)
                if b == 0 and l >= 2:
                    conv(p + "downsample.0", inp, w, 1, bias=False)
                    bn(p + "downsample.1", w)
            inp = w

    rw, E, nh, ws = cfg.resnet_widths, cfg.mae_dims, cfg.mae_heads, cfg.window_size
    resnet("mae.encoder.", 3, rw)
    cp = cfg.ppm_channels
    for i in range(4):
        conv(f"mae.ppm.branches.{i}.conv", rw[3], cp, 1, bias=False)
        if i == 0:
            affine("mae.ppm.branches.0.norm", cp)
        else:
            bn(f"mae.ppm.branches.{i}.norm", cp)
    conv("mae.ppm.bottleneck.conv", rw[3] + 4 * cp, cp, 3, bias=False)
    bn("mae.ppm.bottleneck.norm", cp)
    for l in range(4):
        p = f"mae.crf{l}."
        x_dim = rw[l]
        v_dim = cp if l == 3 else E[l + 1] // 4
        if x_dim != E[l]:
            conv(p + "proj_x", x_dim, E[l], 3)
        if v_dim != E[l]:
            conv(p + "proj_v", v_dim, E[l], 3)
        for b in (0, 1):
            q = f"{p}blocks.{b}."
            affine(q + "norm1", E[l])
            linear(q + "attn.qk", E[l], 2 * E[l])
            s[q + "attn.relative_position_bias_table"] = ((2 * ws - 1) ** 2, nh[l])
            linear(q + "attn.proj", E[l], E[l])
            affine(q + "norm2", E[l])
            linear(q + "mlp.fc1", E[l], cfg.mlp_ratio * E[l])
            linear(q + "mlp.fc2", cfg.mlp_ratio * E[l], E[l])
        affine(p + "norm", E[l])
    conv("mae.out_conv", E[0], cfg.feature_dim, 3)
    conv("depth_head.conv1", cfg.feature_dim, cfg.depth_head_dim, 3)
    conv("depth_head.conv2", cfg.depth_head_dim, 1, 3)
    conv("pose_head.conv1_pose", 2 * cfg.feature_dim, cfg.pose_head_dim, 3)
    conv("pose_head.conv2_pose", cfg.pose_head_dim, 6, 3)
    for name, cin in (("cnet_depth", 3), ("cnet_pose", 6)):
        resnet(name + ".", cin, rw[:3])
        conv(name + ".upconv1.0", rw[2], cfg.cnet_up_dim, 3)
        conv(name + ".upconv1_fusion.0", cfg.cnet_up_dim + rw[1], cfg.cnet_up_dim, 3)
        conv(name + ".out_conv", cfg.cnet_up_dim, cfg.hidden_dim + cfg.context_dim, 3)
    m, fd, hd, cd, dq, df = (cfg.motion_dim, cfg.feature_dim, cfg.hidden_dim, cfg.context_dim,
                             cfg.dqk, cfg.dfm_dim)
    conv("lge.convc1", fd, m, 1)
    conv("lge.convc2", m, m, 3)
    conv("lge.phi1", m, dq, 1)
    conv("lge.phi2", dq, dq, 3)

    def gru(p):
        c = hd + cd + hd
        for g in ("z", "r", "q"):
            conv(f"{p}.conv{g}1", c, hd, 1, 5)
        for g in ("z", "r", "q"):
            conv(f"{p}.conv{g}2", c, hd, 5, 1)

    def cta(p):
        conv(p + ".theta", cd, dq, 1)
        conv(p + ".phi", cd, dq, 1)
        conv(p + ".sigma", m, m, 1)

    u = "update_block_depth."
    conv(u + "encoder.convc1", fd, m, 1)
    conv(u + "encoder.convc2", m, m, 3)
    conv(u + "encoder.convd1", 1, m, 7)
    conv(u + "encoder.convd2", m, df, 3)
    conv(u + "encoder.convd", m + df, hd - 1, 3)
    cta(u + "cta")
    gru(u + "depth_gru")
    conv(u + "depth_head.conv1", hd, hd, 3)
    conv(u + "depth_head.conv2", hd, 1, 3)
    conv(u + "mask.0", hd, cfg.mask_dim, 3)
    conv(u + "mask.2", cfg.mask_dim, MASK_CHANNELS, 1)
    u = "update_block_pose."
    conv(u + "encoder.convc1", fd, m, 1)
    conv(u + "encoder.convc2", m, m, 3)
    conv(u + "encoder.convp1", 6, m, 7)
    conv(u + "encoder.convp2", m, df, 3)
    conv(u + "encoder.convp", m + df, hd - 6, 3)
    cta(u + "cta")
    gru(u + "pose_gru")
    conv(u + "pose_head.conv1_pose", hd, hd, 3)
    conv(u + "pose_head.conv2_pose", hd, 6, 3)
    return s


def model_tensors(model: nn.Module) -> "OrderedDict[str, torch.Tensor]":
    """state_dict without num_batches_tracked."""
    return OrderedDict((k, v) for k, v in model.state_dict().items()
                       if not k.endswith("num_batches_tracked"))


def check_against_contract(model: CTADepth):
    expected = contract_shapes(model.cfg)
    got = {k: tuple(v.shape) for k, v in model_tensors(model).items()}
    missing = sorted(set(expected) - set(got))
    extra = sorted(set(got) - set(expected))
    wrong = sorted(k for k in set(expected) & set(got) if expected[k] != got[k])
    if missing or extra or wrong:
        raise AssertionError(f"model/contract mismatch: missing={missing[:10]} extra={extra[:10]} "
                             f"wrong shapes={[(k, expected[k], got[k]) for k in wrong[:10]]}")


def param_count(cfg: ModelConfig) -> int:
    """Learned parameters (BN running statistics excluded)."""
    n = 0
    for k, shape in contract_shapes(cfg).items():
        if k.endswith("running_mean") or k.endswith("running_var"):
            continue
        p = 1
        for d in shape:
            p *= d
        n += p
    return n


# --------------------------------------------------------------------------- random init
def init_random(cfg: ModelConfig, seed: int, last_layer_scales: Dict[str, float] = None
                ) -> CTADepth:
    """Random but realistic weights: PyTorch default conv/linear init, perturbed norms,
    Swin-like relative-position tables, scaled-down last layers of the four heads."""
    if last_layer_scales is None:
        last_layer_scales = DEFAULT_LAST_LAYER_SCALES
    torch.manual_seed(seed)
    model = CTADepth(cfg)
    with torch.no_grad():
        for _, m in model.named_modules():
            if isinstance(m, nn.BatchNorm2d):
                m.running_mean.normal_(0.0, 0.1)
                m.running_var.uniform_(0.5, 1.5)
                m.weight.uniform_(0.5, 1.5)
                m.bias.normal_(0.0, 0.1)
            elif isinstance(m, (nn.GroupNorm, nn.LayerNorm)):
                m.weight.uniform_(0.5, 1.5)
                m.bias.normal_(0.0, 0.1)
            elif isinstance(m, WindowAttention):
                nn.init.trunc_normal_(m.relative_position_bias_table, std=0.02, a=-2.0, b=2.0)
        modules = dict(model.named_modules())
        for name, scale in last_layer_scales.items():
            conv = modules[name]
            conv.weight.mul_(scale)
            conv.bias.mul_(scale)
    model.eval()
    return model


# --------------------------------------------------------------------------- save / load
def save_checkpoint(model: CTADepth, path: str, dtype: torch.dtype = torch.float32):
    check_against_contract(model)
    tensors = {k: v.detach().to(dtype).contiguous().cpu() for k, v in model_tensors(model).items()}
    meta = {META_VERSION: FORMAT_VERSION, META_CONFIG: model.cfg.to_json()}
    save_file(tensors, path, metadata=meta)


def load_checkpoint(path: str) -> Tuple[CTADepth, ModelConfig]:
    """Read a checkpoint, check it against the contract, return (model in eval mode, config)."""
    with safe_open(path, framework="pt") as f:
        meta = f.metadata() or {}
        if meta.get(META_VERSION) != FORMAT_VERSION:
            raise ValueError(f"{path}: {META_VERSION} is {meta.get(META_VERSION)!r}, "
                             f"expected {FORMAT_VERSION!r}")
        if META_CONFIG not in meta:
            raise ValueError(f"{path}: no {META_CONFIG} metadata")
        cfg = ModelConfig.from_json(meta[META_CONFIG])
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    expected = contract_shapes(cfg)
    tensors = {k: v for k, v in tensors.items() if not k.endswith("num_batches_tracked")}
    unknown = sorted(set(tensors) - set(expected))
    missing = sorted(set(expected) - set(tensors))
    if unknown:
        raise ValueError(f"{path}: unknown keys {unknown[:10]}{'...' if len(unknown) > 10 else ''}")
    if missing:
        raise ValueError(f"{path}: missing keys {missing[:10]}{'...' if len(missing) > 10 else ''}")
    for k, v in tensors.items():
        if tuple(v.shape) != expected[k]:
            raise ValueError(f"{path}: {k} has shape {tuple(v.shape)}, expected {expected[k]}")
        if v.dtype not in (torch.float32, torch.float16):
            raise ValueError(f"{path}: {k} has dtype {v.dtype} (F32 or F16 expected)")
    model = CTADepth(cfg)
    check_against_contract(model)
    sd = {k: v.to(torch.float32) for k, v in tensors.items()}
    res = model.load_state_dict(sd, strict=False)
    bad_missing = [k for k in res.missing_keys if not k.endswith("num_batches_tracked")]
    if bad_missing or res.unexpected_keys:
        raise ValueError(f"load_state_dict: missing {bad_missing}, unexpected {res.unexpected_keys}")
    model.eval()
    return model, cfg
