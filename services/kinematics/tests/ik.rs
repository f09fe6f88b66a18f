//! Acceptance 3 (and the IK half of 5): random reachable poses, continuous teleoperation
//! paths at 500 Hz, obstacles on the way, bad targets. Every solution is re-checked with the
//! full model (forward kinematics of all 22 joints and every collision pair), independently
//! of the solver's own bookkeeping.

use std::sync::Arc;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use teleop_kinematics::ik::{IkError, Obstacle, target_from_raw};
use teleop_kinematics::{ArmIk, CollisionModel, IkConfig, IkSolution, Model, Poses, TablePlane, names, paths};

const RATE_HZ: f64 = 500.0;

struct Rig {
    model: Arc<Model>,
    collision: Arc<CollisionModel>,
    ik: ArmIk,
    poses: Poses,
    q_full: Vec<f64>,
    tcp: teleop_kinematics::LinkId,
    margin_m: f64,
}

impl Rig {
    fn new() -> Self {
        let model = Arc::new(Model::ur5_allegro().expect("model"));
        let collision = Arc::new(CollisionModel::new(&model));
        let config = IkConfig::default();
        let margin_m = config.self_collision.expect("on").margin_m;
        let ik = ArmIk::new(Arc::clone(&model), Arc::clone(&collision), config).expect("ik");
        let poses = model.new_poses();
        let q_full = model.reference_configuration();
        let tcp = model.frame(names::HAND_TCP).expect("tcp");
        Self { model, collision, ik, poses, q_full, tcp, margin_m }
    }

    /// Full-model FK of arm values; returns (tcp pose, smallest pair distance, table clearance).
    fn check(&mut self, q_arm: &[f64; 6]) -> (Isometry3<f64>, f64, f64) {
        for (k, &d) in self.ik.dof_indices().iter().enumerate() {
            self.q_full[d] = q_arm[k];
        }
        self.model.forward_kinematics(&self.q_full, &mut self.poses).expect("fk");
        // Pairs the arm can change: the hand's own pairs are the hand controller's business.
        let arm = self.ik.dof_indices();
        let moved_by_arm = |l: teleop_kinematics::LinkId| -> Vec<usize> {
            self.model.dof_path(l).iter().copied().filter(|d| arm.contains(d)).collect()
        };
        let mut pair = f64::INFINITY;
        let mut all = Vec::new();
        self.collision.distances(&self.poses, &mut all);
        for d in &all {
            let (a, b) = self.collision.pairs()[d.pair];
            let (la, lb) = (self.collision.capsules()[a].link, self.collision.capsules()[b].link);
            if moved_by_arm(la) != moved_by_arm(lb) {
                pair = pair.min(d.distance_m);
            }
        }
        let table =
            self.collision.table_clearance(&self.poses, &TablePlane::horizontal(0.0)).map_or(f64::INFINITY, |t| t.0);
        (*self.poses.get(self.tcp), pair, table)
    }

    /// Asserts that an accepted solution really reaches `target` and is clear of everything.
    fn verify(&mut self, s: &IkSolution, target: &Isometry3<f64>, what: &str) {
        let (pose, pair, table) = self.check(&s.q);
        let dp = (pose.translation.vector - target.translation.vector).norm();
        let dr = pose.rotation.angle_to(&target.rotation);
        assert!(dp <= 1e-3 && dr <= 0.01, "{what}: solution misses the target by {dp} m, {dr} rad");
        assert!(pair >= self.margin_m - 1e-9, "{what}: solution in self-collision (pair distance {pair} m)");
        assert!(table >= self.margin_m - 1e-9, "{what}: solution below the table clearance ({table} m)");
    }

    fn home_tcp(&mut self) -> Isometry3<f64> {
        self.check(&paths::HOME_ARM).0
    }
}

