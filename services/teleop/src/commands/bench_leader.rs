//! `teleop bench leader`: the leader's device loop and its finger-force pipeline, measured.
//!
//! 1. The device loop on the VirtuoseAPI library (by default the fake of this repository:
//!    the real loading path), Virtuose and HGlove, with setpoints fed at 1 kHz from another
//!    thread: cycle work time and period p50/p99/max, and missed cycles.
//! 2. The pipeline from a synthetic follower to the glove, on loopback TCP between two
//!    sessions: force steps published as `FingerForces` → haptics service → `HapticForceCommand`
//!    → device loop → the fake glove. Latency of each step to 10 % and 50 % of its size at the
//!    glove, with the finger channel's passivity controller off and on, side by side.

use std::{
    path::PathBuf,
    sync::{
        Arc, Mutex,
        atomic::{AtomicBool, Ordering},
    },
    time::{Duration, Instant},
};

use anyhow::{Context as _, bail};
use teleop_bus::{
    Bus, BusConfig, Service as _, Shutdown, Site, SubscribeOptions, free_loopback_port, keys,
    monitor::{LatencyMonitor, MonitorConfig},
};
use teleop_leader::{HapticsConfig, OperatorConfig};
use teleop_msgs::v1;
use teleop_virtuose::{
    DeviceHub, DeviceLoop, DevicesConfig, DevicesService, ForceSetpoint, LoopConfig,
    api::VirtuoseLibrary,
    fake_lib,
    hglove::{HGlove, HGloveConfig},
    virtuose::{VirtuoseArm, VirtuoseConfig},
};

use crate::{cli::BenchLeaderArgs, runtime};

const STEP_N: f64 = 3.0;
const STEP_PERIOD: Duration = Duration::from_millis(300);

fn library(args: &BenchLeaderArgs) -> anyhow::Result<PathBuf> {
    if let Some(p) = &args.library {
        return Ok(p.clone());
    }
    if let Some(p) = fake_lib::near_executable() {
        return Ok(p);
    }
    fake_lib::build()
        .map_err(|e| anyhow::anyhow!("no --library given and the fake VirtuoseAPI could not be built: {e}"))
}

fn open(lib: &Arc<VirtuoseLibrary>, port: u16) -> anyhow::Result<(VirtuoseArm, HGlove)> {
    let arm =
        VirtuoseArm::open(lib, &VirtuoseConfig { address: format!("localhost#{port}"), ..VirtuoseConfig::default() })?;
    let glove = HGlove::open(
        lib,
        &HGloveConfig { addresses: [1, 2, 3].map(|i| format!("localhost#{}", port + i)), ..HGloveConfig::default() },
    )?;
    Ok((arm, glove))
}

