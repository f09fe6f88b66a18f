//! Typed errors of the codec, the transports and the driver.

/// A frame that is not a valid Allegro message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CodecError {
    #[error("CAN identifier {0:#x} is not an 11-bit standard identifier")]
    Identifier(u32),
    #[error("frame {id:#x}: payload of {len} bytes does not fit the message")]
    Length { id: u32, len: usize },
    #[error("frame {0:#x}: not an Allegro message")]
    UnknownMessage(u32),
    #[error("frame {id:#x}: invalid {what} {value}")]
    Value { id: u32, what: &'static str, value: i64 },
    #[error("hand id {0} out of 0..=3")]
    HandId(u8),
    #[error("finger {0} out of 0..=3")]
    Finger(u8),
}

/// What a CAN transport can fail with.
#[derive(Debug, thiserror::Error)]
pub enum CanError {
    #[error("{what}: {source}")]
    Io { what: String, source: std::io::Error },
    #[error("socketcand protocol: {0}")]
    Protocol(String),
    #[error("the transport closed")]
    Closed,
    #[error("transport {0} is not available in this build")]
    Unsupported(&'static str),
    #[error(transparent)]
    Codec(#[from] CodecError),
}

impl CanError {
    pub(crate) fn io(what: impl Into<String>, source: std::io::Error) -> Self {
        CanError::Io { what: what.into(), source }
    }
}

/// What can stop the driver from starting.
#[derive(Debug, thiserror::Error)]
pub enum DriverError {
    #[error("invalid driver configuration: {0}")]
    Config(String),
    #[error("could not start the driver thread: {0}")]
    Thread(std::io::Error),
    #[error(transparent)]
    Can(#[from] CanError),
}
