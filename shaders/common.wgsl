// Prelude of every kernel of uw_nerf's GPU backend: the configuration (binding 0), the sizes
// of the network, and the pieces each stage shares (spatial hash, spherical harmonics, the
// medium). Mirrors the CPU backend's `hashgrid.rs`, `sh.rs`, `model.rs` and `composite.rs`;
// `Config` mirrors `GpuConfig` in `gpu/layout.rs` field for field.

struct Config {
    n_rays: u32,
    capacity: u32,
    levels: u32,
    features: u32,
    table_mask: u32,
    enc_dim: u32,
    level_params: u32,
    hash_params: u32,
    density_offset: u32,
    color_offset: u32,
    water_offset: u32,
    medium_offset: u32,
    param_count: u32,
    medium_on: u32,
    // RENDER_WATER | RENDER_FRONT_DEPTH
    render_flags: u32,
    n_points: u32,
    log_density_offset: f32,
    near: f32,
    far: f32,
    cone_angle: f32,
    min_step: f32,
    max_step: f32,
    max_samples_per_ray: u32,
    log_stop: f32,
    min_transmittance: f32,
    cell: f32,
    occ_slot_mask: u32,
    occ_cell_offset: u32,
    // the occupancy buffer's block keys (4 words each, in block order; the header of 4 words
    // before them), its cell count, and an update's window of cells, seed, probability of a
    // random cell, decay and threshold density (`occupancy.rs`)
    occ_keys_offset: u32,
    occ_cells: u32,
    occ_window: u32,
    occ_seed: u32,
    occ_random: f32,
    occ_decay: f32,
    occ_threshold: f32,
    // whether a training step also takes each ray's pose gradient (`pose_gradients.wgsl`), and
    // whether it leaves the model as it is (no hash gradient: test-time pose fitting)
    pose_gradients: u32,
    frozen: u32,
    // coarse-to-fine annealing (BARF, `poses::Annealing`): the weight of the color input's
    // view terms beyond the constant one, and (`level_weights`) of each level's features
    view_weight: f32,
    huber_delta: f32,
    transmittance_weight: f32,
    distortion_weight: f32,
    norm: f32,
    lr: f32,
    beta1: f32,
    beta2: f32,
    epsilon: f32,
    medium_lr_factor: f32,
    k_splits: u32,
    mlp_params: u32,
    dense_params: u32,
    exposure_offset: u32,
    exposure_slots: u32,
    // the hash grid's scale per level, four to an element (at a multiple of 16 bytes, as a
    // uniform array must be: the fields above are 52 words)
    scales: array<vec4<f32>, 8>,
    level_weights: array<vec4<f32>, 8>,
}

fn level_weight(level: u32) -> f32 {
    return cfg.level_weights[level >> 2u][level & 3u];
}

@group(0) @binding(0) var<uniform> cfg: Config;

