//! Pinhole camera intrinsics, as `sensor_msgs/CameraInfo` carries them: the one place they are
//! read from a message.

use serde::{Deserialize, Serialize};

use crate::CameraInfo;

/// Largest image side accepted (memory of a render is bounded by it).
pub const MAX_SIDE: u32 = 16384;

/// Intrinsics that cannot describe a camera.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct IntrinsicsError(String);

/// Pinhole intrinsics of an image of `width × height` pixels (optical axes: x right, y down,
/// z forward).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Focal length x, pixels.
    pub fx: f64,
    /// Focal length y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
}

impl Intrinsics {
    /// From a row-major 3×3 camera matrix `k` (CameraInfo's `k`) and the image size; call
    /// [`Intrinsics::validate`] before use.
    pub fn from_matrix(width: u32, height: u32, k: &[f64; 9]) -> Self {
        Intrinsics { width, height, fx: k[0], fy: k[4], cx: k[2], cy: k[5] }
    }

    /// The validated intrinsics of a CameraInfo message.
    pub fn from_camera_info(info: &CameraInfo) -> Result<Self, IntrinsicsError> {
        let intrinsics = Intrinsics::from_matrix(info.width, info.height, &info.k);
        intrinsics.validate()?;
        Ok(intrinsics)
    }

    /// Checks sizes and finiteness.
    pub fn validate(&self) -> Result<(), IntrinsicsError> {
        if self.width == 0 || self.height == 0 || self.width > MAX_SIDE || self.height > MAX_SIDE {
            return Err(IntrinsicsError(format!("image size {}x{} outside 1..={MAX_SIDE}", self.width, self.height)));
        }
        let ok = |v: f64| v.is_finite();
        if !(ok(self.fx) && ok(self.fy) && self.fx > 0.0 && self.fy > 0.0 && ok(self.cx) && ok(self.cy)) {
            return Err(IntrinsicsError(format!(
                "intrinsics fx {} fy {} cx {} cy {}: focal lengths must be finite and > 0, centre finite",
                self.fx, self.fy, self.cx, self.cy
            )));
        }
        Ok(())
    }

    /// The same camera at `scale` times the resolution (at least 1×1).
    pub fn scaled(&self, scale: f64) -> Intrinsics {
        let w = ((self.width as f64 * scale).round() as u32).max(1);
        let h = ((self.height as f64 * scale).round() as u32).max(1);
        let (sx, sy) = (w as f64 / self.width as f64, h as f64 / self.height as f64);
        Intrinsics { width: w, height: h, fx: self.fx * sx, fy: self.fy * sy, cx: self.cx * sx, cy: self.cy * sy }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn from_camera_info_checks_what_it_reads() {
        let mut info = CameraInfo { width: 64, height: 48, ..Default::default() };
        info.k = [50.0, 0.0, 32.0, 0.0, 51.0, 24.0, 0.0, 0.0, 1.0];
        let i = Intrinsics::from_camera_info(&info).unwrap();
        assert_eq!((i.fx, i.fy, i.cx, i.cy, i.width), (50.0, 51.0, 32.0, 24.0, 64));
        info.k[0] = f64::NAN;
        assert!(Intrinsics::from_camera_info(&info).unwrap_err().to_string().contains("focal"));
        info.k[0] = 50.0;
        info.width = MAX_SIDE + 1;
        assert!(Intrinsics::from_camera_info(&info).unwrap_err().to_string().contains("image size"));
        let half = Intrinsics::from_matrix(64, 48, &info.k).scaled(0.5);
        assert_eq!((half.width, half.height, half.fx, half.cx), (32, 24, 25.0, 16.0));
    }
}
