// The hash table's gradient as 32-bit words, added to with a compare-and-swap loop (for
// adapters without float atomics).

@group(0) @binding(6) var<storage, read_write> grad_hash: array<atomic<u32>>;

fn grad_hash_add(i: u32, v: f32) {
    var old = atomicLoad(&grad_hash[i]);
    loop {
        let r = atomicCompareExchangeWeak(&grad_hash[i], old, bitcast<u32>(bitcast<f32>(old) + v));
        if (r.exchanged) {
            break;
        }
        old = r.old_value;
    }
}
