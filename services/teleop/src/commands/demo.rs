//! `teleop demo`: the whole system in simulation on loopback, with no router and no config
//! file. Both sites run in this process, each with its own zenoh session, joined over TCP on
//! 127.0.0.1 (an ephemeral port), so every message really crosses a link.

use std::time::Duration;

use anyhow::Context as _;
use teleop_bus::{Bus, Site, free_loopback_port};

use crate::{
    cli::DemoArgs,
    commands::{experiment, latency::format_link, site},
    config::TeleopConfig,
    runtime,
};

pub fn run(args: DemoArgs) -> anyhow::Result<()> {
    let rt = runtime::build_runtime()?;
    rt.block_on(async move {
        let port = free_loopback_port().context("finding a free loopback port")?;
        let mut config = TeleopConfig::loopback(port);
        if let Some(listen) = &args.vr_listen {
            config.leader.vr.listen.clone_from(listen);
        }
        // The follower's defaults plus the arm on the digital twin (its UR controller emulation
        // on the standard ports of a loopback address of this run's own, so that demos and
        // tests side by side do not collide), driven by the leader's arm commands.
        let octets = port.to_be_bytes();
        config.follower.twin.controller.address = std::net::Ipv4Addr::new(127, 2, octets[0], octets[1]).into();
        // The twin's hand and fingertip servers on free ports, for the same reason.
        config.follower.twin.allegro.listen = "127.0.0.1:0".to_owned();
        config.follower.twin.xela.listen = "127.0.0.1:0".to_owned();
        let mut follower_services: Vec<String> =
            site::default_services(Site::Follower).into_iter().map(str::to_owned).collect();
        follower_services.push(teleop_sim::ur_controller::service::SERVICE.to_owned());
        follower_services.push(teleop_follower::arm_control::SERVICE.to_owned());
        if args.synthetic_scene {
            // The synthetic scene stands in for everything the follower would publish (arm,
            // hand, forces, mesh, trial): the real publishers of those streams stay off, or
            // the page would see two robots and two meshes.
            follower_services =
                vec!["monitor".to_owned(), "echo".to_owned(), teleop_vr_bridge::synth::SERVICE.to_owned()];
        }
        let shutdown = runtime::shutdown_on_signal(args.duration);

        let follower_bus = Bus::open(Site::Follower, &config.follower.bus).await.context("opening the follower bus")?;
        let leader_bus = Bus::open(Site::Leader, &config.leader.bus).await.context("opening the leader bus")?;
        let follower = site::start(Site::Follower, &config.follower, follower_bus, &follower_services, &shutdown)?;
        let leader = site::start(Site::Leader, &config.leader, leader_bus, &[], &shutdown)?;

        println!("teleop demo: the whole system on loopback (Ctrl-C to stop)");
        println!("  link      follower listens on tcp/127.0.0.1:{port}, leader connects");
        println!("  follower  {}", follower.services.join(", "));
        println!("  leader    {}", leader.services.join(", "));
        println!("  watch it  teleop latency -e tcp/127.0.0.1:{port}");
        if let Some(vr) = &leader.vr {
            match vr.addresses(Duration::from_secs(15)).await {
                Some(a) => println!("  vr page   {}", a.page_url()),
                None => println!("  vr page   not listening (see the log)"),
            }
        }
        // One trial of the paper's protocol, on a twin of its own beside the sites (the
        // operator `--operator` names), its trial state on the follower bus.
        let trial = if args.no_trial || args.synthetic_scene {
            None
        } else {
            if !(args.trial_speed.is_finite() && args.trial_speed >= 0.0) {
                anyhow::bail!("--trial-speed must be a finite number ≥ 0 (0: as fast as the physics runs)");
            }
            println!(
                "  trial     {} at {}× real time (operator: {}); scores follow when it ends",
                args.object,
                args.trial_speed,
                args.operator.describe()
            );
            let bus = follower.bus.clone();
            Some(
                experiment::spawn_demo_trial(
                    args.object,
                    args.operator,
                    args.trial_speed,
                    &bus,
                    shutdown.clone(),
                    args.exit_after_trial,
                )
                .await?,
            )
        };

        let monitor = leader.monitor.clone();
        let period = Duration::from_secs_f64(args.status_period.max(0.1));
        let mut tick = tokio::time::interval(period);
        tick.tick().await;
        loop {
            tokio::select! {
                () = shutdown.wait() => break,
                _ = tick.tick() => {
                    if let Some(m) = &monitor {
                        println!("  {}", format_link(&m.link(Site::Follower)));
                    }
                }
            }
        }
        if let Some(m) = &monitor {
            println!("final   {}", format_link(&m.link(Site::Follower)));
        }
        if let Some(t) = trial
            && !matches!(tokio::task::spawn_blocking(move || t.join()).await, Ok(Ok(())))
        {
            println!("teleop demo: the trial's thread panicked");
        }
        leader.join().await?;
        follower.join().await?;
        println!("teleop demo: stopped cleanly");
        Ok(())
    })
}