#[test]
fn random_reachable_poses_are_solved() {
    let mut rig = Rig::new();
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let (mut solved, mut tried) = (0, 0);
    let (mut worst_m, mut worst_rad) = (0.0f64, 0.0f64);
    let mut failures = Vec::new();
    let mut errors = Vec::new();
    while tried < 1000 {
        let q: [f64; 6] = std::array::from_fn(|_| rng.random_range(-std::f64::consts::PI..std::f64::consts::PI));
        let (target, pair, table) = rig.check(&q);
        // Reachable means: some collision-free configuration above the table reaches it.
        if pair < rig.margin_m + 0.002 || table < rig.margin_m + 0.002 {
            continue;
        }
        tried += 1;
        match rig.ik.solve_cold(&target, &paths::HOME_ARM) {
            Ok(s) => {
                rig.verify(&s, &target, "random pose");
                solved += 1;
                worst_m = worst_m.max(s.position_error_m);
                worst_rad = worst_rad.max(s.orientation_error_rad);
                errors.push((
                    s.position_error_m,
                    s.orientation_error_rad,
                    s.iterations,
                    s.self_clearance_m,
                    s.table_clearance_m,
                    s.q,
                ));
            }
            Err(e) => failures.push(e),
        }
    }
    eprintln!("solved {solved}/1000, worst {worst_m:e} m, {worst_rad:e} rad; failures: {failures:?}");
    errors.sort_by(|a, b| b.1.total_cmp(&a.1));
    for e in errors.iter().take(8) {
        eprintln!("  {e:?}");
    }
    assert!(solved >= 990, "only {solved}/1000 reachable poses solved: {failures:?}");
}

/// Follows `samples` with warm solves from the configuration solving the first sample;
/// returns the worst joint step and position error.
fn follow(rig: &mut Rig, samples: &[Isometry3<f64>], what: &str) -> (f64, f64) {
    let first = rig.ik.solve_cold(&samples[0], &paths::HOME_ARM).expect("start of the path is reachable");
    rig.ik.reset(&first.q).expect("reset");
    let mut prev = first.q;
    let (mut worst_step, mut worst_m) = (0.0f64, 0.0f64);
    for (i, target) in samples.iter().enumerate() {
        let s = rig.ik.solve(target).unwrap_or_else(|e| panic!("{what}: sample {i}: {e}"));
        rig.verify(&s, target, what);
        let step = s.q.iter().zip(&prev).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(step <= 0.05, "{what}: sample {i}: joint step {step} rad");
        worst_step = worst_step.max(step);
        worst_m = worst_m.max(s.position_error_m);
        prev = s.q;
    }
    eprintln!("{what}: {} samples, worst step {worst_step:.5} rad, worst error {worst_m:e} m", samples.len());
    (worst_step, worst_m)
}

#[test]
fn continuous_paths_are_smooth_and_clear() {
    let mut rig = Rig::new();
    let home = rig.home_tcp();
    let down =
        Isometry3::from_parts(Translation3::from(home.translation.vector - Vector3::new(0.0, 0.0, 0.1)), home.rotation);
    let cases: Vec<(&str, paths::Samples)> = vec![
        ("circle r 5 cm at 0.1 m/s", paths::circle(&home, 0.05, 0.1, RATE_HZ, 1.0)),
        ("circle r 5 cm at 0.5 m/s", paths::circle(&home, 0.05, 0.5, RATE_HZ, 2.0)),
        ("circle r 15 cm at 0.3 m/s, low", paths::circle(&down, 0.15, 0.3, RATE_HZ, 1.0)),
        (
            "line 30 cm forward at 0.25 m/s",
            paths::line_there_and_back(&home, Vector3::new(0.3, 0.0, 0.0), 0.25, RATE_HZ),
        ),
        (
            "line 40 cm sideways at 0.5 m/s",
            paths::line_there_and_back(&home, Vector3::new(0.0, -0.4, 0.0), 0.5, RATE_HZ),
        ),
        ("line 12 cm down at 0.1 m/s", paths::line_there_and_back(&home, Vector3::new(0.0, 0.0, -0.12), 0.1, RATE_HZ)),
        (
            "arc 1 rad about the base at 0.3 m/s, wrist following",
            paths::arc(&home, Vector3::zeros(), 1.0, 0.3, RATE_HZ, 1.0),
        ),
        ("arc -0.8 rad about the base at 0.2 m/s", paths::arc(&down, Vector3::zeros(), -0.8, 0.2, RATE_HZ, 0.0)),
        ("wrist turn 1.2 rad about z at 1 rad/s", paths::wrist_turn(&home, Vector3::z(), 1.2, 1.0, RATE_HZ)),
        ("wrist tilt 0.6 rad about x at 0.5 rad/s", paths::wrist_turn(&home, Vector3::x(), 0.6, 0.5, RATE_HZ)),
    ];
    for (what, samples) in &cases {
        follow(&mut rig, samples, what);
    }
}

