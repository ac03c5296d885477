//! The synthetic scene: a textured seabed with rocks and debris, ray-traced.

use super::*;

fn hash3(x: i64, y: i64, z: i64, seed: u64) -> f64 {
    let mut h = seed
        ^ (x as u64).wrapping_mul(0x8DA6_B343)
        ^ (y as u64).wrapping_mul(0xD816_3841)
        ^ (z as u64).wrapping_mul(0xCB1A_B31F);
    h = (h ^ (h >> 33)).wrapping_mul(0xFF51_AFD7_ED55_8CCD);
    h = (h ^ (h >> 33)).wrapping_mul(0xC4CE_B9FE_1A85_EC53);
    h ^= h >> 33;
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// Smooth value noise in [0, 1].
fn value_noise(p: Vector3<f64>, seed: u64) -> f64 {
    let f = p.map(f64::floor);
    let t = p - f;
    let s = t.map(|v| v * v * (3.0 - 2.0 * v));
    let (ix, iy, iz) = (f.x as i64, f.y as i64, f.z as i64);
    let mut acc = 0.0;
    for dz in 0..2 {
        for dy in 0..2 {
            for dx in 0..2 {
                let w = (if dx == 1 { s.x } else { 1.0 - s.x })
                    * (if dy == 1 { s.y } else { 1.0 - s.y })
                    * (if dz == 1 { s.z } else { 1.0 - s.z });
                acc += w * hash3(ix + dx, iy + dy, iz + dz, seed);
            }
        }
    }
    acc
}

/// Fractal noise of `octaves` octaves in [0, 1].
fn fbm(p: Vector3<f64>, octaves: u32, seed: u64) -> f64 {
    let (mut sum, mut amp, mut norm, mut freq) = (0.0, 0.5, 0.0, 1.0);
    for o in 0..octaves {
        sum += amp * value_noise(p * freq, seed.wrapping_add(o as u64));
        norm += amp;
        amp *= 0.5;
        freq *= 2.03;
    }
    sum / norm
}

#[derive(Debug, Clone, Copy)]
pub(super) enum Material {
    Seabed,
    Rock(f64),
    Debris(f64),
}

#[derive(Debug, Clone)]
struct Sphere {
    center: Point3<f64>,
    radius: f64,
    tint: f64,
}

#[derive(Debug, Clone)]
struct Boxy {
    min: Point3<f64>,
    max: Point3<f64>,
    tint: f64,
}

/// The static scene: a seabed height field with rocks and debris.
#[derive(Debug, Clone)]
pub struct Scene {
    seed: u64,
    rocks: Vec<Sphere>,
    debris: Vec<Boxy>,
}

const SEABED_TOP: f64 = 0.25;

/// Where rocks and debris are strewn, and how many: 1.6 rocks and 0.35 pieces of debris per
/// metre of a 5 m wide strip.
struct Layout {
    x: (f64, f64),
    y: (f64, f64),
    rocks: usize,
    debris: usize,
}

impl Layout {
    fn of(config: &SynthConfig) -> Self {
        let (x0, x1, y0, y1) = config.flight().extent();
        // the leg's strip keeps the counts of the bundled dives exactly (x1 is its length)
        let strip = match config.survey {
            Survey::Leg => x1,
            Survey::Lawnmower { .. } => (x1 - x0) * (y1 - y0) / 5.0,
        };
        Layout {
            x: (x0, x1),
            y: (y0, y1),
            rocks: (strip * 1.6).ceil() as usize,
            debris: (strip * 0.35).ceil() as usize,
        }
    }
}

impl Scene {
    /// A scene laid out along the survey leg of `config`.
    pub fn new(config: &SynthConfig) -> Self {
        let mut rng = Rng::new(config.seed, 1);
        let layout = Layout::of(config);
        let mut rocks = Vec::new();
        for _ in 0..layout.rocks {
            let x = rng.range(layout.x.0, layout.x.1);
            let y = rng.range(layout.y.0, layout.y.1);
            let radius = rng.range(0.15, 0.55);
            let center = Point3::new(x, y, seabed_height(x, y, config.seed) + radius * rng.range(0.1, 0.6));
            rocks.push(Sphere { center, radius, tint: rng.uniform() });
        }
        let mut debris = Vec::new();
        for _ in 0..layout.debris {
            let x = rng.range(layout.x.0 + 1.0, layout.x.1);
            let y = rng.range(layout.y.0 + 0.5, layout.y.1 - 0.5);
            let (sx, sy, sz) = (rng.range(0.2, 0.9), rng.range(0.2, 0.6), rng.range(0.1, 0.5));
            let z0 = seabed_height(x, y, config.seed) - 0.05;
            debris.push(Boxy {
                min: Point3::new(x, y, z0),
                max: Point3::new(x + sx, y + sy, z0 + sz),
                tint: rng.uniform(),
            });
        }
        Scene { seed: config.seed, rocks, debris }
    }

    /// First hit of the ray `o + t·d` (|d| = 1) within `max_t`: (t, normal, material).
    pub(super) fn intersect(
        &self,
        o: &Point3<f64>,
        d: &Vector3<f64>,
        max_t: f64,
    ) -> Option<(f64, Vector3<f64>, Material)> {
        let mut best: Option<(f64, Vector3<f64>, Material)> = None;
        let mut closest = max_t;
        for s in &self.rocks {
            let oc = o - s.center;
            let b = oc.dot(d);
            let c = oc.norm_squared() - s.radius * s.radius;
            let disc = b * b - c;
            if disc > 0.0 {
                let t = -b - disc.sqrt();
                if t > 1e-4 && t < closest {
                    closest = t;
                    let n = (o + d * t - s.center) / s.radius;
                    best = Some((t, n, Material::Rock(s.tint)));
                }
            }
        }
        for bx in &self.debris {
            let (mut t0, mut t1, mut axis) = (1e-4, closest, 0usize);
            let mut sign = 1.0;
            let mut hit = true;
            for a in 0..3 {
                let inv = 1.0 / d[a];
                let (mut ta, mut tb) = ((bx.min[a] - o[a]) * inv, (bx.max[a] - o[a]) * inv);
                let mut sgn = -1.0;
                if ta > tb {
                    std::mem::swap(&mut ta, &mut tb);
                    sgn = 1.0;
                }
                if ta > t0 {
                    t0 = ta;
                    axis = a;
                    sign = sgn;
                }
                t1 = t1.min(tb);
                if t0 > t1 {
                    hit = false;
                    break;
                }
            }
            if hit && t0 < closest {
                closest = t0;
                let mut n = Vector3::zeros();
                n[axis] = sign;
                best = Some((t0, n, Material::Debris(bx.tint)));
            }
        }
        // Height field: march from where the ray enters the slab below SEABED_TOP, then bisect.
        if d.z < -1e-6 || o.z <= SEABED_TOP {
            let t_enter = if o.z > SEABED_TOP { (o.z - SEABED_TOP) / -d.z } else { 0.0 };
            let step = 0.04;
            let mut t_prev = t_enter;
            let mut t = t_enter;
            let above = |t: f64| {
                let p = o + d * t;
                p.z - seabed_height(p.x, p.y, self.seed)
            };
            let mut f_prev = above(t);
            while t < closest {
                t += step;
                let f = above(t);
                if f <= 0.0 && f_prev > 0.0 {
                    let (mut lo, mut hi) = (t_prev, t);
                    for _ in 0..20 {
                        let mid = 0.5 * (lo + hi);
                        if above(mid) > 0.0 { lo = mid } else { hi = mid }
                    }
                    let th = 0.5 * (lo + hi);
                    if th < closest {
                        let p = o + d * th;
                        best = Some((th, seabed_normal(p.x, p.y, self.seed), Material::Seabed));
                    }
                    break;
                }
                // Below the seabed's lowest point and still going down: nothing further.
                let p = o + d * t;
                if p.z < -0.3 && d.z < 0.0 {
                    break;
                }
                t_prev = t;
                f_prev = f;
            }
        }
        best
    }

    /// Water-free radiance at a surface point.
    pub(super) fn shade(&self, p: &Point3<f64>, n: &Vector3<f64>, m: Material) -> [f64; 3] {
        let seed = self.seed;
        let albedo = match m {
            Material::Seabed => {
                let grain = fbm(Vector3::new(p.x * 3.0, p.y * 3.0, 0.0), 5, seed);
                let ripple = 0.5 + 0.5 * (p.x * 9.0 + 2.0 * fbm(Vector3::new(p.x, p.y, 7.0), 3, seed) * 3.0).sin();
                let pebble = value_noise(Vector3::new(p.x * 14.0, p.y * 14.0, 3.0), seed ^ 0x55);
                let base = [0.78, 0.68, 0.50];
                let k = 0.55 + 0.35 * grain + 0.12 * ripple;
                let mut a = base.map(|c| c * k);
                if pebble > 0.84 {
                    a = [0.25, 0.22, 0.20].map(|c| c * (0.8 + grain * 0.4));
                }
                if value_noise(Vector3::new(p.x * 1.3, p.y * 1.3, 11.0), seed) > 0.72 {
                    // patches of green algae
                    a = [a[0] * 0.45, a[1] * 0.9, a[2] * 0.4];
                }
                a
            }
            Material::Rock(tint) => {
                let g = fbm(Vector3::new(p.x * 6.0, p.y * 6.0, p.z * 6.0), 5, seed ^ 0x77);
                let base = [0.42 + 0.2 * tint, 0.38 + 0.05 * tint, 0.34 - 0.08 * tint];
                base.map(|c| c * (0.5 + 0.8 * g))
            }
            Material::Debris(tint) => {
                let stripes = if ((p.x + p.y) * 6.0).sin() > 0.6 { 0.6 } else { 1.0 };
                let rust = fbm(Vector3::new(p.x * 8.0, p.y * 8.0, p.z * 8.0), 4, seed ^ 0x99);
                let base = [0.75, 0.30 + 0.25 * tint, 0.12 + 0.1 * tint];
                base.map(|c| c * stripes * (0.6 + 0.5 * rust))
            }
        };
        let sun = Vector3::new(0.3, 0.2, 1.0).normalize();
        let light = 0.35 + 0.65 * n.dot(&sun).max(0.0);
        albedo.map(|a| (a * light).clamp(0.0, 1.0))
    }
}

/// Seabed height (m) at (x, y): gentle undulation plus small dunes.
fn seabed_height(x: f64, y: f64, seed: u64) -> f64 {
    let phase = (seed % 1000) as f64 * 0.37;
    0.12 * (0.7 * x + phase).sin() * (0.5 * y).cos()
        + 0.05 * (2.1 * x + 1.3 * y + phase).sin()
        + 0.03 * (3.7 * y - 0.9 * x).sin()
}

fn seabed_normal(x: f64, y: f64, seed: u64) -> Vector3<f64> {
    let e = 1e-3;
    let dx = (seabed_height(x + e, y, seed) - seabed_height(x - e, y, seed)) / (2.0 * e);
    let dy = (seabed_height(x, y + e, seed) - seabed_height(x, y - e, seed)) / (2.0 * e);
    Vector3::new(-dx, -dy, 1.0).normalize()
}
