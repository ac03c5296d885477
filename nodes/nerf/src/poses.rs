//! Pose refinement: a correction per keyframe, learnt with the field, that moves the camera
//! from where odometry put it to where its image fits the model.
//!
//! A correction is a rotation `ω` (axis × angle, world frame, about the camera centre) and a
//! translation `τ` (world, metres): the corrected camera is `(exp(ω)·R, c + τ)` for an odometry
//! camera `(R, c)`. Rotating about the camera centre rather than the world origin keeps the two
//! parts independent (no lever arm), and small corrections interpolate linearly between
//! keyframes, so the correction at any stamp is defined ([`interpolate`]).
//!
//! A correction learns from its keyframe's rays in the training steps: each ray's gradient
//! `q` of its squared colour error with respect to the six parameters (from
//! [`crate::backend::NerfBackend::ray_gradients`]). Every `solve_interval` steps it takes one
//! damped Gauss-Newton step on the rays gathered since its last one, with the field as it is:
//! the rays' log-likelihood at the residual variance `s²` has the gradient `Σ q / s²` and, as
//! `E[q qᵀ] = s²·JᵀJ`, the Gauss-Newton matrix `Σ q qᵀ / s⁴`. Unlike a gradient step (Adam was
//! tried: see `docs/poses.md`), the step goes to the optimum the rays point at, so the noise of
//! a few hundred rays leaves the correction near the optimum instead of random-walking. Each
//! step is bounded. Two priors join the log-likelihood, weighted by `w`:
//! - an absolute prior `½·w·(|τ|²/σ_t² + |ω|²/σ_r²)` holding it to odometry (σ from the
//!   odometry's covariance where the keyframe has one), scaled by the keyframe's share of the
//!   trajectory's time so that its total does not grow with the keyframe density;
//! - a relative prior `½·w·|x_k − x_j|²/(σ²·Δt)` between keyframes consecutive in time:
//!   odometry is good over short spans, so corrections change slowly along the trajectory.
//!
//! The keyframes take their steps together: the relative prior couples each to its neighbours
//! in time, and the whole chain's system is solved at once ([`chain`]).
//!
//! The corrections learn after the field has trained alone for a warm-up.

pub(crate) mod chain;
pub mod loops;
pub(crate) mod register;

pub use loops::LoopClosureConfig;

use nalgebra::{Isometry3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};
use serde::{Deserialize, Serialize};

/// Smallest σ of the absolute prior's translation taken from a covariance, metres: an odometry
/// that claims to be exact (its first message, say) does not freeze its keyframe.
pub const MIN_PRIOR_TRANSLATION_M: f64 = 1e-3;
/// Smallest σ of the absolute prior's rotation taken from a covariance, radians.
pub const MIN_PRIOR_ROTATION_RAD: f64 = 1e-4;

