#!/usr/bin/env bash
# Offline validation of docker/Dockerfile and the Kubernetes files (see deploy/validate.py):
# hadolint, helm lint --strict, render == deploy/manifests/, kubernetes-validate --strict (1.30).
# Usage: deploy/validate.sh [--write]     (--write regenerates deploy/manifests/ from the chart)
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-.venv/bin/python}"
exec "$PY" deploy/validate.py "$@"
