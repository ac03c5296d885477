//! The tiling: tile ids, the tiles a look point belongs to, the origin, and the tiling file a
//! tile folder keeps.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Vector3};
use serde::{Deserialize, Serialize};
use uw_nerf::NerfError;

use super::SubmapError;

/// The farthest tile from the origin, in tiles along x or y: a look point beyond is refused
/// (an odometry fault, not a survey).
pub const MAX_TILE_INDEX: i64 = 1 << 20;

/// Largest `max_active_tiles`.
pub const MAX_ACTIVE_TILES: usize = 64;

/// The tiling a tile folder was cut with, in the folder (JSON of [`SubmapConfig`]).
pub const TILING_FILE: &str = "tiling.json";

/// Largest tiling file read back, bytes.
const MAX_TILING_BYTES: u64 = 4096;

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
    /// Default 2: a tile of the default model takes about half a GiB on the CPU backend, and
    /// two (the one trained and the one a view or a border keyframe needs) keep a run under
    /// 2 GiB.
    pub max_active_tiles: usize,
    /// World x, y of the corner of tile (0, 0). Default none: the first keyframe's look point
    /// is the centre of tile (0, 0), so that a dive starts as far from a border as it can (an
    /// odometry frame starts where the vehicle does: a grid fixed at 0 would start it on the
    /// corner of four tiles). A tile folder keeps the origin it was cut with.
    pub origin: Option<[f64; 2]>,
}

impl Default for SubmapConfig {
    fn default() -> Self {
        SubmapConfig { tile_m: 20.0, overlap_m: 5.0, look_distance_m: 3.0, max_active_tiles: 2, origin: None }
    }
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
        if self.origin.is_some_and(|o| !o.iter().all(|v| v.is_finite() && v.abs() <= 1e9)) {
            return bad(format!("origin {:?} not finite or beyond 1e9 m", self.origin));
        }
        Ok(())
    }

    /// Where a camera (camera-to-world, optical axes) looks: `look_distance_m` along its z axis.
    pub fn look_point(&self, pose: &Isometry3<f64>) -> Vector3<f64> {
        pose.translation.vector + pose.rotation * Vector3::z() * self.look_distance_m
    }

    /// The tiling with its origin set: the one given, else the first of `keyframes` (the
    /// lowest id) looking at the centre of tile (0, 0); none without keyframes.
    pub fn anchored(&self, keyframes: &[uw_nerf::trainer::Keyframe]) -> SubmapConfig {
        let first = keyframes.iter().min_by_key(|k| k.id).map(|k| self.look_point(&k.pose));
        match (self.origin, first) {
            (None, Some(p)) if p.x.is_finite() && p.y.is_finite() => {
                let half = self.tile_m / 2.0;
                SubmapConfig { origin: Some([p.x - half, p.y - half]), ..self.clone() }
            }
            _ => self.clone(),
        }
    }

    fn corner(&self) -> [f64; 2] {
        self.origin.unwrap_or([0.0, 0.0])
    }

    fn index(&self, v: f64) -> Option<i32> {
        let i = (v / self.tile_m).floor();
        (i.is_finite() && i.abs() <= MAX_TILE_INDEX as f64).then_some(i as i32)
    }

    /// The tile whose core holds `point`.
    pub fn core_tile(&self, point: &Vector3<f64>) -> Result<TileId, SubmapError> {
        let [cx, cy] = self.corner();
        match (self.index(point.x - cx), self.index(point.y - cy)) {
            (Some(x), Some(y)) => Ok(TileId { x, y }),
            _ => Err(SubmapError::OutsideMap([point.x, point.y])),
        }
    }

    /// The tiles whose core grown by `overlap_m` holds `point`: the core tile first, then up to
    /// three neighbours (the overlap is under half a tile).
    pub fn tiles_holding(&self, point: &Vector3<f64>) -> Result<Vec<TileId>, SubmapError> {
        let core = self.core_tile(point)?;
        let [cx, cy] = self.corner();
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
        let (nx, ny) = (near(point.x - cx, core.x), near(point.y - cy, core.y));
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
        let [cx, cy] = self.corner();
        [cx + (f64::from(tile.x) + 0.5) * self.tile_m, cy + (f64::from(tile.y) + 0.5) * self.tile_m]
    }
}

