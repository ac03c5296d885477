//! Interop with real third-party tools: the official Python `mcap` + `mcap-ros2-support`
//! packages and `rosbags` read our bags field by field, and we read theirs.
use std::ffi::OsStr;

use uw_bag::{BagReader, BagWriter, ReadOptions, TopicQos, WriterOptions};
use uw_msgs::*;
use uw_tests::{json_diff, message_to_json, run_python};

fn header(sec: i32, frame: &str) -> Header {
    Header { stamp: Time { sec, nanosec: 250 }, frame_id: frame.into() }
}

/// Writes expected.json: our reading of the bag, in log-time order.
fn dump_expected(bag: &std::path::Path, out: &std::path::Path) {
    let reader = BagReader::open(bag).unwrap();
    let list: Vec<serde_json::Value> = reader
        .messages(&ReadOptions::default())
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            serde_json::json!({
                "topic": m.channel.topic,
                "type": m.channel.type_name,
                "log_time": m.log_time,
                "message": message_to_json(&m).unwrap(),
            })
        })
        .collect();
    std::fs::write(out, serde_json::to_vec(&list).unwrap()).unwrap();
}

#[test]
fn python_decodes_every_type_we_write() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("ours.mcap");
    let mut w = BagWriter::create(&bag, &WriterOptions::default()).unwrap();
    let image = Image {
        header: header(1, "camera_optical_frame"),
        height: 2,
        width: 3,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: 9,
        data: (0..18).collect(),
    };
    let info = CameraInfo::pinhole(header(1, "camera_optical_frame"), 640, 480, 500.5, 501.25, 320.0, 240.0);
    let pose = Pose {
        position: Point { x: 1.5, y: -2.0, z: 3.25 },
        orientation: Quaternion { x: 0.0, y: 0.0, z: 0.6, w: 0.8 },
    };
    let mut odom = Odometry { header: header(2, "odom"), child_frame_id: "base_link".into(), ..Default::default() };
    odom.pose.pose = pose;
    for (i, c) in odom.pose.covariance.iter_mut().enumerate() {
        *c = i as f64 * 0.125;
    }
    odom.twist.twist.linear.x = 0.25;
    odom.twist.covariance[35] = 9.0;
    let tf = TFMessage {
        transforms: vec![TransformStamped {
            header: header(0, "base_link"),
            child_frame_id: "camera_optical_frame".into(),
            transform: Transform {
                translation: Vector3 { x: 0.4, y: 0.0, z: -0.2 },
                rotation: Quaternion { x: 0.5, y: -0.5, z: 0.5, w: -0.5 },
            },
        }],
    };
    let compressed = uw_msgs::image_conv::rgb8_to_compressed(
        &image::RgbImage::from_fn(4, 4, |x, y| image::Rgb([x as u8 * 60, y as u8 * 60, 100])),
        uw_msgs::image_conv::Codec::Png,
        header(3, "camera_optical_frame"),
    )
    .unwrap();
    let keyframe = Keyframe {
        header: header(4, "odom"),
        image: image.clone(),
        camera_info: info.clone(),
        camera_pose: pose,
        sharpness: 123.5,
        score: 0.75,
        index: 7,
        camera_pose_covariance: std::array::from_fn(|i| if i % 7 == 0 { 0.0025 * (i / 7 + 1) as f64 } else { 0.0 }),
    };
    let status = TrainingStatus {
        header: header(5, "odom"),
        iterations: 12345,
        loss: 0.0125,
        psnr: 24.5,
        keyframes: 9,
        samples_per_second: 1.5e6,
        backend: "cpu".into(),
    };
    w.add_topic::<Image>("/camera/image_raw", TopicQos::SensorData).unwrap();
    w.add_topic::<CompressedImage>("/camera/image_raw/compressed", TopicQos::SensorData).unwrap();
    w.add_topic::<CameraInfo>("/camera/camera_info", TopicQos::SensorData).unwrap();
    w.add_topic::<Odometry>("/odom", TopicQos::Reliable).unwrap();
    w.add_topic::<TFMessage>("/tf_static", TopicQos::TransientLocal).unwrap();
    w.add_topic::<PoseStamped>("/nerf/render_request", TopicQos::Reliable).unwrap();
    w.add_topic::<Keyframe>("/keyframes", TopicQos::Reliable).unwrap();
    w.add_topic::<TrainingStatus>("/nerf/status", TopicQos::Reliable).unwrap();
    w.add_topic::<DiagnosticArray>("/diagnostics", TopicQos::Reliable).unwrap();
    w.add_topic::<Clock>("/clock", TopicQos::Reliable).unwrap();
    w.add_topic::<PointCloud2>("/nerf/points", TopicQos::SensorData).unwrap();
    w.write("/tf_static", 10, &tf).unwrap();
    w.write("/camera/image_raw", 20, &image).unwrap();
    w.write("/camera/image_raw/compressed", 25, &compressed).unwrap();
    w.write("/camera/camera_info", 30, &info).unwrap();
    w.write("/odom", 40, &odom).unwrap();
    w.write("/nerf/render_request", 50, &PoseStamped { header: header(6, "odom"), pose }).unwrap();
    w.write("/keyframes", 60, &keyframe).unwrap();
    w.write("/nerf/status", 70, &status).unwrap();
    let diagnostics = DiagnosticArray {
        header: header(7, ""),
        status: vec![DiagnosticStatus {
            level: DiagnosticStatus::LEVEL_WARN,
            name: "nerf_node".into(),
            message: "2 keyframes rejected".into(),
            hardware_id: "cpu".into(),
            values: vec![
                KeyValue { key: "rate_in_hz".into(), value: "4.5".into() },
                KeyValue { key: "rejected".into(), value: "2".into() },
            ],
        }],
    };
    w.write("/diagnostics", 80, &diagnostics).unwrap();
    w.write("/clock", 90, &Clock { clock: Time { sec: 8, nanosec: 5 } }).unwrap();
    let cloud = PointCloud2::xyz_rgb(header(9, "odom"), &[([1.0, -2.5, 3.25], [255, 128, 0]), ([0.0; 3], [1, 2, 3])]);
    w.write("/nerf/points", 100, &cloud).unwrap();
    w.finish().unwrap();
    let expected = dir.path().join("expected.json");
    dump_expected(&bag, &expected);
    let out = run_python("check_our_bag.py", &[bag.as_os_str(), expected.as_os_str()]);
    assert!(String::from_utf8_lossy(&out.stdout).contains("ok: 11 messages"));
}

