//! The recording tap: a session's own publications, batched for recorders.
//!
//! A recorder that subscribes to every stream makes zenoh send every message once more, on
//! the publishing side's transmit threads: for the few thousand small messages a second of
//! the control streams that is a wake-up and a socket write each, measured at about a third
//! more CPU for the control services (zenoh batches only under back-pressure). The tap
//! instead collects what this session puts (key, time of the put, the payload's reference-
//! counted bytes: no copy) and, while some recorder listens, sends it as one
//! [`TapBatch`](teleop_msgs::v1::TapBatch) every [`TAP_INTERVAL`] on [`keys::tap_key`], bulk QoS. The recorder
//! then costs the control services one message per batch.
//!
//! Rules it keeps:
//! - Nobody listening (zenoh's matching status of the tap's key): a put costs one atomic
//!   load, nothing is kept.
//! - A put never waits: the buffer is bounded in bytes ([`TAP_BUDGET_BYTES`]); past it an
//!   entry is left out and counted per key, and the count travels in the next batch so the
//!   recorder reports it. The batch itself is sent by the tap's own thread, which may block
//!   on a congested link (bulk QoS) without holding up any publisher.
//! - Nothing buffered is lost on a clean close: the thread sends the last batch first.
//! - Only publications through this bus's publishers are tapped; another zenoh
//!   application's are not (a recorder in subscription mode records those).

use std::{
    collections::BTreeMap,
    sync::{
        Arc, Condvar, Mutex,
        atomic::{AtomicBool, AtomicU64, Ordering},
    },
    thread::JoinHandle,
    time::Duration,
};

use prost::encoding::{WireType, encode_key, encode_varint, encoded_len_varint};
use zenoh::{Wait, bytes::ZBytes};

use crate::{Qos, error::BusError, keys, now_ns, ratelimit::RateLimiter};

/// How often a batch leaves while a recorder listens: what the recorder's clock may lag a
/// message by, and the number of tap messages a second (50).
pub const TAP_INTERVAL: Duration = Duration::from_millis(20);

/// Memory the entries waiting for the next batch may use. At the demo's ~0.5 MB/s this is
/// minutes of a stalled link; beyond it entries are counted as dropped, never waited for.
pub const TAP_BUDGET_BYTES: usize = 64 << 20;

/// The counters of a session's tap.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TapStats {
    /// Whether a recorder listens now.
    pub listening: bool,
    /// Batches sent.
    pub batches: u64,
    /// Publications sent in batches.
    pub entries: u64,
    /// Publications left out (buffer over budget, or a batch the session could not send).
    pub dropped: u64,
}

struct Entry {
    key: Arc<str>,
    put_ns: i64,
    payload: ZBytes,
}

#[derive(Default)]
struct Buffer {
    entries: Vec<Entry>,
    bytes: usize,
    dropped: BTreeMap<Arc<str>, u64>,
}

/// What publishers and the tap's thread share.
pub(crate) struct TapShared {
    listening: AtomicBool,
    closed: AtomicBool,
    budget_bytes: usize,
    buffer: Mutex<Buffer>,
    wake: Condvar,
    batches: AtomicU64,
    entries: AtomicU64,
    dropped: AtomicU64,
}

