// Ray marching through the occupancy grid with sample compaction (as `march.rs`): each ray is
// marched once to count its samples, takes a contiguous range of the sample buffer with one
// atomic add, and is marched again to write them. Rays past the buffer's capacity keep what
// fits; the total asked for is counted in `control[CTRL_TOTAL]`.

@group(0) @binding(1) var<storage, read> occupancy: array<u32>;
@group(0) @binding(2) var<storage, read> rays: array<f32>;
@group(0) @binding(3) var<storage, read_write> ray_samples: array<u32>;
@group(0) @binding(4) var<storage, read_write> samples: array<f32>;
@group(0) @binding(5) var<storage, read_write> control: array<atomic<u32>>;

fn march_ray(r: u32, write: bool, base: u32, limit: u32) -> u32 {
    let o = vec3<f32>(rays[r * RAY_STRIDE], rays[r * RAY_STRIDE + 1u], rays[r * RAY_STRIDE + 2u]);
    let d = vec3<f32>(rays[r * RAY_STRIDE + 3u], rays[r * RAY_STRIDE + 4u], rays[r * RAY_STRIDE + 5u]);
    let jitter = rays[r * RAY_STRIDE + 9u];
    var t = cfg.near + jitter * step_at(cfg.near);
    var taken = 0u;
    var optical_depth = 0.0;
    let iteration_cap = 64u * cfg.max_samples_per_ray + 100000u;
    for (var it = 0u; it < iteration_cap; it++) {
        if (t >= cfg.far || taken >= cfg.max_samples_per_ray) {
            break;
        }
        let p = o + t * d;
        let v = cell_value(p);
        if (v >= 0.0) {
            let dt = step_at(t);
            if (write) {
                if (taken >= limit) {
                    break;
                }
                let s = (base + taken) * SAMPLE_STRIDE;
                samples[s] = p.x;
                samples[s + 1u] = p.y;
                samples[s + 2u] = p.z;
                samples[s + 3u] = t;
                samples[s + 4u] = dt;
                samples[s + 5u] = bitcast<f32>(r);
            }
            taken++;
            t = t + dt;
            optical_depth += v * dt;
            if (optical_depth > cfg.log_stop) {
                break;
            }
        } else {
            t = t + exit_distance(p, d) + 1e-4;
        }
    }
    return taken;
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let r = thread_index(gid, groups);
    if (r >= cfg.n_rays) {
        return;
    }
    let count = march_ray(r, false, 0u, 0u);
    let base = atomicAdd(&control[CTRL_TOTAL], count);
    var room = 0u;
    if (base < cfg.capacity) {
        room = cfg.capacity - base;
    }
    let kept = min(count, room);
    ray_samples[2u * r] = min(base, cfg.capacity);
    ray_samples[2u * r + 1u] = kept;
    if (kept > 0u) {
        march_ray(r, true, base, kept);
    }
}
