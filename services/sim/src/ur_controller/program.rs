//! The control-program interpreter: what the controller does, cycle by cycle, while a
//! register-based control program (the `ur_rtde` family's, or our driver's) runs.
//!
//! Such a program is a loop around the register protocol of `teleop_rtde::control`: read
//! the command code, run it, answer on the handshake register, `sync()` to the next cycle.
//! It is recognised by that protocol in its text (reads of input integer registers, writes
//! of output integer registers) and by its register offset (`reg_offset_int = 0 | 24`,
//! default 0); the interpreter then behaves as the program would, one step per controller
//! cycle. Joint motions become joint targets of the twin's controller: servo targets go
//! through its servo filter (servoj's lookahead time and gain, run once per cycle of simulated
//! time by [`crate::arm_controller::ArmController`]), speed ramps and decelerations are
//! trajectories computed here and followed directly.

use teleop_rtde::control::{args, cmd, handshake};
use teleop_rtde::variables::REGISTER_COUNT;

use super::registers::Registers;
use crate::arm_controller::{ARM_DOF, ServoFilter};

/// The controller's setpoint (position and velocity) at the start of a cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoint {
    pub q_rad: [f64; ARM_DOF],
    pub qd_rad_s: [f64; ARM_DOF],
}

/// A joint target for the twin's controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ArmTarget {
    /// Followed exactly (within the limits): a trajectory computed by the program.
    Direct([f64; ARM_DOF]),
    /// A servoj target, followed through the servo filter.
    Servo { q_rad: [f64; ARM_DOF], filter: ServoFilter },
}

impl ArmTarget {
    #[must_use]
    pub fn q_rad(&self) -> [f64; ARM_DOF] {
        match self {
            Self::Direct(q) | Self::Servo { q_rad: q, .. } => *q,
        }
    }
}

/// A joint-space motion, advanced once per cycle.
#[derive(Debug, Clone, PartialEq)]
pub enum Motion {
    /// No new targets: the arm holds the last one.
    Hold,
    /// servoJ: the newest target wins; the controller's servo filter follows it.
    Servo { q_rad: [f64; ARM_DOF], filter: ServoFilter },
    /// speedJ: ramp to `qd_goal` with `acceleration`.
    Speed { qd_goal: [f64; ARM_DOF], acceleration: f64, q_rad: [f64; ARM_DOF], qd_rad_s: [f64; ARM_DOF] },
    /// stopJ-like deceleration, all joints stopping together.
    Stop { deceleration: [f64; ARM_DOF], q_rad: [f64; ARM_DOF], qd_rad_s: [f64; ARM_DOF] },
}

impl Motion {
    /// A deceleration at `deceleration` (rad/s²) from `from`; joints are slowed in proportion
    /// so that they stop at the same time, as stopj does.
    #[must_use]
    pub fn stop_from(from: &Setpoint, deceleration: f64) -> Self {
        let a = if deceleration.is_finite() && deceleration > 0.0 { deceleration } else { 4.0 };
        let peak = from.qd_rad_s.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let t_stop = peak / a;
        let decel = from.qd_rad_s.map(|v| if t_stop > 0.0 { v.abs() / t_stop } else { a });
        Self::Stop { deceleration: decel, q_rad: from.q_rad, qd_rad_s: from.qd_rad_s }
    }

