//! The twin on its thread and on the bus: the runner steps it and wakes waiters once per
//! physics step and controller cycle; the ground truth reaches a follower subscriber and is
//! refused on the leader site. Loopback only, generous timeouts, no timing assertions.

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
