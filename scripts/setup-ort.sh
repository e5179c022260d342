#!/usr/bin/env bash
# Install the ONNX Runtime shared library used by crownsmith (ort load-dynamic) into
# third_party/ort, from the onnxruntime PyPI wheel (the library inside is independent of the
# Python version). Idempotent: does nothing when the library is already there.
set -euo pipefail
cd "$(dirname "$0")/.."
ORT_VERSION="${ORT_VERSION:-1.31.1}"
lib="third_party/ort/onnxruntime/capi/libonnxruntime.so.${ORT_VERSION}"
if [ -f "$lib" ]; then
  echo "onnxruntime ${ORT_VERSION}: $lib (already installed)"
  exit 0
fi
python3 -m pip install --quiet --no-deps --target third_party/ort "onnxruntime==${ORT_VERSION}"
if [ ! -f "$lib" ]; then
  echo "error: the onnxruntime ${ORT_VERSION} wheel did not contain $lib" >&2
  exit 1
fi
echo "onnxruntime ${ORT_VERSION}: $lib"
