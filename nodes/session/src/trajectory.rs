//! Trajectory error: how far a trajectory's camera poses are from the true ones, before and
//! after the best rigid alignment (ATE, Sturm et al. 2012, without scale: odometry is metric),
//! how far their orientations are after the best common rotation, and how far the motion
//! between nearby poses is from the true motion (RPE): what a map built along the trajectory
//! sees as blur, where the ATE sees the drift.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Errors of one trajectory against the truth.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryError {
    /// Poses compared.
    pub poses: usize,
    /// RMS position error after the best rigid alignment (ATE), metres.
    pub ate_m: f64,
    /// Largest position error after the alignment, metres.
    pub max_m: f64,
    /// RMS rotation error after the best common rotation of the orientations, degrees
    /// ([`orientation_alignment`]; not the positions' alignment, which is ill-determined about
    /// the axis of a nearly straight trajectory).
    pub rotation_deg: f64,
    /// RMS position error as given (no alignment), metres.
    pub unaligned_m: f64,
    /// Relative pose error at each of [`RELATIVE_LAGS`] that the trajectory is long enough for.
    pub relative: Vec<RelativeError>,
}

/// The lags (in poses) at which [`TrajectoryError::relative`] is measured: consecutive
/// keyframes, and keyframes far enough apart along a leg to see much the same seabed.
pub const RELATIVE_LAGS: [usize; 2] = [1, 8];

/// Relative pose error between the poses `lag` apart in time order: for each pair, the motion
/// `E_i⁻¹·E_j` of the estimate against the true motion `T_i⁻¹·T_j`. Medians over the pairs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RelativeError {
    /// Poses apart.
    pub lag: usize,
    /// Pairs compared.
    pub pairs: usize,
    /// Median translation error of the relative motion, metres.
    pub median_m: f64,
    /// Median rotation error of the relative motion, degrees.
    pub median_deg: f64,
}

/// The relative pose error of `estimate` against `truth` (pairs in time order) at `lag`, or
/// None when there are no two poses `lag` apart (or `lag` is 0).
pub fn relative_error(estimate: &[Isometry3<f64>], truth: &[Isometry3<f64>], lag: usize) -> Option<RelativeError> {
    let n = estimate.len().min(truth.len());
    if lag == 0 || n <= lag {
        return None;
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        let m = v.len() / 2;
        if v.len() % 2 == 1 { v[m] } else { 0.5 * (v[m - 1] + v[m]) }
    };
    let (mut shifts, mut turns) = (Vec::with_capacity(n - lag), Vec::with_capacity(n - lag));
    for i in 0..n - lag {
        let moved = estimate[i].inverse() * estimate[i + lag];
        let truly = truth[i].inverse() * truth[i + lag];
        let d = truly.inverse() * moved;
        shifts.push(d.translation.vector.norm());
        turns.push(d.rotation.angle().to_degrees());
    }
    Some(RelativeError { lag, pairs: n - lag, median_m: median(shifts), median_deg: median(turns) })
}

/// The rigid transform `T` minimising `Σ |T·a_i − b_i|²` (Kabsch), or None for fewer than 3
/// points or non-finite ones.
pub fn rigid_alignment(a: &[Vector3<f64>], b: &[Vector3<f64>]) -> Option<Isometry3<f64>> {
    if a.len() != b.len() || a.len() < 3 || !a.iter().chain(b).all(|v| v.iter().all(|x| x.is_finite())) {
        return None;
    }
    let n = a.len() as f64;
    let ca = a.iter().sum::<Vector3<f64>>() / n;
    let cb = b.iter().sum::<Vector3<f64>>() / n;
    let mut h = Matrix3::zeros();
    for (p, q) in a.iter().zip(b) {
        h += (p - ca) * (q - cb).transpose();
    }
    let rotation = nearest_rotation(&h.transpose())?;
    Some(Isometry3::from_parts(Translation3::from(cb - rotation * ca), rotation))
}

/// The rigid transform `T` taking the cameras `a` onto `b` (pairs in the same order): the
/// [`rigid_alignment`] of each camera's centre and the tips of its three unit axes, so that the
/// cameras' orientations pin the rotation where their centres alone leave it loose (along a
/// straight or narrow path a few millimetres of noise turn the centres' alignment by tenths of a
/// degree, which shifts what a camera sees by centimetres). None as for [`rigid_alignment`].
pub fn view_alignment(a: &[Isometry3<f64>], b: &[Isometry3<f64>]) -> Option<Isometry3<f64>> {
    let points = |poses: &[Isometry3<f64>]| -> Vec<Vector3<f64>> {
        poses
            .iter()
            .flat_map(|p| {
                let (c, r) = (p.translation.vector, p.rotation.to_rotation_matrix());
                [c, c + r.matrix().column(0), c + r.matrix().column(1), c + r.matrix().column(2)]
            })
            .collect()
    };
    rigid_alignment(&points(a), &points(b))
}

