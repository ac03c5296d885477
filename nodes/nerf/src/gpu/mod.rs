//! The wgpu backend: the CPU backend's training step, rendering and density queries as WGSL
//! compute kernels (`shaders/`), on any Vulkan, Metal or DX12 adapter.
//!
//! A training step is one submission: march the rays through the occupancy grid with sample
//! compaction, evaluate the network per sample (indirect dispatch on the marched count),
//! composite, take the loss and its backward per ray, back-propagate per sample (the hash
//! table's gradient scattered with atomics), sum the MLP weight gradients over sample splits,
//! reduce, and run Adam. The only readback is a few control words per step (loss, samples, a
//! non-finite flag), mapped asynchronously: a step's statistics arrive with a later call.
//! A render is one submission per chunk of rays, all its rounds in it, and one readback of the
//! frame at the end. Buffers are made once and grow only when a step asks for more samples or rays than they
//! hold (or the occupancy grid outgrows its copy); pipelines are made once.

mod buffers;
mod choice;
mod context;
mod kernels;
mod layout;
mod occupancy;
mod poses;
mod profile;

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicU8, Ordering};

pub use crate::backend::GpuError;
use buffers::{Buffers, map_buffer, map_for_read, storage, take_mapped, uniform};
pub use choice::{BackendChoice, make_backend};
pub use context::{AdapterFilter, GpuContext};
pub use kernels::{Buf, KERNELS, Kernel, KernelSpec};
use layout::*;

use crate::backend::{
    AdamStep, BackendError, BackendState, LossWeights, MediumView, NO_EXPOSURE, NerfBackend, RayBatch, StepStats,
};
use crate::composite::SurfaceDepth;
use crate::config::TrainConfig;
use crate::march::MarchConfig;
use crate::model::Model;
use crate::occupancy::{OccupancyGrid, UpdateBuffers};

/// A step whose control words are being read back.
struct InFlight {
    buffer: wgpu::Buffer,
    /// 0 mapping, 1 mapped, 2 failed.
    status: Arc<AtomicU8>,
    rays: usize,
}

/// The GPU backend.
pub struct GpuBackend {
    ctx: GpuContext,
    model: Model,
    pipelines: kernels::Pipelines,
    bufs: Buffers,
    bind_groups: Vec<wgpu::BindGroup>,
    base: GpuConfig,
    /// Samples the per-sample buffers hold, and the most the adapter allows.
    capacity: u64,
    max_capacity: u64,
    /// Rays the per-ray buffers hold.
    ray_capacity: usize,
    /// Occupancy words the buffer holds, and the host grid revision it matches.
    occupancy_words: u64,
    occupancy_revision: Option<u64>,
    /// Whether a device update changed the estimates since the host grid last had them, and
    /// the readback of that update's estimates (with a spare buffer for the next one).
    device_estimates_newer: bool,
    pending_estimates: Option<occupancy::PendingEstimates>,
    spare_estimates: Option<wgpu::Buffer>,
    in_flight: VecDeque<InFlight>,
    /// The last step's pose gradient per ray, when it took them.
    pose_grads: Vec<[f32; 6]>,
    spare_staging: Vec<wgpu::Buffer>,
    packed: Vec<f32>,
    occupancy_scratch: Vec<u32>,
}

impl std::fmt::Debug for GpuBackend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuBackend").field("adapter", &self.ctx.describe()).field("capacity", &self.capacity).finish()
    }
}

fn gpu_err(e: impl std::fmt::Display) -> BackendError {
    BackendError(GpuError::Runtime(e.to_string()))
}

impl GpuBackend {
    /// A backend for `model` on `ctx` with parameters initialized from `seed` (as the CPU
    /// backend's). Errs when the adapter cannot hold the model or run the kernels.
    pub fn new(ctx: GpuContext, model: Model, seed: u64) -> Result<Self, GpuError> {
        Self::with_initial_capacity(ctx, model, seed, INITIAL_CAPACITY)
    }

