//! The session on the analytic scene with a small model: what it tells its observer, its
//! schedules, its checkpoints, and what it does with bad input.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use uw_keyframe::select::SelectorConfig;
use uw_water::keyframes::KeyframeWaterSettings;
use uw_water::restore::RestoreOptions;

use uw_nerf::config::{HashGridConfig, TrainConfig};
use uw_nerf::synthetic::{View, views};
use uw_nerf::{BackendChoice, KeyframeImage, NerfConfig};

use super::*;

fn small_config() -> NerfConfig {
    NerfConfig {
        grid: HashGridConfig { levels: 4, log2_table_size: 12, max_resolution: 128.0, ..Default::default() },
        train: TrainConfig { samples_per_step: 2048, min_rays_per_step: 64, ..Default::default() },
        ..Default::default()
    }
}

fn trainer() -> Trainer {
    Trainer::on(small_config(), BackendChoice::Cpu).unwrap()
}

/// What the observer saw, shared with the test.
#[derive(Debug, Clone, PartialEq)]
enum Seen {
    Keyframe { id: u64, tag: String },
    Step { step: u64, steps: u64 },
    Render { tag: String, periodic: bool, width: u32 },
    Restored { tag: String, width: u32 },
    Status { keyframes: usize },
    Checkpoint { step: u64 },
    Problem(&'static str),
}

#[derive(Clone, Default)]
struct Log {
    seen: Arc<Mutex<Vec<Seen>>>,
    /// Fail on the n-th event.
    fail_at: Option<usize>,
    finished: Arc<Mutex<bool>>,
}

impl Log {
    fn seen(&self) -> Vec<Seen> {
        self.seen.lock().unwrap().clone()
    }
}

impl Observer<String> for Log {
    fn observe(&mut self, event: &Event<'_, String>) -> Result<(), ObserverError> {
        let mut seen = self.seen.lock().unwrap();
        if self.fail_at == Some(seen.len()) {
            return Err("the disk is full".into());
        }
        seen.push(match event {
            Event::Keyframe { id, frame, .. } => Seen::Keyframe { id: *id, tag: frame.tag.clone() },
            Event::Step { step, clock, .. } => Seen::Step { step: *step, steps: clock.steps },
            Event::Render { tag, rendered, periodic, .. } => {
                Seen::Render { tag: (*tag).clone(), periodic: *periodic, width: rendered.width }
            }
            Event::Restored { tag, restored } => Seen::Restored { tag: (*tag).clone(), width: restored.width },
            Event::Status(s) => Seen::Status { keyframes: s.keyframes },
            Event::Checkpoint { step, .. } => Seen::Checkpoint { step: *step },
            Event::Problem { kind, .. } => Seen::Problem(kind),
        });
        Ok(())
    }

