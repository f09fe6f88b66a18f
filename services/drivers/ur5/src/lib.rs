//! # teleop-ur5: the UR5 driver
//!
//! What it is: an RTDE client for a UR controller reached by address: a real CB3 or
//! e-series controller, or the digital twin's controller emulation, which speak the same
//! protocol. It negotiates protocol version 2, reads the controller version (which sets the
//! rate: 125 Hz on CB3, 500 Hz on e-series), sets up its output recipe and its input
//! recipes, uploads its register-based control program ([`script`]) to the script port,
//! waits for it to run, arms the controller-side RTDE watchdog, and from then on feeds the
//! command register once per controller cycle (the newest servoJ target, or the current
//! command), which keeps the watchdog satisfied.
//!
//! What it owns: the connection thread ([`Ur5Driver`]), the robot state it reads
//! ([`RobotState`]: joints, TCP pose, modes, safety status), the typed events it reports
//! ([`DriverEvent`]: protective stop, disconnection, reconnection, …) and the reconnection
//! with back-off.
//!
//! What it must never do: decide whether a target is safe (arm control does that, before
//! the driver), send a non-finite number (refused with a typed error), or keep streaming on
//! a connection it no longer hears from (no data for `state_timeout_ms` ⇒ disconnected).
//! After a reconnection it sends nothing but "no command" until asked for a new target.

mod config;
mod connection;
mod dashboard;
mod driver;
mod error;
pub mod script;
mod state;

pub use config::{ServoParams, Ur5DriverConfig};
pub use driver::{DriverStats, Ur5Driver};
pub use error::DriverError;
pub use state::{ControllerVersion, DriverEvent, RobotState};
