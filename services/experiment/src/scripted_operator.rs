//! A sighted reference operator for the twin: it plans from the box's true start pose (the
//! ground truth), so it is NOT the paper's blind operator. It exists to exercise the protocol,
//! the scorer and the physics of a whole pick and place (touch, hold through phase 2, lift,
//! carry 22 cm, lower, release, retreat) and to give the blind autopilot a reference: its
//! scores show what the twin's hand and arm can do when perception is perfect.
//!
//! The grasp is the twin's scripted top grasp (`teleop_sim::scripted`); carry and place are
//! the same palm pose moved to the target and lowered to the table.

use nalgebra::{Isometry3, Translation3, Vector3};
use teleop_msgs::v1;
use teleop_sim::chain::Chain;
use teleop_sim::scripted::{GraspPlan, GraspScript};
use teleop_sim::{ARM_DOF, HAND_DOF, Twin};

use crate::error::ExperimentError;
use crate::twin_trial::TwinOperator;

/// Durations of the motions (s).
#[derive(Debug, Clone)]
pub struct ScriptTiming {
    pub approach_s: f64,
    pub descend_s: f64,
    pub close_s: f64,
    pub lift_s: f64,
    pub carry_s: f64,
    pub lower_s: f64,
    pub open_s: f64,
    pub retreat_s: f64,
}

