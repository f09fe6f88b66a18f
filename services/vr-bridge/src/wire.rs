//! The binary frame format between the bridge and the page (version 1).
//!
//! Every WebSocket binary message is one frame: an 8-byte header (`u8` version, `u8` kind,
//! `u16` reserved = 0, `u32` payload length) and the payload, all little-endian. Payload
//! layouts keep every array 4-byte aligned from the start of the message, so that the page
//! reads mesh buffers as `Float32Array` / `Uint32Array` views without copying.
//!
//! The page's decoder (`web/static/js/protocol.js`) and [`decode_server_frame`] read the same
//! layouts; the tests check that they agree with the encoders here, byte for byte.

use bytes::{BufMut, Bytes, BytesMut};
use teleop_msgs::v1;

use crate::error::FrameError;

pub const VERSION: u8 = 1;
pub const HEADER_LEN: usize = 8;

/// Kinds of frames. Server → page below 0x80, page → server from 0x80.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Kind {
    /// UTF-8 JSON: protocol version, scene settings, controller mode (once per connection).
    Hello = 1,
    /// UTF-8 JSON: the robot's links, joints and collision primitives (once per connection).
    Robot = 2,
    Arm = 3,
    Hand = 4,
    Mesh = 5,
    Trial = 6,
    Status = 7,
    Forces = 8,
    ArmEvent = 9,
    Pong = 10,
    /// This client's controller ownership and rejected-input count.
    Control = 11,
    // ---- page → server ----
    ControllerInput = 0x81,
    Ping = 0x82,
}

impl Kind {
    #[must_use]
    pub fn from_u8(v: u8) -> Option<Self> {
        Some(match v {
            1 => Kind::Hello,
            2 => Kind::Robot,
            3 => Kind::Arm,
            4 => Kind::Hand,
            5 => Kind::Mesh,
            6 => Kind::Trial,
            7 => Kind::Status,
            8 => Kind::Forces,
            9 => Kind::ArmEvent,
            10 => Kind::Pong,
            11 => Kind::Control,
            0x81 => Kind::ControllerInput,
            0x82 => Kind::Ping,
            _ => return None,
        })
    }
}

/// Offset of the first array of a mesh frame, from the start of the message.
pub const MESH_ARRAYS_OFFSET: usize = HEADER_LEN + 64;
pub const MESH_FLAG_PRIOR: u32 = 1;
pub const MESH_FLAG_NORMALS: u32 = 2;
pub const MESH_FLAG_VARIANCE: u32 = 4;

/// Payload length of a controller-input frame.
pub const CONTROLLER_INPUT_LEN: usize = 40;
pub const PING_LEN: usize = 8;
pub const INPUT_GRIP: u32 = 1;
pub const INPUT_TRACKED: u32 = 2;
/// Every input bit the page may set; others are rejected.
pub const INPUT_KNOWN_BITS: u32 = INPUT_GRIP | INPUT_TRACKED;

fn frame(kind: Kind, payload_len: usize) -> Result<BytesMut, FrameError> {
    let len =
        u32::try_from(payload_len).map_err(|_| FrameError::TooLarge { len: payload_len, limit: u32::MAX as usize })?;
    let mut b = BytesMut::with_capacity(HEADER_LEN + payload_len);
    b.put_u8(VERSION);
    b.put_u8(kind as u8);
    b.put_u16_le(0);
    b.put_u32_le(len);
    Ok(b)
}

fn finish(b: BytesMut, expected_total: usize) -> Bytes {
    debug_assert_eq!(b.len(), expected_total, "layout and length disagree");
    b.freeze()
}

fn put_str(b: &mut BytesMut, s: &str, max: usize) {
    let mut end = s.len().min(max).min(u16::MAX as usize);
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    b.put_u16_le(end as u16);
    b.put_slice(&s.as_bytes()[..end]);
}

fn str_len(s: &str, max: usize) -> usize {
    2 + s.len().min(max).min(u16::MAX as usize)
}

/// A JSON frame (hello, robot description): small, once per connection.
pub fn encode_json(kind: Kind, value: &serde_json::Value) -> Result<Bytes, FrameError> {
    let text = serde_json::to_vec(value).map_err(|e| FrameError::Malformed(format!("json: {e}")))?;
    let mut b = frame(kind, text.len())?;
    b.put_slice(&text);
    Ok(finish(b, HEADER_LEN + text.len()))
}

