//! Restored frames: an input frame with the water taken out, by inverting the image formation
//! with the NeRF's depth at the frame's pose and a water,
//! `J = (I/g − c_med·(1 − exp(−β_b·r)))·exp(β_a·r)`, `r` the distance along each pixel's ray to
//! the surface it sees ([`uw_nerf::composite::Composited::surface_depth`]: the expected ray depth
//! would count a half-transparent seabed's leftover transmittance at `far`, and `exp(β_a·r)`
//! then clamps nearly every pixel). The water ([`RestoreWater`]) is the NeRF's own medium and
//! direction-dependent color, with `g` the frame's exposure relative to the model (fitted to a
//! render through the water; 1 when [`RestoreOptions::exposure`] is off), or one fitted to many
//! frames ([`crate::fit`]) with the frame's gain from that fit. `exp(β_a·r)` amplifies the
//! sensor noise, so the result is then denoised (total variation, a weight proportional to each
//! channel's estimated noise and to `exp(β_a·r)` at each pixel; [`RestoreOptions::denoise`]).
//!
//! This keeps the frame's own detail (a render of the water-free field would be as sharp as the
//! NeRF only). Pixels whose ray meets nothing within the visibility range (`far`) have no
//! object to restore: they become black, as the water-free truth of a synthetic dive has them,
//! and are counted; restored values outside [0, 1] are clamped and counted.

use nalgebra::Isometry3;
use uw_enhance::denoise::{TvDenoiser, noise_sigma};

use crate::WaterError;
use crate::fit::{DepthImage, WaterFit};
use uw_nerf::Intrinsics;
use uw_nerf::MediumView;
use uw_nerf::camera::Camera;
use uw_nerf::composite::Medium;
use uw_nerf::{Rendered, Trainer};

/// Fraction of the frame's resolution of the render through the water that a frame's exposure
/// is fitted to ([`RestoreOptions::exposure`]): one gain needs few pixels.
pub const EXPOSURE_RENDER_SCALE: f64 = 0.25;

/// Largest exposure correction: fitted gains are clamped to `[1/this, this]`.
pub const MAX_EXPOSURE_CORRECTION: f32 = 2.0;

/// How [`Restore::restore`] restores a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RestoreOptions {
    /// Fraction of the frame's resolution the depth is rendered at (interpolated bilinearly to
    /// full size), in (0, 1]. Default 0.5.
    pub depth_scale: f64,
    /// Divide the frame by its exposure relative to the model first: one gain, the least-squares
    /// fit of the frame to a render through the water at its pose (at
    /// [`EXPOSURE_RENDER_SCALE`]), clamped to [`MAX_EXPOSURE_CORRECTION`]. The frame-to-frame
    /// flicker of auto exposure is then not restored with the scene (`exp(β_a·r)` would amplify
    /// it too). Default true.
    pub exposure: bool,
    /// Total-variation denoising of the restored frame ([`uw_enhance::denoise`]) with a weight
    /// of this many times each channel's estimated noise, spread over the pixels in proportion
    /// to `exp(β_a·r)`, which amplified the sensor noise there (most in red, most where the
    /// water is deepest). 0 turns it off; at most 20. Default 2.
    pub denoise: f32,
}

impl Default for RestoreOptions {
    fn default() -> Self {
        RestoreOptions { depth_scale: 0.5, exposure: true, denoise: 2.0 }
    }
}

impl RestoreOptions {
    /// Checks the ranges; the error names the option.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.depth_scale > 0.0 && self.depth_scale <= 1.0) {
            return Err(format!("depth scale {} outside (0, 1]", self.depth_scale));
        }
        if !(0.0..=20.0).contains(&self.denoise) {
            return Err(format!("denoise strength {} outside [0, 20]", self.denoise));
        }
        Ok(())
    }
}

/// Where the water that frames are restored through comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WaterSource {
    /// Fitted to many frames with the NeRF's depth ([`crate::fit`]): one color per surface
    /// point from every view, the exposure gains from equal-range pairs.
    #[default]
    Fit,
    /// The NeRF's own medium and direction-dependent water color, each frame's exposure fitted
    /// to a render through them.
    Model,
}

