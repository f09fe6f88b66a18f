//! The blind autopilot ([`teleop_autopilot::Autopilot`]) on an in-process twin, through the
//! path a human's commands and perceptions take on the follower, without the bus:
//!
//! - perception: the twin's raw taxel counts go through the tactile driver's processing
//!   (offsets captured at start, counts → forces, contact with hysteresis) into the tactile
//!   frame and the glove's finger forces; the contact detector places the touching taxels by
//!   forward kinematics of the joint states at the reading's time; the GP estimator turns the
//!   contacts into the mesh with its variance. The operator's view is built from these and
//!   from the joint states only ([`teleop_autopilot::OperatorView`] has no field for the
//!   object).
//! - action: the operator's target hand pose goes through the arm's IK (the solver and gate
//!   of arm control) to the arm's servo target at the controller's cycle; its finger targets
//!   through the Allegro driver's PD law to the hand's torques.
//!
//! The twin's ground truth is read by the protocol's scorer (in [`crate::twin_trial`]), never
//! here.

use std::sync::Arc;

use nalgebra::{Isometry3, Point3};
use teleop_autopilot::{Autopilot, AutopilotConfig, OperatorView};
use teleop_follower::contact_detector::{ContactDetector, ContactDetectorConfig};
use teleop_follower::gp_estimator::GpEstimatorConfig;
use teleop_follower::tactile::{forces_message, frame_message};
use teleop_kinematics::{ArmIk, CollisionModel, IkConfig, IkError, LinkId, Model, Poses, names};
use teleop_msgs::{convert, v1};
use teleop_shape::{ShapeEstimator, SpherePrior};
use teleop_sim::{ARM_DOF, HAND_DOF, Twin};
use teleop_tactile::{ProcessingConfig, Processor, SensorReading};

use crate::error::ExperimentError;
use crate::twin_trial::TwinOperator;

/// The Allegro driver's default PD law (its `kp`, `kd` and torque limit).
const HAND_KP_NM_RAD: f64 = 1.5;
const HAND_KD_NM_S_RAD: f64 = 0.04;
const HAND_MAX_TORQUE_NM: f64 = 0.6;
/// The twin's signed taxel counts are sent around this offset in 16 bits (the XELA
/// emulation's default for a signed sensor).
const RAW_OFFSET: i64 = 32768;
/// The operator's clock starts here so that every stamp is positive (s).
const CLOCK_OFFSET_S: f64 = 1.0;

/// Counters of the harness, for the report and the tests.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct HarnessCounters {
    pub tactile_frames: u64,
    /// Tactile frames in which at least one fingertip was in contact.
    pub touch_frames: u64,
    pub contacts: u64,
    pub meshes: u64,
    pub ik_failures: u64,
    pub joint_moves: u64,
}

/// The blind operator on a twin.
pub struct BlindOperator {
    pilot: Autopilot,
    model: Arc<Model>,
    poses: Poses,
    q_full: Vec<f64>,
    arm_dofs: [usize; ARM_DOF],
    hand_dofs: [usize; HAND_DOF],
    tcp: LinkId,
    tips: [LinkId; 4],
    ik: ArmIk,
    /// The seed of the IK's restarts, drawn again from it at every trial.
    ik_seed: u64,
    ik_ready: bool,
    processor: Processor,
    detector: ContactDetector,
    gp_config: GpEstimatorConfig,
    gp: ShapeEstimator,
    gp_dirty: bool,
    last_mesh_s: f64,
    /// Simulated seconds between two meshes at most (the GP service's rate bound).
    pub mesh_interval_s: f64,
    /// The arm controller's servo rate (Hz).
    arm_cycle_hz: f64,
    mesh: Option<v1::ShapeMesh>,
    forces: v1::FingerForces,
    last_sample: u64,
    hand_target: [f64; HAND_DOF],
    last_estimate_offered: bool,
    pub counters: HarnessCounters,
    /// The arm's first refusal in this trial (for tracing a trial's failure).
    pub first_ik_error: Option<String>,
    /// And its last one.
    pub last_ik_error: Option<String>,
    /// A joint-space move in progress to a configuration the streaming IK could not reach
    /// by small steps (the arm's "move to" of a teach pendant), rad.
    joint_goal: Option<[f64; ARM_DOF]>,
}

