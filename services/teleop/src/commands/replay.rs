//! `teleop replay FILE [--speed X]`: republishes a recording on the bus with its original
//! timing, so the VR scene and any other subscriber see the trial again.

use anyhow::Context as _;
use teleop_bus::{Bus, Site};
use teleop_recorder::{ReplayOptions, replay};

use crate::{cli::ReplayArgs, commands::latency::bus_config, runtime};

pub fn run(args: ReplayArgs) -> anyhow::Result<()> {
    let options = ReplayOptions {
        speed: args.speed,
        lead_in: std::time::Duration::from_secs_f64(args.lead_in_s.max(0.0)),
        include: args.include.clone(),
    };
    options.validate()?;
    let rt = runtime::build_runtime()?;
    rt.block_on(async move {
        let shutdown = runtime::shutdown_on_signal(None);
        // The site only names this session; replayed payloads keep their own source ids.
        let bus = Bus::open(Site::Leader, &bus_config(&args.session)).await.context("opening the bus")?;
        println!("teleop replay: {} at {}× speed", args.file.display(), args.speed);
        let report = replay::replay(&bus, &args.file, options, shutdown).await?;
        for (topic, n) in &report.per_topic {
            println!("  {topic}: {n}");
        }
        println!(
            "teleop replay: {} messages, {:.2} s recorded, {:.2} s replayed; lateness p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms{}{}",
            report.messages,
            report.recorded_span_s,
            report.wall_s,
            report.lateness_p50_ms,
            report.lateness_p99_ms,
            report.lateness_max_ms,
            if report.stopped_early { "; stopped early" } else { "" },
            report.truncated.as_deref().map(|t| format!("; the file was cut short ({t}), everything before the cut was replayed")).unwrap_or_default(),
        );
        if let Err(e) = bus.close().await {
            tracing::warn!("closing the bus: {e}");
        }
        Ok(())
    })
}
