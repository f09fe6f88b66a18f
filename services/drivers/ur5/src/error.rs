use thiserror::Error;

/// Why the driver could not do what was asked, or why a connection failed.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum DriverError {
    #[error("{what}: {source}")]
    Io { what: &'static str, source: std::io::Error },
    #[error("RTDE: {0}")]
    Protocol(#[from] teleop_rtde::RtdeError),
    #[error("the controller refused protocol version {0}")]
    VersionRefused(u16),
    #[error("the controller did not answer {0} in time")]
    Timeout(&'static str),
    #[error("the controller closed the connection")]
    Closed,
    #[error("the robot is not ready: {0}")]
    NotReady(String),
    #[error("not connected to the controller")]
    NotConnected,
    #[error("the control program is not running")]
    ProgramNotRunning,
    #[error("joint command is not finite")]
    NonFinite,
    #[error("address: {0}")]
    Address(String),
}

impl DriverError {
    pub(crate) fn io(what: &'static str) -> impl FnOnce(std::io::Error) -> Self {
        move |source| Self::Io { what, source }
    }
}
