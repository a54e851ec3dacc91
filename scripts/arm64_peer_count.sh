#!/usr/bin/env bash
# Instructions per inference of a peer, ONNX Runtime's aarch64 build (fp32 and int8 QDQ U8S8
# per-channel, as reference/bench_peers.py quantizes), on the network that
# scripts/arm64_insn_count.sh counts for ctadepth (models/tiny-sim.safetensors, 96x288), one
# thread, under qemu-aarch64 -cpu cortex-a72 and cortex-a76, with the same TCG counter plugin
# (scripts/insn-count/insn_count.c). The recipe is shared/spec/targets.md, "ONNX Runtime on
# emulated Arm64". Prints a markdown table with the ratio to ctadepth's own count.
#
# A manual script, not run by CI: it downloads Debian arm64 packages and PyPI wheels, needs the
# host venv with torch for the ONNX export and what .ci/arm64 installs for ctadepth's count, and
# takes ~1 hour of emulation on a 2-core host. Everything is cached under target/arm64-peers/
# (git-ignored): a re-run is offline and counts only what is missing (delete models/ there to
# export again after a change of peer_models.py).
#
#   scripts/arm64_peer_count.sh
#   env: PY         host python with torch (default ~/ctadepth-venv/bin/python)
#        REPEATS    processes per (1 run, 5 runs) pair and configuration (default 3)
#        CPUS       qemu -cpu models (default "cortex-a72 cortex-a76")
#        CTADEPTH   "skip" to reuse target/arm64-insn/{neon,dotprod}.json instead of recounting
#        RECOUNT    1 to count again what target/arm64-peers/counts already has
#
# Changes no system state: no dpkg --add-architecture, no apt-get install; apt runs with its own
# configuration, lists and cache under target/arm64-peers/apt, and the packages are only unpacked.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-$HOME/ctadepth-venv/bin/python}
REPEATS=${REPEATS:-3}
read -r -a cpus <<< "${CPUS:-cortex-a72 cortex-a76}"
ORT_VERSION=1.32.0
# The ctadepth count and the peers' must be one network.
WEIGHTS=models/tiny-sim.safetensors
base=$PWD/target/arm64-peers
mkdir -p "$base"
for tool in qemu-aarch64 gcc aarch64-linux-gnu-gcc apt-get dpkg-deb; do
    command -v "$tool" > /dev/null || { echo "missing host tool: $tool" >&2; exit 1; }
done

# --- host side: ONNX Runtime and onnx for the export and the quantizer, private to this script
# (the project's venv has torch but not these; installing into it would change it for everyone).
hostsite=$base/host-site
if [ ! -e "$hostsite/.done" ]; then
    rm -rf "$hostsite"
    # --no-deps: numpy, sympy, packaging come from the venv; these are the rest.
    nice -n 10 "$PY" -m pip install -q --target "$hostsite" --no-deps "onnxruntime==$ORT_VERSION" onnx \
        protobuf ml_dtypes flatbuffers
    touch "$hostsite/.done"
fi

# --- the models and the input, exported on x86 (torch is not in the arm64 root).
models=$base/models
if [ ! -e "$models/models.json" ] || [ "$WEIGHTS" -nt "$models/models.json" ]; then
    PYTHONPATH=$hostsite nice -n 10 "$PY" scripts/insn-count/peer_models.py "$WEIGHTS" "$models"
fi

# --- the arm64 CPython: Debian 12 packages, fetched with a private apt configuration.
apt=$base/apt
if [ ! -e "$apt/lists/.done" ]; then
    mkdir -p "$apt/lists/partial" "$apt/cache/archives/partial" "$apt/etc/sources.list.d" \
        "$apt/etc/preferences.d" "$apt/etc/apt.conf.d"
    : > "$apt/status" # no installed packages: apt resolves nothing against the host's
    keyring=/usr/share/keyrings/debian-archive-keyring.gpg
    {
        echo "deb [arch=arm64 signed-by=$keyring] http://deb.debian.org/debian bookworm main"
        echo "deb [arch=arm64 signed-by=$keyring] http://deb.debian.org/debian bookworm-updates main"
        echo "deb [arch=arm64 signed-by=$keyring] http://deb.debian.org/debian-security bookworm-security main"
    } > "$apt/etc/sources.list"
    # Every Dir:: apt reads or writes, so that neither the host's sources nor its dpkg state and
    # lists are used or touched; arm64 only, so no foreign architecture is needed. The sandbox user
# _apt could not write into target/ (a root-owned checkout).
    cat > "$apt/apt.conf" <<EOF
