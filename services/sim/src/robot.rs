//! The robot of the twin, built from the URDF: one rapier multibody (reduced coordinates) from
//! the fixed base to the fingertips. Links joined by fixed joints become one body.
//!
//! The six arm joints are *kinematic* degrees of freedom: the UR-controller emulation sets
//! their velocities, contacts never push them back (a UR5's position servo does not yield to a
//! cardboard box). The sixteen hand joints are *dynamic*: motor torques drive them through the
//! links' inertia plus the motors' reflected inertia (armature), viscous damping, dry friction
//! and joint limits, so a finger pressing on the box stops where its torque is balanced. Since
//! the palm's motion reaches the fingers through the multibody Jacobians, a grasp is carried by
//! the arm with the right velocities and friction holds the object.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};

use crate::arm_controller::ARM_DOF;
use crate::error::SimError;
use crate::math::{pose_from_na, pose_to_na, vec_from_na};

/// Solver group of the robot's arm links, and of the fixed scene.
pub const ROBOT_GROUP: Group = Group::GROUP_1;
pub const SCENE_GROUP: Group = Group::GROUP_2;

/// Number of hand joints of the Allegro hand.
pub const HAND_DOF: usize = 16;

/// How the hand's joints behave (per joint where it matters; the URDF's `<dynamics>` values
/// are used when present and these are the fallbacks).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HandDynamicsConfig {
    /// Reflected rotor inertia of each motor + gearbox, kg·m².
    pub armature_kg_m2: f64,
    /// Viscous joint damping, N·m·s/rad.
    pub damping_nm_s_rad: f64,
    /// Dry joint friction, N·m.
    pub friction_nm: f64,
    /// Largest torque a motor gives (when the URDF has no effort limit), N·m.
    pub max_torque_nm: f64,
    /// Speed below which dry friction is proportional to speed (regularised Coulomb), rad/s.
    pub friction_speed_rad_s: f64,
    /// Stiffness of the joint-limit stops, N·m/rad.
    pub limit_stiffness_nm_rad: f64,
}

impl Default for HandDynamicsConfig {
    fn default() -> Self {
        Self {
            armature_kg_m2: 2.0e-4,
            damping_nm_s_rad: 0.01,
            friction_nm: 0.003,
            max_torque_nm: 0.7,
            friction_speed_rad_s: 0.05,
            limit_stiffness_nm_rad: 300.0,
        }
    }
}

/// Which parts of the URDF are what.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotConfig {
    /// The arm + hand assembly. Relative paths are tried from the working directory, then
    /// from the workspace root.
    pub urdf: PathBuf,
    /// Arm joint names, base to wrist (a URDF name matches if it ends with one of these).
    pub arm_joints: [String; ARM_DOF],
    /// Hand joint names in the Allegro order (index, middle, ring, thumb; 4 each); empty
    /// means every movable joint below the arm, in the URDF's order.
    pub hand_joints: Vec<String>,
    /// The arm's tool flange frame (TCP).
    pub tool_link: String,
    /// Substring that names taxel frames in the URDF (fixed links under the fingertips).
    pub taxel_marker: String,
    /// Substring that names the fingertip links.
    pub fingertip_marker: String,
    /// Friction of the fingertips' skin and of the other links.
    pub fingertip_friction: f64,
    pub link_friction: f64,
    pub hand: HandDynamicsConfig,
    /// The hand's joint angles after a reset.
    pub hand_home_rad: Vec<f64>,
}

impl Default for RobotConfig {
    fn default() -> Self {
        Self {
            urdf: PathBuf::from("urdf/ur5_allegro.urdf"),
            arm_joints: [
                "shoulder_pan_joint",
                "shoulder_lift_joint",
                "elbow_joint",
                "wrist_1_joint",
                "wrist_2_joint",
                "wrist_3_joint",
            ]
            .map(String::from),
            hand_joints: ["index", "middle", "ring", "thumb"]
                .iter()
                .flat_map(|f| (0..4).map(move |j| format!("{f}_joint_{j}")))
                .collect(),
            tool_link: "tool0".into(),
            taxel_marker: "taxel".into(),
            fingertip_marker: "tip".into(),
            fingertip_friction: 1.0,
            link_friction: 0.5,
            hand: HandDynamicsConfig::default(),
            hand_home_rad: Vec::new(),
        }
    }
}

