//! Server configuration: defaults < config file (TOML) < environment variables < flags.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use crownsmith_pipeline::{AdaptOptions, ConflictPolicy, Material};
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
    /// GenerateCrown request messages held in memory at once, bytes in all (default 256 MiB;
    /// at least `max_message_bytes`): a message's size is reserved from its 5-byte prefix before
    /// it is read, a request that does not fit waits unread (flow control) until others are
    /// answered; see the `budget` module.
    pub max_buffered_bytes: u64,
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
    /// Serve `grpc.reflection.v1` (default false: the API is described by the .proto file).
    pub reflection: bool,
    /// File holding the bearer token every RPC must send as `authorization: Bearer <token>`
    /// (surrounding whitespace ignored); `None` = no authentication (default). Use it with TLS:
    /// over plain TCP the token crosses the network readable.
    pub auth_token_file: Option<PathBuf>,
    /// Let `grpc.health.v1` answer without the token (for orchestrator probes that cannot send
    /// metadata; default false).
    pub auth_exempt_health: bool,
    /// PEM certificate chain for TLS; with `tls_key`, the server speaks only TLS (default none).
    pub tls_cert: Option<PathBuf>,
    /// PEM private key for TLS.
    pub tls_key: Option<PathBuf>,
    /// A connection that carries no byte either way for this long is closed, seconds (default
    /// 120). Also bounds a client that connects and never sends its headers. HTTP/2 keepalive
    /// pings go out every third of it, so a connection waiting for a long request stays open.
    pub idle_timeout_s: f64,
    /// A request still running this long after its deadline is reported as stuck; while every
    /// slot is stuck, health is NOT_SERVING, seconds (default 30). The watchdog looks every
    /// second, or every half grace when that is shorter.
    pub watchdog_grace_s: f64,
    /// Defaults of the adaptation stage for requests that leave its fields unset (`[adapt]`).
    pub adapt: AdaptConfig,
}

/// `[adapt]`: server-side defaults of adaptation; a request's fields override them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdaptConfig {
    /// Adapt unless the request sets `skip_adaptation` (default true).
    pub enabled: bool,
    /// Material when the request leaves it unspecified: `zirconia` (default),
    /// `lithium-disilicate`, `pmma`.
    pub material: Material,
    /// Minimum wall, mm, overriding the material's (default none).
    pub min_thickness_mm: Option<f64>,
    /// Occlusal target band, mm (default `[0.0, 0.02]`).
    pub occlusal_target_mm: [f64; 2],
    /// Proximal target band, mm (default `[-0.02, 0.0]`).
    pub proximal_target_mm: [f64; 2],
    /// `keep-thickness` (default) or `keep-contact`.
    pub policy: ConflictPolicy,
    /// Largest move of the anatomy, mm (default 2.5); deeper overlaps are reported.
    pub max_move_mm: f64,
    /// An open occlusal contact at most this far beyond the band is raised into contact, mm
    /// (default 1.5, range 0–2; 0 = never raise); wider gaps are reported.
    pub occlusal_reach_mm: f64,
    /// The occlusal reach for incisors and canines (FDI position 1–3), mm (default 0, range
    /// 0–2: an open anterior bite is reported, not raised); the smaller of the two applies.
    pub anterior_occlusal_reach_mm: f64,
    /// Scale the height of a crown deeper in the antagonist than `max_move_mm` to fit the bite
    /// (default true).
    pub fit_height: bool,
}

impl Default for AdaptConfig {
    fn default() -> Self {
        let d = AdaptOptions::default();
        AdaptConfig {
            enabled: true,
            material: Material::default(),
            min_thickness_mm: None,
            occlusal_target_mm: [d.occlusal_min_mm, d.occlusal_max_mm],
            proximal_target_mm: [d.proximal_min_mm, d.proximal_max_mm],
            policy: ConflictPolicy::default(),
            max_move_mm: d.max_move_mm,
            occlusal_reach_mm: d.occlusal_reach_mm,
            anterior_occlusal_reach_mm: d.anterior_occlusal_reach_mm,
            fit_height: d.fit_height,
        }
    }
}

impl AdaptConfig {
    /// The adaptation options these defaults give.
    pub fn options(&self) -> AdaptOptions {
        AdaptOptions {
            enabled: self.enabled,
            occlusal_min_mm: self.occlusal_target_mm[0],
            occlusal_max_mm: self.occlusal_target_mm[1],
            proximal_min_mm: self.proximal_target_mm[0],
            proximal_max_mm: self.proximal_target_mm[1],
            policy: self.policy,
            max_move_mm: self.max_move_mm,
            occlusal_reach_mm: self.occlusal_reach_mm,
            anterior_occlusal_reach_mm: self.anterior_occlusal_reach_mm,
            fit_height: self.fit_height,
            ..AdaptOptions::default()
        }
    }

