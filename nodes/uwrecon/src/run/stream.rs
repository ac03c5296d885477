//! The bag streaming through `uwrecon run`: each frame counted, scored for the enhancement
//! report, recorded, held out or offered to the session, and the session trained live on its
//! share of the budget.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use uw_enhance::{EnhanceConfig, Enhancer};
use uw_metrics::Flicker;
use uw_session::PosedImage;

use super::report::{EnhancementReport, FrameCounts, ImageScores, StageTimes};
use super::{RunOptions, RunSession};
use crate::dive::{Ingest, Ingested, PosedFrame};
use crate::sample::EvenSample;
use uw_session::evaluation::HeldFrame;

/// Running sums of [`ImageScores`].
#[derive(Default)]
struct ScoreSums {
    uciqe: f64,
    uiqm: f64,
    n: usize,
    ssim: f64,
    psnr: f64,
    n_truth: usize,
    flicker: Flicker,
}

impl ScoreSums {
    fn add(&mut self, rgb: &[u8], w: usize, h: usize, truth: Option<&[u8]>) -> anyhow::Result<()> {
        self.uciqe += uw_metrics::uciqe(rgb, w, h)?;
        self.uiqm += uw_metrics::uiqm(rgb, w, h)?.uiqm;
        self.n += 1;
        if let Some(t) = truth {
            self.ssim += uw_metrics::ssim(rgb, t, w, h)?;
            self.psnr += uw_metrics::psnr(rgb, t, w, h)?.min(100.0);
            self.n_truth += 1;
        }
        Ok(())
    }

    fn scores(&self) -> ImageScores {
        let n = self.n.max(1) as f64;
        let t = |v: f64| (self.n_truth > 0).then(|| v / self.n_truth as f64);
        ImageScores {
            uciqe: self.uciqe / n,
            uiqm: self.uiqm / n,
            flicker: self.flicker.value(),
            ssim_vs_truth: t(self.ssim),
            psnr_vs_truth: t(self.psnr),
        }
    }
}

/// The enhancement scored on the way: raw frames, CLAHE alone, the full chain.
struct EnhancementScores {
    clahe: Enhancer,
    clahe_buf: Vec<u8>,
    raw: ScoreSums,
    clahe_sums: ScoreSums,
    enhanced: ScoreSums,
    seconds: f64,
}

/// The state of the streaming phase, and what it counted.
pub(super) struct Stream<'o> {
    opts: &'o RunOptions,
    /// The water-free truth of a synthetic dive.
    truth_dir: Option<PathBuf>,
    /// Image messages on the topic.
    total: u64,
    scores: EnhancementScores,
    holdout: EvenSample<HeldFrame>,
    /// Frame counts.
    pub frames: FrameCounts,
    /// Selection verdicts.
    pub verdicts: BTreeMap<String, usize>,
    /// Stamps of the first and last image (with or without a pose), ns.
    pub first_stamp: u64,
    /// See `first_stamp`.
    pub last_stamp: u64,
    keyframes_s: f64,
    train_live_s: f64,
    record_s: f64,
}

impl<'o> Stream<'o> {
    pub(super) fn new(opts: &'o RunOptions, truth_dir: Option<PathBuf>, total: u64) -> anyhow::Result<Self> {
        let clahe = Enhancer::new(EnhanceConfig {
            temporal: false,
            color_correction: false,
            retinex: false,
            ..opts.config.enhance.clone()
        })?;
        Ok(Stream {
            opts,
            truth_dir,
            total,
            scores: EnhancementScores {
                clahe,
                clahe_buf: Vec::new(),
                raw: ScoreSums::default(),
                clahe_sums: ScoreSums::default(),
                enhanced: ScoreSums::default(),
                seconds: 0.0,
            },
            holdout: EvenSample::new(opts.holdout, opts.max_holdout),
            frames: FrameCounts::default(),
            verdicts: BTreeMap::new(),
            first_stamp: u64::MAX,
            last_stamp: 0,
            keyframes_s: 0.0,
            train_live_s: 0.0,
            record_s: 0.0,
        })
    }

    /// The frames held out so far.
    pub(super) fn held(&self) -> &[HeldFrame] {
        &self.holdout.items
    }

