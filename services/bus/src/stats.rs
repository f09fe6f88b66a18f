//! Per-stream statistics recorded by every typed subscriber: counts of what arrived and of
//! what was wrong with it, sequence gaps and reordering per publisher, one-way latency and
//! message rate over a sliding window of the last [`WINDOW`] messages.
//!
//! The subscriber's receive path only bumps counters and writes into fixed rings (no
//! allocation per message); percentiles are computed when someone asks (the monitor, ~1 Hz).

use std::sync::{
    Arc, Mutex, Weak,
    atomic::{AtomicU64, Ordering},
};

use teleop_msgs::v1;

use crate::clock::now_ns;
use crate::keys::{Site, site_of};

/// Messages kept for latency and rate figures.
pub const WINDOW: usize = 1024;

/// p50 / p99 / max of a set of samples (ms), as the contract's `LatencySummary`.
#[must_use]
pub fn summarize_ms(samples_ns: &mut [i64]) -> v1::LatencySummary {
    if samples_ns.is_empty() {
        return v1::LatencySummary::default();
    }
    samples_ns.sort_unstable();
    let n = samples_ns.len();
    let pick = |q: f64| {
        // Nearest-rank percentile: the smallest sample with at least q of the data below or at it.
        let rank = ((q * n as f64).ceil() as usize).clamp(1, n);
        samples_ns[rank - 1] as f64 / 1e6
    };
    v1::LatencySummary {
        p50_ms: pick(0.50),
        p99_ms: pick(0.99),
        max_ms: samples_ns[n - 1] as f64 / 1e6,
        samples: n as u64,
    }
}

/// Counters that the receive path bumps; all monotonic.
#[derive(Debug, Default)]
pub struct Counters {
    pub received: AtomicU64,
    pub gaps: AtomicU64,
    pub reordered: AtomicU64,
    pub duplicates: AtomicU64,
    pub decode_errors: AtomicU64,
    pub oversized: AtomicU64,
    pub header_errors: AtomicU64,
    pub queue_dropped: AtomicU64,
    /// A publisher started again from sequence 1 (restart), or jumped back far.
    pub restarts: AtomicU64,
}

impl Counters {
    fn get(c: &AtomicU64) -> u64 {
        c.load(Ordering::Relaxed)
    }

    /// Messages that were rejected before delivery (any reason).
    #[must_use]
    pub fn rejected(&self) -> u64 {
        Self::get(&self.decode_errors) + Self::get(&self.oversized) + Self::get(&self.header_errors)
    }
}

/// How a sequence number relates to what the same publisher sent before.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SeqVerdict {
    InOrder,
    /// `n` sequence numbers were skipped.
    Gap(u64),
    /// Older than the newest seen: it arrives after a later one (counted as a gap before).
    Reordered,
    Duplicate,
    /// The publisher restarted (sequence went back to the start, or far back).
    Restart,
}

/// Sequence numbers further back than this are a restart, not reordering.
const REORDER_HORIZON: u64 = 4096;

/// Newest sequence number per publisher (source id), with a bitmap of the 64 before it so
/// that late duplicates are told apart from late originals (as in anti-replay windows).
/// Publishers are few; a linear scan is fine.
#[derive(Debug, Default)]
pub struct SeqTracker {
    sources: Vec<SourceSeq>,
}

#[derive(Debug)]
struct SourceSeq {
    source: String,
    newest: u64,
    /// Bit i set: `newest - 1 - i` was received.
    seen_before: u64,
}

impl SeqTracker {
    pub fn observe(&mut self, source: &str, seq: u64) -> SeqVerdict {
        let Some(entry) = self.sources.iter_mut().find(|s| s.source == source) else {
            self.sources.push(SourceSeq { source: source.to_owned(), newest: seq, seen_before: 0 });
            return SeqVerdict::InOrder;
        };
        let newest = entry.newest;
        if seq > newest {
            let shift = seq - newest;
            entry.seen_before = if shift >= 64 { 0 } else { (entry.seen_before << shift) | (1 << (shift - 1)) };
            entry.newest = seq;
            return if shift == 1 { SeqVerdict::InOrder } else { SeqVerdict::Gap(shift - 1) };
        }
        if seq == newest {
            return SeqVerdict::Duplicate;
        }
        let back = newest - seq;
        if seq == 1 || back > REORDER_HORIZON {
            *entry = SourceSeq { source: entry.source.clone(), newest: seq, seen_before: 0 };
            return SeqVerdict::Restart;
        }
        if back <= 64 {
            let bit = 1u64 << (back - 1);
            if entry.seen_before & bit != 0 {
                return SeqVerdict::Duplicate;
            }
            entry.seen_before |= bit;
        }
        SeqVerdict::Reordered
    }
}

