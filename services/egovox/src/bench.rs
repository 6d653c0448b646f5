//! `egovox bench`: measures the foundation (replay timing, recording throughput, the zenoh bus)
//! and prints one markdown report with a table per suite.
//!
//! * **replay**: timing drift of a realtime replay at rate 1. A synthetic recording of
//!   `--replay-seconds` (testgen: 10 Hz rgb and two SLAM camera streams plus semi-dense points) is
//!   written to a temporary folder, then the replayer node publishes it into a recorder node on one
//!   in-process bus. Lateness (how long after its due time each message went out) comes from the
//!   replayer's own summary as p50/p99/max; the table adds the messages replayed and recorded and
//!   the wall time of the whole replay against the recording's duration (the drift of the end).
//! * **recorder**: [`RecordingWriter`] throughput. Realistic payloads are encoded up front into a
//!   pool larger than one chunk (so the compressor finds no repeats across messages): 240x240 RGB8
//!   `CameraFrame`s whose image is a gradient with per-pixel noise, and ~1 KiB
//!   `PointObservations`. A few hundred MB of them are written with zstd (the default) and without
//!   compression; the time runs from the first write to the end of `finish` (which syncs the
//!   file). Then the recorder node end to end: a synthetic recording replayed in lockstep, as fast
//!   as the recorder keeps up, timed from the replayer's start until the recorder has finished its
//!   file.
//! * **bus**: zenoh latency and throughput for 1 KiB and 1 MiB payloads (a) in one process, with
//!   publisher and subscribers on one session, (b) between two processes over TCP on 127.0.0.1,
//!   (c) between two processes with zenoh shared memory enabled on both sides and every payload
//!   allocated from a POSIX shared-memory provider. The second process is this executable run as
//!   `egovox bench --role echo --connect tcp/127.0.0.1:PORT` (hidden flags): it republishes every
//!   ping on a pong key and counts a burst. Latency is half the round trip of one ping at a time
//!   (p50/p99/max after a short warm-up); throughput is a burst with Block congestion control,
//!   counted at the subscriber and timed from the first put until the subscriber's count comes
//!   back. Every message gets a fresh buffer filled from a template (one copy, as a producer
//!   writing a frame would). Whether SHM payloads really travelled as SHM is checked on both ends
//!   and reported; an SHM failure is reported in its row instead of failing the run.
//!
//! Every number is measured by this run; MB means 10^6 bytes. `--quick` shortens everything for
//! smoke tests (its numbers are noisy). The child process is killed when the measurement ends,
//! whatever happens, and every wait is bounded.

use egovox_metrics::host;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::future::Future;
use std::io::Read as _;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, anyhow, bail};
use egovox_bus::{
    Bus, BusConfig, NodeContext, NodeStats, Pace, Qos, Queue, RawPublisher, ShutdownToken,
};
use egovox_proto::{Message, Named, topics, v1};
use egovox_recording::{Compression, RecordingWriter, WriterOptions, testgen};
use zenoh::Wait;
use zenoh::bytes::{Encoding, ZBytes};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::shm::{
    BlockOn, GarbageCollect, PosixShmProviderBackend, ShmProvider, ShmProviderBuilder,
};

/// Which measurements to run.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum Suite {
    All,
    Replay,
    Recorder,
    Bus,
}

/// Internal roles of a helper process.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// Republish pings as pongs and count bursts (the far end of the cross-process bus tests).
    Echo,
}

/// Flags of `egovox bench`.
#[derive(clap::Args, Debug, Clone)]
pub struct BenchArgs {
    /// Which suite to run.
    #[arg(long, value_enum, default_value = "all")]
    pub suite: Suite,
    /// Length in seconds of the recording replayed at 1x (default 60, or 5 with --quick).
    #[arg(long, value_name = "N")]
    pub replay_seconds: Option<f64>,
    /// Also write the report as markdown to FILE.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Short runs for smoke testing (fewer messages, noisier numbers).
    #[arg(long)]
    pub quick: bool,
    /// Run the whole pipeline in lockstep over simulated scenes of this split and write the
    /// EFM3D tables (docs/BENCHMARK.md); --out is then the working folder.
    #[arg(long, value_enum)]
    pub split: Option<crate::sim_cmd::SplitArg>,
    /// Scenes of the split to run (with --split).
    #[arg(long, default_value_t = 8)]
    pub count: u64,
    /// Seconds of each simulated scene (with --split).
    #[arg(long, default_value_t = 20.0)]
    pub seconds: f64,
    /// Existing scene folders (`scene_*`) to use instead of simulating (with --split).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Where the tables go (with --split).
    #[arg(long, default_value = "docs/BENCHMARK.md")]
    pub doc: PathBuf,
    #[command(flatten)]
    pub model: crate::cli::ModelArgs,
    /// Internal: run as a helper process of the cross-process measurements.
    #[arg(long, value_enum, hide = true)]
    pub role: Option<Role>,
    /// Internal: endpoint the helper connects to.
    #[arg(long, hide = true)]
    pub connect: Option<String>,
    /// Internal: enable zenoh shared memory in the helper.
    #[arg(long, hide = true)]
    pub shm: bool,
    /// Internal: namespace of the helper's keys.
    #[arg(long, hide = true, default_value = "egovox-bench")]
    pub namespace: String,
}

const KIB: usize = 1024;
const MIB: usize = 1024 * 1024;
const MB: f64 = 1e6;
/// Liveliness name of the echo peer.
const ECHO_NODE: &str = "bench-echo";
const PING: &str = "bench/ping";
const PONG: &str = "bench/pong";
const BURST: &str = "bench/burst";
const DONE: &str = "bench/done";
/// Size of the POSIX shared-memory pool the SHM measurements allocate payloads from.
const SHM_POOL_BYTES: usize = 64 * MIB;
/// A helper process exits on its own after this long, even if nobody closes its stdin.
const ECHO_MAX_LIFETIME: Duration = Duration::from_secs(900);
/// Longest wait for one pong or one burst report.
const REPLY_TIMEOUT: Duration = Duration::from_secs(10);

/// Sizes of one run.
#[derive(Debug, Clone)]
struct Plan {
    quick: bool,
    replay_s: f64,
    frame_bytes: u64,
    small_bytes: u64,
    e2e_s: f64,
    pings_small: usize,
    pings_large: usize,
    burst_small: usize,
    burst_large: usize,
}

impl Plan {
    fn new(args: &BenchArgs) -> anyhow::Result<Self> {
        let q = args.quick;
        let replay_s = args.replay_seconds.unwrap_or(if q { 5.0 } else { 60.0 });
        if !(replay_s.is_finite() && (1.0..=3600.0).contains(&replay_s)) {
            bail!("--replay-seconds must be between 1 and 3600, got {replay_s}");
        }
        Ok(Self {
            quick: q,
            replay_s,
            frame_bytes: if q { 24_000_000 } else { 256_000_000 },
            small_bytes: if q { 8_000_000 } else { 64_000_000 },
            e2e_s: if q { 3.0 } else { 30.0 },
            pings_small: if q { 100 } else { 1000 },
            pings_large: if q { 20 } else { 200 },
            burst_small: if q { 5_000 } else { 50_000 },
            burst_large: if q { 50 } else { 1000 },
        })
    }
}

