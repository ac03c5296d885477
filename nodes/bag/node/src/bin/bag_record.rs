//! bag_record: records topics into an MCAP bag (rosbag2 conventions: readable by `ros2 bag`,
//! bag_play, uwrecon and the Python `mcap` tools), like `ros2 bag record`.
//!
//! Each topic's type and QoS come from DDS discovery: the recorder subscribes once a publisher
//! of a topic appears, reliable and transient local when that publisher is (so `/tf_static` is
//! recorded even when it was published before the recorder started). Topics whose type is not
//! one of the messages uw_msgs knows are named once and skipped.
//!
//! Nothing recorded is lost to a crash beyond the last `--flush-interval`: the bag is written to
//! `OUT.part`, whose current chunk is closed and handed to the OS at that interval; a killed
//! recorder leaves `OUT.part` readable up to its last complete chunk. Ctrl-C or SIGTERM (or the
//! end of `--duration`) writes the summary and renames the file to `OUT`.

use std::collections::{BTreeSet, HashMap};
use std::path::PathBuf;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::Context;
use clap::Parser;
use ros2_client::Subscription;
use uw_bag::{BagCompression, BagWriter, TopicQos, WriterOptions};
use uw_msgs::{MessageTypeVisitor, RosMessage, visit_known_type};
use uw_ros::{Diagnostics, DiscoveredPublication, Qos, RosArgs, RosNode, Shutdown};

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// Records topics into an MCAP bag.
///
/// ROS arguments follow `--ros-args` (`-r __ns:=/ns` resolves relative topic names,
/// `-r __node:=name`); the domain comes from ROS_DOMAIN_ID.
#[derive(Debug, Parser)]
#[command(name = "bag_record", version)]
struct Cli {
    /// Topics to record (relative names are in the namespace).
    topics: Vec<String>,
    /// Record every published topic whose type uwrecon knows (instead of a list).
    #[arg(short, long)]
    all: bool,
    /// The bag to write (.mcap). It is `OUT.part` until the recorder stops.
    #[arg(short, long, value_name = "OUT")]
    output: PathBuf,
    /// Chunk compression: zstd, lz4 or none.
    #[arg(long, default_value = "zstd")]
    compression: String,
    /// Close the current chunk and hand it to the OS at least this often (seconds): what a
    /// crash can lose.
    #[arg(long, default_value_t = 1.0)]
    flush_interval: f64,
    /// Target uncompressed chunk size (bytes).
    #[arg(long, default_value_t = 1 << 20)]
    chunk_size: u64,
    /// Stop after this many seconds (default: until Ctrl-C or SIGTERM).
    #[arg(long)]
    duration: Option<f64>,
    /// Overwrite OUT if it exists.
    #[arg(long)]
    overwrite: bool,
}

/// A subscription whose messages go into the bag.
trait Recorded {
    /// Writes every waiting message to `channel`; returns (written, undecodable).
    fn record(&self, bag: &mut BagWriter, channel: u16) -> anyhow::Result<(u64, u64)>;
}

impl<M: RosMessage + 'static> Recorded for Subscription<M> {
    fn record(&self, bag: &mut BagWriter, channel: u16) -> anyhow::Result<(u64, u64)> {
        let (mut written, mut bad) = (0, 0);
        let mut failed = None;
        uw_ros::drain(self, |m| {
            if failed.is_some() {
                return;
            }
            match m.and_then(|m| uw_msgs::encode(&m).map_err(|e| e.to_string())) {
                Ok(cdr) => {
                    let now = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64);
                    match bag.write_raw(channel, now, now, &cdr) {
                        Ok(()) => written += 1,
                        // the disk is full or gone: nothing more can be recorded
                        Err(e) => failed = Some(e),
                    }
                }
                Err(e) => {
                    log::warn!("bag_record: undecodable message skipped: {e}");
                    bad += 1;
                }
            }
        });
        match failed {
            Some(e) => Err(e.into()),
            None => Ok((written, bad)),
        }
    }
}

/// Subscribes to a discovered topic with a type we know and adds its channel to the bag.
struct Start<'a> {
    node: &'a mut RosNode,
    bag: &'a mut BagWriter,
    found: &'a DiscoveredPublication,
}

impl MessageTypeVisitor for Start<'_> {
    type Output = anyhow::Result<(Box<dyn Recorded>, u16)>;
    fn visit<M: RosMessage + Clone + std::fmt::Debug + Send + Sync + 'static>(self) -> Self::Output {
        let (qos, recorded) = match (self.found.transient_local, self.found.reliable) {
            (true, _) => (Qos::TransientLocal, TopicQos::TransientLocal),
            (false, true) => (Qos::Reliable, TopicQos::Reliable),
            (false, false) => (Qos::SensorData, TopicQos::SensorData),
        };
        let sub = self.node.subscribe::<M>(&self.found.topic, qos)?;
        let channel = self.bag.add_topic::<M>(&self.found.topic, recorded)?;
        Ok((Box::new(sub), channel))
    }
}

