//! MCAP record framing (<https://mcap.dev/spec>): opcodes, little-endian encoders that append to a
//! `Vec<u8>`, and a bounds-checked parser that never panics on hostile bytes.

use std::collections::BTreeMap;

/// The 8 bytes every MCAP file starts and ends with.
pub(crate) const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// Record opcodes of the MCAP spec.
pub(crate) mod op {
    pub const HEADER: u8 = 0x01;
    pub const FOOTER: u8 = 0x02;
    pub const SCHEMA: u8 = 0x03;
    pub const CHANNEL: u8 = 0x04;
    pub const MESSAGE: u8 = 0x05;
    pub const CHUNK: u8 = 0x06;
    pub const MESSAGE_INDEX: u8 = 0x07;
    pub const CHUNK_INDEX: u8 = 0x08;
    pub const STATISTICS: u8 = 0x0B;
    pub const METADATA: u8 = 0x0C;
    pub const METADATA_INDEX: u8 = 0x0D;
    pub const SUMMARY_OFFSET: u8 = 0x0E;
    pub const DATA_END: u8 = 0x0F;
}

/// Opcode + u64 length prefix of every record.
pub(crate) const RECORD_PREFIX: usize = 9;
/// Fixed part of a Message record body: channel id, sequence, log time, publish time.
pub(crate) const MESSAGE_HEADER_LEN: usize = 2 + 4 + 8 + 8;
/// Footer record (prefix + body) plus the closing magic.
pub(crate) const FOOTER_AND_MAGIC: usize = RECORD_PREFIX + 8 + 8 + 4 + MAGIC.len();

/// Appends little-endian MCAP primitives to a byte buffer.
pub(crate) trait Put {
    fn put_u8(&mut self, v: u8);
    fn put_u16(&mut self, v: u16);
    fn put_u32(&mut self, v: u32);
    fn put_u64(&mut self, v: u64);
    /// u32 byte length, then UTF-8 bytes.
    fn put_str(&mut self, s: &str);
    /// u32 byte length, then the bytes.
    fn put_bytes32(&mut self, b: &[u8]);
    /// u32 byte length of the entries, then key/value strings.
    fn put_str_map(&mut self, map: &BTreeMap<String, String>);
    /// Starts a record; returns the position to pass to [`Put::end_record`].
    fn begin_record(&mut self, opcode: u8) -> usize;
    /// Backfills the length of the record begun at `start`.
    fn end_record(&mut self, start: usize);
}

impl Put for Vec<u8> {
    #[inline]
    fn put_u8(&mut self, v: u8) {
        self.push(v);
    }
    #[inline]
    fn put_u16(&mut self, v: u16) {
        self.extend_from_slice(&v.to_le_bytes());
    }
    #[inline]
    fn put_u32(&mut self, v: u32) {
        self.extend_from_slice(&v.to_le_bytes());
    }
    #[inline]
    fn put_u64(&mut self, v: u64) {
        self.extend_from_slice(&v.to_le_bytes());
    }
    fn put_str(&mut self, s: &str) {
        self.put_bytes32(s.as_bytes());
    }
    fn put_bytes32(&mut self, b: &[u8]) {
        // Strings and schema data above 4 GiB cannot be expressed in MCAP; the writer's inputs
        // (topics, names, descriptor sets) are orders of magnitude smaller.
        self.put_u32(b.len() as u32);
        self.extend_from_slice(b);
    }
    fn put_str_map(&mut self, map: &BTreeMap<String, String>) {
        let len_at = self.len();
        self.put_u32(0);
        for (k, v) in map {
            self.put_str(k);
            self.put_str(v);
        }
        let n = (self.len() - len_at - 4) as u32;
        self[len_at..len_at + 4].copy_from_slice(&n.to_le_bytes());
    }
    fn begin_record(&mut self, opcode: u8) -> usize {
        let start = self.len();
        self.push(opcode);
        self.put_u64(0);
        start
    }
    fn end_record(&mut self, start: usize) {
        let len = (self.len() - start - RECORD_PREFIX) as u64;
        self[start + 1..start + RECORD_PREFIX].copy_from_slice(&len.to_le_bytes());
    }
}

/// Why a parse failed; the caller adds the file offset and path.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct ParseError(pub String);

pub(crate) type ParseResult<T> = Result<T, ParseError>;

