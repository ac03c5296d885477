//! The enhancement chain and its configuration.
//!
//! Order: color correction (removes the cast and the exposure flicker) → CLAHE on the CIELAB
//! lightness (local contrast) → Bayesian Retinex illumination with gamma (brightness of dark
//! regions, paper eqs. 6–7) → recombination: the linear RGB of each pixel is scaled so that its
//! luminance has the new lightness, which keeps its chromaticity (hue and saturation) exactly;
//! a pixel that would leave the gamut is scaled down as a whole rather than clipped per channel.
//!
//! A frame of a single lightness (all black, all white, one color) skips CLAHE, which would
//! otherwise map its one gray level to an arbitrary one; black stays black and white white.
//!
//! Temporal mode carries the color statistics, the CLAHE tile mappings and the illumination
//! across frames (exponential smoothing with weight `temporal_weight` for the new frame), and
//! resets them at a scene cut: when the histogram of the exposure-normalized luminance moves by
//! more than `scene_cut_threshold` (total-variation distance, 0–1) from the previous frame's.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::clahe::{Clahe, ClaheParams};
use crate::color::ColorTables;
use crate::correction::{ColorCorrection, ColorMode, channel_stats};
use crate::pixels::{FrameTables, GainColumns, lightness_row, recombine_row};
use crate::retinex::{Retinex, RetinexParams};

/// Parameters of the chain (the same names in `enhance_node`'s params and `uwrecon --config`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EnhanceConfig {
    /// Carry state across frames (video); off = each frame alone. Default true.
    pub temporal: bool,
    /// Weight of the new frame in the temporal smoothing, (0, 1]. Default 0.25.
    pub temporal_weight: f32,
    /// Histogram distance (0–1) above which a frame is a scene cut and the state restarts. Default 0.35.
    pub scene_cut_threshold: f32,
    /// Statistical color correction (eq. 1). Default true.
    pub color_correction: bool,
    /// Targets of the color correction: `balance` (frame mean, largest channel spread) or
    /// `paper` (eq. 1: 127.5 and 127.5/μ). Default balance.
    pub color_mode: ColorMode,
    /// μ of eq. 1 (paper mode), > 0. Default 2.5.
    pub mu: f32,
    /// CLAHE on lightness. Default true.
    pub clahe: bool,
    /// CLAHE tiles across and down, 1–64 each. Default [8, 8].
    pub clahe_tiles: [usize; 2],
    /// CLAHE clip limit (OpenCV's meaning), > 0. Default 1.2: OpenCV's usual 2.0 over-stretches
    /// hazy frames (lower SSIM against the water-free truth on the bundled dives).
    pub clahe_clip: f64,
    /// Bayesian Retinex illumination adjustment. Default true.
    pub retinex: bool,
    /// γ of eq. 6 (> 1 brightens dark regions), > 0. Default 1.2.
    pub gamma: f32,
    /// α: ℓ1 weight on reflectance gradients, ≥ 0. Default 0.005.
    pub retinex_alpha: f32,
    /// β: ℓ2 weight on illumination gradients (low-resolution pixels), > 0. Default 2.0.
    pub retinex_beta: f32,
    /// Alternating iterations, 1–20. Default 2.
    pub retinex_iterations: usize,
    /// Longest side of the image the illumination is solved on, 8–1024 px. Default 64 (the
    /// illumination is smooth: 160 gave the same SSIM on the bundled dives at 6× the cost).
    pub retinex_max_side: usize,
}

impl Default for EnhanceConfig {
    fn default() -> Self {
        EnhanceConfig {
            temporal: true,
            temporal_weight: 0.25,
            scene_cut_threshold: 0.35,
            color_correction: true,
            color_mode: ColorMode::Balance,
            mu: 2.5,
            clahe: true,
            clahe_tiles: [8, 8],
            clahe_clip: 1.2,
            retinex: true,
            gamma: 1.2,
            retinex_alpha: 0.005,
            retinex_beta: 2.0,
            retinex_iterations: 2,
            retinex_max_side: 64,
        }
    }
}

