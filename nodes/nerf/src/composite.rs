//! Volume rendering along one ray (paper eq. 16–17) through water (SeaThru-NeRF's medium
//! model), and the Huber loss.
//!
//! Object weights `w_i = T_i·α_i`, `α_i = 1 − exp(−σ_i·δ_i)`, `T_i = Π_{j<i}(1 − α_j)`, at
//! distance `s_i` from the camera. With per-channel attenuation `β_a` and backscatter `β_b`
//! (per metre) and the medium (veiling-light) color `c_med`:
//!
//! `C = Σ_i w_i·exp(−β_a·s_i)·c_i + c_med·(1 − Σ_i w_i·exp(−β_b·s_i))`.
//!
//! The second term is SeaThru-NeRF's backscatter `Σ T·exp(−β_b·s)·(1 − exp(−β_b·δ))·c_med`
//! integrated exactly along the whole ray to infinity (the object transmittance is a step
//! function, so `∫ T(s)·β_b·exp(−β_b·s) ds = 1 − Σ_i w_i·exp(−β_b·s_i)` by parts): the water in
//! the empty space the occupancy grid skips is counted too, and a ray that hits nothing sees
//! `c_med·T_N` in the limit of clear water, the learned water color of a model without medium.
//! A clear medium (`β = 0`) is therefore the plain model with a background; the water-free
//! scene is the first term with `β_a = 0` and no medium color.
//!
//! Depth `D = Σ_i w_i·s_i + T_N·far`. Compositing stops early once `T` falls below a threshold;
//! later samples get no weight and no gradient, in the forward and the backward pass alike.

use crate::real::Real;

/// The water's per-channel coefficients, per metre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Medium<T> {
    /// Attenuation of the light coming from objects (β_a, SeaThru's σ_attn).
    pub attenuation: [T; 3],
    /// Backscatter (β_b, SeaThru's σ_bs).
    pub backscatter: [T; 3],
}

impl<T: Real> Medium<T> {
    /// No water effect: plain compositing with the medium color as background.
    pub fn clear() -> Self {
        Medium { attenuation: [T::zero(); 3], backscatter: [T::zero(); 3] }
    }

    /// Whether every coefficient is zero.
    pub fn is_clear(&self) -> bool {
        self.attenuation.iter().chain(&self.backscatter).all(|&v| v == T::zero())
    }

    /// `exp(−β_a·t)` and `exp(−β_b·t)` per channel (ones for a clear medium, without the
    /// exponentials).
    #[inline]
    pub fn transmittances(&self, t: T) -> ([T; 3], [T; 3]) {
        if self.is_clear() {
            return ([T::one(); 3], [T::one(); 3]);
        }
        (self.attenuation.map(|b| (-b * t).exp()), self.backscatter.map(|b| (-b * t).exp()))
    }
}

/// Least object opacity (`1 − T` after the last sample) for a ray to have a surface in
/// [`Composited::surface_depth`]. On the bundled dive, where every ray meets the seabed within
/// 4.1 m, the field learns the seabed as a half-transparent layer (median opacity about 0.5 along
/// a ray after a few hundred steps); 0.05 keeps a depth for nearly all of its rays while a ray
/// through open water, whose opacity stays near 0, has none.
pub const MIN_SURFACE_OPACITY: f64 = 0.05;

/// Object opacities at which a ray's compositing notes where it reached them, for
/// [`Composited::surface_depth`]: `SURFACE_LEVEL_STEP`, twice that, … up to
/// `SURFACE_LEVELS · SURFACE_LEVEL_STEP` = ½ (the half of the least opacity with a surface,
/// [`MIN_SURFACE_OPACITY`], is the first).
pub const SURFACE_LEVELS: usize = 20;
/// See [`SURFACE_LEVELS`].
pub const SURFACE_LEVEL_STEP: f64 = 0.025;
/// Which of the [`Composited::levels`] is the front of a surface for
/// [`Composited::front_depth`]: the object opacity 0.25 (`(FRONT_LEVEL + 1) · SURFACE_LEVEL_STEP`).
pub const FRONT_LEVEL: usize = 9;

/// Which distance along a ray a render gives as the surface it sees.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SurfaceDepth {
    /// The median of the ray's object weights ([`Composited::surface_depth`]): the outputs'
    /// depth (depth images, point clouds, restoration).
    #[default]
    Median,
    /// Where the object opacity first reached 0.25 ([`Composited::front_depth`]): the front of
    /// a half-transparent layer, which pose refinement's registrations lift images with (they
    /// registered worse on the median: docs/medium.md, "Surface depth").
    Front,
}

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
    /// Where the object opacity reached each of the [`SURFACE_LEVELS`] (interpolated within
    /// the step, its density taken as constant over `[t − δ/2, t + δ/2]`); negative for those it
    /// never reached.
    pub levels: [T; SURFACE_LEVELS],
}

