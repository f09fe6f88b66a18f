//! A scripted grasp through the twin's public API, the way a client would drive the robot:
//! servo targets for the arm at the controller's cycle, PD torques for the hand at the
//! Allegro loop's 333 Hz. Approach above the box, descend, close the fingers, lift 10 cm,
//! hold. Used by the acceptance tests, the benchmark and `teleop sim`'s demonstration.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::arm_controller::ARM_DOF;
use crate::chain::Chain;
use crate::error::SimError;
use crate::robot::HAND_DOF;
use crate::scene::ObjectConfig;
use crate::world::Twin;

/// The phases of the script, with their durations (s).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    Approach,
    Descend,
    Close,
    Lift,
    Hold,
    Done,
}

/// What the script does, per object configuration.
#[derive(Debug, Clone)]
pub struct GraspPlan {
    /// Orientation of the palm frame in the world.
    pub palm_rotation: UnitQuaternion<f64>,
    /// Palm frame origin relative to the box's top-face centre, world axes.
    pub palm_offset_m: Vector3<f64>,
    /// Extra height of the approach pose above the grasp pose.
    pub approach_height_m: f64,
    pub lift_m: f64,
    pub open_rad: [f64; HAND_DOF],
    pub closed_rad: [f64; HAND_DOF],
    pub kp_nm_rad: f64,
    pub kd_nm_s_rad: f64,
    pub max_torque_nm: f64,
    pub approach_s: f64,
    pub descend_s: f64,
    pub close_s: f64,
    pub lift_s: f64,
    pub hold_s: f64,
}

/// Allegro order: index 0–3, middle 4–7, ring 8–11, thumb 12–15.
fn posture(finger: [f64; 4], thumb: [f64; 4]) -> [f64; HAND_DOF] {
    let mut q = [0.0; HAND_DOF];
    for f in 0..3 {
        q[4 * f..4 * f + 4].copy_from_slice(&finger);
    }
    q[12..16].copy_from_slice(&thumb);
    q
}

impl GraspPlan {
    /// The plan for one configuration: a top grasp with the palm down and the fingers wrapping
    /// the far side of the box while the thumb presses on the near side.
    #[must_use]
    pub fn for_object(object: ObjectConfig) -> GraspPlan {
        // Palm: x (out of the palm's face) down, z (towards the fingers) along world +x (away
        // from the robot), y along world +y: the fingers wrap the box's far side, the thumb its
        // near side, across the box's radial width, and the wrist stays on the robot's side.
        let r = Matrix3::new(
            0.0, 0.0, 1.0, //
            0.0, 1.0, 0.0, //
            -1.0, 0.0, 0.0,
        );
        let palm_rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
        let height = match object {
            ObjectConfig::O1 | ObjectConfig::O3 => 0.07,
            // The thumb reaches deeper than the fingers: higher, so both hold the 5.5 cm side
            // at the same distance from its middle.
            ObjectConfig::O2 => 0.076,
        };
        GraspPlan {
            palm_rotation,
            palm_offset_m: Vector3::new(-0.02, 0.0, height),
            approach_height_m: 0.08,
            lift_m: 0.10,
            open_rad: posture([0.0, 0.0, 0.0, 0.0], [1.0, 0.2, 0.0, 0.0]),
            closed_rad: posture([0.0, 1.3, 1.3, 1.3], [1.3, 0.9, 1.0, 1.0]),
            kp_nm_rad: 1.5,
            kd_nm_s_rad: 0.04,
            max_torque_nm: 0.6,
            approach_s: 2.5,
            descend_s: 1.5,
            close_s: 1.5,
            lift_s: 2.0,
            hold_s: 5.0,
        }
    }
}

fn smooth(s: f64) -> f64 {
    let s = s.clamp(0.0, 1.0);
    s * s * (3.0 - 2.0 * s)
}

/// The script's state.
#[derive(Debug, Clone)]
pub struct GraspScript {
    pub plan: GraspPlan,
    home: [f64; ARM_DOF],
    approach: [f64; ARM_DOF],
    grasp: [f64; ARM_DOF],
    lift: [f64; ARM_DOF],
    t0_s: f64,
    hand_target: [f64; HAND_DOF],
}

impl GraspScript {
    /// Plans the grasp of the twin's current scene.
    pub fn new(twin: &Twin) -> Result<GraspScript, SimError> {
        Self::with_plan(twin, GraspPlan::for_object(twin.scene().object))
    }