    /// Takes one image message's result.
    pub(super) fn take(&mut self, index: usize, result: Ingested, session: &mut RunSession) -> anyhow::Result<()> {
        self.frames.images += 1;
        let f: PosedFrame = match result {
            Ingested::Posed(f) => f,
            Ingested::Undecodable(e) => {
                if self.frames.undecodable == 0 {
                    log::warn!("frame {index}: {e} (further undecodable frames only counted)");
                }
                self.frames.undecodable += 1;
                return Ok(());
            }
            Ingested::NoPose { stamp_ns, .. } => {
                self.first_stamp = self.first_stamp.min(stamp_ns);
                self.last_stamp = self.last_stamp.max(stamp_ns);
                self.frames.no_pose += 1;
                return Ok(());
            }
        };
        self.first_stamp = self.first_stamp.min(f.stamp_ns);
        self.last_stamp = self.last_stamp.max(f.stamp_ns);
        let intr = session.observer().intrinsics;
        if (f.image.width(), f.image.height()) != (intr.width, intr.height) {
            if self.frames.wrong_size == 0 {
                log::warn!(
                    "frame {index}: {}x{} but the camera info says {}x{} (such frames are skipped)",
                    f.image.width(),
                    f.image.height(),
                    intr.width,
                    intr.height
                );
            }
            self.frames.wrong_size += 1;
            return Ok(());
        }
        let posed_index = self.frames.posed;
        self.frames.posed += 1;
        self.score_enhancement(index, posed_index, &f)?;

        let t_o = Instant::now();
        let enhanced = self.opts.enhance.then_some(&f.image);
        session.observer_mut().frame(f.stamp_ns, f.raw.as_ref(), enhanced, &f.camera_pose);
        self.record_s += t_o.elapsed().as_secs_f64();

        if self.holdout.takes(posed_index) {
            let raw = if self.truth_dir.is_some() && self.opts.enhance { f.raw } else { None };
            let (stamp_ns, pose, image) = (f.stamp_ns, f.camera_pose, f.image);
            self.holdout.push(HeldFrame { index, stamp_ns, pose, intrinsics: intr, image, raw });
            return Ok(());
        }
        let t_k = Instant::now();
        let frame = PosedImage {
            index,
            stamp_ns: f.stamp_ns,
            pose: f.camera_pose,
            pose_variance: f.pose_variance,
            intrinsics: intr,
            sharpness: f.sharpness,
            image: f.image,
            tag: (),
        };
        let offered = session.offer(frame)?;
        let verdict = offered.verdict.map(|v| format!("{v:?}")).unwrap_or_else(|| "AllFrames".into());
        *self.verdicts.entry(verdict).or_default() += 1;
        self.keyframes_s += t_k.elapsed().as_secs_f64();

        // live training: the share of the budget proportional to the stream so far
        let target = self.opts.live_share * (index + 1) as f64 / self.total.max(1) as f64;
        let t_l = Instant::now();
        let budget = self.opts.budget;
        session.train_until(|clock| budget.spent(clock) >= target, Some(&self.opts.interrupt), |_, _| {})?;
        self.train_live_s += t_l.elapsed().as_secs_f64();
        Ok(())
    }

    /// Enhancement quality of one posed frame: raw, CLAHE alone, full chain (flicker on every
    /// frame, the rest every `metrics_every`).
    fn score_enhancement(&mut self, index: usize, posed_index: usize, f: &PosedFrame) -> anyhow::Result<()> {
        let t_m = Instant::now();
        let s = &mut self.scores;
        let raw = f.raw.as_ref().unwrap_or(&f.image);
        let (w, h) = (raw.width() as usize, raw.height() as usize);
        s.clahe_buf.resize(w * h * 3, 0);
        s.clahe.enhance(raw.as_raw(), w, h, &mut s.clahe_buf)?;
        s.raw.flicker.push(raw.as_raw());
        s.clahe_sums.flicker.push(&s.clahe_buf);
        if self.opts.enhance {
            s.enhanced.flicker.push(f.image.as_raw());
        }
        if posed_index.is_multiple_of(self.opts.metrics_every) {
            let truth =
                self.truth_dir.as_ref().and_then(|d| crate::synth::clean_truth_frame(d, index, w as u32, h as u32));
            let truth = truth.as_ref().map(|t| t.as_raw().as_slice());
            s.raw.add(raw.as_raw(), w, h, truth)?;
            s.clahe_sums.add(&s.clahe_buf, w, h, truth)?;
            if self.opts.enhance {
                s.enhanced.add(f.image.as_raw(), w, h, truth)?;
            }
        }
        s.seconds += t_m.elapsed().as_secs_f64();
        Ok(())
    }

    /// The end of the stream: the held-out frames, the enhancement report, the stage times
    /// (`ingest`'s decode, enhancement and sharpness times) and the seconds spent recording.
    pub(super) fn finish(
        self,
        ingest: &Ingest,
        times: &mut StageTimes,
    ) -> (Vec<HeldFrame>, EnhancementReport, FrameCounts, BTreeMap<String, usize>, f64) {
        times.decode = ingest.times.decode_s;
        times.enhance = ingest.times.enhance_s;
        times.keyframes = ingest.times.sharpness_s + self.keyframes_s;
        times.enhance_metrics = self.scores.seconds;
        times.train_live = self.train_live_s;
        let s = &self.scores;
        let enhancement = EnhancementReport {
            frames_scored: s.raw.n,
            raw: s.raw.scores(),
            clahe: s.clahe_sums.scores(),
            enhanced: self.opts.enhance.then(|| s.enhanced.scores()),
            scene_cuts: ingest.scene_cuts,
            truth: self.truth_dir.as_ref().map(|d| d.display().to_string()),
        };
        let mut frames = self.frames;
        frames.held_out = self.holdout.items.len();
        (self.holdout.items, enhancement, frames, self.verdicts, self.record_s)
    }
}
