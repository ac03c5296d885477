//! What the offline stages read from a dive log besides its images (odometry, the static
//! transforms, the intrinsics), and the nerfstudio dataset they write.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Context;
use nalgebra::Isometry3;
use serde::Serialize;
use uw_bag::{BagReader, ReadOptions};
use uw_keyframe::params::KeyframeParams;
use uw_keyframe::poses::{PoseBuffer, StaticTransforms};
use uw_msgs::{CameraInfo, Odometry, RosMessage, TFMessage};

/// Odometry, static transforms and intrinsics of a bag (read before its images).
#[derive(Debug, Clone)]
pub struct Navigation {
    /// Base poses in the odometry frame, the whole dive.
    pub poses: PoseBuffer,
    /// `/tf_static`.
    pub tf: StaticTransforms,
    /// The first usable camera info.
    pub info: CameraInfo,
    /// Child frame of the odometry (`base_link`).
    pub base_frame: String,
    /// Parent frame of the odometry (`odom`).
    pub world_frame: String,
    /// The odometry topic.
    pub odom_topic: String,
    /// Odometry messages rejected (undecodable, stamps not increasing, bad quaternions).
    pub rejected_odometry: usize,
    mount_param: Option<Isometry3<f64>>,
}

impl Navigation {
    /// Reads the odometry (the bag's only nav_msgs/Odometry topic), `/tf_static` and the first
    /// camera info with fx, fy > 0.
    pub fn load(bag: &BagReader, params: &KeyframeParams) -> anyhow::Result<Self> {
        let mount_param = params.validate()?;
        let channels = bag.channels()?;
        let of_type =
            |t: &str| channels.iter().filter(|c| c.type_name == t).map(|c| c.topic.clone()).collect::<Vec<_>>();
        let odom_topics = of_type(Odometry::ROS_NAME);
        let odom_topic = match odom_topics.as_slice() {
            [one] => one.clone(),
            [] => anyhow::bail!("{}: no odometry (nav_msgs/msg/Odometry topic) in the bag", bag.path().display()),
            many => anyhow::bail!("{}: several odometry topics {many:?}; need exactly one", bag.path().display()),
        };
        let mut topics = vec![odom_topic.clone()];
        topics.extend(of_type(TFMessage::ROS_NAME).into_iter().filter(|t| t == "/tf_static"));
        topics.extend(of_type(CameraInfo::ROS_NAME));

        let mut poses = PoseBuffer::new(usize::MAX, params.max_odom_gap_ns());
        let mut tf = StaticTransforms::default();
        let mut info: Option<CameraInfo> = None;
        let (mut base_frame, mut world_frame) = (String::from("base_link"), String::from("odom"));
        let (mut bad_odom, mut bad_tf) = (0usize, 0usize);
        for m in bag.messages(&ReadOptions { topics: Some(topics), ..Default::default() })? {
            let m = m?;
            match m.channel.type_name.as_str() {
                t if t == Odometry::ROS_NAME => {
                    match m.decode::<Odometry>().map_err(|e| e.to_string()).and_then(|o| {
                        base_frame.clone_from(&o.child_frame_id);
                        if !o.header.frame_id.is_empty() {
                            world_frame.clone_from(&o.header.frame_id);
                        }
                        poses.push_odometry(&o).map_err(|e| e.to_string())
                    }) {
                        Ok(()) => {}
                        Err(e) => {
                            if bad_odom == 0 {
                                log::warn!(
                                    "{}: odometry rejected: {e} (further rejections only counted)",
                                    m.channel.topic
                                );
                            }
                            bad_odom += 1;
                        }
                    }
                }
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
        let info = info.with_context(|| {
            format!("{}: no usable sensor_msgs/CameraInfo in the bag (fx, fy must be > 0)", bag.path().display())
        })?;
        anyhow::ensure!(!poses.is_empty(), "{}: no usable odometry on {odom_topic}", bag.path().display());
        Ok(Navigation {
            poses,
            tf,
            info,
            base_frame,
            world_frame,
            odom_topic,
            rejected_odometry: bad_odom,
            mount_param,
        })
    }

    /// The camera mount (odometry child frame → `image_frame`, default `camera_optical_frame`):
    /// from `/tf_static`, else the `camera_mount` parameter.
    pub fn mount(&self, image_frame: &str) -> anyhow::Result<Isometry3<f64>> {
        let camera_frame = if image_frame.is_empty() { "camera_optical_frame" } else { image_frame };
        match (self.tf.lookup(&self.base_frame, camera_frame), self.mount_param) {
            (Ok(m), _) => Ok(m),
            (Err(_), Some(m)) => Ok(m),
            (Err(e), None) => Err(anyhow::anyhow!(
                "camera mount: no /tf_static chain from {} to {camera_frame} ({e}) and no camera_mount parameter",
                self.base_frame
            )),
        }
    }

    /// The camera's validated intrinsics, from the bag's camera info.
    pub fn intrinsics(&self) -> anyhow::Result<uw_msgs::Intrinsics> {
        uw_msgs::Intrinsics::from_camera_info(&self.info).context("camera info")
    }

    /// "images span A–B s, odometry spans C–D s": for messages about frames without a pose.
    pub fn describe_overlap(&self, first_image_ns: u64, last_image_ns: u64) -> String {
        let s = |ns: u64| ns as f64 * 1e-9;
        match self.poses.span() {
            Some((a, b)) => format!(
                "images are stamped {:.3}–{:.3} s, odometry {:.3}–{:.3} s",
                s(first_image_ns),
                s(last_image_ns),
                s(a),
                s(b)
            ),
            None => "no odometry".into(),
        }
    }
}

/// One frame of a nerfstudio `transforms.json` as written here.
#[derive(Debug, Clone, Serialize)]
pub struct DatasetRecord {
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

/// Writes a nerfstudio dataset: `DIR/images/frame_%04d.png` as frames come, `DIR/transforms.json`
/// (atomically) at [`DatasetWriter::finish`].
#[derive(Debug)]
pub struct DatasetWriter {
    dir: PathBuf,
    /// The frames written so far.
    pub records: Vec<DatasetRecord>,
}

impl DatasetWriter {
    /// Creates `dir/images`.
    pub fn create(dir: &Path) -> anyhow::Result<Self> {
        std::fs::create_dir_all(dir.join("images")).with_context(|| format!("creating {}", dir.display()))?;
        Ok(DatasetWriter { dir: dir.to_path_buf(), records: Vec::new() })
    }

    /// Writes the image of frame `frame_index` with its camera-to-world pose (odom, optical axes).
    pub fn add(
        &mut self,
        img: &image::RgbImage,
        frame_index: usize,
        timestamp_ns: u64,
        camera_pose: &Isometry3<f64>,
        sharpness: f64,
        score: f64,
    ) -> anyhow::Result<()> {
        let file_path = format!("images/frame_{frame_index:04}.png");
        crate::frames::write_png(&self.dir.join(&file_path), img)?;
        self.records.push(DatasetRecord {
            file_path,
            transform_matrix: uw_nerf::dataset::opengl_from_optical(camera_pose),
            frame_index,
            timestamp_ns,
            sharpness,
            score,
        });
        Ok(())
    }

    /// Writes `transforms.json` with the intrinsics of `info` and the frames written.
    pub fn finish(&self, info: &CameraInfo, bag: &Path, image_topic: &str, world_frame: &str) -> anyhow::Result<()> {
        let transforms = serde_json::json!({
            "camera_model": "OPENCV",
            "fl_x": info.k[0], "fl_y": info.k[4], "cx": info.k[2], "cy": info.k[5],
            "w": info.width, "h": info.height,
            "k1": info.d.first().copied().unwrap_or(0.0), "k2": info.d.get(1).copied().unwrap_or(0.0),
            "p1": info.d.get(2).copied().unwrap_or(0.0), "p2": info.d.get(3).copied().unwrap_or(0.0),
            "frames": self.records,
            "uwrecon": { "world_frame": world_frame, "source_bag": bag.display().to_string(), "image_topic": image_topic },
        });
        uw_common::write_atomic(
            &self.dir.join("transforms.json"),
            serde_json::to_string_pretty(&transforms)?.as_bytes(),
        )?;
        Ok(())
    }
}

/// Seconds spent per stage of [`Ingest`].
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct IngestTimes {
    /// Image decoding.
    pub decode_s: f64,
    /// Enhancement.
    pub enhance_s: f64,
    /// Sharpness.
    pub sharpness_s: f64,
}

/// A decoded frame with its camera pose.
#[derive(Debug, Clone)]
pub struct PosedFrame {
    /// Number in the image stream.
    pub index: usize,
    /// Header stamp, ns.
    pub stamp_ns: u64,
    /// The decoded frame (kept only when asked for).
    pub raw: Option<image::RgbImage>,
    /// The frame the later stages use: enhanced, or the raw frame without enhancement.
    pub image: image::RgbImage,
    /// Camera-to-world pose (odom, optical axes).
    pub camera_pose: Isometry3<f64>,
    /// The variances of `camera_pose`, where the odometry gave a covariance.
    pub pose_variance: Option<uw_msgs::geometry::PoseVariance>,
    /// Variance of the Laplacian of `image`.
    pub sharpness: f64,
}

/// What became of one image message.
#[derive(Debug)]
pub enum Ingested {
    /// It did not decode.
    Undecodable(String),
    /// No pose at its stamp (outside the odometry or across a gap).
    NoPose {
        /// Its stamp, ns.
        stamp_ns: u64,
        /// Why.
        reason: String,
    },
    /// Decoded, posed, enhanced.
    Posed(PosedFrame),
}

/// How [`ingest_topic`] goes through a topic.
#[derive(Debug, Clone, Copy)]
pub struct IngestLoop<'a> {
    /// Label of the progress bar.
    pub label: &'static str,
    /// Show a progress bar.
    pub progress: bool,
    /// Keep each decoded frame beside the enhanced one ([`PosedFrame::raw`]).
    pub keep_raw: bool,
    /// Stop before the next message once this is set (an interrupt).
    pub stop: Option<&'a AtomicBool>,
}

impl IngestLoop<'_> {
    /// A loop labelled `label`, with a progress bar when `progress`, keeping nothing raw and
    /// never stopped early.
    pub fn new(label: &'static str, progress: bool) -> Self {
        IngestLoop { label, progress, keep_raw: false, stop: None }
    }
}

/// Runs every image message of `topic` through `ingest` in bag order, handing each index and
/// result to `each`. Frames without a pose are logged once, the first time; `each` counts them.
pub fn ingest_topic(
    bag: &BagReader,
    topic: &str,
    ingest: &mut Ingest,
    how: IngestLoop,
    mut each: impl FnMut(usize, Ingested) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let bar = crate::progress::bar(how.progress, crate::frames::message_count(bag, topic)?, how.label);
    let mut logged_no_pose = false;
    let options = ReadOptions { topics: Some(vec![topic.to_string()]), ..Default::default() };
    for (index, m) in bag.messages(&options)?.enumerate() {
        if how.stop.is_some_and(|s| s.load(Ordering::Relaxed)) {
            break;
        }
        let m = m?;
        bar.inc(1);
        let result = ingest.process(index, &m.channel.type_name, &m.data, how.keep_raw)?;
        if let Ingested::NoPose { reason, .. } = &result
            && !logged_no_pose
        {
            log::warn!("frame {index}: {reason} (further frames without a pose are only counted)");
            logged_no_pose = true;
        }
        each(index, result)?;
    }
    bar.finish_and_clear();
    Ok(())
}

/// The per-frame chain before selection: decode, camera pose, enhancement, sharpness.
pub struct Ingest<'a> {
    nav: &'a Navigation,
    enhancer: Option<uw_enhance::Enhancer>,
    mount: Option<Isometry3<f64>>,
    gray: Vec<u8>,
    spare: Vec<u8>,
    /// Time spent so far.
    pub times: IngestTimes,
    /// Scene cuts the enhancer saw (its temporal state restarted).
    pub scene_cuts: usize,
}

