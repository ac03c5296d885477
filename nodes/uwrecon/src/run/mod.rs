//! `uwrecon run`: the whole chain on a dive log in one process, without DDS, through the same
//! libraries as the nodes: decode, enhance (temporal), select keyframes with poses from the
//! odometry and `/tf_static`, train the NeRF incrementally in bag order, keep training until
//! the budget is spent, then score held-out frames, render a fly-through, and write the model,
//! the keyframes dataset, the renders, `report.json`/`report.md` and `recording.rrd`.
//!
//! "Incrementally in bag order": while the bag streams in, the trainer gets the share
//! `live_share` of the budget, spread over the frames in proportion to how far the stream has
//! come; keyframes join the trainer as they are selected, the way nerf_node sees them live.

mod holdout;
mod recall;
mod report;
mod stream;
mod surface;

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context;
use nalgebra::Isometry3;
use uw_bag::BagReader;
use uw_enhance::EnhanceConfig;
use uw_keyframe::params::KeyframeParams;
use uw_nerf::{Intrinsics, NerfConfig, Trainer};
use uw_record::{Recorder, RenderView};
use uw_session::evaluation::{HeldFrame, HeldOut, baselines};
use uw_session::water_feedback::WaterFeedback;
use uw_session::{Budget, Event, Model, Observer, ObserverError, Session, SessionConfig, TrainClock};
use uw_water::keyframes::KeyframeWaterSettings;

use crate::dive::{DatasetWriter, Ingest, IngestLoop, Navigation};
use holdout::{evaluate_all, evaluate_other_poses, restoration, true_water};
pub use report::*;
pub use surface::SurfaceReport;

/// Every stage's parameters: one YAML with the nodes' sections (`enhance_node:`,
/// `keyframe_node:`, `nerf_node:` with `ros__parameters:`) or plain `enhance:`, `keyframe:`,
/// `nerf:` sections; a stage left out keeps its defaults.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunConfig {
    /// Enhancement (enhance_node's parameters).
    pub enhance: EnhanceConfig,
    /// Poses and selection (keyframe_node's).
    pub keyframe: KeyframeParams,
    /// The NeRF (nerf_node's).
    pub nerf: NerfConfig,
}

const STAGES: [(&str, &str); 3] = [("enhance_node", "enhance"), ("keyframe_node", "keyframe"), ("nerf_node", "nerf")];

/// Reads a [`RunConfig`]; unknown sections and unknown or mistyped parameters are errors that
/// name them.
pub fn load_run_config(path: &Path) -> anyhow::Result<RunConfig> {
    let doc = crate::config::read_yaml(path)?;
    let map = match &doc {
        serde_json::Value::Object(m) => m,
        serde_json::Value::Null => &Default::default(),
        _ => anyhow::bail!("{}: expected sections {:?}", path.display(), STAGES),
    };
    for key in map.keys() {
        let k = key.as_str();
        anyhow::ensure!(
            STAGES.iter().any(|(node, section)| k == *node || k == *section),
            "{}: unknown section {key:?} (known: enhance_node/enhance, keyframe_node/keyframe, nerf_node/nerf)",
            path.display()
        );
    }
    let stage = |node: &str, section: &str| crate::config::stage_section(&doc, &[node], section).cloned();
    let mut c = RunConfig::default();
    if let Some(v) = stage("enhance_node", "enhance") {
        c.enhance = crate::config::parse_stage(v, path, "enhance")?;
    }
    if let Some(v) = stage("keyframe_node", "keyframe") {
        c.keyframe = crate::config::parse_stage(v, path, "keyframe")?;
    }
    if let Some(v) = stage("nerf_node", "nerf") {
        let p: uw_session::params::NerfNodeParams = crate::config::parse_stage(v, path, "nerf")?;
        p.node.validate().map_err(|e| anyhow::anyhow!("{}: nerf: {e}", path.display()))?;
        c.nerf = p.nerf;
    }
    c.enhance.validate().map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    c.keyframe.validate().map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    c.nerf.validate().map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(c)
}

