//! uw_session: one reconstruction session, the loop `uwrecon run` and nerf_node both drive.
//!
//! Decoded, posed frames go in ([`Session::offer`] to select keyframes among them,
//! [`Session::add_keyframe`] for frames already selected); the session trains the NeRF on its
//! keyframes ([`Session::step`]), renders the latest keyframe's view on a schedule with the
//! water taken out of the keyframe beside it, answers render requests, and checkpoints
//! ([`Session::tick`] does one round of all of that for a node's worker thread). What happens
//! goes to the [`Observer`] attached (the recorder, a report, a node's publishers) as
//! [`Event`]s. No ROS and no command line: frontends are thin wiring over this.

pub mod config;
pub mod evaluation;
pub mod model;
pub mod observer;
pub mod params;
pub mod submaps;
pub mod trajectory;
pub mod view;
pub mod water_feedback;

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use image::RgbImage;
use nalgebra::Isometry3;
use uw_keyframe::select::{CandidateGate, Frame, SelectorConfigError, Verdict};
use uw_msgs::Intrinsics;
use uw_msgs::geometry::PoseVariance;
use uw_nerf::backend::StepStats;
use uw_nerf::{MediumView, NerfError, Rendered, Trainer};
use uw_water::fit::{DepthImage, FitView};
use uw_water::keyframes::{KeyframeWater, WaterWork};
use uw_water::restore::{Restore, RestoreWater};

pub use config::{RestoredOutput, SessionConfig, SubmapSettings};
pub use evaluation::Budget;
pub use model::Model;
pub use observer::{Event, Observer, ObserverError};
use submaps::{SubmapError, TileProblem};
pub use view::{ViewRender, render_in_view};

/// Periodic renders take at most this share of the session's time: a render that took `d`
/// delays the next by at least `d·(1/share − 1)`.
pub const PERIODIC_RENDER_SHARE: f64 = 0.2;

/// With tiles, [`Session::train_until`] trains each tile in turn for this many steps: once the
/// stream is over no tile is in view, and every tile gets its share of the training left.
pub const TILE_TURN_STEPS: u64 = 100;

/// What can stop a session.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// The NeRF failed (training, rendering, a checkpoint, a keyframe rejected).
    #[error(transparent)]
    Nerf(#[from] NerfError),
    /// The water fit or a restoration failed.
    #[error(transparent)]
    Water(#[from] uw_water::WaterError),
    /// The selection parameters are out of range.
    #[error(transparent)]
    Selection(#[from] SelectorConfigError),
    /// The session's own configuration is out of range.
    #[error("invalid session configuration: {0}")]
    Config(String),
    /// The tiles could not be used (their folder, a look point off the map).
    #[error(transparent)]
    Submap(SubmapError),
    /// An observer failed.
    #[error("{0}")]
    Observer(ObserverError),
}

impl From<SubmapError> for SessionError {
    fn from(e: SubmapError) -> Self {
        match e {
            SubmapError::Nerf(e) => SessionError::Nerf(e),
            e => SessionError::Submap(e),
        }
    }
}

/// A decoded frame with its camera pose (camera-to-world, optical axes, in the model's frame).
#[derive(Debug, Clone)]
pub struct PosedImage<T> {
    /// Its number in the stream.
    pub index: usize,
    /// Stamp, ns.
    pub stamp_ns: u64,
    /// Camera-to-world pose.
    pub pose: Isometry3<f64>,
    /// The variances of that pose, where the odometry gave a covariance (the pose prior's σ).
    pub pose_variance: Option<PoseVariance>,
    /// The camera.
    pub intrinsics: Intrinsics,
    /// Sharpness (`uw_keyframe::sharpness::sharpness`, what selection compares; unused
    /// without selection).
    pub sharpness: f64,
    /// The pixels.
    pub image: RgbImage,
    /// What the frame carries through the session (its header, say).
    pub tag: T,
}

/// Training time and work so far. Only time in [`Session::step`] and [`Session::flush`] counts.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct TrainClock {
    /// Seconds of training.
    pub seconds: f64,
    /// Steps submitted through the session.
    pub steps: u64,
    /// Samples through the network.
    pub samples: u64,
}

impl TrainClock {
    /// Samples per second of training (0 before any).
    pub fn samples_per_second(&self) -> f64 {
        if self.seconds > 0.0 { self.samples as f64 / self.seconds } else { 0.0 }
    }
}

/// The periodic training status.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionStatus {
    /// The trainer's step count.
    pub step: u64,
    /// Wall-clock seconds since the session started.
    pub seconds: f64,
    /// The newest step's loss.
    pub loss: f32,
    /// PSNR of the newest step's training rays, dB (0 before any).
    pub psnr_db: f32,
    /// Samples per ray of the newest step.
    pub samples_per_ray: f64,
    /// Keyframes in the trainer.
    pub keyframes: usize,
    /// Samples per second since the last status.
    pub samples_per_second: f64,
    /// Backend and device.
    pub backend: String,
}

