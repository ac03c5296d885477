//! The trainer's pose refinement ([`crate::poses`]): the keyframes' corrections learn from each
//! step's ray gradients and the priors, and any stamp gets the correction interpolated between
//! the keyframes around it.

use nalgebra::Isometry3;

use super::Trainer;
use crate::camera::Camera;
use crate::error::NerfError;
use crate::poses::{CorrectionSizes, PoseCorrection, interpolate};

/// Shortest time between two keyframes the relative prior assumes, seconds (keyframes at one
/// stamp would otherwise be tied rigidly).
const MIN_PRIOR_INTERVAL_S: f64 = 0.05;
/// The interval the relative prior assumes between keyframes without stamps, seconds.
const UNSTAMPED_INTERVAL_S: f64 = 1.0;

impl Trainer {
    /// Whether this step refines poses: refinement is on and the warm-up is over.
    pub(super) fn refining(&self) -> bool {
        let p = &self.config.poses;
        p.enabled
            && self.step >= p.warmup_steps
            && self.step.is_multiple_of(p.update_interval)
            && !self.pose_gradients_missing
    }

    /// The correction at `stamp_ns`, interpolated between the stamped keyframes around it
    /// (held beyond the first and last; zero without any).
    pub fn correction_at(&self, stamp_ns: u64) -> PoseCorrection {
        let known: Vec<(u64, PoseCorrection)> =
            self.keyframes.iter().filter_map(|k| Some((k.stamp_ns?, k.learnt.value))).collect();
        interpolate(&known, stamp_ns)
    }

    /// The corrected camera-to-world pose of an odometry `pose` seen at `stamp_ns` (unchanged
    /// when the stamp is unknown).
    pub fn corrected_pose(&self, pose: &Isometry3<f64>, stamp_ns: Option<u64>) -> Isometry3<f64> {
        match stamp_ns {
            Some(s) => self.correction_at(s).apply(pose),
            None => *pose,
        }
    }

    /// The correction as a transform of the whole odom frame (REP-105's `map → odom`), taken
    /// at the newest stamped keyframe: `T_map_odom = corrected · odometry⁻¹` of its camera, with
    /// that keyframe's stamp. None without a stamped keyframe.
    pub fn map_from_odom(&self) -> Option<(u64, Isometry3<f64>)> {
        let newest = self.keyframes.iter().filter(|k| k.stamp_ns.is_some()).max_by_key(|k| k.stamp_ns)?;
        Some((newest.stamp_ns?, newest.corrected_pose() * newest.pose.inverse()))
    }

    /// Sizes of the keyframes' corrections.
    pub fn correction_sizes(&self) -> CorrectionSizes {
        let corrections: Vec<PoseCorrection> = self.keyframes.iter().map(|k| k.learnt.value).collect();
        CorrectionSizes::of(&corrections)
    }

    /// One update of the corrections after a step: each keyframe's rays' gradients, the
    /// priors, Adam; a keyframe whose correction left its bounds is dropped.
    pub(super) fn refine_poses(&mut self) -> Result<(), NerfError> {
        let Some(grads) = self.backend.ray_gradients() else {
            log::warn!(
                "pose refinement: the {} backend computes no pose gradients; poses stay as given",
                self.backend.describe()
            );
            self.pose_gradients_missing = true;
            return Ok(());
        };
        if grads.len() != self.batch.len() || self.batch_keyframes.len() != self.batch.len() {
            return Ok(());
        }
        for ((g, &k), dir) in grads.iter().zip(&self.batch_keyframes).zip(&self.batch.dirs) {
            if let Some(kf) = self.keyframes.get_mut(k as usize) {
                kf.learnt.add_ray(dir, g);
            }
        }
        self.add_pose_priors();
        let p = &self.config.poses;
        let schedule = self.config.learning_rate(self.step) / self.config.train.learning_rate;
        let lr = [p.rotation_lr * schedule, p.translation_lr * schedule];
        let mut skipped = false;
        for kf in &mut self.keyframes {
            skipped |= !kf.learnt.update(lr);
        }
        if skipped {
            self.counters.poses.skipped_updates += 1;
        }
        self.drop_diverged()?;
        let origin = self.origin.unwrap_or_default();
        for kf in &mut self.keyframes {
            kf.camera = Camera::from_pose(&kf.corrected_pose(), &origin);
        }
        Ok(())
    }

    /// The gradients of the absolute prior (towards zero) and of the relative prior between
    /// keyframes consecutive in time.
    fn add_pose_priors(&mut self) {
        let p = &self.config.poses;
        let n = self.keyframes.len();
        if n == 0 || p.prior_weight == 0.0 {
            return;
        }
        let w = p.prior_weight / n as f64;
        let (r, t) = (p.prior_rotation_rad, p.prior_translation_m);
        let absolute = [r, r, r, t, t, t];
        for kf in &mut self.keyframes {
            kf.learnt.add_prior(&[0.0; 6], w, &absolute);
        }
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by_key(|&i| (self.keyframes[i].stamp_ns.unwrap_or(0), self.keyframes[i].id));
        let (rr, rt) = (p.relative_rotation_rad, p.relative_translation_m);
        for pair in order.windows(2) {
            let (a, b) = (pair[0], pair[1]);
            let dt = match (self.keyframes[a].stamp_ns, self.keyframes[b].stamp_ns) {
                (Some(sa), Some(sb)) => (sb.saturating_sub(sa) as f64 * 1e-9).max(MIN_PRIOR_INTERVAL_S),
                _ => UNSTAMPED_INTERVAL_S,
            };
            let root = dt.sqrt();
            let sigma = [rr * root, rr * root, rr * root, rt * root, rt * root, rt * root];
            let (xa, xb) = (self.keyframes[a].learnt.values(), self.keyframes[b].learnt.values());
            self.keyframes[a].learnt.add_prior(&xb, w, &sigma);
            self.keyframes[b].learnt.add_prior(&xa, w, &sigma);
        }
    }

    fn drop_diverged(&mut self) -> Result<(), NerfError> {
        let p = &self.config.poses;
        let (max_t, max_r) = (p.max_translation_m, p.max_rotation_rad);
        let before = self.keyframes.len();
        let within = |kf: &super::Keyframe| {
            let c = kf.learnt.value;
            c.is_finite() && c.translation_norm() <= max_t && c.rotation_angle() <= max_r
        };
        if !self.keyframes.iter().any(within) {
            // dropping every keyframe would stop training: start the corrections over instead
            log::warn!("pose refinement: every correction diverged; all reset to zero");
            self.counters.poses.diverged_keyframes += before as u64;
            for kf in &mut self.keyframes {
                kf.learnt = crate::poses::LearntCorrection::new(PoseCorrection::default());
            }
            return Ok(());
        }
        self.keyframes.retain(|kf| {
            let c = kf.learnt.value;
            let ok = within(kf);
            if !ok {
                log::warn!(
                    "pose refinement: keyframe {} dropped, its correction diverged ({:.3} m, {:.2}°; bounds {max_t} m, {:.1}°)",
                    kf.id,
                    c.translation_norm(),
                    c.rotation_angle().to_degrees(),
                    max_r.to_degrees()
                );
            }
            ok
        });
        let dropped = before - self.keyframes.len();
        if dropped > 0 {
            self.counters.poses.diverged_keyframes += dropped as u64;
            self.sync_exposure_slots(&[])?;
        }
        Ok(())
    }
}
