//! Deterministic synthetic dives with ground truth.
//!
//! A textured seabed (a smooth height field with sand ripples and pebbles) carries rocks
//! (spheres) and debris (boxes) that give parallax. An ROV flies a survey leg with sway, yaw and
//! heave, or a lawnmower survey ([`Survey`]), once or there and back at a second altitude
//! ([`Flight`]); a camera looks forward and down from a mount on `base_link`. Each frame is
//! rendered by ray casting the water-free radiance `J` (albedo × sun and ambient light), then passed
//! through the revised underwater image formation model (Akkaynak & Treibitz 2018):
//!
//! `I_c = J_c · exp(−β_D,c · r) + B∞_c · (1 − exp(−β_B,c · r))`, with `r` the range (distance
//! along the ray) in metres,
//!
//! followed by a per-frame exposure gain (flicker), motion blur on some frames (a linear blur
//! along a random direction, in image space) and Gaussian sensor noise. Values are display
//! values in [0, 1] (no gamma curve is applied).
//!
//! The bag holds `/tf_static`, `/odom` (50 Hz, with small white noise or drifting dead
//! reckoning, [`OdometryModel`]), `/camera/camera_info` and
//! `/camera/image_raw` (rgb8) or `/camera/image_raw/compressed` (jpeg). Ground truth goes to a
//! folder beside the bag (`NAME.gt/`, see [`write_dive`]).

use std::path::{Path, PathBuf};

use anyhow::Context;

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use uw_bag::{BagCompression, BagWriter, TopicQos, WriterOptions};
use uw_msgs::image_conv::{Codec, rgb8_to_compressed, rgb8_to_image};
use uw_msgs::{CameraInfo, Header, Odometry, TFMessage, Time};

pub use uw_common::Rng;
use uw_msgs::geometry::{isometry_to_pose, isometry_to_transform};

/// Parameters of a synthetic dive. Every default is what `uwrecon synth` uses.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default)]
pub struct SynthConfig {
    /// Seed of every random choice (scene layout, noise, flicker, blur). Default 1.
    pub seed: u64,
    /// Length of the dive in seconds, of each pass when it flies back (`return_altitude`).
    /// Default 12.
    pub duration: f64,
    /// Camera frame rate in Hz. Default 10.
    pub fps: f64,
    /// Odometry rate in Hz. Default 50.
    pub odom_rate: f64,
    /// Image width in pixels. Default 320.
    pub width: u32,
    /// Image height in pixels. Default 240.
    pub height: u32,
    /// Publish `sensor_msgs/CompressedImage` (jpeg) instead of raw `Image`. Default false.
    pub compressed: bool,
    /// JPEG quality for compressed dives. Default 90.
    pub jpeg_quality: u8,
    /// Water parameters.
    pub water: WaterParams,
    /// Standard deviation of the relative exposure gain between frames. Default 0.06.
    pub flicker: f64,
    /// Fraction of frames with motion blur. Default 0.15.
    pub blur_fraction: f64,
    /// Sensor noise standard deviation (fraction of full scale). Default 0.008.
    pub noise: f64,
    /// Odometry position noise (m) and yaw noise (rad), standard deviations. Default 0.005, 0.002.
    pub odom_noise: (f64, f64),
    /// Time of the first message, seconds since the epoch. Default 1_700_000_000.
    pub start_time: f64,
    /// The trajectory. Default: one survey leg.
    pub survey: Survey,
    /// Height of base_link above the seabed's mean level on a second pass, m: at the end of the
    /// track the vehicle turns in place while it climbs or descends (at 0.2 m/s, at least 6 s),
    /// then flies the track back ([`Flight`]). Default: none, one pass at 2 m.
    pub return_altitude: Option<f64>,
    /// What `/odom` reports. Default: white noise (`odom_noise`) around the exact pose.
    pub odometry: OdometryModel,
    /// How far below the horizontal the camera looks, degrees, 0–90. Default 50 (forward and
    /// down); 90 looks straight down.
    pub camera_pitch_deg: f64,
}

