//! Conversions between the contract's geometry messages and `nalgebra`, with validation:
//! a pose from the wire is only usable if every number is finite and the quaternion has a
//! usable norm.

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};

use crate::v1;

/// Why a geometry message from the wire cannot be used.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum GeometryError {
    Missing(&'static str),
    NotFinite(&'static str),
    ZeroQuaternion,
}

impl std::fmt::Display for GeometryError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Missing(what) => write!(f, "{what} is missing"),
            Self::NotFinite(what) => write!(f, "{what} has a non-finite component"),
            Self::ZeroQuaternion => write!(f, "orientation quaternion has (near) zero norm"),
        }
    }
}

impl std::error::Error for GeometryError {}

#[must_use]
pub fn vec3(v: &Vector3<f64>) -> v1::Vector3 {
    v1::Vector3 { x: v.x, y: v.y, z: v.z }
}

#[must_use]
pub fn point3(p: &Point3<f64>) -> v1::Vector3 {
    v1::Vector3 { x: p.x, y: p.y, z: p.z }
}

#[must_use]
pub fn quat(q: &UnitQuaternion<f64>) -> v1::Quaternion {
    v1::Quaternion { x: q.i, y: q.j, z: q.k, w: q.w }
}

#[must_use]
pub fn pose(iso: &Isometry3<f64>) -> v1::Pose {
    v1::Pose { position_m: Some(vec3(&iso.translation.vector)), orientation: Some(quat(&iso.rotation)) }
}

/// A wire vector as nalgebra, rejecting NaN and infinities.
pub fn to_vector3(v: &v1::Vector3, what: &'static str) -> Result<Vector3<f64>, GeometryError> {
    if v.x.is_finite() && v.y.is_finite() && v.z.is_finite() {
        Ok(Vector3::new(v.x, v.y, v.z))
    } else {
        Err(GeometryError::NotFinite(what))
    }
}

/// A wire quaternion as a unit quaternion; rejects non-finite values and norms below 1e-6
/// (a zero quaternion is what an unset field decodes to, so it must never mean identity).
pub fn to_unit_quaternion(q: &v1::Quaternion) -> Result<UnitQuaternion<f64>, GeometryError> {
    if !(q.x.is_finite() && q.y.is_finite() && q.z.is_finite() && q.w.is_finite()) {
        return Err(GeometryError::NotFinite("orientation"));
    }
    let raw = Quaternion::new(q.w, q.x, q.y, q.z);
    if raw.norm() < 1e-6 {
        return Err(GeometryError::ZeroQuaternion);
    }
    Ok(UnitQuaternion::from_quaternion(raw))
}

/// A wire pose as an isometry, validated.
pub fn to_isometry(p: &v1::Pose) -> Result<Isometry3<f64>, GeometryError> {
    let t = to_vector3(p.position_m.as_ref().ok_or(GeometryError::Missing("position"))?, "position")?;
    let r = to_unit_quaternion(p.orientation.as_ref().ok_or(GeometryError::Missing("orientation"))?)?;
    Ok(Isometry3::from_parts(Translation3::from(t), r))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_round_trip() {
        let iso = Isometry3::new(Vector3::new(0.1, -0.2, 0.3), Vector3::new(0.4, 0.1, -0.7));
        let back = to_isometry(&pose(&iso)).expect("valid");
        assert!((back.translation.vector - iso.translation.vector).norm() < 1e-12);
        assert!(back.rotation.angle_to(&iso.rotation) < 1e-12);
    }

    #[test]
    fn rejects_bad_poses() {
        let mut p = pose(&Isometry3::identity());
        p.orientation = Some(v1::Quaternion::default());
        assert_eq!(to_isometry(&p), Err(GeometryError::ZeroQuaternion));
        p.orientation = Some(v1::Quaternion { x: f64::NAN, y: 0.0, z: 0.0, w: 1.0 });
        assert_eq!(to_isometry(&p), Err(GeometryError::NotFinite("orientation")));
        p.orientation = None;
        assert_eq!(to_isometry(&p), Err(GeometryError::Missing("orientation")));
        let mut p = pose(&Isometry3::identity());
        p.position_m = Some(v1::Vector3 { x: f64::INFINITY, y: 0.0, z: 0.0 });
        assert_eq!(to_isometry(&p), Err(GeometryError::NotFinite("position")));
    }
}
