//! The evaluation protocol (docs/evaluation.md): renders at held-out frames' poses scored
//! against those frames (cSNR, PSNR, SSIM, and cSNR with each frame's exposure fitted on one
//! half and the other half scored), beside the trivial baselines. [`HeldOut`] is the observer
//! that does it between training steps, on a schedule, where held-out frames exist.

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use image::RgbImage;
use nalgebra::Isometry3;
use serde::Serialize;
use uw_metrics::SizeMismatch;
use uw_msgs::Intrinsics;
use uw_nerf::poses::PoseFitConfig;
use uw_nerf::{NerfError, Rendered, Trainer};

use crate::submaps::SubmapError;
use crate::{Event, Model, Observer, ObserverError, TrainClock};

/// How long to train: seconds of training (only time in steps counts) or steps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Budget {
    /// Seconds of training.
    Seconds(f64),
    /// Training steps.
    Steps(u64),
}

impl Budget {
    /// The share of the budget `clock` has spent (1 for an empty budget).
    pub fn spent(&self, clock: TrainClock) -> f64 {
        match *self {
            Budget::Seconds(s) if s > 0.0 => clock.seconds / s,
            Budget::Steps(n) if n > 0 => clock.steps as f64 / n as f64,
            _ => 1.0,
        }
    }

    /// The point `fraction` of the way through this budget.
    pub fn at(&self, fraction: f64) -> Budget {
        match *self {
            Budget::Seconds(s) => Budget::Seconds(s * fraction),
            Budget::Steps(n) => Budget::Steps((n as f64 * fraction).ceil() as u64),
        }
    }

    /// Sorts points of one kind (all seconds or all steps) in training order.
    pub fn sort(points: &mut [Budget]) {
        let key = |b: &Budget| match b {
            Budget::Seconds(s) => *s,
            Budget::Steps(n) => *n as f64,
        };
        points.sort_by(|a, b| key(a).total_cmp(&key(b)));
    }

    /// Whether `clock` has spent the whole budget.
    pub fn reached(&self, clock: TrainClock) -> bool {
        self.spent(clock) >= 1.0
    }
}

/// Why an evaluation failed.
#[derive(Debug, thiserror::Error)]
pub enum EvaluationError {
    /// A render failed.
    #[error(transparent)]
    Nerf(#[from] NerfError),
    /// A render and its frame differ in size.
    #[error("render and held-out frame differ in size: {0}")]
    Size(#[from] SizeMismatch),
    /// The tile a frame looks at could not be had.
    #[error(transparent)]
    Submap(SubmapError),
    /// What the caller does with each render (writing it, say) failed.
    #[error("{0}")]
    Output(ObserverError),
}

impl From<SubmapError> for EvaluationError {
    fn from(e: SubmapError) -> Self {
        match e {
            SubmapError::Nerf(e) => EvaluationError::Nerf(e),
            e => EvaluationError::Submap(e),
        }
    }
}

/// Scores of one image against its real frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scores {
    /// Contrast SNR, dB.
    pub csnr: f64,
    /// Contrast SNR with the frame's exposure fitted ([`EvalRow::csnr_exposure_fitted_db`]).
    pub csnr_exposure_fitted: f64,
    /// PSNR, dB.
    pub psnr: f64,
    /// SSIM.
    pub ssim: f64,
}

/// Contrast SNR, PSNR and SSIM of `pred` against `truth` (RGB8, `w × h`), and the contrast SNR
/// with the frame's exposure fitted.
pub fn score(pred: &[u8], truth: &[u8], w: usize, h: usize) -> Result<Scores, SizeMismatch> {
    Ok(Scores {
        csnr: uw_metrics::contrast_snr(pred, truth, w, h)?,
        csnr_exposure_fitted: exposure_fitted_csnr(pred, truth, w, h)?,
        psnr: uw_metrics::psnr(pred, truth, w, h)?,
        ssim: uw_metrics::ssim(pred, truth, w, h)?,
    })
}

/// Contrast SNR of the right half of `pred` against that of `truth` after scaling each channel
/// of `pred` by the gain that fits the left halves best (the plain cSNR for frames 1 px wide).
fn exposure_fitted_csnr(pred: &[u8], truth: &[u8], w: usize, h: usize) -> Result<f64, SizeMismatch> {
    let split = w / 2;
    if split == 0 {
        return uw_metrics::contrast_snr(pred, truth, w, h);
    }
    let gain = uw_metrics::fit_channel_gains(pred, truth, w, h, 0..split)?;
    let right =
        |img: &[u8]| -> Vec<u8> { img.chunks_exact(3 * w).flat_map(|row| &row[3 * split..]).copied().collect() };
    let mut pred_right = right(pred);
    for (i, v) in pred_right.iter_mut().enumerate() {
        *v = (*v as f64 * gain[i % 3]).round().clamp(0.0, 255.0) as u8;
    }
    uw_metrics::contrast_snr(&pred_right, &right(truth), w - split, h)
}

/// Mean scores of one method over held-out frames at one moment of training.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalRow {
    /// What was scored (`nerf`, `flat mean color`, `per-row mean`, ...).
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

impl EvalRow {
    /// The mean of `scores` as a row.
    pub fn mean(method: &str, train_seconds: f64, step: u64, scores: &[Scores]) -> EvalRow {
        let n = scores.len().max(1) as f64;
        let mean = |f: fn(&Scores) -> f64| scores.iter().map(f).sum::<f64>() / n;
        EvalRow {
            method: method.into(),
            train_seconds,
            step,
            frames: scores.len(),
            csnr_db: mean(|s| s.csnr),
            csnr_exposure_fitted_db: mean(|s| s.csnr_exposure_fitted),
            psnr_db: mean(|s| s.psnr),
            ssim: mean(|s| s.ssim),
        }
    }