#[test]
fn python_decodes_a_synthetic_dive() {
    let dir = tempfile::tempdir().unwrap();
    for compressed in [false, true] {
        let bag = dir.path().join(format!("dive_{compressed}.mcap"));
        let config =
            uwrecon::synth::SynthConfig { width: 48, height: 32, duration: 1.0, compressed, ..Default::default() };
        uwrecon::synth::write_dive(&config, &bag).unwrap();
        let expected = dir.path().join("expected.json");
        dump_expected(&bag, &expected);
        run_python("check_our_bag.py", &[bag.as_os_str(), expected.as_os_str()]);
    }
}

#[test]
fn we_read_a_bag_written_by_mcap_ros2_with_real_definitions() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("theirs.mcap");
    let out = run_python("write_bag.py", &[bag.as_os_str()]);
    let expected: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).unwrap();
    let reader = BagReader::open(&bag).unwrap();
    let got: Vec<_> = reader.messages(&ReadOptions::default()).unwrap().map(|m| m.unwrap()).collect();
    assert_eq!(got.len(), expected.len());
    for (m, e) in got.iter().zip(&expected) {
        assert_eq!(m.channel.topic, e["topic"].as_str().unwrap());
        assert_eq!(m.channel.type_name, e["type"].as_str().unwrap());
        assert_eq!(m.log_time, e["log_time"].as_u64().unwrap());
        let ours = message_to_json(m).unwrap();
        if let Some(d) = json_diff(&ours, &e["message"], "$") {
            panic!("{}: {d}", m.channel.topic);
        }
    }
    // and the image in it converts (bgr8 with 1 byte of row padding)
    let img: Image = got[0].decode().unwrap();
    let rgb = uw_msgs::image_conv::image_to_rgb8(&img).unwrap();
    assert_eq!(&rgb.as_raw()[..3], &[2, 1, 0]);
}

