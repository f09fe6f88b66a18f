//! The socketcand server of the emulated hand: an accept thread, a reader and a writer thread
//! per client, the hand thread (position stream, torque watchdog) and the physics thread (the
//! only one that locks the twin). The hand thread runs on the wall clock, as the hand's
//! firmware does, and never waits for the twin: it streams the newest joint state the physics
//! thread sampled and leaves the motor torques for it to apply. When the twin's physics falls
//! behind real time it steps back to back and holds the twin's lock almost all the time; a
//! stream that took that lock for every cycle got it about once per physics step and fell to
//! ~300 Hz. Decoupled, the stream keeps the device's rate whatever the host's load and
//! repeats the latest state. Slow clients never hold the hand back: each has a bounded queue,
//! and frames that do not fit are dropped and counted (a CAN overrun).

use std::{
    io::{ErrorKind, Read, Write},
    net::{SocketAddr, TcpListener, TcpStream},
    sync::{
        Arc, Mutex, MutexGuard, PoisonError,
        atomic::{AtomicBool, AtomicU64, Ordering::Relaxed},
        mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel},
    },
    thread::JoinHandle,
    time::{Duration, Instant, SystemTime, UNIX_EPOCH},
};

use teleop_allegro::{
    CanFrame, FINGERS, HAND_DOF,
    socketcand::{ClientElement, Splitter, format_frame, parse_client},
};
use tracing::{debug, info, warn};

use super::{AllegroEmulatorConfig, hand::EmulatedHand};
use crate::{error::SimError, runner::SharedTwin};

const POLL: Duration = Duration::from_millis(50);

/// What the server counted (the hand's own counters are in [`super::HandCounters`]).
#[derive(Debug, Default)]
pub struct EmulatorCounters {
    pub connections: AtomicU64,
    pub refused_connections: AtomicU64,
    pub frames_to_clients: AtomicU64,
    /// Frames dropped because a client's queue was full.
    pub overruns: AtomicU64,
    /// Elements that did not parse, and commands out of order or unsupported.
    pub bad_elements: AtomicU64,
}

struct Client {
    id: u64,
    tx: SyncSender<Arc<str>>,
    /// When the client entered raw mode (frames flow after the handshake grace).
    raw_since: Option<Instant>,
}

struct Shared {
    cfg: AllegroEmulatorConfig,
    twin: SharedTwin,
    hand: Mutex<EmulatedHand>,
    clients: Mutex<Vec<Client>>,
    next_id: AtomicU64,
    stop: AtomicBool,
    streaming: AtomicBool,
    /// Bumped to close every connection.
    generation: AtomicU64,
    counters: EmulatorCounters,
    threads: Mutex<Vec<JoinHandle<()>>>,
    /// The hand's clock: seconds since the emulation started.
    epoch: Instant,
    /// The twin's newest hand joint angles, as the physics thread sampled them, and when
    /// (wall clock, s since the epoch): the time stamp of the position frames that carry them.
    latest_q: Mutex<([f64; HAND_DOF], f64)>,
    /// The hand's motor torques changed: the physics thread applies them to the twin.
    torques_dirty: AtomicBool,
}

fn relock<'a, T>(r: Result<MutexGuard<'a, T>, PoisonError<MutexGuard<'a, T>>>) -> MutexGuard<'a, T> {
    r.unwrap_or_else(PoisonError::into_inner)
}

fn wall_s() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

impl Shared {
    fn stopping(&self) -> bool {
        self.stop.load(Relaxed)
    }

    fn clock_s(&self) -> f64 {
        self.epoch.elapsed().as_secs_f64()
    }

    /// Sends `text` to every client in raw mode past its grace (except `except`).
    fn broadcast(&self, text: &str, frames: u64, except: Option<u64>) {
        let grace = Duration::from_secs_f64(self.cfg.handshake_grace_ms / 1e3);
        let text: Arc<str> = Arc::from(text);
        let mut clients = relock(self.clients.lock());
        clients.retain(|c| {
            if Some(c.id) == except || c.raw_since.is_none_or(|t| t.elapsed() < grace) {
                return true;
            }
            match c.tx.try_send(Arc::clone(&text)) {
                Ok(()) => {
                    self.counters.frames_to_clients.fetch_add(frames, Relaxed);
                    true
                }
                Err(TrySendError::Full(_)) => {
                    self.counters.overruns.fetch_add(frames, Relaxed);
                    true
                }
                Err(TrySendError::Disconnected(_)) => false,
            }
        });
    }

