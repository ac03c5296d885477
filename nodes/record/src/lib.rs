//! uw_record: the rerun recording of the pipeline (`uwrecon run` and the nodes): the odometry frame with ROS axes (x forward, y left, z up),
//! the trajectory, the live camera and every keyframe as a posed pinhole camera with its image
//! (optical axes RDF), raw and enhanced frames on the `bag_time` timeline, training scalars,
//! renders and depth on the `step` timeline, a fly-through on the `flythrough` timeline, and
//! the NeRF's occupied region as a point cloud.
//!
//! Written to `PATH.part` and renamed to `PATH` by [`Recorder::finish`] (a killed run leaves no
//! truncated recording under the final name); optionally streamed to a running viewer too.

use std::path::{Path, PathBuf};

use nalgebra::Isometry3;
use rerun::RecordingStream;
use uw_msgs::Intrinsics;

/// Why a recording could not start or be completed.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The recording file could not be created, synced or moved to its name.
    #[error("{what} {}: {source}", path.display())]
    File {
        /// What was being done.
        what: &'static str,
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The viewer URL is not one.
    #[error("--rerun-connect {0:?}: not a viewer's proxy URL (rerun+http://HOST:PORT/proxy)")]
    Url(String),
    /// The recording stream failed.
    #[error("rerun recording: {0}")]
    Stream(String),
}

/// A rendered view as the recorder takes it: 8-bit RGB and depth in metres, row-major.
#[derive(Debug, Clone, Copy)]
pub struct RenderView<'a> {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// RGB8 pixels.
    pub rgb: &'a [u8],
    /// Depth along the optical axis, metres.
    pub depth: &'a [f32],
}

/// Timeline of bag (header) time.
pub const BAG_TIME: &str = "bag_time";
/// Timeline of training steps.
pub const STEP: &str = "step";
/// Timeline of the fly-through's frames.
pub const FLYTHROUGH: &str = "flythrough";

/// A recording (or nothing, when disabled: every call is then a no-op).
pub struct Recorder {
    rec: Option<RecordingStream>,
    file: Option<(PathBuf, PathBuf)>,
    warned: bool,
}

fn jpeg(img: &image::RgbImage) -> Option<Vec<u8>> {
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 85).encode_image(img).ok()?;
    Some(out)
}

fn pinhole(intr: &Intrinsics) -> rerun::Pinhole {
    let (fx, fy, cx, cy) = (intr.fx as f32, intr.fy as f32, intr.cx as f32, intr.cy as f32);
    rerun::Pinhole::new([[fx, 0.0, 0.0], [0.0, fy, 0.0], [cx, cy, 1.0]])
        .with_resolution([intr.width as f32, intr.height as f32])
        .with_camera_xyz(rerun::components::ViewCoordinates::RDF)
        .with_image_plane_distance(0.3)
}

fn transform(pose: &Isometry3<f64>) -> rerun::Transform3D {
    let t = pose.translation.vector;
    let q = pose.rotation.quaternion();
    rerun::Transform3D::from_translation_rotation(
        [t.x as f32, t.y as f32, t.z as f32],
        rerun::Quaternion::from_xyzw([q.i as f32, q.j as f32, q.k as f32, q.w as f32]),
    )
}

impl Recorder {
    /// A recorder that records nothing.
    pub fn disabled() -> Self {
        Recorder { rec: None, file: None, warned: false }
    }

    /// Records to `path` (through `path.part`) and, with `connect`, streams to the viewer at that
    /// URL as well (e.g. `rerun+http://127.0.0.1:9876/proxy`).
    pub fn create(path: Option<&Path>, connect: Option<&str>) -> Result<Self, RecordError> {
        let builder = rerun::RecordingStreamBuilder::new("uwrecon");
        let mut sinks: Vec<Box<dyn rerun::sink::LogSink>> = Vec::new();
        let mut file = None;
        if let Some(path) = path {
            let part = uw_common::fs::part_path(path);
            let sink = rerun::sink::FileSink::new(&part).map_err(|e| RecordError::File {
                what: "creating",
                path: part.clone(),
                source: std::io::Error::other(e.to_string()),
            })?;
            sinks.push(Box::new(sink));
            file = Some((part, path.to_path_buf()));
        }
        if let Some(url) = connect {
            let Ok(rerun::external::re_uri::RedapUri::Proxy(uri)) = url.parse() else {
                return Err(RecordError::Url(url.to_string()));
            };
            sinks.push(Box::new(rerun::sink::GrpcSink::new(uri)));
        }
        if sinks.is_empty() {
            return Ok(Self::disabled());
        }
        let rec = builder.set_sinks(sinks).map_err(|e| RecordError::Stream(format!("starting: {e}")))?;
        Ok(Recorder { rec: Some(rec), file, warned: false })
    }

