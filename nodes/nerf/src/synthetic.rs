//! A small analytic underwater scene for tests, benchmarks and smoke runs: a textured seabed
//! (the plane z = 0 with a few bumps' worth of color detail) seen through water
//! (`I = J·e^{−βr} + B·(1 − e^{−βr})`) by a camera gliding along +x at `altitude`, looking
//! forward and down like an ROV's.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::camera::{Camera, Intrinsics};

/// A posed view of the scene.
#[derive(Debug, Clone)]
pub struct View {
    /// Intrinsics.
    pub intrinsics: Intrinsics,
    /// Optical camera-to-world pose (odom).
    pub pose: Isometry3<f64>,
    /// RGB8 pixels.
    pub rgb: Vec<u8>,
}

/// Water-free color of the seabed at (x, y).
pub fn seabed_color(x: f64, y: f64) -> [f64; 3] {
    let a = (3.0 * x).sin() * (2.0 * y).cos();
    let b = ((7.0 * x + 3.0 * y).sin() * 0.5 + 0.5).powi(3);
    let cell = ((x * 2.0).floor() + (y * 2.0).floor()).rem_euclid(2.0);
    [0.45 + 0.25 * a + 0.2 * b, 0.4 + 0.15 * cell + 0.1 * a, 0.3 + 0.3 * b - 0.1 * cell]
}

/// Camera pose `i` of `n` along the glide (x from 0 to `length`), altitude 2 m, 50° down.
pub fn pose(i: usize, n: usize, length: f64) -> Isometry3<f64> {
    let x = if n > 1 { length * i as f64 / (n - 1) as f64 } else { 0.0 };
    let p = 50f64.to_radians();
    let z = Vector3::new(p.cos(), 0.0, -p.sin());
    let xa = Vector3::new(0.0, -1.0, 0.0);
    let y = z.cross(&xa);
    let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[xa, y, z]));
    Isometry3::from_parts(Translation3::new(x, 0.1 * (i as f64).sin(), 2.0), UnitQuaternion::from_rotation_matrix(&rot))
}

/// The water of [`render`]: per-channel attenuation (= backscatter) per metre and color.
pub const WATER: ([f64; 3], [f64; 3]) = ([0.35, 0.12, 0.1], [0.05, 0.3, 0.4]);

/// Renders the scene from `pose`, through [`WATER`].
pub fn render(intr: &Intrinsics, pose: &Isometry3<f64>) -> Vec<u8> {
    render_through(intr, pose, &WATER.0, &WATER.1)
}

/// Renders the scene from `pose` through water of attenuation `beta` per metre (also its
/// backscatter) and color `water`; `beta` 0 is clear water, where rays that miss the seabed
/// see black.
pub fn render_through(intr: &Intrinsics, pose: &Isometry3<f64>, beta: &[f64; 3], water: &[f64; 3]) -> Vec<u8> {
    let cam = Camera::from_pose(pose, &Vector3::zeros());
    let mut out = Vec::with_capacity(intr.width as usize * intr.height as usize * 3);
    for v in 0..intr.height {
        for u in 0..intr.width {
            let d = cam.pixel_dir(intr, u as f32 + 0.5, v as f32 + 0.5);
            let o = pose.translation.vector;
            let (c, r) = if d[2] < -1e-3 {
                let t = -o.z / d[2] as f64;
                (seabed_color(o.x + t * d[0] as f64, o.y + t * d[1] as f64), t)
            } else {
                ([0.0; 3], f64::INFINITY)
            };
            for k in 0..3 {
                // clear water: no attenuation even at infinity (0·∞ would be NaN)
                let att = if beta[k] > 0.0 { (-beta[k] * r).exp() } else { 1.0 };
                let val = c[k] * att + water[k] * (1.0 - att);
                out.push((val.clamp(0.0, 1.0) * 255.0 + 0.5) as u8);
            }
        }
    }
    out
}

/// `n` views of `width × height` along a glide of `length` metres, through [`WATER`].
pub fn views(n: usize, width: u32, height: u32, length: f64) -> Vec<View> {
    views_through(n, width, height, length, &WATER.0, &WATER.1)
}

/// [`views`] through the water of [`render_through`].
pub fn views_through(n: usize, width: u32, height: u32, length: f64, beta: &[f64; 3], water: &[f64; 3]) -> Vec<View> {
    let f = 0.8 * width as f64;
    let intr = Intrinsics { width, height, fx: f, fy: f, cx: width as f64 / 2.0, cy: height as f64 / 2.0 };
    (0..n)
        .map(|i| {
            let pose = pose(i, n, length);
            View { intrinsics: intr, rgb: render_through(&intr, &pose, beta, water), pose }
        })
        .collect()
}

/// A model small enough for debug-build tests and smoke runs (8 levels of 2^15 entries).
pub fn small_config() -> crate::NerfConfig {
    crate::NerfConfig {
        grid: crate::config::HashGridConfig {
            levels: 8,
            log2_table_size: 15,
            max_resolution: 512.0,
            ..Default::default()
        },
        train: crate::config::TrainConfig { samples_per_step: 8192, min_rays_per_step: 256, ..Default::default() },
        ..Default::default()
    }
}

/// A CPU trainer of [`small_config`] with every view as a keyframe, after `steps` steps.
///
/// # Panics
/// When a view is not a valid keyframe or a step fails: it is for tests and benchmarks.
pub fn trained_on(views: &[View], steps: usize) -> crate::Trainer {
    let mut t = crate::Trainer::new(small_config()).expect("the small config is valid");
    for v in views {
        t.add_keyframe(crate::KeyframeImage::Rgb8(&v.rgb), v.intrinsics, v.pose).expect("a synthetic view");
    }
    for _ in 0..steps {
        t.step().expect("a training step");
    }
    t
}
