//! The leader site on loopback TCP against a synthetic follower: simulated devices held
//! through a `SimHandle`, the devices, operator and haptics services, and both sites'
//! latency monitors. Every wait has a generous timeout; nothing depends on tight timing.

use std::{
    sync::{
        Arc,
        atomic::{AtomicBool, Ordering},
    },
    time::{Duration, Instant},
};

use nalgebra::{Isometry3, Vector3};
use teleop_bus::{
    Bus, BusConfig, Publisher, Service, Shutdown, Site, SubscribeOptions, Subscriber, free_loopback_port, keys,
    monitor::{LatencyMonitor, MonitorConfig, MonitorHandle},
};
use teleop_leader::{HapticsConfig, OperatorConfig, mapping::MappingConfig};
use teleop_msgs::{convert, v1};
use teleop_virtuose::{
    DevicesConfig, DevicesService, SimHandle,
    sim::{ArmFault, SimConfig},
};

const WAIT: Duration = Duration::from_secs(20);

struct Site2 {
    leader: Bus,
    follower: Bus,
    shutdown: Shutdown,
    follower_monitor: Shutdown,
    sim: SimHandle,
    handle: MonitorHandle,
    forces: Publisher<v1::FingerForces>,
    tasks: Vec<tokio::task::JoinHandle<Result<(), teleop_bus::service::ServiceError>>>,
}

fn fast_monitor() -> MonitorConfig {
    MonitorConfig { ping_period_ms: 20, stats_period_ms: 100, silence_bound_ms: 300.0, ..MonitorConfig::default() }
}

async fn start(haptics: HapticsConfig) -> Site2 {
    let port = free_loopback_port().expect("port");
    let follower = Bus::open(Site::Follower, &BusConfig::loopback_listener(port)).await.expect("follower bus");
    let leader = Bus::open(Site::Leader, &BusConfig::loopback_connector(port)).await.expect("leader bus");
    let shutdown = Shutdown::new();
    let follower_monitor = shutdown.child();
    let lm = LatencyMonitor::new(Site::Leader, fast_monitor());
    let handle = lm.handle();
    let mut tasks = Vec::new();
    tasks.push(tokio::spawn(lm.run(leader.clone(), shutdown.clone())));
    tasks.push(tokio::spawn(
        LatencyMonitor::new(Site::Follower, fast_monitor()).run(follower.clone(), follower_monitor.clone()),
    ));
    let devices_cfg =
        DevicesConfig { sim: SimConfig { position_noise_m: 0.0, ..SimConfig::default() }, ..DevicesConfig::default() };
    let (devices, sim) = DevicesService::simulated(devices_cfg);
    sim.set_dead_man(true);
    let operator_cfg = OperatorConfig { mapping: MappingConfig::default(), ..OperatorConfig::default() };
    let (operator, haptics) =
        teleop_leader::leader_services(operator_cfg, haptics, Some(handle.clone())).expect("valid");
    tasks.push(tokio::spawn(devices.run(leader.clone(), shutdown.clone())));
    tasks.push(tokio::spawn(operator.run(leader.clone(), shutdown.clone())));
    tasks.push(tokio::spawn(haptics.run(leader.clone(), shutdown.clone())));
    let forces = follower.publisher(&keys::FINGER_FORCES, "tactile").await.expect("publisher");
    Site2 { leader, follower, shutdown, follower_monitor, sim, handle, forces, tasks }
}

impl Site2 {
    async fn stop(self) {
        self.shutdown.trigger();
        for t in self.tasks {
            let res = tokio::time::timeout(WAIT, t).await.expect("service stops");
            res.expect("no panic").expect("service ran cleanly");
        }
        let _ = self.leader.close().await;
        let _ = self.follower.close().await;
    }

