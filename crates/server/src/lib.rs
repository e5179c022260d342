//! crownsmith-server: the gRPC service (`crownsmith.v1.Crownsmith`) around `crownsmith-pipeline`.
//!
//! What it adds to the pipeline: `grpc.health.v1` (NOT_SERVING until the model is loaded and
//! warmed, NOT_SERVING again while draining), server reflection, Prometheus metrics on an HTTP
//! port, a concurrency limit with a bounded queue (RESOURCE_EXHAUSTED beyond it), explicit
//! message-size limits (64 MiB by default, both directions), deadlines (the client's
//! `grpc-timeout`, else `request_timeout_s` → DEADLINE_EXCEEDED), and a graceful drain on
//! SIGTERM/SIGINT. Handlers only convert messages and map errors to status codes.
//!
//! ```no_run
//! # async fn f() -> Result<(), crownsmith_server::ServerError> {
//! let config = crownsmith_server::ServerConfig::default();
//! crownsmith_server::run(config, crownsmith_server::shutdown_signal()).await
//! # }
//! ```
#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod admission;
pub mod config;
mod convert;
pub mod metrics;
pub mod oversize;
mod service;

use std::net::SocketAddr;
use std::sync::{Arc, OnceLock};
use std::time::Duration;

use crownsmith_model::{Model, ModelOptions};
use tokio::sync::{oneshot, watch};
use tokio_stream::wrappers::TcpListenerStream;
use tonic_health::ServingStatus;

pub use config::{ConfigError, ServeArgs, ServerConfig};

/// Generated protobuf and gRPC code of `proto/crownsmith/v1/crownsmith.proto`.
#[allow(missing_docs, clippy::all)]
pub mod proto {
    tonic::include_proto!("crownsmith.v1");
    /// Encoded file descriptor set (for reflection).
    pub const FILE_DESCRIPTOR_SET: &[u8] =
        tonic::include_file_descriptor_set!("crownsmith_descriptor");
}

/// The fully-qualified service name, as health and reflection list it.
pub const SERVICE_NAME: &str = "crownsmith.v1.Crownsmith";

/// Errors that stop the server.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    /// An address could not be bound.
    #[error("cannot listen on {addr}: {source}; pick a free port with --listen / --metrics-listen")]
    Bind {
        /// The address.
        addr: SocketAddr,
        /// OS error.
        source: std::io::Error,
    },
    /// The model could not be loaded.
    #[error("model: {0}")]
    Model(#[from] crownsmith_model::ModelError),
    /// The gRPC transport failed.
    #[error("gRPC transport: {0}")]
    Transport(#[from] tonic::transport::Error),
    /// Reflection could not be built.
    #[error("reflection: {0}")]
    Reflection(#[from] tonic_reflection::server::Error),
    /// Metrics registry failed.
    #[error("metrics: {0}")]
    Metrics(#[from] prometheus::Error),
    /// The server task ended abnormally.
    #[error("server task: {0}")]
    Task(String),
}

/// State shared by all handlers.
pub(crate) struct AppState {
    pub(crate) config: ServerConfig,
    pub(crate) pipeline: OnceLock<Arc<crownsmith_pipeline::Pipeline>>,
    pub(crate) admission: admission::Admission,
    pub(crate) metrics: metrics::Metrics,
    pub(crate) draining: std::sync::atomic::AtomicBool,
}

/// A started server (see [`start`]).
pub struct RunningServer {
    /// The bound gRPC address (useful with port 0).
    pub grpc_addr: SocketAddr,
    /// The bound metrics address, if enabled.
    pub metrics_addr: Option<SocketAddr>,
    shutdown: Option<oneshot::Sender<()>>,
    ready: watch::Receiver<Option<Result<(), String>>>,
    join: tokio::task::JoinHandle<Result<(), ServerError>>,
}

impl RunningServer {
    /// Waits until the model is loaded and warmed (health SERVING), or its load failed.
    pub async fn ready(&mut self) -> Result<(), String> {
        loop {
            if let Some(r) = self.ready.borrow().clone() {
                return r;
            }
            if self.ready.changed().await.is_err() {
                return Err("server stopped before the model was ready".into());
            }
        }
    }

    /// Starts the graceful drain (as SIGTERM does) and waits for the server to exit.
    pub async fn shutdown(mut self) -> Result<(), ServerError> {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
        self.join
            .await
            .map_err(|e| ServerError::Task(e.to_string()))?
    }

    /// Waits for the server to exit on its own (after its shutdown future resolved).
    pub async fn wait(self) -> Result<(), ServerError> {
        self.join
            .await
            .map_err(|e| ServerError::Task(e.to_string()))?
    }
}

/// Resolves on SIGTERM or SIGINT (Ctrl-C).
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => tracing::info!("SIGINT: draining"),
        _ = term => tracing::info!("SIGTERM: draining"),
    }
}

/// Installs the global `tracing` subscriber: text or JSON lines, filter from `RUST_LOG` when
/// set, else `level`. Does nothing when one is already installed.
pub fn init_logging(json: bool, level: &str) {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(level));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    let _ = if json {
        builder.json().try_init()
    } else {
        builder.try_init()
    };
}

