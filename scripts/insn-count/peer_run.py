"""Runs an ONNX model RUNS times on one thread in ONNX Runtime: the guest side of
scripts/arm64_peer_count.sh, run by the arm64 CPython under qemu-aarch64 and counted there.

usage: peer_run.py MODEL INPUT_NPZ RUNS

The session options are bench_peers.ort_session's with one thread (that module imports torch,
which the guest does not have). Prints a checksum of the depth so that runs can be compared.
"""
import os
import sys

os.environ["OMP_NUM_THREADS"] = "1"

import numpy as np  # noqa: E402
import onnxruntime as ort  # noqa: E402


def main():
    model, inputs, runs = sys.argv[1], sys.argv[2], int(sys.argv[3])
    # The 1.32 wheel otherwise starts a telemetry thread, whose instructions would be counted too.
    ort.disable_telemetry_events()
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.log_severity_level = 3
    sess = ort.InferenceSession(model, so, providers=["CPUExecutionProvider"])
    feed = dict(np.load(inputs))
    for _ in range(runs):
        (depth,) = sess.run(["depth"], feed)
    print(f"ort {ort.__version__} runs {runs} depth_sum {float(np.asarray(depth, np.float64).sum()):.6e}")


if __name__ == "__main__":
    main()
