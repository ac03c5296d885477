//! The water, fitted from many views of the same surface points: SeaThru's image formation
//! `I = g_f·(J_p·e^{−β_d·r} + B∞·(1 − e^{−β_b·r}))` per channel, with one water-free color `J_p`
//! per surface point for all the views that see it, one exposure gain `g_f` per view and one
//! water (`β_d`, `β_b`, `B∞` per channel) for the whole dive.
//!
//! Why not the NeRF's own medium: the NeRF's object and water colors depend on the view
//! direction, and with a camera that keeps its pitch the direction of a pixel goes with its
//! range, so those colors can absorb any function of range and the water is barely identified
//! (on the bundled dive the NeRF's red backscatter came out 0.08–0.09 per metre against the true
//! 0.40). Here a point's color is the same from every view, which leaves the water as the only
//! explanation of how a point's color changes with its range.
//!
//! How:
//! 1. Surface points: `points_per_view` pixels of every `seed_every`-th view, lifted to 3-D by
//!    that view's depth and projected into every view; an observation counts where the view's
//!    own depth agrees (within `depth_tolerance`, so occluded points are left out). Points seen by
//!    at least `min_views` views are kept.
//! 2. Gains: two observations of a point at the same range (within `pair_range_tolerance`) see
//!    the same water, so the ratio of their brightness is the ratio of the two views' gains,
//!    whatever the water. The log gains are the least-squares solution of all such pairs (a weak
//!    prior at 1 keeps views without pairs at 1), normalised to a geometric mean of 1. Fitting the
//!    gains together with the water instead trades them off against the attenuation
//!    (docs/medium.md).
//! 3. Water: per channel, the three parameters that minimise the squared residuals with each
//!    point's `J_p` solved in closed form (variable projection), by Levenberg–Marquardt from two
//!    starts, within bounds (`β` in [0, 5] per metre, `B∞` in [0, 1.5]); then again with a weak
//!    prior `β_b = β_d` ([`WaterFitOptions::backscatter_prior`]) that chooses along the
//!    direction the data leave nearly free.

use nalgebra::{Isometry3, Matrix3, Point3, Vector3};

use crate::WaterError;
pub use holdout::{HeldOutPrediction, summary as held_out_summary};
use holdout::{seen_in, through};
use uw_nerf::Intrinsics;
use uw_nerf::composite::Medium;

/// Smallest and largest `β_d`, `β_b` the fit gives (per metre).
pub const BETA_RANGE: (f64, f64) = (0.0, 5.0);

/// Most views one fit takes (the gains' normal equations are dense in the views).
pub const MAX_VIEWS: usize = 1000;

/// Largest veiling light `B∞` the fit gives.
pub const MAX_VEILING_LIGHT: f64 = 1.5;

/// Default fewest [`WaterFit::depth_agreement`] a fit needs to be used, a floor for depth that
/// hardly holds between views at all. Above it the held-out prediction
/// ([`WaterFit::held_out`]) decides: fits at 17–46 % agreement, which the earlier 0.42 refused,
/// restored better than the NeRF's own water (docs/medium.md, "Held-out prediction").
pub const DEFAULT_MIN_DEPTH_AGREEMENT: f32 = 0.15;

/// The z-depth of a render (along the optical axis, metres) at any resolution, read at the
/// pixels of a frame of another size by bilinear interpolation (the nearest tap beside pixels
/// without a surface, so that a surface is never blended with the visibility limit).
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Row-major z-depths; `far` or more, or not finite: no surface.
    pub z: Vec<f32>,
}

impl DepthImage {
    /// The depth of a render.
    pub fn of(rendered: &uw_nerf::Rendered) -> Self {
        DepthImage { width: rendered.width, height: rendered.height, z: rendered.depth.clone() }
    }

    /// Checks that the size and the values' count agree and are not empty.
    pub fn validate(&self) -> Result<(), String> {
        if self.width == 0 || self.height == 0 || self.z.len() != self.width as usize * self.height as usize {
            return Err(format!("depth of {} values is not {}x{}", self.z.len(), self.width, self.height));
        }
        Ok(())
    }

