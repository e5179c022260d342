//! The `crownsmith.v1.Crownsmith` handlers: admission, deadline, convert, call the pipeline,
//! map errors, record metrics.

use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use tokio::time::Instant;
use tokio_stream::{Stream, StreamExt};
use tonic::{Request, Response, Status};

use crate::AppState;
use crate::admission::Refused;
use crate::proto;

pub(crate) struct CrownsmithService {
    pub(crate) state: Arc<AppState>,
}

/// Parses a `grpc-timeout` header value (`<digits><unit>`, unit one of H M S m u n).
pub(crate) fn parse_grpc_timeout(v: &str) -> Option<Duration> {
    if v.len() < 2 || v.len() > 9 {
        return None;
    }
    let (num, unit) = v.split_at(v.len() - 1);
    let n: u64 = num.parse().ok()?;
    Some(match unit {
        "H" => Duration::from_secs(n.saturating_mul(3600)),
        "M" => Duration::from_secs(n.saturating_mul(60)),
        "S" => Duration::from_secs(n),
        "m" => Duration::from_millis(n),
        "u" => Duration::from_micros(n),
        "n" => Duration::from_nanos(n),
        _ => return None,
    })
}

impl CrownsmithService {
    /// The request's deadline: the client's `grpc-timeout` minus a margin (5 %, at most 50 ms)
    /// so that our DEADLINE_EXCEEDED usually answers before the client's own timer cancels the
    /// call, capped by `request_timeout_s`. On a machine saturated by a running generation the
    /// answer can still lose that race; the client then reports CANCELLED "Timeout expired".
    fn deadline<T>(&self, req: &Request<T>) -> Instant {
        let cap = Duration::from_secs_f64(self.state.config.request_timeout_s);
        let client = req
            .metadata()
            .get("grpc-timeout")
            .and_then(|v| v.to_str().ok())
            .and_then(parse_grpc_timeout)
            .map(|d| d.saturating_sub((d / 20).min(Duration::from_millis(50))));
        Instant::now() + client.map_or(cap, |d| d.min(cap))
    }

    fn model_labels(&self) -> (String, String) {
        match self.state.pipeline.get() {
            Some(p) => (
                p.model().manifest().name.clone(),
                p.model().manifest().version.clone(),
            ),
            None => ("none".into(), "none".into()),
        }
    }

    fn count(&self, method: &str, code: tonic::Code) {
        let (name, version) = self.model_labels();
        self.state
            .metrics
            .requests
            .with_label_values(&[method, &format!("{code:?}"), &name, &version])
            .inc();
    }
}

/// Sets its flag on drop (see [`generate_guarded`]).
struct CancelOnDrop(Arc<AtomicBool>);

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Release);
    }
}

/// A client-chosen id made safe for text logs: control characters (newlines, ANSI escapes)
/// escaped, at most 128 characters.
pub(crate) fn log_safe(id: &str) -> String {
    let mut out = String::with_capacity(id.len().min(160));
    for c in id.chars().take(128) {
        if c.is_control() {
            out.extend(c.escape_default());
        } else {
            out.push(c);
        }
    }
    if id.chars().nth(128).is_some() {
        out.push('…');
    }
    out
}

/// Runs one generation under admission control and the deadline.
pub(crate) async fn generate_guarded(
    state: &Arc<AppState>,
    req: proto::GenerateCrownRequest,
    deadline: Instant,
) -> Result<proto::GenerateCrownResponse, Status> {
    if state.draining.load(Ordering::Acquire) {
        return Err(Status::unavailable(
            "server is draining (shutting down); retry on another replica",
        ));
    }
    let Some(pipeline) = state.pipeline.get().cloned() else {
        return Err(Status::unavailable(
            "model not loaded yet; wait until grpc.health.v1 reports SERVING",
        ));
    };
    let queued_at = std::time::Instant::now();
    let slot = state.admission.acquire(deadline).await.map_err(|r| match r {
        Refused::Full { running, queued } => Status::resource_exhausted(format!(
            "server busy: {running} requests running and {queued} queued (the limit); retry with backoff"
        )),
        Refused::Deadline => Status::deadline_exceeded("deadline passed while queued for a processing slot"),
    })?;
    let queue_wait = queued_at.elapsed();
    let st = Arc::clone(state);
    let span = tracing::Span::current();
    // Set when this future ends for any reason — answered, deadline, or dropped by tonic when
    // the client cancels — so the pipeline stops at its next check and the slot comes back.
    let cancel = Arc::new(AtomicBool::new(false));
    let _cancel_on_drop = CancelOnDrop(Arc::clone(&cancel));
    let tracked_id = log_safe(&req.request_id);
    let work = tokio::task::spawn_blocking(move || {
        let _slot = slot;
        let _tracked = st
            .watchdog
            .track(tracked_id, deadline.into_std(), Arc::clone(&cancel));
        let _span = span.entered();
        crate::convert::generate(&st, &pipeline, req, deadline.into_std(), queue_wait, cancel)
    });
    match tokio::time::timeout_at(deadline, work).await {
        Ok(Ok(r)) => r,
        Ok(Err(e)) => Err(Status::internal(format!("generation task failed: {e}"))),
        Err(_) => Err(Status::deadline_exceeded(
            "deadline passed while generating the crown",
        )),
    }
}

