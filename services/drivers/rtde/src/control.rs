//! Codes the controller reports (robot mode, safety mode, runtime state, status bits) and the
//! register protocol of a register-based control program (as used by the widely deployed
//! `ur_rtde` client and by our driver): the client writes a command code into input integer
//! register `offset + 0` and its arguments into input double registers `offset + 0…`; the
//! program answers on output integer register `offset + 0`: 1 = ready for a command,
//! 2 = done with the command (the client then writes [`cmd::NONE`] and the program is
//! ready again). Streaming commands (servoJ, speedJ) are taken every cycle without the
//! done step.

/// `robot_mode` (RTDE) / `robotmode` (dashboard).
pub mod robot_mode {
    pub const NO_CONTROLLER: i32 = -1;
    pub const DISCONNECTED: i32 = 0;
    pub const CONFIRM_SAFETY: i32 = 1;
    pub const BOOTING: i32 = 2;
    pub const POWER_OFF: i32 = 3;
    pub const POWER_ON: i32 = 4;
    pub const IDLE: i32 = 5;
    pub const BACKDRIVE: i32 = 6;
    pub const RUNNING: i32 = 7;

    #[must_use]
    pub fn name(mode: i32) -> &'static str {
        match mode {
            NO_CONTROLLER => "NO_CONTROLLER",
            DISCONNECTED => "DISCONNECTED",
            CONFIRM_SAFETY => "CONFIRM_SAFETY",
            BOOTING => "BOOTING",
            POWER_OFF => "POWER_OFF",
            POWER_ON => "POWER_ON",
            IDLE => "IDLE",
            BACKDRIVE => "BACKDRIVE",
            RUNNING => "RUNNING",
            _ => "UNKNOWN",
        }
    }

    #[must_use]
    pub fn from_name(name: &str) -> Option<i32> {
        (-1..=7).find(|m| self::name(*m) == name)
    }
}

/// `safety_mode` (RTDE) / `safetymode` (dashboard).
pub mod safety_mode {
    pub const NORMAL: i32 = 1;
    pub const REDUCED: i32 = 2;
    pub const PROTECTIVE_STOP: i32 = 3;
    pub const RECOVERY: i32 = 4;
    pub const SAFEGUARD_STOP: i32 = 5;
    pub const SYSTEM_EMERGENCY_STOP: i32 = 6;
    pub const ROBOT_EMERGENCY_STOP: i32 = 7;
    pub const VIOLATION: i32 = 8;
    pub const FAULT: i32 = 9;

    #[must_use]
    pub fn name(mode: i32) -> &'static str {
        match mode {
            NORMAL => "NORMAL",
            REDUCED => "REDUCED",
            PROTECTIVE_STOP => "PROTECTIVE_STOP",
            RECOVERY => "RECOVERY",
            SAFEGUARD_STOP => "SAFEGUARD_STOP",
            SYSTEM_EMERGENCY_STOP => "SYSTEM_EMERGENCY_STOP",
            ROBOT_EMERGENCY_STOP => "ROBOT_EMERGENCY_STOP",
            VIOLATION => "VIOLATION",
            FAULT => "FAULT",
            _ => "UNDEFINED_SAFETY_MODE",
        }
    }

    #[must_use]
    pub fn from_name(name: &str) -> Option<i32> {
        (1..=9).find(|m| self::name(*m) == name)
    }

    /// Modes in which the arm does not move on its program.
    #[must_use]
    pub fn is_stopped(mode: i32) -> bool {
        !matches!(mode, NORMAL | REDUCED)
    }
}

/// `runtime_state`.
pub mod runtime_state {
    pub const STOPPING: u32 = 0;
    pub const STOPPED: u32 = 1;
    pub const PLAYING: u32 = 2;
    pub const PAUSING: u32 = 3;
    pub const PAUSED: u32 = 4;
    pub const RESUMING: u32 = 5;
}

/// Bits of `robot_status_bits`.
pub mod robot_status {
    pub const POWER_ON: u32 = 1 << 0;
    pub const PROGRAM_RUNNING: u32 = 1 << 1;
    pub const TEACH_BUTTON: u32 = 1 << 2;
    pub const POWER_BUTTON: u32 = 1 << 3;
}

