#!/usr/bin/env python3
"""Regenerate the test fixtures.

    python reference/fixtures.py --out tests/fixtures

Writes
  <out>/tiny/         the tiny preset (seed 0): weights.safetensors, frame<o>.npy, intrinsics.txt,
                      expected/<trace name>.npy for every trace entry of the reference forward
  <out>/tiny-sharp/   the same with sharp CTA attention (export.py --sharp-cta), f16 weights,
                      tiny/'s frames (not repeated)
  <out>/conventions/  small standalone cases for the PyTorch conventions of spec section 5
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402

from ctadepth_ref.checkpoint import (DEFAULT_LAST_LAYER_SCALES, SHARP_CTA_SCALES,  # noqa: E402
                                     init_random, load_checkpoint, param_count, save_checkpoint)
from ctadepth_ref.config import ModelConfig  # noqa: E402
from ctadepth_ref.geometry import (convex_upsample, feature_intrinsics, inv2depth,  # noqa: E402
                                   pose_to_rt, warp_grid)
from ctadepth_ref.mae import CRFLayer, relative_position_index, shift_attention_mask  # noqa: E402
from ctadepth_ref.model import trace_names  # noqa: E402
from ctadepth_ref.refiner import CTA, SepConvGRU  # noqa: E402
from ctadepth_ref.report import run_with_stats  # noqa: E402
from ctadepth_ref.synthetic import kitti_like_intrinsics, make_frames  # noqa: E402

TINY_SEED = 0
SETS = ("tiny", "tiny-sharp", "conventions")


def _save(dirname, name, t):
    os.makedirs(dirname, exist_ok=True)
    if isinstance(t, torch.Tensor):
        t = t.detach().contiguous().numpy()
    np.save(os.path.join(dirname, name + ".npy"), t)


def format_intrinsics(vals):
    return ",".join(f"{v:.6g}" for v in vals)


# --------------------------------------------------------------------------- tiny
def write_tiny(out_dir, name="tiny", scales=None, dtype=torch.float32, frames=True):
    """The tiny preset at seed 0; `scales` replaces the default last-layer scales of the init;
    without `frames` the frames are not written (the set reads `tiny/`'s, which are the same)."""
    d = os.path.join(out_dir, name)
    if os.path.isdir(d):
        shutil.rmtree(d)
    os.makedirs(os.path.join(d, "expected"))
    cfg = ModelConfig.tiny()
    model = init_random(cfg, TINY_SEED, scales)
    wpath = os.path.join(d, "weights.safetensors")
    save_checkpoint(model, wpath, dtype)
    model, cfg = load_checkpoint(wpath)  # expected values come from the file as written
    frames_np = make_frames(cfg.height, cfg.width, cfg.all_offsets(), TINY_SEED)
    if frames:
        for o, a in frames_np.items():
            np.save(os.path.join(d, f"frame{o}.npy"), a)
    text = format_intrinsics(kitti_like_intrinsics(cfg.height, cfg.width))
    with open(os.path.join(d, "intrinsics.txt"), "w") as f:
        f.write(text + "\n")
    k = torch.tensor([float(x) for x in text.split(",")], dtype=torch.float32)
    frames = {o: torch.from_numpy(a)[None] for o, a in frames_np.items()}
    trace, dt, lines = run_with_stats(model, frames, k)
    assert list(trace.keys()) == trace_names(cfg), "trace names differ from trace_names()"
    for name, t in trace.items():
        path = os.path.join(d, "expected", name + ".npy")
        os.makedirs(os.path.dirname(path), exist_ok=True)
        np.save(path, t.detach().to(torch.float32).contiguous().numpy())
    print(f"{name}: seed {TINY_SEED}, {param_count(cfg)} parameters, intrinsics {text}, "
          f"{len(trace)} trace entries, forward {dt:.2f} s")
    for line in lines:
        print("  " + line)


# --------------------------------------------------------------------------- conventions
def _rand(g, *shape, scale=1.0):
    return torch.randn(*shape, generator=g) * scale


def case_conv2d(d, g):
    x = _rand(g, 1, 2, 9, 11)
    w = _rand(g, 3, 2, 3, 3, scale=0.3)
    b = _rand(g, 3, scale=0.1)
    for n, t in (("s2_x", x), ("s2_weight", w), ("s2_bias", b),
                 ("s2_out", F.conv2d(x, w, b, stride=2, padding=1))):
        _save(d, n, t)
    x = _rand(g, 1, 3, 5, 6)
    for tag, kh, kw, ph, pw in (("k1x5", 1, 5, 0, 2), ("k5x1", 5, 1, 2, 0)):
        w = _rand(g, 2, 3, kh, kw, scale=0.3)
        b = _rand(g, 2, scale=0.1)
        _save(d, f"{tag}_x", x)
        _save(d, f"{tag}_weight", w)
        _save(d, f"{tag}_bias", b)
        _save(d, f"{tag}_out", F.conv2d(x, w, b, stride=1, padding=(ph, pw)))
    x = _rand(g, 1, 3, 9, 11)
    w = _rand(g, 4, 3, 7, 7, scale=0.1)
    _save(d, "k7s2_x", x)
    _save(d, "k7s2_weight", w)
    _save(d, "k7s2_out", F.conv2d(x, w, None, stride=2, padding=3))


def case_bn_fold(d, g):
    x = _rand(g, 1, 3, 6, 7)
    w = _rand(g, 4, 3, 3, 3, scale=0.3)
    bw = torch.rand(4, generator=g) + 0.5
    bb = _rand(g, 4, scale=0.1)
    mean = _rand(g, 4, scale=0.1)
    var = torch.rand(4, generator=g) + 0.5
    y = F.conv2d(x, w, None, padding=1)
    out = F.batch_norm(y, mean, var, bw, bb, training=False, eps=1e-5)
    s = bw / torch.sqrt(var + 1e-5)
    for n, t in (("x", x), ("conv_weight", w), ("bn_weight", bw), ("bn_bias", bb),
                 ("bn_running_mean", mean), ("bn_running_var", var), ("out", out),
                 ("folded_weight", w * s.view(-1, 1, 1, 1)), ("folded_bias", bb - mean * s)):
        _save(d, n, t)


def case_maxpool(d, g):
    x = _rand(g, 1, 2, 9, 11) - 1.0  # mostly negative: padding must act as -inf
    _save(d, "x", x)
    _save(d, "out", F.max_pool2d(x, 3, 2, 1))


def case_adaptive_avg_pool(d, g):
    x = _rand(g, 1, 3, 10, 30)
    _save(d, "x", x)
    for s in (1, 2, 3, 6):
        _save(d, f"out_s{s}", F.adaptive_avg_pool2d(x, s))


def case_group_norm(d, g):
    x = _rand(g, 1, 4, 3, 5) + 0.5
    w = torch.rand(4, generator=g) + 0.5
    b = _rand(g, 4, scale=0.1)
    for n, t in (("x", x), ("weight", w), ("bias", b),
                 ("out", F.group_norm(x, 2, w, b, eps=1e-5))):
        _save(d, n, t)


def case_layer_norm(d, g):
    x = _rand(g, 1, 5, 8) * 2 + 0.3
    w = torch.rand(8, generator=g) + 0.5
    b = _rand(g, 8, scale=0.1)
    for n, t in (("x", x), ("weight", w), ("bias", b),
                 ("out", F.layer_norm(x, (8,), w, b, eps=1e-5))):
        _save(d, n, t)


def case_gelu(d, g):
    x = torch.linspace(-6.0, 6.0, 241)
    _save(d, "x", x)
    _save(d, "out", F.gelu(x))  # exact erf form


def case_interpolate_bilinear(d, g):
    for tag, src, dst in (("a", (5, 7), (10, 14)), ("b", (5, 15), (11, 30)), ("c", (1, 1), (10, 30))):
        x = _rand(g, 1, 2, *src)
        _save(d, f"{tag}_x", x)
        _save(d, f"{tag}_out", F.interpolate(x, size=dst, mode="bilinear", align_corners=False))


def case_pixel_shuffle(d, g):
    x = torch.arange(1 * 8 * 3 * 4, dtype=torch.float32).view(1, 8, 3, 4)
    _save(d, "x", x)
    _save(d, "out", F.pixel_shuffle(x, 2))


def case_grid_sample(d, g):
    x = _rand(g, 1, 3, 6, 9)
    grid = torch.rand(1, 4, 5, 2, generator=g) * 2.0 - 1.0
    special = [(-1.0, -1.0), (1.0, 1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 0.3), (-0.2, -1.0),
               (1.05, 0.0), (-1.1, 0.5), (0.0, 1.2), (1.5, 1.5), (-3.0, 0.0), (0.999, -0.999),
               (-1.0 - 0.2 / 8, 0.1), (1.0 + 0.5 / 8, -0.4)]
    flat = grid.view(-1, 2)
    for i, (gx, gy) in enumerate(special):
        flat[i, 0], flat[i, 1] = gx, gy
    _save(d, "x", x)
    _save(d, "grid", grid)
    _save(d, "out", F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros",
                                  align_corners=True))


