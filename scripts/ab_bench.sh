#!/usr/bin/env bash
# Same-run A/B of two ctadepth binaries on one blob: the binaries alternate, round by round, for
# every (kernel path, threads) pair, so that the host's drift (this guest's neighbours move it by
# tens of percent from minute to minute) falls on both alike. Prints a markdown row per pair:
# each binary's median per round, the median of those, their ratio, the streamed frame medians.
#   scripts/ab_bench.sh OLD_BINARY NEW_BINARY BLOB [ROUNDS] [PATHS] [THREADS]
#   e.g. scripts/ab_bench.sh /tmp/ctadepth-base target/release/ctadepth tiny.ctd 5 "avx512 avx2" "1 2"
set -euo pipefail
old=$1 new=$2 blob=$3 rounds=${4:-5} paths=${5:-auto} threads=${6:-"1 2"}
out=$(mktemp -d)
for r in $(seq "$rounds"); do
    for k in $paths; do for t in $threads; do for b in old new; do
        bin=$old; [ "$b" = new ] && bin=$new
        "$bin" bench --model "$blob" --kernels "$k" --threads "$t" --runs 20 --json "$out/$b-$k-$t-$r.json" >/dev/null
    done; done; done
done
python3 - "$out" "$rounds" "$paths" "$threads" <<'PY'
import json, statistics as st, sys
out, rounds, paths, threads = sys.argv[1], int(sys.argv[2]), sys.argv[3].split(), sys.argv[4].split()
print("| path | threads | old medians (ms) | old | new medians (ms) | new | speed-up | streamed frame old -> new |")
print("|---|---:|---|---:|---|---:|---:|---|")
for k in paths:
    for t in threads:
        runs = {b: [json.load(open(f"{out}/{b}-{k}-{t}-{r}.json")) for r in range(1, rounds + 1)] for b in ("old", "new")}
        med = {b: [d["median_ms"] for d in runs[b]] for b in runs}
        sf = {b: st.median(d["stream"]["median_frame_ms"] for d in runs[b]) if runs[b][0].get("stream") else float("nan") for b in runs}
        o, n = st.median(med["old"]), st.median(med["new"])
        print(f"| {k} | {t} | {', '.join(f'{x:.2f}' for x in med['old'])} | {o:.2f} | "
              f"{', '.join(f'{x:.2f}' for x in med['new'])} | {n:.2f} | {o / n:.2f}x | {sf['old']:.2f} -> {sf['new']:.2f} |")
PY
rm -rf "$out"