/// Joint positions of the arm or the hand: `i64` stamp, `u32` mode, `u32` n, `f32`[n].
pub fn encode_joints(kind: Kind, stamp_ns: i64, mode: i32, positions_rad: &[f64]) -> Result<Bytes, FrameError> {
    let n = positions_rad.len();
    let len = 16 + 4 * n;
    let mut b = frame(kind, len)?;
    b.put_i64_le(stamp_ns);
    b.put_u32_le(u32::try_from(mode).unwrap_or(0));
    b.put_u32_le(n as u32);
    for q in positions_rad {
        b.put_f32_le(*q as f32);
    }
    Ok(finish(b, HEADER_LEN + len))
}

/// Why a mesh from the bus is not shown.
fn check_mesh(mesh: &v1::ShapeMesh, max_triangles: usize) -> Result<(), FrameError> {
    let bad = |why: String| Err(FrameError::BadMesh(why));
    if !mesh.vertices_m.len().is_multiple_of(3) {
        return bad(format!("{} vertex coordinates is not a multiple of 3", mesh.vertices_m.len()));
    }
    if !mesh.indices.len().is_multiple_of(3) {
        return bad(format!("{} indices is not a multiple of 3", mesh.indices.len()));
    }
    let nv = mesh.vertices_m.len() / 3;
    let tris = mesh.indices.len() / 3;
    if tris > max_triangles {
        return Err(FrameError::TooLarge { len: tris, limit: max_triangles });
    }
    if !mesh.normals.is_empty() && mesh.normals.len() != mesh.vertices_m.len() {
        return bad(format!("{} normal components for {nv} vertices", mesh.normals.len()));
    }
    if !mesh.variance.is_empty() && mesh.variance.len() != nv {
        return bad(format!("{} variances for {nv} vertices", mesh.variance.len()));
    }
    if let Some(i) = mesh.indices.iter().find(|&&i| i as usize >= nv) {
        return bad(format!("index {i} out of range for {nv} vertices"));
    }
    if mesh.vertices_m.iter().chain(&mesh.normals).chain(&mesh.variance).any(|v| !v.is_finite()) {
        return bad("non-finite vertex, normal or variance".into());
    }
    Ok(())
}

/// Encodes a GP mesh once, for every client. Arrays are copied bit for bit.
pub fn encode_mesh(mesh: &v1::ShapeMesh, max_triangles: usize) -> Result<Bytes, FrameError> {
    check_mesh(mesh, max_triangles)?;
    let nv = mesh.vertices_m.len() / 3;
    let ni = mesh.indices.len();
    let mut flags = 0;
    if mesh.is_prior {
        flags |= MESH_FLAG_PRIOR;
    }
    if !mesh.normals.is_empty() {
        flags |= MESH_FLAG_NORMALS;
    }
    if !mesh.variance.is_empty() {
        flags |= MESH_FLAG_VARIANCE;
    }
    let (vmin, vmax) =
        mesh.variance.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), v| (lo.min(*v), hi.max(*v)));
    let (vmin, vmax) = if mesh.variance.is_empty() { (0.0, 0.0) } else { (vmin, vmax) };
    let arrays = 4 * (mesh.vertices_m.len() + mesh.normals.len() + mesh.variance.len() + ni);
    let len = 64 + arrays;
    let mut b = frame(Kind::Mesh, len)?;
    let header = mesh.header.as_ref();
    b.put_u64_le(mesh.revision);
    b.put_i64_le(header.map_or(0, |h| h.stamp_ns));
    b.put_u64_le(header.map_or(0, |h| h.seq));
    b.put_u32_le(flags);
    b.put_u32_le(nv as u32);
    b.put_u32_le(ni as u32);
    b.put_u32_le(mesh.contact_count);
    let c = mesh.prior_center_m.unwrap_or_default();
    b.put_f32_le(c.x as f32);
    b.put_f32_le(c.y as f32);
    b.put_f32_le(c.z as f32);
    b.put_f32_le(mesh.prior_radius_m as f32);
    b.put_f32_le(vmin);
    b.put_f32_le(vmax);
    for v in mesh.vertices_m.iter().chain(&mesh.normals).chain(&mesh.variance) {
        b.put_f32_le(*v);
    }
    for i in &mesh.indices {
        b.put_u32_le(*i);
    }
    Ok(finish(b, HEADER_LEN + len))
}

fn put_vec3(b: &mut BytesMut, v: Option<&v1::Vector3>) {
    let v = v.cloned().unwrap_or_default();
    b.put_f32_le(v.x as f32);
    b.put_f32_le(v.y as f32);
    b.put_f32_le(v.z as f32);
}

