//! `egovox soak`: the whole pipeline on a looping recording for a set time, sampled every
//! `--interval` (process RSS and CPU, each node's processing latency, drops, rejections and the
//! replay's lateness), with a report at the end: DIR/soak.json and DIR/soak.png (RSS, CPU,
//! per-stage p99 latency and drops over time) beside the run's usual report files.
//!
//! The nodes run in this process (as in `egovox run`), so RSS and CPU are the pipeline's. Every
//! node's counters are read straight from its statistics; a message is *lost* when a node that
//! subscribes to a topic received fewer messages on it than were published there, or dropped
//! one from a latest-wins queue. In lockstep nothing may be lost; in realtime the queues drop
//! what a stage cannot keep up with (superseded clock ticks among them), and the report says
//! how much, per node and topic.

use egovox_metrics::stats::Growth;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use anyhow::{Context, bail};
use clap::Args;
use egovox_bus::{LatencyHistogram, NodeStats, Pace, TopicCounters};
use egovox_metrics::Report;
use egovox_replayer::ReplayStatus;
use serde::Serialize;

use crate::cli::PipelineArgs;
use crate::demo::GraphOptions;

/// Flags of `egovox soak`.
#[derive(Args, Debug, Clone)]
pub struct SoakArgs {
    /// How long to run: seconds, or a number with s, m or h (90s, 5m, 1h).
    #[arg(long, value_parser = parse_duration, default_value = "5m")]
    pub duration: f64,
    /// Seconds between samples.
    #[arg(long, default_value = "10s", value_parser = parse_duration)]
    pub interval: f64,
    /// How long the pipeline warms up (caches, the fuser's grid and the tracker's scene fill
    /// during the first pass): RSS growth is measured from the first sample after it.
    #[arg(long, default_value = "60s", value_parser = parse_duration)]
    pub warmup: f64,
    /// Topics the recorder records during the soak (the whole data stream would be gigabytes
    /// an hour); --no-record leaves the recorder out.
    #[arg(long, num_args = 1.., default_values = ["pred/obbs", "scene/obbs"])]
    pub record_topics: Vec<String>,
    #[command(flatten)]
    pub pipeline: PipelineArgs,
}

/// `90`, `90s`, `5m`, `1h`, `1.5h` -> seconds.
pub fn parse_duration(s: &str) -> Result<f64, String> {
    let s = s.trim();
    let (num, unit) = match s.char_indices().find(|(_, c)| c.is_ascii_alphabetic()) {
        Some((i, _)) => (&s[..i], &s[i..]),
        None => (s, "s"),
    };
    let scale = match unit {
        "ms" => 1e-3,
        "s" => 1.0,
        "m" | "min" => 60.0,
        "h" => 3600.0,
        _ => return Err(format!("unknown unit {unit:?} in {s:?} (use s, m or h)")),
    };
    let v: f64 = num
        .trim()
        .parse()
        .map_err(|_| format!("not a duration: {s:?} (e.g. 90s, 5m, 1h)"))?;
    if !v.is_finite() || v <= 0.0 {
        return Err(format!("a duration must be positive, got {s:?}"));
    }
    Ok(v * scale)
}

/// Resident set size and CPU time of this process, from /proc/self.
#[derive(Debug, Clone, Copy, Default)]
struct ProcUsage {
    rss_bytes: u64,
    cpu_s: f64,
    threads: u64,
}

fn proc_usage() -> ProcUsage {
    let mut u = ProcUsage::default();
    if let Ok(status) = std::fs::read_to_string("/proc/self/status") {
        for line in status.lines() {
            let mut f = line.split_whitespace();
            match f.next() {
                Some("VmRSS:") => {
                    u.rss_bytes = f.next().and_then(|v| v.parse::<u64>().ok()).unwrap_or(0) * 1024
                }
                Some("Threads:") => u.threads = f.next().and_then(|v| v.parse().ok()).unwrap_or(0),
                _ => {}
            }
        }
    }
    if let Ok(stat) = std::fs::read_to_string("/proc/self/stat") {
        // The command name (field 2) may hold spaces: count fields after its closing ')'.
        // utime and stime are fields 14 and 15, in clock ticks (USER_HZ, 100 on Linux).
        if let Some(rest) = stat.rsplit_once(')').map(|(_, r)| r) {
            let f: Vec<&str> = rest.split_whitespace().collect();
            let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
            u.cpu_s = (ticks(11) + ticks(12)) / 100.0;
        }
    }
    u
}

