//! Quest controllers as a leader device: grip = clutch, controller pose → target pose of the
//! hand (relative to where both were when the clutch engaged), trigger → hand closure.
//!
//! One page at a time owns the controls: the first to send input while no other page sent
//! any recently. Every sample is validated before it can move anything: the wire decoder
//! checks ranges and finiteness, this module checks the input box and rejects jumps (a
//! tracking glitch), which also release the clutch. It never talks to an actuator itself: it
//! publishes `ArmCommand` / `HandCommand`, and the follower's safety decides.

use std::{
    sync::Mutex,
    time::{Duration, Instant},
};

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};

use crate::{config::ControllerConfig, error::FrameError, wire::ControllerInput};

#[derive(Debug, Clone, Copy)]
struct Clutch {
    controller_at_engage: Isometry3<f64>,
    target_at_engage: Isometry3<f64>,
}

#[derive(Debug, Default)]
struct State {
    owner: Option<u64>,
    last: Option<(Instant, ControllerInput)>,
    clutch: Option<Clutch>,
    target: Option<Isometry3<f64>>,
    /// The input went stale while the clutch was engaged: the arm is told to hold until the
    /// operator grips again.
    holding: bool,
}

/// What the command publisher sends this tick.
#[derive(Debug, Clone, PartialEq)]
pub struct Commands {
    pub target: Option<Isometry3<f64>>,
    pub arm_enable: bool,
    pub arm_hold: bool,
    pub hand_targets_rad: Option<[f64; 16]>,
    pub hand_enable: bool,
}

/// Why a sample was not used.
#[derive(Debug, Clone, PartialEq)]
pub enum InputVerdict {
    Accepted,
    /// Another page owns the controls (not an error of this page).
    NotOwner,
}

#[derive(Debug)]
pub struct Controller {
    config: ControllerConfig,
    state: Mutex<State>,
}

fn isometry(c: &ControllerInput) -> Isometry3<f64> {
    let p = c.position_m.map(f64::from);
    let q = c.orientation.map(f64::from);
    Isometry3::from_parts(
        Translation3::new(p[0], p[1], p[2]),
        UnitQuaternion::from_quaternion(Quaternion::new(q[3], q[0], q[1], q[2])),
    )
}

impl Controller {
    #[must_use]
    pub fn new(config: ControllerConfig) -> Self {
        Self { config, state: Mutex::new(State::default()) }
    }

    #[must_use]
    pub fn config(&self) -> &ControllerConfig {
        &self.config
    }

    fn timeout(&self) -> Duration {
        Duration::from_millis(self.config.input_timeout_ms)
    }

    /// Flags for the page's `Control` frame.
    #[must_use]
    pub fn flags_for(&self, client: u64) -> u32 {
        let Ok(s) = self.state.lock() else { return 0 };
        let mut f = 0;
        if s.owner == Some(client) {
            f |= crate::wire::CONTROL_OWNER;
            if s.clutch.is_some() {
                f |= crate::wire::CONTROL_CLUTCH;
            }
        }
        f
    }

    /// A page went away: release its ownership (the publisher then holds the arm).
    pub fn disconnect(&self, client: u64) {
        if let Ok(mut s) = self.state.lock()
            && s.owner == Some(client)
        {
            s.owner = None;
            if s.clutch.take().is_some() {
                s.holding = true;
            }
            s.last = None;
        }
    }

    /// One validated sample from page `client`. `tcp` is the commanded link's pose from the
    /// arm's latest joint positions, the anchor of a new clutch.
    pub fn input(
        &self,
        client: u64,
        c: ControllerInput,
        tcp: Option<Isometry3<f64>>,
        now: Instant,
    ) -> Result<InputVerdict, FrameError> {
        let mut s = self.state.lock().map_err(|_| FrameError::Invalid("controller state poisoned".into()))?;
        let fresh_owner = s.owner.filter(|_| s.last.is_some_and(|(t, _)| now.duration_since(t) < self.timeout() * 4));
        match fresh_owner {
            Some(o) if o != client => return Ok(InputVerdict::NotOwner),
            Some(_) => {}
            None => {
                s.owner = Some(client);
                s.last = None;
                s.clutch = None;
            }
        }
        let (lo, hi) = (self.config.input_box_min_m, self.config.input_box_max_m);
        if c.tracked && (0..3).any(|i| !(lo[i]..=hi[i]).contains(&f64::from(c.position_m[i]))) {
            s.clutch = None;
            return Err(FrameError::Invalid(format!("controller position {:?} outside the input box", c.position_m)));
        }
        if let Some((t, prev)) = s.last
            && prev.tracked
            && c.tracked
            && now.duration_since(t) < self.timeout()
        {
            let step =
                (Vector3::from(c.position_m.map(f64::from)) - Vector3::from(prev.position_m.map(f64::from))).norm();
            if step > self.config.max_step_m {
                s.clutch = None;
                s.last = Some((now, c));
                return Err(FrameError::Invalid(format!("controller jumped {step:.3} m in one sample")));
            }
        }
        s.last = Some((now, c));
        s.holding = false;
        let pose = isometry(&c);
        if c.grip && c.tracked {
            if s.clutch.is_none() {
                // Anchor on the arm's own report; else on the last target we commanded.
                if let Some(anchor) = tcp.or(s.target) {
                    s.clutch = Some(Clutch { controller_at_engage: pose, target_at_engage: anchor });
                }
            }
            if let Some(cl) = s.clutch {
                let dp =
                    (pose.translation.vector - cl.controller_at_engage.translation.vector) * self.config.position_scale;
                let dr = pose.rotation * cl.controller_at_engage.rotation.inverse();
                s.target = Some(Isometry3::from_parts(
                    Translation3::from(cl.target_at_engage.translation.vector + dp),
                    dr * cl.target_at_engage.rotation,
                ));
            }
        } else {
            s.clutch = None;
        }
        Ok(InputVerdict::Accepted)
    }

