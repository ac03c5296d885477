//! The keyframe archive: every keyframe of a survey on disk, so that a tile whose checkpoint is
//! lost can be retrained. One keyframe is two files in the archive folder: `kf_ID.png` (its
//! pixels, lossless) and `kf_ID.json` (a [`KeyframeRecord`], as checkpoints describe keyframes), each
//! written atomically, the JSON last: a keyframe is archived once its JSON is there.

use std::io::Read;
use std::path::{Path, PathBuf};

use nalgebra::Isometry3;
use uw_msgs::Intrinsics;
use uw_msgs::geometry::PoseVariance;
use uw_nerf::checkpoint::KeyframeRecord;

/// Largest archived image side read back, pixels (the decoder allocates no more).
pub const MAX_SIDE: u32 = 8192;

/// Largest keyframe description read back, bytes.
const MAX_JSON_BYTES: u64 = 64 * 1024;

/// A keyframe as archived (its pixels apart).
#[derive(Debug, Clone, PartialEq)]
pub struct ArchivedKeyframe {
    /// Its id in every tile.
    pub id: u64,
    /// The camera.
    pub intrinsics: Intrinsics,
    /// Camera-to-world odometry pose.
    pub pose: Isometry3<f64>,
    /// Image stamp, ns.
    pub stamp_ns: Option<u64>,
    /// The odometry pose's variances.
    pub pose_variance: Option<PoseVariance>,
}

/// What reading an archived keyframe met.
#[derive(Debug, thiserror::Error)]
pub enum ArchiveError {
    /// A file could not be read or written.
    #[error("{0}: {1}")]
    Io(PathBuf, std::io::Error),
    /// A file is not what the archive writes.
    #[error("{0}: {1}")]
    Corrupt(PathBuf, String),
}

/// The archive folder.
#[derive(Debug)]
pub struct KeyframeArchive {
    dir: PathBuf,
    next_id: u64,
}

impl KeyframeArchive {
    /// The archive in `dir` (made when missing).
    pub fn open(dir: &Path) -> std::io::Result<Self> {
        std::fs::create_dir_all(dir)?;
        let mut next_id = 0;
        for entry in std::fs::read_dir(dir)? {
            if let Some(id) = entry?.file_name().to_str().and_then(description_id) {
                next_id = next_id.max(id + 1);
            }
        }
        Ok(KeyframeArchive { dir: dir.into(), next_id })
    }

    /// One more than the largest id archived (0 when empty).
    pub fn next_id(&self) -> u64 {
        self.next_id
    }

    /// Whether keyframe `id` is archived (its description is there).
    pub fn contains(&self, id: u64) -> bool {
        self.paths(id).1.is_file()
    }

    fn paths(&self, id: u64) -> (PathBuf, PathBuf) {
        (self.dir.join(format!("kf_{id}.png")), self.dir.join(format!("kf_{id}.json")))
    }

