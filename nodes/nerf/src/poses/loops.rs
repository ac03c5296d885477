//! Loop constraints between keyframes far apart in time that see the same seabed.
//!
//! The rays' pose gradients compare a keyframe with the field, and the field has learnt each
//! keyframe where odometry put it, so a slow drift is invisible to them (docs/poses.md). A
//! keyframe's image compared with another keyframe's image, lifted to 3-D by the field's
//! depth, is not: [`super::register`] finds where the later camera must be for the two to
//! agree. That relative pose, held in the earlier camera's frame, is a constraint between the
//! two corrections, `½·eᵀ·Λ·e` with `Λ` from [`LoopClosureConfig`]'s σ, solved with the
//! chain's priors in the same Gauss-Newton step ([`super::chain::solve_with_loops`]).

use nalgebra::{Isometry3, Matrix6, UnitQuaternion, Vector3, Vector6};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet, HashMap};

/// Loop constraints (`NerfConfig::poses.loops`); they act only with pose refinement on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LoopClosureConfig {
    /// Register keyframes far apart in time against each other. Default true.
    pub enabled: bool,
    /// Least time between two keyframes a loop ties, seconds: closer ones are held by the
    /// relative prior, over spans on which odometry is good. Default 10.
    pub min_gap_s: f64,
    /// Farthest apart two cameras a loop ties, metres (centres, corrected poses). Default 2.
    pub max_distance_m: f64,
    /// Largest angle between their optical axes, radians. Default 0.6 (about 35°).
    pub max_angle_rad: f64,
    /// Registrations at each pose solve (each renders the earlier keyframe's depth at
    /// `depth_scale`), ≥ 0. Default 4.
    pub registrations_per_solve: usize,
    /// A pair is registered again this many steps after its last registration (0: once). A
    /// registration goes through the field's depth at the earlier keyframe's corrected pose;
    /// while the field still follows the poses the loops move, that depth lags them, and
    /// registering again feeds the lag back into the loops (measured: docs/poses.md).
    /// Default 0.
    pub refresh_steps: u64,
    /// A pair whose registration was refused is tried again this many steps later (0:
    /// never): an early refusal often comes from a field whose depth is still poor, or from
    /// corrections that had not yet brought the two views together. Default 150.
    pub retry_steps: u64,
    /// Scale of the depth rendered for a registration, in (0, 1]. Default 0.25.
    pub depth_scale: f64,
    /// Radius of the median that smooths the rendered depth before a registration, as a
    /// fraction of the depth image's width, in [0, 1] (0: none). Default 0.2.
    pub depth_smoothing: f64,
    /// σ of a loop's translation, metres: how far a registration through the field's depth
    /// lands from the truth. Default 0.08.
    pub translation_m: f64,
    /// σ of a loop's rotation, radians. Default 0.025.
    pub rotation_rad: f64,
    /// Weight of the rays' Gauss-Newton term in the pose solve while loops are held, in
    /// [0, 1]. The rays tie each keyframe to a field that has learnt it where odometry put it,
    /// and at full weight they outweigh the loops and hold the drift in place (docs/poses.md). Default 0: the loops and the odometry's priors place the
    /// keyframes, and the field follows them.
    pub ray_weight: f64,
    /// Steps after the last loop registered (accepted) at which the rays' term returns at full
    /// weight, with the rays' step bounds (0: never). By then the loops have moved the
    /// keyframes and the field has followed them; the rays then align overlapping keyframes
    /// to each other at the field's resolution, which a registration through the field's
    /// depth cannot. Default 0.
    pub polish_after_steps: u64,
    /// Largest translation of one pose solve while loops are held, metres: the solve is then
    /// the odometry's and the loops' pose graph, without the rays' noise, and a drift of
    /// decimetres is taken out in a few solves rather than over the whole training.
    /// Default 0.1.
    pub max_step_translation_m: f64,
    /// Largest rotation of one pose solve while loops are held, radians. Default 0.02.
    pub max_step_rotation_rad: f64,
    /// A registration that moves the later camera further than this from where its correction
    /// has it (metres) is refused as a false match. Default 0.5.
    pub max_shift_m: f64,
    /// Likewise for its rotation, radians. Default 0.1.
    pub max_turn_rad: f64,
    /// Each pair is registered both ways (the later keyframe onto the earlier one's depth, and
    /// the earlier onto the later one's), and refused as a false match when the two relative
    /// poses lie further apart than this, metres (0: one way only, no check). Default 0: the
    /// check takes out the worst false matches but refuses right loops too (docs/poses.md).
    /// 0.3 is what was measured.
    pub max_disagreement_m: f64,
    /// Likewise for their rotations, radians (> 0). Default 0.06 (3.4°).
    pub max_disagreement_rad: f64,
    /// Scale of a loop's robust (Cauchy) weight in the pose solve, in σ of the loop: a loop
    /// whose residual at the current corrections is r σ (Mahalanobis, over its six axes)
    /// counts `1 / (1 + r²/c²)` of its information, so a false match that the odometry and
    /// the other loops disagree with fades instead of bending the trajectory (0: every loop
    /// at full weight). Default 3.
    pub robust_scale: f64,
}

