//! The connection thread and its handle.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use teleop_rtde::control::{cmd, handshake, robot_mode, safety_mode};
use tokio::sync::{mpsc, watch};

use crate::connection::{Command, CommandWriter, Session, upload_program};
use crate::dashboard::Dashboard;
use crate::error::DriverError;
use crate::state::{ControllerVersion, DriverEvent, RobotState};
use crate::{Ur5DriverConfig, script};

fn now_ns() -> i64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX))
}

fn relock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// Counters of the driver.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct DriverStats {
    pub connects: u64,
    pub disconnects: u64,
    pub state_packages: u64,
    pub servo_commands: u64,
    pub keepalive_packages: u64,
    pub refused_commands: u64,
    pub program_uploads: u64,
}

#[derive(Default)]
struct Counters {
    connects: AtomicU64,
    disconnects: AtomicU64,
    state_packages: AtomicU64,
    servo_commands: AtomicU64,
    keepalive_packages: AtomicU64,
    refused_commands: AtomicU64,
    program_uploads: AtomicU64,
}

fn bump(a: &AtomicU64) {
    a.fetch_add(1, Ordering::Relaxed);
}

/// The link to the controller as the command side sees it.
struct Link {
    writer: Option<CommandWriter>,
    /// The command the program reads (re-sent every cycle as the keep-alive).
    current: Command,
    sent_this_cycle: bool,
    /// The control program runs, its watchdog is armed: commands are accepted.
    ready: bool,
}

struct Inner {
    config: Ur5DriverConfig,
    stop: AtomicBool,
    link: Mutex<Link>,
    events: mpsc::UnboundedSender<DriverEvent>,
    state: watch::Sender<Option<RobotState>>,
    counters: Counters,
    /// Command-to-wire latencies (ns) of servo targets that carried an origin stamp.
    latencies_ns: Mutex<Vec<i64>>,
}

impl Inner {
    fn event(&self, e: DriverEvent) {
        tracing::info!(target: "ur5", "{e:?}");
        let _ = self.events.send(e);
    }
}

/// The UR5 driver: a thread that keeps a session with the controller. Dropping it stops
/// the program on the controller (stop script) and the thread.
pub struct Ur5Driver {
    inner: Arc<Inner>,
    thread: Option<JoinHandle<()>>,
    events: Mutex<Option<mpsc::UnboundedReceiver<DriverEvent>>>,
    state: watch::Receiver<Option<RobotState>>,
}

impl std::fmt::Debug for Ur5Driver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ur5Driver").field("host", &self.inner.config.host).finish_non_exhaustive()
    }
}

impl Ur5Driver {
    /// Starts the connection thread (it connects, and reconnects, on its own).
    pub fn start(config: Ur5DriverConfig) -> Result<Self, DriverError> {
        let (events_tx, events_rx) = mpsc::unbounded_channel();
        let (state_tx, state_rx) = watch::channel(None);
        let inner = Arc::new(Inner {
            config,
            stop: AtomicBool::new(false),
            link: Mutex::new(Link { writer: None, current: Command::None, sent_this_cycle: false, ready: false }),
            events: events_tx,
            state: state_tx,
            counters: Counters::default(),
            latencies_ns: Mutex::new(Vec::new()),
        });
        let thread = {
            let inner = inner.clone();
            std::thread::Builder::new()
                .name("ur5-driver".into())
                .spawn(move || run(&inner))
                .map_err(DriverError::io("starting the driver thread"))?
        };
        Ok(Self { inner, thread: Some(thread), events: Mutex::new(Some(events_rx)), state: state_rx })
    }

    /// The event stream (once; later calls return `None`).
    pub fn take_events(&self) -> Option<mpsc::UnboundedReceiver<DriverEvent>> {
        relock(&self.events).take()
    }

    /// The latest robot state (`None` while disconnected).
    #[must_use]
    pub fn state(&self) -> Option<RobotState> {
        self.state.borrow().clone()
    }

    /// A receiver that wakes on every state package.
    #[must_use]
    pub fn subscribe_state(&self) -> watch::Receiver<Option<RobotState>> {
        self.state.clone()
    }

    /// Whether commands are accepted (connected, program running, watchdog armed).
    #[must_use]
    pub fn is_ready(&self) -> bool {
        relock(&self.inner.link).ready
    }