/// Joint speed of a joint-space move (rad/s) and the distance at which it is done (rad).
const JOINT_MOVE_RAD_S: f64 = 0.6;
const JOINT_MOVE_DONE_RAD: f64 = 0.002;

impl std::fmt::Debug for BlindOperator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BlindOperator").field("counters", &self.counters).finish_non_exhaustive()
    }
}

fn kin(e: impl std::fmt::Display) -> ExperimentError {
    ExperimentError::Invalid { what: "kinematics", reason: e.to_string() }
}

fn ns(time_s: f64) -> i64 {
    #[allow(clippy::cast_possible_truncation)]
    let v = ((time_s + CLOCK_OFFSET_S) * 1e9) as i64;
    v
}

impl BlindOperator {
    pub fn new(config: AutopilotConfig) -> Result<Self, ExperimentError> {
        let pilot = Autopilot::new(config).map_err(kin)?;
        let model = Arc::new(Model::ur5_allegro().map_err(kin)?);
        let collision = Arc::new(CollisionModel::new(&model));
        // The arm control service's IK: its joint-step gate of 0.1 rad.
        let ik_cfg = IkConfig { max_joint_step_rad: 0.1, ..IkConfig::default() };
        let ik_seed = ik_cfg.seed;
        let mut ik = ArmIk::new(model.clone(), collision, ik_cfg).map_err(kin)?;
        ik.set_frozen_joints(&model.reference_configuration()).map_err(kin)?;
        let mut arm_dofs = [0; ARM_DOF];
        for (d, n) in arm_dofs.iter_mut().zip(names::ARM_JOINTS) {
            *d = model.dof_index(n).map_err(kin)?;
        }
        let mut hand_dofs = [0; HAND_DOF];
        for (d, n) in hand_dofs.iter_mut().zip(names::HAND_JOINTS) {
            *d = model.dof_index(n).map_err(kin)?;
        }
        let tcp = model.frame(names::HAND_TCP).map_err(kin)?;
        let mut tips = [tcp; 4];
        for (t, n) in tips.iter_mut().zip(names::FINGERTIPS) {
            *t = model.frame(n).map_err(kin)?;
        }
        let detector = Self::detector()?;
        let gp_config = GpEstimatorConfig::default();
        let gp = Self::estimator(&gp_config, None)?;
        Ok(Self {
            pilot,
            poses: model.new_poses(),
            q_full: model.reference_configuration(),
            model,
            arm_dofs,
            hand_dofs,
            tcp,
            tips,
            ik,
            ik_seed,
            ik_ready: false,
            processor: Processor::new(ProcessingConfig::default()),
            detector,
            gp_config,
            gp,
            gp_dirty: false,
            last_mesh_s: f64::NEG_INFINITY,
            mesh_interval_s: 0.25,
            arm_cycle_hz: 125.0,
            mesh: None,
            forces: v1::FingerForces { stale: true, ..Default::default() },
            last_sample: u64::MAX,
            hand_target: [0.0; HAND_DOF],
            last_estimate_offered: false,
            counters: HarnessCounters::default(),
            first_ik_error: None,
            last_ik_error: None,
            joint_goal: None,
        })
    }

    /// The contact detector of the follower site, as configured by default.
    fn detector() -> Result<ContactDetector, ExperimentError> {
        ContactDetector::new(ContactDetectorConfig::default())
            .map_err(|reason| ExperimentError::Invalid { what: "contact detector", reason })
    }

    fn estimator(cfg: &GpEstimatorConfig, prior: Option<SpherePrior>) -> Result<ShapeEstimator, ExperimentError> {
        let gp_err = |e: teleop_shape::ShapeError| ExperimentError::Invalid { what: "gp", reason: e.to_string() };
        let (gp, default_prior, grid) = cfg.resolve().map_err(gp_err)?;
        ShapeEstimator::new(gp, prior.unwrap_or(default_prior), grid)
            .map(|e| e.with_variance_mode(cfg.variance_mode))
            .map_err(gp_err)
    }