    /// What to publish now.
    pub fn commands(&self, now: Instant) -> Commands {
        let Ok(mut s) = self.state.lock() else {
            return Commands {
                target: None,
                arm_enable: false,
                arm_hold: true,
                hand_targets_rad: None,
                hand_enable: false,
            };
        };
        let fresh = s.last.is_some_and(|(t, _)| now.duration_since(t) < self.timeout());
        if !fresh && s.clutch.take().is_some() {
            s.holding = true;
        }
        let trigger = s.last.map(|(_, c)| f64::from(c.trigger));
        let hand_targets_rad = trigger.map(|t| {
            let (open, closed) = (&self.config.hand_open_rad, &self.config.hand_closed_rad);
            std::array::from_fn(|i| open[i] + t * (closed[i] - open[i]))
        });
        Commands {
            target: s.target,
            arm_enable: fresh && s.clutch.is_some(),
            arm_hold: s.holding,
            hand_targets_rad,
            hand_enable: fresh,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(seq: u32, grip: bool, p: [f32; 3]) -> ControllerInput {
        ControllerInput { seq, grip, tracked: true, trigger: 0.25, position_m: p, orientation: [0.0, 0.0, 0.0, 1.0] }
    }

    #[test]
    fn clutch_moves_the_target_by_the_controller_displacement() {
        let c = Controller::new(ControllerConfig { enabled: true, ..ControllerConfig::default() });
        let t0 = Instant::now();
        let tcp = Isometry3::translation(0.5, 0.1, 0.3);
        assert_eq!(c.input(1, sample(1, false, [0.0, 0.0, 1.0]), Some(tcp), t0), Ok(InputVerdict::Accepted));
        let cmd = c.commands(t0);
        assert!(!cmd.arm_enable && cmd.target.is_none(), "no clutch, no target");
        assert!(cmd.hand_enable);
        let h = cmd.hand_targets_rad.expect("hand targets");
        assert!((h[1] - 0.25 * 1.2).abs() < 1e-9);
        c.input(1, sample(2, true, [0.0, 0.0, 1.0]), Some(tcp), t0).expect("engage");
        c.input(1, sample(3, true, [0.05, 0.0, 1.02]), Some(tcp), t0 + Duration::from_millis(10)).expect("move");
        let cmd = c.commands(t0 + Duration::from_millis(11));
        assert!(cmd.arm_enable);
        let p = cmd.target.expect("target").translation.vector;
        assert!((p - Vector3::new(0.55, 0.1, 0.32)).norm() < 1e-6, "{p}");
        assert_eq!(c.flags_for(1), crate::wire::CONTROL_OWNER | crate::wire::CONTROL_CLUTCH);
    }

    #[test]
    fn glitches_and_other_pages_are_refused_and_stale_input_holds() {
        let c = Controller::new(ControllerConfig::default());
        let t0 = Instant::now();
        let tcp = Some(Isometry3::translation(0.5, 0.0, 0.3));
        c.input(1, sample(1, true, [0.0, 0.0, 1.0]), tcp, t0).expect("engage");
        assert_eq!(c.input(2, sample(1, true, [0.0, 0.0, 1.0]), tcp, t0), Ok(InputVerdict::NotOwner));
        let jump = c.input(1, sample(2, true, [0.5, 0.0, 1.0]), tcp, t0 + Duration::from_millis(10));
        assert!(jump.is_err(), "a 0.5 m jump in 10 ms is a glitch");
        assert!(!c.commands(t0 + Duration::from_millis(11)).arm_enable, "the glitch released the clutch");
        assert!(
            c.input(1, sample(3, true, [9.0, 0.0, 1.0]), tcp, t0 + Duration::from_millis(20)).is_err(),
            "outside the box"
        );
        c.input(1, sample(4, true, [0.5, 0.0, 1.0]), tcp, t0 + Duration::from_millis(500))
            .expect("re-engage after a pause");
        assert!(c.commands(t0 + Duration::from_millis(501)).arm_enable);
        let later = c.commands(t0 + Duration::from_secs(2));
        assert!(!later.arm_enable && later.arm_hold && !later.hand_enable, "stale input holds");
        // The owner timed out: another page may take over.
        assert_eq!(
            c.input(2, sample(1, false, [0.0, 0.0, 1.0]), tcp, t0 + Duration::from_secs(3)),
            Ok(InputVerdict::Accepted)
        );
    }
}
