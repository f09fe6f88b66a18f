//! The driver: one thread that owns the CAN bus. It runs the start-up sequence (system off,
//! hand-info request, set period, system on), decodes the position stream, and once all four
//! fingers have reported it computes the PD torques and sends the four torque frames, so the
//! control loop runs at the hand's stream rate. No positions, no torques: when the stream
//! stops the driver sends nothing and reports it, and the hand's own watchdog (or, on the
//! twin, its emulation) zeroes the motors. On stop it sends zero torques, period 0 and system
//! off.
//!
//! The thread allocates nothing per cycle; the rest of the process talks to it through a
//! [`DriverHandle`] (a command slot in, a reading out, a condition variable per cycle).

use std::{
    sync::{
        Arc, Condvar, Mutex, MutexGuard, PoisonError,
        atomic::{AtomicBool, Ordering},
    },
    thread::JoinHandle,
    time::{Duration, Instant, SystemTime, UNIX_EPOCH},
};

use tracing::{debug, info, warn};

use crate::{
    codec::{FINGERS, HAND_DOF, HandInfo, JOINTS_PER_FINGER, Message, counts_to_rad},
    config::DriverConfig,
    error::{CanError, DriverError},
    transport::{CanBus, TransportStats},
};

/// What the hand control asks of the driver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointCommand {
    pub targets_rad: [f64; HAND_DOF],
    /// Upper bound of |torque| for this command (the watchdog lowers it to relax), N·m.
    pub torque_limit_nm: f64,
    /// `false`: zero torque on every joint (the motors are passive).
    pub enabled: bool,
}

impl Default for JointCommand {
    fn default() -> Self {
        Self { targets_rad: [0.0; HAND_DOF], torque_limit_nm: 0.0, enabled: false }
    }
}

/// Where the driver is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriverStatus {
    /// Opening the transport.
    Connecting,
    /// Start-up sequence sent, waiting for the first complete position cycle.
    Starting,
    /// Positions arrive and torques go out at the stream rate.
    Running,
    /// No complete position cycle within the stream timeout: no torque is sent.
    StreamLost,
    /// The transport failed or closed; reconnecting.
    Disconnected,
    /// Shut down on request.
    Stopped,
}

/// What the driver counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DriverCounters {
    pub cycles: u64,
    pub stream_losses: u64,
    pub restarts: u64,
    pub connects: u64,
    pub connect_failures: u64,
    /// Frames that are not valid Allegro messages.
    pub malformed_frames: u64,
    /// Valid frames for another hand id, or commands echoed by other bus clients.
    pub foreign_frames: u64,
    pub send_errors: u64,
    /// Targets that were outside the joint limits and clamped.
    pub clamped_targets: u64,
    /// Non-finite targets (replaced by the measured position: no torque from them).
    pub invalid_targets: u64,
    /// Cycles whose transport stamp was more than [`MAX_STAMP_SKEW_NS`] from this host's
    /// clock (a server on another clock): stamped on processing instead.
    pub unsynced_stamps: u64,
}

/// A transport stamp farther than this from this host's clock is not on its clock (a backlog
/// behind a held-up driver thread is far shorter).
pub const MAX_STAMP_SKEW_NS: i64 = 2_000_000_000;

/// The latest state of the hand as the driver sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandReading {
    pub status: DriverStatus,
    pub q_rad: [f64; HAND_DOF],
    pub qd_rad_s: [f64; HAND_DOF],
    /// Targets after the joint-limit clamp.
    pub targets_rad: [f64; HAND_DOF],
    /// Torques sent (what the PWM values stand for), N·m.
    pub torque_nm: [f64; HAND_DOF],
    pub pwm: [i16; HAND_DOF],
    /// When the positions of the last complete cycle were measured, ns since the UNIX epoch
    /// (0: none yet): the transport's receive stamp of the set's last frame when it carries
    /// one (socketcand), else the time the driver processed it. A driver thread held up by a
    /// loaded host works through a backlog of frames; stamping them on processing would
    /// date each posture late by the backlog, and whatever is placed with the postures
    /// (contacts, by forward kinematics at a tactile reading's time) would land where the
    /// finger was earlier.
    pub stamp_ns: i64,
    pub hand_info: Option<HandInfo>,
    pub counters: DriverCounters,
    pub transport: TransportStats,
}

