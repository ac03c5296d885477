//! nerf_node: trains the NeRF on the keyframes as they arrive and renders it.
//!
//! Subscribes `keyframes` (uw_msgs/Keyframe, reliable) and `nerf/render_request`
//! (geometry_msgs/PoseStamped: the camera_optical_frame pose in the keyframes' world frame, x right,
//! y down, z forward; rendered with the latest keyframe's intrinsics times `request_scale`).
//! Publishes `nerf/render` (sensor_msgs/Image rgb8; through the water or water-free,
//! `render_water`), `nerf/restored` (the latest keyframe with the water taken out, when
//! `publish_restored`: through a water fitted to the keyframes, refitted in pieces between
//! training steps, or the NeRF's own, `restore_water`; beside it `nerf/restored_confidence`, mono8,
//! how much of each pixel is the restoration) and `nerf/depth` (sensor_msgs/Image 32FC1,
//! metres along the optical axis, +inf where nothing was hit within `far_m` (REP-118), NaN where
//! invalid), `nerf/camera_info` (each render's camera) and, with each periodic render,
//! `nerf/points` (sensor_msgs/PointCloud2: the surface it shows, in the model's frame),
//! sensor-data QoS: the
//! latest keyframe's view at `render_rate_hz`, with the keyframe image's header (stamp, camera
//! frame), and the view of every request, with the request's header. Periodic renders take at
//! most a fifth of the training thread's time (a render that took d seconds delays the next by
//! at least 4·d). Publishes `nerf/status` (uw_msgs/TrainingStatus, reliable).
//!
//! A worker thread owns the session (`uw_session::Session`: training, periodic renders,
//! restored frames, status, checkpoints) and runs it continuously once the first keyframe is
//! in; DDS input and output stay on the main thread. The model is checkpointed atomically every
//! `checkpoint_interval_s` and at shutdown (SIGINT/SIGTERM), and resumed from the checkpoint at
//! start. Parameters: launch_scripts/params/nerf.yaml.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use nalgebra::Isometry3;
use uw_msgs::geometry::pose_to_isometry;
use uw_msgs::geometry::{isometry_to_pose, isometry_to_transform};
use uw_msgs::image_conv::{image_to_rgb8, mono8_to_image, rgb8_to_image};
use uw_msgs::{
    CameraInfo, Header, Image, Keyframe, Path as NavPath, PointCloud2, PoseStamped, TFMessage, Time, TrainingStatus,
    TransformStamped,
};
use uw_nerf::{Intrinsics, Rendered, Trainer};
use uw_record::RenderView;
use uw_ros::{
    ClockHandle, Diagnostics, DiagnosticsPublisher, Health, NodeClock, ParamServer, ParamSpec, Problems, Qos, Range,
    RosNode, Shutdown, drain,
};
use uw_session::params::{NerfNodeParams, NodeSettings};
use uw_session::{Event, Observer, ObserverError, PosedImage, Session};
use uw_water::restore::Restored;

/// The documented defaults (`--help`, and the parameters' descriptions).
const PARAMS_DOC: &str = include_str!("../../../../launch_scripts/params/nerf.yaml");

/// What changes while the node runs: renders, restored frames, the water refits, status and
/// checkpoint rates, requests. The model, the backend, files, frames and queues are read at start.
const LIVE: ParamSpec = ParamSpec {
    live: &[
        "render_rate_hz",
        "render_scale",
        "render_water",
        "publish_restored",
        "restore_water",
        "restore_exposure",
        "restore_denoise",
        "restore_max_gain",
        "water_refit_interval_s",
        "water_fit_max_keyframes",
        "water_fit_min_depth_agreement",
        "request_scale",
        "max_pending_requests",
        "status_rate_hz",
        "checkpoint_interval_s",
    ],
    ranges: &[
        ("render_rate_hz", Range::Double(0.0, 100.0)),
        ("restore_denoise", Range::Double(0.0, 20.0)),
        ("restore_max_gain", Range::Double(1.0, 1000.0)),
        ("water_fit_max_keyframes", Range::Integer(4, uw_water::fit::MAX_VIEWS as i64)),
        ("water_fit_min_depth_agreement", Range::Double(0.0, 1.0)),
        ("max_pending_requests", Range::Integer(1, 64)),
    ],
};

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// A keyframe decoded and checked on the main thread, ready for the session; its tag is the
/// keyframe image's header (stamp, camera frame), which periodic renders of its view carry.
type Incoming = PosedImage<Header>;

