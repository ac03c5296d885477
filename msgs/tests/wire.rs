//! CDR wire compatibility: our encoding equals what RustDDS (cdr-encoding's generic serde
//! path, byte by byte) puts on the wire, and bad payloads give errors, never panics.
use serde::{Deserialize, Serialize};
use uw_msgs::*;

fn sample_image() -> Image {
    Image {
        header: Header { stamp: Time { sec: 1, nanosec: 2 }, frame_id: "cam".into() },
        height: 2,
        width: 1,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: 3,
        data: vec![1, 2, 3, 4, 5, 6],
    }
}

#[test]
fn image_bytes_match_the_cdr_layout() {
    let bytes = encode(&sample_image()).unwrap();
    #[rustfmt::skip]
    let expected: Vec<u8> = vec![
        0x00, 0x01, 0x00, 0x00,          // encapsulation CDR_LE
        1, 0, 0, 0, 2, 0, 0, 0,          // stamp
        4, 0, 0, 0, b'c', b'a', b'm', 0, // frame_id
        2, 0, 0, 0, 1, 0, 0, 0,          // height, width
        5, 0, 0, 0, b'r', b'g', b'b', b'8', 0, // encoding
        0,                               // is_bigendian
        0, 0,                            // padding to 4
        3, 0, 0, 0,                      // step
        6, 0, 0, 0, 1, 2, 3, 4, 5, 6,    // data: length prefix, then the bytes
    ];
    assert_eq!(bytes, expected);
    assert_eq!(decode::<Image>(&bytes).unwrap(), sample_image());
}

/// The same struct with a plain `Vec<u8>`, which serde encodes element by element: the way any
/// serde CDR serializer without bulk support writes `uint8[]`.
#[derive(Serialize, Deserialize, PartialEq, Debug)]
struct ImageBytewise {
    header: Header,
    height: u32,
    width: u32,
    encoding: String,
    is_bigendian: u8,
    step: u32,
    data: Vec<u8>,
}

#[test]
fn bulk_bytes_equal_bytewise_sequence() {
    let img = Image {
        data: (0..=255).collect(),
        width: 256,
        height: 1,
        step: 256,
        encoding: "mono8".into(),
        ..sample_image()
    };
    let ours = encode(&img).unwrap();
    let bytewise = ImageBytewise {
        header: img.header.clone(),
        height: img.height,
        width: img.width,
        encoding: img.encoding.clone(),
        is_bigendian: 0,
        step: img.step,
        data: img.data.clone(),
    };
    let theirs = cdr_encoding::to_vec::<_, byteorder::LittleEndian>(&bytewise).unwrap();
    assert_eq!(&ours[4..], &theirs[..]);
    let (back, _) = cdr_encoding::from_bytes::<ImageBytewise, byteorder::LittleEndian>(&ours[4..]).unwrap();
    assert_eq!(back, bytewise);
}

fn odometry() -> Odometry {
    let mut cov = [0.0; 36];
    for (i, c) in cov.iter_mut().enumerate() {
        *c = i as f64 * 0.5;
    }
    Odometry {
        header: Header { stamp: Time { sec: 10, nanosec: 500 }, frame_id: "odom".into() },
        child_frame_id: "base_link".into(),
        pose: PoseWithCovariance {
            pose: Pose {
                position: Point { x: 1.0, y: 2.0, z: -3.0 },
                orientation: Quaternion { x: 0.0, y: 0.0, z: 0.6, w: 0.8 },
            },
            covariance: cov,
        },
        twist: TwistWithCovariance {
            twist: Twist { linear: Vector3 { x: 0.3, y: 0.0, z: 0.0 }, angular: Vector3 { x: 0.0, y: 0.0, z: 0.1 } },
            covariance: cov,
        },
    }
}

fn round_trip<M: RosMessage + PartialEq + std::fmt::Debug>(m: &M) -> Vec<u8> {
    let bytes = encode(m).unwrap();
    assert_eq!(&decode::<M>(&bytes).unwrap(), m, "{}", M::ROS_NAME);
    // Every truncation is an error, never a panic.
    for n in 0..bytes.len() {
        if decode::<M>(&bytes[..n]).is_ok() {
            // a prefix may decode only if what was cut was trailing padding
            assert!(bytes[n..].iter().all(|b| *b == 0), "{} decoded from a {n}-byte prefix", M::ROS_NAME);
        }
    }
    bytes
}

