//! `teleop bench hand`: the tactile path to the leader's glove, measured from the moment the
//! twin's XELA emulation reads its taxel model (the `time` of the sensor in the XELA frame) to
//! the per-finger force message arriving on the leader's bus (WebSocket → tactile driver →
//! calibration, reduction, contact → the tactile service → zenoh over loopback TCP → the
//! leader's subscriber). Side by side in the same run, the driver alone: the same stream read
//! by a second tactile driver in this process, without the bus, so the ratio shows what the
//! bus hop costs. The twin steps in real time on its own thread; both ends read one clock.

use std::time::Duration;

use anyhow::Context as _;
use teleop_bus::{
    Bus, BusConfig, Service as _, Shutdown, SubscribeOptions, free_loopback_port, keys, keys::Site, now_ns,
};
use teleop_follower::tactile::{TactileService, TactileServiceConfig};
use teleop_sim::runner::{Runner, RunnerConfig, SharedTwin};
use teleop_sim::xela::{XelaEmulator, XelaEmulatorConfig};
use teleop_sim::{Twin, TwinConfig};
use teleop_tactile::{TactileDriver, TactileDriverConfig, TactileEvent};

use super::percentile::percentile_ms;
use crate::cli::BenchHandArgs;
use crate::runtime;

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

#[allow(clippy::cast_possible_truncation)]
fn to_ns(time_s: f64) -> i64 {
    (time_s * 1e9) as i64
}

struct RunResult {
    bus_ns: Vec<i64>,
    driver_ns: Vec<i64>,
    frames: u64,
}

pub fn run(args: BenchHandArgs) -> anyhow::Result<()> {
    runtime::init_tracing();
    if !(args.seconds.is_finite() && args.seconds > 0.0 && args.rate.is_finite() && args.rate > 0.0) {
        anyhow::bail!("--seconds and --rate must be positive");
    }
    let rt = runtime::build_runtime()?;
    println!(
        "bench hand: {} runs of {:.0} s, XELA frames at {:.0} Hz from the twin (the machine may be loaded: figures are noisy)",
        args.runs, args.seconds, args.rate
    );
    let (mut p50_bus, mut p99_bus, mut p50_drv, mut p99_drv) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for run in 0..args.runs.max(1) {
        let mut r = rt.block_on(one_run(&args))?;
        r.bus_ns.sort_unstable();
        r.driver_ns.sort_unstable();
        if r.bus_ns.is_empty() || r.driver_ns.is_empty() {
            anyhow::bail!("run {run}: no finger forces measured ({} frames sent)", r.frames);
        }
        let (b50, b99, bmax) =
            (percentile_ms(&r.bus_ns, 0.5), percentile_ms(&r.bus_ns, 0.99), percentile_ms(&r.bus_ns, 1.0));
        let (d50, d99) = (percentile_ms(&r.driver_ns, 0.5), percentile_ms(&r.driver_ns, 0.99));
        println!(
            "  run {run}: taxel→leader finger force p50 {b50:.3} ms p99 {b99:.3} ms max {bmax:.3} ms ({} msgs) | driver only p50 {d50:.3} ms p99 {d99:.3} ms ({} frames) | {} frames sent",
            r.bus_ns.len(),
            r.driver_ns.len(),
            r.frames
        );
        p50_bus.push(b50);
        p99_bus.push(b99);
        p50_drv.push(d50);
        p99_drv.push(d99);
    }
    let (b50, b99, d50, d99) = (median(&mut p50_bus), median(&mut p99_bus), median(&mut p50_drv), median(&mut p99_drv));
    println!(
        "median of runs: taxel reading at the twin → finger-force message on the leader's bus p50 {b50:.3} ms, p99 {b99:.3} ms"
    );
    println!(
        "                driver alone (same stream, no bus) p50 {d50:.3} ms, p99 {d99:.3} ms; ratio bus/driver p50 {:.2}, p99 {:.2}",
        b50 / d50,
        b99 / d99
    );
    Ok(())
}