/// What became of a frame offered to the session.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Offered {
    /// The selector's verdict on it (`None` without selection: it became a keyframe).
    pub verdict: Option<Verdict>,
    /// The id of the keyframe that joined the trainer, if one did (with selection, the best
    /// of a closed window, not necessarily this frame).
    pub keyframe: Option<u64>,
}

/// What one [`Session::train_until`] did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Trained {
    /// Steps run.
    pub steps: u64,
    /// Seconds the observer had the model between steps ([`Observer::inspect`]).
    pub inspect_seconds: f64,
    /// Seconds spent writing checkpoints.
    pub checkpoint_seconds: f64,
    /// Ended by the stop flag rather than by `done`.
    pub stopped: bool,
}

/// What one [`Session::tick`] did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Tick {
    /// A training step ran (false: no keyframe yet, or training halted).
    pub trained: bool,
}

/// The latest keyframe: periodic renders show its view.
struct Latest<T> {
    id: Option<u64>,
    intrinsics: Intrinsics,
    /// The pose odometry gave, and the image stamp (renders apply the correction at it).
    pose: Isometry3<f64>,
    stamp_ns: Option<u64>,
    tag: T,
    /// Its pixels, kept for restored frames (empty after a resume until fetched from the model).
    rgb: Vec<u8>,
}

/// One session: the trainer, its schedules and the observer attached.
pub struct Session<T, O> {
    model: Model,
    config: SessionConfig,
    gate: Option<CandidateGate<PosedImage<T>>>,
    observer: O,
    clock: TrainClock,
    latest: Option<Latest<T>>,
    water: Option<KeyframeWater>,
    started: Instant,
    next_render: Instant,
    last_status: Instant,
    status_samples: u64,
    last_checkpoint: Instant,
    /// Trained since the last checkpoint.
    dirty: bool,
    /// The backend failed: training stopped, the last checkpoint stays.
    halted: bool,
    /// Cutting the model into tiles failed once: it stays one trainer.
    submaps_refused: bool,
}

impl<T: Clone, O: Observer<T>> Session<T, O> {
    /// A session over `trainer` (new or resumed) with `observer` attached.
    pub fn new(trainer: Trainer, config: SessionConfig, observer: O) -> Result<Self, SessionError> {
        config.validate()?;
        let gate = config.selection.clone().map(CandidateGate::new).transpose()?;
        let water = match config.restored.as_ref().and_then(|r| r.fitted_water) {
            Some(settings) => Some(KeyframeWater::new(settings)?),
            None => None,
        };
        let now = Instant::now();
        Ok(Session {
            model: Model::new(trainer),
            config,
            gate,
            observer,
            clock: TrainClock::default(),
            latest: None,
            water,
            started: now,
            next_render: now,
            last_status: now,
            status_samples: 0,
            last_checkpoint: now,
            dirty: false,
            halted: false,
            submaps_refused: false,
        })
    }

    /// The trainer being trained (with tiles, the current tile's).
    pub fn trainer(&self) -> &Trainer {
        self.model.trainer()
    }

    /// The trainer being trained, to render or evaluate with between steps.
    pub fn trainer_mut(&mut self) -> &mut Trainer {
        self.model.trainer_mut()
    }

    /// The model: the trainer, or the tiles.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// The observer attached.
    pub fn observer(&self) -> &O {
        &self.observer
    }

    /// The observer attached, to feed it what happens outside the session.
    pub fn observer_mut(&mut self) -> &mut O {
        &mut self.observer
    }

