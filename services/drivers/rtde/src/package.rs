//! RTDE packages: the 3-byte header (big-endian `u16` size including the header, `u8` type),
//! the payload of every type in each direction, and an incremental decoder for a byte stream.
//!
//! The same type byte means different payloads depending on the direction (a 'V' from the
//! client carries the requested version, a 'V' from the controller the verdict), hence two
//! enums. Protocol version 2 is spoken throughout.

use crate::RtdeError;

/// Smallest package: the header alone.
pub const HEADER_LEN: usize = 3;
/// The size field is a `u16`.
pub const MAX_PACKAGE_LEN: usize = u16::MAX as usize;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum PackageType {
    RequestProtocolVersion = b'V',
    GetUrControlVersion = b'v',
    TextMessage = b'M',
    DataPackage = b'U',
    SetupOutputs = b'O',
    SetupInputs = b'I',
    Start = b'S',
    Pause = b'P',
}

impl PackageType {
    pub fn from_byte(b: u8) -> Result<Self, RtdeError> {
        Ok(match b {
            b'V' => Self::RequestProtocolVersion,
            b'v' => Self::GetUrControlVersion,
            b'M' => Self::TextMessage,
            b'U' => Self::DataPackage,
            b'O' => Self::SetupOutputs,
            b'I' => Self::SetupInputs,
            b'S' => Self::Start,
            b'P' => Self::Pause,
            kind => return Err(RtdeError::UnknownType { kind }),
        })
    }

    #[must_use]
    pub fn as_char(self) -> char {
        self as u8 as char
    }
}

/// Severity of a text message (protocol v2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TextLevel {
    Exception = 0,
    Error = 1,
    Warning = 2,
    Info = 3,
}

impl TextLevel {
    fn from_byte(b: u8) -> Self {
        match b {
            0 => Self::Exception,
            1 => Self::Error,
            2 => Self::Warning,
            _ => Self::Info,
        }
    }
}

/// Packages a client sends to the controller.
#[derive(Debug, Clone, PartialEq)]
pub enum ClientPackage {
    RequestProtocolVersion(u16),
    GetUrControlVersion,
    TextMessage {
        level: TextLevel,
        message: String,
        source: String,
    },
    /// Output recipe: frequency (Hz) and variable names.
    SetupOutputs {
        frequency_hz: f64,
        names: Vec<String>,
    },
    SetupInputs {
        names: Vec<String>,
    },
    Start,
    Pause,
    /// Input data: recipe id and the encoded values (decode with its [`crate::Recipe`]).
    Data {
        recipe_id: u8,
        payload: Vec<u8>,
    },
}

/// Packages the controller sends to a client.
#[derive(Debug, Clone, PartialEq)]
pub enum ServerPackage {
    ProtocolVersionAccepted(bool),
    UrControlVersion {
        major: u32,
        minor: u32,
        bugfix: u32,
        build: u32,
    },
    TextMessage {
        level: TextLevel,
        message: String,
        source: String,
    },
    /// Recipe id (0 when refused) and one type name per variable (`NOT_FOUND`, `IN_USE`).
    SetupOutputsReply {
        recipe_id: u8,
        types: Vec<String>,
    },
    SetupInputsReply {
        recipe_id: u8,
        types: Vec<String>,
    },
    StartAccepted(bool),
    PauseAccepted(bool),
    Data {
        recipe_id: u8,
        payload: Vec<u8>,
    },
}

/// One framed package as read from the stream.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    pub kind: u8,
    pub payload: Vec<u8>,
}

/// Writes the header for a payload of `payload_len` bytes.
fn begin(out: &mut Vec<u8>, kind: PackageType) -> usize {
    let start = out.len();
    out.extend_from_slice(&[0, 0, kind as u8]);
    start
}

fn finish(out: &mut Vec<u8>, start: usize) -> Result<(), RtdeError> {
    let size = out.len() - start;
    let Ok(size16) = u16::try_from(size) else {
        out.truncate(start);
        return Err(RtdeError::TooLarge { size, limit: MAX_PACKAGE_LEN });
    };
    out[start..start + 2].copy_from_slice(&size16.to_be_bytes());
    Ok(())
}

fn push_text8(out: &mut Vec<u8>, s: &str) -> Result<(), RtdeError> {
    let len = u8::try_from(s.len()).map_err(|_| RtdeError::TextTooLong { len: s.len() })?;
    out.push(len);
    out.extend_from_slice(s.as_bytes());
    Ok(())
}

