//! The network: hash encoding → density MLP (64 wide, 1 hidden, 16 outputs, σ = exp of the
//! first) → color MLP on [density outputs, SH(direction)] (64 wide, 2 hidden, sigmoid), and the
//! water (medium) color, a sigmoid of a linear map of SH(direction), and the medium's
//! per-channel attenuation and backscatter (see [`crate::composite`]), each `exp` of a
//! parameter. The medium is global (one value per channel for the whole scene, as in
//! SeaThru-NeRF's water of one type); its color depends on the viewing direction (light from
//! above is brighter than from below).
//!
//! All parameters live in one flat vector:
//! `[hash table | density MLP | color MLP | water | medium | keyframe exposures]`.

use crate::composite::{Medium, MediumGrad};
use crate::hashgrid::{HashGrid, HashGridConfig, HashGridError};
use crate::mlp::Mlp;
use crate::real::Real;
use crate::sh::{self, SH_DIM};
use uw_common::Rng;

/// Largest ln of an exposure gain (either sign): gains stay within ×/÷ 20.
pub const MAX_LOG_EXPOSURE: f32 = 3.0;

/// Width of the hidden layers.
pub const WIDTH: usize = 64;
/// Outputs of the density MLP (the first is log-density).
pub const DENSITY_OUT: usize = 16;
/// Largest log-density; σ = exp(min(x, MAX_LOG_DENSITY)) stays finite in f32.
pub const MAX_LOG_DENSITY: f64 = 15.0;
/// Medium parameters: ln β_a per channel, then ln β_b.
pub const MEDIUM_PARAMS: usize = 6;
/// Largest medium coefficient (per metre): murkier water than any a camera sees through.
pub const MAX_MEDIUM_COEFFICIENT: f64 = 10.0;
/// Medium coefficient (per metre) of the untrained model.
pub const INITIAL_MEDIUM_COEFFICIENT: f64 = 0.1;

/// The network's structure and where each part's parameters sit.
#[derive(Debug, Clone)]
pub struct Model {
    /// Position encoding.
    pub grid: HashGrid,
    /// Encoding → 16 outputs.
    pub density: Mlp,
    /// [density outputs, SH] → rgb.
    pub color: Mlp,
    /// Added to the first density output before the exponential: ln of the density (per
    /// metre) of the untrained field.
    pub log_density_offset: f64,
    /// Whether the medium is modelled (else its coefficients are held at zero: plain
    /// compositing with the water color as background).
    pub medium: bool,
    /// Keyframe exposure slots: 3 parameters each (ln of the per-channel gain), after the
    /// medium's; 0 = no exposure term.
    pub exposure_slots: usize,
}

/// Per-sample work buffers of a batch (reused between batches; they only grow).
#[derive(Debug, Default, Clone)]
pub struct Activations<T> {
    /// Encoded positions, feature-major (L·F × n).
    pub enc: Vec<T>,
    /// Density MLP hidden activations.
    pub dens_hidden: Vec<T>,
    /// Density MLP outputs, n × 16.
    pub dens_out: Vec<T>,
    /// Color MLP input, n × 32.
    pub col_in: Vec<T>,
    /// Color MLP hidden activations.
    pub col_hidden: Vec<T>,
    /// Color MLP linear output, n × 3.
    pub col_out: Vec<T>,
    /// σ per sample.
    pub sigma: Vec<T>,
    /// Color per sample.
    pub rgb: Vec<[T; 3]>,
    /// Backward scratch.
    pub scratch: Vec<T>,
    /// Gradient of the color MLP input.
    pub d_col_in: Vec<T>,
    /// Gradient of the density outputs.
    pub d_dens_out: Vec<T>,
    /// Gradient of the color MLP output.
    pub d_col_out: Vec<T>,
    /// Weight of each hash-grid level's features (coarse-to-fine annealing, BARF); empty: all
    /// ones. Set by the caller before each forward.
    pub level_weights: Vec<T>,
    /// Weight of the colour network's view-direction terms beyond the constant one
    /// ([`crate::poses::Annealing::view`]); None: 1. Set likewise.
    pub view_weight: Option<T>,
}

