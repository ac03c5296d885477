//! The incremental trainer: keyframes arrive at any time, every step samples rays across all
//! of them, the occupancy grid grows with their frusta, nothing restarts.

use nalgebra::{Isometry3, Vector3};

use crate::backend::{AdamStep, LossWeights, MediumView, NerfBackend, RayBatch, StepStats};
use crate::camera::{Camera, Intrinsics, validate_pose};
use crate::composite::{Medium, SurfaceDepth};
use crate::config::NerfConfig;
use crate::cpu::RAYS_PER_BLOCK;
use crate::error::NerfError;
use crate::gpu::BackendChoice;
use crate::occupancy::{OccupancyGrid, UpdateBuffers};
use crate::poses::{LearntCorrection, PoseCorrection, PoseCounters};
use uw_common::Rng;

mod loops;
mod refine;

/// Pixels of a keyframe handed to [`Trainer::add_keyframe`], row-major RGB, no padding.
#[derive(Debug, Clone, Copy)]
pub enum KeyframeImage<'a> {
    /// 8-bit RGB.
    Rgb8(&'a [u8]),
    /// RGB in [0, 1] (stored as 8 bits).
    RgbF32(&'a [f32]),
}

/// A keyframe the trainer holds.
#[derive(Debug, Clone)]
pub struct Keyframe {
    /// Id given by [`Trainer::add_keyframe`] (increasing, never reused).
    pub id: u64,
    /// Intrinsics.
    pub intrinsics: Intrinsics,
    /// Camera-to-world pose in the odom frame, optical axes.
    pub pose: Isometry3<f64>,
    /// RGB8 pixels.
    pub rgb: Vec<u8>,
    /// Its exposure slot in the model (unique among the keyframes held).
    pub exposure_slot: u32,
    /// Image stamp, ns since the epoch, when known: pose corrections are interpolated in time.
    pub stamp_ns: Option<u64>,
    /// The variances of its odometry pose, when the odometry gave a covariance: the absolute
    /// pose prior's σ ([`crate::poses::PoseRefineConfig::prior_from_covariance`]).
    pub pose_variance: Option<uw_msgs::geometry::PoseVariance>,
    /// The pose correction it learns ([`crate::poses`]); the camera it trains is
    /// `correction().apply(&pose)`.
    pub(crate) learnt: LearntCorrection,
    pub(crate) camera: Camera,
}

impl Keyframe {
    /// Its pose correction (zero until pose refinement moves it).
    pub fn correction(&self) -> PoseCorrection {
        self.learnt.value
    }
    /// The camera-to-world pose it trains: the odometry pose, corrected.
    pub fn corrected_pose(&self) -> Isometry3<f64> {
        self.learnt.value.apply(&self.pose)
    }
}

/// A rendered view.
#[derive(Debug, Clone)]
pub struct Rendered {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// RGB in [0, 1], row-major.
    pub rgb: Vec<[f32; 3]>,
    /// Depth along the optical axis (z) of the surface each pixel sees
    /// ([`crate::composite::Composited::surface_depth`]), metres; exactly `far` where no
    /// surface is within the visibility range.
    pub depth: Vec<f32>,
    /// Samples evaluated.
    pub samples: usize,
    /// The camera it was rendered with (its size is `width` × `height`).
    pub camera: Intrinsics,
    /// The camera-to-world pose it was rendered from, in the model's frame.
    pub pose: Isometry3<f64>,
}

impl Rendered {
    /// The surface it shows, as coloured points in the model's frame: each pixel whose ray ends
    /// on a surface, at its depth; pixels whose depth is within 5 % of the visibility range
    /// `far_m` (they see water) or not a number give none.
    pub fn surface_points(&self, far_m: f32) -> Vec<([f32; 3], [u8; 3])> {
        let (c, w) = (&self.camera, self.width.max(1) as usize);
        let mut out = Vec::new();
        for (i, (&z, rgb)) in self.depth.iter().zip(&self.rgb).enumerate() {
            if !(z.is_finite() && z > 0.0 && z < 0.95 * far_m) {
                continue;
            }
            let (u, v, z) = ((i % w) as f64 + 0.5, (i / w) as f64 + 0.5, z as f64);
            let p = self.pose * nalgebra::Point3::new((u - c.cx) / c.fx * z, (v - c.cy) / c.fy * z, z);
            out.push(([p.x as f32, p.y as f32, p.z as f32], rgb.map(|c| (c.clamp(0.0, 1.0) * 255.0 + 0.5) as u8)));
        }
        out
    }

    /// The depth as REP-118 has it, for a render whose visibility range is `far_m`: +∞ where
    /// no surface is within it, NaN where the depth is not a number, metres elsewhere.
    pub fn depth_rep118(&self, far_m: f32) -> Vec<f32> {
        let of = |d: f32| match d {
            d if d.is_nan() => f32::NAN,
            d if d >= far_m => f32::INFINITY,
            d => d,
        };
        self.depth.iter().map(|&d| of(d)).collect()
    }

    /// 8-bit RGB pixels.
    pub fn to_rgb8(&self) -> Vec<u8> {
        self.rgb.iter().flat_map(|p| p.map(|v| (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8)).collect()
    }
}

/// The water a trainer has fitted (per channel R, G, B).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct WaterEstimate {
    /// Attenuation β_a, per metre.
    pub attenuation: [f64; 3],
    /// Backscatter β_b, per metre.
    pub backscatter: [f64; 3],
    /// Medium (veiling-light) color in [0, 1].
    pub color: [f64; 3],
}

impl WaterEstimate {
    /// The medium and the mean water color, as a starting point of a water fit (`uw_water::fit`).
    pub fn as_prior(&self) -> (Medium<f32>, [f32; 3]) {
        let medium =
            Medium { attenuation: self.attenuation.map(|v| v as f32), backscatter: self.backscatter.map(|v| v as f32) };
        (medium, self.color.map(|v| v as f32))
    }
}

/// The fitted medium and the water color's weights, for evaluating the water color along any
/// direction.
pub struct FittedWater {
    /// Attenuation and backscatter.
    pub medium: Medium<f32>,
    weights: Vec<f32>,
}

impl FittedWater {
    /// The water color seen along the unit direction `dir` (model frame).
    pub fn color(&self, dir: &[f32; 3]) -> [f32; 3] {
        crate::model::water_from(&self.weights, dir)
    }
}

/// Counters of a trainer's life.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct TrainerCounters {
    /// Steps skipped because the loss or a gradient was not finite.
    pub skipped_steps: u64,
    /// Keyframes evicted at the cap.
    pub evicted_keyframes: u64,
    /// Occupancy updates done.
    pub occupancy_updates: u64,
    /// Training rays a GPU backend left out of their steps because their samples did not all
    /// fit its buffers ([`crate::backend::StepStats::dropped_rays`]).
    pub dropped_rays: u64,
    /// Pose refinement.
    pub poses: PoseCounters,
}

