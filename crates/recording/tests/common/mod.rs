//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::{Arc, Mutex};

use egovox_recording::{
    Compression, RecordedMessage, RecordingReader, RecordingWriter, WriterOptions,
};

/// One message as written, for comparing with what is read back.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Sent {
    pub topic: String,
    pub message_type: String,
    pub log_time_ns: u64,
    pub publish_time_ns: u64,
    pub data: Vec<u8>,
}

impl Sent {
    pub fn matches(&self, m: &RecordedMessage) -> bool {
        *m.topic == *self.topic
            && *m.message_type == *self.message_type
            && m.log_time_ns == self.log_time_ns
            && m.publish_time_ns == self.publish_time_ns
            && m.data == self.data
    }
}

/// Deterministic pseudo-random bytes (xorshift), so payloads do not compress to nothing.
pub fn noise(seed: u64, len: usize) -> Vec<u8> {
    let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..len)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x as u8
        })
        .collect()
}

/// Writes `msgs` in the given order.
pub fn write_all(
    path: &Path,
    options: WriterOptions,
    msgs: &[Sent],
) -> egovox_recording::WriteSummary {
    let mut w = RecordingWriter::create(path, options).unwrap();
    for m in msgs {
        w.write(
            &m.topic,
            &m.message_type,
            m.log_time_ns,
            m.publish_time_ns,
            &m.data,
        )
        .unwrap();
    }
    w.finish().unwrap()
}

/// A mixed workload over four topics, in log-time order.
pub fn workload(n: u64) -> Vec<Sent> {
    let topics = [
        ("sensor/rgb/frame", "egovox.v1.CameraFrame", 20_000usize),
        ("sensor/slam-left/frame", "egovox.v1.CameraFrame", 9_000),
        ("sensor/points", "egovox.v1.PointObservations", 3_000),
        ("gt/obbs", "egovox.v1.Boxes", 200),
    ];
    let mut out = Vec::new();
    for i in 0..n {
        let (topic, ty, len) = topics[(i % 4) as usize];
        out.push(Sent {
            topic: topic.into(),
            message_type: ty.into(),
            log_time_ns: 1_000_000_000 + i * 10_000_000,
            publish_time_ns: 1_000_000_000 + i * 10_000_000 + 7,
            data: noise(i, len + (i as usize % 97)),
        });
    }
    out
}

/// Reads every message of `path`, panicking on errors.
pub fn read_all(path: &Path) -> Vec<RecordedMessage> {
    RecordingReader::open(path)
        .unwrap()
        .messages()
        .map(|m| m.unwrap())
        .collect()
}

/// Message counts per topic of a message list.
pub fn counts(msgs: &[RecordedMessage]) -> BTreeMap<String, u64> {
    let mut m = BTreeMap::new();
    for x in msgs {
        *m.entry(x.topic.to_string()).or_insert(0) += 1;
    }
    m
}

pub fn options(chunk: u64, compression: Compression) -> WriterOptions {
    WriterOptions::default()
        .with_chunk_size(chunk)
        .with_compression(compression)
}

/// A recorded tracing event: level and fields rendered with `{:?}`.
#[derive(Debug, Clone)]
pub struct Captured {
    pub level: tracing::Level,
    pub fields: BTreeMap<String, String>,
}

struct Capture(Arc<Mutex<Vec<Captured>>>);

struct Fields(BTreeMap<String, String>);

impl tracing::field::Visit for Fields {
    fn record_debug(&mut self, field: &tracing::field::Field, value: &dyn std::fmt::Debug) {
        self.0
            .insert(field.name().to_string(), format!("{value:?}"));
    }
}

impl tracing::Subscriber for Capture {
    fn enabled(&self, _: &tracing::Metadata<'_>) -> bool {
        true
    }
    fn new_span(&self, _: &tracing::span::Attributes<'_>) -> tracing::span::Id {
        tracing::span::Id::from_u64(1)
    }
    fn record(&self, _: &tracing::span::Id, _: &tracing::span::Record<'_>) {}
    fn record_follows_from(&self, _: &tracing::span::Id, _: &tracing::span::Id) {}
    fn event(&self, event: &tracing::Event<'_>) {
        let mut f = Fields(BTreeMap::new());
        event.record(&mut f);
        self.0.lock().unwrap().push(Captured {
            level: *event.metadata().level(),
            fields: f.0,
        });
    }
    fn enter(&self, _: &tracing::span::Id) {}
    fn exit(&self, _: &tracing::span::Id) {}
}

/// A subscriber that enables nothing, kept registered for the whole test binary.
struct Quiet;

impl tracing::Subscriber for Quiet {
    fn enabled(&self, _: &tracing::Metadata<'_>) -> bool {
        false
    }
    fn new_span(&self, _: &tracing::span::Attributes<'_>) -> tracing::span::Id {
        tracing::span::Id::from_u64(1)
    }
    fn record(&self, _: &tracing::span::Id, _: &tracing::span::Record<'_>) {}
    fn record_follows_from(&self, _: &tracing::span::Id, _: &tracing::span::Id) {}
    fn event(&self, _: &tracing::Event<'_>) {}
    fn enter(&self, _: &tracing::span::Id) {}
    fn exit(&self, _: &tracing::span::Id) {}
}

static QUIET: std::sync::OnceLock<tracing::Dispatch> = std::sync::OnceLock::new();

/// Runs `f` with a subscriber that records every event on this thread.
///
/// tracing-core caches callsite interest through the registered dispatchers, or, while exactly
/// one is registered, through the default of whichever thread registers the callsite first; a
/// parallel test thread without a subscriber would then disable the callsite for everyone. A
/// second, permanently registered dispatcher keeps interest per event instead.
pub fn capture_events<T>(f: impl FnOnce() -> T) -> (T, Vec<Captured>) {
    QUIET.get_or_init(|| tracing::Dispatch::new(Quiet));
    let events = Arc::new(Mutex::new(Vec::new()));
    let out = tracing::subscriber::with_default(Capture(events.clone()), f);
    let ev = events.lock().unwrap().clone();
    (out, ev)
}
