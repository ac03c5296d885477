// One round of marching rendered rays (as the CPU backend's render rounds): every ray that is
// neither done nor opaque (by `ray_state`, kept between rounds) takes up to RENDER_ROUND more
// samples, compacted like `march.wgsl`. Round 0 (`control[CTRL_ROUND]`, advanced by
// `round_end.wgsl`) starts the rays. The buffer always has room:
// a pass renders at most capacity / RENDER_ROUND rays.

@group(0) @binding(1) var<storage, read> occupancy: array<u32>;
@group(0) @binding(2) var<storage, read> rays: array<f32>;
@group(0) @binding(3) var<storage, read_write> ray_samples: array<u32>;
@group(0) @binding(4) var<storage, read_write> samples: array<f32>;
@group(0) @binding(5) var<storage, read_write> control: array<atomic<u32>>;
@group(0) @binding(6) var<storage, read_write> ray_state: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let r = thread_index(gid, groups);
    if (r >= cfg.n_rays) {
        return;
    }
    let k = r * RAY_STATE_STRIDE;
    var st: MarchState;
    if (atomicLoad(&control[CTRL_ROUND]) == 0u) {
        st = march_start(rays[r * RAY_STRIDE + 9u]);
        // compositing state: rgb, backscattered, depth, transmittance, surface levels
        for (var j = 4u; j < 11u; j++) {
            ray_state[k + j] = 0.0;
        }
        ray_state[k + 11u] = 1.0;
        for (var l = 0u; l < SURFACE_LEVELS; l++) {
            ray_state[k + 14u + l] = -1.0;
        }
        ray_state[k + 14u + SURFACE_LEVELS] = 0.0;
    } else {
        st = MarchState(ray_state[k], bitcast<u32>(ray_state[k + 1u]), ray_state[k + 2u], ray_state[k + 12u], ray_state[k + 13u], ray_state[k + 3u] != 0.0);
    }
    var count = 0u;
    var base = 0u;
    if (!st.done && ray_state[k + 11u] >= cfg.min_transmittance) {
        let o = ray_origin(r);
        let d = ray_direction(r);
        var counting = st;
        count = march_advance(&counting, o, d, RENDER_ROUND, false, 0u, r);
        base = atomicAdd(&control[CTRL_TOTAL], count);
        if (count > 0u) {
            var writing = st;
            march_advance(&writing, o, d, count, true, base, r);
        }
        // the state where the counting pass ended (the writing pass stops at its last sample)
        st = counting;
    }
    ray_samples[2u * r] = base;
    ray_samples[2u * r + 1u] = count;
    ray_state[k] = st.t;
    ray_state[k + 1u] = bitcast<f32>(st.taken);
    ray_state[k + 2u] = st.optical_depth;
    ray_state[k + 3u] = select(0.0, 1.0, st.done);
    ray_state[k + 12u] = st.pending_depth;
    ray_state[k + 13u] = st.cell_end;
}
