//! The socketcand text protocol (raw mode), both sides: elements `< … >` on a TCP stream.
//!
//! Server → client: `< hi >` on connect, `< ok >` after `< open bus >` and `< rawmode >`,
//! `< error text >`, and in raw mode `< frame ID SECONDS.MICROS DATA >` with the data as one
//! contiguous hex string. Client → server: `< open bus >`, `< rawmode >`, `< echo >`, and
//! `< send ID DLC B0 B1 … >` with one hex token per byte. A 3-digit identifier is a standard
//! frame, 8 digits an extended one (which the Allegro never uses: refused).
//!
//! Why socketcand and not slcan over TCP: socketcand is a network protocol made for this
//! (several clients on one bus, a bus name, time stamps, a handshake), python-can speaks it
//! natively (`interface="socketcand"`), and so do other CAN tools; slcan is a serial-line
//! protocol for one adapter and one client, reached over TCP only through pyserial's
//! `socket://` tunnel. Neither needs a kernel module. socketcand's raw mode has no syntax for
//! remote frames, so a request is sent as an empty data frame ([`crate::codec::CanFrame::is_request`]).
//!
//! Parsing never panics: garbage between elements, unterminated elements longer than
//! [`MAX_ELEMENT_BYTES`] and unknown or malformed elements are reported as typed values for
//! the caller to count.

use std::fmt::Write as _;

use crate::codec::CanFrame;

/// Longest element accepted; beyond this without a `>` the buffer is garbage.
pub const MAX_ELEMENT_BYTES: usize = 256;

/// Splits a byte stream into elements.
#[derive(Debug, Default)]
pub struct Splitter {
    buf: Vec<u8>,
    /// Bytes dropped because they were outside any element or in an overlong one.
    pub discarded_bytes: u64,
}

impl Splitter {
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// The next complete element's inner text (between `<` and `>`, trimmed), if any.
    pub fn next_element(&mut self) -> Option<String> {
        loop {
            let Some(start) = self.buf.iter().position(|b| *b == b'<') else {
                self.discarded_bytes += self.buf.len() as u64;
                self.buf.clear();
                return None;
            };
            if start > 0 {
                self.discarded_bytes += start as u64;
                self.buf.drain(..start);
            }
            // A second '<' before the '>' means the first element was cut: restart there.
            match self.buf[1..].iter().position(|b| *b == b'>' || *b == b'<') {
                Some(rel) if self.buf[rel + 1] == b'<' => {
                    self.discarded_bytes += (rel + 1) as u64;
                    self.buf.drain(..=rel);
                }
                Some(rel) => {
                    let end = rel + 1;
                    let inner = String::from_utf8_lossy(&self.buf[1..end]).trim().to_owned();
                    self.buf.drain(..=end);
                    return Some(inner);
                }
                None => {
                    if self.buf.len() > MAX_ELEMENT_BYTES {
                        self.discarded_bytes += self.buf.len() as u64;
                        self.buf.clear();
                    }
                    return None;
                }
            }
        }
    }
}

/// What a server sends.
#[derive(Debug, Clone, PartialEq)]
pub enum ServerElement {
    Hi,
    Ok,
    Echo,
    Error(String),
    Frame { frame: CanFrame, time_s: f64 },
}

/// What a client sends.
#[derive(Debug, Clone, PartialEq)]
pub enum ClientElement {
    Open(String),
    RawMode,
    Echo,
    Send(CanFrame),
    /// A command this server does not implement (bcmmode, filters, …), by name.
    Unsupported(String),
}

/// An element that does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("malformed socketcand element `< {element} >`: {reason}")]
pub struct ElementError {
    pub element: String,
    pub reason: String,
}

fn err(element: &str, reason: impl Into<String>) -> ElementError {
    ElementError { element: element.chars().take(80).collect(), reason: reason.into() }
}

fn parse_id(element: &str, token: &str) -> Result<u32, ElementError> {
    match token.len() {
        3 => u32::from_str_radix(token, 16).map_err(|e| err(element, format!("identifier {token}: {e}"))),
        8 => Err(err(element, "extended identifiers are not used by this bus")),
        _ => Err(err(element, format!("identifier {token} must have 3 hex digits"))),
    }
}

fn parse_byte(element: &str, token: &str) -> Result<u8, ElementError> {
    if token.is_empty() || token.len() > 2 {
        return Err(err(element, format!("data byte {token} must be 1 or 2 hex digits")));
    }
    u8::from_str_radix(token, 16).map_err(|e| err(element, format!("data byte {token}: {e}")))
}

/// Data as socketcand's `frame` carries it (one contiguous hex string), or one token per byte.
fn parse_data(element: &str, tokens: &[&str]) -> Result<Vec<u8>, ElementError> {
    match tokens {
        [] => Ok(Vec::new()),
        [one] if one.len() > 2 => {
            if one.len() % 2 != 0 || one.len() > 16 {
                return Err(err(element, format!("data {one} is not 0–8 hex byte pairs")));
            }
            (0..one.len()).step_by(2).map(|i| parse_byte(element, &one[i..i + 2])).collect()
        }
        many => many.iter().map(|t| parse_byte(element, t)).collect(),
    }
}

fn frame_of(element: &str, id: u32, data: &[u8]) -> Result<CanFrame, ElementError> {
    CanFrame::data(id, data).map_err(|e| err(element, e.to_string()))
}

