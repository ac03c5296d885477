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
//! - **Freezing.** Before a tile comes into memory beyond `max_active_tiles`, the least recently
//!   used tile (never the current one) is written to `tile_X_Y.uwnerf` in the tile folder
//!   (atomically, as every checkpoint) and dropped; it is loaded again when a keyframe or a view
//!   needs it. A tile whose file cannot be written stays in memory and the failure is reported.
//! - **Keyframes are archived** ([`archive`]) as they arrive, so a tile whose checkpoint is
//!   missing or corrupt when it is needed again is retrained from its keyframes; the other
//!   tiles are not touched.
//! - **Ids** are unique across tiles: a keyframe in two tiles has the same id in both.

pub mod archive;
pub mod tiling;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::Isometry3;
use uw_msgs::Intrinsics;
use uw_msgs::geometry::PoseVariance;
use uw_nerf::{BackendChoice, KeyframeImage, NerfError, Trainer};

use archive::{ArchivedKeyframe, KeyframeArchive};
use tiling::claim_folder;
pub use tiling::{MAX_ACTIVE_TILES, MAX_TILE_INDEX, SubmapConfig, TILING_FILE, TileId, home_tile, stored_tiles};

/// A keyframe to add: its pixels (RGB8 of the camera's size), camera, camera-to-world odometry
/// pose, image stamp and the pose's variances.
#[derive(Debug, Clone, Copy)]
pub struct NewKeyframe<'a> {
    /// The pixels.
    pub rgb: &'a [u8],
    /// The camera.
    pub intrinsics: Intrinsics,
    /// Camera-to-world odometry pose (optical axes).
    pub pose: Isometry3<f64>,
    /// Image stamp, ns.
    pub stamp_ns: Option<u64>,
    /// The odometry pose's variances (`None`: the odometry gave none).
    pub pose_variance: Option<PoseVariance>,
}

/// What submaps refuse.
#[derive(Debug, thiserror::Error)]
pub enum SubmapError {
    /// A parameter out of its range.
    #[error("invalid submap configuration: {0}")]
    Config(String),
    /// The tile folder was cut with another tiling (its tiles would be misread).
    #[error("tile folder {0} was cut with another tiling: {1}")]
    OtherTiling(PathBuf, String),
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
    /// On disk only; the archived keyframes it holds from its trainer's next id on join it
    /// when it is loaded.
    Frozen,
    /// Known from keyframes in its overlap, never trained: made from the archive when needed.
    Pending,
}

/// The tiles of a survey: the current one (the one training goes to, always in memory, its
/// trainer held by the caller and handed to the methods that need it, see
/// [`crate::model::Model`]), the others in memory or frozen in the tile folder, and the keyframe
/// archive beside them.
pub struct TileSet {
    config: SubmapConfig,
    backend: BackendChoice,
    dir: PathBuf,
    archive: KeyframeArchive,
    current: TileId,
    current_dirty: bool,
    /// Every tile known but the current one.
    others: BTreeMap<TileId, Slot>,
    clock: u64,
    next_id: u64,
    traffic: TileTraffic,
}

/// What a tile not in memory is when [`TileSet::activate`] brings it in.
enum Incoming {
    /// Written to its checkpoint.
    Frozen,
    /// Known from keyframes shared with it, never trained.
    Pending,
    /// Not known to this set.
    Unseen,
}

/// How often tiles went to disk and came back.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TileTraffic {
    /// Tiles read back from their checkpoints.
    pub loads: u64,
    /// Tiles written to disk and dropped from memory (beyond the memory budget, or made from
    /// the archive only to be written at a checkpoint).
    pub freezes: u64,
    /// Most tiles in memory at once (the current one included).
    pub most_in_memory: usize,
}

impl std::fmt::Debug for TileSet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TileSet")
            .field("dir", &self.dir)
            .field("tiles", &(self.others.len() + 1))
            .field("active", &self.active_count())
            .field("current", &self.current)
            .finish()
    }
}

fn not_written(tile: TileId, e: NerfError) -> TileProblem {
    TileProblem { tile: Some(tile), kind: "tile not written: it stays in memory", detail: e.to_string() }
}