    /// [`GpuBackend::new`] with sample buffers holding `initial` samples at first (within the
    /// adapter's bound).
    pub(crate) fn with_initial_capacity(
        ctx: GpuContext,
        model: Model,
        seed: u64,
        initial: u64,
    ) -> Result<Self, GpuError> {
        let unsupported = |reason: String| GpuError::Unsupported { adapter: ctx.info.name.clone(), reason };
        let enc = model.grid.output_dim();
        if enc > MAX_ENC || model.grid.features() > 8 {
            return Err(unsupported(format!(
                "the GPU kernels encode at most {MAX_ENC} features (levels × features_per_level), the model has {enc}"
            )));
        }
        let limits = &ctx.limits;
        let max_binding = limits.max_storage_buffer_binding_size.min(limits.max_buffer_size);
        let p = model.param_count() as u64;
        if 4 * p > max_binding {
            return Err(unsupported(format!(
                "the model's {} MB of parameters exceed the adapter's largest storage buffer ({} MB): use a smaller log2_table_size",
                4 * p / 1_000_000,
                max_binding / 1_000_000
            )));
        }
        if limits.max_uniform_buffer_binding_size < 16 * MLP_VEC4 {
            return Err(unsupported(format!(
                "the kernels read the MLP weights from a uniform buffer of {} bytes, the adapter binds at most {}",
                16 * MLP_VEC4,
                limits.max_uniform_buffer_binding_size
            )));
        }
        let per_sample = 4 * floats_per_sample_acts(enc).max(floats_per_sample_dacts());
        let max_capacity = (max_binding / per_sample).min(MAX_GROUPS as u64 * TILE as u64);
        if max_capacity < 4096 {
            return Err(unsupported(format!("storage buffers of {max_binding} bytes hold too few samples")));
        }
        let capacity = initial.clamp(TILE as u64, max_capacity);
        let device = &ctx.device;
        let hash = model.grid.param_count() as u64;
        let mlp = (model.water_offset() - model.density_offset()) as u64;
        let control = storage(device, "control", 4 * CONTROL_WORDS as u64, wgpu::BufferUsages::INDIRECT);
        let bufs = Buffers {
            config: uniform(device, "config", std::mem::size_of::<GpuConfig>() as u64),
            occupancy: storage(device, "occupancy", 4096, wgpu::BufferUsages::empty()),
            rays: storage(device, "rays", 0, wgpu::BufferUsages::empty()),
            ray_samples: storage(device, "ray_samples", 0, wgpu::BufferUsages::empty()),
            samples: storage(device, "samples", 0, wgpu::BufferUsages::empty()),
            control,
            params: storage(device, "params", 4 * p, wgpu::BufferUsages::empty()),
            acts: storage(device, "acts", 0, wgpu::BufferUsages::empty()),
            dacts: storage(device, "dacts", 0, wgpu::BufferUsages::empty()),
            ray_grads: storage(device, "ray_grads", 0, wgpu::BufferUsages::empty()),
            grad_hash: storage(device, "grad_hash", 4 * hash, wgpu::BufferUsages::empty()),
            grad_dense: storage(device, "grad_dense", 4 * (p - hash), wgpu::BufferUsages::empty()),
            partials: storage(device, "partials", 4 * mlp * K_SPLITS as u64, wgpu::BufferUsages::empty()),
            adam_m: storage(device, "adam_m", 4 * p, wgpu::BufferUsages::empty()),
            adam_v: storage(device, "adam_v", 4 * p, wgpu::BufferUsages::empty()),
            ray_state: storage(device, "ray_state", 0, wgpu::BufferUsages::empty()),
            weights: uniform(device, "weights", 16 * MLP_VEC4),
            exposure_in_use: storage(
                device,
                "exposure_in_use",
                4 * model.exposure_slots as u64,
                wgpu::BufferUsages::empty(),
            ),
            readback: map_buffer(device, "readback", 16),
        };
        let mut scales = [0.0f32; 32];
        for (l, s) in scales.iter_mut().enumerate().take(model.grid.levels()) {
            *s = model.grid.level_scale(l) as f32;
        }
        let base = GpuConfig {
            n_rays: 0,
            capacity: capacity as u32,
            levels: model.grid.levels() as u32,
            features: model.grid.features() as u32,
            table_mask: (model.grid.table_size() - 1) as u32,
            enc_dim: enc as u32,
            level_params: model.grid.level_params() as u32,
            hash_params: hash as u32,
            density_offset: model.density_offset() as u32,
            color_offset: model.color_offset() as u32,
            water_offset: model.water_offset() as u32,
            medium_offset: model.medium_offset() as u32,
            param_count: p as u32,
            medium_on: model.medium as u32,
            render_flags: RENDER_WATER,
            n_points: 0,
            log_density_offset: model.log_density_offset as f32,
            near: 0.0,
            far: 0.0,
            cone_angle: 0.0,
            min_step: 0.0,
            max_step: 0.0,
            max_samples_per_ray: 0,
            log_stop: 0.0,
            min_transmittance: 0.0,
            cell: 1.0,
            occ_slot_mask: 0,
            occ_cell_offset: 0,
            occ_keys_offset: 0,
            occ_cells: 0,
            occ_window: 0,
            occ_seed: 0,
            occ_random: 0.0,
            occ_decay: 1.0,
            occ_threshold: 0.0,
            pose_gradients: 0,
            frozen: 0,
            view_weight: 1.0,
            huber_delta: 0.0,
            transmittance_weight: 0.0,
            distortion_weight: 0.0,
            norm: 0.0,
            lr: 0.0,
            beta1: 0.0,
            beta2: 0.0,
            epsilon: 0.0,
            medium_lr_factor: 1.0,
            k_splits: K_SPLITS,
            mlp_params: mlp as u32,
            dense_params: (p - hash) as u32,
            exposure_offset: model.exposure_offset() as u32,
            exposure_slots: model.exposure_slots as u32,
            scales,
            level_weights: [1.0; 32],
        };
        let pipelines = kernels::Pipelines::new(device, ctx.float_atomics);
        let params = model.init::<f32>(seed);
        ctx.queue.write_buffer(&bufs.params, 0, bytemuck::cast_slice(&params));
        let mut b = GpuBackend {
            pipelines,
            bufs,
            bind_groups: Vec::new(),
            base,
            capacity: 0,
            max_capacity,
            ray_capacity: 0,
            occupancy_words: 1024,
            occupancy_revision: None,
            device_estimates_newer: false,
            pending_estimates: None,
            spare_estimates: None,
            in_flight: VecDeque::new(),
            pose_grads: Vec::new(),
            spare_staging: Vec::new(),
            packed: Vec::new(),
            occupancy_scratch: Vec::new(),
            model,
            ctx,
        };
        b.resize(capacity, INITIAL_RAYS);
        b.ctx.check()?;
        Ok(b)
    }

