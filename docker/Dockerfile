# syntax=docker/dockerfile:1
# crownsmith gRPC service image (multi-stage).
#   builder: Rust 1.95 release build of the `crownsmith` binary + the ONNX Runtime library taken
#            from the onnxruntime PyPI wheel (the same source as scripts/setup-ort.sh).
#   runtime: debian:bookworm-slim with the binary, libonnxruntime, the default model; non-root.
# Build:  docker build -f docker/Dockerfile -t crownsmith .    (or docker/build-local.sh with podman)
# Run:    docker run -p 50051:50051 -p 9090:9090 crownsmith
# The server is PID 1 (exec-form ENTRYPOINT): SIGTERM makes it report NOT_SERVING, finish the
# in-flight requests (up to CROWNSMITH_DRAIN_TIMEOUT_S, default 30 s) and exit 0.

ARG ORT_VERSION=1.31.1

FROM rust:1.95-bookworm AS builder
ARG ORT_VERSION
# pip only fetches the onnxruntime wheel; its shared library does not depend on Python.
# hadolint ignore=DL3008
RUN apt-get update \
 && apt-get install -y --no-install-recommends python3-pip \
 && rm -rf /var/lib/apt/lists/*
RUN python3 -m pip install --no-cache-dir --no-deps --break-system-packages --target /tmp/ort "onnxruntime==${ORT_VERSION}" \
 && install -D -m 0755 "/tmp/ort/onnxruntime/capi/libonnxruntime.so.${ORT_VERSION}" "/out/lib/libonnxruntime.so.${ORT_VERSION}" \
 && rm -rf /tmp/ort
WORKDIR /src
COPY . .
# Release build without debug info, symbols stripped (the binary is ~1/3 of the image otherwise).
# The cache mounts keep the crate downloads and the target directory between builds.
ENV CARGO_PROFILE_RELEASE_DEBUG=0 CARGO_PROFILE_RELEASE_STRIP=symbols CARGO_TERM_COLOR=never
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/src/target \
    cargo build --release --locked -p crownsmith-cli --bin crownsmith \
 && install -D -m 0755 target/release/crownsmith /out/bin/crownsmith

FROM debian:bookworm-slim
ARG ORT_VERSION
# libonnxruntime needs only glibc and libstdc++, both in the slim base.
RUN groupadd --system --gid 10001 crownsmith \
 && useradd --system --uid 10001 --gid 10001 --no-create-home --home-dir /nonexistent \
      --shell /usr/sbin/nologin crownsmith
COPY --from=builder /out/bin/crownsmith /usr/local/bin/crownsmith
COPY --from=builder /out/lib/ /opt/crownsmith/lib/
COPY models/default/manifest.json models/default/model.onnx models/default/README.md /opt/crownsmith/models/default/
# Defaults for a container: listen on all interfaces; every CROWNSMITH_* variable can be
# overridden at run time (see deploy/README.md for the full list).
ENV ORT_DYLIB_PATH=/opt/crownsmith/lib/libonnxruntime.so.${ORT_VERSION} \
    CROWNSMITH_LISTEN=0.0.0.0:50051 \
    CROWNSMITH_METRICS_LISTEN=0.0.0.0:9090 \
    CROWNSMITH_MODEL=/opt/crownsmith/models/default
WORKDIR /opt/crownsmith
USER 10001:10001
# 50051: gRPC (crownsmith.v1, grpc.health.v1, reflection); 9090: Prometheus GET /metrics.
EXPOSE 50051 9090
STOPSIGNAL SIGTERM
HEALTHCHECK --interval=10s --timeout=5s --start-period=20s --retries=3 \
  CMD ["crownsmith", "health", "--addr", "127.0.0.1:50051", "--timeout", "3"]
ENTRYPOINT ["crownsmith"]
CMD ["--log", "info", "serve"]
