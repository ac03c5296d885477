//! `uwrecon train` and `uwrecon render`: the NeRF of `uw_nerf` on a nerfstudio dataset, with
//! held-out evaluation (docs/evaluation.md) and renders at the poses of a `transforms.json`.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;
use serde::Serialize;
use uw_nerf::dataset::{DatasetFrame, Transforms, load_dataset};
use uw_nerf::{KeyframeImage, MediumView, NerfConfig, Trainer};
pub use uw_session::Budget;
use uw_session::evaluation::{EvalPoses, EvalRow, HeldFrame, HeldOut, baselines};
use uw_session::params::NerfNodeParams;
use uw_session::{Session, SessionConfig};
use uw_water::fit::WaterFit;
use uw_water::restore::RestoreOptions;

/// Options of `uwrecon train`.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// Model and training parameters.
    pub config: NerfConfig,
    /// How long.
    pub budget: Budget,
    /// Hold out every K-th frame (frames 0, K, 2K, …) for evaluation; 0 = none.
    pub holdout: usize,
    /// Training times (seconds) at which the held-out frames are scored; the end is always
    /// scored.
    pub eval_at: Vec<f64>,
    /// Seconds of wall time between checkpoints (0 = only at the end).
    pub checkpoint_every: f64,
    /// Continue from MODEL/checkpoint.uwnerf when it exists.
    pub resume: bool,
    /// Show progress.
    pub progress: bool,
    /// Which backend trains.
    pub backend: uw_nerf::BackendChoice,
}

/// What a training run did.
#[derive(Debug, Clone, Serialize)]
pub struct TrainSummary {
    /// Frames trained on.
    pub train_frames: usize,
    /// Frames held out.
    pub held_out: usize,
    /// Steps done (in total, counting a resumed checkpoint's).
    pub steps: u64,
    /// Seconds of training in this run.
    pub train_seconds: f64,
    /// Samples per second through the network (training).
    pub samples_per_second: f64,
    /// Steps skipped for a non-finite loss.
    pub skipped_steps: u64,
    /// Backend.
    pub backend: String,
    /// The fitted water (zero coefficients without a medium model).
    pub water: uw_nerf::WaterEstimate,
    /// Smallest and largest learnt keyframe exposure gain over keyframes and channels (both 1
    /// without the exposure term, `train.exposure`).
    pub exposure_range: [f32; 2],
    /// Evaluations (the baselines first).
    pub eval: Vec<EvalRow>,
}

/// Smallest and largest of the keyframes' per-channel exposure gains ([1, 1] for none).
pub fn exposure_range(gains: &[[f32; 3]]) -> [f32; 2] {
    let all = gains.iter().flatten();
    let lo = all.clone().copied().fold(f32::INFINITY, f32::min);
    let hi = all.copied().fold(f32::NEG_INFINITY, f32::max);
    if lo.is_finite() && hi.is_finite() { [lo, hi] } else { [1.0, 1.0] }
}

/// The checkpoint file of a model folder (or the file itself when `model` is one).
pub fn checkpoint_path(model: &Path) -> PathBuf {
    if model.is_file() { model.to_path_buf() } else { model.join(uw_nerf::checkpoint::FILE_NAME) }
}

/// Loads the NeRF parameters of `path` (the `nerf:` section of a `uwrecon --config` file, a
/// `nerf_node` params file, or the fields at top level). nerf_node's own settings (checkpoints,
/// renders, ...) may be there; they are checked and ignored.
pub fn load_config(path: &Path) -> anyhow::Result<NerfConfig> {
    let p: NerfNodeParams = crate::config::load_section(path, "nerf_node", "nerf")?;
    p.validate().map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(p.nerf)
}

/// Writes RGB8 pixels as PNG.
pub(crate) fn write_rgb_png(path: &Path, w: u32, h: u32, rgb: Vec<u8>) -> anyhow::Result<()> {
    let img = image::RgbImage::from_raw(w, h, rgb).context("render size")?;
    crate::frames::write_png(path, &img)
}

