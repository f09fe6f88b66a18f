//! The autopilot's plan of a trial, driven by the phase it is shown:
//!
//! - phase 1 (explore): turn the open hand palm down over the red hemisphere and lower it
//!   until a finger feels a touch; the touching fingertip's height is the top face's;
//! - phase 2 (refine): a grasp closure at the middle of the object's long axis; for a box
//!   longer than the finger row (O1, O2) its two end faces felt with the pads of the open
//!   hand (`Autopilot::plan_end_touch`); then closures along the axis, the next one where
//!   the mesh variance is highest ([`crate::probe`]), re-centred on the mesh's estimate
//!   after each, while the countdown leaves time for another;
//! - at the start of phase 3: the pose estimate from the mesh ([`crate::mesh_pose`]), offered
//!   to the protocol; then the top grasp at the estimate, lift, carry to the target while
//!   turning the long axis onto the marker's, lower to the table, release and retreat.
//!
//! Every decision uses the [`OperatorView`] only.

use std::collections::VecDeque;

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use teleop_kinematics::Model;
use teleop_msgs::{convert, v1};

use crate::error::AutopilotError;
use crate::grasp::{HandGeometry, hand_posture};
use crate::mesh_pose::{self, BoxKnowledge, MeshPoseConfig};
use crate::motion::Mover;
use crate::probe::{self, Belief};
use crate::view::{OperatorCommands, OperatorView};

/// Speeds and margins of the operator's motions.
#[derive(Debug, Clone, PartialEq)]
pub struct AutopilotConfig {
    /// Free motions and careful ones (approaches, descents until touch), m/s.
    pub travel_speed_m_s: f64,
    pub careful_speed_m_s: f64,
    pub turn_rad_s: f64,
    /// Finger closure rate (fraction of the full closure per second).
    pub close_rate_per_s: f64,
    /// Height of the fingertips above the red hemisphere where the search starts (m).
    pub search_clearance_m: f64,
    /// Radius of a fingertip (its centre is this far above what it touches), m.
    pub tip_radius_m: f64,
    /// A probe is started only with this much of the countdown left (s).
    pub probe_time_s: f64,
    /// Lift of the box for the carry, and the height it is let go above the table (m).
    pub lift_m: f64,
    pub release_height_m: f64,
    /// How long a closed grasp is held before lifting, a release before retreating (s).
    pub settle_s: f64,
    /// The pose estimate's vertex selection (its `min_height_m` is set from the top found).
    pub mesh_pose: MeshPoseConfig,
    /// Vertices lower than this fraction of the object's height are not used (base, edges).
    pub min_height_fraction: f64,
    /// An estimate farther than this from the hemisphere's centre is not believed (m).
    pub max_estimate_shift_m: f64,
    /// The commanded pose waits while it is this far ahead of the hand the operator sees (m,
    /// rad): a person moving the device watches the robot follow, and does not carry on down
    /// to a pose the arm has refused.
    pub max_lead_m: f64,
    pub max_lead_rad: f64,
    /// The flat hand's search is turned when its hand frame would be nearer the robot's base
    /// axis than the first, to where it is nearest the second (m).
    pub min_search_reach_m: f64,
    pub comfortable_search_reach_m: f64,
    /// The start base's pocket is this much wider than the box's footprint on every side (m):
    /// the box cannot have turned further than that lets it.
    pub start_base_clearance_m: f64,
    /// A hand turning by more than this on its way to a grasp (rad) turns this much higher
    /// (m): the open thumb hangs about 10 cm below the palm.
    pub turn_in_place_rad: f64,
    pub thumb_hang_m: f64,
    /// The end touches of phase 2 (see `Autopilot::plan_end_touch`): made for footprints
    /// at least this long (m), whose ends the grasp closures' finger row cannot reach, each
    /// only with this much of the countdown left (s).
    pub end_touch_min_length_m: f64,
    pub end_touch_time_s: f64,
    /// The pads start this far from where the end face is expected, and the slow guarded
    /// motion towards it gives up this far past it (m).
    pub end_touch_standoff_m: f64,
    pub end_touch_overreach_m: f64,
    pub end_touch_speed_m_s: f64,
    /// How far below the top face the pads touch (m), at most this fraction of the height
    /// (the base's raised edge stands around the foot of the box).
    pub end_touch_depth_m: f64,
    pub end_touch_max_depth_fraction: f64,
    /// The end touch's fingers point this far off straight down, away from the robot, and
    /// lean this far towards the end (rad).
    pub end_touch_finger_tilt_rad: f64,
    pub end_touch_finger_lean_rad: f64,
    /// The lowest fingertip goes over the end this high above the top face (m).
    pub end_touch_clearance_m: f64,
    /// The end touch stops once a touch has lasted this long (s): a touch flagged for an
    /// instant with the pad still 4.5 mm off the face ended one (O2, seed 31) and no contact
    /// was made.
    pub end_touch_hold_s: f64,
}

impl Default for AutopilotConfig {
    fn default() -> Self {
        Self {
            travel_speed_m_s: 0.12,
            careful_speed_m_s: 0.04,
            turn_rad_s: 0.8,
            close_rate_per_s: 1.0,
            search_clearance_m: 0.08,
            tip_radius_m: 0.012,
            probe_time_s: 3.6,
            lift_m: 0.10,
            release_height_m: 0.003,
            settle_s: 0.4,
            mesh_pose: MeshPoseConfig::default(),
            min_height_fraction: 0.55,
            max_estimate_shift_m: 0.05,
            max_lead_m: 0.03,
            max_lead_rad: 0.25,
            min_search_reach_m: 0.40,
            comfortable_search_reach_m: 0.52,
            start_base_clearance_m: 0.005,
            turn_in_place_rad: 0.1,
            thumb_hang_m: 0.10,
            end_touch_min_length_m: 0.12,
            end_touch_time_s: 6.0,
            end_touch_standoff_m: 0.015,
            end_touch_overreach_m: 0.012,
            end_touch_speed_m_s: 0.02,
            end_touch_depth_m: 0.025,
            end_touch_max_depth_fraction: 0.3,
            end_touch_finger_tilt_rad: 45f64.to_radians(),
            end_touch_finger_lean_rad: 20f64.to_radians(),
            end_touch_clearance_m: 0.03,
            end_touch_hold_s: 0.03,
        }
    }
}

