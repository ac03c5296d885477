// σ at `cfg.n_points` points (stored like samples), for the occupancy update (one point per
// thread, TILE per workgroup).

@group(0) @binding(1) var<storage, read> params: array<f32>;
@group(0) @binding(2) var<storage, read> samples: array<f32>;
@group(0) @binding(3) var<storage, read_write> acts: array<f32>;
@group(0) @binding(4) var<uniform> weights: array<vec4<f32>, MLP_VEC4>;

@compute @workgroup_size(64)
fn main(@builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let i = wid.x * TILE + lid;
    if (i >= cfg.n_points) {
        return;
    }
    encode_sample(i);
    let d = density_mlp(i, false);
    acts[acts_sigma() + i] = log_density_to_sigma(d[0] + cfg.log_density_offset);
}
