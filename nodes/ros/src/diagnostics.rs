//! Node health: the counters every node keeps, logged every few seconds and published on
//! `/diagnostics` (diagnostic_msgs/DiagnosticArray, one status named after the node).
//!
//! Levels (docs/nodes.md):
//! - **ERROR**: the node says it cannot do its job (e.g. nerf_node's training stopped);
//! - **WARN**: in the last period a message was rejected or dropped, a problem was noted, the
//!   99th percentile of the processing latency exceeded [`LATENCY_WARN`], or the node reports a
//!   warning of its own (e.g. a queue more than half full);
//! - **OK** otherwise.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use uw_msgs::{DiagnosticArray, DiagnosticStatus, Header, KeyValue, Time};

use crate::{Problems, Publisher, Qos, RosNode};

/// A processing latency above this at the 99th percentile of a period makes the status WARN.
pub const LATENCY_WARN: Duration = Duration::from_secs(1);

/// Latencies of one period in quarter-octave bins from 10 µs (a fixed size, whatever the rate).
#[derive(Debug, Clone)]
struct LatencyHistogram {
    bins: [u32; Self::BINS],
    count: u64,
}

impl LatencyHistogram {
    /// 4 bins per doubling from 10 µs: the last bin (and everything above) starts at 10 µs·2^20 ≈ 10 s.
    const BINS: usize = 81;
    const FIRST_S: f64 = 1e-5;

    fn new() -> Self {
        LatencyHistogram { bins: [0; Self::BINS], count: 0 }
    }

    fn add(&mut self, secs: f64) {
        let bin = if secs.is_finite() && secs > Self::FIRST_S {
            ((secs / Self::FIRST_S).log2() * 4.0).floor().min((Self::BINS - 1) as f64) as usize
        } else {
            0
        };
        self.bins[bin] = self.bins[bin].saturating_add(1);
        self.count += 1;
    }

    /// The upper edge of the bin holding the `q` quantile (within 19 % above the true value); `None`
    /// without samples.
    fn quantile(&self, q: f64) -> Option<f64> {
        if self.count == 0 {
            return None;
        }
        let rank = (q * self.count as f64).ceil().max(1.0) as u64;
        let mut seen = 0u64;
        for (i, &n) in self.bins.iter().enumerate() {
            seen += n as u64;
            if seen >= rank {
                return Some(Self::FIRST_S * 2f64.powf((i + 1) as f64 / 4.0));
            }
        }
        None
    }
}

/// Counters a node keeps: reported in its log and on `/diagnostics`.
#[derive(Debug, Clone)]
pub struct Diagnostics {
    /// Messages received.
    pub frames_in: u64,
    /// Messages published.
    pub frames_out: u64,
    /// Messages that could not be decoded or processed.
    pub rejected: u64,
    /// Messages dropped by a full queue.
    pub dropped: u64,
    latency_sum: f64,
    latencies: LatencyHistogram,
    last_report: Option<Instant>,
}

impl Default for Diagnostics {
    fn default() -> Self {
        Diagnostics {
            frames_in: 0,
            frames_out: 0,
            rejected: 0,
            dropped: 0,
            latency_sum: 0.0,
            latencies: LatencyHistogram::new(),
            last_report: None,
        }
    }
}

impl Diagnostics {
    /// Counts a message published `latency` after its input arrived.
    pub fn published(&mut self, latency: Duration) {
        self.frames_out += 1;
        self.latency_sum += latency.as_secs_f64();
        self.latencies.add(latency.as_secs_f64());
    }

    /// Logs the counters every `period`.
    pub fn maybe_report(&mut self, node: &str, period: Duration) {
        let now = Instant::now();
        let due = self.last_report.is_none_or(|t| now.duration_since(t) >= period);
        if due {
            if self.last_report.is_some() {
                let mean = if self.frames_out > 0 { self.latency_sum / self.frames_out as f64 * 1e3 } else { 0.0 };
                log::info!(
                    "{node}: in {} out {} rejected {} dropped {} mean latency {mean:.1} ms",
                    self.frames_in,
                    self.frames_out,
                    self.rejected,
                    self.dropped
                );
            }
            self.last_report = Some(now);
        }
    }
}

/// What a node adds to its status: values of its own, and warnings or errors that set the level.
#[derive(Debug, Default, Clone)]
pub struct Health {
    values: Vec<KeyValue>,
    warnings: Vec<String>,
    errors: Vec<String>,
}

impl Health {
    /// A named value (`key` in snake_case, units in the name: `keyframe_queue`, `steps_per_s`).
    pub fn value(&mut self, key: &str, value: impl std::fmt::Display) -> &mut Self {
        self.values.push(KeyValue { key: key.to_string(), value: value.to_string() });
        self
    }

    /// Something to look at: the status is at least WARN.
    pub fn warn(&mut self, reason: impl Into<String>) -> &mut Self {
        self.warnings.push(reason.into());
        self
    }