/// What the keyframes' pixels are, when the driver said: restoring frames needs a model of
/// the camera's raw frames (on enhanced ones the NeRF learns the water the enhancement left).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FrameSource {
    /// Not said (a dataset, nerf_node, a checkpoint from before the field).
    #[default]
    Unknown,
    /// The camera's frames as recorded.
    Raw,
    /// Enhanced frames.
    Enhanced,
}

/// The trainer.
pub struct Trainer {
    pub(crate) config: NerfConfig,
    pub(crate) backend: Box<dyn NerfBackend>,
    pub(crate) grid: OccupancyGrid,
    pub(crate) keyframes: Vec<Keyframe>,
    pub(crate) origin: Option<Vector3<f64>>,
    pub(crate) step: u64,
    pub(crate) next_id: u64,
    pub(crate) counters: TrainerCounters,
    pub(crate) rng: Rng,
    samples_per_ray: f64,
    /// The medium's coefficients are held (not learnt) while set ([`Trainer::set_water`]).
    medium_held: bool,
    batch: RayBatch,
    /// The keyframe (index) of each ray of the batch, when the step refines poses.
    batch_keyframes: Vec<u32>,
    /// Pose refinement was asked for on a backend that cannot compute pose gradients (logged once).
    pose_gradients_missing: bool,
    /// Loop constraints registered ([`crate::poses::loops`]).
    loop_edges: Vec<crate::poses::loops::LoopEdge>,
    /// The step at which each pair of keyframes (earlier id, later id) was last registered.
    loop_tried: std::collections::BTreeMap<(u64, u64), u64>,
    /// What the keyframes' pixels are.
    pub(crate) frame_source: FrameSource,
    /// The occupancy update's buffers (one batch).
    occupancy_buffers: UpdateBuffers,
    last: StepStats,
}

