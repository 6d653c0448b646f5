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

/// Cumulative histogram of latencies in milliseconds over log-spaced buckets (16 per octave,
/// 4.4 % wide, from 1 µs to about 30 min). Fixed size however many samples it holds, so a node can
/// keep one for its whole life; the difference of two snapshots is the histogram of the samples
/// in between ([`LatencyHistogram::since`]), which is how a soak gets per-window percentiles.
#[derive(Debug, Clone, PartialEq)]
pub struct LatencyHistogram {
    counts: Vec<u64>,
    total: u64,
    sum_ms: f64,
    max_ms: f64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self {
            counts: vec![0; Self::BUCKETS],
            total: 0,
            sum_ms: 0.0,
            max_ms: 0.0,
        }
    }
}

impl LatencyHistogram {
    const PER_OCTAVE: f64 = 16.0;
    /// Lower edge of bucket 1 (bucket 0 holds everything below, zero included).
    const MIN_MS: f64 = 1e-3;
    const BUCKETS: usize = 512;

    /// Bucket of a sample; non-finite and negative samples count as 0.
    fn bucket(ms: f64) -> usize {
        if ms.is_nan() || ms < Self::MIN_MS {
            return 0;
        }
        let b = 1.0 + ((ms / Self::MIN_MS).log2() * Self::PER_OCTAVE).floor();
        (b as usize).min(Self::BUCKETS - 1)
    }

    /// Geometric centre of a bucket, the value a percentile reports.
    fn centre(b: usize) -> f64 {
        if b == 0 {
            return 0.0;
        }
        Self::MIN_MS * ((b as f64 - 0.5) / Self::PER_OCTAVE).exp2()
    }

    /// Adds one sample (milliseconds).
    pub fn record(&mut self, ms: f64) {
        let ms = if ms.is_finite() { ms.max(0.0) } else { 0.0 };
        self.counts[Self::bucket(ms)] += 1;
        self.total += 1;
        self.sum_ms += ms;
        self.max_ms = self.max_ms.max(ms);
    }

    /// Number of samples.
    pub fn count(&self) -> u64 {
        self.total
    }

    /// Mean of the samples (0 when empty).
    pub fn mean_ms(&self) -> f64 {
        if self.total == 0 {
            0.0
        } else {
            self.sum_ms / self.total as f64
        }
    }

    /// Largest sample: exact for a histogram that was recorded into, the upper edge of the
    /// highest non-empty bucket for a difference ([`Self::since`]).
    pub fn max_ms(&self) -> f64 {
        self.max_ms
    }

    /// The `q` quantile (0..=1), within one bucket (4.4 %); never above the maximum.
    pub fn quantile(&self, q: f64) -> f64 {
        if self.total == 0 {
            return 0.0;
        }
        // The sample of rank ceil(q * n) (at least 1), as nearest-rank percentiles are defined.
        let rank = ((q.clamp(0.0, 1.0) * self.total as f64).ceil() as u64).max(1);
        if rank >= self.total {
            return self.max_ms;
        }
        let mut seen = 0u64;
        for (b, &c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                return Self::centre(b).min(self.max_ms);
            }
        }
        self.max_ms
    }

    /// The samples recorded after `earlier` (a snapshot of this same histogram).
    pub fn since(&self, earlier: &LatencyHistogram) -> LatencyHistogram {
        let counts: Vec<u64> = self
            .counts
            .iter()
            .zip(&earlier.counts)
            .map(|(a, b)| a.saturating_sub(*b))
            .collect();
        let top = counts.iter().rposition(|&c| c > 0);
        let max_ms = match top {
            None => 0.0,
            Some(0) => 0.0,
            Some(b) => (Self::MIN_MS * (b as f64 / Self::PER_OCTAVE).exp2()).min(self.max_ms),
        };
        LatencyHistogram {
            total: counts.iter().sum(),
            counts,
            sum_ms: (self.sum_ms - earlier.sum_ms).max(0.0),
            max_ms,
        }
    }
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
    /// Every latency since the node started (never drained).
    latency_total: Mutex<LatencyHistogram>,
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
            latency_total: Mutex::new(LatencyHistogram::default()),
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
        let ms = d.as_secs_f64() * 1e3;
        {
            let mut l = self.latencies_ms.lock().unwrap_or_else(|p| p.into_inner());
            if l.len() < 100_000 {
                l.push(ms);
            }
        }
        self.latency_total
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .record(ms);
    }

    /// Every processing latency since the node started.
    pub fn latency_histogram(&self) -> LatencyHistogram {
        self.latency_total
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    /// Counters of every topic this node has seen.
    pub fn topics(&self) -> BTreeMap<String, TopicCounters> {
        self.topics
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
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

    /// A payload on `topic` that did not decode: counted as a decode error, with a warning at
    /// most once a second per topic (naming the node, the size and the error).
    pub fn decode_failed(&self, topic: &str, bytes: usize, error: &dyn std::fmt::Display) {
        self.count(topic, Event::DecodeError, 0);
        if let Some(suppressed) = self.should_warn(&format!("decode:{topic}")) {
            tracing::warn!(node = %self.node(), topic, bytes, suppressed, %error, "malformed payload dropped");
        }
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
    fn histogram_quantiles_and_windows() {
        let mut h = LatencyHistogram::default();
        assert_eq!((h.quantile(0.5), h.max_ms(), h.mean_ms()), (0.0, 0.0, 0.0));
        for ms in 1..=1000 {
            h.record(ms as f64);
        }
        // Within a bucket (4.4 %) of the exact nearest-rank values.
        for (q, exact) in [(0.5, 500.0), (0.99, 990.0), (0.01, 10.0)] {
            let got = h.quantile(q);
            assert!((got / exact - 1.0).abs() < 0.045, "q {q}: {got} vs {exact}");
        }
        assert_eq!(h.quantile(1.0), 1000.0);
        assert_eq!(h.max_ms(), 1000.0);
        assert!((h.mean_ms() - 500.5).abs() < 1e-9);
        // Zero, negative and non-finite samples land in the first bucket.
        h.record(0.0);
        h.record(-3.0);
        h.record(f64::NAN);
        assert_eq!(h.count(), 1003);

        // A window: only what came after the snapshot.
        let before = h.clone();
        for _ in 0..10 {
            h.record(5000.0);
        }
        let w = h.since(&before);
        assert_eq!(w.count(), 10);
        assert!((w.quantile(0.5) / 5000.0 - 1.0).abs() < 0.045);
        assert!(w.max_ms() >= 5000.0 * 0.95 && w.max_ms() <= 5000.0);
        assert!((w.mean_ms() - 5000.0).abs() < 1e-6);
        assert_eq!(h.since(&h).count(), 0);
        // The top bucket holds everything beyond its edge.
        h.record(1e12);
        assert_eq!(h.max_ms(), 1e12);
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