impl<T: Real> Composited<T> {
    /// Distance to what the ray sees: the median of its object weights, where the object
    /// opacity `Σ w_i = 1 − T` reached half of the ray's own (between the two
    /// [`Composited::levels`] around it, linearly), when that opacity reaches
    /// [`MIN_SURFACE_OPACITY`]; exactly `far` (nothing within the visibility range) otherwise.
    /// Unlike [`Composited::depth`] it does not count the transmittance left at `far`; unlike the
    /// weighted mean it is not pulled behind a surface by density trailing it, nor, unlike a
    /// fixed opacity, in front by fog or a thin layer; and unlike the weights' mode it does not
    /// jump between neighbouring pixels (what it measured: docs/medium.md, "Surface depth").
    pub fn surface_depth(&self, far: T) -> T {
        let opacity = T::one() - self.transmittance;
        // a NaN opacity has no surface either
        if opacity.is_nan() || opacity < T::c(MIN_SURFACE_OPACITY) {
            return far;
        }
        let at = (opacity * T::c(0.5 / SURFACE_LEVEL_STEP)).min(T::c(SURFACE_LEVELS as f64));
        let (k, frac) = at.floor_frac();
        let below = (k.max(1) as usize).min(SURFACE_LEVELS) - 1;
        let lo = self.levels[below];
        let hi = self.levels.get(below + 1).copied().unwrap_or(-T::one());
        let d = if hi >= T::zero() && lo >= T::zero() { lo + frac * (hi - lo) } else { lo };
        if d >= T::zero() { d.min(far) } else { far }
    }

    /// Distance to the front of what the ray sees: where the object opacity reached 0.25
    /// ([`FRONT_LEVEL`]), when the ray has a surface; for a ray with a surface too faint to
    /// reach it, [`Composited::surface_depth`]; exactly `far` without a surface.
    pub fn front_depth(&self, far: T) -> T {
        let front = self.levels[FRONT_LEVEL];
        let opacity = T::one() - self.transmittance;
        if front >= T::zero() && opacity >= T::c(MIN_SURFACE_OPACITY) {
            front.min(far)
        } else {
            self.surface_depth(far)
        }
    }

    /// The depth of the kind asked for.
    pub fn depth_of(&self, kind: SurfaceDepth, far: T) -> T {
        match kind {
            SurfaceDepth::Median => self.surface_depth(far),
            SurfaceDepth::Front => self.front_depth(far),
        }
    }
}

impl<T: Real> Composited<T> {
    /// The color of what the ray sees divided by the object opacity, `Σ w_i·c_i / Σ w_i` (the
    /// water-free render: `rgb` composited without medium and water color), where the opacity
    /// reaches [`MIN_SURFACE_OPACITY`]; black otherwise.
    pub fn surface_color(&self) -> [T; 3] {
        let opacity = T::one() - self.transmittance;
        if opacity >= T::c(MIN_SURFACE_OPACITY) {
            self.rgb.map(|c| (c / opacity).min(T::one()))
        } else {
            [T::zero(); 3]
        }
    }
}

/// Compositing state of one ray, fed sample after sample (rays can be composited in rounds).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Accumulator<T> {
    rgb: [T; 3],
    /// Σ w_i·exp(−β_b·s_i) per channel.
    backscattered: [T; 3],
    depth: T,
    trans: T,
    used: usize,
    /// See [`Composited::levels`].
    levels: [T; SURFACE_LEVELS],
    /// The first of them not reached yet.
    next_level: usize,
}

