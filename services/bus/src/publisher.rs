//! Typed publisher: stamps the header (sequence, time, source), encodes, sends with the
//! stream's QoS, and offers the payload to the session's recording [`tap`](crate::tap).

use std::{
    marker::PhantomData,
    sync::{
        Arc,
        atomic::{AtomicU64, Ordering},
    },
};

use teleop_msgs::{Stamped, v1};
use zenoh::{Wait, bytes::ZBytes};

use crate::{clock::now_ns, error::BusError, tap::TapShared};

pub struct Publisher<M> {
    inner: zenoh::pubsub::Publisher<'static>,
    key: Arc<str>,
    source_id: String,
    max_payload_bytes: usize,
    seq: AtomicU64,
    tap: Arc<TapShared>,
    _message: PhantomData<fn(M)>,
}

impl<M> std::fmt::Debug for Publisher<M> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Publisher({} as {})", self.key, self.source_id)
    }
}

impl<M: Stamped> Publisher<M> {
    pub(crate) fn new(
        inner: zenoh::pubsub::Publisher<'static>,
        key: String,
        source_id: String,
        max_payload_bytes: usize,
        tap: Arc<TapShared>,
    ) -> Self {
        Self {
            inner,
            key: Arc::from(key),
            source_id,
            max_payload_bytes,
            seq: AtomicU64::new(0),
            tap,
            _message: PhantomData,
        }
    }

    #[must_use]
    pub fn key(&self) -> &str {
        &self.key
    }

    /// Sequence number of the last message stamped (0 before the first).
    #[must_use]
    pub fn last_seq(&self) -> u64 {
        self.seq.load(Ordering::Relaxed)
    }

    /// Writes the next sequence number, the time and the source id into the header. The
    /// time of validity (`valid_ns`) is the caller's and is kept. Returns the stamp.
    pub fn stamp(&self, msg: &mut M) -> i64 {
        let seq = self.seq.fetch_add(1, Ordering::Relaxed) + 1;
        let source_id = &self.source_id;
        let header: &mut v1::Header = msg.header_mut();
        header.seq = seq;
        header.stamp_ns = now_ns();
        if header.source_id != *source_id {
            header.source_id.clone_from(source_id);
        }
        header.stamp_ns
    }

    /// Encodes `msg` and offers it to the tap (`put_ns`: when it is put).
    fn encode(&self, msg: &M, put_ns: i64) -> Result<ZBytes, BusError> {
        let len = msg.encoded_len();
        if len > self.max_payload_bytes {
            return Err(BusError::TooLarge {
                type_name: M::TYPE_NAME,
                key: self.key.to_string(),
                len,
                limit: self.max_payload_bytes,
            });
        }
        let payload = ZBytes::from(msg.encode_to_vec());
        self.tap.offer(&self.key, &payload, put_ns);
        Ok(payload)
    }

    /// Stamps and publishes. The stamped header stays in `msg` (callers can log its seq).
    pub async fn put(&self, msg: &mut M) -> Result<(), BusError> {
        let stamp = self.stamp(msg);
        let payload = self.encode(msg, stamp)?;
        self.inner.put(payload).await.map_err(|e| BusError::zenoh("put", e))
    }

    /// The same, without an async runtime: for device threads and zenoh callbacks.
    pub fn put_blocking(&self, msg: &mut M) -> Result<(), BusError> {
        let stamp = self.stamp(msg);
        let payload = self.encode(msg, stamp)?;
        self.inner.put(payload).wait().map_err(|e| BusError::zenoh("put", e))
    }

    /// Publishes a message whose header was stamped elsewhere, unchanged (replay of a
    /// recording). Its sequence numbers are the original publisher's.
    pub async fn put_prestamped(&self, msg: &M) -> Result<(), BusError> {
        let payload = self.encode(msg, now_ns())?;
        self.inner.put(payload).await.map_err(|e| BusError::zenoh("put", e))
    }

    /// Publishes raw bytes on this stream without encoding or stamping. Tests use it to
    /// inject garbage; tools use it to forward recorded payloads verbatim.
    pub async fn put_raw(&self, bytes: Vec<u8>) -> Result<(), BusError> {
        let payload = ZBytes::from(bytes);
        self.tap.offer(&self.key, &payload, now_ns());
        self.inner.put(payload).await.map_err(|e| BusError::zenoh("put", e))
    }
}

/// A publisher of payloads encoded elsewhere (see [`crate::Bus::raw_publisher`]): no header
/// is stamped, no limit checked; the bytes go out, and to the tap, as given.
pub struct RawPublisher {
    inner: zenoh::pubsub::Publisher<'static>,
    key: Arc<str>,
    tap: Arc<TapShared>,
}

impl std::fmt::Debug for RawPublisher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "RawPublisher({})", self.key)
    }
}

impl RawPublisher {
    pub(crate) fn new(inner: zenoh::pubsub::Publisher<'static>, key: &str, tap: Arc<TapShared>) -> Self {
        Self { inner, key: Arc::from(key), tap }
    }

    #[must_use]
    pub fn key(&self) -> &str {
        &self.key
    }

    /// Publishes `bytes`, blocking the calling thread (not for a runtime's threads).
    pub fn put_blocking(&self, bytes: Vec<u8>) -> Result<(), BusError> {
        let payload = ZBytes::from(bytes);
        self.tap.offer(&self.key, &payload, now_ns());
        self.inner.put(payload).wait().map_err(|e| BusError::zenoh("put", e))
    }
}