impl RobotConfig {
    /// The URDF file: as given, else relative to the workspace root.
    #[must_use]
    pub fn resolve_urdf(&self) -> PathBuf {
        if self.urdf.is_absolute() || self.urdf.exists() {
            return self.urdf.clone();
        }
        let workspace = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let candidate = workspace.join(&self.urdf);
        if candidate.exists() { candidate } else { self.urdf.clone() }
    }
}

/// A revolute joint of the multibody.
#[derive(Debug, Clone)]
pub struct JointInfo {
    pub name: String,
    pub handle: MultibodyJointHandle,
    /// Parent and child bodies (the torque pair acts on them).
    pub parent_body: RigidBodyHandle,
    pub child_body: RigidBodyHandle,
    /// Axis in the child body's frame.
    pub axis_local: Vector3<f64>,
    pub lower_rad: f64,
    pub upper_rad: f64,
    pub effort_nm: f64,
    /// Dry friction of the joint, N·m.
    pub friction_nm: f64,
}

/// A fingertip: the body that carries it, the tip link's pose in that body, taxel frames
/// from the URDF (in the tip link frame) and the colliders whose contacts the skin feels.
#[derive(Debug, Clone)]
pub struct Fingertip {
    pub name: String,
    pub body: RigidBodyHandle,
    pub tip_in_body: Isometry3<f64>,
    pub urdf_taxels: Vec<Isometry3<f64>>,
    pub colliders: Vec<ColliderHandle>,
    /// Radius of the tip's rounded end (from its collision sphere/capsule), m.
    pub radius_m: f64,
}

/// The robot inside a physics world.
#[derive(Debug, Clone)]
pub struct Robot {
    pub arm: Vec<JointInfo>,
    pub hand: Vec<JointInfo>,
    pub fingertips: Vec<Fingertip>,
    pub root_body: RigidBodyHandle,
    pub tool_body: RigidBodyHandle,
    pub tool_in_body: Isometry3<f64>,
    /// Every collider of the robot (the protective stop looks at their contacts).
    pub colliders: Vec<ColliderHandle>,
    pub bodies: Vec<RigidBodyHandle>,
    pub hand_home_rad: [f64; HAND_DOF],
    pub dynamics: HandDynamicsConfig,
}

fn pose_of(p: &urdf_rs::Pose) -> Isometry3<f64> {
    let [x, y, z] = p.xyz.0;
    let [r, pi, ya] = p.rpy.0;
    Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_euler_angles(r, pi, ya))
}

struct BodyPlan {
    links: Vec<(String, Isometry3<f64>)>,
    parent: Option<usize>,
    /// URDF joint that connects this body to its parent, and its frame in the parent body.
    joint: Option<(usize, Isometry3<f64>)>,
    /// Pose of the body at q = 0 relative to the robot's root.
    root_pose: Isometry3<f64>,
}

/// The URDF turned into bodies (fixed joints merged) in parent-before-child order.
fn plan_bodies(urdf: &urdf_rs::Robot) -> Result<Vec<BodyPlan>, SimError> {
    let children: std::collections::HashSet<&str> = urdf.joints.iter().map(|j| j.child.link.as_str()).collect();
    let roots: Vec<&urdf_rs::Link> = urdf.links.iter().filter(|l| !children.contains(l.name.as_str())).collect();
    let [root] = roots.as_slice() else {
        return Err(SimError::Urdf(format!("expected one root link, found {}", roots.len())));
    };
    let mut plans = vec![BodyPlan {
        links: vec![(root.name.clone(), Isometry3::identity())],
        parent: None,
        joint: None,
        root_pose: Isometry3::identity(),
    }];
    let mut link_body: HashMap<String, (usize, Isometry3<f64>)> = HashMap::new();
    link_body.insert(root.name.clone(), (0, Isometry3::identity()));
    let mut stack = vec![root.name.clone()];
    while let Some(link) = stack.pop() {
        let &(body, in_body) = link_body.get(&link).ok_or_else(|| SimError::Urdf(format!("link {link} unreached")))?;
        let mut children = Vec::new();
        for (ji, joint) in urdf.joints.iter().enumerate() {
            if joint.parent.link != link {
                continue;
            }
            let origin = in_body * pose_of(&joint.origin);
            let child = joint.child.link.clone();
            match joint.joint_type {
                urdf_rs::JointType::Fixed => {
                    plans[body].links.push((child.clone(), origin));
                    link_body.insert(child.clone(), (body, origin));
                }
                urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => {
                    let root_pose = plans[body].root_pose * origin;
                    plans.push(BodyPlan {
                        links: vec![(child.clone(), Isometry3::identity())],
                        parent: Some(body),
                        joint: Some((ji, origin)),
                        root_pose,
                    });
                    link_body.insert(child.clone(), (plans.len() - 1, Isometry3::identity()));
                }
                ref other => {
                    return Err(SimError::Urdf(format!("joint {} has unsupported type {other:?}", joint.name)));
                }
            }
            children.push(child);
        }
        // Reversed so that the stack visits children in the URDF's order.
        stack.extend(children.into_iter().rev());
    }
    // Plans were pushed when their joint was first seen from the parent: parents come first.
    Ok(plans)
}

