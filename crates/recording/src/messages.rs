//! Log-time ordered iteration: a k-way merge over the chunks (and runs of unchunked records)
//! whose time ranges overlap, loading each chunk only when the merge reaches its start time and
//! dropping it once its last message is out, so memory holds only the overlapping chunks.

use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::sync::Arc;

use crate::codec::ChunkDecompressor;
use crate::error::RecordingError;
use crate::reader::{RecordingReader, SourceKind};
use crate::topic_filter::TopicFilter;
use crate::wire::{self, op};

/// One message read back from a recording.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordedMessage {
    /// Channel topic, e.g. `sensor/rgb/frame`.
    pub topic: Arc<str>,
    /// Schema name, e.g. `egovox.v1.CameraFrame`.
    pub message_type: Arc<str>,
    /// Schema encoding, e.g. `protobuf`.
    pub schema_encoding: Arc<str>,
    /// Message encoding, e.g. `protobuf`.
    pub message_encoding: Arc<str>,
    /// MCAP channel id.
    pub channel_id: u16,
    /// Log time, nanoseconds.
    pub log_time_ns: u64,
    /// Publish time, nanoseconds.
    pub publish_time_ns: u64,
    /// Per-channel sequence number assigned by the writer.
    pub sequence: u32,
    /// The encoded message.
    pub data: Vec<u8>,
}

impl RecordedMessage {
    /// Decodes the payload as the prost message `M`.
    pub fn decode<M: prost::Message + Default>(&self) -> Result<M, prost::DecodeError> {
        M::decode(self.data.as_slice())
    }
}

/// Which messages a read yields: a log-time window `[start_ns, end_ns)` and a topic filter.
#[derive(Debug, Clone, Default)]
pub struct ReadFilter {
    /// First log time included (inclusive), nanoseconds.
    pub start_ns: Option<u64>,
    /// First log time excluded, nanoseconds.
    pub end_ns: Option<u64>,
    /// Topics to include.
    pub topics: TopicFilter,
}

impl ReadFilter {
    /// Everything.
    pub fn new() -> Self {
        Self::default()
    }

    /// Only log times in `[start_ns, end_ns)`.
    pub fn time_window(mut self, start_ns: u64, end_ns: u64) -> Self {
        self.start_ns = Some(start_ns);
        self.end_ns = Some(end_ns);
        self
    }

    /// Only log times at or after `start_ns` (a seek).
    pub fn starting_at(mut self, start_ns: u64) -> Self {
        self.start_ns = Some(start_ns);
        self
    }

    /// Only log times before `end_ns`.
    pub fn ending_before(mut self, end_ns: u64) -> Self {
        self.end_ns = Some(end_ns);
        self
    }

    /// Only topics passing `topics`.
    pub fn topics(mut self, topics: TopicFilter) -> Self {
        self.topics = topics;
        self
    }
}

/// A loaded chunk's matching messages, sorted by (log time, offset).
struct Loaded {
    source: usize,
    /// Decompressed records; `None` for unchunked runs, read in place from the file.
    buf: Option<Vec<u8>>,
    entries: Vec<(u64, usize)>,
    cursor: usize,
}

/// Iterator over [`RecordedMessage`]s in log-time order; equal log times keep file order.
///
/// Yields `Err` once and then ends if a chunk turns out to be damaged.
pub struct Messages<'r> {
    reader: &'r RecordingReader,
    filter: ReadFilter,
    /// `wanted[id]`: channel id passes the topic filter.
    wanted: Vec<bool>,
    /// Source indices to visit, sorted by (start time, file offset).
    plan: Vec<usize>,
    next_plan: usize,
    slots: Vec<Option<Loaded>>,
    free_slots: Vec<usize>,
    /// (log time, source file offset, slot): the next message of every loaded source.
    heap: BinaryHeap<Reverse<(u64, u64, usize)>>,
    buffers: Vec<Vec<u8>>,
    decompressor: ChunkDecompressor,
    done: bool,
}