/// Pose refinement settings (`NerfConfig::poses`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PoseRefineConfig {
    /// Learn a correction per keyframe. Default false.
    pub enabled: bool,
    /// Steps the field trains alone before the poses learn: a correction needs a field that
    /// already has the scene's shape. Default 300.
    pub warmup_steps: u64,
    /// The training step's rays give pose gradients every this many steps (they cost about a
    /// fifth of a step on the CPU), ≥ 1. Default 3.
    pub gradient_interval: u64,
    /// Each keyframe's correction takes a Gauss-Newton step every this many steps, on the
    /// gradients gathered since its last one (a keyframe with fewer than 64 rays gathered
    /// waits), ≥ 1. Default 30.
    pub solve_interval: u64,
    /// Coarse-to-fine annealing of the hash grid (BARF): over the first this many training
    /// steps the finer levels' features fade in one after another (0: off), so that while the
    /// poses settle the field cannot learn the odometry's inconsistencies as detail. CPU
    /// backend. Default 0.
    pub anneal_steps: u64,
    /// Levels on from the start of the annealing, ≥ 1. Default 4.
    pub anneal_start_levels: usize,
    /// Levenberg-Marquardt damping: the Gauss-Newton matrix's diagonal is scaled by 1 + this,
    /// ≥ 0. Default 0.5.
    pub damping: f64,
    /// Largest translation of one step, metres. Default 0.02.
    pub max_step_translation_m: f64,
    /// Largest rotation of one step, radians. Default 0.005.
    pub max_step_rotation_rad: f64,
    /// Weight of the priors against the photometric term (both log-likelihoods; see the
    /// module docs), ≥ 0. Default 1.
    pub prior_weight: f64,
    /// Take the absolute prior's σ per axis from the keyframe's odometry covariance where it
    /// has one (`Trainer::set_pose_variance`), held within [`MIN_PRIOR_TRANSLATION_M`] ..
    /// `max_translation_m` and [`MIN_PRIOR_ROTATION_RAD`] .. `max_rotation_rad`; axes without
    /// a variance take `prior_translation_m` / `prior_rotation_rad`. Default true.
    pub prior_from_covariance: bool,
    /// σ of the absolute prior's translation, metres, for a keyframe whose odometry gives no
    /// covariance. Default 0.3 (dead reckoning drifts by decimetres).
    pub prior_translation_m: f64,
    /// σ of the absolute prior's rotation, radians, likewise. Default 0.05 (about 3°).
    pub prior_rotation_rad: f64,
    /// The absolute prior counts in full once per this many seconds of trajectory: a keyframe
    /// whose share of time (half the gaps to its neighbours in time) is shorter carries that
    /// fraction of it. The odometry's error is one slowly drifting process, so keyframes
    /// close in time are not independent witnesses of it, and denser keyframes must not hold
    /// the trajectory harder. 0: every keyframe carries the whole prior. Default 1.
    pub absolute_prior_interval_s: f64,
    /// Keyframes that follow the last anchor in time by less than this (seconds) are
    /// followers: their correction is interpolated between the anchors around them in time
    /// instead of learnt, their rays move those anchors (each by its share), and the anchors
    /// alone carry the corrections, the priors and the loop constraints. Dense keyframes then
    /// give the field and the solve more views without giving the solve more unknowns than the
    /// loops can hold. A keyframe after an odometry jump, or without a stamp, is always an
    /// anchor. 0: every keyframe is an anchor. Default 0.8 (about the spacing of keyframes
    /// chosen as the best of three: docs/poses.md).
    pub anchor_interval_s: f64,
    /// σ of the change of the translation correction between keyframes, metres per √s.
    /// Default 0.02.
    pub relative_translation_m: f64,
    /// σ of the change of the rotation correction between keyframes, radians per √s.
    /// Default 0.005.
    pub relative_rotation_rad: f64,
    /// Odometry moving faster than this between two keyframes consecutive in time (m/s) has
    /// jumped (a reset or a fault): the relative prior does not tie those two, so one side
    /// never drags the other. Default 3 (ROVs and AUVs fly below 2 m/s).
    pub max_odometry_speed_mps: f64,
    /// A correction beyond this translation (metres) has diverged: its keyframe is dropped.
    /// Default 1.
    pub max_translation_m: f64,
    /// A correction beyond this rotation (radians) has diverged likewise. Default 0.3.
    pub max_rotation_rad: f64,
    /// Loop constraints between keyframes far apart in time ([`loops`]).
    pub loops: LoopClosureConfig,
}

impl Default for PoseRefineConfig {
    fn default() -> Self {
        PoseRefineConfig {
            enabled: false,
            warmup_steps: 300,
            gradient_interval: 3,
            solve_interval: 30,
            anneal_steps: 0,
            anneal_start_levels: 4,
            damping: 0.5,
            max_step_translation_m: 0.02,
            max_step_rotation_rad: 0.005,
            prior_weight: 1.0,
            prior_from_covariance: true,
            prior_translation_m: 0.3,
            prior_rotation_rad: 0.05,
            absolute_prior_interval_s: 1.0,
            anchor_interval_s: 0.8,
            relative_translation_m: 0.02,
            relative_rotation_rad: 0.005,
            max_odometry_speed_mps: 3.0,
            max_translation_m: 1.0,
            max_rotation_rad: 0.3,
            loops: LoopClosureConfig::default(),
        }
    }
}

impl PoseRefineConfig {
    pub(crate) fn check(&self) -> Result<(), String> {
        let positive = [
            self.max_step_translation_m,
            self.max_step_rotation_rad,
            self.prior_translation_m,
            self.prior_rotation_rad,
            self.relative_translation_m,
            self.relative_rotation_rad,
            self.max_odometry_speed_mps,
            self.max_translation_m,
            self.max_rotation_rad,
        ];
        self.loops.check()?;
        if !positive.iter().all(|v| v.is_finite() && *v > 0.0) {
            return Err("poses: step bounds, prior σ and bounds must be finite and > 0".into());
        }
        if !(1..=1000).contains(&self.gradient_interval) {
            return Err(format!("poses: gradient_interval {} outside 1..=1000", self.gradient_interval));
        }
        if !(1..=100_000).contains(&self.solve_interval) {
            return Err(format!("poses: solve_interval {} outside 1..=100000", self.solve_interval));
        }
        if self.anneal_start_levels == 0 {
            return Err("poses: anneal_start_levels must be ≥ 1".into());
        }
        for (name, v) in [
            ("prior_weight", self.prior_weight),
            ("damping", self.damping),
            ("absolute_prior_interval_s", self.absolute_prior_interval_s),
            ("anchor_interval_s", self.anchor_interval_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("poses: {name} must be finite and ≥ 0"));
            }
        }
        Ok(())
    }

    /// The absolute prior's σ for a keyframe whose odometry gave `variance`, in the
    /// correction's order (rotation about x, y, z, then translation x, y, z).
    pub fn absolute_sigma(&self, variance: Option<&uw_msgs::geometry::PoseVariance>) -> [f64; 6] {
        let (r, t) = (self.prior_rotation_rad, self.prior_translation_m);
        let mut sigma = [r, r, r, t, t, t];
        if let (true, Some(v)) = (self.prior_from_covariance, variance) {
            let s = v.sigmas();
            for axis in 0..3 {
                if let Some(st) = s[axis] {
                    sigma[3 + axis] =
                        st.clamp(MIN_PRIOR_TRANSLATION_M, self.max_translation_m.max(MIN_PRIOR_TRANSLATION_M));
                }
                if let Some(sr) = s[3 + axis] {
                    sigma[axis] = sr.clamp(MIN_PRIOR_ROTATION_RAD, self.max_rotation_rad.max(MIN_PRIOR_ROTATION_RAD));
                }
            }
        }
        sigma
    }
}

