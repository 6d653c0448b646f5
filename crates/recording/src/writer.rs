//! Chunked MCAP writer: one protobuf schema per message type, per-channel sequence numbers,
//! message indexes after every chunk, and a summary section (schemas, channels, statistics, chunk
//! and metadata indexes) on finish.
//!
//! Chunks are built in memory and written with a few large writes, so a crash or a failed write
//! leaves every earlier chunk complete on disk; the reader's linear recovery keeps those.

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap, VecDeque};
use std::fs::File;
use std::io::{self, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::codec::Compression;
use crate::error::RecordingError;
use crate::pipeline::{Compressors, Done, Job};
use crate::wire::{MAGIC, MESSAGE_HEADER_LEN, Put, RECORD_PREFIX, op};

/// Schema and message encoding of every egovox channel.
pub const PROTOBUF_ENCODING: &str = "protobuf";
/// Name of the MCAP Metadata record that holds the recording id and caller key-values.
pub const METADATA_NAME: &str = "egovox";
/// Metadata key of the recording id.
pub const RECORDING_ID_KEY: &str = "recording_id";
/// The Header record's `library` field of files written here.
pub const LIBRARY: &str = concat!("egovox-recording/", env!("CARGO_PKG_VERSION"));

/// How a [`RecordingWriter`] lays out its file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct WriterOptions {
    /// Uncompressed bytes after which a chunk is closed and written (default 4 MiB).
    pub chunk_size: u64,
    /// Chunk compression (default zstd).
    pub compression: Compression,
    /// zstd compression level, 1-22 (default 3); lz4 always uses its fast mode.
    pub compression_level: i32,
    /// Threads compressing chunks in the background (default 2; 0: on the calling thread).
    /// Each chunk is compressed whole by one thread, so the file's bytes do not depend on it.
    pub compression_threads: u32,
    /// Recording id, stored under `recording_id` in the `egovox` metadata record.
    pub recording_id: Option<String>,
    /// Extra key-values of the `egovox` metadata record.
    pub metadata: BTreeMap<String, String>,
    /// The Header record's profile (empty: no well-known profile).
    pub profile: String,
}

impl Default for WriterOptions {
    fn default() -> Self {
        Self {
            chunk_size: 4 << 20,
            compression: Compression::Zstd,
            compression_level: 3,
            compression_threads: 2,
            recording_id: None,
            metadata: BTreeMap::new(),
            profile: String::new(),
        }
    }
}

impl WriterOptions {
    /// Sets the chunk size in uncompressed bytes.
    pub fn with_chunk_size(mut self, bytes: u64) -> Self {
        self.chunk_size = bytes;
        self
    }

    /// Sets the chunk compression.
    pub fn with_compression(mut self, compression: Compression) -> Self {
        self.compression = compression;
        self
    }

    /// Sets the zstd compression level.
    pub fn with_compression_level(mut self, level: i32) -> Self {
        self.compression_level = level;
        self
    }

    /// Sets the background compression threads (0: compress on the calling thread).
    pub fn with_compression_threads(mut self, threads: u32) -> Self {
        self.compression_threads = threads;
        self
    }

    /// Sets the recording id.
    pub fn with_recording_id(mut self, id: impl Into<String>) -> Self {
        self.recording_id = Some(id.into());
        self
    }

    /// Adds one metadata key-value.
    pub fn with_metadata(mut self, key: impl Into<String>, value: impl Into<String>) -> Self {
        self.metadata.insert(key.into(), value.into());
        self
    }
}

/// What a finished recording holds.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct WriteSummary {
    /// Messages in the file.
    pub messages: u64,
    /// Sum of the message payload sizes in the file.
    pub payload_bytes: u64,
    /// Size of the file.
    pub file_bytes: u64,
    /// Chunk records in the file.
    pub chunks: u64,
    /// Messages per topic, every registered topic listed.
    pub topics: BTreeMap<String, u64>,
    /// Smallest and largest log time, nanoseconds.
    pub time_range: Option<(u64, u64)>,
    /// Messages accepted by `write` that a write error kept out of the file.
    pub lost_messages: u64,
}

struct SchemaEntry {
    id: u16,
    name: String,
    encoding: String,
    data: Cow<'static, [u8]>,
}

struct ChannelEntry {
    id: u16,
    schema_id: u16,
    topic: String,
    /// Schema name, or the caller's type name for schemaless channels.
    message_type: String,
    message_encoding: String,
    next_sequence: u32,
    /// Messages in chunks already on disk.
    committed: u64,
    committed_bytes: u64,
    /// (log time, offset in chunk) of this channel's messages in the open chunk.
    pending: Vec<[u64; 2]>,
    pending_bytes: u64,
}