    /// True when something is recorded.
    pub fn enabled(&self) -> bool {
        self.rec.is_some()
    }

    fn check(&mut self, r: rerun::RecordingStreamResult<()>) {
        if let Err(e) = r
            && !std::mem::replace(&mut self.warned, true)
        {
            log::warn!("rerun recording: {e} (further errors not shown)");
        }
    }

    fn at_bag_time(&self, rec: &RecordingStream, stamp_ns: u64) {
        rec.reset_time();
        rec.set_timestamp_nanos_since_epoch(BAG_TIME, stamp_ns as i64);
    }

    fn at_step(&self, rec: &RecordingStream, step: u64, train_seconds: f64) {
        rec.reset_time();
        rec.set_time_sequence(STEP, step as i64);
        rec.set_duration_secs("train_time", train_seconds);
    }

    /// The world frame (ROS axes) and the odometry trajectory (base positions).
    pub fn world(&mut self, world_frame: &str, trajectory: &[[f32; 3]]) {
        let Some(rec) = self.rec.clone() else { return };
        let r = (|| {
            rec.log_static(world_frame, &rerun::ViewCoordinates::FLU())?;
            rec.log_static(
                format!("{world_frame}/trajectory"),
                &rerun::LineStrips3D::new([trajectory.to_vec()]).with_colors([rerun::Color::from_rgb(255, 200, 0)]),
            )
        })();
        self.check(r);
    }

    /// One frame of the stream: raw and enhanced images, and the live camera.
    pub fn frame(
        &mut self,
        world_frame: &str,
        stamp_ns: u64,
        raw: Option<&image::RgbImage>,
        enhanced: Option<&image::RgbImage>,
        pose: &Isometry3<f64>,
        intr: &Intrinsics,
    ) {
        let Some(rec) = self.rec.clone() else { return };
        self.at_bag_time(&rec, stamp_ns);
        let r = (|| {
            for (name, img) in [("raw", raw), ("enhanced", enhanced)] {
                if let Some(bytes) = img.and_then(jpeg) {
                    rec.log(format!("frames/{name}"), &rerun::EncodedImage::from_file_contents(bytes))?;
                }
            }
            let cam = format!("{world_frame}/camera");
            rec.log(cam.as_str(), &transform(pose))?;
            rec.log(cam.as_str(), &pinhole(intr))
        })();
        self.check(r);
    }

    /// A keyframe: a camera at its pose with its image, from its bag time on.
    pub fn keyframe(
        &mut self,
        world_frame: &str,
        frame_index: usize,
        stamp_ns: u64,
        pose: &Isometry3<f64>,
        intr: &Intrinsics,
        img: &image::RgbImage,
    ) {
        let Some(rec) = self.rec.clone() else { return };
        self.at_bag_time(&rec, stamp_ns);
        let r = (|| {
            let entity = format!("{world_frame}/keyframes/frame_{frame_index:04}");
            rec.log(entity.as_str(), &transform(pose))?;
            rec.log(entity.as_str(), &pinhole(intr))?;
            if let Some(bytes) = jpeg(img) {
                rec.log(entity.as_str(), &rerun::EncodedImage::from_file_contents(bytes))?;
            }
            Ok(())
        })();
        self.check(r);
    }

    /// Scalars of one training step.
    pub fn training(&mut self, step: u64, train_seconds: f64, loss: f32, samples_per_ray: f64) {
        let Some(rec) = self.rec.clone() else { return };
        self.at_step(&rec, step, train_seconds);
        let r = (|| {
            rec.log("train/loss", &rerun::Scalars::new([loss as f64]))?;
            rec.log("train/samples_per_ray", &rerun::Scalars::new([samples_per_ray]))
        })();
        self.check(r);
    }

    /// Held-out scores at one moment of training.
    pub fn evaluation(&mut self, step: u64, train_seconds: f64, psnr_db: f64, csnr_db: f64, ssim: f64) {
        let Some(rec) = self.rec.clone() else { return };
        self.at_step(&rec, step, train_seconds);
        let r = (|| {
            rec.log("eval/psnr_db", &rerun::Scalars::new([psnr_db]))?;
            rec.log("eval/csnr_db", &rerun::Scalars::new([csnr_db]))?;
            rec.log("eval/ssim", &rerun::Scalars::new([ssim]))
        })();
        self.check(r);
    }

