// Backward through the network per sample (as `Model::backward` and
// `HashGrid::backward_level`): from dL/dσ and dL/dc (written by `composite_train.wgsl`) to the
// gradients of every layer's output (stored for `weight_grad.wgsl`) and the hash table's
// gradient, scattered with atomics (`grad_hash_add`, from an atomics prelude).

@group(0) @binding(1) var<storage, read> params: array<f32>;
@group(0) @binding(2) var<storage, read> samples: array<f32>;
@group(0) @binding(3) var<storage, read> control: array<u32>;
@group(0) @binding(4) var<storage, read> acts: array<f32>;
@group(0) @binding(5) var<storage, read_write> dacts: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let i = thread_index(gid, groups);
    if (i >= control[CTRL_USED]) {
        return;
    }
    // through the sigmoid
    var d_out: vec3<f32>;
    for (var k = 0u; k < 3u; k++) {
        let s = acts[acts_rgb() + i * 3u + k];
        d_out[k] = dacts[dacts_rgb() + i * 3u + k] * s * (1.0 - s);
        dacts[dacts_col_out() + i * 3u + k] = d_out[k];
    }
    // color MLP, last layer (64 → 3), then through the ReLU
    let c0 = cfg.color_offset;
    let c1 = c0 + COLOR_IN * WIDTH;
    let c2 = c1 + WIDTH * WIDTH;
    var d_h3: array<f32, 64>;
    for (var a = 0u; a < WIDTH; a++) {
        var v = 0.0;
        if (acts[acts_h3() + i * WIDTH + a] > 0.0) {
            v = d_out[0] * params[c2 + a * 3u] + d_out[1] * params[c2 + a * 3u + 1u] + d_out[2] * params[c2 + a * 3u + 2u];
        }
        d_h3[a] = v;
        dacts[dacts_h3() + i * WIDTH + a] = v;
    }
    var d_h2: array<f32, 64>;
    for (var a = 0u; a < WIDTH; a++) {
        var v = 0.0;
        if (acts[acts_h2() + i * WIDTH + a] > 0.0) {
            for (var b = 0u; b < WIDTH; b++) {
                v += d_h3[b] * params[c1 + a * WIDTH + b];
            }
        }
        d_h2[a] = v;
        dacts[dacts_h2() + i * WIDTH + a] = v;
    }
    // to the density outputs (the first 16 inputs of the color MLP), plus σ's own gradient
    var d_dens: array<f32, 16>;
    for (var a = 0u; a < DENSITY_OUT; a++) {
        var v = 0.0;
        for (var b = 0u; b < WIDTH; b++) {
            v += d_h2[b] * params[c0 + a * WIDTH + b];
        }
        d_dens[a] = v;
    }
    let x = acts[acts_col_in() + i * COLOR_IN] + cfg.log_density_offset;
    if (x < MAX_LOG_DENSITY) {
        d_dens[0] += dacts[dacts_sigma() + i] * acts[acts_sigma() + i];
    }
    for (var a = 0u; a < DENSITY_OUT; a++) {
        dacts[dacts_dens_out() + i * DENSITY_OUT + a] = d_dens[a];
    }
    // density MLP (64 → 16), through the ReLU, then to the encoding
    let d1 = cfg.density_offset + cfg.enc_dim * WIDTH;
    var d_h1: array<f32, 64>;
    for (var a = 0u; a < WIDTH; a++) {
        var v = 0.0;
        if (acts[acts_h1() + i * WIDTH + a] > 0.0) {
            for (var b = 0u; b < DENSITY_OUT; b++) {
                v += d_dens[b] * params[d1 + a * DENSITY_OUT + b];
            }
        }
        d_h1[a] = v;
        dacts[dacts_h1() + i * WIDTH + a] = v;
    }
    let s = i * SAMPLE_STRIDE;
    let pos = vec3<f32>(samples[s], samples[s + 1u], samples[s + 2u]);
    let f = cfg.features;
    for (var level = 0u; level < cfg.levels; level++) {
        var g: array<f32, 8>;
        var any = false;
        for (var k = 0u; k < f; k++) {
            var v = 0.0;
            let e = level * f + k;
            for (var b = 0u; b < WIDTH; b++) {
                v += d_h1[b] * params[cfg.density_offset + e * WIDTH + b];
            }
            g[k] = v;
            any = any || v != 0.0;
        }
        if (!any) {
            continue;
        }
        let c = corners(level, pos);
        let table = level * cfg.level_params;
        for (var j = 0u; j < 8u; j++) {
            for (var k = 0u; k < f; k++) {
                grad_hash_add(table + c.idx[j] * f + k, c.w[j] * g[k]);
            }
        }
    }
}
