//! The UR controller's network interfaces on the twin: the RTDE server (TCP 30004), the
//! real-time script port (30003) and the dashboard server (29999), served for
//! [`crate::world::Twin`]'s arm so that an unmodified RTDE client (our UR5 driver, or the
//! `ur_rtde` library) drives the simulated arm as it drives a real one.
//!
//! What it owns: the controller's state that the physics does not model (robot mode, safety
//! mode, the running program, the general-purpose registers), the control-program
//! interpreter ([`program`]) and one thread per connection. The controller's cycle (125 Hz
//! CB3, 500 Hz e-series, in the twin's simulated time) runs on the twin's stepping thread at
//! the start of each cycle, as a real controller's does: it reads the latest inputs, runs one
//! step of the program, and the arm's servo moves on from the targets set there in the same
//! cycle; a separate thread sends each cycle's data packages.
//!
//! What it must never do: let bytes from a client panic a thread or reach the arm unchecked
//! (every package is decoded by `teleop-rtde` and every target goes through
//! [`crate::world::Twin::set_arm_target`]), or read the wall clock for anything the arm does
//! (watchdogs, stops and unlock delays run on the twin's clock).
//!
//! What is emulated and what is not: the register-based control program of the `ur_rtde`
//! family (recognised by its register protocol; other URScript programs are refused with a
//! text message, as no URScript interpreter is embedded), servoJ, speedJ, speed stop, servo
//! stop, stopJ, the RTDE input watchdog and stop script. servoJ's lookahead and gain are
//! range-checked and parametrise the controller's servo filter
//! ([`crate::arm_controller::ServoFilter`]: it trails a moving target by the lookahead time,
//! as a real controller does), which runs once per cycle of simulated time within the joints'
//! speed and acceleration limits. Currents, temperatures and voltages are nominal constants.

mod cycle;
mod dashboard_server;
pub mod program;
mod registers;
mod rtde_server;
mod script_server;
pub mod service;

use std::collections::VecDeque;
use std::net::{IpAddr, Ipv4Addr, SocketAddr, TcpListener};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;

use serde::{Deserialize, Serialize};

use crate::runner::SharedTwin;
pub use registers::Registers;

/// Which controller generation is emulated: its software version and cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Series {
    /// CB3, PolyScope 3.15, 125 Hz.
    Cb3,
    /// e-Series, PolyScope 5.11, 500 Hz.
    ESeries,
}

impl Series {
    #[must_use]
    pub fn version(self) -> (u32, u32, u32, u32) {
        match self {
            Self::Cb3 => (3, 15, 7, 106_331),
            Self::ESeries => (5, 11, 1, 108_318),
        }
    }

    #[must_use]
    pub fn cycle_hz(self) -> f64 {
        match self {
            Self::Cb3 => 125.0,
            Self::ESeries => 500.0,
        }
    }
}

/// Where and how the controller emulation serves.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct UrControllerConfig {
    /// Loopback address to bind (any 127.x.y.z, so several twins can run side by side).
    pub address: IpAddr,
    pub rtde_port: u16,
    pub script_port: u16,
    pub dashboard_port: u16,
    /// Must match the twin's controller cycle (`TwinConfig::arm.cycle_hz`).
    pub series: Series,
    /// Time after a protective stop before `unlock protective stop` is accepted (s, twin time).
    pub unlock_delay_s: f64,
    /// Deceleration of the controlled stop when a program ends while the arm moves (rad/s²).
    pub program_stop_deceleration_rad_s2: f64,
    /// Whether the robot starts powered on with brakes released (mode RUNNING).
    pub start_running: bool,
    /// Answer to `is in remote control`.
    pub remote_control: bool,
    /// Largest RTDE package accepted from a client (bytes).
    pub max_package_bytes: usize,
}

impl Default for UrControllerConfig {
    fn default() -> Self {
        Self {
            address: IpAddr::V4(Ipv4Addr::LOCALHOST),
            rtde_port: teleop_rtde::RTDE_PORT,
            script_port: teleop_rtde::REALTIME_PORT,
            dashboard_port: teleop_rtde::DASHBOARD_PORT,
            series: Series::Cb3,
            unlock_delay_s: 5.0,
            program_stop_deceleration_rad_s2: 4.0,
            start_running: true,
            remote_control: true,
            max_package_bytes: 4096,
        }
    }
}

