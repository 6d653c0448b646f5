//! Replayer node: reads an MCAP recording and publishes every message on `{ns}/{topic}` at its
//! log time x rate, forwarding the recorded bytes untouched with the log time as attachment.
//!
//! `realtime` pacing follows the recorded clock (what a live device does); `lockstep` publishes as
//! fast as the sink nodes keep up: after each message a clock tick goes out on `replay/clock`, and
//! the replayer waits until every sink's progress is within one window of the message in flight.
//! A queryable on `{ns}/control/replay` pauses, resumes, steps, seeks and changes the rate.
//! Reading runs on its own thread so file I/O never stalls the async runtime.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{Context, bail};
use egovox_bus::{NodeContext, Pace, RawPublisher};
use egovox_proto::{topics, v1};
use egovox_recording::{ReadFilter, RecordedMessage, RecordingReader, TopicFilter};
use tokio::time::Instant;
use zenoh::bytes::Encoding;

/// Replayer options (one to one with `egovox replay` flags).
#[derive(Debug, Clone)]
pub struct ReplayerConfig {
    pub recording: PathBuf,
    /// Playback rate multiplier; 0 publishes as fast as possible.
    pub rate: f64,
    /// Start over at the end; log times keep increasing across loops.
    pub looping: bool,
    /// Seconds after the recording's first message to start at.
    pub start_s: Option<f64>,
    /// Seconds after the recording's first message to stop at.
    pub end_s: Option<f64>,
    /// Topic globs (`*` one level, `**` any); empty = every topic.
    pub topics: Vec<String>,
    /// Start paused (resume through the control queryable).
    pub paused: bool,
    pub pace: Pace,
    /// Nodes whose liveliness is awaited before the first message; in lockstep also the sinks
    /// whose progress paces the replay.
    pub wait_for: Vec<String>,
    /// Lockstep window: how far (seconds of log time) the replay may run ahead of the slowest sink.
    pub window_s: f64,
    /// How long to wait for nodes to appear and for progress before giving up.
    pub timeout_s: f64,
}

impl Default for ReplayerConfig {
    fn default() -> Self {
        Self {
            recording: PathBuf::new(),
            rate: 1.0,
            looping: false,
            start_s: None,
            end_s: None,
            topics: Vec::new(),
            paused: false,
            pace: Pace::Realtime,
            wait_for: Vec::new(),
            window_s: 1.0,
            timeout_s: 30.0,
        }
    }
}

/// Live state shared with the control queryable and with whoever shows progress.
#[derive(Debug, Clone, Default)]
pub struct ReplayStatus {
    pub paused: bool,
    pub rate: f64,
    pub start_ns: u64,
    pub end_ns: u64,
    /// Log time (recording clock) of the next message.
    pub position_ns: u64,
    pub published: u64,
    /// Messages the window selects (one pass).
    pub total: u64,
    pub loops: u64,
    pub finished: bool,
    /// Realtime lateness of publications, milliseconds (p50, p99, max) so far.
    pub lateness_ms: [f64; 3],
    /// Every realtime lateness so far (a fixed-size histogram, however long the replay runs).
    pub lateness: egovox_bus::LatencyHistogram,
}

#[derive(Default)]
struct Control {
    status: ReplayStatus,
    steps: u64,
    seek_to: Option<u64>,
    /// End the replay as if the recording ended (end of stream; sinks finish what they have).
    stop: bool,
    /// Bumped on every command so the loop re-bases its clock.
    generation: u64,
}

/// Handle to observe a running replay.
#[derive(Clone, Default)]
pub struct ReplayHandle {
    control: Arc<Mutex<Control>>,
    wake: Arc<tokio::sync::Notify>,
}