APT::Architecture "arm64";
APT::Architectures { "arm64"; };
Dir::Etc::SourceList "$apt/etc/sources.list";
Dir::Etc::SourceParts "$apt/etc/sources.list.d";
Dir::Etc::Preferences "$apt/etc/preferences";
Dir::Etc::PreferencesParts "$apt/etc/preferences.d";
Dir::Etc::Parts "$apt/etc/apt.conf.d";
Dir::State "$apt";
Dir::State::Lists "$apt/lists";
Dir::State::status "$apt/status";
Dir::Cache "$apt/cache";
APT::Sandbox::User "root";
EOF
    APT_CONFIG=$apt/apt.conf nice -n 10 apt-get -q update > /dev/null
    touch "$apt/lists/.done"
fi
debs=$base/debs
if [ ! -e "$debs/.done" ]; then
    mkdir -p "$debs"
    # The interpreter, its standard library and their library closure (apt-cache depends
    # --recurse), less what only package scripts use (dpkg, perl, tar, install-info, mime tables).
    pkgs=$(APT_CONFIG=$apt/apt.conf apt-cache depends --recurse --no-recommends --no-suggests \
        --no-conflicts --no-breaks --no-replaces --no-enhances \
        python3.11-minimal libpython3.11-stdlib libstdc++6 |
        grep -v '^[ <]' | sort -u |
        grep -v -E '^(dpkg|perl|perl-base|perl-modules-.*|libperl.*|tar|install-info|mailcap|mime-support)$')
    # shellcheck disable=SC2086 # one word per package
    (cd "$debs" && APT_CONFIG=$apt/apt.conf nice -n 10 apt-get -q download $pkgs > /dev/null)
    touch "$debs/.done"
fi
wheels=$base/wheels
platforms=(--platform manylinux2014_aarch64 --platform manylinux_2_28_aarch64)
if [ ! -e "$wheels/.done" ]; then
    # pip matches --platform tags exactly: the 1.32 and numpy wheels are manylinux_2_27/2_28 (Debian
    # 12 has glibc 2.36), their pure and abi3 dependencies manylinux2014 or none.
    nice -n 10 "$PY" -m pip download -q -d "$wheels" "${platforms[@]}" --only-binary=:all: \
        --python-version 3.11 --implementation cp "onnxruntime==$ORT_VERSION" numpy
    touch "$wheels/.done"
fi
site=$base/site-aarch64
if [ ! -e "$site/.done" ]; then
    rm -rf "$site"
    # Offline from the cache, for the guest's platform, into a folder the guest gets as PYTHONPATH.
    nice -n 10 "$PY" -m pip install -q --no-index --find-links "$wheels" --target "$site" \
        "${platforms[@]}" --only-binary=:all: --python-version 3.11 --implementation cp \
        "onnxruntime==$ORT_VERSION" numpy
    touch "$site/.done"
