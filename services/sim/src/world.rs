//! The twin: one rapier world with the scene, the box and the robot, stepped at a fixed rate.
//! Everything here is a function of the configuration, the seed and the commands: no wall
//! clock, no threads, no hash-order iteration, so the same inputs give the same trajectory.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};

use crate::arm_controller::{ARM_DOF, ArmController, ArmControllerConfig, ServoFilter, StopReason};
use crate::error::SimError;
use crate::math::{pose_from_na, pose_to_na, vec_from_na, vec_to_na};
use crate::robot::{HAND_DOF, Robot, RobotConfig, SCENE_GROUP};
use crate::scene::{BOX_MASS_KG, BOX_SIZE_M, ObjectConfig, Scene, SceneLayout};
use crate::tactile::{FingertipLayout, TactileArray, TactileConfig, TactileSample, TaxelLayoutKind, TipContact};

/// Everything that defines a twin.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TwinConfig {
    /// Physics rate (1 kHz).
    pub physics_hz: f64,
    pub object: ObjectConfig,
    pub seed: u64,
    pub scene: SceneLayout,
    /// Friction coefficients: the cardboard box, the base, the table.
    pub box_friction: f64,
    pub base_friction: f64,
    pub table_friction: f64,
    /// rapier's length scale: contact slop and prediction distances follow it.
    pub length_unit_m: f64,
    /// rapier's substeps per physics step. The step's time scales with them (most of it is the
    /// robot multibody's mass matrix, rebuilt every substep): 2 instead of rapier's usual 4
    /// halves it (release, O1 grasp at 1 kHz: 234-245 us per step against 418-429 us, real-time
    /// factor 4.1-4.3 against 2.3-2.4), and every acceptance test of the twin holds at 2 (the
    /// scripted grasps 20/20 for O1, O2 and O3 with their tactile checks, the resting and
    /// toppling box, joint tracking, determinism, the device protocols).
    pub solver_iterations: usize,
    pub arm: ArmControllerConfig,
    /// The robot; `None` for a scene without it.
    pub robot: Option<RobotConfig>,
    pub tactile: TactileConfig,
    /// Where the robot's base sits on the table (x, y, z) and its yaw.
    pub robot_base_xyz_m: [f64; 3],
    pub robot_base_yaw_rad: f64,
    /// Stiffness of robot-on-scene contact used to estimate the pressing force of the
    /// position-controlled arm from its penetration, N/m.
    pub contact_stiffness_n_m: f64,
}

impl Default for TwinConfig {
    fn default() -> Self {
        Self {
            physics_hz: 1000.0,
            object: ObjectConfig::O1,
            seed: 0,
            scene: SceneLayout::default(),
            box_friction: 0.5,
            base_friction: 0.4,
            table_friction: 0.4,
            length_unit_m: 0.05,
            solver_iterations: 2,
            arm: ArmControllerConfig::default(),
            robot: Some(RobotConfig::default()),
            tactile: TactileConfig::default(),
            robot_base_xyz_m: [0.0, 0.0, 0.0],
            robot_base_yaw_rad: 0.0,
            contact_stiffness_n_m: 1.0e5,
        }
    }
}

impl TwinConfig {
    fn validate(&self) -> Result<usize, SimError> {
        if !(self.physics_hz.is_finite() && self.physics_hz >= 100.0) {
            return Err(SimError::Config(format!("physics_hz {} must be ≥ 100", self.physics_hz)));
        }
        let ratio = self.physics_hz / self.arm.cycle_hz;
        let steps = ratio.round();
        if !(self.arm.cycle_hz > 0.0 && steps >= 1.0 && (ratio - steps).abs() < 1e-6) {
            return Err(SimError::Config(format!(
                "the controller cycle {} Hz must divide the physics rate {} Hz",
                self.arm.cycle_hz, self.physics_hz
            )));
        }
        if !(self.tactile.sample_rate_hz > 0.0 && self.tactile.sample_rate_hz <= self.physics_hz) {
            return Err(SimError::Config(format!(
                "tactile sample rate {} Hz out of (0, physics rate]",
                self.tactile.sample_rate_hz
            )));
        }
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        Ok(steps as usize)
    }
}

