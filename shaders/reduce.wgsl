// The dense gradient: the MLP weights' partial sums over the sample splits, the water weights'
// and medium's per-ray gradients over the rays, each keyframe exposure's over the rays of its
// slot; one more thread each for the loss and the
// squared error (× norm, into the control words). Any non-finite loss or dense gradient
// flags the step (`CTRL_NONFINITE`): Adam then updates nothing, as the CPU backend does.

@group(0) @binding(1) var<storage, read_write> control: array<atomic<u32>>;
@group(0) @binding(2) var<storage, read> partials: array<f32>;
@group(0) @binding(3) var<storage, read> ray_grads: array<f32>;
@group(0) @binding(4) var<storage, read_write> grad_dense: array<f32>;
@group(0) @binding(5) var<storage, read> rays: array<f32>;

fn is_finite(x: f32) -> bool {
    return (bitcast<u32>(x) & 0x7f800000u) != 0x7f800000u;
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j = gid.x;
    if (j > cfg.dense_params + 1u) {
        return;
    }
    var v = 0.0;
    if (j < cfg.mlp_params) {
        for (var s = 0u; s < cfg.k_splits; s++) {
            v += partials[s * cfg.mlp_params + j];
        }
        grad_dense[j] = v;
    } else if (j + cfg.hash_params >= cfg.exposure_offset && j < cfg.dense_params) {
        let e = j + cfg.hash_params - cfg.exposure_offset;
        let slot = e / 3u;
        for (var r = 0u; r < cfg.n_rays; r++) {
            if (bitcast<u32>(rays[r * RAY_STRIDE + 10u]) == slot) {
                v += ray_grads[r * RAY_GRAD_STRIDE + 56u + e % 3u];
            }
        }
        grad_dense[j] = v;
    } else if (j < cfg.dense_params) {
        let jj = j - cfg.mlp_params;
        for (var r = 0u; r < cfg.n_rays; r++) {
            v += ray_grads[r * RAY_GRAD_STRIDE + jj];
        }
        grad_dense[j] = v;
    } else {
        // loss (54) or squared error (55)
        let col = 54u + j - cfg.dense_params;
        for (var r = 0u; r < cfg.n_rays; r++) {
            v += ray_grads[r * RAY_GRAD_STRIDE + col];
        }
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