/// A cursor over a payload with typed, bounds-checked reads.
struct Reader<'a> {
    kind: char,
    b: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn new(kind: PackageType, b: &'a [u8]) -> Self {
        Self { kind: kind.as_char(), b, at: 0 }
    }
    fn take(&mut self, n: usize) -> Result<&'a [u8], RtdeError> {
        if self.b.len() - self.at < n {
            return Err(RtdeError::Truncated { kind: self.kind, needed: self.at + n, got: self.b.len() });
        }
        let s = &self.b[self.at..self.at + n];
        self.at += n;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8, RtdeError> {
        Ok(self.take(1)?[0])
    }
    fn u16(&mut self) -> Result<u16, RtdeError> {
        let s = self.take(2)?;
        Ok(u16::from_be_bytes([s[0], s[1]]))
    }
    fn u32(&mut self) -> Result<u32, RtdeError> {
        let s = self.take(4)?;
        Ok(u32::from_be_bytes([s[0], s[1], s[2], s[3]]))
    }
    fn f64(&mut self) -> Result<f64, RtdeError> {
        let s = self.take(8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(s);
        Ok(f64::from_be_bytes(a))
    }
    fn text8(&mut self) -> Result<String, RtdeError> {
        let n = self.u8()? as usize;
        let s = self.take(n)?;
        String::from_utf8(s.to_vec()).map_err(|_| RtdeError::NotUtf8 { kind: self.kind })
    }
    fn rest_text(&mut self) -> Result<String, RtdeError> {
        let s = &self.b[self.at..];
        self.at = self.b.len();
        String::from_utf8(s.to_vec()).map_err(|_| RtdeError::NotUtf8 { kind: self.kind })
    }
    fn rest(&mut self) -> Vec<u8> {
        let s = self.b[self.at..].to_vec();
        self.at = self.b.len();
        s
    }
    fn end(&self) -> Result<(), RtdeError> {
        if self.at == self.b.len() {
            Ok(())
        } else {
            Err(RtdeError::TrailingBytes { kind: self.kind, extra: self.b.len() - self.at })
        }
    }
}

/// Splits a comma-separated name list; a trailing comma (sent by some clients) and blanks
/// around names are accepted.
#[must_use]
pub fn split_names(text: &str) -> Vec<String> {
    text.split(',').map(str::trim).filter(|s| !s.is_empty()).map(str::to_owned).collect()
}

impl ClientPackage {
    /// Appends the framed package to `out`.
    pub fn encode(&self, out: &mut Vec<u8>) -> Result<(), RtdeError> {
        let start;
        match self {
            Self::RequestProtocolVersion(v) => {
                start = begin(out, PackageType::RequestProtocolVersion);
                out.extend_from_slice(&v.to_be_bytes());
            }
            Self::GetUrControlVersion => start = begin(out, PackageType::GetUrControlVersion),
            Self::TextMessage { level, message, source } => {
                start = begin(out, PackageType::TextMessage);
                push_text8(out, message)?;
                push_text8(out, source)?;
                out.push(*level as u8);
            }
            Self::SetupOutputs { frequency_hz, names } => {
                start = begin(out, PackageType::SetupOutputs);
                out.extend_from_slice(&frequency_hz.to_be_bytes());
                out.extend_from_slice(names.join(",").as_bytes());
            }
            Self::SetupInputs { names } => {
                start = begin(out, PackageType::SetupInputs);
                out.extend_from_slice(names.join(",").as_bytes());
            }
            Self::Start => start = begin(out, PackageType::Start),
            Self::Pause => start = begin(out, PackageType::Pause),
            Self::Data { recipe_id, payload } => {
                start = begin(out, PackageType::DataPackage);
                out.push(*recipe_id);
                out.extend_from_slice(payload);
            }
        }
        finish(out, start)
    }

