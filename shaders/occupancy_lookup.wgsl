// Prelude of the ray marcher and the occupancy update: the occupancy grid as the GPU sees it.
// `occupancy` holds an open-addressing hash table of 8³-cell blocks (4 words per slot: block
// x, y, z and block index + 1, 0 = empty; at most half full), a header of 4 words (the
// density above which an evaluated cell is occupied), the block keys in block order (4 words
// each, from `cfg.occ_keys_offset`), then one f32 per cell from `cfg.occ_cell_offset`: its
// estimate (`OccupancyGrid::estimates`), OCC_UNKNOWN before its first evaluation, OCC_MISSING
// where no keyframe saw it (NaN on the host, which WGSL cannot test for).

const OCC_UNKNOWN: f32 = -1.0;
// cells per workgroup of `occupancy_sums.wgsl` (`OCC_SUM_CELLS` in `gpu/layout.rs`)
const OCC_SUM_CELLS: u32 = 1024u;
const OCC_MISSING: f32 = -3.0;

fn block_hash(b: vec3<i32>) -> u32 {
    let u = vec3<u32>(b);
    return (u.x * 73856093u) ^ (u.y * 19349663u) ^ (u.z * 83492791u);
}

fn occupied_limit() -> f32 {
    return bitcast<f32>(occupancy[cfg.occ_keys_offset - 4u]);
}

// Whether a cell with estimate `d` is occupied (never evaluated, or denser than the limit).
fn is_occupied(d: f32, limit: f32) -> bool {
    return d == OCC_UNKNOWN || (d >= 0.0 && d > limit);
}

// The cell value at `p`: −2 where no keyframe saw the place, −1 unoccupied, else σ (0 for a
// cell never evaluated).
fn cell_value(p: vec3<f32>) -> f32 {
    let c = vec3<i32>(clamp(floor(p / cfg.cell), vec3<f32>(-1e9), vec3<f32>(1e9)));
    let b = c >> vec3<u32>(3u);
    let l = c & vec3<i32>(7);
    var s = block_hash(b) & cfg.occ_slot_mask;
    for (var probe = 0u; probe <= cfg.occ_slot_mask; probe++) {
        let k = s * 4u;
        let tag = occupancy[k + 3u];
        if (tag == 0u) {
            return -2.0;
        }
        if (i32(occupancy[k]) == b.x && i32(occupancy[k + 1u]) == b.y && i32(occupancy[k + 2u]) == b.z) {
            let cell = (tag - 1u) * 512u + u32((l.z * 8 + l.y) * 8 + l.x);
            let d = bitcast<f32>(occupancy[cfg.occ_cell_offset + cell]);
            if (!is_occupied(d, occupied_limit())) {
                return -1.0;
            }
            return max(d, 0.0);
        }
        s = (s + 1u) & cfg.occ_slot_mask;
    }
    return -2.0;
}

// Distance along `p + s·d` to where the ray leaves the cell holding `p`.
fn exit_distance(p: vec3<f32>, d: vec3<f32>) -> f32 {
    var s = 3.0e38;
    for (var a = 0u; a < 3u; a++) {
        if (abs(d[a]) > 1e-9) {
            let c = floor(p[a] / cfg.cell);
            var bound = c * cfg.cell;
            if (d[a] > 0.0) {
                bound = (c + 1.0) * cfg.cell;
            }
            s = min(s, (bound - p[a]) / d[a]);
        }
    }
    return max(s, 0.0);
}

fn step_at(t: f32) -> f32 {
    return clamp(t * cfg.cone_angle, cfg.min_step, cfg.max_step);
}
