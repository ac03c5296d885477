//! Trajectories of synthetic dives and the odometry a vehicle would report along them.
//!
//! Two trajectories: the single survey leg of the bundled dives, and a lawnmower survey
//! (parallel legs joined by half-circle turns; every other leg flies back, so it sees the seabed
//! of the leg beside it from the opposite side). Two odometry models: white noise around the
//! exact pose (a near-perfect navigation solution), and dead reckoning (DVL velocity integrated
//! under a compass heading), which drifts as a real vehicle's does.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector2, Vector3};
use serde::{Deserialize, Serialize};
use uw_common::Rng;

/// Forward speed of the vehicle along every trajectory, m/s.
pub const SURVEY_SPEED: f64 = 0.25;

/// The trajectory of a synthetic dive.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum Survey {
    /// One leg along +x with sway, yaw and heave ([`super::base_pose`]). The default.
    #[default]
    Leg,
    /// Parallel legs along ±x, `spacing` apart in +y, joined by half-circle turns of radius
    /// `spacing / 2`; the dive's duration decides how many legs are flown.
    Lawnmower {
        /// Length of each leg, m. Default 5.
        leg_length: f64,
        /// Distance between neighbouring legs, m. Default 1.2 (the camera's footprint on the
        /// seabed is about 3 m wide, so neighbouring legs see more than half of each other's).
        spacing: f64,
    },
}

impl Survey {
    /// A lawnmower survey with the default leg length and spacing.
    pub fn lawnmower() -> Self {
        Survey::Lawnmower { leg_length: 5.0, spacing: 1.2 }
    }

    /// The default duration of a dive on this trajectory, s: 12 for a leg, two legs and the
    /// turn between them for a lawnmower.
    pub fn default_duration(&self) -> f64 {
        match *self {
            Survey::Leg => 12.0,
            Survey::Lawnmower { leg_length, spacing } => {
                (2.0 * leg_length + std::f64::consts::PI * spacing / 2.0) / SURVEY_SPEED
            }
        }
    }

    /// Errs on a leg shorter than 0.5 m or longer than 10 km, or a spacing outside 0.2–100 m.
    pub fn validate(&self) -> anyhow::Result<()> {
        if let Survey::Lawnmower { leg_length, spacing } = *self {
            anyhow::ensure!(
                (0.5..=10_000.0).contains(&leg_length),
                "leg length {leg_length} m out of range [0.5, 10000]"
            );
            anyhow::ensure!((0.2..=100.0).contains(&spacing), "leg spacing {spacing} m out of range [0.2, 100]");
        }
        Ok(())
    }

    /// Exact pose of base_link in odom at time `t` (seconds from the start of the dive; before
    /// 0 the first leg is extended backwards).
    pub fn base_pose(&self, t: f64) -> Isometry3<f64> {
        match *self {
            Survey::Leg => super::base_pose(t),
            Survey::Lawnmower { leg_length, spacing } => {
                let (xy, yaw) = lawnmower_track(leg_length, spacing, SURVEY_SPEED * t);
                let z = SURVEY_ALTITUDE + 0.08 * (0.3 * t).sin();
                let roll = 0.02 * (0.9 * t).sin();
                let pitch = 0.03 * (0.6 * t).cos();
                let sway = 0.1 * (0.4 * t).sin();
                let side = Vector2::new(-yaw.sin(), yaw.cos());
                let p = xy + side * sway;
                Isometry3::from_parts(
                    Translation3::new(p.x, p.y, z),
                    UnitQuaternion::from_euler_angles(roll, pitch, yaw + 0.05 * (0.25 * t + 0.5).sin()),
                )
            }
        }
    }

    /// The region of the seabed the dive sees: (x min, x max, y min, y max), metres.
    pub fn extent(&self, duration: f64) -> (f64, f64, f64, f64) {
        match *self {
            Survey::Leg => (-1.0, SURVEY_SPEED * duration + 6.0, -2.5, 2.5),
            Survey::Lawnmower { leg_length, spacing } => {
                let lap = leg_length + std::f64::consts::PI * spacing / 2.0;
                let legs = (SURVEY_SPEED * duration / lap).floor() + 1.0;
                (-4.0, leg_length + 4.0, -3.0, (legs - 1.0) * spacing + 3.0)
            }
        }
    }
}