impl ReplayHandle {
    /// Current status snapshot.
    pub fn status(&self) -> ReplayStatus {
        self.lock().status.clone()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Control> {
        self.control.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Ends the replay where it is, as at the end of the recording: the end of stream is
    /// published and, in lockstep, the sinks' last marks are awaited. Used to end a looping
    /// replay (the soak).
    pub fn stop(&self) {
        self.lock().stop = true;
        self.wake.notify_one();
    }

    /// Applies a control command and returns the resulting state (what the queryable answers).
    pub fn apply(&self, cmd: &v1::ReplayCommand) -> v1::ReplayState {
        let mut c = self.lock();
        let mut error = String::new();
        match v1::ReplayOp::try_from(cmd.op) {
            Ok(v1::ReplayOp::Status) => {}
            Ok(v1::ReplayOp::Pause) => c.status.paused = true,
            Ok(v1::ReplayOp::Resume) => c.status.paused = false,
            Ok(v1::ReplayOp::Step) => c.steps += u64::from(cmd.steps.max(1)),
            Ok(v1::ReplayOp::Seek) => {
                if cmd.seek_s.is_finite() && cmd.seek_s >= 0.0 {
                    // A seek past the end (even 1e12 s) goes to the end; the cast saturates.
                    let to = c.status.start_ns.saturating_add((cmd.seek_s * 1e9) as u64);
                    c.seek_to = Some(to.min(c.status.end_ns.max(c.status.start_ns)));
                } else {
                    error = format!("seek_s must be a finite number >= 0, got {}", cmd.seek_s);
                }
            }
            Ok(v1::ReplayOp::Rate) => {
                if cmd.rate.is_finite() && cmd.rate >= 0.0 {
                    c.status.rate = cmd.rate;
                } else {
                    error = format!("rate must be a finite number >= 0, got {}", cmd.rate);
                }
            }
            Err(_) => error = format!("unknown replay op {}", cmd.op),
        }
        c.generation += 1;
        let s = &c.status;
        let state = v1::ReplayState {
            paused: s.paused,
            rate: s.rate,
            start_ns: s.start_ns as i64,
            end_ns: s.end_ns as i64,
            position_ns: s.position_ns as i64,
            published: s.published,
            finished: s.finished,
            error,
        };
        drop(c);
        self.wake.notify_one();
        state
    }
}

/// What a finished replay did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ReplaySummary {
    pub published: u64,
    pub per_topic: BTreeMap<String, u64>,
    pub loops: u64,
    pub wall_s: f64,
    pub recording_s: f64,
    pub lateness_ms_p50: f64,
    pub lateness_ms_p99: f64,
    pub lateness_ms_max: f64,
}

enum FromReader {
    Msg(u64, RecordedMessage),
    End(u64),
    Failed(u64, String),
}

/// Runs the replayer until the recording ends (or forever with `looping`) or shutdown.
pub async fn run(ctx: NodeContext, cfg: ReplayerConfig) -> anyhow::Result<ReplaySummary> {
    run_with_handle(ctx, cfg, ReplayHandle::default()).await
}

/// Like [`run`], reporting live state through `handle`.
pub async fn run_with_handle(
    ctx: NodeContext,
    cfg: ReplayerConfig,
    handle: ReplayHandle,
) -> anyhow::Result<ReplaySummary> {
    let window = ReplayWindow::open(&cfg)?;
    let publishers = topic_publishers(&ctx, &window).await?;
    let clock = ctx
        .publisher::<v1::ReplayClock>(topics::REPLAY_CLOCK)
        .await?;
    let progress = SinkProgress::subscribe(&ctx).await?;
    let _control = {
        let h = handle.clone();
        ctx.bus()
            .serve(topics::CONTROL_REPLAY, move |cmd: v1::ReplayCommand| {
                h.apply(&cmd)
            })
            .await?
    };
    handle.lock().status = ReplayStatus {
        paused: cfg.paused,
        rate: cfg.rate,
        start_ns: window.first_ns,
        end_ns: window.last_ns,
        position_ns: window.start_ns,
        total: window.total,
        ..Default::default()
    };
    ctx.announce().await?;
    let timeout = Duration::from_secs_f64(cfg.timeout_s.max(0.1));
    tokio::select! {
        r = ctx.bus().wait_for_nodes(&cfg.wait_for, timeout) => r?,
        _ = ctx.shutdown_token().cancelled() => bail!("shut down before the sinks came up"),
    }
    tracing::info!(
        recording = %cfg.recording.display(),
        messages = window.total,
        pace = ?cfg.pace,
        rate = cfg.rate,
        "replay starting"
    );

    // Reader thread: streams messages in log-time order; seeks bump the epoch.
    let (win_start, win_end, last_ns) = (window.start_ns, window.end_ns, window.last_ns);
    let (tx, mut rx) = tokio::sync::mpsc::channel::<FromReader>(256);
    let (seek_tx, seek_rx) = std::sync::mpsc::channel::<(u64, u64)>();
    let reader_thread = std::thread::Builder::new()
        .name("replayer-read".into())
        .spawn(move || read_loop(window.reader, window.filter, tx, seek_rx))
        .context("cannot start the reader thread")?;

    let window_ns = ((cfg.window_s.max(0.0) * 1e9) as u64).max(1);
    let started = Instant::now();
    let mut epoch = 0u64;
    let mut loops = 0u64;
    let mut loop_offset_ns = 0u64;
    let span_ns = win_end.min(last_ns + 1) - win_start;
    let mut per_topic: BTreeMap<String, u64> = BTreeMap::new();
    let mut pacer = Pacer::default();
    let mut published = 0u64;
    let mut last_log_ns = 0u64;

    'outer: loop {
        let item = tokio::select! {
            item = rx.recv() => item,
            _ = ctx.shutdown_token().cancelled() => break 'outer,
        };
        let msg = match item {
            Some(FromReader::Msg(e, m)) if e == epoch => m,
            Some(FromReader::Msg(..)) => continue,
            Some(FromReader::End(e)) if e == epoch => {
                if cfg.looping {
                    loops += 1;
                    // Keep log times increasing: the next pass starts one frame period after.
                    loop_offset_ns += span_ns + 100_000_000;
                    epoch += 1;
                    pacer.base = None;
                    let _ = seek_tx.send((epoch, win_start));
                    handle.lock().status.loops = loops;
                    continue;
                }
                break 'outer;
            }
            Some(FromReader::End(_)) => continue,
            Some(FromReader::Failed(e, err)) if e == epoch => {
                tracing::error!(recording = %cfg.recording.display(), "replay stopped early: {err}");
                break 'outer;
            }
            Some(FromReader::Failed(..)) => continue,
            None => break 'outer,
        };

        match pacer.turn(&ctx, &handle, cfg.pace, msg.log_time_ns).await {
            Turn::Publish => {}
            Turn::Stop => break 'outer,
            Turn::Seek(t) => {
                epoch += 1;
                let _ = seek_tx.send((epoch, t.clamp(win_start, win_end)));
                handle.lock().status.position_ns = t;
                continue 'outer;
            }
        }

        let log_ns = msg.log_time_ns + loop_offset_ns;
        if cfg.pace == Pace::Lockstep && published > 0 {
            // A mark p means every message with log time <= p is processed; wait until that
            // covers everything older than the window (at most what was published).
            let need = log_ns.saturating_sub(window_ns).min(last_log_ns);
            tokio::select! {
                r = progress.wait_all(&cfg.wait_for, need as i64, timeout) => r?,
                _ = ctx.shutdown_token().cancelled() => break 'outer,
            }
        }
        let Some(publisher) = publishers.get(&*msg.topic) else {
            continue;
        };
        let position_ns = msg.log_time_ns;
        let topic = msg.topic.clone();
        publisher
            .put(pass_payload(&ctx, msg, loop_offset_ns), log_ns)
            .await?;
        published += 1;
        last_log_ns = log_ns;
        *per_topic.entry(topic.to_string()).or_default() += 1;
        clock
            .put(&clock_tick(log_ns, published, published, false), log_ns)
            .await?;
        let mut c = handle.lock();
        c.status.published = published;
        c.status.position_ns = position_ns;
        if published.is_multiple_of(16) {
            c.status.lateness_ms = percentiles(&pacer.lateness);
            c.status.lateness = pacer.lateness.clone();
        }
    }
    drop(rx);
    let _ = seek_tx.send((u64::MAX, 0));
    let _ = reader_thread.join();