impl Default for SynthConfig {
    fn default() -> Self {
        SynthConfig {
            seed: 1,
            duration: 12.0,
            fps: 10.0,
            odom_rate: 50.0,
            width: 320,
            height: 240,
            compressed: false,
            jpeg_quality: 90,
            water: WaterParams::default(),
            flicker: 0.06,
            blur_fraction: 0.15,
            noise: 0.008,
            odom_noise: (0.005, 0.002),
            start_time: 1_700_000_000.0,
            survey: Survey::Leg,
            return_altitude: None,
            odometry: OdometryModel::White,
            camera_pitch_deg: 50.0,
        }
    }
}

impl SynthConfig {
    /// What the vehicle flies.
    pub fn flight(&self) -> Flight {
        Flight { survey: self.survey, pass_duration: self.duration, return_altitude: self.return_altitude }
    }

    /// Errs when a value is out of its range (image size 16–4096, duration up to an hour,
    /// rates, visibility up to 1000 m, odometry noise up to 1 m and 1 rad).
    pub fn validate(&self) -> anyhow::Result<()> {
        anyhow::ensure!(
            self.width >= 16 && self.height >= 16 && self.width <= 4096 && self.height <= 4096,
            "image size {}x{} out of range (16..=4096)",
            self.width,
            self.height
        );
        anyhow::ensure!(
            self.duration > 0.0 && self.flight().duration() <= 3600.0,
            "duration {} s out of range (0, 3600]",
            self.flight().duration()
        );
        anyhow::ensure!(
            self.fps > 0.0 && self.fps <= 120.0 && self.odom_rate > 0.0 && self.odom_rate <= 1000.0,
            "rates out of range"
        );
        anyhow::ensure!(
            self.water.max_range > 0.0 && self.water.max_range <= 1000.0,
            "visibility {} m out of range (0, 1000]",
            self.water.max_range
        );
        let (p, y) = self.odom_noise;
        anyhow::ensure!((0.0..=1.0).contains(&p) && (0.0..=1.0).contains(&y), "odometry noise ({p}, {y}) out of range");
        anyhow::ensure!(
            (0.0..=90.0).contains(&self.camera_pitch_deg),
            "camera pitch {}° out of range [0, 90]",
            self.camera_pitch_deg
        );
        self.flight().validate()?;
        if let OdometryModel::DeadReckoning(dr) = &self.odometry {
            dr.validate()?;
        }
        Ok(())
    }
}

/// Water of the image formation model, per channel (R, G, B).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct WaterParams {
    /// Attenuation of the direct signal β_D (1/m).
    pub beta_d: [f64; 3],
    /// Backscatter coefficient β_B (1/m).
    pub beta_b: [f64; 3],
    /// Veiling light B∞ (radiance of water at infinite range, [0, 1]).
    pub veiling_light: [f64; 3],
    /// Range at which a ray that hits nothing ends (m): it sees B∞(1 − e^{−β_B·r}).
    pub max_range: f64,
}

impl Default for WaterParams {
    fn default() -> Self {
        WaterPreset::Bundled.into()
    }
}

pub use uw_water::presets::WaterPreset;

impl From<WaterPreset> for WaterParams {
    /// The water of a preset ([`uw_water::presets`]), visibility range 20 m.
    fn from(preset: WaterPreset) -> Self {
        let w = preset.water();
        WaterParams { beta_d: w.attenuation, beta_b: w.backscatter, veiling_light: w.veiling_light, max_range: 20.0 }
    }
}

