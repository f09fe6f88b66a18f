//! The emulated hand's firmware: what it does with each frame (system on/off, set period,
//! torques through the PWM scale, hand-info and position requests) and when it streams, as a
//! pure state machine over the hand's own clock (the wall clock: a device keeps its rates
//! whatever the host or the physics does). The server feeds it frames and the twin's joint
//! state; it never touches the physics itself.

use teleop_allegro::{
    CanFrame, FINGERS, HAND_DOF, HandInfo, JOINTS_PER_FINGER, Message,
    codec::{self, rad_to_counts},
};

use super::AllegroEmulatorConfig;

/// What a frame made the hand do.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Reaction {
    /// Frames the hand answers with.
    pub replies: Vec<CanFrame>,
    /// The motor torques changed: apply [`EmulatedHand::torques_nm`] to the twin.
    pub torques_changed: bool,
    /// A position request for this finger: answer with its positions.
    pub position_request: Option<usize>,
}

/// What the hand counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct HandCounters {
    pub frames: u64,
    /// Frames that are not valid Allegro messages.
    pub malformed: u64,
    /// Valid frames for another hand id, or frames only a hand sends (positions, info).
    pub ignored: u64,
    pub torque_frames: u64,
    /// Torque frames while the servo was off (not applied).
    pub torque_frames_servo_off: u64,
    /// Times the torque watchdog zeroed the motors.
    pub watchdog_zeroings: u64,
    pub position_cycles: u64,
    /// Position cycles skipped because the emulation fell too far behind its schedule.
    pub skipped_cycles: u64,
}

/// Position cycles later than this are skipped rather than sent in a burst, s.
pub const MAX_BACKLOG_S: f64 = 0.25;

#[derive(Debug, Clone)]
pub struct EmulatedHand {
    cfg: AllegroEmulatorConfig,
    servo_on: bool,
    period_ms: u16,
    next_stream_s: f64,
    torques_nm: [f64; HAND_DOF],
    last_torque_s: Option<f64>,
    pub counters: HandCounters,
}

impl EmulatedHand {
    #[must_use]
    pub fn new(cfg: AllegroEmulatorConfig) -> Self {
        Self {
            cfg,
            servo_on: false,
            period_ms: 0,
            next_stream_s: 0.0,
            torques_nm: [0.0; HAND_DOF],
            last_torque_s: None,
            counters: HandCounters::default(),
        }
    }

    #[must_use]
    pub fn servo_on(&self) -> bool {
        self.servo_on
    }

    #[must_use]
    pub fn period_ms(&self) -> u16 {
        self.period_ms
    }

    #[must_use]
    pub fn torques_nm(&self) -> &[f64; HAND_DOF] {
        &self.torques_nm
    }

    fn zero_torques(&mut self) -> bool {
        let changed = self.torques_nm.iter().any(|t| *t != 0.0);
        self.torques_nm = [0.0; HAND_DOF];
        changed
    }

    /// Handles one frame received at `now_s` on the hand's clock.
    pub fn on_frame(&mut self, frame: &CanFrame, now_s: f64) -> Reaction {
        self.counters.frames += 1;
        let mut r = Reaction::default();
        let (hand, msg) = match Message::decode(frame) {
            Ok(v) => v,
            Err(_) => {
                self.counters.malformed += 1;
                return r;
            }
        };
        if hand != self.cfg.hand_id {
            self.counters.ignored += 1;
            return r;
        }
        match msg {
            Message::SystemOn => self.servo_on = true,
            Message::SystemOff => {
                self.servo_on = false;
                r.torques_changed = self.zero_torques();
            }
            Message::SetPeriod { position_ms, .. } => {
                if position_ms > 0 && self.period_ms == 0 {
                    self.next_stream_s = now_s;
                }
                self.period_ms = position_ms;
            }
            Message::SetTorque { finger, pwm } => {
                self.counters.torque_frames += 1;
                if self.servo_on {
                    let f = usize::from(finger);
                    #[allow(clippy::needless_range_loop)] // parallel arrays indexed by joint
                    for j in 0..JOINTS_PER_FINGER {
                        self.torques_nm[4 * f + j] = self.cfg.pwm.pwm_to_torque(pwm[j]);
                    }
                    self.last_torque_s = Some(now_s);
                    r.torques_changed = true;
                } else {
                    self.counters.torque_frames_servo_off += 1;
                }
            }
            Message::HandInfoRequest => {
                let info = HandInfo {
                    hardware_version: self.cfg.hardware_version,
                    firmware_version: self.cfg.firmware_version,
                    hand_type: self.cfg.hand_type,
                    temperature_c: self.cfg.temperature_c,
                    status: u8::from(self.servo_on),
                };
                if let Ok(f) = Message::HandInfo(info).encode(self.cfg.hand_id) {
                    r.replies.push(f);
                }
            }
            Message::FingerPositionRequest { finger } => r.position_request = Some(usize::from(finger)),
            Message::FingerPosition { .. } | Message::HandInfo(_) => self.counters.ignored += 1,
        }
        r
    }

