//! crownsmith-server: the gRPC service (`crownsmith.v1.Crownsmith`) around `crownsmith-pipeline`.
//!
//! What it adds to the pipeline: `grpc.health.v1` (NOT_SERVING until the model is loaded and
//! warmed, NOT_SERVING again while draining or while every slot is stuck), optional server
//! reflection, optional TLS and bearer-token authentication, idle-connection timeouts, a
//! watchdog over running work, Prometheus metrics on an HTTP
//! port, a concurrency limit with a bounded queue (RESOURCE_EXHAUSTED beyond it), explicit
//! message-size limits (64 MiB by default, both directions), a byte budget on the request
//! messages held in memory at once, reserved before they are read ([`budget`]), deadlines (the client's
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
pub mod auth;
pub mod budget;
pub mod config;
mod convert;
pub mod idle;
pub mod metrics;
pub mod oversize;
mod service;
pub mod watchdog;

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::Duration;

use crownsmith_model::{Model, ModelOptions};
use tokio::sync::{oneshot, watch};
use tonic_health::ServingStatus;

pub use config::{ConfigError, ServerConfig};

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
    /// The configuration names a file that cannot be used (token, TLS certificate or key).
    #[error("{0}")]
    Config(#[from] ConfigError),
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
    pub(crate) draining: AtomicBool,
    pub(crate) watchdog: Arc<watchdog::Watchdog>,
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

/// Sets `status` for the whole server (`""`) and for [`SERVICE_NAME`].
async fn set_health(health: &tonic_health::server::HealthReporter, status: ServingStatus) {
    health.set_service_status("", status).await;
    health.set_service_status(SERVICE_NAME, status).await;
}

/// The bound listeners (step 1 of [`start`]).
struct Bound {
    grpc: tokio::net::TcpListener,
    grpc_addr: SocketAddr,
    metrics: Option<tokio::net::TcpListener>,
    metrics_addr: Option<SocketAddr>,
}

async fn bind(config: &ServerConfig) -> Result<Bound, ServerError> {
    let grpc = tokio::net::TcpListener::bind(config.listen)
        .await
        .map_err(|source| ServerError::Bind {
            addr: config.listen,
            source,
        })?;
    let grpc_addr = grpc.local_addr().map_err(|source| ServerError::Bind {
        addr: config.listen,
        source,
    })?;
    let metrics = match config.metrics_listen {
        Some(addr) => Some(
            metrics::bind(addr)
                .await
                .map_err(|source| ServerError::Bind { addr, source })?,
        ),
        None => None,
    };
    let metrics_addr = metrics.as_ref().and_then(|l| l.local_addr().ok());
    Ok(Bound {
        grpc,
        grpc_addr,
        metrics,
        metrics_addr,
    })
}

/// Loads and warms the model in the background (step 3 of [`start`]); health turns SERVING when
/// it is ready, unless the server is draining by then.
fn load_model_in_background(
    state: Arc<AppState>,
    health: tonic_health::server::HealthReporter,
    ready_tx: watch::Sender<Option<Result<(), String>>>,
) {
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
                if !state.draining.load(Ordering::Acquire) {
                    set_health(&health, ServingStatus::Serving).await;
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

/// The watchdog loop (see [`watchdog`]): every second (or every half grace when the grace is
/// shorter), cancel overdue work, report stuck work, and hold health at NOT_SERVING while every
/// slot is stuck.
fn spawn_watchdog(state: Arc<AppState>, health: tonic_health::server::HealthReporter) {
    tokio::spawn(async move {
        let grace = Duration::from_secs_f64(state.config.watchdog_grace_s);
        let mut tick = tokio::time::interval(
            (grace / 2).clamp(Duration::from_millis(5), Duration::from_secs(1)),
        );
        let mut wedged = false;
        loop {
            tick.tick().await;
            if state.draining.load(Ordering::Acquire) {
                return;
            }
            let s = state.watchdog.sweep(std::time::Instant::now(), grace);
            for id in &s.newly_stuck {
                tracing::error!(
                    request_id = %id,
                    grace_s = grace.as_secs_f64(),
                    "request still running past its deadline + grace: its slot stays taken until it ends"
                );
            }
            state.metrics.stuck.set(s.stuck as i64);
            let now_wedged = s.stuck >= state.admission.capacity();
            if now_wedged != wedged && state.pipeline.get().is_some() {
                wedged = now_wedged;
                if wedged {
                    tracing::error!(
                        stuck = s.stuck,
                        "every processing slot is stuck: NOT_SERVING"
                    );
                    set_health(&health, ServingStatus::NotServing).await;
                } else {
                    tracing::warn!("stuck requests ended: SERVING again");
                    set_health(&health, ServingStatus::Serving).await;
                }
            }
        }
    });
}

/// Binds the listeners, starts serving (health NOT_SERVING) and loads the model in the
/// background; health turns SERVING once it is loaded and warm. `shutdown` starts the drain;
/// after `drain_timeout_s` the server ends whatever is still running (its work is cancelled).
///
/// # Errors
/// [`ServerError`]: an address cannot be bound, the token or TLS files cannot be read, the
/// transport cannot be set up.
pub async fn start(
    config: ServerConfig,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<RunningServer, ServerError> {
    let metrics = metrics::Metrics::new()?;
    let token = config.auth_token()?;
    let tls = config.tls_pem()?;
    let bound = bind(&config).await?;
    let state = Arc::new(AppState {
        admission: admission::Admission::new(
            config.max_concurrent,
            config.max_queue,
            metrics.clone(),
        ),
        config: config.clone(),
        pipeline: OnceLock::new(),
        metrics: metrics.clone(),
        draining: AtomicBool::new(false),
        watchdog: Arc::new(watchdog::Watchdog::default()),
    });
    let (health, health_service) = tonic_health::server::health_reporter();
    set_health(&health, ServingStatus::NotServing).await;

    // Shutdown fan-out: the caller's future and RunningServer::shutdown both trigger the drain.
    let (tx_stop, rx_stop) = oneshot::channel::<()>();
    let (drain_tx, drain_rx) = watch::channel(false);
    tokio::spawn(async move {
        tokio::select! {
            _ = shutdown => {},
            _ = rx_stop => {},
        }
        let _ = drain_tx.send(true);
    });
    if let Some(l) = bound.metrics {
        let m = metrics.clone();
        let stop = wait_drain(drain_rx.clone());
        tokio::spawn(async move {
            if let Err(e) = metrics::serve_metrics(l, m, stop).await {
                tracing::error!(error = %e, "metrics server failed");
            }
        });
    }
    let (ready_tx, ready_rx) = watch::channel(None);
    load_model_in_background(Arc::clone(&state), health.clone(), ready_tx);
    spawn_watchdog(Arc::clone(&state), health.clone());
    let join = serve(
        Arc::clone(&state),
        bound.grpc,
        health,
        health_service,
        token,
        tls,
        drain_rx,
    )?;
    tracing::info!(grpc = %bound.grpc_addr, metrics = ?bound.metrics_addr, "listening");
    Ok(RunningServer {
        grpc_addr: bound.grpc_addr,
        metrics_addr: bound.metrics_addr,
        shutdown: Some(tx_stop),
        ready: ready_rx,
        join,
    })
}

async fn wait_drain(mut rx: watch::Receiver<bool>) {
    while !*rx.borrow() {
        if rx.changed().await.is_err() {
            break;
        }
    }
}

/// The gRPC server task (step 4 of [`start`]): services, limits, timeouts, TLS, the drain.
fn serve(
    state: Arc<AppState>,
    listener: tokio::net::TcpListener,
    health: tonic_health::server::HealthReporter,
    health_service: tonic_health::pb::health_server::HealthServer<
        impl tonic_health::pb::health_server::Health,
    >,
    token: Option<String>,
    tls: Option<config::TlsPem>,
    drain_rx: watch::Receiver<bool>,
) -> Result<tokio::task::JoinHandle<Result<(), ServerError>>, ServerError> {
    let config = &state.config;
    let reflection = if config.reflection {
        Some(
            tonic_reflection::server::Builder::configure()
                .register_encoded_file_descriptor_set(proto::FILE_DESCRIPTOR_SET)
                .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
                .build_v1()?,
        )
    } else {
        None
    };
    let limit = config.max_message_bytes;
    let svc = proto::crownsmith_server::CrownsmithServer::new(service::CrownsmithService {
        state: Arc::clone(&state),
    })
    .max_decoding_message_size(limit)
    .max_encoding_message_size(limit);
    let idle = Duration::from_secs_f64(config.idle_timeout_s);
    let mut builder = tonic::transport::Server::builder()
        .http2_keepalive_interval(Some(idle / 3))
        .http2_keepalive_timeout(Some((idle / 3).min(Duration::from_secs(20))));
    if let Some((cert, key)) = tls {
        builder = builder.tls_config(
            tonic::transport::ServerTlsConfig::new()
                .identity(tonic::transport::Identity::from_pem(cert, key)),
        )?;
    }
    let mut router = builder
        .layer(oversize::OversizeLayer)
        .layer(budget::BudgetLayer::new(config.max_buffered_bytes))
        .layer(auth::AuthLayer::new(token, config.auth_exempt_health))
        .add_service(health_service)
        .add_service(svc);
    if let Some(r) = reflection {
        router = router.add_service(r);
    }
    let drain = Duration::from_secs_f64(config.drain_timeout_s);
    let incoming = idle::incoming(listener, idle);
    Ok(tokio::spawn(async move {
        let stop = {
            let state = Arc::clone(&state);
            let rx = drain_rx.clone();
            async move {
                wait_drain(rx).await;
                state.draining.store(true, Ordering::Release);
                set_health(&health, ServingStatus::NotServing).await;
                tracing::info!("draining: refusing new connections, finishing in-flight requests");
            }
        };
        let server = router.serve_with_incoming_shutdown(incoming, stop);
        tokio::pin!(server);
        let r = tokio::select! {
            r = &mut server => r.map_err(ServerError::from),
            _ = async { wait_drain(drain_rx).await; tokio::time::sleep(drain).await } => {
                let n = state.watchdog.cancel_all();
                tracing::warn!(seconds = drain.as_secs_f64(), cancelled = n, "drain timeout: exiting with requests in flight (cancelled)");
                Ok(())
            }
        };
        // Let the clients read the last responses before the process exits (idle.rs).
        idle::wait_lingering(idle::LINGER).await;
        r
    }))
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
