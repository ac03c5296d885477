// Prelude of the compositing kernels (as `composite.rs`), one ray per thread over its
// contiguous samples: object weights w_i = T_i·α_i at distance s_i through water,
// C = Σ w_i·e^{−β_a s_i}·c_i + c_med·(1 − Σ w_i·e^{−β_b s_i}), D = Σ w_i·s_i + T_N·far,
// stopping once T falls below `cfg.min_transmittance`.

struct Medium {
    attenuation: vec3<f32>,
    backscatter: vec3<f32>,
    clear: bool,
}

fn medium_of_params() -> Medium {
    var m: Medium;
    m.clear = cfg.medium_on == 0u || (cfg.render_flags & RENDER_WATER) == 0u;
    if (m.clear) {
        m.attenuation = vec3<f32>(0.0);
        m.backscatter = vec3<f32>(0.0);
        return m;
    }
    let o = cfg.medium_offset;
    for (var k = 0u; k < 3u; k++) {
        m.attenuation[k] = medium_coefficient(params[o + k]);
        m.backscatter[k] = medium_coefficient(params[o + 3u + k]);
    }
    return m;
}

// (e^{−β_a t}, e^{−β_b t}) per channel; ones in clear water.
fn transmittances(m: Medium, t: f32) -> array<vec3<f32>, 2> {
    if (m.clear) {
        return array<vec3<f32>, 2>(vec3<f32>(1.0), vec3<f32>(1.0));
    }
    return array<vec3<f32>, 2>(exp(-m.attenuation * t), exp(-m.backscatter * t));
}

// The medium color along a ray's direction (sigmoid of a linear map of its SH).
fn water_color(dir: vec3<f32>) -> vec3<f32> {
    let shv = sh_encode(dir);
    var c: vec3<f32>;
    for (var k = 0u; k < 3u; k++) {
        var a = 0.0;
        for (var j = 0u; j < SH_DIM; j++) {
            a += shv[j] * params[cfg.water_offset + j * 3u + k];
        }
        c[k] = sigmoid(a);
    }
    return c;
}

fn ray_dir(r: u32) -> vec3<f32> {
    return vec3<f32>(rays[r * RAY_STRIDE + 3u], rays[r * RAY_STRIDE + 4u], rays[r * RAY_STRIDE + 5u]);
}

struct Composited {
    rgb: vec3<f32>,
    depth: f32,
    transmittance: f32,
    used: u32,
}

fn sample_rgb(i: u32) -> vec3<f32> {
    let o = acts_rgb() + i * 3u;
    return vec3<f32>(acts[o], acts[o + 1u], acts[o + 2u]);
}

// Compositing state of a ray (as the CPU's `Accumulator`).
struct Accum {
    rgb: vec3<f32>,
    backscattered: vec3<f32>,
    depth: f32,
    trans: f32,
    used: u32,
    // where the object opacity reached each of the SURFACE_LEVELS, interpolated within the
    // step (composite::Composited::levels; negative: not yet), and the first not reached yet
    levels: array<f32, SURFACE_LEVELS>,
    next_level: u32,
}

fn accum_clear() -> Accum {
    var acc: Accum;
    acc.rgb = vec3<f32>(0.0);
    acc.backscattered = vec3<f32>(0.0);
    acc.depth = 0.0;
    acc.trans = 1.0;
    acc.used = 0u;
    for (var l = 0u; l < SURFACE_LEVELS; l++) {
        acc.levels[l] = -1.0;
    }
    acc.next_level = 0u;
    return acc;
}

// Adds the samples `base..base + count` to `acc`, stopping once the transmittance falls below
// `cfg.min_transmittance`.
fn accumulate(acc: ptr<function, Accum>, base: u32, count: u32, m: Medium) {
    for (var j = 0u; j < count; j++) {
        if ((*acc).trans < cfg.min_transmittance) {
            break;
        }
        let i = base + j;
        let t = samples[i * SAMPLE_STRIDE + 3u];
        let dt = samples[i * SAMPLE_STRIDE + 4u];
        let sigma = acts[acts_sigma() + i];
        let alpha = 1.0 - exp(-sigma * dt);
        let w = alpha * (*acc).trans;
        let tr = transmittances(m, t);
        (*acc).rgb += w * tr[0] * sample_rgb(i);
        (*acc).backscattered += w * tr[1];
        (*acc).depth += w * t;
        let before = (*acc).trans;
        (*acc).trans = (*acc).trans * (1.0 - alpha);
        (*acc).used++;
        loop {
            if ((*acc).next_level >= SURFACE_LEVELS) {
                break;
            }
            let level = SURFACE_LEVEL_STEP * f32((*acc).next_level + 1u);
            if (1.0 - (*acc).trans < level) {
                break;
            }
            // before·e^(−σ·x) = 1 − level within the step
            var x = 0.0;
            if (sigma > 0.0) {
                x = clamp(log(before / (1.0 - level)) / sigma, 0.0, dt);
            }
            (*acc).levels[(*acc).next_level] = t - 0.5 * dt + x;
            (*acc).next_level++;
        }
    }
}

fn composite_forward(base: u32, count: u32, m: Medium, water: vec3<f32>) -> Composited {
    var acc = accum_clear();
    accumulate(&acc, base, count, m);
    var out: Composited;
    out.rgb = acc.rgb + water * (vec3<f32>(1.0) - acc.backscattered);
    out.depth = acc.depth + acc.trans * cfg.far;
    out.transmittance = acc.trans;
    out.used = acc.used;
    return out;
}
