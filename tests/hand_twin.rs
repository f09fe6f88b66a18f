//! The hand end to end on loopback: leader finger commands on the bus → hand control →
//! Allegro driver → socketcand → the twin's emulated hand; the twin's fingertips → XELA
//! WebSocket → tactile driver → finger forces on the leader's bus and tactile frames →
//! contact detector (forward kinematics of the measured arm and hand) → contacts → GP
//! estimator. And the faults: the finger commands stop (hold, then relax to the safe torque),
//! the CAN stream stops (the driver reports it, no torque reaches the motors, the leader's
//! finger forces go to zero), the tactile stream stops (stale, zero forces), garbage on either
//! device link (nothing crashes, the streams go on).
//!
//! The arm is placed over the box directly on the twin (the arm's own pipeline is tested in
//! `arm_twin.rs`); its measured joints go on the bus as arm control would publish them.
//! Waits are bounded generously on the wall clock; nothing here is a timing measurement.

use std::io::{Read as _, Write as _};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering::Relaxed};
use std::time::{Duration, Instant};

use nalgebra::{Point3, Vector3};
use teleop_allegro::{DriverConfig, TransportConfig};
use teleop_bus::{
    Bus, BusConfig, Service as _, Shutdown, SubscribeOptions, Subscriber, free_loopback_port, keys, keys::Site,
};
use teleop_follower::contact_detector::{ContactDetectorConfig, ContactDetectorService};
use teleop_follower::gp_estimator::{GpCounters, GpEstimatorService};
use teleop_follower::hand_control::{HandControlConfig, HandCounters, HandService};
use teleop_follower::tactile::{TactileService, TactileServiceConfig};
use teleop_msgs::v1;
use teleop_sim::allegro_can::{AllegroEmulator, AllegroEmulatorConfig};
use teleop_sim::runner::{Runner, SharedTwin};
use teleop_sim::scripted::GraspScript;
use teleop_sim::ur_controller::UrController;
use teleop_sim::ur_controller::UrControllerConfig;
use teleop_sim::ur_controller::service::{TwinService, TwinServiceConfig};
use teleop_sim::xela::{XelaEmulator, XelaEmulatorConfig};
use teleop_tactile::TactileDriverConfig;
use tokio::task::JoinHandle;

const WAIT: Duration = Duration::from_secs(120);

type Task = JoinHandle<Result<(), teleop_bus::service::ServiceError>>;

/// The canonical glove angles of the leader: open hand at 0, fist at 1.
fn glove(closed: f64) -> Vec<f64> {
    let c = closed.clamp(0.0, 1.0);
    // thumb (abduction, pitch, tip), index, middle: the leader's canonical fist.
    [0.3, 1.4, 1.4, 0.0, 1.5, 1.5, 0.0, 1.5, 1.5].iter().map(|v| v * c).collect()
}

struct Rig {
    runner: Option<Runner>,
    controller: Option<UrController>,
    /// Sim time the arm started towards the box.
    arm_start_s: f64,
    allegro: AllegroEmulator,
    xela: XelaEmulator,
    follower: Bus,
    leader: Bus,
    shutdown: Shutdown,
    tasks: Vec<Task>,
    hand_counters: Arc<HandCounters>,
    gp_counters: Arc<GpCounters>,
    /// Closedness of the leader's glove (0 open … 1 fist) and whether commands flow.
    glove_closed: Arc<std::sync::Mutex<f64>>,
    commanding: Arc<AtomicBool>,
    arm_task: JoinHandle<()>,
    command_task: JoinHandle<()>,
    stop_helpers: Arc<AtomicBool>,
}

