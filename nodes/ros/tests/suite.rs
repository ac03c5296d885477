//! The node suite over real DDS, in a private network namespace: bag_play replays a bundled dive
//! into enhance_node → keyframe_node → nerf_node, all separate processes; enhanced frames,
//! keyframes, renders (periodic and requested), depth and training status arrive. nerf_node is
//! then killed (SIGKILL) mid-training and started again: it resumes from its checkpoint, trains on
//! a new keyframe, rejects bad keyframes and requests while running on, and stops cleanly.
use std::path::Path;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use uw_msgs::geometry::pose_to_isometry;
use uw_msgs::*;
use uw_netns::Process;
use uw_ros::{Qos, RosArgs, RosNode};

const DOMAIN: u16 = 41;

/// Bytes that claim to be a uw_msgs/Keyframe but are not one.
#[derive(Debug, Serialize, Deserialize)]
struct NotAKeyframe {
    junk: u32,
}

uw_msgs::ros_message!(NotAKeyframe, "uw_msgs/msg/Keyframe", "uint32 junk\n", []);

/// rcl_interfaces/Log, as the nodes publish it on /rosout.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct RosLog {
    stamp: Time,
    level: u8,
    name: String,
    msg: String,
    file: String,
    function: String,
    line: u32,
}

uw_msgs::ros_message!(RosLog, "rcl_interfaces/msg/Log", "", []);

/// What the probe saw.
#[derive(Default)]
struct Seen {
    enhanced: usize,
    keyframes: Vec<Keyframe>,
    renders: Vec<Image>,
    depths: Vec<Image>,
    camera_infos: Vec<CameraInfo>,
    points: Vec<PointCloud2>,
    restored: Vec<Image>,
    restored_confidence: Vec<Image>,
    status: Vec<TrainingStatus>,
    rosout: Vec<RosLog>,
}

struct Probe {
    _node: RosNode,
    enhanced: ros2_client::Subscription<Image>,
    keyframes: ros2_client::Subscription<Keyframe>,
    render: ros2_client::Subscription<Image>,
    depth: ros2_client::Subscription<Image>,
    camera_info: ros2_client::Subscription<CameraInfo>,
    points: ros2_client::Subscription<PointCloud2>,
    restored: ros2_client::Subscription<Image>,
    restored_confidence: ros2_client::Subscription<Image>,
    status: ros2_client::Subscription<TrainingStatus>,
    rosout: ros2_client::Subscription<RosLog>,
    request: ros2_client::Publisher<PoseStamped>,
    keyframe_out: ros2_client::Publisher<Keyframe>,
    junk_out: ros2_client::Publisher<NotAKeyframe>,
    seen: Seen,
}

impl Probe {
    fn new() -> Self {
        let mut node = RosNode::new(&RosArgs::default(), "probe").unwrap();
        Probe {
            enhanced: node.subscribe("camera/enhanced", Qos::SensorData).unwrap(),
            keyframes: node.subscribe("keyframes", Qos::Reliable).unwrap(),
            render: node.subscribe("nerf/render", Qos::SensorData).unwrap(),
            depth: node.subscribe("nerf/depth", Qos::SensorData).unwrap(),
            camera_info: node.subscribe("nerf/camera_info", Qos::SensorData).unwrap(),
            points: node.subscribe("nerf/points", Qos::SensorData).unwrap(),
            restored: node.subscribe("nerf/restored", Qos::SensorData).unwrap(),
            restored_confidence: node.subscribe("nerf/restored_confidence", Qos::SensorData).unwrap(),
            status: node.subscribe("nerf/status", Qos::Reliable).unwrap(),
            rosout: node.subscribe("/rosout", Qos::Reliable).unwrap(),
            request: node.publisher("nerf/render_request", Qos::Reliable).unwrap(),
            keyframe_out: node.publisher("keyframes", Qos::Reliable).unwrap(),
            junk_out: node.publisher("keyframes", Qos::Reliable).unwrap(),
            _node: node,
            seen: Seen::default(),
        }
    }

    fn poll(&mut self) {
        while let Ok(Some(_)) = self.enhanced.take() {
            self.seen.enhanced += 1;
        }
        while let Ok(Some((m, _))) = self.keyframes.take() {
            self.seen.keyframes.push(m);
        }
        while let Ok(Some((m, _))) = self.render.take() {
            self.seen.renders.push(m);
        }
        while let Ok(Some((m, _))) = self.depth.take() {
            self.seen.depths.push(m);
        }
        while let Ok(Some((m, _))) = self.camera_info.take() {
            self.seen.camera_infos.push(m);
        }
        while let Ok(Some((m, _))) = self.points.take() {
            self.seen.points.push(m);
        }
        while let Ok(Some((m, _))) = self.restored.take() {
            self.seen.restored.push(m);
        }
        while let Ok(Some((m, _))) = self.restored_confidence.take() {
            self.seen.restored_confidence.push(m);
        }
        while let Ok(Some((m, _))) = self.status.take() {
            self.seen.status.push(m);
        }
        while let Ok(Some((m, _))) = self.rosout.take() {
            self.seen.rosout.push(m);
        }
    }

    /// Polls until `done` holds, checking that `procs` keep running; panics after `timeout`.
    fn until(&mut self, what: &str, timeout: Duration, procs: &mut [&mut Process], done: impl Fn(&Seen) -> bool) {
        let t = Instant::now();
        while !done(&self.seen) {
            for p in procs.iter_mut() {
                p.assert_running();
            }
            assert!(t.elapsed() < timeout, "{what}: not within {timeout:?}\n{}", logs(procs));
            std::thread::sleep(Duration::from_millis(100));
            self.poll();
        }
    }
}

/// A path in the repository (`CARGO_MANIFEST_DIR` read at run time: a test binary may have
/// been built in another clone).
fn repo(rel: &str) -> std::path::PathBuf {
    std::path::PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("set by cargo test")).join("../..").join(rel)
}

/// Sets `ROS_DOMAIN_ID` for this test process's own DDS participants (call it first, inside the
/// namespace) and gives a scratch folder.
fn join_domain(domain: u16) -> tempfile::TempDir {
    // SAFETY: set before this process creates its DDS context; no other thread reads it
    unsafe { std::env::set_var("ROS_DOMAIN_ID", domain.to_string()) };
    tempfile::tempdir().unwrap()
}

/// The test venv's Python (`UW_PYTHON`, set by ./scripts/test.sh) and the path of one of the
/// scripts in tests/python.
fn python_script(name: &str) -> (String, std::path::PathBuf) {
    let python = std::env::var("UW_PYTHON")
        .expect("UW_PYTHON must name the Python of the test venv with the oracles (./scripts/test.sh sets it)");
    (python, repo("tests/python").join(name))
}

fn as_str(a: &[String; 2]) -> [&str; 2] {
    [a[0].as_str(), a[1].as_str()]
}

fn wall_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos() as u64
}

fn logs(procs: &[&mut Process]) -> String {
    procs.iter().map(|p| p.log()).collect::<Vec<_>>().join("\n----\n")
}

fn nerf_node(dir: &Path, extra: &[&str]) -> Process {
    let mut params = vec![
        "-p",
        "render_rate_hz:=2.0",
        "-p",
        "render_scale:=0.25",
        "-p",
        "request_scale:=0.25",
        "-p",
        "status_rate_hz:=4.0",
        "-p",
        "checkpoint_interval_s:=1.0",
        "-p",
        "checkpoint_path:=model/nerf.uwnerf",
        "-p",
        "grid.log2_table_size:=14",
        "-p",
        "train.samples_per_step:=8192",
    ];
    params.extend_from_slice(extra);
    Process::start(&uw_netns::node_exe("nerf_node"), &[], &params, DOMAIN, dir)
}

/// nerf_node with a small model and no periodic renders, checkpointing to `checkpoint` every
/// `interval_s` seconds; `extra` parameters come after these.
fn small_nerf_node(domain: u16, dir: &Path, checkpoint: &str, interval_s: f64, extra: &[&str]) -> Process {
    let (ckpt, interval) = (format!("checkpoint_path:={checkpoint}"), format!("checkpoint_interval_s:={interval_s}"));
    let mut params = vec![
        "-p",
        interval.as_str(),
        "-p",
        ckpt.as_str(),
        "-p",
        "grid.log2_table_size:=14",
        "-p",
        "train.samples_per_step:=4096",
        "-p",
        "render_rate_hz:=0.0",
    ];
    params.extend_from_slice(extra);
    Process::start(&uw_netns::node_exe("nerf_node"), &[], &params, domain, dir)
}