impl std::str::FromStr for WaterSource {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "fit" => Ok(WaterSource::Fit),
            "model" => Ok(WaterSource::Model),
            _ => Err(format!("water {s:?}: expected fit or model")),
        }
    }
}

impl std::fmt::Display for WaterSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            WaterSource::Fit => "fit",
            WaterSource::Model => "model",
        })
    }
}

/// The water a frame is restored through.
#[derive(Debug, Clone, Copy)]
pub enum RestoreWater<'a> {
    /// The NeRF's own medium and its direction-dependent water color, and the frame's exposure
    /// fitted to a render through them ([`RestoreOptions::exposure`]).
    Model,
    /// A water fitted to many views ([`crate::fit`]) and the frame's exposure gain in it.
    Fitted {
        /// The fit.
        fit: &'a WaterFit,
        /// The frame's gain (e.g. [`WaterFit::gains`] or [`WaterFit::gain_of`]).
        gain: f32,
    },
}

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
    /// Exposure gain the frame was divided by (1 without [`RestoreOptions::exposure`], or when
    /// nothing could be fitted).
    pub exposure_gain: f32,
    /// Estimated noise of each restored channel before denoising ([`noise_sigma`]), in [0, 1]
    /// units.
    pub noise_sigma: [f32; 3],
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

/// The gain `g` that makes `g·render` closest to the rgb8 `frame` (`width`×`height`) in least
/// squares, each render pixel compared with the mean of the frame's pixels it covers; `None`
/// when the render is empty, black or not finite. Not clamped.
pub fn exposure_gain(frame: &[u8], width: usize, height: usize, render: &Rendered) -> Option<f32> {
    let (rw, rh) = (render.width as usize, render.height as usize);
    if rw == 0 || rh == 0 || render.rgb.len() != rw * rh || frame.len() != width * height * 3 {
        return None;
    }
    let (mut cross, mut square) = (0.0f64, 0.0f64);
    for ry in 0..rh {
        let (y0, y1) = (ry * height / rh, ((ry + 1) * height / rh).max(ry * height / rh + 1).min(height));
        for rx in 0..rw {
            let (x0, x1) = (rx * width / rw, ((rx + 1) * width / rw).max(rx * width / rw + 1).min(width));
            let mut mean = [0.0f64; 3];
            for y in y0..y1 {
                for px in frame[(y * width + x0) * 3..(y * width + x1) * 3].chunks_exact(3) {
                    for c in 0..3 {
                        mean[c] += f64::from(px[c]) / 255.0;
                    }
                }
            }
            let count = ((y1 - y0) * (x1 - x0)).max(1) as f64;
            for (c, m) in mean.iter().enumerate() {
                let r = f64::from(render.rgb[ry * rw + rx][c]);
                if r.is_finite() {
                    cross += m / count * r;
                    square += r * r;
                }
            }
        }
    }
    let gain = (cross / square) as f32;
    (square > 1e-9 && gain.is_finite() && gain > 0.0).then_some(gain)
}

/// Per-pixel TV weights for one channel: `mean_weight` times the noise amplification
/// `exp(β_a·r)` at each pixel's distance `ranges` (0: no surface, amplification 1), normalised to
/// a root mean square of 1 over the frame, so that `mean_weight` (the channel's noise times
/// [`RestoreOptions::denoise`]) sets the overall strength and the far pixels, whose noise the
/// water amplified most, get the most smoothing.
fn denoise_weights(ranges: &[f32], attenuation: f32, mean_weight: f32, weights: &mut [f32]) {
    for (wt, r) in weights.iter_mut().zip(ranges) {
        // capped: a wild attenuation or range must not overflow to Inf
        *wt = (attenuation * r).min(30.0).exp();
    }
    let rms = (weights.iter().map(|v| f64::from(*v).powi(2)).sum::<f64>() / weights.len().max(1) as f64).sqrt();
    let scale = if rms > 0.0 && rms.is_finite() { mean_weight / rms as f32 } else { mean_weight };
    for wt in weights.iter_mut() {
        *wt *= scale;
    }
}

