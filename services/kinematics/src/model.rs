//! A kinematic tree built from a URDF: links in topological order (root first), joints in the
//! document's order, and the joint vector `q` = the movable joints in the document's order.
//!
//! Loading validates everything later code relies on, so that forward kinematics, Jacobians
//! and IK never meet a NaN, a dangling reference or a cycle: unique names, every referenced
//! link defined, exactly one root, a tree (no link with two parents, no cycle, nothing
//! disconnected), finite numbers everywhere, non-zero axes, ordered finite limits on bounded
//! joints, positive primitive dimensions and non-negative masses.

use std::collections::HashMap;
use std::path::Path;

use nalgebra::{Isometry3, Matrix3, Translation3, Unit, UnitQuaternion, Vector3};

use crate::error::{KinematicsError, ModelError};

/// Index of a link (or frame) in [`Model::links`]; the root is `LinkId(0)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct LinkId(pub(crate) usize);

impl LinkId {
    #[must_use]
    pub fn index(self) -> usize {
        self.0
    }
}

/// Index of a joint in [`Model::joints`] (document order, fixed joints included).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct JointId(pub(crate) usize);

impl JointId {
    #[must_use]
    pub fn index(self) -> usize {
        self.0
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    Fixed,
    /// Rotation about the axis, bounded by the limits.
    Revolute,
    /// Rotation about the axis, unbounded.
    Continuous,
    /// Translation along the axis, bounded by the limits.
    Prismatic,
}

impl JointKind {
    #[must_use]
    pub fn is_movable(self) -> bool {
        self != JointKind::Fixed
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    /// rad or m.
    pub lower: f64,
    pub upper: f64,
    /// N·m or N; infinite when not given.
    pub effort: f64,
    /// rad/s or m/s; infinite when not given.
    pub velocity: f64,
}

#[derive(Debug, Clone)]
#[non_exhaustive]
pub struct Joint {
    pub name: String,
    pub kind: JointKind,
    pub parent: LinkId,
    pub child: LinkId,
    /// Pose of the child link in the parent link at zero joint value.
    pub origin: Isometry3<f64>,
    /// Unit axis in the child frame (which is the joint frame).
    pub axis: Unit<Vector3<f64>>,
    /// `None` for fixed and continuous joints.
    pub limits: Option<JointLimits>,
    /// Position in the joint vector; `None` for fixed joints.
    pub dof: Option<usize>,
}

/// A collision or visual primitive, in the link frame.
#[derive(Debug, Clone, PartialEq)]
pub enum Geometry {
    Box {
        half_extents_m: Vector3<f64>,
    },
    /// Axis along z of the shape's origin.
    Cylinder {
        radius_m: f64,
        length_m: f64,
    },
    /// Axis along z; `length_m` is the distance between the centres of the caps.
    Capsule {
        radius_m: f64,
        length_m: f64,
    },
    Sphere {
        radius_m: f64,
    },
    /// Kept for drawing; ignored by the collision model.
    Mesh {
        filename: String,
        scale: Vector3<f64>,
    },
}

#[derive(Debug, Clone, PartialEq)]
pub struct Shape {
    pub origin: Isometry3<f64>,
    pub geometry: Geometry,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Inertial {
    pub mass_kg: f64,
    /// Centre of mass frame in the link frame.
    pub origin: Isometry3<f64>,
    /// Inertia tensor about the centre of mass, in the `origin` axes (kg·m²).
    pub inertia: Matrix3<f64>,
}

#[derive(Debug, Clone)]
#[non_exhaustive]
pub struct Link {
    pub name: String,
    pub parent: Option<LinkId>,
    pub parent_joint: Option<JointId>,
    pub children: Vec<LinkId>,
    /// `None` when the URDF gives no inertial or a zero mass: a frame, not a body.
    pub inertial: Option<Inertial>,
    pub collisions: Vec<Shape>,
    pub visuals: Vec<Shape>,
}

/// A validated kinematic tree. Cheap to share (`Arc`) between threads: evaluation takes
/// `&self` and writes into caller-owned buffers.
#[derive(Debug, Clone)]
pub struct Model {
    source: String,
    name: String,
    links: Vec<Link>,
    joints: Vec<Joint>,
    dofs: Vec<JointId>,
    /// For each link, the joint-vector indices of the movable joints between the root and
    /// it, root first.
    dof_paths: Vec<Vec<usize>>,
    link_by_name: HashMap<String, LinkId>,
    joint_by_name: HashMap<String, JointId>,
}

impl Model {
    /// Loads and validates a URDF file. Errors name `path` as given.
    pub fn from_urdf_file(path: impl AsRef<Path>) -> Result<Self, ModelError> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ModelError::Io { file: file.clone(), source })?;
        Self::from_urdf_str(&text, &file)
    }

    /// Loads and validates URDF text; `source` names it in errors (e.g. the file name).
    pub fn from_urdf_str(text: &str, source: &str) -> Result<Self, ModelError> {
        let robot = urdf_rs::read_from_string(text)
            .map_err(|e| ModelError::Parse { file: source.to_string(), message: e.to_string() })?;
        crate::loader::build(robot, source)
    }

