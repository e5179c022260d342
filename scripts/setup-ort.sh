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
# A dropped registry connection is retried: pip's own retries, then the whole install up to 4 times.
for attempt in 1 2 3 4; do
  if python3 -m pip install --quiet --retries 10 --timeout 60 --no-deps --target third_party/ort \
      --upgrade "onnxruntime==${ORT_VERSION}"; then
    break
  fi
  if [ "$attempt" = 4 ]; then
    echo "error: could not download onnxruntime ${ORT_VERSION} from PyPI after 4 attempts;" \
      "check the network and run scripts/setup-ort.sh again" >&2
    exit 1
  fi
  echo "pip install onnxruntime failed (attempt $attempt of 4); retrying in $((attempt * 15)) s" >&2
  sleep $((attempt * 15))
done
if [ ! -f "$lib" ]; then
  echo "error: the onnxruntime ${ORT_VERSION} wheel did not contain $lib" >&2
  exit 1
fi
echo "onnxruntime ${ORT_VERSION}: $lib"
