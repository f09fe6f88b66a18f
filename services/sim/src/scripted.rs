//! A scripted grasp through the twin's public API, the way a client would drive the robot:
//! servo targets for the arm at the controller's cycle, PD torques for the hand at the
//! Allegro loop's 333 Hz. Approach above the box, descend, close the fingers, lift 10 cm,
//! hold. Used by the acceptance tests, the benchmark and `teleop sim`'s demonstration.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::arm_controller::ARM_DOF;
use crate::chain::Chain;
use crate::error::SimError;
use crate::robot::HAND_DOF;
use crate::scene::{BOX_SIZE_M, ObjectConfig, Scene, SceneLayout};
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

/// What a planner knows of the box: where its centre is, how it is turned about the vertical
/// and how large it is. The grasp frame of the box is upright (z up) and yawed by `yaw_rad`
/// about world z; its x axis is the horizontal direction the hand closes across (the shorter
/// side of the footprint), its y axis the longer side.
///
/// A sighted planner takes it from the ground truth ([`BoxEstimate::from_pose`]); a planner
/// that only has an estimate (a pose fitted to touches, a reconstructed mesh) fills it in from
/// that, and [`GraspPlan::for_box`] plans the same grasp on it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxEstimate {
    /// Centre of the box in the world, m.
    pub centre_m: Vector3<f64>,
    /// Yaw of the grasp frame about world z, rad, in (−π/2, π/2] (a half turn is the same box).
    pub yaw_rad: f64,
    /// Half extents along the grasp frame's x (the width closed across), y and z (height), m.
    pub half_extent_m: Vector3<f64>,
}

impl BoxEstimate {
    /// The estimate of a box of full size `size_m` (along its own axes) at `pose` (world): the
    /// most vertical of its axes is the height, the shorter of the other two the width.
    #[must_use]
    pub fn from_pose(pose: &Isometry3<f64>, size_m: &Vector3<f64>) -> BoxEstimate {
        let r = pose.rotation.to_rotation_matrix();
        let axes: [Vector3<f64>; 3] =
            [r.matrix().column(0).into(), r.matrix().column(1).into(), r.matrix().column(2).into()];
        let up = (0..3).max_by(|&a, &b| axes[a].z.abs().total_cmp(&axes[b].z.abs())).unwrap_or(2);
        let (mut across, mut along) = match up {
            0 => (1, 2),
            1 => (0, 2),
            _ => (0, 1),
        };
        if size_m[along] < size_m[across] {
            std::mem::swap(&mut across, &mut along);
        }
        let dir = axes[across];
        BoxEstimate {
            centre_m: pose.translation.vector,
            yaw_rad: wrap_half_turn(dir.y.atan2(dir.x)),
            half_extent_m: 0.5 * Vector3::new(size_m[across], size_m[along], size_m[up]),
        }
    }

    /// The grasp frame: at the box's centre, yawed, z up.
    #[must_use]
    pub fn frame(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::from(self.centre_m),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), self.yaw_rad),
        )
    }
}

/// `a` wrapped into (−π/2, π/2].
fn wrap_half_turn(a: f64) -> f64 {
    use std::f64::consts::PI;
    let mut a = a.rem_euclid(PI);
    if a > 0.5 * PI {
        a -= PI;
    }
    a
}

