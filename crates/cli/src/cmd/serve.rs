//! `crownsmith serve`: the gRPC server (see crates/server). The flags live here, in the CLI; the
//! server library takes a plain [`ServerConfig`].

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use crownsmith_server::{ConfigError, ServerConfig};

/// Options of `crownsmith serve` (flags > environment > `--config` file > defaults).
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  crownsmith --log info serve --listen 0.0.0.0:50051 --metrics-listen 0.0.0.0:9090 --model models/default\n  with TLS and a token: --tls-cert cert.pem --tls-key key.pem --auth-token-file token.txt"
)]
pub struct Args {
    #[command(flatten)]
    pub serve: ServeArgs,
}

/// Command-line flags of `serve`; each also reads an environment variable. Unset flags keep
/// the config file's value (or the default).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ServeArgs {
    /// TOML config file with any of the keys below (snake_case), e.g. `listen = "0.0.0.0:50051"`.
    #[arg(long, env = "CROWNSMITH_CONFIG", value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// gRPC listen address, e.g. `0.0.0.0:50051` [default: 127.0.0.1:50051].
    #[arg(long, env = "CROWNSMITH_LISTEN", value_name = "ADDR")]
    pub listen: Option<SocketAddr>,
    /// Prometheus /metrics address, or `off` [default: 127.0.0.1:9090].
    #[arg(long, env = "CROWNSMITH_METRICS_LISTEN", value_name = "ADDR|off")]
    pub metrics_listen: Option<String>,
    /// Model directory (manifest.json + model.onnx) [default: models/default].
    #[arg(long, env = "CROWNSMITH_MODEL", value_name = "DIR")]
    pub model: Option<PathBuf>,
    /// ONNX Runtime library (libonnxruntime.so.1.31.1) [default: $ORT_DYLIB_PATH, then
    /// third_party/ort/onnxruntime/capi/ under the current dir or the executable's ancestors].
    #[arg(long, env = "CROWNSMITH_ORT_LIB", value_name = "FILE")]
    pub ort_lib: Option<PathBuf>,
    /// ONNX Runtime sessions (parallel inferences) [default: 2].
    #[arg(long, env = "CROWNSMITH_SESSIONS")]
    pub sessions: Option<usize>,
    /// Intra-op threads per session [default: 1].
    #[arg(long, env = "CROWNSMITH_INTRA_THREADS")]
    pub intra_threads: Option<usize>,
    /// Requests processed at once [default: 2].
    #[arg(long, env = "CROWNSMITH_MAX_CONCURRENT")]
    pub max_concurrent: Option<usize>,
    /// Requests allowed to wait; beyond that RESOURCE_EXHAUSTED [default: 16].
    #[arg(long, env = "CROWNSMITH_MAX_QUEUE")]
    pub max_queue: Option<usize>,
    /// Largest gRPC message, MiB [default: 64].
    #[arg(long, env = "CROWNSMITH_MAX_MESSAGE_MIB")]
    pub max_message_mib: Option<usize>,
    /// GenerateCrown messages held in memory at once, MiB in all; a request that does not fit
    /// waits unread [default: 256; at least --max-message-mib].
    #[arg(long, env = "CROWNSMITH_MAX_BUFFERED_MIB")]
    pub max_buffered_mib: Option<u64>,
    /// Time limit of a request without a client deadline, seconds [default: 60].
    #[arg(long, env = "CROWNSMITH_REQUEST_TIMEOUT_S")]
    pub request_timeout_s: Option<f64>,
    /// Drain time after SIGTERM/SIGINT, seconds; then the process exits whatever still runs
    /// [default: 30].
    #[arg(long, env = "CROWNSMITH_DRAIN_TIMEOUT_S")]
    pub drain_timeout_s: Option<f64>,
    /// Serve gRPC reflection (grpcurl without the .proto) [default: off].
    #[arg(long, env = "CROWNSMITH_REFLECTION")]
    pub reflection: bool,
    /// File with the bearer token every RPC must send (`authorization: Bearer <token>`).
    #[arg(long, env = "CROWNSMITH_AUTH_TOKEN_FILE", value_name = "FILE")]
    pub auth_token_file: Option<PathBuf>,
    /// Let grpc.health.v1 answer without the token (probes that cannot send metadata).
    #[arg(long, env = "CROWNSMITH_AUTH_EXEMPT_HEALTH")]
    pub auth_exempt_health: bool,
    /// TLS certificate chain, PEM (with --tls-key: TLS only).
    #[arg(long, env = "CROWNSMITH_TLS_CERT", value_name = "FILE")]
    pub tls_cert: Option<PathBuf>,
    /// TLS private key, PEM.
    #[arg(long, env = "CROWNSMITH_TLS_KEY", value_name = "FILE")]
    pub tls_key: Option<PathBuf>,
    /// Close connections silent this long, seconds [default: 120].
    #[arg(long, env = "CROWNSMITH_IDLE_TIMEOUT_S")]
    pub idle_timeout_s: Option<f64>,
    /// Report requests running this long past their deadline as stuck, seconds [default: 30].
    #[arg(long, env = "CROWNSMITH_WATCHDOG_GRACE_S")]
    pub watchdog_grace_s: Option<f64>,
}

