//! The `contacts` service: where the fingertips touch, in the world frame, for the GP
//! estimator.
//!
//! For each fingertip a tactile frame reports in contact, the touching taxel's frame (from
//! `urdf/ur5_allegro.urdf`, `<finger>_taxel_<k>`) is placed by forward kinematics of the arm
//! joints (`ARM_STATE`) and hand joints (`HAND_STATE`) *at the reading's time* (the frame's
//! time of validity, the sensor's own stamp), and the robot's base pose on the table. Both
//! joint streams are kept for `history_ms` by their source stamps ([`StateHistory`]) and
//! interpolated at the reading's time: placing a reading with the newest posture instead puts
//! it where the finger is when the frame is processed, which on a loaded host is centimetres
//! from where it was when it touched.
//!
//! A reading newer than the newest state waits (up to `max_wait_ms` past its stamp) for the
//! states that bracket it; one older than the history, stamped in the future (beyond
//! `max_future_ms` of this host's clock), unstamped, or between two states more than
//! `max_gap_ms` apart is dropped, counted by reason, and named in the health report.
//!
//! A point is kept only if it is farther than `min_spacing_m` (1 cm, as the group's code) from
//! every point kept since the last trial reset; new points go out on `CONTACTS` (bulk: never
//! dropped). The normal published is the object's outward normal estimate: minus the taxel's
//! outward skin normal.

use std::{collections::VecDeque, path::PathBuf, time::Duration};

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use teleop_bus::{
    Bus, Service, Shutdown, SubscribeOptions, health::HealthReporter, keys, now_ns, service::ServiceError,
};
use teleop_kinematics::{LinkId, Model, Poses, names};
use teleop_msgs::v1;
use tracing::warn;

use crate::state_history::{LookupError, PushError, StateHistory};

pub const SERVICE: &str = "contacts";

/// The `[follower.contacts]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ContactDetectorConfig {
    /// A new point is kept only if farther than this from every kept one, m.
    pub min_spacing_m: f64,
    /// The robot's base on the table (as in the twin's configuration): x, y, z and yaw.
    pub robot_base_xyz_m: [f64; 3],
    pub robot_base_yaw_rad: f64,
    /// The robot description; none: the one built into the binary.
    pub urdf: Option<PathBuf>,
    /// Shift of the point along the taxel's outward normal (e.g. the skin's thickness), m.
    pub skin_offset_m: f64,
    /// Arm and hand states kept, by their stamps, to place readings at their own time, ms.
    pub history_ms: f64,
    /// A reading newer than the newest state waits this long past its stamp for the states
    /// around it, then is dropped, ms.
    pub max_wait_ms: f64,
    /// Two states farther apart than this are not interpolated between, ms.
    pub max_gap_ms: f64,
    /// A reading stamped more than this ahead of this host's clock is dropped, ms.
    pub max_future_ms: f64,
    /// Readings waiting for states at most; beyond, the oldest is dropped.
    pub max_pending: usize,
    /// Points kept for the spacing test (the oldest are forgotten beyond this).
    pub max_kept: usize,
}

impl Default for ContactDetectorConfig {
    fn default() -> Self {
        Self {
            min_spacing_m: 0.01,
            robot_base_xyz_m: [0.0; 3],
            robot_base_yaw_rad: 0.0,
            urdf: None,
            skin_offset_m: 0.0,
            history_ms: 2000.0,
            max_wait_ms: 500.0,
            max_gap_ms: 100.0,
            max_future_ms: 50.0,
            max_pending: 512,
            max_kept: 20_000,
        }
    }
}

impl ContactDetectorConfig {
    pub fn validate(&self) -> Result<(), String> {
        if !(self.min_spacing_m.is_finite() && self.min_spacing_m >= 0.0) {
            return Err(format!("min_spacing_m {} must be ≥ 0", self.min_spacing_m));
        }
        for (name, v) in [
            ("history_ms", self.history_ms),
            ("max_wait_ms", self.max_wait_ms),
            ("max_gap_ms", self.max_gap_ms),
            ("max_future_ms", self.max_future_ms),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} {v} must be positive"));
            }
        }
        if self.max_wait_ms >= self.history_ms {
            return Err(format!(
                "max_wait_ms {} must be shorter than history_ms {}: a reading that waited would be older than the history",
                self.max_wait_ms, self.history_ms
            ));
        }
        if !self.skin_offset_m.is_finite() {
            return Err("skin_offset_m must be finite".into());
        }
        if !(self.robot_base_xyz_m.iter().all(|v| v.is_finite()) && self.robot_base_yaw_rad.is_finite()) {
            return Err("the robot base pose must be finite".into());
        }
        if self.max_pending == 0 || self.max_kept == 0 {
            return Err("max_pending and max_kept must be at least 1".into());
        }
        Ok(())
    }
}

