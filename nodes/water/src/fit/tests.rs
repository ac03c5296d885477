//! Tests of [`super`].
use super::*;
use nalgebra::{Matrix3 as M3, Rotation3, Translation3, UnitQuaternion};

const TRUE_MEDIUM: Medium<f32> = Medium { attenuation: [0.45, 0.11, 0.09], backscatter: [0.40, 0.18, 0.15] };
const TRUE_WATER: [f32; 3] = [0.07, 0.30, 0.38];

fn intrinsics() -> Intrinsics {
    Intrinsics { width: 80, height: 60, fx: 64.0, fy: 64.0, cx: 40.0, cy: 30.0 }
}

/// A textured seabed (the plane z = 0), water-free, smooth enough that the farthest pixels
/// (0.5 m of seabed) do not blur it (blur at range would pass for water).
fn seabed(x: f64, y: f64) -> [f64; 3] {
    let k = 0.55 + 0.25 * (1.3 * x).sin() * (0.9 * y).cos() + 0.15 * (2.9 * x + 0.7 * y).sin();
    [0.75 * k, 0.6 * k, 0.45 * k]
}

/// A camera 2 m above the seabed at `x` along the survey line, looking forward and 50° down.
fn pose(x: f64) -> Isometry3<f64> {
    let (s, c) = 50f64.to_radians().sin_cos();
    let (right, down, forward) = (Vector3::new(0.0, -1.0, 0.0), Vector3::new(-s, 0.0, -c), Vector3::new(c, 0.0, -s));
    let rotation = Rotation3::from_matrix_unchecked(M3::from_columns(&[right, down, forward]));
    Isometry3::from_parts(Translation3::new(x, 0.1 * x.sin(), 2.0), UnitQuaternion::from_rotation_matrix(&rotation))
}

/// What a camera at `pose` with exposure `gain` sees through `medium`, and its z-depth.
fn view(pose: &Isometry3<f64>, gain: f64, medium: &Medium<f32>, water: &[f32; 3]) -> (Vec<u8>, DepthImage) {
    let intr = intrinsics();
    let (w, h) = (intr.width as usize, intr.height as usize);
    let (mut rgb, mut z) = (Vec::with_capacity(w * h * 3), Vec::with_capacity(w * h));
    for v in 0..h {
        for u in 0..w {
            let cam = Vector3::new((u as f64 + 0.5 - intr.cx) / intr.fx, (v as f64 + 0.5 - intr.cy) / intr.fy, 1.0);
            let d = pose.rotation * cam;
            let t = -pose.translation.vector.z / d.z;
            let hit = pose.translation.vector + d * t;
            let range = t * cam.norm();
            let j = seabed(hit.x, hit.y);
            for c in 0..3 {
                let i = j[c] * (-f64::from(medium.attenuation[c]) * range).exp()
                    + f64::from(water[c]) * (1.0 - (-f64::from(medium.backscatter[c]) * range).exp());
                rgb.push((gain * i * 255.0).round().clamp(0.0, 255.0) as u8);
            }
            z.push(t as f32);
        }
    }
    (rgb, DepthImage { width: intr.width, height: intr.height, z })
}

type SurveyView = (Vec<u8>, DepthImage, Isometry3<f64>);

/// A survey of 30 views 0.1 m apart with a flickering exposure, and the gains.
fn survey(medium: &Medium<f32>, water: &[f32; 3]) -> (Vec<SurveyView>, Vec<f64>) {
    let gains: Vec<f64> = (0..30).map(|k| 1.0 + 0.08 * (k as f64 * 2.7).sin()).collect();
    let views = gains
        .iter()
        .enumerate()
        .map(|(k, g)| {
            let p = pose(0.1 * k as f64);
            let (rgb, depth) = view(&p, *g, medium, water);
            (rgb, depth, p)
        })
        .collect();
    (views, gains)
}

fn fit_views(views: &[SurveyView]) -> Vec<FitView<'_>> {
    views.iter().map(|(rgb, depth, pose)| FitView { rgb, depth, pose: *pose }).collect()
}

fn options() -> WaterFitOptions {
    WaterFitOptions { seed_every: 3, ..Default::default() }
}

