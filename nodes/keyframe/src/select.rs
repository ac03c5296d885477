//! Keyframe scoring and selection.
//!
//! Every frame offered goes through these gates, in order, and the first that fails is the
//! reason it is rejected:
//! 1. **cap**: `max_keyframes` set and reached → no more keyframes (the policy is to stop; the
//!    caller reports it once);
//! 2. **blur**: sharpness below `blur_ratio` times the median sharpness of the last `history`
//!    frames (its neighbours, which see about the same seabed; the first frame has none) →
//!    rejected as blurred. A blurred frame is one much less sharp than its neighbours, so a
//!    stretch of weaker texture is not called blurred;
//! 3. **motion**: less than `min_translation` metres and less than `min_rotation` radians from
//!    the last keyframe → too close (the first frame always passes);
//! 4. **rate**: less than 1/`max_rate_hz` seconds after the last keyframe → rate limited.
//!
//! Frames that pass are candidates; after `window` candidates the best-scoring one becomes the
//! keyframe (and [`Selector::finish`] decides a partial window at the end of a stream).
//!
//! **Coverage bound.** Once the camera has gone `max_gap_m` metres along its path, or
//! `max_gap_s` seconds, since the last keyframe, the next rejected frame closes the gap: an
//! open window is decided as it is, or else the sharpest blurred frame since the last keyframe
//! that passed the motion and rate gates becomes the keyframe
//! ([`Selected::blurred`]). So no stretch of the path longer than about `max_gap_m` (plus one
//! frame's step) goes without a keyframe, however blurred its frames, while a camera that
//! hovers in place gets none.
//!
//! The
//! score is the normalized importance (docs/conventions.md)
//! `I = w1·S/S_ref + w2·min(d/d_ref, 1) + (1 − w1 − w2)·min(θ/θ_ref, 1)`, with S the sharpness,
//! S_ref the median sharpness of the history, d and θ the displacement and viewing-axis angle
//! from the last keyframe, d_ref = 2·min_translation and θ_ref = 2·min_rotation. The angle is
//! θ = arccos(1 − ½·Σ(R_i3 − R'_i3)²) between the third columns (viewing axes) of the
//! camera-to-world rotations.

use std::collections::VecDeque;

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

/// Selection parameters (the same names in keyframe_node's params and `uwrecon --config`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SelectorConfig {
    /// Minimum camera displacement from the last keyframe, metres, > 0. Default 0.05 (0.25
    /// left gaps in the NeRF's coverage; 0.05 with `window` 1 scores better than 0.1 with 3:
    /// docs/nerf.md, "Why the defaults").
    pub min_translation: f64,
    /// Minimum viewing-axis rotation from the last keyframe, radians, > 0. Default 0.087 (≈ 5°).
    pub min_rotation: f64,
    /// Weight of sharpness in the score, [0, 1]. Default 0.5.
    pub w1: f64,
    /// Weight of displacement in the score, [0, 1], w1 + w2 ≤ 1. Default 0.3.
    pub w2: f64,
    /// A frame less sharp than this fraction of its neighbours' median sharpness is blurred,
    /// (0, 1]. Default 0.65 (on synthetic dives motion blur of 4 px or more leaves at most 0.57
    /// of the neighbours' median, sharp frames at least 0.80: docs/nerf.md).
    pub blur_ratio: f64,
    /// Recent frames (the neighbours) the blur reference and S_ref come from, 5–1000. Default 10.
    pub history: usize,
    /// Longest stretch of the camera's path without a keyframe before a blurred frame is taken,
    /// metres, > 0. Default 0.5.
    pub max_gap_m: f64,
    /// Longest time without a keyframe, while the camera moves, before a blurred frame is taken,
    /// seconds, > 0. Default 2.
    pub max_gap_s: f64,
    /// Candidates compared before one is chosen, 1–100. Default 1: every frame that passes the
    /// gates (blur, motion, rate) is a keyframe (docs/nerf.md, "Why the defaults").
    pub window: usize,
    /// Most keyframes per second, > 0. Default 5.
    pub max_rate_hz: f64,
    /// Most keyframes in all (then selection stops); 0 = no limit. Default 0: selection goes on
    /// for the whole dive, and the NeRF keeps its own budget (`train.max_keyframes`, evicting
    /// the most redundant keyframe).
    pub max_keyframes: usize,
}