/// One node's counters and processing latency over one sampling window.
#[derive(Debug, Clone, Serialize)]
struct StageWindow {
    inputs: u64,
    p50_ms: f64,
    p99_ms: f64,
    max_ms: f64,
    received: u64,
    published: u64,
    /// Data messages dropped (latest-wins queues).
    dropped: u64,
    rejected: u64,
    decode_errors: u64,
    /// Replay clock ticks superseded in latest-wins queues (realtime): they carry no data.
    ticks_superseded: u64,
}

impl StageWindow {
    /// The latency percentiles of `h` with the data counters `data` and the clock ticks
    /// superseded.
    fn new(h: &LatencyHistogram, data: &TopicCounters, ticks_superseded: u64) -> Self {
        Self {
            inputs: h.count(),
            p50_ms: h.quantile(0.5),
            p99_ms: h.quantile(0.99),
            max_ms: h.max_ms(),
            received: data.received,
            published: data.published,
            dropped: data.dropped,
            rejected: data.rejected,
            decode_errors: data.decode_errors,
            ticks_superseded,
        }
    }
}

/// Sums of a node's counters over its data topics, and the clock ticks it dropped.
fn data_counters(topics: &BTreeMap<String, TopicCounters>) -> (TopicCounters, u64) {
    let mut data = TopicCounters::default();
    let mut ticks = 0;
    for (t, c) in topics {
        if is_clock(t) {
            ticks += c.dropped;
            continue;
        }
        data.received += c.received;
        data.published += c.published;
        data.dropped += c.dropped;
        data.rejected += c.rejected;
        data.decode_errors += c.decode_errors;
        data.bytes += c.bytes;
    }
    (data, ticks)
}

/// The replay clock and the clocks nodes relay (`replay/clock/{node}`).
fn is_clock(topic: &str) -> bool {
    topic == egovox_proto::topics::REPLAY_CLOCK
        || topic.starts_with(&format!("{}/", egovox_proto::topics::REPLAY_CLOCK))
}

/// One sample of the soak.
#[derive(Debug, Clone, Serialize)]
struct Sample {
    /// Seconds since the replay started.
    t_s: f64,
    /// Completed passes over the recording.
    loops: u64,
    /// Messages the replayer has published.
    replayed: u64,
    rss_mb: f64,
    /// Highest RSS of the window (read every 100 ms): the working set's high-water mark,
    /// steadier than one reading, which lands anywhere in a snippet's allocate-and-free cycle.
    rss_peak_mb: f64,
    /// Lowest RSS of the window (same polls): what the process holds between the snippets'
    /// transient buffers. A leak or a fragmenting allocator raises it; load that makes more
    /// snippets overlap raises the peak and not this.
    rss_floor_mb: f64,
    /// Heap bytes allocated and not freed at the sample (the process's own data; RSS minus
    /// this is what the allocator holds, code, stacks and mapped files).
    heap_live_mb: f64,
    /// Highest live heap of the window.
    heap_peak_mb: f64,
    /// Lowest live heap of the window: the data the process keeps.
    heap_floor_mb: f64,
    /// Allocation calls in the window, per second.
    allocs_per_s: f64,
    /// CPU time over wall time in the window (1.0 = one core busy).
    cpu_cores: f64,
    threads: u64,
    /// The machine's 1-minute load average (/proc/loadavg): what else competed for the cores.
    load1: f64,
    /// Replay lateness in the window (realtime pace), p99 ms.
    lateness_p99_ms: f64,
    stages: BTreeMap<String, StageWindow>,
}

/// Cumulative state of a node at the previous sample.
struct NodeMark {
    stats: Arc<NodeStats>,
    latency: LatencyHistogram,
    data: TopicCounters,
    ticks: u64,
}

struct Sampler {
    started: Instant,
    interval_s: f64,
    duration_s: f64,
    next_s: f64,
    usage: ProcUsage,
    usage_at: Instant,
    lateness: LatencyHistogram,
    nodes: Vec<NodeMark>,
    samples: Vec<Sample>,
    /// The replay's status at the last poll (the final sample, after the drain, uses it).
    last: ReplayStatus,
    /// Highest RSS since the last sample.
    peak_rss: u64,
    /// Highest live heap since the last sample.
    peak_heap: u64,
    /// Lowest RSS since the last sample.
    floor_rss: u64,
    /// Lowest live heap since the last sample.
    floor_heap: u64,
    /// Allocation calls at the last sample.
    allocations: u64,
}

