//! The held-out frames of `uwrecon run`: renders at their poses scored against them, and, on a
//! synthetic dive, the water taken out scored against the water-free truth.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Context;
use nalgebra::Isometry3;
use uw_nerf::Intrinsics;
use uw_record::RenderView;
use uw_water::fit::{DepthImage, FitView};
use uw_water::restore::{Restore, RestoreOptions, RestoreWater};

use super::report::RestorationReport;
use super::surface::{self, SurfaceReport};
use super::{RunObserver, RunSession};
use uw_session::evaluation::{EvalPoses, EvalRow, HeldFrame, Scores, score};

/// The final renders of the held-out frames by frame number, with their depth, kept for the
/// restoration that follows (the model does not change in between).
pub(super) type FinalRenders = std::collections::HashMap<usize, (Vec<u8>, DepthImage)>;

/// The final evaluation, on every held-out frame: renders, depths and side-by-side comparisons
/// written into `dir` (`render/`, `depth/`, `compare/`) and into the recording; with `keep`,
/// the renders are returned too.
pub(super) fn evaluate_all(
    session: &mut RunSession,
    dir: &Path,
    progress: bool,
    keep: bool,
) -> anyhow::Result<FinalRenders> {
    let far = session.trainer().config().march.far_m as f32;
    let (model, observer, clock) = session.flushed_parts()?;
    let RunObserver { held, recorder, .. } = observer;
    let bar = crate::progress::bar(progress, held.frames().len() as u64, "evaluate");
    let step = model.steps(clock.steps);
    let mut kept = FinalRenders::new();
    let row = held.evaluate(model, clock, None, EvalPoses::System, |f, r, rgb| {
        if keep {
            kept.insert(f.index, (rgb.to_vec(), DepthImage::of(r)));
        }
        let name = format!("frame_{:04}.png", f.index);
        let rendered = image::RgbImage::from_raw(r.width, r.height, rgb.to_vec()).context("render size")?;
        crate::frames::write_png(&dir.join("render").join(&name), &rendered)?;
        crate::nerf::write_depth_png(&dir.join("depth").join(&name), r, far)?;
        let mut both = image::RgbImage::new(f.image.width() + r.width, f.image.height().max(r.height));
        image::imageops::replace(&mut both, &f.image, 0, 0);
        image::imageops::replace(&mut both, &rendered, f.image.width() as i64, 0);
        crate::frames::write_png(&dir.join("compare").join(&name), &both)?;
        let entity = format!("nerf/holdout/frame_{:04}", f.index);
        let view = RenderView { width: r.width, height: r.height, rgb, depth: &r.depth };
        recorder.render(&entity, step, clock.seconds, &view, Some(&f.image));
        bar.inc(1);
        Ok(())
    })?;
    recorder.evaluation(row.step, row.train_seconds, row.psnr_db, row.csnr_db, row.ssim);
    bar.finish_and_clear();
    Ok(kept)
}