    pub fn with_plan(twin: &Twin, plan: GraspPlan) -> Result<GraspScript, SimError> {
        let urdf = twin.urdf().ok_or(SimError::NoRobot)?;
        let chain = Chain::new(urdf, "palm")?;
        let base = twin.base_pose();
        let start = twin.box_start_pose();
        let top = start.translation.vector + Vector3::new(0.0, 0.0, twin.scene().object.world_half_extent_m().z);
        let palm_at = |lift: f64| {
            base.inverse()
                * Isometry3::from_parts(
                    Translation3::from(top + plan.palm_offset_m + Vector3::new(0.0, 0.0, lift)),
                    plan.palm_rotation,
                )
        };
        let home = twin.config().arm.home_rad;
        let solve = |target: &Isometry3<f64>, seed: &[f64]| -> Result<[f64; ARM_DOF], SimError> {
            let q = chain
                .inverse(target, seed)
                .ok_or_else(|| SimError::Command(format!("no arm solution for the palm at {target}")))?;
            let mut out = [0.0; ARM_DOF];
            out.copy_from_slice(&q[..ARM_DOF]);
            Ok(out)
        };
        // The arm configuration with the most clearance above the table: the wrist above the
        // hand, the forearm high (the UR5 reaches a pose in up to eight ways).
        let clearance_chains: Vec<Chain> = ["forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link"]
            .iter()
            .filter_map(|l| Chain::new(urdf, l).ok())
            .collect();
        let clearance = |q: &[f64; ARM_DOF]| {
            clearance_chains.iter().map(|c| (base * c.forward(q)).translation.z).fold(f64::INFINITY, f64::min)
        };
        let mut best: Option<([f64; ARM_DOF], f64)> = None;
        for shoulder in [-1.3, -1.9, -2.4] {
            for elbow in [1.0, 1.9, 2.5] {
                for wrist1 in [-1.571, -std::f64::consts::PI, 0.0] {
                    for wrist2 in [-1.571, 1.571] {
                        let seed = [home[0], shoulder, elbow, wrist1, wrist2, home[5]];
                        if let Ok(q) = solve(&palm_at(plan.approach_height_m), &seed) {
                            let c = clearance(&q);
                            if best.is_none_or(|(_, b)| c > b) {
                                best = Some((q, c));
                            }
                        }
                    }
                }
            }
        }
        let (approach, _) = best.ok_or_else(|| SimError::Command("no arm solution for the approach pose".into()))?;
        let grasp = solve(&palm_at(0.0), &approach)?;
        let lift = solve(&palm_at(plan.lift_m), &grasp)?;
        Ok(GraspScript { hand_target: plan.open_rad, plan, home, approach, grasp, lift, t0_s: twin.time_s() })
    }

    /// The phase at the twin's time, and the time spent in it.
    #[must_use]
    pub fn phase(&self, twin: &Twin) -> (Phase, f64) {
        let p = &self.plan;
        let mut t = twin.time_s() - self.t0_s;
        for (phase, d) in [
            (Phase::Approach, p.approach_s),
            (Phase::Descend, p.descend_s),
            (Phase::Close, p.close_s),
            (Phase::Lift, p.lift_s),
            (Phase::Hold, p.hold_s),
        ] {
            if t < d {
                return (phase, t);
            }
            t -= d;
        }
        (Phase::Done, t)
    }

    #[must_use]
    pub fn done(&self, twin: &Twin) -> bool {
        self.phase(twin).0 == Phase::Done
    }

    /// Starts over on a fresh scene (same object, next seed).
    pub fn restart(&mut self, twin: &mut Twin) -> Result<(), SimError> {
        let object = twin.scene().object;
        let seed = twin.config().seed.wrapping_add(1);
        twin.reset(object, seed)?;
        *self = Self::with_plan(twin, self.plan.clone())?;
        Ok(())
    }

    fn arm_target(&self, phase: Phase, t: f64) -> [f64; ARM_DOF] {
        let p = &self.plan;
        let lerp = |a: &[f64; ARM_DOF], b: &[f64; ARM_DOF], s: f64| {
            let mut q = [0.0; ARM_DOF];
            for i in 0..ARM_DOF {
                q[i] = a[i] + smooth(s) * (b[i] - a[i]);
            }
            q
        };
        match phase {
            Phase::Approach => lerp(&self.home, &self.approach, t / p.approach_s),
            Phase::Descend => lerp(&self.approach, &self.grasp, t / p.descend_s),
            Phase::Close => self.grasp,
            Phase::Lift => lerp(&self.grasp, &self.lift, t / p.lift_s),
            Phase::Hold | Phase::Done => self.lift,
        }
    }

    /// Sends this step's commands: the arm target once per controller cycle, hand torques
    /// every 3 ms.
    pub fn command(&mut self, twin: &mut Twin) -> Result<(), SimError> {
        let (phase, t) = self.phase(twin);
        let step = twin.step_index();
        let steps_per_cycle = (twin.config().physics_hz / twin.config().arm.cycle_hz).round().max(1.0);
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        if step.is_multiple_of(steps_per_cycle as u64) {
            twin.set_arm_target(self.arm_target(phase, t))?;
        }
        let hand_every = (0.003 * twin.config().physics_hz).round().max(1.0);
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        if step.is_multiple_of(hand_every as u64) {
            let p = &self.plan;
            let s = match phase {
                Phase::Approach | Phase::Descend => 0.0,
                Phase::Close => smooth(t / (0.6 * p.close_s)),
                _ => 1.0,
            };
            for i in 0..HAND_DOF {
                self.hand_target[i] = p.open_rad[i] + s * (p.closed_rad[i] - p.open_rad[i]);
            }
            let hand = twin.hand_state();
            let mut tau = [0.0; HAND_DOF];
            #[allow(clippy::needless_range_loop)] // parallel arrays indexed by joint
            for i in 0..HAND_DOF {
                tau[i] = (p.kp_nm_rad * (self.hand_target[i] - hand.q_rad[i]) - p.kd_nm_s_rad * hand.qd_rad_s[i])
                    .clamp(-p.max_torque_nm, p.max_torque_nm);
            }
            twin.set_hand_torques(tau)?;
        }
        Ok(())
    }

    /// The arm configurations of the plan: home, approach, grasp, lift.
    #[must_use]
    pub fn waypoints(&self) -> [[f64; ARM_DOF]; 4] {
        [self.home, self.approach, self.grasp, self.lift]
    }
}