    /// Decodes a frame received by the controller.
    pub fn decode(frame: &Frame) -> Result<Self, RtdeError> {
        let kind = PackageType::from_byte(frame.kind)?;
        let mut r = Reader::new(kind, &frame.payload);
        let p = match kind {
            PackageType::RequestProtocolVersion => Self::RequestProtocolVersion(r.u16()?),
            PackageType::GetUrControlVersion => Self::GetUrControlVersion,
            PackageType::TextMessage => {
                let message = r.text8()?;
                let source = r.text8()?;
                let level = TextLevel::from_byte(r.u8()?);
                Self::TextMessage { level, message, source }
            }
            PackageType::SetupOutputs => {
                let frequency_hz = r.f64()?;
                Self::SetupOutputs { frequency_hz, names: split_names(&r.rest_text()?) }
            }
            PackageType::SetupInputs => Self::SetupInputs { names: split_names(&r.rest_text()?) },
            PackageType::Start => Self::Start,
            PackageType::Pause => Self::Pause,
            PackageType::DataPackage => {
                let recipe_id = r.u8()?;
                Self::Data { recipe_id, payload: r.rest() }
            }
        };
        r.end()?;
        Ok(p)
    }
}

impl ServerPackage {
    pub fn encode(&self, out: &mut Vec<u8>) -> Result<(), RtdeError> {
        let start;
        match self {
            Self::ProtocolVersionAccepted(ok) => {
                start = begin(out, PackageType::RequestProtocolVersion);
                out.push(u8::from(*ok));
            }
            Self::UrControlVersion { major, minor, bugfix, build } => {
                start = begin(out, PackageType::GetUrControlVersion);
                for v in [major, minor, bugfix, build] {
                    out.extend_from_slice(&v.to_be_bytes());
                }
            }
            Self::TextMessage { level, message, source } => {
                start = begin(out, PackageType::TextMessage);
                push_text8(out, message)?;
                push_text8(out, source)?;
                out.push(*level as u8);
            }
            Self::SetupOutputsReply { recipe_id, types } => {
                start = begin(out, PackageType::SetupOutputs);
                out.push(*recipe_id);
                out.extend_from_slice(types.join(",").as_bytes());
            }
            Self::SetupInputsReply { recipe_id, types } => {
                start = begin(out, PackageType::SetupInputs);
                out.push(*recipe_id);
                out.extend_from_slice(types.join(",").as_bytes());
            }
            Self::StartAccepted(ok) => {
                start = begin(out, PackageType::Start);
                out.push(u8::from(*ok));
            }
            Self::PauseAccepted(ok) => {
                start = begin(out, PackageType::Pause);
                out.push(u8::from(*ok));
            }
            Self::Data { recipe_id, payload } => {
                start = begin(out, PackageType::DataPackage);
                out.push(*recipe_id);
                out.extend_from_slice(payload);
            }
        }
        finish(out, start)
    }

    /// Decodes a frame received by a client.
    pub fn decode(frame: &Frame) -> Result<Self, RtdeError> {
        let kind = PackageType::from_byte(frame.kind)?;
        let mut r = Reader::new(kind, &frame.payload);
        let p = match kind {
            PackageType::RequestProtocolVersion => Self::ProtocolVersionAccepted(r.u8()? != 0),
            PackageType::GetUrControlVersion => {
                Self::UrControlVersion { major: r.u32()?, minor: r.u32()?, bugfix: r.u32()?, build: r.u32()? }
            }
            PackageType::TextMessage => {
                let message = r.text8()?;
                let source = r.text8()?;
                let level = TextLevel::from_byte(r.u8()?);
                Self::TextMessage { level, message, source }
            }
            PackageType::SetupOutputs => {
                let recipe_id = r.u8()?;
                Self::SetupOutputsReply { recipe_id, types: split_names(&r.rest_text()?) }
            }
            PackageType::SetupInputs => {
                let recipe_id = r.u8()?;
                Self::SetupInputsReply { recipe_id, types: split_names(&r.rest_text()?) }
            }
            PackageType::Start => Self::StartAccepted(r.u8()? != 0),
            PackageType::Pause => Self::PauseAccepted(r.u8()? != 0),
            PackageType::DataPackage => {
                let recipe_id = r.u8()?;
                Self::Data { recipe_id, payload: r.rest() }
            }
        };
        r.end()?;
        Ok(p)
    }
}

/// Incremental decoder of a package stream. Feed it bytes as they arrive; take whole
/// frames out. A frame above the size limit is skipped (its size field says how far) and
/// reported once; a size field below the header length cannot be resynchronised from and
/// is reported as fatal ([`DecodeError::fatal`]).
#[derive(Debug)]
pub struct FrameDecoder {
    buf: Vec<u8>,
    start: usize,
    limit: usize,
    /// Bytes of an oversized frame still to discard.
    skipping: usize,
}