impl<T: Real> Default for Accumulator<T> {
    fn default() -> Self {
        Accumulator {
            rgb: [T::zero(); 3],
            backscattered: [T::zero(); 3],
            depth: T::zero(),
            trans: T::one(),
            used: 0,
            levels: [-T::one(); SURFACE_LEVELS],
            next_level: 0,
        }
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
    /// Adds the next sample at distance `t` (callers stop once [`Accumulator::terminated`]).
    #[inline]
    pub fn add(&mut self, sigma: T, rgb: &[T; 3], t: T, dt: T, medium: &Medium<T>) {
        let alpha = T::one() - (-sigma * dt).exp();
        let w = alpha * self.trans;
        let (att, bs) = medium.transmittances(t);
        for k in 0..3 {
            self.rgb[k] = self.rgb[k] + w * att[k] * rgb[k];
            self.backscattered[k] = self.backscattered[k] + w * bs[k];
        }
        self.depth = self.depth + w * t;
        let before = self.trans;
        self.trans = self.trans * (T::one() - alpha);
        self.used += 1;
        while self.next_level < SURFACE_LEVELS
            && T::one() - self.trans >= T::c(SURFACE_LEVEL_STEP * (self.next_level + 1) as f64)
        {
            // before·e^(−σ·x) = 1 − level within the step
            let left = T::one() - T::c(SURFACE_LEVEL_STEP * (self.next_level + 1) as f64);
            let x = if sigma > T::zero() { ((before / left).ln() / sigma).max(T::zero()).min(dt) } else { T::zero() };
            self.levels[self.next_level] = t - T::c(0.5) * dt + x;
            self.next_level += 1;
        }
    }
    /// The ray's result with the medium color `water` (zero for the water-free scene).
    pub fn finish(&self, water: &[T; 3], far: T) -> Composited<T> {
        let mut c = self.rgb;
        for k in 0..3 {
            c[k] = c[k] + water[k] * (T::one() - self.backscattered[k]);
        }
        Composited {
            rgb: c,
            depth: self.depth + self.trans * far,
            transmittance: self.trans,
            used: self.used,
            levels: self.levels,
        }
    }
}

/// Forward compositing of one ray's samples (`sigma`, `rgb`, distance `t`, step `dt`).
#[allow(clippy::too_many_arguments)]
pub fn forward<T: Real>(
    sigma: &[T],
    rgb: &[[T; 3]],
    t: &[T],
    dt: &[T],
    medium: &Medium<T>,
    water: &[T; 3],
    far: T,
    min_transmittance: T,
) -> Composited<T> {
    let mut acc = Accumulator::default();
    for i in 0..sigma.len() {
        if acc.terminated(min_transmittance) {
            break;
        }
        acc.add(sigma[i], &rgb[i], t[i], dt[i], medium);
    }
    acc.finish(water, far)
}

/// Gradients of a ray's loss with respect to the medium and its color.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MediumGrad<T> {
    /// Of the medium color.
    pub water: [T; 3],
    /// Of β_a.
    pub attenuation: [T; 3],
    /// Of β_b.
    pub backscatter: [T; 3],
}

/// Backward of [`forward`]: given the gradients of the loss with respect to the ray's color and
/// depth, writes `d_sigma` and `d_rgb` for every sample (zero after early termination) and
/// returns the gradients of the medium and its color.
///
/// With `e_i = exp(−β_a·s_i)·c_i − c_med·exp(−β_b·s_i)`, `C = c_med + Σ_i w_i·e_i`: plain
/// compositing of the colors `e_i` on a black background.
#[allow(clippy::too_many_arguments)]
pub fn backward<T: Real>(
    sigma: &[T],
    rgb: &[[T; 3]],
    t: &[T],
    dt: &[T],
    medium: &Medium<T>,
    water: &[T; 3],
    out: &Composited<T>,
    d_color: &[T; 3],
    d_depth: T,
    d_sigma: &mut [T],
    d_rgb: &mut [[T; 3]],
) -> MediumGrad<T> {
    let mut trans = T::one();
    let mut e_part = [T::zero(); 3];
    let e_total: [T; 3] = std::array::from_fn(|k| out.rgb[k] - water[k]);
    let mut d_part = T::zero();
    let mut grad = MediumGrad { water: [T::zero(); 3], attenuation: [T::zero(); 3], backscatter: [T::zero(); 3] };
    let mut backscattered = [T::zero(); 3];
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
        let (atts, bss) = medium.transmittances(t[i]);
        for k in 0..3 {
            let (att, bs) = (atts[k], bss[k]);
            let e = att * rgb[i][k] - water[k] * bs;
            e_part[k] = e_part[k] + w * e;
            backscattered[k] = backscattered[k] + w * bs;
            d_rgb[i][k] = w * att * d_color[k];
            ds = ds + d_color[k] * (t_next * e - (e_total[k] - e_part[k]));
            grad.attenuation[k] = grad.attenuation[k] - d_color[k] * w * t[i] * att * rgb[i][k];
            grad.backscatter[k] = grad.backscatter[k] + d_color[k] * w * t[i] * water[k] * bs;
        }
        d_part = d_part + w * t[i];
        ds = ds + d_depth * (t_next * t[i] - (out.depth - d_part));
        d_sigma[i] = dt[i] * ds;
        trans = t_next;
    }
    for k in 0..3 {
        grad.water[k] = d_color[k] * (T::one() - backscattered[k]);
    }
    grad
}