    // End of stream: sinks finish what they have; in lockstep we wait for their last mark.
    let eos = clock_tick(last_log_ns, published + 1, published, true);
    clock.put(&eos, last_log_ns).await?;
    if !ctx.is_shutdown() && !cfg.wait_for.is_empty() {
        tokio::select! {
            r = progress.wait_eos(&cfg.wait_for, timeout) => {
                if let Err(e) = r { tracing::warn!("sinks did not confirm the end of stream: {e}"); }
            }
            _ = ctx.shutdown_token().cancelled() => {}
        }
    }
    let [p50, p99, max] = percentiles(&pacer.lateness);
    {
        let mut c = handle.lock();
        c.status.finished = true;
        c.status.lateness_ms = [p50, p99, max];
        c.status.lateness = pacer.lateness;
    }
    ctx.close().await;
    let summary = ReplaySummary {
        published,
        per_topic,
        loops,
        wall_s: started.elapsed().as_secs_f64(),
        recording_s: span_ns as f64 / 1e9,
        lateness_ms_p50: p50,
        lateness_ms_p99: p99,
        lateness_ms_max: max,
    };
    tracing::info!(published, wall_s = summary.wall_s, "replay finished");
    Ok(summary)
}

/// The part of the recording a replay covers.
struct ReplayWindow {
    reader: RecordingReader,
    filter: ReadFilter,
    /// Log times of the recording's first and last message.
    first_ns: u64,
    last_ns: u64,
    /// The replayed window `[start_ns, end_ns)`.
    start_ns: u64,
    end_ns: u64,
    /// Messages in the window (of the selected topics).
    total: u64,
}

