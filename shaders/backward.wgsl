// Backward through the network (as `Model::backward` and `HashGrid::backward_level`), TILE
// samples per workgroup like the forward pass: from dL/dσ and dL/dc (written by
// `composite_train.wgsl`) to the gradients of every layer's output (stored for
// `weight_grad.wgsl`) and of the encoding, scattered into the hash table's gradient with
// atomics (`grad_hash_add`, from an atomics prelude). Each layer's input gradient is
// computed with the input fastest over the threads, from the transposed weights
// (`transpose.wgsl`).

@group(0) @binding(1) var<storage, read> params_t: array<f32>;
@group(0) @binding(2) var<storage, read> samples: array<f32>;
@group(0) @binding(3) var<storage, read> control: array<u32>;
@group(0) @binding(4) var<storage, read> acts: array<f32>;
@group(0) @binding(5) var<storage, read_write> dacts: array<f32>;

const TILE: u32 = 16u;
const NONE: u32 = 0xffffffffu;

// the two halves of the tiles
const A: u32 = 0u;
const B: u32 = 1024u;
var<workgroup> tiles: array<f32, 2048>;

// dx[s][a] = Σ_b dy[s][b]·W[a][b] for a < n_out, from the half at `src` (width dout) to the
// one at `dst` (width n_out); the transposed weights at `wt` have rows of `wt_stride`. Zero
// where the activation at `mask` (a ReLU output, width n_out) is not positive; stored at
// `store` in `dacts`.
fn dx(lid: u32, count: u32, s0: u32, src: u32, dst: u32, wt: u32, dout: u32, n_out: u32, wt_stride: u32, mask: u32, store: u32) {
    for (var t = lid; t < count * n_out; t += 64u) {
        let s = t / n_out;
        let a = t - s * n_out;
        var v = 0.0;
        if (mask == NONE || acts[mask + (s0 + s) * n_out + a] > 0.0) {
            for (var b = 0u; b < dout; b++) {
                v += tiles[src + s * dout + b] * params_t[wt + b * wt_stride + a];
            }
        }
        tiles[dst + s * n_out + a] = v;
        if (store != NONE) {
            dacts[store + (s0 + s) * n_out + a] = v;
        }
    }
}

@compute @workgroup_size(64)
fn main(@builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let n = control[CTRL_USED];
    let s0 = wid.x * TILE;
    let count = min(TILE, max(n, s0) - s0);
    // layer offsets of the transposed weights (from the density MLP's first weight)
    let e = cfg.enc_dim;
    let d1 = e * WIDTH;
    let c0 = d1 + WIDTH * DENSITY_OUT;
    let c1 = c0 + COLOR_IN * WIDTH;
    let c2 = c1 + WIDTH * WIDTH;
    // through the sigmoid
    for (var t = lid; t < count * 3u; t += 64u) {
        let i = s0 * 3u + t;
        let c = acts[acts_rgb() + i];
        let d = dacts[dacts_rgb() + i] * c * (1.0 - c);
        tiles[A + t] = d;
        dacts[dacts_col_out() + i] = d;
    }
    workgroupBarrier();
    // color MLP: 3 → 64 (through the ReLU of h3), 64 → 64 (h2), 64 → the 16 density outputs
    dx(lid, count, s0, A, B, c2, 3u, WIDTH, WIDTH, acts_h3(), dacts_h3());
    workgroupBarrier();
    dx(lid, count, s0, B, A, c1, WIDTH, WIDTH, WIDTH, acts_h2(), dacts_h2());
    workgroupBarrier();
    dx(lid, count, s0, A, B, c0, WIDTH, DENSITY_OUT, COLOR_IN, NONE, NONE);
    workgroupBarrier();
    // σ = exp(x) adds its own gradient to the first density output (below the cap)
    for (var s = lid; s < count; s += 64u) {
        let i = s0 + s;
        let x = acts[acts_col_in() + i * COLOR_IN] + cfg.log_density_offset;
        if (x < MAX_LOG_DENSITY) {
            tiles[B + s * DENSITY_OUT] += dacts[dacts_sigma() + i] * acts[acts_sigma() + i];
        }
    }
    workgroupBarrier();
    for (var t = lid; t < count * DENSITY_OUT; t += 64u) {
        dacts[dacts_dens_out() + s0 * DENSITY_OUT + t] = tiles[B + t];
    }
    // density MLP: 16 → 64 (h1), 64 → the encoding
    dx(lid, count, s0, B, A, d1, DENSITY_OUT, WIDTH, WIDTH, acts_h1(), dacts_h1());
    workgroupBarrier();
    dx(lid, count, s0, A, B, 0u, WIDTH, e, e, NONE, NONE);
    workgroupBarrier();
    // the encoding's gradient into the hash table, one (sample, level) per thread
    let f = cfg.features;
    for (var t = lid; t < count * cfg.levels; t += 64u) {
        let s = t / cfg.levels;
        let level = t - s * cfg.levels;
        var any = false;
        for (var k = 0u; k < f; k++) {
            any = any || tiles[B + s * e + level * f + k] != 0.0;
        }
        if (!any) {
            continue;
        }
        let p = (s0 + s) * SAMPLE_STRIDE;
        let c = corners(level, vec3<f32>(samples[p], samples[p + 1u], samples[p + 2u]));
        let table = level * cfg.level_params;
        for (var k = 0u; k < f; k++) {
            let g = tiles[B + s * e + level * f + k];
            for (var j = 0u; j < 8u; j++) {
                grad_hash_add(table + c.idx[j] * f + k, c.w[j] * g);
            }
        }
    }
}
