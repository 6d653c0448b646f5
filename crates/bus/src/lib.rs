//! The egovox bus: zenoh sessions, key expressions, typed pub/sub and the node runtime.
//!
//! A node is an async function of a [`NodeContext`]: it declares an [`Inbox`] of typed inputs and
//! some [`Publisher`]s, announces itself, and loops on `inbox.next()`. The context gives it a
//! liveliness token, statistics published every second on `{ns}/stats/{node}`, lockstep progress
//! marks on `{ns}/progress/{node}`, and a shutdown token wired to SIGINT/SIGTERM. The same node runs
//! as its own process, beside others in one process (one shared session), or in the in-process
//! [`harness`]. Malformed payloads are counted and logged (rate-limited), never fatal.
//! This crate holds no domain math and no file formats.

mod config;
pub mod harness;
mod inbox;
mod stats;
mod watch;

use std::marker::PhantomData;
use std::sync::atomic::{AtomicI32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use egovox_proto::{Message, Named, topics, v1};
use tokio_util::sync::CancellationToken;
use zenoh::Wait;
use zenoh::bytes::{Encoding, ZBytes};
use zenoh::qos::{CongestionControl, Priority};

pub use config::{BusConfig, SessionMode};
pub use inbox::{Inbox, Input, RawSample, Received};
pub use stats::{Event, LatencyHistogram, NodeStats, TopicCounters};
pub use tokio_util::sync::CancellationToken as ShutdownToken;
pub use watch::Watch;

/// Errors of the bus layer.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("bus configuration: {0}")]
    Config(String),
    #[error("zenoh {what}: {source}")]
    Zenoh { what: String, source: zenoh::Error },
    #[error("timed out after {after:?} waiting for {what}")]
    Timeout { what: String, after: Duration },
    #[error("cannot decode {type_name} from {topic}: {source}")]
    Decode {
        type_name: &'static str,
        topic: String,
        source: prost::DecodeError,
    },
    #[error("query {topic}: {source}")]
    Query {
        topic: String,
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

fn zerr(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> BusError {
    let what = what.into();
    move |source| BusError::Zenoh { what, source }
}

/// Wall-clock time in nanoseconds since the Unix epoch (for stats headers only).
pub fn wall_clock_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as i64)
        .unwrap_or(0)
}

/// How the pipeline is paced (DESIGN: realtime vs lockstep).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Pace {
    /// Live-device behaviour: latest-wins queues, Drop congestion control, drops counted.
    #[default]
    Realtime,
    /// Nothing dropped: Block congestion control, FIFO queues, the replayer awaits progress.
    Lockstep,
}

impl std::str::FromStr for Pace {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "realtime" => Ok(Pace::Realtime),
            "lockstep" => Ok(Pace::Lockstep),
            other => Err(format!("unknown pace {other:?} (realtime | lockstep)")),
        }
    }
}

/// Subscriber queue policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Queue {
    /// Keep the newest `n` samples of this subscription; older ones are dropped and counted.
    LatestWins(usize),
    /// Keep everything, in order (bounded by lockstep pacing, never by blocking zenoh).
    Fifo,
}

/// Quality-of-service preset for one publisher or subscription.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    pub congestion: CongestionControl,
    pub express: bool,
    pub priority: Priority,
    pub queue: Queue,
}

impl Qos {
    /// Frames on a live stream: Drop + express, latest-wins ring of 2.
    pub fn realtime() -> Self {
        Self {
            congestion: CongestionControl::Drop,
            express: true,
            priority: Priority::Data,
            queue: Queue::LatestWins(2),
        }
    }

    /// Lossless: Block + FIFO.
    pub fn lockstep() -> Self {
        Self {
            congestion: CongestionControl::Block,
            express: false,
            priority: Priority::Data,
            queue: Queue::Fifo,
        }
    }

    /// The preset of a pacing mode.
    pub fn for_pace(pace: Pace) -> Self {
        match pace {
            Pace::Realtime => Self::realtime(),
            Pace::Lockstep => Self::lockstep(),
        }
    }
}

