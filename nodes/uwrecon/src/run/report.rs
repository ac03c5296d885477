//! `uwrecon run`'s report: `report.json` (these types, serialized), `report.md` and the summary
//! printed at the end.

use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;

use uw_session::evaluation::EvalRow;

/// Image quality of one kind of frame (means over the scored frames).
#[derive(Debug, Clone, Default, Serialize)]
pub struct ImageScores {
    /// UCIQE.
    pub uciqe: f64,
    /// UIQM.
    pub uiqm: f64,
    /// Flicker over every frame, gray levels.
    pub flicker: f64,
    /// SSIM against the water-free ground truth (synthetic dives).
    pub ssim_vs_truth: Option<f64>,
    /// PSNR against the water-free ground truth, dB.
    pub psnr_vs_truth: Option<f64>,
}

/// The enhancement stage against the raw frames and CLAHE alone.
#[derive(Debug, Clone, Default, Serialize)]
pub struct EnhancementReport {
    /// Frames whose UCIQE/UIQM (and truth scores) were computed.
    pub frames_scored: usize,
    /// Raw frames.
    pub raw: ImageScores,
    /// CLAHE alone (stateless, on lightness, the configured tiles and clip).
    pub clahe: ImageScores,
    /// The full enhancement (absent with `--no-enhance`).
    pub enhanced: Option<ImageScores>,
    /// Scene cuts (temporal state restarted).
    pub scene_cuts: usize,
    /// Ground-truth folder used.
    pub truth: Option<String>,
}

/// Frame counts.
#[derive(Debug, Clone, Default, Serialize)]
pub struct FrameCounts {
    /// Image messages.
    pub images: usize,
    /// Not decodable.
    pub undecodable: usize,
    /// Without a pose (outside the odometry or across a gap).
    pub no_pose: usize,
    /// Of another size than the camera info.
    pub wrong_size: usize,
    /// Decoded with a pose.
    pub posed: usize,
    /// Held out for evaluation (kept after thinning).
    pub held_out: usize,
}

/// Keyframe selection.
#[derive(Debug, Clone, Default, Serialize)]
pub struct KeyframeReport {
    /// Keyframes selected (written to `keyframes/`).
    pub selected: usize,
    /// Verdicts on the offered frames.
    pub verdicts: BTreeMap<String, usize>,
    /// Keyframes in the model at the end.
    pub in_model: usize,
    /// Keyframes evicted at the cap.
    pub evicted: u64,
}

/// The NeRF.
#[derive(Debug, Clone, Default, Serialize)]
pub struct NerfReport {
    /// Backend and device.
    pub backend: String,
    /// Steps done.
    pub steps: u64,
    /// Steps done while the bag streamed in.
    pub live_steps: u64,
    /// Seconds of training in all.
    pub train_seconds: f64,
    /// Samples through the network per second of training.
    pub samples_per_second: f64,
    /// Steps skipped for a non-finite loss.
    pub skipped_steps: u64,
    /// Training rays the GPU backend left out of their steps (their samples did not fit its
    /// buffers, which then grew); 0 on the CPU.
    pub dropped_rays: u64,
    /// Occupied occupancy cells at the end, of all cells.
    pub occupied_cells: usize,
    /// All occupancy cells.
    pub cells: usize,
    /// Held-out evaluations: the trivial baselines first, then the NeRF over training time.
    pub eval: Vec<EvalRow>,
    /// The fitted water (zero coefficients with `medium: false`).
    pub water: uw_nerf::WaterEstimate,
    /// The true water of a synthetic dive (its `NAME.gt/dive.json`: attenuation β_d,
    /// backscatter β_b, veiling light B∞), beside the fitted one.
    pub true_water: Option<uw_nerf::WaterEstimate>,
    /// The water the model started from (`--start-water`).
    pub start_water: Option<uw_nerf::WaterEstimate>,
    /// The water fitted to the keyframes and fed back into the model (`--water-feedback`).
    pub water_feedback: Vec<uw_session::water_feedback::FedBack>,
    /// Pose refinement (`--refine-poses`).
    pub poses: PoseReport,
    /// On a synthetic dive: the held-out renders' surface at the true poses against the true
    /// depth.
    pub surface: Option<super::SurfaceReport>,
    /// The tiles, when the survey left its first one (the other figures here are the current
    /// tile's).
    pub tiles: Option<TilesReport>,
    /// Where training stood after each minute of training, and at the end: a long survey's
    /// step rate and memory over time.
    pub progress: Vec<ProgressPoint>,
    /// The held-out frames of the dive's start, scored when the stream passed each
    /// `--eval-at-bag` time and again at the end.
    pub recall: Vec<RecallReport>,
}

