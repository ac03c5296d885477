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
    // a NaN pose is refused; one 10 km away, where nothing was trained, sees only water: an
    // answer (no surface: +Inf for ROS), not a hang
    let mut nan = v.pose;
    nan.rotation = nalgebra::UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(f64::NAN, 0.0, 0.0, 1.0));
    assert!(matches!(t.render(&nan, &v.intrinsics), Err(NerfError::BadRequest(_))));
    let mut away = v.pose;
    away.translation.x += 1e4;
    let far = t.config().march.far_m as f32;
    let r = t.render(&away, &v.intrinsics).unwrap();
    assert_eq!(r.samples, 0);
    assert!(r.depth_rep118(far).iter().all(|d| *d == f32::INFINITY));
    assert!(r.rgb.iter().flatten().all(|c| c.is_finite() && *c >= 0.0));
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
    // with the transmittance and distortion losses on, so that their gradients is also checked for poison
    let loss = LossWeights { huber_delta: 0.1, transmittance: 1e-3, distortion: 1e-3 };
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
    assert_eq!(t.frame_source(), uw_nerf::FrameSource::Unknown);
    t.set_frame_source(uw_nerf::FrameSource::Enhanced);
    t.save(&path).unwrap();
    let mut back = Trainer::load(&path).unwrap();
    assert_eq!(back.frame_source(), uw_nerf::FrameSource::Enhanced, "what the keyframes are is kept");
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
        camera: uw_nerf::Intrinsics { width: 4, height: 1, fx: 2.0, fy: 2.0, cx: 2.0, cy: 0.5 },
        pose: nalgebra::Isometry3::identity(),
    };
    let d = r.depth_rep118(6.0);
    assert_eq!((d[0], d[1], d[3]), (1.25, f32::INFINITY, f32::INFINITY));
    assert!(d[2].is_nan());
}

/// A render's surface points: each pixel that hit a surface, back-projected along its ray to
/// its depth and moved by the render's pose; water (depth near far) and NaN give none.
#[test]
fn a_render_gives_its_surface_as_points_in_the_model_frame() {
    let pose = nalgebra::Isometry3::translation(1.0, 2.0, 3.0);
    let r = uw_nerf::Rendered {
        width: 2,
        height: 2,
        rgb: vec![[1.0, 0.5, 0.0], [0.0; 3], [0.0; 3], [0.2, 0.2, 0.2]],
        depth: vec![2.0, 6.0, f32::NAN, 1.0],
        samples: 0,
        camera: uw_nerf::Intrinsics { width: 2, height: 2, fx: 1.0, fy: 1.0, cx: 1.0, cy: 1.0 },
        pose,
    };
    let points = r.surface_points(6.0);
    assert_eq!(points.len(), 2, "{points:?}");
    // pixel (0, 0): centre (0.5, 0.5), 0.5 px left of and above the principal point
    assert_eq!(points[0], ([1.0 - 1.0, 2.0 - 1.0, 3.0 + 2.0], [255, 128, 0]));
    assert_eq!(points[1], ([1.0 + 0.5, 2.0 + 0.5, 3.0 + 1.0], [51, 51, 51]));
}

