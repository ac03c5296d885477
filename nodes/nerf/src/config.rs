//! The whole NeRF configuration, with documented defaults (serde: every field optional).

use crate::error::NerfError;
use serde::{Deserialize, Serialize};

pub use crate::hashgrid::HashGridConfig;
pub use crate::march::MarchConfig;
pub use crate::occupancy::OccupancyConfig;

/// Largest `train.max_keyframes`.
pub const MAX_KEYFRAMES: usize = 100_000;

/// Training parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Samples (after marching) aimed at per step; the ray count adapts to reach it.
    /// Default 65536.
    pub samples_per_step: usize,
    /// Fewest rays per step. Default 512.
    pub min_rays_per_step: usize,
    /// Most rays per step. Default 8192 (with the sample cap per ray, this bounds the
    /// per-step buffers: 176 bytes per sample).
    pub max_rays_per_step: usize,
    /// Samples aimed at per step on a hardware GPU, in place of `samples_per_step`: a GPU
    /// wants large batches (Instant-NGP trains 2^18 samples a step). Bounded by half the
    /// samples the adapter's buffers hold; 0 keeps `samples_per_step`. A software adapter
    /// (lavapipe) keeps `samples_per_step`. Default 262144.
    pub gpu_samples_per_step: usize,
    /// Most rays per step on a hardware GPU (with `gpu_samples_per_step`). Default 65536.
    pub gpu_max_rays_per_step: usize,
    /// Adam learning rate. Default 1e-2.
    pub learning_rate: f64,
    /// The water medium's 6 parameters (ln of its coefficients) learn at `learning_rate`
    /// times this, > 0. Default 3: at 1 they stayed near their initial values on the
    /// bundled dive while the object field learnt the water as a fog; at 10 one seed in four
    /// collapsed (its occupancy grid shrank and its held-out views got worse as it trained).
    pub medium_learning_rate_factor: f64,
    /// Adam β1. Default 0.9.
    pub beta1: f64,
    /// Adam β2. Default 0.99.
    pub beta2: f64,
    /// Adam ε. Default 1e-15.
    pub epsilon: f64,
    /// Step at which the learning rate starts to decay. Default 1000.
    pub lr_decay_start: u64,
    /// The rate is multiplied by `lr_decay_factor` every `lr_decay_interval` steps after the
    /// start. Default 1000.
    pub lr_decay_interval: u64,
    /// Default 0.5.
    pub lr_decay_factor: f64,
    /// The rate never falls below this fraction of `learning_rate` (keyframes that arrive late
    /// must still be learnt). Default 0.05.
    pub lr_min_factor: f64,
    /// Huber loss δ (color units in [0, 1]). Default 0.1.
    pub huber_delta: f64,
    /// Weight of SeaThru-NeRF's transmittance (accuracy) loss per ray, ≥ 0: it pushes the
    /// object transmittance along each ray to 0 or 1, so that the water is left to the medium
    /// instead of being learnt as a fog. Default 0.
    pub transmittance_loss: f64,
    /// Weight of mip-NeRF 360's distortion loss per ray on the object weights, ≥ 0
    /// (per metre of spread): it pulls each ray's object weights together into a short
    /// stretch, against a seabed learnt as a half-transparent layer. Default 0 (it scored worse
    /// on the bundled dive: docs/nerf.md, "Distortion loss").
    pub distortion_loss: f64,
    /// Most keyframes kept (1..=100000); beyond, the most redundant (nearest in position and
    /// viewing angle to another keyframe) is evicted. Default 300.
    pub max_keyframes: usize,
    /// Learn an exposure per keyframe: one gain per color channel that multiplies the rendered
    /// color of that keyframe's rays in training, so that auto-exposure, light flicker and
    /// white-balance changes are not learnt into the scene (as fog in front of each camera).
    /// Renders use the keyframes' mean exposure (the gains' geometric mean is held at 1).
    /// Default true.
    pub exposure: bool,
    /// Seed of initialization and sampling. Default 0.
    pub seed: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            samples_per_step: 65536,
            min_rays_per_step: 512,
            max_rays_per_step: 8192,
            gpu_samples_per_step: 1 << 18,
            gpu_max_rays_per_step: 1 << 16,
            learning_rate: 1e-2,
            medium_learning_rate_factor: 3.0,
            beta1: 0.9,
            beta2: 0.99,
            epsilon: 1e-15,
            lr_decay_start: 1000,
            lr_decay_interval: 1000,
            lr_decay_factor: 0.5,
            lr_min_factor: 0.05,
            huber_delta: 0.1,
            transmittance_loss: 0.0,
            distortion_loss: 0.0,
            max_keyframes: 300,
            exposure: true,
            seed: 0,
        }
    }
}

