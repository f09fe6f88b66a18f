//! The `hand` service: the leader's finger commands in, the 16 Allegro joint targets out
//! through the operator's calibration table, with a watchdog like the arm's, in front of the
//! Allegro driver (which it owns: one process holds the CAN bus).
//!
//! Modes: `IDLE` until the first enabled command (the hand holds where it was found);
//! `RUNNING` on fresh enabled commands; `HOLDING` when the leader asks (hold, or not enabled)
//! or no command came for `hold_after_ms`: the targets freeze; `RELAXED` when none came for
//! `relax_after_ms`: the targets stay frozen and the torque limit ramps down to
//! `safe_torque_nm` over `relax_time_s`, so a hand that lost its operator neither drops nor
//! crushes what it holds. `DISCONNECTED` while the driver has no position stream. A fresh
//! enabled command resumes from the measured posture, the targets moving at most at
//! `max_target_speed_rad_s`.
//!
//! The control thread follows the driver's cycles (the stream rate); the bus side only
//! stores the newest command. Bad commands (wrong lengths, non-finite values) are counted and
//! never reach the driver.

use std::{
    path::PathBuf,
    sync::{
        Arc, Mutex, MutexGuard, PoisonError,
        atomic::{AtomicBool, AtomicU64, Ordering::Relaxed},
    },
    time::{Duration, Instant},
};

use serde::{Deserialize, Serialize};
use teleop_allegro::{AllegroDriver, DriverConfig, DriverHandle, DriverStatus, HandReading, JointCommand};
use teleop_bus::{
    Bus, Publisher, Service, Shutdown, SubscribeOptions, health::HealthReporter, keys, service::ServiceError,
};
use teleop_msgs::v1;
use tracing::{info, warn};

use crate::hand_calibration::{CalibrationTable, GLOVE_CHANNELS};

pub const SERVICE: &str = "hand";
pub const HAND_DOF: usize = teleop_allegro::HAND_DOF;

/// The `[follower.hand]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HandControlConfig {
    pub driver: DriverConfig,
    /// Whose calibration table maps the glove.
    pub operator: String,
    /// Where the tables are (`<operator>.toml`); none: the built-in table.
    pub calibration_dir: Option<PathBuf>,
    /// No command for this long: hold.
    pub hold_after_ms: f64,
    /// No command for this long: relax.
    pub relax_after_ms: f64,
    /// Ramp from the running torque limit down to the safe one, s.
    pub relax_time_s: f64,
    pub safe_torque_nm: f64,
    /// Torque limit while running or holding, N·m (the driver's own limit still applies).
    pub torque_limit_nm: f64,
    /// Fastest a target may move, rad/s.
    pub max_target_speed_rad_s: f64,
    /// Publish the hand state every this many driver cycles.
    pub state_every_cycles: u32,
}

impl Default for HandControlConfig {
    fn default() -> Self {
        Self {
            driver: DriverConfig::default(),
            operator: "default".into(),
            calibration_dir: None,
            hold_after_ms: 100.0,
            relax_after_ms: 2000.0,
            relax_time_s: 1.0,
            safe_torque_nm: 0.05,
            torque_limit_nm: 0.6,
            max_target_speed_rad_s: 6.0,
            state_every_cycles: 1,
        }
    }
}

impl HandControlConfig {
    pub fn validate(&self) -> Result<(), String> {
        self.driver.validate()?;
        for (what, v) in [
            ("hold_after_ms", self.hold_after_ms),
            ("relax_after_ms", self.relax_after_ms),
            ("relax_time_s", self.relax_time_s),
            ("max_target_speed_rad_s", self.max_target_speed_rad_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{what} = {v} must be positive"));
            }
        }
        if self.relax_after_ms <= self.hold_after_ms {
            return Err(format!(
                "relax_after_ms ({}) must exceed hold_after_ms ({})",
                self.relax_after_ms, self.hold_after_ms
            ));
        }
        if !(self.safe_torque_nm.is_finite()
            && self.torque_limit_nm.is_finite()
            && 0.0 <= self.safe_torque_nm
            && self.safe_torque_nm <= self.torque_limit_nm)
        {
            return Err(format!(
                "need 0 ≤ safe_torque_nm ({}) ≤ torque_limit_nm ({})",
                self.safe_torque_nm, self.torque_limit_nm
            ));
        }
        if self.state_every_cycles == 0 {
            return Err("state_every_cycles must be at least 1".into());
        }
        Ok(())
    }

