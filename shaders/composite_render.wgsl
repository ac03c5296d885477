// One round of compositing rendered rays: each ray's samples of the round are added to its
// compositing state (`ray_state`, as the CPU's `Accumulator`), stopping once the transmittance
// falls below `cfg.min_transmittance`; the ray's color through the water (or water-free) and
// depth so far go to `ray_out` (4 floats per ray), final after the last round.

@group(0) @binding(1) var<storage, read> params: array<f32>;
@group(0) @binding(2) var<storage, read> rays: array<f32>;
@group(0) @binding(3) var<storage, read> ray_samples: array<u32>;
@group(0) @binding(4) var<storage, read> samples: array<f32>;
@group(0) @binding(5) var<storage, read> acts: array<f32>;
@group(0) @binding(6) var<storage, read_write> ray_state: array<f32>;
@group(0) @binding(7) var<storage, read_write> ray_out: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let r = thread_index(gid, groups);
    if (r >= cfg.n_rays) {
        return;
    }
    let m = medium_of_params();
    let k = r * RAY_STATE_STRIDE;
    var rgb = vec3<f32>(ray_state[k + 4u], ray_state[k + 5u], ray_state[k + 6u]);
    var backscattered = vec3<f32>(ray_state[k + 7u], ray_state[k + 8u], ray_state[k + 9u]);
    var depth = ray_state[k + 10u];
    var trans = ray_state[k + 11u];
    let base = ray_samples[2u * r];
    for (var j = 0u; j < ray_samples[2u * r + 1u]; j++) {
        if (trans < cfg.min_transmittance) {
            break;
        }
        let i = base + j;
        let t = samples[i * SAMPLE_STRIDE + 3u];
        let dt = samples[i * SAMPLE_STRIDE + 4u];
        let alpha = 1.0 - exp(-acts[acts_sigma() + i] * dt);
        let w = alpha * trans;
        let tr = transmittances(m, t);
        rgb += w * tr[0] * sample_rgb(i);
        backscattered += w * tr[1];
        depth += w * t;
        trans = trans * (1.0 - alpha);
    }
    ray_state[k + 4u] = rgb.x;
    ray_state[k + 5u] = rgb.y;
    ray_state[k + 6u] = rgb.z;
    ray_state[k + 7u] = backscattered.x;
    ray_state[k + 8u] = backscattered.y;
    ray_state[k + 9u] = backscattered.z;
    ray_state[k + 10u] = depth;
    ray_state[k + 11u] = trans;
    var water = vec3<f32>(0.0);
    if (cfg.with_water != 0u) {
        water = water_color(ray_dir(r));
    }
    let c = rgb + water * (vec3<f32>(1.0) - backscattered);
    ray_out[4u * r] = c.x;
    ray_out[4u * r + 1u] = c.y;
    ray_out[4u * r + 2u] = c.z;
    ray_out[4u * r + 3u] = depth + trans * cfg.far;
}
