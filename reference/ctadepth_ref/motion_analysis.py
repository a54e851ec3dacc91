"""Why does refinement help or hurt on moving objects? (analysis aid, not part of training)

    cd reference && python -m ctadepth_ref.motion_analysis --weights W.safetensors --data DIR \
        [--split test] [--max N] [--json OUT]

DIR must be written by ``ctadepth-sim dataset --velocity`` (docs/dataset.md): every frame then
has ``velocity/<frame>.npy``, the camera-axes velocity of the surface at each pixel.

The refiner's depth updates come from costs of features warped under a static-scene model. For a
moving point that model has its own answer: the inverse depth ``rho_static`` along the
reference ray whose static warp lands where the point really is in the neighbours. This script
computes it per dynamic pixel from the ground truth (depth, poses, intrinsics, velocity): the
point moves by ``velocity * offset / frame_rate`` in reference-camera axes, is projected into
each refine neighbour with the GT relative pose, and ``rho_static`` is the linear least-squares
triangulation over all refine neighbours of those observations (clamped to the depth range).

Then, per pixel, with ``l(x) = log`` of inverse depth and the network's initial and final
inverse depth (no median scaling: the network is trained metric, as are the poses):
- ``step = l(final) - l(init)``, ``to_gt = l(gt) - l(init)``, ``to_static = l(static) - l(init)``;
- ``follows_static``: among pixels where the truth and the static answer lie on opposite sides of
  the initial prediction (and both further than 2 % from it), the fraction whose step goes the
  static answer's way (0.5 = no preference; static pixels have static == truth);
- AbsRel of init, final and of ``rho_static`` itself (the static-scene geometry as a
  prediction), for static pixels and for moving pixels split by their motion relative to the
  camera: receding (z velocity > +1 m/s), approaching (< -1 m/s), lateral (the rest);
- the median true displacement to the farthest refine neighbour in cells of the 1/8 feature grid
  the costs are computed on (how much parallax the refiner has to work with).
"""
from __future__ import annotations

import argparse
import json
import os

import numpy as np
import torch
from torch.utils.data import DataLoader

from .checkpoint import load_checkpoint
from .data import batch_frames, frame_offsets, make_dataset
from .train_forward import forward_train

FRAME_RATE = 10.0
MIN_DEPTH, MAX_DEPTH = 0.2, 80.0
CLASSES = ("static", "receding", "approaching", "lateral")
FEATURE_STRIDE = 8  # the refiner's costs live on the 1/8 grid


