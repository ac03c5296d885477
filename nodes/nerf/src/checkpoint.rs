//! Checkpoints: the whole trainer state (configuration, weights, Adam moments, occupancy grid,
//! keyframes with poses and pixels, step and counters) in one versioned file, written
//! atomically (`.part`, fsync, rename).
//!
//! Layout (little-endian): `b"UWNERFCK"`, format version (u32), header length (u64), the
//! header (JSON), the binary sections the header announces in this order — parameters, Adam
//! m, Adam v (f32 each), occupancy block keys (3 × i32 each), occupancy densities (f32),
//! keyframe pixels (u8) — and a CRC-32 of everything before it. Reading checks the CRC, the
//! version, and every announced length against the file size before it allocates anything.

use std::io::Write;
use std::path::Path;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::backend::BackendState;
use crate::camera::{Camera, Intrinsics, validate_pose};
use crate::config::NerfConfig;
use crate::error::NerfError;
use crate::gpu::BackendChoice;
use crate::occupancy::OccupancyGrid;
use crate::poses::{LearntCorrection, PoseCorrection, PoseCounters};
use crate::trainer::{FrameSource, Keyframe, Trainer, TrainerCounters};

/// File magic.
pub const MAGIC: &[u8; 8] = b"UWNERFCK";
/// Format version this build writes. Version 4 added each keyframe's stamp and pose
/// correction; version 3 files still load (no stamps, zero corrections).
pub const VERSION: u32 = 4;
/// The oldest format version this build reads.
pub const OLDEST_READABLE_VERSION: u32 = 3;
/// The checkpoint's name inside a model folder.
pub const FILE_NAME: &str = "checkpoint.uwnerf";

#[derive(Serialize, Deserialize)]
struct Header {
    config: NerfConfig,
    step: u64,
    next_id: u64,
    origin: Option<[f64; 3]>,
    skipped_steps: u64,
    /// Added within version 4: absent in older files (none counted).
    #[serde(default)]
    dropped_rays: u64,
    evicted_keyframes: u64,
    occupancy_updates: u64,
    adam_step: u64,
    params: usize,
    occupancy_blocks: usize,
    occupancy_cells: usize,
    keyframes: Vec<KeyframeHeader>,
    backend: String,
    #[serde(default)]
    pose_counters: PoseCounters,
    /// Added within version 4: absent in older files (unknown).
    #[serde(default)]
    frame_source: FrameSource,
}

/// A keyframe's camera, odometry pose, stamp and variances as a checkpoint describes it (JSON),
/// and the survey tiles' keyframe archive too.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KeyframeRecord {
    /// Its id.
    pub id: u64,
    /// The camera.
    pub intrinsics: Intrinsics,
    /// Camera-to-world translation.
    pub translation: [f64; 3],
    /// Camera-to-world rotation, quaternion x, y, z, w.
    pub rotation: [f64; 4],
    /// Image stamp, ns (added within version 4: absent in older files).
    #[serde(default)]
    pub stamp_ns: Option<u64>,
    /// The odometry pose's variances (added within version 4: absent in older files).
    #[serde(default)]
    pub pose_variance: Option<uw_msgs::geometry::PoseVariance>,
}

impl KeyframeRecord {
    /// The record of a keyframe with camera-to-world `pose`.
    pub fn new(
        id: u64,
        intrinsics: Intrinsics,
        pose: &Isometry3<f64>,
        stamp_ns: Option<u64>,
        pose_variance: Option<uw_msgs::geometry::PoseVariance>,
    ) -> Self {
        let (t, q) = (pose.translation.vector, pose.rotation.quaternion());
        KeyframeRecord {
            id,
            intrinsics,
            translation: [t.x, t.y, t.z],
            rotation: [q.i, q.j, q.k, q.w],
            stamp_ns,
            pose_variance,
        }
    }

    /// The pose, checked with the variances: a finite pose with a unit rotation, finite
    /// variances ≥ 0 (the error says what is wrong).
    pub fn checked_pose(&self) -> Result<Isometry3<f64>, String> {
        let [x, y, z, w] = self.rotation;
        let pose = Isometry3::from_parts(
            Translation3::new(self.translation[0], self.translation[1], self.translation[2]),
            UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
        );
        validate_pose(&pose).map_err(|e| e.to_string())?;
        if let Some(v) = &self.pose_variance
            && !v.diagonal.iter().all(|x| x.is_finite() && *x >= 0.0)
        {
            return Err(format!("pose variances {:?} are not finite and ≥ 0", v.diagonal));
        }
        Ok(pose)
    }
}

#[derive(Serialize, Deserialize)]
struct KeyframeHeader {
    #[serde(flatten)]
    record: KeyframeRecord,
    exposure_slot: u32,
    #[serde(default)]
    correction: PoseCorrection,
}

struct CrcWriter<'a> {
    inner: &'a mut dyn Write,
    crc: crc32fast::Hasher,
}