    fn broadcast_frames(&self, frames: &[CanFrame], except: Option<u64>) {
        self.broadcast_frames_at(frames, except, wall_s());
    }

    /// Sends `frames` stamped `t` (s since the epoch): a position frame carries the time its
    /// angles were measured, not the time it is sent. When the physics falls behind, the
    /// stream repeats the newest angles at its rate, each time with their own, older stamp.
    fn broadcast_frames_at(&self, frames: &[CanFrame], except: Option<u64>, t: f64) {
        if frames.is_empty() {
            return;
        }
        let mut text = String::with_capacity(48 * frames.len());
        for f in frames {
            format_frame(&mut text, f, t);
        }
        self.broadcast(&text, frames.len() as u64, except);
    }

    /// Hands the motors' new torques to the physics thread (never waits for the twin).
    fn torques_changed(&self) {
        self.torques_dirty.store(true, Relaxed);
    }

    /// The newest sampled joint angles and when they were sampled (never waits for the twin).
    fn hand_q(&self) -> ([f64; HAND_DOF], f64) {
        *relock(self.latest_q.lock())
    }

    fn spawn(self: &Arc<Self>, name: &str, f: impl FnOnce(Arc<Shared>) + Send + 'static) -> std::io::Result<()> {
        let me = Arc::clone(self);
        let handle = std::thread::Builder::new().name(name.into()).spawn(move || f(me))?;
        let mut threads = relock(self.threads.lock());
        threads.retain(|t| !t.is_finished());
        threads.push(handle);
        Ok(())
    }
}

/// The running emulation. Dropping it closes the port and stops its threads.
pub struct AllegroEmulator {
    shared: Arc<Shared>,
    local_addr: SocketAddr,
}

impl std::fmt::Debug for AllegroEmulator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "AllegroEmulator({})", self.local_addr)
    }
}

impl AllegroEmulator {
    /// Binds the configured address and starts serving `twin`'s hand.
    pub fn start(twin: SharedTwin, cfg: &AllegroEmulatorConfig) -> Result<Self, SimError> {
        cfg.validate().map_err(|e| SimError::Config(format!("allegro emulation: {e}")))?;
        if twin.with(|t| t.robot().is_none()) {
            return Err(SimError::NoRobot);
        }
        let listener = TcpListener::bind(&cfg.listen)
            .map_err(|e| SimError::Config(format!("allegro emulation: binding {}: {e}", cfg.listen)))?;
        let local_addr = listener.local_addr().map_err(|e| SimError::Config(format!("allegro emulation: {e}")))?;
        listener.set_nonblocking(true).map_err(|e| SimError::Config(format!("allegro emulation: {e}")))?;
        let q0 = twin.with(|t| t.hand_state().q_rad);
        let shared = Arc::new(Shared {
            cfg: cfg.clone(),
            twin,
            hand: Mutex::new(EmulatedHand::new(cfg.clone())),
            clients: Mutex::new(Vec::new()),
            next_id: AtomicU64::new(1),
            stop: AtomicBool::new(false),
            streaming: AtomicBool::new(true),
            generation: AtomicU64::new(0),
            counters: EmulatorCounters::default(),
            threads: Mutex::new(Vec::new()),
            epoch: Instant::now(),
            latest_q: Mutex::new((q0, wall_s())),
            torques_dirty: AtomicBool::new(false),
        });
        let spawned = shared
            .spawn("allegro-physics", |s| physics_loop(&s))
            .and_then(|()| shared.spawn("allegro-accept", move |s| accept_loop(&s, &listener)))
            .and_then(|()| shared.spawn("allegro-hand", |s| hand_loop(&s)));
        if let Err(e) = spawned {
            shared.stop.store(true, Relaxed);
            return Err(SimError::Config(format!("allegro emulation: threads: {e}")));
        }
        info!(%local_addr, channel = %cfg.channel, "allegro emulation: socketcand server");
        Ok(Self { shared, local_addr })
    }

    /// The bound address (useful with port 0).
    #[must_use]
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// Starts or stops the position stream (a hand that goes silent on the bus).
    pub fn set_streaming(&self, on: bool) {
        self.shared.streaming.store(on, Relaxed);
    }

    /// Closes every client connection (a cable pulled); new clients may connect.
    pub fn drop_clients(&self) {
        self.shared.generation.fetch_add(1, Relaxed);
        relock(self.shared.clients.lock()).clear();
    }

