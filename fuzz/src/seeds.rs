//! The seed corpus: real inputs of every target, made from the bundled bags, the shipped params
//! files and small models and datasets built here, so the fuzzer starts from valid structure.

use std::path::Path;

use anyhow::Context;
use image::RgbImage;
use uw_bag::{BagCompression, BagReader, BagWriter, ReadOptions, TopicQos, WriterOptions};
use uw_msgs::image_conv::{Codec, rgb8_to_compressed};
use uw_msgs::{Header, KNOWN_TYPES, RosMessage};

/// One seed input.
#[derive(Debug, Clone)]
pub struct Seed {
    /// The target it is for.
    pub target: &'static str,
    /// File name in the corpus.
    pub name: String,
    /// Its bytes.
    pub bytes: Vec<u8>,
}

fn type_index(type_name: &str) -> Option<u8> {
    KNOWN_TYPES.iter().position(|t| *t == type_name).map(|i| i as u8)
}

fn cdr_seed<M: RosMessage>(name: &str, msg: &M) -> anyhow::Result<Seed> {
    let mut bytes = vec![type_index(M::ROS_NAME).context("not a known type")?];
    bytes.extend(uw_msgs::encode(msg)?);
    Ok(Seed { target: "cdr", name: name.into(), bytes })
}

/// A raw image in the layout of the `image_raw` target.
fn raw_image_seed(name: &str, width: u16, height: u16, step: u32, encoding: u8, pixels: &[u8]) -> Seed {
    let mut bytes = Vec::with_capacity(10 + pixels.len());
    bytes.extend(width.to_le_bytes());
    bytes.extend(height.to_le_bytes());
    bytes.extend(step.to_le_bytes());
    bytes.extend([encoding, 0]);
    bytes.extend(pixels);
    Seed { target: "image_raw", name: name.into(), bytes }
}

