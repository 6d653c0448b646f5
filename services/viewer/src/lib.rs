//! Viewer node: the scene-state and sensor topics served to Foxglove and to a built-in web page.
//!
//! Subscribes to the camera frames, semi-dense points, ground-truth and tracked boxes, snippet
//! detections, fused mesh, occupancy, running metrics and node stats, keeps them in an
//! `egovox_viz::SceneView`, and serves it two ways:
//! - a Foxglove WebSocket server (`foxglove.websocket.v1`, default 127.0.0.1:8765) publishing
//!   Foxglove's well-known schemas ([`ws`]);
//! - an HTTP server (default 127.0.0.1:8080) with the built-in page and its API ([`http`]).
//!
//! The viewer never slows the pipeline: its inputs are latest-wins queues (drops counted per
//! topic), each WebSocket client has a bounded queue (drops counted under `foxglove`), and the
//! web page reads snapshots. On start it asks the tracker's and fuser's queryables for the
//! current scene, so a viewer started mid-run shows it at once. This crate holds no geometry: the
//! conversions live in `egovox-viz`.

pub mod http;
pub mod ws;

use std::net::SocketAddr;
use std::sync::atomic::AtomicU64;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use anyhow::Context;
use egovox_bus::{Input, NodeContext, Queue};
use egovox_proto::{topics, v1};
use egovox_viz::{EmitOptions, Emitter, ServerCounters, ViewInput};

/// Viewer options (one to one with `egovox view` flags).
#[derive(Debug, Clone)]
pub struct ViewerConfig {
    /// Foxglove WebSocket listen address.
    pub ws_addr: SocketAddr,
    /// Web page listen address.
    pub http_addr: SocketAddr,
    /// Messages queued per Foxglove client before the oldest is dropped.
    pub backlog: usize,
    /// Return at the end of the replayed stream (otherwise serve until shutdown).
    pub stop_on_eos: bool,
}

impl Default for ViewerConfig {
    fn default() -> Self {
        Self {
            ws_addr: SocketAddr::from(([127, 0, 0, 1], 8765)),
            http_addr: SocketAddr::from(([127, 0, 0, 1], 8080)),
            backlog: 256,
            stop_on_eos: false,
        }
    }
}

/// The viewer's two listening sockets, bound before the node starts (port 0 picks a free port).
pub struct Listeners {
    ws: tokio::net::TcpListener,
    http: tokio::net::TcpListener,
}

impl Listeners {
    pub async fn bind(cfg: &ViewerConfig) -> anyhow::Result<Self> {
        let ws = tokio::net::TcpListener::bind(cfg.ws_addr)
            .await
            .with_context(|| format!("cannot listen for Foxglove clients on {}", cfg.ws_addr))?;
        let http = tokio::net::TcpListener::bind(cfg.http_addr)
            .await
            .with_context(|| format!("cannot serve the web page on {}", cfg.http_addr))?;
        Ok(Self { ws, http })
    }

    /// Bound Foxglove WebSocket address.
    pub fn ws_addr(&self) -> SocketAddr {
        self.ws.local_addr().expect("bound socket has an address")
    }

    /// Bound web page address.
    pub fn http_addr(&self) -> SocketAddr {
        self.http.local_addr().expect("bound socket has an address")
    }
}

/// What the node, the WebSocket clients and the web page share.
pub struct Shared {
    emitter: Arc<Mutex<Emitter>>,
    hub: Arc<ws::Hub>,
    stats: Arc<egovox_bus::NodeStats>,
    requests: AtomicU64,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Emitter> {
        lock_emitter(&self.emitter)
    }

    fn counters(&self) -> ServerCounters {
        ServerCounters {
            clients: self.hub.clients(),
            // data lost to a full queue: the viewer's inputs and its Foxglove clients (clock
            // ticks superseded by newer ones are not data)
            dropped: self
                .stats
                .dropped_on(|t| !t.starts_with(egovox_proto::topics::REPLAY_CLOCK)),
        }
    }
}

fn lock_emitter(e: &Mutex<Emitter>) -> MutexGuard<'_, Emitter> {
    e.lock().unwrap_or_else(|p| p.into_inner())
}