/// A sealed chunk on its way through compression, with what its commit needs.
struct PendingChunk {
    seq: u64,
    messages: u64,
    bounds: Option<(u64, u64)>,
    /// (channel slot, message index entries, payload bytes) of each channel in the chunk.
    channels: Vec<(usize, Vec<[u64; 2]>, u64)>,
}

struct ChunkIndexEntry {
    start_ns: u64,
    end_ns: u64,
    offset: u64,
    length: u64,
    message_index_offsets: Vec<(u16, u64)>,
    message_index_length: u64,
    compressed_size: u64,
    uncompressed_size: u64,
}

/// The output file, with an optional byte quota so tests can simulate a full disk.
struct Output {
    file: File,
    #[cfg(test)]
    quota: Option<u64>,
}

impl Output {
    /// Writes `bufs` back to back at the file's current position `pos`.
    fn write_all(&mut self, pos: u64, bufs: &[&[u8]]) -> io::Result<()> {
        #[cfg(test)]
        if let Some(quota) = self.quota {
            let mut at = pos;
            for b in bufs {
                let room = quota.saturating_sub(at) as usize;
                if b.len() > room {
                    self.file.write_all(&b[..room])?;
                    return Err(io::Error::from(io::ErrorKind::StorageFull));
                }
                self.file.write_all(b)?;
                at += b.len() as u64;
            }
            return Ok(());
        }
        let _ = pos;
        for b in bufs {
            self.file.write_all(b)?;
        }
        Ok(())
    }
}

/// Writes egovox messages to an MCAP file that Foxglove and the Python `mcap` reader open.
///
/// Messages are buffered into chunks of [`WriterOptions::chunk_size`] bytes. A full chunk is
/// compressed in the background and written, in order, by a later call on this writer; every
/// chunk is on disk after [`flush`](Self::flush) and [`finish`](Self::finish).
///
/// If a write fails (disk full), the call that wrote the chunk out returns
/// [`RecordingError::Write`] (this can be a few `write` calls after the message that filled the
/// chunk), later calls return [`RecordingError::WriterFailed`], and `finish` cuts the file back to
/// the end of the last complete chunk and writes a valid summary there. The file then keeps every
/// message of the chunks written before the failure; the failed chunk and those still buffered
/// are lost and counted in [`WriteSummary::lost_messages`]. Dropping the writer without `finish`
/// closes the file the same way and logs failures.
pub struct RecordingWriter {
    path: PathBuf,
    out: Option<Output>,
    options: WriterOptions,
    compressors: Compressors,
    in_flight: VecDeque<PendingChunk>,
    next_seq: u64,
    spare_records: Vec<Vec<u8>>,
    spare_packed: Vec<Vec<u8>>,
    spare_entries: Vec<Vec<[u64; 2]>>,
    /// Bytes on disk that belong to complete records.
    pos: u64,
    /// CRC32 of those bytes.
    crc: crc32fast::Hasher,
    failed: bool,
    lost_messages: u64,

    chunk: Vec<u8>,
    chunk_messages: u64,
    chunk_bounds: Option<(u64, u64)>,
    scratch: Vec<u8>,
    index_buf: Vec<u8>,
    encode_buf: Vec<u8>,

    topics: HashMap<Box<str>, usize>,
    channels: Vec<ChannelEntry>,
    schemas: Vec<SchemaEntry>,
    chunk_indexes: Vec<ChunkIndexEntry>,
    metadata_index: (u64, u64),
    bounds: Option<(u64, u64)>,
}

impl RecordingWriter {
    /// Creates (or truncates) `path` and writes the MCAP header and the `egovox` metadata record.
    pub fn create(path: impl AsRef<Path>, options: WriterOptions) -> Result<Self, RecordingError> {
        let path = path.as_ref().to_path_buf();
        let file = File::create(&path).map_err(|source| RecordingError::Create {
            path: path.clone(),
            source,
        })?;
        Self::with_output(
            path,
            Output {
                file,
                #[cfg(test)]
                quota: None,
            },
            options,
        )
    }

