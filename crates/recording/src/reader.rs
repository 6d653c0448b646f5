//! Opening a recording: the summary section when it is present and consistent, otherwise a
//! linear scan that keeps every complete record and reports where the data stops.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::codec::ChunkDecompressor;
use crate::error::RecordingError;
use crate::messages::{Messages, ReadFilter};
use crate::wire::{self, FOOTER_AND_MAGIC, MAGIC, RECORD_PREFIX, op};
use crate::writer::{METADATA_NAME, RECORDING_ID_KEY};

/// What the linear fallback found in a damaged file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RecoveryInfo {
    /// Bytes from the file start that hold complete, valid records; the rest was skipped.
    pub valid_up_to_offset: u64,
    /// Size of the file.
    pub file_len: u64,
    /// Messages recovered (all of them in complete chunks or complete unchunked records).
    pub messages_recovered: u64,
    /// Why the summary was not used and where and why the data stops.
    pub reason: String,
}

/// One channel of a recording.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ChannelInfo {
    /// MCAP channel id.
    pub id: u16,
    /// Topic (a key suffix without namespace, e.g. `sensor/rgb/frame`).
    pub topic: String,
    /// Schema name, e.g. `egovox.v1.CameraFrame` (empty for schemaless channels).
    pub message_type: String,
    /// Schema encoding, e.g. `protobuf`.
    pub schema_encoding: String,
    /// Message encoding, e.g. `protobuf`.
    pub message_encoding: String,
    /// Messages on the channel.
    pub message_count: u64,
    /// First log time on the channel, nanoseconds.
    pub first_log_time_ns: Option<u64>,
    /// Last log time on the channel, nanoseconds.
    pub last_log_time_ns: Option<u64>,
}

/// One chunk record of a recording.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ChunkInfo {
    /// Byte offset of the chunk record.
    pub offset: u64,
    /// Length of the chunk record (opcode and length prefix included).
    pub length: u64,
    /// `zstd`, `lz4` or empty.
    pub compression: String,
    /// Stored bytes of the chunk's records.
    pub compressed_size: u64,
    /// Bytes of the chunk's records once decompressed.
    pub uncompressed_size: u64,
    /// Messages in the chunk.
    pub message_count: u64,
    /// Smallest log time in the chunk (0 when it holds no message).
    pub start_ns: u64,
    /// Largest log time in the chunk.
    pub end_ns: u64,
}

/// A named MCAP Metadata record.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct MetadataRecord {
    /// Record name (`egovox` for the writer's record).
    pub name: String,
    /// Key-values.
    pub entries: BTreeMap<String, String>,
}

/// Where a block of messages lives.
#[derive(Debug, Clone)]
pub(crate) enum SourceKind {
    /// A chunk: compressed records at `data` in the file.
    Chunk {
        compression: String,
        data: Range<usize>,
        uncompressed_size: u64,
        crc: u32,
    },
    /// Consecutive records outside chunks, at `records` in the file.
    Inline { records: Range<usize> },
}

/// A chunk or a run of unchunked records, the unit the iterator loads.
#[derive(Debug, Clone)]
pub(crate) struct Source {
    pub kind: SourceKind,
    /// File offset of the chunk record (or of the run's first record).
    pub offset: u64,
    /// Record (or run) length in bytes.
    pub length: u64,
    pub start_ns: u64,
    pub end_ns: u64,
    pub message_count: u64,
    /// Channel ids with messages here, sorted.
    pub channels: Vec<u16>,
}

/// Shared channel strings handed to every message.
#[derive(Debug, Clone)]
pub(crate) struct ChannelRef {
    pub topic: Arc<str>,
    pub message_type: Arc<str>,
    pub schema_encoding: Arc<str>,
    pub message_encoding: Arc<str>,
}

enum Bytes {
    Mapped(memmap2::Mmap),
    Owned(Vec<u8>),
}

impl Bytes {
    fn as_slice(&self) -> &[u8] {
        match self {
            Bytes::Mapped(m) => m,
            Bytes::Owned(v) => v,
        }
    }
}

