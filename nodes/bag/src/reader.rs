//! Streaming MCAP reader.

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use mcap::records::ChunkIndex;
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
use uw_msgs::{RosMessage, normalize_type_name};

use crate::chunk::{CHUNK_OPCODE, decode_chunk, for_each_record, read_summary};
use crate::{BagError, MAX_RECORD_LEN, TopicQos};

/// The largest record (and decompressed chunk) accepted from a file of `file_len` bytes:
/// [`MAX_RECORD_LEN`], and no more than 1024 times the file, so that a corrupt header cannot
/// make a small file allocate (and zero) a gigabyte.
fn record_limit(file_len: usize) -> usize {
    MAX_RECORD_LEN.min(file_len.saturating_mul(1024).max(16 << 20))
}

/// A channel (topic) of the bag.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelInfo {
    /// MCAP channel id.
    pub id: u16,
    /// Topic name.
    pub topic: String,
    /// Message type, normalized to `pkg/msg/Type` (empty when the channel has no schema).
    pub type_name: String,
    /// Schema encoding (`ros2msg` for rosbag2 bags).
    pub schema_encoding: String,
    /// Schema text (the message definition).
    pub schema_text: String,
    /// Message encoding (`cdr` for rosbag2 bags).
    pub message_encoding: String,
    /// QoS recorded in `offered_qos_profiles`, when present and understood.
    pub qos: Option<TopicQos>,
}

impl ChannelInfo {
    fn from_mcap(ch: &mcap::Channel<'_>) -> Self {
        let schema = ch.schema.as_ref().map(|s| (s.name.as_str(), s.encoding.as_str(), &s.data[..]));
        Self::from_parts(ch.id, &ch.topic, &ch.message_encoding, &ch.metadata, schema)
    }

    /// From a channel record and its schema (name, encoding, data), if it has one.
    fn from_parts(
        id: u16,
        topic: &str,
        message_encoding: &str,
        metadata: &BTreeMap<String, String>,
        schema: Option<(&str, &str, &[u8])>,
    ) -> Self {
        let (type_name, schema_encoding, schema_text) = match schema {
            Some((name, encoding, data)) => {
                (normalize_type_name(name), encoding.to_string(), String::from_utf8_lossy(data).into_owned())
            }
            None => (String::new(), String::new(), String::new()),
        };
        ChannelInfo {
            id,
            topic: topic.to_string(),
            type_name,
            schema_encoding,
            schema_text,
            message_encoding: message_encoding.to_string(),
            qos: metadata.get("offered_qos_profiles").and_then(|t| TopicQos::from_rosbag2_yaml(t)),
        }
    }

    /// True when messages are CDR with a ros2msg schema (what we can decode).
    pub fn is_ros2_cdr(&self) -> bool {
        self.message_encoding == "cdr" && (self.schema_encoding == "ros2msg" || self.schema_encoding == "ros2idl")
    }
}

/// One message of the bag.
#[derive(Debug, Clone)]
pub struct BagMessage<'a> {
    /// Its channel.
    pub channel: Arc<ChannelInfo>,
    /// Sequence number written by the recorder.
    pub sequence: u32,
    /// Log (receive) time in ns.
    pub log_time: u64,
    /// Publish time in ns.
    pub publish_time: u64,
    /// Serialized payload (CDR with encapsulation header for rosbag2 bags).
    pub data: Cow<'a, [u8]>,
}

impl BagMessage<'_> {
    /// Decodes the payload as `M`, checking the channel's type and encodings first.
    pub fn decode<M: RosMessage>(&self) -> Result<M, BagError> {
        let ch = &self.channel;
        if !ch.is_ros2_cdr() {
            return Err(BagError::Encoding {
                topic: ch.topic.clone(),
                message_encoding: ch.message_encoding.clone(),
                schema_encoding: ch.schema_encoding.clone(),
            });
        }
        if ch.type_name != M::ROS_NAME {
            return Err(BagError::TypeMismatch {
                topic: ch.topic.clone(),
                expected: M::ROS_NAME,
                found: ch.type_name.clone(),
            });
        }
        uw_msgs::decode(&self.data).map_err(|source| BagError::Decode {
            topic: ch.topic.clone(),
            log_time: self.log_time,
            source,
        })
    }
}