    /// A text table of rows.
    pub fn table(rows: &[EvalRow]) -> String {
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
}

/// The trivial baselines, scored on the held-out frames: a flat image of the training frames'
/// mean color, and the per-row mean of the training frames. Frames are RGB8 of `w × h`; `None`
/// when some frame has another size or there are no training frames.
pub fn baselines(train: &[&[u8]], held: &[&[u8]], w: usize, h: usize) -> Result<Option<Vec<EvalRow>>, SizeMismatch> {
    if train.is_empty() || train.iter().chain(held).any(|f| Some(f.len()) != w.checked_mul(h).map(|n| n * 3)) {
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
    Ok(Some(vec![EvalRow::mean("flat mean color", 0.0, 0, &a), EvalRow::mean("per-row mean", 0.0, 0, &b)]))
}

/// A frame kept out of training, to score renders at its pose against.
#[derive(Debug, Clone)]
pub struct HeldFrame {
    /// Its number in the stream.
    pub index: usize,
    /// Stamp, ns.
    pub stamp_ns: u64,
    /// Camera-to-world pose, as the system has it.
    pub pose: Isometry3<f64>,
    /// The camera.
    pub intrinsics: Intrinsics,
    /// The frame as the keyframes are (enhanced when they are).
    pub image: RgbImage,
    /// The frame as recorded, where it differs from `image` and a truth exists to score it.
    pub raw: Option<RgbImage>,
}

/// Where each held-out frame is rendered: each choice gives its own row, never in place of
/// another (docs/evaluation.md).
#[derive(Debug, Clone, Copy)]
pub enum EvalPoses<'a> {
    /// At the pose the system has: odometry, with the correction refinement learnt (row
    /// `nerf`).
    System,
    /// At that pose fitted to the frame with the field frozen (BARF's test-time pose
    /// optimisation; row `nerf, test-time poses`).
    TestTime(&'a PoseFitConfig),
    /// At given poses by frame stamp (a synthetic dive's truth, in the model's frame; row
    /// `nerf, true poses`); frames without one are not scored.
    Given(&'a HashMap<u64, Isometry3<f64>>),
}

impl EvalPoses<'_> {
    /// The row's method name.
    pub fn method(&self) -> &'static str {
        match self {
            EvalPoses::System => "nerf",
            EvalPoses::TestTime(_) => "nerf, test-time poses",
            EvalPoses::Given(_) => "nerf, true poses",
        }
    }

    /// The pose to render frame `f` at (None: not scored).
    fn pose_of(&self, trainer: &mut Trainer, f: &HeldFrame) -> Result<Option<Isometry3<f64>>, NerfError> {
        let system = trainer.corrected_pose(&f.pose, Some(f.stamp_ns));
        Ok(match self {
            EvalPoses::System => Some(system),
            EvalPoses::TestTime(fit) => {
                Some(trainer.fit_pose(f.image.as_raw(), &f.intrinsics, &system, fit, f.index as u64)?.pose)
            }
            EvalPoses::Given(poses) => poses.get(&f.stamp_ns).copied(),
        })
    }
}

/// The held-out evaluation, an observer: at each point of its schedule the session hands it the
/// model between steps, and it scores renders at the held-out poses (`subset` of them, evenly
/// spread). The frontend runs the final, complete evaluation itself ([`HeldOut::evaluate`]).
#[derive(Debug, Default)]
pub struct HeldOut {
    frames: Vec<HeldFrame>,
    /// Points of training still to be scored, in order.
    pending: Vec<Budget>,
    subset: Option<usize>,
    stop: Option<Arc<AtomicBool>>,
    rows: Vec<EvalRow>,
    seconds: f64,
}

impl HeldOut {
    /// An evaluation of `frames` at each point of `schedule` (sorted here), on `subset` of the
    /// frames (`None`: all); `stop` ends an evaluation early (with the frames scored so far).
    pub fn new(
        frames: Vec<HeldFrame>,
        schedule: Vec<Budget>,
        subset: Option<usize>,
        stop: Option<Arc<AtomicBool>>,
    ) -> Self {
        let mut held = HeldOut { frames, subset, stop, ..HeldOut::default() };
        held.set_schedule(schedule);
        held
    }

