//! The layout the host and the kernels share: the configuration struct (binding 0), the strides
//! and control words of the buffers, and the dispatch sizes of the kernels.

use crate::model::{DENSITY_OUT, Model, WIDTH};
use crate::sh::SH_DIM;

/// The configuration every kernel reads (binding 0), field for field `Config` of
/// `shaders/common.wgsl`.
#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct GpuConfig {
    pub(super) n_rays: u32,
    pub(super) capacity: u32,
    pub(super) levels: u32,
    pub(super) features: u32,
    pub(super) table_mask: u32,
    pub(super) enc_dim: u32,
    pub(super) level_params: u32,
    pub(super) hash_params: u32,
    pub(super) density_offset: u32,
    pub(super) color_offset: u32,
    pub(super) water_offset: u32,
    pub(super) medium_offset: u32,
    pub(super) param_count: u32,
    pub(super) medium_on: u32,
    /// [`RENDER_WATER`] and [`RENDER_FRONT_DEPTH`].
    pub(super) render_flags: u32,
    pub(super) n_points: u32,
    pub(super) log_density_offset: f32,
    pub(super) near: f32,
    pub(super) far: f32,
    pub(super) cone_angle: f32,
    pub(super) min_step: f32,
    pub(super) max_step: f32,
    pub(super) max_samples_per_ray: u32,
    pub(super) log_stop: f32,
    pub(super) min_transmittance: f32,
    pub(super) cell: f32,
    pub(super) occ_slot_mask: u32,
    pub(super) occ_cell_offset: u32,
    pub(super) occ_keys_offset: u32,
    pub(super) occ_cells: u32,
    pub(super) occ_window: u32,
    pub(super) occ_seed: u32,
    pub(super) occ_random: f32,
    pub(super) occ_decay: f32,
    pub(super) occ_threshold: f32,
    pub(super) pose_gradients: u32,
    pub(super) frozen: u32,
    pub(super) view_weight: f32,
    pub(super) huber_delta: f32,
    pub(super) transmittance_weight: f32,
    /// Also what makes `scales` start at a multiple of 16 bytes, as a uniform array must.
    pub(super) distortion_weight: f32,
    pub(super) norm: f32,
    pub(super) lr: f32,
    pub(super) beta1: f32,
    pub(super) beta2: f32,
    pub(super) epsilon: f32,
    pub(super) medium_lr_factor: f32,
    pub(super) k_splits: u32,
    pub(super) mlp_params: u32,
    pub(super) dense_params: u32,
    pub(super) exposure_offset: u32,
    pub(super) exposure_slots: u32,
    pub(super) scales: [f32; 32],
    pub(super) level_weights: [f32; 32],
}

/// `render_flags`: the render goes through the water (training always does).
pub(super) const RENDER_WATER: u32 = 1;
/// `render_flags`: the render's depth is the front of the surface
/// ([`crate::composite::SurfaceDepth::Front`]) instead of the median.
pub(super) const RENDER_FRONT_DEPTH: u32 = 2;

