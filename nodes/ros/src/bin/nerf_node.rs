//! nerf_node: trains the NeRF on the keyframes as they arrive and renders it.
//!
//! Subscribes `keyframes` (uw_msgs/Keyframe, reliable) and `nerf/render_request`
//! (geometry_msgs/PoseStamped: the camera_optical_frame pose in the keyframes' world frame, x right,
//! y down, z forward; rendered with the latest keyframe's intrinsics times `request_scale`).
//! Publishes `nerf/render` (sensor_msgs/Image rgb8; through the water or water-free,
//! `render_water`), `nerf/restored` (the latest keyframe with the water taken out, when
//! `publish_restored`: through a water fitted to the keyframes, refitted in pieces between
//! training steps, or the NeRF's own, `restore_water`) and `nerf/depth` (sensor_msgs/Image 32FC1,
//! metres along the optical axis, the far plane where nothing was hit), sensor-data QoS: the
//! latest keyframe's view at `render_rate_hz`, with the keyframe image's header (stamp, camera
//! frame), and the view of every request, with the request's header. Periodic renders take at
//! most a fifth of the training thread's time (a render that took d seconds delays the next by
//! at least 4·d). Publishes `nerf/status` (uw_msgs/TrainingStatus, reliable).
//!
//! Training runs on a worker thread, continuously once the first keyframe is in; DDS input and
//! output stay on the main thread. The model is checkpointed atomically every
//! `checkpoint_interval_s` and at shutdown (SIGINT/SIGTERM), and resumed from the checkpoint at
//! start. Parameters: launch_scripts/params/nerf.yaml.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};

use anyhow::Context;
use nalgebra::Isometry3;
use uw_msgs::geometry::pose_to_isometry;
use uw_msgs::image_conv::{image_to_rgb8, rgb8_to_image};
use uw_msgs::{Header, Image, Keyframe, PoseStamped, Time, TrainingStatus};
use uw_nerf::keyframe_water::{KeyframeWater, WaterWork};
use uw_nerf::params::{NerfNodeParams, NodeSettings};
use uw_nerf::restore::{RestoreWater, Restored, WaterSource};
use uw_nerf::water_fit::{DepthImage, FitView};
use uw_nerf::{Intrinsics, KeyframeImage, MediumView, Rendered, Trainer};
use uw_ros::{Diagnostics, Problems, Qos, RosNode, Shutdown, drain};

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// A keyframe decoded and checked on the main thread, ready for the trainer.
struct Incoming {
    rgb: Vec<u8>,
    intrinsics: Intrinsics,
    pose: Isometry3<f64>,
    /// The keyframe image's header (stamp, camera frame): periodic renders of its view carry it.
    header: Header,
}

/// What to render.
struct RenderJob {
    header: Header,
    pose: Isometry3<f64>,
    /// Fraction of the latest keyframe's resolution.
    scale: f64,
}

/// What the worker hands back to be published.
enum Output {
    Render { header: Header, rendered: Rendered },
    Restored { header: Header, restored: Restored },
    Status(TrainingStatus),
    Problem(&'static str, String),
}

fn now() -> Time {
    let ns = SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0);
    Time::from_nanos(ns)
}

/// The trainer from the checkpoint (when `resume` and it exists) or a new one. An unreadable
/// checkpoint is moved aside, never overwritten.
fn open_trainer(params: &NerfNodeParams, name: &str) -> anyhow::Result<Trainer> {
    let node = &params.node;
    if node.checkpoint_path.is_empty() {
        return Ok(Trainer::on(params.nerf.clone(), node.backend)?);
    }
    let path = Path::new(&node.checkpoint_path);
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating the checkpoint folder {}", dir.display()))?;
    }
    if node.resume && path.exists() {
        match Trainer::load_on(path, node.backend) {
            Ok(t) => {
                log::info!(
                    "{name}: resumed from {} at step {} with {} keyframes",
                    path.display(),
                    t.step_count(),
                    t.keyframes().len()
                );
                if t.config() != &params.nerf {
                    log::warn!(
                        "{name}: the checkpoint's model parameters differ from the node's: the checkpoint's are used"
                    );
                }
                return Ok(t);
            }
            // the backend failed, not the file: keep it
            Err(e @ uw_nerf::NerfError::Backend(_)) => return Err(e.into()),
            Err(e) => {
                let aside = PathBuf::from(format!("{}.unreadable", path.display()));
                log::error!("{name}: {e}; moving it to {} and starting afresh", aside.display());
                std::fs::rename(path, &aside).with_context(|| format!("moving {} aside", path.display()))?;
            }
        }
    }
    Ok(Trainer::on(params.nerf.clone(), node.backend)?)
}

