#!/usr/bin/env python3
"""Time the same checkpoint on ONNX Runtime and OpenVINO, fp32 and int8 (each runtime's own
post-training quantizer), for the whole network and for the ResNet18 encoder of one frame.

    python reference/bench_peers.py --weights W.safetensors [--threads 2] [--runs 10]
        [--warmup 1] [--parts network,encoder] [--runtimes ort,ov] [--precisions fp32,int8]
        [--calib 4] [--ort-format qdq|qoperator] [--ort-op-types all|Conv,MatMul,...]
        [--ort-reduce-range auto|on|off] [--ctadepth-json F] [--json OUT] [--workdir DIR]
        [--seed 0] [--torch] [--verbose]

Parts (each exported to ONNX separately with torch.onnx.export(dynamo=False), opset 17):

  network   the whole CTA-Depth forward: inputs `frames` (1, F, 3, H, W) stacked in the order
            [0] + sorted(refine_offsets | lge_offsets) (for the presets 0, -2, -1, 1) and
            `intrinsics` (4,) = fx, fy, cx, cy; output `depth` (1, 1, H, W) = final/depth.
  encoder   the ResNet18 trunk of the MAE (mae.encoder) on one frame (1, 3, H, W): outputs e1..e4.
  mae       (optional) the whole MAE of one frame (encoder, PPM, four attention layers, out_conv):
            output feat.

Frames are those of `ctadepth_ref.synthetic` (seed --seed for the timed and checked input,
seeds --seed+1 .. --seed+calib for the calibration set), intrinsics kitti_like_intrinsics(H, W)
as in `ctadepth bench` (whose frames are its own hashed pattern: latency does not depend on the
content, but for the share of warp samples inside the image). Every latency is one call of the
runtime's synchronous inference on that input (host tensors in, host tensors out), after
--warmup untimed calls; min / median / p90 over --runs calls, with the percentile rule of
`ctadepth bench` (sorted[round((n - 1) * p)]).

Threads: ONNX Runtime intra_op_num_threads = N, inter_op_num_threads = 1, sequential execution;
OpenVINO CPU INFERENCE_NUM_THREADS = N, NUM_STREAMS = 1, PERFORMANCE_HINT = LATENCY,
INFERENCE_PRECISION_HINT = f32 (no bf16 / f16 for the non-int8 ops); torch.set_num_threads(N).

The fp32 ONNX Runtime output is checked against the PyTorch forward (and every other row
against it too): `max_rel` is max |x - ref| / |ref| over the depth pixels (ref > 0), `nmax` is
max |x - ref| / max |ref| (per output, the largest over outputs for the encoder).

--ctadepth-json reads what `ctadepth bench --json F` writes (median_ms, min_ms, p90_ms,
kernels, threads) and adds the ratio peer / ctadepth of the medians (and minima) to the
network rows. The README ("Peer runtimes") describes the quantizer settings and the export.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import platform
import sys
import tempfile
import time
import traceback
import types

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn as nn  # noqa: E402
import torch.nn.functional as F  # noqa: E402

import ctadepth_ref.mae as mae_mod  # noqa: E402
from ctadepth_ref.checkpoint import load_checkpoint  # noqa: E402
from ctadepth_ref.mae import PPMBranch  # noqa: E402
from ctadepth_ref.synthetic import kitti_like_intrinsics, make_frames  # noqa: E402

OPSET = 17



def log(msg):
    print(msg, file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- wrappers
class NetworkWrapper(nn.Module):
    """(frames (1, F, 3, H, W) in `offsets` order, intrinsics (4,)) -> final/depth (1, 1, H, W)."""

    def __init__(self, model, offsets):
        super().__init__()
        self.m = model
        self.offsets = list(offsets)

    def forward(self, frames, intrinsics):
        fr = {o: frames[:, i] for i, o in enumerate(self.offsets)}
        return self.m(fr, intrinsics)["final/depth"]


class EncoderWrapper(nn.Module):
    """ResNet18 trunk of the MAE on one frame: (1, 3, H, W) -> e1, e2, e3, e4."""

    def __init__(self, model):
        super().__init__()
        self.m = model

    def forward(self, img):
        return tuple(self.m.mae.encoder.forward_levels(img))


class MAEWrapper(nn.Module):
    """The whole MAE of one frame: (1, 3, H, W) -> feat (1, feature_dim, H/8, W/8)."""

    def __init__(self, model):
        super().__init__()
        self.m = model

    def forward(self, img):
        return self.m.mae(img)["feat"]


def _adaptive_pool_matrix(n: int, s: int) -> torch.Tensor:
    """(s, n) averaging matrix of adaptive_avg_pool along one axis: bin i covers
    [floor(i n / s), ceil((i + 1) n / s)), exactly as PyTorch's adaptive pooling. Built in
    numpy so that the tracer sees a constant, not in-place slice assignments."""
    p = np.zeros((s, n), dtype=np.float32)
    for i in range(s):
        a = (i * n) // s
        b = -(-((i + 1) * n) // s)
        p[i, a:b] = 1.0 / (b - a)
    return torch.from_numpy(p)


def _ppm_branch_forward_matmul(self, x):
    """PPMBranch.forward with adaptive_avg_pool2d written as P_h @ x @ P_w^T (same maths).
    The legacy ONNX exporter refuses adaptive_avg_pool2d whose output size does not divide
    the input size (PPM scales 2, 3, 6 on a 3x9 or 10x30 map)."""
    h, w = int(x.shape[-2]), int(x.shape[-1])
    s = self.scale
    if h % s == 0 and w % s == 0:
        y = F.adaptive_avg_pool2d(x, s)
    else:
        ph = _adaptive_pool_matrix(h, s).to(x.dtype)
        pw = _adaptive_pool_matrix(w, s).to(x.dtype)
        y = torch.matmul(torch.matmul(ph, x), pw.t())
    y = F.relu(self.norm(self.conv(y)))
    return F.interpolate(y, size=x.shape[-2:], mode="bilinear", align_corners=False)


class export_patches:
    """Context manager: the smallest changes that make the legacy exporter accept the model,
    same maths, model files untouched:

    - PPM branches: instance-level forward override, adaptive_avg_pool2d as two MatMuls
      (the exporter refuses output sizes that do not divide the input size);
    - shift_attention_mask (the Swin SW-MSA mask, a constant of the map size): computed
      outside the trace and memoised. Traced, its in-place slice assignments become
      index_put, and for a map smaller than one window (tiny's 3x9 level-3 map, padded to
      7x14, has an empty slice(0, -7)) the exporter's index_put symbolic dies with SIGFPE.
      `prime(module, args)` runs one untraced forward to fill the cache before the export.
    """

    def __init__(self, model):
        self.branches = [m for m in model.modules() if isinstance(m, PPMBranch)]
        self.cache = {}
        self.orig_mask = mae_mod.shift_attention_mask

    def _mask(self, Hp, Wp, ws, shift):
        key = (int(Hp), int(Wp), int(ws), int(shift))
        if key not in self.cache:
            if torch.jit.is_tracing():
                raise RuntimeError(f"shift_attention_mask{key} not primed before tracing")
            self.cache[key] = self.orig_mask(*key)
        return self.cache[key]

    def prime(self, module, args):
        with torch.no_grad():
            module(*args)

    def __enter__(self):
        for b in self.branches:
            b.forward = types.MethodType(_ppm_branch_forward_matmul, b)
        mae_mod.shift_attention_mask = self._mask
        return self

    def __exit__(self, *exc):
        for b in self.branches:
            del b.forward
        mae_mod.shift_attention_mask = self.orig_mask
        return False


# --------------------------------------------------------------------------- inputs
def make_inputs(cfg, part, seed):
    """{input name: float32 ndarray} for one synthetic sample."""
    offsets = [0] + cfg.all_offsets()
    fr = make_frames(cfg.height, cfg.width, cfg.all_offsets(), seed)
    if part == "network":
        frames = np.stack([fr[o] for o in offsets])[None].astype(np.float32)
        k = np.asarray(kitti_like_intrinsics(cfg.height, cfg.width), dtype=np.float32)
        return {"frames": frames, "intrinsics": k}
    return {"image": fr[0][None].astype(np.float32)}


def part_module(model, cfg, part):
    """(wrapper in eval mode, input names, output names). eval() matters: the exporter puts
    the wrapper back in its own mode afterwards, and a fresh nn.Module is in training mode,
    which would switch the shared model's BatchNorms to batch statistics."""
    if part == "network":
        w, i, o = NetworkWrapper(model, [0] + cfg.all_offsets()), ["frames", "intrinsics"], ["depth"]
    elif part == "encoder":
        w, i, o = EncoderWrapper(model), ["image"], ["e1", "e2", "e3", "e4"]
    elif part == "mae":
        w, i, o = MAEWrapper(model), ["image"], ["feat"]
    else:
        raise ValueError(part)
    return w.eval(), i, o


