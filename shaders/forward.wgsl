// The network on every marched sample: σ and color (indirect dispatch, one sample per thread,
// TILE per workgroup), every activation stored for the backward pass.

@group(0) @binding(1) var<storage, read> params: array<f32>;
@group(0) @binding(2) var<storage, read> rays: array<f32>;
@group(0) @binding(3) var<storage, read> samples: array<f32>;
@group(0) @binding(4) var<storage, read> control: array<u32>;
@group(0) @binding(5) var<storage, read_write> acts: array<f32>;
@group(0) @binding(6) var<uniform> weights: array<vec4<f32>, MLP_VEC4>;

@compute @workgroup_size(64)
fn main(@builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let i = wid.x * TILE + lid;
    if (i >= control[CTRL_USED]) {
        return;
    }
    encode_sample(i);
    let d = density_mlp(i, true);
    acts[acts_sigma() + i] = log_density_to_sigma(d[0] + cfg.log_density_offset);
    // the color MLP's input: [density outputs, SH(direction)]
    let r = bitcast<u32>(samples[i * SAMPLE_STRIDE + 5u]);
    let shv = sh_encode(vec3<f32>(rays[r * RAY_STRIDE + 3u], rays[r * RAY_STRIDE + 4u], rays[r * RAY_STRIDE + 5u]));
    var x: array<f32, 32>;
    for (var k = 0u; k < DENSITY_OUT; k++) {
        x[k] = d[k];
        // the view terms beyond the constant one weighed by the annealing
        x[DENSITY_OUT + k] = select(shv[k] * cfg.view_weight, shv[k], k == 0u);
    }
    for (var k = 0u; k < COLOR_IN; k++) {
        acts[acts_col_in() + i * COLOR_IN + k] = x[k];
    }
    // 32 → 64 → 64 (ReLU) → 3 (sigmoid)
    let c0 = color_in_weights();
    var h: array<f32, 64>;
    for (var b = 0u; b < WIDTH; b++) {
        var acc = 0.0;
        for (var k = 0u; k < COLOR_IN; k++) {
            acc += x[k] * wt(c0 + k * WIDTH + b);
        }
        h[b] = max(acc, 0.0);
        acts[acts_h2() + i * WIDTH + b] = h[b];
    }
    let c1 = color_hidden_weights();
    var g: array<f32, 64>;
    for (var b = 0u; b < WIDTH; b++) {
        var acc = 0.0;
        for (var k = 0u; k < WIDTH; k++) {
            acc += h[k] * wt(c1 + k * WIDTH + b);
        }
        g[b] = max(acc, 0.0);
        acts[acts_h3() + i * WIDTH + b] = g[b];
    }
    let c2 = color_out_weights();
    for (var b = 0u; b < 3u; b++) {
        var acc = 0.0;
        for (var k = 0u; k < WIDTH; k++) {
            acc += g[k] * wt(c2 + k * 3u + b);
        }
        acts[acts_rgb() + i * 3u + b] = sigmoid(acc);
    }
}
