//! Emulation of the UR controller's joint motion: a servo target stream in, a joint setpoint
//! out, once per controller cycle (125 Hz on a CB3, 500 Hz on an e-series), limited in
//! position, velocity and acceleration like the real controller, with its protective stop.
//!
//! Two ways of following the targets: a direct target ([`ArmController::set_target`]) is
//! followed exactly when its motion respects the limits (the controller's own trajectories:
//! speedj ramps, stops, scripted motions); a servoj target ([`ArmController::set_servo_target`])
//! goes through the controller's servo filter ([`ServoFilter`], lookahead time and gain), as a
//! streamed target does on a UR. The filter runs here, once per cycle of simulated time, so a
//! target that reaches the controller a cycle late is smoothed as on the real controller
//! rather than replayed as a velocity step.
//!
//! Between two controller cycles the physics interpolates the setpoint linearly, as the
//! controller's own joint servos do. This module never touches the physics: it is a pure
//! function of the targets and of its own state, so it is tested on its own.

use serde::{Deserialize, Serialize};
use teleop_rtde::control::args;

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

/// How servoj follows its target on a UR controller. The script manual describes `gain` as
/// the P-term that adjusts the current position towards the target, and `lookahead_time` as
/// projecting the current position forward in time with the current velocity: the servo
/// drives the projected position `q + lookahead_time · q̇` onto the target,
/// q̈ = gain · (q_target − (q + lookahead_time · q̇)), within the joints' acceleration and
/// speed limits.
///
/// On a target moving at constant speed this trails it by exactly `lookahead_time` (q̈ = 0 ⇒
/// q_target − q = lookahead_time · q̇; plus half a cycle here, each target being held over
/// the cycle it arrived for), which is what real controllers show: servoj(…, 0.03,
/// 1200) streamed at 500 Hz lags its targets by about 30 ms plus a few communication cycles.
/// A longer lookahead damps more (damping ratio gain · lookahead / (2 √gain): 0.87 at the
/// defaults 0.1 s / 300, 0.52 at 0.03 s / 1200, where the manual warns of vibrations), a
/// higher gain settles faster.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ServoFilter {
    pub lookahead_s: f64,
    pub gain: f64,
}

impl ServoFilter {
    /// Integration step (s): below the controller cycle, so that the response does not depend
    /// on whether the controller runs at 125 or 500 Hz (√2000 · h ≈ 0.01: stable and accurate
    /// with semi-implicit Euler over the whole documented range).
    const STEP_S: f64 = 2.5e-4;
}

