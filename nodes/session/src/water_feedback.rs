//! The water fitted to the keyframes fed back into the model: at each point of its schedule,
//! [`WaterFeedback`] refits the water with the NeRF's depth (`uw_water::keyframes`), and a fit
//! that can be trusted becomes the model's medium and veiling light, the medium's coefficients
//! held there (docs/medium.md says why and what it measured).

use std::time::Instant;

use uw_nerf::WaterEstimate;
use uw_water::keyframes::{KeyframeWater, KeyframeWaterSettings, WaterWork};

use crate::{Budget, Event, Model, Observer, ObserverError, TrainClock};

/// One refit fed back (or refused).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FedBack {
    /// The trainer's step count.
    pub step: u64,
    /// Seconds of training.
    pub train_seconds: f64,
    /// The water now in the model (`None`: the fit was refused or there were too few
    /// keyframes, and the model kept its own).
    pub water: Option<WaterEstimate>,
    /// Why not, when not.
    pub refused: Option<String>,
}

/// Refits the water at the points of its schedule and sets it in the model.
pub struct WaterFeedback {
    water: KeyframeWater,
    pending: Vec<Budget>,
    hold: bool,
    log: Vec<FedBack>,
}

impl WaterFeedback {
    /// Feedback at each point of `schedule`, fitted as `settings` says; `hold` keeps the medium
    /// at each fit until the next (else the model learns on from it).
    pub fn new(
        settings: KeyframeWaterSettings,
        schedule: Vec<Budget>,
        hold: bool,
    ) -> Result<Self, uw_water::WaterError> {
        let mut pending = schedule;
        Budget::sort(&mut pending);
        Ok(WaterFeedback { water: KeyframeWater::new(settings)?, pending, hold, log: Vec::new() })
    }

    /// What each point of the schedule did.
    pub fn log(&self) -> &[FedBack] {
        &self.log
    }
}

impl<T> Observer<T> for WaterFeedback {
    fn observe(&mut self, _: &Event<'_, T>) -> Result<(), ObserverError> {
        Ok(())
    }

    fn wants_model(&self, clock: TrainClock) -> bool {
        self.pending.first().is_some_and(|p| p.reached(clock))
    }

    fn inspect(&mut self, model: &mut Model, clock: TrainClock) -> Result<(), ObserverError> {
        let trainer = model.trainer_mut();
        while self.pending.first().is_some_and(|p| p.reached(clock)) {
            self.pending.remove(0);
        }
        let (step, train_seconds) = (trainer.step_count(), clock.seconds);
        let refused = match self.water.refit_now(trainer, Instant::now())? {
            WaterWork::Fitted => match self.water.fit() {
                Some(fit) => {
                    trainer.set_water(&fit.medium, fit.water, self.hold)?;
                    None
                }
                None => Some("no fit".to_string()),
            },
            WaterWork::Failed(e) => Some(e),
            WaterWork::Idle | WaterWork::Rendered => Some("too few keyframes to fit the water".into()),
        };
        let water = refused.is_none().then(|| trainer.water());
        match (&water, &refused) {
            (Some(w), _) => log::info!(
                "step {step}: the water fitted to the keyframes is the model's now: attenuation {:.3?} /m, backscatter \
                 {:.3?} /m, veiling light {:.3?}",
                w.attenuation,
                w.backscatter,
                w.color
            ),
            (None, Some(why)) => log::warn!("step {step}: the model keeps its own water ({why})"),
            (None, None) => {}
        }
        self.log.push(FedBack { step, train_seconds, water, refused });
        Ok(())
    }
}
