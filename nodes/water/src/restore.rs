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
//! and are counted; restored values outside [0, 1] are clamped and counted. Each pixel gets a
//! confidence, the least over its channels of three: the gain `exp(β_a·r)` within
//! [`RestoreOptions::max_gain`], the range within what a fit saw, and the direct signal's share
//! of the observed light ([`MIN_DIRECT_SHARE`]); it is blended towards the observed frame by it.

use nalgebra::Isometry3;
use uw_enhance::denoise::{TvDenoiser, noise_sigma};

use crate::WaterError;
use crate::fit::{DepthImage, FitView, WaterFit, WaterFitOptions};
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
    /// Largest gain `exp(β_d·r)` a channel is restored with, in [1, 1000]. Beyond it the
    /// restoration amplifies the noise and the water's error more than it recovers: a pixel's
    /// confidence falls from 1 at this gain to 0 at twice it (the least of its channels), and the
    /// pixel is blended towards the observed frame by as much. Default 8.
    pub max_gain: f32,
}

impl Default for RestoreOptions {
    fn default() -> Self {
        RestoreOptions { depth_scale: 0.5, exposure: true, denoise: 2.0, max_gain: DEFAULT_MAX_GAIN }
    }
}

/// Default [`RestoreOptions::max_gain`].
pub const DEFAULT_MAX_GAIN: f32 = 8.0;

/// How far beyond the farthest range a fit has seen ([`WaterFit::ranges_seen`]) a channel whose
/// veiling light ended at its bound keeps any confidence: from 1 at that range to 0 at this
/// many times it.
pub const EXTRAPOLATION_LIMIT: f32 = 1.5;

impl RestoreOptions {
    /// Checks the ranges; the error names the option.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.depth_scale > 0.0 && self.depth_scale <= 1.0) {
            return Err(format!("depth scale {} outside (0, 1]", self.depth_scale));
        }
        if !(0.0..=20.0).contains(&self.denoise) {
            return Err(format!("denoise strength {} outside [0, 20]", self.denoise));
        }
        if !(1.0..=1000.0).contains(&self.max_gain) {
            return Err(format!("max gain {} outside [1, 1000]", self.max_gain));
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
    /// How much of the restoration each pixel took, row-major, 0–255: 255 fully restored, 0
    /// the observed frame (or black where no surface is in range), in between a blend
    /// ([`RestoreOptions::max_gain`], [`EXTRAPOLATION_LIMIT`]).
    pub confidence: Vec<u8>,
    /// Mean confidence of each channel over the pixels with a surface, in [0, 1] (0 when there
    /// are none); the pixels' confidence is the least of their channels'.
    pub channel_confidence: [f32; 3],
    /// No pixel saw a surface within the visibility range (open water): the frame was passed
    /// through unchanged, with confidence 0.
    pub passed_through: bool,
}

/// The mean confidence of each channel over the surface pixels of many restored frames: each
/// frame's [`Restored::channel_confidence`] weighted by its pixels with a surface.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ConfidenceMean {
    sum: [f64; 3],
    pixels: usize,
}

impl ConfidenceMean {
    /// Adds a restored frame.
    pub fn add(&mut self, restored: &Restored) {
        let surface = (restored.width as usize * restored.height as usize).saturating_sub(restored.no_surface);
        for (sum, k) in self.sum.iter_mut().zip(restored.channel_confidence) {
            *sum += f64::from(k) * surface as f64;
        }
        self.pixels += surface;
    }

    /// The mean per channel, in [0, 1] (0 without a surface pixel).
    pub fn mean(&self) -> [f32; 3] {
        self.sum.map(|s| (s / self.pixels.max(1) as f64) as f32)
    }
}

/// Refuses a frame that cannot be restored: of one colour (nothing seen), or with a channel
/// all zero (the water's inversion would give that channel nothing but clamped noise).
pub fn check_frame(rgb: &[u8]) -> Result<(), String> {
    let Some(first) = rgb.get(..3) else { return Err("the frame is empty".into()) };
    if rgb.chunks_exact(3).all(|px| px == first) {
        return Err(format!("the frame is one colour ({first:?}): nothing to restore"));
    }
    for (c, name) in ["red", "green", "blue"].iter().enumerate() {
        if rgb.chunks_exact(3).all(|px| px[c] == 0) {
            return Err(format!("the frame's {name} channel is all zero: nothing to restore in it"));
        }
    }
    Ok(())
}

/// A channel's confidence in its restoration at gain `gain`: 1 up to `max_gain`, falling
/// linearly in log gain to 0 at twice it.
fn gain_confidence(gain: f32, max_gain: f32) -> f32 {
    if gain <= max_gain {
        1.0
    } else if gain.is_finite() {
        (1.0 - (gain / max_gain).ln() / std::f32::consts::LN_2).clamp(0.0, 1.0)
    } else {
        0.0 // infinite or NaN: nothing to trust
    }
}

