//! A fitted water kept beside a model (`MODEL/water.json`), so that water-free renders made
//! later (`uwrecon render --medium off`) go through the water the session fitted. Written
//! atomically; read with its size, version and every value checked.

use std::path::{Path, PathBuf};

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use crate::WaterError;
use crate::fit::{BETA_RANGE, FitPoint, HeldOutPrediction, MAX_VEILING_LIGHT, WaterFit};
use uw_nerf::composite::Medium;

/// The file's name inside a model folder.
pub const FILE_NAME: &str = "water.json";

/// Format version this build writes and reads.
pub const VERSION: u32 = 1;

/// Largest file read: the fit's points take about 80 bytes each.
pub const MAX_FILE_BYTES: u64 = 64 << 20;

/// A fitted water as saved: the fit less the gains of the views it was fitted to.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SavedWater {
    /// Format version ([`VERSION`]).
    pub version: u32,
    /// Attenuation `β_d` per channel, per metre.
    pub attenuation: [f32; 3],
    /// Backscatter `β_b` per channel, per metre.
    pub backscatter: [f32; 3],
    /// Veiling light `B∞` per channel.
    pub veiling_light: [f32; 3],
    /// Root mean square residual per channel.
    pub rms: [f32; 3],
    /// [`WaterFit::depth_agreement`].
    pub depth_agreement: f32,
    /// [`WaterFit::ranges_seen`], metres.
    pub ranges_seen: [f32; 2],
    /// [`WaterFit::held_out`] (absent in files written before it was kept).
    #[serde(default)]
    pub held_out: Option<HeldOutPrediction>,
    /// The surface points (x, y, z in odom, metres) and their water-free colors, for the
    /// exposure gain of a view ([`WaterFit::gain_of`]).
    pub points: Vec<[f32; 6]>,
}

/// The water file of a model folder (beside the checkpoint when `model` is the file).
pub fn path_in(model: &Path) -> PathBuf {
    if model.is_file() { model.with_file_name(FILE_NAME) } else { model.join(FILE_NAME) }
}

/// The water file beside the checkpoint file `checkpoint`.
pub fn beside(checkpoint: &Path) -> PathBuf {
    checkpoint.with_file_name(FILE_NAME)
}

impl SavedWater {
    /// What is saved of `fit`.
    pub fn of(fit: &WaterFit) -> Self {
        SavedWater {
            version: VERSION,
            attenuation: fit.medium.attenuation,
            backscatter: fit.medium.backscatter,
            veiling_light: fit.water,
            rms: fit.rms,
            depth_agreement: fit.depth_agreement,
            ranges_seen: fit.ranges_seen,
            held_out: fit.held_out,
            points: fit
                .points
                .iter()
                .map(|p| {
                    let q = p.position.map(|v| v as f32);
                    [q.x, q.y, q.z, p.color[0], p.color[1], p.color[2]]
                })
                .collect(),
        }
    }

