//! The CPU backend: rayon over blocks of rays, each block marched, evaluated and
//! back-propagated in its own reused buffers; the hash table's gradient is scattered one level
//! per task (no atomics, no per-thread copies of the table); Adam skips hash entries whose
//! gradient is exactly zero (Instant-NGP), so a step costs what it touched plus one scan.

use rayon::prelude::*;

use crate::backend::{AdamStep, BackendError, BackendState, LossWeights, MediumView, NerfBackend, RayBatch, StepStats};
use crate::composite::{self, Accumulator, Medium, SurfaceDepth, huber};
use crate::march::{MarchConfig, RayMarch, Samples, march_ray};
use crate::model::{Activations, DENSITY_OUT, Model};
use crate::occupancy::OccupancyGrid;
use crate::poses::Annealing;
use crate::sh::{self, SH_DIM};

/// Rays per block of work.
pub const RAYS_PER_BLOCK: usize = 128;
/// Blocks rendered at once.
const RENDER_BLOCKS_PER_PASS: usize = 32;
/// Samples per ray and round when rendering: rays stop after the round in which the network's
/// transmittance falls below `min_transmittance`.
const RENDER_ROUND: usize = 24;
thread_local! {
    /// Activations of the block a thread works on: one set per worker thread, reused from
    /// block to block and step to step, so memory does not grow with the number of blocks.
    static SCRATCH: std::cell::RefCell<Activations<f32>> = std::cell::RefCell::new(Activations::default());
}

/// Runs `f` on the thread's activations, weighed by `annealing`.
fn with_scratch<R>(annealing: &Annealing, f: impl FnOnce(&mut Activations<f32>) -> R) -> R {
    SCRATCH.with(|s| {
        let acts = &mut s.borrow_mut();
        acts.level_weights.clear();
        acts.level_weights.extend_from_slice(&annealing.levels);
        acts.view_weight = annealing.view;
        f(acts)
    })
}

/// Points per block of a density query.
const POINTS_PER_BLOCK: usize = 4096;

#[derive(Debug, Default)]
struct Block {
    samples: Samples,
    d_sigma: Vec<f32>,
    d_rgb: Vec<[f32; 3]>,
    d_enc: Vec<f32>,
    /// Gradient of the parameters after the hash table.
    grad_dense: Vec<f32>,
    /// Pose gradients: per sample d loss / d position; per ray d loss / d origin, d direction.
    d_pos: Vec<[f32; 3]>,
    ray_grads: Vec<[f32; 6]>,
    /// Pose gradients: per ray, d loss / d (the water color's SH encoding of its direction).
    d_water_sh: Vec<[f32; SH_DIM]>,
    /// Rendering: marching state and transmittance per ray, and the rays live in a round.
    state: Vec<(RayMarch, Accumulator<f32>)>,
    live: Vec<usize>,
    loss: f64,
    sq_err: f64,
}

/// The CPU backend.
#[derive(Debug)]
pub struct CpuBackend {
    model: Model,
    params: Vec<f32>,
    grad: Vec<f32>,
    m: Vec<f32>,
    v: Vec<f32>,
    adam_step: u64,
    blocks: Vec<Block>,
    /// Exposure slots in use ([`NerfBackend::set_exposure_slots`]).
    exposure_in_use: Vec<bool>,
    /// The last step's per-ray pose gradients ([`NerfBackend::ray_gradients`]).
    ray_grads: Vec<[f32; 6]>,
}

impl CpuBackend {
    /// A backend with freshly initialized parameters.
    pub fn new(model: Model, seed: u64) -> Self {
        let params = model.init::<f32>(seed);
        let n = params.len();
        CpuBackend {
            model,
            params,
            grad: vec![0.0; n],
            m: vec![0.0; n],
            v: vec![0.0; n],
            adam_step: 0,
            blocks: Vec::new(),
            exposure_in_use: Vec::new(),
            ray_grads: Vec::new(),
        }
    }
    /// The parameters.
    pub fn params(&self) -> &[f32] {
        &self.params
    }
    fn ensure_blocks(&mut self, n: usize) {
        let dense = self.model.param_count() - self.model.density_offset();
        while self.blocks.len() < n {
            self.blocks.push(Block { grad_dense: vec![0.0; dense], ..Default::default() });
        }
    }

