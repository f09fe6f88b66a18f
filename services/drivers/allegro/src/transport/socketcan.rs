//! SocketCAN: a CAN interface of this Linux host (e.g. a PCAN-USB adapter as `can0`, set to
//! 1 Mbit/s by the system). Remote frames keep their flag here, unlike over socketcand.

use std::time::Duration;

use socketcan::{CanFrame as ScFrame, CanSocket, EmbeddedFrame, Id, Socket, StandardId};

use super::{CanBus, TransportStats};
use crate::{codec::CanFrame, error::CanError};

pub struct SocketCanBus {
    socket: CanSocket,
    interface: String,
    stats: TransportStats,
}

impl std::fmt::Debug for SocketCanBus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "SocketCanBus({})", self.interface)
    }
}

impl SocketCanBus {
    pub fn open(interface: &str) -> Result<Self, CanError> {
        let socket = CanSocket::open(interface)
            .map_err(|e| CanError::io(format!("opening SocketCAN interface {interface}"), e))?;
        Ok(Self { socket, interface: interface.to_owned(), stats: TransportStats::default() })
    }

    fn to_socketcan(frame: &CanFrame) -> Result<ScFrame, CanError> {
        #[allow(clippy::cast_possible_truncation)]
        let id = StandardId::new(frame.id() as u16).ok_or(crate::error::CodecError::Identifier(frame.id()))?;
        let built = if frame.is_remote() { ScFrame::new_remote(id, 0) } else { ScFrame::new(id, frame.payload()) };
        built.ok_or_else(|| CanError::Protocol(format!("frame {:#x} not representable", frame.id())))
    }
}

impl CanBus for SocketCanBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        let f = Self::to_socketcan(frame)?;
        self.socket.write_frame(&f).map_err(|e| CanError::io(format!("writing to {}", self.interface), e))?;
        self.stats.frames_out += 1;
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, CanError> {
        match self.socket.read_frame_timeout(timeout.max(Duration::from_micros(100))) {
            Ok(f) => {
                let converted = match (&f, f.id()) {
                    (ScFrame::Error(_), _) | (_, Id::Extended(_)) => None,
                    (ScFrame::Remote(_), Id::Standard(id)) => CanFrame::remote(u32::from(id.as_raw())).ok(),
                    (ScFrame::Data(_), Id::Standard(id)) => CanFrame::data(u32::from(id.as_raw()), f.data()).ok(),
                };
                match converted {
                    Some(frame) => {
                        self.stats.frames_in += 1;
                        Ok(Some(frame))
                    }
                    None => {
                        // Error frames and other nodes' extended frames are not ours.
                        self.stats.malformed_in += 1;
                        Ok(None)
                    }
                }
            }
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::TimedOut | std::io::ErrorKind::WouldBlock | std::io::ErrorKind::Interrupted
                ) =>
            {
                Ok(None)
            }
            Err(e) => Err(CanError::io(format!("reading from {}", self.interface), e)),
        }
    }

    fn stats(&self) -> TransportStats {
        self.stats
    }

    fn describe(&self) -> String {
        format!("socketcan {}", self.interface)
    }
}
