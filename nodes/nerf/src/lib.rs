//! uw_nerf: an Instant-NGP-style NeRF that trains incrementally on posed keyframes in metric
//! odom coordinates and renders any view (paper §3.3, DESIGN.md "The NeRF").
//!
//! Library only: no ROS. [`Trainer`] is the entry point (`add_keyframe`, `step`, `render`);
//! [`checkpoint`] saves and restores it; [`dataset`] reads and writes nerfstudio
//! `transforms.json` datasets. The compute sits behind [`backend::NerfBackend`]; the CPU
//! implementation is [`cpu::CpuBackend`], the wgpu one [`gpu::GpuBackend`].

// Index loops over small fixed dimensions (channels, corners, features) mirror the formulas.
#![allow(clippy::needless_range_loop)]
// Kernels take their buffers explicitly rather than through ad-hoc structs.
#![allow(clippy::too_many_arguments)]

pub mod backend;
pub mod camera;
pub mod checkpoint;
pub mod composite;
pub mod config;
pub mod cpu;
pub mod dataset;
pub mod gpu;
pub mod hashgrid;
pub mod keyframe_water;
pub mod march;
pub mod mlp;
pub mod model;
pub mod occupancy;
pub mod params;
pub mod real;
pub mod restore;
pub mod sh;
pub mod synthetic;
pub mod trainer;
pub mod water_fit;

pub use backend::MediumView;
pub use camera::Intrinsics;
pub use config::NerfConfig;
pub use gpu::BackendChoice;
pub use trainer::{KeyframeImage, Rendered, Trainer, WaterEstimate};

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
    /// The water could not be fitted ([`water_fit::fit_water`]).
    #[error("water fit: {0}")]
    WaterFit(String),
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
