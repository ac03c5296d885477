//! A long dive replayed fast through the whole suite over loopback DDS (in a private network
//! namespace): `bag_play -r UW_REPLAY_RATE` (default 10) of the bag `UW_REPLAY_BAG` into
//! enhance_node → keyframe_node → nerf_node (its defaults, no checkpoints). Every 10 s of the
//! replay it reports each node's RSS, the keyframes and renders received and nerf_node's
//! training step; at the end the first and last thirds' mean RSS of each node. What the
//! "RSS stays flat over a 30-minute replay at 10×" goal is measured with:
//!
//! ```sh
//! uwrecon synth --out /tmp/survey30.mcap --survey lawnmower --duration 1800 --fps 2 \
//!     --size 160x120 --compressed --leg-length 20
//! cargo build --release --workspace --bins
//! UW_REPLAY_BAG=/tmp/survey30.mcap cargo bench -p uw_ros --bench replay
//! ```
//!
//! (It runs the node binaries of its own profile: `cargo build -p uw_ros --bench replay` runs
//! it against the dev-profile ones.)

use std::time::{Duration, Instant};

use uw_msgs::*;
use uw_netns::Process;
use uw_ros::{Qos, RosArgs, RosNode};

const DOMAIN: u16 = 64;

fn rss_mib(p: &Process) -> f64 {
    uw_common::proc::status_mib(Some(p.child.id()), "VmRSS").unwrap_or(f64::NAN)
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

fn main() {
    if let Some(code) = uw_netns::reexec_inside() {
        std::process::exit(code);
    }
    let bag = std::env::var("UW_REPLAY_BAG").expect("UW_REPLAY_BAG: the bag to replay (see the bench's doc)");
    let rate: f64 = std::env::var("UW_REPLAY_RATE").ok().and_then(|s| s.parse().ok()).unwrap_or(10.0);
    let dir = tempfile::tempdir().expect("scratch folder");
    let exe = uw_netns::node_exe;
    let mut nodes = [
        ("enhance_node", Process::start(&exe("enhance_node"), &[], &[], DOMAIN, dir.path())),
        ("keyframe_node", Process::start(&exe("keyframe_node"), &[], &[], DOMAIN, dir.path())),
        ("nerf_node", Process::start(&exe("nerf_node"), &[], &["-p", "checkpoint_path:="], DOMAIN, dir.path())),
    ];
    // SAFETY: set before this process creates its DDS context, on this thread
    unsafe { std::env::set_var("ROS_DOMAIN_ID", DOMAIN.to_string()) };
    let mut probe = RosNode::new(&RosArgs::default(), "replay_probe").expect("probe node");
    let keyframes = probe.subscribe::<Keyframe>("keyframes", Qos::Reliable).expect("subscription");
    let renders = probe.subscribe::<Image>("nerf/render", Qos::SensorData).expect("subscription");
    let status = probe.subscribe::<TrainingStatus>("nerf/status", Qos::Reliable).expect("subscription");
    let rate_arg = rate.to_string();
    let mut play =
        Process::start(&exe("bag_play"), &[bag.as_str(), "--rate", &rate_arg, "--delay", "3"], &[], DOMAIN, dir.path());
    println!("replaying {bag} at {rate}x; every 10 s: RSS MiB of enhance_node, keyframe_node, nerf_node");
    println!(
        "{:>6} {:>9} {:>9} {:>9} {:>10} {:>8} {:>8}",
        "s", "enhance", "keyframe", "nerf", "keyframes", "renders", "step"
    );
    let start = Instant::now();
    let (mut kf_count, mut render_count, mut step) = (0u64, 0u64, 0u64);
    let mut samples: Vec<[f64; 3]> = Vec::new();
    let mut next = Duration::from_secs(10);
    while play.child.try_wait().ok().flatten().is_none() {
        while let Ok(Some(_)) = keyframes.take() {
            kf_count += 1;
        }
        while let Ok(Some(_)) = renders.take() {
            render_count += 1;
        }
        while let Ok(Some((s, _))) = status.take() {
            step = s.iterations;
        }
        for (name, p) in nodes.iter_mut() {
            assert!(p.child.try_wait().ok().flatten().is_none(), "{name} stopped:\n{}", p.log());
        }
        if start.elapsed() >= next {
            let rss = [rss_mib(&nodes[0].1), rss_mib(&nodes[1].1), rss_mib(&nodes[2].1)];
            println!(
                "{:>6.0} {:>9.1} {:>9.1} {:>9.1} {kf_count:>10} {render_count:>8} {step:>8}",
                start.elapsed().as_secs_f64(),
                rss[0],
                rss[1],
                rss[2]
            );
            samples.push(rss);
            next += Duration::from_secs(10);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let third = (samples.len() / 3).max(1);
    for (i, (name, _)) in nodes.iter().enumerate() {
        let column: Vec<f64> = samples.iter().map(|s| s[i]).collect();
        let (first, last) =
            (mean(&column[..third.min(column.len())]), mean(&column[column.len().saturating_sub(third)..]));
        println!(
            "{name}: mean RSS {first:.1} MiB over the first third, {last:.1} MiB over the last ({:+.1} %)",
            (last / first - 1.0) * 100.0
        );
    }
    for (name, p) in nodes.iter_mut() {
        let ok = p.stop("TERM", Duration::from_secs(60)).success();
        let summary = p.log().lines().rfind(|l| l.contains("shutting down")).unwrap_or("").to_string();
        println!("{name}: {} {summary}", if ok { "stopped cleanly" } else { "did not stop cleanly" });
    }
}