impl Default for LoopClosureConfig {
    fn default() -> Self {
        LoopClosureConfig {
            enabled: true,
            min_gap_s: 10.0,
            max_distance_m: 2.0,
            max_angle_rad: 0.6,
            registrations_per_solve: 4,
            refresh_steps: 0,
            retry_steps: 150,
            depth_scale: 0.25,
            depth_smoothing: 0.2,
            translation_m: 0.08,
            rotation_rad: 0.025,
            ray_weight: 0.0,
            polish_after_steps: 0,
            max_step_translation_m: 0.1,
            max_step_rotation_rad: 0.02,
            max_shift_m: 0.5,
            max_turn_rad: 0.1,
            max_disagreement_m: 0.0,
            max_disagreement_rad: 0.06,
            robust_scale: 3.0,
        }
    }
}

impl LoopClosureConfig {
    pub(crate) fn check(&self) -> Result<(), String> {
        let positive = [
            self.min_gap_s,
            self.max_distance_m,
            self.max_angle_rad,
            self.translation_m,
            self.rotation_rad,
            self.max_step_translation_m,
            self.max_step_rotation_rad,
            self.max_shift_m,
            self.max_turn_rad,
            self.max_disagreement_rad,
        ];
        if !positive.iter().all(|v| v.is_finite() && *v > 0.0) {
            return Err("poses.loops: gaps, distances, angles, σ and bounds must be finite and > 0".into());
        }
        if !(self.max_disagreement_m.is_finite() && self.max_disagreement_m >= 0.0) {
            return Err(format!("poses.loops: max_disagreement_m {} must be finite and ≥ 0", self.max_disagreement_m));
        }
        if !(self.robust_scale.is_finite() && self.robust_scale >= 0.0) {
            return Err(format!("poses.loops: robust_scale {} must be finite and ≥ 0", self.robust_scale));
        }
        if !(0.0..=1.0).contains(&self.ray_weight) {
            return Err(format!("poses.loops: ray_weight {} outside [0, 1]", self.ray_weight));
        }
        if !(0.0..=1.0).contains(&self.depth_smoothing) {
            return Err(format!("poses.loops: depth_smoothing {} outside [0, 1]", self.depth_smoothing));
        }
        if !(self.depth_scale > 0.0 && self.depth_scale <= 1.0) {
            return Err(format!("poses.loops: depth_scale {} outside (0, 1]", self.depth_scale));
        }
        if self.registrations_per_solve > 64 {
            return Err(format!("poses.loops: registrations_per_solve {} above 64", self.registrations_per_solve));
        }
        Ok(())
    }