/// The CPU backend's ray gradients (pose refinement's input) against finite differences of the
/// loss as the rays' origins move: the loss is evaluated by steps at learning rate 0.
#[test]
fn ray_gradients_match_finite_differences_of_the_loss() {
    let all = views(6, 32, 24, 1.2);
    let mut t = trained_on(&all, 80);
    let march = t.config().march.clone();
    let v = &all[2];
    let cam = uw_nerf::camera::Camera::from_pose(&v.pose, &t.origin().unwrap());
    // a grid with every cell in view occupied: the trained one skips empty cells, and a sample
    // that appears or vanishes as the rays move is a jump that finite differences cannot take
    let mut grid = OccupancyGrid::new(t.config().occupancy.clone(), march.min_step_m);
    grid.cover_frustum(&cam, &v.intrinsics, march.near_m as f32, march.far_m as f32);
    let mut rays = RayBatch { pose_gradients: true, ..Default::default() };
    for i in 0..256usize {
        let (u, w) = ((i * 7) % 32, (i * 5) % 24);
        rays.origins.push(cam.origin);
        rays.dirs.push(cam.pixel_dir(&v.intrinsics, u as f32 + 0.5, w as f32 + 0.5));
        let px = &v.rgb[(w * 32 + u) * 3..(w * 32 + u) * 3 + 3];
        rays.targets.push([px[0], px[1], px[2]].map(|c| c as f32 / 255.0));
        rays.jitter.push(0.37);
    }
    let still = AdamStep { lr: 0.0, beta1: 0.9, beta2: 0.99, epsilon: 1e-15, medium_lr_factor: 0.0 };
    let weights = LossWeights { huber_delta: 0.1, transmittance: 0.0, distortion: 0.0 };
    let backend = t.backend_mut();
    // the loss with every origin shifted by `shift` and every direction turned by `turn`
    // (axis × angle) about the camera centre
    let mut loss_at = |shift: [f32; 3], turn: [f32; 3], rays: &mut RayBatch| {
        let mut moved = rays.clone();
        moved.pose_gradients = false;
        moved.origins.iter_mut().for_each(|o| (0..3).for_each(|d| o[d] += shift[d]));
        let r = nalgebra::Rotation3::from_scaled_axis(nalgebra::Vector3::from(turn));
        for d in &mut moved.dirs {
            let v = r * nalgebra::Vector3::from(*d);
            *d = [v.x, v.y, v.z];
        }
        backend.train_step(&moved, &grid, &march, &weights, &still).unwrap().loss as f64
    };
    // small enough that central differences' O(ε²) error stays below the tolerance (at 1e-3
    // it does not), large enough that the f32 loss's rounding (~1e-9) does not matter
    let eps = 2.5e-4f32;
    let mut fd = [0.0f64; 6];
    for d in 0..6 {
        let mut s = [0.0; 6];
        s[d] = eps;
        let up = loss_at([s[0], s[1], s[2]], [s[3], s[4], s[5]], &mut rays);
        s[d] = -eps;
        fd[d] = (up - loss_at([s[0], s[1], s[2]], [s[3], s[4], s[5]], &mut rays)) / (2.0 * eps as f64);
    }
    backend.train_step(&rays, &grid, &march, &weights, &still).unwrap();
    let grads = backend.ray_gradients().expect("the CPU backend computes ray gradients");
    assert_eq!(grads.len(), 256);
    let analytic: [f64; 3] = std::array::from_fn(|d| grads.iter().map(|g| g[d] as f64).sum());
    let scale = fd[..3].iter().map(|v| v.abs()).fold(0.0, f64::max);
    assert!(scale > 1e-4, "the loss does not change with the origin: {fd:?}");
    for d in 0..3 {
        assert!(
            (analytic[d] - fd[d]).abs() < 0.1 * scale,
            "axis {d}: analytic {analytic:?} vs finite differences {fd:?}"
        );
    }
    // a turn: d loss / d ω = Σ d × ∂L/∂d, the direction reaching the loss through the sample
    // positions and through the color network's and the water's spherical harmonics
    let mut turn = [0.0f64; 3];
    for (g, d) in grads.iter().zip(&rays.dirs) {
        let c = nalgebra::Vector3::from(*d).cross(&nalgebra::Vector3::new(g[3], g[4], g[5]));
        (0..3).for_each(|a| turn[a] += c[a] as f64);
    }
    let scale = fd[3..].iter().map(|v| v.abs()).fold(0.0, f64::max);
    for a in 0..3 {
        assert!((turn[a] - fd[3 + a]).abs() < 0.1 * scale, "turn axis {a}: analytic {turn:?} vs {:?}", &fd[3..]);
    }
}

