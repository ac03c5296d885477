//! uw_nerf: an Instant-NGP-style NeRF that trains incrementally on posed keyframes in metric
//! odom coordinates and renders any view (paper §3.3 as Instant-NGP does it: docs/nerf.md).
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
pub mod error;
pub mod gpu;
pub mod hashgrid;
pub mod march;
pub mod mlp;
pub mod model;
pub mod occupancy;
pub mod poses;
pub mod real;
pub mod sh;
mod small_gemm;
pub mod synthetic;
pub mod trainer;

pub use backend::MediumView;
pub use camera::Intrinsics;
pub use composite::SurfaceDepth;
pub use config::NerfConfig;
pub use error::NerfError;
pub use gpu::BackendChoice;
pub use trainer::{FrameSource, KeyframeImage, Rendered, Trainer, WaterEstimate};