/// A bounds-checked little-endian reader over one record body.
pub(crate) struct Cursor<'a> {
    buf: &'a [u8],
    pos: usize,
    what: &'static str,
}

impl<'a> Cursor<'a> {
    /// Reads `buf`, naming `what` (e.g. "chunk index") in errors.
    pub(crate) fn new(buf: &'a [u8], what: &'static str) -> Self {
        Self { buf, pos: 0, what }
    }

    fn take(&mut self, n: usize) -> ParseResult<&'a [u8]> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.buf.len())
            .ok_or_else(|| {
                ParseError(format!(
                    "{} record ends early: needs {n} bytes at {} of {}",
                    self.what,
                    self.pos,
                    self.buf.len()
                ))
            })?;
        let s = &self.buf[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn array<const N: usize>(&mut self) -> ParseResult<[u8; N]> {
        let s = self.take(N)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        Ok(a)
    }

    pub(crate) fn u16(&mut self) -> ParseResult<u16> {
        Ok(u16::from_le_bytes(self.array()?))
    }
    pub(crate) fn u32(&mut self) -> ParseResult<u32> {
        Ok(u32::from_le_bytes(self.array()?))
    }
    pub(crate) fn u64(&mut self) -> ParseResult<u64> {
        Ok(u64::from_le_bytes(self.array()?))
    }

    /// u32-length-prefixed bytes.
    pub(crate) fn bytes32(&mut self) -> ParseResult<&'a [u8]> {
        let n = self.u32()? as usize;
        self.take(n)
    }

    /// u64-length-prefixed bytes.
    pub(crate) fn bytes64(&mut self) -> ParseResult<&'a [u8]> {
        let n = self.u64()?;
        let n = usize::try_from(n)
            .map_err(|_| ParseError(format!("{} record: length {n} too large", self.what)))?;
        self.take(n)
    }

    pub(crate) fn string(&mut self) -> ParseResult<String> {
        let b = self.bytes32()?;
        std::str::from_utf8(b).map(str::to_owned).map_err(|_| {
            ParseError(format!(
                "{} record holds a string that is not UTF-8",
                self.what
            ))
        })
    }

    pub(crate) fn str_map(&mut self) -> ParseResult<BTreeMap<String, String>> {
        let body = self.bytes32()?;
        let mut inner = Cursor::new(body, self.what);
        let mut map = BTreeMap::new();
        while !inner.is_empty() {
            let k = inner.string()?;
            let v = inner.string()?;
            map.insert(k, v);
        }
        Ok(map)
    }

    /// The rest of the body.
    pub(crate) fn rest(&mut self) -> &'a [u8] {
        let s = &self.buf[self.pos..];
        self.pos = self.buf.len();
        s
    }

    pub(crate) fn is_empty(&self) -> bool {
        self.pos >= self.buf.len()
    }
}

/// One framed record inside a byte slice.
#[derive(Debug, Clone, Copy)]
pub(crate) struct RawRecord<'a> {
    pub opcode: u8,
    pub body: &'a [u8],
    /// Offset of the record's opcode byte within the scanned slice.
    pub offset: usize,
    /// Offset just past the record within the scanned slice.
    pub end: usize,
}

/// Why a framed record could not be read at some position.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum FrameError {
    /// Fewer than 9 bytes remain for opcode + length.
    TruncatedPrefix { remaining: usize },
    /// The length prefix points past the end of the slice.
    TruncatedBody {
        opcode: u8,
        len: u64,
        remaining: usize,
    },
}

impl std::fmt::Display for FrameError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FrameError::TruncatedPrefix { remaining } => {
                write!(
                    f,
                    "only {remaining} bytes left, a record needs 9 for opcode and length"
                )
            }
            FrameError::TruncatedBody {
                opcode,
                len,
                remaining,
            } => write!(
                f,
                "record with opcode {opcode:#04x} claims {len} bytes but only {remaining} remain"
            ),
        }
    }
}