    /// The trainer being trained and the observer, the session over (without
    /// [`Session::finish`]'s work).
    pub fn into_parts(self) -> (Trainer, O) {
        (self.model.into_trainer(), self.observer)
    }

    /// The model and the observer, a GPU backend's steps flushed first (counted as
    /// training), with the clock: to evaluate and record in one go.
    pub fn flushed_parts(&mut self) -> Result<(&mut Model, &mut O, TrainClock), SessionError> {
        self.flush()?;
        Ok((&mut self.model, &mut self.observer, self.clock))
    }

    /// Training time and work so far.
    pub fn clock(&self) -> TrainClock {
        self.clock
    }

    /// The configuration.
    pub fn config(&self) -> &SessionConfig {
        &self.config
    }

    /// Switches to another configuration while running (a node's parameters set live): the
    /// model, its keyframes and the clock stay; selection keeps the keyframes it chose; a water
    /// fit is kept while its settings stay the same; a shorter render period takes effect now.
    pub fn reconfigure(&mut self, config: SessionConfig) -> Result<(), SessionError> {
        config.validate()?;
        self.gate = match (self.gate.take(), &config.selection) {
            (Some(mut gate), Some(selection)) => {
                gate.reconfigure(selection.clone())?;
                Some(gate)
            }
            (_, selection) => selection.clone().map(CandidateGate::new).transpose()?,
        };
        let water = |c: &SessionConfig| c.restored.as_ref().and_then(|r| r.fitted_water);
        if water(&config) != water(&self.config) {
            self.water = water(&config).map(KeyframeWater::new).transpose()?;
        }
        if let Some(every) = config.render_every {
            self.next_render = self.next_render.min(Instant::now() + every);
        }
        self.config = config;
        Ok(())
    }

    /// Whether the backend failed and training stopped.
    pub fn halted(&self) -> bool {
        self.halted
    }

    /// Whether the trainer holds a keyframe.
    pub fn has_keyframes(&self) -> bool {
        !self.model.trainer().keyframes().is_empty()
    }

    /// After a resume: the newest keyframe in the model becomes the latest, with `tag`, so that
    /// periodic renders start before the next keyframe arrives.
    pub fn adopt_newest_keyframe(&mut self, tag: T) {
        if let Some(k) = self.model.trainer().keyframes().iter().max_by_key(|k| k.id) {
            self.latest = Some(Latest {
                id: Some(k.id),
                intrinsics: k.intrinsics,
                pose: k.pose,
                stamp_ns: k.stamp_ns,
                tag,
                rgb: Vec::new(),
            });
        }
    }

    fn emit(&mut self, event: Event<'_, T>) -> Result<(), SessionError> {
        self.observer.observe(&event).map_err(SessionError::Observer)
    }

    fn problem(&mut self, kind: &'static str, detail: String) -> Result<(), SessionError> {
        self.emit(Event::Problem { kind, detail })
    }

    fn tile_problems(&mut self, problems: Vec<TileProblem>) -> Result<(), SessionError> {
        for p in problems {
            let detail = match p.tile {
                Some(tile) => format!("{tile}: {}", p.detail),
                None => p.detail,
            };
            self.problem(p.kind, detail)?;
        }
        Ok(())
    }

    /// Tells the observer of a problem met outside the session (a keyframe the frontend could
    /// not hand over, say).
    pub fn report(&mut self, kind: &'static str, detail: String) -> Result<(), SessionError> {
        self.problem(kind, detail)
    }

    /// Offers a frame: with selection, it becomes a candidate or is rejected, and a closed
    /// window's best candidate joins the trainer; without, it joins the trainer.
    pub fn offer(&mut self, frame: PosedImage<T>) -> Result<Offered, SessionError> {
        let Some(gate) = &mut self.gate else {
            let id = self.add_keyframe(frame, 0.0)?;
            return Ok(Offered { verdict: None, keyframe: Some(id) });
        };
        let candidate =
            Frame { index: frame.index, stamp_ns: frame.stamp_ns, camera_pose: frame.pose, sharpness: frame.sharpness };
        let (verdict, chosen) = gate.offer(candidate, || frame);
        let keyframe = match chosen {
            Some((sel, frame)) => Some(self.add_keyframe(frame, sel.score)?),
            None => None,
        };
        Ok(Offered { verdict: Some(verdict), keyframe })
    }