    /// The torque watchdog: with no torque frame for the configured time the motors are
    /// zeroed. Returns `true` when it zeroed them now.
    pub fn watchdog(&mut self, now_s: f64) -> bool {
        let timeout_s = self.cfg.torque_timeout_ms / 1e3;
        match self.last_torque_s {
            Some(t) if now_s - t > timeout_s => {
                self.last_torque_s = None;
                if self.zero_torques() {
                    self.counters.watchdog_zeroings += 1;
                    return true;
                }
                false
            }
            _ => false,
        }
    }

    /// Whether a position cycle is due at `now_s` (and schedules the next one). The schedule
    /// is absolute: cycles missed by a late caller are due at once, up to `MAX_BACKLOG_S`
    /// behind (the host read them late, the hand sent them on time); further behind, the
    /// missed cycles are skipped and counted.
    pub fn stream_due(&mut self, now_s: f64) -> bool {
        if self.period_ms == 0 || now_s + 1e-9 < self.next_stream_s {
            return false;
        }
        let period = f64::from(self.period_ms) * 1e-3;
        if now_s - self.next_stream_s > MAX_BACKLOG_S {
            #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
            let skipped = ((now_s - self.next_stream_s) / period) as u64;
            self.counters.skipped_cycles += skipped;
            self.next_stream_s = now_s;
        }
        self.next_stream_s += period;
        self.counters.position_cycles += 1;
        true
    }

    /// When the hand has something to do next (a position cycle or the torque watchdog), s.
    #[must_use]
    pub fn next_event_s(&self) -> Option<f64> {
        let stream = (self.period_ms > 0).then_some(self.next_stream_s);
        let watchdog = self.last_torque_s.map(|t| t + self.cfg.torque_timeout_ms / 1e3);
        match (stream, watchdog) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }

    /// The position frame of `finger` for joint angles `q_rad`.
    #[must_use]
    pub fn position_frame(&self, finger: usize, q_rad: &[f64; HAND_DOF]) -> Option<CanFrame> {
        if finger >= FINGERS {
            return None;
        }
        let raw = [0, 1, 2, 3].map(|j| rad_to_counts(q_rad[4 * finger + j]));
        #[allow(clippy::cast_possible_truncation)]
        Message::FingerPosition { finger: finger as u8, raw }.encode(self.cfg.hand_id).ok()
    }