/// The held-out frames seen up to one bag time, scored then and at the end of the run.
#[derive(Debug, Clone, Serialize)]
pub struct RecallReport {
    /// Bag seconds from the first image.
    pub bag_seconds: f64,
    /// The frames (their numbers in the stream).
    pub frames: Vec<usize>,
    /// Their scores when the stream passed `bag_seconds`.
    pub then: EvalRow,
    /// Their scores at the end.
    pub at_end: EvalRow,
}

/// The recall lines of the summary (empty without `--eval-at-bag`).
fn recall_lines(points: &[RecallReport]) -> String {
    let mut s = String::new();
    for p in points {
        s += &format!(
            "held-out frames of the first {} s ({}): cSNR {:.2} dB then (step {}), {:.2} dB at the end (step {})\n",
            p.bag_seconds,
            p.frames.len(),
            p.then.csnr_db,
            p.then.step,
            p.at_end.csnr_db,
            p.at_end.step
        );
    }
    s
}

/// Where training stood at one point of a run.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct ProgressPoint {
    /// Seconds since the run started (the stream, tile loads and evaluations included).
    pub wall_seconds: f64,
    /// Seconds of training so far.
    pub train_seconds: f64,
    /// Training steps so far.
    pub steps: u64,
    /// Resident memory then, MiB.
    pub rss_mib: f64,
}

/// The survey's tiles at the end of a run.
#[derive(Debug, Clone, Default, Serialize)]
pub struct TilesReport {
    /// Tiles made.
    pub tiles: usize,
    /// Of them, in memory at the end.
    pub in_memory: usize,
    /// Most of them in memory at once during the run (the budget, `max_active_tiles`, bounds it).
    pub most_in_memory: usize,
    /// The tile trained last, `(x, y)`.
    pub current: [i32; 2],
    /// Side of a tile, metres.
    pub tile_m: f64,
    /// The tile folder.
    pub folder: String,
    /// Tiles read back from disk during the run (a view, a return or an evaluation).
    pub loads: u64,
    /// Tiles written to disk and dropped from memory during the run.
    pub freezes: u64,
}

/// The tiles line of the summary (empty without tiles).
fn tiles_line(t: &Option<TilesReport>) -> String {
    match t {
        Some(t) => format!(
            "tiles: {} of {} m ({} in memory at the end, at most {} at once, {} freezes, {} loads), the last trained ({}, {}), in {}\n",
            t.tiles, t.tile_m, t.in_memory, t.most_in_memory, t.freezes, t.loads, t.current[0], t.current[1], t.folder
        ),
        None => String::new(),
    }
}

/// What pose refinement did to the keyframes' poses.
#[derive(Debug, Clone, Default, Serialize)]
pub struct PoseReport {
    /// Whether the poses were refined.
    pub refined: bool,
    /// Sizes of the keyframes' corrections.
    pub corrections: uw_nerf::poses::CorrectionSizes,
    /// Updates skipped and keyframes dropped.
    pub counters: uw_nerf::poses::PoseCounters,
    /// On a synthetic dive: the keyframes' camera trajectory error as odometry gave it.
    pub odometry_error: Option<uw_session::trajectory::TrajectoryError>,
    /// On a synthetic dive: the same after refinement.
    pub refined_error: Option<uw_session::trajectory::TrajectoryError>,
}