const WIDTH: u32 = 64u;
const DENSITY_OUT: u32 = 16u;
const SH_DIM: u32 = 16u;
const COLOR_IN: u32 = 32u;
const MAX_ENC: u32 = 64u;
// samples per workgroup of the per-sample network kernels, one per thread (`TILE` in
// `gpu/mod.rs`)
const TILE: u32 = 64u;
// vec4s of the MLP weights at the widest encoding: MAX_ENC·64 + 64·16 + 32·64 + 64·64 + 64·3 floats
const MLP_VEC4: u32 = 2864u;
const MAX_LOG_DENSITY: f32 = 15.0;
// composite::MIN_SURFACE_OPACITY (a test compares them)
const MIN_SURFACE_OPACITY: f32 = 0.05;
// composite::SURFACE_LEVELS and SURFACE_LEVEL_STEP (a test compares them): the object opacities
// at which a rendered ray notes its distance, for the surface depth
const SURFACE_LEVELS: u32 = 20u;
const SURFACE_LEVEL_STEP: f32 = 0.025;
// ln 10: the largest medium coefficient is 10 per metre
const MAX_MEDIUM_LOG: f32 = 2.302585092994046;
// floats per sample in the samples buffer: position, t, dt, ray index (bits)
const SAMPLE_STRIDE: u32 = 6u;
// floats per ray in the rays buffer: origin, direction, target color, jitter, exposure slot
// (bits; NO_EXPOSURE: none)
const RAY_STRIDE: u32 = 11u;
const NO_EXPOSURE: u32 = 0xffffffffu;
// ln of the largest exposure gain (either sign), the CPU backend's MAX_LOG_EXPOSURE
const MAX_LOG_EXPOSURE: f32 = 3.0;
// floats per ray of per-ray results: water weights' gradient (48), medium (6), loss, squared
// error, the gradient of the ray's exposure (3); a render writes rgb and depth in the first four
const RAY_GRAD_STRIDE: u32 = 68u;
// in a training ray's row of `ray_grads`: the loss gradient of its water color through the
// sigmoid (3 floats), and its pose gradient (origin, direction: 6)
const RAY_WATER_DL: u32 = 59u;
const RAY_POSE: u32 = 62u;
// floats per sample of `dacts_pose`: dL/d position (3), dL/d the color input's SH terms (16)
const POSE_FLOATS: u32 = 19u;
// floats per ray of a render's state between rounds: marching (t, samples taken, optical
// depth, done), compositing (rgb, backscattered, depth, transmittance), then marching again
// (pending optical depth of the current cell, distance where the ray leaves it), where the
// object opacity reached each of the SURFACE_LEVELS (negative: not yet) and the first not
// reached yet
const RAY_STATE_STRIDE: u32 = 35u;
// samples per ray and round of a render (the CPU backend's RENDER_ROUND)
const RENDER_ROUND: u32 = 24u;
// control words
const CTRL_TOTAL: u32 = 0u;
const CTRL_USED: u32 = 1u;
const CTRL_DISPATCH: u32 = 2u;
const CTRL_NONFINITE: u32 = 5u;
const CTRL_ADAM_STEP: u32 = 6u;
const CTRL_BC1: u32 = 7u;
const CTRL_BC2: u32 = 8u;
const CTRL_LOSS: u32 = 9u;
const CTRL_MSE: u32 = 10u;
// training rays left out of the step: their samples did not all fit the buffer
const CTRL_DROPPED: u32 = 11u;
// the round of a render's chunk (zeroed with the pass's counters)
const CTRL_ROUND: u32 = 12u;
// samples a render evaluated, summed over its rounds and chunks (zeroed per render)
const CTRL_EVALUATED: u32 = 13u;
// the flag on a training ray's sample count in `ray_samples` when it was left out
const RAY_DROPPED: u32 = 0x80000000u;
// render_flags (gpu::layout's, a test compares them): through the water; the front of the
// surface as depth (composite::Composited::front_depth) instead of the median
const RENDER_WATER: u32 = 1u;
const RENDER_FRONT_DEPTH: u32 = 2u;
// composite::FRONT_LEVEL (a test compares them): the surface level of object opacity 0.25
const FRONT_LEVEL: u32 = 9u;

// Index of a thread in a dispatch of 64-wide workgroups laid out in x and y.
fn thread_index(gid: vec3<u32>, groups: vec3<u32>) -> u32 {
    return gid.x + gid.y * groups.x * 64u;
}

fn sigmoid(x: f32) -> f32 {
    return 1.0 / (1.0 + exp(-x));
}

// σ = exp(min(x, MAX_LOG_DENSITY)).
fn log_density_to_sigma(x: f32) -> f32 {
    return exp(min(x, MAX_LOG_DENSITY));
}