impl Sampler {
    fn new(interval_s: f64, duration_s: f64) -> Self {
        Self {
            started: Instant::now(),
            interval_s,
            duration_s,
            next_s: 0.0,
            usage: proc_usage(),
            usage_at: Instant::now(),
            lateness: LatencyHistogram::default(),
            nodes: Vec::new(),
            samples: Vec::new(),
            last: ReplayStatus::default(),
            peak_rss: 0,
            peak_heap: 0,
            floor_rss: u64::MAX,
            floor_heap: u64::MAX,
            allocations: crate::heap::allocations(),
        }
    }

    /// The monitor's body: samples when due; true once the duration is over.
    fn poll(&mut self, status: &ReplayStatus, bus: &egovox_bus::Bus) -> bool {
        self.last = status.clone();
        if self.nodes.is_empty() {
            // Every node exists once the replay runs; take them on the first call.
            self.nodes = bus
                .local_nodes()
                .into_iter()
                .map(|stats| {
                    let (data, ticks) = data_counters(&stats.topics());
                    NodeMark {
                        latency: stats.latency_histogram(),
                        data,
                        ticks,
                        stats,
                    }
                })
                .collect();
            self.started = Instant::now();
            self.usage = proc_usage();
            self.usage_at = Instant::now();
            self.next_s = self.interval_s;
            return false;
        }
        let (rss, heap) = (proc_usage().rss_bytes, crate::heap::live_bytes());
        self.peak_rss = self.peak_rss.max(rss);
        self.peak_heap = self.peak_heap.max(heap);
        self.floor_rss = self.floor_rss.min(rss);
        self.floor_heap = self.floor_heap.min(heap);
        let t = self.started.elapsed().as_secs_f64();
        if t >= self.next_s {
            self.sample(status);
            self.next_s += self.interval_s;
            print_sample(self.samples.last().expect("just sampled"));
        }
        t >= self.duration_s
    }

    fn sample(&mut self, status: &ReplayStatus) {
        let usage = proc_usage();
        let wall = self.usage_at.elapsed().as_secs_f64().max(1e-9);
        let cpu_cores = (usage.cpu_s - self.usage.cpu_s).max(0.0) / wall;
        self.usage = usage;
        self.usage_at = Instant::now();
        let lateness = status.lateness.since(&self.lateness);
        self.lateness = status.lateness.clone();
        let mut stages = BTreeMap::new();
        for n in &mut self.nodes {
            let latency = n.stats.latency_histogram();
            let (data, ticks) = data_counters(&n.stats.topics());
            let w = latency.since(&n.latency);
            let prev = n.data;
            let in_window = TopicCounters {
                received: data.received.saturating_sub(prev.received),
                published: data.published.saturating_sub(prev.published),
                dropped: data.dropped.saturating_sub(prev.dropped),
                decode_errors: data.decode_errors.saturating_sub(prev.decode_errors),
                rejected: data.rejected.saturating_sub(prev.rejected),
                bytes: data.bytes.saturating_sub(prev.bytes),
            };
            stages.insert(
                n.stats.node().to_string(),
                StageWindow::new(&w, &in_window, ticks.saturating_sub(n.ticks)),
            );
            n.latency = latency;
            n.data = data;
            n.ticks = ticks;
        }
        let peak = self.peak_rss.max(usage.rss_bytes);
        self.peak_rss = 0;
        let heap = crate::heap::live_bytes();
        let heap_peak = self.peak_heap.max(heap);
        self.peak_heap = 0;
        let rss_floor = self.floor_rss.min(usage.rss_bytes);
        self.floor_rss = u64::MAX;
        let heap_floor = self.floor_heap.min(heap);
        self.floor_heap = u64::MAX;
        let allocations = crate::heap::allocations();
        let allocs_per_s = allocations.saturating_sub(self.allocations) as f64 / wall;
        self.allocations = allocations;
        self.samples.push(Sample {
            t_s: self.started.elapsed().as_secs_f64(),
            loops: status.loops,
            replayed: status.published,
            rss_mb: usage.rss_bytes as f64 / 1e6,
            rss_peak_mb: peak as f64 / 1e6,
            rss_floor_mb: rss_floor as f64 / 1e6,
            heap_live_mb: heap as f64 / 1e6,
            heap_peak_mb: heap_peak as f64 / 1e6,
            heap_floor_mb: heap_floor as f64 / 1e6,
            allocs_per_s,
            cpu_cores,
            threads: usage.threads,
            load1: std::fs::read_to_string("/proc/loadavg")
                .ok()
                .and_then(|l| l.split_whitespace().next()?.parse().ok())
                .unwrap_or(f64::NAN),
            lateness_p99_ms: lateness.quantile(0.99),
            stages,
        });
    }
}