/// What the arm reports (the quantities RTDE serves).
#[derive(Debug, Clone, PartialEq)]
pub struct ArmState {
    /// Measured joint positions and velocities.
    pub q_rad: [f64; ARM_DOF],
    pub qd_rad_s: [f64; ARM_DOF],
    /// The controller's setpoint and its velocity.
    pub target_q_rad: [f64; ARM_DOF],
    pub target_qd_rad_s: [f64; ARM_DOF],
    /// Tool flange pose in the robot's base frame.
    pub tcp_pose: Isometry3<f64>,
    pub protective_stop: Option<StopReason>,
    /// Largest pressing force on the fixed scene during the last step, N.
    pub scene_force_n: f64,
    /// The pressing force that raised the current protective stop (0 without one), N.
    pub stop_force_n: f64,
}

/// What the hand reports (the quantities of the Allegro position frames).
#[derive(Debug, Clone, PartialEq)]
pub struct HandState {
    pub q_rad: [f64; HAND_DOF],
    pub qd_rad_s: [f64; HAND_DOF],
    /// The torques actually applied (after the motors' limits).
    pub torque_nm: [f64; HAND_DOF],
}

/// The object's true state, for scoring only.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundTruth {
    pub time_s: f64,
    pub object: ObjectConfig,
    pub object_pose: Isometry3<f64>,
    pub linear_velocity_m_s: Vector3<f64>,
    pub angular_velocity_rad_s: Vector3<f64>,
    pub object_size_m: Vector3<f64>,
    pub target_pose: Isometry3<f64>,
}

impl GroundTruth {
    /// Angle between the box's current orientation and the one it started in, rad.
    #[must_use]
    pub fn tilt_from(&self, start: &UnitQuaternion<f64>) -> f64 {
        // Only the tilt: the angle between the "up" directions, so a yaw does not count.
        let up_now = self.object_pose.rotation * (start.inverse() * Vector3::z());
        up_now.z.clamp(-1.0, 1.0).acos()
    }
}

#[derive(Debug, Clone, Copy)]
struct Push {
    force_n: Vector3<f64>,
    point_m: Point3<f64>,
    until_s: f64,
}

/// The digital twin of the follower site.
pub struct Twin {
    config: TwinConfig,
    steps_per_cycle: usize,
    dt_s: f64,
    world: PhysicsWorld,
    scene: Scene,
    box_body: RigidBodyHandle,
    box_start: Isometry3<f64>,
    static_colliders: Vec<ColliderHandle>,
    robot: Option<Robot>,
    urdf: Option<urdf_rs::Robot>,
    base_pose: Isometry3<f64>,
    arm: ArmController,
    hand_torque: [f64; HAND_DOF],
    /// The arm joints' velocities during the last step (what the kinematic joints moved at).
    arm_qd: [f64; ARM_DOF],
    tactile: TactileArray,
    tip_contacts: Vec<TipContact>,
    /// Total contact force on each fingertip during the last step, N.
    tip_force_n: Vec<f64>,
    /// The part of it pressing on the sensorised skin (near the taxels), N.
    tip_skin_force_n: Vec<f64>,
    step_index: u64,
    cycle_index: u64,
    scene_force_n: f64,
    stop_force_n: f64,
    push: Option<Push>,
    /// Commands refused as invalid (non-finite, wrong size).
    pub rejected_commands: u64,
}

impl std::fmt::Debug for Twin {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Twin")
            .field("object", &self.scene.object)
            .field("time_s", &self.time_s())
            .finish_non_exhaustive()
    }
}

impl Twin {
    /// Builds the world for `config.object` with `config.seed`.
    pub fn new(config: TwinConfig) -> Result<Twin, SimError> {
        let urdf = match &config.robot {
            Some(rc) => {
                let path = rc.resolve_urdf();
                Some(urdf_rs::read_file(&path).map_err(|e| SimError::Urdf(format!("{}: {e}", path.display())))?)
            }
            None => None,
        };
        Self::with_urdf(config, urdf)
    }