#[test]
fn pushing_into_the_table_fails_instead_of_going_below() {
    let mut rig = Rig::new();
    let home = rig.home_tcp();
    rig.ik.reset(&paths::HOME_ARM).expect("reset");
    let samples = paths::line_there_and_back(&home, Vector3::new(0.0, 0.0, -0.6), 0.1, RATE_HZ);
    let mut last_good = paths::HOME_ARM;
    let mut refused = 0;
    for target in &samples[..samples.len() / 2] {
        match rig.ik.solve(target) {
            Ok(s) => {
                assert_eq!(refused, 0, "accepted a target below one already refused");
                rig.verify(&s, target, "down to the table");
                last_good = s.q;
            }
            Err(IkError::WouldCollide { obstacle: Obstacle::Table { .. }, .. }) => {
                refused += 1;
                // The history stays at the last good solution: the next solve starts there.
                assert_eq!(rig.ik.current(), Some(last_good));
            }
            Err(e) => panic!("expected a table collision, got {e}"),
        }
    }
    assert!(refused > 100, "the table should stop the hand ({refused} refusals)");
    let (_, _, table) = rig.check(&last_good);
    assert!(table < 0.02, "stopped {table} m above the table: too early");
}

#[test]
fn driving_the_hand_into_the_arm_fails() {
    let mut rig = Rig::new();
    let home = rig.home_tcp();
    rig.ik.reset(&paths::HOME_ARM).expect("reset");
    // Down and back towards the shoulder: the hand meets the upper arm or shoulder.
    let towards = Vector3::new(0.1, 0.1, 0.25) - home.translation.vector;
    let samples = paths::line_there_and_back(&home, towards, 0.1, RATE_HZ);
    let mut refused = None;
    for (i, target) in samples[..samples.len() / 2].iter().enumerate() {
        match rig.ik.solve(target) {
            Ok(s) => {
                assert!(refused.is_none());
                rig.verify(&s, target, "towards the base");
            }
            Err(IkError::WouldCollide { obstacle: Obstacle::SelfCollision { .. }, .. }) => {
                refused.get_or_insert(i);
            }
            Err(e) => panic!("sample {i}: expected a self-collision refusal, got {e}"),
        }
    }
    assert!(refused.is_some(), "the hand reached the base axis without a collision");
}

#[test]
fn a_jump_is_refused_and_the_history_kept() {
    let mut rig = Rig::new();
    let home = rig.home_tcp();
    rig.ik.reset(&paths::HOME_ARM).expect("reset");
    let far = Isometry3::from_parts(
        Translation3::from(home.translation.vector + Vector3::new(0.15, 0.1, -0.1)),
        home.rotation,
    );
    match rig.ik.solve(&far) {
        Err(IkError::WouldJump { step_rad, limit_rad, .. }) => assert!(step_rad > limit_rad),
        other => panic!("expected a refused jump, got {other:?}"),
    }
    assert_eq!(rig.ik.current(), Some(paths::HOME_ARM));
    // The same target is fine from scratch.
    let s = rig.ik.solve_cold(&far, &paths::HOME_ARM).expect("reachable");
    rig.verify(&s, &far, "far target, cold");
}

#[test]
fn unreachable_targets_are_reported() {
    let mut rig = Rig::new();
    rig.ik.reset(&paths::HOME_ARM).expect("reset");
    let away = Isometry3::translation(2.0, 0.0, 0.5);
    let warm = rig.ik.solve(&away);
    assert!(matches!(warm, Err(IkError::Unreachable { position_error_m, .. }) if position_error_m > 0.5), "{warm:?}");
    assert!(matches!(rig.ik.solve_cold(&away, &paths::HOME_ARM), Err(IkError::Unreachable { .. })));
    assert_eq!(rig.ik.current(), Some(paths::HOME_ARM));
}