type BatchStream = Pin<Box<dyn Stream<Item = Result<proto::BatchItemResponse, Status>> + Send>>;

/// One batch item: run it and wrap the result (a failure becomes an `ItemError`).
async fn batch_item(
    state: &Arc<AppState>,
    item: proto::BatchItemRequest,
    deadline: Instant,
) -> proto::BatchItemResponse {
    let id = item.request_id.clone();
    let result = match item.request {
        None => Err(Status::invalid_argument(format!(
            "batch item `{id}`: field `request` is missing"
        ))),
        Some(r) => generate_guarded(state, r, deadline).await,
    };
    let code = result
        .as_ref()
        .map_or_else(|s| s.code(), |_| tonic::Code::Ok);
    let (name, version) = match state.pipeline.get() {
        Some(p) => (
            p.model().manifest().name.clone(),
            p.model().manifest().version.clone(),
        ),
        None => ("none".into(), "none".into()),
    };
    state
        .metrics
        .requests
        .with_label_values(&["GenerateCrownBatch", &format!("{code:?}"), &name, &version])
        .inc();
    proto::BatchItemResponse {
        request_id: id,
        result: Some(match result {
            Ok(r) => proto::batch_item_response::Result::Response(r),
            Err(s) => proto::batch_item_response::Result::Error(proto::ItemError {
                code: s.code() as i32,
                message: s.message().to_string(),
            }),
        }),
    }
}

#[tonic::async_trait]
impl proto::crownsmith_server::Crownsmith for CrownsmithService {
    async fn generate_crown(
        &self,
        request: Request<proto::GenerateCrownRequest>,
    ) -> Result<Response<proto::GenerateCrownResponse>, Status> {
        let deadline = self.deadline(&request);
        let req = request.into_inner();
        let id = log_safe(&req.request_id);
        let span = tracing::info_span!("GenerateCrown", request_id = %id);
        let r = tracing::Instrument::instrument(generate_guarded(&self.state, req, deadline), span)
            .await;
        let code = r.as_ref().map_or_else(|s| s.code(), |_| tonic::Code::Ok);
        self.count("GenerateCrown", code);
        match &r {
            Ok(resp) => tracing::info!(
                request_id = %id,
                total_ms = resp.timings.as_ref().map_or(0.0, |t| t.total_ms),
                "crown generated"
            ),
            Err(s) => {
                tracing::warn!(request_id = %id, code = ?s.code(), message = s.message(), "request failed")
            }
        }
        r.map(Response::new)
    }

    type GenerateCrownBatchStream = BatchStream;

    async fn generate_crown_batch(
        &self,
        request: Request<tonic::Streaming<proto::BatchItemRequest>>,
    ) -> Result<Response<Self::GenerateCrownBatchStream>, Status> {
        let deadline = self.deadline(&request);
        let mut incoming = request.into_inner();
        let state = Arc::clone(&self.state);
        let (tx, rx) = tokio::sync::mpsc::channel::<Result<proto::BatchItemResponse, Status>>(4);
        tokio::spawn(async move {
            // Up to `max_concurrent` items of one stream run at once (the server-wide admission
            // limit still applies across streams); responses go out as they complete.
            let per_stream = Arc::new(tokio::sync::Semaphore::new(
                state.config.max_concurrent.max(1),
            ));
            let mut running = tokio::task::JoinSet::new();
            while let Some(item) = incoming.next().await {
                let item = match item {
                    Ok(i) => i,
                    Err(s) => {
                        let _ = tx.send(Err(s)).await;
                        break;
                    }
                };
                let Ok(permit) = Arc::clone(&per_stream).acquire_owned().await else {
                    break;
                };
                let (state, tx) = (Arc::clone(&state), tx.clone());
                running.spawn(async move {
                    let _permit = permit;
                    let out = batch_item(&state, item, deadline).await;
                    let _ = tx.send(Ok(out)).await;
                });
                // Reap finished items so the set stays small.
                while running.try_join_next().is_some() {}
            }
            while running.join_next().await.is_some() {}
        });
        Ok(Response::new(Box::pin(
            tokio_stream::wrappers::ReceiverStream::new(rx),
        )))
    }

