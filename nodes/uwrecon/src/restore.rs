//! `uwrecon restore`: every frame of a bag with the water taken out, by the NeRF's depth at the
//! frame's pose and its fitted medium ([`uw_nerf::Trainer::restore`]), as `DIR/frame_%04d.png`
//! in bag order (the numbering of `uwrecon frames`).

use std::path::Path;

use anyhow::Context;
use uw_bag::BagReader;
use uw_keyframe::params::KeyframeParams;
use uw_nerf::Trainer;
use uw_nerf::restore::RestoreOptions;

use crate::dive::{Ingest, Ingested, Navigation};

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
    /// Share of the written pixels whose ray met no surface within the visibility range (black).
    pub no_surface_fraction: f64,
    /// Share of the written pixels with a channel clamped to [0, 1].
    pub clamped_fraction: f64,
    /// Smallest and largest exposure gain the frames were divided by (1, 1 without the
    /// exposure fit).
    pub exposure_gain_range: (f32, f32),
    /// Mean estimated noise of the restored channels (R, G, B) before denoising.
    pub mean_noise_sigma: [f32; 3],
    /// Against a synthetic dive's water-free truth (`NAME.gt/clean/`, when there is one): the
    /// raw frames and the restored ones (cSNR, PSNR, SSIM, means over the frames with a truth;
    /// `train_seconds` 0: a checkpoint does not keep it).
    pub vs_truth: Option<[crate::nerf::EvalRow; 2]>,
}

/// Restores every frame of `bag` (image `topic`, default the only one) with the model in
/// `trainer` into `out`, as `options` say.
pub fn restore_bag(
    bag: &BagReader,
    trainer: &mut Trainer,
    out: &Path,
    topic: Option<&str>,
    options: &RestoreOptions,
    progress: bool,
) -> anyhow::Result<RestoreSummary> {
    options.validate().map_err(|e| anyhow::anyhow!("restore options: {e}"))?;
    let topic = crate::frames::choose_image_topic(bag, topic)?;
    let nav = Navigation::load(bag, &KeyframeParams::default())?;
    let intrinsics = crate::run::intrinsics_of(&nav.info)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut ingest = Ingest::new(&nav, None)?;
    let mut summary = RestoreSummary::default();
    let (mut pixels, mut no_surface, mut clamped) = (0usize, 0usize, 0usize);
    let (mut gains, mut sigma_sum) = ((f32::INFINITY, f32::NEG_INFINITY), [0.0f32; 3]);
    let truth_dir = crate::synth::clean_truth_dir(bag.path());
    let (mut raw_scores, mut restored_scores) = (Vec::new(), Vec::new());
    crate::dive::ingest_topic(bag, &topic, &mut ingest, progress, "restore", |index, result| {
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
        let r = match trainer.restore(f.image.as_raw(), &f.camera_pose, &intrinsics, options) {
            Ok(r) => r,
            Err(e) => {
                log::warn!("frame {index}: {e}");
                summary.skipped += 1;
                return Ok(());
            }
        };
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
            raw_scores.push(crate::nerf::score(f.image.as_raw(), truth.as_raw(), w, h)?);
            restored_scores.push(crate::nerf::score(&r.rgb, truth.as_raw(), w, h)?);
        }
        crate::nerf::write_rgb_png(&out.join(format!("frame_{index:04}.png")), r.width, r.height, r.rgb)?;
        summary.restored += 1;
        Ok(())
    })?;
    summary.no_surface_fraction = no_surface as f64 / pixels.max(1) as f64;
    summary.clamped_fraction = clamped as f64 / pixels.max(1) as f64;
    if summary.restored > 0 {
        summary.exposure_gain_range = gains;
        summary.mean_noise_sigma = sigma_sum.map(|s| s / summary.restored as f32);
    }
    if !raw_scores.is_empty() {
        let step = trainer.step_count();
        summary.vs_truth = Some([
            crate::nerf::mean_row("raw", 0.0, step, &raw_scores),
            crate::nerf::mean_row("restored", 0.0, step, &restored_scores),
        ]);
    }
    Ok(summary)
}