/// Reads the record framed at `pos` of `buf`.
pub(crate) fn frame_at(buf: &[u8], pos: usize) -> Result<RawRecord<'_>, FrameError> {
    let remaining = buf.len().saturating_sub(pos);
    if remaining < RECORD_PREFIX {
        return Err(FrameError::TruncatedPrefix { remaining });
    }
    let opcode = buf[pos];
    let mut len_bytes = [0u8; 8];
    len_bytes.copy_from_slice(&buf[pos + 1..pos + RECORD_PREFIX]);
    let len = u64::from_le_bytes(len_bytes);
    let avail = remaining - RECORD_PREFIX;
    if len > avail as u64 {
        return Err(FrameError::TruncatedBody {
            opcode,
            len,
            remaining: avail,
        });
    }
    let start = pos + RECORD_PREFIX;
    let end = start + len as usize;
    Ok(RawRecord {
        opcode,
        body: &buf[start..end],
        offset: pos,
        end,
    })
}

/// The fixed header of a Message record.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct MessageHeader {
    pub channel_id: u16,
    pub sequence: u32,
    pub log_time: u64,
    pub publish_time: u64,
}

/// Parses a Message record body into its header and payload.
pub(crate) fn parse_message(body: &[u8]) -> ParseResult<(MessageHeader, &[u8])> {
    if body.len() < MESSAGE_HEADER_LEN {
        return Err(ParseError(format!(
            "message record has {} bytes, fewer than its {MESSAGE_HEADER_LEN}-byte header",
            body.len()
        )));
    }
    let mut c = Cursor::new(body, "message");
    let h = MessageHeader {
        channel_id: c.u16()?,
        sequence: c.u32()?,
        log_time: c.u64()?,
        publish_time: c.u64()?,
    };
    Ok((h, c.rest()))
}

/// A Schema record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct SchemaRecord {
    pub id: u16,
    pub name: String,
    pub encoding: String,
    pub data: Vec<u8>,
}

pub(crate) fn parse_schema(body: &[u8]) -> ParseResult<SchemaRecord> {
    let mut c = Cursor::new(body, "schema");
    Ok(SchemaRecord {
        id: c.u16()?,
        name: c.string()?,
        encoding: c.string()?,
        data: c.bytes32()?.to_vec(),
    })
}

/// A Channel record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct ChannelRecord {
    pub id: u16,
    pub schema_id: u16,
    pub topic: String,
    pub message_encoding: String,
}

pub(crate) fn parse_channel(body: &[u8]) -> ParseResult<ChannelRecord> {
    let mut c = Cursor::new(body, "channel");
    let id = c.u16()?;
    let schema_id = c.u16()?;
    let topic = c.string()?;
    let message_encoding = c.string()?;
    // Channel metadata is parsed to validate the record but not kept.
    c.str_map()?;
    Ok(ChannelRecord {
        id,
        schema_id,
        topic,
        message_encoding,
    })
}

/// A Chunk record's header and its (still compressed) records.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ChunkRecord<'a> {
    pub uncompressed_size: u64,
    pub uncompressed_crc: u32,
    pub compression: &'a str,
    pub records: &'a [u8],
    /// Offset of `records` within the chunk record body.
    pub records_offset_in_body: usize,
}

pub(crate) fn parse_chunk(body: &[u8]) -> ParseResult<ChunkRecord<'_>> {
    let mut c = Cursor::new(body, "chunk");
    // The time bounds are recomputed from the messages themselves.
    let _message_start_time = c.u64()?;
    let _message_end_time = c.u64()?;
    let uncompressed_size = c.u64()?;
    let uncompressed_crc = c.u32()?;
    let compression = std::str::from_utf8(c.bytes32()?)
        .map_err(|_| ParseError("chunk compression name is not UTF-8".into()))?;
    let records = c.bytes64()?;
    let records_offset_in_body = body.len() - records.len();
    if !c.is_empty() {
        return Err(ParseError(
            "chunk record has bytes after its records".into(),
        ));
    }
    Ok(ChunkRecord {
        uncompressed_size,
        uncompressed_crc,
        compression,
        records,
        records_offset_in_body,
    })
}

/// A Header record.
pub(crate) fn parse_header(body: &[u8]) -> ParseResult<(String, String)> {
    let mut c = Cursor::new(body, "header");
    Ok((c.string()?, c.string()?))
}

/// A Metadata record: name and key-values.
pub(crate) fn parse_metadata(body: &[u8]) -> ParseResult<(String, BTreeMap<String, String>)> {
    let mut c = Cursor::new(body, "metadata");
    Ok((c.string()?, c.str_map()?))
}

