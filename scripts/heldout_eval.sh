#!/usr/bin/env bash
# The issue-12 measurement of a checkpoint on freshly rendered held-out sets: for every seed,
# renders 6 test sequences x 20 frames at the checkpoint's size (unless DATA_ROOT/held<seed>
# already holds them), runs `ctadepth eval --ablations` with the float network and the int8 blob
# side by side (DRO protocol), and prints AbsRel (whole image / static / moving objects) of the
# rows the targets compare, with the gains the targets ask for.
#
#   scripts/heldout_eval.sh OUT_DIR WEIGHTS SEED [SEED ...]
#
# DATA_ROOT (default /tmp/ctadepth-heldout) holds the rendered sets; OUT_DIR gets <seed>.json
# (every number of each report) and the blob `model.ctd`, converted with CALIB (default
# `--calib-synthetic 8`, as the README converts; e.g. CALIB="--calib DATA --calib-count 32").
# Use seeds no training run and no model choice has used (models/README.md lists them).
# FIRST_REF=N evaluates only the test references from frame N on (splits/from<N>.txt), so that
# models with different offsets (a causal one reading frame -3, say) see the same references.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ $# -lt 3 ]; then
    echo "usage: $0 OUT_DIR WEIGHTS SEED [SEED ...]" >&2
    exit 2
fi
OUT=$1
WEIGHTS=$2
shift 2
DATA_ROOT=${DATA_ROOT:-/tmp/ctadepth-heldout}
mkdir -p "$OUT" "$DATA_ROOT"
cargo build --release -q -p ctadepth -p ctadepth-sim
BIN=target/release/ctadepth
SIM=target/release/ctadepth-sim
SIZE=$(python3 -c '
import json, struct, sys
with open(sys.argv[1], "rb") as f:
    n = struct.unpack("<Q", f.read(8))[0]
    meta = json.loads(f.read(n))["__metadata__"]
cfg = json.loads(meta["ctadepth.config"])
print("%dx%d" % (cfg["height"], cfg["width"]))' "$WEIGHTS")
# shellcheck disable=SC2086 # CALIB is a list of flags
"$BIN" convert --weights "$WEIGHTS" ${CALIB:---calib-synthetic 8} --out "$OUT/model.ctd" >/dev/null
for seed in "$@"; do
    data="$DATA_ROOT/held$seed-$SIZE"
    if [ ! -f "$data/dataset.json" ]; then
        "$SIM" dataset --out "$data" --sequences 6 --test-sequences 6 --val-sequences 0 \
            --frames 20 --size "$SIZE" --seed "$seed" >/dev/null
    fi
    split=test
    if [ -n "${FIRST_REF:-}" ]; then
        split=$data/splits/from$FIRST_REF.txt
        awk -v n="$FIRST_REF" '$2 >= n' "$data/splits/test.txt" > "$split"
    fi
    "$BIN" eval --weights "$WEIGHTS" --model "$OUT/model.ctd" --data "$data" --split "$split" \
        --ablations --json "$OUT/$seed.json" >/dev/null
done
python3 - "$OUT" "$@" <<'EOF'
import json, sys
out, seeds = sys.argv[1], sys.argv[2:]
rows = ["init", "iter0+mask", "iter4+mask", "iter8+mask", "final", "final-cta-off",
        "final-lge-off", "final-int8"]
regions = ["all", "static", "dynamic"]
reports = {s: json.load(open(f"{out}/{s}.json")) for s in seeds}
def ar(s, row, region):
    return reports[s]["results"][row][region]["metrics"]["abs_rel"]
print("| row | " + " | ".join(f"{s} {r}" for s in seeds for r in regions) + " |")
print("|---|" + "---:|" * (len(seeds) * len(regions)))
for row in rows:
    print(f"| {row} | " + " | ".join(f"{ar(s, row, r):.4f}" for s in seeds for r in regions) + " |")
print()
print("| gain (relative AbsRel) | " + " | ".join(f"{s} {r}" for s in seeds for r in regions) + " |")
print("|---|" + "---:|" * (len(seeds) * len(regions)))
for name, a, b in [("final vs init (>= 10 %)", "init", "final"),
                   ("final vs iter0+mask (>= 5 %)", "iter0+mask", "final")]:
    print(f"| {name} | " + " | ".join(
        f"{100 * (1 - ar(s, b, r) / ar(s, a, r)):+.1f} %" for s in seeds for r in regions) + " |")
print("| int8 vs float final (within 1 %) | " + " | ".join(
    f"{100 * (ar(s, 'final-int8', r) / ar(s, 'final', r) - 1):+.2f} %" for s in seeds
    for r in regions) + " |")
EOF
