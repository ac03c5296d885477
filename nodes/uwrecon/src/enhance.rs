//! `uwrecon enhance`: enhanced frames of a bag or a folder of frames, in order, with the
//! temporal chain of `uw_enhance` (the same library `enhance_node` runs).

use std::path::{Path, PathBuf};

use anyhow::Context;
use uw_bag::{BagReader, ReadOptions};
use uw_enhance::{EnhanceConfig, Enhancer};
use uw_msgs::image_conv::decode_image_message;

/// Reads the enhancement parameters from a YAML file: a ROS 2 params file
/// (`enhance_node: ros__parameters: {...}` or `/**: ros__parameters: {...}`), a file with an
/// `enhance:` section (the `uwrecon --config` layout), or the parameters at top level.
/// Unknown names and values out of range are errors that name them.
pub fn load_config(path: &Path) -> anyhow::Result<EnhanceConfig> {
    let config: EnhanceConfig = crate::config::load_section(path, "enhance_node", "enhance")?;
    config.validate().with_context(|| path.display().to_string())?;
    Ok(config)
}

/// Result of a run.
#[derive(Debug, Clone, Default)]
pub struct EnhanceSummary {
    /// Frames written.
    pub written: usize,
    /// Frames that could not be read, with the reason.
    pub failed: Vec<String>,
    /// Scene cuts detected.
    pub scene_cuts: usize,
}

/// Where frames come from.
pub enum FrameSource<'a> {
    /// Image messages of one topic of a bag, log-time order; output `frame_%04d.png` by
    /// message number (as `uwrecon frames` numbers them).
    Bag {
        /// The bag.
        bag: &'a BagReader,
        /// The image topic.
        topic: String,
    },
    /// PNG/JPEG files of a folder in name order; output under the same names (`.png`).
    Dir(Vec<PathBuf>),
}

/// The image files of a folder, sorted by name.
pub fn list_frames(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading folder {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg"))
        })
        .collect();
    files.sort();
    anyhow::ensure!(!files.is_empty(), "{}: no .png or .jpg frames", dir.display());
    Ok(files)
}

/// Enhances every frame of `source` into `out`. `progress` shows a progress bar on stderr.
pub fn enhance_frames(
    source: FrameSource<'_>,
    out: &Path,
    config: EnhanceConfig,
    progress: bool,
) -> anyhow::Result<EnhanceSummary> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut enhancer = Enhancer::new(config)?;
    let mut summary = EnhanceSummary::default();
    let mut dst = Vec::new();
    let mut step =
        |name: String, frame: Result<image::RgbImage, String>, summary: &mut EnhanceSummary| -> anyhow::Result<()> {
            let img = match frame {
                Ok(i) => i,
                Err(e) => {
                    log::warn!("{e}");
                    summary.failed.push(e);
                    return Ok(());
                }
            };
            let (w, h) = (img.width() as usize, img.height() as usize);
            dst.resize(w * h * 3, 0);
            let report = enhancer.enhance(img.as_raw(), w, h, &mut dst)?;
            summary.scene_cuts += report.scene_cut as usize;
            let out_img =
                image::RgbImage::from_raw(w as u32, h as u32, std::mem::take(&mut dst)).context("image size")?;
            crate::frames::write_png(&out.join(name), &out_img)?;
            dst = out_img.into_raw();
            summary.written += 1;
            Ok(())
        };
    match source {
        FrameSource::Bag { bag, topic } => {
            let total = crate::frames::message_count(bag, &topic)?;
            let bar = crate::progress::bar(progress, total, "enhance");
            let opts = ReadOptions { topics: Some(vec![topic.clone()]), ..Default::default() };
            for (i, msg) in bag.messages(&opts)?.enumerate() {
                let msg =
                    msg.with_context(|| format!("{} frames enhanced before the bag's damaged part", summary.written))?;
                let frame = decode_image_message(&msg.channel.type_name, &msg.data)
                    .map(|(_, rgb)| rgb)
                    .map_err(|e| format!("topic {} message {i} (log time {} ns): {e}", topic, msg.log_time));
                step(format!("frame_{i:04}.png"), frame, &mut summary)?;
                bar.inc(1);
            }
            bar.finish_and_clear();
        }
        FrameSource::Dir(files) => {
            let bar = crate::progress::bar(progress, files.len() as u64, "enhance");
            for f in files {
                let name = f.file_stem().map(|s| format!("{}.png", s.to_string_lossy())).unwrap_or_default();
                let frame = image::open(&f).map(|i| i.into_rgb8()).map_err(|e| format!("{}: {e}", f.display()));
                step(name, frame, &mut summary)?;
                bar.inc(1);
            }
            bar.finish_and_clear();
        }
    }
    Ok(summary)
}