/// Every seed, made from the repository at `root`.
pub fn generate(root: &Path) -> anyhow::Result<Vec<Seed>> {
    let mut seeds = Vec::new();
    let mut first_frame: Option<RgbImage> = None;
    // the bundled bags: the first messages of every topic, as CDR and as images
    for bag_name in ["dive_raw_small.mcap", "dive_jpeg.mcap"] {
        let path = root.join("bags").join(bag_name);
        let bag = BagReader::open(&path).with_context(|| format!("opening {}", path.display()))?;
        let mut per_topic = std::collections::HashMap::<String, usize>::new();
        for m in bag.messages(&ReadOptions::default())? {
            let m = m?;
            let seen = per_topic.entry(m.channel.topic.clone()).or_default();
            *seen += 1;
            if *seen > 2 {
                continue;
            }
            let Some(index) = type_index(&m.channel.type_name) else { continue };
            let stem = format!("{}_{}_{seen}", bag_name.trim_end_matches(".mcap"), m.channel.topic.replace('/', "_"));
            let mut bytes = vec![index];
            bytes.extend_from_slice(&m.data);
            seeds.push(Seed { target: "cdr", name: stem.clone(), bytes });
            if m.channel.type_name == uw_msgs::CompressedImage::ROS_NAME {
                let msg: uw_msgs::CompressedImage = m.decode()?;
                let mut bytes = vec![0u8];
                bytes.extend(&msg.data);
                seeds.push(Seed { target: "image_compressed", name: stem, bytes });
            } else if m.channel.type_name == uw_msgs::Image::ROS_NAME && first_frame.is_none() {
                first_frame = Some(uw_msgs::image_conv::image_to_rgb8(&m.decode()?)?);
            }
        }
    }
    // small images in every encoding, padded rows included
    let frame = first_frame.context("no raw image in the bundled bags")?;
    let small = image::imageops::crop_imm(&frame, 40, 30, 16, 12).to_image();
    let rgb = small.as_raw();
    let gray: Vec<u8> = rgb.chunks_exact(3).map(|p| p[1]).collect();
    seeds.push(raw_image_seed("rgb8", 16, 12, 48, 0, rgb));
    let bgr: Vec<u8> = rgb.chunks_exact(3).flat_map(|p| [p[2], p[1], p[0]]).collect();
    seeds.push(raw_image_seed("bgr8", 16, 12, 48, 1, &bgr));
    let rgba: Vec<u8> = rgb.chunks_exact(3).flat_map(|p| [p[0], p[1], p[2], 255]).collect();
    seeds.push(raw_image_seed("rgba8", 16, 12, 64, 2, &rgba));
    seeds.push(raw_image_seed("mono8", 16, 12, 16, 4, &gray));
    let mono16: Vec<u8> = gray.iter().flat_map(|g| (u16::from(*g) * 257).to_le_bytes()).collect();
    seeds.push(raw_image_seed("mono16", 16, 12, 32, 6, &mono16));
    let padded: Vec<u8> = rgb.chunks_exact(48).flat_map(|r| r.iter().copied().chain([0u8; 16])).collect();
    seeds.push(raw_image_seed("rgb8_padded", 16, 12, 64, 0, &padded));
    for (name, codec, format) in [("jpeg", Codec::Jpeg { quality: 80 }, 0u8), ("png", Codec::Png, 1)] {
        let msg = rgb8_to_compressed(&small, codec, Header::default())?;
        let mut bytes = vec![format];
        bytes.extend(&msg.data);
        seeds.push(Seed { target: "image_compressed", name: format!("small_{name}"), bytes });
    }
    // CDR of the types no bag holds
    let image = uw_msgs::image_conv::rgb8_to_image(&small, Header::default());
    let keyframe = uw_msgs::Keyframe { image: image.clone(), index: 3, sharpness: 120.0, ..Default::default() };
    seeds.push(cdr_seed("small_image", &image)?);
    seeds.push(cdr_seed("keyframe", &keyframe)?);
    seeds.push(cdr_seed("training_status", &uw_msgs::TrainingStatus::default())?);
    seeds.push(cdr_seed("pose_stamped", &uw_msgs::PoseStamped::default())?);
    seeds.push(cdr_seed("path", &uw_msgs::Path { poses: vec![Default::default(); 2], ..Default::default() })?);
    seeds.push(cdr_seed("clock", &uw_msgs::Clock::default())?);
    // small bags: chunked zstd, chunked lz4, unchunked, and one cut short as a kill leaves it
    let dir = tempfile::tempdir()?;
    for (name, compression, chunk_size) in [
        ("zstd_chunks", BagCompression::Zstd, Some(2048)),
        ("lz4_chunks", BagCompression::Lz4, Some(2048)),
        ("no_chunks", BagCompression::None, None),
    ] {
        let path = dir.path().join(format!("{name}.mcap"));
        let mut w = BagWriter::create(&path, &WriterOptions { compression, chunk_size })?;
        w.add_topic::<uw_msgs::Image>("/camera/image_raw", TopicQos::SensorData)?;
        w.add_topic::<uw_msgs::Odometry>("/odom", TopicQos::Reliable)?;
        w.add_topic::<uw_msgs::TFMessage>("/tf_static", TopicQos::TransientLocal)?;
        w.write("/tf_static", 1, &uw_msgs::TFMessage { transforms: vec![Default::default()] })?;
        for i in 0..4u64 {
            w.write("/odom", 10 + 20 * i, &uw_msgs::Odometry::default())?;
            w.write("/camera/image_raw", 20 + 20 * i, &image)?;
        }
        let done = w.finish()?;
        let bytes = std::fs::read(&done)?;
        if chunk_size.is_some() && compression == BagCompression::Zstd {
            let cut = bytes[..bytes.len() * 2 / 3].to_vec();
            seeds.push(Seed { target: "mcap", name: format!("{name}_cut"), bytes: cut });
        }
        seeds.push(Seed { target: "mcap", name: name.into(), bytes });
    }
    // the shipped params files
    for entry in std::fs::read_dir(root.join("launch_scripts/params"))? {
        let path = entry?.path();
        if path.extension().is_some_and(|e| e == "yaml") {
            let name = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
            seeds.push(Seed { target: "params_yaml", name, bytes: std::fs::read(&path)? });
        }
    }
    // a tiny model, with and without a keyframe
    let mut config = uw_nerf::NerfConfig::default();
    config.grid.levels = 2;
    config.grid.log2_table_size = 6;
    config.train.max_keyframes = 4;
    let intrinsics = uw_nerf::Intrinsics { width: 8, height: 6, fx: 8.0, fy: 8.0, cx: 4.0, cy: 3.0 };
    for (name, keyframes) in [("empty", 0), ("one_keyframe", 1)] {
        let mut trainer = uw_nerf::Trainer::new(config.clone())?;
        for _ in 0..keyframes {
            let px = image::imageops::resize(&small, 8, 6, image::imageops::FilterType::Triangle);
            trainer.add_keyframe(
                uw_nerf::KeyframeImage::Rgb8(px.as_raw()),
                intrinsics,
                nalgebra::Isometry3::translation(1.0, 2.0, -3.0),
            )?;
        }
        let path = dir.path().join(format!("{name}.uwnerf"));
        trainer.save(&path)?;
        seeds.push(Seed { target: "checkpoint", name: name.into(), bytes: std::fs::read(&path)? });
    }
    // transforms.json as `uwrecon keyframes` writes it, and instant-ngp's field-of-view form
    let c2w = uw_nerf::dataset::opengl_from_optical(&nalgebra::Isometry3::translation(0.5, 0.0, 1.0));
    let frame = |i: usize| format!(r#"{{"file_path": "images/frame_{i:04}.png", "transform_matrix": {c2w:?}}}"#);
    let ours = format!(
        r#"{{"camera_model": "OPENCV", "fl_x": 160.0, "fl_y": 160.0, "cx": 80.0, "cy": 60.0, "w": 160, "h": 120, "frames": [{}, {}]}}"#,
        frame(0),
        frame(1)
    );
    let ngp = format!(r#"{{"camera_angle_x": 0.9, "w": 160, "h": 120, "frames": [{}]}}"#, frame(0));
    seeds.push(Seed { target: "transforms_json", name: "nerfstudio".into(), bytes: ours.into_bytes() });
    seeds.push(Seed { target: "transforms_json", name: "instant_ngp".into(), bytes: ngp.into_bytes() });
    Ok(seeds)
}
