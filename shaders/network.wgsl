// Prelude of the kernels that evaluate the network (as `model.rs`), tiled: a workgroup of 64
// threads takes TILE samples; each layer's inputs sit in workgroup memory (`tiles`: two halves,
// A and B, sample-major) and each thread computes outputs (sample, neuron) with the neuron
// fastest, so a weight row is read by consecutive threads and an input value is shared by all. Density
// MLP enc → 64 → 16 (ReLU, no biases), color MLP [16 density outputs, SH(direction)] → 64 → 64
// → 3 (sigmoid). Weights are row-major `din × dout` per layer in `params`. Activations go to
// `acts` in the regions of `common.wgsl`, sample-major, for the backward pass. Kernels that
// include this declare `params`, `samples` and `acts`.

const TILE: u32 = 16u;
const NO_STORE: u32 = 0xffffffffu;

// the two halves of the tiles
const A: u32 = 0u;
const B: u32 = 1024u;
var<workgroup> tiles: array<f32, 2048>;

fn position(i: u32) -> vec3<f32> {
    let s = i * SAMPLE_STRIDE;
    return vec3<f32>(samples[s], samples[s + 1u], samples[s + 2u]);
}

// Encodes the tile's samples into half A (stride enc_dim)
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
            tiles[A + s * e + level * f + k] = a;
            if (store) {
                acts[acts_enc() + (s0 + s) * e + level * f + k] = a;
            }
        }
    }
}

// One layer from the half at `src` (width din) to the one at `dst` (width dout), weights at `w`.
fn dense(lid: u32, count: u32, s0: u32, src: u32, dst: u32, w: u32, din: u32, dout: u32, relu: bool, store: u32) {
    for (var t = lid; t < count * dout; t += 64u) {
        let s = t / dout;
        let b = t - s * dout;
        var acc = 0.0;
        for (var k = 0u; k < din; k++) {
            acc += tiles[src + s * din + k] * params[w + k * dout + b];
        }
        if (relu) {
            acc = max(acc, 0.0);
        }
        tiles[dst + s * dout + b] = acc;
        if (store != NO_STORE) {
            acts[store + (s0 + s) * dout + b] = acc;
        }
    }
}

// The density MLP of the encoded tile: leaves the 16 outputs in half A (stride 16) and
// writes σ of each sample.
fn density_tile(lid: u32, count: u32, s0: u32, store: bool) {
    var h1 = NO_STORE;
    if (store) {
        h1 = acts_h1();
    }
    dense(lid, count, s0, A, B, cfg.density_offset, cfg.enc_dim, WIDTH, true, h1);
    workgroupBarrier();
    dense(lid, count, s0, B, A, cfg.density_offset + cfg.enc_dim * WIDTH, WIDTH, DENSITY_OUT, false, NO_STORE);
    workgroupBarrier();
    for (var s = lid; s < count; s += 64u) {
        acts[acts_sigma() + s0 + s] = log_density_to_sigma(tiles[A + s * DENSITY_OUT] + cfg.log_density_offset);
    }
}