impl Default for SelectorConfig {
    fn default() -> Self {
        SelectorConfig {
            min_translation: 0.05,
            min_rotation: 0.087,
            w1: 0.5,
            w2: 0.3,
            blur_ratio: 0.65,
            history: 10,
            max_gap_m: 0.5,
            max_gap_s: 2.0,
            window: 1,
            max_rate_hz: 5.0,
            max_keyframes: 0,
        }
    }
}

/// A parameter out of range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("keyframe parameter {name} = {value} is out of range: {allowed}")]
pub struct SelectorConfigError {
    /// Parameter name.
    pub name: &'static str,
    /// Its value.
    pub value: String,
    /// Allowed range.
    pub allowed: &'static str,
}

impl SelectorConfig {
    /// Checks every parameter.
    pub fn validate(&self) -> Result<(), SelectorConfigError> {
        let bad = |name, value: &dyn std::fmt::Display, allowed| {
            Err(SelectorConfigError { name, value: value.to_string(), allowed })
        };
        let pos = |v: f64| v.is_finite() && v > 0.0;
        if !pos(self.min_translation) {
            return bad("min_translation", &self.min_translation, "> 0");
        }
        if !pos(self.min_rotation) {
            return bad("min_rotation", &self.min_rotation, "> 0");
        }
        if !(0.0..=1.0).contains(&self.w1) {
            return bad("w1", &self.w1, "[0, 1]");
        }
        if !(0.0..=1.0).contains(&self.w2) || self.w1 + self.w2 > 1.0 {
            return bad("w2", &self.w2, "[0, 1] with w1 + w2 <= 1");
        }
        if !(self.blur_ratio > 0.0 && self.blur_ratio <= 1.0) {
            return bad("blur_ratio", &self.blur_ratio, "(0, 1]");
        }
        if !pos(self.max_gap_m) {
            return bad("max_gap_m", &self.max_gap_m, "> 0");
        }
        if !pos(self.max_gap_s) {
            return bad("max_gap_s", &self.max_gap_s, "> 0");
        }
        if !(5..=1000).contains(&self.history) {
            return bad("history", &self.history, "5..=1000");
        }
        if !(1..=100).contains(&self.window) {
            return bad("window", &self.window, "1..=100");
        }
        if !pos(self.max_rate_hz) {
            return bad("max_rate_hz", &self.max_rate_hz, "> 0");
        }
        Ok(())
    }
}

/// A frame offered for selection.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Its number in the stream.
    pub index: usize,
    /// Stamp in ns.
    pub stamp_ns: u64,
    /// Camera-to-world pose (optical axes) in odom.
    pub camera_pose: Isometry3<f64>,
    /// Sharpness ([`crate::sharpness::sharpness`]: the Laplacian variance over the squared mean
    /// luminance).
    pub sharpness: f64,
}

/// What happened to an offered frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Verdict {
    /// Kept as a candidate of the current window.
    Candidate,
    /// The keyframe cap is reached.
    CapReached,
    /// Sharper frames are around: blurred.
    Blurred,
    /// Too close to the last keyframe.
    TooClose,
    /// Too soon after the last keyframe.
    RateLimited,
}

/// A chosen keyframe.
#[derive(Debug, Clone, PartialEq)]
pub struct Selected {
    /// The frame.
    pub frame: Frame,
    /// Its score.
    pub score: f64,
    /// Its running keyframe number (0 for the first).
    pub keyframe_index: u32,
    /// Taken although blurred, the sharpest frame of a stretch longer than the coverage bound.
    pub blurred: bool,
}

/// Viewing-axis angle between two camera-to-world poses (the corrected formula of docs/conventions.md).
pub fn viewing_angle(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
    let za = a.rotation * nalgebra::Vector3::z();
    let zb = b.rotation * nalgebra::Vector3::z();
    (1.0 - 0.5 * (za - zb).norm_squared()).clamp(-1.0, 1.0).acos()
}

/// The selector with its state.
#[derive(Debug, Clone)]
pub struct Selector {
    config: SelectorConfig,
    history: VecDeque<f64>,
    sorted: Vec<f64>,
    last: Option<Frame>,
    window: Vec<Pending>,
    /// The sharpest blurred frame since the last keyframe that passed the motion gate.
    fallback: Option<Pending>,
    /// Path length of the camera over every frame offered, metres.
    odometer: f64,
    last_position: Option<nalgebra::Vector3<f64>>,
    /// Odometer and stamp the coverage gap counts from: the last keyframe's, or the first frame's.
    gap_start: Option<(f64, u64)>,
    count: u32,
}

