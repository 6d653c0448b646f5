//! Recorder node: subscribes to topic patterns and writes every sample into an MCAP recording.
//!
//! Inputs are queued FIFO whatever the pacing (a recorder that drops is useless) and written by a
//! dedicated thread, so file I/O never stalls zenoh or the async runtime. Log times come from the
//! publisher's attachment, so recording a replay reproduces the original timestamps. On shutdown
//! (SIGINT/SIGTERM or end of stream with `stop_on_eos`) every queued sample is written and the file
//! is finished with its summary and index. A write error (disk full) stops writing, finishes the
//! file as far as it got and is returned.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::mpsc;

use anyhow::Context;
use egovox_bus::{Input, NodeContext, Queue, RawSample};
use egovox_proto::topics;
use egovox_recording::{Compression, RecordingError, RecordingWriter, WriteSummary, WriterOptions};

/// Topic patterns recorded by default: the data, not the bookkeeping.
pub const DEFAULT_TOPICS: &[&str] = &[
    "sensor/**",
    "gt/**",
    "lifted",
    "pred/**",
    "scene/**",
    "eval/**",
];

/// Recorder options (one to one with `egovox record` flags).
#[derive(Debug, Clone)]
pub struct RecorderConfig {
    pub out: PathBuf,
    /// Key patterns below the namespace (zenoh wildcards).
    pub topics: Vec<String>,
    /// Finish and return when the replayer signals the end of its stream.
    pub stop_on_eos: bool,
    pub chunk_size: u64,
    pub compression: Compression,
    pub recording_id: String,
    /// Nodes whose relayed clocks pace this one (the ends of the chains, so their outputs are
    /// in the file before it closes); empty = the replayer's clock.
    pub upstreams: Vec<String>,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        Self {
            out: PathBuf::from("recording.mcap"),
            topics: DEFAULT_TOPICS.iter().map(|s| s.to_string()).collect(),
            stop_on_eos: false,
            chunk_size: 4 << 20,
            compression: Compression::Zstd,
            recording_id: String::new(),
            upstreams: Vec::new(),
        }
    }
}

/// What the recorder wrote.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RecordSummary {
    pub path: PathBuf,
    pub messages: u64,
    pub bytes: u64,
    pub per_topic: BTreeMap<String, u64>,
    /// Samples not recorded: no known message type (no schema to write), or a type the topic
    /// was not recorded with.
    pub skipped: u64,
}

enum ToWriter {
    Sample {
        topic: String,
        message_type: String,
        log_ns: u64,
        publish_ns: u64,
        payload: Vec<u8>,
    },
}

/// Runs the recorder until shutdown (or end of stream with `stop_on_eos`).
pub async fn run(ctx: NodeContext, cfg: RecorderConfig) -> anyhow::Result<RecordSummary> {
    let mut options = WriterOptions::default()
        .with_chunk_size(cfg.chunk_size)
        .with_compression(cfg.compression);
    if !cfg.recording_id.is_empty() {
        options = options.with_recording_id(cfg.recording_id.clone());
    }
    let writer = RecordingWriter::create(&cfg.out, options)
        .with_context(|| format!("cannot start recording {}", cfg.out.display()))?;

    let upstreams: Vec<&str> = cfg.upstreams.iter().map(String::as_str).collect();
    let mut inbox = ctx.inbox_following_all::<RawSample>(&upstreams).await?;
    for pattern in &cfg.topics {
        inbox.subscribe_raw(pattern, Queue::Fifo, |s| s).await?;
    }
    let (tx, rx) = mpsc::channel::<ToWriter>();
    let out = cfg.out.clone();
    let writer_ctx = ctx.clone();
    let writer_thread = std::thread::Builder::new()
        .name("recorder-write".into())
        .spawn(move || write_loop(writer, rx, out, writer_ctx))
        .context("cannot start the writer thread")?;
    ctx.announce().await?;
    tracing::info!(path = %cfg.out.display(), topics = ?cfg.topics, "recording");

    let own = [
        topics::stats_topic(ctx.name()),
        topics::progress_topic(ctx.name()),
    ];
    let mut skipped = 0u64;
    while let Some(input) = inbox.next().await {
        let sample = match input {
            Input::Message(m) => m.value,
            Input::EndOfStream(_) if cfg.stop_on_eos => break,
            Input::EndOfStream(_) => continue,
        };
        if own.contains(&sample.topic) {
            continue;
        }
        let Some(message_type) = sample
            .message_type
            .clone()
            .or_else(|| topics::message_type_for_topic(&sample.topic).map(str::to_string))
        else {
            skipped += 1;
            ctx.reject(
                &sample.topic,
                "no protobuf message type in the encoding and none known for the topic",
            );
            continue;
        };
        let now = egovox_bus::wall_clock_ns().max(0) as u64;
        // Replayed samples carry their log time; record it as publish time too, so recording a
        // replay is byte-for-byte deterministic.
        let (log_ns, publish_ns) = match sample.log_time_ns {
            Some(t) => (t, t),
            None => (now, now),
        };
        let msg = ToWriter::Sample {
            topic: sample.topic,
            message_type,
            log_ns,
            publish_ns,
            payload: sample.payload.to_bytes().into_owned(),
        };
        if tx.send(msg).is_err() {
            // The writer thread stopped on an error; its result says why.
            break;
        }
    }
    // On shutdown `next` returned every queued sample before `None`: nothing received is lost.
    inbox.close().await;
    drop(tx);
    let result = writer_thread
        .join()
        .map_err(|_| anyhow::anyhow!("recorder writer thread panicked"))?;
    ctx.close().await;
    let (summary, refused) = result?;
    Ok(RecordSummary {
        path: cfg.out,
        messages: summary.messages,
        bytes: summary.file_bytes,
        per_topic: summary.topics,
        skipped: skipped + refused,
    })
}

/// Writes samples until the channel closes; returns the summary and how many samples the file
/// refused (rejected through `ctx`, the recording goes on).
fn write_loop(
    mut writer: RecordingWriter,
    rx: mpsc::Receiver<ToWriter>,
    out: PathBuf,
    ctx: NodeContext,
) -> anyhow::Result<(WriteSummary, u64)> {
    let mut failure: Option<anyhow::Error> = None;
    let mut refused = 0u64;
    for msg in rx.iter() {
        let ToWriter::Sample {
            topic,
            message_type,
            log_ns,
            publish_ns,
            payload,
        } = msg;
        match writer.write(&topic, &message_type, log_ns, publish_ns, &payload) {
            Ok(()) => {}
            // One bad sample (a type outside egovox.v1, a topic changing type) is rejected; the
            // file is fine and recording goes on.
            Err(
                e @ (RecordingError::UnknownMessageType { .. }
                | RecordingError::ChannelMismatch { .. }),
            ) => {
                refused += 1;
                ctx.reject(&topic, &e.to_string());
            }
            Err(e) => {
                tracing::error!(path = %out.display(), topic, "recording stopped, samples from here on are lost: {e}");
                failure = Some(
                    anyhow::Error::new(e).context(format!("write to {} failed", out.display())),
                );
                break;
            }
        }
    }
    let finished = writer.finish();
    if let Some(e) = failure {
        if let Err(fe) = finished {
            tracing::error!(path = %out.display(), "cannot finish the damaged recording: {fe}");
        }
        return Err(e);
    }
    let summary = finished.with_context(|| format!("cannot finish recording {}", out.display()))?;
    Ok((summary, refused))
}
