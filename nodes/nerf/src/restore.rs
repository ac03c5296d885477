//! Restored frames: an input frame with the water taken out, by inverting the image formation
//! with the NeRF's depth at the frame's pose and the fitted medium,
//! `J = (I − c_med·(1 − exp(−β_b·r)))·exp(β_a·r)`, `r` the distance along each pixel's ray to
//! the surface it sees ([`crate::composite::Composited::surface_depth`]: the expected ray depth
//! would count a half-transparent seabed's leftover transmittance at `far`, and `exp(β_a·r)`
//! then clamps nearly every pixel).
//!
//! This keeps the frame's own detail (a render of the water-free field would be as sharp as the
//! NeRF only). Pixels whose ray meets nothing within the visibility range (`far`) have no
//! object to restore: they become black, as the water-free truth of a synthetic dive has them,
//! and are counted; restored values outside [0, 1] are clamped and counted.

use nalgebra::Isometry3;

use crate::NerfError;
use crate::backend::MediumView;
use crate::camera::{Camera, Intrinsics};
use crate::composite::Medium;
use crate::trainer::{Rendered, Trainer};

/// A restored frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Restored {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// RGB8, row-major.
    pub rgb: Vec<u8>,
    /// Pixels with no surface within `far` (black).
    pub no_surface: usize,
    /// Pixels with a channel clamped to [0, 1].
    pub clamped: usize,
}

/// The water-free color of an observed color `i` (in [0, 1]) at distance `range` through
/// `medium` with the water color `water`, clamped to [0, 1]; the flag says whether it was.
pub fn restore_pixel(i: &[f32; 3], water: &[f32; 3], medium: &Medium<f32>, range: f32) -> ([f32; 3], bool) {
    let mut clamped = false;
    let j = std::array::from_fn(|c| {
        let veil = water[c] * (1.0 - (-medium.backscatter[c] * range).exp());
        let j = (i[c] - veil) * (medium.attenuation[c] * range).exp();
        clamped |= !(0.0..=1.0).contains(&j);
        if j > 0.0 { j.min(1.0) } else { 0.0 } // NaN-free: NaN compares false and gives 0
    });
    (j, clamped)
}

impl Trainer {
    /// Restores the rgb8 frame `rgb` seen by a camera at `pose` (c2w, odom, optical axes) with
    /// `intrinsics`; the depth is rendered at `depth_scale` times the resolution, in (0, 1], and
    /// interpolated bilinearly.
    pub fn restore(
        &mut self,
        rgb: &[u8],
        pose: &Isometry3<f64>,
        intrinsics: &Intrinsics,
        depth_scale: f64,
    ) -> Result<Restored, NerfError> {
        intrinsics.validate().map_err(NerfError::BadRequest)?;
        let (w, h) = (intrinsics.width as usize, intrinsics.height as usize);
        if rgb.len() != w * h * 3 {
            return Err(NerfError::BadRequest(format!("frame of {} bytes is not {w}x{h} rgb8", rgb.len())));
        }
        let depth = self.render_scaled(pose, intrinsics, depth_scale, MediumView::WaterFree)?;
        self.restore_with_depth(rgb, pose, intrinsics, &depth)
    }