/// Per-sample metadata carried as the zenoh attachment: the MCAP log time of the message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Meta {
    pub log_time_ns: u64,
}

impl Meta {
    const MAGIC: &'static [u8; 4] = b"EVX1";

    /// 12 bytes: magic then little-endian log time.
    pub fn encode(&self) -> [u8; 12] {
        let mut b = [0u8; 12];
        b[..4].copy_from_slice(Self::MAGIC);
        b[4..].copy_from_slice(&self.log_time_ns.to_le_bytes());
        b
    }

    /// Parses an attachment; `None` for anything that is not an egovox attachment.
    pub fn decode(bytes: &[u8]) -> Option<Self> {
        if bytes.len() != 12 || &bytes[..4] != Self::MAGIC {
            return None;
        }
        let mut t = [0u8; 8];
        t.copy_from_slice(&bytes[4..]);
        Some(Self {
            log_time_ns: u64::from_le_bytes(t),
        })
    }
}

/// An open zenoh session plus the namespace every key lives under. Cheap to clone.
#[derive(Clone)]
pub struct Bus {
    session: zenoh::Session,
    namespace: Arc<str>,
    /// Statistics of the nodes made on this bus handle (its clones included), for whoever runs
    /// them in one process and watches them there (the soak).
    local_nodes: Arc<Mutex<Vec<Arc<NodeStats>>>>,
}

impl std::fmt::Debug for Bus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bus")
            .field("namespace", &self.namespace)
            .field("zid", &self.session.zid())
            .finish()
    }
}

