//! The trainer's pose refinement ([`crate::poses`]): the keyframes' corrections gather the
//! training steps' ray gradients and take joint Gauss-Newton steps on them and the priors; any stamp
//! gets the correction interpolated between the keyframes around it; and a held-out frame's
//! pose can be fitted to the frozen field (test-time pose optimisation).

use nalgebra::{Isometry3, Vector6};
use uw_common::Rng;

use super::{Trainer, push_random_ray};
use crate::backend::{LossWeights, RayBatch};
use crate::camera::{Camera, Intrinsics};
use crate::error::NerfError;
use crate::poses::chain;
use crate::poses::{
    Annealing, CorrectionSizes, LearntCorrection, MIN_RAYS_PER_SOLVE, PoseCorrection, PoseFit, PoseFitConfig,
    SolveOutcome, blend, interpolate,
};

/// Shortest time between two keyframes the relative prior assumes, seconds (keyframes at one
/// stamp would otherwise be tied rigidly).
const MIN_PRIOR_INTERVAL_S: f64 = 0.05;
/// The interval the relative prior assumes between keyframes without stamps, seconds.
const UNSTAMPED_INTERVAL_S: f64 = 1.0;
/// Curvature added to every keyframe's block of the joint solve, so that one with neither rays
/// nor a prior (prior weight 0) holds still instead of making the system singular; negligible
/// beside any prior (σ of 1 m gives 1).
const CHAIN_REGULARISATION: f64 = 1e-9;

/// Each keyframe's share of the trajectory's time, seconds, by keyframe index: half the gaps
/// to its neighbours in time, or the whole gap where it has one neighbour (an end, or beside
/// an odometry jump); None with no neighbour.
fn time_shares(links: &[Link], keyframes: usize) -> Vec<Option<f64>> {
    let mut halves = vec![(0.0, 0u8); keyframes];
    for link in links.iter().filter(|l| !l.jump) {
        let half = link.seconds.max(MIN_PRIOR_INTERVAL_S) / 2.0;
        for k in [link.a, link.b] {
            if let Some((sum, sides)) = halves.get_mut(k) {
                *sum += half;
                *sides += 1;
            }
        }
    }
    halves
        .into_iter()
        .map(|(sum, sides)| match sides {
            0 => None,
            1 => Some(2.0 * sum),
            _ => Some(sum),
        })
        .collect()
}

/// The fraction of the absolute prior each keyframe carries (by keyframe index): its share of
/// time over `interval_s`, at most 1; all of it for a keyframe without neighbours or with
/// `interval_s` 0 ([`crate::poses::PoseRefineConfig::absolute_prior_interval_s`]).
fn absolute_prior_fractions(links: &[Link], keyframes: usize, interval_s: f64) -> Vec<f64> {
    time_shares(links, keyframes)
        .into_iter()
        .map(|share| match share {
            Some(s) if interval_s > 0.0 => (s / interval_s).min(1.0),
            _ => 1.0,
        })
        .collect()
}

/// Two keyframes consecutive in time ([`Trainer::time_links`]).
struct Link {
    a: usize,
    b: usize,
    seconds: f64,
    jump: bool,
}

impl Trainer {
    /// Whether this step's rays give pose gradients: refinement is on and the warm-up is over.
    pub(super) fn pose_gradient_step(&self) -> bool {
        let p = &self.config.poses;
        p.enabled
            && self.step >= p.warmup_steps
            && self.step.is_multiple_of(p.gradient_interval)
            && !self.pose_gradients_missing
    }

    /// Whether the corrections take their Gauss-Newton steps after this step.
    pub(super) fn pose_solve_step(&self) -> bool {
        let p = &self.config.poses;
        p.enabled && self.step >= p.warmup_steps && (self.step + 1).is_multiple_of(p.solve_interval)
    }