#[test]
fn definitions_equal_rosbags_generated_ros2_definitions() {
    let ours: Vec<(&str, String)> = vec![
        (Time::ROS_NAME, Time::definition()),
        (Header::ROS_NAME, Header::definition()),
        (Image::ROS_NAME, Image::definition()),
        (CompressedImage::ROS_NAME, CompressedImage::definition()),
        (CameraInfo::ROS_NAME, CameraInfo::definition()),
        (RegionOfInterest::ROS_NAME, RegionOfInterest::definition()),
        (Point::ROS_NAME, Point::definition()),
        (Vector3::ROS_NAME, Vector3::definition()),
        (Quaternion::ROS_NAME, Quaternion::definition()),
        (Pose::ROS_NAME, Pose::definition()),
        (PoseStamped::ROS_NAME, PoseStamped::definition()),
        (PoseWithCovariance::ROS_NAME, PoseWithCovariance::definition()),
        (Twist::ROS_NAME, Twist::definition()),
        (TwistWithCovariance::ROS_NAME, TwistWithCovariance::definition()),
        (Transform::ROS_NAME, Transform::definition()),
        (TransformStamped::ROS_NAME, TransformStamped::definition()),
        (Odometry::ROS_NAME, Odometry::definition()),
        (TFMessage::ROS_NAME, TFMessage::definition()),
        (Path::ROS_NAME, Path::definition()),
        (Clock::ROS_NAME, Clock::definition()),
        (KeyValue::ROS_NAME, KeyValue::definition()),
        (DiagnosticStatus::ROS_NAME, DiagnosticStatus::definition()),
        (DiagnosticArray::ROS_NAME, DiagnosticArray::definition()),
        (PointField::ROS_NAME, PointField::definition()),
        (PointCloud2::ROS_NAME, PointCloud2::definition()),
    ];
    let names: Vec<&OsStr> = ours.iter().map(|(n, _)| OsStr::new(*n)).collect();
    let out = run_python("msgdefs.py", &names);
    let theirs: serde_json::Map<String, serde_json::Value> = serde_json::from_slice(&out.stdout).unwrap();
    for (name, def) in &ours {
        assert_eq!(def.trim_end(), theirs[*name].as_str().unwrap().trim_end(), "{name}");
    }
}