    fn with_output(
        path: PathBuf,
        out: Output,
        options: WriterOptions,
    ) -> Result<Self, RecordingError> {
        let compressors = Compressors::new(
            options.compression,
            options.compression_level,
            options.compression_threads,
        )
        .map_err(|source| RecordingError::Compress {
            codec: options.compression.mcap_name(),
            offset: 0,
            path: path.clone(),
            source,
        })?;
        let chunk_capacity = options.chunk_size.clamp(4096, 64 << 20) as usize + 4096;
        let mut w = Self {
            path,
            out: Some(out),
            compressors,
            in_flight: VecDeque::new(),
            next_seq: 0,
            spare_records: Vec::new(),
            spare_packed: Vec::new(),
            spare_entries: Vec::new(),
            pos: 0,
            crc: crc32fast::Hasher::new(),
            failed: false,
            lost_messages: 0,
            chunk: Vec::with_capacity(chunk_capacity),
            chunk_messages: 0,
            chunk_bounds: None,
            scratch: Vec::with_capacity(256),
            index_buf: Vec::new(),
            encode_buf: Vec::new(),
            topics: HashMap::new(),
            channels: Vec::new(),
            schemas: Vec::new(),
            chunk_indexes: Vec::new(),
            metadata_index: (0, 0),
            bounds: None,
            options,
        };
        let mut head = Vec::with_capacity(512);
        head.extend_from_slice(MAGIC);
        let r = head.begin_record(op::HEADER);
        head.put_str(&w.options.profile);
        head.put_str(LIBRARY);
        head.end_record(r);
        let meta_at = head.len();
        let r = head.begin_record(op::METADATA);
        head.put_str(METADATA_NAME);
        let mut meta = w.options.metadata.clone();
        if let Some(id) = &w.options.recording_id {
            meta.insert(RECORDING_ID_KEY.to_string(), id.clone());
        }
        head.put_str_map(&meta);
        head.end_record(r);
        w.metadata_index = (meta_at as u64, (head.len() - meta_at) as u64);
        w.append_committed(&[&head])?;
        Ok(w)
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Messages accepted so far (including those not yet on disk).
    pub fn messages_written(&self) -> u64 {
        let committed: u64 = self.channels.iter().map(|c| c.committed).sum();
        committed + self.in_flight.iter().map(|p| p.messages).sum::<u64>() + self.chunk_messages
    }

    /// Registers `topic` with a caller-provided schema, for message types outside egovox.v1.
    ///
    /// An empty `schema_name` and `schema_encoding` register a schemaless channel. Registering
    /// the same topic twice is fine when everything matches, an error otherwise.
    pub fn add_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema_encoding: &str,
        schema_data: &[u8],
        message_encoding: &str,
    ) -> Result<(), RecordingError> {
        self.check_usable()?;
        if let Some(&slot) = self.topics.get(topic) {
            let ch = &self.channels[slot];
            let same_schema = match self.schemas.iter().find(|s| s.id == ch.schema_id) {
                Some(s) => {
                    s.name == schema_name
                        && s.encoding == schema_encoding
                        && s.data.as_ref() == schema_data
                }
                None => schema_name.is_empty() && schema_encoding.is_empty(),
            };
            if same_schema && ch.message_encoding == message_encoding {
                return Ok(());
            }
            return Err(RecordingError::ChannelMismatch {
                topic: topic.to_string(),
                registered: ch.message_type.clone(),
                requested: schema_name.to_string(),
                path: self.path.clone(),
            });
        }
        let schema_id = if schema_name.is_empty() && schema_encoding.is_empty() {
            0
        } else {
            self.schema_id(
                topic,
                schema_name,
                schema_encoding,
                Cow::Owned(schema_data.to_vec()),
            )?
        };
        self.add_channel_record(topic, schema_id, schema_name, message_encoding)?;
        Ok(())
    }

    /// Appends one message. The channel of `topic` is registered on first use; for egovox.v1
    /// types (`message_type` like `egovox.v1.CameraFrame`) the schema is the complete
    /// FileDescriptorSet, other types need [`add_channel`](Self::add_channel) first. A topic
    /// keeps its first type (schemaless channels accept any). Sequence numbers count per
    /// channel from 0.
    pub fn write(
        &mut self,
        topic: &str,
        message_type: &str,
        log_time_ns: u64,
        publish_time_ns: u64,
        payload: &[u8],
    ) -> Result<(), RecordingError> {
        self.check_usable()?;
        let slot = match self.topics.get(topic) {
            Some(&slot) => {
                let ch = &self.channels[slot];
                // Schemaless channels (added with an empty schema) take any type name.
                if ch.schema_id != 0 && ch.message_type != message_type {
                    return Err(RecordingError::ChannelMismatch {
                        topic: topic.to_string(),
                        registered: ch.message_type.clone(),
                        requested: message_type.to_string(),
                        path: self.path.clone(),
                    });
                }
                slot
            }
            None => self.register_builtin(topic, message_type)?,
        };
        self.append_message(slot, log_time_ns, publish_time_ns, payload)
    }

