//! `teleop sim`: the digital twin alone. It prints what it serves (scene, robot, sensors,
//! controller cycle), steps in real time on its own thread, publishes the ground truth on the
//! follower's bus and prints a status line now and then. `teleop sim --bench` steps the world
//! as fast as possible through a scripted grasp and prints the step time and real-time factor.

use std::time::Duration;

use anyhow::Context as _;
use teleop_bus::{Bus, Service as _, Site};
use teleop_sim::{
    ObjectConfig, TactileConfig, TaxelLayoutKind, Twin, TwinConfig, bench,
    ground_truth::GroundTruthPublisher,
    runner::{Runner, RunnerConfig, SharedTwin},
    scripted::GraspScript,
};

use crate::{
    cli::{SimArgs, TaxelLayoutArg},
    commands::latency::bus_config,
    runtime,
};

fn twin_config(args: &SimArgs) -> anyhow::Result<TwinConfig> {
    let object: ObjectConfig = args.scene.parse().map_err(anyhow::Error::msg)?;
    let mut cfg = TwinConfig { object, seed: args.seed, ..TwinConfig::default() };
    cfg.arm.cycle_hz = args.cycle_hz;
    cfg.tactile = match args.layout {
        TaxelLayoutArg::Paper => TactileConfig::paper(),
        TaxelLayoutArg::Uskin => TactileConfig::uskin(),
    };
    Ok(cfg)
}

pub fn run(args: SimArgs) -> anyhow::Result<()> {
    runtime::init_tracing();
    let cfg = twin_config(&args)?;
    if args.bench {
        return run_bench(cfg, &args);
    }
    let twin = Twin::new(cfg).context("building the twin")?;
    describe(&twin);
    let shared = SharedTwin::new(twin);
    let runner = Runner::start(shared.clone(), RunnerConfig::default()).context("starting the physics thread")?;
    let rt = runtime::build_runtime()?;
    let result = rt.block_on(async {
        let shutdown = runtime::shutdown_on_signal(args.duration);
        let bus = Bus::open(Site::Follower, &bus_config(&args.session)).await.context("opening the follower bus")?;
        let publisher = GroundTruthPublisher::new(shared.clone(), args.ground_truth_hz);
        let gt_shutdown = shutdown.clone();
        let gt = tokio::spawn(publisher.run(bus.clone(), gt_shutdown));
        let mut script = if args.demo_grasp {
            Some(shared.with(|t| GraspScript::new(t)).context("planning the demonstration grasp")?)
        } else {
            None
        };
        let mut status = tokio::time::interval(Duration::from_secs_f64(args.status_period.max(0.1)));
        let mut drive = tokio::time::interval(Duration::from_millis(1));
        drive.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        loop {
            tokio::select! {
                () = shutdown.wait() => break,
                _ = status.tick() => print_status(&shared, &runner),
                _ = drive.tick(), if script.is_some() => {
                    if let Some(s) = script.as_mut() {
                        shared.with(|t| {
                            let r = s.command(t);
                            if s.done(t) { s.restart(t) } else { r }
                        }).context("demonstration grasp")?;
                    }
                }
            }
        }
        gt.await.context("ground-truth task")?.map_err(|e| anyhow::anyhow!("ground truth: {e}"))?;
        bus.close().await.context("closing the bus")?;
        anyhow::Ok(())
    });
    runner.stop();
    result
}

fn describe(twin: &Twin) {
    let c = twin.config();
    let scene = twin.scene();
    println!(
        "digital twin: scene {} seed {}  physics {:.0} Hz  UR controller cycle {:.0} Hz",
        scene.object, c.seed, c.physics_hz, c.arm.cycle_hz
    );
    let b = twin.box_start_pose();
    println!(
        "  box 0.30 kg 15.5 x 8.25 x 5.5 cm at ({:.3}, {:.3}, {:.3}) m; start base edge {:.0} cm; target marker at ({:.3}, {:.3}) m",
        b.translation.x,
        b.translation.y,
        b.translation.z,
        scene.object.edge_height_m() * 100.0,
        scene.target_pose.translation.x,
        scene.target_pose.translation.y
    );
    if let Some(robot) = twin.robot() {
        let arm: Vec<&str> = robot.arm.iter().map(|j| j.name.as_str()).collect();
        println!(
            "  arm (servo targets in, limits {:.2} rad/s, {:.1} rad/s²): {}",
            c.arm.max_velocity_rad_s[0],
            c.arm.max_acceleration_rad_s2[0],
            arm.join(" ")
        );
        let hand: Vec<&str> = robot.hand.iter().map(|j| j.name.as_str()).collect();
        println!("  hand (16 motor torques in): {}", hand.join(" "));
        let t = twin.tactile_array();
        println!(
            "  tactile: {:?}, {} taxels per fingertip at {:.0} Hz on {}",
            t.config().layout,
            t.config().layout.taxels_per_fingertip(),
            t.config().sample_rate_hz,
            t.fingertip_names().join(" ")
        );
    } else {
        println!("  no robot");
    }
    println!("  ground truth on {} (follower only)", teleop_bus::keys::GROUND_TRUTH.key());
}

fn print_status(shared: &SharedTwin, runner: &Runner) {
    let stats = runner.twin().stats();
    let line = shared.with(|t| {
        let gt = t.ground_truth();
        let arm = t.arm_state();
        let tactile = t.tactile();
        let max_dev = tactile_max_deviation(t);
        format!(
            "t {:>7.2} s  rtf {:.2} (capacity {:.1}x, step {:.0} us)  box ({:.3}, {:.3}, {:.3})  q0 {:+.3}  stop {:?}  tactile #{} max |dz| {:.0}",
            t.time_s(),
            stats.real_time_factor,
            stats.capacity_factor,
            stats.mean_step_us,
            gt.object_pose.translation.x,
            gt.object_pose.translation.y,
            gt.object_pose.translation.z,
            arm.q_rad[0],
            arm.protective_stop,
            tactile.index,
            max_dev
        )
    });
    println!("{line}");
}

fn tactile_max_deviation(t: &Twin) -> f64 {
    let mut worst: f64 = 0.0;
    for (k, tip) in t.tactile().fingertips.iter().enumerate() {
        for (j, raw) in tip.raw.iter().enumerate() {
            if let Some(rest) = t.tactile_array().rest_counts(k, j) {
                worst = worst.max((f64::from(raw[2]) - rest[2]).abs());
            }
        }
    }
    worst
}

fn run_bench(cfg: TwinConfig, args: &SimArgs) -> anyhow::Result<()> {
    let object = cfg.object;
    let layout = cfg.tactile.layout;
    let report = bench::run(cfg, object, args.blocks, args.steps).context("benchmark")?;
    println!(
        "twin bench: scene {} at {:.0} Hz with robot, box and tactile model ({}), {} blocks x {} steps",
        report.object,
        report.physics_hz,
        if layout == TaxelLayoutKind::Paper4 { "4 taxels/tip" } else { "4x4 taxels/tip" },
        report.blocks,
        report.steps_per_block
    );
    println!(
        "  step time per block: median {:.1} us  min {:.1} us  max {:.1} us",
        report.step_us_median, report.step_us_min, report.step_us_max
    );
    println!(
        "  real-time factor: median {:.2}  worst block {:.2}",
        report.real_time_factor_median, report.real_time_factor_worst
    );
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    }
    Ok(())
}
