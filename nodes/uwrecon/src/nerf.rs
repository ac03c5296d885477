//! `uwrecon train` and `uwrecon render`: the NeRF of `uw_nerf` on a nerfstudio dataset, with
//! held-out evaluation (docs/evaluation.md) and renders at the poses of a `transforms.json`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use serde::Serialize;
use uw_nerf::dataset::{DatasetFrame, Transforms, load_dataset};
use uw_nerf::{KeyframeImage, NerfConfig, Trainer};
use uw_session::params::NerfNodeParams;

/// How long to train.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Budget {
    /// Seconds of training (evaluation and checkpoint time not counted).
    Seconds(f64),
    /// Training steps.
    Steps(u64),
}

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

/// Scores of renders against held-out frames at one moment of training.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalRow {
    /// What was scored (`nerf`, `flat mean`, `row mean`).
    pub method: String,
    /// Seconds of training.
    pub train_seconds: f64,
    /// Steps done.
    pub step: u64,
    /// Held-out frames scored.
    pub frames: usize,
    /// Mean contrast SNR, dB.
    pub csnr_db: f64,
    /// Mean contrast SNR, dB, with each held-out frame's exposure fitted (NeRF-W's protocol for
    /// models with per-image appearance): per-channel gains fitted on the left half of the frame,
    /// the right half scored. Frames flicker in brightness in ways no model can predict; this
    /// says how much of the error is that.
    pub csnr_exposure_fitted_db: f64,
    /// Mean PSNR, dB.
    pub psnr_db: f64,
    /// Mean SSIM.
    pub ssim: f64,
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

/// Scores of one render against its real frame.
pub(crate) struct Scores {
    csnr: f64,
    csnr_exposure_fitted: f64,
    psnr: f64,
    ssim: f64,
}

/// Contrast SNR, PSNR and SSIM of `pred` against `truth` (RGB8, `w × h`), and the contrast SNR
/// with the frame's exposure fitted ([`EvalRow::csnr_exposure_fitted_db`]).
pub(crate) fn score(pred: &[u8], truth: &[u8], w: usize, h: usize) -> anyhow::Result<Scores> {
    Ok(Scores {
        csnr: uw_metrics::contrast_snr(pred, truth, w, h)?,
        csnr_exposure_fitted: exposure_fitted_csnr(pred, truth, w, h)?,
        psnr: uw_metrics::psnr(pred, truth, w, h)?,
        ssim: uw_metrics::ssim(pred, truth, w, h)?,
    })
}

/// Contrast SNR of the right half of `pred` against that of `truth` after scaling each channel
/// of `pred` by the gain that fits the left halves best (the plain cSNR for frames 1 px wide).
fn exposure_fitted_csnr(pred: &[u8], truth: &[u8], w: usize, h: usize) -> anyhow::Result<f64> {
    let split = w / 2;
    if split == 0 {
        return Ok(uw_metrics::contrast_snr(pred, truth, w, h)?);
    }
    let gain = uw_metrics::fit_channel_gains(pred, truth, w, h, 0..split)?;
    let right =
        |img: &[u8]| -> Vec<u8> { img.chunks_exact(3 * w).flat_map(|row| &row[3 * split..]).copied().collect() };
    let mut pred_right = right(pred);
    for (i, v) in pred_right.iter_mut().enumerate() {
        *v = (*v as f64 * gain[i % 3]).round().clamp(0.0, 255.0) as u8;
    }
    Ok(uw_metrics::contrast_snr(&pred_right, &right(truth), w - split, h)?)
}

/// The mean of scores as a row.
pub(crate) fn mean_row(method: &str, t: f64, step: u64, s: &[Scores]) -> EvalRow {
    let n = s.len().max(1) as f64;
    EvalRow {
        method: method.into(),
        train_seconds: t,
        step,
        frames: s.len(),
        csnr_db: s.iter().map(|x| x.csnr).sum::<f64>() / n,
        csnr_exposure_fitted_db: s.iter().map(|x| x.csnr_exposure_fitted).sum::<f64>() / n,
        psnr_db: s.iter().map(|x| x.psnr).sum::<f64>() / n,
        ssim: s.iter().map(|x| x.ssim).sum::<f64>() / n,
    }
}

