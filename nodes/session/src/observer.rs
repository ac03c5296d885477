//! What a session tells the parts attached to it: the recorder, reports, a node's publishers.

use std::path::Path;

use uw_nerf::Rendered;
use uw_nerf::backend::StepStats;
use uw_water::restore::Restored;

use crate::{Model, PosedImage, SessionStatus, TrainClock};

/// Why an observer failed (an output file that could not be written, say); the session stops
/// with it.
pub type ObserverError = Box<dyn std::error::Error + Send + Sync>;

/// One thing that happened in a session. `T` is the tag each frame carries in (a message
/// header, a frame number) and its renders carry out.
#[derive(Debug)]
pub enum Event<'a, T> {
    /// A keyframe joined the trainer.
    Keyframe {
        /// Its id in the trainer.
        id: u64,
        /// The frame.
        frame: &'a PosedImage<T>,
        /// Its selection score (0 when it was not selected by the session).
        score: f64,
    },
    /// A training step finished.
    Step {
        /// The trainer's step count after it.
        step: u64,
        /// Training time and work so far.
        clock: TrainClock,
        /// The step's statistics (`steps` 0: a GPU backend has not reported it yet).
        stats: StepStats,
    },
    /// A view was rendered: a periodic render of the latest keyframe's view or a request.
    Render {
        /// The tag of the keyframe (periodic) or of the request.
        tag: &'a T,
        /// The render.
        rendered: &'a Rendered,
        /// The trainer's step count.
        step: u64,
        /// A periodic render (true) or a requested one.
        periodic: bool,
    },
    /// The latest keyframe with the water taken out (with each periodic render, when asked).
    Restored {
        /// The keyframe's tag.
        tag: &'a T,
        /// The restored frame.
        restored: &'a Restored,
    },
    /// The periodic training status.
    Status(&'a SessionStatus),
    /// A checkpoint was written.
    Checkpoint {
        /// The file.
        path: &'a Path,
        /// The trainer's step count.
        step: u64,
        /// Seconds it took.
        seconds: f64,
    },
    /// Something failed and the session went on (a render, a checkpoint, a keyframe rejected).
    Problem {
        /// What failed, a fixed phrase to count by.
        kind: &'static str,
        /// Why.
        detail: String,
    },
}

/// A part attached to a session. Frontends compose theirs (tuples of observers are observers).
pub trait Observer<T> {
    /// Takes one event.
    fn observe(&mut self, event: &Event<'_, T>) -> Result<(), ObserverError>;

    /// Whether the observer wants the model now, asked between training steps (an evaluation
    /// on its schedule, say). Default never.
    fn wants_model(&self, _clock: TrainClock) -> bool {
        false
    }

    /// The model between steps, with a GPU backend's steps flushed, when
    /// [`Observer::wants_model`] said so: renders and scores go here. The time it takes is not
    /// training time.
    fn inspect(&mut self, _model: &mut Model, _clock: TrainClock) -> Result<(), ObserverError> {
        Ok(())
    }

    /// The session is over: flush what is buffered.
    fn finish(&mut self) -> Result<(), ObserverError> {
        Ok(())
    }
}

impl<T> Observer<T> for () {
    fn observe(&mut self, _: &Event<'_, T>) -> Result<(), ObserverError> {
        Ok(())
    }
}

impl<T, A: Observer<T>, B: Observer<T>> Observer<T> for (A, B) {
    fn observe(&mut self, event: &Event<'_, T>) -> Result<(), ObserverError> {
        self.0.observe(event)?;
        self.1.observe(event)
    }

    fn wants_model(&self, clock: TrainClock) -> bool {
        self.0.wants_model(clock) || self.1.wants_model(clock)
    }

    fn inspect(&mut self, model: &mut Model, clock: TrainClock) -> Result<(), ObserverError> {
        if self.0.wants_model(clock) {
            self.0.inspect(model, clock)?;
        }
        if self.1.wants_model(clock) {
            self.1.inspect(model, clock)?;
        }
        Ok(())
    }

    fn finish(&mut self) -> Result<(), ObserverError> {
        let first = self.0.finish();
        self.1.finish()?;
        first
    }
}