impl<'a> Ingest<'a> {
    /// A chain with the given enhancement (`None`: frames stay raw).
    pub fn new(nav: &'a Navigation, enhance: Option<uw_enhance::EnhanceConfig>) -> anyhow::Result<Self> {
        Ok(Ingest {
            nav,
            enhancer: enhance.map(uw_enhance::Enhancer::new).transpose()?,
            mount: None,
            gray: Vec::new(),
            spare: Vec::new(),
            times: IngestTimes::default(),
            scene_cuts: 0,
        })
    }

    /// The camera mount, once a frame has been processed.
    pub fn mount(&self) -> Option<Isometry3<f64>> {
        self.mount
    }

    /// Runs one image message (`type_name`, CDR `data`) through the chain; `keep_raw` keeps the
    /// decoded frame beside the enhanced one. Errors only for what stops a run (no camera mount).
    pub fn process(&mut self, index: usize, type_name: &str, data: &[u8], keep_raw: bool) -> anyhow::Result<Ingested> {
        let t0 = std::time::Instant::now();
        let decoded = uw_msgs::image_conv::decode_image_message(type_name, data);
        self.times.decode_s += t0.elapsed().as_secs_f64();
        let (header, rgb) = match decoded {
            Ok(x) => x,
            Err(e) => return Ok(Ingested::Undecodable(e.to_string())),
        };
        let mount = match self.mount {
            Some(m) => m,
            None => *self.mount.insert(self.nav.mount(&header.frame_id)?),
        };
        let stamp_ns = header.stamp.as_nanos();
        let base = match self.nav.poses.at(stamp_ns) {
            Ok(p) => p,
            Err(e) => return Ok(Ingested::NoPose { stamp_ns, reason: e.to_string() }),
        };
        let (w, h) = (rgb.width() as usize, rgb.height() as usize);
        let t1 = std::time::Instant::now();
        let (raw, image) = match self.enhancer.as_mut() {
            Some(e) => {
                let mut out = std::mem::take(&mut self.spare);
                out.resize(w * h * 3, 0);
                self.scene_cuts += e.enhance(rgb.as_raw(), w, h, &mut out)?.scene_cut as usize;
                let enhanced = image::RgbImage::from_raw(w as u32, h as u32, out).context("image size")?;
                if keep_raw {
                    (Some(rgb), enhanced)
                } else {
                    // the decoded buffer becomes the next frame's output buffer
                    self.spare = rgb.into_raw();
                    (None, enhanced)
                }
            }
            None => (keep_raw.then(|| rgb.clone()), rgb),
        };
        let t2 = std::time::Instant::now();
        self.times.enhance_s += (t2 - t1).as_secs_f64();
        let sharpness = uw_keyframe::sharpness::sharpness(image.as_raw(), w, h, &mut self.gray);
        self.times.sharpness_s += t2.elapsed().as_secs_f64();
        let pose_variance = self.nav.poses.camera_variance_at(stamp_ns, &mount);
        Ok(Ingested::Posed(PosedFrame {
            index,
            stamp_ns,
            raw,
            image,
            camera_pose: base * mount,
            pose_variance,
            sharpness,
        }))
    }
}