    async fn get_model_info(
        &self,
        _request: Request<proto::GetModelInfoRequest>,
    ) -> Result<Response<proto::ModelInfo>, Status> {
        let Some(model) = self.state.pipeline.get().map(|p| p.model()) else {
            self.count("GetModelInfo", tonic::Code::Unavailable);
            return Err(Status::unavailable(
                "model not loaded yet; wait until grpc.health.v1 reports SERVING",
            ));
        };
        let m = model.manifest();
        let tensors = |ts: &[crownsmith_model::TensorInfo]| {
            ts.iter()
                .map(|t| proto::TensorInfo {
                    name: t.name.clone(),
                    dtype: t.dtype.clone(),
                    shape: t.shape.clone(),
                })
                .collect()
        };
        let info = proto::ModelInfo {
            model: Some(crate::convert::model_ref(model)),
            contract: m.contract.clone(),
            created: m.created.clone(),
            opset: m.onnx.opset,
            inputs: tensors(model.inputs()),
            outputs: tensors(model.outputs()),
            manifest_json: serde_json::to_string(m).unwrap_or_default(),
            sessions: model.sessions() as u32,
            intra_threads: model.intra_threads() as u32,
        };
        self.count("GetModelInfo", tonic::Code::Ok);
        Ok(Response::new(info))
    }

    async fn detect_margin(
        &self,
        request: Request<proto::DetectMarginRequest>,
    ) -> Result<Response<proto::DetectMarginResponse>, Status> {
        let deadline = self.deadline(&request);
        let req = request.into_inner();
        let id = log_safe(&req.request_id);
        let span = tracing::info_span!("DetectMargin", request_id = %id);
        let r =
            tracing::Instrument::instrument(detect_guarded(&self.state, req, deadline), span).await;
        let code = r.as_ref().map_or_else(|s| s.code(), |_| tonic::Code::Ok);
        self.count("DetectMargin", code);
        match &r {
            Ok(resp) => tracing::info!(
                request_id = %id,
                detect_ms = resp.detect_ms,
                confidence = resp.margin.as_ref().map_or(0.0, |m| m.confidence),
                "margin detected"
            ),
            Err(s) => {
                tracing::warn!(request_id = %id, code = ?s.code(), message = s.message(), "request failed")
            }
        }
        r.map(Response::new)
    }
}

/// Runs one margin detection under admission control (it shares the processing slots with
/// generation: both are CPU-bound) and the deadline. Needs no model.
async fn detect_guarded(
    state: &Arc<AppState>,
    req: proto::DetectMarginRequest,
    deadline: Instant,
) -> Result<proto::DetectMarginResponse, Status> {
    if state.draining.load(Ordering::Acquire) {
        return Err(Status::unavailable(
            "server is draining (shutting down); retry on another replica",
        ));
    }
    let slot = state.admission.acquire(deadline).await.map_err(|r| match r {
        Refused::Full { running, queued } => Status::resource_exhausted(format!(
            "server busy: {running} requests running and {queued} queued (the limit); retry with backoff"
        )),
        Refused::Deadline => Status::deadline_exceeded("deadline passed while queued for a processing slot"),
    })?;
    let st = Arc::clone(state);
    let span = tracing::Span::current();
    let work = tokio::task::spawn_blocking(move || {
        let _slot = slot;
        let _span = span.entered();
        crate::convert::detect(&st, req)
    });
    match tokio::time::timeout_at(deadline, work).await {
        Ok(Ok(r)) => r,
        Ok(Err(e)) => Err(Status::internal(format!(
            "margin detection task failed: {e}"
        ))),
        Err(_) => Err(Status::deadline_exceeded(
            "deadline passed while detecting the margin",
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn request_ids_cannot_forge_log_lines_or_colour_the_terminal() {
        let id = "case-1\nINFO forged line\u{1b}[31mred\r";
        let safe = log_safe(id);
        assert!(!safe.contains('\n') && !safe.contains('\u{1b}') && !safe.contains('\r'));
        assert!(safe.starts_with("case-1\\n"), "{safe}");
        assert_eq!(log_safe("ok-42"), "ok-42");
        assert_eq!(log_safe(&"x".repeat(500)).chars().count(), 129);
    }

    #[test]
    fn grpc_timeout_units() {
        assert_eq!(parse_grpc_timeout("5S"), Some(Duration::from_secs(5)));
        assert_eq!(parse_grpc_timeout("250m"), Some(Duration::from_millis(250)));
        assert_eq!(parse_grpc_timeout("2H"), Some(Duration::from_secs(7200)));
        assert_eq!(parse_grpc_timeout("x"), None);
        assert_eq!(parse_grpc_timeout("12q"), None);
        assert_eq!(parse_grpc_timeout("1234567890S"), None);
    }
}
