// One thread before Adam: counts the step unless it was flagged non-finite and writes the
// bias corrections 1 − β^t (β^t by squaring, as `powi`).

@group(0) @binding(1) var<storage, read_write> control: array<u32>;

fn power(b: f32, t: u32) -> f32 {
    var result = 1.0;
    var base = b;
    var e = t;
    loop {
        if (e == 0u) {
            break;
        }
        if ((e & 1u) != 0u) {
            result = result * base;
        }
        base = base * base;
        e = e >> 1u;
    }
    return result;
}

@compute @workgroup_size(1)
fn main() {
    if (control[CTRL_NONFINITE] != 0u) {
        return;
    }
    let t = control[CTRL_ADAM_STEP] + 1u;
    control[CTRL_ADAM_STEP] = t;
    control[CTRL_BC1] = bitcast<u32>(1.0 - power(cfg.beta1, t));
    control[CTRL_BC2] = bitcast<u32>(1.0 - power(cfg.beta2, t));
}
