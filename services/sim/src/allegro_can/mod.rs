//! The Allegro Hand v4 of the twin, on a CAN bus that network tools can reach: a socketcand
//! server (raw mode) whose bus has one node, the emulated hand. Frames use the driver's own
//! codec (`teleop_allegro::codec`), so both ends agree on every bit.
//!
//! After the start-up sequence the hand streams its four finger-position frames every set
//! period of the wall clock (3 ms → 333 Hz), with the twin's newest joint state: when the
//! physics falls behind real time the stream keeps the device's rate; torque frames set
//! the motor torques through the PWM scale (PWM / 1200 N·m, clamped to the global limit, then
//! to each motor's effort in the twin); with no torque frame for `torque_timeout_ms` the
//! motors are zeroed, as the real hand's watchdog does. Every client sees every frame on the
//! bus (the hand's and the other clients'), as on a real CAN bus. The IMU and temperature
//! streams are not emulated (the twin models neither); their periods are accepted and ignored.
//!
//! Faults for tests: [`AllegroEmulator::set_streaming`] stops the position stream (a hand
//! that went silent) and [`AllegroEmulator::drop_clients`] closes every connection.

mod hand;
mod server;

pub use hand::{EmulatedHand, HandCounters, Reaction};
use serde::{Deserialize, Serialize};
pub use server::{AllegroEmulator, EmulatorCounters};
use teleop_allegro::{HandType, PwmConfig};

/// `[follower.twin.allegro]`: where the emulated hand listens and how it behaves.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AllegroEmulatorConfig {
    /// host:port of the socketcand server (port 0: any free port).
    pub listen: String,
    /// The bus name clients open.
    pub channel: String,
    pub hand_id: u8,
    /// The motors' PWM scale and global limit (per-joint limits are the driver's business).
    pub pwm: PwmConfig,
    /// Torque frames older than this (wall clock, the hand's own) zero the motors, ms.
    pub torque_timeout_ms: f64,
    pub max_clients: usize,
    /// After a client's raw-mode `< ok >`, frames reach it only after this pause, so that
    /// clients reading the handshake reply with one exact-match read (python-can does) do
    /// not get a frame glued to it.
    pub handshake_grace_ms: f64,
    /// Frames queued for a slow client before new ones are dropped (a CAN overrun).
    pub client_queue: usize,
    pub hardware_version: u16,
    pub firmware_version: u16,
    pub hand_type: HandType,
    pub temperature_c: u8,
}

impl Default for AllegroEmulatorConfig {
    fn default() -> Self {
        Self {
            listen: "127.0.0.1:29536".into(),
            channel: "can0".into(),
            hand_id: 0,
            pwm: PwmConfig::default(),
            torque_timeout_ms: 50.0,
            max_clients: 8,
            handshake_grace_ms: 50.0,
            client_queue: 512,
            hardware_version: 0x0400,
            firmware_version: 0x0400,
            hand_type: HandType::Right,
            temperature_c: 32,
        }
    }
}

impl AllegroEmulatorConfig {
    pub fn validate(&self) -> Result<(), String> {
        if self.hand_id > teleop_allegro::codec::MAX_HAND_ID {
            return Err(format!("hand_id {} out of 0..=3", self.hand_id));
        }
        if !(self.torque_timeout_ms.is_finite() && self.torque_timeout_ms > 0.0) {
            return Err(format!("torque_timeout_ms {} must be positive", self.torque_timeout_ms));
        }
        if !(self.handshake_grace_ms.is_finite() && self.handshake_grace_ms >= 0.0) {
            return Err(format!("handshake_grace_ms {} must be ≥ 0", self.handshake_grace_ms));
        }
        if self.max_clients == 0 || self.client_queue == 0 {
            return Err("max_clients and client_queue must be at least 1".into());
        }
        if self.channel.is_empty() || self.channel.contains(char::is_whitespace) {
            return Err(format!("channel `{}` must be one word", self.channel));
        }
        self.pwm.validate()
    }
}