impl Rig {
    async fn new(address: &str, tweak: impl FnOnce(&mut HandControlConfig, &mut TactileServiceConfig)) -> Rig {
        let twin_cfg = TwinServiceConfig {
            controller: UrControllerConfig {
                address: address.parse().expect("address"),
                ..UrControllerConfig::default()
            },
            allegro: AllegroEmulatorConfig { listen: "127.0.0.1:0".into(), ..AllegroEmulatorConfig::default() },
            xela: XelaEmulatorConfig { listen: "127.0.0.1:0".into(), ..XelaEmulatorConfig::default() },
            ..TwinServiceConfig::default()
        };
        let (runner, controller) = TwinService::start(&twin_cfg).expect("twin starts");
        let (allegro, xela) = TwinService::start_hand(runner.twin(), &twin_cfg).expect("hand emulation starts");
        let port = free_loopback_port().expect("port");
        let follower = Bus::open(Site::Follower, &BusConfig::loopback_listener(port)).await.expect("follower bus");
        let leader = Bus::open(Site::Leader, &BusConfig::loopback_connector(port)).await.expect("leader bus");

        let mut hand_cfg = HandControlConfig {
            driver: DriverConfig {
                can: TransportConfig::Socketcand {
                    address: allegro.local_addr().to_string(),
                    channel: "can0".into(),
                    connect_timeout_ms: 5000,
                },
                // A loaded machine may stall a cycle for longer than the real hand's 50 ms.
                stream_timeout_ms: 300.0,
                ..DriverConfig::default()
            },
            ..HandControlConfig::default()
        };
        let mut tactile_cfg = TactileServiceConfig {
            driver: TactileDriverConfig { url: xela.url(), stale_after_ms: 500.0, ..TactileDriverConfig::default() },
            ..TactileServiceConfig::default()
        };
        tweak(&mut hand_cfg, &mut tactile_cfg);
        let shutdown = Shutdown::new();
        let hand = HandService::new(hand_cfg).expect("hand service");
        let hand_counters = hand.counters();
        let gp = GpEstimatorService::new(Default::default()).expect("gp");
        let gp_counters = gp.counters();
        let tasks: Vec<Task> = vec![
            tokio::spawn(hand.run(follower.clone(), shutdown.clone())),
            tokio::spawn(TactileService::new(tactile_cfg).expect("tactile").run(follower.clone(), shutdown.clone())),
            tokio::spawn(
                ContactDetectorService::new(ContactDetectorConfig::default())
                    .expect("contacts")
                    .run(follower.clone(), shutdown.clone()),
            ),
            tokio::spawn(gp.run(follower.clone(), shutdown.clone())),
        ];
        let stop_helpers = Arc::new(AtomicBool::new(false));
        let arm_start_s = runner.twin().with(|t| t.time_s());
        let arm_task =
            tokio::spawn(place_arm(runner.twin().clone(), arm_start_s, follower.clone(), Arc::clone(&stop_helpers)));
        let glove_closed = Arc::new(std::sync::Mutex::new(0.0));
        let commanding = Arc::new(AtomicBool::new(true));
        let command_task = tokio::spawn(send_commands(
            leader.clone(),
            Arc::clone(&glove_closed),
            Arc::clone(&commanding),
            Arc::clone(&stop_helpers),
        ));
        Rig {
            runner: Some(runner),
            controller: Some(controller),
            arm_start_s,
            allegro,
            xela,
            follower,
            leader,
            shutdown,
            tasks,
            hand_counters,
            gp_counters,
            glove_closed,
            commanding,
            arm_task,
            command_task,
            stop_helpers,
        }
    }

    fn twin(&self) -> &SharedTwin {
        self.runner.as_ref().expect("runner").twin()
    }

    fn set_glove(&self, closed: f64) {
        *self.glove_closed.lock().expect("lock") = closed;
    }

    async fn hand_states(&self) -> Subscriber<v1::HandState> {
        self.leader.subscriber(&keys::HAND_STATE, SubscribeOptions::default().queue(10_000)).await.expect("hand states")
    }

    /// Waits until a hand state in `mode` reaches the leader.
    async fn wait_mode(&self, states: &Subscriber<v1::HandState>, mode: v1::HandMode) -> v1::HandState {
        self.wait_change(states, mode).await.1
    }

    /// Waits until a hand state in `mode` reaches the leader; also returns the state before it.
    async fn wait_change(
        &self,
        states: &Subscriber<v1::HandState>,
        mode: v1::HandMode,
    ) -> (Option<v1::HandState>, v1::HandState) {
        let t0 = Instant::now();
        let mut before = None;
        loop {
            assert!(t0.elapsed() < WAIT, "hand never reached {mode:?}");
            if let Ok(s) = states.recv_timeout(Duration::from_secs(1)).await {
                if s.mode == mode as i32 {
                    return (before, s);
                }
                before = Some(s);
            }
        }
    }

