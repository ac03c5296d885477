//! keyframe_node over real DDS, in a private network namespace: from odometry, the static
//! camera mount, camera_info and images it publishes keyframes with the right camera poses and
//! a path; images wait for camera_info and the mount, images older than the odometry and bad
//! odometry are refused (logged once, counted) while it keeps running; SIGTERM stops it.
use std::process::Command;
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use uw_msgs::geometry::{isometry_to_pose, isometry_to_transform, pose_to_isometry};
use uw_msgs::*;
use uw_ros::{Qos, RosArgs, RosNode};

const T0: u64 = 1_000_000_000_000;

/// The vehicle moves along +x at 1 m/s with a slow yaw.
fn base_at(t_ns: u64) -> Isometry3<f64> {
    let t = (t_ns - T0) as f64 * 1e-9;
    Isometry3::from_parts(Translation3::new(t, 0.1 * t, 2.0), UnitQuaternion::from_euler_angles(0.0, 0.0, 0.05 * t))
}

fn mount() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.4, 0.0, -0.2),
        UnitQuaternion::from_euler_angles(-2.4, 0.0, -std::f64::consts::FRAC_PI_2),
    )
}

fn image(k: u64, stamp: u64) -> Image {
    let (w, h) = (48u32, 32u32);
    let data = (0..w * h).flat_map(|i| {
        let v = (((i % w) as u64 * 13 + (i / w) as u64 * 7 + k * 5) % 200) as u8 + 20;
        [v, v / 2 + 40, 255 - v]
    });
    Image {
        header: Header { stamp: Time::from_nanos(stamp), frame_id: "camera_optical_frame".into() },
        height: h,
        width: w,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: w * 3,
        data: data.collect(),
    }
}

