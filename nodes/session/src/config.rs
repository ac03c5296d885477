//! What a session does around training ([`SessionConfig`]), with its ranges checked.

use std::path::PathBuf;
use std::time::Duration;

use uw_keyframe::select::SelectorConfig;
use uw_nerf::{BackendChoice, MediumView};
use uw_water::keyframes::KeyframeWaterSettings;
use uw_water::restore::RestoreOptions;

use crate::SessionError;
use crate::submaps::SubmapConfig;

/// Where and how a session cuts a survey into tiles once it leaves its first one.
#[derive(Debug, Clone, PartialEq)]
pub struct SubmapSettings {
    /// The tiling.
    pub tiling: SubmapConfig,
    /// The tile folder: tile checkpoints and the keyframe archive.
    pub dir: PathBuf,
    /// The backend of tiles made or loaded.
    pub backend: BackendChoice,
}

/// The latest keyframe's restored view (with each periodic render).
#[derive(Debug, Clone, PartialEq)]
pub struct RestoredOutput {
    /// How frames are restored (`depth_scale` is the periodic render's scale).
    pub options: RestoreOptions,
    /// Through a water fitted to the keyframes and refitted as the model trains (`None`: the
    /// NeRF's own water).
    pub fitted_water: Option<KeyframeWaterSettings>,
}

/// What a session does around training. The default does nothing but train: no checkpoints,
/// no periodic renders or status, every frame offered becomes a keyframe.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionConfig {
    /// Checkpoint file (`None`: no checkpoints).
    pub checkpoint: Option<PathBuf>,
    /// Time between checkpoints while training (`None`: only when asked and at the end).
    pub checkpoint_every: Option<Duration>,
    /// Time between periodic renders of the latest keyframe's view (`None`: none).
    pub render_every: Option<Duration>,
    /// Resolution of periodic renders, fraction of the keyframe's, (0, 1]. Default 0.5.
    pub render_scale: f64,
    /// Renders through the water or water-free. Default through the water.
    pub render_view: MediumView,
    /// The latest keyframe restored with each periodic render (`None`: not).
    pub restored: Option<RestoredOutput>,
    /// Time between status events (`None`: none).
    pub status_every: Option<Duration>,
    /// Keyframe selection among the frames offered (`None`: every frame offered is a keyframe).
    pub selection: Option<SelectorConfig>,
    /// Tiles once the survey leaves its first tile (`None`: one model however long the dive).
    /// Set live, it takes effect only while the model is not cut into tiles yet.
    pub submaps: Option<SubmapSettings>,
}

impl Default for SessionConfig {
    fn default() -> Self {
        SessionConfig {
            checkpoint: None,
            checkpoint_every: None,
            render_every: None,
            render_scale: 0.5,
            render_view: MediumView::WithWater,
            restored: None,
            status_every: None,
            selection: None,
            submaps: None,
        }
    }
}

impl SessionConfig {
    /// Checks every range; the error names the field.
    pub fn validate(&self) -> Result<(), SessionError> {
        if !(self.render_scale > 0.0 && self.render_scale <= 1.0) {
            return Err(SessionError::Config(format!("render scale {} outside (0, 1]", self.render_scale)));
        }
        for (name, every) in [("checkpoint", self.checkpoint_every), ("status", self.status_every)] {
            if every.is_some_and(|d| d.is_zero()) {
                return Err(SessionError::Config(format!("{name} interval must be > 0 (None: never)")));
            }
        }
        if let Some(r) = &self.restored {
            r.options.validate().map_err(|e| SessionError::Config(format!("restored frames: {e}")))?;
            if let Some(w) = &r.fitted_water {
                w.validate().map_err(|e| SessionError::Config(format!("restored frames' water: {e}")))?;
            }
        }
        if let Some(s) = &self.selection {
            s.validate()?;
        }
        if let Some(s) = &self.submaps {
            s.tiling.validate()?;
        }
        Ok(())
    }
}