    /// The forward and backward pass of a training step over `rays`, in blocks, the
    /// parameters unchanged: each block's gradients, the per-ray pose gradients when the batch
    /// asks for them (`ray_grads`), and the step's statistics with the blocks
    /// used. None for an empty batch.
    fn forward_backward(
        &mut self,
        rays: &RayBatch,
        grid: &OccupancyGrid,
        march: &MarchConfig,
        weights: &LossWeights,
    ) -> Option<(usize, StepStats)> {
        let n_rays = rays.len();
        self.ray_grads.clear();
        if n_rays == 0 {
            return None;
        }
        let nb = n_rays.div_ceil(RAYS_PER_BLOCK);
        self.ensure_blocks(nb);
        let norm = 1.0 / (3 * n_rays) as f32;
        let (model, params) = (&self.model, &self.params);
        self.blocks[..nb].par_iter_mut().enumerate().for_each(|(b, blk)| {
            let range = b * RAYS_PER_BLOCK..((b + 1) * RAYS_PER_BLOCK).min(n_rays);
            blk.train(model, params, grid, march, rays, range, weights, norm);
        });
        let blocks = &self.blocks[..nb];
        let loss = blocks.iter().map(|b| b.loss).sum::<f64>() * norm as f64;
        let mse = blocks.iter().map(|b| b.sq_err).sum::<f64>() * norm as f64;
        let samples = blocks.iter().map(|b| b.samples.len()).sum();
        if rays.pose_gradients {
            for blk in blocks {
                self.ray_grads.extend_from_slice(&blk.ray_grads);
            }
        }
        let stats = StepStats {
            loss: loss as f32,
            mse: mse as f32,
            rays: n_rays,
            samples,
            skipped: false,
            steps: 1,
            dropped_rays: 0,
        };
        Some((nb, stats))
    }

    fn adam(&mut self, a: &AdamStep) {
        self.adam_step += 1;
        let t = self.adam_step as i32;
        let k = AdamConsts {
            b1: a.beta1,
            b2: a.beta2,
            lr: a.lr,
            eps: a.epsilon,
            bc1: 1.0 - a.beta1.powi(t),
            bc2: 1.0 - a.beta2.powi(t),
        };
        let split = self.model.density_offset();
        let level = self.model.grid.level_params();
        let (pg, pd) = self.params.split_at_mut(split);
        let (gg, gd) = self.grad.split_at_mut(split);
        let (mg, md) = self.m.split_at_mut(split);
        let (vg, vd) = self.v.split_at_mut(split);
        pg.par_chunks_mut(level)
            .zip(gg.par_chunks_mut(level))
            .zip(mg.par_chunks_mut(level))
            .zip(vg.par_chunks_mut(level))
            .for_each(|(((p, g), m), v)| adam_update(&k, p, g, m, v, true));
        // the medium's few parameters at their own rate (see `TrainConfig::medium_learning_rate_factor`)
        let mo = self.model.medium_offset() - split;
        let (pd, pm) = pd.split_at_mut(mo);
        let (gd, gm) = gd.split_at_mut(mo);
        let (md, mm) = md.split_at_mut(mo);
        let (vd, vm) = vd.split_at_mut(mo);
        adam_update(&k, pd, gd, md, vd, false);
        // the medium, then the keyframe exposures at the base rate
        let eo = self.model.exposure_offset() - self.model.medium_offset();
        let (pm, pe) = pm.split_at_mut(eo);
        let (gm, ge) = gm.split_at_mut(eo);
        let (mm, me) = mm.split_at_mut(eo);
        let (vm, ve) = vm.split_at_mut(eo);
        adam_update(&AdamConsts { lr: k.lr * a.medium_lr_factor, ..k }, pm, gm, mm, vm, false);
        adam_update(&k, pe, ge, me, ve, false);
        self.model.center_exposures(&mut self.params, &self.exposure_in_use);
    }
}

struct AdamConsts {
    b1: f32,
    b2: f32,
    lr: f32,
    eps: f32,
    bc1: f32,
    bc2: f32,
}

