//! The ROS 2 runtime every uwrecon node shares: context and node creation (with
//! `ROS_DOMAIN_ID`, namespace and node-name remapping), `--ros-args` and params files, topic
//! remapping, the QoS profiles of docs/conventions.md, Ctrl-C / SIGTERM shutdown, `/rosout` logging,
//! `/diagnostics`, the parameter services, and simulated time from `/clock`. The node binaries
//! live with their stages (`nodes/enhance/node`, `nodes/keyframe/node`, `nodes/nerf/node`,
//! `nodes/bag/node`): thin wiring of the libraries to this runtime.

pub mod args;
pub mod clock;
pub mod diagnostics;
pub mod param_server;
pub mod params;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use ros2_client::qos::{Durability, History, QosProfile, WhenFull};
use ros2_client::{Context, ContextOptions, MessageTypeName, Name, Node, NodeName, NodeOptions};
use uw_msgs::RosMessage;

pub use args::RosArgs;
pub use clock::{ClockHandle, ClockJump, NodeClock};
pub use diagnostics::{Diagnostics, DiagnosticsPublisher, Health};
pub use param_server::{ParamServer, ParamSpec, Range};
/// The DDS publisher and subscription types the runtime hands out.
pub use ros2_client::{Publisher, Subscription};

/// QoS profiles (docs/conventions.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Qos {
    /// Camera and render topics: best effort, volatile, keep last 5.
    SensorData,
    /// Keyframes, status, odometry: reliable, volatile, keep last 10.
    Reliable,
    /// `/tf_static`: reliable, transient local, keep last 1.
    TransientLocal,
}

impl Qos {
    /// The ros2-client QoS profile.
    pub fn profile(self) -> QosProfile {
        let base = QosProfile::subscription_default();
        match self {
            Qos::SensorData => {
                base.reliability_best_effort().durability(Durability::Volatile).history(History::KeepLast { depth: 5 })
            }
            Qos::Reliable => base
                .reliability_reliable(WhenFull::DEFAULT)
                .durability(Durability::Volatile)
                .history(History::KeepLast { depth: 10 }),
            Qos::TransientLocal => base
                .reliability_reliable(WhenFull::DEFAULT)
                .durability(Durability::TransientLocal)
                .history(History::KeepLast { depth: 1 }),
        }
    }
}

/// The system clock as a ROS time.
pub fn wall_time() -> uw_msgs::Time {
    let since_epoch = std::time::SystemTime::now().duration_since(std::time::SystemTime::UNIX_EPOCH);
    uw_msgs::Time::from_nanos(since_epoch.map(|d| d.as_nanos() as u64).unwrap_or(0))
}

/// The domain id from `ROS_DOMAIN_ID` (0 when unset); ros2-client's `Context::new` ignores it.
pub fn domain_id() -> anyhow::Result<u16> {
    match std::env::var("ROS_DOMAIN_ID") {
        Err(_) => Ok(0),
        Ok(v) if v.trim().is_empty() => Ok(0),
        Ok(v) => {
            let id: u16 = v.trim().parse().map_err(|_| anyhow::anyhow!("ROS_DOMAIN_ID={v:?} is not a number"))?;
            anyhow::ensure!(id <= 232, "ROS_DOMAIN_ID={id} is out of range (0..=232)");
            Ok(id)
        }
    }
}

/// The absolute name of `topic` for a node in `namespace` with `remaps`: `from:=to` matches the
/// name as written by the node or its absolute form; relative names (also remap targets) are
/// resolved in the namespace, as ROS 2 does. (Topics are always created from their absolute
/// name: ros2-client would turn a relative name in the root namespace into `rt//name`.)
pub fn resolve_topic(namespace: &str, remaps: &[(String, String)], topic: &str) -> String {
    let absolute =
        |t: &str| if t.starts_with('/') { t.to_string() } else { format!("{}/{t}", namespace.trim_end_matches('/')) };
    let written = absolute(topic);
    for (from, to) in remaps {
        if from == topic || *from == written {
            return absolute(to);
        }
    }
    written
}

/// A running node: its context, ros2-client node, names and remappings.
pub struct RosNode {
    /// The ros2-client node.
    pub node: Node,
    _context: Context,
    name: String,
    namespace: String,
    remaps: Vec<(String, String)>,
}