/// An open MCAP recording: channel table, statistics, and log-time ordered message iteration.
pub struct RecordingReader {
    path: PathBuf,
    bytes: Bytes,
    profile: String,
    library: String,
    metadata: Vec<MetadataRecord>,
    channels: Vec<ChannelInfo>,
    by_id: HashMap<u16, ChannelRef>,
    sources: Vec<Source>,
    indexed: bool,
    recovery: Option<RecoveryInfo>,
    message_count: u64,
    time_range: Option<(u64, u64)>,
}

#[derive(Default, Clone, Copy)]
struct ChannelStats {
    count: u64,
    first: Option<u64>,
    last: Option<u64>,
}

impl ChannelStats {
    fn add(&mut self, first: u64, last: u64, n: u64) {
        self.count += n;
        self.first = Some(self.first.map_or(first, |f| f.min(first)));
        self.last = Some(self.last.map_or(last, |l| l.max(last)));
    }
}

/// Everything parsed out of a file, by either path.
#[derive(Default)]
struct Parsed {
    schemas: HashMap<u16, wire::SchemaRecord>,
    channels: HashMap<u16, wire::ChannelRecord>,
    stats: HashMap<u16, ChannelStats>,
    sources: Vec<Source>,
    metadata: Vec<MetadataRecord>,
}

/// How the file ends.
enum Tail {
    /// Valid footer without a summary section.
    NoSummary,
    /// Valid footer and summary, parsed.
    Summary(Parsed),
    /// No footer, or a summary that cannot be trusted.
    Unusable(String),
}

/// How a linear scan ended.
enum ScanEnd {
    /// Reached DataEnd (or the footer) at this offset, every record before it complete.
    Clean { offset: u64 },
    /// Stopped at a record that is incomplete or invalid.
    Broken { offset: u64, detail: String },
}

impl RecordingReader {
    /// Opens a recording, through its summary when valid, else by recovering its complete part.
    ///
    /// The file is memory-mapped: it must not be truncated or rewritten while the reader lives.
    /// Errors: [`RecordingError::Empty`], [`RecordingError::NotMcap`], [`RecordingError::Open`].
    /// Damage after the magic is not an error: see [`recovery`](Self::recovery).
    pub fn open(path: impl AsRef<Path>) -> Result<Self, RecordingError> {
        let path = path.as_ref().to_path_buf();
        let open_err = |source| RecordingError::Open {
            path: path.clone(),
            source,
        };
        let file = File::open(&path).map_err(open_err)?;
        let len = file.metadata().map_err(open_err)?.len();
        if len == 0 {
            return Err(RecordingError::Empty { path });
        }
        // SAFETY: the map is read-only. A file truncated or rewritten by another process while
        // mapped is outside this reader's contract (stated on `open`).
        let bytes = match unsafe { memmap2::Mmap::map(&file) } {
            Ok(m) => Bytes::Mapped(m),
            Err(_) => Bytes::Owned(std::fs::read(&path).map_err(open_err)?),
        };
        Self::from_storage(path, bytes)
    }

    /// Reads a recording held in memory (a download, a test fixture), exactly as [`open`]
    /// reads a file; `name` stands for the path in errors, logs and [`path`](Self::path).
    ///
    /// Errors: [`RecordingError::Empty`], [`RecordingError::NotMcap`].
    ///
    /// [`open`]: Self::open
    pub fn from_bytes(bytes: Vec<u8>, name: impl Into<PathBuf>) -> Result<Self, RecordingError> {
        let path = name.into();
        if bytes.is_empty() {
            return Err(RecordingError::Empty { path });
        }
        Self::from_storage(path, Bytes::Owned(bytes))
    }

