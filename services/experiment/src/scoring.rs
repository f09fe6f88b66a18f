//! Scoring of one trial from the final pose of the box (the twin's ground truth, or for real
//! hardware the pose entered after the trial): the paper's position error d between the placed
//! footprint's centre and the target's (cm), the orientation error α between their long axes
//! (deg, modulo the footprint's 180° symmetry), the completion time of phase 3 (s), and
//! failure when the box is not placed in its original configuration (toppled, dropped, not
//! released, or out of time).

use nalgebra::{Isometry3, Vector3};
use teleop_msgs::v1;
use teleop_sim::ObjectConfig;
use teleop_sim::scene::BOX_SIZE_M;

/// Thresholds of the scorer.
#[derive(Debug, Clone, PartialEq)]
pub struct ScoringConfig {
    /// A box whose up axis leans more than this from the vertical is toppled (deg).
    pub toppled_tilt_deg: f64,
    /// A box whose centre is farther than this from its resting height on the table does
    /// not rest on the table (m).
    pub resting_height_tolerance_m: f64,
}

impl Default for ScoringConfig {
    fn default() -> Self {
        Self {
            // A box standing on an edge is tilted by at least ~30°; one lying flat by < 5°.
            toppled_tilt_deg: 20.0,
            resting_height_tolerance_m: 0.015,
        }
    }
}

/// Why a trial failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Failure {
    Toppled,
    Dropped,
    NotReleased,
    Timeout,
    Aborted,
}

impl Failure {
    #[must_use]
    pub fn to_wire(self) -> v1::FailureReason {
        match self {
            Failure::Toppled => v1::FailureReason::Toppled,
            Failure::Dropped => v1::FailureReason::Dropped,
            Failure::NotReleased => v1::FailureReason::NotReleased,
            Failure::Timeout => v1::FailureReason::Timeout,
            Failure::Aborted => v1::FailureReason::Aborted,
        }
    }

    /// The name in the trials file's `failure_reason` column.
    #[must_use]
    pub fn as_str(self) -> &'static str {
        match self {
            Failure::Toppled => "toppled",
            Failure::Dropped => "dropped",
            Failure::NotReleased => "not_released",
            Failure::Timeout => "timeout",
            Failure::Aborted => "aborted",
        }
    }
}

/// What the scorer needs to know about the end of a trial.
#[derive(Debug, Clone)]
pub struct PlacedState {
    pub object: ObjectConfig,
    /// The box's pose when the trial started (its original configuration).
    pub start_pose: Isometry3<f64>,
    /// The box's pose when the trial ended.
    pub final_pose: Isometry3<f64>,
    /// The target marker: pose of its footprint centre on the table (z = table top).
    pub target_pose: Isometry3<f64>,
    /// The marker's footprint along its own x and y (m).
    pub target_footprint_m: [f64; 2],
    /// Phase 3 time until the box was released at rest; `None` when it never was.
    pub completion_time_s: Option<f64>,
    /// Length of phase 3 (the paper: 120 s).
    pub time_limit_s: f64,
    /// Whether the hand still touched the box at the end.
    pub held_at_end: bool,
    /// Whether the protocol saw the box fall away from the hand.
    pub fell: bool,
    /// The operator (or an assistant) aborted the trial.
    pub aborted: bool,
}

/// The scores of one trial.
#[derive(Debug, Clone, PartialEq)]
pub struct Score {
    pub success: bool,
    pub failure: Option<Failure>,
    pub position_error_cm: f64,
    pub orientation_error_deg: f64,
    pub completion_time_s: Option<f64>,
    /// Footprint centre and long-axis yaw in the target's frame (cm, deg in (-90, 90]).
    pub placed_dx_cm: f64,
    pub placed_dy_cm: f64,
    pub placed_yaw_deg: f64,
    /// Lean of the box's original up axis from the vertical, either way up (deg).
    pub tilt_deg: f64,
    pub detail: String,
}

