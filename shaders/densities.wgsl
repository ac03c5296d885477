// σ at `cfg.n_points` points (stored like samples), for the occupancy update.

@group(0) @binding(1) var<storage, read> params: array<f32>;
@group(0) @binding(2) var<storage, read> samples: array<f32>;
@group(0) @binding(3) var<storage, read_write> acts: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let i = thread_index(gid, groups);
    if (i >= cfg.n_points) {
        return;
    }
    let s = i * SAMPLE_STRIDE;
    let enc = encode_position(i, vec3<f32>(samples[s], samples[s + 1u], samples[s + 2u]));
    let dens = density_mlp(i, enc);
    acts[acts_sigma() + i] = sigma_of(dens[0]);
}
