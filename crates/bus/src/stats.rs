//! Per-node counters and latency, published once a second as `egovox.v1.NodeStatus`.

use std::collections::BTreeMap;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use egovox_proto::v1;

/// Cumulative counters of one topic as seen by one node.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct TopicCounters {
    pub received: u64,
    pub published: u64,
    pub dropped: u64,
    pub decode_errors: u64,
    pub rejected: u64,
    pub bytes: u64,
}

/// What happened to a message, for [`NodeStats::count`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Event {
    Received,
    Published,
    /// Lost in a latest-wins queue.
    Dropped,
    DecodeError,
    /// Decoded but failed validation.
    Rejected,
}

/// Thread-safe statistics of one node. Cheap to update from zenoh callbacks.
#[derive(Debug)]
pub struct NodeStats {
    node: String,
    started: Instant,
    received: AtomicU64,
    published: AtomicU64,
    dropped: AtomicU64,
    decode_errors: AtomicU64,
    rejected: AtomicU64,
    topics: Mutex<BTreeMap<String, TopicCounters>>,
    latencies_ms: Mutex<Vec<f64>>,
    last_warn: Mutex<BTreeMap<String, (Instant, u64)>>,
    /// Node-specific counters, published as `NodeStatus.detail` (`key=value`, comma-separated).
    detail: Mutex<BTreeMap<String, u64>>,
}

impl NodeStats {
    /// Fresh counters for `node`.
    pub fn new(node: &str) -> Self {
        Self {
            node: node.to_string(),
            started: Instant::now(),
            received: AtomicU64::new(0),
            published: AtomicU64::new(0),
            dropped: AtomicU64::new(0),
            decode_errors: AtomicU64::new(0),
            rejected: AtomicU64::new(0),
            topics: Mutex::new(BTreeMap::new()),
            latencies_ms: Mutex::new(Vec::new()),
            last_warn: Mutex::new(BTreeMap::new()),
            detail: Mutex::new(BTreeMap::new()),
        }
    }

    /// Name of the node these statistics belong to.
    pub fn node(&self) -> &str {
        &self.node
    }

    /// Counts one event on `topic` (a key suffix), with the payload size for received/published.
    pub fn count(&self, topic: &str, event: Event, bytes: usize) {
        let total = match event {
            Event::Received => &self.received,
            Event::Published => &self.published,
            Event::Dropped => &self.dropped,
            Event::DecodeError => &self.decode_errors,
            Event::Rejected => &self.rejected,
        };
        total.fetch_add(1, Ordering::Relaxed);
        let mut topics = self.topics.lock().unwrap_or_else(|p| p.into_inner());
        let t = topics.entry(topic.to_string()).or_default();
        match event {
            Event::Received => t.received += 1,
            Event::Published => t.published += 1,
            Event::Dropped => t.dropped += 1,
            Event::DecodeError => t.decode_errors += 1,
            Event::Rejected => t.rejected += 1,
        }
        if matches!(event, Event::Received | Event::Published) {
            t.bytes += bytes as u64;
        }
    }

    /// Records how long processing one input took.
    pub fn record_latency(&self, d: Duration) {
        let mut l = self.latencies_ms.lock().unwrap_or_else(|p| p.into_inner());
        if l.len() < 100_000 {
            l.push(d.as_secs_f64() * 1e3);
        }
    }

    /// Counters of one topic.
    pub fn topic(&self, topic: &str) -> TopicCounters {
        let topics = self.topics.lock().unwrap_or_else(|p| p.into_inner());
        topics.get(topic).copied().unwrap_or_default()
    }

    /// Messages dropped on the topics `which` accepts.
    pub fn dropped_on(&self, which: impl Fn(&str) -> bool) -> u64 {
        let topics = self.topics.lock().unwrap_or_else(|p| p.into_inner());
        topics
            .iter()
            .filter(|(t, _)| which(t))
            .map(|(_, c)| c.dropped)
            .sum()
    }

    /// Adds `n` to the node-specific counter `key` (e.g. the tracker's `missed_snippets`),
    /// published in `NodeStatus.detail` as `key=value` pairs.
    pub fn add_detail(&self, key: &str, n: u64) {
        *self
            .detail
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .entry(key.to_string())
            .or_default() += n;
    }

    /// A node-specific counter (0 when never added to).
    pub fn detail(&self, key: &str) -> u64 {
        let d = self.detail.lock().unwrap_or_else(|p| p.into_inner());
        d.get(key).copied().unwrap_or(0)
    }