fn quantiles(mut v: Vec<f64>) -> (f64, f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    v.sort_by(f64::total_cmp);
    let pick = |q: f64| v[((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
    (pick(0.5), pick(0.99), v[v.len() - 1])
}

struct LoopFigures {
    cycles: u64,
    missed: u64,
    work: (f64, f64, f64),
    period: (f64, f64, f64),
}

fn device_loop(lib: &Arc<VirtuoseLibrary>, seconds: f64) -> anyhow::Result<LoopFigures> {
    let (arm, glove) = open(lib, 54000)?;
    let (hub, _events) = DeviceHub::new();
    let lp = DeviceLoop::start(Box::new(arm), Some(Box::new(glove)), LoopConfig::default(), Arc::clone(&hub))?;
    let stop = Arc::new(AtomicBool::new(false));
    let (h, s) = (Arc::clone(&hub), Arc::clone(&stop));
    let feeder = std::thread::spawn(move || {
        let t0 = Instant::now();
        while !s.load(Ordering::Relaxed) {
            let t = t0.elapsed().as_secs_f64();
            let f = 2.0 * (std::f64::consts::TAU * 0.5 * t).sin();
            h.set_setpoint(ForceSetpoint { wrench: [f, 0.0, 1.0, 0.0, 0.0, 0.0], finger_forces_n: [f.abs(); 3] });
            std::thread::sleep(Duration::from_millis(1));
        }
    });
    // Let the loop power up on fresh setpoints, then measure a clean window.
    std::thread::sleep(Duration::from_millis(300));
    let before = hub.stats();
    std::thread::sleep(Duration::from_secs_f64(seconds));
    let after = hub.stats();
    stop.store(true, Ordering::Relaxed);
    let _ = feeder.join();
    lp.stop();
    // The histograms are cumulative; the window's figures are close enough to the totals
    // after a 0.3 s warm-up, so quantiles are read from the totals and counts from the window.
    Ok(LoopFigures {
        cycles: after.cycles - before.cycles,
        missed: after.missed - before.missed,
        work: (after.cycle_us.quantile_us(0.5), after.cycle_us.quantile_us(0.99), after.cycle_us.max_us()),
        period: (after.period_us.quantile_us(0.5), after.period_us.quantile_us(0.99), after.period_us.max_us()),
    })
}

struct PipelineFigures {
    onset_ms: (f64, f64, f64),
    half_ms: (f64, f64, f64),
    steps: usize,
}

async fn pipeline(
    lib: &Arc<VirtuoseLibrary>,
    passivity: bool,
    steps: usize,
    port_base: u16,
) -> anyhow::Result<PipelineFigures> {
    let port = free_loopback_port()?;
    let follower = Bus::open(Site::Follower, &BusConfig::loopback_listener(port)).await?;
    let leader = Bus::open(Site::Leader, &BusConfig::loopback_connector(port)).await?;
    let shutdown = Shutdown::new();
    let fast = MonitorConfig { ping_period_ms: 20, stats_period_ms: 200, ..MonitorConfig::default() };
    let leader_monitor = LatencyMonitor::new(Site::Leader, fast.clone());
    let handle = leader_monitor.handle();
    tokio::spawn(leader_monitor.run(leader.clone(), shutdown.clone()));
    tokio::spawn(LatencyMonitor::new(Site::Follower, fast).run(follower.clone(), shutdown.clone()));

    let (arm, glove) = open(lib, port_base)?;
    let devices = DevicesService::with_devices(DevicesConfig::default(), Box::new(arm), Some(Box::new(glove)));
    let mut haptics_cfg = HapticsConfig::default();
    haptics_cfg.finger.passivity = passivity;
    let (operator, haptics) =
        teleop_leader::leader_services(OperatorConfig::default(), haptics_cfg, Some(handle.clone()))
            .map_err(|e| anyhow::anyhow!(e))?;
    let tasks = vec![
        tokio::spawn(devices.run(leader.clone(), shutdown.clone())),
        tokio::spawn(operator.run(leader.clone(), shutdown.clone())),
        tokio::spawn(haptics.run(leader.clone(), shutdown.clone())),
    ];

    let states = leader.subscriber(&keys::HAPTIC_DEVICE_STATE, SubscribeOptions::default().queue(8192)).await?;
    let forces_pub = follower.publisher(&keys::FINGER_FORCES, "tactile").await?;

    // Wait until the link is measured healthy (otherwise feedback is faded out).
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let l = handle.link(Site::Follower);
        if l.rtt.as_ref().is_some_and(|r| r.samples > 5) && !l.degraded {
            break;
        }
        if Instant::now() > deadline {
            bail!("the loopback link did not become healthy within 20 s");
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    // Let the fade (recover 1 s + fade in 1 s) reach full gain.
    let settle_until = Instant::now() + Duration::from_millis(2500);
    let step_times: Arc<Mutex<Vec<(Instant, f64)>>> = Arc::new(Mutex::new(Vec::new()));
    let samples: Arc<Mutex<Vec<(Instant, f64)>>> = Arc::new(Mutex::new(Vec::with_capacity(100_000)));
    let collect = {
        let samples = Arc::clone(&samples);
        let shutdown = shutdown.clone();
        tokio::spawn(async move {
            loop {
                tokio::select! {
                    () = shutdown.wait() => break,
                    s = states.recv() => {
                        let v = s.rendered_finger_forces_n.get(1).copied().unwrap_or(0.0);
                        samples.lock().unwrap_or_else(|p| p.into_inner()).push((Instant::now(), v));
                    }
                }
            }
        })
    };
    let mut tick = tokio::time::interval(Duration::from_millis(2));
    let mut level = 0.0;
    let mut next_step = settle_until;
    let mut done = 0usize;
    loop {
        tick.tick().await;
        let now = Instant::now();
        if now >= next_step {
            if done == steps * 2 {
                break;
            }
            level = if level == 0.0 { STEP_N } else { 0.0 };
            step_times.lock().unwrap_or_else(|p| p.into_inner()).push((now, level));
            done += 1;
            next_step = now + STEP_PERIOD;
        }
        let mut msg = v1::FingerForces {
            header: None,
            normal_force_n: vec![level; 4],
            in_contact: vec![level > 0.0; 4],
            stale: false,
            energy_j: Vec::new(),
        };
        forces_pub.put(&mut msg).await?;
    }
    shutdown.trigger();
    for t in tasks {
        if let Ok(Err(e)) = t.await {
            tracing::warn!("service ended with an error: {e}");
        }
    }
    let _ = collect.await;
    let steps_v = step_times.lock().unwrap_or_else(|p| p.into_inner()).clone();
    let samples_v = samples.lock().unwrap_or_else(|p| p.into_inner()).clone();
    let (mut onset, mut half) = (Vec::new(), Vec::new());
    for (i, (t, target)) in steps_v.iter().enumerate() {
        let from = STEP_N - target;
        let end = steps_v.get(i + 1).map_or(t.checked_add(STEP_PERIOD).unwrap_or(*t), |(n, _)| *n);
        let reached = |frac: f64| {
            samples_v
                .iter()
                .find(|(at, v)| *at >= *t && *at < end && (v - from).abs() >= frac * STEP_N)
                .map(|(at, _)| at.duration_since(*t).as_secs_f64() * 1e3)
        };
        if let Some(ms) = reached(0.1) {
            onset.push(ms);
        }
        if let Some(ms) = reached(0.5) {
            half.push(ms);
        }
    }
    let _ = leader.close().await;
    let _ = follower.close().await;
    Ok(PipelineFigures { onset_ms: quantiles(onset), half_ms: quantiles(half.clone()), steps: half.len() })
}

pub fn run(args: BenchLeaderArgs) -> anyhow::Result<()> {
    if !(args.seconds.is_finite() && args.seconds > 0.0) {
        bail!("--seconds must be positive");
    }
    let path = library(&args)?;
    let lib = VirtuoseLibrary::load(&path).with_context(|| format!("loading {}", path.display()))?;
    eprintln!("device loop: {} s at 1 kHz on {} …", args.seconds, path.display());
    let lf = device_loop(&lib, args.seconds)?;
    let missed_pct = 100.0 * lf.missed as f64 / (lf.cycles + lf.missed).max(1) as f64;
    println!("teleop bench leader: device loop (Virtuose + HGlove) on {}", path.display());
    println!(
        "  cycles {}  missed {} ({missed_pct:.3} %)   target < 1 %: {}",
        lf.cycles,
        lf.missed,
        if missed_pct < 1.0 { "met" } else { "NOT met" }
    );
    println!("  {:<22} {:>9} {:>9} {:>9}", "", "p50 µs", "p99 µs", "max µs");
    println!("  {:<22} {:>9.0} {:>9.0} {:>9.0}", "cycle work time", lf.work.0, lf.work.1, lf.work.2);
    println!("  {:<22} {:>9.0} {:>9.0} {:>9.0}", "cycle period", lf.period.0, lf.period.1, lf.period.2);

    let rt = runtime::build_runtime()?;
    eprintln!("finger-force pipeline: {} steps of {STEP_N} N per configuration …", args.steps);
    let off = rt.block_on(pipeline(&lib, false, args.steps, 54100))?;
    let on = rt.block_on(pipeline(&lib, true, args.steps, 54200))?;
    println!(
        "finger-force pipeline, synthetic follower → loopback TCP → haptics → device loop → glove (ms from publish)"
    );
    println!(
        "  {:<26} {:>7} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8}",
        "", "steps", "10% p50", "10% p99", "10% max", "50% p50", "50% p99", "50% max"
    );
    for (name, f) in [("passivity off", &off), ("passivity on", &on)] {
        println!(
            "  {:<26} {:>7} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>8.2}",
            name, f.steps, f.onset_ms.0, f.onset_ms.1, f.onset_ms.2, f.half_ms.0, f.half_ms.1, f.half_ms.2
        );
    }
    println!("  ratio on/off at 50 %: p50 {:.2}×", on.half_ms.0 / off.half_ms.0);
    if args.json {
        println!(
            "{{\"loop\":{{\"cycles\":{},\"missed\":{},\"missed_pct\":{missed_pct:.4},\"work_us\":[{:.0},{:.0},{:.0}],\"period_us\":[{:.0},{:.0},{:.0}]}},\"pipeline_half_ms\":{{\"off\":[{:.2},{:.2},{:.2}],\"on\":[{:.2},{:.2},{:.2}]}}}}",
            lf.cycles,
            lf.missed,
            lf.work.0,
            lf.work.1,
            lf.work.2,
            lf.period.0,
            lf.period.1,
            lf.period.2,
            off.half_ms.0,
            off.half_ms.1,
            off.half_ms.2,
            on.half_ms.0,
            on.half_ms.1,
            on.half_ms.2
        );
    }
    Ok(())
}
