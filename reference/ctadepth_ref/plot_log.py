"""Loss curves of a training run.

    cd reference && python -m ctadepth_ref.plot_log --run RUN_DIR --out loss_curve.png [--smooth 25]
        [--mark STEP:LABEL]
"""
from __future__ import annotations

import argparse
import csv
import os

import numpy as np


def _read(path):
    with open(path) as f:
        rows = list(csv.DictReader(f))
    return {k: np.array([float(r[k]) if r[k] != "" else np.nan for r in rows]) for k in rows[0]}


def _smooth(y, n):
    if n <= 1 or len(y) < n:
        return y
    k = np.ones(n) / n
    pad = np.concatenate([np.full(n - 1, y[0]), y])
    return np.convolve(pad, k, mode="valid")


def plot(run, out, smooth=25, title=None, marks=()):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    t = _read(os.path.join(run, "train_log.csv"))
    vpath = os.path.join(run, "val_log.csv")
    v = _read(vpath) if os.path.exists(vpath) and len(open(vpath).readlines()) > 1 else None
    dk = [k for k in t if k.startswith("depth_")]
    pk = [k for k in t if k.startswith("pose_")]
    fig, ax = plt.subplots(1, 3, figsize=(17, 4.8))
    cols = plt.cm.viridis(np.linspace(0, 0.9, len(dk)))
    for k, c in zip(dk, cols):
        ax[0].plot(t["step"], _smooth(t[k], smooth), color=c, label=f"train {k[6:]}")
    if v is not None:
        for k, c in zip(dk, cols):
            ax[0].plot(v["step"], v["val_" + k], "o--", color=c, ms=5)
    ax[0].set_title(f"depth loss (L1 inverse depth, 1/m) per output; "
                    f"train smoothed {smooth} steps, o = val", fontsize=9)
    ax[0].set_yscale("log")
    ax[0].legend(fontsize=8)
    for k, c in zip(pk, cols):
        ax[1].plot(t["step"], _smooth(t[k], smooth), color=c, label=f"train {k[5:]}")
    if v is not None:
        for k, c in zip(pk, cols):
            ax[1].plot(v["step"], v["val_" + k], "o--", color=c, ms=5)
    ax[1].set_title("pose loss (normalised reprojection L1) per output, o = val", fontsize=9)
    ax[1].set_yscale("log")
    ax[1].legend(fontsize=8)
    ax[2].plot(t["step"], _smooth(t["loss"], smooth), label="train total (depth + pose)")
    if v is not None:
        ax[2].plot(v["step"], v["val_loss"], "o-", label="val total")
        ax2 = ax[2].twinx()
        ax2.plot(v["step"], v["val_absrel_init"], "s:", color="C3", label="val AbsRel init (med)")
        ax2.plot(v["step"], v["val_absrel_final"], "s-", color="C2",
                 label="val AbsRel final (med)")
        ax2.set_ylabel("AbsRel")
        ax2.legend(fontsize=8, loc="center right")
    ax[2].set_yscale("log")
    ax[2].set_title("total loss, val AbsRel", fontsize=9)
    ax[2].legend(fontsize=8, loc="upper right")
    lr_ax = ax[2]
    for a in ax:
        for m, label in marks:
            a.axvline(m, color="k", ls=":", lw=1)
            a.text(m, a.get_ylim()[1], " " + label, fontsize=7, va="top")
        a.set_xlabel("step")
        a.grid(alpha=0.3)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    return lr_ax


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--run", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--smooth", type=int, default=25)
    ap.add_argument("--title", default=None)
    ap.add_argument("--mark", action="append", default=[],
                    help="STEP:LABEL, a vertical line (repeatable)")
    a = ap.parse_args()
    marks = [(int(m.split(":", 1)[0]), m.split(":", 1)[1]) for m in a.mark]
    plot(a.run, a.out, a.smooth, a.title, marks)
