//! What the devices measure and what they are told to render, as plain `Copy` data (the
//! device loop moves them every millisecond and must not allocate).

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};

/// Glove fingers, in the order of every glove array: thumb, index, middle.
pub const GLOVE_FINGERS: [&str; 3] = ["thumb", "index", "middle"];
/// Angles per glove finger: abduction, finger pitch, tip pitch.
pub const ANGLES_PER_FINGER: usize = 3;

/// One reading of the Virtuose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmReading {
    /// Indexed pose: x y z (m), qx qy qz qw.
    pub pose: [f64; 7],
    /// Physical pose of the end effector in the device base frame (same layout).
    pub physical_pose: [f64; 7],
    /// Linear (m/s) and angular (rad/s) velocity.
    pub velocity: [f64; 6],
    pub dead_man: bool,
    pub emergency_stop: bool,
    /// Bit i set = button i pressed.
    pub buttons: u32,
    pub powered: bool,
}

impl Default for ArmReading {
    fn default() -> Self {
        Self {
            pose: IDENTITY_POSE,
            physical_pose: IDENTITY_POSE,
            velocity: [0.0; 6],
            dead_man: false,
            emergency_stop: false,
            buttons: 0,
            powered: false,
        }
    }
}

pub const IDENTITY_POSE: [f64; 7] = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];

/// A pose array as an isometry (the quaternion is normalised; callers validate first).
#[must_use]
pub fn pose_to_isometry(p: &[f64; 7]) -> Isometry3<f64> {
    let q = UnitQuaternion::from_quaternion(Quaternion::new(p[6], p[3], p[4], p[5]));
    Isometry3::from_parts(Translation3::new(p[0], p[1], p[2]), q)
}

#[must_use]
pub fn isometry_to_pose(iso: &Isometry3<f64>) -> [f64; 7] {
    let t = iso.translation.vector;
    let q = iso.rotation;
    [t.x, t.y, t.z, q.i, q.j, q.k, q.w]
}

/// One reading of the glove: per finger its angles, and whether it answered.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GloveReading {
    pub angles_rad: [[f64; ANGLES_PER_FINGER]; 3],
    pub finger_ok: [bool; 3],
}

/// What the devices should render: a wrench on the Virtuose (force N, torque N·m, in the
/// device base frame) and one force per glove finger (N, positive resists closing).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ForceSetpoint {
    pub wrench: [f64; 6],
    pub finger_forces_n: [f64; 3],
}

impl ForceSetpoint {
    pub const ZERO: Self = Self { wrench: [0.0; 6], finger_forces_n: [0.0; 3] };
}

/// Limits that every reading is checked against before anything uses it.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReadingLimits {
    /// A position farther than this from the device origin is a broken reading (m).
    pub max_position_m: f64,
    /// A quaternion whose norm is off by more than this is a broken reading.
    pub quaternion_norm_tolerance: f64,
    pub max_linear_speed_m_s: f64,
    pub max_angular_speed_rad_s: f64,
    /// Glove angles outside ± this are broken readings (rad).
    pub max_glove_angle_rad: f64,
}

impl Default for ReadingLimits {
    fn default() -> Self {
        Self {
            max_position_m: 1.5,
            quaternion_norm_tolerance: 0.1,
            max_linear_speed_m_s: 5.0,
            max_angular_speed_rad_s: 20.0,
            max_glove_angle_rad: std::f64::consts::PI,
        }
    }
}

