// The network on every marched sample: σ and color (indirect dispatch, TILE samples per
// workgroup).

@group(0) @binding(1) var<storage, read> params: array<f32>;
@group(0) @binding(2) var<storage, read> rays: array<f32>;
@group(0) @binding(3) var<storage, read> samples: array<f32>;
@group(0) @binding(4) var<storage, read> control: array<u32>;
@group(0) @binding(5) var<storage, read_write> acts: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let n = control[CTRL_USED];
    let s0 = wid.x * TILE;
    let count = min(TILE, max(n, s0) - s0);
    encode_tile(lid, count, s0, true);
    workgroupBarrier();
    density_tile(lid, count, s0, true);
    // the color MLP's input [density outputs, SH(direction)] into half B (stride 32)
    for (var t = lid; t < count * DENSITY_OUT; t += 64u) {
        let s = t / DENSITY_OUT;
        let k = t - s * DENSITY_OUT;
        tiles[B + s * COLOR_IN + k] = tiles[A + t];
    }
    for (var s = lid; s < count; s += 64u) {
        let r = bitcast<u32>(samples[(s0 + s) * SAMPLE_STRIDE + 5u]);
        let shv = sh_encode(vec3<f32>(rays[r * RAY_STRIDE + 3u], rays[r * RAY_STRIDE + 4u], rays[r * RAY_STRIDE + 5u]));
        for (var j = 0u; j < SH_DIM; j++) {
            tiles[B + s * COLOR_IN + DENSITY_OUT + j] = shv[j];
        }
    }
    workgroupBarrier();
    for (var t = lid; t < count * COLOR_IN; t += 64u) {
        acts[acts_col_in() + s0 * COLOR_IN + t] = tiles[B + t];
    }
    dense(lid, count, s0, B, A, cfg.color_offset, COLOR_IN, WIDTH, true, acts_h2());
    workgroupBarrier();
    dense(lid, count, s0, A, B, cfg.color_offset + COLOR_IN * WIDTH, WIDTH, WIDTH, true, acts_h3());
    workgroupBarrier();
    let w = cfg.color_offset + COLOR_IN * WIDTH + WIDTH * WIDTH;
    for (var t = lid; t < count * 3u; t += 64u) {
        let s = t / 3u;
        let b = t - s * 3u;
        var acc = 0.0;
        for (var k = 0u; k < WIDTH; k++) {
            acc += tiles[B + s * WIDTH + k] * params[w + k * 3u + b];
        }
        acts[acts_rgb() + (s0 + s) * 3u + b] = sigmoid(acc);
    }
}