const TRIAL_FIXED_LEN: usize = 100;
const TRIAL_ID_MAX: usize = 64;
pub const TRIAL_HAS_TARGET: u32 = 1;
pub const TRIAL_HAS_PRIOR: u32 = 2;
pub const TRIAL_HAS_RESULT: u32 = 4;
pub const TRIAL_SUCCESS: u32 = 8;

pub fn encode_trial(t: &v1::TrialState) -> Result<Bytes, FrameError> {
    let len = TRIAL_FIXED_LEN + str_len(&t.trial_id, TRIAL_ID_MAX);
    let mut b = frame(Kind::Trial, len)?;
    b.put_u32_le(u32::try_from(t.phase).unwrap_or(0));
    b.put_u32_le(u32::try_from(t.object).unwrap_or(0));
    b.put_u32_le(t.index);
    b.put_u32_le(t.total);
    b.put_f32_le(t.phase_remaining_s as f32);
    b.put_f32_le(t.phase_duration_s as f32);
    let pose = t.target_pose.unwrap_or_default();
    put_vec3(&mut b, pose.position_m.as_ref());
    let q = pose.orientation.unwrap_or(v1::Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 });
    for c in [q.x, q.y, q.z, q.w] {
        b.put_f32_le(c as f32);
    }
    put_vec3(&mut b, t.target_footprint_m.as_ref());
    put_vec3(&mut b, t.prior_center_m.as_ref());
    b.put_f32_le(t.prior_radius_m as f32);
    let mut flags = 0;
    if t.target_pose.is_some() && t.target_footprint_m.is_some() {
        flags |= TRIAL_HAS_TARGET;
    }
    if t.prior_center_m.is_some() && t.prior_radius_m > 0.0 {
        flags |= TRIAL_HAS_PRIOR;
    }
    let result = t.result.clone();
    if let Some(r) = &result {
        flags |= TRIAL_HAS_RESULT;
        if r.success {
            flags |= TRIAL_SUCCESS;
        }
    }
    b.put_u32_le(flags);
    let r = result.unwrap_or_default();
    b.put_u32_le(u32::try_from(r.failure).unwrap_or(0));
    b.put_f32_le(r.position_error_cm as f32);
    b.put_f32_le(r.orientation_error_deg as f32);
    b.put_f32_le(r.completion_time_s as f32);
    put_str(&mut b, &t.trial_id, TRIAL_ID_MAX);
    Ok(finish(b, HEADER_LEN + len))
}

/// The latency and health panel.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Status {
    /// Link round trip to the follower (ms); `None` before the monitor measured one.
    pub rtt_ms: Option<(f32, f32)>,
    pub link_degraded: bool,
    pub protective_stop: bool,
    pub emergency_stop: bool,
    pub controller_input: bool,
    pub arm_mode: i32,
    pub clients: u32,
    /// Seconds since the last arm, hand, mesh and trial message (negative: none yet).
    pub ages_s: [f32; 4],
    /// Keys of the streams the monitor or the bridge reports stale.
    pub stale: Vec<String>,
    pub last_event: String,
}

pub const STATUS_LINK_KNOWN: u32 = 1;
pub const STATUS_DEGRADED: u32 = 2;
pub const STATUS_PROTECTIVE_STOP: u32 = 4;
pub const STATUS_EMERGENCY_STOP: u32 = 8;
pub const STATUS_CONTROLLER_INPUT: u32 = 16;
const STATUS_MAX_STALE: usize = 16;
const STATUS_STR_MAX: usize = 96;

pub fn encode_status(s: &Status) -> Result<Bytes, FrameError> {
    let stale = &s.stale[..s.stale.len().min(STATUS_MAX_STALE)];
    let len = 40
        + 2
        + stale.iter().map(|k| str_len(k, STATUS_STR_MAX)).sum::<usize>()
        + str_len(&s.last_event, STATUS_STR_MAX);
    let mut b = frame(Kind::Status, len)?;
    let (p50, p99) = s.rtt_ms.unwrap_or((f32::NAN, f32::NAN));
    b.put_f32_le(p50);
    b.put_f32_le(p99);
    let mut flags = 0;
    for (on, bit) in [
        (s.rtt_ms.is_some(), STATUS_LINK_KNOWN),
        (s.link_degraded, STATUS_DEGRADED),
        (s.protective_stop, STATUS_PROTECTIVE_STOP),
        (s.emergency_stop, STATUS_EMERGENCY_STOP),
        (s.controller_input, STATUS_CONTROLLER_INPUT),
    ] {
        if on {
            flags |= bit;
        }
    }
    b.put_u32_le(flags);
    b.put_u32_le(u32::try_from(s.arm_mode).unwrap_or(0));
    b.put_u32_le(s.clients);
    b.put_u32_le(0);
    for a in s.ages_s {
        b.put_f32_le(a);
    }
    b.put_u16_le(stale.len() as u16);
    for k in stale {
        put_str(&mut b, k, STATUS_STR_MAX);
    }
    put_str(&mut b, &s.last_event, STATUS_STR_MAX);
    Ok(finish(b, HEADER_LEN + len))
}

