//! Pipeline errors; each maps to one gRPC status code (see [`PipelineError::kind`]).

/// The broad class of an error, for status codes and exit codes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ErrorKind {
    /// The input is wrong (gRPC INVALID_ARGUMENT).
    InvalidInput,
    /// The deadline passed (DEADLINE_EXCEEDED).
    DeadlineExceeded,
    /// The run was cancelled (the client went away, or the server stopped it) (CANCELLED).
    Cancelled,
    /// A server-side failure (INTERNAL).
    Internal,
}

/// What went wrong while turning a case into a crown.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// An input field is invalid; `field` names it (e.g. `die`, `margin_line`).
    #[error("{field}: {reason}")]
    InvalidInput {
        /// The request field or case file.
        field: String,
        /// What is wrong and what to do.
        reason: String,
    },
    /// The deadline passed before `stage` could start.
    #[error(
        "deadline exceeded before stage `{stage}`; raise the client deadline or lower dpsr_resolution"
    )]
    DeadlineExceeded {
        /// The stage that was about to run.
        stage: &'static str,
    },
    /// The run was cancelled before `stage` (see [`crate::Options::cancel`]).
    #[error(
        "cancelled before stage `{stage}` (the client went away or the server stopped the request)"
    )]
    Cancelled {
        /// The stage that was about to run.
        stage: &'static str,
    },
    /// The model failed.
    #[error("inference: {0}")]
    Model(#[from] crownsmith_model::ModelError),
    /// Surface reconstruction failed (e.g. no predicted point inside the DPSR cube).
    #[error("surface reconstruction: {0}")]
    Surface(String),
    /// The finish stage could not make a valid crown (die or margin unusable, or the solid
    /// failed a validity check).
    #[error("finish: {0}")]
    Finish(#[from] crate::finish::FinishError),
    /// A case folder could not be read.
    #[error("{path}: {reason}")]
    Case {
        /// The file.
        path: String,
        /// What is wrong and what to do.
        reason: String,
    },
}

impl PipelineError {
    /// Shorthand for [`PipelineError::InvalidInput`].
    pub fn invalid(field: impl Into<String>, reason: impl Into<String>) -> PipelineError {
        PipelineError::InvalidInput {
            field: field.into(),
            reason: reason.into(),
        }
    }

    /// The error's class.
    pub fn kind(&self) -> ErrorKind {
        match self {
            PipelineError::InvalidInput { .. } | PipelineError::Case { .. } => {
                ErrorKind::InvalidInput
            }
            PipelineError::DeadlineExceeded { .. } => ErrorKind::DeadlineExceeded,
            PipelineError::Finish(
                crate::finish::FinishError::Die(_) | crate::finish::FinishError::Margin(_),
            ) => ErrorKind::InvalidInput,
            PipelineError::Finish(_) => ErrorKind::Internal,
            PipelineError::Cancelled { .. } => ErrorKind::Cancelled,
            PipelineError::Model(_) | PipelineError::Surface(_) => ErrorKind::Internal,
        }
    }

    /// The offending field, for invalid input.
    pub fn field(&self) -> Option<&str> {
        match self {
            PipelineError::InvalidInput { field, .. } => Some(field),
            PipelineError::Finish(crate::finish::FinishError::Die(_)) => Some("die"),
            PipelineError::Finish(crate::finish::FinishError::Margin(_)) => Some("margin_line"),
            _ => None,
        }
    }
}