    /// The autopilot (its stage and estimate).
    #[must_use]
    pub fn pilot(&self) -> &Autopilot {
        &self.pilot
    }

    /// What the contact detector counted (placed, dropped by reason) in this trial.
    #[must_use]
    pub fn detector_counters(&self) -> &teleop_follower::contact_detector::DetectorCounters {
        &self.detector.counters
    }

    /// The newest mesh the operator has seen.
    #[must_use]
    pub fn mesh(&self) -> Option<&v1::ShapeMesh> {
        self.mesh.as_ref()
    }

    /// Taxel readings → tactile frame and finger forces → contacts → GP.
    fn perceive(&mut self, twin: &Twin, arm_q: &[f64; ARM_DOF], hand_q: &[f64; HAND_DOF], time_s: f64) {
        let t_ns = ns(time_s);
        let arm_state = v1::ArmState {
            header: Some(v1::Header { valid_ns: t_ns, ..Default::default() }),
            joint_positions_rad: arm_q.to_vec(),
            ..Default::default()
        };
        let hand_state = v1::HandState {
            header: Some(v1::Header { valid_ns: t_ns, ..Default::default() }),
            joint_positions_rad: hand_q.to_vec(),
            mode: v1::HandMode::Running as i32,
            ..Default::default()
        };
        // A state the history refuses (e.g. the same stamp twice) is counted there.
        let _ = self.detector.on_arm_state(&arm_state);
        let _ = self.detector.on_hand_state(&hand_state);
        let sample = twin.tactile();
        if sample.index != self.last_sample && sample.index > 0 {
            self.last_sample = sample.index;
            #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
            let sensors: Vec<SensorReading> = sample
                .fingertips
                .iter()
                .enumerate()
                .map(|(k, f)| SensorReading {
                    key: k as u32 + 1,
                    model: "uSPa22".into(),
                    time_s: sample.time_s + CLOCK_OFFSET_S,
                    raw: f
                        .raw
                        .iter()
                        .map(|r| r.map(|v| (i64::from(v) + RAW_OFFSET).clamp(0, i64::from(u16::MAX)) as u16))
                        .collect(),
                    calibrated: None,
                })
                .collect();
            if let Some(p) = self.processor.process(&sensors) {
                self.counters.tactile_frames += 1;
                self.forces = forces_message(&p);
                let frame = frame_message(&p);
                if frame.sensors.iter().any(|s| s.in_contact) {
                    self.counters.touch_frames += 1;
                }
                let _ = self.detector.on_frame(&frame, t_ns);
            }
        }
        let placed = self.detector.poll(t_ns);
        if !placed.points.is_empty() {
            let pts: Vec<[f64; 3]> =
                placed.points.iter().filter_map(|c| c.position_m.as_ref().map(|p| [p.x, p.y, p.z])).collect();
            self.counters.contacts += pts.len() as u64;
            let report = self.gp.add_contacts(&pts);
            self.gp_dirty |= report.changed();
        }
        if self.gp_dirty && time_s - self.last_mesh_s >= self.mesh_interval_s {
            let rec = self.gp.update();
            self.gp_dirty = false;
            self.last_mesh_s = time_s;
            self.counters.meshes += 1;
            let mesh =
                teleop_follower::gp_estimator::to_message(&rec, self.counters.meshes, self.gp.gp().prior(), t_ns);
            self.mesh = Some(mesh);
        }
    }