impl RosNode {
    /// Creates the context (domain from `ROS_DOMAIN_ID`) and the node `default_name` (or the
    /// `__node` remapping) in the `__ns` namespace (default `/`), with `/rosout` logging.
    pub fn new(args: &RosArgs, default_name: &str) -> anyhow::Result<Self> {
        let name = args.node_name.clone().unwrap_or_else(|| default_name.to_string());
        let namespace = args.namespace.clone().unwrap_or_else(|| "/".to_string());
        let domain = domain_id()?;
        let context = Context::with_options(ContextOptions::new().domain_id(domain))
            .map_err(|e| anyhow::anyhow!("creating the DDS context on domain {domain}: {e:?}"))?;
        let node_name =
            NodeName::new(&namespace, &name).map_err(|e| anyhow::anyhow!("node name {namespace}/{name}: {e:?}"))?;
        let node = context
            .new_node(node_name, NodeOptions::new().enable_rosout(true))
            .map_err(|e| anyhow::anyhow!("creating node {namespace}/{name}: {e:?}"))?;
        if let Ok(mut rosout) = ROSOUT.lock() {
            *rosout = Some(node.logging_handle());
        }
        log::info!("node {}/{name} on ROS domain {domain}", namespace.trim_end_matches('/'));
        Ok(RosNode { node, _context: context, name, namespace, remaps: args.remaps.clone() })
    }

    /// The node's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The node's namespace.
    pub fn namespace(&self) -> &str {
        &self.namespace
    }

    /// The absolute topic name after remapping (see [`resolve_topic`]).
    pub fn resolve(&self, topic: &str) -> String {
        resolve_topic(&self.namespace, &self.remaps, topic)
    }

    fn topic<M: RosMessage>(&mut self, topic: &str, qos: Qos) -> anyhow::Result<ros2_client::dds::rustdds::Topic> {
        let resolved = self.resolve(topic);
        let name = Name::parse(&resolved).map_err(|e| anyhow::anyhow!("topic name {resolved:?}: {e:?}"))?;
        let (pkg, ty) = M::ROS_NAME.split_once("/msg/").ok_or_else(|| anyhow::anyhow!("type name {}", M::ROS_NAME))?;
        self.node
            .create_topic(&name, MessageTypeName::new(pkg, ty), &qos.profile())
            .map_err(|e| anyhow::anyhow!("topic {resolved}: {e:?}"))
    }

    /// The topics other participants publish, as DDS discovery has seen them so far (ROS topic
    /// and type names; DDS-only topics such as `ros_discovery_info` are left out).
    pub fn discovered_publications(&self) -> Vec<DiscoveredPublication> {
        use ros2_client::dds::rustdds::policy::{Durability, Reliability};
        let mut out: Vec<DiscoveredPublication> = Vec::new();
        for w in self._context.domain_participant().discovered_writers() {
            let t = &w.publication_topic_data;
            let Some(topic) = t.topic_name.strip_prefix("rt/") else { continue };
            let found = DiscoveredPublication {
                topic: format!("/{topic}"),
                type_name: uw_msgs::normalize_type_name(&t.type_name),
                reliable: matches!(t.reliability, Some(Reliability::Reliable { .. })),
                transient_local: matches!(
                    t.durability,
                    Some(Durability::TransientLocal | Durability::Transient | Durability::Persistent)
                ),
            };
            match out.iter_mut().find(|p| p.topic == found.topic && p.type_name == found.type_name) {
                // one reliable / transient-local writer makes the topic so
                Some(p) => {
                    p.reliable |= found.reliable;
                    p.transient_local |= found.transient_local;
                }
                None => out.push(found),
            }
        }
        out.sort_by(|a, b| a.topic.cmp(&b.topic));
        out
    }

