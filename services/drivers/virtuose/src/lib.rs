//! # teleop-virtuose: the leader's haptic devices
//!
//! Owns the Haption Virtuose 6D and the HGlove: the vendor's VirtuoseAPI C library loaded at
//! run time from a configured path ([`api`]; a missing or incompatible library is an error
//! naming the path and the missing symbols), the Virtuose in impedance mode ([`virtuose`]),
//! the glove's three finger devices ([`hglove`]), a simulated pair that an operator or the
//! autopilot can hold ([`sim`]), the 1 kHz device loop that checks every reading and owns the
//! within-a-cycle safety decisions (clamps, setpoint watchdog, emergency stop, broken
//! readings, lost fingers: [`device_loop`]), and the bus service around it ([`service`]).
//!
//! It must never render a force that did not come from a fresh, finite, clamped setpoint, and
//! never let a reading it has not checked reach the bus. What to render is decided elsewhere
//! (the leader's haptics service); this crate only renders it safely.
//!
//! Facts confirmed from the public `VirtuoseAPI.h` (v3.x and v4.x headers): the signatures
//! used in [`api`], `COMMAND_TYPE_IMPEDANCE = 3`, `COMMAND_TYPE_ARTICULAR_IMPEDANCE = 7`,
//! `INDEXING_ALL = 0`, `INDEXING_TRANS = 1`, `INDEXING_NONE = 2`, the `VIRT_E_*` error codes,
//! poses as 7 floats (x y z qx qy qz qw) and speeds and wrenches as 6. Configuration values
//! because they are not confirmed: how the handle's buttons are numbered, which articular
//! axis of a glove finger is actuated, the glove's command type and axis count.

// Per-finger × per-axis loops index several parallel arrays at once; indices read clearer
// there than zipped iterators.
#![allow(clippy::needless_range_loop)]

pub mod api;
pub mod config;
pub mod device;
pub mod device_loop;
pub mod error;
pub mod fake_lib;
pub mod hglove;
pub mod service;
pub mod sim;
pub mod types;
pub mod virtuose;

pub use config::{DeviceBackend, DevicesConfig};
pub use device::{HapticArm, HapticGlove};
pub use device_loop::{DeviceHub, DeviceLoop, DeviceSnapshot, LoopConfig, Status};
pub use error::DeviceError;
pub use service::DevicesService;
pub use sim::{SimConfig, SimHandle};
pub use types::{ArmReading, ForceSetpoint, GloveReading};