    /// Replaces the frames (those of a stream gathered while it ran, say).
    pub fn set_frames(&mut self, frames: Vec<HeldFrame>) {
        self.frames = frames;
    }

    /// Replaces the points still to be scored.
    pub fn set_schedule(&mut self, mut schedule: Vec<Budget>) {
        Budget::sort(&mut schedule);
        self.pending = schedule;
    }

    /// The frames.
    pub fn frames(&self) -> &[HeldFrame] {
        &self.frames
    }

    /// Every evaluation so far, in order.
    pub fn rows(&self) -> &[EvalRow] {
        &self.rows
    }

    /// Seconds spent evaluating.
    pub fn seconds(&self) -> f64 {
        self.seconds
    }

    /// Whether an evaluation is due at `clock`.
    pub fn due(&self, clock: TrainClock) -> bool {
        !self.frames.is_empty() && self.pending.first().is_some_and(|p| p.reached(clock))
    }

    /// Scores renders at `poses` of `subset` of the frames (`None`: all), each from the tile
    /// its odometry pose looks at, and keeps the row; `each` gets every frame with its render
    /// and the render's RGB8 pixels (to write or record them). An evaluation stopped early
    /// scores the frames done.
    pub fn evaluate(
        &mut self,
        model: &mut Model,
        clock: TrainClock,
        subset: Option<usize>,
        poses: EvalPoses<'_>,
        mut each: impl FnMut(&HeldFrame, &Rendered, &[u8]) -> Result<(), ObserverError>,
    ) -> Result<&EvalRow, EvaluationError> {
        let t0 = Instant::now();
        let n = self.frames.len();
        let mut pick: Vec<&HeldFrame> = match subset {
            Some(k) if k < n => (0..k.max(1)).map(|i| &self.frames[i * n / k.max(1)]).collect(),
            _ => self.frames.iter().collect(),
        };
        // tile by tile: each frozen tile is loaded once, not once per frame that sees it
        pick.sort_by_key(|f| model.core_tile_of_view(&f.pose));
        let mut scores = Vec::with_capacity(pick.len());
        for f in pick {
            if self.stop.as_ref().is_some_and(|s| s.load(Ordering::Relaxed)) {
                break;
            }
            let view = match model.view_trainer(&f.pose) {
                Ok(view) => view,
                Err(SubmapError::OutsideMap(at)) => {
                    log::warn!("held-out frame {}: its pose looks at {at:?}, off the map; not scored", f.index);
                    continue;
                }
                Err(e) => return Err(e.into()),
            };
            let trainer = view.trainer;
            for p in view.problems {
                log::warn!("held-out frame {}: {} ({})", f.index, p.kind, p.detail);
            }
            let Some(pose) = poses.pose_of(trainer, f)? else { continue };
            let r = trainer.render(&pose, &f.intrinsics)?;
            let rgb = r.to_rgb8();
            scores.push(score(&rgb, f.image.as_raw(), r.width as usize, r.height as usize)?);
            each(f, &r, &rgb).map_err(EvaluationError::Output)?;
        }
        let row = EvalRow::mean(poses.method(), clock.seconds, model.steps(clock.steps), &scores);
        log::info!(
            "{:.0} s, step {}, {}: held-out cSNR {:.2} dB, PSNR {:.2} dB ({} frames)",
            row.train_seconds,
            row.step,
            row.method,
            row.csnr_db,
            row.psnr_db,
            row.frames
        );
        self.rows.push(row);
        self.seconds += t0.elapsed().as_secs_f64();
        Ok(self.rows.last().expect("just pushed"))
    }
}

impl<T> Observer<T> for HeldOut {
    fn observe(&mut self, _: &Event<'_, T>) -> Result<(), ObserverError> {
        Ok(())
    }