/// Where the autopilot is in its plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    Idle,
    Searching,
    Touched,
    Probing,
    Placing,
    Finished,
}

#[derive(Debug, Clone)]
struct Waypoint {
    pose: Isometry3<f64>,
    closure: f64,
    speed_m_s: f64,
    until_touch: bool,
    /// A guarded motion ends once a touch has lasted this long (s; 0: the first).
    touch_hold_s: f64,
    dwell_s: f64,
    /// The thumb's tuck to reach on the way (none: as it is).
    tuck: Option<f64>,
    /// A probe's closure: it stops closing once the thumb and a finger both feel the object
    /// (squeezing on would push a box the hand is not centred on).
    until_grip: bool,
}

/// The blind operator.
#[derive(Debug)]
pub struct Autopilot {
    cfg: AutopilotConfig,
    hand: HandGeometry,
    stage: Stage,
    mover: Option<Mover>,
    queue: VecDeque<Waypoint>,
    dwell_since: Option<f64>,
    /// Since when the guarded motion under way has felt a touch.
    touch_since: Option<f64>,
    last_time_s: Option<f64>,
    belief: Option<Belief>,
    tried: Vec<f64>,
    /// The ends touched in phase 2 (+1: the end along the long axis, -1: the other).
    ends_tried: Vec<f64>,
    top_z: Option<f64>,
    estimate: Option<v1::PoseEstimate>,
    estimate_sent: bool,
    trial_id: String,
    search_floor: Option<Isometry3<f64>>,
    /// The start base's long axis (the marker's), from the first touch on.
    base_yaw: Option<f64>,
}

fn waypoint(pose: Isometry3<f64>, closure: f64, speed_m_s: f64) -> Waypoint {
    Waypoint {
        pose,
        closure,
        speed_m_s,
        until_touch: false,
        touch_hold_s: 0.0,
        dwell_s: 0.0,
        tuck: None,
        until_grip: false,
    }
}

/// A waypoint of the search with the flat hand: the thumb tucked beside the palm.
fn flat(pose: Isometry3<f64>, speed_m_s: f64) -> Waypoint {
    Waypoint { tuck: Some(1.0), ..waypoint(pose, 0.0, speed_m_s) }
}

/// A waypoint where the thumb comes out of its tuck, before a grasp.
fn untucked(pose: Isometry3<f64>, speed_m_s: f64) -> Waypoint {
    Waypoint { tuck: Some(0.0), ..waypoint(pose, 0.0, speed_m_s) }
}

fn raised(p: &Isometry3<f64>, dz: f64) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::from(p.translation.vector + Vector3::new(0.0, 0.0, dz)), p.rotation)
}

/// The long axis's yaw of a footprint pose whose x axis is its long side.
fn yaw_of(pose: &Isometry3<f64>) -> f64 {
    let x = pose.rotation * Vector3::x();
    x.y.atan2(x.x)
}

impl Autopilot {
    pub fn new(cfg: AutopilotConfig) -> Result<Self, AutopilotError> {
        let model = Model::ur5_allegro().map_err(|e| AutopilotError::Model(e.to_string()))?;
        let hand = HandGeometry::from_model(&model)?;
        Ok(Self {
            cfg,
            hand,
            stage: Stage::Idle,
            mover: None,
            queue: VecDeque::new(),
            dwell_since: None,
            touch_since: None,
            last_time_s: None,
            belief: None,
            tried: Vec::new(),
            ends_tried: Vec::new(),
            top_z: None,
            estimate: None,
            estimate_sent: false,
            trial_id: String::new(),
            search_floor: None,
            base_yaw: None,
        })
    }

    #[must_use]
    pub fn stage(&self) -> Stage {
        self.stage
    }

    /// The estimate made at the end of phase 2, if any.
    #[must_use]
    pub fn estimate(&self) -> Option<&v1::PoseEstimate> {
        self.estimate.as_ref()
    }

    /// Forgets the previous trial.
    pub fn reset(&mut self) {
        self.stage = Stage::Idle;
        self.mover = None;
        self.queue.clear();
        self.dwell_since = None;
        self.touch_since = None;
        self.last_time_s = None;
        self.belief = None;
        self.tried.clear();
        self.ends_tried.clear();
        self.top_z = None;
        self.estimate = None;
        self.estimate_sent = false;
        self.trial_id.clear();
        self.search_floor = None;
        self.base_yaw = None;
    }

    /// The marker's footprint: (length along its long axis, width, long axis yaw).
    fn marker(view: &OperatorView<'_>) -> Result<(f64, f64, f64, Isometry3<f64>), AutopilotError> {
        let t = view.trial;
        let fp = t.target_footprint_m.as_ref().ok_or_else(|| AutopilotError::View("no target footprint".into()))?;
        let pose = t
            .target_pose
            .as_ref()
            .ok_or_else(|| AutopilotError::View("no target pose".into()))
            .and_then(|p| convert::to_isometry(p).map_err(|e| AutopilotError::View(e.to_string())))?;
        let base_yaw = yaw_of(&pose);
        if !(fp.x.is_finite() && fp.y.is_finite() && fp.x > 0.0 && fp.y > 0.0) {
            return Err(AutopilotError::View("bad target footprint".into()));
        }
        Ok(if fp.x >= fp.y {
            (fp.x, fp.y, base_yaw, pose)
        } else {
            (fp.y, fp.x, base_yaw + std::f64::consts::FRAC_PI_2, pose)
        })
    }

    fn hemisphere(view: &OperatorView<'_>) -> Result<(Point3<f64>, f64), AutopilotError> {
        let c = view.trial.prior_center_m.as_ref().ok_or_else(|| AutopilotError::View("no red hemisphere".into()))?;
        let r = view.trial.prior_radius_m;
        if !(c.x.is_finite() && c.y.is_finite() && c.z.is_finite() && r.is_finite() && r > 0.0) {
            return Err(AutopilotError::View("bad red hemisphere".into()));
        }
        Ok((Point3::new(c.x, c.y, c.z), r))
    }