    /// The fit again (no view gains; [`WaterFit::observations`] and [`WaterFit::pairs`] 0),
    /// after checking every value.
    pub fn to_fit(&self) -> Result<WaterFit, WaterError> {
        let bad = |what: String| Err(WaterError::Fit(format!("saved water: {what}")));
        if self.version != VERSION {
            return bad(format!("format version {} (this build reads {VERSION})", self.version));
        }
        let beta = |v: &f32| v.is_finite() && (BETA_RANGE.0 as f32..=BETA_RANGE.1 as f32).contains(v);
        if !self.attenuation.iter().chain(&self.backscatter).all(beta) {
            return bad(format!("coefficients {:?} / {:?} outside {BETA_RANGE:?}", self.attenuation, self.backscatter));
        }
        if !self.veiling_light.iter().all(|v| v.is_finite() && (0.0..=MAX_VEILING_LIGHT as f32).contains(v)) {
            return bad(format!("veiling light {:?} outside [0, {MAX_VEILING_LIGHT}]", self.veiling_light));
        }
        let finite = self.rms.iter().chain(&self.ranges_seen).chain([&self.depth_agreement]);
        if !finite.clone().all(|v| v.is_finite() && *v >= 0.0) {
            return bad("negative or non-finite rms, ranges or depth agreement".into());
        }
        if let Some(h) = &self.held_out
            && !(h.skill.iter().all(|v| v.is_finite() && *v <= 1.0) && h.rms.iter().all(|v| v.is_finite() && *v >= 0.0))
        {
            return bad(format!("held-out skill {:?} or rms {:?} out of range", h.skill, h.rms));
        }
        if self.points.iter().flatten().any(|v| !v.is_finite()) {
            return bad("a point is not finite".into());
        }
        Ok(WaterFit {
            medium: Medium { attenuation: self.attenuation, backscatter: self.backscatter },
            water: self.veiling_light,
            gains: Vec::new(),
            views_with_pairs: 0,
            points: self
                .points
                .iter()
                .map(|p| FitPoint {
                    position: Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])),
                    color: [p[3], p[4], p[5]],
                })
                .collect(),
            observations: 0,
            pairs: 0,
            rms: self.rms,
            depth_agreement: self.depth_agreement,
            ranges_seen: self.ranges_seen,
            held_out: self.held_out,
        })
    }

    /// Writes `fit` to `path` atomically.
    pub fn save(fit: &WaterFit, path: &Path) -> Result<(), WaterError> {
        let json =
            serde_json::to_vec(&SavedWater::of(fit)).map_err(|e| WaterError::Fit(format!("saved water: {e}")))?;
        uw_common::fs::write_atomic(path, &json)
            .map_err(|e| WaterError::Fit(format!("writing {}: {e}", path.display())))
    }

    /// Reads the fit at `path`: `Ok(None)` when there is no file, an error when it is too
    /// large, malformed or holds values out of range.
    pub fn load(path: &Path) -> Result<Option<WaterFit>, WaterError> {
        let io = |e: std::io::Error| WaterError::Fit(format!("reading {}: {e}", path.display()));
        let size = match std::fs::metadata(path) {
            Ok(m) => m.len(),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(io(e)),
        };
        if size > MAX_FILE_BYTES {
            return Err(WaterError::Fit(format!("{}: {size} bytes, more than {MAX_FILE_BYTES}", path.display())));
        }
        let bytes = std::fs::read(path).map_err(io)?;
        let saved: SavedWater =
            serde_json::from_slice(&bytes).map_err(|e| WaterError::Fit(format!("{}: {e}", path.display())))?;
        saved.to_fit().map(Some).map_err(|e| WaterError::Fit(format!("{}: {e}", path.display())))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fit() -> WaterFit {
        WaterFit {
            medium: Medium { attenuation: [0.45, 0.11, 0.09], backscatter: [0.4, 0.18, 0.15] },
            water: [0.07, 0.3, 1.5],
            gains: vec![1.0, 1.1],
            views_with_pairs: 2,
            points: vec![FitPoint { position: Point3::new(1.0, -2.0, 0.25), color: [0.5, 0.25, 0.125] }],
            observations: 8,
            pairs: 3,
            rms: [0.01, 0.02, 0.03],
            depth_agreement: 0.9,
            ranges_seen: [1.5, 4.0],
            held_out: Some(HeldOutPrediction {
                views: 2,
                observations: 80,
                skill: [0.5, 0.25, -0.1],
                rms: [0.02; 3],
                fallback_rms: Some([0.03; 3]),
            }),
        }
    }

    #[test]
    fn a_saved_water_loads_as_it_was_fitted() {
        let dir = tempfile::tempdir().unwrap();
        let path = path_in(dir.path());
        assert!(SavedWater::load(&path).unwrap().is_none(), "no file: no water");
        SavedWater::save(&fit(), &path).unwrap();
        let back = SavedWater::load(&path).unwrap().unwrap();
        let expected = WaterFit { gains: vec![], views_with_pairs: 0, observations: 0, pairs: 0, ..fit() };
        assert_eq!(back, expected);
        assert!(back.veil_at_bound(2));
    }

    #[test]
    fn a_bad_water_file_is_refused_with_the_reason() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(FILE_NAME);
        let good = serde_json::to_value(SavedWater::of(&fit())).unwrap();
        type Change = Box<dyn Fn(&mut serde_json::Value)>;
        let cases: [(&str, Change); 6] = [
            ("format version", Box::new(|v| v["version"] = 99.into())),
            ("coefficients", Box::new(|v| v["attenuation"][0] = 7.0.into())),
            ("veiling light", Box::new(|v| v["veiling_light"][1] = (-1.0).into())),
            ("depth agreement", Box::new(|v| v["depth_agreement"] = (-0.5).into())),
            ("held-out skill", Box::new(|v| v["held_out"]["skill"][0] = 2.0.into())),
            ("missing field", Box::new(|v| drop(v.as_object_mut().unwrap().remove("points")))),
        ];
        for (what, change) in cases {
            let mut v = good.clone();
            change(&mut v);
            std::fs::write(&path, serde_json::to_vec(&v).unwrap()).unwrap();
            let e = SavedWater::load(&path).unwrap_err().to_string();
            let expected = if what == "missing field" { "points" } else { what };
            assert!(e.contains(expected) && e.contains(FILE_NAME), "{what}: {e}");
        }
        std::fs::write(&path, b"{not json").unwrap();
        assert!(SavedWater::load(&path).is_err());
    }
}
