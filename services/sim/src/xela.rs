//! The tactile fingertips of the twin as a XELA server: a WebSocket that sends a welcome
//! message, then frames at a configurable rate (default 100 Hz) with one sensor per fingertip
//! (keys "1"… in the hand's finger order), each taxel's raw X,Y,Z from the twin's sensor
//! model as 16-bit hex. The format is `teleop_tactile::xela`'s, the one the driver reads.
//!
//! The frames are paced by the wall clock, as a XELA server's are: when the twin's physics
//! falls behind real time the stream keeps its rate and each frame carries the newest sample
//! of the taxel model, stamped with the wall time the sampler took it (so a sample repeated
//! while the physics is behind keeps its own time, and the fingertips' readings line up with
//! the hand's positions, stamped the same way by the CAN emulation). The emitter never waits for
//! the twin: a sampler thread copies each new sample out under the twin's lock (a lagging
//! physics steps back to back and holds that lock almost all the time; an emitter that took
//! it for every frame missed frames, and the driver saw the stream go stale).
//!
//! The paper's fingertips give signed 16-bit counts around zero; a XELA stream carries
//! unsigned ones (≈ 32000 at rest on a uSkin), so signed models are shifted by
//! `raw_offset_counts` (by default 32768 for a signed model, 0 for an unsigned one). Optional
//! `calibrated` forces come from the model's own rest readings and gains.
//!
//! Faults for tests: [`XelaEmulator::set_streaming`] stops the frames while the socket stays
//! open (a sensor that went silent); [`XelaEmulator::drop_clients`] closes every connection.
//! Whatever a client sends is read and ignored: it can never stop the server.

use std::{
    net::SocketAddr,
    sync::{
        Arc, Mutex, PoisonError,
        atomic::{AtomicBool, AtomicU64, Ordering::Relaxed},
    },
    thread::JoinHandle,
    time::{Duration, Instant, SystemTime, UNIX_EPOCH},
};

use futures_util::{SinkExt as _, StreamExt as _};
use serde::{Deserialize, Serialize};
use teleop_tactile::xela::{SensorInfo, SensorOut, encode_frame, encode_welcome};
use tokio::sync::broadcast;
use tokio_tungstenite::tungstenite::Message as WsMessage;
use tracing::{debug, info, warn};

use crate::{error::SimError, runner::SharedTwin, tactile::TaxelLayoutKind};

/// `[follower.twin.xela]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct XelaEmulatorConfig {
    /// host:port of the WebSocket (port 0: any free port). A XELA server uses 5000.
    pub listen: String,
    /// Frames per second (wall clock).
    pub rate_hz: f64,
    /// Added to every raw count before the 16-bit encoding; `None`: 32768 for a signed
    /// sensor model, 0 for an unsigned one.
    pub raw_offset_counts: Option<i32>,
    /// Model name in the stream; `None`: uSPa44 for 4 × 4 patches, uSPa22 for 2 × 2.
    pub model: Option<String>,
    /// Also send the forces calibrated from the model (the `calibrated` list).
    pub send_calibrated: bool,
    pub max_clients: usize,
}

impl Default for XelaEmulatorConfig {
    fn default() -> Self {
        Self {
            listen: "127.0.0.1:5000".into(),
            rate_hz: 100.0,
            raw_offset_counts: None,
            model: None,
            send_calibrated: false,
            max_clients: 8,
        }
    }
}

/// What the server counted.
#[derive(Debug, Default)]
pub struct XelaCounters {
    pub connections: AtomicU64,
    pub refused_connections: AtomicU64,
    pub frames: AtomicU64,
    /// Messages clients sent (all ignored; counted so that tests can see they arrived).
    pub client_messages: AtomicU64,
    /// Frames a slow client missed.
    pub lagged_frames: AtomicU64,
    /// Frame slots skipped because the emitter fell too far behind its schedule.
    pub skipped_frames: AtomicU64,
}

/// Frames later than this are skipped rather than sent in a burst.
const MAX_BACKLOG: Duration = Duration::from_millis(250);

struct Shared {
    stop: AtomicBool,
    streaming: AtomicBool,
    generation: AtomicU64,
    clients: AtomicU64,
    counters: XelaCounters,
}

/// The running server. Dropping it stops it.
pub struct XelaEmulator {
    shared: Arc<Shared>,
    local_addr: SocketAddr,
    threads: Vec<JoinHandle<()>>,
}