#[test]
fn replayed_dive_flows_through_the_suite_and_nerf_node_resumes_after_a_kill() {
    if !uw_netns::run_inside("replayed_dive_flows_through_the_suite_and_nerf_node_resumes_after_a_kill") {
        return;
    }
    let dir = join_domain(DOMAIN);
    let bag = repo("bags/dive_raw_small.mcap");
    let record = |file: &str| ["-p".to_string(), format!("rerun_save:=rec/{file}")];
    let (enhance_rec, keyframe_rec, nerf_rec) = (record("enhance.rrd"), record("keyframe.rrd"), record("nerf.rrd"));
    let mut enhance =
        Process::start(&uw_netns::node_exe("enhance_node"), &[], &as_str(&enhance_rec), DOMAIN, dir.path());
    let mut keyframe =
        Process::start(&uw_netns::node_exe("keyframe_node"), &[], &as_str(&keyframe_rec), DOMAIN, dir.path());
    let mut nerf = nerf_node(dir.path(), &["-p", "publish_restored:=true"]);
    let mut probe = Probe::new();
    let bag_arg = bag.to_str().unwrap();
    let mut play = Process::start(&uw_netns::node_exe("bag_play"), &[bag_arg, "--delay", "3"], &[], DOMAIN, dir.path());

    // 1. the replay flows through: enhanced frames, keyframes, a periodic render with depth, status
    probe.until(
        "keyframes, renders and training",
        Duration::from_secs(180),
        &mut [&mut enhance, &mut keyframe, &mut nerf],
        |s| {
            s.enhanced > 0
                && !s.keyframes.is_empty()
                && !s.renders.is_empty()
                && !s.depths.is_empty()
                && !s.restored.is_empty()
                && s.restored_confidence.iter().any(|c| s.restored.iter().any(|r| r.header == c.header))
                && s.points.iter().any(|p| p.width > 0)
                && !s.camera_infos.is_empty()
                && s.status.iter().any(|st| st.iterations > 0 && st.keyframes > 0)
        },
    );
    let kf = probe.seen.keyframes[0].clone();
    assert_eq!(kf.header.frame_id, "odom");
    // the odometry's covariance at the image stamp, moved to the camera: variances on the diagonal
    let variances: Vec<f64> = (0..6).map(|axis| kf.camera_pose_covariance[axis * 7]).collect();
    assert!(variances.iter().all(|v| v.is_finite() && *v > 0.0), "{:?}", kf.camera_pose_covariance);
    assert_eq!((kf.image.width, kf.image.height, kf.camera_info.width), (160, 120, 160));
    let render = &probe.seen.renders[0];
    assert_eq!((render.width, render.height, render.encoding.as_str(), render.step), (40, 30, "rgb8", 120));
    assert_eq!(render.data.len(), 40 * 30 * 3);
    let depth = &probe.seen.depths[0];
    assert_eq!((depth.width, depth.height, depth.encoding.as_str(), depth.step), (40, 30, "32FC1", 160));
    let metres: Vec<f32> = depth.data.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    // REP-118: metres where a surface was hit, +inf where none was within the visibility range
    assert!(metres.iter().all(|d| *d > 0.0), "depth {metres:?}");
    assert!(metres.iter().any(|d| d.is_finite()), "no surface in view: {metres:?}");
    // each render's camera on nerf/camera_info, with its header: the keyframe's at render_scale
    let info =
        probe.seen.camera_infos.iter().find(|c| c.header == render.header).expect("no camera_info of the render");
    let k = &kf.camera_info.k;
    assert_eq!((info.width, info.height), (40, 30));
    for (got, want) in info.k.iter().zip([k[0] / 4.0, 0.0, k[2] / 4.0, 0.0, k[4] / 4.0, k[5] / 4.0, 0.0, 0.0, 1.0]) {
        assert!((got - want).abs() < 1e-9, "{:?} against the keyframe's {k:?}", info.k);
    }
    // the surface of a periodic render on nerf/points: x, y, z, rgb float32, in the model's frame
    let cloud = probe.seen.points.iter().find(|p| p.width > 0).unwrap();
    assert_eq!(cloud.header.frame_id, "odom");
    let fields: Vec<(&str, u32, u8, u32)> =
        cloud.fields.iter().map(|f| (f.name.as_str(), f.offset, f.datatype, f.count)).collect();
    assert_eq!(fields, [("x", 0, 7, 1), ("y", 4, 7, 1), ("z", 8, 7, 1), ("rgb", 12, 7, 1)]);
    assert_eq!((cloud.height, cloud.point_step, cloud.row_step), (1, 16, 16 * cloud.width));
    assert_eq!(cloud.data.len(), 16 * cloud.width as usize);
    assert!(cloud.width as usize <= 40 * 30, "more points than pixels");
    let f32_at = |p: &[u8], o: usize| f32::from_le_bytes([p[o], p[o + 1], p[o + 2], p[o + 3]]);
    // within the visibility range (20 m along the axis) of a render from near the first keyframe
    let camera = pose_to_isometry(&kf.camera_pose).unwrap().translation.vector;
    for p in cloud.data.chunks_exact(16) {
        let xyz = nalgebra::Vector3::new(f32_at(p, 0) as f64, f32_at(p, 4) as f64, f32_at(p, 8) as f64);
        assert!(xyz.iter().all(|v| v.is_finite()) && (xyz - camera).norm() < 40.0, "{xyz:?}");
        assert_eq!(p[15], 0, "rgb is 0x00RRGGBB");
    }
    // the latest keyframe with the water taken out: full size, the keyframe image's header
    let restored = &probe.seen.restored[0];
    assert_eq!((restored.width, restored.height, restored.encoding.as_str()), (160, 120, "rgb8"));
    assert_eq!(restored.data.len(), 160 * 120 * 3);
    assert!(
        probe.seen.keyframes.iter().any(|k| k.image.header.stamp == restored.header.stamp),
        "{:?}",
        restored.header
    );
    // beside each restored frame its confidence, mono8 with the same header: restored pixels
    // where the surface is in view, none above full confidence
    let confidence = probe
        .seen
        .restored_confidence
        .iter()
        .find(|c| probe.seen.restored.iter().any(|r| r.header == c.header))
        .unwrap();
    assert_eq!((confidence.width, confidence.height, confidence.encoding.as_str()), (160, 120, "mono8"));
    assert_eq!((confidence.step, confidence.data.len()), (160, 160 * 120));
    assert!(confidence.data.iter().any(|&c| c > 0), "no pixel restored");
    let status = probe.seen.status.last().unwrap().clone();
    assert!(status.backend.starts_with("cpu"), "{status:?}");
    assert!(status.loss.is_finite() && status.samples_per_second >= 0.0, "{status:?}");

    // 2. a render on request, at a keyframe's pose, carries the request's stamp
    let request = PoseStamped {
        header: Header { stamp: Time { sec: 4242, nanosec: 0 }, frame_id: "odom".into() },
        pose: kf.camera_pose,
    };
    probe.request.publish(request.clone()).unwrap();
    probe.until("the requested render", Duration::from_secs(60), &mut [&mut nerf], |s| {
        s.renders.iter().any(|r| r.header.stamp.sec == 4242)
    });

    // 3. SIGKILL mid-training, after a checkpoint; a restart resumes from it. The replay ends
    // first, its last keyframe through: a keyframe reaching the restarted node would replace
    // the resumed model's newest one, whose views and restoration are checked below.
    assert!(play.wait(Duration::from_secs(60)).success(), "{}", play.log());
    let (mut keyframes_seen, quiet) = (usize::MAX, Instant::now());
    while probe.seen.keyframes.len() != keyframes_seen {
        assert!(quiet.elapsed() < Duration::from_secs(60), "keyframes kept coming:\n{}", keyframe.log());
        keyframes_seen = probe.seen.keyframes.len();
        std::thread::sleep(Duration::from_secs(2));
        probe.poll();
        nerf.assert_running();
    }
    let ckpt = dir.path().join("model/nerf.uwnerf");
    let t = Instant::now();
    while !ckpt.exists() {
        assert!(t.elapsed() < Duration::from_secs(60), "no checkpoint:\n{}", nerf.log());
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_millis(1500));
    nerf.stop("KILL", Duration::from_secs(10));
    let saved = uw_nerf::Trainer::load(&ckpt).expect("the checkpoint left by the killed node loads");
    let (saved_step, saved_keyframes) = (saved.step_count(), saved.keyframes().len() as u32);
    assert!(saved_step > 0 && saved_keyframes > 0);
    drop(saved);
    let restarted = wall_ns();
    let mut nerf = nerf_node(dir.path(), &[nerf_rec[0].as_str(), &nerf_rec[1], "-p", "publish_restored:=true"]);
    // only status from the new process counts (a reliable reader may still hold the old one's)
    let fresh = move |st: &TrainingStatus| st.header.stamp.as_nanos() > restarted;
    probe.until("status after the restart", Duration::from_secs(60), &mut [&mut nerf], |s| s.status.iter().any(fresh));
    let resumed_at = probe.seen.status.iter().find(|st| fresh(st)).unwrap().iterations;
    assert!(resumed_at >= saved_step, "restart began at {resumed_at} before the checkpoint's {saved_step}");
    assert!(nerf.log().contains("resumed from"), "{}", nerf.log());
    // the resumed model renders on request before any new keyframe arrives (sent again each
    // second until the restarted node's reader is matched)
    let again =
        PoseStamped { header: Header { stamp: Time { sec: 4343, nanosec: 0 }, ..request.header.clone() }, ..request };
    let t = Instant::now();
    while !probe.seen.renders.iter().any(|r| r.header.stamp.sec == 4343) {
        assert!(t.elapsed() < Duration::from_secs(60), "no render from the resumed model:\n{}", nerf.log());
        probe.request.publish(again.clone()).unwrap();
        std::thread::sleep(Duration::from_secs(1));
        probe.poll();
        nerf.assert_running();
    }
    // and restores its newest keyframe from the pixels in the checkpoint (the stamp a resumed
    // model's periodic views carry: none)
    probe.until("a restored keyframe from the resumed model", Duration::from_secs(60), &mut [&mut nerf], |s| {
        s.restored.iter().any(|r| r.header.stamp == Time::default())
    });

    // 4. bad input on its topics is rejected while it runs on; a new keyframe is trained on.
    // Published again every second until it is seen: messages sent before the restarted node's
    // readers are matched are lost (volatile QoS).
    let mut bad = kf.clone();
    bad.camera_info.width = 640;
    let elsewhere =
        PoseStamped { header: Header { frame_id: "map".into(), ..Default::default() }, pose: kf.camera_pose };
    let mut moved = kf.clone();
    let mut pose = pose_to_isometry(&moved.camera_pose).unwrap();
    pose.translation.vector.x += 0.3;
    moved.camera_pose = uw_msgs::geometry::isometry_to_pose(&pose);
    // an unusable covariance: the keyframe is trained on without it
    moved.camera_pose_covariance[7] = f64::NAN;
    let t = Instant::now();
    loop {
        probe.junk_out.publish(NotAKeyframe { junk: 7 }).unwrap();
        probe.keyframe_out.publish(bad.clone()).unwrap();
        probe.request.publish(elsewhere.clone()).unwrap();
        probe.keyframe_out.publish(moved.clone()).unwrap();
        std::thread::sleep(Duration::from_secs(1));
        probe.poll();
        nerf.assert_running();
        if probe.seen.status.iter().any(|st| fresh(st) && st.keyframes > saved_keyframes && st.iterations > resumed_at)
        {
            break;
        }
        assert!(t.elapsed() < Duration::from_secs(60), "the new keyframe was not trained on:\n{}", nerf.log());
    }

    // 5. SIGTERM: a clean exit with a final checkpoint and the bad messages counted
    let status = nerf.stop("TERM", Duration::from_secs(60));
    let log = nerf.log();
    assert!(status.success(), "exit {status}:\n{log}");
    let summary = log.lines().find(|l| l.contains("shutting down after")).unwrap_or_else(|| panic!("{log}"));
    eprintln!("{summary}");
    assert!(summary.contains("keyframe rejected: ") && summary.contains("render request rejected: "), "{summary}");
    assert!(summary.contains("keyframe pose covariance unusable"), "{summary}");
    let reloaded = uw_nerf::Trainer::load(&ckpt).unwrap();
    assert!(reloaded.keyframes().len() as u32 > saved_keyframes, "the final checkpoint lacks the new keyframe");
    // keyframe_node's keyframes keep their odometry variances; the one with NaN has none
    let kept = reloaded.keyframes().iter().filter(|k| k.pose_variance.is_some()).count();
    assert!(kept > 0 && kept < reloaded.keyframes().len(), "{kept} of {} with variances", reloaded.keyframes().len());
    assert!(reloaded.step_count() > resumed_at);
    for p in [&mut enhance, &mut keyframe] {
        assert!(p.stop("TERM", Duration::from_secs(30)).success(), "{}", p.log());
    }
    // (the replay ended before step 3)
    assert!(play.log().contains("published"), "{}", play.log());

    // 6. the nodes' rerun recordings (rerun_save), read back by the rerun SDK
    let read = |file: &str| -> serde_json::Value {
        let (python, script) = python_script("check_rrd.py");
        let out =
            std::process::Command::new(python).arg(script).arg(dir.path().join("rec").join(file)).output().unwrap();
        assert!(out.status.success(), "{file}: {}", String::from_utf8_lossy(&out.stderr));
        serde_json::from_slice(&out.stdout).unwrap()
    };
    let enhanced = read("enhance.rrd");
    assert!(enhanced["/camera/enhanced"]["rows"].as_u64().unwrap() > 0, "{enhanced}");
    assert_eq!(enhanced["/camera/enhanced"]["decoded"], serde_json::json!([160, 120]));
    let keyframes = read("keyframe.rrd");
    let cameras: Vec<_> = keyframes.as_object().unwrap().keys().filter(|k| k.starts_with("/odom/keyframes/")).collect();
    assert!(!cameras.is_empty(), "{keyframes}");
    assert_eq!(keyframes[cameras[0].as_str()]["camera_xyz"], serde_json::json!([3, 2, 5]), "RDF optical axes");
    let training = read("nerf.rrd");
    assert!(training["/train/loss"]["rows"].as_u64().unwrap() > 0, "{training}");
    assert!(training.get("/nerf/render/render").is_some(), "{training}");
}