/// `uwrecon run`'s recording, read back by the rerun SDK: every part of the list is
/// there, with the right axes, and the keyframe cameras sit where transforms.json says.
#[test]
fn rerun_sdk_reads_the_run_recording() {
    let dir = tempfile::tempdir().unwrap();
    // bags/dive_raw_small.mcap remade with its ground truth beside it (not committed), so that
    // the restoration against the truth is recorded too
    let bag = dir.path().join("dive_raw_small.mcap");
    let synth = uwrecon::synth::SynthConfig { seed: 2, duration: 4.0, width: 160, height: 120, ..Default::default() };
    uwrecon::synth::write_dive(&synth, &bag).unwrap();
    let out = dir.path().join("run");
    let mut config = uwrecon::run::RunConfig::default();
    // a small model: the debug build trains it in seconds
    config.nerf.grid.levels = 8;
    config.nerf.grid.log2_table_size = 15;
    config.nerf.train.samples_per_step = 8192;
    config.nerf.train.min_rays_per_step = 256;
    let opts = uwrecon::run::RunOptions {
        config,
        budget: uwrecon::nerf::Budget::Steps(20),
        // few renders: a barely trained model marches the whole visibility range
        holdout: 20,
        eval_frames: 1,
        flythrough_frames: 2,
        flythrough_scale: 0.25,
        ..Default::default()
    };
    let report = uwrecon::run::run(&bag, &out, &opts).unwrap();
    let rrd = out.join("recording.rrd");
    let listing = run_python("check_rrd.py", &[rrd.as_os_str()]);
    let e: serde_json::Value = serde_json::from_slice(&listing.stdout).unwrap();
    let has = |entity: &str, component: &str| {
        e[entity]["components"].as_array().is_some_and(|c| c.iter().any(|x| x == component))
    };
    // the odometry frame with ROS axes: x forward, y left, z up (rerun ViewDir 5, 4, 1)
    assert_eq!(e["/odom"]["view_coordinates"], serde_json::json!([5, 4, 1]));
    assert!(e["/odom"]["static"].as_bool().unwrap());
    assert!(has("/odom/trajectory", "LineStrips3D:strips"));
    // the keyframes' camera paths, as odometry gave them and refined, on the training timeline
    for path in ["/odom/keyframe_path/odometry", "/odom/keyframe_path/refined"] {
        assert!(has(path, "LineStrips3D:strips"), "{path}");
        assert_eq!(e[path]["timelines"], serde_json::json!(["step", "train_time"]), "{path}");
    }
    // raw and enhanced frames on bag time, decodable
    for f in ["/frames/raw", "/frames/enhanced"] {
        assert_eq!(e[f]["rows"], 40, "{f}");
        assert_eq!(e[f]["timelines"], serde_json::json!(["bag_time"]));
        assert_eq!(e[f]["decoded"], serde_json::json!([160, 120]));
    }
    // every keyframe a camera (RDF optical axes, intrinsics) with its image, at its pose
    let t: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("keyframes/transforms.json")).unwrap()).unwrap();
    let frames = t["frames"].as_array().unwrap();
    assert_eq!(frames.len(), report.keyframes.selected);
    for f in frames {
        let entity = format!("/odom/keyframes/frame_{:04}", f["frame_index"].as_u64().unwrap());
        let k = &e[&entity];
        assert_eq!(k["camera_xyz"], serde_json::json!([3, 2, 5]), "{entity}: RDF");
        assert_eq!(k["resolution"], serde_json::json!([160.0, 120.0]));
        assert_eq!(k["image_from_camera"][0].as_f64().unwrap(), t["fl_x"].as_f64().unwrap());
        assert_eq!(k["decoded"], serde_json::json!([160, 120]));
        for axis in 0..3 {
            let want = f["transform_matrix"][axis][3].as_f64().unwrap();
            let got = k["translation"][axis].as_f64().unwrap();
            assert!((want - got).abs() < 1e-5, "{entity} axis {axis}: {got} vs {want}");
        }
    }
    // training scalars, evaluations, renders with depth, the fly-through, the occupied region
    assert_eq!(e["/train/loss"]["rows"], 20);
    assert_eq!(e["/train/loss"]["timelines"], serde_json::json!(["step", "train_time"]));
    assert_eq!(e["/eval/psnr_db"]["rows"], 3);
    assert!(has("/nerf/holdout/frame_0020/render", "Image:buffer"));
    assert!(has("/nerf/holdout/frame_0020/depth", "DepthImage:meter"));
    assert!(has("/nerf/holdout/frame_0020/real", "EncodedImage:blob"));
    assert!(report.restoration.is_some());
    for sub in ["restored", "water_free", "truth"] {
        let entity = format!("/nerf/holdout/frame_0020/{sub}");
        assert_eq!(e[&entity]["decoded"], serde_json::json!([160, 120]), "{entity}");
        assert_eq!(e[&entity]["timelines"], serde_json::json!(["bag_time"]), "{entity}");
    }
    assert_eq!(e["/odom/flythrough/render"]["rows"], 2);
    assert!(has("/odom/flythrough", "Pinhole:image_from_camera"));
    assert!(e["/odom/nerf/occupied"]["points"].as_u64().unwrap() > 100);

    // and rerun's own checker accepts the file
    let rerun = uw_tests::python().with_file_name("rerun");
    let verify = std::process::Command::new(rerun)
        .args([OsStr::new("rrd"), OsStr::new("verify"), rrd.as_os_str()])
        .env("CI", "1") // no analytics banner
        .output()
        .unwrap();
    assert!(verify.status.success(), "rerun rrd verify: {}", String::from_utf8_lossy(&verify.stderr));
}
