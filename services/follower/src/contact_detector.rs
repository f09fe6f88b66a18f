//! The `contacts` service: where the fingertips touch, in the world frame, for the GP
//! estimator.
//!
//! On each tactile frame, for each fingertip the tactile driver reports in contact, the
//! touching taxel's frame (from `urdf/ur5_allegro.urdf`, `<finger>_taxel_<k>`) is placed by
//! forward kinematics of the measured arm joints (`ARM_STATE`) and hand joints
//! (`HAND_STATE`), and the robot's base pose on the table. A point is kept only if it is
//! farther than `min_spacing_m` (1 cm, as the group's code) from every point kept since the
//! last trial reset; new points go out on `CONTACTS` (bulk: never dropped). The normal
//! published is the object's outward normal estimate: minus the taxel's outward skin normal.
//!
//! A frame is skipped (and counted) when the arm or hand state is missing, older than
//! `max_state_age_ms`, or malformed: a contact placed with a stale posture would be wrong by
//! the distance the robot moved since.

use std::{path::PathBuf, time::Duration};

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use teleop_bus::{
    Bus, Service, Shutdown, SubscribeOptions, health::HealthReporter, keys, now_ns, service::ServiceError,
};
use teleop_kinematics::{LinkId, Model, Poses, names};
use teleop_msgs::v1;
use tracing::warn;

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
    /// Arm and hand states older than this do not place contacts, ms.
    pub max_state_age_ms: f64,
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
            max_state_age_ms: 200.0,
            max_kept: 20_000,
        }
    }
}

/// Why a frame placed no contact.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DetectError {
    #[error("no arm state yet")]
    NoArmState,
    #[error("no hand state yet")]
    NoHandState,
    #[error("{0} state is {1} ms old")]
    StaleState(&'static str, i64),
    #[error("{0} state has {1} joints")]
    BadState(&'static str, usize),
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
    pub skipped_frames: u64,
    /// Touches on a taxel the robot description has no frame for.
    pub unknown_taxels: u64,
    pub resets: u64,
}

/// The pure part: a frame and the two postures in, new contact points out.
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
    kept: Vec<Vector3<f64>>,
    pub counters: DetectorCounters,
}

impl std::fmt::Debug for ContactDetector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ContactDetector")
            .field("kept", &self.kept.len())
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

impl ContactDetector {
    pub fn new(cfg: ContactDetectorConfig) -> Result<Self, String> {
        if !(cfg.min_spacing_m.is_finite() && cfg.min_spacing_m >= 0.0) {
            return Err(format!("min_spacing_m {} must be ≥ 0", cfg.min_spacing_m));
        }
        if !(cfg.max_state_age_ms.is_finite() && cfg.max_state_age_ms > 0.0 && cfg.skin_offset_m.is_finite()) {
            return Err("max_state_age_ms must be positive and skin_offset_m finite".into());
        }
        if !(cfg.robot_base_xyz_m.iter().all(|v| v.is_finite()) && cfg.robot_base_yaw_rad.is_finite()) {
            return Err("the robot base pose must be finite".into());
        }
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
        Ok(Self {
            poses: model.new_poses(),
            q: model.reference_configuration(),
            model,
            arm_dofs,
            hand_dofs,
            taxels,
            base,
            kept: Vec::new(),
            counters: DetectorCounters::default(),
            cfg,
        })
    }

    /// Forgets the kept points (a new trial).
    pub fn reset(&mut self) {
        self.kept.clear();
        self.counters.resets += 1;
    }

    #[must_use]
    pub fn kept(&self) -> &[Vector3<f64>] {
        &self.kept
    }

    /// World pose of taxel `k` of finger `f` at the posture last set by [`Self::detect`].
    #[must_use]
    pub fn taxel_pose(&self, f: usize, k: usize) -> Option<Isometry3<f64>> {
        self.taxels.get(f)?.get(k).map(|id| self.base * self.poses.get(*id))
    }

    fn check_state(
        what: &'static str,
        stamp_ns: i64,
        now: i64,
        max_age_ms: f64,
        len: usize,
        want: usize,
    ) -> Result<(), DetectError> {
        if len != want {
            return Err(DetectError::BadState(what, len));
        }
        let age_ms = (now - stamp_ns) / 1_000_000;
        #[allow(clippy::cast_precision_loss)]
        if age_ms as f64 > max_age_ms {
            return Err(DetectError::StaleState(what, age_ms));
        }
        Ok(())
    }