/// Finger forces for controller vibration: `f32`[4] (N), `u32` contact bits, `u32` stale.
pub fn encode_forces(f: &v1::FingerForces) -> Result<Bytes, FrameError> {
    let len = 24;
    let mut b = frame(Kind::Forces, len)?;
    for i in 0..4 {
        let v = f.normal_force_n.get(i).copied().unwrap_or(0.0);
        b.put_f32_le(if v.is_finite() { v as f32 } else { 0.0 });
    }
    let bits = f.in_contact.iter().take(4).enumerate().fold(0u32, |acc, (i, c)| if *c { acc | (1 << i) } else { acc });
    b.put_u32_le(bits);
    b.put_u32_le(u32::from(f.stale));
    Ok(finish(b, HEADER_LEN + len))
}

pub fn encode_arm_event(e: &v1::ArmEvent) -> Result<Bytes, FrameError> {
    let len = 16 + str_len(&e.detail, STATUS_STR_MAX);
    let mut b = frame(Kind::ArmEvent, len)?;
    b.put_u32_le(u32::try_from(e.kind).unwrap_or(0));
    b.put_u32_le(0);
    b.put_i64_le(e.header.as_ref().map_or(0, |h| h.stamp_ns));
    put_str(&mut b, &e.detail, STATUS_STR_MAX);
    Ok(finish(b, HEADER_LEN + len))
}

pub fn encode_pong(token: u64, server_ns: i64) -> Bytes {
    let mut b = BytesMut::with_capacity(HEADER_LEN + 16);
    b.put_u8(VERSION);
    b.put_u8(Kind::Pong as u8);
    b.put_u16_le(0);
    b.put_u32_le(16);
    b.put_u64_le(token);
    b.put_i64_le(server_ns);
    b.freeze()
}

pub const CONTROL_OWNER: u32 = 1;
pub const CONTROL_CLUTCH: u32 = 2;

pub fn encode_control(flags: u32, rejected_inputs: u64) -> Bytes {
    let mut b = BytesMut::with_capacity(HEADER_LEN + 12);
    b.put_u8(VERSION);
    b.put_u8(Kind::Control as u8);
    b.put_u16_le(0);
    b.put_u32_le(12);
    b.put_u32_le(flags);
    b.put_u64_le(rejected_inputs);
    b.freeze()
}

// ------------------------------------------------------------------------------------------
// Decoding

/// A little-endian reader that never reads past its slice.
struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn new(buf: &'a [u8]) -> Self {
        Self { buf, pos: 0 }
    }
    fn take(&mut self, n: usize) -> Result<&'a [u8], FrameError> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|e| *e <= self.buf.len())
            .ok_or(FrameError::Truncated { need: n, at: self.pos })?;
        let s = &self.buf[self.pos..end];
        self.pos = end;
        Ok(s)
    }
    fn arr<const N: usize>(&mut self) -> Result<[u8; N], FrameError> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N)?);
        Ok(a)
    }
    fn u16(&mut self) -> Result<u16, FrameError> {
        Ok(u16::from_le_bytes(self.arr()?))
    }
    fn u32(&mut self) -> Result<u32, FrameError> {
        Ok(u32::from_le_bytes(self.arr()?))
    }
    fn u64(&mut self) -> Result<u64, FrameError> {
        Ok(u64::from_le_bytes(self.arr()?))
    }
    fn i64(&mut self) -> Result<i64, FrameError> {
        Ok(i64::from_le_bytes(self.arr()?))
    }
    fn f32(&mut self) -> Result<f32, FrameError> {
        Ok(f32::from_le_bytes(self.arr()?))
    }
    fn f32s(&mut self, n: usize) -> Result<Vec<f32>, FrameError> {
        let raw = self.take(n.checked_mul(4).ok_or(FrameError::Malformed("array length overflows".into()))?)?;
        Ok(raw.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect())
    }
    fn u32s(&mut self, n: usize) -> Result<Vec<u32>, FrameError> {
        let raw = self.take(n.checked_mul(4).ok_or(FrameError::Malformed("array length overflows".into()))?)?;
        Ok(raw.chunks_exact(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect())
    }
    fn string(&mut self) -> Result<String, FrameError> {
        let n = self.u16()? as usize;
        let raw = self.take(n)?;
        String::from_utf8(raw.to_vec()).map_err(|_| FrameError::Malformed("string is not UTF-8".into()))
    }
    fn done(&self) -> Result<(), FrameError> {
        if self.pos == self.buf.len() {
            Ok(())
        } else {
            Err(FrameError::Malformed(format!("{} trailing bytes", self.buf.len() - self.pos)))
        }
    }
}