#[test]
fn bad_targets_and_states_are_typed_errors() {
    let mut rig = Rig::new();
    let good = rig.home_tcp();
    assert!(matches!(rig.ik.solve(&good), Err(IkError::NotInitialized)));
    rig.ik.reset(&paths::HOME_ARM).expect("reset");

    let nan = Isometry3::from_parts(Translation3::new(f64::NAN, 0.0, 0.3), good.rotation);
    assert!(matches!(rig.ik.solve(&nan), Err(IkError::NonFiniteTarget { what: "position" })));
    let inf = Isometry3::from_parts(Translation3::new(0.4, f64::INFINITY, 0.3), good.rotation);
    assert!(matches!(rig.ik.solve(&inf), Err(IkError::NonFiniteTarget { what: "position" })));
    assert!(matches!(rig.ik.solve_cold(&inf, &paths::HOME_ARM), Err(IkError::NonFiniteTarget { .. })));
    let zero_q =
        Isometry3::from_parts(good.translation, UnitQuaternion::new_unchecked(Quaternion::new(0.0, 0.0, 0.0, 0.0)));
    assert!(matches!(rig.ik.solve(&zero_q), Err(IkError::InvalidQuaternion { norm }) if norm == 0.0));
    let nan_q = Isometry3::from_parts(
        good.translation,
        UnitQuaternion::new_unchecked(Quaternion::new(f64::NAN, 0.0, 0.0, 1.0)),
    );
    assert!(matches!(rig.ik.solve(&nan_q), Err(IkError::NonFiniteTarget { what: "orientation" })));

    // From raw wire numbers.
    assert!(matches!(target_from_raw([0.4, 0.0, 0.3], [0.0; 4]), Err(IkError::InvalidQuaternion { .. })));
    assert!(matches!(
        target_from_raw([0.4, f64::NAN, 0.3], [0.0, 0.0, 0.0, 1.0]),
        Err(IkError::NonFiniteTarget { .. })
    ));
    assert!(matches!(
        target_from_raw([0.4, 0.0, 0.3], [0.0, f64::NEG_INFINITY, 0.0, 1.0]),
        Err(IkError::NonFiniteTarget { .. })
    ));
    let raw = target_from_raw([0.4, 0.0, 0.3], [0.0, 0.0, 0.0, 2.0]).expect("normalised");
    assert!((raw.rotation.quaternion().norm() - 1.0).abs() < 1e-15);

    // Joint values.
    assert!(matches!(rig.ik.reset(&[0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0]), Err(IkError::InvalidJoints(_))));
    assert!(matches!(rig.ik.set_frozen_joints(&[0.0; 3]), Err(IkError::InvalidJoints(_))));
    // None of it disturbed the state.
    assert_eq!(rig.ik.current(), Some(paths::HOME_ARM));
    let s = rig.ik.solve(&good).expect("still works");
    rig.verify(&s, &good, "after bad inputs");
}

#[test]
fn bad_configurations_are_setup_errors() {
    let model = Arc::new(Model::ur5_allegro().expect("model"));
    let collision = Arc::new(CollisionModel::new(&model));
    let mk = |c: IkConfig| ArmIk::new(Arc::clone(&model), Arc::clone(&collision), c);
    let mut c = IkConfig::default();
    c.joints[2] = "no_such_joint".into();
    assert!(matches!(mk(c), Err(IkError::Setup(m)) if m.contains("no_such_joint")));
    let c = IkConfig { target_frame: "nowhere".into(), ..IkConfig::default() };
    assert!(matches!(mk(c), Err(IkError::Setup(m)) if m.contains("nowhere")));
    // The base frame is not moved by the arm joints.
    let c = IkConfig { target_frame: names::CONTROLLER_BASE.into(), ..IkConfig::default() };
    assert!(matches!(mk(c), Err(IkError::Setup(_))));
    let c = IkConfig { position_tolerance_m: f64::NAN, ..IkConfig::default() };
    assert!(matches!(mk(c), Err(IkError::Setup(_))));
    // A fingertip is a valid target frame too.
    let c = IkConfig { target_frame: "index_tip".into(), ..IkConfig::default() };
    assert!(mk(c).is_ok());
}

#[test]
fn curled_fingers_are_carried_by_the_hand() {
    let mut rig = Rig::new();
    let home = rig.home_tcp();
    // Fingers flexed: the tips come closer to the palm, so the hand can go lower before its
    // lowest capsule reaches the table clearance.
    let low_reach = |rig: &mut Rig| {
        rig.ik.reset(&paths::HOME_ARM).expect("reset");
        let mut lowest = home.translation.z;
        for target in paths::line_there_and_back(&home, Vector3::new(0.0, 0.0, -0.6), 0.1, RATE_HZ).iter().take(3000) {
            match rig.ik.solve(target) {
                Ok(_) => lowest = target.translation.z,
                Err(_) => break,
            }
        }
        lowest
    };
    let straight = low_reach(&mut rig);
    let mut q = rig.model.reference_configuration();
    for f in 0..3 {
        q[6 + 4 * f + 1] = 1.2;
        q[6 + 4 * f + 2] = 1.2;
    }
    rig.ik.set_frozen_joints(&q).expect("frozen");
    rig.q_full = q;
    let curled = low_reach(&mut rig);
    assert!(curled < straight - 0.02, "curled fingers reach {curled} m, straight {straight} m");
}