    /// The constraint's information: the inverse variances (rotation, translation).
    pub(crate) fn information(&self) -> Vector6<f64> {
        let (r, t) = (1.0 / (self.rotation_rad * self.rotation_rad), 1.0 / (self.translation_m * self.translation_m));
        Vector6::new(r, r, r, t, t, t)
    }

    /// The share of its information a loop with this residual (rotation, translation) keeps
    /// in the solve: its Cauchy weight at `robust_scale`, 1 when that is 0.
    pub(crate) fn robust_weight(&self, residual: &Vector6<f64>) -> f64 {
        if self.robust_scale <= 0.0 {
            return 1.0;
        }
        let squared = residual.component_mul(residual).dot(&self.information());
        1.0 / (1.0 + squared / (self.robust_scale * self.robust_scale))
    }
}

/// A keyframe as the loop search sees it.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Place {
    pub id: u64,
    pub stamp_ns: u64,
    /// Corrected camera-to-world pose.
    pub pose: Isometry3<f64>,
}

/// The pairs (earlier id, later id) a loop may tie: for each keyframe, the nearest earlier one
/// at least `min_gap_s` before it, within `max_distance_m` and `max_angle_rad` (ties to the
/// lowest id). The keyframes are binned in cubes of `max_distance_m`, so that each looks only
/// at the 27 cubes around it: a long survey's thousands of keyframes cost about linear time,
/// not quadratic.
pub(crate) fn candidate_pairs(places: &[Place], config: &LoopClosureConfig) -> Vec<(u64, u64)> {
    let size = config.max_distance_m;
    let cube = |p: &Place| p.pose.translation.vector.map(|v| (v / size).floor().clamp(-1e15, 1e15) as i64);
    let mut cubes: HashMap<Vector3<i64>, Vec<usize>> = HashMap::new();
    for (i, p) in places.iter().enumerate() {
        cubes.entry(cube(p)).or_default().push(i);
    }
    let mut pairs = Vec::new();
    for later in places {
        let c = cube(later);
        let mut near = Vec::new();
        for dz in -1..=1 {
            for dy in -1..=1 {
                for dx in -1..=1 {
                    if let Some(v) = cubes.get(&(c + Vector3::new(dx, dy, dz))) {
                        near.extend(v.iter().map(|&i| &places[i]));
                    }
                }
            }
        }
        if let Some(earlier) = nearest_earlier(later, near.into_iter(), config) {
            pairs.push((earlier, later.id));
        }
    }
    pairs
}

/// The nearest of `others` that `later` may tie a loop to (at least `min_gap_s` before it,
/// within `max_distance_m` and `max_angle_rad`), the lowest id among equally near ones.
fn nearest_earlier<'a>(
    later: &Place,
    others: impl Iterator<Item = &'a Place>,
    config: &LoopClosureConfig,
) -> Option<u64> {
    let gap_ns = (config.min_gap_s * 1e9) as u64;
    let axis = |p: &Place| p.pose.rotation * Vector3::z();
    others
        .filter(|e| e.stamp_ns.saturating_add(gap_ns) <= later.stamp_ns)
        .filter(|e| axis(e).dot(&axis(later)).clamp(-1.0, 1.0).acos() <= config.max_angle_rad)
        .map(|e| ((e.pose.translation.vector - later.pose.translation.vector).norm(), e.id))
        .filter(|(d, _)| *d <= config.max_distance_m)
        .min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)))
        .map(|(_, id)| id)
}

/// Which of the `candidates` are due for a registration at `step`, in the order to register
/// them: pairs never tried first, then those tried longest ago among the ones due again (a
/// pair in `held` after `refresh_steps`, a refused one after `retry_steps`; 0: never).
/// `tried` maps a pair to the step of its last registration.
pub(crate) fn due_pairs(
    candidates: &[(u64, u64)],
    tried: &BTreeMap<(u64, u64), u64>,
    held: &BTreeSet<(u64, u64)>,
    config: &LoopClosureConfig,
    step: u64,
) -> Vec<(u64, u64)> {
    let mut due: Vec<(u64, u64)> = candidates
        .iter()
        .copied()
        .filter(|pair| {
            tried.get(pair).is_none_or(|&at| {
                let after = if held.contains(pair) { config.refresh_steps } else { config.retry_steps };
                after > 0 && at.saturating_add(after) <= step
            })
        })
        .collect();
    due.sort_by_key(|pair| tried.get(pair).map_or(0, |at| at + 1));
    due
}

