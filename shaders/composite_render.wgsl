// Compositing of rendered rays: rgb and depth per ray into `ray_out` (4 floats per ray).

@group(0) @binding(1) var<storage, read> params: array<f32>;
@group(0) @binding(2) var<storage, read> rays: array<f32>;
@group(0) @binding(3) var<storage, read> ray_samples: array<u32>;
@group(0) @binding(4) var<storage, read> samples: array<f32>;
@group(0) @binding(5) var<storage, read> acts: array<f32>;
@group(0) @binding(6) var<storage, read_write> ray_out: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let r = thread_index(gid, groups);
    if (r >= cfg.n_rays) {
        return;
    }
    let m = medium_of_params();
    var water = vec3<f32>(0.0);
    if (cfg.with_water != 0u) {
        water = water_color(ray_dir(r));
    }
    let out = composite_forward(ray_samples[2u * r], ray_samples[2u * r + 1u], m, water);
    ray_out[4u * r] = out.rgb.x;
    ray_out[4u * r + 1u] = out.rgb.y;
    ray_out[4u * r + 2u] = out.rgb.z;
    ray_out[4u * r + 3u] = out.depth;
}
