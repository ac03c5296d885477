// The last kernel of an occupancy update, one workgroup: the mean estimate over the evaluated
// cells from the partial sums of `occupancy_sums.wgsl`, and from it the density above which a
// cell is occupied, `min(cfg.occ_threshold, mean)`, into the occupancy buffer's header (as
// `OccupancyGrid::refresh_occupied`).

@group(0) @binding(1) var<storage, read_write> occupancy: array<u32>;
@group(0) @binding(2) var<storage, read> partials: array<f32>;

var<workgroup> sums: array<f32, 64>;
var<workgroup> counts: array<u32, 64>;

@compute @workgroup_size(64)
fn main(@builtin(local_invocation_index) lid: u32) {
    let groups = (cfg.occ_cells + OCC_SUM_CELLS - 1u) / OCC_SUM_CELLS;
    var sum = 0.0;
    var count = 0u;
    for (var g = lid; g < groups; g += 64u) {
        sum += partials[2u * g];
        count += bitcast<u32>(partials[2u * g + 1u]);
    }
    sums[lid] = sum;
    counts[lid] = count;
    workgroupBarrier();
    for (var half = 32u; half > 0u; half >>= 1u) {
        if (lid < half) {
            sums[lid] += sums[lid + half];
            counts[lid] += counts[lid + half];
        }
        workgroupBarrier();
    }
    if (lid == 0u) {
        var mean = 0.0;
        if (counts[0] > 0u) {
            mean = sums[0] / f32(counts[0]);
        }
        occupancy[cfg.occ_keys_offset - 4u] = bitcast<u32>(min(cfg.occ_threshold, mean));
    }
}