    /// Encodes `message` (an egovox.v1 type) and appends it, reusing one encode buffer.
    pub fn write_message<M: egovox_proto::Named>(
        &mut self,
        topic: &str,
        log_time_ns: u64,
        publish_time_ns: u64,
        message: &M,
    ) -> Result<(), RecordingError> {
        let mut buf = std::mem::take(&mut self.encode_buf);
        buf.clear();
        let encoded = message
            .encode(&mut buf)
            .map_err(|e| RecordingError::Encode {
                topic: topic.to_string(),
                message_type: M::FULL_NAME.to_string(),
                detail: e.to_string(),
            });
        let res = encoded
            .and_then(|()| self.write(topic, M::FULL_NAME, log_time_ns, publish_time_ns, &buf));
        self.encode_buf = buf;
        res
    }

    /// Closes the open chunk and writes it out, so everything written so far survives a crash.
    pub fn flush(&mut self) -> Result<(), RecordingError> {
        self.check_usable()?;
        self.seal_chunk()?;
        self.drain(0)?;
        if let Some(out) = self.out.as_mut() {
            out.file.flush().map_err(|source| RecordingError::Write {
                offset: self.pos,
                path: self.path.clone(),
                source,
            })?;
        }
        Ok(())
    }

    /// Writes the last chunk, the summary section and the footer, and syncs the file.
    ///
    /// After an earlier write error this still closes the file at the end of the last complete
    /// chunk and returns what the file holds. An error inside `finish` is returned after the
    /// same salvage has been attempted.
    pub fn finish(mut self) -> Result<WriteSummary, RecordingError> {
        self.close()
    }

    fn close(&mut self) -> Result<WriteSummary, RecordingError> {
        let mut first_error = None;
        if !self.failed
            && let Err(e) = self.seal_chunk().and_then(|()| self.drain(0))
        {
            first_error = Some(e);
        }
        self.compressors.shutdown();
        let Some(mut out) = self.out.take() else {
            return Err(RecordingError::WriterFailed {
                path: self.path.clone(),
            });
        };
        if self.failed {
            // Buffered chunks are gone; cut any partial bytes after the last complete record.
            self.lost_messages += self.chunk_messages;
            self.lost_messages += self.in_flight.drain(..).map(|p| p.messages).sum::<u64>();
            self.discard_chunk();
            let cut = out
                .file
                .set_len(self.pos)
                .and_then(|()| out.file.seek(SeekFrom::Start(self.pos)));
            if let Err(source) = cut {
                return Err(first_error.unwrap_or(RecordingError::Finish {
                    offset: self.pos,
                    path: self.path.clone(),
                    source,
                }));
            }
        }
        let tail = self.summary_bytes();
        let summary_at = self.pos;
        let written = out
            .write_all(self.pos, &[&tail])
            .and_then(|()| out.file.flush())
            .and_then(|()| out.file.sync_data());
        if let Err(source) = written {
            return Err(first_error.unwrap_or(RecordingError::Finish {
                offset: summary_at,
                path: self.path.clone(),
                source,
            }));
        }
        self.pos += tail.len() as u64;
        if let Some(e) = first_error {
            return Err(e);
        }
        let summary = WriteSummary {
            messages: self.channels.iter().map(|c| c.committed).sum(),
            payload_bytes: self.channels.iter().map(|c| c.committed_bytes).sum(),
            file_bytes: self.pos,
            chunks: self.chunk_indexes.len() as u64,
            topics: self
                .channels
                .iter()
                .map(|c| (c.topic.clone(), c.committed))
                .collect(),
            time_range: self.bounds,
            lost_messages: self.lost_messages,
        };
        tracing::info!(
            path = %self.path.display(),
            messages = summary.messages,
            bytes = summary.file_bytes,
            lost = summary.lost_messages,
            "recording finished"
        );
        Ok(summary)
    }

    fn check_usable(&self) -> Result<(), RecordingError> {
        if self.failed || self.out.is_none() {
            return Err(RecordingError::WriterFailed {
                path: self.path.clone(),
            });
        }
        Ok(())
    }

    fn register_builtin(
        &mut self,
        topic: &str,
        message_type: &str,
    ) -> Result<usize, RecordingError> {
        if !egovox_proto::MESSAGE_NAMES.contains(&message_type) {
            return Err(RecordingError::UnknownMessageType {
                topic: topic.to_string(),
                message_type: message_type.to_string(),
                path: self.path.clone(),
            });
        }
        let schema_id = self.schema_id(
            topic,
            message_type,
            PROTOBUF_ENCODING,
            Cow::Borrowed(egovox_proto::FILE_DESCRIPTOR_SET),
        )?;
        self.add_channel_record(topic, schema_id, message_type, PROTOBUF_ENCODING)
    }

