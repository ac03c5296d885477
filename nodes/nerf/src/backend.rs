//! The backend trait: what a compute backend (the CPU's in `cpu.rs`, the GPU's in `gpu/`) does
//! for the trainer, call for call, so two backends can be compared on the same inputs.

use crate::composite::SurfaceDepth;
use crate::config::TrainConfig;
use crate::march::MarchConfig;
use crate::model::Model;
use crate::occupancy::{OccupancyGrid, UpdateBuffers};

/// Rays of one training step or render (model frame, unit directions).
#[derive(Debug, Default, Clone)]
pub struct RayBatch {
    /// Origins, metres.
    pub origins: Vec<[f32; 3]>,
    /// Unit directions.
    pub dirs: Vec<[f32; 3]>,
    /// Target colors in [0, 1] (training only).
    pub targets: Vec<[f32; 3]>,
    /// Offset of the first step in [0, 1) per ray.
    pub jitter: Vec<f32>,
    /// Exposure slot of each ray's keyframe (training; [`NO_EXPOSURE`] or an empty list: none).
    pub slots: Vec<u32>,
    /// Training: also compute each ray's loss gradient with respect to its origin and
    /// direction ([`NerfBackend::ray_gradients`]), for pose refinement.
    pub pose_gradients: bool,
    /// The coarse-to-fine annealing of this step (BARF;
    /// [`crate::poses::PoseRefineConfig::anneal_steps`]); the default weighs nothing. The CPU
    /// backend honours it; the GPU backend, which computes no pose gradients, does not.
    pub annealing: crate::poses::Annealing,
}

/// A ray slot meaning "no keyframe exposure".
pub const NO_EXPOSURE: u32 = u32::MAX;

pub use crate::model::MAX_LOG_EXPOSURE;

impl RayBatch {
    /// Empties the batch, keeping its memory.
    pub fn clear(&mut self) {
        self.origins.clear();
        self.dirs.clear();
        self.targets.clear();
        self.jitter.clear();
        self.slots.clear();
    }
    /// The exposure slot of ray `r`, if it has one.
    #[inline]
    pub fn slot(&self, r: usize) -> Option<u32> {
        self.slots.get(r).copied().filter(|&s| s != NO_EXPOSURE)
    }
    /// Rays held.
    pub fn len(&self) -> usize {
        self.origins.len()
    }
    /// Whether the batch is empty.
    pub fn is_empty(&self) -> bool {
        self.origins.is_empty()
    }
}

/// Adam hyper-parameters of one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamStep {
    /// Learning rate of this step.
    pub lr: f32,
    /// β1.
    pub beta1: f32,
    /// β2.
    pub beta2: f32,
    /// ε.
    pub epsilon: f32,
    /// The medium's parameters learn at `lr` times this.
    pub medium_lr_factor: f32,
}

/// The loss of a training step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossWeights {
    /// Huber δ of the color loss.
    pub huber_delta: f32,
    /// Weight of the transmittance loss per ray ([`crate::composite::transmittance_loss`],
    /// averaged over each ray's samples); 0 = none.
    pub transmittance: f32,
    /// Weight of the distortion loss per ray ([`crate::composite::distortion_loss`]); 0 = none.
    pub distortion: f32,
}

/// What a training step did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepStats {
    /// Mean Huber loss over rays and channels.
    pub loss: f32,
    /// Mean squared color error (for PSNR on the training rays).
    pub mse: f32,
    /// Rays.
    pub rays: usize,
    /// Samples through the network.
    pub samples: usize,
    /// The loss or a gradient was not finite: nothing was updated.
    pub skipped: bool,
    /// Steps these statistics cover: 1 on the CPU. A GPU backend reports asynchronously, the
    /// steps that finished since its last report (0 when none did): `rays` and `samples` are
    /// their sums, `loss` and `mse` the newest's, `skipped` whether any was.
    pub steps: u32,
    /// Rays left out of the step because their samples did not all fit a GPU backend's sample
    /// buffer (which then grows); a cut ray would train on a wrong colour. Always 0 on the CPU.
    pub dropped_rays: usize,
}

