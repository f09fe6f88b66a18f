//! `teleop bench arm`: the follower's arm path on the twin, measured from the header stamp of
//! a leader pose command to the moment the UR5 driver writes the servoJ target derived from
//! it to the RTDE socket (bus → arm control's checks and IK → velocity/acceleration limiter
//! → driver). The twin steps in real time on its own thread, as in a live run.
//!
//! Measured through the latency monitor, as on two hosts: both sites run their monitor, the
//! run waits until the follower's monitor has estimated the leader's clock offset, and arm
//! control hands the driver each command's stamp on the follower's clock (the offset
//! applied), so the figure is the one a two-host deployment would report. Both sites run in
//! this process, so the estimated offset is also a check of the monitor (it should be ~0).
//! Only the first servo target derived from each command is counted.

use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use anyhow::Context as _;
use nalgebra::Vector3;
use teleop_bus::monitor::{LatencyMonitor, MonitorConfig};
use teleop_bus::{Bus, BusConfig, Service as _, Shutdown, free_loopback_port, keys, keys::Site};
use teleop_follower::arm_control::{ArmControlConfig, ArmControlService, Robot};
use teleop_kinematics::{Model, names};
use teleop_msgs::{convert, v1};
use teleop_sim::ur_controller::service::{TwinService, TwinServiceConfig};
use teleop_sim::ur_controller::{Series, UrControllerConfig};
use teleop_ur5::Ur5DriverConfig;

use super::percentile::percentile_ms;
use crate::cli::BenchArmArgs;
use crate::runtime;

pub fn run(args: BenchArmArgs) -> anyhow::Result<()> {
    runtime::init_tracing();
    let rt = runtime::build_runtime()?;
    let series = if args.e_series { Series::ESeries } else { Series::Cb3 };
    println!(
        "bench arm: {} runs of {:.0} s, leader commands at {:.0} Hz, {:?} controller ({:.0} Hz) on {} (the machine may be loaded: figures are noisy)",
        args.runs,
        args.seconds,
        args.rate,
        series,
        series.cycle_hz(),
        args.address
    );
    let mut medians = Vec::new();
    let mut p99s = Vec::new();
    for run in 0..args.runs.max(1) {
        let Run { latencies_ns: lat, servo_sent: sent, commands, monitor, bus_hop } =
            rt.block_on(one_run(&args, series))?;
        let mut sorted = lat;
        sorted.sort_unstable();
        let (p50, p99, max) = (percentile_ms(&sorted, 0.5), percentile_ms(&sorted, 0.99), percentile_ms(&sorted, 1.0));
        println!(
            "  run {}: {} commands, {} servo targets sent, {} with a command stamp: p50 {:.3} ms  p99 {:.3} ms  max {:.3} ms",
            run + 1,
            commands,
            sent,
            sorted.len(),
            p50,
            p99,
            max
        );
        let rtt = monitor.rtt.unwrap_or_default();
        println!(
            "         monitor: RTT p50 {:.3} ms p99 {:.3} ms ({} pongs), leader clock offset {:+.3} ms; bus hop of the commands p50 {:.3} ms p99 {:.3} ms",
            rtt.p50_ms, rtt.p99_ms, monitor.pongs_received, monitor.clock_offset_ms, bus_hop.p50_ms, bus_hop.p99_ms
        );
        medians.push(p50);
        p99s.push(p99);
    }
    medians.sort_by(f64::total_cmp);
    p99s.sort_by(f64::total_cmp);
    println!(
        "leader command -> servoJ on the wire (latency monitor's clock): p50 {:.3} ms, p99 {:.3} ms (medians over runs)",
        medians[medians.len() / 2],
        p99s[p99s.len() / 2]
    );
    Ok(())
}

/// What one run measured.
struct Run {
    /// Leader command stamp (on the follower's clock) → servoJ target written to the socket.
    latencies_ns: Vec<i64>,
    servo_sent: u64,
    commands: u64,
    /// The follower monitor's view of the link at the end of the run.
    monitor: v1::LinkStats,
    /// The commands' bus hop as the follower's subscriber recorded it (offset-corrected).
    bus_hop: v1::LatencySummary,
}