/// Exact pose of base_link in odom at time `t` (seconds from the start of the dive): a survey
/// leg along +x with sway, yaw and heave, slight roll and pitch.
pub fn base_pose(t: f64) -> Isometry3<f64> {
    let x = SURVEY_SPEED * t - 1.0;
    let y = 0.35 * (0.4 * t).sin();
    let z = SURVEY_ALTITUDE + 0.12 * (0.3 * t).sin();
    let yaw = 0.18 * (0.25 * t + 0.5).sin();
    let roll = 0.02 * (0.9 * t).sin();
    let pitch = 0.03 * (0.6 * t).cos();
    Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_euler_angles(roll, pitch, yaw))
}

/// The camera mount: base_link → camera_optical_frame, 0.4 m forward and 0.2 m below the origin
/// of base_link, looking forward and `pitch_deg` down (optical axes: x right, y down, z forward;
/// the image's top edge is forward when it looks straight down).
pub fn camera_mount(pitch_deg: f64) -> Isometry3<f64> {
    let p = pitch_deg.to_radians();
    let z = Vector3::new(p.cos(), 0.0, -p.sin());
    let x = Vector3::new(0.0, -1.0, 0.0);
    let y = z.cross(&x);
    let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    Isometry3::from_parts(Translation3::new(0.4, 0.0, -0.2), UnitQuaternion::from_rotation_matrix(&rot))
}

/// Pinhole intrinsics (fx, fy, cx, cy) used for a `width × height` dive: 64° horizontal FOV.
pub fn intrinsics(width: u32, height: u32) -> (f64, f64, f64, f64) {
    let f = 0.8 * width as f64;
    (f, f, width as f64 / 2.0, height as f64 / 2.0)
}

/// One rendered frame: the observed image, the water-free radiance and the depth.
#[derive(Debug, Clone)]
pub struct Frame {
    /// Observed rgb8 image (water, flicker, blur, noise).
    pub observed: image::RgbImage,
    /// Water-free radiance J as rgb8.
    pub clean: image::RgbImage,
    /// z-depth in the optical frame in metres (0 where the ray hit nothing).
    pub depth: Vec<f32>,
    /// Exposure gain applied to this frame.
    pub gain: f64,
    /// Blur length in pixels (0 when sharp).
    pub blur: u32,
}

/// The noise-free observation at camera pose `cam` (camera-to-world, optical axes): the
/// observed radiance before gain, blur and noise (row-major, [0, 1] per channel), the
/// water-free radiance and the z-depth.
fn observe(scene: &Scene, config: &SynthConfig, cam: &Isometry3<f64>) -> (Vec<[f64; 3]>, image::RgbImage, Vec<f32>) {
    let (w, h) = (config.width as usize, config.height as usize);
    let (fx, fy, cx, cy) = intrinsics(config.width, config.height);
    let water = &config.water;
    let origin = Point3::from(cam.translation.vector);
    /// One rendered row: observed radiance, water-free radiance, z-depth.
    type Row = (Vec<[f64; 3]>, Vec<[f64; 3]>, Vec<f32>);
    let rows: Vec<Row> = (0..h)
        .into_par_iter()
        .map(|v| {
            let mut obs = Vec::with_capacity(w);
            let mut clean = Vec::with_capacity(w);
            let mut depth = Vec::with_capacity(w);
            for u in 0..w {
                let dc = Vector3::new((u as f64 + 0.5 - cx) / fx, (v as f64 + 0.5 - cy) / fy, 1.0);
                let dn = dc.normalize();
                let d = cam.rotation * dn;
                match scene.intersect(&origin, &d, water.max_range) {
                    Some((t, n, m)) => {
                        let j = scene.shade(&(origin + d * t), &n, m);
                        let i: [f64; 3] = std::array::from_fn(|c| {
                            j[c] * (-water.beta_d[c] * t).exp()
                                + water.veiling_light[c] * (1.0 - (-water.beta_b[c] * t).exp())
                        });
                        obs.push(i);
                        clean.push(j);
                        depth.push((t * dn.z) as f32);
                    }
                    None => {
                        let t = water.max_range;
                        obs.push(std::array::from_fn(|c| {
                            water.veiling_light[c] * (1.0 - (-water.beta_b[c] * t).exp())
                        }));
                        clean.push([0.0; 3]);
                        depth.push(0.0);
                    }
                }
            }
            (obs, clean, depth)
        })
        .collect();
    let mut obs: Vec<[f64; 3]> = Vec::with_capacity(w * h);
    let mut clean = image::RgbImage::new(config.width, config.height);
    let mut depth = Vec::with_capacity(w * h);
    for (v, (o, c, d)) in rows.into_iter().enumerate() {
        for (u, px) in c.iter().enumerate() {
            clean.put_pixel(u as u32, v as u32, image::Rgb(px.map(to_u8)));
        }
        obs.extend(o);
        depth.extend(d);
    }
    (obs, clean, depth)
}

