//! Noise estimation and total-variation denoising of one image plane in [0, 1] (e.g. a channel
//! of a restored frame, whose sensor noise the inverse attenuation `exp(β·r)` has amplified).
//!
//! [`noise_sigma`] is Immerkær's estimate ("Fast noise variance estimation", 1996);
//! [`TvDenoiser`] minimises `½‖u − f‖² + Σ_x weight(x)·|∇u(x)|` with Chambolle's projection
//! algorithm ("An algorithm for total variation minimization and applications", 2004), with
//! the step, stopping rule and boundary handling of scikit-image's `denoise_tv_chambolle`, so
//! that the two agree for a constant weight (tested against it in `uw_tests`); a weight per
//! pixel smooths more where the noise is larger (restored frames: where the water was deeper).

/// Standard deviation of white Gaussian noise in the `width`×`height` plane (row-major),
/// estimated from the plane's response to a mask that cancels linear structure:
/// `σ = √(π/2) / (6·(W−2)·(H−2)) · Σ |I ∗ N|`, `N = [1 −2 1; −2 4 −2; 1 −2 1]`.
/// 0 for planes smaller than 3×3 or a `plane` that is not `width·height` long.
pub fn noise_sigma(plane: &[f32], width: usize, height: usize) -> f32 {
    if width < 3 || height < 3 || plane.len() != width * height {
        return 0.0;
    }
    let mut sum = 0.0f64;
    for y in 1..height - 1 {
        let (up, row, down) = (
            &plane[(y - 1) * width..y * width],
            &plane[y * width..(y + 1) * width],
            &plane[(y + 1) * width..(y + 2) * width],
        );
        for x in 1..width - 1 {
            let corners = up[x - 1] + up[x + 1] + down[x - 1] + down[x + 1];
            let edges = up[x] + down[x] + row[x - 1] + row[x + 1];
            sum += f64::from(corners - 2.0 * edges + 4.0 * row[x]).abs();
        }
    }
    let n = ((width - 2) * (height - 2)) as f64;
    ((std::f64::consts::FRAC_PI_2).sqrt() * sum / (6.0 * n)) as f32
}

/// Total-variation denoiser with its scratch buffers (grown to the largest plane seen).
#[derive(Debug, Default, Clone)]
pub struct TvDenoiser {
    /// Dual variable, rows (y) and columns (x).
    py: Vec<f32>,
    px: Vec<f32>,
    /// Weight per pixel, positive and finite.
    weights: Vec<f32>,
}

impl TvDenoiser {
    /// Iterations at most (scikit-image's default).
    pub const MAX_ITERATIONS: usize = 200;
    /// Stopping tolerance on the relative change of the energy (scikit-image's default).
    pub const TOLERANCE: f64 = 2e-4;

    /// A denoiser without buffers yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Writes the TV-denoised `src` (`width`×`height`, row-major) to `dst` (same size) and
    /// returns the iterations run. A larger `weight` smooths more (scikit-image's `weight`); a
    /// `weight` that is not positive and finite, or a plane with a wrong length, copies `src`
    /// (as far as both reach) and returns 0.
    pub fn denoise(&mut self, src: &[f32], width: usize, height: usize, weight: f32, dst: &mut [f32]) -> usize {
        if !(weight > 0.0 && weight.is_finite()) {
            return copy(src, dst);
        }
        self.weights.clear();
        self.weights.resize(width * height, weight);
        self.run(src, width, height, dst)
    }

    /// [`TvDenoiser::denoise`] with a weight per pixel (`weights`, `width`×`height`); a pixel
    /// whose weight is not positive and finite is not smoothed at all (its weight is taken as
    /// vanishingly small). Wrong lengths copy `src` and return 0.
    pub fn denoise_weighted(
        &mut self,
        src: &[f32],
        width: usize,
        height: usize,
        weights: &[f32],
        dst: &mut [f32],
    ) -> usize {
        if weights.len() != width * height {
            return copy(src, dst);
        }
        self.weights.clear();
        self.weights.extend(weights.iter().map(|&w| if w > 0.0 && w.is_finite() { w } else { 1e-12 }));
        self.run(src, width, height, dst)
    }