/// Counters of what the emulation saw (for tests and the status line).
#[derive(Debug, Default)]
pub struct ControllerStats {
    pub rtde_connections: AtomicU64,
    pub rtde_bad_packages: AtomicU64,
    pub rtde_fatal_streams: AtomicU64,
    pub rtde_input_packages: AtomicU64,
    pub rtde_output_packages: AtomicU64,
    pub dashboard_commands: AtomicU64,
    pub programs_started: AtomicU64,
    pub programs_refused: AtomicU64,
    pub watchdog_expiries: AtomicU64,
    pub cycles: AtomicU64,
}

/// A snapshot of [`ControllerStats`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StatsSnapshot {
    pub rtde_connections: u64,
    pub rtde_bad_packages: u64,
    pub rtde_fatal_streams: u64,
    pub rtde_input_packages: u64,
    pub rtde_output_packages: u64,
    pub dashboard_commands: u64,
    pub programs_started: u64,
    pub programs_refused: u64,
    pub watchdog_expiries: u64,
    pub cycles: u64,
}

impl ControllerStats {
    fn snapshot(&self) -> StatsSnapshot {
        let g = |a: &AtomicU64| a.load(Ordering::Relaxed);
        StatsSnapshot {
            rtde_connections: g(&self.rtde_connections),
            rtde_bad_packages: g(&self.rtde_bad_packages),
            rtde_fatal_streams: g(&self.rtde_fatal_streams),
            rtde_input_packages: g(&self.rtde_input_packages),
            rtde_output_packages: g(&self.rtde_output_packages),
            dashboard_commands: g(&self.dashboard_commands),
            programs_started: g(&self.programs_started),
            programs_refused: g(&self.programs_refused),
            watchdog_expiries: g(&self.watchdog_expiries),
            cycles: g(&self.cycles),
        }
    }
}

pub(crate) fn bump(a: &AtomicU64) {
    a.fetch_add(1, Ordering::Relaxed);
}

/// The controller's own state, shared by the servers and the controller's cycle (on the twin's
/// stepping thread). Lock order: the twin first, then this, then the outbox.
#[derive(Debug)]
pub(crate) struct ControllerState {
    pub robot_mode: i32,
    pub safety_mode: i32,
    /// Twin time of the current protective stop.
    pub protective_stop_since_s: Option<f64>,
    pub registers: Registers,
    pub program: Option<program::ControlProgram>,
    /// A program text received on the script port, to start at the next cycle.
    pub pending_script: Option<String>,
    /// Why the last program ended (for `programState` and the logs).
    pub last_program_name: String,
    pub paused: bool,
    /// The controlled stop after a program ended or paused while the arm moved.
    pub stopping: Option<program::Motion>,
    /// Twin time of the last cycle and the previous measured state (for derivatives).
    pub previous: Option<cycle::Previous>,
    /// Requests from the dashboard, carried out by the controller's cycle.
    pub stop_requested: bool,
    /// Text messages for RTDE clients (the controller's log).
    pub messages: Vec<String>,
    pub message_seq: u64,
    pub time_s: f64,
}

impl ControllerState {
    pub(crate) fn log(&mut self, text: String) {
        tracing::info!(target: "ur_controller", "{text}");
        self.messages.push(text);
        self.message_seq += 1;
        if self.messages.len() > 64 {
            self.messages.remove(0);
        }
    }
}

pub(crate) struct Shared {
    pub config: UrControllerConfig,
    pub twin: SharedTwin,
    pub state: Mutex<ControllerState>,
    pub stats: ControllerStats,
    pub stop: AtomicBool,
    /// RTDE connections (for data output and for closing the port on demand).
    pub rtde: rtde_server::Connections,
    /// Bumped when the RTDE port is closed: connection threads of an older epoch end.
    pub rtde_epoch: AtomicU64,
    /// What the cycles measured (cycle index, state), from the stepping thread to the one that
    /// sends the data packages.
    pub outbox: Mutex<VecDeque<(u64, cycle::Snapshot)>>,
    /// Notified when a cycle put its state in the outbox (the sender never waits on the twin's
    /// lock, which the stepping thread holds most of the time when the physics runs behind).
    pub outbox_filled: Condvar,
}