/// The water taken out, scored against a synthetic dive's water-free truth (its
/// `NAME.gt/clean/`) at the held-out frames: the frames as they came, the best global
/// per-channel affine correction of the raw frames to the truth (an oracle: it is fitted on
/// the truth itself), the enhanced frames, the frames restored with the NeRF's depth and fitted
/// medium, and the water-free renders at their poses: the render through the NeRF's water with
/// the fitted water taken out (as a frame is restored; the NeRF's own water where no fit is
/// trusted), and beside it the object field's own color (the NeRF's medium left out).
#[derive(Debug, Clone, Default, Serialize)]
pub struct RestorationReport {
    /// Held-out frames with a truth image, scored.
    pub frames: usize,
    /// Which frames were restored: those the NeRF trained on (`enhanced` or `raw`).
    pub restored_from: String,
    /// Scores against the truth (`method`: `raw`, `oracle affine (raw)`, `enhanced`,
    /// `restored`, `water-free render`, `water-free render (NeRF medium)`;
    /// `csnr_exposure_fitted_db` as in the held-out table).
    pub scores: Vec<EvalRow>,
    /// The oracle's per-channel `[gain, offset]` (R, G, B; offset in gray levels).
    pub oracle_affine: [[f64; 2]; 3],
    /// Share of the restored pixels whose ray met no surface within `far_m` (black).
    pub no_surface_fraction: f64,
    /// Share of the restored pixels with a channel clamped to [0, 1].
    pub clamped_fraction: f64,
    /// Mean confidence of each channel's restoration (R, G, B) over the restored pixels with a
    /// surface, in [0, 1] ([`uw_water::Restored::channel_confidence`]; `renders/holdout/confidence/`
    /// has each pixel's).
    pub mean_confidence: [f32; 3],
    /// The water the frames were restored through: fitted to the keyframes and the held-out
    /// frames ([`crate::restore::fit_frames_water`]), or the NeRF's own when the fit failed.
    pub water: crate::restore::WaterReport,
}

/// Wall time of each stage, seconds.
#[derive(Debug, Clone, Default, Serialize)]
pub struct StageTimes {
    /// Odometry, transforms, intrinsics.
    pub navigation: f64,
    /// Image decoding.
    pub decode: f64,
    /// Enhancement.
    pub enhance: f64,
    /// Enhancement metrics (CLAHE baseline, UCIQE, UIQM, truth).
    pub enhance_metrics: f64,
    /// Sharpness and selection.
    pub keyframes: f64,
    /// Training while the bag streamed in.
    pub train_live: f64,
    /// Training after the bag.
    pub train: f64,
    /// Held-out renders and scores (restoration scores included).
    pub evaluate: f64,
    /// Fly-through renders.
    pub flythrough: f64,
    /// Recording, images and checkpoints written.
    pub output: f64,
    /// The whole run.
    pub total: f64,
}

/// `report.json`.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RunReport {
    /// The bag.
    pub bag: String,
    /// Image topic used.
    pub image_topic: String,
    /// Frames enhanced before selection and training.
    pub enhanced: bool,
    /// Stopped early (Ctrl-C): the model and report hold what was done.
    pub interrupted: bool,
    /// Frames.
    pub frames: FrameCounts,
    /// Enhancement quality.
    pub enhancement: EnhancementReport,
    /// Keyframes.
    pub keyframes: KeyframeReport,
    /// NeRF.
    pub nerf: NerfReport,
    /// Restoration against the ground truth (synthetic dives with held-out frames only).
    pub restoration: Option<RestorationReport>,
    /// Stage times, seconds.
    pub timings_s: StageTimes,
    /// Peak resident memory, MiB (Linux; 0 elsewhere).
    pub peak_rss_mib: f64,
    /// The rerun recording written (none with `--no-recording`).
    pub recording: Option<String>,
}

/// Writes `report.json` and `report.md` (atomically).
pub fn write_report(out: &Path, report: &RunReport) -> anyhow::Result<()> {
    uw_common::write_atomic(&out.join("report.json"), serde_json::to_string_pretty(report)?.as_bytes())?;
    uw_common::write_atomic(&out.join("report.md"), render_markdown(report).as_bytes())?;
    Ok(())
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map(|v| format!("{v:.digits$}")).unwrap_or_else(|| "–".into())
}

