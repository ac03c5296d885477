// Adam on every parameter (as `cpu.rs`'s `adam_update`), consuming (zeroing) the gradient:
// hash-table entries whose gradient is exactly zero keep their value and moments
// (Instant-NGP's sparse rule), non-finite gradients update nothing, the medium's parameters
// learn at `medium_lr_factor` times the rate (the keyframe exposures after them at the rate),
// and a flagged step (`CTRL_NONFINITE`) only clears the gradient. Bias corrections come from
// `adam_prepare.wgsl`. The hash table goes four entries per thread (vec4 reads and writes, a
// group of four zero gradients skipped at once), the rest one parameter per thread.

@group(0) @binding(1) var<storage, read> control: array<u32>;
@group(0) @binding(2) var<storage, read_write> params: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> grad_hash: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> grad_dense: array<f32>;
@group(0) @binding(5) var<storage, read_write> adam_m: array<vec4<f32>>;
@group(0) @binding(6) var<storage, read_write> adam_v: array<vec4<f32>>;

fn is_finite(x: f32) -> bool {
    return (bitcast<u32>(x) & 0x7f800000u) != 0x7f800000u;
}

// The new (param, m, v) of one parameter with gradient `g` (finite, the step not flagged).
fn adam(p: f32, m: f32, v: f32, g: f32, lr: f32, ibc1: f32, ibc2: f32) -> vec3<f32> {
    let m_new = cfg.beta1 * m + (1.0 - cfg.beta1) * g;
    let v_new = cfg.beta2 * v + (1.0 - cfg.beta2) * g * g;
    return vec3<f32>(p - lr * (m_new * ibc1) / (sqrt(v_new * ibc2) + cfg.epsilon), m_new, v_new);
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let t = thread_index(gid, groups);
    let hash4 = cfg.hash_params / 4u;
    if (t < hash4) {
        let g = grad_hash[t];
        if (all(g == vec4<f32>(0.0))) {
            return;
        }
        grad_hash[t] = vec4<f32>(0.0);
        if (control[CTRL_NONFINITE] != 0u) {
            return;
        }
        let ibc1 = 1.0 / bitcast<f32>(control[CTRL_BC1]);
        let ibc2 = 1.0 / bitcast<f32>(control[CTRL_BC2]);
        var p = params[t];
        var m = adam_m[t];
        var v = adam_v[t];
        for (var k = 0u; k < 4u; k++) {
            if (g[k] != 0.0 && is_finite(g[k])) {
                let n = adam(p[k], m[k], v[k], g[k], cfg.lr, ibc1, ibc2);
                p[k] = n.x;
                m[k] = n.y;
                v[k] = n.z;
            }
        }
        params[t] = p;
        adam_m[t] = m;
        adam_v[t] = v;
        return;
    }
    // one parameter per thread after the hash table's groups of four
    let i = 4u * hash4 + t - hash4;
    if (i >= cfg.param_count) {
        return;
    }
    let q = i >> 2u;
    let c = i & 3u;
    var g = 0.0;
    if (i < cfg.hash_params) {
        g = grad_hash[q][c];
        if (g == 0.0) {
            return;
        }
        grad_hash[q][c] = 0.0;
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
    let n = adam(params[q][c], adam_m[q][c], adam_v[q][c], g, lr, 1.0 / bitcast<f32>(control[CTRL_BC1]), 1.0 / bitcast<f32>(control[CTRL_BC2]));
    params[q][c] = n.x;
    adam_m[q][c] = n.y;
    adam_v[q][c] = n.z;
}