/// Whether the rays are back at full weight at `step`: `polish_after_steps` (not 0) after
/// `last_registered`, the step at which the newest loop held was registered (None: no loop).
pub(crate) fn polishing(last_registered: Option<u64>, step: u64, config: &LoopClosureConfig) -> bool {
    let after = config.polish_after_steps;
    after > 0 && last_registered.is_some_and(|at| step >= at.saturating_add(after))
}

/// A registered loop: where the later keyframe's camera is in the earlier one's frame.
#[derive(Debug, Clone, Copy)]
pub(crate) struct LoopEdge {
    pub earlier: u64,
    pub later: u64,
    /// The later camera in the earlier camera's frame, as registered.
    pub relative: Isometry3<f64>,
}

/// How far apart two estimates of the same relative pose lie: the distance between their
/// translations (metres) and the angle between their rotations (radians).
pub(crate) fn disagreement_between(one: &Isometry3<f64>, other: &Isometry3<f64>) -> (f64, f64) {
    ((one.translation.vector - other.translation.vector).norm(), one.rotation.angle_to(&other.rotation))
}

/// A loop's residual and its Jacobians with respect to the two corrections.
pub(crate) struct LoopTerm {
    /// Rotation (world, axis × angle) and translation of the later camera away from where the
    /// earlier one and the loop put it.
    pub residual: Vector6<f64>,
    pub d_earlier: Matrix6<f64>,
    pub d_later: Matrix6<f64>,
}

impl LoopEdge {
    /// The residual at the corrected poses `earlier` and `later`, linear in the two
    /// corrections (a rotation about each camera centre and a translation, world frame).
    pub(crate) fn linearise(&self, earlier: &Isometry3<f64>, later: &Isometry3<f64>) -> LoopTerm {
        let predicted = earlier * self.relative;
        let turn: UnitQuaternion<f64> = later.rotation * predicted.rotation.inverse();
        let shift = later.translation.vector - predicted.translation.vector;
        let residual =
            Vector6::new(turn.scaled_axis().x, turn.scaled_axis().y, turn.scaled_axis().z, shift.x, shift.y, shift.z);
        // turning the earlier camera by δω about its centre turns the prediction with it and
        // moves it by δω × lever; its translation moves the prediction as much
        let lever = predicted.translation.vector - earlier.translation.vector;
        let mut d_earlier = Matrix6::zeros();
        d_earlier.fixed_view_mut::<3, 3>(0, 0).copy_from(&-nalgebra::Matrix3::identity());
        d_earlier.fixed_view_mut::<3, 3>(3, 0).copy_from(&lever.cross_matrix());
        d_earlier.fixed_view_mut::<3, 3>(3, 3).copy_from(&-nalgebra::Matrix3::identity());
        LoopTerm { residual, d_earlier, d_later: Matrix6::identity() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::poses::PoseCorrection;
    use nalgebra::Translation3;

    #[test]
    fn a_loop_residual_is_linear_in_the_corrections() {
        let earlier =
            Isometry3::from_parts(Translation3::new(1.0, 2.0, -0.5), UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1));
        let later =
            Isometry3::from_parts(Translation3::new(2.2, 1.1, -0.4), UnitQuaternion::from_euler_angles(0.1, 0.2, -2.0));
        let edge = LoopEdge { earlier: 0, later: 1, relative: earlier.inverse() * later };
        let term = edge.linearise(&earlier, &later);
        assert!(term.residual.norm() < 1e-12, "an exact loop has no residual");
        let (de, dl) = (
            PoseCorrection { rotation: [0.002, -0.001, 0.003], translation: [0.01, -0.02, 0.005] },
            PoseCorrection { rotation: [-0.001, 0.002, 0.0], translation: [0.0, 0.01, -0.01] },
        );
        let moved = edge.linearise(&de.apply(&earlier), &dl.apply(&later));
        let as_vec = |c: &PoseCorrection| Vector6::from_iterator(c.rotation.iter().chain(&c.translation).copied());
        let predicted = term.d_earlier * as_vec(&de) + term.d_later * as_vec(&dl);
        assert!((moved.residual - predicted).norm() < 1e-4, "{} vs {}", moved.residual, predicted);
    }

    #[test]
    fn two_estimates_disagree_by_their_distance_and_angle() {
        let one =
            Isometry3::from_parts(Translation3::new(0.3, -0.2, 0.1), UnitQuaternion::from_euler_angles(0.1, 0.0, 0.5));
        assert_eq!(disagreement_between(&one, &one), (0.0, 0.0));
        let other = Isometry3::from_parts(
            Translation3::new(0.33, -0.24, 0.1),
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.02) * one.rotation,
        );
        let (metres, radians) = disagreement_between(&one, &other);
        assert!((metres - 0.05).abs() < 1e-12 && (radians - 0.02).abs() < 1e-12, "{metres} {radians}");
        let (back_m, back_rad) = disagreement_between(&other, &one);
        assert!((back_m - metres).abs() < 1e-12 && (back_rad - radians).abs() < 1e-12, "{back_m} {back_rad}");
    }