    fn object(view: &OperatorView<'_>) -> v1::ObjectConfig {
        v1::ObjectConfig::try_from(view.trial.object).unwrap_or(v1::ObjectConfig::O1)
    }

    /// Phase 1: over the hemisphere's centre, palm down, then down until a touch.
    fn plan_search(&mut self, view: &OperatorView<'_>) -> Result<(), AutopilotError> {
        let (c, r) = Self::hemisphere(view)?;
        let (_, _, long_yaw, _) = Self::marker(view)?;
        let fingers = [0, 1, 2];
        let search_tips = Point3::new(c.x, c.y, c.z + r + self.cfg.search_clearance_m);
        // The flat hand's fingers point across the marker's long axis, away from the robot, so
        // its hand frame is about 18 cm behind the fingertips, towards the robot. When that
        // puts the wrist near the robot's base (a tall object's higher search: O3), the
        // descent ends in the arm's self-collision margin, so the fingers are turned to point
        // along another axis of the marker: the one that leaves the wrist nearest a
        // comfortable reach. (O3, seeds 1-3: fingers along the long axis with the wrist on
        // the robot's right, 0.54 m out, descended without an IK refusal; pointing back at
        // the robot (0.64 m) or along the long axis the other way (0.46 m) folded the palm
        // onto the forearm, and the joint-space recovery swept the hand through the box.)
        let base = view.robot_base.translation.vector.xy();
        let reach = |rot: UnitQuaternion<f64>| {
            let tcp = self.hand.tcp_for_tips(&search_tips, rot, &fingers);
            (tcp.translation.vector.xy() - base).norm()
        };
        let mut rot = HandGeometry::palm_rotation(long_yaw);
        if reach(rot) < self.cfg.min_search_reach_m {
            let across =
                crate::grasp::unwrap_half_turn(long_yaw, std::f64::consts::FRAC_PI_2) - std::f64::consts::FRAC_PI_2;
            let comfort = |r: &UnitQuaternion<f64>| (reach(*r) - self.cfg.comfortable_search_reach_m).abs();
            if let Some(r) = [1.0, 2.0, 3.0]
                .map(|k| HandGeometry::flat_rotation(across + k * std::f64::consts::FRAC_PI_2))
                .into_iter()
                .min_by(|a, b| comfort(a).total_cmp(&comfort(b)))
            {
                rot = r;
            }
        }
        let above = self.hand.tcp_for_tips(&search_tips, rot, &fingers);
        let floor = self.hand.tcp_for_tips(&Point3::new(c.x, c.y, c.z + self.cfg.tip_radius_m), rot, &fingers);
        // Up first, until the lowest fingertip (as the scene shows the hand now) is at the
        // height the search travels at, then over the hemisphere, turning palm down on the
        // way: the fingertips go from that height to the same height, palm down. Raising only
        // to the hand frame's height over the hemisphere swept the fingertips of the start
        // posture (18 cm below the hand frame) through the top of a tall box on the way (O3,
        // 15.5 cm): it was knocked over or pushed before the search began. (Turning palm down
        // in place first put the arm in its self-collision margin at the start pose.)
        let current = self.commanded_pose(view);
        let tips_below_hand = view
            .fingertips_m
            .iter()
            .map(|t| view.hand_pose.translation.z - t.z)
            .fold(f64::NEG_INFINITY, f64::max)
            .max(0.0);
        let up_z = current.translation.z.max(search_tips.z + tips_below_hand);
        let up = Isometry3::from_parts(
            Translation3::new(current.translation.x, current.translation.y, up_z),
            current.rotation,
        );
        self.queue.push_back(flat(up, self.cfg.travel_speed_m_s));
        self.queue.push_back(flat(above, self.cfg.travel_speed_m_s));
        self.search_floor = Some(floor);
        let mut down = flat(floor, self.cfg.careful_speed_m_s);
        down.until_touch = true;
        self.queue.push_back(down);
        self.stage = Stage::Searching;
        Ok(())
    }

    /// What the operator knows of the box besides the mesh. The long axis is the marker's (the
    /// start base's) and the base's pocket bounds how far the box can have turned from it.
    fn knowledge(&self, b: &Belief) -> BoxKnowledge {
        BoxKnowledge {
            length_m: b.length_m,
            width_m: b.width_m,
            top_z_m: b.top_z,
            long_yaw_guess: b.long_yaw,
            base_yaw: self.base_axis(b).0,
            max_turn_rad: mesh_pose::pocket_max_turn(b.length_m, b.width_m, self.cfg.start_base_clearance_m),
        }
    }

    /// The pose estimate's vertex selection: no lower than the object's height allows below
    /// the top found by the first touch (the base and its edges are not the box).
    fn mesh_pose_config(&self, view: &OperatorView<'_>, b: &Belief) -> MeshPoseConfig {
        let mut cfg = self.cfg.mesh_pose.clone();
        let height = view.trial.target_height_m;
        if height.is_finite() && height > 0.0 {
            cfg.min_height_m = cfg.min_height_m.max(b.top_z - (1.0 - self.cfg.min_height_fraction) * height);
        }
        cfg
    }

    /// The belief about the box, re-centred on the mesh's estimate when it has a credible one.
    fn refresh_belief(&mut self, view: &OperatorView<'_>) {
        let (Some(belief), Some(mesh)) = (self.belief, view.mesh) else { return };
        // While probing the mesh's own axis is followed, however far from the base's: the
        // probes along the base's axis of a tall box (O3, seeds 1-3) pushed it 3.5-7 cm off
        // the base, those along the mesh's (up to 30° off) moved it 1-5 mm.
        let known = BoxKnowledge { max_turn_rad: f64::INFINITY, ..self.knowledge(&belief) };
        let Ok((c, _)) = Self::hemisphere(view) else { return };
        let cfg = self.mesh_pose_config(view, &belief);
        if let Ok(e) = mesh_pose::estimate_box(mesh, &cfg, &known)
            && let Some(p) = e.footprint_pose.as_ref().and_then(|p| convert::to_isometry(p).ok())
            && (p.translation.vector.xy() - c.coords.xy()).norm() <= self.cfg.max_estimate_shift_m
            && let Some(b) = self.belief.as_mut()
        {
            b.centre_xy = [p.translation.x, p.translation.y];
            b.long_yaw = crate::grasp::unwrap_half_turn(yaw_of(&p), b.long_yaw);
        }
    }

