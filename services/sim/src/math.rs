//! The boundary between rapier's single-precision glam types and the rest of the workspace's
//! nalgebra `f64` types. The twin's public API speaks nalgebra only; glam stays inside.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use rapier3d::math::{Pose, Rotation, Vector};

#[must_use]
pub fn vec_to_na(v: Vector) -> Vector3<f64> {
    Vector3::new(f64::from(v.x), f64::from(v.y), f64::from(v.z))
}

#[must_use]
#[allow(clippy::cast_possible_truncation)]
pub fn vec_from_na(v: &Vector3<f64>) -> Vector {
    Vector::new(v.x as f32, v.y as f32, v.z as f32)
}

#[must_use]
pub fn rot_to_na(q: Rotation) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(Quaternion::new(f64::from(q.w), f64::from(q.x), f64::from(q.y), f64::from(q.z)))
}

#[must_use]
#[allow(clippy::cast_possible_truncation)]
pub fn rot_from_na(q: &UnitQuaternion<f64>) -> Rotation {
    Rotation::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32).normalize()
}

#[must_use]
pub fn pose_to_na(p: &Pose) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::from(vec_to_na(p.translation)), rot_to_na(p.rotation))
}

#[must_use]
pub fn pose_from_na(p: &Isometry3<f64>) -> Pose {
    Pose::from_parts(vec_from_na(&p.translation.vector), rot_from_na(&p.rotation))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_keeps_the_pose() {
        let p = Isometry3::new(Vector3::new(0.3, -0.2, 0.9), Vector3::new(0.4, -1.1, 2.0));
        let back = pose_to_na(&pose_from_na(&p));
        assert!((back.translation.vector - p.translation.vector).norm() < 1e-6);
        assert!(back.rotation.angle_to(&p.rotation) < 1e-6);
        let v = Vector3::new(1.0, 2.0, 3.0);
        assert!((back * v - p * v).norm() < 1e-5);
    }
}
