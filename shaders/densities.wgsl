// σ at `cfg.n_points` points (stored like samples), for the occupancy update (TILE points per
// workgroup).

@group(0) @binding(1) var<storage, read> params: array<f32>;
@group(0) @binding(2) var<storage, read> samples: array<f32>;
@group(0) @binding(3) var<storage, read_write> acts: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let s0 = wid.x * TILE;
    let count = min(TILE, max(cfg.n_points, s0) - s0);
    encode_tile(lid, count, s0, false);
    workgroupBarrier();
    density_tile(lid, count, s0, false);
}
