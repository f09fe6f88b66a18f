//! `teleop alive <site>/<service>…`: succeeds when every named service's liveliness token is
//! seen on the bus, fails (exit 1) naming the missing ones. Container health checks run it
//! against the site router; it only reads, never declares anything.

use std::time::Duration;

use anyhow::{Context as _, bail};
use teleop_bus::{Bus, Site};

use crate::{cli::AliveArgs, commands::latency, runtime};

pub fn run(args: AliveArgs) -> anyhow::Result<()> {
    if !(args.timeout_s.is_finite() && args.timeout_s > 0.0) {
        bail!("--timeout-s must be a positive number of seconds");
    }
    let rt = runtime::build_runtime()?;
    rt.block_on(async move {
        let config = latency::bus_config(&args.session);
        let bus = Bus::open(Site::Leader, &config).await.context("joining the system")?;
        let live = bus.live_services(Duration::from_secs_f64(args.timeout_s)).await;
        bus.close().await?;
        let live = live?;
        let missing: Vec<&String> = args.services.iter().filter(|s| !live.contains(s)).collect();
        if missing.is_empty() {
            println!("alive: {}", args.services.join(", "));
            Ok(())
        } else {
            let shown: Vec<&str> = missing.iter().map(|s| s.as_str()).collect();
            bail!("not alive: {} (alive: {})", shown.join(", "), live.join(", "))
        }
    })
}