    /// The hand's state machine (servo, period, torques, counters).
    #[must_use]
    pub fn hand(&self) -> EmulatedHand {
        relock(self.shared.hand.lock()).clone()
    }

    #[must_use]
    pub fn counters(&self) -> &EmulatorCounters {
        &self.shared.counters
    }

    #[must_use]
    pub fn clients(&self) -> usize {
        relock(self.shared.clients.lock()).len()
    }
}

impl Drop for AllegroEmulator {
    fn drop(&mut self) {
        self.shared.stop.store(true, Relaxed);
        relock(self.shared.clients.lock()).clear();
        let threads: Vec<JoinHandle<()>> = std::mem::take(&mut *relock(self.shared.threads.lock()));
        for t in threads {
            let _ = t.join();
        }
    }
}

fn accept_loop(s: &Arc<Shared>, listener: &TcpListener) {
    while !s.stopping() {
        match listener.accept() {
            Ok((stream, peer)) => {
                if relock(s.clients.lock()).len() >= s.cfg.max_clients {
                    s.counters.refused_connections.fetch_add(1, Relaxed);
                    let mut stream = stream;
                    let _ = stream.write_all(b"< error too many clients >");
                    continue;
                }
                s.counters.connections.fetch_add(1, Relaxed);
                let id = s.next_id.fetch_add(1, Relaxed);
                debug!(%peer, id, "allegro emulation: client connected");
                if let Err(e) = start_client(s, stream, id) {
                    warn!("allegro emulation: client {peer}: {e}");
                }
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock => std::thread::sleep(Duration::from_millis(20)),
            Err(e) => {
                warn!("allegro emulation: accept: {e}");
                std::thread::sleep(POLL);
            }
        }
    }
}

fn start_client(s: &Arc<Shared>, stream: TcpStream, id: u64) -> std::io::Result<()> {
    stream.set_nonblocking(false)?;
    stream.set_nodelay(true)?;
    stream.set_read_timeout(Some(POLL))?;
    stream.set_write_timeout(Some(Duration::from_secs(2)))?;
    let writer = stream.try_clone()?;
    let (tx, rx) = sync_channel::<Arc<str>>(s.cfg.client_queue);
    // The greeting goes first, before the client is visible to the broadcasters.
    let _ = tx.try_send(Arc::from("< hi >"));
    relock(s.clients.lock()).push(Client { id, tx: tx.clone(), raw_since: None });
    s.spawn("allegro-client-tx", move |s| writer_loop(&s, writer, &rx))?;
    s.spawn("allegro-client-rx", move |s| reader_loop(&s, stream, id, &tx))?;
    Ok(())
}

fn writer_loop(s: &Shared, mut stream: TcpStream, rx: &Receiver<Arc<str>>) {
    while !s.stopping() {
        match rx.recv_timeout(POLL) {
            Ok(text) => {
                if stream.write_all(text.as_bytes()).is_err() {
                    break;
                }
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
    }
    let _ = stream.shutdown(std::net::Shutdown::Both);
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Greeted,
    Open,
    Raw,
}

fn reader_loop(s: &Shared, mut stream: TcpStream, id: u64, tx: &SyncSender<Arc<str>>) {
    let generation = s.generation.load(Relaxed);
    let mut splitter = Splitter::new();
    let mut buf = [0u8; 2048];
    let mut phase = Phase::Greeted;
    let reply = |text: &str| {
        let _ = tx.try_send(Arc::from(text));
    };
    'outer: while !s.stopping() && s.generation.load(Relaxed) == generation {
        match stream.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => splitter.push(&buf[..n]),
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted) => {
                continue;
            }
            Err(_) => break,
        }
        let discarded = splitter.discarded_bytes;
        while let Some(element) = splitter.next_element() {
            match (parse_client(&element), phase) {
                (Ok(ClientElement::Echo), _) => reply("< echo >"),
                (Ok(ClientElement::Open(bus)), Phase::Greeted) => {
                    if bus == s.cfg.channel {
                        phase = Phase::Open;
                        reply("< ok >");
                    } else {
                        s.counters.bad_elements.fetch_add(1, Relaxed);
                        reply("< error could not open bus >");
                    }
                }
                (Ok(ClientElement::RawMode), Phase::Open) => {
                    phase = Phase::Raw;
                    reply("< ok >");
                    if let Some(c) = relock(s.clients.lock()).iter_mut().find(|c| c.id == id) {
                        c.raw_since = Some(Instant::now());
                    }
                }
                (Ok(ClientElement::Send(frame)), Phase::Raw) => on_client_frame(s, &frame, id),
                (Ok(other), _) => {
                    s.counters.bad_elements.fetch_add(1, Relaxed);
                    let what = match other {
                        ClientElement::Unsupported(cmd) => format!("< error {cmd} not supported >"),
                        _ => "< error command out of order >".to_owned(),
                    };
                    reply(&what);
                }
                (Err(e), _) => {
                    s.counters.bad_elements.fetch_add(1, Relaxed);
                    debug!("allegro emulation: {e}");
                    reply("< error malformed >");
                }
            }
            if s.stopping() {
                break 'outer;
            }
        }
        if splitter.discarded_bytes > discarded {
            s.counters.bad_elements.fetch_add(1, Relaxed);
        }
    }
    relock(s.clients.lock()).retain(|c| c.id != id);
    let _ = stream.shutdown(std::net::Shutdown::Both);
    debug!(id, "allegro emulation: client gone");
}