    /// Waits until the arm is at the grasp pose (sim time past approach + descent).
    async fn wait_arm_settled(&self) {
        let t0 = Instant::now();
        while self.twin().with(|t| t.time_s()) < self.arm_start_s + ARM_SETTLED_S {
            assert!(t0.elapsed() < WAIT, "the twin did not run to the grasp pose");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// Closes the hand on the box once the arm is there.
    async fn grasp(&self) {
        self.wait_arm_settled().await;
        // Close slowly (about 4 s of wall time): a contact is placed with the newest measured
        // posture, which on a loaded machine may lag the reading by tens of milliseconds.
        for k in 1..=40 {
            self.set_glove(f64::from(k) / 40.0);
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    /// Closes the hand on the box, then waits for fresh finger forces with a fingertip
    /// pressing harder than `min_n`.
    async fn grasp_until_touching(&self, forces: &Subscriber<v1::FingerForces>, min_n: f64) {
        self.grasp().await;
        let t0 = Instant::now();
        loop {
            assert!(t0.elapsed() < WAIT, "the fingers never touched");
            if let Ok(f) = forces.recv_timeout(Duration::from_secs(1)).await
                && !f.stale
                && f.normal_force_n.iter().any(|n| *n > min_n)
            {
                return;
            }
        }
    }

    async fn stop(mut self) {
        self.shutdown.trigger();
        self.stop_helpers.store(true, Relaxed);
        for t in self.tasks.drain(..) {
            let r = tokio::time::timeout(WAIT, t).await.expect("service stops in time").expect("service task");
            assert!(r.is_ok(), "service ended with {r:?}");
        }
        let _ = tokio::time::timeout(WAIT, &mut self.arm_task).await;
        let _ = tokio::time::timeout(WAIT, &mut self.command_task).await;
        let (runner, controller) = (self.runner.take(), self.controller.take());
        let (allegro, xela) = (self.allegro, self.xela);
        tokio::task::spawn_blocking(move || {
            drop(xela);
            drop(allegro);
            if let Some(c) = controller {
                c.stop();
            }
            if let Some(r) = runner {
                r.stop();
            }
        })
        .await
        .expect("stop");
        let _ = self.leader.close().await;
        let _ = self.follower.close().await;
    }
}

/// Sim time after the start by which the arm is at the grasp pose (approach 2.5 s + descent 1.5 s + settling).
const ARM_SETTLED_S: f64 = 4.6;

/// Moves the arm over the box along the scripted grasp's waypoints (home → approach → grasp)
/// on the twin's clock, and publishes its measured joints as arm control does.
async fn place_arm(twin: SharedTwin, t_start: f64, bus: Bus, stop: Arc<AtomicBool>) {
    let script = twin.with(|t| GraspScript::new(t)).expect("grasp plan");
    let [home, approach, grasp, _] = script.waypoints();
    let publisher = bus.publisher(&keys::ARM_STATE, "arm").await.expect("arm state publisher");
    let mut tick = tokio::time::interval(Duration::from_millis(8));
    let smooth = |s: f64| {
        let s = s.clamp(0.0, 1.0);
        s * s * (3.0 - 2.0 * s)
    };
    while !stop.load(Relaxed) {
        tick.tick().await;
        let (q, target) = twin.with(|t| {
            let s = t.time_s() - t_start;
            let (a, b, u) = if s < 2.5 { (home, approach, s / 2.5) } else { (approach, grasp, (s - 2.5) / 1.5) };
            let mut target = [0.0; 6];
            for i in 0..6 {
                target[i] = a[i] + smooth(u) * (b[i] - a[i]);
            }
            (t.arm_state().q_rad, target)
        });
        // A refused target (a protective stop) shows up as a failed grasp, with its reason in the log.
        if let Err(e) = twin.with(|t| t.set_arm_target(target)) {
            eprintln!("arm target refused: {e}");
        }
        let mut msg = v1::ArmState { joint_positions_rad: q.to_vec(), ..v1::ArmState::default() };
        let _ = publisher.put(&mut msg).await;
    }
}

/// The leader's hand commands at 50 Hz while `on`.
async fn send_commands(bus: Bus, closed: Arc<std::sync::Mutex<f64>>, on: Arc<AtomicBool>, stop: Arc<AtomicBool>) {
    let publisher = bus.publisher(&keys::HAND_COMMAND, "operator").await.expect("hand command publisher");
    let mut tick = tokio::time::interval(Duration::from_millis(20));
    while !stop.load(Relaxed) {
        tick.tick().await;
        if !on.load(Relaxed) {
            continue;
        }
        let c = *closed.lock().expect("lock");
        let mut msg = v1::HandCommand { glove_angles_rad: glove(c), enable: true, ..v1::HandCommand::default() };
        let _ = publisher.put(&mut msg).await;
    }
}

/// The twin's ground truth sampled against the wall clock (the clock of the tactile readings'
/// stamps), so that a contact is compared with the box where it was at that reading.
struct TruthHistory {
    samples: Arc<std::sync::Mutex<Vec<(i64, teleop_sim::GroundTruth)>>>,
}

impl TruthHistory {
    fn record(twin: SharedTwin, stop: Arc<AtomicBool>) -> Self {
        let samples = Arc::new(std::sync::Mutex::new(Vec::new()));
        let out = Arc::clone(&samples);
        std::thread::spawn(move || {
            while !stop.load(Relaxed) {
                let gt = twin.with(|t| t.ground_truth());
                out.lock().expect("lock").push((teleop_bus::now_ns(), gt));
                std::thread::sleep(Duration::from_millis(1));
            }
        });
        Self { samples }
    }

    fn at(&self, stamp_ns: i64) -> teleop_sim::GroundTruth {
        let samples = self.samples.lock().expect("lock");
        samples.iter().min_by_key(|(t, _)| (t - stamp_ns).abs()).map(|(_, g)| g.clone()).expect("ground truth recorded")
    }
}

/// Distance from `p` to the surface of the box (pose, full size), m.
fn box_surface_distance(gt: &teleop_sim::GroundTruth, p: &Vector3<f64>) -> f64 {
    let local = gt.object_pose.inverse_transform_point(&Point3::from(*p));
    let half = gt.object_size_m / 2.0;
    let q = local.coords.abs() - half;
    let outside = q.map(|v| v.max(0.0)).norm();
    let inside = q.max().min(0.0);
    outside + inside.abs()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn finger_commands_close_the_hand_on_the_box_and_contacts_reach_the_gp() {
    let rig = Rig::new("127.0.0.101", |_, _| {}).await;
    let contacts =
        rig.follower.subscriber(&keys::CONTACTS, SubscribeOptions::default().queue(10_000)).await.expect("contacts");
    let forces =
        rig.leader.subscriber(&keys::FINGER_FORCES, SubscribeOptions::default().queue(10_000)).await.expect("forces");
    let states = rig.hand_states().await;
    let truth = TruthHistory::record(rig.twin().clone(), Arc::clone(&rig.stop_helpers));
    rig.wait_mode(&states, v1::HandMode::Running).await;
    rig.grasp().await;

    // Contacts: every point within 5 mm of the box's true surface; at least two fingers.
    let mut points: Vec<(v1::ContactPoint, f64)> = Vec::new();
    let t0 = Instant::now();
    while t0.elapsed() < WAIT {
        let fingers: std::collections::BTreeSet<i32> = points.iter().map(|(p, _)| p.finger).collect();
        if points.len() >= 4 && fingers.len() >= 2 {
            break;
        }
        if let Ok(msg) = contacts.recv_timeout(Duration::from_secs(1)).await {
            for p in msg.points {
                // The box where it was when the touching reading was taken (it moves while
                // the fingers close on it).
                let gt = truth.at(p.stamp_ns);
                let v = p.position_m.as_ref().expect("position");
                let d = box_surface_distance(&gt, &Vector3::new(v.x, v.y, v.z));
                points.push((p, d));
            }
        }
    }
    let fingers: std::collections::BTreeSet<i32> = points.iter().map(|(p, _)| p.finger).collect();
    let report: Vec<String> =
        points.iter().map(|(p, d)| format!("finger {} taxel {} at {:.1} mm", p.finger, p.taxel, d * 1e3)).collect();
    assert!(points.len() >= 4 && fingers.len() >= 2, "contacts from at least two fingers: {report:?}");
    eprintln!("contacts vs the box's true surface: {report:?}");
    for (p, d) in &points {
        assert!(
            *d <= 0.005,
            "contact of finger {} (taxel {}) is {:.1} mm from the box surface: {report:?}",
            p.finger,
            p.taxel,
            d * 1e3
        );
    }
    // The physics agrees: the closed fingers press on the box.
    let pressing = rig.twin().with(|t| (0..4).filter(|k| t.fingertip_force_n(*k) > 0.05).count());
    assert!(pressing >= 2, "{pressing} fingertips press on the box");

    // The leader's glove sees the touch.
    let t0 = Instant::now();
    let mut touched = None;
    while touched.is_none() && t0.elapsed() < WAIT {
        if let Ok(f) = forces.recv_timeout(Duration::from_secs(1)).await
            && !f.stale
            && f.in_contact.iter().filter(|c| **c).count() >= 2
        {
            touched = Some(f);
        }
    }
    let f = touched.expect("finger forces with contacts reach the leader");
    assert_eq!(f.normal_force_n.len(), 4);
    assert!(
        f.normal_force_n.iter().zip(&f.in_contact).all(|(n, c)| !*c || *n > 0.0),
        "in-contact fingers carry a force: {f:?}"
    );

    // The GP estimator received them.
    let t0 = Instant::now();
    while rig.gp_counters.contacts_received.load(Relaxed) == 0 {
        assert!(t0.elapsed() < WAIT, "the GP estimator never received a contact");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert_eq!(rig.hand_counters.bad_commands.load(Relaxed), 0);
    rig.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn commands_stop_hold_then_relax_to_the_safe_torque() {
    let rig = Rig::new("127.0.0.102", |h, _| {
        h.hold_after_ms = 300.0;
        h.relax_after_ms = 1500.0;
        h.relax_time_s = 0.5;
    })
    .await;
    let states = rig.hand_states().await;
    rig.wait_mode(&states, v1::HandMode::Running).await;
    rig.set_glove(0.6);
    tokio::time::sleep(Duration::from_secs(2)).await;
    rig.wait_mode(&states, v1::HandMode::Running).await;

    rig.commanding.store(false, Relaxed);
    let (running, held) = rig.wait_change(&states, v1::HandMode::Holding).await;
    let running = running.expect("a state before holding");
    assert_eq!(running.mode, v1::HandMode::Running as i32);
    assert_eq!(held.joint_targets_rad.len(), 16);
    let drift =
        held.joint_targets_rad.iter().zip(&running.joint_targets_rad).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    assert!(drift < 0.3, "holding keeps the last targets (moved {drift} rad)");
    rig.wait_mode(&states, v1::HandMode::Relaxed).await;
    // After the ramp every motor's torque is within the safe limit, at the emulated hand.
    let safe = HandControlConfig::default().safe_torque_nm;
    let t0 = Instant::now();
    loop {
        let worst = rig.allegro.hand().torques_nm().iter().fold(0.0_f64, |m, t| m.max(t.abs()));
        // One PWM count of rounding above the limit.
        if worst <= safe + 1.0 / 1200.0 {
            break;
        }
        assert!(t0.elapsed() < WAIT, "torques stay above the safe limit: {worst} N·m");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    // Commands again: running, from the measured posture.
    rig.commanding.store(true, Relaxed);
    rig.wait_mode(&states, v1::HandMode::Running).await;
    rig.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn can_or_tactile_stream_stops_driver_reports_and_finger_forces_go_to_zero() {
    let rig = Rig::new("127.0.0.103", |_, _| {}).await;
    let states = rig.hand_states().await;
    let forces =
        rig.leader.subscriber(&keys::FINGER_FORCES, SubscribeOptions::default().queue(10_000)).await.expect("forces");
    rig.wait_mode(&states, v1::HandMode::Running).await;
    // Touching first, so that "zero" is a change.
    rig.grasp_until_touching(&forces, 0.0).await;

    // The CAN position stream stops: the driver reports it, the hand gets no torque.
    rig.allegro.set_streaming(false);
    rig.wait_mode(&states, v1::HandMode::Disconnected).await;
    let t0 = Instant::now();
    while rig.allegro.hand().torques_nm().iter().any(|t| *t != 0.0) {
        assert!(t0.elapsed() < WAIT, "the motors kept a torque after the stream stopped");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(rig.allegro.hand().counters.watchdog_zeroings >= 1, "the hand's own watchdog zeroed the motors");
    wait_zero_forces(&forces, "the CAN stream stopped").await;
    rig.allegro.set_streaming(true);
    rig.wait_mode(&states, v1::HandMode::Running).await;

    // The tactile stream stops: stale, zero forces.
    rig.xela.set_streaming(false);
    let f = wait_zero_forces(&forces, "the tactile stream stopped").await;
    assert!(f.stale, "a stopped tactile stream is reported stale: {f:?}");
    rig.xela.set_streaming(true);
    let t0 = Instant::now();
    loop {
        assert!(t0.elapsed() < WAIT, "fresh finger forces never came back");
        if let Ok(f) = forces.recv_timeout(Duration::from_secs(1)).await
            && !f.stale
        {
            break;
        }
    }
    rig.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn finger_forces_carry_the_energy_the_contacts_gave_back() {
    // The leader's passivity observer may let out only what the follower's fingertips put in;
    // without `energy_j` it damps every force the operator feels as the finger opens.
    let rig = Rig::new("127.0.0.105", |_, _| {}).await;
    let states = rig.hand_states().await;
    let forces =
        rig.leader.subscriber(&keys::FINGER_FORCES, SubscribeOptions::default().queue(10_000)).await.expect("forces");
    rig.wait_mode(&states, v1::HandMode::Running).await;
    rig.grasp_until_touching(&forces, 0.2).await;
    // Open slowly: the contacts relax, pushing the fingertips back under their force.
    for k in (0..=30).rev() {
        rig.set_glove(f64::from(k) / 30.0);
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    let mut last: Option<Vec<f64>> = None;
    let mut messages = 0;
    while let Some(f) = forces.try_recv() {
        messages += 1;
        assert_eq!(f.energy_j.len(), 4, "every message carries the four fingertips' energy: {f:?}");
        assert!(f.energy_j.iter().all(|e| e.is_finite() && *e >= 0.0), "{f:?}");
        if let Some(prev) = &last {
            assert!(
                f.energy_j.iter().zip(prev).all(|(a, b)| a >= b),
                "cumulative energy never decreases: {:?} after {prev:?}",
                f.energy_j
            );
        }
        last = Some(f.energy_j);
    }
    let last = last.expect("finger forces during the grasp");
    eprintln!("{messages} finger-force messages; fingertips' input energy {last:?} J");
    assert!(last.iter().any(|e| *e > 0.0), "the relaxing contacts put energy into the channels: {last:?}");
    rig.stop().await;
}

/// Waits for finger forces that are all zero with nothing in contact.
async fn wait_zero_forces(forces: &Subscriber<v1::FingerForces>, why: &str) -> v1::FingerForces {
    let t0 = Instant::now();
    loop {
        assert!(t0.elapsed() < WAIT, "finger forces stayed non-zero after {why}");
        if let Ok(f) = forces.recv_timeout(Duration::from_secs(1)).await
            && f.normal_force_n.iter().all(|n| *n == 0.0)
            && f.in_contact.iter().all(|c| !*c)
        {
            return f;
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn garbage_on_the_device_links_crashes_neither_end() {
    let rig = Rig::new("127.0.0.104", |_, _| {}).await;
    let states = rig.hand_states().await;
    let forces =
        rig.leader.subscriber(&keys::FINGER_FORCES, SubscribeOptions::default().queue(10_000)).await.expect("forces");
    rig.wait_mode(&states, v1::HandMode::Running).await;

    // A second CAN client that sends malformed elements and frames no hand understands.
    let addr = rig.allegro.local_addr();
    tokio::task::spawn_blocking(move || {
        let mut s = std::net::TcpStream::connect(addr).expect("connect");
        s.set_read_timeout(Some(Duration::from_secs(5))).expect("timeout");
        let mut hi = [0u8; 64];
        let _ = s.read(&mut hi);
        for junk in [
            &b"< open can0 >"[..],
            b"< rawmode >",
            b"< send 7FF 9 00 >",
            b"<<<<>>>> garbage",
            b"< send 180 2 01 >",
            b"< send 1GG 1 00 >",
            &[0xFF, 0x00, 0x3C, 0x3E][..],
            b"< send 060 8 01 02 03 >",
        ] {
            s.write_all(junk).expect("write");
        }
        std::thread::sleep(Duration::from_millis(300));
    })
    .await
    .expect("garbage client");
    // Garbage on the tactile WebSocket, from a raw TCP client (not even a WebSocket).
    let ws = rig.xela.local_addr();
    tokio::task::spawn_blocking(move || {
        let mut s = std::net::TcpStream::connect(ws).expect("connect");
        let _ = s.write_all(b"GET / HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\n\r\n{not json}\x00\xff");
        std::thread::sleep(Duration::from_millis(300));
    })
    .await
    .expect("garbage ws client");

    let bad = rig.allegro.counters().bad_elements.load(Relaxed) + rig.allegro.hand().counters.malformed;
    assert!(bad >= 3, "the emulated hand counted the garbage ({bad})");
    // Both streams go on, the driver is still running.
    rig.wait_mode(&states, v1::HandMode::Running).await;
    let t0 = Instant::now();
    loop {
        assert!(t0.elapsed() < WAIT, "the tactile stream did not go on");
        if let Ok(f) = forces.recv_timeout(Duration::from_secs(1)).await
            && !f.stale
        {
            break;
        }
    }
    assert_eq!(rig.hand_counters.bad_commands.load(Relaxed), 0);
    rig.stop().await;
}

/// The leader site's own pipeline on the rig's leader bus: the simulated Virtuose and HGlove
/// (a glove finger yields to the force it renders, like an operator's finger), the operator
/// mapping (glove angles → hand commands) and the haptic rendering (finger forces → glove),
/// in place of the rig's scripted hand commands.
struct LeaderSite {
    sim: teleop_virtuose::SimHandle,
    shutdown: Shutdown,
    tasks: Vec<Task>,
}

impl LeaderSite {
    async fn start(rig: &Rig, haptics: teleop_leader::HapticsConfig) -> Self {
        rig.commanding.store(false, Relaxed);
        let (devices, sim) = teleop_virtuose::DevicesService::simulated(teleop_virtuose::DevicesConfig::default());
        sim.set_dead_man(true);
        let (operator, haptics) =
            teleop_leader::leader_services(teleop_leader::OperatorConfig::default(), haptics, None).expect("leader");
        let shutdown = Shutdown::new();
        let tasks: Vec<Task> = vec![
            tokio::spawn(devices.run(rig.leader.clone(), shutdown.clone())),
            tokio::spawn(operator.run(rig.leader.clone(), shutdown.clone())),
            tokio::spawn(haptics.run(rig.leader.clone(), shutdown.clone())),
        ];
        Self { sim, shutdown, tasks }
    }

    /// The operator's fingers at `closed` (0 open … 1 fist). With no calibration on file the
    /// operator's glove reads 0 rad open and 1 rad at the fist on every angle, so the raw
    /// angles are the closedness itself; the mapping turns them into [`glove`]'s angles.
    fn set_glove(&self, closed: f64) {
        self.sim.set_glove_angles([[closed.clamp(0.0, 1.2); 3]; 3]);
    }

    async fn stop(self) {
        self.shutdown.trigger();
        for t in self.tasks {
            let r = tokio::time::timeout(WAIT, t).await.expect("leader service stops in time").expect("leader task");
            assert!(r.is_ok(), "leader service ended with {r:?}");
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn with_passivity_the_glove_renders_the_grasp_without_chatter() {
    // The whole finger loop with the leader's default rendering (passivity on): the glove's
    // fingers close the twin's hand on the box, the fingertips' forces and energy come back,
    // and the glove fingers yield to what they render, so energy flows both ways. The glove
    // must then render what the fingertips feel, through the touch, the squeeze and the hold,
    // without the observer's damper cutting the force in and out.
    let rig = Rig::new("127.0.0.106", |_, _| {}).await;
    let haptics = teleop_leader::HapticsConfig::default();
    assert!(haptics.finger.passivity, "the leader's default rendering has passivity on");
    let (gain, limit) = (haptics.finger.gain, haptics.finger.limit_n);
    let sources = haptics.glove_sources;
    let leader = LeaderSite::start(&rig, haptics).await;
    let states = rig.hand_states().await;
    let forces = rig.leader.subscriber(&keys::FINGER_FORCES, SubscribeOptions::latest()).await.expect("forces");
    rig.wait_mode(&states, v1::HandMode::Running).await;
    rig.wait_arm_settled().await;
    let glove_forces = |f: &v1::FingerForces| {
        [0, 1, 2].map(|g| (gain * f.normal_force_n.get(sources[g]).copied().unwrap_or(0.0)).clamp(0.0, limit))
    };
    // Close the glove over 4 s and hold the fist for 3 s, sampling what the glove renders
    // and what the fingertips want every 5 ms: the touch, the squeeze and the hold.
    let (mut rendered, mut tactile) = (vec![Vec::new(); 3], vec![Vec::new(); 3]);
    let t1 = Instant::now();
    let mut touched = 0.0_f64;
    while t1.elapsed() < Duration::from_secs(7) {
        leader.set_glove(t1.elapsed().as_secs_f64() / 4.0);
        let r = leader.sim.snapshot().rendered_finger_forces_n;
        if let Some(f) = forces.latest().filter(|f| !f.stale) {
            let t = glove_forces(&f);
            touched = t.into_iter().fold(touched, f64::max);
            for g in 0..3 {
                rendered[g].push(r[g]);
                tactile[g].push(t[g]);
            }
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    eprintln!("largest glove force wanted: {touched:.3} N");
    assert!(touched > 0.1, "no glove finger's fingertip touched the box (largest force {touched:.3} N)");
    let quantile = |v: &[f64], q: f64| {
        let mut v = v.to_vec();
        v.sort_by(f64::total_cmp);
        v.get(((v.len() as f64 - 1.0) * q).round() as usize).copied().unwrap_or(0.0)
    };
    let sd = |v: &[f64]| {
        let m = v.iter().sum::<f64>() / v.len().max(1) as f64;
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len().max(1) as f64).sqrt()
    };
    for g in 0..3 {
        let (r, t) = (&rendered[g], &tactile[g]);
        assert!(r.len() > 200, "glove finger {g}: only {} samples in 7 s", r.len());
        // Sample by sample the rendered force lags the message it follows by a few ms (its
        // low-pass and rate limit, which also round off a one-reading spike): quantiles keep
        // a contact's onset, release or spike from counting as a misfit.
        let misfit: Vec<f64> = r.iter().zip(t).map(|(r, t)| (r - t).abs()).collect();
        let (misfit, level) = (quantile(&misfit, 0.5), quantile(t, 0.5));
        let (sd_r, sd_t) = (sd(r), sd(t));
        let (high_r, high_t) = (quantile(r, 0.9), quantile(t, 0.9));
        eprintln!(
            "glove finger {g}: wanted {level:.3} N (sd {sd_t:.3}, p90 {high_t:.3}), rendered off by {misfit:.4} N (sd {sd_r:.3}, p90 {high_r:.3}), {} samples",
            r.len()
        );
        assert!(
            high_r >= 0.8 * high_t,
            "glove finger {g}: the touch's {high_t:.3} N (p90) was rendered as {high_r:.3} N"
        );
        assert!(
            misfit <= 0.1 * level + 0.005,
            "glove finger {g}: rendered force off by {misfit:.4} N from a wanted {level:.3} N"
        );
        assert!(
            sd_r <= 1.2 * sd_t + 0.02,
            "glove finger {g}: the rendered force oscillates (sd {sd_r:.3} N; the fingertip's sd {sd_t:.3} N)"
        );
    }
    leader.stop().await;
    rig.stop().await;
}