/// What the viewer did, returned when it stops.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct ViewerSummary {
    /// Inputs applied to the scene view.
    pub applied: u64,
    /// Inputs (or parts of them: single boxes) rejected.
    pub rejected: u64,
    /// Foxglove clients that connected.
    pub clients_served: u64,
    /// Messages written to Foxglove clients.
    pub messages_sent: u64,
    /// Messages dropped for slow Foxglove clients.
    pub client_drops: u64,
    /// Web requests answered.
    pub http_requests: u64,
    /// Tracked boxes in the last scene.
    pub tracks: usize,
    /// Times a missing mesh block message made the viewer ask the fuser for the whole surface.
    pub mesh_resyncs: u64,
}

impl std::fmt::Display for ViewerSummary {
    /// The one-line summary the commands print when the viewer stops.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "viewer: {} inputs, {} rejected; {} Foxglove clients, {} messages sent, {} dropped; {} web requests",
            self.applied,
            self.rejected,
            self.clients_served,
            self.messages_sent,
            self.client_drops,
            self.http_requests
        )
    }
}

/// Every input is a latest-wins queue, deep enough for bursts, so the viewer never holds up a
/// publisher (in lockstep too: it is not one of the replay's sinks).
async fn subscribe_all(inbox: &mut egovox_bus::Inbox<ViewInput>) -> anyhow::Result<()> {
    inbox
        .subscribe_with("sensor/*/frame", Queue::LatestWins(4), ViewInput::Frame)
        .await?;
    inbox
        .subscribe_with(topics::POINTS, Queue::LatestWins(64), ViewInput::Points)
        .await?;
    inbox
        .subscribe_with(
            topics::SCENE_OBBS,
            Queue::LatestWins(8),
            ViewInput::SceneBoxes,
        )
        .await?;
    inbox
        .subscribe_with(topics::GT_OBBS, Queue::LatestWins(8), ViewInput::GtBoxes)
        .await?;
    inbox
        .subscribe_with(
            topics::PRED_OBBS,
            Queue::LatestWins(16),
            ViewInput::PredBoxes,
        )
        .await?;
    inbox
        .subscribe_with(topics::SCENE_MESH, Queue::LatestWins(2), ViewInput::Mesh)
        .await?;
    // Block updates are changes: every one is kept (a gap is mended from the queryable).
    inbox
        .subscribe_with(
            topics::SCENE_MESH_BLOCKS,
            Queue::Fifo,
            ViewInput::MeshBlocks,
        )
        .await?;
    inbox
        .subscribe_with(
            topics::PRED_OCCUPANCY,
            Queue::LatestWins(2),
            ViewInput::Occupancy,
        )
        .await?;
    inbox
        .subscribe_with(
            topics::EVAL_METRICS,
            Queue::LatestWins(4),
            ViewInput::Metrics,
        )
        .await?;
    inbox
        .subscribe_with("stats/*", Queue::LatestWins(32), ViewInput::Status)
        .await?;
    Ok(())
}

