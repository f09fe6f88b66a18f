//! The twin on its thread and on the bus: the runner steps it, wakes waiters once per
//! physics step and controller cycle and runs cycle hooks at the start of every cycle; the
//! ground truth reaches a follower subscriber and is refused on the leader site. Loopback
//! only, generous timeouts, no timing assertions.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use teleop_bus::service::{Service, Shutdown};
use teleop_bus::{Bus, BusConfig, Site, SubscribeOptions, free_loopback_port, keys};
use teleop_sim::ground_truth::GroundTruthPublisher;
use teleop_sim::runner::{Runner, RunnerConfig, SharedTwin};
use teleop_sim::{ObjectConfig, Twin, TwinConfig};

fn shared(object: ObjectConfig) -> SharedTwin {
    SharedTwin::new(Twin::new(TwinConfig { object, ..TwinConfig::default() }).expect("twin"))
}

#[test]
fn the_runner_steps_the_twin_and_wakes_cycle_waiters() {
    let twin = shared(ObjectConfig::O2);
    let runner = Runner::start(twin.clone(), RunnerConfig { speed: 4.0, ..RunnerConfig::default() }).expect("thread");
    let first = twin.wait_step(0, Duration::from_secs(30)).expect("a step within 30 s");
    let cycle = twin.with(|t| t.cycle_index());
    let next = twin.wait_cycle(cycle, Duration::from_secs(30)).expect("a controller cycle within 30 s");
    assert!(next > cycle && first >= 1);
    // Commands go in while it runs.
    let home = twin.with(|t| t.config().arm.home_rad);
    twin.with(|t| t.set_arm_target(home)).expect("accepted");
    runner.stop();
    let after = twin.with(|t| t.step_index());
    std::thread::sleep(Duration::from_millis(50));
    assert_eq!(twin.with(|t| t.step_index()), after, "stopped means stopped");
}

#[test]
fn cycle_hooks_run_at_the_start_of_every_cycle_and_their_targets_move_the_arm_in_that_cycle() {
    let twin = shared(ObjectConfig::O2);
    let (steps_per_cycle, home) = twin.with(|t| {
        let c = t.config();
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        let n = (c.physics_hz / c.arm.cycle_hz).round() as u64;
        (n, c.arm.home_rad)
    });
    let mut goal = home;
    goal[0] += 0.05;
    // (step index, cycle index, joint 0's setpoint) at each call.
    let seen = Arc::new(Mutex::new(Vec::new()));
    {
        let seen = seen.clone();
        twin.on_cycle_start(Box::new(move |t| {
            let mut s = seen.lock().expect("lock");
            s.push((t.step_index(), t.cycle_index(), t.arm_controller().setpoint()[0]));
            if t.cycle_index() == 3 {
                t.set_arm_target(goal).expect("accepted");
            }
            s.len() < 40
        }));
    }
    let runner = Runner::start(twin.clone(), RunnerConfig { speed: 4.0, ..RunnerConfig::default() }).expect("thread");
    let mut cycle = 0;
    while cycle < 45 {
        cycle = twin.wait_cycle(cycle, Duration::from_secs(30)).expect("a controller cycle within 30 s");
    }
    runner.stop();
    let seen = seen.lock().expect("lock").clone();
    assert_eq!(seen.len(), 40, "dropped once it returned false");
    for (k, (step, cycle, _)) in seen.iter().enumerate() {
        // Before the step that starts cycle k, every cycle, whatever the threads around do.
        assert_eq!((*step, *cycle), (k as u64 * steps_per_cycle, k as u64), "call {k}");
    }
    // The target set at the start of cycle 3 is followed from cycle 3 on (within the
    // acceleration limit: a·dt² in the first cycle).
    assert_eq!(seen[3].2, home[0]);
    let first = seen[4].2 - home[0];
    let a_dt2 = 15.0 / (125.0 * 125.0);
    assert!((first - a_dt2).abs() < 1e-9, "moved {first} rad in cycle 3");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ground_truth_reaches_the_follower_and_is_refused_on_the_leader() {
    let port = free_loopback_port().expect("port");
    let bus = Bus::open(Site::Follower, &BusConfig::loopback_listener(port)).await.expect("bus");
    let sub = bus.subscriber(&keys::GROUND_TRUTH, SubscribeOptions::default()).await.expect("subscriber");
    let twin = shared(ObjectConfig::O3);
    let shutdown = Shutdown::new();
    let task = tokio::spawn(GroundTruthPublisher::new(twin.clone(), 50.0).run(bus.clone(), shutdown.clone()));
    let msg = sub.recv_timeout(Duration::from_secs(30)).await.expect("a ground-truth message");
    assert_eq!(msg.object, teleop_msgs::v1::ObjectConfig::O3 as i32);
    let pose = msg.object_pose.expect("pose");
    let z = pose.position_m.expect("position").z;
    assert!((z - (0.01 + 0.0775)).abs() < 2e-3, "standing box centre at {z}");
    assert!(msg.header.is_some_and(|h| h.seq >= 1 && h.source_id == "follower/twin"));
    shutdown.trigger();
    tokio::time::timeout(Duration::from_secs(30), task).await.expect("stops").expect("joins").expect("ok");

    let leader = Bus::open(Site::Leader, &BusConfig::loopback_connector(port)).await.expect("leader bus");
    let refused = GroundTruthPublisher::new(twin, 50.0).run(leader.clone(), Shutdown::new()).await;
    assert!(refused.is_err(), "the ground truth is follower-only");
    leader.close().await.expect("close");
    bus.close().await.expect("close");
}
