//! The trainer end to end on the analytic scene: it learns, renders, survives bad input and
//! restores itself from a checkpoint.

use uw_nerf::backend::{AdamStep, LossWeights, NerfBackend, RayBatch};
use uw_nerf::cpu::CpuBackend;
use uw_nerf::occupancy::OccupancyGrid;
use uw_nerf::synthetic::{small_config, trained_on, views};
use uw_nerf::{KeyframeImage, NerfError, Trainer};

fn csnr(truth: &[u8], pred: &[u8]) -> f64 {
    let n = truth.len() as f64;
    let mean = truth.iter().map(|&v| v as f64).sum::<f64>() / n;
    let var = truth.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
    let mse = truth.iter().zip(pred).map(|(&a, &b)| (a as f64 - b as f64).powi(2)).sum::<f64>() / n;
    10.0 * (var / mse).log10()
}

#[test]
fn learns_the_scene_and_renders_a_held_out_view() {
    let all = views(9, 48, 36, 1.6);
    let mut t = Trainer::new(small_config()).unwrap();
    for (i, v) in all.iter().enumerate() {
        if i != 4 {
            t.add_keyframe(KeyframeImage::Rgb8(&v.rgb), v.intrinsics, v.pose).unwrap();
        }
    }
    let first = t.step().unwrap();
    let mut last = first;
    for _ in 0..150 {
        last = t.step().unwrap();
    }
    assert!(last.loss < 0.5 * first.loss, "loss {} → {}", first.loss, last.loss);
    assert!(t.occupancy().occupied_count() < t.occupancy().cell_count(), "the grid learnt no empty space");
    let held = &all[4];
    let r = t.render(&held.pose, &held.intrinsics).unwrap();
    assert_eq!((r.width, r.height, r.rgb.len()), (48, 36, 48 * 36));
    let score = csnr(&held.rgb, &r.to_rgb8());
    assert!(score > 3.0, "held-out cSNR {score:.2} dB");
    // depth along the optical axis: finite, within the marching range (the untrained water in
    // front of the seabed is still a thin fog here, so its expected depth is not the seabed's)
    let far = t.config().march.far_m as f32;
    assert!(r.depth.iter().all(|d| d.is_finite() && *d > 0.0 && *d <= far + 1e-3));
    let p = t.render_preview(&held.pose, &held.intrinsics, 0.5).unwrap();
    assert_eq!((p.width, p.height), (24, 18));
}

#[test]
fn each_keyframe_gets_its_own_exposure_and_renders_use_the_mean() {
    let all = views(8, 48, 36, 1.6);
    // keyframes alternately 25 % darker and brighter than the scene
    let gains = [0.75f32, 1.25];
    let mut t = Trainer::new(small_config()).unwrap();
    for (i, v) in all.iter().enumerate() {
        let g = gains[i % 2];
        let px: Vec<u8> = v.rgb.iter().map(|&p| (p as f32 * g).round().min(255.0) as u8).collect();
        t.add_keyframe(KeyframeImage::Rgb8(&px), v.intrinsics, v.pose).unwrap();
    }
    for _ in 0..150 {
        t.step().unwrap();
    }
    let e = t.exposures();
    assert_eq!(e.len(), 8);
    let log_mean: f32 = e.iter().flat_map(|g| g.iter()).map(|g| g.ln()).sum::<f32>() / 24.0;
    assert!(log_mean.abs() < 1e-3, "the gains' geometric mean drifted: ln {log_mean}");
    for (i, g) in e.iter().enumerate() {
        let mean = g.iter().sum::<f32>() / 3.0;
        // the truth relative to the keyframes' geometric mean: 0.866 and 1.443
        if i % 2 == 0 {
            assert!(mean < 0.95, "keyframe {i} (darkened) got gain {g:?}");
        } else {
            assert!(mean > 1.05, "keyframe {i} (brightened) got gain {g:?}");
        }
    }
}