/// One markdown table of the report.
struct Table {
    title: String,
    how: String,
    header: Vec<String>,
    rows: Vec<Vec<String>>,
}

impl Table {
    fn new(title: &str, how: &str, header: &[&str]) -> Self {
        Self {
            title: title.to_string(),
            how: how.to_string(),
            header: header.iter().map(|h| h.to_string()).collect(),
            rows: Vec::new(),
        }
    }

    /// A row of `lead` cells, dashes, and the error in the last (notes) column.
    fn push_error(&mut self, lead: &[&str], error: &str) {
        let mut row: Vec<String> = lead.iter().map(|c| c.to_string()).collect();
        while row.len() + 1 < self.header.len() {
            row.push("–".into());
        }
        row.push(error.to_string());
        self.rows.push(row);
    }

    fn render(&self, out: &mut String) {
        out.push_str(&format!("\n## {}\n\n{}\n\n", self.title, self.how));
        out.push_str(&format!(
            "| {} |\n",
            self.header
                .iter()
                .map(|h| cell(h))
                .collect::<Vec<_>>()
                .join(" | ")
        ));
        out.push_str(&format!("|{}\n", "---|".repeat(self.header.len())));
        for row in &self.rows {
            out.push_str(&format!(
                "| {} |\n",
                row.iter().map(|c| cell(c)).collect::<Vec<_>>().join(" | ")
            ));
        }
    }
}

/// A markdown-safe table cell.
fn cell(s: &str) -> String {
    s.replace('|', "\\|").replace(['\n', '\r'], " ")
}

/// Runs the benchmark (or, with the hidden `--role`, a helper process).
pub async fn run(args: BenchArgs) -> anyhow::Result<()> {
    if let Some(split) = args.split {
        if split != crate::sim_cmd::SplitArg::Val {
            anyhow::bail!("the pipeline benchmark runs on the val split (--split val)");
        }
        let out = args
            .out
            .clone()
            .unwrap_or_else(|| PathBuf::from("out/bench-val"));
        return crate::bench_val::run(crate::bench_val::ValBench {
            count: args.count,
            seconds: args.seconds,
            out,
            data: args.data.clone(),
            doc: args.doc.clone(),
            model: args.model.clone(),
            command_line: std::env::args()
                .map(|a| a.rsplit('/').next().unwrap_or(&a).to_string())
                .collect::<Vec<_>>()
                .join(" "),
        })
        .await;
    }
    if let Some(role) = args.role {
        return match role {
            Role::Echo => run_echo(&args).await,
        };
    }
    let plan = Plan::new(&args)?;
    let machine = Machine::probe();
    let started = Instant::now();
    let mut tables = Vec::new();
    let mut failures = Vec::new();
    if matches!(args.suite, Suite::All | Suite::Replay) {
        eprintln!("bench: replay at 1x of a {} s recording", plan.replay_s);
        tables.push(replay_suite(&plan, &mut failures).await);
    }
    if matches!(args.suite, Suite::All | Suite::Recorder) {
        eprintln!("bench: recorder throughput");
        tables.extend(recorder_suite(&plan, &mut failures).await);
    }
    if matches!(args.suite, Suite::All | Suite::Bus) {
        eprintln!("bench: bus latency and throughput");
        tables.push(bus_suite(&plan, &mut failures).await);
    }
    let report = render_report(&machine, &plan, &tables, started.elapsed());
    print!("{report}");
    if let Some(out) = &args.out {
        std::fs::write(out, &report)
            .with_context(|| format!("cannot write the report to {}", out.display()))?;
        eprintln!("bench: report written to {}", out.display());
    }
    if !failures.is_empty() {
        bail!(
            "{} measurement(s) failed: {}",
            failures.len(),
            failures.join("; ")
        );
    }
    Ok(())
}

/// Awaits `fut` for at most `limit`.
async fn bounded<T>(
    limit: Duration,
    what: &str,
    fut: impl Future<Output = anyhow::Result<T>>,
) -> anyhow::Result<T> {
    match tokio::time::timeout(limit, fut).await {
        Ok(r) => r,
        Err(_) => bail!("{what} did not finish within {:.0} s", limit.as_secs_f64()),
    }
}

/// A namespace no other bench run (or pipeline) uses.
fn unique_namespace(tag: &str) -> String {
    format!("egovox-bench-{}-{tag}", std::process::id())
}

// ---------------------------------------------------------------------------------------------
// Replay suite

async fn replay_suite(plan: &Plan, failures: &mut Vec<String>) -> Table {
    let mut table = Table::new(
        "Replay timing at 1x",
        "Synthetic recording (10 Hz rgb + slam-left + slam-right + points) replayed in realtime at rate 1 \
         into an in-process recorder on one bus. Replayer row: lateness = publish time minus due time per \
         message (the replayer's summary), wall = the replayer's run. Subscriber row: a probe subscriber \
         beside the recorder; lateness = arrival minus due time, due times counted from the first arrival. \
         End drift = wall time minus the recording's duration.",
        &[
            "measured at",
            "messages",
            "recording s",
            "wall s",
            "end drift ms",
            "lateness p50 ms",
            "p99 ms",
            "max ms",
            "notes",
        ],
    );
    let limit = Duration::from_secs_f64(plan.replay_s * 2.0 + 60.0);
    match bounded(limit, "the 1x replay", replay_at_1x(plan.replay_s)).await {
        Ok(rows) => table.rows.extend(rows),
        Err(e) => {
            failures.push(format!("replay: {e:#}"));
            table.push_error(&["replayer"], &format!("failed: {e:#}"));
        }
    }
    table
}

