//! `uwrecon export`: a colored point cloud of a trained NeRF as binary PLY. Like nerfstudio's
//! `ns-export pointcloud`, every keyframe is rendered (at a reduced resolution) and each pixel
//! whose ray ends on a surface within the visibility range becomes a point at its expected
//! depth, with the rendered color; rays that only see water give no point.

use std::path::Path;

use anyhow::Context;
use nalgebra::Point3;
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
        (kf.pose, kf.intrinsics.scaled(scale))
    };
    let r = trainer.render(&pose, &intr)?;
    // a ray ending this close to `far` saw water, not a surface
    let far = 0.95 * trainer.config().march.far_m as f32;
    for (i, (&z, rgb)) in r.depth.iter().zip(&r.rgb).enumerate() {
        if !(z.is_finite() && z > 0.0 && z < far) {
            continue;
        }
        let (u, v) = ((i % r.width as usize) as f64 + 0.5, (i / r.width as usize) as f64 + 0.5);
        let z = z as f64;
        let p = pose * Point3::new((u - intr.cx) / intr.fx * z, (v - intr.cy) / intr.fy * z, z);
        out.push(([p.x as f32, p.y as f32, p.z as f32], rgb.map(|c| (c.clamp(0.0, 1.0) * 255.0 + 0.5) as u8)));
    }
    Ok(())
}

/// Renders every keyframe of the model at `scale` and writes the points to `ply` (atomically).
pub fn export_ply(
    model: &Path,
    ply: &Path,
    scale: f64,
    backend: uw_nerf::BackendChoice,
    progress: bool,
) -> anyhow::Result<ExportSummary> {
    anyhow::ensure!(scale > 0.0 && scale <= 1.0, "--scale must be in (0, 1], got {scale}");
    let mut trainer = Trainer::load_on(&crate::nerf::checkpoint_path(model), backend)?;
    let views = trainer.keyframes().len();
    let bar = crate::progress::bar(progress, views as u64, "export");
    let mut points = Vec::new();
    for k in 0..views {
        points_of(&mut trainer, k, scale, &mut points)?;
        bar.inc(1);
    }
    bar.finish_and_clear();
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