    fn wants_model(&self, clock: TrainClock) -> bool {
        self.due(clock)
    }

    fn inspect(&mut self, model: &mut Model, clock: TrainClock) -> Result<(), ObserverError> {
        if !self.due(clock) {
            return Ok(());
        }
        while self.pending.first().is_some_and(|p| p.reached(clock)) {
            self.pending.remove(0);
        }
        self.evaluate(model, clock, self.subset, EvalPoses::System, |_, _, _| Ok(()))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exposure_fitting_forgives_a_global_gain_but_not_a_wrong_picture() {
        let (w, h) = (32, 16);
        let truth: Vec<u8> = (0..w * h * 3).map(|i| (60 + (i * 37) % 150) as u8).collect();
        let darker: Vec<u8> =
            truth.iter().enumerate().map(|(i, v)| (*v as f64 * [0.8, 0.9, 0.7][i % 3]) as u8).collect();
        let s = score(&darker, &truth, w, h).unwrap();
        assert!(s.csnr < 10.0 && s.csnr_exposure_fitted > 25.0, "{} {}", s.csnr, s.csnr_exposure_fitted);
        // a picture whose right half is wrong stays wrong, whatever gain fits its left half
        let mut wrong = truth.clone();
        for (i, v) in wrong.iter_mut().enumerate() {
            if (i / 3) % w >= w / 2 {
                *v = 255 - *v;
            }
        }
        assert!(score(&wrong, &truth, w, h).unwrap().csnr_exposure_fitted < 0.0);
    }

    #[test]
    fn baselines_score_the_mean_images_and_refuse_frames_of_another_size() {
        let (w, h) = (16, 12);
        // training frames: rows of a gradient; the held-out frame is their mean exactly
        let frame = |offset: u8| -> Vec<u8> { (0..w * h).flat_map(|i| [(i / w) as u8 * 10 + offset; 3]).collect() };
        let (a, b, held) = (frame(0), frame(20), frame(10));
        let rows = baselines(&[&a, &b], &[&held], w, h).unwrap().unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!((rows[0].method.as_str(), rows[1].method.as_str()), ("flat mean color", "per-row mean"));
        // the flat image gets only the mean right (0 dB); the per-row mean is the frame itself
        assert!(rows[0].csnr_db.abs() < 0.1, "{rows:?}");
        assert!(rows[1].psnr_db.is_infinite() && rows[1].ssim > 0.999, "{rows:?}");
        assert!(baselines(&[&a], &[&held[..30]], w, h).unwrap().is_none());
        assert!(baselines(&[], &[&held], w, h).unwrap().is_none());
    }

    #[test]
    fn budget_points_are_reached_by_seconds_or_steps() {
        let clock = |seconds, steps| TrainClock { seconds, steps, samples: 0 };
        assert!(Budget::Steps(10).at(0.5).reached(clock(0.0, 5)));
        assert!(!Budget::Steps(10).at(0.55).reached(clock(100.0, 5)));
        assert!(Budget::Seconds(10.0).at(0.5).reached(clock(5.0, 0)));
        assert!(!Budget::Seconds(10.0).reached(clock(9.9, 1000)));
        assert_eq!(Budget::Seconds(0.0).spent(clock(0.0, 0)), 1.0);
    }
}
