//! The trial protocol as a clocked state machine, independent of where its observations come
//! from (the twin, or the follower's state streams on real hardware) and of how time passes
//! (the twin's simulated clock, so a faster-than-real-time twin runs the same protocol).
//!
//! Phase 1 (explore): until the first fingertip contact inside the red hemisphere (or on the
//! box, whose top can rise above it). Phase 2
//! (refine): the 20 s green countdown. Phase 3 (pick and place): the 2 min blue countdown,
//! which ends early when the box has been moved, released and has come to rest. Then the
//! scorer compares the final pose with the target.

use nalgebra::{Isometry3, Point3, Vector3};
use teleop_msgs::{convert, v1};
use teleop_sim::ObjectConfig;

use crate::schedule::ScheduledTrial;
use crate::scoring::{self, PlacedState, ScoringConfig, configuration_axes, wrap_half_turn_deg};

/// Timers and thresholds of the protocol.
#[derive(Debug, Clone, PartialEq)]
pub struct ProtocolConfig {
    /// The green countdown (the paper: 20 s).
    pub refine_s: f64,
    /// The blue countdown (the paper: 2 min).
    pub pick_place_s: f64,
    /// Phase 1 has no limit in the paper; an unattended run needs one (the trial then fails
    /// as out of time).
    pub explore_limit_s: f64,
    /// The red hemisphere on the table (the GP prior): centre (z = table top) and radius.
    pub prior_center_m: [f64; 3],
    pub prior_radius_m: f64,
    /// The hemisphere is where the operator is told the object lies, so it must reach over
    /// the object's top by at least this much (m): O3 standing on its end (15.5 cm on the
    /// start base) is taller than the 12 cm that holds O1 and O2, and with 12 cm a touch on
    /// its top was not "in the hemisphere" (phase 1 went on until a finger bumped its side).
    pub prior_top_margin_m: f64,
    /// A fingertip presses on something when its contact force exceeds this (N).
    pub contact_force_n: f64,
    /// A fingertip touches the box when it presses within this distance of the box's
    /// surface (m).
    pub touch_distance_m: f64,
    /// The box is at rest below these speeds.
    pub rest_speed_m_s: f64,
    pub rest_angular_rad_s: f64,
    /// Released and at rest for this long ends phase 3.
    pub release_hold_s: f64,
    /// The box must have been carried at least this far from its start (m).
    pub min_travel_m: f64,
    /// Falling faster than this with no hand on it is a drop (m/s; 0.8 m/s ≈ 3 cm of fall).
    pub fall_speed_m_s: f64,
    /// An estimate arriving this long after phase 2 ended still counts (transport delay).
    pub estimate_grace_s: f64,
    pub scoring: ScoringConfig,
}

impl Default for ProtocolConfig {
    fn default() -> Self {
        Self {
            refine_s: 20.0,
            pick_place_s: 120.0,
            explore_limit_s: 120.0,
            prior_center_m: [0.45, -0.11, 0.0],
            prior_radius_m: 0.12,
            prior_top_margin_m: 0.015,
            contact_force_n: 0.2,
            touch_distance_m: 0.015,
            rest_speed_m_s: 0.01,
            rest_angular_rad_s: 0.1,
            release_hold_s: 1.0,
            min_travel_m: 0.05,
            fall_speed_m_s: 0.8,
            estimate_grace_s: 2.0,
            scoring: ScoringConfig::default(),
        }
    }
}

/// What the protocol observes at one instant.
#[derive(Debug, Clone)]
pub struct Observation {
    pub time_s: f64,
    pub object_pose: Isometry3<f64>,
    pub object_velocity_m_s: Vector3<f64>,
    pub object_angular_rad_s: Vector3<f64>,
    /// Each fingertip's position and contact force magnitude.
    pub fingertips: Vec<(Point3<f64>, f64)>,
}