/// Which messages to read.
#[derive(Debug, Clone, Default)]
pub struct ReadOptions {
    /// Only these topics (all when `None`).
    pub topics: Option<Vec<String>>,
    /// Only messages with log time ≥ this (ns).
    pub start: Option<u64>,
    /// Only messages with log time < this (ns).
    pub end: Option<u64>,
}

impl ReadOptions {
    fn wants(&self, topic: &str, log_time: u64) -> bool {
        self.topics.as_ref().is_none_or(|t| t.iter().any(|x| x == topic))
            && self.start.is_none_or(|s| log_time >= s)
            && self.end.is_none_or(|e| log_time < e)
    }
}

/// Per-topic statistics of a bag, as `ros2 bag info` shows them.
#[derive(Debug, Clone, Default)]
pub struct BagInfo {
    /// MCAP profile (`ros2` for rosbag2).
    pub profile: String,
    /// Size of the file in bytes.
    pub file_size: u64,
    /// Messages in all.
    pub message_count: u64,
    /// First log time (ns), if any message.
    pub start_time: Option<u64>,
    /// Last log time (ns), if any message.
    pub end_time: Option<u64>,
    /// Chunk compressions seen (`zstd`, `lz4`, `` for none).
    pub compression: Vec<String>,
    /// True when statistics came from the summary (no full scan).
    pub indexed: bool,
    /// Per topic: channel and message count, by topic name.
    pub topics: BTreeMap<String, (ChannelInfo, u64)>,
    /// Where a scan of an unindexed bag stopped at damage: the statistics cover what came
    /// before it.
    pub damage: Option<String>,
}

impl BagInfo {
    /// Duration between first and last message in seconds.
    pub fn duration_secs(&self) -> f64 {
        match (self.start_time, self.end_time) {
            (Some(s), Some(e)) => (e.saturating_sub(s)) as f64 * 1e-9,
            _ => 0.0,
        }
    }
}

/// The bytes of a bag: a file mapped into memory, or bytes already in memory.
enum BagBytes {
    Mapped(memmap2::Mmap),
    Owned(Vec<u8>),
}

impl std::ops::Deref for BagBytes {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        match self {
            BagBytes::Mapped(m) => m,
            BagBytes::Owned(v) => v,
        }
    }
}

/// An open bag (memory-mapped).
pub struct BagReader {
    path: PathBuf,
    map: BagBytes,
    summary: Option<mcap::Summary>,
}

impl std::fmt::Debug for BagReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BagReader").field("path", &self.path).field("indexed", &self.is_indexed()).finish()
    }
}

