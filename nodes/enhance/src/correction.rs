//! Statistical color correction.
//!
//! Paper eq. 1 with its erratum (docs/conventions.md), [`ColorMode::Paper`]:
//! `U_c = 255/2 · (1 + (S_c − M_c) / (μ·V_c))`, M_c the mean and V_c the standard deviation of
//! channel c, clipped to [0, 255]: every channel is mapped to mean 127.5 and standard
//! deviation 127.5/μ.
//!
//! The same map with its two targets taken from the frame, [`ColorMode::Balance`] (default):
//! `U_c = M̄ + (S_c − M_c) / V_c · V̂`, M̄ the mean of the three channel means (the frame keeps
//! its brightness) and V̂ the largest channel standard deviation (weak channels are stretched
//! to the strongest, none is flattened). Eq. 1 forces a gray world: on a beige seabed it turns
//! the sand blue-white, where this keeps it (docs/benchmarks.md, "Enhancement").
//!
//! Temporal mode separates exposure from color: each frame's channel statistics are divided by
//! its overall level ℓ (the mean of the three channel means) and smoothed across frames, and
//! so are the targets (M̄, V̂); the map uses `M_c = m̄_c·ℓ`, `V_c = v̄_c·ℓ`. A global exposure
//! change (flicker) is therefore taken out in the frame it happens, and the color balance and
//! the output brightness cannot jump from frame to frame.
//!
//! A channel whose standard deviation is below [`MIN_STD`] gray levels (a flat frame: all
//! black, all white, one color) is passed through unchanged instead of being blown up.

use serde::{Deserialize, Serialize};

/// Which targets the color correction maps the channels to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ColorMode {
    /// Paper eq. 1: mean 127.5, standard deviation 127.5/μ.
    Paper,
    /// Mean of the channel means and largest channel standard deviation of the frame.
    #[default]
    Balance,
}

/// Below this standard deviation (gray levels) a channel is left as it is.
pub const MIN_STD: f32 = 2.0;

/// Color correction with its temporal state.
#[derive(Debug, Clone)]
pub struct ColorCorrection {
    state: Option<[[f32; 2]; 3]>,
    /// Smoothed targets (mean, standard deviation) of balance mode.
    targets: Option<[f32; 2]>,
    /// Per-channel look-up tables of the current frame.
    pub luts: [[u8; 256]; 3],
}

impl Default for ColorCorrection {
    fn default() -> Self {
        ColorCorrection { state: None, targets: None, luts: [std::array::from_fn(|i| i as u8); 3] }
    }
}

/// Per-channel mean and standard deviation of an interleaved RGB buffer (every `stride`-th
/// pixel is sampled).
pub fn channel_stats(rgb: &[u8], stride: usize) -> [[f32; 2]; 3] {
    // exact integer sums (u64 holds 255² · 2⁴⁴ pixels)
    let (mut sum, mut sq, mut count) = ([0u64; 3], [0u64; 3], 0u64);
    for px in rgb.chunks(3 * stride.max(1)).filter(|px| px.len() >= 3) {
        for c in 0..3 {
            let v = px[c] as u64;
            sum[c] += v;
            sq[c] += v * v;
        }
        count += 1;
    }
    let (sum, sq, n) = (sum.map(|v| v as f64), sq.map(|v| v as f64), count as f64);
    if n == 0.0 {
        return [[0.0; 2]; 3];
    }
    std::array::from_fn(|c| {
        let m = sum[c] / n;
        [m as f32, (sq[c] / n - m * m).max(0.0).sqrt() as f32]
    })
}

impl ColorCorrection {
    /// Forgets the temporal state.
    pub fn reset(&mut self) {
        self.state = None;
        self.targets = None;
    }