/// What to render.
struct RenderJob {
    header: Header,
    pose: Isometry3<f64>,
    /// Fraction of the latest keyframe's resolution.
    scale: f64,
}

/// What the worker hands back to be published.
enum Output {
    Render {
        header: Header,
        rendered: Rendered,
        /// A periodic render (its surface also goes to `nerf/points`).
        periodic: bool,
    },
    Restored {
        header: Header,
        restored: Restored,
    },
    Status(TrainingStatus),
    /// Pose refinement's correction (`map → odom`) and the refined keyframe path.
    Poses {
        tf: TFMessage,
        path: NavPath,
    },
    Problem(&'static str, String),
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

/// Decodes and checks a keyframe message. An unusable pose covariance is noted and the keyframe
/// kept without it (its pose prior takes the default σ).
fn incoming(kf: Keyframe, world_frame: &str, name: &str, problems: &mut Problems) -> Result<Incoming, String> {
    in_world(&kf.header, world_frame)?;
    let image = image_to_rgb8(&kf.image).map_err(|e| e.to_string())?;
    let ci = &kf.camera_info;
    if (ci.width, ci.height) != (image.width(), image.height()) {
        return Err(format!(
            "camera_info is {}x{} but the image is {}x{}",
            ci.width,
            ci.height,
            image.width(),
            image.height()
        ));
    }
    let intrinsics = Intrinsics::from_camera_info(ci).map_err(|e| e.to_string())?;
    let pose = pose_to_isometry(&kf.camera_pose).map_err(|e| format!("camera_pose: {e}"))?;
    uw_nerf::camera::validate_pose(&pose).map_err(|e| e.to_string())?;
    let pose_variance =
        uw_msgs::geometry::PoseVariance::from_covariance(&kf.camera_pose_covariance).unwrap_or_else(|e| {
            problems.note(name, "keyframe pose covariance unusable (the default prior is used)", e);
            None
        });
    let tag = Header { stamp: kf.image.header.stamp, frame_id: kf.image.header.frame_id };
    Ok(PosedImage {
        index: kf.index as usize,
        stamp_ns: tag.stamp.as_nanos(),
        pose,
        pose_variance,
        intrinsics,
        sharpness: kf.sharpness,
        image,
        tag,
    })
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

/// The session's observer on the training thread: renders, restored frames, status and problems
/// go to the main thread to be published; training scalars and renders to the rerun recording.
struct Outbox {
    out: Sender<Output>,
    recorder: uw_record::Recorder,
    started: Instant,
    /// With pose refinement: when the next `/tf` and `nerf/path` are due, and how often.
    poses: Option<PoseSchedule>,
    /// The node's clock, for the status stamps.
    clock: ClockHandle,
}

/// When pose refinement's outputs are published, in which frames.
struct PoseSchedule {
    every: Duration,
    next: Instant,
    map_frame: String,
    world_frame: String,
}

impl PoseSchedule {
    /// `map → odom` at the newest keyframe's stamp, and the corrected keyframe path in `map`.
    fn messages(&self, trainer: &Trainer) -> Option<(TFMessage, NavPath)> {
        let (stamp, map_from_odom) = trainer.map_from_odom()?;
        let header = Header { stamp: Time::from_nanos(stamp), frame_id: self.map_frame.clone() };
        let tf = TFMessage {
            transforms: vec![TransformStamped {
                header: header.clone(),
                child_frame_id: self.world_frame.clone(),
                transform: isometry_to_transform(&map_from_odom),
            }],
        };
        let mut keyframes: Vec<_> = trainer.keyframes().iter().collect();
        keyframes.sort_by_key(|k| (k.stamp_ns, k.id));
        let poses = keyframes
            .iter()
            .map(|k| PoseStamped {
                header: Header { stamp: Time::from_nanos(k.stamp_ns.unwrap_or(0)), frame_id: self.map_frame.clone() },
                pose: isometry_to_pose(&k.corrected_pose()),
            })
            .collect();
        Some((tf, NavPath { header, poses }))
    }
}

impl Observer<Header> for Outbox {
    fn observe(&mut self, event: &Event<'_, Header>) -> Result<(), ObserverError> {
        // a closed channel means the main thread is going: nothing left to publish to
        let _ = match event {
            Event::Render { tag, rendered, step, periodic } => {
                let secs = self.started.elapsed().as_secs_f64();
                if self.recorder.enabled() {
                    let rgb = rendered.to_rgb8();
                    let view = RenderView {
                        width: rendered.width,
                        height: rendered.height,
                        rgb: &rgb,
                        depth: &rendered.depth,
                    };
                    self.recorder.render("nerf/render", *step, secs, &view, None);
                }
                self.out.send(Output::Render {
                    header: (*tag).clone(),
                    rendered: (*rendered).clone(),
                    periodic: *periodic,
                })
            }
            Event::Restored { tag, restored } => {
                self.out.send(Output::Restored { header: (*tag).clone(), restored: (*restored).clone() })
            }
            Event::Status(s) => {
                self.recorder.training(s.step, s.seconds, s.loss, s.samples_per_ray);
                self.out.send(Output::Status(TrainingStatus {
                    header: Header { stamp: self.clock.now(), frame_id: String::new() },
                    iterations: s.step,
                    loss: s.loss,
                    psnr: s.psnr_db,
                    keyframes: s.keyframes as u32,
                    samples_per_second: s.samples_per_second as f32,
                    backend: s.backend.clone(),
                }))
            }
            Event::Problem { kind, detail } => self.out.send(Output::Problem(kind, detail.clone())),
            Event::Keyframe { .. } | Event::Step { .. } | Event::Checkpoint { .. } => Ok(()),
        };
        Ok(())
    }

    fn wants_model(&self, _clock: uw_session::TrainClock) -> bool {
        self.poses.as_ref().is_some_and(|p| Instant::now() >= p.next)
    }

    fn inspect(&mut self, model: &mut uw_session::Model, _clock: uw_session::TrainClock) -> Result<(), ObserverError> {
        if let Some(p) = &mut self.poses {
            p.next = Instant::now() + p.every;
            if let Some((tf, path)) = p.messages(model.trainer()) {
                let _ = self.out.send(Output::Poses { tf, path });
            }
        }
        Ok(())
    }

    fn finish(&mut self) -> Result<(), ObserverError> {
        let recorder = std::mem::replace(&mut self.recorder, uw_record::Recorder::disabled());
        if let Err(e) = recorder.finish() {
            let _ = self.out.send(Output::Problem("rerun recording failed", format!("{e:#}")));
        }
        Ok(())
    }
}

/// The training thread: hands keyframes and render jobs to the session between its rounds.
struct Worker {
    session: Session<Header, Outbox>,
    keyframes: Receiver<Incoming>,
    /// Session configurations set through the parameter services.
    configs: Receiver<uw_session::SessionConfig>,
    requests: Arc<Mutex<VecDeque<RenderJob>>>,
    stop: Arc<AtomicBool>,
}

impl Worker {
    fn run(mut self) -> Result<(), uw_session::SessionError> {
        while !self.stop.load(Ordering::SeqCst) {
            while let Ok(config) = self.configs.try_recv() {
                if let Err(e) = self.session.reconfigure(config) {
                    self.session.report("parameters not applied", e.to_string())?;
                }
            }
            self.take_keyframes()?;
            let job = self.requests.lock().ok().and_then(|mut q| q.pop_front());
            if let Some(job) = job {
                self.session.render_request(&job.pose, job.scale, &job.header)?;
            }
            if !self.session.tick(Instant::now())?.trained {
                std::thread::sleep(Duration::from_millis(10));
            }
        }
        // keyframes received before the stop go into the final checkpoint
        self.take_keyframes()?;
        self.session.finish().map(drop)
    }

    /// Hands the keyframes waiting in the queue to the session.
    fn take_keyframes(&mut self) -> Result<(), uw_session::SessionError> {
        while let Ok(kf) = self.keyframes.try_recv() {
            if let Err(e) = self.session.add_keyframe(kf, 0.0) {
                self.session.report("keyframe rejected by the trainer", e.to_string())?;
            }
        }
        Ok(())
    }
}

/// `nerf/depth`: REP-118 metres (+∞ where no surface is within `far_m`, NaN where invalid).
fn depth_image(r: &Rendered, far_m: f32, header: Header) -> Image {
    let data = r.depth_rep118(far_m).iter().flat_map(|d| d.to_le_bytes()).collect();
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

/// nerf_node's publishers.
struct Publishers {
    render: uw_ros::Publisher<Image>,
    depth: uw_ros::Publisher<Image>,
    camera_info: uw_ros::Publisher<CameraInfo>,
    points: uw_ros::Publisher<PointCloud2>,
    /// The frame of the model's coordinates: `map_frame` with pose refinement, else `world_frame`.
    model_frame: String,
    /// The model's visibility range: depth beyond it is no surface (+∞ on `nerf/depth`).
    far_m: f32,
    restored: uw_ros::Publisher<Image>,
    /// How much of each restored pixel is the restoration (mono8, 255 fully restored, 0 the
    /// observed keyframe), with the restored frame's header.
    restored_confidence: uw_ros::Publisher<Image>,
    status: uw_ros::Publisher<TrainingStatus>,
    /// With pose refinement: `/tf` (`map → odom`) and `nerf/path`.
    poses: Option<(uw_ros::Publisher<TFMessage>, uw_ros::Publisher<NavPath>)>,
}

impl Publishers {
    fn new(node: &mut RosNode, refining: bool, settings: &NodeSettings, far_m: f32) -> anyhow::Result<Self> {
        Ok(Publishers {
            render: node.publisher("nerf/render", Qos::SensorData)?,
            depth: node.publisher("nerf/depth", Qos::SensorData)?,
            camera_info: node.publisher("nerf/camera_info", Qos::SensorData)?,
            points: node.publisher("nerf/points", Qos::SensorData)?,
            model_frame: if refining { settings.map_frame.clone() } else { settings.world_frame.clone() },
            far_m,
            restored: node.publisher("nerf/restored", Qos::SensorData)?,
            restored_confidence: node.publisher("nerf/restored_confidence", Qos::SensorData)?,
            status: node.publisher("nerf/status", Qos::Reliable)?,
            poses: match refining {
                true => Some((node.publisher("/tf", Qos::Reliable)?, node.publisher("nerf/path", Qos::Reliable)?)),
                false => None,
            },
        })
    }

    /// Publishes what the worker handed back; failures are noted, never fatal.
    fn publish(
        &self,
        out: Output,
        name: &str,
        diag: &mut Diagnostics,
        problems: &mut Problems,
        training: &mut Training,
    ) {
        match out {
            Output::Render { header, rendered, periodic } => {
                let Some(rgb) = image::RgbImage::from_raw(rendered.width, rendered.height, rendered.to_rgb8()) else {
                    return;
                };
                let c = &rendered.camera;
                let info = CameraInfo::pinhole(header.clone(), c.width, c.height, c.fx, c.fy, c.cx, c.cy);
                let sent = [
                    self.render.publish(rgb8_to_image(&rgb, header.clone())).map_err(|e| format!("{e:?}")),
                    self.depth
                        .publish(depth_image(&rendered, self.far_m, header.clone()))
                        .map_err(|e| format!("{e:?}")),
                    self.camera_info.publish(info).map_err(|e| format!("{e:?}")),
                ];
                match sent.into_iter().find_map(Result::err) {
                    None => diag.frames_out += 1,
                    Some(e) => problems.note(name, "render publish failed", e),
                }
                if periodic {
                    let points = rendered.surface_points(self.far_m);
                    let cloud_header = Header { stamp: header.stamp, frame_id: self.model_frame.clone() };
                    if let Err(e) = self.points.publish(PointCloud2::xyz_rgb(cloud_header, &points)) {
                        problems.note(name, "nerf/points publish failed", format!("{e:?}"));
                    }
                }
            }
            Output::Restored { header, restored } => {
                let (width, height) = (restored.width, restored.height);
                let Some(rgb) = image::RgbImage::from_raw(width, height, restored.rgb) else {
                    return;
                };
                if let Err(e) = self.restored.publish(rgb8_to_image(&rgb, header.clone())) {
                    problems.note(name, "restored publish failed", format!("{e:?}"));
                }
                if restored.confidence.len() == width as usize * height as usize {
                    let confidence = mono8_to_image(width, height, restored.confidence, header);
                    if let Err(e) = self.restored_confidence.publish(confidence) {
                        problems.note(name, "restored confidence publish failed", format!("{e:?}"));
                    }
                }
            }
            Output::Status(s) => {
                training.latest = Some((s.iterations, s.keyframes, Instant::now()));
                if let Err(e) = self.status.publish(s) {
                    problems.note(name, "status publish failed", format!("{e:?}"));
                }
            }
            Output::Poses { tf, path } => {
                if let Some((tf_pub, path_pub)) = &self.poses {
                    if let Err(e) = tf_pub.publish(tf) {
                        problems.note(name, "map → odom publish failed", format!("{e:?}"));
                    }
                    if let Err(e) = path_pub.publish(path) {
                        problems.note(name, "nerf/path publish failed", format!("{e:?}"));
                    }
                }
            }
            Output::Problem(kind, detail) => problems.note(name, kind, detail),
        }
    }
}

/// What `/diagnostics` says of training: the newest status, and the one of the last report.
#[derive(Default)]
struct Training {
    /// Steps, keyframes, and when the status came.
    latest: Option<(u64, u32, Instant)>,
    reported: Option<(u64, u32, Instant)>,
}

impl Training {
    /// Training's values for the node's status; starts the next period.
    fn health(&mut self, health: &mut Health, render_queue: usize) {
        health.value("render_queue", render_queue);
        if let Some((steps, keyframes, at)) = self.latest {
            health.value("training_steps", steps).value("keyframes", keyframes);
            if let Some((before, _, then)) = self.reported {
                let secs = at.duration_since(then).as_secs_f64();
                if secs > 0.0 {
                    health.value("training_steps_per_s", format!("{:.1}", steps.saturating_sub(before) as f64 / secs));
                }
            }
        }
        self.reported = self.latest;
    }
}

fn main() -> anyhow::Result<()> {
    let Some(start) = uw_ros::start_node::<NerfNodeParams>("nerf_node", PARAMS_DOC)? else {
        return Ok(());
    };
    let (name, params, recorder) = (start.name, start.params, start.recorder);
    params.validate().map_err(|e| anyhow::anyhow!("parameters of {name}: {e}"))?;
    let shutdown = Shutdown::install()?;
    let trainer = open_trainer(&params, &name)?;
    let backend = trainer.backend_description();
    log::info!("{name}: backend {backend}");
    let mut node = RosNode::new(&start.args, "nerf_node")?;
    let mut clock = NodeClock::new(&mut node, start.use_sim_time)?;
    let check = |p: &NerfNodeParams| p.validate();
    let mut param_server = ParamServer::new(&mut node, params.clone(), PARAMS_DOC, LIVE, start.runtime_params, check)?;
    let keyframes = node.subscribe::<Keyframe>("keyframes", Qos::Reliable)?;
    let requests_sub = node.subscribe::<PoseStamped>("nerf/render_request", Qos::Reliable)?;
    let refining = trainer.config().poses.enabled && params.node.pose_rate_hz > 0.0;
    let far_m = trainer.config().march.far_m as f32;
    let publishers = Publishers::new(&mut node, refining, &params.node, far_m)?;

    let mut settings = params.node.clone();
    let (kf_tx, kf_rx): (SyncSender<Incoming>, _) = std::sync::mpsc::sync_channel(settings.keyframe_queue);
    let (out_tx, out_rx) = std::sync::mpsc::channel();
    let requests = Arc::new(Mutex::new(VecDeque::new()));
    let stop = Arc::new(AtomicBool::new(false));
    let poses = refining.then(|| PoseSchedule {
        every: Duration::from_secs_f64(1.0 / settings.pose_rate_hz),
        next: Instant::now(),
        map_frame: settings.map_frame.clone(),
        world_frame: settings.world_frame.clone(),
    });
    let outbox = Outbox { out: out_tx, recorder, started: Instant::now(), poses, clock: clock.handle() };
    let mut session = Session::new(trainer, settings.session_config(), outbox)?;
    // after a resume, renders work before the next keyframe: from the newest one in the model
    session.adopt_newest_keyframe(Header { stamp: Time::default(), frame_id: "camera_optical_frame".into() });
    let (config_tx, config_rx) = std::sync::mpsc::channel();
    let worker =
        Worker { session, keyframes: kf_rx, configs: config_rx, requests: requests.clone(), stop: stop.clone() };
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
    let mut status = DiagnosticsPublisher::new(&mut node, start.diagnostics_period, &backend)?;
    let mut training = Training::default();
    let mut worker_alive = true;
    while !shutdown.requested() && worker_alive {
        if let Some(new) = param_server.poll() {
            settings = new.node;
            // checked by the server; the worker reports it should the session refuse it
            let _ = config_tx.send(settings.session_config());
        }
        // nothing here depends on the ROS time but the stamps (poll logs a jump back)
        let _ = clock.poll(&name);
        let mut busy = drain(&keyframes, |m| {
            diag.frames_in += 1;
            let checked = m
                .map_err(|e| format!("undecodable: {e}"))
                .and_then(|kf| incoming(kf, &settings.world_frame, &name, &mut problems));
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
                uw_nerf::camera::validate_pose(&pose).map_err(|e| e.to_string())?;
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
            publishers.publish(out, &name, &mut diag, &mut problems, &mut training);
        }
        if handle.is_finished() {
            worker_alive = false;
        }
        diag.maybe_report(&name, Duration::from_secs(10));
        let now = Instant::now();
        if status.due(now) {
            let mut health = Health::default();
            training.health(&mut health, requests.lock().map(|q| q.len()).unwrap_or(0));
            if let Err(e) = status.publish(&mut diag, &problems, health, clock.now(), now) {
                problems.note(&name, "/diagnostics publish failed", e);
            }
        }
        if !busy {
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    stop.store(true, Ordering::SeqCst);
    let worker_result = handle.join();
    while let Ok(out) = out_rx.try_recv() {
        match out {
            Output::Status(s) => {
                let _ = publishers.status.publish(s);
            }
            Output::Problem(kind, detail) => problems.note(&name, kind, detail),
            Output::Render { .. } | Output::Restored { .. } | Output::Poses { .. } => {}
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
    let worker_result = match worker_result {
        Ok(result) => result.with_context(|| format!("{name}: the training thread stopped")),
        Err(_) => Err(anyhow::anyhow!("{name}: the training thread panicked")),
    };
    if let Err(e) = &worker_result {
        // the last word on /diagnostics before the node exits
        let mut health = Health::default();
        health.error(format!("{e:#}"));
        let _ = status.publish(&mut diag, &problems, health, clock.now(), Instant::now());
    }
    worker_result
}
