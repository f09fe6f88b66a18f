//! `teleop latency`: joins a running system and prints the sites' link and stream
//! statistics as they arrive (from `teleop/*/monitor/stats`).

use std::{collections::BTreeMap, time::Duration};

use anyhow::Context as _;

use teleop_bus::{Bus, BusConfig, Site, SubscribeOptions, keys};
use teleop_msgs::v1;

use crate::{
    cli::{LatencyArgs, SessionArgs},
    runtime,
};

pub fn bus_config(args: &SessionArgs) -> BusConfig {
    BusConfig {
        zenoh_config: args.zenoh_config.clone(),
        mode: Some(args.mode.clone()),
        listen: args.listen.clone(),
        connect: args.connect.clone(),
        multicast_scouting: args.multicast_scouting,
        // A tool pointed at the wrong address should say so, not wait forever.
        connect_timeout_ms: (!args.connect.is_empty()).then_some(10_000),
        tx_queue_batches: None,
    }
}

/// One line for a link: `leader→follower RTT p50 … p99 … max … offset … lost …`.
pub fn format_link(l: &v1::LinkStats) -> String {
    let rtt = l.rtt.unwrap_or_default();
    format!(
        "{}→{} RTT p50 {:.3} ms p99 {:.3} ms max {:.3} ms ({} samples) offset {:+.3} ms lost {}/{}{}",
        l.local_site,
        l.remote_site,
        rtt.p50_ms,
        rtt.p99_ms,
        rtt.max_ms,
        rtt.samples,
        l.clock_offset_ms,
        l.pings_lost,
        l.pings_sent,
        if l.degraded { "  DEGRADED" } else { "" }
    )
}

pub fn format_table(all: &BTreeMap<String, v1::SiteStats>) -> String {
    let mut out = String::new();
    for (site, stats) in all {
        out.push_str(&format!("== {site}\n"));
        for l in &stats.links {
            out.push_str(&format!("  link   {}\n", format_link(l)));
        }
        out.push_str(&format!(
            "  {:<44} {:>8} {:>9} {:>9} {:>6} {:>6} {:>6} {:>6}\n",
            "stream", "rate Hz", "p50 ms", "p99 ms", "gaps", "reord", "bad", "stale"
        ));
        for s in &stats.streams {
            let lat = s.latency.unwrap_or_default();
            out.push_str(&format!(
                "  {:<44} {:>8.1} {:>9.3} {:>9.3} {:>6} {:>6} {:>6} {:>6}\n",
                s.key,
                s.rate_hz,
                lat.p50_ms,
                lat.p99_ms,
                s.gaps,
                s.reordered,
                s.decode_errors + s.oversized + s.header_errors,
                if s.stale { "yes" } else { "" }
            ));
        }
    }
    out
}

pub fn run(args: LatencyArgs) -> anyhow::Result<()> {
    let rt = runtime::build_runtime()?;
    rt.block_on(async move {
        let config = bus_config(&args.session);
        let bus = Bus::open(Site::Leader, &config)
            .await
            .with_context(|| format!("joining the system at {}", config.connect.join(", ")))?;
        let shutdown = runtime::shutdown_on_signal(args.duration);
        let sub = bus.subscriber(&keys::monitor_stats(Site::Leader), SubscribeOptions::default().any_site()).await?;
        let mut latest: BTreeMap<String, v1::SiteStats> = BTreeMap::new();
        let mut tick = tokio::time::interval(Duration::from_secs(1));
        loop {
            tokio::select! {
                () = shutdown.wait() => break,
                msg = sub.recv() => { latest.insert(msg.site.clone(), msg); }
                _ = tick.tick() => {
                    if latest.is_empty() {
                        eprintln!("waiting for statistics on {} …", keys::monitor_stats(Site::Leader).key_any_site());
                        continue;
                    }
                    print!("{}", format_table(&latest));
                    println!();
                    if args.once {
                        break;
                    }
                }
            }
        }
        bus.close().await?;
        Ok(())
    })
}
