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
    var acc = accum_clear();
    acc.rgb = vec3<f32>(ray_state[k + 4u], ray_state[k + 5u], ray_state[k + 6u]);
    acc.backscattered = vec3<f32>(ray_state[k + 7u], ray_state[k + 8u], ray_state[k + 9u]);
    acc.depth = ray_state[k + 10u];
    acc.trans = ray_state[k + 11u];
    for (var l = 0u; l < SURFACE_LEVELS; l++) {
        acc.levels[l] = ray_state[k + 14u + l];
    }
    acc.next_level = bitcast<u32>(ray_state[k + 14u + SURFACE_LEVELS]);
    accumulate(&acc, ray_samples[2u * r], ray_samples[2u * r + 1u], m);
    ray_state[k + 4u] = acc.rgb.x;
    ray_state[k + 5u] = acc.rgb.y;
    ray_state[k + 6u] = acc.rgb.z;
    ray_state[k + 7u] = acc.backscattered.x;
    ray_state[k + 8u] = acc.backscattered.y;
    ray_state[k + 9u] = acc.backscattered.z;
    ray_state[k + 10u] = acc.depth;
    ray_state[k + 11u] = acc.trans;
    for (var l = 0u; l < SURFACE_LEVELS; l++) {
        ray_state[k + 14u + l] = acc.levels[l];
    }
    ray_state[k + 14u + SURFACE_LEVELS] = bitcast<f32>(acc.next_level);
    var water = vec3<f32>(0.0);
    if ((cfg.render_flags & RENDER_WATER) != 0u) {
        water = water_color(ray_dir(r));
    }
    var c = acc.rgb + water * (vec3<f32>(1.0) - acc.backscattered);
    // the surface depth (composite::Composited::surface_depth): the median of the object
    // weights, where the opacity reached half the ray's own (linearly between the noted levels
    // around it), for a ray whose opacity reaches MIN_SURFACE_OPACITY; exactly `far` otherwise
    let opacity = 1.0 - acc.trans;
    var surface = cfg.far;
    if (opacity >= MIN_SURFACE_OPACITY) {
        let at = min(opacity * (0.5 / SURFACE_LEVEL_STEP), f32(SURFACE_LEVELS));
        let whole = floor(at);
        let below = u32(clamp(whole, 1.0, f32(SURFACE_LEVELS))) - 1u;
        let lo = acc.levels[below];
        var hi = -1.0;
        if (below + 1u < SURFACE_LEVELS) {
            hi = acc.levels[below + 1u];
        }
        var d = lo;
        if (hi >= 0.0 && lo >= 0.0) {
            d = lo + (at - whole) * (hi - lo);
        }
        if (d >= 0.0) {
            surface = min(d, cfg.far);
        }
        // the front (composite::Composited::front_depth) where the opacity reached 0.25
        if ((cfg.render_flags & RENDER_FRONT_DEPTH) != 0u && acc.levels[FRONT_LEVEL] >= 0.0) {
            surface = min(acc.levels[FRONT_LEVEL], cfg.far);
        }
    }
    if ((cfg.render_flags & RENDER_WATER) == 0u) {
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