impl Shared {
    pub(crate) fn state(&self) -> MutexGuard<'_, ControllerState> {
        self.state.lock().unwrap_or_else(PoisonError::into_inner)
    }

    pub(crate) fn outbox(&self) -> MutexGuard<'_, VecDeque<(u64, cycle::Snapshot)>> {
        self.outbox.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

/// The running emulation. Dropping it stops every thread and closes the ports.
pub struct UrController {
    shared: Arc<Shared>,
    rtde_addr: SocketAddr,
    script_addr: SocketAddr,
    dashboard_addr: SocketAddr,
    threads: Vec<JoinHandle<()>>,
    rtde_acceptor: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for UrController {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("UrController")
            .field("rtde", &self.rtde_addr)
            .field("script", &self.script_addr)
            .field("dashboard", &self.dashboard_addr)
            .finish_non_exhaustive()
    }
}

/// Why the emulation could not start.
#[derive(Debug, thiserror::Error)]
pub enum UrControllerError {
    #[error("binding {what} on {addr}: {source}")]
    Bind { what: &'static str, addr: SocketAddr, source: std::io::Error },
    #[error("the address {0} is not a loopback address")]
    NotLoopback(IpAddr),
    #[error("the emulated {series:?} runs at {want} Hz but the twin's controller cycle is {have} Hz")]
    CycleMismatch { series: Series, want: f64, have: f64 },
    #[error("spawning a thread: {0}")]
    Spawn(std::io::Error),
}

fn bind(what: &'static str, addr: SocketAddr) -> Result<TcpListener, UrControllerError> {
    TcpListener::bind(addr).map_err(|source| UrControllerError::Bind { what, addr, source })
}

impl UrController {
    /// Binds the three ports and starts serving `twin` (which another thread steps).
    pub fn start(twin: SharedTwin, config: UrControllerConfig) -> Result<Self, UrControllerError> {
        if !config.address.is_loopback() {
            return Err(UrControllerError::NotLoopback(config.address));
        }
        let have = twin.with(|t| t.config().arm.cycle_hz);
        if (have - config.series.cycle_hz()).abs() > 1e-9 {
            return Err(UrControllerError::CycleMismatch {
                series: config.series,
                want: config.series.cycle_hz(),
                have,
            });
        }
        let rtde = bind("RTDE", SocketAddr::new(config.address, config.rtde_port))?;
        let script = bind("script port", SocketAddr::new(config.address, config.script_port))?;
        let dashboard = bind("dashboard", SocketAddr::new(config.address, config.dashboard_port))?;
        let local = |l: &TcpListener, what| {
            l.local_addr().map_err(|source| UrControllerError::Bind {
                what,
                addr: SocketAddr::new(config.address, 0),
                source,
            })
        };
        let (rtde_addr, script_addr, dashboard_addr) =
            (local(&rtde, "RTDE")?, local(&script, "script port")?, local(&dashboard, "dashboard")?);
        let robot_mode = if config.start_running {
            teleop_rtde::control::robot_mode::RUNNING
        } else {
            teleop_rtde::control::robot_mode::POWER_OFF
        };
        let state = ControllerState {
            robot_mode,
            safety_mode: teleop_rtde::control::safety_mode::NORMAL,
            protective_stop_since_s: None,
            registers: Registers::default(),
            program: None,
            pending_script: None,
            last_program_name: String::new(),
            paused: false,
            stopping: None,
            previous: None,
            stop_requested: false,
            messages: Vec::new(),
            message_seq: 0,
            time_s: 0.0,
        };
        let shared = Arc::new(Shared {
            config,
            twin,
            state: Mutex::new(state),
            stats: ControllerStats::default(),
            stop: AtomicBool::new(false),
            rtde: rtde_server::Connections::default(),
            rtde_epoch: AtomicU64::new(0),
            outbox: Mutex::new(VecDeque::new()),
            outbox_filled: Condvar::new(),
        });
        let spawn = |name: &str, f: Box<dyn FnOnce() + Send>| {
            std::thread::Builder::new().name(name.into()).spawn(f).map_err(UrControllerError::Spawn)
        };
        let mut threads = Vec::new();
        {
            let s = shared.clone();
            threads.push(spawn("ur-cycle", Box::new(move || cycle::run(&s)))?);
        }
        {
            let s = shared.clone();
            threads.push(spawn("ur-script", Box::new(move || script_server::accept(&s, &script)))?);
        }
        {
            let s = shared.clone();
            threads.push(spawn("ur-dashboard", Box::new(move || dashboard_server::accept(&s, &dashboard)))?);
        }
        let rtde_acceptor = {
            let s = shared.clone();
            Some(spawn("ur-rtde", Box::new(move || rtde_server::accept(&s, &rtde, 0)))?)
        };
        {
            // Last, once nothing can fail: the controller's cycle itself runs on the twin's
            // stepping thread, at the start of each cycle, so no cycle is skipped or run late
            // however this process is scheduled.
            let s = shared.clone();
            let mut execution_ms = 0.0;
            shared.twin.on_cycle_start(Box::new(move |t| cycle::on_cycle_start(&s, t, &mut execution_ms)));
        }
        Ok(Self { shared, rtde_addr, script_addr, dashboard_addr, threads, rtde_acceptor })
    }