/// The scene of the trial, as the reset left it.
#[derive(Debug, Clone)]
pub struct TrialScene {
    pub object: ObjectConfig,
    pub start_pose: Isometry3<f64>,
    pub target_pose: Isometry3<f64>,
    pub target_footprint_m: [f64; 2],
    pub target_height_m: f64,
}

/// Where the machine is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    Explore,
    Refine,
    PickPlace,
    Done,
}

impl Phase {
    #[must_use]
    pub fn to_wire(self) -> v1::TrialPhase {
        match self {
            Phase::Explore => v1::TrialPhase::Explore,
            Phase::Refine => v1::TrialPhase::Refine,
            Phase::PickPlace => v1::TrialPhase::PickPlace,
            Phase::Done => v1::TrialPhase::Done,
        }
    }
}

/// The operator's pose estimate as the scorer sees it.
#[derive(Debug, Clone)]
pub struct Estimate {
    pub received_s: f64,
    pub footprint_pose: Isometry3<f64>,
    pub contact_count: u32,
    pub yaw_from_base: bool,
}

/// One trial's protocol.
#[derive(Debug, Clone)]
pub struct TrialMachine {
    config: ProtocolConfig,
    pub trial: ScheduledTrial,
    pub scene: TrialScene,
    phase: Phase,
    phase_start_s: f64,
    trial_start_s: f64,
    explore_time_s: Option<f64>,
    truth_at_refine_end: Option<Isometry3<f64>>,
    refine_end_s: Option<f64>,
    estimate: Option<Estimate>,
    contacts_at_refine_end: u32,
    touched_in_phase3: bool,
    released_since_s: Option<f64>,
    fell: bool,
    held: bool,
    last_time_s: f64,
    result: Option<v1::TrialResult>,
}

impl TrialMachine {
    /// Starts phase 1 at `time_s`.
    #[must_use]
    pub fn start(config: ProtocolConfig, trial: ScheduledTrial, scene: TrialScene, time_s: f64) -> Self {
        Self {
            config,
            trial,
            scene,
            phase: Phase::Explore,
            phase_start_s: time_s,
            trial_start_s: time_s,
            explore_time_s: None,
            truth_at_refine_end: None,
            refine_end_s: None,
            estimate: None,
            contacts_at_refine_end: 0,
            touched_in_phase3: false,
            released_since_s: None,
            fell: false,
            held: false,
            last_time_s: time_s,
            result: None,
        }
    }

    #[must_use]
    pub fn phase(&self) -> Phase {
        self.phase
    }

    #[must_use]
    pub fn config(&self) -> &ProtocolConfig {
        &self.config
    }

    #[must_use]
    pub fn result(&self) -> Option<&v1::TrialResult> {
        self.result.as_ref()
    }

    fn phase_duration_s(&self) -> f64 {
        match self.phase {
            Phase::Explore => self.config.explore_limit_s,
            Phase::Refine => self.config.refine_s,
            Phase::PickPlace => self.config.pick_place_s,
            Phase::Done => 0.0,
        }
    }

    /// Time left on the phase's countdown.
    #[must_use]
    pub fn remaining_s(&self) -> f64 {
        (self.phase_duration_s() - (self.last_time_s - self.phase_start_s)).max(0.0)
    }

    /// Records the operator's estimate (only the last one before the grace ends counts).
    pub fn offer_estimate(&mut self, time_s: f64, msg: &v1::PoseEstimate) -> bool {
        if msg.trial_id != self.trial.trial_id() {
            return false;
        }
        let late = self.refine_end_s.is_some_and(|end| time_s > end + self.config.estimate_grace_s);
        if late || self.phase == Phase::Done || self.phase == Phase::Explore {
            return false;
        }
        let Some(pose) = msg.footprint_pose.as_ref().and_then(|p| convert::to_isometry(p).ok()) else {
            return false;
        };
        self.estimate = Some(Estimate {
            received_s: time_s,
            footprint_pose: pose,
            contact_count: msg.contact_count,
            yaw_from_base: msg.yaw_from_base,
        });
        true
    }

