//! Pose refinement: a correction per keyframe, learnt with the field, that moves the camera
//! from where odometry put it to where its image fits the model.
//!
//! A correction is a rotation `ω` (axis × angle, world frame, about the camera centre) and a
//! translation `τ` (world, metres): the corrected camera is `(exp(ω)·R, c + τ)` for an odometry
//! camera `(R, c)`. Rotating about the camera centre rather than the world origin keeps the two
//! parts independent (no lever arm), and small corrections interpolate linearly between
//! keyframes, so the correction at any stamp is defined ([`interpolate`]).
//!
//! The loss of a correction is the photometric loss of its keyframe's rays (the gradient of
//! [`crate::backend::NerfBackend::ray_gradients`]) plus two priors, each
//! in the units of the mean per-pixel loss and divided by the number of keyframes, as the
//! photometric gradient of one keyframe is:
//! - an absolute prior `½·w·(|τ|²/σ_t² + |ω|²/σ_r²)` holding it to odometry (σ from the
//!   odometry's covariance where the keyframe has one);
//! - a relative prior `½·w·|x_k − x_j|²/(σ²·Δt)` between keyframes consecutive in time:
//!   odometry is good over short spans, so corrections change slowly along the trajectory.
//!
//! Adam updates the corrections after the field has trained alone for a warm-up.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Pose refinement settings (`NerfConfig::poses`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PoseRefineConfig {
    /// Learn a correction per keyframe. Default false.
    pub enabled: bool,
    /// Steps the field trains alone before the poses learn: a correction needs a field that
    /// already has the scene's shape. Default 300.
    pub warmup_steps: u64,
    /// The corrections learn every this many steps (the pose gradients cost about a fifth of
    /// a step on the CPU), ≥ 1. Default 3.
    pub update_interval: u64,
    /// Adam step of the translations, metres, scaled by the field's learning-rate schedule.
    /// Default 1e-2 (each keyframe's gradient is noisy: Adam's step is this times its
    /// signal-to-noise ratio).
    pub translation_lr: f64,
    /// Adam step of the rotations, radians, scaled likewise. Default 1e-3.
    pub rotation_lr: f64,
    /// Weight `w` of the priors (see the module docs). Default 1e-5 (one keyframe's
    /// photometric gradient is of order 1e-3; 1e-3 already held the corrections to a tenth of
    /// a test's drift).
    pub prior_weight: f64,
    /// σ of the absolute prior's translation, metres, for a keyframe whose odometry gives no
    /// covariance. Default 0.3 (dead reckoning drifts by decimetres).
    pub prior_translation_m: f64,
    /// σ of the absolute prior's rotation, radians, likewise. Default 0.05 (about 3°).
    pub prior_rotation_rad: f64,
    /// σ of the change of the translation correction between keyframes, metres per √s.
    /// Default 0.02.
    pub relative_translation_m: f64,
    /// σ of the change of the rotation correction between keyframes, radians per √s.
    /// Default 0.005.
    pub relative_rotation_rad: f64,
    /// A correction beyond this translation (metres) has diverged: its keyframe is dropped.
    /// Default 1.
    pub max_translation_m: f64,
    /// A correction beyond this rotation (radians) has diverged likewise. Default 0.3.
    pub max_rotation_rad: f64,
}

impl Default for PoseRefineConfig {
    fn default() -> Self {
        PoseRefineConfig {
            enabled: false,
            warmup_steps: 300,
            update_interval: 3,
            translation_lr: 1e-2,
            rotation_lr: 1e-3,
            prior_weight: 1e-5,
            prior_translation_m: 0.3,
            prior_rotation_rad: 0.05,
            relative_translation_m: 0.02,
            relative_rotation_rad: 0.005,
            max_translation_m: 1.0,
            max_rotation_rad: 0.3,
        }
    }
}

impl PoseRefineConfig {
    pub(crate) fn check(&self) -> Result<(), String> {
        let positive = [
            self.translation_lr,
            self.rotation_lr,
            self.prior_translation_m,
            self.prior_rotation_rad,
            self.relative_translation_m,
            self.relative_rotation_rad,
            self.max_translation_m,
            self.max_rotation_rad,
        ];
        if !positive.iter().all(|v| v.is_finite() && *v > 0.0) {
            return Err("poses: learning rates, prior σ and bounds must be finite and > 0".into());
        }
        if !(1..=1000).contains(&self.update_interval) {
            return Err(format!("poses: update_interval {} outside 1..=1000", self.update_interval));
        }
        if !(self.prior_weight.is_finite() && self.prior_weight >= 0.0) {
            return Err("poses: prior_weight must be finite and ≥ 0".into());
        }
        if self.translation_lr > 0.1 || self.rotation_lr > 0.1 {
            return Err("poses: learning rates above 0.1 (m or rad per step) diverge".into());
        }
        Ok(())
    }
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

/// A keyframe's correction while it learns: the value, its Adam moments and this step's
/// gradient.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct LearntCorrection {
    pub(crate) value: PoseCorrection,
    m: [f64; 6],
    v: [f64; 6],
    steps: u32,
    grad: [f64; 6],
    rays: u32,
}

