//! keyframe_node: selects keyframes from the enhanced camera stream.
//!
//! Subscribes `camera/enhanced` (Image), `camera/camera_info`, `odom` (nav_msgs/Odometry) and
//! `/tf_static` (transient local); publishes `keyframes` (uw_msgs/Keyframe, reliable) and
//! `keyframes/path` (nav_msgs/Path of the keyframe camera poses, for visualization).
//! Images wait in a bounded queue until odometry covers their stamp and camera_info and the
//! camera mount are known; bad odometry, images without a pose and undecodable images are
//! counted and logged once each. Parameters: launch_scripts/params/keyframe.yaml.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use anyhow::Context;
use nalgebra::Isometry3;
use uw_keyframe::params::KeyframeParams;
use uw_keyframe::poses::{PoseBuffer, PoseLookupError, StaticTransforms};
use uw_keyframe::select::{CandidateGate, Frame, Selected, Verdict};
use uw_keyframe::sharpness::sharpness;
use uw_msgs::geometry::isometry_to_pose;
use uw_msgs::image_conv::image_to_rgb8;
use uw_msgs::{CameraInfo, Header, Image, Keyframe, Odometry, Path, PoseStamped, TFMessage};
use uw_ros::{
    Diagnostics, DiagnosticsPublisher, Health, NodeClock, ParamServer, ParamSpec, Problems, Qos, Range, RosNode,
    Shutdown, drain,
};

/// The documented defaults (`--help`, and the parameters' descriptions).
const PARAMS_DOC: &str = include_str!("../../../../launch_scripts/params/keyframe.yaml");

/// Selection and the image queue change while the node runs; the odometry buffer, frames and
/// mount are read at start. (`selection.w1` and `w2` have no range of their own: their sum is
/// at most 1.)
const LIVE: ParamSpec = ParamSpec {
    live: &["selection.", "image_queue"],
    ranges: &[
        ("image_queue", Range::Integer(1, 1000)),
        ("selection.blur_ratio", Range::Double(0.0, 1.0)),
        ("selection.history", Range::Integer(5, 1000)),
        ("selection.window", Range::Integer(1, 100)),
    ],
};

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

struct Held {
    image: Image,
    info: CameraInfo,
    pose: Isometry3<f64>,
    /// The variances of `pose` (zeros on the message where the odometry gave none).
    variance: Option<uw_msgs::geometry::PoseVariance>,
}

/// Where chosen keyframes go: the keyframes topic, the path of their poses, the recording.
struct KeyframeOutput {
    keyframes: uw_ros::Publisher<Keyframe>,
    path_pub: uw_ros::Publisher<Path>,
    path: Path,
    world_frame: String,
}