fn inertia_of(link: &urdf_rs::Link, in_body: &Isometry3<f64>) -> Option<MassProperties> {
    let m = link.inertial.mass.value;
    if m <= 0.0 {
        return None;
    }
    let i = &link.inertial.inertia;
    let tensor = Matrix3::new(i.ixx, i.ixy, i.ixz, i.ixy, i.iyy, i.iyz, i.ixz, i.iyz, i.izz);
    let frame = in_body * pose_of(&link.inertial.origin);
    let r = frame.rotation.to_rotation_matrix();
    let body_tensor = r.matrix() * tensor * r.matrix().transpose();
    #[allow(clippy::cast_possible_truncation)]
    let mat = rapier3d::math::Matrix::from_cols_array(&[
        body_tensor[(0, 0)] as f32,
        body_tensor[(1, 0)] as f32,
        body_tensor[(2, 0)] as f32,
        body_tensor[(0, 1)] as f32,
        body_tensor[(1, 1)] as f32,
        body_tensor[(2, 1)] as f32,
        body_tensor[(0, 2)] as f32,
        body_tensor[(1, 2)] as f32,
        body_tensor[(2, 2)] as f32,
    ]);
    #[allow(clippy::cast_possible_truncation)]
    Some(MassProperties::with_inertia_matrix(vec_from_na(&frame.translation.vector), m as f32, mat))
}

/// A collider for a URDF geometry; `None` for meshes (the twin needs primitives).
#[allow(clippy::cast_possible_truncation)]
fn collider_of(geometry: &urdf_rs::Geometry) -> Option<(ColliderBuilder, f64)> {
    let z_to_y = Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2),
    );
    match geometry {
        urdf_rs::Geometry::Box { size } => {
            Some((ColliderBuilder::cuboid(0.5 * size.0[0] as f32, 0.5 * size.0[1] as f32, 0.5 * size.0[2] as f32), 0.0))
        }
        urdf_rs::Geometry::Sphere { radius } => Some((ColliderBuilder::ball(*radius as f32), *radius)),
        urdf_rs::Geometry::Capsule { radius, length } => {
            Some((ColliderBuilder::capsule_z(0.5 * *length as f32, *radius as f32), *radius))
        }
        // rapier's cylinders are along y, URDF's along z.
        urdf_rs::Geometry::Cylinder { radius, length } => {
            Some((ColliderBuilder::cylinder(0.5 * *length as f32, *radius as f32).position(pose_from_na(&z_to_y)), 0.0))
        }
        urdf_rs::Geometry::Mesh { .. } => None,
    }
}

fn matches(name: &str, wanted: &str) -> bool {
    name == wanted || name.ends_with(wanted)
}

impl Robot {
    /// Reads the URDF and inserts the robot into `world`, its root at `base`.
    pub fn load(world: &mut PhysicsWorld, config: &RobotConfig, base: &Isometry3<f64>) -> Result<Robot, SimError> {
        let path = config.resolve_urdf();
        let urdf = urdf_rs::read_file(&path).map_err(|e| SimError::Urdf(format!("{}: {e}", path.display())))?;
        Self::build(world, config, &urdf, base)
    }