    fn from_storage(path: PathBuf, bytes: Bytes) -> Result<Self, RecordingError> {
        let data = bytes.as_slice();
        if data.len() < MAGIC.len() || &data[..MAGIC.len()] != MAGIC {
            return Err(RecordingError::NotMcap { path });
        }
        let (profile, library) = wire::frame_at(data, MAGIC.len())
            .ok()
            .filter(|r| r.opcode == op::HEADER)
            .and_then(|r| wire::parse_header(r.body).ok())
            .unwrap_or_default();

        let file_len = data.len() as u64;
        let (parsed, indexed, recovery) = match read_tail(data) {
            Tail::Summary(parsed) => (parsed, true, None),
            tail => {
                let problem = match tail {
                    Tail::Unusable(why) => Some(why),
                    _ => None,
                };
                let (parsed, end) = scan(data);
                let messages: u64 = parsed.stats.values().map(|s| s.count).sum();
                let recovery = match (end, problem) {
                    (ScanEnd::Clean { .. }, None) => None,
                    (ScanEnd::Clean { offset }, Some(why)) => Some(RecoveryInfo {
                        valid_up_to_offset: offset,
                        file_len,
                        messages_recovered: messages,
                        reason: format!("{why}; the data section is complete"),
                    }),
                    (ScanEnd::Broken { offset, detail }, why) => Some(RecoveryInfo {
                        valid_up_to_offset: offset,
                        file_len,
                        messages_recovered: messages,
                        reason: match why {
                            Some(why) => format!("{why}; data stops at byte {offset}: {detail}"),
                            None => format!("data stops at byte {offset}: {detail}"),
                        },
                    }),
                };
                if let Some(r) = &recovery {
                    tracing::warn!(
                        path = %path.display(),
                        valid_up_to_offset = r.valid_up_to_offset,
                        file_len,
                        messages_recovered = r.messages_recovered,
                        reason = %r.reason,
                        "recording is damaged; reading its complete part"
                    );
                }
                (parsed, false, recovery)
            }
        };
        let mut reader = Self {
            path,
            profile,
            library,
            metadata: Vec::new(),
            channels: Vec::new(),
            by_id: HashMap::new(),
            sources: Vec::new(),
            indexed,
            recovery,
            message_count: 0,
            time_range: None,
            bytes,
        };
        reader.install(parsed);
        Ok(reader)
    }

    fn install(&mut self, parsed: Parsed) {
        let Parsed {
            schemas,
            channels,
            stats,
            mut sources,
            metadata,
        } = parsed;
        let mut ids: Vec<u16> = channels.keys().copied().collect();
        // Messages whose channel record was lost still get a row, under a placeholder topic.
        for id in stats.keys() {
            if !channels.contains_key(id) {
                tracing::warn!(path = %self.path.display(), channel_id = id, "messages reference a channel with no channel record");
                ids.push(*id);
            }
        }
        ids.sort_unstable();
        ids.dedup();
        for id in ids {
            let st = stats.get(&id).copied().unwrap_or_default();
            let (topic, message_encoding, schema) = match channels.get(&id) {
                Some(c) => (
                    c.topic.clone(),
                    c.message_encoding.clone(),
                    schemas.get(&c.schema_id),
                ),
                None => (format!("<unknown channel {id}>"), String::new(), None),
            };
            let (message_type, schema_encoding) = match schema {
                Some(s) => (s.name.clone(), s.encoding.clone()),
                None => (String::new(), String::new()),
            };
            self.by_id.insert(
                id,
                ChannelRef {
                    topic: topic.as_str().into(),
                    message_type: message_type.as_str().into(),
                    schema_encoding: schema_encoding.as_str().into(),
                    message_encoding: message_encoding.as_str().into(),
                },
            );
            self.channels.push(ChannelInfo {
                id,
                topic,
                message_type,
                schema_encoding,
                message_encoding,
                message_count: st.count,
                first_log_time_ns: st.first,
                last_log_time_ns: st.last,
            });
        }
        self.channels
            .sort_by(|a, b| a.topic.cmp(&b.topic).then(a.id.cmp(&b.id)));
        self.message_count = stats.values().map(|s| s.count).sum();
        let first = stats.values().filter_map(|s| s.first).min();
        let last = stats.values().filter_map(|s| s.last).max();
        self.time_range = first.zip(last);
        sources.sort_by_key(|s| s.offset);
        self.sources = sources;
        self.metadata = metadata;
    }

