//! Typed errors of the bridge.

use std::path::PathBuf;

/// A frame that cannot be encoded or was refused on decoding.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum FrameError {
    #[error("frame of {len} exceeds the limit of {limit}")]
    TooLarge { len: usize, limit: usize },
    #[error("frame truncated: {need} more bytes needed at offset {at}")]
    Truncated { need: usize, at: usize },
    #[error("unsupported frame version {0}")]
    Version(u8),
    #[error("unknown frame kind {0:#x}")]
    UnknownKind(u8),
    #[error("malformed frame: {0}")]
    Malformed(String),
    #[error("invalid value: {0}")]
    Invalid(String),
    #[error("mesh refused: {0}")]
    BadMesh(String),
}

/// Errors of the robot description (URDF) loader.
#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    #[error("reading URDF {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("parsing URDF: {0}")]
    Parse(String),
    #[error("URDF has no root link (every link is a child)")]
    NoRoot,
    #[error("URDF joint '{joint}' names unknown link '{link}'")]
    UnknownLink { joint: String, link: String },
}

/// Errors that stop the bridge.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    #[error("bus: {0}")]
    Bus(#[from] teleop_bus::BusError),
    #[error("binding {addr}: {source}")]
    Bind { addr: String, source: std::io::Error },
    #[error("TLS: {0}")]
    Tls(String),
    #[error("configuration: {0}")]
    Config(String),
    #[error("encoding: {0}")]
    Frame(#[from] FrameError),
}