/// Checks the header against the message's real length; returns the kind and the payload.
pub fn split_frame(msg: &[u8], max_len: usize) -> Result<(Kind, &[u8]), FrameError> {
    if msg.len() > max_len {
        return Err(FrameError::TooLarge { len: msg.len(), limit: max_len });
    }
    if msg.len() < HEADER_LEN {
        return Err(FrameError::Truncated { need: HEADER_LEN, at: 0 });
    }
    let mut r = Reader::new(msg);
    let [version, kind] = r.arr()?;
    if version != VERSION {
        return Err(FrameError::Version(version));
    }
    let kind = Kind::from_u8(kind).ok_or(FrameError::UnknownKind(kind))?;
    if r.u16()? != 0 {
        return Err(FrameError::Malformed("reserved header bits set".into()));
    }
    let len = r.u32()? as usize;
    if len != msg.len() - HEADER_LEN {
        return Err(FrameError::Malformed(format!(
            "header says {len} payload bytes, message has {}",
            msg.len() - HEADER_LEN
        )));
    }
    Ok((kind, &msg[HEADER_LEN..]))
}

/// A validated controller sample from the page, in the robot's base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerInput {
    pub seq: u32,
    pub grip: bool,
    pub tracked: bool,
    pub trigger: f32,
    pub position_m: [f32; 3],
    /// Unit quaternion x y z w (normalised here).
    pub orientation: [f32; 4],
}

/// What a page may send.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ClientFrame {
    Controller(ControllerInput),
    Ping(u64),
}

/// Decodes and validates one frame from a page. Anything else is an error: unknown or
/// server-only kinds, wrong lengths, non-finite numbers, out-of-range values.
pub fn decode_client_frame(msg: &[u8], max_len: usize) -> Result<ClientFrame, FrameError> {
    let (kind, payload) = split_frame(msg, max_len)?;
    let mut r = Reader::new(payload);
    match kind {
        Kind::ControllerInput => {
            if payload.len() != CONTROLLER_INPUT_LEN {
                return Err(FrameError::Malformed(format!(
                    "controller input of {} bytes, expected {CONTROLLER_INPUT_LEN}",
                    payload.len()
                )));
            }
            let seq = r.u32()?;
            let buttons = r.u32()?;
            if buttons & !INPUT_KNOWN_BITS != 0 {
                return Err(FrameError::Invalid(format!("unknown button bits {buttons:#x}")));
            }
            let trigger = r.f32()?;
            let p = [r.f32()?, r.f32()?, r.f32()?];
            let q = [r.f32()?, r.f32()?, r.f32()?, r.f32()?];
            r.done()?;
            if !trigger.is_finite() || !(0.0..=1.0).contains(&trigger) {
                return Err(FrameError::Invalid(format!("trigger {trigger} outside [0, 1]")));
            }
            if p.iter().chain(&q).any(|v| !v.is_finite()) {
                return Err(FrameError::Invalid("non-finite pose".into()));
            }
            let norm = q.iter().map(|c| c * c).sum::<f32>().sqrt();
            if !(0.9..=1.1).contains(&norm) {
                return Err(FrameError::Invalid(format!("quaternion norm {norm} is not 1")));
            }
            let orientation = [q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm];
            Ok(ClientFrame::Controller(ControllerInput {
                seq,
                grip: buttons & INPUT_GRIP != 0,
                tracked: buttons & INPUT_TRACKED != 0,
                trigger,
                position_m: p,
                orientation,
            }))
        }
        Kind::Ping => {
            if payload.len() != PING_LEN {
                return Err(FrameError::Malformed(format!("ping of {} bytes", payload.len())));
            }
            Ok(ClientFrame::Ping(r.u64()?))
        }
        other => Err(FrameError::Invalid(format!("{other:?} frames are sent by the bridge, not by pages"))),
    }
}