    /// The minimum wall, mm.
    pub fn min_thickness_mm(&self) -> f64 {
        self.min_thickness_mm
            .unwrap_or_else(|| self.material.min_thickness_mm())
    }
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
            max_buffered_bytes: 256 << 20,
            request_timeout_s: 60.0,
            drain_timeout_s: 30.0,
            max_mesh_vertices: 5_000_000,
            max_mesh_faces: 10_000_000,
            reflection: false,
            auth_token_file: None,
            auth_exempt_health: false,
            tls_cert: None,
            tls_key: None,
            idle_timeout_s: 120.0,
            watchdog_grace_s: 30.0,
            adapt: AdaptConfig::default(),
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
    /// A file named by the configuration (token, certificate, key) could not be read.
    #[error("config `{key}`: cannot read {path}: {source}")]
    File {
        /// The key.
        key: &'static str,
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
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
        if self.max_buffered_bytes < self.max_message_bytes as u64 {
            return Err(ConfigError::Invalid {
                key: "max_buffered_bytes",
                reason: format!(
                    "{} is less than max_message_bytes ({}): one largest message must fit; raise it",
                    self.max_buffered_bytes, self.max_message_bytes
                ),
            });
        }
        if self.tls_cert.is_some() != self.tls_key.is_some() {
            return Err(ConfigError::Invalid {
                key: "tls_cert",
                reason: "tls_cert and tls_key go together: set both or neither".into(),
            });
        }
        for (key, v) in [
            ("request_timeout_s", self.request_timeout_s),
            ("drain_timeout_s", self.drain_timeout_s),
            ("idle_timeout_s", self.idle_timeout_s),
            ("watchdog_grace_s", self.watchdog_grace_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(ConfigError::Invalid {
                    key,
                    reason: format!("{v} is not a positive number of seconds"),
                });
            }
        }
        if let Err((field, reason)) = self.adapt.options().validate() {
            return Err(ConfigError::Invalid {
                key: match field {
                    "occlusal_min_mm" | "occlusal_max_mm" => "adapt.occlusal_target_mm",
                    "proximal_min_mm" | "proximal_max_mm" => "adapt.proximal_target_mm",
                    "occlusal_reach_mm" => "adapt.occlusal_reach_mm",
                    "anterior_occlusal_reach_mm" => "adapt.anterior_occlusal_reach_mm",
                    "max_move_mm" => "adapt.max_move_mm",
                    _ => "adapt",
                },
                reason,
            });
        }
        let t = self.adapt.min_thickness_mm();
        if !(t.is_finite() && (0.0..=3.0).contains(&t)) {
            return Err(ConfigError::Invalid {
                key: "adapt.min_thickness_mm",
                reason: format!("{t} mm is not in 0–3 mm"),
            });
        }
        Ok(())
    }
}

/// A PEM certificate chain and its private key, as read from `tls_cert` / `tls_key`.
pub type TlsPem = (Vec<u8>, Vec<u8>);

impl ServerConfig {
    /// The bearer token from `auth_token_file` (trimmed), `None` without one.
    ///
    /// # Errors
    /// [`ConfigError::File`] when the file cannot be read, [`ConfigError::Invalid`] when it is
    /// empty.
    pub fn auth_token(&self) -> Result<Option<String>, ConfigError> {
        let Some(path) = &self.auth_token_file else {
            return Ok(None);
        };
        let t = std::fs::read_to_string(path).map_err(|source| ConfigError::File {
            key: "auth_token_file",
            path: path.clone(),
            source,
        })?;
        let t = t.trim();
        if t.is_empty() {
            return Err(ConfigError::Invalid {
                key: "auth_token_file",
                reason: format!("{} is empty", path.display()),
            });
        }
        Ok(Some(t.to_string()))
    }

    /// The TLS certificate chain and key (PEM), `None` without TLS.
    ///
    /// # Errors
    /// [`ConfigError::File`] when a file cannot be read.
    pub fn tls_pem(&self) -> Result<Option<TlsPem>, ConfigError> {
        let (Some(c), Some(k)) = (&self.tls_cert, &self.tls_key) else {
            return Ok(None);
        };
        let read = |key, p: &PathBuf| {
            std::fs::read(p).map_err(|source| ConfigError::File {
                key,
                path: p.clone(),
                source,
            })
        };
        Ok(Some((read("tls_cert", c)?, read("tls_key", k)?)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
    fn an_occlusal_reach_out_of_range_names_its_key() {
        let c = ServerConfig {
            adapt: AdaptConfig {
                occlusal_reach_mm: 2.5,
                ..AdaptConfig::default()
            },
            ..ServerConfig::default()
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("adapt.occlusal_reach_mm"), "{e}");
        let c = ServerConfig {
            adapt: AdaptConfig {
                anterior_occlusal_reach_mm: 3.0,
                ..AdaptConfig::default()
            },
            ..ServerConfig::default()
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("adapt.anterior_occlusal_reach_mm"), "{e}");
    }

    #[test]
    fn tls_needs_both_files_and_the_token_file_must_not_be_empty() {
        let c = ServerConfig {
            tls_cert: Some("c.pem".into()),
            ..ServerConfig::default()
        };
        assert!(c.validate().unwrap_err().to_string().contains("tls_key"));
        let dir = tempfile::tempdir().expect("tempdir");
        let f = dir.path().join("token");
        std::fs::write(&f, " \n").expect("write");
        let c = ServerConfig {
            auth_token_file: Some(f.clone()),
            ..ServerConfig::default()
        };
        assert!(c.auth_token().unwrap_err().to_string().contains("empty"));
        std::fs::write(&f, "abc\n").expect("write");
        assert_eq!(c.auth_token().expect("token").as_deref(), Some("abc"));
    }
}