/// Options of `uwrecon run`.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Image topic (default: the bag's only image topic).
    pub image_topic: Option<String>,
    /// Enhance frames (off: train on the raw frames).
    pub enhance: bool,
    /// Stage parameters.
    pub config: RunConfig,
    /// Training budget (evaluation, rendering and checkpoints not counted).
    pub budget: Budget,
    /// Share of the budget trained while the bag streams in, [0, 1].
    pub live_share: f64,
    /// Fractions of the budget, in [0, 1], at which the water is fitted to the keyframes and
    /// set in the model (none by default).
    pub water_feedback: Vec<f64>,
    /// Hold the model's medium at each water fed back (else it learns on from it).
    pub hold_fed_water: bool,
    /// The water the NeRF starts from (held as `hold_fed_water` says); `None`: its own.
    pub start_water: Option<uw_nerf::WaterEstimate>,
    /// Hold out every K-th posed frame for evaluation (0 = none).
    pub holdout: usize,
    /// Most held-out frames kept (evenly thinned beyond), ≥ 1.
    pub max_holdout: usize,
    /// Held-out frames scored at the intermediate evaluations (all at the end).
    pub eval_frames: usize,
    /// Bag seconds (from the first image) at which the held-out frames seen so far are scored,
    /// and scored again at the end: what the model forgot (none by default).
    pub eval_at_bag: Vec<f64>,
    /// Train on every posed frame that is not held out instead of the selected keyframes.
    pub all_frames: bool,
    /// Frames of the fly-through along the trajectory (0 = none).
    pub flythrough_frames: usize,
    /// Resolution of the fly-through, fraction of the camera's, (0, 1].
    pub flythrough_scale: f64,
    /// Enhancement quality scored on every N-th frame (flicker on all), ≥ 1.
    pub metrics_every: usize,
    /// Wall-clock seconds between checkpoints (0 = only at the end).
    pub checkpoint_every: f64,
    /// Write `recording.rrd`.
    pub record: bool,
    /// Also stream the recording to the viewer at this URL.
    pub rerun_connect: Option<String>,
    /// Show progress bars.
    pub progress: bool,
    /// Set (e.g. by Ctrl-C) to stop early: the model and report are saved, the run fails.
    pub interrupt: Arc<AtomicBool>,
    /// Also score the held-out frames at poses fitted to each with the field frozen (a row of
    /// its own; none by default).
    pub test_time_poses: Option<uw_nerf::poses::PoseFitConfig>,
    /// Which backend trains the NeRF.
    pub backend: uw_nerf::BackendChoice,
    /// Tiles once the survey leaves its first one, kept in `OUT/model/tiles` (`None`: one
    /// model however long the dive). Default the default tiling.
    pub submaps: Option<uw_session::submaps::SubmapConfig>,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            image_topic: None,
            enhance: true,
            config: RunConfig::default(),
            budget: Budget::Seconds(120.0),
            live_share: 0.5,
            water_feedback: Vec::new(),
            hold_fed_water: true,
            start_water: None,
            holdout: 8,
            max_holdout: 32,
            eval_frames: 3,
            eval_at_bag: Vec::new(),
            all_frames: false,
            flythrough_frames: 20,
            flythrough_scale: 0.5,
            metrics_every: 8,
            checkpoint_every: 60.0,
            record: true,
            rerun_connect: None,
            progress: false,
            interrupt: Arc::new(AtomicBool::new(false)),
            test_time_poses: None,
            backend: uw_nerf::BackendChoice::Auto,
            submaps: Some(Default::default()),
        }
    }
}

fn peak_rss_mib() -> f64 {
    uw_common::proc::status_mib(None, "VmHWM").unwrap_or(0.0)
}