    /// Subscribes to `topic` (relative names are in the node's namespace).
    pub fn subscribe<M: RosMessage + 'static>(&mut self, topic: &str, qos: Qos) -> anyhow::Result<Subscription<M>> {
        let t = self.topic::<M>(topic, qos)?;
        self.node
            .create_subscription::<M>(&t, Some(qos.profile()))
            .map_err(|e| anyhow::anyhow!("subscribing to {topic}: {e:?}"))
    }

    /// Publishes on `topic`.
    pub fn publisher<M: RosMessage>(&mut self, topic: &str, qos: Qos) -> anyhow::Result<Publisher<M>> {
        let t = self.topic::<M>(topic, qos)?;
        self.node
            .create_publisher::<M>(&t, Some(qos.profile()))
            .map_err(|e| anyhow::anyhow!("publishing on {topic}: {e:?}"))
    }
}

/// A topic another participant publishes, from DDS discovery.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DiscoveredPublication {
    /// Absolute ROS topic name.
    pub topic: String,
    /// ROS type name (`pkg/msg/Type`).
    pub type_name: String,
    /// Some writer of it is reliable.
    pub reliable: bool,
    /// Some writer of it keeps samples for late joiners (transient local or stronger).
    pub transient_local: bool,
}

/// Set when SIGINT or SIGTERM arrives; the node's loop checks it and exits cleanly.
#[derive(Clone)]
pub struct Shutdown(Arc<AtomicBool>);

impl Shutdown {
    /// Installs the handler (once per process).
    pub fn install() -> anyhow::Result<Self> {
        let flag = Arc::new(AtomicBool::new(false));
        let f = flag.clone();
        ctrlc::set_handler(move || f.store(true, Ordering::SeqCst))
            .map_err(|e| anyhow::anyhow!("installing the signal handler: {e}"))?;
        Ok(Shutdown(flag))
    }