    /// The iterations, with the weights of `self.weights` (`width`×`height` of them).
    fn run(&mut self, src: &[f32], width: usize, height: usize, dst: &mut [f32]) -> usize {
        let n = width * height;
        if src.len() != n || dst.len() != n || n == 0 {
            return copy(src, dst);
        }
        self.py.clear();
        self.py.resize(n, 0.0);
        self.px.clear();
        self.px.resize(n, 0.0);
        let (py, px, weights) = (&mut self.py, &mut self.px, &self.weights);
        const TAU: f32 = 0.25; // 1 / (2 · dimensions)
        let mut e_init = 0.0f64;
        let mut e_prev = 0.0f64;
        for it in 0..Self::MAX_ITERATIONS {
            // u = f − div p (the divergence with the boundary terms of scikit-image)
            let mut energy = 0.0f64;
            for y in 0..height {
                for x in 0..width {
                    let i = y * width + x;
                    let mut d = -(py[i] + px[i]);
                    if y > 0 {
                        d += py[i - width];
                    }
                    if x > 0 {
                        d += px[i - 1];
                    }
                    dst[i] = src[i] + d;
                    energy += f64::from(d * d);
                }
            }
            // p ← (p − τ·∇u) / (1 + τ/weight·|∇u|), forward differences, zero at the far edges
            let mut tv = 0.0f64;
            for y in 0..height {
                for x in 0..width {
                    let i = y * width + x;
                    let gy = if y + 1 < height { dst[i + width] - dst[i] } else { 0.0 };
                    let gx = if x + 1 < width { dst[i + 1] - dst[i] } else { 0.0 };
                    let norm = (gy * gy + gx * gx).sqrt();
                    let w = weights[i];
                    tv += f64::from(w * norm);
                    let scale = 1.0 + norm * TAU / w;
                    py[i] = (py[i] - TAU * gy) / scale;
                    px[i] = (px[i] - TAU * gx) / scale;
                }
            }
            energy = (energy + tv) / n as f64;
            if it == 0 {
                if energy == 0.0 {
                    return 1; // a constant plane: nothing to smooth
                }
                (e_init, e_prev) = (energy, energy);
            } else if (e_prev - energy).abs() < Self::TOLERANCE * e_init {
                return it + 1;
            } else {
                e_prev = energy;
            }
        }
        Self::MAX_ITERATIONS
    }
}

