// Prelude of the kernels that evaluate the network (as `model.rs`), fused: one thread per
// sample runs the whole network with its layer values in private arrays, and every weight is
// read at an address that is the same for all threads (from the uniform copy of
// `weights.wgsl`). Density MLP
// enc → 64 → 16 (ReLU, no biases), color MLP [16 density outputs, SH(direction)] → 64 → 64 → 3
// (sigmoid). Weights are row-major `din × dout` per layer in `params`. The encoding goes to
// `acts` (the first layer reads it back, its width being the configuration's), and with
// `store` every other activation too, sample-major in the regions of `common.wgsl`, for the
// backward pass. Kernels that include this (after `weights.wgsl`) declare `params`, `samples`,
// `acts` and `weights`.


fn position(i: u32) -> vec3<f32> {
    let s = i * SAMPLE_STRIDE;
    return vec3<f32>(samples[s], samples[s + 1u], samples[s + 2u]);
}

// The hash encoding of sample `i` into its row of the encoding region of `acts`.
fn encode_sample(i: u32) {
    let f = cfg.features;
    let p = position(i);
    let row = acts_enc() + i * cfg.enc_dim;
    for (var level = 0u; level < cfg.levels; level++) {
        let c = corners(level, p);
        let table = level * cfg.level_params;
        for (var k = 0u; k < f; k++) {
            var a = 0.0;
            for (var j = 0u; j < 8u; j++) {
                a += c.w[j] * params[table + c.idx[j] * f + k];
            }
            acts[row + level * f + k] = a * level_weight(level);
        }
    }
}

// The density MLP of sample `i` (its encoding in `acts`): the 16 outputs; with `store` the
// hidden layer goes to `acts`.
fn density_mlp(i: u32, store: bool) -> array<f32, 16> {
    let e = cfg.enc_dim;
    var h: array<f32, 64>;
    for (var b = 0u; b < WIDTH; b++) {
        h[b] = 0.0;
    }
    for (var k = 0u; k < e; k++) {
        let x = acts[acts_enc() + i * e + k];
        let w = k * WIDTH;
        for (var b = 0u; b < WIDTH; b++) {
            h[b] += x * wt(w + b);
        }
    }
    for (var b = 0u; b < WIDTH; b++) {
        h[b] = max(h[b], 0.0);
    }
    if (store) {
        for (var b = 0u; b < WIDTH; b++) {
            acts[acts_h1() + i * WIDTH + b] = h[b];
        }
    }
    let w1 = density_out_weights();
    var o: array<f32, 16>;
    for (var b = 0u; b < DENSITY_OUT; b++) {
        o[b] = 0.0;
    }
    for (var k = 0u; k < WIDTH; k++) {
        let x = h[k];
        for (var b = 0u; b < DENSITY_OUT; b++) {
            o[b] += x * wt(w1 + k * DENSITY_OUT + b);
        }
    }
    return o;
}