/// Pose refinement that takes gradients every step and a solve every fifth after
/// `warmup_steps`, so that many solves fit in a short test.
fn quick_refinement(warmup_steps: u64) -> uw_nerf::poses::PoseRefineConfig {
    uw_nerf::poses::PoseRefineConfig {
        enabled: true,
        warmup_steps,
        gradient_interval: 1,
        solve_interval: 5,
        ..Default::default()
    }
}

/// The odometry of view `i` of `n` along a glide whose odometry bulges sideways, by `amplitude`
/// metres at the middle.
fn bulging_odometry(pose: &nalgebra::Isometry3<f64>, i: usize, n: usize, amplitude: f64) -> nalgebra::Isometry3<f64> {
    let drift = amplitude * (std::f64::consts::PI * i as f64 / (n - 1) as f64).sin();
    nalgebra::Isometry3::translation(0.0, drift, 0.0) * pose
}

/// RMS position error of the keyframes' corrected poses (or their odometry) against the true
/// poses of `truth`, after the best common offset (the gauge: the field can sit anywhere).
fn position_error(t: &Trainer, truth: &[uw_nerf::synthetic::View], corrected: bool) -> f64 {
    let offsets: Vec<_> = t
        .keyframes()
        .iter()
        .zip(truth)
        .map(|(kf, v)| {
            (if corrected { kf.corrected_pose() } else { kf.pose }).translation.vector - v.pose.translation.vector
        })
        .collect();
    let n = offsets.len().max(1) as f64;
    let mean = offsets.iter().sum::<nalgebra::Vector3<f64>>() / n;
    (offsets.iter().map(|o| (o - mean).norm_squared()).sum::<f64>() / n).sqrt()
}

/// Pose refinement on a glide whose odometry bulges sideways (30 cm at the middle; after the
/// mean offset, which the field takes up, 11 cm RMS): the corrected
/// keyframes are closer to the truth (up to a common offset) than odometry put them, the
/// corrections stay within their bounds, and a stamp between keyframes gets the correction
/// interpolated from them.
#[test]
fn pose_refinement_pulls_drifted_keyframes_towards_the_truth() {
    let n = 10;
    let all = views(n, 96, 72, 2.7);
    let mut config = small_config();
    // 76 solves from step 20, while the encoding is annealed coarse to fine over the first 250
    config.poses =
        uw_nerf::poses::PoseRefineConfig { anneal_steps: 250, anneal_start_levels: 2, ..quick_refinement(20) };
    let mut t = Trainer::new(config).unwrap();
    let stamp = |i: usize| 1_000_000_000 * (i as u64 + 1);
    for (i, v) in all.iter().enumerate() {
        let odometry = bulging_odometry(&v.pose, i, n, 0.3);
        t.add_keyframe_at(KeyframeImage::Rgb8(&v.rgb), v.intrinsics, odometry, Some(stamp(i))).unwrap();
    }
    for _ in 0..400 {
        t.step().unwrap();
    }
    let (before, after) = (position_error(&t, &all, false), position_error(&t, &all, true));
    assert!(after < 0.7 * before, "keyframe position error {before:.4} m → {after:.4} m");
    let sizes = t.correction_sizes();
    assert!(sizes.max_translation_m < 0.3 && sizes.keyframes == n, "{sizes:?}");
    assert_eq!(t.counters().poses, Default::default());
    // half-way between two keyframes: the mean of their corrections
    let (a, b) = (t.keyframes()[3].correction(), t.keyframes()[4].correction());
    let mid = t.correction_at((stamp(3) + stamp(4)) / 2);
    assert!((mid.translation[1] - 0.5 * (a.translation[1] + b.translation[1])).abs() < 1e-9);
    assert_eq!(t.correction_at(0), t.keyframes()[0].correction(), "held before the first keyframe");
}

