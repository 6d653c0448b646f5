//! A node's merged, ordered input queue.
//!
//! Every subscription of a node feeds one queue, so inputs keep the order zenoh delivered them in.
//! Payloads are decoded in the zenoh callback; failures are counted and logged there and never
//! reach the node. Each inbox also follows the replayer's clock: when a tick reaches the front of
//! the queue, every input before it has been processed, so the inbox publishes the node's
//! progress mark itself (lockstep pacing needs nothing from the node's code).
//!
//! Chains: a node that consumes another node's outputs follows that node's relayed clock
//! ([`NodeContext::inbox_following`]) instead of the replayer's, and a node with consumers
//! relays the ticks it reaches ([`Inbox::relay_clock`]). A relayed tick leaves after the outputs
//! of every input before it, so a downstream progress mark (and end of stream) covers them too.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use egovox_proto::{Named, topics, v1};
use zenoh::bytes::ZBytes;

use crate::{BusError, Event, Meta, NodeContext, Pace, Qos, Queue, zerr};

/// One decoded input with where and when it came from.
#[derive(Debug, Clone)]
pub struct Received<E> {
    /// Topic suffix (key without the namespace).
    pub topic: String,
    /// Log time from the attachment, when the publisher set one.
    pub log_time_ns: Option<u64>,
    pub value: E,
}

/// An undecoded sample, for nodes that forward bytes (the recorder).
#[derive(Debug, Clone)]
pub struct RawSample {
    pub topic: String,
    /// Protobuf message name from the zenoh encoding's schema, if any.
    pub message_type: Option<String>,
    pub log_time_ns: Option<u64>,
    pub payload: ZBytes,
}

/// What `Inbox::next` yields.
#[derive(Debug)]
pub enum Input<E> {
    Message(Received<E>),
    /// The replayer reached the end of its recording; progress for it is already reported.
    EndOfStream(v1::ReplayClock),
}

enum Item<E> {
    Msg {
        sub: usize,
        received: Received<E>,
    },
    /// A tick of clock source `sub` (the first subscriptions are the clocks).
    Tick {
        sub: usize,
        clock: v1::ReplayClock,
    },
}

struct Shared<E> {
    queue: Mutex<VecDeque<Item<E>>>,
    per_sub: Mutex<Vec<usize>>,
    notify: tokio::sync::Notify,
}

impl<E> Shared<E> {
    fn push(
        &self,
        sub: usize,
        item: Item<E>,
        queue: Queue,
        ctx_stats: &crate::NodeStats,
        topic: &str,
    ) {
        let mut q = self.queue.lock().unwrap_or_else(|p| p.into_inner());
        let mut counts = self.per_sub.lock().unwrap_or_else(|p| p.into_inner());
        if let Queue::LatestWins(cap) = queue
            && counts[sub] >= cap.max(1)
        {
            // Drop this subscription's oldest queued item.
            let pos = q.iter().position(|it| match it {
                Item::Msg { sub: s, .. } | Item::Tick { sub: s, .. } => *s == sub,
            });
            if let Some(pos) = pos {
                q.remove(pos);
                counts[sub] -= 1;
                ctx_stats.count(topic, Event::Dropped, 0);
            }
        }
        counts[sub] += 1;
        q.push_back(item);
        drop(counts);
        drop(q);
        self.notify.notify_one();
    }

    fn pop(&self) -> Option<Item<E>> {
        let mut q = self.queue.lock().unwrap_or_else(|p| p.into_inner());
        let item = q.pop_front()?;
        let sub = match &item {
            Item::Msg { sub, .. } | Item::Tick { sub, .. } => *sub,
        };
        let mut counts = self.per_sub.lock().unwrap_or_else(|p| p.into_inner());
        counts[sub] = counts[sub].saturating_sub(1);
        Some(item)
    }
}

/// The merged input queue of one node. The first subscriptions are its clock sources (the
/// replayer's clock, or the clocks relayed by the nodes it follows).
pub struct Inbox<E> {
    ctx: NodeContext,
    shared: Arc<Shared<E>>,
    subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    processing_since: Option<Instant>,
    messages: u64,
    relay: Option<crate::Publisher<v1::ReplayClock>>,
    /// Latest tick reached of each clock source (the first subscriptions).
    clocks: Vec<Option<v1::ReplayClock>>,
    /// The end of stream reached but not yet relayed: it goes out once the node has handled it
    /// (its next `next()`, `finish()`, or when the inbox is dropped), after its final outputs.
    pending_eos: Option<v1::ReplayClock>,
}

