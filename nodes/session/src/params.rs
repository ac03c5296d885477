//! nerf_node's parameters: the model and training ([`NerfConfig`], the names `uwrecon train` and
//! `uwrecon run` read too) and, beside them in the same `nerf_node: ros__parameters:` section, what
//! the node does with the model ([`NodeSettings`]: backend, checkpoints, renders, status). One file
//! (`launch_scripts/params/nerf.yaml`) serves the node and the CLI; the CLI ignores the node's
//! settings.

use serde::{Deserialize, Deserializer, Serialize};

use std::path::PathBuf;
use std::time::Duration;

use uw_nerf::{MediumView, NerfConfig};
use uw_water::restore::WaterSource;

use crate::submaps::SubmapConfig;
use crate::{RestoredOutput, SessionConfig, SubmapSettings};

/// What nerf_node does around training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NodeSettings {
    /// `auto` (a hardware GPU when there is one, else the CPU), `cpu` or `gpu`. Default `auto`.
    pub backend: uw_nerf::BackendChoice,
    /// Checkpoint file; empty = no checkpoints. Default `nerf_node/checkpoint.uwnerf` (relative to
    /// the working directory).
    pub checkpoint_path: String,
    /// Seconds between checkpoints while training, ≥ 0 (0 = only at shutdown). Default 60.
    pub checkpoint_interval_s: f64,
    /// Start from the checkpoint when one is there. Default true.
    pub resume: bool,
    /// Renders per second from the latest keyframe's pose on `nerf/render` and `nerf/depth`,
    /// ≥ 0 (0 = only on request). Default 0.5.
    pub render_rate_hz: f64,
    /// Resolution of those renders, fraction of the keyframe's, (0, 1]. Default 0.5.
    pub render_scale: f64,
    /// Renders (periodic and requested) show the scene through the water (true) or the
    /// water-free scene (false: [`uw_nerf::MediumView::WaterFree`], the object field's color
    /// without attenuation and backscatter, divided by its opacity along the ray).
    /// Default true.
    pub render_water: bool,
    /// With each periodic render, also publish the latest keyframe with the water taken out
    /// (the NeRF's depth at the keyframe's pose, at `render_scale`, and the water inverted on
    /// the keyframe's own pixels, full resolution) on `nerf/restored`; the water of raw frames
    /// only when the keyframes are raw frames. Default false.
    pub publish_restored: bool,
    /// The water restored frames are taken out of: `fit`, fitted to the keyframes with the
    /// NeRF's depth ([`uw_water::keyframes`], refitted every `water_refit_interval_s`; the
    /// NeRF's own water until the first fit succeeds), or `model`, the NeRF's own medium and
    /// water color. Default `fit`.
    pub restore_water: uw_water::restore::WaterSource,
    /// Seconds from the start of one water refit to the next, in (0, 1e7] (each refit renders the
    /// depth of up to `water_fit_max_keyframes` keyframes, a piece at a time between training
    /// steps, within a fifth of the time). Default 30.
    pub water_refit_interval_s: f64,
    /// Most keyframes in a water fit (an even sample of those held), 4–1000. Default 64.
    pub water_fit_max_keyframes: usize,
    /// A water fit is used only when the NeRF's depth agrees between the keyframes at least at
    /// this share of the fitted points' projections ([`uw_water::fit::WaterFit::depth_agreement`]),
    /// 0–1, and predicts the keyframes left out of it better than the NeRF's own water. Default
    /// 0.15 ([`uw_water::fit::DEFAULT_MIN_DEPTH_AGREEMENT`]).
    pub water_fit_min_depth_agreement: f32,
    /// With `restore_water: model`: restored frames are first divided by their exposure
    /// relative to the model (one gain, fitted to a render through the water at the keyframe's
    /// pose), so that auto-exposure flicker is not restored with the scene (with `fit` the
    /// gains come from the fit). Default true.
    pub restore_exposure: bool,
    /// Total-variation denoising of the restored frames, weight this many times each channel's
    /// estimated noise (`exp(β_a·r)` amplifies the sensor noise), 0–20; 0 = off. Default 2.
    pub restore_denoise: f32,
    /// Largest gain `exp(β_d·r)` a channel of a restored frame or water-free render is
    /// restored with, 1–1000; beyond it a pixel is blended towards the observed frame, fully
    /// at twice the gain. Default 8.
    pub restore_max_gain: f32,
    /// Resolution of renders requested on `nerf/render_request`, fraction of the latest
    /// keyframe's, (0, 1]. Default 1.
    pub request_scale: f64,
    /// Most render requests waiting; older ones are dropped beyond, 1–64. Default 4.
    pub max_pending_requests: usize,
    /// `nerf/status` messages per second, > 0. Default 1.
    pub status_rate_hz: f64,
    /// Keyframes waiting for the trainer; more are dropped (and counted), 1–10000. Default 64.
    pub keyframe_queue: usize,
    /// Frame of the keyframe poses and render requests (keyframe_node's `world_frame`); keyframes
    /// and requests in another frame are rejected (an empty frame_id counts as this one).
    /// Default `odom`.
    pub world_frame: String,
    /// With pose refinement on (`poses.enabled`): the frame of the corrected poses, published
    /// as the `map_frame → world_frame` transform on `/tf` (REP-105) and as the frame of
    /// `nerf/path`. Default `map`.
    pub map_frame: String,
    /// With pose refinement on: `/tf` and `nerf/path` messages per second, ≥ 0 (0 = none).
    /// Default 1.
    pub pose_rate_hz: f64,
    /// Cut the survey into tiles once it leaves its first one ([`crate::submaps`]): each tile a
    /// model of its own, those out of view frozen into the tile folder beside the checkpoint
    /// (`checkpoint_path` without its extension, plus `.tiles`). Needs a `checkpoint_path`.
    /// Default true.
    pub submaps: bool,
    /// Side of a tile, metres, 1–10000. Default 20.
    pub tile_size_m: f64,
    /// A tile also takes keyframes looking this far outside it, metres, [0, tile_size_m / 2).
    /// Default 5.
    pub tile_overlap_m: f64,
    /// Most tiles in memory, 1–64. Default 2 (about half a GiB each with the default model).
    pub max_active_tiles: usize,
}