fi
rootfs=$base/root
if [ ! -e "$rootfs/.done" ]; then
    rm -rf "$rootfs"
    mkdir -p "$rootfs"
    for d in "$debs"/*.deb; do dpkg-deb -x "$d" "$rootfs"; done
    touch "$rootfs/.done"
fi

# --- one root per CPU (hard links of the common one) with that CPU's /proc/cpuinfo: qemu-user
# maps the guest's open("/proc/cpuinfo") to ROOT/proc/cpuinfo when that file exists; without it the
# guest reads the host's x86 file and `import onnxruntime` segfaults in its CPU detection.
aarch64-linux-gnu-gcc -O2 -Wall -static -o "$base/cpuinfo" scripts/insn-count/cpuinfo.c
gcc -O2 -Wall -shared -fPIC -o "$base/insn_count.so" scripts/insn-count/insn_count.c
for cpu in "${cpus[@]}"; do
    r=$base/root-$cpu
    if [ ! -e "$r/.done" ]; then
        rm -rf "$r"
        cp -al "$rootfs" "$r"
        rm -f "$r/.done"
        mkdir -p "$r/proc"
        qemu-aarch64 -cpu "$cpu" "$base/cpuinfo" > "$r/proc/cpuinfo"
        touch "$r/.done"
    fi
done

# --- the counts. PYTHONHASHSEED fixed and the bytecode compiled by an uncounted first run in each
# root, so that the counted processes differ only in what the allocator and threads do (~0.3 %).
counts=$base/counts
mkdir -p "$counts"
guest() { # cpu, plugin output or "", model, runs
    local cpu=$1 out=$2 model=$3 runs=$4 plugin=()
    [ -n "$out" ] && plugin=(-plugin "$base/insn_count.so,out=$out")
    env -i PATH=/usr/bin:/bin PYTHONHASHSEED=0 PYTHONPATH="$site" OMP_NUM_THREADS=1 LANG=C.UTF-8 \
        nice -n 10 qemu-aarch64 -L "$base/root-$cpu" -cpu "$cpu" "${plugin[@]}" \
        "$base/root-$cpu/usr/bin/python3.11" scripts/insn-count/peer_run.py "$model" "$models/input.npz" "$runs"
}
declare -A model_of=([fp32]=$models/network.fp32.onnx [int8]=$models/network.int8.qdq.onnx)
count_peer() { # repeat, cpu, precision
    local rep=$1 cpu=$2 prec=$3 runs f
    if [ ! -e "$base/root-$cpu/.warm" ]; then
        guest "$cpu" "" "${model_of[$prec]}" 1 > /dev/null
        touch "$base/root-$cpu/.warm"
    fi
    for runs in 1 5; do
        f=$counts/$cpu-$prec-$rep-$runs.counts
        # A count is kept (the plugin writes it at exit, renamed once complete); RECOUNT=1 redoes it.
        [ -s "$f" ] && [ "${RECOUNT:-}" != 1 ] && continue
        guest "$cpu" "$f.tmp" "${model_of[$prec]}" "$runs" > "$counts/$cpu-$prec-$rep-$runs.log"
        mv "$f.tmp" "$f"
        echo "counted $cpu $prec repeat $rep, $runs runs" >&2
    done
}
# Repeat by repeat over every configuration, so that an interrupted run (an hour of emulation
# here) still has one count of each; ctadepth's count after the first repeat.
for rep in $(seq 1 "$REPEATS"); do
    for cpu in "${cpus[@]}"; do
        for prec in int8 fp32; do count_peer "$rep" "$cpu" "$prec"; done
    done
    if [ "$rep" = 1 ] && [ "${CTADEPTH:-}" != skip ]; then
        # ctadepth's own counts (NEON and dot-product paths, -cpu cortex-a76); its log beside ours.
        nice -n 10 scripts/arm64_insn_count.sh neon dotprod > "$counts/ctadepth.txt"
    fi
    if [ "$rep" = 1 ] && [ ! -s "$counts/ctadepth-neon-cortex-a72-2.counts" ]; then
        # That script counts under cortex-a76 only; its NEON path once more on cortex-a72 (2 runs
        # - 1 run, as there) shows the count does not depend on the emulated core.
        bin=${CARGO_TARGET_DIR:-target/arm64}/aarch64-unknown-linux-gnu/release/examples/count_tiny
        for runs in 1 2; do
            f=$counts/ctadepth-neon-cortex-a72-$runs.counts
            nice -n 10 qemu-aarch64 -cpu cortex-a72 -L /usr/aarch64-linux-gnu \
                -plugin "$base/insn_count.so,out=$f.tmp" "$bin" neon "$runs" > "${f%.counts}.log"
            mv "$f.tmp" "$f"
        done
    fi
done

# --- the table, from every complete (1 run, 5 runs) pair in the cache. The ratio is the peer's
# count over ctadepth's on the path that core runs: NEON on cortex-a72, dot product on cortex-a76.
python3 - "$counts" target/arm64-insn "$ORT_VERSION" <<'PY'
import glob, json, os, re, statistics, sys
from collections import defaultdict
counts, insn, version = sys.argv[1:]
ctd = {p: json.load(open(f"{insn}/{p}.json"))["instructions"] for p in ("neon", "dotprod")}


def total(path):
    return sum(int(n) * int(e) for _, n, e in (line.split() for line in open(path)))


per = defaultdict(list)
for f in sorted(glob.glob(f"{counts}/*-1.counts")):
    m = re.match(r"(.+)-(fp32|int8)-(\d+)-1\.counts$", os.path.basename(f))
    if not m:  # ctadepth's cortex-a72 count sits beside
        continue
    cpu, prec, rep = m.groups()
    f5 = f[: -len("-1.counts")] + "-5.counts"
    if os.path.exists(f5):
        per[(prec, cpu)].append((total(f5) - total(f)) / 4)  # one inference: (5 runs - 1 run) / 4
print("| runtime | precision | CPU | instructions / inference | repeats: spread | vs ctadepth |")
print("|---|---|---|---:|---|---:|")
for (prec, cpu), v in sorted(per.items(), key=lambda kv: (kv[0][0] != "int8", kv[0][1])):
    # ctadepth runs its dot-product kernels where the CPU has them, NEON otherwise (cortex-a72).
    path = "neon" if cpu == "cortex-a72" else "dotprod"
    med = statistics.median(v)
    each = ", ".join(f"{x / 1e9:.4f}" for x in v)
    print(f"| ONNX Runtime {version} | {prec} | {cpu} | {med / 1e9:.3f} G | {len(v)}: "
          f"{100 * (max(v) - min(v)) / med:.2f} % ({each} G) | {med / ctd[path]:.2f}x {path} |")
for path in ("dotprod", "neon"):
    print(f"| ctadepth | int8 ({path}) | cortex-a76 | {ctd[path] / 1e9:.3f} G | deterministic | 1 |")
a72 = [f"{counts}/ctadepth-neon-cortex-a72-{r}.counts" for r in (1, 2)]
if all(os.path.exists(f) for f in a72):
    n = total(a72[1]) - total(a72[0])
    print(f"| ctadepth | int8 (neon) | cortex-a72 | {n / 1e9:.3f} G | deterministic | "
          f"{n / ctd['neon']:.4f}x neon on cortex-a76 |")
PY