#[derive(Debug)]
struct Window {
    latency_ns: Box<[i64; WINDOW]>,
    arrival_ns: Box<[i64; WINDOW]>,
    len: usize,
    head: usize,
    last_arrival_ns: i64,
    seq: SeqTracker,
}

impl Window {
    fn new() -> Self {
        Self {
            latency_ns: Box::new([0; WINDOW]),
            arrival_ns: Box::new([0; WINDOW]),
            len: 0,
            head: 0,
            last_arrival_ns: 0,
            seq: SeqTracker::default(),
        }
    }

    fn push(&mut self, arrival_ns: i64, latency_ns: i64) {
        self.latency_ns[self.head] = latency_ns;
        self.arrival_ns[self.head] = arrival_ns;
        self.head = (self.head + 1) % WINDOW;
        self.len = (self.len + 1).min(WINDOW);
        self.last_arrival_ns = arrival_ns;
    }

    fn oldest_arrival(&self) -> i64 {
        let idx = (self.head + WINDOW - self.len) % WINDOW;
        self.arrival_ns[idx]
    }
}

/// Statistics of one subscription. Shared between its receive path and the registry.
#[derive(Debug)]
pub struct StreamStats {
    key: String,
    source_site: Option<Site>,
    stale_after_ns: Option<i64>,
    pub counters: Counters,
    window: Mutex<Window>,
}

impl StreamStats {
    #[must_use]
    pub fn new(key: String, stale_after_ns: Option<i64>) -> Self {
        let source_site = site_of(&key);
        Self { key, source_site, stale_after_ns, counters: Counters::default(), window: Mutex::new(Window::new()) }
    }