impl TileSet {
    /// Tiles over folder `dir` (made when missing) that begin with `trainer`, a model holding
    /// keyframes already: it becomes the tile whose core holds most of their look points (the
    /// current one), its keyframes are archived, and those that also lie in a neighbour's
    /// overlap train that neighbour too. Tiles frozen in `dir` by an earlier session are found
    /// again (the trainer replaces its own tile's file when there is one). New tiles are trainers
    /// of the current tile's configuration on `backend`, starting from its water when they are
    /// made. Returns what went wrong with any tile on the way.
    pub fn adopt(
        config: SubmapConfig,
        trainer: &Trainer,
        backend: BackendChoice,
        dir: &Path,
    ) -> Result<(Self, Vec<TileProblem>), SubmapError> {
        config.validate()?;
        std::fs::create_dir_all(dir).map_err(|e| SubmapError::Io(dir.into(), e))?;
        let config = claim_folder(&config.anchored(trainer.keyframes()), dir)?;
        let home = home_tile(&config, trainer.keyframes())?;
        let archive = KeyframeArchive::open(&dir.join("keyframes")).map_err(|e| SubmapError::Io(dir.into(), e))?;
        let mut others = BTreeMap::new();
        for entry in std::fs::read_dir(dir).map_err(|e| SubmapError::Io(dir.into(), e))? {
            let entry = entry.map_err(|e| SubmapError::Io(dir.into(), e))?;
            if let Some(tile) = entry.file_name().to_str().and_then(TileId::from_file_name)
                && tile != home
            {
                others.insert(tile, Slot::Frozen);
            }
        }
        let newest = trainer.keyframes().iter().map(|k| k.id + 1).max().unwrap_or(0);
        let next_id = archive.next_id().max(newest);
        let mut set = TileSet {
            config,
            backend,
            dir: dir.into(),
            archive,
            current: home,
            current_dirty: true,
            others,
            clock: 0,
            next_id,
            traffic: TileTraffic::default(),
        };
        let mut problems = Vec::new();
        for k in trainer.keyframes() {
            let keyframe = ArchivedKeyframe {
                id: k.id,
                intrinsics: k.intrinsics,
                pose: k.pose,
                stamp_ns: k.stamp_ns,
                pose_variance: k.pose_variance,
            };
            let rgb = k.rgb.clone();
            if !set.archive.contains(keyframe.id) {
                problems.extend(set.archive_keyframe(&keyframe, &rgb));
            }
            let holding = set.config.tiles_holding(&set.config.look_point(&keyframe.pose)).unwrap_or_default();
            for tile in holding.into_iter().filter(|t| *t != home) {
                problems.extend(set.share(tile, &keyframe, &rgb));
            }
        }
        problems.extend(set.enforce_budget(None));
        Ok((set, problems))
    }

    /// How often tiles went to disk and came back since the set was made.
    pub fn traffic(&self) -> TileTraffic {
        TileTraffic { most_in_memory: self.traffic.most_in_memory.max(self.active_count()), ..self.traffic }
    }

    /// The tile whose core holds the look point of a view at `pose`, without loading anything
    /// (the tile [`TileSet::tile_for_view`] takes when it is known); `None` off the map.
    pub fn core_tile_of_view(&self, pose: &Isometry3<f64>) -> Option<TileId> {
        self.config.core_tile(&self.config.look_point(pose)).ok()
    }

    /// The tiling (its origin set).
    pub fn config(&self) -> &SubmapConfig {
        &self.config
    }

    /// The tile folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Every tile known, in memory or frozen, in id order.
    pub fn tiles(&self) -> Vec<TileId> {
        let mut all: Vec<TileId> = self.others.keys().copied().chain([self.current]).collect();
        all.sort_unstable();
        all
    }

    /// Whether `tile` is in memory.
    pub fn is_active(&self, tile: TileId) -> bool {
        tile == self.current || matches!(self.others.get(&tile), Some(Slot::Active { .. }))
    }

    /// Tiles in memory.
    pub fn active_count(&self) -> usize {
        1 + self.others.values().filter(|s| matches!(s, Slot::Active { .. })).count()
    }

    /// The tile training concentrates on: the one whose core holds the newest keyframe's look
    /// point.
    pub fn current(&self) -> TileId {
        self.current
    }