    /// The context it runs on.
    pub fn context(&self) -> &GpuContext {
        &self.ctx
    }

    /// Samples its buffers hold now.
    pub fn sample_capacity(&self) -> u64 {
        self.capacity
    }

    /// Makes the per-sample buffers hold `capacity` samples and the per-ray ones `rays` rays
    /// (only ever growing), and rebuilds the bind groups.
    fn resize(&mut self, capacity: u64, rays: usize) {
        let device = &self.ctx.device;
        let none = wgpu::BufferUsages::empty();
        if capacity > self.capacity {
            let enc = self.model.grid.output_dim();
            self.bufs.samples = storage(device, "samples", 4 * capacity * SAMPLE_STRIDE as u64, none);
            self.bufs.acts = storage(device, "acts", 4 * capacity * floats_per_sample_acts(enc), none);
            self.bufs.dacts = storage(device, "dacts", 4 * capacity * floats_per_sample_dacts(), none);
            self.capacity = capacity;
            self.base.capacity = capacity as u32;
        }
        if rays > self.ray_capacity {
            let r = rays as u64;
            self.bufs.rays = storage(device, "rays", 4 * r * RAY_STRIDE as u64, none);
            self.bufs.ray_samples = storage(device, "ray_samples", 8 * r, none);
            self.bufs.ray_grads = storage(device, "ray_grads", 4 * r * RAY_GRAD_STRIDE as u64, none);
            self.bufs.ray_state = storage(device, "ray_state", 4 * r * RAY_STATE_STRIDE as u64, none);
            self.ray_capacity = rays;
        }
        let readback = 4 * CONTROL_WORDS as u64 + (16 * self.ray_capacity as u64).max(4 * self.capacity);
        if readback > self.bufs.readback.size() {
            self.bufs.readback = map_buffer(device, "readback", readback);
        }
        self.rebuild_bind_groups();
    }

    fn rebuild_bind_groups(&mut self) {
        let device = &self.ctx.device;
        self.bind_groups = KERNELS
            .iter()
            .enumerate()
            .map(|(k, spec)| {
                let layout = self.pipelines.pipelines[k].get_bind_group_layout(0);
                let entries: Vec<wgpu::BindGroupEntry> = std::iter::once(Buf::Config)
                    .chain(spec.bindings.iter().copied())
                    .enumerate()
                    .filter(|&(i, _)| i > 0 || spec.reads_config)
                    .map(|(i, b)| wgpu::BindGroupEntry {
                        binding: i as u32,
                        resource: self.bufs.get(b).as_entire_binding(),
                    })
                    .collect();
                device.create_bind_group(&wgpu::BindGroupDescriptor {
                    label: Some(spec.name),
                    layout: &layout,
                    entries: &entries,
                })
            })
            .collect();
    }

