//! Bayesian Retinex decomposition of lightness (after Zhuang et al. 2021), solved at reduced
//! resolution.
//!
//! The lightness `L` (in [0, 1]) is split into reflectance `R` and illumination `I`,
//! `L ≈ I·R`, by minimizing
//!
//! `‖R − L/I‖² + α(‖∇R‖₁ + ‖ΔR‖₁) + ‖I − L/R‖² + β(‖∇I‖² + ‖ΔI‖²)`
//!
//! alternately: the R step is one split-Bregman (ADMM) iteration with the ℓ1 terms split off
//! and the quadratic part solved in closed form by FFT; the I step is a closed-form FFT solve
//! (a Tikhonov smoothing of `L/R` with 1st- and 2nd-order gradient penalties), followed by
//! `L ≤ I ≤ 1`. FFTs run on the mirror-extended image (2w × 2h), so the periodic solve has
//! no seams at the borders (the same as a DCT with Neumann boundaries).
//!
//! Only the illumination is kept: it is smooth, so solving at a few hundred pixels across and
//! upsampling loses nothing, and the caller recombines at full resolution with its own
//! full-resolution `L` (`R = L / I`), so no detail is lost. Gamma adjustment (paper eq. 6):
//! `I_e = W·(I/W)^{1/γ}` with `W = 1`, and eq. 7: `L_e = I_e·R`.

use rustfft::num_complex::Complex32;
use rustfft::{Fft, FftPlanner};
use std::sync::Arc;

/// Solver parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RetinexParams {
    /// Weight α of the ℓ1 gradient priors on R.
    pub alpha: f32,
    /// Weight β of the ℓ2 gradient priors on I (in low-resolution pixel units).
    pub beta: f32,
    /// ADMM penalty ρ.
    pub rho: f32,
    /// Alternating iterations.
    pub iterations: usize,
}

struct Fft2 {
    w: usize,
    h: usize,
    row_f: Arc<dyn Fft<f32>>,
    row_i: Arc<dyn Fft<f32>>,
    col_f: Arc<dyn Fft<f32>>,
    col_i: Arc<dyn Fft<f32>>,
    scratch: Vec<Complex32>,
    transposed: Vec<Complex32>,
}

impl Fft2 {
    fn new(w: usize, h: usize) -> Self {
        let mut p = FftPlanner::new();
        let (row_f, row_i, col_f, col_i) =
            (p.plan_fft_forward(w), p.plan_fft_inverse(w), p.plan_fft_forward(h), p.plan_fft_inverse(h));
        let scratch_len =
            [&row_f, &row_i, &col_f, &col_i].iter().map(|f| f.get_inplace_scratch_len()).max().unwrap_or(0);
        Fft2 {
            w,
            h,
            row_f,
            row_i,
            col_f,
            col_i,
            scratch: vec![Complex32::default(); scratch_len],
            transposed: vec![Complex32::default(); w * h],
        }
    }

    fn transform(&mut self, data: &mut [Complex32], forward: bool) {
        let (w, h) = (self.w, self.h);
        let (rows, cols) = if forward { (&self.row_f, &self.col_f) } else { (&self.row_i, &self.col_i) };
        rows.process_with_scratch(data, &mut self.scratch);
        for y in 0..h {
            for x in 0..w {
                self.transposed[x * h + y] = data[y * w + x];
            }
        }
        cols.process_with_scratch(&mut self.transposed, &mut self.scratch);
        for x in 0..w {
            for y in 0..h {
                data[y * w + x] = self.transposed[x * h + y];
            }
        }
    }
}

/// The solver with its buffers and temporal state.
#[derive(Default)]
pub struct Retinex {
    w: usize,
    h: usize,
    fft: Option<Fft2>,
    k_grad: Vec<f32>,
    k_lap: Vec<f32>,
    l: Vec<f32>,
    illum: Vec<f32>,
    refl: Vec<f32>,
    d: [Vec<f32>; 3],
    b: [Vec<f32>; 3],
    tmp: [Vec<f32>; 3],
    spec: Vec<Complex32>,
    state: Vec<f32>,
    has_state: bool,
}

impl std::fmt::Debug for Retinex {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Retinex").field("w", &self.w).field("h", &self.h).field("has_state", &self.has_state).finish()
    }
}

