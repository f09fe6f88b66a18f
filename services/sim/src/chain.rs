//! A serial chain read from the URDF (root → one link), its forward kinematics in `f64`, and a
//! damped-least-squares inverse kinematics. The twin uses it to place the arm for scripted
//! scenarios (the grasp of the acceptance tests, `teleop sim`'s demonstration); the system's
//! own IK lives in the kinematics crate and never depends on this.

use nalgebra::{Isometry3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};

use crate::error::SimError;

#[derive(Debug, Clone)]
struct ChainJoint {
    origin: Isometry3<f64>,
    /// Unit axis for a revolute joint; `None` for a fixed one.
    axis: Option<Vector3<f64>>,
}

/// The chain from the URDF's root to `tip`.
#[derive(Debug, Clone)]
pub struct Chain {
    joints: Vec<ChainJoint>,
    pub movable: Vec<String>,
}

impl Chain {
    pub fn new(urdf: &urdf_rs::Robot, tip: &str) -> Result<Chain, SimError> {
        let mut joints = Vec::new();
        let mut movable = Vec::new();
        let mut link = tip.to_owned();
        let mut guard = 0;
        while let Some(j) = urdf.joints.iter().find(|j| j.child.link == link) {
            guard += 1;
            if guard > urdf.joints.len() {
                return Err(SimError::Urdf("cycle in the joint tree".into()));
            }
            let [x, y, z] = j.origin.xyz.0;
            let [r, p, yaw] = j.origin.rpy.0;
            let origin =
                Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_euler_angles(r, p, yaw));
            let axis = match j.joint_type {
                urdf_rs::JointType::Fixed => None,
                urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => {
                    movable.push(j.name.clone());
                    Some(Vector3::from(j.axis.xyz.0).normalize())
                }
                ref t => {
                    return Err(SimError::Urdf(format!("joint {} of type {t:?} in the chain", j.name)));
                }
            };
            joints.push(ChainJoint { origin, axis });
            link.clone_from(&j.parent.link);
        }
        if joints.is_empty() && !urdf.links.iter().any(|l| l.name == tip) {
            return Err(SimError::Urdf(format!("link {tip} not found")));
        }
        joints.reverse();
        movable.reverse();
        Ok(Chain { joints, movable })
    }

    /// Pose of the tip in the root frame for the movable joints' angles `q`.
    #[must_use]
    pub fn forward(&self, q: &[f64]) -> Isometry3<f64> {
        let mut pose = Isometry3::identity();
        let mut k = 0;
        for j in &self.joints {
            pose *= j.origin;
            if let Some(axis) = j.axis {
                let angle = q.get(k).copied().unwrap_or(0.0);
                pose *= UnitQuaternion::from_scaled_axis(axis * angle);
                k += 1;
            }
        }
        pose
    }

    /// Joint angles that put the tip at `target`, starting from `q0` (damped least squares,
    /// numeric Jacobian). `None` when the residual stays above 0.5 mm / 0.5 mrad.
    #[must_use]
    pub fn inverse(&self, target: &Isometry3<f64>, q0: &[f64]) -> Option<Vec<f64>> {
        let n = self.movable.len();
        let mut q: Vec<f64> = q0.iter().copied().chain(std::iter::repeat(0.0)).take(n).collect();
        let error = |q: &[f64]| -> Vector6<f64> {
            let p = self.forward(q);
            let dp = target.translation.vector - p.translation.vector;
            let dr = (target.rotation * p.rotation.inverse()).scaled_axis();
            Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
        };
        for _ in 0..300 {
            let e = error(&q);
            if e.fixed_rows::<3>(0).norm() < 5e-4 && e.fixed_rows::<3>(3).norm() < 5e-4 {
                return Some(q);
            }
            let mut jac = nalgebra::DMatrix::<f64>::zeros(6, n);
            let h = 1e-6;
            for i in 0..n {
                let mut qp = q.clone();
                qp[i] += h;
                let col = (e - error(&qp)) / h;
                jac.set_column(i, &col);
            }
            let jjt: Matrix6<f64> =
                (&jac * jac.transpose()).fixed_view::<6, 6>(0, 0).into_owned() + Matrix6::identity() * 1e-4;
            let step = jjt.lu().solve(&e)?;
            let dq = jac.transpose() * step;
            let scale = (0.3 / dq.amax()).min(1.0);
            for i in 0..n {
                q[i] += scale * dq[i];
            }
        }
        let e = error(&q);
        (e.fixed_rows::<3>(0).norm() < 5e-4 && e.fixed_rows::<3>(3).norm() < 5e-4).then_some(q)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn urdf() -> Option<urdf_rs::Robot> {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../urdf/ur5_allegro.urdf");
        urdf_rs::read_file(path).ok()
    }

    #[test]
    fn forward_matches_the_ur5_dh_reach_and_inverse_finds_it_back() {
        let Some(u) = urdf() else { panic!("urdf/ur5_allegro.urdf missing") };
        let chain = Chain::new(&u, "tool0").expect("chain");
        assert_eq!(chain.movable.len(), 6);
        // All zeros: the arm stretched along the base's −x (a2 + a3 = 0.81725 m).
        let p = chain.forward(&[0.0; 6]);
        assert!((p.translation.vector.x.abs() - 0.81725).abs() < 1e-6, "{p}");
        let q = [0.3, -1.2, 1.5, -1.9, -1.57, 0.4];
        let target = chain.forward(&q);
        let sol = chain.inverse(&target, &[0.2, -1.0, 1.3, -1.7, -1.5, 0.2]).expect("solves");
        let back = chain.forward(&sol);
        assert!((back.translation.vector - target.translation.vector).norm() < 1e-3);
    }
}