impl KeyframeOutput {
    /// Publishes a chosen keyframe (header in the world frame, the image's stamp) and the path
    /// with it; returns whether the keyframe went out, and the problems met.
    fn publish(
        &mut self,
        sel: Selected,
        h: Held,
        recorder: &mut uw_record::Recorder,
    ) -> (bool, Vec<(&'static str, String)>) {
        let mut met = Vec::new();
        let header = Header { stamp: h.image.header.stamp, frame_id: self.world_frame.clone() };
        let camera_pose = isometry_to_pose(&h.pose);
        if recorder.enabled()
            && let Ok(rgb) = image_to_rgb8(&h.image)
            && let Ok(intr) = uw_msgs::Intrinsics::from_camera_info(&h.info)
        {
            recorder.keyframe(&self.world_frame, sel.frame.index, header.stamp.as_nanos(), &h.pose, &intr, &rgb);
        }
        let kf = Keyframe {
            header: header.clone(),
            image: h.image,
            camera_info: h.info,
            camera_pose,
            sharpness: sel.frame.sharpness,
            score: sel.score,
            index: sel.keyframe_index,
            camera_pose_covariance: h.variance.map_or([0.0; 36], |v| v.to_covariance()),
        };
        let sent = match self.keyframes.publish(kf) {
            Ok(()) => true,
            Err(e) => {
                met.push(("publish failed", format!("{e:?}")));
                false
            }
        };
        self.path.header.stamp = header.stamp;
        self.path.poses.push(PoseStamped { header, pose: camera_pose });
        if let Err(e) = self.path_pub.publish(self.path.clone()) {
            met.push(("path publish failed", format!("{e:?}")));
        }
        (sent, met)
    }
}

fn main() -> anyhow::Result<()> {
    let Some(start) = uw_ros::start_node::<KeyframeParams>("keyframe_node", PARAMS_DOC)? else {
        return Ok(());
    };
    let (name, mut params, mut recorder) = (start.name, start.params, start.recorder);
    let mount_param = params.validate().with_context(|| format!("parameters of {name}"))?;
    let shutdown = Shutdown::install()?;
    let mut node = RosNode::new(&start.args, "keyframe_node")?;
    let mut clock = NodeClock::new(&mut node, start.use_sim_time)?;
    let check = |p: &KeyframeParams| p.validate().map(drop).map_err(|e| e.to_string());
    let mut param_server = ParamServer::new(&mut node, params.clone(), PARAMS_DOC, LIVE, start.runtime_params, check)?;
    let images = node.subscribe::<Image>("camera/enhanced", Qos::SensorData)?;
    let infos = node.subscribe::<CameraInfo>("camera/camera_info", Qos::SensorData)?;
    let odoms = node.subscribe::<Odometry>("odom", Qos::SensorData)?;
    let statics = node.subscribe::<TFMessage>("/tf_static", Qos::TransientLocal)?;
    let mut output = KeyframeOutput {
        keyframes: node.publisher::<Keyframe>("keyframes", Qos::Reliable)?,
        path_pub: node.publisher::<Path>("keyframes/path", Qos::Reliable)?,
        path: Path { header: Header { frame_id: params.world_frame.clone(), ..Default::default() }, poses: Vec::new() },
        world_frame: params.world_frame.clone(),
    };

    let mut poses = PoseBuffer::new(params.odom_buffer, params.max_odom_gap_ns());
    let mut tf = StaticTransforms::default();
    let mut info: Option<CameraInfo> = None;
    let mut base_frame = String::from("base_link");
    let mut queue: VecDeque<(usize, Image)> = VecDeque::new();
    let mut selector = CandidateGate::<Held>::new(params.selection.clone())?;
    let mut diag = Diagnostics::default();
    let mut problems = Problems::default();
    let mut status = DiagnosticsPublisher::new(&mut node, start.diagnostics_period, "cpu")?;
    let mut gray = Vec::new();
    let mut next_index = 0usize;
    let mut cap_logged = false;
    // keyframes taken although blurred, to bound a gap in coverage
    let mut blurred_keyframes = 0u32;

    while !shutdown.requested() {
        let mut busy = false;
        if let Some(new) = param_server.poll() {
            // checked by the server
            selector.reconfigure(new.selection.clone())?;
            params = new;
        }
        if clock.poll(&name).is_some() {
            // a bag started over: the odometry and the images waiting belong to the old run
            poses = PoseBuffer::new(params.odom_buffer, params.max_odom_gap_ns());
            queue.clear();
        }
        busy |= drain(&statics, |m| match m {
            Ok(t) if tf.add(&t) > 0 => problems.note(&name, "bad static transform", "non-finite or non-unit"),
            Ok(_) => {}
            Err(e) => problems.note(&name, "undecodable static transform", e),
        });
        busy |= drain(&infos, |m: Result<CameraInfo, String>| match m {
            Ok(ci) if ci.k[0] > 0.0 && ci.k[4] > 0.0 => info = Some(ci),
            Ok(_) => problems.note(&name, "unusable camera_info", "fx or fy not positive"),
            Err(e) => problems.note(&name, "undecodable camera_info", e),
        });
        busy |= drain(&odoms, |m: Result<Odometry, String>| match m {
            Ok(o) => {
                base_frame.clone_from(&o.child_frame_id);
                let bad_before = poses.bad_covariances();
                // a jump back of more than a second is a restarted clock (a looped bag): start over
                let pushed = poses.push_odometry_live(&o, 1_000_000_000);
                if poses.bad_covariances() > bad_before {
                    problems.note(
                        &name,
                        "odometry covariance unusable (the pose is kept without it)",
                        "NaN, an infinity or a negative variance",
                    );
                }
                match pushed {
                    Ok(true) => log::warn!(
                        "{name}: odometry jumped back in time to {} ns: pose buffer cleared",
                        o.header.stamp.as_nanos()
                    ),
                    Ok(false) => {}
                    Err(e) => problems.note(&name, "odometry rejected", e),
                }
            }
            Err(e) => problems.note(&name, "undecodable odometry", e),
        });
        busy |= drain(&images, |m| match m {
            Ok(img) => {
                diag.frames_in += 1;
                // (`while`: the queue may have been made shorter while the node runs)
                while queue.len() >= params.image_queue {
                    queue.pop_front();
                    problems.note(
                        &name,
                        "image dropped",
                        "waiting queue full (no odometry, camera_info or mount yet?)",
                    );
                }
                queue.push_back((next_index, img));
                next_index += 1;
            }
            Err(e) => {
                diag.rejected += 1;
                problems.note(&name, "undecodable image", e);
            }
        });
        // process what can be processed, oldest first
        while let Some((_, img)) = queue.front() {
            let Some(ci) = info.clone() else { break };
            let camera_frame = if img.header.frame_id.is_empty() {
                "camera_optical_frame".to_string()
            } else {
                img.header.frame_id.clone()
            };
            let mount = match tf.lookup(&base_frame, &camera_frame) {
                Ok(m) => m,
                Err(_) => match mount_param {
                    Some(m) => m,
                    None => break,
                },
            };
            let stamp = img.header.stamp.as_nanos();
            let base = match poses.at(stamp) {
                Ok(p) => p,
                Err(PoseLookupError::Empty) => break,
                Err(PoseLookupError::OutOfRange { last, .. }) if stamp > last => break, // odometry not there yet
                Err(e) => {
                    problems.note(&name, "image without pose", e);
                    diag.rejected += 1;
                    queue.pop_front();
                    continue;
                }
            };
            let Some((index, img)) = queue.pop_front() else { break };
            let start = Instant::now();
            let rgb = match image_to_rgb8(&img) {
                Ok(r) => r,
                Err(e) => {
                    diag.rejected += 1;
                    problems.note(&name, "invalid image", e);
                    continue;
                }
            };
            let s = sharpness(rgb.as_raw(), rgb.width() as usize, rgb.height() as usize, &mut gray);
            let pose = base * mount;
            let frame = Frame { index, stamp_ns: stamp, camera_pose: pose, sharpness: s };
            let variance = poses.camera_variance_at(stamp, &mount);
            let held = || Held {
                image: uw_msgs::image_conv::rgb8_to_image(&rgb, img.header.clone()),
                info: ci,
                pose,
                variance,
            };
            let (verdict, chosen) = selector.offer(frame, held);
            if verdict == Verdict::CapReached && !cap_logged {
                log::warn!("{name}: max_keyframes ({}) reached: no more keyframes", params.selection.max_keyframes);
                cap_logged = true;
            }
            if let Some((sel, h)) = chosen {
                blurred_keyframes += u32::from(sel.blurred);
                let (sent, met) = output.publish(sel, h, &mut recorder);
                if sent {
                    diag.published(start.elapsed());
                }
                for (kind, detail) in met {
                    problems.note(&name, kind, detail);
                }
            }
        }
        diag.maybe_report(&name, Duration::from_secs(10));
        let now = Instant::now();
        if status.due(now) {
            let mut health = Health::default();
            health
                .value("image_queue", queue.len())
                .value("keyframes", selector.count())
                .value("blurred_keyframes", blurred_keyframes);
            if queue.len() * 2 > params.image_queue {
                let missing = match (&info, poses.is_empty()) {
                    (None, _) => "camera_info",
                    (_, true) => "odometry",
                    _ => "odometry up to the images' stamps or the camera mount",
                };
                health.warn(format!("{} images waiting for {missing}", queue.len()));
            }
            if let Err(e) = status.publish(&mut diag, &problems, health, clock.now(), now) {
                log::warn!("{name}: /diagnostics publish failed: {e}");
            }
        }
        if !busy {
            std::thread::sleep(Duration::from_millis(2));
        }
    }
    uw_ros::finish_node(&name, recorder, &diag, &problems);
    Ok(())
}
