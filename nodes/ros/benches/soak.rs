//! Sustained load on the camera chain over loopback DDS (in a private network namespace): a
//! 1280×720 rgb8 camera at 30 Hz with camera_info, 60 Hz odometry of a vehicle moving at
//! 0.25 m/s and the camera mount on `/tf_static`, through enhance_node and keyframe_node, for
//! `UW_SOAK_SECONDS` (default 600). Reports, minute by minute: frames sent, enhanced frames
//! received (and the enhance latency p50/p99), keyframes received, and both nodes' RSS; then the
//! nodes' own counters (in, out, rejected, dropped) at shutdown.
//!
//! `cargo build --release --workspace --bins`, then `cargo bench -p uw_ros --bench soak`

use std::collections::HashMap;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use uw_msgs::*;
use uw_netns::Process;
use uw_ros::{Qos, RosArgs, RosNode};

const WIDTH: u32 = 1280;
const HEIGHT: u32 = 720;
const DOMAIN: u16 = 63;

fn wall_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    uw_common::stats::nearest_rank(sorted, p).unwrap_or(f64::NAN)
}

fn rss_mib(p: &Process) -> f64 {
    uw_common::proc::status_mib(Some(p.child.id()), "VmRSS").unwrap_or(f64::NAN)
}

/// A textured seabed-like frame whose pattern shifts with `k` (so frames differ).
fn frame(k: u32) -> Vec<u8> {
    (0..WIDTH * HEIGHT)
        .flat_map(|i| {
            let (x, y) = (i % WIDTH + k * 3, i / WIDTH);
            let v = ((x / 7) ^ (y / 5)) % 64;
            [(20 + v) as u8, (70 + v + (x + y) % 40) as u8, (110 + v / 2 + y % 30) as u8]
        })
        .collect()
}

/// Per-minute figures.
#[derive(Default)]
struct Minute {
    sent: u64,
    latencies: Vec<f64>,
    keyframes: u64,
    rss: Vec<(f64, f64)>,
}