    fn finish(&mut self) -> Result<(), ObserverError> {
        *self.finished.lock().unwrap() = true;
        Ok(())
    }
}

fn posed(i: usize, v: &View, sharpness: f64) -> PosedImage<String> {
    PosedImage {
        index: i,
        stamp_ns: i as u64 * 200_000_000,
        pose: v.pose,
        pose_variance: None,
        intrinsics: v.intrinsics,
        sharpness,
        image: RgbImage::from_raw(v.intrinsics.width, v.intrinsics.height, v.rgb.clone()).unwrap(),
        tag: format!("frame {i}"),
    }
}

#[test]
fn selection_hands_the_chosen_frames_to_the_trainer_with_their_tags() {
    let all = views(12, 32, 24, 2.4);
    let selection = SelectorConfig { window: 2, min_translation: 0.05, ..Default::default() };
    let config = SessionConfig { selection: Some(selection.clone()), ..Default::default() };
    let log = Log::default();
    let mut session = Session::new(trainer(), config, log.clone()).unwrap();
    let mut plain = uw_keyframe::select::Selector::new(selection).unwrap();
    let mut expected: Vec<usize> = Vec::new();
    let mut closed_at: Vec<usize> = Vec::new();
    let chosen_now = |closed: &[usize], i: usize| closed.last() == Some(&i);
    for (i, v) in all.iter().enumerate() {
        let frame = posed(i, v, 100.0 + (i % 3) as f64);
        let (verdict, chosen) =
            plain.offer(Frame { index: i, stamp_ns: frame.stamp_ns, camera_pose: v.pose, sharpness: frame.sharpness });
        if let Some(s) = chosen {
            expected.push(s.frame.index);
            closed_at.push(i);
        }
        let offered = session.offer(frame).unwrap();
        assert_eq!(offered.verdict, Some(verdict));
        assert_eq!(session.trainer().keyframes().len(), expected.len(), "after frame {i}");
        assert_eq!(offered.keyframe.is_some(), chosen_now(&closed_at, i), "after frame {i}");
    }
    expected.extend(plain.finish().map(|s| s.frame.index));
    session.finish_selection().unwrap();
    let tags: Vec<String> = log
        .seen()
        .into_iter()
        .filter_map(|s| match s {
            Seen::Keyframe { tag, .. } => Some(tag),
            _ => None,
        })
        .collect();
    assert_eq!(tags, expected.iter().map(|i| format!("frame {i}")).collect::<Vec<_>>());
    assert_eq!(session.trainer().keyframes().len(), expected.len());
    for _ in 0..3 {
        session.step().unwrap();
    }
    let clock = session.clock();
    assert_eq!(clock.steps, 3);
    assert!(clock.samples > 0 && clock.seconds > 0.0 && clock.samples_per_second() > 0.0);
    assert_eq!(log.seen().last(), Some(&Seen::Step { step: 3, steps: 3 }));
}

#[test]
fn a_live_session_renders_restores_reports_and_checkpoints_on_schedule() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("model").join("checkpoint.uwnerf");
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    let config = SessionConfig {
        checkpoint: Some(path.clone()),
        checkpoint_every: Some(Duration::from_millis(1)),
        render_every: Some(Duration::from_millis(1)),
        render_scale: 0.5,
        restored: Some(RestoredOutput {
            options: RestoreOptions { depth_scale: 0.5, ..Default::default() },
            fitted_water: None,
        }),
        status_every: Some(Duration::from_millis(1)),
        ..Default::default()
    };
    let log = Log::default();
    let mut session = Session::new(trainer(), config.clone(), log.clone()).unwrap();
    // nothing to train or render yet: a request is a problem, a tick does nothing but report
    session.render_request(&Isometry3::identity(), 1.0, &"request 0".to_string()).unwrap();
    assert_eq!(log.seen(), vec![Seen::Problem("render request before the first keyframe")]);
    std::thread::sleep(Duration::from_millis(2));
    assert!(!session.tick(Instant::now()).unwrap().trained);
    assert!(!path.exists(), "a checkpoint without a keyframe");

    let all = views(4, 32, 24, 1.0);
    for (i, v) in all.iter().enumerate() {
        session.add_keyframe(posed(i, v, 1.0), 0.0).unwrap();
    }
    let mut trained = 0;
    for _ in 0..4 {
        std::thread::sleep(Duration::from_millis(2));
        trained += session.tick(Instant::now()).unwrap().trained as usize;
    }
    assert_eq!(trained, 4);
    session.render_request(&all[1].pose, 1.0, &"request 1".to_string()).unwrap();
    let seen = log.seen();
    let has = |s: &Seen| seen.contains(s);
    assert!(has(&Seen::Render { tag: "frame 3".into(), periodic: true, width: 16 }), "{seen:?}");
    assert!(has(&Seen::Restored { tag: "frame 3".into(), width: 32 }), "{seen:?}");
    assert!(has(&Seen::Render { tag: "request 1".into(), periodic: false, width: 32 }), "{seen:?}");
    assert!(has(&Seen::Status { keyframes: 4 }), "{seen:?}");
    assert!(seen.iter().any(|s| matches!(s, Seen::Checkpoint { .. })), "{seen:?}");
    assert!(!seen.iter().any(|s| matches!(s, Seen::Problem(k) if *k != "render request before the first keyframe")));
    let (trainer, log) = session.finish().unwrap();
    assert!(*log.finished.lock().unwrap());
    let saved = Trainer::load_on(&path, BackendChoice::Cpu).unwrap();
    assert_eq!((saved.step_count(), saved.keyframes().len()), (trainer.step_count(), 4));

    // resumed: the newest keyframe's view is rendered and restored before any new keyframe
    let log = Log::default();
    let mut session = Session::new(saved, config, log.clone()).unwrap();
    session.adopt_newest_keyframe("resumed".into());
    std::thread::sleep(Duration::from_millis(2));
    assert!(session.tick(Instant::now()).unwrap().trained);
    let seen = log.seen();
    assert!(seen.contains(&Seen::Render { tag: "resumed".into(), periodic: true, width: 16 }), "{seen:?}");
    assert!(seen.contains(&Seen::Restored { tag: "resumed".into(), width: 32 }), "{seen:?}");
}