impl TapShared {
    fn new(budget_bytes: usize) -> Self {
        Self {
            listening: AtomicBool::new(false),
            closed: AtomicBool::new(false),
            budget_bytes,
            buffer: Mutex::new(Buffer::default()),
            wake: Condvar::new(),
            batches: AtomicU64::new(0),
            entries: AtomicU64::new(0),
            dropped: AtomicU64::new(0),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Buffer> {
        self.buffer.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Called by every publisher of the session after it encoded a message. Never blocks
    /// for longer than a push onto a vector.
    pub(crate) fn offer(&self, key: &Arc<str>, payload: &ZBytes, put_ns: i64) {
        if !self.listening.load(Ordering::Relaxed) {
            return;
        }
        let len = payload.len();
        let mut buffer = self.lock();
        if buffer.bytes + len > self.budget_bytes {
            *buffer.dropped.entry(Arc::clone(key)).or_insert(0) += 1;
            drop(buffer);
            self.dropped.fetch_add(1, Ordering::Relaxed);
            return;
        }
        buffer.bytes += len;
        buffer.entries.push(Entry { key: Arc::clone(key), put_ns, payload: payload.clone() });
    }

    fn set_listening(&self, listening: bool) {
        let mut buffer = self.lock();
        self.listening.store(listening, Ordering::Relaxed);
        if !listening {
            // Nobody to send them to: what the last recorder did not get is not kept.
            *buffer = Buffer::default();
        }
        drop(buffer);
        self.wake.notify_all();
    }

    fn close(&self) {
        let _guard = self.lock();
        self.closed.store(true, Ordering::Relaxed);
        self.wake.notify_all();
    }

    fn stats(&self) -> TapStats {
        TapStats {
            listening: self.listening.load(Ordering::Relaxed),
            batches: self.batches.load(Ordering::Relaxed),
            entries: self.entries.load(Ordering::Relaxed),
            dropped: self.dropped.load(Ordering::Relaxed),
        }
    }

    /// Waits until a batch is due (a recorder listens and an interval has passed) and takes
    /// it; `None` once closed and nothing is left.
    fn next_batch(&self) -> Option<Buffer> {
        let mut buffer = self.lock();
        while !self.closed.load(Ordering::Relaxed) && !self.listening.load(Ordering::Relaxed) {
            buffer = self.wake.wait(buffer).unwrap_or_else(std::sync::PoisonError::into_inner);
        }
        if !self.closed.load(Ordering::Relaxed) {
            buffer = self.wake.wait_timeout(buffer, TAP_INTERVAL).unwrap_or_else(std::sync::PoisonError::into_inner).0;
        }
        let batch = std::mem::take(&mut *buffer);
        if self.closed.load(Ordering::Relaxed) && batch.entries.is_empty() && batch.dropped.is_empty() {
            return None;
        }
        Some(batch)
    }
}

/// A session's tap: the shared buffer and the thread that sends it.
pub(crate) struct Tap {
    shared: Arc<TapShared>,
    thread: Mutex<Option<JoinHandle<()>>>,
}

impl Tap {
    /// Declares the tap's publisher and matching listener on `session` and starts its thread.
    pub(crate) async fn start(session: &zenoh::Session, site: keys::Site) -> Result<Self, BusError> {
        let shared = Arc::new(TapShared::new(TAP_BUDGET_BYTES));
        let key = keys::tap_key(site, &session.zid().to_string());
        let publisher = session
            .declare_publisher(key)
            .congestion_control(Qos::Bulk.congestion_control())
            .priority(Qos::Bulk.priority())
            .express(false)
            .await
            .map_err(|e| BusError::zenoh("declare the tap's publisher", e))?;
        let listening = Arc::clone(&shared);
        // zenoh calls this at once with `true` when a recorder already listens.
        let listener = publisher
            .matching_listener()
            .callback(move |status| listening.set_listening(status.matching()))
            .await
            .map_err(|e| BusError::zenoh("declare the tap's matching listener", e))?;
        let for_thread = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("bus-tap".into())
            .spawn(move || send_batches(&for_thread, &publisher, listener))
            .map_err(|e| BusError::zenoh("start the tap's thread", e))?;
        Ok(Self { shared, thread: Mutex::new(Some(thread)) })
    }

    pub(crate) fn shared(&self) -> Arc<TapShared> {
        Arc::clone(&self.shared)
    }

    pub(crate) fn stats(&self) -> TapStats {
        self.shared.stats()
    }

    /// Sends what is buffered and stops the thread (before the session closes).
    pub(crate) fn close(&self) {
        self.shared.close();
        let thread = self.thread.lock().unwrap_or_else(std::sync::PoisonError::into_inner).take();
        if let Some(thread) = thread
            && thread.thread().id() != std::thread::current().id()
        {
            let _ = thread.join();
        }
        // Its matching listener is gone with the thread: keep nothing from here on.
        self.shared.set_listening(false);
    }
}

impl Drop for Tap {
    fn drop(&mut self) {
        self.close();
    }
}

fn send_batches(
    shared: &TapShared,
    publisher: &zenoh::pubsub::Publisher<'static>,
    _listener: zenoh::matching::MatchingListener<()>,
) {
    let log_limit = RateLimiter::new(Duration::from_secs(1));
    let mut bytes = Vec::new();
    while let Some(batch) = shared.next_batch() {
        if batch.entries.is_empty() && batch.dropped.is_empty() {
            continue;
        }
        let n = batch.entries.len() as u64;
        encode_batch(&batch, now_ns(), &mut bytes);
        // A fresh vector per batch: zenoh owns what it sends. Its capacity is the last one's.
        let capacity = bytes.capacity();
        let payload = std::mem::replace(&mut bytes, Vec::with_capacity(capacity));
        drop(batch);
        match publisher.put(payload).wait() {
            Ok(()) => {
                shared.batches.fetch_add(1, Ordering::Relaxed);
                shared.entries.fetch_add(n, Ordering::Relaxed);
            }
            Err(e) => {
                shared.dropped.fetch_add(n, Ordering::Relaxed);
                if let Some(suppressed) = log_limit.allow() {
                    tracing::warn!(suppressed, "the recording tap could not send a batch of {n}: {e}");
                }
            }
        }
    }
}

// proto3's encoding as prost writes it: fields at their default value (0, empty) are left
// out; int64 is the two's complement as a 64-bit varint.

fn len_delimited_len(tag: u32, len: usize) -> usize {
    if len == 0 { 0 } else { encoded_len_varint(u64::from(tag << 3)) + encoded_len_varint(len as u64) + len }
}

fn put_len_delimited(tag: u32, bytes: &[u8], out: &mut Vec<u8>) {
    if !bytes.is_empty() {
        put_header(tag, bytes.len(), out);
        out.extend_from_slice(bytes);
    }
}

fn put_header(tag: u32, len: usize, out: &mut Vec<u8>) {
    encode_key(tag, WireType::LengthDelimited, out);
    encode_varint(len as u64, out);
}

fn varint_field_len(tag: u32, value: u64) -> usize {
    if value == 0 { 0 } else { encoded_len_varint(u64::from(tag << 3)) + encoded_len_varint(value) }
}

fn put_varint_field(tag: u32, value: u64, out: &mut Vec<u8>) {
    if value != 0 {
        encode_key(tag, WireType::Varint, out);
        encode_varint(value, out);
    }
}

/// Writes `batch` as a [`TapBatch`](teleop_msgs::v1::TapBatch) into `out` (cleared first),
/// copying each payload once, straight from zenoh's buffer: prost's derived encoder would
/// want owned vectors.
fn encode_batch(batch: &Buffer, sent_ns: i64, out: &mut Vec<u8>) {
    out.clear();
    put_varint_field(1, sent_ns as u64, out);
    for entry in &batch.entries {
        let payload = entry.payload.to_bytes();
        let inner = len_delimited_len(1, entry.key.len())
            + varint_field_len(2, entry.put_ns as u64)
            + len_delimited_len(3, payload.len());
        put_header(2, inner, out);
        put_len_delimited(1, entry.key.as_bytes(), out);
        put_varint_field(2, entry.put_ns as u64, out);
        put_len_delimited(3, &payload, out);
    }
    for (key, count) in &batch.dropped {
        let inner = len_delimited_len(1, key.len()) + varint_field_len(2, *count);
        put_header(3, inner, out);
        put_len_delimited(1, key.as_bytes(), out);
        put_varint_field(2, *count, out);
    }
}

/// The log time a recorder gives a tapped entry: the batch's arrival on the recorder's
/// clock less the entry's age when the batch left (an interval of the publisher's clock), so
/// one clock holds for every site and the publisher's spacing between messages survives the
/// batching. Never after the arrival, whatever the publisher's clock did.
#[must_use]
pub fn log_time(batch_sent_ns: i64, put_ns: i64, arrival_ns: i64) -> i64 {
    arrival_ns.saturating_sub(batch_sent_ns.saturating_sub(put_ns).max(0))
}

#[cfg(test)]
mod tests {
    use prost::Message as _;
    use teleop_msgs::v1;

    use super::*;

    fn entry(key: &str, put_ns: i64, payload: Vec<u8>) -> Entry {
        Entry { key: Arc::from(key), put_ns, payload: ZBytes::from(payload) }
    }

    #[test]
    fn the_hand_written_encoding_is_a_tap_batch() {
        let mut buffer = Buffer::default();
        buffer.entries.push(entry("teleop/leader/operator/arm_cmd", 1_700_000_000_000_000_001, vec![1, 2, 3]));
        buffer.entries.push(entry("teleop/follower/gp/mesh", -5, vec![7; 70_000]));
        buffer.entries.push(entry("teleop/follower/arm/state", 0, Vec::new()));
        buffer.dropped.insert(Arc::from("teleop/follower/tactile/frames"), 42);
        let mut out = vec![9, 9, 9];
        encode_batch(&buffer, 1_700_000_000_020_000_000, &mut out);
        let decoded = v1::TapBatch::decode(out.as_slice()).expect("decodes");
        assert_eq!(decoded.sent_ns, 1_700_000_000_020_000_000);
        assert_eq!(decoded.entries.len(), 3);
        for (got, want) in decoded.entries.iter().zip(&buffer.entries) {
            assert_eq!(got.key, &*want.key);
            assert_eq!(got.put_ns, want.put_ns);
            assert_eq!(got.payload, want.payload.to_bytes().as_ref());
        }
        assert_eq!(decoded.dropped, vec![v1::TapDrop { key: "teleop/follower/tactile/frames".into(), count: 42 }]);
        // And what prost would write, byte for byte.
        assert_eq!(out, decoded.encode_to_vec());
    }

    #[test]
    fn nothing_is_kept_while_nobody_listens_and_the_budget_counts_drops() {
        let tap = TapShared::new(1000);
        let key: Arc<str> = Arc::from("teleop/follower/arm/state");
        let payload = ZBytes::from(vec![0_u8; 400]);
        tap.offer(&key, &payload, 1);
        assert!(tap.lock().entries.is_empty(), "no recorder, nothing kept");
        tap.set_listening(true);
        for t in 0..3 {
            tap.offer(&key, &payload, t);
        }
        assert_eq!(tap.lock().entries.len(), 2, "400 + 400 fit in 1000, the third does not");
        assert_eq!(tap.lock().dropped.get(&key), Some(&1));
        assert_eq!(tap.stats().dropped, 1);
        tap.set_listening(false);
        assert!(tap.lock().entries.is_empty() && tap.lock().bytes == 0);
    }

    #[test]
    fn log_times_keep_the_publishers_spacing_on_the_recorders_clock() {
        let times: Vec<i64> = [970, 990, 2_000].iter().map(|&put| log_time(1_000, put, 50_000)).collect();
        // The third: a clock step on the publisher, never after the arrival.
        assert_eq!(times, vec![49_970, 49_990, 50_000]);
    }
}