/// A backend failed (the GPU's device was lost or reported an error). The trainer's state on
/// the backend is then unknown: restore from the last checkpoint.
#[derive(Debug, Clone, thiserror::Error, PartialEq)]
#[error(transparent)]
pub struct BackendError(#[from] pub GpuError);

/// Why no usable GPU context could be made, or why it stopped working.
#[derive(Debug, Clone, thiserror::Error, PartialEq)]
pub enum GpuError {
    /// No adapter matched.
    #[error("no GPU adapter found{0}")]
    NoAdapter(String),
    /// An adapter lacks a limit or feature the backend needs.
    #[error("GPU adapter {adapter} cannot run the NeRF: {reason}")]
    Unsupported {
        /// The adapter's name.
        adapter: String,
        /// What it lacks.
        reason: String,
    },
    /// The device could not be created.
    #[error("GPU device request failed: {0}")]
    Device(String),
    /// The device was lost (driver reset, GPU removed, out of memory).
    #[error("GPU device lost: {0}")]
    Lost(String),
    /// wgpu reported an error (validation, out of memory).
    #[error("GPU error: {0}")]
    Runtime(String),
}

/// Parameters and optimizer state, as a checkpoint stores them.
#[derive(Debug, Clone, PartialEq)]
pub struct BackendState {
    /// All parameters (layout of [`crate::model::Model`]).
    pub params: Vec<f32>,
    /// Adam first moments.
    pub adam_m: Vec<f32>,
    /// Adam second moments.
    pub adam_v: Vec<f32>,
    /// Adam steps taken.
    pub adam_step: u64,
}

impl BackendState {
    /// Errs when the state's sizes do not fit `model` or a parameter is not finite (what a
    /// backend checks before loading it).
    pub fn check_fits(&self, model: &Model) -> Result<(), String> {
        let n = model.param_count();
        if self.params.len() != n || self.adam_m.len() != n || self.adam_v.len() != n {
            return Err(format!(
                "parameter count {} (moments {}, {}) does not fit the model's {n}",
                self.params.len(),
                self.adam_m.len(),
                self.adam_v.len()
            ));
        }
        if !self.params.iter().all(|p| p.is_finite()) {
            return Err("parameters are not all finite".into());
        }
        Ok(())
    }
}

/// What a render shows: the scene as the camera sees it through the water, or the water-free
/// scene (the object field alone: no attenuation, no backscatter, black where nothing is hit).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MediumView {
    /// Through the water.
    #[default]
    WithWater,
    /// Without it: the object field's color divided by its opacity along the ray
    /// ([`crate::composite::Composited::surface_color`]), black where no surface is within the
    /// visibility range.
    WaterFree,
}