#[test]
fn a_running_session_takes_a_new_configuration_and_refuses_a_bad_one() {
    let log = Log::default();
    let mut session = Session::new(trainer(), SessionConfig::default(), log.clone()).unwrap();
    let all = views(2, 32, 24, 1.0);
    for (i, v) in all.iter().enumerate() {
        session.add_keyframe(posed(i, v, 1.0), 0.0).unwrap();
    }
    assert!(session.tick(Instant::now()).unwrap().trained);
    let renders = |log: &Log| log.seen().iter().filter(|s| matches!(s, Seen::Render { periodic: true, .. })).count();
    assert_eq!(renders(&log), 0, "no periodic renders configured");
    let steps = session.trainer().step_count();

    // renders switched on at a quarter of the resolution: the next tick renders
    let live = SessionConfig { render_every: Some(Duration::from_millis(1)), render_scale: 0.25, ..Default::default() };
    session.reconfigure(live.clone()).unwrap();
    std::thread::sleep(Duration::from_millis(2));
    assert!(session.tick(Instant::now()).unwrap().trained);
    assert!(log.seen().contains(&Seen::Render { tag: "frame 1".into(), periodic: true, width: 8 }), "{:?}", log.seen());
    assert!(session.trainer().step_count() > steps, "the model trains on");
    assert_eq!(session.trainer().keyframes().len(), 2);

    // a bad one is refused and changes nothing
    let e = session.reconfigure(SessionConfig { render_scale: 2.0, ..live.clone() }).unwrap_err();
    assert!(e.to_string().contains("render scale"), "{e}");
    assert_eq!(session.config(), &live);
}

#[test]
fn bad_configurations_and_failing_observers_stop_the_session_with_a_reason() {
    for (config, words) in [
        (SessionConfig { render_scale: 0.0, ..Default::default() }, "render scale"),
        (SessionConfig { checkpoint_every: Some(Duration::ZERO), ..Default::default() }, "checkpoint interval"),
        (
            SessionConfig { selection: Some(SelectorConfig { window: 0, ..Default::default() }), ..Default::default() },
            "window",
        ),
    ] {
        let e = Session::<(), ()>::new(trainer(), config, ()).err().expect("accepted");
        assert!(e.to_string().contains(words), "{e}");
    }
    let all = views(2, 32, 24, 1.0);
    let log = Log { fail_at: Some(1), ..Default::default() };
    let mut session = Session::new(trainer(), SessionConfig::default(), log).unwrap();
    session.add_keyframe(posed(0, &all[0], 1.0), 0.0).unwrap();
    let e = session.add_keyframe(posed(1, &all[1], 1.0), 0.0).unwrap_err();
    assert!(matches!(e, SessionError::Observer(_)) && e.to_string().contains("disk is full"), "{e}");
    // a keyframe the trainer rejects is an error, and the session holds what it had
    let mut bad = posed(2, &all[1], 1.0);
    bad.intrinsics.fx = f64::NAN;
    let e = session.add_keyframe(bad, 0.0).unwrap_err();
    assert!(matches!(e, SessionError::Nerf(NerfError::BadKeyframe(_))), "{e}");
    assert_eq!(session.trainer().keyframes().len(), 2);
}