    /// This step's coarse-to-fine annealing (nothing when off or over).
    pub(super) fn annealing(&self) -> Annealing {
        let p = &self.config.poses;
        if !p.enabled {
            return Annealing::default();
        }
        crate::poses::anneal(self.config.grid.levels, p.anneal_start_levels, p.anneal_steps, self.step)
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

    /// Sizes of the keyframes' corrections, and the odometry jumps between them.
    pub fn correction_sizes(&self) -> CorrectionSizes {
        let corrections: Vec<PoseCorrection> = self.keyframes.iter().map(|k| k.learnt.value).collect();
        let jumps = self.time_links(&self.anchors()).iter().filter(|l| l.jump).count();
        let with_covariance = self.keyframes.iter().filter(|k| k.pose_variance.is_some()).count();
        CorrectionSizes {
            odometry_jumps: jumps,
            with_covariance,
            loops: self.loop_edges.len(),
            ..CorrectionSizes::of(&corrections)
        }
    }

    /// Gives each keyframe the pose gradients of its rays in the step just done (`mse`: the
    /// step's mean squared error per channel).
    pub(super) fn gather_pose_gradients(&mut self, mse: f32) {
        let Some(grads) = self.backend.ray_gradients() else {
            let what = if self.config.poses.loops.enabled { "move only by loop constraints" } else { "stay as given" };
            log::warn!(
                "pose refinement: the {} backend computes no pose gradients; poses {what}",
                self.backend.describe()
            );
            self.pose_gradients_missing = true;
            return;
        };
        if grads.len() != self.batch.len() || self.batch_keyframes.len() != self.batch.len() {
            return;
        }
        // the step's loss is the mean over rays and channels
        let scale = 1.0 / (3 * self.batch.len()) as f64;
        for ((g, &k), dir) in grads.iter().zip(&self.batch_keyframes).zip(&self.batch.dirs) {
            if let Some(kf) = self.keyframes.get_mut(k as usize) {
                kf.learnt.add_ray(dir, g, scale, mse as f64);
            }
        }
    }

    /// The corrections take one joint damped Gauss-Newton step on the gradients gathered and
    /// the priors ([`crate::poses::chain`]); a keyframe whose correction left its bounds is
    /// dropped.
    pub(super) fn solve_poses(&mut self) -> Result<(), NerfError> {
        // followers have no unknowns: their rays move their anchors
        let anchors = self.anchors();
        self.spread_follower_rays(&anchors);
        let coupling = self.add_pose_priors(&anchors);
        let p = &self.config.poses;
        let (damping, max_step) = (p.damping, [p.max_step_rotation_rad, p.max_step_translation_m]);
        let order = self.anchor_order(&anchors);
        self.register_loops(&anchors);
        let loops = &self.config.poses.loops;
        let (ray_weight, max_step) = if self.loop_edges.is_empty() || self.polishing() {
            (1.0, max_step)
        } else {
            (loops.ray_weight, [loops.max_step_rotation_rad, loops.max_step_translation_m])
        };
        let (mut diag, mut grad, mut outcomes) = (Vec::new(), Vec::new(), Vec::new());
        for &i in &order {
            let (mut h, g, outcome) = self.keyframes[i].learnt.take_block(damping, ray_weight);
            // a keyframe that nothing holds (no rays yet, no prior) stays where it is
            for d in 0..6 {
                h[(d, d)] += CHAIN_REGULARISATION;
            }
            diag.push(h);
            grad.push(g);
            outcomes.push(outcome);
        }
        let loops = self.add_loop_terms(&order, &mut diag, &mut grad);
        let rejected = outcomes.contains(&SolveOutcome::Rejected);
        match chain::solve_with_loops(&diag, &coupling, &loops, &grad) {
            Some(steps) if outcomes.contains(&SolveOutcome::Moved) || !loops.is_empty() => {
                for (&i, step) in order.iter().zip(&steps) {
                    self.keyframes[i].learnt.take_step(&-step, max_step);
                }
            }
            Some(_) => {}
            None => self.counters.poses.skipped_updates += 1,
        }
        if rejected {
            self.counters.poses.skipped_updates += 1;
        }
        self.drop_diverged()?;
        self.follow_anchors();
        let origin = self.origin.unwrap_or_default();
        for kf in &mut self.keyframes {
            kf.camera = Camera::from_pose(&kf.corrected_pose(), &origin);
        }
        Ok(())
    }

    /// Test-time pose optimisation: fits the camera-to-world `pose` of `image` (RGB8 of
    /// `intrinsics`) to the field, which stays as it is ([`PoseFitConfig`]); the rays are
    /// drawn with `seed`, so the training's sampling is untouched. Errs on a bad image or pose,
    /// or when the backend computes no pose gradients.
    pub fn fit_pose(
        &mut self,
        image: &[u8],
        intrinsics: &Intrinsics,
        pose: &Isometry3<f64>,
        fit: &PoseFitConfig,
        seed: u64,
    ) -> Result<PoseFit, NerfError> {
        // validates the request; the model's origin exists once it passes
        self.requested_camera(pose, intrinsics)?;
        let origin = self.origin.unwrap_or_default();
        let (w, h) = (intrinsics.width as u64, intrinsics.height as u64);
        if image.len() as u64 != w * h * 3 {
            return Err(NerfError::BadRequest(format!(
                "image has {} values, {w}x{h} RGB needs {}",
                image.len(),
                w * h * 3
            )));
        }
        let t = &self.config.train;
        let weights = LossWeights { huber_delta: t.huber_delta as f32, transmittance: 0.0, distortion: 0.0 };
        let mut rng = Rng::new(seed, 22);
        let mut learnt = LearntCorrection::new(PoseCorrection::default());
        let mut result = PoseFit { pose: *pose, correction: PoseCorrection::default(), mse: [f64::NAN; 2], steps: 0 };
        let mut rays = RayBatch { pose_gradients: true, annealing: self.annealing(), ..Default::default() };
        let sigma = [
            fit.prior_rotation_rad,
            fit.prior_rotation_rad,
            fit.prior_rotation_rad,
            fit.prior_translation_m,
            fit.prior_translation_m,
            fit.prior_translation_m,
        ];
        for i in 0..fit.iterations {
            let camera = Camera::from_pose(&learnt.value.apply(pose), &origin);
            rays.clear();
            for _ in 0..fit.rays.max(MIN_RAYS_PER_SOLVE as usize) {
                push_random_ray(&mut rays, &mut rng, &camera, intrinsics, image);
            }
            let Some(stats) = self.backend.frozen_ray_gradients(&rays, &self.grid, &self.config.march, &weights)?
            else {
                return Err(NerfError::BadRequest(format!(
                    "the {} backend computes no pose gradients",
                    self.backend.describe()
                )));
            };
            let grads = self.backend.ray_gradients().unwrap_or(&[]);
            if stats.skipped || grads.len() != rays.len() {
                break;
            }
            if i == 0 {
                result.mse[0] = stats.mse as f64;
            }
            result.mse[1] = stats.mse as f64;
            let scale = 1.0 / (3 * rays.len()) as f64;
            for (g, dir) in grads.iter().zip(&rays.dirs) {
                learnt.add_ray(dir, g, scale, stats.mse as f64);
            }
            learnt.add_prior(&[0.0; 6], 1.0, &sigma);
            if learnt.solve(fit.damping, [fit.max_step_rotation_rad, fit.max_step_translation_m]) == SolveOutcome::Moved
            {
                result.steps += 1;
            }
        }
        result.correction = learnt.value;
        result.pose = learnt.value.apply(pose);
        Ok(result)
    }

    /// The gradients and curvatures of the absolute prior (towards zero) and of the relative
    /// prior between keyframes consecutive in time (not across an odometry jump); returns the
    /// relative prior's curvature between each keyframe and the next in [`Trainer::time_order`]
    /// (zero where they are not tied), the coupling of the joint solve. Only `anchors` (by
    /// keyframe index, [`Trainer::anchors`]) carry them.
    fn add_pose_priors(&mut self, anchors: &[bool]) -> Vec<Vector6<f64>> {
        let links = self.time_links(anchors);
        let mut coupling = vec![Vector6::zeros(); links.len()];
        let p = &self.config.poses;
        if self.keyframes.is_empty() || p.prior_weight == 0.0 {
            return coupling;
        }
        let w = p.prior_weight;
        let fractions = absolute_prior_fractions(&links, self.keyframes.len(), p.absolute_prior_interval_s);
        for ((kf, fraction), _) in self.keyframes.iter_mut().zip(fractions).zip(anchors).filter(|(_, a)| **a) {
            let absolute = p.absolute_sigma(kf.pose_variance.as_ref());
            kf.learnt.add_prior(&[0.0; 6], w * fraction, &absolute);
        }
        let (rr, rt) = (p.relative_rotation_rad, p.relative_translation_m);
        for (link, c) in links.into_iter().zip(&mut coupling) {
            let Link { a, b, seconds, jump } = link;
            if jump {
                continue;
            }
            let root = seconds.max(MIN_PRIOR_INTERVAL_S).sqrt();
            let sigma = [rr * root, rr * root, rr * root, rt * root, rt * root, rt * root];
            let (xa, xb) = (self.keyframes[a].learnt.values(), self.keyframes[b].learnt.values());
            self.keyframes[a].learnt.add_prior(&xb, w, &sigma);
            self.keyframes[b].learnt.add_prior(&xa, w, &sigma);
            *c = Vector6::from_fn(|i, _| w / (sigma[i] * sigma[i]));
        }
        coupling
    }

    /// The keyframes' indices in time order (by stamp, then id).
    fn time_order(&self) -> Vec<usize> {
        let mut order: Vec<usize> = (0..self.keyframes.len()).collect();
        order.sort_by_key(|&i| (self.keyframes[i].stamp_ns.unwrap_or(0), self.keyframes[i].id));
        order
    }

    /// Whether each keyframe (by index) is an anchor of the corrections
    /// ([`crate::poses::PoseRefineConfig::anchor_interval_s`]): the first in time, and each one
    /// at least the interval after the anchor before it, right after an odometry jump, or
    /// without a stamp.
    pub(super) fn anchors(&self) -> Vec<bool> {
        let interval = self.config.poses.anchor_interval_s;
        let mut anchors = vec![true; self.keyframes.len()];
        if interval <= 0.0 {
            return anchors;
        }
        let (mut last, mut previous): (Option<usize>, Option<usize>) = (None, None);
        for i in self.time_order() {
            let Some(stamp) = self.keyframes[i].stamp_ns else { continue };
            let jumped = previous.is_some_and(|p| self.link(p, i).jump);
            previous = Some(i);
            if let Some(a) = last {
                let since = stamp.saturating_sub(self.keyframes[a].stamp_ns.unwrap_or(0)) as f64 * 1e-9;
                if since < interval && !jumped {
                    anchors[i] = false;
                    continue;
                }
            }
            last = Some(i);
        }
        anchors
    }

    /// The anchors' indices in time order.
    fn anchor_order(&self, anchors: &[bool]) -> Vec<usize> {
        self.time_order().into_iter().filter(|&i| anchors.get(i).copied().unwrap_or(true)).collect()
    }

    /// Each follower (by keyframe index) with the anchors its correction follows and their
    /// shares, summing to 1: the two around it in time, by where it falls between them; the
    /// one before it beside an odometry jump (the anchor after is not tied to it); the only
    /// one at the ends.
    fn follower_shares(&self, anchors: &[bool]) -> Vec<(usize, Vec<(usize, f64)>)> {
        if anchors.iter().all(|a| *a) {
            return Vec::new();
        }
        let order = self.time_order();
        let jumps: std::collections::BTreeSet<(usize, usize)> =
            self.time_links(anchors).into_iter().filter(|l| l.jump).map(|l| (l.a, l.b)).collect();
        let stamp = |j: usize| self.keyframes[j].stamp_ns;
        let mut shares = Vec::new();
        for (at, &i) in order.iter().enumerate() {
            let Some(s) = stamp(i) else { continue };
            if anchors[i] {
                continue;
            }
            let before = order[..at].iter().rev().copied().find(|&j| anchors[j]);
            let after = order[at + 1..].iter().copied().find(|&j| anchors[j]);
            let parts = match (before, after) {
                (Some(b), Some(a)) if jumps.contains(&(b, a)) => vec![(b, 1.0)],
                (Some(b), Some(a)) => match (stamp(b), stamp(a)) {
                    (Some(sb), Some(sa)) if sa > sb => {
                        let f = (s.saturating_sub(sb) as f64 / (sa - sb) as f64).clamp(0.0, 1.0);
                        vec![(b, 1.0 - f), (a, f)]
                    }
                    (Some(_), _) => vec![(b, 1.0)],
                    (None, _) => vec![(a, 1.0)],
                },
                (Some(j), None) | (None, Some(j)) => vec![(j, 1.0)],
                (None, None) => continue,
            };
            shares.push((i, parts));
        }
        shares
    }

    /// Hands each follower's rays gathered since the last solve to its anchors, each its share
    /// ([`LearntCorrection::add_rays_of`]): a follower's correction is the blend of theirs, so
    /// its rays tell them where to go, and dense keyframes give the solve all their views.
    fn spread_follower_rays(&mut self, anchors: &[bool]) {
        for (i, parts) in self.follower_shares(anchors) {
            let rays = self.keyframes[i].learnt.take_rays();
            for (j, share) in parts {
                self.keyframes[j].learnt.add_rays_of(&rays, share);
            }
        }
    }

    /// Sets each follower's correction to the blend of its anchors' ([`Trainer::follower_shares`]).
    fn follow_anchors(&mut self) {
        let anchors = self.anchors();
        for (i, parts) in self.follower_shares(&anchors) {
            let parts: Vec<(PoseCorrection, f64)> =
                parts.into_iter().map(|(j, share)| (self.keyframes[j].learnt.value, share)).collect();
            self.keyframes[i].learnt = LearntCorrection::new(blend(&parts));
        }
    }

    /// The anchors consecutive in time ([`Trainer::anchor_order`]), with the time between them
    /// and whether the odometry jumped between them.
    /// A link jumps where the odometry jumped between any two keyframes consecutive in time
    /// between its anchors.
    fn time_links(&self, anchors: &[bool]) -> Vec<Link> {
        let (mut links, mut last, mut previous, mut jumped) = (Vec::new(), None::<usize>, None::<usize>, false);
        for i in self.time_order() {
            jumped |= previous.is_some_and(|p| self.link(p, i).jump);
            previous = Some(i);
            if anchors[i] {
                if let Some(a) = last {
                    let link = self.link(a, i);
                    links.push(Link { jump: link.jump || jumped, ..link });
                }
                last = Some(i);
                jumped = false;
            }
        }
        links
    }

    fn link(&self, a: usize, b: usize) -> Link {
        let (ka, kb) = (&self.keyframes[a], &self.keyframes[b]);
        let seconds = match (ka.stamp_ns, kb.stamp_ns) {
            (Some(sa), Some(sb)) => sb.abs_diff(sa) as f64 * 1e-9,
            _ => UNSTAMPED_INTERVAL_S,
        };
        let moved = (kb.pose.translation.vector - ka.pose.translation.vector).norm();
        let jump = moved > self.config.poses.max_odometry_speed_mps * seconds.max(MIN_PRIOR_INTERVAL_S);
        Link { a, b, seconds, jump }
    }

    /// Logs an odometry jump between the keyframe just added (index `new`) and the one before
    /// it in time.
    pub(super) fn check_odometry_jump(&self, new: usize) {
        let Some(stamp) = self.keyframes[new].stamp_ns else { return };
        let before = (0..self.keyframes.len())
            .filter(|&i| i != new && self.keyframes[i].stamp_ns.is_some_and(|s| s <= stamp))
            .max_by_key(|&i| (self.keyframes[i].stamp_ns, self.keyframes[i].id));
        if let Some(b) = before {
            let link = self.link(b, new);
            if link.jump {
                let (ka, kb) = (&self.keyframes[b], &self.keyframes[new]);
                log::warn!(
                    "pose refinement: odometry jumped {:.2} m in {:.2} s between keyframes {} and {} (a reset or a fault?): their corrections are not tied",
                    (kb.pose.translation.vector - ka.pose.translation.vector).norm(),
                    link.seconds,
                    ka.id,
                    kb.id
                );
            }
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
                kf.learnt = LearntCorrection::new(PoseCorrection::default());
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

#[cfg(test)]
mod tests {
    use super::*;

    fn link(a: usize, b: usize, seconds: f64, jump: bool) -> Link {
        Link { a, b, seconds, jump }
    }

    #[test]
    fn a_keyframe_shares_half_the_gaps_to_its_neighbours_in_time() {
        // time order 2, 0, 1, 3 with an odometry jump between 1 and 3, and 4 alone
        let links = [link(2, 0, 1.0, false), link(0, 1, 2.0, false), link(1, 3, 0.5, true)];
        let shares = time_shares(&links, 5);
        assert_eq!(shares, vec![Some(1.5), Some(2.0), Some(1.0), None, None]);
        // keyframes at one stamp still share the shortest interval
        assert_eq!(time_shares(&[link(0, 1, 0.0, false)], 2), vec![Some(MIN_PRIOR_INTERVAL_S); 2]);
    }

    #[test]
    fn denser_keyframes_share_the_same_time() {
        // 10 s of trajectory, keyframes every 1 s or every 0.25 s: the absolute prior's total
        // stays within one end's gap; with the interval 0 each keyframe carries all of it
        let total = |gap: f64, n: usize, interval: f64| -> f64 {
            let links: Vec<Link> = (0..n - 1).map(|i| link(i, i + 1, gap, false)).collect();
            absolute_prior_fractions(&links, n, interval).iter().sum()
        };
        let (sparse, dense) = (total(1.0, 11, 1.0), total(0.25, 41, 1.0));
        assert!((sparse - 11.0).abs() < 1e-9, "{sparse}");
        assert!((dense - 10.25).abs() < 1e-9, "{dense}");
        assert_eq!(total(0.25, 41, 0.0), 41.0);
        // sparser keyframes than the interval carry the whole prior, no more
        assert_eq!(total(3.0, 5, 1.0), 5.0);
        let lone = absolute_prior_fractions(&[link(0, 1, 0.5, true)], 2, 1.0);
        assert_eq!(lone, vec![1.0, 1.0], "no neighbour across a jump");
    }
}