impl ReadingLimits {
    /// Why an arm reading cannot be used, if it cannot.
    #[must_use]
    pub fn check_arm(&self, r: &ArmReading) -> Option<String> {
        for (name, pose) in [("pose", &r.pose), ("physical pose", &r.physical_pose)] {
            if pose.iter().any(|v| !v.is_finite()) {
                return Some(format!("{name} is not finite: {pose:?}"));
            }
            let p = Vector3::new(pose[0], pose[1], pose[2]);
            if p.norm() > self.max_position_m {
                return Some(format!(
                    "{name} position {:.3} m from the origin exceeds {} m",
                    p.norm(),
                    self.max_position_m
                ));
            }
            let qn = (pose[3] * pose[3] + pose[4] * pose[4] + pose[5] * pose[5] + pose[6] * pose[6]).sqrt();
            if (qn - 1.0).abs() > self.quaternion_norm_tolerance {
                return Some(format!("{name} quaternion norm {qn:.3} is not 1"));
            }
        }
        if r.velocity.iter().any(|v| !v.is_finite()) {
            return Some(format!("velocity is not finite: {:?}", r.velocity));
        }
        let lin = Vector3::new(r.velocity[0], r.velocity[1], r.velocity[2]).norm();
        let ang = Vector3::new(r.velocity[3], r.velocity[4], r.velocity[5]).norm();
        if lin > self.max_linear_speed_m_s {
            return Some(format!("linear speed {lin:.2} m/s exceeds {} m/s", self.max_linear_speed_m_s));
        }
        if ang > self.max_angular_speed_rad_s {
            return Some(format!("angular speed {ang:.2} rad/s exceeds {} rad/s", self.max_angular_speed_rad_s));
        }
        None
    }

    /// Why one finger's angles cannot be used, if they cannot.
    #[must_use]
    pub fn check_finger(&self, angles: &[f64; ANGLES_PER_FINGER]) -> Option<String> {
        if angles.iter().any(|a| !a.is_finite()) {
            return Some(format!("angles are not finite: {angles:?}"));
        }
        if angles.iter().any(|a| a.abs() > self.max_glove_angle_rad) {
            return Some(format!("angles {angles:?} exceed ±{} rad", self.max_glove_angle_rad));
        }
        None
    }
}

/// Scales `v` so that its norm is at most `limit`; a non-finite vector becomes zero.
pub fn clamp_norm(v: &mut [f64], limit: f64) -> bool {
    let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
    if !norm.is_finite() {
        v.iter_mut().for_each(|x| *x = 0.0);
        return true;
    }
    if norm > limit {
        let k = limit.max(0.0) / norm;
        v.iter_mut().for_each(|x| *x *= k);
        return true;
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_reject_broken_readings() {
        let l = ReadingLimits::default();
        let good = ArmReading::default();
        assert_eq!(l.check_arm(&good), None);
        let mut r = good;
        r.pose[0] = f64::NAN;
        assert!(l.check_arm(&r).is_some_and(|m| m.contains("not finite")));
        let mut r = good;
        r.physical_pose[2] = 1.0e3;
        assert!(l.check_arm(&r).is_some_and(|m| m.contains("exceeds")));
        let mut r = good;
        r.pose[6] = 0.0;
        assert!(l.check_arm(&r).is_some_and(|m| m.contains("quaternion")));
        let mut r = good;
        r.velocity[0] = 50.0;
        assert!(l.check_arm(&r).is_some());
        assert!(l.check_finger(&[0.0, f64::INFINITY, 0.0]).is_some());
        assert!(l.check_finger(&[0.0, 4.0, 0.0]).is_some());
        assert_eq!(l.check_finger(&[0.1, 1.0, 0.5]), None);
    }

    #[test]
    fn clamp_norm_scales_and_zeroes() {
        let mut f = [30.0, 40.0, 0.0];
        assert!(clamp_norm(&mut f, 10.0));
        assert!((f[0] - 6.0).abs() < 1e-12 && (f[1] - 8.0).abs() < 1e-12);
        let mut g = [f64::NAN, 1.0, 0.0];
        assert!(clamp_norm(&mut g, 10.0));
        assert_eq!(g, [0.0; 3]);
    }

    #[test]
    fn pose_round_trip() {
        let iso = Isometry3::new(Vector3::new(0.1, 0.2, -0.3), Vector3::new(0.2, -0.1, 0.5));
        let back = pose_to_isometry(&isometry_to_pose(&iso));
        assert!((back.translation.vector - iso.translation.vector).norm() < 1e-12);
        assert!(back.rotation.angle_to(&iso.rotation) < 1e-12);
    }
}