    pub(crate) fn from_parts(
        source: String,
        name: String,
        links: Vec<Link>,
        joints: Vec<Joint>,
        dofs: Vec<JointId>,
    ) -> Self {
        let mut dof_paths: Vec<Vec<usize>> = vec![Vec::new(); links.len()];
        for i in 1..links.len() {
            let parent = links[i].parent.map_or(0, |p| p.0);
            let mut path = dof_paths[parent].clone();
            if let Some(dof) = links[i].parent_joint.and_then(|j| joints[j.0].dof) {
                path.push(dof);
            }
            dof_paths[i] = path;
        }
        let link_by_name = links.iter().enumerate().map(|(i, l)| (l.name.clone(), LinkId(i))).collect();
        let joint_by_name = joints.iter().enumerate().map(|(i, j)| (j.name.clone(), JointId(i))).collect();
        Self { source, name, links, joints, dofs, dof_paths, link_by_name, joint_by_name }
    }

    /// The robot's name attribute.
    #[must_use]
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Where the model was loaded from, as given to the loader.
    #[must_use]
    pub fn source(&self) -> &str {
        &self.source
    }

    /// Number of movable joints (length of `q`).
    #[must_use]
    pub fn dof(&self) -> usize {
        self.dofs.len()
    }

    /// Links in topological order: a parent always comes before its children.
    #[must_use]
    pub fn links(&self) -> &[Link] {
        &self.links
    }

    #[must_use]
    pub fn link(&self, id: LinkId) -> &Link {
        &self.links[id.0]
    }

    /// Joints in document order, fixed ones included.
    #[must_use]
    pub fn joints(&self) -> &[Joint] {
        &self.joints
    }

    #[must_use]
    pub fn joint(&self, id: JointId) -> &Joint {
        &self.joints[id.0]
    }

    /// The movable joint at position `dof` of the joint vector.
    #[must_use]
    pub fn dof_joint(&self, dof: usize) -> &Joint {
        &self.joints[self.dofs[dof].0]
    }

    /// Names of the movable joints, in joint-vector order.
    pub fn dof_names(&self) -> impl Iterator<Item = &str> {
        self.dofs.iter().map(|j| self.joints[j.0].name.as_str())
    }

    /// The link or frame called `name`.
    pub fn frame(&self, name: &str) -> Result<LinkId, KinematicsError> {
        self.link_by_name.get(name).copied().ok_or_else(|| KinematicsError::UnknownFrame(name.to_string()))
    }

    #[must_use]
    pub fn root(&self) -> LinkId {
        LinkId(0)
    }

    /// Position of the movable joint `name` in the joint vector.
    pub fn dof_index(&self, name: &str) -> Result<usize, KinematicsError> {
        let id = self.joint_by_name.get(name).ok_or_else(|| KinematicsError::UnknownJoint(name.to_string()))?;
        self.joints[id.0].dof.ok_or_else(|| KinematicsError::FixedJoint(name.to_string()))
    }

    /// (lower, upper) of every movable joint in joint-vector order; ±∞ for continuous joints.
    pub fn limits(&self) -> impl Iterator<Item = (f64, f64)> + '_ {
        self.dofs
            .iter()
            .map(|j| self.joints[j.0].limits.map_or((f64::NEG_INFINITY, f64::INFINITY), |l| (l.lower, l.upper)))
    }

    /// Joint-vector indices of the movable joints between the root and `link`, root first.
    #[must_use]
    pub fn dof_path(&self, link: LinkId) -> &[usize] {
        &self.dof_paths[link.0]
    }

    /// A configuration of zeros, moved inside the limits where zero is outside them.
    #[must_use]
    pub fn reference_configuration(&self) -> Vec<f64> {
        self.limits().map(|(lo, hi)| 0.0f64.clamp(lo, hi)).collect()
    }

    /// Checks a joint vector: right length, every value finite.
    pub fn check_configuration(&self, q: &[f64]) -> Result<(), KinematicsError> {
        if q.len() != self.dofs.len() {
            return Err(KinematicsError::WrongJointCount { expected: self.dofs.len(), got: q.len() });
        }
        if let Some((index, &value)) = q.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(KinematicsError::NonFiniteJoint { index, name: self.dof_joint(index).name.clone(), value });
        }
        Ok(())
    }

    /// The movable joint's motion for value `q` (child frame relative to its origin).
    #[inline]
    pub(crate) fn joint_motion(joint: &Joint, q: f64) -> Isometry3<f64> {
        match joint.kind {
            JointKind::Fixed => Isometry3::identity(),
            JointKind::Revolute | JointKind::Continuous => {
                Isometry3::from_parts(Translation3::identity(), UnitQuaternion::from_axis_angle(&joint.axis, q))
            }
            JointKind::Prismatic => {
                Isometry3::from_parts(Translation3::from(joint.axis.into_inner() * q), UnitQuaternion::identity())
            }
        }
    }
}