/// Decodes and checks a keyframe message.
fn incoming(kf: Keyframe, world_frame: &str) -> Result<Incoming, String> {
    in_world(&kf.header, world_frame)?;
    let rgb = image_to_rgb8(&kf.image).map_err(|e| e.to_string())?;
    let ci = &kf.camera_info;
    if (ci.width, ci.height) != (rgb.width(), rgb.height()) {
        return Err(format!(
            "camera_info is {}x{} but the image is {}x{}",
            ci.width,
            ci.height,
            rgb.width(),
            rgb.height()
        ));
    }
    let intrinsics = Intrinsics::from_matrix(ci.width, ci.height, &ci.k);
    intrinsics.validate()?;
    let pose = pose_to_isometry(&kf.camera_pose).map_err(|e| format!("camera_pose: {e}"))?;
    uw_nerf::camera::validate_pose(&pose)?;
    let header = Header { stamp: kf.image.header.stamp, frame_id: kf.image.header.frame_id };
    Ok(Incoming { rgb: rgb.into_raw(), intrinsics, pose, header })
}

/// Checks that a pose is in the model's frame (an empty frame_id counts as it).
fn in_world(header: &Header, world_frame: &str) -> Result<(), String> {
    let frame = &header.frame_id;
    if frame.is_empty() || frame == world_frame {
        Ok(())
    } else {
        Err(format!("pose in frame {frame:?}, the model lives in {world_frame:?}"))
    }
}

/// The training thread: takes keyframes and render jobs between steps, trains, checkpoints.
struct Worker {
    trainer: Trainer,
    settings: NodeSettings,
    keyframes: Receiver<Incoming>,
    requests: Arc<Mutex<VecDeque<RenderJob>>>,
    out: std::sync::mpsc::Sender<Output>,
    stop: Arc<AtomicBool>,
    /// The latest keyframe: intrinsics, pose, header.
    latest: Option<(Intrinsics, Isometry3<f64>, Header)>,
    /// The latest keyframe's pixels (kept when restored frames are published).
    latest_rgb: Vec<u8>,
    /// The latest keyframe's id in the trainer.
    latest_id: Option<u64>,
    /// The water fitted to the keyframes (restored frames through a fitted water).
    water: Option<KeyframeWater>,
    /// The rerun sink: training scalars and renders.
    recorder: uw_record::Recorder,
    started: Instant,
    /// The backend failed (GPU device lost): training stops, the last checkpoint stays.
    halted: bool,
}

impl Worker {
    fn run(mut self) {
        let s = self.settings.clone();
        let period = |hz: f64| (hz > 0.0).then(|| Duration::from_secs_f64(1.0 / hz));
        let (render_every, status_every) = (period(s.render_rate_hz), period(s.status_rate_hz));
        let checkpoint_every =
            (s.checkpoint_interval_s > 0.0).then(|| Duration::from_secs_f64(s.checkpoint_interval_s));
        let start = Instant::now();
        let (mut next_render, mut last_status, mut last_checkpoint) = (start, start, start);
        let mut samples = 0usize;
        let mut dirty = false;
        while !self.stop.load(Ordering::SeqCst) {
            while let Ok(kf) = self.keyframes.try_recv() {
                match self.trainer.add_keyframe(KeyframeImage::Rgb8(&kf.rgb), kf.intrinsics, kf.pose) {
                    Ok(id) => {
                        self.latest = Some((kf.intrinsics, kf.pose, kf.header));
                        self.latest_id = Some(id);
                        if self.settings.publish_restored {
                            self.latest_rgb = kf.rgb;
                        }
                    }
                    Err(e) => self.problem("keyframe rejected by the trainer", e.to_string()),
                }
            }
            let job = self.requests.lock().ok().and_then(|mut q| q.pop_front());
            if let Some(job) = job {
                let _ = self.render(job);
            }
            let now = Instant::now();
            if let (Some(every), Some((_, pose, header))) = (render_every, &self.latest)
                && now >= next_render
            {
                let job = RenderJob { header: header.clone(), pose: *pose, scale: s.render_scale };
                // the restored keyframe takes its depth from this render (same pose and scale)
                if let Some(depth) = self.render(job)
                    && s.publish_restored
                {
                    self.restore_latest(&depth);
                }
                // periodic renders take at most a fifth of the worker's time, whatever the rate
                let took = now.elapsed();
                next_render = Instant::now() + every.max(took * 4);
            }
            if !self.halted {
                self.advance_water(now);
            }
            if self.trainer.keyframes().is_empty() || self.halted {
                std::thread::sleep(Duration::from_millis(10));
            } else {
                match self.trainer.step() {
                    Ok(st) => {
                        samples += st.samples;
                        dirty = true;
                    }
                    Err(e @ uw_nerf::NerfError::Backend(_)) => {
                        self.halted = true;
                        dirty = false;
                        self.problem("training stopped: the backend failed (the last checkpoint stays)", e.to_string());
                    }
                    Err(e) => self.problem("training step failed", e.to_string()),
                }
            }
            if let Some(every) = status_every
                && now.duration_since(last_status) >= every
            {
                let rate = samples as f64 / now.duration_since(last_status).as_secs_f64().max(1e-9);
                self.status(rate);
                samples = 0;
                last_status = now;
            }
            if let Some(every) = checkpoint_every
                && dirty
                && now.duration_since(last_checkpoint) >= every
            {
                self.checkpoint();
                dirty = false;
                last_checkpoint = Instant::now();
            }
        }
        if dirty || !Path::new(&s.checkpoint_path).exists() {
            self.checkpoint();
        }
        self.status(0.0);
        let recorder = std::mem::replace(&mut self.recorder, uw_record::Recorder::disabled());
        if let Err(e) = recorder.finish() {
            self.problem("rerun recording failed", format!("{e:#}"));
        }
    }