impl Retinex {
    /// Forgets the temporal state.
    pub fn reset(&mut self) {
        self.has_state = false;
    }

    fn prepare(&mut self, w: usize, h: usize) {
        if self.w == w && self.h == h && self.fft.is_some() {
            return;
        }
        self.w = w;
        self.h = h;
        let (pw, ph) = (2 * w, 2 * h);
        let n = pw * ph;
        self.fft = Some(Fft2::new(pw, ph));
        self.k_grad = vec![0.0; n];
        self.k_lap = vec![0.0; n];
        for ky in 0..ph {
            let cy = (std::f32::consts::TAU * ky as f32 / ph as f32).cos();
            for kx in 0..pw {
                let cx = (std::f32::consts::TAU * kx as f32 / pw as f32).cos();
                self.k_grad[ky * pw + kx] = (2.0 - 2.0 * cx) + (2.0 - 2.0 * cy);
                let lap = (2.0 * cx - 2.0) + (2.0 * cy - 2.0);
                self.k_lap[ky * pw + kx] = lap * lap;
            }
        }
        for v in [&mut self.l, &mut self.illum, &mut self.refl] {
            *v = vec![0.0; n];
        }
        for v in self.d.iter_mut().chain(self.b.iter_mut()).chain(self.tmp.iter_mut()) {
            *v = vec![0.0; n];
        }
        self.spec = vec![Complex32::default(); n];
        self.state = vec![0.0; w * h];
        self.has_state = false;
    }

    /// Decomposes the low-resolution lightness `l` (`w × h`, values in [0, 1]) and returns the
    /// illumination (`w × h`), blended with the previous frames' by `weight` (1 = stateless).
    pub fn illumination(&mut self, params: &RetinexParams, l: &[f32], w: usize, h: usize, weight: f32) -> &[f32] {
        self.prepare(w, h);
        let (pw, ph) = (2 * w, 2 * h);
        // mirror-extend L
        for y in 0..ph {
            let sy = if y < h { y } else { 2 * h - 1 - y };
            for x in 0..pw {
                let sx = if x < w { x } else { 2 * w - 1 - x };
                self.l[y * pw + x] = l[sy * w + sx].clamp(0.0, 1.0);
            }
        }
        // start: I = L smoothed (one I step with R = 1), R = L / I
        for v in self.refl.iter_mut() {
            *v = 1.0;
        }
        for d in self.d.iter_mut().chain(self.b.iter_mut()) {
            d.fill(0.0);
        }
        self.solve_illumination(params.beta);
        for _ in 0..params.iterations.max(1) {
            self.solve_reflectance(params);
            self.solve_illumination(params.beta);
        }
        // crop and blend with the state
        let blend = if self.has_state { weight.clamp(0.0, 1.0) } else { 1.0 };
        for y in 0..h {
            for x in 0..w {
                let s = &mut self.state[y * w + x];
                let new = self.illum[y * pw + x];
                *s = if blend >= 1.0 { new } else { *s + blend * (new - *s) };
            }
        }
        self.has_state = true;
        &self.state
    }

    fn solve_illumination(&mut self, beta: f32) {
        let Some(fft) = self.fft.as_mut() else { return };
        for ((s, l), r) in self.spec.iter_mut().zip(&self.l).zip(&self.refl) {
            *s = Complex32::new(l / r.max(1e-3), 0.0);
        }
        fft.transform(&mut self.spec, true);
        let n = self.spec.len() as f32;
        for ((s, g), q) in self.spec.iter_mut().zip(&self.k_grad).zip(&self.k_lap) {
            *s /= (1.0 + beta * (g + q)) * n;
        }
        fft.transform(&mut self.spec, false);
        for ((i, s), l) in self.illum.iter_mut().zip(&self.spec).zip(&self.l) {
            *i = s.re.clamp(l.max(1e-3), 1.0);
        }
    }

