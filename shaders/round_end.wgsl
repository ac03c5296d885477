// One thread, after each round of a render: adds the round's samples to the render's count,
// and starts the next round (its round number, its sample counter at zero).

@group(0) @binding(1) var<storage, read_write> control: array<u32>;

@compute @workgroup_size(1)
fn main() {
    control[CTRL_EVALUATED] += control[CTRL_USED];
    control[CTRL_ROUND] += 1u;
    control[CTRL_TOTAL] = 0u;
}