/// The tile whose core holds most of `keyframes`' look points (ties: the lowest id).
pub fn home_tile(config: &SubmapConfig, keyframes: &[uw_nerf::trainer::Keyframe]) -> Result<TileId, SubmapError> {
    let mut counts = BTreeMap::<TileId, usize>::new();
    let mut refused = None;
    for k in keyframes {
        match config.core_tile(&config.look_point(&k.pose)) {
            Ok(tile) => *counts.entry(tile).or_default() += 1,
            Err(e) => refused = Some(e),
        }
    }
    let best = counts.iter().max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(a.0)));
    match (best, refused) {
        (Some((tile, _)), _) => Ok(*tile),
        (None, Some(e)) => Err(e),
        (None, None) => Err(SubmapError::Nerf(NerfError::NoKeyframes)),
    }
}

/// The tiling and the tiles of a tile folder written by a session, in id order: to read the
/// tiles back (an export, say) without a session.
pub fn stored_tiles(dir: &Path) -> Result<(SubmapConfig, Vec<(TileId, PathBuf)>), SubmapError> {
    let path = dir.join(TILING_FILE);
    let config = read_tiling(&path)?.ok_or_else(|| {
        SubmapError::Io(path.clone(), std::io::Error::new(std::io::ErrorKind::NotFound, "no tiling: not a tile folder"))
    })?;
    let mut tiles = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(|e| SubmapError::Io(dir.into(), e))? {
        let entry = entry.map_err(|e| SubmapError::Io(dir.into(), e))?;
        if let Some(tile) = entry.file_name().to_str().and_then(TileId::from_file_name) {
            tiles.push((tile, entry.path()));
        }
    }
    tiles.sort();
    Ok((config, tiles))
}

/// The tiling stored at `path` (`None`: no file there).
fn read_tiling(path: &Path) -> Result<Option<SubmapConfig>, SubmapError> {
    use std::io::Read;
    let mut text = Vec::new();
    match std::fs::File::open(path) {
        Ok(f) => f.take(MAX_TILING_BYTES).read_to_end(&mut text).map_err(|e| SubmapError::Io(path.into(), e))?,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(SubmapError::Io(path.into(), e)),
    };
    let config: SubmapConfig =
        serde_json::from_slice(&text).map_err(|e| SubmapError::Config(format!("{}: {e}", path.display())))?;
    config.validate().map_err(|e| SubmapError::Config(format!("{}: {e}", path.display())))?;
    Ok(Some(config))
}

/// Writes `config` (its origin set) as the tiling of folder `dir` and returns it, or checks it
/// against the one there and returns that (with `config`'s memory budget).
pub(super) fn claim_folder(config: &SubmapConfig, dir: &Path) -> Result<SubmapConfig, SubmapError> {
    let path = dir.join(TILING_FILE);
    match read_tiling(&path)? {
        Some(stored) => {
            let geometry = |c: &SubmapConfig| (c.tile_m, c.overlap_m, c.look_distance_m);
            if geometry(&stored) != geometry(config) || config.origin.is_some_and(|o| Some(o) != stored.origin) {
                let describe = |c: &SubmapConfig| {
                    format!(
                        "{} m tiles, {} m overlap, look point at {} m, origin {:?}",
                        c.tile_m, c.overlap_m, c.look_distance_m, c.origin
                    )
                };
                return Err(SubmapError::OtherTiling(
                    dir.into(),
                    format!("{} there, {} asked", describe(&stored), describe(config)),
                ));
            }
            Ok(SubmapConfig { max_active_tiles: config.max_active_tiles, ..stored })
        }
        None => {
            let text = serde_json::to_vec_pretty(config).map_err(|e| SubmapError::Config(e.to_string()))?;
            uw_common::write_atomic(&path, &text).map_err(|e| SubmapError::Io(path, e))?;
            Ok(config.clone())
        }
    }
}
