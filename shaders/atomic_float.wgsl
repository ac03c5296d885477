// The hash table's gradient with native float atomics (wgpu's SHADER_FLOAT32_ATOMIC).

@group(0) @binding(6) var<storage, read_write> grad_hash: array<atomic<f32>>;

fn grad_hash_add(i: u32, v: f32) {
    atomicAdd(&grad_hash[i], v);
}
