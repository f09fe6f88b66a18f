//! How the operator's hand moves: the commanded hand pose goes towards a goal at a bounded
//! linear and angular speed, as a person moves a haptic device steadily; the finger closure
//! and the thumb's tuck ramp at a bounded rate.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// The commanded pose and closure, moved towards goals step by step.
#[derive(Debug, Clone)]
pub struct Mover {
    pub pose: Isometry3<f64>,
    pub closure: f64,
    /// The thumb between its closure's posture (0) and tucked beside the palm (1).
    pub tuck: f64,
}

impl Mover {
    #[must_use]
    pub fn new(pose: Isometry3<f64>) -> Self {
        Self { pose, closure: 0.0, tuck: 0.0 }
    }

    /// One step of `dt_s` towards `goal`; returns the remaining distance (m) and angle (rad).
    pub fn step(&mut self, goal: &Isometry3<f64>, speed_m_s: f64, turn_rad_s: f64, dt_s: f64) -> (f64, f64) {
        let d: Vector3<f64> = goal.translation.vector - self.pose.translation.vector;
        let dist = d.norm();
        let max = speed_m_s * dt_s;
        let p = if dist <= max { goal.translation.vector } else { self.pose.translation.vector + d * (max / dist) };
        let angle = self.pose.rotation.angle_to(&goal.rotation);
        let max_a = turn_rad_s * dt_s;
        let r: UnitQuaternion<f64> = if angle <= max_a {
            goal.rotation
        } else {
            self.pose.rotation.try_slerp(&goal.rotation, max_a / angle, 1e-9).unwrap_or(goal.rotation)
        };
        self.pose = Isometry3::from_parts(Translation3::from(p), r);
        ((goal.translation.vector - p).norm(), self.pose.rotation.angle_to(&goal.rotation))
    }

    /// One step of the closure towards `goal` at `rate_per_s`; whether it is there.
    pub fn close(&mut self, goal: f64, rate_per_s: f64, dt_s: f64) -> bool {
        ramp(&mut self.closure, goal, rate_per_s * dt_s)
    }

    /// One step of the thumb's tuck towards `goal` at `rate_per_s`; whether it is there.
    pub fn tuck_to(&mut self, goal: f64, rate_per_s: f64, dt_s: f64) -> bool {
        ramp(&mut self.tuck, goal, rate_per_s * dt_s)
    }
}

/// Moves `value` towards `goal` by at most `max`; whether it is there.
fn ramp(value: &mut f64, goal: f64, max: f64) -> bool {
    let d = goal - *value;
    *value = if d.abs() <= max { goal } else { *value + max * d.signum() };
    (*value - goal).abs() < 1e-9
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moves_at_bounded_speed_and_arrives() {
        let mut m = Mover::new(Isometry3::identity());
        let goal = Isometry3::new(Vector3::new(0.1, 0.0, 0.0), Vector3::new(0.0, 0.0, 1.0));
        let (d, _) = m.step(&goal, 0.05, 0.5, 0.1);
        assert!((m.pose.translation.x - 0.005).abs() < 1e-12 && (d - 0.095).abs() < 1e-12);
        assert!((m.pose.rotation.angle() - 0.05).abs() < 1e-9);
        for _ in 0..100 {
            m.step(&goal, 0.05, 0.5, 0.1);
        }
        assert!((m.pose.translation.vector - goal.translation.vector).norm() < 1e-12);
        assert!(m.pose.rotation.angle_to(&goal.rotation) < 1e-9);
        assert!(!m.close(1.0, 2.0, 0.1) && (m.closure - 0.2).abs() < 1e-12);
        assert!(!m.tuck_to(1.0, 4.0, 0.1) && (m.tuck - 0.4).abs() < 1e-12);
        assert!(m.tuck_to(0.0, 4.0, 0.1) && m.tuck == 0.0);
    }
}
