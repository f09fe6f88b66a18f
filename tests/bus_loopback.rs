//! The bus across two sites on loopback: a leader and a follower zenoh session, separate peers
//! joined over `tcp/127.0.0.1` with multicast off. Typed messages both ways on every QoS
//! profile, header checks, gap counting, garbage and oversized payloads, and the latency
//! monitor's RTT. Every wait has a timeout; nothing depends on tight timing.

use std::time::Duration;

use prost::Message as _;
use teleop_bus::{
    Bus, BusConfig, Publisher, Service as _, Shutdown, Site, SubscribeOptions, Subscriber,
    echo::EchoService,
    free_loopback_port, keys,
    monitor::{LatencyMonitor, MonitorConfig},
};
use teleop_msgs::{Stamped, v1};
use zenoh::Wait as _;

const WAIT: Duration = Duration::from_secs(30);

async fn two_sites() -> (Bus, Bus) {
    let port = free_loopback_port().expect("free port");
    let follower = Bus::open(Site::Follower, &BusConfig::loopback_listener(port)).await.expect("follower session");
    let leader = Bus::open(Site::Leader, &BusConfig::loopback_connector(port)).await.expect("leader session");
    (leader, follower)
}

/// Publishes `make()` until one arrives (the peers connect in the background), then drains.
async fn until_connected<M: Stamped>(publisher: &Publisher<M>, subscriber: &Subscriber<M>, make: impl Fn() -> M) {
    let deadline = tokio::time::Instant::now() + WAIT;
    loop {
        publisher.put(&mut make()).await.expect("put");
        if subscriber.recv_timeout(Duration::from_millis(100)).await.is_ok() {
            break;
        }
        assert!(tokio::time::Instant::now() < deadline, "{} never connected", publisher.key());
    }
    tokio::time::sleep(Duration::from_millis(200)).await;
    while subscriber.try_recv().is_some() {}
}

async fn recv<M: Stamped>(sub: &Subscriber<M>) -> M {
    sub.recv_timeout(WAIT).await.expect("message within the timeout")
}