impl std::fmt::Debug for Trainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Trainer")
            .field("backend", &self.backend.describe())
            .field("step", &self.step)
            .field("keyframes", &self.keyframes.len())
            .finish()
    }
}

impl Trainer {
    /// What the keyframes' pixels are (kept in checkpoints).
    pub fn frame_source(&self) -> FrameSource {
        self.frame_source
    }

    /// Says what the keyframes' pixels are.
    pub fn set_frame_source(&mut self, source: FrameSource) {
        self.frame_source = source;
    }

    /// A trainer on the CPU backend.
    pub fn new(config: NerfConfig) -> Result<Self, NerfError> {
        Self::on(config, BackendChoice::Cpu)
    }

    /// A trainer on the backend `choice` names ([`crate::gpu::make_backend`]).
    pub fn on(config: NerfConfig, choice: BackendChoice) -> Result<Self, NerfError> {
        config.validate()?;
        let model = config.model()?;
        let backend = crate::gpu::make_backend(model, config.train.seed, choice)?;
        Self::with_backend(config, backend)
    }

    /// A trainer on a given backend (its model must be built from `config.grid`).
    pub fn with_backend(config: NerfConfig, backend: Box<dyn NerfBackend>) -> Result<Self, NerfError> {
        config.validate()?;
        let seed = config.train.seed;
        Ok(Trainer {
            grid: OccupancyGrid::new(config.occupancy.clone(), config.march.min_step_m),
            config,
            backend,
            keyframes: Vec::new(),
            origin: None,
            step: 0,
            next_id: 0,
            counters: TrainerCounters::default(),
            rng: Rng::new(seed, 21),
            samples_per_ray: 64.0,
            medium_held: false,
            batch: RayBatch::default(),
            batch_keyframes: Vec::new(),
            pose_gradients_missing: false,
            loop_edges: Vec::new(),
            loop_tried: std::collections::BTreeMap::new(),
            frame_source: FrameSource::Unknown,
            occupancy_buffers: UpdateBuffers::default(),
            last: StepStats::default(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &NerfConfig {
        &self.config
    }
    /// Steps done.
    pub fn step_count(&self) -> u64 {
        self.step
    }
    /// Keyframes held.
    pub fn keyframes(&self) -> &[Keyframe] {
        &self.keyframes
    }
    /// Life counters.
    pub fn counters(&self) -> TrainerCounters {
        self.counters
    }
    /// The occupancy grid. A GPU backend updates its own copy, and the estimates reach this
    /// one a few steps later (at once after [`Trainer::flush`]); checkpoints take the device's.
    pub fn occupancy(&self) -> &OccupancyGrid {
        &self.grid
    }
    /// World position (odom) of the model origin: the first keyframe's camera centre.
    pub fn origin(&self) -> Option<Vector3<f64>> {
        self.origin
    }
    /// Statistics of the last step.
    pub fn last_step(&self) -> StepStats {
        self.last
    }
    /// Which backend computes.
    pub fn backend_description(&self) -> String {
        self.backend.describe()
    }
    /// The backend (e.g. to compare two backends call for call).
    pub fn backend_mut(&mut self) -> &mut dyn NerfBackend {
        self.backend.as_mut()
    }

    /// Adds a keyframe: `image` (`intrinsics.width × height` RGB pixels) seen from the
    /// camera-to-world `pose` (odom, optical axes). Returns its id. Rejects wrong sizes,
    /// non-finite values and improper poses; evicts the most redundant keyframe at the cap.
    /// Its stamp is unknown: see [`Trainer::add_keyframe_at`].
    pub fn add_keyframe(
        &mut self,
        image: KeyframeImage<'_>,
        intrinsics: Intrinsics,
        pose: Isometry3<f64>,
    ) -> Result<u64, NerfError> {
        self.add_keyframe_at(image, intrinsics, pose, None)
    }

    /// The next keyframe's id will be at least `next_id` (ids stay increasing): trainers that
    /// share keyframes (spatial tiles) give a keyframe the same id in each.
    pub fn reserve_ids(&mut self, next_id: u64) {
        self.next_id = self.next_id.max(next_id);
    }

    /// The id the next keyframe gets (one more than the last one given, or reserved).
    pub fn next_id(&self) -> u64 {
        self.next_id
    }

    /// [`Trainer::add_keyframe`] with the image's stamp (ns since the epoch): its pose starts
    /// from the correction interpolated from the keyframes around it in time
    /// ([`Trainer::correction_at`]).
    pub fn add_keyframe_at(
        &mut self,
        image: KeyframeImage<'_>,
        intrinsics: Intrinsics,
        pose: Isometry3<f64>,
        stamp_ns: Option<u64>,
    ) -> Result<u64, NerfError> {
        intrinsics.validate().map_err(|e| NerfError::BadKeyframe(e.to_string()))?;
        validate_pose(&pose).map_err(|e| NerfError::BadKeyframe(e.to_string()))?;
        let n = intrinsics.width as usize * intrinsics.height as usize * 3;
        let rgb = match image {
            KeyframeImage::Rgb8(px) => {
                if px.len() != n {
                    return Err(NerfError::BadKeyframe(format!(
                        "image has {} values, {}x{} RGB needs {n}",
                        px.len(),
                        intrinsics.width,
                        intrinsics.height
                    )));
                }
                px.to_vec()
            }
            KeyframeImage::RgbF32(px) => {
                if px.len() != n {
                    return Err(NerfError::BadKeyframe(format!("image has {} values, needs {n}", px.len())));
                }
                if let Some(i) = px.iter().position(|v| !v.is_finite()) {
                    return Err(NerfError::BadKeyframe(format!("image value {i} is not finite")));
                }
                px.iter().map(|v| (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8).collect()
            }
        };
        let learnt = LearntCorrection::new(stamp_ns.map(|s| self.correction_at(s)).unwrap_or_default());
        let origin = *self.origin.get_or_insert(pose.translation.vector);
        let camera = Camera::from_pose(&learnt.value.apply(&pose), &origin);
        let m = &self.config.march;
        // the backend's newest estimates first: the grid changes here
        self.backend.receive_occupancy(&mut self.grid, true)?;
        self.grid.cover_frustum(&camera, &intrinsics, m.near_m as f32, m.far_m as f32);
        let id = self.next_id;
        self.next_id += 1;
        // the lowest slot no keyframe holds (there is one more slot than keyframes kept)
        let exposure_slot =
            self.slots_held(self.config.train.max_keyframes + 1).iter().position(|t| !t).unwrap_or(0) as u32;
        self.keyframes.push(Keyframe {
            id,
            intrinsics,
            pose,
            rgb,
            exposure_slot,
            stamp_ns,
            pose_variance: None,
            learnt,
            camera,
        });
        if self.config.poses.enabled {
            self.check_odometry_jump(self.keyframes.len() - 1);
        }
        while self.keyframes.len() > self.config.train.max_keyframes {
            let victim = most_redundant(&self.keyframes);
            log::debug!(
                "keyframe cap {}: evicting keyframe {}",
                self.config.train.max_keyframes,
                self.keyframes[victim].id
            );
            self.keyframes.remove(victim);
            self.counters.evicted_keyframes += 1;
        }
        self.sync_exposure_slots(&[exposure_slot as usize])?;
        Ok(id)
    }

    /// Sets the variances of keyframe `id`'s odometry pose (`None`: the odometry gave none),
    /// which the absolute pose prior takes its σ from. An unknown id (evicted, say) is ignored;
    /// a variance that is negative or not finite is refused.
    pub fn set_pose_variance(
        &mut self,
        id: u64,
        variance: Option<uw_msgs::geometry::PoseVariance>,
    ) -> Result<(), NerfError> {
        if let Some(v) = &variance
            && !v.diagonal.iter().all(|x| x.is_finite() && *x >= 0.0)
        {
            return Err(NerfError::BadKeyframe(format!("pose variances {:?} must be finite and ≥ 0", v.diagonal)));
        }
        if let Some(k) = self.keyframes.iter_mut().find(|k| k.id == id) {
            k.pose_variance = variance;
        }
        Ok(())
    }

    /// The learnt exposure of each keyframe (in [`Trainer::keyframes`] order): per-channel
    /// gains, whose geometric mean over the keyframes is 1; all ones without the exposure term
    /// or when a GPU's parameters cannot be read.
    pub fn exposures(&self) -> Vec<[f32; 3]> {
        let model = self.backend.model();
        let dense = self.backend.dense_params();
        let at = |k: &Keyframe, c: usize| {
            let slot = model.exposure_slot(Some(k.exposure_slot))?;
            dense.get(model.exposure_offset() - model.density_offset() + 3 * slot + c).map(|v| v.exp())
        };
        self.keyframes.iter().map(|k| std::array::from_fn(|c| at(k, c).unwrap_or(1.0))).collect()
    }

    /// Tells the backend which exposure slots the keyframes hold, resetting `fresh` ones.
    pub(crate) fn sync_exposure_slots(&mut self, fresh: &[usize]) -> Result<(), NerfError> {
        let in_use = self.slots_held(self.backend.model().exposure_slots);
        self.backend.set_exposure_slots(&in_use, fresh)?;
        Ok(())
    }

    /// Which of the first `slots` exposure slots the keyframes hold.
    fn slots_held(&self, slots: usize) -> Vec<bool> {
        let mut held = vec![false; slots];
        for k in &self.keyframes {
            if let Some(h) = held.get_mut(k.exposure_slot as usize) {
                *h = true;
            }
        }
        held
    }

    /// Re-evaluates the occupancy grid with the current model.
    pub fn update_occupancy(&mut self) -> Result<(), NerfError> {
        let seed = self.rng.next_u64() as u32;
        self.backend.update_occupancy(&mut self.grid, seed, &mut self.occupancy_buffers)?;
        self.counters.occupancy_updates += 1;
        Ok(())
    }

    /// Waits for the backend's submitted steps (a GPU backend reports steps asynchronously)
    /// and folds their statistics in; returns the newest.
    pub fn flush(&mut self) -> Result<StepStats, NerfError> {
        let stats = self.backend.flush()?;
        self.take_stats(stats);
        self.backend.receive_occupancy(&mut self.grid, true)?;
        Ok(self.last)
    }

    fn take_stats(&mut self, stats: StepStats) {
        if stats.steps == 0 {
            return;
        }
        if stats.rays > 0 {
            let spr = stats.samples as f64 / stats.rays as f64;
            self.samples_per_ray = 0.8 * self.samples_per_ray + 0.2 * spr.max(1.0);
        }
        self.counters.dropped_rays += stats.dropped_rays as u64;
        if stats.skipped {
            self.counters.skipped_steps += 1;
            log::warn!("step {}: loss {} not finite, step skipped", self.step, stats.loss);
        }
        self.last = stats;
    }

    /// One training step over rays from all keyframes. Errs only when there is no keyframe.
    pub fn step(&mut self) -> Result<StepStats, NerfError> {
        if self.keyframes.is_empty() {
            return Err(NerfError::NoKeyframes);
        }
        self.backend.receive_occupancy(&mut self.grid, false)?;
        if self.step.is_multiple_of(self.config.occupancy.update_interval) {
            self.update_occupancy()?;
        }
        let t = &self.config.train;
        let (samples, max_rays) = self.backend.step_batch(t);
        let want = (samples as f64 / self.samples_per_ray.max(1.0)) as usize;
        let rays = (want.clamp(t.min_rays_per_step, max_rays.max(t.min_rays_per_step))).div_ceil(RAYS_PER_BLOCK)
            * RAYS_PER_BLOCK;
        self.batch.clear();
        self.batch_keyframes.clear();
        let refine = self.pose_gradient_step();
        self.batch.pose_gradients = refine;
        self.batch.annealing = self.annealing();
        for _ in 0..rays {
            let k = self.rng.below(self.keyframes.len() as u64) as usize;
            if refine {
                self.batch_keyframes.push(k as u32);
            }
            let kf = &self.keyframes[k];
            self.batch.slots.push(kf.exposure_slot);
            push_random_ray(&mut self.batch, &mut self.rng, &kf.camera, &kf.intrinsics, &kf.rgb);
        }
        let adam = AdamStep {
            lr: self.config.learning_rate(self.step) as f32,
            beta1: t.beta1 as f32,
            beta2: t.beta2 as f32,
            epsilon: t.epsilon as f32,
            medium_lr_factor: if self.medium_held { 0.0 } else { t.medium_learning_rate_factor as f32 },
        };
        let weights = LossWeights {
            huber_delta: t.huber_delta as f32,
            transmittance: t.transmittance_loss as f32,
            distortion: t.distortion_loss as f32,
        };
        let stats = self.backend.train_step(&self.batch, &self.grid, &self.config.march, &weights, &adam)?;
        self.take_stats(stats);
        if refine && !stats.skipped {
            self.gather_pose_gradients(stats.mse);
        }
        if self.pose_solve_step() {
            self.solve_poses()?;
        }
        self.step += 1;
        Ok(stats)
    }

    /// Renders the view of a camera at the camera-to-world `pose` (odom, optical axes), through
    /// the water.
    pub fn render(&mut self, pose: &Isometry3<f64>, intrinsics: &Intrinsics) -> Result<Rendered, NerfError> {
        self.render_view(pose, intrinsics, MediumView::WithWater)
    }

    /// The fitted water: the medium's coefficients (zero without a medium model) and the
    /// medium color averaged over the keyframes' viewing axes (mid-grey before any keyframe).
    pub fn water(&self) -> WaterEstimate {
        let fitted = self.fitted_water();
        let mut color = [0.0f64; 3];
        for kf in &self.keyframes {
            let c = fitted.color(&kf.camera.forward());
            for k in 0..3 {
                color[k] += c[k] as f64 / self.keyframes.len() as f64;
            }
        }
        if self.keyframes.is_empty() {
            color = [0.5; 3];
        }
        WaterEstimate {
            attenuation: fitted.medium.attenuation.map(|v| v as f64),
            backscatter: fitted.medium.backscatter.map(|v| v as f64),
            color,
        }
    }

    /// The medium and the water-color weights of the backend's current parameters.
    pub fn fitted_water(&self) -> FittedWater {
        let dense = self.backend.dense_params();
        let model = self.backend.model();
        let at = |offset: usize| dense.get(offset - model.density_offset()..).unwrap_or(&[]);
        let medium = if model.medium { crate::model::medium_from(at(model.medium_offset())) } else { Medium::clear() };
        FittedWater { medium, weights: at(model.water_offset()).to_vec() }
    }

    /// Sets the model's water to `medium` and the veiling light `color` (the same along every
    /// direction), their optimiser moments cleared; with `hold`, the medium's coefficients stay
    /// at these values from now on (the water color keeps learning). Values are clamped to the
    /// model's ranges. Nothing changes for a model without a medium.
    pub fn set_water(&mut self, medium: &Medium<f32>, color: [f32; 3], hold: bool) -> Result<(), NerfError> {
        let model = self.backend.model().clone();
        if !model.medium {
            return Ok(());
        }
        let mut state = self.backend.state()?;
        let coefficients = medium.attenuation.iter().chain(&medium.backscatter);
        let (mo, wo) = (model.medium_offset(), model.water_offset());
        for (i, &c) in coefficients.enumerate() {
            state.params[mo + i] = c.clamp(1e-4, crate::model::MAX_MEDIUM_COEFFICIENT as f32).ln();
        }
        // the constant SH term carries the color; the directional terms start at zero
        let y00 = crate::sh::constant_term();
        for j in 0..crate::sh::SH_DIM {
            for k in 0..3 {
                let p = color[k].clamp(1e-3, 1.0 - 1e-3);
                state.params[wo + j * 3 + k] = if j == 0 { (p / (1.0 - p)).ln() / y00 } else { 0.0 };
            }
        }
        for i in (wo..wo + crate::sh::SH_DIM * 3).chain(mo..mo + crate::model::MEDIUM_PARAMS) {
            state.adam_m[i] = 0.0;
            state.adam_v[i] = 0.0;
        }
        self.backend.load_state(state).map_err(|e| NerfError::BadRequest(format!("setting the water: {e}")))?;
        self.medium_held = hold;
        Ok(())
    }

    /// Whether the medium's coefficients are held ([`Trainer::set_water`]).
    pub fn medium_held(&self) -> bool {
        self.medium_held
    }

    /// The camera of a requested view (a render, a pose fit) in the model frame; errs on bad
    /// intrinsics or pose, or before the first keyframe.
    pub(crate) fn requested_camera(&self, pose: &Isometry3<f64>, intrinsics: &Intrinsics) -> Result<Camera, NerfError> {
        let origin = self.origin.ok_or(NerfError::NoKeyframes)?;
        intrinsics.validate().map_err(|e| NerfError::BadRequest(e.to_string()))?;
        validate_pose(pose).map_err(|e| NerfError::BadRequest(e.to_string()))?;
        Ok(Camera::from_pose(pose, &origin))
    }

    /// [`Trainer::render`] through the water or of the water-free scene.
    pub fn render_view(
        &mut self,
        pose: &Isometry3<f64>,
        intrinsics: &Intrinsics,
        view: MediumView,
    ) -> Result<Rendered, NerfError> {
        self.render_with_depth(pose, intrinsics, view, SurfaceDepth::Median)
    }

    /// [`Trainer::render_view`] with the depth of the kind `surface` asks for.
    pub fn render_with_depth(
        &mut self,
        pose: &Isometry3<f64>,
        intrinsics: &Intrinsics,
        view: MediumView,
        surface: SurfaceDepth,
    ) -> Result<Rendered, NerfError> {
        let camera = self.requested_camera(pose, intrinsics)?;
        let (w, h) = (intrinsics.width as usize, intrinsics.height as usize);
        let mut rays = RayBatch::default();
        for v in 0..h {
            for u in 0..w {
                rays.origins.push(camera.origin);
                rays.dirs.push(camera.pixel_dir(intrinsics, u as f32 + 0.5, v as f32 + 0.5));
            }
        }
        rays.jitter = vec![0.5; w * h];
        rays.annealing = self.annealing();
        let mut rgb = vec![[0.0; 3]; w * h];
        let mut depth = vec![0.0; w * h];
        let samples =
            self.backend.render_rays(&rays, &self.grid, &self.config.march, view, surface, &mut rgb, &mut depth)?;
        let fwd = camera.forward();
        let far = self.config.march.far_m as f32;
        for (d, dir) in depth.iter_mut().zip(&rays.dirs) {
            // `far` (no surface) stays exactly `far`, whatever the pixel's angle
            if *d < far {
                *d *= dir[0] * fwd[0] + dir[1] * fwd[1] + dir[2] * fwd[2];
            }
        }
        Ok(Rendered {
            width: intrinsics.width,
            height: intrinsics.height,
            rgb,
            depth,
            samples,
            camera: *intrinsics,
            pose: *pose,
        })
    }

    /// A quick preview: [`Trainer::render`] at `scale` times the resolution.
    pub fn render_preview(
        &mut self,
        pose: &Isometry3<f64>,
        intrinsics: &Intrinsics,
        scale: f64,
    ) -> Result<Rendered, NerfError> {
        self.render_scaled(pose, intrinsics, scale, MediumView::WithWater)
    }

    /// [`Trainer::render_view`] at `scale` times the resolution, in (0, 1].
    pub fn render_scaled(
        &mut self,
        pose: &Isometry3<f64>,
        intrinsics: &Intrinsics,
        scale: f64,
        view: MediumView,
    ) -> Result<Rendered, NerfError> {
        self.render_scaled_with_depth(pose, intrinsics, scale, view, SurfaceDepth::Median)
    }

    /// [`Trainer::render_scaled`] with the depth of the kind `surface` asks for.
    pub fn render_scaled_with_depth(
        &mut self,
        pose: &Isometry3<f64>,
        intrinsics: &Intrinsics,
        scale: f64,
        view: MediumView,
        surface: SurfaceDepth,
    ) -> Result<Rendered, NerfError> {
        if !(scale > 0.0 && scale <= 1.0) {
            return Err(NerfError::BadRequest(format!("render scale {scale} outside (0, 1]")));
        }
        let scaled = if scale == 1.0 { *intrinsics } else { intrinsics.scaled(scale) };
        self.render_with_depth(pose, &scaled, view, surface)
    }
}

/// Adds the ray of a random pixel of `rgb` (RGB8 of `intrinsics`, seen by `camera`) to
/// `batch`, jittered within the pixel, with the pixel's colour as its target.
pub(crate) fn push_random_ray(
    batch: &mut RayBatch,
    rng: &mut Rng,
    camera: &Camera,
    intrinsics: &Intrinsics,
    rgb: &[u8],
) {
    let (w, h) = (intrinsics.width as u64, intrinsics.height as u64);
    let px = rng.below(w * h) as usize;
    let (u, v) = ((px as u64 % w) as f32, (px as u64 / w) as f32);
    let d = camera.pixel_dir(intrinsics, u + rng.uniform_f32(), v + rng.uniform_f32());
    batch.origins.push(camera.origin);
    batch.dirs.push(d);
    let c = &rgb[px * 3..px * 3 + 3];
    batch.targets.push([c[0] as f32 / 255.0, c[1] as f32 / 255.0, c[2] as f32 / 255.0]);
    batch.jitter.push(rng.uniform_f32());
}

/// Index of the keyframe nearest to another (camera centres in metres plus viewing-axis angle
/// in radians, 1 rad counting as 1 m); the older of a pair goes.
fn most_redundant(kfs: &[Keyframe]) -> usize {
    let mut best = (f64::INFINITY, 0);
    for (i, a) in kfs.iter().enumerate() {
        let za = a.pose.rotation * Vector3::z();
        for (j, b) in kfs.iter().enumerate() {
            if i == j {
                continue;
            }
            let zb = b.pose.rotation * Vector3::z();
            let d =
                (a.pose.translation.vector - b.pose.translation.vector).norm() + za.dot(&zb).clamp(-1.0, 1.0).acos();
            if d < best.0 || (d == best.0 && a.id < kfs[best.1].id) {
                best = (d, i);
            }
        }
    }
    best.1
}
