#!/usr/bin/env python3
"""Write a randomly initialised ctadepth checkpoint (safetensors + config metadata).

    python reference/export.py --preset tiny|paper --seed S --out W.safetensors
                               [--dtype f32|f16] [--height H --width W] [--sharp-cta] [--check]
"""
from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import torch  # noqa: E402

from ctadepth_ref.checkpoint import (DEFAULT_LAST_LAYER_SCALES, SHARP_CTA_SCALES,  # noqa: E402
                                     init_random, model_tensors, param_count, save_checkpoint)
from ctadepth_ref.config import ModelConfig  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--preset", required=True, choices=["tiny", "paper"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    ap.add_argument("--dtype", choices=["f32", "f16"], default="f32")
    ap.add_argument("--height", type=int, default=None)
    ap.add_argument("--width", type=int, default=None)
    ap.add_argument("--check", action="store_true",
                    help="run one forward on synthetic frames and print invD ranges and the "
                         "fraction of warp sample points inside the image")
    ap.add_argument("--sharp-cta", action="store_true",
                    help="scale the CTA query/key projections and the LGE output "
                         "(SHARP_CTA_SCALES in ctadepth_ref/checkpoint.py) so that the attention "
                         "rows are sharp, as after training, instead of uniform")
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)

    cfg = ModelConfig.preset_by_name(args.preset)
    if args.height is not None:
        cfg.height = args.height
    if args.width is not None:
        cfg.width = args.width
    cfg.validate()
    scales = dict(DEFAULT_LAST_LAYER_SCALES)
    if args.sharp_cta:
        scales.update(SHARP_CTA_SCALES)
    model = init_random(cfg, args.seed, scales)
    dtype = torch.float16 if args.dtype == "f16" else torch.float32
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    save_checkpoint(model, args.out, dtype)
    n = param_count(cfg)
    print(f"wrote {args.out}: preset {cfg.preset} {cfg.height}x{cfg.width} seed {args.seed} "
          f"{args.dtype}, {len(model_tensors(model))} tensors, {n} parameters "
          f"({n / 1e6:.2f} M), {os.path.getsize(args.out) / 1e6:.2f} MB")
    if args.check:
        from ctadepth_ref.report import run_with_stats
        from ctadepth_ref.synthetic import make_frames, kitti_like_intrinsics
        fr = make_frames(cfg.height, cfg.width, cfg.all_offsets(), args.seed)
        frames = {o: torch.from_numpy(v)[None] for o, v in fr.items()}
        k = torch.tensor(kitti_like_intrinsics(cfg.height, cfg.width), dtype=torch.float32)
        _, dt, lines = run_with_stats(model, frames, k)
        print(f"check forward on synthetic frames: {dt:.2f} s")
        for line in lines:
            print("  " + line)


if __name__ == "__main__":
    main()