    fn command(&self, c: Command) -> Result<(), DriverError> {
        let mut link = relock(&self.inner.link);
        if !link.ready {
            bump(&self.inner.counters.refused_commands);
            return Err(if link.writer.is_some() { DriverError::ProgramNotRunning } else { DriverError::NotConnected });
        }
        let servo = self.inner.config.servo;
        let Some(w) = link.writer.as_mut() else {
            bump(&self.inner.counters.refused_commands);
            return Err(DriverError::NotConnected);
        };
        w.send(c, &servo)?;
        link.current = c;
        link.sent_this_cycle = true;
        Ok(())
    }

    /// The newest joint target (servoJ). `origin_stamp_ns` (wall clock, ns since the epoch;
    /// 0 for none) is the stamp of the command it came from, for latency figures.
    pub fn servo_j(&self, q_rad: [f64; 6], origin_stamp_ns: i64) -> Result<(), DriverError> {
        if q_rad.iter().any(|v| !v.is_finite()) {
            bump(&self.inner.counters.refused_commands);
            return Err(DriverError::NonFinite);
        }
        self.command(Command::Servo(q_rad))?;
        bump(&self.inner.counters.servo_commands);
        if origin_stamp_ns > 0 {
            let mut l = relock(&self.inner.latencies_ns);
            if l.len() < 1_000_000 {
                l.push(now_ns() - origin_stamp_ns);
            }
        }
        Ok(())
    }

    /// speedJ: joint speeds reached with `acceleration_rad_s2`.
    pub fn speed_j(&self, qd_rad_s: [f64; 6], acceleration_rad_s2: f64) -> Result<(), DriverError> {
        if qd_rad_s.iter().any(|v| !v.is_finite()) || !acceleration_rad_s2.is_finite() {
            bump(&self.inner.counters.refused_commands);
            return Err(DriverError::NonFinite);
        }
        self.command(Command::Speed { qd: qd_rad_s, acceleration: acceleration_rad_s2 })
    }

    /// stopJ: decelerate to a stand-still.
    pub fn stop_j(&self, deceleration_rad_s2: f64) -> Result<(), DriverError> {
        self.command(Command::Stop { code: cmd::STOPJ, deceleration: deceleration_rad_s2 })
    }

    pub fn servo_stop(&self, deceleration_rad_s2: f64) -> Result<(), DriverError> {
        self.command(Command::Stop { code: cmd::SERVO_STOP, deceleration: deceleration_rad_s2 })
    }

    pub fn speed_stop(&self, deceleration_rad_s2: f64) -> Result<(), DriverError> {
        self.command(Command::Stop { code: cmd::SPEED_STOP, deceleration: deceleration_rad_s2 })
    }

    /// Asks the dashboard to unlock a protective stop; its reply.
    pub fn unlock_protective_stop(&self) -> Result<String, DriverError> {
        Dashboard::connect(&self.inner.config)?.ask("unlock protective stop")
    }

    #[must_use]
    pub fn stats(&self) -> DriverStats {
        let c = &self.inner.counters;
        let g = |a: &AtomicU64| a.load(Ordering::Relaxed);
        DriverStats {
            connects: g(&c.connects),
            disconnects: g(&c.disconnects),
            state_packages: g(&c.state_packages),
            servo_commands: g(&c.servo_commands),
            keepalive_packages: g(&c.keepalive_packages),
            refused_commands: g(&c.refused_commands),
            program_uploads: g(&c.program_uploads),
        }
    }

    /// Takes the command-to-wire latencies recorded so far (ns).
    #[must_use]
    pub fn take_latencies_ns(&self) -> Vec<i64> {
        std::mem::take(&mut *relock(&self.inner.latencies_ns))
    }

    /// Stops the program on the controller and the thread.
    pub fn shutdown(mut self) {
        self.halt();
    }