    fn march_config(&self, march: &MarchConfig, grid: &OccupancyGrid, n_rays: usize) -> GpuConfig {
        let min_step = march.min_step_m as f32;
        GpuConfig {
            n_rays: n_rays as u32,
            near: march.near_m as f32,
            far: march.far_m as f32,
            cone_angle: march.cone_angle as f32,
            min_step,
            max_step: (grid.cell_size() * 0.5).max(min_step),
            max_samples_per_ray: march.max_samples_per_ray as u32,
            log_stop: if march.stop_transmittance > 0.0 { -(march.stop_transmittance.ln()) as f32 } else { f32::MAX },
            min_transmittance: march.min_transmittance as f32,
            ..self.base
        }
    }

    /// Writes the rays (origin, direction, target, jitter) of `range`.
    fn upload_rays(&mut self, rays: &RayBatch, range: std::ops::Range<usize>) {
        self.packed.clear();
        for r in range {
            let t = rays.targets.get(r).copied().unwrap_or([0.0; 3]);
            let j = rays.jitter.get(r).copied().unwrap_or(0.5);
            self.packed.extend_from_slice(&rays.origins[r]);
            self.packed.extend_from_slice(&rays.dirs[r]);
            self.packed.extend_from_slice(&t);
            self.packed.push(j);
            self.packed.push(f32::from_bits(rays.slot(r).unwrap_or(NO_EXPOSURE)));
        }
        self.ctx.queue.write_buffer(&self.bufs.rays, 0, bytemuck::cast_slice(&self.packed));
    }

    fn write_config(&self, cfg: &GpuConfig) {
        self.ctx.queue.write_buffer(&self.bufs.config, 0, bytemuck::bytes_of(cfg));
        // counters, dispatch arguments, the flag and the render round of this pass (the Adam
        // step and a render's sample count stay)
        self.ctx.queue.write_buffer(&self.bufs.control, 0, bytemuck::cast_slice(&[0u32; 6]));
        self.ctx.queue.write_buffer(&self.bufs.control, 4 * CTRL_DROPPED as u64, bytemuck::cast_slice(&[0u32; 2]));
    }

    /// Uploads the grid (when changed), the first `n` rays and the configuration of a step
    /// (`frozen`: one that leaves the model as it is).
    #[allow(clippy::too_many_arguments)]
    fn prepare_step(
        &mut self,
        rays: &RayBatch,
        n: usize,
        grid: &OccupancyGrid,
        march: &MarchConfig,
        loss: &LossWeights,
        adam: &AdamStep,
        frozen: bool,
    ) {
        self.sync_occupancy(grid);
        self.upload_rays(rays, 0..n);
        let cfg = GpuConfig {
            huber_delta: loss.huber_delta,
            transmittance_weight: loss.transmittance,
            distortion_weight: loss.distortion,
            norm: 1.0 / (3 * n.max(1)) as f32,
            lr: adam.lr,
            beta1: adam.beta1,
            beta2: adam.beta2,
            epsilon: adam.epsilon,
            medium_lr_factor: adam.medium_lr_factor,
            pose_gradients: rays.pose_gradients as u32,
            frozen: frozen as u32,
            ..annealed(self.march_config(march, grid, n), &rays.annealing)
        };
        self.write_config(&cfg);
    }

    fn dispatch(&self, pass: &mut wgpu::ComputePass<'_>, k: Kernel, groups: (u32, u32)) {
        pass.set_pipeline(self.pipelines.get(k));
        pass.set_bind_group(0, &self.bind_groups[k as usize], &[]);
        pass.dispatch_workgroups(groups.0, groups.1, 1);
    }

    fn dispatch_per_sample(&self, pass: &mut wgpu::ComputePass<'_>, k: Kernel) {
        pass.set_pipeline(self.pipelines.get(k));
        pass.set_bind_group(0, &self.bind_groups[k as usize], &[]);
        pass.dispatch_workgroups_indirect(&self.bufs.control, 8);
    }

