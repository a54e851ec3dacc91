#!/usr/bin/env bash
# Reproduces the tables of docs/performance.md on this machine: `ctadepth bench` on the tiny and
# paper presets for each kernel path and thread count, then (when PY points at a Python with
# torch, onnxruntime, openvino and nncf) the peers through reference/bench_peers.py with the
# ctadepth JSON of the same run, so each ratio comes from one run on one machine.
#
#   PY=~/ctadepth-venv/bin/python scripts/performance.sh [OUT_DIR]
#
# Run it on an idle machine (no build, no training): the machine has 2 cores and every number is
# a median of several runs. The paper checkpoint is random (reference/export.py, seed 1); making
# it needs torch too. Without PY only the tiny rows and (if $PAPER exists) the paper rows run.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-/tmp/ctadepth-perf}
mkdir -p "$OUT"
PAPER=${PAPER:-$OUT/paper.safetensors}
RUNS=${RUNS:-10}
PAPER_RUNS=${PAPER_RUNS:-5}

cargo build --release
BIN=target/release/ctadepth

$BIN convert --weights models/tiny-causal-sim.safetensors --calib-synthetic 8 --out "$OUT/tiny.ctd" >/dev/null
if [ ! -f "$PAPER" ] && [ -n "${PY:-}" ]; then
    "$PY" reference/export.py --preset paper --seed 1 --out "$PAPER"
fi
if [ -f "$PAPER" ] && [ ! -f "$OUT/paper.ctd" ]; then
    $BIN convert --weights "$PAPER" --calib-synthetic 1 --out "$OUT/paper.ctd" >/dev/null
fi

# The x86 SIMD paths this CPU runs: AVX2 always, AVX-512 VNNI where the CPU has it (`auto`
# picks the last; the peers are compared with that one).
paths=(avx2)
if grep -qw avx512_vnni /proc/cpuinfo && grep -qw avx512vl /proc/cpuinfo && grep -qw avx512bw /proc/cpuinfo; then
    paths+=(avx512)
fi
FAST=${paths[-1]}

for k in reference "${paths[@]}"; do
    for t in 1 2; do
        $BIN bench --model "$OUT/tiny.ctd" --kernels "$k" --threads "$t" --runs "$RUNS" \
            --json "$OUT/tiny-$k-$t.json" | tee "$OUT/tiny-$k-$t.txt" | head -2
    done
done
if [ -f "$OUT/paper.ctd" ]; then
    for k in "${paths[@]}"; do
        for t in 1 2; do
            $BIN bench --model "$OUT/paper.ctd" --kernels "$k" --threads "$t" --runs "$PAPER_RUNS" \
                --json "$OUT/paper-$k-$t.json" | tee "$OUT/paper-$k-$t.txt" | head -2
        done
    done
    if [ -n "${PAPER_REFERENCE:-}" ]; then # minutes per run: opt in
        $BIN bench --model "$OUT/paper.ctd" --kernels reference --threads 2 --runs 1 \
            --json "$OUT/paper-reference-2.json" | tee "$OUT/paper-reference-2.txt" | head -2
    fi
fi

if [ -n "${PY:-}" ]; then
    "$PY" reference/bench_peers.py --weights models/tiny-causal-sim.safetensors --threads 2 --runs "$RUNS" \
        --ctadepth-json "$OUT/tiny-$FAST-2.json" --json "$OUT/peers-tiny.json" | tee "$OUT/peers-tiny.txt"
    if [ -f "$OUT/paper.ctd" ]; then
        "$PY" reference/bench_peers.py --weights "$PAPER" --threads 2 --runs "$PAPER_RUNS" \
            --ctadepth-json "$OUT/paper-$FAST-2.json" --json "$OUT/peers-paper.json" | tee "$OUT/peers-paper.txt"
    fi
fi
echo "results in $OUT"