impl Default for HandReading {
    fn default() -> Self {
        Self {
            status: DriverStatus::Connecting,
            q_rad: [0.0; HAND_DOF],
            qd_rad_s: [0.0; HAND_DOF],
            targets_rad: [0.0; HAND_DOF],
            torque_nm: [0.0; HAND_DOF],
            pwm: [0; HAND_DOF],
            stamp_ns: 0,
            hand_info: None,
            counters: DriverCounters::default(),
            transport: TransportStats::default(),
        }
    }
}

pub(crate) fn now_ns() -> i64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX))
}

fn relock<'a, T>(r: Result<MutexGuard<'a, T>, PoisonError<MutexGuard<'a, T>>>) -> MutexGuard<'a, T> {
    r.unwrap_or_else(PoisonError::into_inner)
}

#[derive(Debug, Default)]
struct Shared {
    command: Mutex<JointCommand>,
    reading: Mutex<HandReading>,
    cycled: Condvar,
    stop: AtomicBool,
}

/// The process's side of the driver. Cheap to clone.
#[derive(Debug, Clone)]
pub struct DriverHandle {
    shared: Arc<Shared>,
}

impl DriverHandle {
    /// Replaces the command; the next cycle uses it.
    pub fn set_command(&self, command: JointCommand) {
        *relock(self.shared.command.lock()) = command;
    }

    #[must_use]
    pub fn command(&self) -> JointCommand {
        *relock(self.shared.command.lock())
    }

    #[must_use]
    pub fn reading(&self) -> HandReading {
        *relock(self.shared.reading.lock())
    }

    /// Waits until more than `after` cycles ran (or the status changed); returns the reading,
    /// or `None` on timeout.
    #[must_use]
    pub fn wait_cycle(&self, after: u64, timeout: Duration) -> Option<HandReading> {
        let guard = relock(self.shared.reading.lock());
        let (guard, res) = self
            .shared
            .cycled
            .wait_timeout_while(guard, timeout, |r| r.counters.cycles <= after)
            .unwrap_or_else(PoisonError::into_inner);
        if res.timed_out() && guard.counters.cycles <= after { None } else { Some(*guard) }
    }
}

/// Opens the bus; called again after every failure.
pub type BusOpener = Box<dyn FnMut() -> Result<Box<dyn CanBus>, CanError> + Send>;

/// The driver thread. Dropping it stops the hand (shutdown sequence) and joins the thread.
#[derive(Debug)]
pub struct AllegroDriver {
    handle: DriverHandle,
    thread: Option<JoinHandle<()>>,
}

impl AllegroDriver {
    /// Starts the driver on the configured transport.
    pub fn start(config: DriverConfig) -> Result<Self, DriverError> {
        let can = config.can.clone();
        Self::start_with(config, Box::new(move || can.open()))
    }

    /// Starts the driver on buses made by `opener` (tests use in-memory buses).
    pub fn start_with(config: DriverConfig, opener: BusOpener) -> Result<Self, DriverError> {
        config.validate().map_err(DriverError::Config)?;
        let shared = Arc::new(Shared::default());
        let handle = DriverHandle { shared: Arc::clone(&shared) };
        let thread = std::thread::Builder::new()
            .name("allegro-can".into())
            .spawn(move || {
                let mut worker = Worker::new(config, shared);
                worker.run(opener);
            })
            .map_err(DriverError::Thread)?;
        Ok(Self { handle, thread: Some(thread) })
    }

    #[must_use]
    pub fn handle(&self) -> DriverHandle {
        self.handle.clone()
    }

