//! In-process test harness: drive any node with fake inputs and capture its outputs.
//!
//! The harness opens one isolated zenoh peer (no listeners, no scouting) under a unique
//! namespace, runs the node on it, waits for the node's liveliness token (so its subscriptions
//! are in place: no sleeps), then lets the test publish inputs, send clock ticks and read
//! what the node published.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use egovox_proto::{Named, topics, v1};
use tokio_util::sync::CancellationToken;

use crate::{Bus, BusConfig, BusError, Meta, NodeContext, NodeStats, Pace, Publisher, Qos, zerr};

static NEXT_NS: AtomicU64 = AtomicU64::new(0);

/// A private bus plus helpers to feed and observe nodes.
pub struct Harness {
    bus: Bus,
    shutdown: CancellationToken,
    stats: Arc<NodeStats>,
    clock: Publisher<v1::ReplayClock>,
    clock_seq: AtomicU64,
    progress: Arc<ProgressMarks>,
    _progress_sub: zenoh::pubsub::Subscriber<()>,
}

/// The latest progress mark of every node, followed from the start so none is missed.
#[derive(Default)]
struct ProgressMarks {
    latest: Mutex<HashMap<String, v1::Progress>>,
    changed: tokio::sync::Notify,
}

impl Harness {
    /// Opens an isolated in-process bus.
    pub async fn new() -> Result<Self, BusError> {
        let ns = format!(
            "harness{}x{}",
            std::process::id(),
            NEXT_NS.fetch_add(1, Ordering::Relaxed)
        );
        let bus = Bus::open(&BusConfig {
            namespace: ns,
            ..Default::default()
        })
        .await?;
        let stats = Arc::new(NodeStats::new("harness"));
        let clock = bus
            .publisher(topics::REPLAY_CLOCK, Qos::lockstep(), stats.clone())
            .await?;
        let progress = Arc::new(ProgressMarks::default());
        let marks = progress.clone();
        let key = bus.key(&topics::progress_topic("*"));
        let progress_sub = bus
            .session()
            .declare_subscriber(key.clone())
            .callback(move |sample| {
                if let Ok(p) =
                    crate::decode::<v1::Progress>("progress/*", &sample.payload().to_bytes())
                {
                    let mut latest = marks.latest.lock().unwrap_or_else(|e| e.into_inner());
                    latest.insert(p.node.clone(), p);
                    drop(latest);
                    marks.changed.notify_waiters();
                }
            })
            .await
            .map_err(zerr(format!("progress subscriber {key}")))?;
        Ok(Self {
            bus,
            shutdown: CancellationToken::new(),
            stats,
            clock,
            clock_seq: AtomicU64::new(0),
            progress,
            _progress_sub: progress_sub,
        })
    }

    /// The harness bus.
    pub fn bus(&self) -> &Bus {
        &self.bus
    }

    /// Shutdown token handed to nodes spawned here.
    pub fn shutdown_token(&self) -> &CancellationToken {
        &self.shutdown
    }

    /// Starts node `name` running `f(ctx)` and returns once the node announced itself.
    pub async fn spawn<F, Fut>(
        &self,
        name: &str,
        pace: Pace,
        f: F,
    ) -> Result<tokio::task::JoinHandle<Result<(), String>>, BusError>
    where
        F: FnOnce(NodeContext) -> Fut,
        Fut: std::future::Future<Output = Result<(), String>> + Send + 'static,
    {
        let ctx = NodeContext::new(&self.bus, name, pace, self.shutdown.clone()).await?;
        let handle = tokio::spawn(f(ctx));
        self.bus
            .wait_for_nodes(&[name.to_string()], Duration::from_secs(10))
            .await?;
        Ok(handle)
    }

    /// Lossless publisher for inputs.
    pub async fn publisher<M: Named>(&self, suffix: &str) -> Result<Publisher<M>, BusError> {
        self.bus
            .publisher(suffix, Qos::lockstep(), self.stats.clone())
            .await
    }

    /// Publishes raw bytes (e.g. garbage) on a topic.
    pub async fn put_raw(
        &self,
        suffix: &str,
        payload: Vec<u8>,
        log_time_ns: u64,
    ) -> Result<(), BusError> {
        let key = self.bus.key(suffix);
        self.bus
            .session()
            .put(key.clone(), payload)
            .attachment(Meta { log_time_ns }.encode().to_vec())
            .await
            .map_err(zerr(format!("put {key}")))
    }

