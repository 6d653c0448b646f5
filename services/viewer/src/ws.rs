//! A Foxglove WebSocket server (protocol `foxglove.websocket.v1`) over the viewer's channels.
//!
//! The channel table is fixed ([`Channel::ALL`]), advertised to every client when it connects,
//! with the protobuf FileDescriptorSet of each Foxglove schema. Publishing never waits for a
//! client: each client has its own bounded queue (messages and bytes) and, when it is full, the oldest message is
//! dropped and counted (per client, in total and in the node's stats). A client that subscribes to
//! a channel is sent the channel's current message at once (made from the scene view then), so a
//! client that joins late sees the current scene without waiting for the next update; channels
//! nobody subscribes to are not even encoded.

use std::collections::{HashMap, VecDeque};
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use base64::Engine;
use egovox_bus::{Event, NodeStats};
use egovox_viz::{Channel, Emitted};
use futures_util::{SinkExt, StreamExt};
use serde_json::json;
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::Notify;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::handshake::server::{ErrorResponse, Request, Response};
use tokio_tungstenite::tungstenite::http::{HeaderValue, StatusCode};
use tokio_util::sync::CancellationToken;

/// The WebSocket subprotocol Foxglove clients ask for.
pub const SUBPROTOCOL: &str = "foxglove.websocket.v1";
/// Opcode of a binary message-data frame.
const OP_MESSAGE_DATA: u8 = 0x01;
/// Bytes queued per client at most (with the message count bound): meshes and point clouds are
/// megabytes each.
pub const MAX_QUEUED_BYTES: usize = 64 << 20;
/// Stats key under which client drops are counted.
pub const STATS_TOPIC: &str = "foxglove";

/// Channel id on the wire of a channel (1-based index in [`Channel::ALL`]).
pub fn channel_id(c: Channel) -> u32 {
    Channel::ALL
        .iter()
        .position(|x| *x == c)
        .map_or(0, |i| i as u32 + 1)
}

fn channel_of_id(id: u32) -> Option<Channel> {
    Channel::ALL.get((id as usize).checked_sub(1)?).copied()
}

struct Queued {
    subscription: u32,
    log_time_ns: u64,
    data: Arc<Vec<u8>>,
}

/// One connected client.
struct Client {
    peer: SocketAddr,
    /// channel -> subscription id
    subscriptions: Mutex<HashMap<Channel, u32>>,
    queue: Mutex<VecDeque<Queued>>,
    /// Payload bytes in `queue`.
    queued_bytes: std::sync::atomic::AtomicUsize,
    wake: Notify,
    dropped: AtomicU64,
}

/// The current messages of a channel, for a client that subscribes to it.
pub type Snapshot = Box<dyn Fn(Channel) -> Vec<Emitted> + Send + Sync>;