impl ReplayWindow {
    /// Opens the recording (a damaged one replays what was recovered, with a warning) and
    /// selects the window and topics `cfg` asks for.
    fn open(cfg: &ReplayerConfig) -> anyhow::Result<Self> {
        if !(cfg.rate.is_finite() && cfg.rate >= 0.0) {
            bail!("--rate must be a finite number >= 0, got {}", cfg.rate);
        }
        let reader = RecordingReader::open(&cfg.recording)
            .with_context(|| format!("cannot open recording {}", cfg.recording.display()))?;
        if let Some(r) = reader.recovery() {
            tracing::warn!(
                offset = r.valid_up_to_offset,
                messages = r.messages_recovered,
                "recording is damaged, replaying what was recovered: {} ({})",
                r.reason,
                cfg.recording.display()
            );
        }
        let Some((first_ns, last_ns)) = reader.time_range() else {
            bail!("recording has no messages: {}", cfg.recording.display());
        };
        let start_ns = first_ns + cfg.start_s.map_or(0, |s| (s.max(0.0) * 1e9) as u64);
        let end_ns = cfg
            .end_s
            .map_or(last_ns + 1, |s| first_ns + (s.max(0.0) * 1e9) as u64);
        if end_ns <= start_ns {
            bail!("--end must be after --start");
        }
        let topics = if cfg.topics.is_empty() {
            TopicFilter::All
        } else {
            TopicFilter::globs(&cfg.topics).context("bad --topics pattern")?
        };
        let filter = ReadFilter {
            start_ns: Some(start_ns),
            end_ns: Some(end_ns),
            topics,
        };
        let total = count_in_window(&reader, &filter)?;
        Ok(Self {
            reader,
            filter,
            first_ns,
            last_ns,
            start_ns,
            end_ns,
            total,
        })
    }
}

/// One publisher per replayed topic, its encoding naming the protobuf type.
async fn topic_publishers(
    ctx: &NodeContext,
    window: &ReplayWindow,
) -> anyhow::Result<BTreeMap<String, RawPublisher>> {
    let mut publishers = BTreeMap::new();
    for ch in window.reader.channels() {
        if !window.filter.topics.matches(&ch.topic) || publishers.contains_key(&ch.topic) {
            continue;
        }
        let enc = Encoding::APPLICATION_PROTOBUF.with_schema(ch.message_type.to_string());
        publishers.insert(
            ch.topic.to_string(),
            ctx.raw_publisher(&ch.topic, enc).await?,
        );
    }
    Ok(publishers)
}

/// What to do with the message in hand once the controls allow.
enum Turn {
    Publish,
    /// Seek to this log time (the message in hand is dropped).
    Seek(u64),
    /// Stop or shut down.
    Stop,
}

/// The replay's pace: the realtime clock base (wall instant, log time), re-based on every
/// control command, and how late publications were.
struct Pacer {
    base: Option<(Instant, u64)>,
    seen_generation: u64,
    lateness: egovox_bus::LatencyHistogram,
}

impl Default for Pacer {
    fn default() -> Self {
        Self {
            base: None,
            seen_generation: u64::MAX,
            lateness: Default::default(),
        }
    }
}