impl Write for CrcWriter<'_> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.crc.update(&buf[..n]);
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

fn write_f32s(w: &mut impl Write, v: &[f32]) -> std::io::Result<()> {
    let mut buf = Vec::with_capacity(64 * 1024);
    for chunk in v.chunks(16 * 1024) {
        buf.clear();
        chunk.iter().for_each(|x| buf.extend_from_slice(&x.to_le_bytes()));
        w.write_all(&buf)?;
    }
    Ok(())
}

impl Trainer {
    /// Saves the whole state to `path` atomically; the previous file stays whole until the new
    /// one is complete.
    pub fn save(&self, path: &Path) -> Result<(), NerfError> {
        let state = self.backend.state()?;
        let (keys, mut density) = self.grid.to_parts();
        if let Some(newer) = self.backend.occupancy_estimates(&self.grid)? {
            density = newer;
        }
        let header = Header {
            config: self.config.clone(),
            step: self.step,
            next_id: self.next_id,
            origin: self.origin.map(|o| [o.x, o.y, o.z]),
            skipped_steps: self.counters.skipped_steps,
            dropped_rays: self.counters.dropped_rays,
            evicted_keyframes: self.counters.evicted_keyframes,
            occupancy_updates: self.counters.occupancy_updates,
            adam_step: state.adam_step,
            params: state.params.len(),
            occupancy_blocks: keys.len(),
            occupancy_cells: density.len(),
            keyframes: self
                .keyframes
                .iter()
                .map(|k| KeyframeHeader {
                    record: KeyframeRecord::new(k.id, k.intrinsics, &k.pose, k.stamp_ns, k.pose_variance),
                    exposure_slot: k.exposure_slot,
                    correction: k.correction(),
                })
                .collect(),
            backend: self.backend.describe(),
            pose_counters: self.counters.poses,
            frame_source: self.frame_source,
        };
        let json = serde_json::to_vec(&header).map_err(|e| NerfError::Io(path.into(), std::io::Error::other(e)))?;
        uw_common::write_atomic_with(path, |w| {
            let mut cw = CrcWriter { inner: w, crc: crc32fast::Hasher::new() };
            cw.write_all(MAGIC)?;
            cw.write_all(&VERSION.to_le_bytes())?;
            cw.write_all(&(json.len() as u64).to_le_bytes())?;
            cw.write_all(&json)?;
            write_f32s(&mut cw, &state.params)?;
            write_f32s(&mut cw, &state.adam_m)?;
            write_f32s(&mut cw, &state.adam_v)?;
            let mut kb = Vec::with_capacity(keys.len() * 12);
            keys.iter().flatten().for_each(|v| kb.extend_from_slice(&v.to_le_bytes()));
            cw.write_all(&kb)?;
            write_f32s(&mut cw, &density)?;
            for k in &self.keyframes {
                cw.write_all(&k.rgb)?;
            }
            let crc = cw.crc.finalize();
            w.write_all(&crc.to_le_bytes())
        })
        .map_err(|e| NerfError::Io(path.into(), e))
    }

    /// Loads a checkpoint into a CPU trainer.
    pub fn load(path: &Path) -> Result<Trainer, NerfError> {
        Self::load_on(path, BackendChoice::Cpu)
    }

    /// Loads a checkpoint into a trainer on the backend `choice` names.
    pub fn load_on(path: &Path, choice: BackendChoice) -> Result<Trainer, NerfError> {
        let bytes = std::fs::read(path).map_err(|e| NerfError::Io(path.into(), e))?;
        Self::from_checkpoint_bytes_on(&bytes, path, choice)
    }

    /// Parses checkpoint bytes into a CPU trainer (`path` only names the source in errors).
    pub fn from_checkpoint_bytes(bytes: &[u8], path: &Path) -> Result<Trainer, NerfError> {
        Self::from_checkpoint_bytes_on(bytes, path, BackendChoice::Cpu)
    }