def torch_forward(module, inputs, names):
    with torch.no_grad():
        out = module(*[torch.from_numpy(inputs[n]) for n in names])
    if isinstance(out, torch.Tensor):
        out = (out,)
    return [o.numpy() for o in out]


# --------------------------------------------------------------------------- statistics
def percentile(sorted_ms, p):
    return sorted_ms[int(round((len(sorted_ms) - 1) * p))]


def latency_stats(times_ms):
    s = sorted(times_ms)
    return {"runs_ms": list(times_ms), "min_ms": s[0], "median_ms": percentile(s, 0.5),
            "p90_ms": percentile(s, 0.9)}


def agreement(outs, refs, part):
    """max_rel over depth pixels (network) and nmax = max|x-ref| / max|ref| (per output)."""
    res = {}
    nmax = 0.0
    for o, r in zip(outs, refs):
        o = np.asarray(o, dtype=np.float64)
        r = np.asarray(r, dtype=np.float64)
        if o.shape != r.shape:
            return {"error": f"shape {o.shape} vs reference {r.shape}"}
        if not np.all(np.isfinite(o)):
            return {"error": "non-finite output"}
        nmax = max(nmax, float(np.abs(o - r).max() / max(np.abs(r).max(), 1e-30)))
    res["nmax"] = nmax
    if part == "network":
        o, r = np.asarray(outs[0], np.float64), np.asarray(refs[0], np.float64)
        pos = r > 0
        res["max_rel"] = float((np.abs(o - r)[pos] / r[pos]).max()) if pos.any() else float("nan")
        res["mean_rel"] = float((np.abs(o - r)[pos] / r[pos]).mean()) if pos.any() else float("nan")
    return res