    /// Archives a keyframe with its `rgb` pixels (`intrinsics.width × height` RGB8).
    pub fn store(&mut self, keyframe: &ArchivedKeyframe, rgb: &[u8]) -> Result<(), ArchiveError> {
        let (png, json) = self.paths(keyframe.id);
        let Intrinsics { width, height, .. } = keyframe.intrinsics;
        let image = image::RgbImage::from_raw(width, height, rgb.to_vec())
            .ok_or_else(|| ArchiveError::Corrupt(png.clone(), format!("{} values for {width}x{height}", rgb.len())))?;
        let mut bytes = Vec::new();
        image
            .write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png)
            .map_err(|e| ArchiveError::Corrupt(png.clone(), e.to_string()))?;
        uw_common::write_atomic(&png, &bytes).map_err(|e| ArchiveError::Io(png, e))?;
        let k = keyframe;
        let description = KeyframeRecord::new(k.id, k.intrinsics, &k.pose, k.stamp_ns, k.pose_variance);
        let text = serde_json::to_vec(&description).map_err(|e| ArchiveError::Corrupt(json.clone(), e.to_string()))?;
        uw_common::write_atomic(&json, &text).map_err(|e| ArchiveError::Io(json, e))?;
        self.next_id = self.next_id.max(keyframe.id + 1);
        Ok(())
    }

    /// The archived keyframes from id `from_id` on that `wanted` picks (by their description),
    /// in id order, each with its pixels or what was wrong with its files.
    pub fn keyframes<'a>(
        &'a self,
        from_id: u64,
        mut wanted: impl FnMut(&ArchivedKeyframe) -> bool + 'a,
    ) -> impl Iterator<Item = Result<(ArchivedKeyframe, Vec<u8>), ArchiveError>> + 'a {
        let mut ids: Vec<u64> = std::fs::read_dir(&self.dir)
            .into_iter()
            .flatten()
            .flatten()
            .filter_map(|e| e.file_name().to_str().and_then(description_id))
            .filter(|id| *id >= from_id)
            .collect();
        ids.sort_unstable();
        ids.into_iter().filter_map(move |id| match self.read_description(id) {
            Ok(k) if !wanted(&k) => None,
            Ok(k) => Some(self.read_pixels(&k).map(|rgb| (k, rgb))),
            Err(e) => Some(Err(e)),
        })
    }

    fn read_description(&self, id: u64) -> Result<ArchivedKeyframe, ArchiveError> {
        let (_, path) = self.paths(id);
        let mut text = Vec::new();
        std::fs::File::open(&path)
            .and_then(|f| f.take(MAX_JSON_BYTES).read_to_end(&mut text))
            .map_err(|e| ArchiveError::Io(path.clone(), e))?;
        let d: KeyframeRecord =
            serde_json::from_slice(&text).map_err(|e| ArchiveError::Corrupt(path.clone(), e.to_string()))?;
        let corrupt = |m: String| ArchiveError::Corrupt(path.clone(), m);
        if d.id != id {
            return Err(corrupt(format!("describes keyframe {}", d.id)));
        }
        d.intrinsics.validate().map_err(|e| corrupt(e.to_string()))?;
        if d.intrinsics.width > MAX_SIDE || d.intrinsics.height > MAX_SIDE {
            return Err(corrupt(format!("image {}x{} beyond {MAX_SIDE}", d.intrinsics.width, d.intrinsics.height)));
        }
        let pose = d.checked_pose().map_err(corrupt)?;
        Ok(ArchivedKeyframe {
            id,
            intrinsics: d.intrinsics,
            pose,
            stamp_ns: d.stamp_ns,
            pose_variance: d.pose_variance,
        })
    }

    fn read_pixels(&self, k: &ArchivedKeyframe) -> Result<Vec<u8>, ArchiveError> {
        let (path, _) = self.paths(k.id);
        let corrupt = |m: String| ArchiveError::Corrupt(path.clone(), m);
        let mut reader = image::ImageReader::open(&path).map_err(|e| ArchiveError::Io(path.clone(), e))?;
        reader.set_format(image::ImageFormat::Png);
        let mut limits = image::Limits::default();
        limits.max_image_width = Some(k.intrinsics.width);
        limits.max_image_height = Some(k.intrinsics.height);
        limits.max_alloc = Some(4 * u64::from(k.intrinsics.width) * u64::from(k.intrinsics.height) + (1 << 20));
        reader.limits(limits);
        let image = reader.decode().map_err(|e| corrupt(e.to_string()))?.into_rgb8();
        if (image.width(), image.height()) != (k.intrinsics.width, k.intrinsics.height) {
            return Err(corrupt(format!(
                "{}x{} pixels, its description says {}x{}",
                image.width(),
                image.height(),
                k.intrinsics.width,
                k.intrinsics.height
            )));
        }
        Ok(image.into_raw())
    }
}

/// The id of a description file name (`kf_ID.json`).
fn description_id(name: &str) -> Option<u64> {
    name.strip_prefix("kf_")?.strip_suffix(".json")?.parse().ok()
}