    /// The path of a tile's checkpoint.
    pub fn tile_path(&self, tile: TileId) -> PathBuf {
        self.dir.join(tile.file_name())
    }

    /// Adds a keyframe (camera-to-world `pose`, its stamp and variances) to every tile that
    /// holds its look point, archiving it; the tile whose core holds it becomes the current
    /// one. Returns its id and what went wrong with any tile on the way. A pose whose look
    /// point lies outside the map, or a keyframe the tile refuses, is an error, and the tiles
    /// stay as they were.
    pub fn add_keyframe(
        &mut self,
        current: &mut Box<Trainer>,
        keyframe: NewKeyframe<'_>,
    ) -> Result<(u64, Vec<TileProblem>), SubmapError> {
        let NewKeyframe { rgb, intrinsics, pose, stamp_ns, pose_variance } = keyframe;
        let holding = self.config.tiles_holding(&self.config.look_point(&pose))?;
        let (core, id, previous) = (holding[0], self.next_id, self.current);
        let mut problems = self.make_current(current, core)?;
        current.reserve_ids(id);
        if let Err(e) = current.add_keyframe_at(KeyframeImage::Rgb8(rgb), intrinsics, pose, stamp_ns) {
            // back to the tile trained before; a tile made for this keyframe alone goes again
            if core != previous {
                let made_for_it = current.keyframes().is_empty() && !self.tile_path(core).exists();
                problems.extend(self.make_current(current, previous)?);
                if made_for_it {
                    self.others.remove(&core);
                }
            }
            for p in problems {
                log::warn!("{}: {} ({})", p.tile.map_or("tiles".into(), |t| t.to_string()), p.kind, p.detail);
            }
            return Err(e.into());
        }
        if let Err(e) = current.set_pose_variance(id, pose_variance) {
            log::warn!("keyframe {id} in {core}: {e}; its pose prior takes the default σ");
        }
        self.current_dirty = true;
        self.next_id = id + 1;
        let keyframe = ArchivedKeyframe { id, intrinsics, pose, stamp_ns, pose_variance };
        problems.extend(self.archive_keyframe(&keyframe, rgb));
        for &tile in &holding[1..] {
            problems.extend(self.share(tile, &keyframe, rgb));
        }
        problems.extend(self.enforce_budget(None));
        Ok((id, problems))
    }

    fn archive_keyframe(&mut self, keyframe: &ArchivedKeyframe, rgb: &[u8]) -> Option<TileProblem> {
        let e = self.archive.store(keyframe, rgb).err()?;
        Some(TileProblem {
            tile: None,
            kind: "keyframe not archived",
            detail: format!("keyframe {}: {e} (a tile that must retrain will miss it)", keyframe.id),
        })
    }

    /// Adds an archived keyframe (its id kept) to a tile other than the current one: right away
    /// when the tile is in memory; otherwise it joins the tile from the archive when the tile is
    /// next loaded (a tile never seen becomes [`Slot::Pending`]), so that a keyframe near a
    /// border costs no tile load or write.
    fn share(&mut self, tile: TileId, k: &ArchivedKeyframe, rgb: &[u8]) -> Vec<TileProblem> {
        let mut problems = Vec::new();
        let in_memory = matches!(self.others.get(&tile), Some(Slot::Active { .. }));
        if !in_memory && !self.archive.contains(k.id) {
            problems.push(TileProblem {
                tile: Some(tile),
                kind: "keyframe not shared with a neighbouring tile",
                detail: format!("keyframe {} is not archived, and the tile is not in memory", k.id),
            });
            return problems;
        }
        let trainer = match self.others.get_mut(&tile) {
            Some(Slot::Active { trainer, .. }) => trainer,
            Some(Slot::Frozen | Slot::Pending) => return problems,
            None => {
                self.others.insert(tile, Slot::Pending);
                return problems;
            }
        };
        trainer.reserve_ids(k.id);
        match trainer.add_keyframe_at(KeyframeImage::Rgb8(rgb), k.intrinsics, k.pose, k.stamp_ns) {
            Ok(_) => {
                if let Err(e) = trainer.set_pose_variance(k.id, k.pose_variance) {
                    log::warn!("keyframe {} in {tile}: {e}; its pose prior takes the default σ", k.id);
                }
                self.mark_dirty(tile);
            }
            Err(e) => problems.push(TileProblem {
                tile: Some(tile),
                kind: "keyframe refused by a neighbouring tile",
                detail: e.to_string(),
            }),
        }
        problems
    }