/// What a coarse-to-fine annealing (BARF) weighs at one step: the hash-grid levels' features
/// and the colour's view dependence. The default weighs nothing (all ones).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Annealing {
    /// Weight of each level's features; empty: all ones.
    pub levels: Vec<f32>,
    /// Weight of the colour network's view-direction terms beyond the constant one (a
    /// seabed is nearly Lambertian: while it is small, the colour cannot learn the odometry's
    /// disagreement between views from opposite sides as view dependence); None: 1.
    pub view: Option<f32>,
}

/// The annealing of `levels` hash-grid levels at `step` of `steps` with `start` levels on from
/// the beginning: level `l ≥ start` fades in as `(1 − cos(π·x))/2`, `x = clamp(α − (l −
/// start), 0, 1)`, `α` rising linearly from 0 to `levels − start` (BARF's schedule); the view
/// dependence fades in with the finest level. Nothing when annealing is off or over.
pub fn anneal(levels: usize, start: usize, steps: u64, step: u64) -> Annealing {
    if steps == 0 || step >= steps || start >= levels {
        return Annealing::default();
    }
    let alpha = (levels - start) as f64 * step as f64 / steps as f64;
    let weights: Vec<f32> = (0..levels)
        .map(|l| match l.checked_sub(start) {
            None => 1.0,
            Some(k) => {
                let x = (alpha - k as f64).clamp(0.0, 1.0);
                ((1.0 - (std::f64::consts::PI * x).cos()) / 2.0) as f32
            }
        })
        .collect();
    Annealing { view: weights.last().copied(), levels: weights }
}

/// Test-time pose fitting (BARF's evaluation protocol): the field frozen, a camera's pose
/// fitted to its own image by Gauss-Newton steps ([`crate::Trainer::fit_pose`]).
#[derive(Debug, Clone, PartialEq)]
pub struct PoseFitConfig {
    /// Gauss-Newton steps. Default 10.
    pub iterations: u32,
    /// Rays drawn from the image per step. Default 1024.
    pub rays: usize,
    /// Levenberg-Marquardt damping. Default 0.5.
    pub damping: f64,
    /// Largest step, metres and radians. Defaults 0.02 and 0.005.
    pub max_step_translation_m: f64,
    /// See `max_step_translation_m`.
    pub max_step_rotation_rad: f64,
    /// σ of the prior holding the pose near where it started, metres and radians (what keeps
    /// directions the image does not see determined). Defaults 0.3 and 0.05.
    pub prior_translation_m: f64,
    /// See `prior_translation_m`.
    pub prior_rotation_rad: f64,
}

impl Default for PoseFitConfig {
    fn default() -> Self {
        PoseFitConfig {
            iterations: 10,
            rays: 1024,
            damping: 0.5,
            max_step_translation_m: 0.02,
            max_step_rotation_rad: 0.005,
            prior_translation_m: 0.3,
            prior_rotation_rad: 0.05,
        }
    }
}

/// What a test-time pose fit found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseFit {
    /// The fitted camera-to-world pose.
    pub pose: Isometry3<f64>,
    /// The correction from the pose it started at.
    pub correction: PoseCorrection,
    /// Mean squared error per channel of the first and the last step's rays.
    pub mse: [f64; 2],
    /// Steps that moved the pose.
    pub steps: u32,
}

/// A pose correction (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PoseCorrection {
    /// Rotation about the camera centre, axis × angle (radians), world frame.
    pub rotation: [f64; 3],
    /// Translation, metres, world frame.
    pub translation: [f64; 3],
}