def time_calls(fn, warmup, runs):
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return times


# --------------------------------------------------------------------------- export
def export_onnx(module, model, inputs, in_names, out_names, path):
    args = tuple(torch.from_numpy(inputs[n]) for n in in_names)
    t0 = time.perf_counter()
    with torch.no_grad(), export_patches(model) as patches:
        patches.prime(module, args)
        torch.onnx.export(module, args, path, dynamo=False, opset_version=OPSET,
                          input_names=in_names, output_names=out_names,
                          do_constant_folding=True)
    dt = time.perf_counter() - t0
    import onnx
    m = onnx.load(path)
    onnx.checker.check_model(path)
    ops = {}
    for n in m.graph.node:
        ops[n.op_type] = ops.get(n.op_type, 0) + 1
    return dt, m, ops


def _static_shape(vi):
    t = vi.type.tensor_type
    if not t.HasField("shape"):
        return None
    dims = [d.dim_value if d.HasField("dim_value") else None for d in t.shape.dim]
    return dims


def geometry_nodes(onnx_model):
    """Names of the nodes kept float by both quantizers: the geometry and the depth / pose
    state (what docs/quantization.md keeps f32 or int16 in ctadepth).

    The set is the backward closure, through every node but the learned products, of
    (1) the grid input of every GridSample (warp grid <- projection <- pose, depth <- the
    inverse-depth and pose updates <- the heads' outputs) and (2) the graph outputs (convex
    upsampling, depth inversion). Barriers (not kept float, not walked through): Conv, Gemm,
    ConvTranspose, and MatMul whose contraction dimension is > 4 (attention and linear layers;
    the geometry's MatMuls, K^-1 pix, R X, K X', contract over 3)."""
    import onnx
    try:
        inferred = onnx.shape_inference.infer_shapes(onnx_model)
    except Exception:  # noqa: BLE001
        inferred = onnx_model
    g = inferred.graph
    shapes = {}
    for vi in list(g.value_info) + list(g.input) + list(g.output):
        shapes[vi.name] = _static_shape(vi)
    for init in g.initializer:
        shapes[init.name] = list(init.dims)
    producer = {}
    for n in g.node:
        for o in n.output:
            producer[o] = n

    def barrier(n):
        if n.op_type in ("Conv", "Gemm", "ConvTranspose", "QLinearConv", "MatMulInteger"):
            return True
        if n.op_type == "MatMul":
            a = shapes.get(n.input[0])
            return not (a and a[-1] is not None and a[-1] <= 4)
        return False

    seeds = [n.input[1] for n in g.node if n.op_type == "GridSample" and len(n.input) > 1]
    seeds += [o.name for o in g.output]
    keep, seen, stack = [], set(), list(seeds)
    while stack:
        t = stack.pop()
        n = producer.get(t)
        if n is None or id(n) in seen:
            continue
        seen.add(id(n))
        if barrier(n):
            continue
        if n.op_type != "Constant" and n.name:
            keep.append(n.name)
        for i in n.input:
            if i:
                stack.append(i)
    return keep


