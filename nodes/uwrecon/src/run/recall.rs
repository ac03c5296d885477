//! What the model keeps of the dive behind it (`--eval-at-bag`): when the stream passes each
//! chosen bag time, the held-out frames seen so far are scored, and the same frames are scored
//! again at the end of the run. A long survey that forgets its first legs scores them lower at
//! the end than right after they were flown.

use std::time::Instant;

use uw_session::evaluation::{EvalPoses, EvalRow, HeldOut};

use super::RunSession;
use super::report::RecallReport;
use super::stream::Stream;

/// The bag times still to come, and the frames scored at those passed.
pub(super) struct Recall {
    /// Bag seconds (from the first image) not reached yet, latest first.
    pending: Vec<f64>,
    /// Per point passed: its bag seconds, the held-out frames then, and their scores then.
    passed: Vec<(f64, HeldOut, EvalRow)>,
    /// Seconds spent scoring.
    pub seconds: f64,
}

impl Recall {
    /// Points at `bag_seconds` (each ≥ 0; the order does not matter).
    pub(super) fn new(bag_seconds: &[f64]) -> Self {
        let mut pending = bag_seconds.to_vec();
        pending.sort_by(|a, b| b.total_cmp(a));
        Recall { pending, passed: Vec::new(), seconds: 0.0 }
    }

    /// After each frame of the stream: scores the held-out frames so far at every point the
    /// stream has passed (none held out yet: the point is dropped, and said so).
    pub(super) fn after_frame(&mut self, stream: &Stream<'_>, session: &mut RunSession) -> anyhow::Result<()> {
        if stream.first_stamp > stream.last_stamp {
            return Ok(());
        }
        let at = (stream.last_stamp - stream.first_stamp) as f64 * 1e-9;
        while let Some(&point) = self.pending.last() {
            if at < point {
                break;
            }
            self.pending.pop();
            if stream.held().is_empty() {
                log::warn!("--eval-at-bag {point}: no frame held out by then; not scored");
                continue;
            }
            let mut held = HeldOut::new(stream.held().to_vec(), Vec::new(), None, None);
            let row = self.score(&mut held, session)?;
            log::info!("held-out frames of the first {point} s of the bag: cSNR {:.2} dB", row.csnr_db);
            self.passed.push((point, held, row));
        }
        Ok(())
    }

    /// The end of the run: each point's frames scored again.
    pub(super) fn finish(&mut self, session: &mut RunSession) -> anyhow::Result<Vec<RecallReport>> {
        for point in self.pending.drain(..).rev() {
            log::warn!("--eval-at-bag {point}: beyond the end of the stream; not scored");
        }
        let passed = std::mem::take(&mut self.passed);
        let mut out = Vec::with_capacity(passed.len());
        for (bag_seconds, mut held, then) in passed {
            let at_end = self.score(&mut held, session)?;
            let frames = held.frames().iter().map(|f| f.index).collect();
            out.push(RecallReport { bag_seconds, frames, then, at_end });
        }
        Ok(out)
    }

    fn score(&mut self, held: &mut HeldOut, session: &mut RunSession) -> anyhow::Result<EvalRow> {
        let t0 = Instant::now();
        let (model, _, clock) = session.flushed_parts()?;
        let row = held.evaluate(model, clock, None, EvalPoses::System, |_, _, _| Ok(()))?.clone();
        self.seconds += t0.elapsed().as_secs_f64();
        Ok(row)
    }
}
