#!/usr/bin/env bash
# Builds the bare-metal firmware image (firmware/, its own cargo workspace) and boots it on qemu
# `virt` with two Cortex-A cores; prints the UART output and exits with the image's exit code
# (0: every reference frame's hashes match tests/fixtures/stream/hashes.txt).
#
#   scripts/firmware.sh                          # cortex-a72, NEON path, -icount
#   FIRMWARE_CPU=cortex-a76 scripts/firmware.sh  # same image on an A76 (still NEON: no_std
#                                                # selects kernels from compile-time features)
#   FIRMWARE_CPU=cortex-a76 FIRMWARE_DOTPROD=1 scripts/firmware.sh   # +dotprod build (own
#                                                # target dir), dot-product path
#   FIRMWARE_ICOUNT=0 scripts/firmware.sh        # real parallel TCG: ticks follow host time
#   FIRMWARE_BUILD=0 scripts/firmware.sh         # boot the last build
#   FIRMWARE_FEATURES=fault-injection scripts/firmware.sh   # + the arena fault-injection campaign
#                                                # (own target dir; FIRMWARE_FAULT_RUNS=N runs)
#
# Needs Debian's rustc/cargo 1.96 + rust-web-src (.ci/baremetal installs them), lld and
# qemu-system-arm. The guest always runs under `timeout` (a hung guest never exits).
set -euo pipefail
cd "$(dirname "$0")/../firmware"

cpu=${FIRMWARE_CPU:-cortex-a72}
if [ "${FIRMWARE_DOTPROD:-0}" = 1 ]; then
    # Changing RUSTFLAGS rebuilds core: the dot-product build has its own target directory.
    export RUSTFLAGS="-C target-feature=+neon,+dotprod,-strict-align"
    export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-target/dotprod}
else
    export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-target}
fi
features=()
if [ -n "${FIRMWARE_FEATURES:-}" ]; then
    features=(--features "$FIRMWARE_FEATURES")
    export CARGO_TARGET_DIR=$CARGO_TARGET_DIR/features
fi
image=$CARGO_TARGET_DIR/aarch64-unknown-none/release/ctadepth-firmware

if [ "${FIRMWARE_BUILD:-1}" = 1 ]; then
    RUSTC=/usr/bin/rustc RUSTC_BOOTSTRAP=1 /usr/bin/cargo build --release -q "${features[@]}"
fi

icount=()
if [ "${FIRMWARE_ICOUNT:-1}" = 1 ]; then
    # Deterministic: one instruction = 1 ns of virtual time (16 instructions per 62.5 MHz tick),
    # summed over both cores (the vCPUs run round-robin on one host thread).
    icount=(-icount shift=0,sleep=off)
fi

echo "-- qemu-system-aarch64 virt, 2 x $cpu, image $image" >&2
set +e
timeout "${FIRMWARE_TIMEOUT:-300}" qemu-system-aarch64 -machine virt -cpu "$cpu" -smp 2 -m 64M \
    -nographic -nic none -semihosting -kernel "$image" "${icount[@]}"
code=$?
set -e
echo "-- exit code $code" >&2
exit $code