/// Restoration on a trained NeRF: its depth at a frame's pose, and the frame with the water
/// inverted through it.
pub trait Restore {
    /// Restores the rgb8 frame `rgb` seen by a camera at `pose` (c2w, odom, optical axes) with
    /// `intrinsics`, as `options` say.
    fn restore(
        &mut self,
        rgb: &[u8],
        pose: &Isometry3<f64>,
        intrinsics: &Intrinsics,
        options: &RestoreOptions,
    ) -> Result<Restored, WaterError>;
    /// [`Restore::restore`] with the depth of `depth`, a render at `pose` of any size (e.g. the
    /// water-free render of the same pose, so that one render gives both);
    /// `options.depth_scale` is checked but not used.
    fn restore_with_depth(
        &mut self,
        rgb: &[u8],
        pose: &Isometry3<f64>,
        intrinsics: &Intrinsics,
        depth: &Rendered,
        options: &RestoreOptions,
    ) -> Result<Restored, WaterError>;
    /// The NeRF's surface depth at `pose`, rendered at `scale` of the resolution of `intrinsics`
    /// (what [`Restore::restore`] and a [`crate::fit`] need).
    fn surface_depth(
        &mut self,
        pose: &Isometry3<f64>,
        intrinsics: &Intrinsics,
        scale: f64,
    ) -> Result<DepthImage, WaterError>;
    /// Restores the rgb8 frame `rgb` at `pose` with the z-depth `depth` (any size) through
    /// `water`; `options.depth_scale` is checked but not used, `options.exposure` only with
    /// [`RestoreWater::Model`].
    fn restore_through(
        &mut self,
        rgb: &[u8],
        pose: &Isometry3<f64>,
        intrinsics: &Intrinsics,
        depth: &DepthImage,
        water: RestoreWater,
        options: &RestoreOptions,
    ) -> Result<Restored, WaterError>;
}

impl Restore for Trainer {
    fn restore(
        &mut self,
        rgb: &[u8],
        pose: &Isometry3<f64>,
        intrinsics: &Intrinsics,
        options: &RestoreOptions,
    ) -> Result<Restored, WaterError> {
        options.validate().map_err(WaterError::BadRequest)?;
        intrinsics.validate().map_err(|e| WaterError::BadRequest(e.to_string()))?;
        let (w, h) = (intrinsics.width as usize, intrinsics.height as usize);
        if rgb.len() != w * h * 3 {
            return Err(WaterError::BadRequest(format!("frame of {} bytes is not {w}x{h} rgb8", rgb.len())));
        }
        let depth = self.surface_depth(pose, intrinsics, options.depth_scale)?;
        self.restore_through(rgb, pose, intrinsics, &depth, RestoreWater::Model, options)
    }

    fn restore_with_depth(
        &mut self,
        rgb: &[u8],
        pose: &Isometry3<f64>,
        intrinsics: &Intrinsics,
        depth: &Rendered,
        options: &RestoreOptions,
    ) -> Result<Restored, WaterError> {
        self.restore_through(rgb, pose, intrinsics, &DepthImage::of(depth), RestoreWater::Model, options)
    }

    fn surface_depth(
        &mut self,
        pose: &Isometry3<f64>,
        intrinsics: &Intrinsics,
        scale: f64,
    ) -> Result<DepthImage, WaterError> {
        let r = self.render_scaled(pose, intrinsics, scale, MediumView::WaterFree)?;
        Ok(DepthImage { width: r.width, height: r.height, z: r.depth })
    }