fn veil(medium: &Medium<f32>, water: &[f32; 3], c: usize, r: f32) -> f32 {
    water[c] * (1.0 - (-medium.backscatter[c] * r).exp())
}

#[test]
fn fit_recovers_the_water_and_the_gains_of_a_survey() {
    let (views, gains) = survey(&TRUE_MEDIUM, &TRUE_WATER);
    let fit = fit_water(&fit_views(&views), &intrinsics(), 20.0, None, &options()).unwrap();
    // exact depth agrees wherever a point is in view (no occlusions on this seabed)
    assert!(fit.depth_agreement > 0.95, "depth agreement {}", fit.depth_agreement);
    assert_eq!(fit.unbounded_channel(), None);
    let mut at_bound = fit.clone();
    at_bound.water[1] = MAX_VEILING_LIGHT as f32;
    assert_eq!(at_bound.unbounded_channel(), Some(1));
    let channels = at_bound.channels();
    assert_eq!(channels.map(|c| c.veil_at_bound), [false, true, false]);
    assert_eq!(channels[2].attenuation, fit.medium.attenuation[2]);
    // the trust check: depth agreement refuses, a veiling light at its bound does not
    assert!(fit.trust(0.9).is_ok() && at_bound.trust(0.9).is_ok());
    let young = WaterFit { depth_agreement: 0.3, ..fit.clone() };
    let reason = young.trust(0.42).unwrap_err();
    assert!(reason.contains("depth agrees"), "{reason}");
    let mut outpredicted = fit.clone();
    outpredicted.held_out = Some(HeldOutPrediction {
        views: 30,
        observations: 900,
        skill: [0.5; 3],
        rms: [0.02; 3],
        fallback_rms: Some([0.01; 3]),
    });
    let reason = outpredicted.trust(0.0).unwrap_err();
    assert!(reason.contains("predicts the other half worse"), "{reason}");
    let mut wild = fit.clone();
    wild.medium.attenuation[0] = f32::NAN;
    assert!(wild.trust(0.0).is_err());
    // the ranges seen: within the survey's, the near one below the far one
    let [near, far] = fit.ranges_seen;
    let (lo, hi) = views
        .iter()
        .flat_map(|(_, d, _)| d.z.iter().copied())
        .fold((f32::INFINITY, 0.0f32), |(lo, hi), z| (lo.min(z), hi.max(z)));
    assert!(near >= 0.9 * lo && near < far && far <= 1.5 * hi, "ranges seen {near}..{far}, depths {lo}..{hi}");
    assert!(
        fit.points.len() > 500 && fit.pairs > 1000 && fit.views_with_pairs == 30,
        "{} points, {} pairs, {} views with pairs",
        fit.points.len(),
        fit.pairs,
        fit.views_with_pairs
    );
    // gains up to one common factor (the geometric mean)
    let mean = (gains.iter().map(|g| g.ln()).sum::<f64>() / gains.len() as f64).exp();
    for (fitted, truth) in fit.gains.iter().zip(&gains) {
        assert!((f64::from(*fitted) - truth / mean).abs() < 0.01, "gain {fitted} vs {}", truth / mean);
    }
    for c in 0..3 {
        let (a, t) = (fit.medium.attenuation[c], TRUE_MEDIUM.attenuation[c]);
        assert!((a - t).abs() < 0.1 * t, "channel {c}: attenuation {a} vs {t}");
        for r in [2.5f32, 4.0, 6.0] {
            let (b, t) = (veil(&fit.medium, &fit.water, c, r), veil(&TRUE_MEDIUM, &TRUE_WATER, c, r));
            // backscatter and attenuation trade off a little within the noise
            assert!((b - t).abs() < 0.02, "channel {c} at {r} m: backscatter {b} vs {t}");
        }
        assert!(fit.rms[c] < 0.01, "{:?}", fit.rms);
    }
    // the points' water-free colors (×mean gain: the fit's units)
    let mut errors: Vec<f64> = fit
        .points
        .iter()
        .flat_map(|p| {
            let j = seabed(p.position.x, p.position.y);
            (0..3).map(move |c| (f64::from(p.color[c]) * mean - j[c]).abs())
        })
        .collect();
    errors.sort_by(f64::total_cmp);
    assert!(errors[errors.len() / 2] < 0.02, "median color error {}", errors[errors.len() / 2]);
    // a view left out of the fit gets its gain from the fitted points
    let (rgb, depth) = view(&pose(1.05), 1.1, &TRUE_MEDIUM, &TRUE_WATER);
    let left_out = FitView { rgb: &rgb, depth: &depth, pose: pose(1.05) };
    let g = fit.gain_of(&left_out, &intrinsics(), 20.0, &options()).unwrap();
    assert!((f64::from(g) - 1.1 / mean).abs() < 0.02, "{g} vs {}", 1.1 / mean);
}

