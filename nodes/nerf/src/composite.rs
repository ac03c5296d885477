//! Volume rendering along one ray (paper eq. 16–17) with a background term, and the Huber loss.
//!
//! `C = Σ_i T_i·α_i·c_i + T_N·c_bg`, `α_i = 1 − exp(−σ_i·δ_i)`, `T_i = Π_{j<i}(1 − α_j)`;
//! depth `D = Σ_i T_i·α_i·t_i + T_N·far`. Underwater a ray that hits nothing sees water, so the
//! remaining transmittance `T_N` goes to a learned water color `c_bg` instead of a random or
//! black background. Compositing stops early once `T` falls below a threshold; later samples
//! get no weight and no gradient, in the forward and the backward pass alike.

use crate::real::Real;

/// What a ray composites to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Composited<T> {
    /// Color.
    pub rgb: [T; 3],
    /// Expected ray distance (metres), `far` for the transmittance that is left.
    pub depth: T,
    /// Transmittance left after the last sample used.
    pub transmittance: T,
    /// Samples used before early termination.
    pub used: usize,
}

/// Compositing state of one ray, fed sample after sample (rays can be composited in rounds).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Accumulator<T> {
    rgb: [T; 3],
    depth: T,
    trans: T,
    used: usize,
}

impl<T: Real> Default for Accumulator<T> {
    fn default() -> Self {
        Accumulator { rgb: [T::zero(); 3], depth: T::zero(), trans: T::one(), used: 0 }
    }
}

impl<T: Real> Accumulator<T> {
    /// Whether the transmittance fell below `min_transmittance`: later samples have no weight.
    #[inline]
    pub fn terminated(&self, min_transmittance: T) -> bool {
        self.trans < min_transmittance
    }
    /// Transmittance so far.
    pub fn transmittance(&self) -> T {
        self.trans
    }
    /// Adds the next sample (callers stop once [`Accumulator::terminated`]).
    #[inline]
    pub fn add(&mut self, sigma: T, rgb: &[T; 3], t: T, dt: T) {
        let alpha = T::one() - (-sigma * dt).exp();
        let w = alpha * self.trans;
        for k in 0..3 {
            self.rgb[k] = self.rgb[k] + w * rgb[k];
        }
        self.depth = self.depth + w * t;
        self.trans = self.trans * (T::one() - alpha);
        self.used += 1;
    }
    /// The ray's result, the transmittance left going to the water color `bg` at `far`.
    pub fn finish(&self, bg: &[T; 3], far: T) -> Composited<T> {
        let mut c = self.rgb;
        for k in 0..3 {
            c[k] = c[k] + self.trans * bg[k];
        }
        Composited { rgb: c, depth: self.depth + self.trans * far, transmittance: self.trans, used: self.used }
    }
}

/// Forward compositing of one ray's samples (`sigma`, `rgb`, distance `t`, step `dt`).
pub fn forward<T: Real>(
    sigma: &[T],
    rgb: &[[T; 3]],
    t: &[T],
    dt: &[T],
    bg: &[T; 3],
    far: T,
    min_transmittance: T,
) -> Composited<T> {
    let mut acc = Accumulator::default();
    for i in 0..sigma.len() {
        if acc.terminated(min_transmittance) {
            break;
        }
        acc.add(sigma[i], &rgb[i], t[i], dt[i]);
    }
    acc.finish(bg, far)
}

/// Backward of [`forward`]: given the gradients of the loss with respect to the ray's color and
/// depth, writes `d_sigma` and `d_rgb` for every sample (zero after early termination) and
/// returns the gradient of the background color.
#[allow(clippy::too_many_arguments)]
pub fn backward<T: Real>(
    sigma: &[T],
    rgb: &[[T; 3]],
    t: &[T],
    dt: &[T],
    out: &Composited<T>,
    d_color: &[T; 3],
    d_depth: T,
    d_sigma: &mut [T],
    d_rgb: &mut [[T; 3]],
) -> [T; 3] {
    let mut trans = T::one();
    let mut c_part = [T::zero(); 3];
    let mut d_part = T::zero();
    for i in 0..sigma.len() {
        if i >= out.used {
            d_sigma[i] = T::zero();
            d_rgb[i] = [T::zero(); 3];
            continue;
        }
        let alpha = T::one() - (-sigma[i] * dt[i]).exp();
        let w = alpha * trans;
        let t_next = trans * (T::one() - alpha);
        let mut ds = T::zero();
        for k in 0..3 {
            c_part[k] = c_part[k] + w * rgb[i][k];
            d_rgb[i][k] = w * d_color[k];
            ds = ds + d_color[k] * (t_next * rgb[i][k] - (out.rgb[k] - c_part[k]));
        }
        d_part = d_part + w * t[i];
        ds = ds + d_depth * (t_next * t[i] - (out.depth - d_part));
        d_sigma[i] = dt[i] * ds;
        trans = t_next;
    }
    [out.transmittance * d_color[0], out.transmittance * d_color[1], out.transmittance * d_color[2]]
}