    #[must_use]
    pub fn key(&self) -> &str {
        &self.key
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Window> {
        self.window.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Records one well-formed message; returns how its sequence number relates to its
    /// publisher's previous one. Duplicates are not delivered by the caller.
    pub fn record(&self, source: &str, seq: u64, arrival_ns: i64, latency_ns: i64) -> SeqVerdict {
        let mut w = self.lock();
        let verdict = w.seq.observe(source, seq);
        match verdict {
            SeqVerdict::InOrder => {}
            SeqVerdict::Gap(n) => {
                self.counters.gaps.fetch_add(n, Ordering::Relaxed);
            }
            SeqVerdict::Reordered => {
                self.counters.reordered.fetch_add(1, Ordering::Relaxed);
                // It was counted missing when its successor arrived; it is not lost after all.
                let _ = self.counters.gaps.fetch_update(Ordering::Relaxed, Ordering::Relaxed, |g| g.checked_sub(1));
            }
            SeqVerdict::Duplicate => {
                self.counters.duplicates.fetch_add(1, Ordering::Relaxed);
                return verdict;
            }
            SeqVerdict::Restart => {
                self.counters.restarts.fetch_add(1, Ordering::Relaxed);
            }
        }
        self.counters.received.fetch_add(1, Ordering::Relaxed);
        w.push(arrival_ns, latency_ns);
        verdict
    }

    /// Seconds since the last message, `None` if none arrived yet.
    #[must_use]
    pub fn age_s(&self) -> Option<f64> {
        let w = self.lock();
        (w.len > 0).then(|| (now_ns() - w.last_arrival_ns) as f64 / 1e9)
    }

    /// The contract's view of these statistics.
    #[must_use]
    pub fn snapshot(&self) -> v1::StreamStats {
        let (mut latencies, rate_hz, age_s) = {
            let w = self.lock();
            let mut lat = Vec::with_capacity(w.len);
            for i in 0..w.len {
                lat.push(w.latency_ns[(w.head + WINDOW - 1 - i) % WINDOW]);
            }
            let span_ns = w.last_arrival_ns - w.oldest_arrival();
            let rate = if w.len >= 2 && span_ns > 0 { (w.len - 1) as f64 * 1e9 / span_ns as f64 } else { 0.0 };
            let age = if w.len > 0 { (now_ns() - w.last_arrival_ns) as f64 / 1e9 } else { -1.0 };
            (lat, rate, age)
        };
        let c = &self.counters;
        let stale = match self.stale_after_ns {
            Some(limit) => age_s < 0.0 || age_s * 1e9 > limit as f64,
            None => false,
        };
        v1::StreamStats {
            key: self.key.clone(),
            source_site: self.source_site.map(|s| s.as_str().to_owned()).unwrap_or_default(),
            rate_hz,
            latency: Some(summarize_ms(&mut latencies)),
            received: Counters::get(&c.received),
            gaps: Counters::get(&c.gaps),
            reordered: Counters::get(&c.reordered),
            duplicates: Counters::get(&c.duplicates),
            decode_errors: Counters::get(&c.decode_errors),
            oversized: Counters::get(&c.oversized),
            header_errors: Counters::get(&c.header_errors),
            queue_dropped: Counters::get(&c.queue_dropped),
            age_s,
            stale,
        }
    }
}

/// All live subscriptions of one bus, for the monitor to report.
#[derive(Debug, Clone, Default)]
pub struct StatsRegistry {
    streams: Arc<Mutex<Vec<Weak<StreamStats>>>>,
}

impl StatsRegistry {
    pub fn register(&self, stats: &Arc<StreamStats>) {
        let mut v = self.streams.lock().unwrap_or_else(|p| p.into_inner());
        v.retain(|w| w.strong_count() > 0);
        v.push(Arc::downgrade(stats));
    }

    /// Snapshots of every live subscription, sorted by key.
    #[must_use]
    pub fn snapshot(&self) -> Vec<v1::StreamStats> {
        let live: Vec<Arc<StreamStats>> = {
            let mut v = self.streams.lock().unwrap_or_else(|p| p.into_inner());
            v.retain(|w| w.strong_count() > 0);
            v.iter().filter_map(Weak::upgrade).collect()
        };
        let mut out: Vec<v1::StreamStats> = live.iter().map(|s| s.snapshot()).collect();
        out.sort_by(|a, b| a.key.cmp(&b.key));
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequence_verdicts() {
        let mut t = SeqTracker::default();
        assert_eq!(t.observe("a", 1), SeqVerdict::InOrder);
        assert_eq!(t.observe("a", 2), SeqVerdict::InOrder);
        assert_eq!(t.observe("a", 5), SeqVerdict::Gap(2));
        assert_eq!(t.observe("a", 4), SeqVerdict::Reordered);
        assert_eq!(t.observe("a", 5), SeqVerdict::Duplicate);
        assert_eq!(t.observe("b", 100), SeqVerdict::InOrder, "sources are independent");
        assert_eq!(t.observe("a", 1), SeqVerdict::Restart);
        assert_eq!(t.observe("a", 2), SeqVerdict::InOrder);
    }

    #[test]
    fn gaps_are_corrected_by_late_arrivals() {
        let s = StreamStats::new("teleop/follower/arm/state".into(), None);
        let t = now_ns();
        for seq in [1, 2, 4, 5, 3, 3, 8] {
            s.record("follower/arm", seq, t, 1_000_000);
        }
        let snap = s.snapshot();
        assert_eq!(snap.received, 6, "the duplicate is not counted as received");
        assert_eq!(snap.gaps, 2, "3 was late, 6 and 7 are lost");
        assert_eq!(snap.reordered, 1);
        assert_eq!(snap.duplicates, 1);
        assert_eq!(snap.source_site, "follower");
        let lat = snap.latency.expect("summary");
        assert!((lat.p50_ms - 1.0).abs() < 1e-9);
    }

    #[test]
    fn percentiles() {
        let mut v: Vec<i64> = (1..=100).map(|i| i * 1_000_000).collect();
        let s = summarize_ms(&mut v);
        assert_eq!(s.p50_ms, 50.0);
        assert_eq!(s.p99_ms, 99.0);
        assert_eq!(s.max_ms, 100.0);
        assert_eq!(s.samples, 100);
        assert_eq!(summarize_ms(&mut []).samples, 0);
    }

    #[test]
    fn rate_and_staleness() {
        let s = StreamStats::new("teleop/leader/operator/arm_cmd".into(), Some(1_000_000_000));
        assert!(s.snapshot().stale, "stale before anything arrived");
        let t0 = now_ns();
        for i in 0..101 {
            s.record("leader/operator", i + 1, t0 - 1_000_000_000 + i as i64 * 10_000_000, 0);
        }
        let snap = s.snapshot();
        assert!((snap.rate_hz - 100.0).abs() < 1e-6, "{}", snap.rate_hz);
        assert!(!snap.stale);
        let registry = StatsRegistry::default();
        let shared = Arc::new(s);
        registry.register(&shared);
        assert_eq!(registry.snapshot().len(), 1);
        drop(shared);
        assert!(registry.snapshot().is_empty(), "dropped subscriptions leave the registry");
    }
}
