// After Adam, as `Model::center_exposures`: holds the keyframe exposures' mean at 0 per channel
// over the slots in use (`exposure_in_use`, one word per slot) and each within
// ±MAX_LOG_EXPOSURE. One workgroup; nothing on a flagged step, whose Adam updated nothing.

@group(0) @binding(1) var<storage, read> control: array<u32>;
@group(0) @binding(2) var<storage, read_write> params: array<f32>;
@group(0) @binding(3) var<storage, read> exposure_in_use: array<u32>;

var<workgroup> sums: array<f32, 64>;
var<workgroup> counts: array<u32, 64>;

@compute @workgroup_size(64)
fn main(@builtin(local_invocation_index) lid: u32) {
    if (control[CTRL_NONFINITE] != 0u || cfg.exposure_slots == 0u) {
        return;
    }
    for (var c = 0u; c < 3u; c++) {
        var s = 0.0;
        var n = 0u;
        for (var k = lid; k < cfg.exposure_slots; k += 64u) {
            if (exposure_in_use[k] != 0u) {
                s += params[cfg.exposure_offset + 3u * k + c];
                n += 1u;
            }
        }
        sums[lid] = s;
        counts[lid] = n;
        workgroupBarrier();
        for (var half = 32u; half > 0u; half = half / 2u) {
            if (lid < half) {
                sums[lid] += sums[lid + half];
                counts[lid] += counts[lid + half];
            }
            workgroupBarrier();
        }
        let used = counts[0];
        let mean = sums[0] / f32(max(used, 1u));
        workgroupBarrier();
        if (used == 0u) {
            return;
        }
        for (var k = lid; k < cfg.exposure_slots; k += 64u) {
            if (exposure_in_use[k] != 0u) {
                let i = cfg.exposure_offset + 3u * k + c;
                params[i] = clamp(params[i] - mean, -MAX_LOG_EXPOSURE, MAX_LOG_EXPOSURE);
            }
        }
        workgroupBarrier();
    }
}
