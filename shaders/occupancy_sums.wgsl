// The next to last kernel of an occupancy update: the sum and count of the evaluated cells'
// estimates, one workgroup per OCC_SUM_CELLS cells (each thread a compensated sum, then a
// tree), into `partials` (sum, then count) for `occupancy_limit.wgsl`.

@group(0) @binding(1) var<storage, read> occupancy: array<u32>;
@group(0) @binding(2) var<storage, read_write> partials: array<f32>;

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
    let total = workgroup_sum_count(lid, sum, f32(count));
    if (lid == 0u) {
        partials[2u * group] = total.x;
        partials[2u * group + 1u] = total.y;
    }
}