/// The trivial baselines of the evaluation protocol, scored on the held-out frames: a flat
/// image of the training frames' mean color, and the per-row mean of the training frames.
/// Frames are RGB8 of `w × h`; `None` when some frame has another size or there are none.
pub(crate) fn baselines(train: &[&[u8]], held: &[&[u8]], w: usize, h: usize) -> anyhow::Result<Option<Vec<EvalRow>>> {
    if train.is_empty() || train.iter().chain(held).any(|f| f.len() != w * h * 3) {
        return Ok(None);
    }
    let mut rows = vec![[0f64; 3]; h];
    for f in train {
        for (i, px) in f.chunks_exact(3).enumerate() {
            for c in 0..3 {
                rows[i / w][c] += px[c] as f64;
            }
        }
    }
    let per_row = (train.len() * w) as f64;
    rows.iter_mut().for_each(|r| r.iter_mut().for_each(|v| *v /= per_row));
    let flat: [f64; 3] = std::array::from_fn(|c| rows.iter().map(|r| r[c]).sum::<f64>() / h as f64);
    let to_u8 = |v: f64| v.round().clamp(0.0, 255.0) as u8;
    let flat_img: Vec<u8> = (0..w * h).flat_map(|_| flat.map(to_u8)).collect();
    let row_img: Vec<u8> = (0..w * h).flat_map(|i| rows[i / w].map(to_u8)).collect();
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for f in held {
        a.push(score(&flat_img, f, w, h)?);
        b.push(score(&row_img, f, w, h)?);
    }
    Ok(Some(vec![mean_row("flat mean color", 0.0, 0, &a), mean_row("per-row mean", 0.0, 0, &b)]))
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
    let mut trainer = if opts.resume && ckpt.exists() {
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
    let holdout_dir = model.join("holdout");
    let evaluate = |trainer: &mut Trainer, t: f64, write: bool| -> anyhow::Result<EvalRow> {
        let mut s = Vec::new();
        for f in &held {
            let r = trainer.render(&f.pose, &f.intrinsics)?;
            let rgb = r.to_rgb8();
            s.push(score(&rgb, f.image.as_raw(), r.width as usize, r.height as usize)?);
            if write {
                std::fs::create_dir_all(&holdout_dir)?;
                write_rgb_png(&holdout_dir.join(png_name(&f.file_path)), r.width, r.height, rgb)?;
            }
        }
        Ok(mean_row("nerf", t, trainer.step_count(), &s))
    };
    let mut pending: Vec<f64> = opts.eval_at.iter().copied().filter(|t| *t > 0.0).collect();
    pending.sort_by(f64::total_cmp);
    let bar_len = match opts.budget {
        Budget::Seconds(s) => s.ceil() as u64,
        Budget::Steps(n) => n,
    };
    let bar = crate::progress::bar(opts.progress, bar_len, "train");
    let (mut trained, mut samples, mut steps) = (0.0f64, 0u64, 0u64);
    let mut last_ckpt = Instant::now();
    loop {
        let done = match opts.budget {
            Budget::Seconds(s) => trained >= s,
            Budget::Steps(n) => steps >= n,
        };
        if done || (!held.is_empty() && pending.first().is_some_and(|&t| trained >= t)) {
            // a GPU backend's steps still in flight count as training
            let t0 = Instant::now();
            samples += trainer.flush()?.samples as u64;
            trained += t0.elapsed().as_secs_f64();
        }
        while !held.is_empty() && pending.first().is_some_and(|&t| trained >= t) {
            pending.remove(0);
            let row = evaluate(&mut trainer, trained, false)?;
            log::info!(
                "{:.0} s, step {}: held-out cSNR {:.2} dB, PSNR {:.2} dB",
                trained,
                row.step,
                row.csnr_db,
                row.psnr_db
            );
            eval.push(row);
        }
        if done {
            break;
        }
        let t0 = Instant::now();
        let st = trainer.step()?;
        trained += t0.elapsed().as_secs_f64();
        samples += st.samples as u64;
        steps += 1;
        if steps.is_multiple_of(50) {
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
        match opts.budget {
            Budget::Seconds(_) => bar.set_position(trained as u64),
            Budget::Steps(_) => bar.set_position(steps),
        }
        if opts.checkpoint_every > 0.0 && last_ckpt.elapsed().as_secs_f64() >= opts.checkpoint_every {
            trainer.save(&ckpt)?;
            last_ckpt = Instant::now();
        }
    }
    bar.finish_and_clear();
    if !held.is_empty() {
        let row = evaluate(&mut trainer, trained, true)?;
        eval.push(row);
    }
    trainer.save(&ckpt)?;
    let summary = TrainSummary {
        train_frames: train_frames.len(),
        held_out: held.len(),
        steps: trainer.step_count(),
        train_seconds: trained,
        samples_per_second: if trained > 0.0 { samples as f64 / trained } else { 0.0 },
        skipped_steps: trainer.counters().skipped_steps,
        backend: trainer.backend_description(),
        water: trainer.water(),
        exposure_range: exposure_range(&trainer.exposures()),
        eval,
    };
    uw_common::write_atomic(&model.join("eval.json"), serde_json::to_string_pretty(&summary)?.as_bytes())?;
    Ok(summary)
}

/// Renders every frame of a `transforms.json` with the model in `model` to `out/<basename>.png`
/// (and, with `depth`, `out/depth/<basename>.png`: 16-bit depth along the optical axis in
/// millimetres, 0 where nothing was hit), through the water or water-free (`view`). Returns the
/// number of frames.
pub fn render(
    model: &Path,
    transforms: &Path,
    out: &Path,
    depth: bool,
    scale: f64,
    view: uw_nerf::MediumView,
    backend: uw_nerf::BackendChoice,
) -> anyhow::Result<usize> {
    let mut trainer = Trainer::load_on(&checkpoint_path(model), backend)?;
    log::info!("NeRF backend: {}", trainer.backend_description());
    let t = Transforms::read(transforms)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    if depth {
        std::fs::create_dir_all(out.join("depth"))?;
    }
    let far = trainer.config().march.far_m as f32;
    for i in 0..t.frames.len() {
        let (intr, pose) = t.frame_camera(i).map_err(|e| anyhow::anyhow!("{}: {e}", transforms.display()))?;
        let r = trainer.render_scaled(&pose, &intr, scale, view)?;
        let name = png_name(&t.frames[i].file_path);
        if depth {
            write_depth_png(&out.join("depth").join(&name), &r, far)?;
        }
        write_rgb_png(&out.join(&name), r.width, r.height, r.to_rgb8())?;
    }
    Ok(t.frames.len())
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

/// A table of evaluation rows.
pub fn render_eval_table(rows: &[EvalRow]) -> String {
    let mut s = format!(
        "{:<18} {:>8} {:>7} {:>7} {:>10} {:>9} {:>7} {:>12}\n",
        "method", "train s", "step", "frames", "cSNR dB", "PSNR dB", "SSIM", "cSNR exp-fit"
    );
    for r in rows {
        s += &format!(
            "{:<18} {:>8.1} {:>7} {:>7} {:>10.2} {:>9.2} {:>7.4} {:>12.2}\n",
            r.method, r.train_seconds, r.step, r.frames, r.csnr_db, r.psnr_db, r.ssim, r.csnr_exposure_fitted_db
        );
    }
    s
}

#[cfg(test)]
mod tests {
    #[test]
    fn exposure_fitting_forgives_a_global_gain_but_not_a_wrong_picture() {
        let (w, h) = (32, 16);
        let truth: Vec<u8> = (0..w * h * 3).map(|i| (60 + (i * 37) % 150) as u8).collect();
        let darker: Vec<u8> =
            truth.iter().enumerate().map(|(i, v)| (*v as f64 * [0.8, 0.9, 0.7][i % 3]) as u8).collect();
        let s = super::score(&darker, &truth, w, h).unwrap();
        assert!(s.csnr < 10.0 && s.csnr_exposure_fitted > 25.0, "{} {}", s.csnr, s.csnr_exposure_fitted);
        // a picture whose right half is wrong stays wrong, whatever gain fits its left half
        let mut wrong = truth.clone();
        for (i, v) in wrong.iter_mut().enumerate() {
            if (i / 3) % w >= w / 2 {
                *v = 255 - *v;
            }
        }
        assert!(super::score(&wrong, &truth, w, h).unwrap().csnr_exposure_fitted < 0.0);
    }

    #[test]
    fn documented_params_file_holds_the_defaults() {
        let p = std::path::PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("set by cargo test"))
            .join("../../launch_scripts/params/nerf.yaml");
        let params: uw_session::params::NerfNodeParams = crate::config::load_section(&p, "nerf_node", "nerf").unwrap();
        assert_eq!(params, uw_session::params::NerfNodeParams::default());
    }
}
