// Each training ray's loss gradient with respect to its origin and direction, when the step
// asks for them (as `CpuBackend::ray_gradients`): through its samples' positions o + t·d
// (their gradients from `backward.wgsl`), and through the direction's spherical harmonics in
// the color network's input and in the water color. One thread per ray, into `ray_grads` from
// RAY_POSE on (origin, then direction).

@group(0) @binding(1) var<storage, read> params: array<f32>;
@group(0) @binding(2) var<storage, read> rays: array<f32>;
@group(0) @binding(3) var<storage, read> ray_samples: array<u32>;
@group(0) @binding(4) var<storage, read> samples: array<f32>;
@group(0) @binding(5) var<storage, read> dacts: array<f32>;
@group(0) @binding(6) var<storage, read_write> ray_grads: array<f32>;

// ∂SH/∂d (the rows of `sh::backward`) applied to `d_sh`.
fn sh_backward(d: vec3<f32>, d_sh: array<f32, 16>) -> vec3<f32> {
    let x = d.x;
    let y = d.y;
    let z = d.z;
    let c1 = 0.4886025119029199;
    let c2 = 1.0925484305920792;
    let c3 = 0.94617469575756;
    let c5 = 0.5462742152960396;
    let c6 = 0.5900435899266435;
    let c7 = 2.890611442640554;
    let c8 = 0.4570457994644657;
    let c9 = 0.3731763325901154;
    let c10 = 1.445305721320277;
    var j: array<vec3<f32>, 16>;
    j[0] = vec3<f32>(0.0);
    j[1] = vec3<f32>(0.0, -c1, 0.0);
    j[2] = vec3<f32>(0.0, 0.0, c1);
    j[3] = vec3<f32>(-c1, 0.0, 0.0);
    j[4] = vec3<f32>(c2 * y, c2 * x, 0.0);
    j[5] = vec3<f32>(0.0, -c2 * z, -c2 * y);
    j[6] = vec3<f32>(0.0, 0.0, 2.0 * c3 * z);
    j[7] = vec3<f32>(-c2 * z, 0.0, -c2 * x);
    j[8] = vec3<f32>(2.0 * c5 * x, -2.0 * c5 * y, 0.0);
    j[9] = vec3<f32>(-6.0 * c6 * x * y, 3.0 * c6 * (y * y - x * x), 0.0);
    j[10] = vec3<f32>(c7 * y * z, c7 * x * z, c7 * x * y);
    j[11] = vec3<f32>(0.0, c8 * (1.0 - 5.0 * z * z), -10.0 * c8 * y * z);
    j[12] = vec3<f32>(0.0, 0.0, c9 * (15.0 * z * z - 3.0));
    j[13] = vec3<f32>(c8 * (1.0 - 5.0 * z * z), 0.0, -10.0 * c8 * x * z);
    j[14] = vec3<f32>(2.0 * c10 * x * z, -2.0 * c10 * y * z, c10 * (x * x - y * y));
    j[15] = vec3<f32>(3.0 * c6 * (y * y - x * x), 6.0 * c6 * x * y, 0.0);
    var g = vec3<f32>(0.0);
    for (var k = 0u; k < 16u; k++) {
        g += d_sh[k] * j[k];
    }
    return g;
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let r = thread_index(gid, groups);
    if (r >= cfg.n_rays) {
        return;
    }
    let g = r * RAY_GRAD_STRIDE;
    // the water color's SH inputs: its gradient through the sigmoid (from the compositing)
    // times its weights
    var d_sh: array<f32, 16>;
    for (var j = 0u; j < SH_DIM; j++) {
        var v = 0.0;
        for (var k = 0u; k < 3u; k++) {
            v += ray_grads[g + RAY_WATER_DL + k] * params[cfg.water_offset + j * 3u + k];
        }
        d_sh[j] = v;
    }
    var d_origin = vec3<f32>(0.0);
    var d_dir = vec3<f32>(0.0);
    let count = ray_samples[2u * r + 1u];
    if ((count & RAY_DROPPED) == 0u) {
        let base = ray_samples[2u * r];
        for (var s = base; s < base + count; s++) {
            let q = dacts_pose() + s * POSE_FLOATS;
            let p = vec3<f32>(dacts[q], dacts[q + 1u], dacts[q + 2u]);
            d_origin += p;
            d_dir += samples[s * SAMPLE_STRIDE + 3u] * p;
            for (var j = 0u; j < SH_DIM; j++) {
                d_sh[j] += dacts[q + 3u + j];
            }
        }
    }
    let dir = vec3<f32>(rays[r * RAY_STRIDE + 3u], rays[r * RAY_STRIDE + 4u], rays[r * RAY_STRIDE + 5u]);
    d_dir += sh_backward(dir, d_sh);
    for (var a = 0u; a < 3u; a++) {
        ray_grads[g + RAY_POSE + a] = d_origin[a];
        ray_grads[g + RAY_POSE + 3u + a] = d_dir[a];
    }
}