/// What the script does: where the palm goes relative to the box, the hand's postures and
/// gains, and the phases' durations.
#[derive(Debug, Clone)]
pub struct GraspPlan {
    /// The box the plan grasps.
    pub target: BoxEstimate,
    /// Orientation of the palm frame in the box's grasp frame.
    pub palm_rotation: UnitQuaternion<f64>,
    /// Palm frame origin relative to the box's top-face centre, in the grasp frame.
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
    /// The plan for a box known by `target`: a top grasp with the palm down and the fingers
    /// wrapping the far side of the box while the thumb presses on the near side, across the
    /// grasp frame's x. Everything about the box comes from `target` (pose and extents), so
    /// the same call plans on the ground truth or on an estimate.
    #[must_use]
    pub fn for_box(target: BoxEstimate) -> GraspPlan {
        // Palm: x (out of the palm's face) down, z (towards the fingers) along the grasp
        // frame's +x (away from the robot), y along +y: the fingers wrap the box's far side,
        // the thumb its near side, and the wrist stays on the robot's side.
        let r = Matrix3::new(
            0.0, 0.0, 1.0, //
            0.0, 1.0, 0.0, //
            -1.0, 0.0, 0.0,
        );
        let palm_rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
        let half = target.half_extent_m;
        let wide = half.x > 0.035;
        let height = if wide { 0.076 } else { 0.07 };
        // Closing across a wide box (O2's 8.25 cm, only 5.5 cm tall behind 2 cm edge walls),
        // the thumb's default sweep comes in low and rising, under the box's near edge, and
        // the three fingers at full flexion outpush it: the box slid into the near wall and
        // tilted up on it. There the thumb gets its own pre-shape, found by position IK on
        // its chain (services/sim/examples/hand_reach.rs): open with its tip 2.4 cm off the
        // near face, 1 cm above the box's centre (clear of the wall), closing along a nearly
        // straight horizontal line across the face opposite the middle finger to 2 cm inside
        // it; and the fingers close to 0.9 rad per joint instead of 1.3, so that their push
        // about matches what the thumb's joints hold at the torque clamp.
        let (thumb_open, thumb_closed, finger_closed) = if wide {
            ([1.120, 1.163, 0.517, 1.302], [1.396, 0.481, 0.991, 0.086], [0.0, 0.9, 0.9, 0.9])
        } else {
            ([1.0, 0.2, 0.0, 0.0], [1.3, 0.9, 1.0, 1.0], [0.0, 1.3, 1.3, 1.3])
        };
        GraspPlan {
            target,
            palm_rotation,
            palm_offset_m: Vector3::new(-0.02, 0.0, height),
            approach_height_m: 0.08,
            lift_m: 0.10,
            open_rad: posture([0.0, 0.0, 0.0, 0.0], thumb_open),
            closed_rad: posture(finger_closed, thumb_closed),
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

    /// The plan for configuration `object`'s box at its nominal start pose in the default
    /// scene layout (no start jitter).
    #[must_use]
    pub fn for_object(object: ObjectConfig) -> GraspPlan {
        let scene = Scene::build(object, &SceneLayout::default());
        Self::for_box(BoxEstimate::from_pose(&scene.box_start, &Vector3::from(BOX_SIZE_M)))
    }

    /// The plan for the twin's box where it started this trial (the ground truth: a sighted
    /// planner).
    #[must_use]
    pub fn for_twin(twin: &Twin) -> GraspPlan {
        Self::for_box(BoxEstimate::from_pose(&twin.box_start_pose(), &Vector3::from(BOX_SIZE_M)))
    }

    /// World pose of the palm at the grasp, raised by `lift_m`.
    #[must_use]
    pub fn palm_pose(&self, lift_m: f64) -> Isometry3<f64> {
        let frame = self.target.frame();
        let top = Vector3::new(0.0, 0.0, self.target.half_extent_m.z);
        frame
            * Isometry3::from_parts(
                Translation3::from(top + self.palm_offset_m + Vector3::new(0.0, 0.0, lift_m)),
                self.palm_rotation,
            )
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
        Self::with_plan(twin, GraspPlan::for_twin(twin))
    }

    /// Plans `plan` (its target may be an estimate) for the twin's arm.
    pub fn with_plan(twin: &Twin, plan: GraspPlan) -> Result<GraspScript, SimError> {
        let urdf = twin.urdf().ok_or(SimError::NoRobot)?;
        let chain = Chain::new(urdf, "palm")?;
        let base = twin.base_pose();
        let palm_at = |lift: f64| base.inverse() * plan.palm_pose(lift);
        let home = twin.config().arm.home_rad;
        let solve = |target: &Isometry3<f64>, seed: &[f64]| -> Result<[f64; ARM_DOF], SimError> {
            let q = chain
                .inverse(target, seed)
                .ok_or_else(|| SimError::Command(format!("no arm solution for the palm at {target}")))?;
            // The solver works on angles modulo a turn: take each joint's turn nearest its seed,
            // so that the joint-space moves between waypoints do not sweep a wrist through a full
            // turn (or past the UR5's ±2π limits, where the controller would stop it and tilt the
            // hand: what seeds 2 and 3 of O2 did before).
            let mut out = [0.0; ARM_DOF];
            for (i, o) in out.iter_mut().enumerate() {
                let s = seed.get(i).copied().unwrap_or(0.0);
                *o = s + (q[i] - s + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
            }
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
        // Same plan on the new scene's box.
        let mut plan = self.plan.clone();
        plan.target = GraspPlan::for_twin(twin).target;
        *self = Self::with_plan(twin, plan)?;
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_estimate_of_a_true_pose_finds_the_width_the_height_and_the_yaw() {
        for object in ObjectConfig::ALL {
            for yaw_deg in [-80.0_f64, -20.0, 0.0, 20.0, 45.0, 100.0] {
                let yaw = yaw_deg.to_radians();
                let pose = Isometry3::from_parts(
                    Translation3::new(0.4, -0.1, 0.05),
                    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw) * object.box_rotation(),
                );
                let e = BoxEstimate::from_pose(&pose, &Vector3::from(BOX_SIZE_M));
                let want = object.world_half_extent_m();
                let (across, along) = (want.x.min(want.y), want.x.max(want.y));
                assert!((e.half_extent_m - Vector3::new(across, along, want.z)).norm() < 1e-12, "{object}");
                let diff = wrap_half_turn(e.yaw_rad - yaw);
                assert!(diff.abs() < 1e-9, "{object} {yaw_deg}°: yaw {}", e.yaw_rad.to_degrees());
                assert!(e.yaw_rad > -0.5 * std::f64::consts::PI && e.yaw_rad <= 0.5 * std::f64::consts::PI);
                assert!((e.centre_m - pose.translation.vector).norm() < 1e-12);
            }
        }
    }

    #[test]
    fn the_waypoints_stay_within_the_joint_limits_and_no_joint_turns_a_half_turn_between_them() {
        // The arm solver answers modulo a turn; a wrist taken a turn away (seed 13 of O1, seeds
        // 2 and 3 of O2 before) swept through a full turn on the way and stopped at the UR5's
        // ±2π limit with the hand tilted, so the fingers landed on the box.
        for object in ObjectConfig::ALL {
            for seed in 0..24 {
                let twin = Twin::new(crate::TwinConfig { object, seed, ..crate::TwinConfig::default() }).expect("twin");
                let w = GraspScript::new(&twin).expect("plan").waypoints();
                for q in &w {
                    assert!(q.iter().all(|a| a.abs() <= std::f64::consts::TAU), "{object} seed {seed}: {q:?}");
                }
                for pair in w.windows(2) {
                    for (a, b) in pair[0].iter().zip(&pair[1]) {
                        assert!((a - b).abs() < std::f64::consts::PI, "{object} seed {seed}: {pair:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn the_palm_turns_with_the_box() {
        let mut a = GraspPlan::for_object(ObjectConfig::O1);
        let p0 = a.palm_pose(0.0);
        a.target.yaw_rad = 0.3;
        let p1 = a.palm_pose(0.0);
        let turn = p0.rotation.inverse() * p1.rotation;
        // Same height, rotated about the vertical through the box's centre.
        assert!((p1.translation.z - p0.translation.z).abs() < 1e-12);
        assert!((turn.angle() - 0.3).abs() < 1e-9);
        let r0 = (p0.translation.vector - a.target.centre_m).xy().norm();
        let r1 = (p1.translation.vector - a.target.centre_m).xy().norm();
        assert!((r0 - r1).abs() < 1e-12);
    }
}
