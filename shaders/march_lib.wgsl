// Prelude of the marching kernels (after `occupancy_lookup.wgsl`): one ray's march from a
// state, as `RayMarch::advance` in `march.rs`. Kernels that include it declare `samples`.

struct MarchState {
    t: f32,
    taken: u32,
    optical_depth: f32,
    pending_depth: f32,
    cell_end: f32,
    done: bool,
}

fn march_start(jitter: f32) -> MarchState {
    return MarchState(cfg.near + jitter * step_at(cfg.near), 0u, 0.0, 0.0, -3.0e38, false);
}

// Advances `st` by up to `max_new` samples of the ray `o + t·d`; with `write`, stores them
// from `base` on (ray index `r`). Returns the samples taken.
fn march_advance(st: ptr<function, MarchState>, o: vec3<f32>, d: vec3<f32>, max_new: u32, write: bool, base: u32, r: u32) -> u32 {
    var added = 0u;
    let iteration_cap = 64u * cfg.max_samples_per_ray + 100000u;
    var it = 0u;
    while (added < max_new) {
        if ((*st).t >= cfg.far || (*st).taken >= cfg.max_samples_per_ray || it >= iteration_cap) {
            (*st).done = true;
            break;
        }
        it++;
        let t = (*st).t;
        let p = o + t * d;
        let v = cell_value(p);
        let entered = t >= (*st).cell_end;
        if (v < 0.0 || entered) {
            // the ray left the cell of its last sample: that cell's estimate counts now
            (*st).optical_depth += (*st).pending_depth;
            (*st).pending_depth = 0.0;
            if ((*st).optical_depth > cfg.log_stop) {
                (*st).done = true;
                break;
            }
        }
        if (v >= 0.0) {
            if (entered) {
                (*st).cell_end = t + exit_distance(p, d);
            }
            let dt = step_at(t);
            if (write) {
                let s = (base + added) * SAMPLE_STRIDE;
                samples[s] = p.x;
                samples[s + 1u] = p.y;
                samples[s + 2u] = p.z;
                samples[s + 3u] = t;
                samples[s + 4u] = dt;
                samples[s + 5u] = bitcast<f32>(r);
            }
            (*st).taken++;
            added++;
            (*st).t = t + dt;
            (*st).pending_depth += v * dt;
        } else {
            (*st).t = t + exit_distance(p, d) + 1e-4;
        }
    }
    return added;
}

fn ray_origin(r: u32) -> vec3<f32> {
    return vec3<f32>(rays[r * RAY_STRIDE], rays[r * RAY_STRIDE + 1u], rays[r * RAY_STRIDE + 2u]);
}

fn ray_direction(r: u32) -> vec3<f32> {
    return vec3<f32>(rays[r * RAY_STRIDE + 3u], rays[r * RAY_STRIDE + 4u], rays[r * RAY_STRIDE + 5u]);
}