impl Score {
    /// The wire form (estimate fields are filled by the protocol).
    #[must_use]
    pub fn to_wire(&self) -> v1::TrialResult {
        v1::TrialResult {
            success: self.success,
            position_error_cm: self.position_error_cm,
            orientation_error_deg: self.orientation_error_deg,
            completion_time_s: self.completion_time_s.unwrap_or(0.0),
            failure: self.failure.map_or(v1::FailureReason::None, Failure::to_wire) as i32,
            placed_dx_cm: self.placed_dx_cm,
            placed_dy_cm: self.placed_dy_cm,
            placed_yaw_deg: self.placed_yaw_deg,
            tilt_deg: self.tilt_deg,
            detail: self.detail.clone(),
            ..v1::TrialResult::default()
        }
    }
}

/// The box's own axis that points up in its configuration, and the longer of the other two
/// (the footprint's long axis), as indices into x, y, z of the box.
#[must_use]
pub fn configuration_axes(start_pose: &Isometry3<f64>) -> (usize, usize) {
    let r = start_pose.rotation.to_rotation_matrix();
    let up = (0..3).max_by(|&a, &b| r.matrix()[(2, a)].abs().total_cmp(&r.matrix()[(2, b)].abs())).unwrap_or(2);
    let long = (0..3).filter(|&i| i != up).max_by(|&a, &b| BOX_SIZE_M[a].total_cmp(&BOX_SIZE_M[b])).unwrap_or(0);
    (up, long)
}

/// Wraps an angle to (-90°, 90°]: a rectangle's long axis is the same line after a half turn.
#[must_use]
pub fn wrap_half_turn_deg(a: f64) -> f64 {
    let mut w = a.rem_euclid(180.0);
    if w > 90.0 {
        w -= 180.0;
    }
    w
}

fn yaw_of(v: &Vector3<f64>) -> f64 {
    v.y.atan2(v.x).to_degrees()
}

