//! A serialisable description of a recording, and its `mcap info`-style table.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::RecordingError;
use crate::reader::{ChannelInfo, MetadataRecord, RecordingReader, RecoveryInfo};

/// Chunks and bytes of one compression format.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CompressionStats {
    /// `zstd`, `lz4` or `none`.
    pub compression: String,
    /// Chunks compressed this way.
    pub chunks: u64,
    /// Stored bytes of those chunks' records.
    pub compressed_bytes: u64,
    /// Their bytes once decompressed.
    pub uncompressed_bytes: u64,
}

/// What a recording holds, for humans ([`to_table`](Self::to_table)) and tools (serde).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InspectReport {
    /// The file, as given.
    pub path: String,
    /// Size in bytes.
    pub file_size: u64,
    /// Header profile.
    pub profile: String,
    /// Header library (the writer).
    pub library: String,
    /// Whether the summary section was valid and used.
    pub indexed: bool,
    /// Recording id from the `egovox` metadata record.
    pub recording_id: Option<String>,
    /// Every metadata record, in file order.
    pub metadata: Vec<MetadataRecord>,
    /// Channels sorted by topic.
    pub channels: Vec<ChannelInfo>,
    /// Total messages.
    pub messages: u64,
    /// First log time, nanoseconds.
    pub start_ns: Option<u64>,
    /// Last log time, nanoseconds.
    pub end_ns: Option<u64>,
    /// `end - start` in seconds (0 without messages).
    pub duration_s: f64,
    /// Chunk records.
    pub chunks: u64,
    /// Chunks and bytes per compression format, sorted by name.
    pub compression: Vec<CompressionStats>,
    /// Messages stored outside chunks.
    pub unchunked_messages: u64,
    /// Present when the file is damaged and was read by linear recovery.
    pub recovered: Option<RecoveryInfo>,
}

/// Opens `path` and describes it; damaged files are described by what could be recovered.
pub fn inspect(path: impl AsRef<Path>) -> Result<InspectReport, RecordingError> {
    let reader = RecordingReader::open(path.as_ref())?;
    Ok(InspectReport::from_reader(&reader))
}

impl InspectReport {
    /// Describes an open recording.
    pub fn from_reader(reader: &RecordingReader) -> Self {
        let chunks = reader.chunks();
        let mut by_codec: BTreeMap<String, CompressionStats> = BTreeMap::new();
        for c in &chunks {
            let name = if c.compression.is_empty() {
                "none".to_string()
            } else {
                c.compression.clone()
            };
            let e = by_codec.entry(name.clone()).or_insert(CompressionStats {
                compression: name,
                chunks: 0,
                compressed_bytes: 0,
                uncompressed_bytes: 0,
            });
            e.chunks += 1;
            e.compressed_bytes += c.compressed_size;
            e.uncompressed_bytes += c.uncompressed_size;
        }
        let range = reader.time_range();
        Self {
            path: reader.path().display().to_string(),
            file_size: reader.file_len(),
            profile: reader.profile().to_string(),
            library: reader.library().to_string(),
            indexed: reader.is_indexed(),
            recording_id: reader.recording_id().map(str::to_string),
            metadata: reader.metadata_records().to_vec(),
            channels: reader.channels().to_vec(),
            messages: reader.message_count(),
            start_ns: range.map(|r| r.0),
            end_ns: range.map(|r| r.1),
            duration_s: range.map_or(0.0, |(a, b)| (b - a) as f64 * 1e-9),
            chunks: chunks.len() as u64,
            compression: by_codec.into_values().collect(),
            unchunked_messages: reader.unchunked_message_count(),
            recovered: reader.recovery().cloned(),
        }
    }

    /// Pretty JSON of the report.
    pub fn to_json(&self) -> Result<String, RecordingError> {
        serde_json::to_string_pretty(self).map_err(|source| RecordingError::Json {
            path: self.path.clone().into(),
            source,
        })
    }