    fn problem(&self, kind: &'static str, detail: String) {
        let _ = self.out.send(Output::Problem(kind, detail));
    }

    /// Renders `job` and sends it; returns the render's surface depth (the same through the
    /// water or water-free).
    fn render(&mut self, job: RenderJob) -> Option<DepthImage> {
        let Some((intrinsics, _, _)) = self.latest else {
            self.problem("render request before the first keyframe", "nothing to render yet".into());
            return None;
        };
        let view = if self.settings.render_water { MediumView::WithWater } else { MediumView::WaterFree };
        match self.trainer.render_scaled(&job.pose, &intrinsics, job.scale, view) {
            Ok(rendered) => {
                let secs = self.started.elapsed().as_secs_f64();
                self.recorder.render("nerf/render", self.trainer.step_count(), secs, &rendered, None);
                let depth = rendered.depth_image();
                let _ = self.out.send(Output::Render { header: job.header, rendered });
                Some(depth)
            }
            Err(e) => {
                self.problem("render failed", e.to_string());
                None
            }
        }
    }

    /// One piece of the water refit's work, when due.
    fn advance_water(&mut self, now: Instant) {
        let Some(water) = &mut self.water else { return };
        let problem = match water.advance(&mut self.trainer, now) {
            Ok(WaterWork::Fitted) => {
                if let Some(fit) = water.fit() {
                    log::info!(
                        "water refitted to {} keyframes ({} surface points, {} observations, depth agreement \
                         {:.0}%): attenuation {:.3?} /m, backscatter {:.3?} /m, veiling light {:.3?}",
                        water.fitted_keyframes().len(),
                        fit.points.len(),
                        fit.observations,
                        100.0 * fit.depth_agreement,
                        fit.medium.attenuation,
                        fit.medium.backscatter,
                        fit.water
                    );
                }
                None
            }
            Ok(WaterWork::Failed(e)) => {
                let keeping = if water.fit().is_some() { "the last fit" } else { "the NeRF's own water" };
                log::warn!("water refit failed ({e}); restored frames keep {keeping}");
                None
            }
            Ok(WaterWork::Idle | WaterWork::Rendered) => None,
            Err(e) => Some(e.to_string()),
        };
        if let Some(e) = problem {
            self.problem("water refit failed", e);
        }
    }

    /// The latest keyframe with the water taken out, for `nerf/restored`, with the NeRF's
    /// `depth` at its pose: through the water fitted to the keyframes when there is a fit, else
    /// through the NeRF's own.
    fn restore_latest(&mut self, depth: &DepthImage) {
        let Some((intrinsics, pose, header)) = self.latest.clone() else { return };
        if self.latest_rgb.is_empty() {
            // resumed from a checkpoint: the newest keyframe's pixels are in the model
            match self.latest_id.and_then(|id| self.trainer.keyframes().iter().find(|k| k.id == id)) {
                Some(kf) => self.latest_rgb = kf.rgb.clone(),
                None => return,
            }
        }
        let options = self.settings.restore_options();
        let through = match self.water.as_ref().and_then(|w| w.fit().map(|fit| (w, fit))) {
            Some((water, fit)) => {
                let far = self.trainer.config().march.far_m as f32;
                let view = FitView { rgb: &self.latest_rgb, depth, pose };
                // too few fitted points in view: the fit's mean gain
                let gain = water.gain(self.latest_id, &view, &intrinsics, far).unwrap_or(1.0);
                RestoreWater::Fitted { fit, gain }
            }
            None => RestoreWater::Model,
        };
        let restored = self.trainer.restore_through(&self.latest_rgb, &pose, &intrinsics, depth, through, &options);
        match restored {
            Ok(restored) => {
                let _ = self.out.send(Output::Restored { header, restored });
            }
            Err(e) => self.problem("restore failed", e.to_string()),
        }
    }