fn print_sample(s: &Sample) {
    let mut stages: Vec<String> = s
        .stages
        .iter()
        .filter(|(_, w)| w.inputs > 0)
        .map(|(n, w)| format!("{n} {:.0}/{:.0}", w.p50_ms, w.p99_ms))
        .collect();
    if stages.is_empty() {
        stages.push("-".into());
    }
    let dropped: u64 = s.stages.values().map(|w| w.dropped).sum();
    let ticks: u64 = s.stages.values().map(|w| w.ticks_superseded).sum();
    let rejected: u64 = s
        .stages
        .values()
        .map(|w| w.rejected + w.decode_errors)
        .sum();
    eprintln!(
        "[{:>7.1}s] pass {} | {} replayed | rss {:.0} MB, heap {:.0} MB, cpu {:.2} cores | ms p50/p99: {} | dropped {dropped}, rejected {rejected}, ticks superseded {ticks}",
        s.t_s,
        s.loops + 1,
        s.replayed,
        s.rss_mb,
        s.heap_live_mb,
        s.cpu_cores,
        stages.join(", ")
    );
}

/// Messages published on a topic that a subscribing node did not get, per topic and node.
fn losses(nodes: &[Arc<NodeStats>]) -> BTreeMap<String, BTreeMap<String, u64>> {
    let per_node: Vec<(String, BTreeMap<String, TopicCounters>)> = nodes
        .iter()
        .map(|n| (n.node().to_string(), n.topics()))
        .collect();
    let mut published: BTreeMap<&str, u64> = BTreeMap::new();
    for (_, topics) in &per_node {
        for (t, c) in topics {
            *published.entry(t.as_str()).or_default() += c.published;
        }
    }
    let mut lost: BTreeMap<String, BTreeMap<String, u64>> = BTreeMap::new();
    for (node, topics) in &per_node {
        for (t, c) in topics {
            // Nodes receive only what others publish; a topic nobody in this process
            // publishes (none here) has nothing to compare with.
            let p = published.get(t.as_str()).copied().unwrap_or(0);
            if c.received == 0 && c.dropped == 0 || p == 0 {
                continue;
            }
            let n = p.saturating_sub(c.received) + c.dropped;
            if n > 0 {
                lost.entry(t.clone()).or_default().insert(node.clone(), n);
            }
        }
    }
    lost
}

