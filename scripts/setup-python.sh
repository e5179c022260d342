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
# The registry's connection sometimes drops in the middle of a large wheel (torch's CUDA libraries
# are several hundred MB each): pip resumes a broken download many times, and the whole install is
# tried again (already downloaded wheels come from pip's cache) before giving up.
pip_install() {
  local attempt
  for attempt in 1 2 3 4; do
    if .venv/bin/python -m pip install --quiet --retries 10 --timeout 60 --resume-retries 50 "$@"; then
      return 0
    fi
    echo "pip install $* failed (attempt $attempt of 4); retrying in $((attempt * 15)) s" >&2
    sleep $((attempt * 15))
  done
  echo "error: could not install $* from PyPI after 4 attempts; check the network and run" \
    "scripts/setup-python.sh again" >&2
  return 1
}
.venv/bin/python -m pip install --quiet --retries 10 --upgrade pip
for r in "${reqs[@]}"; do
  pip_install -r "$r"
done
.venv/bin/python -m pip install --quiet --no-deps -e export
echo "$want" > "$stamp"
echo "python environment ready (.venv)"