impl Bus {
    /// Statistics of every node made on this handle (or a clone), in the order they were made.
    pub fn local_nodes(&self) -> Vec<Arc<NodeStats>> {
        self.local_nodes
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    /// Opens a session as configured.
    pub async fn open(cfg: &BusConfig) -> Result<Self, BusError> {
        let zcfg = cfg.to_zenoh()?;
        let session = zenoh::open(zcfg).await.map_err(zerr("open session"))?;
        tracing::debug!(zid = %session.zid(), namespace = %cfg.namespace, "zenoh session open");
        Ok(Self {
            session,
            namespace: cfg.namespace.as_str().into(),
            local_nodes: Default::default(),
        })
    }

    /// Wraps an existing session (nodes in one process share one).
    pub fn from_session(session: zenoh::Session, namespace: &str) -> Self {
        Self {
            session,
            namespace: namespace.into(),
            local_nodes: Default::default(),
        }
    }

    /// The underlying zenoh session.
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// The namespace prefix.
    pub fn namespace(&self) -> &str {
        &self.namespace
    }

    /// Full key expression of a suffix: `{ns}/{suffix}`.
    pub fn key(&self, suffix: &str) -> String {
        format!("{}/{}", self.namespace, suffix.trim_start_matches('/'))
    }

    /// The suffix of a full key under this namespace (the key itself if it is outside).
    pub fn suffix<'a>(&self, key: &'a str) -> &'a str {
        key.strip_prefix(&*self.namespace)
            .and_then(|s| s.strip_prefix('/'))
            .unwrap_or(key)
    }

    /// Declares a typed publisher on `{ns}/{suffix}`.
    pub async fn publisher<M: Named>(
        &self,
        suffix: &str,
        qos: Qos,
        stats: Arc<NodeStats>,
    ) -> Result<Publisher<M>, BusError> {
        let raw = self
            .raw_publisher(
                suffix,
                Encoding::APPLICATION_PROTOBUF.with_schema(M::FULL_NAME),
                qos,
                stats,
            )
            .await?;
        Ok(Publisher {
            raw,
            _m: PhantomData,
        })
    }

    /// Declares a publisher of already-encoded payloads.
    pub async fn raw_publisher(
        &self,
        suffix: &str,
        encoding: Encoding,
        qos: Qos,
        stats: Arc<NodeStats>,
    ) -> Result<RawPublisher, BusError> {
        let key = self.key(suffix);
        let inner = self
            .session
            .declare_publisher(key.clone())
            .encoding(encoding)
            .congestion_control(qos.congestion)
            .express(qos.express)
            .priority(qos.priority)
            .await
            .map_err(zerr(format!("declare publisher {key}")))?;
        Ok(RawPublisher {
            inner,
            topic: suffix.to_string(),
            stats,
        })
    }

    /// Serves a protobuf request/reply queryable on `{ns}/{suffix}`; the handler runs on zenoh's
    /// thread, so it must be quick. Keep the returned handle alive.
    pub async fn serve<Req: Named, Rep: Named>(
        &self,
        suffix: &str,
        handler: impl Fn(Req) -> Rep + Send + Sync + 'static,
    ) -> Result<zenoh::query::Queryable<()>, BusError> {
        let key = self.key(suffix);
        let topic = suffix.to_string();
        self.session
            .declare_queryable(key.clone())
            .callback(move |query| {
                let req = match query.payload() {
                    Some(p) => Req::decode(&*p.to_bytes()),
                    None => Ok(Req::default()),
                };
                match req {
                    Ok(req) => {
                        let rep = handler(req);
                        let key = query.key_expr().clone();
                        if let Err(e) = query.reply(key, rep.encode_to_vec()).wait() {
                            tracing::warn!(topic = %topic, error = %e, "cannot reply to query");
                        }
                    }
                    Err(e) => {
                        tracing::warn!(topic = %topic, error = %e, "malformed query payload");
                        let _ = query
                            .reply_err(format!("malformed {}: {e}", Req::FULL_NAME))
                            .wait();
                    }
                }
            })
            .await
            .map_err(zerr(format!("declare queryable {key}")))
    }

    /// Sends a request to every queryable on `{ns}/{suffix}` and decodes the replies.
    pub async fn query<Req: Named, Rep: Named>(
        &self,
        suffix: &str,
        req: &Req,
        timeout: Duration,
    ) -> Result<Vec<Rep>, BusError> {
        let key = self.key(suffix);
        let replies = self
            .session
            .get(key.clone())
            .payload(req.encode_to_vec())
            .timeout(timeout)
            .await
            .map_err(zerr(format!("query {key}")))?;
        let mut out = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            match reply.result() {
                Ok(sample) => out.push(Rep::decode(&*sample.payload().to_bytes()).map_err(
                    |source| BusError::Decode {
                        type_name: Rep::FULL_NAME,
                        topic: suffix.to_string(),
                        source,
                    },
                )?),
                Err(e) => {
                    let msg = String::from_utf8_lossy(&e.payload().to_bytes()).into_owned();
                    return Err(BusError::Query {
                        topic: suffix.to_string(),
                        source: msg.into(),
                    });
                }
            }
        }
        Ok(out)
    }

    /// Waits until a liveliness token exists for each of `nodes` (names, not keys).
    pub async fn wait_for_nodes(
        &self,
        nodes: &[String],
        timeout: Duration,
    ) -> Result<(), BusError> {
        if nodes.is_empty() {
            return Ok(());
        }
        let key = self.key(&topics::health_topic("*"));
        let sub = self
            .session
            .liveliness()
            .declare_subscriber(key.clone())
            .history(true)
            .await
            .map_err(zerr(format!("liveliness subscriber {key}")))?;
        let mut missing: Vec<String> = nodes.to_vec();
        let deadline = tokio::time::Instant::now() + timeout;
        while !missing.is_empty() {
            let sample = tokio::time::timeout_at(deadline, sub.recv_async())
                .await
                .map_err(|_| BusError::Timeout {
                    what: format!("nodes {missing:?} to come alive"),
                    after: timeout,
                })?;
            let Ok(sample) = sample else { break };
            if sample.kind() == zenoh::sample::SampleKind::Put {
                let suffix = self.suffix(sample.key_expr().as_str());
                if let Some(name) = suffix.strip_prefix("health/") {
                    missing.retain(|m| m != name);
                }
            }
        }
        Ok(())
    }
}

