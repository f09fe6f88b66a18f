use std::{path::PathBuf, time::Duration};

/// Everything the bus can fail at. Library code matches on it; binaries print it.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("zenoh {operation} failed: {reason}")]
    Zenoh { operation: &'static str, reason: String },
    #[error("zenoh config file {path}: {reason}")]
    ConfigFile { path: PathBuf, reason: String },
    #[error("zenoh config key '{key}' = {value}: {reason}")]
    ConfigValue { key: String, value: String, reason: String },
    #[error("timed out after {0:?}")]
    Timeout(Duration),
    #[error("encoded {type_name} is {len} bytes, above the limit of {limit} bytes of {key}")]
    TooLarge { type_name: &'static str, key: String, len: usize, limit: usize },
}

impl BusError {
    pub(crate) fn zenoh(operation: &'static str, err: impl std::fmt::Display) -> Self {
        BusError::Zenoh { operation, reason: err.to_string() }
    }
}