    /// The operator's table: from the directory when a file exists there, else built in.
    pub fn calibration(&self) -> Result<CalibrationTable, crate::hand_calibration::CalibrationError> {
        if let Some(dir) = &self.calibration_dir
            && let Some(t) = CalibrationTable::load(dir, &self.operator)?
        {
            return Ok(t);
        }
        let t = CalibrationTable::default_for(&self.operator);
        t.validate()?;
        Ok(t)
    }
}

/// Why a command was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CommandError {
    #[error("glove angles: {0} values, expected 9")]
    GloveLength(usize),
    #[error("joint targets: {0} values, expected 16 (or none)")]
    TargetLength(usize),
    #[error("a value is not finite")]
    NotFinite,
}

/// What the controller decided for one cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decision {
    pub command: JointCommand,
    pub mode: v1::HandMode,
}

/// The pure part: commands and time in, a joint command and a mode out.
#[derive(Debug, Clone)]
pub struct HandController {
    cfg: HandControlConfig,
    table: CalibrationTable,
    /// The newest valid command: (targets, enabled and not hold, when it arrived).
    wanted: Option<([f64; HAND_DOF], bool, Instant)>,
    started: Instant,
    /// The targets sent (slewed).
    applied: Option<[f64; HAND_DOF]>,
    mode: v1::HandMode,
    relax_from: Option<(Instant, f64)>,
    last_tick: Option<Instant>,
}

impl HandController {
    #[must_use]
    pub fn new(cfg: HandControlConfig, table: CalibrationTable, now: Instant) -> Self {
        Self {
            cfg,
            table,
            wanted: None,
            started: now,
            applied: None,
            mode: v1::HandMode::Idle,
            relax_from: None,
            last_tick: None,
        }
    }

    #[must_use]
    pub fn mode(&self) -> v1::HandMode {
        self.mode
    }

    /// Takes a leader command. Invalid ones are refused and leave the state unchanged.
    pub fn on_command(&mut self, cmd: &v1::HandCommand, now: Instant) -> Result<(), CommandError> {
        let targets = if cmd.joint_targets_rad.is_empty() {
            let n = cmd.glove_angles_rad.len();
            if n != GLOVE_CHANNELS {
                return Err(CommandError::GloveLength(n));
            }
            let mut g = [0.0; GLOVE_CHANNELS];
            g.copy_from_slice(&cmd.glove_angles_rad);
            if g.iter().any(|v| !v.is_finite()) {
                return Err(CommandError::NotFinite);
            }
            self.table.map(&g)
        } else {
            let n = cmd.joint_targets_rad.len();
            if n != HAND_DOF {
                return Err(CommandError::TargetLength(n));
            }
            let mut t = [0.0; HAND_DOF];
            t.copy_from_slice(&cmd.joint_targets_rad);
            if t.iter().any(|v| !v.is_finite()) {
                return Err(CommandError::NotFinite);
            }
            t
        };
        self.wanted = Some((targets, cmd.enable && !cmd.hold, now));
        Ok(())
    }

    /// One cycle: `measured` is the hand's posture (`None` without a position stream).
    pub fn tick(&mut self, now: Instant, measured: Option<&[f64; HAND_DOF]>) -> Decision {
        let dt = self.last_tick.map_or(0.0, |t| now.saturating_duration_since(t).as_secs_f64());
        self.last_tick = Some(now);
        let Some(q) = measured else {
            // Nothing to hold against: no torque until positions come back, then resume from them.
            self.mode = v1::HandMode::Disconnected;
            self.applied = None;
            self.relax_from = None;
            return Decision {
                command: JointCommand { targets_rad: [0.0; HAND_DOF], torque_limit_nm: 0.0, enabled: false },
                mode: self.mode,
            };
        };
        let since_cmd = now.saturating_duration_since(self.wanted.map_or(self.started, |w| w.2)).as_secs_f64() * 1e3;
        let fresh = since_cmd <= self.cfg.hold_after_ms;
        let mode = match self.wanted {
            _ if since_cmd > self.cfg.relax_after_ms => v1::HandMode::Relaxed,
            None => v1::HandMode::Idle,
            Some(_) if !fresh => v1::HandMode::Holding,
            Some((_, false, _)) => v1::HandMode::Holding,
            Some(_) => v1::HandMode::Running,
        };
        if self.mode == v1::HandMode::Relaxed && mode == v1::HandMode::Running {
            // Resume from where the relaxed fingers are, not from the frozen targets.
            self.applied = None;
        }
        let applied = self.applied.get_or_insert(*q);
        if mode == v1::HandMode::Running
            && let Some((wanted, _, _)) = self.wanted
        {
            let step = self.cfg.max_target_speed_rad_s * dt;
            for (a, w) in applied.iter_mut().zip(wanted) {
                *a += (w - *a).clamp(-step, step);
            }
        }
        let limit = if mode == v1::HandMode::Relaxed {
            let (t0, from) = *self.relax_from.get_or_insert((now, self.cfg.torque_limit_nm));
            let s = (now.saturating_duration_since(t0).as_secs_f64() / self.cfg.relax_time_s).clamp(0.0, 1.0);
            from + s * (self.cfg.safe_torque_nm - from)
        } else {
            self.relax_from = None;
            self.cfg.torque_limit_nm
        };
        if mode != self.mode {
            info!("hand: {:?} → {:?}", self.mode, mode);
        }
        self.mode = mode;
        Decision { command: JointCommand { targets_rad: *applied, torque_limit_nm: limit, enabled: true }, mode }
    }
}