/// Issue 10's clear-water case: on a scene without water the medium's coefficients stay finite
/// and small (they do not blow up), its renders finite, and the red attenuation is far below
/// what the same scene through water gives. (They stay near their initial 0.1 per metre
/// rather than going to 0: 0.07–0.14 after 600 steps; see docs/nerf.md.)
#[test]
fn clear_water_keeps_the_medium_small_and_finite() {
    let fitted = |beta: &[f64; 3]| {
        // the medium at 10x the learning rate (the default is 3x) so that 150 steps suffice
        let mut config = small_config();
        config.train.medium_learning_rate_factor = 10.0;
        let mut t = Trainer::new(config).unwrap();
        for v in uw_nerf::synthetic::views_through(8, 48, 36, 1.6, beta, &uw_nerf::synthetic::WATER.1) {
            t.add_keyframe(KeyframeImage::Rgb8(&v.rgb), v.intrinsics, v.pose).unwrap();
        }
        for _ in 0..150 {
            t.step().unwrap();
        }
        let w = t.water();
        let all: Vec<f64> = w.attenuation.iter().chain(&w.backscatter).copied().collect();
        assert!(all.iter().all(|c| c.is_finite() && *c >= 0.0), "{w:?}");
        let intrinsics = t.keyframes()[0].intrinsics;
        let rendered = t.render(&uw_nerf::synthetic::pose(3, 8, 1.6), &intrinsics).unwrap();
        assert!(rendered.rgb.iter().flatten().all(|c| c.is_finite()));
        w
    };
    let clear = fitted(&[0.0; 3]);
    let wet = fitted(&uw_nerf::synthetic::WATER.0);
    let initial = uw_nerf::model::INITIAL_MEDIUM_COEFFICIENT;
    for c in 0..3 {
        assert!(clear.attenuation[c] < 2.5 * initial && clear.backscatter[c] < 2.5 * initial, "clear water: {clear:?}");
    }
    assert!(wet.attenuation[0] > 2.0 * clear.attenuation[0], "through water {wet:?}, clear {clear:?}");
}

#[test]
fn bad_input_gets_clear_errors() {
    let v = &views(1, 16, 12, 0.0)[0];
    let mut t = Trainer::new(small_config()).unwrap();
    assert!(matches!(t.step(), Err(NerfError::NoKeyframes)));
    assert!(matches!(t.render(&v.pose, &v.intrinsics), Err(NerfError::NoKeyframes)));
    // wrong size, NaN pixels, NaN pose, bad intrinsics
    assert!(matches!(
        t.add_keyframe(KeyframeImage::Rgb8(&v.rgb[1..]), v.intrinsics, v.pose),
        Err(NerfError::BadKeyframe(_))
    ));
    let mut f: Vec<f32> = v.rgb.iter().map(|&b| b as f32 / 255.0).collect();
    f[7] = f32::NAN;
    assert!(matches!(t.add_keyframe(KeyframeImage::RgbF32(&f), v.intrinsics, v.pose), Err(NerfError::BadKeyframe(_))));
    let mut pose = v.pose;
    pose.translation.x = f64::NAN;
    assert!(matches!(t.add_keyframe(KeyframeImage::Rgb8(&v.rgb), v.intrinsics, pose), Err(NerfError::BadKeyframe(_))));
    let mut intr = v.intrinsics;
    intr.fx = 0.0;
    assert!(matches!(t.add_keyframe(KeyframeImage::Rgb8(&v.rgb), intr, v.pose), Err(NerfError::BadKeyframe(_))));
    assert!(t.keyframes().is_empty());
    // one keyframe, then the same pose again: trains and renders
    t.add_keyframe(KeyframeImage::Rgb8(&v.rgb), v.intrinsics, v.pose).unwrap();
    t.step().unwrap();
    t.add_keyframe(KeyframeImage::Rgb8(&v.rgb), v.intrinsics, v.pose).unwrap();
    for _ in 0..3 {
        assert!(!t.step().unwrap().skipped);
    }
    intr = v.intrinsics;
    intr.width = 0;
    assert!(matches!(t.render(&v.pose, &intr), Err(NerfError::BadRequest(_))));
    assert!(matches!(t.render_preview(&v.pose, &v.intrinsics, 0.0), Err(NerfError::BadRequest(_))));
    assert!(t.render(&v.pose, &v.intrinsics).unwrap().rgb.iter().flatten().all(|c| c.is_finite()));
}