    /// The end of the stream: the best candidate of an unfinished window joins the trainer.
    pub fn finish_selection(&mut self) -> Result<Option<u64>, SessionError> {
        match self.gate.as_mut().and_then(|g| g.finish()) {
            Some((sel, frame)) => Ok(Some(self.add_keyframe(frame, sel.score)?)),
            None => Ok(None),
        }
    }

    /// Adds a keyframe to the trainer (a frame already selected); returns its id.
    pub fn add_keyframe(&mut self, frame: PosedImage<T>, score: f64) -> Result<u64, SessionError> {
        if let Some(sub) = self.config.submaps.clone()
            && !self.submaps_refused
            && self.model.leaves_first_tile(&sub.tiling, &frame.pose)
        {
            self.flush()?;
            match self.model.start_tiles(sub.tiling, sub.backend, &sub.dir) {
                Ok(problems) => self.tile_problems(problems)?,
                Err(e) => {
                    self.submaps_refused = true;
                    self.problem("submaps refused: the model stays one trainer", e.to_string())?;
                }
            }
        }
        if self.model.tiles().is_some() {
            self.flush()?;
        }
        let (id, problems) = self.model.add_keyframe(submaps::NewKeyframe {
            rgb: frame.image.as_raw(),
            intrinsics: frame.intrinsics,
            pose: frame.pose,
            stamp_ns: Some(frame.stamp_ns),
            pose_variance: frame.pose_variance,
        })?;
        self.tile_problems(problems)?;
        self.emit(Event::Keyframe { id, frame: &frame, score })?;
        let rgb = if self.config.restored.is_some() { frame.image.into_raw() } else { Vec::new() };
        self.latest = Some(Latest {
            id: Some(id),
            intrinsics: frame.intrinsics,
            pose: frame.pose,
            stamp_ns: Some(frame.stamp_ns),
            tag: frame.tag,
            rgb,
        });
        Ok(id)
    }

    /// One training step. A backend failure halts training for good (the last checkpoint
    /// stays); the error is returned either way.
    pub fn step(&mut self) -> Result<StepStats, SessionError> {
        let t0 = Instant::now();
        let stats = match self.model.trainer_mut().step() {
            Ok(stats) => stats,
            Err(e) => {
                if matches!(e, NerfError::Backend(_)) {
                    self.halted = true;
                }
                return Err(e.into());
            }
        };
        self.clock.seconds += t0.elapsed().as_secs_f64();
        self.clock.steps += 1;
        self.clock.samples += stats.samples as u64;
        self.status_samples += stats.samples as u64;
        self.dirty = true;
        let (step, clock) = (self.model.trainer().step_count(), self.clock);
        self.emit(Event::Step { step, clock, stats })?;
        Ok(stats)
    }

    /// Trains until `done(clock)` says so, the stop flag is set, or there is no keyframe to
    /// train on, handing the observer the model between steps when it wants it and writing
    /// checkpoints when due. The observer is asked before the first step too. With tiles, the
    /// tiles take turns of [`TILE_TURN_STEPS`] steps, from the current one.
    pub fn train_until(
        &mut self,
        mut done: impl FnMut(TrainClock) -> bool,
        stop: Option<&AtomicBool>,
        mut progress: impl FnMut(&Trainer, TrainClock),
    ) -> Result<Trained, SessionError> {
        let mut trained = Trained::default();
        loop {
            trained.inspect_seconds += self.inspect_if_wanted()?;
            if done(self.clock) || !self.has_keyframes() {
                break;
            }
            if stop.is_some_and(|s| s.load(Ordering::Relaxed)) {
                trained.stopped = true;
                break;
            }
            self.step()?;
            trained.steps += 1;
            if trained.steps % TILE_TURN_STEPS == 0 && self.model.tiles().is_some_and(|t| t.tiles().len() > 1) {
                self.flush()?;
                let problems = self.model.train_next_tile()?;
                self.tile_problems(problems)?;
            }
            progress(self.model.trainer(), self.clock);
            if self.checkpoint_due(Instant::now()) {
                let t = Instant::now();
                self.save_checkpoint()?;
                trained.checkpoint_seconds += t.elapsed().as_secs_f64();
            }
        }
        Ok(trained)
    }

