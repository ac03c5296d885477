//! Direct image registration between two keyframes: where a `moving` camera must be for its
//! image to agree with a `reference` image lifted to 3-D by a depth map.
//!
//! Why: the field explains each keyframe at the pose it trains, so the rays' pose gradients
//! cannot see a drift the field has already absorbed. Two keyframes far apart in time that see
//! the same seabed can: the reference's pixels, placed at their depth, must land on the same
//! texture in the moving image. The relative pose found is a loop constraint between the two
//! corrections ([`super::graph`]).
//!
//! The method is forward-additive Lucas–Kanade on a Gaussian-free 2×2 pyramid (coarse levels
//! widen the basin), on luminance with a per-iteration gain and offset between the two images
//! (exposure and flicker differ), with Huber weights and Levenberg–Marquardt damping. The pose
//! update has the corrections' parametrisation: a rotation about the camera centre and a
//! translation, both in the world frame.

use nalgebra::{Isometry3, Matrix6, Point3, Vector3, Vector6};

use crate::camera::Intrinsics;

/// Registration settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct RegisterConfig {
    /// Pyramid levels (1: full resolution only).
    pub levels: usize,
    /// Gauss-Newton iterations per level.
    pub iterations: usize,
    /// Huber threshold of the luminance residual (luminance in [0, 1]).
    pub huber: f64,
    /// Least fraction of the reference's points that must land in the moving image.
    pub min_overlap: f64,
    /// σ of a prior holding the moving camera to where it starts (rotation about x, y, z, then
    /// translation, world frame; infinite: none). Over a flat seabed a small tilt and a shift
    /// move the image alike, so what the vehicle's attitude and depth sensors know keeps the
    /// registration from trading one for the other.
    pub prior_sigma: [f64; 6],
    /// At the coarsest level, the registration first tries every shift in the world's x and y
    /// up to this far (metres; 0: none), on a grid of one pixel's footprint, and every turn about
    /// the world's z up to `search_rotation_rad`, and starts from the best: Gauss-Newton alone
    /// finds a shift of about a coarse pixel, a dead-reckoning drift is decimetres.
    pub search_translation_m: f64,
    /// The turns tried (radians), in steps of 0.02.
    pub search_rotation_rad: f64,
}

impl Default for RegisterConfig {
    fn default() -> Self {
        RegisterConfig {
            levels: 4,
            iterations: 12,
            huber: 0.03,
            min_overlap: 0.3,
            prior_sigma: [f64::INFINITY; 6],
            search_translation_m: 0.4,
            search_rotation_rad: 0.08,
        }
    }
}

/// A keyframe's image and camera.
#[derive(Debug, Clone, Copy)]
pub(crate) struct View<'a> {
    /// RGB8 pixels of `intrinsics`' size.
    pub rgb: &'a [u8],
    pub intrinsics: &'a Intrinsics,
    /// Camera-to-world pose (for the moving view: where the registration starts).
    pub pose: Isometry3<f64>,
}

/// A registration's result.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Registration {
    /// The moving camera's camera-to-world pose that fits the reference.
    pub pose: Isometry3<f64>,
    /// Fraction of the reference's points that land in the moving image at the end.
    pub overlap: f64,
    /// Root-mean-square luminance residual at the start and the end (finest level).
    pub rms: [f64; 2],
}

/// Why a registration gave no result.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub(crate) enum RegisterError {
    /// The images or the depth do not match their cameras.
    #[error("registration input: {0}")]
    Input(String),
    /// Too few of the reference's points land in the moving image.
    #[error("the views overlap by {0:.0} %, too little to register")]
    Overlap(f64),
    /// The solution is not finite or did not lower the residual.
    #[error("the registration did not converge")]
    Diverged,
}

/// Luminance image pyramid.
struct Pyramid {
    levels: Vec<Image>,
}

struct Image {
    width: usize,
    height: usize,
    data: Vec<f32>,
}

impl Image {
    fn from_rgb8(rgb: &[u8], width: usize, height: usize) -> Self {
        let data = rgb
            .chunks_exact(3)
            .map(|p| (0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32) / 255.0)
            .collect();
        Image { width, height, data }
    }

    fn half(&self) -> Image {
        let (w, h) = (self.width / 2, self.height / 2);
        let mut data = Vec::with_capacity(w * h);
        for y in 0..h {
            for x in 0..w {
                let at = |dx: usize, dy: usize| self.data[(2 * y + dy) * self.width + 2 * x + dx];
                data.push(0.25 * (at(0, 0) + at(1, 0) + at(0, 1) + at(1, 1)));
            }
        }
        Image { width: w, height: h, data }
    }