    /// Inserts the robot described by `urdf` into `world`.
    pub fn build(
        world: &mut PhysicsWorld,
        config: &RobotConfig,
        urdf: &urdf_rs::Robot,
        base: &Isometry3<f64>,
    ) -> Result<Robot, SimError> {
        let plans = plan_bodies(urdf)?;
        let links: HashMap<&str, &urdf_rs::Link> = urdf.links.iter().map(|l| (l.name.as_str(), l)).collect();
        let mut handles = Vec::with_capacity(plans.len());
        let mut colliders = Vec::new();
        let mut body_colliders: Vec<Vec<(ColliderHandle, String, f64)>> = Vec::with_capacity(plans.len());
        let tip_bodies: Vec<usize> = plans
            .iter()
            .enumerate()
            .filter(|(_, p)| {
                p.links.iter().any(|(n, _)| n.contains(&config.fingertip_marker) && !n.contains(&config.taxel_marker))
            })
            .map(|(i, _)| i)
            .collect();
        for (bi, plan) in plans.iter().enumerate() {
            let pose = pose_from_na(&(base * plan.root_pose));
            let builder = if plan.parent.is_none() {
                RigidBodyBuilder::fixed()
            } else {
                RigidBodyBuilder::dynamic().can_sleep(false)
            };
            let mut mass: Option<MassProperties> = None;
            for (name, in_body) in &plan.links {
                if let Some(mp) = links.get(name.as_str()).and_then(|l| inertia_of(l, in_body)) {
                    mass = Some(match mass {
                        Some(m) => m + mp,
                        None => mp,
                    });
                }
            }
            // Massless bodies would make the mass matrix singular: give them a token mass.
            let mass = mass.unwrap_or_else(|| MassProperties::new(Vector::ZERO, 1.0e-3, Vector::splat(1.0e-7)));
            let handle = world.insert_body(builder.pose(pose).additional_mass_properties(mass));
            handles.push(handle);
            let friction = if tip_bodies.contains(&bi) { config.fingertip_friction } else { config.link_friction };
            let mut mine = Vec::new();
            for (name, in_body) in &plan.links {
                let Some(link) = links.get(name.as_str()) else {
                    continue;
                };
                for c in &link.collision {
                    let Some((builder, radius)) = collider_of(&c.geometry) else {
                        continue;
                    };
                    let local = in_body * pose_of(&c.origin);
                    let shape_pose = pose_to_na(&builder.position);
                    #[allow(clippy::cast_possible_truncation)]
                    let collider =
                        builder.position(pose_from_na(&(local * shape_pose))).density(0.0).friction(friction as f32);
                    let ch = world.insert_collider(collider, Some(handle));
                    colliders.push(ch);
                    mine.push((ch, name.clone(), radius));
                }
            }
            body_colliders.push(mine);
        }

        let mut arm = Vec::new();
        let mut hand = Vec::new();
        let mut joint_by_name: HashMap<String, JointInfo> = HashMap::new();
        let mut order: Vec<String> = Vec::new();
        for (bi, plan) in plans.iter().enumerate() {
            let (Some(parent), Some((ji, frame_in_parent))) = (plan.parent, plan.joint) else {
                continue;
            };
            let joint = &urdf.joints[ji];
            let axis = Vector3::from(joint.axis.xyz.0);
            let axis = if axis.norm() > 1e-9 { axis.normalize() } else { Vector3::x() };
            // rapier's revolute DoF is the frame's x axis: rotate x onto the URDF axis on both
            // sides so the joint coordinate is the URDF's q.
            let align = UnitQuaternion::rotation_between(&Vector3::x(), &axis)
                .unwrap_or_else(|| UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI));
            let frame1 = frame_in_parent * Isometry3::from_parts(Translation3::identity(), align);
            let frame2 = Isometry3::from_parts(Translation3::identity(), align);
            let is_arm = config.arm_joints.iter().any(|w| matches(&joint.name, w));
            let continuous = joint.joint_type == urdf_rs::JointType::Continuous;
            let (lower, upper) = if continuous || !joint.limit.lower.is_finite() || !joint.limit.upper.is_finite() {
                (f64::NEG_INFINITY, f64::INFINITY)
            } else {
                (joint.limit.lower, joint.limit.upper)
            };
            let data = GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
                .local_frame1(pose_from_na(&frame1))
                .local_frame2(pose_from_na(&frame2))
                .contacts_enabled(false);
            let inserted = if is_arm {
                world.multibody_joints.insert_kinematic(handles[parent], handles[bi], data.build(), true)
            } else {
                world.multibody_joints.insert(handles[parent], handles[bi], data.build(), true)
            };
            let handle =
                inserted.ok_or_else(|| SimError::Urdf(format!("joint {} could not join the multibody", joint.name)))?;
            let effort = if joint.limit.effort > 0.0 && joint.limit.effort.is_finite() {
                joint.limit.effort
            } else {
                config.hand.max_torque_nm
            };
            let info = JointInfo {
                name: joint.name.clone(),
                handle,
                parent_body: handles[parent],
                child_body: handles[bi],
                axis_local: axis,
                lower_rad: lower,
                upper_rad: upper,
                effort_nm: effort,
                friction_nm: 0.0,
            };
            if is_arm {
                arm.push(info);
            } else {
                order.push(joint.name.clone());
                joint_by_name.insert(joint.name.clone(), info);
            }
        }
        // Arm joints in the configured order.
        let mut arm_sorted = Vec::with_capacity(ARM_DOF);
        for wanted in &config.arm_joints {
            let found = arm
                .iter()
                .find(|j| matches(&j.name, wanted))
                .ok_or_else(|| SimError::Urdf(format!("arm joint {wanted} not found")))?;
            arm_sorted.push(found.clone());
        }
        let hand_names: Vec<String> = if config.hand_joints.is_empty() { order } else { config.hand_joints.clone() };
        for name in &hand_names {
            let key = joint_by_name
                .keys()
                .find(|k| matches(k, name))
                .cloned()
                .ok_or_else(|| SimError::Urdf(format!("hand joint {name} not found")))?;
            if let Some(info) = joint_by_name.remove(&key) {
                hand.push(info);
            }
        }
        if hand.len() != HAND_DOF {
            return Err(SimError::Urdf(format!("expected {HAND_DOF} hand joints, found {}", hand.len())));
        }