    fn status(&mut self, samples_per_second: f64) {
        let last = self.trainer.last_step();
        let spr = if last.rays > 0 { last.samples as f64 / last.rays as f64 } else { 0.0 };
        let secs = self.started.elapsed().as_secs_f64();
        self.recorder.training(self.trainer.step_count(), secs, last.loss, spr);
        let psnr = if last.mse > 0.0 { -10.0 * last.mse.log10() } else { 0.0 };
        let _ = self.out.send(Output::Status(TrainingStatus {
            header: Header { stamp: now(), frame_id: String::new() },
            iterations: self.trainer.step_count(),
            loss: last.loss,
            psnr,
            keyframes: self.trainer.keyframes().len() as u32,
            samples_per_second: samples_per_second as f32,
            backend: self.trainer.backend_description(),
        }));
    }

    fn checkpoint(&self) {
        if self.settings.checkpoint_path.is_empty() || self.trainer.keyframes().is_empty() {
            return;
        }
        let t = Instant::now();
        match self.trainer.save(Path::new(&self.settings.checkpoint_path)) {
            Ok(()) => log::info!(
                "checkpoint at step {} saved to {} in {:.2} s",
                self.trainer.step_count(),
                self.settings.checkpoint_path,
                t.elapsed().as_secs_f64()
            ),
            Err(e) => self.problem("checkpoint failed", e.to_string()),
        }
    }
}

fn depth_image(r: &Rendered, header: Header) -> Image {
    let data = r.depth.iter().flat_map(|d| d.to_le_bytes()).collect();
    Image {
        header,
        height: r.height,
        width: r.width,
        encoding: "32FC1".into(),
        is_bigendian: 0,
        step: r.width * 4,
        data,
    }
}