/// In every preset's water the fit explains the frames, and its backscatter curve over the
/// ranges it saw stays within 0.05 of the truth (the goal is 0.02; the bundled water, where the
/// fit was tuned, meets it). Over one altitude's ranges (2.2–4.4 m here) the data barely tell
/// the backscatter from the colors in the clearer waters: the worst channels miss by 0.03–0.05
/// and the attenuation comes out low (docs/medium.md, "The fit in every preset's water").
#[test]
fn fit_explains_every_preset_water() {
    for preset in crate::presets::WaterPreset::ALL {
        let truth = preset.water();
        let (medium, water) = (truth.medium(), truth.veiling_light.map(|v| v as f32));
        let (views, _) = survey(&medium, &water);
        let fit = fit_water(&fit_views(&views), &intrinsics(), 20.0, None, &options()).unwrap();
        let [near, far] = fit.ranges_seen;
        let bound = if preset == crate::presets::WaterPreset::Bundled { 0.02 } else { 0.05 };
        for c in 0..3 {
            for k in 0..=10 {
                let r = near + (far - near) * k as f32 / 10.0;
                let (b, t) = (veil(&fit.medium, &fit.water, c, r), veil(&medium, &water, c, r));
                assert!((b - t).abs() < bound, "{preset:?} channel {c} at {r} m: backscatter {b} vs {t}");
            }
            assert!(fit.rms[c] < 0.01, "{preset:?}: rms {:?}", fit.rms);
        }
    }
}

/// The prior `β_b = β_d` gives way where the ranges tell them apart: backscatter three times
/// the attenuation comes out as such.
#[test]
fn prior_gives_way_to_ranges_that_tell_backscatter_apart() {
    let medium = Medium { attenuation: [0.2, 0.1, 0.08], backscatter: [0.6, 0.3, 0.24] };
    let water = [0.1f32, 0.3, 0.35];
    let (views, _) = survey(&medium, &water);
    let fit = fit_water(&fit_views(&views), &intrinsics(), 20.0, None, &options()).unwrap();
    for c in 0..3 {
        let (a, t) = (fit.medium.attenuation[c], medium.attenuation[c]);
        assert!((a - t).abs() < 0.15 * t, "channel {c}: attenuation {a} vs {t} ({:?})", fit.medium);
        for r in [2.5f32, 4.0, 6.0] {
            let (b, t) = (veil(&fit.medium, &fit.water, c, r), veil(&medium, &water, c, r));
            assert!((b - t).abs() < 0.02, "channel {c} at {r} m: backscatter {b} vs {t} ({:?})", fit.medium);
        }
    }
    let ratio: Vec<f32> = (0..3).map(|c| fit.medium.backscatter[c] / fit.medium.attenuation[c]).collect();
    assert!(ratio.iter().all(|r| *r > 2.0), "β_b/β_d {ratio:?}");
}

#[test]
fn clear_water_fits_no_water() {
    let (views, gains) = survey(&Medium::clear(), &[0.0; 3]);
    let fit =
        fit_water(&fit_views(&views), &intrinsics(), 20.0, Some((&TRUE_MEDIUM, &TRUE_WATER)), &options()).unwrap();
    for c in 0..3 {
        assert!(fit.medium.attenuation[c] < 0.02, "{:?} {:?}", fit.medium, fit.water);
        for r in [2.5f32, 6.0] {
            assert!(veil(&fit.medium, &fit.water, c, r).abs() < 0.01, "{:?} {:?}", fit.medium, fit.water);
        }
    }
    let mean = (gains.iter().map(|g| g.ln()).sum::<f64>() / gains.len() as f64).exp();
    for (fitted, truth) in fit.gains.iter().zip(&gains) {
        assert!((f64::from(*fitted) - truth / mean).abs() < 0.01, "gain {fitted} vs {}", truth / mean);
    }
}