    async fn wait_link_healthy(&self) {
        let deadline = Instant::now() + WAIT;
        loop {
            let l = self.handle.link(Site::Follower);
            if l.rtt.as_ref().is_some_and(|r| r.samples > 3) && !l.degraded {
                return;
            }
            assert!(Instant::now() < deadline, "link not healthy: {l:?}");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    async fn publish_forces(&self, index_middle_ring_thumb: [f64; 4], energy_j: &[f64]) {
        let mut msg = v1::FingerForces {
            header: None,
            normal_force_n: index_middle_ring_thumb.to_vec(),
            in_contact: index_middle_ring_thumb.iter().map(|f| *f > 0.0).collect(),
            stale: false,
            energy_j: energy_j.to_vec(),
        };
        self.forces.put(&mut msg).await.expect("put");
    }
}

/// Waits until `f` holds on fresh messages of `sub`.
async fn until<M: teleop_msgs::Stamped>(sub: &Subscriber<M>, what: &str, mut f: impl FnMut(&M) -> bool) -> M {
    let deadline = Instant::now() + WAIT;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        assert!(!left.is_zero(), "not within {WAIT:?}: {what}");
        if let Ok(m) = sub.recv_timeout(left).await
            && f(&m)
        {
            return m;
        }
    }
}

async fn wait_sim(what: &str, mut f: impl FnMut() -> bool) {
    let deadline = Instant::now() + WAIT;
    while !f() {
        assert!(Instant::now() < deadline, "not within {WAIT:?}: {what}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

fn no_passivity() -> HapticsConfig {
    let mut cfg = HapticsConfig::default();
    cfg.finger.passivity = false;
    cfg
}

async fn follow(haptics: HapticsConfig, follower_energy_j: Vec<f64>) {
    let site = start(haptics).await;
    site.wait_link_healthy().await;
    // Hold the fingers still: fingertip forces must arrive at the glove as they are.
    site.sim.set_glove_angles([[0.0, 0.6, 0.4]; 3]);
    for forces in [[2.0, 3.0, 0.0, 1.0], [0.5, 0.0, 4.0, 6.0], [0.0, 0.0, 0.0, 0.0]] {
        // Glove order: thumb ← thumb (3), index ← index (0), middle ← middle (1).
        let want = [forces[3], forces[0], forces[1]];
        let deadline = Instant::now() + WAIT;
        let mut good = 0;
        loop {
            site.publish_forces(forces, &follower_energy_j).await;
            let got = site.sim.snapshot().rendered_finger_forces_n;
            if got.iter().zip(want).all(|(g, w)| (g - w).abs() <= 0.05 * w.max(1.0)) {
                good += 1;
                if good > 50 {
                    break;
                }
            } else {
                good = 0;
            }
            assert!(Instant::now() < deadline, "glove forces {got:?} never followed {want:?}");
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
    }
    site.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn finger_forces_at_the_glove_follow_the_follower() {
    follow(no_passivity(), Vec::new()).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn finger_forces_follow_with_passivity_when_the_follower_supplies_the_energy() {
    // A follower whose contacts report ample energy supply: the observers never bind.
    follow(HapticsConfig::default(), vec![1.0e3; 4]).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_fixture_pushes_back_and_the_target_never_leaves_the_box() {
    let haptics = HapticsConfig::default();
    let k = haptics.arm.fixture_stiffness_n_m;
    let weight = Vector3::from(haptics.arm.weight_compensation_n);
    let site = start(haptics).await;
    site.wait_link_healthy().await;
    let cfg = MappingConfig::default();
    let arm = site.leader.subscriber(&keys::ARM_COMMAND, SubscribeOptions::default().queue(4096)).await.expect("sub");
    let states = site.leader.subscriber(&keys::HAPTIC_DEVICE_STATE, SubscribeOptions::latest()).await.expect("sub");
    // The +x wall in leader coordinates (scale 1, no rotation): max_x − home_x.
    let wall = cfg.workspace_max_m[0] - cfg.home_m[0];
    // The operator pushes the hand well past the wall; the handle settles where the grip and
    // the wall balance.
    site.sim.set_hand_pose(&Isometry3::translation(wall + 0.05, 0.0, -weight.z / 300.0));
    let mut checked = 0;
    let deadline = Instant::now() + WAIT;
    loop {
        let s = until(&states, "device state", |_| true).await;
        let p = convert::to_isometry(s.pose.as_ref().expect("pose")).expect("valid").translation.vector;
        let w = s.rendered_wrench.as_ref().and_then(|w| w.force_n.as_ref()).expect("wrench");
        let v = s.velocity.as_ref().and_then(|t| t.linear_m_s.as_ref()).expect("velocity");
        let penetration = p.x - wall;
        let settled = v.x.abs() < 1e-3 && penetration > 0.015;
        if settled {
            let wall_force = w.x - weight.x;
            let expected = -k * penetration;
            assert!(
                (wall_force - expected).abs() <= 0.05 * expected.abs(),
                "restoring force {wall_force} N for {penetration} m (expected {expected} N)"
            );
            checked += 1;
            if checked > 20 {
                break;
            }
        }
        assert!(Instant::now() < deadline, "the handle never settled past the wall (at {p:?})");
    }
    // Push to exactly 2 cm: the hand where grip and wall balance at 2 cm.
    let f_wall = k * 0.02;
    site.sim.set_hand_pose(&Isometry3::translation(wall + 0.02 + f_wall / 300.0, 0.0, -weight.z / 300.0));
    let s = until(&states, "handle settled 2 cm past the wall", |s| {
        let p = convert::to_isometry(s.pose.as_ref().expect("pose")).expect("valid").translation.vector;
        let v = s.velocity.as_ref().and_then(|t| t.linear_m_s.as_ref()).map_or(1.0, |v| v.x.abs());
        (p.x - wall - 0.02).abs() < 1e-3 && v < 1e-3
    })
    .await;
    let p = convert::to_isometry(s.pose.as_ref().expect("pose")).expect("valid").translation.vector;
    let fx = s.rendered_wrench.and_then(|w| w.force_n).expect("force").x;
    let penetration = p.x - wall;
    assert!((fx + k * penetration).abs() <= 0.05 * k * penetration, "{fx} N at {penetration} m");

    // Every target the follower was sent is inside the box.
    let mut n = 0;
    while let Some(cmd) = arm.try_recv() {
        let t = convert::to_isometry(cmd.target_pose.as_ref().expect("target")).expect("valid").translation.vector;
        for i in 0..3 {
            assert!(
                t[i] >= cfg.workspace_min_m[i] - 1e-9 && t[i] <= cfg.workspace_max_m[i] + 1e-9,
                "target {t:?} outside the box"
            );
        }
        n += 1;
    }
    assert!(n > 100, "{n} commands");
    site.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_input_zeroes_the_force_holds_the_follower_and_is_reported() {
    let site = start(no_passivity()).await;
    site.wait_link_healthy().await;
    let arm = site.leader.subscriber(&keys::ARM_COMMAND, SubscribeOptions::latest()).await.expect("sub");
    let hand = site.leader.subscriber(&keys::HAND_COMMAND, SubscribeOptions::latest()).await.expect("sub");
    let events =
        site.leader.subscriber(&keys::HAPTIC_EVENTS, SubscribeOptions::default().queue(256)).await.expect("sub");
    site.sim.set_glove_angles([[0.0, 0.5, 0.3]; 3]);
    until(&arm, "enabled by the dead-man", |c| c.enable && !c.hold).await;
    let feed = |forces| site.publish_forces(forces, &[]);
    feed([2.0, 2.0, 2.0, 2.0]).await;

    let kind = |k: v1::HapticEventKind| move |e: &v1::HapticEvent| e.kind == k as i32;

    // NaN readings.
    site.sim.set_arm_fault(ArmFault::NanReading);
    let e = until(&events, "invalid reading reported", kind(v1::HapticEventKind::InvalidReading)).await;
    assert!(e.detail.contains("not finite"), "{}", e.detail);
    until(&arm, "follower held on NaN", |c| c.hold && !c.enable).await;
    wait_sim("zero wrench on NaN", || site.sim.snapshot().rendered_wrench == [0.0; 6]).await;
    site.sim.set_arm_fault(ArmFault::None);
    until(&arm, "released", |c| c.enable && !c.hold).await;

    // Out-of-range readings.
    site.sim.set_arm_fault(ArmFault::OutOfRange);
    until(&events, "out of range reported", kind(v1::HapticEventKind::InvalidReading)).await;
    until(&arm, "follower held out of range", |c| c.hold && !c.enable).await;
    wait_sim("zero wrench out of range", || site.sim.snapshot().rendered_wrench == [0.0; 6]).await;
    site.sim.set_arm_fault(ArmFault::None);
    until(&arm, "released", |c| c.enable && !c.hold).await;

    // Emergency stop.
    site.sim.set_emergency_stop(true);
    until(&events, "emergency stop reported", kind(v1::HapticEventKind::EmergencyStop)).await;
    until(&arm, "follower held on e-stop", |c| c.hold && !c.enable).await;
    until(&hand, "hand held on e-stop", |c| c.hold && !c.enable).await;
    wait_sim("zero force on e-stop", || {
        let s = site.sim.snapshot();
        s.rendered_wrench == [0.0; 6] && s.rendered_finger_forces_n == [0.0; 3]
    })
    .await;
    site.sim.set_emergency_stop(false);
    until(&events, "e-stop cleared", kind(v1::HapticEventKind::EmergencyStopCleared)).await;
    until(&arm, "released", |c| c.enable && !c.hold).await;

    // A glove finger stops answering: its force is zero, the hand is held, the arm is not.
    let deadline = Instant::now() + WAIT;
    while site.sim.snapshot().rendered_finger_forces_n[1] < 1.0 {
        feed([2.0, 2.0, 2.0, 2.0]).await;
        assert!(Instant::now() < deadline, "finger force never rendered");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    site.sim.set_finger_unresponsive(1, true);
    let e = until(&events, "finger lost reported", kind(v1::HapticEventKind::FingerLost)).await;
    assert!(e.detail.contains("index"), "{}", e.detail);
    until(&hand, "hand held on a lost finger", |c| c.hold && !c.enable).await;
    let c = until(&arm, "arm still enabled", |_| true).await;
    assert!(c.enable, "a lost glove finger does not stop the arm");
    wait_sim("lost finger's force zero", || {
        feed_sync(&site);
        let s = site.sim.snapshot();
        s.rendered_finger_forces_n[1] == 0.0 && s.rendered_finger_forces_n[0] > 1.0
    })
    .await;
    site.sim.set_finger_unresponsive(1, false);
    until(&events, "finger recovered", kind(v1::HapticEventKind::FingerRecovered)).await;
    until(&hand, "hand released", |c| c.enable && !c.hold).await;
    site.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn forces_that_stop_arriving_fade_out_as_a_ramp_not_a_step() {
    let site = start(no_passivity()).await;
    site.wait_link_healthy().await;
    site.sim.set_glove_angles([[0.0, 0.6, 0.4]; 3]);
    // Index (glove 1) at 2 N, steadily.
    let deadline = Instant::now() + WAIT;
    let mut good = 0;
    while good < 50 {
        site.publish_forces([2.0, 0.0, 0.0, 0.0], &[]).await;
        let f = site.sim.snapshot().rendered_finger_forces_n[1];
        good = if (f - 2.0).abs() < 0.1 { good + 1 } else { 0 };
        assert!(Instant::now() < deadline, "the index force never settled at 2 N: {f}");
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    // The follower's forces stop: what the glove renders ramps down over the fade time
    // (0.3 s by default), instead of dropping to 0 in the few ms of the force filter. A lower
    // bound on the ramp's duration: a loaded machine only makes the ramp longer.
    let mut ramp_start: Option<Instant> = None;
    let ramp = loop {
        let f = site.sim.snapshot().rendered_finger_forces_n[1];
        if f < 1.8 && ramp_start.is_none() {
            ramp_start = Some(Instant::now());
        }
        if f < 1e-3 {
            break ramp_start.map_or(Duration::ZERO, |t| t.elapsed());
        }
        assert!(Instant::now() < deadline + WAIT, "the force never faded out: {f}");
        tokio::time::sleep(Duration::from_millis(1)).await;
    };
    assert!(ramp >= Duration::from_millis(150), "stale forces went to zero in {ramp:?}: a step, not a fade");
    site.stop().await;
}

/// Keeps the follower's forces fresh from a synchronous closure.
fn feed_sync(site: &Site2) {
    let mut msg = v1::FingerForces {
        header: None,
        normal_force_n: vec![2.0; 4],
        in_contact: vec![true; 4],
        stale: false,
        energy_j: Vec::new(),
    };
    let _ = site.forces.put_blocking(&mut msg);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_degraded_link_fades_feedback_out_and_holds_the_follower() {
    let site = start(no_passivity()).await;
    site.wait_link_healthy().await;
    let arm = site.leader.subscriber(&keys::ARM_COMMAND, SubscribeOptions::latest()).await.expect("sub");
    let events =
        site.leader.subscriber(&keys::HAPTIC_EVENTS, SubscribeOptions::default().queue(256)).await.expect("sub");
    site.sim.set_glove_angles([[0.0, 0.5, 0.3]; 3]);
    until(&arm, "enabled", |c| c.enable && !c.hold).await;
    wait_sim("feedback rendered", || {
        feed_sync(&site);
        site.sim.snapshot().rendered_finger_forces_n[1] > 1.9
    })
    .await;
    // The follower keeps sending its forces (only its monitor goes silent), as a real
    // follower would: the fade below is the link's, not that of forces going stale.
    let feeding = Arc::new(AtomicBool::new(true));
    let feeder = {
        let forces = site.follower.publisher(&keys::FINGER_FORCES, "tactile-feed").await.expect("publisher");
        let feeding = Arc::clone(&feeding);
        std::thread::spawn(move || {
            while feeding.load(Ordering::Relaxed) {
                let mut msg =
                    v1::FingerForces { normal_force_n: vec![2.0; 4], in_contact: vec![true; 4], ..Default::default() };
                let _ = forces.put_blocking(&mut msg);
                std::thread::sleep(Duration::from_millis(2));
            }
        })
    };
    // The follower's monitor stops answering: the leader's monitor sees silence.
    site.follower_monitor.trigger();
    let e = until(&events, "link degraded reported", |e| e.kind == v1::HapticEventKind::LinkDegraded as i32).await;
    assert!(e.detail.contains("hold"), "{}", e.detail);
    until(&arm, "follower told to hold", |c| c.hold && !c.enable).await;
    // Feedback fades: it decreases through intermediate values, then reaches zero.
    let mut seen_between = false;
    let deadline = Instant::now() + WAIT;
    loop {
        let f = site.sim.snapshot().rendered_finger_forces_n[1];
        if f > 0.05 && f < 1.9 {
            seen_between = true;
        }
        if f == 0.0 {
            break;
        }
        assert!(Instant::now() < deadline, "feedback did not fade out");
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    // Still degraded a while later (the monitor's figures keep changing): no new event.
    tokio::time::sleep(Duration::from_millis(600)).await;
    let mut repeated = 0;
    while let Some(e) = events.try_recv() {
        repeated += usize::from(e.kind == v1::HapticEventKind::LinkDegraded as i32);
    }
    feeding.store(false, Ordering::Relaxed);
    let _ = feeder.join();
    assert!(seen_between, "a fade, not a cut");
    assert_eq!(repeated, 0, "one link-degraded event per degradation, not one per change of its figures");
    site.stop().await;
}