impl Default for NodeSettings {
    fn default() -> Self {
        NodeSettings {
            backend: uw_nerf::BackendChoice::Auto,
            checkpoint_path: "nerf_node/checkpoint.uwnerf".into(),
            checkpoint_interval_s: 60.0,
            resume: true,
            render_rate_hz: 0.5,
            render_scale: 0.5,
            render_water: true,
            publish_restored: false,
            restore_water: uw_water::restore::WaterSource::Fit,
            water_refit_interval_s: 30.0,
            water_fit_max_keyframes: 64,
            water_fit_min_depth_agreement: uw_water::fit::DEFAULT_MIN_DEPTH_AGREEMENT,
            restore_exposure: true,
            restore_denoise: 2.0,
            restore_max_gain: uw_water::restore::DEFAULT_MAX_GAIN,
            request_scale: 1.0,
            max_pending_requests: 4,
            status_rate_hz: 1.0,
            keyframe_queue: 64,
            world_frame: "odom".into(),
            map_frame: "map".into(),
            pose_rate_hz: 1.0,
            submaps: true,
            tile_size_m: SubmapConfig::default().tile_m,
            tile_overlap_m: SubmapConfig::default().overlap_m,
            max_active_tiles: SubmapConfig::default().max_active_tiles,
        }
    }
}

