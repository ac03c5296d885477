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

#[cfg(test)]
mod tests {
    use super::*;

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