    /// Hands the observer the model when it wants it (steps in flight flushed first); returns
    /// the seconds it kept it.
    fn inspect_if_wanted(&mut self) -> Result<f64, SessionError> {
        if !self.observer.wants_model(self.clock) {
            return Ok(0.0);
        }
        self.flush()?;
        let t = Instant::now();
        self.observer.inspect(&mut self.model, self.clock).map_err(SessionError::Observer)?;
        Ok(t.elapsed().as_secs_f64())
    }

    /// Waits for a GPU backend's steps in flight (counted as training).
    pub fn flush(&mut self) -> Result<(), SessionError> {
        let t0 = Instant::now();
        let samples = self.model.trainer_mut().flush()?.samples as u64;
        self.clock.samples += samples;
        self.status_samples += samples;
        self.clock.seconds += t0.elapsed().as_secs_f64();
        Ok(())
    }

    /// Renders the view at `pose` with the latest keyframe's intrinsics times `scale`, and
    /// tells the observer.
    pub fn render(
        &mut self,
        pose: &Isometry3<f64>,
        scale: f64,
        tag: &T,
        periodic: bool,
    ) -> Result<Rendered, SessionError> {
        let intrinsics = self.latest.as_ref().map(|l| l.intrinsics).ok_or(NerfError::NoKeyframes)?;
        let rendered = self.render_view(pose, &intrinsics, scale)?;
        let step = self.model.trainer().step_count();
        self.emit(Event::Render { tag, rendered: &rendered, step, periodic })?;
        Ok(rendered)
    }

    /// A render in the configured view ([`render_in_view`], through the water fitted to the
    /// keyframes once a fit is in use), from the tile the view looks at.
    fn render_view(
        &mut self,
        pose: &Isometry3<f64>,
        intrinsics: &Intrinsics,
        scale: f64,
    ) -> Result<Rendered, SessionError> {
        let model::ViewTrainer { trainer, problems, .. } = self.model.view_trainer(pose)?;
        let fit = self.water.as_ref().and_then(KeyframeWater::fit);
        let fit = fit.filter(|_| self.config.render_view == MediumView::WaterFree);
        let options = self.config.restored.as_ref().map(|r| r.options).unwrap_or_default();
        let view = render_in_view(trainer, fit, &options, self.config.render_view, pose, intrinsics, scale);
        self.tile_problems(problems)?;
        let view = view?;
        if let Some(reason) = &view.fallback {
            log::debug!("water-free render through the fitted water refused ({reason}); the object field's color");
        }
        Ok(view.rendered)
    }

    /// Answers a render request; what fails in the NeRF is a [`Event::Problem`] (only an
    /// observer's failure is an error).
    pub fn render_request(&mut self, pose: &Isometry3<f64>, scale: f64, tag: &T) -> Result<(), SessionError> {
        if self.latest.is_none() {
            return self.problem("render request before the first keyframe", "nothing to render yet".into());
        }
        match self.render(pose, scale, tag, false) {
            // a pose off the map (with tiles) is a bad request too
            Err(SessionError::Nerf(e)) => self.problem("render failed", e.to_string()),
            Err(SessionError::Submap(e)) => self.problem("render failed", e.to_string()),
            other => other.map(drop),
        }
    }

    /// One round of a live session: the periodic render (and restored frame) when due, a piece
    /// of the water refit, one training step, the status and the checkpoint when due. What
    /// fails in the NeRF is a [`Event::Problem`] and the session goes on; only an observer's
    /// failure is an error.
    pub fn tick(&mut self, now: Instant) -> Result<Tick, SessionError> {
        self.periodic_render(now)?;
        if !self.halted {
            self.advance_water(now)?;
        }
        let mut tick = Tick::default();
        if !self.halted {
            match self.inspect_if_wanted() {
                Err(SessionError::Nerf(e)) => self.problem("flush before inspection failed", e.to_string())?,
                other => drop(other?),
            }
        }
        if self.has_keyframes() && !self.halted {
            match self.step() {
                Ok(_) => tick.trained = true,
                Err(SessionError::Nerf(e @ NerfError::Backend(_))) => {
                    self.dirty = false;
                    self.problem("training stopped: the backend failed (the last checkpoint stays)", e.to_string())?;
                }
                Err(SessionError::Nerf(e)) => self.problem("training step failed", e.to_string())?,
                Err(e) => return Err(e),
            }
        }
        if let Some(every) = self.config.status_every
            && now.duration_since(self.last_status) >= every
        {
            self.status(now)?;
        }
        if self.checkpoint_due(now) {
            match self.save_checkpoint() {
                Err(SessionError::Nerf(e)) => self.problem("checkpoint failed", e.to_string())?,
                other => drop(other?),
            }
        }
        Ok(tick)
    }