/// Fails early and clearly when `out` cannot be written.
fn check_writable(out: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create the output folder {}", out.display()))?;
    let probe = out.join(".uwrecon-write-test");
    std::fs::write(&probe, b"").with_context(|| format!("cannot write to the output folder {}", out.display()))?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

/// What `uwrecon run`'s session tells: keyframes to the dataset and the recording, training
/// scalars to the recording, the held-out evaluations on their schedule (scores and the
/// occupancy grid recorded with each). The run feeds the recorder the streamed frames.
pub(crate) struct RunObserver {
    recorder: Recorder,
    dataset: DatasetWriter,
    world: String,
    intrinsics: Intrinsics,
    held: HeldOut,
    feedback: WaterFeedback,
    /// When the run started, and a point of progress after each minute of training.
    started: Instant,
    progress: Vec<report::ProgressPoint>,
}

/// Seconds of training between two points of [`report::NerfReport::progress`].
const PROGRESS_EVERY_S: f64 = 60.0;

impl RunObserver {
    /// Records a streamed frame at its bag time.
    fn frame(
        &mut self,
        stamp_ns: u64,
        raw: Option<&image::RgbImage>,
        enhanced: Option<&image::RgbImage>,
        pose: &Isometry3<f64>,
    ) {
        self.recorder.frame(&self.world, stamp_ns, raw, enhanced, pose, &self.intrinsics);
    }

    /// Where training stands at `clock`.
    fn progress_point(&self, clock: TrainClock) -> report::ProgressPoint {
        report::ProgressPoint {
            wall_seconds: self.started.elapsed().as_secs_f64(),
            train_seconds: clock.seconds,
            steps: clock.steps,
            rss_mib: uw_common::proc::status_mib(None, "VmRSS").unwrap_or(0.0),
        }
    }

    /// The occupied cells of the occupancy grid, in the recording.
    fn record_occupancy(&mut self, trainer: &Trainer, seconds: f64) {
        let Some(o) = trainer.origin() else { return };
        let centres: Vec<[f32; 3]> = trainer
            .occupancy()
            .occupied_centres()
            .iter()
            .map(|c| [c[0] + o.x as f32, c[1] + o.y as f32, c[2] + o.z as f32])
            .collect();
        let r = trainer.occupancy().cell_size() / 2.0;
        self.recorder.occupancy(&self.world, trainer.step_count(), seconds, &centres, r);
    }

    /// The keyframes' camera centres in time order, as odometry gave them and as refined.
    fn record_keyframe_paths(&mut self, trainer: &Trainer, seconds: f64) {
        let mut kfs: Vec<&uw_nerf::trainer::Keyframe> = trainer.keyframes().iter().collect();
        kfs.sort_by_key(|k| (k.stamp_ns, k.id));
        let centre = |p: nalgebra::Isometry3<f64>| p.translation.vector.map(|v| v as f32).into();
        let odometry: Vec<[f32; 3]> = kfs.iter().map(|k| centre(k.pose)).collect();
        let refined: Vec<[f32; 3]> = kfs.iter().map(|k| centre(k.corrected_pose())).collect();
        self.recorder.keyframe_paths(&self.world, trainer.step_count(), seconds, &odometry, &refined);
    }
}

impl Observer<()> for RunObserver {
    fn observe(&mut self, event: &Event<'_, ()>) -> Result<(), ObserverError> {
        match event {
            Event::Keyframe { frame: f, score, .. } => {
                self.dataset.add(&f.image, f.index, f.stamp_ns, &f.pose, f.sharpness, *score)?;
                self.recorder.keyframe(&self.world, f.index, f.stamp_ns, &f.pose, &f.intrinsics, &f.image);
            }
            Event::Step { step, clock, stats } => {
                if clock.seconds >= (self.progress.len() + 1) as f64 * PROGRESS_EVERY_S {
                    self.progress.push(self.progress_point(*clock));
                }
                if stats.steps > 0 {
                    let per_ray = stats.samples as f64 / stats.rays.max(1) as f64;
                    self.recorder.training(*step, clock.seconds, stats.loss, per_ray);
                }
            }
            _ => {}
        }
        Ok(())
    }

    fn wants_model(&self, clock: TrainClock) -> bool {
        self.held.due(clock) || Observer::<()>::wants_model(&self.feedback, clock)
    }

    fn inspect(&mut self, model: &mut Model, clock: TrainClock) -> Result<(), ObserverError> {
        if Observer::<()>::wants_model(&self.feedback, clock) {
            Observer::<()>::inspect(&mut self.feedback, model, clock)?;
        }
        if !self.held.due(clock) {
            return Ok(());
        }
        Observer::<()>::inspect(&mut self.held, model, clock)?;
        if let Some(row) = self.held.rows().last() {
            self.recorder.evaluation(row.step, row.train_seconds, row.psnr_db, row.csnr_db, row.ssim);
        }
        self.record_occupancy(model.trainer(), clock.seconds);
        Ok(())
    }
}

/// The session `uwrecon run` drives: frames carry no tag beyond their index and stamp.
pub(crate) type RunSession = Session<(), RunObserver>;

impl RunOptions {
    /// Checks the ranges the stages' own configurations do not.
    fn validate(&self) -> anyhow::Result<()> {
        anyhow::ensure!((0.0..=1.0).contains(&self.live_share), "--live-share must be in [0, 1]");
        anyhow::ensure!(
            self.water_feedback.iter().all(|f| (0.0..=1.0).contains(f)),
            "--water-feedback fractions must be in [0, 1]"
        );
        anyhow::ensure!(
            self.eval_at_bag.iter().all(|s| s.is_finite() && *s >= 0.0),
            "--eval-at-bag seconds must be finite and >= 0"
        );
        anyhow::ensure!(
            self.max_holdout >= 1 && self.metrics_every >= 1,
            "--max-holdout and metrics stride must be >= 1"
        );
        anyhow::ensure!(
            self.flythrough_scale > 0.0 && self.flythrough_scale <= 1.0,
            "--flythrough-scale must be in (0, 1]"
        );
        if let Some(tiling) = &self.submaps {
            tiling.validate()?;
        }
        Ok(())
    }

    /// The session of a run writing its checkpoint to `checkpoint`, its tiles into `tiles`.
    fn session_config(&self, checkpoint: &Path, tiles: &Path) -> SessionConfig {
        SessionConfig {
            checkpoint: Some(checkpoint.to_path_buf()),
            checkpoint_every: (self.checkpoint_every > 0.0).then(|| Duration::from_secs_f64(self.checkpoint_every)),
            selection: (!self.all_frames).then(|| self.config.keyframe.selection.clone()),
            submaps: self.submaps.clone().map(|tiling| uw_session::SubmapSettings {
                tiling,
                dir: tiles.to_path_buf(),
                backend: self.backend,
            }),
            ..SessionConfig::default()
        }
    }
}

/// Reads a water (`--start-water`): finite, positive coefficients up to the model's bound and
/// a veiling light in [0, 1].
pub fn load_water(path: &Path) -> anyhow::Result<uw_nerf::WaterEstimate> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let water: uw_nerf::WaterEstimate = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a water (attenuation, backscatter, color)", path.display()))?;
    let coefficient = |v: &f64| v.is_finite() && *v > 0.0 && *v <= uw_nerf::model::MAX_MEDIUM_COEFFICIENT;
    anyhow::ensure!(
        water.attenuation.iter().chain(&water.backscatter).all(coefficient),
        "{}: attenuation and backscatter must be in (0, {}] per metre",
        path.display(),
        uw_nerf::model::MAX_MEDIUM_COEFFICIENT
    );
    anyhow::ensure!(
        water.color.iter().all(|c| (0.0..=1.0).contains(c)),
        "{}: the water color must be in [0, 1]",
        path.display()
    );
    Ok(water)
}

