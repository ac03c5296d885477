//! The model a session trains: one trainer while the survey stays on its first tile, the
//! survey's tiles ([`crate::submaps`]) once it leaves it. Either way there is one trainer being
//! trained (the current tile's), and views render from the tile they look at.

use std::path::Path;

use nalgebra::Isometry3;
use uw_nerf::{BackendChoice, KeyframeImage, Trainer};

use crate::submaps::{NewKeyframe, SubmapConfig, SubmapError, TileId, TileProblem, TileSet, home_tile};

/// The trainer a view renders from ([`Model::view_trainer`]).
pub struct ViewTrainer<'a> {
    /// The trainer.
    pub trainer: &'a mut Trainer,
    /// Its tile (`None`: one trainer, no tiles).
    pub tile: Option<TileId>,
    /// What went wrong on the way (a tile checkpoint unreadable, say).
    pub problems: Vec<TileProblem>,
}

/// One trainer, or a survey's tiles with the current tile's trainer.
pub struct Model {
    /// The trainer being trained (with tiles, the current tile's).
    trainer: Box<Trainer>,
    tiles: Option<TileSet>,
}

impl std::fmt::Debug for Model {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Model").field("keyframes", &self.trainer.keyframes().len()).field("tiles", &self.tiles).finish()
    }
}

impl Model {
    /// One trainer (new or resumed).
    pub fn new(trainer: Trainer) -> Self {
        Model { trainer: Box::new(trainer), tiles: None }
    }

    /// The trainer being trained (with tiles, the current tile's).
    pub fn trainer(&self) -> &Trainer {
        &self.trainer
    }

    /// The trainer being trained, to train or change (with tiles, the current tile counts as
    /// changed).
    pub fn trainer_mut(&mut self) -> &mut Trainer {
        if let Some(tiles) = &mut self.tiles {
            tiles.mark_dirty(tiles.current());
        }
        &mut self.trainer
    }

    /// The tiles, once the survey left its first one.
    pub fn tiles(&self) -> Option<&TileSet> {
        self.tiles.as_ref()
    }

    /// The tile whose core holds the look point of a view at `pose`, loading nothing
    /// ([`TileSet::core_tile_of_view`]); `None` without tiles or off the map. Views sorted by it
    /// load each frozen tile once.
    pub fn core_tile_of_view(&self, pose: &Isometry3<f64>) -> Option<TileId> {
        self.tiles.as_ref().and_then(|t| t.core_tile_of_view(pose))
    }

    /// Training steps of the model: the trainer's, or with tiles `session_steps` (the steps
    /// of every tile this session, which a tile's own count is a part of).
    pub fn steps(&self, session_steps: u64) -> u64 {
        if self.tiles.is_some() { session_steps } else { self.trainer.step_count() }
    }

    /// The trainer being trained, the model over.
    pub fn into_trainer(self) -> Trainer {
        *self.trainer
    }

    /// Whether one trainer holding keyframes would take a keyframe at `pose` outside its tile
    /// under `config`: none of the tiles holding the keyframe's look point is the one holding
    /// most of its keyframes. False with tiles already, without keyframes, and for a look point
    /// off the map (refused when the keyframe is added).
    pub fn leaves_first_tile(&self, tiling: &SubmapConfig, pose: &Isometry3<f64>) -> bool {
        if self.tiles.is_some() || self.trainer.keyframes().is_empty() {
            return false;
        }
        let config = tiling.anchored(self.trainer.keyframes());
        let (Ok(home), Ok(holding)) =
            (home_tile(&config, self.trainer.keyframes()), config.tiles_holding(&config.look_point(pose)))
        else {
            return false;
        };
        !holding.contains(&home)
    }

    /// Cuts the model into tiles kept in `dir` ([`TileSet::adopt`]): the trainer becomes its
    /// tile. Nothing changes on an error.
    pub fn start_tiles(
        &mut self,
        config: SubmapConfig,
        backend: BackendChoice,
        dir: &Path,
    ) -> Result<Vec<TileProblem>, SubmapError> {
        if self.tiles.is_some() {
            return Ok(Vec::new());
        }
        let (tiles, problems) = TileSet::adopt(config, &self.trainer, backend, dir)?;
        log::info!("the survey left its first tile: {} tiles in {}", tiles.tiles().len(), dir.display());
        self.tiles = Some(tiles);
        Ok(problems)
    }

    /// Adds a keyframe (camera-to-world odometry `pose`, its stamp and variances): to the
    /// trainer, or to the tiles that hold it ([`TileSet::add_keyframe`]). Returns its id and
    /// what went wrong with any tile on the way.
    pub fn add_keyframe(&mut self, keyframe: NewKeyframe<'_>) -> Result<(u64, Vec<TileProblem>), SubmapError> {
        if let Some(tiles) = &mut self.tiles {
            return tiles.add_keyframe(&mut self.trainer, keyframe);
        }
        let k = keyframe;
        let id = self.trainer.add_keyframe_at(KeyframeImage::Rgb8(k.rgb), k.intrinsics, k.pose, k.stamp_ns)?;
        if let Err(e) = self.trainer.set_pose_variance(id, k.pose_variance) {
            log::warn!("keyframe {id}: {e}; its pose prior takes the default σ");
        }
        Ok((id, Vec::new()))
    }

    /// The trainer a view at the odometry `pose` renders from: the trainer, or the tile it
    /// looks at ([`TileSet::tile_for_view`], loaded when frozen), with that tile and what went
    /// wrong on the way.
    pub fn view_trainer(&mut self, pose: &Isometry3<f64>) -> Result<ViewTrainer<'_>, SubmapError> {
        let Some(tiles) = &mut self.tiles else {
            return Ok(ViewTrainer { trainer: &mut self.trainer, tile: None, problems: Vec::new() });
        };
        let (tile, problems) = tiles.tile_for_view(&self.trainer, pose)?;
        let trainer = match tiles.trainer_in_memory(tile) {
            Some(trainer) => trainer,
            None => &mut self.trainer,
        };
        Ok(ViewTrainer { trainer, tile: Some(tile), problems })
    }

    /// With tiles, makes the tile after the current one (in id order, round) the one trained,
    /// loaded when frozen; returns what went wrong on the way. Nothing changes with one trainer
    /// or one tile.
    pub fn train_next_tile(&mut self) -> Result<Vec<TileProblem>, SubmapError> {
        let Some(tiles) = &mut self.tiles else { return Ok(Vec::new()) };
        let all = tiles.tiles();
        let next = all.iter().copied().find(|t| *t > tiles.current()).or(all.first().copied());
        match next {
            Some(tile) if tile != tiles.current() => tiles.switch_to(&mut self.trainer, tile),
            _ => Ok(Vec::new()),
        }
    }

    /// The trainer of `tile` when it is in memory (the current tile's included).
    pub fn tile_trainer(&mut self, tile: TileId) -> Option<&mut Trainer> {
        let tiles = self.tiles.as_mut()?;
        if tile == tiles.current() { Some(&mut self.trainer) } else { tiles.trainer_in_memory(tile) }
    }

    /// Writes every tile that changed since it was last written into the tile folder; returns
    /// what failed (nothing without tiles).
    pub fn save_tiles(&mut self) -> Vec<TileProblem> {
        match &mut self.tiles {
            Some(tiles) => tiles.save_all(&self.trainer),
            None => Vec::new(),
        }
    }
}