    fn restore_through(
        &mut self,
        rgb: &[u8],
        pose: &Isometry3<f64>,
        intrinsics: &Intrinsics,
        depth: &DepthImage,
        water: RestoreWater,
        options: &RestoreOptions,
    ) -> Result<Restored, WaterError> {
        options.validate().map_err(WaterError::BadRequest)?;
        intrinsics.validate().map_err(|e| WaterError::BadRequest(e.to_string()))?;
        let (w, h) = (intrinsics.width as usize, intrinsics.height as usize);
        if rgb.len() != w * h * 3 {
            return Err(WaterError::BadRequest(format!("frame of {} bytes is not {w}x{h} rgb8", rgb.len())));
        }
        depth.validate().map_err(|e| WaterError::BadRequest(format!("depth: {e}")))?;
        let nerf_water = self.fitted_water();
        let (gain, medium) = match water {
            RestoreWater::Model if options.exposure => {
                let through = self.render_scaled(pose, intrinsics, EXPOSURE_RENDER_SCALE, MediumView::WithWater)?;
                let gain = match exposure_gain(rgb, w, h, &through) {
                    Some(g) => g.clamp(1.0 / MAX_EXPOSURE_CORRECTION, MAX_EXPOSURE_CORRECTION),
                    None => {
                        log::debug!("restore: no exposure to fit (a black or empty render); gain 1");
                        1.0
                    }
                };
                (gain, nerf_water.medium)
            }
            RestoreWater::Model => (1.0, nerf_water.medium),
            RestoreWater::Fitted { fit, gain } => {
                if !(gain.is_finite() && gain > 0.0) {
                    return Err(WaterError::BadRequest(format!("exposure gain {gain} is not positive")));
                }
                (gain, fit.medium)
            }
        };
        let water_color = |dir: &[f32; 3]| match water {
            RestoreWater::Model => nerf_water.color(dir),
            RestoreWater::Fitted { fit, .. } => fit.water,
        };
        let origin = self.origin().ok_or(WaterError::Nerf(uw_nerf::NerfError::NoKeyframes))?;
        let camera = Camera::from_pose(pose, &origin);
        let far = self.config().march.far_m as f32;
        let fwd = camera.forward();
        // restored channels as planes, for the noise estimate and the denoising
        let mut planes = [vec![0.0f32; w * h], vec![0.0f32; w * h], vec![0.0f32; w * h]];
        // distance to the surface per pixel (0 where there is none), for the denoising weights
        let mut ranges = vec![0.0f32; w * h];
        let (mut no_surface, mut clamped) = (0usize, 0usize);
        for v in 0..h {
            for u in 0..w {
                let dir = camera.pixel_dir(intrinsics, u as f32 + 0.5, v as f32 + 0.5);
                let cos = (dir[0] * fwd[0] + dir[1] * fwd[1] + dir[2] * fwd[2]).max(1e-3);
                let range = depth.at(u, v, w, h, far).map_or(f32::INFINITY, |z| z / cos);
                if !(range.is_finite() && range < 0.999 * far) {
                    no_surface += 1;
                    continue; // stays black
                }
                let observed: [f32; 3] = std::array::from_fn(|c| rgb[(v * w + u) * 3 + c] as f32 / 255.0 / gain);
                let (j, was_clamped) = restore_pixel(&observed, &water_color(&dir), &medium, range);
                for (plane, value) in planes.iter_mut().zip(j) {
                    plane[v * w + u] = value;
                }
                ranges[v * w + u] = range;
                clamped += was_clamped as usize;
            }
        }
        let sigma = [0, 1, 2].map(|c| noise_sigma(&planes[c], w, h));
        if options.denoise > 0.0 {
            let mut tv = TvDenoiser::new();
            let (mut smooth, mut weights) = (vec![0.0f32; w * h], vec![0.0f32; w * h]);
            for (c, (plane, s)) in planes.iter_mut().zip(sigma).enumerate() {
                denoise_weights(&ranges, medium.attenuation[c], options.denoise * s, &mut weights);
                tv.denoise_weighted(plane, w, h, &weights, &mut smooth);
                std::mem::swap(plane, &mut smooth);
            }
        }
        let mut out = Restored {
            width: intrinsics.width,
            height: intrinsics.height,
            rgb: vec![0; w * h * 3],
            no_surface,
            clamped,
            exposure_gain: gain,
            noise_sigma: sigma,
        };
        for (i, px) in out.rgb.chunks_exact_mut(3).enumerate() {
            for c in 0..3 {
                px[c] = (planes[c][i].clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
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

    fn render(width: u32, height: u32, rgb: impl Fn(usize) -> [f32; 3]) -> Rendered {
        let n = (width * height) as usize;
        let camera = Intrinsics::from_matrix(width, height, &[50.0, 0.0, 16.0, 0.0, 50.0, 12.0, 0.0, 0.0, 1.0]);
        let (rgb, depth) = ((0..n).map(rgb).collect(), vec![1.0; n]);
        Rendered { width, height, rgb, depth, samples: 0, camera, pose: Isometry3::identity() }
    }

    /// A frame `gain` times brighter than the model's render (block by block) gives `gain`,
    /// whatever the render's size.
    #[test]
    fn exposure_gain_fits_one_gain_over_blocks() {
        let (w, h) = (12usize, 9usize);
        let base = |x: usize, y: usize| [0.1 + 0.05 * (x / 4) as f32, 0.2 + 0.04 * (y / 3) as f32, 0.3];
        for gain in [0.8f32, 1.0, 1.25] {
            let frame: Vec<u8> =
                (0..w * h).flat_map(|i| base(i % w, i / w).map(|v| (v * gain * 255.0).round() as u8)).collect();
            let model = render(3, 3, |i| base(4 * (i % 3), 3 * (i / 3)));
            let fitted = exposure_gain(&frame, w, h, &model).unwrap();
            assert!((fitted - gain).abs() < 0.01, "gain {gain}: fitted {fitted}");
        }
        // a render larger than the frame still pairs every render pixel with a frame pixel
        let frame = vec![100u8; 2 * 2 * 3];
        let fitted = exposure_gain(&frame, 2, 2, &render(5, 3, |_| [0.5; 3])).unwrap();
        assert!((fitted - 100.0 / 255.0 / 0.5).abs() < 1e-4, "{fitted}");
        // nothing to fit: a black, empty or NaN render, a frame of the wrong size
        let frame = vec![50u8; w * h * 3];
        assert_eq!(exposure_gain(&frame, w, h, &render(3, 3, |_| [0.0; 3])), None);
        assert_eq!(exposure_gain(&frame, w, h, &render(0, 0, |_| [0.5; 3])), None);
        assert_eq!(exposure_gain(&frame, w, h, &render(3, 3, |_| [f32::NAN; 3])), None);
        assert_eq!(exposure_gain(&frame[3..], w, h, &render(3, 3, |_| [0.5; 3])), None);
    }

    #[test]
    fn denoise_weights_follow_the_amplification_at_the_requested_strength() {
        let ranges = [0.0f32, 1.0, 2.0, 4.0];
        let mut weights = [0.0f32; 4];
        denoise_weights(&ranges, 0.5, 0.03, &mut weights);
        for k in 1..4 {
            let expected = (0.5 * (ranges[k] - ranges[k - 1])).exp();
            assert!((weights[k] / weights[k - 1] - expected).abs() < 1e-4, "{weights:?}");
        }
        let rms = (weights.iter().map(|v| v * v).sum::<f32>() / 4.0).sqrt();
        assert!((rms - 0.03).abs() < 1e-6, "{rms}");
        // clear water: the same weight everywhere; absurd water: finite weights
        denoise_weights(&ranges, 0.0, 0.03, &mut weights);
        assert!(weights.iter().all(|w| (w - 0.03).abs() < 1e-7), "{weights:?}");
        denoise_weights(&[1e30, 0.0], 1e3, 0.03, &mut weights[..2]);
        assert!(weights[..2].iter().all(|w| w.is_finite() && *w >= 0.0), "{weights:?}");
    }

    #[test]
    fn restore_options_check_their_ranges() {
        assert!(RestoreOptions::default().validate().is_ok());
        for bad in [
            RestoreOptions { depth_scale: 0.0, ..Default::default() },
            RestoreOptions { depth_scale: 1.5, ..Default::default() },
            RestoreOptions { depth_scale: f64::NAN, ..Default::default() },
            RestoreOptions { denoise: -1.0, ..Default::default() },
            RestoreOptions { denoise: 21.0, ..Default::default() },
            RestoreOptions { denoise: f32::NAN, ..Default::default() },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
    }
}