#[test]
fn a_nan_loss_is_skipped_without_poisoning_the_optimizer() {
    let cfg = small_config();
    let model = cfg.model().unwrap();
    let mut backend = CpuBackend::new(model, 0);
    let mut grid = OccupancyGrid::new(cfg.occupancy.clone(), cfg.march.min_step_m);
    let v = &views(1, 16, 12, 0.0)[0];
    let cam = uw_nerf::camera::Camera::from_pose(&v.pose, &v.pose.translation.vector);
    grid.cover_frustum(&cam, &v.intrinsics, 0.05, 20.0);
    let mut rays = RayBatch::default();
    for i in 0..256 {
        rays.origins.push(cam.origin);
        rays.dirs.push(cam.pixel_dir(&v.intrinsics, (i % 16) as f32 + 0.5, (i / 16 % 12) as f32 + 0.5));
        rays.targets.push([0.3, 0.4, if i == 17 { f32::NAN } else { 0.5 }]);
        rays.jitter.push(0.5);
    }
    let adam = AdamStep { lr: 1e-2, beta1: 0.9, beta2: 0.99, epsilon: 1e-15, medium_lr_factor: 10.0 };
    // with the transmittance loss on, so that its gradient is also checked for poison
    let loss = LossWeights { huber_delta: 0.1, transmittance: 1e-3 };
    let before = backend.state().unwrap();
    let s = backend.train_step(&rays, &grid, &cfg.march, &loss, &adam).unwrap();
    assert!(s.skipped && !s.loss.is_finite());
    assert_eq!(backend.state().unwrap(), before, "a skipped step changed the state");
    rays.targets[17][2] = 0.5;
    let s = backend.train_step(&rays, &grid, &cfg.march, &loss, &adam).unwrap();
    assert!(!s.skipped && s.loss.is_finite());
    let after = backend.state().unwrap();
    assert!(after.params.iter().chain(&after.adam_m).chain(&after.adam_v).all(|p| p.is_finite()));
    assert_ne!(after.params, before.params);
}

#[test]
fn the_keyframe_cap_evicts_the_most_redundant() {
    let mut cfg = small_config();
    cfg.train.max_keyframes = 3;
    let mut t = Trainer::new(cfg).unwrap();
    let v = views(3, 16, 12, 2.0);
    let ids: Vec<u64> =
        v.iter().map(|v| t.add_keyframe(KeyframeImage::Rgb8(&v.rgb), v.intrinsics, v.pose).unwrap()).collect();
    // a near-duplicate of the middle view
    let mut dup = v[1].pose;
    dup.translation.x += 0.01;
    t.add_keyframe(KeyframeImage::Rgb8(&v[1].rgb), v[1].intrinsics, dup).unwrap();
    assert_eq!(t.keyframes().len(), 3);
    assert_eq!(t.counters().evicted_keyframes, 1);
    let kept: Vec<u64> = t.keyframes().iter().map(|k| k.id).collect();
    assert!(!kept.contains(&ids[1]) && kept.contains(&ids[0]) && kept.contains(&ids[2]), "{kept:?}");
    // exposure slots: distinct, and the evicted keyframe's is given to the next one
    let slots = |t: &Trainer| t.keyframes().iter().map(|k| k.exposure_slot).collect::<Vec<_>>();
    assert_eq!(slots(&t), vec![0, 2, 3]);
    let mut other = v[2].pose;
    other.translation.y += 1.5;
    t.add_keyframe(KeyframeImage::Rgb8(&v[2].rgb), v[2].intrinsics, other).unwrap();
    let s = slots(&t);
    assert!(s.contains(&1) && s.len() == 3, "{s:?}");
    assert!(s.iter().all(|&x| x < 4) && s.iter().collect::<std::collections::HashSet<_>>().len() == 3, "{s:?}");
}