impl Pacer {
    /// Waits until the message of `log_time_ns` may go out: paused replays wait for a resume
    /// or a step; realtime waits for the message's due time at the current rate. Commands that
    /// come meanwhile (seek, stop, rate) are applied.
    async fn turn(
        &mut self,
        ctx: &NodeContext,
        handle: &ReplayHandle,
        pace: Pace,
        log_time_ns: u64,
    ) -> Turn {
        loop {
            let (paused, steps, seek, generation, rate, stop) = {
                let mut c = handle.lock();
                let seek = c.seek_to.take();
                (
                    c.status.paused,
                    c.steps,
                    seek,
                    c.generation,
                    c.status.rate,
                    c.stop,
                )
            };
            if stop {
                return Turn::Stop;
            }
            if let Some(t) = seek {
                self.base = None;
                return Turn::Seek(t);
            }
            if generation != self.seen_generation {
                self.seen_generation = generation;
                self.base = None;
            }
            if !paused {
                if pace == Pace::Realtime && rate > 0.0 {
                    let (wall0, log0) = *self.base.get_or_insert((Instant::now(), log_time_ns));
                    let due = wall0
                        + Duration::from_secs_f64(
                            log_time_ns.saturating_sub(log0) as f64 / 1e9 / rate,
                        );
                    // tokio timers tick in whole milliseconds: sleep to just before the due
                    // time, then yield until it, so publications land within microseconds.
                    let coarse = due.checked_sub(Duration::from_micros(1500)).unwrap_or(due);
                    if coarse > Instant::now() {
                        tokio::select! {
                            _ = tokio::time::sleep_until(coarse) => {}
                            _ = handle.wake.notified() => continue,
                            _ = ctx.shutdown_token().cancelled() => return Turn::Stop,
                        }
                    }
                    while Instant::now() < due {
                        tokio::task::yield_now().await;
                    }
                    self.lateness
                        .record(Instant::now().saturating_duration_since(due).as_secs_f64() * 1e3);
                }
                return Turn::Publish;
            }
            if steps > 0 {
                handle.lock().steps -= 1;
                self.base = None;
                return Turn::Publish;
            }
            tokio::select! {
                _ = handle.wake.notified() => {}
                _ = ctx.shutdown_token().cancelled() => return Turn::Stop,
            }
        }
    }
}

/// The payload of `msg` on a later pass of a loop: its capture times moved by the loop offset
/// with its log time (a message without capture times, or one that does not decode, goes out
/// as recorded, with a rate-limited warning).
fn pass_payload(ctx: &NodeContext, msg: RecordedMessage, loop_offset_ns: u64) -> Vec<u8> {
    if loop_offset_ns == 0 {
        return msg.data;
    }
    match egovox_proto::retime::shift_times(&msg.message_type, &msg.data, loop_offset_ns as i64) {
        Ok(Some(shifted)) => shifted,
        Ok(None) => msg.data,
        Err(e) => {
            if let Some(suppressed) = ctx.stats().should_warn(&msg.topic) {
                tracing::warn!(topic = %msg.topic, suppressed, "looping: cannot shift the times of a {} message ({e}); replayed as recorded", msg.message_type);
            }
            msg.data
        }
    }
}

/// The `seq`-th clock tick: after the message of `log_ns`, `messages` published so far; or the
/// end of stream.
fn clock_tick(log_ns: u64, seq: u64, messages: u64, end_of_stream: bool) -> v1::ReplayClock {
    v1::ReplayClock {
        header: Some(v1::Header {
            stamp_ns: log_ns as i64,
            seq,
            recording_id: String::new(),
        }),
        log_time_ns: log_ns as i64,
        messages,
        end_of_stream,
    }
}

fn count_in_window(reader: &RecordingReader, filter: &ReadFilter) -> anyhow::Result<u64> {
    let mut n = 0;
    for m in reader.read(filter.clone()) {
        m.with_context(|| format!("cannot read {}", reader.path().display()))?;
        n += 1;
    }
    Ok(n)
}

fn read_loop(
    reader: RecordingReader,
    filter: ReadFilter,
    tx: tokio::sync::mpsc::Sender<FromReader>,
    seeks: std::sync::mpsc::Receiver<(u64, u64)>,
) {
    let mut epoch = 0u64;
    let mut it = reader.read(filter);
    loop {
        // Apply the newest pending seek, if any.
        let mut pending = None;
        while let Ok(s) = seeks.try_recv() {
            pending = Some(s);
        }
        if let Some((e, t)) = pending {
            if e == u64::MAX {
                return;
            }
            epoch = e;
            it.seek(t);
        }
        let out = match it.next() {
            Some(Ok(m)) => FromReader::Msg(epoch, m),
            Some(Err(e)) => FromReader::Failed(epoch, e.to_string()),
            None => FromReader::End(epoch),
        };
        let at_end = !matches!(out, FromReader::Msg(..));
        if tx.blocking_send(out).is_err() {
            return;
        }
        if at_end {
            // Wait for a seek (loop or control) or the end.
            match seeks.recv() {
                Ok((e, _)) if e == u64::MAX => return,
                Ok((e, t)) => {
                    epoch = e;
                    it.seek(t);
                }
                Err(_) => return,
            }
        }
    }
}