    /// The depth at pixel `(u, v)` of a `w`×`h` frame; `None` where there is no surface within
    /// `far`. The image must have passed [`DepthImage::validate`].
    pub fn at(&self, u: usize, v: usize, w: usize, h: usize, far: f32) -> Option<f32> {
        let (dw, dh) = (self.width as usize, self.height as usize);
        // the depth image's pixel centres, in its own pixel units
        let fy = (((v as f32 + 0.5) * dh as f32 / h as f32) - 0.5).clamp(0.0, (dh - 1) as f32);
        let (y0, ty) = (fy as usize, fy.fract());
        let y1 = (y0 + 1).min(dh - 1);
        let fx = (((u as f32 + 0.5) * dw as f32 / w as f32) - 0.5).clamp(0.0, (dw - 1) as f32);
        let (x0, tx) = (fx as usize, fx.fract());
        let x1 = (x0 + 1).min(dw - 1);
        let d = |x: usize, y: usize| self.z.get(y * dw + x).copied().unwrap_or(f32::NAN);
        let taps = [d(x0, y0), d(x1, y0), d(x0, y1), d(x1, y1)];
        let surface = |z: f32| z.is_finite() && z > 0.0 && z < far;
        let z = if taps.iter().all(|&z| surface(z)) {
            let top = taps[0] + tx * (taps[1] - taps[0]);
            let bottom = taps[2] + tx * (taps[3] - taps[2]);
            top + ty * (bottom - top)
        } else {
            taps[(tx >= 0.5) as usize + 2 * (ty >= 0.5) as usize]
        };
        surface(z).then_some(z)
    }
}

/// One frame of the fit: what the camera saw, the depth at its pose, and the pose.
#[derive(Debug, Clone, Copy)]
pub struct FitView<'a> {
    /// RGB8, row-major, the intrinsics' size.
    pub rgb: &'a [u8],
    /// Depth at the pose (e.g. the NeRF's surface depth).
    pub depth: &'a DepthImage,
    /// Camera to world (odom), optical axes (x right, y down, z forward).
    pub pose: Isometry3<f64>,
}

/// Settings of [`fit_water`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WaterFitOptions {
    /// Surface points drawn from each seeding view. Default 150.
    pub points_per_view: usize,
    /// Every this many views seeds points. Default 5.
    pub seed_every: usize,
    /// Views that must see a point for it to count. Default 4.
    pub min_views: usize,
    /// Relative disagreement of a view's own depth with a point's depth in it beyond which the
    /// point counts as hidden there. Default 0.03.
    pub depth_tolerance: f64,
    /// Relative difference of ranges within which two observations of a point count as seeing
    /// the same water (for the gains). Default 0.02.
    pub pair_range_tolerance: f64,
    /// Fewest points the fit accepts. Default 50.
    pub min_points: usize,
    /// Weight of a prior that backscatter and attenuation have the same coefficient
    /// (`β_b = β_d`, the classic haze model's assumption), as a fraction of the data's cost per
    /// unit of `(ln β_b − ln β_d)²`. Over the ranges of a survey at one altitude the data barely
    /// tell `β_b` from `B∞` and `J` (adding `c·e^{−β_d·r}` to the backscatter and taking `c` off
    /// every color changes little), so something must choose: the prior only decides along
    /// what the data leave free. 0 turns it off. Default 0.01.
    pub backscatter_prior: f64,
}

impl Default for WaterFitOptions {
    fn default() -> Self {
        WaterFitOptions {
            points_per_view: 150,
            seed_every: 5,
            min_views: 4,
            depth_tolerance: 0.03,
            pair_range_tolerance: 0.02,
            min_points: 50,
            backscatter_prior: 0.01,
        }
    }
}

impl WaterFitOptions {
    /// Checks the ranges; the error names the option.
    pub fn validate(&self) -> Result<(), String> {
        if self.points_per_view == 0 || self.points_per_view > 100_000 {
            return Err(format!("points per view {} outside [1, 100000]", self.points_per_view));
        }
        if self.seed_every == 0 {
            return Err("seed_every must be at least 1".into());
        }
        if self.min_views < 2 {
            return Err(format!("min_views {} below 2: a point seen once says nothing of the water", self.min_views));
        }
        if !(self.depth_tolerance > 0.0 && self.depth_tolerance < 1.0) {
            return Err(format!("depth tolerance {} outside (0, 1)", self.depth_tolerance));
        }
        if !(self.pair_range_tolerance > 0.0 && self.pair_range_tolerance < 1.0) {
            return Err(format!("pair range tolerance {} outside (0, 1)", self.pair_range_tolerance));
        }
        if !(0.0..=100.0).contains(&self.backscatter_prior) {
            return Err(format!("backscatter prior {} outside [0, 100]", self.backscatter_prior));
        }
        if self.min_points == 0 {
            return Err("min_points must be at least 1".into());
        }
        Ok(())
    }
}