    /// Bilinear value and gradient at the continuous point (x, y) (pixel corners at integers);
    /// None outside the pixel centres' hull.
    fn sample(&self, x: f64, y: f64) -> Option<(f64, f64, f64)> {
        let (fx, fy) = (x - 0.5, y - 0.5);
        if !(fx >= 0.0 && fy >= 0.0) {
            return None;
        }
        let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
        if x0 + 1 >= self.width || y0 + 1 >= self.height {
            return None;
        }
        let (ax, ay) = (fx - x0 as f64, fy - y0 as f64);
        let at = |dx: usize, dy: usize| self.data[(y0 + dy) * self.width + x0 + dx] as f64;
        let (i00, i10, i01, i11) = (at(0, 0), at(1, 0), at(0, 1), at(1, 1));
        let top = i00 + ax * (i10 - i00);
        let bottom = i01 + ax * (i11 - i01);
        let value = top + ay * (bottom - top);
        let gx = (1.0 - ay) * (i10 - i00) + ay * (i11 - i01);
        let gy = bottom - top;
        Some((value, gx, gy))
    }
}

impl Pyramid {
    fn new(rgb: &[u8], intrinsics: &Intrinsics, levels: usize) -> Self {
        let mut out = vec![Image::from_rgb8(rgb, intrinsics.width as usize, intrinsics.height as usize)];
        while out.len() < levels {
            let last = out.last().expect("level 0 exists");
            if last.width < 16 || last.height < 16 {
                break;
            }
            out.push(last.half());
        }
        Pyramid { levels: out }
    }
}

/// A reference point: its world position and its pixel in the reference image (level 0).
#[derive(Debug, Clone, Copy)]
struct Anchor {
    world: Vector3<f64>,
    pixel: [f64; 2],
}

