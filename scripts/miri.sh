#!/usr/bin/env bash
# Runs the tests of ctadepth that can run under Miri (undefined-behaviour checks of the unsafe
# code: arena and scratch carving, blob item views, workers sharing memory across threads, the
# C ABI's pointer handling) and prints one line per test group: pass/fail and wall time.
#
#   scripts/miri.sh                   # every group below
#   scripts/miri.sh workers capi-api  # only the groups whose name contains one of the arguments
#
# Needs the nightly toolchain with the Miri component; this script installs nothing. Without it
# it prints how to get it and exits 0 ("skipped: ..."); it exits non-zero only when Miri ran and a
# group failed (UB found, a test failed, or a group ran past its time limit).
#   rustup toolchain install nightly --component miri && cargo +nightly miri setup
#
# Not part of CI (.ci/): the CI images have no nightly toolchain. Run it by hand after changing
# unsafe code.
#
# Flags: MIRIFLAGS defaults to -Zmiri-disable-isolation, because the test fixtures are files
# (tests/fixtures/, fuzz/corpus/) read with std::fs and the thread-pool tests read the clock;
# everything else is Miri's default (Stacked Borrows, alignment and data-race checks on).
# Set MIRIFLAGS to override. MIRI_GROUP_TIMEOUT (seconds, default 2400) bounds each group.
# Measured on 2 shared cores (2026-12-24): runtime-lib 196 s, format_fuzz 1027 s,
# fuzz_regressions 221 s, stream 599 s, workers 1121 s, capi-lib 289 s (builds included); the
# whole set takes over an hour there.
#
# What does not run under Miri, and why (each such test carries #[cfg_attr(miri, ignore = ...)]
# or takes fewer cases under cfg!(miri)):
# - the SIMD paths (x86 AVX2, Arm64 NEON/dot product): Miri cannot execute most core::arch
#   intrinsics; under Miri std's feature detection reports none, so `auto` is the reference path
#   and the path-comparison tests compare the reference's part variants only;
# - anything on the 8 MB tiny blob (tests/fixtures/exact/tiny.ctd): network_hashes, stream's
#   full and streamed runs, scrub, soak, the C API's api.rs/stream_api.rs/c_program.rs and the
#   stream-plan unit tests: parsing it (CRC and validation) alone takes minutes interpreted;
# - whole-network runs of the micro fuzz seed (fuzz/corpus/run/micro.ctd, 32x32): over 8 minutes;
# - the path comparisons (tests/paths, kernels_*): too slow for a few-minute run on 2 cores;
# - proptest counts are cut to clamp(n / 256, 2, 8) (tests/support/mod.rs: cases), the
#   exhaustive truncation and bit-flip loops of format_fuzz step by 61, the fast-root unit tests
#   run 1/100 of their iterations, the pool's long-reuse test 100 runs instead of 10 000.
set -u

cd "$(dirname "$0")/.."

if ! cargo +nightly miri --version >/dev/null 2>&1; then
    echo "skipped: cargo +nightly miri is not available (install it with:" \
        "rustup toolchain install nightly --component miri && cargo +nightly miri setup)"
    exit 0
fi

export MIRIFLAGS="${MIRIFLAGS:--Zmiri-disable-isolation}"
export CARGO_BUILD_JOBS="${CARGO_BUILD_JOBS:-1}"
limit="${MIRI_GROUP_TIMEOUT:-2400}"

# name | cargo test arguments
groups=(
    "runtime-lib|-p ctadepth-runtime --features std --lib"
    "format_fuzz|-p ctadepth-runtime --test format_fuzz"
    "workers|-p ctadepth-runtime --features std --test workers"
    "capi-lib|-p ctadepth-capi --lib"
    "capi-api|-p ctadepth-capi --test api"
    "fuzz_regressions|-p ctadepth-runtime --test fuzz_regressions"
    "stream|-p ctadepth-runtime --features std --test stream"
    "reference_kernels|-p ctadepth-runtime --test reference_kernels"
)

log_dir="${MIRI_LOG_DIR:-target/miri-logs}"
mkdir -p "$log_dir"
failed=0
summary=()
for g in "${groups[@]}"; do
    name="${g%%|*}"
    args="${g#*|}"
    if [ $# -gt 0 ]; then
        wanted=0
        for f in "$@"; do
            [[ "$name" == *"$f"* ]] && wanted=1
        done
        [ $wanted -eq 1 ] || continue
    fi
    log="$log_dir/$name.log"
    echo "== $name: cargo +nightly miri test $args (log: $log)"
    start=$(date +%s)
    # shellcheck disable=SC2086
    timeout "$limit" cargo +nightly miri test $args -- --report-time -Zunstable-options >"$log" 2>&1
    rc=$?
    secs=$(($(date +%s) - start))
    results=$(grep -E '^test result:' "$log" | tail -1 | sed 's/^test result: //')
    if [ $rc -eq 0 ]; then
        verdict=pass
    elif [ $rc -eq 124 ]; then
        verdict="FAIL (over ${limit}s)"
        failed=1
    else
        verdict="FAIL (rc $rc)"
        failed=1
        grep -E -m 5 'Undefined Behavior|error: |panicked' "$log" | sed 's/^/    /'
    fi
    line="$name: $verdict, ${secs}s, ${results:-no result line}"
    echo "$line"
    summary+=("$line")
done

echo
echo "== Miri summary (MIRIFLAGS=$MIRIFLAGS)"
printf '%s\n' "${summary[@]}"
exit $failed