/// A surface point of the fit and its water-free color.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitPoint {
    /// Position in the world (odom), metres.
    pub position: Point3<f64>,
    /// Water-free color `J_p` (in the units of the normalised gains).
    pub color: [f32; 3],
}

/// The fitted water.
#[derive(Debug, Clone, PartialEq)]
pub struct WaterFit {
    /// `β_d` (attenuation) and `β_b` (backscatter) per channel, per metre.
    pub medium: Medium<f32>,
    /// Veiling light `B∞` per channel.
    pub water: [f32; 3],
    /// Exposure gain of each view, in the order given (geometric mean 1).
    pub gains: Vec<f32>,
    /// Views whose gain came from pairs (the others got 1).
    pub views_with_pairs: usize,
    /// The surface points, with their fitted colors.
    pub points: Vec<FitPoint>,
    /// Observations of the points.
    pub observations: usize,
    /// Equal-range pairs behind the gains.
    pub pairs: usize,
    /// Root mean square residual per channel, in [0, 1] units.
    pub rms: [f32; 3],
    /// Share of the seeded surface points' projections into the other views (in frame, where
    /// that view sees a surface) at which that view's own depth agrees within
    /// [`WaterFitOptions::depth_tolerance`]: near 1 for a consistent depth (occlusions aside),
    /// low for the depth of a model still learning the scene.
    pub depth_agreement: f32,
    /// The 5th and 95th percentile of the observations' ranges, metres: where the fitted
    /// curves are measured rather than extrapolated.
    pub ranges_seen: [f32; 2],
    /// How well the water fitted to half the views predicts the other half (two-fold
    /// cross-validation); `None` with too few views or points to tell.
    pub held_out: Option<HeldOutPrediction>,
}

/// One channel of a fit, as reported: the fitted water and how sure the fit is of it.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ChannelFit {
    /// Attenuation `β_d`, per metre.
    pub attenuation: f32,
    /// Backscatter `β_b`, per metre.
    pub backscatter: f32,
    /// Veiling light `B∞`.
    pub veiling_light: f32,
    /// Root mean square residual, in [0, 1] units.
    pub rms: f32,
    /// The veiling light ended at its bound ([`MAX_VEILING_LIGHT`]): the ranges seen did not
    /// pin the backscatter's saturation down, and its curve holds only within
    /// [`WaterFit::ranges_seen`].
    pub veil_at_bound: bool,
}

impl WaterFit {
    /// A channel whose veiling light ended at its bound ([`MAX_VEILING_LIGHT`]): there the
    /// frames' ranges did not pin the water down (the backscatter curve went linear in range,
    /// `β_b → 0` with `B∞` as large as allowed), and the fit is not to be trusted.
    pub fn unbounded_channel(&self) -> Option<usize> {
        (0..3).find(|&c| self.veil_at_bound(c))
    }

    /// Whether channel `c`'s veiling light ended at its bound ([`MAX_VEILING_LIGHT`]).
    pub fn veil_at_bound(&self, c: usize) -> bool {
        self.water.get(c).is_some_and(|&b| f64::from(b) >= MAX_VEILING_LIGHT * (1.0 - 1e-4))
    }

    /// The fit per channel (R, G, B).
    pub fn channels(&self) -> [ChannelFit; 3] {
        std::array::from_fn(|c| ChannelFit {
            attenuation: self.medium.attenuation[c],
            backscatter: self.medium.backscatter[c],
            veiling_light: self.water[c],
            rms: self.rms[c],
            veil_at_bound: self.veil_at_bound(c),
        })
    }

    /// Whether the fit can be used: `Ok` when its water is finite, its depth agreed between
    /// views at least at `min_depth_agreement` of the points' projections, and it predicts the
    /// views left out of it better than the water it would replace ([`WaterFit::held_out`],
    /// when that could be told), else why not. A veiling light at its bound does not refuse the
    /// fit (its curve still explains the ranges seen, docs/medium.md); restoration trusts that
    /// channel only within [`WaterFit::ranges_seen`].
    pub fn trust(&self, min_depth_agreement: f32) -> Result<(), String> {
        let finite = self.medium.attenuation.iter().chain(&self.medium.backscatter).chain(&self.water);
        if !finite.clone().all(|v| v.is_finite()) {
            return Err("the fitted water is not finite".into());
        }
        if self.depth_agreement < min_depth_agreement {
            return Err(format!(
                "the depth agrees between views at {:.0}% of the points' projections, under the {:.0}% a fit needs \
                 (the model is still learning the scene, or its depth is wrong)",
                100.0 * self.depth_agreement,
                100.0 * min_depth_agreement
            ));
        }
        if let Some(h) = &self.held_out
            && h.beats_fallback() == Some(false)
        {
            return Err(format!(
                "fitted to half the views, it predicts the other half worse than the water it would replace \
                 (rms {:.4?} against {:.4?})",
                h.rms,
                h.fallback_rms.unwrap_or_default()
            ));
        }
        Ok(())
    }
}