    /// True once a signal came.
    pub fn requested(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

/// Ends a node: finishes its rerun recording and logs what it counted.
pub fn finish_node(node: &str, recorder: uw_record::Recorder, diag: &Diagnostics, problems: &Problems) {
    if let Err(e) = recorder.finish() {
        log::error!("{node}: rerun recording: {e:#}");
    }
    log::info!(
        "{node}: shutting down after {} frames in, {} out, {} rejected, {} dropped ({})",
        diag.frames_in,
        diag.frames_out,
        diag.rejected,
        diag.dropped,
        problems.summary()
    );
}

/// Logs a problem the first time it happens and counts every time.
#[derive(Debug, Default)]
pub struct Problems(std::collections::BTreeMap<&'static str, u64>);

impl Problems {
    /// Counts a problem of `kind`; logs `detail` when it is the first of its kind.
    pub fn note(&mut self, node: &str, kind: &'static str, detail: impl std::fmt::Display) {
        let n = self.0.entry(kind).or_insert(0);
        if *n == 0 {
            log::warn!("{node}: {kind}: {detail} (further ones are only counted)");
        }
        *n += 1;
    }

    /// How often `kind` happened.
    pub fn count(&self, kind: &str) -> u64 {
        self.0.get(kind).copied().unwrap_or(0)
    }

    /// `kind: count, ...` of every problem seen.
    pub fn summary(&self) -> String {
        let counts: Vec<String> = self.0.iter().map(|(k, v)| format!("{k}: {v}")).collect();
        counts.join(", ")
    }
}

/// Takes every message waiting on `sub` (at most 1000 per call, so that a flood on one topic
/// cannot starve the others), handing each, or its decoding error, to `on`. Returns whether
/// anything arrived.
pub fn drain<M: serde::de::DeserializeOwned + 'static>(
    sub: &Subscription<M>,
    mut on: impl FnMut(Result<M, String>),
) -> bool {
    let mut any = false;
    for _ in 0..1000 {
        match sub.take() {
            Ok(Some((m, _))) => on(Ok(m)),
            Ok(None) => break,
            Err(e) => on(Err(format!("{e:?}"))),
        }
        any = true;
    }
    any
}

/// What a node binary starts with: its arguments, its name (after `__node` remapping), its
/// typed parameters from the params files and `-p` overrides, and the runtime parameters every
/// node takes ([`RUNTIME_PARAMS`]).
pub struct NodeStart<P> {
    /// The parsed command line.
    pub args: RosArgs,
    /// The node's name.
    pub name: String,
    /// The node's parameters.
    pub params: P,
    /// The optional rerun sink (runtime parameters `rerun_url`, `rerun_save`); disabled when
    /// neither is set, and then every call on it is a no-op.
    pub recorder: uw_record::Recorder,
    /// How often to publish on `/diagnostics` (runtime parameter `diagnostics_period_s`; zero: never).
    pub diagnostics_period: std::time::Duration,
    /// Follow `/clock` instead of the system clock (runtime parameter `use_sim_time`).
    pub use_sim_time: bool,
    /// The runtime parameters' values, for the parameter services (read-only there).
    pub runtime_params: Vec<(String, ros2_client::ParameterValue)>,
}

/// Parameters every node takes besides its own (docs/nodes.md): `rerun_url` (stream to a rerun
/// viewer, e.g. `rerun+http://127.0.0.1:9876/proxy`) and `rerun_save` (record to this .rrd file,
/// written as `FILE.part` and renamed at shutdown), both empty by default; `diagnostics_period_s`
/// (how often the node publishes its status on `/diagnostics`, default 1; 0: never);
/// `use_sim_time` (stamp with the time on `/clock`, as a bag player publishes it; default false).
pub const RUNTIME_PARAMS: [&str; 4] = ["rerun_url", "rerun_save", "diagnostics_period_s", "use_sim_time"];

/// The runtime parameters, taken out of a node's merged parameters.
struct RuntimeParams {
    recorder: uw_record::Recorder,
    diagnostics_period: std::time::Duration,
    use_sim_time: bool,
    listed: Vec<(String, ros2_client::ParameterValue)>,
}

/// Removes the [`RUNTIME_PARAMS`] from `merged` and opens the recorder they ask for.
fn take_runtime_params(merged: &mut uw_common::params::Mapping, node: &str) -> anyhow::Result<RuntimeParams> {
    use ros2_client::ParameterValue as V;
    let mut take = |key: &str| -> anyhow::Result<Option<String>> {
        match merged.remove(key) {
            None => Ok(None),
            Some(serde_json::Value::String(s)) if s.is_empty() => Ok(None),
            Some(serde_json::Value::String(s)) => Ok(Some(s)),
            Some(other) => anyhow::bail!("parameters of {node}: {key}: expected a string, got {other:?}"),
        }
    };
    let url = take("rerun_url")?;
    let save = take("rerun_save")?;
    let period = match merged.remove("diagnostics_period_s") {
        None => 1.0,
        Some(v) => match v.as_f64() {
            Some(p) if p.is_finite() && (0.0..=3600.0).contains(&p) => p,
            _ => anyhow::bail!("parameters of {node}: diagnostics_period_s: expected seconds in 0..=3600, got {v}"),
        },
    };
    let use_sim_time = match merged.remove("use_sim_time") {
        None => false,
        Some(serde_json::Value::Bool(b)) => b,
        Some(other) => anyhow::bail!("parameters of {node}: use_sim_time: expected true or false, got {other}"),
    };
    let save_path = save.as_deref().map(std::path::Path::new);
    if let Some(dir) = save_path.and_then(std::path::Path::parent).filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .map_err(|e| anyhow::anyhow!("parameters of {node}: rerun_save: creating {}: {e}", dir.display()))?;
    }
    let recorder = uw_record::Recorder::create(save_path, url.as_deref())
        .map_err(|e| anyhow::anyhow!("parameters of {node}: rerun_url / rerun_save: {e:#}"))?;
    let listed = vec![
        ("rerun_url".to_string(), V::String(url.unwrap_or_default())),
        ("rerun_save".to_string(), V::String(save.unwrap_or_default())),
        ("diagnostics_period_s".to_string(), V::Double(period)),
        ("use_sim_time".to_string(), V::Boolean(use_sim_time)),
    ];
    Ok(RuntimeParams { recorder, diagnostics_period: std::time::Duration::from_secs_f64(period), use_sim_time, listed })
}

/// Parses `--ros-args`, sets up logging and loads the typed parameters of a node. With `--help`
/// it prints `params_doc` (the node's documented params file) and returns `None`.
pub fn start_node<P: serde::de::DeserializeOwned>(
    default_name: &str,
    params_doc: &str,
) -> anyhow::Result<Option<NodeStart<P>>> {
    let args = RosArgs::from_env()?;
    init_logging(&args);
    if args.rest.iter().any(|a| a == "--help" || a == "-h") {
        println!("{params_doc}");
        return Ok(None);
    }
    let name = args.node_name.clone().unwrap_or_else(|| default_name.to_string());
    let mut merged = params::collect(&args, &name, args.namespace.as_deref().unwrap_or("/"))?;
    let runtime = take_runtime_params(&mut merged, &name)?;
    let params = params::typed(&merged, &name)?;
    Ok(Some(NodeStart {
        args,
        name,
        params,
        recorder: runtime.recorder,
        diagnostics_period: runtime.diagnostics_period,
        use_sim_time: runtime.use_sim_time,
        runtime_params: runtime.listed,
    }))
}

/// Logging for node binaries: `RUST_LOG` or `--log-level`, default info, to stderr; once a
/// [`RosNode`] exists, the node's own records (not those of the DDS libraries) also go to
/// `/rosout` as rcl_interfaces/Log.
pub fn init_logging(args: &RosArgs) {
    let level = args.log_level.clone().unwrap_or_else(|| "info".into()).to_lowercase();
    let inner = env_logger::Builder::from_env(env_logger::Env::default().default_filter_or(level)).build();
    let max = inner.filter();
    if log::set_boxed_logger(Box::new(RosoutLogger { inner })).is_ok() {
        log::set_max_level(max);
    }
}

/// The `/rosout` writer of this process's node, once there is one.
static ROSOUT: std::sync::Mutex<Option<ros2_client::dds::NodeLoggingHandle>> = std::sync::Mutex::new(None);

thread_local! {
    /// Set while a record is forwarded, so that logging inside the DDS write is not forwarded again.
    static FORWARDING: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

struct RosoutLogger {
    inner: env_logger::Logger,
}

impl log::Log for RosoutLogger {
    fn enabled(&self, metadata: &log::Metadata<'_>) -> bool {
        self.inner.enabled(metadata)
    }

    fn log(&self, record: &log::Record<'_>) {
        if !self.inner.matches(record) {
            return;
        }
        self.inner.log(record);
        let target = record.target();
        let ours = !(target.starts_with("rustdds") || target.starts_with("ros2_client") || target.starts_with("mio"));
        if !ours || FORWARDING.with(|f| f.replace(true)) {
            return;
        }
        if let Ok(guard) = ROSOUT.try_lock()
            && let Some(handle) = guard.as_ref()
        {
            use ros2_client::dds::RosoutRaw;
            use ros2_client::log::LogLevel;
            let level = match record.level() {
                log::Level::Error => LogLevel::Error,
                log::Level::Warn => LogLevel::Warn,
                log::Level::Info => LogLevel::Info,
                log::Level::Debug | log::Level::Trace => LogLevel::Debug,
            };
            let name = handle.base_name().to_string();
            handle.rosout_raw(
                ros2_client::builtin_interfaces::Time::now(),
                level,
                &name,
                &record.args().to_string(),
                record.file().unwrap_or(""),
                record.module_path().unwrap_or(""),
                record.line().unwrap_or(0),
            );
        }
        FORWARDING.with(|f| f.set(false));
    }

    fn flush(&self) {
        self.inner.flush();
    }
}

#[cfg(test)]
mod tests {
    use super::resolve_topic;

    #[test]
    fn topics_resolve_to_absolute_names_after_remapping() {
        let remaps =
            vec![("camera/image_raw".to_string(), "/cam/raw".to_string()), ("/odom".into(), "nav/odom".into())];
        assert_eq!(resolve_topic("/", &[], "camera/enhanced"), "/camera/enhanced");
        assert_eq!(resolve_topic("/rov1", &[], "camera/enhanced"), "/rov1/camera/enhanced");
        assert_eq!(resolve_topic("/rov1", &[], "/tf_static"), "/tf_static");
        assert_eq!(resolve_topic("/rov1", &remaps, "camera/image_raw"), "/cam/raw");
        assert_eq!(resolve_topic("/", &remaps, "odom"), "/nav/odom");
        assert_eq!(resolve_topic("/rov1", &remaps, "odom"), "/rov1/odom");
    }
}