/// Runs the chain on `bag` into `out` (see the module documentation).
pub fn run(bag_path: &Path, out: &Path, opts: &RunOptions) -> anyhow::Result<RunReport> {
    let started = Instant::now();
    opts.validate()?;
    check_writable(out)?;
    let bag = BagReader::open(bag_path)?;
    // the folders of an earlier run: their files would mix with this run's
    for sub in ["keyframes", "renders", "model/tiles"] {
        let d = out.join(sub);
        if d.is_dir() {
            std::fs::remove_dir_all(&d).with_context(|| format!("removing the earlier {}", d.display()))?;
        }
    }
    let topic = crate::frames::choose_image_topic(&bag, opts.image_topic.as_deref())?;
    let mut report = RunReport {
        bag: bag_path.display().to_string(),
        image_topic: topic.clone(),
        enhanced: opts.enhance,
        ..Default::default()
    };
    let t_nav = Instant::now();
    let nav = Navigation::load(&bag, &opts.config.keyframe)?;
    let intr = nav.intrinsics()?;
    report.timings_s.navigation = t_nav.elapsed().as_secs_f64();

    let t_out = Instant::now();
    let recorder = open_recorder(opts, out, &nav)?;
    let mut output_s = t_out.elapsed().as_secs_f64();

    let model_dir = out.join("model");
    std::fs::create_dir_all(&model_dir).with_context(|| format!("creating {}", model_dir.display()))?;
    let checkpoint = model_dir.join(uw_nerf::checkpoint::FILE_NAME);
    let observer = RunObserver {
        recorder,
        dataset: DatasetWriter::create(&out.join("keyframes"))?,
        world: nav.world_frame.clone(),
        intrinsics: intr,
        held: HeldOut::default(),
        feedback: WaterFeedback::new(
            KeyframeWaterSettings::default(),
            opts.water_feedback.iter().map(|f| opts.budget.at(*f)).collect(),
            opts.hold_fed_water,
        )?,
        started,
        progress: Vec::new(),
    };
    let mut trainer = Trainer::on(opts.config.nerf.clone(), opts.backend)?;
    trainer.set_frame_source(if opts.enhance { uw_nerf::FrameSource::Enhanced } else { uw_nerf::FrameSource::Raw });
    let mut session = Session::new(trainer, opts.session_config(&checkpoint, &model_dir.join("tiles")), observer)?;
    if let Some(water) = &opts.start_water {
        let (medium, color) = water.as_prior();
        session.trainer_mut().set_water(&medium, color, opts.hold_fed_water)?;
        report.nerf.start_water = Some(*water);
    }
    report.nerf.backend = session.trainer().backend_description();
    log::info!("NeRF backend: {}", report.nerf.backend);

    // the bag streams in: selection and live training
    let truth_dir = crate::synth::clean_truth_dir(bag_path);
    let mut ingest = Ingest::new(&nav, opts.enhance.then(|| opts.config.enhance.clone()))?;
    let total = crate::frames::message_count(&bag, &topic)?;
    let mut stream = stream::Stream::new(opts, truth_dir.clone(), total)?;
    let how = IngestLoop { keep_raw: true, stop: Some(&opts.interrupt), ..IngestLoop::new("ingest", opts.progress) };
    let mut recall = recall::Recall::new(&opts.eval_at_bag);
    crate::dive::ingest_topic(&bag, &topic, &mut ingest, how, |index, result| {
        stream.take(index, result, &mut session)?;
        recall.after_frame(&stream, &mut session)
    })?;
    report.interrupted = opts.interrupt.load(Ordering::Relaxed);
    session.finish_selection()?;
    let (first_stamp, last_stamp) = (stream.first_stamp, stream.last_stamp);
    let (held, enhancement, frames, verdicts, record_s) = stream.finish(&ingest, &mut report.timings_s);
    output_s += record_s;
    report.enhancement = enhancement;
    report.frames = frames;
    report.keyframes.verdicts = verdicts;
    report.nerf.live_steps = session.clock().steps;
    report.keyframes.selected = session.observer().dataset.records.len();
    check_stream(&report, bag_path, &topic, &nav, (first_stamp, last_stamp), opts)?;
    session.observer().dataset.finish(&nav.info, bag_path, &topic, &nav.world_frame)?;
    if !session.has_keyframes() {
        anyhow::ensure!(
            report.interrupted,
            "{}: no keyframe was selected ({:?})",
            bag_path.display(),
            report.keyframes.verdicts
        );
        anyhow::bail!("interrupted before the first keyframe: nothing to save");
    }

    hold_out(&mut session, held, opts, &mut report)?;

    let (train_s, paused) = train_after_bag(&mut session, opts, &mut report)?;
    report.timings_s.train = train_s;
    output_s += paused.output;
    let mut eval_s = paused.evaluate;

    // the model first: whatever happens next, it is saved
    let t_c = Instant::now();
    session.save_checkpoint()?;
    output_s += t_c.elapsed().as_secs_f64();
    let t_e = Instant::now();
    let holdout_dir = out.join("renders").join("holdout");
    let held = session.observer().held.frames();
    if !held.is_empty() && !report.interrupted {
        for sub in ["render", "depth", "compare"] {
            std::fs::create_dir_all(holdout_dir.join(sub))
                .with_context(|| format!("creating {}", holdout_dir.display()))?;
        }
        let mut real = DatasetWriter::create(&holdout_dir)?;
        for f in held {
            real.add(&f.image, f.index, f.stamp_ns, &f.pose, 0.0, 0.0)?;
        }
        real.finish(&nav.info, bag_path, &topic, &nav.world_frame)?;
        let finals = evaluate_all(&mut session, &holdout_dir, opts.progress, truth_dir.is_some())?;
        report.nerf.surface = evaluate_other_poses(&mut session, bag_path, opts.test_time_poses.as_ref())?;
        if let Some(truth) = &truth_dir {
            let restored =
                restoration(&mut session, truth, &intr, opts.enhance, &holdout_dir, &opts.interrupt, finals)?;
            if let Some((_, Some(fit))) = &restored {
                uw_water::saved::SavedWater::save(fit, &uw_water::saved::beside(&checkpoint))?;
            }
            report.restoration = restored.map(|r| r.0);
        }
    }
    report.nerf.eval.extend(session.observer().held.rows().iter().cloned());
    if !report.interrupted {
        report.nerf.recall = recall.finish(&mut session)?;
    }
    eval_s += recall.seconds;
    let (model, observer, clock) = session.flushed_parts()?;
    observer.record_occupancy(model.trainer(), clock.seconds);
    observer.record_keyframe_paths(model.trainer(), clock.seconds);
    eval_s += t_e.elapsed().as_secs_f64();
    report.timings_s.evaluate = eval_s;

    let t_f = Instant::now();
    if opts.flythrough_frames > 0 && !report.interrupted && last_stamp > first_stamp {
        flythrough(
            &mut session,
            &nav,
            &ingest,
            &out.join("renders").join("flythrough"),
            (first_stamp, last_stamp),
            opts,
        )?;
    }
    report.timings_s.flythrough = t_f.elapsed().as_secs_f64();

    // an interrupt during the renders leaves them incomplete: say so
    report.interrupted |= opts.interrupt.load(Ordering::Relaxed);
    session.flush()?;
    report_model(&mut report, &session, bag_path);
    let t_r = Instant::now();
    let (_, observer) = session.into_parts();
    observer.recorder.finish()?;
    if opts.record {
        report.recording = Some(out.join("recording.rrd").display().to_string());
    }
    output_s += t_r.elapsed().as_secs_f64();
    report.timings_s.output = output_s;
    report.timings_s.total = started.elapsed().as_secs_f64();
    report.peak_rss_mib = peak_rss_mib();
    write_report(out, &report)?;
    if report.interrupted {
        anyhow::bail!("interrupted: model ({} steps) and report saved in {}", report.nerf.steps, out.display());
    }
    Ok(report)
}