impl NodeSettings {
    /// Names of the settings (keys of the params section that are not the model's).
    pub const KEYS: [&'static str; 26] = [
        "backend",
        "checkpoint_path",
        "checkpoint_interval_s",
        "resume",
        "render_rate_hz",
        "render_scale",
        "render_water",
        "publish_restored",
        "restore_water",
        "water_refit_interval_s",
        "water_fit_max_keyframes",
        "water_fit_min_depth_agreement",
        "restore_exposure",
        "restore_denoise",
        "restore_max_gain",
        "request_scale",
        "max_pending_requests",
        "status_rate_hz",
        "keyframe_queue",
        "world_frame",
        "map_frame",
        "pose_rate_hz",
        "submaps",
        "tile_size_m",
        "tile_overlap_m",
        "max_active_tiles",
    ];

    /// How restored frames are made (depth at `render_scale`).
    pub fn restore_options(&self) -> uw_water::restore::RestoreOptions {
        uw_water::restore::RestoreOptions {
            depth_scale: self.render_scale,
            exposure: self.restore_exposure,
            denoise: self.restore_denoise,
            max_gain: self.restore_max_gain,
        }
    }

    /// How the water of restored frames is fitted to the keyframes (with `restore_water: fit`).
    pub fn keyframe_water(&self) -> uw_water::keyframes::KeyframeWaterSettings {
        uw_water::keyframes::KeyframeWaterSettings {
            refit_interval_s: self.water_refit_interval_s,
            max_keyframes: self.water_fit_max_keyframes,
            depth_scale: self.render_scale,
            min_depth_agreement: self.water_fit_min_depth_agreement,
            ..Default::default()
        }
    }

    /// The tiling of `tile_size_m`, `tile_overlap_m` and `max_active_tiles`.
    pub fn tiling(&self) -> SubmapConfig {
        SubmapConfig {
            tile_m: self.tile_size_m,
            overlap_m: self.tile_overlap_m,
            max_active_tiles: self.max_active_tiles,
            ..Default::default()
        }
    }

    /// The tile folder beside the checkpoint (`None` without submaps or a checkpoint).
    pub fn tiles_dir(&self) -> Option<PathBuf> {
        (self.submaps && !self.checkpoint_path.is_empty())
            .then(|| PathBuf::from(&self.checkpoint_path).with_extension("tiles"))
    }

    /// The session nerf_node runs with these settings: no selection (keyframe_node selects).
    pub fn session_config(&self) -> SessionConfig {
        let period = |hz: f64| (hz > 0.0).then(|| Duration::from_secs_f64(1.0 / hz));
        SessionConfig {
            checkpoint: (!self.checkpoint_path.is_empty()).then(|| PathBuf::from(&self.checkpoint_path)),
            checkpoint_every: (self.checkpoint_interval_s > 0.0)
                .then(|| Duration::from_secs_f64(self.checkpoint_interval_s)),
            render_every: period(self.render_rate_hz),
            render_scale: self.render_scale,
            render_view: if self.render_water { MediumView::WithWater } else { MediumView::WaterFree },
            restored: self.publish_restored.then(|| RestoredOutput {
                options: self.restore_options(),
                fitted_water: (self.restore_water == WaterSource::Fit).then(|| self.keyframe_water()),
            }),
            status_every: period(self.status_rate_hz),
            selection: None,
            submaps: self.tiles_dir().map(|dir| SubmapSettings { tiling: self.tiling(), dir, backend: self.backend }),
        }
    }