impl PoseCorrection {
    /// The corrected camera-to-world pose of an odometry pose.
    pub fn apply(&self, pose: &Isometry3<f64>) -> Isometry3<f64> {
        let turn = UnitQuaternion::from_scaled_axis(Vector3::from(self.rotation));
        Isometry3::from_parts(
            Translation3::from(pose.translation.vector + Vector3::from(self.translation)),
            turn * pose.rotation,
        )
    }
    /// Translation size, metres.
    pub fn translation_norm(&self) -> f64 {
        Vector3::from(self.translation).norm()
    }
    /// Rotation angle, radians.
    pub fn rotation_angle(&self) -> f64 {
        Vector3::from(self.rotation).norm()
    }
    fn as_array(&self) -> [f64; 6] {
        let (r, t) = (self.rotation, self.translation);
        [r[0], r[1], r[2], t[0], t[1], t[2]]
    }
    fn from_array(v: [f64; 6]) -> Self {
        PoseCorrection { rotation: [v[0], v[1], v[2]], translation: [v[3], v[4], v[5]] }
    }
    /// Whether every value is finite.
    pub fn is_finite(&self) -> bool {
        self.as_array().iter().all(|v| v.is_finite())
    }
}

/// The correction at `stamp_ns` from corrections at stamps (any order): linear between the two
/// around it, held beyond the ends, none without any.
pub fn interpolate(known: &[(u64, PoseCorrection)], stamp_ns: u64) -> PoseCorrection {
    let before = known.iter().filter(|(s, _)| *s <= stamp_ns).max_by_key(|(s, _)| *s);
    let after = known.iter().filter(|(s, _)| *s >= stamp_ns).min_by_key(|(s, _)| *s);
    match (before, after) {
        (Some((a, ca)), Some((b, cb))) if b > a => {
            let f = (stamp_ns - a) as f64 / (b - a) as f64;
            let (va, vb) = (ca.as_array(), cb.as_array());
            PoseCorrection::from_array(std::array::from_fn(|i| va[i] + f * (vb[i] - va[i])))
        }
        (Some((_, c)), _) | (None, Some((_, c))) => *c,
        (None, None) => PoseCorrection::default(),
    }
}

/// The weighted sum of corrections (weights summing to 1: a blend, as [`interpolate`] makes).
pub(crate) fn blend(parts: &[(PoseCorrection, f64)]) -> PoseCorrection {
    let mut sum = [0.0; 6];
    for (c, w) in parts {
        for (s, v) in sum.iter_mut().zip(c.as_array()) {
            *s += w * v;
        }
    }
    PoseCorrection::from_array(sum)
}

/// Rays a keyframe gathers before its correction takes a step: the 6×6 Gauss-Newton matrix is
/// estimated from them.
pub(crate) const MIN_RAYS_PER_SOLVE: u32 = 64;

/// Why a correction took no step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum SolveOutcome {
    /// It moved.
    Moved,
    /// Too few rays gathered yet: they are kept for the next solve.
    Waiting,
    /// A gradient was not finite, or the system had no solution: nothing moved, the
    /// gathered rays were dropped.
    Rejected,
}

/// A keyframe's correction while it learns: the value and what its rays have told since its
/// last step (see the module docs).
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct LearntCorrection {
    pub(crate) value: PoseCorrection,
    /// Σ of the rays' gradients of their squared error (rotation, translation).
    grad: Vector6<f64>,
    /// Σ of their outer products.
    outer: Matrix6<f64>,
    /// Σ of the mean squared error of the steps the rays came from.
    squared_error: f64,
    /// Rays gathered (a follower's rays count in their anchors by their shares).
    rays: f64,
    /// The priors' gradient and (diagonal) curvature, added just before a solve.
    prior_grad: Vector6<f64>,
    prior_curvature: Vector6<f64>,
}

impl LearntCorrection {
    pub(crate) fn new(value: PoseCorrection) -> Self {
        LearntCorrection { value, ..Default::default() }
    }

    /// Adds one ray: `g` is d loss / d (origin, direction) of a ray along `dir` in a step whose
    /// loss is `scale` times the sum of the rays' per-channel losses and whose mean squared
    /// error per channel is `mse`.
    pub(crate) fn add_ray(&mut self, dir: &[f32; 3], g: &[f32; 6], scale: f64, mse: f64) {
        let d = Vector3::new(dir[0] as f64, dir[1] as f64, dir[2] as f64);
        let g_d = Vector3::new(g[3] as f64, g[4] as f64, g[5] as f64);
        // a turn δω moves the direction by δω × d: d loss / d ω = d × g_d
        let g_w = d.cross(&g_d) / scale;
        let g_o = Vector3::new(g[0] as f64, g[1] as f64, g[2] as f64) / scale;
        let q = Vector6::new(g_w.x, g_w.y, g_w.z, g_o.x, g_o.y, g_o.z);
        self.grad += q;
        self.outer += q * q.transpose();
        self.squared_error += mse;
        self.rays += 1.0;
    }