        // The links' collision primitives overlap at the joints and the fingers may cross each
        // other's envelopes: the robot does not collide with itself (the IK keeps it clear).
        if let Some(first) = arm_sorted.first()
            && let Some((mb, _)) = world.multibody_joints.get_mut(first.handle)
        {
            mb.set_self_contacts_enabled(false);
        }

        // Joint dynamics of the hand, per degree of freedom of the multibody.
        for info in &mut hand {
            let urdf_joint = urdf.joints.iter().find(|j| j.name == info.name);
            let damping = urdf_joint
                .and_then(|j| j.dynamics.as_ref())
                .map(|d| d.damping)
                .filter(|d| *d > 0.0)
                .unwrap_or(config.hand.damping_nm_s_rad);
            let friction = urdf_joint
                .and_then(|j| j.dynamics.as_ref())
                .map(|d| d.friction)
                .filter(|f| *f > 0.0)
                .unwrap_or(config.hand.friction_nm);
            let (mb, link_id) = world
                .multibody_joints
                .get_mut(info.handle)
                .ok_or_else(|| SimError::Urdf(format!("joint {} lost", info.name)))?;
            let aid = mb
                .link(link_id)
                .map(MultibodyLink::assembly_id)
                .ok_or_else(|| SimError::Urdf(format!("joint {} has no link", info.name)))?;
            #[allow(clippy::cast_possible_truncation)]
            {
                mb.damping_mut()[aid] = damping as f32;
                mb.armature_mut()[aid] = config.hand.armature_kg_m2 as f32;
            }
            info.friction_nm = friction;
        }
        for info in &arm_sorted {
            if let Some((mb, link_id)) = world.multibody_joints.get_mut(info.handle)
                && let Some(aid) = mb.link(link_id).map(MultibodyLink::assembly_id)
            {
                mb.damping_mut()[aid] = 0.0;
            }
        }