    /// Advances one cycle of `dt` s; the joint target to send, if any.
    pub fn advance(&mut self, dt: f64) -> Option<ArmTarget> {
        match self {
            Self::Hold => None,
            Self::Servo { q_rad, filter } => Some(ArmTarget::Servo { q_rad: *q_rad, filter: *filter }),
            Self::Speed { qd_goal, acceleration, q_rad, qd_rad_s } => {
                let dv = *acceleration * dt;
                for i in 0..ARM_DOF {
                    qd_rad_s[i] += (qd_goal[i] - qd_rad_s[i]).clamp(-dv, dv);
                    q_rad[i] += qd_rad_s[i] * dt;
                }
                Some(ArmTarget::Direct(*q_rad))
            }
            Self::Stop { deceleration, q_rad, qd_rad_s } => {
                for i in 0..ARM_DOF {
                    let v = qd_rad_s[i];
                    let dv = (deceleration[i] * dt).min(v.abs());
                    // Trapezoidal integration over the cycle keeps the stopping distance v²/2a.
                    let v_next = v - v.signum() * dv;
                    q_rad[i] += 0.5 * (v + v_next) * dt;
                    qd_rad_s[i] = v_next;
                }
                Some(ArmTarget::Direct(*q_rad))
            }
        }
    }

    #[must_use]
    pub fn is_stopped(&self) -> bool {
        match self {
            Self::Hold => true,
            Self::Stop { qd_rad_s, .. } => qd_rad_s.iter().all(|v| *v == 0.0),
            _ => false,
        }
    }
}

/// Why a program ended.
#[derive(Debug, Clone, PartialEq)]
pub enum ProgramEnd {
    /// The client sent "stop script".
    StopScript,
    /// The RTDE input watchdog expired (no update of the command register in time).
    Watchdog { period_s: f64 },
    /// A command the program cannot run (a runtime error on a real controller).
    Error(String),
}

/// What one cycle of the program produced.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    pub target: Option<ArmTarget>,
    pub end: Option<ProgramEnd>,
}

/// A running register-protocol program.
#[derive(Debug, Clone)]
pub struct ControlProgram {
    pub name: String,
    pub offset_int: usize,
    pub offset_float: usize,
    motion: Motion,
    executing: bool,
    /// A synchronous stop whose "done" is answered once the arm stands still.
    done_when_stopped: bool,
    watchdog_min_hz: Option<f64>,
    /// Counts of commands run, by kind (for tests and logs).
    pub servo_cycles: u64,
    pub speed_cycles: u64,
    pub commands: u64,
}

/// Why a program text was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScriptError {
    #[error("no `def name():` … `end` program in the text")]
    NoProgram,
    #[error("program '{0}' does not use the register protocol; only register-based control programs are emulated")]
    NotRegisterProtocol(String),
    #[error("register offset {0} leaves no room for the protocol's registers")]
    BadOffset(usize),
}

/// The name of the first top-level `def name():` of `text`.
#[must_use]
pub fn program_name(text: &str) -> Option<String> {
    text.lines().find_map(|l| {
        let rest = l.strip_prefix("def ")?;
        let name = rest.split('(').next()?.trim();
        (!name.is_empty()).then(|| name.to_owned())
    })
}

fn offset_of(text: &str, var: &str) -> Result<usize, ScriptError> {
    for line in text.lines() {
        let t = line.trim();
        let t = t.strip_prefix("global ").unwrap_or(t);
        if let Some(rest) = t.strip_prefix(var)
            && let Some(value) = rest.trim_start().strip_prefix('=')
        {
            // Only the leading digits: injected values may be followed by more text.
            let v = value.trim_start();
            let digits: String = v.chars().take_while(char::is_ascii_digit).collect();
            if let Ok(n) = digits.parse::<usize>() {
                return if n + 12 <= REGISTER_COUNT { Ok(n) } else { Err(ScriptError::BadOffset(n)) };
            }
        }
    }
    Ok(0)
}

impl ControlProgram {
    /// Recognises a register-based control program in a script text.
    pub fn recognise(text: &str) -> Result<Self, ScriptError> {
        let name = program_name(text).ok_or(ScriptError::NoProgram)?;
        let uses_protocol = text.contains("read_input_integer_register")
            && text.contains("write_output_integer_register")
            && text.contains("sync()");
        if !uses_protocol {
            return Err(ScriptError::NotRegisterProtocol(name));
        }
        Ok(Self {
            name,
            offset_int: offset_of(text, "reg_offset_int")?,
            offset_float: offset_of(text, "reg_offset_float")?,
            motion: Motion::Hold,
            executing: false,
            done_when_stopped: false,
            watchdog_min_hz: None,
            servo_cycles: 0,
            speed_cycles: 0,
            commands: 0,
        })
    }

