//! # teleop-tactile: the tactile fingertips
//!
//! What it is: the XELA server's stream format ([`xela`]: a welcome message, then frames whose
//! numeric keys are sensors with comma-separated hex X,Y,Z per taxel), written by the twin's
//! emulation and read by the driver here; the processing of raw counts ([`processing`]:
//! offsets captured at start, raw → force per axis, per-finger normal force reduced by mean or
//! max, contact with hysteresis); and the WebSocket client around both ([`client`]), with
//! reconnection and stale-stream detection.
//!
//! What it owns: how a raw reading becomes a force and a contact.
//!
//! What it must never do: report a force that did not come from a fresh, parsed frame (a
//! stale stream is reported as such, never as its last value), panic on anything a server
//! sends, or know about the bus; publishing is the follower's tactile service.

pub mod client;
pub mod processing;
pub mod xela;

pub use client::{TactileCounters, TactileDriver, TactileDriverConfig, TactileEvent};
pub use processing::{FINGER_NAMES, FINGERS, FingerReading, Processed, ProcessingConfig, Processor, Reduction};
pub use xela::{SensorInfo, SensorReading, XelaError, XelaMessage};

#[cfg(test)]
mod tests;