# --------------------------------------------------------------------------- ONNX Runtime
def ort_session(path, threads):
    import onnxruntime as ort
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.log_severity_level = 3
    return ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])


class _CalibReader:
    def __init__(self, samples):
        self.samples = list(samples)
        self.i = 0

    def get_next(self):
        if self.i >= len(self.samples):
            return None
        self.i += 1
        return self.samples[self.i - 1]

    def rewind(self):
        self.i = 0


class _InDir:
    """Runs a block with the working directory set to `path`: ONNX Runtime's shape inference and
    quantizer write temporary files (`sym_shape_infer_temp.onnx`, external `*.data`) into the
    current directory, which would otherwise be the repository."""

    def __init__(self, path):
        self.path, self.old = path, None

    def __enter__(self):
        self.old = os.getcwd()
        os.chdir(self.path)

    def __exit__(self, *exc):
        os.chdir(self.old)
        return False


def ort_quantize(fp32_path, int8_path, calib, keep_geometry_float, fmt, op_types, reduce_range):
    """onnxruntime.quantization.quantize_static; returns the settings used."""
    fp32_path, int8_path = os.path.abspath(fp32_path), os.path.abspath(int8_path)
    with _InDir(os.path.dirname(int8_path)):
        return _ort_quantize(fp32_path, int8_path, calib, keep_geometry_float, fmt, op_types,
                             reduce_range)


def _ort_quantize(fp32_path, int8_path, calib, keep_geometry_float, fmt, op_types, reduce_range):
    import onnx
    from onnxruntime.quantization import (CalibrationMethod, QuantFormat, QuantType,
                                          quantize_static)
    from onnxruntime.quantization.shape_inference import quant_pre_process
    src = fp32_path
    pre = fp32_path[:-5] + ".ortpre.onnx"
    preprocessed = None
    # The recommended pre-processing (symbolic shape inference + ORT basic optimisation);
    # symbolic shape inference gives up on the window-attention reshapes, so retry without it.
    for skip_symbolic in (False, True):
        try:
            quant_pre_process(fp32_path, pre, skip_symbolic_shape=skip_symbolic)
            src = pre
            preprocessed = ("onnx shape inference + ORT basic optimisation" if skip_symbolic
                            else "symbolic shape inference + ORT basic optimisation")
            break
        except Exception as e:  # noqa: BLE001 - pre-processing is optional
            log(f"  quant_pre_process(skip_symbolic_shape={skip_symbolic}) failed "
                f"({type(e).__name__}: {str(e)[:160]})")
    exclude = geometry_nodes(onnx.load(src)) if keep_geometry_float else []
    settings = {
        "quantizer": "onnxruntime.quantization.quantize_static",
        "quant_format": fmt.upper(), "activation_type": "QUInt8 (asymmetric, per tensor)",
        "weight_type": "QInt8 (symmetric, per channel)", "per_channel": True,
        "reduce_range": reduce_range, "calibrate_method": "MinMax",
        "op_types_to_quantize": op_types or "all the quantizer supports",
        "nodes_excluded": len(exclude), "calibration_samples": len(calib),
        "quant_pre_process": preprocessed or "failed, quantized as exported",
    }
    kw = {}
    if op_types:
        kw["op_types_to_quantize"] = op_types
    quantize_static(src, int8_path, _CalibReader(calib),
                    quant_format=QuantFormat.QDQ if fmt == "qdq" else QuantFormat.QOperator,
                    per_channel=True, reduce_range=reduce_range,
                    activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                    calibrate_method=CalibrationMethod.MinMax, nodes_to_exclude=list(exclude),
                    extra_options={"WeightSymmetric": True, "ActivationSymmetric": False},
                    **kw)
    return settings