/// A frame that may still become a keyframe, with its score and odometer reading.
#[derive(Debug, Clone)]
struct Pending {
    frame: Frame,
    score: f64,
    odometer: f64,
}

impl Selector {
    /// A selector with a validated configuration.
    pub fn new(config: SelectorConfig) -> Result<Self, SelectorConfigError> {
        config.validate()?;
        Ok(Selector {
            history: VecDeque::with_capacity(config.history),
            sorted: Vec::with_capacity(config.history),
            config,
            last: None,
            window: Vec::new(),
            fallback: None,
            odometer: 0.0,
            last_position: None,
            gap_start: None,
            count: 0,
        })
    }

    /// Keyframes chosen so far.
    pub fn count(&self) -> u32 {
        self.count
    }

    /// The configuration in use.
    pub fn config(&self) -> &SelectorConfig {
        &self.config
    }

    /// Switches to another validated configuration while selecting: the keyframes chosen, the
    /// last one and the open window stay; the sharpness history keeps its newest `history` values.
    pub fn reconfigure(&mut self, config: SelectorConfig) -> Result<(), SelectorConfigError> {
        config.validate()?;
        while self.history.len() > config.history {
            self.history.pop_front();
        }
        self.config = config;
        Ok(())
    }

    fn median(&mut self) -> Option<f64> {
        self.sorted.clear();
        self.sorted.extend(self.history.iter().copied());
        self.sorted.sort_by(|a, b| a.total_cmp(b));
        self.sorted.get(self.sorted.len() / 2).copied()
    }

    /// Whether the selector still holds the frame numbered `index` (a candidate of the open
    /// window, or the fallback of a blurred stretch): its payload must be kept.
    pub fn holds(&self, index: usize) -> bool {
        self.window.iter().chain(&self.fallback).any(|p| p.frame.index == index)
    }

    /// Offers a frame; returns its verdict and, when a window closes or a gap is closed, the
    /// keyframe chosen (which may be an earlier frame).
    pub fn offer(&mut self, frame: Frame) -> (Verdict, Option<Selected>) {
        let sharpness = if frame.sharpness.is_finite() { frame.sharpness.max(0.0) } else { 0.0 };
        let position = frame.camera_pose.translation.vector;
        let step = self.last_position.map_or(0.0, |p| (position - p).norm());
        if step.is_finite() {
            self.odometer += step;
        }
        self.last_position = Some(position);
        self.gap_start.get_or_insert((self.odometer, frame.stamp_ns));
        let neighbours = self.median();
        if self.history.len() == self.config.history {
            self.history.pop_front();
        }
        self.history.push_back(sharpness);
        let cap = self.config.max_keyframes;
        if cap > 0 && self.count as usize + usize::from(!self.window.is_empty()) >= cap {
            return (Verdict::CapReached, None);
        }
        let (d, theta) = match &self.last {
            Some(l) => (
                (frame.camera_pose.translation.vector - l.camera_pose.translation.vector).norm(),
                viewing_angle(&frame.camera_pose, &l.camera_pose),
            ),
            None => (f64::INFINITY, f64::INFINITY),
        };
        let moved = !(d < self.config.min_translation && theta < self.config.min_rotation);
        // a frame from before the last keyframe means the clock started over (a looped bag):
        // the rate limit counts from the new clock's first keyframe
        let stamp_ns = frame.stamp_ns;
        let rate_limited = self.last.as_ref().is_some_and(|l| {
            stamp_ns >= l.stamp_ns && ((stamp_ns - l.stamp_ns) as f64) < 1e9 / self.config.max_rate_hz
        });
        if neighbours.is_some_and(|n| sharpness < self.config.blur_ratio * n) {
            if moved && !rate_limited && self.fallback.as_ref().is_none_or(|f| sharpness > f.frame.sharpness) {
                let score = self.score(sharpness, d, theta);
                self.fallback = Some(Pending { frame, score, odometer: self.odometer });
            }
            return (Verdict::Blurred, self.close_gap(stamp_ns));
        }
        if !moved {
            return (Verdict::TooClose, self.close_gap(stamp_ns));
        }
        if rate_limited {
            return (Verdict::RateLimited, self.close_gap(stamp_ns));
        }
        let score = self.score(sharpness, d, theta);
        self.window.push(Pending { frame, score, odometer: self.odometer });
        if self.window.len() >= self.config.window {
            return (Verdict::Candidate, self.decide());
        }
        (Verdict::Candidate, None)
    }