async fn replay_at_1x(seconds: f64) -> anyhow::Result<Vec<Vec<String>>> {
    let dir = tempdir()?;
    let recording = dir.path().join("replay.mcap");
    let spec = testgen::TestRecordingSpec {
        seconds,
        with_points: true,
        with_gt_boxes: false,
        ..Default::default()
    };
    let written = write_testgen(&recording, &spec).await?;
    let run = replay_into_recorder(
        &recording,
        &dir.path().join("recorded.mcap"),
        Pace::Realtime,
        1.0,
    )
    .await?;
    let r = &run.replay;
    let lost = r.published.saturating_sub(run.recorded);
    let recorded = if lost == 0 {
        format!("recorder wrote all {}", run.recorded)
    } else {
        format!("recorder wrote {}, {lost} lost", run.recorded)
    };
    let file = format!(
        "{seconds} s file: {} msgs, {:.0} MB",
        written.messages,
        written.payload_bytes as f64 / MB
    );
    let mut rows = vec![vec![
        "replayer (publish)".to_string(),
        r.published.to_string(),
        format!("{:.3}", r.recording_s),
        format!("{:.3}", r.wall_s),
        format!("{:+.1}", (r.wall_s - r.recording_s) * 1e3),
        format!("{:.3}", r.lateness_ms_p50),
        format!("{:.3}", r.lateness_ms_p99),
        format!("{:.3}", r.lateness_ms_max),
        format!("{file}; {recorded}"),
    ]];
    let a = &run.arrivals;
    if let (Some(first), Some(last)) = (a.first(), a.last()) {
        let mut late_ms: Vec<f64> = a
            .iter()
            .map(|(t, log)| {
                let wall = t.duration_since(first.0).as_secs_f64();
                let due = log.saturating_sub(first.1) as f64 / 1e9;
                (wall - due) * 1e3
            })
            .collect();
        let wall = last.0.duration_since(first.0).as_secs_f64();
        let span = last.1.saturating_sub(first.1) as f64 / 1e9;
        let [p50, p99, max] = egovox_metrics::stats::p50_p99_max(&mut late_ms);
        let min = late_ms.first().copied().unwrap_or(0.0);
        rows.push(vec![
            "subscriber (arrival)".to_string(),
            a.len().to_string(),
            format!("{span:.3}"),
            format!("{wall:.3}"),
            format!("{:+.1}", (wall - span) * 1e3),
            format!("{p50:.3}"),
            format!("{p99:.3}"),
            format!("{max:.3}"),
            match run.unreadable {
                0 => format!("first to last message; earliest {min:+.3} ms"),
                n => format!(
                    "first to last message; earliest {min:+.3} ms; {n} samples without metadata not timed"
                ),
            },
        ]);
    } else {
        bail!("the probe subscriber received nothing");
    }
    Ok(rows)
}

fn tempdir() -> anyhow::Result<tempfile::TempDir> {
    tempfile::Builder::new()
        .prefix("egovox-bench-")
        .tempdir()
        .context("cannot create a temporary folder")
}

async fn write_testgen(
    path: &Path,
    spec: &testgen::TestRecordingSpec,
) -> anyhow::Result<egovox_recording::WriteSummary> {
    let (p, s) = (path.to_path_buf(), spec.clone());
    tokio::task::spawn_blocking(move || testgen::write_test_recording(&p, &s))
        .await
        .context("the recording generator panicked")?
        .with_context(|| format!("cannot write the test recording {}", path.display()))
}

struct PipelineRun {
    replay: egovox_replayer::ReplaySummary,
    recorded: u64,
    /// From the replayer's start until the recorder finished its file.
    wall_s: f64,
    /// (arrival, log time) of every sensor message at a probe subscriber beside the recorder.
    arrivals: Vec<(Instant, u64)>,
    /// Samples at the probe without readable message metadata (no log time to time them by).
    unreadable: u64,
}

/// Replays `recording` into a recorder writing `out`, both on one fresh in-process bus.
async fn replay_into_recorder(
    recording: &Path,
    out: &Path,
    pace: Pace,
    rate: f64,
) -> anyhow::Result<PipelineRun> {
    let bus = Bus::open(&BusConfig {
        namespace: unique_namespace("pipeline"),
        ..Default::default()
    })
    .await?;
    let shutdown = ShutdownToken::new();
    // If this future is dropped (timeout) or fails, the nodes still stop.
    let _stop_nodes = shutdown.clone().drop_guard();
    let rctx = NodeContext::new(&bus, "recorder", pace, shutdown.clone()).await?;
    let rcfg = egovox_recorder::RecorderConfig {
        out: out.to_path_buf(),
        stop_on_eos: true,
        ..Default::default()
    };
    let recorder = tokio::spawn(egovox_recorder::run(rctx, rcfg));
    // A raw probe, not a node's inbox: it times arrivals without decoding the payloads, by
    // the log time in each sample's metadata; samples without one are counted.
    let arrivals: Arc<std::sync::Mutex<Vec<(Instant, u64)>>> = Arc::default();
    let unreadable = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let probe_key = bus.key("sensor/**");
    let (sink, bad) = (arrivals.clone(), unreadable.clone());
    let probe = bus
        .session()
        .declare_subscriber(probe_key.clone())
        .callback(move |sample| {
            let now = Instant::now();
            let meta = sample
                .attachment()
                .and_then(|a| egovox_bus::Meta::decode(&a.to_bytes()));
            match meta {
                Some(m) => sink
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .push((now, m.log_time_ns)),
                None => {
                    bad.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                }
            }
        })
        .await
        .map_err(|e| anyhow!("cannot subscribe to {probe_key}: {e}"))?;
    let cfg = egovox_replayer::ReplayerConfig {
        recording: recording.to_path_buf(),
        rate,
        pace,
        wait_for: vec!["recorder".into()],
        ..Default::default()
    };
    let pctx = NodeContext::new(&bus, "replayer", pace, shutdown.clone()).await?;
    let t0 = Instant::now();
    let replay = egovox_replayer::run(pctx, cfg)
        .await
        .context("replayer failed")?;
    let record = recorder
        .await
        .context("recorder task")?
        .context("recorder failed")?;
    let wall_s = t0.elapsed().as_secs_f64();
    drop(probe);
    let arrivals = std::mem::take(&mut *arrivals.lock().unwrap_or_else(|p| p.into_inner()));
    if let Err(e) = bus.session().close().await {
        tracing::debug!(error = %e, "session close");
    }
    Ok(PipelineRun {
        arrivals,
        unreadable: unreadable.load(std::sync::atomic::Ordering::Relaxed),
        replay,
        recorded: record.messages,
        wall_s,
    })
}

// ---------------------------------------------------------------------------------------------
// Recorder suite

async fn recorder_suite(plan: &Plan, failures: &mut Vec<String>) -> Vec<Table> {
    let mut writer = Table::new(
        "Recording writer throughput",
        "RecordingWriter::write of pre-encoded payloads (4 MiB chunks), time from the first write to the end \
         of finish (file synced); MB/s of message payload. Frames: 240x240 RGB8 CameraFrame, gradient plus \
         per-pixel noise; points: ~1 KiB PointObservations.",
        &[
            "payload",
            "compression",
            "messages",
            "payload MB",
            "file MB",
            "seconds",
            "MB/s",
            "msg/s",
            "notes",
        ],
    );
    let limit = Duration::from_secs(300);
    match bounded(
        limit,
        "the writer measurements",
        writer_cases(plan, &mut writer),
    )
    .await
    {
        Ok(()) => {}
        Err(e) => {
            failures.push(format!("recorder writer: {e:#}"));
            writer.push_error(&["all"], &format!("failed: {e:#}"));
        }
    }

    let mut e2e = Table::new(
        "Recorder node end to end (lockstep)",
        "Synthetic recording replayed in lockstep at rate 0 (as fast as the sink keeps up) into the recorder \
         node (zstd) on one in-process bus; from the replayer's start until the recorder finished its file.",
        &[
            "recording",
            "replayed / recorded",
            "payload MB",
            "wall s",
            "MB/s",
            "msg/s",
            "notes",
        ],
    );
    let label = format!("{} s", plan.e2e_s);
    match bounded(
        Duration::from_secs(300),
        "the recorder end-to-end run",
        recorder_e2e(plan.e2e_s),
    )
    .await
    {
        Ok(row) => e2e.rows.push(row),
        Err(e) => {
            failures.push(format!("recorder end to end: {e:#}"));
            e2e.push_error(&[label.as_str()], &format!("failed: {e:#}"));
        }
    }
    vec![writer, e2e]
}