impl<'r> Messages<'r> {
    pub(crate) fn new(reader: &'r RecordingReader, filter: ReadFilter) -> Self {
        let max_id = reader
            .channels()
            .iter()
            .map(|c| c.id as usize)
            .max()
            .unwrap_or(0);
        let mut wanted = vec![false; max_id + 1];
        for c in reader.channels() {
            if filter.topics.matches(&c.topic) {
                wanted[c.id as usize] = true;
            }
        }
        let mut it = Self {
            reader,
            filter,
            wanted,
            plan: Vec::new(),
            next_plan: 0,
            slots: Vec::new(),
            free_slots: Vec::new(),
            heap: BinaryHeap::new(),
            buffers: Vec::new(),
            decompressor: ChunkDecompressor::default(),
            done: false,
        };
        it.make_plan();
        it
    }

    /// Restarts the iteration at the first message with log time >= `log_time_ns`, keeping the
    /// end of the window and the topic filter.
    pub fn seek(&mut self, log_time_ns: u64) {
        self.filter.start_ns = Some(log_time_ns);
        for slot in 0..self.slots.len() {
            self.release(slot);
        }
        self.heap.clear();
        self.done = false;
        self.make_plan();
    }

    /// Chunks currently held decompressed: those overlapping the merge's current log time.
    pub fn buffered_chunks(&self) -> usize {
        self.slots.iter().filter(|s| s.is_some()).count()
    }

    fn in_window(&self, t: u64) -> bool {
        self.filter.start_ns.is_none_or(|s| t >= s) && self.filter.end_ns.is_none_or(|e| t < e)
    }

    fn make_plan(&mut self) {
        let start = self.filter.start_ns.unwrap_or(0);
        let end = self.filter.end_ns;
        let wanted = &self.wanted;
        let sources = self.reader.sources();
        let mut plan: Vec<usize> = (0..sources.len())
            .filter(|&i| {
                let s = &sources[i];
                s.message_count > 0
                    && s.end_ns >= start
                    && end.is_none_or(|e| s.start_ns < e)
                    && s.channels
                        .iter()
                        .any(|&c| wanted.get(c as usize).copied().unwrap_or(false))
            })
            .collect();
        plan.sort_by_key(|&i| (sources[i].start_ns, sources[i].offset));
        self.plan = plan;
        self.next_plan = 0;
    }

    fn corrupt(&self, offset: u64, detail: String) -> RecordingError {
        corrupt(self.reader, offset, detail)
    }

    /// Loads source `idx`; returns its slot when it holds matching messages.
    fn load(&mut self, idx: usize) -> Result<Option<usize>, RecordingError> {
        let reader = self.reader;
        let source = &reader.sources()[idx];
        let file = reader.data();
        let (buf, records): (Option<Vec<u8>>, std::ops::Range<usize>) = match &source.kind {
            SourceKind::Chunk {
                compression,
                data,
                uncompressed_size,
                crc,
            } => {
                let mut buf = self.buffers.pop().unwrap_or_default();
                let Some(src) = file.get(data.clone()) else {
                    return Err(
                        self.corrupt(source.offset, "chunk data lies outside the file".into())
                    );
                };
                if let Err(detail) =
                    self.decompressor
                        .decompress(compression, src, *uncompressed_size, &mut buf)
                {
                    return Err(self.corrupt(source.offset, detail));
                }
                if *crc != 0 {
                    let actual = crc32fast::hash(&buf);
                    if actual != *crc {
                        return Err(self.corrupt(
                            source.offset,
                            format!("chunk CRC {actual:08x} does not match the stored {crc:08x}"),
                        ));
                    }
                }
                let len = buf.len();
                (Some(buf), 0..len)
            }
            SourceKind::Inline { records } => (None, records.clone()),
        };
        let bytes: &[u8] = match &buf {
            Some(b) => b,
            None => file,
        };
        let mut entries = Vec::new();
        let mut sorted = true;
        let mut last = 0u64;
        let mut pos = records.start;
        while pos < records.end {
            let rec = match wire::frame_at(&bytes[..records.end], pos) {
                Ok(r) => r,
                Err(e) => return Err(self.corrupt(source.offset, format!("record at {pos}: {e}"))),
            };
            if rec.opcode == op::MESSAGE {
                let (h, _) = wire::parse_message(rec.body).map_err(|e| {
                    self.corrupt(source.offset, format!("record at {pos}: {}", e.0))
                })?;
                if self
                    .wanted
                    .get(h.channel_id as usize)
                    .copied()
                    .unwrap_or(false)
                    && self.in_window(h.log_time)
                {
                    sorted &= h.log_time >= last;
                    last = h.log_time;
                    entries.push((h.log_time, pos));
                }
            }
            pos = rec.end;
        }
        if entries.is_empty() {
            if let Some(b) = buf {
                self.buffers.push(b);
            }
            return Ok(None);
        }
        if !sorted {
            entries.sort_unstable();
        }
        let loaded = Loaded {
            source: idx,
            buf,
            entries,
            cursor: 0,
        };
        let slot = match self.free_slots.pop() {
            Some(s) => {
                self.slots[s] = Some(loaded);
                s
            }
            None => {
                self.slots.push(Some(loaded));
                self.slots.len() - 1
            }
        };
        Ok(Some(slot))
    }