    /// The normalized importance of a frame (the module doc's `I`).
    fn score(&mut self, sharpness: f64, d: f64, theta: f64) -> f64 {
        let s_ref = self.median().unwrap_or(sharpness).max(1e-9);
        let (w1, w2) = (self.config.w1, self.config.w2);
        let norm = |v: f64, r: f64| if v.is_finite() { (v / r).min(1.0) } else { 1.0 };
        w1 * sharpness / s_ref
            + w2 * norm(d, 2.0 * self.config.min_translation)
            + (1.0 - w1 - w2) * norm(theta, 2.0 * self.config.min_rotation)
    }

    /// Past the coverage bound: the open window is decided, or else the fallback taken.
    fn close_gap(&mut self, stamp_ns: u64) -> Option<Selected> {
        let (odometer, since) = self.gap_start?;
        let far = self.odometer - odometer >= self.config.max_gap_m;
        let long = stamp_ns >= since && (stamp_ns - since) as f64 >= self.config.max_gap_s * 1e9;
        if !(far || long) {
            return None;
        }
        if !self.window.is_empty() {
            return self.decide();
        }
        self.take_fallback()
    }

    /// The sharpest blurred frame since the last keyframe becomes the keyframe.
    fn take_fallback(&mut self) -> Option<Selected> {
        let fallback = self.fallback.take()?;
        Some(self.choose(fallback, true))
    }

    fn decide(&mut self) -> Option<Selected> {
        let best = self.window.drain(..).max_by(|a, b| a.score.total_cmp(&b.score))?;
        Some(self.choose(best, false))
    }

    fn choose(&mut self, chosen: Pending, blurred: bool) -> Selected {
        let selected =
            Selected { frame: chosen.frame.clone(), score: chosen.score, keyframe_index: self.count, blurred };
        self.count += 1;
        self.gap_start = Some((chosen.odometer, chosen.frame.stamp_ns));
        self.last = Some(chosen.frame);
        self.fallback = None;
        selected
    }

    /// Chooses among the candidates of an unfinished window (end of a stream), or else takes
    /// the sharpest blurred frame since the last keyframe, if one moved far enough from it.
    pub fn finish(&mut self) -> Option<Selected> {
        self.decide().or_else(|| self.take_fallback())
    }
}

/// A [`Selector`] that holds each candidate's payload (its image, say) until its window closes,
/// and hands back the chosen keyframe's: the one place callers keep candidates.
#[derive(Debug, Clone)]
pub struct CandidateGate<T> {
    selector: Selector,
    held: Vec<(usize, T)>,
}

impl<T> CandidateGate<T> {
    /// A gate over a selector with a validated configuration.
    pub fn new(config: SelectorConfig) -> Result<Self, SelectorConfigError> {
        Ok(CandidateGate { selector: Selector::new(config)?, held: Vec::new() })
    }

    /// Keyframes chosen so far.
    pub fn count(&self) -> u32 {
        self.selector.count()
    }

    /// Switches the selector to another configuration ([`Selector::reconfigure`]).
    pub fn reconfigure(&mut self, config: SelectorConfig) -> Result<(), SelectorConfigError> {
        self.selector.reconfigure(config)
    }

    /// Offers a frame with its payload, made only when the selector holds the frame (a
    /// candidate, or the sharpest blurred frame of a stretch); returns
    /// the verdict and, when a window closes, the keyframe chosen with its payload. Payloads of
    /// the candidates not chosen are dropped.
    pub fn offer(&mut self, frame: Frame, payload: impl FnOnce() -> T) -> (Verdict, Option<(Selected, T)>) {
        let index = frame.index;
        let (verdict, chosen) = self.selector.offer(frame);
        if self.selector.holds(index) || chosen.as_ref().is_some_and(|c| c.frame.index == index) {
            self.held.push((index, payload()));
        }
        let chosen = chosen.and_then(|sel| self.take(sel));
        self.held.retain(|(i, _)| self.selector.holds(*i));
        (verdict, chosen)
    }