    /// The red hemisphere's radius for this trial's configuration: the configured one, or
    /// more for an object whose top it would not reach.
    #[must_use]
    pub fn prior_radius_m(&self) -> f64 {
        let top = self.scene.start_pose.translation.z + 0.5 * self.scene.target_height_m;
        let reach = top - self.config.prior_center_m[2] + self.config.prior_top_margin_m;
        self.config.prior_radius_m.max(reach)
    }

    fn touching(&self, obs: &Observation) -> (bool, bool) {
        let half = 0.5 * Vector3::from(teleop_sim::scene::BOX_SIZE_M);
        let c = Point3::from(Vector3::from(self.config.prior_center_m));
        let radius = self.prior_radius_m();
        let mut in_hemisphere = false;
        let mut on_box = false;
        for (p, f) in &obs.fingertips {
            if *f < self.config.contact_force_n {
                continue;
            }
            if (p - c).norm() <= radius && p.z >= c.z - 0.005 {
                in_hemisphere = true;
            }
            let local = obs.object_pose.inverse_transform_point(p);
            let outside = Vector3::new(
                (local.x.abs() - half.x).max(0.0),
                (local.y.abs() - half.y).max(0.0),
                (local.z.abs() - half.z).max(0.0),
            );
            if outside.norm() <= self.config.touch_distance_m {
                on_box = true;
            }
        }
        (in_hemisphere, on_box)
    }

    fn enter(&mut self, phase: Phase, time_s: f64) {
        tracing::debug!(trial = %self.trial.trial_id(), ?phase, time_s, "trial phase");
        self.phase = phase;
        self.phase_start_s = time_s;
    }

    /// Advances the machine with one observation; returns true when the phase changed.
    pub fn observe(&mut self, obs: &Observation, contacts_so_far: u32) -> bool {
        if self.phase == Phase::Done {
            return false;
        }
        self.last_time_s = obs.time_s;
        let before = self.phase;
        let in_phase = obs.time_s - self.phase_start_s;
        let (in_hemisphere, on_box) = self.touching(obs);
        self.held = on_box;
        match self.phase {
            Phase::Explore => {
                // The tall O3 rises above a 12 cm hemisphere: touching the box anywhere counts.
                if in_hemisphere || on_box {
                    self.explore_time_s = Some(in_phase);
                    self.enter(Phase::Refine, obs.time_s);
                } else if in_phase >= self.config.explore_limit_s {
                    self.finish(obs, None, "no contact in the red hemisphere");
                }
            }
            Phase::Refine => {
                if in_phase >= self.config.refine_s {
                    self.truth_at_refine_end = Some(obs.object_pose);
                    self.refine_end_s = Some(obs.time_s);
                    self.contacts_at_refine_end = contacts_so_far;
                    self.enter(Phase::PickPlace, obs.time_s);
                }
            }
            Phase::PickPlace => {
                if on_box {
                    self.touched_in_phase3 = true;
                    self.released_since_s = None;
                } else {
                    if obs.object_velocity_m_s.z < -self.config.fall_speed_m_s {
                        self.fell = true;
                    }
                    let travel =
                        (obs.object_pose.translation.vector - self.scene.start_pose.translation.vector).xy().norm();
                    let at_rest = obs.object_velocity_m_s.norm() < self.config.rest_speed_m_s
                        && obs.object_angular_rad_s.norm() < self.config.rest_angular_rad_s;
                    if self.touched_in_phase3 && (travel >= self.config.min_travel_m || self.fell) {
                        let since = *self.released_since_s.get_or_insert(obs.time_s);
                        if !at_rest {
                            // Still moving: keep the release moment, wait for rest.
                        } else if obs.time_s - since >= self.config.release_hold_s {
                            let done_at = since - self.phase_start_s;
                            self.finish(obs, Some(done_at), "");
                            return true;
                        }
                    } else {
                        self.released_since_s = None;
                    }
                }
                if self.phase == Phase::PickPlace && in_phase >= self.config.pick_place_s {
                    self.finish(obs, None, "");
                }
            }
            Phase::Done => {}
        }
        self.phase != before
    }

