// Prelude of the kernels that evaluate the network (as `model.rs`), tiled: a workgroup of 64
// threads takes TILE samples; each layer's inputs sit in workgroup memory (`tile_a`, `tile_b`,
// sample-major) and each thread computes outputs (sample, neuron) with the neuron fastest, so
// a weight row is read by consecutive threads and an input value is shared by all. Density
// MLP enc → 64 → 16 (ReLU, no biases), color MLP [16 density outputs, SH(direction)] → 64 → 64
// → 3 (sigmoid). Weights are row-major `din × dout` per layer in `params`. Activations go to
// `acts` in the regions of `common.wgsl`, sample-major, for the backward pass. Kernels that
// include this declare `params` and `acts`.

const TILE: u32 = 16u;
const NO_STORE: u32 = 0xffffffffu;

var<workgroup> tile_a: array<f32, 1024>;
var<workgroup> tile_b: array<f32, 1024>;

// Encodes the tile's samples (positions from `position(s)`) into `tile_a` (stride enc_dim)
// and, with `store`, into the activations.
fn encode_tile(lid: u32, count: u32, s0: u32, store: bool) {
    let f = cfg.features;
    let e = cfg.enc_dim;
    for (var t = lid; t < count * cfg.levels; t += 64u) {
        let s = t / cfg.levels;
        let level = t - s * cfg.levels;
        let c = corners(level, position(s0 + s));
        let table = level * cfg.level_params;
        for (var k = 0u; k < f; k++) {
            var a = 0.0;
            for (var j = 0u; j < 8u; j++) {
                a += c.w[j] * params[table + c.idx[j] * f + k];
            }
            tile_a[s * e + level * f + k] = a;
            if (store) {
                acts[acts_enc() + (s0 + s) * e + level * f + k] = a;
            }
        }
    }
}

// One layer from `tile_a` (width din) to `tile_b` (width dout), weights at `w`.
fn dense_ab(lid: u32, count: u32, s0: u32, w: u32, din: u32, dout: u32, relu: bool, store: u32) {
    for (var t = lid; t < count * dout; t += 64u) {
        let s = t / dout;
        let b = t - s * dout;
        var acc = 0.0;
        for (var k = 0u; k < din; k++) {
            acc += tile_a[s * din + k] * params[w + k * dout + b];
        }
        if (relu) {
            acc = max(acc, 0.0);
        }
        tile_b[s * dout + b] = acc;
        if (store != NO_STORE) {
            acts[store + (s0 + s) * dout + b] = acc;
        }
    }
}

// The same from `tile_b` to `tile_a`.
fn dense_ba(lid: u32, count: u32, s0: u32, w: u32, din: u32, dout: u32, relu: bool, store: u32) {
    for (var t = lid; t < count * dout; t += 64u) {
        let s = t / dout;
        let b = t - s * dout;
        var acc = 0.0;
        for (var k = 0u; k < din; k++) {
            acc += tile_b[s * din + k] * params[w + k * dout + b];
        }
        if (relu) {
            acc = max(acc, 0.0);
        }
        tile_a[s * dout + b] = acc;
        if (store != NO_STORE) {
            acts[store + (s0 + s) * dout + b] = acc;
        }
    }
}

// The density MLP of the encoded tile: leaves the 16 outputs in `tile_a` (stride 16) and
// writes σ of each sample.
fn density_tile(lid: u32, count: u32, s0: u32, store: bool) {
    var h1 = NO_STORE;
    if (store) {
        h1 = acts_h1();
    }
    dense_ab(lid, count, s0, cfg.density_offset, cfg.enc_dim, WIDTH, true, h1);
    workgroupBarrier();
    dense_ba(lid, count, s0, cfg.density_offset + cfg.enc_dim * WIDTH, WIDTH, DENSITY_OUT, false, NO_STORE);
    workgroupBarrier();
    for (var s = lid; s < count; s += 64u) {
        acts[acts_sigma() + s0 + s] = log_density_to_sigma(tile_a[s * DENSITY_OUT] + cfg.log_density_offset);
    }
}
