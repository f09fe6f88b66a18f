//! The XELA-protocol WebSocket client: connects (and reconnects), reads the welcome and the
//! frames, processes them ([`crate::processing`]) and reports what happened as
//! [`TactileEvent`]s, including a stale stream: no valid frame for `stale_after_ms`, whether
//! the socket is silent, closed, or sends only garbage.

use std::{
    future::Future,
    sync::{
        Arc,
        atomic::{AtomicU64, Ordering::Relaxed},
    },
    time::Duration,
};

use futures_util::StreamExt as _;
use serde::{Deserialize, Serialize};
use tokio::{sync::mpsc, time::Instant};
use tokio_tungstenite::tungstenite::Message as WsMessage;
use tracing::{debug, info, warn};

use crate::{
    processing::{FINGERS, Processed, ProcessingConfig, Processor, Reduction},
    xela::{self, SensorInfo, XelaMessage},
};

/// The tactile driver's configuration (`[follower.tactile.driver]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TactileDriverConfig {
    /// The XELA server, e.g. `ws://127.0.0.1:5000`.
    pub url: String,
    /// No valid frame for this long: the stream is stale.
    pub stale_after_ms: f64,
    pub connect_timeout_ms: f64,
    pub reconnect_delay_ms: f64,
    /// Capture the offsets again after a reconnection (off: a reconnection during a touch
    /// would take the touch for the rest reading).
    pub recapture_on_reconnect: bool,
    /// XELA sensor key of each finger (index, middle, ring, thumb); 0 = none.
    pub sensor_keys: [u32; FINGERS],
    pub offset_frames: usize,
    pub counts_per_n: [f64; 3],
    pub reduction: Reduction,
    pub contact_on_n: f64,
    pub contact_off_n: f64,
}

impl Default for TactileDriverConfig {
    fn default() -> Self {
        let p = ProcessingConfig::default();
        Self {
            url: "ws://127.0.0.1:5000".into(),
            stale_after_ms: 100.0,
            connect_timeout_ms: 2000.0,
            reconnect_delay_ms: 500.0,
            recapture_on_reconnect: false,
            sensor_keys: p.sensor_keys,
            offset_frames: p.offset_frames,
            counts_per_n: p.counts_per_n,
            reduction: p.reduction,
            contact_on_n: p.contact_on_n,
            contact_off_n: p.contact_off_n,
        }
    }
}

impl TactileDriverConfig {
    #[must_use]
    pub fn processing(&self) -> ProcessingConfig {
        ProcessingConfig {
            sensor_keys: self.sensor_keys,
            offset_frames: self.offset_frames,
            counts_per_n: self.counts_per_n,
            reduction: self.reduction,
            contact_on_n: self.contact_on_n,
            contact_off_n: self.contact_off_n,
        }
    }

    pub fn validate(&self) -> Result<(), String> {
        if !(self.url.starts_with("ws://") || self.url.starts_with("wss://")) {
            return Err(format!("url {} must start with ws:// or wss://", self.url));
        }
        for (what, v) in [
            ("stale_after_ms", self.stale_after_ms),
            ("connect_timeout_ms", self.connect_timeout_ms),
            ("reconnect_delay_ms", self.reconnect_delay_ms),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{what} = {v} must be positive"));
            }
        }
        self.processing().validate()
    }
}

/// What the driver reports.
#[derive(Debug, Clone, PartialEq)]
pub enum TactileEvent {
    Connected,
    Welcome(Vec<SensorInfo>),
    /// A calibrated frame.
    Frame(Box<Processed>),
    /// No valid frame for the stale time (once per episode; a frame ends it).
    Stale,
    Disconnected(String),
}

/// What the driver counted.
#[derive(Debug, Default)]
pub struct TactileCounters {
    pub messages: AtomicU64,
    pub frames: AtomicU64,
    /// Messages that were not XELA messages (bad JSON, wrong shape, binary garbage).
    pub malformed_messages: AtomicU64,
    /// Sensors of otherwise valid frames that did not parse.
    pub bad_sensors: AtomicU64,
    pub connects: AtomicU64,
    pub connect_failures: AtomicU64,
    pub disconnects: AtomicU64,
    pub stale_episodes: AtomicU64,
}

impl TactileCounters {
    #[must_use]
    pub fn snapshot(&self) -> Vec<(&'static str, u64)> {
        vec![
            ("messages", self.messages.load(Relaxed)),
            ("frames", self.frames.load(Relaxed)),
            ("malformed_messages", self.malformed_messages.load(Relaxed)),
            ("bad_sensors", self.bad_sensors.load(Relaxed)),
            ("connects", self.connects.load(Relaxed)),
            ("connect_failures", self.connect_failures.load(Relaxed)),
            ("disconnects", self.disconnects.load(Relaxed)),
            ("stale_episodes", self.stale_episodes.load(Relaxed)),
        ]
    }
}

/// The driver: `run` it on a tokio runtime.
#[derive(Debug)]
pub struct TactileDriver {
    cfg: TactileDriverConfig,
    counters: Arc<TactileCounters>,
}

struct Staleness {
    after: Duration,
    last_valid: Instant,
    stale: bool,
}

impl Staleness {
    fn deadline(&self) -> Instant {
        self.last_valid + self.after
    }
}

