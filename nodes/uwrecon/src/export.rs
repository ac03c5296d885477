//! `uwrecon export`: a colored point cloud of a trained NeRF as binary PLY. Like nerfstudio's
//! `ns-export pointcloud`, every keyframe is rendered (at a reduced resolution) and each pixel
//! whose ray ends on a surface within the visibility range becomes a point at its expected
//! depth, with the rendered color; rays that only see water give no point. Also the model's
//! keyframes with their refined poses as a nerfstudio `transforms.json`.

use std::path::Path;

use anyhow::Context;
use uw_nerf::Trainer;

/// What an export wrote.
#[derive(Debug, Clone, Copy)]
pub struct ExportSummary {
    /// Points written.
    pub points: usize,
    /// Keyframes rendered.
    pub views: usize,
}

/// Points of one render: (position in the world frame, RGB8).
fn points_of(trainer: &mut Trainer, k: usize, scale: f64, out: &mut Vec<([f32; 3], [u8; 3])>) -> anyhow::Result<()> {
    let (pose, intr) = {
        let kf = &trainer.keyframes()[k];
        (kf.corrected_pose(), kf.intrinsics.scaled(scale))
    };
    let r = trainer.render(&pose, &intr)?;
    out.extend(r.surface_points(trainer.config().march.far_m as f32));
    Ok(())
}

/// The tile folder of a model folder or checkpoint, when the model was cut into tiles:
/// `tiles/` in the model folder (`uwrecon run`), or the checkpoint's name with `.tiles`
/// (nerf_node).
pub fn tiles_of(model: &Path) -> Option<std::path::PathBuf> {
    let checkpoint = crate::nerf::checkpoint_path(model);
    let beside = checkpoint.with_extension("tiles");
    let run = checkpoint.parent().map(|d| d.join("tiles"));
    [Some(beside), run].into_iter().flatten().find(|d| d.join(uw_session::submaps::TILING_FILE).is_file())
}

/// Renders every keyframe of the model at `scale` and writes the points to `ply` (atomically).
/// A model cut into tiles ([`tiles_of`]) is exported a tile at a time, each tile giving the
/// points within its core: one surface where tiles overlap, and the memory of one tile.
pub fn export_ply(
    model: &Path,
    ply: &Path,
    scale: f64,
    backend: uw_nerf::BackendChoice,
    progress: bool,
) -> anyhow::Result<ExportSummary> {
    anyhow::ensure!(scale > 0.0 && scale <= 1.0, "--scale must be in (0, 1], got {scale}");
    let mut points = Vec::new();
    let mut views = 0;
    match tiles_of(model) {
        None => {
            let mut trainer = Trainer::load_on(&crate::nerf::checkpoint_path(model), backend)?;
            views = trainer.keyframes().len();
            let bar = crate::progress::bar(progress, views as u64, "export");
            for k in 0..views {
                points_of(&mut trainer, k, scale, &mut points)?;
                bar.inc(1);
            }
            bar.finish_and_clear();
        }
        Some(dir) => {
            let (tiling, tiles) = uw_session::submaps::stored_tiles(&dir)?;
            let bar = crate::progress::bar(progress, tiles.len() as u64, "export tiles");
            let mut tile_points = Vec::new();
            for (tile, path) in tiles {
                let mut trainer = Trainer::load_on(&path, backend).with_context(|| format!("{tile}"))?;
                for k in 0..trainer.keyframes().len() {
                    points_of(&mut trainer, k, scale, &mut tile_points)?;
                }
                views += trainer.keyframes().len();
                let inside = |p: &[f32; 3]| {
                    let point = nalgebra::Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
                    tiling.core_tile(&point).is_ok_and(|t| t == tile)
                };
                points.extend(tile_points.drain(..).filter(|(p, _)| inside(p)));
                bar.inc(1);
            }
            bar.finish_and_clear();
        }
    }
    if let Some(dir) = ply.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    uw_common::write_atomic_with(ply, |w| {
        write!(
            w,
            "ply\nformat binary_little_endian 1.0\ncomment uwrecon NeRF point cloud, world frame odom, metres\n\
             element vertex {}\nproperty float x\nproperty float y\nproperty float z\n\
             property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
            points.len()
        )?;
        for (p, c) in &points {
            for v in p {
                w.write_all(&v.to_le_bytes())?;
            }
            w.write_all(c)?;
        }
        Ok(())
    })
    .with_context(|| format!("writing {}", ply.display()))?;
    Ok(ExportSummary { points: points.len(), views })
}

/// What a transforms export wrote.
#[derive(Debug, Clone, Copy)]
pub struct TransformsSummary {
    /// Keyframes written.
    pub frames: usize,
    /// Of them, with a pose correction.
    pub corrected: usize,
}

/// Writes the model's keyframes as a nerfstudio dataset: their pixels to
/// `images/kf_<id>.png` beside `out` and `out` (a `transforms.json`, atomically) with one frame
/// each. `transform_matrix` is the refined camera-to-world pose (OpenGL axes, odom frame), the
/// pose odometry gave under `odometry_transform_matrix`, the correction under
/// `pose_correction`, and the image stamp under `timestamp_ns` (when the keyframe has one).
pub fn export_transforms(model: &Path, out: &Path) -> anyhow::Result<TransformsSummary> {
    use uw_nerf::dataset::{CameraFields, FrameEntry, Transforms, opengl_from_optical};
    let trainer = Trainer::load(&crate::nerf::checkpoint_path(model))?;
    let dir = out.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let images = dir.join("images");
    std::fs::create_dir_all(&images).with_context(|| format!("creating {}", images.display()))?;
    let mut frames = Vec::with_capacity(trainer.keyframes().len());
    let mut corrected = 0;
    for kf in trainer.keyframes() {
        let (w, h) = (kf.intrinsics.width, kf.intrinsics.height);
        let img = image::RgbImage::from_raw(w, h, kf.rgb.clone())
            .ok_or_else(|| anyhow::anyhow!("keyframe {}: pixels do not fill {w}x{h}", kf.id))?;
        let name = format!("kf_{:06}.png", kf.id);
        crate::frames::write_png(&images.join(&name), &img)?;
        let c = kf.correction();
        corrected += usize::from(c != Default::default());
        let mut extra = serde_json::Map::new();
        if let Some(stamp) = kf.stamp_ns {
            extra.insert("timestamp_ns".into(), stamp.into());
        }
        extra.insert("odometry_transform_matrix".into(), serde_json::to_value(opengl_from_optical(&kf.pose))?);
        extra.insert(
            "pose_correction".into(),
            serde_json::json!({ "rotation_rad": c.rotation, "translation_m": c.translation }),
        );
        let k = &kf.intrinsics;
        frames.push(FrameEntry {
            file_path: format!("images/{name}"),
            transform_matrix: opengl_from_optical(&kf.corrected_pose()),
            camera: CameraFields {
                fl_x: Some(k.fx),
                fl_y: Some(k.fy),
                cx: Some(k.cx),
                cy: Some(k.cy),
                w: Some(w),
                h: Some(h),
                camera_angle_x: None,
            },
            extra,
        });
    }
    let mut extra = serde_json::Map::new();
    extra.insert("camera_model".into(), "OPENCV".into());
    let transforms = Transforms { camera: CameraFields::default(), frames, extra };
    let json = serde_json::to_vec_pretty(&transforms)?;
    uw_common::write_atomic(out, &json).with_context(|| format!("writing {}", out.display()))?;
    Ok(TransformsSummary { frames: transforms.frames.len(), corrected })
}