/// A Chunk Index record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct ChunkIndexRecord {
    pub message_start_time: u64,
    pub message_end_time: u64,
    pub chunk_start_offset: u64,
    pub chunk_length: u64,
    pub message_index_offsets: BTreeMap<u16, u64>,
    pub message_index_length: u64,
    pub compression: String,
    pub compressed_size: u64,
    pub uncompressed_size: u64,
}

pub(crate) fn parse_chunk_index(body: &[u8]) -> ParseResult<ChunkIndexRecord> {
    let mut c = Cursor::new(body, "chunk index");
    let message_start_time = c.u64()?;
    let message_end_time = c.u64()?;
    let chunk_start_offset = c.u64()?;
    let chunk_length = c.u64()?;
    let map = c.bytes32()?;
    let mut m = Cursor::new(map, "chunk index");
    let mut message_index_offsets = BTreeMap::new();
    while !m.is_empty() {
        let ch = m.u16()?;
        let off = m.u64()?;
        message_index_offsets.insert(ch, off);
    }
    Ok(ChunkIndexRecord {
        message_start_time,
        message_end_time,
        chunk_start_offset,
        chunk_length,
        message_index_offsets,
        message_index_length: c.u64()?,
        compression: c.string()?,
        compressed_size: c.u64()?,
        uncompressed_size: c.u64()?,
    })
}

/// A Statistics record (only the fields the reader checks).
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct StatisticsRecord {
    pub message_count: u64,
    pub chunk_count: u32,
}

pub(crate) fn parse_statistics(body: &[u8]) -> ParseResult<StatisticsRecord> {
    let mut c = Cursor::new(body, "statistics");
    let message_count = c.u64()?;
    let _schema_count = c.u16()?;
    let _channel_count = c.u32()?;
    let _attachment_count = c.u32()?;
    let _metadata_count = c.u32()?;
    let chunk_count = c.u32()?;
    Ok(StatisticsRecord {
        message_count,
        chunk_count,
    })
}

/// A Metadata Index record: offset, length, name.
pub(crate) fn parse_metadata_index(body: &[u8]) -> ParseResult<(u64, u64, String)> {
    let mut c = Cursor::new(body, "metadata index");
    Ok((c.u64()?, c.u64()?, c.string()?))
}

/// Iterates the (log time, offset) entries of a Message Index record body.
pub(crate) fn parse_message_index(body: &[u8]) -> ParseResult<(u16, &[u8])> {
    let mut c = Cursor::new(body, "message index");
    let channel = c.u16()?;
    let entries = c.bytes32()?;
    if entries.len() % 16 != 0 {
        return Err(ParseError(format!(
            "message index entries take {} bytes, not a multiple of 16",
            entries.len()
        )));
    }
    Ok((channel, entries))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn record_roundtrip_and_bounds() {
        let mut buf = Vec::new();
        let r = buf.begin_record(op::METADATA);
        buf.put_str("egovox");
        let mut m = BTreeMap::new();
        m.insert("recording_id".to_string(), "abc".to_string());
        buf.put_str_map(&m);
        buf.end_record(r);
        let rec = frame_at(&buf, 0).unwrap();
        assert_eq!(rec.opcode, op::METADATA);
        assert_eq!(rec.end, buf.len());
        let (name, map) = parse_metadata(rec.body).unwrap();
        assert_eq!(name, "egovox");
        assert_eq!(map, m);
        // Every truncation is an error, never a panic.
        for cut in 0..buf.len() {
            assert!(frame_at(&buf[..cut], 0).is_err(), "cut {cut}");
        }
        for cut in 0..rec.body.len() {
            assert!(parse_metadata(&rec.body[..cut]).is_err(), "body cut {cut}");
        }
    }

    #[test]
    fn huge_lengths_are_errors() {
        let mut buf = vec![op::CHUNK];
        buf.extend_from_slice(&u64::MAX.to_le_bytes());
        buf.extend_from_slice(&[0u8; 40]);
        assert_eq!(
            frame_at(&buf, 0).unwrap_err(),
            FrameError::TruncatedBody {
                opcode: op::CHUNK,
                len: u64::MAX,
                remaining: 40
            }
        );
        let mut body = Vec::new();
        body.put_u64(0);
        body.put_u64(0);
        body.put_u64(10);
        body.put_u32(0);
        body.put_str("zstd");
        body.put_u64(u64::MAX);
        assert!(parse_chunk(&body).is_err());
    }
}
