//! MCAP recordings of egovox channels.
//!
//! Writes protobuf messages of package `egovox.v1` into chunked, zstd-compressed MCAP files that
//! embed the complete FileDescriptorSet (so Foxglove and the Python `mcap` reader decode every
//! channel), reads them back in log-time order with time-window, topic-glob and seek filters, and
//! recovers the complete chunks of truncated or damaged files, reporting where the data stops.
//! Inputs: topics, message types, timestamps and encoded payloads; outputs: `.mcap` files,
//! [`RecordedMessage`]s and [`InspectReport`]s. This crate is plain synchronous file I/O: it
//! never touches the bus, never starts an async runtime, and never reads the wall clock.

#![warn(missing_docs)]

mod codec;
mod error;
mod inspect;
mod messages;
mod pipeline;
mod reader;
pub mod testgen;
mod topic_filter;
mod wire;
mod writer;

pub use codec::Compression;
pub use error::RecordingError;
pub use inspect::{CompressionStats, InspectReport, inspect};
pub use messages::{Messages, ReadFilter, RecordedMessage};
pub use reader::{ChannelInfo, ChunkInfo, MetadataRecord, RecordingReader, RecoveryInfo};
pub use topic_filter::{TopicFilter, TopicGlob};
pub use writer::{
    LIBRARY, METADATA_NAME, PROTOBUF_ENCODING, RECORDING_ID_KEY, RecordingWriter, WriteSummary,
    WriterOptions,
};

#[cfg(test)]
mod tests {
    fn send_and_sync<T: Send + Sync>() {}
    fn send<T: Send>() {}

    #[test]
    fn handles_cross_threads() {
        // The recorder writes from its own thread; the replayer reads from a thread.
        send::<crate::RecordingWriter>();
        send_and_sync::<crate::RecordingReader>();
        send::<crate::Messages<'static>>();
        send_and_sync::<crate::RecordedMessage>();
    }
}
