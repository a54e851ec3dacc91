#!/usr/bin/env bash
# Coverage-guided fuzzing of ctadepth-runtime with cargo-fuzz / libFuzzer (crate fuzz/, its own
# workspace). Targets:
#   parse  Model::parse (+ every accessor) on arbitrary bytes, 64-byte aligned; parsed as given
#          and again with the header CRC recomputed
#   run    Model::parse + Engine::run_with (reference kernels, then Kernels::select(Auto) on
#          SingleCore) on mutations of the small valid seed blob fuzz/corpus/run/micro.ctd (CRC
#          recomputed), fixed synthetic frames, arena <= 64 MiB
#   run_patch  as run, but the input is a list of up to 64 byte patches to the header, meta
#          record and program of that seed (small inputs: libFuzzer mutates the program, not
#          160 KiB of weights)
# Any panic (debug assertions and overflow checks on) or ASan report is a finding: libFuzzer
# writes the input to fuzz/artifacts/<target>/ and stops.
#
#   scripts/fuzz.sh [--runs N | --seconds S] [parse|run|run_patch|all] [-- extra libFuzzer flags]
#       default: --seconds 60 all. Later libFuzzer flags override the script's.  One libFuzzer process (one job, one worker) at a time.
#   scripts/fuzz.sh --seed     regenerate fuzz/corpus/run/micro.ctd (and the parse copy)
#
# Toolchain: rustup's nightly when installed (`cargo +nightly fuzz`, AddressSanitizer), else
# Debian's /usr/bin/cargo with RUSTC_BOOTSTRAP=1 and no sanitizer (Debian ships no ASan runtime
# for Rust). Override: FUZZ_TOOLCHAIN=debian|nightly, FUZZ_SANITIZER=address|none.
# The growing corpus lives in fuzz/work/<target>/ (ignored by git), seeded from
# fuzz/corpus/<target>/ (committed, small; the seed blob is also compiled into run_patch, so
# rebuild after --seed). Logs: fuzz/work/<target>.log.
# Prints, per target: executions, exec/s, libFuzzer's cov: (edges) and ft: (features), corpus
# size, and any crash artifact. Needs `cargo install cargo-fuzz`.
set -euo pipefail
cd "$(dirname "$0")/../fuzz"

mode=(-max_total_time=60)
targets=()
extra=()
while [ $# -gt 0 ]; do
    case "$1" in
        --runs) mode=(-runs="$2"); shift 2 ;;
        --seconds) mode=(-max_total_time="$2"); shift 2 ;;
        --seed)
            cargo run --release -q --example make_seed -- corpus/run/micro.ctd
            cp corpus/run/micro.ctd corpus/parse/micro.ctd
            exit 0 ;;
        parse|run|run_patch) targets+=("$1"); shift ;;
        all) targets+=(parse run run_patch); shift ;;
        --) shift; extra=("$@"); break ;;
        *) echo "unknown argument: $1" >&2; exit 2 ;;
    esac
done
[ ${#targets[@]} -gt 0 ] || targets=(parse run run_patch)

toolchain=${FUZZ_TOOLCHAIN:-}
if [ -z "$toolchain" ]; then
    if rustup toolchain list 2>/dev/null | grep -q '^nightly'; then toolchain=nightly; else toolchain=debian; fi
fi
if [ "$toolchain" = nightly ]; then
    fuzz=(cargo +nightly fuzz)
    sanitizer=${FUZZ_SANITIZER:-address}
else
    export RUSTC=/usr/bin/rustc RUSTDOC=/usr/bin/rustdoc CARGO=/usr/bin/cargo RUSTC_BOOTSTRAP=1
    export PATH="/usr/bin:$PATH"
    fuzz=("$HOME/.cargo/bin/cargo-fuzz")
    sanitizer=${FUZZ_SANITIZER:-none}
fi
# -O: release, -a: debug assertions (the runtime's debug_assert!s are checks too).
# One target dir per sanitizer, so switching does not rebuild.
build=(-O -a -s "$sanitizer" --target-dir "target/$sanitizer")
echo "toolchain: $toolchain, sanitizer: $sanitizer"
"${fuzz[@]}" build "${build[@]}"

status=0
for t in "${targets[@]}"; do
    mkdir -p "work/$t" "artifacts/$t"
    log="work/$t.log"
    # parse: small inputs keep it at tens of thousands of execs/s (the valid seed is cut to its
    # first 8 KiB; pass `-- -max_len=200000` to mutate whole blobs). run: whole blobs.
    case "$t" in parse) max_len=8192 ;; run_patch) max_len=256 ;; *) max_len=200000 ;; esac
    echo "=== $t: ${mode[*]} ${extra[*]:-}"
    set +e
    "${fuzz[@]}" run "${build[@]}" "$t" "work/$t" "corpus/$t" -- \
        "${mode[@]}" -max_len="$max_len" -timeout=20 -rss_limit_mb=4096 -print_final_stats=1 \
        -artifact_prefix="artifacts/$t/" "${extra[@]}" >"$log" 2>&1
    rc=$?
    set -e
    # The last status line (`#N DONE cov: C ft: F corp: ...`, or the last progress line) and the
    # final stats.
    last=$(grep -E '^#[0-9]+' "$log" | tail -1 || true)
    execs=$(grep -E '^stat::number_of_executed_units' "$log" | awk '{print $2}' || true)
    speed=$(grep -E '^stat::average_exec_per_sec' "$log" | awk '{print $2}' || true)
    echo "$t: executions ${execs:-?}, exec/s ${speed:-?}"
    echo "$t: ${last:-no status line}"
    if [ $rc -ne 0 ]; then
        status=1
        echo "$t: libFuzzer exited with $rc: finding (see $log):"
        grep -E "panicked at|ERROR: (libFuzzer|AddressSanitizer)|SUMMARY|Test unit written to" "$log" | head -10 || true
    fi
done
exit $status