    /// Id of an identical schema already written, or a new schema record in the open chunk.
    fn schema_id(
        &mut self,
        topic: &str,
        name: &str,
        encoding: &str,
        data: Cow<'static, [u8]>,
    ) -> Result<u16, RecordingError> {
        if let Some(s) = self
            .schemas
            .iter()
            .find(|s| s.name == name && s.encoding == encoding && s.data == data)
        {
            return Ok(s.id);
        }
        let id = u16::try_from(self.schemas.len() + 1).map_err(|_| RecordingError::TooMany {
            what: "schemas",
            topic: topic.to_string(),
            path: self.path.clone(),
        })?;
        let r = self.chunk.begin_record(op::SCHEMA);
        self.chunk.put_u16(id);
        self.chunk.put_str(name);
        self.chunk.put_str(encoding);
        self.chunk.put_bytes32(&data);
        self.chunk.end_record(r);
        self.schemas.push(SchemaEntry {
            id,
            name: name.to_string(),
            encoding: encoding.to_string(),
            data,
        });
        Ok(id)
    }

    fn add_channel_record(
        &mut self,
        topic: &str,
        schema_id: u16,
        message_type: &str,
        message_encoding: &str,
    ) -> Result<usize, RecordingError> {
        let id = u16::try_from(self.channels.len() + 1).map_err(|_| RecordingError::TooMany {
            what: "channels",
            topic: topic.to_string(),
            path: self.path.clone(),
        })?;
        write_channel_record(&mut self.chunk, id, schema_id, topic, message_encoding);
        let slot = self.channels.len();
        self.channels.push(ChannelEntry {
            id,
            schema_id,
            topic: topic.to_string(),
            message_type: message_type.to_string(),
            message_encoding: message_encoding.to_string(),
            next_sequence: 0,
            committed: 0,
            committed_bytes: 0,
            pending: Vec::new(),
            pending_bytes: 0,
        });
        self.topics.insert(topic.into(), slot);
        Ok(slot)
    }

    fn append_message(
        &mut self,
        slot: usize,
        log_time_ns: u64,
        publish_time_ns: u64,
        payload: &[u8],
    ) -> Result<(), RecordingError> {
        let ch = &mut self.channels[slot];
        let offset = self.chunk.len() as u64;
        self.chunk
            .reserve(RECORD_PREFIX + MESSAGE_HEADER_LEN + payload.len());
        self.chunk.put_u8(op::MESSAGE);
        self.chunk
            .put_u64((MESSAGE_HEADER_LEN + payload.len()) as u64);
        self.chunk.put_u16(ch.id);
        self.chunk.put_u32(ch.next_sequence);
        self.chunk.put_u64(log_time_ns);
        self.chunk.put_u64(publish_time_ns);
        self.chunk.extend_from_slice(payload);
        ch.next_sequence = ch.next_sequence.wrapping_add(1);
        ch.pending.push([log_time_ns, offset]);
        ch.pending_bytes += payload.len() as u64;
        self.chunk_messages += 1;
        self.chunk_bounds = Some(match self.chunk_bounds {
            None => (log_time_ns, log_time_ns),
            Some((a, b)) => (a.min(log_time_ns), b.max(log_time_ns)),
        });
        if self.chunk.len() as u64 >= self.options.chunk_size {
            self.seal_chunk()?;
            let limit = self.compressors.max_in_flight();
            self.drain(limit)?;
        }
        Ok(())
    }

    /// Appends bytes that form complete records; on failure the writer stops.
    fn append_committed(&mut self, bufs: &[&[u8]]) -> Result<(), RecordingError> {
        let Some(out) = self.out.as_mut() else {
            return Err(RecordingError::WriterFailed {
                path: self.path.clone(),
            });
        };
        if let Err(source) = out.write_all(self.pos, bufs) {
            self.failed = true;
            tracing::error!(
                path = %self.path.display(),
                offset = self.pos,
                error = %source,
                "recording write failed; keeping the chunks before this offset"
            );
            return Err(RecordingError::Write {
                offset: self.pos,
                path: self.path.clone(),
                source,
            });
        }
        for b in bufs {
            self.crc.update(b);
            self.pos += b.len() as u64;
        }
        Ok(())
    }

    fn discard_chunk(&mut self) {
        self.chunk.clear();
        self.chunk_messages = 0;
        self.chunk_bounds = None;
        for ch in &mut self.channels {
            ch.pending.clear();
            ch.pending_bytes = 0;
        }
    }

