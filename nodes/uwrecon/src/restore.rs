//! `uwrecon restore`: every frame of a bag with the water taken out, by the NeRF's depth at the
//! frame's pose and a water fitted to the bag's frames ([`uw_water::fit`]) or the NeRF's own
//! ([`uw_nerf::Trainer::restore`]), as `DIR/frame_%04d.png` in bag order (the numbering of
//! `uwrecon frames`), with each pixel's confidence in `DIR/confidence/frame_%04d.png` and the
//! fitted water in `DIR/water.json` (for `uwrecon render --medium off --water`).

use std::path::Path;

use anyhow::Context;
use uw_bag::BagReader;
use uw_keyframe::params::KeyframeParams;
use uw_nerf::Trainer;
use uw_nerf::camera::Intrinsics;
use uw_water::fit::{DepthImage, FitView, WaterFit, WaterFitOptions, fit_water};
pub use uw_water::restore::WaterSource;
use uw_water::restore::{Restore, RestoreOptions, RestoreWater};

use crate::dive::{Ingest, IngestLoop, Ingested, Navigation};
use crate::sample::EvenSample;

/// What a restore run did.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct RestoreSummary {
    /// Image messages read.
    pub frames: usize,
    /// Frames restored and written.
    pub restored: usize,
    /// Frames without a pose (not written).
    pub no_pose: usize,
    /// Frames that did not decode or did not fit the camera info (not written).
    pub skipped: usize,
    /// Frames refused as they had nothing to restore (one colour, a channel all zero; not
    /// written).
    pub refused: usize,
    /// Frames with no surface within the visibility range, written unchanged.
    pub passed_through: usize,
    /// Mean confidence of each channel's restoration (R, G, B) over the frames' pixels with a
    /// surface, in [0, 1]: below 1 where the gain was bounded
    /// ([`uw_water::restore::RestoreOptions::max_gain`]) or a channel's water was extrapolated.
    pub mean_confidence: [f32; 3],
    /// Share of the written pixels whose ray met no surface within the visibility range (black).
    pub no_surface_fraction: f64,
    /// Share of the written pixels with a channel clamped to [0, 1].
    pub clamped_fraction: f64,
    /// Smallest and largest exposure gain the frames were divided by (1, 1 without the
    /// exposure fit).
    pub exposure_gain_range: (f32, f32),
    /// Frames outside the water fit whose gain could not be fitted (divided by 1).
    pub gain_fallbacks: usize,
    /// The water the frames were restored through.
    pub water: Option<WaterReport>,
    /// Mean estimated noise of the restored channels (R, G, B) before denoising.
    pub mean_noise_sigma: [f32; 3],
    /// Against a synthetic dive's water-free truth (`NAME.gt/clean/`, when there is one): the
    /// raw frames and the restored ones (cSNR, PSNR, SSIM, means over the frames with a truth;
    /// `train_seconds` 0: a checkpoint does not keep it).
    pub vs_truth: Option<[uw_session::evaluation::EvalRow; 2]>,
}

/// The water frames were restored through.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize)]
pub struct WaterReport {
    /// Where it came from ([`WaterSource::Model`] also when the fit failed).
    pub source: WaterSource,
    /// Attenuation β_d per channel, per metre.
    pub attenuation: [f32; 3],
    /// Backscatter β_b per channel, per metre.
    pub backscatter: [f32; 3],
    /// Veiling light B∞ (the fit), or the mean water color (the model).
    pub color: [f32; 3],
    /// Frames in the fit. The `fit_*` fields describe the fit also when it was refused
    /// (`fit_failed` says why, and `source` is then the model); they are 0 when none was made.
    pub fit_frames: usize,
    /// Surface points of the fit.
    pub fit_points: usize,
    /// Observations of those points.
    pub fit_observations: usize,
    /// Root mean square residual of the fit per channel.
    pub fit_rms: [f32; 3],
    /// How consistent the NeRF's depth was across the fit's frames
    /// ([`uw_water::fit::WaterFit::depth_agreement`]).
    pub fit_depth_agreement: f32,
    /// The fit per channel and how sure it is (None when no fit was made).
    pub fit_channels: Option<[uw_water::fit::ChannelFit; 3]>,
    /// The ranges the fit's curves were measured over ([`WaterFit::ranges_seen`]), metres.
    pub fit_ranges_seen_m: [f32; 2],
    /// How well the fit predicted views left out of it ([`WaterFit::held_out`]).
    pub fit_held_out: Option<uw_water::fit::HeldOutPrediction>,
    /// Why the fit was not used, when it failed or was not trusted ([`WaterFit::trust`]).
    pub fit_failed: Option<String>,
}