async fn writer_cases(plan: &Plan, table: &mut Table) -> anyhow::Result<()> {
    let dir = tempdir()?;
    let pools = tokio::task::spawn_blocking(|| (camera_frame_pool(32), points_pool(4096)))
        .await
        .context("payload generator panicked")?;
    let frame_len = pools.0.first().map_or(0, Vec::len);
    let point_len = pools.1.iter().map(Vec::len).sum::<usize>() / pools.1.len().max(1);
    let cases = [
        (
            format!("frame {:.0} KB", frame_len as f64 / 1e3),
            topics::camera_frame_topic("rgb"),
            v1::CameraFrame::FULL_NAME,
            Arc::new(pools.0),
            plan.frame_bytes,
        ),
        (
            format!("points {point_len} B"),
            topics::POINTS.to_string(),
            v1::PointObservations::FULL_NAME,
            Arc::new(pools.1),
            plan.small_bytes,
        ),
    ];
    for (label, topic, message_type, pool, target) in cases {
        for compression in [Compression::Zstd, Compression::None] {
            let path = dir.path().join(format!("writer-{}.mcap", table.rows.len()));
            let (p, t, pl) = (path.clone(), topic.clone(), pool.clone());
            let result = tokio::task::spawn_blocking(move || {
                write_throughput(&p, &t, message_type, &pl, target, compression)
            })
            .await
            .context("writer task panicked")?;
            if let Err(e) = std::fs::remove_file(&path) {
                tracing::debug!(path = %path.display(), error = %e, "cannot remove the measurement file");
            }
            let w = result?;
            let name = match compression {
                Compression::None => "none",
                other => other.mcap_name(),
            };
            table.rows.push(vec![
                label.clone(),
                name.to_string(),
                w.messages.to_string(),
                format!("{:.0}", w.payload_bytes as f64 / MB),
                format!("{:.0}", w.file_bytes as f64 / MB),
                format!("{:.2}", w.secs),
                format!("{:.0}", w.payload_bytes as f64 / MB / w.secs),
                format!("{:.0}", w.messages as f64 / w.secs),
                format!(
                    "ratio {:.2}",
                    w.payload_bytes as f64 / w.file_bytes.max(1) as f64
                ),
            ]);
        }
    }
    Ok(())
}

struct WriteResult {
    messages: u64,
    payload_bytes: u64,
    file_bytes: u64,
    secs: f64,
}

fn write_throughput(
    path: &Path,
    topic: &str,
    message_type: &str,
    pool: &[Vec<u8>],
    target_bytes: u64,
    compression: Compression,
) -> anyhow::Result<WriteResult> {
    if pool.is_empty() {
        bail!("no payloads to write");
    }
    let mut writer =
        RecordingWriter::create(path, WriterOptions::default().with_compression(compression))
            .with_context(|| format!("cannot create {}", path.display()))?;
    let t0 = Instant::now();
    let mut bytes = 0u64;
    let mut n = 0u64;
    while bytes < target_bytes {
        let payload = &pool[n as usize % pool.len()];
        let t = 1_000_000_000 + n * 10_000_000;
        writer
            .write(topic, message_type, t, t, payload)
            .with_context(|| format!("cannot write to {}", path.display()))?;
        bytes += payload.len() as u64;
        n += 1;
    }
    let summary = writer
        .finish()
        .with_context(|| format!("cannot finish {}", path.display()))?;
    let secs = t0.elapsed().as_secs_f64();
    Ok(WriteResult {
        messages: summary.messages,
        payload_bytes: summary.payload_bytes,
        file_bytes: summary.file_bytes,
        secs,
    })
}

/// `count` encoded 240x240 RGB8 rgb-camera frames: the testgen gradient plus noise of +-8 per
/// byte (sensor noise makes real images compress far less than a clean gradient).
fn camera_frame_pool(count: usize) -> Vec<Vec<u8>> {
    let cal = &testgen::ADT_RGB_240;
    let (w, h) = (240u32, 240u32);
    let (params, valid_radius) = cal.scaled(f64::from(w) / f64::from(cal.width));
    let [qw, qx, qy, qz] = cal.q_device_camera;
    let [tx, ty, tz] = cal.t_device_camera;
    let calibration = v1::CameraCalibration {
        label: cal.label.to_string(),
        model: v1::CameraModel::Fisheye624 as i32,
        params: params.to_vec(),
        width: w,
        height: h,
        valid_radius,
        max_solid_angle: cal.max_solid_angle,
        t_device_camera: Some(v1::Pose {
            qw,
            qx,
            qy,
            qz,
            tx,
            ty,
            tz,
        }),
        serial: String::new(),
    };
    (0..count)
        .map(|k| {
            let mut data = testgen::image_pattern(0, k as u32, w, h, 3);
            let mut noise = ChaCha8Rng::seed_from_u64(k as u64 + 1);
            let mut bits = 0u64;
            for (i, px) in data.iter_mut().enumerate().skip(8) {
                if i % 8 == 0 {
                    bits = noise.random::<u64>();
                }
                let r = (bits >> ((i % 8) * 8)) as u8;
                *px = px.wrapping_add(r % 17).wrapping_sub(8);
            }
            let stamp_ns = 1_000_000_000 + k as i64 * 100_000_000;
            v1::CameraFrame {
                header: Some(v1::Header {
                    stamp_ns,
                    seq: k as u64,
                    recording_id: "bench".into(),
                }),
                stream: "rgb".into(),
                image: Some(v1::Image {
                    encoding: v1::ImageEncoding::Rgb8 as i32,
                    width: w,
                    height: h,
                    data,
                }),
                calibration: Some(calibration.clone()),
                t_world_device: Some(testgen::t_world_device(k as f64 * 0.1).to_proto()),
                gravity_world: Some(v1::Vec3 {
                    x: 0.0,
                    y: 0.0,
                    z: -9.81,
                }),
                exposure_ns: 8_000_000,
            }
            .encode_to_vec()
        })
        .collect()
}

