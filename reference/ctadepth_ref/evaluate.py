"""AbsRel of the initial vs the refined prediction on a split (training-side check).

    cd reference && python -m ctadepth_ref.evaluate --weights W.safetensors --data DIR \
        --split val [--max N] [--threads T] [--json OUT]

For every sample: the initial prediction (invD0 on the 1/8 grid, bilinearly upsampled as in
training) and the prediction after each stage (convex upsampling with that stage's up-mask; the
last one is the inference output ``final/invdepth``). Per-image AbsRel over GT pixels with
0.2 < g < 80 m, DRO's median scaling ('med', scale from all valid pixels of the image) and
unscaled ('raw'), overall and on the dynamic-mask pixels; mean over images (dynamic: over the
images that have dynamic pixels). Also the pooled dynamic AbsRel (all dynamic pixels of the split
together, 'dyn_pix').
"""
from __future__ import annotations

import argparse
import json
import math
import os

import torch
from torch.utils.data import DataLoader

from .checkpoint import load_checkpoint
from .data import batch_frames, make_dataset
from .geometry import inv2depth
from .train_forward import forward_train


# Images by their number of valid dynamic pixels (at the network size): the per-image mean of
# the dynamic AbsRel weighs an image with a few pixels of a distant car as much as a close one.
SIZE_BINS = (("<100 px", 0, 100), ("100-999 px", 100, 1000), (">=1000 px", 1000, 1 << 62))


def evaluate(model, cfg, data, split, max_samples=None, batch=4, min_depth=0.2, max_depth=80.0,
             split_file=None):
    ds = make_dataset(data, split, cfg, augment=False, max_samples=max_samples,
                      split_file=split_file)
    loader = DataLoader(ds, batch_size=batch, shuffle=False, num_workers=0)
    n_out = cfg.stages + 1
    names = ["init"] + [f"stage{s}" for s in range(1, cfg.stages + 1)]
    acc = {n: {"all_med": [], "all_raw": [], "dyn_med": [], "dyn_raw": [],
               "dyn_pix_med": [0.0, 0], "dyn_pix_raw": [0.0, 0],
               "dyn_by_size": {b: [] for b, _, _ in SIZE_BINS}} for n in names}
    model.eval()
    with torch.no_grad():
        for b in loader:
            out = forward_train(model, batch_frames(b, cfg), b["intrinsics"])
            g_all = b["depth"]
            for k in range(n_out):
                pred = inv2depth(out["invd_full"][k])
                a = acc[names[k]]
                for i in range(pred.shape[0]):
                    g = g_all[i, 0]
                    p = pred[i, 0].clamp(min=1e-6)
                    valid = (g > min_depth) & (g < max_depth)
                    if not valid.any():
                        continue
                    dyn = valid & (b["mask"][i, 0] > 0.5)
                    scale = torch.median(g[valid] / p[valid])
                    for tag, pp in (("med", p * scale), ("raw", p)):
                        pp = pp.clamp(min_depth, max_depth)
                        err = torch.abs(g - pp) / g
                        a[f"all_{tag}"].append(float(err[valid].mean()))
                        if dyn.any():
                            a[f"dyn_{tag}"].append(float(err[dyn].mean()))
                            if tag == "med":
                                nd = int(dyn.sum())
                                for bname, lo, hi in SIZE_BINS:
                                    if lo <= nd < hi:
                                        a["dyn_by_size"][bname].append(float(err[dyn].mean()))
                            a[f"dyn_pix_{tag}"][0] += float(err[dyn].sum())
                            a[f"dyn_pix_{tag}"][1] += int(dyn.sum())
    res = {"samples": len(ds), "split": split}
    for n in names:
        a = acc[n]
        r = {}
        for key in ("all_med", "all_raw", "dyn_med", "dyn_raw"):
            v = a[key]
            r[key] = sum(v) / len(v) if v else math.nan
        r["images_with_dynamic"] = len(a["dyn_med"])
        r["dyn_med_by_size"] = {b: {"images": len(v), "abs_rel": sum(v) / len(v) if v else math.nan}
                                for b, v in a["dyn_by_size"].items()}
        for tag in ("med", "raw"):
            s, c = a[f"dyn_pix_{tag}"]
            r[f"dyn_pix_{tag}"] = s / c if c else math.nan
        res[n] = r
    return res


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--split", default="val")
    ap.add_argument("--split-file", default=None)
    ap.add_argument("--max", type=int, default=None)
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    model, cfg = load_checkpoint(a.weights)
    res = evaluate(model, cfg, a.data, a.split, a.max, a.batch, split_file=a.split_file)
    print(f"{os.path.basename(a.weights)} on {a.split} ({res['samples']} samples)")
    print(f"{'':8s} {'AbsRel med':>10s} {'AbsRel raw':>10s} {'dyn med':>9s} {'dyn raw':>9s} "
          f"{'dynpix med':>10s} {'dynpix raw':>10s}")
    for n in ["init"] + [f"stage{s}" for s in range(1, cfg.stages + 1)]:
        r = res[n]
        print(f"{n:8s} {r['all_med']:10.4f} {r['all_raw']:10.4f} {r['dyn_med']:9.4f} "
              f"{r['dyn_raw']:9.4f} {r['dyn_pix_med']:10.4f} {r['dyn_pix_raw']:10.4f}")
    print("dynamic AbsRel (med, per-image mean) by the image's number of dynamic pixels:")
    for b, _, _ in SIZE_BINS:
        print(f"  {b:>10s} ({res['init']['dyn_med_by_size'][b]['images']:3d} images): " + "  ".join(
            f"{n} {res[n]['dyn_med_by_size'][b]['abs_rel']:.4f}"
            for n in ["init"] + [f"stage{s}" for s in range(1, cfg.stages + 1)]))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
