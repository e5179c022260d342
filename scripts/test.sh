#!/usr/bin/env bash
# Run every test of the project: Rust (unit, integration, doc, end-to-end over gRPC), Python
# (export/ package: losses, DPSR parity, model, export parity, data), lints, offline validation of
# the Dockerfile and the Kubernetes files (deploy/validate.sh).
# Installs what it needs first (ONNX Runtime library, Python environment).
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup-ort.sh
./scripts/setup-python.sh
export ORT_DYLIB_PATH="$PWD/third_party/ort/onnxruntime/capi/libonnxruntime.so.1.31.1"
export PATH="$PWD/.venv/bin:$PATH"

echo "== cargo fmt --check"
cargo fmt --all -- --check
echo "== cargo clippy"
cargo clippy --workspace --all-targets --quiet -- -D warnings
# The real held-out cases (set v2: all tooth positions of reference dentition 1 of ../shared/data)
# for the solid and adaptation property tests; without the data those tests skip with a message.
if [ ! -f generated/heldout-real-v2/index.json ] && [ -d ../shared/data/teeth-ssm ]; then
    echo "== generated/heldout-real-v2 (crownsmith-train heldout-data --version 2, ~1 min)"
    PYTHONPATH="$PWD/export" .venv/bin/python -m crownsmith_train.cli heldout-data --out generated/heldout-real-v2 --crop-mm 0 --version 2 --quiet
fi
echo "== cargo test"
cargo test --workspace
echo "== load generator, short run (1 and 4 clients over gRPC; fails on any error but RESOURCE_EXHAUSTED)"
CROWNSMITH_BENCH_STRICT=1 CROWNSMITH_BENCH_N=2 CROWNSMITH_BENCH_CLIENTS=1,4 CROWNSMITH_BENCH_REQUESTS=4 \
    CROWNSMITH_BENCH_RES=64 CROWNSMITH_BENCH_IDLE_S=1 \
    cargo bench --profile test -p crownsmith-server --bench grpc_latency > /dev/null
echo "== pytest: Python gRPC client against the real server (tests/python_client/)"
CROWNSMITH_BIN="$PWD/target/debug/crownsmith" .venv/bin/python -m pytest -q tests/python_client
echo "== pytest: training and export package (export/)"
(cd export && ../.venv/bin/python -m pytest -q)
echo "== deploy: hadolint, helm lint/render == deploy/manifests, kubernetes-validate --strict (offline)"
./deploy/validate.sh
echo "all tests passed"