fn percentiles(h: &egovox_bus::LatencyHistogram) -> [f64; 3] {
    [h.quantile(0.5), h.quantile(0.99), h.max_ms()]
}

/// Latest progress mark of every node, fed by a `progress/*` subscription.
struct SinkProgress {
    marks: Arc<Mutex<BTreeMap<String, v1::Progress>>>,
    changed: Arc<tokio::sync::Notify>,
    _sub: egovox_bus::Watch,
}

impl SinkProgress {
    async fn subscribe(ctx: &NodeContext) -> anyhow::Result<Self> {
        let marks: Arc<Mutex<BTreeMap<String, v1::Progress>>> = Arc::default();
        let changed = Arc::new(tokio::sync::Notify::new());
        let (m, c) = (marks.clone(), changed.clone());
        let sub = ctx
            .watch(
                &topics::progress_topic("*"),
                move |_topic, p: v1::Progress| {
                    m.lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .insert(p.node.clone(), p);
                    c.notify_waiters();
                },
            )
            .await?;
        Ok(Self {
            marks,
            changed,
            _sub: sub,
        })
    }

    fn check(&self, nodes: &[String], ok: impl Fn(&v1::Progress) -> bool) -> bool {
        let marks = self.marks.lock().unwrap_or_else(|e| e.into_inner());
        nodes.iter().all(|n| marks.get(n).is_some_and(&ok))
    }

    async fn wait(
        &self,
        nodes: &[String],
        what: &str,
        timeout: Duration,
        ok: impl Fn(&v1::Progress) -> bool,
    ) -> anyhow::Result<()> {
        let deadline = Instant::now() + timeout;
        loop {
            let notified = self.changed.notified();
            tokio::pin!(notified);
            notified.as_mut().enable();
            if self.check(nodes, &ok) {
                return Ok(());
            }
            if tokio::time::timeout_at(deadline, notified).await.is_err() {
                let marks = self.marks.lock().unwrap_or_else(|e| e.into_inner());
                let seen: Vec<String> = nodes
                    .iter()
                    .map(|n| format!("{n}={:?}", marks.get(n).map(|p| p.log_time_ns)))
                    .collect();
                bail!(
                    "no progress from sinks within {timeout:?} waiting for {what} (last marks: {})",
                    seen.join(", ")
                );
            }
        }
    }

    async fn wait_all(
        &self,
        nodes: &[String],
        log_time_ns: i64,
        timeout: Duration,
    ) -> anyhow::Result<()> {
        if self.check(nodes, |p| p.log_time_ns >= log_time_ns) {
            return Ok(());
        }
        self.wait(nodes, &format!("log time {log_time_ns}"), timeout, |p| {
            p.log_time_ns >= log_time_ns
        })
        .await
    }

    async fn wait_eos(&self, nodes: &[String], timeout: Duration) -> anyhow::Result<()> {
        self.wait(nodes, "end of stream", timeout, |p| p.end_of_stream)
            .await
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeks_are_bounded_and_bad_ones_refused() {
        let h = ReplayHandle::default();
        {
            let mut c = h.lock();
            c.status.start_ns = 5_000_000_000;
            c.status.end_ns = 65_000_000_000;
        }
        let seek = |s: f64| v1::ReplayCommand {
            op: v1::ReplayOp::Seek as i32,
            seek_s: s,
            ..Default::default()
        };
        assert!(h.apply(&seek(1e12)).error.is_empty());
        assert_eq!(h.lock().seek_to, Some(65_000_000_000));
        assert!(h.apply(&seek(2.5)).error.is_empty());
        assert_eq!(h.lock().seek_to, Some(7_500_000_000));
        for bad in [-1.0, f64::NAN, f64::INFINITY] {
            assert!(!h.apply(&seek(bad)).error.is_empty(), "{bad}");
        }
    }
}
