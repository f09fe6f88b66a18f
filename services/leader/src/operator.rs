//! The operator mapping service: at 500 Hz, the follower's target hand pose
//! (`ArmCommand`, control QoS) from the Virtuose's pose through the mapping (clutch,
//! scaling, calibrated frames, workspace box), and the finger commands (`HandCommand`) from
//! the glove angles through the operator's calibration.
//!
//! `enable` follows the dead-man (and the clutch: a clutching leader does not move the
//! follower). `hold` is raised — and `enable` dropped — whenever what the follower would
//! follow cannot be trusted: no fresh device state, a broken reading, the emergency stop, a
//! lost glove finger (hand), or a degraded link.

use std::time::{Duration, Instant};

use nalgebra::Isometry3;
use teleop_bus::{
    Bus, Service, Shutdown, SubscribeOptions, health::HealthReporter, keys, monitor::MonitorHandle,
    service::ServiceError,
};
use teleop_msgs::{
    convert,
    v1::{self, HealthState},
};
use tracing::{info, warn};

use crate::{
    calibration::GloveCalibration, config::OperatorConfig, link::LinkGuard, mapping::OperatorMapping,
    shared::LeaderShared,
};

pub const SERVICE: &str = "operator";

/// Why the follower is told to hold (first reason found).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HoldReason {
    NoDeviceState,
    InvalidDeviceState,
    EmergencyStop,
    DeviceNotOk,
    LinkDegraded,
    GloveFingerLost,
}

impl HoldReason {
    #[must_use]
    pub fn describe(self) -> &'static str {
        match self {
            Self::NoDeviceState => "no fresh device state",
            Self::InvalidDeviceState => "device state unusable (NaN or out of range)",
            Self::EmergencyStop => "emergency stop",
            Self::DeviceNotOk => "devices powered off or faulty",
            Self::LinkDegraded => "link to the follower degraded",
            Self::GloveFingerLost => "a glove finger does not answer",
        }
    }
}

/// One decision of the mapping, for both commands.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    pub arm: v1::ArmCommand,
    pub hand: v1::HandCommand,
    pub arm_hold: Option<HoldReason>,
    pub hand_hold: Option<HoldReason>,
}

/// The pure part of the service: a device state in, the two commands out.
#[derive(Debug)]
pub struct Mapper {
    cfg: OperatorConfig,
    calibration: GloveCalibration,
    last_target: Option<Isometry3<f64>>,
    last_angles: [f64; 9],
}

impl Mapper {
    #[must_use]
    pub fn new(cfg: OperatorConfig, calibration: GloveCalibration) -> Self {
        Self { cfg, calibration, last_target: None, last_angles: [0.0; 9] }
    }

    /// Canonical glove angles (rad) from raw ones, through the operator's calibration.
    #[must_use]
    pub fn glove_angles(&self, raw: &[f64; 9]) -> [f64; 9] {
        let grid = [0, 1, 2].map(|f| [raw[f * 3], raw[f * 3 + 1], raw[f * 3 + 2]]);
        let n = self.calibration.apply(&grid);
        let mut out = [0.0; 9];
        for f in 0..3 {
            for j in 0..3 {
                let (o, c) = (self.cfg.canonical_open_rad[f][j], self.cfg.canonical_fist_rad[f][j]);
                out[f * 3 + j] = o + n[f][j] * (c - o);
            }
        }
        out
    }