#[test]
fn training_hands_the_held_out_evaluation_the_model_on_its_schedule_and_stops_when_asked() {
    use crate::evaluation::{EvalPoses, HeldFrame, HeldOut};
    let all = views(10, 32, 24, 2.4);
    let held: Vec<HeldFrame> = all
        .iter()
        .enumerate()
        .filter(|(i, _)| i % 3 == 1)
        .map(|(index, v)| HeldFrame {
            index,
            stamp_ns: 0,
            pose: v.pose,
            intrinsics: v.intrinsics,
            image: RgbImage::from_raw(v.intrinsics.width, v.intrinsics.height, v.rgb.clone()).unwrap(),
            raw: None,
        })
        .collect();
    let schedule = vec![Budget::Steps(8), Budget::Steps(3), Budget::Steps(3)];
    let evaluation = HeldOut::new(held, schedule, Some(2), None);
    let log = Log::default();
    let mut session = Session::new(trainer(), SessionConfig::default(), (log.clone(), evaluation)).unwrap();
    // before any keyframe: nothing to train, nothing due
    let trained = session.train_until(|c| c.steps >= 10, None, |_, _| {}).unwrap();
    assert_eq!(trained.steps, 0);
    for (i, v) in all.iter().enumerate().filter(|(i, _)| i % 3 != 1) {
        session.add_keyframe(posed(i, v, 100.0), 0.0).unwrap();
    }
    let mut seen_steps = Vec::new();
    let trained = session.train_until(|c| c.steps >= 10, None, |_, c| seen_steps.push(c.steps)).unwrap();
    assert_eq!((trained.steps, trained.stopped), (10, false));
    assert_eq!(seen_steps, (1..=10).collect::<Vec<u64>>());
    assert!(trained.inspect_seconds > 0.0);
    // the two points at step 3 are scored once, then the one at step 8, each on 2 frames
    let rows = session.observer().1.rows().to_vec();
    assert_eq!(rows.iter().map(|r| (r.step, r.frames)).collect::<Vec<_>>(), vec![(3, 2), (8, 2)]);
    assert!(rows.iter().all(|r| r.csnr_db.is_finite() && r.ssim > -1.0 && r.ssim <= 1.0), "{rows:?}");
    assert!(rows[0].train_seconds < rows[1].train_seconds);
    let evaluating = session.observer().1.seconds();
    assert!(evaluating > 0.0 && evaluating <= trained.inspect_seconds, "{evaluating} {}", trained.inspect_seconds);
    // the final evaluation on every frame, with each render handed over
    let (trainer, (_, evaluation), clock) = session.flushed_parts().unwrap();
    let mut handed = Vec::new();
    let row = evaluation
        .evaluate(trainer, clock, None, EvalPoses::System, |f, r, rgb| {
            handed.push((f.index, rgb.len() == (r.width * r.height * 3) as usize));
            Ok(())
        })
        .unwrap()
        .clone();
    assert_eq!(handed, vec![(1, true), (4, true), (7, true)]);
    assert_eq!((row.step, row.frames), (10, 3));
    // what the caller does with a render fails: the evaluation says why
    let err = evaluation
        .evaluate(trainer, clock, None, EvalPoses::System, |_, _, _| Err("no space left".into()))
        .unwrap_err();
    assert!(err.to_string().contains("no space left"), "{err}");
    // the stop flag ends training before the next step
    let stop = AtomicBool::new(true);
    let trained = session.train_until(|_| false, Some(&stop), |_, _| {}).unwrap();
    assert_eq!((trained.steps, trained.stopped), (0, true));
    assert_eq!(session.clock().steps, 10);
}

#[test]
fn the_water_fitted_to_the_keyframes_is_fed_back_and_held_or_refused_with_the_reason() {
    use crate::water_feedback::WaterFeedback;
    use uw_water::fit::WaterFitOptions;
    // as uw_water's own refit test: a model this young has depth within about 20 %
    let fit = WaterFitOptions { depth_tolerance: 0.3, pair_range_tolerance: 0.1, ..Default::default() };
    let settings = KeyframeWaterSettings { max_keyframes: 8, min_depth_agreement: 0.0, fit, ..Default::default() };
    let mut trainer = trainer();
    for v in views(12, 64, 48, 4.0) {
        trainer.add_keyframe(KeyframeImage::Rgb8(&v.rgb), v.intrinsics, v.pose).unwrap();
    }
    let feedback = WaterFeedback::new(settings, vec![Budget::Steps(40)], true).unwrap();
    let mut session = Session::<String, _>::new(trainer, SessionConfig::default(), feedback).unwrap();
    session.train_until(|c| c.steps >= 40, None, |_, _| {}).unwrap();
    let log = session.observer().log().to_vec();
    assert_eq!(log.len(), 1, "{log:?}");
    let fed = log[0].water.expect("a fit, fed back");
    assert_eq!((log[0].step, log[0].refused.as_deref()), (40, None));
    assert!(session.trainer().medium_held());
    // held while training on
    session.train_until(|c| c.steps >= 43, None, |_, _| {}).unwrap();
    let after = session.trainer().water();
    assert_eq!((after.attenuation, after.backscatter), (fed.attenuation, fed.backscatter));
    // a fit that is not trusted leaves the model's water as it was, and says why
    let strict = KeyframeWaterSettings { min_depth_agreement: 1.0, ..settings };
    let (trainer, _) = session.into_parts();
    let feedback = WaterFeedback::new(strict, vec![Budget::Steps(1)], true).unwrap();
    let mut session = Session::<String, _>::new(trainer, SessionConfig::default(), feedback).unwrap();
    session.train_until(|c| c.steps >= 2, None, |_, _| {}).unwrap();
    let log = session.observer().log();
    assert!(log.len() == 1 && log[0].water.is_none(), "{log:?}");
    assert!(log[0].refused.as_deref().is_some_and(|r| r.contains("depth agrees")), "{log:?}");
}