    /// Checks every range; the error names the parameter.
    pub fn validate(&self) -> Result<(), String> {
        let rate = |v: f64| v.is_finite() && v >= 0.0;
        let fraction = |v: f64| v > 0.0 && v <= 1.0;
        if !rate(self.checkpoint_interval_s) {
            return Err(format!("checkpoint_interval_s {} must be ≥ 0", self.checkpoint_interval_s));
        }
        if !(rate(self.render_rate_hz) && self.render_rate_hz <= 100.0) {
            return Err(format!("render_rate_hz {} outside 0..=100", self.render_rate_hz));
        }
        if !fraction(self.render_scale) {
            return Err(format!("render_scale {} outside (0, 1]", self.render_scale));
        }
        // render_scale is in range here: only the denoise strength can fail
        self.restore_options().validate().map_err(|e| format!("restore_denoise/restore_max_gain: {e}"))?;
        let most = uw_water::keyframes::MAX_REFIT_INTERVAL_S;
        if !(self.water_refit_interval_s > 0.0 && self.water_refit_interval_s <= most) {
            return Err(format!("water_refit_interval_s {} outside (0, {most}]", self.water_refit_interval_s));
        }
        if !(4..=uw_water::fit::MAX_VIEWS).contains(&self.water_fit_max_keyframes) {
            return Err(format!(
                "water_fit_max_keyframes {} outside 4..={}",
                self.water_fit_max_keyframes,
                uw_water::fit::MAX_VIEWS
            ));
        }
        if !(0.0..=1.0).contains(&self.water_fit_min_depth_agreement) {
            return Err(format!("water_fit_min_depth_agreement {} outside [0, 1]", self.water_fit_min_depth_agreement));
        }
        if !fraction(self.request_scale) {
            return Err(format!("request_scale {} outside (0, 1]", self.request_scale));
        }
        if !(1..=64).contains(&self.max_pending_requests) {
            return Err(format!("max_pending_requests {} outside 1..=64", self.max_pending_requests));
        }
        if !(self.status_rate_hz.is_finite() && self.status_rate_hz > 0.0 && self.status_rate_hz <= 100.0) {
            return Err(format!("status_rate_hz {} outside (0, 100]", self.status_rate_hz));
        }
        if self.world_frame.is_empty() {
            return Err("world_frame must not be empty".into());
        }
        if self.map_frame.is_empty() || self.map_frame == self.world_frame {
            return Err(format!("map_frame {:?} must be a frame other than world_frame", self.map_frame));
        }
        if !(self.pose_rate_hz.is_finite() && (0.0..=100.0).contains(&self.pose_rate_hz)) {
            return Err(format!("pose_rate_hz {} outside [0, 100]", self.pose_rate_hz));
        }
        if !(1..=10000).contains(&self.keyframe_queue) {
            return Err(format!("keyframe_queue {} outside 1..=10000", self.keyframe_queue));
        }
        self.tiling().validate().map_err(|e| format!("tile_size_m/tile_overlap_m/max_active_tiles: {e}"))?;
        Ok(())
    }
}

/// All of nerf_node's parameters. Deserializes from one mapping: the [`NodeSettings::KEYS`] go to
/// [`NodeSettings`], everything else to [`NerfConfig`]; an unknown name anywhere is an error
/// naming it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct NerfNodeParams {
    /// The model and its training.
    pub nerf: NerfConfig,
    /// The node's settings.
    pub node: NodeSettings,
}

impl NerfNodeParams {
    /// Checks both parts.
    pub fn validate(&self) -> Result<(), String> {
        self.nerf.validate().map_err(|e| e.to_string())?;
        self.node.validate()
    }
}

impl<'de> Deserialize<'de> for NerfNodeParams {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        use serde::de::Error;
        let value = serde_json::Value::deserialize(deserializer)?;
        let mut model = match value {
            serde_json::Value::Object(m) => m,
            serde_json::Value::Null => serde_json::Map::new(),
            other => return Err(D::Error::custom(format!("expected a mapping of parameters, got {other}"))),
        };
        let mut node = serde_json::Map::new();
        for key in NodeSettings::KEYS {
            if let Some(v) = model.remove(key) {
                node.insert(key.to_string(), v);
            }
        }
        let named =
            |e: serde_path_to_error::Error<serde_json::Error>| D::Error::custom(format!("{}: {}", e.path(), e.inner()));
        let nerf = serde_path_to_error::deserialize(serde_json::Value::Object(model)).map_err(named)?;
        let node = serde_path_to_error::deserialize(serde_json::Value::Object(node)).map_err(named)?;
        Ok(NerfNodeParams { nerf, node })
    }
}