/// Output name of a frame: the basename of its `file_path`, as PNG.
pub(crate) fn png_name(file_path: &str) -> String {
    let base = Path::new(file_path).file_stem().and_then(|s| s.to_str()).unwrap_or("frame");
    format!("{base}.png")
}

/// Trains on `DATASET/transforms.json` and writes `MODEL/checkpoint.uwnerf`, `MODEL/eval.json`
/// and the final renders of the held-out frames to `MODEL/holdout/`.
pub fn train(dataset: &Path, model: &Path, opts: &TrainOptions) -> anyhow::Result<TrainSummary> {
    let (_, frames) = load_dataset(dataset)?;
    anyhow::ensure!(!frames.is_empty(), "{}: the dataset has no frames", dataset.display());
    let k = opts.holdout;
    let is_held = |i: usize| k > 0 && frames.len() > 1 && i.is_multiple_of(k);
    let train_frames: Vec<&DatasetFrame> =
        frames.iter().enumerate().filter(|(i, _)| !is_held(*i)).map(|f| f.1).collect();
    let held: Vec<&DatasetFrame> = frames.iter().enumerate().filter(|(i, _)| is_held(*i)).map(|f| f.1).collect();
    std::fs::create_dir_all(model).with_context(|| format!("creating {}", model.display()))?;
    let ckpt = checkpoint_path(model);
    let trainer = if opts.resume && ckpt.exists() {
        let t = Trainer::load_on(&ckpt, opts.backend)?;
        log::info!("resumed {} at step {} with {} keyframes", ckpt.display(), t.step_count(), t.keyframes().len());
        t
    } else {
        let mut t = Trainer::on(opts.config.clone(), opts.backend)?;
        for f in &train_frames {
            t.add_keyframe(KeyframeImage::Rgb8(f.image.as_raw()), f.intrinsics, f.pose)
                .with_context(|| format!("keyframe {}", f.file_path))?;
        }
        t
    };
    log::info!(
        "training on {} frames ({} held out) with {}, {} occupancy cells",
        train_frames.len(),
        held.len(),
        trainer.backend_description(),
        trainer.occupancy().cell_count()
    );
    let (w, h) = frames.first().map(|f| (f.image.width() as usize, f.image.height() as usize)).unwrap_or_default();
    fn pixels<'a>(f: &[&'a DatasetFrame]) -> Vec<&'a [u8]> {
        f.iter().map(|f| f.image.as_raw().as_slice()).collect()
    }
    let mut eval = baselines(&pixels(&train_frames), &pixels(&held), w, h)?.unwrap_or_default();
    let held_frames = held
        .iter()
        .enumerate()
        .map(|(index, f)| HeldFrame {
            index,
            stamp_ns: 0,
            pose: f.pose,
            intrinsics: f.intrinsics,
            image: f.image.clone(),
            raw: None,
        })
        .collect();
    let schedule = opts.eval_at.iter().filter(|t| **t > 0.0).map(|t| Budget::Seconds(*t)).collect();
    let config = SessionConfig {
        checkpoint: Some(ckpt.clone()),
        checkpoint_every: (opts.checkpoint_every > 0.0).then(|| Duration::from_secs_f64(opts.checkpoint_every)),
        ..SessionConfig::default()
    };
    let mut session = Session::<(), HeldOut>::new(trainer, config, HeldOut::new(held_frames, schedule, None, None))?;
    let bar_len = match opts.budget {
        Budget::Seconds(s) => s.ceil() as u64,
        Budget::Steps(n) => n,
    };
    let bar = crate::progress::bar(opts.progress, bar_len, "train");
    session.train_until(
        |clock| opts.budget.reached(clock),
        None,
        |trainer, clock| {
            if clock.steps.is_multiple_of(50) {
                let st = trainer.last_step();
                log::debug!(
                    "step {}: loss {:.5}, {} rays, {:.1} samples/ray, {} of {} cells occupied",
                    trainer.step_count(),
                    st.loss,
                    st.rays,
                    st.samples as f64 / st.rays.max(1) as f64,
                    trainer.occupancy().occupied_count(),
                    trainer.occupancy().cell_count()
                );
            }
            bar.set_position(match opts.budget {
                Budget::Seconds(_) => clock.seconds as u64,
                Budget::Steps(_) => clock.steps,
            });
        },
    )?;
    bar.finish_and_clear();
    let (trained, held_out, clock) = session.flushed_parts()?;
    if !held_out.frames().is_empty() {
        let holdout_dir = model.join("holdout");
        std::fs::create_dir_all(&holdout_dir)?;
        held_out.evaluate(trained, clock, None, EvalPoses::System, |f, r, rgb| {
            let name = png_name(&held[f.index].file_path);
            Ok(write_rgb_png(&holdout_dir.join(name), r.width, r.height, rgb.to_vec())?)
        })?;
    }
    eval.extend(held_out.rows().iter().cloned());
    session.save_checkpoint()?;
    let (clock, trainer) = (session.clock(), session.trainer());
    let summary = TrainSummary {
        train_frames: train_frames.len(),
        held_out: held.len(),
        steps: trainer.step_count(),
        train_seconds: clock.seconds,
        samples_per_second: clock.samples_per_second(),
        skipped_steps: trainer.counters().skipped_steps,
        backend: trainer.backend_description(),
        water: trainer.water(),
        exposure_range: exposure_range(&trainer.exposures()),
        eval,
    };
    uw_common::write_atomic(&model.join("eval.json"), serde_json::to_string_pretty(&summary)?.as_bytes())?;
    Ok(summary)
}

