//! Spatial submaps: a survey's seabed cut into square tiles of the world's x–y plane, each tile
//! a trainer of its own (hash grid, occupancy grid, water, keyframes), so that a long survey
//! never shares one hash grid among a kilometre of seabed and memory is bounded by the tiles in
//! memory, not by the length of the dive.
//!
//! - **Assignment.** A keyframe's *look point* is `look_distance_m` along its optical axis from
//!   its centre (where its view meets the seabed, roughly). It joins the tile whose core holds
//!   the look point and every neighbour whose core, grown by `overlap_m` on each side, holds it:
//!   near a border a keyframe trains both tiles, so each tile knows the seabed a little beyond
//!   its core and renders across the border agree.
//! - **Training** concentrates on the *current* tile: the one whose core holds the newest
//!   keyframe's look point.
//! - **Freezing.** Beyond `max_active_tiles` in memory, the least recently used tile (never the
//!   current one) is written to `tile_X_Y.uwnerf` in the tile folder (atomically, as every
//!   checkpoint) and dropped; it is loaded again when a keyframe or a view needs it. A tile
//!   whose file cannot be written stays in memory and the failure is reported.
//! - **Keyframes are archived** ([`archive`]) as they arrive, so a tile whose checkpoint is
//!   missing or corrupt when it is needed again is retrained from its keyframes; the other
//!   tiles are not touched.
//! - **Ids** are unique across tiles: a keyframe in two tiles has the same id in both.

pub mod archive;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Vector3};
use serde::{Deserialize, Serialize};
use uw_msgs::Intrinsics;
use uw_msgs::geometry::PoseVariance;
use uw_nerf::{BackendChoice, KeyframeImage, NerfConfig, NerfError, Trainer};

use archive::{ArchivedKeyframe, KeyframeArchive};

/// The farthest tile from the origin, in tiles along x or y: a look point beyond is refused
/// (an odometry fault, not a survey).
pub const MAX_TILE_INDEX: i64 = 1 << 20;

/// Largest `max_active_tiles`.
pub const MAX_ACTIVE_TILES: usize = 64;

/// How the scene is cut into tiles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SubmapConfig {
    /// Side of a tile's core, metres, 1–10000. Default 20: a lawnmower leg of a few tens of
    /// metres spans one or two tiles, and one hash grid of the default size holds 20 m of
    /// seabed at the detail it holds a 25 s dive.
    pub tile_m: f64,
    /// A tile also takes the keyframes whose look point lies within this distance outside its
    /// core, metres, in [0, tile_m / 2). Default 5: about two camera footprints at 2 m altitude.
    pub overlap_m: f64,
    /// The look point's distance along the optical axis, metres, 0–100. Default 3: a camera
    /// 2 m above the seabed looking 50° down sees it about 2.6 m away.
    pub look_distance_m: f64,
    /// Most tiles in memory, 1–64; beyond, the least recently used is frozen to disk.
    /// Default 4.
    pub max_active_tiles: usize,
}

impl Default for SubmapConfig {
    fn default() -> Self {
        SubmapConfig { tile_m: 20.0, overlap_m: 5.0, look_distance_m: 3.0, max_active_tiles: 4 }
    }
}

/// What submaps refuse.
#[derive(Debug, thiserror::Error)]
pub enum SubmapError {
    /// A parameter out of its range.
    #[error("invalid submap configuration: {0}")]
    Config(String),
    /// A pose whose look point is not finite or lies beyond the map.
    #[error("look point {0:?} is outside the map (±{MAX_TILE_INDEX} tiles)")]
    OutsideMap([f64; 2]),
    /// The tile folder or a tile's trainer failed.
    #[error(transparent)]
    Nerf(#[from] NerfError),
    /// The tile folder could not be made or read.
    #[error("tile folder {0}: {1}")]
    Io(PathBuf, std::io::Error),
}

/// A tile: its core is `[x·tile_m, (x+1)·tile_m) × [y·tile_m, (y+1)·tile_m)` of the world's x–y.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct TileId {
    /// Column (world x).
    pub x: i32,
    /// Row (world y).
    pub y: i32,
}