/// Scales each level's block of `block` values of a feature-major encoding (or its gradient)
/// by its weight; nothing for no weights.
fn weigh_levels<T: Real>(weights: &[T], block: usize, enc: &mut [T]) {
    for (level, &w) in weights.iter().enumerate() {
        if w != T::one() {
            enc.get_mut(level * block..(level + 1) * block).into_iter().flatten().for_each(|v| *v = *v * w);
        }
    }
}

fn grow<T: Real>(v: &mut Vec<T>, n: usize) {
    if v.len() < n {
        v.resize(n, T::zero());
    }
}

impl Model {
    /// The model of a hash-grid configuration whose untrained field has about
    /// `initial_density` per metre (a metric scene needs a thin start: Instant-NGP's σ ≈ 1 per
    /// scene unit would be a fog of 1/m here, opaque within a few metres).
    pub fn new(grid: &HashGridConfig, initial_density: f64) -> Result<Self, HashGridError> {
        if !(initial_density.is_finite() && initial_density > 0.0) {
            return Err(HashGridError::Invalid("initial_density must be > 0"));
        }
        let grid = HashGrid::new(grid)?;
        let density = Mlp::new(&[grid.output_dim(), WIDTH, DENSITY_OUT]);
        let color = Mlp::new(&[DENSITY_OUT + SH_DIM, WIDTH, WIDTH, 3]);
        Ok(Model { grid, density, color, log_density_offset: initial_density.ln(), medium: true, exposure_slots: 0 })
    }
    /// Offset of the density MLP's weights.
    pub fn density_offset(&self) -> usize {
        self.grid.param_count()
    }
    /// Offset of the color MLP's weights.
    pub fn color_offset(&self) -> usize {
        self.density_offset() + self.density.param_count()
    }
    /// Offset of the water color weights (SH_DIM × 3).
    pub fn water_offset(&self) -> usize {
        self.color_offset() + self.color.param_count()
    }
    /// Offset of the medium parameters ([`MEDIUM_PARAMS`]).
    pub fn medium_offset(&self) -> usize {
        self.water_offset() + SH_DIM * 3
    }
    /// Offset of the keyframe exposures (3 × [`Model::exposure_slots`]).
    pub fn exposure_offset(&self) -> usize {
        self.medium_offset() + MEDIUM_PARAMS
    }
    /// All parameters.
    pub fn param_count(&self) -> usize {
        self.exposure_offset() + 3 * self.exposure_slots
    }
    /// The exposure slot a ray's `slot` refers to, if the model has it.
    #[inline]
    pub fn exposure_slot(&self, slot: Option<u32>) -> Option<usize> {
        slot.map(|s| s as usize).filter(|&s| s < self.exposure_slots)
    }
    /// Per-channel gain of an exposure slot (ones without one).
    #[inline]
    pub fn exposure_gain<T: Real>(&self, params: &[T], slot: Option<usize>) -> [T; 3] {
        match slot {
            Some(s) => std::array::from_fn(|c| params[self.exposure_offset() + 3 * s + c].exp()),
            None => [T::one(); 3],
        }
    }
    /// Parameters outside the hash table (dense part, updated every step).
    pub fn dense_range(&self) -> std::ops::Range<usize> {
        self.density_offset()..self.param_count()
    }
    /// Multiply-adds per sample of the forward pass through both MLPs.
    pub fn mlp_macs(&self) -> usize {
        self.density.macs() + self.color.macs()
    }

    /// Initial parameters: hash table uniform in ±1e-4 (Instant-NGP), Glorot MLPs, a mid-grey
    /// water color.
    pub fn init<T: Real>(&self, seed: u64) -> Vec<T> {
        let mut p = vec![T::zero(); self.param_count()];
        let mut rng = Rng::new(seed, 11);
        for v in &mut p[..self.grid.param_count()] {
            *v = T::c(rng.range(-1e-4, 1e-4));
        }
        let (d, c, w) = (self.density_offset(), self.color_offset(), self.water_offset());
        self.density.init(&mut rng, &mut p[d..c]);
        self.color.init(&mut rng, &mut p[c..w]);
        for v in &mut p[self.medium_offset()..self.exposure_offset()] {
            *v = T::c(INITIAL_MEDIUM_COEFFICIENT.ln());
        }
        p
    }

