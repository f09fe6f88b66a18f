//! An in-process CAN bus between two endpoints (tests, and tools that host a hand model in
//! the same process). Frames sent on one end are received on the other, in order.

use std::{
    sync::mpsc::{Receiver, RecvTimeoutError, Sender, channel},
    time::Duration,
};

use super::{CanBus, TransportStats};
use crate::{codec::CanFrame, error::CanError};

#[derive(Debug)]
pub struct MemoryBus {
    tx: Sender<CanFrame>,
    rx: Receiver<CanFrame>,
    name: &'static str,
    stats: TransportStats,
}

/// Two connected endpoints.
#[must_use]
pub fn pair() -> (MemoryBus, MemoryBus) {
    let (a_tx, b_rx) = channel();
    let (b_tx, a_rx) = channel();
    (
        MemoryBus { tx: a_tx, rx: a_rx, name: "memory:a", stats: TransportStats::default() },
        MemoryBus { tx: b_tx, rx: b_rx, name: "memory:b", stats: TransportStats::default() },
    )
}

impl CanBus for MemoryBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        self.tx.send(*frame).map_err(|_| CanError::Closed)?;
        self.stats.frames_out += 1;
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, CanError> {
        match self.rx.recv_timeout(timeout) {
            Ok(f) => {
                self.stats.frames_in += 1;
                Ok(Some(f))
            }
            Err(RecvTimeoutError::Timeout) => Ok(None),
            Err(RecvTimeoutError::Disconnected) => Err(CanError::Closed),
        }
    }

    fn stats(&self) -> TransportStats {
        self.stats
    }

    fn describe(&self) -> String {
        self.name.to_owned()
    }
}
