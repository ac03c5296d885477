//! uw_water: the water taken out of underwater frames, with the NeRF's depth.
//!
//! - [`fit`]: one water (attenuation, backscatter, veiling light) and each view's exposure,
//!   fitted to many views of the same surface points with their depth;
//! - [`keyframes`]: that fit kept on a trainer's keyframes and refitted in small pieces while
//!   the model trains (nerf_node's live restored frames);
//! - [`presets`]: the waters of synthetic dives, after Jerlov's water types;
//! - [`saved`]: a fit kept beside a model for later water-free renders;
//! - [`restore`]: a frame with the water inverted at its pose, through a fitted water or the
//!   NeRF's own ([`Restore`], implemented for [`uw_nerf::Trainer`]).
//!
//! What was measured with them: docs/medium.md.

// Index loops over small fixed dimensions (channels) mirror the formulas.
#![allow(clippy::needless_range_loop)]

pub mod fit;
pub mod keyframes;
pub mod presets;
pub mod restore;
pub mod saved;

pub use fit::{DepthImage, FitView, WaterFit, WaterFitOptions, fit_water};
pub use keyframes::{KeyframeWater, KeyframeWaterSettings, WaterWork};
pub use restore::{ConfidenceMean, Restore, RestoreOptions, RestoreWater, Restored, WaterSource};

/// What can go wrong in a water fit or a restoration.
#[derive(Debug, thiserror::Error)]
pub enum WaterError {
    /// The water could not be fitted ([`fit_water`]), or its input was unusable.
    #[error("water fit: {0}")]
    Fit(String),
    /// A frame to restore, or how to restore it, was rejected.
    #[error("restore request rejected: {0}")]
    BadRequest(String),
    /// The NeRF failed (a depth render).
    #[error(transparent)]
    Nerf(#[from] uw_nerf::NerfError),
}