impl TileId {
    /// Its checkpoint's file name in the tile folder.
    pub fn file_name(&self) -> String {
        format!("tile_{}_{}.uwnerf", self.x, self.y)
    }

    /// The tile a checkpoint file name names (`tile_X_Y.uwnerf`).
    pub fn from_file_name(name: &str) -> Option<TileId> {
        let (x, y) = name.strip_prefix("tile_")?.strip_suffix(".uwnerf")?.split_once('_')?;
        Some(TileId { x: x.parse().ok()?, y: y.parse().ok()? })
    }
}

impl std::fmt::Display for TileId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "tile ({}, {})", self.x, self.y)
    }
}

impl SubmapConfig {
    /// Checks every range; the error names the field.
    pub fn validate(&self) -> Result<(), SubmapError> {
        let bad = |m: String| Err(SubmapError::Config(m));
        if !(self.tile_m >= 1.0 && self.tile_m <= 10_000.0) {
            return bad(format!("tile_m {} outside [1, 10000]", self.tile_m));
        }
        if !(self.overlap_m >= 0.0 && self.overlap_m < self.tile_m / 2.0) {
            return bad(format!("overlap_m {} outside [0, tile_m / 2 = {})", self.overlap_m, self.tile_m / 2.0));
        }
        if !(self.look_distance_m >= 0.0 && self.look_distance_m <= 100.0) {
            return bad(format!("look_distance_m {} outside [0, 100]", self.look_distance_m));
        }
        if !(1..=MAX_ACTIVE_TILES).contains(&self.max_active_tiles) {
            return bad(format!("max_active_tiles {} outside 1..={MAX_ACTIVE_TILES}", self.max_active_tiles));
        }
        Ok(())
    }

    /// Where a camera (camera-to-world, optical axes) looks: `look_distance_m` along its z axis.
    pub fn look_point(&self, pose: &Isometry3<f64>) -> Vector3<f64> {
        pose.translation.vector + pose.rotation * Vector3::z() * self.look_distance_m
    }

    fn index(&self, v: f64) -> Option<i32> {
        let i = (v / self.tile_m).floor();
        (i.is_finite() && i.abs() <= MAX_TILE_INDEX as f64).then_some(i as i32)
    }

    /// The tile whose core holds `point`.
    pub fn core_tile(&self, point: &Vector3<f64>) -> Result<TileId, SubmapError> {
        match (self.index(point.x), self.index(point.y)) {
            (Some(x), Some(y)) => Ok(TileId { x, y }),
            _ => Err(SubmapError::OutsideMap([point.x, point.y])),
        }
    }

    /// The tiles whose core grown by `overlap_m` holds `point`: the core tile first, then up to
    /// three neighbours (the overlap is under half a tile).
    pub fn tiles_holding(&self, point: &Vector3<f64>) -> Result<Vec<TileId>, SubmapError> {
        let core = self.core_tile(point)?;
        let near = |v: f64, i: i32| {
            let low = v - f64::from(i) * self.tile_m;
            if low < self.overlap_m {
                Some(i - 1)
            } else if self.tile_m - low <= self.overlap_m {
                Some(i + 1)
            } else {
                None
            }
        };
        let (nx, ny) = (near(point.x, core.x), near(point.y, core.y));
        let mut tiles = vec![core];
        if let Some(x) = nx {
            tiles.push(TileId { x, y: core.y });
        }
        if let Some(y) = ny {
            tiles.push(TileId { x: core.x, y });
        }
        if let (Some(x), Some(y)) = (nx, ny) {
            tiles.push(TileId { x, y });
        }
        Ok(tiles)
    }

    /// The centre of a tile's core (world x, y).
    pub fn centre(&self, tile: TileId) -> [f64; 2] {
        [(f64::from(tile.x) + 0.5) * self.tile_m, (f64::from(tile.y) + 0.5) * self.tile_m]
    }
}

/// Something that went wrong with one tile; the others and the session go on.
#[derive(Debug, Clone, PartialEq)]
pub struct TileProblem {
    /// The tile.
    pub tile: Option<TileId>,
    /// What happened, briefly (a fixed phrase, for counting).
    pub kind: &'static str,
    /// The details.
    pub detail: String,
}

