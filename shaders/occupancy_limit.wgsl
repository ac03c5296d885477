// The last kernel of an occupancy update, one workgroup: the mean estimate over the evaluated
// cells from the partial sums of `occupancy_sums.wgsl`, and from it the density above which a
// cell is occupied, `min(cfg.occ_threshold, mean)`, into the occupancy buffer's header (as
// `OccupancyGrid::refresh_occupied`).

@group(0) @binding(1) var<storage, read_write> occupancy: array<u32>;
@group(0) @binding(2) var<storage, read> partials: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(local_invocation_index) lid: u32) {
    let groups = (cfg.occ_cells + OCC_SUM_CELLS - 1u) / OCC_SUM_CELLS;
    var sum = 0.0;
    var count = 0.0;
    for (var g = lid; g < groups; g += 64u) {
        sum += partials[2u * g];
        count += partials[2u * g + 1u];
    }
    let total = workgroup_sum_count(lid, sum, count);
    if (lid == 0u) {
        var mean = 0.0;
        if (total.y > 0.0) {
            mean = total.x / total.y;
        }
        occupancy[cfg.occ_keys_offset - 4u] = bitcast<u32>(min(cfg.occ_threshold, mean));
    }
}