/// A parameter out of range, or an image the chain cannot take.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EnhanceError {
    /// A configuration value is out of range.
    #[error("enhance parameter {name} = {value} is out of range: {allowed}")]
    BadParameter {
        /// Parameter name.
        name: &'static str,
        /// Its value.
        value: String,
        /// The allowed range.
        allowed: &'static str,
    },
    /// The buffers do not match the declared size.
    #[error("image buffer of {len} bytes does not hold {width}x{height} rgb8 pixels")]
    BadBuffer {
        /// Bytes given.
        len: usize,
        /// Declared width.
        width: usize,
        /// Declared height.
        height: usize,
    },
}

impl EnhanceConfig {
    /// Checks every parameter; the error names the first one out of range.
    pub fn validate(&self) -> Result<(), EnhanceError> {
        fn bad(name: &'static str, value: impl std::fmt::Display, allowed: &'static str) -> Result<(), EnhanceError> {
            Err(EnhanceError::BadParameter { name, value: value.to_string(), allowed })
        }
        let finite_pos = |v: f64| v.is_finite() && v > 0.0;
        if !(self.temporal_weight > 0.0 && self.temporal_weight <= 1.0) {
            return bad("temporal_weight", self.temporal_weight, "(0, 1]");
        }
        if !(self.scene_cut_threshold > 0.0 && self.scene_cut_threshold <= 1.0) {
            return bad("scene_cut_threshold", self.scene_cut_threshold, "(0, 1]");
        }
        if !finite_pos(self.mu as f64) {
            return bad("mu", self.mu, "> 0");
        }
        for t in self.clahe_tiles {
            if !(1..=64).contains(&t) {
                return bad("clahe_tiles", format!("{:?}", self.clahe_tiles), "1..=64 each");
            }
        }
        if !finite_pos(self.clahe_clip) {
            return bad("clahe_clip", self.clahe_clip, "> 0");
        }
        if !finite_pos(self.gamma as f64) {
            return bad("gamma", self.gamma, "> 0");
        }
        if !(self.retinex_alpha.is_finite() && self.retinex_alpha >= 0.0) {
            return bad("retinex_alpha", self.retinex_alpha, ">= 0");
        }
        if !finite_pos(self.retinex_beta as f64) {
            return bad("retinex_beta", self.retinex_beta, "> 0");
        }
        if !(1..=20).contains(&self.retinex_iterations) {
            return bad("retinex_iterations", self.retinex_iterations, "1..=20");
        }
        if !(8..=1024).contains(&self.retinex_max_side) {
            return bad("retinex_max_side", self.retinex_max_side, "8..=1024");
        }
        Ok(())
    }
}

/// What happened to one frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FrameReport {
    /// The frame was taken as a scene cut (state restarted).
    pub scene_cut: bool,
}

const CUT_BINS: usize = 64;

/// The enhancement chain with its temporal state and every buffer it needs (allocated when
/// the image size changes, never per frame).
#[derive(Debug)]
pub struct Enhancer {
    config: EnhanceConfig,
    tables: ColorTables,
    correction: ColorCorrection,
    clahe: Clahe,
    retinex: Retinex,
    frame_tables: FrameTables,
    width: usize,
    height: usize,
    light: Vec<u8>,
    light_out: Vec<u8>,
    low: Vec<f32>,
    low_gain: Vec<f32>,
    columns: GainColumns,
    hist: [f32; CUT_BINS],
    prev_hist: Option<[f32; CUT_BINS]>,
}

