# Local stand-in for rust:1.95-bookworm (used by docker/build-local.sh only when the registry is
# unreachable): the debootstrapped bookworm base + a C toolchain + the host's Rust toolchain,
# mounted at /toolchain during the build. Same paths and variables as the official image.
FROM debian:bookworm-slim
ENV RUSTUP_HOME=/usr/local/rustup CARGO_HOME=/usr/local/cargo PATH=/usr/local/cargo/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
RUN apt-get update \
 && apt-get install -y --no-install-recommends gcc libc6-dev ca-certificates curl git make \
 && rm -rf /var/lib/apt/lists/*
RUN mkdir -p /usr/local/rustup/toolchains/1.95.0-x86_64-unknown-linux-gnu /usr/local/cargo/bin \
 && cp -a /toolchain/bin /toolchain/lib /toolchain/libexec /usr/local/rustup/toolchains/1.95.0-x86_64-unknown-linux-gnu/ \
 && for b in /usr/local/rustup/toolchains/1.95.0-x86_64-unknown-linux-gnu/bin/*; do ln -s "$b" /usr/local/cargo/bin/; done \
 && rustc --version && cargo --version