/// Scores the baselines on the held-out frames and hands those to the observer's evaluation:
/// at the end of the live share, half-way through the rest (and, by the run, at the end).
fn hold_out(
    session: &mut RunSession,
    held: Vec<HeldFrame>,
    opts: &RunOptions,
    report: &mut RunReport,
) -> anyhow::Result<()> {
    let intr = session.observer().intrinsics;
    let train_px: Vec<&[u8]> = session.trainer().keyframes().iter().map(|k| k.rgb.as_slice()).collect();
    let held_px: Vec<&[u8]> = held.iter().map(|f| f.image.as_raw().as_slice()).collect();
    report.nerf.eval = baselines(&train_px, &held_px, intr.width as usize, intr.height as usize)?.unwrap_or_default();
    let schedule = if report.interrupted {
        Vec::new()
    } else {
        vec![opts.budget.at(opts.live_share), opts.budget.at(0.5 * (1.0 + opts.live_share))]
    };
    let interrupt = Some(opts.interrupt.clone());
    session.observer_mut().held = HeldOut::new(held, schedule, Some(opts.eval_frames), interrupt);
    Ok(())
}

/// Fails with the reason when the stream gave nothing to reconstruct from (unless interrupted).
fn check_stream(
    report: &RunReport,
    bag_path: &Path,
    topic: &str,
    nav: &Navigation,
    (first_stamp, last_stamp): (u64, u64),
    opts: &RunOptions,
) -> anyhow::Result<()> {
    let (f, bag_name) = (&report.frames, bag_path.display());
    if report.interrupted {
        return Ok(());
    }
    if f.images == 0 {
        anyhow::bail!("{bag_name}: no messages on the image topic {topic}");
    }
    if f.posed == 0 {
        if f.no_pose > 0 {
            anyhow::bail!(
                "{bag_name}: no image has an odometry pose ({}; largest gap interpolated: {} s)",
                nav.describe_overlap(first_stamp, last_stamp),
                opts.config.keyframe.max_odom_gap
            );
        }
        anyhow::bail!(
            "{bag_name}: no usable image ({} undecodable, {} of the wrong size)",
            f.undecodable,
            f.wrong_size
        );
    }
    if f.posed < 2 {
        anyhow::bail!(
            "{bag_name}: only {} frame with a pose; a reconstruction needs at least 2 (and more to be any good)",
            f.posed
        );
    }
    Ok(())
}