/// Bits of `safety_status_bits`.
pub mod safety_status {
    pub const NORMAL_MODE: u32 = 1 << 0;
    pub const REDUCED_MODE: u32 = 1 << 1;
    pub const PROTECTIVE_STOPPED: u32 = 1 << 2;
    pub const RECOVERY_MODE: u32 = 1 << 3;
    pub const SAFEGUARD_STOPPED: u32 = 1 << 4;
    pub const SYSTEM_EMERGENCY_STOPPED: u32 = 1 << 5;
    pub const ROBOT_EMERGENCY_STOPPED: u32 = 1 << 6;
    pub const EMERGENCY_STOPPED: u32 = 1 << 7;
    pub const VIOLATION: u32 = 1 << 8;
    pub const FAULT: u32 = 1 << 9;
    pub const STOPPED_DUE_TO_SAFETY: u32 = 1 << 10;

    /// The bits for a safety mode.
    #[must_use]
    pub fn for_mode(mode: i32) -> u32 {
        use super::safety_mode as m;
        match mode {
            m::NORMAL => NORMAL_MODE,
            m::REDUCED => REDUCED_MODE,
            m::PROTECTIVE_STOP => PROTECTIVE_STOPPED | STOPPED_DUE_TO_SAFETY,
            m::RECOVERY => RECOVERY_MODE,
            m::SAFEGUARD_STOP => SAFEGUARD_STOPPED | STOPPED_DUE_TO_SAFETY,
            m::SYSTEM_EMERGENCY_STOP => SYSTEM_EMERGENCY_STOPPED | EMERGENCY_STOPPED | STOPPED_DUE_TO_SAFETY,
            m::ROBOT_EMERGENCY_STOP => ROBOT_EMERGENCY_STOPPED | EMERGENCY_STOPPED | STOPPED_DUE_TO_SAFETY,
            m::VIOLATION => VIOLATION | STOPPED_DUE_TO_SAFETY,
            m::FAULT => FAULT | STOPPED_DUE_TO_SAFETY,
            _ => 0,
        }
    }
}

/// Command codes of the register protocol.
pub mod cmd {
    pub const NONE: i32 = 0;
    pub const SPEEDJ: i32 = 9;
    pub const SPEEDL: i32 = 10;
    pub const SERVOJ: i32 = 11;
    pub const SPEED_STOP: i32 = 15;
    pub const SERVO_STOP: i32 = 16;
    pub const SERVOL: i32 = 24;
    pub const STOPL: i32 = 33;
    pub const STOPJ: i32 = 34;
    pub const SET_WATCHDOG: i32 = 35;
    pub const STOP_SCRIPT: i32 = 255;

    /// Commands taken every cycle without the done handshake.
    #[must_use]
    pub fn is_streaming(code: i32) -> bool {
        matches!(code, SPEEDJ | SPEEDL | SERVOJ | SERVOL | 6 | 25 | 26 | 27 | 38 | 58 | 66 | 67 | 68 | 69 | 70 | 71)
    }
}

/// Values of output integer register `offset + 0`.
pub mod handshake {
    pub const READY: i32 = 1;
    pub const DONE: i32 = 2;
}

/// Argument positions (input double registers, relative to the offset).
pub mod args {
    /// servoJ: q[0..6], then velocity, acceleration, time, lookahead time, gain.
    pub const SERVOJ_VELOCITY: usize = 6;
    pub const SERVOJ_ACCELERATION: usize = 7;
    pub const SERVOJ_TIME: usize = 8;
    pub const SERVOJ_LOOKAHEAD: usize = 9;
    pub const SERVOJ_GAIN: usize = 10;
    /// speedJ: qd[0..6], then acceleration, time.
    pub const SPEEDJ_ACCELERATION: usize = 6;
    pub const SPEEDJ_TIME: usize = 7;
    /// speed stop, servo stop, stopJ: deceleration; set watchdog: minimum frequency.
    pub const FIRST: usize = 0;
    /// stopJ's asynchronous flag (input integer register `offset + 1`).
    pub const STOPJ_ASYNC_INT: usize = 1;
    /// Ranges of servoJ's lookahead time (s) and gain.
    pub const LOOKAHEAD_RANGE_S: (f64, f64) = (0.03, 0.2);
    pub const GAIN_RANGE: (f64, f64) = (100.0, 2000.0);
}