    #[test]
    fn a_loop_keeps_less_of_its_weight_the_further_it_is_from_the_corrections() {
        let off = LoopClosureConfig { robust_scale: 0.0, ..Default::default() };
        let far = Vector6::new(0.0, 0.0, 0.1, 0.5, 0.0, 0.0);
        assert_eq!(off.robust_weight(&far), 1.0);
        let robust = LoopClosureConfig { robust_scale: 2.0, ..Default::default() };
        assert_eq!(robust.robust_weight(&Vector6::zeros()), 1.0);
        // two σ along one translation axis: r = c
        let at_scale = Vector6::new(0.0, 0.0, 0.0, 0.0, 2.0 * robust.translation_m, 0.0);
        assert!((robust.robust_weight(&at_scale) - 0.5).abs() < 1e-12);
        // two σ of rotation and two of translation: r² = 2 c²
        let both = Vector6::new(2.0 * robust.rotation_rad, 0.0, 0.0, 0.0, 0.0, 2.0 * robust.translation_m);
        assert!((robust.robust_weight(&both) - 1.0 / 3.0).abs() < 1e-12);
        // 4 σ of rotation and 6.25 of translation
        let squared = 4.0f64.powi(2) + 6.25f64.powi(2);
        assert!((robust.robust_weight(&far) - 1.0 / (1.0 + squared / 4.0)).abs() < 1e-12);
        assert!(LoopClosureConfig { robust_scale: -1.0, ..Default::default() }.check().is_err());
    }

    #[test]
    fn the_two_way_check_may_be_off_but_its_bounds_not_bad() {
        assert!(LoopClosureConfig::default().check().is_ok());
        assert!(LoopClosureConfig { max_disagreement_m: 0.3, ..Default::default() }.check().is_ok());
        for bad in [-0.1, f64::NAN, f64::INFINITY] {
            let config = LoopClosureConfig { max_disagreement_m: bad, ..Default::default() };
            assert!(config.check().unwrap_err().contains("max_disagreement_m"), "{bad}");
        }
        for bad in [0.0, -0.01, f64::NAN] {
            assert!(LoopClosureConfig { max_disagreement_rad: bad, ..Default::default() }.check().is_err(), "{bad}");
        }
    }