/// Why a reading placed no contact, or a state was not taken.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DetectError {
    #[error("tactile frame without a time stamp")]
    Unstamped,
    #[error("tactile frame stamped {ahead_ms:.1} ms in the future")]
    FutureStamp { ahead_ms: f64 },
    #[error("reading {behind_ms:.1} ms older than the oldest {what} state kept")]
    TooOld { what: &'static str, behind_ms: f64 },
    #[error("no {what} state at or after the reading within {waited_ms:.0} ms")]
    NoState { what: &'static str, waited_ms: f64 },
    #[error("the {what} states around the reading are {gap_ms:.1} ms apart")]
    Gap { what: &'static str, gap_ms: f64 },
    #[error("more than {0} readings waiting for states: the oldest dropped")]
    Backlog(usize),
    #[error("{what} state refused: {error}")]
    BadState { what: &'static str, error: PushError },
    #[error("kinematics: {0}")]
    Kinematics(String),
}

/// What the detector counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DetectorCounters {
    pub frames: u64,
    pub touches: u64,
    pub published: u64,
    /// Touches within the spacing of a kept point.
    pub too_close: u64,
    /// Frames with touches that placed nothing (the sum of the reasons below).
    pub skipped_frames: u64,
    pub dropped_unstamped: u64,
    pub dropped_future: u64,
    pub dropped_too_old: u64,
    pub dropped_no_state: u64,
    pub dropped_gap: u64,
    pub dropped_backlog: u64,
    pub dropped_kinematics: u64,
    /// Frames that had to wait for the states after them.
    pub waited: u64,
    /// Arm or hand states refused (malformed, unstamped, out of order).
    pub bad_states: u64,
    /// Touches on a taxel the robot description has no frame for.
    pub unknown_taxels: u64,
    pub resets: u64,
}

impl DetectorCounters {
    fn count_drop(&mut self, e: &DetectError) {
        self.skipped_frames += 1;
        let c = match e {
            DetectError::Unstamped => &mut self.dropped_unstamped,
            DetectError::FutureStamp { .. } => &mut self.dropped_future,
            DetectError::TooOld { .. } => &mut self.dropped_too_old,
            DetectError::NoState { .. } => &mut self.dropped_no_state,
            DetectError::Gap { .. } => &mut self.dropped_gap,
            DetectError::Backlog(_) => &mut self.dropped_backlog,
            DetectError::Kinematics(_) => &mut self.dropped_kinematics,
            DetectError::BadState { .. } => &mut self.bad_states,
        };
        *c += 1;
    }

    /// Name/value pairs for the health report.
    #[must_use]
    pub fn values(&self) -> [(&'static str, u64); 16] {
        [
            ("frames", self.frames),
            ("touches", self.touches),
            ("published", self.published),
            ("too_close", self.too_close),
            ("skipped_frames", self.skipped_frames),
            ("dropped_unstamped", self.dropped_unstamped),
            ("dropped_future", self.dropped_future),
            ("dropped_too_old", self.dropped_too_old),
            ("dropped_no_state", self.dropped_no_state),
            ("dropped_gap", self.dropped_gap),
            ("dropped_backlog", self.dropped_backlog),
            ("dropped_kinematics", self.dropped_kinematics),
            ("waited", self.waited),
            ("bad_states", self.bad_states),
            ("unknown_taxels", self.unknown_taxels),
            ("resets", self.resets),
        ]
    }
}

/// A reading with touches, waiting for the states around its time.
#[derive(Debug)]
struct Pending {
    t_ns: i64,
    waited: bool,
    sensors: Vec<v1::TactileSensor>,
}

/// What one [`ContactDetector::poll`] produced.
#[derive(Debug, Default)]
pub struct Placed {
    pub points: Vec<v1::ContactPoint>,
    /// Readings dropped, with the reason.
    pub dropped: Vec<DetectError>,
}

/// The pure part: joint states and tactile frames in, new contact points out.
pub struct ContactDetector {
    cfg: ContactDetectorConfig,
    model: Model,
    poses: Poses,
    q: Vec<f64>,
    arm_dofs: [usize; 6],
    hand_dofs: [usize; 16],
    /// Taxel frame ids per finger, in taxel order.
    taxels: [Vec<LinkId>; 4],
    base: Isometry3<f64>,
    arm: StateHistory,
    hand: StateHistory,
    pending: VecDeque<Pending>,
    kept: Vec<Vector3<f64>>,
    pub counters: DetectorCounters,
}

impl std::fmt::Debug for ContactDetector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ContactDetector")
            .field("kept", &self.kept.len())
            .field("pending", &self.pending.len())
            .field("counters", &self.counters)
            .finish_non_exhaustive()
    }
}

fn finger_index(f: i32) -> Option<usize> {
    match v1::Finger::try_from(f).ok()? {
        v1::Finger::Index => Some(0),
        v1::Finger::Middle => Some(1),
        v1::Finger::Ring => Some(2),
        v1::Finger::Thumb => Some(3),
        v1::Finger::Unspecified => None,
    }
}

fn finger_enum(i: usize) -> v1::Finger {
    [v1::Finger::Index, v1::Finger::Middle, v1::Finger::Ring, v1::Finger::Thumb]
        .get(i)
        .copied()
        .unwrap_or(v1::Finger::Unspecified)
}

/// The source time of a message: its time of validity, or its publication time without one.
fn source_ns(h: Option<&v1::Header>) -> i64 {
    h.map_or(0, |h| if h.valid_ns != 0 { h.valid_ns } else { h.stamp_ns })
}

#[allow(clippy::cast_precision_loss)]
fn ms(ns: i64) -> f64 {
    ns as f64 / 1e6
}

#[allow(clippy::cast_possible_truncation)]
fn ns(ms: f64) -> i64 {
    (ms * 1e6) as i64
}

impl ContactDetector {
    pub fn new(cfg: ContactDetectorConfig) -> Result<Self, String> {
        cfg.validate()?;
        let model = match &cfg.urdf {
            Some(p) => Model::from_urdf_file(p).map_err(|e| e.to_string())?,
            None => Model::ur5_allegro().map_err(|e| e.to_string())?,
        };
        let dof = |n: &str| model.dof_index(n).map_err(|e| e.to_string());
        let mut arm_dofs = [0; 6];
        for (d, n) in arm_dofs.iter_mut().zip(names::ARM_JOINTS) {
            *d = dof(n)?;
        }
        let mut hand_dofs = [0; 16];
        for (d, n) in hand_dofs.iter_mut().zip(names::HAND_JOINTS) {
            *d = dof(n)?;
        }
        let taxels: [Vec<LinkId>; 4] = std::array::from_fn(|f| {
            (0..).map_while(|k| names::taxel_frame(f, k).and_then(|n| model.frame(&n).ok())).collect()
        });
        if taxels.iter().any(Vec::is_empty) {
            return Err("the robot description has no taxel frames (<finger>_taxel_<k>)".into());
        }
        let base = Isometry3::from_parts(
            Translation3::new(cfg.robot_base_xyz_m[0], cfg.robot_base_xyz_m[1], cfg.robot_base_xyz_m[2]),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), cfg.robot_base_yaw_rad),
        );
        let (window, gap) = (ns(cfg.history_ms), ns(cfg.max_gap_ms));
        Ok(Self {
            poses: model.new_poses(),
            q: model.reference_configuration(),
            model,
            arm_dofs,
            hand_dofs,
            taxels,
            base,
            arm: StateHistory::new(6, window, gap),
            hand: StateHistory::new(16, window, gap),
            pending: VecDeque::new(),
            kept: Vec::new(),
            counters: DetectorCounters::default(),
            cfg,
        })
    }

    /// Forgets the kept points and the readings still waiting (a new trial).
    pub fn reset(&mut self) {
        self.kept.clear();
        self.pending.clear();
        self.counters.resets += 1;
    }

    #[must_use]
    pub fn kept(&self) -> &[Vector3<f64>] {
        &self.kept
    }

    /// Readings waiting for the states around their time.
    #[must_use]
    pub fn pending(&self) -> usize {
        self.pending.len()
    }

    /// World pose of taxel `k` of finger `f` at the posture of the last placed reading.
    #[must_use]
    pub fn taxel_pose(&self, f: usize, k: usize) -> Option<Isometry3<f64>> {
        self.taxels.get(f)?.get(k).map(|id| self.base * self.poses.get(*id))
    }

    /// Adds a measured arm state to the history.
    pub fn on_arm_state(&mut self, s: &v1::ArmState) -> Result<(), DetectError> {
        let r = self.arm.push(source_ns(s.header.as_ref()), &s.joint_positions_rad);
        self.state_pushed("arm", r)
    }

    /// Adds a measured hand state to the history. A hand without its position stream
    /// (`DISCONNECTED`) measured nothing: its state is not taken.
    pub fn on_hand_state(&mut self, s: &v1::HandState) -> Result<(), DetectError> {
        if s.mode == v1::HandMode::Disconnected as i32 {
            return Ok(());
        }
        let r = self.hand.push(source_ns(s.header.as_ref()), &s.joint_positions_rad);
        self.state_pushed("hand", r)
    }

    fn state_pushed(&mut self, what: &'static str, r: Result<bool, PushError>) -> Result<(), DetectError> {
        r.map(|_| ()).map_err(|error| {
            self.counters.bad_states += 1;
            DetectError::BadState { what, error }
        })
    }

    /// Takes a tactile frame received at `now_ns` (this host's clock). A frame without a touch
    /// needs no posture and is done; one with touches waits for [`Self::poll`], unless its
    /// stamp already rules it out (the error says why; it is counted).
    pub fn on_frame(&mut self, frame: &v1::TactileFrame, now_ns: i64) -> Result<(), DetectError> {
        self.counters.frames += 1;
        let sensors: Vec<v1::TactileSensor> = frame.sensors.iter().filter(|s| s.in_contact).cloned().collect();
        if sensors.is_empty() {
            return Ok(());
        }
        let t_ns = source_ns(frame.header.as_ref());
        let refused = if t_ns <= 0 {
            Some(DetectError::Unstamped)
        } else if t_ns - now_ns > ns(self.cfg.max_future_ms) {
            Some(DetectError::FutureStamp { ahead_ms: ms(t_ns - now_ns) })
        } else {
            None
        };
        if let Some(e) = refused {
            self.counters.count_drop(&e);
            return Err(e);
        }
        let mut result = Ok(());
        if self.pending.len() >= self.cfg.max_pending {
            self.pending.pop_front();
            let e = DetectError::Backlog(self.cfg.max_pending);
            self.counters.count_drop(&e);
            result = Err(e);
        }
        self.pending.push_back(Pending { t_ns, waited: false, sensors });
        result
    }

    /// The posture of `history` at `t_ns`, or why it cannot be had now (`Ok(None)`: not yet,
    /// wait).
    fn lookup(
        history: &StateHistory,
        what: &'static str,
        t_ns: i64,
        now_ns: i64,
        max_wait_ns: i64,
        out: &mut [f64],
    ) -> Result<Option<()>, DetectError> {
        match history.at(t_ns, out) {
            Ok(()) => Ok(Some(())),
            Err(LookupError::TooOld { behind_ns }) => Err(DetectError::TooOld { what, behind_ms: ms(behind_ns) }),
            Err(LookupError::Gap { gap_ns }) => Err(DetectError::Gap { what, gap_ms: ms(gap_ns) }),
            Err(LookupError::Empty | LookupError::NotYet { .. }) if now_ns - t_ns > max_wait_ns => {
                Err(DetectError::NoState { what, waited_ms: ms(now_ns - t_ns) })
            }
            Err(LookupError::Empty | LookupError::NotYet { .. }) => Ok(None),
        }
    }

    /// Places every waiting reading whose time the arm and hand histories now cover, in
    /// arrival order, and drops those that waited too long or fell out of the histories.
    pub fn poll(&mut self, now_ns: i64) -> Placed {
        let mut out = Placed::default();
        let max_wait = ns(self.cfg.max_wait_ms);
        let (mut arm_q, mut hand_q) = ([0.0; 6], [0.0; 16]);
        while let Some(front) = self.pending.front_mut() {
            let t = front.t_ns;
            let looked = Self::lookup(&self.arm, "arm", t, now_ns, max_wait, &mut arm_q)
                .and_then(|a| Ok(a.zip(Self::lookup(&self.hand, "hand", t, now_ns, max_wait, &mut hand_q)?)));
            match looked {
                Ok(None) => {
                    // Readings behind it are newer: they wait too.
                    if !front.waited {
                        front.waited = true;
                        self.counters.waited += 1;
                    }
                    break;
                }
                Ok(Some(_)) => {
                    let Some(p) = self.pending.pop_front() else { break };
                    match self.place(&p.sensors, p.t_ns, &arm_q, &hand_q) {
                        Ok(points) => out.points.extend(points),
                        Err(e) => {
                            self.counters.count_drop(&e);
                            out.dropped.push(e);
                        }
                    }
                }
                Err(e) => {
                    self.pending.pop_front();
                    self.counters.count_drop(&e);
                    out.dropped.push(e);
                }
            }
        }
        out
    }

    /// The new contact points of the touching `sensors` of a reading at `t_ns`, with the arm
    /// and hand at `arm_q`, `hand_q`.
    fn place(
        &mut self,
        sensors: &[v1::TactileSensor],
        t_ns: i64,
        arm_q: &[f64; 6],
        hand_q: &[f64; 16],
    ) -> Result<Vec<v1::ContactPoint>, DetectError> {
        for (d, v) in self.arm_dofs.iter().zip(arm_q) {
            self.q[*d] = *v;
        }
        for (d, v) in self.hand_dofs.iter().zip(hand_q) {
            self.q[*d] = *v;
        }
        self.model.forward_kinematics(&self.q, &mut self.poses).map_err(|e| DetectError::Kinematics(e.to_string()))?;
        let mut out = Vec::new();
        for s in sensors {
            self.counters.touches += 1;
            let Some(f) = finger_index(s.finger) else {
                self.counters.unknown_taxels += 1;
                continue;
            };
            let Some(pose) = self.taxel_pose(f, s.contact_taxel as usize) else {
                self.counters.unknown_taxels += 1;
                continue;
            };
            let skin_normal = pose.rotation * Vector3::z();
            let p = pose.translation.vector + self.cfg.skin_offset_m * skin_normal;
            let spacing2 = self.cfg.min_spacing_m * self.cfg.min_spacing_m;
            if self.kept.iter().any(|k| (k - p).norm_squared() <= spacing2) {
                self.counters.too_close += 1;
                continue;
            }
            if self.kept.len() >= self.cfg.max_kept {
                self.kept.remove(0);
            }
            self.kept.push(p);
            let n = -skin_normal;
            out.push(v1::ContactPoint {
                position_m: Some(v1::Vector3 { x: p.x, y: p.y, z: p.z }),
                normal: Some(v1::Vector3 { x: n.x, y: n.y, z: n.z }),
                finger: finger_enum(f) as i32,
                taxel: s.contact_taxel,
                force_n: s.normal_force_n,
                stamp_ns: t_ns,
            });
        }
        self.counters.published += out.len() as u64;
        Ok(out)
    }
}