/// What `uwrecon render` shows.
#[derive(Debug, Clone, PartialEq)]
pub enum RenderMedium {
    /// The scene through the water, as the camera sees it.
    On,
    /// The water-free scene: the render through the NeRF's water with the water in `water`
    /// (default `MODEL/water.json`, written by `uwrecon run` and nerf_node) taken out, as a
    /// frame is restored; the object field's own color when there is no such file.
    Off {
        /// The water file (`None`: the model's own, when it has one).
        water: Option<PathBuf>,
    },
}

/// What a render run did.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderSummary {
    /// Frames rendered.
    pub frames: usize,
    /// Which water water-free renders went through (None when rendering through the water).
    pub water: Option<String>,
    /// Water-free frames that fell back to the object field's color (a render with nothing to
    /// restore, e.g. of one colour).
    pub fallbacks: usize,
    /// Seconds spent rendering (water-free renders through a fit: with the restoration; reading
    /// and writing not counted).
    pub render_seconds: f64,
    /// Rays rendered (each frame's pixels).
    pub rays: usize,
    /// Network evaluations of those rays (of the render kept, where a water-free render fell
    /// back to another).
    pub samples: usize,
}

impl RenderSummary {
    /// One line of render speed: seconds per frame, rays per second, samples per ray.
    pub fn speed(&self) -> String {
        let per_frame = self.render_seconds / self.frames.max(1) as f64;
        let rays_per_s = self.rays as f64 / self.render_seconds.max(1e-9);
        let per_ray = self.samples as f64 / self.rays.max(1) as f64;
        format!("{per_frame:.2} s per frame, {rays_per_s:.0} rays/s, {per_ray:.1} samples per ray")
    }
}

