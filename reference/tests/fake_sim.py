"""A small, geometrically consistent fake dataset in the ctadepth-sim layout (docs/dataset.md),
for the tests and for smoke runs of train.py:

    python reference/tests/fake_sim.py --out /tmp/fake_sim [--seqs 6 --frames 16]

Scene: a corridor (ground plane y = +1.5, walls x = -/+6, back wall z = 80, y down), one static
box and one box moving sideways (the dynamic mask), procedurally textured in world (box: local)
coordinates so that frames are photometrically consistent. The camera moves forward with a
small yaw; depth is the z coordinate of the first hit (exact ray casting at pixel centres)."""
from __future__ import annotations

import argparse
import json
import os

import numpy as np
from PIL import Image


def _rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _texture(p, kind, phase):
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    if kind == 0:  # ground: (x, z)
        a, b = x, z
    elif kind == 1:  # walls: (z, y)
        a, b = z, y
    elif kind == 2:  # back wall: (x, y)
        a, b = x, y
    else:  # boxes: local coordinates
        a, b = x + z, y
    cols = []
    for c in range(3):
        f1, f2, f3 = 1.7 + 0.6 * c, 2.9 - 0.5 * c, 0.7 + 0.3 * c
        v = (np.sin(f1 * a + phase[c]) * np.cos(f2 * b + 0.5 * phase[c])
             + 0.5 * np.sin(f3 * (a + b) * 3.1 + phase[c] * 2) + 0.3 * np.sin(7.3 * a - 5.1 * b))
        cols.append(0.5 + 0.22 * v + 0.1 * (kind - 1.5) / 1.5)
    return np.clip(np.stack(cols, -1), 0, 1)


def _box_hit(o, d, lo, hi):
    """Slab test; o (3,), d (N, 3) -> t (N,) (inf if missed)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - o) / d
        t2 = (hi - o) / d
    tmin = np.nanmax(np.minimum(t1, t2), axis=1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = (tmax >= tmin) & (tmin > 1e-3)
    return np.where(hit, tmin, np.inf)


def render(K, R_wc, t_wc, H, W, boxes, phase):
    fx, fy, cx, cy = K
    us, vs = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    dc = np.stack([(us - cx) / fx, (vs - cy) / fy, np.ones_like(us)], -1).reshape(-1, 3)
    dw = dc @ R_wc.T
    o = t_wc
    N = dw.shape[0]
    best = np.full(N, np.inf)
    kind = np.full(N, -1)
    with np.errstate(divide="ignore", invalid="ignore"):
        planes = [(1, 1.5, 0), (0, -6.0, 1), (0, 6.0, 1), (2, 80.0, 2)]
        for axis, val, k in planes:
            t = (val - o[axis]) / dw[:, axis]
            t = np.where((t > 1e-3) & np.isfinite(t), t, np.inf)
            upd = t < best
            best[upd], kind[upd] = t[upd], k
    dyn = np.zeros(N, bool)
    local = None
    for bi, (lo, hi, is_dyn) in enumerate(boxes):
        t = _box_hit(o, dw, lo, hi)
        upd = t < best
        best[upd], kind[upd] = t[upd], 3
        dyn = np.where(upd, is_dyn, dyn & ~upd)
        if local is None:
            local = np.zeros((N, 3))
        p = o + np.where(np.isfinite(t), t, 0.0)[:, None] * dw
        local[upd] = (p - lo)[upd]
    p = o + np.where(np.isfinite(best), best, 0)[:, None] * dw
    img = np.zeros((N, 3))
    for k in range(4):
        sel = kind == k
        if sel.any():
            pts = local[sel] if k == 3 else p[sel]
            img[sel] = _texture(pts, k, phase)
    img[~np.isfinite(best)] = [0.6, 0.7, 0.9]
    depth = np.where(np.isfinite(best), best, 0.0)  # dc has z = 1: t is the z depth
    return img.reshape(H, W, 3), depth.reshape(H, W), dyn.reshape(H, W)


def write_fake_sim(root, seqs=4, frames=12, height=96, width=288, seed=0, splits=None,
                   byteswap_depth=False):
    rng = np.random.default_rng(seed)
    os.makedirs(os.path.join(root, "splits"), exist_ok=True)
    K = [0.58 * width, 1.92 * height * 0.5, 0.5 * width, 0.5 * height]
    names = [f"seq_{i:04d}" for i in range(seqs)]
    if splits is None:
        n_val = max(1, seqs // 4)
        splits = {"train": names[:seqs - 2 * n_val] or names[:1],
                  "val": names[seqs - 2 * n_val:seqs - n_val] or names[:1],
                  "test": names[seqs - n_val:] or names[:1]}
    for si, name in enumerate(names):
        d = os.path.join(root, name)
        for sub in ("image", "depth", "mask"):
            os.makedirs(os.path.join(d, sub), exist_ok=True)
        with open(os.path.join(d, "calib.txt"), "w") as f:
            f.write(" ".join(f"{v:.6f}" for v in K) + "\n")
        speed = rng.uniform(0.5, 1.2)
        yaw_rate = rng.uniform(-0.02, 0.02)
        phase = rng.uniform(0, 6.28, 3)
        sb_x = rng.uniform(-4, 1)
        sb_z = rng.uniform(10, 20)
        db_z = rng.uniform(8, 16)
        db_v = rng.uniform(-0.4, 0.4)
        lines = []
        for fi in range(frames):
            yaw = yaw_rate * fi
            R = _rot_y(yaw)
            t = np.array([0.3 * np.sin(0.2 * fi), 0.0, speed * fi])
            T = np.concatenate([R, t[:, None]], 1)
            lines.append(" ".join(f"{v:.9f}" for v in T.reshape(-1)))
            dx = -2.0 + db_v * fi
            boxes = [(np.array([sb_x, -0.5, sb_z]), np.array([sb_x + 2.0, 1.5, sb_z + 2.0]), False),
                     (np.array([dx, 0.0, db_z + speed * 3]), np.array([dx + 1.5, 1.5, db_z + speed * 3 + 1.5]), True)]
            img, depth, dyn = render(K, R, t, height, width, boxes, phase)
            Image.fromarray((img * 255 + 0.5).astype(np.uint8)).save(
                os.path.join(d, "image", f"{fi:06d}.png"))
            dq = np.clip(depth * 256.0 + 0.5, 0, 65535).astype(np.uint16)
            dq[depth > 255] = 0
            if byteswap_depth:  # emulate a writer that stores 16-bit samples little-endian
                dq = dq.byteswap()
            Image.fromarray(dq).save(os.path.join(d, "depth", f"{fi:06d}.png"))
            Image.fromarray((dyn * 255).astype(np.uint8)).save(
                os.path.join(d, "mask", f"{fi:06d}.png"))
        with open(os.path.join(d, "poses.txt"), "w") as f:
            f.write("\n".join(lines) + "\n")
    for split, seq_names in splits.items():
        with open(os.path.join(root, "splits", f"{split}.txt"), "w") as f:
            for name in seq_names:
                for fi in range(2, frames - 2):
                    f.write(f"{name} {fi}\n")
    meta = {"generator": "fake_sim (tests)", "seed": seed, "height": height, "width": width,
            "sequences": seqs, "frames_per_sequence": frames}
    with open(os.path.join(root, "dataset.json"), "w") as f:
        json.dump(meta, f)
    return root


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--seqs", type=int, default=6)
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--height", type=int, default=96)
    ap.add_argument("--width", type=int, default=288)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    write_fake_sim(a.out, a.seqs, a.frames, a.height, a.width, a.seed)
    print("wrote", a.out)
