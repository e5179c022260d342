//! Prometheus metrics, served as text on `GET /metrics`.
//!
//! Names: `crownsmith_requests_total{method, code, model, version}`,
//! `crownsmith_stage_seconds{stage, model, version}` (validate, context, queue, infer, dpsr, mesh,
//! finish, qa, encode, total), `crownsmith_in_flight`, `crownsmith_queue_depth`,
//! `crownsmith_model_loaded{model, version}`, `crownsmith_stuck_requests` (running past their
//! deadline + `watchdog_grace_s`).

use std::net::SocketAddr;

use prometheus::{
    Encoder, GaugeVec, HistogramOpts, HistogramVec, IntCounterVec, IntGauge, Opts, Registry,
    TextEncoder,
};

/// The server's metrics.
#[derive(Clone)]
pub struct Metrics {
    registry: Registry,
    /// Requests by method and gRPC code.
    pub requests: IntCounterVec,
    /// Per-stage durations, seconds.
    pub stages: HistogramVec,
    /// Requests being processed.
    pub in_flight: IntGauge,
    /// Requests waiting for a slot.
    pub queue_depth: IntGauge,
    /// 1 while a model is loaded and warm.
    pub model_loaded: GaugeVec,
    /// Requests running past their deadline + the watchdog grace.
    pub stuck: IntGauge,
}

impl Metrics {
    /// Creates and registers the metrics.
    pub fn new() -> Result<Metrics, prometheus::Error> {
        let registry = Registry::new();
        let requests = IntCounterVec::new(
            Opts::new(
                "crownsmith_requests_total",
                "gRPC requests by method and status code",
            ),
            &["method", "code", "model", "version"],
        )?;
        let buckets = vec![
            0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0,
        ];
        let stages = HistogramVec::new(
            HistogramOpts::new(
                "crownsmith_stage_seconds",
                "Duration of each pipeline stage, seconds",
            )
            .buckets(buckets),
            &["stage", "model", "version"],
        )?;
        let in_flight = IntGauge::new("crownsmith_in_flight", "Requests being processed")?;
        let queue_depth = IntGauge::new(
            "crownsmith_queue_depth",
            "Requests waiting for a processing slot",
        )?;
        let model_loaded = GaugeVec::new(
            Opts::new(
                "crownsmith_model_loaded",
                "1 while the model is loaded and warmed up",
            ),
            &["model", "version"],
        )?;
        let stuck = IntGauge::new(
            "crownsmith_stuck_requests",
            "Requests still running past their deadline + watchdog_grace_s",
        )?;
        registry.register(Box::new(stuck.clone()))?;
        registry.register(Box::new(requests.clone()))?;
        registry.register(Box::new(stages.clone()))?;
        registry.register(Box::new(in_flight.clone()))?;
        registry.register(Box::new(queue_depth.clone()))?;
        registry.register(Box::new(model_loaded.clone()))?;
        Ok(Metrics {
            registry,
            requests,
            stages,
            in_flight,
            queue_depth,
            model_loaded,
            stuck,
        })
    }

    /// The text exposition format.
    pub fn render(&self) -> String {
        let mut buf = Vec::new();
        let enc = TextEncoder::new();
        if enc.encode(&self.registry.gather(), &mut buf).is_err() {
            return String::new();
        }
        String::from_utf8(buf).unwrap_or_default()
    }
}

/// Serves `GET /metrics` on `listener` until `shutdown` resolves.
pub async fn serve_metrics(
    listener: tokio::net::TcpListener,
    metrics: Metrics,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    use axum::{Router, routing::get};
    let app = Router::new().route(
        "/metrics",
        get(move || {
            let m = metrics.clone();
            async move {
                (
                    [(
                        axum::http::header::CONTENT_TYPE,
                        "text/plain; version=0.0.4",
                    )],
                    m.render(),
                )
            }
        }),
    );
    axum::serve(listener, app)
        .with_graceful_shutdown(shutdown)
        .await
}

/// Binds the metrics listener (separate so that a bad address fails at start).
pub async fn bind(addr: SocketAddr) -> std::io::Result<tokio::net::TcpListener> {
    tokio::net::TcpListener::bind(addr).await
}