/// One observation of a surface point.
#[derive(Debug, Clone, Copy)]
struct Observation {
    point: usize,
    view: usize,
    range: f64,
    rgb: [f64; 3],
}

/// A small deterministic generator for the seeding pixels (splitmix64).
struct SplitMix(u64);

impl SplitMix {
    fn below(&mut self, n: usize) -> usize {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) % n.max(1) as u64) as usize
    }
}

/// Pixels kept clear of the border when seeding and sampling.
const MARGIN: usize = 2;

/// The color of `rgb` (`w`×`h`) at the image point `(x, y)` (pixel corners at integers),
/// bilinear, in [0, 1]; the point must be at least one pixel inside.
fn sample(rgb: &[u8], w: usize, x: f64, y: f64) -> [f64; 3] {
    let (sx, sy) = (x - 0.5, y - 0.5);
    let (x0, y0) = (sx.floor() as usize, sy.floor() as usize);
    let (tx, ty) = (sx - sx.floor(), sy - sy.floor());
    let px = |xx: usize, yy: usize, c: usize| f64::from(rgb[(yy * w + xx) * 3 + c]) / 255.0;
    std::array::from_fn(|c| {
        let top = px(x0, y0, c) * (1.0 - tx) + px(x0 + 1, y0, c) * tx;
        let bottom = px(x0, y0 + 1, c) * (1.0 - tx) + px(x0 + 1, y0 + 1, c) * tx;
        top * (1.0 - ty) + bottom * ty
    })
}

/// Where a world point falls in a view: the image point, its z-depth and its range; `None`
/// outside the frame (with [`MARGIN`]) or behind the camera.
fn project(world_to_camera: &Isometry3<f64>, intrinsics: &Intrinsics, p: &Point3<f64>) -> Option<(f64, f64, f64, f64)> {
    let c = world_to_camera * p;
    if c.z < 1e-3 {
        return None;
    }
    let x = intrinsics.fx * c.x / c.z + intrinsics.cx;
    let y = intrinsics.fy * c.y / c.z + intrinsics.cy;
    let (w, h) = (f64::from(intrinsics.width), f64::from(intrinsics.height));
    let m = MARGIN as f64;
    (x > m && x < w - m && y > m && y < h - m).then(|| (x, y, c.z, c.coords.norm()))
}

/// What step 1 found.
struct Correspondences {
    points: Vec<Point3<f64>>,
    observations: Vec<Observation>,
    /// Projections of seeded points into other views that see a surface there, and those of
    /// them where the depths agree.
    projections: usize,
    agreeing: usize,
}

/// Finds the surface points and their observations (step 1).
fn correspondences(views: &[FitView], intrinsics: &Intrinsics, far: f32, options: &WaterFitOptions) -> Correspondences {
    let (w, h) = (intrinsics.width as usize, intrinsics.height as usize);
    let inverse: Vec<Isometry3<f64>> = views.iter().map(|v| v.pose.inverse()).collect();
    let (mut points, mut observations) = (Vec::new(), Vec::new());
    let (mut projections, mut agreeing) = (0usize, 0usize);
    for (s, seed) in views.iter().enumerate().step_by(options.seed_every) {
        let mut rng = SplitMix(s as u64);
        for _ in 0..options.points_per_view {
            let u = MARGIN + rng.below(w - 2 * MARGIN);
            let v = MARGIN + rng.below(h - 2 * MARGIN);
            let Some(z) = seed.depth.at(u, v, w, h, far) else { continue };
            let z = f64::from(z);
            let camera = Point3::new(
                (u as f64 + 0.5 - intrinsics.cx) / intrinsics.fx * z,
                (v as f64 + 0.5 - intrinsics.cy) / intrinsics.fy * z,
                z,
            );
            let world = seed.pose * camera;
            let start = observations.len();
            for (k, (view, to_camera)) in views.iter().zip(&inverse).enumerate() {
                let Some((x, y, zc, range)) = project(to_camera, intrinsics, &world) else { continue };
                let Some(own) = view.depth.at(x as usize, y as usize, w, h, far) else { continue };
                let agrees = (f64::from(own) - zc).abs() <= options.depth_tolerance * zc;
                if k != s {
                    projections += 1;
                    agreeing += usize::from(agrees);
                }
                if !agrees {
                    continue; // hidden behind something else in this view
                }
                observations.push(Observation { point: points.len(), view: k, range, rgb: sample(view.rgb, w, x, y) });
            }
            if observations.len() - start >= options.min_views {
                points.push(world);
            } else {
                observations.truncate(start);
            }
        }
    }
    Correspondences { points, observations, projections, agreeing }
}

