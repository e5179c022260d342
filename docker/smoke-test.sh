#!/usr/bin/env bash
# Container smoke test: runs the image built by docker/build-local.sh with podman on 127.0.0.1,
# waits for SERVING (timed), runs the image's HEALTHCHECK, generates a crown for the sample case
# with the Python grpcio client, measures the server's RSS, then sends SIGTERM while requests are
# in flight and checks that they complete and the container exits 0 within the grace period.
#
# Usage: docker/smoke-test.sh [IMAGE] [extra options of docker/smoke_test.py, see --help]
# Needs: podman, and the project's .venv (scripts/setup-python.sh) for the grpcio client.
set -euo pipefail
cd "$(dirname "$0")/.."
IMAGE="${1:-localhost/crownsmith:dev}"
shift || true
export CONTAINERS_CONF="${CONTAINERS_CONF:-$PWD/docker/containers.conf}"
if ! podman image exists "$IMAGE"; then
  echo "error: image $IMAGE not found; build it with docker/build-local.sh" >&2
  exit 1
fi
PY=.venv/bin/python
[ -x "$PY" ] || { echo "error: .venv missing; run scripts/setup-python.sh" >&2; exit 1; }
exec "$PY" docker/smoke_test.py --image "$IMAGE" "$@"