fn on_client_frame(s: &Shared, frame: &CanFrame, from: u64) {
    // Other clients see it on the bus.
    s.broadcast_frames(std::slice::from_ref(frame), Some(from));
    let now_s = s.clock_s();
    let reaction = relock(s.hand.lock()).on_frame(frame, now_s);
    if reaction.torques_changed {
        s.torques_changed();
    }
    s.broadcast_frames(&reaction.replies, None);
    if let Some(finger) = reaction.position_request {
        let (q, sampled_s) = s.hand_q();
        let frame = relock(s.hand.lock()).position_frame(finger, &q);
        if let Some(f) = frame {
            s.broadcast_frames_at(std::slice::from_ref(&f), None, sampled_s);
        }
    }
}

/// Longest sleep of the hand thread: how soon it notices a stop or a new period.
const HAND_IDLE: Duration = Duration::from_millis(5);

/// Longest wait of the physics thread for a step: how soon it applies new torques to a twin
/// that is not stepping.
const PHYSICS_IDLE: Duration = Duration::from_millis(2);

/// The one thread that locks the twin: after every physics step it samples the hand's joint
/// angles for the stream and applies the motors' newest torques.
fn physics_loop(s: &Shared) {
    let mut last_step = None;
    while !s.stopping() {
        let torques = s.torques_dirty.swap(false, Relaxed).then(|| *relock(s.hand.lock()).torques_nm());
        let (q, step, applied) = s.twin.with(|t| {
            let applied = torques.map(|tq| t.set_hand_torques(tq));
            (t.hand_state().q_rad, t.step_index(), applied)
        });
        if let Some(Err(e)) = applied {
            debug!("allegro emulation: torques not applied: {e}");
        }
        // Stamped once per physics step: a pass that only applied torques re-reads the same
        // step, whose angles are no newer.
        if last_step != Some(step) {
            last_step = Some(step);
            *relock(s.latest_q.lock()) = (q, wall_s());
        }
        if !s.torques_dirty.load(Relaxed) {
            let _ = s.twin.wait_step(step, PHYSICS_IDLE);
        }
    }
}

fn hand_loop(s: &Shared) {
    let mut frames: Vec<CanFrame> = Vec::with_capacity(FINGERS);
    while !s.stopping() {
        let now_s = s.clock_s();
        let (zeroed, due, next_s) = {
            let mut hand = relock(s.hand.lock());
            let zeroed = hand.watchdog(now_s);
            // A silenced hand keeps its schedule (it is still running, just not heard).
            let due = hand.stream_due(now_s);
            (zeroed, due && s.streaming.load(Relaxed), hand.next_event_s())
        };
        if zeroed {
            s.torques_changed();
        }
        if due {
            // The newest state of the physics, however far behind real time it is.
            let (q, sampled_s) = s.hand_q();
            frames.clear();
            let hand = relock(s.hand.lock());
            frames.extend((0..FINGERS).filter_map(|f| hand.position_frame(f, &q)));
            drop(hand);
            s.broadcast_frames_at(&frames, None, sampled_s);
            // Another cycle may be due at once (catching up after a late wake-up).
            continue;
        }
        let left_s = next_s.map_or(HAND_IDLE.as_secs_f64(), |t| t - s.clock_s());
        std::thread::sleep(Duration::from_secs_f64(left_s.clamp(1e-4, HAND_IDLE.as_secs_f64())));
    }
}