    fn halt(&mut self) {
        self.inner.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for Ur5Driver {
    fn drop(&mut self) {
        self.halt();
    }
}

/// Sleeps up to `d`, waking early on stop.
fn nap(inner: &Inner, d: Duration) {
    let end = Instant::now() + d;
    while !inner.stop.load(Ordering::SeqCst) && Instant::now() < end {
        std::thread::sleep(Duration::from_millis(10).min(end.saturating_duration_since(Instant::now())));
    }
}

fn run(inner: &Inner) {
    let cfg = &inner.config;
    let mut backoff = Duration::from_millis(cfg.reconnect_initial_ms.max(1));
    let mut connected_once = false;
    let mut outage_reported = false;
    while !inner.stop.load(Ordering::SeqCst) {
        match open(inner) {
            Ok((session, version)) => {
                bump(&inner.counters.connects);
                backoff = Duration::from_millis(cfg.reconnect_initial_ms.max(1));
                if connected_once {
                    inner.event(DriverEvent::Reconnected);
                } else {
                    inner.event(DriverEvent::Connected { version, frequency_hz: session.frequency_hz });
                }
                connected_once = true;
                let reason = stream(inner, session);
                {
                    let mut link = relock(&inner.link);
                    link.writer = None;
                    link.ready = false;
                    link.current = Command::None;
                }
                inner.state.send_replace(None);
                if inner.stop.load(Ordering::SeqCst) {
                    break;
                }
                bump(&inner.counters.disconnects);
                inner.event(DriverEvent::Disconnected { reason });
                outage_reported = true;
            }
            Err(e) => {
                if !outage_reported {
                    inner.event(DriverEvent::Disconnected { reason: e.to_string() });
                    outage_reported = true;
                }
                tracing::debug!(target: "ur5", "connecting: {e}; retry in {backoff:?}");
                nap(inner, backoff);
                backoff = (backoff * 2).min(Duration::from_millis(cfg.reconnect_max_ms.max(cfg.reconnect_initial_ms)));
            }
        }
    }
}

fn open(inner: &Inner) -> Result<(Session, ControllerVersion), DriverError> {
    let cfg = &inner.config;
    if cfg.use_dashboard {
        let (_, robot, safety) = Dashboard::connect(cfg)?.status()?;
        if robot != robot_mode::RUNNING {
            return Err(DriverError::NotReady(format!("robot mode {}", robot_mode::name(robot))));
        }
        if safety_mode::is_stopped(safety) && safety != safety_mode::PROTECTIVE_STOP {
            return Err(DriverError::NotReady(format!("safety mode {}", safety_mode::name(safety))));
        }
    }
    let session = Session::open(cfg)?;
    let writer = session.writer()?;
    let version = session.version;
    let mut link = relock(&inner.link);
    link.writer = Some(writer);
    link.current = Command::None;
    link.ready = false;
    Ok((session, version))
}

/// Where the control program is.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    /// Another program runs: it was told to stop.
    StoppingOld {
        since: Instant,
    },
    /// Upload when the robot allows it (not before `after`).
    Upload {
        after: Instant,
    },
    Starting {
        since: Instant,
    },
    Arming {
        since: Instant,
    },
    Clearing {
        since: Instant,
    },
    Ready,
}

/// Streams until the connection is lost; the reason.
fn stream(inner: &Inner, mut session: Session) -> String {
    let cfg = &inner.config;
    let timeout = Duration::from_millis(cfg.state_timeout_ms.max(10));
    let start_timeout = Duration::from_millis(cfg.program_start_timeout_ms.max(100));
    let mut last_rx = Instant::now();
    let mut phase: Option<Phase> = None;
    let mut prev: Option<RobotState> = None;
    let program = script::control_program();
    loop {
        if inner.stop.load(Ordering::SeqCst) {
            let mut link = relock(&inner.link);
            link.ready = false;
            if let Some(w) = link.writer.as_mut() {
                let _ = w.send(Command::StopScript, &cfg.servo);
            }
            session.close();
            return "driver stopped".into();
        }
        let state = match session.read_state(Instant::now() + Duration::from_millis(20)) {
            Ok(Some(s)) => s,
            Ok(None) => {
                if last_rx.elapsed() > timeout {
                    session.close();
                    return format!("no data from the controller for {} ms", timeout.as_millis());
                }
                continue;
            }
            Err(e) => {
                session.close();
                return e.to_string();
            }
        };
        last_rx = Instant::now();
        bump(&inner.counters.state_packages);
        report_transitions(inner, prev.as_ref(), &state);
        let now = Instant::now();
        let reg = state.program_register;
        let running = state.program_running();
        let next = match phase {
            None if running => Some(
                set(inner, Command::StopScript)
                    .map_or(Phase::Upload { after: now }, |()| Phase::StoppingOld { since: now }),
            ),
            None => Some(Phase::Upload { after: now }),
            Some(Phase::StoppingOld { since }) if !running || now - since > Duration::from_secs(1) => {
                let _ = set(inner, Command::None);
                Some(Phase::Upload { after: now })
            }
            Some(Phase::Upload { after })
                if now >= after && state.robot_mode == robot_mode::RUNNING && !state.safety_stopped() =>
            {
                let _ = set(inner, Command::None);
                bump(&inner.counters.program_uploads);
                match upload_program(cfg, &program) {
                    Ok(()) => Some(Phase::Starting { since: now }),
                    Err(e) => {
                        tracing::warn!(target: "ur5", "uploading the control program: {e}");
                        Some(Phase::Upload { after: now + Duration::from_millis(500) })
                    }
                }
            }
            Some(Phase::Starting { .. }) if running && reg == handshake::READY => {
                if cfg.watchdog_min_hz > 0.0 {
                    let _ = set(inner, Command::Watchdog { min_hz: cfg.watchdog_min_hz });
                    Some(Phase::Arming { since: now })
                } else {
                    Some(make_ready(inner))
                }
            }
            Some(Phase::Starting { since } | Phase::Arming { since } | Phase::Clearing { since })
                if now - since > start_timeout =>
            {
                tracing::warn!(target: "ur5", "the control program did not start in {start_timeout:?}; uploading again");
                Some(Phase::Upload { after: now })
            }
            Some(Phase::Arming { .. }) if reg == handshake::DONE => {
                let _ = set(inner, Command::None);
                Some(Phase::Clearing { since: now })
            }
            Some(Phase::Clearing { .. }) if reg == handshake::READY => Some(make_ready(inner)),
            Some(Phase::Ready) if !running => {
                {
                    let mut link = relock(&inner.link);
                    link.ready = false;
                    link.current = Command::None;
                }
                inner.event(DriverEvent::ProgramStopped);
                Some(Phase::Upload { after: now + Duration::from_millis(200) })
            }
            other => other,
        };
        phase = next;
        // The keep-alive: the current command once per cycle, unless a command went out.
        {
            let mut link = relock(&inner.link);
            if phase == Some(Phase::Ready) && !link.current.is_streaming() && reg == handshake::DONE {
                link.current = Command::None;
                link.sent_this_cycle = false;
            }
            let mut failed = None;
            if !link.sent_this_cycle {
                let c = link.current;
                if let Some(w) = link.writer.as_mut() {
                    match w.send(c, &cfg.servo) {
                        Ok(()) => bump(&inner.counters.keepalive_packages),
                        Err(e) => failed = Some(e.to_string()),
                    }
                }
            }
            link.sent_this_cycle = false;
            drop(link);
            if let Some(e) = failed {
                session.close();
                return e;
            }
        }
        inner.state.send_replace(Some(state.clone()));
        prev = Some(state);
    }
}

fn set(inner: &Inner, c: Command) -> Result<(), DriverError> {
    let mut link = relock(&inner.link);
    link.current = c;
    let servo = inner.config.servo;
    let w = link.writer.as_mut().ok_or(DriverError::NotConnected)?;
    w.send(c, &servo)?;
    link.sent_this_cycle = true;
    Ok(())
}

fn make_ready(inner: &Inner) -> Phase {
    let mut link = relock(&inner.link);
    link.ready = true;
    link.current = Command::None;
    drop(link);
    inner.event(DriverEvent::ProgramReady);
    Phase::Ready
}

fn report_transitions(inner: &Inner, prev: Option<&RobotState>, now: &RobotState) {
    let (p_safety, p_robot) =
        prev.map_or((safety_mode::NORMAL, robot_mode::RUNNING), |p| (p.safety_mode, p.robot_mode));
    if now.safety_mode != p_safety {
        match now.safety_mode {
            safety_mode::PROTECTIVE_STOP => inner.event(DriverEvent::ProtectiveStop),
            safety_mode::SYSTEM_EMERGENCY_STOP | safety_mode::ROBOT_EMERGENCY_STOP => {
                inner.event(DriverEvent::EmergencyStop { safety_mode: now.safety_mode })
            }
            safety_mode::NORMAL | safety_mode::REDUCED if safety_mode::is_stopped(p_safety) => {
                inner.event(DriverEvent::ProtectiveStopCleared)
            }
            _ => {}
        }
    }
    if now.robot_mode != p_robot && now.robot_mode != robot_mode::RUNNING {
        inner.event(DriverEvent::RobotNotRunning { robot_mode: now.robot_mode });
    }
}