/// Scale of the transmittance loss's two modes (SeaThru-NeRF's 0.1).
pub const TRANSMITTANCE_LOSS_SCALE: f64 = 0.1;

/// SeaThru-NeRF's accuracy loss on the object transmittance, which keeps the water out of the
/// object field (a fog would explain backscatter too): each sample's transmittance `T_i` is
/// pushed to 0 or 1, `ℓ(T) = −ln(exp(−T/s) + exp(−(1 − T)/s))`, s = 0.1. Adds `weight · Σ_i
/// ℓ(T_i)` over the `used` samples to the loss: returns that term and adds its gradient to
/// `d_sigma` (`T_i = exp(−Σ_{j<i} σ_j·δ_j)`, so `∂T_i/∂σ_j = −δ_j·T_i` for j < i).
pub fn transmittance_loss<T: Real>(sigma: &[T], dt: &[T], used: usize, weight: T, d_sigma: &mut [T]) -> T {
    let used = used.min(sigma.len()).min(dt.len()).min(d_sigma.len());
    let s = T::c(TRANSMITTANCE_LOSS_SCALE);
    // first pass: the loss and Σ_i ℓ'(T_i)·T_i
    let (mut loss, mut total) = (T::zero(), T::zero());
    let mut trans = T::one();
    for i in 0..used {
        let (l, g) = transmittance_term(trans, s);
        loss = loss + l;
        total = total + g * trans;
        trans = trans * (-sigma[i] * dt[i]).exp();
    }
    // second pass: σ_j moves every T_i with i > j
    let mut trans = T::one();
    let mut through = T::zero();
    for j in 0..used {
        let (_, g) = transmittance_term(trans, s);
        through = through + g * trans;
        d_sigma[j] = d_sigma[j] - weight * dt[j] * (total - through);
        trans = trans * (-sigma[j] * dt[j]).exp();
    }
    weight * loss
}

/// Opacity below which [`distortion_loss`] stops being normalized by it (`ε` of `W² + ε²`), so
/// that a ray through open water, with nearly no object weight, costs nearly nothing.
pub const DISTORTION_OPACITY_FLOOR: f64 = 0.1;

/// mip-NeRF 360's distortion loss on the object weights of one ray's first `used` samples,
/// normalized by the ray's object opacity `W = Σ_i w_i`:
/// `L = (Σ_i Σ_j w_i·w_j·|m_i − m_j| + ⅓·Σ_i w_i²·δ_i) / (W² + ε²)`, `m_i = s_i + δ_i/2` the
/// middle of sample i's interval (metres), ε = [`DISTORTION_OPACITY_FLOOR`]. It is the spread of
/// the ray's weights along it: small when they gather in a short stretch, large when they spread,
/// as a half-transparent layer's do. Unnormalized (mip-NeRF 360's form, where every ray ends
/// opaque) it is also lowered by thinning every weight, which here lets the water through
/// instead: measured, it thinned the field and tripled the samples per ray (docs/nerf.md). The
/// medium is not in it: the water's share of a ray is integrated analytically. Adds
/// `weight · L` to the loss: returns that term and adds its gradient to `d_sigma`.
///
/// With `P` the double sum's numerator, `g_k = ∂P/∂w_k = 2·Σ_j w_j·|m_k − m_j| + ⅔·w_k·δ_k`,
/// `D = W² + ε²` and `h_k = ∂L/∂w_k = g_k/D − 2·W·P/D²`; through `∂w_i/∂σ_k` (`δ_k·T_(k+1)` for
/// i = k, `−δ_k·w_i` for i > k): `∂L/∂σ_k = δ_k·(h_k·T_(k+1) − Σ_(i>k) h_i·w_i)`. Three passes
/// over the samples and no scratch memory (the GPU kernel follows the same passes).
pub fn distortion_loss<T: Real>(sigma: &[T], t: &[T], dt: &[T], used: usize, weight: T, d_sigma: &mut [T]) -> T {
    let used = used.min(sigma.len()).min(t.len()).min(dt.len()).min(d_sigma.len());
    let third = T::c(1.0 / 3.0);
    // first pass: Σ w and Σ w·m over the ray
    let (mut w_total, mut wm_total) = (T::zero(), T::zero());
    let mut trans = T::one();
    for i in 0..used {
        let next = trans * (-sigma[i] * dt[i]).exp();
        let w = trans - next;
        w_total = w_total + w;
        wm_total = wm_total + w * (t[i] + T::c(0.5) * dt[i]);
        trans = next;
    }
    // ∂L/∂w_k from the sums before and after k
    let slope = |w: T, m: T, d: T, w_before: T, wm_before: T| {
        let (w_after, wm_after) = (w_total - w_before - w, wm_total - wm_before - w * m);
        let spread = m * w_before - wm_before + wm_after - m * w_after;
        (spread, T::c(2.0) * spread + T::c(2.0) * third * w * d)
    };
    // second pass: the loss and Σ g_i·w_i
    let (mut loss, mut gw_total) = (T::zero(), T::zero());
    let (mut w_before, mut wm_before) = (T::zero(), T::zero());
    let mut trans = T::one();
    for i in 0..used {
        let next = trans * (-sigma[i] * dt[i]).exp();
        let (w, m) = (trans - next, t[i] + T::c(0.5) * dt[i]);
        let (spread, g) = slope(w, m, dt[i], w_before, wm_before);
        loss = loss + w * spread + third * w * w * dt[i];
        gw_total = gw_total + g * w;
        w_before = w_before + w;
        wm_before = wm_before + w * m;
        trans = next;
    }
    // normalized by the opacity: h_k = g_k/D − c
    let floor = T::c(DISTORTION_OPACITY_FLOOR);
    let norm = w_total * w_total + floor * floor;
    let c = T::c(2.0) * w_total * loss / (norm * norm);
    let hw_total = gw_total / norm - c * w_total;
    // third pass: the gradient
    let (mut w_before, mut wm_before, mut hw_through) = (T::zero(), T::zero(), T::zero());
    let mut trans = T::one();
    for k in 0..used {
        let next = trans * (-sigma[k] * dt[k]).exp();
        let (w, m) = (trans - next, t[k] + T::c(0.5) * dt[k]);
        let (_, g) = slope(w, m, dt[k], w_before, wm_before);
        let h = g / norm - c;
        hw_through = hw_through + h * w;
        d_sigma[k] = d_sigma[k] + weight * dt[k] * (h * next - (hw_total - hw_through));
        w_before = w_before + w;
        wm_before = wm_before + w * m;
        trans = next;
    }
    weight * loss / norm
}

