//! Request/response conversion between the protobuf messages and the pipeline's plain types.

use std::sync::Arc;
use std::time::{Duration, Instant};

use crownsmith_model::Model;
use tonic::Status;

use crate::AppState;
use crate::proto;

/// The model's name/version/sha256 for responses.
pub(crate) fn model_ref(model: &Model) -> proto::ModelRef {
    proto::ModelRef {
        name: model.manifest().name.clone(),
        version: model.manifest().version.clone(),
        sha256: model.sha256().to_string(),
    }
}

/// Runs one request through the pipeline (blocking; call from `spawn_blocking`).
pub(crate) fn generate(
    _state: &Arc<AppState>,
    _model: &Model,
    _req: proto::GenerateCrownRequest,
    _deadline: Instant,
    _queue_wait: Duration,
) -> Result<proto::GenerateCrownResponse, Status> {
    Err(Status::unimplemented(
        "GenerateCrown lands with crownsmith-pipeline",
    ))
}
