//! Atomic MCAP writer in rosbag2's conventions.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use uw_msgs::RosMessage;

use crate::{BagError, TopicQos};

/// Chunk compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BagCompression {
    /// No compression.
    None,
    /// zstd (rosbag2's default for MCAP).
    #[default]
    Zstd,
    /// lz4 frames.
    Lz4,
}

/// How to write a bag.
#[derive(Debug, Clone)]
pub struct WriterOptions {
    /// Chunk compression (default zstd).
    pub compression: BagCompression,
    /// Target uncompressed chunk size in bytes (default 4 MiB); `None` writes no chunks.
    pub chunk_size: Option<u64>,
}

impl Default for WriterOptions {
    fn default() -> Self {
        WriterOptions { compression: BagCompression::Zstd, chunk_size: Some(4 << 20) }
    }
}

/// Writes a bag to `PATH.part` and renames it to `PATH` in [`BagWriter::finish`].
pub struct BagWriter {
    path: PathBuf,
    part_path: PathBuf,
    inner: Option<mcap::Writer<BufWriter<File>>>,
    schemas: HashMap<String, u16>,
    channels: HashMap<String, (u16, String)>,
    sequences: HashMap<u16, u32>,
}

impl BagWriter {
    /// Starts a bag at `path` (written as `path.part` until finished).
    pub fn create(path: impl AsRef<Path>, options: &WriterOptions) -> Result<Self, BagError> {
        let path = path.as_ref().to_path_buf();
        let mut part = path.clone().into_os_string();
        part.push(".part");
        let part_path = PathBuf::from(part);
        let io = |source| BagError::Io { path: part_path.clone(), source };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let file = File::create(&part_path).map_err(io)?;
        let compression = match options.compression {
            BagCompression::None => None,
            BagCompression::Zstd => Some(mcap::Compression::Zstd),
            BagCompression::Lz4 => Some(mcap::Compression::Lz4),
        };
        let writer = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("uwrecon ", env!("CARGO_PKG_VERSION")))
            .compression(compression)
            .use_chunks(options.chunk_size.is_some())
            .chunk_size(options.chunk_size)
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(|source| BagError::Write { path: part_path.clone(), source })?;
        Ok(BagWriter {
            path,
            part_path,
            inner: Some(writer),
            schemas: HashMap::new(),
            channels: HashMap::new(),
            sequences: HashMap::new(),
        })
    }

    fn writer(&mut self) -> Result<&mut mcap::Writer<BufWriter<File>>, BagError> {
        let path = self.part_path.clone();
        self.inner.as_mut().ok_or_else(|| BagError::Topic(path.display().to_string(), "bag already finished".into()))
    }

    /// Declares a topic of type `M` with its QoS; returns its channel id. Declaring the same
    /// topic again with the same type returns the same id.
    pub fn add_topic<M: RosMessage>(&mut self, topic: &str, qos: TopicQos) -> Result<u16, BagError> {
        self.add_topic_raw(topic, M::ROS_NAME, &M::definition(), qos)
    }

    /// Declares a topic by type name and message definition text.
    pub fn add_topic_raw(
        &mut self,
        topic: &str,
        type_name: &str,
        definition: &str,
        qos: TopicQos,
    ) -> Result<u16, BagError> {
        if let Some((id, ty)) = self.channels.get(topic) {
            if ty == type_name {
                return Ok(*id);
            }
            return Err(BagError::Topic(topic.into(), format!("already declared as {ty}, not {type_name}")));
        }
        let path = self.part_path.clone();
        let werr = |source| BagError::Write { path: path.clone(), source };
        let schema_id = match self.schemas.get(type_name) {
            Some(id) => *id,
            None => {
                let id = self.writer()?.add_schema(type_name, "ros2msg", definition.as_bytes()).map_err(werr)?;
                self.schemas.insert(type_name.to_string(), id);
                id
            }
        };
        let metadata = BTreeMap::from([("offered_qos_profiles".to_string(), qos.to_rosbag2_yaml())]);
        let id = self.writer()?.add_channel(schema_id, topic, "cdr", &metadata).map_err(werr)?;
        self.channels.insert(topic.to_string(), (id, type_name.to_string()));
        Ok(id)
    }

    /// Encodes and writes one message on a declared topic (publish time = log time).
    pub fn write<M: RosMessage>(&mut self, topic: &str, log_time: u64, msg: &M) -> Result<(), BagError> {
        let Some((id, ty)) = self.channels.get(topic).cloned() else {
            return Err(BagError::Topic(topic.into(), "not declared with add_topic".into()));
        };
        if ty != M::ROS_NAME {
            return Err(BagError::TypeMismatch { topic: topic.into(), expected: M::ROS_NAME, found: ty });
        }
        let payload =
            uw_msgs::encode(msg).map_err(|source| BagError::Decode { topic: topic.into(), log_time, source })?;
        self.write_raw(id, log_time, log_time, &payload)
    }

    /// Writes an already serialized payload (CDR with encapsulation header) on a channel.
    pub fn write_raw(
        &mut self,
        channel_id: u16,
        log_time: u64,
        publish_time: u64,
        payload: &[u8],
    ) -> Result<(), BagError> {
        let seq = self.sequences.entry(channel_id).or_insert(0);
        *seq = seq.wrapping_add(1);
        let header = mcap::records::MessageHeader { channel_id, sequence: *seq, log_time, publish_time };
        let path = self.part_path.clone();
        self.writer()?.write_to_known_channel(&header, payload).map_err(|source| BagError::Write { path, source })
    }

    /// Closes the current chunk and hands everything written so far to the OS, so that a crash
    /// after this loses nothing before it (a recorder calls this periodically).
    pub fn flush(&mut self) -> Result<(), BagError> {
        let path = self.part_path.clone();
        self.writer()?.flush().map_err(|source| BagError::Write { path, source })
    }

    /// Writes the summary, syncs the file and renames it into place.
    pub fn finish(mut self) -> Result<PathBuf, BagError> {
        let Some(mut writer) = self.inner.take() else {
            return Ok(self.path.clone());
        };
        let part = self.part_path.clone();
        writer.finish().map_err(|source| BagError::Write { path: part.clone(), source })?;
        let buf = writer.into_inner();
        let io = |source| BagError::Io { path: part.clone(), source };
        let file = buf.into_inner().map_err(|e| io(e.into_error()))?;
        file.sync_all().map_err(io)?;
        drop(file);
        std::fs::rename(&part, &self.path).map_err(io)?;
        if let Some(dir) = self.path.parent().filter(|d| !d.as_os_str().is_empty())
            && let Ok(d) = File::open(dir)
        {
            let _ = d.sync_all();
        }
        Ok(self.path.clone())
    }
}

// Dropping a BagWriter without `finish` (an error path) lets mcap's writer complete the
// `.part` file with its summary; the target path is never touched. A killed process leaves a
// `.part` file readable up to its last complete chunk.