    /// The file this reader opened (the name given to [`from_bytes`](Self::from_bytes)).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Size of the file in bytes.
    pub fn file_len(&self) -> u64 {
        self.bytes.as_slice().len() as u64
    }

    /// The Header record's profile.
    pub fn profile(&self) -> &str {
        &self.profile
    }

    /// The Header record's library (which writer made the file).
    pub fn library(&self) -> &str {
        &self.library
    }

    /// Whether messages are read through a valid summary section (false after a linear scan).
    pub fn is_indexed(&self) -> bool {
        self.indexed
    }

    /// What the linear fallback recovered, when the file is damaged; `None` for intact files.
    pub fn recovery(&self) -> Option<&RecoveryInfo> {
        self.recovery.as_ref()
    }

    /// Channels sorted by topic (then id), with per-channel counts and time bounds.
    pub fn channels(&self) -> &[ChannelInfo] {
        &self.channels
    }

    /// Number of messages in the recording.
    pub fn message_count(&self) -> u64 {
        self.message_count
    }

    /// First and last log time in nanoseconds; `None` when there are no messages.
    pub fn time_range(&self) -> Option<(u64, u64)> {
        self.time_range
    }

    /// Every Metadata record, in file order.
    pub fn metadata_records(&self) -> &[MetadataRecord] {
        &self.metadata
    }

    /// Key-values of the `egovox` metadata record written by [`crate::RecordingWriter`].
    pub fn recording_metadata(&self) -> Option<&BTreeMap<String, String>> {
        self.metadata
            .iter()
            .find(|m| m.name == METADATA_NAME)
            .map(|m| &m.entries)
    }

    /// The recording id from the `egovox` metadata record.
    pub fn recording_id(&self) -> Option<&str> {
        self.recording_metadata()
            .and_then(|m| m.get(RECORDING_ID_KEY))
            .map(String::as_str)
    }

    /// Chunk records in file order.
    pub fn chunks(&self) -> Vec<ChunkInfo> {
        self.sources
            .iter()
            .filter_map(|s| match &s.kind {
                SourceKind::Chunk {
                    compression,
                    data,
                    uncompressed_size,
                    ..
                } => Some(ChunkInfo {
                    offset: s.offset,
                    length: s.length,
                    compression: compression.clone(),
                    compressed_size: data.len() as u64,
                    uncompressed_size: *uncompressed_size,
                    message_count: s.message_count,
                    start_ns: s.start_ns,
                    end_ns: s.end_ns,
                }),
                SourceKind::Inline { .. } => None,
            })
            .collect()
    }

    /// Messages stored outside chunks.
    pub fn unchunked_message_count(&self) -> u64 {
        self.sources
            .iter()
            .filter(|s| matches!(s.kind, SourceKind::Inline { .. }))
            .map(|s| s.message_count)
            .sum()
    }

    /// All messages in log-time order (equal times in file order).
    pub fn messages(&self) -> Messages<'_> {
        Messages::new(self, ReadFilter::default())
    }

    /// Messages passing `filter`, in log-time order (equal times in file order).
    pub fn read(&self, filter: ReadFilter) -> Messages<'_> {
        Messages::new(self, filter)
    }

    pub(crate) fn data(&self) -> &[u8] {
        self.bytes.as_slice()
    }

    pub(crate) fn sources(&self) -> &[Source] {
        &self.sources
    }

    pub(crate) fn channel_ref(&self, id: u16) -> Option<&ChannelRef> {
        self.by_id.get(&id)
    }
}