/// The log gain of each view from the equal-range pairs (step 2), and how many pairs there were
/// and how many views they linked.
fn pair_gains(observations: &[Observation], n_views: usize, tolerance: f64) -> (Vec<f64>, usize, usize) {
    // normal equations of Σ (ln g_a − ln g_b − ln(S_a/S_b))² + prior·Σ (ln g)²
    let mut normal = nalgebra::DMatrix::<f64>::zeros(n_views, n_views);
    let mut rhs = nalgebra::DVector::<f64>::zeros(n_views);
    let mut pairs = 0usize;
    let mut order: Vec<usize> = Vec::new();
    let mut start = 0;
    while start < observations.len() {
        let point = observations[start].point;
        let end = start + observations[start..].iter().take_while(|o| o.point == point).count();
        order.clear();
        order.extend(start..end);
        order.sort_by(|&a, &b| observations[a].range.total_cmp(&observations[b].range));
        for (i, &a) in order.iter().enumerate() {
            let oa = &observations[a];
            let sa: f64 = oa.rgb.iter().sum();
            for &b in &order[i + 1..] {
                let ob = &observations[b];
                if ob.range > oa.range * (1.0 + tolerance) {
                    break;
                }
                let sb: f64 = ob.rgb.iter().sum();
                if oa.view == ob.view || sa < 0.02 || sb < 0.02 {
                    continue; // too dark for a ratio
                }
                let e = (sa / sb).ln();
                let (va, vb) = (oa.view, ob.view);
                normal[(va, va)] += 1.0;
                normal[(vb, vb)] += 1.0;
                normal[(va, vb)] -= 1.0;
                normal[(vb, va)] -= 1.0;
                rhs[va] += e;
                rhs[vb] -= e;
                pairs += 1;
            }
        }
        start = end;
    }
    let linked = (0..n_views).filter(|&k| normal[(k, k)] > 0.0).count();
    for k in 0..n_views {
        normal[(k, k)] += 1e-2;
    }
    let mut log_gains: Vec<f64> = match normal.cholesky() {
        Some(c) => c.solve(&rhs).iter().copied().collect(),
        None => vec![0.0; n_views],
    };
    if log_gains.iter().any(|g| !g.is_finite()) {
        log_gains = vec![0.0; n_views];
    }
    let mean = log_gains.iter().sum::<f64>() / n_views.max(1) as f64;
    log_gains.iter_mut().for_each(|g| *g -= mean);
    (log_gains, pairs, linked)
}

/// Parameters of one channel: `[β_d, β_b, B∞]` (linear, so that clear water, β = 0, is as near
/// as any other water).
type ChannelParams = [f64; 3];

fn clamp_params(p: ChannelParams) -> ChannelParams {
    let (lo, hi) = BETA_RANGE;
    [p[0].clamp(lo, hi), p[1].clamp(lo, hi), p[2].clamp(0.0, MAX_VEILING_LIGHT)]
}

/// One channel's observations, divided by their view's gain.
struct ChannelData<'a> {
    point: &'a [usize],
    range: &'a [f64],
    value: Vec<f64>,
    n_points: usize,
    /// Weight `w` of the prior's residual `w·(ln β_b − ln β_d)` (0: no prior).
    prior: f64,
}

/// Smallest β in the prior's logarithms (clear water has β = 0).
const PRIOR_BETA_FLOOR: f64 = 1e-4;

