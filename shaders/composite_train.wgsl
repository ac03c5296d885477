// Compositing, Huber loss and its backward per training ray (as `cpu.rs`'s `train_samples`
// with `composite::backward`, `composite::transmittance_loss` and `composite::distortion_loss`):
// writes dL/dσ and dL/dc of every sample, and per ray the gradient of the water weights and the
// medium, the loss and the squared error (`ray_grads`, summed over rays by `reduce.wgsl`).

@group(0) @binding(1) var<storage, read> params: array<f32>;
@group(0) @binding(2) var<storage, read> rays: array<f32>;
@group(0) @binding(3) var<storage, read> ray_samples: array<u32>;
@group(0) @binding(4) var<storage, read> samples: array<f32>;
@group(0) @binding(5) var<storage, read> acts: array<f32>;
@group(0) @binding(6) var<storage, read_write> dacts: array<f32>;
@group(0) @binding(7) var<storage, read_write> ray_grads: array<f32>;

const TRANSMITTANCE_LOSS_SCALE: f32 = 0.1;
const DISTORTION_OPACITY_FLOOR: f32 = 0.1;

// Huber loss and its derivative.
fn huber(err: f32, delta: f32) -> vec2<f32> {
    let a = abs(err);
    if (a <= delta) {
        return vec2<f32>(0.5 * err * err, err);
    }
    return vec2<f32>(delta * (a - 0.5 * delta), delta * sign(err));
}

// ℓ(T) and ℓ'(T) of SeaThru's accuracy loss.
fn transmittance_term(t: f32) -> vec2<f32> {
    let s = TRANSMITTANCE_LOSS_SCALE;
    let a = exp(-t / s);
    let b = exp(-(1.0 - t) / s);
    let p = a + b;
    return vec2<f32>(-log(p), (a - b) / (s * p));
}

fn sigma_at(i: u32) -> f32 {
    return acts[acts_sigma() + i];
}
fn dt_at(i: u32) -> f32 {
    return samples[i * SAMPLE_STRIDE + 4u];
}

fn t_at(i: u32) -> f32 {
    return samples[i * SAMPLE_STRIDE + 3u];
}

// One sample of the distortion loss's passes: the transmittance after it, its weight, its
// interval's middle, Σ_j w_j·|m_k − m_j| and ∂P/∂w_k, from the sums of w and w·m before it and
// over the whole ray.
struct DistortionSample {
    next: f32,
    w: f32,
    m: f32,
    spread: f32,
    slope: f32,
}

fn distortion_sample(i: u32, trans: f32, before: vec2<f32>, total: vec2<f32>) -> DistortionSample {
    let next = trans * exp(-sigma_at(i) * dt_at(i));
    let w = trans - next;
    let m = t_at(i) + 0.5 * dt_at(i);
    let after = total - before - vec2<f32>(w, w * m);
    let spread = m * before.x - before.y + after.y - m * after.x;
    return DistortionSample(next, w, m, spread, 2.0 * spread + (2.0 / 3.0) * w * dt_at(i));
}