    /// March, dispatch size and network forward of the rays written.
    fn encode_forward(&self, pass: &mut wgpu::ComputePass<'_>, n_rays: usize) {
        self.dispatch(pass, Kernel::March, groups_2d(n_rays));
        self.dispatch(pass, Kernel::DispatchArgs, (1, 1));
        self.dispatch_per_sample(pass, Kernel::Forward);
    }

    /// [`Self::encode_forward`], then compositing with the loss and the backward pass; with
    /// `pose` each ray's pose gradient too.
    fn encode_backward(&self, pass: &mut wgpu::ComputePass<'_>, n_rays: usize, pose: bool) {
        self.encode_forward(pass, n_rays);
        self.dispatch(pass, Kernel::CompositeTrain, groups_2d(n_rays));
        self.dispatch_per_sample(pass, Kernel::Backward);
        if pose {
            self.dispatch(pass, Kernel::PoseGradients, groups_2d(n_rays));
        }
    }

    /// Copies the MLP weights from the parameters into their uniform buffer: in the first
    /// encoder of every call that runs the network (the parameters change only between calls).
    fn copy_weights(&self, enc: &mut wgpu::CommandEncoder) {
        let from = 4 * self.model.density_offset() as u64;
        enc.copy_buffer_to_buffer(&self.bufs.params, from, &self.bufs.weights, 0, 4 * self.base.mlp_params as u64);
    }

    /// Waits for the GPU and reads `bytes` of the readback buffer.
    fn read_back(&self, bytes: u64) -> Result<Vec<u32>, BackendError> {
        self.read_mapped(&self.bufs.readback, bytes)
    }

    /// Maps the first `bytes` of a MAP_READ buffer, waits for the GPU, and returns them.
    fn read_mapped(&self, buffer: &wgpu::Buffer, bytes: u64) -> Result<Vec<u32>, BackendError> {
        let status = map_for_read(buffer, bytes);
        self.wait()?;
        if status.load(Ordering::Acquire) != 1 {
            return Err(BackendError(GpuError::Lost("reading back from the GPU failed".into())));
        }
        take_mapped(buffer, bytes)
    }

    fn wait(&self) -> Result<(), BackendError> {
        self.ctx
            .device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| BackendError(GpuError::Lost(e.to_string())))?;
        self.ctx.check()?;
        Ok(())
    }

    /// Reads a whole buffer (`n` floats) back, blocking.
    fn read_buffer(&self, buf: &wgpu::Buffer, offset_floats: u64, n: usize) -> Result<Vec<f32>, BackendError> {
        if n == 0 {
            return Ok(Vec::new());
        }
        let bytes = 4 * n as u64;
        let staging = map_buffer(&self.ctx.device, "read", bytes);
        let mut enc = self.ctx.device.create_command_encoder(&Default::default());
        enc.copy_buffer_to_buffer(buf, 4 * offset_floats, &staging, 0, bytes);
        self.ctx.queue.submit([enc.finish()]);
        let words = self.read_mapped(&staging, bytes)?;
        Ok(words.into_iter().map(f32::from_bits).take(n).collect())
    }

    /// Grows the sample buffers after a step that asked for `total` samples and left
    /// `dropped` rays out for want of room (logged).
    fn grow_for(&mut self, total: u64, dropped: usize) {
        if total <= self.capacity {
            return;
        }
        let want = (total + total / 4).min(self.max_capacity);
        if dropped > 0 {
            log::info!(
                "a GPU training step asked for {total} samples, its buffers hold {}: {dropped} rays whose \
                 samples did not fit were left out of it{}",
                self.capacity,
                if want > self.capacity { "; the buffers grow" } else { " (the adapter holds no more)" }
            );
        }
        if want > self.capacity {
            self.resize(want, self.ray_capacity);
        }
    }

    /// Collects the statistics of finished steps (waiting for all with `block`, else for the
    /// oldest only while more than [`STATS_IN_FLIGHT`] are in flight).
    fn drain(&mut self, block: bool) -> Result<StepStats, BackendError> {
        let mut out = StepStats::default();
        if self.in_flight.is_empty() {
            return Ok(out);
        }
        self.ctx.device.poll(wgpu::PollType::Poll).map_err(|e| BackendError(GpuError::Lost(e.to_string())))?;
        while let Some(front) = self.in_flight.front() {
            let status = front.status.load(Ordering::Acquire);
            if status == 0 {
                if block || self.in_flight.len() > STATS_IN_FLIGHT {
                    self.wait()?;
                    continue;
                }
                break;
            }
            let Some(done) = self.in_flight.pop_front() else { break };
            if status != 1 {
                return Err(BackendError(GpuError::Lost("reading a step's statistics failed".into())));
            }
            let w = take_mapped(&done.buffer, 4 * CONTROL_WORDS as u64)?;
            self.spare_staging.push(done.buffer);
            let dropped = w[CTRL_DROPPED] as usize;
            self.grow_for(w[CTRL_TOTAL] as u64, dropped);
            out = StepStats {
                loss: f32::from_bits(w[CTRL_LOSS]),
                mse: f32::from_bits(w[CTRL_MSE]),
                rays: out.rays + done.rays,
                samples: out.samples + w[CTRL_USED] as usize,
                skipped: out.skipped || w[CTRL_NONFINITE] != 0,
                steps: out.steps + 1,
                dropped_rays: out.dropped_rays + dropped,
            };
        }
        self.ctx.check()?;
        Ok(out)
    }
}

