// Weight gradients of both MLPs, dW = Σ_samples xᵀ·dy, one thread per block of 8 inputs × 8
// outputs of a layer and split of the samples (y of the dispatch): each sample's 8 inputs and
// 8 output gradients are read once (as vec4s where aligned) for 64 products. Written to
// `partials[split · mlp_params + weight]` and summed over the splits by `reduce.wgsl`. The
// weights are the five layers after `cfg.density_offset`, in parameter order.

@group(0) @binding(1) var<storage, read> control: array<u32>;
@group(0) @binding(2) var<storage, read> acts: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> dacts: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> partials: array<f32>;

// The 4 floats at `at .. at + 4` of `acts` (or of `dacts`) of which the first `count` are
// wanted (zero after them): one vec4 read where they are aligned, as every layer's rows are
// but for the color output's 3 and an encoding width that is not a multiple of 4.
fn four(from_acts: bool, at: u32, count: u32) -> vec4<f32> {
    if (count == 4u && (at & 3u) == 0u) {
        if (from_acts) {
            return acts[at >> 2u];
        }
        return dacts[at >> 2u];
    }
    var v = vec4<f32>(0.0);
    for (var k = 0u; k < 4u; k++) {
        if (k < count) {
            let j = at + k;
            if (from_acts) {
                v[k] = acts[j >> 2u][j & 3u];
            } else {
                v[k] = dacts[j >> 2u][j & 3u];
            }
        }
    }
    return v;
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let split = gid.y;
    // which layer: (x region, x width, dy region, dy width, first weight)
    let e = cfg.enc_dim;
    let x_regions = array<u32, 5>(acts_enc(), acts_h1(), acts_col_in(), acts_h2(), acts_h3());
    let d_regions = array<u32, 5>(dacts_h1(), dacts_dens_out(), dacts_h2(), dacts_h3(), dacts_col_out());
    let dins = array<u32, 5>(e, WIDTH, COLOR_IN, WIDTH, WIDTH);
    let douts = array<u32, 5>(WIDTH, DENSITY_OUT, WIDTH, WIDTH, 3u);
    var block = gid.x;
    var layer = 5u;
    var w0 = 0u;
    for (var l = 0u; l < 5u; l++) {
        let blocks = ((dins[l] + 7u) / 8u) * ((douts[l] + 7u) / 8u);
        if (layer == 5u) {
            if (block < blocks) {
                layer = l;
            } else {
                block -= blocks;
                w0 += dins[l] * douts[l];
            }
        }
    }
    if (layer == 5u) {
        return;
    }
    let din = dins[layer];
    let dout = douts[layer];
    let per_row = (dout + 7u) / 8u;
    let a = 8u * (block / per_row);
    let b = 8u * (block % per_row);
    let n = control[CTRL_USED];
    let chunk = (n + cfg.k_splits - 1u) / cfg.k_splits;
    let lo = min(split * chunk, n);
    let hi = min(lo + chunk, n);
    // x[a..a+8] and dy[b..b+8] as two vec4 each (zero past a row's end)
    let xs = array<u32, 2>(min(4u, din - a), min(4u, max(din, a + 4u) - a - 4u));
    let ds = array<u32, 2>(min(4u, dout - b), min(4u, max(dout, b + 4u) - b - 4u));
    // acc[2j + h] = Σ x[a + 4h .. a + 4h + 4]·dy[b + j]
    var acc: array<vec4<f32>, 16>;
    for (var j = 0u; j < 16u; j++) {
        acc[j] = vec4<f32>(0.0);
    }
    for (var i = lo; i < hi; i++) {
        let xr = x_regions[layer] + i * din + a;
        let dr = d_regions[layer] + i * dout + b;
        let x = array<vec4<f32>, 2>(four(true, xr, xs[0]), four(true, xr + 4u, xs[1]));
        let d = array<vec4<f32>, 2>(four(false, dr, ds[0]), four(false, dr + 4u, ds[1]));
        for (var j = 0u; j < 8u; j++) {
            let dj = d[j >> 2u][j & 3u];
            acc[2u * j] += x[0] * dj;
            acc[2u * j + 1u] += x[1] * dj;
        }
    }
    let out = split * cfg.mlp_params + w0;
    for (var j = 0u; j < 8u; j++) {
        for (var k = 0u; k < 8u; k++) {
            if (a + k < din && b + j < dout) {
                partials[out + (a + k) * dout + b + j] = acc[2u * j + (k >> 2u)][k & 3u];
            }
        }
    }
}