    /// The program starts: it signals ready.
    pub fn begin(&mut self, regs: &mut Registers) {
        regs.output_int[self.offset_int] = handshake::READY;
    }

    #[must_use]
    pub fn motion(&self) -> &Motion {
        &self.motion
    }

    fn float(&self, regs: &Registers, i: usize) -> f64 {
        regs.input_double[self.offset_float + i]
    }

    fn joints(&self, regs: &Registers) -> [f64; ARM_DOF] {
        std::array::from_fn(|i| self.float(regs, i))
    }

    /// One controller cycle.
    pub fn step(&mut self, regs: &mut Registers, setpoint: &Setpoint, now_s: f64, dt: f64) -> Step {
        if let Some(hz) = self.watchdog_min_hz {
            let period = 1.0 / hz;
            if now_s - regs.input_int_written_s[self.offset_int] > period {
                return Step { target: None, end: Some(ProgramEnd::Watchdog { period_s: period }) };
            }
        }
        let code = regs.input_int[self.offset_int];
        let mut end = None;
        if cmd::is_streaming(code) {
            end = self.stream(code, regs, setpoint);
            regs.output_int[self.offset_int] = handshake::READY;
        } else if code == cmd::NONE {
            self.executing = false;
            if !self.done_when_stopped {
                regs.output_int[self.offset_int] = handshake::READY;
            }
        } else if !self.executing {
            self.executing = true;
            self.commands += 1;
            end = self.command(code, regs, setpoint);
            if end.is_none() && !self.done_when_stopped {
                regs.output_int[self.offset_int] = handshake::DONE;
            }
        }
        if end.is_some() {
            return Step { target: None, end };
        }
        let target = self.motion.advance(dt);
        if self.done_when_stopped && self.motion.is_stopped() {
            self.done_when_stopped = false;
            self.motion = Motion::Hold;
            regs.output_int[self.offset_int] = handshake::DONE;
        }
        Step { target, end: None }
    }

    fn stream(&mut self, code: i32, regs: &Registers, setpoint: &Setpoint) -> Option<ProgramEnd> {
        match code {
            cmd::SERVOJ => {
                let lookahead = self.float(regs, args::SERVOJ_LOOKAHEAD);
                let gain = self.float(regs, args::SERVOJ_GAIN);
                let (l0, l1) = args::LOOKAHEAD_RANGE_S;
                let (g0, g1) = args::GAIN_RANGE;
                if !(l0..=l1).contains(&lookahead) || !(g0..=g1).contains(&gain) {
                    return Some(ProgramEnd::Error(format!(
                        "servoj: lookahead_time {lookahead} or gain {gain} out of range"
                    )));
                }
                let q = self.joints(regs);
                if q.iter().any(|v| !v.is_finite()) {
                    return Some(ProgramEnd::Error("servoj: target is not finite".into()));
                }
                self.servo_cycles += 1;
                self.motion = Motion::Servo { q_rad: q, filter: ServoFilter { lookahead_s: lookahead, gain } };
                None
            }
            cmd::SPEEDJ => {
                let qd = self.joints(regs);
                let acceleration = self.float(regs, args::SPEEDJ_ACCELERATION);
                if qd.iter().any(|v| !v.is_finite()) || !(acceleration.is_finite() && acceleration > 0.0) {
                    return Some(ProgramEnd::Error("speedj: speeds or acceleration invalid".into()));
                }
                self.speed_cycles += 1;
                match &mut self.motion {
                    Motion::Speed { qd_goal, acceleration: a, .. } => {
                        *qd_goal = qd;
                        *a = acceleration;
                    }
                    _ => {
                        self.motion = Motion::Speed {
                            qd_goal: qd,
                            acceleration,
                            q_rad: setpoint.q_rad,
                            qd_rad_s: setpoint.qd_rad_s,
                        }
                    }
                }
                None
            }
            other => Some(ProgramEnd::Error(format!("command {other} is not emulated by the twin"))),
        }
    }