enum Slot {
    /// In memory; `used` is the tile clock at its last use, `dirty` whether it changed since
    /// it was last written.
    Active { trainer: Box<Trainer>, used: u64, dirty: bool },
    /// On disk only.
    Frozen,
}

/// The tiles of a survey: those in memory, those frozen in the tile folder, and the keyframe
/// archive beside them.
pub struct TileSet {
    config: SubmapConfig,
    nerf: NerfConfig,
    backend: BackendChoice,
    dir: PathBuf,
    archive: KeyframeArchive,
    tiles: BTreeMap<TileId, Slot>,
    clock: u64,
    next_id: u64,
    current: Option<TileId>,
}

impl std::fmt::Debug for TileSet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TileSet")
            .field("dir", &self.dir)
            .field("tiles", &self.tiles.len())
            .field("active", &self.active_count())
            .field("current", &self.current)
            .finish()
    }
}

impl TileSet {
    /// The tiles in folder `dir` (made when missing): tiles frozen there by an earlier session
    /// are found again, new ones are trainers of `nerf` on `backend`.
    pub fn open(
        config: SubmapConfig,
        nerf: NerfConfig,
        backend: BackendChoice,
        dir: &Path,
    ) -> Result<Self, SubmapError> {
        config.validate()?;
        nerf.validate()?;
        std::fs::create_dir_all(dir).map_err(|e| SubmapError::Io(dir.into(), e))?;
        let archive = KeyframeArchive::open(&dir.join("keyframes")).map_err(|e| SubmapError::Io(dir.into(), e))?;
        let mut tiles = BTreeMap::new();
        for entry in std::fs::read_dir(dir).map_err(|e| SubmapError::Io(dir.into(), e))? {
            let entry = entry.map_err(|e| SubmapError::Io(dir.into(), e))?;
            if let Some(tile) = entry.file_name().to_str().and_then(TileId::from_file_name) {
                tiles.insert(tile, Slot::Frozen);
            }
        }
        let next_id = archive.next_id();
        Ok(TileSet { config, nerf, backend, dir: dir.into(), archive, tiles, clock: 0, next_id, current: None })
    }

    /// The tiling.
    pub fn config(&self) -> &SubmapConfig {
        &self.config
    }