    #[must_use]
    pub fn rtde_addr(&self) -> SocketAddr {
        self.rtde_addr
    }
    #[must_use]
    pub fn script_addr(&self) -> SocketAddr {
        self.script_addr
    }
    #[must_use]
    pub fn dashboard_addr(&self) -> SocketAddr {
        self.dashboard_addr
    }

    #[must_use]
    pub fn stats(&self) -> StatsSnapshot {
        self.shared.stats.snapshot()
    }

    /// Robot mode, safety mode, and whether a control program runs.
    #[must_use]
    pub fn modes(&self) -> (i32, i32, bool) {
        let s = self.shared.state();
        (s.robot_mode, s.safety_mode, s.program.is_some())
    }

    /// The controller's log (text messages), oldest first.
    #[must_use]
    pub fn messages(&self) -> Vec<String> {
        self.shared.state().messages.clone()
    }

    /// Fault injection: closes the RTDE port and every RTDE connection (as when the
    /// controller's RTDE interface goes away). The running program goes on.
    pub fn close_rtde(&mut self) {
        self.shared.rtde_epoch.fetch_add(1, Ordering::SeqCst);
        self.shared.rtde.close_all();
        // Wake the acceptor so that it sees the new epoch and drops its listener.
        let _ = std::net::TcpStream::connect_timeout(&self.rtde_addr, std::time::Duration::from_millis(200));
        if let Some(t) = self.rtde_acceptor.take() {
            let _ = t.join();
        }
    }

    /// Re-opens the RTDE port on the same address after [`Self::close_rtde`].
    pub fn reopen_rtde(&mut self) -> Result<(), UrControllerError> {
        if self.rtde_acceptor.is_some() {
            return Ok(());
        }
        let listener = bind("RTDE", self.rtde_addr)?;
        let epoch = self.shared.rtde_epoch.load(Ordering::SeqCst);
        let s = self.shared.clone();
        self.rtde_acceptor = Some(
            std::thread::Builder::new()
                .name("ur-rtde".into())
                .spawn(move || rtde_server::accept(&s, &listener, epoch))
                .map_err(UrControllerError::Spawn)?,
        );
        Ok(())
    }

    /// Stops every thread.
    pub fn stop(mut self) {
        self.halt();
    }

    fn halt(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        self.shared.rtde_epoch.fetch_add(1, Ordering::SeqCst);
        self.shared.rtde.close_all();
        let timeout = std::time::Duration::from_millis(200);
        for addr in [self.rtde_addr, self.script_addr, self.dashboard_addr] {
            let _ = std::net::TcpStream::connect_timeout(&addr, timeout);
        }
        if let Some(t) = self.rtde_acceptor.take() {
            let _ = t.join();
        }
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

impl Drop for UrController {
    fn drop(&mut self) {
        self.halt();
    }
}
