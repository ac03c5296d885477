// One round of compositing rendered rays: each ray's samples of the round are added to its
// compositing state (`ray_state`, as the CPU's `Accumulator`), stopping once the transmittance
// falls below `cfg.min_transmittance`; the ray's color through the water (or the water-free
// surface color) and surface depth so far go to `ray_out` (4 floats per ray), final after the
// last round.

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
    var acc = Accum(
        vec3<f32>(ray_state[k + 4u], ray_state[k + 5u], ray_state[k + 6u]),
        vec3<f32>(ray_state[k + 7u], ray_state[k + 8u], ray_state[k + 9u]),
        ray_state[k + 10u],
        ray_state[k + 11u],
        0u,
        ray_state[k + 14u],
    );
    accumulate(&acc, ray_samples[2u * r], ray_samples[2u * r + 1u], m);
    ray_state[k + 4u] = acc.rgb.x;
    ray_state[k + 5u] = acc.rgb.y;
    ray_state[k + 6u] = acc.rgb.z;
    ray_state[k + 7u] = acc.backscattered.x;
    ray_state[k + 8u] = acc.backscattered.y;
    ray_state[k + 9u] = acc.backscattered.z;
    ray_state[k + 10u] = acc.depth;
    ray_state[k + 11u] = acc.trans;
    ray_state[k + 14u] = acc.crossing;
    var water = vec3<f32>(0.0);
    if (cfg.with_water != 0u) {
        water = water_color(ray_dir(r));
    }
    var c = acc.rgb + water * (vec3<f32>(1.0) - acc.backscattered);
    // the surface depth (composite::Composited::surface_depth): where the object opacity first
    // reached SURFACE_OPACITY; for a fainter ray that reaches MIN_SURFACE_OPACITY the
    // object-weighted mean distance (`acc.depth` is Σ w_i·s_i: the objects' part alone);
    // exactly `far` otherwise
    let opacity = 1.0 - acc.trans;
    var surface = cfg.far;
    if (opacity >= MIN_SURFACE_OPACITY) {
        if (acc.crossing >= 0.0) {
            surface = min(acc.crossing, cfg.far);
        } else {
            surface = min(acc.depth / opacity, cfg.far);
        }
    }
    if (cfg.with_water == 0u) {
        // water-free: the surface color (composite::Composited::surface_color), black for none
        c = vec3<f32>(0.0);
        if (opacity >= MIN_SURFACE_OPACITY) {
            c = min(acc.rgb / opacity, vec3<f32>(1.0));
        }
    }
    ray_out[4u * r] = c.x;
    ray_out[4u * r + 1u] = c.y;
    ray_out[4u * r + 2u] = c.z;
    ray_out[4u * r + 3u] = surface;
}