    fn periodic_render(&mut self, now: Instant) -> Result<(), SessionError> {
        let Some(every) = self.config.render_every else { return Ok(()) };
        let Some(latest) = &self.latest else { return Ok(()) };
        if now < self.next_render {
            return Ok(());
        }
        let (pose, tag) = (self.model.trainer().corrected_pose(&latest.pose, latest.stamp_ns), latest.tag.clone());
        let scale = self.config.render_scale;
        match self.render(&pose, scale, &tag, true) {
            // the restored keyframe takes its depth from this render (same pose and scale)
            Ok(rendered) if self.config.restored.is_some() => self.restore_latest(&DepthImage::of(&rendered))?,
            Ok(_) => {}
            Err(SessionError::Nerf(e)) => self.problem("render failed", e.to_string())?,
            Err(SessionError::Submap(e)) => self.problem("render failed", e.to_string())?,
            Err(e) => return Err(e),
        }
        let took = now.elapsed();
        let factor = 1.0 / PERIODIC_RENDER_SHARE - 1.0;
        self.next_render = Instant::now() + every.max(took.mul_f64(factor));
        Ok(())
    }

    /// One piece of the water refit's work, when due.
    fn advance_water(&mut self, now: Instant) -> Result<(), SessionError> {
        let Some(water) = &mut self.water else { return Ok(()) };
        match water.advance(self.model.trainer_mut(), now) {
            Ok(WaterWork::Fitted) => {
                if let Some(fit) = water.fit() {
                    log::info!(
                        "water refitted to {} keyframes ({} surface points, {} observations, depth agreement \
                         {:.0}%, {}): attenuation {:.3?} /m, backscatter {:.3?} /m, veiling light {:.3?}",
                        water.fitted_keyframes().len(),
                        fit.points.len(),
                        fit.observations,
                        100.0 * fit.depth_agreement,
                        uw_water::fit::held_out_summary(fit.held_out.as_ref()),
                        fit.medium.attenuation,
                        fit.medium.backscatter,
                        fit.water
                    );
                }
                Ok(())
            }
            Ok(WaterWork::Failed(e)) => {
                let keeping = if water.fit().is_some() { "the last fit" } else { "the NeRF's own water" };
                log::warn!("water refit failed ({e}); restored frames keep {keeping}");
                Ok(())
            }
            Ok(WaterWork::Idle | WaterWork::Rendered) => Ok(()),
            Err(e) => self.problem("water refit failed", e.to_string()),
        }
    }

    /// The latest keyframe with the water taken out, with the NeRF's `depth` at its pose:
    /// through the water fitted to the keyframes when there is a fit, else the NeRF's own.
    fn restore_latest(&mut self, depth: &DepthImage) -> Result<(), SessionError> {
        let Some(options) = self.config.restored.as_ref().map(|r| r.options) else { return Ok(()) };
        let Some(latest) = &mut self.latest else { return Ok(()) };
        if latest.rgb.is_empty() {
            // resumed from a checkpoint: the newest keyframe's pixels are in the model
            match latest.id.and_then(|id| self.model.trainer().keyframes().iter().find(|k| k.id == id)) {
                Some(kf) => latest.rgb = kf.rgb.clone(),
                None => return Ok(()),
            }
        }
        let trainer = self.model.trainer_mut();
        let (intrinsics, pose, id) =
            (latest.intrinsics, trainer.corrected_pose(&latest.pose, latest.stamp_ns), latest.id);
        let through = match self.water.as_ref().and_then(|w| w.fit().map(|fit| (w, fit))) {
            Some((water, fit)) => {
                let far = trainer.config().march.far_m as f32;
                let view = FitView { rgb: &latest.rgb, depth, pose };
                // too few fitted points in view: the fit's mean gain
                let gain = water.gain(id, &view, &intrinsics, far).unwrap_or(1.0);
                RestoreWater::Fitted { fit, gain }
            }
            None => RestoreWater::Model,
        };
        let restored = trainer.restore_through(&latest.rgb, &pose, &intrinsics, depth, through, &options);
        let tag = latest.tag.clone();
        match restored {
            Ok(restored) => self.emit(Event::Restored { tag: &tag, restored: &restored }),
            Err(e) => self.problem("restore failed", e.to_string()),
        }
    }

