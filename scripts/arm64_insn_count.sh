#!/usr/bin/env bash
# Instructions executed per inference of the tiny network (tests/fixtures/exact) on each Arm64
# kernel path, counted under qemu-aarch64 -cpu cortex-a76 by a TCG plugin
# (scripts/insn-count/insn_count.c), with the conv GEMM's share and MACs per conv instruction.
# Deterministic (emulated time means nothing; instruction counts do not depend on the host).
# Needs what .ci/arm64 installs. Writes target/arm64-insn/<path>.json and prints a table.
#   scripts/arm64_insn_count.sh [paths...]     default: reference neon dotprod
set -euo pipefail
cd "$(dirname "$0")/.."
if [ $# -gt 0 ]; then paths=("$@"); else paths=(reference neon dotprod); fi
# shellcheck source=../.ci/arm64-env
source .ci/arm64-env cortex-a76
out=target/arm64-insn
mkdir -p "$out"
gcc -O2 -Wall -shared -fPIC -o "$out/insn_count.so" scripts/insn-count/insn_count.c
/usr/bin/cargo build --release -q --target aarch64-unknown-linux-gnu -p ctadepth-runtime --features std \
    --example count_tiny
bin=$CARGO_TARGET_DIR/aarch64-unknown-linux-gnu/release/examples/count_tiny
for p in "${paths[@]}"; do
    for runs in 1 2; do
        qemu-aarch64 -cpu cortex-a76 -L /usr/aarch64-linux-gnu \
            -plugin "$out/insn_count.so,out=$out/$p-$runs.counts" "$bin" "$p" "$runs" > "$out/$p-$runs.log"
    done
    anchor=$(awk '/^anchor/ {print $2}' "$out/$p-2.log")
    macs=$(awk '/^conv_macs/ {print $2}' "$out/$p-2.log")
    python3 scripts/insn-count/attribute.py "$bin" "$anchor" "$out/$p-1.counts" "$out/$p-2.counts" "$macs" "$p" \
        > "$out/$p.json"
    grep -h '^path' "$out/$p-2.log"
done
python3 - "$out" "${paths[@]}" <<'PY'
import json, sys
out, paths = sys.argv[1], sys.argv[2:]
rows = [json.load(open(f"{out}/{p}.json")) for p in paths]
base = rows[0]["instructions"]
print("| path | instructions / inference | vs first | conv GEMM share | conv MACs / instruction |")
print("|---|---:|---:|---:|---:|")
for r in rows:
    print(f"| {r['path']} | {r['instructions'] / 1e9:.3f} G | {base / r['instructions']:.2f}x | "
          f"{100 * r['conv_share']:.1f} % | {r['conv_macs_per_instruction']:.2f} |")
for r in rows:
    fams = ", ".join(f"{k} {v / 1e6:.1f} M" for k, v in r["families"].items())
    print(f"{r['path']}: {fams}")
PY
