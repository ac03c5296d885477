//! `uwrecon keyframes`: the keyframe selection of `uw_keyframe` run offline over a bag, written
//! as a nerfstudio dataset (`images/*.png` + `transforms.json`, OpenGL camera axes, poses in
//! the odometry frame).

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use anyhow::Context;
use nalgebra::Isometry3;
use serde::Serialize;
use uw_bag::{BagReader, ReadOptions};
use uw_enhance::{EnhanceConfig, Enhancer};
use uw_keyframe::poses::{PoseBuffer, StaticTransforms};
use uw_keyframe::select::{Frame, Selector, SelectorConfig, Verdict};
use uw_keyframe::sharpness::sharpness;
use uw_msgs::image_conv::decode_image_message;
use uw_msgs::{CameraInfo, Odometry, RosMessage, TFMessage};

/// Options of a run.
#[derive(Debug, Clone)]
pub struct KeyframeOptions {
    /// Image topic (default: the bag's only image topic).
    pub topic: Option<String>,
    /// Enhance frames before selection (`None` = select on raw frames).
    pub enhance: Option<EnhanceConfig>,
    /// Selection parameters.
    pub selector: SelectorConfig,
    /// Largest odometry gap to interpolate across, ns.
    pub max_gap_ns: u64,
    /// Write every frame that has a pose instead of the selected keyframes (a dense dataset,
    /// e.g. to evaluate a NeRF on held-out frames).
    pub all_frames: bool,
}

impl Default for KeyframeOptions {
    fn default() -> Self {
        KeyframeOptions {
            topic: None,
            enhance: Some(EnhanceConfig::default()),
            selector: SelectorConfig::default(),
            max_gap_ns: 200_000_000,
            all_frames: false,
        }
    }
}

/// One selected keyframe as written to `transforms.json`.
#[derive(Debug, Clone, Serialize)]
pub struct KeyframeRecord {
    /// Image path relative to the dataset.
    pub file_path: String,
    /// Camera-to-world, OpenGL axes (x right, y up, looking down −z), row-major.
    pub transform_matrix: [[f64; 4]; 4],
    /// Frame number in the bag's image stream.
    pub frame_index: usize,
    /// Image stamp, ns.
    pub timestamp_ns: u64,
    /// Sharpness (variance of the Laplacian).
    pub sharpness: f64,
    /// Selection score.
    pub score: f64,
}

/// What a run did.
#[derive(Debug, Clone, Default)]
pub struct KeyframeSummary {
    /// Image messages read.
    pub frames: usize,
    /// Verdicts by name, with counts (Candidate counts include the selected ones).
    pub verdicts: BTreeMap<String, usize>,
    /// Frames without a pose (outside the odometry, across a gap), with the first reason.
    pub no_pose: usize,
    /// Frames that did not decode.
    pub undecodable: usize,
    /// The keyframes.
    pub keyframes: Vec<KeyframeRecord>,
}