/// Encodes a controller sample as the page does (for tests and tools).
#[must_use]
pub fn encode_controller_input(c: &ControllerInput) -> Bytes {
    let mut b = BytesMut::with_capacity(HEADER_LEN + CONTROLLER_INPUT_LEN);
    b.put_u8(VERSION);
    b.put_u8(Kind::ControllerInput as u8);
    b.put_u16_le(0);
    b.put_u32_le(CONTROLLER_INPUT_LEN as u32);
    b.put_u32_le(c.seq);
    b.put_u32_le((u32::from(c.grip) * INPUT_GRIP) | (u32::from(c.tracked) * INPUT_TRACKED));
    b.put_f32_le(c.trigger);
    for v in c.position_m.iter().chain(&c.orientation) {
        b.put_f32_le(*v);
    }
    b.freeze()
}

#[must_use]
pub fn encode_ping(token: u64) -> Bytes {
    let mut b = BytesMut::with_capacity(HEADER_LEN + PING_LEN);
    b.put_u8(VERSION);
    b.put_u8(Kind::Ping as u8);
    b.put_u16_le(0);
    b.put_u32_le(PING_LEN as u32);
    b.put_u64_le(token);
    b.freeze()
}

/// A decoded mesh frame.
#[derive(Debug, Clone, PartialEq)]
pub struct MeshFrame {
    pub revision: u64,
    pub stamp_ns: i64,
    pub seq: u64,
    pub is_prior: bool,
    pub contact_count: u32,
    pub prior_center_m: [f32; 3],
    pub prior_radius_m: f32,
    pub variance_range: (f32, f32),
    pub vertices_m: Vec<f32>,
    pub normals: Vec<f32>,
    pub variance: Vec<f32>,
    pub indices: Vec<u32>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct JointsFrame {
    pub stamp_ns: i64,
    pub mode: u32,
    pub positions_rad: Vec<f32>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct TrialFrame {
    pub phase: u32,
    pub object: u32,
    pub index: u32,
    pub total: u32,
    pub remaining_s: f32,
    pub duration_s: f32,
    pub target_position_m: [f32; 3],
    pub target_orientation: [f32; 4],
    pub footprint_m: [f32; 3],
    pub prior_center_m: [f32; 3],
    pub prior_radius_m: f32,
    pub flags: u32,
    pub failure: u32,
    pub result: [f32; 3],
    pub trial_id: String,
}

/// What the bridge sends, decoded (the Rust twin of the page's decoder).
#[derive(Debug, Clone, PartialEq)]
pub enum ServerFrame {
    Hello(serde_json::Value),
    Robot(serde_json::Value),
    Arm(JointsFrame),
    Hand(JointsFrame),
    Mesh(MeshFrame),
    Trial(TrialFrame),
    Status(Status),
    Forces { normal_force_n: [f32; 4], contact_bits: u32, stale: bool },
    ArmEvent { kind: u32, stamp_ns: i64, detail: String },
    Pong { token: u64, server_ns: i64 },
    Control { flags: u32, rejected_inputs: u64 },
}

fn vec3(r: &mut Reader<'_>) -> Result<[f32; 3], FrameError> {
    Ok([r.f32()?, r.f32()?, r.f32()?])
}

pub fn decode_server_frame(msg: &[u8]) -> Result<ServerFrame, FrameError> {
    let (kind, payload) = split_frame(msg, usize::MAX)?;
    let mut r = Reader::new(payload);
    let json = |p: &[u8]| serde_json::from_slice(p).map_err(|e| FrameError::Malformed(format!("json: {e}")));
    let out = match kind {
        Kind::Hello => return Ok(ServerFrame::Hello(json(payload)?)),
        Kind::Robot => return Ok(ServerFrame::Robot(json(payload)?)),
        Kind::Arm | Kind::Hand => {
            let stamp_ns = r.i64()?;
            let mode = r.u32()?;
            let n = r.u32()? as usize;
            let f = JointsFrame { stamp_ns, mode, positions_rad: r.f32s(n)? };
            if kind == Kind::Arm { ServerFrame::Arm(f) } else { ServerFrame::Hand(f) }
        }
        Kind::Mesh => {
            let revision = r.u64()?;
            let stamp_ns = r.i64()?;
            let seq = r.u64()?;
            let flags = r.u32()?;
            let nv = r.u32()? as usize;
            let ni = r.u32()? as usize;
            let contact_count = r.u32()?;
            let prior_center_m = vec3(&mut r)?;
            let prior_radius_m = r.f32()?;
            let variance_range = (r.f32()?, r.f32()?);
            let vertices_m = r.f32s(nv * 3)?;
            let normals = if flags & MESH_FLAG_NORMALS != 0 { r.f32s(nv * 3)? } else { Vec::new() };
            let variance = if flags & MESH_FLAG_VARIANCE != 0 { r.f32s(nv)? } else { Vec::new() };
            let indices = r.u32s(ni)?;
            ServerFrame::Mesh(MeshFrame {
                revision,
                stamp_ns,
                seq,
                is_prior: flags & MESH_FLAG_PRIOR != 0,
                contact_count,
                prior_center_m,
                prior_radius_m,
                variance_range,
                vertices_m,
                normals,
                variance,
                indices,
            })
        }
        Kind::Trial => ServerFrame::Trial(TrialFrame {
            phase: r.u32()?,
            object: r.u32()?,
            index: r.u32()?,
            total: r.u32()?,
            remaining_s: r.f32()?,
            duration_s: r.f32()?,
            target_position_m: vec3(&mut r)?,
            target_orientation: [r.f32()?, r.f32()?, r.f32()?, r.f32()?],
            footprint_m: vec3(&mut r)?,
            prior_center_m: vec3(&mut r)?,
            prior_radius_m: r.f32()?,
            flags: r.u32()?,
            failure: r.u32()?,
            result: vec3(&mut r)?,
            trial_id: r.string()?,
        }),
        Kind::Status => {
            let p50 = r.f32()?;
            let p99 = r.f32()?;
            let flags = r.u32()?;
            let arm_mode = r.u32()? as i32;
            let clients = r.u32()?;
            let _reserved = r.u32()?;
            let ages_s = [r.f32()?, r.f32()?, r.f32()?, r.f32()?];
            let n = r.u16()? as usize;
            let stale = (0..n).map(|_| r.string()).collect::<Result<Vec<_>, _>>()?;
            let last_event = r.string()?;
            ServerFrame::Status(Status {
                rtt_ms: (flags & STATUS_LINK_KNOWN != 0).then_some((p50, p99)),
                link_degraded: flags & STATUS_DEGRADED != 0,
                protective_stop: flags & STATUS_PROTECTIVE_STOP != 0,
                emergency_stop: flags & STATUS_EMERGENCY_STOP != 0,
                controller_input: flags & STATUS_CONTROLLER_INPUT != 0,
                arm_mode,
                clients,
                ages_s,
                stale,
                last_event,
            })
        }
        Kind::Forces => ServerFrame::Forces {
            normal_force_n: [r.f32()?, r.f32()?, r.f32()?, r.f32()?],
            contact_bits: r.u32()?,
            stale: r.u32()? != 0,
        },
        Kind::ArmEvent => {
            let kind = r.u32()?;
            let _ = r.u32()?;
            ServerFrame::ArmEvent { kind, stamp_ns: r.i64()?, detail: r.string()? }
        }
        Kind::Pong => ServerFrame::Pong { token: r.u64()?, server_ns: r.i64()? },
        Kind::Control => ServerFrame::Control { flags: r.u32()?, rejected_inputs: r.u64()? },
        Kind::ControllerInput | Kind::Ping => {
            return Err(FrameError::Invalid(format!("{kind:?} is a page frame")));
        }
    };
    r.done()?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mesh(tris: usize) -> v1::ShapeMesh {
        let m = crate::meshgen::hemisphere(tris, [0.5, 0.0, 0.0], 0.1);
        v1::ShapeMesh {
            header: Some(v1::Header { seq: 3, stamp_ns: 1234, source_id: "follower/gp".into(), valid_ns: 0 }),
            variance: (0..m.vertices.len() / 3).map(|i| i as f32 / 7.0).collect(),
            vertices_m: m.vertices,
            normals: m.normals,
            indices: m.indices,
            is_prior: true,
            contact_count: 2,
            revision: 9,
            prior_center_m: Some(v1::Vector3 { x: 0.5, y: 0.0, z: 0.0 }),
            prior_radius_m: 0.1,
            stage_ms: vec![],
        }
    }

    #[test]
    fn mesh_round_trips_bit_for_bit() {
        let m = mesh(1000);
        let bytes = encode_mesh(&m, 100_000).expect("valid");
        let ServerFrame::Mesh(d) = decode_server_frame(&bytes).expect("decodes") else { panic!("not a mesh") };
        let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&d.vertices_m), bits(&m.vertices_m));
        assert_eq!(bits(&d.normals), bits(&m.normals));
        assert_eq!(bits(&d.variance), bits(&m.variance));
        assert_eq!(d.indices, m.indices);
        assert_eq!((d.revision, d.seq, d.stamp_ns, d.is_prior, d.contact_count), (9, 3, 1234, true, 2));
        assert_eq!(MESH_ARRAYS_OFFSET % 4, 0);
    }

