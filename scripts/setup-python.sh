#!/usr/bin/env bash
# Create the project's Python environment (.venv) with the training/export packages
# (export/requirements.txt: torch CPU use, onnx, onnxruntime, numpy, ...), the gRPC client's
# (tests/python_client/), the offline container/Kubernetes linters (deploy/) and the package itself.
# Idempotent: re-running only installs what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
  echo "creating .venv with $($PY --version)"
  "$PY" -m venv .venv
fi
stamp=.venv/.crownsmith-requirements
reqs=(export/requirements.txt tests/python_client/requirements.txt deploy/requirements.txt)
want=$(cat "${reqs[@]}" | sha256sum | cut -d' ' -f1)
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  echo "python environment up to date (.venv)"
  exit 0
fi
echo "installing Python packages into .venv (torch is large: a few minutes on a fresh machine)"
.venv/bin/python -m pip install --quiet --upgrade pip
for r in "${reqs[@]}"; do
  .venv/bin/python -m pip install --quiet -r "$r"
done
.venv/bin/python -m pip install --quiet --no-deps -e export
echo "$want" > "$stamp"
echo "python environment ready (.venv)"