    fn solve_reflectance(&mut self, p: &RetinexParams) {
        let (pw, ph) = (2 * self.w, 2 * self.h);
        let idx = |x: usize, y: usize| y * pw + x;
        // adjoint of the split operators applied to (d − b)
        let [t0, t1, t2] = &mut self.tmp;
        for i in 0..pw * ph {
            t0[i] = self.d[0][i] - self.b[0][i];
            t1[i] = self.d[1][i] - self.b[1][i];
            t2[i] = self.d[2][i] - self.b[2][i];
        }
        for y in 0..ph {
            let (ym, yp) = ((y + ph - 1) % ph, (y + 1) % ph);
            for x in 0..pw {
                let (xm, xp) = ((x + pw - 1) % pw, (x + 1) % pw);
                let i = idx(x, y);
                // Dxᵀ v = v[x−1] − v[x]; Δ is symmetric
                let adj = (t0[idx(xm, y)] - t0[i])
                    + (t1[idx(x, ym)] - t1[i])
                    + (t2[idx(xp, y)] + t2[idx(xm, y)] + t2[idx(x, yp)] + t2[idx(x, ym)] - 4.0 * t2[i]);
                self.spec[i] = Complex32::new(self.l[i] / self.illum[i].max(1e-3) + p.rho * adj, 0.0);
            }
        }
        let Some(fft) = self.fft.as_mut() else { return };
        fft.transform(&mut self.spec, true);
        let n = self.spec.len() as f32;
        for ((s, g), q) in self.spec.iter_mut().zip(&self.k_grad).zip(&self.k_lap) {
            *s /= (1.0 + p.rho * (g + q)) * n;
        }
        fft.transform(&mut self.spec, false);
        for (r, s) in self.refl.iter_mut().zip(&self.spec) {
            *r = s.re.clamp(1e-3, 1.0);
        }
        // shrink and update the Bregman variables
        let thr = p.alpha / p.rho.max(1e-6);
        let shrink = |v: f32| v.signum() * (v.abs() - thr).max(0.0);
        for y in 0..ph {
            let (ym, yp) = ((y + ph - 1) % ph, (y + 1) % ph);
            for x in 0..pw {
                let (xm, xp) = ((x + pw - 1) % pw, (x + 1) % pw);
                let i = idx(x, y);
                let r = &self.refl;
                let grads = [
                    r[idx(xp, y)] - r[i],
                    r[idx(x, yp)] - r[i],
                    r[idx(xp, y)] + r[idx(xm, y)] + r[idx(x, yp)] + r[idx(x, ym)] - 4.0 * r[i],
                ];
                for (k, grad) in grads.into_iter().enumerate() {
                    let v = grad + self.b[k][i];
                    self.d[k][i] = shrink(v);
                    self.b[k][i] = v - self.d[k][i];
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: RetinexParams = RetinexParams { alpha: 0.005, beta: 2.0, rho: 1.0, iterations: 3 };

    #[test]
    fn illumination_is_smooth_and_bounds_lightness() {
        // a checkerboard texture (reflectance) under a left-to-right illumination ramp
        let (w, h) = (64, 48);
        let l: Vec<f32> = (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                let illum = 0.3 + 0.6 * x as f32 / w as f32;
                let refl = if (x / 4 + y / 4) % 2 == 0 { 1.0 } else { 0.5 };
                illum * refl
            })
            .collect();
        let mut r = Retinex::default();
        let i = r.illumination(&P, &l, w, h, 1.0).to_vec();
        for (iv, lv) in i.iter().zip(&l) {
            assert!(*iv >= *lv - 1e-4 && *iv <= 1.0);
        }
        // the illumination follows the ramp and not the checkerboard
        let col_mean = |x: usize| (0..h).map(|y| i[y * w + x]).sum::<f32>() / h as f32;
        assert!(col_mean(w - 8) > col_mean(8) + 0.25, "{} {}", col_mean(8), col_mean(w - 8));
        let tv_i: f32 = (1..w).map(|x| (i[20 * w + x] - i[20 * w + x - 1]).abs()).sum();
        let tv_l: f32 = (1..w).map(|x| (l[20 * w + x] - l[20 * w + x - 1]).abs()).sum();
        assert!(tv_i < 0.5 * tv_l, "illumination total variation {tv_i} vs lightness {tv_l}");
        assert!(i.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn degenerate_inputs_are_finite() {
        let mut r = Retinex::default();
        for (w, h) in [(1, 1), (2, 2), (5, 1)] {
            for v in [0.0f32, 1.0, 0.5] {
                let out = r.illumination(&P, &vec![v; w * h], w, h, 1.0);
                assert!(out.iter().all(|x| x.is_finite() && *x > 0.0 && *x <= 1.0), "{w}x{h} {v}");
            }
        }
    }
}
