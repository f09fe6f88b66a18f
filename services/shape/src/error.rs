//! The one error type of the crate: every way a caller's input can be unusable.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum ShapeError {
    #[error("{what} is not finite: {value:?}")]
    NonFinite { what: &'static str, value: [f64; 3] },
    #[error("no contacts: a surface needs at least one contact point")]
    Empty,
    #[error("all {count} contacts are the same point {point:?}: they carry one contact's information")]
    AllIdentical { count: usize, point: [f64; 3] },
    #[error("bounds have zero or negative volume: min {min:?}, max {max:?}")]
    InvalidBounds { min: [f64; 3], max: [f64; 3] },
    #[error("grid must have at least 2 samples per axis, got {0}")]
    GridTooSmall(usize),
    #[error("grid of {0} samples per axis is larger than the supported {1}")]
    GridTooLarge(usize, usize),
    #[error("kernel radius R must be finite and > 0, got {0}")]
    InvalidKernelRadius(f64),
    #[error("noise variance must be finite and >= 0, got {0}")]
    InvalidNoise(f64),
    #[error("prior radius must be finite and > 0, got {0}")]
    InvalidPriorRadius(f64),
    #[error("{what} must be finite and >= 0, got {value}")]
    InvalidParameter { what: &'static str, value: f64 },
    #[error("contact cap of {0} reached (policy: reject new contacts)")]
    CapReached(usize),
    #[error("contact index {index} out of range ({count} contacts)")]
    NoSuchContact { index: usize, count: usize },
    #[error("the covariance became numerically singular adding contact {point:?} (pivot {pivot:e})")]
    IllConditioned { point: [f64; 3], pivot: f64 },
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("line {line}: {message}")]
    Parse { line: usize, message: String },
}