#[test]
fn bad_views_get_clear_errors() {
    let (views, _) = survey(&TRUE_MEDIUM, &TRUE_WATER);
    let mut fv = fit_views(&views[..6]);
    let short = vec![0u8; 10];
    fv[2].rgb = &short;
    let e = fit_water(&fv, &intrinsics(), 20.0, None, &options()).unwrap_err().to_string();
    assert!(e.contains("view 2") && e.contains("bytes"), "{e}");
    // only water in view: nothing to fit
    let water_only = DepthImage { width: 80, height: 60, z: vec![f32::INFINITY; 80 * 60] };
    let fv: Vec<FitView> =
        views.iter().map(|(rgb, _, pose)| FitView { rgb, depth: &water_only, pose: *pose }).collect();
    let e = fit_water(&fv, &intrinsics(), 20.0, None, &options()).unwrap_err().to_string();
    assert!(e.contains("surface points"), "{e}");
    // NaN depths are no surface, a NaN pose is refused, a wrong-sized depth is refused
    let nan = DepthImage { width: 80, height: 60, z: vec![f32::NAN; 80 * 60] };
    let fv: Vec<FitView> = views.iter().map(|(rgb, _, pose)| FitView { rgb, depth: &nan, pose: *pose }).collect();
    assert!(fit_water(&fv, &intrinsics(), 20.0, None, &options()).is_err());
    let mut fv = fit_views(&views[..6]);
    fv[1].pose.translation.vector.x = f64::NAN;
    assert!(fit_water(&fv, &intrinsics(), 20.0, None, &options()).unwrap_err().to_string().contains("view 1"));
    let small = DepthImage { width: 2, height: 2, z: vec![1.0; 3] };
    let mut fv = fit_views(&views[..6]);
    fv[0].depth = &small;
    assert!(fit_water(&fv, &intrinsics(), 20.0, None, &options()).is_err());
    assert!(fit_water(&fit_views(&views), &intrinsics(), f32::NAN, None, &options()).is_err());
    let many: Vec<FitView> = fit_views(&views).into_iter().cycle().take(MAX_VIEWS + 1).collect();
    let e = fit_water(&many, &intrinsics(), 20.0, None, &options()).unwrap_err().to_string();
    assert!(e.contains("at most"), "{e}");
    assert!(WaterFitOptions { min_views: 1, ..Default::default() }.validate().is_err());
    assert!(WaterFitOptions { depth_tolerance: 0.0, ..Default::default() }.validate().is_err());
}

#[test]
fn depth_image_interpolates_and_keeps_water_apart() {
    let d = DepthImage { width: 2, height: 1, z: vec![1.0, 3.0] };
    // a 4-wide frame: its pixel centres fall at 0.25, 0.75, 1.25, 1.75 of the depth's
    assert_eq!(d.at(0, 0, 4, 1, 10.0), Some(1.0));
    assert_eq!(d.at(1, 0, 4, 1, 10.0), Some(1.5));
    assert_eq!(d.at(2, 0, 4, 1, 10.0), Some(2.5));
    let far = DepthImage { width: 2, height: 1, z: vec![1.0, 10.0] };
    assert_eq!(far.at(1, 0, 4, 1, 10.0), Some(1.0));
    assert_eq!(far.at(2, 0, 4, 1, 10.0), None);
    assert!(DepthImage { width: 2, height: 2, z: vec![1.0] }.validate().is_err());
}

/// A camera at `altitude` above the seabed, otherwise as [`pose`].
fn pose_at(x: f64, altitude: f64) -> Isometry3<f64> {
    let p = pose(x);
    Isometry3::from_parts(Translation3::new(p.translation.x, p.translation.y, altitude), p.rotation)
}