def case_pose_to_rotation(d, g):
    poses = torch.tensor([
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        [0.1, -0.2, 0.3, 0.5, 0.0, 0.0],
        [0.0, 0.0, 0.0, 0.0, 0.5, 0.0],
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.5],
        [0.3, 0.1, -0.5, 0.2, -0.3, 0.4],
        [-0.05, 0.02, 0.9, -0.01, 0.02, 0.015],
    ])
    R, t = pose_to_rt(poses)
    _save(d, "poses", poses)
    _save(d, "R", R)
    _save(d, "t", t)


def case_warp(d, g):
    H, W = 40, 56
    fr = _rand(g, 1, 4, 5, 7)
    fi = _rand(g, 1, 4, 5, 7)
    invd = torch.rand(1, 1, 5, 7, generator=g) * 0.8 + 0.2
    invd[0, 0, 2, 3] = -0.1
    invd[0, 0, 4, 0] = 0.0
    pose = torch.tensor([[0.4, -0.2, 0.3, 0.02, -0.05, 0.03]])
    k = torch.tensor(kitti_like_intrinsics(H, W), dtype=torch.float32)
    k8 = feature_intrinsics(k)
    grid = warp_grid(invd, pose, k8)
    warped = F.grid_sample(fi, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    cost = (fr - warped) ** 2
    for n, t in (("feat_r", fr), ("feat_i", fi), ("invdepth", invd), ("pose", pose),
                 ("intrinsics", k), ("intrinsics_feature", k8), ("depth", inv2depth(invd)),
                 ("grid", grid), ("warped", warped), ("cost", cost)):
        _save(d, n, t)
    inside = ((grid.abs() <= 1).all(-1)).float().mean().item()
    return f"warp: {inside:.3f} of the grid points inside"


def case_window_attention(d, g):
    E, heads, ws = 16, 2, 7
    torch.manual_seed(1234)
    layer = CRFLayer(E, E, E, heads, ws, 4).eval()
    with torch.no_grad():
        for m in layer.modules():
            if isinstance(m, torch.nn.LayerNorm):
                m.weight.uniform_(0.5, 1.5)
                m.bias.normal_(0.0, 0.1)
        for blk in layer.blocks:
            # larger than Swin's 0.02 so that a wrong relative-position index is obvious
            blk.attn.relative_position_bias_table.normal_(0.0, 0.5)
    params = {k: v for k, v in layer.state_dict().items()}
    for k, v in params.items():
        _save(os.path.join(d, "params"), k, v)
    _save(d, "relative_position_index", relative_position_index(ws))
    for tag, (h, w) in (("", (9, 10)), ("small_", (3, 9))):
        x = _rand(g, 1, E, h, w)
        v = _rand(g, 1, E, h, w)
        with torch.no_grad():
            Hp, Wp = -(-h // ws) * ws, -(-w // ws) * ws
            mask = shift_attention_mask(Hp, Wp, ws, ws // 2)
            tokens = x.flatten(2).transpose(1, 2)
            vv = v.permute(0, 2, 3, 1)
            b0 = layer.blocks[0](tokens, vv, h, w, mask)
            out = layer(x, v)
        _save(d, f"{tag}x", x)
        _save(d, f"{tag}v", v)
        _save(d, f"{tag}shift_mask", mask)
        _save(d, f"{tag}block0_out", b0)
        _save(d, f"{tag}out", out)


def case_sepconvgru(d, g):
    torch.manual_seed(99)
    gru = SepConvGRU(4, 6)
    h = torch.tanh(_rand(g, 1, 4, 5, 6))
    x = _rand(g, 1, 6, 5, 6)
    with torch.no_grad():
        hx = torch.cat([h, x], 1)
        z = torch.sigmoid(gru.convz1(hx))
        r = torch.sigmoid(gru.convr1(hx))
        q = torch.tanh(gru.convq1(torch.cat([r * h, x], 1)))
        h_half = (1 - z) * h + z * q
        out = gru(h, x)
    for k, v in gru.state_dict().items():
        _save(d, k, v)
    _save(d, "h", h)
    _save(d, "x", x)
    _save(d, "h_after_horizontal", h_half)
    _save(d, "out", out)


def case_convex_upsample(d, g):
    invd = torch.rand(1, 1, 3, 4, generator=g) + 0.1
    mask = _rand(g, 1, 576, 3, 4)
    _save(d, "invdepth", invd)
    _save(d, "mask", mask)
    _save(d, "out", convex_upsample(invd, mask, 8))


def case_softmax(d, g):
    x = torch.stack([
        torch.linspace(-5, 5, 50),
        1000.0 + torch.linspace(0, 10, 50),
        -1000.0 + _rand(g, 50),
        _rand(g, 50, scale=30.0),
        torch.where(torch.arange(50) % 2 == 0, torch.tensor(0.0), torch.tensor(-100.0)) + _rand(g, 50),
        torch.full((50,), 88.0),
    ])
    _save(d, "x", x)
    _save(d, "out", torch.softmax(x, dim=-1))


def case_cta(d, g):
    torch.manual_seed(7)
    cc, dqk, cm, H, W = 3, 6, 5, 4, 5
    cta = CTA(cc, dqk, cm)
    context = torch.relu(_rand(g, 1, cc, H, W))
    gsum = _rand(g, 1, dqk, H, W)
    ft = torch.relu(_rand(g, 1, cm, H, W))
    with torch.no_grad():
        attn = cta.attention(context, gsum)
        out = cta(attn, ft)
    for k, v in cta.state_dict().items():
        _save(d, k, v)
    for n, t in (("context", context), ("g", gsum), ("temporal", ft), ("attention", attn),
                 ("out", out)):
        _save(d, n, t)


CONVENTIONS_README = """# PyTorch convention fixtures

Generated by `reference/fixtures.py` (PyTorch ops, float32). Every tensor is a `.npy` file; shapes
are PyTorch's (NCHW, conv weights `[O, I, kH, kW]`, linear `[out, in]`). One folder per case.

| case | files |
|---|---|
| `conv2d` | `s2_*`: x (1,2,9,11), weight (3,2,3,3), bias, out = conv stride 2 pad 1 (1,3,5,6). `k1x5_*`: kernel (1,5) pad (0,2); `k5x1_*`: kernel (5,1) pad (2,0), both on x (1,3,5,6) with bias. `k7s2_*`: 7x7 stride 2 pad 3, no bias, x (1,3,9,11) |
| `bn_fold` | x (1,3,6,7), conv_weight (4,3,3,3) (3x3 pad 1, no bias), bn_weight, bn_bias, bn_running_mean, bn_running_var (eps 1e-5, eval), out = BN(conv(x)); folded_weight / folded_bias = the conv with BN folded in |
| `maxpool` | x (1,2,9,11), out = max_pool2d(3, stride 2, pad 1) (1,2,5,6); x mostly negative (padding is -inf) |
| `adaptive_avg_pool` | x (1,3,10,30), out_s1, out_s2, out_s3, out_s6 = AdaptiveAvgPool2d(s) |
| `group_norm` | x (1,4,3,5), weight, bias (4,), out = GroupNorm(2 groups, eps 1e-5) |
| `layer_norm` | x (1,5,8) tokens, weight, bias (8,), out = LayerNorm over the last dim (eps 1e-5) |
| `gelu` | x (241,) = linspace(-6, 6), out = exact (erf) GELU |
| `interpolate_bilinear` | F.interpolate bilinear align_corners=False: a_x (1,2,5,7) -> a_out (1,2,10,14); b_x (1,2,5,15) -> b_out (1,2,11,30); c_x (1,2,1,1) -> c_out (1,2,10,30) |
| `pixel_shuffle` | x (1,8,3,4) = arange, out = PixelShuffle(2) (1,2,6,8) |
| `grid_sample` | x (1,3,6,9), grid (1,4,5,2) (some points exactly on the border, some outside, the first 14 hand-placed), out = grid_sample bilinear, zeros, align_corners=True (1,3,4,5) |
| `pose_to_rotation` | poses (6,6) = [tx,ty,tz,rx,ry,rz]; R (6,3,3) = Rx(rx) @ Ry(ry) @ Rz(rz); t (6,3) |
| `warp` | intrinsics (4,) [fx,fy,cx,cy] at the network size 40x56; intrinsics_feature (4,) at the 5x7 grid (fx/8, fy/8, (cx+0.5)/8-0.5, (cy+0.5)/8-0.5); feat_r, feat_i (1,4,5,7); invdepth (1,1,5,7) with one negative and one zero entry; depth = 1/max(invD,1e-6), 0 where invD<=0; pose (1,6); grid (1,5,7,2) (x then y, normalised for align_corners=True); warped = grid_sample(feat_i, grid) (1,4,5,7); cost = (feat_r - warped)^2 |
| `window_attention` | One NeWCRFs attention layer, E=16, 2 heads (head dim 8), window 7, MLP ratio 4, no proj_x/proj_v. params/<name>.npy with the contract's names under `mae.crf{l}.` (blocks.{0,1}.norm1/attn.qk/attn.relative_position_bias_table/attn.proj/norm2/mlp.fc1/mlp.fc2, norm); the relative-position tables are N(0, 0.5) so that index errors show. relative_position_index (49,49) int64. Case 9x10 (padded 14x14): x, v (1,16,9,10); shift_mask (4,49,49) (the -100 SW-MSA mask on the padded map); block0_out (1,90,16) = tokens after the W-MSA block (residual stream, token n = y*W+x); out (1,16,9,10) = after both blocks and the final LayerNorm. Same with prefix `small_` for a 3x9 map (padded 7x14, shift_mask (2,49,49)) |
| `sepconvgru` | hidden 4, input 6: convz1/convr1/convq1 (.weight (4,10,1,5), .bias), convz2/convr2/convq2 (.weight (4,10,5,1)); h (1,4,5,6), x (1,6,5,6); h_after_horizontal (after the 1x5 pass); out = h' |
| `convex_upsample` | invdepth (1,1,3,4), mask (1,576,3,4) (channel k*64 + a*8 + b, softmax over k), out (1,1,24,32), no x8 factor, zero padding of the 3x3 taps |
| `softmax` | x (6,50) rows with large magnitudes (+1000, -1000, x30, -100 steps, constant 88), out = softmax over the last dim |
| `cta` | context (1,3,4,5) (F^c), g (1,6,4,5) (G), temporal (1,5,4,5) (F^t); theta/phi (.weight (6,3,1,1), .bias), sigma (.weight (5,5,1,1), .bias); attention (1,20,20) = softmax((Q / sqrt(6)) K^T) with Q = theta(F^c)+G, K = phi(F^c)+G, tokens n = y*W+x; out (1,5,4,5) = reshape(A @ sigma(F^t)) + F^t |
"""


def write_conventions(out_dir):
    d = os.path.join(out_dir, "conventions")
    if os.path.isdir(d):
        shutil.rmtree(d)
    os.makedirs(d)
    g = torch.Generator().manual_seed(2024)
    notes = []
    with torch.no_grad():
        for name, fn in (("conv2d", case_conv2d), ("bn_fold", case_bn_fold),
                         ("maxpool", case_maxpool), ("adaptive_avg_pool", case_adaptive_avg_pool),
                         ("group_norm", case_group_norm), ("layer_norm", case_layer_norm),
                         ("gelu", case_gelu), ("interpolate_bilinear", case_interpolate_bilinear),
                         ("pixel_shuffle", case_pixel_shuffle), ("grid_sample", case_grid_sample),
                         ("pose_to_rotation", case_pose_to_rotation), ("warp", case_warp),
                         ("window_attention", case_window_attention),
                         ("sepconvgru", case_sepconvgru), ("convex_upsample", case_convex_upsample),
                         ("softmax", case_softmax), ("cta", case_cta)):
            r = fn(os.path.join(d, name), g)
            if r:
                notes.append(r)
    with open(os.path.join(d, "README.md"), "w") as f:
        f.write(CONVENTIONS_README)
    for n in notes:
        print("conventions: " + n)


def dir_size(path):
    total, files = 0, 0
    for root, _, names in os.walk(path):
        for n in names:
            total += os.path.getsize(os.path.join(root, n))
            files += 1
    return total, files


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--out", required=True, help="fixtures directory, e.g. tests/fixtures")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--only", choices=SETS, action="append", default=None,
                    help="write only this set (repeat); default: every set")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    os.makedirs(args.out, exist_ok=True)
    sets = args.only or list(SETS)
    if "tiny" in sets:
        write_tiny(args.out)
    if "tiny-sharp" in sets:
        # Sharp CTA attention (SHARP_CTA_SCALES), f16 weights (half the bytes), tiny's frames.
        write_tiny(args.out, "tiny-sharp", {**DEFAULT_LAST_LAYER_SCALES, **SHARP_CTA_SCALES},
                   torch.float16, frames=False)
    if "conventions" in sets:
        write_conventions(args.out)
    for sub in sets:
        s, n = dir_size(os.path.join(args.out, sub))
        print(f"{sub}: {n} files, {s / 1e6:.2f} MB")
    s, n = dir_size(args.out)
    print(f"total {args.out}: {n} files, {s / 1e6:.2f} MB")
    if s > 20e6:
        print("WARNING: fixtures exceed 20 MB", file=sys.stderr)


if __name__ == "__main__":
    main()