/// A compute backend.
pub trait NerfBackend: Send {
    /// Which backend and device, for logs and reports.
    fn describe(&self) -> String;
    /// The network it runs.
    fn model(&self) -> &Model;
    /// The parameters after the hash table (MLPs, water color, medium), from
    /// [`Model::density_offset`] on: small, for reports (empty if a GPU cannot be read).
    fn dense_params(&self) -> Vec<f32>;
    /// One training step: march, evaluate, composite, Huber loss, backward and Adam.
    fn train_step(
        &mut self,
        rays: &RayBatch,
        grid: &OccupancyGrid,
        march: &MarchConfig,
        loss: &LossWeights,
        adam: &AdamStep,
    ) -> Result<StepStats, BackendError>;
    /// The last step's loss gradient per ray with respect to its origin (3 values) and its
    /// direction (3), when the step's batch asked for them ([`RayBatch::pose_gradients`]);
    /// `None` from a backend that cannot compute them.
    fn ray_gradients(&self) -> Option<&[[f32; 6]]> {
        None
    }
    /// The loss gradient per ray with respect to its origin and direction (then in
    /// [`NerfBackend::ray_gradients`]) for `rays` (`pose_gradients` set) at the current
    /// parameters, which stay as they are: test-time pose fitting against a frozen field.
    /// `None` from a backend that cannot compute them.
    fn frozen_ray_gradients(
        &mut self,
        rays: &RayBatch,
        grid: &OccupancyGrid,
        march: &MarchConfig,
        loss: &LossWeights,
    ) -> Result<Option<StepStats>, BackendError> {
        let _ = (rays, grid, march, loss);
        Ok(None)
    }
    /// Waits for every step submitted and returns the statistics of those not reported yet
    /// (`steps` = 0 when there are none, always on the CPU).
    fn flush(&mut self) -> Result<StepStats, BackendError> {
        Ok(StepStats::default())
    }
    /// Renders rays: color and the distance along the ray to the surface it sees, of the kind
    /// `surface` asks for ([`crate::composite::Composited::depth_of`]: exactly `far` for none).
    /// Returns the samples evaluated.
    #[allow(clippy::too_many_arguments)]
    fn render_rays(
        &mut self,
        rays: &RayBatch,
        grid: &OccupancyGrid,
        march: &MarchConfig,
        view: MediumView,
        surface: SurfaceDepth,
        rgb: &mut [[f32; 3]],
        depth: &mut [f32],
    ) -> Result<usize, BackendError>;
    /// Marks which exposure slots keyframes use (`in_use`, one flag per slot of the model:
    /// the gains' geometric mean over these is held at 1 after every step) and resets the
    /// slots in `reset` (gain 1, fresh Adam moments) for keyframes that just got them.
    fn set_exposure_slots(&mut self, in_use: &[bool], reset: &[usize]) -> Result<(), BackendError>;
    /// The samples a step aims at and the most rays it takes: `samples_per_step` and
    /// `max_rays_per_step` unless the backend wants other batches (a hardware GPU).
    fn step_batch(&self, train: &TrainConfig) -> (usize, usize) {
        (train.samples_per_step, train.max_rays_per_step)
    }
    /// σ at points (for the occupancy update); `out` gets one value per point.
    fn densities(&mut self, points: &[[f32; 3]], out: &mut Vec<f32>) -> Result<(), BackendError>;
    /// Re-evaluates the occupancy grid with the current model, the cells and points drawn from
    /// `seed` ([`OccupancyGrid::update`]). By default on the host through
    /// [`NerfBackend::densities`]; a GPU backend updates its own copy of the grid and hands the
    /// estimates back later ([`NerfBackend::receive_occupancy`]).
    fn update_occupancy(
        &mut self,
        grid: &mut OccupancyGrid,
        seed: u32,
        buffers: &mut UpdateBuffers,
    ) -> Result<(), BackendError> {
        grid.update(seed, buffers, |points, sigma| self.densities(points, sigma)).map(|_| ())
    }
    /// Folds the estimates of the backend's last occupancy update into `grid` once they are
    /// back (waiting for them with `wait`); nothing where updates run on the host. The grid
    /// must not change in between but through this (the caller receives before it adds cells).
    fn receive_occupancy(&mut self, grid: &mut OccupancyGrid, wait: bool) -> Result<(), BackendError> {
        let _ = (grid, wait);
        Ok(())
    }
    /// The backend's own newest occupancy estimates when they are ahead of `grid`'s (in the
    /// order of [`OccupancyGrid::estimates`], waiting for them), for a checkpoint; `None` when
    /// the grid is up to date.
    fn occupancy_estimates(&self, grid: &OccupancyGrid) -> Result<Option<Vec<f32>>, BackendError> {
        let _ = grid;
        Ok(None)
    }
    /// The state for a checkpoint.
    fn state(&self) -> Result<BackendState, BackendError>;
    /// Restores a state; errs (changing nothing) when its sizes do not fit the model.
    fn load_state(&mut self, state: BackendState) -> Result<(), String>;
}
