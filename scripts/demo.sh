#!/usr/bin/env bash
# The main job in one command: install the ONNX Runtime library, build crownsmith, and generate a
# crown for the bundled sample case with the default model. Writes out/crown.stl and
# out/report.json (override with OUT=dir).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT="${OUT:-out}"
./scripts/setup-ort.sh
echo "building crownsmith (release)…"
cargo build --release --quiet -p crownsmith-cli
export ORT_DYLIB_PATH="$PWD/third_party/ort/onnxruntime/capi/libonnxruntime.so.1.31.1"
mkdir -p "$OUT"
./target/release/crownsmith generate \
  --case tests/data/sample_case \
  --model models/default \
  -o "$OUT/crown.stl" \
  --report "$OUT/report.json"
echo "crown: $OUT/crown.stl   report: $OUT/report.json"