    /// Chooses among the candidates of an unfinished window (end of a stream).
    pub fn finish(&mut self) -> Option<(Selected, T)> {
        let sel = self.selector.finish()?;
        self.take(sel)
    }

    fn take(&mut self, sel: Selected) -> Option<(Selected, T)> {
        let at = self.held.iter().position(|(i, _)| *i == sel.frame.index);
        at.map(|at| (sel, self.held.swap_remove(at).1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn frame(i: usize, x: f64, sharp: f64) -> Frame {
        Frame {
            index: i,
            stamp_ns: i as u64 * 100_000_000,
            camera_pose: Isometry3::from_parts(Translation3::new(x, 0.0, 2.0), UnitQuaternion::identity()),
            sharpness: sharp,
        }
    }

    #[test]
    fn angle_formula() {
        let a = Isometry3::identity();
        let b = Isometry3::from_parts(Translation3::identity(), UnitQuaternion::from_euler_angles(0.3, 0.0, 0.0));
        assert!((viewing_angle(&a, &b) - 0.3).abs() < 1e-9);
        let yaw = Isometry3::from_parts(Translation3::identity(), UnitQuaternion::from_euler_angles(0.0, 0.0, 0.5));
        assert!(viewing_angle(&a, &yaw) < 1e-9, "rolling about the viewing axis does not change it");
    }

    #[test]
    fn gates_and_window() {
        let cfg = SelectorConfig { window: 2, max_rate_hz: 100.0, min_translation: 0.25, ..Default::default() };
        let mut s = Selector::new(cfg).unwrap();
        let mut chosen = Vec::new();
        let mut verdicts = Vec::new();
        for i in 0..40 {
            // moving 0.1 m per frame; every 7th frame blurred
            let sharp = if i % 7 == 3 { 1.0 } else { 100.0 + i as f64 };
            let (v, k) = s.offer(frame(i, i as f64 * 0.1, sharp));
            verdicts.push(v);
            chosen.extend(k);
        }
        chosen.extend(s.finish());
        assert!(verdicts.contains(&Verdict::Blurred) && verdicts.contains(&Verdict::TooClose));
        assert!(chosen.iter().all(|k| k.frame.sharpness > 50.0), "a blurred frame was chosen");
        for w in chosen.windows(2) {
            let d = (w[1].frame.camera_pose.translation.vector - w[0].frame.camera_pose.translation.vector).norm();
            assert!(d >= 0.25 - 1e-9, "keyframes {} and {} are {d} m apart", w[0].frame.index, w[1].frame.index);
        }
        assert!(chosen.len() >= 8, "{} keyframes over 3.9 m", chosen.len());
        assert_eq!(
            chosen.iter().map(|k| k.keyframe_index).collect::<Vec<_>>(),
            (0..chosen.len() as u32).collect::<Vec<_>>()
        );
    }

    #[test]
    fn blur_is_relative_to_the_neighbours() {
        // the texture fades from 2000 to 200 over the dive; every 7th frame is motion-blurred
        // to a sixth of its neighbours' sharpness
        let cfg = SelectorConfig { window: 1, max_rate_hz: 1000.0, min_translation: 0.01, ..Default::default() };
        let mut s = Selector::new(cfg).unwrap();
        for i in 0..200 {
            let texture = 2000.0 - 9.0 * i as f64;
            let blurred = i % 7 == 3;
            let (v, _) = s.offer(frame(i, i as f64 * 0.02, if blurred { texture / 6.0 } else { texture }));
            assert_eq!(v == Verdict::Blurred, blurred, "frame {i}: {v:?}");
        }
    }

    /// Keyframes of `n` frames 0.1 s and `step` metres apart, frames `blurred` a tenth as sharp;
    /// with each, the frame whose offer gave it.
    fn select_over(
        cfg: SelectorConfig,
        n: usize,
        step: f64,
        blurred: impl Fn(usize) -> bool,
    ) -> Vec<(Selected, usize)> {
        let mut gate = CandidateGate::new(cfg).unwrap();
        let mut chosen = Vec::new();
        for i in 0..n {
            if let (_, Some((sel, payload))) =
                gate.offer(frame(i, i as f64 * step, varied_sharpness(i, blurred(i))), || i)
            {
                assert_eq!(payload, sel.frame.index, "the payload of another frame");
                chosen.push((sel, i));
            }
            assert!(gate.held.len() <= 4, "{} payloads held", gate.held.len());
        }
        chosen.extend(gate.finish().map(|(sel, _)| (sel, n)));
        chosen
    }

    /// Sharp frames at 200, blurred ones at 10–20, varying, so the sharpest of a stretch is one.
    fn varied_sharpness(i: usize, blurred: bool) -> f64 {
        if blurred { 10.0 + (i * 37 % 11) as f64 } else { 200.0 }
    }

    #[test]
    fn a_blurred_stretch_still_gets_its_sharpest_frames() {
        // frames 0.05 m apart, two per keyframe, 40..76 all blurred (a long history keeps them
        // blurred: most of their neighbours are sharp)
        let cfg = SelectorConfig { history: 200, max_rate_hz: 100.0, min_translation: 0.1, ..Default::default() };
        let blurred = |i: usize| (40..76).contains(&i);
        let chosen = select_over(cfg.clone(), 110, 0.05, blurred);
        let x = |k: &Selected| k.frame.camera_pose.translation.x;
        for w in chosen.windows(2) {
            let (a, b) = (&w[0].0, &w[1].0);
            assert!(x(b) - x(a) <= cfg.max_gap_m + 0.05 + 1e-9, "a gap from {} to {}", x(a), x(b));
        }
        let forced = chosen.iter().filter(|k| k.0.blurred).count();
        assert!(forced >= 3, "{forced} blurred keyframes over 1.8 m of blurred frames");
        assert!(chosen.iter().all(|k| k.0.blurred == blurred(k.0.frame.index)), "{chosen:?}");
        // each is the sharpest blurred frame offered since the keyframe before it came out that
        // is far enough from that keyframe
        for w in chosen.windows(2).filter(|w| w[1].0.blurred) {
            let ((before, given_at), (k, closed_at)) = (&w[0], &w[1]);
            let sharpest = (given_at + 1..=*closed_at)
                .filter(|&i| blurred(i) && (i - before.frame.index) as f64 * 0.05 >= cfg.min_translation - 1e-9)
                .map(|i| varied_sharpness(i, true))
                .fold(0.0, f64::max);
            assert_eq!(k.frame.sharpness, sharpest, "keyframe {} after {}", k.frame.index, before.frame.index);
        }
        // with the bound wider than the stretch, none is forced
        let wide = SelectorConfig { max_gap_m: 5.0, max_gap_s: 60.0, ..cfg.clone() };
        assert!(select_over(wide, 110, 0.05, blurred).iter().all(|k| !k.0.blurred));
        // the time bound alone: a keyframe at least every second while the camera moves
        let timed = SelectorConfig { max_gap_m: 50.0, max_gap_s: 1.0, ..cfg.clone() };
        let chosen = select_over(timed, 110, 0.05, blurred);
        assert!(chosen.iter().filter(|k| k.0.blurred).count() >= 1);
        for w in chosen.windows(2) {
            let dt = (w[1].0.frame.stamp_ns - w[0].0.frame.stamp_ns) as f64 * 1e-9;
            assert!(dt <= 1.1 + 1e-9, "{dt} s between keyframes {} and {}", w[0].0.frame.index, w[1].0.frame.index);
        }
        // a camera hovering in place over blurred frames gets no keyframe from them
        let hover = select_over(cfg, 80, 0.0, |i| i > 0);
        assert_eq!(hover.len(), 1, "{hover:?}");
    }

    #[test]
    fn reconfiguring_keeps_the_keyframes_chosen_and_applies_the_new_spacing() {
        let cfg = SelectorConfig { window: 1, max_rate_hz: 1000.0, min_translation: 0.25, ..Default::default() };
        let mut s = Selector::new(cfg.clone()).unwrap();
        let mut chosen = Vec::new();
        for i in 0..20 {
            chosen.extend(s.offer(frame(i, i as f64 * 0.1, 100.0)).1);
        }
        let before = s.count();
        assert!(before >= 5, "{before}");
        let wider = SelectorConfig { min_translation: 1.0, history: 5, ..cfg.clone() };
        s.reconfigure(wider).unwrap();
        assert_eq!((s.count(), s.history.len(), s.config().min_translation), (before, 5, 1.0));
        for i in 20..40 {
            chosen.extend(s.offer(frame(i, i as f64 * 0.1, 100.0)).1);
        }
        let after: Vec<&Selected> = chosen.iter().filter(|k| k.frame.index >= 20).collect();
        assert!(!after.is_empty());
        // the first one after the change is 1 m from the last one before it
        let last_before = chosen.iter().rfind(|k| k.frame.index < 20).unwrap();
        for w in std::iter::once(last_before).chain(after.iter().copied()).collect::<Vec<_>>().windows(2) {
            let d = (w[1].frame.camera_pose.translation.vector - w[0].frame.camera_pose.translation.vector).norm();
            assert!(d >= 1.0 - 1e-9, "{d}");
        }
        let bad = SelectorConfig { w1: 2.0, ..cfg };
        assert!(s.reconfigure(bad).is_err());
        assert_eq!(s.config().min_translation, 1.0, "a refused configuration changes nothing");
    }

    #[test]
    fn caps_and_bad_values() {
        let mut s =
            Selector::new(SelectorConfig { window: 1, max_keyframes: 2, max_rate_hz: 1000.0, ..Default::default() })
                .unwrap();
        let mut n = 0;
        for i in 0..20 {
            let (v, k) = s.offer(frame(i, i as f64, 10.0));
            n += k.is_some() as usize;
            if i > 3 {
                assert_eq!(v, Verdict::CapReached);
            }
        }
        assert_eq!(n, 2);
        // no cap by default: 2000 keyframes and on
        let mut s = Selector::new(SelectorConfig { window: 1, max_rate_hz: 1000.0, ..Default::default() }).unwrap();
        let n = (0..2000).filter(|&i| s.offer(frame(i, i as f64, 10.0)).1.is_some()).count();
        assert_eq!((n, s.count()), (2000, 2000));
        let mut s = Selector::new(SelectorConfig { window: 1, max_rate_hz: 1.0, ..Default::default() }).unwrap();
        assert!(s.offer(frame(0, 0.0, 10.0)).1.is_some());
        assert_eq!(s.offer(frame(1, 5.0, 10.0)).0, Verdict::RateLimited);
        assert!(s.offer(frame(1, 5.0, f64::NAN)).1.is_none());
        // the clock starts over (a looped bag): not rate-limited against the old clock
        assert!(s.offer(frame(30, 9.0, 10.0)).1.is_some());
        assert!(s.offer(frame(2, 15.0, 10.0)).1.is_some(), "a frame after the clock went back");
        assert_eq!(s.offer(frame(3, 20.0, 10.0)).0, Verdict::RateLimited);
        for (cfg, name) in [
            (SelectorConfig { w1: 0.8, w2: 0.5, ..Default::default() }, "w2"),
            (SelectorConfig { window: 0, ..Default::default() }, "window"),
            (SelectorConfig { min_translation: f64::NAN, ..Default::default() }, "min_translation"),
        ] {
            assert!(Selector::new(cfg).unwrap_err().to_string().contains(name));
        }
    }
    #[test]
    fn gate_hands_back_the_chosen_payload() {
        let cfg = SelectorConfig { window: 3, max_rate_hz: 100.0, min_translation: 0.05, ..Default::default() };
        let mut gate = CandidateGate::new(cfg.clone()).unwrap();
        let mut plain = Selector::new(cfg).unwrap();
        let mut chosen = Vec::new();
        for i in 0..20 {
            let f = frame(i, i as f64 * 0.1, 100.0 + (i % 4) as f64);
            let (v, k) = gate.offer(f.clone(), || format!("image {i}"));
            let (pv, pk) = plain.offer(f);
            assert_eq!(v, pv);
            assert_eq!(k.as_ref().map(|k| &k.0), pk.as_ref());
            if let Some((sel, payload)) = k {
                assert_eq!(payload, format!("image {}", sel.frame.index), "the payload of another frame");
                chosen.push(sel.frame.index);
            }
            assert!(gate.held.len() < 3, "payloads of closed windows are dropped");
        }
        let last = gate.finish();
        assert_eq!(last.as_ref().map(|k| &k.0), plain.finish().as_ref());
        assert!(chosen.len() >= 3, "{} keyframes", chosen.len());
        assert!(last.is_none_or(|(s, p)| p == format!("image {}", s.frame.index)));
    }
}