    /// The node cannot do its job: the status is ERROR.
    pub fn error(&mut self, reason: impl Into<String>) -> &mut Self {
        self.errors.push(reason.into());
        self
    }
}

/// The totals at the start of a period, for rates and what is new in it.
#[derive(Debug, Clone)]
struct Snapshot {
    at: Instant,
    frames_in: u64,
    frames_out: u64,
    rejected: u64,
    dropped: u64,
    problems: BTreeMap<&'static str, u64>,
}

impl Snapshot {
    fn of(diag: &Diagnostics, problems: &Problems, at: Instant) -> Self {
        Snapshot {
            at,
            frames_in: diag.frames_in,
            frames_out: diag.frames_out,
            rejected: diag.rejected,
            dropped: diag.dropped,
            problems: problems.0.clone(),
        }
    }
}

/// Builds a node's status from its counters since `since` (and clears the period's latencies).
fn status(
    name: &str,
    hardware_id: &str,
    diag: &mut Diagnostics,
    problems: &Problems,
    since: &Snapshot,
    now: Instant,
    health: Health,
) -> DiagnosticStatus {
    let secs = now.duration_since(since.at).as_secs_f64().max(1e-3);
    let rate = |n: u64, before: u64| format!("{:.2}", n.saturating_sub(before) as f64 / secs);
    let ms = |s: Option<f64>| s.map_or_else(|| "none".to_string(), |s| format!("{:.1}", s * 1e3));
    let p50 = diag.latencies.quantile(0.5);
    let p99 = diag.latencies.quantile(0.99);
    let mut values = vec![
        KeyValue { key: "rate_in_hz".into(), value: rate(diag.frames_in, since.frames_in) },
        KeyValue { key: "rate_out_hz".into(), value: rate(diag.frames_out, since.frames_out) },
        KeyValue { key: "messages_in".into(), value: diag.frames_in.to_string() },
        KeyValue { key: "messages_out".into(), value: diag.frames_out.to_string() },
        KeyValue { key: "rejected".into(), value: diag.rejected.to_string() },
        KeyValue { key: "dropped".into(), value: diag.dropped.to_string() },
        KeyValue { key: "latency_p50_ms".into(), value: ms(p50) },
        KeyValue { key: "latency_p99_ms".into(), value: ms(p99) },
    ];
    if let Some(rss) = uw_common::proc::status_mib(None, "VmRSS") {
        values.push(KeyValue { key: "rss_mib".into(), value: format!("{rss:.1}") });
    }
    let mut warnings = Vec::new();
    let rejected = diag.rejected.saturating_sub(since.rejected);
    if rejected > 0 {
        warnings.push(format!("{rejected} rejected"));
    }
    let dropped = diag.dropped.saturating_sub(since.dropped);
    if dropped > 0 {
        warnings.push(format!("{dropped} dropped"));
    }
    for (kind, &n) in &problems.0 {
        values.push(KeyValue { key: format!("problem: {kind}"), value: n.to_string() });
        let new = n.saturating_sub(since.problems.get(kind).copied().unwrap_or(0));
        if new > 0 {
            warnings.push(format!("{kind} ×{new}"));
        }
    }
    if let Some(p99) = p99.filter(|&s| s > LATENCY_WARN.as_secs_f64()) {
        warnings.push(format!("latency p99 {:.0} ms", p99 * 1e3));
    }
    warnings.extend(health.warnings);
    values.extend(health.values);
    diag.latencies = LatencyHistogram::new();
    let (level, message) = if !health.errors.is_empty() {
        (DiagnosticStatus::LEVEL_ERROR, [health.errors, warnings].concat().join("; "))
    } else if !warnings.is_empty() {
        (DiagnosticStatus::LEVEL_WARN, format!("{} in the last {secs:.1} s", warnings.join("; ")))
    } else {
        (DiagnosticStatus::LEVEL_OK, "OK".to_string())
    };
    DiagnosticStatus { level, name: name.to_string(), message, hardware_id: hardware_id.to_string(), values }
}

/// Publishes a node's status on `/diagnostics` every period.
pub struct DiagnosticsPublisher {
    publisher: Option<Publisher<DiagnosticArray>>,
    name: String,
    hardware_id: String,
    period: Duration,
    since: Option<Snapshot>,
}

impl DiagnosticsPublisher {
    /// On `/diagnostics` every `period` (zero: never), as the status named after `node` (its
    /// fully qualified name without the leading slash), with `hardware_id` (what the node runs
    /// on: `cpu`, a GPU adapter).
    pub fn new(node: &mut RosNode, period: Duration, hardware_id: &str) -> anyhow::Result<Self> {
        let publisher = match period.is_zero() {
            true => None,
            false => Some(node.publisher::<DiagnosticArray>("/diagnostics", Qos::Reliable)?),
        };
        let ns = node.namespace().trim_matches('/');
        let name = if ns.is_empty() { node.name().to_string() } else { format!("{ns}/{}", node.name()) };
        Ok(DiagnosticsPublisher { publisher, name, hardware_id: hardware_id.to_string(), period, since: None })
    }