    /// Rays gathered since the last step.
    #[cfg(test)]
    fn rays(&self) -> f64 {
        self.rays
    }

    /// Takes the rays gathered since the last step, leaving the value and the priors.
    pub(crate) fn take_rays(&mut self) -> LearntCorrection {
        let rays = LearntCorrection {
            grad: self.grad,
            outer: self.outer,
            squared_error: self.squared_error,
            rays: self.rays,
            ..LearntCorrection::new(self.value)
        };
        (self.grad, self.outer, self.squared_error, self.rays) = (Vector6::zeros(), Matrix6::zeros(), 0.0, 0.0);
        rays
    }

    /// Adds `share` of the rays gathered by `other`, a keyframe whose correction is `share` of
    /// this one's plus the rest from others: its gradient scaled by `share` (the chain rule),
    /// and its outer products by `share` too (the row sum of its Gauss-Newton matrix's part
    /// in this keyframe, lumped onto the diagonal block), so that a step which moves all of
    /// `other`'s anchors alike moves it as its own rays ask.
    pub(crate) fn add_rays_of(&mut self, other: &LearntCorrection, share: f64) {
        self.grad += other.grad * share;
        self.outer += other.outer * share;
        self.squared_error += other.squared_error * share;
        self.rays += other.rays * share;
    }

    /// Adds the prior `½·w·Σ (x_i − target_i)²/σ_i²`.
    pub(crate) fn add_prior(&mut self, target: &[f64; 6], weight: f64, sigma: &[f64; 6]) {
        let x = self.value.as_array();
        for i in 0..6 {
            let c = weight / (sigma[i] * sigma[i]);
            self.prior_grad[i] += c * (x[i] - target[i]);
            self.prior_curvature[i] += c;
        }
    }

    /// The value as six numbers (rotation, translation).
    pub(crate) fn values(&self) -> [f64; 6] {
        self.value.as_array()
    }

    /// This keyframe's part of a Gauss-Newton system: the priors added since the last solve
    /// (cleared) and, once [`MIN_RAYS_PER_SOLVE`] rays have come, the rays' damped
    /// Gauss-Newton matrix and gradient times `ray_weight` (the rays are then used up; with
    /// fewer they are kept). The outcome says which: `Moved` with the rays, `Waiting` without, `Rejected` when the
    /// rays' sums were not finite (they are dropped and only the priors remain).
    pub(crate) fn take_block(&mut self, damping: f64, ray_weight: f64) -> (Matrix6<f64>, Vector6<f64>, SolveOutcome) {
        let (prior_grad, prior_curvature) =
            (std::mem::take(&mut self.prior_grad), std::mem::take(&mut self.prior_curvature));
        let priors = Matrix6::from_diagonal(&prior_curvature);
        if self.rays < MIN_RAYS_PER_SOLVE as f64 {
            return (priors, prior_grad, SolveOutcome::Waiting);
        }
        let gathered = std::mem::replace(self, LearntCorrection::new(self.value));
        let s2 = (gathered.squared_error / gathered.rays).max(1e-8);
        // squared-error log-likelihood of the rays at residual variance s²: its gradient is
        // Σ q / s², and E[q qᵀ] = s²·JᵀJ gives the Gauss-Newton matrix Σ q qᵀ / s⁴
        let mut h = gathered.outer * (ray_weight / (s2 * s2));
        for i in 0..6 {
            h[(i, i)] *= 1.0 + damping;
        }
        let g = gathered.grad * (ray_weight / s2);
        if !(g.iter().all(|v| v.is_finite()) && h.iter().all(|v| v.is_finite())) {
            return (priors, prior_grad, SolveOutcome::Rejected);
        }
        (h + priors, g + prior_grad, SolveOutcome::Moved)
    }

    /// Moves the correction by `step` (rotation, translation), each part bounded by
    /// `max_step` (radians, metres).
    pub(crate) fn take_step(&mut self, step: &Vector6<f64>, max_step: [f64; 2]) {
        let (turn, shift) = (step.fixed_rows::<3>(0).into_owned(), step.fixed_rows::<3>(3).into_owned());
        let bounded = |v: Vector3<f64>, max: f64| if v.norm() > max { v * (max / v.norm()) } else { v };
        let (turn, shift) = (bounded(turn, max_step[0]), bounded(shift, max_step[1]));
        let mut x = self.value.as_array();
        for i in 0..3 {
            x[i] += turn[i];
            x[3 + i] += shift[i];
        }
        self.value = PoseCorrection::from_array(x);
    }