    /// Ends the trial now (abort), scoring what is there.
    pub fn abort(&mut self, obs: &Observation) {
        if self.phase != Phase::Done {
            self.last_time_s = obs.time_s;
            let mut placed = self.placed(obs, None);
            placed.aborted = true;
            let s = scoring::score(&placed, &self.config.scoring);
            self.result = Some(self.complete(s.to_wire()));
            self.enter(Phase::Done, obs.time_s);
        }
    }

    fn placed(&self, obs: &Observation, completion_time_s: Option<f64>) -> PlacedState {
        PlacedState {
            object: self.scene.object,
            start_pose: self.scene.start_pose,
            final_pose: obs.object_pose,
            target_pose: self.scene.target_pose,
            target_footprint_m: self.scene.target_footprint_m,
            completion_time_s,
            time_limit_s: self.config.pick_place_s,
            held_at_end: self.held,
            fell: self.fell,
            aborted: false,
        }
    }

    fn finish(&mut self, obs: &Observation, completion_time_s: Option<f64>, why: &str) {
        let s = scoring::score(&self.placed(obs, completion_time_s), &self.config.scoring);
        let mut w = s.to_wire();
        if !why.is_empty() {
            w.detail = format!("{why}; {}", w.detail);
        }
        self.result = Some(self.complete(w));
        self.enter(Phase::Done, obs.time_s);
    }

    /// Adds the protocol's own fields: exploration time, contacts, the estimate's errors.
    fn complete(&self, mut w: v1::TrialResult) -> v1::TrialResult {
        w.explore_time_s = self.explore_time_s.unwrap_or(self.last_time_s - self.trial_start_s);
        w.contacts_at_refine_end = self.contacts_at_refine_end;
        if let Some(truth) = &self.truth_at_refine_end {
            (w.refine_object_shift_cm, w.refine_object_turn_deg) = object_move(&self.scene.start_pose, truth);
            if let Some(est) = &self.estimate {
                let (e_pos, e_yaw) = estimate_errors(&self.scene.start_pose, truth, &est.footprint_pose);
                w.has_estimate = true;
                w.contacts_at_refine_end = w.contacts_at_refine_end.max(est.contact_count);
                w.estimate_position_error_cm = e_pos;
                w.estimate_orientation_error_deg = e_yaw;
                w.estimate_yaw_from_base = est.yaw_from_base;
            }
        }
        w
    }

    /// The trial state to publish.
    #[must_use]
    pub fn state(&self) -> v1::TrialState {
        let t = &self.trial;
        v1::TrialState {
            header: None,
            trial_id: t.trial_id(),
            day: t.day,
            session: t.session,
            repetition: t.repetition,
            index: t.index,
            total: t.total,
            object: self.scene.object.to_wire() as i32,
            phase: self.phase.to_wire() as i32,
            phase_remaining_s: self.remaining_s(),
            phase_duration_s: self.phase_duration_s(),
            target_pose: Some(convert::pose(&self.scene.target_pose)),
            target_footprint_m: Some(v1::Vector3 {
                x: self.scene.target_footprint_m[0],
                y: self.scene.target_footprint_m[1],
                z: 0.0,
            }),
            prior_center_m: Some(convert::vec3(&Vector3::from(self.config.prior_center_m))),
            prior_radius_m: self.prior_radius_m(),
            result: self.result.clone(),
            target_height_m: self.scene.target_height_m,
            seed: t.seed,
        }
    }
}