    /// From `current` (open) to 3 cm above the grasp `g`: open where the hand is, up before
    /// any lateral move (the fingers may be around the box), over, down. A turn of the hand
    /// on the way is made higher by the open thumb's hang below the palm: turned over the box
    /// at the hover's height, the thumb swept through its top (O3 standing on its end was
    /// toppled as the hand turned from the probes' axis onto the estimate's).
    fn approach(&mut self, current: &Isometry3<f64>, g: &Isometry3<f64>) {
        let travel = self.cfg.travel_speed_m_s;
        let hover = raised(g, 0.03);
        let turning = current.rotation.angle_to(&g.rotation) > self.cfg.turn_in_place_rad;
        let high_z = current.translation.z.max(hover.translation.z + if turning { self.cfg.thumb_hang_m } else { 0.0 });
        let up = Isometry3::from_parts(
            Translation3::new(current.translation.x, current.translation.y, high_z),
            current.rotation,
        );
        self.queue.push_back(waypoint(*current, 0.0, travel));
        self.queue.push_back(waypoint(up, 0.0, travel));
        if turning {
            let over = Isometry3::from_parts(
                Translation3::new(hover.translation.x, hover.translation.y, high_z),
                hover.rotation,
            );
            self.queue.push_back(untucked(over, travel));
        }
        self.queue.push_back(untucked(hover, travel));
    }

    /// Phase 2: the next probe, if the countdown leaves time for it. After the first grasp
    /// closure (the long sides near the middle: the axis, the centre across it), a long box's
    /// two ends are touched, the nearer first: the closures' finger row does not reach them,
    /// and without them the mesh runs on past the ends by up to 6 cm, so the middle of its
    /// extent was 1-2 cm off along the axis in most O1 and O2 trials. Then more closures, the
    /// most uncertain first.
    fn plan_probe(&mut self, view: &OperatorView<'_>) {
        let Some(b) = self.belief else { return };
        let remaining = view.trial.phase_remaining_s;
        if !self.tried.is_empty()
            && b.length_m >= self.cfg.end_touch_min_length_m
            && remaining >= self.cfg.end_touch_time_s
            && let Ok((c, _)) = Self::hemisphere(view)
        {
            let here = self.commanded_pose(view).translation.vector.xy();
            let end_at = |sign: f64| (self.end_face(&b, c, sign).xy() - here).norm();
            let next = [1.0, -1.0]
                .into_iter()
                .filter(|s| !self.ends_tried.contains(s))
                .min_by(|a, b| end_at(*a).total_cmp(&end_at(*b)));
            if let Some(sign) = next {
                self.ends_tried.push(sign);
                self.plan_end_touch(view, &b, c, sign);
                return;
            }
        }
        if remaining < self.cfg.probe_time_s {
            return;
        }
        // The first closure is at the middle (its finger row spans most of the long sides,
        // and gives the axis and the centre across it); the next ones where the mesh is the
        // most uncertain.
        let mesh = if self.tried.is_empty() { None } else { view.mesh };
        let Some(p) = probe::next_probe(&b, mesh, &self.tried) else { return };
        self.tried.push(probe::fraction_of(&b, &p));
        let g = self.hand.probe_tcp(&b.top_at(p.offset_m), b.long_yaw, Self::object(view));
        let current = self.commanded_pose(view);
        self.approach(&current, &g);
        self.queue.push_back(waypoint(g, 0.0, self.cfg.careful_speed_m_s));
        let mut close = waypoint(g, 1.0, self.cfg.careful_speed_m_s);
        close.dwell_s = 0.3;
        close.until_grip = true;
        self.queue.push_back(close);
        self.queue.push_back(waypoint(g, 0.0, self.cfg.careful_speed_m_s));
    }

    /// The start base's long axis (the marker's), its yaw and direction: the box lies along
    /// it within the base pocket's play. The belief's axis can be far off it after the first
    /// closure (O1, seed 1: 14° after one closure near an end).
    fn base_axis(&self, b: &Belief) -> (f64, Vector3<f64>) {
        let yaw = self.base_yaw.unwrap_or(b.long_yaw);
        (yaw, Vector3::new(yaw.cos(), yaw.sin(), 0.0))
    }

    /// Where the middle of an end face is expected on the table (`sign` +1: the end along the
    /// long axis, -1: the other): half the marker's length from the red hemisphere's centre
    /// along the start base's axis.
    fn end_face(&self, b: &Belief, centre: Point3<f64>, sign: f64) -> Vector3<f64> {
        centre.coords + self.base_axis(b).1 * (sign * 0.5 * b.length_m)
    }

    /// The hand pose commanded now (the view's, before the first command).
    fn commanded_pose(&self, view: &OperatorView<'_>) -> Isometry3<f64> {
        self.mover.as_ref().map_or(view.hand_pose, |m| m.pose)
    }

