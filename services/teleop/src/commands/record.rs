//! `teleop record`: joins a running system as one more session and records every stream of
//! both sites into MCAP files (one per trial) until Ctrl-C, SIGTERM or `--duration`. The
//! same recorder runs as the `recorder` service of a site with `teleop up` (see `site.rs`).

use std::path::PathBuf;

use anyhow::Context as _;
use teleop_bus::{Bus, Site};
use teleop_recorder::{Recorder, RecordingContext, Source};

use crate::{
    cli::{RecordArgs, RecordSource, SiteArg},
    commands::latency::bus_config,
    config::TeleopConfig,
    runtime,
};

/// The recording context of a site: the configuration file (or the effective configuration)
/// and the robot model, as attachments.
pub fn context(
    site: Site,
    config: &TeleopConfig,
    config_path: Option<&std::path::Path>,
    urdf: Option<&std::path::Path>,
) -> RecordingContext {
    let text = config_path
        .and_then(|p| std::fs::read_to_string(p).ok())
        .or_else(|| toml::to_string(config).ok())
        .unwrap_or_default();
    let name = config_path
        .and_then(|p| p.file_name())
        .map_or_else(|| "teleop.toml".to_owned(), |n| n.to_string_lossy().into_owned());
    RecordingContext::new(site).with_config(name, text).with_urdf(urdf)
}

pub fn run(args: RecordArgs) -> anyhow::Result<()> {
    let site = match args.site {
        SiteArg::Leader => Site::Leader,
        SiteArg::Follower => Site::Follower,
        SiteArg::All => {
            anyhow::bail!("the recorder runs on one site: pass --site leader or --site follower")
        }
    };
    let config = match &args.config {
        Some(path) => TeleopConfig::load(Some(path.as_path()))?,
        None => TeleopConfig::default(),
    };
    let mut recorder_config = config.site(site).recorder.clone();
    if let Some(dir) = &args.out {
        recorder_config.out_dir.clone_from(dir);
    }
    if args.no_split {
        recorder_config.split_by_trial = false;
    }
    if let Some(ms) = args.flush_interval_ms {
        recorder_config.flush_interval_ms = ms;
    }
    if let Some(urdf) = &args.urdf {
        recorder_config.urdf = Some(urdf.clone());
    }
    if let Some(source) = args.source {
        recorder_config.source = match source {
            RecordSource::Tap => Source::Tap,
            RecordSource::Subscription => Source::Subscription,
        };
    }
    // Session: the command line's endpoints when given, else the config's site bus.
    let bus_cfg = if args.session.connect.is_empty() && args.session.listen.is_empty() && args.config.is_some() {
        config.site(site).bus.clone()
    } else {
        bus_config(&args.session)
    };
    let context = context(site, &config, args.config.as_deref(), recorder_config.urdf.as_deref());
    let rt = runtime::build_runtime()?;
    rt.block_on(async move {
        let shutdown = runtime::shutdown_on_signal(args.duration);
        let bus = Bus::open(site, &bus_cfg).await.context("opening the bus")?;
        let out_dir: PathBuf = recorder_config.out_dir.clone();
        let what = match recorder_config.source {
            Source::Tap => format!("{} from the sessions' taps", recorder_config.key_expr),
            Source::Subscription => format!("{} by subscription", recorder_config.key_expr),
        };
        let recorder = Recorder::start(&bus, recorder_config, context).await?;
        let _presence = bus.declare_presence(teleop_recorder::SERVICE).await?;
        println!("teleop record: recording {what} as the {site} site into {}", out_dir.display());
        shutdown.wait().await;
        let report = recorder.stop().await?;
        for f in &report.files {
            println!(
                "  {} ({} messages{})",
                f.path.display(),
                f.messages,
                f.trial_id.as_deref().map(|t| format!(", trial {t}")).unwrap_or_default()
            );
        }
        println!(
            "teleop record: {} messages written, {} dropped, {} not recorded (unknown key or no header)",
            report.written(),
            report.dropped(),
            report.rejected()
        );
        if let Some(path) = &args.stats_json {
            let mut json = serde_json::to_value(&report).context("serialising the report")?;
            if let Some(cpu) = runtime_cpu_s() {
                json["cpu_s"] = serde_json::json!(cpu);
            }
            std::fs::write(path, serde_json::to_string_pretty(&json)?)
                .with_context(|| format!("writing {}", path.display()))?;
        }
        if let Err(e) = bus.close().await {
            tracing::warn!("closing the bus: {e}");
        }
        Ok(())
    })
}

/// CPU time (user + system) this process has used so far, from /proc (Linux).
pub fn runtime_cpu_s() -> Option<f64> {
    cpu_s_of("self")
}

/// CPU time of a process by pid ("self" for this one), s. USER_HZ is 100 on Linux.
pub fn cpu_s_of(pid: &str) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name may hold spaces and parentheses: fields start after the last ')'.
    let rest = &stat[stat.rfind(')')? + 2..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let utime: f64 = fields.get(11)?.parse().ok()?;
    let stime: f64 = fields.get(12)?.parse().ok()?;
    Some((utime + stime) / 100.0)
}