/// Renders every frame of `transforms` with the model in `model` to `OUT/<name>.png` (and the
/// depth to `OUT/depth/` with `depth`; each water-free pixel's confidence to
/// `OUT/confidence/` when a fitted water is taken out).
pub fn render(
    model: &Path,
    transforms: &Path,
    out: &Path,
    depth: bool,
    scale: f64,
    medium: &RenderMedium,
    backend: uw_nerf::BackendChoice,
) -> anyhow::Result<RenderSummary> {
    let mut trainer = Trainer::load_on(&checkpoint_path(model), backend)?;
    log::info!("NeRF backend: {}", trainer.backend_description());
    let t = Transforms::read(transforms)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    if depth {
        std::fs::create_dir_all(out.join("depth"))?;
    }
    let (fit, water) = match medium {
        RenderMedium::On => (None, None),
        RenderMedium::Off { water } => water_free_fit(model, water.as_deref())?,
    };
    if fit.is_some() {
        std::fs::create_dir_all(out.join("confidence"))?;
    }
    let view = if *medium == RenderMedium::On { MediumView::WithWater } else { MediumView::WaterFree };
    let options = RestoreOptions::default();
    let far = trainer.config().march.far_m as f32;
    let (mut fallbacks, mut render_seconds, mut rays, mut samples) = (0, 0.0, 0, 0);
    for i in 0..t.frames.len() {
        let (intr, pose) = t.frame_camera(i).map_err(|e| anyhow::anyhow!("{}: {e}", transforms.display()))?;
        let name = png_name(&t.frames[i].file_path);
        let started = std::time::Instant::now();
        let v = uw_session::render_in_view(&mut trainer, fit.as_ref(), &options, view, &pose, &intr, scale)?;
        render_seconds += started.elapsed().as_secs_f64();
        let r = v.rendered;
        (rays, samples) = (rays + r.rgb.len(), samples + r.samples);
        if let Some(reason) = v.fallback {
            log::warn!("{name}: {reason}; the object field's color instead");
            fallbacks += 1;
        }
        if let Some(confidence) = v.confidence {
            let confidence = image::GrayImage::from_raw(r.width, r.height, confidence).context("confidence size")?;
            crate::frames::write_png(&out.join("confidence").join(&name), &confidence)?;
        }
        if depth {
            write_depth_png(&out.join("depth").join(&name), &r, far)?;
        }
        write_rgb_png(&out.join(&name), r.width, r.height, r.to_rgb8())?;
    }
    Ok(RenderSummary { frames: t.frames.len(), water, fallbacks, render_seconds, rays, samples })
}

/// The water a water-free render takes out, and a line saying which: `file` (or the model's
/// own `water.json`) when it is there (its values checked; whoever saved it judged the fit
/// trustworthy), else none (the object field's color).
fn water_free_fit(model: &Path, file: Option<&Path>) -> anyhow::Result<(Option<WaterFit>, Option<String>)> {
    let path = file.map_or_else(|| uw_water::saved::path_in(model), Path::to_path_buf);
    let fit = match uw_water::saved::SavedWater::load(&path)? {
        Some(fit) => fit,
        None if file.is_some() => anyhow::bail!("{}: no such water file", path.display()),
        None => return Ok((None, Some("the NeRF's own medium (the model has no water.json)".into()))),
    };
    let line = format!(
        "the water of {}: attenuation {:.3?} /m, backscatter {:.3?} /m, veiling light {:.3?}",
        path.display(),
        fit.medium.attenuation,
        fit.medium.backscatter,
        fit.water
    );
    Ok((Some(fit), Some(line)))
}

/// Writes the depth of a render as a 16-bit PNG in millimetres (0 where nothing was hit within
/// `far_m`).
pub(crate) fn write_depth_png(path: &Path, r: &uw_nerf::Rendered, far_m: f32) -> anyhow::Result<()> {
    let mm: Vec<u16> = r
        .depth
        .iter()
        .map(
            |&d| if d >= 0.999 * far_m || !d.is_finite() { 0 } else { (d * 1000.0).round().clamp(0.0, 65535.0) as u16 },
        )
        .collect();
    let img =
        image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(r.width, r.height, mm).context("depth size")?;
    crate::frames::write_png(path, &img)
}

#[cfg(test)]
mod tests {
    #[test]
    fn documented_params_file_holds_the_defaults() {
        let p = std::path::PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("set by cargo test"))
            .join("../../launch_scripts/params/nerf.yaml");
        let params: uw_session::params::NerfNodeParams = crate::config::load_section(&p, "nerf_node", "nerf").unwrap();
        assert_eq!(params, uw_session::params::NerfNodeParams::default());
    }
}