/// Frames the water fit keeps in memory at most: their RGB and depth within this many bytes
/// (1280×720 frames with half-resolution depth: about 140), and never more than
/// [`FIT_MAX_FRAMES`].
pub const FIT_MEMORY_BUDGET: usize = 512 << 20;

/// Most frames the water fit takes, whatever their size.
pub const FIT_MAX_FRAMES: usize = 400;

/// A frame for the water fit: its pixels, the NeRF's depth at its pose, and its sharpness.
pub(crate) struct FitFrame {
    /// Number in the image stream.
    pub index: usize,
    /// Sharpness ([`uw_keyframe::sharpness::sharpness`]).
    pub sharpness: f64,
    /// RGB8, the camera's size.
    pub rgb: Vec<u8>,
    /// The NeRF's surface depth at `pose`.
    pub depth: DepthImage,
    /// Camera to world (odom), optical axes.
    pub pose: nalgebra::Isometry3<f64>,
}

impl FitFrame {
    fn view(&self) -> FitView<'_> {
        FitView { rgb: &self.rgb, depth: &self.depth, pose: self.pose }
    }
}

/// Frames less sharp than this fraction of the median sharpness of the sampled frames stay out
/// of the water fit (motion blur mixes neighbouring colors, which the fit would take for water);
/// they are restored with a gain from the fitted points.
pub const FIT_MIN_RELATIVE_SHARPNESS: f64 = 0.5;

/// The water fitted to some frames.
pub(crate) struct FramesWater {
    /// The fit; `None` when it failed (the report says why).
    pub fit: Option<WaterFit>,
    /// The gain of each frame given that took part in the fit.
    pub gains: Vec<Option<f32>>,
    /// What to report.
    pub report: WaterReport,
}

impl FramesWater {
    /// The gain of `frame`, the `slot`-th frame given to the fit, or of a frame not given
    /// (`slot` None): from the fit when it took part, else from the fitted points.
    pub fn gain(&self, slot: Option<usize>, frame: FitView, intrinsics: &Intrinsics, far: f32) -> Option<f32> {
        let fit = self.fit.as_ref()?;
        slot.and_then(|k| self.gains.get(k).copied().flatten())
            .or_else(|| fit.gain_of(&frame, intrinsics, far, &WaterFitOptions::default()))
    }
}

impl WaterReport {
    /// Fills in the `fit_*` fields from `fit`, made of `frames` frames (the water used stays).
    fn describe_fit(&mut self, fit: &WaterFit, frames: usize) {
        self.fit_frames = frames;
        self.fit_points = fit.points.len();
        self.fit_observations = fit.observations;
        self.fit_rms = fit.rms;
        self.fit_depth_agreement = fit.depth_agreement;
        self.fit_channels = Some(fit.channels());
        self.fit_ranges_seen_m = fit.ranges_seen;
        self.fit_held_out = fit.held_out;
    }

    /// A refused fit's size and how sure it was, for the messages: `None` when the fit was used
    /// or none was made (its water per channel is in `fit_channels`).
    pub fn refused_fit(&self) -> Option<String> {
        (self.source == WaterSource::Model && self.fit_channels.is_some()).then(|| {
            format!(
                "the fit not used: {} frames, {} surface points, depth agreement {:.0} %, {}, ranges seen {:.1}-{:.1} m",
                self.fit_frames,
                self.fit_points,
                100.0 * self.fit_depth_agreement,
                uw_water::fit::held_out_summary(self.fit_held_out.as_ref()),
                self.fit_ranges_seen_m[0],
                self.fit_ranges_seen_m[1],
            )
        })
    }
}