/// `count` encoded PointObservations of at least 1 KiB each (points added until the size is reached).
fn points_pool(count: usize) -> Vec<Vec<u8>> {
    (0..count)
        .map(|k| {
            let mut noise = ChaCha8Rng::seed_from_u64(0x5EED_0000 + k as u64);
            let mut msg = v1::PointObservations {
                header: Some(v1::Header {
                    stamp_ns: 1_000_000_000 + k as i64 * 10_000_000,
                    seq: k as u64,
                    recording_id: "bench".into(),
                }),
                camera_center_world: Some(v1::Vec3 {
                    x: noise.random::<f64>() * 4.0 - 2.0,
                    y: noise.random::<f64>() * 4.0 - 2.0,
                    z: 1.6,
                }),
                stream: "slam-left".into(),
                ..Default::default()
            };
            while msg.encoded_len() < KIB {
                msg.uid.push(noise.random::<u64>() % 100_000);
                for _ in 0..3 {
                    msg.xyz_world
                        .push((noise.random::<f64>() * 8.0 - 4.0) as f32);
                }
                msg.inv_dist_std.push((noise.random::<f64>() * 0.05) as f32);
                msg.dist_std.push((noise.random::<f64>() * 0.02) as f32);
                msg.uv.push((noise.random::<f64>() * 640.0) as f32);
                msg.uv.push((noise.random::<f64>() * 480.0) as f32);
            }
            msg.encode_to_vec()
        })
        .collect()
}

async fn recorder_e2e(seconds: f64) -> anyhow::Result<Vec<String>> {
    let dir = tempdir()?;
    let recording = dir.path().join("e2e.mcap");
    let spec = testgen::TestRecordingSpec {
        seconds,
        with_points: true,
        with_gt_boxes: false,
        ..Default::default()
    };
    let written = write_testgen(&recording, &spec).await?;
    let run = replay_into_recorder(
        &recording,
        &dir.path().join("recorded.mcap"),
        Pace::Lockstep,
        0.0,
    )
    .await?;
    let lost = run.replay.published.saturating_sub(run.recorded);
    Ok(vec![
        format!("{seconds} s testgen, {} msgs", written.messages),
        format!("{} / {}", run.replay.published, run.recorded),
        format!("{:.0}", written.payload_bytes as f64 / MB),
        format!("{:.2}", run.wall_s),
        format!("{:.0}", written.payload_bytes as f64 / MB / run.wall_s),
        format!("{:.0}", run.recorded as f64 / run.wall_s),
        if lost == 0 {
            "nothing lost; smooth testgen images compress well".into()
        } else {
            format!("{lost} lost")
        },
    ])
}

// ---------------------------------------------------------------------------------------------
// Bus suite

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Transport {
    InProcess,
    Tcp,
    Shm,
}

impl Transport {
    fn label(self) -> &'static str {
        match self {
            Transport::InProcess => "in-process (one session)",
            Transport::Tcp => "2 processes, TCP 127.0.0.1",
            Transport::Shm => "2 processes, TCP + SHM",
        }
    }

    fn slug(self) -> &'static str {
        match self {
            Transport::InProcess => "inproc",
            Transport::Tcp => "tcp",
            Transport::Shm => "shm",
        }
    }
}

async fn bus_suite(plan: &Plan, failures: &mut Vec<String>) -> Table {
    let mut table = Table::new(
        "Bus latency and throughput",
        "Latency = round trip / 2 of one ping at a time through an echo subscriber that republishes it \
         (Block, express). Burst = back-to-back puts with Block congestion control, counted at the \
         subscriber, timed from the first put until the subscriber's count came back. Each message \
         is a fresh buffer (heap, or the SHM pool) filled from a template.",
        &[
            "transport",
            "payload",
            "latency p50 µs",
            "p99 µs",
            "max µs",
            "pings",
            "burst received / sent",
            "msg/s",
            "MB/s",
            "notes",
        ],
    );
    for transport in [Transport::InProcess, Transport::Tcp, Transport::Shm] {
        eprintln!("bench: bus over {}", transport.label());
        let fatal = transport != Transport::Shm;
        let limit = Duration::from_secs(if plan.quick { 60 } else { 180 });
        let res = bounded(
            limit,
            transport.label(),
            bus_transport(transport, plan, &mut table, failures, fatal),
        )
        .await;
        if let Err(e) = res {
            if fatal {
                failures.push(format!("bus {}: {e:#}", transport.label()));
            }
            let verdict = if fatal { "failed" } else { "SHM not measured" };
            table.push_error(&[transport.label(), "all"], &format!("{verdict}: {e:#}"));
        }
    }
    table
}

/// Runs both payload sizes over one transport, pushing a row per size.
async fn bus_transport(
    transport: Transport,
    plan: &Plan,
    table: &mut Table,
    failures: &mut Vec<String>,
    fatal: bool,
) -> anyhow::Result<()> {
    let namespace = unique_namespace(transport.slug());
    let source = match transport {
        Transport::Shm => PayloadSource::shm()?,
        _ => PayloadSource::Heap,
    };
    let (cfg, endpoint) = match transport {
        Transport::InProcess => (
            BusConfig {
                namespace: namespace.clone(),
                ..Default::default()
            },
            None,
        ),
        Transport::Tcp | Transport::Shm => {
            let endpoint = format!("tcp/127.0.0.1:{}", free_port()?);
            let cfg = BusConfig {
                namespace: namespace.clone(),
                listen: vec![endpoint.clone()],
                shared_memory: transport == Transport::Shm,
                ..Default::default()
            };
            (cfg, Some(endpoint))
        }
    };
    let bus = Bus::open(&cfg)
        .await
        .with_context(|| format!("cannot open the bus ({})", transport.label()))?;
    let mut driver = Driver::new(&bus).await?;
    let mut local_echo = None;
    let mut child = None;
    match &endpoint {
        None => local_echo = Some(start_echo(&bus).await?),
        Some(ep) => {
            child = Some(EchoProcess::spawn(
                ep,
                &namespace,
                transport == Transport::Shm,
            )?)
        }
    }
    let result = async {
        bus.wait_for_nodes(&[ECHO_NODE.to_string()], Duration::from_secs(30))
            .await
            .context("the echo peer did not come up")?;
        let cases = [
            ("1 KiB", KIB, plan.pings_small, 10, plan.burst_small),
            ("1 MiB", MIB, plan.pings_large, 3, plan.burst_large),
        ];
        for (name, size, pings, warmup, burst) in cases {
            match driver.measure(&source, size, pings, warmup, burst).await {
                Ok(m) => table.rows.push(m.row(transport, name)),
                Err(e) => {
                    if fatal {
                        failures.push(format!("bus {} {name}: {e:#}", transport.label()));
                    }
                    table.push_error(&[transport.label(), name], &format!("failed: {e:#}"));
                }
            }
        }
        anyhow::Ok(())
    }
    .await;
    if let Some(c) = child {
        c.stop().await;
        if transport == Transport::Shm {
            // The child is gone: remove SHM segments that no live process maps any more.
            zenoh::shm::cleanup_orphaned_shm_segments();
        }
    }
    drop(local_echo);
    drop(driver);
    if let Err(e) = bus.session().close().await {
        tracing::debug!(error = %e, "session close");
    }
    result
}

