//! How well a water fitted without some views predicts them: two-fold cross-validation over
//! the views (even and odd positions), each fold's fit scored on the other fold's views.
//!
//! A held-out view is predicted from the fold's surface points: each point's water-free color
//! through the fitted water at the point's range in that view, times one exposure gain per view
//! (least squares, as [`WaterFit::gain_of`] fits it). The reference is the same points' mean
//! observed color with no water at all (its own gain): a water that explains how a point's color
//! changes with range predicts better than that, a fit on depth that does not hold between views
//! (points lifted to the wrong place) or on a wrong water does not. The water the fit would
//! replace (the NeRF's own) is scored the same way, each point's color solved under it, so that
//! a fit is used only where it predicts frames it has not seen better than that water.

use nalgebra::{Isometry3, Point3};

use super::{FitView, WaterFit, WaterFitOptions, project, sample};
use uw_nerf::Intrinsics;
use uw_nerf::composite::Medium;

/// The cross-validated prediction of held-out views ([`WaterFit::held_out`]).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HeldOutPrediction {
    /// Views scored (each one of the other fold's).
    pub views: usize,
    /// Observations of fitted points in the views scored.
    pub observations: usize,
    /// Per channel, `1 − SSE(water) / SSE(no water)` over the held-out observations: 1 predicts
    /// them exactly, 0 no better than each point's mean color with no water, below 0 worse.
    pub skill: [f32; 3],
    /// Per channel, the root mean square error of the prediction, in [0, 1] units.
    pub rms: [f32; 3],
    /// The same error of the water the fit would replace (the prior given to [`super::fit_water`],
    /// e.g. the NeRF's own), each point's color solved under it; `None` without a prior.
    pub fallback_rms: Option<[f32; 3]>,
}

impl HeldOutPrediction {
    /// Whether the fit predicts the held-out views better than the water it would replace
    /// (all channels together); `None` without one.
    pub fn beats_fallback(&self) -> Option<bool> {
        let square = |r: &[f32; 3]| r.iter().map(|v| f64::from(*v).powi(2)).sum::<f64>();
        self.fallback_rms.map(|f| square(&self.rms) < square(&f))
    }
}

impl std::fmt::Display for HeldOutPrediction {
    /// The skill and the errors in words, for the messages.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let [r, g, b] = self.skill;
        write!(f, "held-out skill {r:.2} / {g:.2} / {b:.2} over {} views (rms {:.4?}", self.views, self.rms)?;
        if let Some(fallback) = self.fallback_rms {
            write!(f, ", the water it would replace {fallback:.4?}")?;
        }
        write!(f, ")")
    }
}

/// A fit's held-out prediction in words, or why there is none, for the messages.
pub fn summary(held_out: Option<&HeldOutPrediction>) -> String {
    held_out.map_or_else(|| "no held-out prediction (too few views or points)".into(), |h| h.to_string())
}

/// A surface point of a fold's fit: where it is, its water-free color and its mean observed
/// color (gain-normalised, every range together).
pub(super) struct FoldPoint {
    pub position: Point3<f64>,
    pub color: [f64; 3],
    pub seen: [f64; 3],
    /// Its water-free color under the fallback water (the prior), when there is one.
    pub fallback: Option<[f64; 3]>,
}

/// Fewest views the cross-validation needs (two per fold).
pub const MIN_VIEWS: usize = 4;

/// Sums of squared errors of the two predictions, per channel, and what they were summed over.
#[derive(Default)]
struct Errors {
    water: [f64; 3],
    flat: [f64; 3],
    fallback: [f64; 3],
    views: usize,
    observations: usize,
}

/// Where a fitted point at `position` is seen in `view` with the view's own depth agreeing:
/// its image point and its range; `None` out of frame, hidden or without a surface there.
pub(super) fn seen_in(
    view: &FitView,
    to_camera: &Isometry3<f64>,
    intrinsics: &Intrinsics,
    far: f32,
    options: &WaterFitOptions,
    position: &Point3<f64>,
) -> Option<(f64, f64, f64)> {
    let (w, h) = (intrinsics.width as usize, intrinsics.height as usize);
    let (x, y, zc, range) = project(to_camera, intrinsics, position)?;
    let own = view.depth.at(x as usize, y as usize, w, h, far)?;
    ((f64::from(own) - zc).abs() <= options.depth_tolerance * zc).then_some((x, y, range))
}