/// `egovox soak`.
pub async fn run(args: SoakArgs) -> anyhow::Result<()> {
    if args.interval > args.duration {
        bail!(
            "--interval ({} s) is longer than --duration ({} s)",
            args.interval,
            args.duration
        );
    }
    let mut pipeline = args.pipeline.clone();
    let out = pipeline
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out/soak"));
    pipeline.out = Some(out.clone());
    if pipeline.recording.is_none() {
        pipeline.recording = Some(crate::demo::default_recording());
    }
    if pipeline.foxglove {
        bail!("--foxglove converts a recorded run; the soak records only --record-topics");
    }
    let (pace, rate) = (pipeline.pace, pipeline.rate);
    let recording = pipeline.recording.clone().unwrap_or_default();
    eprintln!(
        "egovox soak: {:.0} s, pace {pace:?}, rate {rate}, a sample every {:.0} s, RSS baseline after {:.0} s",
        args.duration, args.interval, args.warmup
    );
    let sampler = Arc::new(Mutex::new(Sampler::new(args.interval, args.duration)));
    let monitor = {
        let sampler = sampler.clone();
        Box::new(move |status: &ReplayStatus, bus: &egovox_bus::Bus| {
            sampler
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .poll(status, bus)
        })
    };
    let opts = GraphOptions {
        demo: false,
        quiet: true,
        looping: true,
        record_topics: Some(args.record_topics.clone()),
        default_out: Some(out.clone()),
        monitor: Some(monitor),
        end_s: None,
    };
    let started = Instant::now();
    let report = crate::demo::run_graph(pipeline, opts).await?;
    let wall_s = started.elapsed().as_secs_f64();

    let mut s = sampler.lock().unwrap_or_else(|p| p.into_inner());
    // The last sample after the drain: the counters are final.
    let end_status = s.last.clone();
    s.sample(&end_status);
    let nodes: Vec<Arc<NodeStats>> = s.nodes.iter().map(|n| n.stats.clone()).collect();
    let samples = std::mem::take(&mut s.samples);
    drop(s);
    let summary = summarize(&args, samples, &nodes, wall_s, report, &recording);

    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let json_path = out.join("soak.json");
    std::fs::write(&json_path, serde_json::to_string_pretty(&summary)?)
        .with_context(|| format!("cannot write {}", json_path.display()))?;
    let png_path = out.join("soak.png");
    plot(&summary.samples, &png_path)?;
    print_summary(&summary);
    println!("  report: {}, {}", json_path.display(), png_path.display());
    if pace == Pace::Lockstep && (summary.lost.total != 0 || summary.clock_ticks_lost.total != 0) {
        bail!(
            "messages were lost in lockstep: {} (clock ticks: {})",
            summary.lost.describe(),
            summary.clock_ticks_lost.describe()
        );
    }
    Ok(())
}

/// `soak.json`: settings, RSS and heap growth, per-stage latency over the whole run, drops,
/// losses, the evaluation of the run and every sample.
#[derive(Debug, Serialize)]
struct SoakReport {
    duration_s: f64,
    interval_s: f64,
    warmup_s: f64,
    pace: String,
    rate: f64,
    recording: String,
    wall_s: f64,
    /// Passes over the recording begun.
    passes: u64,
    /// Messages the replayer published.
    replayed: u64,
    rss: Memory,
    heap: Memory,
    cpu_cores_mean: f64,
    load1_mean: f64,
    stages: BTreeMap<String, StageReport>,
    lost: Losses,
    clock_ticks_lost: Losses,
    evaluation: Report,
    samples: Vec<Sample>,
}

/// Growth of one memory measure after the warm-up.
#[derive(Debug, Serialize)]
struct Memory {
    /// The window peak's growth; `null` when too few samples came after the warm-up.
    growth: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    floor: Option<Growth>,
    #[serde(skip_serializing_if = "Option::is_none")]
    peak: Option<Growth>,
    max_mb: f64,
    /// First and last sample time of the first third.
    #[serde(skip_serializing_if = "Option::is_none")]
    baseline_t_s: Option<[f64; 2]>,
    /// First and last sample time of the last third.
    #[serde(skip_serializing_if = "Option::is_none")]
    end_t_s: Option<[f64; 2]>,
    /// How growth was measured, or why it was not.
    #[serde(skip_serializing_if = "Option::is_none")]
    method: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    note: Option<String>,
}

/// One node over the whole run: the counts of a window, the mean latency and each topic's
/// counters.
#[derive(Debug, Serialize)]
struct StageReport {
    #[serde(flatten)]
    counts: StageWindow,
    mean_ms: f64,
    topics: BTreeMap<String, TopicReport>,
}

/// One topic of one node.
#[derive(Debug, Serialize)]
struct TopicReport {
    received: u64,
    published: u64,
    dropped: u64,
    rejected: u64,
    decode_errors: u64,
    bytes: u64,
}

impl From<TopicCounters> for TopicReport {
    fn from(c: TopicCounters) -> Self {
        Self {
            received: c.received,
            published: c.published,
            dropped: c.dropped,
            rejected: c.rejected,
            decode_errors: c.decode_errors,
            bytes: c.bytes,
        }
    }
}

/// Messages lost, in all and per topic and node.
#[derive(Debug, Serialize)]
struct Losses {
    total: u64,
    by_topic: BTreeMap<String, BTreeMap<String, u64>>,
}

impl Losses {
    fn new(by_topic: BTreeMap<String, BTreeMap<String, u64>>) -> Self {
        let total = by_topic.values().flat_map(|m| m.values()).sum();
        Self { total, by_topic }
    }