/// Renders frame `index` at camera pose `cam` (camera-to-world, optical axes).
pub fn render_frame(scene: &Scene, config: &SynthConfig, cam: &Isometry3<f64>, index: u64) -> Frame {
    let (w, h) = (config.width as usize, config.height as usize);
    let (obs, clean, depth) = observe(scene, config, cam);
    let mut rng = Rng::new(config.seed, 1000 + index);
    let gain = (1.0 + config.flicker * rng.normal()).clamp(0.7, 1.3);
    let blur = if rng.uniform() < config.blur_fraction { rng.range(4.0, 10.0) as u32 } else { 0 };
    let angle = rng.range(0.0, std::f64::consts::PI);
    let blurred = if blur > 0 { motion_blur(&obs, w, h, blur, angle) } else { obs };
    let mut observed = image::RgbImage::new(config.width, config.height);
    for (i, px) in blurred.iter().enumerate() {
        let val = px.map(|c| to_u8(c * gain + config.noise * rng.normal()));
        observed.put_pixel((i % w) as u32, (i / w) as u32, image::Rgb(val));
    }
    Frame { observed, clean, depth, gain, blur }
}

/// The best prediction of the noise-free observation at a camera pose `cam` known only up to
/// the dive's odometry noise: the mean of `samples` noise-free observations (before gain, blur
/// and noise) at poses drawn as the bag's `/odom` draws its errors, the base pose
/// (`cam` · mount⁻¹) shifted by N(0, σ_pos) per axis and turned by N(0, σ_yaw) about the vertical.
/// With `samples` 0 it is the noise-free observation at `cam` itself. `stream` seeds the draws.
pub fn expected_observation(
    scene: &Scene,
    config: &SynthConfig,
    cam: &Isometry3<f64>,
    samples: usize,
    stream: u64,
) -> image::RgbImage {
    let (w, h) = (config.width as usize, config.height as usize);
    let mount = camera_mount(config.camera_pitch_deg);
    let base = cam * mount.inverse();
    let (pos_noise, yaw_noise) = config.odom_noise;
    let mut rng = Rng::new(config.seed, 5000 + stream);
    let mut sum = vec![[0.0f64; 3]; w * h];
    for _ in 0..samples.max(1) {
        let pose = if samples == 0 {
            *cam
        } else {
            let shift = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * pos_noise;
            let turn = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_noise * rng.normal());
            Isometry3::from_parts(Translation3::from(base.translation.vector + shift), turn * base.rotation) * mount
        };
        for (acc, px) in sum.iter_mut().zip(observe(scene, config, &pose).0) {
            (0..3).for_each(|c| acc[c] += px[c]);
        }
    }
    let n = samples.max(1) as f64;
    let mut img = image::RgbImage::new(config.width, config.height);
    for (i, px) in sum.iter().enumerate() {
        img.put_pixel((i % w) as u32, (i / w) as u32, image::Rgb(px.map(|c| to_u8(c / n))));
    }
    img
}