/// Parses an element a server sent.
pub fn parse_server(element: &str) -> Result<ServerElement, ElementError> {
    let tokens: Vec<&str> = element.split_whitespace().collect();
    match tokens.as_slice() {
        ["hi"] => Ok(ServerElement::Hi),
        ["ok"] => Ok(ServerElement::Ok),
        ["echo"] => Ok(ServerElement::Echo),
        ["error", rest @ ..] => Ok(ServerElement::Error(rest.join(" "))),
        ["frame", id, time, data @ ..] => {
            let id = parse_id(element, id)?;
            let time_s: f64 = time.parse().map_err(|_| err(element, format!("time stamp {time}")))?;
            let data = parse_data(element, data)?;
            Ok(ServerElement::Frame { frame: frame_of(element, id, &data)?, time_s })
        }
        _ => Err(err(element, "not a socketcand server element")),
    }
}

/// Parses an element a client sent.
pub fn parse_client(element: &str) -> Result<ClientElement, ElementError> {
    let tokens: Vec<&str> = element.split_whitespace().collect();
    match tokens.as_slice() {
        ["open", bus] => Ok(ClientElement::Open((*bus).to_owned())),
        ["rawmode"] => Ok(ClientElement::RawMode),
        ["echo"] => Ok(ClientElement::Echo),
        ["send", id, dlc, data @ ..] => {
            let id = parse_id(element, id)?;
            let dlc = usize::from(parse_byte(element, dlc)?);
            let data = data.iter().map(|t| parse_byte(element, t)).collect::<Result<Vec<u8>, _>>()?;
            if dlc != data.len() {
                return Err(err(element, format!("length {dlc} but {} data bytes", data.len())));
            }
            Ok(ClientElement::Send(frame_of(element, id, &data)?))
        }
        [
            cmd @ ("bcmmode" | "controlmode" | "isotpmode" | "add" | "update" | "delete" | "subscribe" | "unsubscribe"
            | "filter" | "statistics"),
            ..,
        ] => Ok(ClientElement::Unsupported((*cmd).to_owned())),
        _ => Err(err(element, "not a socketcand client element")),
    }
}

/// `< frame ID SECONDS.MICROS DATA >`, appended to `out`.
pub fn format_frame(out: &mut String, frame: &CanFrame, time_s: f64) {
    let t = if time_s.is_finite() && time_s >= 0.0 { time_s } else { 0.0 };
    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
    let (secs, micros) = (t.trunc() as u64, ((t.fract() * 1e6).round() as u64).min(999_999));
    let _ = write!(out, "< frame {:03X} {secs}.{micros:06} ", frame.id());
    for b in frame.payload() {
        let _ = write!(out, "{b:02X}");
    }
    out.push_str(" >");
}

/// `< send ID DLC B0 … >`, appended to `out`.
pub fn format_send(out: &mut String, frame: &CanFrame) {
    let _ = write!(out, "< send {:03X} {:X}", frame.id(), frame.payload().len());
    for b in frame.payload() {
        let _ = write!(out, " {b:02X}");
    }
    out.push_str(" >");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splitter_handles_fragments_garbage_and_overlong_input() {
        let mut s = Splitter::new();
        s.push(b"junk< hi >< o");
        assert_eq!(s.next_element().as_deref(), Some("hi"));
        assert_eq!(s.next_element(), None);
        s.push(b"k ><frame 123 1.000000 AB>");
        assert_eq!(s.next_element().as_deref(), Some("ok"));
        assert_eq!(s.next_element().as_deref(), Some("frame 123 1.000000 AB"));
        assert_eq!(s.discarded_bytes, 4);
        s.push(b"< cut <echo >");
        assert_eq!(s.next_element().as_deref(), Some("echo"));
        s.push(&[b'<'; 1]);
        s.push(&[b'x'; 400]);
        assert_eq!(s.next_element(), None);
        s.push(b"< ok >");
        assert_eq!(s.next_element().as_deref(), Some("ok"));
    }

    #[test]
    fn frames_round_trip_in_both_directions() {
        let f = CanFrame::data(0x184, &[0x0A, 0x00, 0xFF, 0x7F]).expect("frame");
        let mut out = String::new();
        format_frame(&mut out, &f, 12.5);
        assert_eq!(out, "< frame 184 12.500000 0A00FF7F >");
        assert_eq!(parse_server(&out[1..out.len() - 1]), Ok(ServerElement::Frame { frame: f, time_s: 12.5 }));
        out.clear();
        format_send(&mut out, &f);
        assert_eq!(out, "< send 184 4 0A 00 FF 7F >");
        assert_eq!(parse_client(out.trim_start_matches('<').trim_end_matches('>').trim()), Ok(ClientElement::Send(f)));
        // python-can writes bytes without zero padding, and empty frames with a double space.
        assert_eq!(parse_client("send 184 4 a 0 ff 7f"), Ok(ClientElement::Send(f)));
        let empty = CanFrame::data(0x200, &[]).expect("frame");
        assert_eq!(parse_client("send 200 0 "), Ok(ClientElement::Send(empty)));
        out.clear();
        format_frame(&mut out, &empty, 0.0);
        assert_eq!(out, "< frame 200 0.000000  >");
    }

    #[test]
    fn malformed_elements_are_errors() {
        for bad in [
            "send 184 4 0A 00",
            "send 1844 1 00",
            "send 12345678 1 00",
            "send 184 9 0 0 0 0 0 0 0 0 0",
            "send 184 1 100",
            "send zzz 0",
            "frame 184 x 00",
            "frame 184 1.0 ABC",
            "sned 184 0",
            "",
        ] {
            assert!(parse_client(bad).is_err() || parse_server(bad).is_err(), "{bad}");
        }
        assert!(parse_client("send 800 0").is_err());
        assert_eq!(parse_client("bcmmode"), Ok(ClientElement::Unsupported("bcmmode".into())));
        assert_eq!(parse_server("error could not open bus"), Ok(ServerElement::Error("could not open bus".into())));
    }
}