impl std::fmt::Debug for XelaEmulator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "XelaEmulator({})", self.local_addr)
    }
}

fn wall_s() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

/// How the twin's sensors are laid out in the stream.
struct Layout {
    model: String,
    offset: i32,
    gains: [f64; 3],
    sensors: Vec<SensorInfo>,
}

impl XelaEmulator {
    pub fn start(twin: SharedTwin, cfg: &XelaEmulatorConfig) -> Result<Self, SimError> {
        if !(cfg.rate_hz.is_finite() && cfg.rate_hz > 0.0 && cfg.rate_hz <= 1000.0) {
            return Err(SimError::Config(format!("xela emulation: rate_hz {} out of (0, 1000]", cfg.rate_hz)));
        }
        if cfg.max_clients == 0 {
            return Err(SimError::Config("xela emulation: max_clients must be at least 1".into()));
        }
        let layout = twin.with(|t| {
            let array = t.tactile_array();
            let tc = array.config();
            let taxels = tc.layout.taxels_per_fingertip();
            let model = cfg.model.clone().unwrap_or_else(|| match tc.layout {
                TaxelLayoutKind::Uskin4x4 => "uSPa44".into(),
                TaxelLayoutKind::Paper4 => "uSPa22".into(),
            });
            let offset = cfg.raw_offset_counts.unwrap_or(if tc.min_counts < 0 { 32768 } else { 0 });
            let n = array.fingertip_names().len();
            #[allow(clippy::cast_possible_truncation)]
            let sensors = (0..n).map(|k| SensorInfo { key: k as u32 + 1, model: model.clone(), taxels }).collect();
            Layout { model, offset, gains: tc.gain_counts_per_n, sensors }
        });
        if layout.sensors.is_empty() {
            return Err(SimError::NoRobot);
        }
        let std_listener = std::net::TcpListener::bind(&cfg.listen)
            .map_err(|e| SimError::Config(format!("xela emulation: binding {}: {e}", cfg.listen)))?;
        let local_addr = std_listener.local_addr().map_err(|e| SimError::Config(format!("xela emulation: {e}")))?;
        std_listener.set_nonblocking(true).map_err(|e| SimError::Config(format!("xela emulation: {e}")))?;
        let shared = Arc::new(Shared {
            stop: AtomicBool::new(false),
            streaming: AtomicBool::new(true),
            generation: AtomicU64::new(0),
            clients: AtomicU64::new(0),
            counters: XelaCounters::default(),
        });
        let (tx, _) = broadcast::channel::<Arc<str>>(64);
        let welcome: Arc<str> = Arc::from(encode_welcome(&layout.sensors, wall_s()));

        let mut threads = Vec::new();
        let io = {
            let (shared, tx, max) = (Arc::clone(&shared), tx.clone(), cfg.max_clients);
            std::thread::Builder::new()
                .name("xela-server".into())
                .spawn(move || serve(&shared, std_listener, &tx, &welcome, max))
        };
        let layout = Arc::new(layout);
        let latest = Arc::new(Mutex::new(Snapshot::new(&layout)));
        let sampler = {
            let (shared, cfg, layout, latest) =
                (Arc::clone(&shared), cfg.clone(), Arc::clone(&layout), Arc::clone(&latest));
            std::thread::Builder::new()
                .name("xela-sampler".into())
                .spawn(move || sample_loop(&shared, &twin, &cfg, &layout, &latest))
        };
        let emit = {
            let (shared, cfg) = (Arc::clone(&shared), cfg.clone());
            std::thread::Builder::new()
                .name("xela-emitter".into())
                .spawn(move || emit_loop(&shared, &latest, &cfg, &layout, &tx))
        };
        for t in [io, sampler, emit] {
            match t {
                Ok(h) => threads.push(h),
                Err(e) => {
                    shared.stop.store(true, Relaxed);
                    return Err(SimError::Config(format!("xela emulation: threads: {e}")));
                }
            }
        }
        info!(%local_addr, rate_hz = cfg.rate_hz, "xela emulation: WebSocket server");
        Ok(Self { shared, local_addr, threads })
    }

    #[must_use]
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// The URL a client connects to.
    #[must_use]
    pub fn url(&self) -> String {
        format!("ws://{}", self.local_addr)
    }

