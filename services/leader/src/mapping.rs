//! Operator mapping: from the Virtuose's pose to the follower's target hand pose.
//!
//! `target = offset ∘ (R · s · p_leader , R · q_leader · R_tool)` where `R` is the calibrated
//! rotation from the leader's base frame to the follower's, `s` the motion scaling, and
//! `offset` the clutch offset. While the clutch button is held the follower's target stays
//! where it is and the leader moves freely (indexing); on release the offset is recomputed so
//! that the target continues from where it stopped, without a jump. The target is clamped to
//! the workspace box: the follower's target never leaves it.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MappingConfig {
    /// Follower metres per leader metre.
    pub scale: f64,
    /// Rotation from the leader's base frame to the follower's base frame, as roll, pitch,
    /// yaw (rad): the calibration of the two sites' frames.
    pub leader_to_follower_rpy_rad: [f64; 3],
    /// Rotation of the follower's hand frame relative to the mapped handle frame (rpy, rad).
    pub tool_rpy_rad: [f64; 3],
    /// Where the follower's target starts (follower base frame, m) when the leader is at its
    /// origin, before any clutching.
    pub home_m: [f64; 3],
    /// The follower's workspace box (follower base frame, m): the virtual fixture.
    pub workspace_min_m: [f64; 3],
    pub workspace_max_m: [f64; 3],
    /// Bit of the button mask that clutches (indexing).
    pub clutch_button: u32,
}

impl Default for MappingConfig {
    fn default() -> Self {
        Self {
            scale: 1.0,
            leader_to_follower_rpy_rad: [0.0, 0.0, 0.0],
            tool_rpy_rad: [0.0, 0.0, 0.0],
            home_m: [0.45, 0.0, 0.30],
            workspace_min_m: [0.20, -0.35, 0.05],
            workspace_max_m: [0.70, 0.35, 0.55],
            clutch_button: 0,
        }
    }
}

impl MappingConfig {
    #[must_use]
    pub fn rotation(&self) -> UnitQuaternion<f64> {
        let [r, p, y] = self.leader_to_follower_rpy_rad;
        UnitQuaternion::from_euler_angles(r, p, y)
    }

    #[must_use]
    pub fn tool_rotation(&self) -> UnitQuaternion<f64> {
        let [r, p, y] = self.tool_rpy_rad;
        UnitQuaternion::from_euler_angles(r, p, y)
    }

    /// Checks the numbers that would make the mapping meaningless.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.scale.is_finite() && self.scale > 0.0) {
            return Err(format!("scale {} must be positive", self.scale));
        }
        for i in 0..3 {
            let (lo, hi) = (self.workspace_min_m[i], self.workspace_max_m[i]);
            if !lo.is_finite() || !hi.is_finite() || lo >= hi {
                return Err(format!(
                    "workspace box axis {i}: min {} ≥ max {}",
                    self.workspace_min_m[i], self.workspace_max_m[i]
                ));
            }
        }
        Ok(())
    }
}

/// The follower's target, and what happened to it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    pub pose: Isometry3<f64>,
    /// The unclamped target was outside the box.
    pub clamped: bool,
    pub clutching: bool,
}

/// The mapping with its clutch state.
#[derive(Debug, Clone)]
pub struct OperatorMapping {
    cfg: MappingConfig,
    rotation: UnitQuaternion<f64>,
    tool: UnitQuaternion<f64>,
    /// Added to the mapped leader position (follower frame, m).
    offset_m: Vector3<f64>,
    /// Orientation offset applied on the left of the mapped orientation.
    offset_rot: UnitQuaternion<f64>,
    clutching: bool,
    last_target: Option<Isometry3<f64>>,
}

impl OperatorMapping {
    pub fn new(cfg: MappingConfig) -> Result<Self, String> {
        cfg.validate()?;
        let rotation = cfg.rotation();
        let tool = cfg.tool_rotation();
        let offset_m = Vector3::from(cfg.home_m);
        Ok(Self {
            cfg,
            rotation,
            tool,
            offset_m,
            offset_rot: UnitQuaternion::identity(),
            clutching: false,
            last_target: None,
        })
    }

    #[must_use]
    pub fn config(&self) -> &MappingConfig {
        &self.cfg
    }

    fn mapped(&self, leader: &Isometry3<f64>) -> (Vector3<f64>, UnitQuaternion<f64>) {
        let p = self.rotation * (leader.translation.vector * self.cfg.scale);
        let q = self.rotation * leader.rotation * self.rotation.inverse() * self.tool;
        (p, q)
    }

    /// The unclamped target of a leader pose (follower frame), with the current offsets.
    #[must_use]
    pub fn raw_target(&self, leader: &Isometry3<f64>) -> Isometry3<f64> {
        let (p, q) = self.mapped(leader);
        Isometry3::from_parts(Translation3::from(p + self.offset_m), self.offset_rot * q)
    }

