//! nerfstudio datasets: `transforms.json` (camera-to-world in OpenGL axes — x right, y up,
//! looking down −z — with the intrinsics at the top level or per frame) and the images it
//! names. Poses are in the odom frame.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion, Vector4};
use serde::{Deserialize, Serialize};

use crate::camera::Intrinsics;
use crate::error::NerfError;

/// Largest `transforms.json` read (bytes).
const MAX_TRANSFORMS_BYTES: u64 = 256 << 20;

/// Intrinsics fields as nerfstudio names them (top level or per frame).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CameraFields {
    /// Focal length x, pixels.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fl_x: Option<f64>,
    /// Focal length y, pixels.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fl_y: Option<f64>,
    /// Principal point x.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cx: Option<f64>,
    /// Principal point y.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cy: Option<f64>,
    /// Width.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub w: Option<u32>,
    /// Height.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub h: Option<u32>,
    /// Horizontal field of view, radians (instant-ngp datasets), used when `fl_x` is missing.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub camera_angle_x: Option<f64>,
}

/// One frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameEntry {
    /// Image path relative to the dataset folder.
    pub file_path: String,
    /// Camera-to-world, OpenGL camera axes, row-major.
    pub transform_matrix: [[f64; 4]; 4],
    /// Per-frame intrinsics (override the top level).
    #[serde(flatten)]
    pub camera: CameraFields,
    /// Other fields, kept as they are.
    #[serde(flatten)]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

/// A `transforms.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Transforms {
    /// Top-level intrinsics.
    #[serde(flatten)]
    pub camera: CameraFields,
    /// Frames.
    pub frames: Vec<FrameEntry>,
    /// Other fields (camera_model, distortion, …), kept as they are.
    #[serde(flatten)]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

/// optical (x right, y down, z forward) → OpenGL (x right, y up, z backward), row-major.
pub fn opengl_from_optical(c2w: &Isometry3<f64>) -> [[f64; 4]; 4] {
    let m = c2w.to_homogeneous() * Matrix4::from_diagonal(&Vector4::new(1.0, -1.0, -1.0, 1.0));
    std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))
}

/// OpenGL camera-to-world (row-major) → optical pose; errs unless the rotation is proper.
pub fn optical_from_opengl(m: &[[f64; 4]; 4]) -> Result<Isometry3<f64>, String> {
    if !m.iter().flatten().all(|v| v.is_finite()) {
        return Err("transform_matrix has non-finite values".into());
    }
    let r = Matrix3::from_fn(|i, j| m[i][j]) * Matrix3::from_diagonal(&nalgebra::Vector3::new(1.0, -1.0, -1.0));
    let err = (r.transpose() * r - Matrix3::identity()).abs().max();
    if err > 1e-3 || (r.determinant() - 1.0).abs() > 1e-3 {
        return Err(format!("transform_matrix rotation is not a proper rotation (orthonormality error {err:.2e})"));
    }
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Ok(Isometry3::from_parts(Translation3::new(m[0][3], m[1][3], m[2][3]), rot))
}

impl Transforms {
    /// Reads and parses a `transforms.json`.
    pub fn read(path: &Path) -> Result<Self, NerfError> {
        let size = std::fs::metadata(path).map_err(|e| NerfError::Io(path.into(), e))?.len();
        if size > MAX_TRANSFORMS_BYTES {
            return Err(NerfError::Dataset(format!(
                "{}: {size} bytes is too large for a transforms.json",
                path.display()
            )));
        }
        let text = std::fs::read(path).map_err(|e| NerfError::Io(path.into(), e))?;
        Self::parse(&text).map_err(|e| NerfError::Dataset(format!("{}: {e}", path.display())))
    }

    /// Parses JSON text.
    pub fn parse(text: &[u8]) -> Result<Self, NerfError> {
        serde_json::from_slice(text).map_err(|e| NerfError::Dataset(e.to_string()))
    }

    /// Intrinsics and optical camera-to-world pose of frame `i`.
    pub fn frame_camera(&self, i: usize) -> Result<(Intrinsics, Isometry3<f64>), NerfError> {
        self.frame_camera_checked(i).map_err(NerfError::Dataset)
    }

