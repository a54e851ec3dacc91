#!/usr/bin/env bash
# The fault-injection campaign (docs/safety.md, section 3.5): single-bit flips of the blob after
# parse (header and meta, program bytes, data items) and of the arena after a random op of a
# run, on the bundled tiny network, with the arena, the outputs and the blob between guard pages.
# Fails on a panic, a write outside those buffers, a blob flip the scrub misses or a program
# flip that runs. Prints the counts per kind of flip.
#
#   bash scripts/fault_injection.sh                 # 2000 flips of each kind, the fastest path
#   RUNS=200 PATHS="reference avx2" bash scripts/fault_injection.sh
#   ARM64=1 RUNS=300 bash scripts/fault_injection.sh  # also NEON and dot product under
#                                                     # qemu-aarch64 (needs what .ci/arm64 installs)
set -euo pipefail
cd "$(dirname "$0")/.."
runs=${RUNS:-2000}
paths=${PATHS:-auto}
for p in $paths; do
    echo "-- x86-64, path $p, $runs flips of each kind"
    CTADEPTH_FAULT_RUNS=$runs CTADEPTH_FAULT_PATH=$p cargo test --release -q -p ctadepth-runtime \
        --features std --test fault_injection -- --ignored --nocapture campaign_on_one_path 2>&1 |
        grep -E '^(path|blob flip|arena flip|test result|thread)'
done
if [ "${ARM64:-0}" = 1 ]; then
    # shellcheck source=../.ci/arm64-env
    source .ci/arm64-env cortex-a76
    /usr/bin/cargo test --release --target aarch64-unknown-linux-gnu -p ctadepth-runtime --features std \
        --test fault_injection --no-run -q
    for p in neon dotprod; do
        echo "-- qemu-aarch64 cortex-a76, path $p, $runs flips of each kind"
        CTADEPTH_FAULT_RUNS=$runs CTADEPTH_FAULT_PATH=$p \
            CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_RUNNER="qemu-aarch64 -cpu cortex-a76 -L /usr/aarch64-linux-gnu" \
            /usr/bin/cargo test --release --target aarch64-unknown-linux-gnu -q -p ctadepth-runtime --features std \
            --test fault_injection -- --ignored --nocapture campaign_on_one_path 2>&1 |
            grep -E '^(path|blob flip|arena flip|test result|thread)'
    done
fi
