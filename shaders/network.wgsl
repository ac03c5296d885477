// Prelude of the kernels that evaluate the network (as `model.rs`), one sample per thread:
// hash encoding, density MLP (enc → 64 → 16, ReLU, no biases), color MLP ([16 density
// outputs, SH(direction)] → 64 → 64 → 3, sigmoid). Weights are row-major `din × dout` per
// layer, read from `params` (every thread of a workgroup reads the same weight at the same
// time: one broadcast load). Activations go to `acts` in the regions of `common.wgsl`, sample-
// major, for the backward pass.

// Encodes sample `i` at `pos`; returns the encoding and stores it.
fn encode_position(i: u32, pos: vec3<f32>) -> array<f32, 64> {
    var enc: array<f32, 64>;
    let f = cfg.features;
    for (var level = 0u; level < cfg.levels; level++) {
        let c = corners(level, pos);
        let table = level * cfg.level_params;
        for (var k = 0u; k < f; k++) {
            var a = 0.0;
            for (var j = 0u; j < 8u; j++) {
                a += c.w[j] * params[table + c.idx[j] * f + k];
            }
            enc[level * f + k] = a;
            acts[acts_enc() + i * cfg.enc_dim + level * f + k] = a;
        }
    }
    return enc;
}

// Density MLP of sample `i`: stores the hidden layer and returns the 16 outputs.
fn density_mlp(i: u32, enc: array<f32, 64>) -> array<f32, 16> {
    var h: array<f32, 64>;
    let w0 = cfg.density_offset;
    for (var b = 0u; b < WIDTH; b++) {
        var a = 0.0;
        for (var k = 0u; k < cfg.enc_dim; k++) {
            a += enc[k] * params[w0 + k * WIDTH + b];
        }
        h[b] = max(a, 0.0);
        acts[acts_h1() + i * WIDTH + b] = h[b];
    }
    let w1 = w0 + cfg.enc_dim * WIDTH;
    var out: array<f32, 16>;
    for (var b = 0u; b < DENSITY_OUT; b++) {
        var a = 0.0;
        for (var k = 0u; k < WIDTH; k++) {
            a += h[k] * params[w1 + k * DENSITY_OUT + b];
        }
        out[b] = a;
    }
    return out;
}

// σ of the density outputs.
fn sigma_of(dens_out0: f32) -> f32 {
    return log_density_to_sigma(dens_out0 + cfg.log_density_offset);
}

// Color MLP of sample `i` seen along `dir`: stores its input and hidden layers and the color.
fn color_mlp(i: u32, dens: array<f32, 16>, dir: vec3<f32>) -> vec3<f32> {
    var x: array<f32, 32>;
    let shv = sh_encode(dir);
    for (var k = 0u; k < DENSITY_OUT; k++) {
        x[k] = dens[k];
        x[DENSITY_OUT + k] = shv[k];
    }
    for (var k = 0u; k < COLOR_IN; k++) {
        acts[acts_col_in() + i * COLOR_IN + k] = x[k];
    }
    var h2: array<f32, 64>;
    let w0 = cfg.color_offset;
    for (var b = 0u; b < WIDTH; b++) {
        var a = 0.0;
        for (var k = 0u; k < COLOR_IN; k++) {
            a += x[k] * params[w0 + k * WIDTH + b];
        }
        h2[b] = max(a, 0.0);
        acts[acts_h2() + i * WIDTH + b] = h2[b];
    }
    var h3: array<f32, 64>;
    let w1 = w0 + COLOR_IN * WIDTH;
    for (var b = 0u; b < WIDTH; b++) {
        var a = 0.0;
        for (var k = 0u; k < WIDTH; k++) {
            a += h2[k] * params[w1 + k * WIDTH + b];
        }
        h3[b] = max(a, 0.0);
        acts[acts_h3() + i * WIDTH + b] = h3[b];
    }
    let w2 = w1 + WIDTH * WIDTH;
    var rgb: vec3<f32>;
    for (var b = 0u; b < 3u; b++) {
        var a = 0.0;
        for (var k = 0u; k < WIDTH; k++) {
            a += h3[k] * params[w2 + k * 3u + b];
        }
        rgb[b] = sigmoid(a);
        acts[acts_rgb() + i * 3u + b] = rgb[b];
    }
    return rgb;
}