/// With anchors 1.5 s apart on keyframes 1 s apart, every other keyframe follows: its
/// correction is the one interpolated between the anchors around it (held after the last),
/// and the followers' rays, handed to their anchors, take out more of the glide's bulge than
/// the anchors' own rays did.
#[test]
fn followers_take_the_correction_interpolated_between_their_anchors() {
    let n = 10;
    let all = views(n, 96, 72, 2.7);
    let mut config = small_config();
    config.poses = uw_nerf::poses::PoseRefineConfig {
        anchor_interval_s: 1.5,
        anneal_steps: 250,
        anneal_start_levels: 2,
        ..quick_refinement(20)
    };
    let mut t = Trainer::new(config).unwrap();
    for (i, v) in all.iter().enumerate() {
        let odometry = bulging_odometry(&v.pose, i, n, 0.3);
        t.add_keyframe_at(KeyframeImage::Rgb8(&v.rgb), v.intrinsics, odometry, Some(1_000_000_000 * (i as u64 + 1)))
            .unwrap();
    }
    for _ in 0..400 {
        t.step().unwrap();
    }
    let c: Vec<_> = t.keyframes().iter().map(|k| k.correction()).collect();
    assert!(c[2].translation_norm() > 1e-3, "the anchors learnt nothing: {:?}", c[2]);
    for follower in [1, 3, 5, 7] {
        let (a, b, f) = (&c[follower - 1], &c[follower + 1], &c[follower]);
        for k in 0..3 {
            let mid = 0.5 * (a.translation[k] + b.translation[k]);
            assert!((f.translation[k] - mid).abs() < 1e-9, "keyframe {follower}: {f:?} between {a:?} and {b:?}");
        }
    }
    assert_eq!(c[9], c[8], "held after the last anchor");
    let (before, after) = (position_error(&t, &all, false), position_error(&t, &all, true));
    // 0.1075 → 0.0715 m; with the followers' rays left out it was 0.088 m
    assert!(after < 0.75 * before, "keyframe position error {before:.4} m → {after:.4} m");
}

/// A loop closure: the glide flown twice, the second pass 20 s after the first with its
/// odometry 8 cm and 1° off. Each second-pass keyframe registers against its twin of the first
/// pass through the field's depth, and the loops pull the passes together: the offset between
/// twins shrinks to under half. The rays give no pose gradients here (on this scene they pull
/// the twins together by themselves; on a survey they do not, docs/poses.md), so what moves
/// the corrections is the loops alone: switched off, the twins stay as far apart.
#[test]
fn a_second_pass_that_drifted_is_pulled_onto_the_first_by_loops() {
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
    let n = 6;
    let all = views(n, 96, 72, 2.0);
    let drift = Isometry3::from_parts(
        Translation3::new(0.06, -0.05, 0.0),
        UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, 1f64.to_radians())),
    );
    // the drift turns about the camera centre, as a compass error would
    let second = |p: &Isometry3<f64>| {
        Isometry3::from_parts(
            Translation3::from(p.translation.vector + drift.translation.vector),
            drift.rotation * p.rotation,
        )
    };
    let trained = |loops: bool| {
        let mut config = small_config();
        config.poses = uw_nerf::poses::PoseRefineConfig { gradient_interval: 1000, ..quick_refinement(100) };
        config.poses.loops.enabled = loops;
        let mut t = Trainer::new(config).unwrap();
        for (i, v) in all.iter().enumerate() {
            t.add_keyframe_at(KeyframeImage::Rgb8(&v.rgb), v.intrinsics, v.pose, Some(1_000_000_000 * (i as u64 + 1)))
                .unwrap();
        }
        for (i, v) in all.iter().enumerate() {
            let stamp = 1_000_000_000 * (i as u64 + 21);
            t.add_keyframe_at(KeyframeImage::Rgb8(&v.rgb), v.intrinsics, second(&v.pose), Some(stamp)).unwrap();
        }
        for _ in 0..300 {
            t.step().unwrap();
        }
        t
    };
    // mean distance and angle between twins (keyframe i and n + i)
    let offset = |t: &Trainer| {
        let k = t.keyframes();
        let (mut shift, mut turn) = (0.0, 0.0);
        for i in 0..n {
            let (a, b) = (k[i].corrected_pose(), k[n + i].corrected_pose());
            shift += (a.translation.vector - b.translation.vector).norm() / n as f64;
            turn += a.rotation.angle_to(&b.rotation) / n as f64;
        }
        (shift, turn)
    };
    let before = (drift.translation.vector.norm(), 1f64.to_radians());
    let t = trained(true);
    let after = offset(&t);
    let (sizes, counters) = (t.correction_sizes(), t.counters().poses);
    assert!(sizes.loops >= n / 2 && counters.loop_registrations > 0, "{sizes:?} {counters:?}");
    assert!(
        after.0 < 0.5 * before.0 && after.1 < 0.5 * before.1,
        "twins {:.4} m, {:.3}° apart → {:.4} m, {:.3}° ({counters:?})",
        before.0,
        before.1.to_degrees(),
        after.0,
        after.1.to_degrees()
    );
    let off = trained(false);
    assert_eq!((off.correction_sizes().loops, off.counters().poses.loop_registrations), (0, 0));
    let apart = offset(&off);
    assert!(apart.0 > 0.9 * before.0, "without loops the twins moved {:.4} → {:.4} m", before.0, apart.0);
}