impl BagReader {
    /// Opens and maps a bag and reads its summary if it has a usable one.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, BagError> {
        let path = path.as_ref().to_path_buf();
        let io = |source| BagError::Io { path: path.clone(), source };
        let file = std::fs::File::open(&path).map_err(io)?;
        // SAFETY: the map is read-only; a bag is not modified while we read it (a recorder
        // writes to `.part` files and renames them when done).
        let map = unsafe { memmap2::Mmap::map(&file) }.map_err(io)?;
        Self::from_map(path, BagBytes::Mapped(map))
    }

    /// Reads a bag held in memory; `name` stands for its path in errors.
    pub fn from_bytes(bytes: Vec<u8>, name: impl Into<PathBuf>) -> Result<Self, BagError> {
        Self::from_map(name.into(), BagBytes::Owned(bytes))
    }

    fn from_map(path: PathBuf, map: BagBytes) -> Result<Self, BagError> {
        if !map.starts_with(mcap::MAGIC) {
            return Err(BagError::Mcap { path, after_messages: 0, last_time: None, source: mcap::McapError::BadMagic });
        }
        // A missing or damaged summary is not fatal: we fall back to a linear scan.
        let summary = match read_summary(&map) {
            Ok(s) => s.filter(|s| !s.chunk_indexes.is_empty()),
            Err(mcap::McapError::BadMagic) => {
                log::info!("{}: no end magic (recording cut short?); reading linearly", path.display());
                None
            }
            Err(e) => {
                log::warn!("{}: summary unreadable ({e}); reading linearly", path.display());
                None
            }
        };
        Ok(BagReader { path, map, summary })
    }

    /// The file path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// True when reads go through the chunk index (log-time order, filtered seeks).
    pub fn is_indexed(&self) -> bool {
        self.summary.is_some()
    }

    /// Channels of the bag (from the summary, or from a scan of the whole file).
    pub fn channels(&self) -> Result<Vec<Arc<ChannelInfo>>, BagError> {
        Ok(self.info()?.topics.into_values().map(|(c, _)| Arc::new(c)).collect())
    }

    /// Statistics like `ros2 bag info`: from the summary when it has them, else by a scan.
    pub fn info(&self) -> Result<BagInfo, BagError> {
        let mut info = BagInfo { file_size: self.map.len() as u64, ..Default::default() };
        info.profile = read_profile(&self.map).unwrap_or_default();
        if let Some(summary) = &self.summary
            && let Some(stats) = &summary.stats
        {
            info.indexed = true;
            info.message_count = stats.message_count;
            if stats.message_count > 0 {
                info.start_time = Some(stats.message_start_time);
                info.end_time = Some(stats.message_end_time);
            }
            let mut comp: Vec<String> = summary.chunk_indexes.iter().map(|c| c.compression.clone()).collect();
            comp.sort();
            comp.dedup();
            info.compression = comp;
            for (id, ch) in &summary.channels {
                let count = stats.channel_message_counts.get(id).copied().unwrap_or(0);
                info.topics.insert(ch.topic.clone(), (ChannelInfo::from_mcap(ch), count));
            }
            return Ok(info);
        }
        for msg in self.messages(&ReadOptions::default())? {
            let msg = match msg {
                Ok(m) => m,
                Err(e) => {
                    info.damage = Some(e.to_string());
                    break;
                }
            };
            info.message_count += 1;
            info.start_time = Some(info.start_time.map_or(msg.log_time, |s| s.min(msg.log_time)));
            info.end_time = Some(info.end_time.map_or(msg.log_time, |e| e.max(msg.log_time)));
            let entry = info.topics.entry(msg.channel.topic.clone()).or_insert_with(|| ((*msg.channel).clone(), 0));
            entry.1 += 1;
        }
        Ok(info)
    }

    /// Iterates over messages: log-time order through the index when there is one, else file
    /// order. The iterator yields an error and then ends at the first damaged record.
    pub fn messages(&self, options: &ReadOptions) -> Result<MessageIter<'_>, BagError> {
        let inner = match &self.summary {
            Some(summary) => {
                let channels: HashMap<u16, Arc<ChannelInfo>> =
                    summary.channels.iter().map(|(id, c)| (*id, Arc::new(ChannelInfo::from_mcap(c)))).collect();
                let wanted: Option<Vec<u16>> = options
                    .topics
                    .as_ref()
                    .map(|t| channels.values().filter(|c| t.contains(&c.topic)).map(|c| c.id).collect());
                // Chunks that may hold wanted messages, in the order their messages begin.
                let mut chunks: Vec<ChunkIndex> = summary
                    .chunk_indexes
                    .iter()
                    .filter(|c| options.start.is_none_or(|s| c.message_end_time >= s))
                    .filter(|c| options.end.is_none_or(|e| c.message_start_time < e))
                    .filter(|c| match &wanted {
                        None => true,
                        // without message indexes we cannot tell which channels a chunk holds
                        Some(ids) => {
                            c.message_index_offsets.is_empty()
                                || ids.iter().any(|id| c.message_index_offsets.contains_key(id))
                        }
                    })
                    .cloned()
                    .collect();
                chunks.sort_by_key(|c| (c.message_start_time, c.chunk_start_offset));
                Inner::Indexed(Box::new(IndexedState {
                    chunks,
                    next_chunk: 0,
                    pending: BinaryHeap::new(),
                    order: 0,
                    channels,
                }))
            }
            None => Inner::Linear(Box::new(LinearState::new(self.map.len()))),
        };
        Ok(MessageIter { bag: self, options: options.clone(), inner, yielded: 0, last_time: None, done: false })
    }

    fn mcap_err(&self, after_messages: u64, last_time: Option<u64>, source: mcap::McapError) -> BagError {
        BagError::Mcap { path: self.path.clone(), after_messages, last_time, source }
    }
}

/// The profile from the MCAP header record.
fn read_profile(map: &[u8]) -> Option<String> {
    let mut reader =
        mcap::read::LinearReader::new_with_options(map, mcap::read::Options::IgnoreEndMagic.into()).ok()?;
    match reader.next()? {
        Ok(mcap::records::Record::Header(h)) => Some(h.profile),
        _ => None,
    }
}

/// A message decoded from a chunk, waiting for its turn in log-time order.
struct Pending {
    log_time: u64,
    order: u64,
    channel: Arc<ChannelInfo>,
    sequence: u32,
    publish_time: u64,
    data: Vec<u8>,
}