/// What the service counted.
#[derive(Debug, Default)]
pub struct HandCounters {
    pub commands: AtomicU64,
    pub bad_commands: AtomicU64,
    pub states_published: AtomicU64,
    pub publish_errors: AtomicU64,
}

#[derive(Debug, Default)]
struct Inbox {
    command: Option<(v1::HandCommand, Instant)>,
}

fn relock<'a, T>(r: Result<MutexGuard<'a, T>, PoisonError<MutexGuard<'a, T>>>) -> MutexGuard<'a, T> {
    r.unwrap_or_else(PoisonError::into_inner)
}

/// The service. With `with_driver` a test can hand it a driver on another transport.
#[derive(Debug)]
pub struct HandService {
    cfg: HandControlConfig,
    counters: Arc<HandCounters>,
    driver: Option<AllegroDriver>,
}

impl HandService {
    pub fn new(cfg: HandControlConfig) -> Result<Self, String> {
        cfg.validate()?;
        cfg.calibration().map_err(|e| e.to_string())?;
        Ok(Self { cfg, counters: Arc::new(HandCounters::default()), driver: None })
    }

    /// Uses `driver` instead of starting one from the configuration.
    #[must_use]
    pub fn with_driver(mut self, driver: AllegroDriver) -> Self {
        self.driver = Some(driver);
        self
    }

    #[must_use]
    pub fn counters(&self) -> Arc<HandCounters> {
        Arc::clone(&self.counters)
    }
}

fn state_message(r: &HandReading, d: &Decision) -> v1::HandState {
    v1::HandState {
        header: Some(v1::Header { valid_ns: r.stamp_ns, ..v1::Header::default() }),
        joint_positions_rad: r.q_rad.to_vec(),
        joint_velocities_rad_s: r.qd_rad_s.to_vec(),
        joint_targets_rad: r.targets_rad.to_vec(),
        joint_torques_nm: r.torque_nm.to_vec(),
        mode: d.mode as i32,
    }
}

fn control_loop(
    cfg: &HandControlConfig,
    mut ctl: HandController,
    driver: &DriverHandle,
    inbox: &Mutex<Inbox>,
    publisher: &Publisher<v1::HandState>,
    counters: &HandCounters,
    stop: &AtomicBool,
) {
    let mut last_cycle = 0u64;
    let mut since_publish = 0u32;
    while !stop.load(Relaxed) {
        let reading = driver.wait_cycle(last_cycle, Duration::from_millis(10)).unwrap_or_else(|| driver.reading());
        let cycled = reading.counters.cycles > last_cycle;
        last_cycle = reading.counters.cycles;
        let now = Instant::now();
        if let Some((cmd, at)) = relock(inbox.lock()).command.take()
            && let Err(e) = ctl.on_command(&cmd, at)
        {
            counters.bad_commands.fetch_add(1, Relaxed);
            warn!("hand: command refused: {e}");
        }
        let streaming = reading.status == DriverStatus::Running;
        let decision = ctl.tick(now, streaming.then_some(&reading.q_rad));
        driver.set_command(decision.command);
        since_publish += 1;
        // While the stream is down the state still goes out (at the 10 ms poll) so the
        // leader sees DISCONNECTED.
        if since_publish >= cfg.state_every_cycles || !cycled {
            since_publish = 0;
            let mut msg = state_message(&reading, &decision);
            match publisher.put_blocking(&mut msg) {
                Ok(()) => counters.states_published.fetch_add(1, Relaxed),
                Err(_) => counters.publish_errors.fetch_add(1, Relaxed),
            };
        }
    }
}