    fn describe(&self) -> String {
        format!(
            "{} {}",
            self.total,
            serde_json::to_string(&self.by_topic).unwrap_or_default()
        )
    }
}

/// Growth of the window floors and peaks of a measure over `after` (the samples after the
/// warm-up).
fn memory(
    after: &[&Sample],
    floor: fn(&Sample) -> f64,
    peak: fn(&Sample) -> f64,
    max_mb: f64,
    of: &str,
) -> Memory {
    let t: Vec<f64> = after.iter().map(|s| s.t_s).collect();
    let series = |get: fn(&Sample) -> f64| -> Vec<f64> { after.iter().map(|s| get(s)).collect() };
    match (
        Growth::of(&t, &series(floor)),
        Growth::of(&t, &series(peak)),
    ) {
        (Some(floor), Some(peak)) => {
            let third = after.len() / 3;
            Memory {
                growth: Some(peak.growth),
                floor: Some(floor),
                peak: Some(peak),
                max_mb,
                baseline_t_s: Some([after[0].t_s, after[third - 1].t_s]),
                end_t_s: Some([after[after.len() - third].t_s, after[after.len() - 1].t_s]),
                method: Some(format!(
                    "{of}: median window peak (and floor) of the last third of the samples \
                     after the warm-up vs the first third, and the Theil-Sen slope over all \
                     of them; growth is the peak's"
                )),
                note: None,
            }
        }
        _ => Memory {
            growth: None,
            floor: None,
            peak: None,
            max_mb,
            baseline_t_s: None,
            end_t_s: None,
            method: None,
            note: Some("fewer than 6 samples after the warm-up: growth not measured".into()),
        },
    }
}

/// The soak's report from its samples, the nodes' statistics and the run's evaluation.
fn summarize(
    args: &SoakArgs,
    samples: Vec<Sample>,
    nodes: &[Arc<NodeStats>],
    wall_s: f64,
    evaluation: Report,
    recording: &Path,
) -> SoakReport {
    // Growth: the median over the last third of the samples after the warm-up against that over
    // the first third, of the window peaks (highest of the 100 ms polls) and of the window floors
    // (lowest). A leak raises both; single bursts and the snippets' allocate-and-free cycle move
    // neither median. The peak is the working set's high-water mark (what must fit in memory);
    // the floor is what the process holds between the snippets' transient buffers. Both follow
    // the machine's load too: a loaded machine keeps more snippets in flight at once. The sample
    // taken after the drain (nodes ended, memory freed) is left out.
    let running: &[Sample] = match samples.split_last() {
        Some((last, rest)) if last.t_s > args.duration => rest,
        _ => &samples,
    };
    let after: Vec<&Sample> = running.iter().filter(|s| s.t_s >= args.warmup).collect();
    let max_rss = samples.iter().map(|s| s.rss_peak_mb).fold(0.0, f64::max);
    let max_heap = samples.iter().map(|s| s.heap_peak_mb).fold(0.0, f64::max);
    let rss = memory(
        &after,
        |s| s.rss_floor_mb,
        |s| s.rss_peak_mb,
        max_rss,
        "resident set",
    );
    let heap = memory(
        &after,
        |s| s.heap_floor_mb,
        |s| s.heap_peak_mb,
        max_heap,
        "live heap bytes (allocated, not freed)",
    );
    let stages = nodes
        .iter()
        .map(|n| {
            let h = n.latency_histogram();
            let (data, ticks) = data_counters(&n.topics());
            let topics = n
                .topics()
                .into_iter()
                .map(|(t, c)| (t, TopicReport::from(c)))
                .collect();
            let stage = StageReport {
                counts: StageWindow::new(&h, &data, ticks),
                mean_ms: h.mean_ms(),
                topics,
            };
            (n.node().to_string(), stage)
        })
        .collect();
    let (clock, lost): (BTreeMap<_, _>, BTreeMap<_, _>) =
        losses(nodes).into_iter().partition(|(t, _)| is_clock(t));
    let mean = |get: fn(&Sample) -> f64| {
        samples.iter().map(get).sum::<f64>() / samples.len().max(1) as f64
    };
    SoakReport {
        duration_s: args.duration,
        interval_s: args.interval,
        warmup_s: args.warmup,
        pace: format!("{:?}", args.pipeline.pace).to_lowercase(),
        rate: args.pipeline.rate,
        recording: recording.display().to_string(),
        wall_s,
        passes: samples.last().map_or(0, |s| s.loops + 1),
        replayed: samples.last().map_or(0, |s| s.replayed),
        rss,
        heap,
        cpu_cores_mean: mean(|s| s.cpu_cores),
        load1_mean: mean(|s| s.load1),
        stages,
        lost: Losses::new(lost),
        clock_ticks_lost: Losses::new(clock),
        evaluation,
        samples,
    }
}

