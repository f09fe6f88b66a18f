//! # teleop-rtde: the UR controller's wire formats, for both ends
//!
//! What it is: a pure codec for Universal Robots' Real-Time Data Exchange protocol (version 2)
//! and for the dashboard server's text lines. The UR5 driver (the client) and the digital
//! twin's controller emulation (the server) both use it, so the two ends cannot disagree on
//! a byte.
//!
//! What it owns:
//! - [`package`]: framing (big-endian `u16` size including the 3-byte header, `u8` type) and
//!   every package type in both directions ([`ClientPackage`], [`ServerPackage`]), with an
//!   incremental [`FrameDecoder`] that survives truncated, oversized and unknown packages;
//! - [`data`]: the RTDE data types and their encodings;
//! - [`variables`]: the controller's variable table (names, types, direction);
//! - [`recipe`]: recipes and data-package payloads;
//! - [`control`]: robot/safety/runtime codes and status bits, and the register protocol of
//!   the register-based control program (command codes, argument registers, handshake);
//! - [`dashboard`]: the dashboard server's commands and replies (port 29999).
//!
//! What it must never do: open sockets, keep time or panic on bytes from the network (every
//! malformed input is a typed [`RtdeError`]). It allocates only while setting up recipes and
//! decoding text; data packages are encoded into and decoded from caller-owned buffers.

pub mod control;
pub mod dashboard;
pub mod data;
mod error;
pub mod package;
pub mod recipe;
pub mod variables;

pub use data::{DataType, Value};
pub use error::RtdeError;
pub use package::{ClientPackage, Frame, FrameDecoder, PackageType, ServerPackage, TextLevel};
pub use recipe::Recipe;

/// Protocol version this crate speaks.
pub const PROTOCOL_VERSION: u16 = 2;
/// Default ports of a UR controller.
pub const RTDE_PORT: u16 = 30004;
pub const REALTIME_PORT: u16 = 30003;
pub const DASHBOARD_PORT: u16 = 29999;