/// The reference's pixels at their depth: `depth` holds z-depths (along the optical axis) on
/// the grid of `depth_intrinsics`, the same camera as the reference at another scale; depths
/// that are not finite, not positive or at least `far_m` give no point.
fn anchors(reference: &View, depth: &[f32], depth_intrinsics: &Intrinsics, far_m: f32) -> Vec<Anchor> {
    let (w, h) = (depth_intrinsics.width as usize, depth_intrinsics.height as usize);
    let (sx, sy) = (reference.intrinsics.fx / depth_intrinsics.fx, reference.intrinsics.fy / depth_intrinsics.fy);
    let mut out = Vec::new();
    for (i, &z) in depth.iter().enumerate().take(w * h) {
        if !(z.is_finite() && z > 0.0 && z < far_m) {
            continue;
        }
        let (u, v) = ((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
        let c = depth_intrinsics;
        let z = z as f64;
        let p = reference.pose * Point3::new((u - c.cx) / c.fx * z, (v - c.cy) / c.fy * z, z);
        out.push(Anchor { world: p.coords, pixel: [u * sx, v * sy] });
    }
    out
}

/// `depth` (z-depths, `width × height`) with each value replaced by the median of the valid
/// ones (finite, positive, below `far_m`) within `radius` pixels, sampled every other pixel;
/// invalid values stay. The field's depth of a half-transparent seabed scatters by decimetres
/// from pixel to pixel, and a registration through it is off by as much; the median keeps the
/// seabed's shape at the scale of the window.
pub(crate) fn smooth_depth(depth: &[f32], width: usize, height: usize, radius: usize, far_m: f32) -> Vec<f32> {
    let valid = |z: f32| z.is_finite() && z > 0.0 && z < far_m;
    let mut window = Vec::with_capacity((radius + 1) * (radius + 1));
    let mut out = depth.to_vec();
    for v in 0..height {
        for u in 0..width {
            let i = v * width + u;
            if i >= depth.len() || !valid(depth[i]) {
                continue;
            }
            window.clear();
            for y in (v.saturating_sub(radius)..(v + radius + 1).min(height)).step_by(2) {
                for x in (u.saturating_sub(radius)..(u + radius + 1).min(width)).step_by(2) {
                    let z = depth[y * width + x];
                    if valid(z) {
                        window.push(z);
                    }
                }
            }
            if !window.is_empty() {
                let mid = window.len() / 2;
                out[i] = *window.select_nth_unstable_by(mid, f32::total_cmp).1;
            }
        }
    }
    out
}

/// Finds the moving camera's pose at which the reference's points, placed at `depth`
/// (z-depths on the grid of `depth_intrinsics`: the reference camera at another scale),
/// look as they do in the reference. Starts from `moving.pose`.
pub(crate) fn register(
    reference: &View,
    depth: &[f32],
    depth_intrinsics: &Intrinsics,
    far_m: f32,
    moving: &View,
    config: &RegisterConfig,
) -> Result<Registration, RegisterError> {
    for (name, view) in [("reference", reference), ("moving", moving)] {
        let i = view.intrinsics;
        if view.rgb.len() as u64 != i.width as u64 * i.height as u64 * 3 {
            return Err(RegisterError::Input(format!("{name} image size disagrees with its camera")));
        }
    }
    if depth.len() as u64 != depth_intrinsics.width as u64 * depth_intrinsics.height as u64 {
        return Err(RegisterError::Input("depth size disagrees with its camera".into()));
    }
    let points = anchors(reference, depth, depth_intrinsics, far_m);
    if points.is_empty() {
        return Err(RegisterError::Overlap(0.0));
    }
    let levels = config.levels.max(1);
    let (ref_pyr, mov_pyr) = (
        Pyramid::new(reference.rgb, reference.intrinsics, levels),
        Pyramid::new(moving.rgb, moving.intrinsics, levels),
    );
    let levels = ref_pyr.levels.len().min(mov_pyr.levels.len());
    let mut pose = moving.pose;
    // the steps taken from the start, and the prior's curvature on them
    let mut moved = Vector6::zeros();
    let prior = Vector6::from_fn(|i, _| {
        let s = config.prior_sigma[i];
        if s.is_finite() && s > 0.0 { 1.0 / (s * s) } else { 0.0 }
    });
    let mut rms = [f64::NAN; 2];
    let mut last = None;
    for level in (0..levels).rev() {
        let scale = 0.5f64.powi(level as i32);
        let (ref_img, mov_img) = (&ref_pyr.levels[level], &mov_pyr.levels[level]);
        // the reference's luminance at each point, at this level
        let targets: Vec<Option<f64>> =
            points.iter().map(|a| ref_img.sample(a.pixel[0] * scale, a.pixel[1] * scale).map(|(v, _, _)| v)).collect();
        let camera = Intrinsics {
            fx: moving.intrinsics.fx * scale,
            fy: moving.intrinsics.fy * scale,
            cx: moving.intrinsics.cx * scale,
            cy: moving.intrinsics.cy * scale,
            width: mov_img.width as u32,
            height: mov_img.height as u32,
        };
        if level == levels - 1 && config.search_translation_m > 0.0 {
            let step = search(&points, &targets, mov_img, &camera, &pose, &prior, config);
            pose = apply_step(&pose, &step);
            moved += step;
        }
        let mut lambda = 1e-3;
        let mut current = linearise(&points, &targets, mov_img, &camera, &pose, config.huber);
        // the photometric term as a log-likelihood at σ = huber, over the points seen at the
        // level's start (so that losing points at the border does not lower the cost)
        let seen_at_start = current.as_ref().map_or(0.0, |c| c.overlap * points.len() as f64);
        let total = |sys: &System, x: &Vector6<f64>| {
            sys.cost * seen_at_start / (config.huber * config.huber) + 0.5 * x.component_mul(&prior).dot(x)
        };
        for _ in 0..config.iterations {
            let Some(sys) = &current else { break };
            let scale = seen_at_start / (sys.overlap * points.len() as f64) / (config.huber * config.huber);
            let mut h = sys.hessian * scale;
            for d in 0..6 {
                h[(d, d)] *= 1.0 + lambda;
                h[(d, d)] += 1e-12 + prior[d];
            }
            let Some(chol) = h.cholesky() else { break };
            let step = -chol.solve(&(sys.gradient * scale + prior.component_mul(&moved)));
            if !step.iter().all(|v| v.is_finite()) {
                return Err(RegisterError::Diverged);
            }
            let trial = apply_step(&pose, &step);
            let next = linearise(&points, &targets, mov_img, &camera, &trial, config.huber);
            match next {
                Some(n) if total(&n, &(moved + step)) < total(sys, &moved) && n.overlap >= config.min_overlap => {
                    pose = trial;
                    moved += step;
                    current = Some(n);
                    lambda = (lambda * 0.3).max(1e-6);
                    if step.norm() < 1e-7 {
                        break;
                    }
                }
                _ => {
                    lambda *= 10.0;
                    if lambda > 1e4 {
                        break;
                    }
                }
            }
        }
        if level == 0 {
            let start = linearise(&points, &targets, mov_img, &camera, &moving.pose, config.huber);
            rms[0] = start.map_or(f64::NAN, |s| s.rms);
        }
        last = current;
    }
    let Some(fit) = last else {
        return Err(RegisterError::Overlap(0.0));
    };
    if fit.overlap < config.min_overlap {
        return Err(RegisterError::Overlap(100.0 * fit.overlap));
    }
    rms[1] = fit.rms;
    let finite = pose.to_homogeneous().iter().all(|v| v.is_finite());
    if !finite || !(rms[1] <= rms[0] || rms[0].is_nan()) {
        return Err(RegisterError::Diverged);
    }
    Ok(Registration { pose, overlap: fit.overlap, rms })
}

/// The best start on a grid of shifts and turns about `pose` (see
/// [`RegisterConfig::search_translation_m`]), scored by the Huber cost of a quarter of the
/// points and the prior; zero when none sees enough of them.
fn search(
    points: &[Anchor],
    targets: &[Option<f64>],
    image: &Image,
    camera: &Intrinsics,
    pose: &Isometry3<f64>,
    prior: &Vector6<f64>,
    config: &RegisterConfig,
) -> Vector6<f64> {
    let some: Vec<Anchor> = points.iter().step_by(4).copied().collect();
    let some_targets: Vec<Option<f64>> = targets.iter().step_by(4).copied().collect();
    let centre = pose.translation.vector;
    let mut distances: Vec<f64> = some.iter().map(|a| (a.world - centre).norm()).collect();
    distances.sort_by(f64::total_cmp);
    let Some(&range) = distances.get(distances.len() / 2) else { return Vector6::zeros() };
    // a pixel's footprint, or coarser where that would take more than 12 shifts each way
    let pitch = (range / camera.fx).max(config.search_translation_m / 12.0).max(1e-3);
    let shifts = (config.search_translation_m / pitch).ceil() as i32;
    let turns = (config.search_rotation_rad / 0.02).floor().min(20.0) as i32;
    let counted = some.len() as f64 * config.min_overlap;
    let mut best = (f64::INFINITY, Vector6::zeros());
    for k in -turns..=turns {
        for i in -shifts..=shifts {
            for j in -shifts..=shifts {
                let step = Vector6::new(0.0, 0.0, 0.02 * k as f64, pitch * i as f64, pitch * j as f64, 0.0);
                let Some(sys) = linearise(&some, &some_targets, image, camera, &apply_step(pose, &step), config.huber)
                else {
                    continue;
                };
                if sys.overlap < config.min_overlap {
                    continue;
                }
                let score = sys.cost * counted * 4.0 / (config.huber * config.huber)
                    + 0.5 * step.component_mul(prior).dot(&step);
                if score < best.0 {
                    best = (score, step);
                }
            }
        }
    }
    best.1
}

/// A linearised registration problem at one pose.
struct System {
    hessian: Matrix6<f64>,
    gradient: Vector6<f64>,
    /// Σ of the Huber costs.
    cost: f64,
    rms: f64,
    overlap: f64,
}

/// The Huber-weighted Gauss-Newton system at `pose`, with the gain and offset between the two
/// images fitted to the points that land in view; None when fewer than 16 do.
fn linearise(
    points: &[Anchor],
    targets: &[Option<f64>],
    image: &Image,
    camera: &Intrinsics,
    pose: &Isometry3<f64>,
    huber: f64,
) -> Option<System> {
    let r_t = pose.rotation.inverse().to_rotation_matrix();
    let centre = pose.translation.vector;
    struct Seen {
        observed: f64,
        target: f64,
        jacobian: Vector6<f64>,
    }
    let mut seen = Vec::with_capacity(points.len());
    for (a, t) in points.iter().zip(targets) {
        let Some(target) = *t else { continue };
        let v = a.world - centre;
        let p = r_t * v;
        if p.z < 1e-3 {
            continue;
        }
        let (u, w) = (camera.fx * p.x / p.z + camera.cx, camera.fy * p.y / p.z + camera.cy);
        let Some((observed, gx, gy)) = image.sample(u, w) else { continue };
        // d pixel / d camera point
        let du = Vector3::new(camera.fx / p.z, 0.0, -camera.fx * p.x / (p.z * p.z));
        let dv = Vector3::new(0.0, camera.fy / p.z, -camera.fy * p.y / (p.z * p.z));
        let di_dp = du * gx + dv * gy;
        // p = Rᵀ·exp(ω)ᵀ·(v − τ): dp/dω = Rᵀ·[v]×, dp/dτ = −Rᵀ
        // with row = R·dI/dp: dI/dω = rowᵀ·[v]× = row × v, dI/dτ = −row
        let row = r_t.transpose() * di_dp;
        let d_omega = row.cross(&v);
        let jacobian = Vector6::new(d_omega.x, d_omega.y, d_omega.z, -row.x, -row.y, -row.z);
        seen.push(Seen { observed, target, jacobian });
    }
    if seen.len() < 16 {
        return None;
    }
    // gain and offset: observed ≈ a·target + b
    let n = seen.len() as f64;
    let (mt, mo) = (seen.iter().map(|s| s.target).sum::<f64>() / n, seen.iter().map(|s| s.observed).sum::<f64>() / n);
    let (mut cov, mut var) = (0.0, 0.0);
    for s in &seen {
        cov += (s.target - mt) * (s.observed - mo);
        var += (s.target - mt) * (s.target - mt);
    }
    let gain = if var > 1e-12 { (cov / var).clamp(0.5, 2.0) } else { 1.0 };
    let offset = mo - gain * mt;
    let (mut hessian, mut gradient, mut cost, mut squares) = (Matrix6::zeros(), Vector6::zeros(), 0.0, 0.0);
    for s in &seen {
        let r = s.observed - (gain * s.target + offset);
        let weight = if r.abs() <= huber { 1.0 } else { huber / r.abs() };
        cost += if r.abs() <= huber { 0.5 * r * r } else { huber * (r.abs() - 0.5 * huber) };
        squares += r * r;
        hessian += s.jacobian * s.jacobian.transpose() * weight;
        gradient += s.jacobian * (weight * r);
    }
    let overlap = seen.len() as f64 / points.len() as f64;
    // compare costs between poses per point of the reference, so losing points does not pay
    Some(System { hessian, gradient, cost: cost / seen.len() as f64, rms: (squares / n).sqrt(), overlap })
}

/// The pose moved by `step` (rotation about the camera centre, translation; world frame): a
/// pose correction's parametrisation.
fn apply_step(pose: &Isometry3<f64>, step: &Vector6<f64>) -> Isometry3<f64> {
    super::PoseCorrection::from_array(std::array::from_fn(|i| step[i])).apply(pose)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    /// A textured seabed at z = 0 seen by a camera looking straight down from `pose`: RGB8 with
    /// a gain on the texture, and the exact z-depth.
    fn seabed_view(intrinsics: &Intrinsics, pose: &Isometry3<f64>, gain: f64) -> (Vec<u8>, Vec<f32>) {
        let texture = |x: f64, y: f64| {
            0.5 + 0.18 * (3.1 * x + 0.7 * y).sin() * (2.3 * y - 0.4 * x).cos()
                + 0.12 * (7.3 * x - 5.1 * y).sin()
                + 0.08 * (11.0 * y + 3.0 * (1.7 * x).sin()).cos()
        };
        let (w, h) = (intrinsics.width as usize, intrinsics.height as usize);
        let (mut rgb, mut depth) = (Vec::with_capacity(w * h * 3), Vec::with_capacity(w * h));
        for v in 0..h {
            for u in 0..w {
                let ray = Vector3::new(
                    (u as f64 + 0.5 - intrinsics.cx) / intrinsics.fx,
                    (v as f64 + 0.5 - intrinsics.cy) / intrinsics.fy,
                    1.0,
                );
                let dir = pose.rotation * ray;
                let o = pose.translation.vector;
                let t = -o.z / dir.z;
                let hit = o + dir * t;
                let value = (gain * texture(hit.x, hit.y)).clamp(0.0, 1.0);
                let byte = (value * 255.0).round() as u8;
                rgb.extend_from_slice(&[byte / 2, byte, byte]);
                depth.push(t as f32);
            }
        }
        (rgb, depth)
    }

    /// The reference's image and its depth at `coarse`, and the moving camera's image with a
    /// `gain` on the texture.
    fn seabed_pair(
        full: &Intrinsics,
        coarse: &Intrinsics,
        reference: &Isometry3<f64>,
        moving: &Isometry3<f64>,
        gain: f64,
    ) -> (Vec<u8>, Vec<f32>, Vec<u8>) {
        let (ref_rgb, _) = seabed_view(full, reference, 1.0);
        let (_, depth) = seabed_view(coarse, reference, 1.0);
        let (mov_rgb, _) = seabed_view(full, moving, gain);
        (ref_rgb, depth, mov_rgb)
    }

    fn looking_down(x: f64, y: f64, altitude: f64, yaw: f64) -> Isometry3<f64> {
        let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw);
        Isometry3::from_parts(Translation3::new(x, y, altitude), turn * down)
    }

    fn camera(width: u32, height: u32) -> Intrinsics {
        let f = 0.8 * width as f64;
        Intrinsics { fx: f, fy: f, cx: width as f64 / 2.0, cy: height as f64 / 2.0, width, height }
    }

    #[test]
    fn registration_finds_the_moving_camera_across_a_lateral_baseline() {
        let full = camera(160, 120);
        let coarse = full.scaled(0.25);
        let reference = looking_down(0.0, 0.0, 2.0, 0.0);
        // the other leg: 0.8 m aside, turned round, and a little lower
        let truth = looking_down(0.3, 0.8, 1.9, 3.0);
        let (ref_rgb, depth, mov_rgb) = seabed_pair(&full, &coarse, &reference, &truth, 0.85);
        // odometry's guess: 12 cm and 1° off
        let guess = apply_step(&truth, &Vector6::new(0.0, 0.0, 0.017, 0.09, -0.08, 0.0));
        let r = register(
            &View { rgb: &ref_rgb, intrinsics: &full, pose: reference },
            &depth,
            &coarse,
            20.0,
            &View { rgb: &mov_rgb, intrinsics: &full, pose: guess },
            &RegisterConfig::default(),
        )
        .unwrap();
        let shift = (r.pose.translation.vector - truth.translation.vector).norm();
        let angle = r.pose.rotation.angle_to(&truth.rotation);
        assert!(shift < 0.01 && angle < 0.002, "off by {shift:.4} m, {angle:.5} rad; rms {:?}", r.rms);
        assert!(r.rms[1] < 0.5 * r.rms[0], "rms {:?}", r.rms);
        assert!(r.overlap > 0.4, "overlap {}", r.overlap);
    }

    #[test]
    fn depth_smoothing_takes_the_median_of_the_valid_neighbours() {
        // a plane at 2 m with scattered pixels off by ±30 cm, and a hole of open water
        let (w, h, far) = (20, 10, 20.0);
        let off = |i: usize| (i % w) % 5 == 2 && (i / w) % 5 == 2;
        let mut depth: Vec<f32> =
            (0..w * h).map(|i| if off(i) { 2.0 + if i % 2 == 0 { 0.3 } else { -0.3 } } else { 2.0 }).collect();
        depth[55] = far;
        let smooth = smooth_depth(&depth, w, h, 3, far);
        for (i, z) in smooth.iter().enumerate() {
            if i == 55 {
                assert_eq!(*z, far, "open water stays open");
            } else {
                assert!((z - 2.0).abs() < 1e-6, "pixel {i}: {z}");
            }
        }
        assert_eq!(smooth_depth(&[], 0, 0, 3, far), Vec::<f32>::new());
    }

    #[test]
    fn registration_refuses_views_that_do_not_overlap_and_bad_sizes() {
        let full = camera(64, 48);
        let coarse = full.scaled(0.5);
        let reference = looking_down(0.0, 0.0, 2.0, 0.0);
        let far_away = looking_down(30.0, 0.0, 2.0, 0.0);
        let (ref_rgb, depth, mov_rgb) = seabed_pair(&full, &coarse, &reference, &far_away, 1.0);
        let cfg = RegisterConfig::default();
        let reference_view = View { rgb: &ref_rgb, intrinsics: &full, pose: reference };
        let moving = View { rgb: &mov_rgb, intrinsics: &full, pose: far_away };
        assert!(matches!(
            register(&reference_view, &depth, &coarse, 20.0, &moving, &cfg),
            Err(RegisterError::Overlap(_))
        ));
        assert!(matches!(
            register(&reference_view, &depth[1..], &coarse, 20.0, &moving, &cfg),
            Err(RegisterError::Input(_))
        ));
        let short = View { rgb: &mov_rgb[3..], ..moving };
        assert!(matches!(register(&reference_view, &depth, &coarse, 20.0, &short, &cfg), Err(RegisterError::Input(_))));
        // no depth within range: nothing to register
        let water = vec![20.0f32; depth.len()];
        assert!(register(&reference_view, &water, &coarse, 20.0, &moving, &cfg).is_err());
    }
}