/// A publisher of one message type on one topic. Counts what it publishes.
pub struct Publisher<M> {
    raw: RawPublisher,
    _m: PhantomData<fn(M)>,
}

impl<M: Named> Publisher<M> {
    /// Encodes and publishes `msg` with its log time.
    pub async fn put(&self, msg: &M, log_time_ns: u64) -> Result<(), BusError> {
        self.raw.put(msg.encode_to_vec(), log_time_ns).await
    }

    /// [`Self::put`] without an async context (blocks until zenoh took the sample).
    pub fn put_now(&self, msg: &M, log_time_ns: u64) -> Result<(), BusError> {
        self.raw.put_now(msg.encode_to_vec(), log_time_ns)
    }

    /// The topic suffix.
    pub fn topic(&self) -> &str {
        &self.raw.topic
    }
}

/// A publisher of already-encoded payloads (the replayer forwards recorded bytes untouched).
pub struct RawPublisher {
    inner: zenoh::pubsub::Publisher<'static>,
    topic: String,
    stats: Arc<NodeStats>,
}

impl RawPublisher {
    /// Publishes without an async context, blocking until zenoh took the sample (for drops).
    pub fn put_now(&self, payload: impl Into<ZBytes>, log_time_ns: u64) -> Result<(), BusError> {
        let payload: ZBytes = payload.into();
        let n = payload.len();
        self.inner
            .put(payload)
            .attachment(Meta { log_time_ns }.encode().to_vec())
            .wait()
            .map_err(zerr(format!("publish on {}", self.topic)))?;
        self.stats.count(&self.topic, Event::Published, n);
        Ok(())
    }

    /// Publishes `payload` with its log time as attachment.
    pub async fn put(&self, payload: impl Into<ZBytes>, log_time_ns: u64) -> Result<(), BusError> {
        let payload: ZBytes = payload.into();
        let n = payload.len();
        self.inner
            .put(payload)
            .attachment(Meta { log_time_ns }.encode().to_vec())
            .await
            .map_err(zerr(format!("publish on {}", self.topic)))?;
        self.stats.count(&self.topic, Event::Published, n);
        Ok(())
    }

    /// The topic suffix.
    pub fn topic(&self) -> &str {
        &self.topic
    }
}

struct CtxInner {
    bus: Bus,
    name: String,
    pace: Pace,
    stats: Arc<NodeStats>,
    shutdown: CancellationToken,
    token: tokio::sync::Mutex<Option<zenoh::liveliness::LivelinessToken>>,
    progress: Publisher<v1::Progress>,
    progress_seq: AtomicU64,
    state: AtomicI32,
}

/// Everything a node needs from its surroundings. Cheap to clone.
#[derive(Clone)]
pub struct NodeContext {
    inner: Arc<CtxInner>,
}