    /// Holds the exposures' mean at 0 (the gains' geometric mean at 1) per channel over the
    /// slots `in_use`, and each within ±[`MAX_LOG_EXPOSURE`]: the scene's brightness and the
    /// keyframes' common exposure would otherwise trade freely. Slots not in use are left alone.
    pub fn center_exposures(&self, params: &mut [f32], in_use: &[bool]) {
        let o = self.exposure_offset();
        let slots = self.exposure_slots.min(in_use.len());
        let exp = &mut params[o..o + 3 * slots];
        let used = in_use[..slots].iter().filter(|&&u| u).count();
        if used == 0 {
            return;
        }
        for c in 0..3 {
            let mean = (0..slots).filter(|&s| in_use[s]).map(|s| exp[3 * s + c]).sum::<f32>() / used as f32;
            for s in (0..slots).filter(|&s| in_use[s]) {
                exp[3 * s + c] = (exp[3 * s + c] - mean).clamp(-MAX_LOG_EXPOSURE, MAX_LOG_EXPOSURE);
            }
        }
    }

    /// The medium of the parameters (clear when the model has none).
    pub fn medium_of<T: Real>(&self, params: &[T]) -> Medium<T> {
        if !self.medium {
            return Medium::clear();
        }
        medium_from(&params[self.medium_offset()..self.medium_offset() + MEDIUM_PARAMS])
    }

    /// Adds the gradient of the medium parameters for `grad` (of the coefficients) to
    /// `grad_medium` ([`MEDIUM_PARAMS`] values); nothing when the model has no medium.
    pub fn medium_backward<T: Real>(&self, params: &[T], grad: &MediumGrad<T>, grad_medium: &mut [T]) {
        if !self.medium {
            return;
        }
        let m = self.medium_of(params);
        let raw = &params[self.medium_offset()..self.medium_offset() + MEDIUM_PARAMS];
        let coefs = m.attenuation.iter().chain(&m.backscatter);
        let grads = grad.attenuation.iter().chain(&grad.backscatter);
        for (((g, &c), &d), &x) in grad_medium.iter_mut().zip(coefs).zip(grads).zip(raw) {
            if x < T::c(MAX_MEDIUM_COEFFICIENT.ln()) {
                *g = *g + d * c;
            }
        }
    }

    /// Makes the buffers hold `n` samples.
    pub fn reserve<T: Real>(&self, a: &mut Activations<T>, n: usize) {
        grow(&mut a.enc, n * self.grid.output_dim());
        grow(&mut a.dens_hidden, n * self.density.hidden_dim());
        grow(&mut a.dens_out, n * DENSITY_OUT);
        grow(&mut a.col_in, n * (DENSITY_OUT + SH_DIM));
        grow(&mut a.col_hidden, n * self.color.hidden_dim());
        grow(&mut a.col_out, n * 3);
        grow(&mut a.sigma, n);
        if a.rgb.len() < n {
            a.rgb.resize(n, [T::zero(); 3]);
        }
        grow(&mut a.scratch, 2 * n * WIDTH.max(self.grid.output_dim()).max(DENSITY_OUT + SH_DIM));
        grow(&mut a.d_col_in, n * (DENSITY_OUT + SH_DIM));
        grow(&mut a.d_dens_out, n * DENSITY_OUT);
        grow(&mut a.d_col_out, n * 3);
    }

