//! `teleop up --site …` and `teleop run <service> --site …`.

use anyhow::{Context as _, bail};
use teleop_bus::{Bus, Shutdown, Site};

use crate::{
    cli::{RunArgs, SiteArg, UpArgs},
    commands::site,
    config::TeleopConfig,
    runtime,
};

fn sites(arg: SiteArg) -> Vec<Site> {
    match arg {
        // The follower first: in the loopback default it is the one that listens.
        SiteArg::All => vec![Site::Follower, Site::Leader],
        SiteArg::Leader => vec![Site::Leader],
        SiteArg::Follower => vec![Site::Follower],
    }
}

async fn run_sites(
    config: TeleopConfig,
    which: Vec<Site>,
    only: Option<String>,
    shutdown: Shutdown,
) -> anyhow::Result<()> {
    // Refuse unknown services before opening any session.
    for site in &which {
        if let Some(name) = &only {
            site::validate(*site, std::slice::from_ref(name))?;
        } else {
            site::validate(*site, &config.site(*site).services)?;
        }
    }
    let mut running = Vec::new();
    for site in which {
        let site_cfg = config.site(site);
        let bus = Bus::open(site, &site_cfg.bus).await.with_context(|| format!("opening the {site} bus"))?;
        let names = match &only {
            Some(name) => vec![name.clone()],
            None if site_cfg.services.is_empty() => site::configured_services(site, site_cfg),
            None => site_cfg.services.clone(),
        };
        let r = site::start(site, site_cfg, bus, &names, &shutdown)?;
        println!("{site}: services {} on bus {:?}", r.services.join(", "), site_cfg.bus);
        running.push(r);
    }
    shutdown.wait().await;
    let mut result = Ok(());
    for r in running {
        if let Err(e) = r.join().await {
            result = Err(e);
        }
    }
    result
}

pub fn run_up(args: UpArgs) -> anyhow::Result<()> {
    let config = TeleopConfig::load(args.config.as_deref())?;
    let rt = runtime::build_runtime()?;
    rt.block_on(async {
        let shutdown = runtime::shutdown_on_signal(args.duration);
        run_sites(config, sites(args.site), None, shutdown).await
    })
}

pub fn run_one(args: RunArgs) -> anyhow::Result<()> {
    if args.site == SiteArg::All {
        bail!("`teleop run` runs one service of one site: pass --site leader or --site follower");
    }
    let config = TeleopConfig::load(args.config.as_deref())?;
    let rt = runtime::build_runtime()?;
    rt.block_on(async {
        let shutdown = runtime::shutdown_on_signal(args.duration);
        run_sites(config, sites(args.site), Some(args.service), shutdown).await
    })
}