async fn one_run(args: &BenchArmArgs, series: Series) -> anyhow::Result<Run> {
    let controller = UrControllerConfig {
        address: args.address.parse().context("--address")?,
        series,
        ..UrControllerConfig::default()
    };
    let twin_cfg = TwinServiceConfig { controller, ..TwinServiceConfig::default() };
    let (runner, ctrl) = TwinService::start(&twin_cfg).map_err(|e| anyhow::anyhow!("starting the twin: {e}"))?;
    let port = free_loopback_port()?;
    let follower = Bus::open(Site::Follower, &BusConfig::loopback_listener(port)).await?;
    let leader = Bus::open(Site::Leader, &BusConfig::loopback_connector(port)).await?;
    let shutdown = Shutdown::new();
    let follower_monitor = LatencyMonitor::new(Site::Follower, MonitorConfig::default());
    let monitor = follower_monitor.handle();
    let monitors = [
        tokio::spawn(follower_monitor.run(follower.clone(), shutdown.clone())),
        tokio::spawn(LatencyMonitor::new(Site::Leader, MonitorConfig::default()).run(leader.clone(), shutdown.clone())),
    ];
    let model = Model::ur5_allegro().map_err(|e| anyhow::anyhow!("{e}"))?;
    let q = runner.twin().with(|t| t.arm_state().q_rad);
    let mut full = model.reference_configuration();
    full[..6].copy_from_slice(&q);
    let mut poses = model.new_poses();
    model.forward_kinematics(&full, &mut poses).map_err(|e| anyhow::anyhow!("{e}"))?;
    let start = *poses.get(model.frame(names::HAND_TCP).map_err(|e| anyhow::anyhow!("{e}"))?);
    let mut cfg = ArmControlConfig {
        robot: Robot::Twin,
        driver: Ur5DriverConfig { host: args.address.clone(), ..Ur5DriverConfig::default() },
        ..ArmControlConfig::default()
    };
    for i in 0..3 {
        cfg.workspace_min_m[i] = start.translation.vector[i] - 0.3;
        cfg.workspace_max_m[i] = start.translation.vector[i] + 0.3;
    }
    let mut service = ArmControlService::new(cfg)?;
    let counters = service.counters();
    let driver_rx = service.driver_handle();
    let task = tokio::spawn(service.run(follower.clone(), shutdown.clone()));
    let driver =
        tokio::time::timeout(Duration::from_secs(60), driver_rx).await.context("driver start")?.context("driver")?;
    let t0 = Instant::now();
    while !driver.is_ready() {
        anyhow::ensure!(t0.elapsed() < Duration::from_secs(60), "the driver did not become ready");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    // No figure before the monitor knows the leader's clock.
    while follower.clock().get(Site::Leader).is_none() {
        anyhow::ensure!(t0.elapsed() < Duration::from_secs(60), "the latency monitor estimated no clock offset");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let publisher = leader.publisher(&keys::ARM_COMMAND, "operator").await?;
    // Warm-up: the link and the IK settle before anything is counted.
    let period = Duration::from_secs_f64(1.0 / args.rate.max(1.0));
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut commands = 0u64;
    let started = Instant::now();
    let warmup = 1.0;
    while started.elapsed().as_secs_f64() < warmup + args.seconds {
        tick.tick().await;
        let t = started.elapsed().as_secs_f64();
        // A 3 cm circle at 0.1 m/s, entered smoothly.
        let w = 0.1 / 0.03;
        let ramp = (t / 1.0).min(1.0);
        let d = Vector3::new(0.03 * ramp * ((w * t).cos() - 1.0), 0.03 * ramp * (w * t).sin(), 0.0);
        let mut target = start;
        target.translation.vector += d;
        let mut msg = v1::ArmCommand { target_pose: Some(convert::pose(&target)), enable: true, ..Default::default() };
        publisher.put(&mut msg).await?;
        if t < warmup {
            let _ = driver.take_latencies_ns();
        } else {
            commands += 1;
        }
    }
    let lat = driver.take_latencies_ns();
    let sent = counters.servo_sent.load(Ordering::Relaxed);
    let link = monitor.link(Site::Leader);
    let command_key = keys::ARM_COMMAND.key();
    let bus_hop = follower
        .registry()
        .snapshot()
        .into_iter()
        .find(|s| s.key == command_key)
        .and_then(|s| s.latency)
        .unwrap_or_default();
    shutdown.trigger();
    let _ = tokio::time::timeout(Duration::from_secs(30), task).await;
    for m in monitors {
        let _ = tokio::time::timeout(Duration::from_secs(10), m).await;
    }
    drop(driver);
    let _ = leader.close().await;
    let _ = follower.close().await;
    tokio::task::spawn_blocking(move || {
        ctrl.stop();
        runner.stop();
    })
    .await?;
    Ok(Run { latencies_ns: lat, servo_sent: sent, commands, monitor: link, bus_hop })
}