/// Scores one trial.
#[must_use]
pub fn score(state: &PlacedState, config: &ScoringConfig) -> Score {
    let (up, long) = configuration_axes(&state.start_pose);
    let axis = |i: usize| {
        let mut e = Vector3::zeros();
        e[i] = 1.0;
        e
    };
    let up_now = state.final_pose.rotation * axis(up);
    // Either way up: the box upside down still stands on the same pair of faces.
    let tilt_deg = up_now.z.abs().clamp(0.0, 1.0).acos().to_degrees();

    // Footprint centre and long axis in the target's frame.
    let in_target = state.target_pose.inverse() * state.final_pose;
    let centre = in_target.translation.vector;
    let long_now = in_target.rotation * axis(long);
    let target_long =
        if state.target_footprint_m[0] >= state.target_footprint_m[1] { Vector3::x() } else { Vector3::y() };
    let placed_yaw_deg = wrap_half_turn_deg(yaw_of(&long_now) - yaw_of(&target_long));
    let position_error_cm = 100.0 * centre.xy().norm();
    let orientation_error_deg = placed_yaw_deg.abs();

    let resting_z = 0.5 * BOX_SIZE_M[up];
    let height_off_m = centre.z - resting_z;

    let failure = if state.aborted {
        Some((Failure::Aborted, "aborted".to_owned()))
    } else if let Some(t) = state.completion_time_s.filter(|t| *t > state.time_limit_s) {
        Some((Failure::Timeout, format!("released after {t:.1} s, past the {:.0} s limit", state.time_limit_s)))
    } else if state.completion_time_s.is_none() {
        if state.held_at_end {
            Some((Failure::NotReleased, format!("still held when the {:.0} s ran out", state.time_limit_s)))
        } else {
            Some((Failure::Timeout, format!("not placed within {:.0} s", state.time_limit_s)))
        }
    } else if state.held_at_end {
        Some((Failure::NotReleased, "still held at the end".to_owned()))
    } else if state.fell {
        Some((Failure::Dropped, "fell from the hand".to_owned()))
    } else if tilt_deg > config.toppled_tilt_deg {
        Some((
            Failure::Toppled,
            format!("up axis {tilt_deg:.1}° from the vertical (limit {:.0}°)", config.toppled_tilt_deg),
        ))
    } else if height_off_m.abs() > config.resting_height_tolerance_m {
        Some((
            Failure::Dropped,
            format!("not resting on the table: centre {:.1} cm from its resting height", 100.0 * height_off_m),
        ))
    } else {
        None
    };
    let (failure, detail) = match failure {
        Some((f, d)) => (Some(f), d),
        None => (None, format!("placed: d = {position_error_cm:.2} cm, α = {orientation_error_deg:.2}°")),
    };
    Score {
        success: failure.is_none(),
        failure,
        position_error_cm,
        orientation_error_deg,
        completion_time_s: state.completion_time_s,
        placed_dx_cm: 100.0 * centre.x,
        placed_dy_cm: 100.0 * centre.y,
        placed_yaw_deg,
        tilt_deg,
        detail,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};
    use teleop_sim::SceneLayout;
    use teleop_sim::scene::Scene;

    /// The scene's start and target, and a placed state with the box exactly on the marker.
    fn exact(object: ObjectConfig) -> PlacedState {
        let scene = Scene::build(object, &SceneLayout::default());
        let half_z = object.world_half_extent_m().z;
        let final_pose = Isometry3::from_parts(
            Translation3::from(scene.target_pose.translation.vector + Vector3::new(0.0, 0.0, half_z)),
            scene.box_start.rotation,
        );
        PlacedState {
            object,
            start_pose: scene.box_start,
            final_pose,
            target_pose: scene.target_pose,
            target_footprint_m: scene.target_footprint_m,
            completion_time_s: Some(17.5),
            time_limit_s: 120.0,
            held_at_end: false,
            fell: false,
            aborted: false,
        }
    }

    fn shifted(mut s: PlacedState, dx: f64, dy: f64) -> PlacedState {
        s.final_pose.translation.vector += Vector3::new(dx, dy, 0.0);
        s
    }

    fn yawed(mut s: PlacedState, deg: f64) -> PlacedState {
        s.final_pose.rotation =
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), deg.to_radians()) * s.final_pose.rotation;
        s
    }

    #[test]
    fn an_exact_placement_scores_zero() {
        for o in ObjectConfig::ALL {
            let s = score(&exact(o), &ScoringConfig::default());
            assert!(s.success, "{o}: {s:?}");
            assert!(s.position_error_cm < 1e-9 && s.orientation_error_deg < 1e-9, "{s:?}");
            assert!(s.tilt_deg < 1e-6);
            assert_eq!(s.completion_time_s, Some(17.5));
        }
    }

    #[test]
    fn a_shift_is_the_position_error_in_cm() {
        for o in ObjectConfig::ALL {
            let s = score(&shifted(exact(o), 0.03, -0.04), &ScoringConfig::default());
            assert!(s.success);
            assert!((s.position_error_cm - 5.0).abs() < 1e-9, "{s:?}");
            assert!((s.placed_dx_cm - 3.0).abs() < 1e-9 && (s.placed_dy_cm + 4.0).abs() < 1e-9);
            assert!(s.orientation_error_deg < 1e-9);
        }
    }

    #[test]
    fn a_yaw_is_the_orientation_error_modulo_the_half_turn() {
        let cfg = ScoringConfig::default();
        for o in ObjectConfig::ALL {
            let s = score(&yawed(exact(o), 7.0), &cfg);
            assert!((s.orientation_error_deg - 7.0).abs() < 1e-9, "{o}: {s:?}");
            assert!((s.placed_yaw_deg - 7.0).abs() < 1e-9);
            let s = score(&yawed(exact(o), -12.0), &cfg);
            assert!((s.orientation_error_deg - 12.0).abs() < 1e-9);
            assert!((s.placed_yaw_deg + 12.0).abs() < 1e-9);
            // Half a turn is the same footprint: no error.
            let s = score(&yawed(exact(o), 180.0), &cfg);
            assert!(s.success && s.orientation_error_deg < 1e-9, "{o}: {s:?}");
            // 175° is 5° off the other way.
            let s = score(&yawed(exact(o), 175.0), &cfg);
            assert!((s.orientation_error_deg - 5.0).abs() < 1e-9, "{s:?}");
            // A quarter turn is the worst.
            let s = score(&yawed(exact(o), 90.0), &cfg);
            assert!((s.orientation_error_deg - 90.0).abs() < 1e-9);
        }
    }

    #[test]
    fn the_box_upside_down_is_still_in_its_configuration() {
        for o in ObjectConfig::ALL {
            let mut s = exact(o);
            // A half turn about the footprint's long axis: the same faces top and bottom.
            let (_, long) = configuration_axes(&s.start_pose);
            let mut e = Vector3::zeros();
            e[long] = 1.0;
            let world_long = nalgebra::Unit::new_normalize(s.final_pose.rotation * e);
            s.final_pose.rotation =
                UnitQuaternion::from_axis_angle(&world_long, std::f64::consts::PI) * s.final_pose.rotation;
            let r = score(&s, &ScoringConfig::default());
            assert!(r.success && r.orientation_error_deg < 1e-6, "{o}: {r:?}");
        }
    }

    #[test]
    fn a_toppled_box_fails() {
        for o in ObjectConfig::ALL {
            let mut s = exact(o);
            // On its side: a quarter turn about the world x axis, resting on another face.
            s.final_pose.rotation = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2)
                * s.final_pose.rotation;
            let r = score(&s, &ScoringConfig::default());
            assert!(!r.success, "{o}: {r:?}");
            assert_eq!(r.failure, Some(Failure::Toppled));
            assert!((r.tilt_deg - 90.0).abs() < 1e-6);
            // Leaning 10° is still standing.
            let mut s = exact(o);
            s.final_pose.rotation =
                UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 10f64.to_radians()) * s.final_pose.rotation;
            let r = score(&s, &ScoringConfig::default());
            assert!(r.success && (r.tilt_deg - 10.0).abs() < 1e-6, "{o}: {r:?}");
        }
    }

    #[test]
    fn out_of_time_not_released_and_dropped_fail() {
        let cfg = ScoringConfig::default();
        let mut s = exact(ObjectConfig::O2);
        s.completion_time_s = Some(121.0);
        assert_eq!(score(&s, &cfg).failure, Some(Failure::Timeout));
        s.completion_time_s = None;
        let r = score(&s, &cfg);
        assert_eq!(r.failure, Some(Failure::Timeout));
        assert!(!r.success);
        s.held_at_end = true;
        assert_eq!(score(&s, &cfg).failure, Some(Failure::NotReleased));
        let mut s = exact(ObjectConfig::O2);
        s.fell = true;
        assert_eq!(score(&s, &cfg).failure, Some(Failure::Dropped));
        // Off the table: well below its resting height.
        let mut s = exact(ObjectConfig::O1);
        s.final_pose.translation.vector.z -= 0.5;
        assert_eq!(score(&s, &cfg).failure, Some(Failure::Dropped));
        let mut s = exact(ObjectConfig::O3);
        s.aborted = true;
        assert_eq!(score(&s, &cfg).failure, Some(Failure::Aborted));
        // The errors are reported even for a failed trial (the analysis ignores them).
        let mut s = shifted(exact(ObjectConfig::O3), 0.01, 0.0);
        s.completion_time_s = None;
        let r = score(&s, &cfg);
        assert!(!r.success && (r.position_error_cm - 1.0).abs() < 1e-9);
    }

    #[test]
    fn the_wire_form_carries_the_failure() {
        let mut s = exact(ObjectConfig::O1);
        s.completion_time_s = None;
        let w = score(&s, &ScoringConfig::default()).to_wire();
        assert!(!w.success);
        assert_eq!(w.failure, v1::FailureReason::Timeout as i32);
        let w = score(&exact(ObjectConfig::O1), &ScoringConfig::default()).to_wire();
        assert!(w.success && (w.completion_time_s - 17.5).abs() < 1e-12);
        assert_eq!(w.failure, v1::FailureReason::None as i32);
    }
}
