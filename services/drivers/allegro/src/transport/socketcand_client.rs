//! A socketcand client in raw mode over blocking TCP: the handshake (`< hi >`, `< open bus >`,
//! `< rawmode >`), then frames both ways.

use std::{
    collections::VecDeque,
    io::{ErrorKind, Read, Write},
    net::{TcpStream, ToSocketAddrs},
    time::{Duration, Instant},
};

use tracing::{debug, warn};

use super::{CanBus, TransportStats};
use crate::{
    codec::CanFrame,
    error::CanError,
    socketcand::{ServerElement, Splitter, format_send, parse_server},
};

pub struct SocketcandClient {
    stream: TcpStream,
    splitter: Splitter,
    /// Received frames with socketcand's time stamp of each (s since the epoch).
    pending: VecDeque<(CanFrame, f64)>,
    last_time_s: Option<f64>,
    out: String,
    address: String,
    channel: String,
    stats: TransportStats,
    read_buf: Box<[u8; 4096]>,
}

impl std::fmt::Debug for SocketcandClient {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "SocketcandClient({} {})", self.address, self.channel)
    }
}

fn is_timeout(e: &std::io::Error) -> bool {
    matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut)
}

impl SocketcandClient {
    /// Connects to `address` and opens `channel` in raw mode.
    pub fn connect(address: &str, channel: &str, timeout: Duration) -> Result<Self, CanError> {
        let addrs: Vec<_> =
            address.to_socket_addrs().map_err(|e| CanError::io(format!("resolving {address}"), e))?.collect();
        let first = addrs.first().ok_or_else(|| CanError::Protocol(format!("{address} resolves to no address")))?;
        let stream = TcpStream::connect_timeout(first, timeout)
            .map_err(|e| CanError::io(format!("connecting to socketcand at {address}"), e))?;
        // Frames are small and latency matters more than packets.
        stream.set_nodelay(true).map_err(|e| CanError::io("TCP_NODELAY", e))?;
        stream.set_write_timeout(Some(timeout)).map_err(|e| CanError::io("write timeout", e))?;
        let mut client = Self {
            stream,
            splitter: Splitter::new(),
            pending: VecDeque::new(),
            last_time_s: None,
            out: String::with_capacity(64),
            address: address.to_owned(),
            channel: channel.to_owned(),
            stats: TransportStats::default(),
            read_buf: Box::new([0u8; 4096]),
        };
        client.expect(ServerElement::Hi, timeout)?;
        client.write_text(&format!("< open {channel} >"))?;
        client.expect(ServerElement::Ok, timeout)?;
        client.write_text("< rawmode >")?;
        client.expect(ServerElement::Ok, timeout)?;
        debug!(address, channel, "socketcand raw mode");
        Ok(client)
    }

    fn write_text(&mut self, text: &str) -> Result<(), CanError> {
        self.stream.write_all(text.as_bytes()).map_err(|e| CanError::io(format!("writing to {}", self.address), e))
    }

    /// Reads once (up to `timeout`) into the splitter; `false` on timeout.
    fn fill(&mut self, timeout: Duration) -> Result<bool, CanError> {
        self.stream
            .set_read_timeout(Some(timeout.max(Duration::from_micros(100))))
            .map_err(|e| CanError::io("read timeout", e))?;
        match self.stream.read(&mut self.read_buf[..]) {
            Ok(0) => Err(CanError::Closed),
            Ok(n) => {
                self.splitter.push(&self.read_buf[..n]);
                Ok(true)
            }
            Err(e) if is_timeout(&e) => Ok(false),
            Err(e) if e.kind() == ErrorKind::Interrupted => Ok(false),
            Err(e) => Err(CanError::io(format!("reading from {}", self.address), e)),
        }
    }

    /// Parses what the splitter holds: frames go to `pending`; returns the other elements.
    fn drain_elements(&mut self, others: &mut Vec<ServerElement>) {
        let before = self.splitter.discarded_bytes;
        while let Some(el) = self.splitter.next_element() {
            match parse_server(&el) {
                Ok(ServerElement::Frame { frame, time_s }) => {
                    self.stats.frames_in += 1;
                    self.pending.push_back((frame, time_s));
                }
                Ok(ServerElement::Error(text)) => {
                    self.stats.malformed_in += 1;
                    warn!(address = %self.address, "socketcand reports an error: {text}");
                }
                Ok(other) => others.push(other),
                Err(e) => {
                    self.stats.malformed_in += 1;
                    debug!("{e}");
                }
            }
        }
        if self.splitter.discarded_bytes > before {
            self.stats.malformed_in += 1;
        }
    }

    fn expect(&mut self, wanted: ServerElement, timeout: Duration) -> Result<(), CanError> {
        let deadline = Instant::now() + timeout;
        let mut others = Vec::new();
        loop {
            self.drain_elements(&mut others);
            if let Some(first) = others.first() {
                return if *first == wanted {
                    Ok(())
                } else {
                    Err(CanError::Protocol(format!("expected {wanted:?}, got {first:?}")))
                };
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(CanError::Protocol(format!("no {wanted:?} from {} within {timeout:?}", self.address)));
            }
            self.fill(left)?;
        }
    }
}

impl CanBus for SocketcandClient {
    fn send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        self.out.clear();
        format_send(&mut self.out, frame);
        let result = self.stream.write_all(self.out.as_bytes());
        result.map_err(|e| CanError::io(format!("writing to {}", self.address), e))?;
        self.stats.frames_out += 1;
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, CanError> {
        let deadline = Instant::now() + timeout;
        let mut others = Vec::new();
        loop {
            if let Some((f, time_s)) = self.pending.pop_front() {
                self.last_time_s = Some(time_s);
                return Ok(Some(f));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() || !self.fill(left)? {
                return Ok(None);
            }
            others.clear();
            self.drain_elements(&mut others);
        }
    }

    fn last_stamp_ns(&self) -> Option<i64> {
        // 0 (or garbage) is a server that does not stamp its frames.
        #[allow(clippy::cast_possible_truncation)]
        self.last_time_s.filter(|t| t.is_finite() && *t > 0.0).map(|t| (t * 1e9).round() as i64)
    }

    fn stats(&self) -> TransportStats {
        self.stats
    }

    fn describe(&self) -> String {
        format!("socketcand {} bus {}", self.address, self.channel)
    }
}