/// The held-out rows at other poses than the system's, each its own row: fitted to each frame
/// with the field frozen (with `fit`), and on a synthetic dive at the true poses, brought into
/// the model's frame by the rigid alignment of the keyframes' true camera poses to their
/// corrected ones (centres and orientations: `uw_session::trajectory::view_alignment`). There,
/// the renders' depth is compared with the dive's true depth ([`SurfaceReport`]).
pub(super) fn evaluate_other_poses(
    session: &mut RunSession,
    bag_path: &Path,
    fit: Option<&uw_nerf::poses::PoseFitConfig>,
) -> anyhow::Result<Option<SurfaceReport>> {
    let far = session.trainer().config().march.far_m as f32;
    let (model, observer, clock) = session.flushed_parts()?;
    if let Some(fit) = fit {
        observer.held.evaluate(model, clock, None, EvalPoses::TestTime(fit), |_, _, _| Ok(()))?;
    }
    let Some(truth) = crate::synth::true_camera_poses(bag_path) else { return Ok(None) };
    let (mut exact, mut corrected) = (Vec::new(), Vec::new());
    // (with tiles, the current tile's keyframes)
    for kf in model.trainer().keyframes() {
        if let Some(t) = kf.stamp_ns.and_then(|s| truth.get(&s)) {
            exact.push(*t);
            corrected.push(kf.corrected_pose());
        }
    }
    let Some(to_model) = uw_session::trajectory::view_alignment(&exact, &corrected) else { return Ok(None) };
    let held: std::collections::HashMap<u64, Isometry3<f64>> =
        observer.held.frames().iter().filter_map(|f| Some((f.stamp_ns, to_model * truth.get(&f.stamp_ns)?))).collect();
    let depth_dir = crate::synth::truth_dir_for(bag_path).join("depth");
    let mut surfaces = Vec::new();
    observer.held.evaluate(model, clock, None, EvalPoses::Given(&held), |f, r, _| {
        let compared = crate::synth::true_depth_frame(&depth_dir, f.index, r.width, r.height)
            .and_then(|t| surface::compare_frame(&r.depth_rep118(far), &t, r.samples));
        surfaces.extend(compared);
        Ok(())
    })?;
    Ok(surface::summarize(&surfaces))
}

