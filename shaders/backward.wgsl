// Backward through the network (as `Model::backward` and `HashGrid::backward_level`), one
// sample per thread like the forward pass: from dL/dσ and dL/dc (written by
// `composite_train.wgsl`) to the gradients of every layer's output (stored for
// `weight_grad.wgsl`) and of the encoding, scattered into the hash table's gradient with
// atomics (`grad_hash_add`, from an atomics prelude). A layer's input gradient
// dx[a] = Σ_b dy[b]·W[a][b] reads the weights at the same address in every thread. With
// `cfg.pose_gradients` it also stores the sample's terms of its ray's pose gradient
// (`dacts_pose`: dL/d position through the hash grid, dL/d the SH inputs of the color MLP);
// with `cfg.frozen` it scatters nothing into the hash table's gradient.

@group(0) @binding(1) var<uniform> weights: array<vec4<f32>, MLP_VEC4>;
@group(0) @binding(2) var<storage, read> samples: array<f32>;
@group(0) @binding(3) var<storage, read> control: array<u32>;
@group(0) @binding(4) var<storage, read> acts: array<f32>;
@group(0) @binding(5) var<storage, read_write> dacts: array<f32>;
@group(0) @binding(7) var<storage, read> params: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let i = wid.x * TILE + lid;
    if (i >= control[CTRL_USED]) {
        return;
    }
    let d1 = density_out_weights();
    let c0 = color_in_weights();
    let c1 = color_hidden_weights();
    let c2 = color_out_weights();
    // through the sigmoid
    var dc: array<f32, 3>;
    for (var b = 0u; b < 3u; b++) {
        let c = acts[acts_rgb() + i * 3u + b];
        dc[b] = dacts[dacts_rgb() + i * 3u + b] * c * (1.0 - c);
        dacts[dacts_col_out() + i * 3u + b] = dc[b];
    }
    // color MLP: 3 → 64 (through the ReLU of h3)
    var g: array<f32, 64>;
    for (var a = 0u; a < WIDTH; a++) {
        var v = 0.0;
        if (acts[acts_h3() + i * WIDTH + a] > 0.0) {
            for (var b = 0u; b < 3u; b++) {
                v += dc[b] * wt(c2 + a * 3u + b);
            }
        }
        g[a] = v;
        dacts[dacts_h3() + i * WIDTH + a] = v;
    }
    // 64 → 64 (through the ReLU of h2)
    var h: array<f32, 64>;
    for (var a = 0u; a < WIDTH; a++) {
        var v = 0.0;
        if (acts[acts_h2() + i * WIDTH + a] > 0.0) {
            for (var b = 0u; b < WIDTH; b++) {
                v += g[b] * wt(c1 + a * WIDTH + b);
            }
        }
        h[a] = v;
        dacts[dacts_h2() + i * WIDTH + a] = v;
    }
    // 64 → the 16 density outputs (the color MLP's first inputs)
    var dd: array<f32, 16>;
    for (var a = 0u; a < DENSITY_OUT; a++) {
        var v = 0.0;
        for (var b = 0u; b < WIDTH; b++) {
            v += h[b] * wt(c0 + a * WIDTH + b);
        }
        dd[a] = v;
    }
    // σ = exp(x) adds its own gradient to the first density output (below the cap)
    if (acts[acts_col_in() + i * COLOR_IN] + cfg.log_density_offset < MAX_LOG_DENSITY) {
        dd[0] += dacts[dacts_sigma() + i] * acts[acts_sigma() + i];
    }
    for (var a = 0u; a < DENSITY_OUT; a++) {
        dacts[dacts_dens_out() + i * DENSITY_OUT + a] = dd[a];
    }
    let pose = cfg.pose_gradients != 0u;
    if (pose) {
        // the color MLP's SH inputs, the direction's way into the color
        for (var a = 0u; a < SH_DIM; a++) {
            var v = 0.0;
            for (var b = 0u; b < WIDTH; b++) {
                v += h[b] * wt(c0 + (DENSITY_OUT + a) * WIDTH + b);
            }
            dacts[dacts_pose() + i * POSE_FLOATS + 3u + a] = select(v * cfg.view_weight, v, a == 0u);
        }
    }
    // density MLP: 16 → 64 (through the ReLU of h1)
    var h1: array<f32, 64>;
    for (var a = 0u; a < WIDTH; a++) {
        var v = 0.0;
        if (acts[acts_h1() + i * WIDTH + a] > 0.0) {
            for (var b = 0u; b < DENSITY_OUT; b++) {
                v += dd[b] * wt(d1 + a * DENSITY_OUT + b);
            }
        }
        h1[a] = v;
        dacts[dacts_h1() + i * WIDTH + a] = v;
    }
    // 64 → the encoding, scattered into the hash table level by level; with `pose` also
    // through the trilinear weights to the position (as `HashGrid::position_gradient`)
    let f = cfg.features;
    let p = i * SAMPLE_STRIDE;
    let pos = vec3<f32>(samples[p], samples[p + 1u], samples[p + 2u]);
    var d_pos = vec3<f32>(0.0);
    for (var level = 0u; level < cfg.levels; level++) {
        let c = corners(level, pos);
        let table = level * cfg.level_params;
        var dv: array<f32, 8>;
        for (var k = 0u; k < f; k++) {
            let a = level * f + k;
            var v = 0.0;
            for (var b = 0u; b < WIDTH; b++) {
                v += h1[b] * wt(a * WIDTH + b);
            }
            // through the level's annealing weight to the level's own features
            v *= level_weight(level);
            dv[k] = v;
            if (v != 0.0 && cfg.frozen == 0u) {
                for (var j = 0u; j < 8u; j++) {
                    grad_hash_add(table + c.idx[j] * f + k, c.w[j] * v);
                }
            }
        }
        if (pose) {
            let scale = cfg.scales[level >> 2u][level & 3u];
            let x = pos * scale + vec3<f32>(0.5);
            let t = x - floor(x);
            var g = vec3<f32>(0.0);
            for (var j = 0u; j < 8u; j++) {
                var v = 0.0;
                for (var k = 0u; k < f; k++) {
                    v += dv[k] * params[table + c.idx[j] * f + k];
                }
                // the corner's weight Π (bit ? t : 1 − t) and its derivative along each axis
                let bit = vec3<f32>(f32(j & 1u), f32((j >> 1u) & 1u), f32(j >> 2u));
                let w = bit * t + (vec3<f32>(1.0) - bit) * (vec3<f32>(1.0) - t);
                let s = 2.0 * bit - vec3<f32>(1.0);
                g += v * vec3<f32>(s.x * w.y * w.z, w.x * s.y * w.z, w.x * w.y * s.z);
            }
            d_pos += g * scale;
        }
    }
    if (pose) {
        let q = dacts_pose() + i * POSE_FLOATS;
        dacts[q] = d_pos.x;
        dacts[q + 1u] = d_pos.y;
        dacts[q + 2u] = d_pos.z;
    }
}