/// Height of base_link above the seabed's mean level along every survey's track, m (the track
/// heaves a little about it).
pub const SURVEY_ALTITUDE: f64 = 2.0;

/// Shortest turn between two passes, s.
const TURN_MIN_S: f64 = 6.0;
/// Climb or descent rate during the turn between two passes, m/s.
const CLIMB_SPEED: f64 = 0.2;

/// What the vehicle flies: a survey's track once, or once and then back at a second altitude
/// (a turn in place with a climb or descent, then the track retraced in reverse), as a survey
/// repeated higher up to see the same seabed through more water.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Flight {
    /// The track.
    pub survey: Survey,
    /// Length of one pass along the track, s.
    pub pass_duration: f64,
    /// Height of base_link above the seabed's mean level on the way back, m; `None`: one pass.
    pub return_altitude: Option<f64>,
}

impl Flight {
    /// The track flown once, for `pass_duration` seconds.
    pub fn once(survey: Survey, pass_duration: f64) -> Self {
        Flight { survey, pass_duration, return_altitude: None }
    }

    /// Length of the turn between the passes, s: the climb at 0.2 m/s, at least 6 s (0 for one
    /// pass).
    pub fn turn_duration(&self) -> f64 {
        self.return_altitude.map_or(0.0, |a| TURN_MIN_S.max((a - SURVEY_ALTITUDE).abs() / CLIMB_SPEED))
    }

    /// Length of the whole flight, s.
    pub fn duration(&self) -> f64 {
        match self.return_altitude {
            None => self.pass_duration,
            Some(_) => 2.0 * self.pass_duration + self.turn_duration(),
        }
    }

    /// Errs on a return altitude outside 0.5–50 m.
    pub fn validate(&self) -> anyhow::Result<()> {
        if let Some(a) = self.return_altitude {
            anyhow::ensure!((0.5..=50.0).contains(&a), "return altitude {a} m out of range [0.5, 50]");
        }
        self.survey.validate()
    }

    /// Exact pose of base_link in odom at time `t` (seconds from the start of the dive; outside
    /// the flight the track is extended).
    pub fn base_pose(&self, t: f64) -> Isometry3<f64> {
        let Some(altitude) = self.return_altitude else { return self.survey.base_pose(t) };
        let end = self.pass_duration;
        if t <= end {
            return self.survey.base_pose(t);
        }
        let turn = self.turn_duration();
        let (done, on_track) = if t < end + turn {
            (0.5 - 0.5 * (std::f64::consts::PI * (t - end) / turn).cos(), self.survey.base_pose(end))
        } else {
            (1.0, self.survey.base_pose(2.0 * end + turn - t))
        };
        let lift = Vector3::z() * (altitude - SURVEY_ALTITUDE) * done;
        let about = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI * done);
        Isometry3::from_parts(Translation3::from(on_track.translation.vector + lift), about * on_track.rotation)
    }

    /// The region of the seabed the flight sees: (x min, x max, y min, y max), metres; a
    /// higher return pass widens the track's by 2.5 m along x and 1 m across per metre higher.
    pub fn extent(&self) -> (f64, f64, f64, f64) {
        let (x0, x1, y0, y1) = self.survey.extent(self.pass_duration);
        let higher = self.return_altitude.map_or(0.0, |a| (a - SURVEY_ALTITUDE).max(0.0));
        (x0 - 2.5 * higher, x1 + 2.5 * higher, y0 - higher, y1 + higher)
    }
}

/// Position on the lawnmower track and heading at arc length `s`.
fn lawnmower_track(leg: f64, spacing: f64, s: f64) -> (Vector2<f64>, f64) {
    use std::f64::consts::PI;
    if s < 0.0 {
        return (Vector2::new(s, 0.0), 0.0);
    }
    let radius = spacing / 2.0;
    let turn = PI * radius;
    let lap = leg + turn;
    let k = (s / lap).floor();
    let u = s - k * lap;
    let y0 = k * spacing;
    let forward = (k as i64) % 2 == 0;
    if u < leg {
        let x = if forward { u } else { leg - u };
        (Vector2::new(x, y0), if forward { 0.0 } else { PI })
    } else {
        // a half circle to the next leg: left at the far end, right at the near end
        let a = (u - leg) / radius;
        let center = Vector2::new(if forward { leg } else { 0.0 }, y0 + radius);
        if forward {
            (center + Vector2::new(a.sin(), -a.cos()) * radius, a)
        } else {
            (center + Vector2::new(-a.sin(), -a.cos()) * radius, PI - a)
        }
    }
}