#[test]
fn checkpoints_restore_everything_and_reject_damage() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("model.uwnerf");
    let all = views(3, 24, 18, 1.0);
    let mut t = trained_on(&all, 20);
    t.save(&path).unwrap();
    let mut back = Trainer::load(&path).unwrap();
    assert_eq!(back.step_count(), t.step_count());
    assert_eq!(back.keyframes().len(), 3);
    assert_eq!(back.keyframes()[2].rgb, t.keyframes()[2].rgb);
    assert_eq!(back.occupancy().occupied_count(), t.occupancy().occupied_count());
    let a = t.render(&all[1].pose, &all[1].intrinsics).unwrap();
    let b = back.render(&all[1].pose, &all[1].intrinsics).unwrap();
    assert_eq!(a.rgb, b.rgb);
    assert_eq!(back.exposures(), t.exposures());
    assert_eq!(
        back.keyframes().iter().map(|k| k.exposure_slot).collect::<Vec<_>>(),
        t.keyframes().iter().map(|k| k.exposure_slot).collect::<Vec<_>>()
    );
    // training goes on from the restored state
    back.step().unwrap();
    assert_eq!(back.step_count(), t.step_count() + 1);

    let bytes = std::fs::read(&path).unwrap();
    let bad = |b: &[u8]| Trainer::from_checkpoint_bytes(b, &path).unwrap_err().to_string();
    assert!(bad(&bytes[..bytes.len() / 2]).contains("checksum"));
    let mut flipped = bytes.clone();
    flipped[bytes.len() / 3] ^= 0x40;
    assert!(bad(&flipped).contains("checksum"));
    assert!(bad(b"not a checkpoint at all, really").contains("magic"));
    let mut version = bytes.clone();
    version[8] = 99;
    assert!(bad(&version).contains("version"));
    assert!(bad(&[]).contains("magic"));
    // a failed save leaves the previous checkpoint whole
    let unwritable = dir.path().join("missing-dir").join("x.uwnerf");
    assert!(t.save(&unwritable).is_err());
    assert!(Trainer::load(&path).is_ok());
}

/// Sets a water, checks the model has it, trains, and returns the medium after training.
fn water_set_and_trained(t: &mut Trainer, hold: bool, steps: usize) -> uw_nerf::WaterEstimate {
    use uw_nerf::composite::Medium;
    let medium = Medium { attenuation: [0.42, 0.11, 0.07], backscatter: [0.3, 0.2, 0.1] };
    t.set_water(&medium, [0.1, 0.35, 0.45], hold).unwrap();
    let w = t.water();
    let close = |a: [f64; 3], b: [f32; 3]| a.iter().zip(b).all(|(x, y)| (x - y as f64).abs() < 1e-5 * (1.0 + x.abs()));
    assert!(close(w.attenuation, medium.attenuation) && close(w.backscatter, medium.backscatter), "{w:?}");
    assert!(close(w.color, [0.1, 0.35, 0.45]), "the veiling light is the same along every direction: {w:?}");
    assert_eq!(t.medium_held(), hold);
    for _ in 0..steps {
        t.step().unwrap();
    }
    t.flush().unwrap();
    t.water()
}

#[test]
fn a_water_set_in_the_model_is_held_while_training_or_learnt_from() {
    let all = views(6, 32, 24, 1.2);
    let mut t = Trainer::new(small_config()).unwrap();
    for v in &all {
        t.add_keyframe(KeyframeImage::Rgb8(&v.rgb), v.intrinsics, v.pose).unwrap();
    }
    for _ in 0..5 {
        t.step().unwrap();
    }
    let held = water_set_and_trained(&mut t, true, 20);
    assert_eq!(held.attenuation.map(|v| (v * 1e5).round()), [42_000.0, 11_000.0, 7_000.0]);
    assert_eq!(held.backscatter.map(|v| (v * 1e5).round()), [30_000.0, 20_000.0, 10_000.0]);
    let learnt = water_set_and_trained(&mut t, false, 20);
    assert!(learnt.attenuation != held.attenuation || learnt.backscatter != held.backscatter, "{learnt:?}");
}

#[test]
fn depth_for_ros_is_infinite_where_nothing_was_hit_and_nan_where_invalid() {
    let r = uw_nerf::Rendered {
        width: 4,
        height: 1,
        rgb: vec![[0.0; 3]; 4],
        depth: vec![1.25, 6.0, f32::NAN, 7.5],
        samples: 0,
    };
    let d = r.depth_rep118(6.0);
    assert_eq!((d[0], d[1], d[3]), (1.25, f32::INFINITY, f32::INFINITY));
    assert!(d[2].is_nan());
}
