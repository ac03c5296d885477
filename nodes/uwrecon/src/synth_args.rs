//! `uwrecon synth`'s arguments and the dive configuration made of them.

use std::path::PathBuf;

use uwrecon::synth::SynthConfig;

#[derive(clap::Args, Debug)]
pub(crate) struct SynthArgs {
    /// Output bag, e.g. bags/dive.mcap.
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// Seed of the scene layout and of every noise source.
    #[arg(long, default_value_t = 1)]
    pub(crate) seed: u64,
    /// Length of the dive in seconds [default: 12 for a leg; two legs and a turn for a lawnmower].
    #[arg(long)]
    pub(crate) duration: Option<f64>,
    /// Camera frame rate in Hz.
    #[arg(long, default_value_t = 10.0)]
    pub(crate) fps: f64,
    /// Publish /camera/image_raw/compressed (jpeg) instead of raw /camera/image_raw.
    #[arg(long)]
    pub(crate) compressed: bool,
    /// JPEG quality of a compressed dive (1–100).
    #[arg(long, default_value_t = 90, value_parser = clap::value_parser!(u8).range(1..=100))]
    pub(crate) jpeg_quality: u8,
    /// The trajectory: one survey leg, or a lawnmower (parallel legs, every other one flown back).
    #[arg(long, value_enum, default_value = "leg")]
    pub(crate) survey: SurveyKind,
    /// Lawnmower: length of each leg, metres.
    #[arg(long, default_value_t = 5.0)]
    pub(crate) leg_length: f64,
    /// Lawnmower: distance between neighbouring legs, metres.
    #[arg(long, default_value_t = 1.2)]
    pub(crate) leg_spacing: f64,
    /// Fly the track back at this height above the seabed, metres (the first pass flies at
    /// 2): a turn in place with a climb at 0.2 m/s (at least 6 s), then the track in reverse.
    /// --duration is then one pass.
    #[arg(long)]
    pub(crate) return_altitude: Option<f64>,
    /// What /odom reports: white noise around the exact pose, or dead reckoning that drifts
    /// (DVL scale error, compass bias and heading-dependent error, heading random walk)
    /// [default: white for a leg, dead-reckoning for a lawnmower].
    #[arg(long, value_enum)]
    pub(crate) odometry: Option<OdometryKind>,
    /// The water: the bundled dives' (blue-green coastal), or a preset after Jerlov's water
    /// types (docs/cli.md lists their coefficients).
    #[arg(long, value_enum, default_value = "bundled")]
    pub(crate) water: WaterKind,
    /// How far below the horizontal the camera looks, degrees (0–90; 90: straight down).
    #[arg(long, default_value_t = 50.0)]
    pub(crate) camera_pitch: f64,
    /// Image size WIDTHxHEIGHT.
    #[arg(long, default_value = "320x240", value_parser = parse_size)]
    pub(crate) size: (u32, u32),
}

/// `uwrecon synth --survey`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq)]
pub(crate) enum SurveyKind {
    Leg,
    Lawnmower,
}

/// `uwrecon synth --water`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq)]
pub(crate) enum WaterKind {
    Bundled,
    Clear,
    Oceanic,
    Coastal,
    Turbid,
}

/// `uwrecon synth --odometry`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq)]
pub(crate) enum OdometryKind {
    White,
    DeadReckoning,
}

/// The dive `uwrecon synth` makes of its flags.
pub(crate) fn synth_config(a: &SynthArgs) -> SynthConfig {
    use uwrecon::synth::{DeadReckoning, OdometryModel, Survey, WaterPreset};
    let survey = match a.survey {
        SurveyKind::Leg => Survey::Leg,
        SurveyKind::Lawnmower => Survey::Lawnmower { leg_length: a.leg_length, spacing: a.leg_spacing },
    };
    let odometry = match a.odometry.unwrap_or(match a.survey {
        SurveyKind::Leg => OdometryKind::White,
        SurveyKind::Lawnmower => OdometryKind::DeadReckoning,
    }) {
        OdometryKind::White => OdometryModel::White,
        OdometryKind::DeadReckoning => OdometryModel::DeadReckoning(DeadReckoning::default()),
    };
    SynthConfig {
        seed: a.seed,
        duration: a.duration.unwrap_or_else(|| survey.default_duration()),
        fps: a.fps,
        compressed: a.compressed,
        jpeg_quality: a.jpeg_quality,
        survey,
        return_altitude: a.return_altitude,
        odometry,
        camera_pitch_deg: a.camera_pitch,
        width: a.size.0,
        height: a.size.1,
        water: match a.water {
            WaterKind::Bundled => WaterPreset::Bundled,
            WaterKind::Clear => WaterPreset::Clear,
            WaterKind::Oceanic => WaterPreset::Oceanic,
            WaterKind::Coastal => WaterPreset::Coastal,
            WaterKind::Turbid => WaterPreset::Turbid,
        }
        .into(),
        ..Default::default()
    }
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(|| format!("{s:?} is not WIDTHxHEIGHT"))?;
    let w: u32 = w.trim().parse().map_err(|e| format!("width {w:?}: {e}"))?;
    let h: u32 = h.trim().parse().map_err(|e| format!("height {h:?}: {e}"))?;
    Ok((w, h))
}