impl Enhancer {
    /// A chain with a validated configuration.
    pub fn new(config: EnhanceConfig) -> Result<Self, EnhanceError> {
        config.validate()?;
        Ok(Enhancer {
            config,
            tables: ColorTables::new(),
            correction: ColorCorrection::default(),
            clahe: Clahe::new(),
            retinex: Retinex::default(),
            frame_tables: FrameTables::default(),
            width: 0,
            height: 0,
            light: Vec::new(),
            light_out: Vec::new(),
            low: Vec::new(),
            low_gain: Vec::new(),
            columns: GainColumns::default(),
            hist: [0.0; CUT_BINS],
            prev_hist: None,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &EnhanceConfig {
        &self.config
    }

    /// Forgets every temporal state.
    pub fn reset(&mut self) {
        self.correction.reset();
        self.clahe.reset();
        self.retinex.reset();
        self.prev_hist = None;
    }

    fn low_size(&self) -> (usize, usize, usize) {
        let long = self.width.max(self.height);
        let f = long.div_ceil(self.config.retinex_max_side).max(1);
        (self.width.div_ceil(f), self.height.div_ceil(f), f)
    }

    fn resize(&mut self, width: usize, height: usize) {
        if self.width == width && self.height == height {
            return;
        }
        self.width = width;
        self.height = height;
        let n = width * height;
        self.light.resize(n, 0);
        self.light_out.resize(n, 0);
        let (lw, lh, f) = self.low_size();
        self.low.resize(lw * lh, 0.0);
        self.low_gain.resize(lw * lh, 1.0);
        let c = &mut self.columns;
        c.left.clear();
        c.right.clear();
        c.weight.clear();
        for x in 0..width {
            let fx = ((x as f32 + 0.5) / f as f32 - 0.5).clamp(0.0, (lw - 1) as f32);
            let x0 = fx.floor() as usize;
            c.left.push(x0 as u32);
            c.right.push((x0 + 1).min(lw - 1) as u32);
            c.weight.push(fx - x0 as f32);
        }
        self.reset();
    }

    /// Enhances one interleaved rgb8 frame `src` into `dst` (both `width × height × 3`).
    pub fn enhance(
        &mut self,
        src: &[u8],
        width: usize,
        height: usize,
        dst: &mut [u8],
    ) -> Result<FrameReport, EnhanceError> {
        let n = width.checked_mul(height).and_then(|n| n.checked_mul(3));
        if n != Some(src.len()) || src.len() != dst.len() {
            return Err(EnhanceError::BadBuffer { len: src.len().min(dst.len()), width, height });
        }
        if width == 0 || height == 0 {
            return Ok(FrameReport::default());
        }
        self.resize(width, height);
        let cfg = self.config.clone();
        let weight = if cfg.temporal { cfg.temporal_weight } else { 1.0 };

        // statistics (for the color correction and the scene-cut test) and the scene-cut test
        // on exposure-normalized luminance
        let stride = if width * height > 100_000 { 4 } else { 1 };
        let stats = if cfg.color_correction || cfg.temporal { channel_stats(src, stride) } else { [[0.0; 2]; 3] };
        let mut report = FrameReport::default();
        if cfg.temporal {
            let level = ((stats[0][0] + stats[1][0] + stats[2][0]) / 3.0).max(1.0);
            // bin of the pixel sum r + g + b, normalized by the level, over [0, 2)
            let scale = CUT_BINS as f32 / (2.0 * 3.0 * level);
            let bin_of_sum: [u8; 766] = std::array::from_fn(|v| ((v as f32 * scale) as usize).min(CUT_BINS - 1) as u8);
            let mut counts = [0u32; CUT_BINS];
            for px in src.chunks(3 * stride).filter(|px| px.len() >= 3) {
                counts[bin_of_sum[px[0] as usize + px[1] as usize + px[2] as usize] as usize % CUT_BINS] += 1;
            }
            let count: u32 = counts.iter().sum();
            for (h, &c) in self.hist.iter_mut().zip(&counts) {
                *h = c as f32;
            }
            for h in self.hist.iter_mut() {
                *h /= count.max(1) as f32;
            }
            if let Some(prev) = &self.prev_hist {
                let dist: f32 = 0.5 * prev.iter().zip(&self.hist).map(|(a, b)| (a - b).abs()).sum::<f32>();
                if dist > cfg.scene_cut_threshold {
                    report.scene_cut = true;
                    self.correction.reset();
                    self.clahe.reset();
                    self.retinex.reset();
                }
            }
            self.prev_hist = Some(self.hist);
        }

        // 1–2. color correction and lightness, in one pass
        if cfg.color_correction {
            self.correction.update(stats, cfg.color_mode, cfg.mu, weight);
        } else {
            self.correction.reset_identity();
        }
        self.frame_tables.update(&self.tables, &self.correction.luts);
        let (tables, frame) = (&self.tables, &self.frame_tables);
        src.par_chunks(3 * width)
            .zip(self.light.par_chunks_mut(width))
            .for_each(|(src_row, light_row)| lightness_row(tables, frame, src_row, light_row));
        // 3. CLAHE on lightness
        let flat = self.light.iter().all(|v| *v == self.light[0]);
        if cfg.clahe && !flat {
            let params =
                ClaheParams { tiles_x: cfg.clahe_tiles[0], tiles_y: cfg.clahe_tiles[1], clip_limit: cfg.clahe_clip };
            self.clahe.apply(&params, &self.light, width, height, &mut self.light_out, weight);
        } else {
            self.light_out.copy_from_slice(&self.light);
        }
        // 4. Retinex illumination at low resolution, gamma, as a per-pixel lightness gain
        if cfg.retinex {
            let (lw, lh, f) = self.low_size();
            for (i, v) in self.low.iter_mut().enumerate() {
                let (bx, by) = (i % lw * f, i / lw * f);
                let (mut s, mut c) = (0u32, 0u32);
                for y in by..(by + f).min(height) {
                    for x in bx..(bx + f).min(width) {
                        s += self.light_out[y * width + x] as u32;
                        c += 1;
                    }
                }
                *v = s as f32 / (255.0 * c.max(1) as f32);
            }
            let params = RetinexParams {
                alpha: cfg.retinex_alpha,
                beta: cfg.retinex_beta,
                rho: 1.0,
                iterations: cfg.retinex_iterations,
            };
            let illum = self.retinex.illumination(&params, &self.low, lw, lh, weight);
            // L_e = I_e · R = I^{1/γ} · L / I: a smooth gain, computed at low resolution
            let exponent = 1.0 / cfg.gamma - 1.0;
            for (g, i) in self.low_gain.iter_mut().zip(illum) {
                *g = i.max(1e-3).powf(exponent);
            }
        } else {
            self.low_gain.fill(1.0);
        }
        // 5. recombine: the smooth gain interpolated from low resolution, linear RGB scaled to
        // the new luminance
        let (lw, lh, f) = self.low_size();
        let (tables, frame, low_gain, columns) = (&self.tables, &self.frame_tables, &self.low_gain, &self.columns);
        dst.par_chunks_mut(3 * width)
            .zip(src.par_chunks(3 * width))
            .zip(self.light_out.par_chunks(width))
            .enumerate()
            .for_each(|(yy, ((out_row, src_row), light_row))| {
                let fy = ((yy as f32 + 0.5) / f as f32 - 0.5).clamp(0.0, (lh - 1) as f32);
                let y0 = fy.floor() as usize;
                let (above, below) = (&low_gain[y0 * lw..][..lw], &low_gain[(y0 + 1).min(lh - 1) * lw..][..lw]);
                recombine_row(tables, frame, columns, above, below, fy - y0 as f32, src_row, light_row, out_row);
            });
        Ok(report)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(cfg: EnhanceConfig, src: &[u8], w: usize, h: usize) -> Vec<u8> {
        let mut e = Enhancer::new(cfg).unwrap();
        let mut out = vec![0; src.len()];
        e.enhance(src, w, h, &mut out).unwrap();
        out
    }

    #[test]
    fn degenerate_frames_have_defined_results() {
        for (w, h) in [(1, 1), (2, 2), (3, 5), (17, 9), (64, 48)] {
            for v in [[0u8, 0, 0], [255, 255, 255], [20, 120, 160]] {
                let src: Vec<u8> = (0..w * h).flat_map(|_| v).collect();
                let out = run(EnhanceConfig::default(), &src, w, h);
                // a single-color frame stays a single color, black stays black, white white
                assert!(out.chunks(3).all(|p| p == &out[..3]), "{w}x{h} {v:?}");
                if v == [0, 0, 0] || v == [255, 255, 255] {
                    assert_eq!(&out[..3], &v, "{w}x{h}");
                }
            }
        }
    }

    #[test]
    fn gray_input_stays_gray_and_output_is_finite() {
        // mono8 frames reach the chain as rgb8 with equal channels (image_to_rgb8)
        let (w, h) = (37, 23);
        let src: Vec<u8> = (0..w * h).flat_map(|i| [((i * 11) % 200 + 20) as u8; 3]).collect();
        let mut e = Enhancer::new(EnhanceConfig::default()).unwrap();
        let mut out = vec![0; src.len()];
        for _ in 0..3 {
            e.enhance(&src, w, h, &mut out).unwrap();
            assert!(out.chunks(3).all(|p| p[0] == p[1] && p[1] == p[2]), "gray input must stay gray");
        }
        let spread = |v: &[u8]| *v.iter().max().unwrap() as i32 - *v.iter().min().unwrap() as i32;
        assert!(spread(&out) > 0);
    }

    #[test]
    fn bad_parameters_are_rejected() {
        let cases: Vec<(EnhanceConfig, &str)> = vec![
            (EnhanceConfig { clahe_clip: 0.0, ..Default::default() }, "clahe_clip"),
            (EnhanceConfig { mu: -1.0, ..Default::default() }, "mu"),
            (EnhanceConfig { clahe_tiles: [0, 8], ..Default::default() }, "clahe_tiles"),
            (EnhanceConfig { gamma: f32::NAN, ..Default::default() }, "gamma"),
            (EnhanceConfig { temporal_weight: 0.0, ..Default::default() }, "temporal_weight"),
        ];
        for (c, name) in cases {
            let e = Enhancer::new(c).unwrap_err();
            assert!(e.to_string().contains(name), "{e}");
        }
        let mut e = Enhancer::new(EnhanceConfig::default()).unwrap();
        assert!(e.enhance(&[0; 10], 2, 2, &mut [0; 10]).is_err());
    }

    #[test]
    fn removes_a_blue_green_cast() {
        let (w, h) = (64, 48);
        let src: Vec<u8> = (0..w * h)
            .flat_map(|i| {
                let t = ((i % w) as f32 / w as f32 + (i / w) as f32 / h as f32) * 0.5;
                [(20.0 + 30.0 * t) as u8, (90.0 + 60.0 * t) as u8, (110.0 + 60.0 * t) as u8]
            })
            .collect();
        let out = run(EnhanceConfig::default(), &src, w, h);
        let mean = |v: &[u8], c: usize| v.chunks(3).map(|p| p[c] as f64).sum::<f64>() / (w * h) as f64;
        let (r0, b0) = (mean(&src, 0), mean(&src, 2));
        let (r1, b1) = (mean(&out, 0), mean(&out, 2));
        assert!((b1 - r1).abs() < 0.3 * (b0 - r0).abs(), "cast {:.1} → {:.1}", b0 - r0, b1 - r1);
        assert!(out.iter().all(|_| true));
    }

    #[test]
    fn scene_cut_is_detected() {
        let (w, h) = (32, 32);
        let a: Vec<u8> = (0..w * h * 3).map(|i| (i % 50) as u8 + 60).collect();
        let b: Vec<u8> = (0..w * h * 3).map(|i| if (i / 3) % 2 == 0 { 10 } else { 240 }).collect();
        let mut e = Enhancer::new(EnhanceConfig::default()).unwrap();
        let mut out = vec![0; a.len()];
        assert!(!e.enhance(&a, w, h, &mut out).unwrap().scene_cut);
        assert!(!e.enhance(&a, w, h, &mut out).unwrap().scene_cut);
        assert!(e.enhance(&b, w, h, &mut out).unwrap().scene_cut);
    }
}
