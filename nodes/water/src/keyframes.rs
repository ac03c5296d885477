//! A water fitted to the trainer's own keyframes ([`crate::fit`]) and refitted as the
//! model trains, for restoring frames live (nerf_node's `nerf/restored`). The work (one
//! keyframe's depth render at a time, then the fit) comes in small pieces between training
//! steps and takes at most a set share of the wall-clock time.

use std::time::{Duration, Instant};

use nalgebra::Isometry3;

use crate::WaterError;
use crate::fit::{DepthImage, FitView, MAX_VIEWS, WaterFit, WaterFitOptions, fit_water};
use uw_nerf::Intrinsics;
use uw_nerf::Trainer;

use crate::restore::Restore;

/// Longest refit interval, seconds (about 4 months).
pub const MAX_REFIT_INTERVAL_S: f64 = 1e7;

/// How [`KeyframeWater`] keeps its fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeyframeWaterSettings {
    /// Seconds from the start of one refit to the start of the next, in (0, 10⁷].
    pub refit_interval_s: f64,
    /// Most keyframes in a fit (an even sample of those held), 4..=[`MAX_VIEWS`].
    pub max_keyframes: usize,
    /// Resolution of the depth renders, fraction of the keyframes', (0, 1].
    pub depth_scale: f64,
    /// Share of the wall-clock time the refit's work may take, (0, 1].
    pub work_share: f64,
    /// Fewest [`WaterFit::depth_agreement`] a fit needs to be used, [0, 1]: the depth of a
    /// model still learning the scene disagrees between keyframes, and a fit on it can
    /// restore worse than the NeRF's own water.
    pub min_depth_agreement: f32,
    /// The fit's own settings; by default those of [`WaterFitOptions::default`] except that
    /// every keyframe seeds surface points (`seed_every` 1): keyframes are few and far apart,
    /// and more points steady the fit.
    pub fit: WaterFitOptions,
}

impl Default for KeyframeWaterSettings {
    fn default() -> Self {
        KeyframeWaterSettings {
            refit_interval_s: 30.0,
            max_keyframes: 64,
            depth_scale: 0.5,
            work_share: 0.2,
            min_depth_agreement: crate::fit::DEFAULT_MIN_DEPTH_AGREEMENT,
            fit: WaterFitOptions { seed_every: 1, ..WaterFitOptions::default() },
        }
    }
}

impl KeyframeWaterSettings {
    /// Checks every range; the error names the field.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.refit_interval_s > 0.0 && self.refit_interval_s <= MAX_REFIT_INTERVAL_S) {
            return Err(format!("refit interval {} s outside (0, {MAX_REFIT_INTERVAL_S}]", self.refit_interval_s));
        }
        if !(4..=MAX_VIEWS).contains(&self.max_keyframes) {
            return Err(format!("max keyframes {} outside 4..={MAX_VIEWS}", self.max_keyframes));
        }
        if !(self.depth_scale > 0.0 && self.depth_scale <= 1.0) {
            return Err(format!("depth scale {} outside (0, 1]", self.depth_scale));
        }
        if !(self.work_share > 0.0 && self.work_share <= 1.0) {
            return Err(format!("work share {} outside (0, 1]", self.work_share));
        }
        if !(0.0..=1.0).contains(&self.min_depth_agreement) {
            return Err(format!("min depth agreement {} outside [0, 1]", self.min_depth_agreement));
        }
        self.fit.validate()
    }
}

/// What one [`KeyframeWater::advance`] did.
#[derive(Debug, Clone, PartialEq)]
pub enum WaterWork {
    /// Nothing was due.
    Idle,
    /// A keyframe's depth was rendered for the refit under way.
    Rendered,
    /// The refit finished: the new fit is in use.
    Fitted,
    /// The refit failed (e.g. too few surface points seen by several keyframes, as early in
    /// training) or its fit was not trusted ([`WaterFit::trust`]: too little depth agreement);
    /// the earlier fit, if any, stays in use.
    Failed(String),
}

/// A refit under way.
struct Round {
    started: Instant,
    /// Time spent on its work so far.
    busy: Duration,
    intrinsics: Intrinsics,
    /// Keyframe ids whose depth is still to render.
    pending: Vec<u64>,
    /// Rendered depths, by keyframe id.
    depths: Vec<(u64, Isometry3<f64>, DepthImage)>,
}

/// The current fit and the keyframes it was fitted to.
struct Current {
    fit: WaterFit,
    /// Ids of the keyframes in the fit, in the order of `fit.gains`.
    keyframes: Vec<u64>,
}

/// A water fitted to the trainer's keyframes, refitted every
/// [`KeyframeWaterSettings::refit_interval_s`].
pub struct KeyframeWater {
    settings: KeyframeWaterSettings,
    round: Option<Round>,
    last_start: Option<Instant>,
    current: Option<Current>,
    refits: usize,
    failures: usize,
}