/// A survey at two altitudes (2 m and 4 m, 15 views each, the higher pass looking at the same
/// seabed) spreads the ranges over 2.4–7.7 m, and that pins the water down in every preset:
/// the backscatter curve within the goal's 0.02 of the truth over the ranges seen, and the
/// attenuation within 10 % (plus 0.005 per metre), where one altitude leaves it up to all of
/// it low (`fit_explains_every_preset_water`).
#[test]
fn two_altitudes_pin_the_water_down_in_every_preset() {
    let down = 50f64.to_radians().tan();
    for preset in crate::presets::WaterPreset::ALL {
        let truth = preset.water();
        let (medium, water) = (truth.medium(), truth.veiling_light.map(|v| v as f32));
        let views: Vec<SurveyView> = (0..30)
            .map(|k| {
                let (pass, i) = (k / 15, k % 15);
                let altitude = if pass == 0 { 2.0 } else { 4.0 };
                let p = pose_at(0.2 * i as f64 - (altitude - 2.0) / down, altitude);
                let (rgb, depth) = view(&p, 1.0 + 0.08 * (k as f64 * 2.7).sin(), &medium, &water);
                (rgb, depth, p)
            })
            .collect();
        let fit = fit_water(&fit_views(&views), &intrinsics(), 20.0, None, &options()).unwrap();
        let [near, far] = fit.ranges_seen;
        assert!(near < 2.6 && far > 7.0, "{preset:?}: ranges seen {near}..{far}");
        for c in 0..3 {
            for k in 0..=10 {
                let r = near + (far - near) * k as f32 / 10.0;
                let (b, t) = (veil(&fit.medium, &fit.water, c, r), veil(&medium, &water, c, r));
                assert!((b - t).abs() < 0.02, "{preset:?} channel {c} at {r} m: backscatter {b} vs {t}");
            }
            let (a, t) = (fit.medium.attenuation[c], medium.attenuation[c]);
            assert!((a - t).abs() < 0.1 * t + 0.005, "{preset:?} channel {c}: attenuation {a} vs {t}");
        }
    }
}

/// The cross-validated prediction: the water fitted to half the views predicts the other half
/// far better than the points' colors with no water (exact depth: skill 0.81–0.99 per channel
/// when written), and a wrong water (the folds' attenuation doubled) worse than no water; each
/// beats the water it would replace only where it is the better one.
#[test]
fn held_out_views_tell_a_right_fit_from_a_wrong_one() {
    let (views, _) = survey(&TRUE_MEDIUM, &TRUE_WATER);
    let fv = fit_views(&views);
    let (intr, options) = (intrinsics(), options());
    let fit = fit_water(&fv, &intr, 20.0, None, &options).unwrap();
    let right = fit.held_out.expect("30 views are enough to cross-validate");
    assert_eq!(right.views, 30, "every view scored once");
    assert!(right.observations > 10_000, "{right:?}");
    assert!(right.skill.iter().all(|s| *s > 0.7) && right.rms.iter().all(|r| *r < 0.005), "{right:?}");
    assert_eq!(right.fallback_rms, None, "no prior, nothing to replace");
    assert_eq!(right.beats_fallback(), None);
    let doubled = Medium { attenuation: TRUE_MEDIUM.attenuation.map(|a| 2.0 * a), ..TRUE_MEDIUM };
    let replacing = fit_water(&fv, &intr, 20.0, Some((&doubled, &TRUE_WATER)), &options).unwrap();
    let replacing = replacing.held_out.unwrap();
    assert_eq!(replacing.beats_fallback(), Some(true), "{replacing:?}");
    let wrong = holdout::cross_validate(&fv, Some((TRUE_MEDIUM, TRUE_WATER)), &intr, 20.0, &options, |fold| {
        let (mut fit, points) =
            super::fit_views(fold, &intr, 20.0, Some((&TRUE_MEDIUM, &TRUE_WATER)), &options).ok()?;
        fit.medium.attenuation = fit.medium.attenuation.map(|a| 2.0 * a);
        Some((fit, points))
    })
    .unwrap();
    assert_eq!(wrong.observations, right.observations);
    assert!(wrong.skill.iter().all(|s| *s < 0.0), "{wrong:?}");
    assert_eq!(wrong.beats_fallback(), Some(false), "the true water predicts better: {wrong:?}");
    assert!(holdout::cross_validate(&fv[..3], None, &intr, 20.0, &options, |_| None).is_none(), "3 views are too few");
    let unfittable = holdout::cross_validate(&fv, None, &intr, 20.0, &options, |_| None);
    assert!(unfittable.is_none(), "a fold that cannot be fitted: no prediction");
}