/// `cfg` with the coarse-to-fine annealing of a batch (level and view weights; none: ones).
fn annealed(cfg: GpuConfig, annealing: &crate::poses::Annealing) -> GpuConfig {
    let mut level_weights = [1.0; 32];
    for (w, &a) in level_weights.iter_mut().zip(&annealing.levels) {
        *w = a;
    }
    GpuConfig { level_weights, view_weight: annealing.view.unwrap_or(1.0), ..cfg }
}

/// [`NerfBackend::step_batch`] on an adapter: a hardware one takes `gpu_samples_per_step`
/// (and `gpu_max_rays_per_step`) up to half the `max_capacity` samples its buffers can hold,
/// leaving room for a step that marches more than it aimed at; a software one, or
/// `gpu_samples_per_step` 0, the CPU's batch.
fn step_batch_on(hardware: bool, max_capacity: u64, t: &TrainConfig) -> (usize, usize) {
    if !hardware || t.gpu_samples_per_step == 0 {
        return (t.samples_per_step, t.max_rays_per_step);
    }
    (t.gpu_samples_per_step.min((max_capacity / 2) as usize).max(1), t.gpu_max_rays_per_step)
}

impl NerfBackend for GpuBackend {
    fn describe(&self) -> String {
        let atomics = if self.ctx.float_atomics { "float atomics" } else { "compare-and-swap atomics" };
        format!("gpu: {} [{atomics}]", self.ctx.describe())
    }

    fn model(&self) -> &Model {
        &self.model
    }

    fn dense_params(&self) -> Vec<f32> {
        let d = self.model.density_offset();
        self.read_buffer(&self.bufs.params, d as u64, self.model.param_count() - d).unwrap_or_else(|e| {
            log::error!("reading the GPU's parameters: {e}");
            Vec::new()
        })
    }