impl Service for HandService {
    fn name(&self) -> &'static str {
        SERVICE
    }

    async fn run(self, bus: Bus, shutdown: Shutdown) -> Result<(), ServiceError> {
        let table = self.cfg.calibration()?;
        info!(operator = %table.operator, "hand: calibration table loaded");
        let driver = match self.driver {
            Some(d) => d,
            None => AllegroDriver::start(self.cfg.driver.clone())?,
        };
        let handle = driver.handle();
        let counters = self.counters;
        let _presence = bus.declare_presence(SERVICE).await?;
        let mut health = HealthReporter::new(&bus, SERVICE).await?;
        let publisher = bus.publisher(&keys::HAND_STATE, SERVICE).await?;
        let inbox = Arc::new(Mutex::new(Inbox::default()));
        let _commands = {
            let (inbox, counters) = (Arc::clone(&inbox), Arc::clone(&counters));
            bus.subscribe_callback(&keys::HAND_COMMAND, SubscribeOptions::latest(), move |cmd: v1::HandCommand| {
                counters.commands.fetch_add(1, Relaxed);
                relock(inbox.lock()).command = Some((cmd, Instant::now()));
            })
            .await?
        };
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (cfg, handle, inbox, counters, stop) =
                (self.cfg.clone(), handle.clone(), Arc::clone(&inbox), Arc::clone(&counters), Arc::clone(&stop));
            let ctl = HandController::new(cfg.clone(), table, Instant::now());
            std::thread::Builder::new()
                .name("hand-control".into())
                .spawn(move || control_loop(&cfg, ctl, &handle, &inbox, &publisher, &counters, &stop))?
        };
        let mut tick = tokio::time::interval(Duration::from_secs(1));
        loop {
            tokio::select! {
                () = shutdown.wait() => break,
                _ = tick.tick() => {
                    let r = handle.reading();
                    let (state, issues) = match r.status {
                        DriverStatus::Running => (v1::HealthState::Ok, Vec::new()),
                        DriverStatus::Connecting | DriverStatus::Starting => (v1::HealthState::Warn, vec![format!("allegro driver {:?}", r.status)]),
                        DriverStatus::StreamLost => (v1::HealthState::Error, vec!["allegro position stream lost: no torque sent".to_owned()]),
                        DriverStatus::Disconnected => (v1::HealthState::Error, vec![format!("CAN transport down ({})", self.cfg.driver.can.describe())]),
                        DriverStatus::Stopped => (v1::HealthState::Stopped, Vec::new()),
                    };
                    let c = &r.counters;
                    let values = [
                        ("commands", counters.commands.load(Relaxed)),
                        ("bad_commands", counters.bad_commands.load(Relaxed)),
                        ("states_published", counters.states_published.load(Relaxed)),
                        ("cycles", c.cycles),
                        ("stream_losses", c.stream_losses),
                        ("restarts", c.restarts),
                        ("connects", c.connects),
                        ("malformed_frames", c.malformed_frames + r.transport.malformed_in),
                        ("clamped_targets", c.clamped_targets),
                        ("unsynced_stamps", c.unsynced_stamps),
                    ];
                    if let Err(e) = health.report(state, issues, &values).await {
                        warn!("hand: health not reported: {e}");
                    }
                }
            }
        }
        stop.store(true, Relaxed);
        let _ = tokio::task::spawn_blocking(move || {
            let _ = thread.join();
            // Dropping the driver runs the hand's shutdown sequence.
            drop(driver);
        })
        .await;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ctl() -> (HandController, Instant) {
        let now = Instant::now();
        let cfg = HandControlConfig::default();
        (HandController::new(cfg, CalibrationTable::default_for("t"), now), now)
    }

    fn glove(v: f64, enable: bool) -> v1::HandCommand {
        v1::HandCommand { glove_angles_rad: vec![v; 9], enable, ..v1::HandCommand::default() }
    }

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn idle_then_running_then_hold_then_relax_then_resume() {
        let (mut c, t0) = ctl();
        let q = [0.1; HAND_DOF];
        let d = c.tick(t0, Some(&q));
        assert_eq!((d.mode, d.command.targets_rad), (v1::HandMode::Idle, q), "holds where it was found");
        c.on_command(&glove(1.0, true), t0 + MS).expect("valid");
        let mut t = t0 + MS;
        let mut d = c.tick(t, Some(&q));
        for _ in 0..300 {
            t += 3 * MS;
            c.on_command(&glove(1.0, true), t).expect("valid");
            d = c.tick(t, Some(&q));
        }
        assert_eq!(d.mode, v1::HandMode::Running);
        let want = CalibrationTable::default_for("t").map(&[1.0; 9]);
        assert!(
            d.command.targets_rad.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-9),
            "slewed to the mapped targets"
        );
        // The stream stops: hold the last targets at full torque, then relax.
        let frozen = d.command.targets_rad;
        let d = c.tick(t + 150 * MS, Some(&q));
        assert_eq!((d.mode, d.command.targets_rad, d.command.torque_limit_nm), (v1::HandMode::Holding, frozen, 0.6));
        let d = c.tick(t + 2100 * MS, Some(&q));
        assert_eq!(d.mode, v1::HandMode::Relaxed);
        let d = c.tick(t + 2700 * MS, Some(&q));
        assert!(
            d.command.torque_limit_nm < 0.6 && d.command.torque_limit_nm > 0.05,
            "ramping: {}",
            d.command.torque_limit_nm
        );
        let d = c.tick(t + 3200 * MS, Some(&q));
        assert!((d.command.torque_limit_nm - 0.05).abs() < 1e-12 && d.command.targets_rad == frozen);
        // A fresh command resumes from the measured posture, slewing.
        let t2 = t + 4000 * MS;
        c.on_command(&glove(0.0, true), t2).expect("valid");
        let d = c.tick(t2, Some(&q));
        assert_eq!(d.mode, v1::HandMode::Running);
        assert_eq!(d.command.torque_limit_nm, 0.6);
        assert!(d.command.targets_rad.iter().zip(q).all(|(a, b)| (a - b).abs() <= 6.0 * 0.8 + 1e-9));
    }

    #[test]
    fn hold_and_disable_freeze_and_bad_commands_are_refused() {
        let (mut c, t0) = ctl();
        let q = [0.2; HAND_DOF];
        c.on_command(
            &v1::HandCommand { joint_targets_rad: vec![0.5; 16], enable: true, ..v1::HandCommand::default() },
            t0,
        )
        .expect("valid");
        c.tick(t0, Some(&q));
        let d = c.tick(t0 + 50 * MS, Some(&q));
        assert_eq!(d.mode, v1::HandMode::Running);
        assert!(d.command.targets_rad.iter().all(|t| (t - 0.5).abs() < 1e-9), "slewed 0.3 rad in 50 ms");
        let before = d.command.targets_rad;
        c.on_command(
            &v1::HandCommand {
                joint_targets_rad: vec![1.5; 16],
                enable: true,
                hold: true,
                ..v1::HandCommand::default()
            },
            t0 + 60 * MS,
        )
        .expect("valid");
        let d = c.tick(t0 + 70 * MS, Some(&q));
        assert_eq!((d.mode, d.command.targets_rad), (v1::HandMode::Holding, before));
        c.on_command(&glove(1.0, false), t0 + 80 * MS).expect("valid");
        assert_eq!(c.tick(t0 + 90 * MS, Some(&q)).mode, v1::HandMode::Holding, "not enabled: hold");
        assert_eq!(
            c.on_command(&v1::HandCommand { glove_angles_rad: vec![0.0; 3], ..Default::default() }, t0),
            Err(CommandError::GloveLength(3))
        );
        assert_eq!(
            c.on_command(&v1::HandCommand { joint_targets_rad: vec![0.0; 15], ..Default::default() }, t0),
            Err(CommandError::TargetLength(15))
        );
        assert_eq!(c.on_command(&glove(f64::NAN, true), t0), Err(CommandError::NotFinite));
        let d = c.tick(t0 + 95 * MS, None);
        assert_eq!((d.mode, d.command.enabled), (v1::HandMode::Disconnected, false));
    }

    #[test]
    fn configuration_is_checked() {
        assert!(HandControlConfig::default().validate().is_ok());
        assert!(HandControlConfig { relax_after_ms: 50.0, ..HandControlConfig::default() }.validate().is_err());
        assert!(HandControlConfig { safe_torque_nm: 1.0, ..HandControlConfig::default() }.validate().is_err());
        let text = "operator = \"anna\"\nrelax_after_ms = 1500.0\n[driver]\nkp_nm_rad = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]\n[driver.can]\ntransport = \"socketcan\"\ninterface = \"can0\"\n";
        let cfg: HandControlConfig = toml::from_str(text).expect("parses");
        assert_eq!(cfg.driver.can, teleop_allegro::TransportConfig::Socketcan { interface: "can0".into() });
        assert!(cfg.validate().is_ok());
    }
}