fn main() {
    if let Some(code) = uw_netns::reexec_inside() {
        std::process::exit(code);
    }
    let seconds: f64 = std::env::var("UW_SOAK_SECONDS").ok().and_then(|s| s.parse().ok()).unwrap_or(600.0);
    let dir = tempfile::tempdir().expect("scratch folder");
    let mut enhance = Process::start(&uw_netns::node_exe("enhance_node"), &[], &[], DOMAIN, dir.path());
    let mut keyframe = Process::start(&uw_netns::node_exe("keyframe_node"), &[], &[], DOMAIN, dir.path());
    // SAFETY: set before this process creates its DDS context, on this thread
    unsafe { std::env::set_var("ROS_DOMAIN_ID", DOMAIN.to_string()) };
    let mut probe = RosNode::new(&RosArgs::default(), "soak_probe").expect("probe node");
    let image_out = probe.publisher::<Image>("camera/image_raw", Qos::SensorData).expect("publisher");
    let info_out = probe.publisher::<CameraInfo>("camera/camera_info", Qos::SensorData).expect("publisher");
    let odom_out = probe.publisher::<Odometry>("odom", Qos::Reliable).expect("publisher");
    let tf_out = probe.publisher::<TFMessage>("/tf_static", Qos::TransientLocal).expect("publisher");
    let enhanced = probe.subscribe::<Image>("camera/enhanced", Qos::SensorData).expect("subscription");
    let keyframes = probe.subscribe::<Keyframe>("keyframes", Qos::Reliable).expect("subscription");
    let mount = TransformStamped {
        header: Header { stamp: Time::from_nanos(wall_ns()), frame_id: "base_link".into() },
        child_frame_id: "camera_optical_frame".into(),
        // camera looking down: optical z along base_link -z
        transform: Transform {
            translation: Vector3 { x: 0.2, y: 0.0, z: -0.1 },
            rotation: Quaternion { x: 1.0, y: 0.0, z: 0.0, w: 0.0 },
        },
    };
    tf_out.publish(TFMessage { transforms: vec![mount] }).expect("tf_static");
    let frames: Vec<Vec<u8>> = (0..8).map(frame).collect();
    let info = |stamp: Time| CameraInfo {
        header: Header { stamp, frame_id: "camera_optical_frame".into() },
        width: WIDTH,
        height: HEIGHT,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: [900.0, 0.0, 640.0, 0.0, 900.0, 360.0, 0.0, 0.0, 1.0],
        p: [900.0, 0.0, 640.0, 0.0, 0.0, 900.0, 360.0, 0.0, 0.0, 0.0, 1.0, 0.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        ..Default::default()
    };
    let odom = |stamp: Time, x: f64| Odometry {
        header: Header { stamp, frame_id: "odom".into() },
        child_frame_id: "base_link".into(),
        pose: PoseWithCovariance {
            pose: Pose {
                position: Point { x, y: 0.0, z: -5.0 },
                orientation: Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 },
            },
            covariance: [0.0; 36],
        },
        twist: TwistWithCovariance {
            twist: Twist { linear: Vector3 { x: 0.25, y: 0.0, z: 0.0 }, angular: Vector3::default() },
            covariance: [0.0; 36],
        },
    };
    std::thread::sleep(Duration::from_secs(2)); // discovery

    let tick = Duration::from_secs_f64(1.0 / 60.0);
    let start = Instant::now();
    let mut sent_at: HashMap<u64, Instant> = HashMap::new();
    let mut minutes: Vec<Minute> = vec![Minute::default()];
    let (mut sent_total, mut received_total, mut keyframes_total) = (0u64, 0u64, 0u64);
    let mut next_rss = Duration::from_secs(1);
    let mut k: u64 = 0;
    while start.elapsed().as_secs_f64() < seconds {
        let due = start + tick * k as u32;
        while Instant::now() < due {
            std::thread::sleep(Duration::from_micros(300));
        }
        let minute = (start.elapsed().as_secs() / 60) as usize;
        if minutes.len() <= minute {
            minutes.push(Minute::default());
        }
        let now = wall_ns();
        let x = 0.25 * start.elapsed().as_secs_f64();
        let _ = odom_out.publish(odom(Time::from_nanos(now), x));
        if k % 2 == 1 {
            // the image half a tick before this odometry sample, between two of them
            let stamp = Time::from_nanos(now - 8_000_000);
            let img = Image {
                header: Header { stamp, frame_id: "camera_optical_frame".into() },
                height: HEIGHT,
                width: WIDTH,
                encoding: "rgb8".into(),
                is_bigendian: 0,
                step: WIDTH * 3,
                data: frames[(k / 2) as usize % frames.len()].clone(),
            };
            sent_at.insert(stamp.as_nanos(), Instant::now());
            let _ = info_out.publish(info(stamp));
            let _ = image_out.publish(img);
            minutes[minute].sent += 1;
            sent_total += 1;
        }
        while let Ok(Some((m, _))) = enhanced.take() {
            if let Some(t) = sent_at.remove(&m.header.stamp.as_nanos()) {
                minutes[minute].latencies.push(t.elapsed().as_secs_f64() * 1e3);
                received_total += 1;
            }
        }
        while let Ok(Some(_)) = keyframes.take() {
            minutes[minute].keyframes += 1;
            keyframes_total += 1;
        }
        if start.elapsed() >= next_rss {
            minutes[minute].rss.push((rss_mib(&enhance), rss_mib(&keyframe)));
            next_rss += Duration::from_secs(1);
            enhance.assert_running();
            keyframe.assert_running();
            // frames older than 10 s never came back
            sent_at.retain(|_, t| t.elapsed() < Duration::from_secs(10));
        }
        k += 1;
    }
    let elapsed = start.elapsed().as_secs_f64();
    std::thread::sleep(Duration::from_secs(2));
    while let Ok(Some((m, _))) = enhanced.take() {
        received_total += sent_at.remove(&m.header.stamp.as_nanos()).is_some() as u64;
    }
    println!(
        "soak: {elapsed:.0} s, {sent_total} frames 1280x720 rgb8 sent at 30 Hz, {received_total} enhanced received ({:.1}/s), {keyframes_total} keyframes",
        received_total as f64 / elapsed
    );
    println!(
        "minute  sent  enhanced  p50 ms  p99 ms  keyframes  enhance RSS MiB (mean/max)  keyframe RSS MiB (mean/max)"
    );
    for (i, m) in minutes.iter_mut().enumerate() {
        m.latencies.sort_by(f64::total_cmp);
        let stat = |f: fn(&(f64, f64)) -> f64| {
            let v: Vec<f64> = m.rss.iter().map(f).collect();
            let mean = v.iter().sum::<f64>() / v.len().max(1) as f64;
            (mean, v.iter().copied().fold(f64::NAN, f64::max))
        };
        let (e, kf) = (stat(|r| r.0), stat(|r| r.1));
        println!(
            "{:>6}  {:>4}  {:>8}  {:>6.0}  {:>6.0}  {:>9}  {:>12.0} / {:<12.0}  {:>12.0} / {:<12.0}",
            i + 1,
            m.sent,
            m.latencies.len(),
            percentile(&m.latencies, 0.5),
            percentile(&m.latencies, 0.99),
            m.keyframes,
            e.0,
            e.1,
            kf.0,
            kf.1
        );
    }
    for p in [&mut enhance, &mut keyframe] {
        let _ = p.stop("TERM", Duration::from_secs(30));
        if let Some(line) = p.log().lines().rfind(|l| l.contains("shutting down after")) {
            println!("  {line}");
        }
    }
}