/// Dead-reckoning odometry: the DVL's body velocity, scaled by `1 + dvl_scale_error` and with
/// white noise, integrated under the compass heading, which is off by a constant bias, a
/// heading-dependent (hard-iron) error `hard_iron_deg · sin(ψ + hard_iron_phase)` and a random
/// walk. Roll and pitch come from the attitude sensor unbiased, depth from pressure noise-free.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DeadReckoning {
    /// Relative scale error of the DVL velocity. Default 0.02.
    pub dvl_scale_error: f64,
    /// White noise of each DVL velocity component, m/s. Default 0.005.
    pub dvl_noise: f64,
    /// Constant compass bias, degrees. Default 1.5.
    pub compass_bias_deg: f64,
    /// Amplitude of the heading-dependent compass error, degrees. Default 3.
    pub hard_iron_deg: f64,
    /// Phase of the heading-dependent error, radians. Default 0.7.
    pub hard_iron_phase: f64,
    /// Heading random walk, degrees per √s. Default 0.15.
    pub heading_walk_deg: f64,
}

impl Default for DeadReckoning {
    fn default() -> Self {
        DeadReckoning {
            dvl_scale_error: 0.02,
            dvl_noise: 0.005,
            compass_bias_deg: 1.5,
            hard_iron_deg: 3.0,
            hard_iron_phase: 0.7,
            heading_walk_deg: 0.15,
        }
    }
}

impl DeadReckoning {
    /// Errs on a scale error above 50 %, angles above 45°, or noise above 1 m/s.
    pub fn validate(&self) -> anyhow::Result<()> {
        let finite = [
            self.dvl_scale_error,
            self.dvl_noise,
            self.compass_bias_deg,
            self.hard_iron_deg,
            self.hard_iron_phase,
            self.heading_walk_deg,
        ]
        .iter()
        .all(|v| v.is_finite());
        anyhow::ensure!(finite, "dead-reckoning parameters must be finite");
        anyhow::ensure!(self.dvl_scale_error.abs() <= 0.5, "DVL scale error {} out of range", self.dvl_scale_error);
        anyhow::ensure!((0.0..=1.0).contains(&self.dvl_noise), "DVL noise {} out of range", self.dvl_noise);
        for (name, v) in [
            ("compass bias", self.compass_bias_deg),
            ("hard-iron error", self.hard_iron_deg),
            ("heading walk", self.heading_walk_deg),
        ] {
            anyhow::ensure!(v.abs() <= 45.0, "{name} {v}° out of range [-45, 45]");
        }
        Ok(())
    }
}

/// The odometry a synthetic dive's `/odom` carries.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum OdometryModel {
    /// White noise around the exact pose: `SynthConfig::odom_noise` (position, yaw). The default.
    #[default]
    White,
    /// Dead reckoning that drifts.
    DeadReckoning(DeadReckoning),
}

/// The roll and pitch standard deviation `/odom`'s covariance reports, degrees: what an
/// attitude sensor (AHRS) claims.
pub const ATTITUDE_SIGMA_DEG: f64 = 0.2;
/// The depth standard deviation dead reckoning reports, m: a pressure sensor's.
pub const PRESSURE_DEPTH_SIGMA_M: f64 = 0.01;

/// One odometry sample: the reported pose of base_link in odom and the standard deviations
/// that the message's covariance reports.
#[derive(Debug, Clone, Copy)]
pub struct OdometrySample {
    /// The reported pose.
    pub pose: Isometry3<f64>,
    /// Horizontal (x, y) position standard deviation, m.
    pub position_sigma: f64,
    /// Depth (z) standard deviation, m.
    pub depth_sigma: f64,
    /// Roll and pitch standard deviation, rad.
    pub tilt_sigma: f64,
    /// Yaw standard deviation, rad.
    pub yaw_sigma: f64,
}

