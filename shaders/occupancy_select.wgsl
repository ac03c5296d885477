// The first kernel of an occupancy update (`OccupancyGrid::update`), one thread per cell of
// the window `cfg.occ_window ..` (`cfg.n_points` cells, at most the sample buffer's capacity):
// a cell that is occupied or never evaluated, or another with probability `cfg.occ_random`,
// gets a sample at a random point inside it (its cell index in the sample's last word). The
// draws are the host's (`cell_draw` in `occupancy.rs`), so both pick the same cells and points.

@group(0) @binding(1) var<storage, read> occupancy: array<u32>;
@group(0) @binding(2) var<storage, read_write> samples: array<f32>;
@group(0) @binding(3) var<storage, read_write> control: array<atomic<u32>>;

// PCG's output permutation of a 32-bit state.
fn pcg(v: u32) -> u32 {
    let s = v * 747796405u + 2891336453u;
    let w = ((s >> ((s >> 28u) + 4u)) ^ s) * 277803737u;
    return (w >> 22u) ^ w;
}

fn cell_draw(cell: u32, k: u32) -> u32 {
    return pcg(pcg(cell * 4u + k) ^ cfg.occ_seed);
}

fn unit(w: u32) -> f32 {
    return f32(w >> 8u) / 16777216.0;
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let t = thread_index(gid, groups);
    if (t >= cfg.n_points) {
        return;
    }
    let i = cfg.occ_window + t;
    let d = bitcast<f32>(occupancy[cfg.occ_cell_offset + i]);
    if (d == OCC_MISSING) {
        return;
    }
    if (!is_occupied(d, occupied_limit()) && unit(cell_draw(i, 0u)) >= cfg.occ_random) {
        return;
    }
    let k = atomicAdd(&control[CTRL_TOTAL], 1u);
    let key = cfg.occ_keys_offset + 4u * (i / 512u);
    let local = i % 512u;
    let l = vec3<u32>(local % 8u, (local / 8u) % 8u, local / 64u);
    let s = k * SAMPLE_STRIDE;
    for (var a = 0u; a < 3u; a++) {
        let c = i32(occupancy[key + a]) * 8 + i32(l[a]);
        samples[s + a] = (f32(c) + unit(cell_draw(i, 1u + a))) * cfg.cell;
    }
    samples[s + 5u] = bitcast<f32>(i);
}