    #[test]
    fn refused_pairs_are_retried_and_held_ones_refreshed_only_when_asked() {
        let candidates = [(0, 10), (1, 11), (2, 12), (3, 13)];
        // (0, 10) never tried; (1, 11) held since step 100; (2, 12) refused at step 100,
        // (3, 13) refused at step 40
        let tried = BTreeMap::from([((1, 11), 100), ((2, 12), 100), ((3, 13), 40)]);
        let held = BTreeSet::from([(1, 11)]);
        let config = LoopClosureConfig { retry_steps: 150, refresh_steps: 0, ..Default::default() };
        assert_eq!(due_pairs(&candidates, &tried, &held, &config, 200), vec![(0, 10), (3, 13)]);
        assert_eq!(due_pairs(&candidates, &tried, &held, &config, 250), vec![(0, 10), (3, 13), (2, 12)]);
        let never = LoopClosureConfig { retry_steps: 0, ..config.clone() };
        assert_eq!(due_pairs(&candidates, &tried, &held, &never, 10_000), vec![(0, 10)]);
        let refresh = LoopClosureConfig { refresh_steps: 50, retry_steps: 0, ..config };
        assert_eq!(due_pairs(&candidates, &tried, &held, &refresh, 150), vec![(0, 10), (1, 11)]);
    }

    #[test]
    fn the_rays_return_only_after_the_newest_loop_has_settled_and_only_when_asked() {
        let polish = LoopClosureConfig { polish_after_steps: 100, ..Default::default() };
        assert!(!polishing(Some(500), 599, &polish) && polishing(Some(500), 600, &polish));
        assert!(!polishing(None, 10_000, &polish), "no loop held: nothing to polish after");
        assert!(!polishing(Some(u64::MAX), u64::MAX - 1, &polish));
        assert!(!polishing(Some(0), 10_000, &LoopClosureConfig::default()), "off by default");
    }

    #[test]
    fn loops_pair_each_keyframe_with_the_nearest_one_long_enough_before() {
        let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let at = |id: u64, s: f64, x: f64, y: f64| Place {
            id,
            stamp_ns: (s * 1e9) as u64,
            pose: Isometry3::from_parts(Translation3::new(x, y, 2.0), down),
        };
        // a leg out along x, and one back 1.2 m aside
        let places = [
            at(0, 0.0, 0.0, 0.0),
            at(1, 5.0, 2.0, 0.0),
            at(2, 10.0, 4.0, 0.0),
            at(3, 20.0, 4.0, 1.2),
            at(4, 25.0, 2.1, 1.2),
            at(5, 30.0, 0.0, 1.2),
        ];
        let pairs = candidate_pairs(&places, &LoopClosureConfig::default());
        assert_eq!(pairs, vec![(2, 3), (1, 4), (0, 5)]);
        let strict = LoopClosureConfig { max_distance_m: 1.0, ..Default::default() };
        assert!(candidate_pairs(&places, &strict).is_empty());
    }

    /// The binned search finds what comparing every pair finds, on a random survey with
    /// keyframes on both sides of cube borders.
    #[test]
    fn the_binned_search_finds_the_pairs_every_pair_finds() {
        let mut rng = uw_common::Rng::new(3, 0);
        let config = LoopClosureConfig::default();
        let places: Vec<Place> = (0..400)
            .map(|i| {
                let tilt = UnitQuaternion::from_scaled_axis(Vector3::new(
                    std::f64::consts::PI + rng.range(-0.4, 0.4),
                    rng.range(-0.4, 0.4),
                    rng.range(-3.0, 3.0),
                ));
                let at = Translation3::new(rng.range(-6.0, 6.0), rng.range(-6.0, 6.0), rng.range(1.0, 3.0));
                Place { id: i, stamp_ns: i * 500_000_000, pose: Isometry3::from_parts(at, tilt) }
            })
            .collect();
        let every_pair: Vec<(u64, u64)> = places
            .iter()
            .filter_map(|later| nearest_earlier(later, places.iter(), &config).map(|e| (e, later.id)))
            .collect();
        assert!(every_pair.len() > 100, "{} pairs", every_pair.len());
        assert_eq!(candidate_pairs(&places, &config), every_pair);
    }
}
