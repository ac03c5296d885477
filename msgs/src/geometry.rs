//! Conversions between geometry messages and nalgebra types.

use nalgebra::{Isometry3, Quaternion as NQuaternion, Translation3, UnitQuaternion};

use crate::{Point, Pose, Quaternion, Transform, Vector3};

/// nalgebra isometry → `geometry_msgs/Pose`.
pub fn isometry_to_pose(iso: &Isometry3<f64>) -> Pose {
    let t = iso.translation.vector;
    let q = iso.rotation.quaternion();
    Pose { position: Point { x: t.x, y: t.y, z: t.z }, orientation: Quaternion { x: q.i, y: q.j, z: q.k, w: q.w } }
}

/// nalgebra isometry → `geometry_msgs/Transform`.
pub fn isometry_to_transform(iso: &Isometry3<f64>) -> Transform {
    let p = isometry_to_pose(iso);
    Transform { translation: Vector3 { x: p.position.x, y: p.position.y, z: p.position.z }, rotation: p.orientation }
}

/// Why a pose message cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoseError {
    /// A coordinate is NaN or infinite.
    #[error("pose has a non-finite value")]
    NonFinite,
    /// The quaternion's norm is far from 1 (or 0).
    #[error("quaternion norm {0} is not close to 1")]
    BadQuaternion(f64),
}

fn to_unit(q: &Quaternion) -> Result<UnitQuaternion<f64>, PoseError> {
    let nq = NQuaternion::new(q.w, q.x, q.y, q.z);
    let n = nq.norm();
    if !n.is_finite() {
        return Err(PoseError::NonFinite);
    }
    if (n - 1.0).abs() > 1e-2 {
        return Err(PoseError::BadQuaternion(n));
    }
    Ok(UnitQuaternion::from_quaternion(nq))
}

/// `geometry_msgs/Pose` → isometry (the quaternion is renormalized; a norm off by more than
/// 1 % or a non-finite value is an error).
pub fn pose_to_isometry(p: &Pose) -> Result<Isometry3<f64>, PoseError> {
    let t = [p.position.x, p.position.y, p.position.z];
    if t.iter().any(|v| !v.is_finite()) {
        return Err(PoseError::NonFinite);
    }
    Ok(Isometry3::from_parts(Translation3::new(t[0], t[1], t[2]), to_unit(&p.orientation)?))
}

/// `geometry_msgs/Transform` → isometry (same checks as [`pose_to_isometry`]).
pub fn transform_to_isometry(t: &Transform) -> Result<Isometry3<f64>, PoseError> {
    pose_to_isometry(&Pose {
        position: Point { x: t.translation.x, y: t.translation.y, z: t.translation.z },
        orientation: t.rotation,
    })
}

/// The variances of a pose's six axes, as the diagonal of a covariance in
/// `geometry_msgs/PoseWithCovariance` layout (row-major 6×6: x, y, z, then rotation about the
/// parent frame's x, y, z axes). A variance of 0 means unknown: drivers leave the axes they do
/// not observe at 0. Off-diagonal terms are not kept.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PoseVariance {
    /// x, y, z (m²), then rotation about x, y, z (rad²); 0 where unknown.
    pub diagonal: [f64; 6],
}

/// Why a pose covariance cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CovarianceError {
    /// An entry is NaN or infinite.
    #[error("pose covariance entry {0} is not finite")]
    NonFinite(usize),
    /// A variance (a diagonal entry) is negative.
    #[error("pose covariance variance {axis} is negative ({value})")]
    Negative {
        /// The axis (0–5: x, y, z, rotation about x, y, z).
        axis: usize,
        /// Its value.
        value: f64,
    },
}

impl PoseVariance {
    /// The variances of a `PoseWithCovariance`-layout covariance: `Ok(None)` when every variance
    /// is 0 (no covariance given), an error when an entry is not finite or a variance negative.
    pub fn from_covariance(covariance: &[f64; 36]) -> Result<Option<Self>, CovarianceError> {
        if let Some(i) = covariance.iter().position(|v| !v.is_finite()) {
            return Err(CovarianceError::NonFinite(i));
        }
        let diagonal: [f64; 6] = std::array::from_fn(|axis| covariance[axis * 7]);
        if let Some(axis) = diagonal.iter().position(|&v| v < 0.0) {
            return Err(CovarianceError::Negative { axis, value: diagonal[axis] });
        }
        Ok(diagonal.iter().any(|&v| v > 0.0).then_some(PoseVariance { diagonal }))
    }

    /// The diagonal covariance in `PoseWithCovariance` layout.
    pub fn to_covariance(&self) -> [f64; 36] {
        let mut c = [0.0; 36];
        for (axis, v) in self.diagonal.iter().enumerate() {
            c[axis * 7] = *v;
        }
        c
    }

