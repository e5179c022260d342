#!/usr/bin/env bash
# Build the crownsmith container image with podman/buildah, without a Docker engine and without
# pulling from a container registry.
#
# The Dockerfile is the ordinary one (`FROM rust:1.95-bookworm` … `FROM debian:bookworm-slim`).
# Where those base images cannot be pulled, this script makes local stand-ins once (cached in
# podman's image store):
#   debian:bookworm-slim  ← `debootstrap --variant=minbase bookworm` from the configured Debian mirror
#   rust:1.95-bookworm    ← that base + gcc, libc6-dev, curl, ca-certificates and this machine's
#                           Rust 1.95 toolchain (rustc --print sysroot) copied to /usr/local/rustup
# Set CROWNSMITH_PULL_BASES=1 to use the real images from the registry instead.
#
# Usage: docker/build-local.sh [IMAGE]        (default IMAGE: localhost/crownsmith:dev)
# Needs: podman (and buildah), debootstrap, runc; as root: apt-get install -y podman buildah
#        skopeo umoci debootstrap runc
# Environment: CROWNSMITH_CA_BUNDLE (default /etc/ssl/certs/ca-certificates.crt) is mounted into
# the build so that TLS to crates.io/PyPI works behind an intercepting proxy.
set -euo pipefail
cd "$(dirname "$0")/.."
IMAGE="${1:-localhost/crownsmith:dev}"
CACHE="${XDG_CACHE_HOME:-$HOME/.cache}/crownsmith-container"
mkdir -p "$CACHE"

for tool in podman debootstrap; do
  if ! command -v "$tool" >/dev/null; then
    echo "error: $tool is not installed (apt-get install -y podman buildah skopeo umoci debootstrap runc)" >&2
    exit 1
  fi
done

# podman needs runc and explicit ulimits on this kind of machine (see docker/containers.conf).
export CONTAINERS_CONF="${CONTAINERS_CONF:-$PWD/docker/containers.conf}"

CA="${CROWNSMITH_CA_BUNDLE:-/etc/ssl/certs/ca-certificates.crt}"
ca_mount=()
if [ -f "$CA" ]; then
  ca_mount=(-v "$CA:/etc/ssl/certs/ca-certificates.crt:ro")
fi

have_image() { podman image exists "$1"; }

make_debian_base() {
  if have_image docker.io/library/debian:bookworm-slim; then
    return
  fi
  local mirror
  mirror=$(grep -hoE 'https?://[^ ]+/debian/?$|https?://[^ ]+/debian ' /etc/apt/sources.list.d/*.sources /etc/apt/sources.list 2>/dev/null \
    | head -n1 | tr -d ' ' || true)
  mirror="${mirror:-http://deb.debian.org/debian}"
  echo "== stand-in debian:bookworm-slim: debootstrap minbase from $mirror"
  local root="$CACHE/rootfs-bookworm"
  rm -rf "$root"
  debootstrap --variant=minbase bookworm "$root" "$mirror" >"$CACHE/debootstrap.log" 2>&1 \
    || { tail -20 "$CACHE/debootstrap.log" >&2; exit 1; }
  # Keep the image small like the real slim image: no apt lists, docs or man pages.
  rm -rf "$root"/var/lib/apt/lists/* "$root"/var/cache/apt/archives/*.deb "$root"/var/cache/apt/*.bin \
    "$root"/usr/share/doc/* "$root"/usr/share/man/* "$root"/usr/share/info/* "$root"/usr/share/locale/* \
    "$root"/var/log/*.log "$root"/var/log/apt/* "$root"/debootstrap
  tar -C "$root" -c . | podman import --quiet - localhost/debbase:bookworm >/dev/null
  podman tag localhost/debbase:bookworm docker.io/library/debian:bookworm-slim
  rm -rf "$root"
}

make_rust_builder() {
  if have_image docker.io/library/rust:1.95-bookworm; then
    return
  fi
  local sysroot version
  sysroot=$(rustc +1.95.0 --print sysroot 2>/dev/null || rustc --print sysroot)
  version=$("$sysroot/bin/rustc" --version)
  case "$version" in
    "rustc 1.95."*) ;;
    *) echo "error: the stand-in rust:1.95-bookworm needs a Rust 1.95 toolchain here, found: $version" >&2; exit 1 ;;
  esac
  echo "== stand-in rust:1.95-bookworm: base + gcc + $version"
  # No CA mount here: apt fetches over plain HTTP, and installing ca-certificates writes the file
  # the mount would shadow read-only.
  podman build --pull=never --quiet -v "$sysroot:/toolchain:ro" \
    -t docker.io/library/rust:1.95-bookworm -f docker/standin-rust.Containerfile docker >/dev/null
}

if [ "${CROWNSMITH_PULL_BASES:-0}" != 1 ]; then
  make_debian_base
  make_rust_builder
  pull=(--pull=never)
else
  pull=()
fi

echo "== podman build $IMAGE (release build of the workspace: 15–25 min on 2 cores the first time)"
start=$(date +%s)
podman build --format docker "${pull[@]}" "${ca_mount[@]}" -t "$IMAGE" -f docker/Dockerfile .
echo "== built $IMAGE in $(( $(date +%s) - start )) s; size: $(podman image inspect --format '{{.Size}}' "$IMAGE" | awk '{printf "%.1f MB", $1/1e6}')"