/// Test-time pose optimisation: with the field frozen, a held-out view whose pose is off by
/// 4 cm and 1° is fitted back closer to its true pose, its error falls, and the field is
/// unchanged (a render at the true pose is the same before and after). Bad input gets errors.
#[test]
fn a_held_out_pose_fitted_to_its_image_moves_towards_the_truth() {
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
    let all = views(9, 64, 48, 1.6);
    let mut t = Trainer::new(small_config()).unwrap();
    for (i, v) in all.iter().enumerate() {
        if i != 4 {
            t.add_keyframe(KeyframeImage::Rgb8(&v.rgb), v.intrinsics, v.pose).unwrap();
        }
    }
    for _ in 0..300 {
        t.step().unwrap();
    }
    let held = &all[4];
    let before = t.render(&held.pose, &held.intrinsics).unwrap().rgb;
    let off = Isometry3::from_parts(
        Translation3::new(0.03, -0.02, 0.015),
        UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, 1f64.to_radians())),
    );
    let start = off * held.pose;
    let fit = uw_nerf::poses::PoseFitConfig { iterations: 30, ..Default::default() };
    let fitted = t.fit_pose(&held.rgb, &held.intrinsics, &start, &fit, 7).unwrap();
    let error = |p: &Isometry3<f64>| (p.translation.vector - held.pose.translation.vector).norm();
    let angle = |p: &Isometry3<f64>| p.rotation.angle_to(&held.pose.rotation);
    assert!(
        error(&fitted.pose) < 0.6 * error(&start) && angle(&fitted.pose) < 0.6 * angle(&start),
        "{:.4} m, {:.3}° → {:.4} m, {:.3}° ({fitted:?})",
        error(&start),
        angle(&start).to_degrees(),
        error(&fitted.pose),
        angle(&fitted.pose).to_degrees()
    );
    assert!(fitted.mse[1] < fitted.mse[0], "{fitted:?}");
    assert_eq!(t.render(&held.pose, &held.intrinsics).unwrap().rgb, before, "the field changed");
    let e = t.fit_pose(&held.rgb[1..], &held.intrinsics, &start, &fit, 7).unwrap_err().to_string();
    assert!(e.contains("RGB needs"), "{e}");
    let mut bad = start;
    bad.translation.vector.x = f64::NAN;
    assert!(t.fit_pose(&held.rgb, &held.intrinsics, &bad, &fit, 7).is_err());
}