    /// Sends a replay clock tick: everything published before it counts as up to `log_time_ns`.
    pub async fn tick(&self, log_time_ns: i64, end_of_stream: bool) -> Result<(), BusError> {
        let seq = self.clock_seq.fetch_add(1, Ordering::Relaxed);
        let msg = v1::ReplayClock {
            header: Some(v1::Header {
                stamp_ns: log_time_ns,
                seq,
                recording_id: String::new(),
            }),
            log_time_ns,
            messages: seq,
            end_of_stream,
        };
        self.clock.put(&msg, log_time_ns.max(0) as u64).await
    }

    /// Captures every message of type `M` published on `{ns}/{pattern}` from now on.
    pub async fn capture<M: Named>(&self, pattern: &str) -> Result<Capture<M>, BusError> {
        let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
        let key = self.bus.key(pattern);
        let bus = self.bus.clone();
        let sub = self
            .bus
            .session()
            .declare_subscriber(key.clone())
            .callback(move |sample| {
                let topic = bus.suffix(sample.key_expr().as_str()).to_string();
                let decoded = M::decode(&*sample.payload().to_bytes()).map_err(|e| e.to_string());
                let meta = sample
                    .attachment()
                    .and_then(|a| Meta::decode(&a.to_bytes()));
                let _ = tx.send((topic, meta.map(|m| m.log_time_ns), decoded));
            })
            .await
            .map_err(zerr(format!("capture {key}")))?;
        Ok(Capture { rx, _sub: sub })
    }

    /// Waits until `node` reports (or has reported, since the harness opened) progress at or
    /// beyond `log_time_ns`.
    pub async fn wait_progress(
        &self,
        node: &str,
        log_time_ns: i64,
        timeout: Duration,
    ) -> Result<v1::Progress, BusError> {
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            let changed = self.progress.changed.notified();
            tokio::pin!(changed);
            changed.as_mut().enable();
            let reached = {
                let latest = self
                    .progress
                    .latest
                    .lock()
                    .unwrap_or_else(|e| e.into_inner());
                latest
                    .get(node)
                    .filter(|p| p.log_time_ns >= log_time_ns)
                    .cloned()
            };
            if let Some(p) = reached {
                return Ok(p);
            }
            if tokio::time::timeout_at(deadline, changed).await.is_err() {
                return Err(BusError::Timeout {
                    what: format!("progress of {node} to {log_time_ns}"),
                    after: timeout,
                });
            }
        }
    }

    /// Requests shutdown of every node spawned here.
    pub fn shutdown(&self) {
        self.shutdown.cancel();
    }
}

/// Messages captured on a pattern: (topic suffix, log time, decoded or decode error).
pub struct Capture<M> {
    rx: tokio::sync::mpsc::UnboundedReceiver<(String, Option<u64>, Result<M, String>)>,
    _sub: zenoh::pubsub::Subscriber<()>,
}

impl<M> Capture<M> {
    /// Next captured message, or `None` after `timeout` without one.
    pub async fn next(
        &mut self,
        timeout: Duration,
    ) -> Option<(String, Option<u64>, Result<M, String>)> {
        tokio::time::timeout(timeout, self.rx.recv())
            .await
            .ok()
            .flatten()
    }

    /// Collects exactly `n` decoded messages (error if fewer arrive within `timeout` each).
    pub async fn take(
        &mut self,
        n: usize,
        timeout: Duration,
    ) -> Result<Vec<(String, M)>, BusError> {
        let mut out = Vec::with_capacity(n);
        while out.len() < n {
            match self.next(timeout).await {
                Some((topic, _, Ok(m))) => out.push((topic, m)),
                Some((topic, _, Err(e))) => {
                    return Err(BusError::Config(format!(
                        "captured undecodable message on {topic}: {e}"
                    )));
                }
                None => {
                    return Err(BusError::Timeout {
                        what: format!("{n} messages (got {})", out.len()),
                        after: timeout,
                    });
                }
            }
        }
        Ok(out)
    }

    /// Whatever arrived so far, without waiting.
    pub fn drain(&mut self) -> Vec<(String, Option<u64>, Result<M, String>)> {
        let mut out = Vec::new();
        while let Ok(x) = self.rx.try_recv() {
            out.push(x);
        }
        out
    }
}