    /// True when the next status is due (the node then gathers its [`Health`] and calls
    /// [`publish`](Self::publish)).
    pub fn due(&self, now: Instant) -> bool {
        self.publisher.is_some() && self.since.as_ref().is_none_or(|s| now.duration_since(s.at) >= self.period)
    }

    /// Publishes the status (stamped `stamp`, the node's clock) and starts the next period. The
    /// first call only starts the first period. A failed write is returned, for the node to count.
    pub fn publish(
        &mut self,
        diag: &mut Diagnostics,
        problems: &Problems,
        health: Health,
        stamp: Time,
        now: Instant,
    ) -> Result<(), String> {
        let Some(publisher) = &self.publisher else { return Ok(()) };
        let next = Snapshot::of(diag, problems, now);
        let Some(since) = self.since.replace(next) else {
            diag.latencies = LatencyHistogram::new();
            return Ok(());
        };
        let status = status(&self.name, &self.hardware_id, diag, problems, &since, now, health);
        let msg = DiagnosticArray { header: Header { stamp, frame_id: String::new() }, status: vec![status] };
        publisher.publish(msg).map_err(|e| format!("{e:?}"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn value<'a>(s: &'a DiagnosticStatus, key: &str) -> &'a str {
        &s.values.iter().find(|v| v.key == key).unwrap_or_else(|| panic!("no {key} in {s:?}")).value
    }

    #[test]
    fn latency_quantiles_are_within_a_bin_above_the_truth() {
        let mut h = LatencyHistogram::new();
        assert_eq!(h.quantile(0.5), None);
        for i in 1..=1000 {
            h.add(i as f64 * 1e-3); // 1 ms .. 1 s
        }
        let p50 = h.quantile(0.5).unwrap();
        let p99 = h.quantile(0.99).unwrap();
        assert!((0.5..0.5 * 1.19).contains(&p50), "{p50}");
        assert!((0.99..0.99 * 1.19).contains(&p99), "{p99}");
        h.add(f64::NAN);
        h.add(1e6);
        h.add(-1.0);
        assert_eq!(h.count, 1003);
    }

    #[test]
    fn status_is_ok_then_warns_about_what_went_wrong_in_the_period_only() {
        let start = Instant::now();
        let mut diag = Diagnostics::default();
        let mut problems = Problems::default();
        let since = Snapshot::of(&diag, &problems, start);
        diag.frames_in = 20;
        for _ in 0..10 {
            diag.published(Duration::from_millis(20));
        }
        let mut health = Health::default();
        health.value("keyframe_queue", 3);
        let s = status("enhance_node", "cpu", &mut diag, &problems, &since, start + Duration::from_secs(2), health);
        assert_eq!(s.level, DiagnosticStatus::LEVEL_OK, "{s:?}");
        assert_eq!((s.name.as_str(), s.hardware_id.as_str(), s.message.as_str()), ("enhance_node", "cpu", "OK"));
        assert_eq!(value(&s, "rate_in_hz"), "10.00");
        assert_eq!(value(&s, "rate_out_hz"), "5.00");
        assert_eq!(value(&s, "keyframe_queue"), "3");
        let p50: f64 = value(&s, "latency_p50_ms").parse().unwrap();
        assert!((20.0..24.0).contains(&p50), "{p50}");

        // a rejected message, a problem and a slow output: WARN naming each
        let since = Snapshot::of(&diag, &problems, start + Duration::from_secs(2));
        diag.rejected += 1;
        problems.note("test", "odometry rejected", "non-finite");
        diag.published(Duration::from_secs(3));
        let s = status("n", "cpu", &mut diag, &problems, &since, start + Duration::from_secs(3), Health::default());
        assert_eq!(s.level, DiagnosticStatus::LEVEL_WARN, "{s:?}");
        for part in ["1 rejected", "odometry rejected ×1", "latency p99"] {
            assert!(s.message.contains(part), "{part}: {}", s.message);
        }
        assert_eq!(value(&s, "problem: odometry rejected"), "1");

        // nothing new: OK again, though the totals stay
        let since = Snapshot::of(&diag, &problems, start + Duration::from_secs(3));
        let s = status("n", "cpu", &mut diag, &problems, &since, start + Duration::from_secs(4), Health::default());
        assert_eq!(s.level, DiagnosticStatus::LEVEL_OK, "{s:?}");
        assert_eq!(value(&s, "rejected"), "1");
        assert_eq!(value(&s, "latency_p99_ms"), "none");

        // a node's own error wins
        let mut health = Health::default();
        health.error("training stopped: device lost");
        let s = status("n", "gpu", &mut diag, &problems, &since, start + Duration::from_secs(4), health);
        assert_eq!(s.level, DiagnosticStatus::LEVEL_ERROR);
        assert!(s.message.contains("device lost"), "{}", s.message);
    }
}
