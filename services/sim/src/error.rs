//! The twin's typed errors.

/// What can go wrong when building or commanding the twin.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("robot description: {0}")]
    Urdf(String),
    #[error("invalid configuration: {0}")]
    Config(String),
    #[error("invalid command: {0}")]
    Command(String),
    #[error("the twin has no robot (configured without one)")]
    NoRobot,
}