/// Scores the held-out frames as they came, the oracle affine correction, the restored frames
/// and the water-free renders against the truth in `truth_dir` ([`RestorationReport`]), the
/// renders through the NeRF's water taken from `finals` where they are there; writes
/// `restored/`, `water_free/` and `truth/` into `holdout_dir` and the recording
/// (`nerf/holdout/frame_%04d/{restored,water_free,truth}` at the frame's bag time), with the
/// water fitted there when it was trusted. None when
/// no held-out frame has a readable truth image of the camera's size (or an interrupt came
/// first).
pub(super) fn restoration(
    session: &mut RunSession,
    truth_dir: &Path,
    intr: &Intrinsics,
    enhanced: bool,
    holdout_dir: &Path,
    interrupt: &AtomicBool,
    mut finals: FinalRenders,
) -> anyhow::Result<Option<(RestorationReport, Option<uw_water::WaterFit>)>> {
    let (w, h) = (intr.width as usize, intr.height as usize);
    let (model, observer, clock) = session.flushed_parts()?;
    let RunObserver { held, recorder, .. } = observer;
    let mut pairs: Vec<(&HeldFrame, image::RgbImage)> = held
        .frames()
        .iter()
        .filter_map(|f| Some((f, crate::synth::clean_truth_frame(truth_dir, f.index, intr.width, intr.height)?)))
        .collect();
    // tile by tile, as the evaluation (the keyframes below too): each frozen tile is loaded once
    // per pass over the frames
    pairs.sort_by_key(|(f, _)| model.core_tile_of_view(&f.pose));
    if pairs.is_empty() {
        return Ok(None);
    }
    for sub in ["restored", "confidence", "water_free", "truth"] {
        std::fs::create_dir_all(holdout_dir.join(sub))
            .with_context(|| format!("creating {}", holdout_dir.display()))?;
    }
    fn raw_of(f: &HeldFrame) -> &[u8] {
        f.raw.as_ref().unwrap_or(&f.image).as_raw()
    }
    let mut fit = uw_metrics::ChannelAffineFit::default();
    for (f, truth) in &pairs {
        fit.add(raw_of(f), truth.as_raw(), w, h)?;
    }
    let oracle_affine = fit.solve();
    let mut kinds: Vec<(&str, Vec<Scores>)> = vec![("raw", vec![]), ("oracle affine (raw)", vec![])];
    if enhanced {
        kinds.push(("enhanced", vec![]));
    }
    kinds.push(("restored", vec![]));
    kinds.push(("water-free render", vec![]));
    kinds.push(("water-free render (NeRF medium)", vec![]));
    // the water, fitted to the keyframes (with tiles, the current tile's) and the held-out frames,
    // each frame's depth from the tile it looks at
    let mut fit_frames = Vec::new();
    let mut gray = Vec::new();
    let same_camera: Vec<&uw_nerf::trainer::Keyframe> =
        model.trainer().keyframes().iter().filter(|k| k.intrinsics == *intr).collect();
    // within the fit's frame limit, the keyframes evenly thinned
    let room = crate::restore::FIT_MAX_FRAMES.saturating_sub(pairs.len()).max(1);
    let mut keyframes: Vec<(Vec<u8>, Isometry3<f64>, Isometry3<f64>)> = same_camera
        .iter()
        .step_by(same_camera.len().div_ceil(room).max(1))
        .map(|k| (k.rgb.clone(), k.pose, k.corrected_pose()))
        .collect();
    keyframes.sort_by_key(|(_, odometry, _)| model.core_tile_of_view(odometry));
    // a keyframe's corrected pose, or a held-out frame's stamp: its pose is the one the system
    // has, odometry corrected by the tile the frame looks at
    let keyframes = keyframes.into_iter().map(|(rgb, odometry, pose)| (rgb, odometry, Ok::<_, u64>(pose)));
    let held = pairs.iter().map(|(f, _)| (f.image.as_raw().clone(), f.pose, Err(f.stamp_ns)));
    for (k, (rgb, odometry, pose)) in keyframes.chain(held).enumerate() {
        let trainer = model.view_trainer(&odometry)?.trainer;
        let pose = pose.unwrap_or_else(|stamp| trainer.corrected_pose(&odometry, Some(stamp)));
        let depth = trainer.surface_depth(&pose, intr, RestoreOptions::default().depth_scale)?;
        let sharpness = uw_keyframe::sharpness::sharpness(&rgb, w, h, &mut gray);
        fit_frames.push(crate::restore::FitFrame { index: k, sharpness, rgb, depth, pose });
    }
    let held_slot = fit_frames.len() - pairs.len();
    let frames_water = crate::restore::fit_frames_water(
        model.trainer(),
        &fit_frames,
        intr,
        uw_water::fit::DEFAULT_MIN_DEPTH_AGREEMENT,
    );
    drop(fit_frames);
    let far = model.trainer().config().march.far_m as f32;
    // a view's water: the fit with the view's gain in it, else the NeRF's own
    let water_of =
        |slot: Option<usize>, view: FitView| match (&frames_water.fit, frames_water.gain(slot, view, intr, far)) {
            (Some(fit), Some(gain)) => RestoreWater::Fitted { fit, gain },
            _ => RestoreWater::Model,
        };
    let (mut pixels, mut no_surface, mut clamped) = (0usize, 0usize, 0usize);
    let mut confidence = uw_water::ConfidenceMean::default();
    let mut corrected = Vec::new();
    for (slot, (f, truth)) in pairs.iter().enumerate() {
        if interrupt.load(Ordering::Relaxed) {
            break;
        }
        let t = truth.as_raw();
        let name = format!("frame_{:04}.png", f.index);
        let trainer = model.view_trainer(&f.pose)?.trainer;
        let pose = trainer.corrected_pose(&f.pose, Some(f.stamp_ns));
        // the render through the NeRF's water, and its depth (the same in either view)
        let (rendered, depth) = match finals.remove(&f.index) {
            Some((rgb, depth)) if depth.width == intr.width && depth.height == intr.height => (rgb, depth),
            _ => {
                let r = trainer.render_view(&pose, intr, uw_nerf::MediumView::WithWater)?;
                (r.to_rgb8(), DepthImage::of(&r))
            }
        };
        let view = FitView { rgb: f.image.as_raw(), depth: &depth, pose };
        let water = water_of(Some(held_slot + slot), view);
        let options = RestoreOptions::default();
        let restored = match trainer.restore_through(f.image.as_raw(), &pose, intr, &depth, water, &options) {
            Ok(r) => r,
            Err(e @ uw_water::WaterError::BadRequest(_)) => {
                log::warn!("held-out frame {}: {e}; left out of the restoration scores", f.index);
                continue;
            }
            Err(e) => return Err(e.into()),
        };
        // the water-free render: the render with the fitted water taken out (its own gain in
        // that water), the NeRF's water where there is no fit; a render with nothing to restore
        // (one colour) is the object field's color
        let render_view = FitView { rgb: &rendered, depth: &depth, pose };
        let nerf_medium = trainer.render_view(&pose, intr, uw_nerf::MediumView::WaterFree)?.to_rgb8();
        let water_free =
            match trainer.restore_through(&rendered, &pose, intr, &depth, water_of(None, render_view), &options) {
                Ok(r) => r.rgb,
                Err(uw_water::WaterError::BadRequest(_)) => nerf_medium.clone(),
                Err(e) => return Err(e.into()),
            };
        pixels += w * h;
        no_surface += restored.no_surface;
        clamped += restored.clamped;
        confidence.add(&restored);
        uw_metrics::apply_channel_affine(raw_of(f), &oracle_affine, &mut corrected);
        let mut next = kinds.iter_mut();
        let mut push = |img: &[u8]| -> anyhow::Result<()> {
            next.next().context("score kinds")?.1.push(score(img, t, w, h)?);
            Ok(())
        };
        push(raw_of(f))?;
        push(&corrected)?;
        if enhanced {
            push(f.image.as_raw())?;
        }
        push(&restored.rgb)?;
        push(&water_free)?;
        push(&nerf_medium)?;
        let confidence =
            image::GrayImage::from_raw(intr.width, intr.height, restored.confidence).context("confidence size")?;
        crate::frames::write_png(&holdout_dir.join("confidence").join(&name), &confidence)?;
        let entity = format!("nerf/holdout/frame_{:04}", f.index);
        for (sub, rgb) in [("restored", restored.rgb), ("water_free", water_free)] {
            let img = image::RgbImage::from_raw(intr.width, intr.height, rgb).context("image size")?;
            crate::frames::write_png(&holdout_dir.join(sub).join(&name), &img)?;
            recorder.image(&format!("{entity}/{sub}"), f.stamp_ns, &img);
        }
        crate::frames::write_png(&holdout_dir.join("truth").join(&name), truth)?;
        recorder.image(&format!("{entity}/truth"), f.stamp_ns, truth);
    }
    if kinds[0].1.is_empty() {
        return Ok(None); // interrupted before the first frame
    }
    let (seconds, step) = (clock.seconds, model.steps(clock.steps));
    let report = RestorationReport {
        frames: kinds[0].1.len(),
        restored_from: if enhanced { "enhanced" } else { "raw" }.into(),
        scores: kinds.iter().map(|(name, s)| EvalRow::mean(name, seconds, step, s)).collect(),
        oracle_affine,
        no_surface_fraction: no_surface as f64 / pixels.max(1) as f64,
        clamped_fraction: clamped as f64 / pixels.max(1) as f64,
        mean_confidence: confidence.mean(),
        water: frames_water.report,
    };
    Ok(Some((report, frames_water.fit)))
}

/// The water parameters of a synthetic dive's `dive.json`, when there is one.
pub(super) fn true_water(dive_json: &std::path::Path) -> Option<uw_nerf::WaterEstimate> {
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(dive_json).ok()?).ok()?;
    let w = &v["config"]["water"];
    let three = |key: &str| -> Option<[f64; 3]> {
        let a = w[key].as_array()?;
        Some([a.first()?.as_f64()?, a.get(1)?.as_f64()?, a.get(2)?.as_f64()?])
    };
    Some(uw_nerf::WaterEstimate {
        attenuation: three("beta_d")?,
        backscatter: three("beta_b")?,
        color: three("veiling_light")?,
    })
}