    /// Hands the open chunk to compression (writing it at once when compressing inline).
    fn seal_chunk(&mut self) -> Result<(), RecordingError> {
        if self.chunk.is_empty() {
            return Ok(());
        }
        let seq = self.next_seq;
        self.next_seq += 1;
        let mut channels = Vec::new();
        for (slot, ch) in self.channels.iter_mut().enumerate() {
            if !ch.pending.is_empty() {
                let spare = self.spare_entries.pop().unwrap_or_default();
                channels.push((
                    slot,
                    std::mem::replace(&mut ch.pending, spare),
                    ch.pending_bytes,
                ));
                ch.pending_bytes = 0;
            }
        }
        let pending = PendingChunk {
            seq,
            messages: self.chunk_messages,
            bounds: self.chunk_bounds,
            channels,
        };
        self.chunk_messages = 0;
        self.chunk_bounds = None;
        let fresh = self
            .spare_records
            .pop()
            .unwrap_or_else(|| Vec::with_capacity(self.chunk.capacity()));
        let records = std::mem::replace(&mut self.chunk, fresh);
        let packed = self.spare_packed.pop().unwrap_or_default();
        match self.compressors.submit(Job {
            seq,
            records,
            packed,
        }) {
            Some(done) => self.commit(pending, done),
            None => {
                self.in_flight.push_back(pending);
                Ok(())
            }
        }
    }

    /// Writes compressed chunks in order until at most `limit` remain in flight.
    fn drain(&mut self, limit: usize) -> Result<(), RecordingError> {
        while let Some(front) = self.in_flight.front() {
            let block = self.in_flight.len() > limit;
            let Some(done) = self.compressors.take(front.seq, block) else {
                break;
            };
            let Some(pending) = self.in_flight.pop_front() else {
                break;
            };
            self.commit(pending, done)?;
        }
        Ok(())
    }

    /// Writes one compressed chunk and its message indexes, and books its messages.
    fn commit(&mut self, pending: PendingChunk, done: Done) -> Result<(), RecordingError> {
        let chunk_offset = self.pos;
        let compression = self.options.compression;
        if let Err(source) = done.result {
            self.failed = true;
            self.lost_messages += pending.messages;
            return Err(RecordingError::Compress {
                codec: compression.mcap_name(),
                offset: chunk_offset,
                path: self.path.clone(),
                source,
            });
        }
        let name = compression.mcap_name();
        let data: &[u8] = if compression == Compression::None {
            &done.records
        } else {
            &done.packed
        };
        let (start_ns, end_ns) = pending.bounds.unwrap_or((0, 0));
        let uncompressed_size = done.records.len() as u64;

        let mut head = std::mem::take(&mut self.scratch);
        head.clear();
        head.put_u8(op::CHUNK);
        head.put_u64((8 + 8 + 8 + 4 + 4 + name.len() + 8 + data.len()) as u64);
        head.put_u64(start_ns);
        head.put_u64(end_ns);
        head.put_u64(uncompressed_size);
        head.put_u32(done.crc);
        head.put_str(name);
        head.put_u64(data.len() as u64);
        let chunk_length = (head.len() + data.len()) as u64;

        let mut idx = std::mem::take(&mut self.index_buf);
        idx.clear();
        let mut message_index_offsets = Vec::with_capacity(pending.channels.len());
        for (slot, entries, _) in &pending.channels {
            let id = self.channels[*slot].id;
            message_index_offsets.push((id, chunk_offset + chunk_length + idx.len() as u64));
            idx.put_u8(op::MESSAGE_INDEX);
            idx.put_u64((2 + 4 + 16 * entries.len()) as u64);
            idx.put_u16(id);
            idx.put_u32((16 * entries.len()) as u32);
            for [t, o] in entries {
                idx.put_u64(*t);
                idx.put_u64(*o);
            }
        }
        let res = self.append_committed(&[&head, data, &idx]);
        let message_index_length = idx.len() as u64;
        let compressed_size = data.len() as u64;
        self.scratch = head;
        self.index_buf = idx;
        let Done {
            mut records,
            mut packed,
            ..
        } = done;
        records.clear();
        packed.clear();
        self.spare_records.push(records);
        self.spare_packed.push(packed);
        if let Err(e) = res {
            self.lost_messages += pending.messages;
            return Err(e);
        }

        self.chunk_indexes.push(ChunkIndexEntry {
            start_ns,
            end_ns,
            offset: chunk_offset,
            length: chunk_length,
            message_index_offsets,
            message_index_length,
            compressed_size,
            uncompressed_size,
        });
        for (slot, mut entries, bytes) in pending.channels {
            let ch = &mut self.channels[slot];
            ch.committed += entries.len() as u64;
            ch.committed_bytes += bytes;
            entries.clear();
            self.spare_entries.push(entries);
        }
        if let Some((a, b)) = pending.bounds {
            self.bounds = Some(match self.bounds {
                None => (a, b),
                Some((x, y)) => (x.min(a), y.max(b)),
            });
        }
        Ok(())
    }