impl OdometrySample {
    /// The covariance `/odom` reports, in `PoseWithCovariance` layout (diagonal).
    pub fn covariance(&self) -> [f64; 36] {
        let sigmas = [
            self.position_sigma,
            self.position_sigma,
            self.depth_sigma,
            self.tilt_sigma,
            self.tilt_sigma,
            self.yaw_sigma,
        ];
        let mut c = [0.0; 36];
        for (axis, s) in sigmas.iter().enumerate() {
            c[axis * 7] = s * s;
        }
        c
    }
}

/// Produces the odometry of a dive sample by sample, at a fixed rate.
pub struct OdometrySource {
    model: OdometryModel,
    white: (f64, f64),
    flight: Flight,
    rng: Rng,
    rate: f64,
    /// Dead reckoning: integrated position, heading walk, distance travelled, samples so far.
    position: Vector2<f64>,
    walk: f64,
    travelled: f64,
    samples: u64,
}

impl OdometrySource {
    /// A source of odometry at `rate` Hz whose first sample is at dive time `t0` (dead reckoning
    /// starts there at the exact pose). `white` is the (position, yaw) noise of the white model.
    pub fn new(model: OdometryModel, white: (f64, f64), flight: Flight, rng: Rng, rate: f64, t0: f64) -> Self {
        let start = flight.base_pose(t0).translation.vector;
        OdometrySource {
            model,
            white,
            flight,
            rng,
            rate,
            position: Vector2::new(start.x, start.y),
            walk: 0.0,
            travelled: 0.0,
            samples: 0,
        }
    }