/// An odometry reset between two keyframes (4 m more in the second between them) is detected, and
/// the two segments' corrections are not tied to each other: refinement runs on, nothing
/// diverges, and neither side's corrections are dragged by the other's offset.
#[test]
fn an_odometry_jump_is_detected_and_unties_the_corrections_across_it() {
    use nalgebra::{Isometry3, Translation3};
    let all = views(8, 64, 48, 2.0);
    // every keyframe an anchor, then anchors every other keyframe (the one after the jump too)
    for anchor_interval_s in [0.0, 1.5] {
        let mut config = small_config();
        config.poses = uw_nerf::poses::PoseRefineConfig { anchor_interval_s, ..quick_refinement(50) };
        let mut t = Trainer::new(config).unwrap();
        let reset = Isometry3::from_parts(Translation3::new(4.0, 0.0, 0.0), Default::default());
        for (i, v) in all.iter().enumerate() {
            // odometry reset after the fourth frame: the rest is reported 4 m off
            let odometry = if i < 4 { v.pose } else { reset * v.pose };
            let stamp = Some(1_000_000_000 * (i as u64 + 1));
            t.add_keyframe_at(KeyframeImage::Rgb8(&v.rgb), v.intrinsics, odometry, stamp).unwrap();
        }
        for _ in 0..150 {
            t.step().unwrap();
        }
        let sizes = t.correction_sizes();
        assert_eq!(sizes.odometry_jumps, 1, "{sizes:?}");
        assert_eq!(sizes.keyframes, 8);
        assert!(sizes.max_translation_m < 0.1, "{sizes:?}");
        assert_eq!(t.counters().poses, Default::default());
        if anchor_interval_s > 0.0 {
            // the follower before the jump holds the anchor before it, not a blend across it
            let k = t.keyframes();
            assert_eq!(k[3].correction(), k[2].correction());
            assert_ne!(k[2].correction(), Default::default(), "the anchors learnt nothing");
        }
    }
}

/// The odometry's covariance weights the prior: on a glide whose odometry bulges sideways,
/// keyframes whose covariance says their odometry is exact to 1 mm keep their corrections
/// within a few millimetres, while those whose covariance allows 30 cm move further; a
/// variance that is not finite is refused.
#[test]
fn the_odometry_covariance_weights_each_keyframes_pose_prior() {
    use uw_msgs::geometry::PoseVariance;
    let n = 8;
    let all = views(n, 64, 48, 2.0);
    let mut config = small_config();
    config.poses = quick_refinement(20);
    let mut t = Trainer::new(config).unwrap();
    let tight = |i: usize| i.is_multiple_of(2);
    for (i, v) in all.iter().enumerate() {
        let odometry = bulging_odometry(&v.pose, i, n, 0.2);
        let id = t
            .add_keyframe_at(KeyframeImage::Rgb8(&v.rgb), v.intrinsics, odometry, Some(1_000_000_000 * (i as u64 + 1)))
            .unwrap();
        let (position, rotation) = if tight(i) { (1e-6, 1e-8) } else { (0.09, 2.5e-3) };
        let variance = PoseVariance { diagonal: [position, position, position, rotation, rotation, rotation] };
        t.set_pose_variance(id, Some(variance)).unwrap();
    }
    let bad = PoseVariance { diagonal: [f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0] };
    assert!(t.set_pose_variance(t.keyframes()[0].id, Some(bad)).is_err());
    assert!(t.keyframes()[0].pose_variance.is_some_and(|v| v.diagonal[0] == 1e-6), "the refused variance was kept");
    for _ in 0..150 {
        t.step().unwrap();
    }
    let moved = |pick: bool| {
        t.keyframes()
            .iter()
            .enumerate()
            .filter(|(i, _)| tight(*i) == pick)
            .map(|(_, k)| nalgebra::Vector3::from(k.correction().translation).norm())
            .fold(0.0, f64::max)
    };
    let (held, free) = (moved(true), moved(false));
    assert_eq!(t.correction_sizes().with_covariance, n);
    assert!(held < 0.004 && free > 2.0 * held, "largest correction: exact odometry {held:.4} m, loose {free:.4} m");
}