#[derive(Debug)]
pub struct ContactDetectorService {
    cfg: ContactDetectorConfig,
}

impl ContactDetectorService {
    pub fn new(cfg: ContactDetectorConfig) -> Result<Self, String> {
        ContactDetector::new(cfg.clone())?;
        Ok(Self { cfg })
    }
}

fn note(last: &mut Option<DetectError>, r: Result<(), DetectError>) {
    if let Err(e) = r {
        *last = Some(e);
    }
}

/// Queue of joint states per stream: enough for a loaded second at the hand's 333 Hz.
const STATE_QUEUE: usize = 1024;

impl Service for ContactDetectorService {
    fn name(&self) -> &'static str {
        SERVICE
    }

    async fn run(self, bus: Bus, shutdown: Shutdown) -> Result<(), ServiceError> {
        let mut detector = ContactDetector::new(self.cfg)?;
        let _presence = bus.declare_presence(SERVICE).await?;
        let mut health = HealthReporter::new(&bus, SERVICE).await?;
        let publisher = bus.publisher(&keys::CONTACTS, SERVICE).await?;
        let frames = bus.subscriber(&keys::TACTILE_FRAMES, SubscribeOptions::default().queue(256)).await?;
        // Every state, not the latest: the history interpolates between them.
        let arm_sub = bus.subscriber(&keys::ARM_STATE, SubscribeOptions::default().queue(STATE_QUEUE)).await?;
        let hand_sub = bus.subscriber(&keys::HAND_STATE, SubscribeOptions::default().queue(STATE_QUEUE)).await?;
        let trial = bus.subscriber(&keys::TRIAL_COMMAND, SubscribeOptions::default().queue(64)).await?;
        let mut last_error: Option<DetectError> = None;
        let mut publish_errors = 0u64;
        let mut health_tick = tokio::time::interval(Duration::from_secs(1));
        // Readings waiting for states are dropped on time even when no state comes.
        let mut poll_tick = tokio::time::interval(Duration::from_millis(50));
        poll_tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            tokio::select! {
                () = shutdown.wait() => break,
                a = arm_sub.recv() => note(&mut last_error, detector.on_arm_state(&a)),
                h = hand_sub.recv() => note(&mut last_error, detector.on_hand_state(&h)),
                cmd = trial.recv() => if cmd.kind == v1::TrialCommandKind::Reset as i32 { detector.reset(); },
                frame = frames.recv() => {
                    // The states already here first: they may cover this reading.
                    while let Some(a) = arm_sub.try_recv() { note(&mut last_error, detector.on_arm_state(&a)); }
                    while let Some(h) = hand_sub.try_recv() { note(&mut last_error, detector.on_hand_state(&h)); }
                    note(&mut last_error, detector.on_frame(&frame, now_ns()));
                }
                _ = poll_tick.tick() => {}
                _ = health_tick.tick() => {
                    let (state, issues) = match &last_error {
                        None => (v1::HealthState::Ok, Vec::new()),
                        Some(e) => (v1::HealthState::Warn, vec![format!("touches not placed: {e}")]),
                    };
                    last_error = None;
                    let mut values = detector.counters.values().to_vec();
                    values.push(("publish_errors", publish_errors));
                    values.push(("pending", detector.pending() as u64));
                    if let Err(e) = health.report(state, issues, &values).await {
                        warn!("contacts: health not reported: {e}");
                    }
                    continue;
                }
            }
            if detector.pending() == 0 {
                continue;
            }
            let placed = detector.poll(now_ns());
            if let Some(e) = placed.dropped.last() {
                last_error = Some(e.clone());
            }
            if !placed.points.is_empty() {
                let mut msg = v1::Contacts { header: None, points: placed.points };
                if let Err(e) = publisher.put(&mut msg).await {
                    publish_errors += 1;
                    warn!("contacts: not published: {e}");
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: i64 = 1_000_000;
    const T0: i64 = 1_000_000_000_000;
    const ARM: [f64; 6] = [0.0, -1.2, 1.5, -1.8, -1.57, 0.0];

    fn header(stamp_ns: i64) -> Option<v1::Header> {
        Some(v1::Header { stamp_ns, ..v1::Header::default() })
    }

    fn arm_state(stamp_ns: i64, q: [f64; 6]) -> v1::ArmState {
        v1::ArmState { header: header(stamp_ns), joint_positions_rad: q.to_vec(), ..v1::ArmState::default() }
    }

    /// A hand state measured at `valid_ns` (published later, as on a loaded host).
    fn hand_state(valid_ns: i64, q: f64) -> v1::HandState {
        v1::HandState {
            header: Some(v1::Header { stamp_ns: valid_ns + 7 * MS, valid_ns, ..v1::Header::default() }),
            joint_positions_rad: vec![q; 16],
            mode: v1::HandMode::Running as i32,
            ..v1::HandState::default()
        }
    }

    fn touch_at(valid_ns: i64, finger: v1::Finger, taxel: u32) -> v1::TactileFrame {
        v1::TactileFrame {
            header: Some(v1::Header { stamp_ns: valid_ns + 30 * MS, valid_ns, ..v1::Header::default() }),
            sensors: vec![v1::TactileSensor {
                finger: finger as i32,
                rows: 2,
                cols: 2,
                in_contact: true,
                contact_taxel: taxel,
                normal_force_n: 1.0,
                ..v1::TactileSensor::default()
            }],
        }
    }

    /// World position of a taxel by FK of the posture, independently of the detector.
    fn fk_taxel(arm: &[f64; 6], hand: f64, frame: &str, base: Vector3<f64>) -> Vector3<f64> {
        let model = Model::ur5_allegro().expect("model");
        let mut q = model.reference_configuration();
        for (i, v) in arm.iter().enumerate() {
            q[model.dof_index(names::ARM_JOINTS[i]).expect("joint")] = *v;
        }
        for name in names::HAND_JOINTS {
            q[model.dof_index(name).expect("joint")] = hand;
        }
        let mut poses = model.new_poses();
        model.forward_kinematics(&q, &mut poses).expect("fk");
        poses.get(model.frame(frame).expect("frame")).translation.vector + base
    }

    fn position(p: &v1::ContactPoint) -> Vector3<f64> {
        let v = p.position_m.as_ref().expect("position");
        Vector3::new(v.x, v.y, v.z)
    }

    fn detector() -> ContactDetector {
        ContactDetector::new(ContactDetectorConfig::default()).expect("model")
    }

    #[test]
    fn a_touch_is_placed_at_the_taxel_frame_and_spacing_is_kept() {
        let mut d = ContactDetector::new(ContactDetectorConfig {
            robot_base_xyz_m: [0.1, 0.0, 0.0],
            ..ContactDetectorConfig::default()
        })
        .expect("model");
        for k in 0..=10 {
            d.on_arm_state(&arm_state(T0 + k * 10 * MS, ARM)).expect("arm");
            d.on_hand_state(&hand_state(T0 + k * 10 * MS, 0.3)).expect("hand");
        }
        let now = T0 + 120 * MS;
        let place = |d: &mut ContactDetector, f: v1::TactileFrame| {
            d.on_frame(&f, now).expect("taken");
            let placed = d.poll(now);
            assert!(placed.dropped.is_empty(), "{:?}", placed.dropped);
            placed.points
        };
        let pts = place(&mut d, touch_at(T0 + 50 * MS, v1::Finger::Index, 2));
        assert_eq!(pts.len(), 1);
        let want = fk_taxel(&ARM, 0.3, "index_taxel_2", Vector3::new(0.1, 0.0, 0.0));
        assert!((position(&pts[0]) - want).norm() < 1e-12);
        assert_eq!(pts[0].finger, v1::Finger::Index as i32);
        assert_eq!(pts[0].stamp_ns, T0 + 50 * MS, "the point carries the reading's time");
        // The same touch again is within 1 cm: not republished. Another finger is.
        assert!(place(&mut d, touch_at(T0 + 60 * MS, v1::Finger::Index, 2)).is_empty());
        assert_eq!(place(&mut d, touch_at(T0 + 60 * MS, v1::Finger::Thumb, 0)).len(), 1);
        d.reset();
        assert_eq!(
            place(&mut d, touch_at(T0 + 70 * MS, v1::Finger::Index, 2)).len(),
            1,
            "kept points forgotten on reset"
        );
        // A taxel the description does not have places nothing, and is counted.
        assert!(place(&mut d, touch_at(T0 + 70 * MS, v1::Finger::Ring, 99)).is_empty());
        assert_eq!(d.counters.unknown_taxels, 1);
        // No touch: nothing to place, no posture needed.
        assert_eq!(d.on_frame(&v1::TactileFrame::default(), now), Ok(()));
        assert_eq!(d.pending(), 0);
    }

    #[test]
    fn a_reading_is_placed_with_the_posture_of_its_time_not_the_newest() {
        let mut d = detector();
        // The hand closes from 0.0 to 1.0 rad over 100 ms; the reading was taken at 40 ms
        // but is processed after the whole motion arrived.
        for k in 0..=10 {
            d.on_arm_state(&arm_state(T0 + k * 10 * MS, ARM)).expect("arm");
            d.on_hand_state(&hand_state(T0 + k * 10 * MS, 0.1 * f64::from(u8::try_from(k).expect("small"))))
                .expect("hand");
        }
        let now = T0 + 150 * MS;
        d.on_frame(&touch_at(T0 + 45 * MS, v1::Finger::Middle, 1), now).expect("taken");
        let placed = d.poll(now);
        assert_eq!(placed.points.len(), 1, "{:?}", placed.dropped);
        let p = position(&placed.points[0]);
        // Interpolated between the states at 40 and 50 ms: the posture of 45 ms.
        let at_reading = fk_taxel(&ARM, 0.45, "middle_taxel_1", Vector3::zeros());
        let newest = fk_taxel(&ARM, 1.0, "middle_taxel_1", Vector3::zeros());
        assert!((p - at_reading).norm() < 1e-3, "{:.4} m from the posture of the reading", (p - at_reading).norm());
        assert!((newest - at_reading).norm() > 0.02, "the test moves the finger enough to tell them apart");
    }

    #[test]
    fn a_reading_ahead_of_the_states_waits_for_them() {
        let mut d = detector();
        for k in 0..=4 {
            d.on_arm_state(&arm_state(T0 + k * 10 * MS, ARM)).expect("arm");
            d.on_hand_state(&hand_state(T0 + k * 10 * MS, 0.0)).expect("hand");
        }
        d.on_frame(&touch_at(T0 + 55 * MS, v1::Finger::Index, 0), T0 + 60 * MS).expect("taken");
        let placed = d.poll(T0 + 60 * MS);
        assert!(placed.points.is_empty() && placed.dropped.is_empty());
        assert_eq!((d.pending(), d.counters.waited), (1, 1));
        // The hand state after it arrives, the arm's not yet: still waiting.
        d.on_hand_state(&hand_state(T0 + 60 * MS, 0.2)).expect("hand");
        assert!(d.poll(T0 + 70 * MS).points.is_empty());
        d.on_arm_state(&arm_state(T0 + 60 * MS, ARM)).expect("arm");
        let placed = d.poll(T0 + 70 * MS);
        assert_eq!(placed.points.len(), 1);
        // The hand at 55 ms: between 0.0 (40 ms) and 0.2 (60 ms).
        let want = fk_taxel(&ARM, 0.15, "index_taxel_0", Vector3::zeros());
        assert!((position(&placed.points[0]) - want).norm() < 1e-9);
        assert_eq!(d.pending(), 0);
    }

    #[test]
    fn readings_outside_the_history_or_from_the_future_are_dropped_with_the_reason() {
        let mut d = ContactDetector::new(ContactDetectorConfig {
            history_ms: 100.0,
            max_wait_ms: 50.0,
            max_gap_ms: 30.0,
            ..ContactDetectorConfig::default()
        })
        .expect("model");
        let f = |t| touch_at(t, v1::Finger::Thumb, 0);
        // No state at all: waits, then gives up.
        d.on_frame(&f(T0), T0).expect("taken");
        assert!(d.poll(T0 + 10 * MS).dropped.is_empty());
        let dropped = d.poll(T0 + 60 * MS).dropped;
        assert!(matches!(dropped[..], [DetectError::NoState { what: "arm", .. }]), "{dropped:?}");
        for k in 0..=30 {
            d.on_arm_state(&arm_state(T0 + k * 10 * MS, ARM)).expect("arm");
            d.on_hand_state(&hand_state(T0 + k * 10 * MS, 0.0)).expect("hand");
        }
        let now = T0 + 300 * MS;
        // Older than the 100 ms kept.
        d.on_frame(&f(T0 + 150 * MS), now).expect("taken");
        let dropped = d.poll(now).dropped;
        assert!(
            matches!(dropped[..], [DetectError::TooOld { what: "arm", behind_ms }] if (behind_ms - 50.0).abs() < 1e-6),
            "{dropped:?}"
        );
        // Stamped ahead of this host's clock.
        let e = d.on_frame(&f(now + 200 * MS), now).expect_err("future");
        assert!(matches!(e, DetectError::FutureStamp { ahead_ms } if (ahead_ms - 200.0).abs() < 1e-6));
        assert!(e.to_string().contains("in the future"), "{e}");
        // Unstamped.
        let mut unstamped = f(0);
        unstamped.header = None;
        assert_eq!(d.on_frame(&unstamped, now), Err(DetectError::Unstamped));
        // A silence of the hand's stream longer than the gap bound: not bridged.
        d.on_arm_state(&arm_state(T0 + 360 * MS, ARM)).expect("arm");
        d.on_hand_state(&hand_state(T0 + 360 * MS, 0.0)).expect("hand");
        d.on_frame(&f(T0 + 330 * MS), T0 + 365 * MS).expect("taken");
        let dropped = d.poll(T0 + 365 * MS).dropped;
        assert!(matches!(dropped[..], [DetectError::Gap { what: "arm", .. }]), "{dropped:?}");
        let c = d.counters;
        assert_eq!(
            (c.dropped_no_state, c.dropped_too_old, c.dropped_future, c.dropped_unstamped, c.dropped_gap),
            (1, 1, 1, 1, 1)
        );
        assert_eq!(c.skipped_frames, 5);
        assert_eq!(c.published, 0);
    }

    #[test]
    fn bad_states_are_refused_and_counted_and_a_backlog_is_bounded() {
        let mut d = ContactDetector::new(ContactDetectorConfig { max_pending: 2, ..ContactDetectorConfig::default() })
            .expect("model");
        let mut short = hand_state(T0, 0.0);
        short.joint_positions_rad.pop();
        assert!(matches!(d.on_hand_state(&short), Err(DetectError::BadState { what: "hand", .. })));
        let mut nan = arm_state(T0, ARM);
        nan.joint_positions_rad[0] = f64::NAN;
        assert!(matches!(d.on_arm_state(&nan), Err(DetectError::BadState { what: "arm", .. })));
        d.on_arm_state(&arm_state(T0 + 10 * MS, ARM)).expect("arm");
        assert!(matches!(d.on_arm_state(&arm_state(T0, ARM)), Err(DetectError::BadState { .. })), "out of order");
        // A hand without its stream measured nothing: not taken, not an error.
        let mut lost = hand_state(T0 + 20 * MS, 0.9);
        lost.mode = v1::HandMode::Disconnected as i32;
        assert_eq!(d.on_hand_state(&lost), Ok(()));
        assert_eq!(d.counters.bad_states, 3);
        // Three readings waiting, two allowed: the oldest goes.
        let now = T0 + 20 * MS;
        for k in 0..2 {
            d.on_frame(&touch_at(T0 + k * MS, v1::Finger::Index, 0), now).expect("taken");
        }
        assert_eq!(d.on_frame(&touch_at(T0 + 2 * MS, v1::Finger::Index, 0), now), Err(DetectError::Backlog(2)));
        assert_eq!((d.pending(), d.counters.dropped_backlog), (2, 1));
    }

    #[test]
    fn configuration_is_checked() {
        for bad in [
            ContactDetectorConfig { min_spacing_m: -1.0, ..ContactDetectorConfig::default() },
            ContactDetectorConfig { history_ms: 0.0, ..ContactDetectorConfig::default() },
            ContactDetectorConfig { max_wait_ms: 3000.0, ..ContactDetectorConfig::default() },
            ContactDetectorConfig { max_gap_ms: f64::NAN, ..ContactDetectorConfig::default() },
            ContactDetectorConfig { max_pending: 0, ..ContactDetectorConfig::default() },
        ] {
            assert!(ContactDetector::new(bad.clone()).is_err(), "{bad:?}");
        }
    }
}