    /// Phase 2: an end face felt with the pads of the open hand, its palm turned to face the
    /// end ([`HandGeometry::facing_rotation`]) beside it, moving slowly along
    /// the long axis towards it until a finger feels it. Where the end is expected comes from
    /// the red hemisphere's centre and the start base's axis (the marker's footprint centred
    /// there), not the mesh, whose ends are what is not known yet; the pads stop on the first
    /// touch and back off, so the box is not pushed.
    fn plan_end_touch(&mut self, view: &OperatorView<'_>, b: &Belief, centre: Point3<f64>, sign: f64) {
        let (long_yaw, long) = self.base_axis(b);
        let face = self.end_face(b, centre, sign);
        let height = view.trial.target_height_m;
        let depth = if height.is_finite() && height > 0.0 {
            self.cfg.end_touch_depth_m.min(self.cfg.end_touch_max_depth_fraction * height)
        } else {
            self.cfg.end_touch_depth_m
        };
        let facing = -sign * long;
        // The fingers point down, tilted away from the robot as the grasp's point (across the
        // axis), the palm facing the end; the lowest fingertip is the one that feels. Straight
        // down, or level with the palm rolled onto its side, the arm's streaming IK met its
        // self-collision margin on the way from the grasp, and the joint-space recovery swept
        // the hand onto the table (O1, seed 1). The arm's IK streamed along the operator's
        // motion from the grasp to both ends and back: 45° and 60° off the vertical pass, 20°
        // and 30° (with this lean) and the tilt towards the robot do not.
        // They also lean towards the end, so the fingertip meets it before the rest of the
        // finger does: a straight finger parallel to the face met it along its last link, and
        // the skin, whose taxels are at the tip, felt nothing (O1, seed 1: the ring finger
        // was held back 1.1 cm by the face with no force rendered).
        let out = HandGeometry::palm_rotation(long_yaw) * Vector3::z();
        let (s, c) = self.cfg.end_touch_finger_tilt_rad.sin_cos();
        let down = out * s - Vector3::z() * c;
        let (s, c) = self.cfg.end_touch_finger_lean_rad.sin_cos();
        let rot = HandGeometry::facing_rotation(&(facing * c - down * s), &(down * c + facing * s));
        let lowest = (0..3)
            .min_by(|a, c| {
                (rot * self.hand.open_tips_in_tcp[*a]).z.total_cmp(&(rot * self.hand.open_tips_in_tcp[*c]).z)
            })
            .unwrap_or(2);
        let fingers = [lowest];
        let tips_z = b.top_z - depth;
        let standoff = self.cfg.tip_radius_m + self.cfg.end_touch_standoff_m;
        let at = |d: f64, z: f64| {
            let p = face - facing * d;
            self.hand.tcp_for_tips(&Point3::new(p.x, p.y, z), rot, &fingers)
        };
        let start = at(standoff, tips_z);
        let above = at(standoff, b.top_z + self.cfg.end_touch_clearance_m);
        let goal = at(self.cfg.tip_radius_m - self.cfg.end_touch_overreach_m, tips_z);
        let current = self.commanded_pose(view);
        let travel = self.cfg.travel_speed_m_s;
        // Open where the hand is, straight up (the fingers may be around the box) to the height
        // the upright hand's fingertips clear the top at, palm down there, then over the end
        // while turning upright, and down beside it. From one end to the other the hand turns
        // through palm down: the direct half turn about the fingers went through the palm
        // facing the robot, where the streaming IK took the wrist's other branch, and the
        // next grasp's descent met the self-collision margin (O1, seed 1).
        let up_at = Translation3::new(
            current.translation.x,
            current.translation.y,
            current.translation.z.max(above.translation.z),
        );
        let up = Isometry3::from_parts(up_at, current.rotation);
        let level = Isometry3::from_parts(up_at, HandGeometry::palm_rotation(long_yaw));
        self.queue.push_back(waypoint(current, 0.0, travel));
        self.queue.push_back(flat(up, travel));
        self.queue.push_back(flat(level, travel));
        self.queue.push_back(flat(above, travel));
        self.queue.push_back(flat(start, travel));
        let mut feel = flat(goal, self.cfg.end_touch_speed_m_s);
        feel.until_touch = true;
        feel.touch_hold_s = self.cfg.end_touch_hold_s;
        self.queue.push_back(feel);
        self.queue.push_back(flat(start, self.cfg.careful_speed_m_s));
        self.queue.push_back(flat(above, travel));
    }