    /// DataEnd, the summary section, the footer and the closing magic.
    fn summary_bytes(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(4096 + self.chunk_indexes.len() * 96);
        let r = b.begin_record(op::DATA_END);
        b.put_u32(self.crc.clone().finalize());
        b.end_record(r);

        let summary_start = self.pos + b.len() as u64;
        let base = b.len();
        let at = |b: &Vec<u8>| summary_start + (b.len() - base) as u64;
        let mut groups: Vec<(u8, u64, u64)> = Vec::new();

        let g = at(&b);
        for s in &self.schemas {
            let r = b.begin_record(op::SCHEMA);
            b.put_u16(s.id);
            b.put_str(&s.name);
            b.put_str(&s.encoding);
            b.put_bytes32(&s.data);
            b.end_record(r);
        }
        if !self.schemas.is_empty() {
            groups.push((op::SCHEMA, g, at(&b) - g));
        }

        let g = at(&b);
        for c in &self.channels {
            write_channel_record(&mut b, c.id, c.schema_id, &c.topic, &c.message_encoding);
        }
        if !self.channels.is_empty() {
            groups.push((op::CHANNEL, g, at(&b) - g));
        }

        let g = at(&b);
        let r = b.begin_record(op::STATISTICS);
        let (start, end) = self.bounds.unwrap_or((0, 0));
        b.put_u64(self.channels.iter().map(|c| c.committed).sum());
        b.put_u16(self.schemas.len() as u16);
        b.put_u32(self.channels.len() as u32);
        b.put_u32(0); // attachments
        b.put_u32(1); // the egovox metadata record
        b.put_u32(self.chunk_indexes.len() as u32);
        b.put_u64(start);
        b.put_u64(end);
        b.put_u32((self.channels.len() * 10) as u32);
        for c in &self.channels {
            b.put_u16(c.id);
            b.put_u64(c.committed);
        }
        b.end_record(r);
        groups.push((op::STATISTICS, g, at(&b) - g));

        let g = at(&b);
        for ci in &self.chunk_indexes {
            let r = b.begin_record(op::CHUNK_INDEX);
            b.put_u64(ci.start_ns);
            b.put_u64(ci.end_ns);
            b.put_u64(ci.offset);
            b.put_u64(ci.length);
            b.put_u32((ci.message_index_offsets.len() * 10) as u32);
            for (ch, off) in &ci.message_index_offsets {
                b.put_u16(*ch);
                b.put_u64(*off);
            }
            b.put_u64(ci.message_index_length);
            b.put_str(self.options.compression.mcap_name());
            b.put_u64(ci.compressed_size);
            b.put_u64(ci.uncompressed_size);
            b.end_record(r);
        }
        if !self.chunk_indexes.is_empty() {
            groups.push((op::CHUNK_INDEX, g, at(&b) - g));
        }

        let g = at(&b);
        let r = b.begin_record(op::METADATA_INDEX);
        b.put_u64(self.metadata_index.0);
        b.put_u64(self.metadata_index.1);
        b.put_str(METADATA_NAME);
        b.end_record(r);
        groups.push((op::METADATA_INDEX, g, at(&b) - g));

        let summary_offset_start = at(&b);
        for (opcode, start, len) in groups {
            let r = b.begin_record(op::SUMMARY_OFFSET);
            b.put_u8(opcode);
            b.put_u64(start);
            b.put_u64(len);
            b.end_record(r);
        }

        b.put_u8(op::FOOTER);
        b.put_u64(8 + 8 + 4);
        b.put_u64(summary_start);
        b.put_u64(summary_offset_start);
        // The summary CRC covers the summary section through the footer's offset fields.
        let crc = crc32fast::hash(&b[base..]);
        b.put_u32(crc);
        b.extend_from_slice(MAGIC);
        b
    }
}

fn write_channel_record(
    buf: &mut Vec<u8>,
    id: u16,
    schema_id: u16,
    topic: &str,
    message_encoding: &str,
) {
    let r = buf.begin_record(op::CHANNEL);
    buf.put_u16(id);
    buf.put_u16(schema_id);
    buf.put_str(topic);
    buf.put_str(message_encoding);
    buf.put_u32(0); // no channel metadata
    buf.end_record(r);
}