/// The NeRF's own water, as reported.
fn model_report(trainer: &Trainer) -> WaterReport {
    let w = trainer.water();
    WaterReport {
        source: WaterSource::Model,
        attenuation: w.attenuation.map(|v| v as f32),
        backscatter: w.backscatter.map(|v| v as f32),
        color: w.color.map(|v| v as f32),
        fit_frames: 0,
        fit_points: 0,
        fit_observations: 0,
        fit_rms: [0.0; 3],
        fit_depth_agreement: 0.0,
        fit_channels: None,
        fit_ranges_seen_m: [0.0; 2],
        fit_held_out: None,
        fit_failed: None,
    }
}

/// Share of the depth pixels with a surface within `far` below which the frames count as open
/// water (nothing for the water fit to see).
pub const OPEN_WATER_SURFACE_SHARE: f64 = 0.01;

/// Fits the water to the sharp ones among `frames` ([`FIT_MIN_RELATIVE_SHARPNESS`]), starting
/// also from the NeRF's own water; a fit that [`WaterFit::trust`] refuses at
/// `min_depth_agreement` is reported and not used.
pub(crate) fn fit_frames_water(
    trainer: &Trainer,
    frames: &[FitFrame],
    intrinsics: &Intrinsics,
    min_depth_agreement: f32,
) -> FramesWater {
    let mut report = model_report(trainer);
    let far = trainer.config().march.far_m as f32;
    let (surface, depth_pixels) = frames.iter().fold((0usize, 0usize), |(s, n), f| {
        (s + f.depth.z.iter().filter(|z| z.is_finite() && **z > 0.0 && **z < far).count(), n + f.depth.z.len())
    });
    if (surface as f64) < OPEN_WATER_SURFACE_SHARE * depth_pixels as f64 {
        let why = format!(
            "no surface within the visibility range ({far} m) in {:.1}% of the {} sampled frames' pixels (open \
             water): no water to fit; frames without a surface in view pass through unchanged",
            100.0 * surface as f64 / depth_pixels.max(1) as f64,
            frames.len()
        );
        log::warn!("{why}");
        report.fit_failed = Some(why);
        return FramesWater { fit: None, gains: vec![None; frames.len()], report };
    }
    let mut sharpness: Vec<f64> = frames.iter().map(|k| k.sharpness).filter(|s| s.is_finite()).collect();
    sharpness.sort_by(f64::total_cmp);
    let floor = sharpness.get(sharpness.len() / 2).map_or(0.0, |m| FIT_MIN_RELATIVE_SHARPNESS * m);
    let taking: Vec<usize> = (0..frames.len()).filter(|&k| frames[k].sharpness >= floor).collect();
    let views: Vec<FitView> = taking.iter().map(|&k| frames[k].view()).collect();
    let (medium, color) = trainer.water().as_prior();
    let mut gains = vec![None; frames.len()];
    let started = std::time::Instant::now();
    let fitted = fit_water(&views, intrinsics, far, Some((&medium, &color)), &WaterFitOptions::default())
        .map_err(|e| e.to_string())
        .and_then(|fit| {
            report.describe_fit(&fit, views.len());
            fit.trust(min_depth_agreement).map(|()| fit)
        });
    match fitted {
        Ok(fit) => {
            log::info!(
                "water fitted to {} frames ({} points, {} observations) in {:.1} s",
                views.len(),
                fit.points.len(),
                fit.observations,
                started.elapsed().as_secs_f64()
            );
            for (&k, g) in taking.iter().zip(&fit.gains) {
                gains[k] = Some(*g);
            }
            report.source = WaterSource::Fit;
            report.attenuation = fit.medium.attenuation;
            report.backscatter = fit.medium.backscatter;
            report.color = fit.water;
            for (name, c) in ["red", "green", "blue"].iter().zip(fit.channels()) {
                if c.veil_at_bound {
                    log::warn!(
                        "the {name} veiling light ended at its bound: its water is trusted within the ranges seen \
                         ({:.1}-{:.1} m) only",
                        fit.ranges_seen[0],
                        fit.ranges_seen[1]
                    );
                }
            }
            FramesWater { fit: Some(fit), gains, report }
        }
        Err(e) => {
            log::warn!("water fit not used ({e}); restoring through the NeRF's own water");
            report.fit_failed = Some(e);
            FramesWater { fit: None, gains, report }
        }
    }
}