# --------------------------------------------------------------------------- OpenVINO
def ov_compile(ov_model, threads):
    import openvino as ov
    core = ov.Core()
    cfg = {"INFERENCE_NUM_THREADS": threads, "NUM_STREAMS": 1, "PERFORMANCE_HINT": "LATENCY",
           "INFERENCE_PRECISION_HINT": "f32"}
    return core.compile_model(ov_model, "CPU", cfg)


def ov_quantize(onnx_path, calib, in_names, exclude):
    import logging

    import nncf
    import openvino as ov
    nncf.set_log_level(logging.WARNING)  # it lists every ignored node at INFO
    model = ov.convert_model(onnx_path)
    names = {op.get_friendly_name() for op in model.get_ops()}
    ignored = [n for n in exclude if n in names]
    scope = nncf.IgnoredScope(names=ignored, validate=False) if ignored else None
    ds = nncf.Dataset(calib, lambda s: tuple(s[n] for n in in_names))
    kw = {"ignored_scope": scope} if scope is not None else {}
    with contextlib.redirect_stdout(sys.stderr):  # its progress bars: keep stdout the table
        q = nncf.quantize(model, ds, subset_size=len(calib),
                          preset=nncf.QuantizationPreset.MIXED, **kw)
    settings = {
        "quantizer": "nncf.quantize (OpenVINO backend)", "nncf": nncf.__version__,
        "preset": "MIXED (weights symmetric per channel, activations asymmetric per tensor)",
        "subset_size": len(calib), "model_type": "default",
        "ignored_nodes": len(ignored), "ignored_requested": len(exclude),
    }
    return q, settings


