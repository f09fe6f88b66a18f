//! The hand-off from zenoh's receive path to the recorder's writer thread.
//!
//! The receive path runs on zenoh's threads, and for publishers in the same session on the
//! publisher's own thread: whatever it does, a control loop waits for. So it does the
//! least possible: read the clock, clone the key and the payload (both reference-counted,
//! no copy), push onto an unbounded channel. The channel is bounded in *bytes* instead:
//! past the budget a message is dropped and counted, because making a publisher wait for
//! the disk is the one thing a recorder must not do.

use std::{
    collections::BTreeMap,
    sync::{
        Arc, Mutex,
        atomic::{AtomicU64, Ordering},
        mpsc,
    },
};

use teleop_bus::now_ns;
use zenoh::{bytes::ZBytes, key_expr::KeyExpr};

/// One received sample.
pub struct Sample {
    pub key: KeyExpr<'static>,
    pub payload: ZBytes,
    /// Arrival on the recorder's clock (ns since the UNIX epoch).
    pub log_time_ns: i64,
}

pub enum Item {
    Sample(Sample),
    /// Finish the current file and stop.
    Stop,
}

/// The sending side, shared by the zenoh callback.
pub struct Intake {
    tx: mpsc::Sender<Item>,
    queued_bytes: AtomicU64,
    max_queue_bytes: u64,
    dropped: Mutex<BTreeMap<String, u64>>,
    dropped_total: AtomicU64,
}

impl std::fmt::Debug for Intake {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Intake({} bytes queued)", self.queued_bytes())
    }
}

impl Intake {
    #[must_use]
    pub fn new(max_queue_bytes: u64) -> (Arc<Self>, mpsc::Receiver<Item>) {
        let (tx, rx) = mpsc::channel();
        let intake = Self {
            tx,
            queued_bytes: AtomicU64::new(0),
            max_queue_bytes,
            dropped: Mutex::new(BTreeMap::new()),
            dropped_total: AtomicU64::new(0),
        };
        (Arc::new(intake), rx)
    }

    /// Called on zenoh's receive path. Never blocks.
    pub fn offer(&self, key: &KeyExpr<'_>, payload: &ZBytes) {
        self.offer_at(key, payload, now_ns());
    }

    /// The same, with the log time given (a tapped message's, see `teleop_bus::tap`).
    pub fn offer_at(&self, key: &KeyExpr<'_>, payload: &ZBytes, log_time_ns: i64) {
        let len = payload.len() as u64;
        let before = self.queued_bytes.fetch_add(len, Ordering::AcqRel);
        if before + len > self.max_queue_bytes {
            self.queued_bytes.fetch_sub(len, Ordering::AcqRel);
            self.count_drop(key.as_str());
            return;
        }
        let sample = Sample { key: key.clone().into_owned(), payload: payload.clone(), log_time_ns };
        if self.tx.send(Item::Sample(sample)).is_err() {
            // The writer is gone (stopping, or failed): nothing can be recorded any more.
            self.queued_bytes.fetch_sub(len, Ordering::AcqRel);
            self.count_drop(key.as_str());
        }
    }

    fn count_drop(&self, key: &str) {
        self.count_drops(key, 1);
    }

    /// Counts `n` messages of `key` lost before they reached the recorder (a tap's report).
    pub fn count_drops(&self, key: &str, n: u64) {
        self.dropped_total.fetch_add(n, Ordering::Relaxed);
        let mut dropped = self.dropped.lock().unwrap_or_else(|p| p.into_inner());
        *dropped.entry(key.to_owned()).or_insert(0) += n;
    }

    /// The writer calls this once a sample is written (or rejected).
    pub fn release(&self, len: u64) {
        self.queued_bytes.fetch_sub(len, Ordering::AcqRel);
    }

    pub fn stop(&self) {
        let _ = self.tx.send(Item::Stop);
    }

    #[must_use]
    pub fn queued_bytes(&self) -> u64 {
        self.queued_bytes.load(Ordering::Acquire)
    }

    #[must_use]
    pub fn dropped_total(&self) -> u64 {
        self.dropped_total.load(Ordering::Relaxed)
    }

    /// Messages dropped at the intake, per key.
    #[must_use]
    pub fn dropped(&self) -> BTreeMap<String, u64> {
        self.dropped.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn over_budget_is_dropped_and_counted_never_blocked() {
        let (intake, rx) = Intake::new(1000);
        let key = KeyExpr::new("teleop/follower/gp/mesh").expect("valid key");
        let small = ZBytes::from(vec![0_u8; 400]);
        intake.offer(&key, &small);
        intake.offer(&key, &small);
        intake.offer(&key, &small); // 1200 > 1000: dropped
        assert_eq!(intake.dropped_total(), 1);
        assert_eq!(intake.dropped().get("teleop/follower/gp/mesh"), Some(&1));
        assert_eq!(intake.queued_bytes(), 800);
        let mut got = 0;
        while let Ok(Item::Sample(s)) = rx.try_recv() {
            intake.release(s.payload.len() as u64);
            got += 1;
        }
        assert_eq!(got, 2);
        assert_eq!(intake.queued_bytes(), 0);
        intake.offer(&key, &small);
        assert_eq!(intake.dropped_total(), 1, "room again once the writer caught up");
    }
}