/// What `uwrecon restore` is asked.
#[derive(Debug, Clone, PartialEq)]
pub struct RestoreRequest {
    /// Image topic (`None`: the bag's only one).
    pub topic: Option<String>,
    /// Where the water comes from.
    pub water: WaterSource,
    /// Fewest [`WaterFit::depth_agreement`] a fit needs to be used, [0, 1]. Default
    /// [`uw_water::fit::DEFAULT_MIN_DEPTH_AGREEMENT`].
    pub min_depth_agreement: f32,
    /// How each frame is restored.
    pub options: RestoreOptions,
    /// Show progress.
    pub progress: bool,
}

impl Default for RestoreRequest {
    fn default() -> Self {
        RestoreRequest {
            topic: None,
            water: WaterSource::Fit,
            min_depth_agreement: uw_water::fit::DEFAULT_MIN_DEPTH_AGREEMENT,
            options: RestoreOptions::default(),
            progress: false,
        }
    }
}

/// Restores every frame of `bag` with the model in `trainer` into `out`, as `request` says.
pub fn restore_bag(
    bag: &BagReader,
    trainer: &mut Trainer,
    out: &Path,
    request: &RestoreRequest,
) -> anyhow::Result<RestoreSummary> {
    let RestoreRequest { topic, water, min_depth_agreement, options, progress } = request;
    let (topic, water, progress, options) = (topic.as_deref(), *water, *progress, options);
    options.validate().map_err(|e| anyhow::anyhow!("restore options: {e}"))?;
    anyhow::ensure!(
        (0.0..=1.0).contains(min_depth_agreement),
        "min depth agreement {min_depth_agreement} outside [0, 1]"
    );
    let topic = crate::frames::choose_image_topic(bag, topic)?;
    let nav = Navigation::load(bag, &KeyframeParams::default())?;
    let intrinsics = nav.intrinsics()?;
    let confidence_dir = out.join("confidence");
    std::fs::create_dir_all(&confidence_dir).with_context(|| format!("creating {}", confidence_dir.display()))?;
    let far = trainer.config().march.far_m as f32;
    let (w, h) = (intrinsics.width as usize, intrinsics.height as usize);
    let depth_pixels = ((w as f64 * options.depth_scale).round().max(1.0) as usize)
        * ((h as f64 * options.depth_scale).round().max(1.0) as usize);
    let mut sample = EvenSample::new(1, (FIT_MEMORY_BUDGET / (w * h * 3 + depth_pixels * 4)).clamp(8, FIT_MAX_FRAMES));
    let frames_water = if water == WaterSource::Fit {
        let mut ingest = Ingest::new(&nav, None)?;
        let mut posed = 0usize;
        crate::dive::ingest_topic(bag, &topic, &mut ingest, IngestLoop::new("depth", progress), |index, result| {
            let Ingested::Posed(f) = result else { return Ok(()) };
            if sample.takes(posed) {
                match trainer.surface_depth(&f.camera_pose, &intrinsics, options.depth_scale) {
                    Ok(depth) => sample.push(FitFrame {
                        index,
                        sharpness: f.sharpness,
                        rgb: f.image.into_raw(),
                        depth,
                        pose: f.camera_pose,
                    }),
                    Err(e) => log::warn!("frame {index}: {e}"),
                }
            }
            posed += 1;
            Ok(())
        })?;
        Some(fit_frames_water(trainer, &sample.items, &intrinsics, *min_depth_agreement))
    } else {
        None
    };
    let report = frames_water.as_ref().map_or_else(|| model_report(trainer), |f| f.report.clone());
    let mut ingest = Ingest::new(&nav, None)?;
    let mut summary = RestoreSummary { water: Some(report), ..Default::default() };
    let fit = frames_water.as_ref().and_then(|f| f.fit.as_ref());
    if let Some(fit) = fit {
        uw_water::saved::SavedWater::save(fit, &out.join(uw_water::saved::FILE_NAME))?;
    }
    let (mut pixels, mut no_surface, mut clamped) = (0usize, 0usize, 0usize);
    let (mut gains, mut sigma_sum) = ((f32::INFINITY, f32::NEG_INFINITY), [0.0f32; 3]);
    let mut confidence = uw_water::ConfidenceMean::default();
    let truth_dir = crate::synth::clean_truth_dir(bag.path());
    let (mut raw_scores, mut restored_scores) = (Vec::new(), Vec::new());
    crate::dive::ingest_topic(bag, &topic, &mut ingest, IngestLoop::new("restore", progress), |index, result| {
        summary.frames += 1;
        let f = match result {
            Ingested::Posed(f) => f,
            Ingested::Undecodable(e) => {
                log::warn!("frame {index}: {e}");
                summary.skipped += 1;
                return Ok(());
            }
            Ingested::NoPose { .. } => {
                summary.no_pose += 1;
                return Ok(());
            }
        };
        let restored = match (fit, &frames_water) {
            (Some(fit), Some(frames_water)) => {
                let slot = sample.items.binary_search_by_key(&index, |k| k.index).ok();
                let rendered;
                let depth = match slot {
                    Some(k) => &sample.items[k].depth,
                    None => {
                        rendered = trainer.surface_depth(&f.camera_pose, &intrinsics, options.depth_scale);
                        match &rendered {
                            Ok(depth) => depth,
                            Err(e) => {
                                log::warn!("frame {index}: {e}");
                                summary.skipped += 1;
                                return Ok(());
                            }
                        }
                    }
                };
                let view = FitView { rgb: f.image.as_raw(), depth, pose: f.camera_pose };
                let gain = frames_water.gain(slot, view, &intrinsics, far).unwrap_or_else(|| {
                    summary.gain_fallbacks += 1;
                    1.0
                });
                let water = RestoreWater::Fitted { fit, gain };
                trainer.restore_through(f.image.as_raw(), &f.camera_pose, &intrinsics, depth, water, options)
            }
            _ => trainer.restore(f.image.as_raw(), &f.camera_pose, &intrinsics, options),
        };
        let r = match restored {
            Ok(r) => r,
            Err(e @ uw_water::WaterError::BadRequest(_)) => {
                log::warn!("frame {index}: {e}");
                summary.refused += 1;
                return Ok(());
            }
            Err(e) => {
                log::warn!("frame {index}: {e}");
                summary.skipped += 1;
                return Ok(());
            }
        };
        summary.passed_through += r.passed_through as usize;
        confidence.add(&r);
        pixels += (r.width * r.height) as usize;
        no_surface += r.no_surface;
        clamped += r.clamped;
        gains = (gains.0.min(r.exposure_gain), gains.1.max(r.exposure_gain));
        for (sum, s) in sigma_sum.iter_mut().zip(r.noise_sigma) {
            *sum += s;
        }
        if let Some(truth) =
            truth_dir.as_ref().and_then(|d| crate::synth::clean_truth_frame(d, index, r.width, r.height))
        {
            let (w, h) = (r.width as usize, r.height as usize);
            raw_scores.push(uw_session::evaluation::score(f.image.as_raw(), truth.as_raw(), w, h)?);
            restored_scores.push(uw_session::evaluation::score(&r.rgb, truth.as_raw(), w, h)?);
        }
        let name = format!("frame_{index:04}.png");
        let confidence = image::GrayImage::from_raw(r.width, r.height, r.confidence).context("confidence size")?;
        crate::frames::write_png(&confidence_dir.join(&name), &confidence)?;
        crate::nerf::write_rgb_png(&out.join(name), r.width, r.height, r.rgb)?;
        summary.restored += 1;
        Ok(())
    })?;
    summary.no_surface_fraction = no_surface as f64 / pixels.max(1) as f64;
    summary.clamped_fraction = clamped as f64 / pixels.max(1) as f64;
    if summary.restored > 0 {
        summary.exposure_gain_range = gains;
        summary.mean_noise_sigma = sigma_sum.map(|s| s / summary.restored as f32);
        summary.mean_confidence = confidence.mean();
    }
    if !raw_scores.is_empty() {
        let step = trainer.step_count();
        summary.vs_truth = Some([
            uw_session::evaluation::EvalRow::mean("raw", 0.0, step, &raw_scores),
            uw_session::evaluation::EvalRow::mean("restored", 0.0, step, &restored_scores),
        ]);
    }
    Ok(summary)
}