#[test]
fn shell_launcher_replays_a_dive_and_stops_everything_on_ctrl_c() {
    if !uw_netns::run_inside("shell_launcher_replays_a_dive_and_stops_everything_on_ctrl_c") {
        return;
    }
    let root = repo("");
    let dir = tempfile::tempdir().unwrap();
    let params = dir.path().join("params.yaml");
    std::fs::write(
        &params,
        "nerf_node:\n  ros__parameters:\n    checkpoint_path: ckpt/nerf.uwnerf\n    grid:\n      log2_table_size: 14\n",
    )
    .unwrap();
    let nerf_exe = uw_netns::node_exe("nerf_node");
    let bin = Path::new(&nerf_exe).parent().unwrap();
    let launcher = root.join("launch_scripts/uwrecon_launch.sh");
    // as from a terminal: a test run started in the background (`&` without job control)
    // inherits SIGINT ignored, and bash cannot trap a signal ignored when it started
    let args = [
        "--default-signal=INT",
        launcher.to_str().unwrap(),
        "--bin",
        bin.to_str().unwrap(),
        "--bag",
        root.join("bags/dive_raw_small.mcap").to_str().unwrap(),
        "--params",
        params.to_str().unwrap(),
        "--namespace",
        "/rov1",
    ]
    .map(String::from);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let mut launch = Process::start("env", &args, &[], DOMAIN + 1, dir.path());
    let t = Instant::now();
    while !launch.log().contains("[launch] bag_play finished") {
        launch.assert_running();
        assert!(t.elapsed() < Duration::from_secs(120), "the replay did not finish:\n{}", launch.log());
        std::thread::sleep(Duration::from_millis(200));
    }
    std::thread::sleep(Duration::from_secs(2));
    let status = launch.stop("INT", Duration::from_secs(60));
    let log = launch.log();
    assert!(status.success(), "launcher exit {status}:\n{log}");
    assert!(log.contains("[launch] all stopped"), "{log}");
    for node in ["enhance_node", "keyframe_node", "nerf_node"] {
        let prefix = format!("[{node}] ");
        assert!(
            log.lines().any(|l| l.starts_with(&prefix) && l.contains("/rov1")),
            "no namespaced {node} lines:\n{log}"
        );
        assert!(
            log.lines().any(|l| l.starts_with(&prefix) && l.contains("shutting down after")),
            "{node} not stopped cleanly:\n{log}"
        );
    }
    let kf = log.lines().find(|l| l.starts_with("[keyframe_node]") && l.contains("shutting down after")).unwrap();
    assert!(!kf.contains(" 0 out"), "no keyframes in the replay: {kf}");
    assert!(log.lines().any(|l| l.starts_with("[bag_play] ") && l.contains("published")), "{log}");
    let ckpt = dir.path().join("ckpt/nerf.uwnerf");
    let model = uw_nerf::Trainer::load(&ckpt).expect("nerf_node's final checkpoint");
    assert_eq!(model.config().grid.log2_table_size, 14, "the params file was not applied");
    assert!(model.step_count() > 0 && !model.keyframes().is_empty());
}

/// The ROS 2 launch YAML starts our four binaries, each with params files that exist and load
/// into its parameters (`ros2 launch` itself is not installed here).
#[test]
fn ros2_launch_yaml_names_our_binaries_and_loadable_params() {
    let root = repo("launch_scripts");
    let text = std::fs::read_to_string(root.join("uwrecon.launch.yaml")).unwrap();
    let doc = uw_common::yaml::parse(&text).unwrap();
    let entries = doc["launch"].as_array().expect("launch: [...]");
    let mut defaults = std::collections::HashMap::new();
    for e in entries {
        if let Some(arg) = e.get("arg") {
            defaults.insert(arg["name"].as_str().unwrap().to_string(), arg["default"].as_str().unwrap().to_string());
        }
    }
    let mut started = Vec::new();
    for e in entries.iter().filter_map(|e| e.get("executable")) {
        let mut cmd = e["cmd"].as_str().unwrap().replace("$(dirname)", root.to_str().unwrap());
        for (k, v) in &defaults {
            cmd = cmd.replace(&format!("$(var {k})"), &v.replace("$(dirname)", root.to_str().unwrap()));
        }
        assert!(!cmd.contains("$("), "unresolved substitution in {cmd}");
        let words: Vec<&str> = cmd.split_whitespace().collect();
        let exe = words[0].rsplit('/').next().unwrap().to_string();
        assert_eq!(e["name"].as_str(), Some(exe.as_str()));
        let ros = words.iter().position(|w| *w == "--ros-args").expect("--ros-args");
        let args = RosArgs::parse(words[ros..].iter().map(|w| w.to_string())).unwrap();
        for f in &args.params_files {
            assert!(Path::new(f).is_file(), "{f} missing");
        }
        let mut merged = uw_ros::params::collect(&args, &exe, "/").unwrap();
        // what start_node takes out before the node's own parameters
        for k in uw_ros::RUNTIME_PARAMS {
            merged.remove(k);
        }
        match exe.as_str() {
            "enhance_node" => drop(uw_ros::params::typed::<uw_enhance::EnhanceConfig>(&merged, &exe).unwrap()),
            "keyframe_node" => {
                drop(uw_ros::params::typed::<uw_keyframe::params::KeyframeParams>(&merged, &exe).unwrap())
            }
            "nerf_node" => drop(uw_ros::params::typed::<uw_session::params::NerfNodeParams>(&merged, &exe).unwrap()),
            "bag_play" => assert!(args.params_files.is_empty()),
            other => panic!("unknown executable {other}"),
        }
        started.push(exe);
    }
    started.sort();
    assert_eq!(started, ["bag_play", "enhance_node", "keyframe_node", "nerf_node"]);
}

/// A synthetic keyframe: a 64×48 pattern seen from `x` metres along the odom x axis, looking
/// along the optical z axis.
fn synthetic_keyframe(i: u32, x: f64) -> Keyframe {
    let (w, h) = (64u32, 48u32);
    let data = (0..w * h)
        .flat_map(|p| {
            let v = ((p % w) * 3 + (p / w) * 5 + i * 7) % 200;
            [v as u8 + 20, (v / 2) as u8 + 60, 200 - v as u8 / 2]
        })
        .collect();
    let header = Header { stamp: Time { sec: 100 + i as i32, nanosec: 0 }, frame_id: "odom".into() };
    let camera_info = CameraInfo {
        header: header.clone(),
        width: w,
        height: h,
        k: [60.0, 0.0, 32.0, 0.0, 60.0, 24.0, 0.0, 0.0, 1.0],
        ..Default::default()
    };
    let pose = nalgebra::Isometry3::translation(x, 0.0, 0.0);
    Keyframe {
        header: header.clone(),
        image: Image {
            header: Header { frame_id: "camera_optical_frame".into(), ..header },
            width: w,
            height: h,
            encoding: "rgb8".into(),
            is_bigendian: 0,
            step: w * 3,
            data,
        },
        camera_info,
        camera_pose: uw_msgs::geometry::isometry_to_pose(&pose),
        sharpness: 1.0,
        score: 1.0,
        index: i,
        camera_pose_covariance: [0.0; 36],
    }
}

/// Checks the enhanced frames a peer printed (JSON lines with the Image fields and the pixels'
/// CRC-32) for frames it published as 64×48 rgb8 with nanosec 500 (tests/python/*_peer.py):
/// header kept, sizes right, pixels exactly what our enhancer makes of the frame (stateless).
/// Returns that CRC.
fn check_enhanced_from_peer(lines: &[serde_json::Value], stdout: &str) -> u64 {
    let (w, h) = (64usize, 48usize);
    let input: Vec<u8> =
        (0..w * h).flat_map(|i| [20 + (i % 30) as u8, 90 + (i % 50) as u8, 110 + (i % 40) as u8]).collect();
    let config = uw_enhance::EnhanceConfig { temporal: false, ..Default::default() };
    let mut expected = vec![0u8; w * h * 3];
    uw_enhance::Enhancer::new(config).unwrap().enhance(&input, w, h, &mut expected).unwrap();
    let expected_crc = crc32fast::hash(&expected) as u64;
    let frames: Vec<&serde_json::Value> = lines
        .iter()
        .filter(|l| l.get("crc32").is_some() && l["topic"].as_str().is_none_or(|t| t == "/camera/enhanced"))
        .collect();
    assert!(frames.len() >= 3, "{stdout}");
    for l in &frames {
        assert_eq!(l["nanosec"], 500, "{l}");
        assert_eq!(l["frame_id"], "camera_optical_frame", "{l}");
        assert_eq!((l["width"].as_u64(), l["height"].as_u64()), (Some(64), Some(48)), "{l}");
        assert_eq!((l["encoding"].as_str(), l["is_bigendian"].as_u64()), (Some("rgb8"), Some(0)), "{l}");
        assert_eq!((l["step"].as_u64(), l["len"].as_u64()), (Some(192), Some(9216)), "{l}");
        assert_eq!(l["crc32"].as_u64(), Some(expected_crc), "enhanced pixels differ from our enhancer's: {l}");
    }
    expected_crc
}