/// A port that was free a moment ago (bound on 127.0.0.1 and released).
fn free_port() -> anyhow::Result<u16> {
    let listener = std::net::TcpListener::bind("127.0.0.1:0")
        .context("cannot bind 127.0.0.1:0 to pick a free port")?;
    Ok(listener
        .local_addr()
        .context("cannot read the picked port")?
        .port())
}

/// Where payload buffers come from.
enum PayloadSource {
    Heap,
    Shm(ShmProvider<PosixShmProviderBackend>),
}

impl PayloadSource {
    fn shm() -> anyhow::Result<Self> {
        let provider = ShmProviderBuilder::default_backend(SHM_POOL_BYTES)
            .wait()
            .map_err(|e| {
                anyhow!(
                    "cannot create a {} MiB POSIX shared-memory pool: {e}",
                    SHM_POOL_BYTES / MIB
                )
            })?;
        Ok(PayloadSource::Shm(provider))
    }

    /// A fresh buffer holding `template` with `seq` in its first 8 bytes.
    async fn make(&self, template: &[u8], seq: u64) -> anyhow::Result<ZBytes> {
        let tag = seq.to_le_bytes();
        match self {
            PayloadSource::Heap => {
                let mut buf = template.to_vec();
                buf[..8].copy_from_slice(&tag);
                Ok(ZBytes::from(buf))
            }
            PayloadSource::Shm(provider) => {
                let mut buf = provider
                    .alloc(template.len())
                    .with_policy::<BlockOn<GarbageCollect>>()
                    .await
                    .map_err(|e| {
                        anyhow!("SHM allocation of {} bytes failed: {e}", template.len())
                    })?;
                buf.copy_from_slice(template);
                buf[..8].copy_from_slice(&tag);
                Ok(ZBytes::from(buf))
            }
        }
    }
}

/// A pong as the driver saw it.
struct Pong {
    seq: u64,
    len: usize,
    /// The pong arrived here as an SHM buffer.
    shm_here: bool,
    /// The echo saw the ping as an SHM buffer.
    shm_there: bool,
}

/// The echo's count of one burst.
#[derive(Debug, Clone, Copy)]
struct BurstCount {
    messages: u64,
    bytes: u64,
    shm: u64,
}

impl BurstCount {
    fn encode(&self) -> Vec<u8> {
        [self.messages, self.bytes, self.shm]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect()
    }

    fn decode(b: &[u8]) -> Option<Self> {
        if b.len() != 24 {
            return None;
        }
        let word = |i: usize| {
            let mut w = [0u8; 8];
            w.copy_from_slice(&b[i * 8..i * 8 + 8]);
            u64::from_le_bytes(w)
        };
        Some(Self {
            messages: word(0),
            bytes: word(1),
            shm: word(2),
        })
    }
}

/// The measuring end: publishes pings and bursts, receives pongs and burst counts.
struct Driver {
    ping: RawPublisher,
    burst: RawPublisher,
    pongs: tokio::sync::mpsc::UnboundedReceiver<Pong>,
    counts: tokio::sync::mpsc::UnboundedReceiver<BurstCount>,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
}

struct Measurement {
    latency_us: [f64; 3],
    pings: usize,
    pongs_shm: usize,
    pings_shm: usize,
    sent: usize,
    count: BurstCount,
    secs: f64,
    shm: bool,
}

impl Measurement {
    fn row(&self, transport: Transport, payload: &str) -> Vec<String> {
        let c = &self.count;
        let mut notes = Vec::new();
        if transport == Transport::InProcess {
            notes.push("subscriber gets the publisher's buffer (no copy)".to_string());
        }
        if self.shm {
            notes.push(format!(
                "as SHM: pings {}/{}, pongs {}/{}, burst {}/{}",
                self.pings_shm, self.pings, self.pongs_shm, self.pings, c.shm, c.messages
            ));
            if self.pings_shm < self.pings || c.shm < c.messages {
                notes.push("some payloads were copied, not shared".into());
            }
        }
        if (c.messages as usize) < self.sent {
            notes.push(format!("{} lost", self.sent - c.messages as usize));
        }
        vec![
            transport.label().to_string(),
            payload.to_string(),
            format!("{:.1}", self.latency_us[0]),
            format!("{:.1}", self.latency_us[1]),
            format!("{:.1}", self.latency_us[2]),
            self.pings.to_string(),
            format!("{} / {}", c.messages, self.sent),
            format!("{:.0}", c.messages as f64 / self.secs),
            format!("{:.1}", c.bytes as f64 / MB / self.secs),
            notes.join("; "),
        ]
    }
}

impl Driver {
    async fn new(bus: &Bus) -> anyhow::Result<Self> {
        let stats = Arc::new(NodeStats::new("bench"));
        let ping_qos = Qos {
            congestion: CongestionControl::Block,
            express: true,
            priority: Priority::Data,
            queue: Queue::Fifo,
        };
        let ping = bus
            .raw_publisher(
                PING,
                Encoding::APPLICATION_OCTET_STREAM,
                ping_qos,
                stats.clone(),
            )
            .await?;
        let burst = bus
            .raw_publisher(
                BURST,
                Encoding::APPLICATION_OCTET_STREAM,
                Qos::lockstep(),
                stats,
            )
            .await?;
        let session = bus.session();
        let (pong_tx, pongs) = tokio::sync::mpsc::unbounded_channel();
        let pong_key = bus.key(PONG);
        let pong_sub = session
            .declare_subscriber(pong_key.clone())
            .callback(move |sample| {
                let payload = sample.payload();
                let mut tag = [0u8; 8];
                let seq = match payload.reader().read_exact(&mut tag) {
                    Ok(()) => u64::from_le_bytes(tag),
                    Err(_) => u64::MAX,
                };
                let shm_there = sample
                    .attachment()
                    .is_some_and(|a| a.to_bytes().first() == Some(&1));
                let _ = pong_tx.send(Pong {
                    seq,
                    len: payload.len(),
                    shm_here: payload.as_shm().is_some(),
                    shm_there,
                });
            })
            .await
            .map_err(|e| anyhow!("cannot subscribe to {pong_key}: {e}"))?;
        let (count_tx, counts) = tokio::sync::mpsc::unbounded_channel();
        let done_key = bus.key(DONE);
        let done_sub = session
            .declare_subscriber(done_key.clone())
            .callback(move |sample| {
                if let Some(c) = BurstCount::decode(&sample.payload().to_bytes()) {
                    let _ = count_tx.send(c);
                }
            })
            .await
            .map_err(|e| anyhow!("cannot subscribe to {done_key}: {e}"))?;
        Ok(Self {
            ping,
            burst,
            pongs,
            counts,
            _subscribers: vec![pong_sub, done_sub],
        })
    }

