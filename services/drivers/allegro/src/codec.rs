//! The Allegro Hand v4 CAN frames, both directions: what the driver sends (system on/off,
//! set period, torques, hand-info and position requests) and what the hand sends back
//! (finger positions, hand info). The twin's emulation decodes the commands and encodes the
//! replies with these same functions, so a frame means the same thing at both ends.
//!
//! Identifiers: `(message id << 2) | hand id`, 11-bit standard frames. Finger order 0 index,
//! 1 middle, 2 ring, 3 thumb; joint `4·f + j`. Payload integers are little-endian.

use std::f64::consts::PI;

use crate::error::CodecError;

/// Joints of the hand.
pub const HAND_DOF: usize = 16;
/// Fingers of the hand, and joints per finger.
pub const FINGERS: usize = 4;
pub const JOINTS_PER_FINGER: usize = 4;
/// Largest hand id the identifier's two low bits can carry.
pub const MAX_HAND_ID: u8 = 3;

/// Message ids (before the shift by two).
pub mod id {
    pub const SYSTEM_ON: u8 = 0x40;
    pub const SYSTEM_OFF: u8 = 0x41;
    /// `+ finger`: four int16 PWM values, joints j0..j3.
    pub const SET_TORQUE: u8 = 0x60;
    /// `+ finger`: four int16 raw positions (from the hand), or a request (remote / empty).
    pub const FINGER_POSITION: u8 = 0x20;
    /// Remote request; the reply carries versions, hand type, temperature and status.
    pub const HAND_INFO: u8 = 0x80;
    /// Three uint16 periods in ms: position, IMU, temperature (0 stops that stream).
    pub const SET_PERIOD: u8 = 0x81;
}

/// Radians per raw position count: raw × (333.3 / 65536) degrees.
pub const RAD_PER_COUNT: f64 = 333.3 / 65536.0 * PI / 180.0;

/// One classic CAN frame with a standard (11-bit) identifier.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CanFrame {
    id: u16,
    len: u8,
    data: [u8; 8],
    remote: bool,
}

impl CanFrame {
    /// A data frame. Fails for an identifier above 11 bits or more than 8 bytes.
    pub fn data(id: u32, payload: &[u8]) -> Result<Self, CodecError> {
        let id = u16::try_from(id).ok().filter(|i| *i <= 0x7FF).ok_or(CodecError::Identifier(id))?;
        if payload.len() > 8 {
            return Err(CodecError::Length { id: u32::from(id), len: payload.len() });
        }
        let mut data = [0u8; 8];
        data[..payload.len()].copy_from_slice(payload);
        #[allow(clippy::cast_possible_truncation)]
        Ok(Self { id, len: payload.len() as u8, data, remote: false })
    }

    /// A remote (request) frame.
    pub fn remote(id: u32) -> Result<Self, CodecError> {
        let mut f = Self::data(id, &[])?;
        f.remote = true;
        Ok(f)
    }

    #[must_use]
    pub fn id(&self) -> u32 {
        u32::from(self.id)
    }

    #[must_use]
    pub fn payload(&self) -> &[u8] {
        &self.data[..usize::from(self.len)]
    }

    #[must_use]
    pub fn is_remote(&self) -> bool {
        self.remote
    }

    /// A request is a remote frame, or an empty data frame for transports that cannot carry
    /// the remote flag (socketcand's raw mode has no syntax for it).
    #[must_use]
    pub fn is_request(&self) -> bool {
        self.remote || self.len == 0
    }
}

/// The identifier of `message` for hand `hand`.
#[must_use]
pub fn can_id(message: u8, hand: u8) -> u32 {
    (u32::from(message) << 2) | u32::from(hand & MAX_HAND_ID)
}

/// (message id, hand id) of an identifier.
#[must_use]
pub fn split_id(id: u32) -> (u8, u8) {
    #[allow(clippy::cast_possible_truncation)]
    (((id >> 2) & 0xFF) as u8, (id & 0x3) as u8)
}

/// Raw position counts to radians.
#[must_use]
pub fn counts_to_rad(raw: i16) -> f64 {
    f64::from(raw) * RAD_PER_COUNT
}

/// Radians to raw counts, saturating at the int16 range (±166°, beyond every joint's travel).
#[must_use]
pub fn rad_to_counts(rad: f64) -> i16 {
    if !rad.is_finite() {
        return 0;
    }
    #[allow(clippy::cast_possible_truncation)]
    let v = (rad / RAD_PER_COUNT).round().clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16;
    v
}