    /// The arm's new servo target for the operator's hand pose (base frame), as arm control
    /// solves it: warm, then from scratch when the warm solve cannot reach it.
    fn solve(&mut self, target: &Isometry3<f64>, q_now: &[f64; ARM_DOF]) -> Option<[f64; ARM_DOF]> {
        if let Some(goal) = self.joint_goal {
            return Some(self.joint_move(&goal, q_now));
        }
        if !self.ik_ready {
            self.ik_ready = self.ik.reset(q_now).is_ok();
        }
        let refused = match self.ik.solve(target) {
            Ok(s) => return Some(s.q),
            Err(IkError::Unreachable { .. }) => {
                let reference = self.ik.current().unwrap_or(*q_now);
                match self.ik.solve_cold(target, &reference) {
                    Ok(s) if s.q.iter().zip(&reference).all(|(a, b)| (a - b).abs() <= 0.1) => {
                        let _ = self.ik.reset(&s.q);
                        return Some(s.q);
                    }
                    Ok(_) => "the cold solution is more than a step away".to_owned(),
                    Err(e) => e.to_string(),
                }
            }
            Err(e) => e.to_string(),
        };
        self.counters.ik_failures += 1;
        tracing::debug!(target: "blind_operator", "IK refused {:.3?} from {q_now:.3?}: {refused}", target.translation.vector);
        if self.first_ik_error.is_none() {
            self.first_ik_error = Some(refused.clone());
        }
        // Small steps cannot get there (e.g. the start pose sits inside the self-collision
        // barrier's reach): a collision-checked solution from scratch, reached in joint space.
        match self.ik.solve_cold(target, q_now) {
            Ok(s) => {
                self.counters.joint_moves += 1;
                self.joint_goal = Some(s.q);
                Some(self.joint_move(&s.q, q_now))
            }
            Err(e) => {
                self.last_ik_error = Some(format!("{refused}; from scratch: {e}"));
                None
            }
        }
    }

    /// The next servo target of a joint-space move at bounded speed; the streaming IK takes
    /// over from where the move ends.
    fn joint_move(&mut self, goal: &[f64; ARM_DOF], q_now: &[f64; ARM_DOF]) -> [f64; ARM_DOF] {
        let step = JOINT_MOVE_RAD_S / self.arm_cycle_hz;
        let mut q = *q_now;
        for (v, g) in q.iter_mut().zip(goal) {
            *v += (g - *v).clamp(-step, step);
        }
        let left = goal.iter().zip(q_now).map(|(g, v)| (g - v).abs()).fold(0.0, f64::max);
        if left <= JOINT_MOVE_DONE_RAD {
            self.joint_goal = None;
            self.ik_ready = self.ik.reset(goal).is_ok();
            return *goal;
        }
        q
    }
}