/// Once a water is fitted to the keyframes, water-free renders take it out of the render
/// through the water (no longer the object field's color), and a checkpoint keeps it beside.
#[test]
fn water_free_renders_go_through_the_fitted_water_which_the_checkpoint_keeps() {
    use uw_water::fit::WaterFitOptions;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("checkpoint.uwnerf");
    // as uw_water's own refit test: a model this young has depth within about 20 %
    let fit = WaterFitOptions { depth_tolerance: 0.3, pair_range_tolerance: 0.1, ..Default::default() };
    let settings = KeyframeWaterSettings { max_keyframes: 8, min_depth_agreement: 0.0, fit, ..Default::default() };
    let config = SessionConfig {
        checkpoint: Some(path.clone()),
        render_view: MediumView::WaterFree,
        restored: Some(RestoredOutput { options: RestoreOptions::default(), fitted_water: Some(settings) }),
        ..Default::default()
    };
    let mut trainer = trainer();
    let all = views(12, 64, 48, 4.0);
    for v in &all {
        trainer.add_keyframe(KeyframeImage::Rgb8(&v.rgb), v.intrinsics, v.pose).unwrap();
    }
    let mut session = Session::<String, _>::new(trainer, config, Log::default()).unwrap();
    session.train_until(|c| c.steps >= 40, None, |_, _| {}).unwrap();
    let intrinsics = all[5].intrinsics;
    session.latest = Some(Latest {
        tag: "frame 5".into(),
        id: None,
        pose: all[5].pose,
        stamp_ns: None,
        intrinsics,
        rgb: all[5].rgb.clone(),
    });
    // no fit yet: the object field's color
    let own = session.trainer_mut().render_scaled(&all[5].pose, &intrinsics, 0.5, MediumView::WaterFree).unwrap();
    let before = session.render(&all[5].pose, 0.5, &"before".to_string(), false).unwrap();
    assert_eq!(before.rgb, own.rgb);
    // the refit started now and finished as if an hour had passed (its share of the time)
    let now = Instant::now();
    let water = session.water.as_mut().unwrap();
    let mut outcome = water.advance(session.model.trainer_mut(), now).unwrap();
    for _ in 0..20 {
        if matches!(outcome, WaterWork::Fitted | WaterWork::Failed(_)) {
            break;
        }
        outcome = water.advance(session.model.trainer_mut(), now + Duration::from_secs(3600)).unwrap();
    }
    assert_eq!(outcome, WaterWork::Fitted, "the refit succeeds on these keyframes");
    let after = session.render(&all[5].pose, 0.5, &"after".to_string(), false).unwrap();
    assert_eq!((after.width, after.height), (own.width, own.height));
    assert_eq!(after.depth, own.depth, "the same surface");
    assert_ne!(after.rgb, own.rgb, "through the fitted water, not the object field's color");
    assert!(session.save_checkpoint().unwrap());
    let kept = uw_water::saved::SavedWater::load(&uw_water::saved::beside(&path)).unwrap().expect("water.json");
    assert_eq!(kept.medium, session.water.as_ref().unwrap().fit().unwrap().medium);
}