    /// Waits for the pong of `seq`, skipping stale ones; `None` after `timeout`.
    async fn pong(&mut self, seq: u64, timeout: Duration) -> anyhow::Result<Option<Pong>> {
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            match tokio::time::timeout_at(deadline, self.pongs.recv()).await {
                Err(_) => return Ok(None),
                Ok(None) => bail!("the pong subscription closed"),
                Ok(Some(p)) if p.seq == seq => return Ok(Some(p)),
                Ok(Some(_)) => continue,
            }
        }
    }

    async fn measure(
        &mut self,
        source: &PayloadSource,
        size: usize,
        pings: usize,
        warmup: usize,
        burst: usize,
    ) -> anyhow::Result<Measurement> {
        let template: Vec<u8> = (0..size).map(|i| (i % 251) as u8).collect();
        let mut seq = 0u64;
        // Warm-up; the first ping is resent until routes are up on both sides.
        let mut answered = false;
        for _ in 0..20 {
            seq += 1;
            self.ping
                .put(source.make(&template, seq).await?, seq)
                .await?;
            if self.pong(seq, Duration::from_millis(500)).await?.is_some() {
                answered = true;
                break;
            }
        }
        if !answered {
            bail!("no pong for 20 pings of {size} bytes");
        }
        for _ in 1..warmup {
            seq += 1;
            self.ping
                .put(source.make(&template, seq).await?, seq)
                .await?;
            if self.pong(seq, REPLY_TIMEOUT).await?.is_none() {
                bail!("warm-up ping {seq} of {size} bytes got no pong within {REPLY_TIMEOUT:?}");
            }
        }

        let mut half_rtt_us = Vec::with_capacity(pings);
        let (mut pings_shm, mut pongs_shm) = (0, 0);
        for _ in 0..pings {
            seq += 1;
            let payload = source.make(&template, seq).await?;
            let t0 = Instant::now();
            self.ping.put(payload, seq).await?;
            let Some(p) = self.pong(seq, REPLY_TIMEOUT).await? else {
                bail!("ping {seq} of {size} bytes got no pong within {REPLY_TIMEOUT:?}");
            };
            half_rtt_us.push(t0.elapsed().as_secs_f64() * 1e6 / 2.0);
            if p.len != size {
                bail!("pong of {} bytes for a ping of {size}", p.len);
            }
            pings_shm += usize::from(p.shm_there);
            pongs_shm += usize::from(p.shm_here);
        }

        while self.counts.try_recv().is_ok() {}
        let t0 = Instant::now();
        for i in 0..burst {
            let payload = source.make(&template, i as u64).await?;
            self.burst.put(payload, i as u64).await?;
        }
        // An empty message marks the end; the echo answers with its count.
        self.burst.put(Vec::<u8>::new(), burst as u64).await?;
        let limit = REPLY_TIMEOUT + Duration::from_secs(30);
        let count = match tokio::time::timeout(limit, self.counts.recv()).await {
            Ok(Some(c)) => c,
            Ok(None) => bail!("the burst count subscription closed"),
            Err(_) => bail!("no burst count within {limit:?} after the last put"),
        };
        let secs = t0.elapsed().as_secs_f64();
        Ok(Measurement {
            latency_us: egovox_metrics::stats::p50_p99_max(&mut half_rtt_us),
            pings,
            pings_shm,
            pongs_shm,
            sent: burst,
            count,
            secs,
            shm: matches!(source, PayloadSource::Shm(_)),
        })
    }
}

/// The echo subscriptions: ping -> pong, and a counter of bursts.
struct Echo {
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    _token: zenoh::liveliness::LivelinessToken,
}

async fn start_echo(bus: &Bus) -> anyhow::Result<Echo> {
    let session = bus.session();
    let zerr = |what: String| move |e: zenoh::Error| anyhow!("{what}: {e}");
    let pong = session
        .declare_publisher(bus.key(PONG))
        .congestion_control(CongestionControl::Block)
        .express(true)
        .await
        .map_err(zerr(format!(
            "cannot declare a publisher on {}",
            bus.key(PONG)
        )))?;
    let done = session
        .declare_publisher(bus.key(DONE))
        .congestion_control(CongestionControl::Block)
        .await
        .map_err(zerr(format!(
            "cannot declare a publisher on {}",
            bus.key(DONE)
        )))?;
    let ping_sub = session
        .declare_subscriber(bus.key(PING))
        .callback(move |sample| {
            let flag = vec![u8::from(sample.payload().as_shm().is_some())];
            if let Err(e) = pong.put(sample.payload().clone()).attachment(flag).wait() {
                tracing::warn!(error = %e, "echo: cannot publish a pong");
            }
        })
        .await
        .map_err(zerr(format!("cannot subscribe to {}", bus.key(PING))))?;
    let (messages, bytes, shm) = (AtomicU64::new(0), AtomicU64::new(0), AtomicU64::new(0));
    let burst_sub = session
        .declare_subscriber(bus.key(BURST))
        .callback(move |sample| {
            let payload = sample.payload();
            if payload.is_empty() {
                let count = BurstCount {
                    messages: messages.swap(0, Ordering::Relaxed),
                    bytes: bytes.swap(0, Ordering::Relaxed),
                    shm: shm.swap(0, Ordering::Relaxed),
                };
                if let Err(e) = done.put(count.encode()).wait() {
                    tracing::warn!(error = %e, "echo: cannot publish the burst count");
                }
            } else {
                messages.fetch_add(1, Ordering::Relaxed);
                bytes.fetch_add(payload.len() as u64, Ordering::Relaxed);
                if payload.as_shm().is_some() {
                    shm.fetch_add(1, Ordering::Relaxed);
                }
            }
        })
        .await
        .map_err(zerr(format!("cannot subscribe to {}", bus.key(BURST))))?;
    // Declared last: whoever sees the token knows both subscriptions are in place.
    let token_key = bus.key(&topics::health_topic(ECHO_NODE));
    let token = session
        .liveliness()
        .declare_token(token_key.clone())
        .await
        .map_err(zerr(format!(
            "cannot declare the liveliness token {token_key}"
        )))?;
    Ok(Echo {
        _subscribers: vec![ping_sub, burst_sub],
        _token: token,
    })
}

/// The echo peer as a child process; killed on drop whatever happens.
struct EchoProcess {
    child: tokio::process::Child,
    stdin: Option<tokio::process::ChildStdin>,
}