/// A checkpoint keeps each keyframe's stamp and pose correction; one of format version 3 (no
/// stamps, no corrections) still loads, with zero corrections.
#[test]
fn checkpoints_keep_pose_corrections_and_version_3_still_loads() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("model.uwnerf");
    let all = views(4, 24, 18, 1.0);
    let mut config = small_config();
    config.poses = uw_nerf::poses::PoseRefineConfig {
        enabled: true,
        warmup_steps: 0,
        gradient_interval: 1,
        solve_interval: 2,
        ..Default::default()
    };
    let mut t = Trainer::new(config).unwrap();
    for (i, v) in all.iter().enumerate() {
        t.add_keyframe_at(KeyframeImage::Rgb8(&v.rgb), v.intrinsics, v.pose, Some(10 + i as u64)).unwrap();
    }
    for _ in 0..10 {
        t.step().unwrap();
    }
    assert!(t.correction_sizes().max_translation_m > 0.0, "the corrections learnt nothing");
    let variance = uw_msgs::geometry::PoseVariance { diagonal: [1e-4, 2e-4, 3e-4, 1e-6, 2e-6, 3e-6] };
    t.set_pose_variance(t.keyframes()[1].id, Some(variance)).unwrap();
    t.save(&path).unwrap();
    let back = Trainer::load(&path).unwrap();
    // equal to the last bit JSON keeps (the header is JSON)
    let close = |a: &uw_nerf::poses::PoseCorrection, b: &uw_nerf::poses::PoseCorrection| {
        a.rotation
            .iter()
            .chain(&a.translation)
            .zip(b.rotation.iter().chain(&b.translation))
            .all(|(x, y)| (x - y).abs() < 1e-15)
    };
    for (a, b) in t.keyframes().iter().zip(back.keyframes()) {
        assert_eq!(a.stamp_ns, b.stamp_ns);
        assert_eq!(a.pose_variance, b.pose_variance);
        assert!(close(&a.correction(), &b.correction()), "{:?} vs {:?}", a.correction(), b.correction());
    }
    assert!(close(&back.correction_at(11), &t.correction_at(11)));

    // the same file as version 3 wrote it: the new header fields gone
    let bytes = std::fs::read(&path).unwrap();
    let hlen = u64::from_le_bytes(bytes[12..20].try_into().unwrap()) as usize;
    let mut header: serde_json::Value = serde_json::from_slice(&bytes[20..20 + hlen]).unwrap();
    header.as_object_mut().unwrap().remove("pose_counters");
    header["config"].as_object_mut().unwrap().remove("poses");
    for k in header["keyframes"].as_array_mut().unwrap() {
        k.as_object_mut().unwrap().remove("stamp_ns");
        k.as_object_mut().unwrap().remove("pose_variance");
        k.as_object_mut().unwrap().remove("correction");
    }
    let json = serde_json::to_vec(&header).unwrap();
    let mut old = Vec::new();
    old.extend_from_slice(&bytes[..8]);
    old.extend_from_slice(&3u32.to_le_bytes());
    old.extend_from_slice(&(json.len() as u64).to_le_bytes());
    old.extend_from_slice(&json);
    old.extend_from_slice(&bytes[20 + hlen..bytes.len() - 4]);
    old.extend_from_slice(&crc32fast::hash(&old).to_le_bytes());
    let v3 = Trainer::from_checkpoint_bytes(&old, &path).unwrap();
    assert_eq!(v3.keyframes().len(), 4);
    assert!(v3.keyframes().iter().all(|k| k.stamp_ns.is_none() && k.correction() == Default::default()));
    assert!(!v3.config().poses.enabled);
    // version 2 is refused with the reason
    old[8..12].copy_from_slice(&2u32.to_le_bytes());
    let e = Trainer::from_checkpoint_bytes(&old, &path).unwrap_err().to_string();
    assert!(e.contains("version 2") && e.contains("older"), "{e}");
}