/// Copies what fits of `src` into `dst`; 0 iterations.
fn copy(src: &[f32], dst: &mut [f32]) -> usize {
    let m = src.len().min(dst.len());
    dst[..m].copy_from_slice(&src[..m]);
    0
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic standard normal draws (Box–Muller on a 64-bit LCG).
    fn normals(n: usize, mut state: u64) -> Vec<f32> {
        let mut uniform = move || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((state >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        (0..n).map(|_| ((-2.0 * uniform().ln()).sqrt() * (std::f64::consts::TAU * uniform()).cos()) as f32).collect()
    }

    #[test]
    fn noise_sigma_recovers_white_noise_and_ignores_ramps() {
        let (w, h) = (96, 64);
        for sigma in [0.01f32, 0.05] {
            // a linear ramp plus noise: the mask cancels the ramp
            let plane: Vec<f32> = normals(w * h, 7)
                .iter()
                .enumerate()
                .map(|(i, z)| 0.2 + 0.003 * (i % w) as f32 + 0.002 * (i / w) as f32 + sigma * z)
                .collect();
            let est = noise_sigma(&plane, w, h);
            assert!((est / sigma - 1.0).abs() < 0.1, "sigma {sigma}: estimated {est}");
        }
        let ramp: Vec<f32> = (0..w * h).map(|i| 0.001 * (i % w) as f32).collect();
        assert!(noise_sigma(&ramp, w, h) < 1e-5);
        assert_eq!(noise_sigma(&[0.5; 4], 2, 2), 0.0);
        assert_eq!(noise_sigma(&[0.5; 8], 3, 3), 0.0, "wrong length");
    }

    #[test]
    fn tv_denoising_brings_a_noisy_step_closer_to_the_clean_one() {
        let (w, h) = (40, 30);
        let clean: Vec<f32> = (0..w * h).map(|i| if i % w < w / 2 { 0.2 } else { 0.7 }).collect();
        let noisy: Vec<f32> = clean.iter().zip(normals(w * h, 3)).map(|(c, z)| c + 0.05 * z).collect();
        let mut out = vec![0.0; w * h];
        let mut tv = TvDenoiser::new();
        let iterations = tv.denoise(&noisy, w, h, 0.1, &mut out);
        assert!(iterations > 1 && iterations <= TvDenoiser::MAX_ITERATIONS);
        let rms = |a: &[f32]| (a.iter().zip(&clean).map(|(x, c)| (x - c).powi(2)).sum::<f32>() / (w * h) as f32).sqrt();
        assert!(rms(&out) < 0.5 * rms(&noisy), "denoised rms {} vs noisy {}", rms(&out), rms(&noisy));
        // the edge survives: the two halves stay apart
        let mean = |x0: usize, x1: usize| {
            (0..h).flat_map(|y| (x0..x1).map(move |x| (x, y))).map(|(x, y)| out[y * w + x]).sum::<f32>()
                / ((x1 - x0) * h) as f32
        };
        assert!(mean(w / 2, w) - mean(0, w / 2) > 0.4);
        // the mean is kept (TV denoising preserves it)
        let (m_in, m_out) = (noisy.iter().sum::<f32>(), out.iter().sum::<f32>());
        assert!((m_in - m_out).abs() / (w * h) as f32 <= 1e-5);
    }

    #[test]
    fn tv_denoising_leaves_constant_planes_and_refuses_bad_weights() {
        let mut tv = TvDenoiser::new();
        let flat = vec![0.4f32; 12];
        let mut out = vec![0.0; 12];
        assert_eq!(tv.denoise(&flat, 4, 3, 0.1, &mut out), 1);
        assert_eq!(out, flat);
        let noisy: Vec<f32> = normals(12, 1);
        for weight in [0.0, -1.0, f32::NAN, f32::INFINITY] {
            out.fill(9.0);
            assert_eq!(tv.denoise(&noisy, 4, 3, weight, &mut out), 0);
            assert_eq!(out, noisy);
        }
        // mismatched sizes: no panic, a copy of what fits
        let mut short = vec![0.0; 5];
        assert_eq!(tv.denoise(&noisy, 4, 3, 0.1, &mut short), 0);
        assert_eq!(short, noisy[..5]);
        assert_eq!(tv.denoise_weighted(&noisy, 4, 3, &[0.1; 5], &mut out), 0);
        assert_eq!(out, noisy);
    }

    /// A uniform weight per pixel is the constant weight; a larger weight on one half smooths
    /// that half more, and a zero weight leaves its pixels alone.
    #[test]
    fn weighted_tv_smooths_where_the_weight_is() {
        let (w, h) = (32, 24);
        let noisy: Vec<f32> = normals(w * h, 5).iter().map(|z| 0.5 + 0.05 * z).collect();
        let mut tv = TvDenoiser::new();
        let (mut constant, mut uniform) = (vec![0.0; w * h], vec![0.0; w * h]);
        let a = tv.denoise(&noisy, w, h, 0.08, &mut constant);
        let b = tv.denoise_weighted(&noisy, w, h, &vec![0.08; w * h], &mut uniform);
        assert_eq!((a, &constant), (b, &uniform));
        let left_heavy: Vec<f32> = (0..w * h).map(|i| if i % w < w / 2 { 0.1 } else { 0.01 }).collect();
        let mut out = vec![0.0; w * h];
        tv.denoise_weighted(&noisy, w, h, &left_heavy, &mut out);
        let spread = |x0: usize, x1: usize, img: &[f32]| {
            let v: Vec<f32> = (0..h).flat_map(|y| (x0 + 1..x1 - 1).map(move |x| y * w + x)).map(|i| img[i]).collect();
            let m = v.iter().sum::<f32>() / v.len() as f32;
            (v.iter().map(|x| (x - m).powi(2)).sum::<f32>() / v.len() as f32).sqrt()
        };
        assert!(spread(0, w / 2, &out) < 0.5 * spread(w / 2, w, &out), "the heavy half is smoother");
        let zero: Vec<f32> = vec![0.0; w * h];
        tv.denoise_weighted(&noisy, w, h, &zero, &mut out);
        let moved = out.iter().zip(&noisy).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(moved < 1e-6, "zero weights moved a pixel by {moved}");
    }
}