impl ChannelData<'_> {
    /// The residuals at `p` (into `residuals`), each point's color (into `colors`) and the cost.
    fn evaluate(&self, p: &ChannelParams, colors: &mut Vec<f64>, residuals: &mut Vec<f64>) -> f64 {
        let [bd, bb, veil] = *p;
        let mut num = vec![0.0; self.n_points];
        let mut den = vec![0.0; self.n_points];
        for ((&k, &r), &y) in self.point.iter().zip(self.range).zip(&self.value) {
            let a = (-bd * r).exp();
            num[k] += a * (y - veil * (1.0 - (-bb * r).exp()));
            den[k] += a * a;
        }
        colors.clear();
        colors.extend(num.iter().zip(&den).map(|(n, d)| if *d > 0.0 { n / d } else { 0.0 }));
        residuals.clear();
        let mut cost = 0.0;
        for ((&k, &r), &y) in self.point.iter().zip(self.range).zip(&self.value) {
            let e = y - veil * (1.0 - (-bb * r).exp()) - colors[k] * (-bd * r).exp();
            residuals.push(e);
            cost += e * e;
        }
        if self.prior > 0.0 {
            let e = self.prior * (bb.max(PRIOR_BETA_FLOOR).ln() - bd.max(PRIOR_BETA_FLOOR).ln());
            residuals.push(e);
            cost += e * e;
        }
        cost
    }

    /// Levenberg–Marquardt from `start`, within the bounds: the parameters and their cost.
    fn fit(&self, start: ChannelParams) -> (ChannelParams, f64) {
        let (mut colors, mut residuals) = (Vec::new(), Vec::new());
        let mut p = clamp_params(start);
        let mut cost = self.evaluate(&p, &mut colors, &mut residuals);
        let mut lambda = 1e-3;
        let step = 1e-5;
        let (mut plus, mut minus) = (Vec::new(), Vec::new());
        for _ in 0..200 {
            // the Jacobian by central differences, one parameter at a time
            let mut jtj = Matrix3::<f64>::zeros();
            let mut jtr = Vector3::<f64>::zeros();
            let mut columns = [Vec::new(), Vec::new(), Vec::new()];
            for (k, column) in columns.iter_mut().enumerate() {
                let (mut hi, mut lo) = (p, p);
                hi[k] += step;
                lo[k] -= step;
                self.evaluate(&hi, &mut colors, &mut plus);
                self.evaluate(&lo, &mut colors, &mut minus);
                *column = plus.iter().zip(&minus).map(|(a, b)| (a - b) / (2.0 * step)).collect();
            }
            for i in 0..3 {
                jtr[i] = columns[i].iter().zip(&residuals).map(|(j, r)| j * r).sum();
                for k in i..3 {
                    let v: f64 = columns[i].iter().zip(&columns[k]).map(|(a, b)| a * b).sum();
                    jtj[(i, k)] = v;
                    jtj[(k, i)] = v;
                }
            }
            let mut improved = false;
            while lambda < 1e10 {
                let mut a = jtj;
                let largest = jtj[(0, 0)].max(jtj[(1, 1)]).max(jtj[(2, 2)]).max(1e-300);
                for i in 0..3 {
                    // Marquardt's scaling, kept positive where a parameter does nothing
                    // (β_b = 0 leaves B∞ without effect)
                    a[(i, i)] += lambda * (jtj[(i, i)] + 1e-9 * largest);
                }
                let Some(delta) = a.cholesky().map(|c| c.solve(&(-jtr))) else {
                    lambda *= 4.0;
                    continue;
                };
                let trial = clamp_params([p[0] + delta[0], p[1] + delta[1], p[2] + delta[2]]);
                let mut trial_residuals = Vec::new();
                let trial_cost = self.evaluate(&trial, &mut colors, &mut trial_residuals);
                if trial_cost.is_finite() && trial_cost < cost {
                    let gain = (cost - trial_cost) / cost.max(1e-300);
                    p = trial;
                    cost = trial_cost;
                    residuals = trial_residuals;
                    lambda = (lambda / 3.0).max(1e-12);
                    improved = gain > 1e-12;
                    break;
                }
                lambda *= 4.0;
            }
            if !improved {
                break;
            }
        }
        (p, cost)
    }
}

