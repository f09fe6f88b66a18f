//! Inverse kinematics of the arm, in the style of RelaxedIK.
//!
//! Given the target pose of a frame carried by the arm (by default `hand_tcp`), [`ArmIk`]
//! finds the six arm joint values that minimise one weighted objective:
//!
//! - position and orientation error of the frame (the dominant terms),
//! - joint velocity, acceleration and jerk against the last three accepted solutions (so a
//!   stream of targets yields a smooth joint trajectory; near singularities these terms
//!   damp the motion like damped least squares),
//! - relaxed log-barriers keeping each joint inside its limits, every checked capsule pair
//!   whose relative pose depends on the arm (hand vs arm links and base, forearm vs base,
//!   …) apart by a margin, and every capsule moved by the arm above the table plane.
//!
//! The solver is Levenberg–Marquardt on that objective with analytic derivatives: the
//! pose terms are least-squares residuals (their Gauss–Newton Hessian), the smoothness terms
//! are quadratic, and each barrier contributes `b'(d)·∇d` to the gradient and
//! `b''(d)·∇d ∇dᵀ` to the Hessian. The barrier is `w·(d/δ − 1 − ln(d/δ))` inside the
//! activation distance δ (zero and flat outside; continued as a quadratic very close to
//! zero so that an infeasible start still has finite values to descend).
//!
//! Warm-started from the previous solution, and reusing the kinematic evaluation of that
//! solution for the first step, a solve on a teleoperation stream costs one or two
//! evaluations. The result is checked before it is returned: accuracy within the tolerances,
//! clearances kept, and no joint moved by more than the step bound; otherwise the solve
//! fails with a typed [`IkError`] and the history stays at the last good solution, so the
//! caller holds rather than jumps.
//!
//! [`ArmIk::solve_cold`] is the same solver without history, from a seed, with random
//! restarts: for the first solve, or to check reachability.

mod solver;

use std::sync::Arc;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};

use crate::collision::{CollisionModel, TablePlane};
use crate::model::{LinkId, Model};
use crate::names;

pub use solver::ARM_DOF;
use solver::Solver;

/// Weights of the objective's terms (see the module doc). Units make each weighted term
/// dimensionless: `position` in 1/m, `orientation` in 1/rad, the smoothness weights in 1/rad.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkWeights {
    pub position: f64,
    pub orientation: f64,
    pub velocity: f64,
    pub acceleration: f64,
    pub jerk: f64,
    pub joint_limits: f64,
    pub self_collision: f64,
    pub table: f64,
}

impl Default for IkWeights {
    fn default() -> Self {
        // 1 mm of position error weighs as 0.01 rad of orientation error (the acceptance
        // tolerances); the smoothness terms are small against the pose terms so that they only
        // matter where the pose terms are flat (near singularities, unreachable targets).
        Self {
            position: 1000.0,
            orientation: 100.0,
            velocity: 5.0,
            acceleration: 2.0,
            jerk: 1.0,
            // Barriers are light: near an obstacle they bias the pose by w/(w_p²·d), about
            // 0.05 mm at 2 mm from the margin, while still growing without bound towards it.
            joint_limits: 0.1,
            self_collision: 0.1,
            table: 0.1,
        }
    }
}

/// A clearance kept by a barrier: `margin_m` is the distance that must always remain, the
/// barrier starts acting `activation_m` before it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Clearance {
    pub margin_m: f64,
    pub activation_m: f64,
}

/// The table plane and the clearance kept above it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TableConfig {
    pub plane: TablePlane,
    pub clearance: Clearance,
}

#[derive(Debug, Clone, PartialEq)]
pub struct IkConfig {
    /// The six joints solved for, from the base outwards.
    pub joints: [String; ARM_DOF],
    /// The frame whose pose is the target.
    pub target_frame: String,
    pub weights: IkWeights,
    /// A solution farther than this from the target position fails (m).
    pub position_tolerance_m: f64,
    /// A solution farther than this from the target orientation fails (rad).
    pub orientation_tolerance_rad: f64,
    /// A warm solve moving any joint by more than this fails (rad).
    pub max_joint_step_rad: f64,
    /// Self-collision clearance; `None` switches the terms off.
    pub self_collision: Option<Clearance>,
    /// Table clearance; `None` switches the terms off.
    pub table: Option<TableConfig>,
    /// Distance from a joint limit at which its barrier starts acting (rad).
    pub joint_limit_activation_rad: f64,
    /// Iterations of one warm solve.
    pub warm_iterations: usize,
    /// Iterations of one cold attempt, and attempts (the seed, then random restarts).
    pub cold_iterations: usize,
    pub cold_attempts: usize,
    /// Seed of the cold restarts.
    pub seed: u64,
}