/// Time the post-bag training loop paused for, seconds.
#[derive(Default)]
struct Paused {
    evaluate: f64,
    output: f64,
}

/// Trains after the bag until the budget is spent, with held-out evaluations on the observer's
/// schedule; returns the training seconds (pauses not counted) and the pauses.
fn train_after_bag(
    session: &mut RunSession,
    opts: &RunOptions,
    report: &mut RunReport,
) -> anyhow::Result<(f64, Paused)> {
    let remaining = (1.0 - opts.budget.spent(session.clock())).max(0.0);
    let bar_len = match opts.budget {
        Budget::Seconds(s) => (remaining * s).ceil() as u64,
        Budget::Steps(n) => (remaining * n as f64).ceil() as u64,
    };
    let bar = crate::progress::bar(opts.progress, bar_len, "train");
    let start = session.clock();
    let t_train = Instant::now();
    let budget = opts.budget;
    let trained = session.train_until(
        |clock| budget.reached(clock),
        Some(&opts.interrupt),
        |_, clock| match budget {
            Budget::Seconds(_) => bar.set_position((clock.seconds - start.seconds) as u64),
            Budget::Steps(_) => bar.set_position(clock.steps - start.steps),
        },
    )?;
    report.interrupted |= trained.stopped;
    bar.finish_and_clear();
    let paused = Paused { evaluate: trained.inspect_seconds, output: trained.checkpoint_seconds };
    let train_s = t_train.elapsed().as_secs_f64() - paused.evaluate - paused.output;
    Ok((train_s, paused))
}