/// Which kind of target the controller follows.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Follow {
    /// Exactly, within the limits.
    Direct,
    /// Through the servo filter, whose velocity at the end of the last cycle is kept.
    Servo { filter: ServoFilter, qd_rad_s: [f64; ARM_DOF] },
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
    follow: Follow,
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
            follow: Follow::Direct,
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
        self.follow = Follow::Direct;
    }

    fn clamp_to_limits(&self, mut q: [f64; ARM_DOF]) -> [f64; ARM_DOF] {
        for (i, v) in q.iter_mut().enumerate() {
            *v = v.clamp(self.config.lower_limit_rad[i], self.config.upper_limit_rad[i]);
        }
        q
    }

    /// The latest target, followed directly (the newest one wins). Returns `false`, and
    /// counts it, when a value is not finite; out-of-range values are clamped and counted.
    pub fn set_target(&mut self, q: [f64; ARM_DOF]) -> bool {
        if !self.accept(q) {
            return false;
        }
        if matches!(self.follow, Follow::Servo { .. }) {
            // From the servo's motion on: the direct limiter takes the setpoint's own speed as
            // the starting point, with nothing left over from the servo's target.
            self.follow = Follow::Direct;
            self.previous_target = self.setpoint;
        }
        true
    }

    /// The latest servoj target, followed through `filter` (the newest one wins; refused and
    /// clamped as [`Self::set_target`]). A filter outside its documented range (lookahead
    /// 0.03–0.2 s, gain 100–2000) is refused too: the caller checks it as the controller does.
    pub fn set_servo_target(&mut self, q: [f64; ARM_DOF], filter: ServoFilter) -> bool {
        let ((l0, l1), (g0, g1)) = (args::LOOKAHEAD_RANGE_S, args::GAIN_RANGE);
        let valid = (l0..=l1).contains(&filter.lookahead_s) && (g0..=g1).contains(&filter.gain);
        if !valid {
            self.rejected_targets += 1;
            return false;
        }
        if !self.accept(q) {
            return false;
        }
        self.follow = match self.follow {
            Follow::Servo { qd_rad_s, .. } => Follow::Servo { filter, qd_rad_s },
            // Servoing starts from where the setpoint is, at its speed.
            Follow::Direct => Follow::Servo { filter, qd_rad_s: self.velocity },
        };
        true
    }

    fn accept(&mut self, q: [f64; ARM_DOF]) -> bool {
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

    /// The servo filter in use, if the target is a servoj target.
    #[must_use]
    pub fn servo_filter(&self) -> Option<ServoFilter> {
        match self.follow {
            Follow::Servo { filter, .. } => Some(filter),
            Follow::Direct => None,
        }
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
        self.follow = Follow::Direct;
    }

    /// Clears a protective stop ("unlock protective stop" on the dashboard).
    pub fn unlock(&mut self) {
        self.stop = None;
        self.target = self.setpoint;
        self.previous_target = self.setpoint;
        self.follow = Follow::Direct;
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
        if let Follow::Servo { filter, qd_rad_s } = self.follow {
            let mut qd = qd_rad_s;
            self.servo_cycle(filter, &mut qd, dt);
            self.follow = Follow::Servo { filter, qd_rad_s: qd };
            self.previous_target = self.target;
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

    /// One cycle of the servo filter toward the target, integrated below the cycle, within
    /// the acceleration, speed and position limits; `qd` is the filter's velocity.
    #[allow(clippy::needless_range_loop)] // parallel arrays indexed by joint
    fn servo_cycle(&mut self, filter: ServoFilter, qd: &mut [f64; ARM_DOF], dt: f64) {
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        let n = (dt / ServoFilter::STEP_S).ceil().clamp(1.0, 1e4) as usize;
        #[allow(clippy::cast_precision_loss)]
        let h = dt / n as f64;
        let c = &self.config;
        for i in 0..ARM_DOF {
            let (a_max, v_max) = (c.max_acceleration_rad_s2[i], c.max_velocity_rad_s[i]);
            let (lo, hi) = (c.lower_limit_rad[i], c.upper_limit_rad[i]);
            let mut q = self.setpoint[i];
            let mut v = qd[i];
            for _ in 0..n {
                let a = (filter.gain * (self.target[i] - (q + filter.lookahead_s * v))).clamp(-a_max, a_max);
                v = (v + a * h).clamp(-v_max, v_max);
                q += v * h;
                if q < lo || q > hi {
                    q = q.clamp(lo, hi);
                    v = 0.0;
                }
            }
            qd[i] = v;
            self.velocity[i] = (q - self.setpoint[i]) / dt;
            self.setpoint[i] = q;
        }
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

    /// A servoj stream of `path` sampled once per cycle; (time, joint 0) at each cycle's end.
    fn servo_path(hz: f64, filter: ServoFilter, seconds: f64, path: impl Fn(f64) -> f64) -> Vec<(f64, f64)> {
        let mut c = controller(hz);
        c.reset([path(0.0); ARM_DOF]);
        let dt = 1.0 / hz;
        (1..=(seconds * hz) as usize)
            .map(|k| {
                // The target that reached the controller before the cycle that ends at k·dt.
                assert!(c.set_servo_target([path((k - 1) as f64 * dt); ARM_DOF], filter));
                c.cycle();
                (k as f64 * dt, c.setpoint()[0])
            })
            .collect()
    }

    #[test]
    fn servoj_trails_a_moving_target_by_its_lookahead_time_at_both_cycles() {
        for hz in [125.0, 500.0] {
            for (lookahead, gain) in [(0.1, 300.0), (0.03, 1200.0), (0.2, 100.0)] {
                let v = 0.2;
                let out = servo_path(hz, ServoFilter { lookahead_s: lookahead, gain }, 5.0, |t| v * t);
                // After the transient: q(t) = v (t − lookahead − half a cycle), the half cycle
                // being the target held over the cycle it arrived for (within the filter's
                // integration step).
                let (t, q) = *out.last().expect("samples");
                let lag = t - q / v - 0.5 / hz;
                assert!((lag - lookahead).abs() < 5e-4, "{hz} Hz, {lookahead} s / {gain}: lag {lag}");
            }
        }
    }

    #[test]
    fn servoj_settles_on_a_held_target_and_follows_a_sine_with_a_constant_delay() {
        let filter = ServoFilter { lookahead_s: 0.1, gain: 300.0 };
        let out = servo_path(125.0, filter, 3.0, |t| if t > 0.0 { 0.05 } else { 0.0 });
        let peak = out.iter().map(|s| s.1).fold(f64::MIN, f64::max);
        // Damping ratio 0.87: an overshoot of e^(−πζ/√(1−ζ²)) ≈ 0.4 % of the step.
        assert!(peak < 0.05 * 1.006, "peak {peak}");
        assert!((out.last().expect("samples").1 - 0.05).abs() < 1e-7);
        // A 0.2 Hz sine: the same delay, and the shape within 0.4 % (the filter is a delay up
        // to its second-order term, (lookahead²/2 − 1/gain) · q̈: 2.6e-4 rad here).
        let w = std::f64::consts::TAU * 0.2;
        let out = servo_path(125.0, filter, 10.0, |t| 0.1 * (w * t).sin());
        let delay = 0.1 + 0.5 / 125.0;
        let worst = out
            .iter()
            .filter(|s| s.0 > 3.0)
            .map(|(t, q)| (q - 0.1 * (w * (t - delay)).sin()).abs())
            .fold(0.0, f64::max);
        assert!(worst < 4e-4, "worst {worst} rad from the delayed target");
    }

    #[test]
    fn servoj_keeps_the_limits_and_hands_over_to_direct_targets_without_a_jump() {
        let mut c = controller(500.0);
        let dt = 1.0 / 500.0;
        let stiff = ServoFilter { lookahead_s: 0.03, gain: 2000.0 };
        assert!(c.set_servo_target([1.0, -1.0, 0.0, 0.0, 0.0, 0.0], stiff));
        let mut v_prev = [0.0; ARM_DOF];
        for _ in 0..200 {
            c.cycle();
            for (v, p) in c.velocity().iter().zip(&mut v_prev) {
                assert!(v.abs() <= 3.15 + 1e-9, "speed {v}");
                assert!((v - *p).abs() <= 15.0 * dt + 1e-9, "acceleration {}", (v - *p) / dt);
                *p = *v;
            }
        }
        assert!(c.velocity()[0] > 1.0, "still on its way at speed");
        // A direct target (a stop's first point) continues from the servo's motion.
        let q = c.setpoint();
        let next: [f64; ARM_DOF] = std::array::from_fn(|i| q[i] + c.velocity()[i] * dt);
        assert!(c.set_target(next));
        c.cycle();
        assert!(c.servo_filter().is_none());
        assert!((c.setpoint()[0] - next[0]).abs() < 1e-9, "{} vs {}", c.setpoint()[0], next[0]);
        // A filter outside the documented range is refused.
        assert!(!c.set_servo_target(q, ServoFilter { lookahead_s: 0.01, gain: 300.0 }));
        assert!(!c.set_servo_target(q, ServoFilter { lookahead_s: 0.1, gain: 5000.0 }));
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