impl LearntCorrection {
    pub(crate) fn new(value: PoseCorrection) -> Self {
        LearntCorrection { value, ..Default::default() }
    }

    /// Adds one ray's gradient: `g` is d loss / d (origin, direction) of a ray along `dir`.
    pub(crate) fn add_ray(&mut self, dir: &[f32; 3], g: &[f32; 6]) {
        let d = Vector3::new(dir[0] as f64, dir[1] as f64, dir[2] as f64);
        let g_d = Vector3::new(g[3] as f64, g[4] as f64, g[5] as f64);
        // a turn δω moves the direction by δω × d: d loss / d ω = d × g_d
        let g_w = d.cross(&g_d);
        for i in 0..3 {
            self.grad[i] += g_w[i];
            self.grad[3 + i] += g[i] as f64;
        }
        self.rays += 1;
    }

    /// Adds the gradient of `½·w·Σ (x_i − target_i)²/σ_i²`.
    pub(crate) fn add_prior(&mut self, target: &[f64; 6], weight: f64, sigma: &[f64; 6]) {
        let x = self.value.as_array();
        for i in 0..6 {
            self.grad[i] += weight * (x[i] - target[i]) / (sigma[i] * sigma[i]);
        }
    }

    /// The value as six numbers (rotation, translation).
    pub(crate) fn values(&self) -> [f64; 6] {
        self.value.as_array()
    }

    /// One Adam step on this step's gradient with the step sizes `lr` (rotation, translation),
    /// when a ray of its keyframe was in the step; returns false (changing nothing) when the
    /// gradient is not finite. Clears the gradient either way.
    pub(crate) fn update(&mut self, lr: [f64; 2]) -> bool {
        let g = std::mem::take(&mut self.grad);
        let rays = std::mem::take(&mut self.rays);
        if !g.iter().all(|v| v.is_finite()) {
            return false;
        }
        if rays == 0 {
            return true;
        }
        const B1: f64 = 0.9;
        const B2: f64 = 0.99;
        self.steps += 1;
        let t = self.steps as i32;
        let (bc1, bc2) = (1.0 - B1.powi(t), 1.0 - B2.powi(t));
        let mut x = self.value.as_array();
        for i in 0..6 {
            self.m[i] = B1 * self.m[i] + (1.0 - B1) * g[i];
            self.v[i] = B2 * self.v[i] + (1.0 - B2) * g[i] * g[i];
            let rate = if i < 3 { lr[0] } else { lr[1] };
            x[i] -= rate * (self.m[i] / bc1) / ((self.v[i] / bc2).sqrt() + 1e-12);
        }
        self.value = PoseCorrection::from_array(x);
        true
    }
}

/// What pose refinement has done in a trainer's life.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseCounters {
    /// Steps whose pose gradients were not finite (the corrections kept their values).
    pub skipped_updates: u64,
    /// Keyframes dropped because their correction left its bounds.
    pub diverged_keyframes: u64,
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

    #[test]
    fn adam_follows_the_gradient_and_refuses_nan() {
        let mut c = LearntCorrection::new(PoseCorrection::default());
        // a ray whose loss falls as the camera moves along +x
        for _ in 0..10 {
            c.add_ray(&[0.0, 0.0, 1.0], &[-1.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
            assert!(c.update([1e-3, 1e-2]));
        }
        assert!((c.value.translation[0] - 0.1).abs() < 1e-6, "{:?}", c.value);
        assert_eq!(c.value.rotation, [0.0; 3]);
        // the prior pulls back towards the target
        let mut pulled = LearntCorrection::new(c.value);
        pulled.add_prior(&[0.0; 6], 1.0, &[1.0; 6]);
        pulled.rays = 1;
        pulled.update([1e-3, 1e-2]);
        assert!(pulled.value.translation[0] < c.value.translation[0]);
        // a NaN gradient changes nothing
        let kept = c.value;
        c.add_ray(&[0.0, 0.0, 1.0], &[f32::NAN, 0.0, 0.0, 0.0, 0.0, 0.0]);
        assert!(!c.update([1e-3, 1e-2]));
        assert_eq!(c.value, kept);
    }

    #[test]
    fn a_direction_gradient_turns_the_camera_the_right_way() {
        // the loss falls as the ray turns from +z towards +x: a turn about +y
        let mut c = LearntCorrection::new(PoseCorrection::default());
        c.add_ray(&[0.0, 0.0, 1.0], &[0.0, 0.0, 0.0, -1.0, 0.0, 0.0]);
        assert!(c.update([1e-3, 1e-3]));
        let turned = c.value.apply(&Isometry3::identity()) * Vector3::z();
        assert!(turned.x > 0.0 && c.value.rotation[1] > 0.0, "{:?}", c.value);
    }
}
