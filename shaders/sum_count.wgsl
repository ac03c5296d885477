// Prelude of the occupancy update's sums: a workgroup's (sum, count) by a tree over its 64
// threads.

var<workgroup> sums: array<f32, 64>;
var<workgroup> counts: array<f32, 64>;

// The sum and count over the workgroup of every thread's `sum` and `count` (valid in thread 0;
// counts are whole numbers, exact in f32 up to 2^24 cells).
fn workgroup_sum_count(lid: u32, sum: f32, count: f32) -> vec2<f32> {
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
    return vec2<f32>(sums[0], counts[0]);
}