/// A real Cyclone DDS participant (the `cyclonedds` Python binding, ROS 2's DDS conventions by
/// hand) publishes sensor_msgs/Image to enhance_node and receives the enhanced frames.
#[test]
fn cyclone_dds_peer_exchanges_images_with_enhance_node() {
    if !uw_netns::run_inside("cyclone_dds_peer_exchanges_images_with_enhance_node") {
        return;
    }
    let (python, script) = python_script("cyclone_peer.py");
    let domain = DOMAIN + 5;
    let dir = tempfile::tempdir().unwrap();
    let mut enhance =
        Process::start(&uw_netns::node_exe("enhance_node"), &[], &["-p", "temporal:=false"], domain, dir.path());
    let out = std::process::Command::new(&python)
        .arg(&script)
        .args([&domain.to_string(), "--want", "3", "--timeout", "60"])
        .output()
        .unwrap_or_else(|e| panic!("starting {python} {}: {e}", script.display()));
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "cyclone peer failed:\n{stdout}\n{}\n{}",
        String::from_utf8_lossy(&out.stderr),
        enhance.log()
    );
    let lines: Vec<serde_json::Value> = stdout.lines().filter_map(|l| serde_json::from_str(l).ok()).collect();
    check_enhanced_from_peer(&lines, &stdout);
    assert!(enhance.stop("TERM", Duration::from_secs(20)).success(), "{}", enhance.log());
}