#[test]
fn every_type_round_trips_and_rejects_truncation() {
    round_trip(&sample_image());
    round_trip(&CompressedImage { header: Header::default(), format: "jpeg".into(), data: vec![0xFF, 0xD8, 1, 2] });
    let info = CameraInfo::pinhole(Header::default(), 640, 480, 500.0, 501.0, 320.0, 240.0);
    round_trip(&info);
    round_trip(&odometry());
    round_trip(&PoseStamped { header: Header::default(), pose: odometry().pose.pose });
    let tf = TFMessage {
        transforms: vec![TransformStamped {
            header: Header { stamp: Time::default(), frame_id: "base_link".into() },
            child_frame_id: "camera_optical_frame".into(),
            transform: Transform { translation: Vector3 { x: 0.3, y: 0.0, z: -0.1 }, rotation: Quaternion::default() },
        }],
    };
    round_trip(&tf);
    round_trip(&Keyframe {
        header: Header::default(),
        image: sample_image(),
        camera_info: info,
        camera_pose: Pose::default(),
        sharpness: 12.5,
        score: 0.7,
        index: 3,
        camera_pose_covariance: std::array::from_fn(|i| if i % 7 == 0 { 0.01 * (i / 7 + 1) as f64 } else { 0.0 }),
    });
    round_trip(&TrainingStatus {
        header: Header::default(),
        iterations: 1000,
        loss: 0.01,
        psnr: 25.0,
        keyframes: 12,
        samples_per_second: 1e6,
        backend: "cpu".into(),
    });
}

#[test]
fn absurd_lengths_are_errors_without_allocation() {
    let mut bytes = encode(&sample_image()).unwrap();
    // data length prefix at body offset 40 (+4 header): claim 4 GiB
    bytes[44..48].copy_from_slice(&u32::MAX.to_le_bytes());
    assert!(decode::<Image>(&bytes).is_err());
    // a TFMessage claiming 2^32-1 transforms in 8 bytes
    let tf = [0x00, 0x01, 0x00, 0x00, 0xFF, 0xFF, 0xFF, 0xFF];
    assert!(decode::<TFMessage>(&tf).is_err());
    // CameraInfo with a huge `d` count
    let mut ci = encode(&CameraInfo::default()).unwrap();
    // encapsulation 4, stamp 8, frame_id "" 5 + pad 3, height 4, width 4, distortion_model "" 5 + pad 3
    let d_at = 4 + 8 + 8 + 4 + 4 + 8;
    assert_eq!(ci[d_at..d_at + 4], [0, 0, 0, 0]);
    ci[d_at..d_at + 4].copy_from_slice(&0x7FFF_FFFFu32.to_le_bytes());
    assert!(decode::<CameraInfo>(&ci).is_err());
}

#[test]
fn encapsulation_header_is_checked() {
    assert!(matches!(decode::<Time>(&[0, 1]), Err(CdrError::TooShort(2))));
    assert!(matches!(
        decode::<Time>(&[0, 3, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]),
        Err(CdrError::UnsupportedEncapsulation(0, 3))
    ));
    // big-endian CDR decodes too
    let be = [0x00, 0x00, 0x00, 0x00, 0, 0, 0, 7, 0, 0, 0, 9];
    assert_eq!(decode::<Time>(&be).unwrap(), Time { sec: 7, nanosec: 9 });
}

#[test]
fn names_and_definitions() {
    assert_eq!(Image::ROS_NAME, "sensor_msgs/msg/Image");
    assert_eq!(Image::dds_name(), "sensor_msgs::msg::dds_::Image_");
    assert_eq!(Keyframe::dds_name(), "uw_msgs::msg::dds_::Keyframe_");
    let sep = "=".repeat(80);
    let expected = format!(
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n\
         {sep}\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n\
         {sep}\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
    );
    assert_eq!(Image::definition(), expected);
    // each dependency appears once, even when reached twice (Odometry: Pose via both covariances? no: Header once)
    let odom = Odometry::definition();
    assert_eq!(odom.matches("MSG: std_msgs/Header").count(), 1);
    assert_eq!(odom.matches("MSG: geometry_msgs/Pose\n").count(), 1);
    assert!(odom.contains("MSG: geometry_msgs/Vector3"));
    let kf = Keyframe::definition();
    for dep in [
        "sensor_msgs/Image",
        "sensor_msgs/CameraInfo",
        "sensor_msgs/RegionOfInterest",
        "geometry_msgs/Pose",
        "geometry_msgs/Point",
    ] {
        assert_eq!(kf.matches(&format!("MSG: {dep}\n")).count(), 1, "{dep}");
    }
}

#[test]
fn ros_package_builds_every_message_file() {
    let dir = std::path::PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("set by cargo test"));
    let cmake = std::fs::read_to_string(dir.join("CMakeLists.txt")).unwrap();
    let package = std::fs::read_to_string(dir.join("package.xml")).unwrap();
    assert!(package.contains("<name>uw_msgs</name>") && package.contains("rosidl_interface_packages"));
    let mut files: Vec<String> = std::fs::read_dir(dir.join("msg"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".msg"))
        .collect();
    files.sort();
    assert_eq!(files, ["Keyframe.msg", "TrainingStatus.msg"]);
    for f in &files {
        assert!(cmake.contains(&format!("\"msg/{f}\"")), "CMakeLists.txt does not build {f}");
    }
    // the Rust types carry exactly these texts
    assert_eq!(Keyframe::MSG_TEXT, std::fs::read_to_string(dir.join("msg/Keyframe.msg")).unwrap());
    assert_eq!(TrainingStatus::MSG_TEXT, std::fs::read_to_string(dir.join("msg/TrainingStatus.msg")).unwrap());
}
