//! # teleop-allegro: the Allegro Hand v4 over CAN
//!
//! What it is: the one codec for the hand's CAN frames ([`codec`]: identifiers
//! `(message id << 2) | hand id`, system on/off, set period, finger positions, torques with the
//! PWM scale and clamps, hand info), used by the driver here and by the twin's emulation of
//! the hand; the socketcand text protocol ([`socketcand`]), both sides; the CAN bus behind a
//! small trait with its transports ([`transport`]: SocketCAN for a real hand on Linux,
//! socketcand over TCP otherwise, an in-memory pair for tests), chosen by configuration; and
//! the driver ([`driver`]): start-up and shutdown sequences, position decode, per-joint PD at
//! the stream rate with torque → PWM and joint-limit clamps, and no torque when the stream
//! stops.
//!
//! What it owns: the meaning of every frame, and the last software clamps before the motors.
//!
//! What it must never do: send a torque that was not computed from a fresh, complete set of
//! positions; let a malformed frame panic it or reach a motor; know anything of the bus
//! (zenoh) or of the leader. Deciding targets is the follower's hand control.

pub mod codec;
pub mod config;
pub mod driver;
pub mod error;
pub mod socketcand;
pub mod transport;

pub use codec::{CanFrame, FINGERS, HAND_DOF, HandInfo, HandType, JOINTS_PER_FINGER, Message, PwmConfig};
pub use config::{DriverConfig, allegro_v4_limits};
pub use driver::{AllegroDriver, DriverCounters, DriverHandle, DriverStatus, HandReading, JointCommand};
pub use error::{CanError, CodecError, DriverError};
pub use transport::{CanBus, TransportConfig, TransportStats};

#[cfg(test)]
mod tests;