/// The rotation nearest `m` (Frobenius): `U·D·Vᵀ` of its SVD `U·S·Vᵀ`, `D` flipping the last
/// axis when `U·Vᵀ` is a reflection. None when the SVD fails or gives non-finite values.
fn nearest_rotation(m: &Matrix3<f64>) -> Option<UnitQuaternion<f64>> {
    let svd = m.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let mut d = Matrix3::identity();
    if (u * v_t).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = u * d * v_t;
    r.iter().all(|x| x.is_finite()).then(|| UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)))
}

/// The rotation `R` minimising `Σ |R·E_i − T_i|²` (Frobenius) over the orientations `E_i` of
/// `estimate` and `T_i` of `truth`: the rotation of the polar decomposition of `Σ T_i·E_iᵀ`.
/// None when the orientations give no unique rotation (fewer than one, or degenerate sums).
pub fn orientation_alignment(
    estimate: &[UnitQuaternion<f64>],
    truth: &[UnitQuaternion<f64>],
) -> Option<UnitQuaternion<f64>> {
    if estimate.len() != truth.len() || estimate.is_empty() {
        return None;
    }
    let mut m = Matrix3::zeros();
    for (e, t) in estimate.iter().zip(truth) {
        m += t.to_rotation_matrix().matrix() * e.to_rotation_matrix().matrix().transpose();
    }
    nearest_rotation(&m)
}

