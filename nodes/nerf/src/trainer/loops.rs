//! The trainer's loop constraints ([`crate::poses::loops`]): which pairs of keyframes are
//! registered and when, and their terms in the joint pose solve.

use nalgebra::{Matrix6, Vector6};

use super::Trainer;
use crate::backend::MediumView;
use crate::composite::SurfaceDepth;
use crate::poses::chain::OffChain;
use std::collections::BTreeSet;

use crate::poses::loops::{LoopEdge, Place, candidate_pairs, disagreement_between, due_pairs, polishing};
use crate::poses::register::{self, RegisterConfig, View, register};

/// What a registration found, for the log.
struct Found {
    overlap: f64,
    rms: [f64; 2],
    shift_m: f64,
    /// How far the backward registration's relative pose lay from the forward one's (metres,
    /// radians), when both ran.
    disagreement: Option<(f64, f64)>,
    seconds: f64,
}

impl Trainer {
    /// Registers up to `registrations_per_solve` of the pairs a loop may tie that are due
    /// ([`due_pairs`]), and forgets the loops whose pair no longer qualifies (a keyframe gone,
    /// or the corrections moved them apart). Only `anchors` (by keyframe index,
    /// [`Trainer::anchors`]) are tied.
    pub(super) fn register_loops(&mut self, anchors: &[bool]) {
        let config = self.config.poses.loops.clone();
        if !config.enabled {
            self.loop_edges.clear();
            return;
        }
        // the anchors' corrections alone are learnt, so they alone are tied
        let places: Vec<Place> = self
            .keyframes
            .iter()
            .zip(anchors)
            .filter(|(_, a)| **a)
            .filter_map(|(k, _)| Some(Place { id: k.id, stamp_ns: k.stamp_ns?, pose: k.corrected_pose() }))
            .collect();
        let candidates = candidate_pairs(&places, &config);
        let pairs: BTreeSet<(u64, u64)> = candidates.iter().copied().collect();
        self.loop_edges.retain(|e| pairs.contains(&(e.earlier, e.later)));
        self.loop_tried.retain(|pair, _| pairs.contains(pair));
        let held: BTreeSet<(u64, u64)> = self.loop_edges.iter().map(|e| (e.earlier, e.later)).collect();
        let due = due_pairs(&candidates, &self.loop_tried, &held, &config, self.step);
        for pair in due.into_iter().take(config.registrations_per_solve) {
            self.loop_tried.insert(pair, self.step);
            self.loop_edges.retain(|e| (e.earlier, e.later) != pair);
            match self.register_pair(pair) {
                Ok((edge, found)) => {
                    let agreed = found
                        .disagreement
                        .map(|(m, r)| format!(", directions {:.3} m {:.2}° apart", m, r.to_degrees()))
                        .unwrap_or_default();
                    log::debug!(
                        "pose refinement: loop between keyframes {} and {}: overlap {:.0} %, residual {:.4} → {:.4}, moved {:.3} m{agreed}, in {:.0} ms",
                        pair.0,
                        pair.1,
                        100.0 * found.overlap,
                        found.rms[0],
                        found.rms[1],
                        found.shift_m,
                        found.seconds * 1e3
                    );
                    self.loop_edges.push(edge);
                    self.counters.poses.loop_registrations += 1;
                }
                Err(reason) => {
                    log::debug!("pose refinement: no loop between keyframes {} and {}: {reason}", pair.0, pair.1);
                    self.counters.poses.loop_refusals += 1;
                }
            }
        }
    }

    /// Whether the loops are done moving the keyframes and the rays are back at full weight
    /// (`polish_after_steps` after the last loop was registered).
    pub(super) fn polishing(&self) -> bool {
        let last = self.loop_edges.iter().filter_map(|e| self.loop_tried.get(&(e.earlier, e.later)).copied()).max();
        polishing(last, self.step, &self.config.poses.loops)
    }