impl Default for ScriptTiming {
    fn default() -> Self {
        Self {
            approach_s: 2.5,
            descend_s: 1.5,
            close_s: 1.5,
            lift_s: 2.0,
            carry_s: 3.0,
            lower_s: 2.0,
            open_s: 1.0,
            retreat_s: 1.5,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Step {
    Touch,
    Hold,
    Place,
}

/// The sighted scripted pick and place.
#[derive(Debug)]
pub struct ScriptedOperator {
    timing: ScriptTiming,
    /// How far above the table the box is let go (m).
    pub release_height_m: f64,
    plan: Option<Plan>,
}

#[derive(Debug)]
struct Plan {
    grasp: GraspPlan,
    // home, approach, grasp, lift, carry, place, retreat
    q: [[f64; ARM_DOF]; 7],
    step: Step,
    step_start_s: f64,
    hand_target: [f64; HAND_DOF],
}

impl Default for ScriptedOperator {
    fn default() -> Self {
        Self::new(ScriptTiming::default())
    }
}

impl ScriptedOperator {
    #[must_use]
    pub fn new(timing: ScriptTiming) -> Self {
        Self { timing, release_height_m: 0.003, plan: None }
    }
}

fn smooth(s: f64) -> f64 {
    let s = s.clamp(0.0, 1.0);
    s * s * (3.0 - 2.0 * s)
}

fn lerp(a: &[f64; ARM_DOF], b: &[f64; ARM_DOF], s: f64) -> [f64; ARM_DOF] {
    let mut q = [0.0; ARM_DOF];
    let s = smooth(s);
    for i in 0..ARM_DOF {
        q[i] = a[i] + s * (b[i] - a[i]);
    }
    q
}

/// A piecewise trajectory: (duration, from, to, hand closure 0..1 at its end).
fn segment(t: f64, segments: &[(f64, usize, usize, f64, f64)]) -> Option<(usize, usize, f64, f64)> {
    let mut t = t;
    for &(d, a, b, h0, h1) in segments {
        if t < d {
            let s = t / d;
            return Some((a, b, s, h0 + smooth(s) * (h1 - h0)));
        }
        t -= d;
    }
    None
}

impl TwinOperator for ScriptedOperator {
    fn name(&self) -> &'static str {
        "scripted-sighted"
    }

    fn begin(&mut self, twin: &Twin, _state: &v1::TrialState) -> Result<(), ExperimentError> {
        let script = GraspScript::new(twin)?;
        let [home, approach, grasp, lift] = script.waypoints();
        let urdf = twin.urdf().ok_or(teleop_sim::SimError::NoRobot)?;
        let chain = Chain::new(urdf, "palm")?;
        let scene = twin.scene();
        let start = twin.box_start_pose();
        let shift = scene.target_pose.translation.vector.xy() - start.translation.vector.xy();
        // The box sits on the base plate at the start and on the table at the target.
        let drop = start.translation.z - scene.object.world_half_extent_m().z;
        let moved = |q: &[f64; ARM_DOF], dz: f64| -> Isometry3<f64> {
            let p = chain.forward(q);
            let base = twin.base_pose();
            let world = base * p;
            let w = Isometry3::from_parts(
                Translation3::from(world.translation.vector + Vector3::new(shift.x, shift.y, dz)),
                world.rotation,
            );
            base.inverse() * w
        };
        let solve = |target: &Isometry3<f64>, seed: &[f64; ARM_DOF]| {
            chain
                .inverse(target, seed)
                .map(|v| {
                    let mut q = [0.0; ARM_DOF];
                    q.copy_from_slice(&v[..ARM_DOF]);
                    q
                })
                .ok_or(ExperimentError::Invalid {
                    what: "placement",
                    reason: format!("no arm solution for the palm at {target}"),
                })
        };
        let carry = solve(&moved(&lift, 0.0), &lift)?;
        let place = solve(&moved(&grasp, self.release_height_m - drop), &carry)?;
        let retreat = solve(&moved(&lift, self.release_height_m - drop), &place)?;
        let grasp_plan = script.plan.clone();
        self.plan = Some(Plan {
            hand_target: grasp_plan.open_rad,
            grasp: grasp_plan,
            q: [home, approach, grasp, lift, carry, place, retreat],
            step: Step::Touch,
            step_start_s: twin.time_s(),
        });
        Ok(())
    }

    fn command(
        &mut self,
        twin: &mut Twin,
        state: &v1::TrialState,
    ) -> Result<Option<v1::PoseEstimate>, ExperimentError> {
        let Some(plan) = self.plan.as_mut() else {
            return Ok(None);
        };
        let phase = v1::TrialPhase::try_from(state.phase).unwrap_or(v1::TrialPhase::Unspecified);
        let want = match phase {
            v1::TrialPhase::PickPlace => Step::Place,
            v1::TrialPhase::Refine if plan.step == Step::Touch => Step::Hold,
            _ => plan.step,
        };
        if want != plan.step {
            plan.step = want;
            plan.step_start_s = twin.time_s();
        }
        let t = twin.time_s() - plan.step_start_s;
        let tm = &self.timing;
        let (a, b, s, closure) = match plan.step {
            // Approach, descend and close until the protocol sees the touch.
            Step::Touch => segment(
                t,
                &[(tm.approach_s, 0, 1, 0.0, 0.0), (tm.descend_s, 1, 2, 0.0, 0.0), (tm.close_s, 2, 2, 0.0, 1.0)],
            )
            .unwrap_or((2, 2, 1.0, 1.0)),
            // Phase 2: finish closing and hold still while the countdown runs.
            Step::Hold => (2, 2, 1.0, 1.0),
            Step::Place => segment(
                t,
                &[
                    (tm.lift_s, 2, 3, 1.0, 1.0),
                    (tm.carry_s, 3, 4, 1.0, 1.0),
                    (tm.lower_s, 4, 5, 1.0, 1.0),
                    (tm.open_s, 5, 5, 1.0, 0.0),
                    (tm.retreat_s, 5, 6, 0.0, 0.0),
                ],
            )
            .unwrap_or((6, 6, 1.0, 0.0)),
        };
        let step = twin.step_index();
        let cfg = twin.config();
        let per_cycle = (cfg.physics_hz / cfg.arm.cycle_hz).round().max(1.0) as u64;
        let hand_every = (0.003 * cfg.physics_hz).round().max(1.0) as u64;
        if step.is_multiple_of(per_cycle) {
            twin.set_arm_target(lerp(&plan.q[a], &plan.q[b], s))?;
        }
        if step.is_multiple_of(hand_every) {
            let g = &plan.grasp;
            for i in 0..HAND_DOF {
                plan.hand_target[i] = g.open_rad[i] + closure * (g.closed_rad[i] - g.open_rad[i]);
            }
            let hand = twin.hand_state();
            let mut tau = [0.0; HAND_DOF];
            for (i, tau) in tau.iter_mut().enumerate() {
                *tau = (g.kp_nm_rad * (plan.hand_target[i] - hand.q_rad[i]) - g.kd_nm_s_rad * hand.qd_rad_s[i])
                    .clamp(-g.max_torque_nm, g.max_torque_nm);
            }
            twin.set_hand_torques(tau)?;
        }
        Ok(None)
    }
}