    /// The estimate at the end of phase 2: the mesh's, else the belief probing left.
    fn make_estimate(&mut self, view: &OperatorView<'_>) -> Option<v1::PoseEstimate> {
        let b = self.belief?;
        let cfg = self.mesh_pose_config(view, &b);
        let known = self.knowledge(&b);
        let from_mesh = view.mesh.and_then(|m| mesh_pose::estimate_box(m, &cfg, &known).ok()).filter(|e| {
            let Ok((c, _)) = Self::hemisphere(view) else { return false };
            e.footprint_pose
                .as_ref()
                .and_then(|p| convert::to_isometry(p).ok())
                .is_some_and(|p| (p.translation.vector.xy() - c.coords.xy()).norm() <= self.cfg.max_estimate_shift_m)
        });
        let mut e = from_mesh.unwrap_or_else(|| {
            let pose = Isometry3::from_parts(
                Translation3::new(b.centre_xy[0], b.centre_xy[1], 0.0),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), b.long_yaw),
            );
            v1::PoseEstimate {
                footprint_pose: Some(convert::pose(&pose)),
                size_m: Some(v1::Vector3 { x: b.length_m, y: b.width_m, z: b.top_z }),
                contact_count: view.mesh.map_or(0, |m| m.contact_count),
                ..Default::default()
            }
        });
        e.trial_id = view.trial.trial_id.clone();
        Some(e)
    }

    /// Phase 3: grasp at the estimate, carry, align, place, release, retreat.
    fn plan_place(&mut self, view: &OperatorView<'_>, est: &v1::PoseEstimate) -> Result<(), AutopilotError> {
        let b = self.belief.ok_or_else(|| AutopilotError::View("no touch before phase 3".into()))?;
        let pose = est
            .footprint_pose
            .as_ref()
            .and_then(|p| convert::to_isometry(p).ok())
            .ok_or_else(|| AutopilotError::View("estimate without a pose".into()))?;
        let (_, _, target_yaw, target) = Self::marker(view)?;
        let yaw = crate::grasp::unwrap_half_turn(yaw_of(&pose), b.long_yaw);
        let top = Point3::new(pose.translation.x, pose.translation.y, b.top_z);
        let object = Self::object(view);
        let g = self.hand.grasp_tcp(&top, yaw, object);
        let current = self.commanded_pose(view);
        let (travel, careful) = (self.cfg.travel_speed_m_s, self.cfg.careful_speed_m_s);
        self.approach(&current, &g);
        self.queue.push_back(waypoint(g, 0.0, careful));
        let mut close = waypoint(g, 1.0, careful);
        close.dwell_s = self.cfg.settle_s;
        self.queue.push_back(close);
        let lift = raised(&g, self.cfg.lift_m);
        self.queue.push_back(waypoint(lift, 1.0, careful));
        // The box's motion from where it is believed to be to the marker, turning its long
        // axis onto the marker's (the nearer of the two directions).
        let turn = crate::grasp::unwrap_half_turn(target_yaw, yaw) - yaw;
        let from = Isometry3::from_parts(Translation3::new(top.x, top.y, 0.0), UnitQuaternion::identity());
        let to = Isometry3::from_parts(
            Translation3::new(target.translation.x, target.translation.y, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), turn),
        );
        let moved = to * from.inverse();
        let carry = moved * lift;
        self.queue.push_back(waypoint(carry, 1.0, travel * 0.6));
        let height = view.trial.target_height_m;
        let drop = if height.is_finite() && height > 0.0 { b.top_z - height } else { 0.0 };
        let place = raised(&(moved * g), self.cfg.release_height_m - drop);
        self.queue.push_back(waypoint(place, 1.0, careful));
        let mut open = waypoint(place, 0.0, careful);
        open.dwell_s = self.cfg.settle_s;
        self.queue.push_back(open);
        self.queue.push_back(waypoint(raised(&place, self.cfg.lift_m), 0.0, careful));
        self.stage = Stage::Placing;
        Ok(())
    }

    /// Executes the waypoint queue for `dt_s`.
    fn execute(&mut self, view: &OperatorView<'_>, dt_s: f64) {
        let Some(mover) = self.mover.as_mut() else { return };
        let Some(w) = self.queue.front() else { return };
        if w.until_touch {
            if view.any_touch() {
                // Stop where the hand is commanded now: the touch ends this motion.
                let since = *self.touch_since.get_or_insert(view.time_s);
                if view.time_s - since >= w.touch_hold_s {
                    self.queue.pop_front();
                    self.dwell_since = None;
                    self.touch_since = None;
                    return;
                }
            } else {
                self.touch_since = None;
            }
        }
        let lead = (mover.pose.translation.vector - view.hand_pose.translation.vector).norm();
        if lead > self.cfg.max_lead_m || mover.pose.rotation.angle_to(&view.hand_pose.rotation) > self.cfg.max_lead_rad
        {
            // Wait for the robot.
            return;
        }
        let (d, a) = mover.step(&w.pose, w.speed_m_s, self.cfg.turn_rad_s, dt_s);
        let gripped = w.until_grip && view.touching(3) && (0..3).any(|f| view.touching(f));
        let closed = gripped || mover.close(w.closure, self.cfg.close_rate_per_s, dt_s);
        let tucked = w.tuck.is_none_or(|t| mover.tuck_to(t, self.cfg.close_rate_per_s, dt_s));
        if d < 1e-4 && a < 1e-3 && closed && tucked {
            let since = *self.dwell_since.get_or_insert(view.time_s);
            if view.time_s - since >= w.dwell_s {
                self.queue.pop_front();
                self.dwell_since = None;
            }
        }
    }

    /// One decision: the commands for this instant.
    pub fn step(&mut self, view: &OperatorView<'_>) -> Result<OperatorCommands, AutopilotError> {
        if view.trial.trial_id != self.trial_id {
            self.reset();
            self.trial_id = view.trial.trial_id.clone();
        }
        let dt = self.last_time_s.map_or(0.0, |t| (view.time_s - t).clamp(0.0, 0.1));
        self.last_time_s = Some(view.time_s);
        if self.mover.is_none() {
            self.mover = Some(Mover::new(view.hand_pose));
        }
        let phase = view.phase();
        let mut offered = None;
        match (phase, self.stage) {
            (v1::TrialPhase::Explore, Stage::Idle) => self.plan_search(view)?,
            (v1::TrialPhase::Explore | v1::TrialPhase::Refine, Stage::Searching)
                if view.any_touch() || (phase == v1::TrialPhase::Refine && self.queue.is_empty()) =>
            {
                self.on_first_touch(view)?;
            }
            (v1::TrialPhase::Refine, Stage::Idle) => self.on_first_touch(view)?,
            // The glove felt a touch the protocol did not count: press again.
            (v1::TrialPhase::Explore, Stage::Touched) if self.queue.is_empty() => {
                if let Some(floor) = self.search_floor {
                    let mut down = flat(floor, self.cfg.careful_speed_m_s * 0.5);
                    down.until_touch = true;
                    self.queue.push_back(down);
                    self.stage = Stage::Searching;
                }
            }
            (v1::TrialPhase::Refine, Stage::Touched | Stage::Probing) if self.queue.is_empty() => {
                self.refresh_belief(view);
                self.plan_probe(view);
                self.stage = Stage::Probing;
            }
            (v1::TrialPhase::PickPlace, Stage::Touched | Stage::Probing | Stage::Searching | Stage::Idle) => {
                if self.belief.is_none() {
                    self.on_first_touch(view)?;
                }
                self.queue.clear();
                self.dwell_since = None;
                if let Some(e) = self.make_estimate(view) {
                    self.plan_place(view, &e)?;
                    self.estimate = Some(e);
                }
            }
            (v1::TrialPhase::PickPlace, Stage::Placing) if self.queue.is_empty() => self.stage = Stage::Finished,
            _ => {}
        }
        if !self.estimate_sent
            && let Some(e) = &self.estimate
        {
            self.estimate_sent = true;
            offered = Some(e.clone());
        }
        self.execute(view, dt);
        let mover = self.mover.as_ref().ok_or_else(|| AutopilotError::View("no hand pose".into()))?;
        let in_base = view.robot_base.inverse() * mover.pose;
        Ok(OperatorCommands {
            arm: v1::ArmCommand {
                header: None,
                target_pose: Some(convert::pose(&in_base)),
                enable: true,
                hold: false,
                frame: teleop_kinematics::names::HAND_TCP.to_owned(),
                energy_j: 0.0,
            },
            hand: v1::HandCommand {
                header: None,
                glove_angles_rad: Vec::new(),
                joint_targets_rad: hand_posture(Self::object(view), mover.closure, mover.tuck).to_vec(),
                enable: true,
                hold: false,
                energy_j: Vec::new(),
            },
            estimate: offered,
        })
    }

    /// The first touch: the top face is where the touching fingertips are.
    fn on_first_touch(&mut self, view: &OperatorView<'_>) -> Result<(), AutopilotError> {
        let (c, _) = Self::hemisphere(view)?;
        let (length, width, long_yaw, _) = Self::marker(view)?;
        let touching: Vec<f64> =
            (0..4).filter(|f| view.touching(*f)).map(|f| view.fingertips_m[f].z - self.cfg.tip_radius_m).collect();
        let top = if touching.is_empty() {
            // The search reached the floor without a touch the glove rendered: the marker's
            // height stands for the object's.
            c.z + view.trial.target_height_m
        } else {
            touching.iter().copied().fold(f64::INFINITY, f64::min)
        };
        self.top_z = Some(top);
        self.base_yaw = Some(long_yaw);
        self.belief = Some(Belief { centre_xy: [c.x, c.y], long_yaw, top_z: top, length_m: length, width_m: width });
        self.queue.clear();
        self.dwell_since = None;
        // Back off a few millimetres and rest there until phase 2 begins.
        if let Some(m) = &self.mover {
            let hold = raised(&m.pose, 0.004);
            self.queue.push_back(waypoint(hold, 0.0, self.cfg.careful_speed_m_s));
        }
        self.stage = Stage::Touched;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grasp::THUMB_TUCKED;

    fn trial() -> v1::TrialState {
        let target = Isometry3::from_parts(
            Translation3::new(0.45, 0.11, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2),
        );
        v1::TrialState {
            trial_id: "t".into(),
            object: v1::ObjectConfig::O2 as i32,
            phase: v1::TrialPhase::Explore as i32,
            phase_remaining_s: 60.0,
            target_pose: Some(convert::pose(&target)),
            target_footprint_m: Some(v1::Vector3 { x: 0.155, y: 0.0825, z: 0.0 }),
            prior_center_m: Some(v1::Vector3 { x: 0.45, y: -0.11, z: 0.0 }),
            prior_radius_m: 0.12,
            target_height_m: 0.055,
            ..Default::default()
        }
    }

    fn view<'a>(
        t: f64,
        hand: Isometry3<f64>,
        forces: &'a v1::FingerForces,
        trial: &'a v1::TrialState,
    ) -> OperatorView<'a> {
        OperatorView {
            time_s: t,
            robot_base: Isometry3::identity(),
            arm_q_rad: [0.0; 6],
            hand_q_rad: [0.0; 16],
            hand_pose: hand,
            fingertips_m: [Point3::origin(); 4],
            finger_forces: forces,
            mesh: None,
            trial,
        }
    }

    fn commanded(c: &OperatorCommands) -> Isometry3<f64> {
        convert::to_isometry(c.arm.target_pose.as_ref().expect("pose")).expect("valid")
    }

    #[test]
    fn the_command_waits_for_a_robot_that_does_not_follow_and_goes_on_when_it_does() {
        let mut pilot = Autopilot::new(AutopilotConfig::default()).expect("pilot");
        let (forces, trial) = (v1::FingerForces::default(), trial());
        let start = Isometry3::from_parts(Translation3::new(0.3, 0.1, 0.35), UnitQuaternion::identity());
        // The robot stays where it is for 3 s: the command gets at most the lead (and one
        // step) ahead of it, however long the operator keeps moving.
        let mut last = start;
        for k in 0..1500 {
            let c = pilot.step(&view(f64::from(k) * 0.002, start, &forces, &trial)).expect("step");
            last = commanded(&c);
            let lead = (last.translation.vector - start.translation.vector).norm();
            assert!(lead <= 0.03 + 0.12 * 0.002 + 1e-9, "{lead}");
        }
        assert!(last.rotation.angle_to(&start.rotation) <= 0.25 + 0.8 * 0.002 + 1e-9);
        // The robot catches up: the command moves on towards the search.
        let c = pilot.step(&view(3.002, last, &forces, &trial)).expect("step");
        assert!((commanded(&c).translation.vector - last.translation.vector).norm() > 1e-5);
    }

    /// O1's trial in phase 2 after the first touch and one closure at the middle.
    fn pilot_after_one_closure(
        object: v1::ObjectConfig,
        footprint: (f64, f64),
        height: f64,
    ) -> (Autopilot, v1::TrialState) {
        let mut pilot = Autopilot::new(AutopilotConfig::default()).expect("pilot");
        let trial = v1::TrialState {
            object: object as i32,
            phase: v1::TrialPhase::Refine as i32,
            phase_remaining_s: 15.0,
            target_footprint_m: Some(v1::Vector3 { x: footprint.0, y: footprint.1, z: 0.0 }),
            target_height_m: height,
            ..trial()
        };
        let long_yaw = std::f64::consts::FRAC_PI_2;
        // The belief's axis is off the base's (one closure's mesh): the ends are sought along
        // the base's.
        pilot.belief = Some(Belief {
            centre_xy: [0.44, -0.12],
            long_yaw: long_yaw + 0.2,
            top_z: 0.01 + height,
            length_m: footprint.0,
            width_m: footprint.1,
        });
        pilot.base_yaw = Some(long_yaw);
        pilot.tried.push(0.0);
        pilot.stage = Stage::Probing;
        let hand = Isometry3::from_parts(Translation3::new(0.37, -0.11, 0.2), HandGeometry::palm_rotation(long_yaw));
        pilot.mover = Some(Mover::new(hand));
        (pilot, trial)
    }

    #[test]
    fn a_long_box_s_two_ends_are_felt_after_the_first_closure_then_closures_go_on() {
        let (mut pilot, trial) = pilot_after_one_closure(v1::ObjectConfig::O1, (0.155, 0.055), 0.0825);
        let forces = v1::FingerForces::default();
        let hand = pilot.mover.as_ref().expect("mover").pose;
        let mut felt = Vec::new();
        for _ in 0..2 {
            pilot.queue.clear();
            pilot.plan_probe(&view(0.0, hand, &forces, &trial));
            let feel = pilot.queue.iter().find(|w| w.until_touch).expect("a guarded motion");
            // The pads face along the base's axis, the lowest fingertip goes from beside the
            // expected end to past it, below the top and above the base's edge.
            let facing = feel.pose.rotation * Vector3::x();
            assert!((facing.y.abs() - 20f64.to_radians().cos()).abs() < 1e-9, "{facing}");
            let tips: Vec<Point3<f64>> = pilot.hand.open_tips_in_tcp.iter().take(3).map(|t| feel.pose * t).collect();
            let lowest = tips.iter().min_by(|a, b| a.z.total_cmp(&b.z)).expect("tips");
            assert!((lowest.x - 0.45).abs() < 1e-9, "{lowest}");
            let face_y = -0.11 + facing.y.signum() * -0.0775;
            let past = (lowest.y - face_y) * facing.y.signum();
            assert!((past - (0.012 - 0.012)).abs() < 1e-9, "the pad goes 1.2 cm past the face: {past}");
            assert!((lowest.z - (0.0925 - 0.0248)).abs() < 1e-3, "{lowest}");
            felt.push(facing.y.signum());
            assert!(pilot.queue.iter().all(|w| w.closure == 0.0 && w.tuck == Some(1.0) || w.tuck.is_none()));
        }
        assert_eq!(felt.len(), 2);
        assert!(felt[0] != felt[1], "both ends: {felt:?}");
        // Then closures again.
        pilot.queue.clear();
        pilot.plan_probe(&view(0.0, hand, &forces, &trial));
        assert!(!pilot.queue.is_empty() && pilot.queue.iter().all(|w| !w.until_touch));
        assert_eq!(pilot.tried.len(), 2);
    }

    #[test]
    fn an_end_touch_ends_on_a_touch_that_lasts_not_on_a_blip() {
        let (mut pilot, trial) = pilot_after_one_closure(v1::ObjectConfig::O1, (0.155, 0.055), 0.0825);
        let hand = pilot.mover.as_ref().expect("mover").pose;
        let none = v1::FingerForces::default();
        pilot.plan_probe(&view(0.0, hand, &none, &trial));
        while pilot.queue.front().is_some_and(|w| !w.until_touch) {
            pilot.queue.pop_front();
        }
        let queued = pilot.queue.len();
        // The robot is where the command is: the motion is not held back by the lead.
        let touch = v1::FingerForces { in_contact: vec![true, false, false, false], ..Default::default() };
        let mut t = 1.0;
        let mut step = |pilot: &mut Autopilot, f: &v1::FingerForces| {
            let at = pilot.mover.as_ref().expect("mover").pose;
            pilot.execute(&view(t, at, f, &trial), 0.002);
            t += 0.002;
        };
        for _ in 0..5 {
            step(&mut pilot, &touch);
        }
        step(&mut pilot, &none);
        assert_eq!(pilot.queue.len(), queued, "a 10 ms touch does not end it");
        for _ in 0..20 {
            step(&mut pilot, &touch);
        }
        assert_eq!(pilot.queue.len(), queued - 1, "a 40 ms touch does");
    }

    #[test]
    fn a_short_box_is_not_felt_at_its_ends() {
        let (mut pilot, trial) = pilot_after_one_closure(v1::ObjectConfig::O3, (0.0825, 0.055), 0.155);
        let forces = v1::FingerForces::default();
        let hand = pilot.mover.as_ref().expect("mover").pose;
        pilot.plan_probe(&view(0.0, hand, &forces, &trial));
        assert!(!pilot.queue.is_empty() && pilot.queue.iter().all(|w| !w.until_touch));
        assert!(pilot.ends_tried.is_empty());
    }

    #[test]
    fn the_search_tucks_the_thumb_and_the_grasp_untucks_it() {
        let mut pilot = Autopilot::new(AutopilotConfig::default()).expect("pilot");
        let (forces, trial) = (v1::FingerForces::default(), trial());
        let mut hand = Isometry3::from_parts(Translation3::new(0.3, 0.1, 0.35), UnitQuaternion::identity());
        let mut thumb = [0.0; 4];
        // A robot that follows exactly: after 2 s of the search the thumb is tucked.
        for k in 0..1000 {
            let c = pilot.step(&view(f64::from(k) * 0.002, hand, &forces, &trial)).expect("step");
            hand = commanded(&c);
            thumb.copy_from_slice(&c.hand.joint_targets_rad[12..16]);
        }
        assert_eq!(pilot.stage(), Stage::Searching);
        assert!(thumb.iter().zip(THUMB_TUCKED).all(|(a, b)| (a - b).abs() < 1e-9), "{thumb:?}");
        // Phase 2 begins after a touch: the probe's hover brings the thumb out again.
        let touching = v1::FingerForces { in_contact: vec![false, true, false, false], ..Default::default() };
        let refine = v1::TrialState { phase: v1::TrialPhase::Refine as i32, ..trial.clone() };
        for k in 1000..5000 {
            let c = pilot
                .step(&view(f64::from(k) * 0.002, hand, if k < 1010 { &touching } else { &forces }, &refine))
                .expect("step");
            hand = commanded(&c);
            thumb.copy_from_slice(&c.hand.joint_targets_rad[12..16]);
            // The trial is O2's: its own open thumb.
            if thumb == crate::grasp::WIDE_OPEN.1 {
                return;
            }
        }
        panic!("the thumb stayed tucked: {thumb:?}");
    }
}