    /// Registers the later keyframe of `pair` (ids) against the earlier one, lifted to 3-D by
    /// the field's depth at its corrected pose, and, with `max_disagreement_m` above 0, the
    /// earlier against the later one the same way: a false match of one rarely repeats in the
    /// other, so the two must agree, and the loop holds their mean.
    fn register_pair(&mut self, (earlier, later): (u64, u64)) -> Result<(LoopEdge, Found), String> {
        let started = std::time::Instant::now();
        let index = |id: u64| self.keyframes.iter().position(|k| k.id == id).ok_or("keyframe gone");
        let (a, b) = (index(earlier)?, index(later)?);
        let config = self.config.poses.loops.clone();
        let (pose_a, pose_b) = (self.keyframes[a].corrected_pose(), self.keyframes[b].corrected_pose());
        let forward = self.register_onto(a, b)?;
        let (shift, turn) = disagreement_between(&forward.pose, &pose_b);
        if shift > config.max_shift_m || turn > config.max_turn_rad {
            return Err(format!("it moved the camera {shift:.2} m and {:.1}°: a false match?", turn.to_degrees()));
        }
        let mut relative = pose_a.inverse() * forward.pose;
        let mut disagreement = None;
        if config.max_disagreement_m > 0.0 {
            let backward = self.register_onto(b, a)?;
            let reverse = backward.pose.inverse() * pose_b;
            let (metres, radians) = disagreement_between(&relative, &reverse);
            if metres > config.max_disagreement_m || radians > config.max_disagreement_rad {
                return Err(format!(
                    "the two directions disagree by {metres:.3} m and {:.2}°: a false match?",
                    radians.to_degrees()
                ));
            }
            relative = relative.lerp_slerp(&reverse, 0.5);
            disagreement = Some((metres, radians));
        }
        let edge = LoopEdge { earlier, later, relative };
        let seconds = started.elapsed().as_secs_f64();
        Ok((edge, Found { overlap: forward.overlap, rms: forward.rms, shift_m: shift, disagreement, seconds }))
    }

    /// Registers keyframe `moving` (index) against keyframe `reference`, lifted to 3-D by the
    /// field's depth at the reference's corrected pose, starting from the moving one's.
    fn register_onto(&mut self, reference: usize, moving: usize) -> Result<register::Registration, String> {
        let (scale, smoothing) = (self.config.poses.loops.depth_scale, self.config.poses.loops.depth_smoothing);
        let (pose_r, intrinsics_r) = (self.keyframes[reference].corrected_pose(), self.keyframes[reference].intrinsics);
        // the front of the surface: the median of a half-transparent seabed registered worse
        let depth = self
            .render_scaled_with_depth(&pose_r, &intrinsics_r, scale, MediumView::WithWater, SurfaceDepth::Front)
            .map_err(|e| e.to_string())?;
        let far = 0.95 * self.config.march.far_m as f32;
        let (w, h) = (depth.width as usize, depth.height as usize);
        let radius = (smoothing * w as f64).round() as usize;
        let smooth = register::smooth_depth(&depth.depth, w, h, radius, far);
        let (kr, km) = (&self.keyframes[reference], &self.keyframes[moving]);
        register(
            &View { rgb: &kr.rgb, intrinsics: &kr.intrinsics, pose: pose_r },
            &smooth,
            &depth.camera,
            far,
            &View { rgb: &km.rgb, intrinsics: &km.intrinsics, pose: km.corrected_pose() },
            &RegisterConfig { prior_sigma: self.relative_sigma(reference, moving), ..Default::default() },
        )
        .map_err(|e| e.to_string())
    }

    /// σ of the odometry between keyframes `a` and `b` (indices), per axis: their absolute
    /// priors' σ in quadrature (the attitude and depth sensors' few tenths of a degree and
    /// centimetre, where the odometry's covariance says so).
    fn relative_sigma(&self, a: usize, b: usize) -> [f64; 6] {
        let p = &self.config.poses;
        let (sa, sb) = (
            p.absolute_sigma(self.keyframes[a].pose_variance.as_ref()),
            p.absolute_sigma(self.keyframes[b].pose_variance.as_ref()),
        );
        std::array::from_fn(|i| sa[i].hypot(sb[i]))
    }

    /// Adds the loops' gradients and curvatures to the joint system over the keyframes in
    /// `order` (indices into the keyframes): `diag` and `grad` per position in `order`; returns
    /// the blocks between the positions the loops tie.
    pub(super) fn add_loop_terms(
        &self,
        order: &[usize],
        diag: &mut [Matrix6<f64>],
        grad: &mut [Vector6<f64>],
    ) -> Vec<OffChain> {
        let p = &self.config.poses;
        let information = Matrix6::from_diagonal(&(p.loops.information() * p.prior_weight));
        let position = |id: u64| order.iter().position(|&i| self.keyframes[i].id == id);
        let mut blocks = Vec::new();
        for edge in &self.loop_edges {
            let (Some(a), Some(b)) = (position(edge.earlier), position(edge.later)) else { continue };
            let (ka, kb) = (&self.keyframes[order[a]], &self.keyframes[order[b]]);
            let term = edge.linearise(&ka.corrected_pose(), &kb.corrected_pose());
            let information = information * p.loops.robust_weight(&term.residual);
            let (ja, jb) = (term.d_earlier, term.d_later);
            grad[a] += ja.transpose() * information * term.residual;
            grad[b] += jb.transpose() * information * term.residual;
            diag[a] += ja.transpose() * information * ja;
            diag[b] += jb.transpose() * information * jb;
            blocks.push(OffChain { a, b, block: ja.transpose() * information * jb });
        }
        blocks
    }
}