# --------------------------------------------------------------------------- one part
def run_part(part, model, cfg, args, workdir, report):
    module, in_names, out_names = part_module(model, cfg, part)
    x = make_inputs(cfg, part, args.seed)
    calib = [make_inputs(cfg, part, args.seed + 1 + i) for i in range(args.calib)]
    pr = {"inputs": {n: list(v.shape) for n, v in x.items()}, "outputs": out_names, "rows": []}
    report["parts"][part] = pr

    log(f"[{part}] PyTorch reference forward")
    t0 = time.perf_counter()
    ref = torch_forward(module, x, in_names)
    pr["torch_forward_s"] = time.perf_counter() - t0
    with export_patches(model):
        patched = torch_forward(module, x, in_names)
    pr["patch_vs_torch"] = agreement(patched, ref, part)
    log(f"[{part}] PyTorch forward with the export patches vs without: "
        f"{fmt_agree(pr['patch_vs_torch'])}")

    path = os.path.join(workdir, f"{part}.fp32.onnx")
    log(f"[{part}] torch.onnx.export(dynamo=False, opset {OPSET}) -> {path}")
    try:
        dt, onnx_model, ops = export_onnx(module, model, x, in_names, out_names, path)
    except Exception as e:  # noqa: BLE001 - reported, the other parts go on
        pr["export"] = {"ok": False, "error": f"{type(e).__name__}: {e}"[:4000]}
        log(f"[{part}] export FAILED: {type(e).__name__}: {str(e)[:500]}")
        return
    exclude = geometry_nodes(onnx_model) if part == "network" else []
    pr["export"] = {"ok": True, "seconds": dt, "path": path, "nodes": len(onnx_model.graph.node),
                    "op_types": dict(sorted(ops.items())), "bytes": os.path.getsize(path),
                    "geometry_nodes_kept_float": len(exclude)}
    del onnx_model
    log(f"[{part}] exported in {dt:.1f} s: {pr['export']['nodes']} nodes, "
        f"{os.path.getsize(path) / 1e6:.1f} MB")

    def add_row(runtime, precision, fn, extra=None):
        row = {"runtime": runtime, "precision": precision}
        if extra:
            row.update(extra)
        try:
            outs = fn()
            row["agreement_vs_torch"] = agreement(outs, ref, part)
            times = time_calls(fn, args.warmup, args.runs)
            row.update(latency_stats(times))
            log(f"[{part}] {runtime} {precision}: median {row['median_ms']:.2f} ms, "
                f"vs torch {fmt_agree(row['agreement_vs_torch'])}")
        except Exception as e:  # noqa: BLE001
            row["error"] = f"{type(e).__name__}: {e}"[:4000]
            log(f"[{part}] {runtime} {precision} FAILED: {row['error'][:500]}")
            if args.verbose:
                traceback.print_exc()
        pr["rows"].append(row)
        return row

    if args.torch:
        tin = [torch.from_numpy(x[n]) for n in in_names]

        def run_torch():
            with torch.no_grad():
                out = module(*tin)
            return [o.numpy() for o in (out if isinstance(out, tuple) else (out,))]
        add_row("torch", "fp32", run_torch, {"version": torch.__version__})

    if "ort" in args.runtimes:
        import onnxruntime as ort
        for prec in args.precisions:
            extra = {"version": ort.__version__}
            try:
                if prec == "fp32":
                    p = path
                else:
                    p = os.path.join(workdir, f"{part}.int8.{args.ort_format}.onnx")
                    log(f"[{part}] ORT quantize_static ({args.ort_format.upper()}, "
                        f"{len(calib)} calibration samples)")
                    t0 = time.perf_counter()
                    extra["quantization"] = ort_quantize(path, p, calib, part == "network",
                                                         args.ort_format, args.ort_op_types,
                                                         args.ort_reduce_range)
                    extra["quantization"]["seconds"] = time.perf_counter() - t0
                sess = ort_session(p, args.threads)
            except Exception as e:  # noqa: BLE001
                pr["rows"].append({"runtime": "onnxruntime", "precision": prec,
                                   "error": f"{type(e).__name__}: {e}"[:4000], **extra})
                log(f"[{part}] onnxruntime {prec} FAILED: {type(e).__name__}: {str(e)[:500]}")
                continue
            add_row("onnxruntime", prec, lambda s=sess: s.run(out_names, x), extra)
            del sess

    if "ov" in args.runtimes:
        import openvino as ov
        for prec in args.precisions:
            extra = {"version": ov.__version__}
            try:
                if prec == "fp32":
                    ov_model = ov.convert_model(path)
                else:
                    log(f"[{part}] nncf.quantize ({len(calib)} calibration samples)")
                    t0 = time.perf_counter()
                    ov_model, q = ov_quantize(path, calib, in_names, exclude)
                    q["seconds"] = time.perf_counter() - t0
                    extra["quantization"] = q
                    if args.workdir:
                        # Kept for bench_interleaved.py (OpenVINO IR, weights compressed as given).
                        ov.save_model(ov_model, os.path.join(workdir, f"{part}.int8.ov.xml"))
                compiled = ov_compile(ov_model, args.threads)
                del ov_model
                req = compiled.create_infer_request()
                feed = [x[n] for n in in_names]
                outs_ports = [compiled.output(i) for i in range(len(out_names))]
            except Exception as e:  # noqa: BLE001
                pr["rows"].append({"runtime": "openvino", "precision": prec,
                                   "error": f"{type(e).__name__}: {e}"[:4000], **extra})
                log(f"[{part}] openvino {prec} FAILED: {type(e).__name__}: {str(e)[:500]}")
                continue

            def run_ov(req=req, feed=feed, ports=outs_ports):
                res = req.infer(feed)
                return [np.array(res[p]) for p in ports]
            add_row("openvino", prec, run_ov, extra)
            del req, compiled