/// `report.md`.
pub fn render_markdown(r: &RunReport) -> String {
    let mut s = format!("# uwrecon run: {}\n\n", r.bag);
    if r.interrupted {
        s += "**Interrupted**: the model and this report hold the work done until then.\n\n";
    }
    s += &format!(
        "Image topic `{}`; frames {}enhanced; NeRF backend {}.\n\n",
        r.image_topic,
        if r.enhanced { "" } else { "not " },
        r.nerf.backend
    );
    let f = &r.frames;
    s += "## Frames\n\n| images | posed | held out | without pose | undecodable | wrong size |\n|---|---|---|---|---|---|\n";
    s += &format!(
        "| {} | {} | {} | {} | {} | {} |\n\n",
        f.images, f.posed, f.held_out, f.no_pose, f.undecodable, f.wrong_size
    );
    let e = &r.enhancement;
    s += &format!(
        "## Enhancement\n\n{} frames scored (flicker over all), {} scene cuts{}.\n\n",
        e.frames_scored,
        e.scene_cuts,
        e.truth.as_ref().map(|t| format!("; ground truth {t}")).unwrap_or_default()
    );
    s += "| frames | UCIQE | UIQM | flicker | SSIM vs truth | PSNR vs truth dB |\n|---|---|---|---|---|---|\n";
    let mut rows = vec![("raw", &e.raw), ("CLAHE alone", &e.clahe)];
    if let Some(en) = &e.enhanced {
        rows.push(("enhanced", en));
    }
    for (name, x) in rows {
        s += &format!(
            "| {name} | {:.4} | {:.3} | {:.3} | {} | {} |\n",
            x.uciqe,
            x.uiqm,
            x.flicker,
            opt(x.ssim_vs_truth, 4),
            opt(x.psnr_vs_truth, 2)
        );
    }
    let k = &r.keyframes;
    s += &format!(
        "\n## Keyframes\n\n{} selected, {} in the model at the end ({} evicted). Verdicts: {}.\n\n",
        k.selected,
        k.in_model,
        k.evicted,
        k.verdicts.iter().map(|(v, n)| format!("{v} {n}")).collect::<Vec<_>>().join(", ")
    );
    let n = &r.nerf;
    s += &format!(
        "## NeRF\n\n{} steps ({} while the bag streamed in) in {:.1} s of training, {:.0} samples/s, {} skipped; {} of {} occupancy cells occupied.\n\n",
        n.steps, n.live_steps, n.train_seconds, n.samples_per_second, n.skipped_steps, n.occupied_cells, n.cells
    );
    s += "Held-out frames (docs/evaluation.md; the trivial baselines first; exposure-fitted: each frame's exposure fitted on its left half, the right half scored):\n\n| method | train s | step | frames | cSNR dB | PSNR dB | SSIM | cSNR exposure-fitted dB |\n|---|---|---|---|---|---|---|---|\n";
    for row in &n.eval {
        s += &format!(
            "| {} | {:.1} | {} | {} | {:.2} | {:.2} | {:.4} | {:.2} |\n",
            row.method,
            row.train_seconds,
            row.step,
            row.frames,
            row.csnr_db,
            row.psnr_db,
            row.ssim,
            row.csnr_exposure_fitted_db
        );
    }
    let fmt3 = |v: &[f64; 3]| format!("{:.3} / {:.3} / {:.3}", v[0], v[1], v[2]);
    s += "\nWater (per channel R / G / B):\n\n| | attenuation /m | backscatter /m | color |\n|---|---|---|---|\n";
    let rows = std::iter::once(("fitted", &n.water)).chain(n.true_water.as_ref().map(|t| ("true (dive.json)", t)));
    for (name, w) in rows {
        s += &format!("| {name} | {} | {} | {} |\n", fmt3(&w.attenuation), fmt3(&w.backscatter), fmt3(&w.color));
    }
    let poses = pose_lines(&n.poses);
    if n.tiles.is_some() {
        s += &format!("\n{}", tiles_line(&n.tiles));
    }
    if !n.recall.is_empty() {
        s += &format!("\n{}", recall_lines(&n.recall));
    }
    if !poses.is_empty() {
        s += &format!("\n## Poses\n{poses}");
    }
    if let Some(x) = &r.restoration {
        s += &format!(
            "\n## Restoration against the ground truth\n\n{} held-out frames, the {} frames restored ({:.1} % of their pixels without a surface within `far_m`, black; {:.1} % clamped; mean confidence R, G, B {:.3?}). The oracle affine is the best global per-channel gain and offset of the raw frames to the truth itself (R, G, B: {}), which bounds any global color correction.\n\n| frames | cSNR dB | PSNR dB | SSIM |\n|---|---|---|---|\n",
            x.frames,
            x.restored_from,
            100.0 * x.no_surface_fraction,
            100.0 * x.clamped_fraction,
            x.mean_confidence,
            x.oracle_affine.iter().map(|[g, o]| format!("{g:.3}·x{o:+.1}")).collect::<Vec<_>>().join(", ")
        );
        for row in &x.scores {
            s += &format!("| {} | {:.2} | {:.2} | {:.4} |\n", row.method, row.csnr_db, row.psnr_db, row.ssim);
        }
        s += &format!("\n{}\n", restoration_water_line(&x.water));
        if r.enhanced {
            s += "\nThe NeRF trained on enhanced frames, so its medium is the water the enhancement left, not the water of the raw frames: restoration is meant for a model trained on the raw frames (`--no-enhance`).\n";
        }
    }
    let t = &r.timings_s;
    s += "\n## Timings (s)\n\n| navigation | decode | enhance | enhancement metrics | keyframes | train (live) | train | evaluate | fly-through | output | total |\n|---|---|---|---|---|---|---|---|---|---|---|\n";
    s += &format!(
        "| {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.1} | {:.1} | {:.1} | {:.1} | {:.2} | {:.1} |\n\n",
        t.navigation,
        t.decode,
        t.enhance,
        t.enhance_metrics,
        t.keyframes,
        t.train_live,
        t.train,
        t.evaluate,
        t.flythrough,
        t.output,
        t.total
    );
    s += &format!("Peak memory (RSS): {:.0} MiB.\n\n", r.peak_rss_mib);
    s += "## Files\n\n- `model/checkpoint.uwnerf`: the NeRF (`uwrecon render --model model`, `uwrecon export --model model`)\n- `keyframes/`: nerfstudio dataset of the keyframes\n- `renders/holdout/`: held-out frames (`images/`, `transforms.json`), their renders (`render/`, `depth/` in mm) and side by side (`compare/`)\n- `renders/holdout/restored/`, `confidence/`, `water_free/`, `truth/` (synthetic dives): the held-out frames restored and each pixel's confidence (255 restored, 0 the observed frame kept), the water-free renders at their poses, and the truth they are scored against\n- `model/water.json`: the water fitted there, which `uwrecon render --medium off` takes out of its renders\n- `renders/flythrough/`: renders along the trajectory\n- `recording.rrd`: `rerun recording.rrd`\n";
    s
}