    /// A standalone image (e.g. a node's output frame) under `entity` on the bag timeline.
    pub fn image(&mut self, entity: &str, stamp_ns: u64, img: &image::RgbImage) {
        let Some(rec) = self.rec.clone() else { return };
        self.at_bag_time(&rec, stamp_ns);
        let r = match jpeg(img) {
            Some(bytes) => rec.log(entity, &rerun::EncodedImage::from_file_contents(bytes)),
            None => Ok(()),
        };
        self.check(r);
    }

    /// A render with its depth (metres) and, when given, the real frame at the same pose, under
    /// `entity` on the step timeline.
    pub fn render(
        &mut self,
        entity: &str,
        step: u64,
        train_seconds: f64,
        rendered: &RenderView,
        real: Option<&image::RgbImage>,
    ) {
        let Some(rec) = self.rec.clone() else { return };
        self.at_step(&rec, step, train_seconds);
        let r = self.log_render(&rec, entity, rendered, real);
        self.check(r);
    }

    fn log_render(
        &self,
        rec: &RecordingStream,
        entity: &str,
        rendered: &RenderView,
        real: Option<&image::RgbImage>,
    ) -> rerun::RecordingStreamResult<()> {
        let size = [rendered.width, rendered.height];
        rec.log(format!("{entity}/render"), &rerun::Image::from_rgb24(rendered.rgb.to_vec(), size))?;
        let depth: Vec<u8> = rendered.depth.iter().flat_map(|d| d.to_le_bytes()).collect();
        rec.log(
            format!("{entity}/depth"),
            &rerun::DepthImage::from_data_type_and_bytes(depth, size, rerun::datatypes::ChannelDatatype::F32)
                .with_meter(1.0),
        )?;
        if let Some(real) = real.and_then(jpeg) {
            rec.log(format!("{entity}/real"), &rerun::EncodedImage::from_file_contents(real))?;
        }
        Ok(())
    }

    /// One frame of the fly-through: the camera at its pose with the render and depth.
    pub fn flythrough(
        &mut self,
        world_frame: &str,
        n: usize,
        pose: &Isometry3<f64>,
        intr: &Intrinsics,
        rendered: &RenderView,
    ) {
        let Some(rec) = self.rec.clone() else { return };
        rec.reset_time();
        rec.set_time_sequence(FLYTHROUGH, n as i64);
        let r = (|| {
            let entity = format!("{world_frame}/flythrough");
            rec.log(entity.as_str(), &transform(pose))?;
            rec.log(entity.as_str(), &pinhole(intr))?;
            self.log_render(&rec, &entity, rendered, None)
        })();
        self.check(r);
    }

    /// The NeRF's occupied region (cell centres in the world frame) at a training step.
    pub fn occupancy(&mut self, world_frame: &str, step: u64, train_seconds: f64, centres: &[[f32; 3]], radius: f32) {
        let Some(rec) = self.rec.clone() else { return };
        self.at_step(&rec, step, train_seconds);
        let r = rec.log(
            format!("{world_frame}/nerf/occupied"),
            &rerun::Points3D::new(centres.iter().copied()).with_radii([radius]),
        );
        self.check(r);
    }

    /// The keyframes' camera paths (world frame) at a training step: as odometry gave them
    /// (`{world}/keyframe_path/odometry`) and refined (`{world}/keyframe_path/refined`).
    pub fn keyframe_paths(
        &mut self,
        world_frame: &str,
        step: u64,
        train_seconds: f64,
        odometry: &[[f32; 3]],
        refined: &[[f32; 3]],
    ) {
        let Some(rec) = self.rec.clone() else { return };
        self.at_step(&rec, step, train_seconds);
        let r = (|| {
            for (name, path, color) in [("odometry", odometry, [255, 200, 0]), ("refined", refined, [0, 200, 255])] {
                rec.log(
                    format!("{world_frame}/keyframe_path/{name}"),
                    &rerun::LineStrips3D::new([path.to_vec()])
                        .with_colors([rerun::Color::from_rgb(color[0], color[1], color[2])]),
                )?;
            }
            Ok(())
        })();
        self.check(r);
    }

    /// Flushes everything and moves the file to its final name.
    pub fn finish(mut self) -> Result<(), RecordError> {
        if let Some(rec) = self.rec.take() {
            rec.flush_blocking().map_err(|e| RecordError::Stream(format!("flushing: {e}")))?;
            rec.disconnect();
        }
        if let Some((part, path)) = self.file.take() {
            let file_error = |what: &'static str, path: PathBuf| move |source| RecordError::File { what, path, source };
            std::fs::File::open(&part).and_then(|f| f.sync_all()).map_err(file_error("syncing", part.clone()))?;
            std::fs::rename(&part, &path).map_err(file_error("moving to its name", part.clone()))?;
            uw_common::fs::sync_parent(&path);
        }
        Ok(())
    }
}
