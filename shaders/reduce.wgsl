// The dense gradient: the MLP weights' partial sums over the sample splits (one thread per
// weight, in the first workgroups), then the sums over the rays, one workgroup per value (a
// tree reduction: each thread sums every 64th ray, then the 64 sums pairwise): the water
// weights' and medium's per-ray gradients, each keyframe exposure's over the rays of its slot,
// and the loss and the squared error (× norm, into the control words). Any non-finite loss or
// dense gradient flags the step (`CTRL_NONFINITE`): Adam then updates nothing, as the CPU
// backend does.

@group(0) @binding(1) var<storage, read_write> control: array<atomic<u32>>;
@group(0) @binding(2) var<storage, read> partials: array<f32>;
@group(0) @binding(3) var<storage, read> ray_grads: array<f32>;
@group(0) @binding(4) var<storage, read_write> grad_dense: array<f32>;
@group(0) @binding(5) var<storage, read> rays: array<f32>;

var<workgroup> sums: array<f32, 64>;

fn is_finite(x: f32) -> bool {
    return (bitcast<u32>(x) & 0x7f800000u) != 0x7f800000u;
}

// This thread's share of value `j`'s sum over the rays (j ≥ mlp_params).
fn ray_share(j: u32, lid: u32) -> f32 {
    var v = 0.0;
    if (j + cfg.hash_params >= cfg.exposure_offset && j < cfg.dense_params) {
        let e = j + cfg.hash_params - cfg.exposure_offset;
        let slot = e / 3u;
        for (var r = lid; r < cfg.n_rays; r += 64u) {
            if (bitcast<u32>(rays[r * RAY_STRIDE + 10u]) == slot) {
                v += ray_grads[r * RAY_GRAD_STRIDE + 56u + e % 3u];
            }
        }
    } else {
        // a water or medium gradient, or the loss (54) or squared error (55)
        var col = j - cfg.mlp_params;
        if (j >= cfg.dense_params) {
            col = 54u + j - cfg.dense_params;
        }
        for (var r = lid; r < cfg.n_rays; r += 64u) {
            v += ray_grads[r * RAY_GRAD_STRIDE + col];
        }
    }
    return v;
}

@compute @workgroup_size(64)
fn main(@builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let mlp_groups = (cfg.mlp_params + 63u) / 64u;
    if (wid.x < mlp_groups) {
        let j = wid.x * 64u + lid;
        if (j < cfg.mlp_params) {
            var v = 0.0;
            for (var s = 0u; s < cfg.k_splits; s++) {
                v += partials[s * cfg.mlp_params + j];
            }
            grad_dense[j] = v;
            if (!is_finite(v)) {
                atomicOr(&control[CTRL_NONFINITE], 1u);
            }
        }
        return;
    }
    let j = cfg.mlp_params + wid.x - mlp_groups;
    if (j > cfg.dense_params + 1u) {
        return;
    }
    sums[lid] = ray_share(j, lid);
    for (var half = 32u; half > 0u; half >>= 1u) {
        workgroupBarrier();
        if (lid < half) {
            sums[lid] += sums[lid + half];
        }
    }
    if (lid != 0u) {
        return;
    }
    var v = sums[0];
    if (j < cfg.dense_params) {
        grad_dense[j] = v;
    } else {
        v = v * cfg.norm;
        atomicStore(&control[CTRL_LOSS + j - cfg.dense_params], bitcast<u32>(v));
        if (j == cfg.dense_params + 1u) {
            return;
        }
    }
    if (!is_finite(v)) {
        atomicOr(&control[CTRL_NONFINITE], 1u);
    }
}