/// Runs the viewer on already bound `listeners` until shutdown (or the end of the stream with
/// `stop_on_eos`).
pub async fn run(
    ctx: NodeContext,
    cfg: ViewerConfig,
    listeners: Listeners,
) -> anyhow::Result<ViewerSummary> {
    let emitter = Arc::new(Mutex::new(Emitter::new(EmitOptions::default())));
    let for_snapshots = emitter.clone();
    let snapshot: ws::Snapshot = Box::new(move |channel: egovox_viz::Channel| {
        let e = lock_emitter(&for_snapshots);
        e.snapshot(channel, e.last_log_ns())
    });
    let shared = Arc::new(Shared {
        emitter,
        hub: ws::Hub::new(cfg.backlog, Some(ctx.stats().clone()), snapshot),
        stats: ctx.stats().clone(),
        requests: AtomicU64::new(0),
    });
    let servers = ctx.shutdown_token().child_token();
    let ws_task = tokio::spawn(ws::serve(shared.hub.clone(), listeners.ws, servers.clone()));
    let http_task = tokio::spawn(http::serve(shared.clone(), listeners.http, servers.clone()));

    let mut summary = ViewerSummary::default();
    let mut inbox = ctx.inbox::<ViewInput>().await?;
    subscribe_all(&mut inbox).await?;
    ctx.announce().await?;
    // A viewer started mid-run: the current scene from the tracker's and fuser's queryables.
    let wait = Duration::from_millis(500);
    let bus = ctx.bus();
    if let Ok(replies) = bus
        .query::<v1::SceneQuery, v1::Boxes>(topics::SCENE_OBBS, &v1::SceneQuery {}, wait)
        .await
    {
        for b in replies {
            apply(
                &ctx,
                &shared,
                &mut summary,
                topics::SCENE_OBBS,
                ViewInput::SceneBoxes(b),
                None,
            );
        }
    }
    // Without a fuser that serves blocks, the whole mesh.
    if !resync_mesh(&ctx, &shared, &mut summary, wait).await
        && let Ok(replies) = bus
            .query::<v1::SceneQuery, v1::Mesh>(topics::SCENE_MESH, &v1::SceneQuery {}, wait)
            .await
    {
        for m in replies {
            apply(
                &ctx,
                &shared,
                &mut summary,
                topics::SCENE_MESH,
                ViewInput::Mesh(m),
                None,
            );
        }
    }

    while let Some(input) = inbox.next().await {
        match input {
            Input::Message(r) => {
                apply(
                    &ctx,
                    &shared,
                    &mut summary,
                    &r.topic,
                    r.value,
                    r.log_time_ns,
                );
                if shared.lock().view().surface().is_stale() {
                    summary.mesh_resyncs += 1;
                    // Once per gap: without an answer the blocks stay as they are until the
                    // fuser's next full update.
                    shared.lock().view_mut().clear_mesh_stale();
                    if !resync_mesh(&ctx, &shared, &mut summary, wait).await {
                        tracing::warn!("a mesh block update went missing and no fuser answered");
                    }
                }
            }
            Input::EndOfStream(clock) => {
                let flushed = {
                    let mut e = shared.lock();
                    e.view_mut().mark_ended();
                    e.flush(clock.log_time_ns.max(0) as u64)
                };
                for m in flushed {
                    shared.hub.publish(m);
                }
                if cfg.stop_on_eos {
                    break;
                }
            }
        }
    }
    inbox.finish().await;
    servers.cancel();
    let _ = ws_task.await;
    let _ = http_task.await;
    summary.clients_served = shared.hub.served();
    summary.messages_sent = shared.hub.sent();
    summary.client_drops = shared.hub.dropped();
    summary.http_requests = shared.requests.load(std::sync::atomic::Ordering::Relaxed);
    summary.tracks = shared.lock().view().boxes().len();
    ctx.close().await;
    Ok(summary)
}

/// Replaces the surface with the fuser's current one (its `scene/mesh/blocks` queryable); false
/// when no fuser answered.
async fn resync_mesh(
    ctx: &NodeContext,
    shared: &Shared,
    summary: &mut ViewerSummary,
    wait: Duration,
) -> bool {
    let Ok(replies) = ctx
        .bus()
        .query::<v1::SceneQuery, v1::MeshUpdate>(
            topics::SCENE_MESH_BLOCKS,
            &v1::SceneQuery {},
            wait,
        )
        .await
    else {
        return false;
    };
    let any = !replies.is_empty();
    for u in replies {
        apply(
            ctx,
            shared,
            summary,
            topics::SCENE_MESH_BLOCKS,
            ViewInput::MeshBlocks(u),
            None,
        );
    }
    any
}

fn apply(
    ctx: &NodeContext,
    shared: &Shared,
    summary: &mut ViewerSummary,
    topic: &str,
    input: ViewInput,
    log_time_ns: Option<u64>,
) {
    let wall = egovox_bus::wall_clock_ns();
    let hub = &shared.hub;
    let mut emitter = shared.lock();
    // Inputs without a log time (queryable replies) keep the stream's time base: a client must
    // never see one channel jump between wall-clock and recording time.
    let log = log_time_ns.unwrap_or(emitter.last_log_ns());
    let (out, bad) = emitter.apply_for(input, log, wall, |c| hub.wants(c));
    drop(emitter);
    summary.applied += 1;
    for reason in &bad {
        ctx.reject(topic, reason);
    }
    summary.rejected += bad.len() as u64;
    for m in out {
        shared.hub.publish(m);
    }
}
