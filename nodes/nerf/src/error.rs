//! The errors of training, rendering and checkpoints.

use crate::backend;

/// What can go wrong in training, rendering and checkpoints.
#[derive(Debug, thiserror::Error)]
pub enum NerfError {
    /// The configuration is out of range.
    #[error("invalid NeRF configuration: {0}")]
    Config(String),
    /// Training or rendering needs at least one keyframe.
    #[error("the model has no keyframes yet: nothing to train on or render")]
    NoKeyframes,
    /// A keyframe was rejected.
    #[error("keyframe rejected: {0}")]
    BadKeyframe(String),
    /// A render request was rejected.
    #[error("render request rejected: {0}")]
    BadRequest(String),
    /// A checkpoint could not be read.
    #[error("checkpoint {path}: {reason}")]
    Checkpoint {
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        reason: String,
    },
    /// A dataset could not be read.
    #[error("dataset: {0}")]
    Dataset(String),
    /// The compute backend failed (GPU device lost or in error).
    #[error("backend: {0}")]
    Backend(#[from] backend::BackendError),
    /// File system.
    #[error("{0}: {1}")]
    Io(std::path::PathBuf, std::io::Error),
}