/// Waits until the subscriber's statistics satisfy `done`.
async fn until_stats<M: Stamped>(sub: &Subscriber<M>, done: impl Fn(&v1::StreamStats) -> bool) -> v1::StreamStats {
    let deadline = tokio::time::Instant::now() + WAIT;
    loop {
        let snap = sub.stats().snapshot();
        if done(&snap) {
            return snap;
        }
        assert!(tokio::time::Instant::now() < deadline, "statistics never matched: {snap:?}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

fn arm_command(x: f64) -> v1::ArmCommand {
    v1::ArmCommand {
        target_pose: Some(v1::Pose {
            position_m: Some(v1::Vector3 { x, y: 0.1, z: 0.3 }),
            orientation: Some(v1::Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }),
        }),
        enable: true,
        ..Default::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn typed_messages_flow_both_ways_on_every_qos_profile() {
    let (leader, follower) = two_sites().await;

    // Leader → follower: control (arm command) and bulk (trial command).
    let arm_pub = leader.publisher(&keys::ARM_COMMAND, "operator").await.expect("publisher");
    // Room for the whole burst below: control queues are short by default (newest wins).
    let arm_sub =
        follower.subscriber(&keys::ARM_COMMAND, SubscribeOptions::default().queue(64)).await.expect("subscriber");
    let trial_pub = leader.publisher(&keys::TRIAL_COMMAND, "experiment").await.expect("publisher");
    let trial_sub = follower.subscriber(&keys::TRIAL_COMMAND, SubscribeOptions::default()).await.expect("subscriber");
    // Follower → leader: state (arm state), control (finger forces), bulk (contacts).
    let state_pub = follower.publisher(&keys::ARM_STATE, "arm").await.expect("publisher");
    let state_sub = leader.subscriber(&keys::ARM_STATE, SubscribeOptions::default()).await.expect("subscriber");
    let force_pub = follower.publisher(&keys::FINGER_FORCES, "tactile").await.expect("publisher");
    let force_sub = leader.subscriber(&keys::FINGER_FORCES, SubscribeOptions::default()).await.expect("subscriber");
    let contact_pub = follower.publisher(&keys::CONTACTS, "contacts").await.expect("publisher");
    let contact_sub = leader.subscriber(&keys::CONTACTS, SubscribeOptions::default()).await.expect("subscriber");

    until_connected(&arm_pub, &arm_sub, || arm_command(0.0)).await;
    until_connected(&trial_pub, &trial_sub, v1::TrialCommand::default).await;
    until_connected(&state_pub, &state_sub, v1::ArmState::default).await;
    until_connected(&force_pub, &force_sub, v1::FingerForces::default).await;
    until_connected(&contact_pub, &contact_sub, v1::Contacts::default).await;

    // Control, leader → follower: content and header arrive intact.
    for i in 0..20 {
        arm_pub.put(&mut arm_command(0.4 + f64::from(i) * 0.001)).await.expect("put");
    }
    let mut last_seq = 0;
    for i in 0..20 {
        let got = recv(&arm_sub).await;
        let h = got.header.clone().expect("stamped");
        assert_eq!(h.source_id, "leader/operator");
        assert!(h.stamp_ns > 0);
        assert!(h.seq > last_seq, "sequence increases");
        last_seq = h.seq;
        let x = got.target_pose.and_then(|p| p.position_m).map(|p| p.x).expect("pose");
        assert!((x - (0.4 + f64::from(i) * 0.001)).abs() < 1e-12);
        assert!(got.enable);
    }

    // Bulk, leader → follower.
    let mut cmd =
        v1::TrialCommand { kind: v1::TrialCommandKind::Reset as i32, trial_id: "t-1".into(), ..Default::default() };
    trial_pub.put(&mut cmd).await.expect("put");
    let got = recv(&trial_sub).await;
    assert_eq!(got.trial_id, "t-1");
    assert_eq!(got.kind(), v1::TrialCommandKind::Reset);

    // State, follower → leader.
    let mut state = v1::ArmState { joint_positions_rad: vec![0.1, -1.2, 1.3, -1.6, -1.57, 0.0], ..Default::default() };
    state_pub.put(&mut state).await.expect("put");
    let got = recv(&state_sub).await;
    assert_eq!(got.joint_positions_rad, state.joint_positions_rad);
    assert_eq!(got.header.expect("stamped").source_id, "follower/arm");

    // Control, follower → leader.
    let mut forces = v1::FingerForces { normal_force_n: vec![1.0, 2.0, 0.0, 3.5], ..Default::default() };
    force_pub.put(&mut forces).await.expect("put");
    assert_eq!(recv(&force_sub).await.normal_force_n, vec![1.0, 2.0, 0.0, 3.5]);

    // Bulk, follower → leader: a burst of contacts arrives complete and in order.
    for i in 0..200 {
        let mut c = v1::Contacts {
            points: vec![v1::ContactPoint {
                position_m: Some(v1::Vector3 { x: f64::from(i), y: 0.0, z: 0.0 }),
                ..Default::default()
            }],
            ..Default::default()
        };
        contact_pub.put(&mut c).await.expect("put");
    }
    for i in 0..200 {
        let got = recv(&contact_sub).await;
        assert_eq!(got.points[0].position_m.as_ref().map(|p| p.x), Some(f64::from(i)));
    }
    let snap = contact_sub.stats().snapshot();
    assert_eq!(snap.gaps, 0);
    assert_eq!(snap.reordered, 0);
    assert!(snap.latency.expect("latency").p50_ms > 0.0);

    leader.close().await.expect("close");
    follower.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn gaps_are_counted_when_sequence_numbers_are_dropped() {
    let (leader, follower) = two_sites().await;
    let trial_pub = leader.publisher(&keys::TRIAL_COMMAND, "experiment").await.expect("publisher");
    let trial_sub =
        follower.subscriber(&keys::TRIAL_COMMAND, SubscribeOptions::default().queue(1024)).await.expect("subscriber");
    let arm_pub = leader.publisher(&keys::ARM_COMMAND, "operator").await.expect("publisher");
    let arm_sub =
        follower.subscriber(&keys::ARM_COMMAND, SubscribeOptions::default().queue(1024)).await.expect("subscriber");
    until_connected(&trial_pub, &trial_sub, v1::TrialCommand::default).await;
    until_connected(&arm_pub, &arm_sub, || arm_command(0.0)).await;
    let base_trial = trial_sub.stats().snapshot();
    let base_arm = arm_sub.stats().snapshot();

    // Every 5th message is stamped (its sequence number used) but never sent.
    let mut dropped = 0u64;
    for i in 1..=100u32 {
        let mut cmd = v1::TrialCommand { trial_id: format!("t-{i}"), ..Default::default() };
        let mut arm = arm_command(f64::from(i));
        if i % 5 == 0 {
            trial_pub.stamp(&mut cmd);
            arm_pub.stamp(&mut arm);
            dropped += 1;
            continue;
        }
        trial_pub.put(&mut cmd).await.expect("put");
        arm_pub.put(&mut arm).await.expect("put");
    }
    // End with a sent message so that the last drop is detectable.
    trial_pub.put(&mut v1::TrialCommand::default()).await.expect("put");
    arm_pub.put(&mut arm_command(0.0)).await.expect("put");
    let sent = 100 - dropped + 1;

    let trial = until_stats(&trial_sub, |s| s.received >= base_trial.received + sent).await;
    assert_eq!(trial.gaps - base_trial.gaps, dropped, "bulk: every dropped sequence number is a gap");
    assert_eq!(trial.reordered, 0);
    // Control drops under congestion by design; on an idle loopback nothing else is lost.
    let arm =
        until_stats(&arm_sub, |s| s.received + s.gaps >= base_arm.received + base_arm.gaps + sent + dropped).await;
    assert!(arm.gaps - base_arm.gaps >= dropped, "control: at least the dropped ones are gaps: {arm:?}");

    leader.close().await.expect("close");
    follower.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_and_oversized_payloads_are_counted_and_survived() {
    let (leader, follower) = two_sites().await;
    let shutdown = Shutdown::new();
    // A running service on the follower: the echo.
    let echo = tokio::spawn(EchoService.run(follower.clone(), shutdown.clone()));
    let ping_pub = leader.publisher(&keys::BENCH_PING, "bench").await.expect("publisher");
    let echo_sub = leader.subscriber(&keys::BENCH_ECHO, SubscribeOptions::default()).await.expect("subscriber");
    // A plain typed subscriber on the follower as well, to read the counters.
    let watch = follower.subscriber(&keys::BENCH_PING, SubscribeOptions::default()).await.expect("subscriber");
    until_connected(&ping_pub, &echo_sub, || arm_command(0.0)).await;
    while watch.try_recv().is_some() {}

    let raw = leader.session().declare_publisher(keys::BENCH_PING.key()).wait().expect("raw publisher");
    // Not protobuf at all (wire type 7 does not exist), truncated varints, a header-less
    // message, and a payload above the control limit.
    let garbage: Vec<Vec<u8>> = vec![vec![0xff; 10], vec![0x0a, 0x80], vec![0x0f, 0x01, 0x02]];
    for g in &garbage {
        raw.put(g.clone()).wait().expect("put");
    }
    raw.put(arm_command(1.0).encode_to_vec()).wait().expect("put header-less");
    let oversized = vec![0u8; keys::BENCH_PING.max_payload_bytes + 1];
    raw.put(oversized).wait().expect("put oversized");

    let snap = until_stats(&watch, |s| s.decode_errors >= 3 && s.header_errors >= 1 && s.oversized >= 1).await;
    assert_eq!(snap.decode_errors, 3);
    assert_eq!(snap.header_errors, 1);
    assert_eq!(snap.oversized, 1);
    assert!(watch.try_recv().is_none(), "nothing bad was delivered");

    // The service still runs, and valid messages after the garbage still arrive.
    assert!(!echo.is_finished(), "the echo service survived");
    let mut ping = arm_command(0.75);
    ping.energy_j = 42.0;
    ping_pub.put(&mut ping).await.expect("put");
    let back = recv(&echo_sub).await;
    assert_eq!(back.energy_j, 42.0);
    assert_eq!(recv(&watch).await.energy_j, 42.0);

    shutdown.trigger();
    tokio::time::timeout(WAIT, echo).await.expect("echo stops").expect("task").expect("echo ok");
    leader.close().await.expect("close");
    follower.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn latency_monitor_reports_a_plausible_rtt() {
    let (leader, follower) = two_sites().await;
    let shutdown = Shutdown::new();
    let config = MonitorConfig { ping_period_ms: 20, stats_period_ms: 200, ..MonitorConfig::default() };
    let leader_monitor = LatencyMonitor::new(Site::Leader, config.clone());
    let follower_monitor = LatencyMonitor::new(Site::Follower, config);
    let leader_view = leader_monitor.handle();
    let follower_view = follower_monitor.handle();
    let stats_sub =
        leader.subscriber(&keys::monitor_stats(Site::Follower), SubscribeOptions::default()).await.expect("subscriber");
    let tasks = [
        tokio::spawn(leader_monitor.run(leader.clone(), shutdown.clone())),
        tokio::spawn(follower_monitor.run(follower.clone(), shutdown.clone())),
    ];

    let deadline = tokio::time::Instant::now() + WAIT;
    let link = loop {
        let link = leader_view.link(Site::Follower);
        if link.rtt.as_ref().is_some_and(|r| r.samples >= 20) && follower_view.link(Site::Leader).pongs_received >= 20 {
            break link;
        }
        assert!(tokio::time::Instant::now() < deadline, "no RTT samples: {link:?}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    let rtt = link.rtt.expect("rtt");
    assert!(rtt.p50_ms > 0.0 && rtt.p50_ms < 50.0, "plausible RTT: {rtt:?}");
    assert!(rtt.max_ms >= rtt.p99_ms && rtt.p99_ms >= rtt.p50_ms);
    // One host, one clock: the estimated offset is within the RTT.
    assert!(link.clock_offset_ms.abs() < rtt.max_ms.max(1.0), "{link:?}");
    assert!(leader.clock().get(Site::Follower).is_some(), "the offset reached the bus's clock table");

    // The follower's monitor publishes its link and stream statistics to the leader.
    let stats = loop {
        let s = recv(&stats_sub).await;
        if !s.links.is_empty() && s.links[0].rtt.as_ref().is_some_and(|r| r.samples > 0) {
            break s;
        }
    };
    assert_eq!(stats.site, "follower");
    assert_eq!(stats.links[0].remote_site, "leader");
    assert!(stats.streams.iter().any(|s| s.key == "teleop/*/monitor/ping" && s.received > 0), "{:?}", stats.streams);

    shutdown.trigger();
    for t in tasks {
        tokio::time::timeout(WAIT, t).await.expect("monitor stops").expect("task").expect("monitor ok");
    }
    leader.close().await.expect("close");
    follower.close().await.expect("close");
}
