//! MCAP bags in rosbag2's conventions (profile `ros2`, schema encoding `ros2msg`, message
//! encoding `cdr`, channel metadata `offered_qos_profiles`).
//!
//! [`BagReader`] memory-maps the file and streams messages (a multi-GB bag is never read into
//! memory). With a summary section and chunk indexes, messages come in log-time order through
//! the index, filtered by topic and time range before any chunk is decompressed; without one
//! (a bag cut short by a crash, or an unchunked file) they come in file order, and reading
//! stops with an error at the first damaged record, after every good message before it.
//!
//! [`BagWriter`] writes to `NAME.part` beside the target and renames it into place when
//! finished, so a kill leaves either the previous file or the complete new one.

mod chunk;
mod qos;
mod reader;
mod writer;

pub use qos::TopicQos;
pub use reader::{BagInfo, BagMessage, BagReader, ChannelInfo, MessageIter, ReadOptions};
pub use writer::{BagCompression, BagWriter, WriterOptions};

use std::path::PathBuf;

/// Largest record (chunk, compressed or not) we agree to decompress or hold: 1 GiB.
pub const MAX_RECORD_LEN: usize = 1 << 30;

/// What went wrong with a bag.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    /// The file could not be opened, mapped, written or renamed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The MCAP structure is damaged (bad magic, truncated record, bad CRC, ...).
    #[error("{path}: MCAP read error after {after_messages} good messages{}: {source}", last_time.map(|t| format!(" (last log time {t} ns)")).unwrap_or_default())]
    Mcap {
        /// The file.
        path: PathBuf,
        /// Messages yielded before the error.
        after_messages: u64,
        /// Log time of the last good message.
        last_time: Option<u64>,
        /// The MCAP library's error.
        #[source]
        source: mcap::McapError,
    },
    /// Writing MCAP failed.
    #[error("{path}: MCAP write error: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The MCAP library's error.
        #[source]
        source: mcap::McapError,
    },
    /// A message is of another type than the caller asked for.
    #[error("topic {topic}: message type is {found:?}, expected {expected}")]
    TypeMismatch {
        /// Topic.
        topic: String,
        /// What the caller wanted.
        expected: &'static str,
        /// The channel's schema name.
        found: String,
    },
    /// A channel's encodings are not ros2msg/cdr.
    #[error(
        "topic {topic}: message encoding {message_encoding:?} / schema encoding {schema_encoding:?} is not cdr / ros2msg"
    )]
    Encoding {
        /// Topic.
        topic: String,
        /// The channel's message encoding.
        message_encoding: String,
        /// The schema's encoding.
        schema_encoding: String,
    },
    /// The CDR payload does not decode.
    #[error("topic {topic}, message at log time {log_time} ns: {source}")]
    Decode {
        /// Topic.
        topic: String,
        /// Log time of the message.
        log_time: u64,
        /// The decoder's error.
        #[source]
        source: uw_msgs::CdrError,
    },
    /// A topic was added twice with different types, or a message names an unknown topic.
    #[error("topic {0}: {1}")]
    Topic(String, String),
}
