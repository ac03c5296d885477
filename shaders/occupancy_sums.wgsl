// The next to last kernel of an occupancy update: the sum and count of the evaluated cells'
// estimates, one workgroup per OCC_SUM_CELLS cells (each thread a compensated sum, then a
// tree), into `partials` (sum, then the count's bits) for `occupancy_limit.wgsl`.

@group(0) @binding(1) var<storage, read> occupancy: array<u32>;
@group(0) @binding(2) var<storage, read_write> partials: array<f32>;

var<workgroup> sums: array<f32, 64>;
var<workgroup> counts: array<u32, 64>;

@compute @workgroup_size(64)
fn main(@builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let group = wid.x + wid.y * groups.x;
    var sum = 0.0;
    var carry = 0.0;
    var count = 0u;
    let end = min((group + 1u) * OCC_SUM_CELLS, cfg.occ_cells);
    for (var i = group * OCC_SUM_CELLS + lid; i < end; i += 64u) {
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
        partials[2u * group] = sums[0];
        partials[2u * group + 1u] = bitcast<f32>(counts[0]);
    }
}
