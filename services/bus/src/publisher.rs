//! Typed publisher: stamps the header (sequence, time, source), encodes, sends with the
//! stream's QoS.

use std::{
    marker::PhantomData,
    sync::atomic::{AtomicU64, Ordering},
};

use teleop_msgs::{Stamped, v1};
use zenoh::Wait;

use crate::{clock::now_ns, error::BusError};

pub struct Publisher<M> {
    inner: zenoh::pubsub::Publisher<'static>,
    key: String,
    source_id: String,
    max_payload_bytes: usize,
    seq: AtomicU64,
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
    ) -> Self {
        Self { inner, key, source_id, max_payload_bytes, seq: AtomicU64::new(0), _message: PhantomData }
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
    /// time of validity (`valid_ns`) is the caller's and is kept.
    pub fn stamp(&self, msg: &mut M) {
        let seq = self.seq.fetch_add(1, Ordering::Relaxed) + 1;
        let source_id = &self.source_id;
        let header: &mut v1::Header = msg.header_mut();
        header.seq = seq;
        header.stamp_ns = now_ns();
        if header.source_id != *source_id {
            header.source_id.clone_from(source_id);
        }
    }

    fn encode(&self, msg: &M) -> Result<Vec<u8>, BusError> {
        let len = msg.encoded_len();
        if len > self.max_payload_bytes {
            return Err(BusError::TooLarge {
                type_name: M::TYPE_NAME,
                key: self.key.clone(),
                len,
                limit: self.max_payload_bytes,
            });
        }
        Ok(msg.encode_to_vec())
    }

    /// Stamps and publishes. The stamped header stays in `msg` (callers can log its seq).
    pub async fn put(&self, msg: &mut M) -> Result<(), BusError> {
        self.stamp(msg);
        let bytes = self.encode(msg)?;
        self.inner.put(bytes).await.map_err(|e| BusError::zenoh("put", e))
    }

    /// The same, without an async runtime: for device threads and zenoh callbacks.
    pub fn put_blocking(&self, msg: &mut M) -> Result<(), BusError> {
        self.stamp(msg);
        let bytes = self.encode(msg)?;
        self.inner.put(bytes).wait().map_err(|e| BusError::zenoh("put", e))
    }

    /// Publishes a message whose header was stamped elsewhere, unchanged (replay of a
    /// recording). Its sequence numbers are the original publisher's.
    pub async fn put_prestamped(&self, msg: &M) -> Result<(), BusError> {
        let bytes = self.encode(msg)?;
        self.inner.put(bytes).await.map_err(|e| BusError::zenoh("put", e))
    }

    /// Publishes raw bytes on this stream without encoding or stamping. Tests use it to
    /// inject garbage; tools use it to forward recorded payloads verbatim.
    pub async fn put_raw(&self, bytes: Vec<u8>) -> Result<(), BusError> {
        self.inner.put(bytes).await.map_err(|e| BusError::zenoh("put", e))
    }
}