impl NodeContext {
    /// Creates the context of node `name` and starts its stats task (once a second until shutdown).
    pub async fn new(
        bus: &Bus,
        name: &str,
        pace: Pace,
        shutdown: CancellationToken,
    ) -> Result<Self, BusError> {
        if name.is_empty() || name.contains(['/', '*', '$', '?', '#']) {
            return Err(BusError::Config(format!(
                "node name {name:?} must be a single key chunk"
            )));
        }
        let stats = Arc::new(NodeStats::new(name));
        bus.local_nodes
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push(stats.clone());
        let progress = bus
            .publisher(
                &topics::progress_topic(name),
                Qos::lockstep(),
                stats.clone(),
            )
            .await?;
        let ctx = Self {
            inner: Arc::new(CtxInner {
                bus: bus.clone(),
                name: name.to_string(),
                pace,
                stats,
                shutdown,
                token: tokio::sync::Mutex::new(None),
                progress,
                progress_seq: AtomicU64::new(0),
                state: AtomicI32::new(v1::NodeState::Starting as i32),
            }),
        };
        let stats_pub: Publisher<v1::NodeStatus> = bus
            .publisher(
                &topics::stats_topic(name),
                Qos::lockstep(),
                ctx.inner.stats.clone(),
            )
            .await?;
        let weak = Arc::downgrade(&ctx.inner);
        let token = ctx.inner.shutdown.clone();
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_secs(1));
            tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            let mut seq = 0u64;
            loop {
                let stop = tokio::select! {
                    _ = tick.tick() => false,
                    _ = token.cancelled() => true,
                };
                let Some(inner) = weak.upgrade() else { break };
                let state = if stop {
                    v1::NodeState::Stopping as i32
                } else {
                    inner.state.load(Ordering::Relaxed)
                };
                let snap = inner
                    .stats
                    .snapshot(v1::NodeState::try_from(state).unwrap_or_default(), seq);
                seq += 1;
                // Stats about stats would be noise: publish without counting.
                if let Err(e) = stats_pub.raw.inner.put(snap.encode_to_vec()).await {
                    tracing::debug!(node = %inner.name, error = %e, "stats not published");
                }
                if stop {
                    break;
                }
            }
        });
        Ok(ctx)
    }

    /// Declares the node's liveliness token: call once every subscription is in place, so whoever
    /// waits for the node knows its inputs are routed.
    pub async fn announce(&self) -> Result<(), BusError> {
        let key = self.inner.bus.key(&topics::health_topic(&self.inner.name));
        let token = self
            .inner
            .bus
            .session()
            .liveliness()
            .declare_token(key.clone())
            .await
            .map_err(zerr(format!("liveliness token {key}")))?;
        *self.inner.token.lock().await = Some(token);
        self.inner
            .state
            .store(v1::NodeState::Running as i32, Ordering::Relaxed);
        tracing::info!(node = %self.inner.name, "node ready");
        Ok(())
    }

    /// The bus this node talks on.
    pub fn bus(&self) -> &Bus {
        &self.inner.bus
    }

    /// Node name.
    pub fn name(&self) -> &str {
        &self.inner.name
    }

    /// Pacing mode.
    pub fn pace(&self) -> Pace {
        self.inner.pace
    }

    /// The node's statistics.
    pub fn stats(&self) -> &Arc<NodeStats> {
        &self.inner.stats
    }

    /// Token cancelled on SIGINT/SIGTERM or by whoever owns the pipeline.
    pub fn shutdown_token(&self) -> &CancellationToken {
        &self.inner.shutdown
    }

    /// True once shutdown was requested.
    pub fn is_shutdown(&self) -> bool {
        self.inner.shutdown.is_cancelled()
    }

    /// Typed publisher on `{ns}/{suffix}` with the QoS of this node's pace.
    pub async fn publisher<M: Named>(&self, suffix: &str) -> Result<Publisher<M>, BusError> {
        self.inner
            .bus
            .publisher(
                suffix,
                Qos::for_pace(self.inner.pace),
                self.inner.stats.clone(),
            )
            .await
    }

    /// Raw publisher on `{ns}/{suffix}` with the QoS of this node's pace.
    pub async fn raw_publisher(
        &self,
        suffix: &str,
        encoding: Encoding,
    ) -> Result<RawPublisher, BusError> {
        self.inner
            .bus
            .raw_publisher(
                suffix,
                encoding,
                Qos::for_pace(self.inner.pace),
                self.inner.stats.clone(),
            )
            .await
    }

    /// An empty inbox; add subscriptions, then call [`NodeContext::announce`].
    pub async fn inbox<E: Send + 'static>(&self) -> Result<Inbox<E>, BusError> {
        Inbox::new(self.clone(), &[topics::REPLAY_CLOCK.to_string()]).await
    }

    /// An empty inbox paced by the clock `upstream` relays (the node whose outputs this one
    /// consumes), or by the replayer's clock when `upstream` is None.
    pub async fn inbox_following<E: Send + 'static>(
        &self,
        upstream: Option<&str>,
    ) -> Result<Inbox<E>, BusError> {
        match upstream {
            Some(node) => self.inbox_following_all(&[node]).await,
            None => self.inbox().await,
        }
    }

    /// An empty inbox paced by the clocks of several upstream nodes (a node that consumes the
    /// outputs of more than one chain): its progress is the earliest of their ticks, and its end
    /// of stream comes once all of them ended. No upstream: the replayer's clock.
    pub async fn inbox_following_all<E: Send + 'static>(
        &self,
        upstreams: &[&str],
    ) -> Result<Inbox<E>, BusError> {
        if upstreams.is_empty() {
            return self.inbox().await;
        }
        let topics: Vec<String> = upstreams
            .iter()
            .map(|n| topics::relayed_clock_topic(n))
            .collect();
        Inbox::new(self.clone(), &topics).await
    }

    /// Counts a decoded-but-invalid message on `topic` and logs why (rate-limited).
    pub fn reject(&self, topic: &str, reason: &str) {
        self.inner.stats.count(topic, Event::Rejected, 0);
        if let Some(suppressed) = self.inner.stats.should_warn(&format!("reject:{topic}")) {
            tracing::warn!(node = %self.inner.name, topic, suppressed, "rejected message: {reason}");
        }
    }

    /// Publishes a progress mark: every input up to `log_time_ns` is processed.
    pub async fn report_progress(
        &self,
        log_time_ns: i64,
        messages: u64,
        end_of_stream: bool,
    ) -> Result<(), BusError> {
        let seq = self.inner.progress_seq.fetch_add(1, Ordering::Relaxed);
        let msg = v1::Progress {
            header: Some(v1::Header {
                stamp_ns: log_time_ns,
                seq,
                recording_id: String::new(),
            }),
            node: self.inner.name.clone(),
            log_time_ns,
            messages,
            end_of_stream,
        };
        self.inner
            .progress
            .put(&msg, log_time_ns.max(0) as u64)
            .await
    }

    /// Marks the node stopped and withdraws its liveliness token.
    pub async fn close(&self) {
        self.inner
            .state
            .store(v1::NodeState::Stopped as i32, Ordering::Relaxed);
        if let Some(token) = self.inner.token.lock().await.take()
            && let Err(e) = token.undeclare().await
        {
            tracing::debug!(node = %self.inner.name, error = %e, "liveliness token not undeclared");
        }
    }
}