impl PartialEq for Pending {
    fn eq(&self, other: &Self) -> bool {
        (self.log_time, self.order) == (other.log_time, other.order)
    }
}
impl Eq for Pending {}
impl PartialOrd for Pending {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Pending {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        (self.log_time, self.order).cmp(&(other.log_time, other.order))
    }
}

/// Log-time merge over the chunk index: a chunk is decompressed (and its CRC checked) only
/// when its first message is due, so only chunks whose time ranges overlap are held at once.
struct IndexedState {
    chunks: Vec<ChunkIndex>,
    next_chunk: usize,
    pending: BinaryHeap<Reverse<Pending>>,
    order: u64,
    channels: HashMap<u16, Arc<ChannelInfo>>,
}

impl IndexedState {
    /// Decompresses one chunk record, checks its CRC and queues its messages.
    fn load_chunk(&mut self, map: &[u8], index: &ChunkIndex) -> Result<(), mcap::McapError> {
        let start = usize::try_from(index.chunk_start_offset).map_err(|_| mcap::McapError::UnexpectedEof)?;
        let len = usize::try_from(index.chunk_length).map_err(|_| mcap::McapError::UnexpectedEof)?;
        let limit = record_limit(map.len());
        if len > limit || index.uncompressed_size > limit as u64 {
            return Err(mcap::McapError::ChunkTooLarge(index.uncompressed_size.max(index.chunk_length)));
        }
        let record =
            start.checked_add(len).and_then(|end| map.get(start..end)).ok_or(mcap::McapError::UnexpectedEof)?;
        // opcode, length, body
        let body = match record.split_first() {
            Some((&CHUNK_OPCODE, rest)) if rest.len() >= 8 => &rest[8..],
            _ => return Err(mcap::McapError::UnexpectedEof),
        };
        let records = decode_chunk(body, limit)?;
        for_each_record(&records, |opcode, data| {
            if let mcap::records::Record::Message { header, data } = mcap::read::parse_record(opcode, data)? {
                let channel = self
                    .channels
                    .get(&header.channel_id)
                    .cloned()
                    .ok_or(mcap::McapError::UnknownChannel(header.sequence, header.channel_id))?;
                self.order += 1;
                self.pending.push(Reverse(Pending {
                    log_time: header.log_time,
                    order: self.order,
                    channel,
                    sequence: header.sequence,
                    publish_time: header.publish_time,
                    data: data.into_owned(),
                }));
            }
            Ok(())
        })
    }

    fn next(&mut self, map: &[u8]) -> Option<Result<Pending, mcap::McapError>> {
        loop {
            let due = match (self.pending.peek(), self.chunks.get(self.next_chunk)) {
                (_, None) => false,
                (None, Some(_)) => true,
                (Some(Reverse(p)), Some(c)) => c.message_start_time <= p.log_time,
            };
            if !due {
                return self.pending.pop().map(|Reverse(p)| Ok(p));
            }
            let index = self.chunks[self.next_chunk].clone();
            self.next_chunk += 1;
            if let Err(e) = self.load_chunk(map, &index) {
                return Some(Err(e));
            }
        }
    }
}

enum Inner {
    Indexed(Box<IndexedState>),
    Linear(Box<LinearState>),
}

/// Reading a bag front to back (no usable summary): records in file order, chunks decoded by
/// [`decode_chunk`] as they come, with every record length and chunk size bounded by
/// [`record_limit`] before anything is allocated (mcap's own `MessageStream` sets no bound).
struct LinearState {
    reader: LinearReader,
    limit: usize,
    /// Bytes of the file handed to the reader so far.
    offset: usize,
    records: LinearRecords,
}

/// What the records read so far define: schemas, channels, and messages not yet handed out.
#[derive(Default)]
struct LinearRecords {
    /// Schemas by id: name, encoding, data.
    schemas: HashMap<u16, (String, String, Vec<u8>)>,
    channels: HashMap<u16, Arc<ChannelInfo>>,
    /// Messages of the last chunk not yet handed out.
    queued: std::collections::VecDeque<Pending>,
}