    /// Totals (received, published, dropped, decode errors, rejected).
    pub fn totals(&self) -> [u64; 5] {
        [
            self.received.load(Ordering::Relaxed),
            self.published.load(Ordering::Relaxed),
            self.dropped.load(Ordering::Relaxed),
            self.decode_errors.load(Ordering::Relaxed),
            self.rejected.load(Ordering::Relaxed),
        ]
    }

    /// Returns true at most once a second per `key`, with how many calls were suppressed since.
    /// Used to rate-limit warnings about bad input so a flood cannot drown the log.
    pub fn should_warn(&self, key: &str) -> Option<u64> {
        let now = Instant::now();
        let mut w = self.last_warn.lock().unwrap_or_else(|p| p.into_inner());
        match w.get_mut(key) {
            Some((last, suppressed)) if now.duration_since(*last) < Duration::from_secs(1) => {
                *suppressed += 1;
                None
            }
            Some((last, suppressed)) => {
                let n = *suppressed;
                *last = now;
                *suppressed = 0;
                Some(n)
            }
            None => {
                w.insert(key.to_string(), (now, 0));
                Some(0)
            }
        }
    }

    /// Snapshot as a NodeStatus message; drains the latency samples of the last interval.
    pub fn snapshot(&self, state: v1::NodeState, seq: u64) -> v1::NodeStatus {
        let mut lat =
            std::mem::take(&mut *self.latencies_ms.lock().unwrap_or_else(|p| p.into_inner()));
        lat.sort_by(f64::total_cmp);
        let pct = |q: f64| -> f64 {
            if lat.is_empty() {
                0.0
            } else {
                lat[((lat.len() - 1) as f64 * q).round() as usize]
            }
        };
        let [received, published, dropped, decode_errors, rejected] = self.totals();
        let topics = self.topics.lock().unwrap_or_else(|p| p.into_inner());
        v1::NodeStatus {
            header: Some(v1::Header {
                stamp_ns: crate::wall_clock_ns(),
                seq,
                recording_id: String::new(),
            }),
            node: self.node.clone(),
            state: state as i32,
            received,
            published,
            dropped,
            decode_errors,
            rejected,
            latency_p50_ms: pct(0.5),
            latency_p99_ms: pct(0.99),
            latency_max_ms: lat.last().copied().unwrap_or(0.0),
            uptime_s: self.started.elapsed().as_secs_f64(),
            topics: topics
                .iter()
                .map(|(k, c)| v1::TopicStats {
                    key: k.clone(),
                    received: c.received,
                    published: c.published,
                    dropped: c.dropped,
                    decode_errors: c.decode_errors,
                    rejected: c.rejected,
                    bytes: c.bytes,
                })
                .collect(),
            detail: {
                let d = self.detail.lock().unwrap_or_else(|p| p.into_inner());
                d.iter()
                    .map(|(k, v)| format!("{k}={v}"))
                    .collect::<Vec<_>>()
                    .join(",")
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_and_percentiles() {
        let s = NodeStats::new("n");
        s.count("a", Event::Received, 10);
        s.count("a", Event::Received, 5);
        s.count("a", Event::DecodeError, 0);
        s.count("b", Event::Published, 7);
        for ms in 1..=100 {
            s.record_latency(Duration::from_millis(ms));
        }
        let snap = s.snapshot(v1::NodeState::Running, 0);
        assert_eq!(
            (snap.received, snap.published, snap.decode_errors),
            (2, 1, 1)
        );
        assert_eq!(s.topic("a").bytes, 15);
        assert!(
            (snap.latency_p50_ms - 50.0).abs() <= 1.0,
            "{}",
            snap.latency_p50_ms
        );
        assert!((snap.latency_p99_ms - 99.0).abs() <= 1.0);
        assert!((snap.latency_max_ms - 100.0).abs() < 1e-6);
        // Drained: the next interval starts empty.
        assert_eq!(s.snapshot(v1::NodeState::Running, 1).latency_max_ms, 0.0);
    }

    #[test]
    fn warnings_are_rate_limited() {
        let s = NodeStats::new("n");
        assert_eq!(s.should_warn("k"), Some(0));
        assert_eq!(s.should_warn("k"), None);
        assert_eq!(s.should_warn("k"), None);
        assert_eq!(s.should_warn("other"), Some(0));
    }
}
