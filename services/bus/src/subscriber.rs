//! Typed subscriber: size limit before decode, decode, header checks, statistics, then the
//! consumer's queue (or a callback).
//!
//! Nothing that arrives can panic the receive path: oversized, undecodable and header-less
//! payloads are counted per stream and logged at most once a second.

use std::{sync::Arc, time::Duration};

use teleop_msgs::Stamped;
use tracing::warn;

use crate::{
    clock::{ClockOffsets, now_ns},
    error::BusError,
    keys::{Site, site_of},
    queue::DropOldestQueue,
    ratelimit::RateLimiter,
    stats::{SeqVerdict, StreamStats},
};

/// How a subscription delivers to its consumer.
#[derive(Debug, Clone, Default)]
pub struct SubscribeOptions {
    /// Queue length; the oldest message is dropped (and counted) when it is full. 1 = latest.
    /// `None`: the stream's QoS decides ([`crate::Qos::default_queue`]): short for control
    /// and state, where only fresh data matters, long for bulk, where nothing may be lost.
    pub queue: Option<usize>,
    /// Subscribe to the stream as published by every site (`teleop/*/…`).
    pub any_site: bool,
    /// After this long without a message the stream is reported stale.
    pub stale_after: Option<Duration>,
}

impl SubscribeOptions {
    /// Only the newest message matters (commands, state).
    #[must_use]
    pub fn latest() -> Self {
        Self { queue: Some(1), ..Self::default() }
    }

    #[must_use]
    pub fn queue(mut self, n: usize) -> Self {
        self.queue = Some(n);
        self
    }

    #[must_use]
    pub fn any_site(mut self) -> Self {
        self.any_site = true;
        self
    }

    #[must_use]
    pub fn stale_after(mut self, d: Duration) -> Self {
        self.stale_after = Some(d);
        self
    }
}

/// The receive path shared by queue and callback subscriptions.
pub(crate) struct Receiver<M> {
    pub stats: Arc<StreamStats>,
    pub clock: ClockOffsets,
    pub local_site: Site,
    pub max_payload_bytes: usize,
    pub log_limit: RateLimiter,
    pub deliver: Box<dyn Fn(M) -> bool + Send + Sync>,
}

impl<M: Stamped> Receiver<M> {
    fn reject(&self, what: &str, detail: impl std::fmt::Display) {
        if let Some(suppressed) = self.log_limit.allow() {
            warn!(key = self.stats.key(), suppressed, "dropped {what} payload of {}: {detail}", M::TYPE_NAME);
        }
    }

    /// Handles one payload. Returns whether it was delivered.
    pub fn on_payload(&self, payload: &[u8]) -> bool {
        use std::sync::atomic::Ordering::Relaxed;
        let arrival_ns = now_ns();
        let counters = &self.stats.counters;
        if payload.len() > self.max_payload_bytes {
            counters.oversized.fetch_add(1, Relaxed);
            self.reject("oversized", format_args!("{} bytes > limit {}", payload.len(), self.max_payload_bytes));
            return false;
        }
        let msg = match M::decode(payload) {
            Ok(m) => m,
            Err(e) => {
                counters.decode_errors.fetch_add(1, Relaxed);
                self.reject("undecodable", e);
                return false;
            }
        };
        let Some(header) = msg.header() else {
            counters.header_errors.fetch_add(1, Relaxed);
            self.reject("header-less", "no header");
            return false;
        };
        if header.seq == 0 || header.stamp_ns <= 0 || header.source_id.is_empty() {
            counters.header_errors.fetch_add(1, Relaxed);
            self.reject(
                "unstamped",
                format_args!("seq {} stamp {} source '{}'", header.seq, header.stamp_ns, header.source_id),
            );
            return false;
        }
        let correction = self.clock.correction(site_of(&header.source_id), self.local_site);
        // The remote stamp on the local clock is stamp − (remote − local).
        let latency_ns = arrival_ns - (header.stamp_ns - correction);
        if self.stats.record(&header.source_id, header.seq, arrival_ns, latency_ns) == SeqVerdict::Duplicate {
            return false;
        }
        if (self.deliver)(msg) {
            counters.queue_dropped.fetch_add(1, Relaxed);
        }
        true
    }
}

/// A typed subscription with a queue. Dropping it undeclares the zenoh subscriber.
pub struct Subscriber<M> {
    pub(crate) queue: Arc<DropOldestQueue<M>>,
    pub(crate) stats: Arc<StreamStats>,
    pub(crate) _zenoh: zenoh::pubsub::Subscriber<()>,
}

impl<M> std::fmt::Debug for Subscriber<M> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Subscriber({})", self.stats.key())
    }
}

impl<M: Stamped> Subscriber<M> {
    /// Waits for the next message. Cancel-safe.
    pub async fn recv(&self) -> M {
        self.queue.pop().await
    }

    /// The next message, or [`BusError::Timeout`]: the input timeout that becomes a watchdog.
    pub async fn recv_timeout(&self, timeout: Duration) -> Result<M, BusError> {
        tokio::time::timeout(timeout, self.queue.pop()).await.map_err(|_| BusError::Timeout(timeout))
    }

    /// Blocks the thread (not for async code) up to `timeout`.
    #[must_use]
    pub fn recv_blocking(&self, timeout: Duration) -> Option<M> {
        self.queue.pop_blocking(timeout)
    }

    #[must_use]
    pub fn try_recv(&self) -> Option<M> {
        self.queue.try_pop()
    }

    /// The newest queued message, discarding older ones.
    #[must_use]
    pub fn latest(&self) -> Option<M> {
        self.queue.pop_latest()
    }

    #[must_use]
    pub fn stats(&self) -> &Arc<StreamStats> {
        &self.stats
    }

    /// Seconds since the last delivered message (`None` before the first).
    #[must_use]
    pub fn age_s(&self) -> Option<f64> {
        self.stats.age_s()
    }
}

/// A typed subscription that calls a function on the receive thread (no queue). The function
/// must be quick and must not block: it runs on zenoh's thread.
pub struct CallbackSubscriber {
    pub(crate) stats: Arc<StreamStats>,
    pub(crate) _zenoh: zenoh::pubsub::Subscriber<()>,
}

impl std::fmt::Debug for CallbackSubscriber {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "CallbackSubscriber({})", self.stats.key())
    }
}

impl CallbackSubscriber {
    #[must_use]
    pub fn stats(&self) -> &Arc<StreamStats> {
        &self.stats
    }
}