/// What [`FrameDecoder::next_frame`] found wrong.
#[derive(Debug, Clone, PartialEq)]
pub struct DecodeError {
    pub error: RtdeError,
    /// The stream cannot continue (the connection must be closed).
    pub fatal: bool,
}

impl FrameDecoder {
    /// `limit` is the largest package accepted (header included), at most 65535.
    #[must_use]
    pub fn new(limit: usize) -> Self {
        Self { buf: Vec::with_capacity(4096), start: 0, limit: limit.clamp(HEADER_LEN, MAX_PACKAGE_LEN), skipping: 0 }
    }

    pub fn push(&mut self, bytes: &[u8]) {
        if self.start > 0 && self.start == self.buf.len() {
            self.buf.clear();
            self.start = 0;
        } else if self.start > 64 * 1024 {
            self.buf.drain(..self.start);
            self.start = 0;
        }
        self.buf.extend_from_slice(bytes);
    }

    /// Bytes buffered and not yet returned (a partial frame).
    #[must_use]
    pub fn pending(&self) -> usize {
        self.buf.len() - self.start
    }

    /// The next complete frame, `Ok(None)` when more bytes are needed.
    pub fn next_frame(&mut self) -> Result<Option<Frame>, DecodeError> {
        if self.skipping > 0 {
            let n = self.skipping.min(self.pending());
            self.start += n;
            self.skipping -= n;
            if self.skipping > 0 {
                return Ok(None);
            }
        }
        let avail = &self.buf[self.start..];
        if avail.len() < HEADER_LEN {
            return Ok(None);
        }
        let size = usize::from(u16::from_be_bytes([avail[0], avail[1]]));
        if size < HEADER_LEN {
            return Err(DecodeError { error: RtdeError::SizeTooSmall { size }, fatal: true });
        }
        if size > self.limit {
            self.skipping = size;
            let n = self.skipping.min(self.pending());
            self.start += n;
            self.skipping -= n;
            return Err(DecodeError { error: RtdeError::TooLarge { size, limit: self.limit }, fatal: false });
        }
        if avail.len() < size {
            return Ok(None);
        }
        let frame = Frame { kind: avail[2], payload: avail[HEADER_LEN..size].to_vec() };
        self.start += size;
        Ok(Some(frame))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(bytes: &[u8]) -> Frame {
        let mut d = FrameDecoder::new(MAX_PACKAGE_LEN);
        d.push(bytes);
        d.next_frame().expect("valid").expect("complete")
    }

    #[test]
    fn protocol_version_bytes_match_the_guide() {
        let mut out = Vec::new();
        ClientPackage::RequestProtocolVersion(2).encode(&mut out).expect("encodes");
        assert_eq!(out, [0x00, 0x05, 0x56, 0x00, 0x02]);
        let mut out = Vec::new();
        ServerPackage::ProtocolVersionAccepted(true).encode(&mut out).expect("encodes");
        assert_eq!(out, [0x00, 0x04, 0x56, 0x01]);
        assert_eq!(
            ClientPackage::decode(&frame(&[0x00, 0x05, 0x56, 0x00, 0x02])),
            Ok(ClientPackage::RequestProtocolVersion(2))
        );
    }

    #[test]
    fn every_package_round_trips_both_ways() {
        let client = [
            ClientPackage::RequestProtocolVersion(2),
            ClientPackage::GetUrControlVersion,
            ClientPackage::TextMessage { level: TextLevel::Warning, message: "hi".into(), source: "me".into() },
            ClientPackage::SetupOutputs { frequency_hz: 125.0, names: vec!["timestamp".into(), "actual_q".into()] },
            ClientPackage::SetupInputs { names: vec!["input_int_register_24".into()] },
            ClientPackage::Start,
            ClientPackage::Pause,
            ClientPackage::Data { recipe_id: 3, payload: vec![0, 0, 0, 11] },
        ];
        for p in client {
            let mut out = Vec::new();
            p.encode(&mut out).expect("encodes");
            assert_eq!(ClientPackage::decode(&frame(&out)), Ok(p));
        }
        let server = [
            ServerPackage::ProtocolVersionAccepted(false),
            ServerPackage::UrControlVersion { major: 3, minor: 15, bugfix: 7, build: 106_331 },
            ServerPackage::TextMessage { level: TextLevel::Error, message: "bad".into(), source: "RTDE".into() },
            ServerPackage::SetupOutputsReply { recipe_id: 1, types: vec!["DOUBLE".into(), "VECTOR6D".into()] },
            ServerPackage::SetupInputsReply { recipe_id: 0, types: vec!["IN_USE".into()] },
            ServerPackage::StartAccepted(true),
            ServerPackage::PauseAccepted(true),
            ServerPackage::Data { recipe_id: 1, payload: vec![1, 2, 3] },
        ];
        for p in server {
            let mut out = Vec::new();
            p.encode(&mut out).expect("encodes");
            assert_eq!(ServerPackage::decode(&frame(&out)), Ok(p));
        }
    }

    #[test]
    fn trailing_comma_in_names_is_accepted() {
        let mut out = vec![0, 0, b'I'];
        out.extend_from_slice(b"input_int_register_0,input_double_register_0,");
        let n = out.len() as u16;
        out[..2].copy_from_slice(&n.to_be_bytes());
        let ClientPackage::SetupInputs { names } = ClientPackage::decode(&frame(&out)).expect("decodes") else {
            panic!("wrong package")
        };
        assert_eq!(names, ["input_int_register_0", "input_double_register_0"]);
    }

    #[test]
    fn byte_by_byte_feeding_yields_the_same_frames() {
        let mut bytes = Vec::new();
        ClientPackage::Start.encode(&mut bytes).expect("encodes");
        ClientPackage::SetupOutputs { frequency_hz: 500.0, names: vec!["actual_q".into()] }
            .encode(&mut bytes)
            .expect("encodes");
        let mut d = FrameDecoder::new(1024);
        let mut frames = Vec::new();
        for b in &bytes {
            d.push(std::slice::from_ref(b));
            while let Some(f) = d.next_frame().expect("valid") {
                frames.push(f);
            }
        }
        assert_eq!(frames.len(), 2);
        assert_eq!(d.pending(), 0);
    }

    #[test]
    fn malformed_input_gives_typed_errors() {
        // Truncated payloads.
        assert!(matches!(
            ClientPackage::decode(&Frame { kind: b'V', payload: vec![0] }),
            Err(RtdeError::Truncated { .. })
        ));
        assert!(matches!(
            ServerPackage::decode(&Frame { kind: b'v', payload: vec![0; 10] }),
            Err(RtdeError::Truncated { .. })
        ));
        assert!(matches!(
            ClientPackage::decode(&Frame { kind: b'M', payload: vec![9, b'a'] }),
            Err(RtdeError::Truncated { .. })
        ));
        // Trailing bytes, unknown type, bad UTF-8.
        assert!(matches!(
            ClientPackage::decode(&Frame { kind: b'S', payload: vec![1] }),
            Err(RtdeError::TrailingBytes { .. })
        ));
        assert!(matches!(
            ClientPackage::decode(&Frame { kind: b'Z', payload: vec![] }),
            Err(RtdeError::UnknownType { kind: b'Z' })
        ));
        assert!(matches!(
            ClientPackage::decode(&Frame { kind: b'I', payload: vec![0xff, 0xfe] }),
            Err(RtdeError::NotUtf8 { .. })
        ));
        // A size below the header is fatal; an oversized frame is skipped and the next one read.
        let mut d = FrameDecoder::new(64);
        d.push(&[0, 1, b'S']);
        assert!(d.next_frame().is_err_and(|e| e.fatal));
        let mut d = FrameDecoder::new(64);
        let mut big = [0u8; 100];
        big[..3].copy_from_slice(&[0, 100, b'U']);
        d.push(&big[..50]);
        assert!(d.next_frame().is_err_and(|e| !e.fatal && matches!(e.error, RtdeError::TooLarge { size: 100, .. })));
        d.push(&big[50..]);
        let mut start = Vec::new();
        ClientPackage::Start.encode(&mut start).expect("encodes");
        d.push(&start);
        assert_eq!(d.next_frame().expect("valid").map(|f| f.kind), Some(b'S'));
        // A text longer than a u8 length cannot be encoded.
        let long = "x".repeat(300);
        assert!(
            ClientPackage::TextMessage { level: TextLevel::Info, message: long, source: String::new() }
                .encode(&mut Vec::new())
                .is_err()
        );
    }
}
