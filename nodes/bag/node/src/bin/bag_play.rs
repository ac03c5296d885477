//! bag_play: publishes a recorded dive (MCAP, rosbag2 conventions) on its recorded topics and
//! types, like `ros2 bag play`: at recorded timing (times `--rate`), optionally in a loop, with a
//! topic filter and remapping, each topic with its recorded QoS (`/tf_static` reliable +
//! transient local), and `/clock` when asked.
//!
//! Topics whose type is not one of the messages uw_msgs knows are listed and skipped; a message
//! that does not decode is counted and skipped. A damaged bag plays up to its last good record.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Parser;
use ros2_client::Publisher;
use uw_bag::{BagReader, ReadOptions, TopicQos};
use uw_msgs::*;
use uw_ros::{Problems, Qos, RosArgs, RosNode, Shutdown};

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// Publishes a recorded dive (MCAP bag) on its recorded topics, at recorded timing.
///
/// ROS arguments follow `--ros-args` (`-r from:=to` remaps a topic, `-r __ns:=/ns`,
/// `-r __node:=name`); the domain comes from ROS_DOMAIN_ID.
#[derive(Debug, Parser)]
#[command(name = "bag_play", version)]
struct Cli {
    /// The bag (.mcap).
    bag: std::path::PathBuf,
    /// Playback speed factor (2 = twice as fast), > 0.
    #[arg(long, default_value_t = 1.0)]
    rate: f64,
    /// Play the bag again and again until stopped.
    #[arg(long = "loop")]
    looping: bool,
    /// Only these topics (as recorded); all when not given.
    #[arg(long, num_args = 1..)]
    topics: Vec<String>,
    /// Remap a recorded topic: FROM:=TO (as `ros2 bag play --remap`; also `--ros-args -r`).
    #[arg(long, num_args = 1..)]
    remap: Vec<String>,
    /// Put every played topic under this namespace (e.g. `/rov1`: `/camera/image_raw` is played
    /// on `/rov1/camera/image_raw`), except `/tf` and `/tf_static`, which stay global as in ROS 2.
    /// Applied before `--remap`.
    #[arg(long, value_name = "NS")]
    topic_prefix: Option<String>,
    /// Publish the bag's time on /clock at this rate (Hz), for nodes with use_sim_time.
    #[arg(long, value_name = "HZ")]
    clock: Option<f64>,
    /// Seconds to wait after creating the publishers before the first message, so that
    /// subscribers are matched (DDS discovery) and miss nothing.
    #[arg(long, default_value_t = 1.0)]
    delay: f64,
    /// Seconds to stay after the last message so reliable messages are delivered.
    #[arg(long, default_value_t = 1.0)]
    linger: f64,
}

/// A publisher that takes a recorded CDR payload: decodes it as its type and publishes it.
trait Republish {
    fn republish(&self, cdr: &[u8]) -> Result<(), String>;
}

impl<M: RosMessage + std::fmt::Debug + serde::Serialize + serde::de::DeserializeOwned> Republish for Publisher<M> {
    fn republish(&self, cdr: &[u8]) -> Result<(), String> {
        let msg: M = uw_msgs::decode(cdr).map_err(|e| format!("undecodable: {e}"))?;
        self.publish(msg).map_err(|e| format!("publish failed: {e:?}"))
    }
}

/// The publisher of a recorded topic, or `None` for a type we do not know.
fn publisher_for(
    node: &mut RosNode,
    topic: &str,
    type_name: &str,
    qos: Qos,
) -> anyhow::Result<Option<Box<dyn Republish>>> {
    struct Make<'a> {
        node: &'a mut RosNode,
        topic: &'a str,
        qos: Qos,
    }
    impl MessageTypeVisitor for Make<'_> {
        type Output = anyhow::Result<Box<dyn Republish>>;
        fn visit<M: RosMessage + Clone + std::fmt::Debug + Send + Sync + 'static>(self) -> Self::Output {
            Ok(Box::new(self.node.publisher::<M>(self.topic, self.qos)?))
        }
    }
    visit_known_type(type_name, Make { node, topic, qos }).transpose()
}

/// The recorded QoS, else the conventional profile of the type (docs/conventions.md).
fn qos_of(recorded: Option<TopicQos>, topic: &str, type_name: &str) -> Qos {
    match recorded {
        Some(TopicQos::SensorData) => Qos::SensorData,
        Some(TopicQos::Reliable) => Qos::Reliable,
        Some(TopicQos::TransientLocal) => Qos::TransientLocal,
        None if topic == "/tf_static" => Qos::TransientLocal,
        None if uw_msgs::image_conv::is_image_type(type_name) || type_name == CameraInfo::ROS_NAME => Qos::SensorData,
        None => Qos::Reliable,
    }
}

/// Sleeps until `deadline`, publishing /clock on the way; false when shutdown came first.
fn wait_until(
    deadline: Instant,
    shutdown: &Shutdown,
    clock: &mut Option<ClockOut>,
    bag_ns: impl Fn(Instant) -> u64,
) -> bool {
    loop {
        if shutdown.requested() {
            return false;
        }
        let now = Instant::now();
        if let Some(c) = clock.as_mut()
            && now >= c.next
        {
            let _ = c.publisher.publish(Clock { clock: Time::from_nanos(bag_ns(now)) });
            c.next = now + c.period;
        }
        if now >= deadline {
            return true;
        }
        let mut until = deadline;
        if let Some(c) = clock.as_ref() {
            until = until.min(c.next);
        }
        std::thread::sleep((until - now).min(Duration::from_millis(50)));
    }
}

