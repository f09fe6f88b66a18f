use std::path::PathBuf;

/// Everything a leader device can fail at.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DeviceError {
    #[error("cannot load the VirtuoseAPI library {path}: {reason}")]
    LibraryLoad { path: PathBuf, reason: String },
    #[error("the library {path} is not a compatible VirtuoseAPI: it does not export {symbol}{}", more_symbols(.others))]
    MissingSymbol { path: PathBuf, symbol: &'static str, others: Vec<&'static str> },
    #[error("virtOpen(\"{address}\") failed: error {code} ({message})")]
    Open { address: String, code: i32, message: String },
    #[error("{call} on {device} failed: error {code} ({message})")]
    Call { call: &'static str, device: String, code: i32, message: String },
    #[error("{device}: invalid reading: {reason}")]
    InvalidReading { device: String, reason: String },
    #[error("device address {0:?} contains a NUL byte")]
    BadAddress(String),
    #[error("configuration: {0}")]
    Config(String),
}

fn more_symbols(others: &[&'static str]) -> String {
    if others.is_empty() { String::new() } else { format!(" (nor {})", others.join(", ")) }
}