fn print_summary(s: &SoakReport) {
    println!(
        "egovox soak — {} pace, rate {}: {:.0} s wall, {} passes, {} messages replayed",
        s.pace, s.rate, s.wall_s, s.passes, s.replayed
    );
    let memory = |name: &str, m: &Memory| match (&m.floor, &m.peak) {
        (Some(floor), Some(peak)) => println!(
            "  {name}: window floor {:.0} -> {:.0} MB ({:+.2} %, {:+.2} MB/min), window peak {:.0} -> {:.0} MB ({:+.2} %, {:+.2} MB/min), first vs last third after the warm-up (from {:.0} s) and Theil-Sen slope; max {:.0} MB",
            floor.baseline_mb,
            floor.end_mb,
            100.0 * floor.growth,
            floor.slope_mb_per_min,
            peak.baseline_mb,
            peak.end_mb,
            100.0 * peak.growth,
            peak.slope_mb_per_min,
            m.baseline_t_s.map_or(f64::NAN, |t| t[0]),
            m.max_mb,
        ),
        _ => println!(
            "  {name}: max {:.0} MB (too few samples after the warm-up to measure growth)",
            m.max_mb
        ),
    };
    memory("RSS", &s.rss);
    memory("live heap", &s.heap);
    println!(
        "  CPU {:.2} cores on average, machine load average {:.1} (RSS minus live heap is what the allocator keeps, code and stacks)",
        s.cpu_cores_mean, s.load1_mean
    );
    println!(
        "  {:<10} {:>8} {:>9} {:>9} {:>9} {:>9} {:>8} {:>8} {:>8}",
        "stage", "inputs", "mean ms", "p50 ms", "p99 ms", "max ms", "dropped", "rejected", "ticks"
    );
    for (name, stage) in &s.stages {
        let st = &stage.counts;
        println!(
            "  {:<10} {:>8} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>8} {:>8} {:>8}",
            name,
            st.inputs,
            stage.mean_ms,
            st.p50_ms,
            st.p99_ms,
            st.max_ms,
            st.dropped,
            st.rejected + st.decode_errors,
            st.ticks_superseded
        );
    }
    println!("  lost: {}", s.lost.describe());
    println!(
        "  clock ticks superseded (realtime queues; no data): {}",
        s.clock_ticks_lost.total
    );
    let map = |d: &Option<egovox_metrics::DetectionSummary>| {
        d.as_ref().and_then(|d| d.map).unwrap_or(f64::NAN)
    };
    println!(
        "  detection mAP: snippet {:.3}, sequence {:.3}",
        map(&s.evaluation.detection.snippet),
        map(&s.evaluation.detection.sequence)
    );
}