impl EchoProcess {
    fn spawn(endpoint: &str, namespace: &str, shm: bool) -> anyhow::Result<Self> {
        let exe = std::env::current_exe().context("cannot find the path of this executable")?;
        let mut cmd = tokio::process::Command::new(&exe);
        cmd.args([
            "bench",
            "--role",
            "echo",
            "--connect",
            endpoint,
            "--namespace",
            namespace,
        ]);
        if shm {
            cmd.arg("--shm");
        }
        cmd.stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .kill_on_drop(true);
        let mut child = cmd
            .spawn()
            .with_context(|| format!("cannot start the echo peer {}", exe.display()))?;
        let stdin = child.stdin.take();
        Ok(Self { child, stdin })
    }

    /// Closes the child's stdin (it exits on EOF), then kills it if it is still there after 3 s.
    async fn stop(mut self) {
        drop(self.stdin.take());
        match tokio::time::timeout(Duration::from_secs(3), self.child.wait()).await {
            Ok(Ok(status)) if status.success() => {}
            Ok(Ok(status)) => tracing::warn!(%status, "echo peer exited with an error"),
            Ok(Err(e)) => tracing::warn!(error = %e, "cannot wait for the echo peer"),
            Err(_) => {
                tracing::warn!("echo peer did not exit, killing it");
                if let Err(e) = self.child.kill().await {
                    tracing::warn!(error = %e, "cannot kill the echo peer");
                }
            }
        }
    }
}

/// `egovox bench --role echo`: serve the echo until stdin closes (the parent is gone or done).
async fn run_echo(args: &BenchArgs) -> anyhow::Result<()> {
    let endpoint = args
        .connect
        .clone()
        .context("--role echo needs --connect ENDPOINT")?;
    let cfg = BusConfig {
        namespace: args.namespace.clone(),
        connect: vec![endpoint.clone()],
        shared_memory: args.shm,
        ..Default::default()
    };
    let bus = Bus::open(&cfg)
        .await
        .with_context(|| format!("echo: cannot connect to {endpoint}"))?;
    let echo = start_echo(&bus).await?;
    let (eof_tx, eof_rx) = tokio::sync::oneshot::channel::<()>();
    std::thread::Builder::new()
        .name("bench-stdin".into())
        .spawn(move || {
            let mut stdin = std::io::stdin();
            let mut buf = [0u8; 256];
            while matches!(stdin.read(&mut buf), Ok(n) if n > 0) {}
            let _ = eof_tx.send(());
        })
        .context("cannot start the stdin watcher")?;
    tokio::select! {
        _ = eof_rx => {}
        _ = tokio::time::sleep(ECHO_MAX_LIFETIME) => tracing::warn!("echo: exiting after {ECHO_MAX_LIFETIME:?}"),
    }
    drop(echo);
    if let Err(e) = bus.session().close().await {
        tracing::debug!(error = %e, "session close");
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Report

/// Where the numbers were measured.
struct Machine {
    cpus: usize,
    cpu_model: String,
    memory: String,
    load: String,
    date: String,
    commit: String,
}

impl Machine {
    fn probe() -> Self {
        let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
        let cpu_model = cpuinfo
            .lines()
            .find_map(|l| {
                l.strip_prefix("model name")
                    .and_then(|r| r.split_once(':'))
                    .map(|(_, v)| v.trim().to_string())
            })
            .unwrap_or_else(|| "unknown".into());
        let meminfo = std::fs::read_to_string("/proc/meminfo").unwrap_or_default();
        let memory = meminfo
            .lines()
            .find_map(|l| l.strip_prefix("MemTotal:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
            .map_or_else(
                || "unknown".into(),
                |kb| format!("{:.1} GiB", kb / (1024.0 * 1024.0)),
            );
        let load = host::load_average();
        Self {
            cpus: std::thread::available_parallelism().map_or(0, |n| n.get()),
            cpu_model,
            memory,
            load,
            date: host::utc_now(),
            commit: git_commit().unwrap_or_else(|| "unknown".into()),
        }
    }
}

/// Short commit of the source tree this binary was built from, `+dirty` with local changes.
fn git_commit() -> Option<String> {
    let dir = env!("CARGO_MANIFEST_DIR");
    let git = |args: &[&str]| {
        std::process::Command::new("git")
            .arg("-C")
            .arg(dir)
            .args(args)
            .stderr(Stdio::null())
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    let rev = git(&["rev-parse", "--short", "HEAD"]).filter(|r| !r.is_empty())?;
    let dirty =
        git(&["status", "--porcelain", "--untracked-files=no"]).is_some_and(|s| !s.is_empty());
    Some(if dirty { format!("{rev}+dirty") } else { rev })
}

fn render_report(machine: &Machine, plan: &Plan, tables: &[Table], elapsed: Duration) -> String {
    let mut out = String::from("# egovox bench\n\n");
    let build = if cfg!(debug_assertions) {
        "debug build (numbers not representative)"
    } else {
        "release build"
    };
    out.push_str(&format!(
        "- machine: {} CPUs, {}, {} RAM; load average {} at start, {} at the end\n",
        machine.cpus,
        machine.cpu_model,
        machine.memory,
        machine.load,
        host::load_average()
    ));
    out.push_str(&format!(
        "- date: {}, commit {}, egovox {}, {build}\n",
        machine.date,
        machine.commit,
        env!("CARGO_PKG_VERSION")
    ));
    let argv: Vec<String> = std::env::args().skip(1).collect();
    out.push_str(&format!(
        "- command: `egovox {}`{}, took {:.0} s\n",
        argv.join(" "),
        if plan.quick {
            " (quick: smoke-test sizes)"
        } else {
            ""
        },
        elapsed.as_secs_f64()
    ));
    for t in tables {
        t.render(&mut out);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn burst_count_roundtrip() {
        let c = BurstCount {
            messages: 3,
            bytes: 1 << 40,
            shm: 2,
        };
        let back = BurstCount::decode(&c.encode()).unwrap();
        assert_eq!((back.messages, back.bytes, back.shm), (3, 1 << 40, 2));
        assert!(BurstCount::decode(&[0u8; 23]).is_none());
    }

    #[test]
    fn payload_pools_have_the_promised_sizes() {
        let frames = camera_frame_pool(2);
        assert!(frames[0].len() > 240 * 240 * 3);
        assert_ne!(frames[0], frames[1]);
        let points = points_pool(3);
        assert!(
            points.iter().all(|p| p.len() >= KIB && p.len() < KIB + 64),
            "{:?}",
            points.iter().map(Vec::len).collect::<Vec<_>>()
        );
    }

    #[test]
    fn table_cells_are_escaped() {
        let mut t = Table::new("T", "how", &["a", "b", "c"]);
        t.push_error(&["x|y"], "bad\nthing");
        let mut s = String::new();
        t.render(&mut s);
        assert!(s.contains("| x\\|y | – | bad thing |"), "{s}");
    }
}
