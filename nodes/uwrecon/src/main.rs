//! `uwrecon`: underwater 3-D reconstruction from dive logs. Run `uwrecon --help`.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Parser, Subcommand};
use uw_nerf::BackendChoice;
use uwrecon::synth::write_dive;

mod synth_args;
use synth_args::{SynthArgs, synth_config};

#[derive(Parser, Debug)]
#[command(name = "uwrecon", version, about = "Underwater 3-D reconstruction from ROS 2 dive logs (MCAP bags)")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// Whether renders show the water.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
enum Medium {
    /// Through the water.
    On,
    /// Water-free.
    Off,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// The whole chain on a dive log: decode, enhance, select keyframes with poses, train the
    /// NeRF incrementally in bag order and on until the budget is spent; writes OUT/model,
    /// OUT/keyframes (nerfstudio), OUT/renders, OUT/report.json, OUT/report.md and
    /// OUT/recording.rrd (rerun).
    Run(RunArgs),
    /// Write a deterministic synthetic dive (MCAP bag) and its ground truth (NAME.gt/ beside it).
    Synth(SynthArgs),
    /// Show topics, types, message counts, duration and rates of a bag (like `ros2 bag info`).
    Info {
        /// The bag (.mcap).
        bag: PathBuf,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Decode every image message of a bag to DIR/frame_%04d.png (RGB, log-time order).
    Frames {
        /// The bag (.mcap).
        bag: PathBuf,
        /// Output folder (created if missing).
        #[arg(long)]
        out: PathBuf,
        /// Image topic (sensor_msgs/Image or CompressedImage); default: the bag's only image topic.
        #[arg(long)]
        topic: Option<String>,
    },
    /// Enhance every frame of a bag (or of a folder of frames) to DIR/frame_%04d.png: color
    /// correction, CLAHE, Bayesian Retinex, temporally consistent across frames.
    Enhance {
        /// A bag (.mcap) or a folder of .png/.jpg frames (e.g. from `uwrecon frames`).
        input: PathBuf,
        /// Output folder (created if missing).
        #[arg(long)]
        out: PathBuf,
        /// Image topic of a bag; default: the bag's only image topic.
        #[arg(long)]
        topic: Option<String>,
        /// YAML with the enhancement parameters (a ROS 2 params file for enhance_node, or an
        /// `enhance:` section); defaults are documented in launch_scripts/params/enhance.yaml.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Enhance each frame on its own (no temporal state).
        #[arg(long)]
        per_frame: bool,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Select keyframes of a bag (poses from /odom and /tf_static, Laplacian sharpness) and
    /// write them as a nerfstudio dataset: DIR/images/*.png and DIR/transforms.json.
    Keyframes {
        /// The bag (.mcap).
        bag: PathBuf,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Image topic; default: the bag's only image topic.
        #[arg(long)]
        topic: Option<String>,
        /// Select on the raw frames instead of enhanced ones.
        #[arg(long)]
        no_enhance: bool,
        /// Minimum camera displacement between keyframes, metres.
        #[arg(long, default_value_t = 0.1)]
        min_translation: f64,
        /// Minimum viewing-axis rotation between keyframes, degrees.
        #[arg(long, default_value_t = 5.0)]
        min_rotation_deg: f64,
        /// Most keyframes.
        #[arg(long, default_value_t = 1000)]
        max_keyframes: usize,
        /// Write every frame that has a pose (no selection): a dense dataset, e.g. to evaluate a
        /// NeRF on held-out frames with `uwrecon train --holdout 8`.
        #[arg(long)]
        all_frames: bool,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Train the NeRF on a nerfstudio dataset (DATASET/transforms.json + images, e.g. from
    /// `uwrecon keyframes`) and write MODEL/checkpoint.uwnerf and MODEL/eval.json.
    Train(TrainArgs),
    /// Render every frame of a nerfstudio transforms.json with a trained model to
    /// OUT/<basename of file_path>.png (OpenGL camera axes, poses in odom).
    Render {
        /// Model folder (or its checkpoint.uwnerf).
        #[arg(long)]
        model: PathBuf,
        /// The transforms.json with the poses and intrinsics to render.
        #[arg(long)]
        transforms: PathBuf,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Also write OUT/depth/<name>.png: 16-bit depth along the optical axis, millimetres
        /// (0 = nothing within the visibility range).
        #[arg(long)]
        depth: bool,
        /// Render at this fraction of the resolution (fast previews), in (0, 1].
        #[arg(long, default_value_t = 1.0)]
        scale: f64,
        /// `on`: the scene through the water, as the camera sees it; `off`: the water-free
        /// scene: the render through the water with the water the session fitted taken out
        /// (MODEL/water.json, or --water; as `uwrecon restore` restores a frame, each pixel's
        /// confidence in OUT/confidence/), or without such a file the color of the NeRF's
        /// object field (no attenuation and backscatter, divided by its opacity along the
        /// ray). Black where no surface is within the visibility range.
        #[arg(long, value_enum, default_value_t = Medium::On)]
        medium: Medium,
        /// With `--medium off`: the water file to take out (`uwrecon restore` writes
        /// OUT/water.json); default MODEL/water.json when it exists.
        #[arg(long)]
        water: Option<PathBuf>,
        /// NeRF backend: auto (a hardware GPU when there is one, else the CPU), cpu or gpu (any
        /// GPU adapter, software ones such as lavapipe included; an error without one).
        #[arg(long, default_value = "auto", value_parser = parse_backend)]
        backend: BackendChoice,
    },
    /// Restore every frame of a bag (the water taken out) with a trained model:
    /// J = (I/g − B∞·(1 − e^(−β_b·r)))·e^(β_d·r), r the NeRF's distance along each pixel's ray
    /// at the frame's pose, β_d, β_b, B∞ the water (by default fitted to the bag's frames, see
    /// --water), g the frame's exposure gain, then denoised (total variation: e^(β_d·r)
    /// amplifies the sensor noise); writes OUT/frame_%04d.png in bag order (the numbering of
    /// `uwrecon frames`) and each pixel's confidence as OUT/confidence/frame_%04d.png (255
    /// restored, 0 the observed frame kept: the gain e^(β_d·r) is bounded by --max-gain).
    /// Frames without a pose are skipped, frames of one colour or with a channel all zero
    /// refused; pixels with no surface within the visibility range are black, and a frame
    /// with no surface at all passes through unchanged. The raw frames are restored: use a
    /// model trained on them (`uwrecon run --no-enhance`); one trained on enhanced frames has
    /// fitted the water the enhancement left, not the water of the raw frames. With a synthetic
    /// dive's truth beside the bag (NAME.gt/clean/), the raw and restored frames are scored
    /// against it (cSNR, PSNR, SSIM).
    Restore(RestoreArgs),
    /// Write a colored point cloud (binary PLY, odom frame, metres) of a trained NeRF (every
    /// keyframe rendered, each pixel that ends on a surface becomes a point) and/or its
    /// keyframes with their refined poses as a nerfstudio transforms.json.
    Export {
        /// Model folder (or its checkpoint.uwnerf).
        #[arg(long)]
        model: PathBuf,
        /// Output .ply file.
        #[arg(long, required_unless_present = "transforms")]
        ply: Option<PathBuf>,
        /// Output transforms.json: the keyframes' images go to images/ beside it;
        /// transform_matrix is the refined pose, odometry_transform_matrix the pose odometry gave.
        #[arg(long)]
        transforms: Option<PathBuf>,
        /// Render the keyframes at this fraction of their resolution, in (0, 1].
        #[arg(long, default_value_t = 0.25)]
        scale: f64,
        /// NeRF backend: auto (a hardware GPU when there is one, else the CPU), cpu or gpu (any
        /// GPU adapter, software ones such as lavapipe included; an error without one).
        #[arg(long, default_value = "auto", value_parser = parse_backend)]
        backend: BackendChoice,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// The noise-free view of a synthetic dive at the poses of a transforms.json, written to
    /// OUT/<basename of file_path>.png: what a perfect model renders there (no flicker, blur or
    /// sensor noise). With --pose-samples N, its mean over N draws of the dive's odometry noise:
    /// the best any model can predict at a pose known only through that odometry. Score it as a
    /// render: `uwrecon eval OUT --truth DATASET/images`.
    Truth {
        /// The dive's ground-truth folder (NAME.gt, as `synth` writes it) or its bag.
        dive: PathBuf,
        /// The transforms.json with the poses (e.g. the dataset `keyframes --all-frames` wrote).
        #[arg(long)]
        transforms: PathBuf,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Only frames 0, K, 2K, … (those `uwrecon train --holdout K` holds out); 0: every frame.
        #[arg(long, default_value_t = 0)]
        every: usize,
        /// Draws of the odometry noise to average, 0-4096 (0: the pose itself).
        #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u16).range(0..=4096))]
        pose_samples: u16,
    },
    /// Score folders of frames: SSIM, PSNR and contrast SNR against a ground-truth folder
    /// (matched by file name), UCIQE, UIQM and flicker.
    Eval {
        /// Folders of frames to score.
        #[arg(required = true)]
        folders: Vec<PathBuf>,
        /// Ground-truth folder (e.g. NAME.gt/clean of a synthetic dive).
        #[arg(long)]
        truth: Option<PathBuf>,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
}

/// `uwrecon restore`'s arguments.
#[derive(clap::Args, Debug)]
struct RestoreArgs {
    /// The bag (.mcap) the model was trained on.
    bag: PathBuf,
    /// Model folder (or its checkpoint.uwnerf).
    #[arg(long)]
    model: PathBuf,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    /// Image topic (default: the bag's only image topic).
    #[arg(long)]
    topic: Option<String>,
    /// Render the depth at this fraction of the resolution (interpolated to full size),
    /// in (0, 1].
    #[arg(long, default_value_t = 0.5)]
    depth_scale: f64,
    /// Where the water comes from. `fit` (default): fitted to the bag's frames with the
    /// NeRF's depth, each surface point one color from every view that sees it, the
    /// exposure gains from pairs of views that see a point at the same range (up to
    /// 512 MiB of frames, at most 400, evenly spread over the bag, take part; the others
    /// get their gain from the fitted points); falls back to `model`, and says so, when too
    /// few points are seen from several views. `model`: the NeRF's own medium and
    /// direction-dependent water color.
    #[arg(long, default_value = "fit", value_parser = parse_water)]
    water: uwrecon::restore::WaterSource,
    /// A water fit is used only when the NeRF's depth agrees between the frames (within 3 %) at
    /// this share or more of its surface points' projections into other frames, in [0, 1], and
    /// when, fitted to half the frames, it predicts the other half better than the NeRF's own
    /// water. Otherwise the NeRF's own water, and the reason is printed.
    #[arg(long, default_value_t = uw_water::fit::DEFAULT_MIN_DEPTH_AGREEMENT)]
    min_depth_agreement: f32,
    /// With `--water model`: do not divide each frame by its exposure relative to the model
    /// (one gain, fitted by least squares to a render through the water at the frame's pose,
    /// within [1/2, 2]).
    #[arg(long)]
    no_exposure: bool,
    /// Total-variation denoising of the restored frames, weight this many times each
    /// channel's estimated noise, in [0, 20]; 0 turns it off.
    #[arg(long, default_value_t = 2.0)]
    denoise: f32,
    /// Largest gain e^(β_d·r) a channel is restored with, in [1, 1000]: beyond it a pixel is
    /// blended towards the observed frame, fully at twice the gain (the least confident
    /// channel decides), and its confidence says by how much.
    #[arg(long, default_value_t = uw_water::restore::DEFAULT_MAX_GAIN)]
    max_gain: f32,
    /// NeRF backend: auto (a hardware GPU when there is one, else the CPU), cpu or gpu (any
    /// GPU adapter, software ones such as lavapipe included; an error without one).
    #[arg(long, default_value = "auto", value_parser = parse_backend)]
    backend: BackendChoice,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

#[derive(clap::Args, Debug)]
struct TrainArgs {
    /// Dataset folder with transforms.json.
    dataset: PathBuf,
    /// Model folder (created if missing).
    #[arg(long)]
    out: PathBuf,
    /// Seconds of training (evaluation and checkpoints not counted).
    #[arg(long, conflicts_with = "steps")]
    time_budget: Option<f64>,
    /// Training steps instead of a time budget.
    #[arg(long)]
    steps: Option<u64>,
    /// YAML with the NeRF parameters (a `nerf:` section, a nerf_node params file, or the fields
    /// at top level); defaults are documented in launch_scripts/params/nerf.yaml.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Hold out every K-th frame (0, K, 2K, …) and score renders at their poses; 0 = none.
    #[arg(long, default_value_t = 8)]
    holdout: usize,
    /// Training seconds at which the held-out frames are scored (comma separated); the end is
    /// always scored.
    #[arg(long, value_delimiter = ',')]
    eval_at: Vec<f64>,
    /// Wall-clock seconds between checkpoints (0 = only at the end).
    #[arg(long, default_value_t = 60.0)]
    checkpoint_every: f64,
    /// Continue from OUT/checkpoint.uwnerf when it exists (its configuration and keyframes).
    #[arg(long)]
    resume: bool,
    /// Seed of initialization and ray sampling (overrides the config's).
    #[arg(long)]
    seed: Option<u64>,
    /// NeRF backend: auto (a hardware GPU when there is one, else the CPU), cpu or gpu (any
    /// GPU adapter, software ones such as lavapipe included; an error without one).
    #[arg(long, default_value = "auto", value_parser = parse_backend)]
    backend: BackendChoice,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

#[derive(clap::Args, Debug)]
struct RunArgs {
    /// The dive log (.mcap, rosbag2 MCAP).
    bag: PathBuf,
    /// Output folder (created if missing; earlier results in it are replaced).
    #[arg(long)]
    out: PathBuf,
    /// Image topic (sensor_msgs/Image or CompressedImage); default: the bag's only image topic.
    #[arg(long)]
    image_topic: Option<String>,
    /// Train on the raw frames (no enhancement).
    #[arg(long)]
    no_enhance: bool,
    /// Seconds of training in all, live and after the bag (evaluation, renders and checkpoints
    /// not counted).
    #[arg(long, conflicts_with = "steps", default_value_t = 120.0)]
    time_budget: f64,
    /// Training steps in all instead of a time budget.
    #[arg(long)]
    steps: Option<u64>,
    /// NeRF backend: auto (a hardware GPU when there is one, else the CPU), cpu or gpu (any
    /// GPU adapter, software ones such as lavapipe included; an error without one).
    #[arg(long, default_value = "auto", value_parser = parse_backend)]
    backend: BackendChoice,
    /// One YAML with every stage's parameters: the nodes' sections (enhance_node, keyframe_node,
    /// nerf_node with ros__parameters, as in launch_scripts/params/) or enhance:, keyframe:,
    /// nerf: sections; stages left out keep their defaults.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Hold out every K-th frame with a pose for evaluation; 0 = none.
    #[arg(long, default_value_t = 8)]
    holdout: usize,
    /// Most held-out frames kept (beyond, every other one goes: they stay evenly spread).
    #[arg(long, default_value_t = 32)]
    max_holdout: usize,
    /// Held-out frames scored at the intermediate evaluations (end of the bag, half-way); all
    /// are scored at the end.
    #[arg(long, default_value_t = 3)]
    eval_frames: usize,
    /// Bag seconds (from the first image, comma separated) at which the held-out frames seen so
    /// far are scored, and scored again at the end: what the model forgot of the dive behind it.
    #[arg(long, value_delimiter = ',')]
    eval_at_bag: Vec<f64>,
    /// Share of the budget trained while the bag streams in, in [0, 1].
    #[arg(long, default_value_t = 0.5)]
    live_share: f64,
    /// Fractions of the budget at which the water is fitted to the keyframes and set in the
    /// model, its medium then held (comma separated; none by default).
    #[arg(long, value_delimiter = ',')]
    water_feedback: Vec<f64>,
    /// Refine the keyframes' poses while the NeRF trains (CPU backend): held-out frames,
    /// renders and the report use the corrected poses.
    #[arg(long)]
    refine_poses: bool,
    /// Also score the held-out frames at poses fitted to each with the model frozen (BARF's
    /// test-time pose optimisation), in a row of its own.
    #[arg(long)]
    test_time_poses: bool,
    /// With --water-feedback or --start-water: the model learns on from each water set
    /// instead of holding it.
    #[arg(long)]
    water_feedback_learn: bool,
    /// Start the NeRF from this water, held (unless --water-feedback-learn): a JSON file with
    /// `attenuation` and `backscatter` (per metre) and `color` (the veiling light, 0–1), three
    /// values each (R, G, B); e.g. the water fitted on an earlier dive in the same water.
    #[arg(long)]
    start_water: Option<PathBuf>,
    /// Train on every frame with a pose (not held out) instead of the selected keyframes.
    #[arg(long)]
    all_frames: bool,
    /// Frames of the fly-through along the trajectory (0 = none).
    #[arg(long, default_value_t = 20)]
    flythrough: usize,
    /// Resolution of the fly-through, fraction of the camera's, in (0, 1].
    #[arg(long, default_value_t = 0.5)]
    flythrough_scale: f64,
    /// Wall-clock seconds between checkpoints (0 = only at the end).
    #[arg(long, default_value_t = 60.0)]
    checkpoint_every: f64,
    /// No OUT/recording.rrd.
    #[arg(long)]
    no_recording: bool,
    /// Also stream the recording to a running rerun viewer, e.g. rerun+http://127.0.0.1:9876/proxy.
    #[arg(long)]
    rerun_connect: Option<String>,
    /// Seed of initialization and ray sampling (overrides the config's).
    #[arg(long)]
    seed: Option<u64>,
    /// One model however long the dive, instead of tiles (OUT/model/tiles) once the survey
    /// leaves its first one.
    #[arg(long)]
    no_submaps: bool,
    /// Side of a tile, metres.
    #[arg(long, default_value_t = 20.0)]
    tile_size: f64,
    /// No progress bars.
    #[arg(long)]
    quiet: bool,
}

/// Large per-frame buffers are reused instead of being returned to the OS and faulted in again.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn parse_backend(s: &str) -> Result<BackendChoice, String> {
    s.parse()
}

fn parse_water(s: &str) -> Result<uwrecon::restore::WaterSource, String> {
    s.parse()
}

/// `uwrecon run`: the whole chain, stopped cleanly by Ctrl-C.
fn run_command(a: RunArgs) -> anyhow::Result<()> {
    let mut config = match &a.config {
        Some(p) => uwrecon::run::load_run_config(p)?,
        None => Default::default(),
    };
    if a.refine_poses {
        config.nerf.poses.enabled = true;
    }
    if let Some(seed) = a.seed {
        config.nerf.train.seed = seed;
    }
    let interrupt = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = interrupt.clone();
    ctrlc::set_handler(move || {
        if flag.swap(true, std::sync::atomic::Ordering::SeqCst) {
            eprintln!("second interrupt: exiting now (the last checkpoint stays intact)");
            std::process::exit(130);
        }
        eprintln!("interrupt: saving the model and the report (Ctrl-C again to quit at once)");
    })
    .context("installing the Ctrl-C handler")?;
    let opts = uwrecon::run::RunOptions {
        image_topic: a.image_topic,
        enhance: !a.no_enhance,
        config,
        budget: match a.steps {
            Some(n) => uw_session::Budget::Steps(n),
            None => uw_session::Budget::Seconds(a.time_budget),
        },
        live_share: a.live_share,
        water_feedback: a.water_feedback,
        hold_fed_water: !a.water_feedback_learn,
        start_water: a.start_water.as_deref().map(uwrecon::run::load_water).transpose()?,
        holdout: a.holdout,
        max_holdout: a.max_holdout,
        eval_frames: a.eval_frames,
        eval_at_bag: a.eval_at_bag,
        all_frames: a.all_frames,
        flythrough_frames: a.flythrough,
        flythrough_scale: a.flythrough_scale,
        checkpoint_every: a.checkpoint_every,
        record: !a.no_recording,
        rerun_connect: a.rerun_connect,
        progress: !a.quiet,
        interrupt,
        test_time_poses: a.test_time_poses.then(Default::default),
        backend: a.backend,
        submaps: (!a.no_submaps).then(|| {
            let overlap_m = uw_session::submaps::SubmapConfig::default().overlap_m.min(a.tile_size / 4.0);
            uw_session::submaps::SubmapConfig { tile_m: a.tile_size, overlap_m, ..Default::default() }
        }),
        ..Default::default()
    };
    let report = uwrecon::run::run(&a.bag, &a.out, &opts)?;
    print!("{}", uwrecon::run::render_summary(&report, &a.out));
    Ok(())
}

/// `uwrecon restore`: the bag's frames with the water taken out, and what it used.
fn restore_command(a: RestoreArgs) -> anyhow::Result<()> {
    let RestoreArgs {
        bag,
        model,
        out,
        topic,
        depth_scale,
        water,
        min_depth_agreement,
        no_exposure,
        denoise,
        max_gain,
        backend,
        quiet,
    } = a;
    let options = uw_water::restore::RestoreOptions { depth_scale, exposure: !no_exposure, denoise, max_gain };
    options.validate().map_err(|e| anyhow::anyhow!("--depth-scale/--denoise/--max-gain: {e}"))?;
    anyhow::ensure!(
        (0.0..=1.0).contains(&min_depth_agreement),
        "--min-depth-agreement {min_depth_agreement} outside [0, 1]"
    );
    let request = uwrecon::restore::RestoreRequest { topic, water, min_depth_agreement, options, progress: !quiet };
    let reader = uw_bag::BagReader::open(&bag)?;
    let mut trainer = uw_nerf::Trainer::load_on(&uwrecon::nerf::checkpoint_path(&model), backend)?;
    log::info!("NeRF backend: {}", trainer.backend_description());
    anyhow::ensure!(
        trainer.frame_source() != uw_nerf::FrameSource::Enhanced,
        "{}: the model was trained on enhanced frames, so its water is the one the enhancement left, not the \
         raw frames' water; restoration needs a model of the raw frames (`uwrecon run --no-enhance`)",
        model.display()
    );
    if !trainer.config().medium && water == uwrecon::restore::WaterSource::Model {
        log::warn!("the model has no medium (trained with medium: false): frames come out unchanged");
    }
    let s = uwrecon::restore::restore_bag(&reader, &mut trainer, &out, &request)?;
    println!(
        "restored {} of {} frames to {} ({} without a pose, {} skipped, {} refused, {} passed through without a surface); \
         pixels without a surface {:.1}%, clamped {:.1}%; confidence (R, G, B) {:.3?}",
        s.restored,
        s.frames,
        out.display(),
        s.no_pose,
        s.skipped,
        s.refused,
        s.passed_through,
        100.0 * s.no_surface_fraction,
        100.0 * s.clamped_fraction,
        s.mean_confidence
    );
    if let Some(w) = &s.water {
        match w.source {
            uwrecon::restore::WaterSource::Fit => println!(
                "water fitted to {} frames ({} surface points, {} observations, rms {:.4?}, depth agreement {:.0}%, {}): attenuation {:.3?} /m, backscatter {:.3?} /m, veiling light {:.3?}",
                w.fit_frames,
                w.fit_points,
                w.fit_observations,
                w.fit_rms,
                100.0 * w.fit_depth_agreement,
                uw_water::fit::held_out_summary(w.fit_held_out.as_ref()),
                w.attenuation,
                w.backscatter,
                w.color
            ),
            uwrecon::restore::WaterSource::Model => println!(
                "the NeRF's water{}: attenuation {:.3?} /m, backscatter {:.3?} /m, color {:.3?}{}",
                w.fit_failed.as_ref().map(|e| format!(" (no fit used: {e})")).unwrap_or_default(),
                w.attenuation,
                w.backscatter,
                w.color,
                w.refused_fit().map(|f| format!("\n{f}")).unwrap_or_default()
            ),
        }
    }
    for (name, c) in ["red", "green", "blue"].iter().zip(s.water.iter().flat_map(|w| w.fit_channels.iter().flatten())) {
        let bound =
            if c.veil_at_bound { " (veiling light at its bound: trusted within the ranges seen only)" } else { "" };
        println!(
            "  {name:<5} attenuation {:.3} /m, backscatter {:.3} /m, veiling light {:.3}, rms {:.4}{bound}",
            c.attenuation, c.backscatter, c.veiling_light, c.rms
        );
    }
    if s.gain_fallbacks > 0 {
        println!("{} frames outside the fit had no gain to fit (divided by 1)", s.gain_fallbacks);
    }
    println!(
        "exposure gains {:.3}–{:.3}; noise of the restored channels before denoising {:.4?}",
        s.exposure_gain_range.0, s.exposure_gain_range.1, s.mean_noise_sigma
    );
    if let Some(rows) = &s.vs_truth {
        println!("against the water-free truth ({} frames):", rows[0].frames);
        for r in rows {
            println!("  {:<9} cSNR {:>6.2} dB  PSNR {:>6.2} dB  SSIM {:.4}", r.method, r.csnr_db, r.psnr_db, r.ssim);
        }
    }
    Ok(())
}

/// `uwrecon train`: the NeRF on a dataset, with held-out scores.
fn train_command(a: TrainArgs) -> anyhow::Result<()> {
    let mut config = match &a.config {
        Some(p) => uwrecon::nerf::load_config(p)?,
        None => uw_nerf::NerfConfig::default(),
    };
    if let Some(seed) = a.seed {
        config.train.seed = seed;
    }
    let budget = match (a.time_budget, a.steps) {
        (_, Some(n)) => uw_session::Budget::Steps(n),
        (Some(s), None) => uw_session::Budget::Seconds(s),
        (None, None) => uw_session::Budget::Seconds(300.0),
    };
    let opts = uwrecon::nerf::TrainOptions {
        config,
        budget,
        holdout: a.holdout,
        eval_at: a.eval_at,
        checkpoint_every: a.checkpoint_every,
        resume: a.resume,
        progress: !a.quiet,
        backend: a.backend,
    };
    let s = uwrecon::nerf::train(&a.dataset, &a.out, &opts)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&s)?);
    } else {
        println!(
            "{} steps in {:.1} s on {} ({:.0} samples/s, {} skipped), {} training frames, {} held out; model in {}",
            s.steps,
            s.train_seconds,
            s.backend,
            s.samples_per_second,
            s.skipped_steps,
            s.train_frames,
            s.held_out,
            a.out.display()
        );
        println!("keyframe exposure gains {:.3}–{:.3}", s.exposure_range[0], s.exposure_range[1]);
        print!("{}", uw_session::evaluation::EvalRow::table(&s.eval));
    }
    Ok(())
}

fn main() -> anyhow::Result<()> {
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("info")).init();
    let cli = Cli::parse();
    match cli.command {
        Command::Run(a) => run_command(a)?,
        Command::Restore(a) => restore_command(a)?,
        Command::Export { model, ply, transforms, scale, backend, quiet } => {
            if let Some(ply) = ply {
                let s = uwrecon::export::export_ply(&model, &ply, scale, backend, !quiet)?;
                println!("wrote {} points from {} keyframe views to {}", s.points, s.views, ply.display());
            }
            if let Some(out) = transforms {
                let s = uwrecon::export::export_transforms(&model, &out)?;
                println!("wrote {} keyframes ({} with a pose correction) to {}", s.frames, s.corrected, out.display());
            }
        }
        Command::Synth(a) => {
            let config = synth_config(&a);
            let s = write_dive(&config, &a.out).with_context(|| format!("writing {}", a.out.display()))?;
            println!(
                "wrote {} ({} frames, {} odometry messages) and ground truth in {}",
                s.bag.display(),
                s.frames,
                s.odometry,
                s.truth_dir.display()
            );
        }
        Command::Info { bag, json } => {
            let reader = uw_bag::BagReader::open(&bag)?;
            let report = uwrecon::info::report(&reader)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                print!("{}", uwrecon::info::render_text(&report));
            }
        }
        Command::Frames { bag, out, topic } => {
            let reader = uw_bag::BagReader::open(&bag)?;
            let topic = uwrecon::frames::choose_image_topic(&reader, topic.as_deref())?;
            let s = uwrecon::frames::export_frames(&reader, &topic, &out)?;
            println!("wrote {} frames of {} to {}", s.written, s.topic, s.out.display());
            if !s.failed.is_empty() {
                anyhow::bail!(
                    "{} of {} image messages could not be decoded (see warnings above)",
                    s.failed.len(),
                    s.written + s.failed.len()
                );
            }
        }
        Command::Enhance { input, out, topic, config, per_frame, quiet } => {
            let mut cfg = match &config {
                Some(p) => uwrecon::enhance::load_config(p)?,
                None => uw_enhance::EnhanceConfig::default(),
            };
            if per_frame {
                cfg.temporal = false;
            }
            let reader;
            let source = if input.is_dir() {
                anyhow::ensure!(topic.is_none(), "--topic applies to a bag, not to a folder of frames");
                uwrecon::enhance::FrameSource::Dir(uwrecon::enhance::list_frames(&input)?)
            } else {
                reader = uw_bag::BagReader::open(&input)?;
                let topic = uwrecon::frames::choose_image_topic(&reader, topic.as_deref())?;
                uwrecon::enhance::FrameSource::Bag { bag: &reader, topic }
            };
            let s = uwrecon::enhance::enhance_frames(source, &out, cfg, !quiet)?;
            println!("wrote {} enhanced frames to {} ({} scene cuts)", s.written, out.display(), s.scene_cuts);
            if !s.failed.is_empty() {
                anyhow::bail!(
                    "{} of {} frames could not be read (see warnings above)",
                    s.failed.len(),
                    s.written + s.failed.len()
                );
            }
        }
        Command::Keyframes {
            bag,
            out,
            topic,
            no_enhance,
            min_translation,
            min_rotation_deg,
            max_keyframes,
            all_frames,
            quiet,
        } => {
            let reader = uw_bag::BagReader::open(&bag)?;
            let opts = uwrecon::keyframes::KeyframeOptions {
                topic,
                enhance: (!no_enhance).then(uw_enhance::EnhanceConfig::default),
                params: uw_keyframe::params::KeyframeParams {
                    selection: uw_keyframe::select::SelectorConfig {
                        min_translation,
                        min_rotation: min_rotation_deg.to_radians(),
                        max_keyframes,
                        ..Default::default()
                    },
                    ..Default::default()
                },
                all_frames,
            };
            let s = uwrecon::keyframes::select_keyframes(&reader, &out, &opts, !quiet)?;
            println!(
                "{} keyframes of {} frames to {} ({} taken blurred to bound a gap; verdicts {:?}, {} without pose, {} undecodable)",
                s.keyframes.len(),
                s.frames,
                out.display(),
                s.blurred_keyframes,
                s.verdicts,
                s.no_pose,
                s.undecodable
            );
        }
        Command::Train(a) => train_command(a)?,
        Command::Render { model, transforms, out, depth, scale, medium, water, backend } => {
            let medium = match medium {
                Medium::On => uwrecon::nerf::RenderMedium::On,
                Medium::Off => uwrecon::nerf::RenderMedium::Off { water },
            };
            let s = uwrecon::nerf::render(&model, &transforms, &out, depth, scale, &medium, backend)?;
            println!("rendered {} frames to {} ({})", s.frames, out.display(), s.speed());
            if let Some(water) = &s.water {
                println!("water-free through {water}");
            }
            if s.fallbacks > 0 {
                println!("{} frames had nothing to restore: the object field's color", s.fallbacks);
            }
        }
        Command::Truth { dive, transforms, out, every, pose_samples } => {
            let n = uwrecon::synth::write_truth_views(&dive, &transforms, &out, every, pose_samples as usize)?;
            println!("wrote {n} views to {}", out.display());
        }
        Command::Eval { folders, truth, json } => {
            let rows = folders
                .iter()
                .map(|f| uwrecon::eval::score_folder(f, truth.as_deref()))
                .collect::<anyhow::Result<Vec<_>>>()?;
            if json {
                println!("{}", serde_json::to_string_pretty(&rows)?);
            } else {
                print!("{}", uwrecon::eval::render_table(&rows));
            }
        }
    }
    Ok(())
}
