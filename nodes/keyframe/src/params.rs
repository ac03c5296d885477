//! The keyframe stage's parameters: the same names in keyframe_node's params file
//! (`launch_scripts/params/keyframe.yaml`) and in the `keyframe:` section of `uwrecon --config`.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

use crate::select::{SelectorConfig, SelectorConfigError};

/// Parameters of keyframe selection from a camera stream and odometry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KeyframeParams {
    /// Largest odometry gap (seconds) an image stamp may be interpolated across, > 0. Default 0.2.
    pub max_odom_gap: f64,
    /// Odometry poses kept, 2–1000000. Default 3000 (60 s of 50 Hz odometry).
    pub odom_buffer: usize,
    /// Images kept while waiting for odometry, camera_info or the camera mount, 1–1000. Default 30.
    pub image_queue: usize,
    /// base_link → camera_optical_frame as `[x, y, z, qx, qy, qz, qw]`, used when /tf_static has
    /// no chain from the odometry child frame to the image frame; empty (default) = /tf_static only.
    pub camera_mount: Vec<f64>,
    /// Frame of the keyframe poses and of the path. Default `odom`.
    pub world_frame: String,
    /// Selection.
    pub selection: SelectorConfig,
}

impl Default for KeyframeParams {
    fn default() -> Self {
        KeyframeParams {
            max_odom_gap: 0.2,
            odom_buffer: 3000,
            image_queue: 30,
            camera_mount: Vec::new(),
            world_frame: "odom".into(),
            selection: SelectorConfig::default(),
        }
    }
}

/// A keyframe parameter out of range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum KeyframeParamsError {
    /// A stage parameter.
    #[error("keyframe parameter {0}")]
    Stage(String),
    /// A selection parameter.
    #[error(transparent)]
    Selection(#[from] SelectorConfigError),
}

impl KeyframeParams {
    /// Largest odometry gap, ns.
    pub fn max_odom_gap_ns(&self) -> u64 {
        (self.max_odom_gap * 1e9) as u64
    }

    /// Checks every parameter; returns the camera mount parameter (`None` when empty).
    pub fn validate(&self) -> Result<Option<Isometry3<f64>>, KeyframeParamsError> {
        let bad = |s: &str| Err(KeyframeParamsError::Stage(s.into()));
        if !(self.max_odom_gap.is_finite() && self.max_odom_gap > 0.0) {
            return bad("max_odom_gap must be > 0");
        }
        if !(2..=1_000_000).contains(&self.odom_buffer) {
            return bad("odom_buffer must be 2..=1000000");
        }
        if !(1..=1000).contains(&self.image_queue) {
            return bad("image_queue must be 1..=1000");
        }
        self.selection.validate()?;
        match self.camera_mount.as_slice() {
            [] => Ok(None),
            [x, y, z, qx, qy, qz, qw] => {
                let q = Quaternion::new(*qw, *qx, *qy, *qz);
                if !(q.norm() > 0.5 && [x, y, z, qx, qy, qz, qw].iter().all(|v| v.is_finite())) {
                    return bad("camera_mount: the quaternion must be non-zero and every value finite");
                }
                Ok(Some(Isometry3::from_parts(Translation3::new(*x, *y, *z), UnitQuaternion::from_quaternion(q))))
            }
            other => Err(KeyframeParamsError::Stage(format!(
                "camera_mount must be [x, y, z, qx, qy, qz, qw] or empty, got {} values",
                other.len()
            ))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mount_parameter_is_checked() {
        let mut p = KeyframeParams::default();
        assert_eq!(p.validate(), Ok(None));
        p.camera_mount = vec![0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        let m = p.validate().unwrap().unwrap();
        assert!((m.translation.vector.x - 0.1).abs() < 1e-12);
        p.camera_mount = vec![0.0; 7];
        assert!(p.validate().is_err());
        p.camera_mount = vec![1.0; 3];
        assert!(p.validate().unwrap_err().to_string().contains("3 values"));
        p.camera_mount.clear();
        p.max_odom_gap = f64::NAN;
        assert!(p.validate().is_err());
    }
}
