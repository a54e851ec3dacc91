#!/usr/bin/env python3
"""Run the reference forward pass (float32, CPU, torch.no_grad).

    python reference/forward.py --weights W.safetensors --frame 0=F0.npy --frame -1=Fm1.npy ...
                                --intrinsics fx,fy,cx,cy [--out depth.npy] [--dump DIR]
                                [--threads N] [--stats]

Frames are .npy float32 (3, H, W) in [0, 1] at the network input size; the intrinsics are at
that size too. Every offset of refine_offsets and lge_offsets (from the checkpoint's config)
and offset 0 (the reference) must be given.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from ctadepth_ref.checkpoint import load_checkpoint  # noqa: E402


def _fix_negative_frame_args(argv):
    """argparse takes '-1=path' for an option: glue '--frame X' into '--frame=X'."""
    out, i = [], 0
    while i < len(argv):
        if argv[i] == "--frame" and i + 1 < len(argv):
            out.append("--frame=" + argv[i + 1])
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


def load_frames(specs):
    frames = {}
    for spec in specs:
        if "=" not in spec:
            raise SystemExit(f"--frame expects OFFSET=PATH, got {spec!r}")
        o, path = spec.split("=", 1)
        o = int(o)
        if o in frames:
            raise SystemExit(f"frame offset {o} given twice")
        a = np.load(path)
        if a.ndim != 3 or a.shape[0] != 3:
            raise SystemExit(f"{path}: expected (3, H, W), got {a.shape}")
        frames[o] = torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))[None]
    return frames


def parse_intrinsics(s):
    vals = [float(x) for x in s.split(",")]
    if len(vals) != 4:
        raise SystemExit(f"--intrinsics expects fx,fy,cx,cy, got {s!r}")
    return torch.tensor(vals, dtype=torch.float32)


def dump_trace(trace, out_dir):
    for name, t in trace.items():
        path = os.path.join(out_dir, name + ".npy")
        os.makedirs(os.path.dirname(path), exist_ok=True)
        np.save(path, t.detach().to(torch.float32).contiguous().numpy())


def main(argv=None):
    argv = _fix_negative_frame_args(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--weights", required=True)
    ap.add_argument("--frame", action="append", default=[], metavar="OFFSET=PATH")
    ap.add_argument("--intrinsics", required=True, metavar="fx,fy,cx,cy")
    ap.add_argument("--out", default=None, help="write final/depth (1,1,H,W) float32 .npy")
    ap.add_argument("--dump", default=None, help="write every trace entry as DIR/<name>.npy")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--stats", action="store_true",
                    help="print invD ranges, poses and warp in-bounds fractions")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)

    model, cfg = load_checkpoint(args.weights)
    frames = load_frames(args.frame)
    k = parse_intrinsics(args.intrinsics)
    H, W = frames[0].shape[-2:] if 0 in frames else (None, None)
    if (H, W) != (cfg.height, cfg.width):
        print(f"note: input {H}x{W} differs from the checkpoint's {cfg.height}x{cfg.width}",
              file=sys.stderr)
    if args.stats:
        from ctadepth_ref.report import run_with_stats
        trace, dt, lines = run_with_stats(model, frames, k)
        for line in lines:
            print(line)
    else:
        t0 = time.perf_counter()
        with torch.no_grad():
            trace = model(frames, k)
        dt = time.perf_counter() - t0
    print(f"forward: {dt:.3f} s wall ({torch.get_num_threads()} threads), "
          f"preset {cfg.preset}, input {H}x{W}")
    depth = trace["final/depth"]
    print(f"final/depth {tuple(depth.shape)} min {depth.min().item():.5f} "
          f"max {depth.max().item():.5f} mean {depth.mean().item():.5f}")
    if args.out:
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        np.save(args.out, depth.contiguous().numpy())
    if args.dump:
        dump_trace(trace, args.dump)
        print(f"dumped {len(trace)} trace entries to {args.dump}")


if __name__ == "__main__":
    main()