/// Writes [`expected_observation`] of the synthetic dive whose truth is in `truth_dir`
/// (`NAME.gt/`, or the bag beside it) at the poses of `transforms` (frames 0, K, 2K, … with
/// `every` K > 0, else all) to `out/<basename of file_path>.png`; returns how many. The
/// transforms' intrinsics must be the dive's.
pub fn write_truth_views(
    truth_dir: &Path,
    transforms: &Path,
    out: &Path,
    every: usize,
    samples: usize,
) -> anyhow::Result<usize> {
    let dir = if truth_dir.is_dir() { truth_dir.to_path_buf() } else { truth_dir_for(truth_dir) };
    let dive_json = dir.join("dive.json");
    let text = std::fs::read(&dive_json).with_context(|| format!("reading {}", dive_json.display()))?;
    let dive: DiveTruth = serde_json::from_slice(&text).with_context(|| format!("parsing {}", dive_json.display()))?;
    let config = dive.config;
    config.validate().with_context(|| dive_json.display().to_string())?;
    let t = uw_nerf::dataset::Transforms::read(transforms)?;
    let scene = Scene::new(&config);
    let (fx, fy, cx, cy) = intrinsics(config.width, config.height);
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut written = 0;
    for (i, frame) in t.frames.iter().enumerate() {
        if every > 0 && !i.is_multiple_of(every) {
            continue;
        }
        let (k, cam) = t.frame_camera(i)?;
        let same = |a: f64, b: f64| (a - b).abs() <= 1e-6 * b.abs().max(1.0);
        anyhow::ensure!(
            (k.width, k.height) == (config.width, config.height)
                && same(k.fx, fx)
                && same(k.fy, fy)
                && same(k.cx, cx)
                && same(k.cy, cy),
            "frame {}: intrinsics {}x{} f {:.2}/{:.2} c {:.2}/{:.2} are not the dive's ({}x{} f {fx:.2}/{fy:.2} c {cx:.2}/{cy:.2})",
            frame.file_path,
            k.width,
            k.height,
            k.fx,
            k.fy,
            k.cx,
            k.cy,
            config.width,
            config.height
        );
        let img = expected_observation(&scene, &config, &cam, samples, i as u64);
        let path = out.join(crate::nerf::png_name(&frame.file_path));
        crate::frames::write_png(&path, &img)?;
        written += 1;
    }
    Ok(written)
}

fn to_u8(v: f64) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0).round() as u8
}

/// Averages `len` samples along direction `angle` (a linear motion-blur kernel).
fn motion_blur(img: &[[f64; 3]], w: usize, h: usize, len: u32, angle: f64) -> Vec<[f64; 3]> {
    let (dx, dy) = (angle.cos(), angle.sin());
    let half = (len as f64 - 1.0) / 2.0;
    let mut out = vec![[0.0; 3]; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut acc = [0.0; 3];
            for k in 0..len {
                let s = k as f64 - half;
                let sx = (x as f64 + s * dx).round().clamp(0.0, w as f64 - 1.0) as usize;
                let sy = (y as f64 + s * dy).round().clamp(0.0, h as f64 - 1.0) as usize;
                let p = img[sy * w + sx];
                for c in 0..3 {
                    acc[c] += p[c];
                }
            }
            out[y * w + x] = acc.map(|a| a / len as f64);
        }
    }
    out
}

/// Ground truth of one frame, as written to `NAME.gt/frames.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FrameTruth {
    /// Frame index (matches `frame_%04d.png` of `uwrecon frames`).
    pub index: usize,
    /// Image stamp, ns since the epoch.
    pub stamp_ns: u64,
    /// Exact camera-to-world pose (optical axes) as a row-major 4×4 matrix in the odom frame.
    pub camera_to_world: [[f64; 4]; 4],
    /// Exact base_link pose in odom, row-major 4×4.
    pub base_to_world: [[f64; 4]; 4],
    /// Exposure gain applied.
    pub gain: f64,
    /// Motion-blur length in pixels (0 = sharp).
    pub blur_px: u32,
}