        // Fingertips: the bodies that hold a tip link, with their taxel frames.
        let mut fingertips = Vec::new();
        for &bi in &tip_bodies {
            let plan = &plans[bi];
            let Some((tip_name, tip_in_body)) = plan
                .links
                .iter()
                .find(|(n, _)| n.contains(&config.fingertip_marker) && !n.contains(&config.taxel_marker))
                .cloned()
            else {
                continue;
            };
            let inv = tip_in_body.inverse();
            let mut taxels: Vec<(String, Isometry3<f64>)> = plan
                .links
                .iter()
                .filter(|(n, _)| n.contains(&config.taxel_marker))
                .map(|(n, p)| (n.clone(), inv * p))
                .collect();
            taxels.sort_by(|a, b| a.0.cmp(&b.0));
            let radius = body_colliders[bi].iter().map(|c| c.2).fold(0.0, f64::max);
            fingertips.push(Fingertip {
                name: tip_name,
                body: handles[bi],
                tip_in_body,
                urdf_taxels: taxels.into_iter().map(|t| t.1).collect(),
                colliders: body_colliders[bi].iter().map(|c| c.0).collect(),
                radius_m: if radius > 0.0 { radius } else { 0.012 },
            });
        }
        // Fingertips in the hand's finger order (the order their last joint appears in).
        fingertips.sort_by_key(|tip| {
            hand.iter()
                .rposition(|j| j.child_body == tip.body || Self::is_ancestor(&plans, &handles, j.child_body, tip.body))
                .unwrap_or(usize::MAX)
        });

        let (tool_body, tool_in_body) = plans
            .iter()
            .enumerate()
            .find_map(|(bi, p)| {
                p.links.iter().find(|(n, _)| *n == config.tool_link).map(|(_, pose)| (handles[bi], *pose))
            })
            .ok_or_else(|| SimError::Urdf(format!("tool link {} not found", config.tool_link)))?;

        // Bodies moved only by the kinematic arm cannot take a contact impulse from the fixed
        // scene (both sides would be infinitely heavy): such contacts are detected, and turned
        // into the pressing force of the protective stop, but not solved.
        let finger_bodies: Vec<RigidBodyHandle> = hand.iter().map(|j| j.child_body).collect();
        for (bi, mine) in body_colliders.iter().enumerate() {
            if finger_bodies.contains(&handles[bi]) {
                continue;
            }
            for (ch, _, _) in mine {
                if let Some(c) = world.colliders.get_mut(*ch) {
                    c.set_solver_groups(InteractionGroups::new(
                        ROBOT_GROUP,
                        Group::ALL.difference(SCENE_GROUP),
                        InteractionTestMode::And,
                    ));
                }
            }
        }