    #[test]
    fn bad_meshes_are_refused() {
        let mut m = mesh(100);
        m.indices[5] = 1_000_000;
        assert!(matches!(encode_mesh(&m, 100_000), Err(FrameError::BadMesh(_))));
        let mut m = mesh(100);
        m.variance.pop();
        assert!(matches!(encode_mesh(&m, 100_000), Err(FrameError::BadMesh(_))));
        let mut m = mesh(100);
        m.vertices_m[0] = f32::NAN;
        assert!(matches!(encode_mesh(&m, 100_000), Err(FrameError::BadMesh(_))));
        assert!(matches!(encode_mesh(&mesh(1000), 10), Err(FrameError::TooLarge { .. })));
    }

    #[test]
    fn small_frames_round_trip() {
        let s = Status {
            rtt_ms: Some((1.5, 3.0)),
            link_degraded: true,
            protective_stop: true,
            clients: 2,
            ages_s: [0.1, 0.2, -1.0, 0.3],
            stale: vec!["teleop/follower/hand/state".into()],
            last_event: "protective stop".into(),
            ..Status::default()
        };
        assert_eq!(decode_server_frame(&encode_status(&s).expect("ok")).expect("decodes"), ServerFrame::Status(s));
        let j = encode_joints(Kind::Arm, 5, 3, &[0.5, -1.0]).expect("ok");
        assert_eq!(
            decode_server_frame(&j).expect("decodes"),
            ServerFrame::Arm(JointsFrame { stamp_ns: 5, mode: 3, positions_rad: vec![0.5, -1.0] })
        );
        let t = v1::TrialState { phase: 3, phase_remaining_s: 12.5, trial_id: "d1-s1-r1".into(), ..Default::default() };
        let ServerFrame::Trial(d) = decode_server_frame(&encode_trial(&t).expect("ok")).expect("decodes") else {
            panic!()
        };
        assert_eq!((d.phase, d.remaining_s, d.trial_id.as_str(), d.flags), (3, 12.5, "d1-s1-r1", 0));
    }