/// Reads the footer and, when it points at one, the summary section.
fn read_tail(data: &[u8]) -> Tail {
    let len = data.len();
    if len < MAGIC.len() + FOOTER_AND_MAGIC || &data[len - MAGIC.len()..] != MAGIC {
        return Tail::Unusable("no footer (the file does not end with the MCAP magic)".into());
    }
    let footer_at = len - FOOTER_AND_MAGIC;
    let footer = match wire::frame_at(&data[..len - MAGIC.len()], footer_at) {
        Ok(r) if r.opcode == op::FOOTER && r.body.len() == 20 => r,
        _ => return Tail::Unusable(format!("no valid footer record at byte {footer_at}")),
    };
    let mut c = wire::Cursor::new(footer.body, "footer");
    let (Ok(summary_start), Ok(_summary_offset_start), Ok(summary_crc)) =
        (c.u64(), c.u64(), c.u32())
    else {
        return Tail::Unusable("unreadable footer".into());
    };
    if summary_start == 0 {
        return Tail::NoSummary;
    }
    match read_summary(data, summary_start, footer_at, summary_crc) {
        Ok(parsed) => Tail::Summary(parsed),
        Err(SummaryError::Unindexed { total, indexed }) => {
            // Messages outside chunks are valid MCAP but only a linear scan finds them.
            tracing::debug!(
                total,
                indexed,
                "summary does not index every message; scanning linearly"
            );
            Tail::NoSummary
        }
        Err(SummaryError::Invalid(why)) => {
            Tail::Unusable(format!("summary section unusable: {why}"))
        }
    }
}

/// Why the summary section is not used.
enum SummaryError {
    /// Consistent, but some messages lie outside chunks (statistics count more than indexed).
    Unindexed { total: u64, indexed: u64 },
    /// Damaged or inconsistent.
    Invalid(String),
}

impl From<String> for SummaryError {
    fn from(s: String) -> Self {
        SummaryError::Invalid(s)
    }
}