/// What every client task and the publisher share.
pub struct Hub {
    backlog: usize,
    snapshot: Snapshot,
    clients: Mutex<HashMap<u64, Arc<Client>>>,
    next_client: AtomicU64,
    dropped: AtomicU64,
    sent: AtomicU64,
    served: AtomicU64,
    stats: Option<Arc<NodeStats>>,
    advertise: String,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Hub {
    /// A hub whose clients queue at most `backlog` messages each.
    pub fn new(backlog: usize, stats: Option<Arc<NodeStats>>, snapshot: Snapshot) -> Arc<Self> {
        let b64 = base64::engine::general_purpose::STANDARD;
        let channels: Vec<_> = Channel::ALL
            .iter()
            .map(|&c| {
                let s = c.schema();
                json!({
                    "id": channel_id(c),
                    "topic": c.topic(),
                    "encoding": "protobuf",
                    "schemaName": s.name,
                    "schema": b64.encode(&s.data),
                    "schemaEncoding": "protobuf",
                })
            })
            .collect();
        Arc::new(Self {
            backlog: backlog.max(1),
            snapshot,
            clients: Mutex::new(HashMap::new()),
            next_client: AtomicU64::new(1),
            dropped: AtomicU64::new(0),
            sent: AtomicU64::new(0),
            served: AtomicU64::new(0),
            stats,
            advertise: json!({"op": "advertise", "channels": channels}).to_string(),
        })
    }

    /// Whether any client is subscribed to `channel`.
    pub fn wants(&self, channel: Channel) -> bool {
        lock(&self.clients)
            .values()
            .any(|c| lock(&c.subscriptions).contains_key(&channel))
    }

    /// Sends `msg` to every client subscribed to its channel. Never waits: a full client queue
    /// drops its oldest message.
    pub fn publish(&self, msg: Emitted) {
        let data = Arc::new(msg.data);
        let clients: Vec<Arc<Client>> = lock(&self.clients).values().cloned().collect();
        for c in clients {
            let sub = lock(&c.subscriptions).get(&msg.channel).copied();
            if let Some(subscription) = sub {
                self.enqueue(
                    &c,
                    Queued {
                        subscription,
                        log_time_ns: msg.log_time_ns,
                        data: data.clone(),
                    },
                );
            }
        }
    }

    fn enqueue(&self, c: &Client, item: Queued) {
        let mut q = lock(&c.queue);
        let size = item.data.len();
        while !q.is_empty()
            && (q.len() >= self.backlog
                || c.queued_bytes.load(Ordering::Relaxed) + size > MAX_QUEUED_BYTES)
        {
            if let Some(old) = q.pop_front() {
                c.queued_bytes.fetch_sub(old.data.len(), Ordering::Relaxed);
            }
            c.dropped.fetch_add(1, Ordering::Relaxed);
            self.dropped.fetch_add(1, Ordering::Relaxed);
            if let Some(s) = &self.stats {
                s.count(STATS_TOPIC, Event::Dropped, 0);
            }
        }
        c.queued_bytes.fetch_add(size, Ordering::Relaxed);
        q.push_back(item);
        drop(q);
        c.wake.notify_one();
    }

    /// Clients connected now.
    pub fn clients(&self) -> usize {
        lock(&self.clients).len()
    }

    /// Messages dropped for slow clients, all clients together.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Messages written to clients.
    pub fn sent(&self) -> u64 {
        self.sent.load(Ordering::Relaxed)
    }

    /// Clients that completed the handshake since the start.
    pub fn served(&self) -> u64 {
        self.served.load(Ordering::Relaxed)
    }

    fn subscribe(&self, c: &Client, subscription: u32, channel: Channel) {
        lock(&c.subscriptions).insert(channel, subscription);
        // After the subscription is in place: anything published from now on reaches the client
        // too, and the snapshot is at least as new as anything published before.
        for m in (self.snapshot)(channel) {
            self.enqueue(
                c,
                Queued {
                    subscription,
                    log_time_ns: m.log_time_ns,
                    data: Arc::new(m.data),
                },
            );
        }
    }
}

/// Accepts clients on `listener` until `shutdown`.
pub async fn serve(hub: Arc<Hub>, listener: TcpListener, shutdown: CancellationToken) {
    loop {
        let accepted = tokio::select! {
            _ = shutdown.cancelled() => return,
            a = listener.accept() => a,
        };
        match accepted {
            Ok((stream, peer)) => {
                let hub = hub.clone();
                let shutdown = shutdown.clone();
                tokio::spawn(async move {
                    if let Err(e) = serve_client(hub, stream, peer, shutdown).await {
                        tracing::info!(%peer, error = %e, "Foxglove client ended");
                    }
                });
            }
            Err(e) => {
                tracing::warn!(error = %e, "Foxglove listener: accept failed");
                tokio::time::sleep(std::time::Duration::from_millis(100)).await;
            }
        }
    }
}

/// Accepts the handshake only for clients that offer the Foxglove subprotocol.
#[allow(clippy::result_large_err)]
fn negotiate(req: &Request, mut resp: Response) -> Result<Response, ErrorResponse> {
    let offered = req
        .headers()
        .get_all("Sec-WebSocket-Protocol")
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(',').map(str::trim))
        .any(|p| p == SUBPROTOCOL);
    if !offered {
        let mut err = ErrorResponse::new(Some(format!(
            "this server speaks the WebSocket subprotocol {SUBPROTOCOL} only"
        )));
        *err.status_mut() = StatusCode::BAD_REQUEST;
        return Err(err);
    }
    resp.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        HeaderValue::from_static(SUBPROTOCOL),
    );
    Ok(resp)
}

fn status(level: u8, message: &str) -> Message {
    Message::Text(
        json!({"op": "status", "level": level, "message": message})
            .to_string()
            .into(),
    )
}

async fn serve_client(
    hub: Arc<Hub>,
    stream: TcpStream,
    peer: SocketAddr,
    shutdown: CancellationToken,
) -> anyhow::Result<()> {
    let _ = stream.set_nodelay(true);
    let ws = tokio_tungstenite::accept_hdr_async(stream, negotiate).await?;
    let (mut tx, mut rx) = ws.split();
    let info = json!({
        "op": "serverInfo",
        "name": "egovox viewer",
        "capabilities": [],
        "supportedEncodings": [],
        "metadata": {},
        "sessionId": format!("{}", egovox_bus::wall_clock_ns()),
    });
    tx.send(Message::Text(info.to_string().into())).await?;
    tx.send(Message::Text(hub.advertise.clone().into())).await?;
    let id = hub.next_client.fetch_add(1, Ordering::Relaxed);
    let client = Arc::new(Client {
        peer,
        subscriptions: Mutex::new(HashMap::new()),
        queue: Mutex::new(VecDeque::new()),
        queued_bytes: std::sync::atomic::AtomicUsize::new(0),
        wake: Notify::new(),
        dropped: AtomicU64::new(0),
    });
    lock(&hub.clients).insert(id, client.clone());
    hub.served.fetch_add(1, Ordering::Relaxed);
    tracing::info!(%peer, "Foxglove client connected");
    let result = client_loop(&hub, &client, &mut tx, &mut rx, &shutdown).await;
    lock(&hub.clients).remove(&id);
    tracing::info!(
        peer = %client.peer,
        dropped = client.dropped.load(Ordering::Relaxed),
        "Foxglove client disconnected"
    );
    result
}