        let mut hand_home = [0.0; HAND_DOF];
        for (i, j) in hand.iter().enumerate() {
            let wanted = config.hand_home_rad.get(i).copied().unwrap_or(0.0);
            hand_home[i] = if j.lower_rad.is_finite() { wanted.clamp(j.lower_rad, j.upper_rad) } else { wanted };
        }
        Ok(Robot {
            arm: arm_sorted,
            hand,
            fingertips,
            root_body: handles[0],
            tool_body,
            tool_in_body,
            colliders,
            bodies: handles,
            hand_home_rad: hand_home,
            dynamics: config.hand.clone(),
        })
    }

    fn is_ancestor(
        plans: &[BodyPlan],
        handles: &[RigidBodyHandle],
        ancestor: RigidBodyHandle,
        body: RigidBodyHandle,
    ) -> bool {
        let Some(mut i) = handles.iter().position(|h| *h == body) else {
            return false;
        };
        while let Some(p) = plans[i].parent {
            if handles[p] == ancestor {
                return true;
            }
            i = p;
        }
        false
    }

    /// Joint coordinate and velocity of one joint.
    #[must_use]
    pub fn joint_state(world: &PhysicsWorld, joint: &JointInfo) -> (f64, f64) {
        let Some((mb, link_id)) = world.multibody_joints.get(joint.handle) else {
            return (f64::NAN, f64::NAN);
        };
        let Some(link) = mb.link(link_id) else {
            return (f64::NAN, f64::NAN);
        };
        let q = link.joint().coords()[3];
        let v = mb.generalized_velocity().get(link.assembly_id()).copied().unwrap_or(f32::NAN);
        (f64::from(q), f64::from(v))
    }

    /// Sets the velocity of a kinematic (arm) joint for the next step.
    pub fn set_kinematic_velocity(world: &mut PhysicsWorld, joint: &JointInfo, velocity_rad_s: f64) {
        if let Some((mb, link_id)) = world.multibody_joints.get_mut(joint.handle)
            && let Some(aid) = mb.link(link_id).map(MultibodyLink::assembly_id)
        {
            #[allow(clippy::cast_possible_truncation)]
            {
                mb.generalized_velocity_mut()[aid] = velocity_rad_s as f32;
            }
        }
    }

    /// Drives the hand for the next step: motor torques plus the joint's dry friction as equal
    /// and opposite torques on the joint's two bodies, and the joint-limit stops.
    ///
    /// Limits and dry friction are done here rather than by rapier's joint constraints, which do
    /// not support a multibody with kinematic degrees of freedom: a stop is an implicit spring
    /// switched on past the limit (stable at any stiffness), friction a Coulomb torque made
    /// proportional to speed below `friction_speed_rad_s` (explicit, and small next to the
    /// links' inertia so it cannot go unstable).
    pub fn apply_hand_torques(&self, world: &mut PhysicsWorld, torques_nm: &[f64; HAND_DOF]) {
        for b in &self.bodies {
            if let Some(rb) = world.bodies.get_mut(*b) {
                rb.reset_torques(false);
            }
        }
        let eps = self.dynamics.friction_speed_rad_s.max(1e-4);
        let k = self.dynamics.limit_stiffness_nm_rad;
        for (j, tau) in self.hand.iter().zip(torques_nm) {
            let (q, qd) = Self::joint_state(world, j);
            let friction = -j.friction_nm * (qd / eps).clamp(-1.0, 1.0);
            if let Some((mb, link_id)) = world.multibody_joints.get_mut(j.handle)
                && let Some(link) = mb.link_mut(link_id)
            {
                #[allow(clippy::cast_possible_truncation)]
                if q > j.upper_rad {
                    link.joint.set_spring(3, k as f32, j.upper_rad as f32);
                } else if q < j.lower_rad {
                    link.joint.set_spring(3, k as f32, j.lower_rad as f32);
                } else {
                    link.joint.set_spring(3, 0.0, 0.0);
                }
            }
            let Some(child) = world.bodies.get(j.child_body) else {
                continue;
            };
            let axis = child.rotation() * vec_from_na(&j.axis_local);
            #[allow(clippy::cast_possible_truncation)]
            let t = axis * ((*tau + friction) as f32);
            if let Some(rb) = world.bodies.get_mut(j.child_body) {
                rb.add_torque(t, true);
            }
            if let Some(rb) = world.bodies.get_mut(j.parent_body) {
                rb.add_torque(-t, true);
            }
        }
    }

    /// Teleports every joint to the given angles at rest (a reset).
    pub fn set_configuration(&self, world: &mut PhysicsWorld, arm_rad: &[f64; ARM_DOF], hand_rad: &[f64; HAND_DOF]) {
        let Some(first) = self.arm.first() else {
            return;
        };
        let Some((mb, _)) = world.multibody_joints.get_mut(first.handle) else {
            return;
        };
        let mut disp = vec![0.0_f32; mb.ndofs()];
        let wanted = self.arm.iter().zip(arm_rad.iter()).chain(self.hand.iter().zip(hand_rad.iter()));
        for (j, q) in wanted {
            let Some((mb, link_id)) = world.multibody_joints.get(j.handle) else {
                continue;
            };
            let Some(link) = mb.link(link_id) else {
                continue;
            };
            #[allow(clippy::cast_possible_truncation)]
            if let Some(d) = disp.get_mut(link.assembly_id()) {
                *d = *q as f32 - link.joint().coords()[3];
            }
        }
        let Some((mb, _)) = world.multibody_joints.get_mut(first.handle) else {
            return;
        };
        mb.apply_displacements(&disp);
        mb.generalized_velocity_mut().fill(0.0);
        mb.forward_kinematics(&world.bodies, true);
        mb.update_rigid_bodies(&mut world.bodies, true);
        for b in &self.bodies {
            if let Some(rb) = world.bodies.get_mut(*b) {
                rb.set_linvel(Vector::ZERO, false);
                rb.set_angvel(Vector::ZERO, false);
                rb.reset_torques(false);
            }
        }
    }

    /// World pose of a point frame `local` attached to `body`.
    #[must_use]
    pub fn body_pose(world: &PhysicsWorld, body: RigidBodyHandle, local: &Isometry3<f64>) -> Isometry3<f64> {
        world.bodies.get(body).map(|rb| pose_to_na(rb.position()) * local).unwrap_or_else(Isometry3::identity)
    }
}