impl TactileDriver {
    pub fn new(cfg: TactileDriverConfig) -> Result<Self, String> {
        cfg.validate()?;
        Ok(Self { cfg, counters: Arc::new(TactileCounters::default()) })
    }

    #[must_use]
    pub fn counters(&self) -> Arc<TactileCounters> {
        Arc::clone(&self.counters)
    }

    /// Runs until `shutdown` resolves or the receiver of `events` is dropped.
    pub async fn run(self, events: mpsc::Sender<TactileEvent>, shutdown: impl Future<Output = ()>) {
        tokio::pin!(shutdown);
        let cfg = &self.cfg;
        let c = &self.counters;
        let mut processor = Processor::new(cfg.processing());
        let mut st = Staleness {
            after: Duration::from_secs_f64(cfg.stale_after_ms / 1e3),
            last_valid: Instant::now(),
            stale: false,
        };
        let reconnect = Duration::from_secs_f64(cfg.reconnect_delay_ms / 1e3);
        let mut connected_before = false;
        loop {
            let connect = tokio::time::timeout(
                Duration::from_secs_f64(cfg.connect_timeout_ms / 1e3),
                tokio_tungstenite::connect_async(cfg.url.as_str()),
            );
            let ws = tokio::select! {
                () = &mut shutdown => return,
                r = connect => match r {
                    Ok(Ok((ws, _))) => Some(ws),
                    Ok(Err(e)) => { debug!("tactile: connecting to {}: {e}", cfg.url); None }
                    Err(_) => { debug!("tactile: connecting to {} timed out", cfg.url); None }
                },
            };
            let Some(mut ws) = ws else {
                c.connect_failures.fetch_add(1, Relaxed);
                // Wait before retrying, still watching the stream's age.
                let retry_at = Instant::now() + reconnect;
                loop {
                    tokio::select! {
                        () = &mut shutdown => return,
                        () = tokio::time::sleep_until(retry_at) => break,
                        () = tokio::time::sleep_until(st.deadline()), if !st.stale => {
                            if !self.mark_stale(&mut st, &events).await { return; }
                        }
                    }
                }
                continue;
            };
            c.connects.fetch_add(1, Relaxed);
            info!("tactile: connected to {}", cfg.url);
            if connected_before && cfg.recapture_on_reconnect {
                processor.recapture();
            }
            connected_before = true;
            if events.send(TactileEvent::Connected).await.is_err() {
                return;
            }
            let reason = loop {
                tokio::select! {
                    () = &mut shutdown => {
                        let _ = ws.close(None).await;
                        return;
                    }
                    () = tokio::time::sleep_until(st.deadline()), if !st.stale => {
                        if !self.mark_stale(&mut st, &events).await { return; }
                    }
                    msg = ws.next() => {
                        let text = match msg {
                            None => break "the server closed the stream".to_owned(),
                            Some(Err(e)) => break format!("read error: {e}"),
                            Some(Ok(WsMessage::Text(t))) => t.as_str().to_owned(),
                            Some(Ok(WsMessage::Binary(b))) => match std::str::from_utf8(&b) {
                                Ok(t) => t.to_owned(),
                                Err(_) => {
                                    c.messages.fetch_add(1, Relaxed);
                                    c.malformed_messages.fetch_add(1, Relaxed);
                                    continue;
                                }
                            },
                            Some(Ok(WsMessage::Close(_))) => break "the server closed the stream".to_owned(),
                            Some(Ok(_)) => continue,
                        };
                        c.messages.fetch_add(1, Relaxed);
                        let event = match xela::parse(&text) {
                            Ok(XelaMessage::Welcome { sensors }) => Some(TactileEvent::Welcome(sensors)),
                            Ok(XelaMessage::Frame { sensors, errors, .. }) => {
                                if !errors.is_empty() {
                                    c.bad_sensors.fetch_add(errors.len() as u64, Relaxed);
                                    debug!("tactile: {}", errors[0]);
                                }
                                if sensors.is_empty() {
                                    None
                                } else {
                                    // Any parsed frame proves the stream alive, calibrated or not.
                                    st.last_valid = Instant::now();
                                    st.stale = false;
                                    c.frames.fetch_add(1, Relaxed);
                                    processor.process(&sensors).map(|p| TactileEvent::Frame(Box::new(p)))
                                }
                            }
                            Err(e) => {
                                c.malformed_messages.fetch_add(1, Relaxed);
                                debug!("tactile: {e}");
                                None
                            }
                        };
                        if let Some(ev) = event && events.send(ev).await.is_err() {
                            return;
                        }
                    }
                }
            };
            c.disconnects.fetch_add(1, Relaxed);
            warn!("tactile: {}: {reason}", cfg.url);
            if events.send(TactileEvent::Disconnected(reason)).await.is_err() {
                return;
            }
        }
    }

    async fn mark_stale(&self, st: &mut Staleness, events: &mpsc::Sender<TactileEvent>) -> bool {
        st.stale = true;
        self.counters.stale_episodes.fetch_add(1, Relaxed);
        warn!("tactile: no valid frame for {} ms: stream stale", self.cfg.stale_after_ms);
        events.send(TactileEvent::Stale).await.is_ok()
    }
}