/// One line on the water frames were restored through.
fn restoration_water_line(w: &crate::restore::WaterReport) -> String {
    match &w.fit_failed {
        None if w.source == crate::restore::WaterSource::Fit => {
            let bound: Vec<&str> = ["red", "green", "blue"]
                .into_iter()
                .zip(w.fit_channels.iter().flatten())
                .filter_map(|(name, c)| c.veil_at_bound.then_some(name))
                .collect();
            let bound = if bound.is_empty() {
                String::new()
            } else {
                format!("; veiling light at its bound in {}: trusted within the ranges seen only", bound.join(", "))
            };
            format!(
                "restored through the water fitted to {} frames ({} surface points, depth agreement {:.0} %, {}, rms {:.4?}, ranges seen {:.1}-{:.1} m): attenuation {:.3?} /m, backscatter {:.3?} /m, veiling light {:.3?}{bound}",
                w.fit_frames,
                w.fit_points,
                100.0 * w.fit_depth_agreement,
                uw_water::fit::held_out_summary(w.fit_held_out.as_ref()),
                w.fit_rms,
                w.fit_ranges_seen_m[0],
                w.fit_ranges_seen_m[1],
                w.attenuation,
                w.backscatter,
                w.color
            )
        }
        failed => format!(
            "restored through the NeRF's own water{}{}",
            failed.as_ref().map(|e| format!(" (no fit used: {e})")).unwrap_or_default(),
            w.refused_fit()
                .zip(w.fit_channels.as_ref())
                .map(|(f, c)| format!(
                    "; {f}: attenuation {:.3?} /m, backscatter {:.3?} /m, veiling light {:.3?}",
                    c.map(|c| c.attenuation),
                    c.map(|c| c.backscatter),
                    c.map(|c| c.veiling_light)
                ))
                .unwrap_or_default()
        ),
    }
}