async fn client_loop<S, R>(
    hub: &Hub,
    client: &Client,
    tx: &mut S,
    rx: &mut R,
    shutdown: &CancellationToken,
) -> anyhow::Result<()>
where
    S: futures_util::Sink<Message, Error = tokio_tungstenite::tungstenite::Error> + Unpin,
    R: futures_util::Stream<Item = Result<Message, tokio_tungstenite::tungstenite::Error>> + Unpin,
{
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => {
                let _ = tx.send(Message::Close(None)).await;
                return Ok(());
            }
            incoming = rx.next() => match incoming {
                None => return Ok(()),
                Some(Err(e)) => return Err(e.into()),
                Some(Ok(Message::Text(text))) => {
                    if let Some(reply) = handle_control(hub, client, text.as_str()) {
                        tx.send(reply).await?;
                    }
                }
                Some(Ok(Message::Close(_))) => return Ok(()),
                Some(Ok(Message::Binary(_))) => {
                    tx.send(status(1, "client publishing is not supported")).await?;
                }
                Some(Ok(_)) => {} // pings are answered by the library
            },
            _ = client.wake.notified() => {
                loop {
                    let batch: Vec<Queued> = {
                        let mut q = lock(&client.queue);
                        let batch: Vec<Queued> = q.drain(..).collect();
                        let bytes: usize = batch.iter().map(|q| q.data.len()).sum();
                        client.queued_bytes.fetch_sub(bytes, Ordering::Relaxed);
                        batch
                    };
                    if batch.is_empty() {
                        break;
                    }
                    for q in batch {
                        let mut frame = Vec::with_capacity(13 + q.data.len());
                        frame.push(OP_MESSAGE_DATA);
                        frame.extend_from_slice(&q.subscription.to_le_bytes());
                        frame.extend_from_slice(&q.log_time_ns.to_le_bytes());
                        frame.extend_from_slice(&q.data);
                        tx.feed(Message::Binary(frame.into())).await?;
                        hub.sent.fetch_add(1, Ordering::Relaxed);
                    }
                    tx.flush().await?;
                }
            }
        }
    }
}

#[derive(serde::Deserialize)]
struct Subscription {
    id: u32,
    #[serde(rename = "channelId")]
    channel_id: u32,
}

/// Handles one JSON control message; returns a status reply for what it could not do.
fn handle_control(hub: &Hub, client: &Client, text: &str) -> Option<Message> {
    let v: serde_json::Value = match serde_json::from_str(text) {
        Ok(v) => v,
        Err(e) => return Some(status(2, &format!("malformed JSON message: {e}"))),
    };
    match v.get("op").and_then(|o| o.as_str()) {
        Some("subscribe") => {
            let subs: Vec<Subscription> =
                match serde_json::from_value(v.get("subscriptions").cloned().unwrap_or_default()) {
                    Ok(s) => s,
                    Err(e) => return Some(status(2, &format!("malformed subscribe: {e}"))),
                };
            let mut unknown = Vec::new();
            for s in subs {
                match channel_of_id(s.channel_id) {
                    Some(c) => hub.subscribe(client, s.id, c),
                    None => unknown.push(s.channel_id.to_string()),
                }
            }
            (!unknown.is_empty())
                .then(|| status(2, &format!("unknown channel ids: {}", unknown.join(", "))))
        }
        Some("unsubscribe") => {
            let ids: Vec<u32> = v
                .get("subscriptionIds")
                .and_then(|i| serde_json::from_value(i.clone()).ok())
                .unwrap_or_default();
            lock(&client.subscriptions).retain(|_, sub| !ids.contains(sub));
            let mut q = lock(&client.queue);
            q.retain(|item| {
                let keep = !ids.contains(&item.subscription);
                if !keep {
                    client
                        .queued_bytes
                        .fetch_sub(item.data.len(), Ordering::Relaxed);
                }
                keep
            });
            None
        }
        Some(op) => Some(status(1, &format!("operation {op} is not supported"))),
        None => Some(status(2, "message without op")),
    }
}
