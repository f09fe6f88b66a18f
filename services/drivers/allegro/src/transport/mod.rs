//! The CAN bus behind a small trait, and the transports that implement it: SocketCAN for a
//! real hand on Linux ([`socketcan`], feature `socketcan`), socketcand over TCP otherwise
//! ([`socketcand_client`]). Which one is used is configuration ([`TransportConfig`]), never a
//! `cfg!` in the driver's logic.

pub mod memory;
#[cfg(all(target_os = "linux", feature = "socketcan"))]
pub mod socketcan;
pub mod socketcand_client;

use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::{codec::CanFrame, error::CanError};

/// What a transport counted since it was opened.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TransportStats {
    pub frames_in: u64,
    pub frames_out: u64,
    /// Input that was not a valid frame (garbage, malformed elements, extended ids, errors
    /// the server reported).
    pub malformed_in: u64,
}

/// A CAN bus endpoint: send frames, receive frames with a timeout.
pub trait CanBus: Send {
    fn send(&mut self, frame: &CanFrame) -> Result<(), CanError>;
    /// The next frame, or `None` when `timeout` passed without one.
    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, CanError>;
    /// When the frame `recv` returned last was received at its source (ns since the Unix
    /// epoch), if the transport carries that time (socketcand's `SECONDS.MICROS`); `None`
    /// otherwise, and the reader stamps frames when it processes them.
    fn last_stamp_ns(&self) -> Option<i64> {
        None
    }
    fn stats(&self) -> TransportStats;
    /// For logs: what this bus is connected to.
    fn describe(&self) -> String;
}

/// Which transport reaches the hand.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "transport", rename_all = "lowercase", deny_unknown_fields)]
pub enum TransportConfig {
    /// A socketcand server (the twin's emulation, or socketcand on the robot's PC).
    Socketcand {
        /// host:port of the server.
        address: String,
        /// Bus name on the server.
        #[serde(default = "default_channel")]
        channel: String,
        #[serde(default = "default_connect_timeout_ms")]
        connect_timeout_ms: u64,
    },
    /// A SocketCAN interface of this Linux host (a PCAN-USB adapter shows up as `can0`).
    Socketcan { interface: String },
}

fn default_channel() -> String {
    "can0".into()
}

fn default_connect_timeout_ms() -> u64 {
    2000
}

impl Default for TransportConfig {
    fn default() -> Self {
        TransportConfig::Socketcand {
            address: "127.0.0.1:29536".into(),
            channel: default_channel(),
            connect_timeout_ms: default_connect_timeout_ms(),
        }
    }
}

impl TransportConfig {
    /// Opens the transport.
    pub fn open(&self) -> Result<Box<dyn CanBus>, CanError> {
        match self {
            TransportConfig::Socketcand { address, channel, connect_timeout_ms } => {
                Ok(Box::new(socketcand_client::SocketcandClient::connect(
                    address,
                    channel,
                    Duration::from_millis(*connect_timeout_ms),
                )?))
            }
            #[cfg(all(target_os = "linux", feature = "socketcan"))]
            TransportConfig::Socketcan { interface } => Ok(Box::new(socketcan::SocketCanBus::open(interface)?)),
            #[cfg(not(all(target_os = "linux", feature = "socketcan")))]
            TransportConfig::Socketcan { .. } => Err(CanError::Unsupported("socketcan")),
        }
    }

    #[must_use]
    pub fn describe(&self) -> String {
        match self {
            TransportConfig::Socketcand { address, channel, .. } => format!("socketcand {address} bus {channel}"),
            TransportConfig::Socketcan { interface } => format!("socketcan {interface}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transports_are_chosen_by_configuration() {
        #[derive(Deserialize)]
        struct Wrap {
            can: TransportConfig,
        }
        let w: Wrap = toml::from_str("[can]\ntransport = \"socketcan\"\ninterface = \"can0\"\n").expect("parses");
        assert_eq!(w.can, TransportConfig::Socketcan { interface: "can0".into() });
        let w: Wrap = toml::from_str("[can]\ntransport = \"socketcand\"\naddress = \"127.0.0.1:1\"\n").expect("parses");
        assert!(matches!(w.can, TransportConfig::Socketcand { ref channel, .. } if channel == "can0"));
        assert!(toml::from_str::<Wrap>("[can]\ntransport = \"slcan\"\n").is_err());
    }

    #[cfg(all(target_os = "linux", feature = "socketcan"))]
    #[test]
    fn a_missing_socketcan_interface_is_a_typed_error() {
        let r = TransportConfig::Socketcan { interface: "nocan9".into() }.open();
        assert!(matches!(r, Err(CanError::Io { .. })), "{:?}", r.err());
    }
}