/// Everything about the dive that is not per frame, as written to `NAME.gt/dive.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DiveTruth {
    /// The configuration that made the dive.
    pub config: SynthConfig,
    /// Intrinsics fx, fy, cx, cy.
    pub intrinsics: [f64; 4],
    /// base_link → camera_optical_frame, row-major 4×4.
    pub camera_mount: [[f64; 4]; 4],
    /// How to read the other files.
    pub notes: String,
}

fn matrix_rows(iso: &Isometry3<f64>) -> [[f64; 4]; 4] {
    let m = iso.to_homogeneous();
    std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))
}

/// What [`write_dive`] wrote.
#[derive(Debug, Clone)]
pub struct DiveSummary {
    /// The bag.
    pub bag: PathBuf,
    /// The ground-truth folder.
    pub truth_dir: PathBuf,
    /// Image frames written.
    pub frames: usize,
    /// Odometry messages written.
    pub odometry: usize,
}

/// The ground-truth folder of a bag: `dive.mcap` → `dive.gt/`.
pub fn truth_dir_for(bag: &Path) -> PathBuf {
    let stem = bag.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "dive".into());
    bag.with_file_name(format!("{stem}.gt"))
}

/// The exact camera-to-world poses of a synthetic dive's frames by image stamp (its
/// `NAME.gt/frames.json`), when the bag has a readable truth beside it.
pub fn true_camera_poses(bag: &Path) -> Option<std::collections::HashMap<u64, Isometry3<f64>>> {
    let text = std::fs::read(truth_dir_for(bag).join("frames.json")).ok()?;
    let frames: Vec<FrameTruth> = serde_json::from_slice(&text).ok()?;
    let pose = |m: &[[f64; 4]; 4]| {
        let rot = Matrix3::from_fn(|r, c| m[r][c]);
        let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rot));
        Isometry3::from_parts(Translation3::new(m[0][3], m[1][3], m[2][3]), rotation)
    };
    Some(frames.iter().map(|f| (f.stamp_ns, pose(&f.camera_to_world))).collect())
}

/// The water-free truth folder of a bag (`NAME.gt/clean/`), when there is one.
pub fn clean_truth_dir(bag: &Path) -> Option<PathBuf> {
    Some(truth_dir_for(bag).join("clean")).filter(|d| d.is_dir())
}

/// The water-free truth of frame `index` in `clean_dir` when it exists, decodes and is
/// `width × height` (a damaged or mis-sized one is logged and skipped).
pub fn clean_truth_frame(clean_dir: &Path, index: usize, width: u32, height: u32) -> Option<image::RgbImage> {
    truth_image(clean_dir, index, width, height).map(|img| img.into_rgb8())
}

/// The true z-depth of frame `index` in a synthetic dive's `depth_dir` (`NAME.gt/depth/`,
/// millimetres, 0 = no surface) when it exists, decodes and is `width × height` (a damaged or
/// mis-sized one is logged and skipped).
pub fn true_depth_frame(depth_dir: &Path, index: usize, width: u32, height: u32) -> Option<Vec<u16>> {
    truth_image(depth_dir, index, width, height).map(|img| img.into_luma16().into_raw())
}

/// `dir/frame_%04d.png` of frame `index` when it exists, decodes and is `width × height`.
fn truth_image(dir: &Path, index: usize, width: u32, height: u32) -> Option<image::DynamicImage> {
    let path = dir.join(format!("frame_{index:04}.png"));
    if !path.is_file() {
        return None;
    }
    match image::open(&path) {
        Ok(img) if (img.width(), img.height()) == (width, height) => Some(img),
        Ok(img) => {
            log::warn!("{}: {}x{}, not {width}x{height}: not scored", path.display(), img.width(), img.height());
            None
        }
        Err(e) => {
            log::warn!("{}: {e}: not scored", path.display());
            None
        }
    }
}

fn ns(t: f64) -> u64 {
    (t * 1e9).round().max(0.0) as u64
}