    /// Builds this frame's look-up tables from its statistics; `weight` is the weight of the
    /// new frame in the smoothing (1 = stateless).
    pub fn update(&mut self, stats: [[f32; 2]; 3], mode: ColorMode, mu: f32, weight: f32) {
        let level = (stats[0][0] + stats[1][0] + stats[2][0]) / 3.0;
        let frame_targets = [level, stats[0][1].max(stats[1][1]).max(stats[2][1])];
        let stateless = level < 1.0 || weight >= 1.0;
        let (used, targets) = if stateless {
            self.reset();
            (stats, frame_targets)
        } else {
            let ema = |prev: f32, new: f32| prev + weight * (new - prev);
            let norm: [[f32; 2]; 3] = std::array::from_fn(|c| [stats[c][0] / level, stats[c][1] / level]);
            let smoothed = match self.state {
                Some(prev) => std::array::from_fn(|c| [ema(prev[c][0], norm[c][0]), ema(prev[c][1], norm[c][1])]),
                None => norm,
            };
            let targets = match self.targets {
                Some(t) => [ema(t[0], frame_targets[0]), ema(t[1], frame_targets[1])],
                None => frame_targets,
            };
            self.state = Some(smoothed);
            self.targets = Some(targets);
            (std::array::from_fn(|c| [smoothed[c][0] * level, smoothed[c][1] * level]), targets)
        };
        let (target_mean, target_std) = match mode {
            ColorMode::Paper => (127.5, 127.5 / mu),
            ColorMode::Balance => (targets[0], targets[1]),
        };
        for c in 0..3 {
            let [m, v] = used[c];
            let lut = &mut self.luts[c];
            if stats[c][1] < MIN_STD || v < MIN_STD {
                for (i, l) in lut.iter_mut().enumerate() {
                    *l = i as u8;
                }
                continue;
            }
            for (i, l) in lut.iter_mut().enumerate() {
                let u = target_mean + (i as f32 - m) / v * target_std;
                *l = (u + 0.5).clamp(0.0, 255.0) as u8;
            }
        }
    }

    /// Sets identity tables (correction off) and forgets the state.
    pub fn reset_identity(&mut self) {
        self.reset();
        self.luts = [std::array::from_fn(|i| i as u8); 3];
    }

    /// Applies the current tables to an interleaved RGB buffer in place.
    pub fn apply(&self, rgb: &mut [u8]) {
        for px in rgb.chunks_exact_mut(3) {
            px[0] = self.luts[0][px[0] as usize];
            px[1] = self.luts[1][px[1] as usize];
            px[2] = self.luts[2][px[2] as usize];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equation_one() {
        // one channel with mean 100 and std 10 maps its mean to 127.5 and mean ± 2.5σ to 0/255
        let mut rgb = Vec::new();
        for i in 0..1000 {
            let v = if i % 2 == 0 { 90u8 } else { 110 };
            rgb.extend_from_slice(&[v, v, v]);
        }
        let stats = channel_stats(&rgb, 1);
        assert!((stats[0][0] - 100.0).abs() < 1e-3 && (stats[0][1] - 10.0).abs() < 1e-3);
        let mut cc = ColorCorrection::default();
        cc.update(stats, ColorMode::Paper, 2.5, 1.0);
        assert_eq!(cc.luts[0][100], 128);
        assert_eq!(cc.luts[0][75], 0);
        assert_eq!(cc.luts[0][125], 255);
    }

    #[test]
    fn flat_frames_pass_through() {
        let mut cc = ColorCorrection::default();
        for v in [0u8, 255, 77] {
            let rgb = vec![v; 300];
            cc.update(channel_stats(&rgb, 1), ColorMode::Balance, 2.5, 0.3);
            let mut out = rgb.clone();
            cc.apply(&mut out);
            assert_eq!(out, rgb);
        }
    }

    #[test]
    fn exposure_flicker_is_removed_in_temporal_mode() {
        let frame = |gain: f32| -> Vec<u8> {
            (0..3000).map(|i| ((40.0 + (i % 97) as f32 * (1.0 + (i % 3) as f32)) * gain).min(255.0) as u8).collect()
        };
        let mut cc = ColorCorrection::default();
        let mut outs = Vec::new();
        for gain in [1.0, 1.2, 0.85, 1.0] {
            let f = frame(gain);
            cc.update(channel_stats(&f, 1), ColorMode::Paper, 2.5, 0.25);
            let mut o = f.clone();
            cc.apply(&mut o);
            outs.push(o.iter().map(|v| *v as f64).sum::<f64>() / o.len() as f64);
        }
        for m in &outs {
            assert!((m - outs[0]).abs() < 4.0, "{outs:?}");
        }
    }
}
