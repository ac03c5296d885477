// Ray marching of training rays through the occupancy grid with sample compaction (as
// `march_ray` in `march.rs`): each ray is marched once to count its samples, takes a
// contiguous range of the sample buffer with one atomic add, and is marched again to write
// them. A ray whose samples do not all fit the buffer writes those that do (so that every
// sample the network sees is a real one) but is flagged `RAY_DROPPED` and left out of the
// step: a cut ray would composite to a wrong colour. Dropped rays are counted in
// `control[CTRL_DROPPED]`, the total asked for in `control[CTRL_TOTAL]` (the buffers grow).

@group(0) @binding(1) var<storage, read> occupancy: array<u32>;
@group(0) @binding(2) var<storage, read> rays: array<f32>;
@group(0) @binding(3) var<storage, read_write> ray_samples: array<u32>;
@group(0) @binding(4) var<storage, read_write> samples: array<f32>;
@group(0) @binding(5) var<storage, read_write> control: array<atomic<u32>>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let r = thread_index(gid, groups);
    if (r >= cfg.n_rays) {
        return;
    }
    let o = ray_origin(r);
    let d = ray_direction(r);
    let start = march_start(rays[r * RAY_STRIDE + 9u]);
    var counting = start;
    let count = march_advance(&counting, o, d, 0xffffffffu, false, 0u, r);
    let base = atomicAdd(&control[CTRL_TOTAL], count);
    var room = 0u;
    if (base < cfg.capacity) {
        room = cfg.capacity - base;
    }
    let kept = min(count, room);
    ray_samples[2u * r] = min(base, cfg.capacity);
    if (kept < count) {
        ray_samples[2u * r + 1u] = kept | RAY_DROPPED;
        atomicAdd(&control[CTRL_DROPPED], 1u);
    } else {
        ray_samples[2u * r + 1u] = kept;
    }
    if (kept > 0u) {
        var writing = start;
        march_advance(&writing, o, d, kept, true, base, r);
    }
}