/// A real ROS 2 node (rclpy on Fast DDS, from PyPI) publishes sensor_msgs/Image to enhance_node
/// and receives its enhanced frames and nerf_node's renders; both directions are checked field
/// by field, the pixels by CRC-32 against what our side computes and receives.
#[test]
fn real_ros2_peer_exchanges_images_with_our_nodes() {
    if !uw_netns::run_inside("real_ros2_peer_exchanges_images_with_our_nodes") {
        return;
    }
    let (python, script) = python_script("rclpy_peer.py");
    let domain = DOMAIN + 2;
    let dir = join_domain(domain);
    let stateless = ["-p", "temporal:=false"];
    let mut enhance = Process::start(&uw_netns::node_exe("enhance_node"), &[], &stateless, domain, dir.path());
    let nerf_params = [
        "-p",
        "render_rate_hz:=4.0",
        "-p",
        "render_scale:=1.0",
        "-p",
        "checkpoint_path:=",
        "-p",
        "grid.log2_table_size:=14",
        "-p",
        "train.samples_per_step:=4096",
    ];
    let mut nerf = Process::start(&uw_netns::node_exe("nerf_node"), &[], &nerf_params, domain, dir.path());
    let mut probe = Probe::new();
    let mut peer = std::process::Command::new(&python)
        .arg(&script)
        .args(["--want", "3", "--timeout", "90", "--size", "64x48"])
        .env("ROS_DOMAIN_ID", domain.to_string())
        .env("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("starting {python} {}: {e}", script.display()));
    let output = PeerOutput::drain(&mut peer);
    let mut renders = std::collections::HashSet::new();
    let mut enhanced = std::collections::HashMap::new();
    let mut i = 0;
    let t = Instant::now();
    let status = loop {
        if let Some(s) = peer.try_wait().unwrap() {
            break s;
        }
        assert!(t.elapsed() < Duration::from_secs(120), "the rclpy peer did not finish");
        if i < 4 {
            probe.keyframe_out.publish(synthetic_keyframe(i, 0.2 * i as f64)).unwrap();
            i += 1;
        }
        std::thread::sleep(Duration::from_millis(300));
        probe.poll();
        for r in probe.seen.renders.drain(..) {
            renders.insert((r.header.stamp.sec, r.width, r.height, r.step, crc32fast::hash(&r.data)));
        }
        while let Ok(Some((m, _))) = probe.enhanced.take() {
            enhanced.insert(m.header.stamp.sec as i64, crc32fast::hash(&m.data));
        }
        enhance.assert_running();
        nerf.assert_running();
    };
    let (stdout, stderr) = output.finish();
    assert!(status.success(), "rclpy peer failed ({status}):\n{stdout}\n{stderr}");
    let lines: Vec<serde_json::Value> = stdout.lines().filter_map(|l| serde_json::from_str(l).ok()).collect();

    // rclpy → enhance_node: the output carries the rclpy frame's header, and its pixels are
    // exactly what our enhancer makes of the frame rclpy sent
    let expected_crc = check_enhanced_from_peer(&lines, &stdout);
    for (sec, ours) in &enhanced {
        if lines.iter().any(|l| l["topic"] == "/camera/enhanced" && l["sec"].as_i64() == Some(*sec)) {
            assert_eq!(*ours as u64, expected_crc, "our probe got other pixels than rclpy");
        }
    }

    // nerf_node → rclpy: the renders rclpy got are the ones our probe got, byte for byte
    let peer_renders: Vec<&serde_json::Value> = lines.iter().filter(|l| l["topic"] == "/nerf/render").collect();
    assert!(peer_renders.len() >= 3, "{stdout}");
    let mut matched = 0;
    for l in &peer_renders {
        assert_eq!(
            (l["width"].as_u64(), l["height"].as_u64(), l["step"].as_u64()),
            (Some(64), Some(48), Some(192)),
            "{l}"
        );
        assert_eq!((l["encoding"].as_str(), l["len"].as_u64()), (Some("rgb8"), Some(9216)), "{l}");
        assert_eq!(l["frame_id"], "camera_optical_frame", "{l}");
        let key = (l["sec"].as_i64().unwrap() as i32, 64, 48, 192, l["crc32"].as_u64().unwrap() as u32);
        matched += renders.contains(&key) as usize;
    }
    assert!(matched > 0, "no render rclpy received equals one our probe received:\n{stdout}\nours: {renders:?}");
    // and each render's camera, with the render's stamp; the surface of the periodic ones
    let infos: Vec<&serde_json::Value> = lines.iter().filter(|l| l["topic"] == "/nerf/camera_info").collect();
    let info = infos
        .iter()
        .find(|i| peer_renders.iter().any(|r| r["sec"] == i["sec"]))
        .unwrap_or_else(|| panic!("no camera_info with a render's stamp:\n{stdout}"));
    assert_eq!((info["width"].as_u64(), info["height"].as_u64()), (Some(64), Some(48)), "{info}");
    assert_eq!(info["k"], serde_json::json!([60.0, 0.0, 32.0, 0.0, 60.0, 24.0, 0.0, 0.0, 1.0]), "{info}");
    let clouds: Vec<&serde_json::Value> = lines.iter().filter(|l| l["topic"] == "/nerf/points").collect();
    assert!(!clouds.is_empty(), "no nerf/points:\n{stdout}");
    for c in &clouds {
        let fields = serde_json::json!([["x", 0, 7, 1], ["y", 4, 7, 1], ["z", 8, 7, 1], ["rgb", 12, 7, 1]]);
        assert_eq!(
            (&c["fields"], c["point_step"].as_u64(), &c["finite"]),
            (&fields, Some(16), &serde_json::json!(true))
        );
        assert_eq!(c["frame_id"], "odom");
    }
    for p in [&mut enhance, &mut nerf] {
        assert!(p.stop("TERM", Duration::from_secs(30)).success(), "{}", p.log());
    }
}

/// enhance_node (stateless: `temporal:=false`), keyframe_node and a small nerf_node without
/// checkpoints on `domain`, each with `extra` after its own parameters, nerf_node also with
/// `nerf_extra`.
fn chain_nodes(domain: u16, dir: &Path, extra: &[&str], nerf_extra: &[&str]) -> [Process; 3] {
    let enhance: Vec<&str> = ["-p", "temporal:=false"].iter().chain(extra).copied().collect();
    let nerf: Vec<&str> = extra.iter().chain(nerf_extra).copied().collect();
    [
        Process::start(&uw_netns::node_exe("enhance_node"), &[], &enhance, domain, dir),
        Process::start(&uw_netns::node_exe("keyframe_node"), &[], extra, domain, dir),
        small_nerf_node(domain, dir, "", 30.0, &nerf),
    ]
}

/// A peer's stdout and stderr, read on their own threads while it runs: a peer that prints more
/// than a pipe holds before it exits would otherwise block on its next line and never finish.
struct PeerOutput {
    stdout: std::thread::JoinHandle<String>,
    stderr: std::thread::JoinHandle<String>,
}

impl PeerOutput {
    fn drain(peer: &mut std::process::Child) -> PeerOutput {
        fn read_all(mut pipe: impl std::io::Read + Send + 'static) -> std::thread::JoinHandle<String> {
            std::thread::spawn(move || {
                let mut bytes = Vec::new();
                let _ = pipe.read_to_end(&mut bytes);
                String::from_utf8_lossy(&bytes).into_owned()
            })
        }
        PeerOutput {
            stdout: read_all(peer.stdout.take().expect("the peer's stdout is piped")),
            stderr: read_all(peer.stderr.take().expect("the peer's stderr is piped")),
        }
    }

    /// Everything the peer printed (stdout, stderr), once it has exited.
    fn finish(self) -> (String, String) {
        (self.stdout.join().unwrap(), self.stderr.join().unwrap())
    }
}

/// Runs the real ROS 2 peer `tests/python/SCRIPT ARGS` (rclpy on Fast DDS) on `domain` until it
/// exits, while `probe` (when given) sends synthetic keyframes, one every 300 ms, the first
/// `keyframes` of them, and `nodes` keep running. Panics with the peer's output and the nodes'
/// logs when the peer fails. Returns the JSON lines it printed, and its output with the logs.
fn run_rclpy_peer(
    script: &str,
    args: &[&str],
    domain: u16,
    probe: Option<&Probe>,
    keyframes: u32,
    nodes: &mut [Process],
) -> (Vec<serde_json::Value>, String) {
    let (python, script) = python_script(script);
    let mut peer = std::process::Command::new(&python)
        .arg(&script)
        .args(args)
        .env("ROS_DOMAIN_ID", domain.to_string())
        .env("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("starting {python} {}: {e}", script.display()));
    let output = PeerOutput::drain(&mut peer);
    let (t, mut sent) = (Instant::now(), 0);
    let status = loop {
        if let Some(s) = peer.try_wait().unwrap() {
            break s;
        }
        assert!(t.elapsed() < Duration::from_secs(240), "the rclpy peer {} did not finish", script.display());
        if let Some(probe) = probe.filter(|_| sent < keyframes) {
            probe.keyframe_out.publish(synthetic_keyframe(sent, 0.1 * sent as f64)).unwrap();
            sent += 1;
        }
        std::thread::sleep(Duration::from_millis(300));
        for p in nodes.iter_mut() {
            p.assert_running();
        }
    };
    let (stdout, stderr) = output.finish();
    let procs: Vec<&mut Process> = nodes.iter_mut().collect();
    let context = format!("{stdout}\n{stderr}\n{}", logs(&procs));
    assert!(status.success(), "rclpy peer {} failed ({status}):\n{context}", script.display());
    (stdout.lines().filter_map(|l| serde_json::from_str(l).ok()).collect(), context)
}

/// Stops every node with SIGTERM; each must exit cleanly.
fn stop_cleanly(nodes: &mut [Process]) {
    for p in nodes.iter_mut() {
        assert!(p.stop("TERM", Duration::from_secs(30)).success(), "{}", p.log());
    }
}

/// A real rclpy peer watches `/diagnostics`: enhance_node, keyframe_node and nerf_node each
/// report once a second under their own name, with rates, latencies and memory; a frame enhance_node
/// rejects turns its status WARN for that period only; keyframe_node warns that images wait for
/// camera_info (none is published); nerf_node reports its training rate and backend.
#[test]
fn real_ros2_peer_reads_every_nodes_diagnostics() {
    if !uw_netns::run_inside("real_ros2_peer_reads_every_nodes_diagnostics") {
        return;
    }
    let domain = DOMAIN + 12;
    let dir = join_domain(domain);
    let mut nodes = chain_nodes(domain, dir.path(), &[], &["-p", "status_rate_hz:=4.0"]);
    let probe = Probe::new();
    let (lines, _) = run_rclpy_peer("rclpy_diagnostics.py", &["--timeout", "90"], domain, Some(&probe), 4, &mut nodes);
    let lines: Vec<serde_json::Value> = lines.into_iter().filter(|l| l["name"].is_string()).collect();
    for name in ["enhance_node", "keyframe_node", "nerf_node"] {
        let of: Vec<&serde_json::Value> = lines.iter().filter(|l| l["name"] == name).collect();
        assert!(of.len() >= 2, "{name}: {of:?}");
        for l in &of {
            for key in
                ["rate_in_hz", "rate_out_hz", "rejected", "dropped", "latency_p50_ms", "latency_p99_ms", "rss_mib"]
            {
                assert!(l["values"][key].is_string(), "{name} lacks {key}: {l}");
            }
            let rss: f64 = l["values"]["rss_mib"].as_str().unwrap().parse().unwrap();
            assert!(rss > 1.0 && rss < 4096.0, "{l}");
            assert!([0, 1].contains(&l["level"].as_i64().unwrap()), "{l}");
        }
        // once a second (the default period), by the status stamps
        for w in of.windows(2) {
            let gap = w[1]["stamp"].as_f64().unwrap() - w[0]["stamp"].as_f64().unwrap();
            assert!((0.8..1.6).contains(&gap), "{name}: statuses {gap} s apart");
        }
    }
    let enhance_lines: Vec<&serde_json::Value> = lines.iter().filter(|l| l["name"] == "enhance_node").collect();
    let warned = enhance_lines.iter().position(|l| l["level"] == 1).expect("enhance_node never warned");
    assert!(enhance_lines[warned]["message"].as_str().unwrap().contains("1 rejected"), "{}", enhance_lines[warned]);
    assert_eq!(enhance_lines[warned]["values"]["rejected"], "1");
    assert!(enhance_lines[..warned].iter().all(|l| l["level"] == 0), "{enhance_lines:?}");
    assert!(enhance_lines[warned + 1..].iter().any(|l| l["level"] == 0), "enhance_node stayed WARN");
    assert_eq!(enhance_lines[0]["hardware_id"], "cpu");
    let nerf_line = lines.iter().rev().find(|l| l["name"] == "nerf_node").unwrap();
    assert!(nerf_line["hardware_id"].as_str().unwrap().starts_with("cpu"), "{nerf_line}");
    assert!(nerf_line["values"]["keyframes"].as_str().is_some_and(|k| k.parse::<u32>().unwrap() >= 1), "{nerf_line}");
    stop_cleanly(&mut nodes);
}

/// A real rclpy parameter client (`AsyncParameterClient`, what `ros2 param` uses) lists,
/// gets, describes and sets the parameters of enhance_node, keyframe_node and nerf_node: every
/// range described is the one applied, bad sets are refused with the reason, and live changes
/// take effect (nerf_node's renders switch on and change size, enhance_node's output changes),
/// announced on `/parameter_events`.
#[test]
fn real_ros2_parameter_client_lists_describes_and_sets_parameters_live() {
    if !uw_netns::run_inside("real_ros2_parameter_client_lists_describes_and_sets_parameters_live") {
        return;
    }
    let domain = DOMAIN + 13;
    let dir = join_domain(domain);
    let mut nodes = chain_nodes(domain, dir.path(), &[], &[]);
    let probe = Probe::new();
    // keyframes to train and render on, a few seconds long (discovery takes its time)
    let (lines, context) =
        run_rclpy_peer("rclpy_params.py", &["--timeout", "150"], domain, Some(&probe), 12, &mut nodes);
    let find = |key: &str, value: &str| {
        lines.iter().find(|l| l[key] == value).unwrap_or_else(|| panic!("no {key} = {value}:\n{context}"))
    };
    assert_eq!(lines.last().map(|l| l["done"] == true), Some(true), "{context}");

    // listed, typed, described from the params file, read-only where it is read at start
    let nerf_params = find("node", "nerf_node");
    let names: Vec<&str> = nerf_params["names"].as_array().unwrap().iter().filter_map(|n| n.as_str()).collect();
    for n in ["render_rate_hz", "render_scale", "grid.levels", "train.seed", "use_sim_time", "diagnostics_period_s"] {
        assert!(names.contains(&n), "nerf_node does not list {n}: {names:?}");
    }
    assert_eq!(nerf_params["values"]["render_rate_hz"], 0.0);
    assert_eq!(nerf_params["values"]["use_sim_time"], false);
    let descriptor = |node: &serde_json::Value, name: &str| {
        node["descriptors"].as_array().unwrap().iter().find(|d| d["name"] == name).cloned().unwrap()
    };
    let rate = descriptor(nerf_params, "render_rate_hz");
    assert_eq!(
        (rate["read_only"].as_bool(), rate["float_range"].clone()),
        (Some(false), serde_json::json!([[0.0, 100.0]]))
    );
    assert!(rate["description"].as_str().unwrap().starts_with("Renders per second"), "{rate}");
    assert_eq!(descriptor(nerf_params, "grid.levels")["read_only"], true);
    assert_eq!(descriptor(nerf_params, "use_sim_time")["read_only"], true);
    let enhance_params = find("node", "enhance_node");
    assert_eq!(enhance_params["values"]["temporal"], false, "the -p override is what the node reports");
    assert_eq!(descriptor(enhance_params, "clahe_tiles")["type"], 7, "an integer array");

    // every range described is the one the node's check applies
    let checks: Vec<&serde_json::Value> = lines.iter().filter(|l| l["range_check"].is_string()).collect();
    for node in ["nerf_node", "enhance_node", "keyframe_node"] {
        assert!(checks.iter().filter(|c| c["node"] == node).count() >= 2, "{node}: {checks:?}");
    }
    for c in &checks {
        assert_eq!(c["top"][0], true, "{c}");
        assert_eq!(c["over"][0], false, "{c}");
        assert!(!c["over"][1].as_str().unwrap().is_empty(), "a refusal without a reason: {c}");
        assert_eq!(c["restored"], true, "{c}");
    }

    // refusals name the reason and change nothing
    for (case, words) in [
        ("unknown", "no such parameter"),
        ("type", "expects a double, got a string"),
        ("read_only", "read-only"),
        ("range", "w1"),
        ("atomic", "read-only"),
    ] {
        let r = &find("refused", case)["result"];
        assert_eq!(r[0], false, "{case}: {r}");
        assert!(r[1].as_str().unwrap().contains(words), "{case}: {r}");
    }
    assert_eq!(find("refused", "atomic")["render_scale"], 0.5, "an atomic set that fails sets nothing");

    // live: renders switched on at half and then a quarter of the keyframes' 64 px width
    assert!(lines.iter().filter(|l| l["live"].is_string() && l["result"].is_array()).all(|l| l["result"][0] == true));
    assert!(find("live", "renders at 0.5")["widths"].as_array().unwrap().contains(&serde_json::json!(32)), "{context}");
    assert_eq!(find("live", "renders at 0.25")["widths"], serde_json::json!([16]), "{context}");
    let crc = find("live", "enhanced crc");
    let (before, after) = (crc["before"].as_array().unwrap(), crc["after"].as_array().unwrap());
    assert!(!before.is_empty() && !after.is_empty() && before.iter().all(|c| !after.contains(c)), "{crc}");
    let events = lines.iter().find_map(|l| l["events"].as_array()).expect("no events line");
    for (node, name, value) in
        [("/nerf_node", "render_scale", serde_json::json!(0.25)), ("/enhance_node", "gamma", serde_json::json!(2.5))]
    {
        assert!(events.iter().any(|e| e[0] == node && e[1] == name && e[2] == value), "{node} {name}: {events:?}");
    }
    stop_cleanly(&mut nodes);
}

/// With `use_sim_time`, every node stamps with the time a real rclpy peer publishes on
/// `/clock`, and a clock that starts over (a bag played again) is logged and followed.
#[test]
fn nodes_follow_a_ros2_clock_with_use_sim_time_and_survive_it_jumping_back() {
    if !uw_netns::run_inside("nodes_follow_a_ros2_clock_with_use_sim_time_and_survive_it_jumping_back") {
        return;
    }
    let domain = DOMAIN + 14;
    let dir = join_domain(domain);
    let mut nodes = chain_nodes(domain, dir.path(), &["-p", "use_sim_time:=true"], &[]);
    let args = ["--jump-after", "6", "--duration", "12"];
    let (lines, _) = run_rclpy_peer("rclpy_clock.py", &args, domain, None, 0, &mut nodes);
    for name in ["enhance_node", "keyframe_node", "nerf_node"] {
        let of: Vec<&serde_json::Value> = lines.iter().filter(|l| l["name"] == name).collect();
        let stamp = |l: &&serde_json::Value| l["stamp"].as_f64().unwrap();
        // the first status may come before the node's first /clock message (time 0, as in ROS 2)
        let before: Vec<f64> = of.iter().filter(|l| l["jumped"] == false).map(stamp).filter(|&s| s > 0.0).collect();
        // a status in flight at the jump may carry the old time
        let after: Vec<f64> = of.iter().filter(|l| l["jumped"] == true).map(stamp).skip(1).collect();
        assert!(!before.is_empty() && before.iter().all(|s| (1000.0..1020.0).contains(s)), "{name}: {before:?}");
        assert!(!after.is_empty() && after.iter().all(|s| (10.0..30.0).contains(s)), "{name}: {after:?}");
    }
    stop_cleanly(&mut nodes);
    for p in &nodes {
        assert!(p.log().contains("/clock jumped back from"), "{}", p.log());
    }
}

/// bag_play with a topic filter, a remap, a speed factor and /clock: the probe gets the bag's
/// odometry field for field on the remapped topic, in order, nothing of the filtered-out topics,
/// bag time on /clock, and (subscribing only after the replay) /tf_static, which is transient
/// local.
#[test]
fn bag_play_filters_remaps_and_publishes_clock_and_latched_tf_static() {
    if !uw_netns::run_inside("bag_play_filters_remaps_and_publishes_clock_and_latched_tf_static") {
        return;
    }
    let domain = DOMAIN + 3;
    let dir = join_domain(domain);
    let bag = repo("bags/dive_raw_small.mcap");
    let reader = uw_bag::BagReader::open(&bag).unwrap();
    let options = uw_bag::ReadOptions { topics: Some(vec!["/odom".into()]), ..Default::default() };
    let recorded: Vec<Odometry> = reader.messages(&options).unwrap().map(|m| m.unwrap().decode().unwrap()).collect();
    let info = reader.info().unwrap();
    let (first, last) = (info.start_time.unwrap(), info.end_time.unwrap());
    let mut probe = RosNode::new(&RosArgs::default(), "probe").unwrap();
    let odom = probe.subscribe::<Odometry>("/nav/odom", Qos::Reliable).unwrap();
    let images = probe.subscribe::<Image>("/camera/image_raw", Qos::SensorData).unwrap();
    let clock = probe.subscribe::<Clock>("/clock", Qos::Reliable).unwrap();
    let args = [
        bag.to_str().unwrap(),
        "--topics",
        "/odom",
        "/tf_static",
        "--remap",
        "/odom:=/nav/odom",
        "--rate",
        "2",
        "--clock",
        "50",
        "--delay",
        "3",
        "--linger",
        "3",
    ];
    let mut play = Process::start(&uw_netns::node_exe("bag_play"), &args, &[], domain, dir.path());
    let (mut got, mut ticks, mut frames) = (Vec::new(), Vec::new(), 0);
    let t = Instant::now();
    while play.child.try_wait().unwrap().is_none() {
        assert!(t.elapsed() < Duration::from_secs(60), "bag_play did not finish:\n{}", play.log());
        while let Ok(Some((m, _))) = odom.take() {
            got.push(m);
        }
        while let Ok(Some((c, _))) = clock.take() {
            ticks.push(c.clock.as_nanos());
        }
        while let Ok(Some(_)) = images.take() {
            frames += 1;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(play.wait(Duration::from_secs(5)).success(), "{}", play.log());
    let elapsed = t.elapsed().as_secs_f64();
    assert_eq!(frames, 0, "a filtered-out topic was played");
    assert_eq!(got, recorded, "odometry differs from the bag (or was lost or reordered)");
    assert!(ticks.len() > 20, "{} clock ticks", ticks.len());
    assert!(ticks.windows(2).all(|w| w[0] <= w[1]), "the clock went backwards");
    assert!(ticks.iter().all(|&c| c >= first && c <= last + 1_000_000_000), "clock outside the bag's time");
    // 4 s of bag at rate 2 take about 2 s after the 3 s delay
    let span = (last - first) as f64 / 1e9;
    assert!(elapsed > 3.0 + span / 2.0 - 0.5, "played too fast: {elapsed:.1} s for a {span:.1} s bag at rate 2");
    // /tf_static is latched: a subscriber that joins after the replay still gets it, while
    // bag_play lingers
    let mut play = Process::start(
        &uw_netns::node_exe("bag_play"),
        &[bag.to_str().unwrap(), "--topics", "/tf_static", "--delay", "0", "--linger", "20"],
        &[],
        domain,
        dir.path(),
    );
    std::thread::sleep(Duration::from_secs(4));
    let tf = probe.subscribe::<TFMessage>("/tf_static", Qos::TransientLocal).unwrap();
    let t = Instant::now();
    let latched = loop {
        if let Ok(Some((m, _))) = tf.take() {
            break m;
        }
        play.assert_running();
        assert!(t.elapsed() < Duration::from_secs(15), "no latched /tf_static:\n{}", play.log());
        std::thread::sleep(Duration::from_millis(50));
    };
    let options = uw_bag::ReadOptions { topics: Some(vec!["/tf_static".into()]), ..Default::default() };
    let recorded: TFMessage = reader.messages(&options).unwrap().next().unwrap().unwrap().decode().unwrap();
    assert_eq!(latched, recorded);
    play.stop("TERM", Duration::from_secs(10));
}

/// Every node refuses to start on a params file with an unknown name or a value of the wrong
/// type, naming the parameter (inside the namespace all the same, should it get further).
#[test]
fn nodes_refuse_bad_params_naming_them() {
    if !uw_netns::run_inside("nodes_refuse_bad_params_naming_them") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("bad.yaml");
    let cases = [
        (
            &uw_netns::node_exe("enhance_node"),
            "enhance_node:\n  ros__parameters:\n    clahe_clip: high\n",
            "clahe_clip",
        ),
        (
            &uw_netns::node_exe("keyframe_node"),
            "keyframe_node:\n  ros__parameters:\n    selection:\n      min_translaton: 0.2\n",
            "min_translaton",
        ),
        (
            &uw_netns::node_exe("nerf_node"),
            "nerf_node:\n  ros__parameters:\n    train:\n      seed: -3\n",
            "train.seed",
        ),
        (&uw_netns::node_exe("nerf_node"), "/**:\n  ros__parameters:\n    rerun_save: 5\n", "rerun_save"),
        (
            &uw_netns::node_exe("keyframe_node"),
            "/**:\n  ros__parameters:\n    diagnostics_period_s: -1\n",
            "diagnostics_period_s",
        ),
    ];
    for (exe, yaml, name) in cases {
        std::fs::write(&file, yaml).unwrap();
        let mut p = Process::start(exe, &[], &["--params-file", file.to_str().unwrap()], DOMAIN + 4, dir.path());
        let status = p.wait(Duration::from_secs(20));
        let log = p.log();
        assert!(!status.success(), "{exe} started with {yaml}");
        assert!(log.contains(name), "{exe}: the error does not name {name}:\n{log}");
        assert!(!log.contains("panicked"), "{log}");
    }
}

/// SIGKILL of nerf_node at arbitrary moments while it checkpoints several times a second, in a
/// loop: after every kill the checkpoint on disk loads (the last complete one), and the node
/// restarted on it resumes without manual steps.
#[test]
fn killing_nerf_node_while_it_checkpoints_never_leaves_an_unreadable_model() {
    if !uw_netns::run_inside("killing_nerf_node_while_it_checkpoints_never_leaves_an_unreadable_model") {
        return;
    }
    let domain = DOMAIN + 6;
    let dir = join_domain(domain);
    let params = [
        "-p",
        "checkpoint_interval_s:=0.1",
        "-p",
        "checkpoint_path:=ckpt/nerf.uwnerf",
        "-p",
        "grid.log2_table_size:=17",
        "-p",
        "train.samples_per_step:=4096",
        "-p",
        "render_rate_hz:=0.0",
        "-p",
        "status_rate_hz:=10.0",
    ];
    let start = || Process::start(&uw_netns::node_exe("nerf_node"), &[], &params, domain, dir.path());
    let ckpt = dir.path().join("ckpt/nerf.uwnerf");
    let part = uw_common::fs::part_path(&ckpt);
    let probe = Probe::new();
    let mut nerf = start();
    // first keyframes, until the first checkpoint is there
    keyframes_until_checkpoint(&probe, &mut nerf, &ckpt);
    let (mut last_step, mut mid_write) = (0, 0);
    let mut rng = uw_common::Rng::new(7, 1);
    for round in 0..8 {
        if round % 2 == 0 {
            // while a checkpoint is being written: as soon as its .part file shows, plus 0-20 ms
            let t = Instant::now();
            while !part.exists() {
                assert!(t.elapsed() < Duration::from_secs(30), "round {round}: no checkpoint written:\n{}", nerf.log());
                std::thread::sleep(Duration::from_millis(1));
            }
            std::thread::sleep(Duration::from_millis(rng.below(20)));
        } else {
            std::thread::sleep(Duration::from_millis(300 + rng.below(900)));
        }
        mid_write += part.exists() as usize;
        nerf.stop("KILL", Duration::from_secs(10));
        let model = uw_nerf::Trainer::load(&ckpt)
            .unwrap_or_else(|e| panic!("round {round}: the checkpoint left by the kill does not load: {e}"));
        assert!(model.step_count() >= last_step, "round {round}: the checkpoint went back in time");
        assert!(!model.keyframes().is_empty());
        last_step = model.step_count();
        drop(model);
        nerf = start();
        let t = Instant::now();
        while !nerf.log().contains("resumed from") {
            assert!(t.elapsed() < Duration::from_secs(30), "round {round}: no resume:\n{}", nerf.log());
            nerf.assert_running();
            std::thread::sleep(Duration::from_millis(50));
        }
    }
    eprintln!("8 kills, {mid_write} of them with a checkpoint being written; last checkpoint at step {last_step}");
    assert!(mid_write >= 2, "only {mid_write} kills hit a checkpoint write: the test proves little");
    assert!(nerf.stop("TERM", Duration::from_secs(30)).success(), "{}", nerf.log());
    assert!(uw_nerf::Trainer::load(&ckpt).unwrap().step_count() >= last_step);
}

/// Resident memory of a process, MiB (VmRSS).
fn rss_mib(pid: u32) -> f64 {
    uw_common::proc::status_mib(Some(pid), "VmRSS").unwrap_or(f64::NAN)
}

/// A publisher flooding enhance_node and keyframe_node with 640×480 frames far faster than they
/// can process them (keyframe_node without odometry, so every frame waits in its queue): both
/// keep running, enhance_node keeps publishing, and their memory stays flat (the DDS readers
/// keep the last 5, keyframe_node's waiting queue holds `image_queue` frames).
#[test]
fn flooded_nodes_keep_running_with_flat_memory() {
    if !uw_netns::run_inside("flooded_nodes_keep_running_with_flat_memory") {
        return;
    }
    let domain = DOMAIN + 7;
    let dir = join_domain(domain);
    let mut enhance = Process::start(&uw_netns::node_exe("enhance_node"), &[], &[], domain, dir.path());
    let mut keyframe = Process::start(&uw_netns::node_exe("keyframe_node"), &[], &[], domain, dir.path());
    let mut probe = RosNode::new(&RosArgs::default(), "flood").unwrap();
    let raw = probe.publisher::<Image>("camera/image_raw", Qos::SensorData).unwrap();
    let direct = probe.publisher::<Image>("camera/enhanced", Qos::SensorData).unwrap();
    let out = probe.subscribe::<Image>("camera/enhanced", Qos::SensorData).unwrap();
    let (w, h) = (640u32, 480u32);
    let template = Image {
        header: Header { stamp: Time { sec: 1, nanosec: 0 }, frame_id: "camera_optical_frame".into() },
        width: w,
        height: h,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: w * 3,
        data: (0..w * h * 3).map(|i| (i % 251) as u8).collect(),
    };
    let (mut sent, mut received) = (0u64, 0u64);
    let mut samples = Vec::new();
    // UW_FLOOD_SECONDS lengthens the flood for a manual check (default 20)
    let seconds: u64 = std::env::var("UW_FLOOD_SECONDS").ok().and_then(|s| s.parse().ok()).unwrap_or(20);
    let start = Instant::now();
    let mut next_sample = Duration::from_secs(4);
    while start.elapsed() < Duration::from_secs(seconds) {
        // bursts of 15 frames on each topic, up to 30 times a second (about 250 frames/s reached
        // on 2 cores, 8x a 30 Hz camera; the sender is the limit)
        for _ in 0..15 {
            let mut msg = template.clone();
            msg.header.stamp.sec = sent as i32 + 1;
            let _ = raw.publish(msg.clone());
            // frames sent straight to keyframe_node are marked, to tell them from enhance_node's
            msg.header.stamp.nanosec = 1;
            let _ = direct.publish(msg);
            sent += 1;
        }
        while let Ok(Some((m, _))) = out.take() {
            received += (m.header.stamp.nanosec == 0) as u64;
        }
        if start.elapsed() >= next_sample {
            samples.push((rss_mib(enhance.child.id()), rss_mib(keyframe.child.id())));
            next_sample += Duration::from_secs(4);
        }
        enhance.assert_running();
        keyframe.assert_running();
        std::thread::sleep(Duration::from_millis(33));
    }
    eprintln!(
        "flood: {sent} frames per topic in {seconds} s, {received} enhanced by enhance_node; RSS (enhance, keyframe) MiB every 4 s: {samples:?}"
    );
    assert!(received > 0, "enhance_node published nothing under the flood");
    // growth is measured over the second half (from 12 s in): on a loaded machine (the other
    // suite tests running beside) the nodes were still filling their queues and buffers before
    // (keyframe_node 144 MiB at 4 s, then 259, 257, 250; enhance_node 178, 183, 243, 278). A leak
    // of the frames (0.9 MB each, 250 a second) would grow by gigabytes.
    assert!(samples.len() >= 3, "{samples:?}");
    let (first, last) = (samples[samples.len() / 2], *samples.last().unwrap());
    for (name, a, b) in [("enhance_node", first.0, last.0), ("keyframe_node", first.1, last.1)] {
        assert!(b < a * 1.25 + 30.0, "{name} grew from {a:.0} MiB to {b:.0} MiB under the flood: {samples:?}");
    }
    for p in [&mut enhance, &mut keyframe] {
        assert!(p.stop("TERM", Duration::from_secs(30)).success(), "{}", p.log());
    }
}

/// bag_play replaying the small bundled dive again and again.
fn replay_in_a_loop(domain: u16, dir: &Path) -> Process {
    let bag = repo("bags/dive_raw_small.mcap");
    Process::start(&uw_netns::node_exe("bag_play"), &[bag.to_str().unwrap(), "--loop"], &[], domain, dir)
}

/// Publishes synthetic keyframes to nerf_node until its first checkpoint is at `ckpt`.
fn keyframes_until_checkpoint(probe: &Probe, nerf: &mut Process, ckpt: &Path) {
    let t = Instant::now();
    let mut i = 0;
    while !ckpt.exists() {
        assert!(t.elapsed() < Duration::from_secs(60), "no first checkpoint:\n{}", nerf.log());
        probe.keyframe_out.publish(synthetic_keyframe(i % 4, 0.2 * (i % 4) as f64)).unwrap();
        i += 1;
        std::thread::sleep(Duration::from_millis(300));
        nerf.assert_running();
    }
}

/// Messages per topic our reader gets out of a bag (a `.part` left by a kill is read linearly
/// up to its last complete record), every one decoded as its type; and whether reading stopped
/// at damage.
fn bag_counts(path: &Path) -> (std::collections::BTreeMap<String, usize>, bool) {
    let bag = uw_bag::BagReader::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut counts = std::collections::BTreeMap::new();
    for m in bag.messages(&uw_bag::ReadOptions::default()).unwrap() {
        let Ok(m) = m else { return (counts, true) };
        let ok = match m.channel.type_name.as_str() {
            "sensor_msgs/msg/Image" => m.decode::<Image>().is_ok_and(|i| image_conv::image_to_rgb8(&i).is_ok()),
            "nav_msgs/msg/Odometry" => m.decode::<Odometry>().is_ok(),
            "tf2_msgs/msg/TFMessage" => m.decode::<TFMessage>().is_ok_and(|t| !t.transforms.is_empty()),
            other => panic!("unexpected type {other}"),
        };
        assert!(ok, "{}: a message on {} does not decode", path.display(), m.channel.topic);
        *counts.entry(m.channel.topic.to_string()).or_insert(0) += 1;
    }
    (counts, false)
}

/// The same bag read by the official Python mcap + mcap-ros2-support packages.
fn bag_counts_by_python(path: &Path) -> std::collections::BTreeMap<String, usize> {
    let (python, script) = python_script("read_bag_linear.py");
    let out = std::process::Command::new(python).arg(script).arg(path).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    serde_json::from_value(v["messages"].clone()).unwrap()
}

/// bag_record records a looping replay; one recorder is SIGKILLed, one stopped with SIGTERM.
/// The killed one's `.part` file is readable up to its last flushed chunk, by our reader and by
/// the Python mcap packages alike, with all but the last second of messages; the stopped one's
/// bag is finished (summary, index) under its name.
#[test]
fn bag_record_loses_at_most_the_last_flush_interval_when_killed() {
    if !uw_netns::run_inside("bag_record_loses_at_most_the_last_flush_interval_when_killed") {
        return;
    }
    let domain = DOMAIN + 8;
    let dir = join_domain(domain);
    let record = |out: &str| {
        let args = ["-o", out, "--flush-interval", "0.5", "/camera/image_raw", "/odom", "/tf_static"];
        Process::start(&uw_netns::node_exe("bag_record"), &args, &[], domain, dir.path())
    };
    let mut killed = record("rec/killed.mcap");
    let mut stopped = record("rec/stopped.mcap");
    let mut play = replay_in_a_loop(domain, dir.path());
    let t = Instant::now();
    while !["/camera/image_raw (", "/odom (", "/tf_static ("].iter().all(|t| killed.log().contains(t)) {
        assert!(t.elapsed() < Duration::from_secs(30), "topics not found:\n{}", killed.log());
        killed.assert_running();
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_secs(6));
    killed.stop("KILL", Duration::from_secs(10));
    let part = dir.path().join("rec/killed.mcap.part");
    assert!(!dir.path().join("rec/killed.mcap").exists());
    let (ours, _damaged) = bag_counts(&part);
    eprintln!("killed recorder left {ours:?} in {} bytes", std::fs::metadata(&part).unwrap().len());
    // 6 s of a 10 Hz camera and 50 Hz odometry, less at most the last 0.5 s flush interval
    assert!(ours.get("/camera/image_raw").copied().unwrap_or(0) >= 40, "{ours:?}");
    assert!(ours.get("/odom").copied().unwrap_or(0) >= 200, "{ours:?}");
    assert!(ours.get("/tf_static").is_some_and(|n| *n >= 1), "the latched transform (once per loop) {ours:?}");
    assert_eq!(bag_counts_by_python(&part), ours, "the Python mcap reader disagrees");

    assert!(stopped.stop("TERM", Duration::from_secs(30)).success(), "{}", stopped.log());
    let done = dir.path().join("rec/stopped.mcap");
    assert!(!dir.path().join("rec/stopped.mcap.part").exists());
    assert!(uw_bag::BagReader::open(&done).unwrap().is_indexed(), "a stopped recorder writes the summary");
    let (all, damaged) = bag_counts(&done);
    assert!(!damaged && all["/camera/image_raw"] >= ours["/camera/image_raw"], "{all:?}");
    assert_eq!(bag_counts_by_python(&done), all);
    play.stop("TERM", Duration::from_secs(30));
}

/// A disk that fills up (a small tmpfs): nerf_node's checkpoint fails with a clear error while
/// the node trains on and the previous checkpoint stays whole and loadable; once there is room
/// again the next checkpoint succeeds. bag_record on a full disk stops with an error naming
/// the file and the cause, leaving a bag readable up to its last flushed chunk.
#[test]
fn a_full_disk_gives_clear_errors_and_keeps_the_last_good_files() {
    if !uw_netns::run_inside("a_full_disk_gives_clear_errors_and_keeps_the_last_good_files") {
        return;
    }
    let domain = DOMAIN + 9;
    let dir = join_domain(domain);
    let small = dir.path().join("small");
    uw_netns::mount_small_disk(&small, 24 * 1024).expect("a tmpfs in the test's mount namespace");
    let ckpt = small.join("model/nerf.uwnerf");
    let mut nerf = small_nerf_node(domain, dir.path(), &ckpt.display().to_string(), 0.5, &[]);
    let probe = Probe::new();
    keyframes_until_checkpoint(&probe, &mut nerf, &ckpt);
    // fill the disk to the last byte
    let filler = small.join("filler");
    {
        use std::io::Write;
        let mut f = std::fs::File::create(&filler).unwrap();
        let block = vec![0u8; 64 * 1024];
        let e = loop {
            if let Err(e) = f.write_all(&block) {
                break e;
            }
        };
        assert_eq!(e.raw_os_error(), Some(28), "expected ENOSPC, got {e}");
    }
    let saves = |log: &str| log.matches("checkpoint at step").count();
    let t = Instant::now();
    while !nerf.log().contains("checkpoint failed") {
        assert!(t.elapsed() < Duration::from_secs(30), "no checkpoint failure reported:\n{}", nerf.log());
        nerf.assert_running();
        std::thread::sleep(Duration::from_millis(100));
    }
    let log = nerf.log();
    let line = log.lines().find(|l| l.contains("checkpoint failed")).unwrap();
    assert!(line.contains("No space left on device") && line.contains("nerf.uwnerf"), "unclear error: {line}");
    let kept = uw_nerf::Trainer::load(&ckpt).expect("the previous checkpoint stays whole");
    assert!(!kept.keyframes().is_empty());
    assert!(!uw_common::fs::part_path(&ckpt).exists(), "the failed write's .part file is removed");
    // room again: the next checkpoint succeeds, the node never stopped
    std::fs::remove_file(&filler).unwrap();
    let before = saves(&nerf.log());
    let t = Instant::now();
    while saves(&nerf.log()) <= before {
        assert!(t.elapsed() < Duration::from_secs(30), "no checkpoint after space came back:\n{}", nerf.log());
        nerf.assert_running();
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(uw_nerf::Trainer::load(&ckpt).unwrap().step_count() >= kept.step_count());
    assert!(nerf.stop("TERM", Duration::from_secs(30)).success(), "{}", nerf.log());

    // bag_record onto a 2 MiB disk: the 10 Hz 160×120 camera fills it in about 4 s
    let tiny = dir.path().join("tiny");
    uw_netns::mount_small_disk(&tiny, 2 * 1024).unwrap();
    let out = tiny.join("dive.mcap");
    let args = ["-o", out.to_str().unwrap(), "--flush-interval", "0.2", "--compression", "none", "/camera/image_raw"];
    let mut rec = Process::start(&uw_netns::node_exe("bag_record"), &args, &[], domain, dir.path());
    let mut play = replay_in_a_loop(domain, dir.path());
    let status = rec.wait(Duration::from_secs(60));
    let log = rec.log();
    assert!(!status.success(), "bag_record went on with a full disk:\n{log}");
    assert!(log.contains("No space left on device") && log.contains("dive.mcap.part"), "unclear error:\n{log}");
    let (kept, _) = bag_counts(&uw_common::fs::part_path(&out));
    assert!(kept.get("/camera/image_raw").copied().unwrap_or(0) >= 10, "{kept:?}");
    play.stop("TERM", Duration::from_secs(30));
}

/// kill -9 of each node in turn during a looping replay, each started again at once with the
/// same command: the suite recovers with no manual step. Enhanced frames flow again after
/// enhance_node's restart, keyframes after keyframe_node's (it gets `/tf_static` again from the
/// latched publisher), and nerf_node resumes from a checkpoint at most one interval old and
/// trains on.
#[test]
fn the_suite_recovers_when_each_node_is_killed_and_restarted() {
    if !uw_netns::run_inside("the_suite_recovers_when_each_node_is_killed_and_restarted") {
        return;
    }
    let domain = DOMAIN + 10;
    let dir = join_domain(domain);
    let interval_s = 1.0;
    let start_nerf =
        || small_nerf_node(domain, dir.path(), "model/nerf.uwnerf", interval_s, &["-p", "status_rate_hz:=4.0"]);
    let start = |exe: &str, params: &[&str]| Process::start(exe, &[], params, domain, dir.path());
    let (enhance_exe, keyframe_exe) = (&uw_netns::node_exe("enhance_node"), &uw_netns::node_exe("keyframe_node"));
    let mut enhance = start(enhance_exe, &[]);
    let mut keyframe = start(keyframe_exe, &[]);
    let mut nerf = start_nerf();
    let mut probe = Probe::new();
    let mut play = replay_in_a_loop(domain, dir.path());
    probe.until("the suite running", Duration::from_secs(120), &mut [&mut enhance, &mut keyframe, &mut nerf], |s| {
        s.enhanced > 0 && !s.keyframes.is_empty() && s.status.iter().any(|st| st.iterations > 0)
    });

    enhance.stop("KILL", Duration::from_secs(10));
    let before = probe.seen.enhanced;
    std::thread::sleep(Duration::from_millis(500));
    probe.poll();
    let after_kill = probe.seen.enhanced;
    let mut enhance = start(enhance_exe, &[]);
    probe.until("enhanced frames after enhance_node's restart", Duration::from_secs(60), &mut [&mut enhance], |s| {
        s.enhanced > after_kill + 5
    });
    eprintln!("enhance_node: {before} frames before the kill, {} after its restart", probe.seen.enhanced - after_kill);

    keyframe.stop("KILL", Duration::from_secs(10));
    std::thread::sleep(Duration::from_millis(500));
    probe.poll();
    let keyframes_before = probe.seen.keyframes.len();
    let mut keyframe = start(keyframe_exe, &[]);
    probe.until("keyframes after keyframe_node's restart", Duration::from_secs(60), &mut [&mut keyframe], |s| {
        s.keyframes.len() > keyframes_before
    });

    let ckpt = dir.path().join("model/nerf.uwnerf");
    probe.until("a checkpoint", Duration::from_secs(60), &mut [&mut nerf], |_| ckpt.exists());
    // long enough for several checkpoints: without periodic saving the file would be older
    // than this wait; the margin covers a slow save (fsync) on a loaded machine
    let wait_s = 4.5;
    std::thread::sleep(Duration::from_secs_f64(wait_s));
    nerf.stop("KILL", Duration::from_secs(10));
    let age = std::fs::metadata(&ckpt).unwrap().modified().unwrap().elapsed().unwrap_or_default();
    assert!(
        age.as_secs_f64() < wait_s - 1.0,
        "the checkpoint at the kill was {age:?} old (saved every {interval_s} s)"
    );
    let saved = uw_nerf::Trainer::load(&ckpt).expect("the killed node's checkpoint loads").step_count();
    let restarted = wall_ns();
    let mut nerf = start_nerf();
    let fresh = move |st: &TrainingStatus| st.header.stamp.as_nanos() > restarted;
    probe.until("status after nerf_node's restart", Duration::from_secs(60), &mut [&mut nerf], |s| {
        s.status.iter().any(fresh)
    });
    let resumed_at = probe.seen.status.iter().find(|st| fresh(st)).unwrap().iterations;
    assert!(resumed_at >= saved, "resumed at {resumed_at}, the checkpoint had {saved}");
    probe.until("training after the resume", Duration::from_secs(60), &mut [&mut nerf], |s| {
        s.status.iter().any(|st| fresh(st) && st.iterations > resumed_at)
    });
    for p in [&mut enhance, &mut keyframe, &mut nerf] {
        assert!(p.stop("TERM", Duration::from_secs(30)).success(), "{}", p.log());
    }
    play.stop("TERM", Duration::from_secs(30));
}

/// nerf_node with pose refinement on publishes the correction as `map → odom` on `/tf` and the
/// refined keyframe path in `map` on `nerf/path`, stamped at the newest keyframe.
#[test]
fn nerf_node_publishes_refined_poses_as_map_to_odom_and_a_path() {
    if !uw_netns::run_inside("nerf_node_publishes_refined_poses_as_map_to_odom_and_a_path") {
        return;
    }
    let domain = DOMAIN + 11;
    let dir = join_domain(domain);
    let extra = ["-p", "poses.enabled:=true", "-p", "poses.warmup_steps:=5", "-p", "pose_rate_hz:=5.0"];
    let mut nerf = small_nerf_node(domain, dir.path(), "model/poses.uwnerf", 0.0, &extra);
    let mut node = RosNode::new(&RosArgs::default(), "pose_probe").unwrap();
    let tf = node.subscribe::<TFMessage>("/tf", Qos::Reliable).unwrap();
    let path = node.subscribe::<uw_msgs::Path>("nerf/path", Qos::Reliable).unwrap();
    let keyframes = node.publisher::<Keyframe>("keyframes", Qos::Reliable).unwrap();
    let (mut last_tf, mut last_path) = (None, None);
    let t = Instant::now();
    let mut i = 0u32;
    while last_path.as_ref().is_none_or(|p: &uw_msgs::Path| p.poses.len() < 4) || last_tf.is_none() {
        assert!(t.elapsed() < Duration::from_secs(90), "no map → odom and path of 4 keyframes:\n{}", nerf.log());
        nerf.assert_running();
        // until the node has them (one published before discovery is lost)
        if last_path.as_ref().is_none_or(|p: &uw_msgs::Path| p.poses.len() < 4) {
            keyframes.publish(synthetic_keyframe(i, 0.2 * (i % 4) as f64)).unwrap();
            i += 1;
        }
        std::thread::sleep(Duration::from_millis(200));
        while let Ok(Some((m, _))) = tf.take() {
            last_tf = Some(m);
        }
        while let Ok(Some((m, _))) = path.take() {
            last_path = Some(m);
        }
    }
    let tf = last_tf.unwrap();
    let [edge] = tf.transforms.as_slice() else { panic!("one transform: {tf:?}") };
    assert_eq!((edge.header.frame_id.as_str(), edge.child_frame_id.as_str()), ("map", "odom"));
    let q = &edge.transform.rotation;
    assert!(((q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w).sqrt() - 1.0).abs() < 1e-6);
    let path = last_path.unwrap();
    assert_eq!(path.header.frame_id, "map");
    let stamps: Vec<i32> = path.poses.iter().map(|p| p.header.stamp.sec).collect();
    assert!(stamps.windows(2).all(|w| w[0] < w[1]), "the keyframes in time order: {stamps:?}");
    assert_eq!(edge.header.stamp, path.poses.last().unwrap().header.stamp, "map → odom at the newest keyframe");
    // each refined pose is its keyframe's odometry pose moved by at most the bounds
    for p in &path.poses {
        let refined = pose_to_isometry(&p.pose).unwrap();
        let x = 0.2 * ((p.header.stamp.sec - 100) % 4) as f64;
        assert!((refined.translation.x - x).abs() < 1.0, "{refined:?}");
    }
    assert!(nerf.stop("TERM", Duration::from_secs(60)).success(), "{}", nerf.log());
}