/// Share of a channel's observed light that the water's veil must leave as the direct signal
/// for full confidence. Below it, `J = (I − veil)·e^(β_a·r)` is mostly the veil's own error
/// amplified; where the veil is all the light or more, the water does not describe the pixel
/// (its restoration would be 0 or below).
pub const MIN_DIRECT_SHARE: f32 = 0.2;

/// A channel's confidence where it observed `observed` through a veil of `veil`: 1 while the
/// direct signal `observed − veil` is at least [`MIN_DIRECT_SHARE`] of what was observed,
/// falling linearly to 0 where the veil is all of it.
fn signal_confidence(observed: f32, veil: f32) -> f32 {
    if observed > 0.0 {
        ((1.0 - veil / observed) / MIN_DIRECT_SHARE).clamp(0.0, 1.0)
    } else if veil > 0.0 {
        0.0
    } else {
        1.0 // black through no veil: black it is
    }
}

/// A channel's confidence at `range` where its curve is trusted up to `trusted_to` metres:
/// 1 there, falling linearly to 0 at [`EXTRAPOLATION_LIMIT`] times it.
fn range_confidence(range: f32, trusted_to: f32) -> f32 {
    if range <= trusted_to {
        1.0
    } else {
        (1.0 - (range - trusted_to) / ((EXTRAPOLATION_LIMIT - 1.0) * trusted_to).max(1e-6)).clamp(0.0, 1.0)
    }
}

/// The veil the water (color `water`, `medium`'s backscatter) lays over a surface at `range`,
/// per channel: `water·(1 − e^(−β_b·range))`.
fn veil_at(water: &[f32; 3], medium: &Medium<f32>, range: f32) -> [f32; 3] {
    std::array::from_fn(|c| water[c] * (1.0 - (-medium.backscatter[c] * range).exp()))
}

/// The water-free color of an observed color `i` (in [0, 1]) at distance `range` through
/// `medium` with the water color `water`, clamped to [0, 1]; the flag says whether it was.
pub fn restore_pixel(i: &[f32; 3], water: &[f32; 3], medium: &Medium<f32>, range: f32) -> ([f32; 3], bool) {
    restore_under_veil(i, &veil_at(water, medium, range), medium, range)
}