    /// The identifier the hand answers on for `message` (for tests and tools).
    #[must_use]
    pub fn id_of(&self, message: u8) -> u32 {
        codec::can_id(message, self.cfg.hand_id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(m: Message) -> CanFrame {
        m.encode(0).expect("encodes")
    }

    #[test]
    fn startup_streams_and_torques_through_the_pwm_scale() {
        let mut h = EmulatedHand::new(AllegroEmulatorConfig::default());
        assert!(!h.stream_due(0.0), "silent before a period is set");
        let r = h.on_frame(&frame(Message::HandInfoRequest), 0.0);
        assert_eq!(r.replies.len(), 1);
        let Ok((_, Message::HandInfo(info))) = Message::decode(&r.replies[0]) else { panic!("info reply") };
        assert!(!info.servo_on());
        h.on_frame(&frame(Message::SetPeriod { position_ms: 3, imu_ms: 0, temperature_ms: 0 }), 0.010);
        let due: usize = (0..=30).filter(|k| h.stream_due(0.010 + f64::from(*k) * 0.001)).count();
        assert_eq!(due, 11, "every 3 ms over 30 ms");
        // Torques before system on are not applied.
        let t = frame(Message::SetTorque { finger: 1, pwm: [600, -1200, 2400, 0] });
        assert!(!h.on_frame(&t, 0.05).torques_changed);
        h.on_frame(&frame(Message::SystemOn), 0.05);
        assert!(h.on_frame(&t, 0.05).torques_changed);
        assert_eq!(&h.torques_nm()[4..8], &[0.5, -1.0, 1.0, 0.0], "PWM / 1200, clamped at the global limit");
        // The watchdog zeroes them when the frames stop.
        assert!(!h.watchdog(0.09));
        assert!(h.watchdog(0.11));
        assert_eq!(h.torques_nm(), &[0.0; HAND_DOF]);
        assert_eq!(h.counters.watchdog_zeroings, 1);
        h.on_frame(&t, 0.2);
        assert!(h.on_frame(&frame(Message::SystemOff), 0.2).torques_changed, "system off zeroes");
        h.on_frame(&frame(Message::SetPeriod { position_ms: 0, imu_ms: 0, temperature_ms: 0 }), 0.3);
        assert!(!h.stream_due(1.0));
    }

    #[test]
    fn a_late_caller_gets_the_missed_cycles_then_the_schedule_resumes() {
        let mut h = EmulatedHand::new(AllegroEmulatorConfig::default());
        h.on_frame(&frame(Message::SetPeriod { position_ms: 3, imu_ms: 0, temperature_ms: 0 }), 1.0);
        assert!(h.stream_due(1.0));
        assert_eq!(h.next_event_s(), Some(1.003));
        // 30 ms late: the ten missed cycles are due now, then none until the next slot.
        let burst = std::iter::from_fn(|| h.stream_due(1.030).then_some(())).count();
        assert_eq!(burst, 10);
        assert!(!h.stream_due(1.0305));
        assert!(h.stream_due(1.033));
        // Far behind (a second): skipped and counted, not sent in a burst.
        let burst = std::iter::from_fn(|| h.stream_due(2.1).then_some(())).count();
        assert_eq!(burst, 1);
        assert!(h.counters.skipped_cycles > 300);
        assert!(!h.stream_due(2.101));
        assert!(h.stream_due(2.103));
        // The watchdog is an event too.
        h.on_frame(&frame(Message::SystemOn), 2.103);
        h.on_frame(&frame(Message::SetTorque { finger: 0, pwm: [1, 1, 1, 1] }), 2.104);
        h.on_frame(&frame(Message::SetPeriod { position_ms: 0, imu_ms: 0, temperature_ms: 0 }), 2.104);
        let next = h.next_event_s().expect("watchdog");
        assert!((next - 2.154).abs() < 1e-9, "{next}");
    }

    #[test]
    fn garbage_and_other_hands_are_counted_not_obeyed() {
        let mut h = EmulatedHand::new(AllegroEmulatorConfig::default());
        h.on_frame(&CanFrame::data(0x7FF, &[1]).expect("frame"), 0.0);
        h.on_frame(&CanFrame::data(codec::can_id(codec::id::SET_TORQUE, 0), &[1, 2]).expect("frame"), 0.0);
        h.on_frame(&Message::SystemOn.encode(1).expect("frame"), 0.0);
        assert!(!h.servo_on());
        assert_eq!((h.counters.malformed, h.counters.ignored), (2, 1));
        let r = h.on_frame(&frame(Message::FingerPositionRequest { finger: 2 }), 0.0);
        assert_eq!(r.position_request, Some(2));
        let q = [0.25; HAND_DOF];
        let f = h.position_frame(2, &q).expect("frame");
        let Ok((0, Message::FingerPosition { finger: 2, raw })) = Message::decode(&f) else { panic!("position") };
        assert!((codec::counts_to_rad(raw[0]) - 0.25).abs() < 1e-3);
    }
}