#[test]
fn publishes_keyframes_with_poses() {
    if !uw_netns::run_inside("publishes_keyframes_with_poses") {
        return;
    }
    let mut child = uw_netns::spawn_node(
        env!("CARGO_BIN_EXE_keyframe_node"),
        &["-p", "selection.min_translation:=0.3", "-p", "selection.window:=1"],
        23,
    );
    // SAFETY: set before this process creates its DDS context; no other thread reads it
    unsafe { std::env::set_var("ROS_DOMAIN_ID", "23") };
    let mut probe = RosNode::new(&RosArgs::default(), "probe").unwrap();
    let tf_pub = probe.publisher::<TFMessage>("/tf_static", Qos::TransientLocal).unwrap();
    let odom_pub = probe.publisher::<Odometry>("odom", Qos::SensorData).unwrap();
    let info_pub = probe.publisher::<CameraInfo>("camera/camera_info", Qos::SensorData).unwrap();
    let img_pub = probe.publisher::<Image>("camera/enhanced", Qos::SensorData).unwrap();
    let kf_sub = probe.subscribe::<Keyframe>("keyframes", Qos::Reliable).unwrap();
    let path_sub = probe.subscribe::<Path>("keyframes/path", Qos::Reliable).unwrap();
    // images before any odometry, camera_info or mount: they wait, then are refused (too old)
    std::thread::sleep(Duration::from_millis(500));
    for j in 0..3 {
        let _ = img_pub.publish(image(1000 + j, T0 - 1_000_000_000 + j * 100_000_000));
        std::thread::sleep(Duration::from_millis(20));
    }
    let static_mount = TFMessage {
        transforms: vec![TransformStamped {
            header: Header { stamp: Time::from_nanos(T0), frame_id: "base_link".into() },
            child_frame_id: "camera_optical_frame".into(),
            transform: isometry_to_transform(&mount()),
        }],
    };
    let mut got: Vec<Keyframe> = Vec::new();
    let mut path_len = 0;
    let start = Instant::now();
    let mut odom_t = T0;
    let mut k = 0u64;
    while (got.len() < 4 || path_len < 4) && start.elapsed() < Duration::from_secs(60) {
        // 0.1 s of dive per 50 ms: odometry every 20 ms of dive time, ahead of the image
        let img_t = T0 + 200_000_000 + k * 100_000_000;
        while odom_t <= img_t + 100_000_000 {
            let mut o = Odometry { child_frame_id: "base_link".into(), ..Default::default() };
            o.header = Header { stamp: Time::from_nanos(odom_t), frame_id: "odom".into() };
            o.pose.pose = isometry_to_pose(&base_at(odom_t));
            let _ = odom_pub.publish(o);
            odom_t += 20_000_000;
            std::thread::sleep(Duration::from_millis(2));
        }
        if k % 10 == 5 {
            // bad odometry: NaN position, and a stamp going backwards
            let mut o = Odometry { child_frame_id: "base_link".into(), ..Default::default() };
            o.header.stamp = Time::from_nanos(odom_t);
            o.pose.pose.position.x = f64::NAN;
            let _ = odom_pub.publish(o.clone());
            o.pose.pose.position.x = 0.0;
            o.header.stamp = Time::from_nanos(T0);
            let _ = odom_pub.publish(o);
        }
        // camera_info from the 3rd image on, the mount (/tf_static, transient local) from the 6th:
        // until then images wait in the node's queue
        if k >= 2 {
            let _ = info_pub.publish(CameraInfo::pinhole(Header::default(), 48, 32, 40.0, 40.0, 24.0, 16.0));
        }
        if k == 5 {
            tf_pub.publish(static_mount.clone()).unwrap();
        }
        let _ = img_pub.publish(image(k, img_t));
        k += 1;
        std::thread::sleep(Duration::from_millis(30));
        while let Ok(Some((kf, _))) = kf_sub.take() {
            got.push(kf);
        }
        while let Ok(Some((p, _))) = path_sub.take() {
            path_len = path_len.max(p.poses.len());
        }
        assert!(child.try_wait().unwrap().is_none(), "keyframe_node exited");
    }
    assert!(got.len() >= 4 && path_len >= 4, "{} keyframes, path of {path_len}, after {k} images", got.len());
    for (i, kf) in got.iter().enumerate() {
        assert_eq!(kf.index as usize, i, "keyframes numbered in order");
        assert_eq!(kf.header.frame_id, "odom");
        assert_eq!((kf.image.width, kf.image.height), (48, 32));
        assert_eq!(kf.camera_info.k[0], 40.0);
        let want = base_at(kf.header.stamp.as_nanos()) * mount();
        let have = pose_to_isometry(&kf.camera_pose).unwrap();
        let err = (want.to_homogeneous() - have.to_homogeneous()).norm();
        assert!(err < 1e-6, "keyframe {i}: pose off by {err}");
        assert!(kf.sharpness > 0.0);
    }
    for w in got.windows(2) {
        let (a, b) = (pose_to_isometry(&w[0].camera_pose).unwrap(), pose_to_isometry(&w[1].camera_pose).unwrap());
        assert!((a.translation.vector - b.translation.vector).norm() >= 0.3 - 1e-9);
    }
    assert!(Command::new("kill").args(["-TERM", &child.id().to_string()]).status().unwrap().success());
    let t = Instant::now();
    while child.try_wait().unwrap().is_none() {
        assert!(t.elapsed() < Duration::from_secs(15), "keyframe_node ignored SIGTERM");
        std::thread::sleep(Duration::from_millis(50));
    }
    let out = child.wait_with_output().unwrap();
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{log}");
    assert!(log.contains("odometry rejected"), "bad odometry not reported: {log}");
    assert!(log.contains("image without pose"), "images older than the odometry not reported: {log}");
    let warnings = log.lines().filter(|l| l.contains("WARN") && l.contains("odometry rejected")).count();
    assert_eq!(warnings, 1, "logged once, then counted: {log}");
    // the images that waited for camera_info and the mount were used: the first keyframe is early
    assert!(got[0].header.stamp.as_nanos() < T0 + 700_000_000, "first keyframe at {:?}", got[0].header.stamp);
}