    /// A human-readable summary in the style of `mcap info`.
    pub fn to_table(&self) -> String {
        let mut s = String::new();
        let mut line = |k: &str, v: String| {
            let _ = writeln!(s, "{:<13}{v}", format!("{k}:"));
        };
        line("path", self.path.clone());
        line(
            "size",
            format!("{} ({} bytes)", human_bytes(self.file_size), self.file_size),
        );
        line("library", self.library.clone());
        line("profile", self.profile.clone());
        if let Some(id) = &self.recording_id {
            line("recording", id.clone());
        }
        line("messages", self.messages.to_string());
        line("duration", format!("{:.3}s", self.duration_s));
        line("start", self.start_ns.map_or("-".into(), stamp));
        line("end", self.end_ns.map_or("-".into(), stamp));
        line(
            "indexed",
            if self.indexed {
                "yes".into()
            } else {
                "no (linear scan)".into()
            },
        );
        let _ = writeln!(s, "compression:");
        for c in &self.compression {
            let saved = if c.uncompressed_bytes > 0 {
                100.0 * (1.0 - c.compressed_bytes as f64 / c.uncompressed_bytes as f64)
            } else {
                0.0
            };
            let _ = writeln!(
                s,
                "\t{}: [{}/{} chunks] [{}/{} ({saved:.2}%)]",
                c.compression,
                c.chunks,
                self.chunks,
                human_bytes(c.uncompressed_bytes),
                human_bytes(c.compressed_bytes),
            );
        }
        if self.unchunked_messages > 0 {
            let _ = writeln!(s, "\tunchunked: {} msgs", self.unchunked_messages);
        }
        let _ = writeln!(s, "channels:");
        let topic_w = self
            .channels
            .iter()
            .map(|c| c.topic.len())
            .max()
            .unwrap_or(0);
        let count_w = self
            .channels
            .iter()
            .map(|c| c.message_count.to_string().len())
            .max()
            .unwrap_or(1);
        let id_w = self
            .channels
            .iter()
            .map(|c| c.id.to_string().len() + 2)
            .max()
            .unwrap_or(3);
        for c in &self.channels {
            let hz = match (c.first_log_time_ns, c.last_log_time_ns) {
                (Some(a), Some(b)) if b > a && c.message_count > 1 => {
                    format!(
                        "({:.2} Hz)",
                        (c.message_count - 1) as f64 / ((b - a) as f64 * 1e-9)
                    )
                }
                _ => String::new(),
            };
            let ty = if c.message_type.is_empty() {
                "<no schema>"
            } else {
                c.message_type.as_str()
            };
            let _ = writeln!(
                s,
                "\t{:<id_w$} {:<topic_w$}  {:>count_w$} msgs {:<12} : {ty} [{}]",
                format!("({})", c.id),
                c.topic,
                c.message_count,
                hz,
                c.message_encoding,
            );
        }
        if !self.metadata.is_empty() {
            let _ = writeln!(s, "metadata:");
            for m in &self.metadata {
                let kv: Vec<String> = m.entries.iter().map(|(k, v)| format!("{k}={v}")).collect();
                let _ = writeln!(s, "\t{}: {}", m.name, kv.join(", "));
            }
        }
        if let Some(r) = &self.recovered {
            let _ = writeln!(
                s,
                "recovered:   {} messages from the first {} of {} bytes: {}",
                r.messages_recovered, r.valid_up_to_offset, r.file_len, r.reason
            );
        }
        s
    }
}

/// `seconds.nanoseconds (ns)`.
fn stamp(ns: u64) -> String {
    format!("{}.{:09} ({ns} ns)", ns / 1_000_000_000, ns % 1_000_000_000)
}

fn human_bytes(b: u64) -> String {
    const UNITS: [&str; 5] = ["B", "KiB", "MiB", "GiB", "TiB"];
    let mut v = b as f64;
    let mut u = 0;
    while v >= 1024.0 && u + 1 < UNITS.len() {
        v /= 1024.0;
        u += 1;
    }
    if u == 0 {
        format!("{b} B")
    } else {
        format!("{v:.2} {}", UNITS[u])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn units_and_stamps() {
        assert_eq!(human_bytes(512), "512 B");
        assert_eq!(human_bytes(3 << 20), "3.00 MiB");
        assert_eq!(stamp(1_500_000_001), "1.500000001 (1500000001 ns)");
    }
}