fn read_summary(
    data: &[u8],
    summary_start: u64,
    footer_at: usize,
    summary_crc: u32,
) -> Result<Parsed, SummaryError> {
    if summary_start < MAGIC.len() as u64 || summary_start > footer_at as u64 {
        return Err(SummaryError::Invalid(format!(
            "footer points to byte {summary_start}, outside the file"
        )));
    }
    let start = summary_start as usize;
    if summary_crc != 0 {
        // The CRC covers the summary through the footer's two offset fields.
        let crc = crc32fast::hash(&data[start..footer_at + RECORD_PREFIX + 16]);
        if crc != summary_crc {
            return Err(SummaryError::Invalid(format!(
                "CRC {crc:08x} does not match the footer's {summary_crc:08x}"
            )));
        }
    }
    let summary = &data[..footer_at];
    let mut parsed = Parsed::default();
    let mut chunk_indexes = Vec::new();
    let mut metadata_indexes = Vec::new();
    let mut stats_count = None;
    let mut pos = start;
    while pos < footer_at {
        let rec = wire::frame_at(summary, pos).map_err(|e| format!("at byte {pos}: {e}"))?;
        let at = |e: wire::ParseError| format!("at byte {pos}: {}", e.0);
        match rec.opcode {
            op::SCHEMA => {
                let s = wire::parse_schema(rec.body).map_err(at)?;
                parsed.schemas.insert(s.id, s);
            }
            op::CHANNEL => {
                let c = wire::parse_channel(rec.body).map_err(at)?;
                parsed.channels.insert(c.id, c);
            }
            op::STATISTICS => stats_count = Some(wire::parse_statistics(rec.body).map_err(at)?),
            op::CHUNK_INDEX => chunk_indexes.push(wire::parse_chunk_index(rec.body).map_err(at)?),
            op::METADATA_INDEX => {
                metadata_indexes.push(wire::parse_metadata_index(rec.body).map_err(at)?)
            }
            _ => {}
        }
        pos = rec.end;
    }

    let data_section = &data[..start];
    let mut decompressor = ChunkDecompressor::default();
    let mut buf = Vec::new();
    for ci in &chunk_indexes {
        let off = ci.chunk_start_offset;
        let rec = usize::try_from(off)
            .ok()
            .and_then(|o| wire::frame_at(data_section, o).ok())
            .filter(|r| r.opcode == op::CHUNK && (r.end - r.offset) as u64 == ci.chunk_length)
            .ok_or_else(|| format!("chunk index points to byte {off}, where no such chunk is"))?;
        let chunk =
            wire::parse_chunk(rec.body).map_err(|e| format!("chunk at byte {off}: {}", e.0))?;
        if chunk.uncompressed_size != ci.uncompressed_size || chunk.compression != ci.compression {
            return Err(SummaryError::Invalid(format!(
                "chunk at byte {off} disagrees with its index"
            )));
        }
        let data_start = rec.offset + RECORD_PREFIX + chunk.records_offset_in_body;
        let mut source = Source {
            kind: SourceKind::Chunk {
                compression: chunk.compression.to_string(),
                data: data_start..data_start + chunk.records.len(),
                uncompressed_size: chunk.uncompressed_size,
                crc: chunk.uncompressed_crc,
            },
            offset: off,
            length: ci.chunk_length,
            start_ns: 0,
            end_ns: 0,
            message_count: 0,
            channels: Vec::new(),
        };
        let mut bounds: Option<(u64, u64)> = None;
        if ci.message_index_offsets.is_empty() {
            // No message indexes: count the chunk's messages by reading it.
            let inner = scan_chunk(&mut decompressor, &mut buf, &chunk)?;
            for (ch, st) in inner.stats {
                if !parsed.channels.contains_key(&ch) && !inner.channels.contains_key(&ch) {
                    return Err(SummaryError::Invalid(format!(
                        "chunk at byte {off} holds messages of unknown channel {ch}"
                    )));
                }
                parsed.stats.entry(ch).or_default().add(
                    st.first.unwrap_or(0),
                    st.last.unwrap_or(0),
                    st.count,
                );
                source.message_count += st.count;
                source.channels.push(ch);
            }
            bounds = inner.bounds;
            parsed.schemas.extend(inner.schemas);
            parsed.channels.extend(inner.channels);
        } else {
            for (&ch, &idx_off) in &ci.message_index_offsets {
                if !parsed.channels.contains_key(&ch) {
                    return Err(SummaryError::Invalid(format!(
                        "chunk at byte {off} indexes unknown channel {ch}"
                    )));
                }
                let rec = usize::try_from(idx_off)
                    .ok()
                    .and_then(|o| wire::frame_at(data_section, o).ok())
                    .filter(|r| r.opcode == op::MESSAGE_INDEX)
                    .ok_or_else(|| format!("message index expected at byte {idx_off}"))?;
                let (rec_ch, entries) = wire::parse_message_index(rec.body)
                    .map_err(|e| format!("message index at byte {idx_off}: {}", e.0))?;
                if rec_ch != ch {
                    return Err(SummaryError::Invalid(format!(
                        "message index at byte {idx_off} is for channel {rec_ch}, not {ch}"
                    )));
                }
                let n = (entries.len() / 16) as u64;
                if n == 0 {
                    continue;
                }
                let (mut lo, mut hi) = (u64::MAX, 0u64);
                for e in entries.chunks_exact(16) {
                    let mut t = [0u8; 8];
                    t.copy_from_slice(&e[..8]);
                    let t = u64::from_le_bytes(t);
                    lo = lo.min(t);
                    hi = hi.max(t);
                }
                parsed.stats.entry(ch).or_default().add(lo, hi, n);
                source.message_count += n;
                source.channels.push(ch);
                bounds = Some(bounds.map_or((lo, hi), |(a, b)| (a.min(lo), b.max(hi))));
            }
        }
        if let Some((a, b)) = bounds {
            source.start_ns = a;
            source.end_ns = b;
        }
        source.channels.sort_unstable();
        source.channels.dedup();
        parsed.sources.push(source);
    }
    let indexed: u64 = parsed.sources.iter().map(|s| s.message_count).sum();
    if let Some(stats) = stats_count {
        if stats.message_count > indexed {
            return Err(SummaryError::Unindexed {
                total: stats.message_count,
                indexed,
            });
        }
        if stats.message_count != indexed {
            return Err(SummaryError::Invalid(format!(
                "statistics count {} messages but the chunk indexes hold {indexed}",
                stats.message_count
            )));
        }
        if stats.chunk_count as usize != chunk_indexes.len() {
            return Err(SummaryError::Invalid(format!(
                "statistics count {} chunks but there are {} chunk indexes",
                stats.chunk_count,
                chunk_indexes.len()
            )));
        }
    }
    for (off, length, _name) in metadata_indexes {
        let rec = usize::try_from(off)
            .ok()
            .and_then(|o| wire::frame_at(data_section, o).ok())
            .filter(|r| r.opcode == op::METADATA && (r.end - r.offset) as u64 == length)
            .ok_or_else(|| {
                format!("metadata index points to byte {off}, where no such record is")
            })?;
        let (name, entries) = wire::parse_metadata(rec.body)
            .map_err(|e| format!("metadata at byte {off}: {}", e.0))?;
        parsed.metadata.push(MetadataRecord { name, entries });
    }
    Ok(parsed)
}