    /// σ of `n` positions only (hash grid + density MLP), e.g. for the occupancy grid.
    pub fn density_forward<T: Real>(&self, params: &[T], positions: &[[T; 3]], a: &mut Activations<T>) {
        let n = positions.len();
        self.reserve(a, n);
        self.grid.encode(&params[..self.grid.param_count()], positions, &mut a.enc);
        weigh_levels(&a.level_weights, self.grid.features() * n, &mut a.enc);
        let dp = &params[self.density_offset()..self.color_offset()];
        self.density.forward(dp, &a.enc, true, n, &mut a.dens_hidden, &mut a.dens_out);
        for i in 0..n {
            a.sigma[i] = log_density_to_sigma(a.dens_out[i * DENSITY_OUT] + T::c(self.log_density_offset));
        }
    }

    /// σ and color of `n` samples at `positions` seen along unit `dirs`.
    pub fn forward<T: Real>(&self, params: &[T], positions: &[[T; 3]], dirs: &[[T; 3]], a: &mut Activations<T>) {
        let n = positions.len();
        self.density_forward(params, positions, a);
        let w = DENSITY_OUT + SH_DIM;
        for i in 0..n {
            let row = &mut a.col_in[i * w..(i + 1) * w];
            row[..DENSITY_OUT].copy_from_slice(&a.dens_out[i * DENSITY_OUT..(i + 1) * DENSITY_OUT]);
            sh::encode(&dirs[i], &mut row[DENSITY_OUT..]);
            if let Some(w) = a.view_weight {
                row[DENSITY_OUT + 1..].iter_mut().for_each(|v| *v = *v * w);
            }
        }
        let cp = &params[self.color_offset()..self.water_offset()];
        self.color.forward(cp, &a.col_in, false, n, &mut a.col_hidden, &mut a.col_out);
        for i in 0..n {
            for k in 0..3 {
                a.rgb[i][k] = sigmoid(a.col_out[i * 3 + k]);
            }
        }
    }

    /// Backward of [`Model::forward`] for the gradients `d_sigma`, `d_rgb`: adds the MLP weight
    /// gradients to `grad_dense` (the parameters from [`Model::density_offset`] on) and writes the encoding gradient to
    /// `d_enc` (n × L·F). The hash table's gradient is left to [`HashGrid::backward_level`].
    pub fn backward<T: Real>(
        &self,
        params: &[T],
        n: usize,
        d_sigma: &[T],
        d_rgb: &[[T; 3]],
        a: &mut Activations<T>,
        grad_dense: &mut [T],
        d_enc: &mut [T],
    ) {
        for i in 0..n {
            for k in 0..3 {
                let s = a.rgb[i][k];
                a.d_col_out[i * 3 + k] = d_rgb[i][k] * s * (T::one() - s);
            }
        }
        let (d, c, w) = (self.density_offset(), self.color_offset(), self.water_offset());
        let (g_dens, g_rest) = grad_dense[..w - d].split_at_mut(c - d);
        self.color.backward(
            &params[c..w],
            &a.col_in,
            false,
            &a.col_hidden,
            n,
            &a.d_col_out,
            g_rest,
            Some(&mut a.d_col_in),
            &mut a.scratch,
        );
        let cw = DENSITY_OUT + SH_DIM;
        for i in 0..n {
            let dst = &mut a.d_dens_out[i * DENSITY_OUT..(i + 1) * DENSITY_OUT];
            dst.copy_from_slice(&a.d_col_in[i * cw..i * cw + DENSITY_OUT]);
            let x = a.dens_out[i * DENSITY_OUT] + T::c(self.log_density_offset);
            if x < T::c(MAX_LOG_DENSITY) {
                dst[0] = dst[0] + d_sigma[i] * a.sigma[i];
            }
        }
        self.density.backward(
            &params[d..c],
            &a.enc,
            true,
            &a.dens_hidden,
            n,
            &a.d_dens_out,
            g_dens,
            Some(d_enc),
            &mut a.scratch,
        );
        weigh_levels(&a.level_weights, self.grid.features() * n, d_enc);
    }