# --------------------------------------------------------------------------- output
def fmt_agree(a):
    if not a:
        return "-"
    if "error" in a:
        return a["error"]
    s = f"nmax {a['nmax']:.2e}"
    if "max_rel" in a:
        s = f"max_rel {a['max_rel']:.2e}, mean_rel {a['mean_rel']:.2e}, " + s
    return s


def print_table(report, ctd):
    print(f"checkpoint {report['weights']}: preset {report['preset']} "
          f"{report['height']}x{report['width']}, {report['threads']} threads, "
          f"{report['runs']} runs after {report['warmup']} warm-up, machine {report['machine']}")
    if ctd:
        print(f"ctadepth bench ({ctd['path']}): kernels {ctd.get('kernels')}, "
              f"{ctd.get('threads')} threads, median {ctd['median_ms']:.2f} ms, "
              f"min {ctd['min_ms']:.2f} ms, p90 {ctd['p90_ms']:.2f} ms")
        if ctd.get("threads") != report["threads"]:
            print(f"WARNING: ctadepth ran with {ctd.get('threads')} threads, "
                  f"the peers with {report['threads']}")
    hdr = (f"{'part':<8} {'runtime':<12} {'prec':<5} {'min ms':>10} {'median ms':>10} "
           f"{'p90 ms':>10} {'med/ctd':>8} {'min/ctd':>8}  agreement vs PyTorch")
    print(hdr)
    print("-" * len(hdr))
    for part, pr in report["parts"].items():
        ex = pr.get("export", {})
        if not ex.get("ok", False):
            print(f"{part:<8} export failed: {ex.get('error', '?')[:300]}")
            continue
        for r in pr["rows"]:
            if "error" in r:
                print(f"{part:<8} {r['runtime']:<12} {r['precision']:<5} FAILED: "
                      f"{r['error'][:200]}")
                continue
            rm = rn = "-"
            if "ratio_median" in r:
                rm, rn = f"{r['ratio_median']:.2f}", f"{r['ratio_min']:.2f}"
            print(f"{part:<8} {r['runtime']:<12} {r['precision']:<5} {r['min_ms']:>10.2f} "
                  f"{r['median_ms']:>10.2f} {r['p90_ms']:>10.2f} {rm:>8} {rn:>8}  "
                  f"{fmt_agree(r.get('agreement_vs_torch'))}")
    if ctd and "network" in report["parts"]:
        print("med/ctd, min/ctd: peer / ctadepth of the whole-network median and min latency "
              "(> 1: ctadepth is faster)")


def cpu_model():
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.platform()