fn main() -> anyhow::Result<()> {
    let args = RosArgs::from_env()?;
    uw_ros::init_logging(&args);
    let cli = Cli::parse_from(std::iter::once("bag_record".to_string()).chain(args.rest.iter().cloned()));
    anyhow::ensure!(cli.all == cli.topics.is_empty(), "give the topics to record, or --all (not both)");
    anyhow::ensure!(
        cli.flush_interval.is_finite() && cli.flush_interval > 0.0,
        "--flush-interval {} must be > 0",
        cli.flush_interval
    );
    anyhow::ensure!((1024..=1 << 30).contains(&cli.chunk_size), "--chunk-size: expected 1 KiB to 1 GiB");
    if let Some(d) = cli.duration {
        anyhow::ensure!(d.is_finite() && d > 0.0, "--duration {d} must be > 0");
    }
    let compression = match cli.compression.as_str() {
        "zstd" => BagCompression::Zstd,
        "lz4" => BagCompression::Lz4,
        "none" => BagCompression::None,
        other => anyhow::bail!("--compression {other:?}: expected zstd, lz4 or none"),
    };
    anyhow::ensure!(cli.overwrite || !cli.output.exists(), "{} exists (--overwrite replaces it)", cli.output.display());
    if let Some(dir) = cli.output.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let shutdown = Shutdown::install()?;
    let mut node = RosNode::new(&args, "bag_record")?;
    let wanted: BTreeSet<String> = cli.topics.iter().map(|t| node.resolve(t)).collect();
    let mut bag = BagWriter::create(&cli.output, &WriterOptions { compression, chunk_size: Some(cli.chunk_size) })
        .with_context(|| format!("creating {}", cli.output.display()))?;
    log::info!(
        "bag_record: recording {} into {}",
        if cli.all { "every topic".to_string() } else { wanted.iter().cloned().collect::<Vec<_>>().join(" ") },
        cli.output.display()
    );
    let started = Instant::now();
    let flush_every = Duration::from_secs_f64(cli.flush_interval);
    let (mut last_flush, mut last_discovery) = (Instant::now(), None::<Instant>);
    let mut recording: Vec<(String, Box<dyn Recorded>, u16)> = Vec::new();
    let mut skipped: HashMap<String, String> = HashMap::new();
    let mut diag = Diagnostics::default();
    while !shutdown.requested() && cli.duration.is_none_or(|d| started.elapsed().as_secs_f64() < d) {
        if last_discovery.is_none_or(|t| t.elapsed() >= Duration::from_millis(250)) {
            last_discovery = Some(Instant::now());
            for found in node.discovered_publications() {
                let known = recording.iter().any(|(t, ..)| *t == found.topic) || skipped.contains_key(&found.topic);
                let wanted_here = if cli.all {
                    !matches!(found.topic.as_str(), "/rosout" | "/parameter_events")
                } else {
                    wanted.contains(&found.topic)
                };
                if known || !wanted_here {
                    continue;
                }
                let type_name = found.type_name.clone();
                match visit_known_type(&type_name, Start { node: &mut node, bag: &mut bag, found: &found }) {
                    Some(Ok((sub, channel))) => {
                        log::info!("bag_record: {} ({type_name})", found.topic);
                        recording.push((found.topic.clone(), sub, channel));
                    }
                    Some(Err(e)) => return Err(e.context(format!("recording {}", found.topic))),
                    None => {
                        log::warn!(
                            "bag_record: {} has type {type_name}, which uwrecon does not know: skipped",
                            found.topic
                        );
                        skipped.insert(found.topic.clone(), type_name);
                    }
                }
            }
        }
        let mut busy = false;
        for (topic, sub, channel) in &recording {
            let (written, bad) = sub.record(&mut bag, *channel).with_context(|| {
                format!("recording {topic}: stopped; what was flushed before stays readable in the .part file")
            })?;
            busy |= written + bad > 0;
            diag.frames_in += written + bad;
            diag.frames_out += written;
            diag.rejected += bad;
        }
        if last_flush.elapsed() >= flush_every {
            bag.flush().context("stopped; what was flushed before stays readable in the .part file")?;
            last_flush = Instant::now();
        }
        diag.maybe_report("bag_record", Duration::from_secs(10));
        if !busy {
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    let missing: Vec<&String> = wanted.iter().filter(|t| !recording.iter().any(|(r, ..)| r == *t)).collect();
    if !missing.is_empty() {
        log::warn!("bag_record: never saw a publisher of {missing:?}");
    }
    let path = bag.finish()?;
    log::info!("bag_record: {} messages in {}", diag.frames_out, path.display());
    Ok(())
}