    pub fn set_streaming(&self, on: bool) {
        self.shared.streaming.store(on, Relaxed);
    }

    pub fn drop_clients(&self) {
        self.shared.generation.fetch_add(1, Relaxed);
    }

    #[must_use]
    pub fn counters(&self) -> &XelaCounters {
        &self.shared.counters
    }

    #[must_use]
    pub fn clients(&self) -> u64 {
        self.shared.clients.load(Relaxed)
    }
}

impl Drop for XelaEmulator {
    fn drop(&mut self) {
        self.shared.stop.store(true, Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// The newest sample of the taxel model, in the stream's units.
#[derive(Debug, Clone, PartialEq)]
struct Snapshot {
    raw: Vec<Vec<[u16; 3]>>,
    cal: Vec<Vec<[f64; 3]>>,
    /// Taken from the model (not the zeros before the sampler's first copy).
    filled: bool,
    /// When the sampler took it (wall clock, s since the epoch): the frames' `time`, so that
    /// a sample repeated while the physics is behind keeps the time it was measured.
    time_s: f64,
}

impl Snapshot {
    fn new(layout: &Layout) -> Self {
        let n = layout.sensors.len();
        let taxels = layout.sensors.first().map_or(0, |s| s.taxels);
        Self { raw: vec![vec![[0; 3]; taxels]; n], cal: vec![vec![[0.0; 3]; taxels]; n], filled: false, time_s: 0.0 }
    }
}

/// Longest wait of the sampler for a physics step (a twin that is not stepping).
const SAMPLER_IDLE: Duration = Duration::from_millis(5);

/// The one thread of the emulation that locks the twin: after every physics step, a new
/// sample of the taxel model is converted and handed to the emitter.
fn sample_loop(s: &Shared, twin: &SharedTwin, cfg: &XelaEmulatorConfig, layout: &Layout, latest: &Mutex<Snapshot>) {
    let mut snap = Snapshot::new(layout);
    let n = snap.raw.len();
    let taxels = snap.raw.first().map_or(0, Vec::len);
    let mut last_index = None;
    while !s.stop.load(Relaxed) {
        let (step, changed) = twin.with(|t| {
            let array = t.tactile_array();
            let sample = array.sample();
            if last_index == Some(sample.index) {
                return (t.step_index(), false);
            }
            last_index = Some(sample.index);
            for (k, tip) in sample.fingertips.iter().enumerate().take(n) {
                for (j, r) in tip.raw.iter().enumerate().take(taxels) {
                    for axis in 0..3 {
                        let v = (i64::from(r[axis]) + i64::from(layout.offset)).clamp(0, i64::from(u16::MAX));
                        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
                        {
                            snap.raw[k][j][axis] = v as u16;
                        }
                        if cfg.send_calibrated {
                            let rest = array.rest_counts(k, j).map_or(0.0, |rest| rest[axis]);
                            snap.cal[k][j][axis] = (f64::from(r[axis]) - rest) / layout.gains[axis];
                        }
                    }
                }
            }
            (t.step_index(), true)
        });
        snap.filled = true;
        if changed {
            snap.time_s = wall_s();
            latest.lock().unwrap_or_else(PoisonError::into_inner).clone_from(&snap);
        }
        let _ = twin.wait_step(step, SAMPLER_IDLE);
    }
}

fn emit_loop(
    s: &Shared,
    latest: &Mutex<Snapshot>,
    cfg: &XelaEmulatorConfig,
    layout: &Layout,
    tx: &broadcast::Sender<Arc<str>>,
) {
    let period = Duration::from_secs_f64(1.0 / cfg.rate_hz);
    let mut next = Instant::now();
    let mut number = 0u64;
    let n = layout.sensors.len();
    let mut snap = Snapshot::new(layout);
    let mut text = String::with_capacity(4096);
    while !s.stop.load(Relaxed) {
        let now = Instant::now();
        if now < next {
            // Short sleeps, so that a stop is noticed soon at any rate.
            std::thread::sleep((next - now).min(Duration::from_millis(20)));
            continue;
        }
        // An absolute schedule keeps the mean rate through late wake-ups; far behind, the
        // missed frames are skipped (counted) instead of sent in a burst of equal samples.
        next += period;
        if now.saturating_duration_since(next) > MAX_BACKLOG {
            #[allow(clippy::cast_possible_truncation)]
            let missed = (now.saturating_duration_since(next).as_secs_f64() / period.as_secs_f64()) as u64;
            s.counters.skipped_frames.fetch_add(missed, Relaxed);
            next = now + period;
        }
        if !s.streaming.load(Relaxed) {
            continue;
        }
        snap.clone_from(&latest.lock().unwrap_or_else(PoisonError::into_inner));
        if !snap.filled {
            // The sampler has not copied the model yet: no frame of zeros.
            continue;
        }
        let t = snap.time_s;
        number += 1;
        #[allow(clippy::cast_possible_truncation)]
        let sensors: Vec<SensorOut<'_>> = (0..n)
            .map(|k| SensorOut {
                key: k as u32 + 1,
                model: &layout.model,
                time_s: t,
                raw: &snap.raw[k],
                calibrated: if cfg.send_calibrated { Some(&snap.cal[k]) } else { None },
            })
            .collect();
        encode_frame(&mut text, number, t, &sensors);
        s.counters.frames.fetch_add(1, Relaxed);
        // No receiver is fine: nobody is connected.
        let _ = tx.send(Arc::from(text.as_str()));
    }
}

fn serve(
    s: &Arc<Shared>,
    listener: std::net::TcpListener,
    tx: &broadcast::Sender<Arc<str>>,
    welcome: &Arc<str>,
    max_clients: usize,
) {
    let rt = match tokio::runtime::Builder::new_current_thread().enable_all().build() {
        Ok(rt) => rt,
        Err(e) => {
            warn!("xela emulation: no runtime: {e}");
            return;
        }
    };
    rt.block_on(async {
        let listener = match tokio::net::TcpListener::from_std(listener) {
            Ok(l) => l,
            Err(e) => {
                warn!("xela emulation: {e}");
                return;
            }
        };
        let mut tick = tokio::time::interval(Duration::from_millis(50));
        loop {
            tokio::select! {
                _ = tick.tick() => {
                    if s.stop.load(Relaxed) {
                        return;
                    }
                }
                accepted = listener.accept() => {
                    let Ok((tcp, peer)) = accepted else { continue };
                    if s.clients.load(Relaxed) >= max_clients as u64 {
                        s.counters.refused_connections.fetch_add(1, Relaxed);
                        continue;
                    }
                    let _ = tcp.set_nodelay(true);
                    s.counters.connections.fetch_add(1, Relaxed);
                    s.clients.fetch_add(1, Relaxed);
                    let (s2, rx, welcome) = (Arc::clone(s), tx.subscribe(), Arc::clone(welcome));
                    tokio::spawn(async move {
                        if let Err(e) = client(&s2, tcp, rx, &welcome).await {
                            debug!(%peer, "xela emulation: client ended: {e}");
                        }
                        s2.clients.fetch_sub(1, Relaxed);
                    });
                }
            }
        }
    });
}

async fn client(
    s: &Shared,
    tcp: tokio::net::TcpStream,
    mut rx: broadcast::Receiver<Arc<str>>,
    welcome: &str,
) -> Result<(), String> {
    let generation = s.generation.load(Relaxed);
    let ws = tokio::time::timeout(Duration::from_secs(5), tokio_tungstenite::accept_async(tcp))
        .await
        .map_err(|_| "handshake timed out".to_owned())?
        .map_err(|e| e.to_string())?;
    let (mut sink, mut stream) = ws.split();
    sink.send(WsMessage::text(welcome.to_owned())).await.map_err(|e| e.to_string())?;
    let mut tick = tokio::time::interval(Duration::from_millis(50));
    loop {
        tokio::select! {
            _ = tick.tick() => {
                if s.stop.load(Relaxed) || s.generation.load(Relaxed) != generation {
                    let _ = sink.close().await;
                    return Ok(());
                }
            }
            frame = rx.recv() => match frame {
                Ok(text) => sink.send(WsMessage::text(text.as_ref().to_owned())).await.map_err(|e| e.to_string())?,
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    s.counters.lagged_frames.fetch_add(n, Relaxed);
                }
                Err(broadcast::error::RecvError::Closed) => return Ok(()),
            },
            incoming = stream.next() => match incoming {
                None | Some(Ok(WsMessage::Close(_))) => return Ok(()),
                Some(Err(e)) => return Err(e.to_string()),
                Some(Ok(_)) => {
                    s.counters.client_messages.fetch_add(1, Relaxed);
                }
            },
        }
    }
}
