//! Emulation of the UR controller's joint motion: a servo target stream in, a joint setpoint
//! out, once per controller cycle (125 Hz on a CB3, 500 Hz on an e-series), limited in
//! position, velocity and acceleration like the real controller, with its protective stop.
//!
//! Between two controller cycles the physics interpolates the setpoint linearly, as the
//! controller's own joint servos do. This module never touches the physics: it is a pure
//! function of the targets and of its own state, so it is tested on its own.

use serde::{Deserialize, Serialize};

/// Number of arm joints.
pub const ARM_DOF: usize = 6;

/// The UR controller's motion limits and cycle.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ArmControllerConfig {
    /// Controller cycle: 125 Hz (CB3) or 500 Hz (e-series).
    pub cycle_hz: f64,
    /// Joint speed limit (the UR5's 180°/s on every joint).
    pub max_velocity_rad_s: [f64; ARM_DOF],
    /// Joint acceleration limit applied to the servo stream.
    pub max_acceleration_rad_s2: [f64; ARM_DOF],
    /// Joint position limits (lower, upper).
    pub lower_limit_rad: [f64; ARM_DOF],
    pub upper_limit_rad: [f64; ARM_DOF],
    /// Pressing force on the fixed scene (table, base) above which the controller raises a
    /// protective stop.
    pub protective_stop_force_n: f64,
    /// Where the arm starts on a reset.
    pub home_rad: [f64; ARM_DOF],
}

impl Default for ArmControllerConfig {
    fn default() -> Self {
        use std::f64::consts::{PI, TAU};
        Self {
            cycle_hz: 125.0,
            max_velocity_rad_s: [3.15; ARM_DOF],
            max_acceleration_rad_s2: [15.0; ARM_DOF],
            lower_limit_rad: [-TAU, -TAU, -PI, -TAU, -TAU, -TAU],
            upper_limit_rad: [TAU, TAU, PI, TAU, TAU, TAU],
            protective_stop_force_n: 150.0,
            home_rad: [0.0, -1.9, 1.9, -1.571, -1.571, 0.0],
        }
    }
}

/// Why the controller refuses to move.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum StopReason {
    /// The arm pressed on the fixed scene above the force threshold.
    Contact,
    /// A stop requested through the API (e.g. a dashboard `stop`).
    Requested,
}

/// The controller's state: the setpoint the joints follow and what it is asked to do.
#[derive(Debug, Clone)]
pub struct ArmController {
    config: ArmControllerConfig,
    setpoint: [f64; ARM_DOF],
    velocity: [f64; ARM_DOF],
    target: [f64; ARM_DOF],
    previous_target: [f64; ARM_DOF],
    /// Setpoint at the start of the current cycle, for the in-cycle interpolation.
    cycle_start: [f64; ARM_DOF],
    stop: Option<StopReason>,
    /// How many targets were clamped into the joint limits, and refused as non-finite.
    pub clamped_targets: u64,
    pub rejected_targets: u64,
}

impl ArmController {
    #[must_use]
    pub fn new(config: ArmControllerConfig) -> Self {
        let home = config.home_rad;
        let mut c = Self {
            config,
            setpoint: home,
            velocity: [0.0; ARM_DOF],
            target: home,
            previous_target: home,
            cycle_start: home,
            stop: None,
            clamped_targets: 0,
            rejected_targets: 0,
        };
        c.reset(home);
        c
    }

    #[must_use]
    pub fn config(&self) -> &ArmControllerConfig {
        &self.config
    }

    /// Puts the arm at rest at `q` (a reset of the scene), clearing any stop.
    pub fn reset(&mut self, q: [f64; ARM_DOF]) {
        let q = self.clamp_to_limits(q);
        self.setpoint = q;
        self.cycle_start = q;
        self.target = q;
        self.previous_target = q;
        self.velocity = [0.0; ARM_DOF];
        self.stop = None;
    }

    fn clamp_to_limits(&self, mut q: [f64; ARM_DOF]) -> [f64; ARM_DOF] {
        for (i, v) in q.iter_mut().enumerate() {
            *v = v.clamp(self.config.lower_limit_rad[i], self.config.upper_limit_rad[i]);
        }
        q
    }

    /// The latest servo target (servoJ semantics: the newest one wins). Returns `false`, and
    /// counts it, when a value is not finite; out-of-range values are clamped and counted.
    pub fn set_target(&mut self, q: [f64; ARM_DOF]) -> bool {
        if q.iter().any(|v| !v.is_finite()) {
            self.rejected_targets += 1;
            return false;
        }
        let clamped = self.clamp_to_limits(q);
        if clamped != q {
            self.clamped_targets += 1;
        }
        self.target = clamped;
        true
    }

    /// Stops the arm: the setpoint stays where it is and targets are ignored until
    /// [`Self::unlock`].
    pub fn protective_stop(&mut self, reason: StopReason) {
        if self.stop.is_none() {
            self.stop = Some(reason);
        }
        self.velocity = [0.0; ARM_DOF];
        self.cycle_start = self.setpoint;
        // A stopped controller forgets its target: resuming must not jump to an old one.
        self.target = self.setpoint;
        self.previous_target = self.setpoint;
    }

    /// Clears a protective stop ("unlock protective stop" on the dashboard).
    pub fn unlock(&mut self) {
        self.stop = None;
        self.target = self.setpoint;
        self.previous_target = self.setpoint;
    }

    #[must_use]
    pub fn stopped(&self) -> Option<StopReason> {
        self.stop
    }