    /// Builds the world with an already parsed robot description.
    pub fn with_urdf(config: TwinConfig, urdf: Option<urdf_rs::Robot>) -> Result<Twin, SimError> {
        let steps_per_cycle = config.validate()?;
        let base_pose = Isometry3::from_parts(
            Translation3::new(config.robot_base_xyz_m[0], config.robot_base_xyz_m[1], config.robot_base_xyz_m[2]),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), config.robot_base_yaw_rad),
        );
        let arm = ArmController::new(config.arm.clone());
        let tactile = TactileArray::new(config.tactile.clone(), &[], config.seed);
        let scene = Scene::build(config.object, &config.scene);
        let mut twin = Twin {
            dt_s: 1.0 / config.physics_hz,
            steps_per_cycle,
            world: PhysicsWorld::new(),
            box_start: scene.box_start,
            scene,
            box_body: RigidBodyHandle::invalid(),
            static_colliders: Vec::new(),
            robot: None,
            urdf,
            base_pose,
            arm,
            hand_torque: [0.0; HAND_DOF],
            arm_qd: [0.0; ARM_DOF],
            tactile,
            tip_contacts: Vec::with_capacity(64),
            tip_force_n: Vec::new(),
            tip_skin_force_n: Vec::new(),
            step_index: 0,
            cycle_index: 0,
            scene_force_n: 0.0,
            stop_force_n: 0.0,
            push: None,
            rejected_commands: 0,
            config,
        };
        twin.rebuild()?;
        Ok(twin)
    }

    /// Restores the scene of `object` with `seed` for the next trial: a fresh world, the box on
    /// its base (with the seeded start jitter), the arm and hand at home, sensors re-seeded.
    pub fn reset(&mut self, object: ObjectConfig, seed: u64) -> Result<(), SimError> {
        self.config.object = object;
        self.config.seed = seed;
        self.rebuild()
    }

    fn rebuild(&mut self) -> Result<(), SimError> {
        let cfg = &self.config;
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, 0.0, -9.81);
        #[allow(clippy::cast_possible_truncation)]
        {
            world.integration_parameters.dt = self.dt_s as f32;
            world.integration_parameters.length_unit = cfg.length_unit_m as f32;
        }
        world.integration_parameters.num_solver_iterations = cfg.solver_iterations.max(1);

        let scene = Scene::build(cfg.object, &cfg.scene);
        let mut statics = Vec::new();
        for s in &scene.statics {
            let friction = if s.name == "table" { cfg.table_friction } else { cfg.base_friction };
            #[allow(clippy::cast_possible_truncation)]
            let collider =
                ColliderBuilder::cuboid(s.half_extent_m.x as f32, s.half_extent_m.y as f32, s.half_extent_m.z as f32)
                    .position(pose_from_na(&s.pose()))
                    .friction(friction as f32)
                    .solver_groups(InteractionGroups::new(SCENE_GROUP, Group::ALL, InteractionTestMode::And));
            statics.push(world.insert_collider(collider, None));
        }

        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x6f62_6a65_6374_5f30);
        let j = cfg.scene.start_jitter_m;
        let jy = cfg.scene.start_jitter_yaw_rad;
        let jitter = Isometry3::new(
            Vector3::new(j * (2.0 * rng.random::<f64>() - 1.0), j * (2.0 * rng.random::<f64>() - 1.0), 0.0),
            Vector3::new(0.0, 0.0, jy * (2.0 * rng.random::<f64>() - 1.0)),
        );
        // The jitter acts in the table plane around the box's centre.
        let box_start = Isometry3::from_parts(
            Translation3::from(scene.box_start.translation.vector + jitter.translation.vector),
            jitter.rotation * scene.box_start.rotation,
        );
        let [sx, sy, sz] = BOX_SIZE_M;
        #[allow(clippy::cast_possible_truncation)]
        let box_body = world.insert_body(RigidBodyBuilder::dynamic().pose(pose_from_na(&box_start)));
        #[allow(clippy::cast_possible_truncation)]
        world.insert_collider(
            ColliderBuilder::cuboid(0.5 * sx as f32, 0.5 * sy as f32, 0.5 * sz as f32)
                .mass(BOX_MASS_KG as f32)
                .friction(cfg.box_friction as f32),
            Some(box_body),
        );

        let robot = match (&cfg.robot, &self.urdf) {
            (Some(rc), Some(urdf)) => Some(Robot::build(&mut world, rc, urdf, &self.base_pose)?),
            _ => None,
        };

        let layouts: Vec<FingertipLayout> = robot
            .as_ref()
            .map(|r| r.fingertips.iter().map(|tip| fingertip_layout(tip, &cfg.tactile)).collect())
            .unwrap_or_default();
        self.tactile = TactileArray::new(cfg.tactile.clone(), &layouts, cfg.seed);
        self.arm = ArmController::new(cfg.arm.clone());
        if let Some(r) = &robot {
            r.set_configuration(&mut world, &cfg.arm.home_rad, &r.hand_home_rad);
        }
        self.world = world;
        self.scene = scene;
        self.box_body = box_body;
        self.box_start = box_start;
        self.static_colliders = statics;
        self.tip_force_n = vec![0.0; robot.as_ref().map_or(0, |r| r.fingertips.len())];
        self.tip_skin_force_n = self.tip_force_n.clone();
        self.robot = robot;
        self.hand_torque = [0.0; HAND_DOF];
        self.arm_qd = [0.0; ARM_DOF];
        self.step_index = 0;
        self.cycle_index = 0;
        self.scene_force_n = 0.0;
        self.stop_force_n = 0.0;
        self.push = None;
        // Let contacts exist before the first command (the box rests on its base from t = 0).
        self.world.detect_collisions(&(), &());
        Ok(())
    }

    #[must_use]
    pub fn config(&self) -> &TwinConfig {
        &self.config
    }

    #[must_use]
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// Simulated time since the last reset, s.
    #[must_use]
    #[allow(clippy::cast_precision_loss)]
    pub fn time_s(&self) -> f64 {
        self.step_index as f64 * self.dt_s
    }

    #[must_use]
    pub fn step_index(&self) -> u64 {
        self.step_index
    }

    /// Controller cycles since the last reset (RTDE data packages are sent once per cycle).
    #[must_use]
    pub fn cycle_index(&self) -> u64 {
        self.cycle_index
    }

    /// The parsed robot description, when there is a robot.
    #[must_use]
    pub fn urdf(&self) -> Option<&urdf_rs::Robot> {
        self.urdf.as_ref().filter(|_| self.robot.is_some())
    }

    /// Pose of the robot's base (its URDF root) in the world.
    #[must_use]
    pub fn base_pose(&self) -> Isometry3<f64> {
        self.base_pose
    }

    #[must_use]
    pub fn has_robot(&self) -> bool {
        self.robot.is_some()
    }

    #[must_use]
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// The pose the box started this trial in (after the seeded jitter).
    #[must_use]
    pub fn box_start_pose(&self) -> Isometry3<f64> {
        self.box_start
    }

    /// Whether the next [`Self::step`] starts a controller cycle (the arm controller moves on
    /// to its next setpoint there, from the targets it holds at that moment).
    #[must_use]
    pub fn next_step_starts_cycle(&self) -> bool {
        self.step_index.is_multiple_of(self.steps_per_cycle as u64)
    }

    /// Advances the world by `n` physics steps.
    pub fn step_n(&mut self, n: usize) {
        for _ in 0..n {
            self.step();
        }
    }

    /// Advances the world by one physics step.
    pub fn step(&mut self) {
        #[allow(clippy::cast_possible_truncation)]
        let in_cycle = (self.step_index % self.steps_per_cycle as u64) as usize;
        if self.next_step_starts_cycle() {
            self.arm.cycle();
            self.cycle_index += 1;
        }
        if let Some(robot) = &self.robot {
            #[allow(clippy::cast_precision_loss)]
            let alpha = (in_cycle + 1) as f64 / self.steps_per_cycle as f64;
            let q_des = self.arm.interpolated(alpha);
            for (i, (j, q)) in robot.arm.iter().zip(q_des).enumerate() {
                let (now, _) = Robot::joint_state(&self.world, j);
                let v = (q - now) / self.dt_s;
                Robot::set_kinematic_velocity(&mut self.world, j, v);
                self.arm_qd[i] = v;
            }
            robot.apply_hand_torques(&mut self.world, &self.hand_torque);
        }
        let now = self.time_s();
        if let Some(rb) = self.world.bodies.get_mut(self.box_body) {
            rb.reset_forces(false);
            rb.reset_torques(false);
            if let Some(p) = self.push {
                if now < p.until_s {
                    rb.add_force_at_point(vec_from_na(&p.force_n), vec_from_na(&p.point_m.coords), true);
                } else {
                    self.push = None;
                }
            }
        }

        self.world.step();
        self.step_index += 1;

        self.sense_tactile();
        self.check_scene_contacts();
    }

    fn sense_tactile(&mut self) {
        let Some(robot) = &self.robot else { return };
        let inv_dt = 1.0 / self.dt_s;
        for (k, tip) in robot.fingertips.iter().enumerate() {
            self.tip_contacts.clear();
            let Some(rb) = self.world.bodies.get(tip.body) else {
                continue;
            };
            let tip_world = pose_to_na(rb.position()) * tip.tip_in_body;
            for &ch in &tip.colliders {
                for pair in self.world.narrow_phase.contact_pairs_with(ch) {
                    let tip_is_first = pair.collider1 == ch;
                    let Some(other) =
                        self.world.colliders.get(if tip_is_first { pair.collider2 } else { pair.collider1 })
                    else {
                        continue;
                    };
                    // Fingers touching each other are not sensed: the skin faces the object.
                    if other.parent().is_some_and(|p| robot.bodies.contains(&p)) {
                        continue;
                    }
                    let Some(c1) = self.world.colliders.get(pair.collider1) else {
                        continue;
                    };
                    for m in pair.solver_manifolds() {
                        let n = vec_to_na(m.data.normal);
                        for p in &m.points {
                            if p.data.impulse <= 0.0 {
                                continue;
                            }
                            let world_p = pose_to_na(c1.position()) * Point3::from(vec_to_na(p.local_p1));
                            // The solver's impulses act on collider 1 along −normal.
                            let on_first = -n * f64::from(p.data.impulse) * inv_dt
                                + vec_to_na(p.data.warmstart_tangent_world) * inv_dt;
                            let on_tip = if tip_is_first { on_first } else { -on_first };
                            self.tip_contacts.push(TipContact {
                                point_m: tip_world.inverse_transform_point(&world_p),
                                force_n: tip_world.inverse_transform_vector(&on_tip),
                            });
                        }
                    }
                }
            }
            self.tactile.add_contacts(k, &self.tip_contacts);
            if let Some(f) = self.tip_skin_force_n.get_mut(k) {
                *f = self.tactile.skin_force_n(k, &self.tip_contacts);
            }
            if let Some(f) = self.tip_force_n.get_mut(k) {
                *f = self.tip_contacts.iter().map(|c| c.force_n).sum::<Vector3<f64>>().norm();
            }
        }
        let now = self.time_s();
        self.tactile.end_step(now);
    }

    /// The pressing force of the robot on the fixed scene: the solver's impulses where the
    /// hand's compliant joints carry it, the penetration of the stiff arm otherwise.
    fn check_scene_contacts(&mut self) {
        let Some(robot) = &self.robot else { return };
        let inv_dt = 1.0 / self.dt_s;
        let k = self.config.contact_stiffness_n_m;
        let mut worst: f64 = 0.0;
        for &sc in &self.static_colliders {
            for pair in self.world.narrow_phase.contact_pairs_with(sc) {
                let other = if pair.collider1 == sc { pair.collider2 } else { pair.collider1 };
                if !robot.colliders.contains(&other) {
                    continue;
                }
                let mut impulse = 0.0;
                let mut depth: f64 = 0.0;
                for m in pair.solver_manifolds() {
                    for p in &m.points {
                        impulse += f64::from(p.data.impulse);
                        depth = depth.max(-f64::from(p.dist));
                    }
                }
                worst = worst.max((impulse * inv_dt).max(k * depth));
            }
        }
        self.scene_force_n = worst;
        if worst > self.config.arm.protective_stop_force_n && self.arm.stopped().is_none() {
            tracing::warn!(force_n = worst, "protective stop: the robot presses on the scene");
            self.arm.protective_stop(StopReason::Contact);
            self.stop_force_n = worst;
        }
    }

    // ---- arm ----

    /// The newest servo target for the arm (servoJ). Non-finite targets are refused.
    pub fn set_arm_target(&mut self, q_rad: [f64; ARM_DOF]) -> Result<(), SimError> {
        if self.arm.set_target(q_rad) {
            Ok(())
        } else {
            self.rejected_commands += 1;
            Err(SimError::Command("arm target is not finite".into()))
        }
    }

    /// The newest servoj target for the arm, followed through the controller's servo filter
    /// (lookahead time and gain). Non-finite targets and filters outside the documented
    /// range are refused.
    pub fn set_arm_servo_target(&mut self, q_rad: [f64; ARM_DOF], filter: ServoFilter) -> Result<(), SimError> {
        if self.arm.set_servo_target(q_rad, filter) {
            Ok(())
        } else {
            self.rejected_commands += 1;
            Err(SimError::Command("servo target is not finite, or its lookahead or gain out of range".into()))
        }
    }

    /// Stops the arm as a protective stop would (e.g. a dashboard `stop`).
    pub fn stop_arm(&mut self) {
        self.arm.protective_stop(StopReason::Requested);
    }

    /// Clears a protective stop.
    pub fn unlock_protective_stop(&mut self) {
        self.arm.unlock();
        self.stop_force_n = 0.0;
    }

    #[must_use]
    pub fn arm_controller(&self) -> &ArmController {
        &self.arm
    }

    /// Measured arm state; without a robot, the controller's setpoint.
    #[must_use]
    pub fn arm_state(&self) -> ArmState {
        let mut q = self.arm.interpolated(1.0);
        let mut qd = self.arm.velocity();
        let mut tcp = Isometry3::identity();
        if let Some(robot) = &self.robot {
            for (i, j) in robot.arm.iter().enumerate() {
                q[i] = Robot::joint_state(&self.world, j).0;
            }
            qd = self.arm_qd;
            tcp = self.base_pose.inverse() * Robot::body_pose(&self.world, robot.tool_body, &robot.tool_in_body);
        }
        ArmState {
            q_rad: q,
            qd_rad_s: qd,
            target_q_rad: self.arm.setpoint(),
            target_qd_rad_s: self.arm.velocity(),
            tcp_pose: tcp,
            protective_stop: self.arm.stopped(),
            scene_force_n: self.scene_force_n,
            stop_force_n: self.stop_force_n,
        }
    }

    // ---- hand ----

    /// Motor torques of the 16 hand joints (Allegro order). Each is clamped to its motor's
    /// limit; a non-finite value refuses the whole command and keeps the previous one.
    pub fn set_hand_torques(&mut self, torque_nm: [f64; HAND_DOF]) -> Result<(), SimError> {
        if torque_nm.iter().any(|t| !t.is_finite()) {
            self.rejected_commands += 1;
            return Err(SimError::Command("hand torque is not finite".into()));
        }
        let Some(robot) = &self.robot else {
            return Err(SimError::NoRobot);
        };
        for (i, (t, j)) in torque_nm.iter().zip(&robot.hand).enumerate() {
            self.hand_torque[i] = t.clamp(-j.effort_nm, j.effort_nm);
        }
        Ok(())
    }

    #[must_use]
    pub fn hand_state(&self) -> HandState {
        let mut s = HandState { q_rad: [0.0; HAND_DOF], qd_rad_s: [0.0; HAND_DOF], torque_nm: self.hand_torque };
        if let Some(robot) = &self.robot {
            for (i, j) in robot.hand.iter().enumerate() {
                let (q, v) = Robot::joint_state(&self.world, j);
                s.q_rad[i] = q;
                s.qd_rad_s[i] = v;
            }
        }
        s
    }

    /// (lower, upper) limit of each hand joint, rad.
    #[must_use]
    pub fn hand_limits(&self) -> Vec<(f64, f64)> {
        self.robot.as_ref().map(|r| r.hand.iter().map(|j| (j.lower_rad, j.upper_rad)).collect()).unwrap_or_default()
    }

    /// The robot's structure (joints, fingertips), when there is one.
    #[must_use]
    pub fn robot(&self) -> Option<&Robot> {
        self.robot.as_ref()
    }

    /// World pose of each fingertip link.
    #[must_use]
    pub fn fingertip_poses(&self) -> Vec<Isometry3<f64>> {
        self.robot
            .as_ref()
            .map(|r| r.fingertips.iter().map(|t| Robot::body_pose(&self.world, t.body, &t.tip_in_body)).collect())
            .unwrap_or_default()
    }

    // ---- tactile ----

    /// The total contact force on fingertip `tip` during the last step (the truth the sensor
    /// model sees), N.
    #[must_use]
    pub fn fingertip_force_n(&self, tip: usize) -> f64 {
        self.tip_force_n.get(tip).copied().unwrap_or(0.0)
    }

    /// The normal force pressing on fingertip `tip`'s sensorised skin during the last step:
    /// contacts within the taxels' spread, along the nearest taxel's normal, N. A contact on the
    /// back of the tip or on the phalanx below the pad counts in [`Twin::fingertip_force_n`]
    /// but not here, as the real pads barely feel it.
    #[must_use]
    pub fn fingertip_skin_force_n(&self, tip: usize) -> f64 {
        self.tip_skin_force_n.get(tip).copied().unwrap_or(0.0)
    }

    /// The latest tactile sample of every fingertip.
    #[must_use]
    pub fn tactile(&self) -> &TactileSample {
        self.tactile.sample()
    }

    #[must_use]
    pub fn tactile_array(&self) -> &TactileArray {
        &self.tactile
    }

    // ---- object ----

    #[must_use]
    pub fn ground_truth(&self) -> GroundTruth {
        let (pose, lin, ang) = self
            .world
            .bodies
            .get(self.box_body)
            .map(|rb| (pose_to_na(rb.position()), vec_to_na(rb.linvel()), vec_to_na(rb.angvel())))
            .unwrap_or((Isometry3::identity(), Vector3::zeros(), Vector3::zeros()));
        GroundTruth {
            time_s: self.time_s(),
            object: self.scene.object,
            object_pose: pose,
            linear_velocity_m_s: lin,
            angular_velocity_rad_s: ang,
            object_size_m: Vector3::from(BOX_SIZE_M),
            target_pose: self.scene.target_pose,
        }
    }

    /// Pushes the box with `force_n` at world point `point_m` for `duration_s` of simulated
    /// time (a disturbance for tests and demonstrations).
    pub fn push_object(
        &mut self,
        force_n: Vector3<f64>,
        point_m: Point3<f64>,
        duration_s: f64,
    ) -> Result<(), SimError> {
        if !(force_n.iter().all(|v| v.is_finite())
            && point_m.iter().all(|v| v.is_finite())
            && duration_s.is_finite()
            && duration_s >= 0.0)
        {
            self.rejected_commands += 1;
            return Err(SimError::Command("push is not finite".into()));
        }
        self.push = Some(Push { force_n, point_m, until_s: self.time_s() + duration_s });
        if let Some(rb) = self.world.bodies.get_mut(self.box_body) {
            rb.wake_up(true);
        }
        Ok(())
    }

    /// The fixed scene's colliders (table, base plate, edges), in the scene's order.
    #[must_use]
    pub fn static_colliders(&self) -> &[ColliderHandle] {
        &self.static_colliders
    }

    /// Direct access for diagnostics and tests.
    #[must_use]
    pub fn physics(&self) -> &PhysicsWorld {
        &self.world
    }
}