/// Everything that defines a model and its training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NerfConfig {
    /// Model the water (per-channel attenuation and backscatter, SeaThru-NeRF style): the
    /// object field then holds the water-free scene. Off: plain compositing with a learned
    /// water color as background. Default true (underwater data).
    pub medium: bool,
    /// Density (per metre) of the untrained field. Default 0.1: 3 m of water pass 74% of the
    /// light, so rays reach the seabed from the first step (1 scored higher after 30 s on the
    /// bundled dive but left boxes of fog in cells few training rays cross, seen from novel
    /// views after 300 s).
    pub initial_density: f64,
    /// Hash encoding.
    pub grid: HashGridConfig,
    /// Ray marching and compositing.
    pub march: MarchConfig,
    /// Occupancy grid.
    pub occupancy: OccupancyConfig,
    /// Training.
    pub train: TrainConfig,
    /// Pose refinement.
    pub poses: crate::poses::PoseRefineConfig,
}

impl Default for NerfConfig {
    fn default() -> Self {
        NerfConfig {
            medium: true,
            initial_density: 0.1,
            grid: HashGridConfig::default(),
            march: MarchConfig::default(),
            occupancy: OccupancyConfig::default(),
            train: TrainConfig::default(),
            poses: Default::default(),
        }
    }
}

impl NerfConfig {
    /// The network this configuration describes.
    pub fn model(&self) -> Result<crate::model::Model, NerfError> {
        let mut model =
            crate::model::Model::new(&self.grid, self.initial_density).map_err(|e| NerfError::Config(e.to_string()))?;
        model.medium = self.medium;
        // one spare slot: a new keyframe gets its slot before the cap evicts one
        model.exposure_slots = if self.train.exposure { self.train.max_keyframes + 1 } else { 0 };
        Ok(model)
    }

    /// Checks every range (the hash grid checks its own when the model is built).
    pub fn validate(&self) -> Result<(), NerfError> {
        self.check().map_err(NerfError::Config)
    }

    fn check(&self) -> Result<(), String> {
        self.march.check()?;
        self.poses.check()?;
        let o = &self.occupancy;
        if !(o.cell_m.is_finite() && o.cell_m >= 0.01 && o.cell_m <= 100.0) {
            return Err(format!("occupancy.cell_m {} outside 0.01..=100", o.cell_m));
        }
        if !(o.decay > 0.0 && o.decay <= 1.0 && o.threshold >= 0.0 && o.threshold.is_finite()) {
            return Err("occupancy.decay must be in (0, 1] and threshold ≥ 0".into());
        }
        if o.update_interval == 0 {
            return Err("occupancy.update_interval must be ≥ 1".into());
        }
        let t = &self.train;
        if t.samples_per_step == 0 || t.min_rays_per_step == 0 || t.min_rays_per_step > t.max_rays_per_step {
            return Err("train: samples_per_step ≥ 1 and 1 ≤ min_rays_per_step ≤ max_rays_per_step".into());
        }
        if t.max_rays_per_step.max(t.gpu_max_rays_per_step) > 1 << 20
            || t.samples_per_step.max(t.gpu_samples_per_step) > 1 << 24
        {
            return Err("train: at most 2^20 rays and 2^24 samples per step".into());
        }
        if t.gpu_max_rays_per_step < t.min_rays_per_step {
            return Err("train: gpu_max_rays_per_step ≥ min_rays_per_step".into());
        }
        let pos = |v: f64| v.is_finite() && v > 0.0;
        if !(pos(t.learning_rate) && (0.0..1.0).contains(&t.beta1) && (0.0..1.0).contains(&t.beta2) && t.epsilon >= 0.0)
        {
            return Err("train: learning_rate > 0, beta1 and beta2 in [0, 1), epsilon ≥ 0".into());
        }
        if !(pos(t.lr_decay_factor) && t.lr_decay_factor <= 1.0 && t.lr_decay_interval > 0) {
            return Err("train: lr_decay_factor in (0, 1] and lr_decay_interval ≥ 1".into());
        }
        if !(pos(t.medium_learning_rate_factor) && t.medium_learning_rate_factor <= 1000.0) {
            return Err(format!(
                "train: medium_learning_rate_factor {} outside (0, 1000]",
                t.medium_learning_rate_factor
            ));
        }
        if !(t.transmittance_loss.is_finite() && t.transmittance_loss >= 0.0) {
            return Err(format!("train: transmittance_loss {} must be ≥ 0", t.transmittance_loss));
        }
        if !(t.distortion_loss.is_finite() && t.distortion_loss >= 0.0) {
            return Err(format!("train: distortion_loss {} must be ≥ 0", t.distortion_loss));
        }
        if !(pos(t.huber_delta) && (1..=MAX_KEYFRAMES).contains(&t.max_keyframes)) {
            return Err(format!("train: huber_delta > 0 and max_keyframes in 1..={MAX_KEYFRAMES}"));
        }
        Ok(())
    }

    /// Learning rate at `step`.
    pub fn learning_rate(&self, step: u64) -> f64 {
        let t = &self.train;
        let decays = step.saturating_sub(t.lr_decay_start) as f64 / t.lr_decay_interval as f64;
        t.learning_rate * t.lr_decay_factor.powf(decays).max(t.lr_min_factor)
    }
}
