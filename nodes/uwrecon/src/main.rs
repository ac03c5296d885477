//! `uwrecon`: underwater 3-D reconstruction from dive logs. Run `uwrecon --help`.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Parser, Subcommand};
use uwrecon::synth::{SynthConfig, write_dive};

#[derive(Parser, Debug)]
#[command(name = "uwrecon", version, about = "Underwater 3-D reconstruction from ROS 2 dive logs (MCAP bags)")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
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
}

#[derive(clap::Args, Debug)]
struct SynthArgs {
    /// Output bag, e.g. bags/dive.mcap.
    #[arg(long)]
    out: PathBuf,
    /// Seed of the scene layout and of every noise source.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Length of the dive in seconds.
    #[arg(long, default_value_t = 12.0)]
    duration: f64,
    /// Camera frame rate in Hz.
    #[arg(long, default_value_t = 10.0)]
    fps: f64,
    /// Publish /camera/image_raw/compressed (jpeg) instead of raw /camera/image_raw.
    #[arg(long)]
    compressed: bool,
    /// Image size WIDTHxHEIGHT.
    #[arg(long, default_value = "320x240", value_parser = parse_size)]
    size: (u32, u32),
}

/// Large per-frame buffers are reused instead of being returned to the OS and faulted in again.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(|| format!("{s:?} is not WIDTHxHEIGHT"))?;
    let w: u32 = w.trim().parse().map_err(|e| format!("width {w:?}: {e}"))?;
    let h: u32 = h.trim().parse().map_err(|e| format!("height {h:?}: {e}"))?;
    Ok((w, h))
}

fn main() -> anyhow::Result<()> {
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("info")).init();
    let cli = Cli::parse();
    match cli.command {
        Command::Synth(a) => {
            let config = SynthConfig {
                seed: a.seed,
                duration: a.duration,
                fps: a.fps,
                compressed: a.compressed,
                width: a.size.0,
                height: a.size.1,
                ..Default::default()
            };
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
    }
    Ok(())
}