/// Left or right hand, as the hand-info reply says.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HandType {
    Right,
    Left,
}

/// The hand-info reply.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HandInfo {
    pub hardware_version: u16,
    pub firmware_version: u16,
    pub hand_type: HandType,
    pub temperature_c: u8,
    /// Bit 0: servo on; bit 1: high-temperature fault; bit 2: internal communication fault.
    pub status: u8,
}

impl HandInfo {
    #[must_use]
    pub fn servo_on(&self) -> bool {
        self.status & 0x01 != 0
    }
}

/// Every message of the protocol this system uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Message {
    SystemOn,
    SystemOff,
    /// PWM per joint j0..j3 of `finger`.
    SetTorque {
        finger: u8,
        pwm: [i16; JOINTS_PER_FINGER],
    },
    /// Raw positions of `finger` (from the hand).
    FingerPosition {
        finger: u8,
        raw: [i16; JOINTS_PER_FINGER],
    },
    /// A request for one finger's positions.
    FingerPositionRequest {
        finger: u8,
    },
    SetPeriod {
        position_ms: u16,
        imu_ms: u16,
        temperature_ms: u16,
    },
    HandInfoRequest,
    HandInfo(HandInfo),
}

fn i16x4(values: &[i16; 4]) -> [u8; 8] {
    let mut out = [0u8; 8];
    for (k, v) in values.iter().enumerate() {
        out[2 * k..2 * k + 2].copy_from_slice(&v.to_le_bytes());
    }
    out
}

fn read_i16x4(p: &[u8]) -> [i16; 4] {
    [0, 1, 2, 3].map(|k| i16::from_le_bytes([p[2 * k], p[2 * k + 1]]))
}

fn finger_of(base: u8, message: u8) -> Option<u8> {
    message.checked_sub(base).filter(|f| usize::from(*f) < FINGERS)
}

impl Message {
    /// The frame that carries this message to or from hand `hand`.
    pub fn encode(&self, hand: u8) -> Result<CanFrame, CodecError> {
        if hand > MAX_HAND_ID {
            return Err(CodecError::HandId(hand));
        }
        let check_finger = |f: u8| {
            if usize::from(f) < FINGERS { Ok(f) } else { Err(CodecError::Finger(f)) }
        };
        match *self {
            Message::SystemOn => CanFrame::data(can_id(id::SYSTEM_ON, hand), &[]),
            Message::SystemOff => CanFrame::data(can_id(id::SYSTEM_OFF, hand), &[]),
            Message::SetTorque { finger, pwm } => {
                CanFrame::data(can_id(id::SET_TORQUE + check_finger(finger)?, hand), &i16x4(&pwm))
            }
            Message::FingerPosition { finger, raw } => {
                CanFrame::data(can_id(id::FINGER_POSITION + check_finger(finger)?, hand), &i16x4(&raw))
            }
            Message::FingerPositionRequest { finger } => {
                CanFrame::remote(can_id(id::FINGER_POSITION + check_finger(finger)?, hand))
            }
            Message::SetPeriod { position_ms, imu_ms, temperature_ms } => {
                let mut p = [0u8; 6];
                p[0..2].copy_from_slice(&position_ms.to_le_bytes());
                p[2..4].copy_from_slice(&imu_ms.to_le_bytes());
                p[4..6].copy_from_slice(&temperature_ms.to_le_bytes());
                CanFrame::data(can_id(id::SET_PERIOD, hand), &p)
            }
            Message::HandInfoRequest => CanFrame::remote(can_id(id::HAND_INFO, hand)),
            Message::HandInfo(info) => {
                let hw = info.hardware_version.to_le_bytes();
                let fw = info.firmware_version.to_le_bytes();
                let kind = match info.hand_type {
                    HandType::Right => 0,
                    HandType::Left => 1,
                };
                CanFrame::data(
                    can_id(id::HAND_INFO, hand),
                    &[hw[0], hw[1], fw[0], fw[1], kind, info.temperature_c, info.status, 0],
                )
            }
        }
    }