fn main() -> anyhow::Result<()> {
    let Some(uw_ros::NodeStart { args, name, params, recorder }) =
        uw_ros::start_node::<NerfNodeParams>("nerf_node", include_str!("../../../../launch_scripts/params/nerf.yaml"))?
    else {
        return Ok(());
    };
    params.validate().map_err(|e| anyhow::anyhow!("parameters of {name}: {e}"))?;
    let shutdown = Shutdown::install()?;
    let trainer = open_trainer(&params, &name)?;
    log::info!("{name}: backend {}", trainer.backend_description());
    let mut node = RosNode::new(&args, "nerf_node")?;
    let keyframes = node.subscribe::<Keyframe>("keyframes", Qos::Reliable)?;
    let requests_sub = node.subscribe::<PoseStamped>("nerf/render_request", Qos::Reliable)?;
    let render_pub = node.publisher::<Image>("nerf/render", Qos::SensorData)?;
    let depth_pub = node.publisher::<Image>("nerf/depth", Qos::SensorData)?;
    let restored_pub = node.publisher::<Image>("nerf/restored", Qos::SensorData)?;
    let status_pub = node.publisher::<TrainingStatus>("nerf/status", Qos::Reliable)?;

    let settings = params.node.clone();
    // after a resume, renders work before the next keyframe: from the newest one in the model
    let latest = trainer.keyframes().iter().max_by_key(|k| k.id).map(|k| {
        let header = Header { stamp: Time::default(), frame_id: "camera_optical_frame".into() };
        (k.intrinsics, k.pose, header)
    });
    let trainer_latest_id = trainer.keyframes().iter().map(|k| k.id).max();
    let water = if settings.publish_restored && settings.restore_water == WaterSource::Fit {
        Some(KeyframeWater::new(settings.keyframe_water())?)
    } else {
        None
    };
    let (kf_tx, kf_rx): (SyncSender<Incoming>, _) = std::sync::mpsc::sync_channel(settings.keyframe_queue);
    let (out_tx, out_rx) = std::sync::mpsc::channel();
    let requests = Arc::new(Mutex::new(VecDeque::new()));
    let stop = Arc::new(AtomicBool::new(false));
    let worker = Worker {
        trainer,
        settings: settings.clone(),
        keyframes: kf_rx,
        requests: requests.clone(),
        out: out_tx,
        stop: stop.clone(),
        latest,
        latest_rgb: Vec::new(),
        latest_id: trainer_latest_id,
        water,
        recorder,
        started: Instant::now(),
        halted: false,
    };
    let handle = std::thread::Builder::new().name("nerf-trainer".into()).spawn(move || worker.run())?;
    log::info!(
        "{name}: {} + {} → {}, {}, {}",
        node.resolve("keyframes"),
        node.resolve("nerf/render_request"),
        node.resolve("nerf/render"),
        node.resolve("nerf/depth"),
        node.resolve("nerf/status")
    );

    let mut diag = Diagnostics::default();
    let mut problems = Problems::default();
    let mut worker_alive = true;
    while !shutdown.requested() && worker_alive {
        let mut busy = drain(&keyframes, |m| {
            diag.frames_in += 1;
            let checked = m.map_err(|e| format!("undecodable: {e}")).and_then(|kf| incoming(kf, &settings.world_frame));
            match checked {
                Ok(kf) => match kf_tx.try_send(kf) {
                    Ok(()) => {}
                    Err(TrySendError::Full(_)) => {
                        diag.dropped += 1;
                        problems.note(&name, "keyframe dropped", "the trainer's queue is full");
                    }
                    Err(TrySendError::Disconnected(_)) => worker_alive = false,
                },
                Err(e) => {
                    diag.rejected += 1;
                    problems.note(&name, "keyframe rejected", e);
                }
            }
        });
        busy |= drain(&requests_sub, |m| {
            let job = m.map_err(|e| format!("undecodable: {e}")).and_then(|req| {
                in_world(&req.header, &settings.world_frame)?;
                let pose = pose_to_isometry(&req.pose).map_err(|e| e.to_string())?;
                uw_nerf::camera::validate_pose(&pose)?;
                Ok(RenderJob { header: req.header, pose, scale: settings.request_scale })
            });
            match job {
                Ok(job) => {
                    if let Ok(mut q) = requests.lock() {
                        if q.len() >= settings.max_pending_requests {
                            q.pop_front();
                            diag.dropped += 1;
                            problems.note(&name, "render request dropped", "too many waiting");
                        }
                        q.push_back(job);
                    }
                }
                Err(e) => {
                    diag.rejected += 1;
                    problems.note(&name, "render request rejected", e);
                }
            }
        });
        while let Ok(out) = out_rx.try_recv() {
            busy = true;
            match out {
                Output::Render { header, rendered } => {
                    let Some(rgb) = image::RgbImage::from_raw(rendered.width, rendered.height, rendered.to_rgb8())
                    else {
                        continue;
                    };
                    let sent = render_pub.publish(rgb8_to_image(&rgb, header.clone()));
                    let sent_depth = depth_pub.publish(depth_image(&rendered, header));
                    match (sent, sent_depth) {
                        (Ok(()), Ok(())) => diag.frames_out += 1,
                        (Err(e), _) | (_, Err(e)) => problems.note(&name, "render publish failed", format!("{e:?}")),
                    }
                }
                Output::Restored { header, restored } => {
                    let Some(rgb) = image::RgbImage::from_raw(restored.width, restored.height, restored.rgb) else {
                        continue;
                    };
                    if let Err(e) = restored_pub.publish(rgb8_to_image(&rgb, header)) {
                        problems.note(&name, "restored publish failed", format!("{e:?}"));
                    }
                }
                Output::Status(s) => {
                    if let Err(e) = status_pub.publish(s) {
                        problems.note(&name, "status publish failed", format!("{e:?}"));
                    }
                }
                Output::Problem(kind, detail) => problems.note(&name, kind, detail),
            }
        }
        if handle.is_finished() {
            worker_alive = false;
        }
        diag.maybe_report(&name, Duration::from_secs(10));
        if !busy {
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    stop.store(true, Ordering::SeqCst);
    let worker_result = handle.join();
    while let Ok(out) = out_rx.try_recv() {
        match out {
            Output::Status(s) => {
                let _ = status_pub.publish(s);
            }
            Output::Problem(kind, detail) => problems.note(&name, kind, detail),
            Output::Render { .. } | Output::Restored { .. } => {}
        }
    }
    log::info!(
        "{name}: shutting down after {} keyframes in, {} renders out, {} rejected, {} dropped ({})",
        diag.frames_in,
        diag.frames_out,
        diag.rejected,
        diag.dropped,
        problems.summary()
    );
    anyhow::ensure!(worker_result.is_ok(), "{name}: the training thread panicked");
    Ok(())
}