/// Huber loss of one value (quadratic within `delta`, linear beyond) and its derivative.
#[inline]
pub fn huber<T: Real>(err: T, delta: T) -> (T, T) {
    let a = err.abs();
    if a <= delta { (T::c(0.5) * err * err, err) } else { (delta * (a - T::c(0.5) * delta), delta * err.signum()) }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ray() -> (Vec<f64>, Vec<[f64; 3]>, Vec<f64>, Vec<f64>) {
        let sigma = vec![0.3, 2.0, 0.0, 5.0, 1.2, 40.0, 0.7];
        let rgb = (0..7).map(|i| [0.1 * i as f64, (i as f64).cos().abs(), 0.5]).collect();
        let dt: Vec<f64> = (0..7).map(|i| 0.05 + 0.01 * i as f64).collect();
        let t = dt.iter().scan(0.2, |acc, d| {
            let v = *acc;
            *acc += d;
            Some(v)
        });
        (sigma, rgb, t.collect(), dt)
    }

    #[test]
    fn opaque_ray_shows_its_surface_and_clear_ray_the_water() {
        let (t, dt): (Vec<f64>, Vec<f64>) = (vec![1.0, 1.1], vec![0.1, 0.1]);
        let bg = [0.0f64, 0.3, 0.4];
        let hit = forward(&[1e4, 1e4], &[[1.0, 0.0, 0.0]; 2], &t, &dt, &bg, 20.0, 1e-4);
        assert!((hit.rgb[0] - 1.0).abs() < 1e-9 && (hit.depth - 1.0).abs() < 1e-9 && hit.used == 1);
        let clear = forward(&[0.0, 0.0], &[[1.0, 0.0, 0.0]; 2], &t, &dt, &bg, 20.0, 1e-4);
        assert_eq!(clear.rgb, bg);
        assert!((clear.depth - 20.0).abs() < 1e-12);
    }

    #[test]
    fn backward_matches_finite_differences() {
        let (sigma, rgb, t, dt) = ray();
        let bg = [0.2, 0.4, 0.6];
        let (dc, dd) = ([0.7, -1.1, 0.4], 0.3);
        let loss = |s: &[f64], c: &[[f64; 3]], b: &[f64; 3]| {
            let o = forward(s, c, &t, &dt, b, 20.0, 0.0);
            o.rgb.iter().zip(&dc).map(|(a, b)| a * b).sum::<f64>() + dd * o.depth
        };
        let out = forward(&sigma, &rgb, &t, &dt, &bg, 20.0, 0.0);
        let mut ds = vec![0.0; 7];
        let mut drgb = vec![[0.0; 3]; 7];
        let dbg = backward(&sigma, &rgb, &t, &dt, &out, &dc, dd, &mut ds, &mut drgb);
        let h = 1e-6;
        for i in 0..7 {
            let (mut up, mut dn) = (sigma.clone(), sigma.clone());
            up[i] += h;
            dn[i] -= h;
            let fd = (loss(&up, &rgb, &bg) - loss(&dn, &rgb, &bg)) / (2.0 * h);
            assert!((fd - ds[i]).abs() < 1e-7, "sigma {i}: fd {fd} vs {}", ds[i]);
            for k in 0..3 {
                let (mut up, mut dn) = (rgb.clone(), rgb.clone());
                up[i][k] += h;
                dn[i][k] -= h;
                let fd = (loss(&sigma, &up, &bg) - loss(&sigma, &dn, &bg)) / (2.0 * h);
                assert!((fd - drgb[i][k]).abs() < 1e-7);
            }
        }
        for k in 0..3 {
            let (mut up, mut dn) = (bg, bg);
            up[k] += h;
            dn[k] -= h;
            let fd = (loss(&sigma, &rgb, &up) - loss(&sigma, &rgb, &dn)) / (2.0 * h);
            assert!((fd - dbg[k]).abs() < 1e-7);
        }
    }

    #[test]
    fn early_termination_cuts_forward_and_backward_alike() {
        let (sigma, rgb, t, dt) = ray();
        let out = forward(&sigma, &rgb, &t, &dt, &[0.0; 3], 20.0, 0.5);
        assert!(out.used < sigma.len() && out.used > 0);
        let mut ds = vec![1.0; 7];
        let mut drgb = vec![[1.0; 3]; 7];
        backward(&sigma, &rgb, &t, &dt, &out, &[1.0; 3], 0.0, &mut ds, &mut drgb);
        assert!(ds[out.used..].iter().all(|&v| v == 0.0));
    }

    #[test]
    fn huber_is_continuous_with_its_derivative() {
        let d = 0.1f64;
        let (a, ga) = huber(d - 1e-12, d);
        let (b, gb) = huber(d + 1e-12, d);
        assert!((a - b).abs() < 1e-10 && (ga - gb).abs() < 1e-10);
        let (v, g) = huber(-0.5, d);
        assert!((v - 0.1 * (0.5 - 0.05)).abs() < 1e-12 && g == -0.1);
    }
}