    /// [`Trainer::from_checkpoint_bytes`] on the backend `choice` names.
    pub fn from_checkpoint_bytes_on(bytes: &[u8], path: &Path, choice: BackendChoice) -> Result<Trainer, NerfError> {
        let bad = |reason: String| NerfError::Checkpoint { path: path.into(), reason };
        if bytes.len() < 24 || &bytes[..8] != MAGIC {
            return Err(bad("not a uwrecon NeRF checkpoint (magic missing)".into()));
        }
        let version = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
        if !(OLDEST_READABLE_VERSION..=VERSION).contains(&version) {
            return Err(bad(format!(
                "format version {version}, this build reads versions {OLDEST_READABLE_VERSION} to {VERSION}{}",
                if version < OLDEST_READABLE_VERSION {
                    " (made by an older uwrecon: version 2 added the water medium; train again)"
                } else {
                    ""
                }
            )));
        }
        let (body, crc) = bytes.split_at(bytes.len() - 4);
        let want = u32::from_le_bytes([crc[0], crc[1], crc[2], crc[3]]);
        if crc32fast::hash(body) != want {
            return Err(bad("checksum mismatch: the file is truncated or corrupt".into()));
        }
        let mut len8 = [0u8; 8];
        len8.copy_from_slice(&body[12..20]);
        let hlen = u64::from_le_bytes(len8);
        let rest = &body[20..];
        if hlen > rest.len() as u64 {
            return Err(bad(format!("header length {hlen} exceeds the file")));
        }
        let (hjson, mut data) = rest.split_at(hlen as usize);
        let h: Header = serde_json::from_slice(hjson).map_err(|e| bad(format!("header: {e}")))?;
        // every section's size, checked against what is there before anything is allocated
        let mut need: u128 = 3 * 4 * h.params as u128 + 12 * h.occupancy_blocks as u128 + 4 * h.occupancy_cells as u128;
        for k in h.keyframes.iter().map(|k| &k.record) {
            k.intrinsics.validate().map_err(|e| bad(format!("keyframe {}: {e}", k.id)))?;
            need += 3 * k.intrinsics.width as u128 * k.intrinsics.height as u128;
        }
        if need != data.len() as u128 {
            return Err(bad(format!("sections need {need} bytes, the file holds {}", data.len())));
        }
        // the backend allocates what the configuration asks for: only as much as the file holds
        let model_params = h.config.model().map_err(|e| bad(format!("config: {e}")))?.param_count();
        if model_params != h.params {
            return Err(bad(format!("the configuration's model has {model_params} parameters, the file {}", h.params)));
        }
        let mut trainer = Trainer::on(h.config.clone(), choice).map_err(|e| match e {
            NerfError::Backend(_) => e,
            e => bad(e.to_string()),
        })?;
        let mut take = |n: usize| {
            let (a, b) = data.split_at(n);
            data = b;
            a
        };
        let f32s =
            |b: &[u8]| b.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect::<Vec<f32>>();
        let params = f32s(take(4 * h.params));
        let adam_m = f32s(take(4 * h.params));
        let adam_v = f32s(take(4 * h.params));
        let keys = take(12 * h.occupancy_blocks)
            .chunks_exact(12)
            .map(|c| std::array::from_fn(|a| i32::from_le_bytes([c[4 * a], c[4 * a + 1], c[4 * a + 2], c[4 * a + 3]])))
            .collect();
        let density = f32s(take(4 * h.occupancy_cells));
        let grid = OccupancyGrid::from_parts(h.config.occupancy.clone(), h.config.march.min_step_m, keys, density)
            .ok_or_else(|| bad("occupancy grid sections do not fit together".into()))?;
        let origin = h.origin.map(|o| Vector3::new(o[0], o[1], o[2]));
        if h.keyframes.len() > h.config.train.max_keyframes || (!h.keyframes.is_empty() && origin.is_none()) {
            return Err(bad("keyframes do not fit the configuration".into()));
        }
        let mut keyframes = Vec::with_capacity(h.keyframes.len());
        let mut slot_taken = vec![false; h.config.train.max_keyframes + 1];
        for header in &h.keyframes {
            let (k, slot) = (&header.record, header.exposure_slot);
            match slot_taken.get_mut(slot as usize) {
                Some(t) if !*t => *t = true,
                _ => {
                    return Err(bad(format!("keyframe {}: exposure slot {slot} taken or out of range", k.id)));
                }
            }
            let pose = k.checked_pose().map_err(|e| bad(format!("keyframe {}: {e}", k.id)))?;
            if !header.correction.is_finite() {
                return Err(bad(format!("keyframe {}: pose correction is not finite", k.id)));
            }
            let rgb = take(3 * k.intrinsics.width as usize * k.intrinsics.height as usize).to_vec();
            let learnt = LearntCorrection::new(header.correction);
            let camera = Camera::from_pose(&learnt.value.apply(&pose), &origin.unwrap_or_default());
            keyframes.push(Keyframe {
                id: k.id,
                intrinsics: k.intrinsics,
                pose,
                rgb,
                exposure_slot: slot,
                stamp_ns: k.stamp_ns,
                pose_variance: k.pose_variance,
                learnt,
                camera,
            });
        }
        trainer.backend.load_state(BackendState { params, adam_m, adam_v, adam_step: h.adam_step }).map_err(bad)?;
        trainer.grid = grid;
        trainer.keyframes = keyframes;
        trainer.sync_exposure_slots(&[])?;
        trainer.origin = origin;
        trainer.step = h.step;
        trainer.next_id = h.next_id;
        trainer.counters = TrainerCounters {
            skipped_steps: h.skipped_steps,
            dropped_rays: h.dropped_rays,
            evicted_keyframes: h.evicted_keyframes,
            occupancy_updates: h.occupancy_updates,
            poses: h.pose_counters,
        };
        trainer.frame_source = h.frame_source;
        trainer.rng = uw_common::Rng::new(h.config.train.seed ^ h.step, 21);
        Ok(trainer)
    }
}