/// Binds the listeners, starts serving (health NOT_SERVING) and loads the model in the
/// background; health turns SERVING once it is loaded and warm. `shutdown` starts the drain.
pub async fn start(
    config: ServerConfig,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<RunningServer, ServerError> {
    let metrics = metrics::Metrics::new()?;
    let listener = tokio::net::TcpListener::bind(config.listen)
        .await
        .map_err(|source| ServerError::Bind {
            addr: config.listen,
            source,
        })?;
    let grpc_addr = listener.local_addr().map_err(|source| ServerError::Bind {
        addr: config.listen,
        source,
    })?;
    let metrics_listener = match config.metrics_listen {
        Some(addr) => Some(
            metrics::bind(addr)
                .await
                .map_err(|source| ServerError::Bind { addr, source })?,
        ),
        None => None,
    };
    let metrics_addr = metrics_listener.as_ref().and_then(|l| l.local_addr().ok());

    let state = Arc::new(AppState {
        admission: admission::Admission::new(
            config.max_concurrent,
            config.max_queue,
            metrics.clone(),
        ),
        config: config.clone(),
        pipeline: OnceLock::new(),
        metrics: metrics.clone(),
        draining: std::sync::atomic::AtomicBool::new(false),
    });

    let (health, health_service) = tonic_health::server::health_reporter();
    health
        .set_service_status("", ServingStatus::NotServing)
        .await;
    health
        .set_service_status(SERVICE_NAME, ServingStatus::NotServing)
        .await;

    let reflection = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(proto::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()?;

    let limit = config.max_message_bytes;
    let svc = proto::crownsmith_server::CrownsmithServer::new(service::CrownsmithService {
        state: Arc::clone(&state),
    })
    .max_decoding_message_size(limit)
    .max_encoding_message_size(limit);

    // Shutdown fan-out: the caller's future and RunningServer::shutdown both trigger the drain.
    let (tx_stop, rx_stop) = oneshot::channel::<()>();
    let (drain_tx, drain_rx) = watch::channel(false);
    {
        let drain_tx = drain_tx.clone();
        tokio::spawn(async move {
            tokio::select! {
                _ = shutdown => {},
                _ = rx_stop => {},
            }
            let _ = drain_tx.send(true);
        });
    }
    let wait_drain = |mut rx: watch::Receiver<bool>| async move {
        while !*rx.borrow() {
            if rx.changed().await.is_err() {
                break;
            }
        }
    };

    if let Some(l) = metrics_listener {
        let m = metrics.clone();
        let stop = wait_drain(drain_rx.clone());
        tokio::spawn(async move {
            if let Err(e) = metrics::serve_metrics(l, m, stop).await {
                tracing::error!(error = %e, "metrics server failed");
            }
        });
    }

    // Model load in the background; health flips to SERVING when done.
    let (ready_tx, ready_rx) = watch::channel(None);
    {
        let state = Arc::clone(&state);
        let health = health.clone();
        tokio::spawn(async move {
            let cfg = state.config.clone();
            let loaded = tokio::task::spawn_blocking(move || {
                Model::load(
                    &cfg.model,
                    &ModelOptions {
                        ort_library: cfg.ort_library.clone(),
                        sessions: cfg.sessions,
                        intra_threads: cfg.intra_threads,
                        warm_up: true,
                    },
                )
            })
            .await;
            match loaded {
                Ok(Ok(model)) => {
                    let m = state.metrics.model_loaded.with_label_values(&[
                        model.manifest().name.as_str(),
                        model.manifest().version.as_str(),
                    ]);
                    m.set(1.0);
                    let _ = state
                        .pipeline
                        .set(Arc::new(crownsmith_pipeline::Pipeline::new(Arc::new(
                            model,
                        ))));
                    if !state.draining.load(std::sync::atomic::Ordering::Acquire) {
                        health.set_service_status("", ServingStatus::Serving).await;
                        health
                            .set_service_status(SERVICE_NAME, ServingStatus::Serving)
                            .await;
                    }
                    tracing::info!("SERVING");
                    let _ = ready_tx.send(Some(Ok(())));
                }
                Ok(Err(e)) => {
                    tracing::error!(error = %e, "model load failed; staying NOT_SERVING");
                    let _ = ready_tx.send(Some(Err(e.to_string())));
                }
                Err(e) => {
                    let _ = ready_tx.send(Some(Err(format!("model load task: {e}"))));
                }
            }
        });
    }

    let drain = Duration::from_secs_f64(config.drain_timeout_s);
    let join = {
        let state = Arc::clone(&state);
        let health = health.clone();
        let drain_rx2 = drain_rx.clone();
        tokio::spawn(async move {
            let stop = {
                let state = Arc::clone(&state);
                let rx = drain_rx2.clone();
                async move {
                    wait_drain(rx).await;
                    state
                        .draining
                        .store(true, std::sync::atomic::Ordering::Release);
                    health
                        .set_service_status("", ServingStatus::NotServing)
                        .await;
                    health
                        .set_service_status(SERVICE_NAME, ServingStatus::NotServing)
                        .await;
                    tracing::info!(
                        "draining: refusing new connections, finishing in-flight requests"
                    );
                }
            };
            let server = tonic::transport::Server::builder()
                .layer(oversize::OversizeLayer)
                .add_service(health_service)
                .add_service(reflection)
                .add_service(svc)
                .serve_with_incoming_shutdown(TcpListenerStream::new(listener), stop);
            tokio::pin!(server);
            tokio::select! {
                r = &mut server => r.map_err(ServerError::from),
                _ = async { wait_drain(drain_rx2).await; tokio::time::sleep(drain).await } => {
                    tracing::warn!(seconds = drain.as_secs_f64(), "drain timeout: exiting with requests in flight");
                    Ok(())
                }
            }
        })
    };
    tracing::info!(grpc = %grpc_addr, metrics = ?metrics_addr, "listening");
    Ok(RunningServer {
        grpc_addr,
        metrics_addr,
        shutdown: Some(tx_stop),
        ready: ready_rx,
        join,
    })
}

/// Starts the server and runs it until `shutdown` resolves and the drain ends. Fails when the
/// model cannot be loaded.
pub async fn run(
    config: ServerConfig,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<(), ServerError> {
    let mut server = start(config, shutdown).await?;
    if let Err(e) = server.ready().await {
        let _ = server.shutdown().await;
        return Err(ServerError::Task(format!("model not loaded: {e}")));
    }
    server.wait().await
}

/// Connects a client with the message limits raised to `max_message_bytes` both ways.
pub async fn connect(
    endpoint: String,
    max_message_bytes: usize,
) -> Result<
    proto::crownsmith_client::CrownsmithClient<tonic::transport::Channel>,
    tonic::transport::Error,
> {
    let channel = tonic::transport::Endpoint::from_shared(endpoint)?
        .tcp_nodelay(true)
        .connect()
        .await?;
    Ok(proto::crownsmith_client::CrownsmithClient::new(channel)
        .max_decoding_message_size(max_message_bytes)
        .max_encoding_message_size(max_message_bytes))
}