impl ServeArgs {
    /// Builds the configuration: defaults, then the config file, then flags/env.
    ///
    /// # Errors
    /// [`ConfigError`] naming the file, key or flag.
    pub fn resolve(&self) -> Result<ServerConfig, ConfigError> {
        let mut c = match &self.config {
            Some(p) => ServerConfig::from_file(p)?,
            None => ServerConfig::default(),
        };
        if let Some(v) = self.listen {
            c.listen = v;
        }
        if let Some(v) = &self.metrics_listen {
            c.metrics_listen = if v.eq_ignore_ascii_case("off") {
                None
            } else {
                Some(v.parse().map_err(|e| ConfigError::Invalid {
                    key: "metrics_listen",
                    reason: format!("{v:?} is not `off` or an address like 127.0.0.1:9090 ({e})"),
                })?)
            };
        }
        let set = |slot: &mut Option<PathBuf>, v: &Option<PathBuf>| {
            if let Some(v) = v {
                *slot = Some(v.clone());
            }
        };
        if let Some(v) = &self.model {
            c.model = v.clone();
        }
        set(&mut c.ort_library, &self.ort_lib);
        set(&mut c.auth_token_file, &self.auth_token_file);
        set(&mut c.tls_cert, &self.tls_cert);
        set(&mut c.tls_key, &self.tls_key);
        for (slot, v) in [
            (&mut c.sessions, self.sessions),
            (&mut c.intra_threads, self.intra_threads),
            (&mut c.max_concurrent, self.max_concurrent),
            (&mut c.max_queue, self.max_queue),
        ] {
            if let Some(v) = v {
                *slot = v;
            }
        }
        if let Some(v) = self.max_message_mib {
            c.max_message_bytes = v << 20;
        }
        if let Some(v) = self.max_buffered_mib {
            c.max_buffered_bytes = v << 20;
        }
        for (slot, v) in [
            (&mut c.request_timeout_s, self.request_timeout_s),
            (&mut c.drain_timeout_s, self.drain_timeout_s),
            (&mut c.idle_timeout_s, self.idle_timeout_s),
            (&mut c.watchdog_grace_s, self.watchdog_grace_s),
        ] {
            if let Some(v) = v {
                *slot = v;
            }
        }
        c.reflection |= self.reflection;
        c.auth_exempt_health |= self.auth_exempt_health;
        c.validate()?;
        Ok(c)
    }
}

/// Run the command: serve until SIGTERM/SIGINT, then drain; the process exits after the drain
/// timeout even when a request is still running (its blocking task is abandoned, not awaited).
pub fn run(args: &Args) -> anyhow::Result<()> {
    let config = args.serve.resolve()?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    let r = rt.block_on(async move {
        let mut server =
            crownsmith_server::start(config, crownsmith_server::shutdown_signal()).await?;
        eprintln!(
            "crownsmith: gRPC on {} (metrics: {}); loading the model…",
            server.grpc_addr,
            server
                .metrics_addr
                .map_or("off".to_string(), |a| format!("http://{a}/metrics"))
        );
        if let Err(e) = server.ready().await {
            let _ = server.shutdown().await;
            anyhow::bail!("the model could not be loaded: {e}");
        }
        eprintln!("crownsmith: SERVING");
        server.wait().await?;
        eprintln!("crownsmith: drained, bye");
        Ok(())
    });
    // Dropping the runtime would wait for every blocking task (a generation still running):
    // give them a moment to see their cancel flag, then exit regardless.
    rt.shutdown_timeout(Duration::from_secs(2));
    r
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        serve: ServeArgs,
    }

    #[test]
    fn flags_override_file_which_overrides_defaults() {
        let dir = tempfile::tempdir().expect("tempdir");
        let f = dir.path().join("c.toml");
        std::fs::write(
            &f,
            "listen = \"0.0.0.0:6000\"\nmax_queue = 3\nsessions = 4\n",
        )
        .expect("write");
        let cli = Cli::try_parse_from([
            "x",
            "--config",
            f.to_str().expect("utf8"),
            "--sessions",
            "1",
            "--metrics-listen",
            "off",
            "--reflection",
        ])
        .expect("parse");
        let c = cli.serve.resolve().expect("resolve");
        assert_eq!(c.listen.port(), 6000);
        assert_eq!(c.max_queue, 3);
        assert_eq!(c.sessions, 1);
        assert_eq!(c.metrics_listen, None);
        assert_eq!(c.max_message_bytes, 64 << 20);
        assert!(c.reflection);
    }

    #[test]
    fn zero_sessions_is_refused() {
        let cli = Cli::try_parse_from(["x", "--sessions", "0"]).expect("parse");
        let err = cli.serve.resolve().unwrap_err().to_string();
        assert!(err.contains("sessions"), "{err}");
    }
}