    /// Runs the shutdown sequence and waits for the thread.
    pub fn stop(mut self) {
        self.halt();
    }

    fn halt(&mut self) {
        self.handle.shared.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for AllegroDriver {
    fn drop(&mut self) {
        self.halt();
    }
}

/// Longest single wait, so that a stop request is seen promptly.
const POLL: Duration = Duration::from_millis(10);

struct Worker {
    cfg: DriverConfig,
    shared: Arc<Shared>,
    reading: HandReading,
    raw_q: [f64; HAND_DOF],
    /// The transport's stamp of the newest position frame of the set being collected.
    raw_stamp_ns: Option<i64>,
    reported: u8,
    have_previous: bool,
    filter_alpha: f64,
}

enum SessionEnd {
    Stopped,
    Failed(CanError),
}

impl Worker {
    fn new(cfg: DriverConfig, shared: Arc<Shared>) -> Self {
        let dt = cfg.period_s();
        let tau = 1.0 / (2.0 * std::f64::consts::PI * cfg.velocity_filter_hz);
        Self {
            filter_alpha: dt / (dt + tau),
            cfg,
            shared,
            reading: HandReading::default(),
            raw_q: [0.0; HAND_DOF],
            raw_stamp_ns: None,
            reported: 0,
            have_previous: false,
        }
    }

    fn stopping(&self) -> bool {
        self.shared.stop.load(Ordering::Relaxed)
    }

    fn publish(&mut self, cycled: bool) {
        *relock(self.shared.reading.lock()) = self.reading;
        if cycled {
            self.shared.cycled.notify_all();
        }
    }

    fn set_status(&mut self, status: DriverStatus) {
        if self.reading.status != status {
            match status {
                DriverStatus::StreamLost => warn!(
                    "allegro: position stream lost (no complete cycle within {} ms): no torque is sent",
                    self.cfg.stream_timeout_ms
                ),
                DriverStatus::Disconnected => warn!("allegro: CAN transport lost"),
                DriverStatus::Running => info!("allegro: position stream running"),
                _ => debug!(?status, "allegro status"),
            }
            self.reading.status = status;
            self.publish(false);
            // Waiters on a cycle also want to see a status change.
            self.shared.cycled.notify_all();
        }
    }

    fn sleep_interruptible(&self, d: Duration) {
        let until = Instant::now() + d;
        while !self.stopping() {
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            std::thread::sleep(left.min(POLL));
        }
    }

    fn run(&mut self, mut opener: BusOpener) {
        while !self.stopping() {
            self.set_status(DriverStatus::Connecting);
            let mut bus = match opener() {
                Ok(b) => b,
                Err(e) => {
                    self.reading.counters.connect_failures += 1;
                    warn!("allegro: cannot open the CAN transport: {e}");
                    self.set_status(DriverStatus::Disconnected);
                    self.sleep_interruptible(Duration::from_secs_f64(self.cfg.reconnect_delay_ms / 1e3));
                    continue;
                }
            };
            self.reading.counters.connects += 1;
            info!("allegro: connected to {}", bus.describe());
            match self.session(bus.as_mut()) {
                SessionEnd::Stopped => {
                    self.shutdown(bus.as_mut());
                    break;
                }
                SessionEnd::Failed(e) => {
                    warn!("allegro: {e}");
                    self.reading.transport = bus.stats();
                    self.set_status(DriverStatus::Disconnected);
                    self.sleep_interruptible(Duration::from_secs_f64(self.cfg.reconnect_delay_ms / 1e3));
                }
            }
        }
        self.set_status(DriverStatus::Stopped);
    }

    fn send(&mut self, bus: &mut dyn CanBus, msg: Message) -> Result<(), CanError> {
        let frame = msg.encode(self.cfg.hand_id)?;
        bus.send(&frame).inspect_err(|_| self.reading.counters.send_errors += 1)
    }

    fn startup(&mut self, bus: &mut dyn CanBus) -> Result<(), CanError> {
        self.send(bus, Message::SystemOff)?;
        self.send(bus, Message::HandInfoRequest)?;
        self.send(bus, Message::SetPeriod { position_ms: self.cfg.position_period_ms, imu_ms: 0, temperature_ms: 0 })?;
        self.send(bus, Message::SystemOn)?;
        self.reported = 0;
        self.have_previous = false;
        self.set_status(DriverStatus::Starting);
        Ok(())
    }

    fn shutdown(&mut self, bus: &mut dyn CanBus) {
        let mut result = Ok(());
        for finger in 0..FINGERS {
            #[allow(clippy::cast_possible_truncation)]
            let r = self.send(bus, Message::SetTorque { finger: finger as u8, pwm: [0; JOINTS_PER_FINGER] });
            result = result.and(r);
        }
        let result = result
            .and_then(|()| self.send(bus, Message::SetPeriod { position_ms: 0, imu_ms: 0, temperature_ms: 0 }))
            .and_then(|()| self.send(bus, Message::SystemOff));
        if let Err(e) = result {
            warn!("allegro: shutdown sequence incomplete: {e}");
        }
        self.reading.pwm = [0; HAND_DOF];
        self.reading.torque_nm = [0.0; HAND_DOF];
    }

    fn session(&mut self, bus: &mut dyn CanBus) -> SessionEnd {
        if let Err(e) = self.startup(bus) {
            return SessionEnd::Failed(e);
        }
        let stream_timeout = Duration::from_secs_f64(self.cfg.stream_timeout_ms / 1e3);
        let startup_timeout = Duration::from_secs_f64(self.cfg.startup_timeout_ms / 1e3);
        let restart_after = Duration::from_secs_f64(self.cfg.restart_after_ms / 1e3);
        let mut last_cycle: Option<Instant> = None;
        let mut last_start = Instant::now();
        loop {
            if self.stopping() {
                return SessionEnd::Stopped;
            }
            match bus.recv(POLL) {
                Ok(Some(frame)) => match Message::decode(&frame) {
                    Ok((hand, msg)) if hand == self.cfg.hand_id => match msg {
                        Message::FingerPosition { finger, raw } => {
                            let f = usize::from(finger);
                            for (q, r) in self.raw_q[4 * f..4 * f + JOINTS_PER_FINGER].iter_mut().zip(raw) {
                                *q = counts_to_rad(r);
                            }
                            self.raw_stamp_ns = bus.last_stamp_ns();
                            self.reported |= 1 << f;
                            if self.reported == 0x0F {
                                self.reported = 0;
                                if let Err(e) = self.cycle(bus) {
                                    return SessionEnd::Failed(e);
                                }
                                last_cycle = Some(Instant::now());
                            }
                        }
                        Message::HandInfo(info) => {
                            info!(hw = info.hardware_version, fw = info.firmware_version, hand = ?info.hand_type, temperature_c = info.temperature_c, servo_on = info.servo_on(), "allegro hand info");
                            self.reading.hand_info = Some(info);
                        }
                        // Commands on the bus (ours echoed, or another client's) are not for us.
                        _ => self.reading.counters.foreign_frames += 1,
                    },
                    Ok(_) => self.reading.counters.foreign_frames += 1,
                    Err(e) => {
                        self.reading.counters.malformed_frames += 1;
                        debug!("allegro: {e}");
                    }
                },
                Ok(None) => {}
                Err(e) => return SessionEnd::Failed(e),
            }
            let now = Instant::now();
            let silent_for = now.duration_since(last_cycle.unwrap_or(last_start));
            let allowed = if last_cycle.is_some() { stream_timeout } else { startup_timeout };
            if silent_for > allowed && matches!(self.reading.status, DriverStatus::Running | DriverStatus::Starting) {
                self.reading.counters.stream_losses += 1;
                self.reading.transport = bus.stats();
                self.set_status(DriverStatus::StreamLost);
            }
            if self.reading.status == DriverStatus::StreamLost
                && silent_for > restart_after
                && now.duration_since(last_start) > restart_after
            {
                info!(
                    "allegro: no positions for {:.1} s: sending the start-up sequence again",
                    silent_for.as_secs_f64()
                );
                self.reading.counters.restarts += 1;
                last_start = now;
                last_cycle = None;
                if let Err(e) = self.startup(bus) {
                    return SessionEnd::Failed(e);
                }
                // `startup` set Starting; stay reported as lost until positions come back.
                self.set_status(DriverStatus::StreamLost);
            }
        }
    }

    /// One control cycle on a complete set of positions.
    fn cycle(&mut self, bus: &mut dyn CanBus) -> Result<(), CanError> {
        let dt = self.cfg.period_s();
        for j in 0..HAND_DOF {
            let qd = if self.have_previous { (self.raw_q[j] - self.reading.q_rad[j]) / dt } else { 0.0 };
            self.reading.qd_rad_s[j] = if self.have_previous {
                self.reading.qd_rad_s[j] + self.filter_alpha * (qd - self.reading.qd_rad_s[j])
            } else {
                0.0
            };
            self.reading.q_rad[j] = self.raw_q[j];
        }
        self.have_previous = true;
        let cmd = *relock(self.shared.command.lock());
        let limit =
            if cmd.torque_limit_nm.is_finite() { cmd.torque_limit_nm.clamp(0.0, self.cfg.max_torque_nm) } else { 0.0 };
        for j in 0..HAND_DOF {
            let [lo, hi] = self.cfg.joint_limits_rad[j];
            let q = self.reading.q_rad[j];
            let wanted = cmd.targets_rad[j];
            let target = if wanted.is_finite() {
                if wanted < lo || wanted > hi {
                    self.reading.counters.clamped_targets += 1;
                }
                wanted.clamp(lo, hi)
            } else {
                self.reading.counters.invalid_targets += 1;
                q
            };
            let mut tau = if cmd.enabled {
                self.cfg.kp_nm_rad[j] * (target - q) - self.cfg.kd_nm_s_rad[j] * self.reading.qd_rad_s[j]
            } else {
                0.0
            };
            // Never drive a joint further past its limit.
            if (q > hi && tau > 0.0) || (q < lo && tau < 0.0) {
                tau = 0.0;
            }
            let tau = tau.clamp(-limit, limit);
            let pwm = self.cfg.pwm.torque_to_pwm(j, tau);
            self.reading.targets_rad[j] = target;
            self.reading.pwm[j] = pwm;
            self.reading.torque_nm[j] = self.cfg.pwm.pwm_to_torque(pwm);
        }
        for finger in 0..FINGERS {
            let mut pwm = [0i16; JOINTS_PER_FINGER];
            pwm.copy_from_slice(&self.reading.pwm[4 * finger..4 * finger + 4]);
            #[allow(clippy::cast_possible_truncation)]
            self.send(bus, Message::SetTorque { finger: finger as u8, pwm })?;
        }
        self.reading.counters.cycles += 1;
        let now = now_ns();
        self.reading.stamp_ns = match self.raw_stamp_ns.take() {
            Some(t) if (now - t).abs() <= MAX_STAMP_SKEW_NS => t,
            Some(t) => {
                if self.reading.counters.unsynced_stamps == 0 {
                    warn!(
                        skew_ms = (now - t) / 1_000_000,
                        "allegro: the CAN server's time stamps are not on this host's clock: positions are stamped when processed"
                    );
                }
                self.reading.counters.unsynced_stamps += 1;
                now
            }
            None => now,
        };
        self.reading.transport = bus.stats();
        if self.reading.status != DriverStatus::Running {
            self.set_status(DriverStatus::Running);
        }
        self.publish(true);
        Ok(())
    }
}
