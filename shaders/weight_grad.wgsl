// Weight gradients of both MLPs, dW = Σ_samples xᵀ·dy, one thread per block of 4 inputs × 4
// outputs of a layer and split of the samples (y of the dispatch): each sample's 4 inputs and
// 4 output gradients are read once for 16 products. Written to
// `partials[split · mlp_params + weight]` and summed over the splits by `reduce.wgsl`. The
// weights are the five layers after `cfg.density_offset`, in parameter order.

@group(0) @binding(1) var<storage, read> control: array<u32>;
@group(0) @binding(2) var<storage, read> acts: array<f32>;
@group(0) @binding(3) var<storage, read> dacts: array<f32>;
@group(0) @binding(4) var<storage, read_write> partials: array<f32>;

// The 4 values at `row + col .. row + col + 4` of a row `width` wide (zero past its end).
fn four(buf_is_acts: bool, row: u32, col: u32, width: u32) -> vec4<f32> {
    var v = vec4<f32>(0.0);
    for (var k = 0u; k < 4u; k++) {
        if (col + k < width) {
            if (buf_is_acts) {
                v[k] = acts[row + col + k];
            } else {
                v[k] = dacts[row + col + k];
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
        let blocks = ((dins[l] + 3u) / 4u) * ((douts[l] + 3u) / 4u);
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
    let per_row = (dout + 3u) / 4u;
    let a = 4u * (block / per_row);
    let b = 4u * (block % per_row);
    let n = control[CTRL_USED];
    let chunk = (n + cfg.k_splits - 1u) / cfg.k_splits;
    let lo = min(split * chunk, n);
    let hi = min(lo + chunk, n);
    // acc[j] = Σ x[a..a+4]·dy[b + j]
    var acc = array<vec4<f32>, 4>(vec4<f32>(0.0), vec4<f32>(0.0), vec4<f32>(0.0), vec4<f32>(0.0));
    for (var i = lo; i < hi; i++) {
        let x = four(true, x_regions[layer] + i * din, a, din);
        let d = four(false, d_regions[layer] + i * dout, b, dout);
        acc[0] += x * d.x;
        acc[1] += x * d.y;
        acc[2] += x * d.z;
        acc[3] += x * d.w;
    }
    let out = split * cfg.mlp_params + w0;
    for (var j = 0u; j < 4u; j++) {
        for (var k = 0u; k < 4u; k++) {
            if (a + k < din && b + j < dout) {
                partials[out + (a + k) * dout + b + j] = acc[j][k];
            }
        }
    }
}