/// Fits the water to `views` (all of the size `intrinsics` gives; depths beyond `far` are
/// water), starting also from `prior` (e.g. the NeRF's own medium and water color).
pub fn fit_water(
    views: &[FitView],
    intrinsics: &Intrinsics,
    far: f32,
    prior: Option<(&Medium<f32>, &[f32; 3])>,
    options: &WaterFitOptions,
) -> Result<WaterFit, WaterError> {
    options.validate().map_err(WaterError::Fit)?;
    intrinsics.validate().map_err(|e| WaterError::Fit(e.to_string()))?;
    if !(far.is_finite() && far > 0.0) {
        return Err(WaterError::Fit(format!("visibility {far} is not a positive distance")));
    }
    let (w, h) = (intrinsics.width as usize, intrinsics.height as usize);
    if w <= 2 * MARGIN + 1 || h <= 2 * MARGIN + 1 {
        return Err(WaterError::Fit(format!("{w}x{h} frames are too small")));
    }
    if views.len() > MAX_VIEWS {
        return Err(WaterError::Fit(format!("{} views, at most {MAX_VIEWS}", views.len())));
    }
    for (k, view) in views.iter().enumerate() {
        if view.rgb.len() != w * h * 3 {
            return Err(WaterError::Fit(format!("view {k} has {} bytes, not {w}x{h} rgb8", view.rgb.len())));
        }
        view.depth.validate().map_err(|e| WaterError::Fit(format!("view {k}: {e}")))?;
        uw_nerf::camera::validate_pose(&view.pose).map_err(|e| WaterError::Fit(format!("view {k}: {e}")))?;
    }
    let started = std::time::Instant::now();
    let (mut fit, _) = fit_views(views, intrinsics, far, prior, options)?;
    let fitted = started.elapsed();
    let fallback = prior.map(|(m, c)| (*m, *c));
    fit.held_out = holdout::cross_validate(views, fallback, intrinsics, far, options, |fold| {
        fit_views(fold, intrinsics, far, prior, options).ok()
    });
    log::debug!(
        "water fit of {} views: {:.2} s, its cross-validation {:.2} s more",
        views.len(),
        fitted.as_secs_f64(),
        (started.elapsed() - fitted).as_secs_f64()
    );
    Ok(fit)
}

/// The fit of `views` (already validated), without [`WaterFit::held_out`], and its points as
/// the cross-validation scores them.
fn fit_views(
    views: &[FitView],
    intrinsics: &Intrinsics,
    far: f32,
    prior: Option<(&Medium<f32>, &[f32; 3])>,
    options: &WaterFitOptions,
) -> Result<(WaterFit, Vec<holdout::FoldPoint>), WaterError> {
    let Correspondences { points, observations, projections, agreeing } =
        correspondences(views, intrinsics, far, options);
    if points.len() < options.min_points {
        return Err(WaterError::Fit(format!(
            "only {} surface points are seen by {} or more views (need {}): too little overlap or \
             too little surface within the visibility range",
            points.len(),
            options.min_views,
            options.min_points
        )));
    }
    let (log_gains, pairs, views_with_pairs) = pair_gains(&observations, views.len(), options.pair_range_tolerance);
    let mut medium = Medium::clear();
    let mut water = [0.0f32; 3];
    let mut rms = [0.0f32; 3];
    let mut colors = vec![[0.0f32; 3]; points.len()];
    let mut seen = vec![[0.0f64; 3]; points.len()];
    let mut seen_count = vec![0usize; points.len()];
    observations.iter().for_each(|o| seen_count[o.point] += 1);
    let point: Vec<usize> = observations.iter().map(|o| o.point).collect();
    let range: Vec<f64> = observations.iter().map(|o| o.range).collect();
    for c in 0..3 {
        let mut data = ChannelData {
            point: &point,
            range: &range,
            value: observations.iter().map(|o| o.rgb[c] / log_gains[o.view].exp()).collect(),
            n_points: points.len(),
            prior: 0.0,
        };
        for (&k, &y) in point.iter().zip(&data.value) {
            seen[k][c] += y / seen_count[k] as f64;
        }
        let mean = data.value.iter().sum::<f64>() / data.value.len().max(1) as f64;
        let mut starts = vec![[0.2, 0.2, mean]];
        if let Some((m, color)) = prior {
            let finite = |v: f32, fallback: f64| if v.is_finite() && v > 0.0 { f64::from(v) } else { fallback };
            starts.push([finite(m.attenuation[c], 0.2), finite(m.backscatter[c], 0.2), finite(color[c], mean)]);
        }
        let best_of = |data: &ChannelData<'_>, starts: Vec<ChannelParams>| {
            starts
                .into_iter()
                .map(|s| data.fit(s))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap_or(([0.2, 0.2, mean], f64::INFINITY))
        };
        let (mut best, free_cost) = best_of(&data, starts);
        if options.backscatter_prior > 0.0 && free_cost.is_finite() {
            // the prior costs `backscatter_prior` of the data's own cost per unit log ratio²
            data.prior = (options.backscatter_prior * free_cost).sqrt();
            best = best_of(&data, vec![best, [best[0], best[0], best[2]]]).0;
            data.prior = 0.0;
        }
        let (mut point_colors, mut residuals) = (Vec::new(), Vec::new());
        let cost = data.evaluate(&best, &mut point_colors, &mut residuals);
        medium.attenuation[c] = best[0] as f32;
        medium.backscatter[c] = best[1] as f32;
        water[c] = best[2] as f32;
        rms[c] = (cost / data.value.len().max(1) as f64).sqrt() as f32;
        for (color, value) in colors.iter_mut().zip(point_colors) {
            color[c] = value as f32;
        }
    }
    let fallback = prior.map(|(m, veil)| fallback_colors(&observations, &log_gains, points.len(), m, veil));
    let fold_points = points
        .iter()
        .enumerate()
        .zip(&colors)
        .zip(&seen)
        .map(|(((k, &position), color), &seen)| holdout::FoldPoint {
            position,
            color: color.map(f64::from),
            seen,
            fallback: fallback.as_ref().map(|f| f[k]),
        })
        .collect();
    let fit = WaterFit {
        medium,
        water,
        gains: log_gains.iter().map(|g| g.exp() as f32).collect(),
        views_with_pairs,
        points: points.into_iter().zip(colors).map(|(position, color)| FitPoint { position, color }).collect(),
        observations: observations.len(),
        pairs,
        rms,
        depth_agreement: agreeing as f32 / projections.max(1) as f32,
        ranges_seen: percentiles(&range, [0.05, 0.95]).map(|r| r as f32),
        held_out: None,
    };
    Ok((fit, fold_points))
}

