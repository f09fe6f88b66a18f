//! The driver's configuration: which transport, which hand, the stream period, the PD gains,
//! the clamps and the timeouts.

use serde::{Deserialize, Serialize};

use crate::{
    codec::{HAND_DOF, MAX_HAND_ID, PwmConfig},
    transport::TransportConfig,
};

/// Joint limits of the Allegro v4 right hand (rad), joint order 4·f + j.
#[must_use]
pub fn allegro_v4_limits() -> [[f64; 2]; HAND_DOF] {
    let finger = [[-0.47, 0.47], [-0.196, 1.61], [-0.174, 1.709], [-0.227, 1.618]];
    let thumb = [[0.263, 1.396], [-0.105, 1.163], [-0.189, 1.644], [-0.162, 1.719]];
    let mut out = [[0.0; 2]; HAND_DOF];
    for f in 0..3 {
        out[4 * f..4 * f + 4].copy_from_slice(&finger);
    }
    out[12..16].copy_from_slice(&thumb);
    out
}

/// The `[follower.hand.driver]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DriverConfig {
    /// How the hand is reached (`transport = "socketcand"` or `"socketcan"`).
    pub can: TransportConfig,
    /// The hand's id on the bus (the low two bits of every identifier).
    pub hand_id: u8,
    /// Position stream period asked of the hand, ms (3 → ≈ 333 Hz).
    pub position_period_ms: u16,
    /// No complete position cycle for this long: the stream is lost (reported; no torque is
    /// sent without fresh positions, so the hand's own watchdog zeroes its motors).
    pub stream_timeout_ms: f64,
    /// Still lost after this long: the start-up sequence is sent again (a reset hand).
    pub restart_after_ms: f64,
    /// Pause between attempts to open the transport.
    pub reconnect_delay_ms: f64,
    /// How long to wait for the first positions after the start-up sequence before
    /// reporting the stream as lost.
    pub startup_timeout_ms: f64,
    /// PD gains per joint.
    pub kp_nm_rad: [f64; HAND_DOF],
    pub kd_nm_s_rad: [f64; HAND_DOF],
    /// Software torque limit before the PWM conversion, N·m.
    pub max_torque_nm: f64,
    pub pwm: PwmConfig,
    /// Targets are clamped into these limits, and no torque pushes a joint further past one.
    pub joint_limits_rad: [[f64; 2]; HAND_DOF],
    /// Cut-off of the low-pass filter on the finite-difference velocity, Hz.
    pub velocity_filter_hz: f64,
}

impl Default for DriverConfig {
    fn default() -> Self {
        Self {
            can: TransportConfig::default(),
            hand_id: 0,
            position_period_ms: 3,
            stream_timeout_ms: 50.0,
            restart_after_ms: 1000.0,
            reconnect_delay_ms: 500.0,
            startup_timeout_ms: 1000.0,
            kp_nm_rad: [1.5; HAND_DOF],
            kd_nm_s_rad: [0.04; HAND_DOF],
            max_torque_nm: 0.6,
            pwm: PwmConfig::default(),
            joint_limits_rad: allegro_v4_limits(),
            velocity_filter_hz: 60.0,
        }
    }
}

fn positive(what: &str, v: f64) -> Result<(), String> {
    if v.is_finite() && v > 0.0 { Ok(()) } else { Err(format!("{what} = {v} must be positive")) }
}

impl DriverConfig {
    pub fn validate(&self) -> Result<(), String> {
        if self.hand_id > MAX_HAND_ID {
            return Err(format!("hand_id {} out of 0..=3", self.hand_id));
        }
        if self.position_period_ms == 0 {
            return Err("position_period_ms must be at least 1".into());
        }
        positive("stream_timeout_ms", self.stream_timeout_ms)?;
        positive("restart_after_ms", self.restart_after_ms)?;
        positive("reconnect_delay_ms", self.reconnect_delay_ms)?;
        positive("startup_timeout_ms", self.startup_timeout_ms)?;
        positive("velocity_filter_hz", self.velocity_filter_hz)?;
        if !(self.max_torque_nm.is_finite() && self.max_torque_nm >= 0.0) {
            return Err(format!("max_torque_nm = {} must be ≥ 0", self.max_torque_nm));
        }
        for j in 0..HAND_DOF {
            let (kp, kd) = (self.kp_nm_rad[j], self.kd_nm_s_rad[j]);
            if !(kp.is_finite() && kp >= 0.0 && kd.is_finite() && kd >= 0.0) {
                return Err(format!("joint {j}: gains kp {kp} kd {kd} must be finite and ≥ 0"));
            }
            let [lo, hi] = self.joint_limits_rad[j];
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(format!("joint {j}: limits [{lo}, {hi}] are not an interval"));
            }
        }
        self.pwm.validate()
    }

    /// The nominal time between two position cycles, s.
    #[must_use]
    pub fn period_s(&self) -> f64 {
        f64::from(self.position_period_ms) * 1e-3
    }
}