    /// The hand id and message a frame carries. Unknown identifiers and payloads of the wrong
    /// length are typed errors, never a panic.
    pub fn decode(frame: &CanFrame) -> Result<(u8, Message), CodecError> {
        let (message, hand) = split_id(frame.id());
        let p = frame.payload();
        let need = |n: usize| {
            if p.len() >= n { Ok(()) } else { Err(CodecError::Length { id: frame.id(), len: p.len() }) }
        };
        let msg = match message {
            id::SYSTEM_ON => Message::SystemOn,
            id::SYSTEM_OFF => Message::SystemOff,
            id::SET_PERIOD => {
                need(6)?;
                Message::SetPeriod {
                    position_ms: u16::from_le_bytes([p[0], p[1]]),
                    imu_ms: u16::from_le_bytes([p[2], p[3]]),
                    temperature_ms: u16::from_le_bytes([p[4], p[5]]),
                }
            }
            id::HAND_INFO if frame.is_request() => Message::HandInfoRequest,
            id::HAND_INFO => {
                need(7)?;
                let hand_type = match p[4] {
                    0 => HandType::Right,
                    1 => HandType::Left,
                    other => {
                        return Err(CodecError::Value { id: frame.id(), what: "hand type", value: i64::from(other) });
                    }
                };
                Message::HandInfo(HandInfo {
                    hardware_version: u16::from_le_bytes([p[0], p[1]]),
                    firmware_version: u16::from_le_bytes([p[2], p[3]]),
                    hand_type,
                    temperature_c: p[5],
                    status: p[6],
                })
            }
            m => {
                if let Some(finger) = finger_of(id::SET_TORQUE, m) {
                    need(8)?;
                    Message::SetTorque { finger, pwm: read_i16x4(p) }
                } else if let Some(finger) = finger_of(id::FINGER_POSITION, m) {
                    if frame.is_request() {
                        Message::FingerPositionRequest { finger }
                    } else {
                        need(8)?;
                        Message::FingerPosition { finger, raw: read_i16x4(p) }
                    }
                } else {
                    return Err(CodecError::UnknownMessage(frame.id()));
                }
            }
        };
        Ok((hand, msg))
    }
}

/// Torque → PWM conversion and its clamps (v4 at 12 V: PWM = torque × 1200).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PwmConfig {
    /// PWM counts per N·m.
    pub pwm_per_nm: f64,
    /// Per-joint limit of |PWM| (joint order 4·f + j).
    pub joint_limit_pwm: [f64; HAND_DOF],
    /// Limit of |PWM| for every joint.
    pub global_limit_pwm: f64,
}

impl Default for PwmConfig {
    fn default() -> Self {
        // Per-joint limits of the vendor's v4 driver: roll 375, proximal 675, middle 450,
        // distal 285; thumb 525, 405, 270, 270.
        let finger = [375.0, 675.0, 450.0, 285.0];
        let thumb = [525.0, 405.0, 270.0, 270.0];
        let mut joint_limit_pwm = [0.0; HAND_DOF];
        for f in 0..3 {
            joint_limit_pwm[4 * f..4 * f + 4].copy_from_slice(&finger);
        }
        joint_limit_pwm[12..16].copy_from_slice(&thumb);
        Self { pwm_per_nm: 1200.0, joint_limit_pwm, global_limit_pwm: 1200.0 }
    }
}

impl PwmConfig {
    pub fn validate(&self) -> Result<(), String> {
        if !(self.pwm_per_nm.is_finite() && self.pwm_per_nm > 0.0) {
            return Err(format!("pwm_per_nm {} must be positive", self.pwm_per_nm));
        }
        if !(self.global_limit_pwm.is_finite()
            && self.global_limit_pwm > 0.0
            && self.global_limit_pwm <= f64::from(i16::MAX))
        {
            return Err(format!("global_limit_pwm {} out of (0, 32767]", self.global_limit_pwm));
        }
        if let Some((j, l)) = self.joint_limit_pwm.iter().enumerate().find(|(_, l)| !(l.is_finite() && **l >= 0.0)) {
            return Err(format!("joint_limit_pwm[{j}] = {l} must be ≥ 0"));
        }
        Ok(())
    }

    /// The PWM of joint `joint` for `torque_nm`, clamped per joint and globally. A
    /// non-finite torque gives 0.
    #[must_use]
    pub fn torque_to_pwm(&self, joint: usize, torque_nm: f64) -> i16 {
        if !torque_nm.is_finite() {
            return 0;
        }
        let limit = self.joint_limit_pwm.get(joint).copied().unwrap_or(0.0).min(self.global_limit_pwm);
        #[allow(clippy::cast_possible_truncation)]
        let pwm = (torque_nm * self.pwm_per_nm).clamp(-limit, limit).round() as i16;
        pwm
    }