    /// One damped Gauss-Newton step of this correction alone on what the rays told and the
    /// priors ([`LearntCorrection::take_block`]), bounded by `max_step` (radians, metres).
    pub(crate) fn solve(&mut self, damping: f64, max_step: [f64; 2]) -> SolveOutcome {
        let (h, g, outcome) = self.take_block(damping, 1.0);
        if outcome != SolveOutcome::Moved {
            return outcome;
        }
        let Some(chol) = h.cholesky() else {
            return SolveOutcome::Rejected;
        };
        self.take_step(&-chol.solve(&g), max_step);
        SolveOutcome::Moved
    }
}

/// What pose refinement has done in a trainer's life.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseCounters {
    /// Steps whose pose gradients were not finite (the corrections kept their values).
    pub skipped_updates: u64,
    /// Keyframes dropped because their correction left its bounds.
    pub diverged_keyframes: u64,
    /// Loop registrations accepted ([`loops`]).
    #[serde(default)]
    pub loop_registrations: u64,
    /// Loop registrations refused (too little overlap, no convergence, or too far from where
    /// the corrections had the camera).
    #[serde(default)]
    pub loop_refusals: u64,
}

/// Sizes of the corrections the keyframes hold.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct CorrectionSizes {
    /// Keyframes.
    pub keyframes: usize,
    /// Mean translation, metres.
    pub mean_translation_m: f64,
    /// Largest translation, metres.
    pub max_translation_m: f64,
    /// Mean rotation, degrees.
    pub mean_rotation_deg: f64,
    /// Largest rotation, degrees.
    pub max_rotation_deg: f64,
    /// Pairs of keyframes consecutive in time whose odometry jumped between them
    /// ([`PoseRefineConfig::max_odometry_speed_mps`]): not tied by the relative prior.
    #[serde(default)]
    pub odometry_jumps: usize,
    /// Keyframes whose odometry gave a covariance (their absolute prior's σ, with
    /// [`PoseRefineConfig::prior_from_covariance`]).
    #[serde(default)]
    pub with_covariance: usize,
    /// Loop constraints held ([`loops`]).
    #[serde(default)]
    pub loops: usize,
}