/// Writes a synthetic dive to `bag` and its ground truth to `NAME.gt/` beside it:
/// `dive.json` (config, intrinsics, mount, water), `frames.json` (exact poses per frame),
/// `clean/frame_%04d.png` (water-free radiance) and `depth/frame_%04d.png` (16-bit z-depth in
/// millimetres, 0 = no hit). Both are written under temporary names and renamed into place.
pub fn write_dive(config: &SynthConfig, bag: &Path) -> anyhow::Result<DiveSummary> {
    config.validate()?;
    let scene = Scene::new(config);
    let truth_dir = truth_dir_for(bag);
    let part_dir = truth_dir.with_extension("gt.part");
    if part_dir.exists() {
        std::fs::remove_dir_all(&part_dir)?;
    }
    std::fs::create_dir_all(part_dir.join("clean"))?;
    std::fs::create_dir_all(part_dir.join("depth"))?;

    let mut writer =
        BagWriter::create(bag, &WriterOptions { compression: BagCompression::Zstd, chunk_size: Some(128 << 10) })?;
    let image_topic = if config.compressed { "/camera/image_raw/compressed" } else { "/camera/image_raw" };
    writer.add_topic::<TFMessage>("/tf_static", TopicQos::TransientLocal)?;
    writer.add_topic::<Odometry>("/odom", TopicQos::Reliable)?;
    writer.add_topic::<CameraInfo>("/camera/camera_info", TopicQos::SensorData)?;
    if config.compressed {
        writer.add_topic::<uw_msgs::CompressedImage>(image_topic, TopicQos::SensorData)?;
    } else {
        writer.add_topic::<uw_msgs::Image>(image_topic, TopicQos::SensorData)?;
    }

    let t0 = config.start_time;
    let mount = camera_mount(config.camera_pitch_deg);
    let tf = TFMessage {
        transforms: vec![uw_msgs::TransformStamped {
            header: Header { stamp: Time::from_nanos(ns(t0)), frame_id: "base_link".into() },
            child_frame_id: "camera_optical_frame".into(),
            transform: isometry_to_transform(&mount),
        }],
    };
    writer.write("/tf_static", ns(t0), &tf)?;

    // Odometry from 0.2 s before the first frame to 0.2 s after the last.
    let lead = 0.2;
    let flight = config.flight();
    let n_odom = ((flight.duration() + 2.0 * lead) * config.odom_rate).ceil() as usize;
    let n_frames = (flight.duration() * config.fps).floor().max(1.0) as usize;
    let mut odometry = OdometrySource::new(
        config.odometry,
        config.odom_noise,
        flight,
        Rng::new(config.seed, 2),
        config.odom_rate,
        -lead,
    );
    let mut odom_count = 0usize;
    let mut next_odom = 0usize;
    let mut frames = Vec::with_capacity(n_frames);
    let (fx, fy, cx, cy) = intrinsics(config.width, config.height);

    let mut write_odom_until = |writer: &mut BagWriter, until: f64, next: &mut usize| -> anyhow::Result<()> {
        while *next < n_odom {
            let t = *next as f64 / config.odom_rate;
            if t > until {
                break;
            }
            let pose = flight.base_pose(t - lead);
            let dt = 1e-3;
            let ahead = flight.base_pose(t - lead + dt);
            let vel_world = (ahead.translation.vector - pose.translation.vector) / dt;
            let vel_body = pose.rotation.inverse() * vel_world;
            let dq = pose.rotation.inverse() * ahead.rotation;
            let ang_body = dq.scaled_axis() / dt;
            let sample = odometry.next(t - lead);
            let noisy = sample.pose;
            let cov = sample.covariance();
            let stamp = ns(t0 + t);
            let odom = Odometry {
                header: Header { stamp: Time::from_nanos(stamp), frame_id: "odom".into() },
                child_frame_id: "base_link".into(),
                pose: uw_msgs::PoseWithCovariance { pose: isometry_to_pose(&noisy), covariance: cov },
                twist: uw_msgs::TwistWithCovariance {
                    twist: uw_msgs::Twist {
                        linear: uw_msgs::Vector3 { x: vel_body.x, y: vel_body.y, z: vel_body.z },
                        angular: uw_msgs::Vector3 { x: ang_body.x, y: ang_body.y, z: ang_body.z },
                    },
                    covariance: cov,
                },
            };
            writer.write("/odom", stamp + 1_000_000, &odom)?;
            *next += 1;
        }
        Ok(())
    };

    for k in 0..n_frames {
        let t = lead + k as f64 / config.fps;
        write_odom_until(&mut writer, t, &mut next_odom)?;
        let base = flight.base_pose(t - lead);
        let cam = base * mount;
        let frame = render_frame(&scene, config, &cam, k as u64);
        let stamp = ns(t0 + t);
        let header = Header { stamp: Time::from_nanos(stamp), frame_id: "camera_optical_frame".into() };
        let info = CameraInfo::pinhole(header.clone(), config.width, config.height, fx, fy, cx, cy);
        let log_time = stamp + 3_000_000;
        writer.write("/camera/camera_info", log_time, &info)?;
        if config.compressed {
            let msg = rgb8_to_compressed(&frame.observed, Codec::Jpeg { quality: config.jpeg_quality }, header)?;
            writer.write(image_topic, log_time, &msg)?;
        } else {
            writer.write(image_topic, log_time, &rgb8_to_image(&frame.observed, header))?;
        }
        frame.clean.save(part_dir.join(format!("clean/frame_{k:04}.png")))?;
        let depth_mm: Vec<u16> = frame.depth.iter().map(|d| (d * 1000.0).round().clamp(0.0, 65535.0) as u16).collect();
        let depth_img = image::ImageBuffer::<image::Luma<u16>, _>::from_raw(config.width, config.height, depth_mm)
            .ok_or_else(|| anyhow::anyhow!("depth buffer size"))?;
        depth_img.save(part_dir.join(format!("depth/frame_{k:04}.png")))?;
        frames.push(FrameTruth {
            index: k,
            stamp_ns: stamp,
            camera_to_world: matrix_rows(&cam),
            base_to_world: matrix_rows(&base),
            gain: frame.gain,
            blur_px: frame.blur,
        });
    }
    write_odom_until(&mut writer, f64::INFINITY, &mut next_odom)?;
    odom_count += next_odom;
    let bag_path = writer.finish()?;

    let dive = DiveTruth {
        config: config.clone(),
        intrinsics: [fx, fy, cx, cy],
        camera_mount: matrix_rows(&mount),
        notes: "Poses are exact (the bag's /odom has noise or drifts: config.odometry). Matrices are row-major 4x4 in the odom frame; \
                camera_to_world uses optical axes (x right, y down, z forward). clean/ holds the water-free \
                radiance J; depth/ the z-depth in mm (16-bit, 0 = no hit). The observed image is \
                I = J*exp(-beta_d*r) + B_inf*(1-exp(-beta_b*r)), r the range along the ray, then gain, blur, noise."
            .into(),
    };
    std::fs::write(part_dir.join("dive.json"), serde_json::to_string_pretty(&dive)?)?;
    std::fs::write(part_dir.join("frames.json"), serde_json::to_string_pretty(&frames)?)?;
    uw_common::replace_dir(&part_dir, &truth_dir)?;
    Ok(DiveSummary { bag: bag_path, truth_dir, frames: n_frames, odometry: odom_count })
}

mod scene;
mod survey;

pub use scene::Scene;
pub use survey::{
    DeadReckoning, Flight, OdometryModel, OdometrySample, OdometrySource, SURVEY_ALTITUDE, SURVEY_SPEED, Survey,
};

#[cfg(test)]
mod tests;
