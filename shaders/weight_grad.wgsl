// Weight gradients of both MLPs, dW = Σ_samples xᵀ·dy, one thread per weight and split of
// the samples (y of the dispatch): `partials[split · mlp_params + weight]`, summed over the
// splits by `reduce.wgsl`. The weights are the five layers after `cfg.density_offset`, in
// parameter order.

@group(0) @binding(1) var<storage, read> control: array<u32>;
@group(0) @binding(2) var<storage, read> acts: array<f32>;
@group(0) @binding(3) var<storage, read> dacts: array<f32>;
@group(0) @binding(4) var<storage, read_write> partials: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let w = gid.x;
    let split = gid.y;
    if (w >= cfg.mlp_params) {
        return;
    }
    // which layer: (x region, x width, dy region, dy width)
    var local = w;
    var x_off = acts_enc();
    var din = cfg.enc_dim;
    var d_off = dacts_h1();
    var dout = WIDTH;
    let sizes = array<u32, 5>(cfg.enc_dim * WIDTH, WIDTH * DENSITY_OUT, COLOR_IN * WIDTH, WIDTH * WIDTH, WIDTH * 3u);
    if (local >= sizes[0]) {
        local -= sizes[0];
        x_off = acts_h1();
        din = WIDTH;
        d_off = dacts_dens_out();
        dout = DENSITY_OUT;
        if (local >= sizes[1]) {
            local -= sizes[1];
            x_off = acts_col_in();
            din = COLOR_IN;
            d_off = dacts_h2();
            dout = WIDTH;
            if (local >= sizes[2]) {
                local -= sizes[2];
                x_off = acts_h2();
                din = WIDTH;
                d_off = dacts_h3();
                dout = WIDTH;
                if (local >= sizes[3]) {
                    local -= sizes[3];
                    x_off = acts_h3();
                    din = WIDTH;
                    d_off = dacts_col_out();
                    dout = 3u;
                }
            }
        }
    }
    let a = local / dout;
    let b = local % dout;
    let n = control[CTRL_USED];
    let chunk = (n + cfg.k_splits - 1u) / cfg.k_splits;
    let lo = min(split * chunk, n);
    let hi = min(lo + chunk, n);
    var acc = 0.0;
    for (var i = lo; i < hi; i++) {
        acc += acts[x_off + i * din + a] * dacts[d_off + i * dout + b];
    }
    partials[split * cfg.mlp_params + w] = acc;
}