    #[test]
    fn client_frames_are_validated() {
        let good = ControllerInput {
            seq: 1,
            grip: true,
            tracked: true,
            trigger: 0.5,
            position_m: [0.4, 0.0, 0.3],
            orientation: [0.0, 0.0, 0.0, 1.0],
        };
        assert_eq!(
            decode_client_frame(&encode_controller_input(&good), 1024).expect("valid"),
            ClientFrame::Controller(good)
        );
        assert_eq!(decode_client_frame(&encode_ping(77), 1024).expect("valid"), ClientFrame::Ping(77));
        let mut bad = good;
        bad.trigger = 1.5;
        assert!(decode_client_frame(&encode_controller_input(&bad), 1024).is_err());
        bad = good;
        bad.orientation = [0.0; 4];
        assert!(decode_client_frame(&encode_controller_input(&bad), 1024).is_err());
        bad = good;
        bad.position_m[1] = f32::INFINITY;
        assert!(decode_client_frame(&encode_controller_input(&bad), 1024).is_err());
        let raw = encode_controller_input(&good);
        assert!(decode_client_frame(&raw[..raw.len() - 1], 1024).is_err(), "truncated");
        let mut wrong_len = raw.to_vec();
        wrong_len.push(0);
        assert!(decode_client_frame(&wrong_len, 1024).is_err(), "length mismatch");
        let mut wrong_version = raw.to_vec();
        wrong_version[0] = 9;
        assert!(matches!(decode_client_frame(&wrong_version, 1024), Err(FrameError::Version(9))));
        assert!(decode_client_frame(&encode_pong(1, 2), 1024).is_err(), "server kinds refused");
        assert!(matches!(decode_client_frame(&[0u8; 2048], 1024), Err(FrameError::TooLarge { .. })));
        assert!(decode_client_frame(&[], 1024).is_err());
    }
}
