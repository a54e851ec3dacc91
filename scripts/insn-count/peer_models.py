#!/usr/bin/env python3
"""The ONNX models and input of scripts/arm64_peer_count.sh, made on x86 with the host venv.

usage: peer_models.py WEIGHTS OUT_DIR [--reduce-range]

Exports the whole network (part `network` of reference/bench_peers.py: frames (1, F, 3, H, W) in
[0] + all_offsets order, intrinsics (4,), output depth) to OUT_DIR/network.fp32.onnx and quantizes
it with bench_peers' ONNX Runtime quantizer (QDQ, U8S8: activations QUInt8 asymmetric per tensor,
weights QInt8 symmetric per channel, MinMax on 4 synthetic calibration samples of seeds 1..4,
geometry kept float) to OUT_DIR/network.int8.qdq.onnx. Both come from bench_peers' own functions,
imported, so the peer is the same model the x86 tables time.

The input OUT_DIR/input.npz is the project's count input (runtime/examples/count_tiny.rs):
tests/fixtures/tiny/frame<o>.npy as the engine sees them, round(255 v) / 255, and
tests/fixtures/tiny/intrinsics.txt. Prints the agreement of each model with the PyTorch forward
on that input (run here by the host's ONNX Runtime) as a check that the export is the network.
"""
import argparse
import json
import os
import sys

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..")
sys.path.insert(0, os.path.join(ROOT, "reference"))

import numpy as np  # noqa: E402

import bench_peers as bp  # noqa: E402
from ctadepth_ref.checkpoint import load_checkpoint  # noqa: E402

CALIB = 4  # bench_peers' default --calib, seeds --seed + 1 .. (--seed 0)


def fixture_inputs(cfg):
    d = os.path.join(ROOT, "tests", "fixtures", "tiny")
    offsets = [0] + cfg.all_offsets()
    frames = []
    for o in offsets:
        f = np.load(os.path.join(d, f"frame{o}.npy")).astype(np.float32)
        assert f.shape == (3, cfg.height, cfg.width), f.shape
        frames.append(np.round(np.clip(f, 0.0, 1.0) * 255.0) / 255.0)
    with open(os.path.join(d, "intrinsics.txt")) as fh:
        k = [float(v) for v in fh.read().strip().split(",")]
    return {"frames": np.stack(frames)[None].astype(np.float32),
            "intrinsics": np.asarray(k, dtype=np.float32)}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("weights")
    ap.add_argument("out")
    ap.add_argument("--reduce-range", action="store_true",
                    help="7-bit weights (bench_peers' default on x86 without VNNI; not for Arm)")
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    model, cfg = load_checkpoint(a.weights)
    module, in_names, out_names = bp.part_module(model, cfg, "network")
    x = fixture_inputs(cfg)
    ref = bp.torch_forward(module, x, in_names)
    fp32 = os.path.join(a.out, "network.fp32.onnx")
    int8 = os.path.join(a.out, "network.int8.qdq.onnx")
    bp.export_onnx(module, model, x, in_names, out_names, fp32)
    calib = [bp.make_inputs(cfg, "network", 1 + i) for i in range(CALIB)]
    settings = bp.ort_quantize(fp32, int8, calib, True, "qdq", None, a.reduce_range)
    np.savez(os.path.join(a.out, "input.npz"), **x)
    import onnxruntime as ort
    report = {"weights": a.weights, "height": cfg.height, "width": cfg.width,
              "frame_order": [0] + cfg.all_offsets(), "onnxruntime_host": ort.__version__,
              "quantization": settings, "agreement_vs_torch": {}}
    for name, p in (("fp32", fp32), ("int8", int8)):
        out = bp.ort_session(p, 1).run(out_names, x)
        report["agreement_vs_torch"][name] = bp.agreement(out, ref, "network")
    with open(os.path.join(a.out, "models.json"), "w") as fh:
        json.dump(report, fh, indent=1, default=str)
    for name, agree in report["agreement_vs_torch"].items():
        print(f"{name}: {bp.fmt_agree(agree)}", file=sys.stderr)


if __name__ == "__main__":
    main()