    /// The sample at dive time `t`; samples must be asked for in order, one per `1 / rate`.
    pub fn next(&mut self, t: f64) -> OdometrySample {
        let truth = self.flight.base_pose(t);
        let sample = match self.model {
            OdometryModel::White => {
                let (pos_noise, yaw_noise) = self.white;
                let rng = &mut self.rng;
                let shift = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * pos_noise;
                let pose = Isometry3::from_parts(
                    Translation3::from(truth.translation.vector + shift),
                    UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_noise * rng.normal()) * truth.rotation,
                );
                let tilt_sigma = ATTITUDE_SIGMA_DEG.to_radians();
                OdometrySample {
                    pose,
                    position_sigma: pos_noise,
                    depth_sigma: pos_noise,
                    tilt_sigma,
                    yaw_sigma: yaw_noise,
                }
            }
            OdometryModel::DeadReckoning(dr) => self.dead_reckon(&dr, t, &truth),
        };
        self.samples += 1;
        sample
    }

    fn dead_reckon(&mut self, dr: &DeadReckoning, t: f64, truth: &Isometry3<f64>) -> OdometrySample {
        let dt = 1.0 / self.rate;
        let (roll, pitch, yaw) = truth.rotation.euler_angles();
        if self.samples > 0 {
            // the DVL's body velocity over the last interval, mid-point rule
            let before = self.flight.base_pose(t - dt);
            let mid = self.flight.base_pose(t - dt / 2.0);
            let world = truth.translation.vector - before.translation.vector;
            let body = mid.rotation.inverse() * (world / dt);
            let rng = &mut self.rng;
            let noise = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * dr.dvl_noise;
            let measured = body * (1.0 + dr.dvl_scale_error) + noise;
            self.walk += dr.heading_walk_deg.to_radians() * dt.sqrt() * self.rng.normal();
            let (r, p, y) = mid.rotation.euler_angles();
            let heading = self.heading(dr, y);
            let rotation = UnitQuaternion::from_euler_angles(r, p, heading);
            let step = rotation * measured * dt;
            self.position += Vector2::new(step.x, step.y);
            self.travelled += world.norm();
        }
        let heading = if self.samples > 0 { self.heading(dr, yaw) } else { yaw };
        let pose = Isometry3::from_parts(
            Translation3::new(self.position.x, self.position.y, truth.translation.z),
            UnitQuaternion::from_euler_angles(roll, pitch, heading),
        );
        let compass = (dr.compass_bias_deg.powi(2) + dr.hard_iron_deg.powi(2)).sqrt().to_radians();
        let yaw_sigma = (compass.powi(2) + dr.heading_walk_deg.to_radians().powi(2) * t.max(0.0)).sqrt();
        let position_sigma = 0.01 + (dr.dvl_scale_error.abs() + yaw_sigma) * self.travelled;
        let (depth_sigma, tilt_sigma) = (PRESSURE_DEPTH_SIGMA_M, ATTITUDE_SIGMA_DEG.to_radians());
        OdometrySample { pose, position_sigma, depth_sigma, tilt_sigma, yaw_sigma }
    }

    fn heading(&self, dr: &DeadReckoning, yaw: f64) -> f64 {
        yaw + dr.compass_bias_deg.to_radians()
            + dr.hard_iron_deg.to_radians() * (yaw + dr.hard_iron_phase).sin()
            + self.walk
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_lawnmower_track_is_continuous_and_turns_back() {
        let survey = Survey::lawnmower();
        let Survey::Lawnmower { leg_length, spacing } = survey else { unreachable!() };
        let mut prev = survey.base_pose(-1.0);
        let dt = 0.05;
        let mut t = -1.0 + dt;
        while t < 3.0 * survey.default_duration() {
            let pose = survey.base_pose(t);
            let step = (pose.translation.vector - prev.translation.vector).norm();
            assert!(step < 2.0 * SURVEY_SPEED * dt, "jump of {step} m at t = {t}");
            assert!(pose.rotation.angle_to(&prev.rotation) < 0.1, "turn too sharp at t = {t}");
            prev = pose;
            t += dt;
        }
        // the second leg flies back along the first, one spacing beside it
        let lap = leg_length + std::f64::consts::PI * spacing / 2.0;
        let on_second = survey.base_pose((lap + leg_length / 2.0) / SURVEY_SPEED);
        let forward = on_second.rotation * Vector3::x();
        assert!(forward.x < -0.9, "the return leg heads along −x: {forward}");
        assert!((on_second.translation.y - spacing).abs() < 0.15, "{}", on_second.translation.y);
    }

    #[test]
    fn a_return_pass_turns_climbs_and_retraces_the_track_backwards() {
        for survey in [Survey::Leg, Survey::lawnmower()] {
            let pass = survey.default_duration();
            let flight = Flight { survey, pass_duration: pass, return_altitude: Some(4.0) };
            assert_eq!(flight.turn_duration(), 10.0, "2 m at 0.2 m/s");
            assert_eq!(flight.duration(), 2.0 * pass + 10.0);
            // continuous: no faster than the track (speed, sway, heave) or the climb, no
            // faster a turn than the lawnmower's or the half turn's
            let dt = 0.01;
            let mut prev = flight.base_pose(-0.5);
            let mut t = -0.5 + dt;
            while t < flight.duration() + 0.5 {
                let pose = flight.base_pose(t);
                let moved = (pose.translation.vector - prev.translation.vector).norm() / dt;
                let turned = (prev.rotation.inverse() * pose.rotation).angle() / dt;
                assert!(moved < 0.45, "{survey:?} at {t} s: {moved} m/s");
                assert!(turned < 0.6, "{survey:?} at {t} s: {turned} rad/s");
                prev = pose;
                t += dt;
            }
            // the way back: the same track, 2 m higher, heading the other way
            for u in [0.0, 0.3, 0.5, 0.9] {
                let there = survey.base_pose(pass * u);
                let back = flight.base_pose(2.0 * pass + 10.0 - pass * u);
                let offset = back.translation.vector - there.translation.vector;
                assert!((offset - Vector3::new(0.0, 0.0, 2.0)).norm() < 1e-9, "{survey:?}: {offset}");
                let forward = |p: &Isometry3<f64>| p.rotation * Vector3::x();
                assert!(forward(&there).dot(&forward(&back)) < -0.9, "{survey:?} flies back facing back");
            }
            assert!(flight.base_pose(pass / 2.0) == survey.base_pose(pass / 2.0), "the first pass is the track");
            let (once, twice) = (survey.extent(pass), flight.extent());
            assert!(twice.0 < once.0 && twice.1 > once.1 && twice.2 < once.2 && twice.3 > once.3);
            assert!(Flight { return_altitude: Some(f64::NAN), ..flight }.validate().is_err());
            assert!(Flight { return_altitude: Some(0.1), ..flight }.validate().is_err());
            assert!(flight.validate().is_ok());
        }
    }

    #[test]
    fn dead_reckoning_reports_a_covariance_that_covers_its_drift() {
        let survey = Survey::lawnmower();
        let rate = 20.0;
        let model = OdometryModel::DeadReckoning(DeadReckoning::default());
        let flight = Flight::once(survey, survey.default_duration());
        let mut source = OdometrySource::new(model, (0.005, 0.002), flight, Rng::new(1, 2), rate, 0.0);
        let tilt = ATTITUDE_SIGMA_DEG.to_radians().powi(2);
        let mut last_sigma = 0.0;
        for i in 0..(survey.default_duration() * rate) as usize {
            let t = i as f64 / rate;
            let sample = source.next(t);
            let c = sample.covariance();
            let truth = survey.base_pose(t).translation.vector;
            let horizontal = (sample.pose.translation.vector - truth).xy().norm();
            assert!(
                horizontal <= 2.0 * sample.position_sigma,
                "{horizontal} m off at t = {t}, σ {}",
                sample.position_sigma
            );
            assert!(sample.position_sigma >= last_sigma, "the reported σ shrank at t = {t}");
            last_sigma = sample.position_sigma;
            assert_eq!((c[0], c[7]), (sample.position_sigma.powi(2), sample.position_sigma.powi(2)));
            assert_eq!((c[14], c[21], c[28]), (PRESSURE_DEPTH_SIGMA_M.powi(2), tilt, tilt));
            assert_eq!(c[35], sample.yaw_sigma.powi(2));
            assert_eq!(c.iter().filter(|v| **v != 0.0).count(), 6, "diagonal only");
        }
        assert!(last_sigma > 0.1, "σ grows to decimetres over the survey: {last_sigma}");
    }

    fn odometry(model: OdometryModel, survey: Survey, duration: f64) -> Vec<(Isometry3<f64>, Isometry3<f64>)> {
        let rate = 50.0;
        let mut source =
            OdometrySource::new(model, (0.005, 0.002), Flight::once(survey, duration), Rng::new(1, 2), rate, 0.0);
        (0..(duration * rate) as usize)
            .map(|i| {
                let t = i as f64 / rate;
                (source.next(t).pose, survey.base_pose(t))
            })
            .collect()
    }

    #[test]
    fn dead_reckoning_drifts_and_its_errors_are_the_model_s() {
        let survey = Survey::lawnmower();
        let duration = survey.default_duration();
        let exact = DeadReckoning {
            dvl_scale_error: 0.0,
            dvl_noise: 0.0,
            compass_bias_deg: 0.0,
            hard_iron_deg: 0.0,
            heading_walk_deg: 0.0,
            ..Default::default()
        };
        // without errors, integrating the velocity retraces the path within millimetres
        let exact_run = odometry(OdometryModel::DeadReckoning(exact), survey, duration);
        let worst =
            exact_run.iter().map(|(o, t)| (o.translation.vector - t.translation.vector).norm()).fold(0.0, f64::max);
        assert!(worst < 0.01, "exact dead reckoning is {worst} m off");
        // the default errors drift by decimetres, growing along the dive; depth stays exact
        let run = odometry(OdometryModel::DeadReckoning(DeadReckoning::default()), survey, duration);
        let err = |i: usize| (run[i].0.translation.vector - run[i].1.translation.vector).norm();
        let end = err(run.len() - 1);
        assert!(end > 0.1 && end < 1.5, "drift at the end {end} m");
        assert!(err(run.len() / 10) < end / 2.0, "drift grows");
        assert!(run.iter().all(|(o, t)| (o.translation.z - t.translation.z).abs() < 1e-12));
        // white-noise odometry stays within its noise
        let white = odometry(OdometryModel::White, survey, duration);
        let worst = white.iter().map(|(o, t)| (o.translation.vector - t.translation.vector).norm()).fold(0.0, f64::max);
        assert!(worst < 0.05, "white odometry {worst} m off");
    }
}
