#!/usr/bin/env bash
# Regenerates the C header of ctadepth-capi with cbindgen (Debian's `cbindgen` 0.24.3; another
# version may format the header differently, which .ci/capi then reports as a stale header).
#
#   bash scripts/capi_header.sh            # writes capi/include/ctadepth.h
#   bash scripts/capi_header.sh OUT.h      # writes OUT.h instead (.ci/capi compares it)
set -euo pipefail
cd "$(dirname "$0")/.."

if ! command -v cbindgen >/dev/null; then
    echo "cbindgen is missing: apt-get install -y cbindgen" >&2
    exit 1
fi
version=$(cbindgen --version)
if [ "$version" != "cbindgen 0.24.3" ]; then
    echo "warning: $version, the committed header comes from cbindgen 0.24.3" >&2
fi
out=$(realpath -m "${1:-capi/include/ctadepth.h}")
mkdir -p "$(dirname "$out")"
(cd capi && cbindgen --quiet --config cbindgen.toml --crate ctadepth-capi --output "$out")
echo "wrote $out"