/// Cancels `token` on the first SIGINT or SIGTERM.
pub fn shutdown_on_signals(token: CancellationToken) {
    tokio::spawn(async move {
        #[cfg(unix)]
        {
            use tokio::signal::unix::{SignalKind, signal};
            let (Ok(mut int), Ok(mut term)) = (
                signal(SignalKind::interrupt()),
                signal(SignalKind::terminate()),
            ) else {
                tracing::error!("cannot install signal handlers; stop with kill -9 only");
                return;
            };
            let which = tokio::select! {
                _ = int.recv() => "SIGINT",
                _ = term.recv() => "SIGTERM",
            };
            tracing::info!(signal = which, "shutting down");
        }
        #[cfg(not(unix))]
        {
            let _ = tokio::signal::ctrl_c().await;
        }
        token.cancel();
    });
}

/// Decodes a protobuf payload, naming the type and topic on failure.
pub fn decode<M: Named>(topic: &str, payload: &[u8]) -> Result<M, BusError> {
    M::decode(payload).map_err(|source| BusError::Decode {
        type_name: M::FULL_NAME,
        topic: topic.to_string(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn meta_roundtrip_and_foreign_attachments() {
        let m = Meta {
            log_time_ns: 1_234_567_890_123,
        };
        assert_eq!(Meta::decode(&m.encode()), Some(m));
        assert_eq!(Meta::decode(b"garbage"), None);
        assert_eq!(Meta::decode(&[0u8; 12]), None);
    }

    #[test]
    fn pace_parses() {
        assert_eq!("lockstep".parse::<Pace>().unwrap(), Pace::Lockstep);
        assert!("fast".parse::<Pace>().is_err());
    }
}