impl TwinOperator for BlindOperator {
    fn name(&self) -> &'static str {
        "autopilot-blind"
    }

    fn begin(&mut self, twin: &Twin, state: &v1::TrialState) -> Result<(), ExperimentError> {
        self.pilot.reset();
        self.processor.recapture();
        // A fresh detector, not a reset one: the twin's clock starts again at every trial, and
        // a reset keeps the state histories, which would refuse the earlier stamps.
        self.detector = Self::detector()?;
        let prior =
            state.prior_center_m.as_ref().and_then(|c| SpherePrior::new([c.x, c.y, c.z], state.prior_radius_m).ok());
        self.gp = Self::estimator(&self.gp_config, prior)?;
        self.gp_dirty = false;
        self.last_mesh_s = f64::NEG_INFINITY;
        self.mesh = None;
        self.forces = v1::FingerForces { stale: true, ..Default::default() };
        self.last_sample = u64::MAX;
        self.hand_target = twin.hand_state().q_rad;
        self.ik_ready = false;
        // Every trial draws the same restarts of the IK's cold solves: after an O1 trial the
        // O2 trial of the same seed took another branch for its first joint-space move than
        // when run alone (and swept the hand into the box instead of over it).
        self.ik.reseed(self.ik_seed);
        self.last_estimate_offered = false;
        self.counters = HarnessCounters::default();
        self.first_ik_error = None;
        self.last_ik_error = None;
        self.joint_goal = None;
        Ok(())
    }

    fn command(
        &mut self,
        twin: &mut Twin,
        state: &v1::TrialState,
    ) -> Result<Option<v1::PoseEstimate>, ExperimentError> {
        let step = twin.step_index();
        let cfg = twin.config();
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        let per_cycle = (cfg.physics_hz / cfg.arm.cycle_hz).round().max(1.0) as u64;
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        let hand_every = (0.003 * cfg.physics_hz).round().max(1.0) as u64;
        self.arm_cycle_hz = cfg.arm.cycle_hz;
        let mut offered = None;
        if step.is_multiple_of(per_cycle) {
            let time_s = twin.time_s();
            let arm = twin.arm_state();
            let hand = twin.hand_state();
            self.perceive(twin, &arm.q_rad, &hand.q_rad, time_s);
            for (d, v) in self.arm_dofs.iter().zip(&arm.q_rad) {
                self.q_full[*d] = *v;
            }
            for (d, v) in self.hand_dofs.iter().zip(&hand.q_rad) {
                self.q_full[*d] = *v;
            }
            self.model.forward_kinematics(&self.q_full, &mut self.poses).map_err(kin)?;
            let base = twin.base_pose();
            let hand_pose = base * self.poses.get(self.tcp);
            let fingertips = self.tips.map(|t| Point3::from((base * self.poses.get(t)).translation.vector));
            let view = OperatorView {
                time_s: time_s + CLOCK_OFFSET_S,
                robot_base: base,
                arm_q_rad: arm.q_rad,
                hand_q_rad: hand.q_rad,
                hand_pose,
                fingertips_m: fingertips,
                finger_forces: &self.forces,
                mesh: self.mesh.as_ref(),
                trial: state,
            };
            let cmds = self
                .pilot
                .step(&view)
                .map_err(|e| ExperimentError::Invalid { what: "autopilot", reason: e.to_string() })?;
            offered = cmds.estimate;
            // About twice a second: what the operator sees and does (RUST_LOG=blind_operator=debug).
            if step.is_multiple_of(per_cycle * 62) && tracing::enabled!(target: "blind_operator", tracing::Level::DEBUG)
            {
                let target = cmds.arm.target_pose.as_ref().and_then(|p| convert::to_isometry(p).ok()).map(|t| base * t);
                // The ground truth, for the reader of the trace only (the operator never sees it).
                let truth = twin.ground_truth().object_pose;
                let (_, _, true_yaw) = truth.rotation.euler_angles();
                tracing::debug!(
                    target: "blind_operator",
                    "t {time_s:.2} phase {} stage {:?} hand {:.3?} tips {:.3?} target {:.3?} forces {:.2?} touching {:?} q {:.3?} ik failures {} joint move {} | box at {:.3?} yaw {:.1}°",
                    state.phase,
                    self.pilot.stage(),
                    hand_pose.translation.vector.as_slice(),
                    fingertips.map(|p| [p.x, p.y, p.z]),
                    target.map(|t| t.translation.vector),
                    self.forces.normal_force_n,
                    self.forces.in_contact,
                    arm.q_rad,
                    self.counters.ik_failures,
                    self.joint_goal.is_some(),
                    truth.translation.vector.as_slice(),
                    true_yaw.to_degrees()
                );
            }
            if cmds.arm.enable
                && let Some(target) = cmds.arm.target_pose.as_ref().and_then(|p| convert::to_isometry(p).ok())
                && let Some(q) = self.solve(&target, &arm.q_rad)
            {
                twin.set_arm_target(q)?;
            }
            if cmds.hand.enable && cmds.hand.joint_targets_rad.len() == HAND_DOF {
                for (t, v) in self.hand_target.iter_mut().zip(&cmds.hand.joint_targets_rad) {
                    if v.is_finite() {
                        *t = *v;
                    }
                }
            }
        }
        if step.is_multiple_of(hand_every) {
            let hand = twin.hand_state();
            let mut tau = [0.0; HAND_DOF];
            for (i, tau) in tau.iter_mut().enumerate() {
                *tau = (HAND_KP_NM_RAD * (self.hand_target[i] - hand.q_rad[i]) - HAND_KD_NM_S_RAD * hand.qd_rad_s[i])
                    .clamp(-HAND_MAX_TORQUE_NM, HAND_MAX_TORQUE_NM);
            }
            twin.set_hand_torques(tau)?;
        }
        if offered.is_some() {
            self.last_estimate_offered = true;
        }
        Ok(offered)
    }
}