    /// The tile a view at `pose` renders from: the one whose core holds its look point when it
    /// exists, else the tile nearest to it; loaded when frozen (what went wrong on the way is
    /// returned beside it).
    pub fn tile_for_view(
        &mut self,
        current: &Trainer,
        pose: &Isometry3<f64>,
    ) -> Result<(TileId, Vec<TileProblem>), SubmapError> {
        let point = self.config.look_point(pose);
        let core = self.config.core_tile(&point)?;
        let tile = if core == self.current || self.others.contains_key(&core) {
            core
        } else {
            let distance = |t: &TileId| {
                let c = self.config.centre(*t);
                (c[0] - point.x).hypot(c[1] - point.y)
            };
            let nearest = self.others.keys().min_by(|a, b| distance(a).total_cmp(&distance(b)));
            match nearest {
                Some(t) if distance(t) < distance(&self.current) => *t,
                _ => self.current,
            }
        };
        let mut problems = self.activate(current, tile)?;
        problems.extend(self.enforce_budget(Some(tile)));
        Ok((tile, problems))
    }

    /// The trainer of `tile` when it is in memory and not the current one (whose trainer the
    /// caller holds).
    pub fn trainer_in_memory(&mut self, tile: TileId) -> Option<&mut Trainer> {
        match self.others.get_mut(&tile) {
            Some(Slot::Active { trainer, .. }) => Some(trainer),
            _ => None,
        }
    }

    /// Writes every tile in memory that changed since it was last written, and makes and
    /// writes the tiles known only from keyframes in their overlap (one at a time, frozen
    /// again after); returns what failed (those tiles stay in memory, unwritten).
    pub fn save_all(&mut self, current: &Trainer) -> Vec<TileProblem> {
        let mut dirty: Vec<TileId> = self
            .others
            .iter()
            .filter(|(_, s)| matches!(s, Slot::Active { dirty: true, .. }))
            .map(|(t, _)| *t)
            .collect();
        if self.current_dirty {
            dirty.push(self.current);
        }
        let mut problems: Vec<TileProblem> =
            dirty.into_iter().filter_map(|tile| self.write(current, tile).err()).collect();
        let pending: Vec<TileId> =
            self.others.iter().filter(|(_, s)| matches!(s, Slot::Pending)).map(|(t, _)| *t).collect();
        for tile in pending {
            match self.activate(current, tile) {
                Ok(p) => problems.extend(p),
                Err(e) => {
                    problems.push(TileProblem {
                        tile: Some(tile),
                        kind: "tile could not be made",
                        detail: e.to_string(),
                    });
                    continue;
                }
            }
            match self.write_other(tile) {
                Ok(()) => {
                    self.others.insert(tile, Slot::Frozen);
                    self.traffic.freezes += 1;
                }
                Err(p) => problems.push(p),
            }
        }
        problems
    }

    fn touch(&mut self, tile: TileId) {
        self.clock += 1;
        if let Some(Slot::Active { used, .. }) = self.others.get_mut(&tile) {
            *used = self.clock;
        }
    }

    /// Marks a tile as changed (trained, or given a keyframe) since it was last written.
    pub fn mark_dirty(&mut self, tile: TileId) {
        if tile == self.current {
            self.current_dirty = true;
        } else if let Some(Slot::Active { dirty, .. }) = self.others.get_mut(&tile) {
            *dirty = true;
        }
    }

    /// Makes `tile` (a tile already known) the current one, `current` holding its trainer from
    /// now on, loaded when frozen; the tile trained until now stays in memory among the others
    /// until the memory budget freezes it.
    pub fn switch_to(&mut self, current: &mut Box<Trainer>, tile: TileId) -> Result<Vec<TileProblem>, SubmapError> {
        if tile != self.current && !self.others.contains_key(&tile) {
            return Err(SubmapError::Config(format!("{tile} is not one of the survey's tiles")));
        }
        let mut problems = self.make_current(current, tile)?;
        problems.extend(self.enforce_budget(None));
        Ok(problems)
    }