impl Drop for RecordingWriter {
    fn drop(&mut self) {
        if self.out.is_some()
            && let Err(e) = self.close()
        {
            tracing::error!(error = %e, "recording dropped without finish() and could not be closed");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn payload(i: u64, len: usize) -> Vec<u8> {
        (0..len).map(|j| (i as usize * 31 + j * 7) as u8).collect()
    }

    fn quota_writer(path: &Path, quota: u64, options: WriterOptions) -> RecordingWriter {
        let file = File::create(path).unwrap();
        RecordingWriter::with_output(
            path.to_path_buf(),
            Output {
                file,
                quota: Some(quota),
            },
            options,
        )
        .unwrap()
    }

    #[test]
    fn disk_full_keeps_complete_chunks_and_closes_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("full.mcap");
        let opts = WriterOptions::default()
            .with_chunk_size(64 << 10)
            .with_compression(Compression::None);
        // The quota falls late in the fifth chunk (chunks of seven 10 kB messages), so the part
        // of it that is cut off frees more room than the summary section needs (the schemas in it
        // carry the whole egovox.v1 descriptor set).
        let mut w = quota_writer(&path, 340 << 10, opts);
        let mut accepted = 0u64;
        let err = loop {
            match w.write(
                "sensor/points",
                "egovox.v1.PointObservations",
                accepted,
                accepted,
                &payload(accepted, 10_000),
            ) {
                Ok(()) => accepted += 1,
                Err(e) => break e,
            }
            assert!(accepted < 1000, "quota never hit");
        };
        let msg = err.to_string();
        assert!(
            matches!(&err, RecordingError::Write { source, .. } if source.kind() == io::ErrorKind::StorageFull),
            "{msg}"
        );
        assert!(msg.ends_with(path.to_str().unwrap()), "{msg}");
        // Later writes refuse, naming the path.
        let again = w
            .write("sensor/points", "egovox.v1.PointObservations", 0, 0, b"x")
            .unwrap_err();
        assert!(matches!(again, RecordingError::WriterFailed { .. }));
        // The summary fits: truncating the failed chunk freed its space.
        let summary = w.finish().unwrap();
        assert!(summary.messages > 0);
        assert_eq!(summary.messages + summary.lost_messages, accepted + 1);
        assert_eq!(summary.file_bytes, std::fs::metadata(&path).unwrap().len());

        let reader = crate::RecordingReader::open(&path).unwrap();
        assert!(
            reader.recovery().is_none(),
            "salvaged file has a valid summary"
        );
        assert_eq!(reader.message_count(), summary.messages);
        let mut n = 0u64;
        for m in reader.messages() {
            let m = m.unwrap();
            assert_eq!(m.data, payload(n, 10_000));
            n += 1;
        }
        assert_eq!(n, summary.messages);
    }

    #[test]
    fn channel_type_is_fixed_per_topic() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.mcap");
        let mut w = RecordingWriter::create(&path, WriterOptions::default()).unwrap();
        w.write("gt/obbs", "egovox.v1.Boxes", 1, 1, b"").unwrap();
        let e = w.write("gt/obbs", "egovox.v1.Mesh", 2, 2, b"").unwrap_err();
        assert!(
            matches!(&e, RecordingError::ChannelMismatch { registered, requested, .. }
                if registered == "egovox.v1.Boxes" && requested == "egovox.v1.Mesh"),
            "{e}"
        );
        let e = w.write("x/y", "foo.Bar", 2, 2, b"").unwrap_err();
        assert!(
            matches!(e, RecordingError::UnknownMessageType { .. }),
            "{e}"
        );
        w.add_channel("x/y", "foo.Bar", "jsonschema", b"{}", "json")
            .unwrap();
        w.add_channel("x/y", "foo.Bar", "jsonschema", b"{}", "json")
            .unwrap();
        assert!(
            w.add_channel("x/y", "foo.Bar", "jsonschema", b"{\"a\":1}", "json")
                .is_err()
        );
        w.write("x/y", "foo.Bar", 3, 3, b"{}").unwrap();
        let s = w.finish().unwrap();
        assert_eq!(s.messages, 2);
        assert_eq!(s.topics.get("x/y"), Some(&1));
    }

    #[test]
    fn unwritable_path_names_the_path() {
        let e = RecordingWriter::create("/nonexistent-dir/x.mcap", WriterOptions::default())
            .err()
            .unwrap();
        assert!(matches!(e, RecordingError::Create { .. }));
        assert!(e.to_string().ends_with("/nonexistent-dir/x.mcap"), "{e}");
    }
}
