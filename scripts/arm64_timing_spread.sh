#!/usr/bin/env bash
# The data dependence of the engine's time (docs/timing.md), counted: instructions per inference
# of the tiny network (tests/fixtures/exact) on each Arm64 kernel path for a few input kinds,
# under qemu-aarch64 -cpu cortex-a76 with the TCG counting plugin (scripts/insn-count/). Exits
# non-zero when, on a path, max − min over the kinds exceeds SPREAD_LIMIT. Deterministic: the
# counts do not depend on the host (the guest gets an empty environment and equal-length
# arguments, so its stack starts at the same address for every kind).
#   scripts/arm64_timing_spread.sh [--kinds "K1 K2 ..."] [paths...]
#       default paths: neon dotprod; default kinds: fixture zeros noise:1
#       kinds: fixture zeros full noise:SEED dark reordered (runtime/examples/count_tiny.rs)
# Needs what .ci/arm64 installs. Writes target/arm64-timing/<path>-<kind>.json (with per-function
# counts in .func.json, to diff two kinds) and prints a table.
set -euo pipefail
cd "$(dirname "$0")/.."

# Instructions: the largest spread (max − min per inference over the input kinds) a path may
# show. Measured 1,430 on NEON and on dot product over all 7 kinds, 260 over the 3 default kinds
# (docs/timing.md, "Measured"), all of it in the two bounded sites listed there (libm sinf/cosf
# argument ranges, constant groups in group norm); the limit is 1,430 plus a margin of 570. Raise it
# only with a new measurement and an entry in docs/timing.md.
SPREAD_LIMIT=2000

kinds=(fixture zeros noise:1)
if [ "${1:-}" = --kinds ]; then
    read -r -a kinds <<< "$2"
    shift 2
fi
if [ $# -gt 0 ]; then paths=("$@"); else paths=(neon dotprod); fi
# shellcheck source=../.ci/arm64-env
source .ci/arm64-env cortex-a76
out=target/arm64-timing
mkdir -p "$out"
gcc -O2 -Wall -shared -fPIC -o "$out/insn_count.so" scripts/insn-count/insn_count.c
/usr/bin/cargo build --release -q --target aarch64-unknown-linux-gnu -p ctadepth-runtime --features std \
    --example count_tiny
bin=$CARGO_TARGET_DIR/aarch64-unknown-linux-gnu/release/examples/count_tiny
qemu=$(command -v qemu-aarch64)
status=0
echo "| path | input | instructions / inference | inverse depth (FNV-1a) |"
echo "|---|---|---:|---|"
for p in "${paths[@]}"; do
    counts=()
    for k in "${kinds[@]}"; do
        n=$p-${k//:/}
        # 0 runs and 1 run: the difference is one inference (blob checks, frame making cancel).
        # The two emulations run side by side (counts do not depend on the host's scheduling).
        pids=()
        for runs in 0 1; do
            env -i "$qemu" -cpu cortex-a76 -L /usr/aarch64-linux-gnu \
                -plugin "$out/insn_count.so,out=$out/$n-$runs.counts" \
                "$bin" "$p" "$runs" "$(printf '%-16s' "$k")" > "$out/$n-$runs.log" &
            pids+=($!)
        done
        for pid in "${pids[@]}"; do wait "$pid"; done
        anchor=$(awk '/^anchor/ {print $2}' "$out/$n-1.log")
        python3 scripts/insn-count/attribute.py "$bin" "$anchor" "$out/$n-0.counts" "$out/$n-1.counts" 0 "$p" \
            "$out/$n.func.json" > "$out/$n.json"
        c=$(python3 -c 'import json, sys; print(json.load(open(sys.argv[1]))["instructions"])' "$out/$n.json")
        counts+=("$c")
        echo "| $p | $k | $c | $(grep -o 'inverse_depth [0-9a-f]*' "$out/$n-1.log" | cut -d' ' -f2) |"
    done
    read -r min max < <(printf '%s\n' "${counts[@]}" | sort -n | awk 'NR == 1 {lo = $1} {hi = $1} END {print lo, hi}')
    spread=$((max - min))
    if [ "$spread" -gt "$SPREAD_LIMIT" ]; then
        echo "FAIL $p: spread $spread instructions (min $min, max $max) over ${kinds[*]} exceeds SPREAD_LIMIT $SPREAD_LIMIT"
        echo "     diff two kinds' $out/$p-<kind>.func.json to see which functions changed (docs/timing.md)"
        status=1
    else
        echo "ok $p: spread $spread instructions (min $min, max $max) over ${kinds[*]}, limit $SPREAD_LIMIT"
    fi
done
exit $status