    /// Makes `tile` the current one (brought into memory as [`TileSet::activate`] does); the
    /// tile trained until now stays in memory among the others.
    fn make_current(&mut self, current: &mut Box<Trainer>, tile: TileId) -> Result<Vec<TileProblem>, SubmapError> {
        if tile == self.current {
            return Ok(Vec::new());
        }
        let problems = self.activate(current, tile)?;
        let Some(Slot::Active { trainer, dirty, .. }) = self.others.remove(&tile) else {
            return Err(SubmapError::Io(self.tile_path(tile), std::io::Error::other("tile not in memory")));
        };
        self.clock += 1;
        let previous = std::mem::replace(current, trainer);
        let was_dirty = std::mem::replace(&mut self.current_dirty, dirty);
        self.others.insert(self.current, Slot::Active { trainer: previous, used: self.clock, dirty: was_dirty });
        log::info!("training moves from {} to {tile}", self.current);
        self.current = tile;
        Ok(problems)
    }

    /// A trainer for a tile that has none: the current tile's configuration, frame source and
    /// water (held when it is held there).
    fn new_trainer(&self, current: &Trainer) -> Result<Trainer, SubmapError> {
        let mut trainer = Trainer::on(current.config().clone(), self.backend)?;
        trainer.set_frame_source(current.frame_source());
        let (medium, color) = (current.fitted_water().medium, current.water().color);
        trainer.set_water(&medium, color.map(|c| c as f32), current.medium_held())?;
        Ok(trainer)
    }

    /// Brings `tile` into memory among the others: loaded when frozen, retrained from the
    /// archive when its file is missing or unreadable, new when it never existed. Room is made
    /// first (the least recently used tiles frozen), so that memory never holds more tiles than
    /// the budget, not even while one comes in.
    fn activate(&mut self, current: &Trainer, tile: TileId) -> Result<Vec<TileProblem>, SubmapError> {
        let mut problems = Vec::new();
        let incoming = match self.others.get(&tile) {
            _ if tile == self.current => return Ok(problems),
            Some(Slot::Active { .. }) => {
                self.touch(tile);
                return Ok(problems);
            }
            Some(Slot::Frozen) => Incoming::Frozen,
            Some(Slot::Pending) => Incoming::Pending,
            None => Incoming::Unseen,
        };
        problems.extend(self.freeze_beyond(None, 1));
        // (the trainer, whether it differs from its checkpoint)
        let (trainer, dirty) = match incoming {
            Incoming::Frozen => match Trainer::load_on(&self.tile_path(tile), self.backend) {
                Ok(mut trainer) => {
                    // the keyframes shared with it while it was frozen
                    let from = trainer.next_id();
                    let (caught_up, detail) = self.fill_from_archive(&mut trainer, tile, from);
                    log::info!("{tile} loaded from {} ({detail})", self.tile_path(tile).display());
                    self.traffic.loads += 1;
                    (trainer, caught_up > 0)
                }
                Err(e) => {
                    let (trainer, detail) = self.retrain(current, tile)?;
                    problems.push(TileProblem {
                        tile: Some(tile),
                        kind: "tile checkpoint unreadable: the tile retrains from its keyframes",
                        detail: format!("{e}; {detail}"),
                    });
                    (trainer, true)
                }
            },
            Incoming::Pending => {
                let mut trainer = self.new_trainer(current)?;
                let (_, detail) = self.fill_from_archive(&mut trainer, tile, 0);
                log::info!("{tile} made from the keyframes in its overlap ({detail})");
                (trainer, true)
            }
            Incoming::Unseen => {
                // an earlier session may have archived keyframes for it
                let mut trainer = self.new_trainer(current)?;
                self.fill_from_archive(&mut trainer, tile, 0);
                (trainer, true)
            }
        };
        self.clock += 1;
        self.others.insert(tile, Slot::Active { trainer: Box::new(trainer), used: self.clock, dirty });
        self.traffic.most_in_memory = self.traffic.most_in_memory.max(self.active_count());
        Ok(problems)
    }