    fn command(&mut self, code: i32, regs: &Registers, setpoint: &Setpoint) -> Option<ProgramEnd> {
        match code {
            cmd::SPEED_STOP | cmd::SERVO_STOP | cmd::STOPJ => {
                let decel = self.float(regs, args::FIRST);
                let from = self.current(setpoint);
                self.motion = Motion::stop_from(&from, decel);
                let asynchronous = code == cmd::STOPJ && regs.input_int[self.offset_int + args::STOPJ_ASYNC_INT] != 0;
                self.done_when_stopped = !asynchronous;
                None
            }
            cmd::SET_WATCHDOG => {
                let hz = self.float(regs, args::FIRST);
                self.watchdog_min_hz = (hz.is_finite() && hz > 0.0).then_some(hz);
                None
            }
            cmd::STOP_SCRIPT => Some(ProgramEnd::StopScript),
            other => Some(ProgramEnd::Error(format!("command {other} is not emulated by the twin"))),
        }
    }

    /// Where the motion is now: its own state for speed and stop, the controller's setpoint
    /// otherwise (servoing included: the servo filter's state is the setpoint).
    fn current(&self, setpoint: &Setpoint) -> Setpoint {
        match &self.motion {
            Motion::Speed { q_rad, qd_rad_s, .. } | Motion::Stop { q_rad, qd_rad_s, .. } => {
                Setpoint { q_rad: *q_rad, qd_rad_s: *qd_rad_s }
            }
            _ => *setpoint,
        }
    }

