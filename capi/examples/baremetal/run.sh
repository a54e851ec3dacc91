#!/usr/bin/env bash
# Links the bare-metal C example (main.c, start.S, link.ld) against the no_std static library of
# ctadepth-capi, boots it on qemu `virt` (one Cortex-A72) and checks that the first reference of
# the camera-stream fixture has the hashes of tests/fixtures/stream/hashes.txt.
#
#   bash capi/examples/baremetal/run.sh LIBCTADEPTH_CAPI.a CTADEPTH_CLI OUT_DIR
#
# LIBCTADEPTH_CAPI.a: built with --no-default-features for aarch64-unknown-none (capi/README.md);
# CTADEPTH_CLI: the `ctadepth` binary (writes model.h with `inspect --c-header`). Needs
# aarch64-linux-gnu-gcc (gcc-aarch64-linux-gnu) and qemu-system-aarch64 (qemu-system-arm).
set -euo pipefail
lib=$(realpath "$1")
cli=$2
out=$(realpath -m "$3")
here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/../../.." && pwd)
blob=$root/tests/fixtures/exact/tiny.ctd
frames=$root/tests/fixtures/stream/frames.u8
mkdir -p "$out"

"$cli" inspect "$blob" --c-header "$out/model.h" >/dev/null 2>&1
aarch64-linux-gnu-gcc -std=c99 -ffreestanding -nostdlib -static -O2 -mstrict-align \
    -Wall -Wextra -Werror -pedantic -I "$root/capi/include" -I "$out" \
    "-DINTRINSICS=$(cat "$root/tests/fixtures/stream/intrinsics.txt")" \
    "-DBLOB_PATH=\"$blob\"" "-DFRAMES_PATH=\"$frames\"" \
    -T "$here/link.ld" "$here/start.S" "$here/main.c" "$lib" -lgcc \
    -Wl,--gc-sections -Wl,--no-warn-rwx-segments -o "$out/image.elf"

set +e
timeout 120 qemu-system-aarch64 -machine virt -cpu cortex-a72 -m 64M -nographic -nic none -semihosting \
    -kernel "$out/image.elf" >"$out/uart.txt"
code=$?
set -e
cat "$out/uart.txt"
if [ "$code" != 0 ]; then
    echo "bare-metal C image: exit code $code" >&2
    exit 1
fi
# The first reference the stream makes ready is the first line of hashes.txt.
expected=$(grep -m1 '^reference ' "$root/tests/fixtures/stream/hashes.txt")
first=$(echo "$expected" | cut -d' ' -f2)
if ! grep -qxF "$expected" <(tr -d '\r' <"$out/uart.txt"); then
    echo "bare-metal C image: reference $first is not hashes.txt's: $expected" >&2
    exit 1
fi
echo "-- bare-metal C image: reference $first equals hashes.txt"