/// Each point's water-free color under the water `(medium, veil)`, solved in closed form from
/// its observations (divided by their view's gain), as the fit solves it under its own water.
fn fallback_colors(
    observations: &[Observation],
    log_gains: &[f64],
    n_points: usize,
    medium: &Medium<f32>,
    veil: &[f32; 3],
) -> Vec<[f64; 3]> {
    let (mut num, mut den) = (vec![[0.0f64; 3]; n_points], vec![[0.0f64; 3]; n_points]);
    for o in observations {
        let g = log_gains[o.view].exp();
        for c in 0..3 {
            let a = (-f64::from(medium.attenuation[c]) * o.range).exp();
            let b = f64::from(veil[c]) * (1.0 - (-f64::from(medium.backscatter[c]) * o.range).exp());
            num[o.point][c] += a * (o.rgb[c] / g - b);
            den[o.point][c] += a * a;
        }
    }
    num.iter().zip(&den).map(|(n, d)| std::array::from_fn(|c| if d[c] > 0.0 { n[c] / d[c] } else { 0.0 })).collect()
}

/// The `q`-quantiles (nearest rank) of `values`; 0 when there are none.
fn percentiles(values: &[f64], q: [f64; 2]) -> [f64; 2] {
    let mut sorted: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    sorted.sort_by(f64::total_cmp);
    q.map(|q| uw_common::stats::nearest_rank(&sorted, q).unwrap_or(0.0))
}

impl WaterFit {
    /// The exposure gain of a view that was not in the fit: the least-squares gain that makes
    /// the fitted points' colors, seen through the fitted water at their ranges, match what the
    /// view shows there; `None` with fewer than `min_points` visible points.
    pub fn gain_of(&self, view: &FitView, intrinsics: &Intrinsics, far: f32, options: &WaterFitOptions) -> Option<f32> {
        let (w, h) = (intrinsics.width as usize, intrinsics.height as usize);
        if view.rgb.len() != w * h * 3 || view.depth.validate().is_err() || w <= 2 * MARGIN + 1 || h <= 2 * MARGIN + 1 {
            return None;
        }
        let to_camera = view.pose.inverse();
        let (mut cross, mut square, mut seen) = (0.0f64, 0.0f64, 0usize);
        for p in &self.points {
            let Some((x, y, range)) = seen_in(view, &to_camera, intrinsics, far, options, &p.position) else {
                continue;
            };
            let observed = sample(view.rgb, w, x, y);
            let model = through(&p.color.map(f64::from), &self.medium, &self.water, range);
            for (o, m) in observed.iter().zip(&model) {
                cross += o * m;
                square += m * m;
            }
            seen += 1;
        }
        let gain = (cross / square) as f32;
        (seen >= options.min_points && square > 1e-12 && gain.is_finite() && gain > 0.0).then_some(gain)
    }
}

mod holdout;

#[cfg(test)]
mod tests;