/// The error of `estimate` against `truth` (pairs in the same order, in time order for the
/// relative error), or None when there are fewer than 3 poses or they cannot be aligned.
pub fn trajectory_error(estimate: &[Isometry3<f64>], truth: &[Isometry3<f64>]) -> Option<TrajectoryError> {
    let a: Vec<Vector3<f64>> = estimate.iter().map(|p| p.translation.vector).collect();
    let b: Vec<Vector3<f64>> = truth.iter().map(|p| p.translation.vector).collect();
    let align = rigid_alignment(&a, &b)?;
    let (ea, ta): (Vec<_>, Vec<_>) = estimate.iter().zip(truth).map(|(e, t)| (e.rotation, t.rotation)).unzip();
    let turn = orientation_alignment(&ea, &ta)?;
    let n = a.len() as f64;
    let (mut sq, mut max, mut rot, mut raw) = (0.0, 0.0f64, 0.0, 0.0);
    for ((e, t), (pa, pb)) in estimate.iter().zip(truth).zip(a.iter().zip(&b)) {
        let d = (align * nalgebra::Point3::from(*pa)).coords - pb;
        sq += d.norm_squared();
        max = max.max(d.norm());
        raw += (pa - pb).norm_squared();
        let r = (turn * e.rotation).angle_to(&t.rotation);
        rot += r * r;
    }
    Some(TrajectoryError {
        poses: a.len(),
        ate_m: (sq / n).sqrt(),
        max_m: max,
        rotation_deg: (rot / n).sqrt().to_degrees(),
        unaligned_m: (raw / n).sqrt(),
        relative: RELATIVE_LAGS.iter().filter_map(|&lag| relative_error(estimate, truth, lag)).collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn path() -> Vec<Isometry3<f64>> {
        (0..20)
            .map(|i| {
                let t = i as f64 * 0.3;
                Isometry3::from_parts(
                    Translation3::new(t, (0.7 * t).sin(), 0.1 * t),
                    UnitQuaternion::from_euler_angles(0.0, 0.1, 0.2 * t),
                )
            })
            .collect()
    }

    /// Each pose of `truth` moved by `by(i)` in the world frame.
    fn moved(truth: &[Isometry3<f64>], by: impl Fn(usize) -> Isometry3<f64>) -> Vec<Isometry3<f64>> {
        truth.iter().enumerate().map(|(i, p)| by(i) * p).collect()
    }

    /// `truth` shifted sideways by ±`amplitude`, alternately.
    fn zigzag(truth: &[Isometry3<f64>], amplitude: f64) -> Vec<Isometry3<f64>> {
        moved(truth, |i| {
            let y = if i % 2 == 0 { amplitude } else { -amplitude };
            Isometry3::from_parts(Translation3::new(0.0, y, 0.0), UnitQuaternion::identity())
        })
    }

    #[test]
    fn a_rigidly_moved_trajectory_has_no_ate_but_its_offset() {
        let truth = path();
        let rigid = moved(&truth, |_| {
            Isometry3::from_parts(Translation3::new(0.5, -0.2, 0.1), UnitQuaternion::from_euler_angles(0.0, 0.0, 0.3))
        });
        let e = trajectory_error(&rigid, &truth).unwrap();
        assert!(e.ate_m < 1e-9 && e.rotation_deg < 1e-6, "{e:?}");
        assert!(e.unaligned_m > 0.3, "{e:?}");
    }

    #[test]
    fn exact_orientations_on_a_noisy_straight_line_have_no_rotation_error() {
        // a straight leg: the positions' alignment is free to turn about it, the orientations'
        // alignment is not
        let truth: Vec<_> = (0..19)
            .map(|i| {
                let t = i as f64 * 0.6;
                Isometry3::from_parts(
                    Translation3::new(0.25 * t, 0.002 * t.sin(), 2.0),
                    UnitQuaternion::from_euler_angles(0.02 * t.cos(), 0.0, 0.18 * (0.25 * t).sin()),
                )
            })
            .collect();
        let mut rng = uw_common::Rng::new(3, 0);
        let noisy: Vec<_> = truth
            .iter()
            .map(|p| {
                let shift = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 0.005;
                Isometry3::from_parts(Translation3::from(p.translation.vector + shift), p.rotation)
            })
            .collect();
        let e = trajectory_error(&noisy, &truth).unwrap();
        assert!(e.rotation_deg < 1e-6, "{e:?}");
        let positions_turn = rigid_alignment(
            &noisy.iter().map(|p| p.translation.vector).collect::<Vec<_>>(),
            &truth.iter().map(|p| p.translation.vector).collect::<Vec<_>>(),
        )
        .unwrap()
        .rotation
        .angle()
        .to_degrees();
        assert!(positions_turn > 0.1, "the positions' alignment turns by {positions_turn}°");
        // with the orientations, the cameras' alignment holds
        let views_turn = view_alignment(&noisy, &truth).unwrap().rotation.angle().to_degrees();
        assert!(views_turn < 0.25 * positions_turn, "the views' alignment turns by {views_turn}°");
        let far =
            Isometry3::from_parts(Translation3::new(3.0, -1.0, 0.5), UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3));
        let aligned = view_alignment(&truth, &moved(&truth, |_| far)).unwrap();
        assert!((aligned.to_homogeneous() - far.to_homogeneous()).abs().max() < 1e-9, "{aligned}");
        // a common turn of every orientation is no error; one that differs between poses is
        let turned: Vec<_> =
            truth.iter().map(|p| UnitQuaternion::from_euler_angles(0.0, 0.0, 0.3) * p.rotation).collect();
        let truths: Vec<_> = truth.iter().map(|p| p.rotation).collect();
        let r = orientation_alignment(&turned, &truths).unwrap();
        assert!(turned.iter().zip(&truths).all(|(e, t)| (r * e).angle_to(t) < 1e-9));
        let mut wobbly = noisy.clone();
        for (i, p) in wobbly.iter_mut().enumerate() {
            p.rotation =
                UnitQuaternion::from_euler_angles(0.0, 0.0, if i % 2 == 0 { 0.01 } else { -0.01 }) * p.rotation;
        }
        let e = trajectory_error(&wobbly, &truth).unwrap();
        assert!((e.rotation_deg - 0.01f64.to_degrees()).abs() < 0.05, "{e:?}");
    }

    #[test]
    fn a_slow_drift_has_a_large_ate_and_a_small_relative_error_and_a_jitter_the_reverse() {
        let truth = path();
        // a heading drift growing along the path: far off in the end, each step nearly right
        let drifted = moved(&truth, |i| {
            Isometry3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_euler_angles(0.0, 0.0, 0.004 * i as f64),
            )
        });
        let jitter = zigzag(&truth, 0.01);
        let (d, j) = (trajectory_error(&drifted, &truth).unwrap(), trajectory_error(&jitter, &truth).unwrap());
        assert_eq!(d.relative.iter().map(|r| r.lag).collect::<Vec<_>>(), RELATIVE_LAGS);
        let (d1, j1) = (d.relative[0], j.relative[0]);
        assert_eq!(d1.pairs, truth.len() - 1);
        // a step of the drift turns by 0.004 rad and moves by at most 0.004 × the distance
        // from the origin; a step of the jitter moves 2 cm
        assert!((d1.median_deg - 0.004f64.to_degrees()).abs() < 1e-6, "{d1:?}");
        assert!((j1.median_m - 0.02).abs() < 1e-9 && j1.median_deg < 1e-9, "{j1:?}");
        assert!(d.ate_m > 3.0 * j.ate_m, "drift {d:?} jitter {j:?}");
        assert!(d1.median_m < j1.median_m, "drift {d1:?} jitter {j1:?}");
        assert!(relative_error(&truth, &truth, 0).is_none() && relative_error(&truth[..3], &truth[..3], 8).is_none());
    }

    #[test]
    fn a_bent_trajectory_keeps_its_error_after_alignment() {
        let truth = path();
        let bent = zigzag(&truth, 0.1);
        let e = trajectory_error(&bent, &truth).unwrap();
        assert!((e.ate_m - 0.1).abs() < 0.02, "{e:?}");
        assert!(trajectory_error(&bent[..2], &truth[..2]).is_none());
        let mut nan = bent.clone();
        nan[3].translation.x = f64::NAN;
        assert!(trajectory_error(&nan, &truth).is_none());
    }
}