    fn train_step(
        &mut self,
        rays: &RayBatch,
        grid: &OccupancyGrid,
        march: &MarchConfig,
        loss: &LossWeights,
        adam: &AdamStep,
    ) -> Result<StepStats, BackendError> {
        self.ctx.check()?;
        let n = rays.len();
        if n == 0 {
            return Ok(StepStats { skipped: true, steps: 1, ..Default::default() });
        }
        if n > self.ray_capacity {
            self.resize(self.capacity, n.next_power_of_two());
        }
        self.prepare_step(rays, n, grid, march, loss, adam, false);
        let staging =
            self.spare_staging.pop().unwrap_or_else(|| map_buffer(&self.ctx.device, "stats", 4 * CONTROL_WORDS as u64));
        let mut enc = self.ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("step") });
        self.copy_weights(&mut enc);
        {
            let mut pass =
                enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("step"), timestamp_writes: None });
            self.encode_backward(&mut pass, n, rays.pose_gradients);
            self.dispatch(&mut pass, Kernel::WeightGrad, (weight_grad_groups(self.base.enc_dim), K_SPLITS));
            self.dispatch(&mut pass, Kernel::Reduce, (reduce_groups(&self.base), 1));
            self.dispatch(&mut pass, Kernel::AdamPrepare, (1, 1));
            self.dispatch(&mut pass, Kernel::Adam, groups_2d(adam_threads(&self.model)));
            self.dispatch(&mut pass, Kernel::ExposureCenter, (1, 1));
        }
        enc.copy_buffer_to_buffer(&self.bufs.control, 0, &staging, 0, 4 * CONTROL_WORDS as u64);
        self.ctx.queue.submit([enc.finish()]);
        let status = map_for_read(&staging, 4 * CONTROL_WORDS as u64);
        self.in_flight.push_back(InFlight { buffer: staging, status, rays: n });
        let stats = self.drain(false)?;
        self.pose_grads.clear();
        if rays.pose_gradients {
            self.read_pose_gradients(n)?;
        }
        Ok(stats)
    }

    fn ray_gradients(&self) -> Option<&[[f32; 6]]> {
        Some(&self.pose_grads)
    }

    fn frozen_ray_gradients(
        &mut self,
        rays: &RayBatch,
        grid: &OccupancyGrid,
        march: &MarchConfig,
        loss: &LossWeights,
    ) -> Result<Option<StepStats>, BackendError> {
        self.frozen_pose_gradients(rays, grid, march, loss).map(Some)
    }

    fn flush(&mut self) -> Result<StepStats, BackendError> {
        self.drain(true)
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
        self.ctx.check()?;
        let n_rays = rays.len().min(rgb.len()).min(depth.len());
        self.sync_occupancy(grid);
        // rounds of RENDER_ROUND samples per live ray: a pass always fits the sample buffer
        let per_pass = (self.capacity as usize / RENDER_ROUND).min(self.ray_capacity).max(1);
        let max_rounds = march.max_samples_per_ray.div_ceil(RENDER_ROUND) + 1;
        let head = 4 * CONTROL_WORDS as u64;
        let frame_bytes = head + 16 * n_rays as u64;
        if frame_bytes > self.bufs.readback.size() {
            self.bufs.readback = map_buffer(&self.ctx.device, "readback", frame_bytes.next_power_of_two());
        }
        // each chunk is one submission of all its rounds (a finished ray's later rounds march
        // nothing), and the frame's colors come back once, at the end
        self.ctx.queue.write_buffer(&self.bufs.control, 4 * CTRL_EVALUATED as u64, bytemuck::bytes_of(&0u32));
        for lo in (0..n_rays).step_by(per_pass) {
            let chunk = per_pass.min(n_rays - lo);
            self.upload_rays(rays, lo..lo + chunk);
            let cfg = GpuConfig {
                render_flags: if view == MediumView::WithWater { RENDER_WATER } else { 0 }
                    | if surface == SurfaceDepth::Front { RENDER_FRONT_DEPTH } else { 0 },
                ..annealed(self.march_config(march, grid, chunk), &rays.annealing)
            };
            self.write_config(&cfg);
            let mut enc =
                self.ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("render") });
            if lo == 0 {
                self.copy_weights(&mut enc);
            }
            {
                let mut pass = enc
                    .begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("render"), timestamp_writes: None });
                for _ in 0..=max_rounds {
                    self.dispatch(&mut pass, Kernel::MarchRound, groups_2d(chunk));
                    self.dispatch(&mut pass, Kernel::DispatchArgs, (1, 1));
                    self.dispatch_per_sample(&mut pass, Kernel::Forward);
                    self.dispatch(&mut pass, Kernel::CompositeRender, groups_2d(chunk));
                    self.dispatch(&mut pass, Kernel::RoundEnd, (1, 1));
                }
            }
            let to = head + 16 * lo as u64;
            enc.copy_buffer_to_buffer(&self.bufs.ray_grads, 0, &self.bufs.readback, to, 16 * chunk as u64);
            if lo + chunk == n_rays {
                enc.copy_buffer_to_buffer(&self.bufs.control, 0, &self.bufs.readback, 0, head);
            }
            self.ctx.queue.submit([enc.finish()]);
        }
        if n_rays == 0 {
            return Ok(0);
        }
        let words = self.read_back(frame_bytes)?;
        let out: &[f32] = bytemuck::cast_slice(&words[CONTROL_WORDS..]);
        for k in 0..n_rays {
            rgb[k] = [out[4 * k], out[4 * k + 1], out[4 * k + 2]];
            depth[k] = out[4 * k + 3];
        }
        let evaluated = words[CTRL_EVALUATED] as usize;
        Ok(evaluated)
    }

    fn densities(&mut self, points: &[[f32; 3]], out: &mut Vec<f32>) -> Result<(), BackendError> {
        self.ctx.check()?;
        out.clear();
        let sigma_offset = 4 * self.capacity * (floats_per_sample_acts(self.model.grid.output_dim()) - 1);
        for (c, chunk) in points.chunks(self.capacity as usize).enumerate() {
            self.packed.clear();
            for p in chunk {
                self.packed.extend_from_slice(p);
                self.packed.extend_from_slice(&[0.0; SAMPLE_STRIDE - 3]);
            }
            self.ctx.queue.write_buffer(&self.bufs.samples, 0, bytemuck::cast_slice(&self.packed));
            let cfg = GpuConfig { n_points: chunk.len() as u32, ..self.base };
            self.write_config(&cfg);
            let mut enc = self.ctx.device.create_command_encoder(&Default::default());
            if c == 0 {
                self.copy_weights(&mut enc);
            }
            {
                let mut pass = enc.begin_compute_pass(&Default::default());
                self.dispatch(&mut pass, Kernel::Densities, (chunk.len().div_ceil(TILE) as u32, 1));
            }
            let head = 4 * CONTROL_WORDS as u64;
            enc.copy_buffer_to_buffer(&self.bufs.acts, sigma_offset, &self.bufs.readback, head, 4 * chunk.len() as u64);
            self.ctx.queue.submit([enc.finish()]);
            let words = self.read_back(head + 4 * chunk.len() as u64)?;
            out.extend(words[CONTROL_WORDS..].iter().map(|w| f32::from_bits(*w)));
        }
        Ok(())
    }

    fn step_batch(&self, train: &TrainConfig) -> (usize, usize) {
        step_batch_on(self.ctx.is_hardware(), self.max_capacity, train)
    }

    fn update_occupancy(
        &mut self,
        grid: &mut OccupancyGrid,
        seed: u32,
        _buffers: &mut UpdateBuffers,
    ) -> Result<(), BackendError> {
        self.update_occupancy_on_device(grid, seed)
    }

    fn receive_occupancy(&mut self, grid: &mut OccupancyGrid, wait: bool) -> Result<(), BackendError> {
        self.receive_estimates(grid, wait)
    }

    fn occupancy_estimates(&self, grid: &OccupancyGrid) -> Result<Option<Vec<f32>>, BackendError> {
        self.device_estimates(grid)
    }

    fn set_exposure_slots(&mut self, in_use: &[bool], reset: &[usize]) -> Result<(), BackendError> {
        self.ctx.check()?;
        let slots = self.model.exposure_slots;
        let words: Vec<u32> = (0..slots).map(|s| in_use.get(s).copied().unwrap_or(false) as u32).collect();
        let q = &self.ctx.queue;
        if !words.is_empty() {
            q.write_buffer(&self.bufs.exposure_in_use, 0, bytemuck::cast_slice(&words));
        }
        let o = self.model.exposure_offset();
        for &s in reset.iter().filter(|&&s| s < slots) {
            let at = 4 * (o + 3 * s) as u64;
            for buf in [&self.bufs.params, &self.bufs.adam_m, &self.bufs.adam_v] {
                q.write_buffer(buf, at, bytemuck::cast_slice(&[0.0f32; 3]));
            }
        }
        Ok(())
    }

    fn state(&self) -> Result<BackendState, BackendError> {
        let n = self.model.param_count();
        let params = self.read_buffer(&self.bufs.params, 0, n)?;
        let adam_m = self.read_buffer(&self.bufs.adam_m, 0, n)?;
        let adam_v = self.read_buffer(&self.bufs.adam_v, 0, n)?;
        let control = self.read_buffer(&self.bufs.control, 0, CONTROL_WORDS)?;
        Ok(BackendState { params, adam_m, adam_v, adam_step: control[CTRL_ADAM_STEP].to_bits() as u64 })
    }

    fn load_state(&mut self, state: BackendState) -> Result<(), String> {
        state.check_fits(&self.model)?;
        let q = &self.ctx.queue;
        q.write_buffer(&self.bufs.params, 0, bytemuck::cast_slice(&state.params));
        q.write_buffer(&self.bufs.adam_m, 0, bytemuck::cast_slice(&state.adam_m));
        q.write_buffer(&self.bufs.adam_v, 0, bytemuck::cast_slice(&state.adam_v));
        let step = state.adam_step.min(u32::MAX as u64) as u32;
        q.write_buffer(&self.bufs.control, 4 * CTRL_ADAM_STEP as u64, bytemuck::bytes_of(&step));
        let mut enc = self.ctx.device.create_command_encoder(&Default::default());
        enc.clear_buffer(&self.bufs.grad_hash, 0, None);
        enc.clear_buffer(&self.bufs.grad_dense, 0, None);
        q.submit([enc.finish()]);
        self.wait().map_err(|e| e.to_string())
    }
}

#[cfg(test)]
mod tests;
