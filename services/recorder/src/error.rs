use std::path::PathBuf;

use teleop_bus::BusError;

/// Everything recording, reading and replaying can fail at.
#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    #[error("recorder configuration: {0}")]
    Config(String),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("MCAP {path}: {source}")]
    Mcap {
        path: PathBuf,
        #[source]
        source: mcap::McapError,
    },
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("zenoh {operation}: {reason}")]
    Zenoh { operation: &'static str, reason: String },
    #[error("the recorder's writer thread {0}")]
    WriterThread(String),
    #[error("replay options: {0}")]
    ReplayOptions(String),
    #[error("{path} holds no messages")]
    EmptyRecording { path: PathBuf },
}

impl RecorderError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io { path: path.into(), source }
    }

    pub(crate) fn mcap(path: impl Into<PathBuf>, source: mcap::McapError) -> Self {
        Self::Mcap { path: path.into(), source }
    }

    pub(crate) fn zenoh(operation: &'static str, err: impl std::fmt::Display) -> Self {
        Self::Zenoh { operation, reason: err.to_string() }
    }
}