    fn release(&mut self, slot: usize) {
        if let Some(loaded) = self.slots.get_mut(slot).and_then(Option::take) {
            if let Some(b) = loaded.buf {
                self.buffers.push(b);
            }
            self.free_slots.push(slot);
        }
    }

    fn next_message(&mut self) -> Result<Option<RecordedMessage>, RecordingError> {
        let sources = self.reader.sources();
        // Load every source that may hold a message earlier than the current minimum.
        while self.next_plan < self.plan.len() {
            let idx = self.plan[self.next_plan];
            if let Some(Reverse((t, _, _))) = self.heap.peek()
                && sources[idx].start_ns > *t
            {
                break;
            }
            self.next_plan += 1;
            if let Some(slot) = self.load(idx)? {
                self.push_head(slot);
            }
        }
        let Some(Reverse((_, _, slot))) = self.heap.pop() else {
            return Ok(None);
        };
        let reader = self.reader;
        let Some(loaded) = self.slots.get_mut(slot).and_then(Option::as_mut) else {
            return Ok(None);
        };
        let (_, pos) = loaded.entries[loaded.cursor];
        loaded.cursor += 1;
        let source_offset = sources[loaded.source].offset;
        let bytes: &[u8] = match &loaded.buf {
            Some(b) => b,
            None => reader.data(),
        };
        let rec = wire::frame_at(bytes, pos)
            .map_err(|e| corrupt(reader, source_offset, e.to_string()))?;
        let (h, payload) =
            wire::parse_message(rec.body).map_err(|e| corrupt(reader, source_offset, e.0))?;
        let Some(ch) = reader.channel_ref(h.channel_id) else {
            return Err(corrupt(
                reader,
                source_offset,
                format!("message of unknown channel {}", h.channel_id),
            ));
        };
        let msg = RecordedMessage {
            topic: ch.topic.clone(),
            message_type: ch.message_type.clone(),
            schema_encoding: ch.schema_encoding.clone(),
            message_encoding: ch.message_encoding.clone(),
            channel_id: h.channel_id,
            log_time_ns: h.log_time,
            publish_time_ns: h.publish_time,
            sequence: h.sequence,
            data: payload.to_vec(),
        };
        self.push_head(slot);
        Ok(Some(msg))
    }

    /// Queues the slot's next message, or frees the slot when it has none left.
    fn push_head(&mut self, slot: usize) {
        let sources = self.reader.sources();
        let head = self.slots[slot].as_ref().and_then(|l| {
            l.entries
                .get(l.cursor)
                .map(|&(t, _)| (t, sources[l.source].offset))
        });
        match head {
            Some((t, off)) => self.heap.push(Reverse((t, off, slot))),
            None => self.release(slot),
        }
    }
}

fn corrupt(reader: &RecordingReader, offset: u64, detail: String) -> RecordingError {
    RecordingError::Corrupt {
        offset,
        detail,
        path: reader.path().to_path_buf(),
    }
}

impl Iterator for Messages<'_> {
    type Item = Result<RecordedMessage, RecordingError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        match self.next_message() {
            Ok(Some(m)) => Some(Ok(m)),
            Ok(None) => {
                self.done = true;
                None
            }
            Err(e) => {
                self.done = true;
                Some(Err(e))
            }
        }
    }
}

impl std::iter::FusedIterator for Messages<'_> {}