    /// Decides the commands for the device state `state` (None: none fresh).
    pub fn decide(
        &mut self,
        state: Option<&v1::HapticDeviceState>,
        link_degraded: bool,
        shared: &LeaderShared,
        finger_energy_in_j: [f64; 3],
    ) -> Decision {
        let pose = state.and_then(|s| s.pose.as_ref()).map(convert::to_isometry);
        let mut arm_hold = match (state, &pose) {
            (None, _) => Some(HoldReason::NoDeviceState),
            (Some(_), None | Some(Err(_))) => Some(HoldReason::InvalidDeviceState),
            (Some(s), Some(Ok(_))) if s.emergency_stop || s.status == v1::DeviceStatus::EmergencyStop as i32 => {
                Some(HoldReason::EmergencyStop)
            }
            (Some(s), Some(Ok(_))) if s.status != v1::DeviceStatus::Ok as i32 => Some(HoldReason::DeviceNotOk),
            _ => None,
        };
        if arm_hold.is_none() && link_degraded {
            arm_hold = Some(HoldReason::LinkDegraded);
        }
        let mut clutching = false;
        if let (Some(s), Some(Ok(leader))) = (state, &pose) {
            // The mapping follows the leader even while holding, so that the clutch offset
            // and the fixture stay consistent; the follower is told not to move.
            let bit = self.cfg.mapping.clutch_button;
            let clutch = bit < 32 && s.buttons & (1 << bit) != 0;
            let target = shared.with_mapping(|m: &mut OperatorMapping| m.update(leader, clutch));
            clutching = target.clutching;
            self.last_target = Some(target.pose);
        }
        let dead_man = state.is_some_and(|s| s.dead_man);
        let arm_enable = arm_hold.is_none() && dead_man && !clutching;
        let target = self.last_target.unwrap_or_else(|| {
            Isometry3::translation(self.cfg.mapping.home_m[0], self.cfg.mapping.home_m[1], self.cfg.mapping.home_m[2])
        });
        let arm = v1::ArmCommand {
            header: None,
            target_pose: Some(convert::pose(&target)),
            enable: arm_enable,
            hold: arm_hold.is_some(),
            frame: String::new(),
            // No arm force is fed back in this system (as in the paper): the arm channel's
            // leader port puts no energy in, and the follower must not damp the arm on it.
            energy_j: 0.0,
        };

        let mut hand_hold = arm_hold;
        if let Some(s) = state {
            let angles_ok = s.glove_angles_rad.len() == 9 && s.glove_angles_rad.iter().all(|a| a.is_finite());
            let fingers_ok = s.glove_fingers_ok.len() == 3 && s.glove_fingers_ok.iter().all(|ok| *ok);
            if hand_hold.is_none() && !(angles_ok && fingers_ok) {
                hand_hold = Some(HoldReason::GloveFingerLost);
            }
            if angles_ok && fingers_ok {
                self.last_angles.copy_from_slice(&s.glove_angles_rad);
            }
        }
        let hand = v1::HandCommand {
            header: None,
            glove_angles_rad: self.glove_angles(&self.last_angles).to_vec(),
            joint_targets_rad: Vec::new(),
            enable: hand_hold.is_none() && dead_man,
            hold: hand_hold.is_some(),
            energy_j: finger_energy_in_j.to_vec(),
        };
        Decision { arm, hand, arm_hold, hand_hold }
    }
}

pub struct OperatorService {
    cfg: OperatorConfig,
    shared: LeaderShared,
    monitor: Option<MonitorHandle>,
}

impl std::fmt::Debug for OperatorService {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "OperatorService({})", self.cfg.operator)
    }
}

impl OperatorService {
    #[must_use]
    pub fn new(cfg: OperatorConfig, shared: LeaderShared, monitor: Option<MonitorHandle>) -> Self {
        Self { cfg, shared, monitor }
    }

    async fn run_inner(self, bus: Bus, shutdown: Shutdown) -> Result<(), ServiceError> {
        let cfg = self.cfg;
        let calibration = match GloveCalibration::load(&cfg.calibration_dir, &cfg.operator)? {
            Some(c) => {
                info!(operator = %cfg.operator, "glove calibration loaded");
                Some(c)
            }
            None => {
                warn!(operator = %cfg.operator, dir = %cfg.calibration_dir.display(), "no glove calibration on file: raw angles are used");
                None
            }
        };
        let calibrated = calibration.is_some();
        let mut mapper =
            Mapper::new(cfg.clone(), calibration.unwrap_or_else(|| GloveCalibration::identity(&cfg.operator)));
        let _presence = bus.declare_presence(SERVICE).await?;
        let arm_pub = bus.publisher(&keys::ARM_COMMAND, SERVICE).await?;
        let hand_pub = bus.publisher(&keys::HAND_COMMAND, SERVICE).await?;
        let mut health = HealthReporter::new(&bus, SERVICE).await?;
        let states = bus.subscriber(&keys::HAPTIC_DEVICE_STATE, SubscribeOptions::latest()).await?;
        let mut guard = LinkGuard::new(self.monitor.clone(), cfg.link.clone());
        let period = Duration::from_secs_f64(1.0 / cfg.rate_hz.clamp(1.0, 2000.0));
        let mut tick = tokio::time::interval(period);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let mut health_tick = tokio::time::interval(Duration::from_secs(1));
        let state_timeout = Duration::from_secs_f64(cfg.state_timeout_ms.max(1.0) / 1e3);
        let mut last: Option<(Instant, v1::HapticDeviceState)> = None;
        let mut last_hold: Option<HoldReason> = None;
        let (mut sent, mut held) = (0u64, 0u64);
        info!(operator = %cfg.operator, "operator mapping running at {} Hz", cfg.rate_hz);
        loop {
            tokio::select! {
                () = shutdown.wait() => break,
                _ = health_tick.tick() => {
                    let mut issues = Vec::new();
                    if let Some(r) = last_hold {
                        issues.push(format!("follower told to hold: {}", r.describe()));
                    }
                    if !calibrated {
                        issues.push(format!("no glove calibration for operator '{}'", cfg.operator));
                    }
                    let state = if issues.is_empty() { HealthState::Ok } else { HealthState::Warn };
                    if let Err(e) = health.report(state, issues, &[("commands", sent), ("held_commands", held)]).await {
                        warn!("health not sent: {e}");
                    }
                }
                _ = tick.tick() => {
                    if let Some(s) = states.latest() {
                        last = Some((Instant::now(), s));
                    }
                    let fresh = last.as_ref().filter(|(at, _)| at.elapsed() <= state_timeout).map(|(_, s)| s);
                    let degraded = guard.degraded().is_some();
                    let (energy_in, _) = self.shared.finger_energy();
                    let mut d = mapper.decide(fresh, degraded, &self.shared, energy_in);
                    let hold = d.arm_hold.or(d.hand_hold);
                    if hold != last_hold {
                        match hold {
                            Some(r) => warn!("follower told to hold: {}", r.describe()),
                            None => info!("follower released: commands enabled by the dead-man"),
                        }
                        last_hold = hold;
                    }
                    if hold.is_some() {
                        held += 1;
                    }
                    if let Err(e) = arm_pub.put(&mut d.arm).await {
                        warn!("arm command not sent: {e}");
                    }
                    if let Err(e) = hand_pub.put(&mut d.hand).await {
                        warn!("hand command not sent: {e}");
                    }
                    sent += 1;
                }
            }
        }
        Ok(())
    }
}