// Activation regions (float offsets) of the per-sample buffers.
fn acts_enc() -> u32 { return 0u; }
fn acts_h1() -> u32 { return cfg.capacity * cfg.enc_dim; }
fn acts_col_in() -> u32 { return acts_h1() + cfg.capacity * WIDTH; }
fn acts_h2() -> u32 { return acts_col_in() + cfg.capacity * COLOR_IN; }
fn acts_h3() -> u32 { return acts_h2() + cfg.capacity * WIDTH; }
fn acts_rgb() -> u32 { return acts_h3() + cfg.capacity * WIDTH; }
fn acts_sigma() -> u32 { return acts_rgb() + cfg.capacity * 3u; }
fn dacts_h1() -> u32 { return 0u; }
fn dacts_dens_out() -> u32 { return cfg.capacity * WIDTH; }
fn dacts_h2() -> u32 { return dacts_dens_out() + cfg.capacity * DENSITY_OUT; }
fn dacts_h3() -> u32 { return dacts_h2() + cfg.capacity * WIDTH; }
fn dacts_col_out() -> u32 { return dacts_h3() + cfg.capacity * WIDTH; }
fn dacts_sigma() -> u32 { return dacts_col_out() + cfg.capacity * 3u; }
fn dacts_rgb() -> u32 { return dacts_sigma() + cfg.capacity; }
fn dacts_pose() -> u32 { return dacts_rgb() + cfg.capacity * 3u; }

// The 8 corners of a position (metres) on a level of the hash grid and their trilinear
// weights: tiny-cuda-nn's +0.5 staggering and spatial hash (primes 1, 2654435761, 805459861).
struct Corners {
    idx: array<u32, 8>,
    w: array<f32, 8>,
}

fn corners(level: u32, pos: vec3<f32>) -> Corners {
    let scale = cfg.scales[level >> 2u][level & 3u];
    let x = pos * scale + vec3<f32>(0.5);
    let fl = floor(x);
    let frac = x - fl;
    let base = vec3<u32>(vec3<i32>(clamp(fl, vec3<f32>(-2147483648.0), vec3<f32>(2147483520.0))));
    let hx = array<u32, 2>(base.x, base.x + 1u);
    let hy = array<u32, 2>(base.y * 2654435761u, (base.y + 1u) * 2654435761u);
    let hz = array<u32, 2>(base.z * 805459861u, (base.z + 1u) * 805459861u);
    let wx = array<f32, 2>(1.0 - frac.x, frac.x);
    let wy = array<f32, 2>(1.0 - frac.y, frac.y);
    let wz = array<f32, 2>(1.0 - frac.z, frac.z);
    var c: Corners;
    for (var k = 0u; k < 8u; k++) {
        let bx = k & 1u;
        let by = (k >> 1u) & 1u;
        let bz = k >> 2u;
        c.idx[k] = (hx[bx] ^ hy[by] ^ hz[bz]) & cfg.table_mask;
        c.w[k] = wx[bx] * wy[by] * wz[bz];
    }
    return c;
}

// Real spherical harmonics to degree 4 (tiny-cuda-nn's constants and signs).
fn sh_encode(d: vec3<f32>) -> array<f32, 16> {
    let x = d.x;
    let y = d.y;
    let z = d.z;
    let xy = x * y;
    let yz = y * z;
    let xz = x * z;
    let x2 = x * x;
    let y2 = y * y;
    let z2 = z * z;
    var o: array<f32, 16>;
    o[0] = 0.28209479177387814;
    o[1] = -0.4886025119029199 * y;
    o[2] = 0.4886025119029199 * z;
    o[3] = -0.4886025119029199 * x;
    o[4] = 1.0925484305920792 * xy;
    o[5] = -1.0925484305920792 * yz;
    o[6] = 0.94617469575756 * z2 - 0.31539156525252;
    o[7] = -1.0925484305920792 * xz;
    o[8] = 0.5462742152960396 * (x2 - y2);
    o[9] = 0.5900435899266435 * y * (y2 - 3.0 * x2);
    o[10] = 2.890611442640554 * xy * z;
    o[11] = 0.4570457994644657 * y * (1.0 - 5.0 * z2);
    o[12] = 0.3731763325901154 * z * (5.0 * z2 - 3.0);
    o[13] = 0.4570457994644657 * x * (1.0 - 5.0 * z2);
    o[14] = 1.445305721320277 * z * (x2 - y2);
    o[15] = 0.5900435899266435 * x * (3.0 * y2 - x2);
    return o;
}

// A medium coefficient of its raw parameter (exp, capped at 10 per metre).
fn medium_coefficient(raw: f32) -> f32 {
    return exp(min(raw, MAX_MEDIUM_LOG));
}