async fn one_run(args: &BenchHandArgs) -> anyhow::Result<RunResult> {
    let twin = Twin::new(TwinConfig::default()).context("building the twin")?;
    let shared = SharedTwin::new(twin);
    let runner = Runner::start(shared.clone(), RunnerConfig::default()).context("starting the twin")?;
    let xela = XelaEmulator::start(
        shared.clone(),
        &XelaEmulatorConfig { listen: "127.0.0.1:0".into(), rate_hz: args.rate, ..XelaEmulatorConfig::default() },
    )
    .context("starting the XELA emulation")?;
    let port = free_loopback_port().context("free port")?;
    let follower = Bus::open(Site::Follower, &BusConfig::loopback_listener(port)).await.context("follower bus")?;
    let leader = Bus::open(Site::Leader, &BusConfig::loopback_connector(port)).await.context("leader bus")?;
    let forces = leader
        .subscriber(&keys::FINGER_FORCES, SubscribeOptions::default().queue(100_000))
        .await
        .context("subscriber")?;
    let driver_cfg = TactileDriverConfig { url: xela.url(), ..TactileDriverConfig::default() };
    let shutdown = Shutdown::new();
    let service =
        TactileService::new(TactileServiceConfig { driver: driver_cfg.clone(), ..TactileServiceConfig::default() })
            .map_err(|e| anyhow::anyhow!(e))?;
    let task = tokio::spawn(service.run(follower.clone(), shutdown.clone()));

    // The reference: the same stream through a driver in this process, no bus.
    let (tx, mut rx) = tokio::sync::mpsc::channel(1024);
    let driver = TactileDriver::new(driver_cfg).map_err(|e| anyhow::anyhow!(e))?;
    let driver_stop = shutdown.child();
    let driver_task = {
        let stop = driver_stop.clone();
        tokio::spawn(driver.run(tx, async move { stop.wait().await }))
    };

    // Warm-up: both paths deliver (offsets captured, link up) before measuring.
    let warm = tokio::time::Instant::now() + Duration::from_secs(60);
    loop {
        if tokio::time::Instant::now() > warm {
            anyhow::bail!("no finger forces reached the leader within 60 s");
        }
        if let Ok(f) = forces.recv_timeout(Duration::from_millis(500)).await
            && !f.stale
        {
            break;
        }
    }
    while rx.try_recv().is_ok() {}
    let frames0 = xela.counters().frames.load(std::sync::atomic::Ordering::Relaxed);
    let end = tokio::time::Instant::now() + Duration::from_secs_f64(args.seconds);
    let (mut bus_ns, mut driver_ns) = (Vec::new(), Vec::new());
    loop {
        tokio::select! {
            () = tokio::time::sleep_until(end) => break,
            f = forces.recv() => {
                let now = now_ns();
                if let Some(h) = f.header.as_ref().filter(|_| !f.stale)
                    && h.valid_ns > 0
                {
                    bus_ns.push(now - h.valid_ns);
                }
            }
            ev = rx.recv() => {
                let now = now_ns();
                if let Some(TactileEvent::Frame(p)) = ev
                    && p.time_s > 0.0
                {
                    driver_ns.push(now - to_ns(p.time_s));
                }
            }
        }
    }
    let frames = xela.counters().frames.load(std::sync::atomic::Ordering::Relaxed) - frames0;
    shutdown.trigger();
    let _ = tokio::time::timeout(Duration::from_secs(10), task).await;
    let _ = tokio::time::timeout(Duration::from_secs(10), driver_task).await;
    let _ = leader.close().await;
    let _ = follower.close().await;
    tokio::task::spawn_blocking(move || {
        drop(xela);
        runner.stop();
    })
    .await
    .ok();
    Ok(RunResult { bus_ns, driver_ns, frames })
}