impl Serialize for NerfNodeParams {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        use serde::ser::Error;
        let mut all = match serde_json::to_value(&self.nerf).map_err(S::Error::custom)? {
            serde_json::Value::Object(m) => m,
            _ => return Err(S::Error::custom("NerfConfig is not a mapping")),
        };
        if let serde_json::Value::Object(node) = serde_json::to_value(&self.node).map_err(S::Error::custom)? {
            all.extend(node);
        }
        all.serialize(serializer)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splits_model_and_node_settings_and_names_unknown_keys() {
        let p: NerfNodeParams =
            serde_json::from_str(r#"{"render_rate_hz": 2.0, "train": {"seed": 7}, "resume": false}"#).unwrap();
        assert_eq!(p.node.render_rate_hz, 2.0);
        assert!(!p.node.resume);
        assert_eq!(p.nerf.train.seed, 7);
        assert_eq!(p.nerf.grid, NerfConfig::default().grid);
        let e = serde_json::from_str::<NerfNodeParams>(r#"{"render_hz": 2.0}"#).unwrap_err().to_string();
        assert!(e.contains("render_hz"), "{e}");
        let e = serde_json::from_str::<NerfNodeParams>(r#"{"resume": "yes"}"#).unwrap_err().to_string();
        assert!(e.contains("resume") && e.contains("bool"), "{e}");
        let e = serde_json::from_str::<NerfNodeParams>(r#"{"train": {"seed": "x"}}"#).unwrap_err().to_string();
        assert!(e.contains("train.seed"), "{e}");
        let back: NerfNodeParams = serde_json::from_value(serde_json::to_value(&p).unwrap()).unwrap();
        assert_eq!(back, p);
    }

    #[test]
    fn ranges_are_checked() {
        let mut s = NodeSettings::default();
        assert!(s.validate().is_ok());
        s.render_scale = 0.0;
        assert!(s.validate().unwrap_err().contains("render_scale"));
        let e = serde_json::from_str::<NerfNodeParams>(r#"{"backend": "cuda"}"#).unwrap_err().to_string();
        assert!(e.contains("backend") && e.contains("cuda"), "{e}");
        let p: NerfNodeParams = serde_json::from_str(r#"{"backend": "gpu"}"#).unwrap();
        assert_eq!(p.node.backend, uw_nerf::BackendChoice::Gpu);
        let p: NerfNodeParams = serde_json::from_str(r#"{"restore_water": "model"}"#).unwrap();
        assert_eq!(p.node.restore_water, uw_water::restore::WaterSource::Model);
        let e = serde_json::from_str::<NerfNodeParams>(r#"{"restore_water": "lake"}"#).unwrap_err().to_string();
        assert!(e.contains("restore_water") && e.contains("lake"), "{e}");
        let mut s = NodeSettings { water_refit_interval_s: 0.0, ..Default::default() };
        assert!(s.validate().unwrap_err().contains("water_refit_interval_s"));
        s.water_refit_interval_s = 30.0;
        s.water_fit_max_keyframes = 2;
        assert!(s.validate().unwrap_err().contains("water_fit_max_keyframes"));
        s.water_fit_max_keyframes = 64;
        assert!(s.validate().is_ok());
        assert!(s.keyframe_water().validate().is_ok());
        s.publish_restored = true;
        s.render_water = false;
        let c = s.session_config();
        assert!(c.validate().is_ok());
        assert_eq!(c.render_every, Some(Duration::from_secs(2)));
        assert_eq!(c.render_view, MediumView::WaterFree);
        assert_eq!(c.restored.and_then(|r| r.fitted_water), Some(s.keyframe_water()));
        let tiles = c.submaps.expect("submaps by default");
        assert_eq!(tiles.dir, PathBuf::from("nerf_node/checkpoint.tiles"));
        assert_eq!(tiles.tiling, SubmapConfig::default());
        s.tile_overlap_m = 10.0;
        assert!(s.validate().unwrap_err().contains("tile_overlap_m"));
        s.tile_overlap_m = 5.0;
        s.checkpoint_path.clear();
        s.render_rate_hz = 0.0;
        let c = s.session_config();
        assert_eq!((c.checkpoint, c.render_every, c.submaps), (None, None, None));
    }
}