impl Default for IkConfig {
    fn default() -> Self {
        Self {
            joints: names::ARM_JOINTS.map(String::from),
            target_frame: names::HAND_TCP.to_string(),
            weights: IkWeights::default(),
            position_tolerance_m: 1e-3,
            orientation_tolerance_rad: 0.01,
            max_joint_step_rad: 0.05,
            self_collision: Some(Clearance { margin_m: 0.005, activation_m: 0.03 }),
            // The fingers work close to the table: a shorter reach for its barrier.
            table: Some(TableConfig {
                plane: TablePlane::horizontal(0.0),
                clearance: Clearance { margin_m: 0.005, activation_m: 0.02 },
            }),
            joint_limit_activation_rad: 0.1,
            warm_iterations: 10,
            cold_iterations: 100,
            cold_attempts: 40,
            seed: 0x001c_01d5_7a27,
        }
    }
}

/// What a solution would run into.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Obstacle {
    /// Two capsules of these links.
    SelfCollision { a: LinkId, b: LinkId },
    /// A capsule of this link against the table.
    Table { link: LinkId },
}

/// Why no joint values were returned.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum IkError {
    #[error("IK setup: {0}")]
    Setup(String),
    #[error("target {what} is not finite")]
    NonFiniteTarget { what: &'static str },
    #[error("target orientation is not a unit quaternion (norm {norm})")]
    InvalidQuaternion { norm: f64 },
    #[error("joint values: {0}")]
    InvalidJoints(#[from] crate::error::KinematicsError),
    #[error("no warm solve before reset(): the solver has no previous solution")]
    NotInitialized,
    #[error("target unreachable: best solution is {position_error_m:.4} m and {orientation_error_rad:.4} rad away")]
    Unreachable { position_error_m: f64, orientation_error_rad: f64 },
    #[error(
        "target would collide ({obstacle:?}, clearance {clearance_m:.4} m): best solution is {position_error_m:.4} m and {orientation_error_rad:.4} rad away"
    )]
    WouldCollide { obstacle: Obstacle, clearance_m: f64, position_error_m: f64, orientation_error_rad: f64 },
    #[error("solution would move joint {joint} by {step_rad:.4} rad (bound {limit_rad} rad)")]
    WouldJump { joint: usize, step_rad: f64, limit_rad: f64 },
}

/// An accepted solution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkSolution {
    /// Values of the six IK joints, in [`IkConfig::joints`] order (rad).
    pub q: [f64; ARM_DOF],
    pub position_error_m: f64,
    pub orientation_error_rad: f64,
    /// Smallest distance between checked capsules whose relative pose depends on the arm
    /// (m; infinite when none is within the barrier's reach).
    pub self_clearance_m: f64,
    /// Smallest height of an arm-moved capsule above the table (m; infinite when off).
    pub table_clearance_m: f64,
    /// Largest joint change from the previous solution (rad; 0 for a cold solve).
    pub max_step_rad: f64,
    /// Kinematic evaluations (forward kinematics + collision) spent.
    pub evaluations: u32,
    pub iterations: u32,
}

/// A validated target pose from raw numbers (e.g. straight from the wire): finite position,
/// finite quaternion (x, y, z, w) of usable norm, normalised.
pub fn target_from_raw(position_m: [f64; 3], quaternion_xyzw: [f64; 4]) -> Result<Isometry3<f64>, IkError> {
    if position_m.iter().any(|v| !v.is_finite()) {
        return Err(IkError::NonFiniteTarget { what: "position" });
    }
    if quaternion_xyzw.iter().any(|v| !v.is_finite()) {
        return Err(IkError::NonFiniteTarget { what: "orientation" });
    }
    let [x, y, z, w] = quaternion_xyzw;
    let q = Quaternion::new(w, x, y, z);
    let norm = q.norm();
    if norm < 1e-6 {
        return Err(IkError::InvalidQuaternion { norm });
    }
    Ok(Isometry3::from_parts(Translation3::from(Vector3::from(position_m)), UnitQuaternion::from_quaternion(q)))
}