    /// Water color seen along the unit direction `dir`, and its SH encoding (for the backward).
    pub fn water<T: Real>(&self, params: &[T], dir: &[T; 3]) -> ([T; 3], [T; SH_DIM]) {
        let mut shv = [T::zero(); SH_DIM];
        sh::encode(dir, &mut shv);
        (water_of_sh(&params[self.water_offset()..self.water_offset() + SH_DIM * 3], &shv), shv)
    }

    /// Adds the gradient of the water weights for `d_water` (gradient of the water color) to
    /// `grad_water` (SH_DIM × 3 values).
    pub fn water_backward<T: Real>(color: &[T; 3], shv: &[T; SH_DIM], d_water: &[T; 3], grad_water: &mut [T]) {
        for k in 0..3 {
            let dl = d_water[k] * color[k] * (T::one() - color[k]);
            for j in 0..SH_DIM {
                grad_water[j * 3 + k] = grad_water[j * 3 + k] + shv[j] * dl;
            }
        }
    }
}

/// Water color of its SH_DIM × 3 weights (from [`Model::water_offset`]) along the unit
/// direction `dir`; mid-grey when fewer weights are given.
pub fn water_from<T: Real>(weights: &[T], dir: &[T; 3]) -> [T; 3] {
    let mut shv = [T::zero(); SH_DIM];
    sh::encode(dir, &mut shv);
    match weights.get(..SH_DIM * 3) {
        Some(w) => water_of_sh(w, &shv),
        None => [T::c(0.5); 3],
    }
}

fn water_of_sh<T: Real>(w: &[T], shv: &[T; SH_DIM]) -> [T; 3] {
    std::array::from_fn(|k| sigmoid((0..SH_DIM).map(|j| shv[j] * w[j * 3 + k]).sum::<T>()))
}

/// The medium of its [`MEDIUM_PARAMS`] raw parameters (the last ones of the model).
pub fn medium_from<T: Real>(raw: &[T]) -> Medium<T> {
    let coef = |i: usize| raw.get(i).map_or(T::zero(), |&x| x.min(T::c(MAX_MEDIUM_COEFFICIENT.ln())).exp());
    Medium { attenuation: [coef(0), coef(1), coef(2)], backscatter: [coef(3), coef(4), coef(5)] }
}

/// σ = exp(min(x, MAX_LOG_DENSITY)).
#[inline]
pub fn log_density_to_sigma<T: Real>(x: T) -> T {
    x.min(T::c(MAX_LOG_DENSITY)).exp()
}