    /// Every tile known, in memory or frozen.
    pub fn tiles(&self) -> impl Iterator<Item = TileId> + '_ {
        self.tiles.keys().copied()
    }

    /// Whether `tile` is in memory.
    pub fn is_active(&self, tile: TileId) -> bool {
        matches!(self.tiles.get(&tile), Some(Slot::Active { .. }))
    }

    /// Tiles in memory.
    pub fn active_count(&self) -> usize {
        self.tiles.values().filter(|s| matches!(s, Slot::Active { .. })).count()
    }

    /// The tile training concentrates on: the one whose core holds the newest keyframe's look
    /// point (`None` before the first keyframe).
    pub fn current(&self) -> Option<TileId> {
        self.current
    }

    /// The path of a tile's checkpoint.
    pub fn tile_path(&self, tile: TileId) -> PathBuf {
        self.dir.join(tile.file_name())
    }

    /// Adds a keyframe (camera-to-world `pose`, its stamp and variances) to every tile that
    /// holds its look point, archiving it first; returns its id and what went wrong with any
    /// tile on the way. A pose whose look point lies outside the map is refused and nothing
    /// changes.
    pub fn add_keyframe(
        &mut self,
        rgb: &[u8],
        intrinsics: Intrinsics,
        pose: Isometry3<f64>,
        stamp_ns: Option<u64>,
        pose_variance: Option<PoseVariance>,
    ) -> Result<(u64, Vec<TileProblem>), SubmapError> {
        let holding = self.config.tiles_holding(&self.config.look_point(&pose))?;
        let id = self.next_id;
        let mut problems = Vec::new();
        let keyframe = ArchivedKeyframe { id, intrinsics, pose, stamp_ns, pose_variance };
        // the first tile refuses a bad keyframe before anything is archived or changed
        for (i, &tile) in holding.iter().enumerate() {
            problems.extend(self.activate(tile)?);
            let trainer = self.trainer_in_memory(tile).expect("activated");
            trainer.reserve_ids(id);
            match trainer.add_keyframe_at(KeyframeImage::Rgb8(rgb), intrinsics, pose, stamp_ns) {
                Ok(_) => {}
                Err(e) if i == 0 => {
                    // a tile made for this keyframe alone goes again
                    let empty = trainer.keyframes().is_empty();
                    if empty && !self.tile_path(tile).exists() {
                        self.tiles.remove(&tile);
                    }
                    return Err(e.into());
                }
                Err(e) => problems.push(TileProblem {
                    tile: Some(tile),
                    kind: "keyframe refused by a neighbouring tile",
                    detail: e.to_string(),
                }),
            }
            if let Err(e) = trainer.set_pose_variance(id, pose_variance) {
                log::warn!("keyframe {id} in {tile}: {e}; its pose prior takes the default σ");
            }
            self.mark_dirty(tile);
            if i == 0 {
                self.next_id = id + 1;
                if let Err(e) = self.archive.store(&keyframe, rgb) {
                    problems.push(TileProblem {
                        tile: None,
                        kind: "keyframe not archived",
                        detail: format!("keyframe {id}: {e} (a tile that must retrain will miss it)"),
                    });
                }
            }
        }
        self.current = holding.first().copied();
        problems.extend(self.enforce_budget(None));
        Ok((id, problems))
    }

    /// The current tile's trainer, to train (`None` before the first keyframe).
    pub fn training_trainer(&mut self) -> Option<&mut Trainer> {
        let tile = self.current?;
        self.touch(tile);
        self.trainer_in_memory(tile)
    }

    /// The tile a view at `pose` renders from: the one whose core holds its look point when it
    /// exists, else the existing tile nearest to it (`None` when there is none); loaded when
    /// frozen (what went wrong on the way is returned beside it).
    pub fn tile_for_view(&mut self, pose: &Isometry3<f64>) -> Result<Option<(TileId, Vec<TileProblem>)>, SubmapError> {
        let point = self.config.look_point(pose);
        let core = self.config.core_tile(&point)?;
        let tile = if self.tiles.contains_key(&core) {
            core
        } else {
            let distance = |t: &TileId| {
                let c = self.config.centre(*t);
                (c[0] - point.x).hypot(c[1] - point.y)
            };
            match self.tiles.keys().min_by(|a, b| distance(a).total_cmp(&distance(b))) {
                Some(t) => *t,
                None => return Ok(None),
            }
        };
        let mut problems = self.activate(tile)?;
        problems.extend(self.enforce_budget(Some(tile)));
        Ok(Some((tile, problems)))
    }

    /// The trainer of `tile` when it is in memory.
    pub fn trainer_in_memory(&mut self, tile: TileId) -> Option<&mut Trainer> {
        match self.tiles.get_mut(&tile) {
            Some(Slot::Active { trainer, .. }) => Some(trainer),
            _ => None,
        }
    }

    /// Writes every tile in memory that changed since it was last written; returns what
    /// failed (those tiles stay in memory, unwritten).
    pub fn save_all(&mut self) -> Vec<TileProblem> {
        let dirty: Vec<TileId> =
            self.tiles.iter().filter(|(_, s)| matches!(s, Slot::Active { dirty: true, .. })).map(|(t, _)| *t).collect();
        dirty.into_iter().filter_map(|tile| self.write(tile).err()).collect()
    }

    fn touch(&mut self, tile: TileId) {
        self.clock += 1;
        if let Some(Slot::Active { used, .. }) = self.tiles.get_mut(&tile) {
            *used = self.clock;
        }
    }

    /// Marks a tile as changed (trained, or given a keyframe) since it was last written.
    pub fn mark_dirty(&mut self, tile: TileId) {
        if let Some(Slot::Active { dirty, .. }) = self.tiles.get_mut(&tile) {
            *dirty = true;
        }
    }

    /// Brings `tile` into memory: loaded when frozen, retrained from the archive when its file
    /// is missing or unreadable, new when it never existed.
    fn activate(&mut self, tile: TileId) -> Result<Vec<TileProblem>, SubmapError> {
        let mut problems = Vec::new();
        // (the trainer, whether it differs from its checkpoint)
        let (trainer, dirty) = match self.tiles.get(&tile) {
            Some(Slot::Active { .. }) => {
                self.touch(tile);
                return Ok(problems);
            }
            Some(Slot::Frozen) => match Trainer::load_on(&self.tile_path(tile), self.backend) {
                Ok(trainer) => {
                    log::info!("{tile} loaded from {}", self.tile_path(tile).display());
                    (trainer, false)
                }
                Err(e) => {
                    let (trainer, detail) = self.retrain(tile)?;
                    problems.push(TileProblem {
                        tile: Some(tile),
                        kind: "tile checkpoint unreadable: the tile retrains from its keyframes",
                        detail: format!("{e}; {detail}"),
                    });
                    (trainer, true)
                }
            },
            None => (Trainer::on(self.nerf.clone(), self.backend)?, true),
        };
        self.clock += 1;
        self.tiles.insert(tile, Slot::Active { trainer: Box::new(trainer), used: self.clock, dirty });
        Ok(problems)
    }

    /// A new trainer for `tile` holding the archived keyframes whose look point it holds.
    fn retrain(&mut self, tile: TileId) -> Result<(Trainer, String), SubmapError> {
        let mut trainer = Trainer::on(self.nerf.clone(), self.backend)?;
        let (mut restored, mut unreadable) = (0usize, 0usize);
        let config = self.config.clone();
        let belongs = |k: &ArchivedKeyframe| {
            config.tiles_holding(&config.look_point(&k.pose)).is_ok_and(|tiles| tiles.contains(&tile))
        };
        for entry in self.archive.keyframes(belongs) {
            match entry {
                Ok((k, rgb)) => {
                    trainer.reserve_ids(k.id);
                    if trainer.add_keyframe_at(KeyframeImage::Rgb8(&rgb), k.intrinsics, k.pose, k.stamp_ns).is_ok() {
                        let _ = trainer.set_pose_variance(k.id, k.pose_variance);
                        restored += 1;
                    } else {
                        unreadable += 1;
                    }
                }
                Err(_) => unreadable += 1,
            }
        }
        Ok((trainer, format!("{restored} archived keyframes restored, {unreadable} unreadable")))
    }

    /// Writes `tile` (in memory) to its checkpoint.
    fn write(&mut self, tile: TileId) -> Result<(), TileProblem> {
        let path = self.tile_path(tile);
        let Some(Slot::Active { trainer, dirty, .. }) = self.tiles.get_mut(&tile) else { return Ok(()) };
        trainer.save(&path).map_err(|e| TileProblem {
            tile: Some(tile),
            kind: "tile not written: it stays in memory",
            detail: e.to_string(),
        })?;
        *dirty = false;
        Ok(())
    }

    /// Freezes the least recently used tiles (never the current one nor `keep`) while more than
    /// `max_active_tiles` are in memory. A tile that cannot be written stays in memory, and the
    /// budget is left exceeded until a later write succeeds.
    fn enforce_budget(&mut self, keep: Option<TileId>) -> Vec<TileProblem> {
        let mut problems = Vec::new();
        let mut candidates: Vec<(u64, TileId)> = self
            .tiles
            .iter()
            .filter_map(|(t, s)| match s {
                Slot::Active { used, .. } if Some(*t) != self.current && Some(*t) != keep => Some((*used, *t)),
                _ => None,
            })
            .collect();
        candidates.sort();
        let mut excess = self.active_count().saturating_sub(self.config.max_active_tiles);
        for (_, tile) in candidates {
            if excess == 0 {
                break;
            }
            let dirty = matches!(self.tiles.get(&tile), Some(Slot::Active { dirty: true, .. }));
            if dirty && let Err(p) = self.write(tile) {
                problems.push(p);
                continue;
            }
            log::info!("{tile} frozen to {}", self.tile_path(tile).display());
            self.tiles.insert(tile, Slot::Frozen);
            excess -= 1;
        }
        problems
    }
}

#[cfg(test)]
mod tests;
