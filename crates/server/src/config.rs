//! Server configuration: defaults < config file (TOML) < environment variables < flags.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// Everything the server needs to start. Every field has a default; see each field.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServerConfig {
    /// gRPC listen address (default `127.0.0.1:50051`; port 0 = any free port).
    pub listen: SocketAddr,
    /// Prometheus `/metrics` HTTP listen address; `None` disables it (default `127.0.0.1:9090`).
    pub metrics_listen: Option<SocketAddr>,
    /// Model directory holding `manifest.json` + the ONNX file (default `models/default`).
    pub model: PathBuf,
    /// ONNX Runtime library; `None` = `ORT_DYLIB_PATH`, then the project default.
    pub ort_library: Option<PathBuf>,
    /// ONNX Runtime sessions (concurrent inferences; default 2).
    pub sessions: usize,
    /// Intra-op threads per session (default 1).
    pub intra_threads: usize,
    /// Requests processed at once (default 2 = the cores of the reference machine).
    pub max_concurrent: usize,
    /// Requests allowed to wait for a slot; one more gets RESOURCE_EXHAUSTED (default 16).
    pub max_queue: usize,
    /// Largest gRPC message accepted or sent, bytes (default 64 MiB).
    pub max_message_bytes: usize,
    /// Server-side time limit of a request without a client deadline, seconds (default 60).
    pub request_timeout_s: f64,
    /// How long in-flight requests may run after SIGTERM/SIGINT before the server exits, seconds
    /// (default 30).
    pub drain_timeout_s: f64,
    /// Largest vertex count of one input mesh (default 5,000,000); checked from the header before
    /// allocating.
    pub max_mesh_vertices: usize,
    /// Largest face count of one input mesh (default 10,000,000).
    pub max_mesh_faces: usize,
}

impl Default for ServerConfig {
    fn default() -> Self {
        ServerConfig {
            listen: SocketAddr::from(([127, 0, 0, 1], 50051)),
            metrics_listen: Some(SocketAddr::from(([127, 0, 0, 1], 9090))),
            model: PathBuf::from("models/default"),
            ort_library: None,
            sessions: 2,
            intra_threads: 1,
            max_concurrent: 2,
            max_queue: 16,
            max_message_bytes: 64 << 20,
            request_timeout_s: 60.0,
            drain_timeout_s: 30.0,
            max_mesh_vertices: 5_000_000,
            max_mesh_faces: 10_000_000,
        }
    }
}

/// A configuration problem; the message names the file or flag.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The config file could not be read.
    #[error("cannot read config file {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The config file is not valid TOML for [`ServerConfig`].
    #[error("config file {path}: {reason}; see `crownsmith serve --help` for the keys")]
    Parse {
        /// The file.
        path: PathBuf,
        /// Parser message (key and line).
        reason: String,
    },
    /// A value is out of range.
    #[error("config `{key}`: {reason}")]
    Invalid {
        /// The key / flag.
        key: &'static str,
        /// Why.
        reason: String,
    },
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
    /// Time limit of a request without a client deadline, seconds [default: 60].
    #[arg(long, env = "CROWNSMITH_REQUEST_TIMEOUT_S")]
    pub request_timeout_s: Option<f64>,
    /// Drain time after SIGTERM/SIGINT, seconds [default: 30].
    #[arg(long, env = "CROWNSMITH_DRAIN_TIMEOUT_S")]
    pub drain_timeout_s: Option<f64>,
}

impl ServeArgs {
    /// Builds the configuration: defaults, then the config file, then flags/env.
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
        if let Some(v) = &self.model {
            c.model = v.clone();
        }
        if let Some(v) = &self.ort_lib {
            c.ort_library = Some(v.clone());
        }
        if let Some(v) = self.sessions {
            c.sessions = v;
        }
        if let Some(v) = self.intra_threads {
            c.intra_threads = v;
        }
        if let Some(v) = self.max_concurrent {
            c.max_concurrent = v;
        }
        if let Some(v) = self.max_queue {
            c.max_queue = v;
        }
        if let Some(v) = self.max_message_mib {
            c.max_message_bytes = v << 20;
        }
        if let Some(v) = self.request_timeout_s {
            c.request_timeout_s = v;
        }
        if let Some(v) = self.drain_timeout_s {
            c.drain_timeout_s = v;
        }
        c.validate()?;
        Ok(c)
    }
}

impl ServerConfig {
    /// Reads a TOML config file (unknown keys are an error).
    pub fn from_file(path: &Path) -> Result<ServerConfig, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let c: ServerConfig = toml::from_str(&text).map_err(|e| ConfigError::Parse {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        c.validate()?;
        Ok(c)
    }

    /// Checks ranges.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let pos = |key: &'static str, v: usize| {
            if v == 0 {
                Err(ConfigError::Invalid {
                    key,
                    reason: "must be ≥ 1".into(),
                })
            } else {
                Ok(())
            }
        };
        pos("sessions", self.sessions)?;
        pos("intra_threads", self.intra_threads)?;
        pos("max_concurrent", self.max_concurrent)?;
        pos("max_mesh_vertices", self.max_mesh_vertices)?;
        pos("max_mesh_faces", self.max_mesh_faces)?;
        if self.max_message_bytes < (1 << 20) {
            return Err(ConfigError::Invalid {
                key: "max_message_bytes",
                reason: format!("{} is under 1 MiB", self.max_message_bytes),
            });
        }
        for (key, v) in [
            ("request_timeout_s", self.request_timeout_s),
            ("drain_timeout_s", self.drain_timeout_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(ConfigError::Invalid {
                    key,
                    reason: format!("{v} is not a positive number of seconds"),
                });
            }
        }
        Ok(())
    }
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
        ])
        .expect("parse");
        let c = cli.serve.resolve().expect("resolve");
        assert_eq!(c.listen.port(), 6000);
        assert_eq!(c.max_queue, 3);
        assert_eq!(c.sessions, 1);
        assert_eq!(c.metrics_listen, None);
        assert_eq!(c.max_message_bytes, 64 << 20);
    }

    #[test]
    fn unknown_key_in_file_is_an_error_naming_the_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        let f = dir.path().join("c.toml");
        std::fs::write(&f, "lisen = \"0.0.0.0:6000\"\n").expect("write");
        let err = ServerConfig::from_file(&f).unwrap_err().to_string();
        assert!(err.contains("c.toml") && err.contains("lisen"), "{err}");
    }

    #[test]
    fn the_example_config_file_parses_to_the_defaults() {
        let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("crownsmith.example.toml");
        assert_eq!(
            ServerConfig::from_file(&p).expect("example parses"),
            ServerConfig::default()
        );
    }

    #[test]
    fn zero_sessions_is_refused() {
        let cli = Cli::try_parse_from(["x", "--sessions", "0"]).expect("parse");
        let err = cli.serve.resolve().unwrap_err().to_string();
        assert!(err.contains("sessions"), "{err}");
    }
}