    /// A new trainer for `tile` holding the archived keyframes whose look point it holds.
    fn retrain(&mut self, current: &Trainer, tile: TileId) -> Result<(Trainer, String), SubmapError> {
        let mut trainer = self.new_trainer(current)?;
        let (_, detail) = self.fill_from_archive(&mut trainer, tile, 0);
        Ok((trainer, detail))
    }

    /// Adds to `trainer` the archived keyframes from id `from_id` on whose look point `tile`
    /// holds; returns how many joined and what happened, in words.
    fn fill_from_archive(&self, trainer: &mut Trainer, tile: TileId, from_id: u64) -> (usize, String) {
        let (mut restored, mut unreadable, mut default_sigma) = (0usize, 0usize, 0usize);
        let config = self.config.clone();
        let belongs = |k: &ArchivedKeyframe| {
            config.tiles_holding(&config.look_point(&k.pose)).is_ok_and(|tiles| tiles.contains(&tile))
        };
        for entry in self.archive.keyframes(from_id, belongs) {
            match entry {
                Ok((k, rgb)) => {
                    trainer.reserve_ids(k.id);
                    if trainer.add_keyframe_at(KeyframeImage::Rgb8(&rgb), k.intrinsics, k.pose, k.stamp_ns).is_ok() {
                        if trainer.set_pose_variance(k.id, k.pose_variance).is_err() {
                            default_sigma += 1;
                        }
                        restored += 1;
                    } else {
                        unreadable += 1;
                    }
                }
                Err(_) => unreadable += 1,
            }
        }
        let mut detail = format!("{restored} archived keyframes restored, {unreadable} unreadable");
        if default_sigma > 0 {
            detail += &format!(", {default_sigma} with the default pose σ (their variances refused)");
        }
        (restored, detail)
    }

    /// Writes `tile` (in memory) to its checkpoint.
    fn write(&mut self, current: &Trainer, tile: TileId) -> Result<(), TileProblem> {
        if tile != self.current {
            return self.write_other(tile);
        }
        current.save(&self.tile_path(tile)).map_err(|e| not_written(tile, e))?;
        self.current_dirty = false;
        Ok(())
    }

    /// Writes `tile`, not the current one, to its checkpoint.
    fn write_other(&mut self, tile: TileId) -> Result<(), TileProblem> {
        let path = self.tile_path(tile);
        let Some(Slot::Active { trainer, dirty, .. }) = self.others.get_mut(&tile) else { return Ok(()) };
        trainer.save(&path).map_err(|e| not_written(tile, e))?;
        *dirty = false;
        Ok(())
    }

    /// Freezes the least recently used tiles (never the current one nor `keep`) while more than
    /// `max_active_tiles` are in memory. A tile that cannot be written stays in memory, and the
    /// budget is left exceeded until a later write succeeds.
    fn enforce_budget(&mut self, keep: Option<TileId>) -> Vec<TileProblem> {
        self.freeze_beyond(keep, 0)
    }

    /// [`TileSet::enforce_budget`] leaving room for `incoming` more tiles.
    fn freeze_beyond(&mut self, keep: Option<TileId>, incoming: usize) -> Vec<TileProblem> {
        let mut problems = Vec::new();
        let mut candidates: Vec<(u64, TileId)> = self
            .others
            .iter()
            .filter_map(|(t, s)| match s {
                Slot::Active { used, .. } if Some(*t) != keep => Some((*used, *t)),
                _ => None,
            })
            .collect();
        candidates.sort();
        let mut excess = (self.active_count() + incoming).saturating_sub(self.config.max_active_tiles);
        for (_, tile) in candidates {
            if excess == 0 {
                break;
            }
            let dirty = matches!(self.others.get(&tile), Some(Slot::Active { dirty: true, .. }));
            if dirty && let Err(p) = self.write_other(tile) {
                problems.push(p);
                continue;
            }
            log::info!("{tile} frozen to {}", self.tile_path(tile).display());
            self.others.insert(tile, Slot::Frozen);
            self.traffic.freezes += 1;
            excess -= 1;
        }
        problems
    }
}

#[cfg(test)]
pub(crate) mod tests;
