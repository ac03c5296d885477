// One thread: the samples kept (the total asked for, capped at the capacity) and the indirect
// dispatch size of the per-sample kernels (`TILE` samples per workgroup).

@group(0) @binding(1) var<storage, read_write> control: array<u32>;

@compute @workgroup_size(1)
fn main() {
    let used = min(control[CTRL_TOTAL], cfg.capacity);
    control[CTRL_USED] = used;
    control[CTRL_DISPATCH] = (used + TILE - 1u) / TILE;
    control[CTRL_DISPATCH + 1u] = 1u;
    control[CTRL_DISPATCH + 2u] = 1u;
}