    /// Clamps a follower-frame point into the box.
    #[must_use]
    pub fn clamp(&self, p: &Vector3<f64>) -> Vector3<f64> {
        Vector3::from_fn(|i, _| p[i].clamp(self.cfg.workspace_min_m[i], self.cfg.workspace_max_m[i]))
    }

    /// One step: the leader's pose and whether the clutch button is pressed.
    pub fn update(&mut self, leader: &Isometry3<f64>, clutch: bool) -> Target {
        if clutch {
            self.clutching = true;
            let pose = self.last_target.unwrap_or_else(|| self.clamped(leader).0);
            self.last_target = Some(pose);
            return Target { pose, clamped: false, clutching: true };
        }
        if self.clutching {
            // Re-anchor: the target continues from where it was held.
            self.clutching = false;
            if let Some(held) = self.last_target {
                let (p, q) = self.mapped(leader);
                self.offset_m = held.translation.vector - p;
                self.offset_rot = held.rotation * q.inverse();
            }
        }
        let (pose, clamped) = self.clamped(leader);
        self.last_target = Some(pose);
        Target { pose, clamped, clutching: false }
    }

    fn clamped(&self, leader: &Isometry3<f64>) -> (Isometry3<f64>, bool) {
        let raw = self.raw_target(leader);
        let p = self.clamp(&raw.translation.vector);
        let clamped = (p - raw.translation.vector).norm() > 0.0;
        (Isometry3::from_parts(Translation3::from(p), raw.rotation), clamped)
    }

    /// How far the leader is past the box, in the leader's frame (m): the vector from the
    /// nearest leader position whose target is inside the box to the leader's position.
    #[must_use]
    pub fn leader_penetration(&self, leader: &Isometry3<f64>) -> Vector3<f64> {
        let raw = self.raw_target(leader).translation.vector;
        let outside = raw - self.clamp(&raw);
        self.rotation.inverse() * outside / self.cfg.scale
    }

    /// The clutch is held: the follower's target is frozen, so no wall pushes the leader.
    #[must_use]
    pub fn clutching(&self) -> bool {
        self.clutching
    }

    /// Whether a follower-frame point is inside the box (inclusive).
    #[must_use]
    pub fn inside(&self, p: &Point3<f64>) -> bool {
        (0..3).all(|i| p[i] >= self.cfg.workspace_min_m[i] - 1e-12 && p[i] <= self.cfg.workspace_max_m[i] + 1e-12)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mapping(scale: f64, yaw: f64) -> OperatorMapping {
        OperatorMapping::new(MappingConfig {
            scale,
            leader_to_follower_rpy_rad: [0.0, 0.0, yaw],
            ..MappingConfig::default()
        })
        .expect("valid")
    }

    #[test]
    fn scales_and_rotates() {
        let mut m = mapping(2.0, std::f64::consts::FRAC_PI_2);
        let t = m.update(&Isometry3::translation(0.05, 0.0, 0.0), false);
        // +x on the leader, rotated 90° about z, scaled ×2 → +0.1 m along y of the follower.
        let home = Vector3::from(MappingConfig::default().home_m);
        assert!((t.pose.translation.vector - home - Vector3::new(0.0, 0.1, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn clutch_holds_the_target_and_continues_without_a_jump() {
        let mut m = mapping(1.0, 0.0);
        let a = m.update(&Isometry3::translation(0.05, 0.0, 0.0), false).pose;
        let held = m.update(&Isometry3::translation(-0.10, 0.0, 0.0), true);
        assert!(held.clutching);
        assert_eq!(held.pose, a);
        let after = m.update(&Isometry3::translation(-0.10, 0.0, 0.0), false).pose;
        assert!((after.translation.vector - a.translation.vector).norm() < 1e-12);
        let moved = m.update(&Isometry3::translation(-0.08, 0.0, 0.0), false).pose;
        assert!((moved.translation.vector - a.translation.vector - Vector3::new(0.02, 0.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn the_target_never_leaves_the_box() {
        let mut m = mapping(1.5, 0.3);
        for i in 0..2000 {
            let s = i as f64 * 0.01;
            let leader = Isometry3::translation(0.6 * s.sin(), 0.7 * (1.3 * s).cos(), 0.5 * (0.7 * s).sin());
            let t = m.update(&leader, i % 300 < 20);
            assert!(m.inside(&t.pose.translation.vector.into()), "{:?}", t.pose.translation);
        }
    }

    #[test]
    fn penetration_is_measured_in_the_leader_frame() {
        let m = mapping(2.0, 0.0);
        let max_x = MappingConfig::default().workspace_max_m[0];
        let home_x = MappingConfig::default().home_m[0];
        // The leader position whose target is on the +x wall, then 2 cm (leader) past it.
        let wall = (max_x - home_x) / 2.0;
        let pen = m.leader_penetration(&Isometry3::translation(wall + 0.02, 0.0, 0.0));
        assert!((pen - Vector3::new(0.02, 0.0, 0.0)).norm() < 1e-12, "{pen:?}");
        assert_eq!(m.leader_penetration(&Isometry3::translation(wall - 0.01, 0.0, 0.0)), Vector3::zeros());
    }
}