/// ℓ(T) and ℓ'(T) of [`transmittance_loss`].
#[inline]
fn transmittance_term<T: Real>(t: T, s: T) -> (T, T) {
    let a = (-t / s).exp();
    let b = (-(T::one() - t) / s).exp();
    let p = a + b;
    (-p.ln(), (a - b) / (s * p))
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

    /// A half-transparent layer keeps its own distance and color, with fog in front of it or
    /// density trailing behind; a ray through (nearly) clear water has no surface.
    #[test]
    fn surface_depth_ignores_the_transmittance_left() {
        let (far, none, bg) = (20.0f64, Medium::clear(), [0.0f64; 3]);
        // a layer at 2.0–2.1 m of optical depth ln 2 in all: half the light passes
        let t = [2.0, 2.05];
        let dt = [0.05, 0.05];
        let sigma = [2f64.ln() / 0.1; 2];
        let layer = forward(&sigma, &[[0.5; 3]; 2], &t, &dt, &none, &bg, far, 1e-4);
        assert!((layer.transmittance - 0.5).abs() < 1e-12);
        assert!(layer.depth > 10.0, "the expected depth counts the rest at far: {}", layer.depth);
        // the layer spans 1.975–2.075 m (each sample its step about it); its opacity reaches
        // half of its 0.5 where e^(−σ·x) = 0.75
        let median = 1.975 + (4.0f64 / 3.0).ln() / sigma[0];
        assert!((layer.surface_depth(far) - median).abs() < 1e-9, "{}", layer.surface_depth(far));
        // below MIN_SURFACE_OPACITY: nothing, exactly `far`
        let faint = [0.5 * MIN_SURFACE_OPACITY / 0.1; 2];
        let thin = forward(&faint, &[[0.5; 3]; 2], &t, &dt, &none, &bg, far, 1e-4);
        assert!(1.0 - thin.transmittance < MIN_SURFACE_OPACITY);
        assert_eq!(thin.surface_depth(far), far);
        let clear = forward(&[0.0; 2], &[[0.5; 3]; 2], &t, &dt, &none, &bg, far, 1e-4);
        assert_eq!(clear.surface_depth(far), far);
        // a faint layer (opacity 1 − e^(−0.15) ≈ 0.14): its median, between the noted opacities
        let weak = forward(&[1.5; 2], &[[0.5; 3]; 2], &t, &dt, &none, &bg, far, 1e-4);
        let half = 0.5 * (1.0 - weak.transmittance);
        let median = 1.975 + (1.0 / (1.0 - half)).ln() / 1.5;
        assert!((weak.surface_depth(far) - median).abs() < 1e-3, "{} against {median}", weak.surface_depth(far));
        // it never reaches the front's 0.25: its front depth is its median; none without a surface
        assert_eq!(weak.front_depth(far), weak.surface_depth(far));
        assert_eq!(thin.front_depth(far), far);
        // fog of 0.13 per metre from 0.2 m (opacity 0.3 by 3 m), then an opaque layer at 3 m:
        // the layer, where an opacity of 0.25 is reached in the fog, 0.6 m in front of it
        let ts: Vec<f64> = (0..58).map(|i| 0.2 + 0.05 * i as f64).collect();
        let mut fog = vec![0.13; 58];
        fog[56] = 30.0;
        fog[57] = 30.0;
        let fogged = forward(&fog, &vec![[0.5; 3]; 58], &ts, &[0.05; 58], &none, &bg, far, 1e-4);
        let d = fogged.surface_depth(far);
        assert!((2.975..3.025).contains(&d), "{d}");
        assert!(fogged.levels[9] < 2.5, "opacity 0.25 in the fog: {:?}", fogged.levels);
        // the front depth stops where the fog reached 0.25: 0.2 m + ln(4/3)/0.13 ≈ 2.41 m
        let front = fogged.front_depth(far);
        assert!((front - (0.175 + (4.0f64 / 3.0).ln() / 0.13)).abs() < 1e-6, "{front}");
        assert_eq!(fogged.depth_of(SurfaceDepth::Front, far), front);
        assert_eq!(fogged.depth_of(SurfaceDepth::Median, far), d);
        // a front surface with density trailing 3 m behind it: the front, where the weighted
        // mean would lie metres behind
        let ts: Vec<f64> = (0..61).map(|i| 2.0 + 0.05 * i as f64).collect();
        let mut trail = vec![0.3; 61];
        trail[0] = 10.0; // opacity 1 − e^(−0.5) ≈ 0.39 at 2.0 m
        let trailing = forward(&trail, &vec![[0.5; 3]; 61], &ts, &[0.05; 61], &none, &bg, far, 1e-4);
        let d = trailing.surface_depth(far);
        assert!((1.975..2.025).contains(&d), "{d}");
        let mean = (trailing.depth - trailing.transmittance * far) / (1.0 - trailing.transmittance);
        assert!(mean > 2.5, "the weighted mean {mean} is pulled behind the front");
        // an opaque hit: the front of its first step
        let hit = forward(&[1e4; 2], &[[0.5; 3]; 2], &t, &dt, &none, &bg, far, 1e-4);
        assert!((hit.surface_depth(far) - 1.975).abs() < 1e-3, "{}", hit.surface_depth(far));
        // the water-free color: the layer's own color, not half of it; black without a surface
        let c = [0.8, 0.4, 0.2];
        let layer = forward(&sigma, &[c; 2], &t, &dt, &none, &bg, far, 1e-4);
        assert!((layer.rgb[0] - 0.4).abs() < 1e-12, "composited {:?}", layer.rgb);
        let seen = layer.surface_color();
        assert!(seen.iter().zip(&c).all(|(a, b)| (a - b).abs() < 1e-12), "{seen:?}");
        let thin = forward(&faint, &[c; 2], &t, &dt, &none, &bg, far, 1e-4);
        assert_eq!(thin.surface_color(), [0.0; 3]);
    }

    #[test]
    fn opaque_ray_shows_its_surface_and_clear_ray_the_water() {
        let (t, dt): (Vec<f64>, Vec<f64>) = (vec![1.0, 1.1], vec![0.1, 0.1]);
        let bg = [0.0f64, 0.3, 0.4];
        let none = Medium::clear();
        let hit = forward(&[1e4, 1e4], &[[1.0, 0.0, 0.0]; 2], &t, &dt, &none, &bg, 20.0, 1e-4);
        assert!((hit.rgb[0] - 1.0).abs() < 1e-9 && (hit.depth - 1.0).abs() < 1e-9 && hit.used == 1);
        let clear = forward(&[0.0, 0.0], &[[1.0, 0.0, 0.0]; 2], &t, &dt, &none, &bg, 20.0, 1e-4);
        assert_eq!(clear.rgb, bg);
        assert!((clear.depth - 20.0).abs() < 1e-12);
    }

    /// An opaque surface at distance r through water shows SeaThru's image formation
    /// `J·exp(−β_a·r) + B∞·(1 − exp(−β_b·r))`, the formation of the synthetic dives.
    #[test]
    fn opaque_surface_through_water_follows_the_image_formation() {
        let medium = Medium { attenuation: [0.45, 0.11, 0.09], backscatter: [0.4, 0.18, 0.15] };
        let (j, b_inf, r) = ([0.8f64, 0.6, 0.3], [0.07, 0.3, 0.38], 2.5);
        let out = forward(&[1e6], &[j], &[r], &[0.1], &medium, &b_inf, 20.0, 1e-4);
        for c in 0..3 {
            let want =
                j[c] * (-medium.attenuation[c] * r).exp() + b_inf[c] * (1.0 - (-medium.backscatter[c] * r).exp());
            assert!((out.rgb[c] - want).abs() < 1e-9, "{c}: {} vs {want}", out.rgb[c]);
        }
        // only water: the veiling light
        let water = forward(&[0.0], &[j], &[r], &[0.1], &medium, &b_inf, 20.0, 1e-4);
        assert!(water.rgb.iter().zip(&b_inf).all(|(a, b)| (a - b).abs() < 1e-12));
    }

    #[test]
    fn backward_matches_finite_differences() {
        let (sigma, rgb, t, dt) = ray();
        let bg = [0.2, 0.4, 0.6];
        for medium in [Medium::clear(), Medium { attenuation: [0.5, 0.2, 0.1], backscatter: [0.3, 0.25, 0.05] }] {
            let (dc, dd) = ([0.7, -1.1, 0.4], 0.3);
            let loss = |s: &[f64], c: &[[f64; 3]], b: &[f64; 3], m: &Medium<f64>| {
                let o = forward(s, c, &t, &dt, m, b, 20.0, 0.0);
                o.rgb.iter().zip(&dc).map(|(a, b)| a * b).sum::<f64>() + dd * o.depth
            };
            let out = forward(&sigma, &rgb, &t, &dt, &medium, &bg, 20.0, 0.0);
            let mut ds = vec![0.0; 7];
            let mut drgb = vec![[0.0; 3]; 7];
            let g = backward(&sigma, &rgb, &t, &dt, &medium, &bg, &out, &dc, dd, &mut ds, &mut drgb);
            let h = 1e-6;
            let close = |fd: f64, an: f64, what: &str| assert!((fd - an).abs() < 1e-7, "{what}: fd {fd} vs {an}");
            for i in 0..7 {
                let (mut up, mut dn) = (sigma.clone(), sigma.clone());
                up[i] += h;
                dn[i] -= h;
                close((loss(&up, &rgb, &bg, &medium) - loss(&dn, &rgb, &bg, &medium)) / (2.0 * h), ds[i], "sigma");
                for k in 0..3 {
                    let (mut up, mut dn) = (rgb.clone(), rgb.clone());
                    up[i][k] += h;
                    dn[i][k] -= h;
                    let fd = (loss(&sigma, &up, &bg, &medium) - loss(&sigma, &dn, &bg, &medium)) / (2.0 * h);
                    close(fd, drgb[i][k], "rgb");
                }
            }
            for k in 0..3 {
                let (mut up, mut dn) = (bg, bg);
                up[k] += h;
                dn[k] -= h;
                close(
                    (loss(&sigma, &rgb, &up, &medium) - loss(&sigma, &rgb, &dn, &medium)) / (2.0 * h),
                    g.water[k],
                    "water",
                );
                let (mut up, mut dn) = (medium, medium);
                up.attenuation[k] += h;
                dn.attenuation[k] -= h;
                close(
                    (loss(&sigma, &rgb, &bg, &up) - loss(&sigma, &rgb, &bg, &dn)) / (2.0 * h),
                    g.attenuation[k],
                    "attenuation",
                );
                let (mut up, mut dn) = (medium, medium);
                up.backscatter[k] += h;
                dn.backscatter[k] -= h;
                close(
                    (loss(&sigma, &rgb, &bg, &up) - loss(&sigma, &rgb, &bg, &dn)) / (2.0 * h),
                    g.backscatter[k],
                    "backscatter",
                );
            }
        }
    }

    #[test]
    fn early_termination_cuts_forward_and_backward_alike() {
        let (sigma, rgb, t, dt) = ray();
        let m = Medium::clear();
        let out = forward(&sigma, &rgb, &t, &dt, &m, &[0.0; 3], 20.0, 0.5);
        assert!(out.used < sigma.len() && out.used > 0);
        let mut ds = vec![1.0; 7];
        let mut drgb = vec![[1.0; 3]; 7];
        backward(&sigma, &rgb, &t, &dt, &m, &[0.0; 3], &out, &[1.0; 3], 0.0, &mut ds, &mut drgb);
        assert!(ds[out.used..].iter().all(|&v| v == 0.0));
    }

    /// `grad` is `loss`'s gradient at `sigma` within 1e-7 of central differences.
    fn assert_sigma_gradient(loss: impl Fn(&[f64]) -> f64, sigma: &[f64], grad: &[f64]) {
        let h = 1e-6;
        for i in 0..sigma.len() {
            let (mut up, mut dn) = (sigma.to_vec(), sigma.to_vec());
            up[i] += h;
            dn[i] -= h;
            let fd = (loss(&up) - loss(&dn)) / (2.0 * h);
            assert!((fd - grad[i]).abs() < 1e-7, "sigma {i}: fd {fd} vs {}", grad[i]);
        }
    }

    #[test]
    fn transmittance_loss_gradient_matches_finite_differences() {
        let (sigma, _, _, dt) = ray();
        let loss = |s: &[f64]| transmittance_loss(s, &dt, 6, 0.7, &mut [0.0; 7]);
        let mut ds = vec![0.0; 7];
        transmittance_loss(&sigma, &dt, 6, 0.7, &mut ds);
        assert_sigma_gradient(loss, &sigma, &ds);
        // samples after `used` are untouched, and a hard surface costs less than a fog
        assert_eq!(ds[6], 0.0);
        let fog = transmittance_loss(&[0.5; 8], &[0.25; 8], 8, 1.0, &mut [0.0; 8]);
        let surface =
            transmittance_loss(&[0.0, 0.0, 0.0, 0.0, 500.0, 0.0, 0.0, 0.0], &[0.25; 8], 8, 1.0, &mut [0.0; 8]);
        assert!(surface < fog, "surface {surface} vs fog {fog}");
    }

    #[test]
    fn distortion_loss_gradient_matches_finite_differences() {
        let (sigma, _, t, dt) = ray();
        // the double sum written out
        let direct = |s: &[f64]| {
            let mut trans = 1.0;
            let w: Vec<f64> = (0..6)
                .map(|i| {
                    let next = trans * (-s[i] * dt[i]).exp();
                    let w = trans - next;
                    trans = next;
                    w
                })
                .collect();
            let m: Vec<f64> = (0..6).map(|i| t[i] + 0.5 * dt[i]).collect();
            let pairs: f64 =
                (0..6).flat_map(|i| (0..6).map(move |j| (i, j))).map(|(i, j)| w[i] * w[j] * (m[i] - m[j]).abs()).sum();
            let opacity: f64 = w.iter().sum();
            let norm = opacity * opacity + DISTORTION_OPACITY_FLOOR * DISTORTION_OPACITY_FLOOR;
            0.7 * (pairs + (0..6).map(|i| w[i] * w[i] * dt[i]).sum::<f64>() / 3.0) / norm
        };
        let mut ds = vec![0.0; 7];
        let l = distortion_loss(&sigma, &t, &dt, 6, 0.7, &mut ds);
        assert!((l - direct(&sigma)).abs() < 1e-12, "{l} vs {}", direct(&sigma));
        assert_sigma_gradient(direct, &sigma, &ds);
        assert_eq!(ds[6], 0.0);
        // the same opacity gathered in one sample costs less than spread over eight
        let (ts, steps): (Vec<f64>, Vec<f64>) = ((0..8).map(|i| 1.0 + 0.25 * i as f64).collect(), vec![0.25; 8]);
        let spread = distortion_loss(&[0.5; 8], &ts, &steps, 8, 1.0, &mut [0.0; 8]);
        let gathered = distortion_loss(&[0.0, 0.0, 0.0, 0.0, 16.0, 0.0, 0.0, 0.0], &ts, &steps, 8, 1.0, &mut [0.0; 8]);
        assert!(gathered < 0.5 * spread, "gathered {gathered} vs spread {spread}");
        // thinning every weight alike barely lowers it (the unnormalized sum would fall with the
        // square of the opacity), and a ray through open water costs next to nothing
        let thin = distortion_loss(&[0.05; 8], &ts, &steps, 8, 1.0, &mut [0.0; 8]);
        assert!(thin > 0.5 * spread, "thin {thin} vs spread {spread}");
        let water = distortion_loss(&[0.001; 8], &ts, &steps, 8, 1.0, &mut [0.0; 8]);
        assert!(water < 0.01 * spread, "open water {water} vs spread {spread}");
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