/// Runs the selection over `bag` and writes the dataset to `out`.
pub fn select_keyframes(
    bag: &BagReader,
    out: &Path,
    opts: &KeyframeOptions,
    progress: bool,
) -> anyhow::Result<KeyframeSummary> {
    let topic = crate::frames::choose_image_topic(bag, opts.topic.as_deref())?;
    let channels = bag.channels()?;
    let of_type = |t: &str| channels.iter().filter(|c| c.type_name == t).map(|c| c.topic.clone()).collect::<Vec<_>>();
    let odom_topics = of_type(Odometry::ROS_NAME);
    anyhow::ensure!(
        odom_topics.len() == 1,
        "{}: need exactly one nav_msgs/Odometry topic, found {:?}",
        bag.path().display(),
        odom_topics
    );
    let mut topics = odom_topics.clone();
    topics.extend(of_type(TFMessage::ROS_NAME).into_iter().filter(|t| t == "/tf_static"));
    topics.extend(of_type(CameraInfo::ROS_NAME));

    // pass 1: odometry, static transforms, intrinsics (small next to the images)
    let mut poses = PoseBuffer::new(10_000_000, opts.max_gap_ns);
    let mut tf = StaticTransforms::default();
    let mut info: Option<CameraInfo> = None;
    let mut base_frame = String::from("base_link");
    let (mut bad_odom, mut bad_tf) = (0usize, 0usize);
    for m in bag.messages(&ReadOptions { topics: Some(topics), ..Default::default() })? {
        let m = m?;
        match m.channel.type_name.as_str() {
            t if t == Odometry::ROS_NAME => match m.decode::<Odometry>().map_err(|e| e.to_string()).and_then(|o| {
                base_frame = o.child_frame_id.clone();
                poses.push_odometry(&o).map_err(|e| e.to_string())
            }) {
                Ok(()) => {}
                Err(e) => {
                    if bad_odom == 0 {
                        log::warn!("{}: odometry rejected: {e} (further rejections are only counted)", m.channel.topic);
                    }
                    bad_odom += 1;
                }
            },
            t if t == TFMessage::ROS_NAME => match m.decode::<TFMessage>() {
                Ok(t) => bad_tf += tf.add(&t),
                Err(_) => bad_tf += 1,
            },
            _ => {
                if info.is_none()
                    && let Ok(ci) = m.decode::<CameraInfo>()
                    && ci.k[0] > 0.0
                    && ci.k[4] > 0.0
                {
                    info = Some(ci);
                }
            }
        }
    }
    if bad_odom + bad_tf > 0 {
        log::warn!("{bad_odom} odometry and {bad_tf} static transform messages rejected");
    }
    let info = info.context("no usable sensor_msgs/CameraInfo in the bag (fx, fy must be > 0)")?;
    anyhow::ensure!(!poses.is_empty(), "no usable odometry in the bag");

    // pass 2: images in log-time order
    std::fs::create_dir_all(out.join("images")).with_context(|| format!("creating {}", out.display()))?;
    let mut selector = Selector::new(opts.selector.clone())?;
    let mut enhancer = opts.enhance.clone().map(Enhancer::new).transpose()?;
    let mut summary = KeyframeSummary::default();
    let mut held: HashMap<usize, image::RgbImage> = HashMap::new();
    let mut mount: Option<Isometry3<f64>> = None;
    let mut gray = Vec::new();
    let mut enhanced = Vec::new();
    let total = crate::frames::image_topics(bag)?.iter().find(|t| t.0 == topic).map(|t| t.2).unwrap_or(0);
    let bar = crate::progress::bar(progress, total, "keyframes");
    let write_keyframe = |sel: uw_keyframe::select::Selected,
                          held: &mut HashMap<usize, image::RgbImage>,
                          summary: &mut KeyframeSummary|
     -> anyhow::Result<()> {
        let img = held.remove(&sel.frame.index).context("candidate image missing")?;
        let name = format!("images/frame_{:04}.png", sel.frame.index);
        crate::frames::write_png(&out.join(&name), &img)?;
        summary.keyframes.push(KeyframeRecord {
            file_path: name,
            transform_matrix: uw_nerf::dataset::opengl_from_optical(&sel.frame.camera_pose),
            frame_index: sel.frame.index,
            timestamp_ns: sel.frame.stamp_ns,
            sharpness: sel.frame.sharpness,
            score: sel.score,
        });
        Ok(())
    };
    for (index, m) in
        bag.messages(&ReadOptions { topics: Some(vec![topic.clone()]), ..Default::default() })?.enumerate()
    {
        let m = m?;
        bar.inc(1);
        summary.frames += 1;
        let Ok((header, rgb)) = decode_image_message(&m.channel.type_name, &m.data) else {
            summary.undecodable += 1;
            continue;
        };
        if mount.is_none() {
            let camera_frame =
                if header.frame_id.is_empty() { "camera_optical_frame" } else { header.frame_id.as_str() };
            mount = Some(tf.lookup(&base_frame, camera_frame).with_context(
                || "camera mount: no /tf_static chain from the odometry child frame to the image frame",
            )?);
        }
        let Some(mount) = mount else { continue };
        let stamp = header.stamp.as_nanos();
        let base = match poses.at(stamp) {
            Ok(p) => p,
            Err(e) => {
                if summary.no_pose == 0 {
                    log::warn!("frame {index}: {e} (further frames without a pose are only counted)");
                }
                summary.no_pose += 1;
                continue;
            }
        };
        let (w, h) = (rgb.width() as usize, rgb.height() as usize);
        let img = match enhancer.as_mut() {
            Some(e) => {
                enhanced.resize(w * h * 3, 0);
                let raw = rgb.into_raw();
                e.enhance(&raw, w, h, &mut enhanced)?;
                // the decoded buffer becomes the next frame's output buffer: no copy, no allocation
                let out = std::mem::replace(&mut enhanced, raw);
                image::RgbImage::from_raw(w as u32, h as u32, out).context("image size")?
            }
            None => rgb,
        };
        let s = sharpness(img.as_raw(), w, h, &mut gray);
        let frame = Frame { index, stamp_ns: stamp, camera_pose: base * mount, sharpness: s };
        if opts.all_frames {
            held.insert(index, img);
            *summary.verdicts.entry("AllFrames".into()).or_default() += 1;
            let keyframe_index = summary.keyframes.len() as u32;
            write_keyframe(
                uw_keyframe::select::Selected { frame, score: 0.0, keyframe_index },
                &mut held,
                &mut summary,
            )?;
            continue;
        }
        let (verdict, chosen) = selector.offer(frame);
        *summary.verdicts.entry(format!("{verdict:?}")).or_default() += 1;
        if verdict == Verdict::Candidate {
            held.insert(index, img);
        }
        if let Some(sel) = chosen {
            write_keyframe(sel, &mut held, &mut summary)?;
            held.clear();
        }
    }
    if let Some(sel) = selector.finish() {
        write_keyframe(sel, &mut held, &mut summary)?;
    }
    bar.finish_and_clear();
    let transforms = serde_json::json!({
        "camera_model": "OPENCV",
        "fl_x": info.k[0], "fl_y": info.k[4], "cx": info.k[2], "cy": info.k[5],
        "w": info.width, "h": info.height,
        "k1": info.d.first().copied().unwrap_or(0.0), "k2": info.d.get(1).copied().unwrap_or(0.0),
        "p1": info.d.get(2).copied().unwrap_or(0.0), "p2": info.d.get(3).copied().unwrap_or(0.0),
        "frames": summary.keyframes,
        "uwrecon": { "world_frame": "odom", "source_bag": bag.path().display().to_string(), "image_topic": topic },
    });
    uw_common::write_atomic(&out.join("transforms.json"), serde_json::to_string_pretty(&transforms)?.as_bytes())?;
    Ok(summary)
}