/// Position (cm, in the table plane) and long-axis yaw (deg, modulo the half turn) errors of
/// an estimated footprint pose against the truth. The estimate's long axis is its x axis.
#[must_use]
pub fn estimate_errors(start_pose: &Isometry3<f64>, truth: &Isometry3<f64>, estimate: &Isometry3<f64>) -> (f64, f64) {
    let d = (estimate.translation.vector - truth.translation.vector).xy().norm();
    let est_long = estimate.rotation * Vector3::x();
    (100.0 * d, wrap_half_turn_deg(yaw_deg(est_long) - long_yaw_deg(start_pose, truth)).abs())
}

fn yaw_deg(v: Vector3<f64>) -> f64 {
    v.y.atan2(v.x).to_degrees()
}

/// Yaw (deg) of the object's long axis at `pose`, the axis being the one that was long in the
/// table plane at `start_pose`.
fn long_yaw_deg(start_pose: &Isometry3<f64>, pose: &Isometry3<f64>) -> f64 {
    let (_, long) = configuration_axes(start_pose);
    let mut e = Vector3::zeros();
    e[long] = 1.0;
    yaw_deg(pose.rotation * e)
}

/// How far an object moved from `start` to `now`: its centre's shift in the table plane (cm)
/// and its long axis's turn about the vertical (deg, modulo the half turn).
#[must_use]
pub fn object_move(start: &Isometry3<f64>, now: &Isometry3<f64>) -> (f64, f64) {
    let d = (now.translation.vector - start.translation.vector).xy().norm();
    (100.0 * d, wrap_half_turn_deg(long_yaw_deg(start, now) - long_yaw_deg(start, start)).abs())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::schedule::Schedule;
    use nalgebra::{Translation3, UnitQuaternion};
    use teleop_sim::SceneLayout;
    use teleop_sim::scene::Scene;

    fn machine(object: ObjectConfig) -> TrialMachine {
        let s = Scene::build(object, &SceneLayout::default());
        let trial = Schedule::quick(1).trials.into_iter().find(|t| t.object == object).expect("trial");
        let scene = TrialScene {
            object,
            start_pose: s.box_start,
            target_pose: s.target_pose,
            target_footprint_m: s.target_footprint_m,
            target_height_m: 2.0 * object.world_half_extent_m().z,
        };
        TrialMachine::start(ProtocolConfig::default(), trial, scene, 10.0)
    }

    fn at(m: &TrialMachine, t: f64, pose: Isometry3<f64>, tips: Vec<(Point3<f64>, f64)>) -> Observation {
        let _ = m;
        Observation {
            time_s: t,
            object_pose: pose,
            object_velocity_m_s: Vector3::zeros(),
            object_angular_rad_s: Vector3::zeros(),
            fingertips: tips,
        }
    }

    /// A fingertip pressing on the top face of the box at `pose`.
    fn on_top(object: ObjectConfig, pose: &Isometry3<f64>) -> (Point3<f64>, f64) {
        let z = object.world_half_extent_m().z;
        (Point3::from(pose.translation.vector + Vector3::new(0.0, 0.0, z + 0.005)), 1.0)
    }

    fn on_target(m: &TrialMachine) -> Isometry3<f64> {
        let z = m.scene.object.world_half_extent_m().z;
        Isometry3::from_parts(
            Translation3::from(m.scene.target_pose.translation.vector + Vector3::new(0.01, 0.0, z)),
            m.scene.start_pose.rotation,
        )
    }

    #[test]
    fn phases_follow_the_paper_and_a_placement_scores() {
        let o = ObjectConfig::O1;
        let mut m = machine(o);
        let start = m.scene.start_pose;
        assert_eq!(m.phase(), Phase::Explore);
        // Pressing far outside the hemisphere does not start phase 2, nor does a light touch.
        let far = (Point3::new(0.0, 0.5, 0.05), 2.0);
        assert!(!m.observe(&at(&m, 11.0, start, vec![far]), 0));
        let (p, _) = on_top(o, &start);
        assert!(!m.observe(&at(&m, 11.5, start, vec![(p, 0.05)]), 0));
        assert!(m.observe(&at(&m, 12.0, start, vec![on_top(o, &start)]), 0));
        assert_eq!(m.phase(), Phase::Refine);
        assert!((m.remaining_s() - 20.0).abs() < 1e-9);
        let st = m.state();
        assert_eq!(st.phase, v1::TrialPhase::Refine as i32);
        assert!((st.phase_duration_s - 20.0).abs() < 1e-9);
        m.observe(&at(&m, 22.0, start, vec![]), 5);
        assert!((m.remaining_s() - 10.0).abs() < 1e-9);
        assert_eq!(m.phase(), Phase::Refine);
        assert!(m.observe(&at(&m, 32.0, start, vec![]), 7));
        assert_eq!(m.phase(), Phase::PickPlace);
        assert!((m.remaining_s() - 120.0).abs() < 1e-9);
        // Grasp, carry, release at 45 s, at rest from then on.
        m.observe(&at(&m, 40.0, start, vec![on_top(o, &start)]), 7);
        let placed = on_target(&m);
        m.observe(&at(&m, 44.9, placed, vec![on_top(o, &placed)]), 7);
        m.observe(&at(&m, 45.0, placed, vec![]), 7);
        assert_eq!(m.phase(), Phase::PickPlace);
        m.observe(&at(&m, 45.5, placed, vec![]), 7);
        assert_eq!(m.phase(), Phase::PickPlace, "the release holds for 1 s");
        assert!(m.observe(&at(&m, 46.0, placed, vec![]), 7));
        assert_eq!(m.phase(), Phase::Done);
        let r = m.result().expect("scored");
        assert!(r.success, "{r:?}");
        assert!((r.completion_time_s - 13.0).abs() < 1e-9, "{r:?}");
        assert!((r.position_error_cm - 1.0).abs() < 1e-6);
        assert!((r.explore_time_s - 2.0).abs() < 1e-9);
        assert_eq!(r.contacts_at_refine_end, 7);
        assert!(!r.has_estimate);
        assert_eq!(m.state().phase, v1::TrialPhase::Done as i32);
        assert!(m.state().result.is_some());
    }

    fn to_phase3(m: &mut TrialMachine) -> Isometry3<f64> {
        let start = m.scene.start_pose;
        let o = m.scene.object;
        m.observe(&at(m, 11.0, start, vec![on_top(o, &start)]), 0);
        m.observe(&at(m, 31.0, start, vec![]), 0);
        assert_eq!(m.phase(), Phase::PickPlace);
        start
    }

    #[test]
    fn out_of_time_and_not_released() {
        let mut m = machine(ObjectConfig::O2);
        let start = to_phase3(&mut m);
        m.observe(&at(&m, 150.9, start, vec![]), 0);
        assert_eq!(m.phase(), Phase::PickPlace);
        m.observe(&at(&m, 151.0, start, vec![]), 0);
        let r = m.result().expect("scored");
        assert!(!r.success);
        assert_eq!(r.failure, v1::FailureReason::Timeout as i32);

        let mut m = machine(ObjectConfig::O2);
        let start = to_phase3(&mut m);
        let held = on_target(&m);
        m.observe(&at(&m, 151.0, held, vec![on_top(ObjectConfig::O2, &held)]), 0);
        assert_eq!(m.result().map(|r| r.failure), Some(v1::FailureReason::NotReleased as i32));
        let _ = start;
    }

    #[test]
    fn a_fall_is_a_drop_and_no_contact_ends_phase_1() {
        let o = ObjectConfig::O3;
        let mut m = machine(o);
        let start = to_phase3(&mut m);
        m.observe(&at(&m, 40.0, start, vec![on_top(o, &start)]), 0);
        let mut falling = at(&m, 41.0, on_target(&m), vec![]);
        falling.object_velocity_m_s = Vector3::new(0.0, 0.0, -1.2);
        m.observe(&falling, 0);
        let placed = on_target(&m);
        m.observe(&at(&m, 41.5, placed, vec![]), 0);
        m.observe(&at(&m, 42.6, placed, vec![]), 0);
        let r = m.result().expect("scored");
        assert_eq!(r.failure, v1::FailureReason::Dropped as i32, "{r:?}");

        let mut m = machine(o);
        let start = m.scene.start_pose;
        m.observe(&at(&m, 130.0, start, vec![]), 0);
        let r = m.result().expect("ended");
        assert!(!r.success && r.detail.contains("no contact"), "{r:?}");
    }

    #[test]
    fn the_estimate_is_compared_with_the_truth_at_the_end_of_phase_2() {
        let o = ObjectConfig::O1;
        let mut m = machine(o);
        let start = m.scene.start_pose;
        let id = m.trial.trial_id();
        m.observe(&at(&m, 11.0, start, vec![on_top(o, &start)]), 0);
        // The box's long axis is along world y; the estimate's x axis is its long axis.
        let est_pose = Isometry3::from_parts(
            Translation3::new(start.translation.x + 0.006, start.translation.y - 0.008, 0.0),
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), (90.0f64 + 3.0).to_radians()),
        );
        let msg = |trial_id: String| v1::PoseEstimate {
            trial_id,
            footprint_pose: Some(convert::pose(&est_pose)),
            contact_count: 42,
            ..Default::default()
        };
        assert!(!m.offer_estimate(20.0, &msg("someone-else".into())));
        assert!(m.offer_estimate(30.5, &msg(id.clone())));
        m.observe(&at(&m, 31.0, start, vec![]), 0);
        // Within the grace, still taken; after it, refused.
        assert!(m.offer_estimate(32.0, &msg(id.clone())));
        assert!(!m.offer_estimate(34.0, &msg(id)));
        m.observe(&at(&m, 200.0, start, vec![]), 0);
        let r = m.result().expect("scored");
        assert!(r.has_estimate);
        assert!((r.estimate_position_error_cm - 1.0).abs() < 1e-6, "{r:?}");
        assert!((r.estimate_orientation_error_deg - 3.0).abs() < 1e-6, "{r:?}");
        assert_eq!(r.contacts_at_refine_end, 42);
    }

    #[test]
    fn the_object_move_in_phase_2_is_its_shift_and_its_long_axis_turn() {
        // O3 stands on its end: its long axis in the table plane is not its x axis; the turn
        // is measured about the vertical, modulo the half turn.
        let s = Scene::build(ObjectConfig::O3, &SceneLayout::default());
        let start = s.box_start;
        let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 190f64.to_radians());
        let moved = Isometry3::from_parts(
            Translation3::from(start.translation.vector + Vector3::new(0.03, -0.04, 0.0)),
            turn * start.rotation,
        );
        let (d, a) = object_move(&start, &moved);
        assert!((d - 5.0).abs() < 1e-9 && (a - 10.0).abs() < 1e-9, "{d} cm {a}°");
        assert_eq!(object_move(&start, &start), (0.0, 0.0));
    }

    #[test]
    fn the_hemisphere_reaches_over_every_configuration_and_a_touch_on_the_top_starts_phase_2() {
        for o in [ObjectConfig::O1, ObjectConfig::O2, ObjectConfig::O3] {
            let mut m = machine(o);
            let start = m.scene.start_pose;
            let top = start.translation.z + o.world_half_extent_m().z;
            let r = m.state().prior_radius_m;
            assert!(r >= 0.12 && r >= top + 0.015 - 1e-12, "{o:?}: radius {r} for a top at {top}");
            if o != ObjectConfig::O3 {
                assert!((r - 0.12).abs() < 1e-12, "{o:?} keeps the configured radius: {r}");
            }
            assert!(m.observe(&at(&m, 12.0, start, vec![on_top(o, &start)]), 0), "{o:?}");
            assert_eq!(m.phase(), Phase::Refine, "{o:?}");
        }
    }
}