def cpu_has_vnni():
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    flags = line.split()
                    return "avx512_vnni" in flags or "avx_vnni" in flags
    except OSError:
        pass
    return False


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--weights", required=True)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--warmup", type=int, default=1, help="untimed calls before the runs")
    ap.add_argument("--parts", default="network,encoder",
                    help="comma list of network, encoder, mae (default network,encoder)")
    ap.add_argument("--runtimes", default="ort,ov", help="comma list of ort, ov")
    ap.add_argument("--precisions", default="fp32,int8", help="comma list of fp32, int8")
    ap.add_argument("--calib", type=int, default=4, help="calibration samples (default 4)")
    ap.add_argument("--ort-format", choices=["qdq", "qoperator"], default="qdq")
    ap.add_argument("--ort-op-types", default="all",
                    help="op types for ORT's quantizer: 'all' (its default list) or a comma list")
    ap.add_argument("--ort-reduce-range", choices=["auto", "on", "off"], default="auto",
                    help="7-bit weights, ORT's advice against U8S8 saturation on AVX2 / AVX-512 "
                         "without VNNI; auto (default): on unless the CPU has VNNI")
    ap.add_argument("--seed", type=int, default=0, help="synthetic frames of the timed input")
    ap.add_argument("--torch", action="store_true", help="also time the PyTorch eager forward")
    ap.add_argument("--ctadepth-json", default=None, help="JSON of `ctadepth bench --json F`")
    ap.add_argument("--json", default=None, help="write every number to this file")
    ap.add_argument("--workdir", default=None,
                    help="keep the ONNX files (and OpenVINO's int8 model, network.int8.ov.xml) here (default: temp)")
    ap.add_argument("--verbose", action="store_true")
    args = ap.parse_args(argv)
    args.parts = [p for p in args.parts.split(",") if p]
    args.runtimes = [r for r in args.runtimes.split(",") if r]
    args.precisions = [p for p in args.precisions.split(",") if p]
    args.ort_reduce_range = (args.ort_reduce_range == "on" or
                             (args.ort_reduce_range == "auto" and not cpu_has_vnni()))
    args.ort_op_types = (None if args.ort_op_types == "all"
                         else [t for t in args.ort_op_types.split(",") if t])
    for p in args.parts:
        if p not in ("network", "encoder", "mae"):
            ap.error(f"unknown part {p!r}")
    for r in args.runtimes:
        if r not in ("ort", "ov"):
            ap.error(f"unknown runtime {r!r}")
    for p in args.precisions:
        if p not in ("fp32", "int8"):
            ap.error(f"unknown precision {p!r}")
    if args.runs < 1 or args.threads < 1 or args.calib < 1:
        ap.error("--runs, --threads and --calib must be >= 1")

    ctd = None
    if args.ctadepth_json:
        with open(args.ctadepth_json) as f:
            ctd = json.load(f)
        for k in ("median_ms", "min_ms", "p90_ms"):
            if k not in ctd:
                raise SystemExit(f"{args.ctadepth_json}: no field {k!r}")
        ctd["path"] = args.ctadepth_json

    torch.set_num_threads(args.threads)
    model, cfg = load_checkpoint(args.weights)
    tmp = None
    if args.workdir:
        os.makedirs(args.workdir, exist_ok=True)
        workdir = args.workdir
    else:
        tmp = tempfile.TemporaryDirectory(prefix="bench_peers_")
        workdir = tmp.name

    versions = {"torch": torch.__version__, "python": platform.python_version()}
    for mod in ("onnx", "onnxruntime", "openvino", "nncf"):
        try:
            versions[mod] = __import__(mod).__version__
        except Exception:  # noqa: BLE001
            versions[mod] = None
    report = {
        "weights": args.weights, "preset": cfg.preset, "height": cfg.height, "width": cfg.width,
        "frame_order": [0] + cfg.all_offsets(), "threads": args.threads, "runs": args.runs,
        "warmup": args.warmup, "calib": args.calib, "seed": args.seed, "opset": OPSET,
        "cpu_has_vnni": cpu_has_vnni(),
        "machine": f"{cpu_model()}, {os.cpu_count()} logical CPUs, {platform.machine()}",
        "load_average": os.getloadavg() if hasattr(os, "getloadavg") else None,
        "versions": versions, "parts": {},
    }
    try:
        for part in args.parts:
            run_part(part, model, cfg, args, workdir, report)
            if model.training:
                raise RuntimeError("the model left eval mode")
    finally:
        if tmp is not None:
            tmp.cleanup()
    if ctd:
        report["ctadepth"] = {k: ctd.get(k) for k in ("path", "kernels", "threads", "min_ms",
                                                      "median_ms", "p90_ms", "model")}
        for r in report["parts"].get("network", {}).get("rows", []):
            if "median_ms" in r:
                r["ratio_median"] = r["median_ms"] / ctd["median_ms"]
                r["ratio_min"] = r["min_ms"] / ctd["min_ms"]
                r["ratio_p90"] = r["p90_ms"] / ctd["p90_ms"]
    report["load_average_end"] = os.getloadavg() if hasattr(os, "getloadavg") else None
    print_table(report, ctd)
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(report, f, indent=1, default=_json_default)
            f.write("\n")
        print(f"wrote {args.json}")


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, float) and math.isnan(o):
        return None
    return str(o)


if __name__ == "__main__":
    main()