    /// Linear interpolation of the variances (`s` in [0, 1]); an axis unknown at either end
    /// stays unknown.
    pub fn lerp(&self, other: &PoseVariance, s: f64) -> PoseVariance {
        PoseVariance {
            diagonal: std::array::from_fn(|i| {
                let (a, b) = (self.diagonal[i], other.diagonal[i]);
                if a > 0.0 && b > 0.0 { a + (b - a) * s } else { 0.0 }
            }),
        }
    }

    /// The variance of a frame rigidly attached to this pose's frame at `lever` (its origin
    /// minus this pose's origin, in the parent frame): the rotation's uncertainty moves it by
    /// `δθ × lever` (first order, the rotation axes taken as independent).
    pub fn at_lever(&self, lever: &nalgebra::Vector3<f64>) -> PoseVariance {
        let [vx, vy, vz, rx, ry, rz] = self.diagonal;
        let sq = |v: f64| v * v;
        let add = |base: f64, extra: f64| if base > 0.0 { base + extra } else { 0.0 };
        PoseVariance {
            diagonal: [
                add(vx, ry * sq(lever.z) + rz * sq(lever.y)),
                add(vy, rx * sq(lever.z) + rz * sq(lever.x)),
                add(vz, rx * sq(lever.y) + ry * sq(lever.x)),
                rx,
                ry,
                rz,
            ],
        }
    }

    /// Standard deviations: x, y, z (m), rotation about x, y, z (rad); `None` where unknown.
    pub fn sigmas(&self) -> [Option<f64>; 6] {
        self.diagonal.map(|v| (v > 0.0).then(|| v.sqrt()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_variance_reads_the_diagonal_and_refuses_bad_entries() {
        let mut c = [0.0; 36];
        assert_eq!(PoseVariance::from_covariance(&c), Ok(None), "zeros: no covariance");
        c[0] = 0.04;
        c[14] = 1e-4;
        c[35] = 0.01;
        c[1] = 0.002;
        let v = PoseVariance::from_covariance(&c).unwrap().unwrap();
        assert_eq!(v.diagonal, [0.04, 0.0, 1e-4, 0.0, 0.0, 0.01]);
        let s = v.sigmas();
        assert!((s[0].unwrap() - 0.2).abs() < 1e-12 && s[1].is_none() && (s[5].unwrap() - 0.1).abs() < 1e-12);
        assert_eq!(PoseVariance::from_covariance(&v.to_covariance()), Ok(Some(v)));
        let mut nan = c;
        nan[8] = f64::NAN;
        assert_eq!(PoseVariance::from_covariance(&nan), Err(CovarianceError::NonFinite(8)));
        let mut negative = c;
        negative[21] = -1.0;
        assert_eq!(PoseVariance::from_covariance(&negative), Err(CovarianceError::Negative { axis: 3, value: -1.0 }));
    }

    #[test]
    fn pose_variance_interpolates_and_moves_with_a_lever_arm() {
        let a = PoseVariance { diagonal: [0.01, 0.01, 0.0, 1e-4, 1e-4, 4e-4] };
        let b = PoseVariance { diagonal: [0.03, 0.05, 0.02, 3e-4, 1e-4, 4e-4] };
        let mid = a.lerp(&b, 0.5);
        assert!((mid.diagonal[0] - 0.02).abs() < 1e-15);
        assert!((mid.diagonal[1] - 0.03).abs() < 1e-15);
        assert_eq!(mid.diagonal[2], 0.0, "unknown at one end stays unknown");
        assert!((mid.diagonal[3] - 2e-4).abs() < 1e-15);
        // 1 m ahead along x: a yaw (rotation about z) uncertainty of 0.02 rad moves it sideways by 2 cm
        let moved = a.at_lever(&nalgebra::Vector3::new(1.0, 0.0, 0.0));
        assert!((moved.diagonal[1] - (0.01 + 4e-4)).abs() < 1e-15, "{moved:?}");
        assert_eq!(moved.diagonal[0], 0.01, "no lever along its own axis");
        assert_eq!(moved.diagonal[2], 0.0, "an unknown axis stays unknown");
        assert_eq!(moved.diagonal[3..], a.diagonal[3..]);
    }

    #[test]
    fn round_trip_and_checks() {
        let iso =
            Isometry3::from_parts(Translation3::new(1.0, -2.0, 3.0), UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3));
        let back = pose_to_isometry(&isometry_to_pose(&iso)).unwrap();
        assert!((back.to_homogeneous() - iso.to_homogeneous()).norm() < 1e-12);
        let back = transform_to_isometry(&isometry_to_transform(&iso)).unwrap();
        assert!((back.to_homogeneous() - iso.to_homogeneous()).norm() < 1e-12);
        let mut bad = isometry_to_pose(&iso);
        bad.orientation.w = 5.0;
        assert!(matches!(pose_to_isometry(&bad), Err(PoseError::BadQuaternion(_))));
        bad.position.x = f64::NAN;
        assert_eq!(pose_to_isometry(&bad), Err(PoseError::NonFinite));
        let zero = Pose { orientation: Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 0.0 }, ..Default::default() };
        assert!(pose_to_isometry(&zero).is_err());
    }
}
