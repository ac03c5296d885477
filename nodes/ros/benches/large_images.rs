//! Large frames through enhance_node over loopback DDS (in a private network namespace):
//! 1280×720 rgb8 `sensor_msgs/Image` published at 30 Hz on `camera/image_raw`, received back on
//! `camera/enhanced`. Reports frames sent and received, the received rate and the end-to-end
//! latency (publish → receive of the enhanced frame: p50, p99, max), twice: with the
//! enhancement stages off (what DDS transport and image conversion cost) and with the full
//! chain (defaults). `UW_BENCH_SECONDS` sets the measured time per run (default 20).
//!
//! `cargo build --release --workspace --bins`, then `cargo bench -p uw_ros --bench large_images`

use std::collections::HashMap;
use std::time::{Duration, Instant};

use uw_msgs::{Header, Image, Time};
use uw_netns::Process;
use uw_ros::{Qos, RosArgs, RosNode};

const WIDTH: u32 = 1280;
const HEIGHT: u32 = 720;
const RATE_HZ: f64 = 30.0;

fn frame(k: u32) -> Image {
    let data = (0..WIDTH * HEIGHT)
        .flat_map(|i| {
            let (x, y) = (i % WIDTH, i / WIDTH);
            [(20 + x % 60) as u8, (70 + (x + y) % 90) as u8, (100 + y % 80) as u8]
        })
        .collect();
    Image {
        header: Header { stamp: Time { sec: k as i32, nanosec: 0 }, frame_id: "camera_optical_frame".into() },
        height: HEIGHT,
        width: WIDTH,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: WIDTH * 3,
        data,
    }
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    uw_common::stats::nearest_rank(sorted, p).unwrap_or(f64::NAN)
}

fn run(label: &str, params: &[&str], domain: u16, seconds: f64) {
    let dir = std::env::temp_dir();
    let mut node = Process::start(&uw_netns::node_exe("enhance_node"), &[], params, domain, &dir);
    // SAFETY: the probe's DDS context is created right after, on this thread
    unsafe { std::env::set_var("ROS_DOMAIN_ID", domain.to_string()) };
    let mut probe = RosNode::new(&RosArgs::default(), "bench_probe").expect("probe node");
    let input = probe.publisher::<Image>("camera/image_raw", Qos::SensorData).expect("publisher");
    let output = probe.subscribe::<Image>("camera/enhanced", Qos::SensorData).expect("subscription");
    let template = frame(0);
    let period = Duration::from_secs_f64(1.0 / RATE_HZ);

    // warm-up: until frames come back (discovery, first allocations)
    let t = Instant::now();
    let mut k = 0u32;
    'warm: loop {
        assert!(t.elapsed() < Duration::from_secs(30), "no frame came back:\n{}", node.log());
        node.assert_running();
        let mut msg = template.clone();
        msg.header.stamp.sec = k as i32;
        let _ = input.publish(msg);
        k += 1;
        let until = Instant::now() + period;
        while Instant::now() < until {
            if let Ok(Some(_)) = output.take() {
                break 'warm;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    std::thread::sleep(Duration::from_secs(1));
    while let Ok(Some(_)) = output.take() {}

    let first = 1_000_000u32;
    let frames = (seconds * RATE_HZ) as u32;
    let mut sent_at: HashMap<u32, Instant> = HashMap::new();
    let mut latencies = Vec::new();
    let start = Instant::now();
    let take = |latencies: &mut Vec<f64>, sent_at: &HashMap<u32, Instant>| {
        while let Ok(Some((msg, _))) = output.take() {
            if let Some(t) = sent_at.get(&(msg.header.stamp.sec as u32)) {
                latencies.push(t.elapsed().as_secs_f64() * 1e3);
            }
        }
    };
    for i in 0..frames {
        let due = start + period * i;
        while Instant::now() < due {
            take(&mut latencies, &sent_at);
            std::thread::sleep(Duration::from_micros(500));
        }
        let mut msg = template.clone();
        msg.header.stamp.sec = (first + i) as i32;
        sent_at.insert(first + i, Instant::now());
        let _ = input.publish(msg);
    }
    let sending = start.elapsed().as_secs_f64();
    let drain = Instant::now();
    while drain.elapsed() < Duration::from_secs(3) {
        take(&mut latencies, &sent_at);
        std::thread::sleep(Duration::from_millis(1));
    }
    node.assert_running();
    let _ = node.stop("TERM", Duration::from_secs(20));
    latencies.sort_by(f64::total_cmp);
    let received = latencies.len();
    println!(
        "{label}: sent {frames} frames 1280x720 rgb8 at {RATE_HZ} Hz in {sending:.1} s, received {received} ({} lost, {:.1} frames/s); latency p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms",
        frames as usize - received,
        received as f64 / sending,
        percentile(&latencies, 0.5),
        percentile(&latencies, 0.99),
        latencies.last().copied().unwrap_or(f64::NAN),
    );
    let summary = node.log().lines().filter(|l| l.contains("shutting down after")).collect::<Vec<_>>().join("\n");
    println!("  enhance_node: {summary}");
}

fn main() {
    if let Some(code) = uw_netns::reexec_inside() {
        std::process::exit(code);
    }
    let seconds: f64 = std::env::var("UW_BENCH_SECONDS").ok().and_then(|s| s.parse().ok()).unwrap_or(20.0);
    let off = ["-p", "color_correction:=false", "-p", "clahe:=false", "-p", "retinex:=false", "-p", "temporal:=false"];
    run("transport (enhancement off)", &off, 61, seconds);
    run("full chain (defaults)", &[], 62, seconds);
}
