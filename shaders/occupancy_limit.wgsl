// The last kernel of an occupancy update, one workgroup: the mean estimate over the evaluated
// cells (compensated sums per thread, then a tree), and from it the density above which a
// cell is occupied, `min(cfg.occ_threshold, mean)`, into the buffer's header (as
// `OccupancyGrid::refresh_occupied`).

@group(0) @binding(1) var<storage, read_write> occupancy: array<u32>;

var<workgroup> sums: array<f32, 64>;
var<workgroup> counts: array<u32, 64>;

@compute @workgroup_size(64)
fn main(@builtin(local_invocation_index) lid: u32) {
    var sum = 0.0;
    var carry = 0.0;
    var count = 0u;
    for (var i = lid; i < cfg.occ_cells; i += 64u) {
        let d = bitcast<f32>(occupancy[cfg.occ_cell_offset + i]);
        if (d >= 0.0) {
            // Kahan: the sum of millions of cells in f32 stays close to the host's f64
            let y = d - carry;
            let t = sum + y;
            carry = (t - sum) - y;
            sum = t;
            count++;
        }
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
