// Adam on every parameter (as `cpu.rs`'s `adam_update`), consuming (zeroing) the gradient:
// hash-table entries whose gradient is exactly zero keep their value and moments
// (Instant-NGP's sparse rule), non-finite gradients update nothing, the medium's parameters
// learn at `medium_lr_factor` times the rate (the keyframe exposures after them at the rate),
// and a flagged step (`CTRL_NONFINITE`) only
// clears the gradient. Bias corrections come from `adam_prepare.wgsl`.

@group(0) @binding(1) var<storage, read> control: array<u32>;
@group(0) @binding(2) var<storage, read_write> params: array<f32>;
@group(0) @binding(3) var<storage, read_write> grad_hash: array<f32>;
@group(0) @binding(4) var<storage, read_write> grad_dense: array<f32>;
@group(0) @binding(5) var<storage, read_write> adam_m: array<f32>;
@group(0) @binding(6) var<storage, read_write> adam_v: array<f32>;

fn is_finite(x: f32) -> bool {
    return (bitcast<u32>(x) & 0x7f800000u) != 0x7f800000u;
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let i = thread_index(gid, groups);
    if (i >= cfg.param_count) {
        return;
    }
    let sparse = i < cfg.hash_params;
    var g = 0.0;
    if (sparse) {
        g = grad_hash[i];
        if (g == 0.0) {
            return;
        }
        grad_hash[i] = 0.0;
    } else {
        g = grad_dense[i - cfg.hash_params];
        grad_dense[i - cfg.hash_params] = 0.0;
    }
    if (control[CTRL_NONFINITE] != 0u || !is_finite(g)) {
        return;
    }
    var lr = cfg.lr;
    if (i >= cfg.medium_offset && i < cfg.exposure_offset) {
        lr = lr * cfg.medium_lr_factor;
    }
    let ibc1 = 1.0 / bitcast<f32>(control[CTRL_BC1]);
    let ibc2 = 1.0 / bitcast<f32>(control[CTRL_BC2]);
    let m_new = cfg.beta1 * adam_m[i] + (1.0 - cfg.beta1) * g;
    let v_new = cfg.beta2 * adam_v[i] + (1.0 - cfg.beta2) * g * g;
    adam_m[i] = m_new;
    adam_v[i] = v_new;
    params[i] -= lr * (m_new * ibc1) / (sqrt(v_new * ibc2) + cfg.epsilon);
}