    /// The new contact points of `frame`. `now_ns` is the time the state ages are measured at.
    pub fn detect(
        &mut self,
        frame: &v1::TactileFrame,
        arm: Option<&v1::ArmState>,
        hand: Option<&v1::HandState>,
        now: i64,
    ) -> Result<Vec<v1::ContactPoint>, DetectError> {
        self.counters.frames += 1;
        let touching: Vec<&v1::TactileSensor> = frame.sensors.iter().filter(|s| s.in_contact).collect();
        if touching.is_empty() {
            return Ok(Vec::new());
        }
        let result = self.place(&touching, frame, arm, hand, now);
        if result.is_err() {
            self.counters.skipped_frames += 1;
        }
        result
    }

    fn place(
        &mut self,
        touching: &[&v1::TactileSensor],
        frame: &v1::TactileFrame,
        arm: Option<&v1::ArmState>,
        hand: Option<&v1::HandState>,
        now: i64,
    ) -> Result<Vec<v1::ContactPoint>, DetectError> {
        let arm = arm.ok_or(DetectError::NoArmState)?;
        let hand = hand.ok_or(DetectError::NoHandState)?;
        let stamp = |h: &Option<v1::Header>| h.as_ref().map_or(0, |h| h.stamp_ns);
        Self::check_state("arm", stamp(&arm.header), now, self.cfg.max_state_age_ms, arm.joint_positions_rad.len(), 6)?;
        Self::check_state(
            "hand",
            stamp(&hand.header),
            now,
            self.cfg.max_state_age_ms,
            hand.joint_positions_rad.len(),
            16,
        )?;
        for (d, v) in self.arm_dofs.iter().zip(&arm.joint_positions_rad) {
            self.q[*d] = *v;
        }
        for (d, v) in self.hand_dofs.iter().zip(&hand.joint_positions_rad) {
            self.q[*d] = *v;
        }
        self.model.forward_kinematics(&self.q, &mut self.poses).map_err(|e| DetectError::Kinematics(e.to_string()))?;
        let valid_ns = frame.header.as_ref().map_or(0, |h| if h.valid_ns != 0 { h.valid_ns } else { h.stamp_ns });
        let mut out = Vec::new();
        for s in touching {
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
                stamp_ns: valid_ns,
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

impl Service for ContactDetectorService {
    fn name(&self) -> &'static str {
        SERVICE
    }

    async fn run(self, bus: Bus, shutdown: Shutdown) -> Result<(), ServiceError> {
        let mut detector = ContactDetector::new(self.cfg)?;
        let _presence = bus.declare_presence(SERVICE).await?;
        let mut health = HealthReporter::new(&bus, SERVICE).await?;
        let publisher = bus.publisher(&keys::CONTACTS, SERVICE).await?;
        let frames = bus.subscriber(&keys::TACTILE_FRAMES, SubscribeOptions::default().queue(64)).await?;
        let arm_sub = bus.subscriber(&keys::ARM_STATE, SubscribeOptions::latest()).await?;
        let hand_sub = bus.subscriber(&keys::HAND_STATE, SubscribeOptions::latest()).await?;
        let trial = bus.subscriber(&keys::TRIAL_COMMAND, SubscribeOptions::default().queue(64)).await?;
        let (mut arm, mut hand): (Option<v1::ArmState>, Option<v1::HandState>) = (None, None);
        let mut last_error: Option<DetectError> = None;
        let mut publish_errors = 0u64;
        let mut tick = tokio::time::interval(Duration::from_secs(1));
        loop {
            tokio::select! {
                () = shutdown.wait() => break,
                a = arm_sub.recv() => arm = Some(a),
                h = hand_sub.recv() => hand = Some(h),
                cmd = trial.recv() => if cmd.kind == v1::TrialCommandKind::Reset as i32 { detector.reset(); },
                frame = frames.recv() => {
                    // The freshest postures before placing the touch.
                    if let Some(a) = arm_sub.latest() { arm = Some(a); }
                    if let Some(h) = hand_sub.latest() { hand = Some(h); }
                    match detector.detect(&frame, arm.as_ref(), hand.as_ref(), now_ns()) {
                        Ok(points) if !points.is_empty() => {
                            let mut msg = v1::Contacts { header: None, points };
                            if let Err(e) = publisher.put(&mut msg).await {
                                publish_errors += 1;
                                warn!("contacts: not published: {e}");
                            }
                            last_error = None;
                        }
                        Ok(_) => last_error = None,
                        Err(e) => last_error = Some(e),
                    }
                }
                _ = tick.tick() => {
                    let (state, issues) = match &last_error {
                        None => (v1::HealthState::Ok, Vec::new()),
                        Some(e) => (v1::HealthState::Warn, vec![format!("touches not placed: {e}")]),
                    };
                    let c = detector.counters;
                    let values = [("frames", c.frames), ("touches", c.touches), ("published", c.published), ("too_close", c.too_close), ("skipped_frames", c.skipped_frames), ("unknown_taxels", c.unknown_taxels), ("resets", c.resets), ("publish_errors", publish_errors)];
                    if let Err(e) = health.report(state, issues, &values).await {
                        warn!("contacts: health not reported: {e}");
                    }
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn states(now: i64) -> (v1::ArmState, v1::HandState) {
        let h = Some(v1::Header { stamp_ns: now, ..v1::Header::default() });
        let arm = v1::ArmState {
            header: h.clone(),
            joint_positions_rad: vec![0.0, -1.2, 1.5, -1.8, -1.57, 0.0],
            ..v1::ArmState::default()
        };
        let hand = v1::HandState { header: h, joint_positions_rad: vec![0.3; 16], ..v1::HandState::default() };
        (arm, hand)
    }

    fn touch(finger: v1::Finger, taxel: u32) -> v1::TactileFrame {
        v1::TactileFrame {
            header: None,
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

    #[test]
    fn a_touch_is_placed_at_the_taxel_frame_and_spacing_is_kept() {
        let mut d = ContactDetector::new(ContactDetectorConfig {
            robot_base_xyz_m: [0.1, 0.0, 0.0],
            ..ContactDetectorConfig::default()
        })
        .expect("model");
        let now = 1_000_000_000_000;
        let (arm, hand) = states(now);
        let pts = d.detect(&touch(v1::Finger::Index, 2), Some(&arm), Some(&hand), now).expect("placed");
        assert_eq!(pts.len(), 1);
        // Independently: FK of the same posture without the base offset, then shifted.
        let model = Model::ur5_allegro().expect("model");
        let mut q = model.reference_configuration();
        for (i, v) in arm.joint_positions_rad.iter().enumerate() {
            q[model.dof_index(names::ARM_JOINTS[i]).expect("joint")] = *v;
        }
        for (i, v) in hand.joint_positions_rad.iter().enumerate() {
            q[model.dof_index(names::HAND_JOINTS[i]).expect("joint")] = *v;
        }
        let mut poses = model.new_poses();
        model.forward_kinematics(&q, &mut poses).expect("fk");
        let want =
            poses.get(model.frame("index_taxel_2").expect("frame")).translation.vector + Vector3::new(0.1, 0.0, 0.0);
        let p = pts[0].position_m.as_ref().expect("position");
        assert!((Vector3::new(p.x, p.y, p.z) - want).norm() < 1e-12);
        assert_eq!(pts[0].finger, v1::Finger::Index as i32);
        // The same touch again is within 1 cm: not republished. Another finger is.
        assert!(d.detect(&touch(v1::Finger::Index, 2), Some(&arm), Some(&hand), now).expect("ok").is_empty());
        assert_eq!(d.detect(&touch(v1::Finger::Thumb, 0), Some(&arm), Some(&hand), now).expect("ok").len(), 1);
        d.reset();
        assert_eq!(
            d.detect(&touch(v1::Finger::Index, 2), Some(&arm), Some(&hand), now).expect("ok").len(),
            1,
            "kept points forgotten on reset"
        );
    }

    #[test]
    fn stale_missing_or_bad_states_place_nothing() {
        let mut d = ContactDetector::new(ContactDetectorConfig::default()).expect("model");
        let now = 1_000_000_000_000;
        let (arm, hand) = states(now - 1_000_000_000);
        let f = touch(v1::Finger::Middle, 0);
        assert_eq!(d.detect(&f, None, Some(&hand), now), Err(DetectError::NoArmState));
        assert!(matches!(d.detect(&f, Some(&arm), Some(&hand), now), Err(DetectError::StaleState("arm", _))));
        let (mut arm, mut hand) = states(now);
        hand.joint_positions_rad.pop();
        assert_eq!(d.detect(&f, Some(&arm), Some(&hand), now), Err(DetectError::BadState("hand", 15)));
        hand.joint_positions_rad.push(f64::NAN);
        assert!(matches!(d.detect(&f, Some(&arm), Some(&hand), now), Err(DetectError::Kinematics(_))));
        hand.joint_positions_rad[15] = 0.0;
        arm.joint_positions_rad[0] = 0.1;
        assert!(d.detect(&touch(v1::Finger::Ring, 99), Some(&arm), Some(&hand), now).expect("ok").is_empty());
        assert_eq!(d.counters.unknown_taxels, 1);
        assert!(d.detect(&v1::TactileFrame::default(), None, None, now).expect("no touch, no state needed").is_empty());
    }
}
