//! The latest encoded frame of every stream, shared by all pages.
//!
//! Each bus stream is encoded once, by its ingest task, into a `watch` channel: a page's
//! writer sends what changed since it last looked, so a slow page skips intermediate states
//! (latest wins) and never holds back the others or the bus.

use std::{
    collections::VecDeque,
    sync::{
        Mutex,
        atomic::{AtomicU64, Ordering::Relaxed},
    },
};

use bytes::Bytes;
use tokio::sync::{broadcast, watch};

use crate::controller::Controller;

/// An encoded mesh and where it came from, for the timing figures.
#[derive(Debug, Clone)]
pub struct MeshOut {
    pub frame: Bytes,
    pub revision: u64,
    /// Stamp of the bus message (publisher's clock, ns since the epoch).
    pub stamp_ns: i64,
}

/// One mesh frame written to one page's socket.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeshSent {
    pub revision: u64,
    pub frame_bytes: usize,
    /// From the bus message's stamp to the frame encoded, and to the frame written out.
    pub bus_to_encoded_ns: i64,
    pub bus_to_sent_ns: i64,
}

/// Counters of the bridge (reported in its health and at `/api/state`).
#[derive(Debug, Default)]
pub struct Counters {
    pub clients_accepted: AtomicU64,
    pub clients_refused: AtomicU64,
    pub clients_now: AtomicU64,
    pub frames_sent: AtomicU64,
    pub bytes_sent: AtomicU64,
    pub meshes_forwarded: AtomicU64,
    pub meshes_refused: AtomicU64,
    pub bad_client_frames: AtomicU64,
    pub oversized_client_frames: AtomicU64,
    pub clients_dropped_for_bad_input: AtomicU64,
    pub controller_inputs: AtomicU64,
    pub controller_inputs_ignored: AtomicU64,
    pub events_lagged: AtomicU64,
}

impl Counters {
    #[must_use]
    pub fn snapshot(&self) -> Vec<(&'static str, u64)> {
        vec![
            ("clients_accepted", self.clients_accepted.load(Relaxed)),
            ("clients_refused", self.clients_refused.load(Relaxed)),
            ("clients_now", self.clients_now.load(Relaxed)),
            ("frames_sent", self.frames_sent.load(Relaxed)),
            ("bytes_sent", self.bytes_sent.load(Relaxed)),
            ("meshes_forwarded", self.meshes_forwarded.load(Relaxed)),
            ("meshes_refused", self.meshes_refused.load(Relaxed)),
            ("bad_client_frames", self.bad_client_frames.load(Relaxed)),
            ("oversized_client_frames", self.oversized_client_frames.load(Relaxed)),
            ("clients_dropped_for_bad_input", self.clients_dropped_for_bad_input.load(Relaxed)),
            ("controller_inputs", self.controller_inputs.load(Relaxed)),
            ("controller_inputs_ignored", self.controller_inputs_ignored.load(Relaxed)),
            ("events_lagged", self.events_lagged.load(Relaxed)),
        ]
    }
}

const MESH_TIMINGS_KEPT: usize = 256;

pub struct Hub {
    /// Sent first on every connection.
    pub hello: Bytes,
    pub robot: Bytes,
    pub arm: watch::Sender<Option<Bytes>>,
    pub hand: watch::Sender<Option<Bytes>>,
    pub mesh: watch::Sender<Option<MeshOut>>,
    pub trial: watch::Sender<Option<Bytes>>,
    pub status: watch::Sender<Option<Bytes>>,
    pub forces: watch::Sender<Option<Bytes>>,
    /// Arm events are each shown, not just the latest.
    pub events: broadcast::Sender<Bytes>,
    pub counters: Counters,
    pub controller: Option<Controller>,
    pub max_client_message_bytes: usize,
    pub max_bad_frames_per_client: u64,
    pub max_clients: usize,
    next_client: AtomicU64,
    mesh_sent: Mutex<VecDeque<MeshSent>>,
}

impl std::fmt::Debug for Hub {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Hub({} clients)", self.counters.clients_now.load(Relaxed))
    }
}

impl Hub {
    #[must_use]
    pub fn new(hello: Bytes, robot: Bytes, controller: Option<Controller>, config: &crate::VrBridgeConfig) -> Self {
        Self {
            hello,
            robot,
            arm: watch::Sender::new(None),
            hand: watch::Sender::new(None),
            mesh: watch::Sender::new(None),
            trial: watch::Sender::new(None),
            status: watch::Sender::new(None),
            forces: watch::Sender::new(None),
            events: broadcast::Sender::new(64),
            counters: Counters::default(),
            controller,
            max_client_message_bytes: config.max_client_message_bytes,
            max_bad_frames_per_client: config.max_bad_frames_per_client,
            max_clients: config.max_clients,
            next_client: AtomicU64::new(1),
            mesh_sent: Mutex::new(VecDeque::with_capacity(MESH_TIMINGS_KEPT)),
        }
    }

    pub fn next_client_id(&self) -> u64 {
        self.next_client.fetch_add(1, Relaxed)
    }

    pub fn record_mesh_sent(&self, m: MeshSent) {
        if let Ok(mut q) = self.mesh_sent.lock() {
            if q.len() == MESH_TIMINGS_KEPT {
                q.pop_front();
            }
            q.push_back(m);
        }
    }

    /// Mesh frames written out since the last call (oldest first).
    pub fn take_mesh_timings(&self) -> Vec<MeshSent> {
        self.mesh_sent.lock().map(|mut q| q.drain(..).collect()).unwrap_or_default()
    }
}