/// Adam on one slice; consumes (zeroes) the gradient. With `sparse`, entries whose gradient
/// is exactly zero keep their moments and value (Instant-NGP's rule for hash tables), and runs
/// of 16 untouched entries cost one check. Non-finite gradients update nothing. Uses AVX2/FMA
/// where the CPU has them (detected at run time).
fn adam_update(k: &AdamConsts, p: &mut [f32], g: &mut [f32], m: &mut [f32], v: &mut [f32], sparse: bool) {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU features the function is compiled for were just detected.
        unsafe { adam_update_avx2(k, p, g, m, v, sparse) };
        return;
    }
    adam_update_generic(k, p, g, m, v, sparse);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn adam_update_avx2(k: &AdamConsts, p: &mut [f32], g: &mut [f32], m: &mut [f32], v: &mut [f32], sparse: bool) {
    adam_update_generic(k, p, g, m, v, sparse);
}

#[inline(always)]
fn adam_update_generic(k: &AdamConsts, p: &mut [f32], g: &mut [f32], m: &mut [f32], v: &mut [f32], sparse: bool) {
    const RUN: usize = 16;
    let (b1, b2, lr, eps, ibc1, ibc2) = (k.b1, k.b2, k.lr, k.eps, 1.0 / k.bc1, 1.0 / k.bc2);
    let chunks = p.chunks_mut(RUN).zip(g.chunks_mut(RUN)).zip(m.chunks_mut(RUN)).zip(v.chunks_mut(RUN));
    for (((p, g), m), v) in chunks {
        if sparse && g.iter().all(|x| *x == 0.0) {
            continue;
        }
        for (((p, g), m), v) in p.iter_mut().zip(g.iter_mut()).zip(m.iter_mut()).zip(v.iter_mut()) {
            let gv = *g;
            *g = 0.0;
            let keep = gv.is_finite() && (!sparse || gv != 0.0);
            let gv = if keep { gv } else { 0.0 };
            let m_new = b1 * *m + (1.0 - b1) * gv;
            let v_new = b2 * *v + (1.0 - b2) * gv * gv;
            let step = lr * (m_new * ibc1) / ((v_new * ibc2).sqrt() + eps);
            *m = if keep { m_new } else { *m };
            *v = if keep { v_new } else { *v };
            *p -= if keep { step } else { 0.0 };
        }
    }
}

impl Block {
    /// Renders rays `range` in rounds: march a few samples per live ray, evaluate, composite,
    /// and drop the rays that became opaque. Returns the samples evaluated.
    #[allow(clippy::too_many_arguments)]
    fn render(
        &mut self,
        model: &Model,
        params: &[f32],
        grid: &OccupancyGrid,
        march: &MarchConfig,
        (view, surface): (MediumView, SurfaceDepth),
        rays: &RayBatch,
        range: std::ops::Range<usize>,
        rgb: &mut [[f32; 3]],
        depth: &mut [f32],
    ) -> usize {
        let min_t = march.min_transmittance as f32;
        let medium = match view {
            MediumView::WithWater => model.medium_of(params),
            MediumView::WaterFree => Medium::clear(),
        };
        self.state.clear();
        for r in range.clone() {
            let jitter = rays.jitter.get(r).copied().unwrap_or(0.5);
            self.state.push((RayMarch::start(march, grid, jitter), Accumulator::default()));
        }
        let mut evaluated = 0;
        loop {
            self.samples.clear();
            self.live.clear();
            for (k, r) in range.clone().enumerate() {
                let (m, acc) = &mut self.state[k];
                if m.done || acc.terminated(min_t) {
                    continue;
                }
                m.advance(grid, march, &rays.origins[r], &rays.dirs[r], RENDER_ROUND, &mut self.samples);
                self.samples.offsets.push(self.samples.len());
                self.live.push(k);
            }
            if self.samples.is_empty() {
                break;
            }
            evaluated += self.samples.len();
            with_scratch(&rays.annealing, |acts| {
                model.forward(params, &self.samples.pos, &self.samples.dir, acts);
                for (j, &k) in self.live.iter().enumerate() {
                    let acc = &mut self.state[k].1;
                    for i in self.samples.offsets[j]..self.samples.offsets[j + 1] {
                        if acc.terminated(min_t) {
                            break;
                        }
                        acc.add(acts.sigma[i], &acts.rgb[i], self.samples.t[i], self.samples.dt[i], &medium);
                    }
                }
            });
        }
        let far = march.far_m as f32;
        for (k, r) in range.enumerate() {
            let water = match view {
                MediumView::WithWater => model.water(params, &rays.dirs[r]).0,
                MediumView::WaterFree => [0.0; 3],
            };
            let out = self.state[k].1.finish(&water, far);
            rgb[k] = match view {
                MediumView::WithWater => out.rgb,
                MediumView::WaterFree => out.surface_color(),
            };
            depth[k] = out.depth_of(surface, far);
        }
        evaluated
    }