#[test]
fn a_survey_leaving_its_first_tile_is_cut_into_tiles_and_views_render_from_theirs() {
    use crate::submaps::TileId;
    use crate::submaps::tests::{tiling, views_at};
    let dir = tempfile::tempdir().unwrap();
    let tiles_dir = dir.path().join("tiles");
    let config = SessionConfig {
        checkpoint: Some(dir.path().join("model.uwnerf")),
        submaps: Some(SubmapSettings { tiling: tiling(1), dir: tiles_dir.clone(), backend: BackendChoice::Cpu }),
        ..Default::default()
    };
    let log = Log::default();
    let mut session = Session::new(trainer(), config, log.clone()).unwrap();
    // a short dive within one tile: one trainer, as without submaps
    let home = views_at(3, 5.0, 5.0);
    for (i, v) in home.iter().enumerate() {
        session.add_keyframe(posed(i, v, 1.0), 0.0).unwrap();
    }
    for _ in 0..4 {
        session.step().unwrap();
    }
    assert!(session.model().tiles().is_none() && !tiles_dir.exists());
    let before = session.trainer_mut().render(&home[1].pose, &home[1].intrinsics).unwrap();

    // the vehicle moves on: the model becomes the first tile, frozen beyond the budget of one
    let away = views_at(2, 35.0, 5.0);
    for (i, v) in away.iter().enumerate() {
        session.add_keyframe(posed(10 + i, v, 1.0), 0.0).unwrap();
    }
    let (first, second) = (TileId { x: 0, y: 0 }, TileId { x: 3, y: 0 });
    let tiles = session.model().tiles().expect("cut into tiles");
    assert_eq!((tiles.tiles(), tiles.current()), (vec![first, second], second));
    assert!(!tiles.is_active(first) && tiles_dir.join(first.file_name()).is_file());
    assert!(tiles_dir.join("keyframes").join("kf_0.json").is_file());
    assert_eq!(session.trainer().keyframes().iter().map(|k| k.id).collect::<Vec<_>>(), [3, 4]);
    session.step().unwrap();

    // a view of the first tile renders from it, as it was trained
    session.render_request(&home[1].pose, 1.0, &"look back".to_string()).unwrap();
    let (model, _, _) = session.flushed_parts().unwrap();
    let view = model.view_trainer(&home[1].pose).unwrap();
    assert_eq!(view.tile, Some(first));
    assert_eq!(view.trainer.render(&home[1].pose, &home[1].intrinsics).unwrap().rgb, before.rgb);
    assert!(log.seen().iter().any(|s| matches!(s, Seen::Render { tag, .. } if tag == "look back")));
    assert!(!log.seen().iter().any(|s| matches!(s, Seen::Problem(_))), "{:?}", log.seen());
    // a request off the map is refused, and the session goes on
    let off = Isometry3::translation(1e12, 0.0, 0.0) * home[1].pose;
    session.render_request(&off, 1.0, &"off the map".to_string()).unwrap();
    assert!(log.seen().iter().any(|s| matches!(s, Seen::Problem("render failed"))), "{:?}", log.seen());

    // the checkpoint writes every tile that changed, and the current one to the checkpoint file
    assert!(session.save_checkpoint().unwrap());
    let saved = Trainer::load(&dir.path().join("model.uwnerf")).unwrap();
    assert_eq!(saved.keyframes().len(), 2);
    assert_eq!(Trainer::load(&tiles_dir.join(second.file_name())).unwrap().keyframes().len(), 2);
    assert_eq!(Trainer::load(&tiles_dir.join(first.file_name())).unwrap().keyframes().len(), 3);

    // once the stream is over, the tiles take turns: the current one, then the next (round)
    let start = session.clock().steps;
    session.train_until(|c| c.steps >= start + 2 * TILE_TURN_STEPS, None, |_, _| {}).unwrap();
    assert_eq!(session.model().tiles().unwrap().current(), second, "back to the second tile's turn");
    assert_eq!(session.trainer().step_count(), 1 + TILE_TURN_STEPS);
    let frozen = Trainer::load(&tiles_dir.join(first.file_name())).unwrap();
    assert_eq!(frozen.step_count(), 4 + TILE_TURN_STEPS, "the first tile had its turn, and was frozen after it");
}

#[test]
fn a_tile_folder_that_cannot_be_made_leaves_one_trainer_and_says_so() {
    use crate::submaps::tests::{tiling, views_at};
    let dir = tempfile::tempdir().unwrap();
    let blocked = dir.path().join("tiles");
    std::fs::write(&blocked, b"a file where the folder must go").unwrap();
    let settings = SubmapSettings { tiling: tiling(2), dir: blocked, backend: BackendChoice::Cpu };
    let config = SessionConfig { submaps: Some(settings), ..Default::default() };
    let log = Log::default();
    let mut session = Session::new(trainer(), config, log.clone()).unwrap();
    let all: Vec<View> =
        views_at(2, 5.0, 5.0).into_iter().chain(views_at(2, 35.0, 5.0)).chain(views_at(1, 65.0, 5.0)).collect();
    for (i, v) in all.iter().enumerate() {
        session.add_keyframe(posed(i, v, 1.0), 0.0).unwrap();
    }
    assert!(session.model().tiles().is_none());
    assert_eq!(session.trainer().keyframes().len(), 5);
    let refused = log.seen().iter().filter(|s| matches!(s, Seen::Problem(k) if k.contains("submaps refused"))).count();
    assert_eq!(refused, 1, "said once: {:?}", log.seen());
    session.step().unwrap();
}