impl CorrectionSizes {
    /// The sizes of `corrections`.
    pub fn of<'a>(corrections: impl IntoIterator<Item = &'a PoseCorrection>) -> Self {
        let mut s = CorrectionSizes::default();
        for c in corrections {
            let (t, r) = (c.translation_norm(), c.rotation_angle().to_degrees());
            s.keyframes += 1;
            s.mean_translation_m += t;
            s.mean_rotation_deg += r;
            s.max_translation_m = s.max_translation_m.max(t);
            s.max_rotation_deg = s.max_rotation_deg.max(r);
        }
        if s.keyframes > 0 {
            s.mean_translation_m /= s.keyframes as f64;
            s.mean_rotation_deg /= s.keyframes as f64;
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_correction_turns_about_the_camera_centre() {
        let pose = Isometry3::translation(3.0, -1.0, 2.0);
        let c = PoseCorrection { rotation: [0.0, 0.0, 0.1], translation: [0.0; 3] };
        let moved = c.apply(&pose);
        assert!((moved.translation.vector - pose.translation.vector).norm() < 1e-12, "the centre stays");
        assert!((moved.rotation.angle() - 0.1).abs() < 1e-12);
        let shift = PoseCorrection { rotation: [0.0; 3], translation: [0.1, 0.0, -0.2] };
        assert!((shift.apply(&pose).translation.vector - Vector3::new(3.1, -1.0, 1.8)).norm() < 1e-12);
    }

    #[test]
    fn interpolation_is_linear_inside_and_held_outside() {
        let c = |x: f64| PoseCorrection { rotation: [0.0; 3], translation: [x, 0.0, 0.0] };
        let known = [(300, c(3.0)), (100, c(1.0))];
        assert_eq!(interpolate(&known, 200).translation[0], 2.0);
        assert_eq!(interpolate(&known, 150).translation[0], 1.5);
        assert_eq!(interpolate(&known, 50).translation[0], 1.0);
        assert_eq!(interpolate(&known, 1000).translation[0], 3.0);
        assert_eq!(interpolate(&known, 300).translation[0], 3.0);
        assert_eq!(interpolate(&[], 5), PoseCorrection::default());
        // two keyframes at one stamp: either, not a division by zero
        let same = [(100, c(1.0)), (100, c(1.0))];
        assert_eq!(interpolate(&same, 100).translation[0], 1.0);
    }

    /// The gradient `g` (origin, direction) of a ray whose squared error is `½·(a·x − r)²` in
    /// the correction's parameter `axis` (0-2 rotation, 3-5 translation; rotations through a
    /// ray along +z), at `x`: what a backend reports for it.
    fn ray_of_line(axis: usize, a: f64, r: f64, x: f64) -> ([f32; 3], [f32; 6]) {
        let dq = a * (a * x - r);
        let mut g = [0.0f32; 6];
        match axis {
            3..=5 => g[axis - 3] = dq as f32,
            // a ray along +z: d × g_d is (−g_d.y, g_d.x, 0), so only turns about x and y
            0 => g[4] = -dq as f32,
            1 => g[3] = dq as f32,
            _ => unreachable!(),
        }
        ([0.0, 0.0, 1.0], g)
    }

    #[test]
    fn a_gauss_newton_step_goes_to_the_optimum_the_rays_point_at() {
        // rays whose errors all vanish at τx = 0.05 (colour slope a, noise-free, the step's
        // squared error what they see): one undamped step gets there, whatever the slope (a
        // gradient step of fixed size would not)
        for a in [0.5, 20.0] {
            let mut c = LearntCorrection::new(PoseCorrection::default());
            let mut rng = uw_common::Rng::new(1, 0);
            for _ in 0..200 {
                let (d, mut g) = ray_of_line(3, a, a * 0.05, 0.0);
                // each ray also sees a little noise along τy
                g[1] += 0.01 * (rng.uniform_f32() - 0.5);
                c.add_ray(&d, &g, 1.0, (a * 0.05) * (a * 0.05));
            }
            // a faint prior keeps the rotations, which no ray sees, determined
            c.add_prior(&[0.0; 6], 1e-6, &[1.0; 6]);
            assert_eq!(c.solve(0.0, [1.0, 1.0]), SolveOutcome::Moved);
            assert!((c.value.translation[0] - 0.05).abs() < 1e-3, "slope {a}: {:?}", c.value);
            assert!(c.value.translation[1].abs() < 0.01 && c.value.rotation == [0.0; 3], "{:?}", c.value);
        }
    }

    #[test]
    fn a_followers_rays_handed_to_its_anchors_move_both_to_its_optimum() {
        // a follower a quarter of the way from anchor A to anchor B, whose rays point at
        // τx = 0.05: each anchor takes its share, and with nothing else (no rays of their own, a
        // faint prior) each steps to where the follower's rays point, so the follower, their
        // blend, lands there too; the rays are used up
        let mut follower = LearntCorrection::new(PoseCorrection::default());
        for _ in 0..400 {
            let (d, g) = ray_of_line(3, 2.0, 2.0 * 0.05, 0.0);
            follower.add_ray(&d, &g, 1.0, 0.01);
        }
        let rays = follower.take_rays();
        assert_eq!((follower.rays(), rays.rays()), (0.0, 400.0));
        for share in [0.75, 0.25] {
            let mut anchor = LearntCorrection::new(PoseCorrection::default());
            anchor.add_rays_of(&rays, share);
            assert_eq!(anchor.rays(), 400.0 * share);
            anchor.add_prior(&[0.0; 6], 1e-6, &[1.0; 6]);
            assert_eq!(anchor.solve(0.0, [1.0, 1.0]), SolveOutcome::Moved);
            assert!((anchor.value.translation[0] - 0.05).abs() < 1e-3, "share {share}: {:?}", anchor.value);
        }
        let blended = blend(&[
            (PoseCorrection { translation: [0.04, 0.0, 0.0], ..Default::default() }, 0.75),
            (PoseCorrection { translation: [0.08, 0.0, 0.0], ..Default::default() }, 0.25),
        ]);
        assert!((blended.translation[0] - 0.05).abs() < 1e-12, "{blended:?}");
    }

    #[test]
    fn steps_are_bounded_and_wait_for_rays_and_nan_moves_nothing() {
        let mut c = LearntCorrection::new(PoseCorrection::default());
        for _ in 0..MIN_RAYS_PER_SOLVE - 1 {
            let (d, g) = ray_of_line(3, 1.0, 1.0, 0.0);
            c.add_ray(&d, &g, 1.0, 1.0);
        }
        assert_eq!(c.solve(0.0, [1e-3, 1e-2]), SolveOutcome::Waiting);
        assert_eq!(c.rays(), (MIN_RAYS_PER_SOLVE - 1) as f64, "the rays are kept");
        let (d, g) = ray_of_line(3, 1.0, 1.0, 0.0);
        c.add_ray(&d, &g, 1.0, 1.0);
        c.add_prior(&[0.0; 6], 1e-6, &[1.0; 6]);
        assert_eq!(c.solve(0.0, [1e-3, 1e-2]), SolveOutcome::Moved);
        // the optimum is 1 m away: one step of 1 cm
        assert!((c.value.translation_norm() - 0.01).abs() < 1e-9, "{:?}", c.value);
        assert_eq!(c.rays(), 0.0);
        // a NaN gradient changes nothing and its rays are dropped
        let kept = c.value;
        for _ in 0..MIN_RAYS_PER_SOLVE {
            c.add_ray(&[0.0, 0.0, 1.0], &[f32::NAN, 0.0, 0.0, 0.0, 0.0, 0.0], 1.0, 1e-4);
        }
        assert_eq!(c.solve(0.0, [1e-3, 1e-2]), SolveOutcome::Rejected);
        assert_eq!((c.value, c.rays()), (kept, 0.0));
    }

    #[test]
    fn the_prior_pulls_a_correction_the_rays_do_not_see_back_to_its_target() {
        // rays that see τx (their optimum 1 cm along it) and nothing of τy: the rays decide τx
        // (a weak prior barely moves it) and the prior alone τy (one step to its target)
        let mut c = LearntCorrection::new(PoseCorrection { rotation: [0.0; 3], translation: [0.0, 0.004, 0.0] });
        for _ in 0..MIN_RAYS_PER_SOLVE {
            let (d, g) = ray_of_line(3, 1.0, 0.01, 0.0);
            c.add_ray(&d, &g, 1.0, 1e-4);
        }
        c.add_prior(&[0.0; 6], 1.0, &[0.1; 6]);
        assert_eq!(c.solve(0.0, [1.0, 1.0]), SolveOutcome::Moved);
        assert!((c.value.translation[0] - 0.01).abs() < 1e-4, "{:?}", c.value);
        assert!(c.value.translation[1].abs() < 1e-9, "{:?}", c.value);
    }

    #[test]
    fn the_absolute_prior_takes_its_sigma_from_the_odometry_covariance() {
        use uw_msgs::geometry::PoseVariance;
        let config = PoseRefineConfig::default();
        let defaults = [0.05, 0.05, 0.05, 0.3, 0.3, 0.3];
        assert_eq!(config.absolute_sigma(None), defaults);
        // x 2 cm, y unknown, z below the floor, rotation about z beyond the divergence bound
        let v = PoseVariance { diagonal: [4e-4, 0.0, 1e-10, 1e-6, 0.0, 4.0] };
        let s = config.absolute_sigma(Some(&v));
        let want = [1e-3, 0.05, config.max_rotation_rad, 0.02, 0.3, MIN_PRIOR_TRANSLATION_M];
        for (got, want) in s.iter().zip(want) {
            assert!((got - want).abs() < 1e-12, "{s:?} against {want}");
        }
        let off = PoseRefineConfig { prior_from_covariance: false, ..Default::default() };
        assert_eq!(off.absolute_sigma(Some(&v)), defaults);
    }

    #[test]
    fn annealing_fades_the_fine_levels_in_one_after_another() {
        assert_eq!(anneal(8, 2, 0, 5), Annealing::default(), "off");
        assert_eq!(anneal(8, 2, 100, 100), Annealing::default(), "over");
        let start = anneal(8, 2, 100, 0);
        assert_eq!(start.levels, vec![1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(start.view, Some(0.0), "no view dependence at first");
        // half-way: α = 3, levels 2-4 fully on, the rest off
        let mid = anneal(8, 2, 100, 50);
        assert_eq!(mid.levels, vec![1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0]);
        // α = 3.3: level 5 part of the way in
        let w = anneal(8, 2, 100, 55).levels[5];
        assert!(w > 0.0 && w < 0.5, "{w}");
        let late = anneal(8, 2, 100, 99);
        assert!(late.levels.windows(2).all(|p| p[0] >= p[1]), "coarse before fine");
        assert_eq!(late.view, late.levels.last().copied(), "the view dependence last");
    }

    #[test]
    fn a_direction_gradient_turns_the_camera_the_right_way() {
        // the error falls as the ray turns from +z towards +x: a turn about +y
        let mut c = LearntCorrection::new(PoseCorrection::default());
        for _ in 0..MIN_RAYS_PER_SOLVE {
            let (d, g) = ray_of_line(1, 1.0, 0.01, 0.0);
            c.add_ray(&d, &g, 1.0, 1e-4);
        }
        c.add_prior(&[0.0; 6], 1e-6, &[1.0; 6]);
        assert_eq!(c.solve(0.0, [1.0, 1.0]), SolveOutcome::Moved);
        let turned = c.value.apply(&Isometry3::identity()) * Vector3::z();
        assert!(turned.x > 0.0 && (c.value.rotation[1] - 0.01).abs() < 1e-4, "{:?}", c.value);
    }
}