impl<E: Send + 'static> Inbox<E> {
    pub(crate) async fn new(ctx: NodeContext, clock_topics: &[String]) -> Result<Self, BusError> {
        let shared = Arc::new(Shared {
            queue: Mutex::new(VecDeque::new()),
            per_sub: Mutex::new(Vec::new()),
            notify: tokio::sync::Notify::new(),
        });
        let mut inbox = Self {
            ctx,
            shared,
            subscribers: Vec::new(),
            processing_since: None,
            messages: 0,
            relay: None,
            clocks: vec![None; clock_topics.len()],
            pending_eos: None,
        };
        // Ticks are never dropped in lockstep; in realtime only the newest one matters.
        let clock_queue = match inbox.ctx.pace() {
            Pace::Lockstep => Queue::Fifo,
            Pace::Realtime => Queue::LatestWins(1),
        };
        for (k, topic) in clock_topics.iter().enumerate() {
            inbox
                .add_subscription(topic, clock_queue, move |_topic, _meta, payload| {
                    prost::Message::decode(payload)
                        .map(|clock| Item::Tick { sub: k, clock })
                        .map_err(|e| e.to_string())
                })
                .await?;
        }
        Ok(inbox)
    }

    /// Subscribes to `{ns}/{pattern}` (zenoh wildcards allowed) with the node's pace QoS, decoding
    /// each sample as `M` and wrapping it with `wrap`.
    pub async fn subscribe<M: Named>(
        &mut self,
        pattern: &str,
        wrap: impl Fn(M) -> E + Send + Sync + 'static,
    ) -> Result<(), BusError> {
        let queue = Qos::for_pace(self.ctx.pace()).queue;
        self.subscribe_with(pattern, queue, wrap).await
    }

    /// Like [`Inbox::subscribe`] with an explicit queue policy.
    pub async fn subscribe_with<M: Named>(
        &mut self,
        pattern: &str,
        queue: Queue,
        wrap: impl Fn(M) -> E + Send + Sync + 'static,
    ) -> Result<(), BusError> {
        let sub = self.subscribers.len();
        self.add_subscription(pattern, queue, move |topic, meta, payload| {
            M::decode(payload)
                .map(|m| Item::Msg {
                    sub,
                    received: Received {
                        topic: topic.to_string(),
                        log_time_ns: meta,
                        value: wrap(m),
                    },
                })
                .map_err(|e| format!("{}: {e}", M::FULL_NAME))
        })
        .await
    }

    /// Subscribes without decoding.
    pub async fn subscribe_raw(
        &mut self,
        pattern: &str,
        queue: Queue,
        wrap: impl Fn(RawSample) -> E + Send + Sync + 'static,
    ) -> Result<(), BusError> {
        let sub = self.subscribers.len();
        let key = self.ctx.bus().key(pattern);
        let shared = self.shared.clone();
        let stats = self.ctx.stats().clone();
        let bus = self.ctx.bus().clone();
        self.per_sub_push();
        let session = bus.session().clone();
        let subscriber = session
            .declare_subscriber(key.clone())
            .callback(move |sample| {
                let topic = bus.suffix(sample.key_expr().as_str()).to_string();
                stats.count(&topic, Event::Received, sample.payload().len());
                // Display form is `application/protobuf;egovox.v1.CameraFrame`.
                let message_type = sample
                    .encoding()
                    .to_string()
                    .split_once(';')
                    .map(|(_, schema)| schema.to_string());
                let log_time_ns = sample
                    .attachment()
                    .and_then(|a| Meta::decode(&a.to_bytes()));
                let raw = RawSample {
                    topic: topic.clone(),
                    message_type,
                    log_time_ns: log_time_ns.map(|m| m.log_time_ns),
                    payload: sample.payload().clone(),
                };
                let item = Item::Msg {
                    sub,
                    received: Received {
                        topic: topic.clone(),
                        log_time_ns: raw.log_time_ns,
                        value: wrap(raw),
                    },
                };
                shared.push(sub, item, queue, &stats, &topic);
            })
            .await
            .map_err(zerr(format!("declare subscriber {key}")))?;
        self.subscribers.push(subscriber);
        Ok(())
    }

    fn per_sub_push(&self) {
        self.shared
            .per_sub
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push(0);
    }

    async fn add_subscription(
        &mut self,
        pattern: &str,
        queue: Queue,
        decode: impl Fn(&str, Option<u64>, &[u8]) -> Result<Item<E>, String> + Send + Sync + 'static,
    ) -> Result<(), BusError> {
        let sub = self.subscribers.len();
        let key = self.ctx.bus().key(pattern);
        let shared = self.shared.clone();
        let stats = self.ctx.stats().clone();
        let bus = self.ctx.bus().clone();
        self.per_sub_push();
        let session = bus.session().clone();
        let subscriber = session
            .declare_subscriber(key.clone())
            .callback(move |sample| {
                let topic = bus.suffix(sample.key_expr().as_str());
                let payload = sample.payload().to_bytes();
                stats.count(topic, Event::Received, payload.len());
                let meta = sample
                    .attachment()
                    .and_then(|a| Meta::decode(&a.to_bytes()))
                    .map(|m| m.log_time_ns);
                match decode(topic, meta, &payload) {
                    Ok(item) => shared.push(sub, item, queue, &stats, topic),
                    Err(error) => stats.decode_failed(topic, payload.len(), &error),
                }
            })
            .await
            .map_err(zerr(format!("declare subscriber {key}")))?;
        self.subscribers.push(subscriber);
        Ok(())
    }

    /// Relays every tick this inbox reaches on `replay/clock/{node}`, for the nodes that follow
    /// this one ([`NodeContext::inbox_following`]).
    pub async fn relay_clock(&mut self) -> Result<(), BusError> {
        let topic = topics::relayed_clock_topic(self.ctx.name());
        self.relay = Some(self.ctx.publisher::<v1::ReplayClock>(&topic).await?);
        Ok(())
    }

    /// Next input in arrival order; `None` once shutdown is requested and the queue is drained.
    /// Calling it again means the previous input is fully processed (its latency is recorded).
    pub async fn next(&mut self) -> Option<Input<E>> {
        if let Some(t) = self.processing_since.take() {
            self.ctx.stats().record_latency(t.elapsed());
        }
        self.finish().await;
        loop {
            match self.shared.pop() {
                Some(Item::Msg { received, .. }) => {
                    self.messages += 1;
                    self.processing_since = Some(Instant::now());
                    return Some(Input::Message(received));
                }
                Some(Item::Tick { sub, clock }) => {
                    self.clocks[sub] = Some(clock);
                    // Progress is what every source has reached: the earliest of their ticks,
                    // and the end of stream once all of them ended.
                    let Some(reached) = self.reached() else {
                        continue;
                    };
                    if let Err(e) = self
                        .ctx
                        .report_progress(reached.log_time_ns, self.messages, reached.end_of_stream)
                        .await
                    {
                        tracing::warn!(node = %self.ctx.name(), error = %e, "progress not published");
                    }
                    if reached.end_of_stream {
                        // Relayed once the node has handled it (see `pending_eos`).
                        self.pending_eos = Some(reached.clone());
                        return Some(Input::EndOfStream(reached));
                    }
                    if let Some(relay) = &self.relay {
                        let log = reached.log_time_ns.max(0) as u64;
                        if let Err(e) = relay.put(&reached, log).await {
                            tracing::warn!(node = %self.ctx.name(), error = %e, "clock not relayed");
                        }
                    }
                }
                None => {
                    if self.ctx.is_shutdown() {
                        return None;
                    }
                    let token = self.ctx.shutdown_token().clone();
                    tokio::select! {
                        _ = self.shared.notify.notified() => {}
                        _ = token.cancelled() => {}
                    }
                }
            }
        }
    }

    /// Relays an end of stream the node has handled (call it after the node's final outputs when
    /// it stops at the end of the stream; dropping the inbox does it too).
    pub async fn finish(&mut self) {
        if let (Some(eos), Some(relay)) = (self.pending_eos.take(), &self.relay) {
            let log = eos.log_time_ns.max(0) as u64;
            if let Err(e) = relay.put(&eos, log).await {
                tracing::warn!(node = %self.ctx.name(), error = %e, "end of stream not relayed");
            }
        }
    }

    /// The earliest tick over the clock sources, once every source has ticked; end of stream
    /// only when every source has ended.
    fn reached(&self) -> Option<v1::ReplayClock> {
        let mut out: Option<v1::ReplayClock> = None;
        for c in &self.clocks {
            let c = c.as_ref()?;
            out = Some(match out {
                None => c.clone(),
                Some(o) => v1::ReplayClock {
                    header: o.header,
                    log_time_ns: o.log_time_ns.min(c.log_time_ns),
                    messages: o.messages.min(c.messages),
                    end_of_stream: o.end_of_stream && c.end_of_stream,
                },
            });
        }
        out
    }

    /// Number of inputs waiting.
    pub fn len(&self) -> usize {
        self.shared
            .queue
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .len()
    }

    /// True when nothing is waiting.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Stops receiving: undeclares every subscription. Queued inputs can still be drained.
    pub async fn close(&mut self) {
        for s in self.subscribers.drain(..) {
            if let Err(e) = s.undeclare().await {
                tracing::debug!(error = %e, "subscriber not undeclared");
            }
        }
    }
}

impl<E> Drop for Inbox<E> {
    fn drop(&mut self) {
        if let (Some(eos), Some(relay)) = (self.pending_eos.take(), &self.relay) {
            let log = eos.log_time_ns.max(0) as u64;
            if let Err(e) = relay.put_now(&eos, log) {
                tracing::warn!(node = %self.ctx.name(), error = %e, "end of stream not relayed");
            }
        }
    }
}