impl KeyframeWater {
    /// No fit yet; the first refit starts at the first [`KeyframeWater::advance`] that finds
    /// enough keyframes.
    pub fn new(settings: KeyframeWaterSettings) -> Result<Self, WaterError> {
        settings.validate().map_err(|e| WaterError::Fit(format!("keyframe water settings: {e}")))?;
        Ok(KeyframeWater { settings, round: None, last_start: None, current: None, refits: 0, failures: 0 })
    }

    /// The fit in use, if any.
    pub fn fit(&self) -> Option<&WaterFit> {
        self.current.as_ref().map(|c| &c.fit)
    }

    /// Ids of the keyframes in the fit in use, in the order of its [`WaterFit::gains`].
    pub fn fitted_keyframes(&self) -> &[u64] {
        self.current.as_ref().map_or(&[], |c| &c.keyframes)
    }

    /// Refits finished, and refits failed.
    pub fn refits(&self) -> (usize, usize) {
        (self.refits, self.failures)
    }

    /// Whether a refit is under way.
    pub fn refitting(&self) -> bool {
        self.round.is_some()
    }

    /// Does at most one piece of the refit's work when it is due at `now`: starts a refit
    /// (every `refit_interval_s`, once [`WaterFitOptions::min_views`] keyframes of the latest
    /// keyframe's size are held), renders one keyframe's depth, or fits. Work is due while it
    /// has taken at most `work_share` of the time since its refit started. A keyframe evicted
    /// during a refit is left out of it. Errors are the backend's (a render that failed).
    pub fn advance(&mut self, trainer: &mut Trainer, now: Instant) -> Result<WaterWork, WaterError> {
        let round = match &mut self.round {
            Some(round) => round,
            None => {
                // in range: validated at construction
                let interval = Duration::from_secs_f64(self.settings.refit_interval_s);
                if self.last_start.and_then(|t| t.checked_add(interval)).is_some_and(|next| now < next) {
                    return Ok(WaterWork::Idle);
                }
                let Some(round) = self.start(trainer, now) else { return Ok(WaterWork::Idle) };
                self.last_start = Some(now);
                self.round.insert(round)
            }
        };
        if round.busy.as_secs_f64()
            > self.settings.work_share * now.saturating_duration_since(round.started).as_secs_f64()
        {
            return Ok(WaterWork::Idle);
        }
        let t0 = Instant::now();
        if let Some(id) = round.pending.pop() {
            if let Some(kf) = trainer.keyframes().iter().find(|k| k.id == id) {
                let pose = kf.corrected_pose();
                let result = trainer.surface_depth(&pose, &round.intrinsics, self.settings.depth_scale);
                round.busy += t0.elapsed();
                match result {
                    Ok(depth) => round.depths.push((id, pose, depth)),
                    Err(e) => {
                        self.round = None;
                        return Err(e);
                    }
                }
            }
            return Ok(WaterWork::Rendered);
        }
        let Some(round) = self.round.take() else { return Ok(WaterWork::Idle) };
        Ok(self.finish(trainer, round))
    }

    /// A whole refit now, without sharing the time: [`WaterWork::Idle`] when there are too
    /// few keyframes, else the fit's outcome. A refit in pieces under way is dropped.
    pub fn refit_now(&mut self, trainer: &mut Trainer, now: Instant) -> Result<WaterWork, WaterError> {
        self.round = None;
        let Some(mut round) = self.start(trainer, now) else { return Ok(WaterWork::Idle) };
        self.last_start = Some(now);
        while let Some(id) = round.pending.pop() {
            if let Some(kf) = trainer.keyframes().iter().find(|k| k.id == id) {
                let pose = kf.corrected_pose();
                let depth = trainer.surface_depth(&pose, &round.intrinsics, self.settings.depth_scale)?;
                round.depths.push((id, pose, depth));
            }
        }
        Ok(self.finish(trainer, round))
    }

    /// A refit of an even sample of the keyframes of the latest one's size, when there are
    /// enough of them.
    fn start(&self, trainer: &Trainer, now: Instant) -> Option<Round> {
        let intrinsics = trainer.keyframes().last()?.intrinsics;
        let ids: Vec<u64> = trainer.keyframes().iter().filter(|k| k.intrinsics == intrinsics).map(|k| k.id).collect();
        if ids.len() < self.settings.fit.min_views {
            return None;
        }
        let n = ids.len().min(self.settings.max_keyframes);
        let mut pending: Vec<u64> = (0..n).map(|k| ids[k * ids.len() / n]).collect();
        pending.reverse(); // rendered from the oldest on
        Some(Round { started: now, busy: Duration::ZERO, intrinsics, pending, depths: Vec::with_capacity(n) })
    }

