//! Forward kinematics: the pose of every link and frame in the root frame, written into a
//! caller-owned [`Poses`] buffer (allocated once with [`Model::new_poses`], never per call).

use nalgebra::{Isometry3, Matrix3xX, Matrix6xX, Point3, Vector3};

use crate::error::KinematicsError;
use crate::model::{JointKind, LinkId, Model};

/// Poses of all links of one model in its root frame, indexed by [`LinkId`].
#[derive(Debug, Clone)]
pub struct Poses {
    world: Vec<Isometry3<f64>>,
}

impl Poses {
    /// Pose of `link` in the root frame.
    #[must_use]
    #[inline]
    pub fn get(&self, link: LinkId) -> &Isometry3<f64> {
        &self.world[link.0]
    }

    /// Pose of `link` expressed in the frame of `reference`.
    #[must_use]
    pub fn relative(&self, reference: LinkId, link: LinkId) -> Isometry3<f64> {
        self.world[reference.0].inv_mul(&self.world[link.0])
    }

    pub(crate) fn world_mut(&mut self) -> &mut [Isometry3<f64>] {
        &mut self.world
    }

    #[must_use]
    pub fn as_slice(&self) -> &[Isometry3<f64>] {
        &self.world
    }

    #[must_use]
    pub fn len(&self) -> usize {
        self.world.len()
    }

    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.world.is_empty()
    }
}

impl Model {
    /// A pose buffer for this model (all identities).
    #[must_use]
    pub fn new_poses(&self) -> Poses {
        Poses { world: vec![Isometry3::identity(); self.links().len()] }
    }

    /// A Jacobian buffer (6 × dof) for [`Model::jacobian`].
    #[must_use]
    pub fn new_jacobian(&self) -> Matrix6xX<f64> {
        Matrix6xX::zeros(self.dof())
    }

    /// Poses of every link for joint vector `q` (see [`Model::dof_names`] for its order).
    /// Allocates nothing; fails only on a wrong length or a non-finite value.
    pub fn forward_kinematics(&self, q: &[f64], poses: &mut Poses) -> Result<(), KinematicsError> {
        self.check_configuration(q)?;
        if poses.world.len() != self.links().len() {
            return Err(KinematicsError::WrongBufferSize { expected: self.links().len(), got: poses.world.len() });
        }
        self.forward_unchecked(q, &mut poses.world);
        Ok(())
    }

    /// FK without input checks, for callers that validated `q` and the buffer once.
    pub(crate) fn forward_unchecked(&self, q: &[f64], world: &mut [Isometry3<f64>]) {
        world[0] = Isometry3::identity();
        for (i, link) in self.links().iter().enumerate().skip(1) {
            let (Some(parent), Some(jid)) = (link.parent, link.parent_joint) else {
                continue;
            };
            let joint = self.joint(jid);
            let base = world[parent.0] * joint.origin;
            world[i] = match (joint.kind, joint.dof) {
                (JointKind::Fixed, _) | (_, None) => base,
                (_, Some(dof)) => base * Model::joint_motion(joint, q[dof]),
            };
        }
    }

    /// Geometric Jacobian of the origin of `frame`, in the root frame: rows 0–2 map joint
    /// velocities to the linear velocity of the frame origin, rows 3–5 to its angular
    /// velocity. Columns of joints that do not move `frame` are zero. `poses` must come
    /// from [`Model::forward_kinematics`] at the configuration of interest.
    pub fn jacobian(&self, poses: &Poses, frame: LinkId, out: &mut Matrix6xX<f64>) -> Result<(), KinematicsError> {
        if out.ncols() != self.dof() {
            return Err(KinematicsError::WrongBufferSize { expected: self.dof(), got: out.ncols() });
        }
        out.fill(0.0);
        let p = poses.get(frame).translation.vector;
        for &dof in self.dof_path(frame) {
            let (axis, origin, revolute) = self.world_axis(poses, dof);
            if revolute {
                let v = axis.cross(&(p - origin));
                out.fixed_view_mut::<3, 1>(0, dof).copy_from(&v);
                out.fixed_view_mut::<3, 1>(3, dof).copy_from(&axis);
            } else {
                out.fixed_view_mut::<3, 1>(0, dof).copy_from(&axis);
            }
        }
        Ok(())
    }

    /// Jacobian (3 × dof) of a point rigidly attached to `link`, given in the root frame:
    /// how the point's velocity depends on the joint velocities.
    pub fn point_jacobian(
        &self,
        poses: &Poses,
        link: LinkId,
        point: &Point3<f64>,
        out: &mut Matrix3xX<f64>,
    ) -> Result<(), KinematicsError> {
        if out.ncols() != self.dof() {
            return Err(KinematicsError::WrongBufferSize { expected: self.dof(), got: out.ncols() });
        }
        out.fill(0.0);
        for &dof in self.dof_path(link) {
            let (axis, origin, revolute) = self.world_axis(poses, dof);
            let v = if revolute { axis.cross(&(point.coords - origin)) } else { axis };
            out.fixed_view_mut::<3, 1>(0, dof).copy_from(&v);
        }
        Ok(())
    }

    /// World axis and origin of movable joint `dof`, and whether it rotates.
    #[inline]
    pub(crate) fn world_axis(&self, poses: &Poses, dof: usize) -> (Vector3<f64>, Vector3<f64>, bool) {
        let joint = self.dof_joint(dof);
        let child = poses.get(joint.child);
        let axis = child.rotation * joint.axis.into_inner();
        (axis, child.translation.vector, joint.kind != JointKind::Prismatic)
    }
}
