//! `uwrecon keyframes`: the keyframe selection of `uw_keyframe` run offline over a bag, written
//! as a nerfstudio dataset (`images/*.png` + `transforms.json`, OpenGL camera axes, poses in
//! the odometry frame), with every frame's verdict in `selection.json`.

use std::collections::BTreeMap;
use std::path::Path;

use uw_bag::BagReader;
use uw_enhance::EnhanceConfig;
use uw_keyframe::params::KeyframeParams;
use uw_keyframe::select::{CandidateGate, Frame, Selected};

use crate::dive::{DatasetRecord, DatasetWriter, Ingest, IngestLoop, Ingested, Navigation};

/// Options of a run.
#[derive(Debug, Clone)]
pub struct KeyframeOptions {
    /// Image topic (default: the bag's only image topic).
    pub topic: Option<String>,
    /// Enhance frames before selection (`None` = select on raw frames).
    pub enhance: Option<EnhanceConfig>,
    /// Selection and pose parameters (keyframe_node's).
    pub params: KeyframeParams,
    /// Write every frame that has a pose instead of the selected keyframes (a dense dataset,
    /// e.g. to evaluate a NeRF on held-out frames).
    pub all_frames: bool,
}

impl Default for KeyframeOptions {
    fn default() -> Self {
        KeyframeOptions {
            topic: None,
            enhance: Some(EnhanceConfig::default()),
            params: KeyframeParams::default(),
            all_frames: false,
        }
    }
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
    pub keyframes: Vec<DatasetRecord>,
    /// Keyframes taken although blurred, to bound a gap in coverage.
    pub blurred_keyframes: usize,
    /// Every frame that had a pose, with its verdict (written to `selection.json`).
    pub selection: Vec<FrameVerdict>,
}

/// One frame's fate in the selection.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FrameVerdict {
    /// Its number in the bag's image stream.
    pub frame_index: usize,
    /// Image stamp, ns.
    pub timestamp_ns: u64,
    /// Sharpness (`uw_keyframe::sharpness::sharpness`).
    pub sharpness: f64,
    /// The first gate it failed, or `Candidate` (`AllFrames` with `--all-frames`).
    pub verdict: String,
    /// Whether it became a keyframe.
    pub keyframe: bool,
}

/// Runs the selection over `bag` and writes the dataset to `out`.
pub fn select_keyframes(
    bag: &BagReader,
    out: &Path,
    opts: &KeyframeOptions,
    progress: bool,
) -> anyhow::Result<KeyframeSummary> {
    let topic = crate::frames::choose_image_topic(bag, opts.topic.as_deref())?;
    let nav = Navigation::load(bag, &opts.params)?;
    let mut dataset = DatasetWriter::create(out)?;
    let mut selector = CandidateGate::new(opts.params.selection.clone())?;
    let mut ingest = Ingest::new(&nav, opts.enhance.clone())?;
    let mut summary = KeyframeSummary::default();
    let write = |(sel, img): (Selected, image::RgbImage), dataset: &mut DatasetWriter, blurred: &mut usize| {
        let f = &sel.frame;
        *blurred += usize::from(sel.blurred);
        dataset.add(&img, f.index, f.stamp_ns, &f.camera_pose, f.sharpness, sel.score)
    };
    crate::dive::ingest_topic(bag, &topic, &mut ingest, IngestLoop::new("keyframes", progress), |index, result| {
        summary.frames += 1;
        let f = match result {
            Ingested::Posed(f) => f,
            Ingested::Undecodable(_) => {
                summary.undecodable += 1;
                return Ok(());
            }
            Ingested::NoPose { .. } => {
                summary.no_pose += 1;
                return Ok(());
            }
        };
        let (timestamp_ns, sharpness) = (f.stamp_ns, f.sharpness);
        let mut verdict = |v: String| {
            *summary.verdicts.entry(v.clone()).or_default() += 1;
            summary.selection.push(FrameVerdict {
                frame_index: index,
                timestamp_ns,
                sharpness,
                verdict: v,
                keyframe: false,
            });
        };
        if opts.all_frames {
            verdict("AllFrames".into());
            dataset.add(&f.image, f.index, f.stamp_ns, &f.camera_pose, f.sharpness, 0.0)?;
            return Ok(());
        }
        let frame = Frame { index, stamp_ns: f.stamp_ns, camera_pose: f.camera_pose, sharpness: f.sharpness };
        let (v, chosen) = selector.offer(frame, || f.image);
        verdict(format!("{v:?}"));
        if let Some(chosen) = chosen {
            write(chosen, &mut dataset, &mut summary.blurred_keyframes)?;
        }
        Ok(())
    })?;
    if let Some(chosen) = selector.finish() {
        write(chosen, &mut dataset, &mut summary.blurred_keyframes)?;
    }
    dataset.finish(&nav.info, bag.path(), &topic, &nav.world_frame)?;
    let chosen: std::collections::BTreeSet<usize> = dataset.records.iter().map(|r| r.frame_index).collect();
    for f in &mut summary.selection {
        f.keyframe = opts.all_frames || chosen.contains(&f.frame_index);
    }
    uw_common::write_atomic(&out.join("selection.json"), serde_json::to_string_pretty(&summary.selection)?.as_bytes())?;
    summary.keyframes = dataset.records;
    Ok(summary)
}