    #[allow(clippy::too_many_arguments)]
    fn march(&mut self, grid: &OccupancyGrid, march: &MarchConfig, rays: &RayBatch, range: std::ops::Range<usize>) {
        self.samples.clear();
        for r in range {
            let jitter = rays.jitter.get(r).copied().unwrap_or(0.5);
            march_ray(grid, march, &rays.origins[r], &rays.dirs[r], jitter, &mut self.samples);
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn train(
        &mut self,
        model: &Model,
        params: &[f32],
        grid: &OccupancyGrid,
        march: &MarchConfig,
        rays: &RayBatch,
        range: std::ops::Range<usize>,
        loss: &LossWeights,
        norm: f32,
    ) {
        self.march(grid, march, rays, range.clone());
        with_scratch(&rays.annealing, |acts| self.train_samples(model, params, march, rays, range, loss, norm, acts));
    }

    /// The network part of [`Block::train`], with the thread's activation buffers.
    fn train_samples(
        &mut self,
        model: &Model,
        params: &[f32],
        march: &MarchConfig,
        rays: &RayBatch,
        range: std::ops::Range<usize>,
        weights: &LossWeights,
        norm: f32,
        acts: &mut Activations<f32>,
    ) {
        let first = range.start;
        let n = self.samples.len();
        model.forward(params, &self.samples.pos, &self.samples.dir, acts);
        self.d_sigma.resize(n, 0.0);
        self.d_rgb.resize(n, [0.0; 3]);
        let enc_dim = model.grid.output_dim();
        if self.d_enc.len() < n * enc_dim {
            self.d_enc.resize(n * enc_dim, 0.0);
        }
        self.grad_dense.iter_mut().for_each(|g| *g = 0.0);
        let water_off = model.water_offset() - model.density_offset();
        let medium_off = model.medium_offset() - model.density_offset();
        let exposure_off = model.exposure_offset() - model.density_offset();
        let medium = model.medium_of(params);
        let (far, min_t) = (march.far_m as f32, march.min_transmittance as f32);
        let (mut loss, mut sq) = (0.0f64, 0.0f64);
        self.d_water_sh.clear();
        let water_weights = &params[model.water_offset()..model.water_offset() + 3 * SH_DIM];
        for (k, r) in range.enumerate() {
            let s = self.samples.offsets[k]..self.samples.offsets[k + 1];
            let (water, shv) = model.water(params, &rays.dirs[r]);
            let (sig, rgb) = (&acts.sigma[s.clone()], &acts.rgb[s.clone()]);
            let (t, dt) = (&self.samples.t[s.clone()], &self.samples.dt[s.clone()]);
            let out = composite::forward(sig, rgb, t, dt, &medium, &water, far, min_t);
            // the keyframe's exposure scales what the ray composites to
            let slot = model.exposure_slot(rays.slot(r));
            let gain = model.exposure_gain(params, slot);
            let mut d_color = [0.0f32; 3];
            for c in 0..3 {
                let seen = gain[c] * out.rgb[c];
                let err = seen - rays.targets[r][c];
                let (l, g) = huber(err, weights.huber_delta);
                loss += l as f64;
                sq += (err * err) as f64;
                d_color[c] = g * norm * gain[c];
                if let Some(s) = slot {
                    self.grad_dense[exposure_off + 3 * s + c] += g * norm * seen;
                }
            }
            let d_medium = composite::backward(
                sig,
                rgb,
                t,
                dt,
                &medium,
                &water,
                &out,
                &d_color,
                0.0,
                &mut self.d_sigma[s.clone()],
                &mut self.d_rgb[s.clone()],
            );
            if weights.transmittance > 0.0 && out.used > 0 {
                // per ray: the mean over its samples, weighted like the color loss (3·norm per ray)
                let w = weights.transmittance * 3.0 * norm / out.used as f32;
                loss += composite::transmittance_loss(sig, dt, out.used, w, &mut self.d_sigma[s.clone()]) as f64
                    / (3.0 * norm as f64);
            }
            if weights.distortion > 0.0 && out.used > 0 {
                let w = weights.distortion * 3.0 * norm;
                loss += composite::distortion_loss(sig, t, dt, out.used, w, &mut self.d_sigma[s.clone()]) as f64
                    / (3.0 * norm as f64);
            }
            Model::water_backward(&water, &shv, &d_medium.water, &mut self.grad_dense[water_off..medium_off]);
            if rays.pose_gradients {
                // the water color along the ray's direction: d loss / d its SH inputs
                let dl: [f32; 3] = std::array::from_fn(|c| d_medium.water[c] * water[c] * (1.0 - water[c]));
                self.d_water_sh.push(std::array::from_fn(|j| (0..3).map(|c| dl[c] * water_weights[j * 3 + c]).sum()));
            }
            model.medium_backward(params, &d_medium, &mut self.grad_dense[medium_off..]);
        }
        self.loss = loss;
        self.sq_err = sq;
        model.backward(params, n, &self.d_sigma, &self.d_rgb, acts, &mut self.grad_dense, &mut self.d_enc);
        self.ray_grads.clear();
        if rays.pose_gradients {
            self.ray_gradients(model, params, n, &rays.dirs[first..], acts);
        }
    }

    /// Each ray's loss gradient with respect to its origin and direction: through the sample
    /// positions `o + t·d`, and through the direction's spherical-harmonic encoding, the color
    /// network's input and the water color's.
    fn ray_gradients(&mut self, model: &Model, params: &[f32], n: usize, dirs: &[[f32; 3]], acts: &Activations<f32>) {
        self.d_pos.clear();
        self.d_pos.resize(n, [0.0; 3]);
        let table = &params[..model.density_offset()];
        model.grid.position_gradient(table, &self.samples.pos, &self.d_enc, &mut self.d_pos);
        let cw = DENSITY_OUT + SH_DIM;
        for k in 0..self.samples.offsets.len() - 1 {
            let mut g = [0.0f32; 6];
            let mut d_sh = self.d_water_sh.get(k).copied().unwrap_or([0.0; SH_DIM]);
            for i in self.samples.offsets[k]..self.samples.offsets[k + 1] {
                let (p, t) = (self.d_pos[i], self.samples.t[i]);
                for d in 0..3 {
                    g[d] += p[d];
                    g[3 + d] += t * p[d];
                }
                let row = &acts.d_col_in[i * cw + DENSITY_OUT..(i + 1) * cw];
                // the colour's view terms were weighed (annealing): so is their gradient
                let view = acts.view_weight.unwrap_or(1.0);
                d_sh[0] += row[0];
                (1..SH_DIM).for_each(|j| d_sh[j] += view * row[j]);
            }
            if let Some(dir) = dirs.get(k) {
                let g_dir = sh::backward(dir, &d_sh);
                (0..3).for_each(|d| g[3 + d] += g_dir[d]);
            }
            self.ray_grads.push(g);
        }
    }
}

impl NerfBackend for CpuBackend {
    fn describe(&self) -> String {
        format!("cpu ({} threads)", rayon::current_num_threads())
    }

    fn model(&self) -> &Model {
        &self.model
    }

    fn dense_params(&self) -> Vec<f32> {
        self.params[self.model.density_offset()..].to_vec()
    }

    fn train_step(
        &mut self,
        rays: &RayBatch,
        grid: &OccupancyGrid,
        march: &MarchConfig,
        weights: &LossWeights,
        adam: &AdamStep,
    ) -> Result<StepStats, BackendError> {
        let Some((nb, stats)) = self.forward_backward(rays, grid, march, weights) else {
            return Ok(StepStats { skipped: true, steps: 1, ..Default::default() });
        };
        // hash table: one level per task
        let split = self.model.density_offset();
        let grid_enc = &self.model.grid;
        let blocks = &self.blocks[..nb];
        self.grad[..split].par_chunks_mut(grid_enc.level_params()).enumerate().for_each(|(level, g)| {
            for blk in blocks {
                grid_enc.backward_level(level, &blk.samples.pos, &blk.d_enc, g);
            }
        });
        let gd = &mut self.grad[split..];
        for blk in blocks {
            for (a, b) in gd.iter_mut().zip(&blk.grad_dense) {
                *a += *b;
            }
        }
        let finite = stats.loss.is_finite() && gd.iter().all(|g| g.is_finite());
        if !finite {
            self.grad.par_iter_mut().for_each(|g| *g = 0.0);
            self.ray_grads.clear();
            return Ok(StepStats { skipped: true, ..stats });
        }
        self.adam(adam);
        Ok(stats)
    }

    fn frozen_ray_gradients(
        &mut self,
        rays: &RayBatch,
        grid: &OccupancyGrid,
        march: &MarchConfig,
        weights: &LossWeights,
    ) -> Result<Option<StepStats>, BackendError> {
        let stats = match self.forward_backward(rays, grid, march, weights) {
            Some((_, stats)) => StepStats { skipped: !stats.loss.is_finite(), ..stats },
            None => StepStats { skipped: true, steps: 1, ..Default::default() },
        };
        Ok(Some(stats))
    }

    fn ray_gradients(&self) -> Option<&[[f32; 6]]> {
        Some(&self.ray_grads)
    }

    fn render_rays(
        &mut self,
        rays: &RayBatch,
        grid: &OccupancyGrid,
        march: &MarchConfig,
        view: MediumView,
        surface: SurfaceDepth,
        rgb: &mut [[f32; 3]],
        depth: &mut [f32],
    ) -> Result<usize, BackendError> {
        let n_rays = rays.len().min(rgb.len()).min(depth.len());
        // a bounded number of blocks at a time: memory does not grow with the image size
        let per_pass = RENDER_BLOCKS_PER_PASS * RAYS_PER_BLOCK;
        self.ensure_blocks(RENDER_BLOCKS_PER_PASS.min(n_rays.div_ceil(RAYS_PER_BLOCK)));
        let (model, params) = (&self.model, &self.params);
        let mut total = 0;
        for pass in 0..n_rays.div_ceil(per_pass) {
            let lo = pass * per_pass;
            let hi = (lo + per_pass).min(n_rays);
            let nb = (hi - lo).div_ceil(RAYS_PER_BLOCK);
            total += self.blocks[..nb]
                .par_iter_mut()
                .zip(rgb[lo..hi].par_chunks_mut(RAYS_PER_BLOCK))
                .zip(depth[lo..hi].par_chunks_mut(RAYS_PER_BLOCK))
                .enumerate()
                .map(|(b, ((blk, rgb), depth))| {
                    let first = lo + b * RAYS_PER_BLOCK;
                    blk.render(model, params, grid, march, (view, surface), rays, first..first + rgb.len(), rgb, depth)
                })
                .sum::<usize>();
        }
        Ok(total)
    }

    fn densities(&mut self, points: &[[f32; 3]], out: &mut Vec<f32>) -> Result<(), BackendError> {
        out.clear();
        out.resize(points.len(), 0.0);
        let (model, params) = (&self.model, &self.params);
        points.par_chunks(POINTS_PER_BLOCK).zip(out.par_chunks_mut(POINTS_PER_BLOCK)).for_each(|(pts, o)| {
            with_scratch(&Annealing::default(), |acts| {
                model.density_forward(params, pts, acts);
                o.copy_from_slice(&acts.sigma[..pts.len()]);
            })
        });
        Ok(())
    }

    fn set_exposure_slots(&mut self, in_use: &[bool], reset: &[usize]) -> Result<(), BackendError> {
        let o = self.model.exposure_offset();
        for &s in reset.iter().filter(|&&s| s < self.model.exposure_slots) {
            for i in o + 3 * s..o + 3 * s + 3 {
                (self.params[i], self.m[i], self.v[i]) = (0.0, 0.0, 0.0);
            }
        }
        self.exposure_in_use = in_use.to_vec();
        Ok(())
    }

    fn state(&self) -> Result<BackendState, BackendError> {
        Ok(BackendState {
            params: self.params.clone(),
            adam_m: self.m.clone(),
            adam_v: self.v.clone(),
            adam_step: self.adam_step,
        })
    }

    fn load_state(&mut self, state: BackendState) -> Result<(), String> {
        state.check_fits(&self.model)?;
        self.params = state.params;
        self.m = state.adam_m;
        self.v = state.adam_v;
        self.adam_step = state.adam_step;
        self.grad.iter_mut().for_each(|g| *g = 0.0);
        Ok(())
    }
}
