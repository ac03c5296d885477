//! `uwrecon frames`: every image message of a topic as `frame_%04d.png`, log-time order.

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use uw_bag::{BagReader, ReadOptions};
use uw_msgs::image_conv::{decode_image_message, is_image_type};

/// Image topics of a bag with their message counts, most messages first.
pub fn image_topics(bag: &BagReader) -> Result<Vec<(String, String, u64)>, uw_bag::BagError> {
    let info = bag.info()?;
    let mut topics: Vec<(String, String, u64)> = info
        .topics
        .values()
        .filter(|(ch, _)| is_image_type(&ch.type_name) && ch.is_ros2_cdr())
        .map(|(ch, n)| (ch.topic.clone(), ch.type_name.clone(), *n))
        .collect();
    topics.sort_by(|a, b| b.2.cmp(&a.2).then(a.0.cmp(&b.0)));
    Ok(topics)
}

/// Messages on `topic` (0 when it is not in the bag).
pub fn message_count(bag: &BagReader, topic: &str) -> Result<u64, uw_bag::BagError> {
    Ok(image_topics(bag)?.iter().find(|t| t.0 == topic).map(|t| t.2).unwrap_or(0))
}

/// Picks the image topic: the one given, or the only image topic of the bag.
pub fn choose_image_topic(bag: &BagReader, topic: Option<&str>) -> anyhow::Result<String> {
    let topics = image_topics(bag)?;
    if let Some(t) = topic {
        anyhow::ensure!(
            topics.iter().any(|(name, _, _)| name == t),
            "{}: topic {t} is not an image topic of this bag (image topics: {})",
            bag.path().display(),
            list(&topics)
        );
        return Ok(t.to_string());
    }
    match topics.as_slice() {
        [] => anyhow::bail!("{}: no sensor_msgs/Image or CompressedImage topic in this bag", bag.path().display()),
        [(name, _, _)] => Ok(name.clone()),
        _ => {
            anyhow::bail!("{}: several image topics ({}); choose one with --topic", bag.path().display(), list(&topics))
        }
    }
}

fn list(topics: &[(String, String, u64)]) -> String {
    if topics.is_empty() {
        return "none".into();
    }
    topics.iter().map(|(t, ty, n)| format!("{t} [{ty}, {n}]")).collect::<Vec<_>>().join(", ")
}

/// Result of an export.
#[derive(Debug, Clone, Default)]
pub struct FramesSummary {
    /// The topic exported.
    pub topic: String,
    /// Frames written.
    pub written: usize,
    /// Messages that could not be decoded (their numbers are left out), with the reason.
    pub failed: Vec<(usize, String)>,
    /// The output folder.
    pub out: PathBuf,
}

/// Writes every image of `topic` to `out/frame_%04d.png` (RGB, numbered in log-time order; a
/// message that fails to decode keeps its number free and is reported).
pub fn export_frames(bag: &BagReader, topic: &str, out: &Path) -> anyhow::Result<FramesSummary> {
    std::fs::create_dir_all(out)?;
    let opts = ReadOptions { topics: Some(vec![topic.to_string()]), ..Default::default() };
    let mut summary = FramesSummary { topic: topic.into(), out: out.to_path_buf(), ..Default::default() };
    let mut batch = Vec::new();
    let mut index = 0usize;
    let flush = |batch: &mut Vec<(usize, uw_bag::BagMessage<'_>)>, summary: &mut FramesSummary| {
        let results: Vec<(usize, Result<(), String>)> = batch
            .par_iter()
            .map(|(i, msg)| {
                let r = decode_image_message(&msg.channel.type_name, &msg.data)
                    .map_err(|e| format!("topic {} message {i} (log time {} ns): {e}", msg.channel.topic, msg.log_time))
                    .and_then(|(_, rgb)| {
                        write_png(&out.join(format!("frame_{i:04}.png")), &rgb).map_err(|e| format!("{e:#}"))
                    });
                (*i, r)
            })
            .collect();
        for (i, r) in results {
            match r {
                Ok(()) => summary.written += 1,
                Err(e) => {
                    log::warn!("{e}");
                    summary.failed.push((i, e));
                }
            }
        }
        batch.clear();
    };
    for msg in bag.messages(&opts)? {
        let msg = match msg {
            Ok(m) => m,
            Err(e) => {
                // keep every good frame before the damage, then report it
                flush(&mut batch, &mut summary);
                return Err(anyhow::Error::new(e)
                    .context(format!("{} frames written before the bag's damaged part", summary.written)));
            }
        };
        batch.push((index, msg));
        index += 1;
        if batch.len() >= 32 {
            flush(&mut batch, &mut summary);
        }
    }
    flush(&mut batch, &mut summary);
    Ok(summary)
}

/// Encodes `img` as PNG and writes it to `path` atomically (every image file the CLI writes).
pub fn write_png<P>(path: &Path, img: &image::ImageBuffer<P, Vec<P::Subpixel>>) -> anyhow::Result<()>
where
    P: image::PixelWithColorType,
    [P::Subpixel]: image::EncodableLayout,
{
    use anyhow::Context as _;
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .with_context(|| format!("encoding {}", path.display()))?;
    uw_common::write_atomic(path, &png).with_context(|| format!("writing {}", path.display()))
}
