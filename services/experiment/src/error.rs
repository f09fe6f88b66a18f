//! The crate's typed errors.

/// Why an experiment operation was refused.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    #[error("invalid {what}: {reason}")]
    Invalid { what: &'static str, reason: String },
    #[error("unknown schedule '{0}' (expected paper, quick, or a list such as O1,O3,O2)")]
    UnknownSchedule(String),
    #[error("the twin refused: {0}")]
    Twin(#[from] teleop_sim::SimError),
    #[error("bus: {0}")]
    Bus(#[from] teleop_bus::BusError),
    #[error("{path}: {source}")]
    Io { path: std::path::PathBuf, source: std::io::Error },
    #[error("the trials file does not validate: {0}")]
    TrialsFile(#[from] teleop_analysis::AnalysisError),
    #[error("timed out waiting for {0}")]
    Timeout(&'static str),
}