/// What one chunk holds.
struct ChunkContents {
    schemas: HashMap<u16, wire::SchemaRecord>,
    channels: HashMap<u16, wire::ChannelRecord>,
    stats: HashMap<u16, ChannelStats>,
    bounds: Option<(u64, u64)>,
    count: u64,
}

/// Decompresses and checks a chunk, collecting its schemas, channels and message statistics.
fn scan_chunk(
    decompressor: &mut ChunkDecompressor,
    buf: &mut Vec<u8>,
    chunk: &wire::ChunkRecord<'_>,
) -> Result<ChunkContents, String> {
    decompressor.decompress(
        chunk.compression,
        chunk.records,
        chunk.uncompressed_size,
        buf,
    )?;
    if chunk.uncompressed_crc != 0 {
        let crc = crc32fast::hash(buf);
        if crc != chunk.uncompressed_crc {
            return Err(format!(
                "chunk CRC {crc:08x} does not match the stored {:08x}",
                chunk.uncompressed_crc
            ));
        }
    }
    let mut out = ChunkContents {
        schemas: HashMap::new(),
        channels: HashMap::new(),
        stats: HashMap::new(),
        bounds: None,
        count: 0,
    };
    let mut pos = 0;
    while pos < buf.len() {
        let rec =
            wire::frame_at(buf, pos).map_err(|e| format!("inside the chunk at {pos}: {e}"))?;
        let at = |e: wire::ParseError| format!("inside the chunk at {pos}: {}", e.0);
        match rec.opcode {
            op::SCHEMA => {
                let s = wire::parse_schema(rec.body).map_err(at)?;
                out.schemas.insert(s.id, s);
            }
            op::CHANNEL => {
                let c = wire::parse_channel(rec.body).map_err(at)?;
                out.channels.insert(c.id, c);
            }
            op::MESSAGE => {
                let (h, _) = wire::parse_message(rec.body).map_err(at)?;
                out.stats
                    .entry(h.channel_id)
                    .or_default()
                    .add(h.log_time, h.log_time, 1);
                out.count += 1;
                out.bounds = Some(out.bounds.map_or((h.log_time, h.log_time), |(a, b)| {
                    (a.min(h.log_time), b.max(h.log_time))
                }));
            }
            _ => {}
        }
        pos = rec.end;
    }
    Ok(out)
}

/// A run of unchunked records being collected by the scan.
struct Run {
    start: usize,
    end: usize,
    bounds: Option<(u64, u64)>,
    count: u64,
    channels: Vec<u16>,
}

impl Run {
    fn into_source(self) -> Option<Source> {
        let (start_ns, end_ns) = self.bounds?;
        let mut channels = self.channels;
        channels.sort_unstable();
        channels.dedup();
        Some(Source {
            kind: SourceKind::Inline {
                records: self.start..self.end,
            },
            offset: self.start as u64,
            length: (self.end - self.start) as u64,
            start_ns,
            end_ns,
            message_count: self.count,
            channels,
        })
    }
}

