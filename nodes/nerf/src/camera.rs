//! Pinhole cameras in the optical convention (x right, y down, z forward), posed camera-to-world
//! in the odom frame.

use nalgebra::{Isometry3, Vector3};

pub use uw_msgs::camera::{Intrinsics, IntrinsicsError, MAX_SIDE};

/// A camera relative to the model origin, in f32 for ray generation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Centre, metres from the model origin.
    pub origin: [f32; 3],
    /// Camera-to-world rotation, row-major.
    pub rot: [[f32; 3]; 3],
}

/// A pose that cannot place a camera.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct PoseError(String);

/// Checks that a pose is finite and its rotation proper.
pub fn validate_pose(pose: &Isometry3<f64>) -> Result<(), PoseError> {
    let m = pose.to_homogeneous();
    if !m.iter().all(|v| v.is_finite()) {
        return Err(PoseError("pose has non-finite values".into()));
    }
    let q = pose.rotation.quaternion();
    if (q.norm() - 1.0).abs() > 1e-3 {
        return Err(PoseError(format!("pose rotation is not a unit quaternion (norm {})", q.norm())));
    }
    Ok(())
}

impl Camera {
    /// The camera of a c2w optical `pose`, relative to `origin`.
    pub fn from_pose(pose: &Isometry3<f64>, origin: &Vector3<f64>) -> Self {
        let r = pose.rotation.to_rotation_matrix();
        let t = pose.translation.vector - origin;
        Camera {
            origin: [t.x as f32, t.y as f32, t.z as f32],
            rot: std::array::from_fn(|i| std::array::from_fn(|j| r[(i, j)] as f32)),
        }
    }
    /// Unit world direction through the image point (u, v) (pixel corners at integers).
    #[inline]
    pub fn pixel_dir(&self, intr: &Intrinsics, u: f32, v: f32) -> [f32; 3] {
        let c = [(u - intr.cx as f32) / intr.fx as f32, (v - intr.cy as f32) / intr.fy as f32, 1.0];
        let mut d = [0f32; 3];
        for (i, di) in d.iter_mut().enumerate() {
            *di = self.rot[i][0] * c[0] + self.rot[i][1] * c[1] + self.rot[i][2] * c[2];
        }
        let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        [d[0] / n, d[1] / n, d[2] / n]
    }
    /// The optical axis in the world.
    pub fn forward(&self) -> [f32; 3] {
        [self.rot[0][2], self.rot[1][2], self.rot[2][2]]
    }
    /// Whether a ball of radius `r` around `p` can be in view between `near` and `far`.
    pub fn sees(&self, intr: &Intrinsics, p: &[f32; 3], r: f32, near: f32, far: f32) -> bool {
        let d = [p[0] - self.origin[0], p[1] - self.origin[1], p[2] - self.origin[2]];
        // world → camera: Rᵀ·d
        let x = self.rot[0][0] * d[0] + self.rot[1][0] * d[1] + self.rot[2][0] * d[2];
        let y = self.rot[0][1] * d[0] + self.rot[1][1] * d[1] + self.rot[2][1] * d[2];
        let z = self.rot[0][2] * d[0] + self.rot[1][2] * d[1] + self.rot[2][2] * d[2];
        let dist = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        if z < -r || dist - r > far || dist + r < near {
            return false;
        }
        let zc = z.max(1e-3);
        // pixel margin of the ball at its depth
        let (mx, my) = (r * intr.fx as f32 / zc, r * intr.fy as f32 / zc);
        let u = x / zc * intr.fx as f32 + intr.cx as f32;
        let v = y / zc * intr.fy as f32 + intr.cy as f32;
        if z <= r {
            return true; // the ball straddles the image plane
        }
        u >= -mx && u <= intr.width as f32 + mx && v >= -my && v <= intr.height as f32 + my
    }
}