    /// Fits the water to the rendered keyframes still held.
    fn finish(&mut self, trainer: &Trainer, round: Round) -> WaterWork {
        let mut keyframes = Vec::with_capacity(round.depths.len());
        let mut views = Vec::with_capacity(round.depths.len());
        for (id, pose, depth) in &round.depths {
            if let Some(kf) = trainer.keyframes().iter().find(|k| k.id == *id) {
                keyframes.push(*id);
                views.push(FitView { rgb: &kf.rgb, depth, pose: *pose });
            }
        }
        let (medium, color) = trainer.water().as_prior();
        let far = trainer.config().march.far_m as f32;
        let fitted = fit_water(&views, &round.intrinsics, far, Some((&medium, &color)), &self.settings.fit)
            .map_err(|e| e.to_string())
            .and_then(|fit| fit.trust(self.settings.min_depth_agreement).map(|()| fit));
        match fitted {
            Ok(fit) => {
                self.refits += 1;
                self.current = Some(Current { fit, keyframes });
                WaterWork::Fitted
            }
            Err(e) => {
                self.failures += 1;
                WaterWork::Failed(e)
            }
        }
    }

    /// The exposure gain of a frame of the size `intrinsics` gives, seen as `view`: its gain in
    /// the fit when it is the keyframe `keyframe` of the fit, else from the fitted points
    /// ([`WaterFit::gain_of`]); `None` without a fit, or with too few fitted points in view.
    pub fn gain(&self, keyframe: Option<u64>, view: &FitView, intrinsics: &Intrinsics, far: f32) -> Option<f32> {
        let current = self.current.as_ref()?;
        keyframe
            .and_then(|id| current.keyframes.iter().position(|k| *k == id))
            .and_then(|slot| current.fit.gains.get(slot).copied())
            .or_else(|| current.fit.gain_of(view, intrinsics, far, &self.settings.fit))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use uw_nerf::synthetic::views;
    use uw_nerf::{KeyframeImage, NerfConfig};

    fn trainer(n_views: usize, steps: usize) -> Trainer {
        let mut t = Trainer::new(NerfConfig::default()).expect("default config");
        for v in views(n_views, 64, 48, 4.0) {
            t.add_keyframe(KeyframeImage::Rgb8(&v.rgb), v.intrinsics, v.pose).expect("valid view");
        }
        for _ in 0..steps {
            t.step().expect("step");
        }
        t
    }

    #[test]
    fn refits_in_pieces_within_its_share_and_interval() {
        let mut t = trainer(12, 40);
        // a model this young has depth within about 20 %, not the 3 % a real fit asks for
        let fit = WaterFitOptions { depth_tolerance: 0.3, pair_range_tolerance: 0.1, ..Default::default() };
        let settings = KeyframeWaterSettings {
            refit_interval_s: 10.0,
            max_keyframes: 8,
            min_depth_agreement: 0.0,
            fit,
            ..Default::default()
        };
        let mut water = KeyframeWater::new(settings).expect("valid settings");
        let t0 = Instant::now();
        // all the time in the world: one depth per call, then the fit
        let far_later = t0 + Duration::from_secs(3600);
        assert_eq!(water.advance(&mut t, t0).expect("advance"), WaterWork::Rendered);
        assert!(water.refitting());
        // no time has passed since the refit started: its share is spent
        assert_eq!(water.advance(&mut t, t0).expect("advance"), WaterWork::Idle);
        let mut rendered = 1;
        let outcome = loop {
            match water.advance(&mut t, far_later).expect("advance") {
                WaterWork::Rendered => rendered += 1,
                WaterWork::Idle => panic!("idle with the whole hour to work in"),
                done => break done,
            }
        };
        assert_eq!(rendered, 8, "an even sample of max_keyframes");
        assert!(!water.refitting());
        assert_eq!(outcome, WaterWork::Fitted);
        assert_eq!(water.refits(), (1, 0));
        // the fitted keyframes keep their gains; another frame gets one from the fitted points
        let fit = water.fit().expect("a fit").clone();
        let far = t.config().march.far_m as f32;
        let ids = water.fitted_keyframes().to_vec();
        assert_eq!(ids.len(), 8);
        // the synthetic views share one exposure
        assert!(fit.gains.iter().all(|g| (g - 1.0).abs() < 0.05), "gains {:?}", fit.gains);
        for (slot, id) in ids.iter().enumerate() {
            let kf = t.keyframes().iter().find(|k| k.id == *id).expect("held").clone();
            let depth = t.surface_depth(&kf.pose, &kf.intrinsics, 0.5).expect("depth");
            let view = FitView { rgb: &kf.rgb, depth: &depth, pose: kf.pose };
            assert_eq!(water.gain(Some(*id), &view, &kf.intrinsics, far), Some(fit.gains[slot]));
        }
        let between = &views(23, 64, 48, 4.0)[7];
        let depth = t.surface_depth(&between.pose, &between.intrinsics, 0.5).expect("depth");
        let view = FitView { rgb: &between.rgb, depth: &depth, pose: between.pose };
        let gain = water.gain(None, &view, &between.intrinsics, far);
        assert!(gain.is_some_and(|g| (g - 1.0).abs() < 0.05), "gain {gain:?}");
        let other_size = Intrinsics { width: 32, ..between.intrinsics };
        assert_eq!(water.gain(None, &view, &other_size, far), None, "pixels that do not fit the intrinsics");
        // a fit on depth that agrees less than asked is not used
        let strict = KeyframeWaterSettings { min_depth_agreement: 1.0, ..settings };
        let mut untrusting = KeyframeWater::new(strict).expect("valid settings");
        let outcome = loop {
            match untrusting.advance(&mut t, if untrusting.refitting() { far_later } else { t0 }).expect("advance") {
                WaterWork::Rendered | WaterWork::Idle => {}
                done => break done,
            }
        };
        assert!(matches!(&outcome, WaterWork::Failed(e) if e.contains("depth agrees")), "{outcome:?}");
        assert!(untrusting.fit().is_none());
        assert_eq!(untrusting.refits(), (0, 1));
        // the next refit waits for the interval from the last one's start
        assert_eq!(water.advance(&mut t, t0 + Duration::from_secs(9)).expect("advance"), WaterWork::Idle);
        assert_eq!(water.advance(&mut t, t0 + Duration::from_secs(10)).expect("advance"), WaterWork::Rendered);
    }

    #[test]
    fn waits_for_enough_keyframes_and_skips_evicted_ones() {
        let mut t = trainer(3, 0);
        let mut water = KeyframeWater::new(KeyframeWaterSettings::default()).expect("ok");
        let t0 = Instant::now();
        let later = t0 + Duration::from_secs(3600);
        // three keyframes, four views needed
        assert_eq!(water.advance(&mut t, t0).expect("advance"), WaterWork::Idle);
        assert!(!water.refitting());
        let mut config = NerfConfig::default();
        config.train.max_keyframes = 6;
        let mut t = Trainer::new(config).expect("config");
        let all = views(12, 64, 48, 4.0);
        for v in &all[..6] {
            t.add_keyframe(KeyframeImage::Rgb8(&v.rgb), v.intrinsics, v.pose).expect("valid view");
        }
        assert_eq!(water.advance(&mut t, t0).expect("advance"), WaterWork::Rendered);
        // keyframes arrive and push the first ones out at the cap while the refit is under way
        for v in &all[6..] {
            t.add_keyframe(KeyframeImage::Rgb8(&v.rgb), v.intrinsics, v.pose).expect("valid view");
        }
        let mut steps = 0;
        while water.refitting() {
            let _ = water.advance(&mut t, later).expect("advance");
            steps += 1;
            assert!(steps < 100, "the refit does not end");
        }
        // an untrained model's depth sees no surface: the fit fails and says why
        assert_eq!(water.refits(), (0, 1));
        assert!(water.fit().is_none());
    }

    #[test]
    fn bad_settings_get_clear_errors() {
        for (settings, what) in [
            (KeyframeWaterSettings { refit_interval_s: 0.0, ..Default::default() }, "refit interval"),
            (KeyframeWaterSettings { refit_interval_s: f64::NAN, ..Default::default() }, "refit interval"),
            (KeyframeWaterSettings { refit_interval_s: 1e30, ..Default::default() }, "refit interval"),
            (KeyframeWaterSettings { max_keyframes: 3, ..Default::default() }, "max keyframes"),
            (KeyframeWaterSettings { max_keyframes: MAX_VIEWS + 1, ..Default::default() }, "max keyframes"),
            (KeyframeWaterSettings { depth_scale: 0.0, ..Default::default() }, "depth scale"),
            (KeyframeWaterSettings { work_share: 1.5, ..Default::default() }, "work share"),
            (KeyframeWaterSettings { min_depth_agreement: -0.1, ..Default::default() }, "min depth agreement"),
            (
                KeyframeWaterSettings {
                    fit: WaterFitOptions { min_views: 1, ..Default::default() },
                    ..Default::default()
                },
                "min_views",
            ),
        ] {
            let Err(e) = KeyframeWater::new(settings) else {
                panic!("{settings:?} accepted");
            };
            assert!(e.to_string().contains(what), "{e}");
        }
    }
}