/// Reads records from the start, keeping every complete one, until DataEnd or damage.
fn scan(data: &[u8]) -> (Parsed, ScanEnd) {
    let mut parsed = Parsed::default();
    let mut decompressor = ChunkDecompressor::default();
    let mut buf = Vec::new();
    let mut run: Option<Run> = None;
    let mut pos = MAGIC.len();
    let end = loop {
        if pos >= data.len() {
            break ScanEnd::Broken {
                offset: pos as u64,
                detail: "the file ends before the DataEnd record".into(),
            };
        }
        let rec = match wire::frame_at(data, pos) {
            Ok(r) => r,
            Err(e) => {
                break ScanEnd::Broken {
                    offset: pos as u64,
                    detail: e.to_string(),
                };
            }
        };
        let bad = |e: wire::ParseError| ScanEnd::Broken {
            offset: pos as u64,
            detail: e.0,
        };
        match rec.opcode {
            op::DATA_END | op::FOOTER => break ScanEnd::Clean { offset: pos as u64 },
            op::CHUNK => {
                if let Some(s) = run.take().and_then(Run::into_source) {
                    parsed.sources.push(s);
                }
                let chunk = match wire::parse_chunk(rec.body) {
                    Ok(c) => c,
                    Err(e) => break bad(e),
                };
                let contents = match scan_chunk(&mut decompressor, &mut buf, &chunk) {
                    Ok(c) => c,
                    Err(detail) => {
                        break ScanEnd::Broken {
                            offset: pos as u64,
                            detail,
                        };
                    }
                };
                let mut channels: Vec<u16> = contents.stats.keys().copied().collect();
                channels.sort_unstable();
                for (ch, st) in &contents.stats {
                    parsed.stats.entry(*ch).or_default().add(
                        st.first.unwrap_or(0),
                        st.last.unwrap_or(0),
                        st.count,
                    );
                }
                parsed.schemas.extend(contents.schemas);
                parsed.channels.extend(contents.channels);
                let data_start = rec.offset + RECORD_PREFIX + chunk.records_offset_in_body;
                let (start_ns, end_ns) = contents.bounds.unwrap_or((0, 0));
                parsed.sources.push(Source {
                    kind: SourceKind::Chunk {
                        compression: chunk.compression.to_string(),
                        data: data_start..data_start + chunk.records.len(),
                        uncompressed_size: chunk.uncompressed_size,
                        crc: chunk.uncompressed_crc,
                    },
                    offset: rec.offset as u64,
                    length: (rec.end - rec.offset) as u64,
                    start_ns,
                    end_ns,
                    message_count: contents.count,
                    channels,
                });
            }
            op::MESSAGE => {
                let h = match wire::parse_message(rec.body) {
                    Ok((h, _)) => h,
                    Err(e) => break bad(e),
                };
                parsed
                    .stats
                    .entry(h.channel_id)
                    .or_default()
                    .add(h.log_time, h.log_time, 1);
                let r = run.get_or_insert_with(|| Run {
                    start: rec.offset,
                    end: rec.end,
                    bounds: None,
                    count: 0,
                    channels: Vec::new(),
                });
                r.end = rec.end;
                r.count += 1;
                r.channels.push(h.channel_id);
                r.bounds = Some(r.bounds.map_or((h.log_time, h.log_time), |(a, b)| {
                    (a.min(h.log_time), b.max(h.log_time))
                }));
            }
            other => {
                match other {
                    op::SCHEMA => match wire::parse_schema(rec.body) {
                        Ok(s) => {
                            parsed.schemas.insert(s.id, s);
                        }
                        Err(e) => break bad(e),
                    },
                    op::CHANNEL => match wire::parse_channel(rec.body) {
                        Ok(c) => {
                            parsed.channels.insert(c.id, c);
                        }
                        Err(e) => break bad(e),
                    },
                    op::METADATA => match wire::parse_metadata(rec.body) {
                        Ok((name, entries)) => {
                            parsed.metadata.push(MetadataRecord { name, entries })
                        }
                        Err(e) => break bad(e),
                    },
                    // Header, message indexes, attachments and unknown records: skipped.
                    _ => {}
                }
                if let Some(r) = run.as_mut() {
                    r.end = rec.end;
                }
            }
        }
        pos = rec.end;
    };
    if let Some(s) = run.take().and_then(Run::into_source) {
        parsed.sources.push(s);
    }
    (parsed, end)
}
