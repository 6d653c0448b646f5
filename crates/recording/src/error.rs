//! The one error type of this crate.

use std::path::PathBuf;

/// Everything that can go wrong while writing, reading or inspecting a recording.
///
/// Messages name what failed and where (topic, byte offset), with the file path last.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// The output file could not be created.
    #[error("cannot create recording ({source}): {}", path.display())]
    Create {
        /// The file that could not be created.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// Writing to the output failed (disk full, I/O error); data after the last complete chunk is lost.
    #[error(
        "write failed at byte {offset} ({source}); the file keeps the complete chunks before that offset: {}",
        path.display()
    )]
    Write {
        /// Byte offset in the file where the failed write started.
        offset: u64,
        /// The file being written.
        path: PathBuf,
        /// The operating system's reason, e.g. `StorageFull` for ENOSPC.
        source: std::io::Error,
    },
    /// A write was attempted after an earlier write failed; only `finish` is still possible.
    #[error("the writer stopped after an earlier write error; call finish() to close the file: {}", path.display())]
    WriterFailed {
        /// The file being written.
        path: PathBuf,
    },
    /// Closing the file (summary, footer, sync) failed.
    #[error("cannot finish recording at byte {offset} ({source}): {}", path.display())]
    Finish {
        /// Byte offset where the summary section was being written.
        offset: u64,
        /// The file being written.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// The message type has no built-in schema and no channel was registered for the topic.
    #[error(
        "message type `{message_type}` on topic `{topic}` is not an egovox.v1 message; register the topic with add_channel first: {}",
        path.display()
    )]
    UnknownMessageType {
        /// Topic of the rejected message.
        topic: String,
        /// The message type that has no schema.
        message_type: String,
        /// The file being written.
        path: PathBuf,
    },
    /// A topic was used with a different message type (or schema) than when it was registered.
    #[error(
        "topic `{topic}` carries `{registered}` but was given `{requested}`: {}",
        path.display()
    )]
    ChannelMismatch {
        /// The topic.
        topic: String,
        /// The message type (schema name) the channel was registered with.
        registered: String,
        /// The message type of the rejected call.
        requested: String,
        /// The file being written.
        path: PathBuf,
    },
    /// More than 65535 channels or schemas.
    #[error("too many {what} (MCAP ids are 16-bit) registering topic `{topic}`: {}", path.display())]
    TooMany {
        /// `channels` or `schemas`.
        what: &'static str,
        /// The topic whose registration overflowed.
        topic: String,
        /// The file being written.
        path: PathBuf,
    },
    /// A message could not be encoded to protobuf.
    #[error("cannot encode `{message_type}` for topic `{topic}`: {detail}")]
    Encode {
        /// The topic.
        topic: String,
        /// The message type.
        message_type: String,
        /// What prost reported.
        detail: String,
    },
    /// Compressing a chunk failed.
    #[error("cannot compress chunk at byte {offset} with {codec} ({source}): {}", path.display())]
    Compress {
        /// The codec.
        codec: &'static str,
        /// Byte offset where the chunk would have started.
        offset: u64,
        /// The file being written.
        path: PathBuf,
        /// The codec's reason.
        source: std::io::Error,
    },
    /// The input file could not be opened or mapped.
    #[error("cannot open recording ({source}): {}", path.display())]
    Open {
        /// The file.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// The input file has zero bytes.
    #[error("recording is empty (0 bytes): {}", path.display())]
    Empty {
        /// The file.
        path: PathBuf,
    },
    /// The input file does not start with the MCAP magic bytes.
    #[error("not an MCAP file (the first 8 bytes are not the MCAP magic): {}", path.display())]
    NotMcap {
        /// The file.
        path: PathBuf,
    },
    /// Data inside an otherwise indexed file is damaged (bad chunk, bad checksum, bad record).
    #[error("corrupt recording at byte {offset}: {detail}: {}", path.display())]
    Corrupt {
        /// Byte offset of the damaged record.
        offset: u64,
        /// What was wrong.
        detail: String,
        /// The file.
        path: PathBuf,
    },
    /// A topic glob pattern is malformed.
    #[error("invalid topic pattern `{pattern}`: {reason}")]
    InvalidPattern {
        /// The pattern as given.
        pattern: String,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// A test recording spec is unusable (non-positive rate, negative duration, odd stream).
    #[error("invalid test recording spec: {reason}")]
    InvalidSpec {
        /// What is wrong.
        reason: String,
    },
    /// Serialising a report to JSON failed.
    #[error("cannot serialise inspect report ({source}): {}", path.display())]
    Json {
        /// The recording the report describes.
        path: PathBuf,
        /// serde_json's reason.
        source: serde_json::Error,
    },
}