/// [`restore_pixel`] with the veil at `range` already known ([`veil_at`]).
fn restore_under_veil(i: &[f32; 3], veil: &[f32; 3], medium: &Medium<f32>, range: f32) -> ([f32; 3], bool) {
    let mut clamped = false;
    let j = std::array::from_fn(|c| {
        let j = (i[c] - veil[c]) * (medium.attenuation[c] * range).exp();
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
    /// The water-free view of `rendered`, a render through the NeRF's water at its pose: `fit`'s
    /// water taken out of it at the render's own depth, as a frame is restored, with the render's
    /// exposure in the fit from the fitted points in view (1 when too few are).
    fn water_free(
        &mut self,
        rendered: &Rendered,
        fit: &WaterFit,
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

    fn water_free(
        &mut self,
        rendered: &Rendered,
        fit: &WaterFit,
        options: &RestoreOptions,
    ) -> Result<Restored, WaterError> {
        let rgb = rendered.to_rgb8();
        let depth = DepthImage::of(rendered);
        let far = self.config().march.far_m as f32;
        let view = FitView { rgb: &rgb, depth: &depth, pose: rendered.pose };
        let gain = fit.gain_of(&view, &rendered.camera, far, &WaterFitOptions::default()).unwrap_or(1.0);
        let water = RestoreWater::Fitted { fit, gain };
        self.restore_through(&rgb, &rendered.pose, &rendered.camera, &depth, water, options)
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
        check_frame(rgb).map_err(WaterError::BadRequest)?;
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
        // how far each channel's water curve is trusted: a fitted veiling light at its bound
        // only within the ranges the fit saw
        let trusted_to: [f32; 3] = std::array::from_fn(|c| match water {
            RestoreWater::Fitted { fit, .. } if fit.veil_at_bound(c) && fit.ranges_seen[1] > 0.0 => fit.ranges_seen[1],
            _ => f32::INFINITY,
        });
        let origin = self.origin().ok_or(WaterError::Nerf(uw_nerf::NerfError::NoKeyframes))?;
        let camera = Camera::from_pose(pose, &origin);
        let far = self.config().march.far_m as f32;
        let fwd = camera.forward();
        // restored channels as planes, for the noise estimate and the denoising
        let mut planes = [vec![0.0f32; w * h], vec![0.0f32; w * h], vec![0.0f32; w * h]];
        // distance to the surface per pixel (0 where there is none), for the denoising weights
        let mut ranges = vec![0.0f32; w * h];
        // each pixel's confidence (0 where there is no surface), and the channels' sums
        let mut confidence = vec![0.0f32; w * h];
        let mut channel_sums = [0.0f64; 3];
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
                let veil = veil_at(&water_color(&dir), &medium, range);
                let (j, was_clamped) = restore_under_veil(&observed, &veil, &medium, range);
                for (plane, value) in planes.iter_mut().zip(j) {
                    plane[v * w + u] = value;
                }
                ranges[v * w + u] = range;
                clamped += was_clamped as usize;
                let mut least = 1.0f32;
                for c in 0..3 {
                    let gain = (medium.attenuation[c] * range).min(80.0).exp();
                    let trust = gain_confidence(gain, options.max_gain)
                        .min(range_confidence(range, trusted_to[c]))
                        .min(signal_confidence(observed[c], veil[c]));
                    channel_sums[c] += f64::from(trust);
                    least = least.min(trust);
                }
                confidence[v * w + u] = least;
            }
        }
        let surface = w * h - no_surface;
        if surface == 0 {
            return Ok(Restored {
                width: intrinsics.width,
                height: intrinsics.height,
                rgb: rgb.to_vec(),
                no_surface,
                clamped: 0,
                exposure_gain: gain,
                noise_sigma: [0.0; 3],
                confidence: vec![0; w * h],
                channel_confidence: [0.0; 3],
                passed_through: true,
            });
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
            confidence: confidence.iter().map(|&k| (k * 255.0 + 0.5) as u8).collect(),
            channel_confidence: channel_sums.map(|s| (s / surface as f64) as f32),
            passed_through: false,
        };
        for (i, px) in out.rgb.chunks_exact_mut(3).enumerate() {
            // no surface: black; else the restoration blended towards the observed frame
            let k = if ranges[i] > 0.0 { confidence[i] } else { 1.0 };
            for c in 0..3 {
                let value = k * planes[c][i].clamp(0.0, 1.0) + (1.0 - k) * f32::from(rgb[i * 3 + c]) / 255.0;
                px[c] = (value * 255.0 + 0.5) as u8;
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
    fn confidence_falls_with_the_gain_and_beyond_the_ranges_seen() {
        assert_eq!(gain_confidence(1.0, 8.0), 1.0);
        assert_eq!(gain_confidence(8.0, 8.0), 1.0);
        assert!((gain_confidence(8.0 * 2f32.sqrt(), 8.0) - 0.5).abs() < 1e-5);
        assert_eq!(gain_confidence(16.0, 8.0), 0.0);
        assert_eq!(gain_confidence(f32::INFINITY, 8.0), 0.0);
        assert_eq!(gain_confidence(f32::NAN, 8.0), 0.0);
        assert_eq!(range_confidence(3.0, 4.0), 1.0);
        // the veil a fifth of the light or less: full; half-way to all of it: half; all or more: none
        assert_eq!(signal_confidence(0.5, 0.3), 1.0);
        assert!((signal_confidence(0.5, 0.45) - 0.5).abs() < 1e-5);
        assert_eq!(signal_confidence(0.5, 0.6), 0.0);
        assert_eq!((signal_confidence(0.0, 0.1), signal_confidence(0.0, 0.0)), (0.0, 1.0));
        assert!((range_confidence(5.0, 4.0) - 0.5).abs() < 1e-5);
        assert_eq!(range_confidence(6.0, 4.0), 0.0);
        assert_eq!(range_confidence(100.0, f32::INFINITY), 1.0);
    }

    #[test]
    fn frames_with_nothing_to_restore_are_refused() {
        assert!(check_frame(&[10, 20, 30, 11, 20, 30]).is_ok());
        let one = check_frame(&[10, 20, 30, 10, 20, 30]).unwrap_err();
        assert!(one.contains("one colour"), "{one}");
        let red = check_frame(&[0, 20, 30, 0, 21, 30]).unwrap_err();
        assert!(red.contains("red channel is all zero"), "{red}");
        let blue = check_frame(&[1, 20, 0, 0, 21, 0]).unwrap_err();
        assert!(blue.contains("blue"), "{blue}");
        assert!(check_frame(&[]).is_err());
    }

    fn trainer() -> (Trainer, uw_nerf::synthetic::View) {
        let mut t = Trainer::new(uw_nerf::NerfConfig::default()).expect("default config");
        let views = uw_nerf::synthetic::views(6, 48, 36, 3.0);
        for v in &views {
            t.add_keyframe(uw_nerf::KeyframeImage::Rgb8(&v.rgb), v.intrinsics, v.pose).expect("valid view");
        }
        for _ in 0..30 {
            t.step().expect("step");
        }
        (t, views[2].clone())
    }

    fn fit_with(attenuation: f32, veiling_light: f32, ranges_seen: [f32; 2]) -> WaterFit {
        WaterFit {
            medium: Medium { attenuation: [attenuation; 3], backscatter: [0.2; 3] },
            water: [veiling_light; 3],
            gains: vec![],
            views_with_pairs: 0,
            points: vec![],
            observations: 0,
            pairs: 0,
            rms: [0.0; 3],
            depth_agreement: 1.0,
            ranges_seen,
            held_out: None,
        }
    }

    /// Where the gain is bounded the pixel is the observed frame and says so; a frame with no
    /// surface in range passes through; a frame of one colour is refused.
    #[test]
    fn restoration_degrades_towards_the_observed_frame_and_marks_it() {
        let (mut t, view) = trainer();
        let (w, h) = (view.intrinsics.width as usize, view.intrinsics.height as usize);
        let depth = DepthImage { width: w as u32, height: h as u32, z: vec![2.0; w * h] };
        let options = RestoreOptions { denoise: 0.0, ..Default::default() };
        let through = |t: &mut Trainer, fit: &WaterFit, rgb: &[u8], depth: &DepthImage| {
            let water = RestoreWater::Fitted { fit, gain: 1.0 };
            t.restore_through(rgb, &view.pose, &view.intrinsics, depth, water, &options)
        };
        // a gain of e^0.2 = 1.2 at 2 m or more and no veil: restored everywhere
        let mild = through(&mut t, &fit_with(0.1, 0.0, [0.5, 5.0]), &view.rgb, &depth).unwrap();
        assert!(mild.confidence.iter().all(|&k| k == 255) && mild.channel_confidence == [1.0; 3]);
        assert!(!mild.passed_through && mild.no_surface == 0);
        assert_ne!(mild.rgb, view.rgb);
        // e^(2·2) = 55 > twice the bound: nothing restored, the observed frame kept
        let wild = through(&mut t, &fit_with(2.0, 0.2, [0.5, 5.0]), &view.rgb, &depth).unwrap();
        assert!(wild.confidence.iter().all(|&k| k == 0) && wild.channel_confidence == [0.0; 3]);
        assert_eq!(wild.rgb, view.rgb);
        // a veil brighter than a pixel's darkest channel (1.4·(1 − e^(−0.2·r)) ≥ 0.46 at 2 m or
        // more): the water does not describe that pixel, which keeps its observed color
        let veiled = through(&mut t, &fit_with(0.1, 1.4, [0.5, 5.0]), &view.rgb, &depth).unwrap();
        let dark: Vec<usize> = (0..w * h).filter(|&i| view.rgb[i * 3..i * 3 + 3].iter().any(|&c| c < 117)).collect();
        assert!(!dark.is_empty() && dark.iter().all(|&i| veiled.confidence[i] == 0), "{} dark pixels", dark.len());
        assert!(dark.iter().all(|&i| veiled.rgb[i * 3..i * 3 + 3] == view.rgb[i * 3..i * 3 + 3]));
        // a veiling light at its bound is trusted only near the ranges seen (2 m is 2× of 1 m)
        let bounded = through(&mut t, &fit_with(0.1, 1.5, [0.5, 1.0]), &view.rgb, &depth).unwrap();
        assert!(bounded.confidence.iter().all(|&k| k == 0), "{:?}", &bounded.confidence[..4]);
        // open water: passed through, confidence 0
        let open = DepthImage { z: vec![f32::INFINITY; w * h], ..depth.clone() };
        let passed = through(&mut t, &fit_with(0.1, 0.2, [0.5, 5.0]), &view.rgb, &open).unwrap();
        assert!(passed.passed_through && passed.no_surface == w * h && passed.rgb == view.rgb);
        assert!(passed.confidence.iter().all(|&k| k == 0));
        // nothing to restore: refused with the reason
        let grey = vec![90u8; w * h * 3];
        let e = through(&mut t, &fit_with(0.1, 0.2, [0.5, 5.0]), &grey, &depth).unwrap_err().to_string();
        assert!(e.contains("one colour"), "{e}");
    }

    /// A render through the NeRF's water comes out water-free through a fit, at its own size.
    #[test]
    fn water_free_renders_go_through_the_fit() {
        let (mut t, view) = trainer();
        let rendered = t.render_scaled(&view.pose, &view.intrinsics, 0.5, MediumView::WithWater).unwrap();
        let fit = fit_with(0.1, 0.2, [0.5, 50.0]);
        let free = t.water_free(&rendered, &fit, &RestoreOptions::default()).unwrap();
        assert_eq!((free.width, free.height), (rendered.width, rendered.height));
        assert_eq!(free.confidence.len(), (free.width * free.height) as usize);
        assert_ne!(free.rgb, rendered.to_rgb8(), "the fitted water is taken out");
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
            RestoreOptions { max_gain: 0.5, ..Default::default() },
            RestoreOptions { max_gain: f32::NAN, ..Default::default() },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
    }
}