// composite::distortion_loss (normalized by the ray's opacity) over its first `used` samples:
// adds the gradient to dL/dσ (already written by the compositing's backward) and returns the
// weighted term.
fn distortion_loss(base: u32, used: u32, weight: f32) -> f32 {
    var total = vec2<f32>(0.0);
    var trans = 1.0;
    for (var j = 0u; j < used; j++) {
        let s = distortion_sample(base + j, trans, vec2<f32>(0.0), vec2<f32>(0.0));
        total += vec2<f32>(s.w, s.w * s.m);
        trans = s.next;
    }
    var loss = 0.0;
    var gw_total = 0.0;
    var before = vec2<f32>(0.0);
    trans = 1.0;
    for (var j = 0u; j < used; j++) {
        let s = distortion_sample(base + j, trans, before, total);
        loss += s.w * s.spread + s.w * s.w * dt_at(base + j) / 3.0;
        gw_total += s.slope * s.w;
        before += vec2<f32>(s.w, s.w * s.m);
        trans = s.next;
    }
    // normalized by the opacity: h_k = g_k/D − c
    let norm = total.x * total.x + DISTORTION_OPACITY_FLOOR * DISTORTION_OPACITY_FLOOR;
    let c = 2.0 * total.x * loss / (norm * norm);
    let hw_total = gw_total / norm - c * total.x;
    var through = 0.0;
    before = vec2<f32>(0.0);
    trans = 1.0;
    for (var j = 0u; j < used; j++) {
        let i = base + j;
        let s = distortion_sample(i, trans, before, total);
        let h = s.slope / norm - c;
        through += h * s.w;
        dacts[dacts_sigma() + i] = dacts[dacts_sigma() + i] + weight * dt_at(i) * (h * s.next - (hw_total - through));
        before += vec2<f32>(s.w, s.w * s.m);
        trans = s.next;
    }
    return weight * loss / norm;
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let r = thread_index(gid, groups);
    if (r >= cfg.n_rays) {
        return;
    }
    let base = ray_samples[2u * r];
    let count = ray_samples[2u * r + 1u] & ~RAY_DROPPED;
    if ((ray_samples[2u * r + 1u] & RAY_DROPPED) != 0u) {
        // left out of the step (its samples did not all fit): no gradient, no loss
        for (var j = 0u; j < count; j++) {
            let i = base + j;
            dacts[dacts_sigma() + i] = 0.0;
            dacts[dacts_rgb() + i * 3u] = 0.0;
            dacts[dacts_rgb() + i * 3u + 1u] = 0.0;
            dacts[dacts_rgb() + i * 3u + 2u] = 0.0;
        }
        for (var j = 0u; j < RAY_GRAD_STRIDE; j++) {
            ray_grads[r * RAY_GRAD_STRIDE + j] = 0.0;
        }
        return;
    }
    let m = medium_of_params();
    let dir = ray_dir(r);
    let water = water_color(dir);
    let out = composite_forward(base, count, m, water);
    let target_rgb = vec3<f32>(rays[r * RAY_STRIDE + 6u], rays[r * RAY_STRIDE + 7u], rays[r * RAY_STRIDE + 8u]);
    // the keyframe's exposure scales what the ray composites to
    let slot = bitcast<u32>(rays[r * RAY_STRIDE + 10u]);
    let has_exposure = slot < cfg.exposure_slots;
    var gain = vec3<f32>(1.0);
    if (has_exposure) {
        for (var c = 0u; c < 3u; c++) {
            gain[c] = exp(params[cfg.exposure_offset + 3u * slot + c]);
        }
    }
    var loss = 0.0;
    var sq = 0.0;
    var d_color: vec3<f32>;
    var d_exposure = vec3<f32>(0.0);
    for (var c = 0u; c < 3u; c++) {
        let seen = gain[c] * out.rgb[c];
        let err = seen - target_rgb[c];
        let h = huber(err, cfg.huber_delta);
        loss += h.x;
        sq += err * err;
        d_color[c] = h.y * cfg.norm * gain[c];
        if (has_exposure) {
            d_exposure[c] = h.y * cfg.norm * seen;
        }
    }
    // backward of the compositing (composite::backward with d_depth = 0)
    var trans = 1.0;
    var e_part = vec3<f32>(0.0);
    let e_total = out.rgb - water;
    var backscattered = vec3<f32>(0.0);
    var g_att = vec3<f32>(0.0);
    var g_bs = vec3<f32>(0.0);
    for (var j = 0u; j < count; j++) {
        let i = base + j;
        let dr = dacts_rgb() + i * 3u;
        if (j >= out.used) {
            dacts[dacts_sigma() + i] = 0.0;
            dacts[dr] = 0.0;
            dacts[dr + 1u] = 0.0;
            dacts[dr + 2u] = 0.0;
            continue;
        }
        let t = samples[i * SAMPLE_STRIDE + 3u];
        let dt = dt_at(i);
        let alpha = 1.0 - exp(-sigma_at(i) * dt);
        let w = alpha * trans;
        let t_next = trans * (1.0 - alpha);
        let tr = transmittances(m, t);
        let c = sample_rgb(i);
        var ds = 0.0;
        for (var k = 0u; k < 3u; k++) {
            let att = tr[0][k];
            let bs = tr[1][k];
            let e = att * c[k] - water[k] * bs;
            e_part[k] = e_part[k] + w * e;
            backscattered[k] = backscattered[k] + w * bs;
            dacts[dr + k] = w * att * d_color[k];
            ds = ds + d_color[k] * (t_next * e - (e_total[k] - e_part[k]));
            g_att[k] = g_att[k] - d_color[k] * w * t * att * c[k];
            g_bs[k] = g_bs[k] + d_color[k] * w * t * water[k] * bs;
        }
        dacts[dacts_sigma() + i] = dt * ds;
        trans = t_next;
    }
    // SeaThru's transmittance loss, the mean over the ray's samples
    if (cfg.transmittance_weight > 0.0 && out.used > 0u) {
        let weight = cfg.transmittance_weight * 3.0 * cfg.norm / f32(out.used);
        var tl = 0.0;
        var total = 0.0;
        var tr1 = 1.0;
        for (var j = 0u; j < out.used; j++) {
            let lt = transmittance_term(tr1);
            tl += lt.x;
            total += lt.y * tr1;
            tr1 = tr1 * exp(-sigma_at(base + j) * dt_at(base + j));
        }
        var tr2 = 1.0;
        var through = 0.0;
        for (var j = 0u; j < out.used; j++) {
            let i = base + j;
            let lt = transmittance_term(tr2);
            through += lt.y * tr2;
            dacts[dacts_sigma() + i] = dacts[dacts_sigma() + i] - weight * dt_at(i) * (total - through);
            tr2 = tr2 * exp(-sigma_at(i) * dt_at(i));
        }
        loss += weight * tl / (3.0 * cfg.norm);
    }
    // mip-NeRF 360's distortion loss on the object weights (composite::distortion_loss)
    if (cfg.distortion_weight > 0.0 && out.used > 0u) {
        loss += distortion_loss(base, out.used, cfg.distortion_weight * 3.0 * cfg.norm) / (3.0 * cfg.norm);
    }
    // the water weights: d/dw[j·3+k] = SH_j · dC/dc_med[k] · c_med[k](1 − c_med[k])
    let g = r * RAY_GRAD_STRIDE;
    let shv = sh_encode(dir);
    for (var k = 0u; k < 3u; k++) {
        let dl = d_color[k] * (1.0 - backscattered[k]) * water[k] * (1.0 - water[k]);
        for (var j = 0u; j < SH_DIM; j++) {
            ray_grads[g + j * 3u + k] = shv[j] * dl;
        }
        ray_grads[g + RAY_WATER_DL + k] = dl;
    }
    // the medium's raw parameters (through exp, nothing beyond the cap)
    let o = cfg.medium_offset;
    for (var k = 0u; k < 3u; k++) {
        var ga = 0.0;
        var gb = 0.0;
        if (cfg.medium_on != 0u) {
            if (params[o + k] < MAX_MEDIUM_LOG) {
                ga = g_att[k] * m.attenuation[k];
            }
            if (params[o + 3u + k] < MAX_MEDIUM_LOG) {
                gb = g_bs[k] * m.backscatter[k];
            }
        }
        ray_grads[g + 48u + k] = ga;
        ray_grads[g + 51u + k] = gb;
    }
    ray_grads[g + 54u] = loss;
    ray_grads[g + 55u] = sq;
    for (var k = 0u; k < 3u; k++) {
        ray_grads[g + 56u + k] = d_exposure[k];
    }
}