/// Floats per ray in the rays buffer, per sample in the samples buffer, per ray of results.
pub(super) const RAY_STRIDE: usize = 11;
pub(super) const SAMPLE_STRIDE: usize = 6;
pub(super) const RAY_GRAD_STRIDE: usize = 68;
/// Where a training ray's pose gradient (origin, direction) starts in its row of results.
pub(super) const RAY_POSE: usize = 62;
pub(super) const RAY_STATE_STRIDE: usize = 35;
/// Samples per ray and round of a render (`RENDER_ROUND` in `common.wgsl`).
pub(super) const RENDER_ROUND: usize = 24;
/// Control words (see `common.wgsl`).
pub(super) const CONTROL_WORDS: usize = 16;
pub(super) const CTRL_TOTAL: usize = 0;
pub(super) const CTRL_USED: usize = 1;
pub(super) const CTRL_NONFINITE: usize = 5;
pub(super) const CTRL_ADAM_STEP: usize = 6;
pub(super) const CTRL_LOSS: usize = 9;
pub(super) const CTRL_MSE: usize = 10;
pub(super) const CTRL_DROPPED: usize = 11;
/// Samples a render evaluated, summed over its rounds and chunks.
pub(super) const CTRL_EVALUATED: usize = 13;
/// Cells per workgroup of the occupancy update's partial sums (`OCC_SUM_CELLS` in
/// `occupancy_lookup.wgsl`).
pub(super) const OCC_SUM_CELLS: usize = 1024;
/// Sample splits of the weight-gradient sums.
pub(super) const K_SPLITS: u32 = 64;
/// Widest encoding the kernels hold per thread (levels × features).
pub(super) const MAX_ENC: usize = 64;
/// vec4s of the MLP weights' uniform buffer at the widest encoding (`MLP_VEC4` in `common.wgsl`).
pub(super) const MLP_VEC4: u64 =
    ((MAX_ENC * WIDTH + WIDTH * DENSITY_OUT + (DENSITY_OUT + SH_DIM) * WIDTH + WIDTH * WIDTH + WIDTH * 3) / 4) as u64;
/// Steps whose statistics may be in flight before a step waits for the oldest.
pub(super) const STATS_IN_FLIGHT: usize = 3;
/// Samples the buffers hold at first (they grow when a step needs more).
pub(super) const INITIAL_CAPACITY: u64 = 1 << 17;
/// Rays the buffers hold at first.
pub(super) const INITIAL_RAYS: usize = 8192;
/// Most workgroups per dimension of a dispatch (WebGPU's guaranteed limit).
pub(super) const MAX_GROUPS: u32 = 65535;
/// Threads of `adam.wgsl`: one per four hash-table entries, then one per parameter left.
pub(super) fn adam_threads(model: &Model) -> usize {
    let hash4 = model.grid.param_count() / 4;
    hash4 + model.param_count() - 4 * hash4
}

/// Workgroups of `reduce.wgsl`: a thread per MLP weight, then a workgroup per value summed over
/// the rays (the water, medium and exposure gradients, the loss and the squared error).
pub(super) fn reduce_groups(cfg: &GpuConfig) -> u32 {
    cfg.mlp_params.div_ceil(64) + (cfg.dense_params - cfg.mlp_params) + 2
}

/// Workgroups of `weight_grad.wgsl` per sample split: a thread per block of 8 inputs × 8
/// outputs of each MLP layer.
pub(super) fn weight_grad_groups(enc: u32) -> u32 {
    let (w, d, c, o) = (WIDTH as u32, DENSITY_OUT as u32, (DENSITY_OUT + SH_DIM) as u32, 3u32);
    let layers = [(enc, w), (w, d), (c, w), (w, w), (w, o)];
    let blocks: u32 = layers.iter().map(|&(din, dout)| din.div_ceil(8) * dout.div_ceil(8)).sum();
    blocks.div_ceil(64)
}

/// Samples per workgroup of the per-sample network kernels (`TILE` in `common.wgsl`).
pub(super) const TILE: usize = 64;

pub(super) fn floats_per_sample_acts(enc: usize) -> u64 {
    (enc + WIDTH + DENSITY_OUT + SH_DIM + 2 * WIDTH + 3 + 1) as u64
}
pub(super) fn floats_per_sample_dacts() -> u64 {
    // the last 19: the pose gradients' per-sample terms (`POSE_FLOATS` in `common.wgsl`)
    (WIDTH + DENSITY_OUT + 2 * WIDTH + 3 + 1 + 3 + 19) as u64
}

/// Workgroups for `threads` threads of 64, as (x, y) within the per-dimension limit.
pub(super) fn groups_2d(threads: usize) -> (u32, u32) {
    let groups = threads.div_ceil(64).max(1) as u64;
    let x = groups.min(MAX_GROUPS as u64);
    (x as u32, groups.div_ceil(x) as u32)
}