impl LinearRecords {
    /// Takes in one record (outside a chunk or inside one); messages are queued.
    fn record(&mut self, opcode: u8, data: &[u8]) -> Result<(), mcap::McapError> {
        use mcap::records::Record;
        match mcap::read::parse_record(opcode, data)? {
            Record::Schema { header, data } => {
                self.schemas.insert(header.id, (header.name, header.encoding, data.into_owned()));
            }
            Record::Channel(c) => {
                let schema = match c.schema_id {
                    0 => None,
                    id => match self.schemas.get(&id) {
                        Some((name, encoding, data)) => Some((name.as_str(), encoding.as_str(), &data[..])),
                        None => return Err(mcap::McapError::UnknownSchema(c.topic, id)),
                    },
                };
                let info = ChannelInfo::from_parts(c.id, &c.topic, &c.message_encoding, &c.metadata, schema);
                self.channels.insert(c.id, Arc::new(info));
            }
            Record::Message { header, data } => {
                let channel = self
                    .channels
                    .get(&header.channel_id)
                    .cloned()
                    .ok_or(mcap::McapError::UnknownChannel(header.sequence, header.channel_id))?;
                self.queued.push_back(Pending {
                    log_time: header.log_time,
                    order: 0,
                    channel,
                    sequence: header.sequence,
                    publish_time: header.publish_time,
                    data: data.into_owned(),
                });
            }
            _ => {}
        }
        Ok(())
    }
}

impl LinearState {
    fn new(file_len: usize) -> Self {
        let limit = record_limit(file_len);
        // chunks come out whole and are decoded by `decode_chunk`
        let options = LinearReaderOptions::default()
            .with_skip_end_magic(true)
            .with_emit_chunks(true)
            .with_record_length_limit(limit);
        LinearState {
            reader: LinearReader::new_with_options(options),
            limit,
            offset: 0,
            records: LinearRecords::default(),
        }
    }

    fn next(&mut self, map: &[u8]) -> Option<Result<Pending, mcap::McapError>> {
        loop {
            if let Some(p) = self.records.queued.pop_front() {
                return Some(Ok(p));
            }
            let done = match self.reader.next_event()? {
                Err(e) => Err(e),
                Ok(LinearReadEvent::ReadRequest(need)) => {
                    let rest = map.get(self.offset..).unwrap_or_default();
                    let n = need.min(rest.len());
                    self.reader.insert(n).copy_from_slice(&rest[..n]);
                    self.reader.notify_read(n);
                    self.offset += n;
                    Ok(())
                }
                Ok(LinearReadEvent::Record { opcode: CHUNK_OPCODE, data }) => match decode_chunk(data, self.limit) {
                    Ok(records) => for_each_record(&records, |opcode, data| self.records.record(opcode, data)),
                    Err(e) => Err(e),
                },
                Ok(LinearReadEvent::Record { opcode, data }) => self.records.record(opcode, data),
            };
            if let Err(e) = done {
                return Some(Err(e));
            }
        }
    }
}

/// Iterator over the messages of a bag; see [`BagReader::messages`].
pub struct MessageIter<'a> {
    bag: &'a BagReader,
    options: ReadOptions,
    inner: Inner,
    yielded: u64,
    last_time: Option<u64>,
    done: bool,
}

impl<'a> MessageIter<'a> {
    fn fail(&mut self, e: mcap::McapError) -> Option<Result<BagMessage<'a>, BagError>> {
        self.done = true;
        Some(Err(self.bag.mcap_err(self.yielded, self.last_time, e)))
    }

    fn next_raw(&mut self) -> Option<Result<BagMessage<'a>, BagError>> {
        let map: &'a [u8] = &self.bag.map;
        let next = match &mut self.inner {
            Inner::Indexed(state) => state.next(map)?,
            Inner::Linear(state) => state.next(map)?,
        };
        match next {
            Ok(p) => Some(Ok(BagMessage {
                channel: p.channel,
                sequence: p.sequence,
                log_time: p.log_time,
                publish_time: p.publish_time,
                data: Cow::Owned(p.data),
            })),
            Err(e) => self.fail(e),
        }
    }
}

impl<'a> Iterator for MessageIter<'a> {
    type Item = Result<BagMessage<'a>, BagError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        loop {
            let item = self.next_raw()?;
            match item {
                Ok(m) if !self.options.wants(&m.channel.topic, m.log_time) => continue,
                Ok(m) => {
                    self.yielded += 1;
                    self.last_time = Some(m.log_time);
                    return Some(Ok(m));
                }
                Err(e) => return Some(Err(e)),
            }
        }
    }
}
