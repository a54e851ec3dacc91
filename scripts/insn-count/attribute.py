#!/usr/bin/env python3
"""Instructions of one inference, by kernel family, from two insn_count.so runs.

usage: attribute.py BINARY ANCHOR_HEX COUNTS_1RUN COUNTS_2RUNS CONV_MACS PATH [FUNCTIONS_JSON]

The two count files are from `count_tiny PATH 1` and `count_tiny PATH 2`; their difference is one
inference (blob checks, frame loading and process start cancel). Each translation block is
attributed to the function symbol containing its start address (`nm -C` of BINARY, shifted by the
anchor's run-time address), then functions are grouped by what they compute. Prints one JSON line;
with FUNCTIONS_JSON, also writes every function's instructions of one inference there (to diff
two inputs' counts function by function, scripts/arm64_timing_spread.sh).
"""
import bisect
import json
import re
import subprocess
import sys
from collections import defaultdict

FAMILIES = [
    ("conv", re.compile(r"conv2d|aarch64::conv|x86::conv|conv_dotprod|im2col|microkernel|micro_kernel")),
    ("attention", re.compile(r"attention|softmax")),
    ("gru_elementwise", re.compile(r"elementwise|gru|q15|add_s8|add_s16|lut|requant|concat|slice")),
    ("norm_warp", re.compile(r"norm|warp|squared_diff|resize|pixel_shuffle|convex")),
    ("memcpy", re.compile(r"memcpy|memmove|memset")),
]


def symbols(binary):
    out = subprocess.run(
        ["aarch64-linux-gnu-nm", "-C", "--defined-only", "-n", binary], check=True, capture_output=True, text=True
    ).stdout
    addrs, names = [], []
    for line in out.splitlines():
        parts = line.split(" ", 2)
        if len(parts) == 3 and parts[1] in "tTwW":
            addrs.append(int(parts[0], 16))
            names.append(parts[2])
    return addrs, names


def per_function(path, shift, addrs, names):
    counts = defaultdict(int)
    for line in open(path):
        vaddr, insns, execs = line.split()
        a = int(vaddr, 16) - shift
        i = bisect.bisect_right(addrs, a) - 1
        name = names[i] if i >= 0 else "?"
        counts[name] += int(insns) * int(execs)
    return counts


def family(name):
    for fam, rx in FAMILIES:
        if rx.search(name):
            return fam
    return "other"


def main():
    binary, anchor, one, two, conv_macs, path = sys.argv[1:7]
    addrs, names = symbols(binary)
    anchor_nm = addrs[[i for i, n in enumerate(names) if n == "ctadepth_count_anchor"][0]]
    shift = int(anchor, 16) - anchor_nm
    c1 = per_function(one, shift, addrs, names)
    c2 = per_function(two, shift, addrs, names)
    fams = defaultdict(int)
    top = []
    for name in set(c1) | set(c2):
        d = c2.get(name, 0) - c1.get(name, 0)
        fams[family(name)] += d
        top.append((d, name))
    total = sum(fams.values())
    if len(sys.argv) > 7:
        with open(sys.argv[7], "w") as f:
            json.dump({n: d for d, n in sorted(top, reverse=True) if d}, f, indent=0)
    top.sort(reverse=True)
    result = {
        "path": path,
        "instructions": total,
        "families": {k: v for k, v in sorted(fams.items(), key=lambda kv: -kv[1])},
        "conv_share": fams["conv"] / total if total else 0.0,
        "conv_macs": int(conv_macs),
        "conv_macs_per_instruction": int(conv_macs) / fams["conv"] if fams["conv"] else 0.0,
        "top_functions": [[d, n[:120]] for d, n in top[:8]],
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