/// The summary table printed at the end of a run.
pub fn render_summary(r: &RunReport, out: &Path) -> String {
    let t = &r.timings_s;
    let mut s = String::from("\nstage               seconds\n");
    for (name, v) in [
        ("navigation", t.navigation),
        ("decode", t.decode),
        ("enhance", t.enhance),
        ("enhance metrics", t.enhance_metrics),
        ("keyframes", t.keyframes),
        ("train (live)", t.train_live),
        ("train", t.train),
        ("evaluate", t.evaluate),
        ("fly-through", t.flythrough),
        ("output", t.output),
        ("total", t.total),
    ] {
        s += &format!("{name:<18} {v:>8.1}\n");
    }
    s += &format!(
        "\n{} frames ({} posed, {} held out), {} keyframes, {} steps on {}, peak RSS {:.0} MiB\n\n",
        r.frames.images,
        r.frames.posed,
        r.frames.held_out,
        r.keyframes.selected,
        r.nerf.steps,
        r.nerf.backend,
        r.peak_rss_mib
    );
    s += &uw_session::evaluation::EvalRow::table(&r.nerf.eval);
    let w = &r.nerf.water;
    s += &format!(
        "\nwater fitted: attenuation {:.3?} /m, backscatter {:.3?} /m, color {:.3?}\n",
        w.attenuation, w.backscatter, w.color
    );
    if let Some(t) = &r.nerf.true_water {
        s += &format!(
            "water true:   attenuation {:.3?} /m, backscatter {:.3?} /m, color {:.3?}\n",
            t.attenuation, t.backscatter, t.color
        );
    }
    if let Some(x) = &r.nerf.surface {
        s += &super::surface::summary_line(x);
    }
    s += &tiles_line(&r.nerf.tiles);
    s += &recall_lines(&r.nerf.recall);
    s += &pose_lines(&r.nerf.poses);
    if let Some(x) = &r.restoration {
        s += &format!(
            "\nrestoration against the ground truth ({} held-out frames, {} frames restored):\n",
            x.frames, x.restored_from
        );
        s += &format!("  {}\n", restoration_water_line(&x.water));
        for row in &x.scores {
            s += &format!(
                "  {:<20} cSNR {:>6.2} dB  PSNR {:>6.2} dB  SSIM {:.4}\n",
                row.method, row.csnr_db, row.psnr_db, row.ssim
            );
        }
    }
    s += &format!("\nreport: {}\n", out.join("report.md").display());
    if let Some(rrd) = &r.recording {
        s += &format!("view:   rerun {rrd}\n");
    }
    s
}

/// The pose refinement lines of the summary: the corrections and, on a synthetic dive, the
/// keyframes' trajectory error before and after.
fn pose_lines(p: &PoseReport) -> String {
    let mut s = String::new();
    if p.refined {
        let c = &p.corrections;
        s += &format!(
            "\npose corrections ({} keyframes, {} with an odometry covariance): translation mean {:.3} m, max {:.3} m; \
             rotation mean {:.2}°, max {:.2}°\n",
            c.keyframes,
            c.with_covariance,
            c.mean_translation_m,
            c.max_translation_m,
            c.mean_rotation_deg,
            c.max_rotation_deg
        );
        let n = &p.counters;
        s += &format!(
            "loop constraints: {} held; registrations {} accepted, {} refused\n",
            c.loops, n.loop_registrations, n.loop_refusals
        );
    }
    let line = |name: &str, e: &Option<uw_session::trajectory::TrajectoryError>| match e {
        Some(e) => {
            let relative: String = e
                .relative
                .iter()
                .map(|r| format!(", {} apart {:.1} cm {:.2}°", r.lag, 100.0 * r.median_m, r.median_deg))
                .collect();
            format!(
                "keyframe trajectory {name}: ATE {:.3} m (max {:.3} m), rotation {:.2}°, before alignment {:.3} m; relative error{relative}\n",
                e.ate_m, e.max_m, e.rotation_deg, e.unaligned_m
            )
        }
        None => String::new(),
    };
    s += &line("odometry", &p.odometry_error);
    if p.refined {
        s += &line("refined ", &p.refined_error);
    }
    s
}
