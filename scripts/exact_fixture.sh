#!/usr/bin/env bash
# Regenerates tests/fixtures/exact/: the bundled tiny model (models/tiny-causal-sim.safetensors,
# the product's default: past offsets only, lag 0) converted to a blob (calibrated on 2
# simulator frame sets) and the hashes of every op's output bytes on the reference kernels, which
# runtime/tests/network_hashes.rs compares every kernel path, worker count and architecture with;
# and tests/fixtures/stream/: six camera frames of models/test-sequence and the full-run hashes
# of their reference frames, which the firmware image streams and checks (tests/suite/stream_fixture.rs).
# Run on x86-64 after a change of the blob format, the converter's output or the bundled model.
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p tests/fixtures/exact
cargo run --release -q -- convert --weights models/tiny-causal-sim.safetensors --calib-synthetic 2 \
    --out tests/fixtures/exact/tiny.ctd >/dev/null
CTADEPTH_BLESS=1 cargo test --release -q -p ctadepth-runtime --features std --test network_hashes -- --nocapture
CTADEPTH_BLESS=1 cargo test --release -q --test suite stream_fixture:: -- --nocapture
echo "tests/fixtures/exact: $(wc -l < tests/fixtures/exact/tiny-hashes.txt) hashes"
echo "tests/fixtures/stream: $(grep -c ^reference tests/fixtures/stream/hashes.txt) reference frames"