struct ClockOut {
    publisher: Publisher<Clock>,
    period: Duration,
    next: Instant,
}

fn main() -> anyhow::Result<()> {
    let mut args = RosArgs::from_env()?;
    uw_ros::init_logging(&args);
    let cli = Cli::parse_from(std::iter::once("bag_play".to_string()).chain(args.rest.iter().cloned()));
    anyhow::ensure!(cli.rate.is_finite() && cli.rate > 0.0, "--rate {} must be > 0", cli.rate);
    anyhow::ensure!(cli.delay.is_finite() && cli.delay >= 0.0, "--delay {} must be ≥ 0", cli.delay);
    anyhow::ensure!(cli.linger.is_finite() && cli.linger >= 0.0, "--linger {} must be ≥ 0", cli.linger);
    if let Some(hz) = cli.clock {
        anyhow::ensure!(hz.is_finite() && hz > 0.0 && hz <= 10_000.0, "--clock {hz}: expected 0 < HZ ≤ 10000");
    }
    let prefix = cli.topic_prefix.as_deref().unwrap_or("").trim_end_matches('/').to_string();
    anyhow::ensure!(prefix.is_empty() || prefix.starts_with('/'), "--topic-prefix {prefix:?} must start with /");
    for r in &cli.remap {
        let (from, to) = r.split_once(":=").with_context(|| format!("--remap {r:?}: expected FROM:=TO"))?;
        args.remaps.push((from.to_string(), to.to_string()));
    }
    let bag = BagReader::open(&cli.bag).with_context(|| format!("opening {}", cli.bag.display()))?;
    let channels = bag.channels()?;
    for t in &cli.topics {
        anyhow::ensure!(channels.iter().any(|c| &c.topic == t), "--topics: {t} is not in {}", cli.bag.display());
    }
    let shutdown = Shutdown::install()?;
    let mut node = RosNode::new(&args, "bag_play")?;
    let mut publishers: HashMap<String, Box<dyn Republish>> = HashMap::new();
    for ch in &channels {
        if (!cli.topics.is_empty() && !cli.topics.contains(&ch.topic)) || publishers.contains_key(&ch.topic) {
            continue;
        }
        if !ch.is_ros2_cdr() {
            log::warn!(
                "bag_play: {} ({} / {}) is not ROS 2 CDR: skipped",
                ch.topic,
                ch.message_encoding,
                ch.schema_encoding
            );
            continue;
        }
        let qos = qos_of(ch.qos, &ch.topic, &ch.type_name);
        let global = matches!(ch.topic.as_str(), "/tf" | "/tf_static");
        let topic = if prefix.is_empty() || global {
            ch.topic.clone()
        } else {
            format!("{prefix}/{}", ch.topic.trim_start_matches('/'))
        };
        match publisher_for(&mut node, &topic, &ch.type_name, qos)? {
            Some(p) => {
                log::info!("bag_play: {} → {} ({}, {qos:?})", ch.topic, node.resolve(&topic), ch.type_name);
                publishers.insert(ch.topic.clone(), p);
            }
            None => {
                log::warn!("bag_play: {} has type {}, which bag_play cannot publish: skipped", ch.topic, ch.type_name)
            }
        }
    }
    anyhow::ensure!(!publishers.is_empty(), "{}: no topic to play", cli.bag.display());
    let mut clock = match cli.clock {
        Some(hz) => Some(ClockOut {
            publisher: node.publisher::<Clock>("/clock", Qos::Reliable)?,
            period: Duration::from_secs_f64(1.0 / hz),
            next: Instant::now(),
        }),
        None => None,
    };
    let info = bag.info()?;
    let first = info.start_time.unwrap_or(0);
    let options = ReadOptions { topics: Some(publishers.keys().cloned().collect()), ..Default::default() };
    let mut problems = Problems::default();
    let mut published = 0u64;
    let started = Instant::now();
    let mut round = 0u64;
    'play: loop {
        // the bag's clock: `first` at `origin`, advancing `rate` times as fast as the wall clock
        let origin = Instant::now() + Duration::from_secs_f64(if round == 0 { cli.delay } else { 0.0 });
        let bag_ns = |t: Instant| first + (t.saturating_duration_since(origin).as_secs_f64() * cli.rate * 1e9) as u64;
        for item in bag.messages(&options)? {
            let msg = match item {
                Ok(m) => m,
                Err(e) => {
                    log::error!("bag_play: {e}: playing stops at the damage");
                    break;
                }
            };
            let offset = msg.log_time.saturating_sub(first) as f64 / 1e9 / cli.rate;
            if !wait_until(origin + Duration::from_secs_f64(offset), &shutdown, &mut clock, bag_ns) {
                break 'play;
            }
            let Some(p) = publishers.get(&msg.channel.topic) else { continue };
            match p.republish(&msg.data) {
                Ok(()) => published += 1,
                Err(e) => problems.note("bag_play", "message skipped", format!("{}: {e}", msg.channel.topic)),
            }
        }
        round += 1;
        if !cli.looping {
            break;
        }
        log::info!("bag_play: round {round} done, playing again");
    }
    let linger = Instant::now() + Duration::from_secs_f64(cli.linger);
    while !shutdown.requested() && Instant::now() < linger {
        std::thread::sleep(Duration::from_millis(20));
    }
    log::info!(
        "bag_play: published {published} messages on {} topics in {:.1} s{}",
        publishers.len(),
        started.elapsed().as_secs_f64(),
        if problems.summary().is_empty() { String::new() } else { format!(" ({})", problems.summary()) }
    );
    Ok(())
}