#[inline]
fn sigmoid<T: Real>(x: T) -> T {
    T::one() / (T::one() + (-x).exp())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::composite;

    /// Loss of a few rays through the whole model (encoding, both MLPs, SH, water, compositing,
    /// Huber) and its analytic gradient, in f64.
    #[test]
    fn whole_model_gradient_matches_finite_differences() {
        let cfg = HashGridConfig {
            levels: 3,
            features_per_level: 2,
            log2_table_size: 6,
            base_resolution: 4.0,
            max_resolution: 16.0,
            scene_scale_m: 1.0,
        };
        let model = Model::new(&cfg, 0.5).unwrap();
        let mut params = model.init::<f64>(5);
        // a murky medium, so that its terms matter
        for (i, v) in params[model.medium_offset()..].iter_mut().enumerate() {
            *v = (0.3 + 0.2 * i as f64).ln();
        }
        // larger table values than the init so that densities and colors vary
        let mut rng = Rng::new(9, 0);
        for p in &mut params[..model.grid.param_count()] {
            *p = rng.range(-1.0, 1.0);
        }
        let rays = 3;
        let per_ray = 6;
        let mut pos = Vec::new();
        let mut dirs = Vec::new();
        let mut ts = Vec::new();
        for r in 0..rays {
            let d = [0.3 * r as f64 - 0.3, 0.2, 0.9];
            let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            let d = [d[0] / n, d[1] / n, d[2] / n];
            for k in 0..per_ray {
                let t = 0.2 + 0.1 * k as f64;
                pos.push([d[0] * t, d[1] * t, d[2] * t]);
                dirs.push(d);
                ts.push(t);
            }
        }
        let dt = vec![0.1; rays * per_ray];
        let targets = [[0.2, 0.5, 0.7], [0.9, 0.1, 0.3], [0.4, 0.4, 0.4]];
        let delta = 0.1;
        // all levels, then the coarse-to-fine annealing's weights (the finest level off)
        for (weights, view_weight) in [(vec![], None), (vec![1.0, 0.4, 0.0], Some(0.3))] {
            let loss_and_grad = |p: &[f64], want_grad: bool| {
                let mut a = Activations { level_weights: weights.clone(), view_weight, ..Default::default() };
                model.forward(p, &pos, &dirs, &mut a);
                let n = pos.len();
                let mut d_sigma = vec![0.0; n];
                let mut d_rgb = vec![[0.0; 3]; n];
                let mut grad = vec![0.0; model.param_count()];
                let mut loss = 0.0;
                for r in 0..rays {
                    let s = r * per_ray..(r + 1) * per_ray;
                    let (water, shv) = model.water(p, &dirs[r * per_ray]);
                    let medium = model.medium_of(p);
                    let out = composite::forward(
                        &a.sigma[s.clone()],
                        &a.rgb[s.clone()],
                        &ts[s.clone()],
                        &dt[s.clone()],
                        &medium,
                        &water,
                        20.0,
                        0.0,
                    );
                    let mut dc = [0.0; 3];
                    for c in 0..3 {
                        let (l, g) = composite::huber(out.rgb[c] - targets[r][c], delta);
                        loss += l;
                        dc[c] = g;
                    }
                    let mg = composite::backward(
                        &a.sigma[s.clone()],
                        &a.rgb[s.clone()],
                        &ts[s.clone()],
                        &dt[s.clone()],
                        &medium,
                        &water,
                        &out,
                        &dc,
                        0.0,
                        &mut d_sigma[s.clone()],
                        &mut d_rgb[s],
                    );
                    let wo = model.water_offset();
                    Model::water_backward(&water, &shv, &mg.water, &mut grad[wo..wo + SH_DIM * 3]);
                    let mo = model.medium_offset();
                    model.medium_backward(p, &mg, &mut grad[mo..]);
                }
                if want_grad {
                    let mut d_enc = vec![0.0; n * model.grid.output_dim()];
                    let split = model.density_offset();
                    let (gg, gd) = grad.split_at_mut(split);
                    model.backward(p, n, &d_sigma, &d_rgb, &mut a, gd, &mut d_enc);
                    for (l, chunk) in gg.chunks_mut(model.grid.level_params()).enumerate() {
                        model.grid.backward_level(l, &pos, &d_enc, chunk);
                    }
                }
                (loss, grad)
            };
            let (_, grad) = loss_and_grad(&params, true);
            let mut checked = 0;
            let h = 1e-6;
            let nonzero: Vec<usize> = (0..params.len()).filter(|&i| grad[i] != 0.0).collect();
            assert!(nonzero.len() > 100, "too few gradients: {}", nonzero.len());
            // every part: some hash entries, density MLP, color MLP, water
            let picks = nonzero
                .iter()
                .copied()
                .step_by(nonzero.len() / 60 + 1)
                .chain([model.water_offset() + 1, model.color_offset() + 5])
                .chain(model.medium_offset()..model.param_count());
            for i in picks {
                let mut p = params.clone();
                p[i] += h;
                let up = loss_and_grad(&p, false).0;
                p[i] -= 2.0 * h;
                let fd = (up - loss_and_grad(&p, false).0) / (2.0 * h);
                let tol = 1e-6 + 1e-4 * fd.abs();
                assert!((fd - grad[i]).abs() < tol, "param {i}: fd {fd} vs analytic {}", grad[i]);
                checked += 1;
            }
            assert!(checked > 40);
            if !weights.is_empty() {
                let finest = model.grid.level_params() * 2..model.grid.param_count();
                assert!(grad[finest].iter().all(|&g| g == 0.0), "a level weighted 0 learns nothing");
            }
        }
    }
}