    /// One controller cycle: moves the setpoint toward the target within the limits.
    pub fn cycle(&mut self) {
        let dt = 1.0 / self.config.cycle_hz;
        self.cycle_start = self.setpoint;
        if self.stop.is_some() {
            self.velocity = [0.0; ARM_DOF];
            return;
        }
        for i in 0..ARM_DOF {
            let v_max = self.config.max_velocity_rad_s[i];
            let a_max = self.config.max_acceleration_rad_s2[i];
            // The target's own velocity, so a feasible moving target is followed exactly and
            // only the residual error is braked with the stopping-distance bound.
            let target_velocity = (self.target[i] - self.previous_target[i]) / dt;
            let residual = self.previous_target[i] - self.setpoint[i];
            // Discrete stopping speed: the largest speed from which braking at a_max per cycle still
            // stops within the residual.
            let braking = a_max * dt * ((0.25 + 2.0 * residual.abs() / (a_max * dt * dt)).sqrt() - 0.5);
            let correction = residual.signum() * (residual.abs() / dt).min(braking);
            let desired = target_velocity + correction;
            let v_prev = self.velocity[i];
            let v = (v_prev + (desired - v_prev).clamp(-a_max * dt, a_max * dt)).clamp(-v_max, v_max);
            let next =
                (self.setpoint[i] + v * dt).clamp(self.config.lower_limit_rad[i], self.config.upper_limit_rad[i]);
            self.velocity[i] = (next - self.setpoint[i]) / dt;
            self.setpoint[i] = next;
        }
        self.previous_target = self.target;
    }

    /// The setpoint at fraction `alpha` ∈ [0, 1] of the current cycle.
    #[must_use]
    pub fn interpolated(&self, alpha: f64) -> [f64; ARM_DOF] {
        let mut q = [0.0; ARM_DOF];
        for (i, v) in q.iter_mut().enumerate() {
            *v = self.cycle_start[i] + alpha * (self.setpoint[i] - self.cycle_start[i]);
        }
        q
    }

    /// The setpoint at the end of the current cycle (`target_q` of RTDE).
    #[must_use]
    pub fn setpoint(&self) -> [f64; ARM_DOF] {
        self.setpoint
    }

    /// The setpoint velocity of the current cycle (`target_qd` of RTDE).
    #[must_use]
    pub fn velocity(&self) -> [f64; ARM_DOF] {
        self.velocity
    }

    #[must_use]
    pub fn target(&self) -> [f64; ARM_DOF] {
        self.target
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn controller(cycle_hz: f64) -> ArmController {
        let cfg = ArmControllerConfig { cycle_hz, home_rad: [0.0; ARM_DOF], ..ArmControllerConfig::default() };
        ArmController::new(cfg)
    }

    #[test]
    fn feasible_path_is_followed_exactly_at_both_cycles() {
        for hz in [125.0, 500.0] {
            let mut c = controller(hz);
            let dt = 1.0 / hz;
            let mut worst: f64 = 0.0;
            for k in 1..(3.0 * hz) as usize {
                let t = k as f64 * dt;
                let q = 0.5 * (std::f64::consts::PI * t).sin() * (1.0 - (-4.0 * t).exp());
                c.set_target([q; ARM_DOF]);
                c.cycle();
                worst = worst.max((c.setpoint()[0] - q).abs());
            }
            assert!(worst < 1e-3, "{hz} Hz: worst error {worst}");
        }
    }

    #[test]
    fn step_target_is_limited_and_reached_without_overshoot() {
        let mut c = controller(500.0);
        c.set_target([1.0, -1.0, 0.5, 0.0, 0.0, 0.0]);
        let dt = 1.0 / 500.0;
        let mut v_prev = [0.0; ARM_DOF];
        let mut peak: f64 = 0.0;
        for _ in 0..1500 {
            c.cycle();
            #[allow(clippy::needless_range_loop)] // parallel arrays indexed by joint
            for i in 0..ARM_DOF {
                let v = c.velocity()[i];
                assert!(v.abs() <= 3.15 + 1e-9);
                assert!((v - v_prev[i]).abs() <= 15.0 * dt + 1e-9, "acceleration limit");
                v_prev[i] = v;
            }
            peak = peak.max(c.setpoint()[0]);
        }
        assert!((c.setpoint()[0] - 1.0).abs() < 1e-6 && (c.setpoint()[1] + 1.0).abs() < 1e-6);
        assert!(peak < 1.0 + 2e-3, "overshoot {peak}");
        assert!(c.velocity().iter().all(|v| v.abs() < 1e-6));
    }

    #[test]
    fn stop_freezes_and_ignores_targets_until_unlocked() {
        let mut c = controller(125.0);
        c.set_target([0.5; ARM_DOF]);
        for _ in 0..5 {
            c.cycle();
        }
        c.protective_stop(StopReason::Contact);
        let held = c.setpoint();
        c.set_target([1.0; ARM_DOF]);
        for _ in 0..5 {
            c.cycle();
        }
        assert_eq!(c.setpoint(), held);
        assert_eq!(c.stopped(), Some(StopReason::Contact));
        c.unlock();
        c.cycle();
        assert_eq!(c.setpoint(), held, "no jump to a target sent while stopped");
    }

    #[test]
    fn bad_targets_are_refused_or_clamped() {
        let mut c = controller(125.0);
        assert!(!c.set_target([f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0]));
        assert_eq!(c.rejected_targets, 1);
        assert!(c.set_target([0.0, 0.0, 10.0, 0.0, 0.0, 0.0]));
        assert_eq!(c.clamped_targets, 1);
        assert!((c.target()[2] - std::f64::consts::PI).abs() < 1e-12);
    }
}