    fn frame_camera_checked(&self, i: usize) -> Result<(Intrinsics, Isometry3<f64>), String> {
        let f = self.frames.get(i).ok_or_else(|| format!("no frame {i}"))?;
        let pick = |a: Option<f64>, b: Option<f64>| a.or(b);
        let (top, own) = (&self.camera, &f.camera);
        let w = own.w.or(top.w).ok_or_else(|| format!("frame {}: no image width `w`", f.file_path))?;
        let h = own.h.or(top.h).ok_or_else(|| format!("frame {}: no image height `h`", f.file_path))?;
        let fl_x = match pick(own.fl_x, top.fl_x) {
            Some(v) => v,
            None => {
                let a = pick(own.camera_angle_x, top.camera_angle_x)
                    .ok_or_else(|| format!("frame {}: neither fl_x nor camera_angle_x", f.file_path))?;
                0.5 * w as f64 / (0.5 * a).tan()
            }
        };
        let fl_y = pick(own.fl_y, top.fl_y).unwrap_or(fl_x);
        let intr = Intrinsics {
            width: w,
            height: h,
            fx: fl_x,
            fy: fl_y,
            cx: pick(own.cx, top.cx).unwrap_or(w as f64 / 2.0),
            cy: pick(own.cy, top.cy).unwrap_or(h as f64 / 2.0),
        };
        intr.validate().map_err(|e| format!("frame {}: {e}", f.file_path))?;
        let pose = optical_from_opengl(&f.transform_matrix).map_err(|e| format!("frame {}: {e}", f.file_path))?;
        Ok((intr, pose))
    }
}

/// A frame of a dataset, loaded.
#[derive(Debug, Clone)]
pub struct DatasetFrame {
    /// `file_path` as written.
    pub file_path: String,
    /// Intrinsics.
    pub intrinsics: Intrinsics,
    /// Optical camera-to-world pose.
    pub pose: Isometry3<f64>,
    /// Pixels.
    pub image: image::RgbImage,
}

/// The image file of `file_path` relative to `dir` (a missing extension means `.png`).
pub fn resolve_image(dir: &Path, file_path: &str) -> PathBuf {
    let p = dir.join(file_path);
    if p.extension().is_none() && !p.exists() { p.with_extension("png") } else { p }
}

/// Loads every frame of `DIR/transforms.json` with its image.
pub fn load_dataset(dir: &Path) -> Result<(Transforms, Vec<DatasetFrame>), NerfError> {
    let t = Transforms::read(&dir.join("transforms.json"))?;
    let mut frames = Vec::with_capacity(t.frames.len().min(100_000));
    for (i, f) in t.frames.iter().enumerate() {
        let (intrinsics, pose) = t.frame_camera(i)?;
        let path = resolve_image(dir, &f.file_path);
        let img = image::open(&path).map_err(|e| NerfError::Dataset(format!("{}: {e}", path.display())))?.to_rgb8();
        if img.width() != intrinsics.width || img.height() != intrinsics.height {
            return Err(NerfError::Dataset(format!(
                "{}: image is {}x{}, transforms.json says {}x{}",
                path.display(),
                img.width(),
                img.height(),
                intrinsics.width,
                intrinsics.height
            )));
        }
        frames.push(DatasetFrame { file_path: f.file_path.clone(), intrinsics, pose, image: img });
    }
    Ok((t, frames))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn opengl_round_trip() {
        let pose =
            Isometry3::from_parts(Translation3::new(1.0, -2.0, 0.5), UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1));
        let back = optical_from_opengl(&opengl_from_optical(&pose)).unwrap();
        assert!((back.to_homogeneous() - pose.to_homogeneous()).abs().max() < 1e-12);
        let mut bad = opengl_from_optical(&pose);
        bad[0][0] *= 2.0;
        assert!(optical_from_opengl(&bad).is_err());
        bad[0][0] = f64::NAN;
        assert!(optical_from_opengl(&bad).is_err());
    }

    #[test]
    fn intrinsics_from_top_level_per_frame_or_angle() {
        let t = Transforms::parse(
            br#"{"fl_x": 100, "w": 64, "h": 48, "frames": [
                {"file_path": "a.png", "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]},
                {"file_path": "b", "fl_x": 50, "cx": 10, "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]], "note": 1}
            ], "camera_model": "OPENCV"}"#,
        )
        .unwrap();
        let (a, _) = t.frame_camera(0).unwrap();
        assert_eq!((a.fx, a.fy, a.cx, a.cy), (100.0, 100.0, 32.0, 24.0));
        let (b, _) = t.frame_camera(1).unwrap();
        assert_eq!((b.fx, b.cx), (50.0, 10.0));
        assert!(t.frames[1].extra.contains_key("note") && t.extra.contains_key("camera_model"));
        let t = Transforms::parse(
            br#"{"camera_angle_x": 1.5707963267948966, "w": 64, "h": 48, "frames": [
                {"file_path": "a.png", "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}]}"#,
        )
        .unwrap();
        assert!((t.frame_camera(0).unwrap().0.fx - 32.0).abs() < 1e-9);
        let t = Transforms::parse(
            br#"{"frames": [{"file_path": "a", "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}]}"#,
        )
        .unwrap();
        assert!(t.frame_camera(0).unwrap_err().to_string().contains("width"));
    }
}
