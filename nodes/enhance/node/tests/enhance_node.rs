//! enhance_node over real DDS, in a private network namespace: a frame published to it comes
//! back enhanced with its header; undecodable frames (junk, a sequence length beyond the payload),
//! frames with an impossible size and a publisher of another type on the topic do not stop it;
//! SIGTERM stops it cleanly.
use std::process::Command;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use uw_msgs::{Header, Image, Time, TrainingStatus};
use uw_ros::{Qos, RosArgs, RosNode};

/// Bytes that claim to be a sensor_msgs/Image but are not a valid one.
#[derive(Serialize, Deserialize)]
struct NotAnImage {
    junk: u32,
}

uw_msgs::ros_message!(NotAnImage, "sensor_msgs/msg/Image", "uint32 junk\n", []);

/// A valid start of a sensor_msgs/Image whose `data` sequence claims 2^31 bytes that are not
/// in the payload.
#[derive(Debug, Serialize, Deserialize)]
struct LyingImage {
    header: Header,
    height: u32,
    width: u32,
    encoding: String,
    is_bigendian: u8,
    step: u32,
    data_len: u32,
}

uw_msgs::ros_message!(LyingImage, "sensor_msgs/msg/Image", "", []);

fn frame(k: i32) -> Image {
    let (w, h) = (64u32, 48u32);
    let data = (0..w * h).flat_map(|i| [20 + (i % 30) as u8, 90 + (i % 50) as u8, 110 + (i % 40) as u8]).collect();
    Image {
        header: Header { stamp: Time { sec: k, nanosec: 7 }, frame_id: "camera_optical_frame".into() },
        height: h,
        width: w,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: w * 3,
        data,
    }
}

#[test]
fn enhances_frames_and_survives_bad_ones() {
    if !uw_netns::run_inside("enhances_frames_and_survives_bad_ones") {
        return;
    }
    // SAFETY: single-threaded at this point; the variable is read by the DDS context below
    unsafe { std::env::set_var("ROS_DOMAIN_ID", "17") };
    let mut child = uw_netns::spawn_node(
        env!("CARGO_BIN_EXE_enhance_node"),
        &["-r", "__ns:=/rov", "-p", "clahe_tiles:=[4, 4]"],
        17,
    );
    let args = RosArgs { namespace: Some("/rov".into()), ..Default::default() };
    let mut probe = RosNode::new(&args, "probe").unwrap();
    let input = probe.publisher::<Image>("camera/image_raw", Qos::SensorData).unwrap();
    let junk = probe.publisher::<NotAnImage>("camera/image_raw", Qos::SensorData).unwrap();
    let lying = probe.publisher::<LyingImage>("camera/image_raw", Qos::SensorData).unwrap();
    let output = probe.subscribe::<Image>("camera/enhanced", Qos::SensorData).unwrap();
    // another participant publishes a different type on the same topic: DDS must not match it
    let mut other = RosNode::new(&args, "other_type").unwrap();
    let status_on_images = other.publisher::<TrainingStatus>("camera/image_raw", Qos::SensorData).unwrap();
    let start = Instant::now();
    let mut got = Vec::new();
    let mut k = 0;
    while got.len() < 3 && start.elapsed() < Duration::from_secs(60) {
        k += 1;
        // bad input first: undecodable bytes, then a valid message with an impossible step
        let _ = junk.publish(NotAnImage { junk: 0xDEAD_BEEF });
        let _ = status_on_images.publish(TrainingStatus { iterations: 5, ..Default::default() });
        let _ = lying.publish(LyingImage {
            header: Header { stamp: Time { sec: -k, nanosec: 0 }, frame_id: "x".into() },
            height: 480,
            width: 640,
            encoding: "rgb8".into(),
            is_bigendian: 0,
            step: 1920,
            data_len: 0x8000_0000,
        });
        let mut bad = frame(-k);
        bad.step = 10;
        let _ = input.publish(bad);
        let _ = input.publish(frame(k));
        std::thread::sleep(Duration::from_millis(100));
        while let Ok(Some((msg, _))) = output.take() {
            got.push(msg);
        }
        assert!(child.try_wait().unwrap().is_none(), "enhance_node exited");
    }
    assert!(got.len() >= 3, "no enhanced frames after {k} published");
    for msg in &got {
        assert!(msg.header.stamp.sec > 0, "an invalid frame came out: {:?}", msg.header);
        assert_eq!(msg.header.frame_id, "camera_optical_frame");
        assert_eq!((msg.width, msg.height, msg.encoding.as_str(), msg.step), (64, 48, "rgb8", 192));
        let input = frame(msg.header.stamp.sec);
        assert_ne!(msg.data, input.data, "output equals input");
    }
    // SIGTERM: clean exit
    let pid = child.id().to_string();
    assert!(Command::new("kill").args(["-TERM", &pid]).status().unwrap().success());
    let t = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(t.elapsed() < Duration::from_secs(15), "enhance_node ignored SIGTERM");
        std::thread::sleep(Duration::from_millis(50));
    };
    let out = child.wait_with_output().unwrap();
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(status.success(), "exit {status}: {log}");
    assert!(log.contains("rejected"), "{log}");
    // "shutting down after N frames in, M out, R rejected"
    let summary =
        log.lines().find(|l| l.contains("shutting down after")).unwrap_or_else(|| panic!("no summary: {log}"));
    let rejected: u64 =
        summary.split(" rejected").next().and_then(|s| s.rsplit(' ').next()).and_then(|n| n.parse().ok()).unwrap_or(0);
    assert!(rejected > 0, "bad frames were not counted: {log}");
}
