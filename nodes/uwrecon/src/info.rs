//! `uwrecon info`: what `ros2 bag info` shows, from our reader.

use std::fmt::Write as _;

use serde::Serialize;
use uw_bag::{BagInfo, BagReader};

/// Per-topic line of the report.
#[derive(Debug, Clone, Serialize)]
pub struct TopicReport {
    /// Topic name.
    pub topic: String,
    /// Message type (`pkg/msg/Type`).
    pub type_name: String,
    /// Messages on the topic.
    pub count: u64,
    /// Serialization format (`cdr`).
    pub serialization_format: String,
    /// Average rate over the bag's duration in Hz.
    pub rate_hz: f64,
    /// Recorded QoS, if understood.
    pub qos: Option<String>,
}

/// The whole report (also printed as JSON with `--json`).
#[derive(Debug, Clone, Serialize)]
pub struct InfoReport {
    /// The file.
    pub path: String,
    /// Size in bytes.
    pub size_bytes: u64,
    /// MCAP profile.
    pub profile: String,
    /// Chunk compressions.
    pub compression: Vec<String>,
    /// Whether the bag has a usable index (summary with chunk indexes).
    pub indexed: bool,
    /// Duration in seconds.
    pub duration_s: f64,
    /// First log time in ns.
    pub start_ns: Option<u64>,
    /// Last log time in ns.
    pub end_ns: Option<u64>,
    /// Messages in all.
    pub messages: u64,
    /// Topics, by name.
    pub topics: Vec<TopicReport>,
    /// Damage found by the scan of an unindexed bag (statistics cover what came before it).
    pub damage: Option<String>,
}

/// Builds the report of a bag.
pub fn report(bag: &BagReader) -> Result<InfoReport, uw_bag::BagError> {
    let info: BagInfo = bag.info()?;
    let duration = info.duration_secs();
    let topics = info
        .topics
        .values()
        .map(|(ch, count)| TopicReport {
            topic: ch.topic.clone(),
            type_name: ch.type_name.clone(),
            count: *count,
            serialization_format: ch.message_encoding.clone(),
            rate_hz: if duration > 0.0 && *count > 1 { (*count - 1) as f64 / duration } else { 0.0 },
            qos: ch.qos.map(|q| format!("{q:?}")),
        })
        .collect();
    Ok(InfoReport {
        path: bag.path().display().to_string(),
        size_bytes: info.file_size,
        profile: info.profile.clone(),
        compression: info.compression.clone(),
        indexed: info.indexed,
        duration_s: duration,
        start_ns: info.start_time,
        end_ns: info.end_time,
        messages: info.message_count,
        topics,
        damage: info.damage.clone(),
    })
}

/// UTC date and time of a nanosecond epoch stamp, ISO 8601.
pub fn format_utc(ns: u64) -> String {
    let secs = ns / 1_000_000_000;
    let millis = (ns % 1_000_000_000) / 1_000_000;
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    // civil-from-days (Howard Hinnant)
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = if m <= 2 { y + 1 } else { y };
    format!("{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}.{millis:03}Z", rem / 3600, rem % 3600 / 60, rem % 60)
}

fn human_size(bytes: u64) -> String {
    let units = ["B", "KiB", "MiB", "GiB", "TiB"];
    let mut v = bytes as f64;
    let mut u = 0;
    while v >= 1024.0 && u + 1 < units.len() {
        v /= 1024.0;
        u += 1;
    }
    format!("{v:.1} {}", units[u])
}

/// The report as text, laid out like `ros2 bag info`.
pub fn render_text(r: &InfoReport) -> String {
    let mut s = String::new();
    let stamp = |t: Option<u64>| {
        t.map(|t| format!("{} ({}.{:09})", format_utc(t), t / 1_000_000_000, t % 1_000_000_000))
            .unwrap_or_else(|| "-".into())
    };
    let _ = writeln!(s, "Files:             {}", r.path);
    let _ = writeln!(s, "Bag size:          {}", human_size(r.size_bytes));
    let _ = writeln!(
        s,
        "Storage id:        mcap (profile {:?}{})",
        r.profile,
        if r.indexed { ", indexed" } else { ", no index: scanned" }
    );
    let _ = writeln!(s, "Duration:          {:.3}s", r.duration_s);
    let _ = writeln!(s, "Start:             {}", stamp(r.start_ns));
    let _ = writeln!(s, "End:               {}", stamp(r.end_ns));
    let _ = writeln!(s, "Messages:          {}", r.messages);
    let comp = if r.compression.is_empty() {
        "none".to_string()
    } else {
        r.compression.iter().map(|c| if c.is_empty() { "none" } else { c }).collect::<Vec<_>>().join(", ")
    };
    let _ = writeln!(s, "Compression:       {comp}");
    if let Some(d) = &r.damage {
        let _ = writeln!(s, "Damaged:           {d}");
    }
    let width = r.topics.iter().map(|t| t.topic.len()).max().unwrap_or(0);
    for (i, t) in r.topics.iter().enumerate() {
        let head = if i == 0 { "Topic information: " } else { "                   " };
        let _ = writeln!(
            s,
            "{head}Topic: {:width$} | Type: {} | Count: {} | Serialization Format: {} | Rate: {:.2} Hz{}",
            t.topic,
            t.type_name,
            t.count,
            t.serialization_format,
            t.rate_hz,
            t.qos.as_ref().map(|q| format!(" | QoS: {q}")).unwrap_or_default()
        );
    }
    s
}

#[cfg(test)]
mod tests {
    #[test]
    fn utc() {
        assert_eq!(super::format_utc(0), "1970-01-01T00:00:00.000Z");
        assert_eq!(super::format_utc(1_700_000_000_250_000_000), "2023-11-14T22:13:20.250Z");
    }
}