    /// [`Trainer::restore`] with the depth of `depth`, a render at `pose` of any size (e.g. the
    /// water-free render of the same pose, so that one render gives both).
    pub fn restore_with_depth(
        &self,
        rgb: &[u8],
        pose: &Isometry3<f64>,
        intrinsics: &Intrinsics,
        depth: &Rendered,
    ) -> Result<Restored, NerfError> {
        intrinsics.validate().map_err(NerfError::BadRequest)?;
        let (w, h) = (intrinsics.width as usize, intrinsics.height as usize);
        if rgb.len() != w * h * 3 {
            return Err(NerfError::BadRequest(format!("frame of {} bytes is not {w}x{h} rgb8", rgb.len())));
        }
        if depth.width == 0 || depth.height == 0 || depth.depth.len() != (depth.width * depth.height) as usize {
            return Err(NerfError::BadRequest("empty or inconsistent depth render".into()));
        }
        let origin = self.origin().ok_or(NerfError::NoKeyframes)?;
        let camera = Camera::from_pose(pose, &origin);
        let fitted = self.fitted_water();
        let far = self.config.march.far_m as f32;
        let fwd = camera.forward();
        let (dw, dh) = (depth.width as usize, depth.height as usize);
        let mut out = Restored {
            width: intrinsics.width,
            height: intrinsics.height,
            rgb: vec![0; w * h * 3],
            no_surface: 0,
            clamped: 0,
        };
        for v in 0..h {
            // the depth image's pixel centres, in its own pixel units
            let fy = (((v as f32 + 0.5) * dh as f32 / h as f32) - 0.5).clamp(0.0, (dh - 1) as f32);
            let (y0, ty) = (fy as usize, fy.fract());
            let y1 = (y0 + 1).min(dh - 1);
            for u in 0..w {
                let fx = (((u as f32 + 0.5) * dw as f32 / w as f32) - 0.5).clamp(0.0, (dw - 1) as f32);
                let (x0, tx) = (fx as usize, fx.fract());
                let x1 = (x0 + 1).min(dw - 1);
                let d = |x: usize, y: usize| depth.depth[y * dw + x];
                let taps = [d(x0, y0), d(x1, y0), d(x0, y1), d(x1, y1)];
                let z = if taps.iter().all(|&z| z < far) {
                    let top = taps[0] + tx * (taps[1] - taps[0]);
                    let bottom = taps[2] + tx * (taps[3] - taps[2]);
                    top + ty * (bottom - top)
                } else {
                    // beside a pixel without a surface (`far`): the nearest tap, not a blend
                    // of a surface with the visibility limit
                    taps[(tx >= 0.5) as usize + 2 * (ty >= 0.5) as usize]
                };
                let dir = camera.pixel_dir(intrinsics, u as f32 + 0.5, v as f32 + 0.5);
                let cos = (dir[0] * fwd[0] + dir[1] * fwd[1] + dir[2] * fwd[2]).max(1e-3);
                let range = z / cos;
                let px = &mut out.rgb[(v * w + u) * 3..][..3];
                if !(range.is_finite() && range < 0.999 * far) {
                    out.no_surface += 1;
                    continue; // stays black
                }
                let water = fitted.color(&dir);
                let observed: [f32; 3] = std::array::from_fn(|c| rgb[(v * w + u) * 3 + c] as f32 / 255.0);
                let (j, clamped) = restore_pixel(&observed, &water, &fitted.medium, range);
                for c in 0..3 {
                    px[c] = (j[c] * 255.0 + 0.5) as u8;
                }
                out.clamped += clamped as usize;
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The synthetic dives' image formation, undone.
    #[test]
    fn restore_pixel_inverts_the_image_formation() {
        let medium = Medium { attenuation: [0.45, 0.11, 0.09], backscatter: [0.4, 0.18, 0.15] };
        let (water, j) = ([0.07, 0.3, 0.38], [0.8f32, 0.5, 0.2]);
        for range in [0.0f32, 0.5, 2.0, 6.0] {
            let i: [f32; 3] = std::array::from_fn(|c| {
                j[c] * (-medium.attenuation[c] * range).exp()
                    + water[c] * (1.0 - (-medium.backscatter[c] * range).exp())
            });
            let (back, clamped) = restore_pixel(&i, &water, &medium, range);
            assert!(!clamped);
            for c in 0..3 {
                assert!((back[c] - j[c]).abs() < 1e-4, "range {range}: {back:?} vs {j:?}");
            }
        }
        // pure water far away restores to black (clamped), never NaN or Inf
        let (back, clamped) = restore_pixel(&water, &water, &medium, 1e30);
        assert!(back.iter().all(|v| v.is_finite() && (0.0..=1.0).contains(v)) && clamped);
        let (back, _) = restore_pixel(&[f32::NAN; 3], &water, &medium, 1.0);
        assert_eq!(back, [0.0; 3]);
        // clear water: unchanged
        let (back, clamped) = restore_pixel(&j, &water, &Medium::clear(), 3.0);
        assert_eq!((back, clamped), (j, false));
    }
}