    /// The torque a PWM value stands for (what the hand's motors produce), N·m.
    #[must_use]
    pub fn pwm_to_torque(&self, pwm: i16) -> f64 {
        let clamped = f64::from(pwm).clamp(-self.global_limit_pwm, self.global_limit_pwm);
        clamped / self.pwm_per_nm
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identifiers_carry_message_and_hand() {
        assert_eq!(can_id(id::SYSTEM_ON, 0), 0x100);
        assert_eq!(can_id(id::SET_TORQUE + 3, 2), (0x63 << 2) | 2);
        assert_eq!(split_id(can_id(id::SET_PERIOD, 1)), (id::SET_PERIOD, 1));
    }

    #[test]
    fn every_message_round_trips() {
        let info = HandInfo {
            hardware_version: 0x0400,
            firmware_version: 0x0123,
            hand_type: HandType::Left,
            temperature_c: 31,
            status: 1,
        };
        let all = [
            Message::SystemOn,
            Message::SystemOff,
            Message::SetTorque { finger: 2, pwm: [-1200, 0, 675, -1] },
            Message::FingerPosition { finger: 3, raw: [i16::MIN, -5, 5, i16::MAX] },
            Message::FingerPositionRequest { finger: 1 },
            Message::SetPeriod { position_ms: 3, imu_ms: 0, temperature_ms: 0 },
            Message::HandInfoRequest,
            Message::HandInfo(info),
        ];
        for hand in 0..=MAX_HAND_ID {
            for m in all {
                let frame = m.encode(hand).expect("encodes");
                assert_eq!(Message::decode(&frame).expect("decodes"), (hand, m), "{frame:?}");
            }
        }
    }

    #[test]
    fn the_wire_layout_is_little_endian() {
        let f = Message::SetTorque { finger: 0, pwm: [0x0102, -2, 0, 0] }.encode(0).expect("encodes");
        assert_eq!(f.id(), 0x180);
        assert_eq!(f.payload(), &[0x02, 0x01, 0xFE, 0xFF, 0, 0, 0, 0]);
        let p = Message::SetPeriod { position_ms: 3, imu_ms: 0, temperature_ms: 0 }.encode(0).expect("encodes");
        assert_eq!((p.id(), p.payload()), (0x204, &[3u8, 0, 0, 0, 0, 0][..]));
    }

    #[test]
    fn malformed_frames_are_errors() {
        let short = CanFrame::data(can_id(id::SET_TORQUE, 0), &[1, 2, 3]).expect("frame");
        assert!(matches!(Message::decode(&short), Err(CodecError::Length { .. })));
        let unknown = CanFrame::data(can_id(0x10, 0), &[0; 8]).expect("frame");
        assert!(matches!(Message::decode(&unknown), Err(CodecError::UnknownMessage(_))));
        let bad_type = CanFrame::data(can_id(id::HAND_INFO, 0), &[0, 4, 0, 1, 7, 30, 1]).expect("frame");
        assert!(matches!(Message::decode(&bad_type), Err(CodecError::Value { .. })));
        assert!(CanFrame::data(0x800, &[]).is_err());
        assert!(CanFrame::data(0x100, &[0; 9]).is_err());
        assert!(Message::SetTorque { finger: 4, pwm: [0; 4] }.encode(0).is_err());
        assert!(Message::SystemOn.encode(4).is_err());
    }

    #[test]
    fn positions_convert_both_ways() {
        assert!((counts_to_rad(1000) - 1000.0 * 333.3 / 65536.0 * PI / 180.0).abs() < 1e-12);
        for rad in [-0.47, 0.0, 0.263, 1.709] {
            assert!((counts_to_rad(rad_to_counts(rad)) - rad).abs() <= RAD_PER_COUNT);
        }
        assert_eq!(rad_to_counts(100.0), i16::MAX);
        assert_eq!(rad_to_counts(f64::NAN), 0);
    }

    #[test]
    fn pwm_is_scaled_and_clamped() {
        let pwm = PwmConfig::default();
        assert_eq!(pwm.torque_to_pwm(1, 0.1), 120);
        assert_eq!(pwm.torque_to_pwm(1, 5.0), 675);
        assert_eq!(pwm.torque_to_pwm(3, -5.0), -285);
        assert_eq!(pwm.torque_to_pwm(15, f64::INFINITY), 0);
        assert_eq!(pwm.torque_to_pwm(99, 1.0), 0);
        let loose = PwmConfig { joint_limit_pwm: [5000.0; HAND_DOF], ..PwmConfig::default() };
        assert_eq!(loose.torque_to_pwm(0, 5.0), 1200);
        assert!((pwm.pwm_to_torque(600) - 0.5).abs() < 1e-12);
        assert!((pwm.pwm_to_torque(i16::MAX) - 1.0).abs() < 1e-12);
    }
}