/// soak.png: RSS, CPU, per-stage p99 latency and drops per window, over time.
fn plot(samples: &[Sample], path: &Path) -> anyhow::Result<()> {
    use egovox_metrics::plot::{Chart, Series, line_chart};
    let minutes = |s: &Sample| s.t_s / 60.0;
    let chart = |title: &str, y: &str| {
        let mut c = Chart::new(title, "minutes", y);
        c.height = 360;
        c
    };
    let one = |name: &str, f: &dyn Fn(&Sample) -> f64| Series {
        name: name.into(),
        points: samples.iter().map(|s| (minutes(s), f(s))).collect(),
    };
    let names: Vec<String> = samples
        .iter()
        .flat_map(|s| s.stages.iter())
        .filter(|(_, w)| w.inputs > 0)
        .map(|(n, _)| n.clone())
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    let per_stage = |f: &dyn Fn(&StageWindow) -> f64| -> Vec<Series> {
        names
            .iter()
            .map(|n| Series {
                name: n.clone(),
                points: samples
                    .iter()
                    .filter_map(|s| s.stages.get(n).map(|w| (minutes(s), f(w))))
                    .collect(),
            })
            .collect()
    };
    let mut rss_chart = chart("process RSS and live heap", "MB");
    let top = samples.iter().map(|s| s.rss_peak_mb).fold(0.0, f64::max);
    rss_chart.y_range = Some((0.0, (top * 1.1).max(1.0)));
    let mut cpu_chart = chart("CPU (egovox) and load (machine)", "cores");
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get()) as f64;
    let busiest = samples.iter().map(|s| s.cpu_cores).fold(0.0, f64::max);
    let load = samples.iter().map(|s| s.load1).fold(0.0, f64::max);
    cpu_chart.y_range = Some((0.0, cores.max(busiest).max(load)));
    let mut drop_chart = chart("dropped and rejected per window", "messages");
    let most = samples
        .iter()
        .map(|s| {
            s.stages
                .values()
                .map(|w| w.dropped + w.rejected + w.decode_errors)
                .sum::<u64>()
        })
        .max()
        .unwrap_or(0);
    drop_chart.y_range = Some((0.0, (most as f64 * 1.1).max(5.0)));
    let panels = [
        line_chart(
            &rss_chart,
            &[
                one("peak of the window", &|s| s.rss_peak_mb),
                one("floor of the window", &|s| s.rss_floor_mb),
                one("live heap, peak of the window", &|s| s.heap_peak_mb),
                one("live heap, floor of the window", &|s| s.heap_floor_mb),
            ],
        ),
        line_chart(
            &cpu_chart,
            &[
                one("egovox", &|s| s.cpu_cores),
                one("machine load average", &|s| s.load1),
            ],
        ),
        line_chart(
            &chart("processing latency per stage, p99 of each window", "ms"),
            &per_stage(&|w| w.p99_ms),
        ),
        line_chart(
            &drop_chart,
            &[
                one("dropped", &|s| {
                    s.stages.values().map(|w| w.dropped).sum::<u64>() as f64
                }),
                one("rejected", &|s| {
                    s.stages
                        .values()
                        .map(|w| w.rejected + w.decode_errors)
                        .sum::<u64>() as f64
                }),
            ],
        ),
    ];
    let width = panels.iter().map(|p| p.width()).max().unwrap_or(1);
    let height: u32 = panels.iter().map(|p| p.height()).sum();
    let mut img = image::RgbImage::from_pixel(width, height, image::Rgb([255, 255, 255]));
    let mut y = 0i64;
    for p in &panels {
        image::imageops::overlay(&mut img, p, 0, y);
        y += p.height() as i64;
    }
    egovox_metrics::plot::save(&img, path)
        .with_context(|| format!("cannot write {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations() {
        assert_eq!(parse_duration("90"), Ok(90.0));
        assert_eq!(parse_duration("90s"), Ok(90.0));
        assert_eq!(parse_duration("5m"), Ok(300.0));
        assert_eq!(parse_duration("1.5h"), Ok(5400.0));
        assert_eq!(parse_duration("250ms"), Ok(0.25));
        assert!(parse_duration("5 parsecs").is_err());
        assert!(parse_duration("-1m").is_err());
        assert!(parse_duration("m").is_err());
    }

    #[test]
    fn losses_compare_receivers_with_publishers() {
        let a = Arc::new(NodeStats::new("replayer"));
        let b = Arc::new(NodeStats::new("lifter"));
        let c = Arc::new(NodeStats::new("recorder"));
        for _ in 0..10 {
            a.count("sensor/rgb/image", egovox_bus::Event::Published, 1);
            c.count("sensor/rgb/image", egovox_bus::Event::Received, 1);
        }
        for _ in 0..8 {
            b.count("sensor/rgb/image", egovox_bus::Event::Received, 1);
        }
        // A drop from a latest-wins queue is a loss even when the message arrived.
        c.count("sensor/rgb/image", egovox_bus::Event::Dropped, 0);
        // Published with nobody counting it in this process: nothing to compare.
        a.count("progress/replayer", egovox_bus::Event::Published, 1);
        let lost = losses(&[a, b, c]);
        assert_eq!(lost.len(), 1);
        assert_eq!(lost["sensor/rgb/image"]["lifter"], 2);
        assert_eq!(lost["sensor/rgb/image"]["recorder"], 1);
    }
}
