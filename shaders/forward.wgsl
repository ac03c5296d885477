// The network on every marched sample: σ and color (indirect dispatch, one thread per sample).

@group(0) @binding(1) var<storage, read> params: array<f32>;
@group(0) @binding(2) var<storage, read> rays: array<f32>;
@group(0) @binding(3) var<storage, read> samples: array<f32>;
@group(0) @binding(4) var<storage, read> control: array<u32>;
@group(0) @binding(5) var<storage, read_write> acts: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let i = thread_index(gid, groups);
    if (i >= control[CTRL_USED]) {
        return;
    }
    let s = i * SAMPLE_STRIDE;
    let pos = vec3<f32>(samples[s], samples[s + 1u], samples[s + 2u]);
    let r = bitcast<u32>(samples[s + 5u]);
    let dir = vec3<f32>(rays[r * RAY_STRIDE + 3u], rays[r * RAY_STRIDE + 4u], rays[r * RAY_STRIDE + 5u]);
    let enc = encode_position(i, pos);
    let dens = density_mlp(i, enc);
    acts[acts_sigma() + i] = sigma_of(dens[0]);
    color_mlp(i, dens, dir);
}
