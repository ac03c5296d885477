// The MLP weights transposed, layer by layer (`din × dout` → `dout × din`, same offsets from
// `cfg.density_offset`), for the backward pass: there consecutive threads take consecutive
// inputs of a layer and read consecutive transposed weights.

@group(0) @binding(1) var<storage, read> params: array<f32>;
@group(0) @binding(2) var<storage, read_write> params_t: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let w = gid.x;
    if (w >= cfg.mlp_params) {
        return;
    }
    let l0 = cfg.enc_dim * WIDTH;
    let l1 = l0 + WIDTH * DENSITY_OUT;
    let l2 = l1 + COLOR_IN * WIDTH;
    let l3 = l2 + WIDTH * WIDTH;
    var off = 0u;
    var din = cfg.enc_dim;
    var dout = WIDTH;
    if (w >= l3) {
        off = l3;
        din = WIDTH;
        dout = 3u;
    } else if (w >= l2) {
        off = l2;
        din = WIDTH;
        dout = WIDTH;
    } else if (w >= l1) {
        off = l1;
        din = COLOR_IN;
        dout = WIDTH;
    } else if (w >= l0) {
        off = l0;
        din = WIDTH;
        dout = DENSITY_OUT;
    }
    let local = w - off;
    let a = local / dout;
    let b = local - a * dout;
    params_t[off + b * din + a] = params[cfg.density_offset + w];
}