    /// Sends the status now (samples per second since the last one).
    pub fn status(&mut self, now: Instant) -> Result<(), SessionError> {
        let elapsed = now.duration_since(self.last_status).as_secs_f64().max(1e-9);
        let rate = self.status_samples as f64 / elapsed;
        self.status_samples = 0;
        self.last_status = now;
        self.send_status(rate)
    }

    fn send_status(&mut self, samples_per_second: f64) -> Result<(), SessionError> {
        let trainer = self.model.trainer();
        let last = trainer.last_step();
        let status = SessionStatus {
            step: trainer.step_count(),
            seconds: self.started.elapsed().as_secs_f64(),
            loss: last.loss,
            psnr_db: if last.mse > 0.0 { -10.0 * last.mse.log10() } else { 0.0 },
            samples_per_ray: if last.rays > 0 { last.samples as f64 / last.rays as f64 } else { 0.0 },
            keyframes: trainer.keyframes().len(),
            samples_per_second,
            backend: trainer.backend_description(),
        };
        self.emit(Event::Status(&status))
    }

    /// Whether a checkpoint is due: trained since the last one, and its interval is over.
    pub fn checkpoint_due(&self, now: Instant) -> bool {
        let due = self.config.checkpoint_every.is_some_and(|every| now.duration_since(self.last_checkpoint) >= every);
        due && self.dirty && self.config.checkpoint.is_some()
    }

    /// Writes the checkpoint now (atomically): with tiles, every tile changed since it was
    /// last written into the tile folder (a tile that fails is a [`Event::Problem`]), and the
    /// current tile to the checkpoint file. Returns false when there is no checkpoint file
    /// configured or nothing to save (no keyframe yet).
    pub fn save_checkpoint(&mut self) -> Result<bool, SessionError> {
        if !self.has_keyframes() {
            return Ok(false);
        }
        let t = Instant::now();
        let problems = self.model.save_tiles();
        self.tile_problems(problems)?;
        let Some(path) = self.config.checkpoint.clone() else { return Ok(false) };
        self.model.trainer().save(&path)?;
        // the water in use beside it, for water-free renders of the saved model
        if let Some(fit) = self.water.as_ref().and_then(KeyframeWater::fit) {
            let water = uw_water::saved::beside(&path);
            if let Err(e) = uw_water::saved::SavedWater::save(fit, &water) {
                self.problem("saving the fitted water failed", e.to_string())?;
            }
        }
        let seconds = t.elapsed().as_secs_f64();
        self.dirty = false;
        self.last_checkpoint = Instant::now();
        let step = self.model.trainer().step_count();
        log::info!("checkpoint at step {step} saved to {} in {seconds:.2} s", path.display());
        self.emit(Event::Checkpoint { path: &path, step, seconds })?;
        Ok(true)
    }

    /// Ends a live session: the checkpoint when anything changed since the last one (or none
    /// was written yet), a last status, the observer finished. A checkpoint failure is a
    /// [`Event::Problem`]. Returns the trainer and the observer.
    pub fn finish(mut self) -> Result<(Trainer, O), SessionError> {
        let missing = self.config.checkpoint.as_ref().is_some_and(|p| !p.exists());
        if self.dirty || missing || self.model.tiles().is_some() {
            match self.save_checkpoint() {
                Err(SessionError::Nerf(e)) => self.problem("checkpoint failed", e.to_string())?,
                other => drop(other?),
            }
        }
        if self.config.status_every.is_some() {
            self.send_status(0.0)?;
        }
        self.observer.finish().map_err(SessionError::Observer)?;
        Ok((self.model.into_trainer(), self.observer))
    }
}

#[cfg(test)]
mod tests;