/// Taxel frames of one fingertip: the URDF's own frames for the paper's 4-taxel layout when it
/// has them, else a grid on the tip's pad.
fn fingertip_layout(tip: &crate::robot::Fingertip, cfg: &TactileConfig) -> FingertipLayout {
    let n = cfg.layout.taxels_per_fingertip();
    if tip.urdf_taxels.len() == n {
        return FingertipLayout { name: tip.name.clone(), taxels: tip.urdf_taxels.clone() };
    }
    let (rows, cols) = match cfg.layout {
        TaxelLayoutKind::Paper4 => (2, 2),
        TaxelLayoutKind::Uskin4x4 => (4, 4),
    };
    // The pad: centred on the URDF's taxels if any (their mean position and the first
    // one's orientation), else on the tip's palmar side.
    let pad = if let Some(first) = tip.urdf_taxels.first() {
        #[allow(clippy::cast_precision_loss)]
        let mean =
            tip.urdf_taxels.iter().map(|t| t.translation.vector).sum::<Vector3<f64>>() / tip.urdf_taxels.len() as f64;
        Isometry3::from_parts(Translation3::from(mean), first.rotation)
    } else {
        Isometry3::translation(0.0, 0.0, tip.radius_m)
    };
    FingertipLayout::grid(&tip.name, &pad, rows, cols, cfg.pitch_m, tip.radius_m.max(0.005))
}