/// What a point of water-free `color` shows at `range` through the water `(medium, veil)`.
pub(super) fn through(color: &[f64; 3], medium: &Medium<f32>, veil: &[f32; 3], range: f64) -> [f64; 3] {
    std::array::from_fn(|c| {
        color[c] * (-f64::from(medium.attenuation[c]) * range).exp()
            + f64::from(veil[c]) * (1.0 - (-f64::from(medium.backscatter[c]) * range).exp())
    })
}

/// One held-out observation: what the view shows, and the three predictions before their gains.
struct Predicted {
    observed: [f64; 3],
    water: [f64; 3],
    flat: [f64; 3],
    fallback: [f64; 3],
}

/// The least-squares gain of `model` to the observations.
fn gain(seen: &[Predicted], model: impl Fn(&Predicted) -> &[f64; 3]) -> f64 {
    let (cross, square) = seen.iter().fold((0.0, 0.0), |(x, s), o| {
        let m = model(o);
        (x + (0..3).map(|c| o.observed[c] * m[c]).sum::<f64>(), s + m.iter().map(|v| v * v).sum::<f64>())
    });
    if square > 1e-12 { cross / square } else { 0.0 }
}

/// Scores one fold's fit (`water`, `points`) on `views`; a view counts when it sees at least
/// `options.min_points` of the points with agreeing depth.
#[allow(clippy::too_many_arguments)]
fn score(
    water: &WaterFit,
    fallback: Option<&(Medium<f32>, [f32; 3])>,
    points: &[FoldPoint],
    views: &[&FitView],
    intrinsics: &Intrinsics,
    far: f32,
    options: &WaterFitOptions,
    errors: &mut Errors,
) {
    let w = intrinsics.width as usize;
    let mut seen: Vec<Predicted> = Vec::new();
    for view in views {
        let to_camera = view.pose.inverse();
        seen.clear();
        for p in points {
            let Some((x, y, range)) = seen_in(view, &to_camera, intrinsics, far, options, &p.position) else {
                continue;
            };
            let fallback = match (fallback, &p.fallback) {
                (Some((medium, veil)), Some(color)) => through(color, medium, veil, range),
                _ => [0.0; 3],
            };
            seen.push(Predicted {
                observed: sample(view.rgb, w, x, y),
                water: through(&p.color, &water.medium, &water.water, range),
                flat: p.seen,
                fallback,
            });
        }
        if seen.len() < options.min_points {
            continue;
        }
        let gains = [gain(&seen, |o| &o.water), gain(&seen, |o| &o.flat), gain(&seen, |o| &o.fallback)];
        for o in &seen {
            for c in 0..3 {
                errors.water[c] += (o.observed[c] - gains[0] * o.water[c]).powi(2);
                errors.flat[c] += (o.observed[c] - gains[1] * o.flat[c]).powi(2);
                errors.fallback[c] += (o.observed[c] - gains[2] * o.fallback[c]).powi(2);
            }
        }
        errors.views += 1;
        errors.observations += seen.len();
    }
}

/// Cross-validates the fit of `views`: `fit_fold` fits a subset of them (its water and points),
/// `None` where it cannot; `fallback` is the water the fit would replace. `None` when there are
/// fewer than [`MIN_VIEWS`] views, a fold cannot be fitted or no held-out view sees enough
/// points.
pub(super) fn cross_validate(
    views: &[FitView],
    fallback: Option<(Medium<f32>, [f32; 3])>,
    intrinsics: &Intrinsics,
    far: f32,
    options: &WaterFitOptions,
    fit_fold: impl Fn(&[FitView]) -> Option<(WaterFit, Vec<FoldPoint>)>,
) -> Option<HeldOutPrediction> {
    if views.len() < MIN_VIEWS {
        return None;
    }
    let mut errors = Errors::default();
    for fold in 0..2 {
        let fitted: Vec<FitView> = views.iter().skip(fold).step_by(2).copied().collect();
        let held: Vec<&FitView> = views.iter().skip(1 - fold).step_by(2).collect();
        let (water, points) = fit_fold(&fitted)?;
        score(&water, fallback.as_ref(), &points, &held, intrinsics, far, options, &mut errors);
    }
    if errors.observations == 0 {
        return None;
    }
    let n = errors.observations as f64;
    Some(HeldOutPrediction {
        views: errors.views,
        observations: errors.observations,
        skill: std::array::from_fn(|c| {
            if errors.flat[c] > 0.0 { (1.0 - errors.water[c] / errors.flat[c]) as f32 } else { 0.0 }
        }),
        rms: errors.water.map(|e| (e / n).sqrt() as f32),
        fallback_rms: fallback.map(|_| errors.fallback.map(|e| (e / n).sqrt() as f32)),
    })
}