def static_inverse_depth(K, depth, vel, T_nr_list, offsets, shift=None):
    """rho_static (H, W) for every pixel with depth > 0 (nan elsewhere).

    With ``shift`` (an (H, W) array), it also receives the largest true image displacement of each
    pixel over the neighbours, in pixels.

    K (4,) fx fy cx cy; depth (H, W) metres; vel (H, W, 3) m/s in reference-camera axes;
    T_nr_list [(4, 4)] reference->neighbour; offsets [int] frame offsets of those neighbours."""
    fx, fy, cx, cy = [float(x) for x in K]
    H, W = depth.shape
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    ray = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], -1)  # z = 1
    P = ray * depth[..., None]
    Km = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    num = np.zeros((H, W))
    den = np.zeros((H, W))
    for T, o in zip(T_nr_list, offsets):
        R, t = T[:3, :3], T[:3, 3]
        Q = (P + vel * (o / FRAME_RATE)) @ R.T + t  # the moved point in the neighbour camera
        q = Q @ Km.T
        with np.errstate(divide="ignore", invalid="ignore"):
            un, vn = q[..., 0] / q[..., 2], q[..., 1] / q[..., 2]
        if shift is not None:
            np.fmax(shift, np.hypot(un - u, vn - v), out=shift)
        Ka = (ray @ R.T) @ Km.T  # homogeneous image of the ray direction
        Kb = Km @ t  # ... and of the camera offset (times the inverse depth)
        for obs, row in ((un, 0), (vn, 1)):
            A = Ka[..., row] - obs * Ka[..., 2]
            B = Kb[row] - obs * Kb[2]
            ok = np.isfinite(A) & np.isfinite(B) & (Q[..., 2] > 0.1)
            num += np.where(ok, A * B, 0.0)
            den += np.where(ok, B * B, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = -num / den
    rho = np.clip(rho, 1.0 / MAX_DEPTH, 1.0 / MIN_DEPTH)
    rho[(depth <= 0) | (den <= 0)] = np.nan
    return rho


def motion_class(vel):
    """(H, W) index into CLASSES from camera-axes velocity (static = no velocity)."""
    c = np.full(vel.shape[:2], 3, np.int64)
    c[vel[..., 2] > 1.0] = 1
    c[vel[..., 2] < -1.0] = 2
    c[np.abs(vel).sum(-1) == 0] = 0
    return c


def analyse(model, cfg, data, split, max_samples=None, batch=4):
    ds = make_dataset(data, split, cfg, augment=False, max_samples=max_samples)
    loader = DataLoader(ds, batch_size=batch, shuffle=False, num_workers=0)
    order = frame_offsets(cfg)[1:]
    refine = list(cfg.refine_offsets)
    m = cfg.stages
    rows = {c: {"n": 0, "init": 0.0, "final": 0.0, "static_geom": 0.0, "shift": []}
            for c in CLASSES}
    steps = {c: [] for c in CLASSES}  # (step, to_gt, to_static) per pixel
    model.eval()
    with torch.no_grad():
        for b in loader:
            out = forward_train(model, batch_frames(b, cfg), b["intrinsics"])
            for i in range(b["images"].shape[0]):
                seq, ref = b["seq"][i], int(b["index"][i])
                vpath = os.path.join(data, seq, "velocity", f"{ref:06d}.npy")
                if not os.path.exists(vpath):
                    raise SystemExit(f"{vpath} missing: write the data with ctadepth-sim "
                                     f"dataset --velocity")
                vel = np.load(vpath).astype(np.float64)
                g = b["depth"][i, 0].numpy().astype(np.float64)
                if vel.shape[:2] != g.shape:
                    raise SystemExit(f"{vpath} is {vel.shape[:2]}, the network size is {g.shape}: "
                                     f"write the data at the network size")
                T = [b["poses"][i, order.index(o)].numpy().astype(np.float64) for o in refine]
                shift = np.zeros_like(g)
                rho_s = static_inverse_depth(b["intrinsics"][i].numpy(), g, vel, T, refine, shift)
                r0 = out["invd_full"][0][i, 0].numpy().astype(np.float64)
                rm = out["invd_full"][m][i, 0].numpy().astype(np.float64)
                valid = (g > MIN_DEPTH) & (g < MAX_DEPTH) & (r0 > 0) & (rm > 0) & np.isfinite(rho_s)
                cls = motion_class(vel)
                with np.errstate(divide="ignore"):
                    rg = 1.0 / g
                for ci, c in enumerate(CLASSES):
                    sel = valid & (cls == ci)
                    if not sel.any():
                        continue
                    gg = g[sel]
                    row = rows[c]
                    row["n"] += int(sel.sum())
                    row["init"] += float((np.abs(1.0 / r0[sel] - gg) / gg).sum())
                    row["final"] += float((np.abs(1.0 / rm[sel] - gg) / gg).sum())
                    row["static_geom"] += float((np.abs(1.0 / rho_s[sel] - gg) / gg).sum())
                    row["shift"].append(shift[sel] / FEATURE_STRIDE)
                    li = np.log(r0[sel])
                    steps[c].append(np.stack([np.log(rm[sel]) - li, np.log(rg[sel]) - li,
                                            np.log(rho_s[sel]) - li], -1))
    res = {"samples": len(ds), "split": split, "classes": {}}
    for c in CLASSES:
        row = rows[c]
        if row["n"] == 0:
            continue
        f = np.concatenate(steps[c])
        step, to_gt, to_st = f[:, 0], f[:, 1], f[:, 2]
        split_dir = (np.sign(to_gt) != np.sign(to_st)) & (np.abs(to_gt) > 0.02) & (np.abs(to_st) > 0.02)
        follows = float((np.sign(step[split_dir]) == np.sign(to_st[split_dir])).mean()) \
            if split_dir.any() else float("nan")
        toward_gt = float((np.sign(step) == np.sign(to_gt))[np.abs(to_gt) > 0.02].mean())
        entry = {"pixels": row["n"], "abs_rel_init": row["init"] / row["n"],
                 "abs_rel_final": row["final"] / row["n"],
                 "abs_rel_static_geometry": row["static_geom"] / row["n"],
                 "step_toward_truth": toward_gt,
                 "median_shift_feature_px": float(np.median(np.concatenate(row["shift"]))),
                 "opposed_pixels": int(split_dir.sum()), "follows_static": follows}
        res["classes"][c] = entry
    return res


def print_report(name, res):
    print(f"{name} on {res['split']} ({res['samples']} samples); AbsRel without median scaling")
    print(f"{'pixels':>12s} {'n':>8s} {'init':>7s} {'final':>7s} {'static-geom':>11s} "
          f"{'->truth':>7s} {'opposed':>8s} {'->static':>8s} {'shift/8':>7s}")
    for c, e in res["classes"].items():
        print(f"{c:>12s} {e['pixels']:8d} {e['abs_rel_init']:7.4f} {e['abs_rel_final']:7.4f} "
              f"{e['abs_rel_static_geometry']:11.4f} {e['step_toward_truth']:7.3f} "
              f"{e['opposed_pixels']:8d} {e['follows_static']:8.3f} "
              f"{e['median_shift_feature_px']:7.2f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--weights", required=True)
    ap.add_argument("--data", required=True, help="written by ctadepth-sim dataset --velocity")
    ap.add_argument("--split", default="test")
    ap.add_argument("--max", type=int, default=None, help="at most this many samples")
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    model, cfg = load_checkpoint(a.weights)
    res = analyse(model, cfg, a.data, a.split, a.max, a.batch)
    print_report(os.path.basename(a.weights), res)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