/// Renders `opts.flythrough_frames` views along the camera trajectory into `dir`.
fn flythrough(
    session: &mut RunSession,
    nav: &Navigation,
    ingest: &Ingest,
    dir: &Path,
    (first_stamp, last_stamp): (u64, u64),
    opts: &RunOptions,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mount = ingest.mount().context("camera mount")?;
    let n = opts.flythrough_frames;
    let bar = crate::progress::bar(opts.progress, n as u64, "flythrough");
    let small = session.observer().intrinsics.scaled(opts.flythrough_scale);
    for i in 0..n {
        if opts.interrupt.load(Ordering::Relaxed) {
            break;
        }
        let t = first_stamp + ((last_stamp - first_stamp) as f64 * i as f64 / (n.max(2) - 1) as f64) as u64;
        let Ok(base) = nav.poses.at(t) else { continue };
        let odometry = base * mount;
        let (model, _, _) = session.flushed_parts()?;
        let trainer = model.view_trainer(&odometry)?.trainer;
        let pose = trainer.corrected_pose(&odometry, Some(t));
        let r = trainer.render(&pose, &small)?;
        let rgb = r.to_rgb8();
        let observer = session.observer_mut();
        let view = RenderView { width: r.width, height: r.height, rgb: &rgb, depth: &r.depth };
        observer.recorder.flythrough(&observer.world, i, &pose, &small, &view);
        crate::nerf::write_rgb_png(&dir.join(format!("frame_{i:04}.png")), r.width, r.height, rgb)?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(())
}

/// The recording (`recording.rrd` and/or a viewer, or nothing), with the world frame and the
/// odometry trajectory in it.
fn open_recorder(opts: &RunOptions, out: &Path, nav: &Navigation) -> anyhow::Result<Recorder> {
    let mut recorder = if opts.record || opts.rerun_connect.is_some() {
        Recorder::create(opts.record.then(|| out.join("recording.rrd")).as_deref(), opts.rerun_connect.as_deref())?
    } else {
        Recorder::disabled()
    };
    let trajectory: Vec<[f32; 3]> =
        nav.poses.iter().map(|(_, p)| p.translation.vector).map(|v| [v.x as f32, v.y as f32, v.z as f32]).collect();
    recorder.world(&nav.world_frame, &trajectory);
    Ok(recorder)
}

/// The model's part of the report: steps, speed, keyframes, occupancy, the water (and the true
/// one of a synthetic dive).
fn report_model(report: &mut RunReport, session: &RunSession, bag_path: &Path) {
    let clock = session.clock();
    let trainer = session.trainer();
    let c = trainer.counters();
    report.keyframes.in_model = trainer.keyframes().len();
    report.keyframes.evicted = c.evicted_keyframes;
    report.nerf.steps = session.model().steps(clock.steps);
    report.nerf.train_seconds = clock.seconds;
    report.nerf.samples_per_second = clock.samples_per_second();
    report.nerf.skipped_steps = c.skipped_steps;
    report.nerf.dropped_rays = c.dropped_rays;
    report.nerf.occupied_cells = trainer.occupancy().occupied_count();
    report.nerf.cells = trainer.occupancy().cell_count();
    report.nerf.water = trainer.water();
    report.nerf.water_feedback = session.observer().feedback.log().to_vec();
    report.nerf.progress = session.observer().progress.clone();
    report.nerf.progress.push(session.observer().progress_point(clock));
    report.nerf.true_water = true_water(&crate::synth::truth_dir_for(bag_path).join("dive.json"));
    report.nerf.poses = pose_report(trainer, bag_path);
    report.nerf.tiles = session.model().tiles().map(|t| report::TilesReport {
        tiles: t.tiles().len(),
        in_memory: t.active_count(),
        most_in_memory: t.traffic().most_in_memory,
        current: [t.current().x, t.current().y],
        tile_m: t.config().tile_m,
        folder: t.dir().display().to_string(),
        loads: t.traffic().loads,
        freezes: t.traffic().freezes,
    });
}

/// The keyframes' corrections and, on a synthetic dive, their trajectory errors before and
/// after refinement.
fn pose_report(trainer: &Trainer, bag_path: &Path) -> report::PoseReport {
    let mut r = report::PoseReport {
        refined: trainer.config().poses.enabled,
        corrections: trainer.correction_sizes(),
        counters: trainer.counters().poses,
        ..Default::default()
    };
    let Some(truth) = crate::synth::true_camera_poses(bag_path) else { return r };
    let (mut odometry, mut refined, mut exact) = (Vec::new(), Vec::new(), Vec::new());
    let mut keyframes: Vec<_> = trainer.keyframes().iter().collect();
    keyframes.sort_by_key(|k| (k.stamp_ns, k.id));
    for kf in keyframes {
        let Some(t) = kf.stamp_ns.and_then(|s| truth.get(&s)) else { continue };
        odometry.push(kf.pose);
        refined.push(kf.corrected_pose());
        exact.push(*t);
    }
    r.odometry_error = uw_session::trajectory::trajectory_error(&odometry, &exact);
    r.refined_error = uw_session::trajectory::trajectory_error(&refined, &exact);
    r
}
