//! Waters of synthetic dives (`uwrecon synth --water`), after Jerlov's optical water types, kept
//! beside the fit and the restoration so that both are tested in each. The coefficients are
//! broadband values for an RGB camera chosen within the ranges those types span (red is always
//! attenuated by at least pure water's absorption, about 0.3 per metre at 600 nm; clear ocean
//! water passes blue best and coastal water green, as its dissolved matter absorbs blue), with a
//! backscatter coefficient at or above the attenuation and a veiling light in the water's
//! colour; they are approximate, not measurements.

use uw_nerf::composite::Medium;

/// A water type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WaterPreset {
    /// The water of the bundled dives: blue-green coastal water (the default).
    Bundled,
    /// Clear oceanic water (Jerlov I): red strongly attenuated, blue passed, a faint veil.
    Clear,
    /// Oceanic water (Jerlov II–III): red strongly attenuated with a faint red veiling light.
    Oceanic,
    /// Coastal water (Jerlov 1C–3C): green passed best, a brighter green veil.
    Coastal,
    /// Turbid coastal water (Jerlov 5C–7C): everything attenuated fast, blue most after red.
    Turbid,
}

/// A preset's water per channel (R, G, B).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PresetWater {
    /// Attenuation `β_D`, per metre.
    pub attenuation: [f64; 3],
    /// Backscatter `β_B`, per metre.
    pub backscatter: [f64; 3],
    /// Veiling light `B∞`.
    pub veiling_light: [f64; 3],
}

impl PresetWater {
    /// The coefficients as a [`Medium`].
    pub fn medium(&self) -> Medium<f32> {
        Medium { attenuation: self.attenuation.map(|v| v as f32), backscatter: self.backscatter.map(|v| v as f32) }
    }
}

impl WaterPreset {
    /// Every preset, in order.
    pub const ALL: [WaterPreset; 5] =
        [WaterPreset::Bundled, WaterPreset::Clear, WaterPreset::Oceanic, WaterPreset::Coastal, WaterPreset::Turbid];

    /// The water of this preset.
    pub fn water(self) -> PresetWater {
        let (attenuation, backscatter, veiling_light) = match self {
            WaterPreset::Bundled => ([0.45, 0.11, 0.09], [0.40, 0.18, 0.15], [0.07, 0.30, 0.38]),
            WaterPreset::Clear => ([0.38, 0.06, 0.03], [0.38, 0.07, 0.04], [0.01, 0.10, 0.30]),
            WaterPreset::Oceanic => ([0.42, 0.09, 0.07], [0.42, 0.12, 0.10], [0.04, 0.18, 0.32]),
            WaterPreset::Coastal => ([0.50, 0.17, 0.22], [0.55, 0.30, 0.32], [0.06, 0.28, 0.24]),
            WaterPreset::Turbid => ([0.75, 0.38, 0.62], [0.85, 0.55, 0.65], [0.12, 0.32, 0.18]),
        };
        PresetWater { attenuation, backscatter, veiling_light }
    }
}
