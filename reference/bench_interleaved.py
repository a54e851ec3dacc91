"""A peer (OpenVINO, the fastest on the tiny network, or ONNX Runtime) and ctadepth, interleaved
round by round.

`bench_peers.py` times each runtime once after minutes of export and quantization; on a host
whose speed moves by tens of percent from one minute to the next (this project's guest), its
ratio to a ctadepth median taken before can be off. This script times both within each round:
20 OpenVINO inferences (the model compiled once), then `ctadepth bench --runs 20`, ROUNDS times,
and prints each round's medians and ratio.

    python reference/bench_interleaved.py --onnx WORKDIR/network.fp32.onnx --blob tiny.ctd
        [--ctadepth target/release/ctadepth] [--kernels auto] [--threads 2] [--rounds 5]

The ONNX file is `bench_peers.py --parts network --runtimes ov --precisions fp32 --workdir
WORKDIR`'s export; the inputs are random (the latency does not depend on them).
"""
import argparse
import json
import os
import statistics as st
import subprocess
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_peers import ort_session, ov_compile  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--onnx", required=True,
                    help="network.fp32.onnx, network.int8.ov.xml or network.int8.qdq.onnx from bench_peers.py --workdir")
    ap.add_argument("--blob", required=True, help="the ctadepth blob of the same checkpoint")
    ap.add_argument("--ctadepth", default="target/release/ctadepth", help="the ctadepth binary")
    ap.add_argument("--kernels", default="auto", help="ctadepth --kernels")
    ap.add_argument("--threads", type=int, default=2, help="threads of both")
    ap.add_argument("--rounds", type=int, default=5, help="interleaved rounds")
    ap.add_argument("--runs", type=int, default=20, help="inferences per round, of each")
    ap.add_argument("--runtime", choices=["ov", "ort"], default="ov",
                    help="the peer: OpenVINO (the model as given) or ONNX Runtime")
    args = ap.parse_args()

    if args.runtime == "ov":
        import openvino as ov
        # An OpenVINO IR (bench_peers.py's int8 model) is read; an ONNX file converted as there.
        model = ov.Core().read_model(args.onnx) if args.onnx.endswith(".xml") else ov.convert_model(args.onnx)
        comp = ov_compile(model, args.threads)
        req = comp.create_infer_request()
        feed = [np.random.rand(*[d.get_length() for d in i.get_partial_shape()]).astype(np.float32)
                for i in comp.inputs]
        infer = lambda: req.infer(feed)  # noqa: E731
        label = "OpenVINO"
    else:
        sess = ort_session(args.onnx, args.threads)
        feed = {i.name: np.random.rand(*i.shape).astype(np.float32) for i in sess.get_inputs()}
        infer = lambda: sess.run(None, feed)  # noqa: E731
        label = "ONNX Runtime"
    for _ in range(3):
        infer()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            t = []
            for _ in range(args.runs):
                t0 = time.perf_counter()
                infer()
                t.append((time.perf_counter() - t0) * 1e3)
            path = os.path.join(tmp, f"r{r}.json")
            subprocess.run([args.ctadepth, "bench", "--model", args.blob, "--kernels", args.kernels,
                            "--threads", str(args.threads), "--runs", str(args.runs), "--json", path],
                           check=True, capture_output=True)
            ctd = json.load(open(path))["median_ms"]
            rows.append((st.median(t), ctd))
            print(f"round {r + 1}: {label} median {rows[-1][0]:.2f} ms, ctadepth median "
                  f"{ctd:.2f} ms, ratio {rows[-1][0] / ctd:.2f}", flush=True)
    peer_m, ctd_m = st.median(r[0] for r in rows), st.median(r[1] for r in rows)
    print(f"median of rounds: {label} {peer_m:.2f} ms, ctadepth {ctd_m:.2f} ms, ratio {peer_m / ctd_m:.2f}")


if __name__ == "__main__":
    main()