    /// The controlled stop when the program ends while moving.
    #[must_use]
    pub fn final_stop(&self, setpoint: &Setpoint, deceleration: f64) -> Motion {
        Motion::stop_from(&self.current(setpoint), deceleration)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SCRIPT: &str = "def control():\n  global reg_offset_int = 24\n  global reg_offset_float = 24\n  while True:\n    c = read_input_integer_register(0 + reg_offset_int)\n    write_output_integer_register(0 + reg_offset_int, 1)\n    sync()\n  end\nend\n";

    fn still() -> Setpoint {
        Setpoint { q_rad: [0.0; ARM_DOF], qd_rad_s: [0.0; ARM_DOF] }
    }

    #[test]
    fn recognises_the_register_protocol_and_its_offset() {
        let p = ControlProgram::recognise(SCRIPT).expect("recognised");
        assert_eq!((p.name.as_str(), p.offset_int, p.offset_float), ("control", 24, 24));
        assert!(matches!(
            ControlProgram::recognise("def x():\n  movej([0,0,0,0,0,0])\nend\n"),
            Err(ScriptError::NotRegisterProtocol(_))
        ));
        assert_eq!(ControlProgram::recognise("movej([0,0,0,0,0,0])\n").err(), Some(ScriptError::NoProgram));
    }

    #[test]
    fn handshake_servo_and_synchronous_stop() {
        let mut p = ControlProgram::recognise(SCRIPT).expect("recognised");
        let mut r = Registers::default();
        p.begin(&mut r);
        assert_eq!(r.output_int[24], handshake::READY);
        r.input_int[24] = cmd::SERVOJ;
        r.input_double[24..30].copy_from_slice(&[0.1, 0.2, 0.3, 0.4, 0.5, 0.6]);
        r.input_double[24 + args::SERVOJ_LOOKAHEAD] = 0.1;
        r.input_double[24 + args::SERVOJ_GAIN] = 300.0;
        r.input_int_written_s[24] = 0.0;
        let s = p.step(&mut r, &still(), 0.0, 0.008);
        let filter = ServoFilter { lookahead_s: 0.1, gain: 300.0 };
        assert_eq!(s.target, Some(ArmTarget::Servo { q_rad: [0.1, 0.2, 0.3, 0.4, 0.5, 0.6], filter }));
        assert_eq!(r.output_int[24], handshake::READY);
        // A synchronous stop from a moving setpoint answers "done" only once stopped.
        r.input_int[24] = cmd::STOPJ;
        r.input_double[24] = 2.0;
        let moving = Setpoint { q_rad: [0.0; ARM_DOF], qd_rad_s: [1.0, 0.5, 0.0, 0.0, 0.0, 0.0] };
        let mut cycles = 0;
        let mut last = [0.0; ARM_DOF];
        loop {
            let s = p.step(&mut r, &moving, 0.0, 0.008);
            if let Some(t) = s.target {
                assert!(matches!(t, ArmTarget::Direct(_)), "a stop is a trajectory of the program");
                last = t.q_rad();
            }
            cycles += 1;
            if r.output_int[24] == handshake::DONE {
                break;
            }
            assert!(cycles < 1000);
        }
        // 1 rad/s at 2 rad/s² stops after 0.5 s and 0.25 rad; the slower joint proportionally.
        assert!((cycles as f64 * 0.008 - 0.5).abs() < 0.02, "{cycles} cycles");
        // Within the discretisation of the controller's cycle (a·dt² at 8 ms: 1.3e-4 rad).
        let tol = 2.0 * 0.008 * 0.008;
        assert!((last[0] - 0.25).abs() < tol && (last[1] - 0.125).abs() < tol, "{last:?}");
        r.input_int[24] = cmd::NONE;
        p.step(&mut r, &moving, 0.0, 0.008);
        assert_eq!(r.output_int[24], handshake::READY);
    }

    #[test]
    fn speedj_ramps_and_watchdog_and_errors_end_the_program() {
        let mut p = ControlProgram::recognise(SCRIPT).expect("recognised");
        let mut r = Registers::default();
        p.begin(&mut r);
        r.input_int[24] = cmd::SPEEDJ;
        r.input_double[24] = 0.5;
        r.input_double[24 + args::SPEEDJ_ACCELERATION] = 1.0;
        let mut q0 = 0.0;
        for _ in 0..125 {
            q0 = p.step(&mut r, &still(), 0.0, 0.008).target.expect("moving").q_rad()[0];
        }
        // 0.5 s ramp (0.125 rad) then 0.5 s at 0.5 rad/s (0.25 rad).
        assert!((q0 - 0.375).abs() < 0.01, "{q0}");
        // Watchdog armed at 10 Hz: a stale command register ends the program.
        r.input_int[24] = cmd::SET_WATCHDOG;
        r.input_double[24] = 10.0;
        r.input_int_written_s[24] = 1.0;
        assert_eq!(p.step(&mut r, &still(), 1.0, 0.008).end, None);
        r.input_int[24] = cmd::NONE;
        assert_eq!(p.step(&mut r, &still(), 1.05, 0.008).end, None);
        assert!(matches!(p.step(&mut r, &still(), 1.2, 0.008).end, Some(ProgramEnd::Watchdog { .. })));
        let mut p = ControlProgram::recognise(SCRIPT).expect("recognised");
        r.input_int_written_s[24] = 0.0;
        r.input_int[24] = 1;
        assert!(matches!(p.step(&mut r, &still(), 0.0, 0.008).end, Some(ProgramEnd::Error(_))));
        r.input_int[24] = cmd::STOP_SCRIPT;
        let mut p = ControlProgram::recognise(SCRIPT).expect("recognised");
        assert_eq!(p.step(&mut r, &still(), 0.0, 0.008).end, Some(ProgramEnd::StopScript));
    }
}