impl Service for OperatorService {
    fn name(&self) -> &'static str {
        SERVICE
    }

    async fn run(self, bus: Bus, shutdown: Shutdown) -> Result<(), ServiceError> {
        self.run_inner(bus, shutdown).await
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mapping::MappingConfig;

    fn state(ok: bool) -> v1::HapticDeviceState {
        v1::HapticDeviceState {
            header: None,
            pose: Some(convert::pose(&Isometry3::translation(0.01, 0.0, 0.0))),
            physical_pose: None,
            velocity: None,
            dead_man: true,
            emergency_stop: false,
            buttons: 0,
            powered: true,
            glove_angles_rad: vec![0.1; 9],
            status: if ok { v1::DeviceStatus::Ok as i32 } else { v1::DeviceStatus::Fault as i32 },
            detail: String::new(),
            glove_fingers_ok: vec![true; 3],
            rendered_finger_forces_n: vec![0.0; 3],
            rendered_wrench: None,
        }
    }

    fn mapper() -> (Mapper, LeaderShared) {
        let cfg = OperatorConfig::default();
        let shared = LeaderShared::new(OperatorMapping::new(MappingConfig::default()).expect("valid"));
        (Mapper::new(cfg, GloveCalibration::identity("t")), shared)
    }

    #[test]
    fn enable_follows_the_dead_man_and_holds_on_bad_input() {
        let (mut m, shared) = mapper();
        let d = m.decide(Some(&state(true)), false, &shared, [0.1, 0.2, 0.3]);
        assert!(d.arm.enable && !d.arm.hold && d.hand.enable);
        assert_eq!(d.hand.energy_j, vec![0.1, 0.2, 0.3]);
        let mut s = state(true);
        s.dead_man = false;
        let d = m.decide(Some(&s), false, &shared, [0.0; 3]);
        assert!(!d.arm.enable && !d.arm.hold);

        let d = m.decide(None, false, &shared, [0.0; 3]);
        assert!(!d.arm.enable && d.arm.hold && d.arm_hold == Some(HoldReason::NoDeviceState));
        let mut s = state(true);
        s.pose = Some(v1::Pose {
            position_m: Some(v1::Vector3 { x: f64::NAN, y: 0.0, z: 0.0 }),
            orientation: Some(v1::Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }),
        });
        let d = m.decide(Some(&s), false, &shared, [0.0; 3]);
        assert_eq!(d.arm_hold, Some(HoldReason::InvalidDeviceState));
        let mut s = state(true);
        s.emergency_stop = true;
        assert_eq!(m.decide(Some(&s), false, &shared, [0.0; 3]).arm_hold, Some(HoldReason::EmergencyStop));
        assert_eq!(m.decide(Some(&state(false)), false, &shared, [0.0; 3]).arm_hold, Some(HoldReason::DeviceNotOk));
        assert_eq!(m.decide(Some(&state(true)), true, &shared, [0.0; 3]).arm_hold, Some(HoldReason::LinkDegraded));
        let mut s = state(true);
        s.glove_fingers_ok[2] = false;
        let d = m.decide(Some(&s), false, &shared, [0.0; 3]);
        assert!(d.arm.enable && d.hand.hold && !d.hand.enable);
        assert_eq!(d.hand_hold, Some(HoldReason::GloveFingerLost));
    }

    #[test]
    fn clutch_disables_the_arm() {
        let (mut m, shared) = mapper();
        let mut s = state(true);
        s.buttons = 1;
        let d = m.decide(Some(&s), false, &shared, [0.0; 3]);
        assert!(!d.arm.enable && !d.arm.hold);
    }
}
