// The second kernel of an occupancy update, one thread per sample `occupancy_select.wgsl`
// placed (indirect dispatch, TILE per workgroup): σ at the sample, folded into its cell's
// estimate as `max(decay · old, σ)` (σ alone for a cell never evaluated), as
// `OccupancyGrid::fold_densities` does.

@group(0) @binding(1) var<storage, read> params: array<f32>;
@group(0) @binding(2) var<storage, read> samples: array<f32>;
@group(0) @binding(3) var<storage, read_write> acts: array<f32>;
@group(0) @binding(4) var<uniform> weights: array<vec4<f32>, MLP_VEC4>;
@group(0) @binding(5) var<storage, read_write> occupancy: array<u32>;
@group(0) @binding(6) var<storage, read> control: array<u32>;

@compute @workgroup_size(64)
fn main(@builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let k = wid.x * TILE + lid;
    if (k >= control[CTRL_USED]) {
        return;
    }
    encode_sample(k);
    let o = density_mlp(k, false);
    let sigma = max(log_density_to_sigma(o[0] + cfg.log_density_offset), 0.0);
    let at = cfg.occ_cell_offset + bitcast<u32>(samples[k * SAMPLE_STRIDE + 5u]);
    let old = bitcast<f32>(occupancy[at]);
    var folded = sigma;
    if (old != OCC_UNKNOWN) {
        folded = max(old * cfg.occ_decay, sigma);
    }
    occupancy[at] = bitcast<u32>(folded);
}