/// Checks a target given as an isometry (whose quaternion may have been built unchecked).
pub(crate) fn check_target(target: &Isometry3<f64>) -> Result<(), IkError> {
    if target.translation.vector.iter().any(|v| !v.is_finite()) {
        return Err(IkError::NonFiniteTarget { what: "position" });
    }
    let q = target.rotation.quaternion();
    if q.coords.iter().any(|v| !v.is_finite()) {
        return Err(IkError::NonFiniteTarget { what: "orientation" });
    }
    let norm = q.norm();
    if (norm - 1.0).abs() > 1e-6 {
        return Err(IkError::InvalidQuaternion { norm });
    }
    Ok(())
}

/// The arm IK solver: owns its model, collision model, configuration and history. One per
/// control loop; not shared between threads while solving.
#[derive(Debug, Clone)]
pub struct ArmIk {
    solver: Solver,
}

impl ArmIk {
    /// Builds the solver for `config`. Fails if a joint or the frame is unknown, or if the
    /// six joints are not all on the path from the root to the target frame.
    pub fn new(model: Arc<Model>, collision: Arc<CollisionModel>, config: IkConfig) -> Result<Self, IkError> {
        Ok(Self { solver: Solver::new(model, collision, config)? })
    }

    #[must_use]
    pub fn config(&self) -> &IkConfig {
        self.solver.config()
    }

    #[must_use]
    pub fn model(&self) -> &Arc<Model> {
        self.solver.model()
    }

    /// Positions of the six IK joints in the model's joint vector.
    #[must_use]
    pub fn dof_indices(&self) -> [usize; ARM_DOF] {
        self.solver.dof_indices()
    }

    /// Sets the values of the joints the IK does not move (the fingers), from a full joint
    /// vector of the model (its IK joints are ignored). The hand's capsules follow them.
    pub fn set_frozen_joints(&mut self, q_full: &[f64]) -> Result<(), IkError> {
        self.solver.set_frozen(q_full)
    }

    /// Makes `q_arm` the current state: the previous three solutions all become `q_arm`.
    pub fn reset(&mut self, q_arm: &[f64; ARM_DOF]) -> Result<(), IkError> {
        self.solver.reset(q_arm)
    }

    /// The last accepted solution (after [`ArmIk::reset`] or a successful warm solve).
    #[must_use]
    pub fn current(&self) -> Option<[f64; ARM_DOF]> {
        self.solver.current()
    }

    /// Warm solve for `target` (pose of the target frame in the root frame), from the last
    /// solution. On success the solution becomes the last solution.
    pub fn solve(&mut self, target: &Isometry3<f64>) -> Result<IkSolution, IkError> {
        check_target(target)?;
        self.solver.solve_warm(target)
    }

    /// Restarts the random sequence of the cold solves' restarts from `seed` (as built from
    /// `IkConfig::seed`): a caller that runs independent episodes (trials) reseeds at each, so
    /// that an episode's solutions do not depend on how many restarts the ones before drew.
    pub fn reseed(&mut self, seed: u64) {
        self.solver.reseed(seed);
    }

    /// Solve without history from `seed`, with random restarts if needed. Leaves the
    /// history untouched: call [`ArmIk::reset`] once the arm is there.
    pub fn solve_cold(&mut self, target: &Isometry3<f64>, seed: &[f64; ARM_DOF]) -> Result<IkSolution, IkError> {
        check_target(target)?;
        self.solver.solve_cold(target, seed)
    }

    /// Pose of the target frame for arm values `q_arm` (the frozen joints as set).
    pub fn target_pose(&mut self, q_arm: &[f64; ARM_DOF]) -> Result<Isometry3<f64>, IkError> {
        self.solver.target_pose(q_arm)
    }
}
